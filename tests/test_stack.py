"""``build_stack``'s boundary: arguments of the wrong kind or in the wrong combination are
errors naming the argument, not tracebacks from deep inside (or silently ignored)."""

import pytest

from magnus_mpc.cli.stack import build_stack
from sim.scenarios import get_scenario


@pytest.mark.parametrize("kwargs,needles", [
    ({"scenario": "turbulent-10"},
     ("scenario must be a sim.scenarios.Scenario", "got str 'turbulent-10'",
      "load_scenario('turbulent-10')")),
    ({"scenario": get_scenario("calm").build(0)}, ("scenario must be", "world.scenario")),
    ({"mpc_config": {"horizon_s": 5.0}},
     ("mpc_config must be of type MPCConfig (or None)", "got dict {'horizon_s': 5.0}",
      "MPCConfig.from_dict")),
    ({"ukf_config": {"wind_std_m_s": 2.0}}, ("ukf_config must be of type UKFConfig",)),
    ({"envelope": 25.0}, ("envelope must be of type EnvelopeConfig", "got float 25.0")),
    ({"limits": "default"}, ("limits must be of type Limits",)),
])
def test_an_argument_of_the_wrong_kind_is_a_type_error_naming_it(kwargs, needles):
    scenario = kwargs.pop("scenario", get_scenario("calm"))
    with pytest.raises(TypeError) as exc:
        build_stack("mpc", "ukf", scenario, **kwargs)
    msg = str(exc.value)
    assert msg.startswith("build_stack: ")
    for needle in needles:
        assert needle in msg


@pytest.mark.parametrize("margin,needle", [
    (-1.0, "build_stack.reference_speed_margin = -1.0 is outside the allowed range [0, 2]"),
    (3.0, "build_stack.reference_speed_margin = 3.0 is outside the allowed range [0, 2]"),
    (float("nan"), "build_stack.reference_speed_margin must be a finite number in [0, 2]"),
])
def test_a_bad_reference_speed_margin_names_the_argument_not_an_internal_field(margin,
                                                                               needle):
    with pytest.raises(ValueError) as exc:
        build_stack("mpc", "truth", get_scenario("calm"), reference_speed_margin=margin)
    assert needle in str(exc.value) and "ReferenceBackoff" not in str(exc.value)


@pytest.fixture(scope="module")
def tiny_cycle():
    from magnus_mpc.control.reference_cache import tracking_reference

    return tracking_reference()


@pytest.mark.parametrize("controller,kwargs,needle", [
    ("mpc", {"reference_family": True, "cycle": "tiny"},
     "reference_family needs the mpc controller and no cycle"),
    ("baseline", {"reference_family": True},
     "reference_family needs the mpc controller and no cycle"),
    ("baseline", {"cycle": "tiny"}, "cycle needs the mpc controller"),
    ("baseline", {"reference_speed_margin": 0.4},
     "reference_speed_margin needs the mpc controller and no cycle"),
])
def test_arguments_the_stack_would_not_use_are_refused(controller, kwargs, needle, tiny_cycle):
    """As the CLI refuses --reference-family and --cycle where they do nothing, so does
    build_stack (it built no family, or flew no cycle, without a word)."""
    if kwargs.get("cycle") == "tiny":
        kwargs = kwargs | {"cycle": tiny_cycle}
    with pytest.raises(ValueError, match=needle):
        build_stack(controller, "truth", get_scenario("calm"), **kwargs)
