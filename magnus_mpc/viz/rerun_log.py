"""Stream or save a closed-loop run to the rerun viewer (``RerunLogger``).

The logger implements the closed loop's ``RunLogger`` protocol (``start``,
``control_step``, ``finish``) on an explicit ``rerun.RecordingStream``; it never
touches rerun's global recording. The loop never depends on it.

Modes (``RerunLogger(mode)`` or ``rerun_logger_from_arg(text)``):

``off``
    Nothing is logged.
``save:PATH``
    Write a ``.rrd`` file (atomically: a temporary file renamed at ``finish``).
``spawn``
    Start the native viewer and stream to it. Without a display (no ``DISPLAY``
    or ``WAYLAND_DISPLAY`` on Linux) or when the viewer cannot start, say so on
    stderr and save to ``fallback_path`` instead.
``serve`` / ``serve:WEB_PORT[:GRPC_PORT]``
    Serve the data over gRPC and host rerun's web viewer (both listen on all network
    interfaces, 0.0.0.0); the URL, on localhost, is printed on stderr.
    ``keep_alive()`` keeps the process (and the servers) alive until Ctrl+C.

What is logged, on the timeline ``sim_time`` (a duration, s):

- ``scene/...`` the x–z plane. Rerun draws 2-D views with +y downward, so the
  scene's second coordinate is **-z** (altitude points up on screen); all
  scene positions are in m. ``scene/abm`` (ABM), ``scene/rope`` (winch to ABM),
  ``scene/estimate`` (estimated position), ``scene/mpc/predicted`` (the
  controller's predicted path, when it gives one), ``scene/reference`` (its
  reference point), ``scene/wind/abm`` and ``scene/wind/rope`` (wind arrows,
  ``wind_arrow_scale`` m per m/s), all at ``scene_hz``; static
  ``scene/trajectory/{actual,estimated,reference}`` and ``scene/limits/*``.
- ``ts/<group>/<series>`` scalar time series at the plant rate (or the control
  rate for commands and diagnostics); see ``SERIES_GROUPS``. Limits are drawn
  as grey two-point series.
- ``events``: text log of plant/scenario events, controller mode changes and each
  stretch of the run beyond an operating limit (its length and worst excess).

Optional diagnostics (logged when present, nothing to configure):

- every ``Command.info`` key becomes a control-rate series, grouped by name:
  keys ending in ``_s`` / ``_ms`` or holding ``time`` (e.g. ``solve_ms``; not the
  cycle progress ``tau_s``) go to ``ts/controller/timing/<key>`` (beside
  ``step_s``, the controller's measured wall time per step), keys holding
  ``status`` or starting ``qp_``, ``fallback``, ``guard``, ``estimate_`` (flags and
  counts) to ``ts/controller/status/<key>``, forces and spins (``F_*``, ``w_*``) to
  ``ts/controller/plan/<key>``, the others (e.g. ``slack``, ``tau_s``) to
  ``ts/controller/info/<key>``; each group has a view in the default blueprint;
- ``Command.predicted``: an (N, >= 2) array of predicted states ``[x, z, ...]``
  over the horizon (m), drawn as ``scene/mpc/predicted``;
- ``Command.reference``: the reference the controller tracks, (N, >= 2)
  ``[x, z, ...]`` over the horizon or one (>= 2,) point (m); its first point
  builds ``scene/reference`` and ``scene/trajectory/reference``;
- ``Estimate.P`` (6 x 6 covariance of ``[x, z, vx, vz, v_wx, v_wz]``) gives
  ``ts/estimator/sigma/<name>`` (square roots of its diagonal, SI units);
  ``Estimate.nis`` gives ``ts/estimator/nis`` (with the chi-square 95 % band of each
  sample's update dimension beside it when ``Estimate.extra["nis_dof"]`` carries it: the
  UKF's updates have 2 or 4); ``Estimate.rejected`` gives
  ``ts/estimator/rejected``; with an estimate, ``ts/estimator/error`` holds its
  position, velocity and wind errors against the truth; scalar ``Estimate.extra`` keys
  (readings such as the load cell's) give ``ts/estimator/readings/<key>``.

``control_step`` only keeps references to what it needs (a few microseconds);
everything is sent in batches (``send_columns``) at ``finish``. When a viewer
watches (``spawn``/``serve``, or ``live=True``), ``control_step`` also logs a
light live frame (ABM, rope, estimate, wind arrow, prediction, commands,
altitude) at most ``live_fps`` times per wall-clock second; those frames land
on the same entities as the batched data. If a run fails before ``finish``,
``close()`` removes the unfinished temporary file of ``save``.
"""

from __future__ import annotations

import math
import os
import sys
import time
import urllib.parse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magnus_mpc.files import mkstemp_shared

__all__ = [
    "MODES",
    "SERIES_GROUPS",
    "TIMELINE",
    "RerunLogger",
    "RerunMode",
    "add_rerun_argument",
    "default_blueprint",
    "has_display",
    "parse_rerun_mode",
    "rerun_logger_from_arg",
    "rerun_mode_arg",
]

#: The timeline every sample is logged on (a duration, s).
TIMELINE = "sim_time"
#: Accepted mode words (``save`` takes ``:PATH``, ``serve`` an optional ``:WEB_PORT``).
MODES: tuple[str, ...] = ("off", "spawn", "save:PATH", "serve", "serve:WEB_PORT[:GRPC_PORT]")
#: Time-series groups of the default blueprint: entity folder under ``ts/`` -> view title.
SERIES_GROUPS: dict[str, str] = {
    "force": "rope force [N]: winch commanded / delivered, ABM side",
    "spin": "cylinder spin w_cyl [rad/s]",
    "rope_speed": "rope speed v_r [m/s]",
    "power": "winch power P [W] and running cycle average",
    "altitude": "altitude z [m]",
    "omega": "speed ratio Omega [-]",
    "aero": "lift and drag coefficients Cl, Cd [-]",
    "rope_length": "rope length l_r [m]",
    "wind": "wind at the ABM [m/s]: true / estimated",
    "controller/timing": "controller timing: step wall time [s], solve time [s or ms]",
    "controller/status": "controller / solver status, flags and counts [-]",
    "controller/plan": "controller set-points [N, rad/s]: planned force, winch available, "
                       "assumed spin",
    "controller/info": "controller diagnostics (slack, cycle progress, weights, ...)",
    "estimator": "estimator: NIS [-], 1-sigma [SI], rejected",
    "estimator/readings": "estimator readings passed to the controller [SI]",
    "estimator/error": "estimation error |estimate - truth|: position [m], velocity and "
                       "wind [m/s]",
}

_STATE_NAMES = ("x", "z", "vx", "vz", "wind_x", "wind_z")

# Colours (RGB).
_C_TRUE = (31, 119, 180)
_C_EST = (255, 127, 14)
_C_REF = (44, 160, 44)
_C_PRED = (214, 39, 40)
_C_CMD = (255, 127, 14)
_C_LIMIT = (140, 140, 140)
_C_WIND = (23, 190, 207)
_C_AVG = (214, 39, 40)
_C_ROPE = (90, 90, 90)
_C_EXTRA = ((148, 103, 189), (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207))

_DEFAULT_WEB_PORT = 9090
_DEFAULT_GRPC_PORT = 9876


@dataclass(frozen=True)
class RerunMode:
    """A parsed ``--rerun`` value.

    Attributes
    ----------
    kind : {"off", "spawn", "save", "serve"}
        What to do.
    path : pathlib.Path or None
        Target file of ``save`` (a ``.rrd``).
    web_port : int or None
        Web-viewer port of ``serve`` (``None``: rerun's default 9090).
    grpc_port : int or None
        Data-server port of ``serve`` (``None``: rerun's default 9876).
    """

    kind: str
    path: Path | None = None
    web_port: int | None = None
    grpc_port: int | None = None


def parse_rerun_mode(text: str) -> RerunMode:
    """Parse ``off | spawn | save:PATH | serve[:WEB_PORT[:GRPC_PORT]]``.

    Raises ``ValueError`` naming the value and the accepted forms.
    """
    s = str(text).strip()
    allowed = "off, spawn, save:PATH or serve[:WEB_PORT[:GRPC_PORT]]"
    if s in ("off", "spawn", "serve"):
        return RerunMode(s)
    if s.startswith("save:"):
        path = s[len("save:"):]
        if not path:
            raise ValueError(f"rerun mode: save needs a path (save:PATH.rrd), got {text!r}")
        if Path(path).suffix != ".rrd":  # the viewer and `magnus-mpc view` open .rrd only
            raise ValueError(f"rerun mode: save writes a .rrd recording; the path must end "
                             f"in .rrd (save:PATH.rrd), got {text!r}")
        return RerunMode("save", path=Path(path))
    if s.startswith("serve:"):
        parts = s[len("serve:"):].split(":")
        if len(parts) > 2:
            raise ValueError(f"rerun mode: expected serve:WEB_PORT[:GRPC_PORT], got {text!r}")
        ports = []
        for name, port in zip(("web port", "gRPC port"), parts, strict=False):
            try:
                v = int(port)
            except ValueError:
                raise ValueError(f"rerun mode: serve {name} must be a whole number in "
                                 f"[1, 65535], got {port!r}") from None
            if not 1 <= v <= 65535:
                raise ValueError(f"rerun mode: serve {name} must be in [1, 65535], got {v}")
            ports.append(v)
        return RerunMode("serve", web_port=ports[0],
                         grpc_port=ports[1] if len(ports) > 1 else None)
    raise ValueError(f"rerun mode must be one of {allowed}; got {text!r}")


def has_display() -> bool:
    """Whether a native viewer window can open (Linux: ``DISPLAY`` or ``WAYLAND_DISPLAY``)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _rgb(c: Sequence[int]) -> list[int]:
    return [int(v) for v in c]


def default_blueprint(scene_bounds: Sequence[float] | None = None) -> Any:
    """The default viewer layout: x–z scene and events on the left, time series on the right.

    ``scene_bounds`` ``(x_min, x_max, z_min, z_max)`` (m) frames the scene
    (``finish`` sends the layout again framed on the flown trajectory).
    """
    import rerun.blueprint as rrb

    whole_run = rrb.TimeAxis(view_range=rrb.TimeRange(rrb.TimeRangeBoundary.infinite(),
                                                      rrb.TimeRangeBoundary.infinite()))

    def ts(group: str) -> Any:
        # a view shows its origin's subtree; a group nested in another is left out of it
        nested = [g for g in SERIES_GROUPS if g.startswith(f"{group}/")]
        return rrb.TimeSeriesView(origin=f"/ts/{group}", name=SERIES_GROUPS[group],
                                  contents=["+ $origin/**",
                                            *(f"- /ts/{g}/**" for g in nested)],
                                  axis_x=whole_run,
                                  plot_legend=rrb.PlotLegend(rrb.components.Corner2D.LeftTop))

    bounds = None
    if scene_bounds is not None:
        x0, x1, z0, z1 = (float(v) for v in scene_bounds)
        bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-z1, -z0])
    left = rrb.Vertical(
        rrb.Spatial2DView(origin="/scene", name="x–z scene (vertical axis is -z)",
                          visual_bounds=bounds),
        rrb.TextLogView(origin="/events", name="events"),
        row_shares=[3, 1],
    )
    main = rrb.Grid(ts("force"), ts("power"), ts("rope_speed"), ts("spin"),
                    ts("altitude"), ts("omega"), grid_columns=2)
    more = rrb.Tabs(ts("controller/plan"), ts("controller/timing"), ts("controller/status"),
                    ts("controller/info"), ts("estimator"), ts("estimator/error"),
                    ts("estimator/readings"),
                    ts("wind"), ts("aero"), ts("rope_length"))
    right = rrb.Vertical(main, more, row_shares=[3, 1])
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2, 3]),
        rrb.TimePanel(timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )


#: ``Command.info`` keys that are durations of the cycle, not wall times (``info``).
_NOT_TIMING = ("tau_s",)


def _info_group(key: str) -> str:
    """Folder of a ``Command.info`` key under ``ts/controller/`` (see the module doc)."""
    k = key.lower()
    if k not in _NOT_TIMING and (k.endswith(("_s", "_ms")) or "time" in k):
        return "timing"
    if "status" in k or k.startswith(("qp_", "fallback", "guard", "estimate_")):
        return "status"
    if key.startswith(("F_", "w_")):  # forces (N) and spins (rad/s) the controller sets
        return "plan"
    return "info"


#: Most episodes beyond one limit that become events (the rest are counted in one).
MAX_LIMIT_EVENTS = 50


def _limit_episodes(run: Any) -> list[tuple[float, str]]:
    """``(start s, text)`` of each stretch of the run beyond an operating limit, from the
    run's metrics (``LimitViolation.stretches``: plant rate), with its length and worst
    excess; past ``MAX_LIMIT_EVENTS`` per limit, one line counts the rest."""
    out: list[tuple[float, str]] = []
    for key, v in run.metrics.violations.items():
        unit = f" {v.unit}" if v.unit else ""
        for k, (t0, length, worst) in enumerate(v.stretches):
            if k == MAX_LIMIT_EVENTS:
                out.append((t0, f"{key}: {len(v.stretches) - k} more stretches"))
                break
            out.append((t0, f"{key}: {length:.2f} s, worst {worst:.4g}{unit} past "
                            f"{v.limit:g}{unit}"))
    return out


def _decimate_idx(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of ``t`` at most ``rate_hz`` apart in time (always the first and last)."""
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        return np.arange(len(t))
    bins = np.floor((t - t[0]) * rate_hz + 1e-9).astype(np.int64)
    keep = np.flatnonzero(np.diff(bins, prepend=bins[0] - 1) > 0)
    if keep[-1] != len(t) - 1:
        keep = np.append(keep, len(t) - 1)
    return keep


def _scene(xz: np.ndarray) -> np.ndarray:
    """[x, z] (m) -> scene coordinates [x, -z] (m)."""
    a = np.asarray(xz, dtype=float)
    return np.stack([a[..., 0], -a[..., 1]], axis=-1)


WindFn = Callable[[float, np.ndarray], np.ndarray]


class RerunLogger:
    """A ``RunLogger`` that sends a closed-loop run to rerun (see the module docstring).

    Parameters
    ----------
    mode
        ``off | spawn | save:PATH | serve[:WEB_PORT[:GRPC_PORT]]`` (text or ``RerunMode``).
    wind
        The wind the run flies in (constant ``[v_wx, v_wz]`` m/s or
        ``f(t, position) -> [v_wx, v_wz]``), used for the arrows along the rope;
        ``None``: the world's wind where the run has a world (the closed loop hands it
        over through ``use_world_wind``), else arrows only at the ABM (from the recorded
        wind).
    application_id, recording_id
        Rerun identifiers (a fixed ``recording_id`` makes files comparable).
    scene_hz
        Rate of the scene entities, Hz (simulated time; > 0).
    series_hz
        Rate of the time series, Hz (``None``: every plant and control sample).
    rope_wind_hz, rope_arrows
        Rate (Hz) and count of the wind arrows along the rope.
    wind_arrow_scale
        Arrow length per wind speed, m per m/s.
    live_fps
        Live frames per wall-clock second, at most (> 0).
    live
        Whether ``control_step`` logs live frames: ``None`` (default) when a
        viewer watches (``spawn``, ``serve``), not when saving.
    fallback_path
        Where ``spawn`` saves without a display.
    grpc_port
        gRPC port of ``serve`` when the mode names none (default 9876).
    out
        Text stream for the logger's messages (default ``sys.stderr``).
    """

    def __init__(
        self,
        mode: str | RerunMode = "off",
        *,
        wind: Sequence[float] | np.ndarray | WindFn | None = None,
        application_id: str = "magnus_mpc",
        recording_id: str | None = None,
        scene_hz: float = 10.0,
        series_hz: float | None = None,
        rope_wind_hz: float = 1.0,
        rope_arrows: int = 6,
        wind_arrow_scale: float = 3.0,
        live_fps: float = 10.0,
        live: bool | None = None,
        fallback_path: str | Path = "out/rerun/run.rrd",
        grpc_port: int | None = None,
        out: Any = None,
    ) -> None:
        self.mode = mode if isinstance(mode, RerunMode) else parse_rerun_mode(mode)
        for name, v in (("scene_hz", scene_hz), ("rope_wind_hz", rope_wind_hz),
                        ("wind_arrow_scale", wind_arrow_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RerunLogger: {name} must be a finite number > 0, got {v!r}")
        if series_hz is not None and not (math.isfinite(series_hz) and series_hz > 0):
            raise ValueError(f"RerunLogger: series_hz must be None or a finite number > 0, "
                             f"got {series_hz!r}")
        if not (math.isfinite(live_fps) and live_fps > 0):
            raise ValueError(
                f"RerunLogger: live_fps must be a finite number > 0, got {live_fps!r}")
        if not (isinstance(rope_arrows, int) and 0 <= rope_arrows <= 100):
            raise ValueError(f"RerunLogger: rope_arrows must be a whole number in [0, 100], "
                             f"got {rope_arrows!r}")
        if wind is not None and not callable(wind):
            w = np.asarray(wind, dtype=float)
            if w.shape != (2,) or not np.all(np.isfinite(w)):
                raise ValueError(f"RerunLogger: wind must be 2 finite numbers (m/s) or a "
                                 f"callable, got {wind!r}")
            wind = w
        self._wind = wind
        self._wind_given = wind is not None
        self.application_id = application_id
        self.recording_id = recording_id
        self.scene_hz = float(scene_hz)
        self.series_hz = None if series_hz is None else float(series_hz)
        self.rope_wind_hz = float(rope_wind_hz)
        self.rope_arrows = rope_arrows
        self.wind_arrow_scale = float(wind_arrow_scale)
        self.live_fps = float(live_fps)
        self.live = live
        self.fallback_path = Path(fallback_path)
        self.grpc_port = grpc_port
        self._out = out if out is not None else sys.stderr
        self.rec: Any = None
        #: Where the recording goes (``save``, or ``spawn`` fallen back to saving).
        self.path: Path | None = None
        #: Web-viewer URL of ``serve``.
        self.url: str | None = None
        self._tmp: Path | None = None
        self._live = False
        self._reset_buffers()

    # ------------------------------------------------------------------ setup
    def _say(self, msg: str) -> None:
        print(f"rerun: {msg}", file=self._out, flush=True)

    def _reset_buffers(self) -> None:
        self._k = 0
        self._pred_t: list[float] = []
        self._pred: list[np.ndarray] = []
        self._ref_t: list[float] = []
        self._ref: list[np.ndarray] = []
        self._est_t: list[float] = []
        self._P: list[np.ndarray] = []
        self._nis: list[float] = []
        self._nis_dof: list[float] = []
        self._rejected: list[float] = []
        self._extra: dict[str, list[tuple[float, float]]] = {}
        self._last_live = -math.inf

    @property
    def enabled(self) -> bool:
        """Whether anything is logged (``mode`` is not ``off``)."""
        return self.mode.kind != "off"

    def _open(self) -> None:
        import rerun as rr

        kw: dict[str, Any] = {}
        if self.recording_id is not None:
            kw["recording_id"] = self.recording_id
        self.rec = rr.RecordingStream(self.application_id, **kw)
        bp = default_blueprint()
        kind = self.mode.kind
        if kind == "spawn":
            if not has_display():
                self._say(f"no display (DISPLAY / WAYLAND_DISPLAY unset): cannot spawn the "
                          f"viewer; saving to {self.fallback_path} instead")
                kind = "save"
            else:
                try:
                    self.rec.spawn(default_blueprint=bp)
                    self._live = True
                except Exception as exc:  # the viewer binary may fail to start
                    self._say(f"could not spawn the viewer ({exc}); saving to "
                              f"{self.fallback_path} instead")
                    kind = "save"
        if kind == "save":
            self.path = self.mode.path if self.mode.kind == "save" else self.fallback_path
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = mkstemp_shared(self.path.parent, f".{self.path.name}.", ".tmp")
            os.close(fd)
            self._tmp = Path(tmp)
            self.rec.save(self._tmp, default_blueprint=bp)
        elif kind == "serve":
            port = self.mode.grpc_port or self.grpc_port or _DEFAULT_GRPC_PORT
            grpc_url = self.rec.serve_grpc(grpc_port=port, default_blueprint=bp)
            web_port = self.mode.web_port or _DEFAULT_WEB_PORT
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
            self.url = (f"http://localhost:{web_port}/?url="
                        f"{urllib.parse.quote(grpc_url, safe='')}")
            self._say(f"web viewer at {self.url}")
            self._live = True
        if self.live is not None:
            self._live = self.live

    # ------------------------------------------------------- RunLogger protocol
    def use_world_wind(self, wind: WindFn) -> None:
        """The run's world wind ``wind(t, [x, z])`` (m/s), for the arrows along the rope
        unless a wind was given to the constructor (called by the closed loop)."""
        if not self._wind_given:
            self._wind = wind

    def start(self, meta: dict[str, Any]) -> None:
        """Open the recording and log the static parts (styles, labels)."""
        if not self.enabled:
            return
        import rerun as rr

        self._reset_buffers()
        if self.rec is None:
            self._open()
        rec = self.rec
        text = ", ".join(f"{k}={v}" for k, v in meta.items()) or "closed-loop run"
        rec.log("meta", rr.TextDocument(f"magnus-mpc run: {text}"), static=True)
        rec.log("scene/abm", rr.Points2D.from_fields(colors=[_rgb(_C_TRUE)], radii=[3.0],
                                                     labels=["ABM"]), static=True)
        rec.log("scene/estimate", rr.Points2D.from_fields(colors=[_rgb(_C_EST)], radii=[2.0]),
                static=True)
        rec.log("scene/reference", rr.Points2D.from_fields(colors=[_rgb(_C_REF)], radii=[2.0]),
                static=True)
        rec.log("scene/rope", rr.LineStrips2D.from_fields(colors=[_rgb(_C_ROPE)], radii=[0.6]),
                static=True)
        rec.log("scene/mpc/predicted",
                rr.LineStrips2D.from_fields(colors=[_rgb(_C_PRED)], radii=[0.8]), static=True)
        for e in ("scene/wind/abm", "scene/wind/rope"):
            rec.log(e, rr.Arrows2D.from_fields(colors=[_rgb(_C_WIND)], radii=[0.5]), static=True)

    def control_step(self, t: float, x_true: np.ndarray, estimate: Any, command: Any,
                     wind_true: np.ndarray) -> None:
        """Keep this step's optional diagnostics; log a live frame when one is due."""
        if not self.enabled:
            return
        pred = getattr(command, "predicted", None)
        if pred is not None:
            self._pred_t.append(t)
            self._pred.append(pred)
        ref = getattr(command, "reference", None)
        if ref is not None:
            self._ref_t.append(t)
            self._ref.append(ref)
        P = getattr(estimate, "P", None)
        nis = getattr(estimate, "nis", None)
        extra = getattr(estimate, "extra", None)
        if P is not None or nis is not None or extra:
            self._est_t.append(t)
            self._P.append(np.diag(P).copy() if P is not None else np.full(6, np.nan))
            self._nis.append(math.nan if nis is None else float(nis))
            dof = extra.get("nis_dof") if extra else None
            self._nis_dof.append(float(dof) if isinstance(dof, (int, float)) else math.nan)
            self._rejected.append(float(getattr(estimate, "rejected", 0)))
            if extra:
                for key, val in extra.items():
                    if isinstance(val, (int, float)):
                        self._extra.setdefault(key, []).append((t, float(val)))
        if self._live:
            now = time.perf_counter()
            if now - self._last_live >= 1.0 / self.live_fps:
                self._last_live = now
                self._live_frame(t, x_true, estimate, command, wind_true, pred)

    def _live_frame(self, t: float, x: np.ndarray, est: Any, cmd: Any, wind: np.ndarray,
                    pred: Any) -> None:
        import rerun as rr

        rec = self.rec
        rec.set_time(TIMELINE, duration=t)
        p = _scene(np.asarray(x[:2], dtype=float))
        rec.log("scene/abm", rr.Points2D([p]))
        rec.log("scene/rope", rr.LineStrips2D([[[0.0, 0.0], p]]))
        rec.log("scene/estimate", rr.Points2D([_scene(np.asarray(est.x[:2], dtype=float))]))
        rec.log("scene/wind/abm", rr.Arrows2D(origins=[p], vectors=[
            np.array([wind[0], -wind[1]]) * self.wind_arrow_scale]))
        if pred is not None:
            rec.log("scene/mpc/predicted", rr.LineStrips2D([_scene(np.asarray(pred)[:, :2])]))
        rec.log("ts/force/F_rw_cmd", rr.Scalars(float(cmd.F_rw)))
        rec.log("ts/spin/w_cyl_cmd", rr.Scalars(float(cmd.w_cyl)))
        rec.log("ts/altitude/z", rr.Scalars(float(x[1])))

    def finish(self, run: Any) -> None:
        """Send the whole run in batches, then close (``save``: rename into place)."""
        if not self.enabled or self.rec is None:
            return
        self._log_run(run)
        x = np.asarray(run.x)
        if len(x):
            lo, hi = x[:, :2].min(axis=0), x[:, :2].max(axis=0)
            pad = 0.1 * max(float(np.max(hi - lo)), 20.0)
            self.rec.send_blueprint(default_blueprint(
                (min(0.0, lo[0]) - pad, hi[0] + pad, min(0.0, lo[1]) - pad, hi[1] + pad)))
        self.rec.flush()
        if self._tmp is not None and self.path is not None:
            self.rec.disconnect()
            self.rec = None  # a further run opens a new recording
            os.replace(self._tmp, self.path)
            self._tmp = None
            from magnus_mpc.cli.common import program_name

            self._say(f"recording saved to {self.path}; open it with "
                      f"`{program_name()} view {self.path}` or `rerun {self.path}`")

    def keep_alive(self) -> None:
        """``serve``: block until Ctrl+C so the viewer keeps its data; otherwise return."""
        if self.url is None:
            return
        self._say(f"serving the run at {self.url} — press Ctrl+C to stop")
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            self._say("stopped")

    def close(self) -> None:
        """Drop the recording (removes an unfinished temporary file)."""
        if self.rec is not None:
            self.rec.disconnect()
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None

    # -------------------------------------------------------------- batching
    def _series(self, entity: str, t: np.ndarray, y: Any, names: str | Sequence[str],
                colors: Sequence[int] | Sequence[Sequence[int]], width: float = 1.5) -> None:
        """One entity of one or more scalar series sharing the time column ``t`` (s)."""
        import rerun as rr

        y = np.asarray(y, dtype=float)
        names = [names] if isinstance(names, str) else list(names)
        cols = [colors] if isinstance(colors[0], int) else list(colors)
        self.rec.log(entity, rr.SeriesLines(colors=[_rgb(c) for c in cols], names=names,
                                            widths=[width] * len(names)), static=True)
        self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                              columns=rr.Scalars.columns(scalars=y))

    def _limits(self, entity: str, t: np.ndarray, values: Sequence[float],
                names: Sequence[str]) -> None:
        """Constant limits drawn as grey two-point series (infinite ones are left out)."""
        keep = [i for i, v in enumerate(values) if math.isfinite(v)]
        if keep:
            v = np.array([values[i] for i in keep])
            self._series(entity, np.array([t[0], t[-1]]), np.stack([v, v]),
                         [names[i] for i in keep], [_C_LIMIT] * len(keep), 1.0)

    def _log_run(self, run: Any) -> None:
        import rerun as rr

        rec = self.rec
        t, x, u, w, y, c = run.t, run.x, run.u, run.wind, run.outputs, run.control
        lim = run.limits
        ct = np.asarray(c["t"], dtype=float)
        p_avg = self._cycle_average(run)
        if self.series_hz is not None:
            i = _decimate_idx(t, self.series_hz)
            t, x, u, w, p_avg = t[i], x[i], u[i], w[i], p_avg[i]
            y = {k: v[i] for k, v in y.items()}
            j = _decimate_idx(ct, self.series_hz)
            c = {k: np.asarray(v)[j] for k, v in c.items()}
            ct = ct[j]

        # --- time series at the plant rate (series of one view share one entity)
        self._series("ts/force/plant", t, np.stack([u[:, 0], y["F_r_abm"]], axis=1),
                     ["F_rw delivered (winch)", "|F_r| ABM side"], [_C_TRUE, _C_EXTRA[0]])
        self._series("ts/force/F_rw_cmd", ct, c["F_rw_cmd"], "F_rw commanded", _C_CMD, 1.0)
        self._limits("ts/force/limits", t, [lim.F_r_max, lim.F_rw_max],
                     ["F_r_max (rope strength)", "F_rw_max (winch)"])
        self._series("ts/spin/w_cyl", t, u[:, 1], "w_cyl applied", _C_TRUE)
        self._series("ts/spin/w_cyl_cmd", ct, c["w_cyl_cmd"], "w_cyl commanded", _C_CMD, 1.0)
        self._limits("ts/spin/limits", t, [-lim.w_cyl_max, lim.w_cyl_max],
                     ["-w_cyl_max", "+w_cyl_max"])
        self._series("ts/rope_speed/v_r", t, y["v_r"], "v_r", _C_TRUE)
        self._limits("ts/rope_speed/limits", t, [lim.v_r_min, lim.v_r_max],
                     ["v_r_min", "v_r_max"])
        self._series("ts/power/plant", t, np.stack([y["P"], p_avg], axis=1),
                     ["P", "running cycle average"], [_C_TRUE, _C_AVG])
        self._series("ts/altitude/z", t, x[:, 1], "z", _C_TRUE)
        self._limits("ts/altitude/limits", t, [lim.z_min], ["z_min"])
        self._series("ts/omega/Omega", t, y["Omega"], "Omega", _C_TRUE)
        self._limits("ts/omega/limits", t, [lim.omega_max], ["Omega_max"])
        self._series("ts/aero/plant", t, np.stack([y["Cl"], y["Cd"]], axis=1), ["Cl", "Cd"],
                     [_C_TRUE, _C_EST])
        self._series("ts/rope_length/l_r", t, y["l_r"], "l_r", _C_TRUE)
        self._limits("ts/rope_length/limits", t, [lim.l_r_max], ["l_r_max"])
        we = np.asarray(c["wind_est"], dtype=float)
        self._series("ts/wind/true", t, w, ["v_wx true", "v_wz true"], [_C_TRUE, _C_EXTRA[0]])
        self._series("ts/wind/estimated", ct, we, ["v_wx estimated", "v_wz estimated"],
                     [_C_EST, _C_EXTRA[1]], 1.0)

        # --- controller diagnostics (control rate): step time and every info key
        self._series("ts/controller/timing/step_s", ct, c["step_s"],
                     "controller step wall time [s]",
                     _C_LIMIT, 1.0)
        std = {"t", "F_rw_cmd", "w_cyl_cmd", "x_est", "wind_est", "step_s"}
        extra_keys = [k for k in c if k not in std and np.ndim(c[k]) == 1]
        for i, key in enumerate(extra_keys):
            self._series(f"ts/controller/{_info_group(key)}/{key}", ct, c[key], key,
                         _C_EXTRA[i % len(_C_EXTRA)],
                         1.0)

        # --- estimator diagnostics
        if self._est_t:
            et = np.asarray(self._est_t)
            Pd = np.asarray(self._P, dtype=float)
            if np.any(np.isfinite(Pd)):
                names = _STATE_NAMES[: Pd.shape[1]]
                self._series("ts/estimator/sigma", et, np.sqrt(np.abs(Pd)),
                             [f"sigma {n}" for n in names],
                             [_C_EXTRA[j % len(_C_EXTRA)] for j in range(len(names))], 1.0)
            nis = np.asarray(self._nis)
            dof = np.asarray(self._nis_dof)
            if np.any(np.isfinite(nis)) and np.any(dof > 0):
                # the updates have 2 or 4 dimensions: each sample gets its own 95 % band
                from scipy.stats import chi2

                ok = dof > 0
                d = np.where(ok, dof, 1.0)
                lo = np.where(ok, chi2.ppf(0.025, d), np.nan)
                hi = np.where(ok, chi2.ppf(0.975, d), np.nan)
                self._series("ts/estimator/nis", et, np.stack([nis, lo, hi], axis=1),
                             ["NIS", "95 % band, low", "95 % band, high"],
                             [_C_EST, _C_LIMIT, _C_LIMIT])
            elif np.any(np.isfinite(nis)):
                self._series("ts/estimator/nis", et, nis, "NIS", _C_EST)
            self._series("ts/estimator/rejected", et, self._rejected, "rejected measurements",
                         _C_LIMIT, 1.0)
            # the estimate against the truth at the control samples (a simulator's view)
            tt, xt, wt = (np.asarray(a, dtype=float) for a in (run.t, run.x, run.wind))
            idx = np.minimum(np.searchsorted(tt, ct - 1e-9), len(tt) - 1)
            xe = np.asarray(c["x_est"], dtype=float)
            err = np.stack([np.linalg.norm(xe[:, :2] - xt[idx, :2], axis=1),
                            np.linalg.norm(xe[:, 2:4] - xt[idx, 2:4], axis=1),
                            np.linalg.norm(we - wt[idx], axis=1)], axis=1)
            self._series("ts/estimator/error", ct, err,
                         ["position error [m]", "velocity error [m/s]", "wind error [m/s]"],
                         [_C_TRUE, _C_EST, _C_WIND], 1.0)
            for i, (key, vals) in enumerate(self._extra.items()):
                a = np.asarray(vals, dtype=float)
                self._series(f"ts/estimator/readings/{key}", a[:, 0], a[:, 1], key,
                             _C_EXTRA[i % len(_C_EXTRA)], 1.0)

        # --- scene
        self._log_scene(run)

        # --- events: plant / scenario events, limit stretches, controller mode changes
        ev_t: list[float] = []
        ev_text: list[str] = []
        ev_level: list[str] = []
        for e in run.events:  # plant and scenario events: t, kind, detail, terminal
            terminal = bool(getattr(e, "terminal", False))
            detail = getattr(e, "detail", "")
            ev_t.append(float(e.t))
            ev_text.append(f"{getattr(e, 'kind', 'event')}: {detail}"
                           + (" (run ended)" if terminal else ""))
            ev_level.append("ERROR" if terminal else "WARN")
        for t0, text in _limit_episodes(run):  # each stretch beyond an operating limit
            ev_t.append(t0)
            ev_text.append(text)
            ev_level.append("WARN")
        prev = None
        ct_all = np.asarray(run.control["t"], dtype=float)
        for k, m in enumerate(run.modes[: len(ct_all)]):
            if m != prev:
                ev_t.append(float(ct_all[k]))
                ev_text.append(f"mode: {m}")
                ev_level.append("INFO")
                prev = m
        if ev_t:
            order = np.argsort(ev_t, kind="stable")
            rec.send_columns("events",
                             indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ev_t)[order])],
                             columns=rr.TextLog.columns(text=[ev_text[i] for i in order],
                                                        level=[ev_level[i] for i in order]))

    def _cycle_average(self, run: Any) -> np.ndarray:
        """Winch power averaged over the last cycle period (cumulative before one has passed), W."""
        t = run.t
        v_r = run.outputs["v_r"]
        F = run.u[:, 0]
        dE = F[:-1] * 0.5 * (v_r[:-1] + v_r[1:]) * np.diff(t)
        E = np.concatenate([[0.0], np.cumsum(dE)])
        period = float(getattr(run.metrics, "cycle_time_s", math.nan))
        el = t - t[0]
        avg = np.full(len(t), np.nan)
        avg[1:] = E[1:] / el[1:]
        if math.isfinite(period) and period > 0:
            j = np.searchsorted(t, t - period, side="left")
            full = el >= period
            span = t[full] - t[j[full]]
            avg[full] = (E[full] - E[j[full]]) / np.where(span > 0, span, np.nan)
        return avg

    def _wind_at(self, t: float, pts: np.ndarray) -> np.ndarray:
        if callable(self._wind):
            return np.array([np.asarray(self._wind(t, p), dtype=float) for p in pts])
        return np.broadcast_to(self._wind, pts.shape)

    def _log_scene(self, run: Any) -> None:
        import rerun as rr

        rec = self.rec
        t, x, w, lim = run.t, run.x, run.wind, run.limits
        c = run.control
        ct = np.asarray(c["t"], dtype=float)
        idx = _decimate_idx(t, self.scene_hz)
        ts = t[idx]
        p = _scene(x[idx, :2])
        col = rr.TimeColumn(TIMELINE, duration=ts)
        rec.send_columns("scene/abm", indexes=[col], columns=rr.Points2D.columns(positions=p))
        strips = np.stack([np.zeros_like(p), p], axis=1)  # (n, 2, 2): the numpy fast path
        rec.send_columns("scene/rope", indexes=[col],
                         columns=rr.LineStrips2D.columns(strips=strips))
        wv = np.stack([w[idx, 0], -w[idx, 1]], axis=1) * self.wind_arrow_scale
        rec.send_columns("scene/wind/abm", indexes=[col],
                         columns=rr.Arrows2D.columns(origins=p, vectors=wv))
        cidx = _decimate_idx(ct, self.scene_hz)
        xe = np.asarray(c["x_est"], dtype=float)
        rec.send_columns("scene/estimate",
                         indexes=[rr.TimeColumn(TIMELINE, duration=ct[cidx])],
                         columns=rr.Points2D.columns(positions=_scene(xe[cidx, :2])))

        # wind along the rope (needs the wind field)
        k = self.rope_arrows
        if self._wind is not None and k > 0:
            ridx = _decimate_idx(t, self.rope_wind_hz)
            frac = (np.arange(k) + 0.5) / k
            origins = x[ridx, None, :2] * frac[None, :, None]  # (n, k, 2) in [x, z]
            vecs = np.stack([self._wind_at(float(ti), o) for ti, o in zip(t[ridx], origins,
                                                                          strict=True)])
            o_s = _scene(origins).reshape(-1, 2)
            v_s = (np.stack([vecs[..., 0], -vecs[..., 1]], axis=-1) * self.wind_arrow_scale)
            rec.send_columns("scene/wind/rope",
                             indexes=[rr.TimeColumn(TIMELINE, duration=t[ridx])],
                             columns=rr.Arrows2D.columns(origins=o_s, vectors=v_s.reshape(-1, 2))
                             .partition([k] * len(ridx)))

        # MPC predicted path and reference (control rate, decimated to scene rate)
        if self._pred:
            pt = np.asarray(self._pred_t)
            pi = _decimate_idx(pt, self.scene_hz)
            paths = [_scene(np.asarray(self._pred[i], dtype=float)[:, :2]) for i in pi]
            same = len({p.shape for p in paths}) == 1
            rec.send_columns("scene/mpc/predicted",
                             indexes=[rr.TimeColumn(TIMELINE, duration=pt[pi])],
                             columns=rr.LineStrips2D.columns(
                                 strips=np.stack(paths) if same else paths))
        ref_pts = None
        if self._ref:
            rt = np.asarray(self._ref_t)
            ref_pts = np.array([np.atleast_2d(np.asarray(r, dtype=float))[0, :2]
                                for r in self._ref])
            ri = _decimate_idx(rt, self.scene_hz)
            rec.send_columns("scene/reference",
                             indexes=[rr.TimeColumn(TIMELINE, duration=rt[ri])],
                             columns=rr.Points2D.columns(positions=_scene(ref_pts[ri])))

        # static: whole trajectories and the limits
        n_max = 20000
        step = max(1, len(t) // n_max)
        rec.log("scene/trajectory/actual",
                rr.LineStrips2D([_scene(x[::step, :2])], colors=[_rgb(_C_TRUE)], radii=[0.4],
                                draw_order=[20.0]), static=True)
        cstep = max(1, len(ct) // n_max)
        rec.log("scene/trajectory/estimated",
                rr.LineStrips2D([_scene(xe[::cstep, :2])], colors=[_rgb(_C_EST)], radii=[0.3],
                                draw_order=[10.0]), static=True)
        if ref_pts is not None:
            rstep = max(1, len(ref_pts) // n_max)
            rec.log("scene/trajectory/reference",
                    rr.LineStrips2D([_scene(ref_pts[::rstep])], colors=[_rgb(_C_REF)],
                                    radii=[0.4]), static=True)
        x_hi = max(float(np.max(x[:, 0])) * 1.1, 50.0)
        rec.log("scene/limits/z_min",
                rr.LineStrips2D([_scene(np.array([[0.0, lim.z_min], [x_hi, lim.z_min]]))],
                                colors=[_rgb(_C_LIMIT)], radii=[0.3],
                                labels=[f"z_min = {lim.z_min:g} m"]), static=True)
        if math.isfinite(lim.l_r_max):
            ang = np.linspace(0.0, math.pi / 2, 90)
            arc = np.stack([lim.l_r_max * np.cos(ang), lim.l_r_max * np.sin(ang)], axis=1)
            rec.log("scene/limits/l_r_max",
                    rr.LineStrips2D([_scene(arc)], colors=[_rgb(_C_LIMIT)], radii=[0.3],
                                    labels=[f"l_r_max = {lim.l_r_max:g} m"]), static=True)
        rec.log("scene/ground", rr.LineStrips2D([[[0.0, 0.0], [x_hi, 0.0]]],
                                                colors=[[60, 60, 60]], radii=[0.5]), static=True)


def rerun_logger_from_arg(text: str | None, **kwargs: Any) -> RerunLogger | None:
    """``--rerun`` value -> a ``RerunLogger``, or ``None`` for ``off``/``None``.

    ``kwargs`` go to ``RerunLogger`` (e.g. ``wind=``). Raises ``ValueError`` on a bad value.
    """
    if text is None:
        return None
    mode = parse_rerun_mode(text)
    if mode.kind == "off":
        return None
    return RerunLogger(mode, **kwargs)


def rerun_mode_arg(text: str) -> str:
    """argparse ``type=`` for ``--rerun``: validates, returns the text."""
    import argparse

    try:
        parse_rerun_mode(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_rerun_argument(parser: Any) -> None:
    """Register ``--rerun off|spawn|save:PATH|serve[:WEB_PORT]`` on an argparse parser."""
    parser.add_argument(
        "--rerun", type=rerun_mode_arg, default="off", metavar="MODE",
        help="rerun visualization: off (default), spawn (native viewer; saves to "
             "out/rerun/run.rrd without a display), save:PATH.rrd, serve[:WEB_PORT[:GRPC_PORT]] "
             "(web viewer listening on 0.0.0.0, default ports 9090 and 9876, its localhost URL "
             "printed; Ctrl+C stops)")
