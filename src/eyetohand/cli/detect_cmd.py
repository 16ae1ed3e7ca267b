"""``eyetohand detect IMAGE... -o DETECTIONS.csv [--overlay DIR]``"""

from __future__ import annotations

import argparse
import sys
from ..core.errors import InputError
from ..core.io import check_output


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="find the target's circle in images",
                       description="Find the solid circle on the calibration strip in each image and write "
                                   "one row per image: image,u,v,radius,status (u, v empty when there is "
                                   "no target; status says why).")
    p.add_argument("images", nargs="+", metavar="IMAGE",
                   help="image files (PNG, JPEG, BMP, TIFF) or folders of them")
    p.add_argument("-o", "--output", required=True, help="detections CSV to write")
    p.add_argument("--overlay", metavar="DIR", help="write a PNG per image with the detection drawn")
    add_polarity(p)
    p.add_argument("--min-radius", type=float, default=5.0, help="smallest circle radius in px (default: %(default)s)")
    p.add_argument("--max-radius", type=float, default=None, help="largest circle radius in px (default: 50)")
    p.add_argument("--allow-missing", action="store_true",
                   help="exit 0 even if some images have no target")
    p.add_argument("--max-megapixels", type=float, default=None,
                   help="refuse images larger than this, read from the file's header before decoding "
                        "(default: 50)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def add_polarity(p: argparse.ArgumentParser) -> None:
    """``--polarity dark|bright|auto`` (shared with ``calibrate`` and ``verify --images``)."""
    # the choices are eyetohand.imaging.detect.POLARITIES (not imported here: it loads OpenCV)
    p.add_argument("--polarity", choices=("dark", "bright", "auto"), default="dark",
                   help="dark circle on a bright strip (default), bright on dark, or auto: each image "
                        "looked at both ways")


def run(args: argparse.Namespace) -> int:
    from ..imaging.detect import UNREADABLE
    from ..imaging.pairing import (
        check_overlay_folder,
        detect_images,
        list_images,
        write_detections,
        write_overlays,
    )

    if args.max_megapixels is not None and not 0 < args.max_megapixels < 1e9:
        raise InputError(f"--max-megapixels must be a positive number of megapixels; got {args.max_megapixels:g}")
    paths = list_images(args.images)
    check_output(args.output, paths)
    if args.overlay:
        check_overlay_folder(args.overlay, paths)
    extra = {} if args.max_megapixels is None else {"max_pixels": int(args.max_megapixels * 1e6)}
    results = detect_images(paths, progress=not args.quiet, polarity=args.polarity,
                            min_radius=args.min_radius, max_radius=args.max_radius, **extra)
    write_detections(args.output, results)
    missing = [(p, d) for p, d in results if not d.ok]
    print(f"{len(results) - len(missing)} of {len(results)} images with a target; wrote {args.output}")
    if args.overlay:
        written = write_overlays(args.overlay, results)
        print(f"wrote {len(written)} overlays to {args.overlay}")
    for p, d in missing:
        why = f" ({d.message})" if d.status == UNREADABLE and d.message else ""   # too large, not an image
        print(f"{p}: {d.status}{why}", file=sys.stderr)
    if missing and not args.allow_missing:
        print(f"eyetohand detect: {len(missing)} image(s) without a target (use --allow-missing to accept)",
              file=sys.stderr)
        return 2
    return 0
