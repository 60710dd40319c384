"""Closed loop in the world (full truth plant + wind field + sensors + faults + baseline).

Plant and limit checks at 100 Hz, baseline at 50 Hz, sensors at their rates, on the
``turbulent-10`` and ``sensor-faults`` scenarios (600 s each). Target: real-time factor
>= 100 (simulated seconds per wall-clock second of the loop; the one-off wind synthesis
is timed separately). The machine is shared: the wall-clock figure drops under load, so
the factor on process CPU time is printed too. Also the cost per plant step of the
pieces, measured alone.
Run: ``.venv/bin/python benchmarks/bench_world_loop.py``; last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from magnus_mpc.control.baseline import BaselineController
from sim.closed_loop import run
from sim.scenarios import BUILTIN


def _loop(name: str, repeats: int = 3) -> dict[str, float]:
    sc = BUILTIN[name]
    best_rtf, best_cpu, best_build = 0.0, 0.0, float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        world = sc.build()
        build = time.perf_counter() - t0
        c0 = time.process_time()
        r = run(BaselineController(), scenario=world)
        cpu = time.process_time() - c0
        best_rtf = max(best_rtf, r.realtime_factor)
        best_cpu = max(best_cpu, r.duration_s / cpu)
        best_build = min(best_build, build)
    return {"realtime_factor": round(best_rtf, 1),
            "realtime_factor_cpu_time": round(best_cpu, 1),
            "world_build_s": round(best_build, 3),
            "simulated_s": round(r.duration_s, 2), "measurements": len(r.measurements),
            "average_power_W": r.metrics.average_power_W}


def _pieces(n: int = 20_000) -> dict[str, float]:
    world = BUILTIN["turbulent-10"].build()
    p, wf, sens = world.plant, world.wind, world.sensors
    p.reset(np.array([300.0, 300.0, 0.0, 0.0]), u0=np.array([20_000.0, 30.0]))
    u = np.array([20_000.0, 30.0])
    w = np.array([10.0, 0.0])
    t0 = time.perf_counter()
    for _ in range(n):
        p.step(u, w)
        if p.terminated:
            p.reset(np.array([300.0, 300.0, 0.0, 0.0]), u0=u)
    t_plant = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for k in range(n):
        wf.sample_point(300.0, 300.0, k * 0.01)
    t_wind = (time.perf_counter() - t0) / n
    sens.reset(0.0)
    t0 = time.perf_counter()
    for k in range(n):
        sens.step(k * 0.01, p)
    t_sens = (time.perf_counter() - t0) / n
    return {"plant_step_us": round(t_plant * 1e6, 2), "wind_sample_us": round(t_wind * 1e6, 2),
            "sensors_step_us": round(t_sens * 1e6, 2)}


def main() -> dict:
    out: dict = {name: _loop(name) for name in ("turbulent-10", "sensor-faults")}
    out["per_plant_step"] = _pieces()
    out["worst_realtime_factor"] = min(v["realtime_factor"] for k, v in out.items()
                                       if k != "per_plant_step")
    out["target_realtime_factor"] = 100.0
    out["pass"] = bool(out["worst_realtime_factor"] >= 100.0)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    print(json.dumps(main()))
