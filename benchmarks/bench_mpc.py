"""MPC speed and the linearization choice, on the model plant with perfect state.

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--duration 275] [--scenarios calm
turbulent-10] [--set KEY=VALUE ...]`` (``--set``: ``MPCConfig`` overrides for every
case, e.g. ``max_iter=200``). Last line: one JSON object.

For each scenario (its wind, the truth plant reduced to the model:
``TruthConfig.model_only()``, perfect state and the true wind at the ABM) and each
``MPCConfig.linearize_along`` (``"reference"``, ``"prediction"`` and ``"auto"``, in
the same run of this script), the default MPC flies from the start of the tracking
reference. Reported per case:

- QP solve time (``run.control["solve_ms"]``: one whole ``MPCController.solve``)
  median / p99 / max, ms, wall clock, and the same as CPU time of the thread
  (``time.thread_time``: what a shared, loaded machine's preemption does not
  inflate); OSQP iterations median / p99 / max;
- controller step time (``run.control["step_s"]``, every ``dt_guard``), ms;
- whole closed loop real-time factor (simulated s per wall s);
- power over whole cycles and its ratio to the reference cycle's; the limits seen
  at the plant's rate; accepted / degraded / rejected solve counts;
- where the time of a solve goes: the benchmark wraps (on the instance only,
  nothing in the package changes) the linearization call (``TrackingQP.stage_outputs``: the
  compiled CasADi maps of RK4 stages and their Jacobians), the data update of
  OSQP (``_update_qp``: finiteness checks + ``update_data_vec`` /
  ``update_data_mat``), the warm start and the OSQP solve itself (``_osqp_solve``) with
  ``time.perf_counter``, plus the reference synchronization (``table.sync``) and
  lookup (``table.at``); the rest of ``solve`` is NumPy assembly of the QP data
  (scaling, scattering the Jacobians into the fixed pattern, bounds, cost).
  OSQP's own ``info.solve_time`` / ``update_time`` are reported next to it.

Targets (the issue's, one solve at the 10 s horizon): median <= 1 ms and p99 <= 5 ms.
``meets_target`` says per case whether CPU time and wall time meet both; ``pass_cpu``
whether every case does on CPU time (wall time on a loaded machine has a p99 tail from
preemption, not from the solve).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from magnus_mpc.control.mpc import MPCConfig, MPCController
from magnus_mpc.control.reference_cache import tracking_reference
from magnus_mpc.cycle.reference import json_safe
from magnus_mpc.model import Model
from magnus_mpc.params import Limits
from sim.closed_loop import run
from sim.scenarios import get_scenario
from sim.truth import TruthConfig

PIECES = ("sync", "reference_lookup", "linearize", "qp_update", "warm_start", "osqp_solve")


def stats_ms(v: Any) -> dict[str, float]:
    """Median, p99, max and mean of finite values given in ms."""
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan, "mean": math.nan}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(np.max(a)), "mean": float(np.mean(a))}


class _Timer:
    """Accumulates perf_counter time of wrapped callables, per solve."""

    def __init__(self) -> None:
        self.current = dict.fromkeys(PIECES, 0.0)
        self.per_solve: list[dict[str, float]] = []
        self.osqp: list[tuple[float, float]] = []
        self.cpu_s: list[float] = []

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **k: Any) -> Any:
            tic = time.perf_counter()
            out = fn(*a, **k)
            self.current[name] += time.perf_counter() - tic
            if name == "osqp_solve":  # TrackingQP._osqp_solve: (info, x)
                self.osqp.append((float(out[0].solve_time), float(out[0].update_time)))
            return out
        return timed


def instrument(ctrl: MPCController) -> _Timer:
    """Wrap the pieces of ``ctrl.solve`` (instance attributes only)."""
    tm = _Timer()
    ctrl.table.sync = tm.wrap("sync", ctrl.table.sync)  # type: ignore[method-assign]
    ctrl.table.at = tm.wrap("reference_lookup", ctrl.table.at)  # type: ignore[method-assign]
    qp = ctrl.qp
    qp.stage_outputs = tm.wrap("linearize", qp.stage_outputs)  # type: ignore[method-assign]
    qp._update_qp = tm.wrap("qp_update", qp._update_qp)  # type: ignore[method-assign]
    setup = qp.setup_solver

    def setup_solver() -> None:  # a run's reset makes a new solver: wrap each one
        setup()
        qp._solver.warm_start = tm.wrap("warm_start", qp._solver.warm_start)

    qp.setup_solver = setup_solver  # type: ignore[method-assign]
    qp._solver.warm_start = tm.wrap("warm_start", qp._solver.warm_start)
    qp._osqp_solve = tm.wrap("osqp_solve", qp._osqp_solve)  # type: ignore[method-assign]
    inner_solve = ctrl.solve

    def solve(*a: Any, **k: Any) -> Any:
        tm.current = dict.fromkeys(PIECES, 0.0)
        cpu = time.thread_time()
        out = inner_solve(*a, **k)
        tm.cpu_s.append(time.thread_time() - cpu)
        tm.current["total"] = out.solve_time_s
        tm.per_solve.append(tm.current)
        return out

    ctrl.solve = solve  # type: ignore[method-assign]
    return tm


def breakdown(tm: _Timer) -> dict[str, Any]:
    """Mean and median ms of each piece per solve, and its share of the mean total."""
    rows = tm.per_solve
    total = np.array([r["total"] for r in rows]) * 1e3
    out: dict[str, Any] = {}
    known = np.zeros(len(rows))
    for p in PIECES:
        v = np.array([r[p] for r in rows]) * 1e3
        known += v
        out[p] = {"mean_ms": float(v.mean()), "median_ms": float(np.median(v)),
                  "p99_ms": float(np.percentile(v, 99)),
                  "share": float(v.mean() / total.mean())}
    rest = total - known
    out["numpy_assembly_rest"] = {"mean_ms": float(rest.mean()),
                                  "median_ms": float(np.median(rest)),
                                  "p99_ms": float(np.percentile(rest, 99)),
                                  "share": float(rest.mean() / total.mean())}
    out["total"] = {"mean_ms": float(total.mean()), "median_ms": float(np.median(total)),
                    "p99_ms": float(np.percentile(total, 99))}
    if tm.osqp:
        o = np.array(tm.osqp) * 1e3
        out["osqp_reported"] = {"solve_time_median_ms": float(np.median(o[:, 0])),
                                "solve_time_p99_ms": float(np.percentile(o[:, 0], 99)),
                                "update_time_median_ms": float(np.median(o[:, 1]))}
    # the slowest solves: which piece made them slow
    k = np.argsort(total)[-max(1, len(rows) // 100):]
    out["slowest_1pct_mean_ms"] = {p: float(np.mean([rows[i][p] for i in k]) * 1e3)
                                   for p in (*PIECES, "total")}
    return out


def one(scenario: str, along: str, duration_s: float, cycle: Any, model: Model,
        limits: Limits, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    sc = get_scenario(scenario)
    sc = sc.with_(plant=TruthConfig.model_only(), duration_s=max(duration_s, 1.0))
    cfg = MPCConfig.from_dict({**(overrides or {}), "linearize_along": along})
    ctrl = MPCController(cycle, model, limits, cfg, wind_profile=sc.wind.profile)
    tm = instrument(ctrl)
    x0 = np.asarray(cycle.at(0.0)[0], float).ravel()
    r = run(ctrl, scenario=sc, x0=x0, duration_s=duration_s)
    m = r.metrics
    p = m.average_power_W
    it = r.control.get("qp_iterations", np.array([]))
    viol = {k: {"seconds_beyond": v.seconds_beyond, "worst_excess": v.worst_excess}
            for k, v in m.violations.items() if v.seconds_beyond > 0}
    return {
        "scenario": scenario,
        "linearize_along": along,
        "simulated_s": r.duration_s,
        "terminated_early": r.terminated_early,
        "average_power_W": p if math.isfinite(p) else None,
        "cycles": m.cycles,
        "power_ratio_to_reference": (p / cycle.average_power_W) if math.isfinite(p) else None,
        "solve_ms": stats_ms(r.control.get("solve_ms", [])),
        # CPU time of this thread per solve: free of the preemption a shared machine adds
        "solve_cpu_ms": stats_ms(np.asarray(tm.cpu_s) * 1e3),
        "qp_iterations": stats_ms(it),
        "controller_step_ms": stats_ms(np.asarray(r.control["step_s"]) * 1e3),
        "realtime_factor": r.realtime_factor,
        "wall_time_s": r.wall_time_s,
        # the controller's share of the loop's wall time (the rest: plant, wind, recording)
        "controller_share_of_wall": float(np.sum(r.control["step_s"]) / r.wall_time_s),
        "counts": dict(ctrl.counts),
        "status_counts": dict(ctrl.status_counts),
        "limits_seen": m.limits_seen(),
        "violations": viol,
        "time_per_solve": breakdown(tm),
    }


#: The issue's targets for one MPC solve at the 10 s horizon, ms.
TARGET_MEDIAN_MS, TARGET_P99_MS = 1.0, 5.0


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=275.0,
                    help="simulated seconds per case (3 whole reference cycles: 275)")
    ap.add_argument("--scenarios", nargs="+", default=["calm", "turbulent-10"])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="MPCConfig overrides for every case, e.g. max_iter=200 (values as JSON)")
    a = ap.parse_args(argv)
    if not 0 < a.duration <= 3600:
        ap.error(f"--duration = {a.duration!r} s must be in (0, 3600]")
    for name in a.scenarios:  # before any work: a bad name is one line, not a traceback
        try:
            get_scenario(name)
        except ValueError as exc:
            ap.error(f"--scenarios: {exc}")
    overrides: dict[str, Any] = {}
    for item in a.set:
        key, sep, val = item.partition("=")
        if not sep:
            ap.error(f"--set expects KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(val)
        except json.JSONDecodeError:
            overrides[key] = val
    try:
        MPCConfig.from_dict(overrides)  # a bad key or value fails here, naming it
    except (ValueError, TypeError) as exc:
        ap.error(f"--set: {exc}")
    model, limits = Model(), Limits()
    cycle = tracking_reference(model.params, limits)
    cases = []
    for sc in a.scenarios:
        for along in ("reference", "prediction", "auto"):
            res = one(sc, along, a.duration, cycle, model, limits, overrides)
            cases.append(res)
            s, bd, cpu = res["solve_ms"], res["time_per_solve"], res["solve_cpu_ms"]
            print(f"{sc:<13} {along:<10} P/Pref={res['power_ratio_to_reference'] or math.nan:.4f} "
                  f"solve med/p99/max {s['median']:.2f}/{s['p99']:.2f}/{s['max']:.2f} ms "
                  f"(CPU {cpu['median']:.2f}/{cpu['p99']:.2f}/{cpu['max']:.2f}) "
                  f"iter med/p99 {res['qp_iterations']['median']:.0f}/"
                  f"{res['qp_iterations']['p99']:.0f} "
                  f"step med {res['controller_step_ms']['median']:.3f} ms "
                  f"RTF {res['realtime_factor']:.0f} (controller "
                  f"{100 * res['controller_share_of_wall']:.0f} % of it) "
                  f"rejected {res['counts']['rejected']}",
                  flush=True)
            print("    per solve (mean ms): " + ", ".join(
                f"{k} {bd[k]['mean_ms']:.3f}" for k in (*PIECES, "numpy_assembly_rest")),
                flush=True)
    comparison = {}
    for sc in a.scenarios:
        by = {c["linearize_along"]: c for c in cases if c["scenario"] == sc}
        comparison[sc] = {
            "power_ratio": {m: c["power_ratio_to_reference"] for m, c in by.items()},
            "solve_median_ms": {m: c["solve_ms"]["median"] for m, c in by.items()},
            "solve_p99_ms": {m: c["solve_ms"]["p99"] for m, c in by.items()},
            "solve_cpu_p99_ms": {m: c["solve_cpu_ms"]["p99"] for m, c in by.items()},
            "rejected": {m: c["counts"]["rejected"] for m, c in by.items()},
        }
    # the targets for one solve (linearization update + QP): median and p99, met
    # per case on CPU time (what a shared machine's preemption does not inflate) and on
    # wall time (which a loaded machine does)
    target = {"median": TARGET_MEDIAN_MS, "p99": TARGET_P99_MS}
    meets = {f"{c['scenario']}/{c['linearize_along']}": {
        clock: bool(c[key]["median"] <= TARGET_MEDIAN_MS and c[key]["p99"] <= TARGET_P99_MS)
        for clock, key in (("cpu", "solve_cpu_ms"), ("wall", "solve_ms"))} for c in cases}
    out = {"bench": "mpc", "duration_s": a.duration,
           "reference_average_power_W": cycle.average_power_W,
           "reference_cycle_time_s": cycle.cycle_time_s,
           "mpc_config": MPCConfig.from_dict(overrides).to_dict(), "overrides": overrides,
           "linearization": comparison, "target_solve_ms": target, "meets_target": meets,
           "pass_cpu": all(m["cpu"] for m in meets.values()), "cases": cases}

    print(json.dumps(json_safe(out)))
    return out


if __name__ == "__main__":
    main()
