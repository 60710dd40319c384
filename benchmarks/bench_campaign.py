"""Campaign throughput: the same runs on the local process pool and on a Dask LocalCluster.

Usage::

    .venv/bin/python benchmarks/bench_campaign.py [--runs N] [--duration S]
        [--controller mpc] [--estimator ukf] [--workers 2] [--rounds R] [--dask-default]

The grid is the issue's shape (MPC + UKF, wind speeds x turbulence intensities x seeds),
cut to ``--runs`` runs of ``--duration`` s each. Both executors get ``--workers`` worker
processes and start cold (the pool spawns its processes, the cluster its workers: the
start-up is part of the figure). The tracking references are optimized once before
timing, so both measure flying. Last line: one JSON object with wall times, runs per
minute and ``dask_overhead`` = Dask wall / pool wall - 1 (target <= 0.10; Dask as the
campaign runs it, with :class:`sim.dask_workers.QuietWorkers`; ``--dask-default`` also
times the workers' own settings), the sum of the runs' own wall times on each executor
(``sum_run_wall_s``, ``sum_run_wall_dask_s``: slower flying inside the workers versus
scheduling), and whether every run gave the same figures on all (``same_rows``,
``rows_differing``). ``--rounds`` repeats the executors, every other round in reverse
order, so that a drift of this shared machine's speed falls on all of them alike
(``round_walls_s`` has each round). Do not edit the package while it runs: the Dask
workers start after the pool's and would import the edited code.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from magnus_mpc.cli.stack import build_stack
from sim.campaign import CampaignSpec, load_results, run_campaign

SPEEDS = (8.0, 10.0, 12.0, 14.0, 16.0)
#: Row figures that must agree between the executors (seeded runs: bit for bit).
SAME_KEYS = ("status", "average_power_W", "max_rope_force_N", "min_altitude_m", "cycles",
             "fallbacks_shifted")
INTENSITIES = (0.05, 0.10, 0.15, 0.20)


def _same(a: object, b: object) -> bool:
    """Equal, or both NaN."""
    nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return a == b or nan


def _spec(n: int, duration: float, controller: str, estimator: str) -> CampaignSpec:
    """The first ``n`` runs of 5 speeds x 4 intensities x seeds."""
    n_speed = min(len(SPEEDS), max(1, math.ceil(n / (len(INTENSITIES) * 1))))
    n_ti = min(len(INTENSITIES), max(1, math.ceil(n / n_speed)))
    seeds = max(1, math.ceil(n / (n_speed * n_ti)))
    return CampaignSpec(controllers=(controller,), estimators=(estimator,),
                        scenarios=("turbulent-10",), wind_speeds_m_s=SPEEDS[:n_speed],
                        turbulence_intensities=INTENSITIES[:n_ti], seeds=seeds,
                        duration_s=duration, entropy=2026, name="bench")


def _one(kind: str, spec: CampaignSpec, out: Path, ids: list[str],
         workers: int) -> tuple[float, list[dict]]:
    """Run ``ids`` on one executor from a cold start: (wall s, rows)."""
    t0 = time.perf_counter()
    if kind == "pool":
        run_campaign(spec, out, build_stack, workers=workers, only=ids)
    else:
        from dask.distributed import LocalCluster

        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            run_campaign(spec, out, build_stack, scheduler=cluster.scheduler_address,
                         only=ids, quiet_dask_workers=kind == "dask")
    return time.perf_counter() - t0, load_results(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8, help="number of runs (default 8)")
    ap.add_argument("--duration", type=float, default=60.0,
                    help="simulated time of each run, s (default 60; the issue: 600)")
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--estimator", default="ukf")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1,
                    help="repeat the executors, in reverse order every other round "
                         "(cancels a drift of the machine's speed; default 1)")
    ap.add_argument("--dask-default", action="store_true",
                    help="also time Dask with the workers' own settings (no QuietWorkers)")
    a = ap.parse_args()
    if a.runs < 1 or a.workers < 1 or a.rounds < 1 or not a.duration > 0:
        ap.error("--runs, --workers and --rounds must be >= 1, --duration > 0")
    from magnus_mpc.cli.stack import CONTROLLERS, ESTIMATORS

    for flag, v, known in (("--controller", a.controller, CONTROLLERS),
                           ("--estimator", a.estimator, ESTIMATORS)):
        if v not in known:
            ap.error(f"{flag} {v!r} is not one of {', '.join(known)}")
    spec = _spec(a.runs, a.duration, a.controller, a.estimator)
    ids = [r.run_id for r in spec.runs()][: a.runs]
    tic = time.perf_counter()
    for v in spec.wind_speeds_m_s or ():  # warm the reference cache (not timed)
        rs = next(r for r in spec.runs() if r.wind_speed_m_s == v)
        from sim.campaign import scenario_for

        build_stack(a.controller, a.estimator, scenario_for(rs))
    warm_s = time.perf_counter() - tic
    kinds = ["pool", "dask"] + (["dask-default"] if a.dask_default else [])
    wall = {k: 0.0 for k in kinds}
    own = {k: 0.0 for k in kinds}
    rounds: list[dict[str, float]] = []
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.rounds):
            this: dict[str, float] = {}
            for k in kinds if i % 2 == 0 else kinds[::-1]:
                w, r = _one(k, spec, Path(tmp) / f"{k}-{i}", ids, a.workers)
                wall[k] += w
                own[k] += sum(x["sim_wall_s"] for x in r)
                this[k] = w
                rows[f"{k}-{i}"] = r
            rounds.append(this)
    # the same seeded runs must give the same figures everywhere, run by run
    base = {x["run_id"]: x for x in rows["pool-0"]}
    differ = sorted({x["run_id"] for rs in rows.values() for x in rs
                     if x["run_id"] not in base
                     or not all(_same(x[f], base[x["run_id"]][f]) for f in SAME_KEYS)})
    same = not differ and all(len(rs) == len(base) for rs in rows.values())
    errors = sum(x["status"] == "error" for rs in rows.values() for x in rs)
    n = len(ids) * a.rounds
    out = {
        "runs": len(ids), "rounds": a.rounds, "duration_s": a.duration,
        "controller": a.controller, "estimator": a.estimator, "workers": a.workers,
        "reference_warmup_s": warm_s,
        "pool_wall_s": wall["pool"], "dask_wall_s": wall["dask"],
        "pool_runs_per_min": 60.0 * n / wall["pool"],
        "dask_runs_per_min": 60.0 * n / wall["dask"],
        # Dask with QuietWorkers (what the campaign does) against the process pool
        "dask_overhead": wall["dask"] / wall["pool"] - 1.0, "target_overhead": 0.10,
        # the runs' own wall time (flying, inside the workers) on each executor: what of
        # the overhead is slower flying and what is scheduling
        "sum_run_wall_s": own["pool"], "sum_run_wall_dask_s": own["dask"],
    }
    if a.dask_default:
        out.update({"dask_default_wall_s": wall["dask-default"],
                    "dask_default_overhead": wall["dask-default"] / wall["pool"] - 1.0,
                    "sum_run_wall_dask_default_s": own["dask-default"]})
    out.update({"round_walls_s": rounds, "same_rows": same, "rows_differing": differ,
                "errors": errors})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
