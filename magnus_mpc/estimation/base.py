"""What an estimator hands the controller."""

from __future__ import annotations

import math
import reprlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from magnus_mpc.measurements import Measurement

__all__ = ["Estimate", "Estimator"]


@dataclass(frozen=True)
class Estimate:
    """The controller's belief about the machine at one instant.

    ``x`` must be 4 values and ``wind`` 2 (shapes ``(4,)`` and ``(2,)``): another shape is
    a ``ValueError`` naming the field, raised here rather than deep in a controller.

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
    extra : dict of str to float
        Anything else, by name. For the controllers: ``v_d`` (the drum's measured rope
        speed, m/s; the MPC's drum loop reads it) and ``F_winch`` (the winch load cell's
        tension, N), present while the reading is fresh; ``w_cyl`` (the cylinder's spin,
        rad/s) when an estimator tracks it, with ``w_cyl_t`` its sample time, s (the MPC
        tells a new tachometer sample from a repeated one by it);
        ``velocity_fix_age_s`` (time since the last velocity measurement that updated the
        estimate, s; absent before the first: a dead-reckoned velocity drifts, and the
        MPC's drum damper stops trusting it). Estimators add their counters.
    """

    t: float
    x: np.ndarray
    wind: np.ndarray
    P: np.ndarray | None = None
    nis: float | None = None
    rejected: int = 0
    extra: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # made at every control step: the common case is two shape comparisons
        x, w = self.x, self.wind
        if not (type(x) is np.ndarray and x.shape == (4,)
                and type(w) is np.ndarray and w.shape == (2,)):
            _check_shape("x", x, 4, "[x, z, vx, vz] (m, m, m/s, m/s)")
            _check_shape("wind", w, 2, "[v_wx, v_wz] (m/s)")

    def reading(self, name: str) -> float | None:
        """``extra[name]`` as a float if present and finite, else ``None`` (SI units of
        the reading)."""
        v = self.extra.get(name) if self.extra else None
        return float(v) if v is not None and math.isfinite(v) else None


def _check_shape(name: str, value: object, n: int, what: str) -> None:
    """``ValueError`` unless ``value`` is ``n`` values (shape ``(n,)``), naming the field."""
    try:
        shape = np.shape(value) if value is not None else None  # type: ignore[arg-type]
    except ValueError:  # ragged
        shape = None
    if shape != (n,):
        got = f"shape {shape}: " if shape is not None else ""
        raise ValueError(f"Estimate.{name} must be {n} values {what}, got "
                         f"{got}{reprlib.repr(value)}")


class Estimator(Protocol):
    """An estimator turns inputs and whatever sensors reported into an ``Estimate``."""

    def reset(self, x0: np.ndarray, wind0: np.ndarray, t0: float = 0.0) -> None:
        """Initialize at state ``x0`` (m, m/s) and wind ``wind0`` (m/s) at time ``t0`` (s)."""

    def step(self, t: float, u: np.ndarray, measurements: Sequence[Measurement]) -> Estimate:
        """Advance to time ``t`` (s) under input ``u`` (N, rad/s) applied since the last call,
        and update with the measurements that arrived (possibly none)."""
        ...
