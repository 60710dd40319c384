"""Physical parameters and operating limits of the machine (SI units throughout).

Both are frozen dataclasses validated at construction: a bad value raises
``ValueError`` naming the field, the value and the allowed range or type. Both
round-trip exactly through TOML (``to_toml`` / ``from_toml``; floats are
written with ``repr`` precision, so values survive bit for bit).
"""

from __future__ import annotations

import functools
import math
import reprlib
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal, Self, TypeVar

import numpy as np
import tomli_w

__all__ = ["Limits", "SystemParams", "argument_type_error", "check_instance", "check_range",
           "check_types", "displaced_air_mass", "from_mapping", "load_toml_section",
           "toml_source_path", "toml_table"]

T = TypeVar("T")


def check_range(
    owner: str,
    name: str,
    value: float,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
    bound: str = "",
) -> None:
    """Raise ``ValueError`` unless ``value`` is a real number inside the range.

    The message names ``owner.name``, the value and the allowed range, and ``bound``
    after it: the field a bound comes from, with its value (e.g. ``"dt_fine = 0.1 s"``).
    """
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    rng = f"{lb}{_fmt_bound(lo)}, {_fmt_bound(hi)}{rb}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{owner}.{name} must be a number in {rng}, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{owner}.{name} must be a finite number in {rng}, got {v!r}")
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        shown = int(value) if isinstance(value, (int, np.integer)) else v
        why = f" (set by {bound})" if bound else ""
        raise ValueError(f"{owner}.{name} = {shown!r} is outside the allowed range {rng}{why}")


def argument_type_error(owner: str, name: str, value: Any, expected: str,
                        hint: str = "") -> TypeError:
    """The ``TypeError`` for an argument of the wrong kind, to raise at the boundary.

    The message names ``owner``'s argument ``name``, what it must be (``expected``, text),
    what was given (its type and a short repr) and then ``hint`` (what to do instead).
    """
    got = f"{type(value).__name__} {reprlib.repr(value)}" if value is not None else "None"
    more = f"; {hint}" if hint else ""
    return TypeError(f"{owner}: {name} must be {expected}, got {got}{more}")


def check_instance(owner: str, name: str, value: Any, cls: type, *, optional: bool = True,
                   hint: str = "") -> None:
    """Raise ``TypeError`` unless ``value`` is a ``cls`` (or ``None`` when ``optional``).

    The message is ``argument_type_error``'s: the argument, the class expected and what
    was given, e.g. ``build_stack: mpc_config must be of type MPCConfig (or None), got dict
    {'horizon_s': 5.0}``, and ``hint`` (for a mapping given where ``cls`` has
    ``from_dict``, by default: build one with it).
    """
    if isinstance(value, cls) or (optional and value is None):
        return
    if not hint and isinstance(value, Mapping) and hasattr(cls, "from_dict"):
        hint = f"build one from a mapping with {cls.__name__}.from_dict(...)"
    expected = f"of type {cls.__name__}" + (" (or None)" if optional else "")
    raise argument_type_error(owner, name, value, expected, hint)


def _fmt_bound(x: float) -> str:
    """A range bound as text: an integer in full, a float in ``%g``."""
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    return f"{x:g}"


@functools.cache
def _field_hints(cls: type) -> tuple[tuple[str, Any], ...]:
    """``(name, resolved annotation)`` of each field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    return tuple((f.name, hints[f.name]) for f in fields(cls))


def _type_problem(hint: Any, value: Any) -> str | None:
    """Why ``value`` does not fit the annotation ``hint`` (``None``: it fits, or ``hint`` is
    not a scalar type checked here: containers and nested dataclasses are left alone)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(hint)):
            return None
        problems = [_type_problem(a, value) for a in args]
        if None in problems:
            return None
        return problems[0] + (" (or left out)" if len(args) < len(typing.get_args(hint))
                              else "")
    if origin is Literal:
        opts = typing.get_args(hint)
        if any(isinstance(value, type(o)) and not isinstance(value, np.ndarray)
               and value == o for o in opts):
            return None
        return f"is not one of {', '.join(str(o) for o in opts)}"
    if hint is bool:
        return None if isinstance(value, bool) else "must be true or false"
    if hint is int:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
        return None if ok else "must be an integer"
    if hint is float:
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
            value, bool)
        return None if ok else "must be a number"
    if hint is str:
        return None if isinstance(value, str) else "must be a string"
    return None


def check_types(obj: Any, values: Mapping[str, Any] | None = None,
                owner: str | None = None) -> None:
    """Raise ``ValueError`` unless a dataclass's fields hold values of their annotated types.

    ``int`` takes an integer (not a bool, not a float), ``float`` any real number (not a
    bool; finiteness and range stay with ``check_range``), ``bool`` true or false, ``str``
    a string, ``Literal`` one of its values, ``X | None`` also ``None``; other annotations
    (containers, nested dataclasses) are not checked here.

    Parameters
    ----------
    obj : dataclass instance or dataclass
        With an instance, its own field values are checked; with a class, ``values``.
    values : mapping, optional
        Values about to build the class ``obj`` (keys that are no field are ignored).
    owner : str, optional
        Name in the message (default the class name): ``Owner.field = value must be ...``.
    """
    cls = obj if isinstance(obj, type) else type(obj)
    if values is None:
        values = {name: getattr(obj, name) for name, _ in _field_hints(cls)}
    o = cls.__name__ if owner is None else owner
    for name, hint in _field_hints(cls):
        if name in values:
            problem = _type_problem(hint, values[name])
            if problem is not None:
                raise ValueError(f"{o}.{name} = {values[name]!r} {problem}")


def unknown_keys_message(where: str, unknown: list[str], known: Any) -> str:
    """``"WHERE: unknown key(s) a, b (did you mean c?); allowed keys: ..."``: each unknown
    key with its nearest known one where there is a close one (a typo among many keys)."""
    import difflib

    known = sorted(known)
    shown = []
    for k in unknown:
        near = difflib.get_close_matches(k, known, n=1, cutoff=0.75)
        shown.append(f"{k} (did you mean {near[0]}?)" if near else k)
    return f"{where}: unknown key(s) {', '.join(shown)}; allowed keys: {', '.join(known)}"


def from_mapping(cls: type[T], data: dict[str, Any]) -> T:
    """``cls(**data)`` for a dataclass ``cls``; an unknown key is an error naming it and
    the allowed keys."""
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(unknown_keys_message(cls.__name__, unknown, known))
    return cls(**data)


def toml_table(config: Any) -> dict[str, Any]:
    """The TOML table of a flat config dataclass: ``{field: value}`` of its ``to_dict()``
    (or of its fields), with every ``None`` left out.

    TOML has no null: a field that is ``None`` is not written, so reading the table back
    gives the field's default. That is ``None`` for every optional field of the stack's
    configs; a ``None`` field whose default is not ``None`` would read back as something
    else, and is a ``ValueError`` naming it. NumPy scalars are written as Python numbers.
    """
    data = config.to_dict() if hasattr(config, "to_dict") else asdict(config)
    defaults = {f.name: f.default for f in fields(config)}
    name = type(config).__name__
    out = {}
    for k, v in data.items():
        if v is None:
            if defaults.get(k) is not None:
                raise ValueError(f"{name}.{k} = None cannot be written to TOML: left out, it "
                                 f"would read back as its default {defaults[k]!r}")
            continue
        out[k] = v.item() if isinstance(v, np.generic) else v
    return out


class _TomlMixin:
    """TOML round-trip for flat config dataclasses (numbers, booleans, strings, ``None``).

    ``_toml_section`` is the table the class's ``to_toml`` writes and ``from_toml`` reads
    by default (``None``: the document's top level): ``"mpc"`` for ``MPCConfig``,
    ``"ukf"`` for ``UKFConfig`` and ``"envelope"`` for ``EnvelopeConfig``, their tables of
    a ``simulate --config`` file (``magnus_mpc.settings``), so one combined file serves
    each. A ``None`` field is left out of the file and reads back as its default
    (``toml_table``).
    """

    _toml_section: str | None = None

    def to_dict(self) -> dict[str, float]:
        """Plain ``{field: value}`` mapping."""
        return {k: float(v) for k, v in asdict(self).items()}  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Build from a mapping; an unknown key is an error naming it."""
        return from_mapping(cls, data)

    @classmethod
    def _table(cls, section: str | types.EllipsisType | None) -> str | None:
        return cls._toml_section if section is ... else section

    def to_toml(self, path: str | Path | None = None,
                section: str | types.EllipsisType | None = ...) -> str:
        """Serialize to TOML text and optionally write ``path``.

        ``section``: the table to write under (default the class's own, ``_toml_section``;
        ``None``: the top level).
        """
        table, body = self._table(section), toml_table(self)
        text = tomli_w.dumps({table: body} if table else body)
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_toml(cls, source: str | Path,
                  section: str | types.EllipsisType | None = ...) -> Self:
        """Load from a TOML file path or TOML text.

        ``section``: the table to read (default the class's own, ``_toml_section``;
        ``None``: the top level). A missing table is a ``ValueError``; a field left out
        keeps its default.
        """
        table = cls._table(section)
        hint = (f" (section=None reads {cls.__name__}'s fields from the top level)"
                if table is not None else "")
        return cls.from_dict(load_toml_section(source, table, missing_hint=hint))


def toml_source_path(source: str | Path) -> Path | None:
    """The file ``source`` names, or ``None`` when it is TOML text (a string with a line
    break or an ``=``), as ``load_toml_section`` reads it."""
    if isinstance(source, Path):
        return source
    if isinstance(source, str) and "\n" not in source and "=" not in source:
        return Path(source)
    return None


def load_toml_section(source: str | Path, section: str | None = None, *,
                      missing_hint: str = "") -> dict[str, Any]:
    """Parse TOML from a path or text and return the table ``section`` (or the whole document).

    A missing table is a ``ValueError``; ``missing_hint`` is appended to its message.
    """
    where = "TOML"
    path = toml_source_path(source)
    if path is not None:
        where = f"TOML file {str(path)!r}"
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"cannot read {where}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"{where} is not UTF-8 text (TOML): byte {exc.start} is "
                             f"{exc.object[exc.start:exc.start + 1]!r}") from None
    else:
        text = str(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"invalid {where}: {exc}") from None
    if section is None:
        return doc
    if section not in doc or not isinstance(doc[section], dict):
        raise ValueError(f"{where} has no table [{section}]{missing_hint}")
    return doc[section]


def displaced_air_mass(p: Any) -> Any:
    """Mass of the air the cylinder displaces, ``rho pi r^2 l`` (kg), from a parameter
    vector in ``SystemParams.vector()``'s order (numbers or CasADi symbols): its buoyancy
    is this times ``g``, and it is the cylinder's added mass (238 kg for the study's
    cylinder, more than the ABM's own 150 kg; the study leaves it out, spec section 8)."""
    return p[4] * math.pi * p[3] ** 2 * p[2]


@dataclass(frozen=True)
class SystemParams(_TomlMixin):
    """Physical parameters of the airborne module and rope (the study's Appendix A).

    Attributes
    ----------
    m_abm : float
        Mass of the airborne module, kg (> 0).
    g : float
        Gravitational acceleration, m/s^2 (> 0).
    l_cyl : float
        Cylinder length, m (> 0).
    r_cyl : float
        Cylinder radius, m (> 0). The speed ratio is built on the radius.
    rho_air : float
        Air density, kg/m^3 (> 0).
    w_rope : float
        Rope weight per metre, N/m (>= 0); lumped at the ABM.
    """

    m_abm: float = 150.0
    g: float = 9.81
    l_cyl: float = 21.0
    r_cyl: float = 1.75
    rho_air: float = 1.18
    w_rope: float = 2.942

    def __post_init__(self) -> None:
        o = "SystemParams"
        check_types(self)
        check_range(o, "m_abm", self.m_abm, 0.0, 1e6, lo_open=True)
        check_range(o, "g", self.g, 0.0, 100.0, lo_open=True)
        check_range(o, "l_cyl", self.l_cyl, 0.0, 1e3, lo_open=True)
        check_range(o, "r_cyl", self.r_cyl, 0.0, 1e2, lo_open=True)
        check_range(o, "rho_air", self.rho_air, 0.0, 10.0, lo_open=True)
        check_range(o, "w_rope", self.w_rope, 0.0, 1e3)

    @property
    def buoyancy_N(self) -> float:
        """Buoyancy ``rho pi r^2 l g``, N."""
        return self.rho_air * math.pi * self.r_cyl**2 * self.l_cyl * self.g

    @property
    def weight_N(self) -> float:
        """Weight of the ABM ``m g``, N (the rope's weight is separate)."""
        return self.m_abm * self.g

    @property
    def displaced_air_mass_kg(self) -> float:
        """Mass of the displaced air ``rho pi r^2 l``, kg (the cylinder's added mass)."""
        return float(displaced_air_mass(self.vector()))

    def vector(self) -> np.ndarray:
        """Parameter vector in the order of ``magnus_mpc.model.PARAM_NAMES``."""
        return np.array([self.m_abm, self.g, self.l_cyl, self.r_cyl, self.rho_air, self.w_rope])


@dataclass(frozen=True)
class Limits(_TomlMixin):
    """Operating limits (spec section 5).

    Attributes
    ----------
    z_min : float
        Minimum altitude of the ABM, m.
    v_r_min, v_r_max : float
        Rope-speed range at the winch, m/s (+ = reel-out); ``v_r_min < 0 < v_r_max``.
    F_rw_min : float
        Minimum winch rope force, N (>= 0: a rope cannot push).
    F_rw_max : float
        Maximum winch rope force, N (the winch's rating; ``inf`` = bounded only
        through the ABM-side limit).
    F_r_max : float
        Rope strength: maximum ABM-side rope-force magnitude, N.
    omega_max : float
        Maximum speed ratio (edge of the coefficient maps), dimensionless, in (0, 7].
    l_r_max : float
        Maximum rope length, m (where a formulation frees the position).
    w_cyl_max : float
        Maximum cylinder spin magnitude, rad/s (``inf`` = no spin limit).
    """

    z_min: float = 32.0
    v_r_min: float = -6.0
    v_r_max: float = 4.0
    F_rw_min: float = 0.0
    F_rw_max: float = math.inf
    F_r_max: float = 50_000.0
    omega_max: float = 7.0
    l_r_max: float = 800.0
    w_cyl_max: float = math.inf

    def __post_init__(self) -> None:
        o = "Limits"
        check_types(self)
        check_range(o, "z_min", self.z_min, 0.0, 1e4)
        check_range(o, "v_r_min", self.v_r_min, -100.0, 0.0, hi_open=True)
        check_range(o, "v_r_max", self.v_r_max, 0.0, 100.0, lo_open=True)
        check_range(o, "F_rw_min", self.F_rw_min, 0.0, 1e7)
        check_range(o, "F_r_max", self.F_r_max, 0.0, 1e7, lo_open=True)
        check_range(o, "F_rw_max", self.F_rw_max, self.F_rw_min, math.inf,
                    lo_open=True, allow_inf=True)
        check_range(o, "omega_max", self.omega_max, 0.0, 7.0, lo_open=True)
        check_range(o, "l_r_max", self.l_r_max, 0.0, 1e5, lo_open=True)
        check_range(o, "w_cyl_max", self.w_cyl_max, 0.0, math.inf, lo_open=True, allow_inf=True)
        if self.z_min >= self.l_r_max:
            raise ValueError(
                f"Limits.z_min = {self.z_min!r} must be below Limits.l_r_max = {self.l_r_max!r} "
                "(the altitude cannot exceed the rope length)"
            )

    @classmethod
    def with_spin_limit_rpm(cls, rpm: float, **kw: float) -> Limits:
        """Limits with ``w_cyl_max = rpm * pi / 30`` (rpm > 0)."""
        check_range("Limits", "spin_limit_rpm", rpm, 0.0, math.inf, lo_open=True)
        return cls(w_cyl_max=rpm * math.pi / 30.0, **kw)
