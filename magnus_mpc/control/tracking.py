"""The reference a tracking controller follows, indexed by cycle time and synchronized to the ABM.

``ReferenceTable`` samples a periodic cycle (anything with ``cycle_time_s``
and ``at(t) -> (x, u)``, e.g. ``magnus_mpc.cycle.Cycle``) on a fine grid once,
so that lookups inside the control loop are vectorized array operations.

Synchronization rule
--------------------
The reference is indexed by *cycle time* ``tau`` in ``[0, T)``, not by the
wall clock. At each solve the controller looks for the reference point nearest
to the estimated state in the scaled metric ``|dx / (10 m, 10 m, 5 m/s, 5 m/s)|``,
searching only a window from ``behind_s`` before to ``ahead_s`` after the
previous ``tau`` advanced by the elapsed time. A gust that pushes the ABM
ahead or holds it back therefore moves ``tau`` with it instead of leaving the
controller to chase a clock; the window keeps the index monotone where the
orbit passes near itself. With no previous ``tau`` the whole cycle is searched.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["SYNC_SCALE", "ReferenceTable", "reverses_spin"]

#: State scale of the synchronization metric: m, m, m/s, m/s.
SYNC_SCALE = np.array([10.0, 10.0, 5.0, 5.0])


def reverses_spin(w_cyl: np.ndarray) -> bool:
    """Whether a cycle's spin samples ``w_cyl`` (rad/s) go below -0.25 times their highest:
    a light-wind cycle that dives with negative lift (below about 10 m/s)."""
    w = np.asarray(w_cyl, dtype=float)
    return bool(w.min() < -0.25 * w.max())


class ReferenceTable:
    """A periodic cycle sampled every ``dt`` seconds.

    Parameters
    ----------
    cycle
        Periodic reference with ``cycle_time_s`` (s) and ``at(t) -> (x, u)``.
    dt
        Table spacing, s.
    """

    def __init__(self, cycle: Any, dt: float = 0.02) -> None:
        T = float(cycle.cycle_time_s)
        if not np.isfinite(T) or T <= 0:
            raise ValueError(f"ReferenceTable: cycle_time_s = {T!r} must be > 0")
        n = max(round(T / dt), 8)
        self.T = T
        self.dt = T / n
        self.tau = np.arange(n) * self.dt
        x, u = cycle.at(self.tau)
        self.x = np.asarray(x, float)
        self.u = np.asarray(u, float)
        self._xs = self.x / SYNC_SCALE
        self.n = n
        # states and inputs side by side (``at`` gathers and blends them in one go), and
        # the same with the first sample repeated after the last: the next sample of
        # index i is i + 1, no wrap needed
        self._xu = np.hstack([self.x, self.u])
        self._xu_next = np.vstack([self._xu, self._xu[:1]])

    def at(self, tau: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Reference ``(x, u)`` at cycle times ``tau`` (s, periodic); linear between samples."""
        q = np.mod(np.asarray(tau, float), self.T) / self.dt
        fl = np.floor(q)
        i0 = fl.astype(int) % self.n
        f = (q - fl)[..., None]
        # per entry sample[i0] * (1 - f) + sample[i0 + 1] * f, states and inputs at once
        # (``take`` and in-place products: fewer and cheaper NumPy calls than indexing)
        xu = self._xu.take(i0, axis=0)
        xu *= 1 - f
        nxt = self._xu_next.take(i0 + 1, axis=0)
        nxt *= f
        xu += nxt
        return xu[..., :4].copy(), xu[..., 4:].copy()

    def sync(self, x: np.ndarray, hint: float | None = None, behind_s: float = 1.0,
             ahead_s: float = 3.0) -> float:
        """Cycle time ``tau`` (s) of the reference point nearest to state ``x`` (see module doc).

        ``hint`` is the expected ``tau`` (previous value plus the elapsed time).
        """
        xs = np.asarray(x, float) / SYNC_SCALE
        if hint is None:
            d = np.sum((self._xs - xs) ** 2, axis=1)
            k = int(np.argmin(d))
            return float(self.tau[k])
        k0 = math.floor((hint - behind_s) / self.dt)
        k1 = math.ceil((hint + ahead_s) / self.dt)
        if 0 <= k0 and k1 < self.n:  # the window does not wrap: a view
            window = self._xs[k0:k1 + 1]
        else:
            window = self._xs[np.arange(k0, k1 + 1) % self.n]
        d = ((window - xs) ** 2).sum(axis=1)
        j = int(d.argmin())
        # refine with a parabola through the neighbours
        if 0 < j < len(d) - 1:
            dm, d0, dp = d[j - 1], d[j], d[j + 1]
            den = dm - 2 * d0 + dp
            off = 0.5 * (dm - dp) / den if den > 0 else 0.0
        else:
            off = 0.0
        return float(np.mod((k0 + j + off) * self.dt, self.T))
