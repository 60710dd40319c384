"""The compiled whole-step prediction against filterpy's NumPy steps."""

import numpy as np
import pytest

from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from magnus_mpc.measurements import Measurement

U = np.array([20000.0, 10.0])


def _pair(config=None):
    fused = UnscentedKalmanEstimator(config=config)
    plain = UnscentedKalmanEstimator(config=config, fused_predict=False)
    assert fused._fp is not None and plain._fp is None  # the machine has a C compiler
    return fused, plain


def _close(a, b):
    np.testing.assert_allclose(a.ukf.x, b.ukf.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.ukf.P, b.ukf.P, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(a.ukf.sigmas_f, b.ukf.sigmas_f, rtol=1e-10, atol=1e-12)


def test_the_fused_prediction_is_the_numpy_one_to_rounding():
    fused, plain = _pair()
    rng = np.random.default_rng(1)
    for est in (fused, plain):
        est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
    t = 0.0
    for k in range(100):
        t += 0.02
        ms = []
        if k % 5 == 4:
            ms = [Measurement("gnss_pos", t, np.array([80.0, 90.0]) + rng.normal(0, 0.03, 2))]
        for est in (fused, plain):
            est.step(t, U, ms)
        _close(fused, plain)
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
