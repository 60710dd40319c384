"""Benchmark: formulation 4 case 3, cold start, one generated start (target <= 5 s wall).

Prints where the time goes (problem construction, the coarse search, the
refinement; NLP function evaluations vs IPOPT's own work, which is dominated
by the linear solver), the linear solvers that load, and a mesh-convergence
table (Pavg vs intervals per phase of the final mesh; above 30 the starts are
searched on 30 and the best refined). The last line is one
JSON object with every figure.

Run: .venv/bin/python benchmarks/bench_cycle.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

from magnus_mpc.cycle import SolverOptions, formulation, optimize
from magnus_mpc.cycle.solve import CycleOptimizationError

TARGET_S = 5.0


def cold_start(repeats: int) -> dict[str, object]:
    walls, solves, builds, evals, iters, pavg = [], [], [], [], [], 0.0
    cyc = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        cyc = optimize(formulation(4, 3), n_starts=1)
        walls.append(time.perf_counter() - t0)
        solves.append(cyc.solver["solve_time_s"])
        builds.append(cyc.solver["build_time_s"])
        first = cyc.solver["starts"][0]
        evals.append(sum(first["timing_s"].values())
                     + sum(cyc.solver["refinement"]["timing_s"].values()))
        iters.append(cyc.solver["iterations"])
        pavg = cyc.average_power_W
        timing = cyc.solver["timing_s"]
        refine = cyc.solver["refinement"]
    solve = statistics.median(solves)
    ev = statistics.median(evals)
    return {
        "wall_s_median": statistics.median(walls),
        "wall_s_all": walls,
        "build_s_median": statistics.median(builds),
        "ipopt_solve_s_median": solve,
        "nlp_function_evals_s (search + refinement)": ev,
        "ipopt_internal_s (mostly the linear solver)": solve - ev,
        "function_eval_share": ev / solve,
        "refinement_function_eval_breakdown_s": timing,
        "iterations": iters[0],
        "mesh": f"search {cyc.solver['search_intervals_per_phase']} -> final "
                f"{cyc.solver['intervals_per_phase']} intervals/phase",
        "refinement": refine,
        "average_power_W": pavg,
        "meets_target": statistics.median(walls) <= TARGET_S,
    }


_PROBE = """
import casadi as ca
x = ca.SX.sym("x", 2)
s = ca.nlpsol("t", "ipopt", {"x": x, "f": ca.sumsqr(x - 1), "g": x[0] + x[1]},
              {"ipopt.linear_solver": %r, "ipopt.print_level": 0, "print_time": False,
               "ipopt.sb": "yes"})
s(x0=[0, 0], lbg=0, ubg=1)
print(s.stats()["return_status"])
"""


def linear_solvers() -> dict[str, object]:
    """Probe each IPOPT linear solver in a subprocess (a missing one may crash the process)."""
    out: dict[str, object] = {}
    for name in ("mumps", "ma27", "ma57", "ma86", "ma97", "spral", "pardiso"):
        r = subprocess.run([sys.executable, "-c", _PROBE % name], capture_output=True,
                           text=True, timeout=60, check=False)
        ok = r.returncode == 0 and "Solve_Succeeded" in r.stdout
        out[name] = "loads" if ok else f"not available (exit {r.returncode})"
    for name, st in out.items():
        if st == "loads" and name != "mumps":
            t0 = time.perf_counter()
            try:
                optimize(formulation(4, 3), n_starts=1,
                         options=SolverOptions(linear_solver=name))
                out[name] = {"wall_s": time.perf_counter() - t0}
            except CycleOptimizationError as exc:
                out[name] = {"status": exc.status}
    return out


def mesh_table(meshes: tuple[int, ...]) -> list[dict[str, object]]:
    rows = []
    for m in meshes:
        t0 = time.perf_counter()
        try:
            cyc = optimize(formulation(4, 3, intervals_per_phase=m), n_starts=1,
                           options=SolverOptions(max_iter=3000))
            rows.append({"intervals_per_phase": m, "average_power_W": cyc.average_power_W,
                         "net_objective_W": cyc.net_objective_W,
                         "cycle_time_s": cyc.cycle_time_s, "iterations":
                         cyc.solver["iterations"], "status": cyc.solver["status"],
                         "wall_s": time.perf_counter() - t0})
        except CycleOptimizationError as exc:
            rows.append({"intervals_per_phase": m, "status": exc.status,
                         "wall_s": time.perf_counter() - t0})
        r = rows[-1]
        print(f"mesh {m:3d}: {r.get('average_power_W', float('nan')) / 1e3:8.3f} kW  "
              f"{r['status']}  {r['wall_s']:.1f} s", file=sys.stderr, flush=True)
    return rows


def main() -> None:
    quick = "--quick" in sys.argv
    res: dict[str, object] = {"benchmark": "cycle formulation 4-3 cold start, 1 start",
                              "target_wall_s": TARGET_S}
    res["cold_start"] = cold_start(1 if quick else 3)
    print(json.dumps(res["cold_start"], indent=1), file=sys.stderr)
    res["linear_solvers"] = linear_solvers()
    res["mesh_convergence"] = mesh_table((15, 20, 30) if quick else (15, 20, 30, 45, 60, 90, 120))
    res["notes"] = ("NLP built in CasADi SX (the expanded graph, what expand=True gives); "
                    "variables and constraints scaled; function evaluations are a small "
                    "share of the solve, so JIT compilation cannot pay its compile time.")
    print(json.dumps(res))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a coarser, faster run")
    ap.parse_args()
    main()
