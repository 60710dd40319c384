"""Soak: a long MPC + UKF run on turbulent-18; memory, step time and counters in windows.

Usage::

    .venv/bin/python benchmarks/bench_soak.py [--duration 7200] [--window 600]
        [--controller mpc] [--estimator ukf] [--scenario turbulent-18] [--tracemalloc]
        [--seed N]

A logger samples the process RSS (and, with ``--tracemalloc``, the traced Python heap,
which slows the run) every 10 s of simulated time. Per window of ``--window`` s: RSS at
its end, controller and estimator step time (median, p99, ms), MPC fallbacks (shifted,
baseline, hold), estimator resets, mean winch power and the estimation error. The run
itself keeps every plant sample and every measurement (by design), so part of the RSS
growth is the record; ``record_bytes`` states it. With ``--tracemalloc`` the heap is also
snapshot at the middle of the run and at its end, and its growth over the second half is
split by the source file that allocated it (``heap_growth_by_file_MB``):
``heap_growth_outside_record_MB_per_h`` is what is left after the measurements the run
keeps (the sensors' ``Measurement`` objects and the run's list of them) and the UKF's
histories (bounded by ``UKFConfig.history_length``), i.e. a leak. Since the split is by
file, a leak inside the record's files would pass as record: the count of the garbage
collector's objects by type at the same two instants (``object_count_growth_by_type``)
shows whether anything but ``Measurement`` and ``UpdateRecord`` grows. (Allocation sites are
where a block was made, not what keeps it: a float made by the plant and kept as a
measurement's time counts outside the record. Under ``--tracemalloc`` the RSS also holds
the tracer's own tables and the middle snapshot, so read the heap figures, not the RSS.)
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import linecache
import os
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from magnus_mpc.cli.stack import build_stack
from sim.closed_loop import run
from sim.scenarios import load_scenario


def _rss_bytes() -> int:
    with open(f"/proc/{os.getpid()}/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


#: Files whose allocations are the run's own record of measurements (kept by design).
_RECORD_FILES = ("sim/sensors.py", "sim/closed_loop.py", "magnus_mpc/measurements.py")


class _Sampler:
    """RunLogger sampling memory and the estimator's counters."""

    def __init__(self, every_s: float, trace: bool, mid_s: float, end_s: float) -> None:
        self.every_s, self.trace, self.mid_s, self.end_s = every_s, trace, mid_s, end_s
        self.next_t = 0.0
        self.samples: list[dict[str, float]] = []
        #: ``(t, heap by allocating line)`` at the middle of the run and at its last
        #: sample, inside the loop (before the run's outputs are computed from its record;
        #: ``--tracemalloc``).
        self.snapshots: list[tuple[float, dict[str, int]]] = []
        #: Counts of the garbage collector's objects by type at the same two instants.
        self.census: list[collections.Counter[str]] = []

    def start(self, meta: dict[str, Any]) -> None:
        """Nothing to do before the first step."""

    def control_step(self, t: float, x_true: np.ndarray, estimate: Any, command: Any,
                     wind_true: np.ndarray) -> None:
        """Sample every ``every_s`` s of simulated time."""
        if t + 1e-9 < self.next_t:
            return
        self.next_t += self.every_s
        s = {"t": t, "rss": float(_rss_bytes()), "wall": time.perf_counter()}
        if self.trace:
            s["heap"] = float(tracemalloc.get_traced_memory()[0])
            late = t >= self.end_s - 1e-6  # sample instants carry rounding
            if len(self.snapshots) == (1 if late else 0) and t >= self.mid_s - 1e-6:
                gc.collect()
                self.census.append(collections.Counter(type(o).__name__
                                                       for o in gc.get_objects()))
                self.snapshots.append((t, _heap_by_line()))
        for k in ("resets", "divergences", "nonfinite"):
            s[k] = float(estimate.extra.get(k, np.nan)) if estimate.extra else np.nan
        self.samples.append(s)

    def finish(self, run: Any) -> None:
        """Nothing to do after the last step."""


def _heap_by_line() -> dict[str, int]:
    """Traced heap by allocating ``file:line``, bytes, without this benchmark's own (its
    census, made in ``collections``; the snapshot itself is dropped here, so that neither
    the next snapshot nor the next census holds it)."""
    own = [tracemalloc.Filter(False, m.__file__) for m in (collections, tracemalloc)]
    own.append(tracemalloc.Filter(False, __file__))
    snap = tracemalloc.take_snapshot().filter_traces(own)
    return {f"{st.traceback[0].filename}:{st.traceback[0].lineno}": st.size
            for st in snap.statistics("lineno")}


def _heap_growth(snapshots: list[tuple[float, dict[str, int]]]) -> dict[str, Any]:
    """Heap growth between the two snapshots, MB: by allocating file, the top source
    lines, the measurement record's share, the estimator's bounded histories' share
    (``UKFConfig.history_length`` entries at most), and what is left, per simulated hour."""
    (t0, s0), (t1, s1) = snapshots
    by_file: dict[str, float] = {}
    lines: list[tuple[float, str]] = []
    bounded = 0.0
    for key in s0.keys() | s1.keys():
        path, lineno = key.rsplit(":", 1)
        name = path
        for root in ("/sim/", "/magnus_mpc/"):
            if root in name:
                name = root[1:] + name.split(root, 1)[1]
        mb = (s1.get(key, 0) - s0.get(key, 0)) / 1e6
        by_file[name] = by_file.get(name, 0.0) + mb
        src = linecache.getline(path, int(lineno)).strip()
        if name == "magnus_mpc/estimation/ukf.py" and any(
                k in src for k in ("history.append", "joint_nis.append", "step_times_s.append")):
            bounded += mb
        lines.append((mb, f"{name}:{lineno}: {src[:60]}"))
    record = sum(by_file.get(k, 0.0) for k in _RECORD_FILES)
    outside = sum(by_file.values()) - record - bounded
    hours = max(t1 - t0, 1e-9) / 3600.0
    return {"heap_growth_window_s": [t0, t1],
            "heap_growth_by_file_MB": {k: round(v, 3) for k, v in sorted(
                by_file.items(), key=lambda kv: -abs(kv[1]))[:8]},
            "heap_growth_top_lines_MB": {k: round(v, 3) for v, k in sorted(
                lines, key=lambda vk: -abs(vk[0]))[:8]},
            "heap_growth_record_MB": round(record, 3),
            "heap_growth_bounded_histories_MB": round(bounded, 3),
            "heap_growth_outside_record_MB_per_h": round(outside / hours, 3)}


def _type_growth(first: collections.Counter[str], last: collections.Counter[str]
                 ) -> dict[str, Any]:
    """Types of the garbage collector's objects whose count grew between the snapshots
    (the record's ``Measurement`` and the UKF's bounded ``UpdateRecord`` are expected;
    anything else that keeps growing is a leak the file split could hide)."""
    d = last.copy()
    d.subtract(first)
    d.pop("Counter", None)  # this benchmark's first census
    return {"object_count_growth_by_type": {k: v for k, v in d.most_common(6) if v > 0}}


def _pct(v: np.ndarray) -> dict[str, float]:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": float("nan"), "p99": float("nan")}
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=7200.0, help="simulated s (2 h)")
    ap.add_argument("--window", type=float, default=600.0, help="window length, s")
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--estimator", default="ukf")
    ap.add_argument("--scenario", default="turbulent-18")
    ap.add_argument("--tracemalloc", action="store_true")
    ap.add_argument("--seed", type=int, default=None)
    a = ap.parse_args()
    if not (a.duration > 0 and 0 < a.window <= a.duration):
        ap.error("need --duration > 0 and 0 < --window <= --duration")
    if a.seed is not None and a.seed < 0:
        ap.error(f"--seed = {a.seed} must be >= 0")
    try:  # before any work: a bad name is one line, not a traceback
        sc = load_scenario(a.scenario).with_(duration_s=a.duration)
        stack = build_stack(a.controller, a.estimator, sc)
    except ValueError as exc:
        ap.error(str(exc))
    if a.tracemalloc:
        tracemalloc.start()
    sampler = _Sampler(10.0, a.tracemalloc, 0.5 * a.duration, a.duration - 10.0)
    rss0 = _rss_bytes()
    tic = time.perf_counter()
    r = run(stack.controller, scenario=sc, estimator=stack.estimator, x0=stack.x0,
            seed=a.seed, logger=sampler)
    wall = time.perf_counter() - tic
    c = r.control
    tc = c["t"]
    step_ms = np.asarray(c["step_s"]) * 1e3
    est_ms = np.asarray(c.get("estimator_step_s", np.full(len(tc), np.nan))) * 1e3
    n_sub = max(1, round((tc[1] - tc[0]) / (r.t[1] - r.t[0]))) if len(tc) > 1 else 1
    idx = np.minimum(np.arange(len(tc)) * n_sub, len(r.t) - 1)
    pos_err = np.linalg.norm(c["x_est"][:, :2] - r.x[idx, :2], axis=1)
    smp = sampler.samples
    st = np.array([s["t"] for s in smp])
    windows = []
    edges = np.arange(0.0, r.duration_s + 1e-9, a.window)
    for w0 in edges[:-1] if len(edges) > 1 else edges:
        w1 = w0 + a.window
        m = (tc >= w0) & (tc < w1)
        mp = (r.t >= w0) & (r.t < w1)
        ms = (st >= w0) & (st < w1)
        last = smp[int(np.nonzero(ms)[0][-1])] if ms.any() else None
        first = smp[int(np.nonzero(ms)[0][0])] if ms.any() else None
        win = {"t0_s": float(w0), "t1_s": float(w1),
               "controller_step_ms": _pct(step_ms[m]), "estimator_step_ms": _pct(est_ms[m]),
               "mean_winch_power_W": float(np.mean(r.outputs["P"][mp])) if mp.any() else None,
               "position_error_rms_m": float(np.sqrt(np.mean(pos_err[m] ** 2)))
               if m.any() else None,
               "rss_MB_end": last["rss"] / 1e6 if last else None}
        for k in ("fallback_shifted", "fallback_baseline", "fallback_hold"):
            win[k] = int(np.nansum(c[k][m])) if k in c else 0  # absent: never happened
        if last and first:
            win["estimator_resets"] = last["resets"] - first["resets"]
            if a.tracemalloc:
                win["heap_MB_end"] = last["heap"] / 1e6
        windows.append(win)
    record = (sum(v.nbytes for v in (r.t, r.x, r.u, r.wind))
              + sum(v.nbytes for v in r.outputs.values())
              + sum(np.asarray(v).nbytes for v in c.values()))
    rss = np.array([s["rss"] for s in smp])
    half = len(rss) // 2
    # growth over the second half, per hour of simulated time (the first half warms up)
    growth = (float((rss[-1] - rss[half]) / max(st[-1] - st[half], 1e-9) * 3600.0)
              if len(rss) > 3 else None)
    first_w, last_w = windows[0], windows[-1]
    print(json.dumps({
        "scenario": a.scenario, "controller": a.controller, "estimator": a.estimator,
        "duration_s": r.duration_s, "terminated_early": r.terminated_early,
        "wall_s": wall, "realtime_factor": r.realtime_factor,
        "average_power_W": r.metrics.average_power_W, "cycles": r.metrics.cycles,
        "rss_MB_start": rss0 / 1e6, "rss_MB_end": float(rss[-1]) / 1e6 if len(rss) else None,
        "rss_growth_MB_per_h_second_half": None if growth is None else growth / 1e6,
        "record_bytes": int(record), "measurements": len(r.measurements),
        "controller_step_ms_first_window": first_w["controller_step_ms"],
        "controller_step_ms_last_window": last_w["controller_step_ms"],
        "estimator_step_ms_first_window": first_w["estimator_step_ms"],
        "estimator_step_ms_last_window": last_w["estimator_step_ms"],
        "fallbacks": {k: int(np.nansum(c[k])) if k in c else 0 for k in
                      ("fallback_shifted", "fallback_baseline", "fallback_hold")},
        "estimator_resets": smp[-1]["resets"] if smp else None,
        "estimator_divergences": smp[-1]["divergences"] if smp else None,
        **(_heap_growth(sampler.snapshots) if len(sampler.snapshots) == 2 else {}),
        **(_type_growth(*sampler.census) if len(sampler.census) == 2 else {}),
        **({"heap_note": "no heap figures: the run ended before its second snapshot "
            "(needs --duration >= 40 s and no early termination)"}
           if a.tracemalloc and len(sampler.snapshots) < 2 else {}),
        "windows": windows,
    }))


if __name__ == "__main__":
    main()
