"""Fault matrix: every fault case of ``sim.campaign.FAULT_CASES`` x {mpc, baseline}, with UKF.

The campaign is the shipped grid ``sim/data/grid_fault_matrix.toml`` (90 s runs on
turbulent-10, fault onset at 36 s), the same table ``magnus-mpc campaign --preset
fault-matrix`` writes. Each row is three tests:

- ``no_crash``: no exception, no terminal plant event;
- ``hard_limits``: every hard limit held within ``TURBULENT_BAND`` over the whole run, the
  band the closed-loop issue sets for turbulent-10, the matrix's wind;
- ``fault_adds_no_violation``: the fault does not raise any hard limit's worst excess above
  that of the no-fault twin (same seed, same wind realization) by more than
  ``HARD_LIMIT_TOLERANCES`` (0.1 m/s of drum speed, 1 kN of rope force): the wind's share
  cancels in the twin, so what a fault adds is judged tight.

Rows that fail are marked ``xfail(strict=True)`` with the measured figures in the reason. On
main every MPC row holds the band but the two the fault itself forces past a limit (winch
force cap, rope snag: each shown forced by a controller that knows the fault, below), and
every baseline row fails it already without a fault. Within the tight tolerances instead,
every row fails: the no-fault gust takes the MPC's drum 0.46 m/s past 4 m/s. A row that
starts passing turns its strict xfail into a failure, so the marks must be removed as the
controllers improve.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from magnus_mpc.cli.campaign import preset_path
from magnus_mpc.cli.stack import build_stack
from sim.campaign import (
    FAULT_CASES,
    HARD_LIMIT_TOLERANCES,
    TURBULENT_BAND,
    CampaignSpec,
    added_violations,
    band_violations,
    run_campaign,
    summarize,
)

CONTROLLERS = ("mpc", "baseline")
SPEC = CampaignSpec.from_toml(preset_path("fault-matrix"))

# measured on main (worst excess over the limit; "nominal" = the no-fault run). The MPC's
# nominal run passes the drum-speed limit by 0.46 m/s and the rope strength by 0.84 kN, in
# one gust from 9 to 11 m/s in 2.5 s with the force at its cap (the rope's elastic mode
# swings the drum about a mean near 4.2 m/s): inside the band, past the tight tolerances.
# Not the spin drive alone: with its limit at 10 / 20 rad/s^2 instead of 5 the drum still
# passes by 0.33 / 0.42 m/s; the drum damper trades the two limits (drum_damping 0 / 4500 /
# 9000 / 15000 N s/m: 1.03 / 0.46 / 0.33 / 0.31 m/s at 0.54 / 0.84 / 1.50 / 3.21 kN;
# docs/campaign.md)
_NOMINAL_BASE = "nominal baseline run already exceeds rope force by 3.3 kN, drum speed by 1.2 m/s"
HARD_FAILS = {
    **{("baseline", f): _NOMINAL_BASE for f in FAULT_CASES},
    ("mpc", "winch.force_cap"): "forced: drum 11.5 m/s past v_r_max (a controller that knows "
                                "the fault: 11.3; test_the_winch_force_cap_forces_the_drum_"
                                "overspeed)",
    ("mpc", "rope.snag"): "forced: the 5 kN step lands on a rope at 49.3 kN, 4.2 kN past the "
                          "strength before any winch can answer (test_the_rope_snag_s_step_"
                          "is_forced_but_not_its_length)",
}
ADDED_FAILS = {
    ("mpc", "winch.force_cap"): "MPC: drum speed 11.5 m/s past v_r_max within 0.3 s of the "
                                "onset (the motor drops from 47 to 20 kN under full tension; "
                                "nothing is left to brake the drum; forced, see "
                                "test_the_winch_force_cap_forces_the_drum_overspeed)",
    ("mpc", "rope.snag"): "MPC: rope force excess 4.2 kN vs 0.84 kN without the fault: the "
                          "5 kN pull, unseen by the load cell, lands on a rope at 49.3 kN "
                          "and stays 51-53.5 kN for the snag's 5 s (the UKF reads the "
                          "ABM's deceleration as a 1.4 m/s lull)",
    ("baseline", "load_cell.bias"): "baseline: reel-in 1.5 m/s past v_r_min (twin: within; "
                                    "0.17 m/s before the UKF's load-cell offset check)",
    ("baseline", "winch.force_cap"): "baseline: drum speed 2.2 m/s past v_r_max (twin 1.2)",
    ("baseline", "spin_drive.failure"): "baseline: reel-in 1.5 m/s past v_r_min (twin: within)",
    ("baseline", "overspeed"): "baseline: rope force excess 6.2 kN (twin 3.3 kN), drum speed "
                               "1.7 m/s past v_r_max, in the ramp to 26 m/s before the "
                               "envelope's 25 m/s cut-out trips",
}


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], dict]:
    out = tmp_path_factory.mktemp("fault_matrix")
    res = run_campaign(SPEC, out, build_stack, workers=2)
    return {(r["controller"], r["fault"]): r for r in res.rows}


def _rows(marks: dict[tuple[str, str], str], with_none: bool = True) -> list:
    return [pytest.param(c, f, id=f"{c}-{f}",
                         marks=[pytest.mark.xfail(strict=True, reason=marks[(c, f)])]
                         if (c, f) in marks else [])
            for c in CONTROLLERS for f in FAULT_CASES if with_none or f != "none"]


def test_the_matrix_covers_every_fault_kind() -> None:
    from sim.faults import FAULT_KINDS

    kinds = {k for ks in FAULT_KINDS.values() for k in ks}
    covered = {name.split(".")[1] for name in FAULT_CASES if "." in name}
    assert kinds == covered
    assert set(SPEC.faults) == set(FAULT_CASES) and set(SPEC.controllers) == set(CONTROLLERS)
    assert 60.0 <= SPEC.duration_s <= 120.0


@pytest.mark.parametrize("controller, fault", _rows({}))
def test_no_crash(matrix: dict, controller: str, fault: str) -> None:
    r = matrix[(controller, fault)]
    assert r["status"] == "ok", (r["status"], r["error"], r["events"])
    assert r["terminated_early"] is False
    assert math.isfinite(r["sim_wall_s"]) and r["min_altitude_m"] > 0.0


def test_the_band_is_the_turbulent_wind_s_and_wider_than_the_tight_tolerances() -> None:
    """The matrix flies turbulent-10, the wind the band is set for, and the band tolerates
    at least what the tight tolerances do, limit by limit."""
    assert SPEC.scenarios == ("turbulent-10",)
    assert set(TURBULENT_BAND) == set(HARD_LIMIT_TOLERANCES)
    assert all(TURBULENT_BAND[k] >= HARD_LIMIT_TOLERANCES[k] for k in TURBULENT_BAND)


@pytest.mark.parametrize("controller, fault", _rows(HARD_FAILS))
def test_hard_limits(matrix: dict, controller: str, fault: str) -> None:
    r = matrix[(controller, fault)]
    over = {k: r[f"{k}_excess"] for k, tol in TURBULENT_BAND.items()
            if r[f"{k}_excess"] > tol}
    assert not over, over
    assert band_violations(r) == over


def test_the_nominal_mpc_run_passes_the_tight_drum_tolerance_in_the_gust(matrix: dict) -> None:
    """Inside the band, not inside the tight tolerance: the no-fault gust takes the drum
    0.46 m/s past 4 m/s (0.1 m/s tolerated tight, 0.5 in the band), so the row's
    ``hard_violations`` names the drum speed; the summary counts it in ``hard=`` and not in
    ``band=``."""
    r = matrix[("mpc", "none")]
    ex = r["rope_speed_max_excess"]
    assert HARD_LIMIT_TOLERANCES["rope_speed_max"] < ex <= TURBULENT_BAND["rope_speed_max"]
    assert "rope_speed_max" in r["hard_violations"].split(";")
    g = next(g for g in summarize([r]) if g["controller"] == "mpc")
    assert g["hard_violation_runs"] == 1 and g["band_violation_runs"] == 0


def _worse_than_twin(r: dict, twin: dict) -> dict[str, tuple[float, float]]:
    """Hard limits whose worst excess in ``r`` passes the twin's by more than the
    tolerance: ``{limit: (excess, twin's excess)}``."""
    return {k: (r[f"{k}_excess"], twin[f"{k}_excess"])
            for k, tol in HARD_LIMIT_TOLERANCES.items()
            if r[f"{k}_excess"] > twin[f"{k}_excess"] + tol}


@pytest.mark.parametrize("controller, fault", _rows(ADDED_FAILS, with_none=False))
def test_fault_adds_no_violation(matrix: dict, controller: str, fault: str) -> None:
    worse = _worse_than_twin(matrix[(controller, fault)], matrix[(controller, "none")])
    assert not worse, worse


#: MPC rows that do not come back onto the no-fault twin's path (``recovery_time``); the
#: load-cell-bias row did not before the UKF's load-cell offset check
#: (``UKFConfig.load_cell_offset_N``): reading 2 kN high, read as the pull on the ABM, the
#: load cell put the wind estimate up to 2.4 m/s high, the MPC shed its spin and reeled
#: out at 1.0-1.6 m/s (twin 3.0-4.2), and 14 s after the bias had ended it still reeled
#: in at -1.2 to -3.5 m/s (twin -5.3 to -5.6)
UNRECOVERED: dict[tuple[str, str], str] = {
    ("mpc", "spin_drive.failure"): "resumes its cycle about 19 s behind the twin (the dead "
                                   "drive's 10 s and the spin-up: at 88 s 66 s into the "
                                   "cycle against the twin's 86 s), within the band; the "
                                   "twin's path at up to 10 s is not met before the run "
                                   "ends (before MPCConfig.linearize_spin_gap it dived to "
                                   "126 m on a negative spin and met it)",
}
# the overspeed row is left out: its wind stays past the cut-out, so the run stays in the
# envelope's safe reel-in and there is no end of the disturbance to recover from


@pytest.mark.parametrize("controller, fault", [
    p for p in _rows(UNRECOVERED, with_none=False)
    if p.values[0] == "mpc" and p.values[1] != "overspeed"])
def test_the_mpc_comes_back_onto_its_twin_s_path(matrix: dict, controller: str,
                                                 fault: str) -> None:
    """After the disturbance the run flies its no-fault twin's cycle again, within 2 m and
    0.5 m/s of the twin's path and at most 10 s ahead of or behind it, before the last
    judged sample (measured: 0-16 s after the disturbance's end)."""
    r = matrix[(controller, fault)]
    assert math.isfinite(r["recover_s"]), r["recover_s"]


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_wind_past_the_cut_out_sends_each_controller_to_its_safe_reel_in(
        matrix: dict, controller: str) -> None:
    """The overspeed row's wind ramps from 10 to 26 m/s over 36-56 s and stays there; the
    envelope supervisor's 25 m/s cut-out is passed at about 55 s. Each controller hands
    over once to the safe reel-in and stays there to the end (measured: MPC from 60.7 s,
    29.3 s safe; baseline 24.9 s safe), and its no-fault twin never trips."""
    r, twin = matrix[(controller, "overspeed")], matrix[(controller, "none")]
    assert r["envelope_trips"] == 1 and r["safe_time_s"] >= 20.0, (
        r["envelope_trips"], r["safe_time_s"])
    assert twin["envelope_trips"] == 0 and twin["safe_time_s"] == 0.0


def test_the_summary_counts_the_violations_each_fault_added(matrix: dict) -> None:
    """The campaign summary's ``added_violation_runs`` (what the CLI prints as ``added=``)
    flags exactly the rows this module's own twin comparison finds worse than their twin:
    MPC force cap and rope snag, and four baseline rows (``ADDED_FAILS``)."""
    groups = {(g["controller"], g["fault"]): g for g in summarize(list(matrix.values()))}
    flagged = set()
    for (c, f), g in groups.items():
        if f == "none":
            continue
        worse = _worse_than_twin(matrix[(c, f)], matrix[(c, "none")])
        assert g["added_violation_runs"] == int(bool(worse)), (c, f, worse)
        assert set(added_violations(matrix[(c, f)], matrix[(c, "none")])) == set(worse)
        if worse:
            flagged.add((c, f))
    assert flagged == set(ADDED_FAILS)


def test_mpc_holds_the_rope_length_when_the_winch_cannot_deliver(matrix: dict) -> None:
    """The MPC's winch watch (``MPCConfig.winch_shortfall_N``) sees the load cell trail the
    command under the 20 kN force cap, and the rope-length stop (``MPCConfig.stop_check_s``)
    sheds the spin in time to stop the ABM before 800 m with the 20 kN the winch has. The
    rope overran 800 m by 67.7 m without the watch (before the refined spin cut) and by
    26.2 m with the watch alone; the stop holds it (measured 0.0 m)."""
    r, twin = matrix[("mpc", "winch.force_cap")], matrix[("mpc", "none")]
    assert r["rope_length_max_excess"] <= HARD_LIMIT_TOLERANCES["rope_length_max"]
    assert twin["rope_length_max_excess"] == 0.0


def test_the_watched_winch_cap_does_not_ratchet_down_while_the_stop_brakes() -> None:
    """Under the 20 kN cap the stop brakes the ABM near 800 m; the decelerating drum takes
    tension from the rope, so the load cell reads less than the winch delivers. The watch
    waits out ``winch_shortfall_s`` and is frozen while the stop acts: its cap stays above
    13 kN after the onset's transient (measured 13.6 kN), where reading the load cell at
    once took it down to 0.5 kN."""
    from sim.campaign import execute_run

    rs = next(r for r in SPEC.runs() if r.controller == "mpc" and r.fault == "winch.force_cap")
    row, run = execute_run(rs, build_stack, return_run=True)
    c = run.control
    t, cap = c["t"], c["F_winch_available"]
    assert (c["rope_stop"] > 0).any()  # the stop acted in this row
    assert np.isfinite(cap[(t > 37.0) & (t < 56.0)]).all()  # watched through the fault
    assert np.nanmin(cap[t > 40.0]) > 10_000.0
    assert row["rope_length_max_excess"] <= HARD_LIMIT_TOLERANCES["rope_length_max"]


def test_without_the_rope_length_stop_the_force_capped_winch_lets_the_rope_overrun() -> None:
    """The same row with the stop off (``stop_check_s = 0``): the rope overruns 800 m by
    tens of metres (27.8 m measured), as before the stop. Shows the stop is what holds
    the length in the row above."""
    import functools

    from magnus_mpc.control.mpc import MPCConfig
    from sim.campaign import execute_run

    rs = next(r for r in SPEC.runs() if r.controller == "mpc" and r.fault == "winch.force_cap")
    row = execute_run(rs, functools.partial(build_stack,
                                            mpc_config=MPCConfig(stop_check_s=0.0)))
    assert row["status"] == "ok"
    assert row["rope_length_max_excess"] > 10.0


def test_a_lower_spin_reading_gain_rides_out_tachometer_noise() -> None:
    """With ``MPCConfig.spin_reading_gain = 0.5`` (the reading blended with the drive
    model's spin) the ``tachometer.noise`` row adds no violation to its no-fault twin, as
    with the default 1.0 since the refined spin cut (reel-in 0.014 m/s past, twin within;
    before it 0.145 against 0.011)."""
    import functools

    from magnus_mpc.control.mpc import MPCConfig
    from sim.campaign import execute_run

    factory = functools.partial(build_stack, mpc_config=MPCConfig(spin_reading_gain=0.5))
    rows = {rs.fault: execute_run(rs, factory) for rs in SPEC.runs()
            if rs.controller == "mpc" and rs.fault in ("none", "tachometer.noise")}
    r, twin = rows["tachometer.noise"], rows["none"]
    assert r["status"] == twin["status"] == "ok"
    worse = _worse_than_twin(r, twin)
    assert not worse, worse


class _Knowing:
    """The stack's controller with its command replaced by ``law(command)`` from the
    fault's onset to its end: a controller that knows the fault the moment it strikes."""

    def __init__(self, inner, t0: float, t1: float, law) -> None:
        self.inner, self.t0, self.t1, self.law = inner, t0, t1, law
        self.dt = inner.dt

    def reset(self) -> None:
        self.inner.reset()

    def step(self, t: float, estimate):
        c = self.inner.step(t, estimate)
        return self.law(c) if self.t0 <= t < self.t1 else c


def _fly_knowing(fault: str, law):
    from sim.campaign import fault_case, scenario_for
    from sim.closed_loop import run

    rs = next(r for r in SPEC.runs() if r.controller == "mpc" and r.fault == fault)
    sc = scenario_for(rs)
    stack = build_stack("mpc", "ukf", sc)
    _, _, t0, t1 = fault_case(fault, rs.duration_s)
    r = run(_Knowing(stack.controller, t0, t1, law), scenario=sc, estimator=stack.estimator,
            seed=rs.seed, x0=stack.x0)
    return r, t0, t1


def test_the_winch_force_cap_forces_the_drum_overspeed(matrix: dict) -> None:
    """At the onset the elastic rope holds 47.8 kN on a 400 kg drum whose motor drops to
    20 kN: the drum runs away within 0.3 s whatever the controller does. Knowing the fault
    from its onset (the brake at the cap, the spin commanded to zero) the drum still passes
    v_r_max by 11.3 m/s; the MPC's 11.5 m/s is within 5 % of that. The rope length is not
    forced: that controller stays at 736.5 m, and the MPC, with its rope-length stop, within
    800 m (it passed 800 m by 26.2 m before the stop)."""
    from magnus_mpc.control.base import Command
    from magnus_mpc.params import Limits

    r, t0, t1 = _fly_knowing("winch.force_cap", lambda c: Command(20_000.0, 0.0, "knowing"))
    lim = Limits()
    during = (r.t >= t0) & (r.t <= t1)
    forced = float(r.outputs["v_d"][during].max()) - lim.v_r_max
    assert forced > 10.0
    assert matrix[("mpc", "winch.force_cap")]["rope_speed_max_excess"] <= 1.05 * forced
    assert float(r.outputs["l_r"].max()) < lim.l_r_max


def test_the_rope_snag_s_step_is_forced_but_not_its_length() -> None:
    """The snag's 5 kN lands on the ABM side at once, on a rope at 49.3 kN: 4.2 kN past the
    strength before any winch can answer. Knowing it (the winch 5 kN lower while it pulls)
    the force is back under the strength within 0.3 s. (Measured, not asserted here: the
    MPC, which reads the ABM's deceleration as a lull, stayed past it for 5.6 s.)"""
    from magnus_mpc.control.base import Command
    from magnus_mpc.params import Limits

    r, t0, t1 = _fly_knowing("rope.snag",
                             lambda c: Command(max(c.F_rw - 5000.0, 0.0), c.w_cyl, "knowing"))
    F_max = Limits().F_r_max
    F = r.outputs["F_r_abm"]
    during = (r.t >= t0) & (r.t <= t1 + 2.0)
    assert float(F[during].max()) - F_max > HARD_LIMIT_TOLERANCES["rope_force_abm_max"] + 2000.0
    past = r.t[during][F[during] > F_max]
    assert past.size and past.max() - t0 < 0.3


def _spin_drive_row(**mpc: float):
    """The MPC's spin-drive-failure row (UKF, or the added-mass UKF with ``added_mass``)
    with ``MPCConfig`` overrides, and its run."""
    import functools

    from magnus_mpc.control.mpc import MPCConfig
    from magnus_mpc.estimation.ukf import UKFConfig
    from sim.campaign import execute_run

    am = bool(mpc.pop("added_mass", False))
    rs = next(r for r in SPEC.runs() if r.controller == "mpc" and r.fault == "spin_drive.failure")
    return execute_run(rs, functools.partial(build_stack, mpc_config=MPCConfig(**mpc),
                                             ukf_config=UKFConfig(added_mass=am)),
                       return_run=True)


def test_after_the_dead_spin_drive_the_mpc_spins_back_up_instead_of_diving() -> None:
    """The drive is dead over 36-46 s and the spin runs down to zero, 28 rad/s below the
    reference's. Linearized at the reference's spin, the QP asked for a negative spin once
    the drive was back and the ABM dived on it; linearized along its plan while the gap
    lasts (``MPCConfig.linearize_spin_gap``) it spins back up and holds its altitude.
    Measured after 46 s: spin >= -1.21 rad/s and altitude >= 445 m along the plan, against
    -16.1 rad/s and 126 m without the switch."""
    (_, run), (_, off) = _spin_drive_row(), _spin_drive_row(linearize_spin_gap=math.inf)
    on_a, off_a = run.t > 46.0, off.t > 46.0  # the drive is back
    assert run.outputs["w_cyl"][on_a].min() > -3.0 and run.x[on_a, 1].min() > 400.0
    assert off.outputs["w_cyl"][off_a].min() < -10.0 and off.x[off_a, 1].min() < 200.0
    # the switch opens in the fault and closes once the spin is back near the reference's
    # (measured: 37.4-51.3 s)
    t, along = run.control["t"], run.control["along_plan"] > 0
    assert along.any() and not (off.control["along_plan"] > 0).any()
    assert 36.0 < t[along].min() < 46.0 and t[along].max() < 60.0


def test_the_guard_sheds_the_negative_spin_of_the_dive() -> None:
    """Without the switch (and with the added-mass UKF, where the dive ran fastest) the MPC
    still dives on a negative spin after the dead drive, reeling out at 5-7 m/s; the guard
    sheds that spin like a positive one and holds the row inside the band (it shed only
    a positive spin before: 3.07 m/s past 4 m/s and 7.21 kN past the strength; measured
    0.43 m/s and 0.71 kN, the spin down to -18.8 rad/s and the ABM to 87 m)."""
    row, run = _spin_drive_row(linearize_spin_gap=math.inf, added_mass=True)
    after = run.t > 46.0
    assert run.outputs["w_cyl"][after].min() < -10.0  # the premise: a negative spin
    assert row["rope_speed_max_excess"] <= TURBULENT_BAND["rope_speed_max"]
    assert row["rope_force_abm_max_excess"] <= TURBULENT_BAND["rope_force_abm_max"]
