"""Spin-limit sweep: limits respected, net objective non-decreasing in the limit."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from magnus_mpc.cycle import formulation
from magnus_mpc.cycle.solve import spin_limit_sweep


def test_spin_sweep_monotone_and_limited():
    rpm = (75.0, 225.0)
    cycles = spin_limit_sweep(rpm, n_starts=1)
    nets = [c.net_objective_W for c in cycles]
    for r, c in zip(rpm, cycles, strict=True):
        assert c.accepted
        w_max = r * math.pi / 30.0
        assert c.limits.w_cyl_max == pytest.approx(w_max)
        assert np.abs(c.u[:, 1]).max() <= w_max * (1 + 1e-6)
    assert all(b >= a for a, b in itertools.pairwise(nets))
    # a spin limit that binds costs power: 75 rpm is far below the ~280 rpm the free cycle uses
    assert nets[0] < 0.6 * nets[-1]


def test_spin_limit_basis_diameter_doubles_the_allowed_spin():
    f = formulation(4, 3, spin_limit_rpm=100.0, spin_limit_basis="diameter")
    assert f.limits.w_cyl_max == pytest.approx(2 * 100.0 * math.pi / 30.0)
    with pytest.raises(ValueError, match="spin_limit_basis"):
        formulation(4, 3, spin_limit_rpm=100.0, spin_limit_basis="chord")
    with pytest.raises(ValueError, match="ascending"):
        spin_limit_sweep((150.0, 100.0))
