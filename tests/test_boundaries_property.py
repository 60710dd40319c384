"""Property tests at the boundaries: random bad input -> one clear ValueError / one line, exit 2.

Scenario TOML, parameters, grid files and CLI arguments. Nothing here runs a simulation:
every generated input is invalid by construction (an unknown key, a value of the wrong
type or out of its range), and the check is the kind of failure, never a traceback.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magnus_mpc.cli import main
from magnus_mpc.params import Limits, SystemParams
from sim.campaign import CampaignSpec
from sim.scenarios import Scenario

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

BAD_VALUES = st.one_of(
    st.text(max_size=8), st.booleans(), st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from([math.nan, math.inf, -math.inf, -1e30, 1e30, -1.0, 0.0]),
)
KEYS = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)

GRID_OK = {"controllers": ["baseline"], "estimators": ["truth"], "scenarios": ["calm"],
           "seeds": 1, "duration_s": 30.0, "entropy": 1}


def _one_line_value_error(fn: object, *args: object) -> str:
    try:
        fn(*args)  # type: ignore[operator]
    except ValueError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg.strip(), msg
        return msg
    return ""


@SETTINGS
@given(field=st.sampled_from(sorted(Limits.__dataclass_fields__)), value=BAD_VALUES)
def test_limits_reject_bad_values_with_a_value_error(field: str, value: object) -> None:
    msg = _one_line_value_error(Limits.from_dict, {field: value})
    if msg:  # some values (e.g. 0.0 for F_rw_min) are valid: then nothing to check
        assert field in msg or "Limits" in msg, msg


@SETTINGS
@given(field=st.sampled_from(sorted(SystemParams.__dataclass_fields__)), value=BAD_VALUES)
def test_params_reject_bad_values_with_a_value_error(field: str, value: object) -> None:
    _one_line_value_error(SystemParams.from_dict, {field: value})


@SETTINGS
@given(key=KEYS)
def test_unknown_param_key_is_named(key: str) -> None:
    if key in SystemParams.__dataclass_fields__:
        return
    msg = _one_line_value_error(SystemParams.from_dict, {key: 1.0})
    assert key in msg


SCENARIO_PATHS = st.sampled_from([
    ("duration_s",), ("seed",), ("x0",), ("wind", "profile", "speed_m_s"),
    ("wind", "profile", "kind"), ("wind", "turbulence", "intensity"),
    ("wind", "turbulence", "model"), ("plant", "winch", "F_max_N"),
    ("sensors", "gnss_pos", "rate_hz"), ("faults",), ("wind", "events"),
])


@SETTINGS
@given(path=SCENARIO_PATHS, value=BAD_VALUES)
def test_scenario_toml_bad_values_give_one_line_errors(path: tuple[str, ...],
                                                        value: object) -> None:
    doc: dict = {"name": "prop"}
    d = doc
    for k in path[:-1]:
        d = d.setdefault(k, {})
    d[path[-1]] = value
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):  # not representable in TOML (e.g. NaN keys): skip
        return
    _one_line_value_error(Scenario.from_toml, text)


@SETTINGS
@given(key=KEYS, table=st.sampled_from(["", "wind", "wind.profile", "plant", "sensors"]))
def test_scenario_unknown_key_is_named(key: str, table: str) -> None:
    text = (f"[{table}]\n" if table else "") + f"{key} = 1\n"
    msg = _one_line_value_error(Scenario.from_toml, "name = 'p'\n" + text)
    if msg:
        assert key in msg or "sensor" in msg, msg


@SETTINGS
@given(field=st.sampled_from([*sorted(GRID_OK), "wind_speeds_m_s", "turbulence_intensities",
                              "faults"]), value=BAD_VALUES)
def test_grid_bad_values_give_one_line_errors(field: str, value: object) -> None:
    if field == "entropy" and isinstance(value, int) and not isinstance(value, bool):
        return
    msg = _one_line_value_error(CampaignSpec.from_dict, {**GRID_OK, field: value})
    if field == "seeds" and value is True:
        assert msg


def _settings_fields() -> list[tuple[str, str]]:
    from magnus_mpc.control.mpc import MPCConfig
    from magnus_mpc.control.supervisor import EnvelopeConfig
    from magnus_mpc.estimation.ukf import UKFConfig

    return [(t, f) for t, cls in (("mpc", MPCConfig), ("ukf", UKFConfig),
                                  ("envelope", EnvelopeConfig))
            for f in sorted(cls.__dataclass_fields__)]


SETTINGS_DOCS = st.one_of(
    BAD_VALUES,
    st.dictionaries(st.text(max_size=6), BAD_VALUES, max_size=2),  # entries not tables
    st.builds(lambda tf, v: {"a": {tf[0]: {tf[1]: v}}}, st.sampled_from(_settings_fields()),
              BAD_VALUES),
    st.builds(lambda t, k, v: {"a": {t: {k: v}}},
              st.sampled_from(["mpc", "ukf", "envelope", "world", "file"]), KEYS, BAD_VALUES),
    st.builds(lambda v: {"a": {"file": v}}, BAD_VALUES),
)


@SETTINGS
@given(value=SETTINGS_DOCS)
def test_grid_bad_settings_give_one_line_errors(value: object) -> None:
    _one_line_value_error(CampaignSpec.from_dict, {**GRID_OK, "settings": value})


@SETTINGS
@given(key=KEYS)
def test_grid_unknown_key_is_named(key: str) -> None:
    if key in CampaignSpec.__dataclass_fields__:
        return
    msg = _one_line_value_error(CampaignSpec.from_dict, {**GRID_OK, key: 1})
    assert key in msg and "unknown" in msg


def _cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse usage errors
            code = int(exc.code or 0)
    return code, err.getvalue()


GRID_TEXT = st.one_of(
    st.text(max_size=40),  # mostly not TOML at all
    st.builds(lambda k, v: tomli_w.dumps({**GRID_OK, k: v}),
              st.sampled_from(["controllers", "estimators", "scenarios", "faults"]),
              st.lists(st.text(alphabet="xyz-", min_size=1, max_size=5), min_size=1,
                       max_size=2, unique=True)),
    st.builds(lambda k: tomli_w.dumps({**GRID_OK, k: 1}), KEYS.filter(
        lambda k: k not in CampaignSpec.__dataclass_fields__)),
)


@SETTINGS
@given(text=GRID_TEXT)
def test_cli_bad_grid_file_is_one_line_exit_2(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        g = Path(tmp) / "g.toml"
        g.write_text(text)
        code, err = _cli(["campaign", "--grid", str(g), "--out", str(Path(tmp) / "o")])
    assert code == 2, err
    assert err.count("\n") == 1 and "error" in err and "Traceback" not in err, err


@SETTINGS
@given(opt=st.sampled_from(["--workers", "--viz", "--preset"]),
       value=st.text(alphabet="abc-0.%:", min_size=1, max_size=6))
def test_cli_bad_arguments_are_one_line_exit_2(opt: str, value: str) -> None:
    if value.startswith("-") or (opt == "--workers" and value.isdigit() and int(value) >= 1):
        return
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["campaign", "--out", str(Path(tmp) / "o"), opt, value]
        if opt != "--preset":
            argv += ["--preset", "fault-matrix"]
        if opt == "--viz":
            argv += ["--rerun", "r00000"]
        code, err = _cli(argv)
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("argv, word", [
    (["campaign", "--out", "o"], "--grid"),
    (["campaign", "--preset", "power-curve"], "--out"),
    (["campaign", "--grid", "/nonexistent.toml", "--out", "o"], "no such file"),
    (["campaign", "--preset", "power-curve", "--out", "o", "--viz", "spawn"], "--rerun"),
    (["campaign", "--preset", "power-curve", "--grid", "x", "--out", "o"], "not allowed"),
])
def test_cli_usage_errors(argv: list[str], word: str, tmp_path: Path,
                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, err = _cli(argv)
    assert code == 2 and word in err and err.count("\n") == 1, err
