"""Tracking references: optimal cycles with backed-off limits, cached on disk.

The optimal cycle rides several limits at once (full rope force at full
reel-out speed, maximum rope length). A tracking controller needs room to
correct: its reference is the optimal cycle of the study's formulation 4,
case 3 (periodic state and controls) re-optimized under limits tightened by a
``ReferenceBackoff``, while the controller's own constraints stay at the true
limits. The price is a few per cent of the optimum's power (measured and
reported next to the tracking figures); the gain is a reference the
controller can actually hold.

Cycles are cached under ``cache_dir()/cycles``, keyed by a hash of everything
that makes them: parameters, limits, back-off, wind profile, formulation and
the cache format.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from magnus_mpc.cycle import Cycle, formulation, optimize
from magnus_mpc.packed import cache_dir
from magnus_mpc.params import Limits, SystemParams, check_range
from magnus_mpc.site import WindProfile

__all__ = ["V_R_MARGIN_MAX_M_S", "ReferenceBackoff", "tracking_reference"]

_CACHE_FORMAT = 1
#: Largest rope-speed margin ``ReferenceBackoff.v_r`` takes, m/s.
V_R_MARGIN_MAX_M_S = 2.0


@dataclass(frozen=True)
class ReferenceBackoff:
    """How far inside the true limits the tracking reference is optimized.

    Attributes
    ----------
    v_r : float
        Rope-speed margin at both ends, m/s.
    F_r : float
        ABM-side rope-force margin, N.
    l_r : float
        Rope-length margin, m.
    z : float
        Altitude margin, m.
    omega : float
        Speed-ratio margin, dimensionless.
    F_rate_max : float or None
        Largest winch-force rate of the reference, N/s (``None``: free).
    spin_rate_max : float or None
        Largest spin acceleration of the reference, rad/s^2 (``None``: free). An optimal
        cycle left free asks for up to ~20 rad/s^2 at the turnarounds. Bounding it (e.g.
        at 4 rad/s^2 for a 5 rad/s^2 drive) was measured to *lower* calm tracking from
        100 % to 92 % of the reference's power without helping on the full plant, so it
        is off by default.
    """

    v_r: float = 0.1
    F_r: float = 500.0
    l_r: float = 2.0
    z: float = 2.0
    omega: float = 0.1
    F_rate_max: float | None = None
    spin_rate_max: float | None = None

    def __post_init__(self) -> None:
        for name, hi in (("v_r", V_R_MARGIN_MAX_M_S), ("F_r", 1e4), ("l_r", 100.0), ("z", 100.0),
                         ("omega", 2.0)):
            check_range("ReferenceBackoff", name, getattr(self, name), 0.0, hi)
        if (self.F_rate_max is None) != (self.spin_rate_max is None):
            raise ValueError("ReferenceBackoff: give both F_rate_max and spin_rate_max, or "
                             "neither")
        if self.F_rate_max is not None:
            check_range("ReferenceBackoff", "F_rate_max", self.F_rate_max, 0.0, 1e8,
                        lo_open=True)
            check_range("ReferenceBackoff", "spin_rate_max", self.spin_rate_max, 0.0, 1e4,
                        lo_open=True)

    def apply(self, limits: Limits) -> Limits:
        """The tightened limits."""
        d = limits.to_dict()
        d.update(v_r_max=limits.v_r_max - self.v_r, v_r_min=limits.v_r_min + self.v_r,
                 F_r_max=limits.F_r_max - self.F_r, l_r_max=limits.l_r_max - self.l_r,
                 z_min=limits.z_min + self.z, omega_max=limits.omega_max - self.omega)
        return Limits.from_dict(d)


def _key(params: SystemParams, limits: Limits, wind: WindProfile, backoff: ReferenceBackoff,
         n_starts: int) -> str:
    blob = json.dumps({"params": params.to_dict(), "limits": limits.to_dict(),
                       "wind": asdict(wind), "backoff": asdict(backoff), "formulation": "4-3",
                       "n_starts": n_starts, "format": _CACHE_FORMAT},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def tracking_reference(
    params: SystemParams | None = None,
    limits: Limits | None = None,
    wind: WindProfile | None = None,
    backoff: ReferenceBackoff | None = None,
    *,
    n_starts: int = 3,
    cache: bool = True,
    folder: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> Cycle:
    """The tracking reference for a site: formulation 4-3 under backed-off limits.

    Parameters
    ----------
    params, limits
        The machine and its true limits (defaults: the study's).
    wind
        Mean wind at the site (default: the study's 10 m/s uniform).
    backoff
        Margins of the reference inside ``limits``.
    n_starts
        Optimizer starts on a cache miss.
    cache
        Read and write the on-disk cache.
    folder
        Cache folder (default ``cache_dir() / "cycles"``).
    progress
        Receives one-line progress messages (cache hit, optimizer stages).

    Raises
    ------
    magnus_mpc.cycle.CycleOptimizationError
        When the optimizer does not converge (nothing is cached then).
    """
    params = params if params is not None else SystemParams()
    limits = limits if limits is not None else Limits()
    wind = wind if wind is not None else WindProfile()
    backoff = backoff if backoff is not None else ReferenceBackoff()
    tight = backoff.apply(limits)
    path = Path(folder) if folder is not None else cache_dir() / "cycles"
    path = path / f"ref43_{_key(params, limits, wind, backoff, n_starts)}.npz"
    if cache and path.exists():
        if progress:
            progress(f"reference cycle: cached {path}")
        return Cycle.load(path, expected_params=params)
    if progress:
        shape = {"uniform": "uniform", "power": "power-law", "log": "logarithmic"}.get(
            wind.kind, wind.kind)
        progress(f"reference cycle: optimizing formulation 4-3 for {wind.speed_m_s:g} m/s "
                 f"({shape} wind profile) under backed-off limits")
    form = formulation(4, 3, limits=tight, wind=wind)
    if backoff.F_rate_max is not None:
        form = replace(form, rate_limits=(backoff.F_rate_max, backoff.spin_rate_max))
    cyc = optimize(form, params, n_starts=n_starts, progress=progress)
    if cache:
        cyc.save(path)
    return cyc
