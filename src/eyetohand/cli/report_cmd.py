"""``eyetohand report CALIB.json -o DIR``: error report from a calibration file."""

from __future__ import annotations

import argparse
from ..calibration.record import Calibration
from ..core.errors import InputError
from ..core.formatting import format_lengths
from ..analysis.report import make_report
from ..fitting.uncertainty import ExpectedError
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write an error report of a calibration",
                       description="Write residuals.csv, residuals.png, predicted_error.png, cv.csv and "
                                   "report.md for a calibration file (everything from the file alone).")
    p.add_argument("calibration", help="calibration file from 'eyetohand calibrate'")
    p.add_argument("-o", "--output", required=True, help="folder to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    cal = Calibration.load(args.calibration)          # a bad file stops here: nothing written
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    info = make_report(cal, out)
    u = cal.units
    fmt = lambda v: format_lengths(v, u)                                   # noqa: E731
    exp = ExpectedError.from_dict(info["expected"])
    print(f"model {cal.model.kind} ({cal.model.size_text()}): {exp.text(fmt, u)}")
    sig = f"; noise sigma {info['noise_sigma']:.4g} {u}" if info["noise_sigma"] is not None else ""
    n_out = len(info["outliers"])
    if n_out:   # the fit's numbers (what calibrate printed) first, then all pairs, each labelled
        rms_in, max_in, rms_all, max_all = fmt((info["rms_inliers"], info["max_inliers"], info["rms"], info["max"]))
        print(f"training residuals: {info['n_inliers']} pairs fitted: rms {rms_in} {u}, max {max_in} {u}; "
              f"all {info['n']} pairs, {n_out} rejected included: rms {rms_all} {u}, max {max_all} {u}{sig}")
    else:
        rms_all, max_all = fmt((info["rms"], info["max"]))
        print(f"training residuals: {info['n']} pairs fitted, none rejected: rms {rms_all} {u}, "
              f"max {max_all} {u}{sig}")
    if info["residual_kind"] != "training":
        print(f"{info['residual_kind']} residuals (residuals.csv, residuals.png): rms {fmt([info['rms_shown']])[0]} {u} "
              "on the pairs fitted")
    print(f"wrote {out}/report.md and {len(info['files']) - 1} more files")
    return 0
