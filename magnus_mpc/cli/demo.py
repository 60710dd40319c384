"""``magnus-mpc demo``: the flagship closed-loop demonstration on embedded defaults."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

from magnus_mpc.cli.common import positive_float, write_json_atomic

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``demo``."""
    p = sub.add_parser(
        "demo",
        help="run the flagship closed-loop demo and write its summary and figures",
        description="Fly the controller at the study's conditions (10 m/s uniform wind) and "
        "write summary.json, run.png and the rerun recording run.rrd into --out.",
    )
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output folder (default out/demo)")
    p.add_argument("--duration", type=positive_float, default=900.0, metavar="S",
                   help="simulated time in s (default 900: three pumping cycles)")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.cli.simulate import run_summary, summary_table
    from magnus_mpc.control.baseline import BaselineController
    from magnus_mpc.viz.rerun_log import RerunLogger
    from magnus_mpc.viz.run_plot import plot_run
    from sim.closed_loop import run

    out = Path(args.out)
    print(f"demo: the study's heuristic controller, {args.duration:g} s at 10 m/s uniform wind")
    rrd = out / "run.rrd"
    logger = RerunLogger(f"save:{rrd}", wind=(10.0, 0.0), out=io.StringIO())
    r = run(BaselineController(), duration_s=args.duration, wind=(10.0, 0.0), logger=logger,
            meta={"controller": "baseline", "scenario": "study conditions"})
    summary = run_summary(r)
    print(summary_table(summary))
    write_json_atomic(out / "summary.json", summary)
    plot_run(r, out / "run.png", title="baseline controller, 10 m/s uniform wind")
    print(f"summary: {out / 'summary.json'}")
    print(f"figure:  {out / 'run.png'}")
    print(f"rerun:   {rrd}  (open it with `magnus-mpc view {rrd}` or `rerun {rrd}`)")
    return 1 if r.terminated_early else 0
