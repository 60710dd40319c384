"""Figures of merit of a run, judged at the plant's rate.

Average power is taken over *whole* pumping cycles only (from the first start
of a reel-out phase to the last one), so a partial cycle at either end of a
run neither inflates nor deflates it. Every limit gets the time spent beyond
it and the worst excess, from the plant-rate samples.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from magnus_mpc.params import Limits

__all__ = ["LIMIT_UNITS", "LimitViolation", "Metrics", "compute_metrics", "cycle_starts",
           "winch_energy"]

#: Unit of each limit's quantity (``Metrics.violations`` keys; ``""``: dimensionless).
LIMIT_UNITS: dict[str, str] = {
    "altitude_min": "m", "rope_speed_min": "m/s", "rope_speed_max": "m/s",
    "rope_force_abm_max": "N", "winch_force_min": "N", "omega_max": "",
    "rope_length_max": "m", "spin_max": "rad/s", "winch_force_max": "N",
}


@dataclass(frozen=True)
class LimitViolation:
    """How far and how long one limit was broken.

    Attributes
    ----------
    limit : float
        The limit's value (SI unit of the quantity).
    seconds_beyond : float
        Time spent beyond the limit, s.
    worst_excess : float
        Largest amount by which the limit was exceeded (0 if never), SI unit of the quantity.
    unit : str
        The quantity's unit (``LIMIT_UNITS``).
    stretches : tuple of (float, float, float)
        Each unbroken stretch beyond the limit: ``(start s, length s, worst excess)``; the
        lengths add up to ``seconds_beyond``. Not in ``Metrics.to_dict``.
    """

    limit: float
    seconds_beyond: float
    worst_excess: float
    unit: str = ""
    stretches: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class Metrics:
    """Summary of a run (SI units).

    ``average_power_W`` and ``cycle_time_s`` are NaN when the run holds no
    complete cycle.
    """

    average_power_W: float
    energy_J: float
    whole_cycle_energy_J: float
    cycles: int
    cycle_durations_s: tuple[float, ...]
    cycle_time_s: float
    duration_s: float
    min_altitude_m: float
    max_rope_force_N: float
    max_winch_force_N: float
    rope_speed_range_m_s: tuple[float, float]
    max_rope_length_m: float
    max_omega: float
    violations: dict[str, LimitViolation] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping (NaN becomes ``None``)."""

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(w) for k, w in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(w) for w in v]
            return v

        d = asdict(self)
        for v in d["violations"].values():  # the summary's figures; stretches stay here
            del v["unit"], v["stretches"]
        return clean(d)

    def limits_seen(self) -> dict[str, Any]:
        """The extremes the run reached next to the limits: altitude (m), ABM-side rope force
        (N), rope-speed range (m/s), rope length (m), speed ratio."""
        return {"min_altitude_m": self.min_altitude_m, "max_rope_force_N": self.max_rope_force_N,
                "rope_speed_range_m_s": list(self.rope_speed_range_m_s),
                "max_rope_length_m": self.max_rope_length_m, "max_omega": self.max_omega}


def cycle_starts(
    t: np.ndarray, v_r: np.ndarray, threshold: float = 0.5, min_phase_s: float = 2.0,
    min_retract_fraction: float = 0.5,
) -> np.ndarray:
    """Sample indices where reel-out phases begin.

    A phase is reel-out once ``v_r > threshold`` and reel-in once
    ``v_r < -threshold`` (m/s, hysteresis); a phase shorter than
    ``min_phase_s`` (s) is absorbed into its neighbour, so turbulence around
    zero rope speed does not count as cycles. So is a reel-in that takes back
    less than ``min_retract_fraction`` of the rope paid out since the cycle
    began (the integral of ``v_r``): a stop-and-back in mid reel-out, e.g. while
    a fault holds the machine, is no pumping cycle (counted as one, a faulted
    run's 47 s "cycle" of mostly reel-out read 137 % of the reference's power).
    The start of a reel-out phase is the last sample before it where ``v_r``
    crossed zero upward.
    """
    v_r = np.asarray(v_r, float)
    paid = np.concatenate([[0.0], np.cumsum(0.5 * (v_r[1:] + v_r[:-1]) * np.diff(t))])
    phase = 0  # 0 unknown, +1 reel-out, -1 reel-in
    starts: list[int] = []
    first_out: int | None = None  # where the first reel-out began (before any start)
    last_switch_t = -math.inf
    appended = False  # whether the current reel-out phase opened a cycle
    for i in range(len(v_r)):
        if phase <= 0 and v_r[i] > threshold:
            short_reel_in = phase == -1 and t[i] - last_switch_t < min_phase_s
            base = starts[-1] if starts else first_out
            shallow = False
            if phase == -1 and base is not None:
                top = float(paid[base:i + 1].max())
                shallow = top - paid[i] < min_retract_fraction * (top - paid[base])
            if phase == -1 and not short_reel_in and not shallow:
                j = i
                while j > 0 and v_r[j - 1] > 0.0:
                    j -= 1
                starts.append(j)
                appended = True
            elif phase == 0:
                appended = False
                first_out = i
            phase, last_switch_t = 1, t[i]
        elif phase >= 0 and v_r[i] < -threshold:
            if phase == 1 and t[i] - last_switch_t < min_phase_s and appended:
                starts.pop()  # a reel-out blip inside a reel-in phase
                appended = False
            # a reel-in phase already under way when the run starts is no blip
            phase, last_switch_t = -1, (t[i] if phase == 1 else -math.inf)
    return np.array(starts, dtype=int)


def winch_energy(t: np.ndarray, F_rw: np.ndarray, v_r: np.ndarray) -> np.ndarray:
    """Cumulative winch energy (J) at each sample, for a force held over each step (ZOH).

    ``E[k+1] - E[k] = F_rw[k] (v_r[k] + v_r[k+1]) / 2 (t[k+1] - t[k])``.
    """
    dE = F_rw[:-1] * 0.5 * (v_r[:-1] + v_r[1:]) * np.diff(t)
    return np.concatenate([[0.0], np.cumsum(dE)])


def _violation(key: str, value: np.ndarray, limit: float, upper: bool, t: np.ndarray,
               dt: np.ndarray) -> LimitViolation:
    excess = (value - limit) if upper else (limit - value)
    beyond = excess > 0.0
    if not beyond.any():
        return LimitViolation(float(limit), 0.0, 0.0, LIMIT_UNITS[key])
    edges = np.diff(np.concatenate([[0], beyond.view(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # ends exclusive
    stretches = tuple((float(t[a]), float(np.sum(dt[a:b])), float(np.max(excess[a:b])))
                      for a, b in zip(starts, ends, strict=True))
    return LimitViolation(float(limit), float(np.sum(dt[beyond])), float(np.max(excess)),
                          LIMIT_UNITS[key], stretches)


def compute_metrics(
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    outputs: dict[str, np.ndarray],
    limits: Limits,
) -> Metrics:
    """Metrics from plant-rate samples.

    Parameters
    ----------
    t : (N,) array
        Sample times, s.
    x : (N, 4) array
        States.
    u : (N, 2) array
        Inputs applied over ``[t[k], t[k+1])``.
    outputs : dict
        Model outputs at the samples (``v_r``, ``Omega``, ``l_r``, ``F_r_abm``).
    limits : Limits
        The limits to judge against.
    """
    v_r = outputs["v_r"]
    E = winch_energy(t, u[:, 0], v_r)
    starts = cycle_starts(t, v_r)
    if len(starts) >= 2:
        t0, t1 = t[starts[0]], t[starts[-1]]
        e_whole = float(E[starts[-1]] - E[starts[0]])
        p_avg = e_whole / (t1 - t0)
        durations = tuple(float(d) for d in np.diff(t[starts]))
        cycle_time = float(np.mean(durations))
    else:
        e_whole, p_avg, durations, cycle_time = 0.0, math.nan, (), math.nan
    dt = np.diff(t, append=t[-1] if len(t) < 2 else 2 * t[-1] - t[-2])
    checks = [("altitude_min", x[:, 1], limits.z_min, False),
              ("rope_speed_min", v_r, limits.v_r_min, False),
              ("rope_speed_max", v_r, limits.v_r_max, True),
              ("rope_force_abm_max", outputs["F_r_abm"], limits.F_r_max, True),
              ("winch_force_min", u[:, 0], limits.F_rw_min, False),
              ("omega_max", outputs["Omega"], limits.omega_max, True),
              ("rope_length_max", outputs["l_r"], limits.l_r_max, True)]
    if math.isfinite(limits.w_cyl_max):
        checks.append(("spin_max", np.abs(u[:, 1]), limits.w_cyl_max, True))
    if math.isfinite(limits.F_rw_max):
        checks.append(("winch_force_max", u[:, 0], limits.F_rw_max, True))
    viol = {k: _violation(k, v, lim, upper, t, dt) for k, v, lim, upper in checks}
    return Metrics(
        average_power_W=float(p_avg),
        energy_J=float(E[-1]),
        whole_cycle_energy_J=e_whole,
        cycles=max(len(starts) - 1, 0),
        cycle_durations_s=durations,
        cycle_time_s=cycle_time,
        duration_s=float(t[-1] - t[0]),
        min_altitude_m=float(np.min(x[:, 1])),
        max_rope_force_N=float(np.max(outputs["F_r_abm"])),
        max_winch_force_N=float(np.max(u[:, 0])),
        rope_speed_range_m_s=(float(np.min(v_r)), float(np.max(v_r))),
        max_rope_length_m=float(np.max(outputs["l_r"])),
        max_omega=float(np.max(outputs["Omega"])),
        violations=viol,
    )
