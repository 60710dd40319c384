"""``magnus-mpc optimize``: optimize a periodic cycle, verify it by simulation, save and plot it.

The verification replays the optimized controls open loop through
``sim.plant`` (the exact model at 100 Hz, each control held over a step at
its mid-step value) and reports the replayed power-only average and the
closure error of the orbit. This module is the application face: it is the
one place here that composes the cycle optimizer with the world (``sim``).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
from typing import Any

import numpy as np

from magnus_mpc.cli import EXIT_FAILED, EXIT_OK, CliError
from magnus_mpc.cli.common import (
    check_figure,
    check_flag,
    check_output,
    int_at_least,
    non_negative_int,
    number,
    positive_int,
    whole_number,
)
from magnus_mpc.cycle import Cycle, CycleOptimizationError, formulation, optimize
from magnus_mpc.cycle.formulations import CASES
from magnus_mpc.cycle.reference import json_safe
from magnus_mpc.cycle.solve import SPIN_SWEEP_RPM, spin_limit_sweep
from magnus_mpc.model import Model
from magnus_mpc.site import WindProfile

__all__ = ["add_parser", "replay_cycle", "run"]

#: Largest relative disagreement between replayed and optimized Pavg accepted.
REPLAY_TOL = 0.01
#: Allowed spin limits, rpm (those of ``formulation``).
_RPM_RANGE = (0.0, 1e5)
_RPM_RANGE_TEXT = f"({_RPM_RANGE[0]:g}, {_RPM_RANGE[1]:g}]"


def _cases_text() -> str:
    """``1-4 for formulation 1, 1-2 for 2, ...`` from ``CASES``."""
    parts = [f"{c[0]}-{c[-1]}" if len(c) > 1 else f"{c[0]}" for c in CASES.values()]
    return ", ".join(f"{txt} for {'formulation ' if i == 0 else ''}{n}"
                     for i, (n, txt) in enumerate(zip(CASES, parts, strict=True)))


def add_parser(sub: Any) -> None:
    """Register the ``optimize`` sub-command."""
    p = sub.add_parser(
        "optimize", help="optimize a periodic pumping cycle and verify it by simulation",
        description="Optimize the machine's periodic pumping cycle for one of the study's "
        "formulations, replay its controls open loop through the simulator to check the "
        "power and the closure of the orbit, and optionally save the cycle (--out, for "
        "'magnus-mpc simulate --cycle') and plot it (--plot). Units: m, s, m/s, N, W.",
        epilog="Formulations: 1 energy over 300 s, free path (cases 1-4: rate-penalty "
        "weight 0.001, 0.01, 0.1, 0.5); 2 one (case 1) or two (case 2) ascend-descend "
        "cycles over 300 s; 3 one ascend-descend cycle, average power; 4 periodic cycle, "
        "average power (case 1: rope <= 800 m, 2: <= 1600 m, 3: <= 800 m with periodic "
        "controls). Exit codes: 0 converged and verified, 1 not converged or the replay "
        "disagrees by more than 1 %, 2 bad input.")
    p.add_argument("--formulation", type=whole_number, default=None, choices=sorted(CASES),
                   help="formulation of the study (default 4)")
    p.add_argument("--case", type=whole_number, default=None,
                   help=f"case of the formulation: {_cases_text()} (default 3, or 1 for "
                   "formulations without a case 3)")
    p.add_argument("--spin-limit-rpm", type=number, default=None, metavar="RPM",
                   help=f"limit |w_cyl| to RPM, in {_RPM_RANGE_TEXT} rpm (default: no limit)")
    p.add_argument("--wind-slope-deg", type=number, default=0.0, metavar="DEG",
                   help="wind inclination in deg, in [-45, 45] (+ = upward; default 0)")
    p.add_argument("--wind-speed", type=number, default=10.0, metavar="V",
                   help="wind speed in m/s (at --z-ref with shear), in (0, 60] (default 10)")
    p.add_argument("--shear-alpha", type=number, default=None, metavar="ALPHA",
                   help="power-law shear exponent in [0, 1], wind speed given at --z-ref "
                   "(default: uniform wind)")
    p.add_argument("--z-ref", type=number, default=10.0, metavar="Z",
                   help="shear reference height in m, in (0, 10000] (default 10)")
    p.add_argument("--n-starts", type=positive_int, default=None, metavar="N",
                   help="number of starts, >= 1 (default 5 for formulation 1, whose "
                   "many-loop optimum needs them, else 3)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="N",
                   help="seed of the random starts, >= 0 (default 0)")
    p.add_argument("--intervals", type=int_at_least(2), default=None, metavar="N",
                   help="collocation intervals per phase, >= 2 (default: 300 for formulation "
                   "1, 50 for 2-1, 30 for 2-2 and 3, 60 for 4)")
    p.add_argument("--penalty-scale", type=number, default=1.0, metavar="K",
                   help="multiplier on the rate-penalty weight lambda, in [0, 1e6] (default 1)")
    p.add_argument("--penalty-units", choices=("SI", "kN"), default="SI",
                   help="force-rate unit of the penalty integrand (N/s or kN/s; default SI)")
    p.add_argument("--homotopy", default="1", metavar="F,...",
                   help="comma-separated rate-penalty factors of each start's stages, ending "
                   "with 1 (e.g. 10,1: a smoothed problem first; default 1)")
    p.add_argument("--warm-start", default=None, metavar="FILE.npz",
                   help="start from a saved cycle (written by --out)")
    p.add_argument("--best-effort", action="store_true",
                   help="return the best iterate even if no start converged")
    p.add_argument("--sweep", choices=("spin-limit",), default=None,
                   help="run the study's spin-limit sweep on formulation 4-3")
    p.add_argument("--sweep-rpm", default=None, metavar="RPM,...",
                   help="with --sweep: comma-separated spin limits in rpm, ascending, each in "
                   f"{_RPM_RANGE_TEXT} (default: the study's 25,50,...,200)")
    p.add_argument("--spin-limit-basis", choices=("radius", "diameter"), default="radius",
                   help="read the spin limit against Omega built on the radius (the model; "
                   "default) or on the diameter (twice the w_cyl for the same rpm)")
    p.add_argument("--out", default=None, metavar="FILE.npz",
                   help="write the cycle to this .npz and its metadata to the .json beside it")
    p.add_argument("--plot", default=None, metavar="PATH",
                   help="write the study-style figure here (PNG/PDF/SVG)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _wind(args: argparse.Namespace) -> WindProfile:
    check_flag("--wind-speed", args.wind_speed, 0.0, 60.0, lo_open=True, unit="m/s")
    check_flag("--wind-slope-deg", args.wind_slope_deg, -45.0, 45.0, unit="deg")
    check_flag("--z-ref", args.z_ref, 0.0, 1e4, lo_open=True, unit="m")  # given or not
    if args.shear_alpha is None:
        return WindProfile(speed_m_s=args.wind_speed, slope_deg=args.wind_slope_deg)
    check_flag("--shear-alpha", args.shear_alpha, 0.0, 1.0)
    return WindProfile(speed_m_s=args.wind_speed, slope_deg=args.wind_slope_deg,
                       kind="power", alpha=args.shear_alpha, z_ref_m=args.z_ref)


def replay_cycle(cycle: Cycle, rate_hz: float = 100.0) -> dict[str, float]:
    """Fly the cycle's controls open loop through ``sim.plant``; compare with the optimizer.

    Returns ``replayed_average_power_W`` (W), ``replay_power_error_rel`` (relative
    to the optimizer's Pavg), ``closure_error`` (|position(t_f) - position(0)|, m),
    ``closure_error_velocity_m_s`` and ``replay_completed`` (1.0 if no terminal event).
    """
    from sim.plant import Plant, PlantConfig

    model = Model(cycle.params, spin_sign_eps=cycle.metadata.get("spin_sign_eps", 0.1))
    wind = cycle.wind
    plant = Plant(model, cycle.limits, PlantConfig(rate_hz=rate_hz,
                                                   terminate_on_overload=False))
    dt = plant.dt
    x0, _ = cycle.at(0.0)

    def u_of_t(t: float) -> np.ndarray:
        return cycle.at(t + dt / 2.0)[1]

    t, x, u = plant.replay(x0, u_of_t, cycle.cycle_time_s,
                           lambda _t, xx: wind.velocity(float(xx[1])))
    n = len(t) - 1
    w0 = wind.velocity(x[:-1, 1])
    w1 = wind.velocity(x[1:, 1])
    p0 = model.outputs(x[:-1], u[:-1], w0)["P"]
    p1 = model.outputs(x[1:], u[:-1], w1)["P"]
    energy = float(np.sum(0.5 * (p0 + p1)) * dt)
    pavg = energy / (n * dt)
    xf = x[-1]
    return {
        "replayed_average_power_W": pavg,
        "replay_power_error_rel": abs(pavg - cycle.average_power_W) / abs(cycle.average_power_W),
        "closure_error": float(np.hypot(*(xf[:2] - x0[:2]))),
        "closure_error_velocity_m_s": float(np.hypot(*(xf[2:] - x0[2:]))),
        "replay_completed": float(abs(n * dt - cycle.cycle_time_s) < 2 * dt),
    }


def _summary(cycle: Cycle, replay: dict[str, float]) -> dict[str, Any]:
    s = cycle.solver
    return {
        "formulation": cycle.metadata["formulation"]["name"],
        "average_power_W": cycle.average_power_W,
        "net_objective_W": cycle.net_objective_W,
        "energy_J": cycle.energy_J,
        "penalty_J": cycle.penalty_J,
        "cycle_time_s": cycle.cycle_time_s,
        "phase_durations_s": list(cycle.phase_durations_s),
        "status": s["status"],
        "accepted": s["accepted"],
        "solve_time_s": s["solve_time_s"],
        "total_solve_time_s": s["total_solve_time_s"],
        "iterations": s["iterations"],
        "n_starts": s["n_starts"],
        **replay,
    }


def _progress(args: argparse.Namespace) -> Any:
    if args.quiet:
        return None
    return lambda msg: print(msg, file=sys.stderr, flush=True)


def _check_args(args: argparse.Namespace) -> None:
    """Validate the flags (and fill ``--formulation``, ``--case``, ``--n-starts``) before
    any work."""
    if args.sweep is not None:  # the study's sweep, on formulation 4-3
        unused = [flag for flag, bad in (
            ("--formulation", args.formulation not in (None, 4)),
            ("--case", args.case not in (None, 3)),
            ("--homotopy", args.homotopy != "1"),
            ("--spin-limit-rpm", args.spin_limit_rpm is not None),
            ("--penalty-scale", args.penalty_scale != 1.0),
            ("--penalty-units", args.penalty_units != "SI"),
            ("--best-effort", args.best_effort)) if bad]
        if unused:
            raise ValueError(f"{', '.join(unused)}: not used by --sweep spin-limit (it "
                             "optimizes formulation 4-3 at each limit of --sweep-rpm)")
    if args.formulation is None:
        args.formulation = 4
    if args.case is None:
        args.case = 3 if 3 in CASES[args.formulation] else 1
    cases = CASES[args.formulation]
    if args.case not in cases:
        allowed = f"must be {cases[0]}" if len(cases) == 1 else \
            f"is not one of {', '.join(map(str, cases))}"
        raise ValueError(f"--case = {args.case} {allowed} for --formulation {args.formulation}")
    if args.n_starts is None:
        args.n_starts = 5 if args.formulation == 1 and args.sweep is None else 3
    if args.spin_limit_rpm is not None:
        check_flag("--spin-limit-rpm", args.spin_limit_rpm, *_RPM_RANGE, lo_open=True,
                   unit="rpm")
    check_flag("--penalty-scale", args.penalty_scale, 0.0, 1e6)
    if args.sweep is None:
        if args.sweep_rpm is not None:
            raise ValueError("--sweep-rpm needs --sweep spin-limit")
    else:
        for flag, val in (("--out", args.out), ("--warm-start", args.warm_start)):
            if val is not None:
                raise ValueError(f"{flag} is not used by --sweep (the sweep saves no cycle)")


def _parse_homotopy(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--homotopy = {text!r} must be comma-separated numbers") from None
    if vals[-1] != 1.0 or any(not 0.0 <= v < math.inf for v in vals):
        raise ValueError(f"--homotopy = {text!r} must be finite factors >= 0 ending with 1")
    return vals


def _load_warm_start(path: str | None) -> Cycle | None:
    if path is None:
        return None
    try:
        return Cycle.load(path)
    except ValueError as exc:
        raise ValueError(f"--warm-start: {exc}") from None


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    _check_args(args)
    check_output("--out", args.out)
    check_figure("--plot", args.plot)
    wind = _wind(args)
    homotopy = _parse_homotopy(args.homotopy)
    if args.sweep == "spin-limit":
        return _run_sweep(args, wind)
    form = formulation(args.formulation, args.case, wind=wind,
                       spin_limit_rpm=args.spin_limit_rpm,
                       spin_limit_basis=args.spin_limit_basis, penalty_scale=args.penalty_scale,
                       penalty_units=args.penalty_units, intervals_per_phase=args.intervals)
    warm = _load_warm_start(args.warm_start)
    try:
        cycle = optimize(form, n_starts=args.n_starts, seed=args.seed, warm_start=warm,
                         homotopy=homotopy,
                         best_effort=args.best_effort, progress=_progress(args))
    except CycleOptimizationError as exc:
        if args.json:  # a script reading stdout gets the failure as an object too
            print(json.dumps({"formulation": form.name, "status": exc.status,
                              "accepted": False, "error": str(exc)}))
        raise CliError(f"{exc} (try --n-starts more, or --best-effort to inspect the iterate)",
                       EXIT_FAILED) from None
    replay = replay_cycle(cycle)
    # the file keeps the check's result: a cycle whose replay fails is saved (to inspect
    # it) but says so, and simulate --cycle says it too
    cycle = dataclasses.replace(cycle, metadata={**cycle.metadata, "replay": {
        **replay, "passed": bool(replay["replay_power_error_rel"] <= REPLAY_TOL)}})
    out = _summary(cycle, replay)
    written: list[str] = []
    if args.out:
        npz = cycle.save(args.out)
        out["out"] = str(npz)
        out["out_json"] = str(npz.with_suffix(".json"))
        written += [out["out"], out["out_json"]]
    if args.plot:
        from magnus_mpc.viz.plots import plot_cycle

        plot_cycle(cycle, args.plot)
        out["plot"] = args.plot
        written.append(args.plot)
    if args.json:
        print(json.dumps(json_safe(out), allow_nan=False))
    else:
        print(f"formulation {out['formulation']}: {out['status']}"
              f"{'' if out['accepted'] else ' (NOT converged: best effort)'}")
        print(f"  average power (power-only) {cycle.average_power_W / 1e3:9.3f} kW")
        print(f"  net objective              {cycle.net_objective_W / 1e3:9.3f} kW")
        print(f"  energy per cycle           {cycle.energy_J / 1e6:9.3f} MJ")
        print(f"  cycle time                 {cycle.cycle_time_s:9.2f} s  (phases "
              + ", ".join(f"{lab} {d:.1f} s" for lab, d in
                          zip(cycle.phase_labels, cycle.phase_durations_s, strict=True)) + ")")
        print(f"  replayed average power     {replay['replayed_average_power_W'] / 1e3:9.3f} kW"
              f"  ({100 * replay['replay_power_error_rel']:.2f} % off)")
        print(f"  closure error              {replay['closure_error']:9.3f} m, "
              f"{replay['closure_error_velocity_m_s']:.3f} m/s")
        for path in written:
            print(f"  written: {path}")
    if not cycle.accepted:
        return EXIT_FAILED
    if replay["replay_power_error_rel"] > REPLAY_TOL:
        print(f"magnus-mpc optimize: warning: replayed Pavg differs by "
              f"{100 * replay['replay_power_error_rel']:.2f} % (> 1 %)", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _parse_rpm(text: str | None) -> tuple[float, ...]:
    if text is None:
        return SPIN_SWEEP_RPM
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--sweep-rpm = {text!r} must be comma-separated numbers") from None
    if not vals:
        raise ValueError(f"--sweep-rpm = {text!r} holds no spin limit")
    for v in vals:
        check_flag("--sweep-rpm", v, *_RPM_RANGE, lo_open=True, unit="rpm",
                   note=f"(in {text!r})")
    if list(vals) != sorted(vals):
        raise ValueError(f"--sweep-rpm = {text!r} must be in ascending order")
    return vals


def _run_sweep(args: argparse.Namespace, wind: WindProfile) -> int:
    prog = _progress(args)
    rpm = _parse_rpm(args.sweep_rpm)
    try:
        cycles = spin_limit_sweep(rpm, wind=wind, n_starts=args.n_starts, seed=args.seed,
                                  intervals=args.intervals, progress=prog,
                                  spin_limit_basis=args.spin_limit_basis)
        # the unlimited optimum, warm-started from the loosest limit: where does power saturate?
        free = optimize(formulation(4, 3, wind=wind, intervals_per_phase=args.intervals),
                        n_starts=args.n_starts, seed=args.seed, warm_start=cycles[-1],
                        progress=prog)
    except CycleOptimizationError as exc:
        raise CliError(str(exc), EXIT_FAILED) from None
    rows = []
    for r, c in zip(rpm, cycles, strict=True):
        rows.append({"spin_limit_rpm": r, "average_power_W": c.average_power_W,
                     "net_objective_W": c.net_objective_W, "cycle_time_s": c.cycle_time_s,
                     "max_spin_rpm": float(np.max(np.abs(c.u[:, 1])) * 30 / math.pi),
                     "status": c.solver["status"]})
    nets = [row["net_objective_W"] for row in rows]
    monotone = all(b >= a - 1e-6 * abs(a) for a, b in itertools.pairwise(nets))
    best = max(free.net_objective_W, nets[-1])
    sat = next((row["spin_limit_rpm"] for row in rows
                if row["net_objective_W"] >= best - 0.005 * abs(best)), None)
    free_row = {"average_power_W": free.average_power_W,
                "net_objective_W": free.net_objective_W,
                "max_spin_rpm": float(np.max(np.abs(free.u[:, 1])) * 30 / math.pi)}
    if args.plot:
        from magnus_mpc.viz.plots import plot_spin_sweep

        plot_spin_sweep([r["spin_limit_rpm"] for r in rows],
                        [r["average_power_W"] for r in rows], nets, args.plot)
    if args.json:
        res = {"rows": rows, "net_objective_non_decreasing": monotone, "saturation_rpm": sat,
               "unlimited": free_row, "spin_limit_basis": args.spin_limit_basis}
        if args.plot:
            res["plot"] = args.plot
        print(json.dumps(json_safe(res), allow_nan=False))
    else:
        print(f"{'rpm':>6} {'Pavg kW':>9} {'net kW':>9} {'t_f s':>7} {'max rpm':>8}  status")
        for row in rows:
            print(f"{row['spin_limit_rpm']:6.0f} {row['average_power_W'] / 1e3:9.3f} "
                  f"{row['net_objective_W'] / 1e3:9.3f} {row['cycle_time_s']:7.1f} "
                  f"{row['max_spin_rpm']:8.1f}  {row['status']}")
        print(f"  inf {free_row['average_power_W'] / 1e3:9.3f} "
              f"{free_row['net_objective_W'] / 1e3:9.3f} {free.cycle_time_s:7.1f} "
              f"{free_row['max_spin_rpm']:8.1f}  (no spin limit)")
        reach = (f"from {sat:g} rpm" if sat is not None
                 else "at none of the limits swept")
        print(f"net objective non-decreasing: {monotone}; within 0.5 % of the unlimited "
              f"optimum {reach}")
        if args.plot:
            print(f"  written: {args.plot}")
    return EXIT_OK if monotone else EXIT_FAILED
