"""The study's heuristic strategy at the study's conditions."""

import numpy as np
import pytest

from magnus_mpc.control.baseline import BaselineConfig, BaselineController, max_winch_force
from magnus_mpc.params import Limits
from sim.closed_loop import run


@pytest.fixture(scope="module")
def study_run():
    return run(BaselineController(), duration_s=800.0)


def test_baseline_lands_near_the_studys_40_kw(study_run):
    m = study_run.metrics
    assert m.cycles >= 2
    assert m.average_power_W == pytest.approx(40150.0, rel=0.10)


def test_baseline_holds_altitude_and_rope_speed_limits(study_run):
    v = study_run.metrics.violations
    for name in ("altitude_min", "rope_speed_min", "rope_speed_max", "rope_force_abm_max",
                 "rope_length_max", "omega_max", "winch_force_min"):
        assert v[name].seconds_beyond == 0.0, name
    assert not study_run.events


def test_baseline_trajectory_is_slanted_and_radial(study_run):
    r = study_run
    v_r = r.outputs["v_r"]
    speed = np.linalg.norm(r.x[:, 2:], axis=1)
    out = (v_r > 3.9)
    # reel-out runs along the rope: the speed is nearly all rope speed ...
    assert np.median(v_r[out] / speed[out]) > 0.95
    # ... on a slanted ray (elevation between 30 and 60 deg), not near vertical
    elev = np.degrees(np.arctan2(r.x[out, 1], r.x[out, 0]))
    assert 30.0 < np.median(elev) < 60.0


def test_spin_is_cut_when_the_rope_force_would_break_the_limit():
    lim = Limits(F_r_max=20000.0)
    r = run(BaselineController(limits=lim), duration_s=120.0, wind=(12.0, 0.0))
    assert r.metrics.max_rope_force_N <= 20000.0 * (1 + 1e-9)
    assert r.metrics.rope_speed_range_m_s[1] <= 4.0
    omega_out = r.outputs["Omega"][r.outputs["v_r"] > 3.9]
    assert np.median(omega_out) < 4.0  # the spin was cut below the 4.51 setting


def test_max_winch_force_solves_the_rope_force_equation():
    x = np.array([300.0, 400.0, 0.0, 0.0])
    F = max_winch_force(x, 50000.0, 2.942)
    e = x[:2] / 500.0
    assert np.hypot(F * e[0], F * e[1] + 2.942 * 500.0) == pytest.approx(50000.0)


@pytest.mark.parametrize(("kw", "needle"), [({"z_bottom": 20.0}, "z_bottom"),
                                            ({"v_out": 5.0}, "v_out"),
                                            ({"z_top": 50.0}, "z_top"),
                                            ({"k_p": -1.0}, "k_p")])
def test_bad_config(kw, needle):
    with pytest.raises(ValueError, match=needle):
        BaselineController(config=BaselineConfig(**kw))
