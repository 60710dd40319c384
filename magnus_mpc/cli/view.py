"""``magnus-mpc view``: open a saved rerun recording (``.rrd``)."""

from __future__ import annotations

import argparse
import errno
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from magnus_mpc.cli import EXIT_FAILED, CliError
from magnus_mpc.cli.common import port_number

__all__ = ["add_parser", "viewer_command"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``view``."""
    p = sub.add_parser(
        "view",
        help="open a rerun recording (.rrd) in the viewer",
        description="Open a recording written by 'magnus-mpc simulate --rerun save:PATH' or "
        "'magnus-mpc demo' in the native rerun viewer. Without a display (or with --web) "
        "serve it in rerun's web viewer instead and print its URL once it is up; the viewer "
        "listens on all network interfaces (0.0.0.0), so other machines that can reach these "
        "ports can open it too. Ctrl+C stops.",
    )
    p.add_argument("path", metavar="PATH.rrd", help="the recording to open")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer (on all interfaces) instead of opening a window")
    p.add_argument("--web-port", type=port_number, default=9090, metavar="PORT",
                   help="port of the web viewer, 1-65535 (default 9090)")
    p.add_argument("--grpc-port", type=port_number, default=9876, metavar="PORT",
                   help="port of the data server behind the web viewer, 1-65535 (default 9876)")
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


#: Seconds to wait for the web viewer to accept connections.
STARTUP_TIMEOUT_S = 60.0


def _check_free(flag: str, port: int) -> None:
    """``ValueError`` naming ``flag`` unless ``port`` can be listened on (all interfaces)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError as exc:
            why = "is already in use" if exc.errno == errno.EADDRINUSE else \
                f"cannot be listened on ({exc.strerror})"
            raise ValueError(f"{flag} = {port} {why}") from None


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def _main(args: argparse.Namespace) -> int:
    from magnus_mpc.viz.rerun_log import has_display

    path = Path(args.path)
    if not path.is_file():
        raise ValueError(f"PATH {str(path)!r} is not a file (expected a .rrd recording)")
    if path.suffix != ".rrd":
        raise ValueError(f"PATH {str(path)!r} is not a .rrd recording")
    with path.open("rb") as fh:  # a recording starts with rerun's file magic
        if not fh.read(4).startswith(b"RRF"):
            raise ValueError(f"PATH {str(path)!r} is not a rerun recording (empty, or not "
                             "written by rerun)")
    web = args.web or not has_display()
    if web:
        if args.web_port == args.grpc_port:
            raise ValueError(f"--grpc-port = {args.grpc_port} must differ from --web-port")
        _check_free("--web-port", args.web_port)
        _check_free("--grpc-port", args.grpc_port)
        if not args.web:
            print("view: no display (DISPLAY / WAYLAND_DISPLAY unset): serving the web viewer "
                  "instead", file=sys.stderr)
    cmd = viewer_command(path, web=web, web_port=args.web_port, grpc_port=args.grpc_port)
    env = dict(os.environ, RERUN_ANALYTICS=os.environ.get("RERUN_ANALYTICS", "false"))
    proc = subprocess.Popen(cmd, env=env)

    def _stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _stop)
    try:
        if web:
            _wait_until_served(proc, args.web_port, args.grpc_port)
            url = (f"http://localhost:{args.web_port}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A"
                   f"{args.grpc_port}%2Fproxy")
            print(f"view: web viewer at {url} — press Ctrl+C to stop", flush=True)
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


def _wait_until_served(proc: subprocess.Popen, web_port: int, grpc_port: int) -> None:
    """Return once both ports accept connections; ``CliError`` if the viewer exits first."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while not (_listening(web_port) and _listening(grpc_port)):
        rc = proc.poll()
        if rc is not None:
            raise CliError(f"the rerun viewer exited (status {rc}) before serving the "
                           "recording", EXIT_FAILED)
        if time.monotonic() > deadline:
            raise CliError(f"the rerun web viewer did not come up on port {web_port} within "
                           f"{STARTUP_TIMEOUT_S:g} s", EXIT_FAILED)
        time.sleep(0.1)
