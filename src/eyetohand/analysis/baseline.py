"""The conventional method the paper compares against (its reference [19], Table 2).

Reference [19] (H. Yin, *Mobile robot vision location research based on improved camera
calibration*, 2012) locates points the conventional way: calibrate the camera (intrinsics, lens
distortion and the pose of the working plane), then, for a pixel, undistort it, cast the ray
through it and intersect the ray with the working plane.  The paper prints that method's
predictions of its 9 check points (Table 2) but not how it was run; this module runs the method
itself, with OpenCV, on the same pairs as every other model:

1. **Camera calibration** with ``cv2.calibrateCamera`` on one planar view: the object points are
   the pairs' robot ``(x, y)`` at the working height (``z = 0`` in the object frame), the image
   points their pixels.  The robot points are centred and scaled to unit rms radius first (so that
   the robot unit, mm or m, does not change the answer), and the scale is undone afterwards.
2. **Mapping**: ``cv2.undistortPoints`` (iterated to convergence, not its default 5 fixed
   iterations, which leave over a pixel of error in the corners of a strong wide-angle lens)
   gives the ideal normalised image point; its ray from the camera centre, in the object frame,
   meets the plane of the requested height.

What one planar view can determine
----------------------------------
A single view of a plane gives two constraints on the intrinsics (Zhang 2000): not enough for the
focal lengths and the principal point together.  So the principal point is **fixed**: at the image
centre ``((W - 1) / 2, (H - 1) / 2)`` when the image size is known (the usual assumption of a
conventional calibration), else at the centre of the calibration pixels' bounding box (the only
estimate the pairs give without the image).  The aspect ratio is fixed at 1 (square pixels) and
the tangential terms at zero (with the principal point fixed they would only trade against it).
Radial terms ``k1, k2`` are fitted and ``k3`` is fixed at 0, as OpenCV recommends for lenses that
are not fisheye; ``radial=1`` or ``radial=3`` and ``tangential=True`` change that.  The unknowns
are then the focal length, the radial terms and the plane's pose: 9 with the defaults, so at least
5 pairs.

The focal length's start is Zhang's closed form from the homography of the plane with the
principal point known (``cv2.findHomography``); when the view is so close to fronto-parallel that
the closed form has no positive solution (focal length and distance then trade against each other
and the mapping onto the plane hardly depends on them), the start is the larger of the image's (or
the pixels' bounding box's) sides.  ``cv2.calibrateCamera`` then refines every unknown by
minimising the reprojection error in pixels.

Pairs at several heights are a non-planar rig (object points ``(x, y, z)``): the start is then the
3x4 projection fitted by DLT, decomposed (``cv2.decomposeProjectionMatrix``), with the same fixed
principal point; the ray meets the plane robot-``z`` = ``z`` of each point.

What this method does not do
----------------------------
It has no outlier handling (``cv2.calibrateCamera`` is plain least squares in pixels) and
minimises the error in the image, not in robot units; it is a baseline, not one of the package's
models (:data:`eyetohand.models.MODELS`), and is not a candidate of the automatic model choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ..core.errors import DegenerateError, InputError, MappingError
from ..core.numerics import dlt_solve, dlt_system, hartley
from ..data.pairs import PointPairs, check_geometry, image_norm
from ..fitting.checks import check_pairs
from ..models.base import checked_points

#: what this module's method is called in tables
LABEL = "reference [19] method (OpenCV calibrateCamera + plane intersection)"
#: ``cv2.undistortPoints`` iterations and tolerance: converged to 1e-12 px on a strong wide-angle
#: lens (k1 = -0.3, k2 = 0.1, k3 = -0.01 at the corners of a 1920 x 1080 view); the default 5
#: fixed iterations leave 1.2 px there
UNDISTORT_ITER = 100
UNDISTORT_EPS = 1e-12
#: ``cv2.calibrateCamera``'s Levenberg-Marquardt: at most this many iterations, stop when the
#: parameters change by less than the epsilon (relative)
CALIB_ITER = 200
CALIB_EPS = 1e-15


def _cv2():
    import cv2
    return cv2


@dataclass
class ConventionalCalibration:
    """A camera calibrated on the working plane, mapping pixels by ray-plane intersection.

    Made by :func:`fit`.  Frames: pixels as in ``docs/conventions.md`` (the same as OpenCV's,
    ``(0, 0)`` at the centre of the top-left pixel); the object frame is the robot frame,
    centred at ``centre`` and scaled by ``scale`` (object = (robot - centre) * scale).

    Attributes
    ----------
    K : (3, 3) ndarray
        Camera matrix (pixels).
    dist : (5,) ndarray
        OpenCV distortion ``k1, k2, p1, p2, k3``.
    rvec, tvec : (3,) ndarray
        Pose of the object frame in the camera frame (``tvec`` in object units).
    centre : (3,) ndarray
        Robot point at the object frame's origin (robot units).
    scale : float
        Object units per robot unit.
    image_size : (W, H) tuple of int or None
        The image size given to :func:`fit`, if any.
    principal_point_source : str
        ``"image centre"`` or ``"bounding box of the calibration pixels"``.
    reprojection_rms : float
        rms reprojection error of the calibration pairs, px (``cv2.calibrateCamera``'s).
    heights : (H,) ndarray
        Working heights of the calibration pairs (robot units).
    z_tol : float
        Heights closer than this are one height.
    units : str
        Robot unit.
    flags : list of str
        The ``cv2.CALIB_*`` flags used.
    """

    K: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    centre: np.ndarray
    scale: float
    image_size: tuple[int, int] | None
    principal_point_source: str
    reprojection_rms: float
    heights: np.ndarray
    z_tol: float
    units: str
    flags: list[str] = field(default_factory=list)

    @property
    def multi_height(self) -> bool:
        return len(self.heights) > 1

    @property
    def n_params(self) -> int:
        """Unknowns fitted: focal length, free distortion terms and the 6 of the pose."""
        free = sum(1 for name in ("CALIB_FIX_K1", "CALIB_FIX_K2", "CALIB_FIX_K3") if name not in self.flags)
        return 1 + free + (0 if "CALIB_ZERO_TANGENT_DIST" in self.flags else 2) + 6

    def _heights_for(self, z: Any, n: int) -> np.ndarray:
        if z is None:
            if self.multi_height:
                raise MappingError("this calibration was made at several heights; give the height z of each point")
            return np.full(n, float(self.heights[0]))
        zz = np.broadcast_to(np.asarray(z, dtype=float), (n,)).copy()
        if not np.isfinite(zz).all():
            raise InputError(f"`z` entry {int(np.argmin(np.isfinite(zz)))} is not finite")
        lo, hi = float(self.heights[0]) - self.z_tol, float(self.heights[-1]) + self.z_tol
        bad = (zz < lo) | (zz > hi)
        if bad.any():
            i = int(np.argmax(bad))
            where = (f"the working height z = {self.heights[0]:g} only" if not self.multi_height
                     else f"the calibrated heights [{self.heights[0]:g}, {self.heights[-1]:g}]")
            raise MappingError(f"point {i} asks for z = {zz[i]:g}; this calibration holds for {where}")
        return zz

    def map(self, uv: Any, z: Any = None) -> np.ndarray:
        """Robot points (N, 3) seen at pixels ``uv`` (N, 2) on the plane(s) robot-z = ``z``.

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Pixels; every entry must be finite.
        z : float or (N,) array_like, optional
            Height of each point (default: the working height of a single-height calibration).

        Returns
        -------
        (N, 3) or (3,) ndarray
        """
        cv2 = _cv2()
        uv, single = checked_points(uv, "uv", 2)
        zz = self._heights_for(z, len(uv))
        if len(uv) == 0:
            return np.zeros((0, 3))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_ITER, UNDISTORT_EPS)
        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist, None, None, None, crit).reshape(-1, 2)
        R, _ = cv2.Rodrigues(self.rvec)
        c_obj = -R.T @ self.tvec                                  # camera centre, object frame
        ray = np.column_stack([xn, np.ones(len(xn))]) @ R          # rows: R^T (x, y, 1)
        z_obj = (zz - self.centre[2]) * self.scale
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z_obj - c_obj[2]) / ray[:, 2]
        xyz = (c_obj + t[:, None] * ray) / self.scale + self.centre
        xyz[:, 2] = zz
        return xyz[0] if single else xyz

    def residuals(self, pairs: PointPairs) -> np.ndarray:
        """Mapped minus actual robot position of every pair, (N, 3), robot units."""
        return self.map(pairs.uv, pairs.z) - pairs.xyz

    def to_dict(self) -> dict[str, Any]:
        """JSON-able record: camera matrix, distortion, pose, the fixed choices and the fit's rms."""
        return {"method": LABEL, "K": self.K.tolist(), "dist": self.dist.tolist(), "rvec": self.rvec.tolist(),
                "tvec_object_units": self.tvec.tolist(), "centre": self.centre.tolist(), "scale": self.scale,
                "image_size": list(self.image_size) if self.image_size else None,
                "principal_point_source": self.principal_point_source,
                "reprojection_rms_px": self.reprojection_rms, "heights": self.heights.tolist(),
                "units": self.units, "flags": list(self.flags), "n_params": self.n_params}


def _check_image_size(image_size: Any, uv: np.ndarray, pairs: PointPairs) -> tuple[int, int]:
    try:
        w, h = image_size
    except (TypeError, ValueError):
        raise InputError(f"`image_size` must be (width, height) in pixels; got {image_size!r}") from None
    for name, v in (("width", w), ("height", h)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
            raise InputError(f"`image_size` {name} must be an integer of at least 2 pixels; got {v!r}")
    w, h = int(w), int(h)
    outside = (uv[:, 0] < -0.5) | (uv[:, 0] > w - 0.5) | (uv[:, 1] < -0.5) | (uv[:, 1] > h - 0.5)
    if outside.any():
        i = int(np.argmax(outside))
        raise InputError(f"{pairs.where(i)}: pixel ({uv[i, 0]:g}, {uv[i, 1]:g}) is outside the image "
                         f"of {w} x {h} px given as `image_size`")
    return w, h


def _height_tol(pairs: PointPairs) -> float:
    # the tolerance of PointPairs.heights: 1e-3 of the robot's x-y span
    span = float(np.ptp(pairs.xyz[:, :2], axis=0).max())
    return max(1e-3 * span, 1e-6 * max(span, 1.0))


def _focal_from_homography(H: np.ndarray) -> float | None:
    """Zhang's closed form for one focal length (square pixels, principal point at the origin of
    the pixel coordinates of ``H``); None when the view gives no positive solution."""
    h1, h2 = H[:, 0], H[:, 1]
    # omega = diag(a, a, 1), a = 1 / f^2:  h1' w h2 = 0,  h1' w h1 - h2' w h2 = 0
    c = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    d = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    cc = float(c @ c)
    if cc == 0.0:
        return None
    a = -float(c @ d) / cc
    return 1.0 / math.sqrt(a) if a > 0 and math.isfinite(a) else None


def _focal_from_projection(obj: np.ndarray, img: np.ndarray, pp: np.ndarray) -> float | None:
    """Focal length from the 3x4 projection of a non-planar rig fitted by DLT (Hartley
    normalised), decomposed by OpenCV; None when it is not usable."""
    cv2 = _cv2()
    so, *co = hartley(obj)
    si, *ci = hartley(img)
    G = dlt_system((obj - co) * so, (img - ci) * si)
    p, ok, _ = dlt_solve(G)
    if not bool(ok) or not np.isfinite(p).all():
        return None
    Pn = p.reshape(3, 4)
    Ti = np.array([[si, 0, -si * ci[0]], [0, si, -si * ci[1]], [0, 0, 1.0]])
    To = np.diag([so, so, so, 1.0])
    To[:3, 3] = -so * np.asarray(co)
    P = np.linalg.solve(Ti, Pn @ To)
    K = cv2.decomposeProjectionMatrix(P)[0]
    K = K / K[2, 2]
    f = float(np.sqrt(abs(K[0, 0] * K[1, 1])))
    return f if math.isfinite(f) and f > 0 else None


class _ImageFrame(NamedTuple):
    """Where the fixed principal point sits and the pixels as OpenCV is given them."""

    img: np.ndarray              # the calibration pixels, shifted by ``offset``
    pp: np.ndarray               # the principal point in ``img``'s coordinates
    offset: np.ndarray           # added to the pixels (undone on the camera matrix afterwards)
    size: tuple[int, int]        # the image size given to OpenCV
    source: str                  # how the principal point was chosen


class _ObjectFrame(NamedTuple):
    """The robot points centred and scaled to unit rms radius (object = (robot - centre) * scale)."""

    obj: np.ndarray
    centre: np.ndarray
    scale: float


def fit(pairs: PointPairs, image_size: tuple[int, int] | None = None, *, radial: int = 2,
        tangential: bool = False) -> ConventionalCalibration:
    """Calibrate the camera on the working plane and map by ray-plane intersection (ref. [19]).

    Parameters
    ----------
    pairs : PointPairs
        Calibration pairs: at one working height (a planar view), or at several.
    image_size : (width, height), optional
        Image size in pixels (default: the pairs' ``image_size`` when they carry one).  The
        principal point is fixed at its centre; without it, at the centre of the calibration
        pixels' bounding box (see the module docstring).
    radial : {1, 2, 3}
        Radial distortion terms fitted (``k1``; ``k1, k2``, the default; ``k1, k2, k3``).
    tangential : bool
        Fit ``p1, p2`` too (default False: they trade against the fixed principal point).

    Returns
    -------
    ConventionalCalibration

    Raises
    ------
    InputError
        Not PointPairs, too few pairs for the unknowns, a bad ``image_size``, a pixel outside it.
    DegenerateError
        Pixels or robot points on one line, or OpenCV cannot calibrate from them.
    """
    heights = _checked_fit_input(pairs, radial, tangential)
    if image_size is None:
        image_size = getattr(pairs, "image_size", None)      # pairs that know their image's size
    frame = _image_frame(pairs, image_size)
    objf = _object_frame(pairs, heights)
    names = _calibration_flag_names(radial, bool(tangential))
    f0 = _focal_start(objf.obj, frame, len(heights) > 1)
    rms, K, dist, rvec, tvec = _calibrate_camera(objf.obj, frame, f0, names, len(pairs))
    return ConventionalCalibration(
        K=K, dist=dist, rvec=rvec, tvec=tvec,
        centre=objf.centre, scale=objf.scale, image_size=None if image_size is None else frame.size,
        principal_point_source=frame.source, reprojection_rms=rms, heights=heights,
        z_tol=_height_tol(pairs), units=pairs.units,
        flags=names)


def _checked_fit_input(pairs: PointPairs, radial: Any, tangential: bool) -> np.ndarray:
    """Check :func:`fit`'s arguments and that there are enough pairs, in general position, for its
    unknowns; returns the pairs' working heights."""
    check_pairs(pairs)
    if isinstance(radial, bool) or radial not in (1, 2, 3):
        raise InputError(f"`radial` must be 1, 2 or 3 (radial distortion terms); got {radial!r}")
    tangential = bool(tangential)
    heights = pairs.heights()
    multi = len(heights) > 1
    n_unknown = 1 + radial + 2 * tangential + 6
    need = max(n_unknown // 2 + 1, 6 if multi else 4)
    n = len(pairs)
    if n < need:
        raise InputError(f"the reference [19] method (camera calibration on the plane) needs at least {need} "
                         f"pairs for its {n_unknown} unknowns (focal length, {radial} radial term"
                         f"{'s' if radial > 1 else ''}{', 2 tangential' if tangential else ''} and the pose); "
                         f"got {n}")
    check_geometry(pairs, "reference [19] method", need)
    return heights


def _image_frame(pairs: PointPairs, image_size: Any) -> _ImageFrame:
    """The fixed principal point: the image's centre when its size is known, else the centre of the
    calibration pixels' bounding box (the module docstring)."""
    uv = pairs.uv.astype(float)
    if image_size is not None:
        w, h = _check_image_size(image_size, uv, pairs)
        return _ImageFrame(uv, np.array(image_norm((w, h))[1:]), np.zeros(2), (w, h), "image centre")
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pp = (lo + hi) / 2.0
    # OpenCV wants the principal point inside an image of positive coordinates: shift the
    # pixels (and the principal point with them) so that the box sits inside one; the
    # mapping does not depend on that shift
    offset = 1.0 - lo
    size = (int(math.ceil(hi[0] + offset[0])) + 2, int(math.ceil(hi[1] + offset[1])) + 2)
    return _ImageFrame(uv + offset, pp + offset, offset, size, "bounding box of the calibration pixels")


def _object_frame(pairs: PointPairs, heights: np.ndarray) -> _ObjectFrame:
    """The object points: the robot points centred and scaled to unit rms radius (so that the robot
    unit does not change the answer), on ``z = 0`` for a planar view."""
    multi = len(heights) > 1
    centre = np.array([*pairs.xyz[:, :2].mean(axis=0), float(heights[0]) if not multi else float(pairs.z.mean())])
    r = float(np.sqrt(np.mean(np.sum((pairs.xyz[:, :2] - centre[:2]) ** 2, axis=1))))
    scale = 1.0 / r
    obj = (pairs.xyz - centre) * scale
    if not multi:
        obj[:, 2] = 0.0
    return _ObjectFrame(obj, centre, scale)


def _calibration_flag_names(radial: int, tangential: bool) -> list[str]:
    """The ``cv2.CALIB_*`` flags: principal point and aspect ratio fixed, the unfitted terms fixed."""
    names = ["CALIB_USE_INTRINSIC_GUESS", "CALIB_FIX_PRINCIPAL_POINT", "CALIB_FIX_ASPECT_RATIO"]
    if not tangential:
        names.append("CALIB_ZERO_TANGENT_DIST")
    names += [f"CALIB_FIX_K{k}" for k in (1, 2, 3) if k > radial]
    return names


def _focal_start(obj: np.ndarray, frame: _ImageFrame, multi: bool) -> float:
    """The focal length's start: Zhang's closed form from the plane's homography (a non-planar rig:
    the DLT projection's), else, when that gives none or an absurd one, the image's larger side."""
    if not multi:
        Hm, _ = _cv2().findHomography(obj[:, :2], frame.img - frame.pp, 0)
        f0 = None if Hm is None else _focal_from_homography(Hm)
    else:
        f0 = _focal_from_projection(obj, frame.img, frame.pp)
    if f0 is None or not (1e-2 * max(frame.size) < f0 < 1e3 * max(frame.size)):
        f0 = float(max(frame.size))
    return f0


def _calibrate_camera(obj: np.ndarray, frame: _ImageFrame, f0: float, names: list[str],
                      n: int) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``cv2.calibrateCamera`` on the one view from the start ``f0``: reprojection rms, camera
    matrix (in the caller's pixels, the shift undone), distortion, rotation and translation."""
    cv2 = _cv2()
    K0 = np.array([[f0, 0.0, frame.pp[0]], [0.0, f0, frame.pp[1]], [0.0, 0.0, 1.0]])
    flags = 0
    for name in names:
        flags |= getattr(cv2, name)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, CALIB_ITER, CALIB_EPS)
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            [obj.reshape(-1, 1, 3)],
            [frame.img.reshape(-1, 1, 2)], frame.size, K0, np.zeros(5), flags=flags, criteria=crit)
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "error"
        raise DegenerateError(f"the reference [19] method: OpenCV could not calibrate the camera from these "
                              f"{n} pairs ({msg})") from None
    K = np.array(K, dtype=float)
    dist = np.asarray(dist, dtype=float).ravel()[:5]
    if not (np.isfinite(K).all() and np.isfinite(dist).all() and np.isfinite(rms)):
        raise DegenerateError(f"the reference [19] method: the camera calibration of these {n} pairs did not "
                              "converge (non-finite parameters)")
    K[0, 2] -= frame.offset[0]
    K[1, 2] -= frame.offset[1]
    return (float(rms), K, dist, np.asarray(rvecs[0], float).ravel(), np.asarray(tvecs[0], float).ravel())

__all__ = ["ConventionalCalibration", "LABEL", "fit"]
