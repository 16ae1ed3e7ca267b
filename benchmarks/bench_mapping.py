"""Mapping throughput (points/s) of every registered model, beside OpenCV.

Each model is fitted on a simulated cell (single-height models on
``wide-angle``: strong radial and tangential distortion; multi-height models
on ``two-heights``), then maps N random pixels of the image with
``model(uv, z)`` - the public call, with its input checks - timed as the
median of repeats.  In the same run: ``cv2.perspectiveTransform`` with the
homography's pixel-to-robot matrix, and ``cv2.undistortPoints`` (default 5
fixed-point iterations, and with criteria for up to 20 iterations)
followed by ``cv2.perspectiveTransform`` for the lens model, each with its
largest deviation from our mapping.  Writes ``benchmarks/results/mapping.md``
and ``mapping.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks mapping [-- --sizes 1e6 1e7 --repeats 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TARGET = 1e7


def _median_time(fn, repeats: int) -> float:
    """Median wall-clock seconds of ``fn()`` over ``repeats`` (after one warm-up call)."""
    return _median_times(fn, repeats)[0]


def _median_times(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU (process) seconds of ``fn()``; CPU time is the steadier
    number on a machine shared with other jobs."""
    fn()                                                   # warm up (allocation, caches)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _fitted_models():
    from eyetohand.models import MODELS
    from eyetohand.simulate import CELLS
    planar_cell, multi_cell = CELLS["wide-angle"](), CELLS["two-heights"]()
    planar, _ = planar_cell.calibration_pairs(seed=0)
    multi, _ = multi_cell.calibration_pairs(seed=0)
    out = {}
    for kind, cls in MODELS.items():
        cell, pairs = (multi_cell, multi) if cls.multi_height else (planar_cell, planar)
        out[kind] = (cls.fit(pairs), cell, pairs)
    return out


def _opencv_peers(model, uv: np.ndarray, repeats: int) -> list[dict]:
    import cv2
    kind = model.kind
    rows = []
    if kind not in ("homography", "lens"):
        return rows
    ours = model(uv)[:, :2]
    src = np.ascontiguousarray(uv.reshape(-1, 1, 2))
    if kind == "homography":
        H = model.matrix()
        t = _median_time(lambda: cv2.perspectiveTransform(src, H), repeats)
        dev = float(np.abs(cv2.perspectiveTransform(src, H).reshape(-1, 2) - ours).max())
        rows.append({"peer": "cv2.perspectiveTransform", "seconds": t, "max_deviation": dev})
    if kind == "lens":
        from eyetohand.models.affine import denorm_matrix
        f, cu, cv = model.state["distortion_norm"]
        K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
        dist = np.asarray(model.params[8:12], dtype=float)
        H = denorm_matrix(model.state["xy_norm"]) @ np.append(model.params[:8], 1.0).reshape(3, 3)

        def opencv(iters=None):
            if iters is None:
                p = cv2.undistortPoints(src, K, dist)
            else:
                p = cv2.undistortPoints(src, K, dist, None, None, None,
                                        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iters, 1e-15))
            return cv2.perspectiveTransform(p, H)

        for label, it in (("cv2.undistortPoints (5 iterations) + perspectiveTransform", None),
                          ("cv2.undistortPoints (up to 20 iterations) + perspectiveTransform", 20)):
            t = _median_time(lambda: opencv(it), repeats)
            dev = float(np.abs(opencv(it).reshape(-1, 2) - ours).max())
            rows.append({"peer": label, "seconds": t, "max_deviation": dev})
    return rows


def representation_table(seed: int = 0) -> tuple[list[str], list[dict]]:
    """What each model can represent: check rms of every model on every preset cell
    (``calibrate(model=kind, optimizer="lsq", outliers="auto")`` on the cell's default
    calibration pairs, 500 noise-free check points)."""
    from eyetohand import calibrate
    from eyetohand.errors import EyetohandError
    from eyetohand.models import MODELS
    from eyetohand.simulate import CELLS
    kinds = list(MODELS)
    rows = []
    for name, make in CELLS.items():
        cell = make()
        pairs, info = cell.calibration_pairs(seed=seed)
        chk = cell.check_pairs(500, seed=seed + 1)
        row = {"cell": name, "units": cell.units, "n_pairs": len(pairs), "planted_outliers": info["outlier_ids"]}
        for kind in kinds:
            try:
                cal = calibrate(pairs, model=kind, optimizer="lsq", outliers="auto", seed=seed)
            except EyetohandError as exc:
                row[kind] = None
                row[kind + "_why"] = str(exc)
                continue
            z = chk.z if cal.model.multi_height else None
            e = np.linalg.norm((cal.map(chk.uv, z) - chk.xyz)[:, :2], axis=1)
            row[kind] = float(np.sqrt(np.mean(e ** 2)))
            row[kind + "_rejected"] = [r["id"] for r in cal.diagnostics["outliers"]["rejected"]]
        rows.append(row)
    return kinds, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks mapping")
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e6, 1e7])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-models-table", action="store_true", help="skip the check-rms table of every model")
    args = ap.parse_args(argv or [])
    import cv2
    from eyetohand import __version__

    models = _fitted_models()
    rng = np.random.default_rng(0)
    results = []
    for size in args.sizes:
        n = int(size)
        for kind, (model, cell, pairs) in models.items():
            cam = cell.camera
            uv = rng.uniform([0.1 * cam.width, 0.1 * cam.height], [0.9 * cam.width, 0.9 * cam.height], (n, 2))
            z = None
            if model.multi_height:
                lo, hi = model.state["z_range"]
                z = rng.uniform(lo, hi, n)
                call = (lambda m=model, uv=uv, z=z: m(uv, z))
            else:
                call = (lambda m=model, uv=uv: m(uv))
            reps = args.repeats if n <= 2_000_000 else max(1, args.repeats // 2)
            t, tc = _median_times(call, reps)
            row = {"model": kind, "n_points": n, "seconds": t, "points_per_s": n / t,
                   "cpu_seconds": tc, "points_per_cpu_s": n / tc,
                   "meets_target": n / t >= TARGET, "meets_target_cpu": n / tc >= TARGET,
                   "repeats": reps, "peers": []}
            if model.multi_height:
                xyz = model(uv[:2000], z[:2000])
                truth = cell.backproject(uv[:2000], z[:2000])
            else:
                xyz = model(uv[:2000])
                truth = cell.backproject(uv[:2000], pairs.z[0])
            row["check_rms_first_2000"] = float(np.sqrt(np.mean(np.sum((xyz - truth) ** 2, axis=1))))
            for peer in _opencv_peers(model, uv, reps):
                peer["points_per_s"] = n / peer["seconds"]
                peer["ours_over_peer_speed"] = (n / t) / peer["points_per_s"]
                row["peers"].append(peer)
            results.append(row)
            print(f"{kind:<17} N={n:>9,d}  {n / t / 1e6:8.1f} M points/s ({n / tc / 1e6:.1f} per CPU s)"
                  + "".join(f" | {p['peer'].split(' ')[0]} {p['points_per_s'] / 1e6:.1f} M/s" for p in row["peers"]),
                  flush=True)
            del uv, z

    meta = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
            "eyetohand": __version__, "machine": platform.machine(), "cpus": os.cpu_count(),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "command": "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks mapping"
                       + (f" -- {' '.join(argv)}" if argv else "")}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kinds, rep_rows = representation_table() if not args.no_models_table else ([], [])
    (out / "mapping.json").write_text(json.dumps({"meta": meta, "target_points_per_s": TARGET,
                                                  "results": results, "check_rms_by_cell": rep_rows},
                                                 indent=2) + "\n")
    lines = ["# Mapping throughput", "",
             f"`{meta['command']}` — Python {meta['python']}, numpy {meta['numpy']}, OpenCV {meta['opencv']}, "
             f"{meta['cpus']} CPUs (shared), one thread. `model(uv, z)` on N random pixels (median of "
             "repeats; input checks included). Target: 1e7 points/s.", "",
             "| model | N | M points/s (wall) | M points/CPU s | >= 1e7/s (wall, CPU) | check rms (robot units) "
             "| OpenCV peer | peer M points/s (wall) | ours / peer | max deviation |",
             "| --- | ---: | ---: | ---: | --- | ---: | --- | ---: | ---: | ---: |"]
    for r in results:
        base = (f"| {r['model']} | {r['n_points']:,} | {r['points_per_s'] / 1e6:.1f} | "
                f"{r['points_per_cpu_s'] / 1e6:.1f} | {'yes' if r['meets_target'] else 'NO'}, "
                f"{'yes' if r['meets_target_cpu'] else 'NO'} | {r['check_rms_first_2000']:.4f} |")
        if not r["peers"]:
            lines.append(base + " | | | |")
        for i, p in enumerate(r["peers"]):
            lines.append((base if i == 0 else "| | | | | | |") + f" {p['peer']} | {p['points_per_s'] / 1e6:.1f} | "
                         f"{p['ours_over_peer_speed']:.2f} | {p['max_deviation']:.2e} |")
    lines += ["", "check rms: error of the mapping against the simulator's exact back-projection on the first "
              "2000 points (models that cannot represent the wide-angle lens show their misfit). "
              "max deviation: largest |OpenCV - ours| in robot units on all N points."]
    if rep_rows:
        lines += ["", "## What each model represents: check rms on every preset cell", "",
                  "`calibrate(pairs, model=kind, optimizer=\"lsq\", outliers=\"auto\", seed=0)` on the cell's "
                  "default calibration pairs (seed 0); rms of the x, y error on 500 noise-free check points "
                  "(seed 1), in the cell's robot unit; - where the model refuses the pairs.", "",
                  "| cell | " + " | ".join(kinds) + " |", "| --- |" + " ---: |" * len(kinds)]
        for r in rep_rows:
            cells = [("-" if r[k] is None else f"{r[k]:.4g}") for k in kinds]
            lines.append(f"| {r['cell']} ({r['units']}, {r['n_pairs']} pairs) | " + " | ".join(cells) + " |")
    (out / "mapping.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'mapping.md'}")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
