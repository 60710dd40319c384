"""``Cycle``: an optimized periodic cycle, the MPC's reference.

A ``Cycle`` holds the collocation solution on its dense grid (every interval
start and collocation point, in time order, the end point ``t_f`` included)
and interpolates it with the collocation polynomials themselves, so
``cycle.at(t)`` is exactly the trajectory the optimizer certified.

Units: time s, state ``[x, z, vx, vz]`` (m, m, m/s, m/s), controls
``[F_rw, w_cyl]`` (N, rad/s), power W, energy J.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magnus_mpc.files import mkstemp_shared
from magnus_mpc.params import Limits, SystemParams
from magnus_mpc.site import WindProfile

__all__ = ["FORMAT_VERSION", "Cycle", "ParamsMismatchError", "json_safe"]

FORMAT_VERSION = 1
#: First bytes of a .npz (a zip archive; the second: an empty one).
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
#: Scales used by ``progress_of`` to compare states: m, m, m/s, m/s.
PROGRESS_STATE_SCALE = np.array([100.0, 100.0, 10.0, 10.0])


class ParamsMismatchError(ValueError):
    """A cycle file was made for other parameters than the caller expects."""


@dataclass(frozen=True)
class Cycle:
    """A periodic cycle on its collocation grid.

    Attributes
    ----------
    t : (M,) array
        Grid times from 0 to ``cycle_time_s`` inclusive, s. The grid is
        ``n_intervals`` collocation intervals of ``degree + 1`` points that
        share their end points (``M = n_intervals * degree + 1``).
    x : (M, 4) array
        State ``[x, z, vx, vz]`` (m, m, m/s, m/s).
    u : (M, 2) array
        Controls ``[F_rw, w_cyl]`` (N, rad/s).
    phase : (M,) int array
        Index into ``phase_labels`` of each grid point (a boundary belongs to the later phase).
    phase_labels : tuple of str
        Phase names (``A`` ascend, ``D`` descend, ...).
    phase_durations_s : tuple of float
        Duration of each phase, s.
    P : (M,) array
        Winch power ``F_rw * v_r``, W (+ = generated).
    interval_tau : (degree + 1,) array
        Normalized positions of the points inside one interval (0, then the Radau points).
    average_power_W : float
        Power-only average ``(1/t_f) integral P dt``, W (the study's figure).
    net_objective_W : float
        ``(integral P dt - rate penalty) / t_f``, W.
    energy_J : float
        ``integral P dt`` over one cycle, J (net of reel-in).
    penalty_J : float
        The rate penalty over one cycle, J.
    solver : dict
        ``status`` (IPOPT's), ``accepted``, ``iterations``, ``solve_time_s``,
        ``n_starts``, ``best_start``, ``starts`` (per-start summaries).
    metadata : dict
        ``params`` (SystemParams fields), ``formulation`` (its ``describe()``:
        limits, wind, penalty, mesh), ``spin_sign_eps``, ``format_version``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    phase_labels: tuple[str, ...]
    phase_durations_s: tuple[float, ...]
    P: np.ndarray
    interval_tau: np.ndarray
    average_power_W: float
    net_objective_W: float
    energy_J: float
    penalty_J: float
    solver: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    # ----- basic figures ------------------------------------------------------------------
    @property
    def cycle_time_s(self) -> float:
        """Cycle duration ``t_f``, s."""
        return float(self.t[-1])

    @property
    def degree(self) -> int:
        """Collocation degree (points per interval minus one)."""
        return len(self.interval_tau) - 1

    @property
    def n_intervals(self) -> int:
        """Number of collocation intervals over the cycle."""
        return (len(self.t) - 1) // self.degree

    @property
    def accepted(self) -> bool:
        """Whether the solver's status was mapped to accepted."""
        return bool(self.solver.get("accepted", False))

    @property
    def params(self) -> SystemParams:
        """The ``SystemParams`` the cycle was optimized for."""
        return SystemParams.from_dict(self.metadata["params"])

    @property
    def wind(self) -> WindProfile:
        """The ``WindProfile`` the cycle was optimized for."""
        return WindProfile(**self.metadata["formulation"]["wind"])

    @property
    def formulation_name(self) -> str:
        """Name of the formulation that made the cycle (e.g. ``"4-3"``)."""
        return str(self.metadata["formulation"]["name"])

    @property
    def limits(self) -> Limits:
        """The ``Limits`` the cycle was optimized under."""
        raw = self.metadata["formulation"]["limits"]
        return Limits.from_dict({k: (math.inf if v is None else v) for k, v in raw.items()})

    def phase_start_s(self, phase: int | str) -> float:
        """Start time of a phase (index or label), s."""
        i = self._phase_index(phase)
        return float(sum(self.phase_durations_s[:i]))

    def _phase_index(self, phase: int | str) -> int:
        if isinstance(phase, str):
            if phase not in self.phase_labels:
                raise ValueError(f"phase {phase!r} is not one of {', '.join(self.phase_labels)}")
            return self.phase_labels.index(phase)
        if not 0 <= int(phase) < len(self.phase_labels):
            raise ValueError(f"phase index {phase!r} outside 0..{len(self.phase_labels) - 1}")
        return int(phase)

    # ----- interpolation ------------------------------------------------------------------
    def _interp(self, tq: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Lagrange interpolation on each collocation interval (periodic in t)."""
        d = self.degree
        tf = self.cycle_time_s
        tq = np.mod(np.asarray(tq, float), tf)
        starts = self.t[::d]  # interval starts and t_f
        k = np.clip(np.searchsorted(starts, tq, side="right") - 1, 0, self.n_intervals - 1)
        h = starts[k + 1] - starts[k]
        tau = (tq - starts[k]) / h
        out = np.zeros((len(tq), values.shape[1]))
        nodes = self.interval_tau
        for j in range(d + 1):
            lj = np.ones_like(tau)
            for r in range(d + 1):
                if r != j:
                    lj *= (tau - nodes[r]) / (nodes[j] - nodes[r])
            out += lj[:, None] * values[k * d + j]
        return out

    def at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and controls at time ``t`` (s, taken modulo ``t_f``).

        Returns ``(x, u)``: shapes (4,), (2,) for a scalar ``t``, (n, 4), (n, 2) for an array.
        """
        scalar = np.ndim(t) == 0
        tq = np.atleast_1d(np.asarray(t, float))
        xu = self._interp(tq, np.hstack([self.x, self.u]))
        if scalar:
            return xu[0, :4], xu[0, 4:]
        return xu[:, :4], xu[:, 4:]

    def at_progress(self, s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``at(s * t_f)``: state and controls at cycle progress ``s`` (taken modulo 1)."""
        return self.at(np.mod(s, 1.0) * self.cycle_time_s)

    def at_phase(self, phase: int | str, fraction: float) -> tuple[np.ndarray, np.ndarray]:
        """State and controls at ``fraction`` in [0, 1] of a phase (index or label)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"fraction = {fraction!r} must be in [0, 1]")
        i = self._phase_index(phase)
        return self.at(self.phase_start_s(i) + fraction * self.phase_durations_s[i])

    def progress_of(
        self, x: np.ndarray, *, hint: float | None = None, window: float = 0.15,
        samples: int = 2000,
    ) -> float:
        """Cycle progress ``s`` in [0, 1) of the reference point nearest to state ``x``.

        Distance is Euclidean in the state scaled by (100 m, 100 m, 10 m/s,
        10 m/s). With ``hint`` (the previous progress), only ``s`` within
        ``hint +- window`` is searched, which keeps the synchronization
        monotone through the places where the orbit passes near itself.
        The result is refined by a golden-section search to ~1e-6.
        """
        x = np.asarray(x, float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            raise ValueError(f"progress_of: x must be 4 finite numbers, got {x!r}")
        if hint is None:
            grid = np.linspace(0.0, 1.0, samples, endpoint=False)
        else:
            if not 0.0 < window <= 0.5:
                raise ValueError(f"progress_of: window = {window!r} must be in (0, 0.5]")
            n = max(16, int(samples * 2 * window))
            grid = hint + np.linspace(-window, window, n)

        def dist(s: np.ndarray) -> np.ndarray:
            xs, _ = self.at_progress(np.atleast_1d(s))
            return np.sum(((xs - x) / PROGRESS_STATE_SCALE) ** 2, axis=1)

        dd = dist(grid)
        i = int(np.argmin(dd))
        step = grid[1] - grid[0]
        a, b = grid[i] - step, grid[i] + step
        g = (math.sqrt(5.0) - 1.0) / 2.0
        c, e = b - g * (b - a), a + g * (b - a)
        fc, fe = dist(c)[0], dist(e)[0]
        while b - a > 1e-7:
            if fc < fe:
                b, e, fe = e, c, fc
                c = b - g * (b - a)
                fc = dist(c)[0]
            else:
                a, c, fc = c, e, fe
                e = a + g * (b - a)
                fe = dist(e)[0]
        return float(np.mod(0.5 * (a + b), 1.0))

    # ----- persistence --------------------------------------------------------------------
    def _meta_json(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "phase_labels": list(self.phase_labels),
            "phase_durations_s": list(self.phase_durations_s),
            "average_power_W": self.average_power_W,
            "net_objective_W": self.net_objective_W,
            "energy_J": self.energy_J,
            "penalty_J": self.penalty_J,
            "cycle_time_s": self.cycle_time_s,
            "solver": self.solver,
            "metadata": self.metadata,
        }

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, arrays + embedded JSON) and ``path.json`` (the same metadata).

        Both are written atomically (temporary file, then rename). Returns the .npz path.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(
                ".npz")
        meta = json.dumps(json_safe(self._meta_json()), indent=1, allow_nan=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = dict(t=self.t, x=self.x, u=self.u, phase=self.phase, P=self.P,
                      interval_tau=self.interval_tau, metadata_json=np.array(meta))
        _write_atomic(path, lambda fh: np.savez(fh, **arrays))
        _write_atomic(path.with_suffix(".json"), lambda fh: fh.write(meta.encode()))
        return path

    @classmethod
    def load(
        cls, path: str | Path, *, expected_params: SystemParams | None = None,
        expected_limits: Limits | None = None,
    ) -> Cycle:
        """Read a cycle written by ``save``.

        With ``expected_params`` / ``expected_limits``, raise ``ParamsMismatchError``
        (a ``ValueError``) naming every field whose value differs.
        """
        path = Path(path)
        try:
            with path.open("rb") as fh:
                magic = fh.read(4)
        except OSError as exc:
            raise ValueError(f"cannot read cycle file {str(path)!r}: "
                             f"{exc.strerror or exc}") from None
        if magic not in _ZIP_MAGIC:
            raise ValueError(f"{path}: not a cycle file (not a NumPy .npz archive)")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except ValueError as exc:  # object arrays: never unpickled
            why = "it holds Python objects, which are never loaded" if "pickle" in str(exc) \
                else f"a damaged .npz archive: {exc}"
            raise ValueError(f"{path}: not a cycle file ({why})") from None
        except (OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: not a cycle file (a damaged .npz archive: {exc})") \
                from None
        missing = {"t", "x", "u", "phase", "P", "interval_tau", "metadata_json"} - set(arrays)
        if missing:
            raise ValueError(f"{path}: not a cycle file (it lacks the arrays "
                             f"{', '.join(sorted(missing))})")
        try:
            meta = json.loads(str(arrays["metadata_json"]))
        except ValueError:
            meta = None
        if not isinstance(meta, dict):
            raise ValueError(f"{path}: not a cycle file (its metadata_json is not a JSON "
                             "object)")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"cycle file {str(path)!r} has format version "
                             f"{meta.get('format_version')!r}; expected {FORMAT_VERSION}")
        try:
            cyc = cls(
                t=arrays["t"], x=arrays["x"], u=arrays["u"],
                phase=arrays["phase"].astype(int), phase_labels=tuple(meta["phase_labels"]),
                phase_durations_s=tuple(meta["phase_durations_s"]), P=arrays["P"],
                interval_tau=arrays["interval_tau"], average_power_W=meta["average_power_W"],
                net_objective_W=meta["net_objective_W"], energy_J=meta["energy_J"],
                penalty_J=meta["penalty_J"], solver=meta["solver"], metadata=meta["metadata"],
            )
            if expected_params is not None:
                _check_same("params", cyc.metadata["params"], expected_params.to_dict(), path)
            if expected_limits is not None:
                _check_same("limits", cyc.limits.to_dict(), expected_limits.to_dict(), path)
        except KeyError as exc:
            raise ValueError(f"{path}: not a cycle file (its metadata lacks {exc})") from None
        return cyc


def _write_atomic(path: Path, write: Callable[[Any], object]) -> None:
    """``write(binary file)`` to a temporary file, give it the umask's mode, rename to ``path``."""
    fd, tmp = mkstemp_shared(path.parent, f".{path.name}.", ".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _check_same(what: str, stored: dict[str, float], expected: dict[str, float],
                path: Path) -> None:
    diffs = []
    for k in sorted(set(stored) | set(expected)):
        a, b = stored.get(k), expected.get(k)
        same = a is not None and b is not None and (
            a == b or (math.isfinite(a) and math.isfinite(b)
                       and math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)))
        if not same:
            diffs.append(f"{k} (file {a!r}, expected {b!r})")
    if diffs:
        raise ParamsMismatchError(
            f"cycle file {str(path)!r} was made for other {what}: " + "; ".join(diffs)
        )


def json_safe(o: Any) -> Any:
    """Plain JSON types: NumPy scalars and arrays converted, non-finite floats to ``None``."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    return o
