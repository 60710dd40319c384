"""Mean wind at a site: the profile the cycle optimizer plans for and the world's mean flow.

One definition serves both sides: the cycle optimizer evaluates it on CasADi
expressions, and ``sim.wind`` builds its turbulent field on top of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from magnus_mpc.params import check_range, check_types

__all__ = ["PROFILE_KINDS", "WindProfile"]

PROFILE_KINDS: tuple[str, ...] = ("uniform", "power", "log")


@dataclass(frozen=True)
class WindProfile:
    """Mean wind vector as a function of altitude.

    Attributes
    ----------
    speed_m_s : float
        Wind speed at the reference height ``z_ref_m`` (everywhere for ``uniform``), m/s (> 0).
    slope_deg : float
        Inclination of the wind above the horizontal, deg (+ = blowing upward), in [-45, 45].
    kind : {"uniform", "power", "log"}
        ``uniform`` (the study), power law ``v = v_ref (z / z_ref)^alpha``, or log law
        ``v = v_ref ln(z / z0) / ln(z_ref / z0)``.
    alpha : float
        Power-law shear exponent, dimensionless, in [0, 1].
    z_ref_m : float
        Reference height of ``speed_m_s``, m (> 0).
    z0_m : float
        Roughness length of the log law, m (> 0, below ``z_ref_m``).
    z_floor_m : float
        Altitudes below this are evaluated at it (keeps the profile finite and
        positive near the ground and for optimizer iterates below ground), m.
    """

    speed_m_s: float = 10.0
    slope_deg: float = 0.0
    kind: Literal["uniform", "power", "log"] = "uniform"
    alpha: float = 0.14
    z_ref_m: float = 10.0
    z0_m: float = 0.03
    z_floor_m: float = 2.0

    def __post_init__(self) -> None:
        o = "WindProfile"
        check_types(self)
        check_range(o, "speed_m_s", self.speed_m_s, 0.0, 60.0, lo_open=True)
        check_range(o, "slope_deg", self.slope_deg, -45.0, 45.0)
        if self.kind not in PROFILE_KINDS:
            raise ValueError(
                f"WindProfile.kind = {self.kind!r} is not one of {', '.join(PROFILE_KINDS)}"
            )
        check_range(o, "alpha", self.alpha, 0.0, 1.0)
        check_range(o, "z_ref_m", self.z_ref_m, 0.0, 1e4, lo_open=True)
        check_range(o, "z0_m", self.z0_m, 0.0, self.z_ref_m, lo_open=True, hi_open=True)
        check_range(o, "z_floor_m", self.z_floor_m, self.z0_m, 1e4, lo_open=True)

    @property
    def direction(self) -> tuple[float, float]:
        """Unit vector of the mean wind in the x-z plane."""
        a = math.radians(self.slope_deg)
        return (math.cos(a), math.sin(a))

    def speed(self, z: Any) -> Any:
        """Mean wind speed at altitude ``z`` (m), m/s. Works on NumPy and CasADi values."""
        sym = isinstance(z, (ca.SX, ca.MX, ca.DM))
        if self.kind == "uniform":
            return self.speed_m_s + 0.0 * z
        zc = ca.fmax(z, self.z_floor_m) if sym else np.maximum(np.asarray(z, float), self.z_floor_m)
        if self.kind == "power":
            return self.speed_m_s * (zc / self.z_ref_m) ** self.alpha
        log = ca.log if sym else np.log
        return self.speed_m_s * log(zc / self.z0_m) / math.log(self.z_ref_m / self.z0_m)

    def velocity(self, z: Any) -> Any:
        """Mean wind vector ``[v_wx, v_wz]`` at altitude ``z`` (m), m/s.

        Scalar ``z`` -> shape (2,) (a CasADi 2-vector for symbolic ``z``);
        array ``z`` of shape (N,) -> shape (N, 2).
        """
        cx, cz = self.direction
        v = self.speed(z)
        if isinstance(v, (ca.SX, ca.MX, ca.DM)):
            return ca.vertcat(cx * v, cz * v)
        v = np.asarray(v, dtype=float)
        return np.stack([cx * v, cz * v], axis=-1)
