"""The three controller-stack configs read and write the same ``--config`` document.

``MPCConfig``, ``UKFConfig`` and ``EnvelopeConfig`` each read their own table of a combined
file by default and write it with ``to_toml``; ``StackSettings.to_toml`` writes the whole
document. A ``None`` field is left out, so reading it back gives its default, ``None``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.control.supervisor import EnvelopeConfig
from magnus_mpc.estimation.ukf import UKFConfig
from magnus_mpc.params import _TomlMixin
from magnus_mpc.settings import StackSettings

COMBINED = """\
[mpc]
force_margin_per_sigma = 1500.0
drum_damping = 4000.0
[ukf]
accel_psd_m2_s3 = 0.3
use_anemometer = false
[envelope]
cut_out_m_s = 24.0
l_resume_m = 350.0
"""


@pytest.fixture
def combined(tmp_path: Path) -> Path:
    path = tmp_path / "stack.toml"
    path.write_text(COMBINED)
    return path


def test_each_config_reads_its_own_table_of_a_combined_file(combined: Path) -> None:
    assert MPCConfig.from_toml(combined) == MPCConfig(force_margin_per_sigma=1500.0,
                                                      drum_damping=4000.0)
    assert UKFConfig.from_toml(combined) == UKFConfig(accel_psd_m2_s3=0.3,
                                                      use_anemometer=False)
    assert EnvelopeConfig.from_toml(combined) == EnvelopeConfig(cut_out_m_s=24.0,
                                                                l_resume_m=350.0)
    # the CLI's reader of the same file agrees table by table
    s = StackSettings.from_toml(combined)
    assert (s.mpc, s.ukf, s.envelope) == (MPCConfig.from_toml(combined),
                                          UKFConfig.from_toml(combined),
                                          EnvelopeConfig.from_toml(combined))


def test_a_document_of_fields_at_the_top_level_is_read_with_section_none() -> None:
    flat = "accel_psd_m2_s3 = 0.3\n"
    assert UKFConfig.from_toml(flat, section=None) == UKFConfig(accel_psd_m2_s3=0.3)
    with pytest.raises(ValueError, match=r"no table \[ukf\].*section=None"):
        UKFConfig.from_toml(flat)
    assert EnvelopeConfig.from_toml("window_s = 3.0\n", section=None).window_s == 3.0


@pytest.mark.parametrize("cfg", [
    UKFConfig(accel_psd_m2_s3=0.123456789, use_anemometer=False, input_source="commanded",
              reset_after_rejections=7, rope_EA_N=math.inf),
    UKFConfig(),
])
def test_ukf_config_round_trips_through_its_own_table(cfg: UKFConfig, tmp_path: Path) -> None:
    text = cfg.to_toml(tmp_path / "ukf.toml")
    assert text.startswith("[ukf]\n")
    assert UKFConfig.from_toml(tmp_path / "ukf.toml") == cfg
    assert UKFConfig.from_toml(text) == cfg


@pytest.mark.parametrize("cfg", [
    EnvelopeConfig(),  # l_resume_m, resume_elevation_deg, spin_accel_rad_s2 all None
    EnvelopeConfig(cut_out_m_s=23.5, l_resume_m=312.25, resume_elevation_deg=31.0,
                   spin_accel_rad_s2=5.0),
])
def test_envelope_config_round_trips_through_its_own_table(cfg: EnvelopeConfig) -> None:
    text = cfg.to_toml()
    assert text.startswith("[envelope]\n")
    assert EnvelopeConfig.from_toml(text) == cfg
    if cfg.l_resume_m is None:  # a None field is left out: its default applies
        assert "l_resume_m" not in text


@pytest.mark.parametrize("settings", [
    StackSettings(),
    StackSettings(mpc=MPCConfig(), ukf=UKFConfig()),  # drum_damping None
    StackSettings(mpc=MPCConfig(drum_damping=3500.0, n_fine=12, linearize_along="prediction",
                                damping_fix_age_s=math.inf, speed_tracking=False),
                  ukf=UKFConfig(wind_std_m_s=1.7),
                  envelope=EnvelopeConfig(l_resume_m=420.0)),
])
def test_the_settings_document_round_trips(settings: StackSettings, tmp_path: Path) -> None:
    """``tomli_w.dumps({"mpc": MPCConfig().to_dict()})`` raised TypeError on
    ``drum_damping = None``; the settings document writes every table it holds."""
    path = tmp_path / "stack.toml"
    text = settings.to_toml(path)
    assert path.read_text() == text
    assert StackSettings.from_toml(path) == settings
    if settings.mpc is not None:  # what simulate --config and MPCConfig.from_toml read
        assert MPCConfig.from_toml(path) == settings.mpc
        assert ("drum_damping" in text) == (settings.mpc.drum_damping is not None)
    else:
        assert "[mpc]" not in text


def test_a_none_field_whose_default_is_not_none_is_refused() -> None:
    """Left out, it would read back as its default: the file would not round-trip."""

    @dataclass(frozen=True)
    class Odd(_TomlMixin):
        a: float | None = 1.0

        def to_dict(self) -> dict:
            return {"a": self.a}

    assert Odd.from_toml(Odd(2.0).to_toml()) == Odd(2.0)
    with pytest.raises(ValueError, match=r"Odd.a = None cannot be written to TOML"):
        Odd(None).to_toml()


@pytest.mark.parametrize("cfg", [
    MPCConfig(),  # drum_damping None
    MPCConfig(linearize_along="prediction", guard_gain=20.0, n_fine=12, drum_damping=4000.0,
              econ_reel_out_only=False),
])
def test_mpc_config_round_trips_through_its_own_table(cfg: MPCConfig, tmp_path: Path) -> None:
    text = cfg.to_toml(tmp_path / "mpc.toml")
    assert text.startswith("[mpc]\n")
    assert MPCConfig.from_toml(tmp_path / "mpc.toml") == cfg
    assert MPCConfig.from_toml(text) == cfg
