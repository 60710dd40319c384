"""The UKF on the model plant (constant wind, baseline controller, generated samples)."""

import numpy as np
import pytest
from scipy.stats import chi2
from ukf_sim import run_ukf

from magnus_mpc.estimation.ukf import UKFConfig

#: The model plant has no process noise, a rigid rope, and the samples' noise is known:
#: a matched tuning, with the winch channels on.
MATCHED = dict(accel_psd_m2_s3=1e-3, wind_std_m_s=0.05, wind_tau_s=20.0,
               gnss_pos_std_x_m=0.02, gnss_pos_std_z_m=0.04, use_winch_length=True,
               use_winch_speed=True,
               winch_length_std_m=0.002, winch_speed_std_m_s=0.02, anemometer_std_m_s=0.1,
               latency_model="rk4", rejection_inflation=1.0)


def _in_band(values, dofs, p=0.95):
    lo = chi2.ppf((1 - p) / 2, dofs)
    hi = chi2.ppf((1 + p) / 2, dofs)
    return np.mean((values > lo) & (values < hi))


@pytest.fixture(scope="module")
def nominal():
    return run_ukf(60.0, seed=1, config=UKFConfig(**MATCHED))


def test_converges_from_a_wrong_start(nominal):
    tr = nominal
    # start 2.8 m and 1.6 m/s (wind) off
    assert np.linalg.norm(tr.x_est[0, :2] - tr.x_true[0, :2]) > 1.0
    k = tr.t > 10.0
    e = tr.x_est[k] - tr.x_true[k]
    assert np.sqrt(np.mean(e[:, :2] ** 2)) < 0.02      # GNSS noise is 0.02-0.04 m
    assert np.sqrt(np.mean(e[:, 2:] ** 2)) < 0.03      # GNSS velocity noise 0.03-0.05 m/s
    ew = tr.w_est[k] - tr.w_true[k]
    assert np.sqrt(np.mean(ew**2)) < 0.05              # wind, m/s (started 1.6 m/s off)
    assert np.max(np.abs(ew)) < 0.25


def test_nis_in_band_and_nees_not_overconfident_in_constant_wind(nominal):
    tr = nominal
    k = tr.t > 10.0
    J = np.array(tr.est.joint_nis)
    kk = J[:, 0] > 10.0
    assert kk.sum() > 2000                              # a multirate stream of updates
    assert _in_band(J[kk, 1], J[kk, 2]) >= 0.90
    # the average NIS per degree of freedom is near one (consistent, not just in band)
    assert np.mean(J[kk, 1] / J[kk, 2]) == pytest.approx(1.0, abs=0.15)
    # the plant has no process noise, so the filter's (nonzero) process noise makes it
    # conservative: NEES sits below its 97.5 % quantile, rarely above it
    assert np.mean(tr.nees[k] < chi2.ppf(0.975, 6)) >= 0.95
    assert 1.0 < np.mean(tr.nees[k]) < 6.0


def test_nees_and_nis_inside_chi_square_bands_when_the_wind_matches_the_model():
    # the wind is the filter's own Gauss--Markov process: now NEES must be chi-square(6)
    cfg = UKFConfig(**{**MATCHED, "accel_psd_m2_s3": 1e-4, "wind_tau_s": 10.0,
                       "wind_std_m_s": 0.3, "mean_wind_tau_s": 1e6})
    tr = run_ukf(60.0, seed=1, config=cfg, wind_gm=(10.0, 0.3))
    k = tr.t > 10.0
    assert _in_band(tr.nees[k], 6) >= 0.90
    assert np.mean(tr.nees[k]) == pytest.approx(6.0, rel=0.2)
    J = np.array(tr.est.joint_nis)
    kk = J[:, 0] > 10.0
    assert _in_band(J[kk, 1], J[kk, 2]) >= 0.90
    ew = tr.w_est[k] - tr.w_true[k]
    assert np.sqrt(np.mean(ew**2)) < 0.1                # the wind varies by 0.3 m/s


def test_dropout_grows_the_covariance_then_recovers():
    tr = run_ukf(40.0, seed=4, config=UKFConfig(**MATCHED), dropout=(20.0, 25.0))
    tr_pos = tr.P[:, 0, 0] + tr.P[:, 1, 1]
    before = tr_pos[np.searchsorted(tr.t, 19.98)]
    during = tr_pos[np.searchsorted(tr.t, 24.98)]
    after = tr_pos[np.searchsorted(tr.t, 30.0)]
    assert during > 20.0 * before
    assert after < 2.0 * before
    k = tr.t > 30.0
    assert np.sqrt(np.mean((tr.x_est[k, :2] - tr.x_true[k, :2]) ** 2)) < 0.03
    # no update during the dropout, none rejected after it
    hist = tr.est.history
    assert not [h for h in hist if 20.0 + 0.1 <= h.t < 25.0 - 1e-9]
    assert all(h.status == "accepted" for h in hist if 25.0 <= h.t < 27.0)


def test_nan_is_counted_and_an_outlier_is_gated():
    corrupt = {("gnss_pos", 100): [np.nan, 50.0],
               ("gnss_pos", 200): lambda v: v + np.array([30.0, 0.0]),
               ("winch_speed", 700): [np.inf]}
    tr = run_ukf(30.0, seed=5, config=UKFConfig(**MATCHED), corrupt=corrupt)
    c = tr.est.counts
    assert c["gnss_pos"]["nonfinite"] == 1
    assert c["winch_speed"]["nonfinite"] == 1
    bad = [h for h in tr.est.history if h.channel == "gnss_pos" and abs(h.t_sample - 20.0) < 0.01]
    assert [h.status for h in bad] == ["rejected"]
    assert bad[0].nis > 1e4
    assert np.all(np.isfinite(tr.x_est)) and np.all(np.isfinite(tr.P))
    k = tr.t > 10.0
    assert np.max(np.abs(tr.x_est[k, :2] - tr.x_true[k, :2])) < 0.1
    e = tr.est.estimate()
    assert e.rejected >= 1 and e.extra["nonfinite"] == 2.0


@pytest.mark.parametrize("reset_after,inflation", [(5, 1.0), (100000, 1.0), (100000, 2.0)])
def test_repeated_rejections_reset_the_filter(reset_after, inflation):
    # a start 40 m off with a confident covariance: every GNSS sample is rejected
    cfg = UKFConfig(**{**MATCHED, "rejection_inflation": inflation}, init_pos_std_m=0.5,
                    reset_after_rejections=reset_after)
    tr = run_ukf(15.0, seed=6, config=cfg, init_error=(40.0, -20.0))
    err_end = np.linalg.norm(tr.x_est[-1, :2] - tr.x_true[-1, :2])
    resets = tr.est.estimate().extra["resets"]
    if reset_after == 5:
        assert resets >= 1
        assert err_end < 0.1
    elif inflation == 1.0:  # without the reset rule the filter never recovers
        assert resets == 0
        assert err_end > 5.0
    else:  # inflating the covariance at each rejection opens the gate by itself
        assert resets == 0
        assert err_end < 0.1


def test_latency_compensation_removes_the_lag_error():
    rmse = {}
    for comp in ("rk4", "kinematic", "none"):
        cfg = UKFConfig(**{**MATCHED, "latency_model": comp})
        tr = run_ukf(30.0, seed=2, config=cfg, latency_scale=4.0,  # 0.2 s GNSS latency
                     channels=("gnss_pos", "gnss_vel", "anemometer"))
        k = tr.t > 10.0
        rmse[comp] = np.sqrt(np.mean((tr.x_est[k, :2] - tr.x_true[k, :2]) ** 2))
    assert rmse["rk4"] < 0.05
    assert rmse["rk4"] < 0.2 * rmse["none"]
    # moving the position back along the velocity gets most of the way
    assert rmse["kinematic"] < 0.3 * rmse["none"]


def test_same_seed_same_result():
    a = run_ukf(8.0, seed=11)  # default tuning
    b = run_ukf(8.0, seed=11)
    c = run_ukf(8.0, seed=12)
    np.testing.assert_array_equal(a.x_est, b.x_est)
    np.testing.assert_array_equal(a.P, b.P)
    assert not np.array_equal(a.x_est, c.x_est)


def test_a_frozen_sensor_is_detected_and_not_used():
    frozen = np.array([12.0, 1.0])  # 2 m/s off, and repeated bit for bit
    corrupt = {("anemometer", i): frozen for i in range(100, 131)}
    tr = run_ukf(20.0, seed=7, config=UKFConfig(**MATCHED), corrupt=corrupt)
    c = tr.est.counts["anemometer"]
    assert c["stuck"] == 31 - 2            # the third identical sample on
    assert tr.est.estimate().extra["stuck"] == 29.0
    k = tr.t > 10.0
    assert np.sqrt(np.mean((tr.w_est[k] - tr.w_true[k]) ** 2)) < 0.1


def test_a_load_cell_reading_high_is_caught_and_its_offset_taken_off():
    """A load cell 2 kN high, read as the pull on the ABM, biases the wind estimate; the
    offset check (``UKFConfig.load_cell_offset_N``) sees the reading's lasting excess over
    the command and takes it off, so the estimate comes back to the unbiased filter's."""
    kw = dict(duration_s=60.0, seed=3, wind_gm=(2.0, 0.5))
    clean = run_ukf(load_cell=(0.0, 50.0), **kw)
    high = run_ukf(load_cell=(2000.0, 50.0), **kw)
    off = run_ukf(load_cell=(2000.0, 50.0), config=UKFConfig(load_cell_offset_N=0.0), **kw)
    low = run_ukf(load_cell=(-5000.0, 50.0), **kw)  # reads low: left to the winch watch
    # with the drum's speed outside the range where it learns (here: all of it) it holds
    frozen = run_ukf(load_cell=(2000.0, 50.0), config=UKFConfig(
        load_cell_check_v_min_m_s=0.0, load_cell_check_v_max_m_s=0.0), **kw)
    last = clean.t >= 30.0
    err = {k: np.abs(tr.w_est[last] - clean.w_est[last]).mean()
           for k, tr in (("high", high), ("off", off))}
    assert err["off"] > 0.15, err  # the uncorrected offset is a wind error (0.27 m/s)
    assert err["high"] < 0.1 * err["off"], err
    assert clean.est.load_cell_offset_steps == 0 and low.est.load_cell_offset_steps == 0
    assert frozen.est.load_cell_offset_steps == 0
    assert high.est.load_cell_offset_steps > 0.8 * len(high.t)
    # against the truth the corrected filter is as good as the clean one
    rmse = {k: float(np.sqrt(((tr.w_est[last] - tr.w_true[last]) ** 2).mean()))
            for k, tr in (("clean", clean), ("high", high))}
    assert rmse["high"] < 1.2 * rmse["clean"], rmse


@pytest.mark.parametrize("plant_added_mass", [False, True])
def test_the_ukf_estimates_best_with_the_plant_s_inertia(plant_added_mass):
    """``UKFConfig.added_mass``: on the bare model as the plant, with or without the
    cylinder's added mass, in turbulent-10's wind (baseline controller, 120 s), the UKF
    whose process model has the plant's inertia estimates the velocity and the wind better
    than the one that does not (measured: velocity RMSE 0.27 against 0.80 m/s on the bare
    model, 0.22 against 0.26 m/s with the added mass; wind 0.25 / 0.65 and 0.26 / 0.31 m/s)."""
    import dataclasses

    from magnus_mpc.cli.stack import build_stack
    from sim.closed_loop import run
    from sim.scenarios import get_scenario
    from sim.truth import TruthConfig

    sc = get_scenario("turbulent-10")
    sc = dataclasses.replace(sc, plant=dataclasses.replace(
        TruthConfig.model_only(sc.plant.plant), added_mass=plant_added_mass))
    rmse = {}
    for am in (False, True):
        st = build_stack("baseline", "ukf", sc, ukf_config=UKFConfig(added_mass=am))
        r = run(st.controller, scenario=sc.build(0), estimator=st.estimator, x0=st.x0,
                duration_s=120.0)
        k = np.searchsorted(r.t, r.control["t"]).clip(0, len(r.t) - 1)
        ev = r.control["x_est"][:, 2:] - r.x[k, 2:]
        ew = r.control["wind_est"] - r.wind[k]
        rmse[am] = (np.sqrt(np.mean(np.sum(ev**2, axis=1))),
                    np.sqrt(np.mean(np.sum(ew**2, axis=1))))
    good, bad = rmse[plant_added_mass], rmse[not plant_added_mass]
    assert good[0] < 0.9 * bad[0] and good[1] < 0.9 * bad[1], rmse
