"""Campaigns: grids and Monte-Carlo sets of independent closed-loop runs.

A ``CampaignSpec`` is frozen data: controllers x estimators x scenarios x mean
wind speeds x turbulence intensities x seeds x faults, each run ``duration_s``
long. ``CampaignSpec.runs()`` expands it into ``RunSpec`` rows with a stable
``run_id``. Seeds come from ``numpy.random.SeedSequence(entropy).spawn(n_seeds)``:
seed index ``j`` uses child ``j`` (spawn key ``(j,)``) for every controller, wind
speed and fault, so runs that differ only in the controller fly the same
turbulence realization (common random numbers). The entropy and each run's spawn
key are recorded in its row.

``run_campaign`` executes the missing runs on a local process pool (default) or a
Dask cluster (``scheduler=ADDRESS``) and rewrites the table ``results.csv`` in the
output folder atomically (temporary file, then rename) after every finished run,
so an interrupted campaign loses at most the runs in flight; running it again
skips the finished ones. ``summarize`` groups the rows over seeds and
``plot_power_vs_wind`` draws power versus mean wind speed per controller.

``sim`` does not import the CLI layer: the caller gives a ``stack_factory``
(a picklable, top-level callable ``(controller, estimator, scenario) -> Stack``
with ``controller``, ``estimator``, ``x0`` and ``reference``; called with a keyword
``settings`` (a ``magnus_mpc.settings.StackSettings``) when the grid names settings), and
optionally a
``row_extras`` callable ``(run, stack) -> dict`` whose flat values join the row.

Grid TOML (every key optional except ``controllers``; unknown keys are an error)::

    name = "power-curve"
    entropy = 20261212                 # default: drawn once and recorded in spec.json
    controllers = ["mpc", "baseline"]
    estimators = ["truth"]             # default ["truth"]
    scenarios = ["calm"]               # built-in names or TOML paths; default ["calm"]
    wind_speeds_m_s = [4.0, 8.0]       # mean speed of the profile; default: the scenario's
    turbulence_intensities = [0.1]     # default: the scenario's
    seeds = 3                          # number of seeds (>= 1), default 1
    faults = ["none", "load_cell.bias"]  # names of FAULT_CASES, default ["none"]
    duration_s = 600.0                 # simulated time of each run, s (a scenario's own
                                       # events and faults past it are left out, and the
                                       # campaign says so: ``left_out``)

    [settings.default]                 # optional: named controller-stack settings, each
    [settings.margin-1k.mpc]           # flown on every grid point and seed (tables mpc,
    force_margin_per_sigma = 1000.0    # ukf, envelope as in simulate --config; empty =
    [settings.tuned]                   # the defaults), or read from a file (relative to
    file = "mpc_tuned.toml"            # the grid file)

With more than one settings entry, ``compare_settings`` pairs every entry's runs with
the first entry's on the same grid point and seed (the same wind, the same sensor noise)
and gives the mean power difference with its 95 % confidence interval over the seeds:
the closed loop is chaotic (a small change of the controller moves single 600 s
turbulent-10 runs by up to 2-3 % of the reference's power either way), so a tuning is
judged on many seeds, never on one.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from magnus_mpc.files import mkstemp_shared
from magnus_mpc.params import (
    Limits,
    check_range,
    load_toml_section,
    toml_source_path,
    unknown_keys_message,
)
from magnus_mpc.settings import StackSettings
from sim.faults import Fault
from sim.metrics import Metrics
from sim.scenarios import Scenario, load_scenario
from sim.wind import WindEvent

__all__ = [
    "FAULT_CASES",
    "HARD_LIMIT_TOLERANCES",
    "RESULT_COLUMNS",
    "TURBULENT_BAND",
    "CampaignResult",
    "CampaignSpec",
    "RunSpec",
    "added_violations",
    "band_violations",
    "compare_settings",
    "execute_run",
    "fault_case",
    "group_key",
    "load_results",
    "plot_power_vs_wind",
    "run_campaign",
    "spec_difference",
    "summarize",
]

RESULTS_FILE = "results.csv"
COMPARISON_FILE = "comparison.csv"
SPEC_FILE = "spec.json"
SUMMARY_FILE = "summary.csv"

#: Fault cases of the grid's ``faults`` axis: name -> one-line description. Onsets are at
#: 40 % of the run (``fault_case`` builds them for a run length).
FAULT_CASES: dict[str, str] = {
    "none": "no fault",
    "gnss.dropout": "GNSS position and velocity give no sample for 10 s",
    "anemometer.stuck": "the anemometer repeats its last value for 30 s",
    "load_cell.bias": "load cell reads 2000 N high for 30 s",
    "winch_speed.drift": "encoder speed drifts by 0.01 m/s per s for 30 s",
    "tachometer.noise": "tachometer noise x20 for 30 s",
    "winch.force_cap": "winch delivers at most 20 kN for 20 s",
    "spin_drive.failure": "spin drive dead (factor 0) for 10 s",
    "rope.snag": "a 5 kN force step pulls the ABM along the rope for 5 s",
    "eog50": "IEC extreme operating gust, class I (V_ref 50 m/s: V_e1 = 0.8 x 1.4 V_ref), "
             "amplitude from the turbulence's sigma, 10.5 s",
    "overspeed": "wind beyond the operating envelope: +16 m/s ramp over 20 s, kept (26 m/s "
                 "on turbulent-10, past the supervisor's 25 m/s cut-out)",
}

#: Hard limits the fault matrix checks and the excess it tolerates (SI units of the limit).
HARD_LIMIT_TOLERANCES: dict[str, float] = {
    "altitude_min": 0.0,            # m: the ground
    "rope_force_abm_max": 1000.0,   # N: 2 % of the 50 kN rope strength
    "rope_length_max": 1.0,         # m
    "rope_speed_min": 0.1,          # m/s at the drum
    "rope_speed_max": 0.1,          # m/s at the drum
}

#: The same hard limits' tolerances in turbulent wind: the band the closed-loop issue sets
#: for ``turbulent-10`` (altitude >= 31 m, ABM rope force <= 51 kN, rope length <= 820 m,
#: drum rope speed in [-6.5, 4.5] m/s; SI units of the limit). In a gust the reference's
#: reel-out sits on the force and speed limits at once and the spin drive cannot shed
#: lift as fast as the gust adds it, so one of the two is passed; ``HARD_LIMIT_TOLERANCES``
#: stay the measure of what a fault adds over its no-fault twin, in which the wind's share
#: cancels. ``band_violations`` judges a row against these.
TURBULENT_BAND: dict[str, float] = {
    "altitude_min": 1.0,            # m
    "rope_force_abm_max": 1000.0,   # N
    "rope_length_max": 20.0,        # m
    "rope_speed_min": 0.5,          # m/s at the drum
    "rope_speed_max": 0.5,          # m/s at the drum
}


def _axis(value: Any) -> str:
    """A grid coordinate for a progress line: ``-`` where the grid has no such axis."""
    return "-" if isinstance(value, float) and math.isnan(value) else f"{value:g}" \
        if isinstance(value, float) else str(value)


def fault_case(name: str, duration_s: float) -> tuple[tuple[Fault, ...], tuple[WindEvent, ...],
                                                      float, float]:
    """Faults and wind events of the case ``name`` for a run of ``duration_s`` s.

    Returns ``(faults, wind_events, onset_s, end_s)`` (times in s; ``end_s`` is when the
    disturbance stops, the start of the recovery clock).
    """
    if name not in FAULT_CASES:
        raise ValueError(f"fault {name!r} is not one of {', '.join(FAULT_CASES)}")
    t0 = round(0.4 * duration_s, 1)
    if name == "none":
        return (), (), math.nan, math.nan
    spans = {"gnss.dropout": 10.0, "winch.force_cap": 20.0, "spin_drive.failure": 10.0,
             "rope.snag": 5.0, "eog50": 10.5, "overspeed": 20.0}
    t1 = t0 + spans.get(name, 30.0)
    if t1 > duration_s:
        raise ValueError(f"fault {name!r} needs a run longer than {t1:g} s "
                         f"(duration_s = {duration_s:g} s)")
    one = {
        "anemometer.stuck": Fault("anemometer", "stuck", t0, t1),
        "load_cell.bias": Fault("load_cell", "bias", t0, t1, 2000.0),
        "winch_speed.drift": Fault("winch_speed", "drift", t0, t1, 0.01),
        "tachometer.noise": Fault("tachometer", "noise", t0, t1, 20.0),
        "winch.force_cap": Fault("winch", "force_cap", t0, t1, 20_000.0),
        "spin_drive.failure": Fault("spin_drive", "failure", t0, t1, 0.0),
        "rope.snag": Fault("rope", "snag", t0, t1, 5000.0),
    }
    if name in one:
        return (one[name],), (), t0, t1
    if name == "gnss.dropout":
        return (Fault("gnss_pos", "dropout", t0, t1), Fault("gnss_vel", "dropout", t0, t1)), \
            (), t0, t1
    if name == "eog50":
        return (), (WindEvent("eog", t0, 10.5, v_ref_m_s=50.0),), t0, t1
    return (), (WindEvent("ramp", t0, 20.0, 16.0),), t0, duration_s  # overspeed: kept


def _float_list(where: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or not v:
        raise ValueError(f"CampaignSpec.{where} must be a non-empty list of numbers, got {v!r}")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ValueError(f"CampaignSpec.{where}: {x!r} is not a number")
        out.append(float(x))
    return tuple(out)


def _str_list(where: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, (list, tuple)) or not v or \
            not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"CampaignSpec.{where} must be a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ValueError(f"CampaignSpec.{where} lists a name twice: {list(v)!r}")
    return tuple(v)


def _settings_docs(v: Any) -> dict[str, dict[str, Any]]:
    """Checked settings documents by name (each one a ``StackSettings`` document)."""
    if not isinstance(v, dict) or not v:
        raise ValueError(f"CampaignSpec.settings must be a non-empty table of named settings "
                         f"([settings.NAME] with tables mpc, ukf, envelope, reference), got {v!r}")
    out: dict[str, dict[str, Any]] = {}
    for lab, doc in v.items():
        _check_label(lab)
        if isinstance(doc, dict) and "file" in doc:
            raise ValueError(f"settings.{lab}: file = {doc['file']!r} is read by "
                             "CampaignSpec.from_toml / from_dict, not by the constructor")
        StackSettings.from_dict(doc, f"settings.{lab}")  # a bad table or field -> ValueError
        out[lab] = json.loads(json.dumps(doc))  # plain data, as spec.json holds it
    return out


def _check_label(lab: Any) -> None:
    if not isinstance(lab, str) or not lab or lab != lab.strip() or not lab.isprintable():
        raise ValueError(f"CampaignSpec.settings: {lab!r} is not a usable name (printable, "
                         "no leading or trailing space)")


def _settings_file(label: str, doc: Any, base_dir: str | Path | None) -> Any:
    """A settings entry with its ``file`` (alone in the entry) replaced by the file's tables."""
    _check_label(label)
    if not isinstance(doc, dict) or "file" not in doc:
        return doc
    if set(doc) != {"file"}:
        raise ValueError(f"settings.{label}: file = PATH stands alone in its entry (got keys "
                         f"{', '.join(sorted(doc))})")
    if not isinstance(doc["file"], str) or not doc["file"]:
        raise ValueError(f"settings.{label}: file must be a path (a string), got "
                         f"{doc['file']!r}")
    path = Path(doc["file"])
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not path.is_file():
        raise ValueError(f"settings.{label}: no such settings file {str(path)!r}")
    tables = load_toml_section(path)
    StackSettings.from_dict(tables, f"settings.{label} (from {path})")  # names the file
    return tables


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign (its grid coordinates and seed).

    ``wind_speed_m_s`` / ``turbulence_intensity`` are NaN when the scenario's own
    value is kept. ``seed`` (an integer drawn from the spawned ``SeedSequence``) seeds
    the scenario's random processes.
    """

    run_id: str
    index: int
    controller: str
    estimator: str
    scenario: str
    wind_speed_m_s: float
    turbulence_intensity: float
    seed_index: int
    fault: str
    duration_s: float
    entropy: int
    spawn_key: tuple[int, ...]
    seed: int
    settings: str = "default"
    settings_doc: str = ""

    def coordinates(self) -> dict[str, Any]:
        """The row's identifying fields (JSON-ready; the settings by name)."""
        d = asdict(self)
        d["spawn_key"] = json.dumps(list(self.spawn_key))
        del d["settings_doc"]
        return d

    def stack_settings(self) -> StackSettings | None:
        """The run's controller-stack settings (``None``: the grid names none)."""
        if not self.settings_doc:
            return None
        return StackSettings.from_dict(json.loads(self.settings_doc),
                                       f"settings.{self.settings}")


@dataclass(frozen=True)
class CampaignSpec:
    """A grid of closed-loop runs (see the module docstring for the TOML layout).

    Attributes
    ----------
    controllers, estimators : tuple of str
        Names the ``stack_factory`` understands.
    scenarios : tuple of str
        Built-in scenario names or scenario TOML paths.
    wind_speeds_m_s : tuple of float or None
        Mean wind speeds of the profile, m/s, in (0, 60]; ``None`` = the scenario's.
    turbulence_intensities : tuple of float or None
        Turbulence intensities in [0, 1]; ``None`` = the scenario's.
    seeds : int
        Number of seeds (>= 1).
    faults : tuple of str
        Names of ``FAULT_CASES``.
    duration_s : float
        Simulated time of each run, s (> 0).
    entropy : int or None
        Entropy of the root ``SeedSequence`` (``None``: drawn when the campaign starts).
    name : str
        Label.
    settings : dict or None
        Named controller-stack settings documents (``magnus_mpc.settings``), flown on
        every grid point and seed, in order (the first is the base of
        ``compare_settings``); ``None``: the stack's defaults only.
    """

    controllers: tuple[str, ...]
    estimators: tuple[str, ...] = ("truth",)
    scenarios: tuple[str, ...] = ("calm",)
    wind_speeds_m_s: tuple[float, ...] | None = None
    turbulence_intensities: tuple[float, ...] | None = None
    seeds: int = 1
    faults: tuple[str, ...] = ("none",)
    duration_s: float = 600.0
    entropy: int | None = None
    name: str = "campaign"
    settings: dict[str, dict[str, Any]] | None = None

    def __post_init__(self) -> None:
        if self.settings is not None:
            object.__setattr__(self, "settings", _settings_docs(self.settings))
        for k in ("controllers", "estimators", "scenarios", "faults"):
            object.__setattr__(self, k, _str_list(k, getattr(self, k)))
        for k, lo, hi, lo_open in (("wind_speeds_m_s", 0.0, 60.0, True),
                                   ("turbulence_intensities", 0.0, 1.0, False)):
            v = getattr(self, k)
            if v is not None:
                vals = _float_list(k, v)
                for x in vals:
                    check_range("CampaignSpec", k, x, lo, hi, lo_open=lo_open)
                object.__setattr__(self, k, vals)
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or \
                not 1 <= self.seeds <= 100_000:
            raise ValueError(f"CampaignSpec.seeds must be a whole number in [1, 100000], got "
                             f"{self.seeds!r}")
        check_range("CampaignSpec", "duration_s", self.duration_s, 0.0, 1e6, lo_open=True)
        if self.entropy is not None and (isinstance(self.entropy, bool) or
                                         not isinstance(self.entropy, int) or self.entropy < 0):
            raise ValueError(f"CampaignSpec.entropy must be a whole number >= 0, got "
                             f"{self.entropy!r}")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"CampaignSpec.name must be a non-empty string, got {self.name!r}")
        for f in self.faults:
            fault_case(f, self.duration_s)  # unknown name or too short a run -> ValueError
        for sc in self.scenarios:
            base = load_scenario(sc)  # unknown name or bad file -> ValueError
            tis = self.turbulence_intensities or (base.wind.turbulence.intensity,)
            if "eog50" in self.faults and min(tis) <= 0.0:
                raise ValueError(f"CampaignSpec: fault eog50 takes its amplitude from the "
                                 f"turbulence, but scenario {sc!r} runs with intensity "
                                 f"{min(tis):g}; give turbulence_intensities > 0")

    # ----- TOML ------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any], base_dir: str | Path | None = None
                  ) -> CampaignSpec:
        """Build from a TOML-shaped mapping; an unknown key is an error naming it.

        A settings entry ``file = PATH`` is replaced by that file's tables (a relative
        ``PATH`` from ``base_dir``, default the working directory)."""
        allowed = {f.name for f in fields(cls)}
        bad = sorted(set(data) - allowed)
        if bad:
            raise ValueError(unknown_keys_message("grid", bad, allowed))
        if "controllers" not in data:
            raise ValueError("grid: missing key controllers")
        for k in ("seeds", "entropy"):
            if isinstance(data.get(k), float):
                raise ValueError(f"CampaignSpec.{k} must be a whole number, got {data[k]!r}")
        if isinstance(data.get("settings"), dict):
            data = {**data, "settings": {
                lab: _settings_file(lab, doc, base_dir) for lab, doc in data["settings"].items()}}
        try:
            return cls(**data)
        except TypeError as exc:  # a value of the wrong type deep in a check
            raise ValueError(f"grid: {exc}") from None

    @classmethod
    def from_toml(cls, source: str | Path) -> CampaignSpec:
        """Load a grid TOML file (path) or TOML text (settings files: see ``from_dict``)."""
        path = toml_source_path(source)
        try:
            return cls.from_dict(load_toml_section(source),
                                 None if path is None else path.parent)
        except ValueError as exc:  # a file's errors name the file (simulate --config's do)
            if path is None or str(exc).startswith(str(path)):
                raise
            raise ValueError(f"{path}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-ready mapping that ``from_dict`` reads back to an equal spec."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()
                if v is not None}

    def with_entropy(self) -> CampaignSpec:
        """This spec with ``entropy`` fixed (drawn from the OS if it is ``None``)."""
        if self.entropy is not None:
            return self
        return replace(self, entropy=int(np.random.SeedSequence().entropy))

    # ----- expansion -------------------------------------------------------------------------
    @property
    def n_runs(self) -> int:
        """Number of runs of the grid."""
        return (len(self.controllers) * len(self.estimators) * len(self.scenarios)
                * len(self.wind_speeds_m_s or (0,)) * len(self.turbulence_intensities or (0,))
                * self.seeds * len(self.faults) * len(self.settings or (0,)))

    def left_out(self) -> list[str]:
        """What the grid's ``duration_s`` leaves out of its scenarios: one line per scenario
        whose own wind events end, or faults start, past the end of the run (``scenario_for``
        drops them from every run of that scenario)."""
        out = []
        for name in self.scenarios:
            (_, ev), (_, fl) = _split_at(load_scenario(name), self.duration_s)
            if ev or fl:
                last = max([e.t_end_s for e in ev] + [f.start_s for f in fl])
                out.append(f"scenario {name!r}: {len(ev)} wind event(s) and {len(fl)} "
                           f"fault(s) past duration_s = {self.duration_s:g} s are left out "
                           f"(they reach to {last:g} s)")
        return out

    def runs(self) -> list[RunSpec]:
        """Every run of the grid, in a fixed order (needs ``entropy``; see ``with_entropy``)."""
        if self.entropy is None:
            raise ValueError("CampaignSpec.runs needs an entropy (use with_entropy())")
        children = np.random.SeedSequence(self.entropy).spawn(self.seeds)
        seeds = [(tuple(int(k) for k in c.spawn_key), int(c.generate_state(1, np.uint64)[0]))
                 for c in children]
        nan = math.nan
        labels = ([(lab, json.dumps(doc, sort_keys=True)) for lab, doc in self.settings.items()]
                  if self.settings else [("default", "")])
        out: list[RunSpec] = []
        for sc in self.scenarios:
            for v in self.wind_speeds_m_s or (nan,):
                for ti in self.turbulence_intensities or (nan,):
                    for fault in self.faults:
                        for j, (key, seed) in enumerate(seeds):
                            for est in self.estimators:
                                for ctrl in self.controllers:
                                    for lab, doc in labels:
                                        coords = (ctrl, est, sc, v, ti, j, fault,
                                                  self.duration_s, self.entropy)
                                        if doc:  # ids of grids without settings as before
                                            coords = (*coords, lab, doc)
                                        h = hashlib.sha256(
                                            repr(coords).encode()).hexdigest()[:10]
                                        out.append(RunSpec(
                                            f"r{len(out):05d}-{h}", len(out), ctrl, est, sc,
                                            v, ti, j, fault, self.duration_s, self.entropy,
                                            key, seed, lab, doc))
        return out


def _split_at(sc: Scenario, duration_s: float) -> tuple[tuple[tuple[Any, ...], ...], ...]:
    """A scenario's own wind events and faults against a run of ``duration_s`` (s):
    ``((events kept, events dropped), (faults kept, faults dropped))``. An event is kept
    if it ends by the run's end, a fault if it starts before it."""
    def split(items: tuple[Any, ...], keep: Callable[[Any], bool]) -> tuple[tuple[Any, ...], ...]:
        return tuple(i for i in items if keep(i)), tuple(i for i in items if not keep(i))

    return (split(sc.wind.events, lambda e: e.t_end_s <= duration_s),
            split(sc.faults, lambda f: f.start_s < duration_s))


def scenario_for(rs: RunSpec) -> Scenario:
    """The scenario of one run: base scenario with the grid's wind, turbulence and fault."""
    sc = load_scenario(rs.scenario)
    wind = sc.wind
    if math.isfinite(rs.wind_speed_m_s):
        wind = replace(wind, profile=replace(wind.profile, speed_m_s=rs.wind_speed_m_s))
    if math.isfinite(rs.turbulence_intensity):
        wind = replace(wind, turbulence=replace(wind.turbulence,
                                                intensity=rs.turbulence_intensity))
    faults, events, _, _ = fault_case(rs.fault, rs.duration_s)
    # scenario events and faults beyond the run are dropped with the shorter duration
    # (``CampaignSpec.left_out`` says so)
    (keep_ev, _), (keep_f, _) = _split_at(sc, rs.duration_s)
    wind = replace(wind, events=keep_ev + events)
    return sc.with_(wind=wind, faults=keep_f + faults, duration_s=rs.duration_s,
                    name=f"{sc.name}")


#: Columns of ``results.csv`` after the run coordinates.
RESULT_COLUMNS: tuple[str, ...] = (
    "status", "error", "average_power_W", "reference_average_power_W", "power_ratio",
    "cycles", "terminated_early", "events", "hard_violations", "recover_s",
    *(f"{k}_{w}" for k in ("altitude_min", "rope_speed_min", "rope_speed_max",
                           "rope_force_abm_max", "winch_force_min", "omega_max",
                           "rope_length_max") for w in ("s", "excess")),
    "min_altitude_m", "max_rope_force_N", "max_omega", "fallbacks_shifted",
    "fallbacks_baseline", "envelope_trips", "safe_time_s", "estimator_resets",
    "controller_step_ms_median",
    "controller_step_ms_p99", "build_s", "sim_wall_s", "realtime_factor", "worker",
)


def _hard_violations(viol: dict[str, Any]) -> list[str]:
    return [k for k, tol in HARD_LIMIT_TOLERANCES.items()
            if k in viol and viol[k].worst_excess > tol]


def band_violations(result: Mapping[str, Any] | Metrics | Any) -> dict[str, float]:
    """The hard limits a run passed beyond ``TURBULENT_BAND``: ``{limit: worst excess}``
    (SI units of the limit).

    ``result`` is a campaign row (its ``*_excess`` columns), a run's ``sim.metrics.Metrics``
    or the ``sim.closed_loop.Run`` itself (its ``metrics``): a run flown from Python is
    judged as the campaign judges its row, e.g. ``band_violations(run(...))``. ``{}``: the
    run stayed within the band.
    """
    if isinstance(result, Mapping):
        excess = {k: _num(result.get(f"{k}_excess")) for k in TURBULENT_BAND}
    else:
        viol = getattr(getattr(result, "metrics", result), "violations", None)
        if not isinstance(viol, Mapping):
            raise TypeError("band_violations: result must be a campaign row (a mapping), a "
                            f"Metrics or a Run, got {type(result).__name__}")
        excess = {k: _num(viol[k].worst_excess) if k in viol else math.nan
                  for k in TURBULENT_BAND}
    return {k: a for k, a in excess.items() if math.isfinite(a) and a > TURBULENT_BAND[k]}


def added_violations(row: dict[str, Any], twin: dict[str, Any]) -> dict[str, float]:
    """The hard limits a faulted run passes by more than its no-fault twin (same seed,
    same wind) does, beyond ``HARD_LIMIT_TOLERANCES``: ``{limit: excess over the twin's}``
    (SI units of the limit). What the fault itself added, apart from what the wind did to
    both."""
    out = {}
    for k, tol in HARD_LIMIT_TOLERANCES.items():
        a, b = _num(row.get(f"{k}_excess")), _num(twin.get(f"{k}_excess"))
        if math.isfinite(a) and math.isfinite(b) and a > b + tol:
            out[k] = a - b
    return out


#: Recovery band: a faulted run has recovered once its rope length and rope speed stay
#: within these distances of its no-fault twin's path (same seed, same wind realization).
RECOVERY_BAND: dict[str, float] = {"l_r": 2.0, "v_r": 0.5}  # m, m/s
#: Largest shift of the cycle's timing against the twin that still counts as recovered, s.
RECOVERY_SHIFT_S = 10.0
TRACE_DT_S = 0.5


def _distance_to_path(p: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Max-norm distance from the point ``p`` (2,) to the nearest of the segments
    ``q0[j] -> q1[j]`` (each (m, 2)), exactly.

    Along a segment the distance ``max(|a1 + s b1|, |a2 + s b2|)`` is convex and piecewise
    linear in ``s``, so its minimum lies at an end, at a zero of one term or where the
    two terms' magnitudes cross.
    """
    a, b = q0 - p, q1 - q0
    (a1, a2), (b1, b2) = a.T, b.T
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.stack([np.zeros_like(a1), np.ones_like(a1), -a1 / b1, -a2 / b2,
                         (a2 - a1) / (b1 - b2), -(a1 + a2) / (b1 + b2)])
    s = np.clip(np.nan_to_num(cand, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)
    d = np.maximum(np.abs(a1 + s * b1), np.abs(a2 + s * b2))
    return float(d.min())


def recovery_time(trace: dict[str, np.ndarray], twin: dict[str, np.ndarray],
                  end_s: float, max_shift_s: float = RECOVERY_SHIFT_S) -> float:
    """Time from ``end_s`` (s) until the run stays on its no-fault twin's path, s.

    ``trace`` and ``twin`` hold ``t`` (s), ``l_r`` (m), ``v_r`` (m/s) on the same clock.
    The run is on the twin's path at time ``t`` when its point ``(l_r, v_r)`` lies within
    ``RECOVERY_BAND`` (both at once) of the twin's path, drawn through the twin's samples,
    over ``[t - max_shift_s, t + max_shift_s]``: a fault that leaves the cycle running a
    few seconds ahead of or behind the twin has recovered (in turbulent wind the same
    clock would hold that run apart from its twin for good). Judged up to
    ``max_shift_s`` before the twin's end, where the window is whole. NaN when the run
    ends early or is still off the path at the last judged sample (or none is judged).
    """
    if not (math.isfinite(max_shift_s) and max_shift_s >= 0.0):
        raise ValueError(f"recovery_time: max_shift_s = {max_shift_s!r} s must be >= 0")
    if not math.isfinite(end_s) or len(trace["t"]) < len(twin["t"]) or len(twin["t"]) < 2:
        return math.nan
    n = len(twin["t"])
    t = np.asarray(twin["t"], dtype=float)
    scale = np.array(list(RECOVERY_BAND.values()))
    run = np.column_stack([np.asarray(trace[k], dtype=float)[:n] for k in RECOVERY_BAND]) / scale
    path = np.column_stack([np.asarray(twin[k], dtype=float) for k in RECOVERY_BAND]) / scale
    judged = np.nonzero((t >= end_s) & (t <= t[-1] - max_shift_s))[0]
    if judged.size == 0:
        return math.nan
    for k, i in enumerate(judged[::-1]):  # from the end back to the last sample off the path
        lo = int(np.searchsorted(t, t[i] - max_shift_s - 1e-9))
        hi = int(np.searchsorted(t, t[i] + max_shift_s + 1e-9, side="right"))
        q0, q1 = (path[lo:hi - 1], path[lo + 1:hi]) if hi - lo >= 2 else (path[i:i + 1],) * 2
        if not _distance_to_path(run[i], q0, q1) <= 1.0:
            if k == 0:
                return math.nan  # still off the path at the last judged sample
            return float(t[i + 1] - end_s)
    return 0.0


def _trace(r: Any) -> dict[str, list[float]]:
    step = max(1, round(TRACE_DT_S / float(r.t[1] - r.t[0]))) if len(r.t) > 1 else 1
    return {"t": r.t[::step].tolist(), "l_r": r.outputs["l_r"][::step].tolist(),
            "v_r": r.outputs["v_r"][::step].tolist()}


def execute_run(rs: RunSpec, stack_factory: Callable[..., Any],
                row_extras: Callable[[Any, Any], dict[str, Any]] | None = None,
                return_run: bool = False) -> dict[str, Any] | tuple[dict[str, Any], Any]:
    """Fly one run and return its table row; an exception becomes ``status = "error"``.

    ``return_run=True`` also returns the ``Run`` (for ``--rerun``; not through a pool).
    """
    from sim.closed_loop import run as fly

    row: dict[str, Any] = rs.coordinates()
    lab = row.pop("settings")  # the last column: tables from before the axis keep their order
    row.update({k: "" for k in RESULT_COLUMNS})
    row["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    r = None
    tic = time.perf_counter()
    try:
        sc = scenario_for(rs)
        settings = rs.stack_settings()
        stack = (stack_factory(rs.controller, rs.estimator, sc) if settings is None
                 else stack_factory(rs.controller, rs.estimator, sc, settings=settings))
        row["build_s"] = time.perf_counter() - tic
        r = fly(stack.controller, scenario=sc, estimator=stack.estimator, seed=rs.seed,
                x0=stack.x0, meta={"controller": rs.controller, "estimator": rs.estimator,
                                   "run_id": rs.run_id})
        m = r.metrics
        row["status"] = "terminated" if r.terminated_early else "ok"
        row["average_power_W"] = m.average_power_W
        # judged against the default reference where the stack tracks another (a
        # settings' [reference] speed_margin: a reference further inside the limits
        # harvests less itself)
        judge = getattr(stack, "nominal_reference", None)
        ref = getattr(stack.reference if judge is None else judge, "average_power_W", None)
        if ref is not None:
            row["reference_average_power_W"] = float(ref)
            row["power_ratio"] = m.average_power_W / float(ref)
        row["cycles"] = m.cycles
        row["terminated_early"] = r.terminated_early
        row["events"] = ";".join(f"{e.t:.2f}:{e.kind}" for e in r.events)
        hard = _hard_violations(m.violations)
        row["hard_violations"] = ";".join(hard)
        for k, v in m.violations.items():
            if f"{k}_s" in row:
                row[f"{k}_s"], row[f"{k}_excess"] = v.seconds_beyond, v.worst_excess
        row["min_altitude_m"] = m.min_altitude_m
        row["max_rope_force_N"] = m.max_rope_force_N
        row["max_omega"] = m.max_omega
        row["_trace"] = _trace(r)
        counts = getattr(stack.controller, "counts", None)
        if isinstance(counts, dict):
            row["fallbacks_shifted"] = counts.get("shifted", "")
            row["fallbacks_baseline"] = counts.get("baseline", "")
        trips = getattr(stack.controller, "trips", None)
        if isinstance(trips, int):
            row["envelope_trips"] = trips
            row["safe_time_s"] = float(stack.controller.safe_time_s)
        est_counts = getattr(stack.estimator, "counts", None)
        if isinstance(est_counts, dict):
            row["estimator_resets"] = sum(int(c.get("reset", 0)) for c in est_counts.values()
                                          if isinstance(c, dict))
        step_ms = np.asarray(r.control["step_s"]) * 1e3
        row["controller_step_ms_median"] = float(np.median(step_ms))
        row["controller_step_ms_p99"] = float(np.percentile(step_ms, 99))
        row["sim_wall_s"] = r.wall_time_s
        row["realtime_factor"] = r.realtime_factor
        if row_extras is not None:
            for k, v in row_extras(r, stack).items():
                if isinstance(v, (str, int, float, bool)) or v is None:
                    row[f"x_{k}"] = v
    except Exception as exc:  # a crash of the stack is a result, not the campaign's end
        row["status"] = "error"
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        row["error"] = f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")[:500]
    if not row["build_s"]:
        row["build_s"] = time.perf_counter() - tic
    row["settings"] = lab
    return (row, r) if return_run else row


# ----- the table ---------------------------------------------------------------------------
def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return "" if v is None else str(v)


def _write_table(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k, "")) for k in cols})
    fd, tmp = mkstemp_shared(path.parent, f".{path.name}.", ".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _parse(v: str) -> Any:
    if v == "":
        return math.nan
    if v in ("true", "false"):
        return v == "true"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def load_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.csv`` (numbers parsed, empty cells NaN); [] if it does not exist."""
    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_FILE
    if not p.exists():
        return []
    with p.open(newline="") as fh:
        rows = [{k: (v if k in ("run_id", "error", "events", "hard_violations", "spawn_key",
                                "worker", "status", "controller", "estimator", "scenario",
                                "fault", "settings") else _parse(v)) for k, v in r.items()}
                for r in csv.DictReader(fh)]
    for r in rows:  # a table written before the settings axis
        r.setdefault("settings", "default")
    return rows


@dataclass(frozen=True)
class CampaignResult:
    """What ``run_campaign`` did.

    Attributes
    ----------
    spec : CampaignSpec
        The spec with its entropy fixed.
    rows : list of dict
        Every finished row (this call's and earlier ones'), in run order.
    ran : int
        Runs executed by this call.
    skipped : int
        Runs already in the table.
    wall_s : float
        Wall time of this call, s.
    """

    spec: CampaignSpec
    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_s: float


def spec_difference(old: CampaignSpec, new: CampaignSpec, most: int = 3) -> str:
    """What differs between two grids, for a message: the first ``most`` differing keys
    (settings entries by name and table), e.g. ``settings.tuned.mpc: {...} -> {...}``."""
    a, b = old.to_dict(), new.to_dict()
    diffs = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) == b.get(k):
            continue
        if k == "settings" and isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            sa, sb = a[k], b[k]
            for lab in [*sa, *(x for x in sb if x not in sa)]:
                ta, tb = sa.get(lab), sb.get(lab)
                if ta == tb:
                    continue
                if ta is None or tb is None:
                    diffs.append(f"settings.{lab} {'added' if ta is None else 'removed'}")
                    continue
                for t in sorted(set(ta) | set(tb)):
                    if ta.get(t) != tb.get(t):
                        diffs.append(f"settings.{lab}.{t}: {ta.get(t)} -> {tb.get(t)}")
        else:
            diffs.append(f"{k}: {a.get(k)} -> {b.get(k)}")
    more = f" and {len(diffs) - most} more" if len(diffs) > most else ""
    return "; ".join(diffs[:most]) + more


def _prepare(spec: CampaignSpec, out: Path) -> CampaignSpec:
    out.mkdir(parents=True, exist_ok=True)
    sp = out / SPEC_FILE
    if sp.exists():
        old = CampaignSpec.from_dict(json.loads(sp.read_text()))
        if spec.entropy is None:
            spec = replace(spec, entropy=old.entropy)
        if old != spec:
            raise ValueError(f"{out} holds a different campaign ({sp}: "
                             f"{spec_difference(old, spec)}); use another --out or the same "
                             "grid")
        return spec
    spec = spec.with_entropy()
    fd, tmp = mkstemp_shared(out, f".{SPEC_FILE}.", ".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(json.dumps(spec.to_dict(), indent=2) + "\n")
    os.replace(tmp, sp)
    return spec


def run_campaign(
    spec: CampaignSpec,
    out: str | Path,
    stack_factory: Callable[..., Any],
    *,
    workers: int = 1,
    scheduler: str | Any | None = None,
    row_extras: Callable[[Any, Any], dict[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
    only: Iterable[str] | None = None,
    quiet_dask_workers: bool = True,
) -> CampaignResult:
    """Execute the runs of ``spec`` missing from ``out/results.csv``.

    Parameters
    ----------
    out
        Output folder (created): ``spec.json`` (with the entropy), ``results.csv``.
    stack_factory
        Picklable top-level ``(controller, estimator, scenario) -> Stack``, taking a
        keyword ``settings`` (``StackSettings``) too when ``spec.settings`` is set.
    workers
        Local worker processes (>= 1; 1 runs in this process). Ignored with ``scheduler``.
    scheduler
        A dask.distributed scheduler address (or a ``Client``) to run on instead.
    row_extras
        Optional picklable ``(run, stack) -> dict`` of extra flat row values.
    progress
        Receives one line per finished run.
    only
        Restrict to these run ids.
    quiet_dask_workers
        With ``scheduler``: slow the workers' housekeeping and pause their profiler
        while the campaign runs (:class:`sim.dask_workers.QuietWorkers`; restored at
        the end). False leaves the cluster's settings as they are.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    if spec.settings and not _takes_settings(stack_factory):
        raise ValueError(f"the grid names settings ({', '.join(spec.settings)}) but the stack "
                         f"factory {getattr(stack_factory, '__name__', stack_factory)!r} takes "
                         "no keyword settings (the CLI's is "
                         "magnus_mpc.cli.campaign.campaign_stack)")
    out = Path(out)
    spec = _prepare(spec, out)
    table = out / RESULTS_FILE
    all_runs = spec.runs()
    known = {r.run_id for r in all_runs}
    done = {r["run_id"]: r for r in load_results(table) if r["run_id"] in known}
    todo = [r for r in all_runs if r.run_id not in done]
    if only is not None:
        want = set(only)
        todo = [r for r in todo if r.run_id in want]
    order = {r.run_id: r.index for r in all_runs}
    rows = dict(done)
    tic = time.perf_counter()
    n0 = len(done)

    traces = out / "traces"
    traces.mkdir(exist_ok=True)

    def finish(row: dict[str, Any]) -> None:
        tr = row.pop("_trace", None)
        if tr is not None:
            _save_trace(traces / f"{row['run_id']}.npz", tr)
        rows[row["run_id"]] = row
        _write_table(table, sorted(rows.values(), key=lambda r: order[r["run_id"]]))
        if progress is not None:
            p = row["average_power_W"]
            ptxt = f"{p / 1e3:.2f} kW" if isinstance(p, float) and math.isfinite(p) else "n/a"
            lab = f" [{row['settings']}]" if spec.settings else ""
            progress(f"[{len(rows)}/{len(all_runs)}] {row['run_id']} {row['controller']}+"
                     f"{row['estimator']}{lab} {row['scenario']} "
                     f"v={_axis(row['wind_speed_m_s'])} "
                     f"ti={_axis(row['turbulence_intensity'])} seed#{row['seed_index']} "
                     f"{row['fault']}: {row['status']}, {ptxt}"
                     + (f" ({row['error']})" if row["error"] else ""))

    interrupted: list[int] = []

    def on_sigint(signum: int, frame: Any) -> None:
        interrupted.append(signum)
        raise KeyboardInterrupt

    def finish_checked(row: dict[str, Any]) -> None:
        finish(row)
        if interrupted:  # a Ctrl-C swallowed inside a run (e.g. by a solver): stop now
            raise KeyboardInterrupt

    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    prev = signal.signal(signal.SIGINT, on_sigint) if main_thread and todo else None
    try:
        _execute(todo, scheduler, workers, stack_factory, row_extras, finish_checked,
                 quiet_dask_workers)
    finally:
        if prev is not None:
            signal.signal(signal.SIGINT, prev)
    if _fill_recovery(all_runs, rows, traces):
        _write_table(table, sorted(rows.values(), key=lambda r: order[r["run_id"]]))
    ordered = sorted(rows.values(), key=lambda r: order[r["run_id"]])
    return CampaignResult(spec, ordered, len(rows) - n0, n0, time.perf_counter() - tic)


def _takes_settings(factory: Callable[..., Any]) -> bool:
    """Whether ``factory`` accepts a keyword ``settings`` (or any keyword)."""
    import inspect

    try:
        ps = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature to read: let the runs tell
        return True
    kw = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return any((p.name == "settings" and p.kind in kw) or p.kind == p.VAR_KEYWORD
               for p in ps)


def _execute(todo: list[RunSpec], scheduler: Any, workers: int,
             stack_factory: Callable[..., Any], row_extras: Any,
             finish: Callable[[dict[str, Any]], None], quiet: bool) -> None:
    if not todo:
        return
    if scheduler is not None:
        _run_dask(todo, scheduler, stack_factory, row_extras, finish, quiet)
    elif workers == 1:
        for rs in todo:
            finish(execute_run(rs, stack_factory, row_extras))  # type: ignore[arg-type]
    else:
        _run_pool(todo, workers, stack_factory, row_extras, finish)


def _save_trace(path: Path, tr: dict[str, list[float]]) -> None:
    fd, tmp = mkstemp_shared(path.parent, f".{path.stem}.", ".npz")
    os.close(fd)
    try:
        np.savez(tmp, **{k: np.asarray(v) for k, v in tr.items()})
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _fill_recovery(all_runs: list[RunSpec], rows: dict[str, dict[str, Any]],
                   traces: Path) -> bool:
    """Set ``recover_s`` of faulted rows from their no-fault twins; whether any changed."""
    twin_of = {_twin_key(rs.coordinates()): rs.run_id for rs in all_runs if rs.fault == "none"}
    changed = False
    for rs in all_runs:
        row = rows.get(rs.run_id)
        if rs.fault == "none" or row is None or row["status"] == "error":
            continue
        cur = row.get("recover_s")
        if isinstance(cur, float) and math.isfinite(cur):
            continue
        tid = twin_of.get(_twin_key(rs.coordinates()))
        p, q = traces / f"{rs.run_id}.npz", traces / f"{tid}.npz"
        if tid is None or tid not in rows or not p.exists() or not q.exists():
            continue
        with np.load(p) as a, np.load(q) as b:
            rec = recovery_time(dict(a), dict(b), fault_case(rs.fault, rs.duration_s)[3])
        if rec != cur and not (math.isnan(rec) and isinstance(cur, float) and math.isnan(cur)):
            row["recover_s"] = rec
            changed = True
    return changed


def _run_pool(todo: list[RunSpec], workers: int, stack_factory: Callable[..., Any],
              row_extras: Any, finish: Callable[[dict[str, Any]], None]) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")  # no fork of a process holding solver threads
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
        pending = {pool.submit(execute_run, rs, stack_factory, row_extras) for rs in todo}
        try:
            while pending:
                fin, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in fin:
                    finish(f.result())
        except BaseException:
            # no cancel() of the pending futures: the pool's manager thread sets the broken
            # pool's error on each, and a cancelled one makes it raise (Python 3.11)
            _stop_workers(pool)
            raise


def _stop_workers(pool: Any) -> None:
    """End a process pool's workers now: on Ctrl-C or any abort, the runs in flight cannot
    be recorded, and a worker would otherwise finish its run and the one queued next
    (measured: 10.6 s to stop a 2-worker campaign of 300 s runs after Ctrl-C, 16.6 s when
    only the parent got the signal)."""
    stop = getattr(pool, "terminate_workers", None)  # Python 3.14+
    if stop is not None:
        with contextlib.suppress(Exception):
            stop()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()


def _run_dask(todo: list[RunSpec], scheduler: Any, stack_factory: Callable[..., Any],
              row_extras: Any, finish: Callable[[dict[str, Any]], None],
              quiet: bool) -> None:
    from dask.distributed import Client, as_completed

    from sim.dask_workers import QuietWorkers

    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ValueError(f"scheduler {scheduler!r}: cannot connect "
                             f"({type(exc).__name__}: {exc})".replace("\n", " ")) from None
    else:
        client = scheduler
    plugin = QuietWorkers() if quiet else None
    # keys unique to this call: the cluster would hand a second campaign on the same
    # client the results it still holds under the same keys
    token = uuid.uuid4().hex[:8]
    try:
        if plugin is not None:
            # best effort, as its removal below: quieter workers are not worth a campaign
            with contextlib.suppress(Exception):
                client.register_plugin(plugin)
        futs = client.map(execute_run, todo, stack_factory=stack_factory,
                          row_extras=row_extras, pure=False,
                          key=[f"campaign-{rs.run_id}-{token}" for rs in todo])
        try:
            for f in as_completed(futs):
                finish(f.result())
        except BaseException:
            client.cancel(futs)
            raise
    finally:
        try:
            if plugin is not None:
                # best effort: a lost worker must not hide the campaign's own outcome
                with contextlib.suppress(Exception):
                    client.unregister_worker_plugin(plugin.name)
        finally:
            if own:
                client.close()


# ----- summary and figures -----------------------------------------------------------------
GROUP_KEYS = ("controller", "estimator", "scenario", "wind_speed_m_s",
              "turbulence_intensity", "fault", "settings")


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _coord(r: dict[str, Any], k: str) -> Any:
    """A row's grid coordinate ``k`` as a key (a float as the table writes it)."""
    v = r[k]
    return _cell(v) if isinstance(v, float) else v


def group_key(r: dict[str, Any]) -> tuple:
    """A row's grid point (``GROUP_KEYS``, its settings included) as a key; a summary row
    of ``summarize`` has its group's key."""
    return tuple(_coord(r, k) for k in GROUP_KEYS)


def _hard(r: dict[str, Any]) -> bool:
    """Whether a row's run passed a hard limit beyond its tolerance."""
    v = r["hard_violations"]
    return isinstance(v, str) and bool(v)


def _twin_key(r: dict[str, Any]) -> tuple:
    """A run's coordinates but its fault: its no-fault twin has the same."""
    return tuple(_coord(r, k) for k in (*GROUP_KEYS, "seed_index") if k != "fault")


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per grid point over seeds: count, power mean/std/min/max (W) over the
    ``power_runs`` runs with a whole cycle, failures, the longest recovery (s), and the
    faulted runs that did not recover or that a fault took past a hard limit beyond their
    twin's (``added_violations``)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        key = group_key(r)
        groups.setdefault(key, []).append(r)
    twins = {_twin_key(r): r for r in rows if r["fault"] == "none" and r["status"] != "error"}
    out = []
    for rs in groups.values():
        p = np.array([_num(r["average_power_W"]) for r in rs])
        fin = p[np.isfinite(p)]
        ratio = np.array([_num(r["power_ratio"]) for r in rs])
        ratio = ratio[np.isfinite(ratio)]
        ref = np.array([_num(r["reference_average_power_W"]) for r in rs])
        ref = ref[np.isfinite(ref)]
        rec = np.array([_num(r["recover_s"]) for r in rs])
        out.append({
            **{k: rs[0][k] for k in GROUP_KEYS if k != "settings"},
            "runs": len(rs),
            "power_mean_W": float(fin.mean()) if fin.size else math.nan,
            "power_std_W": float(fin.std(ddof=1)) if fin.size > 1 else math.nan,
            "power_min_W": float(fin.min()) if fin.size else math.nan,
            "power_max_W": float(fin.max()) if fin.size else math.nan,
            "reference_power_W": float(ref.mean()) if ref.size else math.nan,
            "ratio_mean": float(ratio.mean()) if ratio.size else math.nan,
            "errors": sum(r["status"] == "error" for r in rs),
            "terminated": sum(r["status"] == "terminated" for r in rs),
            "hard_violation_runs": sum(map(_hard, rs)),
            "recover_s_max": float(np.nanmax(rec)) if np.isfinite(rec).any() else math.nan,
            # faulted runs that never came back onto their twin's path (see recovery_time)
            "unrecovered_runs": sum(r["fault"] != "none" and r["status"] != "error"
                                    and not math.isfinite(_num(r["recover_s"])) for r in rs),
            # faulted runs past a hard limit by more than their no-fault twin, beyond the
            # tolerance (see added_violations); runs without a finished twin do not count
            "added_violation_runs": sum(
                r["fault"] != "none" and r["status"] != "error" and _twin_key(r) in twins
                and bool(added_violations(r, twins[_twin_key(r)])) for r in rs),
            # runs past the turbulent band (see band_violations)
            "band_violation_runs": sum(r["status"] != "error" and bool(band_violations(r))
                                       for r in rs),
            # the runs behind the power figures: those with a whole cycle
            "power_runs": int(fin.size),
            "settings": rs[0]["settings"],  # last: older tables' columns keep their place
        })
    return out


def compare_settings(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each settings entry against the first one, paired over seeds, per grid point.

    For every grid point (``GROUP_KEYS`` but ``settings``) and every settings name other
    than the first to appear there (the grid's first entry: runs are in grid order), the
    runs of the two with the same ``seed_index`` and a finite power in both are paired
    (the same wind realization and sensor noise: common random numbers). Returns one row
    per pair of settings: ``pairs``, ``power_diff_mean_W`` (this minus the base),
    ``power_diff_std_W``, ``power_diff_ci95_W`` (half-width of the 95 % confidence interval
    of the mean, Student's t over ``pairs - 1`` degrees of freedom; NaN below two pairs),
    ``power_diff_rel`` and ``power_diff_ci95_rel`` (the mean difference and the
    half-width over the base's mean power), ``wins`` (pairs
    where this one harvested more), the base's and this one's hard-violation runs among
    the pairs, and per hard limit ``k`` of ``HARD_LIMIT_TOLERANCES`` the mean over the
    pairs of each run's worst excess (``{k}_excess_mean``, ``base_{k}_excess_mean``, SI
    units of the limit). A difference whose interval holds 0 is not one the seeds can tell.

    ``note`` says why figures are missing (``""`` when every seed is paired, two or
    more): below two pairs the spread and the interval are NaN, with no pair the power
    figures and the excess means as well; and it counts the seeds left out, by cause: a
    run without a whole cycle (its ``average_power_W`` is NaN: a run shorter than one
    cycle), a run that raised an error, no run of the base settings on that seed.
    """
    from scipy.stats import t as student_t

    point_keys = [k for k in GROUP_KEYS if k != "settings"]
    # grid point -> settings name (in order of appearance) -> seed index -> row
    cells: dict[tuple, dict[str, dict[Any, dict[str, Any]]]] = {}
    for r in rows:
        key = tuple(_coord(r, k) for k in point_keys)
        cells.setdefault(key, {}).setdefault(r["settings"], {})[r["seed_index"]] = r
    out: list[dict[str, Any]] = []
    for by_lab in cells.values():
        labs = list(by_lab)
        base = by_lab[labs[0]]
        point = next(iter(base.values()))
        for lab in labs[1:]:
            causes = {j: _unpaired_cause(base.get(j), r) for j, r in by_lab[lab].items()}
            pairs = [(base[j], r) for j, r in by_lab[lab].items() if not causes[j]]
            n = len(pairs)
            p0 = np.array([_num(a["average_power_W"]) for a, _ in pairs])
            d = np.array([_num(b["average_power_W"]) for _, b in pairs]) - p0
            sd = float(d.std(ddof=1)) if n > 1 else math.nan
            ci = float(student_t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if n > 1 else math.nan
            mean = float(d.mean()) if n else math.nan
            base_mean = float(p0.mean()) if n and p0.mean() != 0 else math.nan
            out.append({
                **{k: point[k] for k in point_keys},
                "base_settings": labs[0], "settings": lab, "pairs": n,
                "power_diff_mean_W": mean, "power_diff_std_W": sd, "power_diff_ci95_W": ci,
                "power_diff_rel": mean / base_mean, "power_diff_ci95_rel": ci / base_mean,
                "wins": int(np.sum(d > 0.0)),
                "base_hard_violation_runs": sum(_hard(a) for a, _ in pairs),
                "hard_violation_runs": sum(_hard(b) for _, b in pairs),
                **{f"{who}{k}_excess_mean": float(np.mean([_num(r[i][f"{k}_excess"])
                                                           for r in pairs]))
                   if n else math.nan
                   for k in HARD_LIMIT_TOLERANCES for who, i in (("base_", 0), ("", 1))},
                "note": _pairing_note(causes, by_lab[lab], n),
            })
    return out


def _unpaired_cause(base_row: dict[str, Any] | None, row: dict[str, Any]) -> str:
    """Why ``compare_settings`` cannot pair ``row`` with the base settings' run of its seed
    (``base_row``, ``None`` if there is none), or ``""``: a pair, both powers finite.
    Otherwise ``"base"`` (no base run), ``"error"`` (either run raised one) or ``"cycle"``
    (either has no whole cycle: its power is NaN)."""
    if base_row is None:
        return "base"
    if all(math.isfinite(_num(a["average_power_W"])) for a in (base_row, row)):
        return ""
    return "error" if "error" in (base_row["status"], row["status"]) else "cycle"


def _pairing_note(causes: dict[Any, str], other: dict[Any, dict[str, Any]], n: int) -> str:
    """``compare_settings``'s ``note``: why seeds of ``other`` (seed index -> row) found no
    pair (``causes``, seed index -> ``_unpaired_cause``), and what ``n`` pairs leave out of
    the figures."""
    counts = {c: sum(1 for v in causes.values() if v == c) for c in ("cycle", "error", "base")}
    durations = [_num(other[j].get("duration_s")) for j, c in causes.items() if c == "cycle"]
    duration = durations[-1] if durations else math.nan
    run_s = f" of {duration:g} s" if math.isfinite(duration) else ""
    left = [text for c, text in (
        ("cycle", f"{counts['cycle']} without a whole cycle in a run{run_s} (average_power_W "
                  "is NaN: a run shorter than one cycle holds none; fly longer runs)"),
        ("error", f"{counts['error']} with a run that raised an error (its error column)"),
        ("base", f"{counts['base']} without a run of the base settings")) if counts[c]]
    head = ("no pairs, so no figures" if n == 0 else
            "one pair, so no spread and no 95 % interval (they need two)" if n == 1 else "")
    if left:
        return (head + "; " if head else "") + "seeds left out: " + ", ".join(left)
    return head


def write_summary(path: str | Path, rows: Sequence[dict[str, Any]]) -> Path:
    """Write ``summarize(rows)`` as CSV atomically."""
    p = Path(path)
    _write_table(p, summarize(rows))
    return p


def plot_power_vs_wind(rows: Sequence[dict[str, Any]], path: str | Path,
                       optimal: dict[float, float] | None = None) -> Path | None:
    """Average power (kW) versus mean wind speed (m/s) per controller, mean and spread over
    seeds (min-max bars); ``optimal`` adds an optimal-cycle curve. None without wind axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summ = [s for s in summarize(rows) if math.isfinite(_num(s["wind_speed_m_s"]))]
    if not summ:
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    def label(s: dict[str, Any]) -> tuple[str, str, str, str]:
        return s["controller"], s["estimator"], s["fault"], s["settings"]

    labels = sorted({label(s) for s in summ})
    several = len({lab[3] for lab in labels}) > 1
    for lab in labels:
        ss = sorted((s for s in summ if label(s) == lab), key=lambda s: s["wind_speed_m_s"])
        v = np.array([s["wind_speed_m_s"] for s in ss])
        m = np.array([s["power_mean_W"] for s in ss]) / 1e3
        lo = m - np.array([s["power_min_W"] for s in ss]) / 1e3
        hi = np.array([s["power_max_W"] for s in ss]) / 1e3 - m
        name = (f"{lab[0]} + {lab[1]}" + ("" if lab[2] == "none" else f" ({lab[2]})")
                + (f" [{lab[3]}]" if several else ""))
        ax.errorbar(v, m, yerr=[lo, hi], marker="o", capsize=3, label=f"closed loop: {name}")
    refs = sorted({(s["wind_speed_m_s"], s["reference_power_W"]) for s in summ
                   if math.isfinite(s["reference_power_W"])})
    if refs:
        ax.plot([a for a, _ in refs], [b / 1e3 for _, b in refs], "k--",
                label="tracking reference (optimal cycle, backed-off limits)")
    if optimal:
        vs = sorted(optimal)
        ax.plot(vs, [optimal[v] / 1e3 for v in vs], "k:", label="optimal cycle (true limits)")
    ax.set_xlabel("mean wind speed (m/s)")
    ax.set_ylabel("average power over whole cycles (kW)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = Path(path)
    fd, tmp = mkstemp_shared(p.parent, f".{p.name}.", p.suffix)
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, p)
    return p


def hard_limits_of(limits: Limits | None = None) -> dict[str, float]:
    """The hard limits' values (SI) the fault matrix checks, for reports."""
    lim = limits or Limits()
    return {"altitude_min": lim.z_min, "rope_force_abm_max": lim.F_r_max,
            "rope_length_max": lim.l_r_max, "rope_speed_min": lim.v_r_min,
            "rope_speed_max": lim.v_r_max}
