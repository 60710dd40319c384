"""Command-line interface: ``magnus-mpc <command> ...``.

Each command lives in its own module exposing ``add_parser(subparsers)``
(which registers the sub-parser and sets ``func``) and is listed in
``COMMANDS``. Exit codes: 0 success, 1 a job that ran but failed (a solver
that did not converge, a run that crashed), 2 bad input (usage errors, invalid
values or files), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM, handled as Ctrl-C
is). Errors are printed as one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "CliError", "main"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = ("demo", "simulate", "optimize", "scenarios", "wind", "view",
                             "campaign")


class CliError(Exception):
    """A failure to report as one line; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # a value that starts with "-" and a digit (-1e6, -25,50) is a value, not an option:
        # no option here starts with a digit (argparse itself only takes -5 and -.5)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every sub-command registered."""
    parser = _Parser(
        prog="magnus-mpc",
        description="Control stack for a Magnus-effect airborne wind energy system.",
        epilog="Exit codes: 0 success, 1 the job failed, 2 bad input, 130 interrupted "
               "(Ctrl-C), 143 terminated (SIGTERM).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"magnus_mpc.cli.{name}").add_parser(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, ``timeout``, a batch system's stop), taken as Ctrl-C is: the job
    stops cleanly (a campaign keeps its finished runs, a recording drops its temporary
    file) and exits with 143."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``magnus-mpc`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    prev = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    try:
        return _run(args)
    finally:
        if prev is not None:
            signal.signal(signal.SIGTERM, prev)


def _run(args: argparse.Namespace) -> int:
    """Run the parsed command; its exit code, its errors said in one line."""
    try:
        code = int(args.func(args) or EXIT_OK)
        sys.stdout.flush()  # here, where a closed pipe is caught, not at the exit
        return code
    except CliError as exc:
        print(f"magnus-mpc {args.command}: error: {exc}", file=sys.stderr)
        return exc.code
    except ValueError as exc:
        print(f"magnus-mpc {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        term = isinstance(exc, Terminated)
        print(f"magnus-mpc {args.command}: {'terminated' if term else 'interrupted'}",
              file=sys.stderr)
        return 143 if term else 130
    except BrokenPipeError:  # the reader of stdout went away (``| head``): nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except OSError as exc:  # a file the job could not read or write (disk full, ...)
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"magnus-mpc {args.command}: error: {exc.strerror or exc}{where}",
              file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
