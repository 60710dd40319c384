"""Study-style figures drawn with matplotlib (Agg backend when there is no display)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_cycle", "plot_feasible_regions", "plot_spin_sweep", "save_figure"]


def _pyplot() -> Any:
    import matplotlib

    if not os.environ.get("DISPLAY") and matplotlib.get_backend().lower() != "agg":
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> None:
    """Write ``fig`` to exactly ``path`` (its suffix the type; none: PNG) through a
    temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    # the type from the path asked for, not from the temporary name (and with it given,
    # no suffix is appended)
    fig.savefig(tmp, dpi=dpi, format=path.suffix[1:].lower() or "png")
    os.replace(tmp, path)


def _save(fig: Any, path: str | Path | None) -> None:
    if path is not None:
        save_figure(fig, path)


def plot_cycle(cycle: Any, path: str | Path | None = None, *, title: str | None = None) -> Any:
    """The study's cycle figure: z(x), F_rw, w_cyl, v_r, Cl and Cd, P versus t.

    ``cycle`` is a ``magnus_mpc.cycle.Cycle``. Writes ``path`` (PNG, ...) if
    given and returns the matplotlib Figure.
    """
    from magnus_mpc.model import Model
    from magnus_mpc.params import SystemParams
    from magnus_mpc.site import WindProfile

    plt = _pyplot()
    t = np.linspace(0.0, cycle.cycle_time_s, 600)
    x, u = cycle.at(t)
    wind = WindProfile(**cycle.metadata["formulation"]["wind"])
    model = Model(SystemParams.from_dict(cycle.metadata["params"]),
                  spin_sign_eps=cycle.metadata.get("spin_sign_eps", 0.1))
    y = model.outputs(x, u, wind.velocity(x[:, 1]), smooth=True)
    fig, ax = plt.subplots(3, 2, figsize=(11, 10))
    phase_of_t = np.searchsorted(np.cumsum(cycle.phase_durations_s), t, side="right")
    phase_of_t = np.minimum(phase_of_t, len(cycle.phase_labels) - 1)
    for ip, lab in enumerate(cycle.phase_labels):
        m = phase_of_t == ip
        ax[0, 0].plot(x[m, 0], x[m, 1], ".", ms=2, label=lab)
    ax[0, 0].plot([0.0], [0.0], "ks")
    ax[0, 0].set(xlabel="x [m]", ylabel="z [m]", title="trajectory z(x)")
    ax[0, 0].axis("equal")
    ax[0, 0].legend()
    ax[0, 1].plot(t, u[:, 0] / 1e3)
    ax[0, 1].set(xlabel="t [s]", ylabel="F_rw [kN]", title="winch rope force")
    ax[1, 0].plot(t, u[:, 1])
    ax[1, 0].set(xlabel="t [s]", ylabel="w_cyl [rad/s]", title="cylinder spin")
    ax[1, 1].plot(t, y["v_r"])
    ax[1, 1].set(xlabel="t [s]", ylabel="v_r [m/s]", title="rope speed")
    ax[2, 0].plot(t, y["Cl"], label="Cl")
    ax[2, 0].plot(t, y["Cd"], label="Cd")
    ax[2, 0].set(xlabel="t [s]", title="aerodynamic coefficients")
    ax[2, 0].legend()
    ax[2, 1].plot(t, y["P"] / 1e3)
    ax[2, 1].axhline(cycle.average_power_W / 1e3, ls="--", c="k",
                     label=f"Pavg {cycle.average_power_W / 1e3:.2f} kW")
    ax[2, 1].set(xlabel="t [s]", ylabel="P [kW]", title="winch power")
    ax[2, 1].legend()
    for a in ax.flat:
        a.grid(alpha=0.3)
    name = cycle.metadata.get("formulation", {}).get("name", "")
    fig.suptitle(title or f"formulation {name}: Pavg {cycle.average_power_W / 1e3:.2f} kW, "
                 f"t_f {cycle.cycle_time_s:.1f} s")
    fig.tight_layout()
    _save(fig, path)
    return fig


def plot_spin_sweep(
    rpm: Sequence[float], average_power_W: Sequence[float], net_objective_W: Sequence[float],
    path: str | Path | None = None,
) -> Any:
    """Power-only average and net objective (W) versus the spin limit (rpm)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(rpm, np.asarray(average_power_W) / 1e3, "o-", label="power-only Pavg")
    ax.plot(rpm, np.asarray(net_objective_W) / 1e3, "s--", label="net objective")
    ax.set(xlabel="spin limit [rpm]", ylabel="[kW]", title="formulation 4-3, spin-limit sweep")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    _save(fig, path)
    return fig


def plot_feasible_regions(regions: Any, path: str | Path | None = None) -> Any:
    """The x-z regions where vertical and backward lift are feasible (the study's Fig. 12).

    ``regions`` is a ``magnus_mpc.cycle.analysis.FeasibleRegions``.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    X, Z = np.meshgrid(regions.x_m, regions.z_m)
    for a, mask, name in ((ax[0], regions.vertical, "vertical lift (ascent)"),
                          (ax[1], regions.backward, "backward lift (descent)")):
        a.contourf(X, Z, mask.astype(float), levels=[-0.5, 0.5, 1.5],
                   colors=["white", "tab:green"], alpha=0.6)
        a.set(xlabel="x [m]", title=f"{name} feasible")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("z [m]")
    fig.tight_layout()
    _save(fig, path)
    return fig
