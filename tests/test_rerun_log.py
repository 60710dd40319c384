"""The rerun logger: a saved recording read back through rerun's dataframe (catalog) API."""

from __future__ import annotations

import io
import itertools
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from magnus_mpc.control.base import Command
from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.viz.rerun_log import (
    TIMELINE,
    RerunLogger,
    parse_rerun_mode,
    rerun_logger_from_arg,
)
from sim.closed_loop import run

rr = pytest.importorskip("rerun")
pytest.importorskip("datafusion", reason="rerun's dataframe API needs rerun-sdk[catalog]")

DURATION = 20.0
HORIZON = 8
EVENT_STEP = 251  # the controller's 251st call, at t = 5.0 s


@dataclass(frozen=True)
class _MpcCommand(Command):
    """A command carrying the optional MPC diagnostics of the logger's contract."""

    predicted: np.ndarray | None = None
    reference: np.ndarray | None = None


class _FakeMpc:
    """The baseline, dressed as an MPC: info scalars, a predicted path and a reference."""

    def __init__(self) -> None:
        self.inner = BaselineController()
        self.dt = self.inner.dt
        self.k = 0

    def reset(self) -> None:
        self.inner.reset()
        self.k = 0

    def step(self, t, estimate):
        c = self.inner.step(t, estimate)
        self.k += 1
        x = np.asarray(estimate.x)
        steps = np.arange(HORIZON)[:, None] * self.dt
        pred = np.hstack([x[:2] + x[2:] * steps, np.tile(x[2:], (HORIZON, 1))])
        ref = pred + np.array([1.0, 2.0, 0.0, 0.0])
        info = {**c.info, "solve_time_s": 1e-3 * (1 + self.k % 3), "status": float(self.k % 2),
                "slack": 0.5 * t}
        F = -10.0 if self.k == EVENT_STEP else c.F_rw  # one push request: a plant event
        return _MpcCommand(F, c.w_cyl, c.mode, info, predicted=pred, reference=ref)


class _WithCovariance:
    """Forwards to a RerunLogger, handing it estimates that carry P and NIS (as a UKF would)."""

    def __init__(self, inner: RerunLogger) -> None:
        self.inner = inner

    def start(self, meta):
        self.inner.start(meta)

    def control_step(self, t, x_true, estimate, command, wind_true):
        P = np.diag([1.0, 4.0, 0.25, 0.01, 9.0, 16.0]) * (1.0 + t)
        dof = 2.0 if int(t) % 2 else 4.0  # the UKF's updates have 2 or 4 dimensions
        est = replace(estimate, P=P, nis=2.0 + np.sin(t), rejected=int(t),
                      extra={**estimate.extra, "nis_dof": dof})
        self.inner.control_step(t, x_true, est, command, wind_true)

    def finish(self, r):
        self.inner.finish(r)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rerun")
    path = d / "run.rrd"
    lg = RerunLogger(f"save:{path}", wind=(10.0, 0.0), recording_id="test-run", out=io.StringIO())
    r = run(_FakeMpc(), duration_s=DURATION, wind=(10.0, 0.0), logger=_WithCovariance(lg))
    with rr.server.Server(datasets={"d": [str(path)]}) as srv:
        ds = srv.client().get_dataset("d")
        yield r, path, ds


def _read(ds, entity: str, component: str):
    """(times in s, list of values per row) of one component, rows where it is set."""
    tbl = ds.filter_contents([entity]).reader(index=TIMELINE).to_arrow_table()
    name = f"{entity}:{component}"
    vals = tbl.column(name).to_pylist()
    t = np.asarray(tbl.column(TIMELINE).cast("int64").to_numpy(), dtype=float) * 1e-9
    keep = [i for i, v in enumerate(vals) if v is not None]
    return t[keep], [vals[i] for i in keep]


def _static(ds, entity: str, component: str):
    tbl = ds.filter_contents([entity]).reader(index=None).to_arrow_table()
    return tbl.column(f"{entity}:{component}").to_pylist()[0]


def test_saved_file_is_renamed_into_place(recorded):
    _, path, _ = recorded
    assert path.is_file() and path.stat().st_size > 10_000
    assert not list(path.parent.glob(".run.rrd.*.tmp"))


def test_entities_present(recorded):
    _, _, ds = recorded
    entities = {c.entity_path for c in ds.schema().component_columns()}
    expected = {
        "/scene/abm", "/scene/rope", "/scene/estimate", "/scene/reference",
        "/scene/mpc/predicted", "/scene/wind/abm", "/scene/wind/rope",
        "/scene/trajectory/actual", "/scene/trajectory/estimated",
        "/scene/trajectory/reference", "/scene/limits/z_min", "/scene/limits/l_r_max",
        "/ts/force/plant", "/ts/force/F_rw_cmd", "/ts/force/limits", "/ts/spin/w_cyl",
        "/ts/spin/w_cyl_cmd", "/ts/rope_speed/v_r", "/ts/rope_speed/limits", "/ts/power/plant",
        "/ts/altitude/z", "/ts/altitude/limits", "/ts/omega/Omega", "/ts/aero/plant",
        "/ts/rope_length/l_r", "/ts/wind/true", "/ts/wind/estimated",
        "/ts/controller/timing/solve_time_s", "/ts/controller/status/status",
        "/ts/controller/info/slack", "/ts/controller/timing/step_s", "/ts/estimator/nis",
        "/ts/estimator/sigma",
        "/ts/estimator/rejected", "/events",
    }
    assert expected <= entities, sorted(expected - entities)


def test_plant_rate_series_match_the_run(recorded):
    r, _, ds = recorded
    n = len(r.t)
    assert n == round(DURATION / 0.01) + 1
    t, z = _read(ds, "/ts/altitude/z", "Scalars:scalars")
    assert len(z) == n
    np.testing.assert_allclose(t, r.t, atol=1e-9)
    np.testing.assert_allclose([v[0] for v in z], r.x[:, 1], rtol=0, atol=1e-12)
    t, fp = _read(ds, "/ts/force/plant", "Scalars:scalars")
    assert len(fp) == n and all(len(v) == 2 for v in fp)
    fp = np.asarray(fp)
    np.testing.assert_allclose(fp[:, 0], r.u[:, 0])
    np.testing.assert_allclose(fp[:, 1], r.outputs["F_r_abm"])
    names = _static(ds, "/ts/force/plant", "SeriesLines:names")
    assert names == ["F_rw delivered (winch)", "|F_r| ABM side"]
    # the running cycle average is a power average, bounded by the extremes of P
    _, pw = _read(ds, "/ts/power/plant", "Scalars:scalars")
    pw = np.asarray(pw)
    np.testing.assert_allclose(pw[:, 0], r.outputs["P"])
    avg = pw[1:, 1]
    assert np.all(avg <= r.outputs["P"].max() + 1e-6) and np.all(avg >= r.outputs["P"].min() - 1e-6)
    # the cumulative average at the end is the run's energy over its duration
    e = np.sum(r.u[:-1, 0] * 0.5 * (r.outputs["v_r"][:-1] + r.outputs["v_r"][1:])
               * np.diff(r.t))
    assert avg[-1] == pytest.approx(e / r.duration_s, rel=1e-9)


def test_limits_are_drawn(recorded):
    r, _, ds = recorded
    t, v = _read(ds, "/ts/rope_speed/limits", "Scalars:scalars")
    np.testing.assert_allclose(t, [r.t[0], r.t[-1]])
    np.testing.assert_allclose(v, [[r.limits.v_r_min, r.limits.v_r_max]] * 2)
    _, v = _read(ds, "/ts/force/limits", "Scalars:scalars")
    assert v[0] == [r.limits.F_r_max]  # the infinite winch rating is left out


def test_control_rate_series_and_mpc_diagnostics(recorded):
    r, _, ds = recorded
    m = len(r.control["t"])
    assert m == round(DURATION / BaselineController().dt)
    t, s = _read(ds, "/ts/controller/timing/solve_time_s", "Scalars:scalars")
    assert len(s) == m
    np.testing.assert_allclose([v[0] for v in s], 1e-3 * (1 + np.arange(1, m + 1) % 3))
    _, c = _read(ds, "/ts/force/F_rw_cmd", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in c], r.control["F_rw_cmd"])
    # predicted path: one strip of HORIZON points per scene frame, at ~10 Hz
    t, strips = _read(ds, "/scene/mpc/predicted", "LineStrips2D:strips")
    assert all(len(s[0]) == HORIZON for s in strips)
    assert DURATION * 10 <= len(t) <= DURATION * 10 + 2
    assert np.all(np.diff(t[:-1]) == pytest.approx(0.1, abs=0.011))
    k = int(np.searchsorted(r.control["t"], t[5] - 1e-9))
    x = r.control["x_est"][k]
    np.testing.assert_allclose(strips[5][0][0], [x[0], -x[1]])  # scene y is -z


def test_estimator_diagnostics(recorded):
    r, _, ds = recorded
    t, sig = _read(ds, "/ts/estimator/sigma", "Scalars:scalars")
    sig = np.asarray(sig)
    ct = r.control["t"]
    assert sig.shape == (len(ct), 6)
    np.testing.assert_allclose(t, ct, atol=1e-9)  # the timeline is in whole nanoseconds
    expected = np.sqrt(np.outer(1.0 + ct, [1.0, 4.0, 0.25, 0.01, 9.0, 16.0]))
    np.testing.assert_allclose(sig, expected, rtol=1e-12)
    _, nis = _read(ds, "/ts/estimator/nis", "Scalars:scalars")
    nis = np.asarray(nis)
    np.testing.assert_allclose(nis[:, 0], 2.0 + np.sin(ct), rtol=1e-12)
    # each sample's 95 % chi-square band is that of its own update dimension
    from scipy.stats import chi2

    dof = np.where(ct.astype(int) % 2, 2.0, 4.0)
    np.testing.assert_allclose(nis[:, 1], chi2.ppf(0.025, dof), rtol=1e-12)
    np.testing.assert_allclose(nis[:, 2], chi2.ppf(0.975, dof), rtol=1e-12)
    assert nis[dof == 2, 2].max() < 7.4 < nis[dof == 4, 2].min()  # 7.38 and 11.14
    # the estimate here is the truth itself: its error series is zero at every sample
    _, err = _read(ds, "/ts/estimator/error", "Scalars:scalars")
    assert np.asarray(err).shape == (len(ct), 3)
    np.testing.assert_allclose(np.asarray(err), 0.0, atol=1e-12)


def test_scene_matches_the_run(recorded):
    r, _, ds = recorded
    t, pos = _read(ds, "/scene/abm", "Points2D:positions")
    assert DURATION * 10 <= len(t) <= DURATION * 10 + 2
    i = np.searchsorted(r.t, t - 1e-9)
    np.testing.assert_allclose(np.asarray(pos)[:, 0], np.c_[r.x[i, 0], -r.x[i, 1]], atol=1e-9)
    _, rope = _read(ds, "/scene/rope", "LineStrips2D:strips")
    np.testing.assert_allclose(rope[7][0][0], [0.0, 0.0])
    np.testing.assert_allclose(rope[7][0][1], pos[7][0])
    t, arrows = _read(ds, "/scene/wind/rope", "Arrows2D:vectors")
    assert DURATION <= len(t) <= DURATION + 2  # 1 Hz
    assert all(len(a) == 6 for a in arrows)
    np.testing.assert_allclose(arrows[3], [[30.0, 0.0]] * 6)  # 10 m/s x 3 m per m/s
    traj = _static(ds, "/scene/trajectory/actual", "LineStrips2D:strips")
    assert len(traj[0]) == len(r.t)


def test_events_log_plant_events_and_mode_changes(recorded):
    r, _, ds = recorded
    modes = list(r.modes)
    changes = 1 + sum(a != b for a, b in itertools.pairwise(modes))
    t, text = _read(ds, "/events", "TextLog:text")
    _, level = _read(ds, "/events", "TextLog:level")
    lines = [v[0] for v in text]
    assert sum(s.startswith("mode: ") for s in lines) == changes
    assert lines[0] == f"mode: {modes[0]}"
    assert [e.kind for e in r.events] == ["negative_force_request"]
    # the fake controller's run overruns the reel-out speed once, from its first sample
    # above 4 m/s to the end of that stretch
    over = np.flatnonzero(r.outputs["v_r"] > r.limits.v_r_max)
    assert over.size and np.all(np.diff(over) == 1)
    stretch = [i for i, s in enumerate(lines) if s.startswith("rope_speed_max: ")]
    assert len(stretch) == 1 and t[stretch[0]] == pytest.approx(r.t[over[0]], abs=1e-6)
    assert len(lines) == changes + 2
    i = next(i for i, s in enumerate(lines) if s.startswith("negative_force_request"))
    assert t[i] == pytest.approx(5.0, abs=1e-6) and level[i] == ["WARN"]
    assert "-10.0 N" in lines[i]
    assert np.all(np.diff(t) >= 0)


def test_spawn_without_display_falls_back_to_saving(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    msgs = io.StringIO()
    target = tmp_path / "fallback.rrd"
    lg = RerunLogger("spawn", fallback_path=target, out=msgs)
    run(BaselineController(), duration_s=1.0, logger=lg)
    assert "no display" in msgs.getvalue() and str(target) in msgs.getvalue()
    assert target.is_file() and target.stat().st_size > 1000


def test_off_logs_nothing(tmp_path):
    assert rerun_logger_from_arg("off") is None
    lg = RerunLogger("off")
    run(BaselineController(), duration_s=0.5, logger=lg)
    assert lg.rec is None and lg.path is None


@pytest.mark.parametrize("bad", ["", "save:", "save:run.txt", "serve:x", "serve:0",
                                 "serve:1:2:3", "show"])
def test_bad_modes_are_rejected(bad):
    with pytest.raises(ValueError, match="rerun mode"):
        parse_rerun_mode(bad)


def test_simulate_cli_saves_a_recording(tmp_path, capsys):
    from magnus_mpc.cli import main

    path = tmp_path / "cli.rrd"
    assert main(["simulate", "--duration", "3", "--json", "--rerun", f"save:{path}"]) == 0
    out, err = capsys.readouterr()
    assert out.count("\n") == 1 and out.startswith("{")  # stdout stays one JSON object
    assert "magnus-mpc view" in err
    with rr.server.Server(datasets={"c": [str(path)]}) as srv:
        t, z = _read(srv.client().get_dataset("c"), "/ts/altitude/z", "Scalars:scalars")
    assert len(z) == 301 and t[-1] == pytest.approx(3.0)


@pytest.mark.parametrize("command", ["simulate", "demo"])
def test_an_interrupted_run_leaves_no_temporary_recording(tmp_path, monkeypatch, command):
    """Ctrl-C during a run being saved left its hidden ``.NAME.rrd.*.tmp`` behind (the
    rename happens only at the end); the CLI now drops it. The run is interrupted from
    inside the closed loop, once the recording is open."""
    import sim.closed_loop
    from magnus_mpc.cli import main

    real = sim.closed_loop.run

    def interrupted(*args, logger=None, **kw):
        class Stop:
            def start(self, meta):
                logger.start(meta)
                assert list(tmp_path.rglob(".*.tmp")), "the recording was not opened"
                raise KeyboardInterrupt

        return real(*args, logger=Stop(), **kw)

    monkeypatch.setattr(sim.closed_loop, "run", interrupted)
    argv = (["simulate", "--controller", "baseline", "--duration", "5", "--rerun",
             f"save:{tmp_path / 'run.rrd'}"] if command == "simulate"
            else ["demo", "--duration", "5", "--out", str(tmp_path / "demo")])
    assert main(argv) == 130
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.rglob("*.rrd"))


def test_a_terminated_run_stops_as_an_interrupted_one(tmp_path, monkeypatch, capsys):
    """SIGTERM (``timeout``, ``kill``) killed the process without the clean stop Ctrl-C
    gets: now it is taken as Ctrl-C is, said as 'terminated', exit code 143, and the
    recording being saved leaves nothing behind."""
    import os
    import signal

    import sim.closed_loop
    from magnus_mpc.cli import main

    real = sim.closed_loop.run

    def killed(*args, logger=None, **kw):
        class Kill:
            def start(self, meta):
                logger.start(meta)
                os.kill(os.getpid(), signal.SIGTERM)

        return real(*args, logger=Kill(), **kw)

    monkeypatch.setattr(sim.closed_loop, "run", killed)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["simulate", "--controller", "baseline", "--duration", "5", "--rerun",
                 f"save:{tmp_path / 'run.rrd'}"]) == 143
    assert capsys.readouterr().err.strip().endswith("magnus-mpc simulate: terminated")
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.rglob("*.rrd"))
    assert signal.getsignal(signal.SIGTERM) is before  # restored after the command


def test_view_rejects_a_missing_file(tmp_path, capsys):
    from magnus_mpc.cli import main

    assert main(["view", str(Path(tmp_path) / "missing.rrd")]) == 2
    assert "is not a file" in capsys.readouterr().err


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_web_serves_the_recording_and_stops_with_the_command(recorded):
    import subprocess
    import sys
    import time
    import urllib.request

    _, path, _ = recorded
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "magnus_mpc", "view", str(path), "--web",
                             "--web-port", str(web), "--grpc-port", str(grpc)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        first = proc.stdout.readline()
        assert f"http://localhost:{web}/?url=" in first and f"{grpc}%2Fproxy" in first
        html, deadline = "", time.monotonic() + 30
        while time.monotonic() < deadline and not html:
            try:
                html = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).read().decode()
            except OSError:
                time.sleep(0.3)
        assert "rerun" in html.lower()
    finally:
        proc.terminate()
        proc.wait(timeout=15)
    time.sleep(0.5)
    with pytest.raises(OSError):  # the viewer went down with the command
        urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2)


def test_live_frames_and_reuse(tmp_path):
    """Live frames (forced on while saving) add rows at the control steps; a second run
    through the same logger writes a fresh recording."""
    path = tmp_path / "live.rrd"
    lg = RerunLogger(f"save:{path}", live=True, live_fps=1e9, out=io.StringIO())
    run(_FakeMpc(), duration_s=1.0, logger=lg)
    r = run(_FakeMpc(), duration_s=2.0, logger=lg)
    with rr.server.Server(datasets={"l": [str(path)]}) as srv:
        ds = srv.client().get_dataset("l")
        t, strips = _read(ds, "/scene/mpc/predicted", "LineStrips2D:strips")
        tz, _ = _read(ds, "/ts/altitude/z", "Scalars:scalars")
    m = len(r.control["t"])
    # a live frame at every control step (the batched frames alone are 21, at 10 Hz; the
    # reader keeps one row per time value)
    assert len(strips) >= m
    assert t[-1] == pytest.approx(r.control["t"][-1], abs=1e-6)
    assert tz.max() == pytest.approx(2.0)  # the second run only


def test_the_real_mpc_s_plan_and_reference_reach_the_recording(tmp_path, capsys):
    """The MPC's ``Command`` carried no plan: the viewer's predicted path and reference
    stayed empty for every real run (only a fake controller filled them)."""
    from magnus_mpc.cli import main

    path = tmp_path / "mpc.rrd"
    assert main(["simulate", "--controller", "mpc", "--duration", "3", "--json",
                 "--rerun", f"save:{path}"]) == 0
    capsys.readouterr()
    with rr.server.Server(datasets={"m": [str(path)]}) as srv:
        ds = srv.client().get_dataset("m")
        t_p, pred = _read(ds, "/scene/mpc/predicted", "LineStrips2D:strips")
        t_r, ref = _read(ds, "/scene/reference", "Points2D:positions")
        t_a, abm = _read(ds, "/scene/abm", "Points2D:positions")
        traj = _static(ds, "/scene/trajectory/reference", "LineStrips2D:strips")
        entities = {c.entity_path for c in ds.schema().component_columns()}
    # each view holds one kind of quantity (kN set-points were drawn with counters)
    assert {"/ts/controller/plan/F_plan",
            "/ts/controller/info/tau_s", "/ts/controller/timing/solve_ms",
            "/ts/controller/status/qp_accepted", "/ts/controller/status/guard_active"
            } <= entities
    assert len(t_p) >= 25 and len(t_r) >= 25  # the scene's 10 Hz over 3 s
    n = len(pred[0][0])
    assert n > 10 and all(len(p[0]) == n for p in pred)  # the whole horizon, every frame
    pos = np.asarray([a[0] for a in abm])
    for t, p in zip(t_p, pred, strict=True):  # the plan starts where the ABM was
        np.testing.assert_allclose(p[0][0], pos[np.argmin(np.abs(t_a - t))], atol=2.0)
    for t, r in zip(t_r, ref, strict=True):  # and the reference it tracks is near (calm)
        assert np.hypot(*(np.asarray(r[0]) - pos[np.argmin(np.abs(t_a - t))])) < 10.0
    assert len(traj[0]) > 10


def test_limit_stretches_become_events_with_their_length_and_worst_excess():
    """A stretch beyond a limit was in no view but the time series: the events now list
    each one (hand-made trace: two stretches above 4 m/s, one below 32 m)."""
    from types import SimpleNamespace

    from magnus_mpc.params import Limits
    from magnus_mpc.viz.rerun_log import _limit_episodes
    from sim.metrics import compute_metrics

    t = np.arange(0.0, 10.0, 0.01)
    v_r = np.where((t >= 2.0) & (t < 2.5), 4.3, 3.0)
    v_r[(t >= 7.0) & (t < 7.1)] = 4.05
    z = np.where(t >= 9.0, 31.0, 100.0)
    x = np.column_stack([t, z, t, t])
    y = {"v_r": v_r, "F_r_abm": np.full_like(t, 40e3), "Omega": np.full_like(t, 3.0),
         "l_r": np.full_like(t, 500.0)}
    u = np.column_stack([np.full_like(t, 30e3), np.full_like(t, 20.0)])
    m = compute_metrics(t, x, u, y, Limits())
    ev = _limit_episodes(SimpleNamespace(metrics=m))
    assert [round(a, 2) for a, _ in ev] == [9.0, 2.0, 7.0]
    # the last stretch runs to the run's end: its 100 samples count 0.01 s each; the
    # stretches add up to the metrics' seconds beyond
    assert ev[0][1] == "altitude_min: 1.00 s, worst 1 m past 32 m"
    assert ev[1][1] == "rope_speed_max: 0.50 s, worst 0.3 m/s past 4 m/s"
    assert ev[2][1].startswith("rope_speed_max: 0.10 s, worst 0.05 m/s")
    v = m.violations["rope_speed_max"]
    assert sum(s[1] for s in v.stretches) == pytest.approx(v.seconds_beyond, abs=1e-12)


def test_a_scenario_run_draws_its_world_s_wind_along_the_rope(tmp_path):
    """The logger got no wind field in a scenario run, so the arrows along the rope stayed
    empty; the closed loop now hands it the world's wind, and the arrows are that wind at
    their points (the same seeded world rebuilt here)."""
    from magnus_mpc.cli.stack import build_stack
    from sim.scenarios import load_scenario

    sc = load_scenario("turbulent-10").with_(duration_s=6.0)
    st = build_stack("baseline", "truth", sc)
    path = tmp_path / "w.rrd"
    lg = RerunLogger(f"save:{path}", recording_id="w", out=io.StringIO())
    r = run(st.controller, scenario=sc, x0=st.x0, seed=4, logger=lg)
    with rr.server.Server(datasets={"w": [str(path)]}) as srv:
        ds = srv.client().get_dataset("w")
        t, arrows = _read(ds, "/scene/wind/rope", "Arrows2D:vectors")
        _, origins = _read(ds, "/scene/wind/rope", "Arrows2D:origins")
    assert len(t) >= 6
    wf = sc.build(4).wind
    for ti, a, o in zip(t, arrows, origins, strict=True):
        pts = np.asarray(o) * [1.0, -1.0]  # scene [x, -z] -> [x, z]
        want = np.array([wf.sample_point(px, pz, ti) for px, pz in pts]) * lg.wind_arrow_scale
        # rerun stores float32 (points and vectors)
        np.testing.assert_allclose(np.asarray(a), want * [1.0, -1.0], rtol=1e-5, atol=1e-4)
    assert r.duration_s == pytest.approx(6.0)


@pytest.mark.parametrize("content", [b"", b"not a recording at all"])
def test_view_rejects_a_file_that_is_not_a_recording(tmp_path, capsys, content):
    from magnus_mpc.cli import main

    path = Path(tmp_path) / "x.rrd"
    path.write_bytes(content)
    assert main(["view", str(path)]) == 2
    err = capsys.readouterr().err
    assert "is not a rerun recording" in err and err.count("\n") == 1


def test_view_s_file_check_accepts_a_real_recording(recorded):
    _, path, _ = recorded
    assert path.read_bytes()[:3] == b"RRF"  # the magic the check reads
