"""Progress on stderr for long runs, as a closed-loop logger, and a logger fan-out."""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

__all__ = ["ProgressLogger", "TeeLogger"]


class ProgressLogger:
    """Prints ``simulated / total s, real-time factor`` on one refreshed line.

    Parameters
    ----------
    duration_s
        The run's simulated duration, s.
    stream
        Where to print (default stderr); nothing is printed unless it is a terminal
        or ``force`` is set.
    every_s
        Wall-clock seconds between refreshes.
    """

    def __init__(self, duration_s: float, stream: TextIO | None = None, every_s: float = 0.5,
                 force: bool = False) -> None:
        self.duration_s = float(duration_s)
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self.enabled = force or bool(getattr(self.stream, "isatty", lambda: False)())
        self._wall0 = 0.0
        self._last = 0.0

    def start(self, meta: dict[str, Any]) -> None:
        """Start the clock."""
        self._wall0 = self._last = time.perf_counter()

    def control_step(self, t: float, *_: Any) -> None:
        """Refresh the line at most every ``every_s`` wall seconds."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.every_s:
            return
        self._last = now
        frac = min(t / self.duration_s, 1.0) if self.duration_s > 0 else 1.0
        bar = "#" * int(30 * frac)
        rtf = t / max(now - self._wall0, 1e-9)
        self.stream.write(f"\r  [{bar:<30}] {t:7.1f} / {self.duration_s:g} s  "
                          f"{rtf:5.0f}x real time")
        self.stream.flush()

    def finish(self, run: Any) -> None:
        """Clear the line."""
        if self.enabled:
            self.stream.write("\r" + " " * 78 + "\r")
            self.stream.flush()


class TeeLogger:
    """Forwards every closed-loop logger call to several loggers (``None`` entries dropped)."""

    def __init__(self, *loggers: Any) -> None:
        self.loggers = [lg for lg in loggers if lg is not None]

    def start(self, meta: dict[str, Any]) -> None:
        """Forward ``start``."""
        for lg in self.loggers:
            lg.start(meta)

    def use_world_wind(self, wind: Any) -> None:
        """Forward ``use_world_wind`` to the loggers that take it."""
        for lg in self.loggers:
            hook = getattr(lg, "use_world_wind", None)
            if callable(hook):
                hook(wind)

    def control_step(self, *args: Any) -> None:
        """Forward ``control_step``."""
        for lg in self.loggers:
            lg.control_step(*args)

    def finish(self, run: Any) -> None:
        """Forward ``finish``."""
        for lg in self.loggers:
            lg.finish(run)
