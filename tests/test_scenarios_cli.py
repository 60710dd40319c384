"""CLI of the world: ``scenarios``, ``wind`` and ``simulate --scenario``."""

from __future__ import annotations

import json

import pytest

from magnus_mpc.cli import main
from sim.scenarios import BUILTIN


def _json(capsys) -> dict:
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert len(lines) == 1
    return json.loads(lines[0])


def test_scenarios_lists_the_builtins(capsys):
    assert main(["scenarios", "--json"]) == 0
    assert set(_json(capsys)["scenarios"]) == set(BUILTIN)
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in BUILTIN)


def test_wind_json_reports_realized_and_target_statistics(capsys, tmp_path):
    png = tmp_path / "wind.png"
    assert main(["wind", "--scenario", "turbulent-10", "--duration", "600", "--height", "200",
                 "--json", "--plot", str(png)]) == 0
    s = _json(capsys)
    for key in ("mean_m_s", "std_m_s", "turbulence_intensity", "integral_length_m"):
        assert len(s[key]) == 2 and len(s["target"][key]) == 2
    assert s["height_m"] == 200.0 and s["duration_s"] == 600.0
    assert s["mean_m_s"][0] == pytest.approx(10.0, abs=0.8)
    assert s["std_m_s"][0] == pytest.approx(1.0, rel=0.35)  # one 10-min record
    assert s["target"]["std_m_s"] == [pytest.approx(1.0), pytest.approx(0.5)]
    assert s["target"]["integral_length_m"][0] == pytest.approx(340.2)
    assert png.stat().st_size > 10_000


def test_wind_of_a_calm_scenario_has_no_turbulence(capsys):
    assert main(["wind", "--scenario", "sloped+15", "--json"]) == 0
    s = _json(capsys)
    assert s["mean_m_s"] == [pytest.approx(10.0), pytest.approx(0.0, abs=1e-12)]
    assert s["std_m_s"] == [pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9)]


@pytest.mark.parametrize(("args", "needle"), [
    (["wind", "--scenario", "hurricane"], "unknown scenario 'hurricane'"),
    (["wind", "--scenario", "gusty", "--duration", "100"], "wind event 0 (eog)"),
    (["simulate", "--scenario", "calm", "--wind-speed", "12"], "--wind-speed"),
    (["simulate", "--seed", "3"], "--seed needs --scenario"),
    (["simulate", "--controller", "baseline", "--reference-family"],
     "--reference-family needs --controller mpc"),
])
def test_bad_input_exits_2_with_one_line(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_misspelled_toml_key_is_named(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[wind.turbulence]\nintensity = 0.1\nmodle = \"kaimal\"\n")
    assert main(["wind", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "wind.turbulence: unknown key(s) modle" in err


def test_simulate_flies_a_scenario(capsys):
    assert main(["simulate", "--scenario", "turbulent-10", "--duration", "60", "--json"]) == 0
    s = _json(capsys)
    assert s["scenario"] == "turbulent-10" and s["seed"] == 10
    assert s["duration_s"] == pytest.approx(60.0)
    assert "rope_speed_max" in s["violations"]
