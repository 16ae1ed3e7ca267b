"""Lens models and the automatic choice against an oracle that knows the lens, over noise replicates.

``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks lens [-- --replicates N]``

For each simulated cell and each of N noise replicates (seeds 0..N-1 of the
calibration pairs; 200 noise-free check points, seed 1000 + replicate): the rms
error on the check points (robot units) of

* ``auto``: :func:`eyetohand.fitting.choice.choose_model` then the chosen model fitted
  by least squares in robot units (``outliers="none"``: these cells have none);
* every candidate of the automatic set, and ``lens``/``lens-free`` at one height;
* ``auto, other set``: the same choice without ``lens`` at one height (the coarse set of the
  measured notes), with ``multiheight-lens`` added at several heights (the candidate-set
  comparison of ``docs/models.md``);
* ``pinhole (px)``: the pinhole model's start, i.e. ``cv2.calibrateCamera`` on the one view, the
  fit that minimises the reprojection error in pixels (objective comparison);
* the oracle of :mod:`benchmarks.bench_accuracy` (true lens undistortion, then the
  projective map by least squares in robot units).

The table gives each one's mean over the replicates of (its rms / the oracle's
rms), and the mean time of ``choose_model``.  Writes
``benchmarks/results/lens.md`` and ``lens.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import MODELS
from eyetohand.fitting.choice import automatic_candidates, choose_model
from eyetohand.simulate import CELLS, Camera, Cell

from .bench_accuracy import Oracle

RESULTS = Path(__file__).resolve().parent / "results"


def strong_wide_angle() -> Cell:
    """k1 = -0.3, k2 = 0.1, k3 = -0.01, principal point (8, -6) px off centre, small p1, p2,
    5 x 5 pairs filling 90 % of a 1920 x 1080 view."""
    cam = Camera(width=1920, height=1080, fx=1000.0, fy=1000.0, cx=959.5 + 8, cy=539.5 - 6,
                 k1=-0.3, k2=0.1, k3=-0.01, p1=0.0008, p2=-0.0006, distance=500.0, tilt=5.0,
                 tilt_axis=60.0, yaw=-20.0)
    return Cell(cam, mirrored=True, robot_rotation=-50.0, robot_offset=(300.0, -200.0), heights=(0.0,),
                coverage=0.9, name="strong-wide-angle")


def ideal() -> Cell:
    """No lens distortion, camera looking straight down."""
    cam = Camera(width=1280, height=1024, fx=2000.0, fy=2000.0, distance=600.0)
    return Cell(cam, name="ideal")


def cells() -> dict[str, Cell]:
    sw = strong_wide_angle()
    out = {"strong-wide-angle": sw,
           # the same with the robot's noise dominating the detector's (objective comparison)
           "strong, robot noise": sw.with_(pixel_noise=0.02, robot_noise=0.05, name="strong, robot noise"),
           "ideal": ideal()}
    for name in ("tilt", "mirrored", "wide-angle", "nine-points", "metres", "two-heights"):
        out[name] = CELLS[name]()
    return out


def rms(model, chk) -> float:
    z = chk.z if model.multi_height else None
    e = np.linalg.norm(model(chk.uv, z)[:, :2] - chk.xyz[:, :2], axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


def run_cell(cell: Cell, replicates: int) -> dict:
    multi = len(cell.heights) > 1
    kinds = [c.kind for c in automatic_candidates(len(cell.heights))]
    # the alternative candidate set: the notes' coarse set, without the 12-parameter lens (one height)
    # or with the 15-parameter 3x4 + lens (several)
    alt = kinds + ["multiheight-lens"] if multi else [k for k in kinds if k != "lens"]
    kinds += ["multiheight-lens"] if multi else ["lens-free"]
    ratios: dict[str, list[float]] = {k: [] for k in kinds + ["auto", "auto, other set", "pinhole (px)"]}
    oracle, chosen, times = [], [], []
    for r in range(replicates):
        pairs, _ = cell.calibration_pairs(seed=r)
        pairs = pairs.with_image_size((cell.camera.width, cell.camera.height))
        chk = cell.check_pairs(200, z=cell.check_z, seed=1000 + r)
        o = Oracle(cell, pairs)
        e_or = float(np.sqrt(np.mean(np.sum((o.map(chk.uv, chk.z) - chk.xyz[:, :2]) ** 2, axis=1))))
        oracle.append(e_or)
        t = time.perf_counter()
        sel = choose_model(pairs)
        times.append(time.perf_counter() - t)
        chosen.append(sel.kind)
        for k in kinds:
            if len(pairs) < MODELS[k].min_pairs():
                continue
            fit = fit_model(pairs, k)
            ratios[k].append(rms(fit.model, chk) / e_or)
            if k == ("multiheight-pinhole" if multi else "pinhole"):
                ratios["pinhole (px)"].append(rms(fit.start, chk) / e_or)
        ratios["auto"].append(rms(fit_model(pairs, sel.kind).model, chk) / e_or)
        sel2 = choose_model(pairs, candidates=alt)
        ratios["auto, other set"].append(rms(fit_model(pairs, sel2.kind).model, chk) / e_or)
    return {"cell": cell.name, "n_pairs": len(pairs), "replicates": replicates,
            "oracle_rms": float(np.mean(oracle)), "units": cell.units,
            "chosen": {k: chosen.count(k) for k in sorted(set(chosen))},
            "ratio": {k: (float(np.mean(v)) if v else None) for k, v in ratios.items()},
            "choose_s": float(np.mean(times))}


def table(rows: list[dict]) -> str:
    cols = ["auto", "auto, other set", "affine", "similarity", "homography", "lens-k1", "lens", "lens-free", "pinhole",
            "pinhole (px)", "multiheight", "multiheight-k1", "multiheight-lens", "multiheight-pinhole-k1", "multiheight-pinhole"]
    cols = [c for c in cols if any(r["ratio"].get(c) is not None for r in rows)]
    head = "| cell | pairs | oracle rms | chosen | " + " | ".join(cols) + " | choose s |"
    lines = [head, "|" + "---|" * (5 + len(cols))]
    for r in rows:
        ch = ", ".join(f"{k} {v}" for k, v in r["chosen"].items())
        vals = ["-" if r["ratio"].get(c) is None else f"{r['ratio'][c]:.2f}" for c in cols]
        lines.append(f"| {r['cell']} | {r['n_pairs']} | {r['oracle_rms']:.3g} {r['units']} | {ch} | "
                     + " | ".join(vals) + f" | {r['choose_s']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks lens")
    ap.add_argument("--replicates", type=int, default=10)
    ap.add_argument("--cells", nargs="*", default=None)
    a = ap.parse_args(argv)
    rows = []
    for name, cell in cells().items():
        if a.cells and name not in a.cells:
            continue
        rows.append(run_cell(cell, a.replicates))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    text = ("# Lens models and the automatic choice against the oracle\n\n"
            f"`OPENBLAS_NUM_THREADS=1 python -m benchmarks lens -- --replicates {a.replicates}`\n\n"
            "Each entry: mean over the replicates of (check rms / oracle's check rms).\n\n" + table(rows) + "\n")
    RESULTS.mkdir(exist_ok=True)
    if not a.cells:
        (RESULTS / "lens.md").write_text(text)
        (RESULTS / "lens.json").write_text(json.dumps(rows, indent=1))
    print(text)
    return 0
