# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 01 — Reproduce the offline cycle study
#
# Every formulation of spec section 6 is solved with `magnus_mpc.cycle.optimize`, then the
# spin-limit sweep of formulation 4-3, the feasible-region analysis (the study's Fig. 12)
# and the heuristic baseline in closed loop. The last table sets the obtained figures
# against the ones the study quotes. Everything printed here is computed in this notebook.
#
# `FAST_MODE` (environment variable `MAGNUS_MPC_FAST=1`, or the parameter cell below)
# uses one optimizer start, coarser meshes, fewer sweep points and a shorter baseline
# run: the figures then come from a cheaper solve and may differ from the full run.

# %% tags=["parameters"]
import os

FAST_MODE = os.environ.get("MAGNUS_MPC_FAST", "0") == "1"
OUT_DIR = os.environ.get("MAGNUS_MPC_OUT", "out/notebooks")

# %%
import time
from pathlib import Path

import matplotlib

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.cycle import CASES, formulation, optimize
from magnus_mpc.cycle.analysis import feasible_regions
from magnus_mpc.cycle.solve import SPIN_SWEEP_RPM, spin_limit_sweep
from magnus_mpc.site import WindProfile
from magnus_mpc.viz.plots import plot_cycle, plot_feasible_regions, plot_spin_sweep
from sim.closed_loop import run

out = Path(OUT_DIR) / "01_reproduce_study"
out.mkdir(parents=True, exist_ok=True)
N_STARTS = 1 if FAST_MODE else 3
print(f"FAST_MODE={FAST_MODE}, starts per case {N_STARTS}, figures in {out}")

# %% [markdown]
# ## All formulations
#
# Formulation 1 (fixed 300 s, four penalty weights), 2 (imposed ascend/descend phases),
# 3 (free cycle time from a fixed start), 4 (free boundary; case 2 with a 1600 m rope;
# case 3 with periodic controls), plus the variants of the spec: formulation 3 with the
# penalty scaled by 0.2 (the setting that gives the study's ~12 s cycle) and 4-3 in a
# wind tilted by +-15 deg. Formulation 1 gets more starts (its optimum has several loops
# and many local optima).

# %%
#: Fast mode: coarser final meshes (intervals per phase), solved without a search mesh.
FAST_MESH = {1: 60, 2: 20, 3: None, 4: 30}


def mesh(number):
    return {"intervals_per_phase": FAST_MESH[number]} if FAST_MODE and FAST_MESH[number] else {}


def case_list():
    rows = []
    for number, cases in CASES.items():
        for case in cases:
            rows.append((f"{number}-{case}", formulation(number, case, **mesh(number))))
    rows.append(("3-1 penalty x0.2", formulation(3, 1, penalty_scale=0.2)))
    for slope in (15.0, -15.0):
        rows.append((f"4-3 wind {slope:+.0f} deg",
                     formulation(4, 3, wind=WindProfile(slope_deg=slope), **mesh(4))))
    return rows


cycles = {}
for name, f in case_list():
    n = (5 if not FAST_MODE else 1) if name.startswith("1-") else N_STARTS
    t0 = time.perf_counter()
    cyc = optimize(f, n_starts=n)
    wall = time.perf_counter() - t0
    cycles[name] = cyc
    print(f"{name:18s} Pavg {cyc.average_power_W / 1e3:7.2f} kW   net "
          f"{cyc.net_objective_W / 1e3:7.2f} kW   t_f {cyc.cycle_time_s:6.1f} s   "
          f"{cyc.solver['status']:>18s}   {wall:5.1f} s")

# %% [markdown]
# ### Study-style cycle figures
#
# z(x), winch force, spin, rope speed, Cl / Cd and power over one cycle, for the three
# cases of formulation 4 and for the short cycle of formulation 3.

# %%
for name in ("4-1", "4-2", "4-3", "3-1", "2-1", "1-1"):
    fig = plot_cycle(cycles[name], out / f"cycle_{name}.png")
    plt.show()
    plt.close(fig)

# %% [markdown]
# ## Spin-limit sweep (formulation 4-3)
#
# Each limit is warm-started from the previous (tighter) one, so the net objective
# cannot fall along the sweep unless a solve fails; the table flags it if it does.

# %%
rpm = (50.0, 100.0, 150.0) if FAST_MODE else SPIN_SWEEP_RPM
t0 = time.perf_counter()
sweep = spin_limit_sweep(rpm, n_starts=N_STARTS, intervals=30 if FAST_MODE else None)
print(f"sweep of {len(rpm)} limits in {time.perf_counter() - t0:.1f} s")
pavg = [c.average_power_W for c in sweep]
net = [c.net_objective_W for c in sweep]
print(f"{'rpm':>6s} {'Pavg kW':>9s} {'net kW':>9s} {'t_f s':>7s}  monotone net")
for i, (r, c) in enumerate(zip(rpm, sweep, strict=True)):
    mono = i == 0 or net[i] >= net[i - 1] - 1e-6 * abs(net[i - 1])
    print(f"{r:6.0f} {c.average_power_W / 1e3:9.2f} {c.net_objective_W / 1e3:9.2f} "
          f"{c.cycle_time_s:7.1f}  {'yes' if mono else 'NO'}")
fig = plot_spin_sweep(rpm, pavg, net, out / "spin_sweep.png")
plt.show()
plt.close(fig)

# %% [markdown]
# The spec notes that the study's plateau near 150 rpm does not appear with the speed
# ratio built on the radius (the model's reading); the sweep above shows what a
# converged optimizer finds with that reading.

# %% [markdown]
# ## Feasible regions (the study's Fig. 12)
#
# Where a vertical climb at 4 m/s can be held (the power stroke) and where a radial
# reel-in at 6 m/s still gets an upwind aerodynamic force (the return stroke).

# %%
grid = dict(x_m=np.arange(5.0, 805.0, 40.0), z_m=np.arange(32.0, 805.0, 40.0)) if FAST_MODE \
    else {}
regions = feasible_regions(**grid)
print(f"vertical-lift feasible on {regions.vertical.mean():.0%} of the grid, "
      f"backward lift on {regions.backward.mean():.0%}")
fig = plot_feasible_regions(regions, out / "feasible_regions.png")
plt.show()
plt.close(fig)

# %% [markdown]
# ## Heuristic baseline (spec section 7) in closed loop
#
# The study's rule on the model plant in the study's 10 m/s wind; the figure is the
# average over whole pumping cycles.

# %%
BASELINE_S = 600.0 if FAST_MODE else 1200.0
base = run(BaselineController(), duration_s=BASELINE_S)
bm = base.metrics
print(f"baseline: {bm.cycles} whole cycles in {BASELINE_S:g} s, Pavg "
      f"{bm.average_power_W / 1e3:.2f} kW, cycle {bm.cycle_time_s:.1f} s, "
      f"min altitude {bm.min_altitude_m:.1f} m, v_r in [{bm.rope_speed_range_m_s[0]:.2f}, "
      f"{bm.rope_speed_range_m_s[1]:.2f}] m/s")

# %% [markdown]
# ## Obtained figures against the study's
#
# The study quotes average power only for formulation 4 and the baseline; for the other
# cases its text describes the cycle (given in the last column). "Pavg" is the
# power-only average `(1/t_f) integral P dt` (the figure the study quotes), "net" includes
# the rate penalty.

# %%
QUOTED_KW = {"4-1": 91.45, "4-2": 93.23, "4-3": 89.12}
NOTES = {
    "1-1": "several loops in 300 s", "3-1": "study: ~12 s cycle",
    "3-1 penalty x0.2": "study: ~12 s cycle", "4-3": "study: ~90 s cycle",
}
rows = [(name, c.average_power_W / 1e3, c.net_objective_W / 1e3, c.cycle_time_s,
         QUOTED_KW.get(name)) for name, c in cycles.items()]
rows.append(("baseline", bm.average_power_W / 1e3, float("nan"), bm.cycle_time_s, 40.15))
print(f"{'case':18s} {'Pavg kW':>9s} {'net kW':>9s} {'t_f s':>7s} {'study kW':>9s} "
      f"{'diff':>7s}  note")
for name, p, n_, tf, q in rows:
    qs = f"{q:9.2f}" if q is not None else f"{'-':>9s}"
    ds = f"{100 * (p - q) / q:+6.1f}%" if q is not None else f"{'':>7s}"
    print(f"{name:18s} {p:9.2f} {n_:9.2f} {tf:7.1f} {qs} {ds}  {NOTES.get(name, '')}")
beats = {k: cycles[k].average_power_W / 1e3 >= v for k, v in QUOTED_KW.items()}
print("formulation 4 matches or beats the study:", beats)
