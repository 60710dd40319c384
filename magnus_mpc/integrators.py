"""Fixed-step discretizations of the model, built as CasADi Functions.

One RK4 definition serves the plant, the estimator's process model and the
MPC's prediction; each composes it with ``magnus_mpc.model`` rather than
writing its own.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["rk4_function"]


def rk4_function(f: ca.Function, name: str = "rk4", substeps: int = 1) -> ca.Function:
    """Classical RK4 over ``dt`` of ``f(x, u, wind, p)``: ``(x, u, wind, p, dt) -> x_next``.

    ``u`` and ``wind`` are held over the step; ``substeps`` RK4 steps of
    ``dt / substeps`` each are taken.
    """
    if substeps < 1:
        raise ValueError(f"rk4_function: substeps must be >= 1, got {substeps}")
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    w = ca.SX.sym("wind", f.size1_in(2))
    p = ca.SX.sym("p", f.size1_in(3))
    dt = ca.SX.sym("dt")
    h = dt / substeps
    xn = x
    for _ in range(substeps):
        k1 = f(xn, u, w, p)
        k2 = f(xn + h / 2 * k1, u, w, p)
        k3 = f(xn + h / 2 * k2, u, w, p)
        k4 = f(xn + h * k3, u, w, p)
        xn = xn + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, u, w, p, dt], [xn], ["x", "u", "wind", "p", "dt"], ["x_next"])
