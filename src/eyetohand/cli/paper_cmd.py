"""``eyetohand paper [--out DIR] [--seed N] [--preset paper|scaled]``: section V reproduced."""

from __future__ import annotations

import argparse
from ..optimize.pso import PAPER_PRESET, PRESETS
from ..analysis.paper import reproduce


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paper", help="reproduce the paper's section V from the bundled data",
                       description="Fit the paper's Table 1, check on Table 2, compare linear, hybrid PSO, "
                                   "least squares, eyetohand's default and the method of the paper's ref. [19] "
                                   "(OpenCV camera calibration + plane intersection), all computed here, with the "
                                   "paper's printed Tables 2-4; write report.md, CSV tables and Fig. 4 / Fig. 5 "
                                   "as PNG into DIR.")
    p.add_argument("--out", default="paper-results", metavar="DIR",
                   help="folder for the report, tables and figures (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the hybrid PSO (default: %(default)s)")
    p.add_argument("--preset", default=PAPER_PRESET, choices=list(PRESETS), help="PSO preset (default: %(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rep = reproduce(seed=args.seed, preset=args.preset, out_dir=args.out)
    print(rep.summary_table())
    pso = rep.method("hybrid_pso").info
    print(f"hybrid PSO: fitness eq. (16) {pso['fitness_start']:.10f} -> {pso['fitness']:.10f} "
          f"({pso['message']})")
    print(f"wrote {args.out}/report.md, {len(rep.files) - 1} more files")
    return 0
