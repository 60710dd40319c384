"""CLI boundary: bad flags exit 2 with one line naming flag and value; help, paths, modes."""

from __future__ import annotations

import math
import os
import socket
import stat
from pathlib import Path

import numpy as np
import pytest

from magnus_mpc.cli import main


def _one_line_error(capsys, *needles: str) -> str:
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return out


def _exit_code(args: list[str]) -> int:
    """``main(args)``'s exit code, whether argparse exits or ``main`` returns."""
    try:
        return main(args)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize(("args", "needles"), [
    (["optimize", "--intervals", "0"], ["argument --intervals", "'0'", ">= 2"]),
    (["optimize", "--intervals", "-5"], ["argument --intervals", "'-5'", ">= 2"]),
    (["optimize", "--seed", "-1"], ["argument --seed", "'-1'", ">= 0"]),
    (["optimize", "--n-starts", "0"], ["argument --n-starts", "'0'", ">= 1"]),
    (["optimize", "--wind-speed", "0"],
     ["--wind-speed = 0.0 is outside the allowed range (0, 60] m/s"]),
    (["optimize", "--wind-slope-deg", "90"], ["--wind-slope-deg = 90.0", "[-45, 45]"]),
    (["optimize", "--case", "7"], ["--case = 7", "1, 2, 3", "--formulation 4"]),
    (["optimize", "--homotopy", "10"], ["--homotopy = '10'", "ending with 1"]),
    (["optimize", "--sweep", "spin-limit", "--sweep-rpm", "-25,50"],
     ["--sweep-rpm = -25.0 is outside the allowed range (0, 100000] rpm"]),
    (["optimize", "--sweep", "spin-limit", "--sweep-rpm=-25,50"], ["--sweep-rpm = -25.0"]),
    (["optimize", "--sweep", "spin-limit", "--sweep-rpm=50,25"],
     ["--sweep-rpm = '50,25'", "ascending"]),
    (["optimize", "--sweep-rpm", "25,50"], ["--sweep-rpm needs --sweep spin-limit"]),
    (["demo", "--seed", "-1"], ["argument --seed", "'-1'", ">= 0"]),
    (["wind", "--scenario", "turbulent-10", "--height", "5000"],
     ["--height = 5000.0", "[0, 1000] m", "turbulent-10"]),
    (["wind", "--scenario", "turbulent-10", "--x=1e9"], ["--x = 1000000000.0", "[-100, 1700]"]),
    (["wind", "--scenario", "turbulent-10", "--x", "-1e6"], ["--x = -1000000.0", "[-100, 1700]"]),
    (["wind", "--scenario", "turbulent-10", "--seed", "-1"], ["argument --seed", "'-1'"]),
    (["view", "x.rrd", "--web-port", "99999"],
     ["argument --web-port", "'99999'", "[1, 65535]"]),
    (["view", "x.rrd", "--grpc-port", "0"], ["argument --grpc-port", "'0'", "[1, 65535]"]),
    (["simulate", "--scenario", "calm", "--seed", "abc"],
     ["argument --seed", "'abc'", "whole number >= 0"]),
    (["simulate", "--scenario", "calm", "--seed", "-3"], ["argument --seed", "'-3'", ">= 0"]),
    (["simulate", "--duration", "1e300"], ["--duration = 1e+300", "(0, 1e+07] s"]),
    (["optimize", "--wind-speed", "abc"], ["argument --wind-speed", "'abc'", "a number"]),
    (["optimize", "--case", "abc"], ["argument --case", "'abc'", "a whole number"]),
])
def test_bad_flag_exits_2_with_one_line_naming_flag_and_value(args, needles, capsys):
    assert _exit_code(args) == 2
    out = _one_line_error(capsys, *needles)
    assert out == ""  # nothing printed before the error


def test_demo_rejects_a_file_as_out_before_printing(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["demo", "--out", str(f)]) == 2
    assert _one_line_error(capsys, "--out", str(f)) == ""


@pytest.mark.parametrize("args", [
    ["simulate", "--controller", "baseline", "--duration", "1", "--plot", "{f}/x.png"],
    ["simulate", "--controller", "baseline", "--duration", "1", "--out", "{f}/x.json"],
    ["simulate", "--controller", "baseline", "--duration", "1", "--rerun", "save:{f}/x.rrd"],
    ["optimize", "--out", "{f}/sub/x.npz"],
    ["optimize", "--plot", "{f}/x.png"],
    ["wind", "--scenario", "calm", "--plot", "{f}/x.png"],
    ["campaign", "--preset", "fault-matrix", "--out", "{f}/x"],
    ["demo", "--out", "{f}/x"],
])
def test_an_output_path_under_a_file_is_refused_before_any_work(args, tmp_path, capsys):
    """A path whose parent is a file cannot be written: one line naming the flag and the
    file, exit 2, before the run (which used to fly to its end and then fail with a
    traceback, losing the run)."""
    f = tmp_path / "a_file"
    f.write_text("x")
    args = [a.replace("{f}", str(f)) for a in args]
    flag = next(a for a in args if str(f) in a)
    assert _exit_code(args) == 2
    out = _one_line_error(capsys, "cannot be written", f"{str(f)!r} is not a folder")
    assert out == "" and len(list(tmp_path.iterdir())) == 1, flag


@pytest.mark.parametrize("args", [
    ["simulate", "--controller", "baseline", "--duration", "1", "--plot", "{d}/x.foo",
     "--out", "{d}/x.json"],
    ["optimize", "--plot", "{d}/x.foo", "--out", "{d}/c.npz"],
    ["wind", "--scenario", "calm", "--plot", "{d}/x.foo"],
])
def test_a_figure_type_the_plots_cannot_write_is_refused_before_any_work(args, tmp_path,
                                                                        capsys):
    """``--plot x.foo`` used to fly the whole run (or every optimization), then fail while
    saving the figure: now one line naming the flag, the type and the types allowed, exit
    2, and nothing written."""
    args = [a.replace("{d}", str(tmp_path)) for a in args]
    assert _exit_code(args) == 2
    _one_line_error(capsys, "--plot", "figure type 'foo'", "png", "pdf", "svg")
    assert list(tmp_path.iterdir()) == []


def test_a_figure_without_a_suffix_is_a_png_at_exactly_that_path(tmp_path, capsys):
    """No suffix: PNG, written where asked (the figure writer appended ".png" before, and
    the message named a file that did not exist)."""
    f = tmp_path / "run_figure"
    assert main(["simulate", "--controller", "baseline", "--duration", "2", "--plot",
                 str(f)]) == 0
    assert f"figure written to {f}" in capsys.readouterr().out
    assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["run_figure"]


def test_an_error_inside_a_scenario_file_names_the_file(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[wind.turbulence]\nintensity = -0.1\n')
    assert _exit_code(["simulate", "--scenario", str(f), "--duration", "1"]) == 2
    _one_line_error(capsys, f"{f}: TurbulenceConfig.intensity = -0.1", "[0, 1]")


def test_an_error_in_a_sensor_s_fields_names_the_sensor(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[sensors.gnss_pos]\nnoise_std = -0.02\n')
    assert _exit_code(["simulate", "--scenario", str(f), "--duration", "1"]) == 2
    _one_line_error(capsys, f"{f}: sensors.gnss_pos: SensorSpec.noise_std = -0.02", "[0, 1e+06]")


def test_a_grid_s_unknown_controller_names_the_file(tmp_path, capsys):
    f = tmp_path / "g.toml"
    f.write_text('name = "g"\ncontrollers = ["mcp"]\nscenarios = ["calm"]\nseeds = 1\n'
                 'duration_s = 10.0\n')
    assert _exit_code(["campaign", "--grid", str(f), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, f"{f}: grid controllers: 'mcp' not one of mpc, baseline")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_a_campaign_folder_that_cannot_be_made_is_bad_input(tmp_path, capsys):
    """/proc passes the permission test and refuses the folder: exit 1 with the bare OS
    message, not naming --out; now bad input naming it."""
    f = tmp_path / "g.toml"
    f.write_text('name = "g"\ncontrollers = ["baseline"]\nscenarios = ["calm"]\n'
                 'seeds = 1\nduration_s = 10.0\n')
    assert _exit_code(["campaign", "--grid", str(f), "--out", "/proc/no-such-folder"]) == 2
    _one_line_error(capsys, "--out '/proc/no-such-folder' cannot be written: '/proc' refuses "
                    "files")


def test_a_settings_table_a_flag_sets_aside_is_said_with_the_flag(tmp_path, capsys):
    """``[envelope]`` under ``--no-envelope`` was ignored without a word, and ``[reference]``
    with ``--cycle`` was said unused "by --controller mpc", which does use it."""
    from magnus_mpc.control.reference_cache import tracking_reference

    cyc = tmp_path / "cycle.npz"
    tracking_reference().save(cyc)
    f = tmp_path / "site.toml"
    f.write_text("[envelope]\ncut_out_m_s = 24.0\n[reference]\nspeed_margin = 0.3\n")
    assert main(["simulate", "--controller", "mpc", "--duration", "1", "--config", str(f),
                 "--no-envelope", "--cycle", str(cyc)]) == 0
    err = capsys.readouterr().err
    assert (f"note: --config {f}: [reference] not used with --cycle (the cycle is the "
            "reference); [envelope] not used with --no-envelope") in err


def test_a_settings_file_that_is_not_text_is_named(tmp_path, capsys):
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe[mpc]\n")
    assert _exit_code(["simulate", "--duration", "1", "--config", str(f)]) == 2
    _one_line_error(capsys, str(f), "is not UTF-8 text")


def test_a_settings_table_the_run_does_not_use_is_said(tmp_path, capsys):
    """``--config`` with an ``[mpc]`` table and the baseline rule: the run flies, and a
    note on stderr says the table was not used (it was silently ignored)."""
    f = tmp_path / "tuning.toml"
    f.write_text("[mpc]\nguard_gain = 20.0\n[ukf]\nwind_tau_s = 3.0\n")
    assert main(["simulate", "--controller", "baseline", "--duration", "1", "--config",
                 str(f)]) == 0
    err = capsys.readouterr().err
    assert f"note: --config {f}: [mpc] and [ukf] not used by --controller baseline " \
           "--estimator truth" in err
    assert main(["simulate", "--controller", "mpc", "--duration", "1", "--config",
                 str(f)]) == 0
    err = capsys.readouterr().err
    assert f"note: --config {f}: [ukf] not used by --controller mpc --estimator truth" in err


def test_a_ukf_table_that_drops_the_site_sizing_is_said(tmp_path, capsys):
    """An explicit ``[ukf]`` table is used as written: on turbulent-18 the sized fields it
    does not set take the plain defaults, not the site's sizing (``site_ukf_config``); the
    note names them with the site's values. A field the table sets is the user's choice
    (not named), and a site that sizes nothing gets no note."""
    from magnus_mpc.cli.stack import site_ukf_config
    from sim.scenarios import load_scenario

    site = site_ukf_config(load_scenario("turbulent-18"))
    assert (site.wind_std_m_s, site.anemometer_std_m_s) == pytest.approx((2.286, 2.7432))
    f = tmp_path / "ukf.toml"
    f.write_text("[ukf]\naccel_psd_m2_s3 = 0.3\n")
    flags = ["simulate", "--controller", "baseline", "--estimator", "ukf", "--duration", "1",
             "--config", str(f)]
    assert main([*flags, "--scenario", "turbulent-18"]) == 0
    err = capsys.readouterr().err
    assert (f"note: --config {f}: [ukf] is used as written, without scenario turbulent-18's "
            "sizing of the wind model to its turbulence (wind_std_m_s = 2.286 m/s, "
            "anemometer_std_m_s = 2.743 m/s without a table; this run, from the defaults: "
            "1, 1.2 m/s)") in err
    assert main([*flags, "--scenario", "turbulent-10"]) == 0
    assert "used as written" not in capsys.readouterr().err
    f.write_text("[ukf]\nwind_std_m_s = 1.5\n")
    assert main([*flags, "--scenario", "turbulent-18"]) == 0
    err = capsys.readouterr().err
    assert ("(anemometer_std_m_s = 2.743 m/s without a table; this run, from the defaults: "
            "1.2 m/s)") in err
    f.write_text(f"[ukf]\nwind_std_m_s = {site.wind_std_m_s!r}\n"
                 f"anemometer_std_m_s = {site.anemometer_std_m_s!r}\n")
    assert main([*flags, "--scenario", "turbulent-18"]) == 0
    assert "used as written" not in capsys.readouterr().err


def test_a_cycle_made_for_other_conditions_is_said(tmp_path, capsys):
    """A ``--cycle`` made for another wind flew without a word (its ratio to the reference
    then compares with a cycle for another wind); so did one optimized on the limits
    themselves or under looser ones. Each is said on stderr; the MPC's own reference in
    its own wind is not."""
    import copy
    from dataclasses import replace

    from magnus_mpc.control.reference_cache import tracking_reference

    ref = tracking_reference()
    own = tmp_path / "own.npz"
    ref.save(own)
    flags = ["simulate", "--controller", "mpc", "--duration", "1", "--cycle"]
    assert main([*flags, str(own), "--scenario", "calm"]) == 0
    assert "note: --cycle" not in capsys.readouterr().err
    assert main([*flags, str(own), "--scenario", "turbulent-18"]) == 0
    assert (f"note: --cycle {own}: it was optimized for 10 m/s, scenario turbulent-18's mean "
            "wind is 18 m/s: power_ratio_to_reference compares with a cycle made for another "
            "wind") in capsys.readouterr().err
    for name, limits, said in (
            ("on_limits", {"v_r_max": 4.0, "F_r_max": 50000.0}, "it rides the limits "
             "themselves (no back-off)"),
            ("looser", {"F_r_max": 60000.0}, "it was optimized (formulation 4-3) under limits "
             "looser than the controller holds: F_r_max 60000 against 50000")):
        meta = copy.deepcopy(ref.metadata)
        meta["formulation"]["limits"].update(limits)
        f = tmp_path / f"{name}.npz"
        replace(ref, metadata=meta).save(f)
        assert main([*flags, str(f)]) == 0
        assert f"note: --cycle {f}: {said}" in capsys.readouterr().err


def test_a_cycle_past_the_rope_limit_or_failed_is_said_before_flying(tmp_path, capsys):
    """A 4-2 cycle (1600 m of rope) failed inside the envelope's settings
    (``EnvelopeConfig.l_resume_m = 1344.8 m must not exceed ...``): now refused naming
    --cycle and the reach; a cycle whose open-loop replay failed flew without a word."""
    from dataclasses import replace

    from magnus_mpc.control.reference_cache import tracking_reference

    ref = tracking_reference()
    far = tmp_path / "far.npz"
    replace(ref, x=ref.x * np.array([1.5, 1.5, 1.0, 1.0])).save(far)
    assert _exit_code(["simulate", "--controller", "mpc", "--duration", "1", "--cycle",
                       str(far)]) == 2
    _one_line_error(capsys, f"--cycle {far}: the cycle reaches", "m of rope, past the "
                    "controller's limit l_r_max = 800 m (formulation 4-3")
    bad = tmp_path / "bad.npz"
    replace(ref, metadata={**ref.metadata, "replay": {"replay_power_error_rel": 0.05,
                                                      "passed": False}}).save(bad)
    assert main(["simulate", "--controller", "mpc", "--duration", "1", "--cycle",
                 str(bad)]) == 0
    assert (f"note: --cycle {bad}: it failed the optimizer's open-loop replay check "
            "(replayed power 5.0 % off)") in capsys.readouterr().err


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_an_output_file_in_a_folder_that_refuses_files_is_refused_before_work(capsys):
    """``optimize --out /proc/x.npz`` solved for seconds, then failed with exit 1 and the
    bare OS message of its temporary file; now bad input naming the flag, before work."""
    for flag, path in (("--out", "/proc/x.npz"), ("--plot", "/proc/x.png")):
        assert _exit_code(["optimize", flag, path]) == 2
        _one_line_error(capsys, f"{flag} '{path}' cannot be written: '/proc' refuses files")


def test_optimize_checks_z_ref_without_shear(capsys):
    assert _exit_code(["optimize", "--z-ref", "-5"]) == 2
    _one_line_error(capsys, "--z-ref = -5.0 is outside the allowed range (0, 10000] m")


def test_a_folder_given_as_an_output_file_is_refused(tmp_path, capsys):
    assert _exit_code(["simulate", "--controller", "baseline", "--duration", "1",
                       "--out", str(tmp_path)]) == 2
    _one_line_error(capsys, "--out", "is a folder, not a file")


def test_a_file_error_in_a_job_is_one_line_not_a_traceback(tmp_path, monkeypatch, capsys):
    """An OSError the checks cannot foresee (the disk fills, the folder goes away) ends the
    command with one line naming the file and exit 1."""
    import magnus_mpc.cli as cli

    def boom(args):
        raise OSError(28, "No space left on device", str(tmp_path / "x.json"))

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(parser, boom))
    assert main(["scenarios"]) == 1
    _one_line_error(capsys, "magnus-mpc scenarios: error: No space left on device",
                    str(tmp_path / "x.json"))


def _with_func(parser, func):
    """``parser`` whose ``scenarios`` sub-command runs ``func``."""
    sub = next(a for a in parser._actions if a.dest == "command")
    sub.choices["scenarios"].set_defaults(func=func)
    return parser


@pytest.fixture
def tiny_cycle():
    """A two-interval cycle built by hand (no optimization)."""
    from magnus_mpc.cycle import Cycle

    n = 3
    return Cycle(t=np.linspace(0.0, 10.0, n), x=np.zeros((n, 4)), u=np.zeros((n, 2)),
                 phase=np.zeros(n, int), phase_labels=("A",), phase_durations_s=(10.0,),
                 P=np.zeros(n), interval_tau=np.array([0.0, 1.0]), average_power_W=1.0e3,
                 net_objective_W=1.0e3, energy_J=1.0e4, penalty_J=0.0,
                 solver={"status": "Solve_Succeeded", "accepted": True, "iterations": 1,
                         "solve_time_s": 0.1, "total_solve_time_s": 0.1, "n_starts": 1},
                 metadata={"formulation": {"name": "4-3"}, "format_version": 1})


@pytest.mark.parametrize("content", [b"hello\n", b"", b"\x93NUMPY"])
def test_a_file_that_is_not_a_cycle_says_so(content, tmp_path, capsys):
    from magnus_mpc.cycle import Cycle

    bogus = tmp_path / "bogus.npz"
    bogus.write_bytes(content)
    with pytest.raises(ValueError, match="not a cycle file") as exc:
        Cycle.load(bogus)
    assert str(exc.value).startswith(f"{bogus}: not a cycle file (")
    assert "allow_pickle" not in str(exc.value)
    assert main(["optimize", "--warm-start", str(bogus)]) == 2
    _one_line_error(capsys, "--warm-start", str(bogus), "not a cycle file")
    assert main(["simulate", "--controller", "mpc", "--cycle", str(bogus)]) == 2
    _one_line_error(capsys, str(bogus), "not a cycle file")


def test_object_arrays_and_other_npz_are_not_cycle_files(tmp_path, tiny_cycle):
    from magnus_mpc.cycle import Cycle

    obj = tmp_path / "obj.npz"
    np.savez(obj, a=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="not a cycle file") as exc:
        Cycle.load(obj)
    assert "allow_pickle" not in str(exc.value)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match=r"not a cycle file \(it lacks the arrays P, "):
        Cycle.load(other)
    back = Cycle.load(tiny_cycle.save(tmp_path / "c.npz"))
    assert back.average_power_W == tiny_cycle.average_power_W


@pytest.fixture
def umask_027():
    """Run with umask 027 (the cached file mode re-read); restored afterwards."""
    from magnus_mpc.files import shared_file_mode

    old = os.umask(0o027)
    shared_file_mode.cache_clear()
    yield 0o640
    os.umask(old)
    shared_file_mode.cache_clear()


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_written_files_honour_the_umask(umask_027, tmp_path, tiny_cycle):
    """``mkstemp`` made every atomic write private (0600): the summaries, cycles and
    campaign tables a team shares, unlike the figures."""
    from magnus_mpc.cli.common import write_json_atomic, write_text_atomic
    from magnus_mpc.files import shared_file_mode
    from sim.campaign import _save_trace, _write_table

    assert _mode(write_json_atomic(tmp_path / "summary.json", {"a": 1})) == umask_027
    assert _mode(write_text_atomic(tmp_path / "t.csv", "a,b\n")) == umask_027
    npz = tiny_cycle.save(tmp_path / "cycle.npz")
    assert _mode(npz) == umask_027 and _mode(npz.with_suffix(".json")) == umask_027
    _write_table(tmp_path / "results.csv", [{"run_id": "a", "status": "ok"}])
    _save_trace(tmp_path / "trace.npz", {"t": [0.0, 1.0]})
    assert _mode(tmp_path / "results.csv") == _mode(tmp_path / "trace.npz") == umask_027
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "cycle.json", "cycle.npz", "results.csv", "summary.json", "t.csv", "trace.npz"]
    os.umask(0o022)
    shared_file_mode.cache_clear()
    assert _mode(write_text_atomic(tmp_path / "u.txt", "x")) == 0o644


def test_optimize_prints_the_paths_it_wrote(tmp_path, tiny_cycle, monkeypatch, capsys):
    import magnus_mpc.viz.plots
    from magnus_mpc.cli import optimize as opt

    monkeypatch.setattr(opt, "optimize", lambda *a, **k: tiny_cycle)
    monkeypatch.setattr(opt, "replay_cycle", lambda c: {
        "replayed_average_power_W": 1.0e3, "replay_power_error_rel": 0.0,
        "closure_error": 0.0, "closure_error_velocity_m_s": 0.0, "replay_completed": 1.0})
    monkeypatch.setattr(magnus_mpc.viz.plots, "plot_cycle",
                        lambda c, path: open(path, "wb").close())
    out, png = tmp_path / "c.npz", tmp_path / "c.png"
    assert main(["optimize", "--out", str(out), "--plot", str(png), "--quiet"]) == 0
    text = capsys.readouterr().out
    for p in (out, out.with_suffix(".json"), png):
        assert p.exists() and f"written: {p}" in text


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_checks_path_and_ports_before_starting(tmp_path, capsys):
    bogus = tmp_path / "bogus.npz"
    bogus.write_text("x")
    assert main(["view", str(bogus), "--web"]) == 2
    assert _one_line_error(capsys, str(bogus), ".rrd") == ""
    rrd = tmp_path / "r.rrd"
    rrd.write_bytes(b"RRF2")
    web, grpc = _free_port(), _free_port()
    assert main(["view", str(rrd), "--web", "--web-port", str(web), "--grpc-port",
                 str(web)]) == 2
    _one_line_error(capsys, f"--grpc-port = {web}", "--web-port")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", web))
        busy.listen()
        assert main(["view", str(rrd), "--web", "--web-port", str(web), "--grpc-port",
                     str(grpc)]) == 2
        assert _one_line_error(capsys, f"--web-port = {web} is already in use") == ""


def test_campaign_progress_shows_absent_axes_as_a_dash():
    from sim.campaign import _axis

    assert [_axis(v) for v in (math.nan, 10.0, 0.1, "calm")] == ["-", "10", "0.1", "calm"]


COMMANDS = ("demo", "simulate", "optimize", "scenarios", "wind", "view", "campaign")


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_is_user_text(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"] if command is None else [command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "``" not in text and "This module" not in text and "see sim." not in text


def _help(command: str, capsys) -> str:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_help_names_ranges_defaults_presets_and_bind_address(capsys):
    from magnus_mpc.cli.campaign import PRESETS, preset_path

    opt = _help("optimize", capsys)
    assert "1-4 for formulation 1, 1-2 for 2, 1 for 3, 1-3 for 4 (default 3" in opt
    assert ">= 2 (default: 300 for formulation 1" in opt
    assert "seed of the random starts, >= 0 (default 0)" in opt
    camp = _help("campaign", capsys)
    assert "docs/campaign.md" in camp
    for name in PRESETS:
        assert f"{name} (" in camp and preset_path(name).is_file()
    view = _help("view", capsys)
    assert "localhost" not in view and "all network interfaces (0.0.0.0)" in view


@pytest.mark.parametrize("extra, flags", [
    (["--formulation", "2"], "--formulation"),
    (["--case", "1", "--homotopy", "10,1"], "--case, --homotopy"),
    (["--spin-limit-rpm", "50", "--best-effort"], "--spin-limit-rpm, --best-effort"),
])
def test_the_sweep_names_the_flags_it_does_not_use(extra, flags, capsys):
    assert main(["optimize", "--sweep", "spin-limit", *extra]) == 2
    _one_line_error(capsys, f"{flags}: not used by --sweep spin-limit")


def test_printed_commands_name_the_program_as_it_was_called(tmp_path, monkeypatch):
    """``demo`` and a saved recording print ``magnus-mpc view ...``: as the program was
    called (``.venv/bin/magnus-mpc`` without an activated environment), else the name."""
    import shutil
    import sys

    from magnus_mpc.cli.common import program_name

    exe = tmp_path / "bin" / "magnus-mpc"
    exe.parent.mkdir()
    exe.write_text("")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setattr(sys, "argv", [str(exe), "simulate"])
    assert program_name() == "bin/magnus-mpc"
    monkeypatch.setattr(shutil, "which", lambda name: str(exe))  # on PATH: the name
    assert program_name() == "magnus-mpc"
    monkeypatch.setattr(sys, "argv", ["-c"])  # not the console script
    assert program_name() == "magnus-mpc"
