"""``magnus-mpc campaign``: a grid of closed-loop runs, resumable, on processes or Dask."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from magnus_mpc.cli.common import check_output, positive_int, write_json_atomic

__all__ = ["PRESETS", "add_parser", "campaign_row_extras", "campaign_stack", "preset_path"]


#: Named grids (``--preset``) and what they fly: shipped grid files
#: ``sim/data/grid_<name>.toml``.
PRESET_HELP: dict[str, str] = {
    "power-curve": "calm wind 4-20 m/s, MPC and baseline, perfect state, 600 s runs, plus "
                   "the optimal cycles",
    "fault-matrix": "every fault case x {mpc, baseline} on turbulent-10 with the UKF, 90 s runs",
    "campaign-200": "MPC + UKF on turbulent-10, 8-16 m/s x turbulence intensity 0.05-0.2 x "
                    "10 seeds, 600 s runs",
}
PRESETS: tuple[str, ...] = tuple(PRESET_HELP)


def preset_path(name: str) -> Path:
    """Path of the shipped grid file of preset ``name``."""
    import sim

    if name not in PRESETS:
        raise ValueError(f"preset {name!r} is not one of {', '.join(PRESETS)}")
    return Path(sim.__file__).parent / "data" / f"grid_{name.replace('-', '_')}.toml"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``campaign``."""
    p = sub.add_parser(
        "campaign",
        help="run a grid of closed-loop simulations (resumable; processes or Dask)",
        description="Expand a grid (controller x estimator x scenario x wind speed x "
        "turbulence intensity x seed x fault), fly every run not yet in OUT/results.csv "
        "and write a summary (and a figure of power against wind speed where the grid sets "
        "wind speeds). Re-running the same command resumes. "
        "Units: s, m/s, W, N.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--grid", metavar="FILE.toml",
                     help="grid file (its keys: see docs/campaign.md)")
    src.add_argument("--preset", choices=sorted(PRESETS),
                     help="a named grid: " + "; ".join(f"{k} ({v})"
                                                       for k, v in PRESET_HELP.items()))
    p.add_argument("--out", metavar="DIR", required=True,
                   help="output folder: spec.json, results.csv, summary.csv, figures")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="local worker processes (default: the number of CPUs)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on a dask.distributed cluster, e.g. tcp://host:8786 (its workers' "
                   "profiler is paused and their event-loop tick slowed while the "
                   "campaign runs; see docs/campaign.md)")
    p.add_argument("--rerun", metavar="RUN_ID", default=None,
                   help="fly one run of the campaign again in this process and print its "
                   "full summary (compared with its row)")
    from magnus_mpc.viz.rerun_log import rerun_mode_arg

    p.add_argument("--viz", type=rerun_mode_arg, default="off", metavar="MODE",
                   help="with --rerun: rerun visualization mode, as simulate's --rerun "
                   "(off, spawn, save:PATH.rrd, serve[:WEB_PORT[:GRPC_PORT]])")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object (the campaign summary) on stdout")
    p.set_defaults(func=_main)


def campaign_stack(controller: str, estimator: str, scenario: Any,
                   settings: Any = None, progress: Any = None) -> Any:
    """The campaign's stack factory: ``build_stack`` with a grid's ``StackSettings``
    (``None``: the defaults), as ``simulate --config`` builds it (picklable, top level)."""
    from magnus_mpc.cli.stack import build_stack

    if settings is None:
        return build_stack(controller, estimator, scenario, progress=progress)
    margin = settings.reference_speed_margin if controller == "mpc" else None
    return build_stack(controller, estimator, scenario, mpc_config=settings.mpc,
                       ukf_config=settings.ukf, envelope=settings.envelope,
                       reference_speed_margin=margin, progress=progress)


def campaign_row_extras(run: Any, stack: Any) -> dict[str, Any]:
    """Extra row values from ``magnus_mpc.cli.simulate`` (picklable, top level)."""
    from magnus_mpc.cli.simulate import run_summary, stack_summary

    s = run_summary(run) | stack_summary(run, stack)
    out: dict[str, Any] = {k: s[k] for k in ("energy_J", "cycle_time_s", "max_rope_length_m",
                                             "max_winch_force_N", "qp_solves")
                           if k in s}
    rmse = s.get("estimation_rmse") or {}
    for k, v in rmse.items():
        out[f"rmse_{k}"] = v
    ms = s.get("mpc_step_ms") or {}
    for k, v in ms.items():
        out[f"mpc_step_ms_{k}"] = v
    if stack.reference is not None:
        out.update(_reference_binding(stack.reference))
    return out


def _reference_binding(cycle: Any) -> dict[str, Any]:
    """How close the reference cycle rides the rope-force and speed-ratio limits."""
    import numpy as np

    from magnus_mpc.model import Model
    from magnus_mpc.params import Limits

    lim = Limits()
    try:
        x, u = np.asarray(cycle.x), np.asarray(cycle.u)
        wind = np.asarray(cycle.wind.velocity(x[:, 1]), float)
        y = Model(cycle.params).outputs(x, u, wind)
        return {"ref_max_F_r_abm_N": float(np.max(y["F_r_abm"])),
                "ref_max_omega": float(np.max(y["Omega"])),
                "ref_max_spin_rad_s": float(np.max(np.abs(u[:, 1]))),
                "ref_F_r_fraction": float(np.max(y["F_r_abm"]) / lim.F_r_max),
                "ref_omega_fraction": float(np.max(y["Omega"]) / lim.omega_max)}
    except Exception:  # an unusual cycle layout: no binding figures, the run still counts
        return {}


def _progress(msg: str) -> None:
    print(f"  {msg}", file=sys.stderr, flush=True)


def _load_spec(args: argparse.Namespace) -> Any:
    from magnus_mpc.cli.stack import CONTROLLERS, ESTIMATORS
    from sim.campaign import CampaignSpec

    if args.grid is not None:
        path = Path(args.grid)
        if not path.is_file():
            raise ValueError(f"--grid: no such file {args.grid!r}")
    else:
        path = preset_path(args.preset)
    spec = CampaignSpec.from_toml(path)
    for field, names, known in (("controllers", spec.controllers, CONTROLLERS),
                                ("estimators", spec.estimators, ESTIMATORS)):
        bad = [n for n in names if n not in known]
        if bad:
            raise ValueError(f"{path}: grid {field}: {', '.join(map(repr, bad))} not one of "
                             f"{', '.join(known)}")
    return spec


def _optimal_cycles(speeds: list[float], path: Path | None = None,
                    progress: Callable[[str], None] | None = None
                    ) -> dict[float, dict[str, float]]:
    """Optimal 4-3 cycle Pavg at the true limits per wind speed (W); failures left out.

    Speeds already in ``path`` (the ``optimal_cycles.json`` of an earlier pass over the
    same campaign folder) are taken from it, not optimized again; each new one is added to
    ``path`` (atomically) as it is found, so an interrupted pass keeps what it had. Each
    optimization is said to ``progress`` (with its wall time, s) as it starts and ends.
    """
    from magnus_mpc.cli.simulate import _clean
    from magnus_mpc.cycle import formulation, optimize
    from magnus_mpc.site import WindProfile

    out: dict[float, dict[str, float]] = {}
    known: dict[str, Any] = {}
    if path is not None and path.is_file():
        try:
            known = json.loads(path.read_text())
        except (OSError, ValueError):
            known = {}
    todo = [v for v in speeds if not (isinstance(known.get(f"{v:g}"), dict)
                                      and "optimal_average_power_W" in known[f"{v:g}"])]
    for v in speeds:
        if v not in todo:
            out[v] = known[f"{v:g}"]
            continue
        if progress is not None:
            progress(f"optimal cycle at {v:g} m/s ({todo.index(v) + 1}/{len(todo)}) ...")
        tic = time.perf_counter()
        try:
            c = optimize(formulation(4, 3, wind=WindProfile(speed_m_s=v)))
        except Exception as exc:  # a failed optimization is reported, not fatal
            _progress(f"optimal cycle at {v:g} m/s failed: {exc}")
            continue
        out[v] = {"optimal_average_power_W": float(c.average_power_W),
                  **_reference_binding(c)}
        if progress is not None:
            progress(f"optimal cycle at {v:g} m/s: {c.average_power_W / 1e3:.2f} kW, "
                     f"{time.perf_counter() - tic:.1f} s")
        if path is not None:
            write_json_atomic(path, _clean(known | {f"{k:g}": r for k, r in out.items()}))
    return out


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.cli import CliError
    from magnus_mpc.cli.simulate import _clean
    from sim import campaign as cp

    spec = _load_spec(args)
    out = Path(args.out)
    check_output("--out", args.out, folder=True)  # its probe file: /proc refuses too
    if args.rerun is not None:
        from magnus_mpc.viz.rerun_log import parse_rerun_mode

        check_output("--viz", parse_rerun_mode(args.viz).path)
        return _rerun(args, spec, out)
    if args.viz != "off":
        raise ValueError("--viz needs --rerun RUN_ID")
    import os

    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    prog = None if args.json else _progress
    for line in spec.left_out():  # on stderr with --json too: the results lack them
        _progress(line)
    if prog:
        prog(f"campaign {spec.name}: {spec.n_runs} runs -> {out}")
    res = cp.run_campaign(spec, out, campaign_stack, workers=workers,
                          scheduler=args.scheduler, row_extras=campaign_row_extras,
                          progress=_progress)
    summ = cp.summarize(res.rows)
    cp.write_summary(out / cp.SUMMARY_FILE, res.rows)
    comparison = cp.compare_settings(res.rows)
    if comparison:
        cp._write_table(out / cp.COMPARISON_FILE, comparison)
    figures: list[str] = []
    optimal: dict[float, dict[str, float]] = {}
    optimal_s = None  # wall time of the optimal cycles (power curve), s
    if args.preset == "power-curve" or spec.name == "power-curve":
        tic = time.perf_counter()
        optimal = _optimal_cycles(sorted(set(spec.wind_speeds_m_s or ())),
                                  out / "optimal_cycles.json", prog)
        optimal_s = time.perf_counter() - tic
        write_json_atomic(out / "optimal_cycles.json",
                          _clean({f"{k:g}": v for k, v in optimal.items()}))
        _write_power_curve(out, res.rows, optimal)
        figures.append(str(out / "power_curve.csv"))
    if not args.no_figures:
        f = cp.plot_power_vs_wind(res.rows, out / "power_vs_wind.png",
                                  {k: v["optimal_average_power_W"] for k, v in optimal.items()})
        if f is not None:
            figures.append(str(f))
    errors = sum(r["status"] == "error" for r in res.rows)
    summary = {"name": res.spec.name, "entropy": res.spec.entropy, "runs": spec.n_runs,
               "finished": len(res.rows), "ran": res.ran, "skipped": res.skipped,
               "errors": errors,
               "terminated": sum(r["status"] == "terminated" for r in res.rows),
               "hard_violation_runs": sum(map(cp._hard, res.rows)),
               "wall_s": res.wall_s,
               "runs_per_min": 60.0 * res.ran / res.wall_s if res.wall_s > 0 else None,
               "results": str(out / cp.RESULTS_FILE), "summary": str(out / cp.SUMMARY_FILE),
               "figures": figures, "groups": summ}
    if optimal_s is not None:
        summary["optimal_cycles_wall_s"] = optimal_s
    if comparison:
        summary["comparison"] = str(out / cp.COMPARISON_FILE)
        summary["settings_comparison"] = comparison
    write_json_atomic(out / "campaign.json", _clean(summary))
    if args.json:
        json.dump(_clean(summary), sys.stdout, default=str)
        sys.stdout.write("\n")
    else:
        print(f"campaign {res.spec.name}: {len(res.rows)}/{spec.n_runs} runs finished "
              f"({res.ran} now, {res.skipped} before), {errors} errors, "
              f"{summary['hard_violation_runs']} with a hard-limit violation, "
              f"{res.wall_s:.1f} s" + ("" if optimal_s is None else
                                       f", then the optimal cycles {optimal_s:.1f} s"))
        several = len({s["settings"] for s in summ}) > 1
        run_mean = _run_mean_power(res.rows, res.spec.duration_s)
        for s in summ:
            power = _power_text(s, run_mean.get(cp.group_key(s), math.nan))
            print(f"  {s['controller']:>15} + {s['estimator']:<5} "
                  + (f"[{s['settings']}] " if several else "") + f"{s['scenario']:<14} "
                  f"v={_g(s['wind_speed_m_s']):<3} ti={_g(s['turbulence_intensity']):<4} "
                  f"{s['fault']:<18} n={s['runs']} {power} errors={s['errors']} "
                  f"hard={s['hard_violation_runs']} band={s['band_violation_runs']}"
                  + ("" if s["fault"] == "none" else f" added={s['added_violation_runs']}")
                  + f" recover={_g(s['recover_s_max'])} s"
                  + (f" ({s['unrecovered_runs']} not)" if s["unrecovered_runs"] else ""))
        for c in comparison:
            d, ci = c["power_diff_mean_W"], c["power_diff_ci95_W"]
            head = (f"  [{c['settings']}] vs [{c['base_settings']}] {c['controller']} + "
                    f"{c['estimator']} {c['scenario']} v={_g(c['wind_speed_m_s'])} "
                    f"ti={_g(c['turbulence_intensity'])} {c['fault']}: ")
            if not c["pairs"]:
                print(head + c["note"])
                continue
            verdict = ("the same runs" if d == 0.0 and c["power_diff_std_W"] == 0.0 else
                       "not told apart by these seeds" if not math.isfinite(ci) or abs(d) <= ci
                       else ("more" if d > 0 else "less") + " power")
            ci_text = (f"95 % CI +-{_g(ci / 1e3)} kW (+-{_g(100 * c['power_diff_ci95_rel'])} "
                       "%)" if math.isfinite(ci) else "no 95 % CI (it needs two pairs)")
            print(head + f"{d / 1e3:+.2f} kW ({100 * c['power_diff_rel']:+.2f} %), {ci_text} "
                  f"over {c['pairs']} seeds, better on {c['wins']}: "
                  f"{verdict}; hard-limit runs {c['hard_violation_runs']} "
                  f"(base {c['base_hard_violation_runs']}); mean worst excess: rope force "
                  f"{_g(c['rope_force_abm_max_excess_mean'] / 1e3)} kN (base "
                  f"{_g(c['base_rope_force_abm_max_excess_mean'] / 1e3)}), drum reel-out "
                  f"{_g(c['rope_speed_max_excess_mean'])} m/s (base "
                  f"{_g(c['base_rope_speed_max_excess_mean'])})"
                  + (f"; {c['note']}" if c["note"] else ""))
        if comparison:
            print(f"  written: {out / cp.COMPARISON_FILE}")
        for f in figures:
            print(f"  written: {f}")
    if errors:
        raise CliError(f"{errors} run(s) raised an exception (see the error column of "
                       f"{out / cp.RESULTS_FILE})")
    return 0


def _rerun(args: argparse.Namespace, spec: Any, out: Path) -> int:
    """Fly one run again in this process; print its full summary and its stored row."""
    from dataclasses import replace

    from magnus_mpc.cli.simulate import _clean, _json_default, run_summary, stack_summary
    from magnus_mpc.viz.rerun_log import rerun_logger_from_arg
    from sim import campaign as cp
    from sim.closed_loop import run as fly

    sp = out / cp.SPEC_FILE
    if spec.entropy is None:
        if not sp.exists():
            raise ValueError(f"--rerun: {sp} does not exist (the grid has no entropy and the "
                             "campaign has not been run in this folder)")
        spec = replace(spec, entropy=json.loads(sp.read_text()).get("entropy"))
    runs = {r.run_id: r for r in spec.runs()}
    rs = runs.get(args.rerun)
    if rs is None:
        hint = ""
        if sp.exists():
            old = cp.CampaignSpec.from_dict(json.loads(sp.read_text()))
            if old != spec:
                hint = (f"; the grid differs from the campaign in {out} "
                        f"({cp.spec_difference(old, spec)})")
        raise ValueError(f"--rerun: no run {args.rerun!r} in this grid ({len(runs)} runs, "
                         f"ids like {next(iter(runs))!r}){hint}")
    stored = {r["run_id"]: r for r in cp.load_results(out)}.get(rs.run_id)
    sc = cp.scenario_for(rs)
    st = rs.stack_settings()
    stack = campaign_stack(rs.controller, rs.estimator, sc, st,
                           progress=None if args.json else _progress)
    logger = rerun_logger_from_arg(args.viz)
    r = fly(stack.controller, scenario=sc, estimator=stack.estimator, seed=rs.seed,
            x0=stack.x0, logger=logger,
            meta={"controller": rs.controller, "estimator": rs.estimator, "run_id": rs.run_id})
    s = _clean(run_summary(r) | stack_summary(r, stack))
    s["coordinates"] = _clean(rs.coordinates())
    if stored is not None:
        p0 = stored["average_power_W"]
        p1 = r.metrics.average_power_W
        same = (math.isnan(p0) and math.isnan(p1)) if isinstance(p0, float) and \
            math.isnan(p0) else p0 == p1
        s["stored_average_power_W"] = None if isinstance(p0, float) and math.isnan(p0) else p0
        s["reproduces_stored_row"] = bool(same)
    if args.json:
        json.dump(s, sys.stdout, allow_nan=False, default=_json_default)
        sys.stdout.write("\n")
    else:
        from magnus_mpc.cli.simulate import summary_table

        print(f"rerun {rs.run_id}: {rs.controller} + {rs.estimator}"
              + ("" if st is None else f" [{rs.settings}]")
              + f", {rs.scenario}, fault {rs.fault}, seed #{rs.seed_index} ({rs.seed})")
        print(summary_table(s))
        if "reproduces_stored_row" in s:
            print(f"  reproduces the stored row: {s['reproduces_stored_row']}")
    if logger is not None:
        logger.keep_alive()
    return 1 if r.terminated_early else 0


def _run_mean_power(rows: list[dict[str, Any]], duration_s: float) -> dict[tuple, float]:
    """Per grid point, the mean over its runs of the energy over the run's time, W (the
    row's ``x_energy_J``; the runs that have one), by ``sim.campaign.group_key``."""
    from sim.campaign import group_key

    got: dict[tuple, list[float]] = {}
    for r in rows:
        e = r.get("x_energy_J")
        if isinstance(e, (int, float)) and math.isfinite(e) and duration_s > 0:
            got.setdefault(group_key(r), []).append(float(e) / duration_s)
    return {k: sum(v) / len(v) for k, v in got.items()}


def _power_text(s: dict[str, Any], energy_per_time_W: float) -> str:
    """A summary row's power for the table: the mean over its runs with a whole cycle (how
    many, where not all), with its spread; without any, the runs' energy over their time
    (``energy_per_time_W``, W) where known."""
    p = s["power_mean_W"]
    if math.isfinite(p) or not math.isfinite(energy_per_time_W):
        few = s["power_runs"] < s["runs"]
        return (f"P={_g(p / 1e3)} kW ("
                + (f"{s['power_runs']} with a whole cycle; " if few and s["power_runs"] else "")
                + ("one run, no sd" if s["power_runs"] == 1
                   else f"sd {_g(s['power_std_W'] / 1e3)}") + ")")
    return f"P=- kW (no whole cycle; energy/time {_g(energy_per_time_W / 1e3)} kW)"


def _g(v: Any) -> str:
    return "-" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.3g}"


def _write_power_curve(out: Path, rows: list[dict[str, Any]],
                       optimal: dict[float, dict[str, float]]) -> None:
    """power_curve.csv: per wind speed, optimal / reference / closed-loop Pavg and binding."""
    from sim import campaign as cp

    table: dict[float, dict[str, Any]] = {}
    for r in rows:
        v = r["wind_speed_m_s"]
        if not isinstance(v, float) or not math.isfinite(v):
            continue
        d = table.setdefault(v, {"wind_speed_m_s": v})
        d[f"{r['controller']}_average_power_W"] = r["average_power_W"]
        d[f"{r['controller']}_hard_violations"] = r["hard_violations"]
        if r["controller"] == "mpc":
            for k in ("reference_average_power_W", "x_ref_F_r_fraction",
                      "x_ref_omega_fraction", "x_ref_max_spin_rad_s"):
                if k in r:
                    d[k.removeprefix("x_")] = r[k]
    for v, o in optimal.items():
        d = table.setdefault(v, {"wind_speed_m_s": v})
        d["optimal_average_power_W"] = o["optimal_average_power_W"]
        for k in ("ref_F_r_fraction", "ref_omega_fraction", "ref_max_spin_rad_s"):
            if k in o:
                d[f"optimal_{k.removeprefix('ref_')}"] = o[k]
    cp._write_table(out / "power_curve.csv", [table[v] for v in sorted(table)])
