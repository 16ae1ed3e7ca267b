"""The ``eyetohand`` command: a thin shell over the library.

Each subcommand lives in its own module with ``register(subparsers)``; the
module sets ``func`` on its parser.  Errors that are the input's fault
(:class:`~eyetohand.errors.EyetohandError`) print one line and exit 2, with no
traceback and no output file written.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ..errors import EyetohandError

#: subcommand modules, in the order ``--help`` lists them
COMMANDS = ["calibrate", "map", "verify", "history", "plan", "export", "paper", "simulate", "detect", "report",
            "serve"]


def build_parser() -> argparse.ArgumentParser:
    from ..version import __version__
    parser = argparse.ArgumentParser(
        prog="eyetohand",
        description="Eye-to-hand robot calibration: pixels to robot coordinates.")
    parser.add_argument("--version", action="version", version=f"eyetohand {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        mod = importlib.import_module(f"{__name__}.{name}_cmd")
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except EyetohandError as exc:
        print(f"eyetohand {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
