"""Aerodynamic coefficient maps of the spinning cylinder (spec section 3).

The polynomials are valid for speed ratios ``0 <= Omega <= 7``. Every function
here works on floats, NumPy arrays and CasADi expressions alike, so the
optimizer, the MPC, the UKF and the plant share one definition.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "CD_COEFFS",
    "CL_COEFFS",
    "DEFAULT_SPIN_SIGN_EPS",
    "OMEGA_BEST_CL_MINUS_CD",
    "cd",
    "cl",
    "smooth_sign",
]

#: Cd(Omega) polynomial, highest power first.
CD_COEFFS: tuple[float, ...] = (-0.0211, 0.1837, 0.1183, 0.5)
#: Cl(Omega) polynomial, highest power first.
CL_COEFFS: tuple[float, ...] = (0.0126, -0.2004, 0.7482, 1.3447, 0.0)
#: Speed ratio at which ``Cl - Cd`` peaks (the baseline's reel-out setting), dimensionless.
OMEGA_BEST_CL_MINUS_CD: float = 4.51
#: Default width of the smooth spin sign ``tanh(w / eps)``, rad/s. The cylinder spins
#: at tens of rad/s when it produces lift, so 0.1 rad/s changes no force by more than
#: a part in 10^6 outside a +-0.5 rad/s band around zero spin.
DEFAULT_SPIN_SIGN_EPS: float = 0.1


def _horner(coeffs: tuple[float, ...], x: Any) -> Any:
    acc = coeffs[0] + 0.0 * x
    for c in coeffs[1:]:
        acc = acc * x + c
    return acc


def cd(omega: Any) -> Any:
    """Drag coefficient ``Cd(Omega)`` (dimensionless) of the speed ratio ``Omega``."""
    return _horner(CD_COEFFS, omega)


def cl(omega: Any) -> Any:
    """Lift coefficient ``Cl(Omega)`` (dimensionless) of the speed ratio ``Omega``."""
    return _horner(CL_COEFFS, omega)


def smooth_sign(w: Any, eps: float = DEFAULT_SPIN_SIGN_EPS) -> Any:
    """``tanh(w / eps)``: the differentiable stand-in for ``sign(w)`` (w in rad/s)."""
    if isinstance(w, (ca.SX, ca.MX, ca.DM)):
        return ca.tanh(w / eps)
    return np.tanh(np.asarray(w) / eps)
