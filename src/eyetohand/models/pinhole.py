"""A pinhole camera model of the robot plane(s): focal length, principal point, Brown lens, pose.

The camera: square pixels (``pinhole-aspect``: fy / fx free), zero skew, focal length ``f`` (px), principal point
``c`` (px) which is also the distortion centre, Brown-Conrady distortion of
OpenCV's normalised coordinates (``k1, k2, k3, p1, p2``, or ``k1`` alone for the
``-k1`` kinds), and the pose ``(R, t)`` of the robot frame in the camera frame.
Mapping a pixel undistorts it (:func:`eyetohand.models.distortion.undistort`, Newton),
casts its ray and intersects it with the plane robot-z = z: at the working
height for ``pinhole`` and ``pinhole-k1`` (one height), at the height of each
point for ``multiheight-pinhole`` and ``multiheight-pinhole-k1`` (pairs at two
or more heights: the plane's z enters the projection, so the model maps at any
height inside the calibrated range).

Conditioning: every quantity the optimizer moves is dimensionless and of
order one.  Pixels are normalised as ``(uv - c0) / s0`` (``distortion_norm =
[s0, u0, v0]``: the image centre and half the image diagonal when the image size is
known, else the centre and half diagonal of the pixels' bounding box); robot
points as ``Xn = s3 (X - m)`` (``xyz_norm``: Hartley, centroid 0, rms radius
sqrt(3)).  The parameters are ``inv_f = s0 / f``, the principal point ``(c - c0) / s0``,
the distortion of the normalised pixels ``q = (uv - c) / s0`` (OpenCV's
coefficients times powers of ``s0 / f``: ``k1 (s0/f)^2``, ``k2 (s0/f)^4``,
``k3 (s0/f)^6``, ``p1 s0/f``, ``p2 s0/f``), the rotation vector of the
normalised robot frame in the camera frame and its translation, the depth as
``tz_f = tz s0 / f``.  With these the projection reads ``q (tz_f + inv_f (R Xn)_z)
= (R Xn)_xy + t_xy``: finite and smooth down to ``inv_f = 0`` (a camera so far
away that it is orthographic), so a camera looking straight down, whose focal
length and distance a single plane cannot tell apart, is no trouble for the
refinement (it moves along a finite line of equal maps instead of towards an
infinite focal length).  A robot in metres and the same robot in millimetres give
the same normalised problem, so the same fit to rounding.  :meth:`camera`
converts back to OpenCV's terms.

Fit: the start is :func:`cv2.calibrateCamera` on the one view (object points:
the normalised robot points; at one height with z = 0, at several heights
from the intrinsics of the decomposed 3x4 DLT), in stages (focal length and k1 with the
principal point at its start, then every term), then :func:`cv2.solvePnP`, then every
parameter is refined by least squares on the reprojection error in pixels
(:meth:`_Pinhole.pixel_refined`).  That objective measured as good as or better than refining
in robot units on every simulated cell (strong wide-angle lens: 1.36 against 1.46 times the
oracle's error; ``docs/models.md``), so the fit pipeline does not refine it again
(``needs_refinement`` False; optimizer ``lsq`` reports status 4).  The model choice refits
every fold on the same objective (Gauss-Newton steps in pixels from it, :meth:`fold_objective`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError
from ..data.pairs import PointPairs, check_count, check_geometry, check_image_size, image_norm
from .base import HeightMode, Model, Sampling, check_several_heights, check_state, height_groups, planar_state
from .forms import JSON, LENS_APPLY, LUT, OPENCV, UNDISTORT5, OpenCVForm, floats, rows
from .distortion import Distortion, DistortionDomain, distort, undistort
from .homography import HomographyModel
from .lens import RadialLensModel, split_params
from .multiheight import MultiHeightModel, horizon_line, solve_dlt3

#: points per chunk of the single-vector forward (its ~30 temporaries: about 2 MB)
CHUNK = 1 << 13
#: termination of cv2.calibrateCamera for the start (count, relative change)
CRITERIA = (3, 100, 1e-10)
POSE_NAMES = ["rx", "ry", "rz", "tx", "ty", "tz_f"]
INTR_NAMES = ["inv_f", "cu", "cv"]
DIST5 = ["k1", "k2", "k3", "p1", "p2"]


def pixel_norm(pairs: PointPairs, image_size: Any = None) -> list[float]:
    """``[s0, u0, v0]``: image centre and half diagonal when ``image_size`` (W, H) is known
    (pixel-centre convention: the centre is ``((W - 1) / 2, (H - 1) / 2)``), else the
    centre and half diagonal of the pixels' bounding box."""
    if image_size is not None:
        return image_norm(image_size)
    lo, hi = pairs.uv.min(axis=0), pairs.uv.max(axis=0)
    return [float(max(np.hypot(*(hi - lo)) / 2, 1.0)), float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2)]


def rodrigues(rx, ry, rz):
    """Rotation matrix entries ``R[i][j]`` (nested lists of arrays) of rotation vectors
    (any broadcastable shapes), vectorised; exact to rounding also near the zero rotation."""
    th2 = rx * rx + ry * ry + rz * rz
    th = np.sqrt(th2)
    small = th2 < 1e-16
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / np.where(small, 1.0, th))          # sin/th
        b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))  # (1-cos)/th^2
    c = 1.0 - b * th2                                                                          # cos
    return [[c + b * rx * rx, b * rx * ry - a * rz, b * rx * rz + a * ry],
            [b * rx * ry + a * rz, c + b * ry * ry, b * ry * rz - a * rx],
            [b * rx * rz - a * ry, b * ry * rz + a * rx, c + b * rz * rz]]


class _Pinhole(DistortionDomain, Model):
    """Shared code of the four pinhole kinds (class attributes say which)."""

    #: distortion terms estimated: 5 (k1, k2, k3, p1, p2) or 1 (k1)
    n_dist: int = 5
    #: the pixels' aspect fy / fx is a parameter (``aspect = fy / fx - 1``, after the principal
    #: point); else the pixels are square
    free_aspect: bool = False
    #: the fit is refined in pixels by the class itself (:meth:`pixel_refined`), not in robot units
    needs_refinement = False
    fit_is_least_squares = True
    #: a view of one plane nearly straight on does not determine the focal length (it trades against
    #: the distance and the radial terms): the refinement stops after 50 evaluations instead of
    #: crawling along that valley (measured: 2e-3 of the cost on the straight-down 'ideal' cell, where
    #: it took 913; identified cameras converge in 5-30)
    lsq_max_nfev = 50
    export_formats = (OPENCV, JSON, LUT)

    @classmethod
    def n_intr(cls) -> int:
        """Intrinsic parameters before the distortion terms: inverse focal length, principal point
        (and the aspect)."""
        return 3 + int(cls.free_aspect)

    @classmethod
    def param_count(cls) -> int:
        return cls.n_intr() + cls.n_dist + 6

    @classmethod
    def min_pairs(cls) -> int:
        # five terms with a free principal point: 14 parameters; on fewer than 12 pairs the centre
        # trades against p1, p2 (docs/models.md); k1 alone: 10 parameters
        return 12 if cls.n_dist == 5 else 8

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """At one height: hypotheses from four pairs each, by the homography, of the pixels as they
        are and as undistorted by the radial lens; at several: from six, by the 3x4 projection."""
        if cls.multi_height:
            return Sampling(MultiHeightModel)
        return Sampling(HomographyModel, RadialLensModel)

    @classmethod
    def pairs_reason(cls) -> str:
        return (f"{cls.param_count()} parameters: focal length, principal point, {cls.n_dist} distortion "
                "term(s) and the pose, with redundancy to tell the principal point from distortion")

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        if cls.multi_height:
            check_count(pairs, cls.kind, cls.min_pairs(), cls.pairs_reason())
            check_several_heights(pairs, cls.kind)
            check_geometry(pairs, cls.kind, cls.min_pairs())
        else:
            super().check(pairs)

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: ``distortion_norm``, ``xyz_norm`` (and ``z_range`` at
        several heights), ``image_size`` if known."""
        req: dict[str, Any] = {"distortion_norm": 3, "xyz_norm": 4}
        if cls.multi_height:
            req["z_range"] = 2
        check_state(cls.kind, state, req, {"image_size": 2, "heights": "numbers", "start_reprojection_px": "number"})
        return super().from_state(params, state)

    # ---------------------------------------------------------------- fit
    @classmethod
    def _fit(cls, pairs: PointPairs, image_size: Any = None, **options: Any) -> "_Pinhole":
        """The start: ``cv2.calibrateCamera`` on the one view, then ``cv2.solvePnP``."""
        import cv2

        if options:
            raise TypeError(f"model {cls.kind!r} takes the option image_size; got {', '.join(options)}")
        size = image_size if image_size is not None else getattr(pairs, "image_size", None)
        ds = pixel_norm(pairs, size)
        s0, u0, v0 = ds
        n3 = numerics.hartley(pairs.xyz)
        Xn = n3[0] * (pairs.xyz - n3[1:])
        obj = Xn.astype(np.float32).reshape(-1, 1, 3)
        img = pairs.uv.astype(np.float32).reshape(-1, 1, 2)
        W, H = (int(round(2 * u0 + 1)), int(round(2 * v0 + 1)))
        W, H = max(W, 2), max(H, 2)
        C = cv2
        base = C.CALIB_FIX_ASPECT_RATIO | C.CALIB_ZERO_TANGENT_DIST | C.CALIB_FIX_K3 | C.CALIB_FIX_K2
        state: dict[str, Any] = {}
        if cls.multi_height:
            K0 = cls._dlt_intrinsics(pairs, Xn, ds)
            flags0 = C.CALIB_USE_INTRINSIC_GUESS
        else:
            obj[:, 0, 2] = 0.0
            K0, flags0 = None, 0
        # focal length and k1 with the principal point at its start, then every term of the model
        last = C.CALIB_FIX_ASPECT_RATIO if cls.n_dist == 5 else base
        if cls.free_aspect:
            last &= ~C.CALIB_FIX_ASPECT_RATIO
        stages = [base | C.CALIB_FIX_PRINCIPAL_POINT, last]
        # a start: 1e-10 relative change is plenty (the refinement follows), and 3x faster than the default
        K, dist = K0, None
        try:
            for i, flags in enumerate(stages):
                fl = flags | (flags0 if i == 0 else C.CALIB_USE_INTRINSIC_GUESS)
                d0 = np.zeros(5) if dist is None else dist
                err, K2, d2, rv, tv = C.calibrateCamera([obj], [img], (W, H), None if K is None else K.copy(),
                                                        d0.copy(), flags=fl, criteria=CRITERIA)
                if not (np.isfinite(err) and np.isfinite(K2).all() and np.isfinite(d2).all()):
                    break
                K, dist = K2, d2.ravel()[:5]
                state["start_reprojection_px"] = float(err)
        except cv2.error as exc:
            if K is None:
                raise DegenerateError(f"model {cls.kind!r}: OpenCV's camera calibration failed on these pairs "
                                      f"({str(exc).strip().splitlines()[-1]})") from None
        if K is None or dist is None:
            raise DegenerateError(f"model {cls.kind!r}: OpenCV's camera calibration gave no finite camera "
                                  "for these pairs")
        ok, rv, tv = cv2.solvePnP(obj, img, K, dist, rv[0], tv[0], useExtrinsicGuess=True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
        fn = (K[0, 0] if cls.free_aspect else 0.5 * (K[0, 0] + K[1, 1])) / s0
        k1, k2, p1, p2, k3 = dist
        # the distortion of normalised pixels (units of s0, not of the focal length)
        terms = [k1 / fn ** 2, k2 / fn ** 4, k3 / fn ** 6, p1 / fn, p2 / fn] if cls.n_dist == 5 else [k1 / fn ** 2]
        tv = np.ravel(tv)
        intr = [1.0 / fn, (K[0, 2] - u0) / s0, (K[1, 2] - v0) / s0]
        if cls.free_aspect:
            intr.append(K[1, 1] / K[0, 0] - 1.0)
        params = np.concatenate([intr, terms, np.ravel(rv), [tv[0], tv[1], tv[2] / fn]])
        if not np.isfinite(params).all():
            raise DegenerateError(f"model {cls.kind!r}: the camera's start is not finite for these pairs")
        state.update({"distortion_norm": ds, "xyz_norm": n3,
                      "solve": "cv2.calibrateCamera on the one view and cv2.solvePnP, then least squares "
                               "on the reprojection error in pixels"})
        if size is not None:
            state["image_size"] = list(check_image_size(size))
        if cls.multi_height:
            zlo, zhi = float(pairs.z.min()), float(pairs.z.max())
            state.update({"z_range": [zlo, zhi], "z_tol": 0.05 * (zhi - zlo),
                          "heights": [float(h) for h in height_groups(pairs)]})
        else:
            state.update(planar_state(pairs))
        model = cls(params, state)
        # condition number of the start's Jacobian in robot units, each parameter scaled to move the
        # points by about one unit (what the least-squares refinement works with)
        with np.errstate(all="ignore"):
            J = model.jacobian(pairs)[:, :2, :].reshape(-1, params.size) * model.param_scale(pairs)
        model.state["condition_number"] = numerics.condition(J) if np.isfinite(J).all() else None
        return model.pixel_refined(pairs)

    def reprojection(self, params: np.ndarray, pairs: PointPairs) -> np.ndarray:
        """(2N,) reprojection residuals in pixels of the camera ``params``: ``cv2.projectPoints`` of
        the robot points minus the detected pixels."""
        import cv2
        cam = self.with_params(params).camera()
        proj, _ = cv2.projectPoints(np.ascontiguousarray(pairs.xyz, dtype=np.float64), cam["rvec"], cam["tvec"],
                                    cam["K"], cam["dist"])
        return (proj.reshape(-1, 2) - pairs.uv).ravel()

    def pixel_refined(self, pairs: PointPairs) -> "_Pinhole":
        """The camera refined by least squares on the reprojection error in pixels (every parameter,
        scaled by the Jacobian, at most :attr:`lsq_max_nfev` evaluations): the detector's noise is in
        pixels, and the robot-per-pixel scale of a strong lens varies across the image.  Measured as
        good as or better than refining in robot units on every simulated cell (docs/models.md).
        Kept only when it lowers the reprojection error."""
        from scipy.optimize import least_squares
        with np.errstate(all="ignore"):
            r0 = self.reprojection(self.params, pairs)
        if not np.isfinite(r0).all():
            return self
        try:
            with np.errstate(all="ignore"):
                sol = least_squares(lambda p: self.reprojection(p, pairs), self.params, method="trf",
                                    x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=self.lsq_max_nfev)
        except (ValueError, np.linalg.LinAlgError):
            return self
        if not (np.isfinite(sol.x).all() and np.isfinite(sol.fun).all()) or sol.fun @ sol.fun > r0 @ r0:
            return self
        out = self.with_params(sol.x)
        out.state = dict(self.state, reprojection_px=float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2)))
        return out

    @classmethod
    def _dlt_intrinsics(cls, pairs: PointPairs, Xn: np.ndarray, ds: list[float]) -> np.ndarray:
        """A camera matrix guess at several heights: the focal length of the decomposed 3x4 DLT
        and the principal point at the normalisation centre."""
        import cv2

        s0, u0, v0 = ds
        pn = (pairs.uv - [u0, v0]) / s0
        P, _ = solve_dlt3(pn, Xn, cls.kind, pairs)
        Pn = np.asarray(P, dtype=float)[:12].reshape(3, 4)
        Tinv = np.array([[s0, 0, u0], [0, s0, v0], [0, 0, 1.0]])
        K = cv2.decomposeProjectionMatrix(Tinv @ Pn)[0]
        K = K / K[2, 2]
        f = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
        if not np.isfinite(f) or f <= 0:
            raise DegenerateError(f"model {cls.kind!r}: the 3x4 projection of these pairs has no focal length")
        return np.array([[f, 0.0, u0], [0.0, f, v0], [0.0, 0.0, 1.0]])

    def param_scale(self, pairs: PointPairs) -> np.ndarray:
        """:meth:`Model.param_scale`, except that a parameter which moves nothing here (the inverse
        focal length of a camera exactly straight down at one plane, where only the depth matters)
        gets the scale ``0.01 max(|p|, 1)`` instead of an astronomical one (whose finite-difference
        step would leave the model's domain)."""
        ps = super().param_scale(pairs)
        dead = ~np.isfinite(ps) | (ps > 1e100)
        return np.where(dead, 0.01 * np.maximum(np.abs(self.params), 1.0), ps)

    # ---------------------------------------------------------------- mapping
    def _unpack(self, params: np.ndarray) -> list:
        """``w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a`` of ``params`` (scalars for one
        vector, ``batch + (1,)`` arrays for a batch; the terms a kind does not have are 0, and ``sy``,
        fy / fx, is 1 for square pixels)."""
        first, rest = split_params(params, self.n_intr())
        aspect = 1.0 + first[3] if self.free_aspect else 1.0
        dist = rest[:5] if self.n_dist == 5 else [rest[0], 0.0, 0.0, 0.0, 0.0]
        return [*first[:3], aspect, *dist, *rest[self.n_dist:]]

    def undistorted_of(self, xy: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The camera's projection of the robot points at their heights (a single-height camera: its
        working height) without the distortion (as :meth:`project`), its depth relative to the robot
        centroid's."""
        s3, mx, my, mz = self.state["xyz_norm"]
        zz = z if self.multi_height else np.full(len(xy), float(self.state.get("z0", 0.0)))
        Xn = s3 * (np.column_stack([xy, zz]) - [mx, my, mz])
        w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a = self._unpack(self.params)
        R = rodrigues(rx, ry, rz)
        X, Y, Z = Xn[:, 0], Xn[:, 1], Xn[:, 2]
        den = a + w * (R[2][0] * X + R[2][1] * Y + R[2][2] * Z)
        x = (R[0][0] * X + R[0][1] * Y + R[0][2] * Z + tx) / den
        y = (R[1][0] * X + R[1][1] * Y + R[1][2] * Z + ty) / den
        return x, y, den / a

    def distortion(self) -> Distortion:
        """About the principal point ``c0 + s0 (cu, cv)``, in units of ``s0`` (``v`` also over the
        aspect): k1, k2, k3, p1, p2, and the horizon of the working plane seen by the camera (the ray
        meets the plane behind the camera beyond it)."""
        s0, u0, v0 = self.state["distortion_norm"]
        w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a = self._unpack(self.params)
        R = [[float(v) for v in row] for row in rodrigues(rx, ry, rz)]
        line = horizon_line((R[0][0], R[1][0], w * R[2][0]), (R[0][1], R[1][1], w * R[2][1]), (tx, ty, a))
        return Distortion((u0 + s0 * cu, v0 + s0 * cv), (1.0 / s0, 1.0 / (s0 * sy)), (k1, k2, k3, p1, p2), line,
                          where="the principal point")

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        s0, u0, v0 = self.state["distortion_norm"]
        s3, mx, my, mz = self.state["xyz_norm"]
        if self.multi_height:
            zz = np.broadcast_to(np.asarray(z, dtype=float), (n,))
        else:
            zz = np.broadcast_to(np.float64(self.state.get("z0", 0.0)), (n,))
        w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a = self._unpack(params)
        out = np.empty(params.shape[:-1] + (n, 3))
        # one parameter vector: chunks of points (temporaries stay in cache, memory O(chunk));
        # a batch of vectors (the fits, a few dozen pairs): all points at once
        step = CHUNK if params.ndim == 1 else max(n, 1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            R = rodrigues(rx, ry, rz)
            for s in range(0, n, step):
                e = min(s + step, n)
                qx, qy = undistort((uv[s:e, 0] - u0) / s0 - cu, ((uv[s:e, 1] - v0) / s0 - cv) / sy,
                                    k1, k2, k3, p1, p2)
                # q (a + w (R Xn)_z) = (R Xn)_xy + t_xy, with Xn_z = zn: two linear equations in Xn_x, Xn_y
                zn = s3 * (zz[s:e] - mz)
                m11 = R[0][0] - qx * w * R[2][0]
                m12 = R[0][1] - qx * w * R[2][1]
                b1 = qx * (a + w * R[2][2] * zn) - tx - R[0][2] * zn
                m21 = R[1][0] - qy * w * R[2][0]
                m22 = R[1][1] - qy * w * R[2][1]
                b2 = qy * (a + w * R[2][2] * zn) - ty - R[1][2] * zn
                k = 1.0 / (s3 * (m11 * m22 - m12 * m21))
                out[..., s:e, 0] = (b1 * m22 - m12 * b2) * k + mx
                out[..., s:e, 1] = (m11 * b2 - m21 * b1) * k + my
                out[..., s:e, 2] = zz[s:e]
        return out

    def project(self, params: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """Pixels (..., N, 2) of the robot points ``xyz`` (N, 3) under a batch of parameter vectors
        (..., D): the camera's projection with its distortion (what :meth:`reprojection` computes
        with ``cv2.projectPoints`` for one vector), vectorised over the batch."""
        params = np.asarray(params, dtype=float)
        s0, u0, v0 = self.state["distortion_norm"]
        s3, mx, my, mz = self.state["xyz_norm"]
        Xn = s3 * (np.asarray(xyz, dtype=float) - [mx, my, mz])
        w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a = self._unpack(params)
        R = rodrigues(rx, ry, rz)
        X, Y, Z = Xn[:, 0], Xn[:, 1], Xn[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # q (a + w (R Xn)_z) = (R Xn)_xy + t_xy: the undistorted normalised pixel
            den = a + w * (R[2][0] * X + R[2][1] * Y + R[2][2] * Z)
            x = (R[0][0] * X + R[0][1] * Y + R[0][2] * Z + tx) / den
            y = (R[1][0] * X + R[1][1] * Y + R[1][2] * Z + ty) / den
            xd, yd = distort(x, y, k1, k2, k3, p1, p2)
        return np.stack([s0 * (xd + cu) + u0, s0 * (yd * sy + cv) + v0], axis=-1)

    def fold_objective(self, pairs: PointPairs):
        """The reprojection error in pixels (:meth:`project` against the detected pixels): the
        objective this model is fitted on (:meth:`pixel_refined`)."""
        xyz = pairs.xyz
        return (lambda P: self.project(P, xyz)), pairs.uv

    def own_refit(self, pairs: PointPairs) -> "_Pinhole":
        """:meth:`pixel_refined` on ``pairs`` (the fit's own objective)."""
        return self.pixel_refined(pairs)

    # ---------------------------------------------------------------- camera
    def camera(self) -> dict[str, Any]:
        """The camera in OpenCV's terms: ``K`` (3, 3) in pixels, ``dist`` (k1, k2, p1, p2, k3),
        ``rvec``, ``tvec`` (robot units) of the robot frame in the camera frame, and ``R`` (3, 3),
        the rotation of ``rvec``."""
        s0, u0, v0 = self.state["distortion_norm"]
        s3, mx, my, mz = self.state["xyz_norm"]
        w, cu, cv, sy, k1, k2, k3, p1, p2, rx, ry, rz, tx, ty, a = self._unpack(self.params)
        fn = 1.0 / w
        # OpenCV's coefficients are those of the normalised pixels times powers of s0 / f
        k1, k2, k3, p1, p2 = k1 * fn ** 2, k2 * fn ** 4, k3 * fn ** 6, p1 * fn, p2 * fn
        rv, tn = np.array([rx, ry, rz]), np.array([tx, ty, a * fn])
        R = np.array([[float(np.asarray(v)) for v in row] for row in rodrigues(*rv)])
        # Xc = R Xn + tn = R s3 (X - m) + tn: in robot units (camera frame scaled by 1 / s3)
        t = tn / s3 - R @ np.array([mx, my, mz])
        K = np.array([[fn * s0, 0.0, u0 + cu * s0], [0.0, fn * s0 * sy, v0 + cv * s0], [0.0, 0.0, 1.0]])
        return {"K": K, "dist": np.array([k1, k2, p1, p2, k3]), "rvec": np.asarray(rv, float), "tvec": t, "R": R}

    # ---------------------------------------------------------------- export forms
    def plane_parts(self, z: float, cam: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
        """The camera in OpenCV's terms (``cam``: :meth:`camera`, when already made) as FileStorage
        nodes, and the homography of the plane robot-z = ``z`` from undistorted normalised image
        points to robot x, y."""
        cam = self.camera() if cam is None else cam
        R = cam["R"]
        # an undistorted normalised point p of a robot point X = (x, y, z): p ~ R X + t = G [x, y, 1]
        G = np.column_stack([R[:, 0], R[:, 1], R[:, 2] * z + cam["tvec"]])
        return {"camera_matrix": cam["K"], "distortion_coefficients": cam["dist"][None, :],
                "rvec": np.asarray(cam["rvec"], float).reshape(3, 1),
                "tvec": np.asarray(cam["tvec"], float).reshape(3, 1), "plane_homography": np.linalg.inv(G)}

    def opencv_form(self, z: float) -> OpenCVForm:
        return OpenCVForm(self.plane_parts(z), (
            "a calibrated camera: camera_matrix, distortion_coefficients (k1, k2, p1, p2, k3) and the robot "
            "frame's pose in the camera frame (rvec, tvec; cv2.projectPoints maps robot points to pixels). "
            f"A pixel maps to the plane z = {z:g}: " + LENS_APPLY))

    def flat_form(self) -> dict[str, Any]:
        """The OpenCV camera, the working plane's homography (one height) and the formula: undistort,
        the ray from the camera centre, its intersection with the plane z."""
        cam = self.camera()
        out: dict[str, Any] = {"form": "pinhole", "camera_matrix": rows(cam["K"]),
                               "distortion_coefficients": floats(cam["dist"]), "rvec": floats(cam["rvec"]),
                               "tvec": floats(cam["tvec"])}
        out["formula"] = ("a calibrated camera (OpenCV's pinhole model with k1, k2, p1, p2, k3; rvec, tvec: the robot "
                          "frame in the camera frame). xd = (u - K[0][2])/K[0][0]; yd = (v - K[1][2])/K[1][1]; "
                          + UNDISTORT5
                          + "; R = Rodrigues(rvec); the ray d = R^T (xp, yp, 1), from C = -R^T tvec; "
                          "X = C + d (z - C_z) / d_z at the height z" + (" (z0)" if not self.multi_height else ""))
        if not self.multi_height:
            z0 = float(self.state.get("z0", 0.0))
            out["plane_homography"] = rows(self.plane_parts(z0, cam)["plane_homography"])
        return out


class PinholeModel(_Pinhole):
    """Pinhole camera (f, principal point, k1-k3, p1, p2, pose) of the working plane (14 parameters)."""

    kind = "pinhole"
    summary = ("pinhole camera of the plane: focal length, principal point = distortion centre, "
               "k1-k3, p1, p2, pose (14 parameters, refined on the reprojection error in pixels)")
    param_names = INTR_NAMES + DIST5 + POSE_NAMES
    n_dist = 5
    auto_candidate = True


class PinholeAspectModel(_Pinhole):
    """Pinhole camera with the pixels' aspect ratio free (15 parameters), one working height."""

    kind = "pinhole-aspect"
    summary = ("pinhole camera of the plane with non-square pixels: focal length, aspect fy/fx, principal "
               "point, k1-k3, p1, p2, pose (15 parameters, refined in pixels)")
    param_names = INTR_NAMES + ["aspect"] + DIST5 + POSE_NAMES
    n_dist = 5
    free_aspect = True


class PinholeRadialModel(_Pinhole):
    """Pinhole camera with k1 only (10 parameters), one working height."""

    kind = "pinhole-k1"
    summary = "pinhole camera of the plane with radial distortion k1 (10 parameters, refined in pixels)"
    param_names = INTR_NAMES + DIST5[:1] + POSE_NAMES
    n_dist = 1


class MultiHeightPinholeModel(_Pinhole):
    """Pinhole camera with k1-k3, p1, p2 from pairs at two or more heights (14 parameters)."""

    kind = "multiheight-pinhole"
    summary = ("pinhole camera with k1-k3, p1, p2 from pairs at two or more heights; maps at any "
               "calibrated z (14 parameters)")
    param_names = INTR_NAMES + DIST5 + POSE_NAMES
    n_dist = 5
    height_mode = HeightMode.SEVERAL
    auto_candidate = True


class MultiHeightPinholeRadialModel(_Pinhole):
    """Pinhole camera with k1 from pairs at two or more heights (10 parameters)."""

    kind = "multiheight-pinhole-k1"
    summary = "pinhole camera with radial distortion k1 from pairs at two or more heights (10 parameters)"
    param_names = INTR_NAMES + DIST5[:1] + POSE_NAMES
    n_dist = 1
    height_mode = HeightMode.SEVERAL
    auto_candidate = True
