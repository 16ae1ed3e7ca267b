"""Lens model: homography plus radial (k1, k2) and tangential (p1, p2) distortion.

Pixels are first normalised about a distortion centre ``c`` with a scale
``f`` (``pd = (uv - c) / f``; by default the centre of the pixels' bounding
box and half its diagonal, or given as options ``centre=(cu, cv)``,
``scale=f``).  The distortion is Brown-Conrady, as in OpenCV, acting on the
*undistorted* normalised point ``p = (x, y)``, ``r2 = x^2 + y^2``::

    xd = x (1 + k1 r2 + k2 r2^2) + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y (1 + k1 r2 + k2 r2^2) + p1 (r2 + 2 y^2) + 2 p2 x y

Mapping a pixel inverts it (:func:`eyetohand.models.distortion.undistort`: Newton's method, vectorised, a few steps from
``p = pd - D(pd)``), then applies the homography ``Hn`` (``Hn[2,2] = 1``) from
``p`` to Hartley-normalised robot coordinates.  With the distortion centre at
the principal point and square pixels, this represents a pinhole camera with
OpenCV's (k1, k2, p1, p2) looking at a plane exactly; a centre that is off
only changes how well the four coefficients absorb it.

Parameters: ``h11 .. h32`` (8) then ``k1, k2, p1, p2``.  The linear start is
the normalised DLT with zero distortion; the fit pipeline
(:func:`eyetohand.fitting.pipeline.fit_model`, ``needs_refinement``) then refines all of them in robot units (``scipy.optimize.least_squares``), so the fitted model
is the least-squares estimate.  It needs at least 8 pairs: 12 unknowns and
some redundancy to tell distortion from noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import InputError
from ..data.pairs import PointPairs, image_norm
from .affine import apply_norm, denorm_matrix, norm_state, projective_fill
from .base import Model, Sampling, check_state, planar_state
from .distortion import Distortion, DistortionDomain, radial_undistort, undistort
from .forms import JSON, LENS_APPLY, LUT, OPENCV, UNDISTORT, UNDISTORT5, OpenCVForm, floats, named, rows
from .homography import NAMES as H_NAMES, HomographyModel, solve_dlt

DIST_NAMES = ["k1", "k2", "p1", "p2"]
#: points per chunk of the single-vector forward (about 30 temporaries stay in cache)
LENS_CHUNK = 1 << 14


def distortion_state(uv: np.ndarray, centre: Any = None, scale: Any = None) -> list[float]:
    """``[f, cu, cv]`` with ``pd = (uv - c) / f``: bounding-box centre and half diagonal by default."""
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    try:
        c = (lo + hi) / 2 if centre is None else np.asarray(centre, dtype=float).reshape(2)
        f = float(np.hypot(*(hi - lo)) / 2) if scale is None else float(scale)
    except (TypeError, ValueError):
        raise InputError(f"`centre` must be two numbers (u, v) and `scale` a number; got {centre!r}, {scale!r}") from None
    if not np.isfinite(c).all():
        raise InputError(f"the distortion `centre` must be finite; got {centre!r}")
    if not np.isfinite(f) or f <= 0:
        raise InputError(f"the distortion `scale` must be a positive number of pixels; got {scale!r}")
    return [f, float(c[0]), float(c[1])]


def homography_xy(Hn, x, y, xy_norm):
    """Robot x, y from undistorted normalised pixels through normalised ``Hn`` entries."""
    h11, h12, h13, h21, h22, h23, h31, h32 = Hn
    sr, cx, cy = xy_norm
    w = h31 * x + h32 * y + 1.0
    w = 1.0 / (sr * w)
    return (h11 * x + h12 * y + h13) * w + cx, (h21 * x + h22 * y + h23) * w + cy


def full_distortion(dist: list) -> list:
    """``dist`` padded with zeros to the four coefficients (k1, k2, p1, p2) of :func:`undistort`."""
    return list(dist) + [0.0] * (4 - len(dist))


def five(dist: list) -> list:
    """Lens coefficients ``(k1, k2, p1, p2)`` (or fewer, :func:`full_distortion` pads them) in the order
    of :func:`eyetohand.models.distortion.undistort`: ``(k1, k2, k3 = 0, p1, p2)``."""
    k1, k2, p1, p2 = full_distortion(dist)
    return [k1, k2, 0.0, p1, p2]


def split_params(params: np.ndarray, n_first: int) -> tuple[list, list]:
    """Entries as scalars (one vector) or ``batch + (1,)`` arrays."""
    if params.ndim == 1:
        vals = [float(v) for v in params]
    else:
        vals = [params[..., k, None] for k in range(params.shape[-1])]
    return vals[:n_first], vals[n_first:]


class LensModel(DistortionDomain, Model):
    """Homography with radial (k1, k2) and tangential (p1, p2) distortion (12 parameters)."""

    kind = "lens"

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``distortion_norm`` and ``xy_norm``."""
        check_state(cls.kind, state, {"distortion_norm": 3, "xy_norm": 3}, None)
        return super().from_state(params, state)
    #: the linear fit sets the distortion to zero: the fit pipeline refines all parameters
    needs_refinement = True
    fit_is_least_squares = True
    summary = "homography plus lens distortion k1, k2, p1, p2 (12 parameters, refined in robot units)"
    param_names = H_NAMES + DIST_NAMES
    #: distortion coefficients estimated (the first n of k1, k2, p1, p2; the rest are zero)
    n_dist = 4
    export_formats = (OPENCV, JSON, LUT)
    auto_candidate = True
    #: on nine pairs the 12-parameter lens is chosen at times and then maps 1.33x the oracle's error
    #: where homography + k1 gives 1.25x (docs/models.md): it competes from 12 pairs in a training fold
    auto_min_pairs = 12
    #: the tool offset refined with the homography from zero is refined on with this model from 12 pairs
    offset_start_pairs = 12
    #: the flat form's family and formula: undistort about the distortion centre, then the homography
    form_name = "lens"
    formula = ("f, cu, cv = distortion_norm; xd = (u - cu)/f; yd = (v - cv)/f; " + UNDISTORT + "; "
               "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
               "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently [x, y] = plane_homography "
               "applied to (xp, yp))")

    @classmethod
    def min_pairs(cls) -> int:
        return 8

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """Hypotheses from four pairs each, by the homography, of the pixels as they are and as
        undistorted by the radial lens (:class:`RadialLensModel`)."""
        return Sampling(HomographyModel, RadialLensModel)

    def undistorted_pixels(self, uv: np.ndarray) -> np.ndarray:
        """The pixels ``uv`` (N, 2) with this model's lens distortion removed, in pixels about the
        distortion centre (what a homography then maps; the outlier search samples them)."""
        f, cu, cv = self.state["distortion_norm"]
        _, dist = split_params(self.params, 8)
        x, y = undistort((uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f, *five(dist))
        return np.column_stack([cu + f * x, cv + f * y])

    @classmethod
    def pairs_reason(cls) -> str:
        what = "four distortion coefficients" if cls.n_dist == 4 else "one radial coefficient"
        return (f"{len(cls.param_names)} parameters: a homography and {what}, with redundancy to tell "
                "distortion from noise")

    @classmethod
    def _fit(cls, pairs: PointPairs, centre: Any = None, scale: Any = None, **options: Any) -> "LensModel":
        """The linear start: the normalised DLT with zero distortion (the fit pipeline,
        :func:`eyetohand.fitting.pipeline.fit_model`, refines it by least squares in robot units)."""
        if options:
            raise TypeError(f"model {cls.kind!r} takes the options centre, scale; got {', '.join(options)}")
        ds = distortion_state(pairs.uv, centre, scale)
        xyn_s = norm_state(pairs.xyz[:, :2])
        pd = (pairs.uv - ds[1:]) / ds[0]
        Hn, cond = solve_dlt(pd, apply_norm(xyn_s, pairs.xyz), cls.kind)
        state = planar_state(pairs)
        state.update({"distortion_norm": ds, "xy_norm": xyn_s, "condition_number": cond,
                      "solve": "normalised DLT with zero distortion, then least squares in robot units"})
        return cls(np.concatenate([Hn.ravel()[:8], np.zeros(cls.n_dist)]), state)

    def opencv_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(camera matrix K (3, 3), distortion (k1, k2, p1, p2) or with k3, plane homography (3, 3)):
        ``cv2.undistortPoints`` with K and the distortion gives the undistorted normalised point, the
        homography maps it to robot x, y.  K is the pixel normalisation (distortion centre and
        scale), not a calibrated focal length."""
        f, cu, cv = (float(v) for v in self.state["distortion_norm"])
        H, dist = split_params(self.params, 8)
        K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
        Hn = np.append(H, 1.0).reshape(3, 3)
        return K, np.array(full_distortion(dist)), denorm_matrix(self.state["xy_norm"]) @ Hn

    def opencv_form(self, z: float) -> OpenCVForm:
        K, dist, H = self.opencv_parts()
        return OpenCVForm({"camera_matrix": K, "distortion_coefficients": dist[None, :], "plane_homography": H},
                          LENS_APPLY + "; z is the node z. camera_matrix is the pixel normalisation of the "
                          "model (distortion centre, scale), not a calibrated focal length")

    def flat_form(self) -> dict[str, Any]:
        """The named parameters (absent coefficients as 0), the normalisations, the OpenCV parts
        and the formula with the undistortion written out."""
        K, dist, H = self.opencv_parts()
        params = named(self.names, self.params)
        for name in DIST_NAMES:
            params.setdefault(name, 0.0)
        return {"form": self.form_name, "params": params,
                "distortion_norm": floats(self.state["distortion_norm"]), "xy_norm": floats(self.state["xy_norm"]),
                "camera_matrix": rows(K), "distortion_coefficients": floats(dist), "plane_homography": rows(H),
                "formula": self.formula}

    def undistorted_of(self, xy: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The homography's inverse of the normalised robot points: ``q ~ Hn^-1 (xn, yn, 1)``, its depth
        ``q[2]`` (the reciprocal of the homography's denominator, 1 at the distortion centre)."""
        H, _ = split_params(self.params, 8)
        sr, cx, cy = self.state["xy_norm"]
        Hinv = np.linalg.inv(np.append(H, 1.0).reshape(3, 3))
        q = (sr * (xy - [cx, cy])) @ Hinv[:, :2].T + Hinv[:, 2]
        return q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], q[:, 2]

    def distortion(self) -> Distortion:
        """The pixels normalised by ``distortion_norm``, k1, k2, p1, p2, and the homography's
        denominator ``h31 x + h32 y + 1`` (1 at the distortion centre)."""
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(self.params, 8)
        k1, k2, p1, p2 = full_distortion(dist)
        return Distortion((cu, cv), (1.0 / f, 1.0 / f), (k1, k2, 0.0, p1, p2), (H[6], H[7], 1.0), radial_path=True)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        # one vector and more than one chunk of points: numpy chunks (Newton on one unknown per
        # point when the lens is radial) and OpenCV for the homography; up to one chunk (the fits)
        # the plain numpy code, so fitted values do not depend on the path
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(params, 8)
        dist = full_distortion(dist)
        z0 = float(self.state.get("z0", 0.0))
        out = np.empty(params.shape[:-1] + (n, 3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if params.ndim == 1 and n > LENS_CHUNK:
                # numpy chunks; the homography by cv2.perspectiveTransform (projective_fill) of
                # the undistorted points, written interleaved for it
                G = denorm_matrix(self.state["xy_norm"]) @ np.append(H, 1.0).reshape(3, 3)
                radial = dist[2] == 0.0 and dist[3] == 0.0
                p = np.empty((LENS_CHUNK, 2))
                for s in range(0, n, LENS_CHUNK):
                    e = min(s + LENS_CHUNK, n)
                    xd = (uv[s:e, 0] - cu) / f
                    yd = (uv[s:e, 1] - cv) / f
                    if radial:
                        radial_undistort(xd, yd, *dist[:2], out=p[:e - s])
                    else:
                        p[:e - s, 0], p[:e - s, 1] = undistort(xd, yd, *five(dist))
                    projective_fill(G, p[:e - s], out[s:e], z0,
                                    lambda x, y: homography_xy(H, x, y, self.state["xy_norm"]))
            elif params.ndim == 1:
                for s in range(0, n, LENS_CHUNK):
                    e = min(s + LENS_CHUNK, n)
                    xd = (uv[s:e, 0] - cu) / f
                    yd = (uv[s:e, 1] - cv) / f
                    x, y = undistort(xd, yd, *five(dist))
                    out[s:e, 0], out[s:e, 1] = homography_xy(H, x, y, self.state["xy_norm"])
                    out[s:e, 2] = z0                          # while the chunk is in cache
            else:
                xd, yd = (uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f
                if self.n_dist == 1:      # radial: Newton on one unknown (k2 = p1 = p2 = 0, scalars)
                    x, y = radial_undistort(xd, yd, dist[0], 0.0)
                else:
                    x, y = undistort(xd, yd, *five(dist))
                out[..., 0], out[..., 1] = homography_xy(H, x, y, self.state["xy_norm"])
                out[..., 2] = z0
        return out


class RadialLensModel(LensModel):
    """Homography with one radial distortion coefficient k1 (9 parameters).

    The lens model with ``k2 = p1 = p2 = 0``: most industrial lenses are well
    described by k1 alone over the area a robot works in, and three fewer
    parameters mean less variance, which matters with few pairs.
    """

    kind = "lens-k1"
    summary = "homography plus radial distortion k1 (9 parameters, refined in robot units)"
    param_names = H_NAMES + DIST_NAMES[:1]
    n_dist = 1
    auto_min_pairs = None
    offset_start_pairs = None

    @classmethod
    def min_pairs(cls) -> int:
        return 6


class FreeCentreLensModel(LensModel):
    """Homography with k1, k2, k3, p1, p2 about a free distortion centre (15 parameters).

    :class:`LensModel` with OpenCV's third radial term and the distortion
    centre fitted jointly: ``pd = (uv - c0) / f - (du, dv)``, where ``c0`` is
    the image centre when the image size is known (``PointPairs.image_size``)
    and else the pixels' bounding-box centre, ``f`` half the image's (or the
    bounding box's) diagonal, and ``(du, dv)`` the centre's offset in those
    units (two parameters, zero at the start).  A strong wide-angle lens needs
    all three additions together (``docs/models.md``).
    """

    kind = "lens-free"
    summary = ("homography plus lens distortion k1, k2, k3, p1, p2 about a free distortion centre "
               "(15 parameters, refined in robot units)")
    param_names = H_NAMES + ["k1", "k2", "p1", "p2", "k3", "du", "dv"]
    n_dist = 7
    auto_candidate = False
    auto_min_pairs = None
    offset_start_pairs = None
    form_name = "lens-free"
    formula = ("f, cu, cv = distortion_norm; xd = (u - cu)/f - du; yd = (v - cv)/f - dv; "
               + UNDISTORT5 + "; xp = xp + du; yp = yp + dv; "
               "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
               "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently: cv2.undistortPoints with camera_matrix "
               "and distortion_coefficients, then plane_homography)")

    def opencv_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`LensModel.opencv_parts`, with OpenCV's five terms (k1, k2, p1, p2, k3): the model
        distorts about its fitted centre ``c + f (du, dv)``, which is K's, and its homography acts on
        the undistorted point shifted back by ``(du, dv)``."""
        f, cu, cv = (float(v) for v in self.state["distortion_norm"])
        H, (k1, k2, p1, p2, k3, du, dv) = split_params(self.params, 8)
        K = np.array([[f, 0.0, cu + f * du], [0.0, f, cv + f * dv], [0.0, 0.0, 1.0]])
        shift = np.array([[1.0, 0.0, du], [0.0, 1.0, dv], [0.0, 0.0, 1.0]])
        Hn = np.append(H, 1.0).reshape(3, 3)
        return K, np.array([k1, k2, p1, p2, k3]), denorm_matrix(self.state["xy_norm"]) @ Hn @ shift

    @classmethod
    def min_pairs(cls) -> int:
        # 15 parameters: on fewer than 12 pairs the centre trades against p1, p2 (docs/models.md)
        return 12

    @classmethod
    def pairs_reason(cls) -> str:
        return ("15 parameters: a homography, five distortion terms and the distortion centre, with "
                "redundancy to tell the centre from the tangential terms")

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked (``image_size`` if known)."""
        check_state(cls.kind, state, {}, {"image_size": 2})
        return super().from_state(params, state)

    @classmethod
    def _fit(cls, pairs: PointPairs, centre: Any = None, scale: Any = None, **options: Any) -> "LensModel":
        size = getattr(pairs, "image_size", None)
        if centre is None and scale is None and size is not None:
            scale, *centre = image_norm(size)
        model = super()._fit(pairs, centre, scale, **options)
        if size is not None:
            model.state["image_size"] = [int(size[0]), int(size[1])]
        return model

    def param_scale(self, pairs: PointPairs) -> np.ndarray:
        """:meth:`Model.param_scale`, except that the centre's offset, which moves nothing while
        the distortion is zero (the linear start), gets the scale 0.01 (about 1 % of the half
        diagonal, 10 px on a 1920 x 1080 image) there."""
        ps = super().param_scale(pairs)
        dead = ~np.isfinite(ps[-2:]) | (ps[-2:] > 1e100)
        ps[-2:] = np.where(dead, 0.01, ps[-2:])
        return ps

    def undistorted_pixels(self, uv: np.ndarray) -> np.ndarray:
        """As :meth:`LensModel.undistorted_pixels`, about the fitted centre with the five terms."""
        f, cu, cv = self.state["distortion_norm"]
        _, (k1, k2, p1, p2, k3, du, dv) = split_params(self.params, 8)
        x, y = undistort((uv[:, 0] - cu) / f - du, (uv[:, 1] - cv) / f - dv, k1, k2, k3, p1, p2)
        return np.column_stack([cu + f * (x + du), cv + f * (y + dv)])

    def undistorted_of(self, xy: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`LensModel.undistorted_of`, the homography's point shifted to the free centre."""
        x, y, depth = super().undistorted_of(xy, z)
        du, dv = self.params[-2:]
        return x - du, y - dv, depth

    def distortion(self) -> Distortion:
        """About the free centre ``c + f (du, dv)``: k1, k2, k3, p1, p2, and the homography's
        denominator of the undistorted point about the start's centre, ``(x + du, y + dv)``."""
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(self.params, 8)
        k1, k2, p1, p2, k3, du, dv = dist
        return Distortion((cu + f * du, cv + f * dv), (1.0 / f, 1.0 / f), (k1, k2, k3, p1, p2),
                          (H[6], H[7], 1.0 + H[6] * du + H[7] * dv))

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(params, 8)
        k1, k2, p1, p2, k3, du, dv = dist
        z0 = float(self.state.get("z0", 0.0))
        out = np.empty(params.shape[:-1] + (n, 3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for s in range(0, n, LENS_CHUNK):
                e = min(s + LENS_CHUNK, n)
                xd = (uv[s:e, 0] - cu) / f - du
                yd = (uv[s:e, 1] - cv) / f - dv
                x, y = undistort(xd, yd, k1, k2, k3, p1, p2)
                # the homography acts on the undistorted point about the start's centre
                out[..., s:e, 0], out[..., s:e, 1] = homography_xy(H, x + du, y + dv, self.state["xy_norm"])
                out[..., s:e, 2] = z0
        return out
