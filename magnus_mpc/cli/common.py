"""Helpers shared by the CLI commands: argument types, range checks, atomic writes."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from magnus_mpc.files import mkstemp_shared

__all__ = [
    "check_flag",
    "check_output",
    "closed_on_error",
    "int_at_least",
    "non_negative_float",
    "non_negative_int",
    "number",
    "port_number",
    "positive_float",
    "positive_int",
    "program_name",
    "whole_number",
    "write_json_atomic",
    "write_text_atomic",
]


def number(text: str) -> float:
    """argparse type: a number (its range is checked where it is used, naming the flag)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def whole_number(text: str) -> int:
    """argparse type: a whole number (its range or choices are checked where it is used)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def _whole(text: str, lo: int, hi: int | None = None) -> int:
    """``int(text)`` in ``[lo, hi]``; ``ArgumentTypeError`` naming the value and the range."""
    want = f"a whole number >= {lo}" if hi is None else f"a whole number in [{lo}, {hi}]"
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
    if v < lo or (hi is not None and v > hi):
        raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    return _whole(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: a whole number >= 0 (seeds)."""
    return _whole(text, 0)


def port_number(text: str) -> int:
    """argparse type: a TCP port, a whole number in [1, 65535]."""
    return _whole(text, 1, 65535)


def int_at_least(lo: int) -> Callable[[str], int]:
    """argparse type factory: a whole number >= ``lo``."""

    def parse(text: str) -> int:
        return _whole(text, lo)

    parse.__name__ = f"int_at_least_{lo}"
    return parse


def check_flag(flag: str, value: float, lo: float = -math.inf, hi: float = math.inf, *,
               lo_open: bool = False, hi_open: bool = False, unit: str = "",
               note: str = "") -> float:
    """Return ``value`` if it is a finite number in the range, else raise ``ValueError``.

    The message reads ``--flag = value is outside the allowed range [lo, hi] unit note``.
    """
    rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    v = float(value)
    inside = math.isfinite(v) and (v > lo if lo_open else v >= lo) and \
        (v < hi if hi_open else v <= hi)
    if not inside:
        raise ValueError(f"{flag} = {v!r} is outside the allowed range {rng}"
                         f"{' ' + unit if unit else ''}{' ' + note if note else ''}")
    return v


def check_output(flag: str, path: str | Path | None, folder: bool = False) -> None:
    """Refuse, before any work, an output path that cannot be written: one whose nearest
    existing ancestor is not a folder, not writable or refuses a file (a probe file is
    made there and removed), or (``folder``: the path is a folder to write into) that
    exists and is not a folder. ``ValueError`` naming the flag, the path and why; ``None``
    passes."""
    if path is None:
        return
    p = Path(path)
    if folder and p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {str(path)!r} exists and is not a folder")
    if not folder and p.is_dir():
        raise ValueError(f"{flag} {str(path)!r} is a folder, not a file")
    anc = p if folder else p.parent
    anc = anc.absolute()
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{flag} {str(path)!r} cannot be written: {str(anc)!r} is not a "
                         "folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(path)!r} cannot be written: no write permission in "
                         f"{str(anc)!r}")
    try:  # some folders pass the permission test and refuse files (/proc, /sys, read-only)
        fd, probe = tempfile.mkstemp(dir=anc, prefix=".write-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{flag} {str(path)!r} cannot be written: {str(anc)!r} refuses "
                         f"files ({exc.strerror or exc})") from None


def check_figure(flag: str, path: str | Path | None) -> None:
    """``check_output``, and a figure type the plotting library writes (the path's
    suffix; none: PNG), before any work. ``ValueError`` naming the flag, the path, the
    type and the types allowed; ``None`` passes."""
    check_output(flag, path)
    if path is None:
        return
    ext = Path(path).suffix.lower().lstrip(".")
    if not ext:
        return
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    if ext not in kinds:
        raise ValueError(f"{flag} {str(path)!r}: figure type {ext!r} is not one of "
                         f"{', '.join(sorted(kinds))}")


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename.

    The file gets the mode a plain ``open`` would give it (``0o666`` less the umask).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = mkstemp_shared(path.parent, f".{path.name}.", ".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json_atomic(path: str | Path, data: Any) -> Path:
    """Write ``data`` as JSON to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def program_name() -> str:
    """How this command was called (``.venv/bin/magnus-mpc`` after ``make demo``; else
    ``magnus-mpc``), for the commands it prints: those then work as shown without an
    activated environment."""
    argv0 = sys.argv[0] if sys.argv else ""
    on_path = shutil.which("magnus-mpc")
    if os.path.basename(argv0) != "magnus-mpc" or (
            on_path is not None and os.path.samefile(on_path, argv0)):
        return "magnus-mpc"
    rel = os.path.relpath(argv0)
    return rel if not rel.startswith("..") else os.path.abspath(argv0)


@contextlib.contextmanager
def closed_on_error(logger: Any) -> Iterator[None]:
    """Close ``logger`` (a ``RerunLogger`` or ``None``) when the run inside stops with an
    error or Ctrl-C: a recording being saved leaves no temporary file behind. A run that
    ends normally keeps its logger open (``serve`` keeps the viewer's data after it)."""
    try:
        yield
    except BaseException:
        if logger is not None:
            logger.close()
        raise
