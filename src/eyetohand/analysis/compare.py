"""How far apart the maps of two calibrations are, over the area both were calibrated on
(:func:`compare_maps`): the one map difference of the package.  The registry's activation
preview says with it how much a cell's map changes (:mod:`eyetohand.registry.actions`, ``GET
/api/calibrations/{a}/compare/{b}``), and ``calibrate --update`` how much the refit moved the map
(:func:`eyetohand.analysis.verify.update_calibration`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..calibration.record import Calibration
from ..core.errors import EyetohandError, InputError

#: grid points per side of the compared area
GRID = 41
#: pixels within this distance of a calibrated area count as inside it here (the float32 corners of
#: the common area lie within about 1e-4 px of both hulls)
VERTEX_TOL = 1e-2


def compared_heights(a: Calibration, b: Calibration) -> list[float] | None:
    """The heights at which :func:`compare_maps` maps both: None when both map one working
    height (each at its own, as ``/map`` without z, so that a change of working height is part of
    the difference); else the lowest, middle and highest height both map at (the working height of
    a one-height map when the other's range holds it).  InputError when no height is mapped by both."""
    if not a.model.multi_height and not b.model.multi_height:
        return None
    (alo, ahi), (blo, bhi) = a.model.map_heights(), b.model.map_heights()
    lo, hi = max(alo, blo), min(ahi, bhi)
    if lo <= hi:
        candidates = sorted({lo, 0.5 * (lo + hi), hi})
    else:     # a working height just outside the other's range may still be inside its margin
        candidates = [m.map_heights()[0] for m in (a.model, b.model) if not m.multi_height]
    zs = [z for z in candidates if _maps_at(a, z) and _maps_at(b, z)]
    if not zs:
        raise InputError(f"the calibrations map at no common height ({heights_text(a)} and {heights_text(b)}); "
                         "their maps cannot be compared")
    return zs


def _maps_at(cal: Calibration, z: float) -> bool:
    try:
        cal.model.heights_for(z, 1)
    except EyetohandError:
        return False
    return True


def compare_maps(a: Calibration, b: Calibration, grid: int = GRID) -> dict[str, Any]:
    """``|b.map - a.map|`` (x, y, z) over the area both were calibrated on: the points of a
    ``grid x grid`` pixel grid spanning the bounding box of both calibrations' fitted pairs that lie
    inside both calibrated areas (:meth:`Calibration.inside`), and the fitted pairs' own pixels that
    do (the corners of the area, where two maps differ most), and the corners of the common area;
    at the heights of :func:`compared_heights` (two one-height maps: each at its working height, as
    ``/map`` without z).

    Returns ``{max_difference, at_pixel: [u, v], at_z, rms_difference, units, grid, points, area,
    heights}`` (``points``: how many pixels were compared; ``area``: the bounding box ``[u0, v0, u1,
    v1]`` of them; ``heights``: the heights compared, None for each map's own working height, and
    ``at_z`` the one of the largest difference).
    """
    if a.units != b.units:
        raise InputError(f"the calibrations are in different units ({a.units} and {b.units}); "
                         "they cannot be compared")
    if not 2 <= grid <= 1001:
        raise InputError(f"grid must be 2 to 1001 points per side; got {grid}")
    zs = compared_heights(a, b)
    uv = np.vstack([a.fitted_pairs().uv, b.fitted_pairs().uv])
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    U, V = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    # the corners of the common area: OpenCV's intersection of the two hulls (float32 vertices, so
    # they are tested against the hulls within VERTEX_TOL)
    _, corners = common_area(a, b)
    if len(corners):        # a corner that is a calibration pixel: the pixel itself, exactly
        near = np.min(np.linalg.norm(corners[:, None] - uv[None], axis=2), axis=1) < VERTEX_TOL
        corners = corners[~near]
    pts = np.vstack([np.column_stack([U.ravel(), V.ravel()]), uv, corners])
    pts = pts[a.inside(pts, VERTEX_TOL) & b.inside(pts, VERTEX_TOL)]
    if len(pts) == 0:
        raise InputError("the two calibrations' calibrated areas do not overlap; their maps cannot be compared "
                         "over a common area")
    with np.errstate(all="ignore"):
        if zs is None:
            d = np.linalg.norm(b.map(pts) - a.map(pts), axis=1)
        else:
            d = np.concatenate([np.linalg.norm(b.map(pts, z) - a.map(pts, z), axis=1) for z in zs])
    if not np.isfinite(d).all():
        raise InputError("a calibration is singular somewhere over the compared area; the maps cannot be compared")
    i = int(np.argmax(d))
    k, at = divmod(i, len(pts))
    return {"max_difference": float(d[i]), "at_pixel": [float(pts[at, 0]), float(pts[at, 1])],
            "at_z": None if zs is None else float(zs[k]),
            "rms_difference": float(np.sqrt(np.mean(d ** 2))), "units": a.units, "grid": int(grid),
            "points": int(len(pts)),
            "area": [float(v) for v in (*pts.min(axis=0), *pts.max(axis=0))],
            "heights": None if zs is None else [float(z) for z in zs]}


def common_area(a: Calibration, b: Calibration) -> tuple[float, np.ndarray]:
    """Area (px^2) and corners (M, 2) of the intersection of the two calibrated areas (OpenCV's,
    float32 vertices)."""
    import cv2
    area, inter = cv2.intersectConvexConvex(a.hull().astype(np.float32), b.hull().astype(np.float32))
    corners = np.empty((0, 2)) if inter is None else inter.reshape(-1, 2).astype(float)
    # no intersection: OpenCV answers one point at FLT_MAX
    return float(area), corners[np.all(np.abs(corners) < 1e30, axis=1)]


def hull_area(cal: Calibration) -> float:
    """The area (px^2) of the calibrated area of ``cal``."""
    import cv2
    return float(cv2.contourArea(cal.hull().astype(np.float32)))


def heights_text(cal: Calibration) -> str:
    """The heights ``cal`` maps at, in words."""
    lo, hi = cal.model.map_heights()
    if cal.model.multi_height:
        return f"z = {lo:.6g} to {hi:.6g} {cal.units}"
    return f"the one working height z = {lo:.6g} {cal.units}"


__all__ = ["GRID", "VERTEX_TOL", "common_area", "compare_maps", "compared_heights", "heights_text", "hull_area"]
