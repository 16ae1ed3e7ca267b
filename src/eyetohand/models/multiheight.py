"""Multi-height models: a full 3x4 projection, mapping pixels at any height z.

``multiheight`` (11 parameters), ``multiheight-k1`` (12: the same plus one
radial distortion coefficient) and ``multiheight-lens`` (15: Brown-Conrady
k1, k2, p1, p2 as in :mod:`eyetohand.models.lens`).

The camera is ``pn ~ Pn [Xn, 1]`` between normalised pixels ``pn`` (pixels
about the bounding-box centre divided by half its diagonal, then undistorted
for the models with distortion) and Hartley-normalised robot points ``Xn = s (X -
c)`` (centroid 0, rms radius sqrt(3)); ``Pn[2, 3] = 1`` (the depth of the
robot centroid, never zero for a point in view).  Mapping pixel ``uv`` at
height ``z`` intersects its back-projected ray with the plane robot-z = z:
two linear equations in x, y, solved in closed form for every point and
parameter vector at once.

Estimation: normalised DLT on the 3-D robot points (at least 6 pairs, with
at least 2 of them at a second height), then least squares in robot units
(x, y residuals; z is the given height).  Mapping outside the calibrated
heights (more than 5 % of their range beyond either end) is a MappingError.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError
from ..data.pairs import PointPairs, check_count, check_geometry
from .affine import CHUNK, norm_matrix
from .base import HeightMode, MinimalSampler, Model, Sampling, check_several_heights, check_state, height_groups
from .forms import JSON, LENS_APPLY, LUT, OPENCV, UNDISTORT, OpenCVForm, floats, named
from .distortion import Distortion, DistortionDomain, radial_undistort, undistort
from .lens import DIST_NAMES, LENS_CHUNK, distortion_state, five, full_distortion, split_params

P_NAMES = [f"p{r}{c}" for r in (1, 2, 3) for c in (1, 2, 3, 4)][:11]


def norm3_state(xyz: np.ndarray) -> list[float]:
    """``[s, cx, cy, cz]`` with ``Xn = s (X - c)``, centroid 0 and rms radius sqrt(3)."""
    return numerics.hartley(xyz)


def solve_dlt3(pn: np.ndarray, Xn: np.ndarray, kind: str, pairs: PointPairs) -> tuple[np.ndarray, float]:
    """Normalised 3x4 projection (``Pn[2,3] = 1``) of ``pn ~ Pn [Xn, 1]`` and its condition number,
    by :func:`eyetohand.core.numerics.dlt_solve`; DegenerateError when the pairs do not determine it."""
    p, ok, cond = numerics.dlt_solve(numerics.dlt_system(Xn, pn))
    if not ok:
        hs = height_groups(pairs)
        counts = np.bincount(np.abs(pairs.z[:, None] - hs[None, :]).argmin(axis=1), minlength=len(hs))
        raise DegenerateError(
            f"model {kind!r} cannot be determined from these pairs: the 3x4 projection has more than one "
            f"solution (pairs per height: {', '.join(f'z = {h:g}: {c}' for h, c in zip(hs, counts))}); "
            "it needs at least 4 pairs not on one line at one height and 2 more at another")
    if not np.isfinite(p).all():
        raise DegenerateError(f"model {kind!r}: the robot centroid projects to infinity; "
                              "the pairs do not come from one camera")
    return p, float(cond)


class _MultiHeight(DistortionDomain, Model):

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``distortion_norm``, ``xyz_norm`` and the heights ``z_range``."""
        check_state(cls.kind, state, {"distortion_norm": 3, "xyz_norm": 4, "z_range": 2}, {"heights": "numbers"})
        return super().from_state(params, state)
    height_mode = HeightMode.SEVERAL
    auto_candidate = True
    #: the DLT is algebraic (and sets any distortion to zero): the fit pipeline refines it
    needs_refinement = True
    fit_is_least_squares = True
    #: distortion coefficients estimated (the first n of k1, k2, p1, p2; the rest are zero)
    n_dist: int = 0

    export_formats = (OPENCV, JSON, LUT)

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """Hypotheses from six pairs each, by the 3x4 projection."""
        return Sampling(MultiHeightModel)

    @classmethod
    def min_pairs(cls) -> int:
        return {0: 6, 1: 7, 4: 8}[cls.n_dist]

    @classmethod
    def pairs_reason(cls) -> str:
        return {0: "11 parameters of a 3x4 projection, 2 equations per pair",
                1: "12 parameters: a 3x4 projection and one radial distortion coefficient",
                4: "15 parameters: a 3x4 projection and four distortion coefficients"}[cls.n_dist]

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        check_count(pairs, cls.kind, cls.min_pairs(), cls.pairs_reason())
        check_several_heights(pairs, cls.kind)
        check_geometry(pairs, cls.kind, cls.min_pairs())
        ds = distortion_state(pairs.uv)
        pn = (pairs.uv - ds[1:]) / ds[0]
        n3 = norm3_state(pairs.xyz)
        solve_dlt3(pn, n3[0] * (pairs.xyz - n3[1:]), cls.kind, pairs)

    @classmethod
    def _fit(cls, pairs: PointPairs, centre: Any = None, scale: Any = None, **options: Any) -> "_MultiHeight":
        """The linear start: the normalised DLT on the 3-D robot points (the fit pipeline,
        :func:`eyetohand.fitting.pipeline.fit_model`, refines it by least squares in robot units)."""
        if options:
            raise TypeError(f"model {cls.kind!r} takes the options centre, scale; got {', '.join(options)}")
        ds = distortion_state(pairs.uv, centre, scale)
        n3 = norm3_state(pairs.xyz)
        pn = (pairs.uv - ds[1:]) / ds[0]
        P, cond = solve_dlt3(pn, n3[0] * (pairs.xyz - n3[1:]), cls.kind, pairs)
        zlo, zhi = float(pairs.z.min()), float(pairs.z.max())
        state = {"distortion_norm": ds, "xyz_norm": n3, "z_range": [zlo, zhi],
                 "z_tol": 0.05 * (zhi - zlo), "condition_number": cond,
                 "heights": [float(h) for h in height_groups(pairs)],
                 "solve": "normalised DLT on 3-D robot points, then least squares in robot units"}
        params = np.concatenate([P[:11], np.zeros(cls.n_dist)])
        return cls(params, state)

    # ---------------------------------------------------------------- export forms
    def plane_parts(self, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K (3, 3), distortion (k1, k2, p1, p2), homography (3, 3) of the plane robot-z = ``z`` from
        undistorted normalised pixels to robot x, y): ``cv2.undistortPoints`` with K and the
        distortion, then the homography, map a pixel at that height.  K is the pixel normalisation
        (bounding-box centre and half diagonal), not a calibrated focal length."""
        f, cu, cv = (float(v) for v in self.state["distortion_norm"])
        s3, cx, cy, cz = (float(v) for v in self.state["xyz_norm"])
        K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
        P, dist = split_params(self.params, 11)
        P = np.append(P, 1.0).reshape(3, 4)
        zn = s3 * (z - cz)
        G = np.column_stack([P[:, 0], P[:, 1], P[:, 2] * zn + P[:, 3]])     # pn ~ G [xn, yn, 1]
        D = np.array([[1.0 / s3, 0.0, cx], [0.0, 1.0 / s3, cy], [0.0, 0.0, 1.0]])
        return K, np.array(full_distortion(dist)), D @ np.linalg.inv(G)

    def opencv_form(self, z: float) -> OpenCVForm:
        """At the plane robot-z = ``z``: one homography of the pixels without distortion, else
        the lens form (:meth:`plane_parts`)."""
        K, dist, H = self.plane_parts(z)
        if self.n_dist == 0:
            return OpenCVForm({"pixel_to_robot": H @ norm_matrix([1.0 / K[0, 0], K[0, 2], K[1, 2]])},
                              f"homography of the plane z = {z:g}: [x, y] = cv2.perspectiveTransform([[u, v]], "
                              "pixel_to_robot)")
        return OpenCVForm({"camera_matrix": K, "distortion_coefficients": dist[None, :], "plane_homography": H},
                          f"at the plane z = {z:g} only: " + LENS_APPLY + ". camera_matrix is the pixel "
                          "normalisation of the model, not a calibrated focal length")

    def flat_form(self) -> dict[str, Any]:
        """The 3x4 projection's entries (``p34 = 1``), the distortion (absent terms 0), the
        normalisations and the formula of the ray-plane intersection at the point's height."""
        params = named(self.names, self.params)
        params["p34"] = 1.0
        for name in DIST_NAMES:
            params.setdefault(name, 0.0)
        return {"form": "multiheight", "params": params,
                "distortion_norm": floats(self.state["distortion_norm"]), "xyz_norm": floats(self.state["xyz_norm"]),
                "formula": ("f, cu, cv = distortion_norm; xd = (u - cu)/f; yd = (v - cv)/f; " + UNDISTORT + " "
                            "(xp, yp = xd, yd when k1 = k2 = p1 = p2 = 0); s, cx, cy, cz = xyz_norm; "
                            "zn = s*(z - cz) for the height z of the point; solve for xn, yn: "
                            "(p11 - xp*p31)*xn + (p12 - xp*p32)*yn = (xp*p33 - p13)*zn + xp*p34 - p14 and "
                            "(p21 - yp*p31)*xn + (p22 - yp*p32)*yn = (yp*p33 - p23)*zn + yp*p34 - p24; "
                            "x = xn/s + cx; y = yn/s + cy; z as given (inside z_range)")}

    def undistorted_of(self, xy: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The 3x4 projection of the normalised robot points at their heights: ``pn ~ Pn (Xn, 1)``, its
        depth the third row (1 at the robot centroid)."""
        P, _ = split_params(self.params, 11)
        Pn = np.append(P, 1.0).reshape(3, 4)
        s3, cx, cy, cz = self.state["xyz_norm"]
        Xn = s3 * (np.column_stack([xy, z]) - [cx, cy, cz])
        q = Xn @ Pn[:, :3].T + Pn[:, 3]
        return q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], q[:, 2]

    def distortion(self) -> Distortion:
        """The pixels normalised by ``distortion_norm``, the distortion terms (none for
        ``multiheight``), and the projection's horizon: ``l . (pu, pv, 1)`` with ``l`` the cross
        product of the columns of robot x and y, scaled to 1 at the robot centroid's image."""
        f, cu, cv = self.state["distortion_norm"]
        P, dist = split_params(self.params, 11)
        k1, k2, p1, p2 = full_distortion(dist)
        line = horizon_line((P[0], P[4], P[8]), (P[1], P[5], P[9]), (P[3], P[7], 1.0))
        return Distortion((cu, cv), (1.0 / f, 1.0 / f), (k1, k2, 0.0, p1, p2), line, radial_path=self.n_dist == 1)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        # one vector and more than one chunk of points: numpy
        # chunks (Newton on one unknown per point when the lens is radial); up to one chunk (the
        # fits) the plain numpy code, so fitted values do not depend on the path
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        z = np.broadcast_to(np.asarray(z, dtype=float), (uv.shape[0],))
        n = uv.shape[0]
        out = np.empty(params.shape[:-1] + (n, 3))
        P, dist = split_params(params, 11)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if params.ndim == 1:
                radial = n > CHUNK and self.n_dist == 1
                chunk = LENS_CHUNK if self.n_dist else CHUNK
                for s in range(0, n, chunk):
                    e = min(s + chunk, n)
                    out[s:e, 0], out[s:e, 1] = self._xy(P, dist, uv[s:e], z[s:e], radial)
                    out[s:e, 2] = z[s:e]                      # while the chunk is in cache
            else:
                out[..., 0], out[..., 1] = self._xy(P, dist, uv, z)
                out[..., 2] = z
        return out

    def _xy(self, P, dist, uv, z, radial=False):
        """Robot x, y (each ``batch + (N,)``) of pixels ``uv`` (N, 2) at heights ``z`` (N,);
        ``radial``: one scalar vector whose lens is radial (k1 only), undistorted by
        :func:`radial_undistort`."""
        f, cu, cv = self.state["distortion_norm"]
        s3, cx, cy, cz = self.state["xyz_norm"]
        pu = (uv[:, 0] - cu) / f
        pv = (uv[:, 1] - cv) / f
        if radial:
            pu, pv = radial_undistort(pu, pv, dist[0], 0.0)
        elif self.n_dist:
            pu, pv = undistort(pu, pv, *five(dist))
        zn = s3 * (z - cz)
        p11, p12, p13, p14, p21, p22, p23, p24, p31, p32, p33 = P
        # (row1 - pu row3) . X = 0 and (row2 - pv row3) . X = 0, unknowns xn, yn
        a11 = p11 - pu * p31
        a12 = p12 - pu * p32
        b1 = (pu * p33 - p13) * zn + (pu - p14)
        a21 = p21 - pv * p31
        a22 = p22 - pv * p32
        b2 = (pv * p33 - p23) * zn + (pv - p24)
        k = 1.0 / (s3 * (a11 * a22 - a12 * a21))
        return (b1 * a22 - a12 * b2) * k + cx, (a11 * b2 - a21 * b1) * k + cy



def horizon_line(d1: Any, d2: Any, ref: Any) -> tuple[float, float, float] | None:
    """The horizon of a projection whose image of robot point ``X`` is ``(q, 1) ~ d1 x + d2 y + ...``:
    ``l = d1 x d2`` (``d1``, ``d2`` the camera-frame directions of robot x and y), scaled so that
    ``l . ref = 1`` for the camera-frame point ``ref`` (3,) of the calibrated centre.  Then ``l . (q, 1)``
    is the calibrated centre's depth over the depth of what pixel ``q`` sees on the robot plane
    (``c / Z`` with ``c = l . X_cam`` the same for every point of the plane), negative behind the
    camera.  None when the centre itself is on the horizon (a degenerate projection)."""
    l = np.cross(np.asarray(d1, dtype=float), np.asarray(d2, dtype=float))
    ref = np.asarray(ref, dtype=float)
    q = l @ (ref / ref[2])
    if not (np.isfinite(q) and abs(q) > 0):
        return None
    return tuple(float(v) for v in l / q)


class MultiHeightModel(_MultiHeight):
    """3x4 projection from pairs at two or more heights (11 parameters)."""

    kind = "multiheight"
    summary = "3x4 projection from pairs at two or more heights; maps at any calibrated z (11 parameters)"
    param_names = P_NAMES
    #: the first model the tool offset at several heights is refined with from a zero start
    offset_start_pairs = 0

    @classmethod
    def minimal_sampler(cls, pairs: PointPairs) -> MinimalSampler:
        """Six pairs per sample (at several heights), the normalised DLT of the 3x4 projection of each."""
        ds, n3 = distortion_state(pairs.uv), norm3_state(pairs.xyz)
        model = cls(np.zeros(11), {"distortion_norm": ds, "xyz_norm": n3})
        return MinimalSampler(model, 6, (pairs.uv - ds[1:]) / ds[0], n3[0] * (pairs.xyz - n3[1:]),
                              _solve_samples, pairs)


class MultiHeightLensModel(_MultiHeight):
    """3x4 projection with lens distortion k1, k2, p1, p2 (15 parameters)."""

    kind = "multiheight-lens"
    summary = "3x4 projection plus lens distortion, pairs at two or more heights (15 parameters)"
    param_names = P_NAMES + DIST_NAMES
    n_dist = 4


class MultiHeightRadialModel(_MultiHeight):
    """3x4 projection with one radial distortion coefficient k1 (12 parameters)."""

    kind = "multiheight-k1"
    summary = "3x4 projection plus radial distortion k1, pairs at two or more heights (12 parameters)"
    param_names = P_NAMES + DIST_NAMES[:1]
    n_dist = 1
    #: the tool offset at several heights refined with the 3x4 projection from zero is refined on with
    #: this model from 12 pairs
    offset_start_pairs = 12


def _solve_samples(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised 3x4 projections (K, 11) of the six pairs of each sample (pixels ``src``, robot
    points ``dst``)."""
    p, ok, _ = numerics.dlt_solve(numerics.dlt_system(dst, src))              # (K, 12)
    return p[:, :11], ok
