# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 04 — Disturbances: scenario gallery, a gust, a sensor fault
#
# 1. The wind of every built-in scenario (`sim.scenarios.BUILTIN`), sampled at a fixed
#    point of the power stroke: statistics and time series.
# 2. The MPC + UKF stack through the `gusty` scenario (IEC extreme operating gust and a
#    vertical 1-cosine gust), against the same turbulence without the gusts.
# 3. The same stack through `sensor-faults` (GNSS dropout, stuck anemometer, load-cell
#    bias, encoder drift, tachometer noise), against the same run without faults.
#
# `FAST_MODE` (`MAGNUS_MPC_FAST=1` or the parameter cell) shortens the runs and, so that
# the short runs still contain them, moves the gusts and faults earlier (by the stated
# shift); the full mode flies the scenarios as defined.

# %% tags=["parameters"]
import os

FAST_MODE = os.environ.get("MAGNUS_MPC_FAST", "0") == "1"
OUT_DIR = os.environ.get("MAGNUS_MPC_OUT", "out/notebooks")

# %%
from dataclasses import replace
from pathlib import Path

import matplotlib

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from magnus_mpc.cli.stack import build_stack
from sim.closed_loop import run
from sim.scenarios import BUILTIN, load_scenario

out = Path(OUT_DIR) / "04_disturbances"
out.mkdir(parents=True, exist_ok=True)
print(f"FAST_MODE={FAST_MODE}")

# %% [markdown]
# ## Scenario gallery
#
# Wind `[v_wx, v_wz]` at x = 300 m, z = 300 m (the middle of the power stroke), sampled at
# 10 Hz over the scenario's realized field (its own seed).

# %%
def window(sc, duration_s, shift_s=0.0):
    """``sc`` shortened to ``duration_s`` (s), its wind events and faults moved ``shift_s``
    earlier; events that no longer fit inside the run are dropped, faults are clipped to it."""
    ev = tuple(replace(e, t_start_s=e.t_start_s - shift_s) for e in sc.wind.events
               if e.t_start_s >= shift_s and e.t_end_s - shift_s <= duration_s)
    fl = tuple(replace(f, start_s=f.start_s - shift_s,
                       end_s=min(f.end_s - shift_s, duration_s))  # clipped to the run
               for f in sc.faults if f.start_s >= shift_s and f.start_s - shift_s < duration_s)
    dropped = len(sc.wind.events) - len(ev) + len(sc.faults) - len(fl)
    if dropped:
        print(f"  {sc.name}: {dropped} event(s)/fault(s) outside the shortened run dropped")
    return sc.with_(duration_s=duration_s, wind=replace(sc.wind, events=ev), faults=fl)


GALLERY_S = 120.0 if FAST_MODE else 600.0
SHIFT = {"gusty": 240.0, "sensor-faults": 70.0, "actuator-faults": 100.0} if FAST_MODE else {}
POINT = (300.0, 300.0)
t_g = np.arange(0.0, GALLERY_S, 0.1)
gallery = {}
for name, sc in BUILTIN.items():
    world = window(sc, GALLERY_S, SHIFT.get(name, 0.0)).build()
    w = world.wind.sample(np.full_like(t_g, POINT[0]), np.full_like(t_g, POINT[1]), t_g)
    gallery[name] = w
print(f"{'scenario':16s} {'mean vx':>8s} {'mean vz':>8s} {'std vx':>7s} {'std vz':>7s} "
      f"{'TI':>6s} {'min |v|':>8s} {'max |v|':>8s}   (m/s, {GALLERY_S:g} s at x, z = {POINT} m)")
for name, w in gallery.items():
    speed = np.hypot(w[:, 0], w[:, 1])
    print(f"{name:16s} {w[:, 0].mean():8.2f} {w[:, 1].mean():8.2f} {w[:, 0].std():7.2f} "
          f"{w[:, 1].std():7.2f} {speed.std() / speed.mean():6.1%} {speed.min():8.2f} "
          f"{speed.max():8.2f}")

fig, axes = plt.subplots(len(gallery), 1, figsize=(11, 1.7 * len(gallery)), sharex=True)
for a, (name, w) in zip(axes, gallery.items(), strict=True):
    a.plot(t_g, w[:, 0], lw=0.6, label="v_wx")
    a.plot(t_g, w[:, 1], lw=0.6, label="v_wz")
    a.set_ylabel("[m/s]")
    a.set_title(f"{name}: {BUILTIN[name].description}", fontsize=8, loc="left")
    a.grid(alpha=0.3)
axes[0].legend(fontsize=7, loc="upper right")
axes[-1].set_xlabel("t [s]")
fig.tight_layout()
fig.savefig(out / "gallery.png", dpi=100)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Closed-loop helpers

# %%
def fly(sc):
    stack = build_stack("mpc", "ukf", sc)
    r = run(stack.controller, scenario=sc, estimator=stack.estimator, x0=stack.x0)
    return r, stack


def describe(label, r, stack):
    m = r.metrics
    viol = {k: round(v.seconds_beyond, 2) for k, v in m.violations.items() if v.seconds_beyond}
    p = m.energy_J / m.duration_s / 1e3
    print(f"{label:28s} mean power {p:7.2f} kW  whole-cycle Pavg "
          f"{m.average_power_W / 1e3:7.2f} kW  min z {m.min_altitude_m:6.1f} m  "
          f"max |F_r| {m.max_rope_force_N / 1e3:5.1f} kN  beyond limits {viol or '-'}  "
          f"fallbacks {stack.controller.counts.get('shifted', 0)} shifted / "
          f"{stack.controller.counts.get('baseline', 0)} baseline  "
          f"terminated early {r.terminated_early}")
    kinds = sorted({e.kind for e in r.events})
    for k in kinds:
        ts = [e.t for e in r.events if e.kind == k]
        print(f"    {len(ts)} x {k} event, first at {ts[0]:.1f} s, last at {ts[-1]:.1f} s")


def ctrl_index(r):
    return np.minimum(np.searchsorted(r.t, r.control["t"]), len(r.t) - 1)

# %% [markdown]
# ## Response to a gust (`gusty`)

# %%
gusty = load_scenario("gusty")
# fast mode: the extreme operating gust at 30 s, in the first reel-out (moved 240 s, to
# 60 s, it met the turnaround: 94.37 against 94.45 kW and the same peaks as without it)
GUST_SHIFT = 270.0 if FAST_MODE else 0.0
GUST_S = 85.0 if FAST_MODE else 520.0
sc_gust = window(gusty, GUST_S, GUST_SHIFT)
events = sc_gust.wind.events
sc_calm = sc_gust.with_(wind=replace(sc_gust.wind, events=()))
for e in events:
    print(f"wind event {e.kind} ({e.component}) at {e.t_start_s:g} s for {e.duration_s:g} s, "
          "magnitude " + ("from the IEC formula" if e.magnitude is None
                          else f"{e.magnitude:g}"))
r_g, st_g = fly(sc_gust)
r_n, st_n = fly(sc_calm)
describe("gusty", r_g, st_g)
describe("same turbulence, no gusts", r_n, st_n)

# %%
fig, ax = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
ic = ctrl_index(r_g)
ax[0].plot(r_g.t, r_g.wind[:, 0], lw=0.7, label="true v_wx at ABM")
ax[0].plot(r_g.control["t"], r_g.control["wind_est"][:, 0], lw=0.7, label="UKF v_wx")
ax[0].plot(r_g.t, r_g.wind[:, 1], lw=0.7, label="true v_wz at ABM")
ax[0].set(ylabel="wind [m/s]")
ax[1].plot(r_g.t, r_g.outputs["P"] / 1e3, lw=0.7, label="with gusts")
ax[1].plot(r_n.t, r_n.outputs["P"] / 1e3, lw=0.7, alpha=0.7, label="without")
ax[1].set(ylabel="P [kW]")
ax[2].plot(r_g.t, r_g.outputs["F_r_abm"] / 1e3, lw=0.7, label="with gusts")
ax[2].plot(r_n.t, r_n.outputs["F_r_abm"] / 1e3, lw=0.7, alpha=0.7, label="without")
ax[2].axhline(r_g.limits.F_r_max / 1e3, color="k", ls="--", lw=0.8, label="rope strength")
ax[2].set(ylabel="|F_r| ABM side [kN]")
ax[3].plot(r_g.t, r_g.x[:, 1], lw=0.7, label="z with gusts")
ax[3].plot(r_n.t, r_n.x[:, 1], lw=0.7, alpha=0.7, label="z without")
ax[3].axhline(r_g.limits.z_min, color="k", ls="--", lw=0.8)
ax[3].set(ylabel="altitude [m]", xlabel="t [s]")
for a in ax:
    for e in events:
        if e.t_start_s < GUST_S:
            a.axvspan(e.t_start_s, e.t_start_s + e.duration_s, color="tab:orange", alpha=0.2)
    a.grid(alpha=0.3)
    a.legend(fontsize=7, loc="upper right")
fig.suptitle("MPC + UKF through the gusts (shaded)")
fig.tight_layout()
fig.savefig(out / "gust_response.png", dpi=100)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Response to sensor faults (`sensor-faults`)

# %%
faulty = load_scenario("sensor-faults")
FAULT_SHIFT = 70.0 if FAST_MODE else 0.0
FAULT_S = 100.0 if FAST_MODE else 500.0
sc_f = window(faulty, FAULT_S, FAULT_SHIFT)
faults = sc_f.faults
sc_ok = sc_f.with_(faults=())
for f in faults:
    print(f"fault {f.component:12s} {f.kind:8s} {f.start_s:6.1f}-{f.end_s:6.1f} s, "
          f"magnitude {f.magnitude:g}")
r_f, st_f = fly(sc_f)
r_o, st_o = fly(sc_ok)
describe("sensor faults", r_f, st_f)
describe("same run without faults", r_o, st_o)
for label, st in (("with faults", st_f), ("without", st_o)):
    c = st.estimator.counts
    print(f"UKF sample fates {label:12s}: " + ", ".join(
        f"{ch} {sum(v.values()) - v['accepted']}/{sum(v.values())} not accepted"
        for ch, v in c.items() if sum(v.values())))

# %%
def est_errors(r):
    ic = ctrl_index(r)
    e_pos = np.linalg.norm(r.control["x_est"][:, :2] - r.x[ic, :2], axis=1)
    e_wind = np.linalg.norm(r.control["wind_est"] - r.wind[ic], axis=1)
    return r.control["t"], e_pos, e_wind


fig, ax = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
for r, label in ((r_f, "with faults"), (r_o, "without")):
    tc, e_pos, e_wind = est_errors(r)
    ax[0].semilogy(tc, np.maximum(e_pos, 1e-4), lw=0.7, label=label)
    ax[1].plot(tc, e_wind, lw=0.7, label=label)
    ax[3].plot(r.t, r.outputs["P"] / 1e3, lw=0.7, label=label)
for ch in ("gnss_pos", "anemometer"):
    hist = [(u.t, u.nis / max(u.dof, 1)) for u in st_f.estimator.history
            if u.channel == ch and np.isfinite(u.nis)]
    if hist:
        h = np.asarray(hist)
        ax[2].semilogy(h[:, 0], h[:, 1], ".", ms=2, label=f"NIS/dof {ch}")
ax[0].set(ylabel="position error [m]")
ax[1].set(ylabel="wind error [m/s]")
ax[2].set(ylabel="NIS / dof (faulty run)")
ax[3].set(ylabel="P [kW]", xlabel="t [s]")
for a in ax:
    for i, f in enumerate(faults):
        if f.start_s < FAULT_S:
            a.axvspan(f.start_s, min(f.end_s, FAULT_S), color=f"C{i % 10}", alpha=0.12)
    a.grid(alpha=0.3)
    a.legend(fontsize=7, loc="upper right")
fig.suptitle("MPC + UKF through the sensor faults (shaded windows)")
fig.tight_layout()
fig.savefig(out / "fault_response.png", dpi=100)
plt.show()
plt.close(fig)

# %%
tc, e_pos_f, e_wind_f = est_errors(r_f)
_, e_pos_o, e_wind_o = est_errors(r_o)
print(f"{'fault window':34s} {'pos err max m':>14s} {'(no fault)':>10s} "
      f"{'wind err RMS':>12s} {'(no fault)':>10s}")
for f in faults:
    m = (tc >= f.start_s) & (tc <= min(f.end_s, FAULT_S))
    if m.any():
        print(f"{f.component + ' ' + f.kind:22s} {f.start_s:5.0f}-{min(f.end_s, FAULT_S):5.0f} s"
              f" {e_pos_f[m].max():14.3f} {e_pos_o[m].max():10.3f} "
              f"{np.sqrt(np.mean(e_wind_f[m]**2)):12.2f} {np.sqrt(np.mean(e_wind_o[m]**2)):10.2f}")
