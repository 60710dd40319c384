"""The command line: JSON contract, one-line errors, exit codes."""

import json
import subprocess
import sys

import numpy as np
import pytest

from magnus_mpc.cli import main


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "magnus_mpc", *args], capture_output=True,
                          text=True, timeout=300)


def test_simulate_json_is_one_object_with_the_stable_keys():
    p = _cli("simulate", "--controller", "baseline", "--duration", "560", "--json")
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    s = json.loads(lines[0])
    for key in ("average_power_W", "cycles", "cycle_time_s", "min_altitude_m",
                "max_rope_force_N", "rope_speed_range_m_s", "realtime_factor", "violations"):
        assert key in s
    assert s["cycles"] >= 1
    assert 36e3 < s["average_power_W"] < 44.2e3
    lo, hi = s["rope_speed_range_m_s"]
    assert -6.0 <= lo < hi <= 4.0
    assert s["violations"]["altitude_min"]["seconds_beyond"] == 0.0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["simulate", "--controller", "pid"], "invalid choice"),
        (["simulate", "--duration", "-3"], "--duration"),
        (["simulate", "--wind-speed", "nan"], "--wind-speed"),
        (["simulate", "--frobnicate"], "unrecognized arguments"),
        (["nonsense"], "invalid choice"),
    ],
)
def test_usage_errors_exit_2_with_one_line(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--controller", "mpc", "--reference-speed-margin", "-1"],
         "--reference-speed-margin = -1.0 is outside the allowed range [0, 2] m/s"),
        (["--controller", "mpc", "--reference-speed-margin", "nan"],
         "--reference-speed-margin = nan is outside the allowed range [0, 2] m/s"),
        (["--controller", "baseline", "--reference-speed-margin", "0.4"],
         "--reference-speed-margin needs --controller mpc and no --cycle"),
    ],
)
def test_bad_reference_speed_margin_exits_2_with_one_line(args, needle, capsys):
    assert main(["simulate", "--duration", "5", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_simulate_table_and_plot(tmp_path):
    png = tmp_path / "run.png"
    p = _cli("simulate", "--duration", "60", "--plot", str(png))
    assert p.returncode == 0, p.stderr
    assert "average power" in p.stdout and "real-time factor" in p.stdout
    assert png.stat().st_size > 10_000


def test_progress_line_and_tee_logger():
    import io

    from magnus_mpc.cli.progress import ProgressLogger, TeeLogger
    from magnus_mpc.control.baseline import BaselineController
    from sim.closed_loop import run

    buf = io.StringIO()
    prog = ProgressLogger(20.0, stream=buf, every_s=0.0, force=True)
    r = run(BaselineController(), duration_s=20.0, logger=TeeLogger(None, prog))
    text = buf.getvalue()
    assert "/ 20 s" in text and "real time" in text
    assert r.duration_s == pytest.approx(20.0)
    quiet = io.StringIO()
    run(BaselineController(), duration_s=2.0, logger=ProgressLogger(2.0, stream=quiet))
    assert quiet.getvalue() == ""  # not a terminal: nothing printed


def test_run_figure_has_estimator_panels_when_an_estimator_flew(tmp_path):
    from magnus_mpc.cli.stack import build_stack
    from magnus_mpc.viz.run_plot import plot_run
    from sim.closed_loop import run
    from sim.scenarios import load_scenario

    sc = load_scenario("turbulent-10").with_(duration_s=20.0)
    st = build_stack("baseline", "ukf", sc)
    r = run(st.controller, scenario=sc, estimator=st.estimator, x0=st.x0)
    fig = plot_run(r, tmp_path / "r.png")
    titles = [a.get_title() for a in fig.axes]
    assert "estimator: wind" in titles and "estimator: state error" in titles
    assert (tmp_path / "r.png").stat().st_size > 10_000


@pytest.mark.parametrize("text, needle", [
    ("horizon_s = 8.0\n",
     "horizon_s = 8.0 must sit in a table ([mpc], [ukf], [envelope] or [reference])"),
    ("[mcp]\nhorizon_s = 8.0\n", "unknown table(s) mcp; allowed: mpc, ukf, envelope"),
])
def test_a_misplaced_config_setting_exits_2_naming_it(text, needle, tmp_path, capsys):
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    assert main(["simulate", "--config", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_a_config_file_that_is_not_toml_is_named_in_the_error(tmp_path, capsys):
    path = tmp_path / "cfg.toml"
    path.write_text("[mpc\nhorizon_s = 8.0\n")
    assert main(["simulate", "--config", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"invalid TOML file {str(path)!r}: Expected ']'" in err


def test_run_figure_draws_the_reference_and_marks_the_stretches_beyond_a_limit(tmp_path):
    """The baseline rule on turbulent-10 passes the reel-out speed: those samples, and only
    those, are drawn in red; the reference passed in is drawn in the x-z panel."""
    from magnus_mpc.cli.stack import build_stack
    from magnus_mpc.control.reference_cache import tracking_reference
    from magnus_mpc.viz.run_plot import plot_run
    from sim.closed_loop import run
    from sim.scenarios import load_scenario

    sc = load_scenario("turbulent-10").with_(duration_s=60.0)
    st = build_stack("baseline", "truth", sc)
    r = run(st.controller, scenario=sc, x0=st.x0)
    ref = tracking_reference()
    fig = plot_run(r, tmp_path / "r.png", reference=ref)
    lines = {ln.get_label(): ln for a in fig.axes for ln in a.get_lines()}
    np.testing.assert_array_equal(lines["reference cycle"].get_xdata(), ref.x[:, 0])
    v = r.outputs["v_r"]
    outside = (v > r.limits.v_r_max) | (v < r.limits.v_r_min)
    assert outside.any()
    drawn = np.isfinite(np.asarray(lines["beyond a limit"].get_ydata(), float))
    np.testing.assert_array_equal(drawn, outside)


def test_simulate_with_a_wind_speed_flies_the_mpc_on_that_wind_s_reference(capsys):
    """Without a scenario, ``--wind-speed`` sets the wind the MPC's reference is optimized
    for. It used to keep the study's 10 m/s reference: at 12 m/s that flew the 89.6 kW
    cycle in a 12 m/s wind, and at 14 m/s the run harvested a negative ratio (-0.22)."""
    from magnus_mpc.control.reference_cache import tracking_reference
    from magnus_mpc.site import WindProfile

    assert main(["simulate", "--controller", "mpc", "--wind-speed", "12", "--duration", "250",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    ref12 = tracking_reference(wind=WindProfile(speed_m_s=12.0)).average_power_W
    ref10 = tracking_reference().average_power_W
    assert s["reference_average_power_W"] == pytest.approx(ref12, rel=1e-12)
    assert ref12 > ref10 + 3000.0  # 94.2 against 89.6 kW
    assert s["cycles"] >= 2
    assert s["power_ratio_to_reference"] > 0.99  # measured 0.9989
    lo, hi = s["rope_speed_range_m_s"]
    assert -6.1 < lo and hi < 4.1 and s["max_rope_force_N"] < 50_500.0


def test_the_table_says_why_power_is_missing_names_envelope_trips_and_reads_forces_in_kn(
        capsys):
    from magnus_mpc.cli.simulate import summary_table

    assert main(["simulate", "--controller", "baseline", "--duration", "60"]) == 0
    out = capsys.readouterr().out
    assert "n/a (no whole cycle in 60 s)" in out  # the rule's cycle is ~250 s
    assert main(["simulate", "--controller", "baseline", "--duration", "60", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    s |= {"envelope_trips": 1, "safe_time_s": 42.0}
    s["violations"]["rope_force_abm_max"] |= {"seconds_beyond": 0.5, "worst_excess": 2748.0}
    table = summary_table(s)
    line = next(ln for ln in table.splitlines() if "envelope supervisor" in ln)
    assert line.endswith("1 trip(s) past the operating envelope, safe reel-in for 42.0 s")
    assert "0.50 s beyond, worst 2.748 kN past 50 kN" in table


def test_the_fallbacks_count_the_control_steps_flown_on_an_unusable_estimate(capsys):
    """An unusable (NaN) estimate flies the shifted plan (or holds) without a solve, so the
    solves' shifted / baseline counts missed it: the JSON's fallbacks and the table say
    how many control steps had one."""
    from types import SimpleNamespace

    from magnus_mpc.cli.simulate import stack_summary, summary_table
    from magnus_mpc.control.mpc import MPCController
    from magnus_mpc.control.reference_cache import tracking_reference
    from magnus_mpc.estimation.base import Estimate

    ref = tracking_reference()
    mpc = MPCController(ref)
    x0, w, bad = ref.at(0.0)[0], np.array([10.0, 0.0]), np.full(4, np.nan)
    modes = [mpc.step(0.02 * k, Estimate(0.02 * k, bad if k % 2 else x0, w)).mode
             for k in range(6)]
    assert modes == ["mpc", "shifted"] * 3
    t = 0.02 * np.arange(6)
    run = SimpleNamespace(metrics=SimpleNamespace(average_power_W=float("nan")),
                          control={"t": t, "step_s": np.full(6, 1e-4)})
    got = stack_summary(run, SimpleNamespace(controller=mpc, estimator=None, reference=ref))
    assert got["fallbacks"] == {"shifted": 0, "baseline": 0, "estimate_rejected": 3}
    assert main(["simulate", "--controller", "baseline", "--duration", "60", "--json"]) == 0
    s = json.loads(capsys.readouterr().out) | got
    line = next(ln for ln in summary_table(s).splitlines() if "QP solves" in ln)
    assert line.split() == ["QP", "solves", "/", "fallbacks", "1", "/", "shifted", "0,",
                            "baseline", "0;", "unusable", "estimate", "on", "3", "control",
                            "steps"]


def test_a_reference_with_another_speed_margin_is_judged_by_the_default_one_too(capsys):
    """With ``--reference-speed-margin`` the tracked reference harvests less itself, so the
    summary adds the default reference's power and the run's ratio to it (the ratio to
    the tracked one alone flattered the run: 0.938 against 0.900 of the default's on
    turbulent-10 seed 2 at 0.3 m/s along the prediction)."""
    from types import SimpleNamespace

    from magnus_mpc.cli.simulate import stack_summary, summary_table
    from magnus_mpc.control.mpc import MPCController
    from magnus_mpc.control.reference_cache import tracking_reference

    ref = tracking_reference()
    mpc = MPCController(ref)
    run = SimpleNamespace(metrics=SimpleNamespace(average_power_W=80e3),
                          control={"t": np.zeros(1), "step_s": np.full(1, 1e-4)})
    tracked = SimpleNamespace(average_power_W=86e3)
    got = stack_summary(run, SimpleNamespace(controller=mpc, estimator=None, reference=tracked,
                                             nominal_reference=ref))
    assert got["power_ratio_to_reference"] == pytest.approx(80 / 86)
    assert got["nominal_reference_average_power_W"] == ref.average_power_W
    assert got["power_ratio_to_nominal_reference"] == pytest.approx(80e3 / ref.average_power_W)
    plain = stack_summary(run, SimpleNamespace(controller=mpc, estimator=None, reference=ref))
    assert "power_ratio_to_nominal_reference" not in plain
    assert main(["simulate", "--controller", "baseline", "--duration", "60", "--json"]) == 0
    s = json.loads(capsys.readouterr().out) | got
    line = next(ln for ln in summary_table(s).splitlines() if "default reference" in ln)
    assert line.split()[-1] == f"({80e3 / ref.average_power_W:.3f})"


def test_the_summary_says_whether_the_turbulent_band_held(capsys):
    """The README's turbulent claims are judged on the band (each limit plus a tolerance:
    ``sim.campaign.TURBULENT_BAND``); simulate's JSON and table say it, where only Python's
    ``band_violations`` did: a limit is past the band where its worst excess passes the
    tolerance."""
    from magnus_mpc.cli.simulate import summary_table
    from sim.campaign import TURBULENT_BAND

    assert main(["simulate", "--controller", "baseline", "--scenario", "turbulent-10",
                 "--duration", "60", "--seed", "1", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    want = {k: v["worst_excess"] for k, v in s["violations"].items()
            if k in TURBULENT_BAND and v["worst_excess"] > TURBULENT_BAND[k]}
    assert s["band_violations"] == want
    s["violations"] = {"rope_speed_max": {"seconds_beyond": 2.0, "worst_excess": 0.7285,
                                          "limit": 4.0},
                       "rope_force_abm_max": {"seconds_beyond": 0.5, "worst_excess": 900.0,
                                              "limit": 50e3}}
    s["band_violations"] = {"rope_speed_max": 0.7285}
    row = next(ln for ln in summary_table(s).splitlines() if "turbulent band" in ln)
    assert row.split(None, 2)[2] == "EXCEEDED: rope_speed_max 0.7285 m/s past (tolerance 0.5 m/s)"
    s["band_violations"] = {}
    row = next(ln for ln in summary_table(s).splitlines() if "turbulent band" in ln)
    assert "held" in row


def test_a_run_with_a_settings_file_says_what_the_file_set(tmp_path, capsys):
    """``--config`` took effect without a word of it in the output: the JSON now carries
    the file and its tables as written, and the table a line naming the keys it set."""
    cfg = tmp_path / "gain.toml"
    cfg.write_text("[mpc]\nguard_gain = 10.0\n[ukf]\n")
    assert main(["simulate", "--controller", "mpc", "--estimator", "truth", "--scenario",
                 "turbulent-10", "--duration", "2", "--config", str(cfg), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["config"] == {"file": str(cfg), "tables": {"mpc": {"guard_gain": 10.0}, "ukf": {}}}
    from magnus_mpc.cli.simulate import summary_table

    row = next(ln for ln in summary_table(s).splitlines() if "settings file" in ln)
    assert row.split(None, 2)[2] == f"{cfg}: [mpc] guard_gain = 10.0"
    assert main(["simulate", "--controller", "mpc", "--estimator", "truth", "--scenario",
                 "turbulent-10", "--duration", "2", "--json"]) == 0
    assert "config" not in json.loads(capsys.readouterr().out)


def test_the_table_shows_the_event_that_ended_the_run_after_many_others(capsys):
    """A run cut short by a terminal event past the table's first five events shows that
    event and a line saying the run ended early (only ``--json`` had it before)."""
    from magnus_mpc.cli.simulate import summary_table

    assert main(["simulate", "--controller", "baseline", "--duration", "60", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    s["events"] = [{"t": 1.0 + i, "kind": "rope_overload", "detail": f"overload {i}",
                    "terminal": False} for i in range(7)] + [
        {"t": 50.5, "kind": "winch_contact", "detail": "ABM at the winch", "terminal": True}]
    s |= {"terminated_early": True, "duration_s": 50.5}
    lines = summary_table(s).splitlines()
    assert any("winch_contact: ABM at the winch" in ln for ln in lines)
    assert lines[-2].split() == ["more", "events", "2", "(all", "of", "them", "in", "--json)"]
    assert lines[-1].split() == ["TERMINATED", "EARLY", "at", "50.50", "s", "by",
                                 "winch_contact"]


def test_a_cycle_for_a_heuristic_rule_is_an_error(tmp_path, capsys):
    from magnus_mpc.control.reference_cache import tracking_reference

    path = tmp_path / "c.npz"
    tracking_reference().save(path)
    assert main(["simulate", "--controller", "baseline", "--cycle", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--cycle needs --controller mpc" in err and err.count("\n") == 1


def test_simulate_json_of_the_mpc_with_the_ukf_carries_the_closed_loop_figures(capsys):
    """The keys the closed loop's summary promises, each checked against what it counts."""
    assert main(["simulate", "--controller", "mpc", "--scenario", "turbulent-10",
                 "--duration", "30", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["reference_average_power_W"] > 80e3
    assert "power_ratio_to_reference" in s  # None here: 30 s hold no whole cycle
    m = s["mpc_step_ms"]
    assert 0.0 < m["median"] <= m["p99"] <= m["max"]
    u = s["ukf_step_ms"]
    assert 0.0 < u["median"] <= u["p99"]
    assert s["fallbacks"] == {"shifted": 0, "baseline": 0, "estimate_rejected": 0}
    assert sum(s["qp_status_counts"].values()) == s["qp_solves"] == 300  # 10 Hz for 30 s
    e = s["estimation_rmse"]
    assert 0.0 < e["position_m"] < 1.0 and 0.0 < e["wind_m_s"] < 2.0
    assert 0.0 <= s["nis_in_band_fraction"] <= 1.0
    stop = s["rope_stop_s"]  # 30 s of reel-out from 600 m: the rope-length stop is idle
    assert stop == {"ceiling": 0.0, "brake": 0.0}


def test_a_reference_that_cannot_be_optimized_is_a_one_line_failure(monkeypatch, capsys):
    """At 50 m/s IPOPT finds the reference problem infeasible (measured: after 1 min 46 s,
    a CycleOptimizationError traceback before). The solve is stubbed here to fail at once
    the same way; simulate must say so in one line and exit 1 (the job failed)."""
    import magnus_mpc.cli.stack as stack
    from magnus_mpc.cycle import CycleOptimizationError

    def infeasible(*args, **kwargs):
        raise CycleOptimizationError("Infeasible_Problem_Detected", None)

    monkeypatch.setattr(stack, "build_stack", infeasible)
    assert main(["simulate", "--controller", "mpc", "--wind-speed", "50"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "the MPC's tracking reference for 50 m/s could not be optimized" in err
    assert "Infeasible_Problem_Detected" in err and "--cycle" in err


def test_optimize_json_reports_a_failed_solve_as_an_object(monkeypatch, capsys):
    """With --json a failed optimization still prints one JSON object on stdout (status,
    ``accepted`` false, the error), besides the one-line error and exit 1."""
    import magnus_mpc.cli.optimize as opt
    from magnus_mpc.cycle import CycleOptimizationError

    def infeasible(*args, **kwargs):
        raise CycleOptimizationError("Infeasible_Problem_Detected", None)

    monkeypatch.setattr(opt, "optimize", infeasible)
    assert main(["optimize", "--json", "--quiet"]) == 1
    out, err = capsys.readouterr()
    got = json.loads(out)
    assert got["accepted"] is False and got["status"] == "Infeasible_Problem_Detected"
    assert got["formulation"] == "4-3" and "Infeasible_Problem_Detected" in got["error"]
    assert err.count("\n") == 1 and "Traceback" not in err
