"""``eyetohand verify CALIB.json PAIRS.csv [--tolerance MM]``, and ``calibrate --update``.

Exit status: 0 the calibration holds (rms within the tolerance), 1 it does not,
2 bad input (one line on stderr, nothing written).
"""

from __future__ import annotations

import dataclasses
import argparse
import csv
import io
import math
from typing import Any

from .detect_cmd import add_polarity
from pathlib import Path
from ..data.pairs import csv_stated_units, load_pairs
from ..calibration.record import Calibration
from ..core.io import atomic_write_bytes, atomic_write_text, check_output
from ..analysis.verify import append_history, read_history, update_calibration, verify
from ..plotting.verification import plot_verification
from ..core.errors import InputError
from ..core.formatting import fit_summary, length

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


def in_units(pairs: Any, path: str | None, given: str | None, cal_units: str) -> Any:
    """``pairs`` in the calibration's unit when no unit was stated: a CSV without a ``# units:``
    line and no --units takes the calibration's; a JSON file's own ``units`` or --units stand (and a
    mismatch is then refused by the library)."""
    if (given is None and pairs.units != cal_units and not (path and Path(path).suffix.lower() == ".json")
            and not (path and csv_stated_units(path))):
        return dataclasses.replace(pairs, units=cal_units)      # keeps the file lines for messages
    return pairs


def point_table(v: Any) -> list[list[str]]:
    """Rows (header first) of the per-pair table: residual, error, expected error, flags."""
    rows = [["id", "u", "v", "dx", "dy", "dz", "error", "expected", "ratio", "flag"]]
    suspects = set(v.pattern.suspects)
    err = v.errors
    for i, pid in enumerate(v.ids):
        e = v.expected[i]
        flag = ("!" if pid in suspects else "") + ("" if v.inside[i] else "o")
        rows.append([pid, f"{v.uv[i, 0]:.2f}", f"{v.uv[i, 1]:.2f}"]
                    + [f"{c:+.5f}" for c in v.residuals[i]]
                    + [f"{err[i]:.5f}", f"{e:.5f}" if math.isfinite(e) else "",
                       f"{err[i] / e:.2f}" if math.isfinite(e) and e > 0 else "", flag])
    return rows


def _format(rows: list[list[str]]) -> str:
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    out = []
    for r in rows:
        cells = [r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])]
        out.append("  " + " ".join(cells).rstrip())
    return "\n".join(out)


def report_lines(v: Any) -> list[str]:
    """What ``eyetohand verify`` prints after the table."""
    u = v.units
    m = v.metrics
    out = [f"rms {m['rms']:.4g} {u}, mean {m['mean']:.4g} {u}, max {m['max']:.4g} {u} (pair {v.worst_id}) "
           f"on {v.n} fresh pairs"]
    if v.expected_rms is not None and v.noise_sigma is None:      # a smoother: its expected error on new points
        out.append(f"expected {v.expected_rms:.4g} {u} rms: the calibration's expected error on new points (a "
                   f"residual-corrected model has no parameter covariance to propagate); measured/expected "
                   f"{m['rms'] / v.expected_rms:.2f}")
    elif v.expected_rms is not None:
        pred = float(math.sqrt(max(v.expected_rms ** 2 - 2 * v.noise_sigma ** 2, 0.0)))
        out.append(f"expected {v.expected_rms:.4g} {u} rms = sqrt(2 sigma^2 + predicted^2): the calibration's noise "
                   f"sigma {v.noise_sigma:.4g} {u} per coordinate ({v.dof} dof) on each fresh pair, and its "
                   f"predicted map error {pred:.4g} {u} rms at these pixels; measured/expected "
                   f"{m['rms'] / v.expected_rms:.2f}")
    out.append(f"tolerance {v.tolerance:.4g} {u} on the rms ({v.tolerance_rule})")
    out.append(f"pattern: {v.pattern.text}")
    for w in v.warnings:
        out.append(f"warning: {w}")
    op = "<=" if v.passed else ">"
    out.append(f"verdict: {v.verdict.upper()} (rms {m['rms']:.4g} {u} {op} tolerance {v.tolerance:.4g} {u})")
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
        from ..imaging.pairing import pairs_for_cli
        pairs = pairs_for_cli(argparse.Namespace(**{**vars(args), "units": args.units or cal.units,
                                                    "quiet": True}))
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
    print(_format(rows))
    print("  (flag: ! far off the pattern, o outside the calibrated area; ratio = error / expected)")
    for line in report_lines(v):
        print(line)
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
    given = args.pairs or (f"--{'detections' if args.detections else 'images'} {source} --robot {args.robot}")
    for line in advice(v, args.calibration, given):
        print(line)
    return 0 if v.passed else FAILED


def advice(v: Any, calibration: str, pairs: str) -> list[str]:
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
        pred = math.sqrt(max(v.expected_rms ** 2 - 2 * v.noise_sigma ** 2, 0.0))
        out.append(f"the errors are what the calibration expects ({v.expected_rms:.3g} {u} rms): the tolerance is "
                   f"tighter than it can hold; more pairs (eyetohand calibrate --update {calibration} {pairs} "
                   f"-o NEW.json) lower only the map's part ({pred:.3g} {u}), not the noise of each pair "
                   f"({math.sqrt(2) * v.noise_sigma:.3g} {u})")
    else:
        out.append(f"to refit with the old and these pairs: eyetohand calibrate --update {calibration} {pairs} "
                   "-o NEW.json")
    return out


# --------------------------------------------------------------------------- calibrate --update

def run_update(args: argparse.Namespace, pairs: Any) -> int:
    """``eyetohand calibrate --update CALIB.json NEW_PAIRS -o OUT.json``: refit with the old and the
    new pairs (the old file's model, optimizer, settings, seed and outlier mode) and say how much
    the map moved.  CALIB.json is written only when -o names it."""

    given = [f"--{k.replace('_', '-')}" for k, dflt in (("model", "auto"), ("optimizer", "lsq"), ("preset", None),
                                                        ("outliers", "auto"), ("seed", 0), ("target_on_axis", False))
             if getattr(args, k, dflt) != dflt]
    if given:
        raise InputError(f"--update refits with the model, optimizer, settings, seed, outlier mode and on-axis "
                         f"choice of {args.update}; drop {', '.join(given)} (or calibrate anew without --update)")
    old = Calibration.load(args.update)
    pairs = in_units(pairs, args.pairs, args.units, old.units)
    new, moved, renamed = update_calibration(old, pairs)
    new.save(args.output)
    opt = old.optimizer
    outl = old.outliers.mode if old.outliers is not None else "none"
    print(f"refit of {args.update}: model {old.model.kind}, optimizer {opt.name or 'none'}, seed {opt.seed}, "
          f"outliers {outl}, with its {len(old.pairs)} pairs and {len(pairs)} new ones")
    print(fit_summary(new))
    rep = new.outliers
    if rep is not None:
        print(f"outliers: {len(rep.rejected)} of {len(new.pairs)} pairs rejected"
              + (f" (residual above about {rep.threshold:.4g} {new.units})" if math.isfinite(rep.threshold) else ""))
        for r in rep.rejected:
            print(f"  rejected pair {r.id}: residual {r.residual:.4g} {new.units}")
    if renamed:
        shown = ", ".join(f"{given} -> {now}" for now, given in list(renamed.items())[:5])
        more = f" and {len(renamed) - 5} more" if len(renamed) > 5 else ""
        print(f"renamed {len(renamed)} new id{'s' if len(renamed) > 1 else ''} already in {args.update}: {shown}{more}")
    print(moved_line(moved))
    for w in new.diagnostics.get("warnings", []):
        print(f"warning: {w}")
    print(f"wrote {args.output}")
    return 0


def moved_line(d: dict) -> str:
    """How far the refit moved the map: :func:`~eyetohand.analysis.compare.compare_maps` of the old
    and the new calibration, in one line."""
    u = d["units"]
    heights = "" if d["heights"] is None else " at z = " + ", ".join(f"{z:g}" for z in d["heights"])
    at_z = "" if d["at_z"] is None else f", z {d['at_z']:g}"
    return (f"the map moved by max {length(d['max_difference'], u)}, rms {length(d['rms_difference'], u)} over the "
            f"area both were calibrated on{heights} ({d['points']} pixels; largest at u {d['at_pixel'][0]:.1f}, "
            f"v {d['at_pixel'][1]:.1f}{at_z})")
