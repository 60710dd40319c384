"""Rerun logging overhead on the closed loop (save mode) and recording size per simulated hour.

Run: ``.venv/bin/python benchmarks/bench_rerun.py [DURATION_S]``. Last line: one JSON object.
The baseline controller flies the same run with and without a ``RerunLogger``
(alternating, best of ``REPEATS`` each, in this process), so the overhead is a
ratio measured on the same machine at the same time: ``(with - without) / without``
of the wall time of ``run()`` (which includes the logger's ``start`` and its
batched ``finish``, file writing and renaming included). The size per simulated
hour scales the recording of this run (default settings: time series at the
plant rate, scene at 10 Hz) and of a lighter one (time series decimated to 10 Hz).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.viz.rerun_log import RerunLogger
from sim.closed_loop import run

REPEATS = 3


def _timed(duration_s: float, logger: RerunLogger | None) -> float:
    t0 = time.perf_counter()
    run(BaselineController(), duration_s=duration_s, wind=(10.0, 0.0), logger=logger)
    return time.perf_counter() - t0


def main(duration_s: float = 900.0) -> dict:
    with tempfile.TemporaryDirectory() as d, open("/dev/null", "w") as quiet:
        path = Path(d) / "bench.rrd"
        light = Path(d) / "light.rrd"
        _timed(10.0, RerunLogger(f"save:{path}", wind=(10.0, 0.0), out=quiet))  # warm-up
        without, with_log = [], []
        for _ in range(REPEATS):
            without.append(_timed(duration_s, None))
            with_log.append(_timed(duration_s, RerunLogger(f"save:{path}", wind=(10.0, 0.0),
                                                           out=quiet)))
        size = path.stat().st_size
        _timed(duration_s, RerunLogger(f"save:{light}", wind=(10.0, 0.0), series_hz=10.0,
                                       out=quiet))
        size_light = light.stat().st_size
    t_without, t_with = min(without), min(with_log)
    hours = duration_s / 3600.0
    return {
        "simulated_s": duration_s,
        "loop_wall_s_without_logger": t_without,
        "loop_wall_s_with_logger": t_with,
        "overhead_ratio": (t_with - t_without) / t_without,
        "overhead_target": 0.15,
        "recording_MB": size / 1e6,
        "recording_MB_per_sim_hour": size / 1e6 / hours,
        "recording_MB_per_sim_hour_series_10Hz": size_light / 1e6 / hours,
        "plant_rate_hz": 100.0,
        "scene_hz": 10.0,
    }


if __name__ == "__main__":
    print(json.dumps(main(float(sys.argv[1]) if len(sys.argv) > 1 else 900.0)))
