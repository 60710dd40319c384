"""Metrics on synthetic signals whose answers are known."""

import math

import numpy as np
import pytest

from magnus_mpc.params import Limits
from sim.metrics import compute_metrics, cycle_starts, winch_energy


def _square_cycle(period=100.0, duty=0.6, dt=0.01, n_cycles=4.3, v_out=4.0, v_in=-6.0):
    t = np.arange(0, period * n_cycles, dt)
    phase = (t % period) / period
    v_r = np.where(phase < duty, v_out, v_in)
    v_r[0] = 0.0
    return t, v_r


def test_cycle_starts_of_a_square_wave():
    t, v_r = _square_cycle()
    s = cycle_starts(t, v_r)
    np.testing.assert_allclose(t[s], [100.0, 200.0, 300.0, 400.0], atol=0.011)


def test_short_blips_are_not_cycles():
    t, v_r = _square_cycle()
    v_r = v_r.copy()
    blip = (t > 150.0) & (t < 150.5)  # a 0.5 s dip inside a reel-out phase
    v_r[blip] = -1.0
    blip2 = (t > 180.0) & (t < 180.3)  # a 0.3 s reel-out blip inside reel-in
    v_r[blip2] = 1.0
    np.testing.assert_allclose(t[cycle_starts(t, v_r)], [100.0, 200.0, 300.0, 400.0],
                               atol=0.011)


def test_a_stop_and_back_in_mid_reel_out_is_not_a_cycle():
    """A reel-in of 5 s that takes back 30 m of the 120 m paid out (a fault holding the
    machine, then reel-out again) is not a cycle boundary: counted as one, the fault
    matrix's dead-spin-drive run had a 47 s "cycle" at 137 % of the reference's power.
    One that takes back more than half of it is (``min_retract_fraction``)."""
    t, v_r = _square_cycle()  # reel-out over 100-160 s at 4 m/s, reel-in to 200 s
    v_r = v_r.copy()
    back = (t > 130.0) & (t < 135.0)
    v_r[back] = -6.0
    np.testing.assert_allclose(t[cycle_starts(t, v_r)], [100.0, 200.0, 300.0, 400.0],
                               atol=0.011)
    deep = (t > 130.0) & (t < 145.0)  # 90 m back of 120 m: a (short) cycle
    v_r[deep] = -6.0
    np.testing.assert_allclose(t[cycle_starts(t, v_r)], [100.0, 145.0, 200.0, 300.0, 400.0],
                               atol=0.011)


def test_average_power_over_whole_cycles_only():
    t, v_r = _square_cycle()
    F = np.where(v_r > 0, 20000.0, 5000.0)
    n = len(t)
    x = np.column_stack([np.full(n, 100.0), np.full(n, 100.0), np.zeros(n), np.zeros(n)])
    u = np.column_stack([F, np.zeros(n)])
    y = {"v_r": v_r, "Omega": np.zeros(n), "l_r": np.full(n, 141.0),
         "F_r_abm": F}
    m = compute_metrics(t, x, u, y, Limits())
    # per cycle: 60 s at 80 kW out, 40 s at 30 kW in -> (4.8 MJ - 1.2 MJ) / 100 s = 36 kW
    assert m.average_power_W == pytest.approx(36000.0, rel=2e-3)
    assert m.cycles == 3
    assert m.cycle_time_s == pytest.approx(100.0, abs=0.02)
    assert m.violations["rope_speed_min"].seconds_beyond == 0.0


def test_violation_time_and_worst_excess():
    t = np.arange(0, 10, 0.01)
    n = len(t)
    z = np.where((t >= 2.0) & (t < 3.5), 30.0, 50.0)  # 1.5 s at 2 m below the 32 m limit
    x = np.column_stack([np.full(n, 10.0), z, np.zeros(n), np.zeros(n)])
    u = np.zeros((n, 2))
    y = {"v_r": np.zeros(n), "Omega": np.zeros(n), "l_r": np.full(n, 60.0),
         "F_r_abm": np.zeros(n)}
    m = compute_metrics(t, x, u, y, Limits())
    v = m.violations["altitude_min"]
    assert v.seconds_beyond == pytest.approx(1.5, abs=0.011)
    assert v.worst_excess == pytest.approx(2.0)
    assert math.isnan(m.average_power_W) and m.cycles == 0
    assert m.to_dict()["average_power_W"] is None


def test_winch_energy_zoh_trapezoid():
    t = np.linspace(0, 10, 101)
    v = 0.5 * t  # linear rope speed, constant force: E = F * integral(v) = F * 25
    assert winch_energy(t, np.full(101, 1000.0), v)[-1] == pytest.approx(25000.0)


def test_run_starting_late_in_reel_in_counts_its_first_reel_out():
    t, v_r = _square_cycle()
    k = np.searchsorted(t, 99.5)  # start 0.5 s before the end of a reel-in phase
    t2, v2 = t[k:] - t[k], v_r[k:]
    np.testing.assert_allclose(t2[cycle_starts(t2, v2)], [0.5, 100.5, 200.5, 300.5],
                               atol=0.011)
