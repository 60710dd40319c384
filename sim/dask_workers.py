"""Dask worker settings for campaigns: fewer interruptions of a run that holds the GIL.

A campaign run is one long pure-Python task. A dask.distributed worker interrupts it on
its event loop: the statistical profiler walks the task's stack every 10 ms, the
responsiveness tick fires every 20 ms, the system monitor every 0.5 s (the defaults).
:class:`QuietWorkers` pauses the profiler and slows the tick (1 s) and the monitor (5 s)
on every worker of the cluster, those that join later included, for as long as it is
registered, and restores the worker's own settings when the last campaign using it
unregisters (a count per worker: campaigns may overlap on one cluster). The heartbeat
and the memory monitor (which pauses or restarts a worker that runs out of memory) are
left alone; the scheduler's view of a worker's CPU and memory, which the system monitor
feeds, is up to 5 s old meanwhile.
"""

from __future__ import annotations

import uuid
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["QuietWorkers"]

#: Attribute of the worker holding the count of registered instances and what they changed.
_STATE = "_magnus_mpc_quiet_workers"
_PROFILER = ("profile", "profile-cycle")


class QuietWorkers(WorkerPlugin):
    """Slow a worker's housekeeping while a campaign uses it; undone on unregister.

    Each instance registers under a name of its own (``name``); the worker keeps the
    original settings until the last registered instance is removed.

    Parameters
    ----------
    tick_ms
        Event-loop responsiveness tick, ms (dask's default 20 ms).
    monitor_ms
        System monitor (CPU, memory and network figures for the dashboard and the
        heartbeat), ms (default 500).
    pause_profiler
        Stop the statistical profiler (the dashboard's profile page stays empty meanwhile).
    """

    def __init__(self, tick_ms: float = 1000.0, monitor_ms: float = 5000.0,
                 pause_profiler: bool = True) -> None:
        for field, v in (("tick_ms", tick_ms), ("monitor_ms", monitor_ms)):
            if not (isinstance(v, (int, float)) and 1.0 <= v <= 60_000.0):
                raise ValueError(f"{field} must be within [1, 60000] ms, got {v!r}")
        self.tick_ms = float(tick_ms)
        self.monitor_ms = float(monitor_ms)
        self.pause_profiler = bool(pause_profiler)
        self.name = f"magnus-mpc-quiet-workers-{uuid.uuid4().hex[:8]}"

    def setup(self, worker: Any) -> None:
        state = getattr(worker, _STATE, None)
        if state is not None:  # another campaign's instance already quieted this worker
            state["count"] += 1
            return
        pcs = worker.periodic_callbacks
        saved: dict[str, float] = {}
        for key, ms in (("tick", self.tick_ms), ("monitor", self.monitor_ms)):
            if key in pcs:
                saved[key] = pcs[key].callback_time
                pcs[key].callback_time = ms
        held: dict[str, Any] = {}
        if self.pause_profiler:
            # taken out of the table, not only stopped: a worker that joins later runs its
            # plugins' setup before it starts every callback of the table
            for key in _PROFILER:
                pc = pcs.pop(key, None)
                if pc is not None:
                    pc.stop()
                    held[key] = pc
        setattr(worker, _STATE, {"count": 1, "saved": saved, "held": held})

    def teardown(self, worker: Any) -> None:
        state = getattr(worker, _STATE, None)
        if state is None:
            return
        state["count"] -= 1
        if state["count"] > 0:
            return
        delattr(worker, _STATE)
        pcs = worker.periodic_callbacks
        for key, ms in state["saved"].items():
            if key in pcs:
                pcs[key].callback_time = ms
        running = "tick" in pcs and pcs["tick"].is_running()
        for key, pc in state["held"].items():
            pcs[key] = pc
            if running:  # else the worker starts it with the rest of its table
                pc.start()
