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
# # 02 — Tune the MPC
#
# Weight and horizon sweeps of `MPCConfig`, by default on the `calm` scenario with the bare
# model as plant and perfect state (no estimator; `SCENARIO, PLANT, ESTIMATOR` in the next
# code cell set where they fly): what each setting buys in cycle-average power,
# what it costs in limit violations and in QP solve time. The notebook ends by writing the
# chosen tuning to a TOML file with an `[mpc]` table and checks that
# `magnus-mpc simulate --config` accepts it and reproduces the notebook's run.
#
# `FAST_MODE` (`MAGNUS_MPC_FAST=1` or the parameter cell) shortens the runs and the sweeps.
#
# The tuning found here is for steady wind: check it where the machine will fly before you
# adopt it (the last cell shows how), and tune the economic term in turbulence (see the
# weight sweep).

# %% tags=["parameters"]
import os

FAST_MODE = os.environ.get("MAGNUS_MPC_FAST", "0") == "1"
OUT_DIR = os.environ.get("MAGNUS_MPC_OUT", "out/notebooks")

# %%
import contextlib
import io
import json
import math
from dataclasses import replace
from pathlib import Path

import matplotlib

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import tomli_w

import magnus_mpc.cli
from magnus_mpc.cli.stack import build_stack
from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.viz.run_plot import plot_run
from sim.campaign import band_violations
from sim.closed_loop import run
from sim.scenarios import load_scenario
from sim.truth import TruthConfig

out = Path(OUT_DIR) / "02_tune_mpc"
out.mkdir(parents=True, exist_ok=True)
DURATION_S = 100.0 if FAST_MODE else 300.0
#: Where every run of this notebook flies, its CLI check included: a scenario's name, the
#: plant ("model": the bare model; "scenario": the scenario's full plant) and the estimator
#: ("truth": perfect state; "ukf"). E.g. "turbulent-10", "scenario", "ukf" to tune in
#: turbulence (set DURATION_S to whole cycles of about 95 s there, e.g. 600 s).
SCENARIO, PLANT, ESTIMATOR = "calm", "model", "truth"
scenario = load_scenario(SCENARIO).with_(duration_s=DURATION_S)
if PLANT == "model":
    scenario = scenario.with_(plant=TruthConfig.model_only())
SEED = scenario.seed  # the scenario's own seed, passed to the CLI check as well
turb = scenario.wind.turbulence
TURBULENT = turb is not None and turb.intensity > 0.0
BASE = MPCConfig()
print(f"FAST_MODE={FAST_MODE}: {DURATION_S:g} s per run on {scenario.name}, seed {SEED} "
      f"({'the bare model' if PLANT == 'model' else 'the full plant'}, "
      f"{'perfect state' if ESTIMATOR == 'truth' else 'the UKF'})")

# %% [markdown]
# One closed-loop run per setting. Figures: the whole-cycle average power, the mean power
# over the run (it includes a partial cycle, so it can sit above the reference), the time
# spent beyond any limit (summed over the limits), and the QP solve time per MPC step
# (median and 95th percentile, ms). Every run is deterministic (a seeded world): in steady
# wind with perfect state its power differences are real, however small; in turbulence
# one seed's differences of 2-3 % are chance (see the end). Solve times are wall times on
# a shared machine: under load the 95th percentile of one and the same setting was seen at
# 0.8 ms in one row and 4.8 ms in another of the same sweep, so read the solve-time panels
# across repeated runs of the notebook, not point by point.

# %%
#: Unit of each limit's excess, and the excess below which the choice rule ignores it in
#: steady wind (a plan riding a limit exceeds it by solver tolerance, e.g. 0.003 N on
#: 50 kN). In turbulence the rule judges the turbulent band instead
#: (``sim.campaign.TURBULENT_BAND``: e.g. 0.5 m/s of drum speed, 1 kN of rope force).
UNITS = {"altitude_min": "m", "rope_speed_min": "m/s", "rope_speed_max": "m/s",
         "rope_force_abm_max": "N", "winch_force_min": "N", "omega_max": "",
         "rope_length_max": "m"}
TOLERANCE = {"altitude_min": 0.01, "rope_speed_min": 0.001, "rope_speed_max": 0.001,
             "rope_force_abm_max": 1.0, "winch_force_min": 1.0, "omega_max": 0.001,
             "rope_length_max": 0.01}


def evaluate(cfg: MPCConfig, label: str) -> dict:
    stack = build_stack("mpc", ESTIMATOR, scenario, mpc_config=cfg)
    r = run(stack.controller, scenario=scenario, estimator=stack.estimator, x0=stack.x0,
            seed=SEED)
    m = r.metrics
    solve = np.asarray(r.control["solve_ms"], float)
    solve = solve[np.isfinite(solve)]
    viol_s = sum(v.seconds_beyond for v in m.violations.values())
    worst = {k: v.worst_excess for k, v in m.violations.items() if v.seconds_beyond > 0}
    significant = (band_violations(m) if TURBULENT else
                   {k: e for k, e in worst.items() if e > TOLERANCE.get(k, 0.0)})
    row = {"label": label, "cfg": cfg, "run": r, "Pavg_kW": m.average_power_W / 1e3,
           "Pmean_kW": m.energy_J / m.duration_s / 1e3, "cycles": m.cycles,
           "ref_kW": stack.reference.average_power_W / 1e3, "violation_s": viol_s,
           "worst": worst, "significant": significant,
           "solve_p50_ms": float(np.percentile(solve, 50)),
           "solve_p95_ms": float(np.percentile(solve, 95)),
           "fallbacks": dict(stack.controller.counts)}
    print(f"{label:26s} Pavg {row['Pavg_kW']:7.2f} kW  mean {row['Pmean_kW']:7.2f} kW  "
          f"beyond limits {viol_s:6.2f} s  solve p50 {row['solve_p50_ms']:6.2f} ms  "
          f"p95 {row['solve_p95_ms']:6.2f} ms")
    return row


def show_table(rows: list[dict]) -> None:
    print(f"{'setting':26s} {'Pavg kW':>8s} {'ref kW':>7s} {'cycles':>6s} {'beyond s':>8s} "
          f"{'p50 ms':>7s} {'p95 ms':>7s}  worst excess")
    for w in rows:
        print(f"{w['label']:26s} {w['Pavg_kW']:8.2f} {w['ref_kW']:7.2f} {w['cycles']:6d} "
              f"{w['violation_s']:8.2f} {w['solve_p50_ms']:7.2f} {w['solve_p95_ms']:7.2f}  "
              + (", ".join(f"{k} +{e:.3g} {UNITS.get(k, '')}" for k, e in w["worst"].items())
                 or "-"))


def tradeoff_plot(rows: list[dict], x: list[float], xlabel: str, name: str) -> None:
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].plot(x, [w["Pavg_kW"] for w in rows], "o-", label="whole-cycle Pavg")
    ax[0].plot(x, [w["Pmean_kW"] for w in rows], "s--",
               label="mean over the run (a partial cycle included)")
    ax[0].axhline(rows[0]["ref_kW"], color="k", ls=":", label="reference cycle")
    ax[0].set(xlabel=xlabel, ylabel="power [kW]", title="power")
    ax[0].legend(fontsize=8)
    ax[1].plot(x, [w["violation_s"] for w in rows], "o-")
    ax[1].set(xlabel=xlabel, ylabel="time beyond limits [s]", title="violations")
    ax[2].plot(x, [w["solve_p50_ms"] for w in rows], "o-", label="median")
    ax[2].plot(x, [w["solve_p95_ms"] for w in rows], "s--", label="95th percentile")
    ax[2].set(xlabel=xlabel, ylabel="QP solve [ms]", title="solve time")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=110)
    plt.show()
    plt.close(fig)

# %% [markdown]
# ## Weight sweep
#
# The economic weight `w_econ` (per 100 kW) pulls the plan toward more power than the
# reference promises; the tracking weights `q_position = q_velocity` pull it back onto
# the reference. By default the economic term is scheduled by the estimated turbulence
# (`econ_sigma_lo`, `econ_sigma_hi`): off in steady wind, the full `w_econ` (default
# 80) from 0.75 m/s of turbulence. This sweep switches the schedule off (`econ_sigma_hi =
# 0`: the weight always on) to show what small weights do in steady wind. It is an
# illustration, not a tuning: these settings do not enter the choice below, because a
# weight that suits calm air says nothing of gusts: the calm sweep's best, 2 always on
# (1 in the fast mode's shorter sweep), flew turbulent-10 at 0.764 of the reference, and 1
# always on at 0.749, against 0.859 with the defaults (full plant, UKF, 120 s, seed 0:
# `magnus-mpc simulate --controller mpc --scenario turbulent-10 --duration 120 --seed 0
# --config F` with `[mpc] w_econ = 2.0, econ_sigma_hi = 0.0` in F). Tune the economic
# term in turbulence (`SCENARIO, PLANT, ESTIMATOR = "turbulent-10", "scenario", "ukf"`
# above, with the sweep's values your own).

# %%
W_ECON = [0.0, 1.0] if FAST_MODE else [0.0, 0.25, 0.5, 1.0, 2.0]
econ_rows = [evaluate(replace(BASE, w_econ=v, econ_sigma_hi=0.0), f"w_econ={v:g} (always)")
             for v in W_ECON]
show_table(econ_rows)
tradeoff_plot(econ_rows, W_ECON, "w_econ [per 100 kW]", "sweep_w_econ")

# %%
Q_TRACK = [0.3, 3.0] if FAST_MODE else [0.1, 0.3, 1.0, 3.0, 10.0]
q_rows = [evaluate(replace(BASE, q_position=v, q_velocity=v), f"q_position=q_velocity={v:g}")
          for v in Q_TRACK]
show_table(q_rows)
tradeoff_plot(q_rows, Q_TRACK, "q_position = q_velocity", "sweep_q_track")

# %% [markdown]
# ## Horizon sweep
#
# Longer horizons see further along the cycle but add coarse stages to the QP.

# %%
HORIZONS = [5.0, 15.0] if FAST_MODE else [3.0, 5.0, 10.0, 15.0, 20.0]
h_rows = [evaluate(replace(BASE, horizon_s=h), f"horizon_s={h:g}") for h in HORIZONS]
show_table(h_rows)
tradeoff_plot(h_rows, HORIZONS, "horizon [s]", "sweep_horizon")

# %% [markdown]
# ## Choice
#
# Rule: no limit exceeded by more than a small tolerance (in steady wind `TOLERANCE`: 1 N
# of rope force, 1 mm/s of rope speed, 1 cm of altitude or rope length; in turbulence the
# turbulent band, as the campaigns judge a run), a 95th-percentile solve
# time within the QP period `dt_fine` (the solve must end before the next one starts),
# then the highest whole-cycle average power, if it beats the default's by more than
# `MIN_GAIN` (0.5 % of the reference's power: a longer horizon once won 0.1 kW in calm air
# at twice the solve time; the default is kept for less). The tracking and horizon sweeps varied one
# knob around the defaults, so the chosen setting is the best single change among them;
# the default is a candidate too (it is in the sweeps where a swept value equals it, and
# is evaluated here otherwise). The economic sweep is left out (see above).

# %%
all_rows = [*q_rows, *h_rows]
default_row = next((w for w in all_rows if w["cfg"] == BASE), None)
if default_row is None:
    default_row = evaluate(BASE, "default")
    all_rows.insert(0, default_row)
budget_ms = 1e3 * BASE.dt_fine
ok = [w for w in all_rows if not w["significant"] and w["solve_p95_ms"] <= budget_ms
      and math.isfinite(w["Pavg_kW"])]
MIN_GAIN = 0.005  # of the reference's power
best = max(ok, key=lambda w: w["Pavg_kW"]) if ok else default_row
gain = best["Pavg_kW"] - default_row["Pavg_kW"]
# (a default that does not qualify itself gives way to the best that does)
keep = default_row in ok and gain <= MIN_GAIN * default_row["ref_kW"]
chosen = default_row if keep else best
print(f"{len(ok)} of {len(all_rows)} settings qualify (p95 solve <= {budget_ms:g} ms, "
      f"no limit exceeded beyond {'the turbulent band' if TURBULENT else 'its tolerance'})")
if not ok:
    print("no setting qualifies, the default's run neither: the default is kept, and the "
          "rule has nothing to choose from (see each row's worst excess above)")
elif chosen is not best:
    print(f"best: {best['label']}, {gain:+.2f} kW over the default: within MIN_GAIN "
          f"({MIN_GAIN * default_row['ref_kW']:.2f} kW), so the default is kept")
KEPT_DEFAULT = chosen["cfg"] == BASE
print(f"chosen: {'the default' if KEPT_DEFAULT else chosen['label']} -> Pavg "
      f"{chosen['Pavg_kW']:.2f} kW "
      f"({100 * chosen['Pavg_kW'] / chosen['ref_kW']:.1f} % of the reference cycle)")
if TURBULENT:
    print("(one seed in turbulence: a candidate, not a verdict; fly the grid at the end)")
fig = plot_run(chosen["run"], title=f"chosen tuning: {chosen['label']}")
fig.savefig(out / "chosen_run.png", dpi=110)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Save the tuning and check the CLI accepts it
#
# The swept knobs are written explicitly; every other field keeps its default.

# %%
TUNED_KEYS = ("q_position", "q_velocity", "horizon_s")
cfg = chosen["cfg"]
toml_path = out / "mpc_tuned.toml"
doc = {"mpc": {k: getattr(cfg, k) for k in TUNED_KEYS}}
tmp = toml_path.with_suffix(".toml.tmp")
tmp.write_text("# MPC tuning chosen by notebooks/02_tune_mpc ("
               + ("the defaults kept: no swept setting beat them" if KEPT_DEFAULT
                  else chosen["label"]) + f"; {scenario.name}, {PLANT} plant, {ESTIMATOR})\n"
               + tomli_w.dumps(doc))
os.replace(tmp, toml_path)
print(toml_path.read_text())
loaded = MPCConfig.from_toml(toml_path)
print("TOML reloads to the chosen config:", loaded == cfg)
if loaded != cfg:
    raise RuntimeError("the saved TOML does not reproduce the chosen MPCConfig")

# %%
summary_path = out / "cli_summary.json"
with contextlib.redirect_stdout(io.StringIO()):  # the JSON is read from --out below
    code = magnus_mpc.cli.main([
        "simulate", "--controller", "mpc", "--estimator", ESTIMATOR, "--scenario", SCENARIO,
        "--plant", PLANT, "--duration", f"{DURATION_S:g}", "--seed", str(SEED),
        "--config", str(toml_path), "--json", "--out", str(summary_path),
    ])
cli = json.loads(summary_path.read_text())
print(f"magnus-mpc simulate --config {toml_path.name}: exit code {code}")
if code != 0:
    raise RuntimeError(f"magnus-mpc simulate --config returned {code}")
cli_kw = cli["average_power_W"] / 1e3
print(f"CLI run with {toml_path.name}: Pavg {cli_kw:.2f} kW over {cli['cycles']} cycle(s); "
      f"notebook run of the chosen setting: {chosen['Pavg_kW']:.2f} kW")
if not math.isclose(cli_kw, chosen["Pavg_kW"], rel_tol=1e-3):
    raise RuntimeError("the CLI run with the saved config does not reproduce the notebook's")

# %% [markdown]
# ## Before adopting the tuning
#
# With the notebook's defaults it was chosen in steady wind with the bare model and perfect
# state. Fly it where the machine will fly, against the defaults in the same seeded wind,
# e.g.
#
# ```sh
# .venv/bin/magnus-mpc simulate --controller mpc --scenario turbulent-10 --duration 600 \
#     --seed 0 --config out/notebooks/02_tune_mpc/mpc_tuned.toml
# .venv/bin/magnus-mpc simulate --controller mpc --scenario turbulent-10 --duration 600 --seed 0
# ```
#
# One seed does not decide it: in turbulence the closed loop is chaotic, and a small
# change of the controller moves single 600 s runs by up to 2-3 % of the reference's
# power either way (`docs/campaign.md`, "Comparing settings"). Fly both on many
# seeds with a campaign whose grid names the two settings; it pairs them seed by seed and
# gives the difference with its 95 % confidence interval (`comparison.csv`, see
# `docs/campaign.md`). The next cell writes such a grid next to the tuning
# (`grid.toml`, 10 seeds of 600 s: about 3 minutes on 2 workers) and checks that it
# parses; then run, from the project's folder (with the default `OUT_DIR`):
#
# ```sh
# .venv/bin/magnus-mpc campaign --grid out/notebooks/02_tune_mpc/grid.toml \
#     --out out/tuning --workers 2
# ```
#
# `simulate --config` reads one file with `[mpc]`, `[ukf]` and `[envelope]` tables: to fly
# this tuning with the UKF tuning of `03_tune_ukf`, put both tables in one file.
#
# Judge the limits as well as the power. In turbulence the settings that harvest more
# (`linearize_along = "prediction"`, a stiffer `guard_gain`) also pass the drum-speed
# and rope-force band more often, in gusts at the force cap: along the prediction 91.7 %
# of the reference with 7 of 20 runs past the band, with `guard_gain = 10.0` as well
# 92.3 % with 8 of 20, against 89.6 % with 4 of 20 for the defaults (turbulent-10, UKF,
# 600 s, seeds 0-19; the README's figures table). The campaign's `results.csv` has each
# run's limit excesses beside its power.

# %%
from sim.campaign import CampaignSpec

grid_path = out / "grid.toml"
grid = {"name": "tuning", "controllers": ["mpc"], "estimators": ["ukf"],
        "scenarios": ["turbulent-10"], "seeds": 10, "duration_s": 600.0,
        "settings": {"default": {}, "tuned": {"file": toml_path.name}}}
tmp = grid_path.with_suffix(".toml.tmp")
tmp.write_text("# the tuning against the defaults on many seeds: magnus-mpc campaign --grid\n"
               + tomli_w.dumps(grid))
os.replace(tmp, grid_path)
spec = CampaignSpec.from_toml(grid_path)
print(grid_path.read_text())
print(f"{spec.n_runs} runs; settings {list(spec.settings)}; tuned = {spec.settings['tuned']}")
if KEPT_DEFAULT:
    print("note: the tuning is the defaults, so the grid's two entries fly the same settings "
          "(a difference of exactly 0); sweep other values before spending its runs")
if spec.settings["tuned"] != {"mpc": doc["mpc"]}:
    raise RuntimeError("the grid's tuned settings are not the saved tuning")
