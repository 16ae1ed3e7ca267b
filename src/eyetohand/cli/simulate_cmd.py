"""``eyetohand simulate [--cell NAME] ... -o DIR``: pairs from a virtual cell."""

from __future__ import annotations

import json
import argparse

from .argtypes import int_pair
from pathlib import Path

from ..simulate.cell import CELLS, get_cell
from ..core.errors import InputError
from ..core.io import atomic_write_text



def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="write calibration and check pairs from a virtual cell",
                       description="Simulate a camera above a robot's work plane and write DIR/calibration.csv, "
                                   "DIR/check.csv (columns id,u,v,x,y,z) and DIR/truth.json.")
    p.add_argument("--cell", default="paper-like", choices=list(CELLS), help="preset cell (default: %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--n", type=int, default=None, help="random calibration points per height")
    g.add_argument("--grid", type=int_pair("grid", "5x5"), default=None, help="calibration grid per height, RxC (default: the cell's)")
    p.add_argument("--pixel-noise", type=float, default=None, help="detection noise std, px (default: the cell's)")
    p.add_argument("--robot-noise", type=float, default=None,
                   help="robot repeatability std, robot units (default: the cell's)")
    p.add_argument("--outliers", type=int, default=None, help="number of planted mis-detections (default: the cell's)")
    p.add_argument("--n-check", type=int, default=100, help="number of check points (default: %(default)s)")
    p.add_argument("--tool-offset", type=float, nargs=2, metavar=("DX", "DY"), default=None,
                   help="a rotation scene: the target at this offset from the robot's point (tool frame, robot "
                        "units); the grid at tool angle 0 plus --poses poses rotated about one position over "
                        "--arc degrees; calibration.csv gets a column rz")
    p.add_argument("--arc", type=float, default=90.0, help="rotation scene: arc of the rotated poses, degrees "
                                                         "(default: %(default)s)")
    p.add_argument("--poses", type=int, default=5, help="rotation scene: number of rotated poses (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("-o", "--output", required=True, help="folder to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer; got {args.seed}")
    if args.n is not None and args.n < 1:
        raise InputError(f"--n must be at least 1; got {args.n}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    cell = get_cell(args.cell)
    if args.tool_offset is not None:
        if args.n is not None or args.outliers:
            raise InputError("a rotation scene (--tool-offset) takes --grid, not --n or --outliers")
        pairs, info = cell.rotation_pairs(offset=tuple(args.tool_offset), arc=args.arc, n_poses=args.poses,
                                          grid=args.grid, pixel_noise=args.pixel_noise,
                                          robot_noise=args.robot_noise, seed=args.seed)
        info = {**info, "outlier_ids": [], "offset": [float(v) for v in info["offset"]],
                "angles": [float(a) for a in info["angles"]]}
        info.pop("targets")
    else:
        pairs, info = cell.calibration_pairs(n=args.n, grid=args.grid, pixel_noise=args.pixel_noise,
                                             robot_noise=args.robot_noise, n_outliers=args.outliers, seed=args.seed)
    check = cell.check_pairs(args.n_check, seed=args.seed + 1_000_003)
    truth = {"cell_name": args.cell, **cell.to_dict(), "units": cell.units,
             "outlier_ids": info["outlier_ids"], "settings": info["settings"],
             **({"tool_offset": info["offset"], "rotation_angles": info["angles"]} if "offset" in info else {}),
             "check": {"n": len(check), "z": cell.check_z, "seed": args.seed + 1_000_003}}
    out.mkdir(parents=True, exist_ok=True)
    pairs.to_csv(out / "calibration.csv")
    check.to_csv(out / "check.csv")
    atomic_write_text(out / "truth.json", json.dumps(truth, indent=2) + "\n")
    print(f"cell {args.cell}: {len(pairs)} calibration pairs ({len(info['outlier_ids'])} outliers), "
          f"{len(check)} check pairs, robot units {cell.units}")
    print(f"wrote {out / 'calibration.csv'}, {out / 'check.csv'}, {out / 'truth.json'}")
    return 0
