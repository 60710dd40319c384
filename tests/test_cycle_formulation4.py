"""Formulation 4 (cases 1-3): regression against the study, limits, periodicity, replay."""

from __future__ import annotations

import numpy as np
import pytest

from magnus_mpc.cli.optimize import replay_cycle
from magnus_mpc.cycle import formulation, optimize
from magnus_mpc.model import Model
from magnus_mpc.params import SystemParams

# Pinned values of this optimizer (default mesh: search on 30, refine on 60 intervals per
# phase; one generated start), W.
# The study quotes 91.45 / 93.23 / 89.12 kW; an independent re-solve 96.5 / 100.7 / 91.9 kW.
PINNED_PAVG_W = {1: 96329.0, 2: 100991.0, 3: 92195.0}
STUDY_PAVG_W = {1: 91450.0, 2: 93230.0, 3: 89120.0}


@pytest.fixture(scope="module", params=[1, 2, 3])
def solved(request):
    case = request.param
    return case, optimize(formulation(4, case), n_starts=1)


def test_power_pinned_and_beats_study(solved):
    case, cyc = solved
    assert cyc.accepted
    assert cyc.solver["status"] == "Solve_Succeeded"
    assert cyc.average_power_W == pytest.approx(PINNED_PAVG_W[case], rel=0.005)
    assert cyc.average_power_W > STUDY_PAVG_W[case]
    # the net objective subtracts a positive penalty
    assert cyc.penalty_J > 0
    assert cyc.net_objective_W < cyc.average_power_W
    assert cyc.energy_J == pytest.approx(cyc.average_power_W * cyc.cycle_time_s, rel=1e-9)


def test_power_matches_independent_quadrature(solved):
    """Pavg from a dense trapezoid of P(t) recomputed by the model on the interpolated cycle."""
    _, cyc = solved
    t = np.linspace(0.0, cyc.cycle_time_s, 20001)
    x, u = cyc.at(t)
    p = Model().outputs(x, u, (10.0, 0.0), smooth=False)["P"]
    pavg = np.trapezoid(p, t) / cyc.cycle_time_s
    assert pavg == pytest.approx(cyc.average_power_W, rel=2e-3)


def test_periodic_and_within_limits(solved):
    case, cyc = solved
    assert np.allclose(cyc.x[0], cyc.x[-1], atol=1e-5)
    if case == 3:
        assert np.allclose(cyc.u[0], cyc.u[-1], atol=1e-3)
    lim = cyc.limits
    y = Model().outputs(cyc.x, cyc.u, (10.0, 0.0), smooth=True)
    tol = 1e-6
    assert np.all(cyc.x[:, 1] >= lim.z_min - tol)
    assert np.all(y["v_r"] <= lim.v_r_max + tol)
    assert np.all(y["v_r"] >= lim.v_r_min - tol)
    assert np.all(cyc.u[:, 0] >= -tol)
    assert np.all(y["F_r_abm"] <= lim.F_r_max * (1 + tol))
    assert np.all(y["Omega"] <= lim.omega_max + tol)
    assert np.all(y["l_r"] <= lim.l_r_max * (1 + tol))
    assert lim.l_r_max == (1600.0 if case == 2 else 800.0)
    # v_z sign per phase
    asc = cyc.phase == cyc.phase_labels.index("A")
    dsc = cyc.phase == cyc.phase_labels.index("D")
    assert np.all(cyc.x[asc, 3] >= -tol)
    assert np.all(cyc.x[dsc, 3] <= tol)
    # the rope-strength limit binds on the power stroke
    assert y["F_r_abm"].max() > 0.99 * lim.F_r_max


def test_shape_near_vertical_far_from_winch(solved):
    _, cyc = solved
    asc = cyc.phase == cyc.phase_labels.index("A")
    xa, za = cyc.x[asc, 0], cyc.x[asc, 1]
    assert np.ptp(xa) < 0.2 * np.ptp(za)
    assert xa.min() > 0.6 * cyc.limits.l_r_max
    assert 60.0 < cyc.cycle_time_s < 130.0


def test_replay_through_plant_agrees(solved):
    _, cyc = solved
    rep = replay_cycle(cyc)
    assert rep["replay_completed"] == 1.0
    assert rep["replay_power_error_rel"] < 0.01
    assert rep["closure_error"] < 5.0


def test_other_params_are_the_ones_optimized():
    """The cycle obeys the caller's model (a 300 kg ABM), not the default one."""
    heavy_p = SystemParams(m_abm=300.0)
    heavy = optimize(formulation(4, 3, intervals_per_phase=30), heavy_p, n_starts=1)
    assert heavy.accepted and heavy.params.m_abm == 300.0
    d = heavy.degree
    idx = np.array([i for i in range(len(heavy.t) - 1) if i % d != 0])
    h = 1e-5
    fd = (heavy.at(heavy.t[idx] + h)[0] - heavy.at(heavy.t[idx] - h)[0]) / (2 * h)
    x, u = heavy.x[idx], heavy.u[idx]
    err_heavy = np.abs(fd - Model(heavy_p).xdot(x, u, smooth=True)).max()
    err_default = np.abs(fd - Model().xdot(x, u, smooth=True)).max()
    assert err_heavy < 1e-3
    assert err_default > 1.0
    # 91.62 kW is the default machine's value on this mesh
    assert abs(heavy.average_power_W - 91618.0) > 0.005 * 91618.0
