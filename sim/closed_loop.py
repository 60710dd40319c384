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
from magnus_mpc.estimation.base import Estimate, Estimator
from magnus_mpc.measurements import Measurement
from magnus_mpc.params import Limits, check_range
from sim.metrics import Metrics, compute_metrics
from sim.plant import Event, Plant
from sim.scenarios import Scenario, World
from sim.truth import TRUTH_OUTPUTS

__all__ = ["Run", "RunLogger", "WindSource", "run"]

_V_D = TRUTH_OUTPUTS.index("v_d")
_F_W = TRUTH_OUTPUTS.index("F_winch")
_W_CYL = TRUTH_OUTPUTS.index("w_cyl")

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

    # Optional: ``use_world_wind(wind)``, called before ``start`` in a run with a world,
    # with the world's wind ``wind(t, [x, z])`` (m/s) for a logger that draws the wind
    # away from the ABM.


@dataclass(frozen=True)
class Run:
    """Everything a closed-loop run recorded (SI units).

    Plant-rate series: ``t`` (N,), ``x`` (N, 4), ``u`` (N, 2, applied over
    ``[t[k], t[k+1])``), ``wind`` (N, 2, at the ABM), ``outputs`` (model
    outputs by name, each (N,)). Control-rate series in ``control`` (``t``,
    ``F_rw_cmd``, ``w_cyl_cmd``, ``x_est`` (M, 4), ``wind_est`` (M, 2),
    ``step_s`` controller wall time, ``estimator_step_s`` estimator wall time when an
    estimator ran, and each ``Command.info`` key, in that key's units: SI unless its
    suffix says otherwise, e.g. ``solve_ms`` in ms; NaN on the steps that did not set
    it, e.g. the MPC's solve keys between solves, so take ``np.nanmedian``; the MPC's
    keys are listed in ``MPCController.step``).

    With a scenario (truth plant) ``u`` is what the actuators delivered (rope
    tension at the winch, actual spin), ``outputs`` holds the truth plant's
    outputs (``sim.truth.TRUTH_OUTPUTS``) besides the model's, with ``v_r`` the
    drum's rope speed (where the winch's speed limits apply), and
    ``measurements`` every sensor sample delivered, in arrival order.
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
    measurements: tuple[Measurement, ...] = ()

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
    duration_s: float | None = None,
    x0: Sequence[float] | None = None,
    wind: WindSource = (10.0, 0.0),
    plant: Plant | None = None,
    logger: RunLogger | None = None,
    meta: dict[str, Any] | None = None,
    scenario: Scenario | World | None = None,
    estimator: Estimator | None = None,
    seed: int | None = None,
) -> Run:
    """Fly ``controller`` for ``duration_s`` seconds and record everything.

    Parameters
    ----------
    controller
        Anything with ``dt``, ``reset()`` and ``step(t, estimate) -> Command``.
    duration_s
        Simulated time, s (> 0); default 600 s, or the scenario's. With a scenario, at
        most its ``duration_s``: the wind field is drawn for the scenario's duration, and a
        shorter run flies that field's first ``duration_s`` seconds. So
        ``run(ctrl, scenario=load_scenario("turbulent-10"), duration_s=20.0, seed=1)``
        flies other wind than ``magnus-mpc simulate --scenario turbulent-10 --duration 20
        --seed 1``, which draws a 20 s field; the CLI's run from Python is
        ``run(ctrl, scenario=load_scenario("turbulent-10").with_(duration_s=20.0),
        seed=1)`` (with ``build_stack``'s estimator and ``x0`` for its stack).
    x0
        Initial state (m, m, m/s, m/s); default ``(40, 40, 0, 0)``, or the scenario's.
    wind
        Wind at the ABM (constant vector or ``f(t, position)``), m/s. Ignored with a
        scenario (its wind field is sampled at the ABM's position every plant step).
    plant
        The truth plant (default: ``Plant()`` with the study's parameters); not with a
        scenario (it brings its own ``sim.truth.TruthPlant``).
    logger
        Optional observer (``RunLogger``); the loop never depends on it.
    meta
        Free-form labels stored on the run (scenario name, seed, ...).
    scenario
        A ``sim.scenarios.Scenario`` (built here with ``seed``) or an already built
        ``World``: wind field, full plant, sensors and faults. Actuator faults are applied
        before every plant step, sensors sample after it.
    estimator
        Fed at every control sample with the command held since the last one and the
        measurements that arrived meanwhile; its ``Estimate`` goes to the controller.
        Needs a scenario (the sensors). Without one the controller gets the true state
        and the true wind at the ABM (an ideal airborne wind measurement), and on a
        scenario's truth plant the drum's rope speed and the winch tension in
        ``Estimate.extra`` (``v_d`` m/s, ``F_winch`` N), as the UKF passes its readings.
    seed
        Seed for building ``scenario`` (default: the scenario's own). A ``World`` is
        already drawn: its own seed (``World.seed``) is flown and recorded in
        ``meta["seed"]``, and a ``seed`` that differs from it is a ``ValueError``.
    """
    world: World | None = None
    if scenario is not None:
        if plant is not None:
            raise ValueError("run: give either plant or scenario, not both")
        world = scenario if isinstance(scenario, World) else scenario.build(seed)
        if seed is not None and world.seed is not None and seed != world.seed:
            raise ValueError(f"run: seed = {seed!r} is not the seed the world was built with "
                             f"({world.seed!r}); give the Scenario and the seed, or the "
                             "World without one")
        plant = world.plant  # type: ignore[assignment]
        sc = world.scenario
        duration_s = sc.duration_s if duration_s is None else duration_s
        x0 = sc.x0 if x0 is None else x0
        flown = world.seed if world.seed is not None else (sc.seed if seed is None else seed)
        meta = {"scenario": sc.name, "seed": flown, **(meta or {})}
    elif estimator is not None:
        raise ValueError("run: an estimator needs a scenario (its sensors)")
    duration_s = 600.0 if duration_s is None else duration_s
    x0 = (40.0, 40.0, 0.0, 0.0) if x0 is None else x0
    check_range("run", "duration_s", duration_s, 0.0, 1e7, lo_open=True)
    if world is not None and duration_s > world.scenario.duration_s + 1e-9:
        raise ValueError(f"run: duration_s = {duration_s:g} s is longer than the scenario's "
                         f"wind field ({world.scenario.duration_s:g} s)")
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
    c_est_dt = np.full(n_ctrl, np.nan)
    info: dict[str, np.ndarray] = {}
    modes: list[str] = []
    events: list[Event] = []
    ys = np.empty((n + 1, len(TRUTH_OUTPUTS))) if world is not None else None
    measured: list[Measurement] = []
    inbox: list[Measurement] = []
    act_faults = False

    plant.reset(np.asarray(x0, dtype=float))
    controller.reset()
    if world is not None:
        wf, sensors, faults = world.wind, world.sensors, world.faults
        act_faults = faults.has_actuator_faults
        wind = lambda t, p: wf.sample_point(float(p[0]), float(p[1]), t)  # noqa: E731
        if estimator is not None:
            z0 = float(plant.x[1])
            estimator.reset(plant.x.copy(), np.asarray(wf.config.profile.velocity(z0)),
                            plant.t)
    meta = dict(meta or {})
    if logger is not None:
        use_wind = getattr(logger, "use_world_wind", None)
        if world is not None and callable(use_wind):
            use_wind(wind)
        logger.start(meta)
    i = 0
    ts[0], xs[0] = plant.t, plant.x
    ws[0] = _wind_at(wind, plant.t, plant.x)
    const_wind = None if callable(wind) else np.asarray(wind, dtype=float)
    if world is not None:
        Xs = np.empty((n + 1, len(plant.X)))  # type: ignore[attr-defined]
        plant_step, wind_at, sensors_step = plant.step, wf.sample_point, sensors.step
        w_i = (float(ws[0, 0]), float(ws[0, 1]))
    if const_wind is not None and not np.all(np.isfinite(const_wind)):
        raise ValueError(f"run: wind must be finite, got {const_wind!r}")
    wall0 = time.perf_counter()
    k = 0
    for k in range(n_ctrl):
        t = plant.t
        w_now = ws[i]
        if estimator is not None:
            tic = time.perf_counter()
            est = estimator.step(t, c_u[k - 1] if k > 0 else np.zeros(2), tuple(inbox))
            c_est_dt[k] = time.perf_counter() - tic
        elif world is not None and k > 0:  # perfect state, and the winch's own readings
            est = Estimate(t, plant.x.copy(), w_now.copy(),
                           extra={"v_d": float(ys[i, _V_D]), "F_winch": float(ys[i, _F_W])})
        else:
            est = Estimate(t, plant.x.copy(), w_now.copy())
        if inbox:
            measured.extend(inbox)
            inbox.clear()
        tic = time.perf_counter()
        cmd = controller.step(t, est)
        c_dt[k] = time.perf_counter() - tic
        c_t[k], c_u[k], c_xe[k], c_we[k] = t, (cmd.F_rw, cmd.w_cyl), est.x, est.wind
        modes.append(cmd.mode)
        if world is not None and k == 0:
            # the machine is running, not cold: its actuators start settled at the first
            # command (spin at speed, winch holding the force, rope stretched for it)
            plant.reset(np.asarray(x0, dtype=float), t, u0=np.array([cmd.F_rw, cmd.w_cyl]),
                        wind0=ws[0])
            ys[0] = plant.y  # type: ignore[index]
            sensors.reset(t)
            inbox.extend(sensors.step(t, plant))
        for key, val in cmd.info.items():
            if key not in info:
                info[key] = np.full(n_ctrl, np.nan)
            info[key][k] = val
        if logger is not None:
            logger.control_step(t, plant.x, est, cmd, w_now)
        u = (cmd.F_rw, cmd.w_cyl)
        if world is not None:
            # the world's plant steps: the hot loop of a run (locals only, Python floats;
            # the plant's state and outputs are recorded whole, split after the loop)
            for _ in range(n_sub):
                if act_faults:
                    faults.apply_to_plant(plant.t, plant)
                ev = plant_step(u, w_i)
                if ev:
                    events.extend(ev)
                i += 1
                t_i = plant.t
                ts[i] = t_i
                X = plant.X  # type: ignore[attr-defined]
                Xs[i] = X  # type: ignore[index]
                ys[i] = plant.y  # type: ignore[attr-defined, index]
                w_i = wind_at(float(X[0]), float(X[1]), t_i)
                ws[i, 0], ws[i, 1] = w_i
                if plant.terminated:
                    break
                got = sensors_step(t_i, plant)
                if got:
                    inbox.extend(got)
        else:
            u_applied = (max(cmd.F_rw, 0.0), cmd.w_cyl)
            for _ in range(n_sub):
                ev = plant.step(u, ws[i])
                if ev:
                    events.extend(ev)
                i += 1
                ts[i] = plant.t
                xs[i] = plant.x
                us[i - 1] = u_applied
                ws[i] = (const_wind if const_wind is not None
                         else _wind_at(wind, plant.t, plant.x))
                if plant.terminated:
                    break
        if plant.terminated:
            break
    wall = time.perf_counter() - wall0
    m = k + 1
    if world is not None:
        xs[1 : i + 1] = Xs[1 : i + 1, :4]  # type: ignore[index]
        # delivered over each step (at its end, under its command): tension, spin
        us[:i, 0] = ys[1 : i + 1, _F_W]  # type: ignore[index]
        us[:i, 1] = ys[1 : i + 1, _W_CYL]  # type: ignore[index]
    us[i] = us[i - 1] if i > 0 else us[i]
    ts, xs, us, ws = ts[: i + 1], xs[: i + 1], us[: i + 1], ws[: i + 1]
    outputs = dict(plant.model.outputs(xs, us, ws))
    if ys is not None:
        ys = ys[: i + 1]
        truth = {k: ys[:, j].copy() for j, k in enumerate(TRUTH_OUTPUTS)}
        outputs.update(truth)
        outputs["v_r_abm"] = truth["v_r"]
        outputs["v_r"] = truth["v_d"]  # the rope speed at the winch (drum)
        outputs["P"] = truth["P_winch"]
        measured.extend(inbox)
    control = {"t": c_t[:m], "F_rw_cmd": c_u[:m, 0], "w_cyl_cmd": c_u[:m, 1],
               "x_est": c_xe[:m], "wind_est": c_we[:m], "step_s": c_dt[:m]}
    if estimator is not None:
        control["estimator_step_s"] = c_est_dt[:m]
    control.update({key: v[:m] for key, v in info.items()})
    result = Run(ts, xs, us, ws, dict(outputs), control, tuple(modes), tuple(events),
                 plant.limits, wall, meta, tuple(measured))
    if logger is not None:
        logger.finish(result)
    return result
