"""The LTV-MPC: tracking on the model, synchronization, failure handling, bad input."""

import ctypes
import itertools
import math

import numpy as np
import osqp
import pytest

from magnus_mpc.control.mpc import OSQP_STATUS_ACTION, MPCConfig, MPCController
from magnus_mpc.control.qp import _SOFT_G, _SOFT_SCALE, _SU, _SX
from magnus_mpc.control.reference_cache import ReferenceBackoff, tracking_reference
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.integrators import rk4_function
from magnus_mpc.model import Model
from magnus_mpc.params import Limits, SystemParams
from sim.closed_loop import run


@pytest.fixture(scope="module")
def reference():
    return tracking_reference()


@pytest.fixture(scope="module")
def calm_run(reference):
    mpc = MPCController(reference)
    x0 = reference.at(0.0)[0]
    return mpc, run(mpc, duration_s=3 * reference.cycle_time_s + 5.0, x0=x0)


def test_reference_is_backed_off_and_close_to_the_optimum(reference):
    lim = ReferenceBackoff().apply(Limits())
    y = Model().outputs(reference.x, reference.u, reference.wind.velocity(reference.x[:, 1]))
    assert y["v_r"].max() <= lim.v_r_max + 1e-3
    assert y["F_r_abm"].max() <= lim.F_r_max + 1.0
    # the back-off costs a few per cent of the study's 89.12 kW-class optimum, not more
    assert reference.average_power_W > 0.95 * 89120.0


def test_calm_tracking_holds_power_and_every_limit(reference, calm_run):
    mpc, r = calm_run
    m = r.metrics
    assert m.cycles >= 2
    assert m.average_power_W >= 0.99 * reference.average_power_W
    lo, hi = m.rope_speed_range_m_s
    assert lo >= -6.0 - 0.1 and hi <= 4.0 + 0.1
    assert m.max_rope_length_m <= 802.0
    assert m.max_rope_force_N <= 50_500.0
    assert m.min_altitude_m >= 32.0
    assert mpc.counts["rejected"] <= 0.01 * mpc.counts["solves"]
    assert mpc.counts["baseline"] == 0


def test_solution_record(calm_run):
    mpc, r = calm_run
    sol = mpc.last_solution
    assert sol.predicted.shape == (mpc.N + 1, 4)
    assert sol.action in ("accepted", "degraded")
    assert math.isfinite(sol.slack_max) and sol.iterations >= 1
    assert np.all(np.isfinite(r.control["solve_ms"][::5]))


def test_the_step_docstring_names_every_info_key_the_mpc_writes(calm_run):
    _, r = calm_run
    run_own = {"t", "F_rw_cmd", "w_cyl_cmd", "x_est", "wind_est", "step_s"}
    keys = set(r.control) - run_own
    assert {"solve_ms", "qp_iterations", "tau_s", "guard_active", "F_plan"} <= keys
    assert np.isnan(r.control["solve_ms"][1:5]).all()  # no solve between the 10 Hz ones
    missing = sorted(k for k in keys | {"estimate_rejected", "fallback_hold", "w_cyl_assumed",
                                        "F_winch_available"}
                     if f"``{k}``" not in MPCController.step.__doc__)
    assert not missing


def test_delayed_start_does_not_cost_a_cycle(reference):
    """Start 30 s into the cycle: the MPC locks onto the ABM, not onto a clock."""
    tau0 = 30.0
    mpc = MPCController(reference)
    x0 = reference.at(tau0)[0]
    est = Estimate(0.0, x0, reference.wind.velocity(float(x0[1])))
    assert abs(mpc.solve(0.0, x0, est.wind).tau - tau0) < 0.5
    mpc.reset()
    dur = 3 * reference.cycle_time_s - tau0 + 5.0
    r = run(mpc, duration_s=dur, x0=x0)
    m = r.metrics
    # two whole cycles fit, as from the cycle's start, at the same power
    assert m.cycles >= 2
    assert m.average_power_W >= 0.99 * reference.average_power_W
    period = reference.cycle_time_s
    assert abs(np.mean(m.cycle_durations_s) - period) < 0.02 * period


def test_every_osqp_status_has_an_action():
    statuses = {int(getattr(osqp.SolverStatus, n)) for n in dir(osqp.SolverStatus)
                if n.startswith("OSQP_")}
    assert statuses <= set(OSQP_STATUS_ACTION)
    assert OSQP_STATUS_ACTION[int(osqp.SolverStatus.OSQP_SOLVED)] == "accepted"
    assert OSQP_STATUS_ACTION[int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE)] == "rejected"


def test_failed_solves_fall_back_to_shifted_plan_then_baseline(reference):
    """An iteration cap of 1 with no tolerance for residuals rejects every solve after
    the first good one: the shifted plan bridges, then the baseline law flies."""
    mpc = MPCController(reference)
    x0 = reference.at(0.0)[0]
    w = reference.wind.velocity(float(x0[1]))
    first = mpc.step(0.0, Estimate(0.0, x0, w))
    assert first.mode == "mpc"
    bad = MPCController(reference, config=MPCConfig(max_iter=1, degraded_residual_max=1e-12,
                                                     max_shifted_solves=3))
    bad._plan_u, bad._plan_x, bad._plan_t = (mpc._plan_u, mpc._plan_x, 0.0)
    modes = []
    for k in range(40):
        t = 0.02 * k
        modes.append(bad.step(t, Estimate(t, x0, w)).mode)
    assert "shifted" in modes and modes[-1] == "baseline"
    assert bad.counts["shifted"] == 3
    assert bad.counts["baseline"] >= 1
    assert bad.counts["rejected"] == bad.counts["solves"]


def test_the_spin_gap_switch_linearizes_along_the_plan_only_while_it_lasts(reference):
    """With the actual spin far from the reference's the solves are linearized along the
    last accepted plan, through rejected solves too, but not past the plan's end: there
    the shifted plan is its last state held, and a run (turbulent-10, true state, along
    the prediction, seed 8) linearized on it for 190 s, every solve at the iteration cap,
    on the baseline law from 350 s down to 58 m."""
    mpc = MPCController(reference)
    x0 = reference.at(0.0)[0]
    w = reference.wind.velocity(float(x0[1]))
    assert mpc.solve(0.0, x0, w).action == "accepted"
    seen = []

    def rejected(x0, xl, ul, ws, xr, *args):  # records the linearization, solves nothing
        seen.append((xl.copy(), xr.copy()))

    mpc.qp.solve = rejected
    w_far = -30.0  # rad/s: past linearize_spin_gap_exit from any reference spin
    horizon = mpc.config.horizon_s
    for t in (0.5 * horizon, horizon - 0.1, horizon + 0.1, 3.0 * horizon):
        mpc._along_plan, mpc._u_prev = True, np.array([30e3, w_far])
        assert mpc.solve(t, x0, w).action == "rejected"
        assert mpc._along_plan and mpc._plan_t == 0.0  # the switch on, the plan kept
    (in_a, ref_a), (in_b, ref_b), (out_a, ref_c), (out_b, ref_d) = seen
    plan_x = mpc._plan_x
    assert not np.allclose(in_a[1:], ref_a[1:]) and not np.allclose(in_b[1:], ref_b[1:])
    assert np.allclose(in_b[1, :2], plan_x[-1, :2], atol=1.0)  # the plan's last state
    # past the plan's end: along the reference (stage 0 is the estimate either way)
    assert np.array_equal(out_a[1:], ref_c[1:]) and np.array_equal(out_b[1:], ref_d[1:])


def test_a_spin_near_zero_is_linearized_where_the_model_gives_it_lift(reference):
    """The smooth spin sign (``tanh(w / 0.1)``) makes the lift go as ``w tanh^2``: at zero
    spin its Jacobian gives the spin no lift, where the exact model's lift grows linearly
    (on sheared the QP then flipped the spin every 1.5 s in the reel-in). With
    ``spin_linearization_min`` the solves linearize such a spin at that magnitude instead,
    where the smooth slope is the exact one; off by default."""
    model = Model()
    x = np.array([300.0, 200.0, -2.0, -8.0])  # a reel-in dive
    wind, p = np.array([10.0, 0.0]), model.params.vector()

    def az(smooth, w):  # vertical acceleration, m/s^2, at 5 kN and spin w
        return float(np.asarray(model.dynamics(smooth)(x, [5e3, w], wind, p))[3, 0])

    def slope(smooth, w, h=1e-4):  # m/s^2 per rad/s
        return (az(smooth, w + h) - az(smooth, w - h)) / (2 * h)

    exact = slope(False, 0.0)  # the exact model's lift slope at zero spin
    assert abs(exact) > 1.0
    assert abs(slope(True, 0.0)) < 1e-3 * abs(exact)  # the smooth model's: none
    # within the tanh tail at 5 eps: 1 - tanh(5)^2 and its slope, about 0.2 %
    assert slope(True, 0.5) == pytest.approx(slope(False, 0.5), rel=5e-3)
    # the solves' linearization points: the reference's spin near zero, or lifted off it
    taus = np.linspace(0.0, reference.cycle_time_s, 400, endpoint=False)
    tau = float(taus[np.argmin(np.abs(reference.at(taus)[1][:, 1]))])
    x0 = reference.at(tau)[0]
    for w_min, lowest in ((0.0, None), (0.5, 0.5)):
        mpc = MPCController(reference, config=MPCConfig(spin_linearization_min=w_min))
        seen: list[np.ndarray] = []

        def record(x0, xl, ul, *args, seen=seen):  # records the linearization only
            seen.append(ul.copy())

        mpc.qp.solve = record
        mpc._u_prev = np.array([5e3, 0.0])
        mpc.solve(0.0, x0, reference.wind.velocity(float(x0[1])))
        spins = np.abs(seen[0][:, 1])
        if lowest is None:
            assert spins.min() < 0.05
        else:
            assert spins.min() == pytest.approx(lowest)


def test_non_finite_estimate_is_bridged_without_a_crash(reference):
    mpc = MPCController(reference)
    x0 = reference.at(0.0)[0]
    w = np.array([10.0, 0.0])
    nan_x = np.array([np.nan, 1.0, 0.0, 0.0])
    cmd = mpc.step(0.0, Estimate(0.0, nan_x, w))
    assert cmd.mode == "hold" and math.isfinite(cmd.F_rw) and math.isfinite(cmd.w_cyl)
    assert mpc.step(0.02, Estimate(0.02, x0, w)).mode == "mpc"
    cmd = mpc.step(0.04, Estimate(0.04, nan_x, w))  # a plan exists: it is shifted
    assert cmd.mode == "shifted" and cmd.info["estimate_rejected"] == 1.0
    # at the winch the rope has no direction: unusable as well, not a division by zero
    cmd = mpc.step(0.06, Estimate(0.06, np.zeros(4), w))
    assert cmd.mode == "shifted" and cmd.info["estimate_rejected"] == 1.0
    assert math.isfinite(cmd.F_rw) and math.isfinite(cmd.w_cyl)
    # each control step on an unusable estimate is counted (the run's fallbacks report it),
    # apart from the solves' own shifted / baseline counts
    assert mpc.counts["estimate_rejected"] == 3
    assert mpc.counts["shifted"] == 0 and mpc.counts["solves"] == 1
    mpc.reset()
    assert mpc.counts["estimate_rejected"] == 0


def test_a_cycle_for_other_params_names_each_differing_value(reference):
    with pytest.raises(ValueError, match=r"the reference cycle was made for other params: "
                                         r"m_abm \(cycle 150\.0, model 200\.0\); "
                                         r"rho_air \(cycle 1\.18, model 1\.2\)$"):
        MPCController(reference, Model(SystemParams(m_abm=200.0, rho_air=1.2)))
    other = Model(SystemParams(m_abm=200.0))
    with pytest.raises(ValueError, match=r"the family cycle for wind_scale 0\.9 was made for "
                                         r"other params: m_abm \(cycle 200\.0, model 150\.0\)$"):
        MPCController(reference, family=[(0.9, type("C", (), {
            "params": other.params, "cycle_time_s": reference.cycle_time_s,
            "at": reference.at})())])


def test_arguments_of_the_wrong_kind_are_type_errors_naming_them(reference):
    with pytest.raises(TypeError, match=r"MPCController: cycle must be a reference Cycle .*"
                                        r"got None; load one with Cycle.load"):
        MPCController(None)
    with pytest.raises(TypeError, match=r"MPCController: config must be of type MPCConfig "
                                        r"\(or None\), got dict \{'horizon_s': 5.0\}; "
                                        r"build one from a mapping with MPCConfig.from_dict"):
        MPCController(reference, config={"horizon_s": 5.0})
    with pytest.raises(TypeError, match="MPCController: model must be of type Model"):
        MPCController(reference, SystemParams())
    with pytest.raises(TypeError, match=r"MPCController: the family cycle for wind_scale 0\.9 "
                                        "must be a reference Cycle"):
        MPCController(reference, family=[(0.9, "cycle.npz")])


@pytest.mark.parametrize("row_kind", ["lower +inf", "lower huge", "upper -inf", "upper huge"])
def test_unusable_bounds_are_a_rejection_not_an_osqp_error(reference, capfd, row_kind):
    """A bound OSQP would refuse once clipped to its infinity (1e30) is caught before it
    reaches OSQP: the solve is a counted rejection, and OSQP prints nothing (before, it wrote
    "ERROR in osqp_update_data_vec: Problem data validation." for each of these cases; the
    200-run campaign printed that 14 times, from bounds not traced)."""
    mpc = MPCController(reference)
    x0 = reference.at(20.0)[0]
    w = np.array([10.0, 0.0])
    assert mpc.solve(20.0, x0, w).action == "accepted"
    capfd.readouterr()
    r = mpc.qp._soft_row_idx[0]
    lo, hi = mpc.qp._l.copy(), mpc.qp._u.copy()
    q = np.zeros(mpc.qp.n)
    A_data = mpc.qp._A_csc.copy()
    P_data = mpc.qp._P_csc.copy()
    value = {"lower +inf": math.inf, "lower huge": 1e31,
             "upper -inf": -math.inf, "upper huge": -1e31}[row_kind]
    if row_kind.startswith("lower"):
        lo[r], hi[r] = value, math.inf
    else:
        lo[r], hi[r] = -math.inf, value
    assert mpc.qp._update_qp(q, lo, hi, A_data, P_data) is False
    ctypes.CDLL(None).fflush(None)  # OSQP prints through C stdio
    out = capfd.readouterr()
    assert "osqp" not in (out.out + out.err).lower()
    # the solver is untouched: the next solve with good data is accepted
    assert mpc.solve(20.1, x0, w).action == "accepted"


def test_stage_jacobians_match_finite_differences_of_rk4(reference):
    mpc = MPCController(reference)
    x, u = reference.at(20.0)
    w = np.array([10.0, 0.0])
    xs = np.tile(x, (mpc.N + 1, 1))
    us = np.tile(u, (mpc.N + 1, 1))
    ws = np.tile(w, (mpc.N + 1, 1))
    xn, A, B, *_ = mpc.qp.linearize(xs, us, ws)
    step = rk4_function(Model().dynamics(smooth=True), "ref", 2)
    p = SystemParams().vector()

    def f(xx, uu):
        return np.asarray(step(xx, uu, w, p, mpc.config.dt_fine)).ravel()

    np.testing.assert_allclose(xn[0], f(x, u), rtol=1e-10)
    for j in range(4):
        h = 1e-5 * max(1.0, abs(x[j]))
        e = np.zeros(4)
        e[j] = h
        np.testing.assert_allclose(A[0][:, j], (f(x + e, u) - f(x - e, u)) / (2 * h),
                                   rtol=1e-4, atol=1e-7)
    for j in range(2):
        h = 1e-4 * max(1.0, abs(u[j]))
        e = np.zeros(2)
        e[j] = h
        np.testing.assert_allclose(B[0][:, j], (f(x, u + e) - f(x, u - e)) / (2 * h),
                                   rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize(("kw", "needle"), [({"q_position": -1.0}, "q_position"),
                                            ({"r_force": 0.0}, "r_force"),
                                            ({"dt_guard": 0.03}, "dt_guard"),
                                            ({"linearize_along": "both"}, "linearize_along"),
                                            ({"linearize_spin_gap": 3.0},  # below the exit
                                             "linearize_spin_gap = 3.0"),
                                            ({"linearize_spin_gap_exit": -1.0},
                                             "linearize_spin_gap_exit"),
                                            ({"n_fine": 200}, "n_fine"),
                                            # a bound from another field names that field
                                            ({"dt_fine": 1e-3}, r"dt_guard = 0\.02 .*"
                                             r"\(set by dt_fine = 0\.001 s\)"),
                                            ({"econ_sigma_lo": 0.9, "econ_sigma_hi": 0.5},
                                             r"\(set by econ_sigma_lo = 0\.9 m/s\)")])
def test_bad_config(kw, needle):
    with pytest.raises(ValueError, match=needle):
        MPCConfig(**kw)


def test_bad_construction(reference):
    with pytest.raises(ValueError, match="horizon_s"):
        MPCController(reference, config=MPCConfig(horizon_s=500.0, dt_coarse=5.0))
    with pytest.raises(ValueError, match="m_abm"):
        MPCController(reference, Model(SystemParams(m_abm=160.0)))


def test_config_toml_round_trip_and_unknown_key():
    cfg = MPCConfig(q_position=2.5, horizon_s=8.0)
    text = "[mpc]\n" + "\n".join(f"{k} = {v!r}".replace("'", '"').replace("True", "true")
                                 .replace("False", "false")
                                 for k, v in cfg.to_dict().items()
                                 if v is not None)  # TOML has no null: absent = automatic
    assert MPCConfig.from_toml(text) == cfg
    with pytest.raises(ValueError, match="q_postion"):
        MPCConfig.from_toml("[mpc]\nq_postion = 1.0\n")


@pytest.mark.parametrize("noise", [0.05, 1.0])
def test_spin_reading_weight_adapts_to_a_noisy_tachometer(reference, noise):
    """``spin_innovation_std``: a sane tachometer (0.05 rad/s noise, 20 Hz samples read at
    50 Hz) is taken as it reads; one gone noisy (1 rad/s) is leaned on less, so the
    assumed spin's error falls well below the reading's. The default (0) takes every
    reading as it is. Only the blend is exercised (no drive model between readings)."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, 0.02)  # control steps, s
    ts = np.arange(0.0, 60.0, 0.05)  # tachometer sample times, s
    reads = 20.0 + np.sin(0.2 * ts) + noise * rng.standard_normal(ts.size)  # rad/s
    idx = np.searchsorted(ts, t + 1e-9, side="right") - 1
    out = {}
    for name, extra in (("default", {}), ("adaptive", {"spin_innovation_std": 0.3})):
        mpc = MPCController(reference, config=MPCConfig(**extra))
        got = []
        for tk, i in zip(t, idx, strict=True):
            mpc._read_spin(Estimate(tk, np.zeros(4), np.zeros(2),
                                    extra={"w_cyl": float(reads[i]), "w_cyl_t": float(ts[i])}))
            got.append(mpc._w_act)
        out[name] = (mpc, np.asarray(got))
    r = reads[idx]
    assert np.array_equal(out["default"][1], r)  # the default: the reading as it is
    mpc, w_ad = out["adaptive"]
    # a sample read again is not a new innovation
    v = mpc._w_innov_var
    mpc._read_spin(Estimate(t[-1], np.zeros(4), np.zeros(2),
                            extra={"w_cyl": float(reads[-1]), "w_cyl_t": float(ts[-1])}))
    assert mpc._w_innov_var == v
    if noise < 0.1:
        assert np.array_equal(w_ad, r)  # innovations within 0.3 rad/s: weight 1
    else:
        w_true = 20.0 + np.sin(0.2 * t)
        err_read = np.sqrt(np.mean((r - w_true)[500:] ** 2))
        err_ad = np.sqrt(np.mean((w_ad - w_true)[500:] ** 2))
        assert err_read > 0.9 and err_ad < 0.4 * err_read, (err_read, err_ad)


def _reel_out_state(reference, l_target):
    """A reference state on the reel-out at rope length ~``l_target`` (m), its spin and
    wind: ``(x, v_r, l_r, w, wind)``."""
    x, u = np.asarray(reference.x), np.asarray(reference.u)
    l_r = np.hypot(x[:, 0], x[:, 1])
    v_r = (x[:, 0] * x[:, 2] + x[:, 1] * x[:, 3]) / l_r
    k = int(np.argmin(np.where(v_r > 2.0, np.abs(l_r - l_target), np.inf)))
    wind = reference.wind.velocity(x[k:k + 1, 1])[0]
    return x[k], float(v_r[k]), float(l_r[k]), float(u[k, 1]), np.asarray(wind, float)


def test_the_rope_length_stop_checks_only_within_reach_and_brakes_past_the_limit(reference):
    mpc = MPCController(reference)
    x, v, l_r, w, wind = _reel_out_state(reference, 700.0)
    assert mpc.guard.rope_stop(x, v, l_r, w, wind, 50_000.0) == (math.inf, False)  # 98 m to go
    # past the back-off line (798 m) no room is left: the ceiling is zero; within half a
    # metre of the limit itself (799.5 m) it brakes with everything
    x, v, l_r, w, wind = _reel_out_state(reference, 790.0)
    assert mpc.guard.rope_stop(x, v, 798.5, w, wind, 50_000.0) == (0.0, False)
    assert mpc.guard.rope_stop(x, v, 799.6, w, wind, 50_000.0) == (0.0, True)
    off = MPCController(reference, config=MPCConfig(stop_check_s=0.0))
    assert off.guard.rope_stop(x, v, 799.6, w, wind, 50_000.0) == (math.inf, False)


def _rope_speed_after(model, x, u, wind, h):
    """The ABM's rope speed (m/s) after ``h`` s under input ``u`` from state ``x``, from the
    model's derivative at ``x`` (one Euler step of ``d v_r / dt``)."""
    px, pz, vx, vz = (float(a) for a in x)
    _, _, ax, az = model.xdot(x, u, wind)
    l_r = math.hypot(px, pz)
    v_r = (px * vx + pz * vz) / l_r
    return v_r + h * ((vx * vx + vz * vz - v_r * v_r) / l_r + (px * ax + pz * az) / l_r)


@pytest.mark.parametrize("l_target", [790.0, 700.0, 500.0])
def test_the_rope_length_stop_brakes_to_a_standstill_not_beyond(reference, l_target):
    """Within half a metre of the rope-length limit the stop brakes with everything, but
    no harder than stops the model's ABM within the step: at the cap with the spin shed
    at once, a plant whose spin follows its command at once (the bare model) was thrown
    back at up to -18 m/s (turbulent-10, MPC + UKF, the UKF's velocity lagging the
    reversal). With a strong pull (far out on the reel-out) it brakes at the cap and
    sheds only the spin it must; with a weak one, below the cap at the full spin."""
    mpc = MPCController(reference)
    x, v, l_r, w, wind = _reel_out_state(reference, l_target)
    x = np.array(x, float)
    x[:2] *= 799.6 / l_r  # within the last half metre: the hard stop
    F, w_cmd, acted = mpc.guard.step(x, np.array([40e3, w]), wind, 0.0, None, None)
    assert acted and mpc.guard.stop_mode == 2.0
    cap = mpc.limits.F_r_max
    assert mpc.limits.F_rw_min <= F <= cap + 1.0 and 0.0 <= w_cmd <= w + 1e-9
    v_next = _rope_speed_after(mpc.model, x, (F, w_cmd), wind, mpc.config.dt_guard)
    assert abs(v_next) < 0.02 * v, (v, v_next, F, w_cmd)  # stopped, not reversed
    # the old brake (the cap with no spin) reverses it within the step
    assert _rope_speed_after(mpc.model, x, (cap, 0.0), wind, mpc.config.dt_guard) < -0.5 * v


def test_the_rope_length_stop_asks_less_speed_of_a_weaker_winch(reference):
    """The same state near the limit: the less force the winch has to brake with, the
    lower the reel-out ceiling, and with no force left in a strong wind (the machine cannot
    stop) it brakes with what it has: the integration ends at its horizon with a finite
    distance, hence a positive ceiling. The spin drive is modelled (5 rad/s^2): shedding
    the lift takes seconds."""
    mpc = MPCController(reference, config=MPCConfig(spin_drive_tau_s=0.3,
                                                    spin_drive_accel_max=5.0))
    x, v, _, w, wind = _reel_out_state(reference, 780.0)
    l_r = 790.0  # 8 m of room to the back-off line
    ceilings = [mpc.guard.rope_stop(x, v, l_r, w, wind, F)[0] for F in (50e3, 30e3, 20e3, 10e3)]
    assert ceilings[0] == math.inf  # the full winch stops it well within the room
    assert all(a >= b for a, b in itertools.pairwise(ceilings)), ceilings
    assert ceilings[-1] < v  # a 10 kN winch must slow down here
    ceiling, hard = mpc.guard.rope_stop(x, v, l_r, w, 1.5 * wind, 0.0)
    assert hard and 0.0 < ceiling < v


def test_scalar_interp_and_clip_are_numpy_s():
    """The guard's one-point ``np.interp`` and the rate rows' ``np.clip`` give NumPy's
    numbers (including the ends, a point on a knot, NaN and signed zeros)."""
    from magnus_mpc.control.mpc import _interp
    from magnus_mpc.control.qp import _clip

    rng = np.random.default_rng(11)
    xp = np.cumsum(rng.uniform(0.05, 0.5, 28))
    fp = rng.normal(0.0, 10.0, 28)
    fp[5] = fp[6]
    xs = [*rng.uniform(xp[0] - 1, xp[-1] + 1, 500), *xp, xp[0] - 1e-12, xp[-1], math.nan]
    for x in xs:
        got, want = _interp(float(x), xp.tolist(), fp), float(np.interp(x, xp, fp))
        assert got == want or (math.isnan(got) and math.isnan(want))
    for v in (-1.0, 0.0, -0.0, 0.5, 3.0, 1e9, -math.inf, math.nan):
        for lo, hi in ((0.0, 2.0), (-0.0, 0.0), (-5.0, -1.0)):
            # as solve called it: on the two inputs against their two bounds (NumPy's
            # scalar clip treats signed zeros otherwise)
            want = float(np.clip(np.array([v, v]), np.array([lo, lo]), np.array([hi, hi]))[0])
            got = _clip(v, lo, hi)
            assert got == want or (math.isnan(got) and math.isnan(want))
            assert math.isnan(want) or math.copysign(1, got) == math.copysign(1, want)


def test_a_reused_controller_flies_a_run_as_a_fresh_one_does(reference):
    """``reset`` starts OSQP afresh: the rho it adapted and the iterate it kept in one run
    do not change the next (the same seed gives the same run, bit for bit)."""
    from sim.scenarios import BUILTIN

    x0 = reference.at(0.0)[0]

    def fly(mpc):
        return run(mpc, scenario=BUILTIN["turbulent-10"], seed=3, duration_s=20.0, x0=x0)

    reused = MPCController(reference)
    first, again = fly(reused), fly(reused)
    fresh = fly(MPCController(reference))
    for r in (again, fresh):
        assert np.array_equal(r.control["F_rw_cmd"], first.control["F_rw_cmd"])
        assert np.array_equal(r.x, first.x)


def test_the_qp_values_osqp_gets_are_the_per_block_formulas_in_csc_order(reference):
    """``TrackingQP.solve`` writes A's and P's values straight into CSC order through merged
    index maps: the same numbers, bit for bit, as each block's formula placed in the
    pattern's coo order and permuted to CSC."""
    mpc = MPCController(reference)
    qp = mpc.qp
    seen: dict[str, object] = {}
    stage_outputs, solve, update = qp.stage_outputs, qp.solve, qp._update_qp

    def spy_stage(*a):
        seen["f"] = stage_outputs(*a)
        return seen["f"]

    def spy_solve(*a):
        seen["PN"] = a[10]
        return solve(*a)

    def spy_update(q, lo, hi, A_data, P_data):
        seen["A"], seen["P"] = A_data.copy(), P_data.copy()
        return update(q, lo, hi, A_data, P_data)

    qp.stage_outputs, qp.solve, qp._update_qp = spy_stage, spy_solve, spy_update
    mpc._terminal = (np.array([0.0, 1.0]), np.stack([np.eye(4) * 3.0 + 0.25] * 2))
    x0 = reference.at(20.0)[0]
    assert mpc.solve(20.0, x0, np.array([10.0, 0.0])).action == "accepted"
    f, si = seen["f"], qp._stage_index
    kA, kB, kx, ku = qp._kA, qp._kB, qp._kGx, qp._kGu
    st, ty = qp._soft_stage, qp._soft_type
    grow, rs = _SOFT_G[ty], _SOFT_SCALE[ty]
    coo = qp._coo_vals.copy()
    coo[qp._eA] = -(f[si(1, kA[:, 0], kA[:, 1], kA[:, 2])] * (1.0 / _SX)[kA[:, 1]]
                    * _SX[kA[:, 2]])
    coo[qp._eB] = -(f[si(2, kB[:, 0], kB[:, 1], kB[:, 2])] * (1.0 / _SX)[kB[:, 1]]
                    * _SU[kB[:, 2]])
    coo[qp._eGx] = (f[si(4, st[kx[:, 0]], grow[kx[:, 0]], kx[:, 1])] * _SX[kx[:, 1]]
                    / rs[kx[:, 0]])
    coo[qp._eGu] = (f[si(5, st[ku[:, 0]], grow[ku[:, 0]], ku[:, 1])] * _SU[ku[:, 1]]
                    / rs[ku[:, 0]])
    assert coo[qp._perm].tobytes() == seen["A"].tobytes()
    P_coo = qp._P_coo.copy()
    P_coo[qp._eP] = 2 * seen["PN"].take(qp._ijP)
    assert P_coo[qp._Pperm].tobytes() == seen["P"].tobytes()
    assert np.any(seen["P"] != qp._setup_data[0].data)  # the terminal entries were set
