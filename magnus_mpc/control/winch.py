"""The winch's inner loop: the force that gives a wanted rope acceleration, and its caps.

Both controllers close the rope-speed loop faster than they plan: the baseline
holds its rope-speed command with it, and the MPC uses it as an inter-sample
guard that keeps ``v_r`` inside its limits between QP solves.

Along the rope direction ``e`` (unit vector from the winch to the ABM), with
``F0`` the net force on the ABM at zero rope force and ``m`` its mass,

    dv_r/dt = (|v|^2 - v_r^2) / l_r + e.F0 / m - F_rw / m,

so the winch force that gives the rope acceleration ``a`` is
``F_rw = m (|v|^2 - v_r^2) / l_r + e.F0 - m a``. ``F0`` comes from the model's
outputs (``F_net_x``, ``F_net_z`` at ``F_rw = 0``): no second copy of the equations.
"""

from __future__ import annotations

import math

import numpy as np

from magnus_mpc.model import OUTPUT_NAMES, Model
from magnus_mpc.packed import PackedFunction

__all__ = ["RopeForceSolver", "max_winch_force"]

_I_NET_X = OUTPUT_NAMES.index("F_net_x")
_I_NET_Z = OUTPUT_NAMES.index("F_net_z")


def max_winch_force(x: np.ndarray | tuple[float, ...], F_r_max: float, w_rope: float) -> float:
    """Largest winch force F_rw (N) keeping the ABM-side rope force ``<= F_r_max`` (N).

    Solves ``|F_rw e + [0, W_r]| = F_r_max`` for ``F_rw >= 0`` with ``e`` the
    rope direction and ``W_r = w_rope l_r`` the rope weight (N).
    """
    x0, x1 = float(x[0]), float(x[1])
    l_r = math.hypot(x0, x1)
    e_z = x1 / l_r
    W = w_rope * l_r
    disc = (e_z * W) ** 2 - W**2 + F_r_max**2
    return max(0.0, -e_z * W + math.sqrt(max(disc, 0.0)))


class RopeForceSolver:
    """Winch force for a wanted rope acceleration, for one or many spin values.

    Parameters
    ----------
    model
        The controller's model (its exact spin sign is used).
    batch
        Number of spin candidates evaluated at once by ``forces``.
    """

    def __init__(self, model: Model, batch: int = 41) -> None:
        y = model.output_function(smooth=False)
        self._y1 = PackedFunction(y)
        self._yn = PackedFunction(y.map(batch))
        self.batch = batch
        self._ny = len(OUTPUT_NAMES)
        self._p = model.params.vector()
        self._pn = np.tile(self._p[:, None], (1, batch))
        self.m = model.params.m_abm
        self.w_rope = model.params.w_rope
        self._steps = np.arange(batch, dtype=float)

    def spin_grid(self, w: float) -> np.ndarray:
        """``batch`` spins from ``w`` down to 0 (rad/s): ``np.linspace(w, 0.0, batch)``,
        computed the way NumPy does (the same numbers) without its call overhead."""
        div = self.batch - 1
        if div < 1:
            return np.linspace(w, 0.0, self.batch)
        delta = 0.0 - w
        step = delta / div
        if step == 0:  # NumPy's path for a zero or subnormal step
            y = self._steps / div
            y *= delta
        else:
            y = self._steps * step
        y += w
        y[-1] = 0.0
        return y

    def _combine(self, x: np.ndarray, fx: np.ndarray | float, fz: np.ndarray | float,
                 a: float) -> np.ndarray | float:
        x0, x1, x2, x3 = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        l_r = math.hypot(x0, x1)
        ex, ez = x0 / l_r, x1 / l_r
        v_r = ex * x2 + ez * x3
        centripetal = (x2 * x2 + x3 * x3 - v_r * v_r) / l_r
        return self.m * centripetal + ex * fx + ez * fz - self.m * a

    def force(self, x: np.ndarray, spin: float, wind: np.ndarray, a: float) -> float:
        """Winch force (N) giving rope acceleration ``a`` (m/s^2) at spin ``spin`` (rad/s)."""
        f = self._y1
        xv, uv, wv, pv = f.inputs()  # every input written: the views are shared
        xv[:, 0] = x
        uv[0, 0] = 0.0
        uv[1, 0] = spin
        wv[:, 0] = wind
        pv[:, 0] = self._p
        y = f.evaluate()
        return float(self._combine(x, float(y[_I_NET_X]), float(y[_I_NET_Z]), a))

    def forces(self, x: np.ndarray, spins: np.ndarray, wind: np.ndarray, a: float) -> np.ndarray:
        """``force`` for ``batch`` spin values at once (N)."""
        if len(spins) != self.batch:
            raise ValueError(f"RopeForceSolver.forces: expected {self.batch} spins, "
                             f"got {len(spins)}")
        f = self._yn
        xv, uv, wv, pv = f.inputs()  # every input written: the views are shared
        xv[...] = np.asarray(x, float)[:, None]
        uv[0] = 0.0
        uv[1] = spins
        wv[...] = np.asarray(wind, float)[:, None]
        pv[...] = self._pn
        f.evaluate()
        y = f.outputs()[0]  # (outputs, batch)
        return np.asarray(self._combine(x, y[_I_NET_X], y[_I_NET_Z], a))

    def force_cap(self, x: np.ndarray, F_r_max: float, F_rw_max: float, dt: float) -> float:
        """Largest winch force (N) that keeps the ABM-side force within ``F_r_max`` (N)
        over the next ``dt`` seconds (the rope lengthens, its weight grows)."""
        x_end = (float(x[0]) + float(x[2]) * dt, float(x[1]) + float(x[3]) * dt)
        return min(max_winch_force(x, F_r_max, self.w_rope),
                   max_winch_force(x_end, F_r_max, self.w_rope), F_rw_max)

    def spin_cut(self, x: np.ndarray, w_target: float, wind: np.ndarray, a: float,
                 F_cap: float) -> tuple[float, float]:
        """The spin nearest ``w_target`` between it and 0 (rad/s, either sign) whose force
        for ``a`` fits under ``F_cap``.

        Returns ``(spin, force)``; with no spin fitting, ``(0, force at zero spin)``. The
        first fitting spin of a grid of ``batch`` is refined toward the grid point above it
        (secant steps aimed 10 N inside ``F_cap``, at most three evaluations): a grid step
        (``w_target / (batch - 1)``, ~0.5 rad/s at 20 rad/s) moves the force by ~1.2 kN
        during a reel-out, several times the ``m a`` the callers aim for, so the unrefined
        cut braked the ABM instead of letting it accelerate at ``a``.
        """
        spins = self.spin_grid(w_target)
        F = self.forces(x, spins, wind, a)
        ok = np.flatnonzero(F <= F_cap)
        k = int(ok[0]) if ok.size else self.batch - 1
        w, F_w = float(spins[k]), float(F[k])
        if not ok.size or k == 0:
            return w, F_w
        w_hi, F_hi = float(spins[k - 1]), float(F[k - 1])
        target = F_cap - 10.0  # N: the steps aim this far inside the cap
        for _ in range(3):  # secant steps inside [w (fits), w_hi (does not)]
            if F_hi <= F_w or F_w >= target:
                break
            w_i = float(w + (target - F_w) / (F_hi - F_w) * (w_hi - w))
            F_i = self.force(x, w_i, wind, a)
            if F_i <= F_cap:
                w, F_w = w_i, F_i
            else:
                w_hi, F_hi = w_i, F_i
        return w, F_w
