"""The model against hand arithmetic, physical invariants and finite differences."""

import math

import numpy as np
import pytest

from magnus_mpc.aero import cd, cl
from magnus_mpc.model import OUTPUT_NAMES, Model
from magnus_mpc.params import SystemParams

RHO, R, L, M, G, WR = 1.18, 1.75, 21.0, 150.0, 9.81, 2.942


def hand_xdot(x, u, wind):
    """Spec section 3 written out by hand, with the spec's polynomials typed in again."""
    px, pz, vx, vz = x
    F, w = u
    rx, rz = wind[0] - vx, wind[1] - vz
    vrel = math.hypot(rx, rz)
    om = abs(w) * R / vrel
    c_d = -0.0211 * om**3 + 0.1837 * om**2 + 0.1183 * om + 0.5
    c_l = 0.0126 * om**4 - 0.2004 * om**3 + 0.7482 * om**2 + 1.3447 * om
    q = RHO * R * L * vrel
    s = math.copysign(1.0, w) if w != 0 else 0.0
    fdx, fdz = q * c_d * rx, q * c_d * rz
    flx, flz = q * c_l * s * (-rz), q * c_l * s * rx
    lr = math.hypot(px, pz)
    frx, frz = F * px / lr, F * pz / lr + WR * lr
    fb = RHO * math.pi * R**2 * L * G
    ax = (fdx + flx - frx) / M
    az = (fdz + flz - frz + fb - M * G) / M
    return np.array([vx, vz, ax, az]), (fdx, fdz, flx, flz, frx, frz, om, c_l, c_d)


STATES = [
    ([300.0, 400.0, 2.0, 1.0], [20000.0, 25.0], [10.0, 0.0]),
    ([40.0, 40.0, 0.0, 0.0], [5000.0, 30.0], [10.0, 0.0]),
    ([-120.0, 250.0, -3.0, -4.0], [1000.0, -12.0], [8.0, 2.0]),
]


@pytest.mark.parametrize(("x", "u", "w"), STATES)
def test_forces_match_hand_arithmetic(x, u, w):
    m = Model()
    xd_hand, (fdx, fdz, flx, flz, frx, frz, om, c_l, c_d) = hand_xdot(x, u, w)
    np.testing.assert_allclose(m.xdot(x, u, w), xd_hand, rtol=1e-12, atol=1e-9)
    y = m.outputs(x, u, w)
    for name, ref in (("F_drag_x", fdx), ("F_drag_z", fdz), ("F_lift_x", flx),
                      ("F_lift_z", flz), ("F_rope_x", frx), ("F_rope_z", frz),
                      ("Omega", om), ("Cl", c_l), ("Cd", c_d)):
        assert y[name] == pytest.approx(ref, rel=1e-10, abs=1e-8), name
    lr = math.hypot(x[0], x[1])
    assert y["l_r"] == pytest.approx(lr)
    assert y["v_r"] == pytest.approx((x[0] * x[2] + x[1] * x[3]) / lr)
    assert y["P"] == pytest.approx(u[0] * y["v_r"])
    assert y["F_r_abm"] == pytest.approx(math.hypot(frx, frz))


def test_coefficient_checks_quoted_by_the_spec():
    assert float(cl(7.0)) == pytest.approx(7.59, abs=0.01)
    assert float(cd(7.0)) == pytest.approx(3.09, abs=0.01)
    om = np.linspace(0, 7, 70001)
    assert om[np.argmax(cl(om) - cd(om))] == pytest.approx(4.51, abs=0.01)
    assert om[np.argmax(np.hypot(cl(om), cd(om)))] == pytest.approx(5.3, abs=0.1)


def test_free_rise_at_buoyancy_minus_weight():
    p = SystemParams(w_rope=0.0)
    xd = Model(p).xdot([100.0, 200.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    assert xd[2] == 0.0
    assert xd[3] == pytest.approx((p.buoyancy_N - p.weight_N) / p.m_abm, rel=1e-12)


def test_mirror_symmetry():
    m = Model()
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = np.array([rng.uniform(50, 600), rng.uniform(40, 600), *rng.normal(0, 3, 2)])
        u = np.array([rng.uniform(0, 4e4), rng.uniform(-30, 30)])
        w = np.array([rng.uniform(3, 15), rng.uniform(-2, 2)])
        mir = np.array([-1, 1, -1, 1])
        a = m.xdot(x, u, w)
        b = m.xdot(x * mir, u * [1, -1], w * [-1, 1])
        np.testing.assert_allclose(b, a * mir, rtol=1e-12, atol=1e-9)


def test_lift_perpendicular_and_drag_parallel_to_relative_wind():
    m = Model()
    rng = np.random.default_rng(2)
    n = 200
    x = np.column_stack([rng.uniform(10, 700, n), rng.uniform(10, 700, n),
                         rng.normal(0, 5, (n, 2))])
    u = np.column_stack([rng.uniform(0, 5e4, n), rng.uniform(-40, 40, n)])
    w = np.column_stack([rng.uniform(2, 20, n), rng.normal(0, 2, n)])
    y = m.outputs(x, u, w)
    vr = w - x[:, 2:]
    lift = np.column_stack([y["F_lift_x"], y["F_lift_z"]])
    drag = np.column_stack([y["F_drag_x"], y["F_drag_z"]])
    scale = np.linalg.norm(lift, axis=1) * np.linalg.norm(vr, axis=1) + 1e-9
    assert np.max(np.abs(np.sum(lift * vr, axis=1)) / scale) < 1e-12
    cross = drag[:, 0] * vr[:, 1] - drag[:, 1] * vr[:, 0]
    assert np.max(np.abs(cross) / (np.linalg.norm(drag, axis=1) * np.linalg.norm(vr, axis=1))) \
        < 1e-12
    valid = y["Omega"] <= 7.0  # the coefficient maps' range (Cd turns negative past ~9.7)
    assert valid.sum() > 50
    assert np.all(np.sum(drag * vr, axis=1)[valid] > 0)  # drag along the relative wind
    # positive spin in wind along +x lifts upward
    assert m.outputs([100, 100, 0, 0], [0, 20], [10, 0])["F_lift_z"] > 0


def test_batch_equals_single_and_broadcasts():
    m = Model()
    xs = np.array([s[0] for s in STATES])
    us = np.array([s[1] for s in STATES])
    ws = np.array([s[2] for s in STATES])
    batch = m.xdot(xs, us, ws)
    for i in range(3):
        np.testing.assert_array_equal(batch[i], m.xdot(xs[i], us[i], ws[i]))
    yb = m.outputs(xs, us[0], ws[0])
    assert set(yb) == set(OUTPUT_NAMES) and yb["P"].shape == (3,)


def test_smooth_sign_agrees_away_from_zero_spin():
    m = Model()
    x, w = [300.0, 300.0, 1.0, 1.0], [10.0, 0.0]
    for spin in (-25.0, -2.0, 2.0, 25.0):
        np.testing.assert_allclose(m.xdot(x, [1e4, spin], w, smooth=True),
                                   m.xdot(x, [1e4, spin], w), rtol=1e-9)
    # at zero spin both give zero lift; the smooth one has a finite slope there
    _, _, B, _ = m.linearize(x, [1e4, 0.0], w, smooth=True)
    assert np.all(np.isfinite(B))


def test_jacobians_match_finite_differences():
    m = Model()
    x, u, w = np.array([300.0, 400.0, 2.0, 1.0]), np.array([2e4, 25.0]), np.array([10.0, 0.5])
    _, A, B, Bw = m.linearize(x, u, w, smooth=True)
    for J, arg, k in ((A, x, 0), (B, u, 1), (Bw, w, 2)):
        for j in range(len(arg)):
            h = 1e-6 * max(1.0, abs(arg[j]))
            args_p = [x.copy(), u.copy(), w.copy()]
            args_m = [x.copy(), u.copy(), w.copy()]
            args_p[k][j] += h
            args_m[k][j] -= h
            fd = (m.xdot(*args_p, smooth=True) - m.xdot(*args_m, smooth=True)) / (2 * h)
            np.testing.assert_allclose(J[:, j], fd, rtol=1e-5, atol=1e-6)


def test_linearize_returns_the_documented_shapes_at_one_point():
    """``xdot`` came back as (4, 1) next to the documented (4,)."""
    m = Model()
    x, u, w = [300.0, 400.0, 2.0, 1.0], [2e4, 25.0], [10.0, 0.5]
    xdot, A, B, Bw = m.linearize(x, u, w)
    assert (xdot.shape, A.shape, B.shape, Bw.shape) == ((4,), (4, 4), (4, 2), (4, 2))
    np.testing.assert_allclose(xdot, m.xdot(x, u, w, smooth=True), rtol=1e-12)
    # a batch of one row is that point
    one = m.linearize(np.atleast_2d(x), u, w)
    for a, b in zip(one, (xdot, A, B, Bw), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("arg", ["x", "u", "wind"])
def test_linearize_refuses_a_batch_instead_of_using_its_first_row(arg):
    m = Model()
    args = {"x": [300.0, 400.0, 2.0, 1.0], "u": [2e4, 25.0], "wind": [10.0, 0.5]}
    args[arg] = np.vstack([args[arg], args[arg]])
    with pytest.raises(ValueError, match=rf"Model.linearize: {arg} has 2 rows.*one point"):
        m.linearize(args["x"], args["u"], args["wind"])


@pytest.mark.parametrize(
    ("x", "u", "w", "needle"),
    [
        ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0], [10.0, 0.0], "winch"),
        ([10.0, 10.0, 0.0, 0.0], [0.0, 0.0], [float("nan"), 0.0], "wind"),
        ([10.0, 10.0, 0.0], [0.0, 0.0], [10.0, 0.0], "shape"),
        ([10.0, 10.0, 0.0, 0.0], [np.inf, 0.0], [10.0, 0.0], "u"),
    ],
)
def test_bad_numeric_input_is_a_clear_error(x, u, w, needle):
    with pytest.raises(ValueError, match=needle):
        Model().xdot(x, u, w)


def test_the_added_mass_dynamics_put_the_same_forces_on_the_larger_mass():
    """``dynamics(with_added_mass=True)``: the model's net force (its outputs ``F_net_*``)
    over the ABM's mass plus ``rho pi r^2 l`` (238 kg for the study's cylinder)."""
    m = Model()
    p = m.params
    m_a = p.rho_air * math.pi * p.r_cyl**2 * p.l_cyl
    assert p.displaced_air_mass_kg == pytest.approx(m_a, rel=1e-15)
    assert 230.0 < m_a < 245.0
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(100, 600, 8), rng.uniform(50, 500, 8),
                         rng.uniform(-5, 5, 8), rng.uniform(-5, 5, 8)])
    u = np.column_stack([rng.uniform(0, 5e4, 8), rng.uniform(-30, 30, 8)])
    w = np.column_stack([rng.uniform(5, 15, 8), rng.uniform(-1, 1, 8)])
    f = m.dynamics(True, with_added_mass=True)
    y = m.outputs(x, u, w, smooth=True)
    for k in range(8):
        xd = np.asarray(f(x[k], u[k], w[k], p.vector())).ravel()
        np.testing.assert_allclose(xd[:2], x[k, 2:], rtol=0, atol=0)
        np.testing.assert_allclose(xd[2:], [y["F_net_x"][k] / (p.m_abm + m_a),
                                            y["F_net_z"][k] / (p.m_abm + m_a)], rtol=1e-12)
    # the study's model: the ABM's mass alone
    np.testing.assert_allclose(m.xdot(x, u, w, smooth=True)[:, 2],
                               y["F_net_x"] / p.m_abm, rtol=1e-12)
