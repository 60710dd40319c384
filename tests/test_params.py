"""Parameters and limits: the study's values, validation, exact TOML round trip."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from magnus_mpc.params import Limits, SystemParams


def test_defaults_are_the_studys_appendix_a():
    p = SystemParams()
    assert (p.m_abm, p.g, p.l_cyl, p.r_cyl, p.rho_air, p.w_rope) == (
        150.0, 9.81, 21.0, 1.75, 1.18, 2.942)
    assert p.weight_N == pytest.approx(1471.5)
    # rho * pi * r^2 * l * g = 1.18 * pi * 3.0625 * 21 * 9.81
    assert p.buoyancy_N == pytest.approx(1.18 * math.pi * 3.0625 * 21 * 9.81)
    assert p.displaced_air_mass_kg == pytest.approx(238.4, abs=0.1)  # spec section 8


def test_limits_defaults_are_spec_section_5():
    lim = Limits()
    assert (lim.z_min, lim.v_r_min, lim.v_r_max, lim.F_rw_min, lim.F_r_max, lim.omega_max,
            lim.l_r_max) == (32.0, -6.0, 4.0, 0.0, 50_000.0, 7.0, 800.0)
    assert math.isinf(lim.w_cyl_max)
    assert Limits.with_spin_limit_rpm(150).w_cyl_max == pytest.approx(150 * math.pi / 30)


@pytest.mark.parametrize(
    ("cls", "kw", "needle"),
    [
        (SystemParams, {"m_abm": 0.0}, "m_abm"),
        (SystemParams, {"m_abm": -5.0}, "m_abm"),
        (SystemParams, {"r_cyl": 0.0}, "r_cyl"),
        (SystemParams, {"rho_air": float("nan")}, "rho_air"),
        (SystemParams, {"w_rope": -1.0}, "w_rope"),
        (SystemParams, {"l_cyl": "21"}, "l_cyl"),
        (Limits, {"v_r_min": 1.0}, "v_r_min"),
        (Limits, {"v_r_max": -1.0}, "v_r_max"),
        (Limits, {"F_r_max": 0.0}, "F_r_max"),
        (Limits, {"omega_max": 8.0}, "omega_max"),
        (Limits, {"z_min": 900.0}, "z_min"),
        (Limits, {"w_cyl_max": 0.0}, "w_cyl_max"),
    ],
)
def test_bad_values_name_field_and_value(cls, kw, needle):
    with pytest.raises(ValueError) as exc:
        cls(**kw)
    msg = str(exc.value)
    assert needle in msg
    assert str(next(iter(kw.values()))) in msg or "nan" in msg


def test_unknown_toml_key_is_named():
    with pytest.raises(ValueError, match="m_abmm"):
        SystemParams.from_toml("m_abmm = 3.0\n")


finite = st.floats(min_value=0.01, max_value=1e3, allow_nan=False, allow_infinity=False)


@given(m=finite, r=finite, rho=st.floats(min_value=0.1, max_value=9.9), wr=finite)
def test_system_params_toml_round_trip_exact(m, r, rho, wr):
    p = SystemParams(m_abm=m, r_cyl=min(r, 99.0), rho_air=rho, w_rope=wr)
    assert SystemParams.from_toml(p.to_toml()) == p


@given(zmin=st.floats(min_value=0, max_value=500), fr=st.floats(min_value=1, max_value=1e6),
       wmax=st.one_of(st.just(math.inf), st.floats(min_value=0.1, max_value=100)))
def test_limits_toml_round_trip_exact(zmin, fr, wmax):
    lim = Limits(z_min=zmin, F_r_max=fr, w_cyl_max=wmax)
    assert Limits.from_toml(lim.to_toml(section="limits"), section="limits") == lim


def test_toml_file_round_trip(tmp_path):
    path = tmp_path / "p.toml"
    p = SystemParams(m_abm=151.25)
    p.to_toml(path)
    assert SystemParams.from_toml(path) == p
    with pytest.raises(ValueError, match="cannot read"):
        SystemParams.from_toml(tmp_path / "missing.toml")
