"""Truth plant: the model integrated with fixed-step RK4, zero-order-hold inputs.

The transition is a pure function of (state, input, wind, params, dt), built
once as a CasADi Function from ``magnus_mpc.model`` with the *exact* spin sign.
``Plant`` is the stateful shell around it that keeps time, applies the input
checks and reports events (ground contact, rope overload, a negative rope force
requested) instead of integrating nonsense.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from magnus_mpc.integrators import rk4_function
from magnus_mpc.model import Model
from magnus_mpc.packed import PackedFunction
from magnus_mpc.params import Limits, check_range, check_types

__all__ = ["Event", "Plant", "PlantConfig", "rk4_function"]


@dataclass(frozen=True)
class PlantConfig:
    """Integration settings of the plant.

    Attributes
    ----------
    rate_hz : float
        Integration (and limit-checking) rate, Hz; the step is ``1 / rate_hz`` s.
    terminate_on_overload : bool
        End the run when the ABM-side rope force exceeds the rope strength
        (``Limits.F_r_max`` times ``overload_factor``): the rope breaks.
    overload_factor : float
        Multiple of the rope strength at which the rope breaks (>= 1).
    """

    rate_hz: float = 100.0
    terminate_on_overload: bool = True
    overload_factor: float = 1.5

    def __post_init__(self) -> None:
        check_types(self)
        check_range("PlantConfig", "rate_hz", self.rate_hz, 1.0, 10_000.0)
        check_range("PlantConfig", "overload_factor", self.overload_factor, 1.0, 100.0)


@dataclass(frozen=True)
class Event:
    """Something the plant or the world reports during a run.

    Attributes
    ----------
    t : float
        Time of the event, s.
    kind : str
        ``ground_contact``, ``rope_overload``, ``rope_break``, ``negative_force_request``, ...
    detail : str
        Human-readable description with the offending value.
    terminal : bool
        Whether the run ended because of it.
    """

    t: float
    kind: str
    detail: str
    terminal: bool = False

    @classmethod
    def rope_overload(cls, t: float, F_r: float, F_r_max: float) -> Event:
        """The ABM-side rope force ``F_r`` (N) passing the strength ``F_r_max`` (N) at
        ``t`` (s), with its excess (a rounded ``50000 N > 50000 N`` read as none)."""
        return cls(t, "rope_overload", f"ABM-side rope force {F_r:.0f} N > {F_r_max:.0f} N "
                                       f"(by {F_r - F_r_max:.3g} N)")


class Plant:
    """The model flown at a fixed rate (first version: constant or sampled wind).

    Parameters
    ----------
    model
        The machine's model (default ``Model()``); the plant uses its exact variant.
    limits
        Operating limits; the rope strength ``F_r_max`` decides rope overload.
    config
        Integration settings.
    """

    def __init__(
        self,
        model: Model | None = None,
        limits: Limits | None = None,
        config: PlantConfig | None = None,
    ) -> None:
        self.model = model if model is not None else Model()
        self.limits = limits if limits is not None else Limits()
        self.config = config if config is not None else PlantConfig()
        self.dt = 1.0 / self.config.rate_hz
        self._step = PackedFunction(rk4_function(self.model.dynamics(smooth=False), "plant_rk4"))
        self._p = self.model.params.vector()
        self._w_r = self.model.params.w_rope
        self.x = np.array([40.0, 40.0, 0.0, 0.0])
        self.t = 0.0
        self.terminated = False
        self._neg_force_active = False
        self._overload_active = False

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> None:
        """Set the state (m, m, m/s, m/s) and the time (s)."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"Plant.reset: x0 must be 4 finite numbers, got {x0!r}")
        if x0[1] <= 0.0:
            raise ValueError(f"Plant.reset: x0 altitude z = {x0[1]!r} m must be > 0")
        self.x = x0.copy()
        self.t = float(t0)
        self.terminated = False
        self._neg_force_active = False
        self._overload_active = False

    def transition(self, x: np.ndarray, u: np.ndarray, wind: np.ndarray) -> np.ndarray:
        """Pure RK4 transition over one plant step (no checks, no events)."""
        return self._step(x, u, wind, self._p, self.dt)

    def rope_force_abm(self, x: np.ndarray, F_rw: float) -> float:
        """ABM-side rope-force magnitude, N, for winch force ``F_rw`` (N) at state ``x``."""
        l_r = math.hypot(x[0], x[1])
        return math.hypot(F_rw * x[0] / l_r, F_rw * x[1] / l_r + self._w_r * l_r)

    def step(self, u: np.ndarray, wind: np.ndarray) -> list[Event]:
        """Advance one step ``dt`` with input ``u`` (N, rad/s) and wind ``wind`` (m/s).

        A negative rope force is clipped to zero (a rope cannot push) and
        reported once per episode; rope overload beyond ``overload_factor``
        times the rope strength and ground contact end the run.
        """
        if self.terminated:
            raise RuntimeError("Plant.step called after the run terminated; call reset()")
        F, w_cyl = float(u[0]), float(u[1])
        wx, wz = float(wind[0]), float(wind[1])
        if not (math.isfinite(F) and math.isfinite(w_cyl) and math.isfinite(wx)
                and math.isfinite(wz)):
            raise ValueError(f"Plant.step: non-finite input u={u!r} or wind={wind!r}")
        events: list[Event] = []
        if F < 0.0:
            if not self._neg_force_active:
                events.append(Event(self.t, "negative_force_request",
                                    f"rope force {F:.1f} N requested; clipped to 0"))
            self._neg_force_active = True
            F = 0.0
        else:
            self._neg_force_active = False
        F_r = self.rope_force_abm(self.x, F)
        over = F_r > self.limits.F_r_max
        if over and not self._overload_active:
            events.append(Event.rope_overload(self.t, F_r, self.limits.F_r_max))
        self._overload_active = over
        if self.config.terminate_on_overload and F_r > (
            self.config.overload_factor * self.limits.F_r_max
        ):
            self.terminated = True
            events.append(Event(self.t, "rope_break",
                                f"ABM-side rope force {F_r:.0f} N broke the rope", True))
            return events
        x_next = self._step(self.x, (F, w_cyl), (wx, wz), self._p, self.dt)
        self.t += self.dt
        if not math.isfinite(float(x_next.sum())):
            self.terminated = True
            events.append(Event(self.t, "integration_failure", "non-finite state", True))
            return events
        self.x = x_next
        if x_next[1] <= 0.0:
            self.terminated = True
            events.append(Event(self.t, "ground_contact",
                                f"altitude {x_next[1]:.2f} m at x = {x_next[0]:.1f} m", True))
        return events

    def replay(
        self,
        x0: np.ndarray,
        u_of_t: Callable[[float], np.ndarray],
        duration_s: float,
        wind: np.ndarray | Callable[[float, np.ndarray], np.ndarray] = (10.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fly an open-loop input schedule; returns ``(t, x, u)`` sampled at the plant rate.

        ``u_of_t(t)`` is sampled at the start of each step and held (ZOH);
        ``wind`` is a constant vector or ``wind(t, x)``. Stops early at a
        terminal event (the arrays then end there).
        """
        self.reset(x0)
        n = round(duration_s * self.config.rate_hz)
        ts, xs, us = [self.t], [self.x.copy()], []
        for _ in range(n):
            u = np.asarray(u_of_t(self.t), dtype=float)
            w = wind(self.t, self.x) if callable(wind) else np.asarray(wind, dtype=float)
            us.append(u)
            self.step(u, w)
            ts.append(self.t)
            xs.append(self.x.copy())
            if self.terminated:
                break
        us.append(us[-1] if us else np.zeros(2))
        return np.array(ts), np.array(xs), np.array(us)
