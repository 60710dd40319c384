"""The closed loop: plant -> (sensors -> estimator) -> controller -> plant.

``run`` only composes blocks that each have one step call; swapping the
controller, or a perfect-state estimate for an estimator, is one argument.
The plant runs at its own rate (default 100 Hz) under zero-order-hold
commands from the controller's slower clock; every plant sample is recorded,
so limits are judged at the plant's rate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import numpy as np

from magnus_mpc.control.base import Command, Controller
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.params import Limits, check_range
from sim.metrics import Metrics, compute_metrics
from sim.plant import Event, Plant

__all__ = ["Run", "RunLogger", "WindSource", "run"]

#: Wind at the ABM: a constant vector (m/s) or ``f(t, position) -> [v_wx, v_wz]``.
WindSource = Sequence[float] | np.ndarray | Callable[[float, np.ndarray], np.ndarray]


class RunLogger(Protocol):
    """What the closed loop tells a logger (for example the rerun logger)."""

    def start(self, meta: dict[str, Any]) -> None:
        """Called once before the first step."""

    def control_step(
        self, t: float, x_true: np.ndarray, estimate: Estimate, command: Command,
        wind_true: np.ndarray,
    ) -> None:
        """Called at every control sample."""

    def finish(self, run: Run) -> None:
        """Called once with the finished run."""


@dataclass(frozen=True)
class Run:
    """Everything a closed-loop run recorded (SI units).

    Plant-rate series: ``t`` (N,), ``x`` (N, 4), ``u`` (N, 2, applied over
    ``[t[k], t[k+1])``), ``wind`` (N, 2, at the ABM), ``outputs`` (model
    outputs by name, each (N,)). Control-rate series in ``control`` (``t``,
    ``F_rw_cmd``, ``w_cyl_cmd``, ``x_est`` (M, 4), ``wind_est`` (M, 2),
    ``step_s`` controller wall time, and each ``Command.info`` key).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    wind: np.ndarray
    outputs: dict[str, np.ndarray]
    control: dict[str, np.ndarray]
    modes: tuple[str, ...]
    events: tuple[Event, ...]
    limits: Limits
    wall_time_s: float
    meta: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def metrics(self) -> Metrics:
        """Figures of merit (see ``sim.metrics``)."""
        return compute_metrics(self.t, self.x, self.u, self.outputs, self.limits)

    @property
    def duration_s(self) -> float:
        """Simulated time, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration_s / max(self.wall_time_s, 1e-9)

    @property
    def terminated_early(self) -> bool:
        """Whether a terminal event ended the run."""
        return any(e.terminal for e in self.events)


def _wind_at(wind: WindSource, t: float, x: np.ndarray) -> np.ndarray:
    if callable(wind):
        return np.asarray(wind(t, x[:2]), dtype=float)
    return np.asarray(wind, dtype=float)


def run(
    controller: Controller,
    *,
    duration_s: float = 600.0,
    x0: Sequence[float] = (40.0, 40.0, 0.0, 0.0),
    wind: WindSource = (10.0, 0.0),
    plant: Plant | None = None,
    logger: RunLogger | None = None,
    meta: dict[str, Any] | None = None,
) -> Run:
    """Fly ``controller`` for ``duration_s`` seconds and record everything.

    Parameters
    ----------
    controller
        Anything with ``dt``, ``reset()`` and ``step(t, estimate) -> Command``.
    duration_s
        Simulated time, s (> 0).
    x0
        Initial state (m, m, m/s, m/s).
    wind
        Wind at the ABM (constant vector or ``f(t, position)``), m/s.
    plant
        The truth plant (default: ``Plant()`` with the study's parameters).
    logger
        Optional observer (``RunLogger``); the loop never depends on it.
    meta
        Free-form labels stored on the run (scenario name, seed, ...).
    """
    check_range("run", "duration_s", duration_s, 0.0, 1e7, lo_open=True)
    plant = plant if plant is not None else Plant()
    ctrl_dt = float(controller.dt)
    n_sub = round(ctrl_dt / plant.dt)
    if n_sub < 1 or not math.isclose(n_sub * plant.dt, ctrl_dt, rel_tol=1e-9):
        raise ValueError(
            f"controller.dt = {ctrl_dt} s must be a whole multiple of the plant step "
            f"{plant.dt} s"
        )
    n_ctrl = math.ceil(duration_s / ctrl_dt - 1e-9)
    n = n_ctrl * n_sub
    ts = np.empty(n + 1)
    xs = np.empty((n + 1, 4))
    us = np.zeros((n + 1, 2))
    ws = np.empty((n + 1, 2))
    c_t = np.empty(n_ctrl)
    c_u = np.empty((n_ctrl, 2))
    c_xe = np.empty((n_ctrl, 4))
    c_we = np.empty((n_ctrl, 2))
    c_dt = np.empty(n_ctrl)
    info: dict[str, np.ndarray] = {}
    modes: list[str] = []
    events: list[Event] = []

    plant.reset(np.asarray(x0, dtype=float))
    controller.reset()
    meta = dict(meta or {})
    if logger is not None:
        logger.start(meta)
    i = 0
    ts[0], xs[0] = plant.t, plant.x
    ws[0] = _wind_at(wind, plant.t, plant.x)
    const_wind = None if callable(wind) else np.asarray(wind, dtype=float)
    if const_wind is not None and not np.all(np.isfinite(const_wind)):
        raise ValueError(f"run: wind must be finite, got {const_wind!r}")
    wall0 = time.perf_counter()
    k = 0
    for k in range(n_ctrl):
        t = plant.t
        w_now = ws[i]
        est = Estimate(t, plant.x.copy(), w_now.copy())
        tic = time.perf_counter()
        cmd = controller.step(t, est)
        c_dt[k] = time.perf_counter() - tic
        c_t[k], c_u[k], c_xe[k], c_we[k] = t, (cmd.F_rw, cmd.w_cyl), est.x, est.wind
        modes.append(cmd.mode)
        for key, val in cmd.info.items():
            if key not in info:
                info[key] = np.full(n_ctrl, np.nan)
            info[key][k] = val
        if logger is not None:
            logger.control_step(t, plant.x, est, cmd, w_now)
        u = (cmd.F_rw, cmd.w_cyl)
        u_applied = (max(cmd.F_rw, 0.0), cmd.w_cyl)
        for _ in range(n_sub):
            ev = plant.step(u, ws[i])
            if ev:
                events.extend(ev)
            us[i] = u_applied
            i += 1
            ts[i] = plant.t
            xs[i] = plant.x
            ws[i] = const_wind if const_wind is not None else _wind_at(wind, plant.t, plant.x)
            if plant.terminated:
                break
        if plant.terminated:
            break
    wall = time.perf_counter() - wall0
    m = k + 1
    us[i] = us[i - 1] if i > 0 else us[i]
    ts, xs, us, ws = ts[: i + 1], xs[: i + 1], us[: i + 1], ws[: i + 1]
    outputs = plant.model.outputs(xs, us, ws)
    control = {"t": c_t[:m], "F_rw_cmd": c_u[:m, 0], "w_cyl_cmd": c_u[:m, 1],
               "x_est": c_xe[:m], "wind_est": c_we[:m], "step_s": c_dt[:m]}
    control.update({key: v[:m] for key, v in info.items()})
    result = Run(ts, xs, us, ws, dict(outputs), control, tuple(modes), tuple(events),
                 plant.limits, wall, meta)
    if logger is not None:
        logger.finish(result)
    return result
