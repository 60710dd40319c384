"""UKF step time with a typical measurement mix, and batched vs per-point propagation.

Run: ``.venv/bin/python benchmarks/bench_ukf.py [--duration 120]``. Last line: one JSON
object.

A model-plant flight (baseline controller, constant 10 m/s wind) is recorded
first; the samples follow the world's default sensor mix (GNSS position and
velocity 10 Hz with 50 ms latency, winch length and speed 50 Hz, load cell 50 Hz,
tachometer 20 Hz with 50 ms latency, anemometer 10 Hz). Then only the
estimator's ``step`` is timed, at the 50 Hz control rate: wall clock, and the
thread's CPU time (which leaves out the waits a loaded shared machine adds to the
tail). The same run times the
prediction of all sigma points by the compiled batched call against filterpy's
own per-point loop (``UnscentedKalmanFilter.compute_process_sigmas`` calling
the single-point RK4, compiled too), and checks they give the same prior.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from filterpy.kalman import UnscentedKalmanFilter

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.estimation.ukf import UnscentedKalmanEstimator
from magnus_mpc.integrators import rk4_function
from magnus_mpc.measurements import Measurement
from magnus_mpc.packed import PackedFunction
from sim.plant import Plant

#: channel: (period s, noise std, latency s)
MIX = {
    "gnss_pos": (0.1, (0.02, 0.04), 0.05),
    "gnss_vel": (0.1, (0.03, 0.05), 0.05),
    "winch_length": (0.02, (0.002,), 0.0),
    "winch_speed": (0.02, (0.02,), 0.0),
    "load_cell": (0.02, (50.0,), 0.0),
    "tachometer": (0.05, (0.05,), 0.05),
    "anemometer": (0.1, (0.1, 0.1), 0.0),
}


def record(duration_s: float, seed: int = 0) -> tuple[list, np.ndarray, np.ndarray]:
    """Times, inputs, true states and the per-step arrivals of a model-plant flight."""
    rng = np.random.default_rng(seed)
    plant, ctrl = Plant(), BaselineController()
    ctrl.reset()
    plant.reset(np.array([40.0, 40.0, 0.0, 0.0]))
    wind = np.array([10.0, 0.0])
    next_t = dict.fromkeys(MIX, 0.0)
    pending: list[tuple[float, Measurement]] = []
    steps, xs = [], []
    for _ in range(round(duration_s / ctrl.dt)):
        cmd = ctrl.step(plant.t, Estimate(plant.t, plant.x.copy(), wind))
        u = np.array([max(cmd.F_rw, 0.0), cmd.w_cyl])
        for _ in range(round(ctrl.dt / plant.dt)):
            plant.step(u, wind)
        t, x = plant.t, plant.x
        lr = float(np.hypot(x[0], x[1]))
        truth = {"gnss_pos": x[:2], "gnss_vel": x[2:], "winch_length": [lr],
                 "winch_speed": [(x[0] * x[2] + x[1] * x[3]) / lr], "load_cell": [u[0]],
                 "tachometer": [u[1]], "anemometer": wind}
        for ch, (period, std, lat) in MIX.items():
            if t + 1e-9 >= next_t[ch]:
                next_t[ch] += period
                v = np.asarray(truth[ch], float) + rng.standard_normal(len(std)) * std
                pending.append((t + lat, Measurement(ch, t, v)))
        now = [m for td, m in pending if td <= t + 1e-9]
        pending = [(td, m) for td, m in pending if td > t + 1e-9]
        steps.append((t, u, now))
        xs.append(x.copy())
    return steps, np.array(xs), wind


def time_steps(steps: list, x_true: np.ndarray, wind: np.ndarray) -> dict:
    est = UnscentedKalmanEstimator()
    est.reset(np.array([40.0, 40.0, 0.0, 0.0]), wind)
    dts = np.empty(len(steps))
    cpu = np.empty(len(steps))
    err = np.empty((len(steps), 4))
    for k, (t, u, ms) in enumerate(steps):
        tic, tic_cpu = time.perf_counter(), time.thread_time()
        e = est.step(t, u, ms)
        dts[k] = time.perf_counter() - tic
        cpu[k] = time.thread_time() - tic_cpu
        err[k] = e.x - x_true[k]
    n_meas = np.array([len(ms) for _, _, ms in steps])
    has_update = np.array([any(m.sensor in est.config.enabled_updates() for m in ms)
                           for _, _, ms in steps])
    k = slice(len(steps) // 6, None)
    return {
        "ukf_step_ms": {"median": float(np.median(dts) * 1e3),
                        "p99": float(np.percentile(dts, 99) * 1e3),
                        "max": float(dts.max() * 1e3)},
        # CPU time of the calling thread: without the waits of a shared, loaded machine
        "ukf_step_cpu_ms": {"median": float(np.median(cpu) * 1e3),
                            "p99": float(np.percentile(cpu, 99) * 1e3)},
        # steps with inputs only (load cell, tachometer): predict, no update
        "ukf_step_ms_predict_only": float(np.median(dts[~has_update]) * 1e3),
        "ukf_step_ms_gnss_step": float(np.median(dts[[any(m.sensor == "gnss_pos" for m in ms)
                                                      for _, _, ms in steps]]) * 1e3),
        "measurements_per_step": float(n_meas.mean()),
        "position_rmse_m": float(np.sqrt(np.mean(err[k, :2] ** 2))),
        "rejected": int(est.estimate().rejected),
    }


def compare_propagation(n_rep: int = 2000) -> dict:
    """Prior of all sigma points: compiled batched call vs filterpy's per-point loop."""
    est = UnscentedKalmanEstimator()
    x0 = np.array([87.0, 101.0, 2.6, 3.0, 10.0, 0.0])
    est.reset(x0[:4], x0[4:])
    P = np.diag([0.01, 0.01, 0.01, 0.01, 0.04, 0.04])
    u, dt = np.array([24000.0, 20.5]), 0.02
    one = PackedFunction(rk4_function(est.model.dynamics(smooth=True), "ukf_rk4_one"))
    p, c = est._p, est.config
    a = np.exp(-dt / c.wind_tau_s)

    def fx_point(s: np.ndarray, dt: float) -> np.ndarray:
        return np.concatenate([one(s[:4], u, s[4:], p, dt), est.w_mean + a * (s[4:] - est.w_mean)])

    plain = UnscentedKalmanFilter(6, 1, dt, hx=lambda s: s[:1], fx=fx_point, points=est.points)
    res = {}
    for name, f in (("batched", est.ukf), ("per_point", plain)):
        f.x, f.P, f.Q = x0.copy(), P.copy(), np.eye(6) * 1e-6
        f.predict(dt=dt, **({"u": u} if name == "batched" else {}))
        res[name + "_x"] = f.x.copy()
        ts = np.empty(n_rep)
        for i in range(n_rep):
            f.x, f.P = x0.copy(), P.copy()
            tic = time.perf_counter()
            f.compute_process_sigmas(dt, **({"u": u} if name == "batched" else {}))
            ts[i] = time.perf_counter() - tic
        res[name] = float(np.median(ts) * 1e6)
    return {
        "propagate_sigmas_us": {"batched_compiled": res["batched"],
                                "filterpy_per_point_loop": res["per_point"]},
        "propagation_speedup": res["per_point"] / res["batched"],
        "prior_max_abs_diff": float(np.max(np.abs(res["batched_x"] - res["per_point_x"]))),
        "n_sigma": int(est.n_sigma),
    }


def main(duration_s: float = 120.0) -> dict:
    steps, x_true, wind = record(duration_s)
    best = None
    for _ in range(3):
        r = time_steps(steps, x_true, wind)
        if best is None or r["ukf_step_ms"]["median"] < best["ukf_step_ms"]["median"]:
            best = r
    return {"steps": len(steps), "control_rate_hz": 50.0, **best, **compare_propagation()}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0,
                    help="simulated s of the recorded flight (default 120)")
    a = ap.parse_args()
    if not 0 < a.duration <= 3600:
        ap.error(f"--duration = {a.duration!r} s must be in (0, 3600]")
    print(json.dumps(main(a.duration)))
