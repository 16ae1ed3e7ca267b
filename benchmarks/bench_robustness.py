"""Mis-detections across the simulated cells: are the planted outliers rejected, and what is left?

For every preset cell of :mod:`eyetohand.simulate`, grids of 3x3, 4x4 and 5x5
calibration pairs with 0, 1 and 2 planted mis-detections (5-30 px), two seeds:
``eyetohand.calibrate`` with its defaults (model ``auto``, ``lsq``, outliers
``auto``), then the check error on 100 noise-free points.  Reports, per cell
and per number of planted outliers, in how many pair sets the rejected ids are
exactly the planted ones, and the median and worst check rms.

Command: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks robustness``
(about a minute).  Results: ``benchmarks/results/robustness.md`` and ``.json``.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import eyetohand as eh  # noqa: E402
from eyetohand.simulate import CELLS  # noqa: E402

GRIDS = [(3, 3), (4, 4), (5, 5)]
N_OUTLIERS = [0, 1, 2]
SEEDS = [0, 1]
RESULTS = Path(__file__).parent / "results"


def run_one(name: str, grid: tuple[int, int], n_out: int, seed: int) -> dict:
    cell = CELLS[name]()
    pairs, info = cell.calibration_pairs(grid=grid, n_outliers=n_out, seed=seed)
    chk = cell.check_pairs(100, seed=99 + seed)
    t = time.perf_counter()
    try:
        cal = eh.calibrate(pairs, seed=seed)
    except eh.EyetohandError as exc:
        return {"cell": name, "grid": list(grid), "n_outliers": n_out, "seed": seed, "error": str(exc)}
    dt = time.perf_counter() - t
    z = chk.z if cal.model.multi_height else None
    e = np.linalg.norm(cal.map(chk.uv, z)[:, :2] - chk.xyz[:, :2], axis=1)
    rejected = sorted(cal.rejected_ids)
    return {"cell": name, "units": cell.units, "grid": list(grid), "n_outliers": n_out, "seed": seed,
            "model": cal.model.kind, "check_rms": float(np.sqrt(np.mean(e ** 2))),
            "rejected": rejected, "planted": sorted(info["outlier_ids"]),
            "exact": rejected == sorted(info["outlier_ids"]), "seconds": dt}


def main(argv: list[str]) -> int:
    rows = [run_one(*k) for k in itertools.product(CELLS, GRIDS, N_OUTLIERS, SEEDS)]
    L = ["# Mis-detections across the simulated cells", "",
         "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks robustness`", "",
         f"eyetohand {eh.__version__}; `calibrate()` with its defaults; grids {', '.join(f'{a}x{b}' for a, b in GRIDS)}, "
         f"{', '.join(map(str, N_OUTLIERS))} planted mis-detections of 5-30 px, seeds {SEEDS}; check rms on 100 "
         "noise-free points in the cell's units.", "",
         "| cell | planted | pair sets | rejected exactly the planted | median check rms | worst check rms |",
         "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for name in CELLS:
        for k in N_OUTLIERS:
            sel = [r for r in rows if r["cell"] == name and r["n_outliers"] == k and "error" not in r]
            if not sel:
                continue
            rms = [r["check_rms"] for r in sel]
            L.append(f"| {name} ({sel[0]['units']}) | {k} | {len(sel)} | {sum(r['exact'] for r in sel)} "
                     f"| {np.median(rms):.4g} | {max(rms):.4g} |")
    ok = [r for r in rows if "error" not in r]
    L += ["", f"Rejected exactly the planted outliers in {sum(r['exact'] for r in ok)} of {len(ok)} pair sets; "
          f"{len(rows) - len(ok)} refused with a message.", "", "Pair sets where they were not:", "",
          "| cell | grid | planted | seed | model | rejected | planted ids | check rms |",
          "| --- | --- | ---: | ---: | --- | --- | --- | ---: |"]
    for r in ok:
        if not r["exact"]:
            L.append(f"| {r['cell']} | {r['grid'][0]}x{r['grid'][1]} | {r['n_outliers']} | {r['seed']} | {r['model']} "
                     f"| {', '.join(r['rejected']) or '-'} | {', '.join(r['planted']) or '-'} | {r['check_rms']:.4g} |")
    for r in rows:
        if "error" in r:
            L.append(f"| {r['cell']} | {r['grid'][0]}x{r['grid'][1]} | {r['n_outliers']} | {r['seed']} | refused: {r['error']} | | | |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "robustness.md").write_text("\n".join(L) + "\n")
    (RESULTS / "robustness.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
