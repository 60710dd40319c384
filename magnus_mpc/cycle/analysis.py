"""The study's physical analysis (its section 4): where vertical and backward lift are feasible.

Both regions are evaluated from the model's force terms (``Model.outputs``)
on a grid of positions, for a given ABM velocity, over the admissible speed
ratios ``0 <= Omega <= omega_max`` (and ``|w_cyl| <= w_cyl_max``):

- **vertical lift** at ``(x, z)``: the ABM climbing straight up at
  ``ascent_speed_m_s`` can be held on a vertical path — a winch force
  ``F_rw >= 0`` exists that cancels the horizontal force, leaves a non-negative
  vertical net force, and keeps the ABM-side rope force within ``F_r_max``.
  This is what makes the study's near-vertical power stroke possible.
  Positions beyond the rope-length limit ``l_r_max`` count as infeasible.
- **backward lift** at ``(x, z)``: the ABM reeled in radially at
  ``descent_speed_m_s`` feels an aerodynamic force with an upwind (``-x``)
  component: the lift, tilted by the descent, overcomes the drag and helps
  carry the ABM back toward the winch.

Units: m, m/s, N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magnus_mpc.model import Model
from magnus_mpc.params import Limits, SystemParams, check_range
from magnus_mpc.site import WindProfile

__all__ = ["FeasibleRegions", "feasible_regions"]


@dataclass(frozen=True)
class FeasibleRegions:
    """Boolean maps on the grid ``z_m`` (rows) x ``x_m`` (columns).

    Attributes
    ----------
    x_m, z_m : arrays
        Grid axes, m.
    vertical, backward : (len(z_m), len(x_m)) bool arrays
        Where vertical lift / backward lift is feasible.
    best_omega_vertical, best_omega_backward : arrays
        Speed ratio with the largest margin at each point (NaN where infeasible).
    ascent_speed_m_s, descent_speed_m_s : float
        The velocities the analysis assumed.
    """

    x_m: np.ndarray
    z_m: np.ndarray
    vertical: np.ndarray
    backward: np.ndarray
    best_omega_vertical: np.ndarray
    best_omega_backward: np.ndarray
    ascent_speed_m_s: float
    descent_speed_m_s: float


def feasible_regions(
    params: SystemParams | None = None,
    limits: Limits | None = None,
    wind: WindProfile | None = None,
    *,
    x_m: np.ndarray | None = None,
    z_m: np.ndarray | None = None,
    ascent_speed_m_s: float = 4.0,
    descent_speed_m_s: float | None = None,
    n_omega: int = 71,
) -> FeasibleRegions:
    """Compute the vertical-lift and backward-lift regions (see the module docstring).

    Parameters
    ----------
    params, limits, wind
        Machine, limits (``omega_max``, ``w_cyl_max``, ``F_r_max``) and site wind.
    x_m, z_m
        Grid axes, m (default 0..800 m by 10 m, 32..800 m by 10 m).
    ascent_speed_m_s
        Vertical climb speed assumed for vertical lift, m/s (>= 0).
    descent_speed_m_s
        Radial reel-in speed assumed for backward lift, m/s (default ``-limits.v_r_min``).
    n_omega
        Number of speed ratios sampled in ``[0, omega_max]``.
    """
    params = params if params is not None else SystemParams()
    limits = limits if limits is not None else Limits()
    wind = wind if wind is not None else WindProfile()
    check_range("feasible_regions", "ascent_speed_m_s", ascent_speed_m_s, 0.0, 100.0)
    vd = -limits.v_r_min if descent_speed_m_s is None else descent_speed_m_s
    check_range("feasible_regions", "descent_speed_m_s", vd, 0.0, 100.0)
    if not isinstance(n_omega, int) or n_omega < 2:
        raise ValueError(f"feasible_regions: n_omega = {n_omega!r} must be an integer >= 2")
    xs = np.arange(5.0, 805.0, 10.0) if x_m is None else np.asarray(x_m, float)
    zs = np.arange(limits.z_min, 805.0, 10.0) if z_m is None else np.asarray(z_m, float)
    if np.any(np.hypot(*np.meshgrid(xs, zs)) <= 0):
        raise ValueError("feasible_regions: the grid contains the winch position (0, 0)")
    model = Model(params)
    X, Z = np.meshgrid(xs, zs)
    px, pz = X.ravel(), Z.ravel()
    lr = np.hypot(px, pz)
    wv = wind.velocity(pz)
    omegas = np.linspace(0.0, limits.omega_max, n_omega)
    n = len(px)

    def scan(v: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
        state = np.column_stack([px, pz, v[:, 0], v[:, 1]])
        vrel = np.hypot(wv[:, 0] - v[:, 0], wv[:, 1] - v[:, 1])
        best = np.full(n, -np.inf)
        best_om = np.full(n, np.nan)
        for om in omegas:
            w = om * vrel / params.r_cyl
            if np.isfinite(limits.w_cyl_max):
                ok_w = w <= limits.w_cyl_max
            else:
                ok_w = np.ones(n, bool)
            u = np.column_stack([np.zeros(n), w])
            y = model.outputs(state, u, wv, smooth=False)
            fax = y["F_drag_x"] + y["F_lift_x"]
            if kind == "vertical":
                # winch force cancelling the horizontal force (x > 0)
                F_rw = np.where(px > 0, fax * lr / np.maximum(px, 1e-9), np.inf)
                fz = y["F_net_z"] - F_rw * pz / lr
                F_r = np.hypot(F_rw * px / lr, F_rw * pz / lr + y["F_rope_z"])
                margin = np.where((F_rw >= 0) & (F_r <= limits.F_r_max) & ok_w, fz, -np.inf)
            else:
                margin = np.where(ok_w, -fax, -np.inf)
            better = margin > best
            best = np.where(better, margin, best)
            best_om = np.where(better & np.isfinite(margin), om, best_om)
        feas = (best >= 0.0) & (lr <= limits.l_r_max)
        return feas.reshape(X.shape), np.where(feas, best_om, np.nan).reshape(X.shape)

    v_up = np.column_stack([np.zeros(n), np.full(n, ascent_speed_m_s)])
    v_in = -vd * np.column_stack([px / lr, pz / lr])
    vert, om_v = scan(v_up, "vertical")
    back, om_b = scan(v_in, "backward")
    return FeasibleRegions(xs, zs, vert, back, om_v, om_b, float(ascent_speed_m_s), float(vd))
