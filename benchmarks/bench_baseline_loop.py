"""Plant + baseline controller closed loop at 100 Hz: real-time factor.

Run: ``.venv/bin/python benchmarks/bench_baseline_loop.py``. Last line: one JSON
object. Besides the closed loop it times the bare plant over the same number
of steps, so the rest of the loop's share (controller, records, limit checks) is a ratio
measured in the same run: ``plant_share``, the bare plant's time over the loop's.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from magnus_mpc.control.baseline import BaselineController
from sim.closed_loop import run
from sim.plant import Plant


def main(duration_s: float = 900.0) -> dict:
    best = None
    for _ in range(3):
        r = run(BaselineController(), duration_s=duration_s)
        if best is None or r.wall_time_s < best.wall_time_s:
            best = r
    p = Plant()
    p.reset(np.array([40.0, 40.0, 0.0, 0.0]))
    u, w = np.array([20000.0, 20.0]), np.array([10.0, 0.0])
    n = len(best.t) - 1
    t0 = time.perf_counter()
    for _ in range(n):
        p.step(u, w)
    t_plant = time.perf_counter() - t0
    return {
        "simulated_s": best.duration_s,
        "plant_rate_hz": 100.0,
        "controller_rate_hz": 1.0 / BaselineController().dt,
        "realtime_factor": best.realtime_factor,
        "plant_only_realtime_factor": best.duration_s / t_plant,
        "plant_share": t_plant / best.wall_time_s,
        "controller_step_median_us": float(np.median(best.control["step_s"]) * 1e6),
        "average_power_W": best.metrics.average_power_W,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    print(json.dumps(main()))
