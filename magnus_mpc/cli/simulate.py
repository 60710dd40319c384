"""``magnus-mpc simulate``: fly a controller in a closed-loop simulation."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from magnus_mpc.cli.common import (
    check_figure,
    check_flag,
    check_output,
    closed_on_error,
    non_negative_int,
    number,
    positive_float,
    write_json_atomic,
)

__all__ = ["add_parser", "run_summary", "summary_table"]

from magnus_mpc.cli.stack import CONTROLLERS, ESTIMATORS


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``simulate``."""
    p = sub.add_parser(
        "simulate",
        help="run a closed-loop simulation and print its figures",
        description="Fly a controller in closed loop and report cycle-average power, limits "
        "and timing. Units: s, m/s, W, N.",
    )
    p.add_argument("--controller", choices=CONTROLLERS, default="baseline",
                   help="mpc (LTV-MPC tracking the optimal cycle), baseline (the study's "
                   "heuristic rule) or baseline-nospin (that rule without descent spin); "
                   "default baseline")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="ukf (state and wind from the sensors; needs --scenario) or truth "
                   "(perfect state); default ukf with --scenario, else truth")
    p.add_argument("--cycle", metavar="FILE",
                   help="reference cycle (.npz from 'magnus-mpc optimize --out') for the MPC; "
                   "default: the tracking reference for the scenario's mean wind, optimized "
                   "once and cached")
    p.add_argument("--reference-family", action="store_true",
                   help="also give the MPC tracking references for 0.8-1.2 x the mean wind, "
                   "switched at cycle wraps on the estimated mean wind (not with --cycle)")
    p.add_argument("--reference-speed-margin", type=number, default=None, metavar="M",
                   help="optimize the tracking reference M m/s inside the rope-speed limits "
                   "(default 0.1; 0.4 held every turbulent-10 limit at ~3 %% less power; "
                   "not with --cycle)")
    p.add_argument("--no-envelope", action="store_true",
                   help="fly the bare controller, without the operating-envelope supervisor "
                   "(safe reel-in beyond the cut-out wind)")
    p.add_argument("--config", metavar="FILE.toml",
                   help="controller and estimator settings: tables [mpc], [ukf], "
                        "[envelope] and [reference]")
    p.add_argument("--plant", choices=("scenario", "model"), default="scenario",
                   help="with --scenario: the scenario's truth plant, or the bare model "
                   "(every plant effect off); default scenario")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated time in s (default 600, or the scenario's)")
    p.add_argument("--wind-speed", type=positive_float, default=None, metavar="V",
                   help="uniform horizontal wind speed in m/s, in (0, 60] (default 10, "
                   "the study's); the MPC's reference is optimized for it; past the "
                   "envelope's 25 m/s cut-out the supervisor takes over and reels in (see "
                   "--no-envelope; started in the air at 45 m/s its lowest point is 34 m, "
                   "at 50 m/s the drag alone passes the rope's strength and the machine is "
                   "blown to the ground); not with --scenario")
    p.add_argument("--scenario", metavar="NAME|PATH", default=None,
                   help="fly a world scenario: a built-in name (see 'magnus-mpc scenarios') "
                   "or a scenario TOML file; full truth plant, wind field, sensors, faults")
    p.add_argument("--seed", type=non_negative_int, default=None, metavar="N",
                   help="seed of the scenario's random processes, >= 0 (default: the "
                   "scenario's)")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of the table")
    p.add_argument("--out", metavar="PATH", help="also write the JSON summary to PATH")
    p.add_argument("--plot", metavar="PATH", help="write a run summary figure (PNG/PDF/SVG)")
    from magnus_mpc.viz.rerun_log import add_rerun_argument

    add_rerun_argument(p)
    p.set_defaults(func=_main)


def run_summary(run: Any) -> dict[str, Any]:
    """The JSON summary of a ``sim.closed_loop.Run`` (stable key names, SI units).

    ``band_violations``: the limits passed by more than ``sim.campaign.TURBULENT_BAND``'s
    tolerance, ``{limit: worst excess}`` (``{}``: within the band).
    """
    from sim.campaign import band_violations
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
        "band_violations": band_violations(run),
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
    avg = _fmt(s["average_power_W"], "kW", 1e3)
    if avg == "n/a" and not s.get("cycles") and s.get("duration_s") is not None:
        avg = f"n/a (no whole cycle in {s['duration_s']:g} s)"
    rows = [
        ("average power (whole cycles)", avg),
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
    if s.get("config"):  # the settings file and the keys it set
        given = "; ".join(f"[{t}] " + ", ".join(f"{k} = {v!r}" for k, v in keys.items())
                          for t, keys in s["config"]["tables"].items()
                          if isinstance(keys, dict) and keys)
        rows.append(("settings file", f"{s['config']['file']}" + (f": {given}" if given
                                                                   else " (no keys)")))
    if s.get("reference_average_power_W") is not None:
        ratio = s.get("power_ratio_to_reference")
        rows.append(("reference cycle power", _fmt(s["reference_average_power_W"], "kW", 1e3)))
        rows.append(("ratio to reference", "n/a" if ratio is None else f"{ratio:.3f}"))
        if s.get("nominal_reference_average_power_W") is not None:
            r0 = s.get("power_ratio_to_nominal_reference")
            rows.append(("default reference's power (ratio)",
                         _fmt(s["nominal_reference_average_power_W"], "kW", 1e3)
                         + ("" if r0 is None else f" ({r0:.3f})")))
        ms = s.get("mpc_step_ms") or {}
        if ms:
            rows.append(("MPC solve (median / p99 / max)",
                         f"{ms['median']:.2f} / {ms['p99']:.2f} / {ms['max']:.2f} ms"))
        fb = s.get("fallbacks", {})
        unusable = fb.get("estimate_rejected") or 0
        rows.append(("QP solves / fallbacks", f"{s.get('qp_solves', 0)} / shifted "
                     f"{fb.get('shifted', 0)}, baseline {fb.get('baseline', 0)}" + (
                         f"; unusable estimate on {unusable} control steps" if unusable
                         else "")))
        stop = s.get("rope_stop_s") or {}
        if stop.get("ceiling") or stop.get("brake"):
            rows.append(("rope-length stop", f"speed ceiling {stop['ceiling']:.2f} s, "
                         f"brake {stop['brake']:.2f} s"))
    if s.get("envelope_trips"):
        rows.append(("envelope supervisor", f"{s['envelope_trips']} trip(s) past the "
                     f"operating envelope, safe reel-in for "
                     f"{_fmt(s.get('safe_time_s'), 's', digits=1)}"))
    if s.get("ukf_step_ms"):
        u = s["ukf_step_ms"]
        rows.append(("UKF step (median / p99)", f"{u['median']:.3f} / {u['p99']:.3f} ms"))
    if s.get("estimation_rmse"):
        e = s["estimation_rmse"]
        rows.append(("estimation RMSE", f"position {e['position_m']:.2f} m, velocity "
                     f"{e['velocity_m_s']:.2f} m/s, wind {e['wind_m_s']:.2f} m/s"))
    if s.get("nis_in_band_fraction") is not None:
        rows.append(("NIS inside 95 % band", f"{100 * s['nis_in_band_fraction']:.1f} %"))
    broken = {k: v for k, v in s["violations"].items() if v["seconds_beyond"] > 0}
    if broken:
        from sim.metrics import LIMIT_UNITS

        def in_units(k: str, v: float, spec: str = ".4g") -> str:
            """Limit ``k``'s value ``v`` with its unit, forces in kN as in the rows above."""
            unit = LIMIT_UNITS.get(k, "")
            return f"{v / 1e3:{spec}} kN" if unit == "N" else f"{v:{spec}} {unit}".strip()

        for k, v in broken.items():
            rows.append((f"LIMIT {k}", f"{v['seconds_beyond']:.2f} s beyond, worst "
                                       f"{in_units(k, v['worst_excess'])} past "
                                       f"{in_units(k, v['limit'], 'g')}"))
        if "band_violations" in s:  # the turbulent band: the limits plus a tolerance
            from sim.campaign import TURBULENT_BAND

            past = s["band_violations"]
            rows.append(("turbulent band", "held (no limit exceeded by more than its "
                         "tolerance)" if not past else "EXCEEDED: " + ", ".join(
                             f"{k} {in_units(k, a)} past (tolerance "
                             f"{in_units(k, TURBULENT_BAND[k])})" for k, a in past.items())))
    else:
        rows.append(("limits", "all held at the plant rate"))
    # the first events, and always the one that ended the run
    events = s["events"]
    shown = events[:5] + [e for e in events[5:] if e.get("terminal")]
    for e in shown:
        rows.append((f"event at {e['t']:.2f} s", f"{e['kind']}: {e['detail']}"))
    if len(events) > len(shown):
        rows.append(("more events", f"{len(events) - len(shown)} (all of them in --json)"))
    if s.get("terminated_early"):
        end = next((e for e in events if e.get("terminal")), None)
        rows.append(("TERMINATED EARLY", f"at {s['duration_s']:.2f} s" + (
            f" by {end['kind']}" if end else "")))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


def _percentiles_ms(values: Any) -> dict[str, float] | None:
    import numpy as np

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "max": float(np.max(v))}


def stack_summary(run: Any, stack: Any) -> dict[str, Any]:
    """Controller- and estimator-specific figures of a run (added to ``run_summary``)."""
    import numpy as np

    out: dict[str, Any] = {}
    ctrl, est = stack.controller, stack.estimator
    if stack.reference is not None:
        ref = float(stack.reference.average_power_W)
        p = run.metrics.average_power_W
        out["reference_average_power_W"] = ref
        out["power_ratio_to_reference"] = p / ref if math.isfinite(p) else None
        nominal = getattr(stack, "nominal_reference", None)
        if nominal is not None:  # a reference with another rope-speed margin: judge by both
            ref0 = float(nominal.average_power_W)
            out["nominal_reference_average_power_W"] = ref0
            out["power_ratio_to_nominal_reference"] = p / ref0 if math.isfinite(p) else None
        out["mpc_step_ms"] = _percentiles_ms(run.control.get("solve_ms", []))
        out["fallbacks"] = {"shifted": ctrl.counts["shifted"],
                            "baseline": ctrl.counts["baseline"],
                            "estimate_rejected": ctrl.counts.get("estimate_rejected", 0)}
        out["qp_status_counts"] = dict(ctrl.status_counts)
        out["qp_solves"] = ctrl.counts["solves"]
        out["reference_switches"] = ctrl.counts.get("reference_switches", 0)
        stop = np.asarray(run.control.get("rope_stop", []), dtype=float)
        if stop.size:  # the winch loop's rope-length stop (MPCConfig.stop_check_s)
            dt = (float(np.median(np.diff(run.control["t"]))) if stop.size > 1
                  else float(getattr(ctrl, "dt", 0.0)))
            out["rope_stop_s"] = {"ceiling": float(np.sum(stop == 1.0) * dt),
                                  "brake": float(np.sum(stop == 2.0) * dt)}
    if hasattr(ctrl, "trips"):  # the envelope supervisor
        out["envelope_trips"] = ctrl.trips
        out["safe_time_s"] = ctrl.safe_time_s
    out["controller_step_ms"] = _percentiles_ms(np.asarray(run.control["step_s"]) * 1e3)
    if est is not None:
        from scipy.stats import chi2

        out["ukf_step_ms"] = _percentiles_ms(np.asarray(run.control["estimator_step_s"]) * 1e3)
        n_sub = max(1, round((run.control["t"][1] - run.control["t"][0])
                             / (run.t[1] - run.t[0]))) if len(run.control["t"]) > 1 else 1
        idx = np.minimum(np.arange(len(run.control["t"])) * n_sub, len(run.t) - 1)
        xe, we = run.control["x_est"], run.control["wind_est"]
        warm = run.control["t"] >= 10.0  # after the filter's first 10 s
        if warm.any():
            dp = np.linalg.norm(xe[warm, :2] - run.x[idx[warm], :2], axis=1)
            dv = np.linalg.norm(xe[warm, 2:] - run.x[idx[warm], 2:], axis=1)
            dw = np.linalg.norm(we[warm] - run.wind[idx[warm]], axis=1)
            out["estimation_rmse"] = {"position_m": float(np.sqrt(np.mean(dp**2))),
                                      "velocity_m_s": float(np.sqrt(np.mean(dv**2))),
                                      "wind_m_s": float(np.sqrt(np.mean(dw**2)))}
        recs = [r for r in getattr(est, "history", ()) if np.isfinite(r.nis)
                and r.status in ("accepted", "rejected")]
        if recs:
            band = {d: (chi2.ppf(0.025, d), chi2.ppf(0.975, d))  # once per dimension
                    for d in {r.dof for r in recs}}
            inside = [band[r.dof][0] <= r.nis <= band[r.dof][1] for r in recs]
            out["nis_in_band_fraction"] = float(np.mean(inside))
        out["estimator_counts"] = _clean(json.loads(json.dumps(getattr(est, "counts", {}),
                                                           default=int)))
    return out


def _describe_wind(w: Any) -> str:
    """A wind profile in words: speed (m/s), where it is not uniform its law and reference
    height, and a slope (deg) where there is one."""
    text = f"{w.speed_m_s:g} m/s"
    if w.kind != "uniform":
        text += f" at {w.z_ref_m:g} m ({w.kind} law)"
    return text + (f", slope {w.slope_deg:g} deg" if w.slope_deg else "")


def _cycle_notes(cycle: Any, world: Any, where: str) -> list[str]:
    """What a ``--cycle`` file was not made for: another wind than ``world`` (the run's
    mean ``WindProfile``, described as ``where``), limits looser than those the
    controller holds (``Limits()``) or none of their back-off, a failed open-loop replay
    check, an unaccepted solve. Said, not refused: flying a cycle in another wind is a
    legitimate test, but its ratio to the reference is then to a cycle for other
    conditions. Refused (``ValueError``): a cycle reaching past the controller's rope
    length, which it cannot fly toward at all."""
    import numpy as np

    from magnus_mpc.params import Limits

    held, made = Limits(), cycle.limits
    reach = float(np.max(np.hypot(cycle.x[:, 0], cycle.x[:, 1])))
    if reach > held.l_r_max:
        raise ValueError(f"the cycle reaches {reach:.0f} m of rope, past the controller's "
                         f"limit l_r_max = {held.l_r_max:g} m (formulation "
                         f"{cycle.formulation_name}, optimized under l_r_max = "
                         f"{made.l_r_max:g} m): the MPC cannot track it")
    notes = []
    cw = cycle.wind
    if cw != world:
        notes.append(f"it was optimized for {_describe_wind(cw)}, {where} is "
                     f"{_describe_wind(world)}: power_ratio_to_reference compares with a "
                     "cycle made for another wind")
    looser = [(k, getattr(made, k), h) for k, h in held.to_dict().items()
              if (getattr(made, k) < h if k.endswith("_min") else getattr(made, k) > h)]
    if looser:
        notes.append(f"it was optimized (formulation {cycle.formulation_name}) under limits "
                     "looser than the controller holds: " + ", ".join(
                         f"{k} {m:g} against {h:g}" for k, m, h in looser)
                     + " (SI units); the controller holds its own, so it cannot track it "
                     "where the cycle goes past them")
    elif made.v_r_max >= held.v_r_max and made.F_r_max >= held.F_r_max:
        notes.append("it rides the limits themselves (no back-off): the reference the MPC "
                     "makes for itself is optimized inside them (ReferenceBackoff: 0.1 m/s of "
                     "rope speed, 500 N of rope force, ...) to hold them between samples "
                     "and in gusts")
    replay = cycle.metadata.get("replay")
    if isinstance(replay, dict) and replay.get("passed") is False:
        notes.append("it failed the optimizer's open-loop replay check (replayed power "
                     f"{100 * float(replay.get('replay_power_error_rel', math.nan)):.1f} % "
                     "off)")
    if not cycle.accepted:
        notes.append(f"the optimizer did not accept it (status "
                     f"{cycle.solver.get('status', '?')}: a best-effort iterate, not an "
                     "optimum)")
    return notes


def _dropped_site_sizing(ukf_cfg: Any, scenario: Any, written: Any) -> str:
    """What a given ``[ukf]`` table (its keys as ``written``) leaves out of the site's
    sizing of the wind model (``site_ukf_config``: used without a table, not with one):
    the sized fields the table does not set, so the run takes the plain defaults for
    them; ``""`` where there are none or the site sizes nothing."""
    from magnus_mpc.cli.stack import site_ukf_config
    from magnus_mpc.estimation.ukf import UKFConfig

    site, plain = site_ukf_config(scenario), UKFConfig()
    moved = [k for k in ("wind_std_m_s", "anemometer_std_m_s")
             if getattr(site, k) != getattr(plain, k) and k not in written]
    if not moved:
        return ""
    vals = ", ".join(f"{k} = {getattr(site, k):.4g} m/s" for k in moved)
    return (f"[ukf] is used as written, without scenario {scenario.name}'s sizing of the "
            f"wind model to its turbulence ({vals} without a table; this run, from the "
            "defaults: " + ", ".join(f"{getattr(ukf_cfg, k):.4g}" for k in moved)
            + " m/s); write those values in [ukf] to keep the sizing")


def _load_configs(path: str | None) -> tuple[Any, Any, Any, float | None, dict | None]:
    """``--config``'s MPC, UKF and envelope settings, its reference speed margin (m/s) and
    its tables as written (read once: the summary echoes what the run was given)."""
    from magnus_mpc.cli.stack import DEFAULT_ENVELOPE

    if path is None:
        return None, None, DEFAULT_ENVELOPE, None, None
    from magnus_mpc.params import load_toml_section
    from magnus_mpc.settings import StackSettings

    doc = load_toml_section(Path(path))
    s = StackSettings.from_dict(doc, str(path))
    return s.mpc, s.ukf, s.envelope, s.reference_speed_margin, doc


def _progress(msg: str) -> None:
    print(f"  {msg}", file=sys.stderr, flush=True)


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.cli.progress import ProgressLogger, TeeLogger
    from magnus_mpc.cli.stack import build_stack
    from magnus_mpc.viz.rerun_log import parse_rerun_mode, rerun_logger_from_arg
    from sim.closed_loop import run

    if args.duration is not None:
        check_flag("--duration", args.duration, 0.0, 1e7, lo_open=True, unit="s")
    for flag, path in (("--out", args.out), ("--rerun", parse_rerun_mode(args.rerun).path)):
        check_output(flag, path)  # before the run, not after it
    check_figure("--plot", args.plot)
    mpc_cfg, ukf_cfg, env_cfg, margin, config_doc = _load_configs(args.config)
    speed_margin = args.reference_speed_margin
    if margin is not None:
        if speed_margin is not None and speed_margin != margin:
            raise ValueError(f"--reference-speed-margin = {speed_margin:g} and "
                             f"--config {args.config}'s [reference] speed_margin = {margin:g} "
                             "disagree: give one")
        if args.controller == "mpc" and args.cycle is None:
            speed_margin = margin
    if args.no_envelope:
        env_cfg = None
    cycle = None
    if args.cycle is not None:
        from magnus_mpc.cycle import Cycle
        from magnus_mpc.params import SystemParams

        cycle = Cycle.load(args.cycle, expected_params=SystemParams())
    sc = None
    if args.scenario is not None:
        from sim.scenarios import load_scenario

        if args.wind_speed is not None:
            raise ValueError("--wind-speed cannot be combined with --scenario (the scenario "
                             "defines the wind)")
        sc = load_scenario(args.scenario)
        if args.duration is not None:
            sc = sc.with_(duration_s=args.duration)
        if args.plant == "model":
            from sim.truth import TruthConfig

            sc = sc.with_(plant=TruthConfig.model_only())
        estimator = args.estimator or "ukf"
    else:
        if args.seed is not None:
            raise ValueError("--seed needs --scenario (the study's world has no randomness)")
        if args.plant != "scenario":
            raise ValueError("--plant needs --scenario")
        estimator = args.estimator or "truth"
        if estimator == "ukf":
            raise ValueError("--estimator ukf needs --scenario (the sensors are part of the "
                             "world)")
    by = f"by --controller {args.controller} --estimator {estimator}"
    unused = [(f"[{k}]", why) for k, given, why in (
        ("mpc", mpc_cfg is not None and args.controller != "mpc", by),
        ("ukf", ukf_cfg is not None and estimator != "ukf", by),
        ("reference", margin is not None and args.controller != "mpc", by),
        ("reference", margin is not None and args.controller == "mpc"
         and args.cycle is not None, "with --cycle (the cycle is the reference)"),
        ("envelope", args.no_envelope and "envelope" in (config_doc or {}),
         "with --no-envelope")) if given]
    if unused:  # said, not refused: one settings file serves several runs
        whys = dict.fromkeys(w for _, w in unused)
        print(f"note: --config {args.config}: " + "; ".join(
            " and ".join(k for k, w in unused if w == why) + f" not used {why}"
            for why in whys), file=sys.stderr)
    if ukf_cfg is not None and estimator == "ukf" and sc is not None:
        note = _dropped_site_sizing(ukf_cfg, sc, (config_doc or {}).get("ukf", {}))
        if note:
            print(f"note: --config {args.config}: {note}", file=sys.stderr)
    if cycle is not None and args.controller == "mpc":
        from magnus_mpc.site import WindProfile

        world = sc.wind.profile if sc is not None else WindProfile(
            **({} if args.wind_speed is None else {"speed_m_s": args.wind_speed}))
        try:
            notes = _cycle_notes(cycle, world, f"scenario {sc.name}'s mean wind"
                                 if sc is not None else "the run's wind")
        except ValueError as exc:
            raise ValueError(f"--cycle {args.cycle}: {exc}") from None
        for note in notes:
            print(f"note: --cycle {args.cycle}: {note}", file=sys.stderr)
    if cycle is not None and args.controller != "mpc":
        raise ValueError("--cycle needs --controller mpc (the heuristic rules track no "
                         "cycle)")
    if args.reference_family and (args.controller != "mpc" or cycle is not None):
        raise ValueError("--reference-family needs --controller mpc and no --cycle")
    if speed_margin is not None:
        from magnus_mpc.control.reference_cache import V_R_MARGIN_MAX_M_S

        m = speed_margin
        if not (0.0 <= m <= V_R_MARGIN_MAX_M_S):  # NaN fails too
            raise ValueError(f"--reference-speed-margin = {m} is outside the allowed range "
                             f"[0, {V_R_MARGIN_MAX_M_S:g}] m/s")
        if args.controller != "mpc" or cycle is not None:
            raise ValueError("--reference-speed-margin needs --controller mpc and no --cycle")
    wind = None
    if sc is None and args.wind_speed is not None:  # the reference is made for this wind
        from magnus_mpc.site import WindProfile

        check_flag("--wind-speed", args.wind_speed, 0.0, 60.0, lo_open=True, unit="m/s")
        wind = WindProfile(speed_m_s=args.wind_speed)
    from magnus_mpc.cli import CliError
    from magnus_mpc.cycle import CycleOptimizationError

    try:
        stack = build_stack(args.controller, estimator, sc, cycle=cycle, mpc_config=mpc_cfg,
                            reference_family=args.reference_family, envelope=env_cfg,
                            reference_speed_margin=speed_margin,
                            ukf_config=ukf_cfg, progress=None if args.json else _progress,
                            wind=wind)
    except CycleOptimizationError as exc:  # a status the user can act on, not a traceback
        site = (f"scenario {sc.name}" if sc is not None
                else f"{wind.speed_m_s if wind is not None else 10.0:g} m/s")
        raise CliError(f"the MPC's tracking reference for {site} could not be optimized "
                       f"({exc}); give a cycle with --cycle") from None
    if sc is not None:
        logger = rerun_logger_from_arg(args.rerun)
        with closed_on_error(logger):
            r = run(stack.controller, scenario=sc, seed=args.seed,
                    logger=TeeLogger(logger, ProgressLogger(sc.duration_s)),
                    estimator=stack.estimator, x0=stack.x0,
                    meta={"controller": args.controller, "estimator": estimator})
        label = f"scenario {sc.name} (seed {r.meta['seed']}), {r.duration_s:g} s"
    else:
        duration = 600.0 if args.duration is None else args.duration
        wind_speed = 10.0 if args.wind_speed is None else args.wind_speed
        logger = rerun_logger_from_arg(args.rerun, wind=(wind_speed, 0.0))
        with closed_on_error(logger):
            r = run(stack.controller, duration_s=duration, wind=(wind_speed, 0.0),
                    x0=stack.x0, logger=TeeLogger(logger, ProgressLogger(duration)),
                    meta={"controller": args.controller, "estimator": estimator,
                          "wind_speed_m_s": wind_speed})
        label = f"{duration:g} s, wind {wind_speed:g} m/s uniform"
    summary = _clean(run_summary(r) | stack_summary(r, stack))
    if config_doc is not None:  # what the run was told, as written (its tables and keys)
        summary["config"] = {"file": str(args.config), "tables": config_doc}
    if args.out:
        write_json_atomic(args.out, summary)
    if args.plot:
        from magnus_mpc.viz.run_plot import plot_run

        plot_run(r, args.plot, reference=getattr(stack, "reference", None))
    if args.json:
        json.dump(summary, sys.stdout, allow_nan=False, default=_json_default)
        sys.stdout.write("\n")
    else:
        print(f"closed loop: {args.controller} + {estimator}, {label}")
        print(summary_table(summary))
        if args.plot:
            print(f"  figure written to {args.plot}")
    if logger is not None:
        logger.keep_alive()  # serve: keeps the web viewer up until Ctrl+C
    return 1 if r.terminated_early else 0


def _clean(v: Any) -> Any:
    """JSON-safe copy: NaN and inf become None."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(w) for k, w in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(w) for w in v]
    return v


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)
