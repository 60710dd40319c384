"""Scenarios: TOML loading and validation, built-ins, and the world in the closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.measurements import CHANNELS, Measurement
from sim.closed_loop import run
from sim.scenarios import BUILTIN, Scenario, get_scenario, load_scenario
from sim.truth import TruthConfig
from sim.wind import WindConfig, WindProfile

FULL_TOML = """
name = "my-case"
description = "everything once"
duration_s = 120.0
seed = 5
x0 = [50.0, 45.0, 0.0, 0.0]

[wind.profile]
speed_m_s = 12.0
kind = "log"
z0_m = 0.05
[wind.turbulence]
intensity = 0.08
model = "von_karman"
z_max_m = 500.0
[[wind.events]]
kind = "gust"
t_start_s = 60.0
duration_s = 5.0
magnitude = 2.0

[plant]
added_mass = false
[plant.winch]
F_max_N = 40000.0
[plant.plant]
rate_hz = 200.0

[sensors.gnss_pos]
rate_hz = 5.0
noise_std = [0.1, 0.2]
[sensors.load_cell]
bias = 0.0

[[faults]]
component = "gnss_pos"
kind = "dropout"
start_s = 10.0
end_s = 20.0
"""


def test_builtins_are_the_required_ones():
    need = {"calm", "turbulent-10", "turbulent-18", "sheared", "gusty", "sloped+15",
            "sloped-15", "sensor-faults"}
    assert need <= set(BUILTIN)
    assert BUILTIN["turbulent-10"].wind.turbulence.intensity == 0.10
    assert BUILTIN["turbulent-10"].wind.profile.speed_m_s == 10.0
    assert BUILTIN["sloped-15"].wind.profile.slope_deg == -15.0
    assert BUILTIN["calm"].wind.turbulence.intensity == 0.0
    eog = BUILTIN["gusty"].wind.events[0]
    assert eog.kind == "eog" and 0.0 < eog.t_start_s < BUILTIN["gusty"].duration_s
    assert len(BUILTIN["sensor-faults"].faults) >= 4


def test_full_toml_loads_every_section(tmp_path):
    path = tmp_path / "case.toml"
    path.write_text(FULL_TOML)
    for sc in (Scenario.from_toml(FULL_TOML), load_scenario(path)):
        assert sc.name == "my-case" and sc.seed == 5 and sc.duration_s == 120.0
        assert sc.x0 == (50.0, 45.0, 0.0, 0.0)
        assert sc.wind.profile.kind == "log" and sc.wind.profile.speed_m_s == 12.0
        assert sc.wind.turbulence.model == "von_karman"
        assert sc.wind.events[0].magnitude == 2.0
        assert sc.plant.added_mass is False and sc.plant.rope_elasticity is True
        assert sc.plant.winch.F_max_N == 40000.0 and sc.plant.plant.rate_hz == 200.0
        assert sc.sensors.specs["gnss_pos"].noise_std == (0.1, 0.2)
        assert sc.sensors.specs["load_cell"].bias == (0.0,)
        assert sc.faults[0].component == "gnss_pos"


@pytest.mark.parametrize(("old", "new", "needle"), [
    ("seed = 5", "sead = 5", "scenario: unknown key(s) sead"),
    ("intensity = 0.08", "intensty = 0.08", "wind.turbulence: unknown key(s) intensty"),
    ("kind = \"log\"", "knd = \"log\"", "wind.profile: unknown key(s) knd"),
    ("magnitude = 2.0", "magnitud = 2.0", "wind.events[0]: unknown key(s) magnitud"),
    ("added_mass = false", "added_mas = false", "plant: unknown key(s) added_mas"),
    ("F_max_N = 40000.0", "Fmax = 40000.0", "plant.winch: unknown key(s) Fmax"),
    ("rate_hz = 5.0", "rate = 5.0", "sensors.gnss_pos: unknown key(s) rate"),
    ("end_s = 20.0", "ends = 20.0", "fault: unknown key(s) ends"),
    ("intensity = 0.08", "intensity = -0.08", "TurbulenceConfig.intensity = -0.08"),
    ("t_start_s = 60.0", "t_start_s = 118.0", "wind event 0 (gust) spans [118, 123] s"),
    ("component = \"gnss_pos\"", "component = \"gps\"", "Fault.component = 'gps' does not exist"),
    ("start_s = 10.0\nend_s = 20.0", "start_s = 130.0\nend_s = 140.0",
     "fault 0 (gnss_pos.dropout) starts at 130 s"),
])
def test_bad_toml_is_an_error_naming_it(old, new, needle):
    assert old in FULL_TOML
    with pytest.raises(ValueError) as exc:
        Scenario.from_toml(FULL_TOML.replace(old, new, 1))
    assert needle in str(exc.value)


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_toml_round_trip_of_every_builtin(name, tmp_path):
    sc = BUILTIN[name]
    path = tmp_path / f"{name}.toml"
    sc.to_toml(path)
    assert Scenario.from_toml(path) == sc


def test_a_run_too_short_for_its_events_says_what_to_do(tmp_path):
    """Shortened past its events or faults a scenario is refused with what to do: the
    duration its events need, or the scenario written to a file to edit; the file, with
    the events moved into the run, is a valid 20 s scenario."""
    gusty = load_scenario("gusty")
    with pytest.raises(ValueError, match=r"event 0 \(eog\) spans \[300, 310.5\].*more than "
                       r"458 s.*load_scenario\('gusty'\)\.to_toml\('gusty\.toml'\)"):
        gusty.with_(duration_s=20.0)
    with pytest.raises(ValueError, match=r"fault 0 \(gnss_pos.dropout\) starts at 100 s.*more "
                       r"than 420 s.*to_toml"):
        load_scenario("sensor-faults").with_(duration_s=60.0)
    path = tmp_path / "gusty.toml"
    gusty.to_toml(path)
    text = path.read_text().replace("t_start_s = 300.0", "t_start_s = 5.0").replace(
        "t_start_s = 450.0", "t_start_s = 12.0").replace("duration_s = 600.0", "duration_s = 20.0")
    path.write_text(text)
    short = load_scenario(path)
    assert short.duration_s == 20.0
    assert [ev.t_start_s for ev in short.wind.events] == [5.0, 12.0]


def test_unknown_scenario_name_lists_the_builtins():
    with pytest.raises(ValueError, match=r"unknown scenario 'windy'.*calm"):
        get_scenario("windy")


def test_build_is_deterministic_per_seed():
    sc = BUILTIN["turbulent-10"].with_(duration_s=60.0)
    a, b, c = sc.build(), sc.build(), sc.build(seed=11)
    t = np.linspace(0, 60, 7)
    np.testing.assert_array_equal(a.wind.sample(100.0, 200.0, t), b.wind.sample(100.0, 200.0, t))
    assert not np.array_equal(a.wind.sample(100.0, 200.0, t), c.wind.sample(100.0, 200.0, t))


def test_model_only_scenario_reproduces_the_model_closed_loop_exactly():
    sc = Scenario("model-only", wind=WindConfig(WindProfile(10.0)),
                  plant=TruthConfig.model_only(), duration_s=560.0)
    a = run(BaselineController(), scenario=sc)
    b = run(BaselineController(), duration_s=560.0, wind=(10.0, 0.0))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.metrics.energy_J == b.metrics.energy_J
    assert a.metrics.cycles >= 1


class _GnssEstimator:
    """Test double: latest GNSS fix and the anemometer as the wind; records what it got."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, tuple[Measurement, ...]]] = []

    def reset(self, x0: np.ndarray, wind0: np.ndarray, t0: float = 0.0) -> None:
        self.x, self.w = np.array(x0, dtype=float), np.array(wind0, dtype=float)

    def step(self, t: float, u: np.ndarray, measurements) -> Estimate:
        self.calls.append((t, tuple(measurements)))
        for m in measurements:
            if m.sensor == "gnss_pos":
                self.x[:2] = m.value
            elif m.sensor == "gnss_vel":
                self.x[2:] = m.value
        return Estimate(t, self.x.copy(), self.w.copy())


def test_estimator_hook_gets_time_stamped_multirate_measurements():
    sc = BUILTIN["sensor-faults"].with_(duration_s=120.0, faults=(
        *[f for f in BUILTIN["sensor-faults"].faults if f.start_s < 120.0],))
    est = _GnssEstimator()
    r = run(BaselineController(), scenario=sc, estimator=est)
    assert not r.terminated_early
    assert len(est.calls) == len(r.control["t"])
    for t, ms in est.calls:
        assert all(m.t <= t + 1e-9 for m in ms)  # nothing from the future
    got = {m.sensor for m in r.measurements}
    assert got == set(CHANNELS)
    gnss_t = np.array([m.t for m in r.measurements if m.sensor == "gnss_pos"])
    assert not np.any((gnss_t >= 100.0 + 1e-6) & (gnss_t < 110.0 - 1e-6))  # dropout: absent
    assert np.sum((gnss_t > 90.0) & (gnss_t < 100.0)) >= 99  # 10 Hz around it
    # the controller flew on the estimate: the latest fix, 50-150 ms old (latency + rate),
    # except in the dropout, where this test double does not predict
    ct = r.control["t"]
    x_true = r.x[np.searchsorted(r.t, ct - 1e-9)]
    ok = (ct < 100.0) | (ct > 111.0)
    err = np.abs(r.control["x_est"][ok, :2] - x_true[ok, :2])
    assert 0.0 < np.max(err) < 2.0


@pytest.fixture(scope="module")
def builtin_runs():
    return {name: run(BaselineController(), scenario=sc) for name, sc in BUILTIN.items()}


def test_baseline_flies_every_builtin_without_crashing(builtin_runs):
    for name, r in builtin_runs.items():
        m = r.metrics
        ends = [e for e in r.events if e.terminal]
        assert len(ends) <= 1, name
        if ends:  # ended cleanly, at the event, with the event in the result
            assert ends[0].kind in ("ground_contact", "rope_break", "winch_contact"), name
            assert r.t[-1] == pytest.approx(ends[0].t), name
        else:
            assert r.duration_s == pytest.approx(600.0), name
        assert math.isfinite(m.energy_J), name
        assert r.meta["scenario"] == name
        assert set(m.violations) >= {"rope_speed_min", "rope_speed_max", "rope_length_max",
                                     "altitude_min", "rope_force_abm_max"}


def test_limits_are_judged_on_the_truth_at_the_plant_rate(builtin_runs):
    r = builtin_runs["turbulent-10"]
    v = r.outputs["v_r"]
    np.testing.assert_array_equal(v, r.outputs["v_d"])  # the drum's rope speed
    over = v > r.limits.v_r_max
    viol = r.metrics.violations["rope_speed_max"]
    assert viol.seconds_beyond == pytest.approx(np.sum(np.diff(r.t, append=r.t[-1])[over]))
    assert viol.worst_excess == pytest.approx(np.max(v) - r.limits.v_r_max)
    # the truth differs from what the controller commanded: the drive and rope lag
    assert not np.allclose(r.u[:-1, 0], np.repeat(r.control["F_rw_cmd"], 2)[: len(r.u) - 1])


def test_same_seed_same_closed_loop_run_bit_for_bit():
    sc = BUILTIN["sensor-faults"].with_(duration_s=60.0, faults=())
    a = run(BaselineController(), scenario=sc, estimator=_GnssEstimator())
    b = run(BaselineController(), scenario=sc, estimator=_GnssEstimator())
    c = run(BaselineController(), scenario=sc, estimator=_GnssEstimator(), seed=99)
    np.testing.assert_array_equal(a.x, b.x)
    assert [(m.sensor, m.t, *m.value) for m in a.measurements] == \
        [(m.sensor, m.t, *m.value) for m in b.measurements]
    assert not np.array_equal(a.x, c.x)


def test_a_built_world_flies_and_records_its_own_seed():
    """``run(ctrl, scenario=sc.build(3), seed=7)`` flew seed 3 and recorded 7 (without
    ``seed``, the scenario's 10): the world knows its seed, and a seed that disagrees is an
    error."""
    sc = BUILTIN["turbulent-10"].with_(duration_s=1.0)
    assert run(BaselineController(), scenario=sc.build(3)).meta["seed"] == 3
    assert run(BaselineController(), scenario=sc.build(3), seed=3).meta["seed"] == 3
    assert run(BaselineController(), scenario=sc, seed=3).meta["seed"] == 3
    assert run(BaselineController(), scenario=sc).meta["seed"] == sc.seed == 10
    with pytest.raises(ValueError, match=r"run: seed = 7 is not the seed the world was "
                                         r"built with \(3\)"):
        run(BaselineController(), scenario=sc.build(3), seed=7)


def test_the_wind_field_depends_on_the_scenarios_duration_as_runs_docstring_says():
    """A 20 s run of the 600 s scenario flies the first 20 s of its 600 s field, not the
    20 s field ``magnus-mpc simulate --duration 20`` flies (``scenario.with_(duration_s=20)``)."""
    sc = BUILTIN["turbulent-10"]
    long = run(BaselineController(), scenario=sc, duration_s=20.0, seed=1)
    cli = run(BaselineController(), scenario=sc.with_(duration_s=20.0), seed=1)
    assert long.duration_s == pytest.approx(20.0) and cli.duration_s == pytest.approx(20.0)
    assert not np.allclose(long.wind, cli.wind)
