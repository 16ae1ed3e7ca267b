"""``eyetohand calibrate PAIRS -o CALIB.json``"""

from __future__ import annotations

import argparse

from ..analysis.verify import update_calibration
from ..calibration.calibrate import calibrate
from ..calibration.record import Calibration
from ..core.errors import InputError
from ..core.formatting import length
from ..core.io import check_output
from ..data.pairs import PointPairs, load_pairs
from ..fitting.outliers import OUTLIER_MODES
from ..models import CORRECTED_KINDS, MODELS
from ..models.forms import EXPORT_FORMATS
from ..optimize import OPTIMIZERS
from .detect_cmd import add_polarity
from .inputs import image_pairs, in_units
from .printing import fit_lines, warning_lines
from .progress import progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit a calibration to point pairs",
                       description="Fit a model to point pairs (CSV or JSON with u,v,x,y,z) and write the calibration file.")
    p.add_argument("pairs", nargs="?", help="point pairs, CSV with header u,v,x,y,z (any order, optional id) or JSON")
    p.add_argument("--detections", help="detections CSV from 'eyetohand detect' (pairs with --robot)")
    p.add_argument("--images", help="folder of target images: detect, then pair with --robot")
    p.add_argument("--robot", help="robot log CSV with columns image,x,y,z")
    add_polarity(p)
    p.add_argument("-o", "--output", required=True, help="calibration file to write (JSON)")
    p.add_argument("--model", default="auto", choices=["auto"] + list(MODELS) + CORRECTED_KINDS,
                   help="model, or auto: chosen by cross-validation (default: %(default)s); "
                        "<model>+rbf: that model plus a smooth residual correction")
    p.add_argument("--exportable", default=None, choices=list(EXPORT_FORMATS),
                   help="the calibration must be delivered in this export format ('eyetohand export'): the "
                        "automatic choice considers only the models it can express exactly and says what that "
                        "costs in CV error (default: any model)")
    p.add_argument("--optimizer", default="lsq", choices=list(OPTIMIZERS),
                   help="refinement (default: %(default)s)")
    p.add_argument("--preset", default=None, help="optimizer preset (pso: paper or scaled)")
    p.add_argument("--outliers", default="auto", choices=list(OUTLIER_MODES),
                   help="reject mis-detected pairs before the fit and list them (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--units", default=None, help="robot unit of the pairs (default: mm, or the JSON file's)")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"), default=None,
                   help="camera image size in pixels: the camera models (pinhole, lens-free) start their "
                        "principal point at its centre (default: from the images with --images, else "
                        "unknown: the pixels' bounding box)")
    p.add_argument("--target-on-axis", action="store_true",
                   help="the target sits on the tool's rotation axis (its offset from the robot's point is zero): "
                        "recorded in the file, and 'map' then gives the same position at any rz (pairs with no rz "
                        "or all at one angle; poses at several angles estimate the offset instead)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--update", metavar="CALIB.json",
                   help="refit CALIB.json with its own pairs and these new ones (its model, optimizer, settings, "
                        "seed and outlier mode) and say how much the map moved; CALIB.json is rewritten only "
                        "if -o names it")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # before any work: the output is a regular file or new, and none of the inputs
    check_output(args.output, (args.pairs, args.detections, args.robot))
    if args.detections or args.images:
        pairs = image_pairs(args.pairs, args.detections, args.images, args.robot, units=args.units or "mm",
                            polarity=args.polarity or "dark", progress=not args.quiet)
    elif args.pairs:
        pairs = load_pairs(args.pairs, units=args.units)
    else:
        raise InputError("give a point-pair file, or --detections/--images with --robot")
    if args.image_size is not None:
        if pairs.image_size is not None and tuple(pairs.image_size) != tuple(args.image_size):
            raise InputError(f"--image-size {args.image_size[0]} {args.image_size[1]} differs from the images' "
                             f"size {pairs.image_size[0]} x {pairs.image_size[1]}")
        pairs = pairs.with_image_size(tuple(args.image_size))
    if args.update:
        return run_update(args, pairs)
    settings = {"preset": args.preset} if args.preset else None
    with progress_bar(enabled=not args.quiet and args.optimizer != "none", desc=args.optimizer) as prog:
        cal = calibrate(pairs, model=args.model, optimizer=args.optimizer, seed=args.seed,
                        settings=settings, progress=prog, outliers=args.outliers, exportable=args.exportable,
                        target_on_axis=args.target_on_axis)
    cal.save(args.output)
    if cal.selection is not None:
        print(cal.selection.format_table())
    for line in fit_lines(cal) + warning_lines(cal):
        print(line)
    print(f"wrote {args.output}")
    return 0


#: the options --update takes from the old file instead, with their defaults
UPDATE_TAKES = (("model", "auto"), ("optimizer", "lsq"), ("preset", None), ("outliers", "auto"), ("seed", 0),
                ("target_on_axis", False))


def run_update(args: argparse.Namespace, pairs: PointPairs) -> int:
    """``eyetohand calibrate --update CALIB.json NEW_PAIRS -o OUT.json``: refit with the old and the
    new pairs (:func:`eyetohand.analysis.verify.update_calibration`: the old file's model,
    optimizer, settings, seed and outlier mode) and say how far the map moved.  CALIB.json is
    written only when -o names it."""
    given = [f"--{k.replace('_', '-')}" for k, dflt in UPDATE_TAKES if getattr(args, k, dflt) != dflt]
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
    for line in fit_lines(new):
        print(line)
    if renamed:
        shown = ", ".join(f"{given} -> {now}" for now, given in list(renamed.items())[:5])
        more = f" and {len(renamed) - 5} more" if len(renamed) > 5 else ""
        print(f"renamed {len(renamed)} new id{'s' if len(renamed) > 1 else ''} already in {args.update}: {shown}{more}")
    print(moved_line(moved))
    for line in warning_lines(new):
        print(line)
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
