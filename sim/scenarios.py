"""Scenarios: wind + plant options + sensors + faults + duration + seed.

A ``Scenario`` is frozen data; ``Scenario.build()`` realizes it into a
``World`` (wind field, truth plant, sensor suite, fault schedule) for one run.
Scenarios load from TOML with validation: an unknown or misspelled key is an
error naming it (with its table), never a silent default. Layout::

    name = "my-case"
    description = "..."
    duration_s = 600.0
    seed = 1
    x0 = [40.0, 40.0, 0.0, 0.0]

    [wind.profile]          # magnus_mpc.site.WindProfile fields
    speed_m_s = 10.0
    [wind.turbulence]       # sim.wind.TurbulenceConfig fields
    intensity = 0.1
    [[wind.events]]         # sim.wind.WindEvent fields
    kind = "eog"
    t_start_s = 300.0

    [plant]                 # sim.truth.TruthConfig switches
    added_mass = true
    [plant.winch]           # WinchDriveParams (also [plant.spin], [plant.rope], [plant.plant])
    F_max_N = 55000.0

    [sensors.gnss_pos]      # sim.sensors.SensorSpec fields, per channel
    rate_hz = 5.0

    [[faults]]              # sim.faults.Fault fields
    component = "gnss_pos"
    kind = "dropout"
    start_s = 100.0
    end_s = 110.0

Built-ins (``BUILTIN``): ``calm`` (the study's uniform 10 m/s), ``turbulent-10``,
``turbulent-18``, ``sheared``, ``gusty``, ``sloped+15``, ``sloped-15``,
``sensor-faults`` and ``actuator-faults``. All fly the full truth plant and the
default sensors.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from magnus_mpc.params import check_range, check_types, load_toml_section, unknown_keys_message
from magnus_mpc.site import WindProfile
from sim.faults import Fault, FaultSchedule
from sim.sensors import SensorConfig, SensorSuite
from sim.truth import TruthConfig, TruthPlant
from sim.wind import TurbulenceConfig, WindConfig, WindEvent, WindField

__all__ = ["BUILTIN", "Scenario", "World", "get_scenario", "load_scenario"]


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a closed-loop run except the controller and estimator.

    Attributes
    ----------
    name : str
        Identifier.
    description : str
        One line for listings.
    wind : WindConfig
        Mean profile, turbulence and events.
    plant : TruthConfig
        Effects of the truth plant and its integration settings.
    sensors : SensorConfig
        Sensor specifications.
    faults : tuple of Fault
        Scheduled faults.
    duration_s : float
        Length of the run, s (> 0).
    seed : int
        Seed of every random process of the run (>= 0).
    x0 : tuple of float
        Initial ABM state ``[x, z, vx, vz]`` (m, m, m/s, m/s) of the heuristic
        controllers' runs. The MPC's runs (``magnus-mpc simulate``, campaigns) start on
        its reference cycle's first point instead: it tracks that cycle.
    """

    name: str
    description: str = ""
    wind: WindConfig = field(default_factory=WindConfig)
    plant: TruthConfig = field(default_factory=TruthConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    faults: tuple[Fault, ...] = ()
    duration_s: float = 600.0
    seed: int = 0
    x0: tuple[float, float, float, float] = (40.0, 40.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        o = f"Scenario {self.name!r}"
        check_types(self)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("Scenario.name must be a non-empty string")
        check_range(o, "duration_s", self.duration_s, 0.0, 1e6, lo_open=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or \
                self.seed < 0:
            raise ValueError(f"{o}: seed must be a whole number >= 0, got {self.seed!r}")
        object.__setattr__(self, "faults", tuple(self.faults))
        try:
            x0 = tuple(float(v) for v in self.x0)
        except (TypeError, ValueError):
            raise ValueError(f"{o}: x0 must be 4 finite numbers with z > 0, got "
                             f"{self.x0!r}") from None
        if len(x0) != 4 or not all(math.isfinite(v) for v in x0) or x0[1] <= 0.0:
            raise ValueError(f"{o}: x0 must be 4 finite numbers with z > 0, got {self.x0!r}")
        object.__setattr__(self, "x0", x0)
        for i, ev in enumerate(self.wind.events):
            if ev.t_end_s > self.duration_s:
                raise ValueError(f"{o}: wind event {i} ({ev.kind}) spans [{ev.t_start_s:g}, "
                                 f"{ev.t_end_s:g}] s, outside the run [0, {self.duration_s:g}] s"
                                 + self._too_short_hint())
        try:
            FaultSchedule(self.faults).check_within(self.duration_s)
        except ValueError as e:
            raise ValueError(f"{o}: {e}{self._too_short_hint()}") from None

    def _too_short_hint(self) -> str:
        """What to do about a run that ends before the scenario's events or faults: fly it
        longer than the last of them, or a copy of the scenario with them moved."""
        late = max([ev.t_end_s for ev in self.wind.events]
                   + [f.start_s for f in self.faults], default=0.0)
        return (f"; fly it for more than {late:g} s, or write the scenario to a file "
                f"(sim.scenarios.load_scenario({self.name!r}).to_toml('{self.name}.toml')), "
                f"move or drop the events and faults there and fly that file")

    def with_(self, **changes: Any) -> Scenario:
        """A copy with some attributes replaced (``duration_s``, ``seed``, ...)."""
        from dataclasses import replace

        return replace(self, **changes)

    def build(self, seed: int | None = None) -> World:
        """Realize the scenario: wind field, plant, sensors, faults (seed default ``self.seed``).

        The wind field is drawn for ``duration_s``: the same seed over a different
        duration is a different field (``with_(duration_s=...)`` first for a shorter run).
        """
        seed = self.seed if seed is None else seed
        ss = np.random.SeedSequence(seed)
        s_wind, s_sens = ss.spawn(2)
        wind = WindField(self.wind, self.duration_s, np.random.default_rng(s_wind))
        plant = TruthPlant(config=self.plant)
        faults = FaultSchedule(self.faults)
        sensors = SensorSuite(self.sensors, wind, np.random.default_rng(s_sens), faults)
        return World(self, wind, plant, sensors, faults, seed)

    # ----- TOML ------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], name: str | None = None) -> Scenario:
        """Build from a TOML-shaped mapping (see the module docstring)."""
        top = ("name", "description", "wind", "plant", "sensors", "faults", "duration_s",
               "seed", "x0")
        _check_keys("scenario", data, top)
        kw: dict[str, Any] = {k: data[k] for k in ("description", "duration_s", "seed", "x0")
                              if k in data}
        kw["name"] = data.get("name", name or "scenario")
        if "wind" in data:
            kw["wind"] = _wind_from(_table("wind", data["wind"]))
        if "plant" in data:
            kw["plant"] = TruthConfig.from_dict(_table("plant", data["plant"]))
        if "sensors" in data:
            kw["sensors"] = SensorConfig.from_dict(_table("sensors", data["sensors"]))
        if "faults" in data:
            if not isinstance(data["faults"], list):
                raise ValueError("faults must be an array of tables [[faults]]")
            kw["faults"] = tuple(Fault.from_dict(_table(f"faults[{i}]", f))
                                 for i, f in enumerate(data["faults"]))
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """TOML-shaped mapping that ``from_dict`` reads back to an equal scenario."""

        def clean(d: dict[str, Any]) -> dict[str, Any]:
            return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()
                    if v is not None}

        w = self.wind
        wind: dict[str, Any] = {"profile": clean(asdict(w.profile)),
                                "turbulence": clean(asdict(w.turbulence))}
        if w.events:
            wind["events"] = [clean(asdict(e)) for e in w.events]
        pl = self.plant
        plant: dict[str, Any] = {k: getattr(pl, k) for k in TruthConfig.SWITCHES}
        for k in ("winch", "spin", "rope", "plant"):
            plant[k] = clean(asdict(getattr(pl, k)))
        sensors: dict[str, Any] = {n: clean(asdict(sp)) for n, sp in self.sensors.specs.items()}
        sensors["anemometer_x_m"] = self.sensors.anemometer_x_m
        sensors["anemometer_z_m"] = self.sensors.anemometer_z_m
        out: dict[str, Any] = {"name": self.name, "description": self.description,
                               "duration_s": self.duration_s, "seed": int(self.seed),
                               "x0": list(self.x0), "wind": wind, "plant": plant,
                               "sensors": sensors}
        if self.faults:
            out["faults"] = [asdict(f) for f in self.faults]
        return out

    def to_toml(self, path: str | Path | None = None) -> str:
        """TOML text of the scenario; also written atomically to ``path`` if given."""
        import tomli_w

        text = tomli_w.dumps(self.to_dict())
        if path is not None:
            p = Path(path)
            tmp = p.with_name(f".{p.name}.tmp")
            tmp.write_text(text)
            tmp.replace(p)
        return text

    @classmethod
    def from_toml(cls, source: str | Path) -> Scenario:
        """Load from a TOML file path or TOML text."""
        is_path = isinstance(source, Path) or "\n" not in str(source)
        name = Path(source).stem if is_path else None
        data = load_toml_section(source)
        try:
            return cls.from_dict(data, name=name)
        except ValueError as e:  # name the file, as ``--config`` errors do
            if not is_path or str(source) in str(e):
                raise
            raise ValueError(f"{source}: {e}") from None


@dataclass
class World:
    """A realized scenario: the pieces of one run (stateful; build one per run).

    Attributes
    ----------
    scenario : Scenario
        What it was built from.
    wind : WindField
        The run's wind field.
    plant : TruthPlant
        The truth plant (not yet reset).
    sensors : SensorSuite
        The sensors, reading ``plant`` and ``wind``.
    faults : FaultSchedule
        Sensor and actuator faults.
    seed : int or None
        The seed the random processes were drawn with (``Scenario.build`` sets it; not
        necessarily ``scenario.seed``); ``None`` for a world put together by hand.
    """

    scenario: Scenario
    wind: WindField
    plant: TruthPlant
    sensors: SensorSuite
    faults: FaultSchedule
    seed: int | None = None


def _table(where: str, v: Any) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ValueError(f"{where} must be a table, got {v!r}")
    return v


def _check_keys(where: str, data: dict[str, Any], allowed: tuple[str, ...] | set[str]) -> None:
    bad = sorted(set(data) - set(allowed))
    if bad:
        raise ValueError(unknown_keys_message(where, bad, allowed))


def _wind_from(data: dict[str, Any]) -> WindConfig:
    _check_keys("wind", data, ("profile", "turbulence", "events"))
    kw: dict[str, Any] = {}
    if "profile" in data:
        tab = _table("wind.profile", data["profile"])
        _check_keys("wind.profile", tab, {f.name for f in fields(WindProfile)})
        check_types(WindProfile, tab)  # WindProfile checks no types itself
        kw["profile"] = WindProfile(**tab)
    if "turbulence" in data:
        tab = _table("wind.turbulence", data["turbulence"])
        _check_keys("wind.turbulence", tab, {f.name for f in fields(TurbulenceConfig)})
        kw["turbulence"] = TurbulenceConfig(**tab)
    if "events" in data:
        if not isinstance(data["events"], list):
            raise ValueError("wind.events must be an array of tables [[wind.events]]")
        evs = []
        for i, e in enumerate(data["events"]):
            tab = _table(f"wind.events[{i}]", e)
            _check_keys(f"wind.events[{i}]", tab, {f.name for f in fields(WindEvent)})
            evs.append(WindEvent(**tab))
        kw["events"] = tuple(evs)
    return WindConfig(**kw)


# ----- built-ins -------------------------------------------------------------------------------
def _builtins() -> dict[str, Scenario]:
    calm = WindProfile(10.0)
    t10 = TurbulenceConfig(intensity=0.10)
    out = [
        Scenario("calm", "the study's conditions: uniform 10 m/s horizontal wind, no turbulence",
                 WindConfig(calm)),
        Scenario("turbulent-10", "10 m/s mean, Kaimal turbulence, intensity 10 %",
                 WindConfig(calm, t10), seed=10),
        Scenario("turbulent-18", "18 m/s mean, Kaimal turbulence, intensity 12.7 % "
                 "(IEC NTM class C at 18 m/s)",
                 WindConfig(WindProfile(18.0), TurbulenceConfig(intensity=0.127)), seed=18),
        Scenario("sheared", "power-law shear (alpha 0.2, 10 m/s at 100 m), intensity 8 %",
                 WindConfig(WindProfile(10.0, kind="power", alpha=0.2, z_ref_m=100.0),
                            TurbulenceConfig(intensity=0.08)), seed=3),
        Scenario("gusty", "turbulent-10 with an IEC extreme operating gust at 300 s and a "
                 "3 m/s vertical 1-cosine gust at 450 s",
                 WindConfig(calm, t10, (WindEvent("eog", 300.0, 10.5),
                                        WindEvent("gust", 450.0, 8.0, 3.0,
                                                  component="vertical"))), seed=4),
        Scenario("sloped+15", "uniform 10 m/s tilted 15 deg upward (the study's sloped case)",
                 WindConfig(WindProfile(10.0, slope_deg=15.0))),
        Scenario("sloped-15", "uniform 10 m/s tilted 15 deg downward",
                 WindConfig(WindProfile(10.0, slope_deg=-15.0))),
        Scenario("sensor-faults", "turbulent-10 with GNSS dropout, stuck anemometer, load-cell "
                 "bias, encoder-speed drift and tachometer noise",
                 WindConfig(calm, t10), faults=(
                     Fault("gnss_pos", "dropout", 100.0, 110.0),
                     Fault("gnss_vel", "dropout", 100.0, 110.0),
                     Fault("anemometer", "stuck", 150.0, 250.0),
                     Fault("load_cell", "bias", 200.0, 300.0, 2000.0),
                     Fault("winch_speed", "drift", 350.0, 400.0, 0.01),
                     Fault("tachometer", "noise", 420.0, 480.0, 20.0),
                 ), seed=8),
        Scenario("actuator-faults", "turbulent-10 with a winch force cap, a 20 s spin-drive "
                 "failure and a rope snag",
                 WindConfig(calm, t10), faults=(
                     Fault("winch", "force_cap", 150.0, 200.0, 20_000.0),
                     Fault("spin_drive", "failure", 320.0, 340.0, 0.0),
                     Fault("rope", "snag", 450.0, 455.0, 5000.0),
                 ), seed=9),
    ]
    return {s.name: s for s in out}


#: Built-in scenarios by name (read-only).
BUILTIN: Mapping[str, Scenario] = MappingProxyType(_builtins())


def get_scenario(name: str) -> Scenario:
    """A built-in scenario by name; an unknown name is an error listing the known ones."""
    try:
        return BUILTIN[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; built-ins: {', '.join(BUILTIN)}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in by name, or a scenario TOML file by path."""
    s = str(name_or_path)
    if s in BUILTIN:
        return BUILTIN[s]
    if s.endswith(".toml") or Path(s).exists():
        return Scenario.from_toml(Path(s))
    return get_scenario(s)
