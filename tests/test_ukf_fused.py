"""The compiled whole-step prediction and update against filterpy's NumPy steps."""

import math

import numpy as np
import pytest

from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from magnus_mpc.measurements import Measurement
from magnus_mpc.site import WindProfile

U = np.array([20000.0, 10.0])


def _pair(config=None, profile=None):
    fused = UnscentedKalmanEstimator(config=config, profile=profile)
    plain = UnscentedKalmanEstimator(config=config, profile=profile, fused_predict=False,
                                     fused_update=False)
    assert fused._fp is not None and plain._fp is None  # the machine has a C compiler
    assert len(fused._fu) == 7 and not plain._fu  # GNSS position, velocity, anemometer
    return fused, plain


def _close(a, b):
    np.testing.assert_allclose(a.ukf.x, b.ukf.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.ukf.P, b.ukf.P, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(a.ukf.sigmas_f, b.ukf.sigmas_f, rtol=1e-10, atol=1e-12)


def _same_records(a, b):
    ha, hb = list(a.history), list(b.history)
    assert [(h.t, h.channel, h.status) for h in ha] == [(h.t, h.channel, h.status) for h in hb]
    np.testing.assert_allclose([h.nis for h in ha], [h.nis for h in hb], rtol=1e-8)
    assert a.counts == b.counts


def test_the_fused_steps_are_the_numpy_ones_to_rounding():
    fused, plain = _pair(profile=WindProfile(kind="log"))
    used = []
    fused_update = fused._update_fused
    fused._update_fused = lambda t, ms: used.append(fused_update(t, ms)) or used[-1]
    rng = np.random.default_rng(1)
    for est in (fused, plain):
        est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
    t = 0.0
    for k in range(200):
        t += 0.02
        ms = []
        if k % 5 == 4:  # GNSS 50 ms late, in either order, with the anemometer
            vel = plain.ukf.x[2:4] + rng.normal(0, 0.03, 2)  # consistent with the filter
            pos = plain.ukf.x[0:2] - 0.05 * plain.ukf.x[2:4] + rng.normal(0, 0.03, 2)
            late = [Measurement("gnss_vel", t - 0.05, vel),
                    Measurement("gnss_pos", t - 0.05, pos)]
            ms = late[::-1] if k % 10 == 4 else late
        if k % 5 == 2 or k % 15 == 4:
            pr = plain.profile
            w10 = plain.ukf.x[4:6] * pr.speed(10.0) / pr.speed(plain.ukf.x[1])
            ms.append(Measurement("anemometer", t, w10 + rng.normal(0, 0.5, 2)))
        if k == 120:  # an outlier: rejected, the covariance inflated (through _update)
            ms = [Measurement("gnss_pos", t, plain.ukf.x[0:2] + 10.0)]
        for est in (fused, plain):
            est.step(t, U, ms)
        _close(fused, plain)
        for a in ("y", "S", "SI", "K", "z", "sigmas_h"):  # filterpy's records, also in order
            got, want = getattr(fused.ukf, a), getattr(plain.ukf, a)
            if want is None or np.asarray(want).dtype == object:  # before the first update
                assert np.array_equal(np.asarray(got), np.asarray(want))
                continue
            np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-10, err_msg=a)
    _same_records(fused, plain)
    assert fused.counts["gnss_pos"]["rejected"] == 1
    assert sum(used) >= len(used) - 1 and len(used) > 50  # all fused but the outlier
    # a longer interval is split into sub-steps: each one fused
    for est in (fused, plain):
        est.step(t + 0.07, U, [])
    _close(fused, plain)


@pytest.mark.parametrize("case", ["winch", "not_pd", "below_floor"])
def test_the_edge_cases_go_down_the_numpy_path(case):
    # a floor above the prior's smallest eigenvalue: the prior is clipped (in NumPy)
    fused, plain = _pair(UKFConfig(cov_floor=0.05) if case == "below_floor" else None)
    for est in (fused, plain):
        if case == "winch":  # the model returns NaN at the winch: kinematic points
            est.reset(np.zeros(4), np.array([10.0, 0.0]))
        else:
            est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
        if case == "not_pd":
            est.ukf.P = -np.eye(6)
        if case == "below_floor":
            est.ukf.P = np.eye(6) * 0.06
            est.ukf.redraw()
        est.step(0.02, U, [])
    for key in ("sigma_fallbacks", "predict_failures", "cov_repairs"):
        assert fused.estimate().extra[key] == plain.estimate().extra[key]
    if case == "winch":
        assert fused.sigma_fallbacks >= 1
    if case == "not_pd":
        assert fused.ukf.points_fn.repairs >= 1
    if case == "below_floor":
        ok = fused._fp.outputs()[3]
        assert ok[0, 0] == 1.0 and ok[1, 0] == 0.0  # fused, not certified: clipped in NumPy
        assert np.linalg.eigvalsh(fused.ukf.P)[0] >= 0.05 * (1 - 1e-9)
    _close(fused, plain)


def test_a_uniform_profile_shear_is_the_speed_ratio_it_stands_for():
    """The estimator takes a uniform profile's shear as 1 without evaluating the profile:
    ``speed(max(z, z_floor)) / speed(z_ref)`` exactly, NaN included."""

    profile = WindProfile(12.5)
    est = UnscentedKalmanEstimator(profile=profile)
    for z in (-5.0, 0.0, 2.0, 37.5, 1e6, math.inf, -math.inf, math.nan):
        want = (float(profile.speed(max(z, profile.z_floor_m)))
                / float(profile.speed(profile.z_ref_m)))
        got = est._shear(z)
        assert got == want or (math.isnan(got) and math.isnan(want)), z
