"""``eyetohand verify CALIB.json PAIRS.csv [--tolerance MM]``.

Exit status: 0 the calibration holds (rms within the tolerance), 1 it does not,
2 bad input (one line on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from pathlib import Path

from ..analysis.verify import Verification, append_history, read_history, verify
from ..calibration.record import Calibration
from ..core.errors import InputError
from ..core.formatting import ESTIMATE, decimals_for, length
from ..core.io import atomic_write_bytes, atomic_write_text, check_output
from ..data.pairs import load_pairs
from ..plotting.verification import plot_verification
from .detect_cmd import add_polarity
from .inputs import image_pairs, in_units
from .printing import table

#: exit status of a verification that failed (2 stays "the input's fault")
FAILED = 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "verify", help="check a calibration on fresh pairs (exit 0 pass, 1 fail)",
        description="Measure a calibration's error on fresh pairs (pairs it was not fitted to), compare it "
                    "with the error the calibration predicts there, say what the pattern of the errors "
                    "suggests, and exit 0 when the rms error is within the tolerance, 1 when it is not. "
                    "The calibration file is never changed (to refit: calibrate --update).")
    p.add_argument("calibration", help="calibration file from 'eyetohand calibrate'")
    p.add_argument("pairs", nargs="?",
                   help="fresh point pairs, CSV with header u,v,x,y,z (any order, optional id) or JSON")
    p.add_argument("--detections", help="fresh detections CSV from 'eyetohand detect' (pairs with --robot)")
    p.add_argument("--images", help="folder of fresh target images: detect, then pair with --robot")
    p.add_argument("--robot", help="robot log CSV with columns image,x,y,z (with --detections or --images)")
    add_polarity(p)
    p.add_argument("--tolerance", type=float, default=None, metavar="MM",
                   help="rms error allowed, in the calibration's units (default: 2 x the rms error the "
                        "calibration expects on these pairs)")
    p.add_argument("--history", metavar="FILE",
                   help="append the verification to this history file (JSON lines; see 'eyetohand history')")
    p.add_argument("--plot", metavar="OUT.png", help="write the residual-vector figure")
    p.add_argument("--csv", metavar="OUT.csv", help="write the per-pair table")
    p.add_argument("--units", default=None, help="robot unit of the pairs (default: the calibration's)")
    p.set_defaults(func=run)


#: resolution of the residuals and errors in the per-pair table, mm (5 decimals in mm, 8 in m)
TABLE_RESOLUTION_MM = 1e-5


def point_table(v: Verification) -> list[list[str]]:
    """Rows (header first) of the per-pair table: residual, error, expected error, flags."""
    rows = [["id", "u", "v", "dx", "dy", "dz", "error", "expected", "ratio", "flag"]]
    suspects = set(v.pattern.suspects)
    err = v.errors
    d = decimals_for(TABLE_RESOLUTION_MM, v.units)
    for i, pid in enumerate(v.ids):
        e = v.expected[i]
        flag = ("!" if pid in suspects else "") + ("" if v.inside[i] else "o")
        rows.append([pid, f"{v.uv[i, 0]:.2f}", f"{v.uv[i, 1]:.2f}"]
                    + [f"{c:+.{d}f}" for c in v.residuals[i]]
                    + [f"{err[i]:.{d}f}", f"{e:.{d}f}" if math.isfinite(e) else "",
                       f"{err[i] / e:.2f}" if math.isfinite(e) and e > 0 else "", flag])
    return rows


def _predicted_rms(v: Verification) -> float:
    """The map's part of the expected rms (what the noise of each pair leaves of it)."""
    return float(math.sqrt(max(v.expected_rms ** 2 - 2 * v.noise_sigma ** 2, 0.0)))


def report_lines(v: Verification) -> list[str]:
    """What ``eyetohand verify`` prints after the table."""
    u = v.units
    m = v.metrics
    out = [f"rms {length(m['rms'], u)}, mean {length(m['mean'], u)}, max {length(m['max'], u)} (pair {v.worst_id}) "
           f"on {v.n} fresh pairs"]
    if v.expected_rms is not None and v.noise_sigma is None:      # a smoother: its expected error on new points
        out.append(f"expected {length(v.expected_rms, u)} rms: the calibration's expected error on new points (a "
                   f"residual-corrected model has no parameter covariance to propagate); measured/expected "
                   f"{m['rms'] / v.expected_rms:.2f}")
    elif v.expected_rms is not None:
        out.append(f"expected {length(v.expected_rms, u)} rms = sqrt(2 sigma^2 + predicted^2): the calibration's "
                   f"noise sigma {length(v.noise_sigma, u)} per coordinate ({v.dof} dof) on each fresh pair, and "
                   f"its predicted map error {length(_predicted_rms(v), u)} rms at these pixels; measured/expected "
                   f"{m['rms'] / v.expected_rms:.2f}")
    out.append(f"tolerance {length(v.tolerance, u)} on the rms ({v.tolerance_rule})")
    out.append(f"pattern: {v.pattern.text}")
    out += [f"warning: {w}" for w in v.warnings]
    op = "<=" if v.passed else ">"
    out.append(f"verdict: {v.verdict.upper()} (rms {length(m['rms'], u)} {op} tolerance {length(v.tolerance, u)})")
    return out


def run(args: argparse.Namespace) -> int:
    # the outputs, before any work: none may be an input (`--csv check.csv` replaced the fresh
    # pairs with the table of their errors) or another of the outputs
    inputs = (args.calibration, args.pairs, args.detections, args.robot)
    outs = [o for o in (args.csv, args.plot, args.history) if o]
    for k, o in enumerate(outs):
        check_output(o, inputs + tuple(outs[:k] + outs[k + 1:]))
    cal = Calibration.load(args.calibration)
    if args.detections or args.images:      # fresh images and their robot log, as for calibrate
        pairs = image_pairs(args.pairs, args.detections, args.images, args.robot, units=args.units or cal.units,
                            polarity=args.polarity or "dark")
        source = args.detections or args.images
    elif args.pairs:
        pairs = in_units(load_pairs(args.pairs, units=args.units), args.pairs, args.units, cal.units)
        source = args.pairs
    else:
        raise InputError("give a fresh point-pair file, or --detections/--images with --robot")
    if args.history and Path(args.history).exists():
        read_history(args.history)              # a damaged history stops here, before any output
    v = verify(cal, pairs, tolerance=args.tolerance, calibration_file=Path(args.calibration).name)
    figure = plot_verification(v) if args.plot else None
    rows = point_table(v)
    print(f"verification of {Path(args.calibration).name} (model {cal.model.kind}, {len(cal.fitted_pairs())} pairs, "
          f"created {cal.created}) on {v.n} fresh pairs from {source}")
    for line in table(rows, indent="  "):
        print(line)
    print("  (flag: ! far off the pattern, o outside the calibrated area; ratio = error / expected)")
    for line in report_lines(v):
        print(line)
    _write_outputs(args, v, rows, figure)
    given = args.pairs or (f"--{'detections' if args.detections else 'images'} {source} --robot {args.robot}")
    for line in advice(v, args.calibration, given):
        print(line)
    return 0 if v.passed else FAILED


def _write_outputs(args: argparse.Namespace, v: Verification, rows: list[list[str]], figure: bytes | None) -> None:
    """--csv, --plot and --history, each said when written."""
    if args.csv:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        atomic_write_text(args.csv, buf.getvalue())
        print(f"wrote {args.csv}")
    if figure is not None:
        atomic_write_bytes(args.plot, figure)
        print(f"wrote {args.plot}")
    if args.history:
        append_history(args.history, v)
        print(f"appended to {args.history} (calibration {v.calibration['key']})")


def advice(v: Verification, calibration: str, pairs: str) -> list[str]:
    """What to do next, from the verdict and the pattern (the calibration is never changed)."""
    if v.passed:
        return []
    kind = v.pattern.kind
    out = ["the calibration file was not changed"]
    if kind in ("shift", "rotation", "scale", "radial"):
        out.append("the cell seems to have changed: calibrate anew with pairs taken now (calibrate --update "
                   "would mix the old pairs, which no longer describe the cell, with the new ones)")
    elif kind == "scatter":
        out.append("check the detections of the fresh pairs" + (f" ({', '.join(v.pattern.suspects[:8])})"
                                                                 if v.pattern.suspects else "")
                   + " before recalibrating")
    elif kind == "none" and v.expected_rms is not None:
        u = v.units
        out.append(f"the errors are what the calibration expects ({length(v.expected_rms, u, ESTIMATE)} rms): the "
                   f"tolerance is tighter than it can hold; more pairs (eyetohand calibrate --update {calibration} "
                   f"{pairs} -o NEW.json) lower only the map's part ({length(_predicted_rms(v), u, ESTIMATE)}), not "
                   f"the noise of each pair ({length(math.sqrt(2) * v.noise_sigma, u, ESTIMATE)})")
    else:
        out.append(f"to refit with the old and these pairs: eyetohand calibrate --update {calibration} {pairs} "
                   "-o NEW.json")
    return out
