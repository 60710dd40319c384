"""The machine's dynamics: one CasADi definition used by every part of the stack.

State ``x = [x, z, vx, vz]`` (m, m, m/s, m/s), input ``u = [F_rw, w_cyl]``
(N, rad/s), wind ``v_w = [v_wx, v_wz]`` (m/s), parameters ``p`` in the order of
``PARAM_NAMES`` (see ``SystemParams.vector``). Spec section 3, signs resolved.

Two variants of the spin sign exist, and nothing else differs between them:

- **exact** (``smooth=False``): ``sign(w_cyl)`` and ``|w_cyl|``. The plant
  (``sim.plant``) and the numeric API default to it.
- **smooth** (``smooth=True``): ``s = tanh(w_cyl / eps)`` and ``|w_cyl| ~ w_cyl s``
  (eps = ``spin_sign_eps``, default 0.1 rad/s). Used wherever gradients are
  taken: the cycle optimizer, the MPC's Jacobians, and the UKF's process model
  (which is the model the controller believes, so it shares the MPC's variant).

``|v_rel|`` carries a floor of ``V_REL_FLOOR`` (1e-6 m/s) inside the square root
so that a zero relative wind gives finite (zero-lift) forces instead of NaN.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from magnus_mpc.aero import DEFAULT_SPIN_SIGN_EPS, cd, cl
from magnus_mpc.params import SystemParams, displaced_air_mass

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "PARAM_NAMES",
    "STATE_NAMES",
    "V_REL_FLOOR",
    "WIND_NAMES",
    "Model",
    "model_terms",
]

STATE_NAMES: tuple[str, ...] = ("x", "z", "vx", "vz")
INPUT_NAMES: tuple[str, ...] = ("F_rw", "w_cyl")
WIND_NAMES: tuple[str, ...] = ("v_wx", "v_wz")
PARAM_NAMES: tuple[str, ...] = ("m_abm", "g", "l_cyl", "r_cyl", "rho_air", "w_rope")
#: Scalar outputs, in order. Units: v_r m/s, P W, Omega/Cl/Cd 1, v_rel m/s, l_r m,
#: forces N. ``F_r_abm`` is the ABM-side rope-force magnitude (the one the rope
#: strength limits); ``F_rope_*`` is the rope's pull on the ABM (toward the winch,
#: rope weight included); ``F_net_*`` is the sum of all forces on the ABM.
OUTPUT_NAMES: tuple[str, ...] = (
    "v_r", "P", "Omega", "Cl", "Cd", "v_rel", "l_r", "F_r_abm",
    "F_drag_x", "F_drag_z", "F_lift_x", "F_lift_z", "F_rope_x", "F_rope_z",
    "F_net_x", "F_net_z",
)
V_REL_FLOOR: float = 1e-6


def model_terms(
    x: Any, u: Any, wind: Any, p: Any, *, smooth: bool, eps: float = DEFAULT_SPIN_SIGN_EPS
) -> dict[str, Any]:
    """Every term of the equations of motion as CasADi expressions.

    Parameters
    ----------
    x, u, wind, p
        State (4), input (2), wind (2) and parameter (6) vectors: CasADi
        symbols or numbers.
    smooth
        Use ``tanh(w / eps)`` for the spin sign (see module docstring).
    eps
        Width of the smooth sign, rad/s.

    Returns
    -------
    dict
        ``xdot`` (4-vector) and each name of ``OUTPUT_NAMES`` (scalars).
    """
    px, pz, vx, vz = x[0], x[1], x[2], x[3]
    F_rw, w_cyl = u[0], u[1]
    m, g, l_cyl, r_cyl, rho, w_r = (p[i] for i in range(6))

    vrel_x = wind[0] - vx
    vrel_z = wind[1] - vz
    vrel = ca.sqrt(vrel_x**2 + vrel_z**2 + V_REL_FLOOR**2)
    if smooth:
        s = ca.tanh(w_cyl / eps)
        w_abs = w_cyl * s
    else:
        s = ca.sign(w_cyl)
        w_abs = ca.fabs(w_cyl)
    omega = w_abs * r_cyl / vrel
    c_l = cl(omega)
    c_d = cd(omega)
    q = rho * r_cyl * l_cyl * vrel
    F_dx = q * c_d * vrel_x
    F_dz = q * c_d * vrel_z
    F_lx = -q * c_l * s * vrel_z
    F_lz = q * c_l * s * vrel_x

    l_r = ca.sqrt(px**2 + pz**2)
    W_r = w_r * l_r
    F_rx = F_rw * px / l_r
    F_rz = F_rw * pz / l_r + W_r
    v_r = (px * vx + pz * vz) / l_r

    F_b = displaced_air_mass(p) * g
    F_g = m * g
    F_net_x = F_dx + F_lx - F_rx
    F_net_z = F_dz + F_lz - F_rz + F_b - F_g
    xdot = ca.vertcat(vx, vz, F_net_x / m, F_net_z / m)
    return {
        "xdot": xdot,
        "v_r": v_r,
        "P": F_rw * v_r,
        "Omega": omega,
        "Cl": c_l,
        "Cd": c_d,
        "v_rel": vrel,
        "l_r": l_r,
        "F_r_abm": ca.sqrt(F_rx**2 + F_rz**2),
        "F_drag_x": F_dx,
        "F_drag_z": F_dz,
        "F_lift_x": F_lx,
        "F_lift_z": F_lz,
        "F_rope_x": F_rx,
        "F_rope_z": F_rz,
        "F_net_x": F_net_x,
        "F_net_z": F_net_z,
    }


def _as_batch(name: str, a: Any, width: int) -> tuple[np.ndarray, bool]:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == width:
        return arr[None, :], True
    if arr.ndim == 2 and arr.shape[1] == width:
        return arr, False
    raise ValueError(f"{name} must have shape ({width},) or (N, {width}), got {arr.shape}")


class Model:
    """Numeric and symbolic access to the dynamics for one set of parameters.

    ``Model()`` uses the study's parameters. The CasADi Functions take the
    parameter vector as their last input, so one compiled graph serves any
    ``SystemParams``; the numeric methods bind ``self.params``.

    Parameters
    ----------
    params
        Physical parameters (default: the study's Appendix A).
    spin_sign_eps
        Width of the smooth spin sign, rad/s (> 0).
    """

    def __init__(
        self, params: SystemParams | None = None, *, spin_sign_eps: float = DEFAULT_SPIN_SIGN_EPS
    ) -> None:
        if not (np.isfinite(spin_sign_eps) and spin_sign_eps > 0):
            raise ValueError(f"Model.spin_sign_eps must be > 0 rad/s, got {spin_sign_eps!r}")
        self.params = params if params is not None else SystemParams()
        self.spin_sign_eps = float(spin_sign_eps)
        self._p = self.params.vector()
        x = ca.SX.sym("x", 4)
        u = ca.SX.sym("u", 2)
        w = ca.SX.sym("wind", 2)
        p = ca.SX.sym("p", 6)
        self._fun: dict[tuple[str, bool], ca.Function] = {}
        for smooth in (False, True):
            t = model_terms(x, u, w, p, smooth=smooth, eps=self.spin_sign_eps)
            tag = "smooth" if smooth else "exact"
            y = ca.vertcat(*[t[k] for k in OUTPUT_NAMES])
            self._fun[("f", smooth)] = ca.Function(
                f"f_{tag}", [x, u, w, p], [t["xdot"]], ["x", "u", "wind", "p"], ["xdot"]
            )
            # the same forces on the ABM's mass plus the cylinder's added mass
            M = p[0] + displaced_air_mass(p)
            xdot_am = ca.vertcat(x[2], x[3], t["F_net_x"] / M, t["F_net_z"] / M)
            self._fun[("f_am", smooth)] = ca.Function(
                f"f_am_{tag}", [x, u, w, p], [xdot_am], ["x", "u", "wind", "p"], ["xdot"]
            )
            self._fun[("y", smooth)] = ca.Function(
                f"y_{tag}", [x, u, w, p], [y], ["x", "u", "wind", "p"], ["y"]
            )
            self._fun[("jac", smooth)] = ca.Function(
                f"jac_{tag}",
                [x, u, w, p],
                [t["xdot"], ca.jacobian(t["xdot"], x), ca.jacobian(t["xdot"], u),
                 ca.jacobian(t["xdot"], w)],
                ["x", "u", "wind", "p"],
                ["xdot", "A", "B", "Bw"],
            )

    # ----- symbolic access ---------------------------------------------------------------
    def dynamics(self, smooth: bool = True, *, with_added_mass: bool = False) -> ca.Function:
        """CasADi Function ``f(x, u, wind, p) -> xdot`` (SI units).

        ``with_added_mass``: the same forces accelerate the ABM's mass plus the cylinder's
        added mass (``magnus_mpc.params.displaced_air_mass``), as in the truth plant's
        ``added_mass`` effect; the study's model (and the optimizer and the MPC) leave it
        out.
        """
        return self._fun[("f_am" if with_added_mass else "f", smooth)]

    def output_function(self, smooth: bool = True) -> ca.Function:
        """CasADi Function ``(x, u, wind, p) -> y``, y ordered as ``OUTPUT_NAMES``."""
        return self._fun[("y", smooth)]

    def jacobian_function(self, smooth: bool = True) -> ca.Function:
        """CasADi Function ``(x, u, wind, p) -> (xdot, A, B, Bw)``: continuous-time Jacobians."""
        return self._fun[("jac", smooth)]

    def terms(self, x: Any, u: Any, wind: Any, *, smooth: bool = True) -> dict[str, Any]:
        """``model_terms`` with this model's parameters: expressions for the optimizer."""
        return model_terms(x, u, wind, self._p, smooth=smooth, eps=self.spin_sign_eps)

    # ----- numeric access ----------------------------------------------------------------
    def _prepare(self, x: Any, u: Any, wind: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                            bool]:
        xb, sx = _as_batch("x", x, 4)
        ub, su = _as_batch("u", u, 2)
        wb, sw = _as_batch("wind", wind, 2)
        n = max(len(xb), len(ub), len(wb))
        for name, arr in (("x", xb), ("u", ub), ("wind", wb)):
            if len(arr) not in (1, n):
                raise ValueError(f"{name} has {len(arr)} rows; expected 1 or {n}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} contains NaN or inf")
        l_r = np.hypot(xb[:, 0], xb[:, 1])
        if np.any(l_r <= 0.0):
            raise ValueError("x: the ABM is at the winch (rope length l_r = 0 m); "
                             "the rope direction is undefined")
        xb, ub, wb = (np.broadcast_to(a, (n, a.shape[1])) for a in (xb, ub, wb))
        return xb, ub, wb, sx and su and sw

    def xdot(self, x: Any, u: Any, wind: Any = (10.0, 0.0), *, smooth: bool = False) -> np.ndarray:
        """State derivative (m/s, m/s, m/s^2, m/s^2).

        Accepts one vector each or batches (N x 4 states, N x 2 inputs, N x 2
        wind; a single row broadcasts). Returns shape (4,) or (N, 4).
        """
        xb, ub, wb, single = self._prepare(x, u, wind)
        out = np.asarray(self._fun[("f", smooth)](xb.T, ub.T, wb.T, self._p)).T
        return out[0] if single else out

    def outputs(
        self, x: Any, u: Any, wind: Any = (10.0, 0.0), *, smooth: bool = False
    ) -> Mapping[str, np.ndarray]:
        """Outputs by name (see ``OUTPUT_NAMES`` for units); scalars or length-N arrays."""
        xb, ub, wb, single = self._prepare(x, u, wind)
        y = np.asarray(self._fun[("y", smooth)](xb.T, ub.T, wb.T, self._p))
        if single:
            return {k: float(y[i, 0]) for i, k in enumerate(OUTPUT_NAMES)}
        return {k: y[i].copy() for i, k in enumerate(OUTPUT_NAMES)}

    def linearize(
        self, x: Any, u: Any, wind: Any = (10.0, 0.0), *, smooth: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Continuous-time ``(xdot, A, B, Bw)`` at one point: shapes (4,), (4, 4), (4, 2),
        (4, 2).

        ``x`` (m, m, m/s, m/s), ``u`` (N, rad/s) and ``wind`` (m/s) are one point each (a
        batch of one row is that point). A batch of more rows is a ``ValueError``: call it
        per point, or map ``jacobian_function()`` over the batch.
        """
        xb, ub, wb, _ = self._prepare(x, u, wind)
        for name, a in (("x", x), ("u", u), ("wind", wind)):
            rows = np.shape(a)[0] if np.ndim(a) == 2 else 1
            if rows > 1:
                raise ValueError(f"Model.linearize: {name} has {rows} rows; it takes one "
                                 "point (call it per row)")
        xdot, A, B, Bw = self._fun[("jac", smooth)](xb[0], ub[0], wb[0], self._p)
        return np.asarray(xdot).ravel(), np.asarray(A), np.asarray(B), np.asarray(Bw)
