"""Rotation scenes: the position to command at any tool angle, against a plain recipe and an oracle.

Scenes (simulated, ``Cell.rotation_pairs``): a calibration grid at tool angle 0
plus poses rotated about one position, the target at an offset of 5-40 mm from
the robot's point (scaled to the unit of the ``metres`` cell), arcs of 30-270
degrees, on the ``paper-like``, ``tilt``, ``wide-angle``, ``mirrored`` and
``metres`` cells.  For 60 random check pixels and random tool angles in
[-180, 180), the error is the distance between the commanded position returned
and the true one (``T - R(rz) o``, T the pixel's true point on the plane).

* **eyetohand**: ``calibrate(pairs)`` with its defaults (model chosen on the
  grid, offset estimated jointly with the map), then ``map(uv, rz=rz)``.
* **plain recipe**: a homography fitted to the grid (``cv2.findHomography``,
  least squares), a circle fitted (algebraically) through the rotated poses
  mapped by it; the offset is the vector from the circle's centre to the pose
  at angle 0; commands as ``H(uv) + R(0) o - R(rz) o``.
* **oracle**: the true camera (intrinsics and lens distortion known exactly),
  its plane map and the offset fitted jointly by least squares to the same pairs
  (``eyetohand.fitting.rotation.estimate`` with the oracle's fit).

Writes ``benchmarks/results/rotation.md`` and ``rotation.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks rotation
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
CELL_NAMES = ("paper-like", "tilt", "wide-angle", "mirrored", "metres")
OFFSETS_MM = (5.0, 20.0, 40.0)
ARCS = (30.0, 90.0, 270.0)


class _OracleFit:
    """The true camera's plane map fitted to target pairs (what :func:`rotation.estimate` needs)."""

    def __init__(self, cell, pairs):
        from benchmarks.bench_accuracy import Oracle
        self.o = Oracle(cell, pairs)
        self.n_params = 8

    def residuals(self, pairs):
        out = np.zeros((len(pairs), 3))
        out[:, :2] = self.o.map(pairs.uv, pairs.z) - pairs.xyz[:, :2]
        return out

    def map(self, uv, z):
        return self.o.map(uv, z)


def _circle(pts: np.ndarray) -> np.ndarray:
    """Centre (2,) of the least-squares algebraic circle through ``pts`` (M, 2) (Kasa)."""
    A = np.column_stack([2 * pts, np.ones(len(pts))])
    b = np.sum(pts * pts, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return sol[:2]


def _plain(pairs, info):
    import cv2
    from eyetohand.fitting.rotation import rot
    grid = np.abs(pairs.rz - info["rz_ref"]) < 1e-9
    H, _ = cv2.findHomography(pairs.uv[grid], pairs.xyz[grid, :2], 0)

    def hmap(uv):
        q = np.column_stack([uv, np.ones(len(uv))]) @ H.T
        return q[:, :2] / q[:, 2:]
    # the rotated poses and the grid pose at the same robot position lie on one circle
    rot_idx = np.flatnonzero(~grid)
    centre_F = pairs.xyz[rot_idx[0], :2]
    same = np.flatnonzero(grid & np.all(np.abs(pairs.xyz[:, :2] - centre_F) < 1e-9, axis=1))
    idx = np.concatenate([same, rot_idx])
    pts = hmap(pairs.uv[idx])
    c = _circle(pts)
    o_ref = hmap(pairs.uv[same])[0] - c                       # R(rz_ref) o
    o = rot(np.array([-info["rz_ref"]]))[0] @ o_ref

    def command(uv, rz):
        out = hmap(uv) + rot(np.array([info["rz_ref"]]))[0] @ o
        return out - rot(rz) @ o
    return command


def _oracle(cell, pairs, info):
    from eyetohand.fitting.rotation import ToolOffset, estimate, initial_offset
    grid = np.abs(pairs.rz - info["rz_ref"]) < 1e-9
    g = pairs.subset(np.flatnonzero(grid))
    first = _OracleFit(cell, g)
    f = np.column_stack([first.map(pairs.uv, pairs.z), pairs.z])
    o0 = initial_offset(f, pairs, info["rz_ref"])
    offset, fit = estimate(pairs, lambda t: _OracleFit(cell, t), o0, info["rz_ref"])

    def command(uv, rz):
        t = np.column_stack([fit.map(uv, np.full(len(uv), pairs.z[0])), np.full(len(uv), pairs.z[0])])
        return ToolOffset(offset.offset, offset.cov, offset.rz_ref, []).command(t, rz)[:, :2]
    return command


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks rotation", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    import eyetohand as eh
    from eyetohand.fitting.rotation import rot
    from eyetohand.simulate import CELLS

    rows = []
    for name in CELL_NAMES:
        cell = CELLS[name]()
        scale = 1.0 if cell.units == "mm" else 1e-3
        for off_mm in OFFSETS_MM:
            for arc in ARCS:
                for seed in range(args.seeds):
                    ang = np.radians(37.0 * (seed + 1))
                    offset = off_mm * scale * np.array([np.cos(ang), np.sin(ang)])
                    n_poses = 3 if arc <= 30 else 5
                    pairs, info = cell.rotation_pairs(offset=tuple(offset), arc=arc, n_poses=n_poses, seed=seed)
                    chk = cell.check_pairs(60, seed=100 + seed)
                    rz = np.random.default_rng(200 + seed).uniform(-180.0, 180.0, len(chk))
                    truth = chk.xyz[:, :2] - rot(rz) @ offset

                    def err(cmd):
                        e = np.linalg.norm(cmd - truth, axis=1)
                        return float(np.sqrt(np.mean(e ** 2)))
                    cal = eh.calibrate(pairs)
                    r = {"cell": name, "offset": off_mm, "arc": arc, "seed": seed, "model": cal.model.kind,
                         "ours": err(cal.map(chk.uv, rz=rz)[:, :2]) / scale,
                         "plain": err(_plain(pairs, info)(chk.uv, rz)) / scale,
                         "oracle": err(_oracle(cell, pairs, info)(chk.uv, rz)) / scale,
                         "offset_error": float(np.hypot(*(cal.tool_offset.offset - offset))) / scale}
                    rows.append(r)
                    print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}, flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "rotation.json").write_text(json.dumps(rows, indent=2) + "\n")
    md = ["# Rotation scenes: commanded-position error at any tool angle", "",
          "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks rotation`. Errors in mm (the "
          "`metres` cell converted), rms over 60 check pixels at random tool angles; medians over offsets "
          f"{', '.join(f'{o:g}' for o in OFFSETS_MM)} mm, arcs {', '.join(f'{a:g}' for a in ARCS)} degrees "
          f"and {args.seeds} seeds.", "",
          "| cell | scenes | eyetohand | plain recipe | oracle | plain / eyetohand | eyetohand / oracle | "
          "worst eyetohand / oracle | offset error |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name in CELL_NAMES:
        rs = [r for r in rows if r["cell"] == name]
        med = {k: statistics.median(r[k] for r in rs) for k in ("ours", "plain", "oracle", "offset_error")}
        ratio = statistics.median(r["plain"] / r["ours"] for r in rs)
        ratio_o = statistics.median(r["ours"] / r["oracle"] for r in rs)
        worst = max(r["ours"] / r["oracle"] for r in rs)
        md.append(f"| {name} | {len(rs)} | {med['ours']:.4f} | {med['plain']:.4f} | {med['oracle']:.4f} | "
                  f"{ratio:.1f}x | {ratio_o:.2f} | {worst:.2f} | {med['offset_error']:.4f} |")
    md += ["", "By arc (all cells):", "", "| arc | eyetohand | plain recipe | oracle | plain / eyetohand |",
           "| ---: | ---: | ---: | ---: | ---: |"]
    for arc in ARCS:
        rs = [r for r in rows if r["arc"] == arc]
        md.append(f"| {arc:g} | {statistics.median(r['ours'] for r in rs):.4f} | "
                  f"{statistics.median(r['plain'] for r in rs):.4f} | {statistics.median(r['oracle'] for r in rs):.4f} | "
                  f"{statistics.median(r['plain'] / r['ours'] for r in rs):.1f}x |")
    (RESULTS / "rotation.md").write_text("\n".join(md) + "\n")
    print(f"wrote {RESULTS / 'rotation.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
