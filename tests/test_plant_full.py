"""Full truth plant: exact reduction to the model and each effect doing what it claims."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magnus_mpc.params import SystemParams
from sim.plant import Plant, PlantConfig
from sim.truth import TRUTH_OUTPUTS, TruthConfig, TruthPlant, WinchDriveParams

X0 = np.array([40.0, 40.0, 0.0, 0.0])
WIND = np.array([10.0, 0.0])
ALL_OFF = {k: False for k in TruthConfig.SWITCHES}
Y = {k: i for i, k in enumerate(TRUTH_OUTPUTS)}


def _u(t: float) -> np.ndarray:
    return np.array([3000.0 + 2000.0 * math.sin(0.3 * t), 30.0 + 10.0 * math.sin(0.2 * t)])


def _only(**on: bool) -> TruthConfig:
    return TruthConfig(**{**ALL_OFF, **on})


def test_all_effects_off_is_exactly_the_model_plant():
    p, tp = Plant(), TruthPlant(config=TruthConfig.model_only())
    p.reset(X0)
    tp.reset(X0)
    for _ in range(6000):  # 60 s, reel-out with varying force and spin
        u = _u(p.t)
        p.step(u, WIND)
        tp.step(u, WIND)
    assert p.x[0] > 400.0  # it flew somewhere
    np.testing.assert_array_equal(tp.x, p.x)
    assert tp.t == p.t


def test_negative_force_clipped_like_plant():
    p, tp = Plant(), TruthPlant(config=TruthConfig.model_only())
    p.reset(X0)
    tp.reset(X0)
    ev_p = p.step(np.array([-100.0, 20.0]), WIND)
    ev_t = tp.step(np.array([-100.0, 20.0]), WIND)
    assert [e.kind for e in ev_t] == [e.kind for e in ev_p] == ["negative_force_request"]
    np.testing.assert_array_equal(tp.x, p.x)


def test_added_mass_scales_the_acceleration():
    cfg_on = TruthConfig(**{**ALL_OFF, "added_mass": True}, plant=PlantConfig(rate_hz=10_000))
    cfg_off = TruthConfig(**ALL_OFF, plant=PlantConfig(rate_hz=10_000))
    a = []
    for cfg in (cfg_on, cfg_off):
        tp = TruthPlant(config=cfg)
        tp.reset(X0)
        tp.step(np.array([1000.0, 20.0]), WIND)
        a.append(tp.x[2:4] / tp.dt)
    sp = SystemParams()
    m_a = sp.rho_air * math.pi * sp.r_cyl**2 * sp.l_cyl
    assert m_a == pytest.approx(238.4, abs=0.1)
    # one 0.1 ms step: the aerodynamic forces change with the velocity gained, O(dt) ~ 2e-3
    np.testing.assert_allclose(a[0] / a[1], sp.m_abm / (sp.m_abm + m_a), rtol=3e-3)


def test_winch_drive_rate_limit_bandwidth_and_force_limit():
    # hardware speed limits out of the way: this test is about the force response
    wide = WinchDriveParams(v_hw_min_m_s=-90.0, v_hw_max_m_s=90.0)
    tp = TruthPlant(config=TruthConfig(**{**ALL_OFF, "winch_drive": True}, winch=wide))
    tp.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    wp = tp.config.winch
    F = []
    for _ in range(100):
        tp.step(np.array([20_000.0, 30.0]), WIND)
        F.append(tp.output("F_winch"))
    F = np.array(F)
    t = tp.dt * np.arange(1, 101)
    assert np.all(F <= wp.rate_N_s * t + 1e-6)  # rate limit
    assert F[9] == pytest.approx(wp.rate_N_s * 0.1, rel=0.02)  # rate-limited at first
    assert F[-1] == pytest.approx(20_000.0, rel=1e-3)  # settles at the set-point
    for _ in range(200):
        tp.step(np.array([90_000.0, 30.0]), WIND)
    assert tp.output("F_winch") == pytest.approx(wp.F_max_N, rel=1e-6)  # motor rating


def test_hardware_speed_limit_holds_the_drum_speed():
    # zero force set-point with lift: the rope runs away in the model; the drive brakes
    u = np.array([0.0, 35.0])
    vmax = {}
    strong = WinchDriveParams(F_max_N=1e6)
    for name, cfg in (("model", TruthConfig.model_only()),
                      ("drive", TruthConfig(**{**ALL_OFF, "winch_drive": True}, winch=strong))):
        tp = TruthPlant(config=cfg)
        tp.reset(np.array([200.0, 200.0, 0.0, 0.0]))
        v = []
        for _ in range(1500):
            tp.step(u, WIND)
            v.append(tp.output("v_d"))
        vmax[name] = max(v)
    assert vmax["model"] > 8.0
    assert vmax["drive"] < tp.config.winch.v_hw_max_m_s + 0.05  # held at the hardware limit


@pytest.mark.parametrize("extra", [{}, {"drum_inertia": True}, {"rope_elasticity": True},
                                   {"rope_elasticity": True, "drum_inertia": True}])
@pytest.mark.parametrize(("u", "side"), [((0.0, 30.0), "out"), ((50_000.0, 0.0), "in")])
def test_drum_speed_held_at_the_hardware_limits(extra, u, side):
    # a motor strong enough to hold any speed here (its rating is tested above)
    strong = WinchDriveParams(F_max_N=1e6)
    tp = TruthPlant(config=TruthConfig(**{**ALL_OFF, "winch_drive": True, **extra},
                                       winch=strong))
    tp.reset(np.array([300.0, 300.0, 0.0, 0.0]), u0=np.array([5000.0, u[1]]))
    wp = tp.config.winch
    v = []
    wind = np.array([12.0, 0.0]) if side == "out" else WIND  # enough lift to run away
    for _ in range(1000):
        tp.step(np.array(u), wind)
        v.append(tp.output("v_d"))
        if tp.terminated:
            break
    v = np.array(v)
    assert not tp.terminated
    lim = wp.v_hw_max_m_s if side == "out" else wp.v_hw_min_m_s
    beyond = np.nonzero(np.abs(v - lim) < 1e-3)[0]
    assert beyond.size, "the drum never reached its limit: the test does not test it"
    # the limiter makes the speed approach the limit exponentially: never past it (to
    # rounding), and held there once reached
    assert np.all(v <= lim + 1e-6) if side == "out" else np.all(v >= lim - 1e-6)
    i0 = beyond[0]
    np.testing.assert_allclose(v[i0:], lim, atol=1e-3)


def test_spin_drive_acceleration_and_speed_limits():
    tp = TruthPlant(config=_only(spin_drive=True))
    tp.reset(X0, u0=np.array([2000.0, 0.0]))
    sp = tp.config.spin
    w = []
    for _ in range(300):
        tp.step(np.array([2000.0, 30.0]), WIND)
        w.append(tp.output("w_cyl"))
    t = tp.dt * np.arange(1, 301)
    assert np.all(np.array(w) <= sp.accel_max_rad_s2 * t + 1e-9)
    assert w[99] == pytest.approx(5.0, rel=1e-6)  # accel-limited: 5 rad/s^2 for 1 s
    for _ in range(2000):
        tp.step(np.array([2000.0, 90.0]), WIND)
    assert tp.output("w_cyl") == pytest.approx(sp.w_max_rad_s, rel=1e-6)


def test_elastic_rope_tension_and_stretch():
    tp = TruthPlant(config=_only(rope_elasticity=True, drum_inertia=True, winch_drive=True))
    tp.reset(np.array([300.0, 300.0, 0.0, 0.0]), u0=np.array([8000.0, 30.0]))
    for _ in range(500):
        tp.step(np.array([8000.0, 30.0]), WIND)
    x, z, vx, vz, _, _, v_d, L_u = tp.X
    rp = tp.config.rope
    l_r = math.hypot(x, z)
    v_r = (x * vx + z * vz) / l_r
    k = rp.EA_N / L_u
    c = 2 * rp.damping_ratio * math.sqrt(k * SystemParams().m_abm)
    T = max(k * (l_r - L_u) + c * (v_r - v_d), 0.0)
    assert tp.output("F_winch") == pytest.approx(T, rel=1e-9)
    # the encoder's paid-out length is shorter than the ABM's distance by the stretch T L / EA
    assert l_r - tp.output("L_paid") == pytest.approx(T * L_u / rp.EA_N, rel=0.05)
    # a slack rope (paid out beyond the distance) carries no force
    Xs = tp.X.copy()
    Xs[7] = l_r + 1.0
    Xs[6] = v_r
    tp.reset(Xs)
    tp.step(np.array([0.0, 30.0]), WIND)
    assert tp.output("F_winch") == 0.0


def test_drum_inertia_with_rigid_rope():
    tp = TruthPlant(config=_only(drum_inertia=True))
    tp.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    md = tp.config.winch.m_drum_kg
    vr, T, Fm = [], [], []
    for _ in range(300):
        tp.step(np.array([5000.0, 10.0]), WIND)
        vr.append(tp.output("v_r"))
        T.append(tp.output("F_winch"))
        Fm.append(tp.output("F_motor"))
    vr, T, Fm = map(np.array, (vr, T, Fm))
    acc = np.gradient(vr, tp.dt)
    # T - F_motor = m_drum dv_r/dt (the drum is accelerated by the rope)
    assert np.min(T) > 0.0  # taut all along (a rigid rope cannot model the drum overrunning)
    assert np.max(np.abs(T - Fm)) > 5000.0
    sl = slice(5, 295)  # central differences
    assert np.max(np.abs((T - Fm)[sl] - md * acc[sl])) < 2e-3 * np.max(np.abs(T - Fm))


def test_rope_drag_force_matches_the_analytic_moment():
    # ABM at rest at 45 deg, horizontal wind U: normal wind on the rope U sin(45), uniform
    # along it; lumped at the ABM with lever s/l: F = 1/2 * 1/2 rho cd d l (U sin45)^2.
    rate = 10_000
    acc = []
    for cfg in (_only(rope_drag=True), _only()):
        tp = TruthPlant(config=TruthConfig(**{**ALL_OFF, "rope_drag": cfg.rope_drag},
                                           plant=PlantConfig(rate_hz=rate)))
        tp.reset(np.array([300.0, 300.0, 0.0, 0.0]))
        tp.step(np.array([0.0, 0.0]), WIND)
        acc.append(tp.x[2:4] * rate)
    sp = SystemParams()
    rp = TruthConfig().rope
    l_r = 300.0 * math.sqrt(2.0)
    vn = 10.0 * math.sin(math.pi / 4)
    F = 0.5 * 0.5 * sp.rho_air * rp.cd * rp.diameter_m * l_r * vn**2
    expect = F * np.array([math.sin(math.pi / 4), -math.cos(math.pi / 4)])  # normal, downwind
    np.testing.assert_allclose((acc[0] - acc[1]) * sp.m_abm, expect, rtol=2e-3)


def test_full_plant_flies_and_reports_ground_contact():
    tp = TruthPlant()
    tp.reset(np.array([100.0, 60.0, 0.0, 0.0]), u0=np.array([3000.0, 0.0]))
    events = []
    for _ in range(3000):
        events += tp.step(np.array([3000.0, -20.0]), WIND)  # reversed spin: lift points down
        if tp.terminated:
            break
    assert tp.terminated
    assert events[-1].kind == "ground_contact" and events[-1].terminal


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="x0"):
        TruthPlant().reset(np.zeros(5))
    with pytest.raises(ValueError, match="winch_drve"):
        TruthConfig.from_dict({"winch_drve": True})
    with pytest.raises(ValueError, match=r"plant.rope: unknown key.*EA"):
        TruthConfig.from_dict({"rope": {"EA": 1.0}})
    with pytest.raises(ValueError, match="tau_s"):
        TruthConfig.from_dict({"spin": {"tau_s": -1.0}})
    with pytest.raises(ValueError, match="added_mass"):
        TruthConfig(added_mass=1)  # type: ignore[arg-type]
