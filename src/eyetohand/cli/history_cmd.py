"""``eyetohand history FILE [--plot OUT.png]``: the drift of a calibration over its verifications."""

from __future__ import annotations

import argparse

from ..analysis.verify import calibration_key, read_history
from ..calibration.record import Calibration
from ..core.errors import InputError
from ..core.formatting import significant
from ..core.io import atomic_write_bytes, check_output
from ..plotting.verification import plot_history
from .printing import table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("history", help="print and plot the verifications kept in a history file",
                       description="Print a table of the verifications in a history file written by "
                                   "'eyetohand verify --history FILE' (time, pairs, rms, max, tolerance, "
                                   "verdict, diagnosis) and plot rms and max over time with the tolerance.")
    p.add_argument("file", help="history file (JSON lines)")
    p.add_argument("--plot", metavar="OUT.png", help="write the drift figure")
    p.add_argument("--calibration", metavar="CALIB.json", help="only the verifications of this calibration")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.plot:
        check_output(args.plot, (args.file, args.calibration))

    records = read_history(args.file)
    if args.calibration:
        key = calibration_key(Calibration.load(args.calibration))
        records = [r for r in records if r.calibration.get("key") == key]
        if not records:
            raise InputError(f"{args.file}: no verification of {args.calibration} (calibration {key})")
    if not records:
        raise InputError(f"{args.file}: the history is empty")
    figure = plot_history(records) if args.plot else None
    u = records[-1].units
    rows = [["time (UTC)", "calibration", "n", f"rms ({u})", f"max ({u})", "tolerance", "verdict", "diagnosis"]]
    for r in records:
        rows.append([r.verified.replace("T", " ").replace("+00:00", ""), str(r.calibration.get("key", ""))[:8],
                     str(r.n), significant(r.rms), significant(r.max), significant(r.tolerance), r.verdict,
                     r.pattern.kind if r.pattern.kind != "none" else "-"])
    for line in table(rows, left=(0, 1, 6, 7), sep="  "):
        print(line)
    keys = {r.calibration.get("key") for r in records}
    n_fail = sum(not r.passed for r in records)
    last = records[-1]
    print(f"{len(records)} verification{'s' if len(records) > 1 else ''} of {len(keys)} "
          f"calibration{'s' if len(keys) > 1 else ''}, {n_fail} failed; last: {last.summary()}")
    if figure is not None:
        atomic_write_bytes(args.plot, figure)
        print(f"wrote {args.plot}")
    return 0
