"""Cross-check of the Kaimal turbulence against pyconturb (an independent IEC generator)."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

# pyconturb is a dev dependency (pyproject [dev]); the test needs it installed.
from pyconturb import gen_spat_grid, gen_turb
from pyconturb.sig_models import constant_sig
from pyconturb.spectral_models import kaimal_spectrum
from pyconturb.wind_profiles import constant_profile
from scipy.signal import csd, welch

from magnus_mpc.site import WindProfile
from sim.wind import TurbulenceConfig, WindConfig, WindField

DUR, FS, V = 1800.0, 10.0, 10.0
HEIGHTS = (100.0, 110.0, 250.0)


def _mine(seed: int) -> dict[str, np.ndarray]:
    turb = TurbulenceConfig(intensity=0.1, dz_m=10.0, z_max_m=300.0, x_min_m=0.0, x_max_m=10.0)
    wf = WindField(WindConfig(WindProfile(V), turb), DUR, seed)
    t = np.arange(0.0, DUR, 1 / FS)
    out = {}
    for z in HEIGHTS:
        u, w = wf.turbulence(5.0, z, t)
        out[f"u{z:g}"], out[f"w{z:g}"] = u, w
    return out


def _theirs(seed: int) -> dict[str, np.ndarray]:
    spat = gen_spat_grid(0.0, list(HEIGHTS), comps=[0, 2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = gen_turb(spat, T=DUR, nt=int(DUR * FS), seed=seed, u_ref=V,
                      wsp_func=constant_profile, sig_func=constant_sig,
                      sig_vals=[1.0, 0.8, 0.5], comps=[0, 1, 2], spec_func=kaimal_spectrum,
                      l_c=8.1 * 42.0, nf_chunk=int(DUR * FS) // 2 + 1)
    out = {}
    for i, z in enumerate(HEIGHTS):
        out[f"u{z:g}"] = df[f"u_p{i}"].to_numpy() - V
        out[f"w{z:g}"] = df[f"w_p{i}"].to_numpy()
    return out


@pytest.fixture(scope="module")
def both() -> tuple[list[dict[str, np.ndarray]], list[dict[str, np.ndarray]]]:
    return [_mine(s) for s in range(4)], [_theirs(s) for s in range(4)]


def test_target_spectrum_is_pyconturb_kaimal():
    # pyconturb's Kaimal is unit-variance; ours carries sigma^2 (sigma_u = 1, sigma_w = 0.5).
    f = np.logspace(-4, 1, 60)
    wf = WindField(WindConfig(WindProfile(V), TurbulenceConfig(intensity=0.1, z_max_m=200.0,
                                                               x_max_m=10.0, x_min_m=0.0)),
                   60.0, 0)
    for z in (20.0, 45.0, 100.0):  # below and above the 60 m break of Lambda_1
        spat = gen_spat_grid(0.0, [z], comps=[0, 2])
        ref = kaimal_spectrum(f, spat, u_ref=V)
        np.testing.assert_allclose(wf.target_psd(f, z, "u"), ref[:, 0], rtol=1e-12)
        np.testing.assert_allclose(wf.target_psd(f, z, "w"), 0.25 * ref[:, 1], rtol=1e-12)


def _band_psd(series: list[np.ndarray], edges: np.ndarray) -> np.ndarray:
    ps = []
    for v in series:
        f, p = welch(v - v.mean(), fs=FS, nperseg=4096)
        ps.append(p)
    p = np.mean(ps, axis=0)
    return np.array([p[(f >= lo) & (f < hi)].mean() for lo, hi in itertools.pairwise(edges)])


@pytest.mark.parametrize("comp", ["u", "w"])
def test_realized_spectrum_and_std_agree_with_pyconturb(both, comp):
    mine, theirs = both
    edges = np.logspace(np.log10(0.02), np.log10(2.0), 7)
    keys = [f"{comp}100", f"{comp}250"]
    a = _band_psd([r[k] for r in mine for k in keys], edges)
    b = _band_psd([r[k] for r in theirs for k in keys], edges)
    np.testing.assert_allclose(a / b, 1.0, atol=0.2)
    sa = np.mean([r[k].std() for r in mine for k in keys])
    sb = np.mean([r[k].std() for r in theirs for k in keys])
    assert sa == pytest.approx(sb, rel=0.05)


def test_vertical_coherence_agrees_with_pyconturb(both):
    def coh(runs: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        saa = sbb = sab = 0.0
        for r in runs:
            f, paa = welch(r["u100"], fs=FS, nperseg=2048)
            _, pbb = welch(r["u110"], fs=FS, nperseg=2048)
            _, pab = csd(r["u100"], r["u110"], fs=FS, nperseg=2048)
            saa, sbb, sab = saa + paa, sbb + pbb, sab + pab
        return f, np.abs(sab) ** 2 / (saa * sbb)

    mine, theirs = both
    f, ca = coh(mine)
    _, cb = coh(theirs)
    for lo, hi in ((0.01, 0.03), (0.03, 0.06), (0.06, 0.1)):
        m = (f >= lo) & (f < hi)
        assert ca[m].mean() == pytest.approx(cb[m].mean(), abs=0.08), (lo, hi)
