"""A peer, side by side: our LTV-MPC (OSQP) against a nonlinear MPC built with do-mpc (IPOPT).

Run: ``.venv/bin/pip install -e '.[bench]'`` once (do-mpc is a benchmark-only
extra), then ``.venv/bin/python benchmarks/bench_peer_dompc.py [--duration 100]``.
Prints one table, and one JSON object on its last line.

Both controllers fly the same closed loop (``sim.closed_loop.run``) on the
``calm`` scenario reduced to the model (``TruthConfig.model_only()``: the plant
is the model integrated at 100 Hz), with perfect state and the true wind at
the ABM, from the first point of the same tracking reference
(``tracking_reference()``), for the same simulated time.

The peer's problem is ours, transcribed for do-mpc
---------------------------------------------------
- dynamics: a do-mpc *discrete* model whose right-hand side is the RK4 map
  (``magnus_mpc.integrators.rk4_function``) of ``Model.dynamics(smooth=True)``
  -- the same CasADi model, no second copy of the equations -- over a stage
  length that is a time-varying parameter, so the stage grid is ours exactly
  (``MPCConfig.stage_dts``: 10 x 0.1 s then 0.5 s stages, 10 s horizon). The
  peer takes 10 RK4 substeps per stage (ours: substeps of <= 0.05 s), so its
  prediction of the fine stages is, if anything, more accurate than ours.
  Variables are scaled as in ours (state by 10 m, 10 m, 1 m/s, 1 m/s; input by
  10 kN, 5 rad/s).
- cost: ours with its default weights: tracking of the reference state and input
  weighted per second of stage, input-rate penalty ``rd * du^2 / dt`` (do-mpc's
  ``set_rterm`` with a user expression), our periodic-Riccati terminal cost (the
  matrix is read from our controller at the same cycle time), soft-constraint
  slacks with our quadratic + linear penalties.
- constraints: spec section 5 with our back-offs (altitude, rope speed both
  sides, ABM-side rope force, speed ratio, rope length) as do-mpc soft
  nonlinear constraints, bounded by our ``slack_max``; hard input bounds; hard
  input-rate limits (added to do-mpc's NLP between ``prepare_nlp`` and
  ``create_nlp``).
- reference synchronization: our rule (``ReferenceTable.sync`` with our window),
  the reference sampled at the stage edges.
- wind: the current wind, held over the horizon (uniform profile in ``calm``).

What differs, by construction
-----------------------------
- do-mpc evaluates the nonlinear constraints at the start of each stage (x_0 ..
  x_{N-1}); ours constrains x_1 .. x_N (the initial state is fixed and cannot
  be corrected). With do-mpc's single slack over the horizon
  (``nl_cons_single_slack``, our L-infinity form) a fixed x_0 just beyond a
  tightened state limit forces the slack up and frees the whole horizon to
  that violation: measured, the peer then ratcheted past the rope-length and
  rope-force limits for tens of seconds (829 m, 58.8 kN). The peer therefore
  has one slack per stage, each with our linear and quadratic penalties (an L1
  sum over the stages: at least as strict as our single slack).
- Ours runs at 50 Hz between its 10 Hz solves: the plan's input is held, and an
  inter-sample guard (``magnus_mpc.control.winch``) and a rope-speed follower
  adjust the winch force (see ``magnus_mpc.control.mpc``). The peer is a plain
  NMPC: it solves every 0.1 s and holds its first input. Our figures are those
  of the product; the peer's are those of the optimizer.
- IPOPT runs with do-mpc's defaults (MUMPS, exact Hessian) and warm-starts from
  its previous solution, unshifted (do-mpc's own warm start).

Per-step time: ours is the whole ``MPCController.solve`` (synchronization,
linearization, QP update and OSQP solve: ``run.control["solve_ms"]``); the peer's
is the whole ``do_mpc.controller.MPC.make_step`` (IPOPT and do-mpc's bookkeeping).
Both in wall time and in CPU time of the calling thread (``time.thread_time``;
CPU time misses work the linear solver may hand to other threads, so the wall
time is the peer's honest figure and the CPU ratio a lower bound).
Power: the average over whole cycles (``sim.metrics``), and the mean power over
the first reference-cycle duration.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import casadi as ca
import numpy as np
from bench_mpc import stats_ms  # the same statistics as bench_mpc (run from benchmarks/)

from magnus_mpc.control.base import Command
from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.control.reference_cache import tracking_reference
from magnus_mpc.control.tracking import ReferenceTable
from magnus_mpc.cycle.reference import json_safe
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.integrators import rk4_function
from magnus_mpc.model import Model, model_terms
from magnus_mpc.params import Limits
from sim.closed_loop import run
from sim.scenarios import get_scenario
from sim.truth import TruthConfig

# the scales of our QP (magnus_mpc.control.mpc), restated as the peer's variable scaling
SX = np.array([10.0, 10.0, 1.0, 1.0])
SU = np.array([1.0e4, 5.0])
SUBSTEPS = 10


class DoMpcController:
    """Nonlinear MPC on do-mpc tracking the reference cycle (see module doc).

    Parameters
    ----------
    cycle
        The reference ``Cycle``.
    model, limits, config
        The machine's model, its limits, and the MPC settings whose horizon, stage
        grid, weights and back-offs the peer copies.
    terminal
        ``(taus, Ps)``: terminal cost matrices (scaled state) along the cycle, or None.
    """

    def __init__(self, cycle: Any, model: Model, limits: Limits, config: MPCConfig,
                 terminal: tuple[np.ndarray, np.ndarray] | None) -> None:
        import do_mpc

        c = self.config = config
        self.model, self.limits = model, limits
        self.table = ReferenceTable(cycle)
        self.terminal = terminal
        self.dts = c.stage_dts
        self.N = N = len(self.dts)
        self.dt = c.dt_fine  # one solve per fine stage, its first input held
        p = model.params.vector()

        dm = do_mpc.model.Model("discrete", "SX")
        xs = dm.set_variable("_x", "xs", shape=(4, 1))
        us = dm.set_variable("_u", "us", shape=(2, 1))
        xr = dm.set_variable("_tvp", "xr", shape=(4, 1))
        ur = dm.set_variable("_tvp", "ur", shape=(2, 1))
        wind = dm.set_variable("_tvp", "wind", shape=(2, 1))
        h = dm.set_variable("_tvp", "h", shape=(1, 1))
        PN = dm.set_variable("_tvp", "PN", shape=(4, 4))
        rk4 = rk4_function(model.dynamics(smooth=True), "peer_rk4", SUBSTEPS)
        x_si, u_si = xs * SX, us * SU
        dm.set_rhs("xs", rk4(x_si, u_si, wind, p, h) / SX)
        dm.setup()
        self.do_model = dm
        # the objective and constraints use the set-up model's own symbols
        xs, us = dm.x["xs"], dm.u["us"]
        xr, ur, wind, h, PN = (dm.tvp[k] for k in ("xr", "ur", "wind", "h", "PN"))
        x_si, u_si = xs * SX, us * SU

        mpc = do_mpc.controller.MPC(dm)
        s = mpc.settings
        s.n_horizon = N
        s.t_step = c.dt_fine
        s.store_full_solution = False
        s.store_lagr_multiplier = False
        s.nl_cons_single_slack = False  # one slack per stage (see module doc)
        s.store_solver_stats = ["success", "iter_count"]
        s.supress_ipopt_output()

        qd = np.array([c.q_position, c.q_position, c.q_velocity, c.q_velocity])
        rdg = np.array([c.r_force, c.r_spin])
        rdd = np.array([c.rd_force, c.rd_spin])
        ex, eu = xs - xr, us - ur
        lterm = h * (ca.sum1(qd * ex**2) + ca.sum1(rdg * eu**2))
        mterm = ca.mtimes([ex.T, PN, ex]) * c.terminal_weight
        mpc.set_objective(lterm=lterm, mterm=mterm)
        du = us - mpc.u_prev["us"]
        mpc.set_rterm(rterm=ca.sum1(rdd * du**2) / h)

        # input bounds (ours)
        w_max = min(limits.w_cyl_max, c.spin_bound)
        F_hi = limits.F_rw_max if math.isfinite(limits.F_rw_max) else 2.0 * limits.F_r_max
        self.u_lo = np.array([limits.F_rw_min, -w_max])
        self.u_hi = np.array([F_hi, w_max])
        mpc.bounds["lower", "_u", "us"] = self.u_lo / SU
        mpc.bounds["upper", "_u", "us"] = self.u_hi / SU

        # soft constraints (ours, tightened by our back-offs), scaled as ours
        t = model_terms(x_si, u_si, wind, p, smooth=True, eps=model.spin_sign_eps)
        soft = (
            ("z_min", (limits.z_min + c.backoff_z - x_si[1]) / 10.0),
            ("v_r_max", t["v_r"] - (limits.v_r_max - c.backoff_v_r)),
            ("v_r_min", (limits.v_r_min + c.backoff_v_r) - t["v_r"]),
            ("F_r_max", (t["F_r_abm"] - (limits.F_r_max - c.backoff_F_r)) / 1.0e4),
            ("omega_max", t["Omega"] - (limits.omega_max - c.backoff_omega)),
            ("l_r_max", (t["l_r"] - (limits.l_r_max - c.backoff_l_r)) / 10.0),
        )
        for name, expr in soft:
            mpc.set_nl_cons(name, expr, ub=0.0, soft_constraint=True,
                            penalty_term_cons=c.slack_linear,
                            maximum_violation=c.slack_max)
        self.tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t_now: self.tvp)

        mpc.prepare_nlp()
        # hard input-rate limits, u_{-1} = the input applied last
        rate = np.array([c.F_rate_max, c.spin_rate_max]) / SU
        for k in range(N):
            prev = mpc.opt_p["_u_prev"] if k == 0 else mpc.opt_x["_u", k - 1, 0]
            d = mpc.opt_x["_u", k, 0] - prev
            mpc.nlp_cons.append(d)
            mpc.nlp_cons_lb.append(-rate * self.dts[k])
            mpc.nlp_cons_ub.append(rate * self.dts[k])
        # our quadratic slack penalty on every stage's slack (do-mpc's own is linear)
        eps = ca.vertcat(*mpc.opt_x["_eps", :, 0])
        mpc.nlp_obj += c.slack_quadratic * ca.sumsqr(eps)
        mpc.create_nlp()
        self.mpc = mpc
        self.edges = np.concatenate([[0.0], np.cumsum(self.dts)])
        self.reset()

    def reset(self) -> None:
        """Forget the synchronization, the warm start and the counters."""
        self._tau: float | None = None
        self._t_last = 0.0
        self._u_prev: np.ndarray | None = None
        self._first = True
        self.counts = {"solves": 0, "success": 0, "failed": 0}
        self.status_counts: dict[str, int] = {}
        self.iterations: list[int] = []
        self.ipopt_times: list[dict[str, float]] = []
        self.cpu_s: list[float] = []

    def _fill_tvp(self, tau: float, wind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xr, ur = self.table.at(tau + self.edges)
        for k in range(self.N + 1):
            self.tvp["_tvp", k, "xr"] = xr[k] / SX
            self.tvp["_tvp", k, "ur"] = ur[min(k, self.N - 1)] / SU
            self.tvp["_tvp", k, "wind"] = wind
            self.tvp["_tvp", k, "h"] = self.dts[min(k, self.N - 1)]
        if self.terminal is not None:
            taus_t, Ps = self.terminal
            j = int(np.round(np.mod(tau + self.edges[-1], self.table.T)
                             / (taus_t[1] - taus_t[0]))) % len(taus_t)
            self.tvp["_tvp", self.N, "PN"] = ca.DM(Ps[j])
        return xr, ur

    def step(self, t: float, estimate: Estimate) -> Command:
        """Solve the NMPC from ``estimate`` at ``t`` (s); its first input (N, rad/s)."""
        x = np.asarray(estimate.x, float)
        wind = np.asarray(estimate.wind, float)
        c = self.config
        hint = None if self._tau is None else self._tau + (t - self._t_last)
        tau = self.table.sync(x, hint, c.sync_behind_s, c.sync_ahead_s)
        self._tau, self._t_last = tau, t
        xr, ur = self._fill_tvp(tau, wind)
        mpc = self.mpc
        if self._first:  # cold start on the reference
            for k in range(self.N + 1):
                mpc.opt_x_num["_x", k, 0, -1] = xr[k] / SX
            for k in range(self.N):
                mpc.opt_x_num["_u", k, 0] = ur[k] / SU
            mpc.flags["set_initial_guess"] = True
            self._first = False
        u_prev = self._u_prev if self._u_prev is not None else ur[0]
        mpc.u0 = np.clip(u_prev, self.u_lo, self.u_hi) / SU
        tic, cpu = time.perf_counter(), time.thread_time()
        u = np.asarray(mpc.make_step(x / SX), float).ravel() * SU
        dt_solve = time.perf_counter() - tic
        self.cpu_s.append(time.thread_time() - cpu)
        st = mpc.solver_stats
        ok = bool(st.get("success", False))
        status = str(st.get("return_status", "unknown"))
        self.counts["solves"] += 1
        self.counts["success" if ok else "failed"] += 1
        self.status_counts[status] = self.status_counts.get(status, 0) + 1
        it = int(st.get("iter_count", -1))
        self.iterations.append(it)
        self.ipopt_times.append({k[7:]: float(v) for k, v in st.items()
                                 if k.startswith("t_wall_") and k != "t_wall_callback_fun"})
        if not np.all(np.isfinite(u)):
            u = u_prev.copy()
        u = np.clip(u, self.u_lo, self.u_hi)
        self._u_prev = u
        return Command(float(u[0]), float(u[1]), "do-mpc",
                       {"solve_ms": dt_solve * 1e3, "ipopt_iterations": float(it),
                        "ipopt_success": float(ok), "tau_s": tau})


def summarize(name: str, r: Any, ref_power: float, T_ref: float) -> dict[str, Any]:
    """Per-step time, power and limits of one run."""
    m = r.metrics
    sel = r.t[:-1] < T_ref
    P = np.asarray(r.outputs["P"])[:-1]
    dt = np.diff(r.t)
    p_first = float(np.sum(P[sel] * dt[sel]) / np.sum(dt[sel]))
    p = m.average_power_W
    viol = {k: {"seconds_beyond": v.seconds_beyond, "worst_excess": v.worst_excess}
            for k, v in m.violations.items() if v.seconds_beyond > 0}
    return {
        "controller": name,
        "solve_ms": stats_ms(r.control["solve_ms"]),
        "controller_step_ms": stats_ms(np.asarray(r.control["step_s"]) * 1e3),
        "average_power_W": p if math.isfinite(p) else None,
        "cycles": m.cycles,
        "cycle_durations_s": list(m.cycle_durations_s),
        "power_first_ref_cycle_W": p_first,
        "power_ratio_to_reference": p / ref_power if math.isfinite(p) else None,
        "realtime_factor": r.realtime_factor,
        "wall_time_s": r.wall_time_s,
        "terminated_early": r.terminated_early,
        "limits_seen": m.limits_seen(),
        "violations": viol,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=100.0,
                    help="simulated seconds (100 s holds one whole reference cycle)")
    a = ap.parse_args(argv)
    try:
        import do_mpc  # noqa: F401
    except ImportError:
        raise SystemExit("bench_peer_dompc: do-mpc is not installed; install the benchmark "
                         "extra: .venv/bin/pip install -e '.[bench]'") from None
    model, limits, config = Model(), Limits(), MPCConfig()
    cycle = tracking_reference(model.params, limits)
    sc = get_scenario("calm").with_(plant=TruthConfig.model_only(), duration_s=a.duration)
    x0 = np.asarray(cycle.at(0.0)[0], float).ravel()

    ours = MPCController(cycle, model, limits, config, wind_profile=sc.wind.profile)
    ours_cpu: list[float] = []
    inner_solve = ours.solve

    def timed_solve(*args: Any, **kw: Any) -> Any:
        cpu = time.thread_time()
        out = inner_solve(*args, **kw)
        ours_cpu.append(time.thread_time() - cpu)
        return out

    ours.solve = timed_solve  # type: ignore[method-assign]
    r_ours = run(ours, scenario=sc, x0=x0, duration_s=a.duration)
    tic = time.perf_counter()
    peer = DoMpcController(cycle, model, limits, config, getattr(ours, "_terminal", None))
    build_s = time.perf_counter() - tic
    r_peer = run(peer, scenario=sc, x0=x0, duration_s=a.duration)
    # ours once more, right after the peer: the machine is shared, its load drifts
    ours_again = MPCController(cycle, model, limits, config, wind_profile=sc.wind.profile)
    r_again = run(ours_again, scenario=sc, x0=x0, duration_s=a.duration)

    ref_p, T = cycle.average_power_W, cycle.cycle_time_s
    so = summarize("ours (LTV-MPC, OSQP)", r_ours, ref_p, T)
    so["counts"], so["status_counts"] = dict(ours.counts), dict(ours.status_counts)
    so["iterations"] = stats_ms(r_ours.control["qp_iterations"])
    sp = summarize("do-mpc (NMPC, IPOPT)", r_peer, ref_p, T)
    sp["counts"], sp["status_counts"] = dict(peer.counts), dict(peer.status_counts)
    sp["iterations"] = stats_ms(peer.iterations)
    sp["build_s"] = build_s
    # where IPOPT's time goes (CasADi's wall time of each NLP function, per solve)
    keys = sorted({k for d in peer.ipopt_times for k in d})
    sp["nlp_function_ms_per_solve_mean"] = {
        k: float(np.mean([d.get(k, 0.0) for d in peer.ipopt_times]) * 1e3) for k in keys}
    so["solve_ms_run_after_peer"] = stats_ms(r_again.control["solve_ms"])
    so["solve_cpu_ms"] = stats_ms(np.asarray(ours_cpu) * 1e3)
    sp["solve_cpu_ms"] = stats_ms(np.asarray(peer.cpu_s) * 1e3)
    speed_cpu_median = sp["solve_cpu_ms"]["median"] / so["solve_cpu_ms"]["median"]
    speed_median = sp["solve_ms"]["median"] / so["solve_ms"]["median"]
    speed_mean = sp["solve_ms"]["mean"] / so["solve_ms"]["mean"]
    pw = (so["average_power_W"] / sp["average_power_W"]
          if so["average_power_W"] and sp["average_power_W"] else None)
    pw_first = so["power_first_ref_cycle_W"] / sp["power_first_ref_cycle_W"]

    rows = [("solve per MPC step, median ms", "solve_ms", "median", "{:.2f}"),
            ("solve per MPC step, p99 ms", "solve_ms", "p99", "{:.2f}"),
            ("solve per MPC step, max ms", "solve_ms", "max", "{:.2f}"),
            ("solve CPU time, median ms", "solve_cpu_ms", "median", "{:.2f}"),
            ("solve CPU time, p99 ms", "solve_cpu_ms", "p99", "{:.2f}"),
            ("solver iterations, median", "iterations", "median", "{:.0f}"),
            ("controller call, median ms", "controller_step_ms", "median", "{:.3f}")]
    w = 34
    print(f"calm, model plant, perfect state, {a.duration:g} s simulated "
          f"(reference cycle {T:.1f} s, {ref_p / 1e3:.2f} kW)")
    print(f"{'':<{w}} {'ours':>14} {'do-mpc':>14}")
    for label, key, sub, fmt in rows:
        print(f"{label:<{w}} {fmt.format(so[key][sub]):>14} {fmt.format(sp[key][sub]):>14}")

    def kw(v: float | None) -> str:
        return "n/a" if v is None else f"{v / 1e3:.2f}"

    print(f"{'power, whole cycles, kW':<{w}} {kw(so['average_power_W']):>14} "
          f"{kw(sp['average_power_W']):>14}")
    cd_o, cd_p = (", ".join(f"{v:.1f}" for v in x["cycle_durations_s"]) or "none"
                  for x in (so, sp))
    print(f"{'whole cycles flown, s':<{w}} {cd_o:>14} {cd_p:>14}")
    print(f"{'power, first ref. cycle span, kW':<{w}} {kw(so['power_first_ref_cycle_W']):>14} "
          f"{kw(sp['power_first_ref_cycle_W']):>14}")
    for lab, key in (("min altitude, m", "min_altitude_m"), ("max |F_r|, N", "max_rope_force_N"),
                     ("max rope length, m", "max_rope_length_m"), ("max Omega", "max_omega")):
        print(f"{lab:<{w}} {so['limits_seen'][key]:>14.2f} {sp['limits_seen'][key]:>14.2f}")
    vo, vp = so["limits_seen"]["rope_speed_range_m_s"], sp["limits_seen"]["rope_speed_range_m_s"]
    print(f"{'rope speed range, m/s':<{w}} {f'{vo[0]:.2f}..{vo[1]:.2f}':>14} "
          f"{f'{vp[0]:.2f}..{vp[1]:.2f}':>14}")
    print(f"{'failed / rejected solves':<{w}} {so['counts']['rejected']:>14} "
          f"{sp['counts']['failed']:>14}")
    print(f"{'closed-loop real-time factor':<{w}} {so['realtime_factor']:>14.1f} "
          f"{sp['realtime_factor']:>14.2f}")
    print(f"ours again after the peer: solve median {so['solve_ms_run_after_peer']['median']:.2f}"
          f" ms, p99 {so['solve_ms_run_after_peer']['p99']:.2f} ms")
    print(f"speed-up per step (median / mean / CPU median): {speed_median:.0f}x / "
          f"{speed_mean:.0f}x / {speed_cpu_median:.0f}x; "
          f"power ours/do-mpc: whole cycles {pw if pw is None else f'{pw:.4f}'}, "
          f"first cycle span {pw_first:.4f}")
    out = {"bench": "peer_dompc", "scenario": "calm (model plant, perfect state)",
           "duration_s": a.duration, "reference_average_power_W": ref_p,
           "speedup_median": speed_median, "speedup_mean": speed_mean,
           "speedup_cpu_median": speed_cpu_median,
           "power_ratio_ours_to_dompc": pw, "power_ratio_ours_to_dompc_first_cycle": pw_first,
           "ours": so, "dompc": sp}

    print(json.dumps(json_safe(out)))
    return out


if __name__ == "__main__":
    main()
