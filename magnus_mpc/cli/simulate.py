"""``magnus-mpc simulate``: fly a controller in a closed-loop simulation."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from magnus_mpc.cli.common import positive_float, write_json_atomic

__all__ = ["add_parser", "run_summary", "summary_table"]

CONTROLLERS: tuple[str, ...] = ("baseline",)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``simulate``."""
    p = sub.add_parser(
        "simulate",
        help="run a closed-loop simulation and print its figures",
        description="Fly a controller in closed loop and report cycle-average power, limits "
        "and timing. Units: s, m/s, W, N.",
    )
    p.add_argument("--controller", choices=CONTROLLERS, default="baseline",
                   help="controller to fly (default: baseline, the study's heuristic rule)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated time in s (default 600, or the scenario's)")
    p.add_argument("--wind-speed", type=positive_float, default=None, metavar="V",
                   help="uniform horizontal wind speed in m/s (default 10, the study's); "
                   "not with --scenario")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None,
                   help="fly a world scenario: a built-in name (see 'magnus-mpc scenarios') "
                   "or a scenario TOML file; full truth plant, wind field, sensors, faults")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the scenario's random processes (default: the scenario's)")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of the table")
    p.add_argument("--out", metavar="PATH", help="also write the JSON summary to PATH")
    p.add_argument("--plot", metavar="PATH", help="write a run summary figure (PNG/PDF/SVG)")
    p.set_defaults(func=_main)


def run_summary(run: Any) -> dict[str, Any]:
    """The JSON summary of a ``sim.closed_loop.Run`` (stable key names, SI units)."""
    m = run.metrics.to_dict()
    out = {
        "average_power_W": m["average_power_W"],
        "energy_J": m["energy_J"],
        "cycles": m["cycles"],
        "cycle_time_s": m["cycle_time_s"],
        "duration_s": m["duration_s"],
        "min_altitude_m": m["min_altitude_m"],
        "max_rope_force_N": m["max_rope_force_N"],
        "max_winch_force_N": m["max_winch_force_N"],
        "rope_speed_range_m_s": m["rope_speed_range_m_s"],
        "max_rope_length_m": m["max_rope_length_m"],
        "max_omega": m["max_omega"],
        "realtime_factor": run.realtime_factor,
        "wall_time_s": run.wall_time_s,
        "violations": {k: {"seconds_beyond": v["seconds_beyond"],
                           "worst_excess": v["worst_excess"], "limit": v["limit"]}
                       for k, v in m["violations"].items()},
        "events": [{"t": e.t, "kind": e.kind, "detail": e.detail, "terminal": e.terminal}
                   for e in run.events],
        "terminated_early": run.terminated_early,
    }
    out.update({k: v for k, v in run.meta.items() if isinstance(v, (str, int, float, bool))})
    return out


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v / scale:.{digits}f}{(' ' + unit) if unit else ''}"


def summary_table(s: dict[str, Any]) -> str:
    """Human-readable table of a run summary."""
    lo, hi = s["rope_speed_range_m_s"]
    rows = [
        ("average power (whole cycles)", _fmt(s["average_power_W"], "kW", 1e3)),
        ("cycles", str(s["cycles"])),
        ("cycle time", _fmt(s["cycle_time_s"], "s", digits=1)),
        ("energy (whole run)", _fmt(s["energy_J"], "MJ", 1e6, 3)),
        ("min altitude", _fmt(s["min_altitude_m"], "m", digits=1)),
        ("max ABM-side rope force", _fmt(s["max_rope_force_N"], "kN", 1e3)),
        ("rope speed range", f"[{lo:.2f}, {hi:.2f}] m/s"),
        ("max rope length", _fmt(s["max_rope_length_m"], "m", digits=1)),
        ("max speed ratio", _fmt(s["max_omega"])),
        ("real-time factor", _fmt(s["realtime_factor"], "x", digits=0)),
    ]
    broken = {k: v for k, v in s["violations"].items() if v["seconds_beyond"] > 0}
    if broken:
        for k, v in broken.items():
            rows.append((f"LIMIT {k}", f"{v['seconds_beyond']:.2f} s beyond, worst "
                                       f"{v['worst_excess']:.4g} past {v['limit']:g}"))
    else:
        rows.append(("limits", "all held at the plant rate"))
    for e in s["events"]:
        rows.append((f"event at {e['t']:.2f} s", f"{e['kind']}: {e['detail']}"))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.control.baseline import BaselineController
    from sim.closed_loop import run

    controller = BaselineController()
    if args.scenario is not None:
        from sim.scenarios import load_scenario

        if args.wind_speed is not None:
            raise ValueError("--wind-speed cannot be combined with --scenario (the scenario "
                             "defines the wind)")
        if args.seed is not None and args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        sc = load_scenario(args.scenario)
        if args.duration is not None:
            sc = sc.with_(duration_s=args.duration)
        r = run(controller, scenario=sc, seed=args.seed,
                meta={"controller": args.controller})
        label = f"scenario {sc.name} (seed {r.meta['seed']}), {r.duration_s:g} s"
    else:
        if args.seed is not None:
            raise ValueError("--seed needs --scenario (the study's world has no randomness)")
        args.duration = 600.0 if args.duration is None else args.duration
        args.wind_speed = 10.0 if args.wind_speed is None else args.wind_speed
        r = run(controller, duration_s=args.duration, wind=(args.wind_speed, 0.0),
                meta={"controller": args.controller, "wind_speed_m_s": args.wind_speed})
        label = f"{args.duration:g} s, wind {args.wind_speed:g} m/s uniform"
    summary = run_summary(r)
    if args.out:
        write_json_atomic(args.out, summary)
    if args.plot:
        from magnus_mpc.viz.run_plot import plot_run

        plot_run(r, args.plot)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"closed loop: {args.controller}, {label}")
        print(summary_table(summary))
        if args.plot:
            print(f"  figure written to {args.plot}")
    return 1 if r.terminated_early else 0
