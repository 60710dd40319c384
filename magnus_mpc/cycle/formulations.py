"""The study's cycle formulations, described as data (spec section 6).

A ``Formulation`` lists its phases (each with the sign of ``v_z`` it imposes),
its boundary conditions, its cost, its horizon and its limits. Every case of
the study is built by ``formulation(number, case, ...)``; variants (spin limit,
sloped or sheared wind, another penalty weight) are keyword arguments, never
copies of code. The transcription (``transcription.py``) reads only this data.

Rate penalty
------------
The controls ``F_rw`` (N) and ``w_cyl`` (rad/s) are states of the transcribed
problem; their time derivatives are the decision inputs. The penalty is

    lambda * scale * integral( (dF_rw/dt / F_unit)^2 + (dw_cyl/dt / W_unit)^2 ) dt

with ``F_unit`` = 1 N/s and ``W_unit`` = 1 rad/s^2 in the default SI reading:
the integrand is ``(dF_rw/dt)^2`` in N^2/s^2 plus ``(dw_cyl/dt)^2`` in
rad^2/s^4, and the penalty is counted in joules, i.e. lambda is
in J s / N^2 for the force term and J s^3 / rad^2 for the spin term. The
net objective is ``(integral P dt - penalty) / t_f`` in W. ``RatePenalty.units = "kN"``
reads the force rate in kN/s instead (``F_unit`` = 1000 N/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from magnus_mpc.params import Limits, check_range
from magnus_mpc.site import WindProfile

__all__ = [
    "CASES",
    "Formulation",
    "Phase",
    "RatePenalty",
    "formulation",
]

RATE_UNITS: dict[str, tuple[float, float]] = {
    # units name -> (force-rate unit N/s, spin-acceleration unit rad/s^2)
    "SI": (1.0, 1.0),
    "kN": (1000.0, 1.0),
}


@dataclass(frozen=True)
class RatePenalty:
    """Penalty on the control rates (see the module docstring for the formula).

    Attributes
    ----------
    weight : float
        The study's ``lambda`` (>= 0), J s / (unit force rate)^2 (see the module docstring).
    scale : float
        User multiplier on ``weight`` (>= 0), dimensionless. ``0.2`` reproduces
        formulation 3's ~12 s cycle (spec section 6).
    units : {"SI", "kN"}
        Unit of the force rate in the integrand: N/s (``SI``) or kN/s (``kN``).
        The spin acceleration is always in rad/s^2.
    """

    weight: float = 0.001
    scale: float = 1.0
    units: Literal["SI", "kN"] = "SI"

    def __post_init__(self) -> None:
        check_range("RatePenalty", "weight", self.weight, 0.0, 1e6)
        check_range("RatePenalty", "scale", self.scale, 0.0, 1e6)
        if self.units not in RATE_UNITS:
            raise ValueError(
                f"RatePenalty.units = {self.units!r} is not one of {', '.join(RATE_UNITS)}"
            )

    @property
    def force_rate_weight(self) -> float:
        """Weight on ``(dF_rw/dt)^2`` with the rate in N/s, J s / N^2."""
        f_unit, _ = RATE_UNITS[self.units]
        return self.weight * self.scale / f_unit**2

    @property
    def spin_rate_weight(self) -> float:
        """Weight on ``(dw_cyl/dt)^2`` with the rate in rad/s^2, J s^3 / rad^2."""
        _, w_unit = RATE_UNITS[self.units]
        return self.weight * self.scale / w_unit**2


@dataclass(frozen=True)
class Phase:
    """One phase of a cycle.

    Attributes
    ----------
    label : str
        Name shown in results (``A`` ascend, ``D`` descend, ``A1``..., ``free``).
    vz_sign : {+1, -1, 0}
        Sign imposed on ``v_z`` over the whole phase (0 = free).
    min_duration_s, max_duration_s : float
        Bounds on the phase's free duration, s.
    """

    label: str
    vz_sign: int = 0
    min_duration_s: float = 1.0
    max_duration_s: float = 300.0

    def __post_init__(self) -> None:
        if self.vz_sign not in (-1, 0, 1):
            raise ValueError(f"Phase.vz_sign = {self.vz_sign!r} must be -1, 0 or +1")
        check_range("Phase", "min_duration_s", self.min_duration_s, 0.0, 1e5, lo_open=True)
        check_range("Phase", "max_duration_s", self.max_duration_s, self.min_duration_s, 1e5)


@dataclass(frozen=True)
class Formulation:
    """A periodic-cycle optimal-control problem.

    Attributes
    ----------
    name : str
        Identifier, e.g. ``"4-3"``.
    phases : tuple of Phase
        The phases in order; state and controls are continuous across them.
    objective : {"energy", "average_power"}
        ``energy``: maximize ``integral P dt - penalty`` over a fixed horizon;
        ``average_power``: maximize ``(integral P dt - penalty) / t_f`` with ``t_f`` free.
    horizon_s : float or None
        Fixed total duration, s (``None`` = free, the sum of free phase durations).
    boundary_position : (float, float) or None
        Start and end position fixed to this ``(x, z)``, m (``None`` = free).
    boundary_velocity : (float, float) or None
        Start and end velocity fixed to this ``(vx, vz)``, m/s (``None`` = free).
    periodic_state : bool
        End state equals start state (always true in the study).
    periodic_controls : bool
        End controls equal start controls (formulation 4 case 3).
    penalty : RatePenalty
        The control-rate penalty.
    limits : Limits
        Operating limits (spec section 5), spin limit included.
    wind : WindProfile
        The site's mean wind.
    intervals_per_phase : int
        Collocation intervals in each phase (the final mesh).
    search_intervals_per_phase : int or None
        Coarser mesh on which the starts are searched before the best is refined
        on ``intervals_per_phase`` (``None``: search on the final mesh).
    rate_limits : (float, float) or None
        Largest ``|dF_rw/dt|`` (N/s) and ``|dw_cyl/dt|`` (rad/s^2): the actuators' rate
        limits, for cycles a controller must be able to fly (``None``: unbounded).
    degree : int
        Collocation polynomial degree (Radau points).
    """

    name: str
    phases: tuple[Phase, ...]
    objective: Literal["energy", "average_power"] = "average_power"
    horizon_s: float | None = None
    boundary_position: tuple[float, float] | None = None
    boundary_velocity: tuple[float, float] | None = None
    periodic_state: bool = True
    periodic_controls: bool = False
    penalty: RatePenalty = field(default_factory=RatePenalty)
    limits: Limits = field(default_factory=Limits)
    wind: WindProfile = field(default_factory=WindProfile)
    intervals_per_phase: int = 40
    search_intervals_per_phase: int | None = None
    degree: int = 3
    rate_limits: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.rate_limits is not None:
            rl = tuple(float(v) for v in self.rate_limits)
            if len(rl) != 2 or not all(math.isfinite(v) and v > 0 for v in rl):
                raise ValueError(f"Formulation.rate_limits = {self.rate_limits!r} must be two "
                                 "numbers > 0 (N/s, rad/s^2)")
            object.__setattr__(self, "rate_limits", rl)
        if not self.phases:
            raise ValueError("Formulation.phases must hold at least one Phase")
        if self.objective not in ("energy", "average_power"):
            raise ValueError(
                f"Formulation.objective = {self.objective!r} is not 'energy' or 'average_power'"
            )
        if self.horizon_s is not None:
            check_range("Formulation", "horizon_s", self.horizon_s, 0.0, 1e5, lo_open=True)
            lo = sum(p.min_duration_s for p in self.phases)
            hi = sum(p.max_duration_s for p in self.phases)
            if not lo <= self.horizon_s <= hi:
                raise ValueError(
                    f"Formulation.horizon_s = {self.horizon_s!r} s is outside the range "
                    f"[{lo:g}, {hi:g}] s allowed by the phase durations"
                )
        if self.objective == "energy" and self.horizon_s is None:
            raise ValueError("Formulation: objective 'energy' needs a fixed horizon_s")
        if not isinstance(self.intervals_per_phase, int) or not 2 <= self.intervals_per_phase:
            raise ValueError(
                f"Formulation.intervals_per_phase = {self.intervals_per_phase!r} must be an "
                "integer >= 2"
            )
        sn = self.search_intervals_per_phase
        if sn is not None and (not isinstance(sn, int) or sn < 2):
            raise ValueError(
                f"Formulation.search_intervals_per_phase = {sn!r} must be None or an integer >= 2"
            )
        if self.degree not in (1, 2, 3, 4, 5):
            raise ValueError(f"Formulation.degree = {self.degree!r} must be in 1..5")
        lim = self.limits
        if self.boundary_position is not None:
            bx, bz = self.boundary_position
            if bz < lim.z_min or math.hypot(bx, bz) > lim.l_r_max:
                raise ValueError(
                    f"Formulation.boundary_position = {self.boundary_position!r} m violates "
                    f"z >= {lim.z_min:g} m or rope length <= {lim.l_r_max:g} m"
                )

    @property
    def n_phases(self) -> int:
        """Number of phases."""
        return len(self.phases)

    def with_mesh(self, intervals_per_phase: int, degree: int | None = None) -> Formulation:
        """Copy with another mesh (intervals per phase, degree)."""
        return replace(self, intervals_per_phase=intervals_per_phase,
                       degree=self.degree if degree is None else degree)

    def describe(self) -> dict[str, object]:
        """JSON-ready description (stored in a Cycle's metadata)."""
        return {
            "name": self.name,
            "phases": [
                {"label": p.label, "vz_sign": p.vz_sign, "min_duration_s": p.min_duration_s,
                 "max_duration_s": p.max_duration_s} for p in self.phases
            ],
            "objective": self.objective,
            "horizon_s": self.horizon_s,
            "boundary_position": self.boundary_position,
            "boundary_velocity": self.boundary_velocity,
            "periodic_state": self.periodic_state,
            "periodic_controls": self.periodic_controls,
            "penalty": {"weight": self.penalty.weight, "scale": self.penalty.scale,
                        "units": self.penalty.units},
            "limits": {k: (v if math.isfinite(v) else None)
                       for k, v in self.limits.to_dict().items()},
            "wind": {"speed_m_s": self.wind.speed_m_s, "slope_deg": self.wind.slope_deg,
                     "kind": self.wind.kind, "alpha": self.wind.alpha,
                     "z_ref_m": self.wind.z_ref_m, "z0_m": self.wind.z0_m,
                     "z_floor_m": self.wind.z_floor_m},
            "intervals_per_phase": self.intervals_per_phase,
            "search_intervals_per_phase": self.search_intervals_per_phase,
            "degree": self.degree,
            "rate_limits": None if self.rate_limits is None else list(self.rate_limits),
        }


#: The study's cases: formulation number -> case numbers.
CASES: dict[int, tuple[int, ...]] = {1: (1, 2, 3, 4), 2: (1, 2), 3: (1,), 4: (1, 2, 3)}

_F1_LAMBDA = {1: 0.001, 2: 0.01, 3: 0.1, 4: 0.5}
_F2_LAMBDA = {1: 1e-4, 2: 1e-3}
_START = (40.0, 40.0)


def formulation(
    number: int,
    case: int,
    *,
    limits: Limits | None = None,
    wind: WindProfile | None = None,
    spin_limit_rpm: float | None = None,
    spin_limit_basis: Literal["radius", "diameter"] = "radius",
    penalty_scale: float = 1.0,
    penalty_units: Literal["SI", "kN"] = "SI",
    intervals_per_phase: int | None = None,
) -> Formulation:
    """Build the study's formulation ``number`` (1-4), ``case`` (see ``CASES``).

    Parameters
    ----------
    number, case
        Formulation and case of spec section 6. Formulation 1 cases 1-4 are the
        weights lambda = 0.001, 0.01, 0.1, 0.5; formulation 2 case 1 is one
        ascend-descend cycle with lambda = 1e-4, case 2 two cycles with 1e-3;
        formulation 4 cases 1, 2, 3 are l_r <= 800 m, l_r <= 1600 m, and
        l_r <= 800 m with periodic controls.
    limits
        Base limits (default spec section 5); formulation 4 case 2 raises
        ``l_r_max`` to 1600 m unless ``limits`` is given.
    wind
        Site wind (default: the study's uniform 10 m/s).
    spin_limit_rpm
        Optional ``|w_cyl| <= rpm * pi / 30`` (rpm > 0).
    spin_limit_basis
        ``radius`` (default, the model's reading): the limit applies to ``w_cyl``
        as the model defines it (Omega built on the radius). ``diameter``: the
        limit is read as the study may have, against a speed ratio built on the
        diameter; the same rpm then allows twice the model's ``w_cyl``
        (``|w_cyl| <= 2 * rpm * pi / 30``). An explicit, documented option
        (spec section 6); the model itself is unchanged.
    penalty_scale, penalty_units
        See ``RatePenalty``.
    intervals_per_phase
        Collocation intervals per phase of the final mesh (default: 300 for
        formulation 1, searched on 150; 50 / 30 for 2; 30 for 3; 60 for 4,
        searched on 30; the best start of a search is refined on the final mesh).
    """
    if number not in CASES:
        raise ValueError(f"formulation number = {number!r} is not one of 1, 2, 3, 4")
    if case not in CASES[number]:
        raise ValueError(
            f"formulation {number} case = {case!r} is not one of "
            f"{', '.join(str(c) for c in CASES[number])}"
        )
    base = limits if limits is not None else Limits()
    if number == 4 and case == 2 and limits is None:
        base = replace(base, l_r_max=1600.0)
    if spin_limit_rpm is not None:
        check_range("formulation", "spin_limit_rpm", spin_limit_rpm, 0.0, 1e5, lo_open=True)
        if spin_limit_basis not in ("radius", "diameter"):
            raise ValueError(f"formulation spin_limit_basis = {spin_limit_basis!r} is not "
                             "'radius' or 'diameter'")
        factor = 2.0 if spin_limit_basis == "diameter" else 1.0
        base = replace(base, w_cyl_max=factor * spin_limit_rpm * math.pi / 30.0)
    site = wind if wind is not None else WindProfile()
    asc = Phase("A", +1)
    dsc = Phase("D", -1)
    common = dict(limits=base, wind=site)
    if number == 1:
        pen = RatePenalty(_F1_LAMBDA[case], penalty_scale, penalty_units)
        return Formulation(
            f"1-{case}", (Phase("free", 0, 300.0, 300.0),), objective="energy",
            horizon_s=300.0, boundary_position=_START, boundary_velocity=(0.0, 0.0),
            penalty=pen, intervals_per_phase=intervals_per_phase or 300,
            search_intervals_per_phase=150, **common,
        )
    if number == 2:
        pen = RatePenalty(_F2_LAMBDA[case], penalty_scale, penalty_units)
        phases = (asc, dsc) if case == 1 else (
            Phase("A1", 1), Phase("D1", -1), Phase("A2", 1), Phase("D2", -1))
        return Formulation(
            f"2-{case}", phases, objective="energy", horizon_s=300.0,
            boundary_position=_START, penalty=pen,
            intervals_per_phase=intervals_per_phase or (50 if case == 1 else 30), **common,
        )
    pen = RatePenalty(0.001, penalty_scale, penalty_units)
    if number == 3:
        return Formulation(
            "3-1", (asc, dsc), objective="average_power", boundary_position=_START,
            penalty=pen, intervals_per_phase=intervals_per_phase or 30, **common,
        )
    return Formulation(
        f"4-{case}", (asc, dsc), objective="average_power", periodic_controls=(case == 3),
        penalty=pen, intervals_per_phase=intervals_per_phase or 60,
        search_intervals_per_phase=30, **common,
    )
