"""UKFConfig validation and TOML round trip; estimator input checks."""

import numpy as np
import pytest

from magnus_mpc.estimation.ukf import UKFConfig, UnscentedKalmanEstimator
from magnus_mpc.measurements import Measurement


def test_toml_round_trip_is_exact(tmp_path):
    c = UKFConfig(accel_psd_m2_s3=0.123456789, use_anemometer=False,
                  input_source="commanded", reset_after_rejections=7)
    path = tmp_path / "ukf.toml"
    c.to_toml(path, section="ukf")
    assert UKFConfig.from_toml(path, section="ukf") == c
    assert UKFConfig.from_toml(c.to_toml()) == c


@pytest.mark.parametrize("field,value", [
    ("gnss_pos_std_x_m", -0.1), ("accel_psd_m2_s3", -1.0), ("wind_std_m_s", float("nan")),
    ("load_cell_std_N", -5.0), ("wind_tau_s", 0.0), ("gate_probability", 1.0),
    ("gate_probability", 0.3), ("cov_floor", 0.0), ("sigma_alpha", 0.0),
    ("init_pos_std_m", 0.0), ("max_step_s", 0.0),
])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        UKFConfig(**{field: value})


@pytest.mark.parametrize("field,value", [
    ("reset_after_rejections", 0), ("reset_after_rejections", 2.5),
    ("use_anemometer", 1), ("latency_model", "yes"), ("input_source", "guess"),
    ("history_length", 0),
])
def test_bad_types_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        UKFConfig(**{field: value})


def test_unknown_key_is_named():
    with pytest.raises(ValueError, match="gnss_noise"):
        UKFConfig.from_dict({"gnss_noise": 1.0})


def test_estimator_rejects_bad_calls_with_clear_errors():
    est = UnscentedKalmanEstimator()
    with pytest.raises(ValueError, match="x0"):
        est.reset(np.array([1.0, np.nan, 0.0, 0.0]), np.array([10.0, 0.0]))
    with pytest.raises(ValueError, match="wind0"):
        est.reset(np.array([40.0, 40.0, 0.0, 0.0]), np.array([10.0]))
    est.reset(np.array([40.0, 40.0, 0.0, 0.0]), np.array([10.0, 0.0]))
    with pytest.raises(ValueError, match="u must be"):
        est.step(0.02, np.array([np.inf, 0.0]), [])
    est.step(0.02, np.array([1000.0, 0.0]), [])
    with pytest.raises(ValueError, match="previous step"):
        est.step(0.01, np.array([1000.0, 0.0]), [])
    # a sample from the future or older than max_latency_s is counted, not used
    e = est.step(0.04, np.array([1000.0, 0.0]),
                 [Measurement("gnss_pos", 0.5, np.array([40.0, 40.0])),
                  Measurement("gnss_pos", -5.0, np.array([40.0, 40.0]))])
    assert est.counts["gnss_pos"]["future"] == 1
    assert est.counts["gnss_pos"]["stale"] == 1
    assert e.nis is None and e.extra["stale"] == 1.0


def test_a_model_blow_up_or_a_broken_covariance_is_survived_and_counted():
    u = np.array([20000.0, 10.0])
    est = UnscentedKalmanEstimator()
    # at the winch the rope direction is undefined: the model returns NaN there
    est.reset(np.zeros(4), np.array([10.0, 0.0]))
    e = est.step(0.02, u, [])
    # the sigma points the model cannot propagate move on kinematically, the rest not
    assert 1.0 <= e.extra["sigma_fallbacks"] < est.n_sigma
    assert e.extra["predict_failures"] == 0.0
    assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.P))
    # a process model that fails on every point: the prediction is undone, counted
    est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
    est.ukf.fx_batch = lambda sig, dt, u: sig * np.nan
    e = est.step(0.02, u, [])
    assert e.extra["predict_failures"] == 1.0
    np.testing.assert_allclose(e.x, [80.0, 90.0, 1.0, 1.0])
    est.ukf.fx_batch = est._fx_batch
    # a covariance that cannot be factored is re-conditioned, not fatal
    est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
    est.ukf.P = -np.eye(6)
    e = est.step(0.02, u, [Measurement("gnss_pos", 0.02, np.array([80.0, 90.0]))])
    assert e.extra["cov_repairs"] >= 1.0
    assert np.all(np.linalg.eigvalsh(e.P) > 0.0)


def test_a_diverged_filter_is_caught_and_counted():
    est = UnscentedKalmanEstimator()
    est.reset(np.array([80.0, 90.0, 1.0, 1.0]), np.array([10.0, 0.0]))
    u = np.array([20000.0, 10.0])
    est.step(0.02, u, [])
    good = est.ukf.x.copy()
    est.ukf.x = np.array([1e12, 1e12, 1e28, 1e28, 10.0, 0.0])  # as if an update ran away
    e = est.step(0.04, u, [])
    assert e.extra["divergences"] == 1.0
    np.testing.assert_allclose(e.x, good[:4])  # back to the last sane state
    assert np.trace(e.P) > np.trace(est.config.initial_P())


def test_the_stack_widens_the_wind_prior_to_a_more_turbulent_site():
    """``build_stack`` gives the UKF the site's sigma_u (turbulence intensity x hub-height
    mean speed) as its wind spread when that exceeds the default 1 m/s, and scales the
    ground anemometer's noise (as a reading of the ABM's wind) by the same factor;
    turbulent-10 (sigma_u = 1 m/s) and a site without turbulence keep the defaults, and
    explicit settings are used as given."""
    from magnus_mpc.cli.stack import build_stack
    from sim.scenarios import get_scenario

    def cfg_of(name, cfg=None):
        return build_stack("baseline", "ukf", get_scenario(name), ukf_config=cfg).estimator.config

    default = UKFConfig()
    sigma_18 = 0.127 * 18.0
    assert cfg_of("turbulent-18").wind_std_m_s == pytest.approx(sigma_18, rel=1e-12)
    assert cfg_of("turbulent-18").anemometer_std_m_s == pytest.approx(1.2 * sigma_18, rel=1e-12)
    assert default.wind_std_m_s == 1.0 and default.anemometer_std_m_s == 1.2
    for name in ("turbulent-10", "calm"):
        c = cfg_of(name)
        assert (c.wind_std_m_s, c.anemometer_std_m_s) == (1.0, 1.2)
    given = cfg_of("turbulent-18", UKFConfig(wind_std_m_s=0.7))
    assert (given.wind_std_m_s, given.anemometer_std_m_s) == (0.7, 1.2)


def test_site_ukf_config_is_the_stacks_widening_and_a_starting_point_for_one_change():
    """``site_ukf_config`` is what ``build_stack`` gives a site's UKF without settings
    (turbulent-18: wind 2.286 m/s, anemometer 2.743 m/s); an explicit ``ukf_config`` is
    used exactly as given, so one field changed on the site's settings keeps the others."""
    from dataclasses import replace

    from magnus_mpc.cli.stack import build_stack, site_ukf_config
    from sim.scenarios import get_scenario

    sc = get_scenario("turbulent-18")
    site = site_ukf_config(sc)
    assert site == build_stack("baseline", "ukf", sc).estimator.config
    assert site.wind_std_m_s == pytest.approx(2.286, abs=1e-12)
    assert site.anemometer_std_m_s == pytest.approx(2.7432, abs=1e-12)
    tuned = replace(site, accel_psd_m2_s3=0.3)
    assert build_stack("baseline", "ukf", sc, ukf_config=tuned).estimator.config == tuned
    # from another base the same widening; calm air and no scenario keep the base
    base = UKFConfig(accel_psd_m2_s3=0.3)
    assert site_ukf_config(sc, base) == tuned
    assert site_ukf_config(get_scenario("calm"), base) == base
    assert site_ukf_config(None) == UKFConfig()


@pytest.mark.parametrize("measurements,needles", [
    ([("gnss_pos", 0.02, [1.0, 2.0])],
     ("measurements[0] must be a magnus_mpc.measurements.Measurement", "got tuple",
      "Measurement(sensor, t, value)")),
    (None, ("measurements must be a sequence of Measurement", "got None", "[] for none")),
    (Measurement("gnss_pos", 0.02, np.array([40.0, 40.0])),
     ("measurements must be a sequence of Measurement", "got Measurement")),
])
def test_a_measurement_of_the_wrong_kind_is_a_type_error_naming_the_type(measurements,
                                                                          needles):
    est = UnscentedKalmanEstimator()
    est.reset(np.array([40.0, 40.0, 0.0, 0.0]), np.array([10.0, 0.0]))
    with pytest.raises(TypeError) as exc:
        est.step(0.02, np.array([1000.0, 0.0]), measurements)
    assert str(exc.value).startswith("UnscentedKalmanEstimator.step: ")
    for needle in needles:
        assert needle in str(exc.value)
    # a sequence that is not a list or tuple is read as well
    e = est.step(0.02, np.array([1000.0, 0.0]),
                 iter([Measurement("gnss_pos", 0.02, np.array([40.0, 40.0]))]))
    assert e.t == 0.02
