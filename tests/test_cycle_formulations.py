"""Formulations 1-3, site conditions and the study's feasible-region analysis."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import find_peaks

from magnus_mpc.aero import cd, cl
from magnus_mpc.cycle import formulation, optimize
from magnus_mpc.cycle.analysis import feasible_regions
from magnus_mpc.site import WindProfile


def _loops(cyc) -> int:
    t = np.linspace(0.0, cyc.cycle_time_s, 3000)
    x, _ = cyc.at(t)
    peaks, _ = find_peaks(np.concatenate([x[:, 1], x[:1, 1]]), prominence=15.0)
    return len(peaks)


def test_formulation1_loops_fall_with_lambda():
    # the search mesh only (the default refines on 300 intervals after the search)
    many = optimize(formulation(1, 1, intervals_per_phase=150), n_starts=5)
    few = optimize(formulation(1, 4, intervals_per_phase=150), n_starts=1)
    for cyc in (many, few):
        assert cyc.accepted
        assert cyc.cycle_time_s == pytest.approx(300.0)
        assert np.allclose(cyc.x[0], [40.0, 40.0, 0.0, 0.0], atol=1e-6)
        assert np.allclose(cyc.x[-1], cyc.x[0], atol=1e-6)
    # multi-start finds a many-loop optimum for the smallest weight
    assert _loops(many) >= 3
    assert _loops(few) <= 2
    assert many.net_objective_W > few.net_objective_W
    # the best of several starts is at least as good as each start
    nets = [s["net_objective_W"] for s in many.solver["starts"] if s["accepted"]]
    assert many.net_objective_W == pytest.approx(max(nets))


def test_formulation2_phases_and_horizon():
    cyc = optimize(formulation(2, 1), n_starts=1)
    assert cyc.phase_labels == ("A", "D")
    assert sum(cyc.phase_durations_s) == pytest.approx(300.0, rel=1e-9)
    assert np.allclose(cyc.x[0, :2], [40.0, 40.0], atol=1e-6)
    assert np.allclose(cyc.x[-1], cyc.x[0], atol=1e-6)
    assert _loops(cyc) == 1
    two = optimize(formulation(2, 2, intervals_per_phase=20), n_starts=1)
    assert two.phase_labels == ("A1", "D1", "A2", "D2")
    assert _loops(two) == 2


def test_formulation3_short_cycle_near_winch_with_scaled_weight():
    si = optimize(formulation(3, 1), n_starts=1)
    scaled = optimize(formulation(3, 1, penalty_scale=0.2), n_starts=1)
    assert si.accepted and scaled.accepted
    # spec 6: the ~12 s cycle near the winch appears with 0.2 x the printed weight
    assert 8.0 < scaled.cycle_time_s < 20.0
    assert np.hypot(scaled.x[:, 0], scaled.x[:, 1]).max() < 150.0
    assert si.cycle_time_s > 3 * scaled.cycle_time_s
    assert scaled.average_power_W > si.average_power_W


@pytest.mark.parametrize("slope", [15.0, -15.0])
def test_sloped_wind_solves(slope):
    cyc = optimize(formulation(4, 3, wind=WindProfile(slope_deg=slope), intervals_per_phase=30),
                   n_starts=1)
    assert cyc.accepted
    assert cyc.metadata["formulation"]["wind"]["slope_deg"] == slope
    assert 80e3 < cyc.average_power_W < 110e3


def test_shear_uses_the_profile():
    """With shear, the optimizer sees stronger wind aloft: a different, better cycle."""
    w = WindProfile(kind="power", alpha=0.14, z_ref_m=10.0)
    cyc = optimize(formulation(4, 3, wind=w, intervals_per_phase=30), n_starts=1)
    assert cyc.accepted
    # uniform 10 m/s gives 92.2 kW (test_cycle_formulation4); 10 m/s at 10 m height with
    # alpha = 0.14 is 15-17 m/s at the cycle's altitudes
    assert cyc.average_power_W > 93.0e3
    z = cyc.x[:, 1]
    assert np.all(w.speed(z) > 10.0)


def test_feasible_regions_physics():
    r = feasible_regions()
    X, Z = np.meshgrid(r.x_m, r.z_m)
    el = np.degrees(np.arctan2(Z, X))
    lr = np.hypot(X, Z)
    inside = lr <= 800.0
    # vertical lift: low elevations (rope can cancel the drag), not above ~60 deg
    assert r.vertical[(el < 20) & inside].all()
    assert not r.vertical[el > 60].any()
    # backward lift: high elevations (descent tilts lift upwind), never at low ones
    assert r.backward[(el > 70) & inside].all()
    assert not r.backward[el < 30].any()
    assert not r.vertical[~inside].any()
    # independent check of the backward criterion from the coefficient maps alone:
    # reel-in at 6 m/s, v_rel = (10 + 6 cos(el), 6 sin(el)); upwind force iff
    # max over Omega of Cl * v_rel_z - Cd * v_rel_x > 0
    om = np.linspace(0.0, 7.0, 71)[:, None]
    th = np.arctan2(Z, X).ravel()[None, :]
    m = cl(om) * 6.0 * np.sin(th) - cd(om) * (10.0 + 6.0 * np.cos(th))
    expect = (m.max(axis=0) >= 0).reshape(X.shape) & inside
    assert np.mean(expect == r.backward) > 0.995
    grid = {"x_m": np.arange(5.0, 805.0, 40.0), "z_m": np.arange(32.0, 805.0, 40.0)}
    slow = feasible_regions(ascent_speed_m_s=0.0, n_omega=15, **grid)
    fast = feasible_regions(ascent_speed_m_s=8.0, n_omega=15, **grid)
    assert slow.vertical.sum() != fast.vertical.sum()
    with pytest.raises(ValueError, match="ascent_speed_m_s"):
        feasible_regions(ascent_speed_m_s=-1.0)
