"""Faults: each kind takes effect; unknown components and kinds are errors."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from magnus_mpc.measurements import Measurement
from sim.faults import FAULT_KINDS, Fault, FaultSchedule
from sim.sensors import SensorConfig, SensorSpec, SensorSuite
from sim.truth import TruthConfig, TruthPlant

WIND = np.array([10.0, 0.0])
X0 = np.array([300.0, 300.0, 0.0, 0.0])
U = np.array([12_000.0, 25.0])


def _run(faults: list[Fault], seconds: float = 4.0, cfg: TruthConfig | None = None,
         u: np.ndarray = U) -> tuple[dict[str, list[Measurement]], dict[str, list], TruthPlant]:
    sched = FaultSchedule(faults)
    plant = TruthPlant(config=cfg if cfg is not None else TruthConfig.model_only())
    plant.reset(X0, u0=u)
    quiet = {k: SensorSpec(10.0, (0.01,), (0.0,)) for k in ("load_cell", "tachometer")}
    suite = SensorSuite(SensorConfig(quiet), wind=None, rng=0, faults=sched)
    got: dict[str, list[Measurement]] = defaultdict(list)
    truth: dict[str, list] = defaultdict(list)
    for _ in range(round(seconds / plant.dt)):
        sched.apply_to_plant(plant.t, plant)
        plant.step(u, WIND)
        for m in suite.step(plant.t, plant):
            got[m.sensor].append(m)
            truth[m.sensor].append(plant.output("F_winch") if m.sensor == "load_cell"
                                   else plant.x[:2].copy())
    return got, truth, plant


def _in(ms: list[Measurement], a: float, b: float) -> list[Measurement]:
    return [m for m in ms if a <= m.t < b]


def test_dropout_removes_samples():
    got, _, _ = _run([Fault("gnss_pos", "dropout", 1.0, 2.0)])
    # 10 Hz; windows offset by half a period from the sample instants
    assert len(_in(got["gnss_pos"], 1.05, 1.95)) == 0
    assert len(_in(got["gnss_pos"], 2.05, 2.95)) == 9
    assert len(_in(got["gnss_vel"], 1.05, 1.95)) == 9


def test_stuck_repeats_the_last_good_value():
    got, _, _ = _run([Fault("gnss_pos", "stuck", 1.0, 2.0)])
    before = _in(got["gnss_pos"], 0.0, 1.0)[-1].value
    during = [m.value for m in _in(got["gnss_pos"], 1.05, 1.95)]
    assert len(during) == 9
    for v in during:
        np.testing.assert_array_equal(v, before)
    after = _in(got["gnss_pos"], 2.0, 3.0)
    assert not np.array_equal(after[-1].value, before)  # the ABM moved on


def test_bias_and_drift_offset_the_load_cell():
    got, truth, _ = _run([Fault("load_cell", "bias", 1.0, 2.0, 500.0),
                          Fault("load_cell", "drift", 2.0, 4.0, 100.0)])
    err = np.array([m.value[0] for m in got["load_cell"]]) - np.array(truth["load_cell"])
    bias = 0.0  # the quiet spec used here has no bias of its own
    t = np.array([m.t for m in got["load_cell"]])
    np.testing.assert_allclose(err[(t >= 1.0) & (t < 2.0)], bias + 500.0, atol=0.1)
    m = (t >= 2.0) & (t < 4.0)
    np.testing.assert_allclose(err[m], bias + 100.0 * (t[m] - 2.0), atol=0.1)
    np.testing.assert_allclose(err[t < 1.0], bias, atol=0.1)


def test_noise_scaling_scales_the_noise():
    got, truth, _ = _run([Fault("load_cell", "noise", 0.0, math.inf, 300.0)], seconds=10.0)
    err = np.array([m.value[0] for m in got["load_cell"]]) - np.array(truth["load_cell"])
    assert err.std() == pytest.approx(0.01 * 300.0, rel=0.3)  # 100 samples


def test_winch_force_cap_limits_the_delivered_force():
    cfg = TruthConfig(**{**dict.fromkeys(TruthConfig.SWITCHES, False), "winch_drive": True})
    _, _, p_ok = _run([], 2.0, cfg)
    _, _, p_cap = _run([Fault("winch", "force_cap", 0.5, math.inf, 4000.0)], 2.0, cfg)
    assert p_ok.output("F_winch") == pytest.approx(12_000.0, rel=1e-3)
    assert p_cap.output("F_winch") == pytest.approx(4000.0, rel=1e-3)


def test_spin_drive_failure_spins_the_cylinder_down():
    cfg = TruthConfig(**{**dict.fromkeys(TruthConfig.SWITCHES, False), "spin_drive": True})
    _, _, p_ok = _run([], 6.0, cfg)
    _, _, p_dead = _run([Fault("spin_drive", "failure", 1.0, math.inf, 0.0)], 6.0, cfg)
    assert p_ok.output("w_cyl") == pytest.approx(25.0, rel=1e-6)
    # target 0: accel-limited (5 rad/s^2) down to w = tau * 5 = 1.5 rad/s at 4.7 s after the
    # failure, then first order (tau = 0.3 s): 1.5 exp(-1) rad/s at 5.0 s after it
    assert p_dead.output("w_cyl") == pytest.approx(1.5 * math.exp(-1.0), rel=0.01)


def test_rope_snag_pulls_the_abm_but_not_the_load_cell():
    _, _, p_ok = _run([], 1.0)
    _, _, p_snag = _run([Fault("rope", "snag", 0.0, math.inf, 5000.0)], 1.0)
    assert p_snag.output("F_winch") == pytest.approx(p_ok.output("F_winch"), rel=1e-12)
    assert p_snag.output("F_rope_abm") == pytest.approx(12_000.0 + 5000.0, rel=1e-12)
    # pulled toward the winch: less far out after 1 s
    assert np.hypot(*p_snag.x[:2]) < np.hypot(*p_ok.x[:2]) - 0.5


def test_every_kind_has_a_test_above():
    kinds = {k for ks in FAULT_KINDS.values() for k in ks}
    assert kinds == {"dropout", "stuck", "bias", "drift", "noise", "force_cap", "failure", "snag"}


def test_unknown_component_or_kind_is_an_error():
    with pytest.raises(ValueError, match=r"'lidar' does not exist"):
        Fault("lidar", "dropout", 0.0)
    with pytest.raises(ValueError, match=r"'explode' is not a fault of 'winch'"):
        Fault("winch", "explode", 0.0)
    with pytest.raises(ValueError, match=r"'dropout' is not a fault of 'winch'"):
        Fault("winch", "dropout", 0.0)
    with pytest.raises(ValueError, match="end_s"):
        Fault("gnss_pos", "dropout", 5.0, 4.0)
    with pytest.raises(ValueError, match="magnitude"):
        Fault("spin_drive", "failure", 1.0, 2.0, 1.5)
    with pytest.raises(ValueError, match=r"unknown key.*strat_s"):
        Fault.from_dict({"component": "rope", "kind": "snag", "strat_s": 1.0})
    with pytest.raises(ValueError, match=r"fault 0 \(rope.snag\) starts at 100 s"):
        FaultSchedule([Fault("rope", "snag", 100.0)]).check_within(60.0)
