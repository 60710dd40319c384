"""The operating-envelope supervisor: safe reel-in beyond the cut-out, a clean hand-back."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from magnus_mpc.cli.stack import build_stack
from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.control.supervisor import EnvelopeConfig, EnvelopeSupervisor
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.model import Model
from magnus_mpc.params import Limits
from sim.closed_loop import run
from sim.scenarios import get_scenario
from sim.wind import WindEvent


def _supervised(**env) -> EnvelopeSupervisor:
    model, lim = Model(), Limits()
    return EnvelopeSupervisor(BaselineController(model, lim), model, lim,
                              EnvelopeConfig(window_s=0.02, **env))


def _est(t: float, wind: float, x=(500.0, 300.0, 0.0, 0.0)) -> Estimate:
    return Estimate(t, np.asarray(x, float), np.array([wind, 0.0]))


def test_bad_envelope_settings_name_the_field() -> None:
    with pytest.raises(ValueError, match=r"resume_m_s.*30"):
        EnvelopeConfig(resume_m_s=30.0)
    with pytest.raises(ValueError, match=r"cut_out_m_s"):
        EnvelopeConfig(cut_out_m_s=-1.0)
    model, lim = Model(), Limits()
    with pytest.raises(ValueError, match=r"v_reel_in = -8.*-6"):
        EnvelopeSupervisor(BaselineController(model, lim), model, lim,
                           EnvelopeConfig(v_reel_in=-8.0))
    with pytest.raises(ValueError, match=r"l_resume_m = 900.*800"):
        EnvelopeSupervisor(BaselineController(model, lim), model, lim,
                           EnvelopeConfig(l_resume_m=900.0))
    # a resume length below the parking length is allowed (turbulent-18's reference
    # reaches down to 382 m): the hand-back comes right after the calm hold
    short = EnvelopeSupervisor(BaselineController(model, lim), model, lim,
                               EnvelopeConfig(l_resume_m=382.0))
    assert short.l_resume_m == 382.0
    with pytest.raises(ValueError, match=r"l_park_m = 850.*800"):
        EnvelopeSupervisor(BaselineController(model, lim), model, lim,
                           EnvelopeConfig(l_park_m=850.0))
    with pytest.raises(ValueError, match=r"omega_return = 7.5.*7"):
        EnvelopeConfig(omega_return=7.5)


def test_state_machine_hold_retrip_and_altitude_hold() -> None:
    """Synthetic estimates (window 0.02 s: the mean is the last sample)."""
    sup = _supervised(cut_out_m_s=20.0, resume_m_s=15.0, resume_hold_s=0.0, l_park_m=300.0,
                      l_resume_m=700.0)
    assert sup.step(0.0, _est(0.0, 10.0)).mode == "reel-out"  # the baseline flies
    cmd = sup.step(0.02, _est(0.02, 30.0))
    assert cmd.mode == "safe-reel-in" and sup.trips == 1 and np.isfinite(cmd.F_rw)
    # a non-finite estimate holds the last command and leaves the law's state alone
    held = sup.step(0.04, Estimate(0.04, np.full(4, np.nan), np.array([30.0, 0.0])))
    assert held.mode == "safe-hold" and (held.F_rw, held.w_cyl) == (cmd.F_rw, cmd.w_cyl)
    again = sup.step(0.06, _est(0.06, 30.0))
    assert again.mode == "safe-reel-in" and np.isfinite(again.F_rw) and np.isfinite(again.w_cyl)
    # near the altitude limit: held, not latched
    low = (500.0, Limits().z_min + 5.0, 0.0, 0.0)
    assert sup.step(0.08, _est(0.08, 30.0, low)).mode == "safe-park"
    assert sup.step(0.10, _est(0.10, 30.0)).mode == "safe-reel-in"
    # calm: the return starts; wind past the cut-out again: a new reel-in, a new trip
    assert sup.step(0.12, _est(0.12, 10.0)).mode == "safe-return"
    assert sup.step(0.14, _est(0.14, 30.0)).mode == "safe-reel-in" and sup.trips == 2
    # at the parking length: latched
    assert sup.step(0.16, _est(0.16, 30.0, (250.0, 150.0, 0.0, 0.0))).mode == "safe-park"
    assert sup.step(0.18, _est(0.18, 30.0)).mode == "safe-park"
    sup.reset()
    assert (sup.trips, sup.safe_time_s, sup.safe) == (0, 0.0, False)


def test_inside_the_envelope_the_supervisor_changes_nothing() -> None:
    """On turbulent-10 (UKF, full plant) the supervised MPC flies bit for bit as the bare one."""
    sc = get_scenario("turbulent-10").with_(duration_s=20.0)
    runs = {}
    for name, env in (("supervised", EnvelopeConfig()), ("bare", None)):
        st = build_stack("mpc", "ukf", sc, envelope=env)
        runs[name] = (run(st.controller, scenario=sc, estimator=st.estimator, x0=st.x0), st)
    (a, sa), (b, _) = runs["supervised"], runs["bare"]
    assert sa.controller.trips == 0 and sa.controller.safe_time_s == 0.0
    assert np.array_equal(a.u, b.u) and np.array_equal(a.x, b.x)


@pytest.fixture(scope="module")
def storm() -> dict:
    """Calm 10 m/s, a ramp to 26 m/s (past the 25 m/s cut-out) from 5 to 25 s, back to
    10 m/s from 150 to 170 s; MPC, perfect state, full plant, 480 s."""
    base = get_scenario("calm")
    sc = base.with_(duration_s=480.0, wind=replace(base.wind, events=(
        WindEvent("ramp", 5.0, 20.0, 16.0), WindEvent("ramp", 150.0, 20.0, -16.0))))
    st = build_stack("mpc", "truth", sc)
    l_resume = st.controller.l_resume_m
    r = run(st.controller, scenario=sc, x0=st.x0)
    modes = np.array(r.modes)
    tc = np.asarray(r.control["t"])
    safe = np.char.startswith(modes.astype(str), "safe")
    first, last = int(np.argmax(safe)), len(safe) - 1 - int(np.argmax(safe[::-1]))
    return {"r": r, "st": st, "l_resume": l_resume, "modes": modes, "tc": tc,
            "kp": np.rint(tc / 0.01).astype(int),  # plant samples at the control instants
            "safe": safe, "first": first, "last": last,
            "t_trip": tc[first], "t_back": tc[last + 1]}


def test_storm_reel_in_park_and_hand_back(storm: dict) -> None:
    """MPC -> safe reel-in at -3 m/s -> park at 400 m -> after 60 s below 20 m/s, return
    to the reference's shortest rope -> MPC. Measured: trip at 31.8 s (the drum at
    +2.5 m/s, reeling out: reversing it took the rope force to 43.1 kN for a moment),
    steady reel-in -3.12 to -2.91 m/s at <= 30.4 kN, park at 399.0-400.0 m, hand-back
    at 322.0 s, then 80.1 kW mean from 60 s after the hand-back to the end (the
    reference: 89.6 kW)."""
    r, st, modes, tc, kp = (storm[k] for k in ("r", "st", "modes", "tc", "kp"))
    sup = st.controller
    safe, first, last = storm["safe"], storm["first"], storm["last"]
    t_trip, t_back = storm["t_trip"], storm["t_back"]
    o = r.outputs
    assert storm["l_resume"] == pytest.approx(598.0, abs=1.0)  # the reference's shortest rope
    assert sup.trips == 1
    assert np.all(safe[first:last + 1])  # one safe episode
    seq = [m for i, m in enumerate(modes[first:last + 2]) if i == 0 or m != modes[first + i - 1]]
    assert seq == ["safe-reel-in", "safe-park", "safe-return", "mpc"]
    assert 25.0 < t_trip < 45.0  # the 5 s running mean passes 25 m/s after the ramp's end
    # reel-in: the drum's speed holds the command once the flight spin is shed; the rope
    # force stays well below its limit from 3 s after the trip on (reel-in, park, return)
    # and below 90 % of it through the drum's reversal at the trip
    reel = (modes == "safe-reel-in") & (tc > t_trip + 3.0) & (o["l_r"][kp] > 410.0)
    assert np.all(np.abs(o["v_d"][kp[reel]] + 3.0) < 0.25)
    steady = safe & (tc > t_trip + 3.0)
    assert np.max(o["F_r_abm"][kp[steady]]) < 0.75 * Limits().F_r_max
    assert np.max(o["F_r_abm"][kp[safe]]) < 0.9 * Limits().F_r_max
    park = modes == "safe-park"
    assert np.all(np.abs(o["l_r"][kp[park]] - 400.0) < 3.0)
    assert np.min(r.x[kp[safe], 1]) > Limits().z_min + 100.0
    # 60 s below 20 m/s (from ~168 s) then the return's ~95 s at 2 m/s
    assert 250.0 < t_back < 360.0
    # from the trip to the end every limit within the fault matrix's tolerances (the
    # reel-in speed after the hand-back: the test below)
    after = r.t >= t_trip
    vd, F = o["v_d"][: len(r.t)][after], o["F_r_abm"][: len(r.t)][after]
    assert vd.max() <= 4.1 and F.max() <= 50.5e3
    assert np.max(o["l_r"][: len(r.t)][after]) <= 802.0
    assert vd[r.t[after] <= t_back].min() >= -6.1
    # and the MPC is back on its cycle: reel-out power near the reference's
    P = o["P"][: len(r.t)]
    p_after = float(np.mean(P[r.t >= t_back + 60.0]))
    assert p_after > 0.8 * st.reference.average_power_W


def test_after_the_hand_back_the_mpc_holds_the_reel_in_speed(storm: dict) -> None:
    """Measured: the drum down to -5.97 m/s after the hand-back. The spin the safe law left
    is far from the reference's, so the MPC's first solves are linearized along its plan
    (``MPCConfig.linearize_spin_gap``); linearized at the reference's spin the reel-in
    overran -6 m/s by 0.110 m/s for 0.06 s at 379.5 s, the ABM running in at up to
    -6.81 m/s with the rope force down to 3.9 kN."""
    r, t_back = storm["r"], storm["t_back"]
    vd = r.outputs["v_d"][: len(r.t)][r.t > t_back]
    assert vd.min() >= -6.1


def test_cli_envelope_table(tmp_path) -> None:
    """``--config`` takes an ``[envelope]`` table: a 5 m/s cut-out trips in the calm 10 m/s
    wind within the first seconds; a misspelt key is a one-line error naming it."""
    import json
    import subprocess
    import sys

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "magnus_mpc", *args],
                              capture_output=True, text=True, timeout=300)

    good = tmp_path / "env.toml"
    good.write_text("[envelope]\ncut_out_m_s = 5.0\nresume_m_s = 4.0\n")
    p = cli("simulate", "--controller", "baseline", "--scenario", "calm", "--estimator",
            "truth", "--duration", "20", "--config", str(good), "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["envelope_trips"] == 1 and 15.0 < s["safe_time_s"] <= 20.0
    p = cli("simulate", "--controller", "baseline", "--scenario", "calm", "--estimator",
            "truth", "--duration", "20", "--config", str(good), "--no-envelope", "--json")
    assert p.returncode == 0, p.stderr
    assert "envelope_trips" not in json.loads(p.stdout.strip().splitlines()[-1])
    bad = tmp_path / "bad.toml"
    bad.write_text("[envelope]\ncut_out = 5.0\n")
    p = cli("simulate", "--controller", "baseline", "--scenario", "calm", "--duration", "5",
            "--config", str(bad))
    assert p.returncode != 0
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and ("EnvelopeConfig: unknown key(s) cut_out (did you mean "
                              "cut_out_m_s?);" in err[0]), err


def test_every_builtin_scenario_builds_a_supervised_mpc_stack() -> None:
    """The resume point comes from each scenario's reference (turbulent-18's reaches down to
    382 m, below the 400 m park: that once failed validation); each stack must build."""
    from sim.scenarios import BUILTIN

    for name in BUILTIN:
        st = build_stack("mpc", "ukf", get_scenario(name))
        xs = np.asarray(st.reference.x)
        assert st.controller.l_resume_m == pytest.approx(np.hypot(xs[:, 0], xs[:, 1]).min())


def test_a_cut_out_below_the_default_resume_speed_says_to_lower_that_too() -> None:
    """``cut_out_m_s = 10`` alone fails on ``resume_m_s``'s default (20 m/s): the error says
    that the user did not set it and should lower it too."""
    from magnus_mpc.control.supervisor import EnvelopeConfig

    with pytest.raises(ValueError, match=r"resume_m_s = 20\.0 .* cut_out_m_s = 10 m/s; "
                                         r"resume_m_s is at its default, set it below"):
        EnvelopeConfig(cut_out_m_s=10.0)
    with pytest.raises(ValueError) as e:
        EnvelopeConfig(cut_out_m_s=10.0, resume_m_s=12.0)
    assert "default" not in str(e.value)


@pytest.mark.parametrize("storm_force_fraction", [EnvelopeConfig().storm_force_fraction, 0.6])
def test_in_a_40_m_s_storm_the_safe_law_keeps_lift_instead_of_sinking(storm_force_fraction):
    """Calm 10 m/s ramped to 40 m/s over 5-25 s; MPC, true state, full plant, 300 s.
    The cylinder's drag alone takes most of the 60 % force bound there: with the bound
    held at 60 % as the rope sinks (``storm_force_fraction = force_fraction``) the spin is
    cut to zero and the ABM is blown down to the ground (measured: contact at ~70 s). The
    default bound rises toward 90 % below 30 deg of elevation: lowest point 139.9 m,
    the rope force within its strength."""
    base = get_scenario("calm")
    sc = base.with_(duration_s=300.0, wind=replace(base.wind, events=(
        WindEvent("ramp", 5.0, 20.0, 30.0),)))
    env = EnvelopeConfig(storm_force_fraction=storm_force_fraction)
    st = build_stack("mpc", "truth", sc, envelope=env)
    r = run(st.controller, scenario=sc, x0=st.x0)
    safe = np.char.startswith(np.array(r.modes).astype(str), "safe")
    assert st.controller.trips == 1 and safe[-1]
    kinds = [e.kind for e in r.events]
    if storm_force_fraction == 0.6:
        assert "ground_contact" in kinds  # the premise: without the lift it sinks
        return
    assert "ground_contact" not in kinds and r.metrics.min_altitude_m > 100.0
    t_trip = float(np.asarray(r.control["t"])[int(np.argmax(safe))])
    after = r.t >= t_trip + 5.0
    assert r.outputs["F_r_abm"][: len(r.t)][after].max() <= Limits().F_r_max
    elev = np.degrees(np.arctan2(r.x[after, 1], r.x[after, 0]))
    assert elev.min() < EnvelopeConfig().storm_elevation_deg  # the bound did rise


def test_after_the_hand_back_the_first_solve_does_not_start_from_the_stale_iterate():
    """The storm of ``storm`` along the prediction: on the hand-back OSQP's own iterate was
    still the last answer from before the trip, 290 s earlier, and the first solve from it
    came back outside the input bounds, so the baseline law flew the first step.
    ``MPCController.restart`` now zeroes it: the MPC flies from the hand-back on."""
    base = get_scenario("calm")
    sc = base.with_(duration_s=340.0, wind=replace(base.wind, events=(
        WindEvent("ramp", 5.0, 20.0, 16.0), WindEvent("ramp", 150.0, 20.0, -16.0))))
    st = build_stack("mpc", "truth", sc, mpc_config=MPCConfig(linearize_along="prediction"))
    r = run(st.controller, scenario=sc, x0=st.x0)
    modes = [str(m) for m in r.modes]
    back = max(i for i, m in enumerate(modes) if m.startswith("safe")) + 1
    assert back < len(modes) and modes[back] == "mpc"
    assert st.controller.inner.counts["baseline"] == 0
