"""Config dataclasses reject values of the wrong type at the boundary: one clear line.

Every field annotated ``int``, ``float``, ``bool``, ``str`` or a ``Literal`` (also
``X | None``) of each TOML-loadable config class (and of ``WindProfile`` and
``PlantConfig``, which users also build directly) is fed values of other types, directly,
through the TOML loaders and through ``magnus-mpc simulate --config FILE``.
"""

from __future__ import annotations

import subprocess
import sys
import types
import typing
from dataclasses import fields
from typing import Any, Literal

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magnus_mpc.cli import main
from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.control.supervisor import EnvelopeConfig
from magnus_mpc.estimation.ukf import UKFConfig
from magnus_mpc.params import Limits, SystemParams, check_range, check_types
from magnus_mpc.site import WindProfile
from sim.faults import Fault
from sim.plant import PlantConfig
from sim.scenarios import Scenario
from sim.sensors import SensorConfig, SensorSpec
from sim.truth import RopeParams, SpinDriveParams, TruthConfig, WinchDriveParams
from sim.wind import TurbulenceConfig, WindEvent

#: Each class with the arguments it needs besides the field under test.
CLASSES: dict[type, dict[str, Any]] = {
    SystemParams: {}, Limits: {}, MPCConfig: {}, UKFConfig: {}, EnvelopeConfig: {},
    TurbulenceConfig: {}, WindEvent: {"kind": "gust", "t_start_s": 1.0, "magnitude": 2.0},
    Fault: {"component": "gnss_pos", "kind": "dropout", "start_s": 1.0},
    SensorSpec: {"rate_hz": 10.0, "noise_std": (0.1,), "bias": (0.0,)}, SensorConfig: {},
    TruthConfig: {}, WinchDriveParams: {}, SpinDriveParams: {}, RopeParams: {},
    Scenario: {"name": "s"}, WindProfile: {}, PlantConfig: {},
}
WRONG: dict[Any, tuple[tuple[Any, ...], str]] = {
    int: ((2.5, 10.0, True, "3", None), "must be an integer"),
    float: ((True, "1.0", [1.0], None), "must be a number"),
    bool: ((1, 0, 1.0, "yes", None), "must be true or false"),
    str: ((1, True, None, ["a"]), "must be a string"),
    Literal: ((1, True, "nope"), "is not one of"),
}


def _scalar(hint: Any) -> tuple[Any, bool] | None:
    """``(base, optional)`` of a scalar annotation, ``None`` for the others."""
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional, hint = len(args) == 1, args[0] if len(args) == 1 else None
    if typing.get_origin(hint) is Literal:
        return Literal, optional
    return (hint, optional) if hint in (int, float, bool, str) else None


CASES = [(cls, f.name, *kind) for cls in CLASSES for f in fields(cls)
         if (kind := _scalar(typing.get_type_hints(cls)[f.name])) is not None]


@pytest.mark.parametrize(("cls", "name", "base", "optional"), CASES,
                         ids=[f"{c[0].__name__}.{c[1]}" for c in CASES])
def test_every_scalar_field_rejects_a_wrong_type_naming_field_and_value(
        cls: type, name: str, base: Any, optional: bool) -> None:
    values, phrase = WRONG[base]
    for value in values:
        if value is None and optional:
            continue
        with pytest.raises(ValueError) as exc:
            cls(**{**CLASSES[cls], name: value})
        msg = str(exc.value)
        assert "\n" not in msg, msg
        assert f"{cls.__name__}.{name} = {value!r} {phrase}" in msg, msg


@pytest.mark.parametrize(("cls", "kw"), [
    (MPCConfig, {"w_econ": 80, "n_fine": np.int64(10), "speed_tracking": False}),
    (MPCConfig, {"horizon_s": np.float64(8.0)}),
    (EnvelopeConfig, {"l_resume_m": None, "spin_accel_rad_s2": 3}),
    (UKFConfig, {"rope_EA_N": float("inf"), "latency_model": "rk4"}),
    (Scenario, {"name": "s", "seed": np.int64(3), "duration_s": 60}),
])
def test_right_types_are_accepted(cls: type, kw: dict[str, Any]) -> None:
    cls(**kw)


def test_the_messages_of_the_review() -> None:
    for kw, msg in [
        ({"n_fine": 2.5}, "MPCConfig.n_fine = 2.5 must be an integer"),
        ({"max_iter": 2.5}, "MPCConfig.max_iter = 2.5 must be an integer"),
        ({"max_shifted_solves": 1.5}, "MPCConfig.max_shifted_solves = 1.5 must be an integer"),
        ({"first_state_stage": 2.5}, "MPCConfig.first_state_stage = 2.5 must be an integer"),
        ({"speed_tracking": "yes"}, "MPCConfig.speed_tracking = 'yes' must be true or false"),
        ({"econ_state_gradient": 1}, "MPCConfig.econ_state_gradient = 1 must be true or false"),
        ({"n_fine": 0}, "MPCConfig.n_fine = 0 is outside the allowed range [1, 1000]"),
        ({"max_iter": 0}, "MPCConfig.max_iter = 0 is outside the allowed range [1, 1000000]"),
    ]:
        with pytest.raises(ValueError) as exc:
            MPCConfig(**kw)
        assert str(exc.value) == msg


def test_check_range_shows_integers_as_integers_and_floats_as_floats() -> None:
    with pytest.raises(ValueError, match=r"^O\.k = 0 is outside the allowed range \[1, 5\]$"):
        check_range("O", "k", np.int64(0), 1, 5)
    with pytest.raises(ValueError, match=r"^O\.x = 0\.0 is outside .* \[1, 5\]$"):
        check_range("O", "x", 0.0, 1, 5)


def test_check_types_on_a_mapping_uses_the_owner_and_ignores_unknown_keys() -> None:
    check_types(SensorSpec, {"rate_hz": 5, "frobnicate": "x"})
    with pytest.raises(ValueError, match=r"^sensors\.gnss_pos\.enabled = 'no' must be"):
        check_types(SensorSpec, {"enabled": "no"}, owner="sensors.gnss_pos")


@pytest.mark.parametrize(("toml", "needle"), [
    ("[wind.profile]\nspeed_m_s = '12'", "WindProfile.speed_m_s = '12' must be a number"),
    ("[wind.profile]\nkind = 2", "WindProfile.kind = 2 is not one of uniform, power, log"),
    ("[wind.turbulence]\ncoherent = 0", "TurbulenceConfig.coherent = 0 must be true or false"),
    ("[plant]\nadded_mass = 'yes'", "TruthConfig.added_mass = 'yes' must be true or false"),
    ("[plant.plant]\nterminate_on_overload = 1",
     "PlantConfig.terminate_on_overload = 1 must be true or false"),
    ("[plant.plant]\nrate_hz = '100'", "PlantConfig.rate_hz = '100' must be a number"),
    ("[plant.winch]\nF_max_N = true", "WinchDriveParams.F_max_N = True must be a number"),
    ("[sensors.gnss_pos]\nenabled = 'no'", "sensors.gnss_pos.enabled = 'no' must be true"),
    ("[sensors.tachometer]\nrate_hz = [20.0]", "sensors.tachometer.rate_hz = [20.0] must be"),
    ("[[faults]]\ncomponent = 1\nkind = 'dropout'\nstart_s = 1.0",
     "Fault.component = 1 must be a string"),
    ("[[faults]]\ncomponent = 'rope'\nkind = 'snag'\nstart_s = '1'",
     "Fault.start_s = '1' must be a number"),
    ("[[wind.events]]\nkind = 'gust'\nt_start_s = 1.0\nmagnitude = '2'",
     "WindEvent.magnitude = '2' must be a number (or left out)"),
])
def test_scenario_toml_wrong_types_are_named(toml: str, needle: str) -> None:
    with pytest.raises(ValueError) as exc:
        Scenario.from_toml(f"name = 'x'\nseed = 1\n{toml}\n")
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_scenario_seed_must_be_an_integer() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.seed = 1\.5 must be an integer"):
        Scenario.from_toml("name = 'x'\nseed = 1.5\n")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from([f.name for f in fields(MPCConfig)
                             if typing.get_type_hints(MPCConfig)[f.name] in (int, bool)]),
       value=st.one_of(st.floats(allow_nan=False, allow_infinity=False).filter(
           lambda v: v != int(v)), st.text(max_size=5), st.lists(st.integers(), max_size=2)))
def test_mpc_toml_int_and_bool_fields_reject_other_types(name: str, value: object) -> None:
    with pytest.raises(ValueError) as exc:
        MPCConfig.from_toml(tomli_w.dumps({"mpc": {name: value}}))
    assert str(exc.value).startswith(f"MPCConfig.{name} = {value!r} must be ")


CLI_CASES = [
    ("mpc", "n_fine", 2.5, "MPCConfig.n_fine = 2.5 must be an integer"),
    ("mpc", "max_iter", 2.5, "MPCConfig.max_iter = 2.5 must be an integer"),
    ("mpc", "speed_tracking", "yes", "MPCConfig.speed_tracking = 'yes' must be true or false"),
    ("mpc", "max_shifted_solves", 1.5, "MPCConfig.max_shifted_solves = 1.5 must be"),
    ("mpc", "first_state_stage", 2.5, "MPCConfig.first_state_stage = 2.5 must be"),
    ("mpc", "econ_state_gradient", 1, "MPCConfig.econ_state_gradient = 1 must be true"),
    ("mpc", "n_fine", 0, "MPCConfig.n_fine = 0 is outside the allowed range [1, 1000]"),
    ("ukf", "stuck_after", 2.5, "UKFConfig.stuck_after = 2.5 must be an integer"),
    ("ukf", "use_anemometer", "yes", "UKFConfig.use_anemometer = 'yes' must be true"),
    ("envelope", "l_resume_m", "far", "EnvelopeConfig.l_resume_m = 'far' must be a number"),
]


@pytest.mark.parametrize(("table", "name", "value", "needle"), CLI_CASES,
                         ids=[f"{c[0]}.{c[1]}={c[2]!r}" for c in CLI_CASES])
def test_simulate_config_wrong_type_is_one_line_exit_2(tmp_path, capsys, table: str,
                                                       name: str, value: object,
                                                       needle: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps({table: {name: value}}))
    code = main(["simulate", "--controller", "mpc", "--estimator", "ukf", "--duration", "5",
                 "--config", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("magnus-mpc simulate: error: ") and needle in err, err


def test_simulate_config_wrong_type_in_a_subprocess(tmp_path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[mpc]\nn_fine = 2.5\n")
    p = subprocess.run([sys.executable, "-m", "magnus_mpc", "simulate", "--controller", "mpc",
                        "--duration", "5", "--config", str(path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert "MPCConfig.n_fine = 2.5 must be an integer" in p.stderr


def test_a_numpy_bool_is_refused_where_the_config_must_round_trip_through_toml() -> None:
    """A NumPy bool passed the check and then broke ``to_toml`` (TOML cannot write it)."""
    with pytest.raises(ValueError, match=r"MPCConfig.speed_tracking = .* must be true or false"):
        MPCConfig(speed_tracking=np.bool_(False))


def test_a_literal_field_takes_a_numpy_string_and_names_an_array() -> None:
    assert MPCConfig(linearize_along=np.str_("prediction")).linearize_along == "prediction"
    with pytest.raises(ValueError, match="linearize_along"):
        MPCConfig(linearize_along=np.array(["reference", "prediction"]))
