"""Wind field: statistics against the IEC targets, events, determinism, bad input."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.signal import coherence, csd, welch

from magnus_mpc.site import WindProfile
from sim.wind import (
    TurbulenceConfig,
    WindConfig,
    WindEvent,
    WindField,
    kaimal_psd,
    realized_statistics,
)

DUR = 1800.0
FS = 10.0


def _turb(model: str = "kaimal", **kw: float) -> TurbulenceConfig:
    base = dict(intensity=0.1, model=model, dz_m=10.0, z_max_m=400.0, x_min_m=0.0,
                x_max_m=100.0)
    base.update(kw)
    return TurbulenceConfig(**base)  # type: ignore[arg-type]


def _series(wf: WindField, z: float, x: float = 50.0) -> np.ndarray:
    t = np.arange(0.0, DUR, 1.0 / FS)
    return wf.sample(x, z, t)


@pytest.fixture(scope="module")
def fields() -> dict[str, list[WindField]]:
    out = {}
    for model in ("kaimal", "von_karman"):
        cfg = WindConfig(WindProfile(10.0), _turb(model))
        out[model] = [WindField(cfg, DUR, seed) for seed in range(4)]
    return out


@pytest.mark.parametrize("model", ["kaimal", "von_karman"])
def test_std_matches_target_intensity(fields, model):
    # sigma_u = I V_hub = 1.0 m/s; sigma_w = 0.5 (Kaimal, IEC Ed. 3) or 1.0 (von Karman).
    z = 250.0
    stds = np.array([_series(wf, z).std(axis=0) for wf in fields[model]])
    mean_std = stds.mean(axis=0)
    sw = 0.5 if model == "kaimal" else 1.0
    assert mean_std[0] == pytest.approx(1.0, rel=0.05)
    assert mean_std[1] == pytest.approx(sw, rel=0.05)


@pytest.mark.parametrize("model", ["kaimal", "von_karman"])
@pytest.mark.parametrize("comp", [0, 1])
def test_welch_spectrum_within_15_percent_of_target(fields, model, comp):
    # Band-averaged Welch PSD over 0.02-2 Hz (6 log-spaced bands), averaged over 4 seeds and
    # 3 heights 150 m apart (nearly independent at these frequencies; above 60 m the IEC
    # spectrum does not change with height), within +-15 % of the target IEC spectrum.
    psds = []
    for wf in fields[model]:
        for z in (100.0, 250.0, 400.0):
            v = _series(wf, z)[:, comp]
            f, p = welch(v - v.mean(), fs=FS, nperseg=4096)
            psds.append(p)
    p = np.mean(psds, axis=0)
    tgt = fields[model][0].target_psd(f, 250.0, "u" if comp == 0 else "w")
    edges = np.logspace(np.log10(0.02), np.log10(2.0), 7)
    for lo, hi in itertools.pairwise(edges):
        m = (f >= lo) & (f < hi)
        ratio = p[m].mean() / tgt[m].mean()
        assert 0.85 < ratio < 1.15, (lo, hi, ratio)


def test_kaimal_psd_integrates_to_variance():
    f = np.logspace(-7, 5, 200_001)
    s = kaimal_psd(f, 1.3, 340.2, 10.0)
    assert np.trapezoid(s, f) == pytest.approx(1.3**2, rel=2e-3)


def pooled_coherence(pairs: list[tuple[np.ndarray, np.ndarray]], nperseg: int = 2048
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude-squared coherence with the cross-spectra pooled over realizations."""
    saa = sbb = sab = 0.0
    for a, b in pairs:
        f, paa = welch(a, fs=FS, nperseg=nperseg)
        _, pbb = welch(b, fs=FS, nperseg=nperseg)
        _, pab = csd(a, b, fs=FS, nperseg=nperseg)
        saa, sbb, sab = saa + paa, sbb + pbb, sab + pab
    return f, np.abs(sab) ** 2 / (saa * sbb)


def test_vertical_coherence_follows_iec_model(fields):
    # Coherence of u' between 100 m and 110 m vs IEC exp(-12 sqrt((f r/V)^2 + (0.12 r/L_c)^2))^2,
    # L_c = 8.1 * 42 m; cross-spectra pooled over 4 seeds (keeps the estimator's bias small).
    pairs = [(_series(wf, 100.0)[:, 0], _series(wf, 110.0)[:, 0]) for wf in fields["kaimal"]]
    f, c = pooled_coherence(pairs)
    lc = 8.1 * 42.0
    iec = np.exp(-12 * np.sqrt((f * 10.0 / 10.0) ** 2 + (0.12 * 10.0 / lc) ** 2)) ** 2
    for lo, hi in ((0.01, 0.03), (0.03, 0.06), (0.06, 0.1)):
        m = (f >= lo) & (f < hi)
        assert c[m].mean() == pytest.approx(iec[m].mean(), abs=0.08), (lo, hi)
    m = (f >= 0.01) & (f < 0.1)
    assert np.mean(c[m] - iec[m]) == pytest.approx(0.0, abs=0.04)


def test_frozen_turbulence_is_advected_with_hub_speed(fields):
    wf = fields["kaimal"][0]
    t = np.linspace(10.0, 100.0, 50)
    up1, wp1 = wf.turbulence(20.0, 200.0, t)
    up2, wp2 = wf.turbulence(20.0 + 10.0 * 7.3, 200.0, t + 7.3)
    np.testing.assert_allclose(up1, up2, atol=1e-5)
    np.testing.assert_allclose(wp1, wp2, atol=1e-5)
    # ... and 100 m and 10 m see correlated but different wind
    a = _series(wf, 10.0)[:, 0]
    b = _series(wf, 100.0)[:, 0]
    r = np.corrcoef(a, b)[0, 1]
    assert 0.1 < r < 0.95


def test_same_seed_identical_different_seed_uncorrelated():
    cfg = WindConfig(WindProfile(10.0), _turb())
    a = WindField(cfg, DUR, 7)
    b = WindField(cfg, DUR, 7)
    c = WindField(cfg, DUR, 8)
    np.testing.assert_array_equal(_series(a, 200.0), _series(b, 200.0))
    va, vc = _series(a, 200.0), _series(c, 200.0)
    # vertical component: ~ DUR V / (2 L_w) = 325 independent samples -> |r| < 0.15 is > 2.5 sigma
    assert abs(np.corrcoef(va[:, 1], vc[:, 1])[0, 1]) < 0.15
    f, coh = coherence(va[:, 0], vc[:, 0], fs=FS, nperseg=1024)
    m = (f > 0.01) & (f < 1.0)
    # independent series: expected MSC ~ 1/(segments) ~ 0.03
    assert coh[m].mean() < 0.1


def test_generator_and_seed_give_the_same_field():
    cfg = WindConfig(WindProfile(10.0), _turb())
    a = WindField(cfg, 200.0, np.random.default_rng(3))
    b = WindField(cfg, 200.0, 3)
    np.testing.assert_array_equal(a.sample(5.0, 33.0, [1.0, 2.0]), b.sample(5.0, 33.0, [1.0, 2.0]))


def test_sample_point_matches_vectorized_sample(fields):
    wf = fields["von_karman"][1]
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 100, 20)
    z = rng.uniform(0, 420, 20)  # includes heights above the grid (clamped)
    t = rng.uniform(0, DUR, 20)
    vec = wf.sample(x, z, t)
    pts = np.array([wf.sample_point(float(a), float(b), float(c)) for a, b, c in zip(x, z, t,
                                                                                 strict=True)])
    np.testing.assert_allclose(vec, pts, atol=1e-9)


def test_mean_profile_without_turbulence_is_the_site_profile():
    prof = WindProfile(12.0, slope_deg=15.0, kind="log", z0_m=0.05)
    wf = WindField(WindConfig(prof), 100.0, 0)
    z = np.array([5.0, 40.0, 300.0, 700.0])
    np.testing.assert_allclose(wf.sample(100.0, z, 3.0), prof.velocity(z), rtol=1e-12)


def test_eog_matches_iec_formula():
    # sigma_1 = 0.1 * 10 = 1 m/s, V_e1 = 0.8 * 1.4 * 50 = 56 m/s, D = 21 m, Lambda_1 = 42 m:
    # V_gust = min(1.35 (56 - 10), 3.3 / (1 + 0.1 * 21 / 42)) = 3.142857 m/s
    vg = min(1.35 * (56.0 - 10.0), 3.3 * 1.0 / (1.0 + 0.1 * 21.0 / 42.0))
    turb = _turb()
    base = WindField(WindConfig(WindProfile(10.0), turb), 120.0, 5)
    ev = WindEvent("eog", t_start_s=50.0, duration_s=10.5)
    gust = WindField(WindConfig(WindProfile(10.0), turb, (ev,)), 120.0, 5)
    assert gust.event_amplitudes()[0] == pytest.approx(vg, rel=1e-12)
    t = np.linspace(40.0, 70.0, 601)
    d = gust.sample(30.0, 200.0, t)[:, 0] - base.sample(30.0, 200.0, t)[:, 0]
    tau = t - 50.0
    inside = (tau > 0) & (tau < 10.5)
    expect = np.where(inside, -0.37 * vg * np.sin(3 * np.pi * tau / 10.5)
                      * (1 - np.cos(2 * np.pi * tau / 10.5)), 0.0)
    np.testing.assert_allclose(d, expect, atol=1e-12)
    # the standard's shape: peak +0.74 V_gust at mid-gust
    i = np.argmin(np.abs(t - 55.25))
    assert d[i] == pytest.approx(0.74 * vg, rel=1e-9)


def test_gust_ramp_slope_direction_events():
    prof = WindProfile(10.0)
    evs = (
        WindEvent("gust", 10.0, 4.0, 3.0),
        WindEvent("gust", 20.0, 4.0, 2.0, component="vertical"),
        WindEvent("ramp", 30.0, 10.0, -4.0),
        WindEvent("slope", 50.0, 5.0, 15.0),
        WindEvent("direction", 60.0, 6.0, 60.0),
    )
    wf = WindField(WindConfig(prof, events=evs), 100.0, 0)
    v = lambda t: np.array(wf.sample_point(100.0, 200.0, t))  # noqa: E731
    np.testing.assert_allclose(v(12.0), [13.0, 0.0], atol=1e-12)  # 1-cos peak 3 m/s
    np.testing.assert_allclose(v(22.0), [10.0, 2.0], atol=1e-12)  # vertical gust
    np.testing.assert_allclose(v(35.0), [8.0, 0.0], atol=1e-12)  # half-way down the ramp
    np.testing.assert_allclose(v(45.0), [6.0, 0.0], atol=1e-12)  # after the ramp
    a = math.radians(15.0)
    np.testing.assert_allclose(v(57.0), [6 * math.cos(a), 6 * math.sin(a)], atol=1e-12)
    # after the direction change only cos(60 deg) of the horizontal wind is in the plane
    np.testing.assert_allclose(v(80.0), [3 * math.cos(a), 6 * math.sin(a)], atol=1e-12)


def test_realized_statistics_recover_the_integral_length():
    # 16 records of 30 min at 250 m (Kaimal: L_u = 8.1 * 42 = 340.2 m, L_w = 0.66 * 42 =
    # 27.72 m). The estimator (autocorrelation integrated to its first zero) is unbiased
    # for w (record = 650 L_w/V) and biased low for u (record = 53 L_u/V; the mean removal
    # pulls the first zero in): seed scatter ~8 m (w) and ~110 m (u) per record.
    cfg = WindConfig(WindProfile(10.0), _turb())
    lu, lw = [], []
    for seed in range(16):
        v = _series(WindField(cfg, DUR, 100 + seed), 250.0)
        st = realized_statistics(v[:, 0], v[:, 1], 1 / FS)
        lu.append(st["integral_length_m"][0])
        lw.append(st["integral_length_m"][1])
        assert st["turbulence_intensity"][0] == pytest.approx(st["std_m_s"][0] / 10.0, rel=0.02)
    assert np.mean(lw) == pytest.approx(27.72, rel=0.15)
    assert 0.6 * 340.2 < np.mean(lu) < 1.1 * 340.2


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="intensity"):
        TurbulenceConfig(intensity=-0.1)
    with pytest.raises(ValueError, match=r"event 0 \(gust\).*outside the run"):
        WindField(WindConfig(events=(WindEvent("gust", 95.0, 10.0, 2.0),)), 100.0, 0)
    with pytest.raises(ValueError, match="kind"):
        WindEvent("tornado", 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="magnitude"):
        WindEvent("ramp", 1.0, 1.0)
    with pytest.raises(ValueError, match="sigma_1"):
        WindField(WindConfig(events=(WindEvent("eog", 10.0),)), 100.0, 0)
    with pytest.raises(ValueError, match="duration_s"):
        WindField(WindConfig(), -1.0, 0)
