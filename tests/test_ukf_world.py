"""The UKF in the world's closed loop: full plant, turbulent wind, the world's sensors.

The baseline controller flies on the UKF's estimate (not the truth).
"""

import numpy as np
import pytest
from scipy.stats import chi2

from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from sim.closed_loop import run
from sim.scenarios import get_scenario


def _fly(name, duration_s, seed=None, config=None):
    sc = get_scenario(name)
    est = UnscentedKalmanEstimator(config=config, profile=sc.wind.profile)
    r = run(BaselineController(), scenario=sc, estimator=est, duration_s=duration_s, seed=seed)
    idx = np.searchsorted(r.t, r.control["t"] - 1e-9)
    return r, est, r.x[idx], r.wind[idx]


@pytest.fixture(scope="module")
def turbulent():
    return _fly("turbulent-10", 200.0)  # a full pumping cycle, turnarounds included


def test_turbulent_estimation_error_is_small(turbulent):
    r, _, x_true, w_true = turbulent
    k = r.control["t"] > 10.0
    e = r.control["x_est"][k] - x_true[k]
    ew = r.control["wind_est"][k] - w_true[k]
    assert np.sqrt(np.mean(e[:, :2] ** 2)) < 0.10          # m
    assert np.sqrt(np.mean(e[:, 2:] ** 2)) < 0.25          # m/s
    # the wind at the ABM varies by about 1 m/s (std); the estimate follows it
    assert np.mean(np.std(w_true[k], axis=0)) > 0.5
    assert np.sqrt(np.mean(ew**2)) < 0.35                  # m/s
    assert not r.terminated_early


def test_turbulent_nis_mostly_in_band_and_gate_rarely_fires(turbulent):
    _, est, _, _ = turbulent
    J = np.array(est.joint_nis)
    J = J[J[:, 0] > 10.0]
    inb = (J[:, 1] > chi2.ppf(0.025, J[:, 2])) & (J[:, 1] < chi2.ppf(0.975, J[:, 2]))
    assert np.mean(inb) >= 0.85
    c = est.counts
    assert c["gnss_pos"]["rejected"] < 0.05 * c["gnss_pos"]["accepted"]
    assert c["load_cell"]["accepted"] > 2000               # the measured force drives it
    # resets are rare (they come at turnarounds, where the model is furthest off)
    assert sum(v["reset"] for v in c.values()) <= 5


def test_measured_actuator_outputs_beat_the_command(turbulent):
    # the winch drive and the spin drive lag their commands in the full plant: the load
    # cell and the tachometer tell the filter what actually acted on the ABM
    def wind_rmse(run_):
        r, _, _, w_true = run_
        k = r.control["t"] > 10.0
        return np.sqrt(np.mean((r.control["wind_est"][k] - w_true[k]) ** 2))

    commanded = _fly("turbulent-10", 200.0, config=UKFConfig(input_source="commanded"))
    assert wind_rmse(turbulent) < 0.8 * wind_rmse(commanded)


class _Recording(UnscentedKalmanEstimator):
    """Keeps every returned covariance (the closed loop records only the means)."""

    def step(self, t, u, measurements):
        e = super().step(t, u, measurements)
        self.P_log.append(e.P)
        return e


def test_gnss_dropout_in_the_sensor_fault_scenario():
    # GNSS position and velocity drop out from 100 s to 110 s
    sc = get_scenario("sensor-faults")
    est = _Recording(profile=sc.wind.profile)
    est.P_log = []
    r = run(BaselineController(), scenario=sc, estimator=est, duration_s=125.0)
    t = r.control["t"]
    x_true = r.x[np.searchsorted(r.t, t - 1e-9)]
    err = np.linalg.norm(r.control["x_est"][:, :2] - x_true[:, :2], axis=1)
    sig = np.sqrt(np.array([P[0, 0] + P[1, 1] for P in est.P_log]))
    gnss = [h for h in est.history if h.channel == "gnss_pos"]
    assert not [h for h in gnss if 100.1 < h.t_sample < 109.9]
    before = (t > 90.0) & (t < 100.0)
    during = (t > 100.5) & (t < 110.0)
    # the filter dead-reckons on the winch speed, the measured force and the model: its
    # covariance grows and so does the error (bounded: the tether holds the ABM) ...
    assert np.max(sig[during]) > 20.0 * np.median(sig[before])
    assert 0.5 < np.max(err[during]) < 10.0
    # ... and both come back once GNSS returns
    after = t > 112.0
    assert np.max(err[after]) < 0.3           # vs metres during the outage
    assert np.max(sig[after]) < 3.0 * np.median(sig[before])
    assert not r.terminated_early


def test_at_a_very_turbulent_site_the_stack_s_ukf_follows_the_abm_s_wind():
    """The 200-run campaign's 16 m/s, intensity 0.20, seed 0 run (MPC + UKF), its first
    200 s. ``build_stack`` scales the ground anemometer's noise, as a reading of the ABM's
    wind, with the site's sigma_u (3.2 m/s here): the UKF's wind error stays well under
    that of the best constant guess (the realized wind's own mean), and well under the
    error with the anemometer at its turbulent-10 noise (1.2 m/s): trusting the ground
    reading that much, the filter's wind was worse than that guess and its gate reset it 89
    times (measured: wind RMSE 1.19 m/s and 3 resets with the scaling, 3.59 m/s and 89
    without; the constant guess 3.24 m/s)."""
    import dataclasses
    import functools

    from magnus_mpc.cli.campaign import preset_path
    from magnus_mpc.cli.stack import build_stack
    from sim.campaign import CampaignSpec, execute_run

    spec = CampaignSpec.from_toml(preset_path("campaign-200"))
    rs = next(r for r in spec.runs() if r.wind_speed_m_s == 16.0
              and r.turbulence_intensity == 0.2 and r.seed_index == 0)
    rs = dataclasses.replace(rs, duration_s=200.0)

    def wind_error(factory):
        row, r = execute_run(rs, factory, return_run=True)
        assert row["status"] == "ok", row["error"]
        k = np.minimum(np.searchsorted(r.t, r.control["t"]), len(r.t) - 1)
        w = np.asarray(r.wind)[k]
        e = np.asarray(r.control["wind_est"]) - w
        rms = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        const = float(np.sqrt(np.mean(np.sum((w - w.mean(axis=0)) ** 2, axis=1))))
        return rms, const, row["estimator_resets"]

    rms, const, resets = wind_error(build_stack)
    rms_1, _, resets_1 = wind_error(functools.partial(
        build_stack, ukf_config=UKFConfig(wind_std_m_s=0.2 * 16.0)))
    assert const > 2.5  # m/s: the realized gusts are as strong as the site's figure says
    assert rms < 0.5 * const
    assert rms < 0.5 * rms_1
    assert resets < 0.2 * resets_1
