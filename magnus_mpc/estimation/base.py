"""What an estimator hands the controller."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Estimate"]


@dataclass(frozen=True)
class Estimate:
    """The controller's belief about the machine at one instant.

    Attributes
    ----------
    t : float
        Time the estimate refers to, s.
    x : numpy.ndarray
        State ``[x, z, vx, vz]`` (m, m, m/s, m/s).
    wind : numpy.ndarray
        Wind at the ABM ``[v_wx, v_wz]``, m/s.
    P : numpy.ndarray or None
        Covariance of ``[x, wind]`` (6 x 6, SI units squared); ``None`` for perfect state.
    nis : float or None
        Normalized innovation squared of the last accepted update (dimensionless).
    rejected : int
        Measurements rejected by the innovation gate so far.
    """

    t: float
    x: np.ndarray
    wind: np.ndarray
    P: np.ndarray | None = None
    nis: float | None = None
    rejected: int = 0
    extra: dict[str, float] = field(default_factory=dict)
