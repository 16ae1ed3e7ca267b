"""``eyetohand calibrate PAIRS -o CALIB.json``"""

from __future__ import annotations

import argparse
import math

from ..models import CORRECTED_KINDS, MODELS
from ..models.forms import EXPORT_FORMATS
from ..optimize import OPTIMIZERS
from ..fitting.outliers import OUTLIER_MODES
from .detect_cmd import add_polarity
from ..calibration.calibrate import calibrate
from ..data.pairs import load_pairs
from ..core.errors import InputError
from ..core.io import check_output
from ..core.formatting import fit_summary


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
    from .progress import progress_bar

    # before any work: the output is a regular file or new, and none of the inputs
    check_output(args.output, (args.pairs, args.detections, args.robot))
    if args.detections or args.images:
        from ..imaging.pairing import pairs_for_cli
        pairs = pairs_for_cli(args)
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
        from .verify_cmd import run_update
        return run_update(args, pairs)
    settings = {"preset": args.preset} if args.preset else None
    with progress_bar(enabled=not args.quiet and args.optimizer != "none", desc=args.optimizer) as prog:
        cal = calibrate(pairs, model=args.model, optimizer=args.optimizer, seed=args.seed,
                        settings=settings, progress=prog, outliers=args.outliers, exportable=args.exportable,
                        target_on_axis=args.target_on_axis)
    cal.save(args.output)
    if cal.selection is not None:
        print(cal.selection.format_table())
    print(fit_summary(cal))
    rep = cal.outliers
    if rep is not None:
        rej = rep.rejected
        print(f"outliers: {len(rej)} of {len(cal.pairs)} pairs rejected"
              + (f" (residual above about {rep.threshold:.4g} {cal.units})" if math.isfinite(rep.threshold) else "")
              + (f"; {rep.note}" if rep.note else ""))
        for r in rej:
            print(f"  rejected pair {r.id}: residual {r.residual:.4g} {cal.units}")
    for w in cal.diagnostics.get("warnings", []):
        print(f"warning: {w}")
    print(f"wrote {args.output}")
    return 0
