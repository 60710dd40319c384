"""Run summary figure: trajectory, power, rope speed and force, spin, with the limits drawn,
and the estimator's wind and state errors when an estimator flew."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from magnus_mpc.viz.plots import save_figure

__all__ = ["plot_run"]


def _beyond(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``v`` where it lies outside ``[lo, hi]``, NaN elsewhere (drawn over the series)."""
    v = np.asarray(v, dtype=float)
    return np.where((v < lo) | (v > hi), v, np.nan)


def plot_run(run: Any, path: str | Path | None = None, title: str | None = None,
             reference: Any = None) -> Any:
    """Draw a closed-loop run (a ``sim.closed_loop.Run``); save to ``path`` if given.

    ``reference`` (a ``Cycle``, optional) draws the tracked cycle's path in the x–z panel.
    Stretches beyond an operating limit are drawn in red over their series. Returns the
    matplotlib Figure. Uses the non-interactive Agg backend when saving.
    """
    import matplotlib

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = run.limits
    t, x, y = run.t, run.x, run.outputs
    has_est = "estimator_step_s" in run.control
    rows = 4 if has_est else 3
    fig, ax = plt.subplots(rows, 2, figsize=(12, 3 * rows), constrained_layout=True)
    a = ax[0, 0]
    sc = a.scatter(x[::10, 0], x[::10, 1], c=y["P"][::10] / 1e3, s=2, cmap="coolwarm")
    fig.colorbar(sc, ax=a, label="P [kW]")
    if reference is not None:
        rx = np.asarray(reference.x)
        a.plot(rx[:, 0], rx[:, 1], color="C2", lw=1.0, zorder=3, label="reference cycle")
    a.axhline(lim.z_min, color="k", ls="--", lw=0.8, label=f"z_min = {lim.z_min:g} m")
    ang = np.linspace(0, np.pi / 2, 100)
    a.plot(lim.l_r_max * np.cos(ang), lim.l_r_max * np.sin(ang), "k:", lw=0.8,
           label=f"l_r = {lim.l_r_max:g} m")
    a.set(xlabel="x [m]", ylabel="z [m]", title="trajectory")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(loc="upper left", fontsize=8)

    a = ax[0, 1]
    a.plot(t, y["P"] / 1e3, lw=0.8, label="P")
    m = run.metrics
    if np.isfinite(m.average_power_W):
        a.axhline(m.average_power_W / 1e3, color="C3",
                  label=f"whole-cycle average {m.average_power_W / 1e3:.1f} kW")
    a.set(xlabel="t [s]", ylabel="P [kW]", title="winch power")
    a.legend(fontsize=8)

    a = ax[1, 0]
    a.plot(t, y["v_r"], lw=0.8)
    a.plot(t, _beyond(y["v_r"], lim.v_r_min, lim.v_r_max), color="r", lw=1.2,
           label="beyond a limit")
    for v, name in ((lim.v_r_min, "v_r_min"), (lim.v_r_max, "v_r_max")):
        a.axhline(v, color="k", ls="--", lw=0.8, label=f"{name} = {v:g} m/s")
    a.set(xlabel="t [s]", ylabel="v_r [m/s]", title="rope speed at the drum (limits dashed)")
    a.legend(fontsize=8)

    a = ax[1, 1]
    a.plot(t, run.u[:, 0] / 1e3, lw=0.8, label="F_rw (winch)")
    a.plot(t, y["F_r_abm"] / 1e3, lw=0.8, label="|F_r| (ABM side)")
    a.plot(t, _beyond(y["F_r_abm"], -np.inf, lim.F_r_max) / 1e3, color="r", lw=1.2,
           label="beyond the strength")
    a.axhline(lim.F_r_max / 1e3, color="k", ls="--", lw=0.8, label="rope strength")
    a.set(xlabel="t [s]", ylabel="force [kN]", title="rope force")
    a.legend(fontsize=8)

    a = ax[2, 0]
    a.plot(t, run.u[:, 1], lw=0.8, label="w_cyl [rad/s]")
    a2 = a.twinx()
    a2.plot(t, y["Omega"], lw=0.8, color="C1", label="Omega")
    a2.axhline(lim.omega_max, color="C1", ls="--", lw=0.8,
               label=f"Omega_max = {lim.omega_max:g}")
    a.set(xlabel="t [s]", ylabel="w_cyl [rad/s]", title="spin and speed ratio")
    a2.set_ylabel("Omega [-]")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, fontsize=8)

    a = ax[2, 1]
    a.plot(t, x[:, 1], lw=0.8, label="z")
    a.plot(t, y["l_r"], lw=0.8, label="l_r")
    a.axhline(lim.z_min, color="k", ls="--", lw=0.8, label="z_min")
    a.axhline(lim.l_r_max, color="k", ls=":", lw=0.8, label="l_r_max")
    a.set(xlabel="t [s]", ylabel="[m]", title="altitude and rope length")
    a.legend(fontsize=8)
    if has_est:
        ct = run.control["t"]
        idx = np.minimum(np.searchsorted(t, ct), len(t) - 1)
        a = ax[3, 0]
        a.plot(t, run.wind[:, 0], lw=0.6, color="0.6", label="true v_wx at the ABM")
        a.plot(ct, run.control["wind_est"][:, 0], lw=0.8, label="estimated v_wx")
        a.plot(t, run.wind[:, 1], lw=0.6, color="0.8", label="true v_wz")
        a.plot(ct, run.control["wind_est"][:, 1], lw=0.8, label="estimated v_wz")
        a.set(xlabel="t [s]", ylabel="wind [m/s]", title="estimator: wind")
        a.legend(fontsize=8)
        a = ax[3, 1]
        err = run.control["x_est"] - x[idx]
        a.plot(ct, np.hypot(err[:, 0], err[:, 1]), lw=0.8, label="position error [m]")
        a.plot(ct, np.hypot(err[:, 2], err[:, 3]), lw=0.8, label="velocity error [m/s]")
        a.set(xlabel="t [s]", ylabel="error", title="estimator: state error", yscale="log")
        a.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path, dpi=110)
        plt.close(fig)
    return fig
