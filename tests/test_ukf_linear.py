"""The UKF's numerical path against a hand-written linear Kalman filter.

On a linear-Gaussian problem the unscented transform is exact, so the
filterpy-based ``SigmaPointFilter`` (batched propagation, batched measurement
sigmas, joint multirate updates, covariance conditioning) must reproduce the
Kalman filter's means and covariances to rounding.
"""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints

from magnus_mpc.estimation.ukf import SigmaPointFilter, condition_covariance


def _problem(seed: int):
    rng = np.random.default_rng(seed)
    n = 6
    dt = 0.02
    A = np.eye(n) + dt * rng.normal(scale=0.5, size=(n, n))
    B = rng.normal(size=(n, 2)) * dt
    Q = np.diag(rng.uniform(1e-4, 1e-2, n))
    H = {"a": rng.normal(size=(2, n)), "b": rng.normal(size=(1, n)), "c": np.eye(n)[4:6]}
    R = {"a": np.diag([0.05, 0.02]), "b": np.array([[0.1]]), "c": np.diag([0.3, 0.3])}
    return rng, A, B, Q, H, R


@pytest.mark.parametrize("alpha,kappa", [(1.0, 0.0), (0.5, 3.0 - 6.0)])
def test_ukf_equals_kalman_filter_on_a_linear_problem(alpha, kappa):
    rng, A, B, Q, H, R = _problem(3)
    n = A.shape[0]
    pts = MerweScaledSigmaPoints(n, alpha=alpha, beta=2.0, kappa=kappa)

    def fx_batch(sig, dt, u):
        return sig @ A.T + B @ u

    f = SigmaPointFilter(n, fx_batch, pts, cov_floor=1e-14, cov_ceiling=1e12)
    x0 = rng.normal(size=n)
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    f.x, f.P = x0.copy(), P0.copy()
    f.Q = Q
    xk, Pk = x0.copy(), P0.copy()
    x_true = x0 + rng.normal(size=n)
    n_upd = 0
    for k in range(200):
        u = rng.normal(size=2) * 100.0
        x_true = A @ x_true + B @ u + rng.multivariate_normal(np.zeros(n), Q)
        f.predict(dt=0.02, u=u)
        xk = A @ xk + B @ u
        Pk = A @ Pk @ A.T + Q
        # multirate: a random subset of channels (often none), one joint update
        chans = [c for c, period in (("a", 1), ("b", 3), ("c", 7)) if k % period == 0
                 and rng.random() < 0.8]
        if chans:
            Hs = np.vstack([H[c] for c in chans])
            Rs = np.zeros((Hs.shape[0],) * 2)
            i = 0
            for c in chans:
                d = H[c].shape[0]
                Rs[i:i + d, i:i + d] = R[c]
                i += d
            z = Hs @ x_true + rng.multivariate_normal(np.zeros(len(Rs)), Rs)
            nis = f.update_batch(z, Rs, f.sigmas_f @ Hs.T)
            S = Hs @ Pk @ Hs.T + Rs
            K = Pk @ Hs.T @ np.linalg.inv(S)
            y = z - Hs @ xk
            xk = xk + K @ y
            Pk = Pk - K @ S @ K.T
            assert nis == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-8)
            n_upd += 1
        np.testing.assert_allclose(f.x, xk, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(f.P, Pk, rtol=1e-7, atol=1e-11)
    assert n_upd > 100


def test_condition_covariance_symmetrizes_and_floors():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    P = M @ M.T
    P[0, 1] += 1e-3  # asymmetric
    Pc = condition_covariance(P, 1e-9, 1e9)
    np.testing.assert_array_equal(Pc, Pc.T)
    np.testing.assert_allclose(Pc, 0.5 * (P + P.T))
    # an indefinite matrix: eigenvalues are clipped to [floor, ceiling], the rest kept
    w = np.array([-1.0, 1e-20, 0.5, 1.0, 2.0, 50.0])
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    Pc = condition_covariance((V * w) @ V.T, 1e-6, 10.0)
    np.testing.assert_allclose(np.linalg.eigvalsh(Pc), [1e-6, 1e-6, 0.5, 1.0, 2.0, 10.0],
                               rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("alpha,kappa", [(1.0, 0.0), (0.5, -3.0), (1e-3, 0.0)])
def test_sigma_points_are_filterpys_bit_for_bit(alpha, kappa):
    """The vectorized draw and the kept last draw give filterpy's numbers exactly."""
    from magnus_mpc.estimation.ukf import _chol_upper, _RobustPoints

    rng = np.random.default_rng(7)
    n = 6
    ref = MerweScaledSigmaPoints(n, alpha=alpha, beta=2.0, kappa=kappa, sqrt_method=_chol_upper)
    pts = _RobustPoints(MerweScaledSigmaPoints(n, alpha=alpha, beta=2.0, kappa=kappa,
                                               sqrt_method=_chol_upper), 1e-12, 1e12)
    for _ in range(20):
        L = rng.normal(size=(n, n))
        P = L @ L.T + 1e-3 * np.eye(n)
        x = rng.normal(scale=100.0, size=n)
        want = ref.sigma_points(x, P)
        got = pts.sigma_points(x, P)
        assert np.array_equal(got, want)
        got[:] = 0.0  # the caller's copy: the kept draw is not aliased
        assert np.array_equal(pts.sigma_points(x.copy(), P.copy()), want)
    assert pts.repairs == 0


def test_a_repeated_draw_counts_its_repair_again():
    """A kept draw that needed a repair counts it on every use, as redrawing would."""
    from magnus_mpc.estimation.ukf import _chol_upper, _RobustPoints

    pts = _RobustPoints(MerweScaledSigmaPoints(2, alpha=1.0, beta=2.0, kappa=0.0,
                                               sqrt_method=_chol_upper), 1e-10, 1e8)
    P = np.array([[1.0, 2.0], [2.0, 1.0]])  # indefinite: the Cholesky factorization fails
    a = pts.sigma_points(np.zeros(2), P)
    b = pts.sigma_points(np.zeros(2), P)
    assert pts.repairs == 2
    assert np.array_equal(a, b) and np.all(np.isfinite(a))


def _condition_by_eigh(P, floor, ceiling):
    """``condition_covariance`` as it was before its Cholesky shortcut: always ``eigh``."""
    Ps = 0.5 * (P + P.T)
    if not np.isfinite(Ps).all():
        return Ps
    w, V = np.linalg.eigh(Ps)
    if w[0] >= floor and w[-1] <= ceiling:
        return Ps
    return (V * np.clip(w, floor, ceiling)) @ V.T


def test_the_cholesky_shortcut_gives_eighs_covariance_bit_for_bit():
    """Eigenvalues far inside, at and just beyond the floor and the ceiling: the shortcut
    returns what the eigendecomposition alone returns, to the bit."""
    rng = np.random.default_rng(11)
    floor, ceiling = 1e-10, 1e8
    edges = [floor * (1.0 + d) for d in (-1e-6, -1e-12, 0.0, 1e-12, 1e-6, 1e-3)] + \
            [ceiling * (1.0 + d) for d in (-1e-3, -1e-12, 0.0, 1e-12)]
    n_eigh = 0
    for k in range(400):
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        w = 10.0 ** rng.uniform(-6, 2, 6)
        if k % 2:
            w[rng.integers(6)] = edges[k // 2 % len(edges)]
        P = (V * w) @ V.T
        P[0, 1] += rng.normal() * 1e-14  # slightly asymmetric, as a transform leaves it
        want = _condition_by_eigh(P, floor, ceiling)
        assert np.array_equal(condition_covariance(P, floor, ceiling), want)
        n_eigh += not np.array_equal(want, 0.5 * (P + P.T))
    assert n_eigh > 20  # the edge cases did reach the clipping


def test_the_written_out_predict_is_filterpys_bit_for_bit():
    """``predict`` without ``UT`` (the NumPy path) against filterpy's own ``predict`` with
    its ``unscented_transform`` (the wrapped path): the same prior and sigma points."""
    from filterpy.kalman import unscented_transform

    rng, A, B, Q, _, _ = _problem(5)
    n = A.shape[0]

    def fx_batch(sig, dt, u):
        return sig @ A.T + B @ u

    fast, ref = (SigmaPointFilter(n, fx_batch, MerweScaledSigmaPoints(n, 1.0, 2.0, 0.0),
                                  cov_floor=1e-12, cov_ceiling=1e12) for _ in range(2))
    for f in (fast, ref):
        f.x, f.P, f.Q = np.arange(n, dtype=float), np.diag(np.linspace(0.5, 2.0, n)), Q
    for _ in range(50):
        u = rng.normal(size=2)
        fast.predict(dt=0.02, u=u)
        ref.predict(dt=0.02, UT=unscented_transform, u=u)
        for a in ("x", "P", "sigmas_f", "x_prior", "P_prior"):
            assert np.array_equal(getattr(fast, a), getattr(ref, a)), a
