"""Target detection against rendered truth, compared with OpenCV's SimpleBlobDetector and a plain cv2.fitEllipse.

``python -m benchmarks detect [-- --n 100 --negatives 20 --end 100 --ellipse 30 --perspective 60
--shape 1200x1600 --seed 0 --sets circle,ellipse,perspective --out NAME]``

Sets (seeded, :mod:`eyetohand.simulate.render`): ``clean`` and ``hard``
positives (the condition ranges of ``CONDITIONS``), and negatives of each
reason; and the target as it is held: ``strip-end`` positives
(:func:`~eyetohand.simulate.render.strip_end_scene`: the circle near the strip's
end and a long edge, anywhere, any angle, radius 7-30 px, blur, noise, light
gradient, vignetting, texture) with ``--end`` images, and as many of the same
scenes with a quarter and a half of the circle hidden
(:func:`~eyetohand.simulate.render.hide_circle`, dark or strip-bright occluder),
which must be refused as partly hidden.  For every image both detectors run on
the same pixels:

* eyetohand :func:`~eyetohand.imaging.detect.detect_target` with its defaults;
* ``cv2.SimpleBlobDetector`` set up for the same job (dark blobs, area of a
  circle of radius 5-50 px, circularity >= 0.8, convexity >= 0.9, inertia
  ratio >= 0.5, thresholds 10..220 in steps of 10).  It returns keypoints
  without a verdict; its centre error is taken at the keypoint nearest the
  truth (the most favourable reading), and an image counts as "found" when
  a keypoint lies within 2 px of it.  On a negative image any keypoint
  means it would have reported a target.

The circle seen at an angle (``--ellipse`` images per axis-ratio bin, set
``ellipse``): the same strip-end scenes with the circle drawn as an ellipse of
axis ratio 0.6-1.0 in six bins, its major axis at any orientation, half of
them drawn stretched across (ratio above 1); each scene also with 25 %, 33 %
and 50 % of the ellipse hidden (a straight-edged bar or a disc, alternately,
dark or strip-bright), which must be refused.  References on the same pixels:
SimpleBlobDetector with ellipse settings (inertia ratio >= 0.3, i.e. axis
ratio >= 0.55, circularity >= 0.7), and a plain ``cv2.fitEllipse`` on the
contour of the Otsu-thresholded dark region at the truth (told where the
target is; it has no verdict, so on hidden targets its error is what
accepting them would cost).  Set ``perspective`` (``--perspective`` images):
the circle on a plane tilted by 0-45 degrees seen by a camera of focal length
1200 or 2400 px, the centre error against the image ellipse's centre (what
the detector measures) and against the image of the circle's centre, and
without images, how much of that difference a homography calibration of a
tilted plane absorbs.

Writes ``benchmarks/results/detect.md`` and ``detect.json`` (other seeds or
sizes: ``detect-seed<S>-<W>x<H>.md/json``; ``--out NAME``: ``NAME.md/json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from eyetohand import calibrate, pairs_from_arrays
from eyetohand.imaging.detect import CUT, HIDDEN, NO_CIRCLE, NO_TARGET, OK, TWO, detect_target
from eyetohand.simulate.render import (hide_circle, image_ellipse, negative_scene, random_scene, render_target,
                                       strip_end_scene)

RESULTS = Path(__file__).parent / "results"
REASONS = [NO_TARGET, NO_CIRCLE, CUT, HIDDEN, TWO]


#: axis-ratio bins of the ellipse set (minor over major)
RATIO_BINS = ((0.6, 0.7), (0.7, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 0.98), (0.98, 1.0))
#: fractions of the ellipse hidden in the ellipse set
HIDDEN_FRACTIONS = (0.25, 0.33, 0.5)
#: focal lengths (px) of the perspective set and of the calibration of a tilted plane
FOCALS = (1200.0, 2400.0)
SETS = ("circle", "ellipse", "perspective")


def blob_detector(min_circularity: float = 0.8, min_inertia: float = 0.5) -> cv2.SimpleBlobDetector:
    """SimpleBlobDetector for dark blobs of a circle's area (radius 5-50 px); the defaults are
    for circles, ``min_inertia=0.3, min_circularity=0.7`` for ellipses down to an axis ratio of
    0.55 (OpenCV's inertia ratio is the square of the axis ratio)."""
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 0
    p.filterByArea, p.minArea, p.maxArea = True, math.pi * 5 ** 2, math.pi * 50 ** 2 * 1.2
    p.filterByCircularity, p.minCircularity = True, min_circularity
    p.filterByConvexity, p.minConvexity = True, 0.9
    p.filterByInertia, p.minInertiaRatio = True, min_inertia
    p.minThreshold, p.maxThreshold, p.thresholdStep = 10, 220, 10
    return cv2.SimpleBlobDetector_create(p)


def _stats(err: list[float]) -> dict[str, float]:
    e = np.asarray(err, float)
    if e.size == 0:
        return {"n": 0, "rms": math.nan, "max": math.nan, "median": math.nan}
    return {"n": int(e.size), "rms": float(np.sqrt(np.mean(e ** 2))), "max": float(e.max()),
            "median": float(np.median(e))}


def run_positive(condition: str, n: int, shape: tuple[int, int], seed: int, sbd) -> dict:
    rng = np.random.default_rng(seed)
    ours, theirs, t_ours, t_theirs = [], [], [], []
    status = Counter()
    sbd_found = sbd_extra = 0
    for i in range(n):
        scene = strip_end_scene(rng, shape) if condition == "strip-end" else random_scene(rng, condition, shape)
        img, t = render_target(scene, seed=seed * 100000 + i)
        t0 = time.perf_counter()
        d = detect_target(img)
        t_ours.append(time.perf_counter() - t0)
        status[d.status] += 1
        if d.ok:
            ours.append(math.hypot(d.u - t["u"], d.v - t["v"]))
        t0 = time.perf_counter()
        kps = sbd.detect(img)
        t_theirs.append(time.perf_counter() - t0)
        dist = sorted(math.hypot(k.pt[0] - t["u"], k.pt[1] - t["v"]) for k in kps)
        if dist and dist[0] < 2.0:
            sbd_found += 1
            theirs.append(dist[0])
        sbd_extra += sum(1 for x in dist if x >= 2.0)
    return {
        "n": n, "status": dict(status),
        "eyetohand": {"accepted": status[OK], **_stats(ours), "time_median_ms": 1e3 * float(np.median(t_ours))},
        "simpleblob": {"found": sbd_found, **_stats(theirs), "false_keypoints": sbd_extra,
                       "time_median_ms": 1e3 * float(np.median(t_theirs))},
    }


def run_negative(condition: str, n: int, shape: tuple[int, int], seed: int, sbd) -> dict:
    out = {}
    rng = np.random.default_rng(seed + 7919)
    for reason in REASONS:
        status = Counter()
        sbd_any = 0
        for i in range(n):
            img, t = render_target(negative_scene(reason, rng, condition, shape), seed=seed * 100000 + i)
            status[detect_target(img).status] += 1
            sbd_any += len(sbd.detect(img)) > 0
        out[reason] = {"n": n, "eyetohand": dict(status), "eyetohand_right_reason": status[reason],
                       "eyetohand_accepted": status[OK], "simpleblob_reported_a_blob": sbd_any}
    return out


def run_hidden(n: int, shape: tuple[int, int], seed: int, sbd) -> dict:
    """Strip-end scenes with a quarter / a half of the circle hidden (alternating, occluder
    dark or bright at random)."""
    rng = np.random.default_rng(seed + 104729)
    out = {}
    for fraction in (0.25, 0.5):
        out[f"{fraction:g}"] = {"n": 0, "eyetohand": Counter(), "simpleblob_reported_a_blob": 0}
    for i in range(n):
        fraction = (0.25, 0.5)[i % 2]
        img, t = render_target(hide_circle(strip_end_scene(rng, shape), fraction, rng), seed=seed * 100000 + i)
        r = out[f"{fraction:g}"]
        r["n"] += 1
        r["eyetohand"][detect_target(img).status] += 1
        r["simpleblob_reported_a_blob"] += len(sbd.detect(img)) > 0
    for r in out.values():
        r["eyetohand"] = dict(r["eyetohand"])
        r["eyetohand_right_reason"] = r["eyetohand"].get(HIDDEN, 0)
        r["eyetohand_accepted"] = r["eyetohand"].get(OK, 0)
    return out


def fit_ellipse_reference(img: np.ndarray, t: dict) -> tuple[float, float] | None:
    """A plain ``cv2.fitEllipse`` on the contour of the dark region at the truth: a window of
    twice the major semi-axis (+12 px) about it, Gaussian of 1 px, Otsu's threshold, the
    component under the true centre.  Told where the target is, and no verdict."""
    a = max(t.get("semi_axes", [t["radius"]]))
    half = int(2 * a + 12)
    x0, y0 = max(int(t["u"]) - half, 0), max(int(t["v"]) - half, 0)
    win = img[y0:y0 + 2 * half + 1, x0:x0 + 2 * half + 1]
    _, dark = cv2.threshold(cv2.GaussianBlur(win, (0, 0), 1.0), 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    _, lab = cv2.connectedComponents(dark)
    i, j = int(round(t["v"])) - y0, int(round(t["u"])) - x0
    if not (0 <= i < lab.shape[0] and 0 <= j < lab.shape[1]) or lab[i, j] == 0:
        return None
    contours, _ = cv2.findContours((lab == lab[i, j]).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=len)
    if len(c) < 5:
        return None
    (cu, cv_), _, _ = cv2.fitEllipse(c)
    return cu + x0, cv_ + y0


def ellipse_scene(rng: np.random.Generator, shape: tuple[int, int], lo: float, hi: float, **fixed):
    """A strip-end scene of a circle seen at an angle: axis ratio uniform in ``lo..hi``, the
    major axis at any orientation, half the time drawn stretched across (ratio above 1, the
    major semi-axis then still 7-30 px)."""
    q, r, angle = float(rng.uniform(lo, hi)), float(rng.uniform(7.0, 30.0)), float(rng.uniform(0.0, 180.0))
    if rng.random() < 0.5:
        fixed.update(axis_ratio=1.0 / q, radius=r * q, ellipse_angle=angle - 90.0)
    else:
        fixed.update(axis_ratio=q, radius=r, ellipse_angle=angle)
    return strip_end_scene(rng, shape, **fixed)


def run_ellipse(n: int, shape: tuple[int, int], seed: int) -> dict:
    """Per axis-ratio bin: ``n`` visible ellipses, and the same scenes with 25 / 33 / 50 % hidden."""
    rng = np.random.default_rng(seed + 15485863)
    sbd = blob_detector(min_circularity=0.7, min_inertia=0.3)
    out = []
    for b, (lo, hi) in enumerate(RATIO_BINS):
        vis = {"ours": [], "sbd": [], "fit": [], "status": Counter(), "stretched": 0, "time": []}
        hid = {f"{fr:g}": {"n": 0, "status": Counter(), "accepted_error": [], "sbd_blob": 0, "fit_error": []}
               for fr in HIDDEN_FRACTIONS}
        for i in range(n):
            scene = ellipse_scene(rng, shape, lo, hi)
            vis["stretched"] += scene.axis_ratio > 1
            img, t = render_target(scene, seed=seed * 100000 + 1000 * b + i)
            t0 = time.perf_counter()
            d = detect_target(img)
            vis["time"].append(time.perf_counter() - t0)
            vis["status"][d.status] += 1
            if d.ok:
                vis["ours"].append(math.hypot(d.u - t["u"], d.v - t["v"]))
            dist = sorted(math.hypot(k.pt[0] - t["u"], k.pt[1] - t["v"]) for k in sbd.detect(img))
            if dist and dist[0] < 2.0:
                vis["sbd"].append(dist[0])
            ref = fit_ellipse_reference(img, t)
            if ref is not None and math.hypot(ref[0] - t["u"], ref[1] - t["v"]) < 2.0:
                vis["fit"].append(math.hypot(ref[0] - t["u"], ref[1] - t["v"]))
            for k, fr in enumerate(HIDDEN_FRACTIONS):
                hidden = hide_circle(scene, fr, rng, kind=("bar", "disc")[(i + k) % 2])
                img, t = render_target(hidden, seed=seed * 100000 + 1000 * b + i)
                r = hid[f"{fr:g}"]
                r["n"] += 1
                d = detect_target(img)
                r["status"][d.status] += 1
                if d.ok:
                    r["accepted_error"].append(math.hypot(d.u - t["u"], d.v - t["v"]))
                r["sbd_blob"] += len(sbd.detect(img)) > 0
                ref = fit_ellipse_reference(img, t)
                r["fit_error"].append(math.inf if ref is None else math.hypot(ref[0] - t["u"], ref[1] - t["v"]))
        row = {"bin": [lo, hi], "n": n, "stretched": int(vis["stretched"]),
               "eyetohand": {"accepted": vis["status"][OK], "status": dict(vis["status"]), **_stats(vis["ours"]),
                             "time_median_ms": 1e3 * float(np.median(vis["time"]))},
               "simpleblob": {"found": len(vis["sbd"]), **_stats(vis["sbd"])},
               "fitellipse": {"found": len(vis["fit"]), **_stats(vis["fit"])}, "hidden": {}}
        for key, r in hid.items():
            fe = np.asarray(r["fit_error"])
            row["hidden"][key] = {"n": r["n"], "eyetohand": dict(r["status"]),
                                  "eyetohand_refused": r["n"] - r["status"][OK],
                                  "eyetohand_partly_hidden": r["status"][HIDDEN],
                                  "eyetohand_accepted": r["status"][OK],
                                  "accepted_error": _stats(r["accepted_error"]),
                                  "simpleblob_reported_a_blob": r["sbd_blob"],
                                  "fitellipse_error_median": float(np.median(fe)),
                                  "fitellipse_off_by_1px": int((fe >= 1.0).sum())}
        out.append(row)
    return {"bins": out}


def run_perspective(n: int, shape: tuple[int, int], seed: int) -> dict:
    """Circles on a tilted plane (axis ratio 0.7-1, i.e. 0-45 degrees) under perspective."""
    rng = np.random.default_rng(seed + 32452843)
    out = {}
    for f in FOCALS:
        ours, vs_circle, bias, status, ratios, refused = [], [], [], Counter(), [], []
        for i in range(n):
            scene = strip_end_scene(rng, shape, radius=float(rng.uniform(10.0, 25.0)),
                                    axis_ratio=float(rng.uniform(0.7, 1.0)), ellipse_angle=float(rng.uniform(0, 180)),
                                    focal=f)
            img, t = render_target(scene, seed=seed * 100000 + i)
            d = detect_target(img)
            status[d.status] += 1
            bias.append(math.hypot(t["u"] - t["circle_u"], t["v"] - t["circle_v"]))
            ratios.append(t["axis_ratio"])
            if not d.ok:
                refused.append({"axis_ratio": t["axis_ratio"], "status": d.status, "message": d.message})
            if d.ok:
                ours.append(math.hypot(d.u - t["u"], d.v - t["v"]))
                vs_circle.append(math.hypot(d.u - t["circle_u"], d.v - t["circle_v"]))
        out[f"{f:g}"] = {"n": n, "status": dict(status), "accepted": status[OK], "vs_ellipse_centre": _stats(ours),
                         "vs_circle_centre": _stats(vs_circle), "bias": _stats(bias),
                         "image_axis_ratio": [float(min(ratios)), float(max(ratios))], "refused": refused}
    return out


def bias_in_calibration(shape: tuple[int, int], focal: float, tilt: float, r_px: float = 20.0,
                        mm_per_px: float = 0.25, rise: float = 50.0) -> dict:
    """How much of the perspective bias a calibration absorbs.  The camera looks at a plane
    tilted by ``tilt`` degrees (optical axis through the image centre, ``mm_per_px`` there);
    circles of ``r_px`` px (at the centre) at 4 x 4 robot positions over the middle 80 % of the
    image give the pairs from their exact image ellipse centres (a perfect detector) or from
    the images of their centres; the calibration maps the ellipse centres of 12 x 12 check
    positions, against their true robot positions (error in px at the image centre).  One
    height (``homography``, ``auto``), and two heights ``rise`` mm apart (``multiheight``,
    checked at both and half-way)."""
    h, w = shape
    t = math.radians(tilt)
    K = np.array([[focal, 0.0, (w - 1) / 2], [0.0, focal, (h - 1) / 2], [0.0, 0.0, 1.0]])
    e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, math.cos(t), math.sin(t)])
    away = np.cross(e1, e2)                  # the plane's normal, away from the camera
    z0, rho = 100.0, r_px * mm_per_px

    def plane(z: float) -> np.ndarray:       # robot plane at height z -> image
        return K @ np.column_stack([e1, e2, np.array([0.0, 0.0, focal * mm_per_px]) - (z - z0) * away])

    def positions(k: int, z: float) -> np.ndarray:
        uu, vv = np.meshgrid(np.linspace(0.1 * w, 0.9 * w, k), np.linspace(0.1 * h, 0.9 * h, k))
        p = np.linalg.solve(plane(z), np.vstack([uu.ravel(), vv.ravel(), np.ones(k * k)]))
        return (p[:2] / p[2]).T

    def images(xy: np.ndarray, z: float, ellipse: bool) -> np.ndarray:
        out = []
        for x, y in xy:
            Hx = plane(z) @ np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])
            out.append(image_ellipse(Hx, rho)[0] if ellipse else Hx[:2, 2] / Hx[2, 2])
        return np.asarray(out)

    def error(model: str, heights: tuple[float, ...], ellipse: bool) -> dict:
        fit = [(positions(4, z), z) for z in heights]
        uv = np.vstack([images(xy, z, ellipse) for xy, z in fit])
        xyz = np.vstack([np.column_stack([xy, np.full(len(xy), z)]) for xy, z in fit])
        cal = calibrate(pairs_from_arrays(uv, xyz), model=model, outliers="none")
        checks = heights if len(heights) == 1 else heights + (sum(heights) / len(heights),)
        err = []
        for z in checks:
            xy = positions(12, z)
            mapped = cal.map(images(xy, z, ellipse), z=None if len(heights) == 1 else np.full(len(xy), z))
            err.extend(np.hypot(*(mapped[:, :2] - xy).T) / mm_per_px)
        return {"model": cal.model.kind, **_stats(err)}

    xy = positions(12, z0)
    bias = np.hypot(*(images(xy, z0, True) - images(xy, z0, False)).T)
    two = (z0, z0 + rise)
    return {"focal": focal, "tilt": tilt, "r_px": r_px, "mm_per_px": mm_per_px, "rise": rise,
            "bias_px": _stats(bias.tolist()),
            "homography": error("homography", (z0,), True),
            "homography, circle centres": error("homography", (z0,), False),
            "auto": error("auto", (z0,), True), "multiheight": error("multiheight", two, True),
            "multiheight, circle centres": error("multiheight", two, False)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_detect")
    ap.add_argument("--n", type=int, default=100, help="positive images per set")
    ap.add_argument("--negatives", type=int, default=20, help="negative images per reason and set")
    ap.add_argument("--end", type=int, default=100,
                    help="strip-end images, and as many with the circle partly hidden (default: %(default)s)")
    ap.add_argument("--ellipse", type=int, default=30,
                    help="visible ellipses per axis-ratio bin, each also hidden three ways (default: %(default)s)")
    ap.add_argument("--perspective", type=int, default=60,
                    help="images per focal length of the perspective set (default: %(default)s)")
    ap.add_argument("--shape", default="1200x1600", help="image HxW (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sets", default=",".join(SETS), help="which sets to run (default: %(default)s)")
    ap.add_argument("--out", default=None, help="results file name (default: detect, or detect-seed<S>-<W>x<H>)")
    args = ap.parse_args(argv or [])
    sets = [x.strip() for x in args.sets.split(",") if x.strip()]
    unknown = sorted(set(sets) - set(SETS))
    if unknown:
        ap.error(f"unknown set(s) {', '.join(unknown)}; use {', '.join(SETS)}")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    h, w = (int(s) for s in args.shape.lower().split("x"))
    shape = (h, w)
    sbd = blob_detector()
    t0 = time.perf_counter()
    res = {"shape": [h, w], "seed": args.seed, "n": args.n, "negatives": args.negatives, "sets": sets,
           "opencv": cv2.__version__, "numpy": np.__version__, "machine": platform.machine(),
           "cpu_threads_opencv": cv2.getNumThreads(), "positive": {}, "negative": {}}
    if "circle" in sets:
        for k, cond in enumerate(("clean", "hard")):
            res["positive"][cond] = run_positive(cond, args.n, shape, args.seed + k, sbd)
            res["negative"][cond] = run_negative(cond, args.negatives, shape, args.seed + k, sbd)
        if args.end:
            res["positive"]["strip-end"] = run_positive("strip-end", args.end, shape, args.seed + 2, sbd)
            res["hidden"] = run_hidden(args.end, shape, args.seed + 2, sbd)
    if "ellipse" in sets and args.ellipse:
        res["ellipse"] = run_ellipse(args.ellipse, shape, args.seed)
    if "perspective" in sets:
        if args.perspective:
            res["perspective"] = run_perspective(args.perspective, shape, args.seed)
        res["perspective_calibration"] = [bias_in_calibration(shape, f, tilt) for f in FOCALS
                                          for tilt in (14.0, 30.0, 45.0)]
    res["wall_s"] = time.perf_counter() - t0
    RESULTS.mkdir(exist_ok=True)
    # the default run is benchmarks/results/detect.*; other seeds or sizes get their own files
    name = args.out or ("detect" if (args.seed, shape) == (0, (1200, 1600)) else f"detect-seed{args.seed}-{w}x{h}")
    (RESULTS / f"{name}.json").write_text(json.dumps(res, indent=2) + "\n")
    md = report(res, argv or [])
    (RESULTS / f"{name}.md").write_text(md)
    print(md)
    return 0


def report(res: dict, argv: list[str]) -> str:
    h, w = res["shape"]
    lines = [f"# Target detection benchmark ({w}x{h} px, seed {res['seed']})", "",
             f"Command: `python -m benchmarks detect{' -- ' + ' '.join(argv) if argv else ''}`  ",
             f"OpenCV {res['opencv']}, numpy {res['numpy']}, {res['machine']}, "
             f"run time {res['wall_s']:.0f} s (rendering included).", ""]
    if res["positive"]:
        lines += circle_report(res)
    if res.get("ellipse"):
        lines += ellipse_report(res["ellipse"])
    if res.get("perspective_calibration"):
        lines += perspective_report(res.get("perspective"), res["perspective_calibration"])
    return "\n".join(lines)


def circle_report(res: dict) -> list[str]:
    lines = ["## Centre error against the rendered truth (px)", "",
             "| set | detector | accepted / found | rms | max | median | false keypoints | time median (ms) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for cond, r in res["positive"].items():
        e, s = r["eyetohand"], r["simpleblob"]
        lines.append(f"| {cond} ({r['n']}) | eyetohand | {e['accepted']} | {e['rms']:.4f} | {e['max']:.4f} | "
                     f"{e['median']:.4f} | - | {e['time_median_ms']:.1f} |")
        lines.append(f"| {cond} ({r['n']}) | SimpleBlobDetector | {s['found']} | {s['rms']:.4f} | {s['max']:.4f} | "
                     f"{s['median']:.4f} | {s['false_keypoints']} | {s['time_median_ms']:.1f} |")
    lines += ["", "eyetohand statuses on the positives: " + "; ".join(
        f"{c}: {dict(r['status'])}" for c, r in res["positive"].items()), "",
        "## Negative images", "",
        "| set | case | n | eyetohand: right reason | eyetohand: accepted (wrong) | eyetohand statuses | "
        "SimpleBlobDetector: reported a blob |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for cond, neg in res["negative"].items():
        for reason, r in neg.items():
            lines.append(f"| {cond} | {reason} | {r['n']} | {r['eyetohand_right_reason']} | {r['eyetohand_accepted']} | "
                         f"{r['eyetohand']} | {r['simpleblob_reported_a_blob']} |")
    if res.get("hidden"):
        lines += ["", "## The circle at the strip's end, partly hidden", "",
                  "| covered | n | eyetohand: partly hidden | eyetohand: accepted (wrong) | eyetohand statuses "
                  "| SimpleBlobDetector: reported a blob |", "| --- | --- | --- | --- | --- | --- |"]
        for frac, r in res["hidden"].items():
            lines.append(f"| {float(frac):.0%} | {r['n']} | {r['eyetohand_right_reason']} | "
                         f"{r['eyetohand_accepted']} | {r['eyetohand']} | {r['simpleblob_reported_a_blob']} |")
    tot = sum(r["n"] for neg in res["negative"].values() for r in neg.values())
    rej = sum(r["n"] - r["eyetohand_accepted"] for neg in res["negative"].values() for r in neg.values())
    right = sum(r["eyetohand_right_reason"] for neg in res["negative"].values() for r in neg.values())
    sbd = sum(r["simpleblob_reported_a_blob"] for neg in res["negative"].values() for r in neg.values())
    lines += ["", f"eyetohand rejected {rej} of {tot} negative images ({right} with the right reason); "
                  f"SimpleBlobDetector reported a blob on {sbd} of {tot}.", ""]
    return lines


def _bin(row: dict) -> str:
    lo, hi = row["bin"]
    return f"{lo:.2f}-{hi:.2f}"


def ellipse_report(ell: dict) -> list[str]:
    bins = ell["bins"]
    lines = ["## The circle seen at an angle: visible ellipses by axis ratio", "",
             "Strip-end scenes (radius 7-30 px, blur 0.5-2, noise 0-8, light gradient, vignetting, texture, strip "
             "margins 0.5-2 radii past and 0.5-1.5 beside), the circle drawn as an ellipse of the axis ratio in the "
             "bin, major axis at any orientation, about half drawn stretched across (ratio above 1). Centre error "
             "against the render's exact centre (px).", "",
             "| axis ratio | n (stretched) | eyetohand accepted | rms | max | SimpleBlobDetector (ellipse settings) "
             "found | rms | fitEllipse found | rms | max | eyetohand time median (ms) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in bins:
        e, s, f = r["eyetohand"], r["simpleblob"], r["fitellipse"]
        lines.append(f"| {_bin(r)} | {r['n']} ({r['stretched']}) | {e['accepted']} | {e['rms']:.4f} | {e['max']:.4f} | "
                     f"{s['found']} | {s['rms']:.4f} | {f['found']} | {f['rms']:.4f} | {f['max']:.4f} | "
                     f"{e['time_median_ms']:.1f} |")
    lines += ["", "eyetohand statuses on the visible ellipses: " + "; ".join(
        f"{_bin(r)}: {r['eyetohand']['status']}" for r in bins), "",
        "## The circle seen at an angle, partly hidden", "",
        "The same scenes with the fraction of the ellipse's area under a straight-edged bar or a disc "
        "(alternately), dark or strip-bright. fitEllipse: its median centre error, and on how many it is off by "
        "1 px or more (what accepting them would cost).", "",
        "| axis ratio | covered | n | eyetohand refused | as partly hidden | accepted (wrong) | eyetohand statuses "
        "| SimpleBlobDetector: reported a blob | fitEllipse error median (px) | fitEllipse off >= 1 px |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in bins:
        for frac, x in r["hidden"].items():
            lines.append(f"| {_bin(r)} | {float(frac):.0%} | {x['n']} | {x['eyetohand_refused']} | "
                         f"{x['eyetohand_partly_hidden']} | {x['eyetohand_accepted']} | {x['eyetohand']} | "
                         f"{x['simpleblob_reported_a_blob']} | {x['fitellipse_error_median']:.2f} | "
                         f"{x['fitellipse_off_by_1px']} |")
    vis = sum(r["n"] for r in bins)
    acc = sum(r["eyetohand"]["accepted"] for r in bins)
    hid = sum(x["n"] for r in bins for x in r["hidden"].values())
    ref = sum(x["eyetohand_refused"] for r in bins for x in r["hidden"].values())
    lines += ["", f"eyetohand accepted {acc} of {vis} visible ellipses and refused {ref} of {hid} partly hidden ones.",
              ""]
    return lines


def perspective_report(per: dict | None, cal: list[dict]) -> list[str]:
    lines = []
    if per:
        lines += ["## Perspective: the ellipse's centre is not the circle's", "",
                  "Strip-end scenes, the circle (radius 10-25 px) on a plane tilted by 0-45 degrees (axis ratio 0.7-1 "
                  "on the optical axis) about any direction, seen by a pinhole camera of the focal length given "
                  "(principal point at the image centre). The detector measures the centre of the image ellipse; "
                  "the image of the circle's centre is off it by the bias.", "",
                  "| focal (px) | n | image axis ratio | eyetohand accepted | error vs ellipse centre: rms | max | "
                  "vs circle centre: rms | max | bias: median | max |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for f, r in per.items():
            e, c, b = r["vs_ellipse_centre"], r["vs_circle_centre"], r["bias"]
            lo, hi = r["image_axis_ratio"]
            lines.append(f"| {f} | {r['n']} | {lo:.2f}-{hi:.2f} | {r['accepted']} | {e['rms']:.4f} | {e['max']:.4f} | "
                         f"{c['rms']:.4f} | {c['max']:.4f} | {b['median']:.4f} | {b['max']:.4f} |")
        lines.append("")
        for f, r in per.items():
            for x in r["refused"]:
                lines.append(f"- focal {f}: refused an image ellipse of axis ratio {x['axis_ratio']:.2f}: "
                             f"{x['status']}: {x['message']}")
        lines.append("")
    lines += ["## Does the calibration absorb the bias?", "",
              "No images: the robot plane tilted by the angle given, seen by the camera (optical axis through the "
              "image centre, 0.25 mm per px there); circles of 20 px (5 mm) at 4 x 4 robot positions over the middle "
              "80 % of the image give the pairs from their exact image ellipse centres (a perfect detector). The "
              "error of the calibration on 12 x 12 check positions, in px at the image centre (mm / 0.25). One "
              "height: homography, and the automatic choice; two heights 50 mm apart: multiheight (a 3 x 4 "
              "projection), checked at both and half-way. From the images of the circles' centres instead, both "
              "models are exact (below 1e-6 px).", "",
              "| focal (px) | tilt (deg) | bias over the field: median | max (px) | homography: rms | max | "
              "auto (model) | max | multiheight, two heights: rms | max |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in cal:
        b, hm, au, mh = r["bias_px"], r["homography"], r["auto"], r["multiheight"]
        lines.append(f"| {r['focal']:g} | {r['tilt']:g} | {b['median']:.4f} | {b['max']:.4f} | {hm['rms']:.4f} | "
                     f"{hm['max']:.4f} | {au['model']} | {au['max']:.4f} | {mh['rms']:.4f} | {mh['max']:.4f} |")
    lines.append("")
    return lines


if __name__ == "__main__":  # pragma: no cover
    import sys
    sys.exit(main(sys.argv[1:]))
