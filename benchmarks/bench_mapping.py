"""Mapping throughput and memory of every registered model, beside OpenCV, in one run.

Each model is fitted on a simulated cell (single-height models on ``wide-angle``: strong
radial and tangential distortion; multi-height models on ``two-heights``) and wrapped in a
:class:`eyetohand.Calibration`; ``Calibration.map(uv, z)`` - the public call, with its input
checks - then maps N random pixels of the image (multi-height models: at N random heights).
For every model and size, in the same loop (alternating, so that load from other jobs hits
both alike): our call and ``cv2.perspectiveTransform`` of the same pixels with the
homography's pixel-to-robot matrix; medians of the repeats, wall-clock and CPU time; the
ratio of the two throughputs; the extra peak memory of one call (tracemalloc, which
numpy reports its allocations to), beyond the (N, 3) output; and the time of the call's
domain check alone (``Model.domain_check``, the best of the repeats: what refusing pixels
beyond a horizon or a lens's fold costs).

The single-vector path is numpy, and OpenCV for the projective maps (there is no compiled
path: the default install is what is measured).  For the lens model also ``cv2.undistortPoints`` (default 5
fixed-point iterations, and up to 20) followed by ``cv2.perspectiveTransform``, with its
largest deviation from our mapping.  Writes ``benchmarks/results/mapping.md`` and
``mapping.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks mapping [-- --sizes 1e6 1e7 --repeats 15]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
#: every model (the issue's older target)
TARGET = 1e7
#: the issue's targets: homography points/s and share of OpenCV's throughput; lens points/s
TARGET_HOMOGRAPHY, TARGET_RATIO, TARGET_LENS = 1e8, 0.5, 3e7


def median_times(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU (process) seconds of ``fn()`` (after one warm-up call)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _paired_times(ours, peer, repeats: int) -> dict[str, float]:
    """Median (and best) wall and CPU seconds of ``ours()`` and ``peer()``, timed alternately
    (one warm-up each)."""
    ours(), peer()
    t = {"ours": [], "peer": [], "ours_cpu": [], "peer_cpu": []}
    for _ in range(repeats):
        for key, fn in (("ours", ours), ("peer", peer)):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            t[key].append(time.perf_counter() - t0)
            t[key + "_cpu"].append(time.process_time() - c0)
    return {**{k: statistics.median(v) for k, v in t.items()}, **{k + "_best": min(v) for k, v in t.items()}}


def _best_time(fn, repeats: int) -> float:
    """Shortest wall-clock seconds of ``fn()`` over ``repeats`` calls (after one warm-up)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _extra_peak(fn) -> int:
    """Peak bytes traced during ``fn()`` beyond the array it returns."""
    tracemalloc.start()
    try:
        out = fn()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return int(peak - out.nbytes)


def _set_path(path: str) -> None:
    """The one single-vector path (numpy, OpenCV for the projective maps): nothing to switch."""


def _fitted_calibrations():
    from eyetohand import Calibration
    from eyetohand.models import MODELS
    from eyetohand.simulate import CELLS
    planar_cell, multi_cell = CELLS["wide-angle"](), CELLS["two-heights"]()
    planar, _ = planar_cell.calibration_pairs(seed=0)
    multi, _ = multi_cell.calibration_pairs(seed=0)
    out = {}
    for kind, cls in MODELS.items():
        cell, pairs = (multi_cell, multi) if cls.multi_height else (planar_cell, planar)
        cal = Calibration(model=cls.fit(pairs), pairs=pairs, optimizer={"name": "none"}, metrics={})
        out[kind] = (cal, cell, pairs)
    return out


def _lens_peers(model, uv: np.ndarray, repeats: int) -> list[dict]:
    """cv2.undistortPoints + cv2.perspectiveTransform for the lens model, with deviations."""
    import cv2
    from eyetohand.models.affine import denorm_matrix
    ours = model(uv)[:, :2]
    src = np.ascontiguousarray(uv.reshape(-1, 1, 2))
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

    rows = []
    for label, it in (("cv2.undistortPoints (5 iterations) + perspectiveTransform", None),
                      ("cv2.undistortPoints (up to 20 iterations) + perspectiveTransform", 20)):
        t, _ = median_times(lambda: opencv(it), repeats)
        dev = float(np.abs(opencv(it).reshape(-1, 2) - ours).max())
        rows.append({"peer": label, "seconds": t, "points_per_s": len(uv) / t, "max_deviation": dev})
    return rows


def representation_table(seed: int = 0) -> tuple[list[str], list[dict]]:
    """What each model can represent: check rms of every model on every preset cell
    (``calibrate(model=kind, optimizer="lsq", outliers="auto")`` on the cell's default
    calibration pairs, 500 noise-free check points)."""
    from eyetohand import calibrate
    from eyetohand.core.errors import EyetohandError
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
            row[kind + "_rejected"] = cal.rejected_ids
        rows.append(row)
    return kinds, rows


def _targets(r: dict) -> str:
    """Which of the issue's targets a result row meets (wall-clock)."""
    if r["model"] == "homography":
        ok = r["points_per_s"] >= TARGET_HOMOGRAPHY and r["ratio_to_opencv"] >= TARGET_RATIO
        return f"{'yes' if ok else 'NO'} (>= 1e8/s and >= 0.5x OpenCV)"
    if r["model"] in ("lens", "lens-k1"):
        return f"{'yes' if r['points_per_s'] >= TARGET_LENS else 'NO'} (>= 3e7/s)"
    return f"{'yes' if r['points_per_s'] >= TARGET else 'NO'} (>= 1e7/s)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks mapping")
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e6, 1e7])
    ap.add_argument("--repeats", type=int, default=15, help="repeats at 2e6 points and below (a third above, at least 5)")
    ap.add_argument("--paths", nargs="+", default=["numpy"], choices=["numpy"])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-models-table", action="store_true", help="skip the check-rms table of every model")
    ap.add_argument("--no-peers", action="store_true", help="skip cv2.undistortPoints for the lens model")
    args = ap.parse_args(argv or [])
    import cv2
    import eyetohand

    cals = _fitted_calibrations()
    H = cals["homography"][0].model.matrix()
    paths = list(args.paths)
    results = []
    for size in args.sizes:
        n = int(size)
        reps = args.repeats if n <= 2_000_000 else max(5, args.repeats // 3)
        rng = np.random.default_rng(0)
        for kind, (cal, cell, pairs) in cals.items():
            cam = cell.camera
            uv = rng.uniform([0.1 * cam.width, 0.1 * cam.height], [0.9 * cam.width, 0.9 * cam.height], (n, 2))
            z = rng.uniform(*cal.model.state["z_range"], n) if cal.model.multi_height else None
            src = uv.reshape(-1, 1, 2)                       # a view: uv is C-contiguous

            def ours(cal=cal, uv=uv, z=z):
                return cal.map(uv, z)

            def peer(src=src):
                return cv2.perspectiveTransform(src, H)

            for path in paths:
                _set_path(path)
                t = _paired_times(ours, peer, reps)
                row = {"model": kind, "path": path, "n_points": n, "repeats": reps,
                       "seconds": t["ours"], "points_per_s": n / t["ours"],
                       "cpu_seconds": t["ours_cpu"], "points_per_cpu_s": n / t["ours_cpu"],
                       "opencv_seconds": t["peer"], "opencv_points_per_s": n / t["peer"],
                       "ratio_to_opencv": t["peer"] / t["ours"],
                       "ratio_to_opencv_cpu": t["peer_cpu"] / t["ours_cpu"],
                       "best_points_per_s": n / t["ours_best"], "best_opencv_points_per_s": n / t["peer_best"],
                       "ratio_to_opencv_best": t["peer_best"] / t["ours_best"],
                       "loadavg_1min": os.getloadavg()[0],
                       "extra_peak_bytes": _extra_peak(ours),
                       "domain_check_seconds": _best_time(
                           lambda m=cal.model, uv=uv, zz=cal.model.heights_for(z, n): m.domain_check(uv, zz),
                           reps)}
                xyz = cal.map(uv[:2000], None if z is None else z[:2000])
                truth = cell.backproject(uv[:2000], z[:2000] if z is not None else pairs.z[0])
                row["check_rms_first_2000"] = float(np.sqrt(np.mean(np.sum((xyz - truth) ** 2, axis=1))))
                if kind == "homography":
                    row["max_deviation_from_opencv"] = float(np.abs(peer().reshape(-1, 2) - ours()[:, :2]).max())
                row["targets"] = _targets(row)
                if kind == "lens" and path == paths[0] and not args.no_peers:
                    row["lens_peers"] = _lens_peers(cal.model, uv, reps)
                results.append(row)
                print(f"{kind:<17} {path:<8} N={n:>10,d} {n / t['ours'] / 1e6:8.1f} M points/s "
                      f"(OpenCV {n / t['peer'] / 1e6:6.1f}, ratio {row['ratio_to_opencv']:.2f}), "
                      f"extra peak {row['extra_peak_bytes'] / 1e6:.2f} MB, "
                      f"domain check {row['domain_check_seconds'] * 1e6:.1f} us", flush=True)
            del uv, z, src

    meta = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
            "eyetohand": eyetohand.__version__,
            "eyetohand_source": os.path.relpath(Path(eyetohand.__file__).resolve().parent, RESULTS.parent.parent),
            "machine": platform.machine(), "cpus": os.cpu_count(), "loadavg_at_end": list(os.getloadavg()),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "command": "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks mapping"
                       + (f" -- {' '.join(argv)}" if argv else "")}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kinds, rep_rows = representation_table() if not args.no_models_table else ([], [])
    (out / "mapping.json").write_text(json.dumps({
        "meta": meta, "targets": {"all_points_per_s": TARGET, "homography_points_per_s": TARGET_HOMOGRAPHY,
                                  "homography_ratio_to_opencv": TARGET_RATIO, "lens_points_per_s": TARGET_LENS},
        "results": results, "check_rms_by_cell": rep_rows}, indent=2) + "\n")
    (out / "mapping.md").write_text(report(meta, results, kinds, rep_rows))
    print(f"wrote {out / 'mapping.md'}")
    return 0


def report(meta: dict, results: list[dict], kinds: list[str], rep_rows: list[dict]) -> str:
    """mapping.md from the results."""
    lines = ["# Mapping throughput and memory", "",
             f"`{meta['command']}` — Python {meta['python']}, numpy {meta['numpy']}, OpenCV {meta['opencv']}, "
             f"{meta['cpus']} CPUs (shared with other jobs; load average "
             f"{meta['loadavg_at_end'][0]:.1f} at the end), one thread.", "",
             "`Calibration.map(uv, z)` on N random pixels (input checks included), and in the same loop, "
             "alternating, `cv2.perspectiveTransform` of the same pixels with the homography's matrix; "
             "medians of the repeats (and the ratio of the best times, the least disturbed by other jobs). "
             "Path *numpy*: numpy, and OpenCV for affine, similarity, homography and the lens models' "
             "homography. Extra peak: "
             "tracemalloc peak of one call "
             "beyond the (N, 3) output. Domain check: `Model.domain_check` alone, the best of the repeats "
             "(part of the call's time).", "",
             "| model | path | N | M points/s (wall) | M points/CPU s | OpenCV M points/s | ours / OpenCV "
             "| (best of repeats) | extra peak MB | domain check us | target | check rms |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |"]
    for r in results:
        lines.append(f"| {r['model']} | {r['path']} | {r['n_points']:,} | {r['points_per_s'] / 1e6:.1f} | "
                     f"{r['points_per_cpu_s'] / 1e6:.1f} | {r['opencv_points_per_s'] / 1e6:.1f} | "
                     f"{r['ratio_to_opencv']:.2f} | {r['ratio_to_opencv_best']:.2f} | "
                     f"{r['extra_peak_bytes'] / 1e6:.2f} | "
                     + (f"{r['domain_check_seconds'] * 1e6:.1f}" if "domain_check_seconds" in r else "-")
                     + f" | {r['targets']} | "
                     f"{r['check_rms_first_2000']:.4f} |")
    lines += ["", "check rms: error of the mapping against the simulator's exact back-projection on the "
              "first 2000 points, robot units (models that cannot represent the wide-angle lens show their "
              "misfit)."]
    dev = [r for r in results if "max_deviation_from_opencv" in r]
    if dev:
        lines += ["", "Largest |OpenCV - ours| of the homography on all N points: "
                  + ", ".join(f"{r['path']} N={r['n_points']:,}: {r['max_deviation_from_opencv']:.2e}" for r in dev)
                  + " (robot units, mm)."]
    peers = [r for r in results if r.get("lens_peers")]
    if peers:
        lines += ["", "## Lens model beside OpenCV's undistortion", "",
                  "| N | ours (path, M points/s) | peer | peer M points/s | ours / peer | max deviation (mm) |",
                  "| ---: | --- | --- | ---: | ---: | ---: |"]
        for r in peers:
            for p in r["lens_peers"]:
                lines.append(f"| {r['n_points']:,} | {r['path']}, {r['points_per_s'] / 1e6:.1f} | {p['peer']} | "
                             f"{p['points_per_s'] / 1e6:.1f} | {r['points_per_s'] / p['points_per_s']:.2f} | "
                             f"{p['max_deviation']:.2e} |")
    if rep_rows:
        lines += ["", "## What each model represents: check rms on every preset cell", "",
                  "`calibrate(pairs, model=kind, optimizer=\"lsq\", outliers=\"auto\", seed=0)` on the cell's "
                  "default calibration pairs (seed 0); rms of the x, y error on 500 noise-free check points "
                  "(seed 1), in the cell's robot unit; - where the model refuses the pairs.", "",
                  "| cell | " + " | ".join(kinds) + " |", "| --- |" + " ---: |" * len(kinds)]
        for r in rep_rows:
            cells = [("-" if r[k] is None else f"{r[k]:.4g}") for k in kinds]
            lines.append(f"| {r['cell']} ({r['units']}, {r['n_pairs']} pairs) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
