"""``magnus-mpc wind``: the realized wind of a scenario at one height, against its target."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from magnus_mpc.cli.common import (
    check_figure,
    check_flag,
    non_negative_float,
    non_negative_int,
    number,
    positive_float,
)

__all__ = ["add_parser", "wind_summary"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``wind``."""
    p = sub.add_parser(
        "wind",
        help="inspect a scenario's wind field at one height",
        description="Synthesize a scenario's wind field and report the realized statistics "
        "at one point (mean, standard deviation and intensity of the along-wind and "
        "vertical components, integral length scale) next to their targets. Units: m, s, "
        "m/s.",
    )
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="built-in scenario name (see 'magnus-mpc scenarios') or TOML file")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="record length in s (default: the scenario's duration)")
    p.add_argument("--height", type=non_negative_float, default=None, metavar="Z",
                   help="height in m, from 0 to the top of the scenario's wind grid "
                   "(turbulence z_max_m); default: the turbulence reference height z_hub_m")
    p.add_argument("--x", type=number, default=0.0, metavar="X",
                   help="horizontal position in m, inside the scenario's wind grid "
                   "(turbulence x_min_m to x_max_m); default 0, above the winch")
    p.add_argument("--seed", type=non_negative_int, default=None, metavar="N",
                   help="seed, >= 0 (default: the scenario's)")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of the table")
    p.add_argument("--plot", metavar="PATH",
                   help="write time series and spectrum against the target (PNG/PDF/SVG)")
    p.set_defaults(func=_main)


def wind_summary(scenario: Any, duration_s: float | None, height_m: float | None,
                 x_m: float = 0.0, seed: int | None = None) -> tuple[dict[str, Any], Any, Any]:
    """Statistics of ``scenario``'s wind at ``(x_m, height_m)``; also the field and the record.

    Returns ``(summary, field, (t, along, vertical))``; SI units.
    """
    import numpy as np

    from sim.wind import WindField, realized_statistics

    if seed is not None and seed < 0:
        raise ValueError(f"--seed must be >= 0, got {seed}")
    sc = scenario if duration_s is None else scenario.with_(duration_s=duration_s)
    turb = sc.wind.turbulence
    z = turb.z_hub_m if height_m is None else float(height_m)
    grid = f"(the wind grid of scenario {sc.name})"
    check_flag("--height", z, 0.0, turb.z_max_m, unit="m", note=grid)
    x_m = check_flag("--x", x_m, turb.x_min_m, turb.x_max_m, unit="m", note=grid)
    ss = np.random.SeedSequence(sc.seed if seed is None else seed)
    wf = WindField(sc.wind, sc.duration_s, np.random.default_rng(ss.spawn(2)[0]))
    t = np.arange(0.0, sc.duration_s, turb.dt_s)
    v = wf.sample(x_m, z, t)
    a = math.radians(sc.wind.profile.slope_deg)
    along = v[:, 0] * math.cos(a) + v[:, 1] * math.sin(a)
    vert = -v[:, 0] * math.sin(a) + v[:, 1] * math.cos(a)
    st = realized_statistics(along, vert, turb.dt_s)
    mean_target = float(sc.wind.profile.speed(z))
    L_u, L_w = (wf.integral_length(z, "u"), wf.integral_length(z, "w")) if wf.sigma_u > 0 \
        else (0.0, 0.0)
    summary = {
        "scenario": sc.name,
        "seed": sc.seed if seed is None else seed,
        "height_m": z,
        "x_m": x_m,
        "duration_s": sc.duration_s,
        "model": turb.model,
        **st,
        "target": {
            "mean_m_s": [mean_target, 0.0],
            "std_m_s": [wf.sigma_u, wf.sigma_w],
            "turbulence_intensity": [wf.sigma_u / mean_target, wf.sigma_w / mean_target],
            "integral_length_m": [L_u, L_w],
        },
    }
    return summary, wf, (t, along, vert)


def _plot(path: str, summary: dict[str, Any], wf: Any, rec: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy.signal import welch

    from magnus_mpc.viz.plots import save_figure

    t, along, vert = rec
    fs = 1.0 / (t[1] - t[0])
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    for j, (name, v, comp) in enumerate((("along-wind", along, "u"), ("vertical", vert, "w"))):
        ax[0, j].plot(t, v, lw=0.5)
        ax[0, j].axhline(summary["target"]["mean_m_s"][j], color="k", ls="--", lw=0.8,
                         label="target mean")
        ax[0, j].set(xlabel="t [s]", ylabel=f"{name} wind [m/s]",
                     title=f"{name} at z = {summary['height_m']:g} m")
        ax[0, j].legend(loc="upper right")
        if np.std(v) > 0:
            f, p = welch(v - v.mean(), fs=fs, nperseg=min(len(v), 4096))
            ax[1, j].loglog(f[1:], p[1:], lw=0.8, label="realized (Welch)")
            if wf.sigma_u > 0:
                ax[1, j].loglog(f[1:], wf.target_psd(f[1:], summary["height_m"], comp), "k--",
                                lw=1.0, label=f"target ({summary['model']})")
            ax[1, j].legend(loc="lower left")
        ax[1, j].set(xlabel="f [Hz]", ylabel="PSD [(m/s)^2/Hz]")
    save_figure(fig, path, dpi=110)  # atomic: a reader never sees a half-written figure
    plt.close(fig)


def _main(args: argparse.Namespace) -> int:
    from sim.scenarios import load_scenario

    check_figure("--plot", args.plot)
    sc = load_scenario(args.scenario)
    summary, wf, rec = wind_summary(sc, args.duration, args.height, args.x, args.seed)
    if args.plot:
        _plot(args.plot, summary, wf, rec)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    tg = summary["target"]
    print(f"wind of scenario {summary['scenario']} (seed {summary['seed']}) at "
          f"x = {summary['x_m']:g} m, z = {summary['height_m']:g} m, "
          f"{summary['duration_s']:g} s")
    rows = [("mean [m/s]", "mean_m_s"), ("std [m/s]", "std_m_s"),
            ("intensity", "turbulence_intensity"), ("integral length [m]", "integral_length_m")]
    print(f"  {'':<20} {'along':>10} {'target':>10} {'vertical':>10} {'target':>10}")
    for label, key in rows:
        a, b = summary[key], tg[key]
        print(f"  {label:<20} {a[0]:10.3f} {b[0]:10.3f} {a[1]:10.3f} {b[1]:10.3f}")
    if args.plot:
        print(f"  figure written to {args.plot}")
    return 0
