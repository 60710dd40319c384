"""``magnus-mpc demo``: the flagship closed-loop demonstration on embedded defaults."""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

from magnus_mpc.cli.common import (
    check_output,
    closed_on_error,
    non_negative_int,
    positive_float,
    program_name,
    write_json_atomic,
)

__all__ = ["add_parser"]


def _kw(p: float) -> str:
    return "n/a" if p != p else f"{p / 1e3:.2f} kW"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``demo``."""
    p = sub.add_parser(
        "demo",
        help="run the flagship closed-loop demo and write its summary and figures",
        description="Optimize (or load from the cache) the tracking reference for 10 m/s, "
        "fly the MPC with the UKF on the turbulent-10 scenario (full truth plant, sensors), "
        "fly the study's heuristic rule in the same seeded wind for comparison, and write "
        "summary.json, run.png and the rerun recording run.rrd into --out.",
    )
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output folder (default out/demo)")
    p.add_argument("--duration", type=positive_float, default=300.0, metavar="S",
                   help="simulated time in s (default 300: three pumping cycles)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="N",
                   help="wind and sensor seed, >= 0 (default 0)")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.cli.simulate import run_summary, stack_summary, summary_table
    from magnus_mpc.cli.stack import build_stack
    from magnus_mpc.viz.rerun_log import RerunLogger
    from magnus_mpc.viz.run_plot import plot_run
    from sim.closed_loop import run
    from sim.scenarios import load_scenario

    out = Path(args.out)
    check_output("--out", args.out, folder=True)  # before any work or output
    try:
        sc = load_scenario("turbulent-10").with_(duration_s=args.duration)
    except ValueError as exc:
        raise ValueError(f"--duration: {exc}") from None
    print(f"demo: MPC + UKF on scenario {sc.name} ({sc.description}), {args.duration:g} s, "
          f"seed {args.seed}", flush=True)
    stack = build_stack("mpc", "ukf", sc,
                        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    rrd = out / "run.rrd"
    logger = RerunLogger(f"save:{rrd}", out=io.StringIO())
    with closed_on_error(logger):
        r = run(stack.controller, scenario=sc, seed=args.seed, estimator=stack.estimator,
                x0=stack.x0, logger=logger, meta={"controller": "mpc", "estimator": "ukf"})
    summary = run_summary(r) | stack_summary(r, stack)
    print(summary_table(summary))
    base = build_stack("baseline", "ukf", sc)
    rb = run(base.controller, scenario=sc, seed=args.seed, estimator=base.estimator,
             x0=base.x0, meta={"controller": "baseline", "estimator": "ukf"})
    pb = rb.metrics.average_power_W
    summary["baseline_average_power_W"] = pb if pb == pb else None
    summary["baseline_run_mean_power_W"] = rb.metrics.energy_J / rb.duration_s
    mpc_mean = r.metrics.energy_J / r.duration_s
    summary["run_mean_power_W"] = mpc_mean
    print("  same seeded wind, the study's heuristic rule:")
    why = "" if pb == pb else f" (its ~250 s cycle: no whole one in {args.duration:g} s)"
    print(f"    whole-cycle average  MPC {_kw(r.metrics.average_power_W)}   "
          f"baseline {_kw(pb)}{why}")
    print(f"    energy / duration    MPC {_kw(mpc_mean)}   "
          f"baseline {_kw(summary['baseline_run_mean_power_W'])}  (partial cycles included)")
    from magnus_mpc.cli.simulate import _clean

    write_json_atomic(out / "summary.json", _clean(summary))
    plot_run(r, out / "run.png", title=f"MPC + UKF, {sc.name}, seed {args.seed}",
             reference=stack.reference)
    prog = program_name()
    print(f"the same run: {prog} simulate --controller mpc --scenario {sc.name} "
          f"--duration {args.duration!r} --seed {args.seed}")
    print(f"summary: {out / 'summary.json'}")
    print(f"figure:  {out / 'run.png'}")
    print(f"rerun:   {rrd}  (open it with `{prog} view {rrd}` or `rerun {rrd}`)")
    return 1 if r.terminated_early else 0
