"""Rerun logging overhead on the closed loop (save mode) and recording size per simulated hour.

Run: ``.venv/bin/python benchmarks/bench_rerun.py [DURATION_S]``. Last line: one JSON object.

The baseline controller flies the same run with and without a ``RerunLogger``
(alternating, ``REPEATS`` times each, in this process, after a warm-up that
pays the one-off import of rerun). Two figures:

- ``overhead_ratio``: ``(with - without) / without`` of the best wall time of
  ``run()`` (which includes the logger's ``start``, its per-step calls, and its
  batched ``finish`` with file writing and renaming). On a shared, noisy
  machine this difference of two noisy times scatters by tens of percent
  (``overhead_ratio_paired_median``: the median over the alternating pairs).
- ``overhead_ratio_direct``: the time spent inside the logger's own calls
  (timed around each call), over the loop's wall time without logger — the
  same cost, measured without subtracting two noisy numbers. Target: <= 0.15
  (``pass``). The loop measured is the fastest one (the baseline rule, ~700x real
  time), so the ratio is the worst case: the logger's own cost per simulated second
  is the same under the MPC, whose loop is about ten times slower.

The size per simulated hour scales this run's recording (default settings:
time series at the plant rate, scene at 10 Hz) and a lighter one (time series
decimated to 10 Hz).
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.viz.rerun_log import RerunLogger
from sim.closed_loop import run

REPEATS = 5
#: The logger's share of the loop's wall time it may take (``overhead_ratio_direct``).
OVERHEAD_TARGET = 0.15


class _Timed:
    """Forwards to a logger and adds up the wall time spent in its calls."""

    def __init__(self, inner: RerunLogger) -> None:
        self.inner, self.start_s, self.steps_s, self.finish_s, self.n = inner, 0.0, 0.0, 0.0, 0

    def start(self, meta: dict[str, Any]) -> None:
        t = time.perf_counter()
        self.inner.start(meta)
        self.start_s += time.perf_counter() - t

    def control_step(self, *args: Any) -> None:
        t = time.perf_counter()
        self.inner.control_step(*args)
        self.steps_s += time.perf_counter() - t
        self.n += 1

    def finish(self, r: Any) -> None:
        t = time.perf_counter()
        self.inner.finish(r)
        self.finish_s += time.perf_counter() - t


def _timed(duration_s: float, logger: Any) -> float:
    t0 = time.perf_counter()
    run(BaselineController(), duration_s=duration_s, wind=(10.0, 0.0), logger=logger)
    return time.perf_counter() - t0


def main(duration_s: float = 900.0) -> dict:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.rrd"
        light = Path(d) / "light.rrd"

        def logger(p: Path, **kw: Any) -> RerunLogger:
            return RerunLogger(f"save:{p}", wind=(10.0, 0.0), out=io.StringIO(), **kw)

        _timed(10.0, logger(path))  # warm-up: the first import of rerun is a one-off cost
        without, with_log, direct = [], [], []
        for _ in range(REPEATS):
            without.append(_timed(duration_s, None))
            tl = _Timed(logger(path))
            with_log.append(_timed(duration_s, tl))
            direct.append(tl)
        size = path.stat().st_size
        _timed(duration_s, logger(light, series_hz=10.0))
        size_light = light.stat().st_size
    t_without, t_with = min(without), min(with_log)
    cost = [x.start_s + x.steps_s + x.finish_s for x in direct]
    direct_ratio = statistics.median(cost) / t_without
    hours = duration_s / 3600.0
    return {
        "simulated_s": duration_s,
        "repeats": REPEATS,
        "loop_wall_s_without_logger": t_without,
        "loop_wall_s_with_logger": t_with,
        "overhead_ratio": (t_with - t_without) / t_without,
        "overhead_ratio_paired_median": statistics.median(
            (w - o) / o for w, o in zip(with_log, without, strict=True)),
        "overhead_ratio_direct": direct_ratio,
        "overhead_target": OVERHEAD_TARGET,
        "pass": bool(direct_ratio <= OVERHEAD_TARGET),
        "logger_start_s": statistics.median(x.start_s for x in direct),
        "logger_control_step_us": statistics.median(x.steps_s / x.n for x in direct) * 1e6,
        "logger_finish_s": statistics.median(x.finish_s for x in direct),
        "recording_MB": size / 1e6,
        "recording_MB_per_sim_hour": size / 1e6 / hours,
        "recording_MB_per_sim_hour_series_10Hz": size_light / 1e6 / hours,
        "plant_rate_hz": 100.0,
        "scene_hz": 10.0,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("duration", nargs="?", type=float, default=900.0,
                    help="simulated s per run (default 900)")
    a = ap.parse_args()
    if not 0 < a.duration <= 86400:
        ap.error(f"duration = {a.duration!r} s must be in (0, 86400]")
    print(json.dumps(main(a.duration)))
