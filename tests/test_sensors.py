"""Sensors: rates, time stamps, latency, noise and bias statistics, determinism."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from magnus_mpc.measurements import CHANNELS, Measurement
from magnus_mpc.site import WindProfile
from sim.sensors import DEFAULT_SPECS, SensorConfig, SensorSpec, SensorSuite
from sim.truth import TruthConfig, TruthPlant
from sim.wind import TurbulenceConfig, WindConfig, WindField

WIND = np.array([10.0, 0.0])


def fly(suite: SensorSuite, seconds: float = 10.0, plant: TruthPlant | None = None
        ) -> tuple[dict[str, list[Measurement]], dict[str, list[float]], TruthPlant]:
    plant = plant if plant is not None else TruthPlant(config=TruthConfig.model_only())
    plant.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    got: dict[str, list[Measurement]] = defaultdict(list)
    arrival: dict[str, list[float]] = defaultdict(list)
    for m in suite.step(plant.t, plant):
        got[m.sensor].append(m)
        arrival[m.sensor].append(plant.t)
    for _ in range(round(seconds / plant.dt)):
        plant.step(np.array([12_000.0, 25.0]), WIND)
        for m in suite.step(plant.t, plant):
            got[m.sensor].append(m)
            arrival[m.sensor].append(plant.t)
    return got, arrival, plant


@pytest.fixture(scope="module")
def wind() -> WindField:
    return WindField(WindConfig(WindProfile(10.0)), 30.0, 0)


def test_every_channel_at_its_rate_with_latency_and_stamps(wind):
    suite = SensorSuite(wind=wind, rng=1)
    got, arrival, _ = fly(suite, 10.0)
    assert set(got) == set(CHANNELS)
    for name, spec in DEFAULT_SPECS.items():
        ms = got[name]
        ts = np.array([m.t for m in ms])
        # 10 s at the channel's rate (first sample at 0), minus those still in flight
        expect = round(10.0 * spec.rate_hz) + 1 - int(np.ceil(spec.latency_s * spec.rate_hz))
        assert abs(len(ms) - expect) <= 1, name
        np.testing.assert_allclose(np.diff(ts), 1.0 / spec.rate_hz, atol=1e-6)
        np.testing.assert_allclose(np.array(arrival[name]) - ts, spec.latency_s, atol=1e-6)
        assert all(m.value.shape == (CHANNELS[name].dim,) for m in ms)


def test_noise_and_bias_statistics():
    # constant truth: ABM parked is not possible, so compare against the plant's truth
    spec = SensorSpec(100.0, (40.0,), (250.0,))
    suite = SensorSuite(SensorConfig({"load_cell": spec}), wind=None, rng=3)
    plant = TruthPlant(config=TruthConfig.model_only())
    plant.reset(np.array([300.0, 300.0, 0.0, 0.0]))
    err = []
    for _ in range(4000):
        plant.step(np.array([12_000.0, 25.0]), WIND)
        for m in suite.step(plant.t, plant):
            if m.sensor == "load_cell":
                err.append(m.value[0] - plant.output("F_winch"))
        if plant.terminated:
            break
    err = np.array(err)
    assert len(err) > 3000
    assert err.mean() == pytest.approx(250.0, abs=4 * 40.0 / np.sqrt(len(err)))
    assert err.std() == pytest.approx(40.0, rel=0.05)


def test_encoder_reads_the_paid_out_length_with_its_resolution(wind):
    suite = SensorSuite(wind=wind, rng=2)
    plant = TruthPlant()  # elastic rope: paid-out length != distance to the ABM
    got, _, plant = fly(suite, 2.0, plant)
    m = got["winch_length"][-1]
    assert m.value[0] / 0.001 == pytest.approx(round(m.value[0] / 0.001), abs=1e-6)
    assert abs(m.value[0] - plant.output("L_paid")) < 0.02


def test_anemometer_reads_the_wind_field_at_10_m():
    wf = WindField(WindConfig(WindProfile(8.0, kind="power", alpha=0.2, z_ref_m=10.0),
                              TurbulenceConfig(intensity=0.15, z_max_m=400.0, dz_m=10.0)),
                   30.0, 4)
    spec = SensorSpec(10.0, (0.0, 0.0), (0.0, 0.0))
    suite = SensorSuite(SensorConfig({"anemometer": spec}), wind=wf, rng=0)
    got, _, _ = fly(suite, 5.0)
    for m in got["anemometer"]:
        np.testing.assert_allclose(m.value, wf.sample_point(-50.0, 10.0, m.t), atol=1e-12)


def test_same_seed_same_samples_and_missing_is_absent(wind):
    a, _, _ = fly(SensorSuite(wind=wind, rng=9), 3.0)
    b, _, _ = fly(SensorSuite(wind=wind, rng=9), 3.0)
    c, _, _ = fly(SensorSuite(wind=wind, rng=10), 3.0)
    for k in a:
        np.testing.assert_array_equal([m.value for m in a[k]], [m.value for m in b[k]])
    assert not np.array_equal([m.value for m in a["gnss_pos"]], [m.value for m in c["gnss_pos"]])
    off = SensorConfig({"tachometer": SensorSpec(20.0, (0.05,), (0.0,), enabled=False)})
    d, _, _ = fly(SensorSuite(off, wind=wind, rng=9), 1.0)
    assert "tachometer" not in d
    # noise streams are per channel: disabling one leaves the others bit-identical
    np.testing.assert_array_equal([m.value for m in d["gnss_pos"]],
                                  [m.value for m in a["gnss_pos"]][: len(d["gnss_pos"])])


def test_bad_config_is_named():
    with pytest.raises(ValueError, match="lidar"):
        SensorConfig.from_dict({"lidar": {}})
    with pytest.raises(ValueError, match=r"sensors.gnss_pos: unknown key.*rate"):
        SensorConfig.from_dict({"gnss_pos": {"rate": 5.0}})
    with pytest.raises(ValueError, match="rate_hz"):
        SensorSpec(0.0, (1.0,), (0.0,))
    with pytest.raises(ValueError, match="gnss_vel"):
        SensorConfig({"gnss_vel": SensorSpec(5.0, (1.0,), (0.0,))})
    with pytest.raises(ValueError, match="sensor"):
        Measurement("radar", 0.0, np.zeros(1))
    with pytest.raises(ValueError, match="2 component"):
        Measurement("gnss_pos", 0.0, np.zeros(3))
    cfg = SensorConfig.from_dict({"load_cell": {"bias": 0.0, "rate_hz": 100.0}})
    assert cfg.specs["load_cell"].bias == (0.0,)
    assert cfg.specs["load_cell"].noise_std == DEFAULT_SPECS["load_cell"].noise_std
