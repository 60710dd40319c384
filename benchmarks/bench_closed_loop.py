"""The flagship closed loop's speed: MPC + UKF on turbulent-10 with the full truth plant.

Plant and limit checks at 100 Hz, the MPC's guard and the UKF at 50 Hz, the QP at 10 Hz,
sensors at their rates (``magnus-mpc simulate --controller mpc --scenario turbulent-10``).
Target: real-time factor >= 100 (simulated seconds per wall-clock second of the loop; the
reference and the wind field are built before the clock starts). The machine is shared:
the wall-clock figure drops under load, so the factor on process CPU time is printed too,
with the split of the loop's wall time into the controller's steps, the estimator's steps
and the rest (plant, wind, sensors, records), from the run's own step timers.
Run: ``.venv/bin/python benchmarks/bench_closed_loop.py [--duration 120] [--repeats 3]
[--seed 0]``; last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from magnus_mpc.cli.stack import build_stack
from sim.closed_loop import run
from sim.scenarios import BUILTIN


def _once(duration: float, seed: int) -> dict[str, float]:
    sc = BUILTIN["turbulent-10"]
    stack = build_stack("mpc", "ukf", sc)
    world = sc.build(seed)
    c0 = time.process_time()
    r = run(stack.controller, scenario=world, estimator=stack.estimator, x0=stack.x0,
            duration_s=duration)
    cpu = time.process_time() - c0
    ctrl = float(np.sum(r.control["step_s"]))
    est = float(np.sum(r.control["estimator_step_s"]))
    return {"realtime_factor": r.realtime_factor, "realtime_factor_cpu_time": r.duration_s / cpu,
            "wall_s": r.wall_time_s, "controller_share": ctrl / r.wall_time_s,
            "estimator_share": est / r.wall_time_s,
            "world_share": 1.0 - (ctrl + est) / r.wall_time_s,
            "controller_step_ms_median": float(np.median(r.control["step_s"])) * 1e3,
            "estimator_step_ms_median": float(np.median(r.control["estimator_step_s"])) * 1e3,
            "average_power_W": r.metrics.average_power_W}


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=3, help="runs; the fastest is reported")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if not (0 < a.duration <= 600 and a.repeats >= 1 and a.seed >= 0):
        ap.error("need 0 < --duration <= 600 (the scenario's wind), --repeats >= 1 and "
                 "--seed >= 0")
    runs = [_once(a.duration, a.seed) for _ in range(a.repeats)]
    best = max(runs, key=lambda d: d["realtime_factor"])
    out = {k: round(v, 4) for k, v in best.items()}
    out.update({"simulated_s": a.duration, "seed": a.seed, "repeats": a.repeats,
                "realtime_factor_all": [round(d["realtime_factor"], 1) for d in runs],
                "target_realtime_factor": 100.0,
                "pass": bool(best["realtime_factor"] >= 100.0)})
    return out


if __name__ == "__main__":
    print(json.dumps(main()))
