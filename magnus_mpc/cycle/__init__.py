"""Offline periodic-cycle optimizer (spec section 6).

Typical use (SI units throughout)::

    from magnus_mpc.cycle import Cycle, formulation, optimize
    cyc = optimize(formulation(4, 3), params, n_starts=3)   # raises CycleOptimizationError
    x, u = cyc.at(t)             # state [x, z, vx, vz], controls [F_rw, w_cyl]; t mod t_f
    s = cyc.progress_of(x_meas, hint=s_prev)    # nearest reference point, progress in [0, 1)
    x_ref, u_ref = cyc.at_progress(s)
    cyc.save("cycle.npz"); Cycle.load("cycle.npz", expected_params=params)

Contract for the MPC: ``at`` and ``at_progress`` accept scalars or arrays and
are periodic; they evaluate the collocation polynomials, so they are exact on
the optimizer's grid and smooth between grid points. ``progress_of`` with a
``hint`` searches only ``hint +- window`` (default 0.15 of a cycle). Figures:
``average_power_W`` (power-only), ``net_objective_W``, ``energy_J``,
``cycle_time_s``, ``phase_labels`` / ``phase_durations_s``; ``solver`` holds the
IPOPT status and statistics, ``metadata`` the params, limits, wind and
formulation that made the cycle (``cyc.params``, ``cyc.limits``, ``cyc.wind``).
"""

from magnus_mpc.cycle.formulations import CASES, Formulation, Phase, RatePenalty, formulation
from magnus_mpc.cycle.reference import Cycle, ParamsMismatchError
from magnus_mpc.cycle.solve import (
    STATUS_ACCEPTED,
    CycleOptimizationError,
    SolverOptions,
    optimize,
)

__all__ = [
    "CASES",
    "STATUS_ACCEPTED",
    "Cycle",
    "CycleOptimizationError",
    "Formulation",
    "ParamsMismatchError",
    "Phase",
    "RatePenalty",
    "SolverOptions",
    "formulation",
    "optimize",
]
