"""The ``eyetohand`` command: a thin shell over the library.

Each subcommand lives in its own module with ``register(subparsers)``; the
module sets ``func`` on its parser.  Errors that are the input's fault
(:class:`~eyetohand.core.errors.EyetohandError`) print one line and exit 2, with no
traceback and no output file written.  So do the errors the operating system
and the standard library raise on a bad file or a bad value (:data:`INPUT_FAULTS`:
a missing or unreadable file, a full disk, a file that is not UTF-8, JSON nested
too deep, a CSV field too long, a value out of range); a closed output pipe
(``eyetohand ... | head``) ends the command quietly, as Unix tools do.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

from ..core.errors import EyetohandError
from ..version import __version__
from . import (
    calibrate_cmd,
    detect_cmd,
    export_cmd,
    history_cmd,
    map_cmd,
    paper_cmd,
    plan_cmd,
    registry_cmd,
    report_cmd,
    serve_cmd,
    simulate_cmd,
    verify_cmd,
)

#: subcommand modules, in the order ``--help`` lists them
COMMANDS = [calibrate_cmd, map_cmd, verify_cmd, history_cmd, plan_cmd, export_cmd, paper_cmd, simulate_cmd,
            detect_cmd, report_cmd, serve_cmd, registry_cmd]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eyetohand",
        description="Eye-to-hand robot calibration: pixels to robot coordinates.")
    parser.add_argument("--version", action="version", version=f"eyetohand {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    return parser


#: exceptions that are the input's or the system's fault, not the code's: one line, exit 2
INPUT_FAULTS = (EyetohandError, OSError, ValueError, OverflowError, RecursionError, MemoryError, csv.Error)


def describe(exc: BaseException) -> str:
    """One line for ``exc``: its message, or what it is when it has none."""
    if isinstance(exc, OSError) and exc.strerror:
        where = f"{exc.filename}: " if exc.filename is not None else ""
        return f"{where}{exc.strerror}"
    if isinstance(exc, UnicodeDecodeError):
        return f"not a text file (byte {exc.start} cannot be read as {exc.encoding})"
    if isinstance(exc, RecursionError):
        return "the input is nested too deeply"
    if isinstance(exc, MemoryError):
        return "the input is too large for the memory available"
    text = " ".join(str(exc).split())                 # one line, whatever the message held
    return text or type(exc).__name__


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so the interpreter's final flush
    does not raise again (the advice of the Python documentation on SIGPIPE)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()                         # a closed pipe shows here, not at exit
        return rc
    except BrokenPipeError:
        _quiet_stdout()                            # the reader went away: stop, as Unix tools do
        return 2
    except INPUT_FAULTS as exc:
        print(f"eyetohand {args.command}: error: {describe(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
