"""sim.campaign: grid expansion, seeding, executors, resumability, CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magnus_mpc.cli import main
from magnus_mpc.cli.stack import build_stack
from sim.campaign import (
    CampaignSpec,
    execute_run,
    load_results,
    recovery_time,
    run_campaign,
    scenario_for,
    summarize,
)

SMALL = """\
name = "small"
entropy = 424242
controllers = ["baseline"]
estimators = ["truth"]
scenarios = ["turbulent-10"]
seeds = 2
duration_s = 20.0
"""

# columns that depend on the machine, not on the run
_VOLATILE = {"worker", "build_s", "sim_wall_s", "realtime_factor", "controller_step_ms_median",
             "controller_step_ms_p99"}


def _stable(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in _VOLATILE}


def _same(a: dict, b: dict) -> bool:
    for k in _stable(a):
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def test_grid_expansion_and_seeding() -> None:
    spec = CampaignSpec.from_toml("""
entropy = 99
controllers = ["mpc", "baseline"]
scenarios = ["calm", "turbulent-10"]
wind_speeds_m_s = [6.0, 12.0]
turbulence_intensities = [0.05]
seeds = 3
faults = ["none", "rope.snag"]
duration_s = 60.0
""")
    runs = spec.runs()
    assert spec.n_runs == len(runs) == 2 * 2 * 2 * 1 * 3 * 2
    assert len({r.run_id for r in runs}) == len(runs)
    assert [r.run_id for r in runs] == [r.run_id for r in spec.runs()]  # stable
    kids = np.random.SeedSequence(99).spawn(3)
    for r in runs:
        kid = kids[r.seed_index]
        assert r.entropy == 99 and r.spawn_key == kid.spawn_key
        assert r.seed == int(kid.generate_state(1, np.uint64)[0])
    # common random numbers: the controllers of one grid point share the seed
    by_point: dict = {}
    for r in runs:
        by_point.setdefault((r.scenario, r.wind_speed_m_s, r.fault, r.seed_index),
                            set()).add(r.seed)
    assert all(len(s) == 1 for s in by_point.values())
    assert len({r.seed for r in runs}) == 3
    other = CampaignSpec.from_dict({**spec.to_dict(), "entropy": 100})
    assert {r.seed for r in other.runs()}.isdisjoint({r.seed for r in runs})
    assert CampaignSpec.from_dict(spec.to_dict()) == spec


def test_scenario_for_applies_the_grid_coordinates() -> None:
    spec = CampaignSpec(controllers=("baseline",), scenarios=("sensor-faults",),
                        wind_speeds_m_s=(7.5,), turbulence_intensities=(0.2,),
                        faults=("winch.force_cap",), duration_s=120.0, entropy=1)
    (rs,) = spec.runs()
    sc = scenario_for(rs)
    assert sc.wind.profile.speed_m_s == 7.5
    assert sc.wind.turbulence.intensity == 0.2
    assert sc.duration_s == 120.0
    # the scenario's own faults inside 120 s are kept (GNSS dropout at 100-110 s), the
    # later ones dropped, and the grid's fault is added at 40 % of the run
    kinds = [(f.component, f.kind, f.start_s) for f in sc.faults]
    assert ("gnss_pos", "dropout", 100.0) in kinds
    assert all(f.start_s < 120.0 for f in sc.faults)
    assert ("winch", "force_cap", 48.0) in kinds


def test_the_grid_says_what_its_duration_leaves_out_of_a_scenario() -> None:
    """``gusty``'s two gusts come after 10 s: a 10 s grid drops them from its runs and
    ``left_out`` says so (the campaign prints it); a 600 s grid keeps them."""
    short = CampaignSpec(controllers=("baseline",), scenarios=("gusty", "calm"),
                         duration_s=10.0, entropy=1)
    (line,) = short.left_out()
    assert "'gusty'" in line and "2 wind event(s)" in line and "10 s" in line
    (gusty,) = [rs for rs in short.runs() if rs.scenario == "gusty"]
    assert scenario_for(gusty).wind.events == ()
    full = CampaignSpec(controllers=("baseline",), scenarios=("gusty",), duration_s=600.0,
                        entropy=1)
    assert full.left_out() == []
    assert len(scenario_for(full.runs()[0]).wind.events) == 2


@pytest.mark.parametrize("text, words", [
    ("controllers = ['mpc']\nwind_speed = [3.0]\n", ["wind_speed", "unknown"]),
    ("controllers = ['mpc']\nseeds = 0\n", ["seeds", "0"]),
    ("controllers = ['mpc']\nwind_speeds_m_s = [70.0]\n", ["wind_speeds_m_s", "70"]),
    ("controllers = ['mpc']\nfaults = ['meteor']\n", ["meteor"]),
    ("controllers = ['mpc']\nfaults = ['eog50']\nduration_s = 15.0\n", ["eog50", "15"]),
    ("estimators = ['ukf']\n", ["controllers"]),
    ("controllers = []\n", ["controllers"]),
])
def test_bad_grid_is_a_value_error_naming_the_field(text: str, words: list[str]) -> None:
    with pytest.raises(ValueError) as e:
        CampaignSpec.from_toml(text)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_recovery_time_on_the_same_clock_against_a_hand_made_trace() -> None:
    # max_shift_s = 0: the twin's path over no time but the sample's own instant
    t = np.arange(0.0, 100.0, 0.5)
    twin = {"t": t, "l_r": 100.0 + t, "v_r": np.ones_like(t)}
    dev = np.where((t >= 40.0) & (t < 63.0), 10.0 * np.exp(-(t - 40.0) / 5.0), 0.0)
    run = {"t": t, "l_r": twin["l_r"] + dev, "v_r": twin["v_r"]}
    # |dev| > 2 m until 40 + 5 ln 5 = 48.05 s -> first sample inside the band is 48.5 s
    assert recovery_time(run, twin, 45.0, max_shift_s=0.0) == pytest.approx(3.5)
    assert recovery_time(run, twin, 50.0, max_shift_s=0.0) == 0.0
    stuck = {"t": t, "l_r": twin["l_r"] + (t >= 40.0) * 5.0, "v_r": twin["v_r"]}
    assert math.isnan(recovery_time(stuck, twin, 45.0, max_shift_s=0.0))
    short = {k: v[:100] for k, v in run.items()}  # ended early: never recovered
    assert math.isnan(recovery_time(short, twin, 45.0, max_shift_s=0.0))
    # a rope 5 m longer on a path l = 100 + t at 1 m/s is the same path 5 s later: on it
    assert recovery_time(stuck, twin, 45.0) == 0.0


def _cycle(t: np.ndarray) -> dict[str, np.ndarray]:
    """A pumping cycle of 60 s: reel out from 400 m at 4 m/s for 36 s, in at 6 m/s."""
    ph = np.mod(t, 60.0)
    out = ph < 36.0
    return {"t": t, "l_r": np.where(out, 400.0 + 4.0 * ph, 544.0 - 6.0 * (ph - 36.0)),
            "v_r": np.where(out, 4.0, -6.0)}


def test_recovery_time_lets_the_cycle_run_ahead_or_behind_its_twin() -> None:
    t = np.arange(0.0, 200.0, 0.5)
    twin = _cycle(t)
    # from 50 s on the run flies the same cycle 3 s ahead (or 7 s behind) of the twin
    for shift in (3.0, -7.0):
        run = {k: np.where(t < 50.0, twin[k], v) for k, v in _cycle(t + shift).items()}
        run["t"] = t
        assert recovery_time(run, twin, 50.0) == 0.0
        assert math.isnan(recovery_time(run, twin, 50.0, max_shift_s=0.0))  # same clock
        # a shift past the allowed one is not recovered
        assert math.isnan(recovery_time(run, twin, 50.0, max_shift_s=abs(shift) - 1.0))
    # the reel-out 1 m/s slow for good, whatever the timing: never back on the path
    slow = dict(twin, v_r=twin["v_r"] - 1.0 * ((t >= 50.0) & (twin["v_r"] > 0.0)))
    assert math.isnan(recovery_time(slow, twin, 50.0))
    # a speed error decaying from 2 m/s at 50 s: 0.5 m/s at 50 + 5 ln 4 = 56.93 s
    dv = np.where(t >= 50.0, 2.0 * np.exp(-(t - 50.0) / 5.0), 0.0)
    late = dict(twin, v_r=twin["v_r"] + dv)
    assert recovery_time(late, twin, 45.0) == pytest.approx(12.0)  # first inside: 57.0 s
    with pytest.raises(ValueError, match="max_shift_s"):
        recovery_time(late, twin, 45.0, max_shift_s=-1.0)


def _failing_factory(controller: str, estimator: str, scenario: object) -> object:
    raise RuntimeError(f"no stack for {controller}")


def test_a_crashing_stack_is_a_row_not_the_end(tmp_path: Path) -> None:
    spec = CampaignSpec.from_toml(SMALL)
    res = run_campaign(spec, tmp_path, _failing_factory)
    assert len(res.rows) == 2
    assert all(r["status"] == "error" and "RuntimeError: no stack for baseline" in r["error"]
               for r in res.rows)


@pytest.fixture(scope="module")
def small_serial(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    out = tmp_path_factory.mktemp("serial")
    res = run_campaign(CampaignSpec.from_toml(SMALL), out, build_stack)
    assert res.ran == 2 and res.skipped == 0
    return load_results(out)


def test_serial_rows_are_real_runs(small_serial: list[dict]) -> None:
    a, b = small_serial
    for r in small_serial:
        assert r["status"] == "ok" and r["error"] == ""
        assert 1.0 < r["realtime_factor"]
        assert r["min_altitude_m"] > 0.0
    # two turbulence seeds: two different runs
    assert a["max_rope_force_N"] != b["max_rope_force_N"]
    # same spec again: same rows (reproducible), executed in this process
    again = execute_run(CampaignSpec.from_toml(SMALL).runs()[1], build_stack)
    again.pop("_trace")
    assert again["max_rope_force_N"] == b["max_rope_force_N"]
    assert again["rope_force_abm_max_excess"] == b["rope_force_abm_max_excess"]


def test_process_pool_and_dask_give_the_serial_rows(tmp_path: Path,
                                                     small_serial: list[dict]) -> None:
    from dask.distributed import LocalCluster

    spec = CampaignSpec.from_toml(SMALL)
    run_campaign(spec, tmp_path / "pool", build_stack, workers=2)
    pool = load_results(tmp_path / "pool")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        run_campaign(spec, tmp_path / "dask", build_stack,
                     scheduler=cluster.scheduler_address)
    dask = load_results(tmp_path / "dask")
    for rows in (pool, dask):
        assert [r["run_id"] for r in rows] == [r["run_id"] for r in small_serial]
        for x, y in zip(rows, small_serial, strict=True):
            assert _same(x, y), (x, y)
    assert {r["worker"] for r in dask}.isdisjoint({r["worker"] for r in small_serial})
    # finished: a second call runs nothing
    again = run_campaign(spec, tmp_path / "pool", build_stack, workers=2)
    assert again.ran == 0 and again.skipped == 2


def _interrupt_after(cmd: list[str], out: Path, n_rows: int,
                     sig: int) -> tuple[int, list, str]:
    """Start ``cmd``, wait for ``n_rows`` rows in ``out``, send ``sig`` to its group."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, text=True)
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(load_results(out)) >= n_rows:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, load_results(out), proc.stderr.read() if proc.stderr else ""


def test_killed_campaign_resumes_without_loss_or_duplicates(tmp_path: Path) -> None:
    grid = tmp_path / "grid.toml"
    # 30 s runs take ~0.3-1 s each: long enough for the 50 ms poll to land mid-campaign
    n = 12
    grid.write_text(SMALL.replace("seeds = 2", f"seeds = {n}").replace("20.0", "30.0"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "magnus_mpc", "campaign", "--grid", str(grid), "--out",
           str(out), "--workers", "1", "--json", "--no-figures"]
    # a crash: SIGKILL to the whole process group, no clean-up of any kind
    _, first, _ = _interrupt_after(cmd, out, 2, signal.SIGKILL)
    assert 2 <= len(first) <= n - 6, "the campaign was not interrupted mid-way"
    # Ctrl-C: SIGINT to the group -> exit 130, rows so far kept
    rc, second, err = _interrupt_after(cmd, out, len(first) + 2, signal.SIGINT)
    assert rc == 130, (rc, len(first), len(second), err[-500:])
    assert len(first) < len(second) < n
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["skipped"] == len(second) and summary["ran"] == n - len(second)
    final = load_results(out)
    ids = [r["run_id"] for r in final]
    assert len(ids) == len(set(ids)) == n
    assert ids == [r.run_id for r in CampaignSpec.from_toml(grid).runs()]
    by_id = {r["run_id"]: r for r in final}
    for r in [*first, *second]:  # rows written before an interruption survive unchanged
        assert _same(r, by_id[r["run_id"]])
        assert r["worker"] == by_id[r["run_id"]]["worker"]


def test_ctrl_c_stops_the_pool_s_workers_without_finishing_their_runs(tmp_path: Path) -> None:
    grid = tmp_path / "grid.toml"
    grid.write_text(SMALL.replace("seeds = 2", "seeds = 8").replace("20.0", "1200.0"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "magnus_mpc", "campaign", "--grid", str(grid), "--out",
           str(out), "--workers", "2", "--json", "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, text=True)
    try:
        deadline = time.monotonic() + 300.0
        while len(load_results(out)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        rows = load_results(out)
        assert len(rows) >= 2, proc.stderr.read() if proc.poll() is not None else "slow"
        os.kill(proc.pid, signal.SIGINT)  # the campaign alone, not its workers' group
        tic = time.monotonic()
        rc = proc.wait(timeout=120)
        took = time.monotonic() - tic
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert rc == 130
    # the runs in flight were stopped, not flown to their end (nor the next one queued):
    # the campaign ended well within the time one run takes on this machine (~3 s here;
    # 0.3-0.5 s to stop)
    run_s = min(r["sim_wall_s"] + r["build_s"] for r in rows)
    assert took < 0.5 * run_s, (took, run_s)
    by_id = {r["run_id"]: r for r in load_results(out)}
    assert all(_same(r, by_id[r["run_id"]]) for r in rows)  # what was written stays


def test_cli_json_summary_and_rerun(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(SMALL.replace("seeds = 2", "seeds = 1").replace(
        'scenarios = ["turbulent-10"]', 'scenarios = ["turbulent-10"]\n'
        'wind_speeds_m_s = [8.0, 12.0]'))
    out = tmp_path / "o"
    assert main(["campaign", "--grid", str(grid), "--out", str(out), "--workers", "1",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip())
    assert s["finished"] == s["runs"] == 2 and s["errors"] == 0
    assert (out / "power_vs_wind.png").stat().st_size > 10_000
    assert len(s["groups"]) == 2 and {g["wind_speed_m_s"] for g in s["groups"]} == {8.0, 12.0}
    rows = load_results(out)
    assert summarize(rows)[0]["runs"] == 1
    # 20 s hold no whole cycle: the table gives each point's energy over the run's time
    assert main(["campaign", "--grid", str(grid), "--out", str(out)]) == 0
    table = capsys.readouterr().out
    for r in rows:
        line = next(ln for ln in table.splitlines() if f"v={r['wind_speed_m_s']:g} " in ln)
        assert f"P=- kW (no whole cycle; energy/time {r['x_energy_J'] / 20e3:.3g} kW)" in line
    assert main(["campaign", "--grid", str(grid), "--out", str(out), "--rerun",
                 rows[1]["run_id"], "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip())
    assert r["max_rope_force_N"] == rows[1]["max_rope_force_N"]
    assert r["coordinates"]["wind_speed_m_s"] == 12.0
    # another grid in the same folder is refused
    grid.write_text(grid.read_text().replace("[8.0, 12.0]", "[9.0]"))
    assert main(["campaign", "--grid", str(grid), "--out", str(out)]) == 2
    assert "different campaign" in capsys.readouterr().err


def test_reference_binding_sees_the_backed_off_rope_force_limit() -> None:
    from magnus_mpc.cli.campaign import _reference_binding
    from magnus_mpc.control.reference_cache import ReferenceBackoff, tracking_reference
    from magnus_mpc.params import Limits

    cyc = tracking_reference()  # the study's 10 m/s (cached after the first optimization)
    b = _reference_binding(cyc)
    lim, back = Limits(), ReferenceBackoff()
    # at 10 m/s the reference rides its (backed-off) rope-force limit, not the speed ratio
    assert b["ref_F_r_fraction"] == pytest.approx((lim.F_r_max - back.F_r) / lim.F_r_max,
                                                  abs=2e-3)
    assert b["ref_omega_fraction"] < (lim.omega_max - back.omega) / lim.omega_max - 0.05
    assert b["ref_max_spin_rad_s"] > 0.0


def test_every_preset_grid_parses_and_the_200_run_grid_has_the_issues_shape() -> None:
    from magnus_mpc.cli.campaign import PRESETS, preset_path

    sizes = {p: len(list(CampaignSpec.from_toml(preset_path(p)).runs())) for p in PRESETS}
    assert sizes["campaign-200"] == 200
    spec = CampaignSpec.from_toml(preset_path("campaign-200"))
    assert (len(spec.wind_speeds_m_s), len(spec.turbulence_intensities), spec.seeds) == (5, 4, 10)
    assert spec.duration_s == 600.0 and spec.controllers == ("mpc",) and spec.estimators == ("ukf",)


def _housekeeping(worker: object) -> dict:
    """A Dask worker's tick and monitor periods (ms) and whether its profiler runs (0/1)."""
    pcs = worker.periodic_callbacks  # type: ignore[attr-defined]
    return {"tick_ms": float(pcs["tick"].callback_time),
            "monitor_ms": float(pcs["monitor"].callback_time),
            "profiling": int("profile" in pcs and pcs["profile"].is_running())}


def test_dask_workers_are_quieted_during_the_campaign_and_restored_after(
        tmp_path: Path) -> None:
    from dask.distributed import Client, LocalCluster, get_worker

    from sim.dask_workers import QuietWorkers

    def settings(run: object, stack: object) -> dict:  # row extras, read inside the run
        return _housekeeping(get_worker())

    spec = CampaignSpec.from_toml(SMALL.replace("duration_s = 20.0", "duration_s = 2.0"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        worker = next(iter(cluster.workers.values()))
        before = _housekeeping(worker)
        assert before["profiling"] == 1 and before["tick_ms"] < 1000.0
        quiet = run_campaign(spec, tmp_path / "q", build_stack, scheduler=client,
                             row_extras=settings).rows
        plain = run_campaign(spec, tmp_path / "p", build_stack, scheduler=client,
                             row_extras=settings, quiet_dask_workers=False).rows
        after = _housekeeping(worker)
    q = QuietWorkers()
    for r in quiet:
        assert r["status"] == "ok", r["error"]
        assert (r["x_tick_ms"], r["x_monitor_ms"], r["x_profiling"]) == (
            q.tick_ms, q.monitor_ms, 0)
    for r in plain:
        assert (r["x_tick_ms"], r["x_monitor_ms"], r["x_profiling"]) == tuple(before.values())
    assert after == before
    # quieting changes nothing of the runs themselves
    for x, y in zip(quiet, plain, strict=True):
        x = {k: v for k, v in x.items() if not k.startswith("x_")}
        assert _same(x, y), (x, y)


@pytest.mark.parametrize("field,value", [("tick_ms", 0.0), ("monitor_ms", math.inf),
                                         ("tick_ms", "1s")])
def test_quiet_workers_names_a_bad_setting(field: str, value: object) -> None:
    from sim.dask_workers import QuietWorkers

    with pytest.raises(ValueError, match=rf"{field} must be within \[1, 60000\] ms, got"):
        QuietWorkers(**{field: value})


def test_quiet_workers_reach_late_workers_and_overlapping_campaigns() -> None:
    from dask.distributed import Client, LocalCluster

    from sim.dask_workers import QuietWorkers

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        first = next(iter(cluster.workers.values()))
        before = _housekeeping(first)
        a, b = QuietWorkers(), QuietWorkers()
        assert a.name != b.name
        client.register_plugin(a)
        client.register_plugin(b)  # a second campaign on the same cluster
        cluster.scale(2)
        client.wait_for_workers(2, timeout=30)
        workers = list(cluster.workers.values())
        late = next(w for w in workers if w is not first)
        quiet = {"tick_ms": a.tick_ms, "monitor_ms": a.monitor_ms, "profiling": 0}
        for w in workers:  # the late worker too: its profiler never starts
            assert _housekeeping(w) == quiet
        client.unregister_worker_plugin(a.name)  # the first campaign ends
        for w in workers:
            assert _housekeeping(w) == quiet
        client.unregister_worker_plugin(b.name)  # the last one: every worker as it was
        for w in (first, late):
            assert _housekeeping(w) == before


def test_a_second_pass_reuses_the_folder_s_optimal_cycles(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """Speeds already in ``optimal_cycles.json`` are not optimized again (a finished
    power-curve campaign re-run spent 92 s re-optimizing its 9 cycles); a missing one is."""
    import magnus_mpc.cycle as cyc
    from magnus_mpc.cli.campaign import _optimal_cycles

    path = tmp_path / "optimal_cycles.json"
    path.write_text(json.dumps({"8": {"optimal_average_power_W": 123.0}}))
    asked: list[float] = []

    def fake_optimize(problem: object) -> object:
        asked.append(problem.wind.speed_m_s)
        raise RuntimeError("not converged")

    monkeypatch.setattr(cyc, "optimize", fake_optimize)
    out = _optimal_cycles([8.0, 10.0], path)
    assert out == {8.0: {"optimal_average_power_W": 123.0}}
    assert asked == [10.0]


def test_the_optimal_cycles_are_said_and_kept_as_they_are_found(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The power curve's optimal cycles took about 100 s after its runs with nothing said,
    and were written only once all were done: each is now said as it starts and ends, and
    added to ``optimal_cycles.json`` when found, so a pass stopped in the middle keeps
    them."""
    from types import SimpleNamespace

    import magnus_mpc.cycle as cyc
    from magnus_mpc.cli.campaign import _optimal_cycles

    path = tmp_path / "optimal_cycles.json"
    path.write_text(json.dumps({"8": {"optimal_average_power_W": 123.0}}))

    def fake_optimize(problem: object) -> object:
        v = problem.wind.speed_m_s
        if v == 12.0:  # the pass is stopped here: what was found before stays on disk
            assert set(json.loads(path.read_text())) == {"8", "10"}
            raise KeyboardInterrupt
        return SimpleNamespace(average_power_W=1e3 * v)

    monkeypatch.setattr(cyc, "optimize", fake_optimize)
    said: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        _optimal_cycles([8.0, 10.0, 12.0], path, said.append)
    assert said[0] == "optimal cycle at 10 m/s (1/2) ..."
    assert said[1].startswith("optimal cycle at 10 m/s: 10.00 kW, ")
    assert said[2] == "optimal cycle at 12 m/s (2/2) ..."
    assert json.loads(path.read_text()) == {"8": {"optimal_average_power_W": 123.0},
                                            "10": {"optimal_average_power_W": 10e3}}

