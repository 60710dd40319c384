"""Sensors: what the estimator gets to see of the world.

Each channel of ``magnus_mpc.measurements.CHANNELS`` samples the truth plant at
its own rate, adds its bias and Gaussian noise, rounds to its resolution and
delivers the ``Measurement`` (stamped with the sampling time) after its
latency. A missing sample (dropout fault, or simply no sample due at this step)
is absent from the output, never zero. All randomness comes from the
``numpy.random.Generator`` passed in (one independent child stream per channel,
so a fault on one channel does not change the noise of the others).

Default specifications and their reasoning (``DEFAULT_SPECS``):

- ``gnss_pos``: RTK GNSS on the ABM, 10 Hz, noise 0.02 m horizontal / 0.04 m
  vertical (RTK fixed solutions: ~1 cm + 1 ppm horizontal, about twice that
  vertically; doubled for an airborne antenna's multipath), 50 ms latency
  (receiver output delay at 10 Hz plus the radio link to the ground).
- ``gnss_vel``: the same receiver's Doppler velocity, 10 Hz, 0.03 / 0.05 m/s, 50 ms.
- ``winch_length``: drum encoder, 50 Hz, 1 mm resolution and 2 mm noise (a
  4096-count encoder on a ~3 m drum circumference plus rope-layer effects), no latency.
- ``winch_speed``: differentiated encoder, 50 Hz, 0.02 m/s noise, no latency.
- ``load_cell``: winch load cell, 50 Hz, 50 N noise and a 100 N bias (0.05 % and
  0.1 % of a 100 kN full scale: a typical calibration offset), no latency.
- ``tachometer``: cylinder spin, 20 Hz, 0.05 rad/s noise, 50 ms latency (radio link).
- ``anemometer``: ultrasonic anemometer on a 10 m mast 50 m upwind of the winch
  (``x = -50 m``: out of the machine's wake), 10 Hz, 0.1 m/s noise per component.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, fields, replace

import numpy as np

from magnus_mpc.measurements import (
    ANEMOMETER,
    CHANNELS,
    GNSS_POS,
    GNSS_VEL,
    LOAD_CELL,
    TACHOMETER,
    WINCH_LENGTH,
    WINCH_SPEED,
    Measurement,
)
from magnus_mpc.params import check_range, check_types
from sim.faults import FaultSchedule
from sim.truth import TRUTH_OUTPUTS

__all__ = ["DEFAULT_SPECS", "SensorConfig", "SensorSpec", "SensorSuite"]

_EPS_T = 1e-9
_NOISE_BLOCK = 1024


@dataclass(frozen=True)
class SensorSpec:
    """Specification of one channel (units: the channel's, see ``CHANNELS``).

    Attributes
    ----------
    rate_hz : float
        Sampling rate, Hz (> 0).
    noise_std : tuple of float
        Standard deviation of the white Gaussian noise, per component (>= 0).
    bias : tuple of float
        Constant offset, per component.
    latency_s : float
        Delay between sampling and delivery, s (>= 0).
    resolution : float
        Quantization step (0 = none).
    enabled : bool
        Whether the channel exists in this run.
    """

    rate_hz: float
    noise_std: tuple[float, ...]
    bias: tuple[float, ...]
    latency_s: float = 0.0
    resolution: float = 0.0
    enabled: bool = True

    def __post_init__(self) -> None:
        o = "SensorSpec"
        check_types(self)
        check_range(o, "rate_hz", self.rate_hz, 0.0, 10_000.0, lo_open=True)
        object.__setattr__(self, "noise_std", tuple(float(v) for v in self.noise_std))
        object.__setattr__(self, "bias", tuple(float(v) for v in self.bias))
        for v in self.noise_std:
            check_range(o, "noise_std", v, 0.0, 1e6)
        for v in self.bias:
            check_range(o, "bias", v, -1e6, 1e6)
        check_range(o, "latency_s", self.latency_s, 0.0, 10.0)
        check_range(o, "resolution", self.resolution, 0.0, 1e3)
        if not isinstance(self.enabled, bool):
            raise ValueError(f"SensorSpec.enabled must be true or false, got {self.enabled!r}")


DEFAULT_SPECS: dict[str, SensorSpec] = {
    GNSS_POS: SensorSpec(10.0, (0.02, 0.04), (0.0, 0.0), latency_s=0.05),
    GNSS_VEL: SensorSpec(10.0, (0.03, 0.05), (0.0, 0.0), latency_s=0.05),
    WINCH_LENGTH: SensorSpec(50.0, (0.002,), (0.0,), resolution=0.001),
    WINCH_SPEED: SensorSpec(50.0, (0.02,), (0.0,)),
    LOAD_CELL: SensorSpec(50.0, (50.0,), (100.0,)),
    TACHOMETER: SensorSpec(20.0, (0.05,), (0.0,), latency_s=0.05),
    ANEMOMETER: SensorSpec(10.0, (0.1, 0.1), (0.0, 0.0)),
}


@dataclass(frozen=True)
class SensorConfig:
    """Specifications of all channels and where the anemometer stands.

    Attributes
    ----------
    specs : dict
        ``{channel: SensorSpec}`` for every channel of ``CHANNELS`` (missing ones take
        ``DEFAULT_SPECS``).
    anemometer_x_m, anemometer_z_m : float
        Position of the ground anemometer, m (default 50 m upwind, 10 m mast).
    """

    specs: dict[str, SensorSpec] = field(default_factory=lambda: dict(DEFAULT_SPECS))
    anemometer_x_m: float = -50.0
    anemometer_z_m: float = 10.0

    def __post_init__(self) -> None:
        check_types(self)
        bad = sorted(set(self.specs) - set(CHANNELS))
        if bad:
            raise ValueError(f"SensorConfig: unknown sensor(s) {', '.join(bad)}; sensors: "
                             f"{', '.join(CHANNELS)}")
        full = {**DEFAULT_SPECS, **self.specs}
        for name, spec in full.items():
            dim = CHANNELS[name].dim
            if len(spec.noise_std) != dim or len(spec.bias) != dim:
                raise ValueError(f"SensorConfig.{name}: noise_std and bias need {dim} "
                                 f"value(s) {CHANNELS[name].components}")
        object.__setattr__(self, "specs", full)
        check_range("SensorConfig", "anemometer_x_m", self.anemometer_x_m, -1e5, 1e5)
        check_range("SensorConfig", "anemometer_z_m", self.anemometer_z_m, 0.0, 1e4)

    @classmethod
    def from_dict(cls, data: dict) -> SensorConfig:
        """Build from ``{channel: {field: value}, "anemometer_x_m": ..., ...}``.

        A channel's table overrides only the fields it names; an unknown channel or field
        is an error naming it. Scalars are accepted for one-component noise and bias.
        """
        top = {"anemometer_x_m", "anemometer_z_m"}
        bad = sorted(set(data) - set(CHANNELS) - top)
        if bad:
            raise ValueError(f"sensors: unknown key(s) {', '.join(bad)}; allowed keys: "
                             f"{', '.join([*CHANNELS, *sorted(top)])}")
        specs = {}
        allowed = {f.name for f in fields(SensorSpec)}
        for name in CHANNELS:
            if name not in data:
                continue
            tab = data[name]
            if not isinstance(tab, dict):
                raise ValueError(f"sensors.{name} must be a table")
            wrong = sorted(set(tab) - allowed)
            if wrong:
                raise ValueError(f"sensors.{name}: unknown key(s) {', '.join(wrong)}; "
                                 f"allowed keys: {', '.join(sorted(allowed))}")
            kw = dict(tab)
            for k in ("noise_std", "bias"):
                if k in kw and not isinstance(kw[k], (list, tuple)):
                    kw[k] = (kw[k],) * CHANNELS[name].dim
            check_types(SensorSpec, kw, owner=f"sensors.{name}")
            try:
                specs[name] = replace(DEFAULT_SPECS[name], **kw)
            except ValueError as exc:  # a range error names the field, this the channel
                raise ValueError(f"sensors.{name}: {exc}") from None
        return cls(specs, **{k: data[k] for k in top if k in data})


_I_T = {k: i for i, k in enumerate(TRUTH_OUTPUTS)}
_SOURCES: dict[str, tuple[str, int]] = {
    GNSS_POS: ("X", 0), GNSS_VEL: ("X", 2), WINCH_LENGTH: ("y", _I_T["L_paid"]),
    WINCH_SPEED: ("y", _I_T["v_d"]), LOAD_CELL: ("y", _I_T["F_winch"]),
    TACHOMETER: ("y", _I_T["w_cyl"]), ANEMOMETER: ("wind", 0),
}


# (bound once: no attribute lookups in the hot loop)
_new, _setattr = object.__new__, object.__setattr__


def _measurement(sensor: str, t: float, value: np.ndarray) -> Measurement:
    """A ``Measurement`` from values this module already shaped (read-only float arrays of
    the channel's dimension): skips the public constructor's checks in the hot loop."""
    m = _new(Measurement)
    _setattr(m, "sensor", sensor)
    _setattr(m, "t", t)
    _setattr(m, "value", value)
    return m


class _Channel:
    """Runtime state of one channel."""

    __slots__ = ("bias", "dim", "faults", "last", "latency", "name", "next_t", "noise",
                 "noise_std", "period", "res", "rng", "src")

    def __init__(self, name: str, spec: SensorSpec, faults: FaultSchedule,
                 rng: np.random.Generator) -> None:
        self.name = name
        self.dim = CHANNELS[name].dim
        self.period = 1.0 / spec.rate_hz
        self.noise_std = spec.noise_std
        self.bias = spec.bias
        # where the truth comes from: ("X", i0) state slice, ("y", i) output, ("wind", 0)
        self.src = _SOURCES[name]
        self.latency = spec.latency_s
        self.res = spec.resolution
        self.faults = faults.for_component(name)
        self.rng = rng
        # the noise of the next samples, drawn from the stream in blocks
        self.noise: Iterator[list[float]] = self._block()
        self.next_t = 0.0
        self.last: np.ndarray | None = None

    def draw(self) -> list[float]:
        """The next sample's standard normal noise, one value per component."""
        n = next(self.noise, None)
        if n is None:
            self.noise = self._block()
            n = next(self.noise)
        return n

    def _block(self) -> Iterator[list[float]]:
        return iter(self.rng.standard_normal((_NOISE_BLOCK, self.dim)).tolist())


class SensorSuite:
    """All sensors of a run.

    Parameters
    ----------
    config
        Channel specifications (default ``SensorConfig()``).
    wind
        The run's ``sim.wind.WindField`` (read by the anemometer); ``None`` disables the
        anemometer.
    rng
        Generator or seed: the only source of noise.
    faults
        Sensor faults of the run (actuator faults in it are ignored here).
    """

    def __init__(self, config: SensorConfig | None = None, wind: object | None = None,
                 rng: np.random.Generator | int | None = 0,
                 faults: FaultSchedule | None = None) -> None:
        self.config = config if config is not None else SensorConfig()
        self.wind = wind
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.faults = faults if faults is not None else FaultSchedule()
        names = list(CHANNELS)
        children = gen.spawn(len(names))
        self._channels = [
            _Channel(n, self.config.specs[n], self.faults, g)
            for n, g in zip(names, children, strict=True)
            if self.config.specs[n].enabled and not (n == ANEMOMETER and wind is None)
        ]
        # deliveries not yet due: a heap of (delivery time s, push order, measurement)
        self._pending: list[tuple[float, int, Measurement]] = []
        self._n_delayed = 0
        self.reset()

    @property
    def channels(self) -> tuple[str, ...]:
        """Names of the channels that produce samples in this run."""
        return tuple(c.name for c in self._channels)

    def reset(self, t0: float = 0.0) -> None:
        """First samples of every channel at ``t0`` (s); pending deliveries are dropped."""
        for c in self._channels:
            c.next_t = t0
            c.last = None
        self._pending.clear()
        self._t_next = t0

    def _sample(self, c: _Channel, t: float, X: np.ndarray, y: np.ndarray) -> Measurement | None:
        noise_k = 1.0
        offset = 0.0
        stuck = False
        for f in c.faults:
            if not (f.start_s <= t < f.end_s):
                continue
            if f.kind == "dropout":
                c.draw()  # keep the noise stream aligned with a fault-free run
                return None
            if f.kind == "stuck":
                stuck = True
            elif f.kind == "bias":
                offset += f.magnitude
            elif f.kind == "drift":
                offset += f.magnitude * (t - f.start_s)
            else:
                noise_k *= f.magnitude
        n = c.draw()
        if stuck and c.last is not None:
            return _measurement(c.name, t, c.last)
        kind, i = c.src
        b, s = c.bias, c.noise_std
        if kind == "y":
            vals = [float(y[i]) + b[0] + noise_k * s[0] * n[0] + offset]
        else:
            if kind == "X":
                a0, a1 = float(X[i]), float(X[i + 1])
            else:
                cfg = self.config
                a0, a1 = self.wind.sample_point(  # type: ignore[union-attr]
                    cfg.anemometer_x_m, cfg.anemometer_z_m, t)
            vals = [a0 + b[0] + noise_k * s[0] * n[0] + offset,
                    a1 + b[1] + noise_k * s[1] * n[1] + offset]
        if c.res > 0.0:
            vals = [round(v / c.res) * c.res for v in vals]
        v = np.array(vals)
        v.setflags(write=False)
        c.last = v
        return _measurement(c.name, t, v)

    def step(self, t: float, plant: object) -> list[Measurement]:
        """Samples due at time ``t`` (s) and deliveries whose latency has passed.

        ``plant`` is a ``sim.truth.TruthPlant`` (its ``X`` and ``y`` at time ``t``).
        Returns the measurements that *arrive* at ``t`` (possibly none), in sampling order.
        """
        if t + _EPS_T < self._t_next:
            return []
        t = float(t)
        t_due = t + _EPS_T
        X, y = plant.X, plant.y  # type: ignore[attr-defined]
        out: list[Measurement] = []
        pending = self._pending
        nxt = math.inf
        for c in self._channels:
            c_next = c.next_t
            if t_due >= c_next:
                m = self._sample(c, t, X, y)
                c_next += c.period
                if c_next <= t_due:  # plant slower than the sensor: skip ahead
                    c_next = t + c.period
                c.next_t = c_next
                if m is not None:
                    if c.latency > 0.0:
                        # (delivery time, push order): pops in the order of a stable
                        # sort of the deliveries by time
                        self._n_delayed += 1
                        heapq.heappush(pending, (t + c.latency, self._n_delayed, m))
                    else:
                        out.append(m)
            if c_next < nxt:
                nxt = c_next
        if pending:
            while pending and pending[0][0] <= t_due:
                out.append(heapq.heappop(pending)[2])
            if pending and pending[0][0] < nxt:
                nxt = pending[0][0]
        self._t_next = nxt
        return out
