"""What every calibration stores about its fit besides the model: the calibrated area, the
conditioning warnings, the noise and uncertainty (:func:`describe_fit`, the last step of
:func:`eyetohand.calibrate`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data.pairs import PointPairs, collinearity
from ..models.base import Model
from .uncertainty import describe as describe_uncertainty

#: a linear solve losing more than this many digits gets a warning
COND_WARN = 1e6
#: spread across / spread along the main axis below this (but not degenerate) gets a warning
COLLINEAR_WARN = 0.05


def calibrated_hull(uv: np.ndarray) -> np.ndarray:
    """Convex hull (M, 2) of calibration pixels ``uv`` (N, 2), counter-clockwise in (u, v).

    ``cv2.convexHull`` gives the vertex indices (it works in float32); the
    vertices are the original float64 pixels.
    """
    import cv2
    uv = np.asarray(uv, dtype=float)
    idx = cv2.convexHull(uv.astype(np.float32), clockwise=False, returnPoints=False).ravel()
    hull = uv[idx]
    if len(hull) >= 3:
        a = hull - hull.mean(axis=0)
        area2 = np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1])
        if area2 < 0:
            hull = hull[::-1]
    return hull


def inside_hull(hull: np.ndarray, uv: Any, tol_px: float = 1e-6) -> np.ndarray:
    """(N,) bool: pixels ``uv`` (N, 2) inside or on the convex polygon ``hull`` (M, 2, counter-clockwise).

    A point is inside when it is on the inner side of every edge, within
    ``tol_px`` pixels (so the calibration pixels themselves are inside).
    """
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    hull = np.asarray(hull, dtype=float)
    if len(hull) < 3:
        return np.zeros(len(uv), bool)
    a = hull
    e = np.roll(hull, -1, axis=0) - a                                  # (M, 2) edges
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-300)
    out = np.ones(len(uv), bool)
    for s in range(0, len(uv), 1 << 16):                               # bounded (chunk, M) temporaries
        p = uv[s:s + (1 << 16)]
        cross = (e[:, 0] * (p[:, 1, None] - a[:, 1]) - e[:, 1] * (p[:, 0, None] - a[:, 0])) / length
        out[s:s + len(p)] = np.all(cross >= -tol_px, axis=1)
    return out


def conditioning_warnings(model: Model, pairs: PointPairs) -> list[str]:
    """Warnings about a fit that is determined but poorly: nearly collinear
    pixels or robot points, a badly conditioned linear solve."""
    out = []
    for name, pts in (("pixels", pairs.uv), ("robot points", pairs.xyz[:, :2])):
        c = collinearity(pts)
        if c < COLLINEAR_WARN:
            out.append(f"the calibration {name} are nearly on one line (spread across it {c:.2g} of the "
                       "spread along it): the mapping across that line is poorly determined; add pairs "
                       "away from the line")
    cond = model.state.get("condition_number")
    if cond is not None and (not np.isfinite(cond) or cond > COND_WARN):
        out.append(f"the linear solve of model {model.kind!r} is badly conditioned (condition number "
                   f"{cond:.3g} after normalisation): the parameters are poorly determined by these pairs")
    return out


def describe_fit(pairs: PointPairs, model: Model, selection: Any = None) -> dict[str, Any]:
    """Diagnostics stored with every calibration of ``model`` fitted to ``pairs``: conditioning,
    calibrated area, noise and uncertainty (JSON-serialisable); the cross-validation estimate from
    the model choice's ``selection`` when it made one."""
    out: dict[str, Any] = describe_uncertainty(model, pairs, selection=selection)  # noise_sigma, dof, cv
    cond = model.state.get("condition_number")
    if cond is not None:          # null when not finite (a singular solve): JSON has no infinity
        out["condition_number"] = float(cond) if np.isfinite(cond) else None
    out["hull"] = calibrated_hull(pairs.uv).tolist()
    out.setdefault("warnings", []).extend(conditioning_warnings(model, pairs))
    return out
