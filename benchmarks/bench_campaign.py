"""Campaign throughput: the same runs on the local process pool and on a Dask LocalCluster.

Usage::

    .venv/bin/python benchmarks/bench_campaign.py [--runs N] [--duration S]
        [--controller mpc] [--estimator ukf] [--workers 2]

The grid is the issue's shape (MPC + UKF, wind speeds x turbulence intensities x seeds),
cut to ``--runs`` runs of ``--duration`` s each. Both executors get ``--workers`` worker
processes and start cold (the pool spawns its processes, the cluster its workers: the
start-up is part of the figure). The tracking references are optimized once before
timing, so both measure flying. Last line: one JSON object with wall times, runs per
minute and ``dask_overhead`` = Dask wall / pool wall - 1 (target <= 0.10), the sum of
the runs' own wall times on each executor (``sum_run_wall_s``, ``sum_run_wall_dask_s``:
slower flying inside the workers versus scheduling), and whether every run gave the same
figures on both (``same_rows``, ``rows_differing``). Do not edit the package while it
runs: the Dask workers start after the pool's and would import the edited code.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8, help="number of runs (default 8)")
    ap.add_argument("--duration", type=float, default=60.0,
                    help="simulated time of each run, s (default 60; the issue: 600)")
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--estimator", default="ukf")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    if a.runs < 1 or a.workers < 1 or not a.duration > 0:
        ap.error("--runs and --workers must be >= 1, --duration > 0")
    spec = _spec(a.runs, a.duration, a.controller, a.estimator)
    ids = [r.run_id for r in spec.runs()][: a.runs]
    tic = time.perf_counter()
    for v in spec.wind_speeds_m_s or ():  # warm the reference cache (not timed)
        rs = next(r for r in spec.runs() if r.wind_speed_m_s == v)
        from sim.campaign import scenario_for

        build_stack(a.controller, a.estimator, scenario_for(rs))
    warm_s = time.perf_counter() - tic
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_campaign(spec, Path(tmp) / "pool", build_stack, workers=a.workers, only=ids)
        pool_s = time.perf_counter() - t0
        pool_rows = load_results(Path(tmp) / "pool")

        from dask.distributed import LocalCluster

        t0 = time.perf_counter()
        with LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            run_campaign(spec, Path(tmp) / "dask", build_stack,
                         scheduler=cluster.scheduler_address, only=ids)
        dask_s = time.perf_counter() - t0
        dask_rows = load_results(Path(tmp) / "dask")
    # the same seeded runs must give the same figures on both executors, run by run
    dask_by_id = {r["run_id"]: r for r in dask_rows}
    differ = sorted(x["run_id"] for x in pool_rows
                    if not all(_same(x[k], dask_by_id[x["run_id"]][k]) for k in SAME_KEYS))
    same = not differ and len(dask_rows) == len(pool_rows)
    errors = sum(r["status"] == "error" for r in pool_rows + dask_rows)
    sim_s = sum(r["sim_wall_s"] for r in pool_rows)
    sim_dask_s = sum(r["sim_wall_s"] for r in dask_rows)
    print(json.dumps({
        "runs": len(ids), "duration_s": a.duration, "controller": a.controller,
        "estimator": a.estimator, "workers": a.workers, "reference_warmup_s": warm_s,
        "pool_wall_s": pool_s, "dask_wall_s": dask_s,
        "pool_runs_per_min": 60.0 * len(ids) / pool_s,
        "dask_runs_per_min": 60.0 * len(ids) / dask_s,
        "dask_overhead": dask_s / pool_s - 1.0, "target_overhead": 0.10,
        # the runs' own wall time (flying, inside the workers) on each executor: what of
        # the overhead is slower flying and what is scheduling
        "sum_run_wall_s": sim_s, "sum_run_wall_dask_s": sim_dask_s,
        "same_rows": same, "rows_differing": differ, "errors": errors,
    }))


if __name__ == "__main__":
    main()
