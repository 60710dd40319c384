"""Wind-field synthesis for a 1-hour run over the ABM's reachable domain: time and memory.

Domain: x in [0, 1600] m, z in [0, 1000] m, Kaimal turbulence, intensity 10 %, default grid
(5 m in height, 0.1 s in advected time). Targets: <= 5 s and <= 1 GB per field.
Run: ``.venv/bin/python benchmarks/bench_wind.py``; prints one JSON object on its last line.
The synthesis time is wall time (the target's) and process CPU time
(``synthesis_cpu_s``: what a loaded machine's preemption does not inflate; the FFTs may
use more than one core, so it can exceed the wall time).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import tracemalloc

from magnus_mpc.site import WindProfile
from sim.wind import TurbulenceConfig, WindConfig, WindField


def one(speed: float, model: str) -> dict[str, float]:
    turb = TurbulenceConfig(intensity=0.1, model=model, x_min_m=0.0, x_max_m=1600.0,
                            z_max_m=1000.0)
    cfg = WindConfig(WindProfile(speed), turb)
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    wf = WindField(cfg, 3600.0, 1)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"synthesis_s": round(dt, 3), "synthesis_cpu_s": round(cpu, 3),
            "peak_alloc_MB": round(peak / 1e6, 1),
            "field_MB": round(wf.nbytes / 1e6, 1), "grid": [len(wf.z_levels), wf.n_xi]}


def main() -> None:
    out: dict[str, object] = {}
    for speed in (10.0, 18.0):
        for model in ("kaimal", "von_karman"):
            out[f"{model}_{speed:g}m_s"] = one(speed, model)
    worst_t = max(v["synthesis_s"] for v in out.values())  # type: ignore[index]
    worst_m = max(v["peak_alloc_MB"] for v in out.values())  # type: ignore[index]
    out["worst_synthesis_s"] = worst_t
    out["worst_peak_alloc_MB"] = worst_m
    out["process_max_rss_MB"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3, 1)
    out["target_s"] = 5.0
    out["target_MB"] = 1000.0
    out["pass"] = bool(worst_t <= 5.0 and worst_m <= 1000.0)
    print(json.dumps(out))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    main()
