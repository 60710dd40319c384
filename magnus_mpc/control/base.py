"""The controller protocol: one ``step`` call per control sample."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from magnus_mpc.estimation.base import Estimate

__all__ = ["Command", "Controller", "running_mean"]


@dataclass(frozen=True)
class Command:
    """What a controller asks of the actuators for the next control interval.

    Attributes
    ----------
    F_rw : float
        Rope-force set-point at the winch, N (>= 0).
    w_cyl : float
        Cylinder spin-rate set-point, rad/s (signed).
    mode : str
        The controller's own label for what it is doing (``reel-out``, ``reel-in``, ...).
    info : dict
        Diagnostics by name, recorded by the closed loop (``Run.control[key]``, one value
        per control sample, NaN where a step did not set the key). SI units unless the
        key's suffix says otherwise: ``_ms`` is milliseconds (the MPC's ``solve_ms``, the
        wall time of a solve: linearization and QP; ``Run.control["step_s"]``, the closed
        loop's own, is in seconds); counts and flags (1.0 / 0.0) are dimensionless. The
        MPC's keys are the ones ``MPCController.step`` sets (``magnus_mpc.control.mpc``).
    predicted : ndarray or None
        The state path the controller plans: one row ``[x, z, vx, vz]`` (m, m/s) per
        stage edge, from the plan's start (the MPC's ``N + 1`` edges); ``None`` for a
        controller without one. Read-only; read by the visualization, not recorded by
        the closed loop.
    reference : ndarray or None
        The reference states the plan tracks at the same edges (m, m/s).
    """

    F_rw: float
    w_cyl: float
    mode: str = ""
    info: dict[str, float] = field(default_factory=dict)
    predicted: np.ndarray | None = None
    reference: np.ndarray | None = None

    @property
    def u(self) -> np.ndarray:
        """Input vector ``[F_rw, w_cyl]`` (N, rad/s)."""
        return np.array([self.F_rw, self.w_cyl])


@runtime_checkable
class Controller(Protocol):
    """A controller sees only its estimate, never the world."""

    #: Control period, s.
    dt: float

    def reset(self) -> None:
        """Forget all internal state (start of a run)."""

    def step(self, t: float, estimate: Estimate) -> Command:
        """Decide the input for the interval starting at ``t`` (s)."""
        ...


def running_mean(mean: float | None, x: float, dt: float, tau: float) -> float:
    """One step of a first-order running mean: ``x`` itself first, then ``mean`` moved
    toward ``x`` by ``min(1, dt / tau)`` (``dt``, ``tau`` in s)."""
    if mean is None:
        return x
    return mean + min(1.0, dt / tau) * (x - mean)
