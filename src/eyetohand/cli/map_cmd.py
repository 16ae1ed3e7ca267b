"""``eyetohand map CALIB.json POINTS -o OUT.csv``"""

from __future__ import annotations

import argparse
import csv
import io
import sys

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="map pixels to robot coordinates with a calibration",
                       description="Map pixels (CSV with u,v and optional z and id) to robot x,y,z.")
    p.add_argument("calibration", help="calibration file from 'eyetohand calibrate'")
    p.add_argument("points", help="CSV with columns u,v (optional z, id), or an image of the target")
    p.add_argument("-o", "--output", default="-", help="output CSV (default: print to stdout)")
    p.set_defaults(func=run)


def read_points(path: str) -> tuple[list[str] | None, np.ndarray, np.ndarray | None]:
    """(ids or None, uv (N, 2), z (N,) or None) from a CSV with u,v[,z][,id]."""
    from ..pairs import parse_number, read_table
    from pathlib import Path
    cols, lines, _ = read_table(path, ("u", "v"), ("z", "id"))
    name = Path(path).name
    uv = np.array([[parse_number(cols[c][i], f"{name} line {lines[i]}", c) for c in ("u", "v")]
                   for i in range(len(lines))])
    z = None
    if "z" in cols:
        z = np.array([parse_number(cols["z"][i], f"{name} line {lines[i]}", "z") for i in range(len(lines))])
    ids = [s.strip() for s in cols["id"]] if "id" in cols else None
    return ids, uv, z


def run(args: argparse.Namespace) -> int:
    from ..calibration import Calibration
    from ..io import atomic_write_text

    cal = Calibration.load(args.calibration)
    from ..detect import IMAGE_EXTENSIONS
    from pathlib import Path
    if Path(args.points).suffix.lower() in IMAGE_EXTENSIONS:
        return map_image(cal, args)
    ids, uv, z = read_points(args.points)
    xyz = cal.map(uv, z)
    inside = cal.inside(uv)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow((["id"] if ids is not None else []) + ["u", "v", "x", "y", "z", "inside"])
    for i in range(len(uv)):
        w.writerow(([ids[i]] if ids is not None else []) + [f"{uv[i, 0]:.6g}", f"{uv[i, 1]:.6g}"]
                   + [f"{c:.6f}" for c in xyz[i]] + [int(inside[i])])
    n_out = int(np.sum(~inside))
    if n_out:
        print(f"warning: {n_out} of {len(uv)} points are outside the calibrated area (the convex hull of "
              "the calibration pixels); their mapping is an extrapolation (column inside = 0)", file=sys.stderr)
    if args.output == "-":
        sys.stdout.write(buf.getvalue())
    else:
        atomic_write_text(args.output, buf.getvalue())
        print(f"mapped {len(uv)} points ({cal.units}); wrote {args.output}")
    return 0


def map_image(cal, args: argparse.Namespace) -> int:
    """``eyetohand map CALIB.json IMAGE``: detect the target and print its robot coordinates."""
    from pathlib import Path
    from ..detect import detect_file
    from ..errors import DetectionError
    from ..io import atomic_write_text

    det = detect_file(args.points)
    name = Path(args.points).name
    if not det.ok:
        raise DetectionError(f"{name}: {det.status}" + (f" ({det.message})" if det.message else ""))
    xyz = cal.map(np.array([[det.u, det.v]]))[0]
    print(f"{det.u:.3f} {det.v:.3f} -> {xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f} {cal.units} (status {det.status})")
    if args.output != "-":
        atomic_write_text(args.output, "image,u,v,x,y,z\n" + f"{name},{det.u:.4f},{det.v:.4f},"
                          + ",".join(f"{c:.6f}" for c in xyz) + "\n")
        print(f"wrote {args.output}")
    return 0
