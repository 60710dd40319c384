"""Controller-stack settings as one document: tables ``mpc``, ``ukf``, ``envelope`` and
``reference``.

The same document is ``magnus-mpc simulate --config FILE.toml`` and one entry of a
campaign grid's ``[settings.NAME]`` tables (``sim.campaign``)::

    [mpc]
    force_margin_per_sigma = 1000.0   # MPCConfig fields
    [ukf]
    accel_psd_m2_s3 = 0.3             # UKFConfig fields
    [envelope]
    cut_out_m_s = 24.0                # EnvelopeConfig fields
    [reference]
    speed_margin = 0.3                # m/s: build_stack's reference_speed_margin

Each config's ``from_toml(path)`` reads its own table of such a file
(``MPCConfig.from_toml``, ``UKFConfig.from_toml``, ``EnvelopeConfig.from_toml``), and
``StackSettings(...).to_toml(path)`` writes one (a ``None`` field is left out: it reads
back as its default, ``None``). A table left out keeps the defaults. Given explicitly,
the ``[ukf]`` table is used as written: the stack does not widen the wind model to the
site's turbulence (see ``magnus_mpc.cli.stack.build_stack``;
``magnus_mpc.cli.stack.site_ukf_config`` gives the widened values, to copy into the
table).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from magnus_mpc.control.mpc import MPCConfig
from magnus_mpc.control.reference_cache import V_R_MARGIN_MAX_M_S
from magnus_mpc.control.supervisor import EnvelopeConfig
from magnus_mpc.estimation.ukf import UKFConfig
from magnus_mpc.params import check_range, load_toml_section, toml_table, unknown_keys_message

__all__ = ["REFERENCE_KEYS", "SETTINGS_TABLES", "StackSettings"]

#: The tables a settings document may hold.
SETTINGS_TABLES: tuple[str, ...] = ("mpc", "ukf", "envelope", "reference")

#: The ``[reference]`` table's keys: how the stack builds the MPC's tracking reference.
REFERENCE_KEYS: tuple[str, ...] = ("speed_margin",)


def _key(k: str) -> str:
    """A key as an error message shows it: quoted unless a plain name."""
    return k if k.isidentifier() else repr(k)


@dataclass(frozen=True)
class StackSettings:
    """The settings of one controller stack.

    Attributes
    ----------
    mpc : MPCConfig or None
        The MPC's settings (``None``: the defaults, with the plant's actuators filled in
        by the stack).
    ukf : UKFConfig or None
        The UKF's settings (``None``: the defaults, widened to the site's turbulence).
    envelope : EnvelopeConfig
        The operating envelope's supervisor settings.
    reference_speed_margin : float or None
        How far inside the rope-speed limits the MPC's tracking reference is optimized,
        m/s, in [0, 2] (``[reference] speed_margin``; ``None``: the default, 0.1 m/s;
        ``build_stack(reference_speed_margin=...)``). Used by the MPC only.
    """

    mpc: MPCConfig | None = None
    ukf: UKFConfig | None = None
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    reference_speed_margin: float | None = None

    def __post_init__(self) -> None:
        if self.reference_speed_margin is not None:
            check_range("reference", "speed_margin", self.reference_speed_margin, 0.0,
                        V_R_MARGIN_MAX_M_S)

    @classmethod
    def from_dict(cls, doc: dict[str, Any], where: str = "settings") -> StackSettings:
        """Build from a mapping of tables; ``where`` names the document in errors.

        A key outside the three tables, an unknown table or a bad field is a
        ``ValueError`` naming it.
        """
        if not isinstance(doc, dict):
            raise ValueError(f"{where} must be a table of tables ({', '.join(SETTINGS_TABLES)}),"
                             f" got {doc!r}")
        loose = sorted(k for k, v in doc.items() if not isinstance(v, dict))
        if loose:
            given = ", ".join(f"{_key(k)} = {doc[k]!r}" for k in loose)
            hint = (" (this looks like a campaign grid: magnus-mpc campaign --grid)"
                    if "controllers" in doc else "")
            raise ValueError(f"{where}: {given} must sit in a table ([mpc], [ukf], "
                             f"[envelope] or [reference]), not at the top level{hint}")
        unknown = sorted(set(doc) - set(SETTINGS_TABLES))
        if unknown:
            raise ValueError(f"{where}: unknown table(s) {', '.join(map(_key, unknown))}; allowed: "
                             f"{', '.join(SETTINGS_TABLES)}")
        ref = doc.get("reference", {})
        bad = sorted(set(ref) - set(REFERENCE_KEYS))
        if bad:
            raise ValueError(unknown_keys_message(f"{where}: [reference]", bad, REFERENCE_KEYS))
        try:
            return cls(mpc=MPCConfig.from_dict(doc["mpc"]) if "mpc" in doc else None,
                       ukf=UKFConfig.from_dict(doc["ukf"]) if "ukf" in doc else None,
                       envelope=(EnvelopeConfig.from_dict(doc["envelope"])
                                 if "envelope" in doc else EnvelopeConfig()),
                       reference_speed_margin=ref.get("speed_margin"))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> StackSettings:
        """Load a settings file (TOML)."""
        return cls.from_dict(load_toml_section(Path(path)), str(path))

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The document's tables: ``mpc`` and ``ukf`` where given (``None`` leaves the table
        out: the stack's defaults), ``envelope`` always, ``reference`` where its margin is
        set. A ``None`` field is left out of its table and reads back as its default,
        ``None`` (``params.toml_table``)."""
        tables = {"mpc": self.mpc, "ukf": self.ukf, "envelope": self.envelope}
        out = {k: toml_table(v) for k, v in tables.items() if v is not None}
        if self.reference_speed_margin is not None:
            out["reference"] = {"speed_margin": float(self.reference_speed_margin)}
        return out

    def to_toml(self, path: str | Path | None = None) -> str:
        """The settings as a ``simulate --config`` file (TOML text), written to ``path`` if
        given; ``from_toml`` reads it back to equal settings (one config alone:
        ``cfg.to_toml(path)`` writes its own table)."""
        text = tomli_w.dumps(self.to_dict())
        if path is not None:
            Path(path).write_text(text)
        return text
