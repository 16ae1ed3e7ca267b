"""Accuracy of the automatic model choice: paper data, simulated cells, timing.

``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks accuracy [-- --seeds N --quick --no-docs --first-seed K]``

(a) The paper's data: the model chosen by ``auto`` from Table 1 alone, its
    rms on the 9 check points of Table 2, beside the paper's method (model
    ``paper``, linear; and with the hybrid PSO), the conventional method of
    the paper's reference [19] run by this package (:mod:`eyetohand.analysis.baseline`)
    with the paper's printed Table 2 beside it, and every single model
    refined by least squares.
(b) Every preset cell of :mod:`eyetohand.simulate`: error of the fitted map on
    200 noise-free check points (rms and max, robot units; median over the
    noise replicates, seeds 0 .. N-1, default 10) for ``auto``
    (``calibrate(model="auto", optimizer="lsq", outliers="auto")``, whatever
    the registered models and the model choice are at the time of the run),
    for the oracle, for the form oracle (:class:`FormOracle`: the maximum-likelihood camera
    of the cell's lens form, its values unknown), for the reference [19] method (OpenCV ``calibrateCamera``
    on the plane with the principal point at the image centre, then ray-plane
    intersection; no outlier handling), for a homography (with the same
    outlier rejection as ``auto``), for ``auto`` without outlier rejection,
    and for the paper's method (linear and hybrid PSO).  The image size is
    given to the pairs when :class:`eyetohand.PointPairs` can carry it
    (``with_image_size``), so that models that use it get it.

    The oracle knows the camera's intrinsics and lens distortion exactly and
    which pairs are planted outliers.  It undistorts the calibration pixels
    with the true lens, fits the projective map from the undistorted
    normalised coordinates to the robot (a homography at one height, a 3x4
    projection at several), by DLT and then least squares in robot units, on
    the true inliers, and maps the check pixels the same way.  It is the
    best one can do with the noisy calibration pairs when only the pose is
    unknown and the fit is least squares in robot units.

    A full run (default seeds, not ``--quick``) also writes the main table of
    (b) into ``docs/accuracy.md`` and ``docs/models.md``, between the lines
    ``<!-- accuracy-table: begin ... -->`` and ``<!-- accuracy-table: end -->``
    (``--no-docs``: not).
(c) Timing: ``choose_model`` and the whole ``calibrate(model="auto")`` on 25
    pairs, median of repeated runs.

Writes ``benchmarks/results/accuracy.md`` and ``accuracy.json``.
"""

from __future__ import annotations

import argparse
import json
import re
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

import eyetohand as eh
from eyetohand.analysis import baseline
from eyetohand.models.base import normalisation
from eyetohand.fitting.pipeline import fit_model
from eyetohand.fitting.choice import Selection, choose_model
from eyetohand.simulate import CELLS, Cell

RESULTS = Path(__file__).resolve().parent / "results"
DOCS = Path(__file__).resolve().parents[1] / "docs"
#: the docs pages that show the table of (b), between these marker lines
DOC_PAGES = ("accuracy.md", "models.md")
BEGIN = "<!-- accuracy-table: begin (written by `python -m benchmarks accuracy`; do not edit) -->"
END = "<!-- accuracy-table: end -->"
#: seeds of a full run (the noise replicates of every cell)
SEEDS = 10


# --------------------------------------------------------------------------- oracle

def _undistorted(cell: Cell, uv: np.ndarray) -> np.ndarray:
    cam = cell.camera
    xd = np.column_stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy])
    return cam.undistort(xd)


def _h_apply(h: np.ndarray, xn: np.ndarray) -> np.ndarray:
    H = np.append(h, 1.0).reshape(3, 3)
    q = np.column_stack([xn, np.ones(len(xn))]) @ H.T
    return q[:, :2] / q[:, 2:]


def _p_backproject(p: np.ndarray, xn: np.ndarray, z: np.ndarray) -> np.ndarray:
    P = np.append(p, 1.0).reshape(3, 4)
    # rows of  xn * (P3 . X) = P1,2 . X  solved for x, y at the given z
    a = P[:2, None, :] - xn.T[:, :, None] * P[2][None, None, :]       # (2, N, 4)
    A = np.moveaxis(a[:, :, :2], 1, 0)                                 # (N, 2, 2)
    b = -(a[:, :, 2] * z + a[:, :, 3]).T                               # (N, 2)
    return np.linalg.solve(A, b[..., None])[..., 0]


class Oracle:
    """True-lens undistortion + projective map fitted by least squares in robot units."""

    def __init__(self, cell: Cell, pairs: eh.PointPairs):
        self.cell = cell
        xn = _undistorted(cell, pairs.uv)
        xy, z = pairs.xyz[:, :2], pairs.z
        self.multi = len(pairs.heights()) >= 2
        if not self.multi:
            T, S = normalisation(xn), normalisation(xy)
            a = (T[:2, :2] @ xn.T).T + T[:2, 2]
            b = (S[:2, :2] @ xy.T).T + S[:2, 2]
            n = len(a)
            G = np.zeros((2 * n, 9))
            G[0::2, 0:2], G[0::2, 2] = a, 1
            G[0::2, 6:8], G[0::2, 8] = -b[:, :1] * a, -b[:, 0]
            G[1::2, 3:5], G[1::2, 5] = a, 1
            G[1::2, 6:8], G[1::2, 8] = -b[:, 1:] * a, -b[:, 1]
            Hn = np.linalg.svd(G)[2][-1].reshape(3, 3)
            H = np.linalg.inv(S) @ Hn @ T
            h0 = (H / H[2, 2]).ravel()[:8]
            res = least_squares(lambda h: (_h_apply(h, xn) - xy).ravel(), h0, method="lm", xtol=1e-14, ftol=1e-14)
            self.h = res.x
        else:
            X = np.column_stack([pairs.xyz, np.ones(len(pairs))])
            n = len(X)
            G = np.zeros((2 * n, 12))
            G[0::2, 0:4], G[0::2, 8:12] = X, -xn[:, :1] * X
            G[1::2, 4:8], G[1::2, 8:12] = X, -xn[:, 1:] * X
            P = np.linalg.svd(G)[2][-1].reshape(3, 4)
            p0 = (P / P[2, 3]).ravel()[:11]
            res = least_squares(lambda p: (_p_backproject(p, xn, z) - xy).ravel(), p0, method="lm",
                                xtol=1e-14, ftol=1e-14)
            self.p = res.x

    def map(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        xn = _undistorted(self.cell, uv)
        return _p_backproject(self.p, xn, z) if self.multi else _h_apply(self.h, xn)


class PoseOracle:
    """Knows the camera matrix and the lens exactly and fits only the 6 of the pose: ``cv2.solvePnP``
    on the calibration pairs (robot points in mm), then least squares in robot units of the true
    rays' intersections with the planes.  Tighter than :class:`Oracle` (whose projective map has 8
    or 11 parameters) wherever the camera model is known; reported beside it."""

    def __init__(self, cell: Cell, pairs: eh.PointPairs):
        import cv2
        cam = cell.camera
        self.cell = cell
        obj = pairs.xyz * cell.scale
        ok, rvec, tvec = cv2.solvePnP(obj.reshape(-1, 1, 3), pairs.uv.reshape(-1, 1, 2), cam.K, cam.dist)
        xn = _undistorted(cell, pairs.uv)
        xy, z = pairs.xyz[:, :2], pairs.z
        p0 = np.concatenate([np.ravel(rvec), np.ravel(tvec)])
        res = least_squares(lambda p: (self._bp(p, xn, z) - xy).ravel(), p0, method="lm", xtol=1e-14, ftol=1e-14)
        self.p = res.x

    def _bp(self, p: np.ndarray, xn: np.ndarray, z: np.ndarray) -> np.ndarray:
        import cv2
        R, _ = cv2.Rodrigues(p[:3])
        c = -R.T @ p[3:]
        ray = np.column_stack([xn, np.ones(len(xn))]) @ R
        t = (z * self.cell.scale - c[2]) / ray[:, 2]
        return (c[:2] + t[:, None] * ray[:, :2]) / self.cell.scale

    def map(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        return self._bp(self.p, _undistorted(self.cell, uv), np.broadcast_to(z, (len(uv),)))


class FormOracle:
    """Knows the form of the cell's camera but none of its values: which of the lens terms
    ``k1, k2, k3, p1, p2`` the cell has (the others are held at zero), square pixels, and which pairs
    are outliers.  Fits the focal length, the principal point, those terms and the pose by
    maximum likelihood for the detector's noise: ``cv2.calibrateCamera`` (reprojection error in
    pixels) on the true inliers, started at the true camera (so that it reaches the global
    minimum; the start does not change the minimum), then maps a pixel by
    ``cv2.undistortPoints`` (iterated to 1e-15) and the ray's intersection with the plane robot-z = z.

    What is left between it and :class:`Oracle` is the price of not knowing the lens: the variance
    of the camera's 10-14 parameters where the oracle has 8 (11 at several heights).  Where the
    automatic choice is near this estimator, the pairs do not support more."""

    def __init__(self, cell: Cell, pairs: eh.PointPairs):
        import cv2
        cam = cell.camera
        #: object frame: the robot's, made right-handed (y flipped for a mirrored cell), in mm
        self.flip = np.array([1.0, -1.0 if cell.mirrored else 1.0, 1.0]) * cell.scale
        obj = pairs.xyz * self.flip
        self.plane = len(pairs.heights()) < 2
        self.z0 = obj[0, 2] if self.plane else 0.0
        obj = obj - [0.0, 0.0, self.z0]
        C = cv2
        flags = C.CALIB_USE_INTRINSIC_GUESS | C.CALIB_FIX_ASPECT_RATIO
        for term, flag in (("k1", C.CALIB_FIX_K1), ("k2", C.CALIB_FIX_K2), ("k3", C.CALIB_FIX_K3)):
            if getattr(cam, term) == 0:
                flags |= flag
        if cam.p1 == 0 and cam.p2 == 0:
            flags |= C.CALIB_ZERO_TANGENT_DIST
        size = (cam.width, cam.height)
        _, K, d, rv, tv = cv2.calibrateCamera([obj.astype(np.float64).reshape(-1, 1, 3)],
                                              [pairs.uv.astype(np.float64).reshape(-1, 1, 2)], size,
                                              cam.K.copy(), cam.dist.copy(), flags=flags,
                                              criteria=(3, 500, 1e-15))
        self.K, self.dist = K, d
        self.R = cv2.Rodrigues(rv[0])[0]
        self.t = np.ravel(tv[0])

    def map(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        import cv2
        xn = cv2.undistortPoints(np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2), self.K,
                                 self.dist, None, None, criteria=(3, 200, 1e-15)).reshape(-1, 2)
        zo = np.broadcast_to(np.asarray(z, dtype=float), (len(uv),)) * self.flip[2] - self.z0
        c = -self.R.T @ self.t                                  # the camera centre in the object frame
        ray = np.column_stack([xn, np.ones(len(xn))]) @ self.R   # R^T d, row-wise
        lam = (zo - c[2]) / ray[:, 2]
        return (c[:2] + lam[:, None] * ray[:, :2]) / self.flip[:2]


# --------------------------------------------------------------------------- experiment

def uncertainty_check(replicates: int) -> dict:
    """Predicted 1-sigma error and noise sigma against replicates of each cell's calibration."""
    from eyetohand.fitting.uncertainty import fit_uncertainty
    out = {}
    for name in ("paper-like", "tilt", "wide-angle", "nine-points", "two-heights"):
        cell = CELLS[name]()
        p0, _ = cell.calibration_pairs(seed=0)
        kind = choose_model(p0, optimizer="lsq").kind
        chk = cell.check_pairs(100, seed=777)
        zc = chk.z if eh.MODELS[kind].multi_height else None
        err, pred, sig = [], [], []
        for seed in range(replicates):
            pairs, _ = cell.calibration_pairs(seed=seed)
            m = fit_model(pairs, kind, "lsq").model
            u = fit_uncertainty(pairs, m)
            err.append(np.linalg.norm(m(chk.uv, zc)[:, :2] - chk.xyz[:, :2], axis=1))
            pred.append(u.predicted_error(chk.uv, zc))
            sig.append(u.sigma)
        err, pred = np.array(err), np.array(pred)
        # effective noise per coordinate: robot noise plus pixel noise times the local scale
        J = np.linalg.norm(np.diff(cell.backproject(np.array([[cell.camera.cx, cell.camera.cy],
                                                               [cell.camera.cx + 1, cell.camera.cy]]),
                                                    cell.heights[0]), axis=0)[0, :2])
        eff = float(np.hypot(cell.robot_noise, cell.pixel_noise * J))
        ratio = np.sqrt(np.mean(err ** 2, 0)) / np.sqrt(np.mean(pred ** 2, 0))
        out[name] = {"model": kind, "replicates": replicates, "actual_rms": float(np.sqrt(np.mean(err ** 2))),
                     "predicted_rms": float(np.sqrt(np.mean(pred ** 2))),
                     "ratio_median": float(np.median(ratio)), "ratio_min": float(ratio.min()),
                     "ratio_max": float(ratio.max()), "sigma_mean": float(np.mean(sig)),
                     "sigma_rms": float(np.sqrt(np.mean(np.square(sig)))), "noise_effective": eff}
        print(f"  {name}: {out[name]}", flush=True)
    return out


def fold_state(seeds: int) -> dict:
    """The choice with folds sharing the all-pairs model state (default) against every fold
    fitting its own (``eyetohand.fitting.crossval.OWN_FOLD_FITS``)."""
    import eyetohand.fitting.crossval as S
    out = {}
    sets = [("paper data", eh.datasets.paper().calibration)]
    for name, make in CELLS.items():
        for seed in range(seeds):
            sets.append((f"{name} seed {seed}", make().calibration_pairs(seed=seed)[0]))
    same = 0
    rows = []
    for label, pairs in sets:
        r = {}
        for own in (False, True):
            S.OWN_FOLD_FITS = own
            try:
                t = time.perf_counter()
                sel = choose_model(pairs, optimizer="lsq")
                r[own] = (sel.kind, next(x.cv_rms for x in sel.rows if x.model == sel.kind), time.perf_counter() - t,
                          {x.model: x.cv_rms for x in sel.rows if x.ok})
            finally:
                S.OWN_FOLD_FITS = False
        same += r[False][0] == r[True][0]
        rows.append({"set": label, "shared": r[False][:3], "own": r[True][:3],
                     "lens_cv": (r[False][3].get("lens"), r[True][3].get("lens"))})
    out["rows"] = rows
    out["same_choice"] = same
    out["n"] = len(sets)
    out["time_shared"] = _median([x["shared"][2] for x in rows])
    out["time_own"] = _median([x["own"][2] for x in rows])
    return out


# --------------------------------------------------------------------------- helpers

def _err(xy_pred: np.ndarray, chk: eh.PointPairs) -> tuple[float, float]:
    e = np.linalg.norm(xy_pred[:, :2] - chk.xyz[:, :2], axis=1)
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def _cal_err(cal: eh.Calibration, chk: eh.PointPairs) -> tuple[float, float]:
    z = chk.z if cal.model.multi_height else None
    if not cal.model.multi_height and not cal.pairs.is_coplanar():
        z = chk.z
    return _err(cal.map(chk.uv, z), chk)


def _median(xs: list[float]) -> float:
    return float(np.median(np.asarray(xs, dtype=float)))


def paper_data(quick: bool) -> dict:
    d = eh.datasets.paper()
    out: dict = {"rows": []}
    cal = eh.calibrate(d.calibration, model="auto", optimizer="lsq", outliers="auto")
    rms, mx = _cal_err(cal, d.check)
    out["auto"] = {"model": cal.model.kind, "rms": rms, "max": mx,
                   "outliers": cal.rejected_ids,
                   "table": cal.selection.to_dict()}
    out["rows"].append({"method": f"auto (chose {cal.model.kind})", "rms": rms, "max": mx})
    lin = eh.calibrate(d.calibration, model="paper", optimizer="none")
    out["rows"].append({"method": "paper's method, linear (paper, none)", **dict(zip(("rms", "max"), _cal_err(lin, d.check)))})
    if "pso" in eh.OPTIMIZERS:
        pso = [eh.calibrate(d.calibration, model="paper", optimizer="pso", seed=s) for s in range(1 if quick else 5)]
        e = [_cal_err(c, d.check) for c in pso]
        out["rows"].append({"method": f"paper's method, hybrid PSO (median of {len(e)} seeds)",
                            "rms": _median([a for a, _ in e]), "max": _median([b for _, b in e])})
    ref = baseline.fit(d.calibration)
    out["rows"].append({"method": f"{baseline.LABEL}, computed here (principal point: "
                                  f"{ref.principal_point_source})",
                        **dict(zip(("rms", "max"), _err(ref.map(d.check.uv), d.check)))})
    t2 = d.printed["reference19"]
    e2 = np.linalg.norm(t2 - d.check.xyz[:, :2], axis=1)
    out["rows"].append({"method": "reference [19] method, the paper's printed Table 2 (not computed)",
                        "rms": float(np.sqrt(np.mean(e2 ** 2))), "max": float(e2.max())})
    for kind, cls in eh.MODELS.items():
        if cls.multi_height:
            continue
        try:
            m = fit_model(d.calibration, kind, "lsq").model
        except eh.EyetohandError as exc:
            out["rows"].append({"method": f"{kind} + lsq", "rms": None, "max": None, "note": str(exc)})
            continue
        out["rows"].append({"method": f"{kind} + lsq", **dict(zip(("rms", "max"), _err(m(d.check.uv), d.check)))})
    return out


def _with_image_size(pairs: eh.PointPairs, cell: Cell) -> eh.PointPairs:
    """The pairs with the camera's image size, when PointPairs can carry it (models that start
    their principal point at the image centre use it)."""
    if hasattr(pairs, "with_image_size"):
        return pairs.with_image_size((cell.camera.width, cell.camera.height))
    return pairs


#: what cells() records per seed: key -> column label in the extended table
METHODS = {"auto": "auto", "oracle": "oracle", "oracle_pose": "oracle, pose only", "form_oracle": "form oracle",
           "reference19": "ref. [19]",
           "homography": "homography",
           "auto_no_outliers": "auto, no outlier rejection", "paper_linear": "paper linear",
           "paper_pso": "paper hybrid PSO"}


def cells(seeds: int, quick: bool, first: int = 0) -> dict:
    out = {}
    for name, make in CELLS.items():
        cell = make()
        size = (cell.camera.width, cell.camera.height)
        rec: dict[str, list] = {k: [] for k in METHODS}
        chosen = []
        sized = False
        for seed in range(first, first + seeds):
            pairs, info = cell.calibration_pairs(seed=seed)
            pairs = _with_image_size(pairs, cell)
            sized = getattr(pairs, "image_size", None) is not None
            chk = cell.check_pairs(200, seed=10_000 + seed)
            cal = eh.calibrate(pairs, model="auto", optimizer="lsq", outliers="auto", seed=seed)
            rec["auto"].append(_cal_err(cal, chk))
            chosen.append(cal.model.kind)
            try:
                cal2 = eh.calibrate(pairs, model="auto", optimizer="lsq", outliers="none", seed=seed)
                rec["auto_no_outliers"].append(_cal_err(cal2, chk))
            except eh.EyetohandError:
                rec["auto_no_outliers"].append((np.nan, np.nan))
            inl = np.setdiff1d(np.arange(len(pairs)), info["outlier_index"])
            orc = Oracle(cell, pairs.subset(inl))
            rec["oracle"].append(_err(orc.map(chk.uv, chk.z), chk))
            rec["oracle_pose"].append(_err(PoseOracle(cell, pairs.subset(inl)).map(chk.uv, chk.z), chk))
            rec["form_oracle"].append(_err(FormOracle(cell, pairs.subset(inl)).map(chk.uv, chk.z), chk))
            ref = baseline.fit(pairs, image_size=size)
            rec["reference19"].append(_err(ref.map(chk.uv, chk.z), chk))
            if pairs.is_coplanar():
                hom = eh.calibrate(pairs, model="homography", optimizer="lsq", outliers="auto", seed=seed)
                rec["homography"].append(_cal_err(hom, chk))
            lin = eh.calibrate(pairs, model="paper", optimizer="none")
            rec["paper_linear"].append(_cal_err(lin, chk))
            if "pso" in eh.OPTIMIZERS and (not quick or seed == 0):
                pso = eh.calibrate(pairs, model="paper", optimizer="pso", seed=seed)
                rec["paper_pso"].append(_cal_err(pso, chk))
        summary = {k: {"rms": _median([a for a, _ in v]), "max": _median([b for _, b in v]),
                       "per_seed_rms": [a for a, _ in v]} for k, v in rec.items() if v}
        summary["chosen"] = chosen
        summary["units"] = cell.units
        summary["n_pairs"] = len(pairs)
        summary["image_size_given_to_auto"] = sized
        summary["ratio_auto_oracle"] = summary["auto"]["rms"] / summary["oracle"]["rms"]
        per_seed = np.array(summary["auto"]["per_seed_rms"]) / np.array(summary["oracle"]["per_seed_rms"])
        summary["ratio_per_seed"] = {"median": float(np.median(per_seed)), "min": float(per_seed.min()),
                                     "max": float(per_seed.max())}
        summary["ratio_reference19_oracle"] = summary["reference19"]["rms"] / summary["oracle"]["rms"]
        summary["ratio_form_oracle"] = summary["form_oracle"]["rms"] / summary["oracle"]["rms"]
        summary["ratio_auto_form"] = summary["auto"]["rms"] / summary["form_oracle"]["rms"]
        summary["what"] = describe_cell(cell)
        out[name] = summary
        print(f"  {name:18s} auto {summary['auto']['rms']:.4g} oracle {summary['oracle']['rms']:.4g} "
              f"ratio {summary['ratio_auto_oracle']:.2f} ref19 {summary['reference19']['rms']:.4g} "
              f"chosen {chosen}", flush=True)
    return out


def describe_cell(cell: Cell) -> str:
    """One line: image, lens, pairs, heights, units (from the cell itself)."""
    cam = cell.camera
    lens = ", ".join(f"{k} {getattr(cam, k):g}" for k in ("k1", "k2", "k3", "p1", "p2") if getattr(cam, k))
    off = (cam.cx - (cam.width - 1) / 2, cam.cy - (cam.height - 1) / 2)
    pp = f"; principal point {off[0]:+g}, {off[1]:+g} px off centre" if any(off) else ""
    grid = f"{cell.grid[0]}x{cell.grid[1]}" if cell.n is None else f"{cell.n} random"
    hs = " and ".join(f"{h:g}" for h in cell.heights)
    return (f"{cam.width}x{cam.height}, f {cam.fx:g} px, tilt {cam.tilt:g} deg, {lens or 'no distortion'}{pp}; "
            f"{grid} pairs at z = {hs} {cell.units}" + (f", {cell.n_outliers} mis-detections" if cell.n_outliers else ""))


def timing(repeats: int) -> dict:
    out = {}
    for name in ("tilt", "wide-angle", "outliers"):
        pairs, _ = CELLS[name]().calibration_pairs(seed=0)
        t_sel, t_cal, t_cal_out = [], [], []
        for _ in range(repeats):
            t = time.perf_counter()
            choose_model(pairs, optimizer="lsq")
            t_sel.append(time.perf_counter() - t)
            t = time.perf_counter()
            eh.calibrate(pairs, model="auto", optimizer="lsq", outliers="none")
            t_cal.append(time.perf_counter() - t)
            t = time.perf_counter()
            eh.calibrate(pairs, model="auto", optimizer="lsq", outliers="auto")
            t_cal_out.append(time.perf_counter() - t)
        out[name] = {"n_pairs": len(pairs), "choose_model_s": _median(t_sel), "calibrate_auto_s": _median(t_cal),
                     "calibrate_auto_outliers_s": _median(t_cal_out), "repeats": repeats}
    return out


def _f(v, digits: int = 4) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}g}"


def cells_table(res: dict) -> str:
    """The main table of (b) in Markdown, with its caption and a one-line summary (what the docs show)."""
    seeds = res["seeds"]
    first = res.get("first_seed", 0)
    cells_ = res["cells"]
    sized = [n for n, c in cells_.items() if c.get("image_size_given_to_auto")]
    L = [f"Median over {seeds} noise replicates (seeds {first}-{first + seeds - 1}) of the rms error on 200 noise-free check "
         "points, x-y 2-norm, in the cell's robot unit (m for `metres`, else mm). auto: "
         "`calibrate(model=\"auto\", optimizer=\"lsq\", outliers=\"auto\")` with the models registered when the "
         f"benchmark ran ({', '.join(eh.MODELS)}), "
         + ("given the image size; " if sized else "the pairs carry no image size; ")
         + "oracle: knows the intrinsics and the lens exactly and which pairs are outliers, fits a projective "
         "map of the undistorted points (a homography; 3x4 at two heights) in robot units; form oracle: knows "
         "which lens terms the camera has but not their values, and the outliers: the maximum-likelihood camera "
         "(`cv2.calibrateCamera` on the reprojection error in pixels: focal length, principal point, those "
         "terms, pose), the price of not knowing the lens; ref. [19]: the "
         "conventional method of the "
         "paper's reference [19] (`eyetohand.analysis.baseline`: OpenCV calibrateCamera on the plane, principal point at "
         "the image centre, then ray-plane intersection); homography: with the same outlier rejection as auto "
         "(`-`: the pairs are at two heights).", "",
         "| cell | pairs | auto chose (times) | auto | oracle | auto / oracle | per seed: median (min-max) "
         "| form oracle / oracle | auto / form oracle | ref. [19] | homography |",
         "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, c in cells_.items():
        ch = {k: c["chosen"].count(k) for k in dict.fromkeys(c["chosen"])}
        chs = ", ".join(f"{k} x{v}" for k, v in ch.items())
        ps = c["ratio_per_seed"]
        L.append(f"| {name} | {c['n_pairs']} | {chs} | {_f(c['auto']['rms'])} | {_f(c['oracle']['rms'])} | "
                 f"**{c['ratio_auto_oracle']:.2f}** | {ps['median']:.2f} ({ps['min']:.2f}-{ps['max']:.2f}) | "
                 f"{c['ratio_form_oracle']:.2f} | {c['ratio_auto_form']:.2f} | "
                 f"{_f(c['reference19']['rms'])} | {_f(c.get('homography', {}).get('rms'))} |")
    ratios = {n: c["ratio_auto_oracle"] for n, c in cells_.items()}
    within = [n for n, r in ratios.items() if r <= 1.25]
    worst = max(ratios, key=ratios.get)
    above = [n for n in ratios if n not in within]
    floor = "; ".join(f"`{n}`: auto {ratios[n]:.2f}, form oracle {cells_[n]['ratio_form_oracle']:.2f} of the oracle, "
                      f"auto {cells_[n]['ratio_auto_form']:.2f} of the form oracle" for n in above)
    L += ["", f"auto / oracle (ratio of the medians) at most 1.25 in {len(within)} of {len(ratios)} cells; worst "
          f"{ratios[worst]:.2f} (`{worst}`)." + (f" Above 1.25: {floor}." if above else "")
          + f" auto / form oracle: {min(c['ratio_auto_form'] for c in cells_.values()):.2f}-"
          f"{max(c['ratio_auto_form'] for c in cells_.values()):.2f}. The reference [19] method is "
          f"{min(c['ratio_reference19_oracle'] for c in cells_.values()):.2f}-"
          f"{max(c['ratio_reference19_oracle'] for c in cells_.values()):.2f} times the oracle."]
    bad = []
    for name, c in cells_.items():
        r = np.array(c["auto"]["per_seed_rms"]) / np.array(c["oracle"]["per_seed_rms"])
        seeds_bad = np.nonzero(r > 2.0)[0]
        if len(seeds_bad):
            k = int(seeds_bad[np.argmax(r[seeds_bad])])
            bad.append(f"`{name}` in {len(seeds_bad)} of {len(r)} seeds (seed{'s' if len(seeds_bad) > 1 else ''} "
                       f"{', '.join(str(first + i) for i in seeds_bad)}; worst seed {first + k}: {r[k]:.1f}x, auto chose "
                       f"{c['chosen'][k]}, rms {_f(c['auto']['per_seed_rms'][k])})")
    L += ["", "Seeds where auto is more than 2x the oracle: " + ("; ".join(bad) if bad else "none") + "."]
    return "\n".join(L)


def pooled_table(res: dict) -> str:
    """The ratios of the medians over this run's seeds and those of the main run
    (``results/accuracy.json``, when it has the same cells), pooled; empty when there is none."""
    path = RESULTS / "accuracy.json"
    try:
        main_cells = json.loads(path.read_text())["cells"]
    except (OSError, ValueError, KeyError):
        return ""
    if set(main_cells) != set(res["cells"]):
        return ""
    L = ["## Pooled with the main run's seeds (results/accuracy.json)", "",
         "| cell | seeds | auto / oracle | form oracle / oracle | auto / form oracle |", "| --- | ---: | ---: | ---: | ---: |"]
    for name, c in res["cells"].items():
        m = main_cells[name]
        med = {k: float(np.median(m[k]["per_seed_rms"] + c[k]["per_seed_rms"])) for k in ("auto", "oracle", "form_oracle")}
        n = len(m["auto"]["per_seed_rms"]) + len(c["auto"]["per_seed_rms"])
        L.append(f"| {name} | {n} | {med['auto'] / med['oracle']:.2f} | {med['form_oracle'] / med['oracle']:.2f} | "
                 f"{med['auto'] / med['form_oracle']:.2f} |")
    return "\n".join(L)


def update_docs(table: str, cmd: str) -> list[str]:
    """Replace the block between :data:`BEGIN` and :data:`END` in each of :data:`DOC_PAGES` by
    ``table``; returns the pages written (a page without the markers is left alone)."""
    done = []
    block = f"{BEGIN}\n\n{table}\n\n(`{cmd}`, eyetohand {eh.__version__})\n\n{END}"
    pat = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    for page in DOC_PAGES:
        path = DOCS / page
        text = path.read_text(encoding="utf-8")
        if not pat.search(text):
            print(f"  {path}: no accuracy-table markers; not updated", flush=True)
            continue
        path.write_text(pat.sub(lambda _: block, text), encoding="utf-8")
        done.append(str(path))
    return done


def write(res: dict, argv: list[str]) -> str:
    cmd = "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks accuracy" + (" -- " + " ".join(argv) if argv else "")
    L = ["# Accuracy of the automatic model choice", "",
         f"Command: `{cmd}`", "",
         f"eyetohand {eh.__version__}, registered models: {', '.join(eh.MODELS)}; optimizers: {', '.join(eh.OPTIMIZERS)}. "
         f"Machine: {platform.machine()}, Python {platform.python_version()}, 1 BLAS thread, shared CPU.", "",
         "## (a) Paper data: fit on Table 1 (16 pairs), error on the 9 check points of Table 2 (mm)", "",
         "| method | check rms | check max |", "| --- | ---: | ---: |"]
    for r in res["paper"]["rows"]:
        L.append(f"| {r['method']} | {_f(r['rms'])} | {_f(r['max'])} |")
    a = res["paper"]["auto"]
    L += ["", f"`auto` chose **{a['model']}** from Table 1 alone (outliers rejected: {a['outliers'] or 'none'}); "
          f"check rms {a['rms']:.4g} mm (target <= 0.020 mm, goal 0.015 mm).", "",
          "Candidates table of that choice (leave-one-out on Table 1):", "", "```",
          Selection.from_dict(a["table"]).format_table(), "```", "",
          f"## (b) Simulated cells: error on 200 noise-free check points, median over {res['seeds']} seeds", "",
          cells_table(res), "",
          "Extended: max errors (median over seeds), the reference [19] method over the oracle, a tighter oracle "
          "that knows the camera matrix and the lens and fits only the 6 parameters of the pose (`PoseOracle`; "
          "the oracle of the main table fits a projective map, 8 or 11 parameters, to the undistorted points), "
          "the automatic choice without outlier rejection, and the paper's method.", "",
          "| cell | auto max | oracle max | ref. [19] max | ref. [19] / oracle | oracle, pose only | "
          "auto / oracle, pose only | auto, no outlier rejection | paper linear rms | paper hybrid PSO rms |",
          "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, c in res["cells"].items():
        pso = c.get("paper_pso", {}).get("rms")
        L.append(f"| {name} | {_f(c['auto']['max'])} | {_f(c['oracle']['max'])} | {_f(c['reference19']['max'])} | "
                 f"{c['ratio_reference19_oracle']:.2f} | {_f(c['oracle_pose']['rms'])} | "
                 f"{c['auto']['rms'] / c['oracle_pose']['rms']:.2f} | {_f(c['auto_no_outliers']['rms'])} | "
                 f"{_f(c['paper_linear']['rms'])} | {_f(pso)} |")
    L += ["", "The cells:", ""]
    for name, c in res["cells"].items():
        L.append(f"- `{name}`: {c['what']}")
    L += ["",
          "## (c) Time of the automatic choice on 25 pairs (median)", "",
          "| cell | choose_model | calibrate(model=\"auto\", optimizer=\"lsq\", outliers=\"none\") | same with outliers=\"auto\" |",
          "| --- | ---: | ---: | ---: |"]
    for name, t in res["timing"].items():
        L.append(f"| {name} | {t['choose_model_s'] * 1e3:.0f} ms | {t['calibrate_auto_s'] * 1e3:.0f} ms | "
                 f"{t['calibrate_auto_outliers_s'] * 1e3:.0f} ms |")
    if res.get("uncertainty"):
        L += ["", "## (d) Predicted error against replicates", "",
              "Each cell's default calibration repeated with new noise (seeds 0 .. R-1), the model `auto` picks "
              "for seed 0 refitted by least squares each time; on 100 fixed check pixels: the actual error of "
              "the fitted map (rms over replicates and points) beside the predicted 1-sigma error "
              "(`eyetohand.fitting.uncertainty`), the per-point ratio actual / predicted, and the noise sigma estimate "
              "beside the effective injected noise per coordinate (robot noise and pixel noise times the "
              "mm/px scale at the image centre, combined).", "",
              "| cell | model | replicates | actual rms | predicted rms | ratio median (min..max) | noise sigma (rms over replicates) | injected, effective |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for name, e in res["uncertainty"].items():
            L.append(f"| {name} | {e['model']} | {e['replicates']} | {_f(e['actual_rms'])} | {_f(e['predicted_rms'])} | "
                     f"{e['ratio_median']:.2f} ({e['ratio_min']:.2f}..{e['ratio_max']:.2f}) | {_f(e['sigma_rms'])} | "
                     f"{_f(e['noise_effective'])} |")
    if res.get("fold_state"):
        fs = res["fold_state"]
        pd = fs["rows"][0]
        L += ["", "## (e) Folds sharing the all-pairs model state, or each fitting its own", "",
              f"Same choice in {fs['same_choice']} of {fs['n']} pair sets (the paper data and 3 seeds of every cell); "
              f"median time of `choose_model` {fs['time_shared'] * 1e3:.0f} ms shared, {fs['time_own'] * 1e3:.0f} ms own. "
              f"Paper data: shared chose {pd['shared'][0]}, own chose {pd['own'][0]}; lens CV rms "
              f"{_f(pd['lens_cv'][0])} mm shared, {_f(pd['lens_cv'][1])} mm own.", "",
              "| pair set | shared: chose, CV rms | own: chose, CV rms |", "| --- | --- | --- |"]
        for x in fs["rows"]:
            L.append(f"| {x['set']} | {x['shared'][0]}, {_f(x['shared'][1])} | {x['own'][0]}, {_f(x['own'][1])} |")
    L.append("")
    return "\n".join(L)


def save(stem: str, md: str, res: dict) -> None:
    """``results/<stem>.md`` and ``<stem>.json``."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.md").write_text(md)
    (RESULTS / f"{stem}.json").write_text(json.dumps(res, indent=2, default=float) + "\n")


def main(argv: list[str]) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ap = argparse.ArgumentParser(prog="bench_accuracy")
    ap.add_argument("--seeds", type=int, default=SEEDS, help="noise replicates per cell (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--replicates", type=int, default=100, help="replicates of the uncertainty check")
    ap.add_argument("--quick", action="store_true", help="fewer PSO runs (the docs are then not updated)")
    ap.add_argument("--no-docs", action="store_true", help="do not write the table into docs/")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="first noise seed of the cells (default 0); another block of seeds checks how much the "
                         "table moves with the noise draw: then only (b) runs, into accuracy-seeds-N.md/.json, "
                         "and docs/ is not updated")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    res = {"seeds": args.seeds, "first_seed": args.first_seed}
    if args.first_seed:
        print(f"(b) cells, seeds {args.first_seed}-{args.first_seed + args.seeds - 1}", flush=True)
        res["cells"] = cells(args.seeds, args.quick, args.first_seed)
        res["seconds"] = time.perf_counter() - t0
        cmd = "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks accuracy -- " + " ".join(argv)
        md = "\n".join(["# Accuracy of the automatic model choice: another block of seeds", "",
                         f"Command: `{cmd}`", "", f"eyetohand {eh.__version__}; section (b) of accuracy.md only.", "",
                         cells_table(res), "", pooled_table(res), ""])
        save(f"accuracy-seeds-{args.first_seed}", md, res)
        print(md)
        print(f"({res['seconds']:.0f} s)")
        return 0
    print("(a) paper data", flush=True)
    res["paper"] = paper_data(args.quick)
    print("(b) cells", flush=True)
    res["cells"] = cells(args.seeds, args.quick)
    print("(c) timing", flush=True)
    res["timing"] = timing(args.repeats)
    print("(d) uncertainty", flush=True)
    res["uncertainty"] = uncertainty_check(args.replicates)
    print("(e) fold state", flush=True)
    res["fold_state"] = fold_state(3)
    res["seconds"] = time.perf_counter() - t0
    md = write(res, argv)
    save("accuracy", md, res)
    print(md)
    if args.no_docs or args.quick or args.seeds < SEEDS:
        print("docs/ not updated (--no-docs, --quick or fewer seeds than a full run)")
    else:
        cmd = "OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks accuracy" + (" -- " + " ".join(argv) if argv else "")
        for page in update_docs(cells_table(res), cmd):
            print(f"wrote the table into {page}")
    print(f"({res['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
