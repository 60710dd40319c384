"""``magnus-mpc view``: open a saved rerun recording (``.rrd``)."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from magnus_mpc.cli.common import positive_int

__all__ = ["add_parser", "viewer_command"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``view``."""
    p = sub.add_parser(
        "view",
        help="open a rerun recording (.rrd) in the viewer",
        description="Open a recording written by `simulate --rerun save:PATH` or `demo` in the "
        "native rerun viewer; without a display (or with --web) serve it in rerun's web viewer "
        "on localhost and print the URL (Ctrl+C stops).",
    )
    p.add_argument("path", metavar="PATH.rrd", help="the recording to open")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on localhost instead of opening a window")
    p.add_argument("--web-port", type=positive_int, default=9090, metavar="PORT",
                   help="port of the web viewer (default 9090)")
    p.add_argument("--grpc-port", type=positive_int, default=9876, metavar="PORT",
                   help="port of the data server behind the web viewer (default 9876)")
    p.set_defaults(func=_main)


def _rerun_exe() -> list[str]:
    """The rerun viewer binary shipped with rerun-sdk (not its Python wrapper script)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.submodule_search_locations:
        exe = Path(next(iter(spec.submodule_search_locations))) / "rerun"
        if exe.exists():
            return [str(exe)]
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def viewer_command(path: str | Path, *, web: bool, web_port: int = 9090,
                   grpc_port: int = 9876) -> list[str]:
    """The rerun command line that opens ``path`` (natively, or in the web viewer)."""
    if web:
        return [*_rerun_exe(), "--serve-web", "--web-viewer-port", str(web_port),
                "--port", str(grpc_port), str(path)]
    return [*_rerun_exe(), str(path)]


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.viz.rerun_log import has_display

    path = Path(args.path)
    if not path.is_file():
        raise ValueError(f"PATH {str(path)!r} is not a file (expected a .rrd recording)")
    web = args.web or not has_display()
    if web and not args.web:
        print("view: no display (DISPLAY / WAYLAND_DISPLAY unset): serving the web viewer "
              "instead", file=sys.stderr)
    cmd = viewer_command(path, web=web, web_port=args.web_port, grpc_port=args.grpc_port)
    if web:
        url = (f"http://localhost:{args.web_port}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A"
               f"{args.grpc_port}%2Fproxy")
        print(f"view: web viewer at {url} — press Ctrl+C to stop", flush=True)
    env = dict(os.environ, RERUN_ANALYTICS=os.environ.get("RERUN_ANALYTICS", "false"))
    proc = subprocess.Popen(cmd, env=env)

    def _stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _stop)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
