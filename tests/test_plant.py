"""The first plant: integrator order, energy balance over a run, events."""

import math

import numpy as np
import pytest

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.model import Model
from magnus_mpc.params import Limits
from sim.closed_loop import run
from sim.metrics import winch_energy
from sim.plant import Plant, PlantConfig


def _smooth_input(t):
    return np.array([15000.0 + 3000.0 * math.sin(0.3 * t), 20.0 + 2.0 * math.cos(0.2 * t)])


def test_rk4_converges_at_fourth_order():
    finals = []
    for rate in (50.0, 100.0, 200.0, 400.0):
        p = Plant(config=PlantConfig(rate_hz=rate))
        # the input is sampled at 50 Hz for every rate, so only the integrator differs
        _, x, _ = p.replay([100.0, 150.0, 0.0, 0.0],
                           lambda t: _smooth_input(math.floor(t * 50 + 1e-9) / 50), 10.0)
        finals.append(x[-1])
    e1 = np.linalg.norm(finals[0] - finals[3])
    e2 = np.linalg.norm(finals[1] - finals[3])
    e3 = np.linalg.norm(finals[2] - finals[3])
    # Richardson: successive errors shrink ~2^4 = 16 (against the finest as reference
    # the last ratio is biased low; 10 is a safe floor for 4th order, 2nd order gives 4)
    assert e1 / e2 > 10.0
    assert e2 / e3 > 8.0


def test_energy_balance_over_a_closed_loop_run():
    """Work of rope + aero + buoyancy - weight equals the change of kinetic energy."""
    r = run(BaselineController(), duration_s=300.0)
    m = Model()
    p = m.params
    x, u, w, t = r.x, r.u, r.wind, r.t
    # forces at both ends of each step with the input held over it (ZOH)
    y0 = m.outputs(x[:-1], u[:-1], w[:-1])
    y1 = m.outputs(x[1:], u[:-1], w[1:])
    dt = np.diff(t)

    def work(fx, fz):
        p0 = y0[fx] * x[:-1, 2] + y0[fz] * x[:-1, 3]
        p1 = y1[fx] * x[1:, 2] + y1[fz] * x[1:, 3]
        return float(np.sum(0.5 * (p0 + p1) * dt))

    w_aero = work("F_drag_x", "F_drag_z") + work("F_lift_x", "F_lift_z")
    w_rope = -work("F_rope_x", "F_rope_z")
    w_grav = (p.buoyancy_N - p.weight_N) * (x[-1, 1] - x[0, 1])
    dke = 0.5 * p.m_abm * (x[-1, 2:] @ x[-1, 2:] - x[0, 2:] @ x[0, 2:])
    gross = abs(w_aero) + abs(w_rope) + abs(w_grav)
    assert gross > 1e7  # a real run: tens of MJ flow through the machine
    assert abs(w_aero + w_rope + w_grav - dke) < 1e-5 * gross
    # the rope's work on the ABM is the winch energy plus the lifted rope weight
    e_winch = winch_energy(t, u[:, 0], r.outputs["v_r"])[-1]
    rope_weight_work = float(np.sum(0.5 * (p.w_rope * y0["l_r"] * x[:-1, 3]
                                           + p.w_rope * y1["l_r"] * x[1:, 3]) * dt))
    assert -w_rope == pytest.approx(e_winch + rope_weight_work, rel=1e-6)


def test_ground_contact_ends_the_run():
    p = Plant()
    _, x, _ = p.replay([200.0, 40.0, 0.0, -2.0], lambda t: np.array([40000.0, 0.0]), 60.0)
    assert p.terminated
    assert x[-1, 1] <= 0.0 < x[-2, 1]


def test_rope_overload_is_reported_and_a_break_ends_the_run():
    p = Plant(limits=Limits(F_r_max=20000.0))
    p.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    ev = p.step(np.array([25000.0, 10.0]), np.array([10.0, 0.0]))
    assert [e.kind for e in ev] == ["rope_overload"] and not p.terminated
    assert p.step(np.array([25000.0, 10.0]), np.array([10.0, 0.0])) == []  # once per episode
    ev = p.step(np.array([35000.0, 10.0]), np.array([10.0, 0.0]))
    assert ev[-1].kind == "rope_break" and ev[-1].terminal and p.terminated
    with pytest.raises(RuntimeError):
        p.step(np.array([0.0, 0.0]), np.array([10.0, 0.0]))


def test_negative_force_is_clipped_and_reported():
    a, b = Plant(), Plant()
    a.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    b.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    ev = a.step(np.array([-500.0, 10.0]), np.array([10.0, 0.0]))
    b.step(np.array([0.0, 10.0]), np.array([10.0, 0.0]))
    assert [e.kind for e in ev] == ["negative_force_request"]
    np.testing.assert_array_equal(a.x, b.x)


def test_bad_plant_input():
    with pytest.raises(ValueError, match="rate_hz"):
        PlantConfig(rate_hz=0.0)
    p = Plant()
    with pytest.raises(ValueError, match="altitude"):
        p.reset(np.array([10.0, -1.0, 0.0, 0.0]))
    p.reset(np.array([10.0, 10.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="non-finite"):
        p.step(np.array([np.nan, 0.0]), np.array([10.0, 0.0]))
