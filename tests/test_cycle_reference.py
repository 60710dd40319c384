"""Cycle: interpolation, progress synchronization, save/load, params mismatch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from magnus_mpc.cycle import Cycle, ParamsMismatchError, formulation, optimize
from magnus_mpc.params import Limits, SystemParams


@pytest.fixture(scope="module")
def cyc():
    return optimize(formulation(4, 3), n_starts=1)


def test_at_reproduces_grid_and_is_periodic(cyc):
    x, u = cyc.at(cyc.t[:-1])
    assert np.allclose(x, cyc.x[:-1], rtol=1e-10, atol=1e-8)
    assert np.allclose(u, cyc.u[:-1], rtol=1e-10, atol=1e-6)
    tq = np.array([0.3, 17.2, 55.5, 80.0])
    xa, ua = cyc.at(tq)
    xb, ub = cyc.at(tq + 2 * cyc.cycle_time_s)
    assert np.allclose(xa, xb) and np.allclose(ua, ub)
    x1, u1 = cyc.at(12.5)
    assert x1.shape == (4,) and u1.shape == (2,)


def test_at_is_the_collocation_polynomial(cyc):
    """At interior collocation points the interpolant's derivative equals the model's xdot."""
    from magnus_mpc.model import Model

    d = cyc.degree
    interior = np.array([i for i in range(len(cyc.t) - 1) if i % d != 0])
    t = cyc.t[interior]
    h = 1e-5
    xp, _ = cyc.at(t + h)
    xm, _ = cyc.at(t - h)
    fd = (xp - xm) / (2 * h)
    f = Model().xdot(cyc.x[interior], cyc.u[interior], (10.0, 0.0), smooth=True)
    err = np.abs(fd - f).max(axis=0)
    assert np.all(err < 1e-4 * np.abs(f).max(axis=0))


def test_progress_round_trip(cyc):
    for s in (0.05, 0.3, 0.62, 0.9):
        x, _ = cyc.at_progress(s)
        assert cyc.progress_of(x) == pytest.approx(s, abs=1e-4)
        assert cyc.progress_of(x, hint=s + 0.02) == pytest.approx(s, abs=1e-4)
    x, _ = cyc.at_phase("D", 0.0)
    s_d = cyc.phase_durations_s[0] / cyc.cycle_time_s
    assert np.allclose(x, cyc.at_progress(s_d)[0])
    with pytest.raises(ValueError, match="fraction"):
        cyc.at_phase("D", 1.5)
    with pytest.raises(ValueError, match="phase"):
        cyc.at_phase("Q", 0.5)
    with pytest.raises(ValueError, match="4 finite"):
        cyc.progress_of(np.zeros(3))


def test_save_load_round_trip(cyc, tmp_path):
    path = cyc.save(tmp_path / "c.npz")
    assert path.exists() and path.with_suffix(".json").exists()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["metadata"]["formulation"]["name"] == "4-3"
    assert meta["metadata"]["params"]["m_abm"] == 150.0
    back = Cycle.load(path, expected_params=SystemParams(), expected_limits=Limits())
    for k in ("t", "x", "u", "P", "phase"):
        assert np.array_equal(getattr(back, k), getattr(cyc, k))
    assert back.average_power_W == cyc.average_power_W
    assert back.phase_labels == cyc.phase_labels
    assert back.solver["status"] == cyc.solver["status"]
    assert np.allclose(back.at(33.3)[0], cyc.at(33.3)[0])


def test_params_mismatch_names_fields(cyc, tmp_path):
    path = cyc.save(tmp_path / "c.npz")
    with pytest.raises(ParamsMismatchError) as exc:
        Cycle.load(path, expected_params=SystemParams(m_abm=160.0, rho_air=1.2))
    msg = str(exc.value)
    assert "m_abm" in msg and "rho_air" in msg and "l_cyl" not in msg
    with pytest.raises(ValueError, match="l_r_max"):
        Cycle.load(path, expected_limits=Limits(l_r_max=1600.0))
    with pytest.raises(ValueError, match="cannot read"):
        Cycle.load(tmp_path / "missing.npz")


def test_warm_start_from_saved_cycle(cyc, tmp_path):
    back = Cycle.load(cyc.save(tmp_path / "c.npz"))
    again = optimize(formulation(4, 3), n_starts=1, warm_start=back)
    assert again.solver["starts"][0]["label"] == "warm start"
    assert again.average_power_W == pytest.approx(cyc.average_power_W, rel=1e-4)
    assert again.solver["iterations"] < cyc.solver["iterations"]
