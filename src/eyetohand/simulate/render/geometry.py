"""The geometry of the target's image: the circle's image (an ellipse, exactly under perspective),
the supersampled coverage of a disc or an ellipse, and the areas an occluder covers."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...core.errors import InputError
from .scene import Scene, circle_only

def rect_sd(u: np.ndarray, v: np.ndarray, c: tuple[float, float], angle: float, length: float,
            width: float) -> np.ndarray:
    """Signed distance (px, negative inside) of the points ``(u, v)`` to the rectangle of centre
    ``c``, long axis at ``angle`` degrees, ``length`` by ``width``."""
    a = np.deg2rad(angle)
    du, dv = u - c[0], v - c[1]
    qx = np.abs(du * np.cos(a) + dv * np.sin(a)) - length / 2
    qy = np.abs(-du * np.sin(a) + dv * np.cos(a)) - width / 2
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    return outside + np.minimum(np.maximum(qx, qy), 0)


def disc_coverage(shape: tuple[int, int], center: tuple[float, float], radius: float,
                  supersample: int = 8) -> np.ndarray:
    """Fraction of every pixel covered by a disc, by symmetric supersampling.

    Parameters
    ----------
    shape : (int, int)
        ``(height, width)``.
    center : (float, float)
        Disc centre ``(u, v)`` in the pixel-centre convention.
    radius : float
    supersample : int
        ``n``: each pixel is sampled on an ``n x n`` grid at offsets
        ``(k + 0.5) / n - 0.5``, symmetric about the pixel centre.

    Returns
    -------
    (H, W) ndarray of float32 in [0, 1]
    """
    h, w = shape
    out = np.zeros((h, w), np.float32)
    cu, cv_ = center
    r = float(radius)
    c0, c1 = max(int(np.floor(cu - r - 1)), 0), min(int(np.ceil(cu + r + 1)) + 1, w)
    r0, r1 = max(int(np.floor(cv_ - r - 1)), 0), min(int(np.ceil(cv_ + r + 1)) + 1, h)
    if c0 >= c1 or r0 >= r1:
        return out
    n = int(supersample)
    off = (np.arange(n) + 0.5) / n - 0.5
    du = (np.arange(c0, c1)[:, None] + off[None, :]).ravel() - cu      # (cols*n,)
    dv = (np.arange(r0, r1)[:, None] + off[None, :]).ravel() - cv_     # (rows*n,)
    inside = (dv[:, None] ** 2 + du[None, :] ** 2) <= r * r
    cov = inside.reshape(r1 - r0, n, c1 - c0, n).mean(axis=(1, 3))
    out[r0:r1, c0:c1] = cov
    return out


def plane_to_image(scene: Scene, center: tuple[float, float] | None = None) -> np.ndarray:
    """(3, 3) homography from the circle's plane (origin at the circle's centre, unit: the
    scene's ``radius`` unit) to the image, for the circle at ``center`` (default: the scene's).

    Distant view (``focal`` None): the affine map taking the circle to the ellipse with
    semi-axis ``radius`` along ``ellipse_angle`` and ``radius * axis_ratio`` across.
    Perspective: ``K [e1 e2 P0]``, the plane through ``P0 = (u - cx, v - cy, f)`` tilted by
    ``acos(axis_ratio)`` about the image direction ``ellipse_angle``.
    """
    cu, cv_ = map(float, scene.center if center is None else center)
    phi = np.deg2rad(scene.ellipse_angle)
    a = np.array([np.cos(phi), np.sin(phi)])
    b = np.array([-np.sin(phi), np.cos(phi)])
    q = float(scene.axis_ratio)
    if scene.focal is None:
        return np.array([[a[0], q * b[0], cu], [a[1], q * b[1], cv_], [0.0, 0.0, 1.0]])
    h, w = scene.shape
    f = float(scene.focal)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    sin_t = np.sqrt(max(1.0 - q * q, 0.0))
    e1, e2 = np.array([a[0], a[1], 0.0]), np.array([q * b[0], q * b[1], sin_t])
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return K @ np.column_stack([e1, e2, [cu - cx, cv_ - cy, f]])


def target_ellipse(scene: Scene, center: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The image of the scene's circle (at ``center``, default the scene's): ``(c, M)``, the
    ellipse ``(p - c)^T M (p - c) <= 1`` in pixels.  ``c`` is the exact centre of the image
    ellipse: ``center`` itself in a distant view, not under perspective (the image conic
    ``H^-T diag(1, 1, -r^2) H^-1``'s centre)."""
    cu, cv_ = map(float, scene.center if center is None else center)
    r = float(scene.radius)
    H = plane_to_image(scene, (cu, cv_))
    if scene.focal is None:
        L = H[:2, :2] * r                       # unit circle -> ellipse about (u, v)
        Li = np.linalg.inv(L)
        return np.array([cu, cv_]), Li.T @ Li
    return image_ellipse(H, r)


def image_ellipse(H: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The image ``(c, M)`` (the ellipse ``(p - c)^T M (p - c) <= 1``) of the circle of
    ``radius`` about the origin of a plane that the (3, 3) homography ``H`` maps to the image:
    the conic ``H^-T diag(1, 1, -r^2) H^-1``.  Its centre ``c`` is not the image of the circle's
    centre ``H (0, 0, 1)`` unless the plane is seen face on (or ``H`` is affine)."""
    r = float(radius)
    Hi = np.linalg.inv(H)
    Q = Hi.T @ np.diag([1.0, 1.0, -r * r]) @ Hi
    A, bq = Q[:2, :2], Q[:2, 2]
    c = -np.linalg.solve(A, bq)
    k = float(Q[2, 2] + bq @ c)
    M = A / -k
    if not (np.linalg.eigvalsh(M) > 0).all():
        raise InputError("the tilted circle reaches the camera's horizon: its image is no ellipse")
    return c, M


def ellipse_axes(M: np.ndarray) -> tuple[float, float, float]:
    """Semi-axes ``(major, minor)`` (px) and the major axis' direction (degrees, 0-180, from
    ``+u`` towards ``+v``) of the ellipse ``q^T M q <= 1``."""
    lam, vec = np.linalg.eigh(M)
    major, minor = 1.0 / np.sqrt(lam[0]), 1.0 / np.sqrt(lam[1])
    return float(major), float(minor), float(np.rad2deg(np.arctan2(vec[1, 0], vec[0, 0])) % 180.0)


def support(M: np.ndarray, n: np.ndarray) -> float:
    """How far the ellipse ``q^T M q <= 1`` reaches from its centre along the unit vector ``n``."""
    return float(np.sqrt(n @ np.linalg.solve(M, n)))


def _grid(c: np.ndarray, half: tuple[float, float], supersample: int, shape: tuple[int, int] | None = None
          ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray]:
    """The box of pixels within ``half`` (u, v) of ``c`` (+1 px; cut to the image ``shape`` if
    given), and its symmetric sub-sample offsets from ``c``: ``(c0, c1, r0, r1), du (cols * n,),
    dv (rows * n,)``."""
    c0, c1 = int(np.floor(c[0] - half[0] - 1)), int(np.ceil(c[0] + half[0] + 1)) + 1
    r0, r1 = int(np.floor(c[1] - half[1] - 1)), int(np.ceil(c[1] + half[1] + 1)) + 1
    if shape is not None:
        c0, c1, r0, r1 = max(c0, 0), min(c1, shape[1]), max(r0, 0), min(r1, shape[0])
    n = int(supersample)
    off = (np.arange(n) + 0.5) / n - 0.5
    du = (np.arange(c0, max(c1, c0))[:, None] + off[None, :]).ravel() - c[0]
    dv = (np.arange(r0, max(r1, r0))[:, None] + off[None, :]).ravel() - c[1]
    return (c0, c1, r0, r1), du, dv


def ellipse_coverage(shape: tuple[int, int], c: np.ndarray, M: np.ndarray, supersample: int = 8) -> np.ndarray:
    """Fraction of every pixel covered by the ellipse ``(p - c)^T M (p - c) <= 1``, by the
    symmetric supersampling of :func:`disc_coverage`: a sampling of a function point-symmetric
    about exactly ``c``.  Returns (H, W) float32 in [0, 1]."""
    out = np.zeros(shape, np.float32)
    Mi = np.linalg.inv(M)
    (c0, c1, r0, r1), du, dv = _grid(np.asarray(c, float), (np.sqrt(Mi[0, 0]), np.sqrt(Mi[1, 1])), supersample,
                                     shape)
    if c0 >= c1 or r0 >= r1:
        return out
    n = int(supersample)
    inside = (M[0, 0] * du[None, :] ** 2 + 2 * M[0, 1] * du[None, :] * dv[:, None]
              + M[1, 1] * dv[:, None] ** 2) <= 1.0
    out[r0:r1, c0:c1] = inside.reshape(r1 - r0, n, c1 - c0, n).mean(axis=(1, 3))
    return out


def occluder_inside(oc: dict[str, Any], u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Whether the points ``(u, v)`` lie under the occluder (exact geometry, no ramp)."""
    if oc.get("kind", "disc") == "bar":
        return rect_sd(u, v, oc["center"], float(oc["angle"]), float(oc["length"]), float(oc["width"])) <= 0
    return np.hypot(u - oc["center"][0], v - oc["center"][1]) <= float(oc["radius"])


def covered_area(scene: Scene, supersample: int = 8) -> float:
    """Fraction of the image of the scene's circle (disc or ellipse) under its occluder: the
    exact lens area (:func:`covered_fraction`) for a disc over a circle, else counted on
    ``supersample`` x ``supersample`` sub-samples per pixel."""
    oc = scene.occluder
    if not oc or scene.center is None:
        return 0.0
    if circle_only(scene) and oc.get("kind", "disc") == "disc":
        d = float(np.hypot(oc["center"][0] - scene.center[0], oc["center"][1] - scene.center[1]))
        return covered_fraction(float(scene.radius), d, float(oc["radius"]))
    c, M = target_ellipse(scene)
    Mi = np.linalg.inv(M)
    _, du, dv = _grid(c, (np.sqrt(Mi[0, 0]), np.sqrt(Mi[1, 1])), supersample)   # not cut to the image
    inside = (M[0, 0] * du[None, :] ** 2 + 2 * M[0, 1] * du[None, :] * dv[:, None]
              + M[1, 1] * dv[:, None] ** 2) <= 1.0
    uu, vv = np.broadcast_to(du[None, :] + c[0], inside.shape), np.broadcast_to(dv[:, None] + c[1], inside.shape)
    under = occluder_inside(oc, uu[inside], vv[inside])
    return float(under.mean()) if under.size else 0.0



def covered_fraction(r: float, d: float, r_occ: float) -> float:
    """Fraction of a disc of radius ``r`` covered by a disc of radius ``r_occ`` whose centre
    is ``d`` away (the area of the two discs' lens over the first disc's area)."""
    if d >= r + r_occ:
        return 0.0
    if d <= abs(r_occ - r):
        return min(r, r_occ) ** 2 / r ** 2
    c1 = np.clip((d * d + r * r - r_occ * r_occ) / (2 * d * r), -1.0, 1.0)
    c2 = np.clip((d * d + r_occ * r_occ - r * r) / (2 * d * r_occ), -1.0, 1.0)
    k = max((-d + r + r_occ) * (d + r - r_occ) * (d - r + r_occ) * (d + r + r_occ), 0.0)
    lens = r * r * np.arccos(c1) + r_occ * r_occ * np.arccos(c2) - 0.5 * np.sqrt(k)
    return float(lens / (np.pi * r * r))


def segment_fraction(t: float) -> float:
    """Fraction of a unit disc beyond a chord at signed distance ``t`` (-1..1) from its centre."""
    t = float(np.clip(t, -1.0, 1.0))
    return float((np.arccos(t) - t * np.sqrt(1.0 - t * t)) / np.pi)

