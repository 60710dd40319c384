# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 03 — Tune the UKF noise model
#
# The UKF (`magnus_mpc.estimation.ukf`) estimates the state and the wind from the world's
# sensors. Here it runs in closed loop with the MPC on `turbulent-10` (full truth plant:
# added mass, elastic rope, actuator lags, Kaimal turbulence), and its process-noise
# settings are swept. Consistency is judged with
#
# - **NEES** `e' P^-1 e` of the estimate against the truth (state and wind, 6 dof):
#   chi-square with 6 dof when the covariance is honest;
# - **NIS** of every sensor update (`est.history`): chi-square with the channel's dof.
#
# A mean NEES / dof well above 1 is an over-confident filter; well below 1 a timid one.
# `FAST_MODE` (`MAGNUS_MPC_FAST=1` or the parameter cell) shortens runs and sweeps.

# %% tags=["parameters"]
import os

FAST_MODE = os.environ.get("MAGNUS_MPC_FAST", "0") == "1"
OUT_DIR = os.environ.get("MAGNUS_MPC_OUT", "out/notebooks")

# %%
import contextlib
import io
import json
from collections import defaultdict
from dataclasses import fields, replace
from pathlib import Path

import matplotlib

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import tomli_w
from scipy.stats import chi2

import magnus_mpc.cli
from magnus_mpc.cli.stack import build_stack, site_ukf_config
from magnus_mpc.estimation.ukf import UKFConfig
from sim.closed_loop import run
from sim.scenarios import load_scenario

out = Path(OUT_DIR) / "03_tune_ukf"
out.mkdir(parents=True, exist_ok=True)
DURATION_S = 40.0 if FAST_MODE else 240.0
WARM_S = 10.0  # the filter's start-up is left out of the statistics
scenario = load_scenario("turbulent-10").with_(duration_s=DURATION_S)
# the settings a run on this site gets by default (the wind model sized by the site's
# turbulence: on turbulent-10 the plain defaults, UKFConfig())
BASE = site_ukf_config(scenario)
NEES_DOF = 6
print(f"FAST_MODE={FAST_MODE}: {DURATION_S:g} s per run on {scenario.name} "
      f"(seed {scenario.seed})")

# %% [markdown]
# The closed loop accepts an observer (`logger`); this one evaluates the estimator's NEES
# against the true state and wind at every control sample.

# %%
class NeesRecorder:
    """Closed-loop observer recording ``(t, NEES)`` of an estimator at each control step."""

    def __init__(self, estimator):
        self.estimator = estimator
        self.t: list[float] = []
        self.nees: list[float] = []

    def start(self, meta):
        pass

    def control_step(self, t, x_true, estimate, command, wind_true):
        self.t.append(t)
        self.nees.append(self.estimator.nees(x_true, wind_true))

    def finish(self, run):
        pass


def evaluate(cfg: UKFConfig, label: str) -> dict:
    stack = build_stack("mpc", "ukf", scenario, ukf_config=cfg)
    rec = NeesRecorder(stack.estimator)
    r = run(stack.controller, scenario=scenario, estimator=stack.estimator, x0=stack.x0,
            logger=rec)
    t = np.asarray(rec.t)
    nees = np.asarray(rec.nees)
    warm = t >= WARM_S
    lo, hi = chi2.ppf([0.025, 0.975], NEES_DOF)
    nis = defaultdict(list)
    dof = {}
    for u in stack.estimator.history:
        if u.t >= WARM_S and np.isfinite(u.nis) and u.status in ("accepted", "rejected"):
            nis[u.channel].append(u.nis)
            dof[u.channel] = u.dof
    nis_ratio = {ch: float(np.mean(v)) / dof[ch] for ch, v in nis.items()}
    idx = np.minimum(np.searchsorted(r.t, r.control["t"]), len(r.t) - 1)
    cw = r.control["t"] >= WARM_S
    pos_rmse = float(np.sqrt(np.mean(np.sum((r.control["x_est"][cw, :2] - r.x[idx[cw], :2])**2,
                                            axis=1))))
    wind_rmse = float(np.sqrt(np.mean(np.sum((r.control["wind_est"][cw] - r.wind[idx[cw]])**2,
                                             axis=1))))
    row = {"label": label, "cfg": cfg, "t": t, "nees": nees,
           "nees_ratio": float(np.mean(nees[warm])) / NEES_DOF,
           "nees_in_band": float(np.mean((nees[warm] >= lo) & (nees[warm] <= hi))),
           "nis": dict(nis), "nis_dof": dof, "nis_ratio": nis_ratio,
           "rejected": sum(c["rejected"] for c in stack.estimator.counts.values()),
           "pos_rmse_m": pos_rmse, "wind_rmse_m_s": wind_rmse,
           "Pmean_kW": r.metrics.energy_J / r.metrics.duration_s / 1e3}
    print(f"{label:24s} NEES/dof {row['nees_ratio']:7.2f}  in 95% band "
          f"{row['nees_in_band']:5.1%}  pos RMSE {pos_rmse:6.3f} m  wind RMSE "
          f"{wind_rmse:5.2f} m/s  rejected {row['rejected']}")
    return row


def sig(v: float) -> float:
    """``v`` rounded to 6 significant digits (clean values in the tables and the TOML)."""
    return float(f"{v:.6g}")


def show(rows):
    chans = sorted({c for w in rows for c in w["nis_ratio"]})
    print(f"{'setting':24s} {'NEES/dof':>8s} {'in band':>7s} {'pos m':>7s} {'wind m/s':>8s} "
          + " ".join(f"{'NIS/dof ' + c:>18s}" for c in chans))
    for w in rows:
        print(f"{w['label']:24s} {w['nees_ratio']:8.2f} {w['nees_in_band']:7.1%} "
              f"{w['pos_rmse_m']:7.3f} {w['wind_rmse_m_s']:8.2f} "
              + " ".join(f"{w['nis_ratio'].get(c, float('nan')):18.2f}" for c in chans))


def sweep_plot(rows, x, xlabel, name):
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].semilogy(x, [w["nees_ratio"] for w in rows], "o-", label="NEES / dof")
    chans = sorted({c for w in rows for c in w["nis_ratio"]})
    for c in chans:
        ax[0].semilogy(x, [w["nis_ratio"].get(c, np.nan) for w in rows], ".--",
                       label=f"NIS / dof {c}")
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].set(xlabel=xlabel, title="consistency (1 = honest covariance)")
    ax[0].legend(fontsize=7)
    ax[1].plot(x, [w["pos_rmse_m"] for w in rows], "o-")
    ax[1].set(xlabel=xlabel, ylabel="position RMSE [m]", title="position error")
    ax[2].plot(x, [w["wind_rmse_m_s"] for w in rows], "o-")
    ax[2].set(xlabel=xlabel, ylabel="wind RMSE [m/s]", title="wind error")
    for a in ax:
        a.set_xscale("log")
        a.set_xticks(x, [f"{v:.3g}" for v in x], rotation=30)  # the swept values only
        a.minorticks_off()
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=110)
    plt.show()
    plt.close(fig)

# %% [markdown]
# ## The default tuning: NEES over time and NIS per channel

# %%
default = evaluate(BASE, "default")
lo, hi = chi2.ppf([0.025, 0.975], NEES_DOF)
fig, ax = plt.subplots(1, 2, figsize=(13, 4))
ax[0].semilogy(default["t"], default["nees"], lw=0.7)
ax[0].axhspan(lo, hi, color="tab:green", alpha=0.2, label="95 % chi-square band (6 dof)")
ax[0].axvline(WARM_S, color="k", ls=":", lw=0.8, label="end of the start-up (left out)")
ax[0].set(xlabel="t [s]", ylabel="NEES", title="NEES of state and wind")
ax[0].legend(fontsize=8)
for ch, v in default["nis"].items():
    d = default["nis_dof"][ch]
    ax[1].hist(np.asarray(v) / d, bins=np.linspace(0, 6, 61), histtype="step", density=True,
               label=f"{ch} ({d} dof, {len(v)} updates)")
ax[1].set(xlabel="NIS / dof", ylabel="density", title="NIS per sensor channel")
ax[1].legend(fontsize=7)
for a in ax:
    a.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(out / "default_consistency.png", dpi=110)
plt.show()
plt.close(fig)

# %% [markdown]
# ## Sweep of the acceleration noise (model error)

# %%
A_FACTORS = [0.3, 1.0, 3.0] if FAST_MODE else [0.1, 0.3, 1.0, 3.0, 10.0]
acc_rows = [evaluate(replace(BASE, accel_psd_m2_s3=sig(BASE.accel_psd_m2_s3 * k)),
                     f"accel_psd x{k:g}") if k != 1.0 else default for k in A_FACTORS]
show(acc_rows)
sweep_plot(acc_rows, [w["cfg"].accel_psd_m2_s3 for w in acc_rows],
           "accel_psd_m2_s3 [m^2/s^3]", "sweep_accel_psd")

# %% [markdown]
# ## Sweep of the wind process (standard deviation around the mean)

# %%
W_FACTORS = [0.5, 1.0, 2.0] if FAST_MODE else [0.25, 0.5, 1.0, 2.0, 4.0]
wind_rows = [evaluate(replace(BASE, wind_std_m_s=sig(BASE.wind_std_m_s * k)),
                      f"wind_std x{k:g}") if k != 1.0 else default for k in W_FACTORS]
show(wind_rows)
sweep_plot(wind_rows, [w["cfg"].wind_std_m_s for w in wind_rows], "wind_std_m_s [m/s]",
           "sweep_wind_std")

# %% [markdown]
# ## Summary
#
# The most consistent setting of each sweep (mean NEES / dof closest to 1 on a log
# scale), next to the default. Consistency is not accuracy: a filter can become honest
# about its error by admitting a larger one, so the errors are printed alongside.
#
# NEES (against the truth, a simulator's privilege) and NIS (against the measurements)
# can point opposite ways: NEES / dof above 1 says the state covariance is smaller than
# the real error, NIS / dof below 1 that the innovations are smaller than the filter
# expects, i.e. its measurement noise is set above the sensors' real noise. The choice
# below follows NEES; a setting that lowers NEES by widening the process noise
# can push NIS further below 1 and cost accuracy, so read the NIS columns and the errors
# before adopting it.

# %%
for name, rows in (("accel_psd_m2_s3", acc_rows), ("wind_std_m_s", wind_rows)):
    best = min(rows, key=lambda w: abs(np.log(w["nees_ratio"])))
    print(f"{name:16s}: most consistent {best['label']:18s} NEES/dof {best['nees_ratio']:.2f}"
          f" (default {default['nees_ratio']:.2f}); position RMSE {best['pos_rmse_m']:.3f} m "
          f"(default {default['pos_rmse_m']:.3f} m), wind RMSE {best['wind_rmse_m_s']:.2f} m/s "
          f"(default {default['wind_rmse_m_s']:.2f} m/s)")
    if best is rows[0] or best is rows[-1]:
        print(f"    note: at the edge of the swept range of {name}; a wider sweep may find "
              "a more consistent value")

# %% [markdown]
# ## The two knobs together, and a tuning file for the CLI
#
# The best value of each single-knob sweep is evaluated in combination (a combination is
# never assumed to be good without a run). Of default, singles and combination, those no
# less accurate than the default (position and wind RMSE each within `ACCURACY_SLACK` of
# the default's: honesty bought with a larger error is not a better filter) are the
# candidates, and the most consistent of them is written as an `[ukf]` table that
# `magnus-mpc simulate --config` reads. With none better than the default, the default
# is written.

# %%
best_a = min(acc_rows, key=lambda w: abs(np.log(w["nees_ratio"])))["cfg"]
best_w = min(wind_rows, key=lambda w: abs(np.log(w["nees_ratio"])))["cfg"]
combo_cfg = replace(BASE, accel_psd_m2_s3=best_a.accel_psd_m2_s3,
                    wind_std_m_s=best_w.wind_std_m_s)
candidates = [default, *acc_rows, *wind_rows]
if combo_cfg not in [w["cfg"] for w in candidates]:
    candidates.append(evaluate(combo_cfg, "combination"))
ACCURACY_SLACK = 1.05  # at most 5 % more position or wind RMSE than the default's


def accurate(w: dict) -> bool:
    return (w["pos_rmse_m"] <= ACCURACY_SLACK * default["pos_rmse_m"]
            and w["wind_rmse_m_s"] <= ACCURACY_SLACK * default["wind_rmse_m_s"])


for w in candidates:
    if not accurate(w):
        print(f"  not a candidate: {w['label']:18s} position RMSE {w['pos_rmse_m']:.3f} m, "
              f"wind RMSE {w['wind_rmse_m_s']:.2f} m/s (default {default['pos_rmse_m']:.3f}"
              f" / {default['wind_rmse_m_s']:.2f})")
chosen = min([w for w in candidates if accurate(w)],
             key=lambda w: abs(np.log(w["nees_ratio"])))
print(f"chosen: {chosen['label']} (accel_psd_m2_s3 = {chosen['cfg'].accel_psd_m2_s3:g} m^2/s^3, "
      f"wind_std_m_s = {chosen['cfg'].wind_std_m_s:g} m/s), NEES/dof {chosen['nees_ratio']:.2f}")

toml_path = out / "ukf_tuned.toml"
tmp = toml_path.with_suffix(".toml.tmp")
# the swept knobs, and any field the site's sizing moved off the defaults (the file is
# used as written: without them a run would lose that sizing)
keys = ["accel_psd_m2_s3", "wind_std_m_s"] + [
    f.name for f in fields(UKFConfig) if f.name not in ("accel_psd_m2_s3", "wind_std_m_s")
    and getattr(chosen["cfg"], f.name) != getattr(UKFConfig(), f.name)]
tmp.write_text(f"# UKF tuning chosen by notebooks/03_tune_ukf ({chosen['label']}, "
               f"{DURATION_S:g} s of {scenario.name})\n" + tomli_w.dumps(
                   {"ukf": {k: getattr(chosen["cfg"], k) for k in keys}}))
os.replace(tmp, toml_path)
print(toml_path.read_text())
if UKFConfig.from_toml(toml_path, section="ukf") != chosen["cfg"]:
    raise RuntimeError("the saved TOML does not reproduce the chosen UKFConfig")
summary_path = out / "cli_summary.json"
with contextlib.redirect_stdout(io.StringIO()):  # the JSON is read from --out below
    code = magnus_mpc.cli.main(["simulate", "--controller", "mpc", "--scenario",
                                scenario.name, "--duration", "20", "--config", str(toml_path),
                                "--json", "--out", str(summary_path)])
cli = json.loads(summary_path.read_text())
print(f"magnus-mpc simulate --config {toml_path.name} (20 s): exit code {code}, "
      f"NIS in the 95 % band for {cli['nis_in_band_fraction']:.1%} of the updates")
if code != 0:
    raise RuntimeError(f"magnus-mpc simulate --config returned {code}")

# %% [markdown]
# ## Before adopting the tuning
#
# - **One seed, one run.** The choice above rests on one seed's wind over
#   `DURATION_S`. Check it on many seeds: a campaign grid with `[settings.default]` and
#   `[settings.tuned]` (`file = "ukf_tuned.toml"`) flies both on the same seeds and pairs
#   them (`comparison.csv`, `docs/campaign.md`); judge position and wind RMSE and the
#   power as well as NEES.
# - **This site only.** An `[ukf]` table is used as written: a run given this file gets
#   these values on any scenario, without the sizing of the wind model to the site's
#   turbulence that a run without the file gets (`site_ukf_config`: on turbulent-18
#   `wind_std_m_s` 2.286 and `anemometer_std_m_s` 2.743 m/s; `simulate` prints a note when
#   a table leaves a sized field to the plain defaults). For another site, set the
#   scenario above and run the notebook there: `BASE` starts from that site's sizing, and
#   the file gets every field the sizing moved.
