"""Offline periodic-cycle optimizer (spec section 6).

``optimize(formulation(4, 3))`` returns a ``Cycle``, the MPC's reference.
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
