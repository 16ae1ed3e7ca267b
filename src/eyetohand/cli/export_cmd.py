"""``eyetohand export CALIB.json --format opencv|json|lut -o OUT``: the calibration for other programs."""

from __future__ import annotations

import argparse

from .argtypes import int_pair
from ..exchange.export import export, FORMATS, OPTIONS
from ..calibration.record import Calibration
from ..core.errors import InputError
from pathlib import Path
from ..core.io import check_output



def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="export a calibration as OpenCV YAML, flat JSON or a lookup table",
        description="Write a calibration for other programs: " + "; ".join(
            f"{name}: {summary}" for name, (summary, _) in FORMATS.items()) + " (docs/plan-and-export.md).")
    p.add_argument("calibration", help="calibration file from 'eyetohand calibrate'")
    p.add_argument("--format", required=True, choices=list(FORMATS), help="what to write")
    p.add_argument("-o", "--output", required=True, help="file to write")
    p.add_argument("--z", type=float, default=None, help="height to export a multi-height model at (opencv, lut)")
    p.add_argument("--step", type=float, default=None, help="lookup table: node spacing, px (default: 10)")
    p.add_argument("--image-size", type=int_pair("size", "1280x1024"), default=None,
                   help="lookup table: cover the whole image, WxH px (default: the calibrated area)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    given = {"z": args.z, "step": args.step, "size": args.image_size}
    flag = {"z": "--z", "step": "--step", "size": "--image-size"}
    options = {k: v for k, v in given.items() if v is not None}
    for k in options:
        if k not in OPTIONS[args.format]:
            raise InputError(f"{flag[k]} does not apply to --format {args.format}")
    out, src = Path(args.output), Path(args.calibration)
    if out.exists() and src.exists() and out.resolve() == src.resolve():
        raise InputError(f"{out}: is the calibration file itself; choose another output file")
    check_output(args.output, (args.calibration,))
    cal = Calibration.load(args.calibration)
    res = export(cal, args.format, args.output, **options)
    for line in res.lines:
        print(line)
    print(f"wrote {res.path}")
    return 0
