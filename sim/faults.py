"""Faults are data: a schedule of (component, kind, start, end, magnitude).

Components and the kinds each accepts (``FAULT_KINDS``):

- every sensor channel of ``magnus_mpc.measurements.CHANNELS`` (``gnss_pos``,
  ``gnss_vel``, ``winch_length``, ``winch_speed``, ``load_cell``, ``tachometer``,
  ``anemometer``):
  ``dropout`` (no sample is produced), ``stuck`` (the last good value repeats),
  ``bias`` (``magnitude`` added to every component, channel units), ``drift``
  (``magnitude * (t - start)`` added, channel units per s), ``noise``
  (noise standard deviation multiplied by ``magnitude`` >= 0);
- ``winch``: ``force_cap`` (the drive delivers at most ``magnitude`` N);
- ``spin_drive``: ``failure`` (the drive follows ``magnitude`` times the command,
  in [0, 1]; 0 = dead drive, the cylinder spins down);
- ``rope``: ``snag`` (a force step of ``magnitude`` N pulls the ABM along the rope,
  unseen by the winch's load cell).

An unknown component or kind, or a kind the component does not have, is an error
naming it: no fault silently does nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from magnus_mpc.measurements import CHANNELS
from magnus_mpc.params import check_range, check_types, unknown_keys_message

__all__ = ["ACTUATOR_FAULTS", "FAULT_KINDS", "SENSOR_FAULT_KINDS", "Fault", "FaultSchedule"]

SENSOR_FAULT_KINDS: tuple[str, ...] = ("dropout", "stuck", "bias", "drift", "noise")
ACTUATOR_FAULTS: dict[str, tuple[str, ...]] = {
    "winch": ("force_cap",),
    "spin_drive": ("failure",),
    "rope": ("snag",),
}
FAULT_KINDS: dict[str, tuple[str, ...]] = {
    **{c: SENSOR_FAULT_KINDS for c in CHANNELS},
    **ACTUATOR_FAULTS,
}


@dataclass(frozen=True)
class Fault:
    """One scheduled fault.

    Attributes
    ----------
    component : str
        A key of ``FAULT_KINDS``.
    kind : str
        One of ``FAULT_KINDS[component]``.
    start_s : float
        Onset, s (>= 0).
    end_s : float
        End, s (> ``start_s``; ``inf`` = until the end of the run).
    magnitude : float
        Size of the fault in the unit its kind states (see the module docstring).
    """

    component: str
    kind: str
    start_s: float
    end_s: float = math.inf
    magnitude: float = 0.0

    def __post_init__(self) -> None:
        check_types(self)
        kinds = FAULT_KINDS.get(self.component)
        if kinds is None:
            raise ValueError(f"Fault.component = {self.component!r} does not exist; components: "
                             f"{', '.join(FAULT_KINDS)}")
        if self.kind not in kinds:
            raise ValueError(f"Fault.kind = {self.kind!r} is not a fault of "
                             f"{self.component!r}; kinds: {', '.join(kinds)}")
        check_range("Fault", "start_s", self.start_s, 0.0, 1e7)
        check_range("Fault", "end_s", self.end_s, self.start_s, math.inf, lo_open=True,
                    allow_inf=True)
        check_range("Fault", "magnitude", self.magnitude, -1e7, 1e7)
        if self.kind in ("noise", "force_cap", "snag"):
            check_range(f"Fault({self.component}.{self.kind})", "magnitude", self.magnitude,
                        0.0, 1e7)
        if self.kind == "failure":
            check_range(f"Fault({self.component}.{self.kind})", "magnitude", self.magnitude,
                        0.0, 1.0)

    def active(self, t: float) -> bool:
        """Whether the fault acts at time ``t`` (s): ``start_s <= t < end_s``."""
        return self.start_s <= t < self.end_s

    @classmethod
    def from_dict(cls, data: dict) -> Fault:
        """Build from a mapping with the attribute names; an unknown key is an error naming it."""
        allowed = ("component", "kind", "start_s", "end_s", "magnitude")
        bad = sorted(set(data) - set(allowed))
        if bad:
            raise ValueError(unknown_keys_message("fault", bad, allowed))
        missing = [k for k in ("component", "kind", "start_s") if k not in data]
        if missing:
            raise ValueError(f"fault: missing key(s) {', '.join(missing)}")
        return cls(**data)


class FaultSchedule:
    """The faults of a run, queried by the sensors and applied to the plant.

    Parameters
    ----------
    faults
        The scheduled faults (any order; overlapping faults of a channel combine:
        biases and drifts add, noise factors multiply, dropout and stuck win).
    """

    def __init__(self, faults: tuple[Fault, ...] | list[Fault] = ()) -> None:
        self.faults = tuple(faults)
        for f in self.faults:
            if not isinstance(f, Fault):
                raise ValueError(f"FaultSchedule: expected Fault objects, got {f!r}")
        self._by_comp: dict[str, tuple[Fault, ...]] = {}
        for f in self.faults:
            self._by_comp[f.component] = (*self._by_comp.get(f.component, ()), f)
        self._actuator = tuple(f for f in self.faults if f.component in ACTUATOR_FAULTS)

    def __bool__(self) -> bool:
        return bool(self.faults)

    @property
    def has_actuator_faults(self) -> bool:
        """Whether any fault acts on the winch, the spin drive or the rope."""
        return bool(self._actuator)

    def for_component(self, component: str) -> tuple[Fault, ...]:
        """Faults scheduled on ``component`` (possibly none)."""
        return self._by_comp.get(component, ())

    def check_within(self, duration_s: float) -> None:
        """Raise ``ValueError`` if a fault starts at or after the end of a run of ``duration_s``."""
        for i, f in enumerate(self.faults):
            if f.start_s >= duration_s:
                raise ValueError(f"fault {i} ({f.component}.{f.kind}) starts at {f.start_s:g} s,"
                                 f" outside the run [0, {duration_s:g}) s")

    def actuator_inputs(self, t: float) -> tuple[float, float, float]:
        """``(force cap N, spin factor, snag force N)`` in effect at time ``t`` (s)."""
        cap, spin, snag = math.inf, 1.0, 0.0
        for f in self._actuator:
            if f.start_s <= t < f.end_s:
                if f.kind == "force_cap":
                    cap = min(cap, f.magnitude)
                elif f.kind == "failure":
                    spin *= f.magnitude
                else:
                    snag += f.magnitude
        return cap, spin, snag

    def apply_to_plant(self, t: float, plant: object) -> None:
        """Set the plant's fault inputs (``force_cap_N``, ``spin_factor``, ``snag_force_N``)."""
        if self._actuator:
            cap, spin, snag = self.actuator_inputs(t)
            plant.force_cap_N = cap  # type: ignore[attr-defined]
            plant.spin_factor = spin  # type: ignore[attr-defined]
            plant.snag_force_N = snag  # type: ignore[attr-defined]
