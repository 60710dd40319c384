"""Measurements: the interface between the sensors (the world) and the estimator.

The estimator lives in the controller stack and must not import ``sim``; the
sensors in ``sim.sensors`` produce ``Measurement`` objects defined here. Every
channel has a name, a dimension, component names and units, listed in
``CHANNELS``.

Conventions
-----------
- ``Measurement.t`` is the time the value refers to (the sampling instant), s.
  A sensor with latency delivers the sample ``latency`` seconds later: the
  estimator receives it at a time ``>= t`` and must account for the delay.
- A missing sample (dropout, a sensor's own rate) is *absent*: no
  ``Measurement`` is produced. A value is never zero-filled or NaN-filled.
- Frame: the 2-D plane of the model, winch at the origin, ``x`` horizontal
  downwind, ``z`` up (see ``magnus_mpc.model``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ANEMOMETER",
    "CHANNELS",
    "GNSS_POS",
    "GNSS_VEL",
    "LOAD_CELL",
    "TACHOMETER",
    "WINCH_LENGTH",
    "WINCH_SPEED",
    "Channel",
    "Measurement",
]


@dataclass(frozen=True)
class Channel:
    """Description of one measurement channel.

    Attributes
    ----------
    name : str
        Channel (sensor) name, the ``Measurement.sensor`` value.
    components : tuple of str
        Names of the value's components, in order.
    units : tuple of str
        SI unit of each component.
    description : str
        What is measured, where.
    """

    name: str
    components: tuple[str, ...]
    units: tuple[str, ...]
    description: str

    @property
    def dim(self) -> int:
        """Number of components of the value."""
        return len(self.components)


#: GNSS antenna on the ABM: position ``[x, z]``, m.
GNSS_POS = "gnss_pos"
#: GNSS velocity of the ABM ``[vx, vz]``, m/s.
GNSS_VEL = "gnss_vel"
#: Winch drum encoder: rope length paid out from the drum, m (with an elastic rope
#: this is the unstretched length, not the straight-line distance to the ABM).
WINCH_LENGTH = "winch_length"
#: Winch drum encoder, differentiated: rope speed at the drum, m/s (+ = reel-out).
WINCH_SPEED = "winch_speed"
#: Load cell at the winch: rope tension at the winch, N.
LOAD_CELL = "load_cell"
#: Cylinder tachometer: spin rate, rad/s (signed as ``w_cyl``).
TACHOMETER = "tachometer"
#: Ground anemometer (10 m mast near the winch): wind ``[v_wx, v_wz]``, m/s.
ANEMOMETER = "anemometer"

CHANNELS: dict[str, Channel] = {
    c.name: c
    for c in (
        Channel(GNSS_POS, ("x", "z"), ("m", "m"), "ABM position from GNSS"),
        Channel(GNSS_VEL, ("vx", "vz"), ("m/s", "m/s"), "ABM velocity from GNSS"),
        Channel(WINCH_LENGTH, ("l_rope",), ("m",), "rope length paid out (drum encoder)"),
        Channel(WINCH_SPEED, ("v_rope",), ("m/s",), "rope speed at the drum, + = reel-out"),
        Channel(LOAD_CELL, ("F_rw",), ("N",), "rope tension at the winch"),
        Channel(TACHOMETER, ("w_cyl",), ("rad/s",), "cylinder spin rate"),
        Channel(ANEMOMETER, ("v_wx", "v_wz"), ("m/s", "m/s"),
                "wind at the ground anemometer (10 m mast)"),
    )
}


@dataclass(frozen=True)
class Measurement:
    """One time-stamped sample of one channel.

    Attributes
    ----------
    sensor : str
        Channel name, a key of ``CHANNELS``.
    t : float
        Time the value refers to (sampling instant), s.
    value : numpy.ndarray
        The sample, shape ``(CHANNELS[sensor].dim,)``, in the channel's units.
    """

    sensor: str
    t: float
    value: np.ndarray

    def __post_init__(self) -> None:
        ch = CHANNELS.get(self.sensor)
        if ch is None:
            raise ValueError(
                f"Measurement.sensor = {self.sensor!r} is not one of {', '.join(CHANNELS)}"
            )
        v = np.array(self.value, dtype=float).reshape(-1)
        if v.shape != (ch.dim,):
            raise ValueError(
                f"Measurement.value for {self.sensor!r} must have {ch.dim} component(s) "
                f"{ch.components}, got shape {np.shape(self.value)}"
            )
        v.flags.writeable = False
        object.__setattr__(self, "value", v)
        object.__setattr__(self, "t", float(self.t))
