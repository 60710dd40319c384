"""The MPC's cylinder-drive model and its turbulence-scheduled economic term."""

import math
from dataclasses import replace

import numpy as np
import pytest

from magnus_mpc.cli.stack import build_stack
from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.control.reference_cache import tracking_reference
from magnus_mpc.params import Limits
from sim.closed_loop import run
from sim.scenarios import get_scenario
from sim.truth import TruthConfig

TAU, ACC = 0.3, 5.0


@pytest.fixture(scope="module")
def reference():
    return tracking_reference()


@pytest.fixture(scope="module")
def driven(reference):
    return MPCController(reference, config=MPCConfig(spin_drive_tau_s=TAU,
                                                      spin_drive_accel_max=ACC))


def _euler(w0: float, u: float, h: float, n: int = 20000) -> tuple[float, float]:
    """Independent fine integration of dw/dt = clip((u - w) / tau, -a, a)."""
    dt, w, total = h / n, w0, 0.0
    for _ in range(n):
        w_new = w + dt * min(max((u - w) / TAU, -ACC), ACC)
        total += 0.5 * (w + w_new) * dt
        w = w_new
    return w, total / h


@pytest.mark.parametrize(("w0", "u", "h"), [(10.0, 10.5, 0.02), (10.0, 9.0, 0.1),
                                            (20.0, 30.0, 0.02), (5.0, -5.0, 0.05)])
def test_drive_response_matches_an_independent_integration(driven, w0, u, h):
    w, mean = driven.guard.drive.response(w0, u, h)
    w_ref, mean_ref = _euler(w0, u, h)
    assert w == pytest.approx(w_ref, abs=2e-3)
    assert mean == pytest.approx(mean_ref, abs=2e-3)


def test_spin_command_inverts_the_drive(driven):
    """In the drive's linear range the command lands the spin on the target in one period."""
    w0, target, h = 12.0, 12.08, 0.02
    cmd = driven.guard.drive.command(target, w0, h)
    assert abs(cmd - w0) <= ACC * TAU  # inside the linear range: no acceleration limit
    assert _euler(w0, cmd, h)[0] == pytest.approx(target, abs=1e-4)
    # asking for the drive's full acceleration is not clipped by the plan's bound
    assert driven.config.plan_spin_rate_max == pytest.approx(0.9 * ACC)


def test_econ_weight_follows_the_estimated_turbulence(reference):
    cfg = MPCConfig(w_econ=30.0, econ_sigma_lo=0.25, econ_sigma_hi=0.75)
    mpc = MPCController(reference, config=cfg)
    for _ in range(3000):
        mpc._observe_wind(np.array([10.0, 0.0]))
    assert mpc.turbulence_m_s == 0.0 and mpc.econ_weight == 0.0
    rng = np.random.default_rng(1)
    for _ in range(20000):  # 400 s of white wind, 0.5 m/s per component
        mpc._observe_wind(np.array([10.0, 0.0]) + 0.5 * rng.standard_normal(2))
    sigma = mpc.turbulence_m_s
    assert sigma == pytest.approx(0.5 * math.sqrt(2.0), rel=0.1)
    assert mpc.econ_weight == pytest.approx(30.0 * (sigma - 0.25) / 0.5, rel=1e-9)
    with pytest.raises(ValueError, match="econ_sigma_hi"):
        MPCConfig(econ_sigma_lo=0.5, econ_sigma_hi=0.4)


def test_stack_takes_the_drive_from_the_scenario():
    sc = get_scenario("calm")
    cfg = build_stack("mpc", "truth", sc).controller.config
    assert cfg.spin_drive_tau_s == sc.plant.spin.tau_s
    assert cfg.spin_drive_accel_max == sc.plant.spin.accel_max_rad_s2
    bare = build_stack("mpc", "truth", sc.with_(plant=TruthConfig.model_only()))
    assert not bare.controller.config.has_spin_drive


def test_the_stack_drops_the_drum_damper_on_a_plant_without_the_drum_rope_mode():
    """On the bare model plant the drum's speed is the rope's: the damper had only the
    UKF's error to act on, and turbulent-10 (30 s, seed 0) oscillated to 61.0 kN of rope
    force with it, 49.4 kN without. The automatic damper is dropped there, also under
    settings that change other fields (a tuning file); a damping given is kept."""
    from magnus_mpc.control.mpc import DRUM_DAMPING_N_S_M

    sc = get_scenario("turbulent-10").with_(duration_s=30.0)
    assert build_stack("mpc", "ukf", sc).controller.config.effective_drum_damping == \
        DRUM_DAMPING_N_S_M
    bare = sc.with_(plant=TruthConfig.model_only())
    tuned = build_stack("mpc", "ukf", bare, mpc_config=MPCConfig(q_position=3.0))
    assert tuned.controller.config.effective_drum_damping == 0.0
    peaks = {}
    for damping in (None, DRUM_DAMPING_N_S_M):  # automatic, or the damper given
        st = build_stack("mpc", "ukf", bare, mpc_config=MPCConfig(drum_damping=damping))
        assert st.controller.config.effective_drum_damping == (damping or 0.0)
        r = run(st.controller, scenario=bare, estimator=st.estimator, seed=0, x0=st.x0)
        peaks[damping] = float(np.max(r.outputs["F_r_abm"]))
    limit = Limits().F_r_max
    assert peaks[None] <= limit
    assert peaks[DRUM_DAMPING_N_S_M] > limit + 5000.0


def test_drive_model_recovers_the_power_a_lagging_spin_drive_costs(reference):
    """Calm wind, the truth plant with only its spin drive (tau 0.3 s, 5 rad/s^2): the
    MPC that models the drive keeps the power an MPC blind to it loses (measured over
    280 s: 98.9 % against 65 % of the reference)."""
    sc = get_scenario("calm")
    sc = sc.with_(plant=replace(TruthConfig.model_only(), spin_drive=True))
    dur = 2 * reference.cycle_time_s + 5.0
    x0 = reference.at(0.0)[0]
    aware = build_stack("mpc", "truth", sc).controller
    blind = MPCController(reference, config=MPCConfig())
    ra = run(aware, scenario=sc, x0=x0, duration_s=dur)
    rb = run(blind, scenario=sc, x0=x0, duration_s=dur)
    ref = reference.average_power_W
    assert ra.metrics.average_power_W >= 0.97 * ref  # over whole cycles
    # the blind MPC falls so far behind that it may not close two cycles: compare the
    # mean power over the whole (equal) run instead
    mean_a = ra.metrics.energy_J / ra.duration_s
    mean_b = rb.metrics.energy_J / rb.duration_s
    assert mean_b <= 0.85 * mean_a
    lo, hi = ra.metrics.rope_speed_range_m_s
    assert lo >= -6.1 and hi <= 4.1
    assert ra.metrics.max_rope_force_N <= 50_500.0


def test_force_cap_backs_off_with_the_estimated_turbulence(reference):
    """The guard's rope-force cap sits ``force_margin_per_sigma * sigma`` below the rope
    strength (checked against the rope's own geometry, ``max_winch_force``)."""
    from magnus_mpc.control.winch import max_winch_force
    from magnus_mpc.params import Limits

    mpc = MPCController(reference, config=MPCConfig(force_margin_per_sigma=2000.0))
    x, u = reference.at(20.0)
    wind = np.array([10.0, 0.0])
    demand = np.array([80_000.0, u[1]])  # far above what the rope may take
    mpc._wind_mean, mpc._wind_var = wind.copy(), np.zeros(2)
    F_calm = mpc._inner_loop(20.0, x, demand, wind, track=False)[0]
    mpc._wind_var = np.array([0.5, 0.5])  # sigma = 1 m/s
    F_turb = mpc._inner_loop(20.0, x, demand, wind, track=False)[0]
    lim = Limits()
    w_rope = mpc.model.params.w_rope
    x_end = x[:2] + x[2:] * mpc.dt
    expect = min(max_winch_force(x, lim.F_r_max - 2000.0, w_rope),
                 max_winch_force(np.r_[x_end, x[2:]], lim.F_r_max - 2000.0, w_rope))
    assert F_turb == pytest.approx(expect, rel=1e-9)
    assert F_calm - F_turb == pytest.approx(2000.0, abs=100.0)


def test_light_wind_reference_is_within_the_drives_reach():
    """At 6 m/s the free optimum dives with negative lift and reverses the spin at the
    bottom (below -20 rad/s to above +20); on the full plant (5 rad/s^2 drive) the stack
    re-optimizes it with the spin acceleration bounded at 0.8 x 5 rad/s^2 and 12 m more
    altitude margin, and the MPC then holds the 32 m altitude limit (perfect state, 200 s;
    with the free optimum it sank to 13 m). At 10 m/s (spin stays positive) the reference
    is the free one."""
    from magnus_mpc.cli.stack import REFERENCE_SPIN_RATE_FRACTION
    from magnus_mpc.site import WindProfile

    base = get_scenario("calm")
    sc6 = base.with_(duration_s=200.0, wind=replace(base.wind, profile=WindProfile(6.0)))
    free = tracking_reference(wind=WindProfile(6.0))
    w = np.asarray(free.u)[:, 1]
    assert w.min() < -20.0 and w.max() > 20.0
    st = build_stack("mpc", "truth", sc6)
    t = np.linspace(0.0, st.reference.cycle_time_s, 4001)
    ws = st.reference.at(t)[1][:, 1]
    rate = np.abs(np.diff(ws)) / np.diff(t)
    assert rate.max() <= REFERENCE_SPIN_RATE_FRACTION * 5.0 * 1.02
    assert np.asarray(st.reference.x)[:, 1].min() >= 32.0 + 12.0 - 0.5
    r = run(st.controller, scenario=sc6, x0=st.x0)
    assert r.metrics.min_altitude_m >= 32.0
    assert r.metrics.cycles >= 1
    st10 = build_stack("mpc", "truth", base)
    assert np.array_equal(np.asarray(st10.reference.x), np.asarray(tracking_reference().x))


def test_light_wind_reference_keeps_more_altitude_at_a_turbulent_site():
    """The light-wind reference's altitude margin grows with the site's turbulence: at
    8 m/s and intensity 0.20 (sigma_u 1.6 m/s) 12 + 10 x 1.6 = 28 m, so the cycle's bottom
    sits 28 m above the 32 m limit, 16 m higher than in calm air (in the 200-run campaign's
    8 m/s cells a 12 m cycle took the ABM below 32 m in 33 of 40 runs, down to 20.0 m)."""
    from magnus_mpc.cli.stack import _site_sigma_u, light_wind_altitude_margin

    base = get_scenario("turbulent-10")
    wind = replace(base.wind, profile=replace(base.wind.profile, speed_m_s=8.0),
                   turbulence=replace(base.wind.turbulence, intensity=0.2))
    sc = base.with_(wind=wind)
    sigma_u = _site_sigma_u(sc)
    assert sigma_u == pytest.approx(1.6, rel=0.02)
    assert light_wind_altitude_margin(sigma_u) == 28.0
    calm = base.with_(wind=replace(wind, turbulence=replace(wind.turbulence, intensity=0.0)))
    assert _site_sigma_u(calm) == 0.0
    z_turb = np.asarray(build_stack("mpc", "truth", sc).reference.x)[:, 1].min()
    z_calm = np.asarray(build_stack("mpc", "truth", calm).reference.x)[:, 1].min()
    assert z_turb >= 32.0 + 28.0 - 0.5
    assert 32.0 + 12.0 - 0.5 <= z_calm < z_turb - 10.0


def test_no_negative_spin_near_the_ground_on_a_cycle_that_never_reverses_it(reference):
    """``MPCConfig.spin_floor_*``: on the 10 m/s cycle (its spin stays positive) the winch
    loop and the QP allow down to ``-spin_bound * clip((z_e - z_min - 50) / 100, 0, 1)``,
    ``z_e = z + 3 s * min(v_z, 0)``; with ``spin_floor_ramp_m = inf`` (no floor) the same
    demand goes through (but where its pull passes the rope strength: the guard sheds spin
    of either sign). A reversing cycle (the free 6 m/s optimum) has no floor."""
    from magnus_mpc.control.tracking import reverses_spin
    from magnus_mpc.site import WindProfile

    c = MPCConfig()
    mpc = MPCController(reference, config=c)
    free = MPCController(reference, config=MPCConfig(spin_floor_ramp_m=math.inf))
    assert not reverses_spin(mpc.table.u[:, 1]) and mpc.guard.floored and not free.guard.floored
    assert not MPCController(tracking_reference(wind=WindProfile(6.0))).guard.floored
    w_max, z_min = min(mpc.limits.w_cyl_max, c.spin_bound), mpc.limits.z_min
    wind = np.array([12.0, 0.0])
    for m in (mpc, free):
        m._wind_mean, m._wind_var = wind.copy(), np.zeros(2)
    demand = np.array([20_000.0, -20.0])
    for z, vz in ((52.0, 0.0), (150.0, -20.0), (200.0, -20.0), (600.0, 0.0)):
        x = np.array([math.sqrt(400.0**2 - min(z, 399.0)**2), z, -3.0, vz])
        f = min(max((z + 3.0 * min(vz, 0.0) - z_min - 50.0) / 100.0, 0.0), 1.0)
        w = mpc._inner_loop(10.0, x, demand, wind, track=False)[1]
        assert w == pytest.approx(max(-20.0, -w_max * f), abs=1e-9), (z, vz)
        F_free, w_free, _ = free._inner_loop(10.0, x, demand, wind, track=False)
        if (z, vz) != (150.0, -20.0):
            assert w_free == -20.0
        else:  # diving at 20 m/s, -20 rad/s pulls 62 kN: past the strength, the guard sheds
            cap = free.guard.winch.force_cap(x.tolist(), free.limits.F_r_max,
                                             free.limits.F_rw_max, free.guard.dt)
            assert free.guard.winch.force(x, -20.0, wind, 0.0) > cap + 10_000.0
            assert F_free == pytest.approx(cap) and -20.0 < w_free < -19.0
    # the QP at a reel-in state moved down to 60 m / 120 m (fresh controllers)
    from magnus_mpc.control.qp import _SU

    plans = {}
    for z, w_last in ((60.0, 2.0), (120.0, -6.0)):
        for ramp in (c.spin_floor_ramp_m, math.inf):
            m = MPCController(reference, config=MPCConfig(spin_floor_ramp_m=ramp))
            m._wind_mean, m._wind_var = wind.copy(), np.zeros(2)
            x, u = m.table.at(np.array([250.0]))
            l_r = float(np.hypot(*x[0, :2]))
            xz = np.array([math.sqrt(l_r**2 - z**2), z, x[0, 2], x[0, 3]])
            m.restart(u_last=np.array([u[0, 0], w_last]), w_actual=w_last)
            if m.solve(250.0, xz, wind).action == "rejected":
                continue
            plans[(z, ramp)] = m._plan_u[:, 1].copy()
            if m.guard.floored:
                lo = m.qp._l[m.qp._row_ubox + 1:m.qp._row_ubox + 2 * m.N:2] * _SU[1]
                reach = w_last + np.cumsum(m.qp._rate_step[1::2]) * _SU[1]  # spin rate limit
                assert np.allclose(lo, np.minimum(m.guard.spin_floor(xz), reach))
                assert np.all(plans[(z, ramp)] >= lo - 0.2)  # OSQP at its 1e-3 tolerances
    assert (60.0, c.spin_floor_ramp_m) in plans and (120.0, c.spin_floor_ramp_m) in plans
    # unfloored the plan reverses the spin to -10 rad/s; floored it stops where the rate
    # limit from -6 rad/s reaches
    assert plans[(120.0, math.inf)].min() < -9.0 < -5.5 < plans[(120.0, 100.0)].min()


def test_the_gusty_16_m_s_campaign_run_that_hit_the_ground_holds_its_altitude():
    """The 200-run campaign's run at 16 m/s, intensity 0.20, seed 3 (MPC + UKF, 600 s):
    without the spin floor (``spin_floor_ramp_m = inf``) the ABM hits the ground at
    372.9 s, at the end of a reel-in from 148 m in gusts of 19-25 m/s, its spin between
    -0.1 and -6.0 rad/s over the last 9 s; with the floor the run flies its 600 s and stays
    above the 32 m limit (33.9 m). (Seed 1 hit the ground at 380.3 s without the floor
    while the UKF read the anemometer at turbulent-10's noise, the MPC commanding -8 to
    -10.5 rad/s 40-50 m up; with the noise scaled to the site's turbulence it no longer
    does, floor or not.)"""
    from magnus_mpc.cli.campaign import preset_path
    from sim.campaign import CampaignSpec, execute_run

    spec = CampaignSpec.from_toml(preset_path("campaign-200"))
    rs = next(r for r in spec.runs() if r.wind_speed_m_s == 16.0
              and r.turbulence_intensity == 0.2 and r.seed_index == 3)
    row = execute_run(rs, build_stack)
    assert row["status"] == "ok" and row["terminated_early"] is False, row["events"]
    assert row["min_altitude_m"] >= 32.0


def test_the_reference_speed_margin_backs_the_tracking_reference_off_the_rope_speed_limits():
    """``build_stack(..., reference_speed_margin=0.4)`` optimizes the turbulent-10 tracking
    reference 0.4 m/s inside both rope-speed limits (the default 0.1 m/s), and the tighter
    cycle harvests less (measured: 84.3 against 89.6 kW); a bad margin names the argument."""
    stacks = {}

    def speed_range_and_power(margin):
        stacks[margin] = st = build_stack("mpc", "truth", get_scenario("turbulent-10"),
                                          reference_speed_margin=margin)
        x = np.asarray(st.reference.x)
        v_r = (x[:, 0] * x[:, 2] + x[:, 1] * x[:, 3]) / np.hypot(x[:, 0], x[:, 1])
        return v_r.min(), v_r.max(), st.reference.average_power_W

    lim = Limits()
    lo, hi, p = speed_range_and_power(0.4)
    lo0, hi0, p0 = speed_range_and_power(None)
    # the default reference rides along to judge the run by (the summary's nominal keys)
    assert stacks[None].nominal_reference is None
    assert stacks[0.4].nominal_reference.average_power_W == p0
    at_default = build_stack("mpc", "truth", get_scenario("turbulent-10"),
                             reference_speed_margin=0.1)  # the default's margin, given:
    assert at_default.nominal_reference is at_default.reference  # judged by itself
    assert lim.v_r_min + 0.4 - 1e-3 <= lo and hi <= lim.v_r_max - 0.4 + 1e-3
    assert hi0 > lim.v_r_max - 0.1 - 1e-3 and lo0 < lim.v_r_min + 0.1 + 1e-3  # the default
    assert hi > lim.v_r_max - 0.4 - 0.05  # the cycle still reels out at its (new) limit
    assert p < p0
    with pytest.raises(ValueError, match=r"reference_speed_margin = 3\.0"):
        build_stack("mpc", "truth", get_scenario("turbulent-10"), reference_speed_margin=3.0)


def test_the_rope_length_stop_does_not_throw_back_an_abm_whose_spin_follows_at_once():
    """MPC + UKF on turbulent-10's wind with the bare model as the plant (its spin is the
    command, its mass the model's 150 kg): near 800 m the rope-length stop brakes hard a
    few times. Braking at the cap with the spin shed at once threw the ABM back at up to
    -18 m/s by 161.5 s (the UKF's velocity lags such a reversal, so the brake held for
    four steps); braking no harder than stops the model's ABM within the step keeps the
    rope speed within the closed-loop issue's turbulent-10 band (measured -6.21 m/s)."""
    sc = get_scenario("turbulent-10")
    sc = replace(sc, plant=TruthConfig.model_only(sc.plant.plant))
    stack = build_stack("mpc", "ukf", sc)
    r = run(stack.controller, scenario=sc.build(0), estimator=stack.estimator, x0=stack.x0,
            duration_s=170.0)
    assert (r.control["rope_stop"] == 2.0).any()  # the hard stop acted
    assert r.outputs["v_r"].min() >= -6.5
    assert r.metrics.max_rope_length_m <= 800.0


def test_the_guard_sheds_a_negative_spin_that_pulls_the_abm_past_the_rope_strength(driven):
    """In a dive the relative wind comes from below and a negative spin pulls along the
    rope (here 51.8 kN at -20 rad/s, -20 kN at +10): the guard sheds it toward zero at the
    drive's limit, as it does a positive one. The state, wind and spin are the estimate's in
    the spin-drive-failure row of the fault matrix with the added-mass UKF, 61 s, where the
    guard shed only positive spin and the drum ran to 7.1 m/s at 57 kN."""
    g = driven.guard
    g.reset()
    x, wind, w_act = np.array([709.57, 218.75, 10.2, -15.24]), np.array([9.57, -0.21]), -20.28
    lim = g.limits
    v_r = float(x[:2] @ x[2:] / np.hypot(*x[:2]))
    cap = g.winch.force_cap(x.tolist(), lim.F_r_max, lim.F_rw_max, g.dt)
    # the premise: reeling out past the limit, the pull at this spin past the rope strength
    # and none at zero spin
    assert v_r > lim.v_r_max + 1.0
    assert g.winch.force(x, w_act, wind, 0.0) > cap > g.winch.force(x, 0.0, wind, 0.0)
    F, w_cmd, acted = g.step(x, np.array([44_000.0, -28.0]), wind, 0.0, w_act, None)
    assert acted and F == pytest.approx(cap)
    assert w_cmd > w_act + 15.0  # asks for about zero, not the plan's -28 rad/s
    w_next = g.drive.response(w_act, w_cmd, g.dt)[0]
    assert w_next == pytest.approx(w_act + ACC * g.dt, abs=1e-9)  # shed at the drive's limit


def test_the_rope_length_stop_sheds_the_spin_that_pulls_and_keeps_the_one_that_holds_back(
        driven):
    """The rope-length stop reckons with the spin that pulls. The dive of the test above,
    moved out toward the rope-length limit: there -20 rad/s pulls 51.8 kN and +10 rad/s
    holds the ABM back (-19.9 kN), where the stop used to count a negative spin as none
    and shed a positive one. Now the negative spin brings the stop in from 770 m (the
    stopping distance integrated with it shed at the drive's limit) and is shed by the hard
    stop; the positive one is kept."""
    g = driven.guard
    g.reset()
    x0, wind = np.array([709.57, 218.75, 10.2, -15.24]), np.array([9.57, -0.21])
    l0 = float(np.hypot(*x0[:2]))
    v_r = float(x0[:2] @ x0[2:] / l0)
    pull = {w: g.winch.force(x0, w, wind, 0.0) for w in (-20.28, 0.0, 10.0)}
    assert pull[-20.28] > 50e3 > pull[0.0] > 0.0 > pull[10.0]  # the premise

    def at(length: float) -> np.ndarray:
        x = x0.copy()
        x[:2] *= length / l0
        return x

    for length in (770.0, 780.0):  # the negative spin's stopping distance sets a ceiling
        ceiling, hard = g.rope_stop(at(length), v_r, length, -20.28, wind, 45e3)
        assert ceiling < v_r and not hard
        assert g.rope_stop(at(length), v_r, length, 0.0, wind, 45e3) == (math.inf, False)
        assert g.rope_stop(at(length), v_r, length, 10.0, wind, 45e3) == (math.inf, False)
    assert g.rope_stop(at(790.0), v_r, 790.0, -20.28, wind, 45e3)[1]
    assert not g.rope_stop(at(790.0), v_r, 790.0, 0.0, wind, 45e3)[1]
    for w_act, w_next in ((-20.28, -20.28 + ACC * g.dt), (10.0, 10.0)):
        g.reset()
        F, w_cmd, acted = g.step(at(799.6), np.array([44e3, w_act]), wind, 0.0, w_act, None)
        cap = g.winch.force_cap(at(799.6).tolist(), g.limits.F_r_max, g.limits.F_rw_max, g.dt)
        assert acted and g.stop_mode == 2.0 and F == pytest.approx(cap)  # brakes at the cap
        assert g.drive.response(w_act, w_cmd, g.dt)[0] == pytest.approx(w_next, abs=1e-9)


def test_linearized_along_the_prediction_the_mpc_keeps_its_cycle_after_a_rejected_solve():
    """``linearize_along = "prediction"`` linearizes along the last plan only while that
    plan is fresh (the last solve accepted); after a rejected solve, along the reference.
    Along the stale plan, shifted again at every solve, one rejection led to the next:
    turbulent-10 (UKF, full plant, seed 0, 120 s) had 745 of 1200 solves rejected and
    611 handed to the baseline law; measured now 26 rejected, none to the baseline."""
    sc = get_scenario("turbulent-10")
    st = build_stack("mpc", "ukf", sc, mpc_config=MPCConfig(linearize_along="prediction"))
    run(st.controller, scenario=sc.build(0), estimator=st.estimator, x0=st.x0,
        duration_s=120.0)
    n = st.controller.counts
    assert n["solves"] == 1200 and n["rejected"] < 60 and n["baseline"] == 0


def test_auto_linearizes_along_the_plan_only_in_turbulence(reference):
    """``linearize_along = "auto"``: in steady wind (perfect state: no estimated
    turbulence) the run is the reference mode's bit for bit; in turbulence every solve
    with a fresh plan and the turbulence estimate above ``econ_sigma_lo`` is linearized
    along the plan, and no solve below it."""
    runs = {}
    for along in ("auto", "reference", "prediction"):
        mpc = MPCController(reference, config=MPCConfig(linearize_along=along))
        runs[along] = run(mpc, duration_s=40.0, x0=reference.at(0.0)[0])
    np.testing.assert_array_equal(runs["auto"].u, runs["reference"].u)
    assert not np.array_equal(runs["prediction"].u, runs["reference"].u)  # the premise

    sc = get_scenario("turbulent-10")
    cfg = MPCConfig(linearize_along="auto", linearize_spin_gap=math.inf)
    st = build_stack("mpc", "truth", sc, mpc_config=cfg, envelope=None)
    mpc = st.controller
    seen: list[tuple[float, bool, bool]] = []  # (turbulence, fresh plan, along the plan)
    shifted = mpc._shifted_plan
    solve = mpc.solve

    def spy_shifted(t):
        seen[-1] = (seen[-1][0], seen[-1][1], True)
        return shifted(t)

    def spy_solve(t, x0, wind, *a, **k):
        fresh = mpc._plan_x is not None and mpc._shifted_in_row == 0
        seen.append((mpc.turbulence_m_s, fresh, False))
        return solve(t, x0, wind, *a, **k)

    mpc._shifted_plan, mpc.solve = spy_shifted, spy_solve
    run(mpc, scenario=sc.build(0), x0=st.x0, duration_s=60.0)
    lo = cfg.econ_sigma_lo
    above = [s for s in seen if s[0] > lo and s[1]]
    below = [s for s in seen if s[0] <= lo and s[1]]  # the first seconds' estimate
    assert len(seen) == 600 and len(above) > 500 and len(below) > 20  # measured 552, 33
    assert all(s[2] for s in above)
    assert not any(s[2] for s in below)
