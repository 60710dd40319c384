"""Dask worker settings for campaigns: fewer interruptions of a run that holds the GIL.

A campaign run is one long pure-Python task. A dask.distributed worker interrupts it on
its event loop: the statistical profiler walks the task's stack every 10 ms, the
responsiveness tick fires every 20 ms, the system monitor every 0.5 s (the defaults).
:class:`QuietWorkers` pauses the profiler and slows the tick (1 s) and the monitor (5 s)
on every worker of the cluster for as long as it is registered, and restores the
worker's own settings when it is unregistered. The heartbeat and the memory monitor
(which pauses or restarts a worker that runs out of memory) are left alone.
"""

from __future__ import annotations

from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["QuietWorkers"]


class QuietWorkers(WorkerPlugin):
    """Slow a worker's housekeeping while a campaign uses it; undone on unregister.

    Parameters
    ----------
    tick_ms
        Event-loop responsiveness tick, ms (dask's default 20 ms).
    monitor_ms
        System monitor (CPU, memory, network figures for the dashboard), ms (default 500).
    pause_profiler
        Stop the statistical profiler (the dashboard's profile page stays empty meanwhile).
    """

    name = "magnus-mpc-quiet-workers"

    def __init__(self, tick_ms: float = 1000.0, monitor_ms: float = 5000.0,
                 pause_profiler: bool = True) -> None:
        for field, v in (("tick_ms", tick_ms), ("monitor_ms", monitor_ms)):
            if not (isinstance(v, (int, float)) and 1.0 <= v <= 60_000.0):
                raise ValueError(f"{field} must be within [1, 60000] ms, got {v!r}")
        self.tick_ms = float(tick_ms)
        self.monitor_ms = float(monitor_ms)
        self.pause_profiler = bool(pause_profiler)
        self._saved: dict[str, float | None] = {}

    def setup(self, worker: Any) -> None:
        pcs = worker.periodic_callbacks
        self._saved = {}
        for key, ms in (("tick", self.tick_ms), ("monitor", self.monitor_ms)):
            if key in pcs:
                self._saved[key] = pcs[key].callback_time
                pcs[key].callback_time = ms
        if self.pause_profiler:
            for key in ("profile", "profile-cycle"):
                if key in pcs and pcs[key].is_running():
                    pcs[key].stop()
                    self._saved[key] = None  # None: was running, start it again

    def teardown(self, worker: Any) -> None:
        pcs = worker.periodic_callbacks
        for key, ms in self._saved.items():
            if key not in pcs:
                continue
            if ms is None:
                pcs[key].start()
            else:
                pcs[key].callback_time = ms
        self._saved = {}
