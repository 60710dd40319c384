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
