"""The drum side of the winch loop: the readings that reach the controller, the MPC's
rope-mode damping and drum-speed guard, and what they do on the full plant."""

import math

import numpy as np
import pytest

from magnus_mpc.cli.stack import build_stack
from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.control.reference_cache import tracking_reference
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.estimation.ukf import UnscentedKalmanEstimator
from magnus_mpc.measurements import Measurement
from sim.closed_loop import run
from sim.scenarios import get_scenario


@pytest.fixture(scope="module")
def reference():
    return tracking_reference()


def test_ukf_passes_the_latest_winch_readings_and_drops_stale_ones():
    est = UnscentedKalmanEstimator()
    est.reset(np.array([300.0, 400.0, 2.0, 1.0]), np.array([10.0, 0.0]))
    u = np.array([30_000.0, 15.0])
    e = est.step(0.02, u, [Measurement("winch_speed", 0.02, np.array([3.21])),
                           Measurement("load_cell", 0.02, np.array([31_234.0]))])
    assert e.extra["v_d"] == 3.21 and e.extra["F_winch"] == 31_234.0
    e = est.step(0.04, u, [Measurement("winch_speed", 0.04, np.array([3.25])),
                           Measurement("winch_speed", 0.03, np.array([np.nan]))])
    assert e.extra["v_d"] == 3.25  # the non-finite sample is not a reading
    e = est.step(0.20, u, [])  # 0.16 s after the last samples: older than 0.1 s
    assert "v_d" not in e.extra and "F_winch" not in e.extra


def test_damping_adds_the_relative_drum_speed_after_the_rope_cap(reference):
    b = 3000.0
    mpc = MPCController(reference, config=MPCConfig(drum_damping=b))
    x, u = reference.at(45.0)  # reel-out, off the rope-speed limits
    wind = np.array([10.0, 0.0])
    mpc._wind_mean, mpc._wind_var = wind.copy(), np.zeros(2)
    v_r = float(x[:2] @ x[2:] / np.hypot(*x[:2]))
    assert -5.5 < v_r < 3.5
    F_hold = mpc.guard.winch.force(x, u[1], wind, 0.0)  # holds the rope speed: no guard acts
    for demand in (np.array([F_hold, u[1]]), np.array([80_000.0, u[1]])):  # free, capped
        F0 = mpc._inner_loop(45.0, x, demand, wind, track=False)[0]
        F1 = mpc._inner_loop(45.0, x, demand, wind, track=False, v_d=v_r + 0.2)[0]
        assert F1 - F0 == pytest.approx(b * 0.2, rel=1e-9)


def test_ukf_reports_the_age_of_its_velocity_fix():
    est = UnscentedKalmanEstimator()
    x0 = np.array([300.0, 400.0, 2.0, 1.0])
    est.reset(x0, np.array([10.0, 0.0]))
    u = np.array([30_000.0, 15.0])
    assert "velocity_fix_age_s" not in est.step(0.02, u, []).extra
    e = est.step(0.10, u, [Measurement("gnss_vel", 0.05, x0[2:] + 0.01)])
    assert e.extra["velocity_fix_age_s"] == pytest.approx(0.05, abs=1e-12)
    e = est.step(0.90, u, [Measurement("gnss_pos", 0.85, x0[:2] + 0.85 * x0[2:])])
    assert e.extra["velocity_fix_age_s"] == pytest.approx(0.85, abs=1e-12)  # position only


def test_damper_compares_the_drum_with_its_own_low_pass_without_a_velocity_fix(reference):
    """With the estimate's velocity fix older than ``damping_fix_age_s`` the damper's
    reference is the drum speed low-passed over ``damping_lowpass_s`` (first order, one
    step of ``dt_guard``), not the dead-reckoned rope speed; with a fresh fix it is the
    estimate's."""
    c = MPCConfig(damping_fix_age_s=1.0, damping_lowpass_s=0.5)
    mpc = MPCController(reference, config=c)
    x, _ = reference.at(45.0)

    def estimate(age):
        return Estimate(45.0, x, np.array([10.0, 0.0]), extra={"velocity_fix_age_s": age})

    assert mpc.guard.damper_reference(estimate(0.2), 3.0) is None
    a = mpc.dt / c.damping_lowpass_s
    assert mpc.guard.damper_reference(estimate(1.5), 3.5) == pytest.approx(3.0 + a * 0.5)
    for n in range(2, 30):
        v = mpc.guard.damper_reference(estimate(1.5), 3.5)
        assert v == pytest.approx(3.5 - 0.5 * (1.0 - a) ** n, rel=1e-12)
    assert mpc.guard.damper_reference(estimate(0.1), 3.5) is None  # the fix is back
    # the damping acts on the drum's speed relative to that reference
    wind = np.array([10.0, 0.0])
    mpc._wind_mean, mpc._wind_var = wind.copy(), np.zeros(2)
    F_hold = mpc.guard.winch.force(x, 0.0, wind, 0.0)
    demand = np.array([F_hold, 0.0])
    F0 = mpc._inner_loop(45.0, x, demand, wind, track=False)[0]
    F1 = mpc._inner_loop(45.0, x, demand, wind, track=False, v_d=2.2, v_abm=2.0)[0]
    assert F1 - F0 == pytest.approx(c.effective_drum_damping * 0.2, rel=1e-9)


def test_guard_holds_the_drum_speed_when_it_is_nearer_the_limit(reference):
    mpc = MPCController(reference, config=MPCConfig(drum_damping=0.0))
    x, u = reference.at(45.0)
    wind = np.array([10.0, 0.0])
    mpc._wind_mean, mpc._wind_var = wind.copy(), np.zeros(2)
    demand = np.array([0.6 * u[0], u[1]])
    v_r = float(x[:2] @ x[2:] / np.hypot(*x[:2]))
    F_abm = mpc._inner_loop(45.0, x, demand, wind, track=False)[0]
    assert mpc._inner_loop(45.0, x, demand, wind, track=False, v_d=v_r)[0] == F_abm
    # a drum running 0.5 m/s past the reel-out limit: the guard brakes with
    # m * gain * (v_d - (v_max - margin)) more than the force that holds the ABM's speed
    c, lim = mpc.config, mpc.limits
    F_hold = mpc.guard.winch.force(x, demand[1], wind, 0.0)
    over = mpc._inner_loop(45.0, x, demand, wind, track=False, v_d=lim.v_r_max + 0.5)[0]
    expect = F_hold + mpc.guard.winch.m * c.guard_gain * (0.5 + c.guard_margin)
    cap = mpc.guard.winch.force_cap(x, lim.F_r_max, lim.F_rw_max, mpc.dt)
    assert over == pytest.approx(min(expect, cap), rel=1e-9)
    assert over > F_abm


def _ringing(run_) -> float:
    """RMS of the drum's rope speed relative to the ABM's over the run, m/s."""
    d = run_.outputs["v_d"] - run_.outputs["v_r_abm"]
    return float(np.sqrt(np.mean(d * d)))


def test_damping_calms_the_rope_mode_on_the_full_plant(reference):
    """turbulent-10, full plant, perfect state plus the winch's readings, 60 s: the drum
    damping lowers the RMS of the drum's speed relative to the ABM's (measured 0.58 ->
    0.32 m/s) and the peak ABM-side rope force (51.6 -> 48.8 kN), and harvests no less
    (measured +4 % energy)."""
    sc = get_scenario("turbulent-10").with_(duration_s=60.0)
    runs = {}
    for b in (0.0, 3000.0):
        st = build_stack("mpc", "truth", sc, mpc_config=MPCConfig(drum_damping=b))
        runs[b] = run(st.controller, scenario=sc, x0=st.x0)
        assert not runs[b].terminated_early
    r0, r1 = runs[0.0], runs[3000.0]
    assert _ringing(r1) <= 0.7 * _ringing(r0)
    assert r1.metrics.max_rope_force_N <= r0.metrics.max_rope_force_N - 1000.0
    assert r1.metrics.energy_J >= r0.metrics.energy_J


def _last_cycle_power(r) -> float:
    """Mean winch power over the last whole cycle of a run, W."""
    from sim.metrics import cycle_starts

    st = cycle_starts(r.t, r.outputs["v_r"])
    a, b = st[-2], st[-1]
    return float(np.sum(r.outputs["P"][a:b] * np.diff(r.t[a:b + 1])) / (r.t[b] - r.t[a]))


def test_reference_family_switches_to_the_cycle_for_the_wind_it_meets():
    """Calm 9 m/s (full plant, perfect state), main reference made for 10 m/s: with the
    family the MPC switches to the 0.9 member at the first cycle wrap; once it has
    converged onto it (the switch costs the cycle after it: the new cycle starts ~35 m
    away) it harvests more than the MPC that keeps the 10 m/s cycle (measured over the
    last whole cycle of 400 s: 76.4 against 62.9 kW), with every limit held (drum speed
    within [-6.07, 3.97] m/s, rope force <= 49.1 kN)."""
    import dataclasses

    from magnus_mpc.site import WindProfile

    base = get_scenario("calm")
    sc = base.with_(wind=dataclasses.replace(base.wind, profile=WindProfile(9.0)),
                    duration_s=400.0)
    # built for the calm 10 m/s scenario (its reference, its actuators), flown in 9 m/s
    lone = build_stack("mpc", "truth", base)
    fam = build_stack("mpc", "truth", base, reference_family=True)
    assert len(fam.controller._family) == 5 and fam.controller.reference_scale == 1.0
    runs = {}
    for name, st in (("lone", lone), ("family", fam)):
        runs[name] = run(st.controller, scenario=sc, x0=st.x0)
        assert not runs[name].terminated_early
    assert fam.controller.counts["reference_switches"] == 1
    assert fam.controller.reference_scale == 0.9
    p = {k: _last_cycle_power(r) for k, r in runs.items()}
    assert p["family"] >= 1.1 * p["lone"]
    for r in runs.values():  # every limit held at the plant's rate, switch included
        lo, hi = r.metrics.rope_speed_range_m_s
        assert lo >= -6.1 and hi <= 4.1
        assert r.metrics.max_rope_force_N <= 50_500.0


def test_bad_family_is_a_clear_error(reference):
    with pytest.raises(ValueError, match="given twice"):
        MPCController(reference, family=[(1.0, reference)])
    with pytest.raises(ValueError, match="wind_scale"):
        MPCController(reference, family=[(-0.5, reference)])
    with pytest.raises(ValueError, match="reference_hysteresis"):
        MPCConfig(reference_hysteresis=0.9)


def test_spin_cut_lands_on_the_force_cap_between_grid_points(reference):
    """The cut spin's force sits just inside the cap (an independent root of the force
    equation by bisection), not up to a grid step below it (here ~0.9 kN)."""
    from magnus_mpc.control.winch import RopeForceSolver
    from magnus_mpc.model import Model

    rs = RopeForceSolver(Model())
    x, _ = reference.at(45.0)
    wind, a, w_top = np.array([10.0, 0.0]), 0.5, 22.0
    step = w_top / (rs.batch - 1)
    w_star = w_top - 2.4 * step  # between two grid points
    cap = rs.force(x, w_star, wind, a)
    lo, hi = 0.0, w_top  # bisection: the largest spin whose force fits
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if rs.force(x, mid, wind, a) <= cap else (lo, mid)
    w, F = rs.spin_cut(x, w_top, wind, a, cap)
    assert F <= cap and F == pytest.approx(rs.force(x, w, wind, a), abs=1e-6)
    assert cap - F < 20.0  # N: the secant steps aim 10 N inside
    assert lo - 0.01 < w <= lo
    assert rs.force(x, w_top - 3 * step, wind, a) < cap - 300.0  # the grid alone fell short



def test_spin_grid_is_numpy_s_linspace():
    """The guard's spin candidates are exactly ``np.linspace(w, 0, batch)``, also for a
    zero, negative-zero or subnormal first spin (NumPy's zero-step path) and a NaN."""
    from magnus_mpc.control.winch import RopeForceSolver
    from magnus_mpc.model import Model

    rs = RopeForceSolver(Model())
    for w in (25.0, 3.3, 17.123456789, 1e-300, 5e-324, 0.0, -0.0, -4.2, math.nan):
        got, want = rs.spin_grid(w), np.linspace(w, 0.0, rs.batch)
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))
