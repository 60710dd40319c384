"""Bad input and failed solves: clear errors, statuses the caller can act on."""

from __future__ import annotations

import json
import math

import pytest

import magnus_mpc.cli as cli
from magnus_mpc.cycle import (
    STATUS_ACCEPTED,
    Cycle,
    CycleOptimizationError,
    Formulation,
    Phase,
    RatePenalty,
    SolverOptions,
    formulation,
    optimize,
)
from magnus_mpc.params import Limits
from magnus_mpc.site import WindProfile


def test_unreachable_altitude_is_rejected_before_solving():
    with pytest.raises(ValueError, match="z_min"):
        formulation(4, 3, limits=Limits(z_min=900.0, l_r_max=800.0))
    # a fixed boundary position below z_min (formulations 1-3)
    with pytest.raises(ValueError, match="boundary_position"):
        formulation(3, 1, limits=Limits(z_min=50.0))


def test_bad_numbers_are_rejected():
    with pytest.raises(ValueError, match="spin_limit_rpm"):
        formulation(4, 3, spin_limit_rpm=0.0)
    with pytest.raises(ValueError, match="speed_m_s"):
        WindProfile(speed_m_s=0.0)
    with pytest.raises(ValueError, match="case"):
        formulation(4, 4)
    with pytest.raises(ValueError, match="formulation number"):
        formulation(5, 1)
    with pytest.raises(ValueError, match=r"RatePenalty\.weight"):
        RatePenalty(weight=-1.0)
    with pytest.raises(ValueError, match="units"):
        RatePenalty(units="lbf")
    with pytest.raises(ValueError, match="vz_sign"):
        Phase("A", 2)
    with pytest.raises(ValueError, match="horizon_s"):
        Formulation("x", (Phase("A", 1, 1.0, 10.0),), objective="energy", horizon_s=300.0)
    with pytest.raises(ValueError, match="n_starts"):
        optimize(formulation(4, 3), n_starts=0)
    with pytest.raises(ValueError, match="homotopy"):
        optimize(formulation(4, 3), homotopy=(1.0, 0.5))


def test_iteration_cap_raises_with_status_and_iterate():
    with pytest.raises(CycleOptimizationError) as exc:
        optimize(formulation(4, 3), n_starts=1, options=SolverOptions(max_iter=5))
    err = exc.value
    assert err.status == "Maximum_Iterations_Exceeded"
    assert err.status not in STATUS_ACCEPTED
    assert isinstance(err.best_iterate, Cycle)
    assert not err.best_iterate.accepted
    cyc = optimize(formulation(4, 3), n_starts=1, options=SolverOptions(max_iter=5),
                   best_effort=True)
    assert not cyc.accepted and cyc.solver["status"] == "Maximum_Iterations_Exceeded"


def test_penalty_homotopy_stages():
    cyc = optimize(formulation(4, 3, intervals_per_phase=30), n_starts=1, homotopy=(10.0, 1.0))
    assert cyc.accepted
    assert cyc.solver["starts"][0]["stages"] == ["Solve_Succeeded", "Solve_Succeeded"]
    assert cyc.solver["homotopy"] == [10.0, 1.0]
    assert cyc.average_power_W > 89.12e3


def test_infeasible_limits_give_rejected_status():
    """Limits no cycle can meet that are not checked before the solve: a 100 N rope strength
    cannot hold the ABM's net buoyancy (about 860 N) on any periodic orbit."""
    lim = Limits(v_r_min=-0.01, v_r_max=0.01, F_r_max=100.0)
    with pytest.raises(CycleOptimizationError) as exc:
        optimize(formulation(4, 3, limits=lim), n_starts=1,
                 options=SolverOptions(max_iter=100))
    assert exc.value.status not in STATUS_ACCEPTED


def _cli(monkeypatch, capsys, *argv):
    monkeypatch.setattr(cli, "COMMANDS", ("optimize",))
    code = cli.main(["optimize", *argv])
    return code, capsys.readouterr()


def test_cli_json(monkeypatch, capsys, tmp_path):
    code, out = _cli(monkeypatch, capsys, "--formulation", "4", "--case", "3", "--n-starts",
                     "1", "--intervals", "30", "--json", "--out", str(tmp_path / "c.npz"))
    assert code == 0
    data = json.loads(out.out.strip().splitlines()[-1])
    for k in ("average_power_W", "net_objective_W", "energy_J", "cycle_time_s", "status",
              "solve_time_s", "iterations", "closure_error", "replayed_average_power_W"):
        assert k in data
    assert data["status"] == "Solve_Succeeded"
    assert math.isclose(data["replayed_average_power_W"], data["average_power_W"], rel_tol=0.01)
    assert "start 1/1" in out.err  # progress on stderr
    assert (tmp_path / "c.npz").exists()


def test_cli_bad_input_exit_2(monkeypatch, capsys):
    code, out = _cli(monkeypatch, capsys, "--spin-limit-rpm", "0")
    assert code == 2 and "spin-limit-rpm" in out.err
    code, out = _cli(monkeypatch, capsys, "--wind-speed", "-3")
    assert code == 2 and "wind-speed" in out.err


def test_cli_sweep_json(monkeypatch, capsys):
    code, out = _cli(monkeypatch, capsys, "--sweep", "spin-limit", "--sweep-rpm", "150,300",
                     "--n-starts", "1", "--intervals", "30", "--json")
    assert code == 0
    data = json.loads(out.out.strip().splitlines()[-1])
    assert [r["spin_limit_rpm"] for r in data["rows"]] == [150.0, 300.0]
    assert data["net_objective_non_decreasing"] is True
    # 300 rpm is above the ~280 rpm the unlimited cycle spins at: saturated there
    assert data["saturation_rpm"] == 300.0
    code, out = _cli(monkeypatch, capsys, "--sweep", "spin-limit", "--sweep-rpm", "200,100")
    assert code == 2 and "ascending" in out.err


def test_ctrl_c_during_an_ipopt_solve_stops_the_optimization(tmp_path):
    """CasADi swallowed a Ctrl-C inside IPOPT: the solve went on, and so did every start
    after it; a flag checked after the solve still waited for it to end. SIGINT sent
    0.5 s into a solve of seconds (formulation 1-1's first start: 104 iterations in 3.1 s
    on the development machine) now stops IPOPT at its next iteration, and the command
    exits with code 130 within a second."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = dict(os.environ, MAGNUS_MPC_CACHE=str(tmp_path))
    # SIGINT at its default in the child: a shell's background job (e.g. a CI script run
    # with `&`) starts with SIGINT ignored, which the child would inherit and keep
    proc = subprocess.Popen([sys.executable, "-m", "magnus_mpc", "optimize", "--formulation",
                             "1", "--case", "1", "--n-starts", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "start 1/1" in line and "homotopy stage" in line:
            time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            break
    t0 = time.perf_counter()
    rest = proc.stderr.read()
    rc = proc.wait(timeout=120)
    waited = time.perf_counter() - t0
    assert rc == 130, (rc, lines, rest)
    assert "Solve_Succeeded" not in rest and "interrupted" in rest
    assert waited < 1.0, waited
