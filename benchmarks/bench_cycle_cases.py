"""Every case of the study from the built-in initialization, with the replay check.

For each formulation/case (and the sloped-wind and shear variants of 4-3):
power-only Pavg, net objective, cycle time, loops, solve time, and the replay
through ``sim.plant`` (replayed Pavg and closure error). The last line is one
JSON object.

Run: .venv/bin/python benchmarks/bench_cycle_cases.py [--n-starts S]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from scipy.signal import find_peaks

from magnus_mpc.cli.optimize import replay_cycle
from magnus_mpc.cycle import formulation, optimize
from magnus_mpc.cycle.reference import json_safe
from magnus_mpc.site import WindProfile


def _loops(cyc) -> int:
    t = np.linspace(0.0, cyc.cycle_time_s, 3000)
    x, _ = cyc.at(t)
    peaks, _ = find_peaks(np.concatenate([x[:, 1], x[:1, 1]]), prominence=15.0)
    return len(peaks)


def main() -> None:
    n_starts = int(sys.argv[sys.argv.index("--n-starts") + 1]) if "--n-starts" in sys.argv else 3
    cases = [
        ("4-1", formulation(4, 1)), ("4-2", formulation(4, 2)), ("4-3", formulation(4, 3)),
        ("4-3 wind +15 deg", formulation(4, 3, wind=WindProfile(slope_deg=15.0))),
        ("4-3 wind -15 deg", formulation(4, 3, wind=WindProfile(slope_deg=-15.0))),
        ("4-3 shear alpha 0.14 (10 m/s at 10 m)",
         formulation(4, 3, wind=WindProfile(kind="power", alpha=0.14))),
        ("4-3 log law (10 m/s at 10 m, z0 0.03 m)", formulation(4, 3,
                                                               wind=WindProfile(kind="log"))),
        ("3-1", formulation(3, 1)), ("3-1 penalty x0.2", formulation(3, 1, penalty_scale=0.2)),
        ("2-1", formulation(2, 1)), ("2-2", formulation(2, 2)),
        ("1-1", formulation(1, 1)), ("1-2", formulation(1, 2)), ("1-3", formulation(1, 3)),
        ("1-4", formulation(1, 4)),
    ]
    rows = []
    for name, f in cases:
        ns = max(n_starts, 5) if name.startswith("1-") else n_starts
        t0 = time.perf_counter()
        cyc = optimize(f, n_starts=ns)
        wall = time.perf_counter() - t0
        rep = replay_cycle(cyc)
        row = {"case": name, "n_starts": ns, "average_power_W": cyc.average_power_W,
               "net_objective_W": cyc.net_objective_W, "energy_J": cyc.energy_J,
               "cycle_time_s": cyc.cycle_time_s, "loops": _loops(cyc),
               "status": cyc.solver["status"], "wall_s": wall, **rep}
        rows.append(row)
        print(f"{name:42s} {cyc.average_power_W / 1e3:8.2f} kW  "
              f"net {cyc.net_objective_W / 1e3:8.2f}"
              f"  t_f {cyc.cycle_time_s:6.1f} s  loops {row['loops']}  {wall:6.1f} s  replay "
              f"{100 * rep['replay_power_error_rel']:.2f} %  closure {rep['closure_error']:.2f} m",
              file=sys.stderr, flush=True)
    print(json.dumps(json_safe({"benchmark": "cycle cases", "rows": rows}), allow_nan=False))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-starts", type=int, default=3, help="generated starts per case")
    a = ap.parse_args()
    if a.n_starts < 1:
        ap.error(f"--n-starts = {a.n_starts} must be >= 1")
    main()
