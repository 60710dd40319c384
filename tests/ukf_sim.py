"""A small seeded harness for the UKF tests: model plant, baseline controller, noisy samples.

The samples are generated here (rates, noise, latency, dropouts), independent of the
world's sensor suite, so the tests pin the estimator's behaviour on known statistics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from magnus_mpc.measurements import Measurement
from sim.plant import Plant

#: channel: (period s, noise std per component, latency s)
SPECS = {
    "gnss_pos": (0.1, (0.02, 0.04), 0.05),
    "gnss_vel": (0.1, (0.03, 0.05), 0.05),
    "winch_length": (0.02, (0.002,), 0.0),
    "winch_speed": (0.02, (0.02,), 0.0),
    "anemometer": (0.1, (0.1, 0.1), 0.0),
}


@dataclass
class Trace:
    t: np.ndarray
    x_true: np.ndarray
    w_true: np.ndarray
    x_est: np.ndarray
    w_est: np.ndarray
    P: np.ndarray
    nees: np.ndarray
    est: UnscentedKalmanEstimator
    step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def truth_value(ch: str, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    if ch == "gnss_pos":
        return x[:2]
    if ch == "gnss_vel":
        return x[2:]
    lr = float(np.hypot(x[0], x[1]))
    if ch == "winch_length":
        return np.array([lr])
    if ch == "winch_speed":
        return np.array([(x[0] * x[2] + x[1] * x[3]) / lr])
    return np.array(w, dtype=float)


def run_ukf(duration_s: float = 60.0, seed: int = 0, wind=(10.0, 0.0),
            config: UKFConfig | None = None, dropout: tuple[float, float] | None = None,
            corrupt: dict | None = None, x0=(40.0, 40.0, 0.0, 0.0), init_error=(2.0, -2.0),
            wind0_error=(1.5, 0.5), latency_scale: float = 1.0,
            channels: tuple[str, ...] = tuple(SPECS),
            wind_gm: tuple[float, float] | None = None,
            load_cell: tuple[float, float] | None = None) -> Trace:
    """Fly the baseline (fed the true state) and run the UKF on generated samples.

    ``dropout = (t0, t1)``: no sample at all in that window. ``corrupt``:
    ``{(channel, index): value or f(value)}`` replaces the ``index``-th sample's value.
    ``wind_gm = (tau_s, std_m_s)``: the wind is a Gauss--Markov process around ``wind``
    (both components), exactly the UKF's wind model; otherwise it is constant.
    ``load_cell = (offset_N, std_N)``: a load cell at 50 Hz reads the applied rope force
    plus ``offset_N`` and noise.
    """
    rng = np.random.default_rng(seed)
    plant = Plant()
    ctrl = BaselineController()
    ctrl.reset()
    plant.reset(np.array(x0, float))
    wind_mean = np.asarray(wind, float)
    wind = wind_mean.copy()
    rng_w = np.random.default_rng([seed, 1])
    est = UnscentedKalmanEstimator(config=config)
    x0e = np.array(x0, float) + np.r_[init_error, 0.0, 0.0]
    est.reset(x0e, wind_mean + np.asarray(wind0_error), 0.0)
    n_sub = round(ctrl.dt / plant.dt)
    n = round(duration_s / ctrl.dt)
    next_t = dict.fromkeys(channels, 0.0)
    count = dict.fromkeys(channels, 0)
    pending: list[tuple[float, Measurement]] = []
    corrupt = corrupt or {}
    T, XT, WT, XE, WE, PP, NE = [], [], [], [], [], [], []
    for _ in range(n):
        t = plant.t
        cmd = ctrl.step(t, Estimate(t, plant.x.copy(), wind.copy()))
        u_new = np.array([max(cmd.F_rw, 0.0), cmd.w_cyl])
        for _ in range(n_sub):
            plant.step(u_new, wind)
            if wind_gm is not None:
                a = np.exp(-plant.dt / wind_gm[0])
                wind = wind_mean + a * (wind - wind_mean) + \
                    wind_gm[1] * np.sqrt(1 - a * a) * rng_w.standard_normal(2)
        t = plant.t
        arrived = []
        for ch in channels:
            period, std, lat = SPECS[ch]
            if t + 1e-9 >= next_t[ch]:
                next_t[ch] += period
                if dropout is not None and dropout[0] <= t < dropout[1]:
                    continue
                v = truth_value(ch, plant.x, wind) + rng.standard_normal(len(std)) * std
                key = (ch, count[ch])
                count[ch] += 1
                if key in corrupt:
                    c = corrupt[key]
                    v = np.asarray(c(v) if callable(c) else c, float)
                m = Measurement(ch, t, v)
                pending.append((t + lat * latency_scale, m))
        still = []
        for td, m in pending:
            (arrived if td <= t + 1e-9 else still).append((td, m))
        pending = still
        if load_cell is not None:  # sampled at the step's end, read at once
            arrived.append((t, Measurement("load_cell", t, np.array(
                [u_new[0] + load_cell[0] + load_cell[1] * rng.standard_normal()]))))
        e = est.step(t, u_new, [m for _, m in arrived])
        T.append(t)
        XT.append(plant.x.copy())
        WT.append(wind.copy())
        XE.append(e.x)
        WE.append(e.wind)
        PP.append(e.P)
        NE.append(est.nees(plant.x, wind))
    return Trace(np.array(T), np.array(XT), np.array(WT), np.array(XE), np.array(WE),
                 np.array(PP), np.array(NE), est, np.array(est.step_times_s))
