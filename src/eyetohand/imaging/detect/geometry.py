"""Ellipses and outlines: the one representation of an ellipse the detector uses, distances and
angles about it, its robust fit to an outline, and the shape measures of a thresholded spot.

The circle may be seen at an angle, so every test is about an ellipse (a circle is one).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

def shape_measures(mask: np.ndarray) -> dict[str, Any] | None:
    """Area, circularity, convexity, axis ratio, centroid and outline of the largest contour in
    ``mask`` (``points``: its boundary pixel centres, ``(N, 2)``)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    area = float(cv2.contourArea(c))
    if area < 3:
        return None
    per = float(cv2.arcLength(c, True))
    hull = float(cv2.contourArea(cv2.convexHull(c)))
    m = cv2.moments(mask, binaryImage=True)
    mu20, mu02, mu11 = m["mu20"], m["mu02"], m["mu11"]
    common = math.sqrt(max((mu20 - mu02) ** 2 + 4 * mu11 ** 2, 0.0))
    l1, l2 = (mu20 + mu02 + common) / 2, (mu20 + mu02 - common) / 2
    ratio = math.sqrt(l2 / l1) if l1 > 0 else 0.0
    # the outer pixel contour runs through boundary pixel centres: add half a pixel
    r_eq = math.sqrt(area / math.pi) + 0.5
    area_c = math.pi * r_eq ** 2
    per_c = per + math.pi
    circularity = min(4 * math.pi * area_c / per_c ** 2, 1.0)
    return {"area": float(m["m00"]), "circularity": circularity,
            # against the ellipse of the same axis ratio (1 for a whole ellipse, as for a disc)
            "elliptic_circularity": min(circularity / ellipse_circularity(ratio), 1.0) if ratio > 0 else 0.0,
            "convexity": area / hull if hull > 0 else 0.0, "axis_ratio": ratio,
            "u": m["m10"] / m["m00"], "v": m["m01"] / m["m00"], "radius": math.sqrt(m["m00"] / math.pi),
            "points": c[:, 0, :].astype(float)}


def ellipse_circularity(ratio: float) -> float:
    """``4 pi A / P^2`` of an ellipse of axis ratio ``ratio`` (Ramanujan's perimeter)."""
    a, b = 1.0, ratio
    per = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    return 4 * math.pi * (math.pi * a * b) / per ** 2


# An ellipse is kept as ``(u, v, R, e1, e2)``: the points ``q = (x - u, y - v)`` with
# ``q^T M q <= 1``, ``M = [[1 + e1, e2], [e2, 1 - e1]] / R^2``.  A circle is ``e1 = e2 = 0``
# (no angle to lose there); the semi-axes are ``R / sqrt(1 -+ |e|)``.

def ellipse_matrix(R: float, e1: float, e2: float) -> np.ndarray:
    """The matrix ``M`` of the ellipse ``(R, e1, e2)``."""
    return np.array([[1 + e1, e2], [e2, 1 - e1]]) / (R * R)


def ellipse_params(M: np.ndarray) -> tuple[float, float, float]:
    """``(R, e1, e2)`` of the ellipse matrix ``M``."""
    R2 = 2.0 / (M[0, 0] + M[1, 1])
    return math.sqrt(R2), 0.5 * (M[0, 0] - M[1, 1]) * R2, M[0, 1] * R2


def ellipse_shape(R: float, e1: float, e2: float) -> tuple[float, float, float]:
    """Equal-area radius, axis ratio (minor over major) and the major axis' direction (degrees
    0-180 from ``+u`` towards ``+v``) of the ellipse ``(R, e1, e2)``."""
    e = min(math.hypot(e1, e2), 1 - 1e-12)
    r_eq = R * (1 - e * e) ** -0.25
    # the major axis is the eigenvector of M's smaller eigenvalue (1 - e) / R^2
    angle = math.degrees(0.5 * math.atan2(-e2, -e1)) % 180.0 if e > 0 else 0.0
    return r_eq, math.sqrt((1 - e) / (1 + e)), angle


def rotated_rect_ellipse(box: tuple, grow: float = 0.0) -> tuple[float, float, np.ndarray]:
    """Centre and matrix ``M`` of an OpenCV ellipse ``((cx, cy), (w, h), angle)`` (``w`` along
    ``angle``), its semi-axes grown by ``grow`` px."""
    (cx, cy), (w, h), ang = box
    a, b = w / 2 + grow, h / 2 + grow
    t = math.radians(ang)
    Rm = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    return cx, cy, Rm @ np.diag([1 / (a * a), 1 / (b * b)]) @ Rm.T


def distance(ex: np.ndarray, ey: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Signed distance (px, outside positive) of the points ``(ex, ey)`` from the centre to the
    ellipse ``q^T M q = 1``, to first order: ``(rho - 1) rho / |M q|`` with ``rho^2 = q^T M q``
    (exactly ``r - R`` for a circle; point-symmetric, so it biases no centre)."""
    wx, wy = M[0, 0] * ex + M[0, 1] * ey, M[0, 1] * ex + M[1, 1] * ey
    rho = np.sqrt(np.maximum(ex * wx + ey * wy, 1e-18))
    return (rho - 1.0) * rho / np.maximum(np.hypot(wx, wy), 1e-12)


def angle_on(ex: np.ndarray, ey: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Angle (-pi..pi) of the points around the ellipse ``M``, measured on the unit circle it is
    an affine image of (equal angles: equal fractions of the ellipse's area)."""
    lam, vec = np.linalg.eigh(M)
    a = (vec[0, 0] * ex + vec[1, 0] * ey) * math.sqrt(lam[0])
    b = (vec[0, 1] * ex + vec[1, 1] * ey) * math.sqrt(lam[1])
    return np.arctan2(b, a)


def robust_ellipse(points: np.ndarray, tol: float) -> tuple | None:
    """Ellipse through the outline ``points`` (boundary pixel centres), fitted robustly: a
    direct least-squares fit (``cv2.fitEllipseDirect``), then refitted on the points within
    ``max(tol, 3 robust sigmas)`` of it, four times.  A whole ellipse's outline lies on it all
    round; an occluder's part of the outline (a chord, a bite, a blob beside it) is left out of
    the fit and lies off it.  The ellipse as OpenCV gives it, ``((u, v), (w, h), angle)``, or
    None (too few points, degenerate fit)."""
    keep = np.ones(len(points), bool)
    fit = None
    for _ in range(5):
        if keep.sum() < 6:
            return fit
        box = cv2.fitEllipseDirect(points[keep].astype(np.float32))
        if not (np.isfinite(box[0]).all() and np.isfinite(box[1]).all() and min(box[1]) > 0):
            return fit
        fit = box
        u, v, M = rotated_rect_ellipse(box)
        d = np.abs(distance(points[:, 0] - u, points[:, 1] - v, M))
        sig = 1.4826 * float(np.median(d[keep]))
        new = d <= max(tol, 3 * sig)
        if (new == keep).all():
            break
        keep = new
    return fit

