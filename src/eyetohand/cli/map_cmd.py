"""``eyetohand map CALIB.json POINTS -o OUT.csv``"""

from __future__ import annotations

import argparse
import csv
import io
import sys

import numpy as np
from ..data.pairs import parse_number, read_table
from pathlib import Path
from ..calibration.record import Calibration
from ..core.io import atomic_write_text, check_output
from ..core.errors import DetectionError, MappingError
from ..core.formatting import csv_decimals, length_decimals


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="map pixels to robot coordinates with a calibration",
                       description="Map pixels (CSV with u,v and optional z, rz, angle and id) to robot x,y,z. "
                                   "With rz (tool angle, degrees) the output is the position to command at that "
                                   "angle (calibrations with a tool offset, or with the target declared on the "
                                   "rotation axis; others refuse an rz they cannot command); with angle (an image "
                                   "angle, degrees "
                                   "from u toward v) the output adds robot_angle, its direction in the robot frame.")
    p.add_argument("calibration", help="calibration file from 'eyetohand calibrate'")
    p.add_argument("points", help="CSV with columns u,v (optional z, rz, angle, id), or an image of the target")
    p.add_argument("-o", "--output", default="-", help="output CSV (default: print to stdout)")
    p.set_defaults(func=run)


def read_points(path: str) -> tuple[list[str] | None, np.ndarray, dict[str, np.ndarray], list[int]]:
    """(ids or None, uv (N, 2), optional columns, file line of each point) from a CSV with
    u,v[,z][,rz][,angle][,id]; the optional columns present are in the dict, each (N,)."""
    cols, lines, _ = read_table(path, ("u", "v"), ("z", "rz", "angle", "id"))
    name = Path(path).name
    uv = np.array([[parse_number(cols[c][i], f"{name} line {lines[i]}", c) for c in ("u", "v")]
                   for i in range(len(lines))])
    extra = {c: np.array([parse_number(cols[c][i], f"{name} line {lines[i]}", c) for i in range(len(lines))])
             for c in ("z", "rz", "angle") if c in cols}
    ids = [s.strip() for s in cols["id"]] if "id" in cols else None
    return ids, uv, extra, lines


def warn_outside(inside: np.ndarray) -> None:
    """The warning on stderr when some of the mapped points (``inside`` (N,) bool) are outside the hull."""
    n_out = int(np.sum(~inside))
    if not n_out:
        return
    if len(inside) == 1:
        what = "the point is outside the calibrated area (the convex hull of the calibration pixels); " \
               "its mapping is an extrapolation (column inside = 0)"
    else:
        what = f"{n_out} of {len(inside)} points are outside the calibrated area (the convex hull of " \
               "the calibration pixels); their mapping is an extrapolation (column inside = 0)"
    print(f"warning: {what}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:

    if args.output != "-":
        check_output(args.output, (args.calibration, args.points))
    cal = Calibration.load(args.calibration)
    from ..imaging.detect import IMAGE_EXTENSIONS
    if Path(args.points).suffix.lower() in IMAGE_EXTENSIONS:
        return map_image(cal, args)
    ids, uv, extra, lines = read_points(args.points)
    z, rz, angle = extra.get("z"), extra.get("rz"), extra.get("angle")
    try:
        xyz = cal.map(uv, z, rz=rz)
    except MappingError as exc:     # a tool angle it cannot command, a pixel beyond the model's domain
        raise exc.named(lambda i: f"{Path(args.points).name} line {lines[i]}") from None
    if not np.isfinite(xyz).all():
        # (a lens model's undistortion has no answer far outside the image: nan was written, exit 0)
        i = int(np.argwhere(~np.isfinite(xyz))[0, 0])
        raise MappingError(f"{Path(args.points).name} line {lines[i]}: pixel ({uv[i, 0]:g}, {uv[i, 1]:g}) maps to a "
                           "position that is not finite (far outside the calibrated area, where the model has no "
                           "answer); it cannot be mapped")
    robot_angle = cal.robot_angle(uv, angle, z) if angle is not None else None
    inside = cal.inside(uv)
    d = csv_decimals(cal.units)             # 1 nm in every unit: 6 decimals in mm, 9 in m
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow((["id"] if ids is not None else []) + ["u", "v"] + (["rz"] if rz is not None else [])
               + (["angle"] if angle is not None else []) + ["x", "y", "z"]
               + (["robot_angle"] if robot_angle is not None else []) + ["inside"])
    for i in range(len(uv)):
        w.writerow(([ids[i]] if ids is not None else []) + [f"{uv[i, 0]:.6g}", f"{uv[i, 1]:.6g}"]
                   + ([f"{rz[i]:.6g}"] if rz is not None else []) + ([f"{angle[i]:.6g}"] if angle is not None else [])
                   + [f"{c:.{d}f}" for c in xyz[i]]
                   + ([f"{robot_angle[i]:.4f}"] if robot_angle is not None else []) + [int(inside[i])])
    warn_outside(inside)
    if args.output == "-":
        sys.stdout.write(buf.getvalue())
    else:
        atomic_write_text(args.output, buf.getvalue())
        print(f"mapped {len(uv)} points ({cal.units}); wrote {args.output}")
    return 0


def map_image(cal, args: argparse.Namespace) -> int:
    """``eyetohand map CALIB.json IMAGE``: detect the target and print its robot coordinates."""
    from ..imaging.detect import detect_file

    det = detect_file(args.points)
    name = Path(args.points).name
    if not det.ok:
        raise DetectionError(f"{name}: {det.status}" + (f" ({det.message})" if det.message else ""))
    uv = np.array([[det.u, det.v]])
    try:
        xyz = cal.map(uv)[0]
    except MappingError as exc:
        raise exc.named(name) from None
    inside = cal.inside(uv)
    warn_outside(inside)
    d = length_decimals([], cal.units)        # the same resolution in every unit: 4 decimals in mm, 7 in m
    print(f"{det.u:.3f} {det.v:.3f} -> {xyz[0]:.{d}f} {xyz[1]:.{d}f} {xyz[2]:.{d}f} {cal.units} (status {det.status})")
    if args.output != "-":
        atomic_write_text(args.output, "image,u,v,x,y,z,inside\n" + f"{name},{det.u:.4f},{det.v:.4f},"
                          + ",".join(f"{c:.{csv_decimals(cal.units)}f}" for c in xyz) + f",{int(inside[0])}\n")
        print(f"wrote {args.output}")
    return 0
