"""Real photos: the automatic model choice on few pairs, against a reference that knows the lens.

``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks realphotos [-- --quick]``

The pairs are corners (circle centres) detected in real photos of calibration targets
(:mod:`benchmarks.realphotos`: six cameras, 640 x 480 to 1280 x 720, lenses from nearly none to strong
barrel distortion; the committed points, with their provenance, in ``benchmarks/data/realphotos/``).
The plate is the working plane (z = 0) and its millimetres the robot frame.

* **Pair sets.**  From one photo, a sparse sub-grid of the target's lattice (3 x 3 for 9 pairs,
  5 x 3 for 15, 4 x 3, 4 x 4, 5 x 4, 5 x 5 for 12, 16, 20, 25; the longer side along the board's
  longer side) spread over the board, as calibration pairs (pixel -> plate mm); every other point
  of the photo is a check point.  Placements (:func:`placements`): the sub-grid over the whole
  board first, then others drawn with the seed from the spread sub-grids (each axis's first index
  0 or 1, last the end or one before, gaps within one of each other); a set keeps at least
  :data:`MIN_CHECK` check points.
* **Reference** (knows the lens): ``cv2.calibrateCamera`` on the camera's *other* photos (this one
  left out; k1, k2, p1, p2: :data:`REF_FLAGS`), then the calibration pixels undistorted with that
  camera and a homography to the plate fitted by least squares in mm on the calibration pairs
  (:func:`benchmarks.bench_heldout.fit_projective`, the held-out benchmark's oracle map).
* **Contenders**, on the same pairs: :data:`CONTENDERS`: ``eyetohand.calibrate`` automatic (default
  outliers; with the image size; with ``outliers="none"``), each relevant model by name with
  ``outliers="none"`` (the pinhole kinds with the image size, which they use), and
  ``cv2.findHomography(pixels, plate, 0)`` as the usual N-point recipe.
* **Scores**: check rms (mm) / the reference's check rms on the same set; per camera and pair
  count, the geometric mean and the worst; which models auto chose; correct pairs the outlier
  search rejected (every pair here is correct: each rejection is a false one), listed by set;
  the "N of M points are outside the calibrated area" warning (``Calibration.inside``, what
  ``eyetohand map`` warns with) on the check points, and how many of those lie on the board's edge
  within :data:`HAIR_PX` of the calibration pixels' hull; CPU seconds per fit.

Writes ``benchmarks/results/realphotos.md`` and ``.json`` (``--quick``: ``realphotos-quick.*``,
a smaller plan; other options: printed only, unless ``--out NAME``).  Seeds: ``--seed`` draws the
photos (when a plan caps them) and the placements; every fit has ``seed=0``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import eyetohand as eh  # noqa: E402
from eyetohand.fitting.diagnostics import calibrated_hull

from .bench_heldout import fit_projective  # noqa: E402
from .realphotos import CAMERAS, Photo, load_camera, manifest  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"

#: the reference camera model: k1, k2, p1, p2 (k3 fixed at 0).  Chosen on the photos alone, before
#: any contender ran: its leave-one-out reprojection error (calibrate on the other photos, solvePnP
#: on this one) is within 1 % of the five-term model's on every camera and up to 5 % below the k1, k2
#: model's; the five-term model's k3 wanders (1.08 on the Sony chessboard, -0.39 on a trinocular one)
REF_FLAGS = cv2.CALIB_FIX_K3
#: least check points a set keeps
MIN_CHECK = 8
#: a check point "a hair outside" the calibration pixels' hull: at most this far outside (px); "a
#: few px": up to FEW_PX (a board's straight edge bent by a strong lens between two calibration
#: corners); beyond: a sub-grid that stops short of the board's edge
HAIR_PX = 1.0
FEW_PX = 5.0

#: pair count -> (sub-grid columns, rows) on a board wider than high (swapped on a taller one)
SHAPES = {9: (3, 3), 12: (4, 3), 15: (5, 3), 16: (4, 4), 20: (5, 4), 25: (5, 5)}


@dataclass(frozen=True)
class Tier:
    """Pair count ``n`` on at most ``photos`` photos per camera (None: all), ``placements`` each."""

    n: int
    photos: int | None
    placements: int


#: the default plan (291 sets, 200 s of CPU measured) and the quick one (36 sets, about 30 s)
PLAN = (Tier(9, 13, 2), Tier(15, 13, 1), Tier(12, 4, 1), Tier(16, 4, 1), Tier(20, 3, 1), Tier(25, 3, 1))
QUICK = (Tier(9, 3, 1), Tier(15, 3, 1))


@dataclass(frozen=True)
class Contender:
    """One fit on a set's calibration pairs: ``calibrate(pairs, model, outliers)``, the pairs with
    the photo's image size when ``size``; ``model="cv2"`` is ``cv2.findHomography``."""

    name: str
    model: str
    outliers: str = "none"
    size: bool = False


CONTENDERS = (
    Contender("auto", "auto", "auto"),
    Contender("auto, image size", "auto", "auto", size=True),
    Contender("auto, outliers none", "auto", "none"),
    Contender("homography", "homography"),
    Contender("lens-k1", "lens-k1"),
    Contender("lens", "lens"),
    Contender("pinhole-k1", "pinhole-k1", size=True),
    Contender("pinhole", "pinhole", size=True),
    Contender("cv2.findHomography", "cv2"),
)
AUTOS = [c.name for c in CONTENDERS if c.model == "auto"]


# --------------------------------------------------------------------------- pair sets

def shape(cols: int, rows: int, n: int) -> tuple[int, int] | None:
    """(columns, rows) of the ``n``-point sub-grid on a ``cols`` x ``rows`` lattice, or None."""
    kc, kr = SHAPES[n]
    if rows > cols:
        kc, kr = kr, kc
    return (kc, kr) if kc <= cols and kr <= rows else None


def axis_choices(m: int, k: int) -> list[tuple[int, ...]]:
    """The spread choices of ``k`` of ``m`` lattice indices: the first 0 or 1, the last ``m - 1``
    or ``m - 2``, the gaps within one of each other.  The choice over the whole axis with its gaps
    as even as rounding allows (``round(linspace(0, m - 1, k))``) is first."""
    even = tuple(int(i) for i in np.round(np.linspace(0, m - 1, k)))
    if k >= m:
        return [tuple(range(m))]
    out = {even}
    for first in (0, 1):
        for last in (m - 1, m - 2):
            span = last - first
            if span < k - 1:
                continue
            lo = span // (k - 1)
            # gaps of lo or lo + 1 summing to span: choose which are the long ones
            n_long = span - lo * (k - 1)
            if lo == 0 or (n_long and lo + 1 > span):
                continue
            for longs in itertools.combinations(range(k - 1), n_long):
                gaps = [lo + (i in longs) for i in range(k - 1)]
                out.add(tuple(int(first + s) for s in np.concatenate([[0], np.cumsum(gaps)])))
    return [even] + sorted(out - {even})


def placements(cols: int, rows: int, n: int, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Up to ``count`` calibration sets of ``n`` lattice points (flat row-major indices, (n,) int):
    the sub-grid over the whole board first, then distinct ones drawn by ``rng``.  Empty when the
    lattice has no such sub-grid or it would leave fewer than :data:`MIN_CHECK` check points."""
    sh = shape(cols, rows, n)
    if sh is None or cols * rows - n < MIN_CHECK:
        return []
    ac, ar = axis_choices(cols, sh[0]), axis_choices(rows, sh[1])
    combos = list(itertools.product(range(len(ac)), range(len(ar))))
    order = [0] + [1 + int(i) for i in rng.permutation(len(combos) - 1)]
    out = []
    for j in order[:count]:
        ic, ir = combos[j]
        out.append(np.array([r * cols + c for r in ar[ir] for c in ac[ic]]))
    return out


# --------------------------------------------------------------------------- the reference

@dataclass
class Lens:
    """A camera from ``cv2.calibrateCamera``: ``K`` (3, 3), ``dist`` (5,), the reprojection rms (px)
    over the ``views`` photos it was calibrated on."""

    K: np.ndarray
    dist: np.ndarray
    rms: float
    views: int

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) undistorted normalised image coordinates of pixels ``uv`` (N, 2)."""
        return cv2.undistortPoints(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)


def calibrate_lens(photos: list[Photo], leave_out: str | None = None) -> Lens:
    """``cv2.calibrateCamera`` (:data:`REF_FLAGS`) on ``photos``, less the one named ``leave_out``."""
    use = [p for p in photos if p.file != leave_out]
    obj = [np.column_stack([p.xy, np.zeros(len(p.xy))]).astype(np.float32) for p in use]
    img = [p.uv.astype(np.float32).reshape(-1, 1, 2) for p in use]
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, use[0].size, None, None, flags=REF_FLAGS)
    return Lens(K, dist.ravel()[:5], float(rms), len(use))


def reference_map(lens: Lens, uv: np.ndarray, xy: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The lens-knowing map fitted to calibration pairs ``uv`` (N, 2) px -> ``xy`` (N, 2) mm: the
    pixels undistorted with ``lens``, then a homography by least squares in mm.  Returns
    ``f(uv) -> xy``."""
    xyz = np.column_stack([xy, np.zeros(len(xy))])
    f, _ = fit_projective(lens.normalised(uv), xyz, multi=False)
    return lambda q: f(lens.normalised(q), 0.0)


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a)[:, :2] - np.asarray(b)[:, :2]) ** 2, axis=1))))


def outside_px(hull: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,) distance (px) of pixels ``uv`` outside the polygon ``hull`` (M, 2); 0 inside or on it."""
    poly = hull.astype(np.float32).reshape(-1, 1, 2)
    d = np.array([cv2.pointPolygonTest(poly, (float(u), float(v)), True) for u, v in uv])
    return np.maximum(-d, 0.0)


def geomean(x: list[float]) -> float | None:
    x = [v for v in x if v is not None]
    return float(np.exp(np.mean(np.log(x)))) if x else None


# --------------------------------------------------------------------------- one set

def run_contender(c: Contender, pairs: eh.PointPairs, chk_uv: np.ndarray, chk_xy: np.ndarray) -> dict[str, Any]:
    """One contender's fit and check error on one set (``refused`` when the fit is refused)."""
    t = time.process_time()
    if c.model == "cv2":
        H, _ = cv2.findHomography(pairs.uv, pairs.xyz[:, :2], 0)
        q = np.column_stack([chk_uv, np.ones(len(chk_uv))]) @ H.T
        out = {"rms": rms(q[:, :2] / q[:, 2:], chk_xy)}
        out["cpu_s"] = time.process_time() - t
        return out
    try:
        cal = eh.calibrate(pairs, model=c.model, outliers=c.outliers, seed=0)
    except eh.EyetohandError as exc:
        return {"rms": None, "refused": str(exc)[:100], "cpu_s": time.process_time() - t}
    try:
        pred = cal.map(chk_uv)
    except eh.MappingError as exc:              # a check pixel outside the model's domain
        return {"rms": None, "refused": f"map: {str(exc)[:100]}", "cpu_s": time.process_time() - t,
                "model": cal.model.kind}
    out = {"rms": rms(pred, chk_xy), "cpu_s": time.process_time() - t, "model": cal.model.kind}
    if c.model != "auto":
        return out
    out["n_outside"] = int(np.sum(~cal.inside(chk_uv)))
    rep = cal.outliers
    if rep is not None:
        out["rejected"] = list(rep.rejected_ids)
        out["judged_by"] = rep.model
        if rep.note:
            out["outlier_note"] = rep.note
    sel = cal.selection
    if sel is not None and c.name == "auto":          # the choice in full for the default only
        out["reason"] = sel.reason
        out["excluded"] = list(sel.excluded_ids)
        out["candidates"] = {r.model: (round(float(r.cv_rms), 5) if r.ok else None) for r in sel.rows}
        # why a candidate was not admitted (a skip for too few pairs is the same in every set: left out)
        out["candidate_notes"] = {r.model: r.note for r in sel.rows if r.note and "pairs" not in r.note}
        out["candidate_rejections"] = {k: list(v.rejected_ids) for k, v in sel.reports.items()
                                       if v is not None and getattr(v, "rejected_ids", None)}
    return out


def run_set(cam_id: str, photo: Photo, lens: Lens, n: int, placement: int, cal_idx: np.ndarray) -> dict[str, Any]:
    cam = CAMERAS[cam_id]
    chk_idx = np.setdiff1d(np.arange(len(photo.uv)), cal_idx)
    uv, xy = photo.uv[cal_idx], photo.xy[cal_idx]
    chk_uv, chk_xy = photo.uv[chk_idx], photo.xy[chk_idx]
    ref = reference_map(lens, uv, xy)
    ref_rms = rms(ref(chk_uv), chk_xy)
    pairs = eh.pairs_from_arrays(uv, xy, ids=[photo.ids[i] for i in cal_idx], source=f"{cam_id}/{photo.file}")
    sized = pairs.with_image_size(photo.size)
    # the calibrated-area warning on the check points: where they are, against the hull
    hull = calibrated_hull(uv)
    dist = outside_px(hull, chk_uv)
    cr = photo.colrow[chk_idx]
    edge = (cr[:, 0] == 0) | (cr[:, 0] == cam.cols - 1) | (cr[:, 1] == 0) | (cr[:, 1] == cam.rows - 1)
    rec: dict[str, Any] = {
        "camera": cam_id, "photo": photo.file, "n": n, "placement": placement,
        "ids": [photo.ids[i] for i in cal_idx], "n_check": int(len(chk_idx)),
        "ref_rms": ref_rms, "ref_lens_rms_px": lens.rms,
        "outside": {"max_px": round(float(dist.max()), 3),
                    "n_out": int(np.sum(dist > 0)), "n_out_edge": int(np.sum(edge & (dist > 0))),
                    "n_hair": int(np.sum((dist > 0) & (dist <= HAIR_PX))),
                    "n_few": int(np.sum((dist > HAIR_PX) & (dist <= FEW_PX))), "n_far": int(np.sum(dist > FEW_PX))},
        "fits": {}}
    for c in CONTENDERS:
        r = run_contender(c, sized if c.size else pairs, chk_uv, chk_xy)
        r["ratio"] = None if r["rms"] is None else r["rms"] / ref_rms
        rec["fits"][c.name] = r
    return rec


# --------------------------------------------------------------------------- the run

def choose_photos(photos: list[Photo], cap: int | None, rng: np.random.Generator) -> list[Photo]:
    if cap is None or cap >= len(photos):
        return list(photos)
    keep = set(int(i) for i in rng.permutation(len(photos))[:cap])
    return [p for i, p in enumerate(photos) if i in keep]


def run(plan: tuple[Tier, ...], cameras: list[str], seed: int, progress: bool = True) -> dict[str, Any]:
    sets: list[dict[str, Any]] = []
    lenses: dict[str, Any] = {}
    t0 = time.perf_counter()
    for ci, cam_id in enumerate(cameras):
        cam = CAMERAS[cam_id]
        photos = load_camera(cam_id)
        full = calibrate_lens(photos)
        lenses[cam_id] = {"photos": len(photos), "rms_px": full.rms, "fx": full.K[0, 0], "fy": full.K[1, 1],
                          "cx": full.K[0, 2], "cy": full.K[1, 2], "dist": [float(d) for d in full.dist],
                          "size": list(photos[0].size), "points": len(photos[0].uv)}
        order = np.random.default_rng([seed, ci]).permutation(len(photos))
        loo: dict[str, Lens] = {}
        for tier in plan:
            chosen = [photos[i] for i in sorted(order[:tier.photos] if tier.photos else order)]
            for pi, photo in enumerate(chosen):
                rng = np.random.default_rng([seed, ci, tier.n, pi])
                for k, idx in enumerate(placements(cam.cols, cam.rows, tier.n, tier.placements, rng)):
                    if photo.file not in loo:
                        loo[photo.file] = calibrate_lens(photos, leave_out=photo.file)
                    sets.append(run_set(cam_id, photo, loo[photo.file], tier.n, k, idx))
                    if progress:
                        s = sets[-1]
                        print(f"{cam_id:12s} {photo.file:18s} n={tier.n:2d} #{k} ref {s['ref_rms']:.4f} mm  auto "
                              f"{s['fits']['auto']['ratio']:.2f}x ({s['fits']['auto'].get('model')})"
                              + (f" rejected {','.join(s['fits']['auto']['rejected'])}"
                                 if s['fits']['auto'].get('rejected') else ""), flush=True)
    return {"sets": sets, "lenses": lenses, "wall_s": time.perf_counter() - t0}


def summarise(sets: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (camera, pair count), then per pair count over all cameras ("all")."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for s in sets:
        groups.setdefault((s["camera"], s["n"]), []).append(s)
        groups.setdefault(("all", s["n"]), []).append(s)
    rows = []
    for (cam, n), g in sorted(groups.items(), key=lambda kv: (kv[0][0] == "all", kv[0][1], kv[0][0])):
        row: dict[str, Any] = {"camera": cam, "n": n, "sets": len(g),
                               "ref_rms_median": float(np.median([s["ref_rms"] for s in g])), "geomean": {},
                               "worst": {}, "refused": {}, "cpu_s": {}}
        for c in CONTENDERS:
            r = [s["fits"][c.name]["ratio"] for s in g]
            ok = [v for v in r if v is not None]
            row["geomean"][c.name] = geomean(ok)
            row["worst"][c.name] = max(ok) if ok else None
            row["refused"][c.name] = len(r) - len(ok)
            row["cpu_s"][c.name] = float(np.mean([s["fits"][c.name]["cpu_s"] for s in g]))
        for a in AUTOS:
            ch: dict[str, int] = {}
            for s in g:
                m = s["fits"][a].get("model")
                ch[m] = ch.get(m, 0) + 1
            row.setdefault("chosen", {})[a] = dict(sorted(ch.items(), key=lambda kv: -kv[1]))
            rej = [len(s["fits"][a].get("rejected", [])) for s in g]
            row.setdefault("rejections", {})[a] = {"sets": int(sum(1 for v in rej if v)), "pairs": int(sum(rej))}
        o = [s["outside"] for s in g]
        row["warning_sets"] = int(sum(1 for s in g if s["fits"]["auto"].get("n_outside", 0)))
        row["outside"] = {k: int(sum(x[k] for x in o)) for k in ("n_out", "n_out_edge", "n_hair", "n_few", "n_far")}
        row["n_check"] = int(sum(s["n_check"] for s in g))
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- the report

def _f(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


def _chosen(d: dict[str, int]) -> str:
    return ", ".join(f"{k} x{v}" for k, v in d.items())


#: the rows of the table in docs/accuracy.md: every camera at these pair counts, all cameras at every one
DOCS_PAIRS = (9, 15)


def ratio_table(rows: list[dict[str, Any]], docs: bool = False) -> str:
    """The main table: per camera and pair count, each contender's geometric mean of (check rms /
    the reference's) and, in brackets, the worst.  ``docs``: the rows docs/accuracy.md shows
    (:data:`DOCS_PAIRS`; tests/imaging/test_realphotos.py checks its numbers against realphotos.json)."""
    names = [c.name for c in CONTENDERS]
    lines = ["| camera | pairs | sets | reference rms mm | " + " | ".join(names) + " |",
             "|" + " --- |" * 2 + " ---: |" * (2 + len(names))]
    for r in rows:
        if docs and r["camera"] != "all" and r["n"] not in DOCS_PAIRS:
            continue
        cells = []
        for nm in names:
            g, w, ref = r["geomean"][nm], r["worst"][nm], r["refused"][nm]
            cells.append("-" if g is None else f"{g:.2f} ({w:.2f})" + (f" [{ref} refused]" if ref else ""))
        cam = "**all**" if r["camera"] == "all" else r["camera"]
        lines.append(f"| {cam} | {r['n']} | {r['sets']} | {r['ref_rms_median']:.4f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(res: dict[str, Any], cmd: str) -> str:
    rows = res["summary"]
    sets = res["sets"]
    mf = manifest()
    lines = ["# Real photos: few pairs against a lens-knowing reference", "",
             f"`{cmd}` ({res['wall_s']:.0f} s wall, {res['cpu_s']:.0f} s CPU; eyetohand {eh.__version__}, "
             f"OpenCV {cv2.__version__}, Python {platform.python_version()}, 1 BLAS thread, shared CPU; "
             f"seed {res['seed']}).", "",
             "Pair sets from real photos (benchmarks/data/realphotos/, provenance and licences there): a sparse "
             "sub-grid of one photo's lattice as calibration pairs (pixel -> plate mm, z = 0), the photo's other "
             "points as check points. Reference: the camera calibrated by `cv2.calibrateCamera` (k1, k2, p1, p2) "
             "on its *other* photos, the calibration pixels undistorted with it, a homography fitted by least "
             "squares in mm. Ratio: a contender's check rms / the reference's on the same set (below 1: better "
             "than the reference). `-- --explain CAMERA:PHOTO:PAIRS:PLACEMENT` reruns one set and prints its "
             "record: every contender, auto's candidates with their CV rms, every candidate's rejections.", "",
             "## The cameras (calibrateCamera on all their photos, k1, k2, p1, p2)", "",
             "| camera | photos | points per photo | image | reprojection rms px | fx | fy | cx | cy | k1 | k2 | p1 | p2 |",
             "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for cam, L in res["lenses"].items():
        d = L["dist"]
        lines.append(f"| {cam} | {L['photos']} | {L['points']} | {L['size'][0]} x {L['size'][1]} | {L['rms_px']:.3f} | "
                     f"{L['fx']:.1f} | {L['fy']:.1f} | {L['cx']:.1f} | {L['cy']:.1f} | {d[0]:.4f} | {d[1]:.4f} | "
                     f"{d[2]:.5f} | {d[3]:.5f} |")
    lines += ["", "Targets: " + "; ".join(f"{c}: {mf['cameras'][c]['title']}, {mf['cameras'][c]['target']['kind']} "
                                         f"{mf['cameras'][c]['target']['cols']} x {mf['cameras'][c]['target']['rows']}, "
                                         f"{mf['cameras'][c]['target']['pitch_mm']:g} mm"
                                         for c in res["lenses"]) + ".", ""]
    lines += ["## Geometric mean of (check rms / reference's), worst in brackets", "", ratio_table(rows)]
    lines += ["", "## What auto chose, and the correct pairs its outlier search rejected", "",
              "Every pair here is a correct detection: a rejection is a false one. `sets` = sets with a rejection, "
              "`pairs` = pairs rejected in all.", "",
              "| camera | pairs | auto chose | auto, image size chose | auto, outliers none chose | rejected by auto: sets / pairs | "
              "by auto, image size | CPU s: auto / auto, none / findHomography |",
              "| --- | ---: | --- | --- | --- | ---: | ---: | --- |"]
    for r in rows:
        ra, rs = r["rejections"]["auto"], r["rejections"]["auto, image size"]
        cam = "**all**" if r["camera"] == "all" else r["camera"]
        lines.append(f"| {cam} | {r['n']} | {_chosen(r['chosen']['auto'])} | {_chosen(r['chosen']['auto, image size'])} | "
                     f"{_chosen(r['chosen']['auto, outliers none'])} | {ra['sets']} / {ra['pairs']} | "
                     f"{rs['sets']} / {rs['pairs']} | {r['cpu_s']['auto']:.3f} / {r['cpu_s']['auto, outliers none']:.3f} / "
                     f"{r['cpu_s']['cv2.findHomography']:.4f} |")
    lines += ["", "### Every rejection, by set", "",
              "| camera | photo | pairs | placement | contender | rejected | judged by | chosen | ratio | with outliers none | "
              "each candidate's own rejections |",
              "| --- | --- | ---: | ---: | --- | --- | --- | --- | ---: | ---: | --- |"]
    n_rej = 0
    for s in sets:
        for a in ("auto", "auto, image size"):
            f = s["fits"][a]
            if f.get("rejected"):
                n_rej += 1
                lines.append(f"| {s['camera']} | {s['photo']} | {s['n']} | {s['placement']} | {a} | "
                             f"{', '.join(f['rejected'])} | {f.get('judged_by', '-')} | {f.get('model')} | "
                             f"{_f(f['ratio'])} | {_f(s['fits']['auto, outliers none']['ratio'])} | "
                             + "; ".join(f"{k}: {', '.join(v)}" for k, v in f.get("candidate_rejections", {}).items())
                             + " |")
    if not n_rej:
        lines.append("| (none) | | | | | | | | | | |")
    worst = sorted(sets, key=lambda s: -(s["fits"]["auto"]["ratio"] or 0))[:12]
    lines += ["", "## The worst sets for auto", "",
              "| camera | photo | pairs | placement | reference mm | auto | chose | rejected | auto, none (chose) | "
              "best by name | excluded from scoring |",
              "| --- | --- | ---: | ---: | ---: | ---: | --- | --- | --- | --- | --- |"]
    by_name = [c.name for c in CONTENDERS if c.model not in ("auto",)]
    for s in worst:
        f, fn = s["fits"]["auto"], s["fits"]["auto, outliers none"]
        best = min((nm for nm in by_name if s["fits"][nm]["ratio"] is not None), key=lambda nm: s["fits"][nm]["ratio"])
        lines.append(f"| {s['camera']} | {s['photo']} | {s['n']} | {s['placement']} | {s['ref_rms']:.4f} | "
                     f"{f['ratio']:.2f} | {f.get('model')} | {', '.join(f.get('rejected', [])) or '-'} | "
                     f"{_f(fn['ratio'])} ({fn.get('model')}) | {best} {s['fits'][best]['ratio']:.2f} | "
                     f"{', '.join(f.get('excluded', [])) or '-'} |")
    lines += ["", "## The calibrated-area warning on the check points", "",
              "`warned` = sets where auto's calibration calls some check points outside the calibrated area (the "
              "warning of `eyetohand map`: outside the calibration pixels' convex hull). `outside` = check points "
              "outside that hull, `on the edge` = those of them on the board's outer rows and columns; how far "
              f"outside: up to {HAIR_PX:g} px (a hair), {HAIR_PX:g}-{FEW_PX:g} px (a board edge bent by the lens "
              f"between two calibration corners), more than {FEW_PX:g} px (a sub-grid that stops short of the "
              "board's edge).", "",
              "| camera | pairs | sets | warned | check points | outside | on the edge | "
              f"<= {HAIR_PX:g} px | {HAIR_PX:g}-{FEW_PX:g} px | > {FEW_PX:g} px |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        cam = "**all**" if r["camera"] == "all" else r["camera"]
        o = r["outside"]
        lines.append(f"| {cam} | {r['n']} | {r['sets']} | {r['warning_sets']} | {r['n_check']} | {o['n_out']} | "
                     f"{o['n_out_edge']} | {o['n_hair']} | {o['n_few']} | {o['n_far']} |")
    return "\n".join(lines) + "\n"


def _round(v: Any) -> Any:
    """Floats to 6 significant digits, through dicts and lists (the raw results file's size)."""
    if isinstance(v, float):
        return float(f"{v:.6g}")
    if isinstance(v, dict):
        return {k: _round(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_round(x) for x in v]
    return v


def dump(res: dict[str, Any]) -> str:
    """The results (made JSON-ready by :func:`_round`) as JSON: one line per set, the rest indented."""
    res = dict(res)
    sets = res.pop("sets")
    head = json.dumps(res, indent=1)[:-2]
    return head + ',\n "sets": [\n' + ",\n".join(json.dumps(s) for s in sets) + "\n ]\n}\n"


def explain(spec: str, seed: int) -> int:
    """Print one set's record (every contender, auto's candidates and rejections) as JSON."""
    try:
        cam_id, file, n, k = spec.split(":")
        n, k = int(n), int(k)
    except ValueError:
        print(f"--explain: expected CAMERA:PHOTO:PAIRS:PLACEMENT, got {spec!r}")
        return 2
    if cam_id not in CAMERAS:
        print(f"--explain: unknown camera {cam_id!r}; one of {', '.join(CAMERAS)}")
        return 2
    cam, ci = CAMERAS[cam_id], list(CAMERAS).index(cam_id)
    photos = load_camera(cam_id)
    tier = next((t for t in PLAN if t.n == n), None)
    order = np.random.default_rng([seed, ci]).permutation(len(photos))
    chosen = [photos[i] for i in sorted(order[:tier.photos] if tier and tier.photos else order)]
    names = [p.file for p in chosen]
    if tier is None or file not in names:
        print(f"--explain: no set {spec!r} in the plan (pair counts {[t.n for t in PLAN]}; photos at {n} pairs: "
              f"{', '.join(names) if tier else '-'})")
        return 2
    pi = names.index(file)
    sets = placements(cam.cols, cam.rows, n, tier.placements, np.random.default_rng([seed, ci, n, pi]))
    if k >= len(sets):
        print(f"--explain: placement {k} not in the plan ({len(sets)} at {n} pairs)")
        return 2
    rec = run_set(cam_id, chosen[pi], calibrate_lens(photos, leave_out=file), n, k, sets[k])
    print(json.dumps(_round(rec), indent=1))
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks realphotos")
    ap.add_argument("--quick", action="store_true", help="9 and 15 pairs on 3 photos per camera, one placement")
    ap.add_argument("--seed", type=int, default=0, help="draws the photos and the placements (default 0)")
    ap.add_argument("--cameras", nargs="*", default=None, choices=list(CAMERAS))
    ap.add_argument("--sizes", nargs="*", type=int, default=None, choices=sorted(SHAPES),
                    help="only these pair counts of the plan")
    ap.add_argument("--out", default=None, help="results file stem (default realphotos, realphotos-quick)")
    ap.add_argument("--explain", default=None, metavar="CAMERA:PHOTO:PAIRS:PLACEMENT",
                    help="run one set of the plan (e.g. udacity:calibration20.jpg:9:0) and print its record")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite the results' .md from their .json (after a change of the report), no fits")
    a = ap.parse_args(argv)
    if a.explain:
        return explain(a.explain, a.seed)
    plan = QUICK if a.quick else PLAN
    if a.sizes:
        plan = tuple(t for t in plan if t.n in a.sizes)
    cameras = a.cameras or list(CAMERAS)
    custom = a.cameras is not None or a.sizes is not None or a.seed != 0
    stem = a.out or (None if custom else "realphotos-quick" if a.quick else "realphotos")
    if a.report_only:
        if not stem or not (RESULTS / f"{stem}.json").exists():
            print(f"--report-only: no results file {RESULTS / f'{stem}.json'}")
            return 2
        res = json.loads((RESULTS / f"{stem}.json").read_text(encoding="utf-8"))
    else:
        c0 = time.process_time()
        res = run(plan, cameras, a.seed)
        res["cpu_s"] = time.process_time() - c0
        res["seed"] = a.seed
        res["plan"] = [t.__dict__ for t in plan]
        res["summary"] = summarise(res["sets"])
        res["command"] = "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks realphotos" + (
            " -- " + " ".join(argv) if argv else "")
        # the report is made from the numbers as the results file keeps them (6 digits)
        res = _round(json.loads(json.dumps(res, default=float)))
    text = report(res, res["command"])
    print(text)
    if stem:
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"{stem}.md").write_text(text, encoding="utf-8")
        if not a.report_only:
            (RESULTS / f"{stem}.json").write_text(dump(res), encoding="utf-8")
    return 0
