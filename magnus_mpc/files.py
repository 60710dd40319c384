"""Files written for sharing: ``tempfile.mkstemp`` with the mode a plain ``open`` gives.

The atomic writes (a temporary file, then a rename) go through ``mkstemp``, whose file is
private (``0o600``), and the rename keeps that mode: results a team shares came out
unreadable to the others. ``mkstemp_shared`` gives the file ``0o666`` less the umask.
"""

from __future__ import annotations

import functools
import os
import tempfile
from pathlib import Path

__all__ = ["mkstemp_shared", "shared_file_mode"]


@functools.cache
def shared_file_mode() -> int:
    """``0o666`` less the process umask, read once.

    Read from ``/proc/self/status`` where there is one; elsewhere by setting the umask
    and restoring it (which a thread creating a file at that moment would see).
    """
    mask = None
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    mask = int(line.split()[1], 8)
                    break
    except (OSError, ValueError, IndexError):
        mask = None
    if mask is None:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def mkstemp_shared(folder: str | Path, prefix: str = "", suffix: str = "") -> tuple[int, str]:
    """``tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)``, the file given
    ``shared_file_mode()``; returns ``(fd, path)``. Nothing is left behind on failure."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)
    try:
        os.fchmod(fd, shared_file_mode())
    except BaseException:
        os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise
    return fd, tmp
