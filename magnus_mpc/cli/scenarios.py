"""``magnus-mpc scenarios``: list the built-in world scenarios."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``scenarios``."""
    p = sub.add_parser(
        "scenarios",
        help="list the built-in simulation scenarios",
        description="List the built-in world scenarios (wind, plant, sensors, faults) that "
        "'magnus-mpc simulate --scenario NAME' flies. A scenario can also be a TOML file.",
    )
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of the table")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from sim.scenarios import BUILTIN

    rows = {name: {"description": s.description, "duration_s": s.duration_s, "seed": s.seed,
                   "wind_speed_m_s": s.wind.profile.speed_m_s,
                   "turbulence_intensity": s.wind.turbulence.intensity,
                   "slope_deg": s.wind.profile.slope_deg,
                   "events": len(s.wind.events), "faults": len(s.faults)}
            for name, s in BUILTIN.items()}
    if args.json:
        json.dump({"scenarios": rows}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    w = max(len(n) for n in rows)
    for name, r in rows.items():
        print(f"  {name:<{w}}  {r['duration_s']:5g} s  {r['description']}")
    return 0
