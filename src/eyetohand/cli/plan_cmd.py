"""``eyetohand plan --corners "x,y,z;x,y,z;x,y,z[;x,y,z]" -o plan.csv``: robot positions to visit."""

from __future__ import annotations

import argparse

from .argtypes import int_pair

from ..models import MODELS
from pathlib import Path
from ..core.errors import DegenerateError, InputError
from ..core.io import atomic_write_bytes, check_output
from ..analysis.plan import evaluate, parse_corners, plan, read_positions
from ..plotting.plan import error_map_png




def _floats(text: str) -> list[float]:
    try:
        return [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"heights must be numbers separated by commas; got {text!r}") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="plan the robot positions of a calibration and predict their error",
        description="Write the robot positions to visit (CSV id,x,y,z[,rz]) for calibrating a model over "
                    "the area spanned by 3 or 4 corners, and print the plan's predicted error from a "
                    "simulated camera (docs/plan-and-export.md).")
    p.add_argument("--corners", required=True,
                   help="robot x,y,z of 3 consecutive corners of a parallelogram or 4 corners in order, "
                        "separated by ';' (e.g. \"100,-200,50;500,-200,50;500,100,50\")")
    p.add_argument("--model", default="auto", choices=["auto"] + list(MODELS),
                   help="model to plan for (default: %(default)s, planned as lens)")
    p.add_argument("--grid", type=int_pair("grid", "5x4 (rows x columns)"), default=None,
                   help="rows x columns (rows along corners 1-4, columns along 1-2; default: from the model)")
    p.add_argument("--margin", type=float, default=None,
                   help="inset of the grid from the area's sides, robot units (default: 5%% of the shorter side)")
    e = p.add_mutually_exclusive_group()
    e.add_argument("--edges", dest="edges", action="store_true", default=None,
                   help="extra positions midway on the outer ring (default for lens models)")
    e.add_argument("--no-edges", dest="edges", action="store_false", help="no extra edge positions")
    p.add_argument("--rotation-poses", type=int, default=0,
                   help="poses with the tool turned about its z axis at the centre (column rz; default none)")
    p.add_argument("--arc", type=float, default=90.0, help="degrees the rotation poses span (default: %(default)s)")
    p.add_argument("--heights", type=_floats, default=None,
                   help="heights of the grid for a multi-height model, e.g. 0,80")
    p.add_argument("--units", default="mm", help="robot unit of the corners (default: %(default)s)")
    p.add_argument("--image-size", type=int_pair("size", "1280x1024"), default=None,
                   help="simulated camera image, WxH px (default: 1280x1024)")
    p.add_argument("--pixel-noise", type=float, default=None, help="simulated detection noise, px (default: 0.1)")
    p.add_argument("--robot-noise", type=float, default=None,
                   help="simulated robot repeatability, robot units (default: 0.01 mm)")
    p.add_argument("--trials", type=int, default=5, help="noise draws of the simulated check (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--compare", default=None, metavar="POSITIONS.csv",
                   help="also predict the error of these positions (columns x,y,z) in the same simulated cell")
    p.add_argument("--error-map", default=None, metavar="PNG", help="write the predicted error map")
    p.add_argument("-o", "--output", required=True, help="plan CSV to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:


    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer; got {args.seed}")
    check_output(args.output, (args.compare,))
    if args.error_map:
        check_output(args.error_map, (args.compare, args.output))

    camera = {k: v for k, v in (("image_size", args.image_size), ("pixel_noise", args.pixel_noise),
                                ("robot_noise", args.robot_noise)) if v is not None}
    corners = parse_corners(args.corners)
    other = read_positions(args.compare) if args.compare else None      # bad input fails before any work
    pl = plan(corners, model=args.model, grid=args.grid, margin=args.margin, rotation_poses=args.rotation_poses,
              rotation_arc=args.arc, heights=args.heights, edges=args.edges, units=args.units,
              trials=args.trials, seed=args.seed, **camera)
    if args.model == "auto":
        print(f"model auto: planned as for {pl.model} (edge positions for the distortion), which determines every "
              "candidate of the automatic choice")
    for line in pl.summary():
        print(line)
    compare = None
    if other is not None:
        name = Path(args.compare).name
        try:
            pred = evaluate(other, pl.model, pl.corners, cell=pl.prediction.cell, units=pl.units,
                            trials=args.trials, seed=args.seed, heights=pl.heights if len(pl.heights) > 1 else None)
        except DegenerateError as exc:
            print(f"compared with {name}: {exc}")
        else:
            compare = (name, other, pred)
            print(f"compared with {name} ({pred.n_pairs} positions): {pred.line()}")
            print(f"  the plan's predicted rms error is {pred.rms / pl.prediction.rms:.3g} times lower "
                  f"than {name}'s" if pred.rms >= pl.prediction.rms else
                  f"  {name}'s predicted rms error is {pl.prediction.rms / pred.rms:.3g} times lower than the plan's")
    png = error_map_png(pl, compare) if args.error_map else None
    pl.save(args.output)
    written = [f"{args.output} ({len(pl.positions)} positions)"]
    if png is not None:
        atomic_write_bytes(args.error_map, png)
        written.append(args.error_map)
    print("wrote " + ", ".join(written))
    return 0
