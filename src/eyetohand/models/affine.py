"""Affine model: pixel -> robot (x, y) at one working height, 6 parameters.

``[xn, yn] = A [un, vn, 1]`` in Hartley-normalised coordinates (pixels and
robot points each centred on their centroid and scaled to rms radius sqrt(2);
the two normalisations are kept in ``state``), solved by linear least squares
in (normalised) robot space.  Because both normalisations are similarities,
least squares in normalised robot space is least squares in robot units.

This module also holds the helpers the other planar models share: the
normalisations, the fast chunked forward and the single-height check.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError
from ..data.pairs import PointPairs
from .base import MinimalSampler, Model, check_state, planar_state
from .forms import JSON, LUT, OPENCV, OpenCVForm, floats, named, rows

#: points per chunk in the single-parameter-vector forward: temporaries stay in cache
CHUNK = 1 << 14


# --------------------------------------------------------------------------- shared helpers

def norm_state(pts: np.ndarray) -> list[float]:
    """Hartley normalisation of ``pts`` (N, 2) as ``[s, cx, cy]``: ``pn = s * (p - c)``."""
    return numerics.hartley(np.asarray(pts, dtype=float)[:, :2])


def apply_norm(ns: list[float], pts: np.ndarray) -> np.ndarray:
    """``s * (pts - c)`` for ``ns = [s, cx, cy]``, (N, 2)."""
    return ns[0] * (np.asarray(pts, dtype=float)[:, :2] - np.asarray(ns[1:3]))


def norm_matrix(ns: list[float]) -> np.ndarray:
    """The 3x3 matrix of ``pn = s * (p - c)``."""
    s, cx, cy = ns
    return np.array([[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]])


def denorm_matrix(ns: list[float]) -> np.ndarray:
    """The 3x3 matrix of ``p = pn / s + c`` (inverse of :func:`norm_matrix`)."""
    s, cx, cy = ns
    return np.array([[1.0 / s, 0.0, cx], [0.0, 1.0 / s, cy], [0.0, 0.0, 1.0]])


def check_rank(design: np.ndarray, kind: str, what: str, hint: str) -> float:
    """Condition number of ``design``; DegenerateError naming the rank when it is singular."""
    d = design.shape[1]
    rank = numerics.rank(design)
    if rank < d:
        raise DegenerateError(
            f"model {kind!r} cannot be determined from these pairs: its {d} {what} are linearly "
            f"dependent on them (rank {rank} of {d}); {hint}")
    return numerics.condition(design)


def lstsq_cond(D: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares solution of ``D @ c = rhs`` and the condition number of ``D``."""
    coef, _, _, sv = np.linalg.lstsq(D, rhs, rcond=None)
    return coef, float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


class PlanarFastForward(Model):
    """Forward shared by the planar models: ``_xy(params, u, v) -> (x, y)``
    vectorised over a leading batch.  One parameter vector: a projective map
    (affine, similarity, homography) on more than :data:`CHUNK` points goes
    through :func:`projective_fill` (OpenCV); anything else runs ``_xy`` over the
    points in cache-sized chunks, writing straight into the output."""

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        coefs = self._coefs(params)
        out = np.empty(params.shape[:-1] + (n, 3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            self._fill(coefs, uv, out)
        return out

    def _fill(self, coefs: Any, uv: np.ndarray, out: np.ndarray) -> None:
        n = uv.shape[0]
        z0 = float(self.state.get("z0", 0.0))
        if out.ndim == 2:
            # up to one chunk (the fits' pairs), the numpy code: the values the fits always had
            H = single_matrix(coefs) if n > CHUNK else None
            if H is not None:
                projective_fill(H, uv, out, z0, lambda u, v: self._xy(coefs, u, v))
                return
            for s in range(0, n, CHUNK):
                e = min(s + CHUNK, n)
                x, y = self._xy(coefs, np.ascontiguousarray(uv[s:e, 0]), np.ascontiguousarray(uv[s:e, 1]))
                out[s:e, 0] = x
                out[s:e, 1] = y
                out[s:e, 2] = z0                                # while the chunk is in cache
        else:
            x, y = self._xy(coefs, uv[:, 0], uv[:, 1])
            out[..., 0] = x
            out[..., 1] = y
            out[..., 2] = z0

    def _coefs(self, params: np.ndarray) -> Any:
        """Per-vector quantities computed once (shapes ``batch + (1,)``, or scalars)."""
        return params

    def _xy(self, coefs: Any, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class MatrixModel(PlanarFastForward):
    """A planar model whose map is one 3x3 pixel-to-robot matrix (:meth:`matrix`): affine, similarity,
    homography.  Its inverse is the inverse matrix's."""

    def matrix(self, params: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def _inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, str]:
        """``uv ~ M^-1 (x, y, 1)``; NaN where the robot point is on the image's vanishing line."""
        Minv = np.linalg.inv(self.matrix())
        q = xy @ Minv[:, :2].T + Minv[:, 2]                    # (N, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = q[:, :2] / q[:, 2:3]
        return np.where(np.isfinite(uv), uv, np.nan), "it is on the image's vanishing line (seen at infinity)"


def single_matrix(coefs: Any) -> np.ndarray | None:
    """The 3x3 pixel-to-robot matrix when ``coefs`` are the nine scalar entries of one projective
    map (what :func:`projective_coefs` returns for one parameter vector), else ``None``."""
    if isinstance(coefs, tuple) and len(coefs) == 9 and all(isinstance(c, float) for c in coefs):
        return np.array(coefs).reshape(3, 3)
    return None


def projective_fill(H: np.ndarray, uv: np.ndarray, out: np.ndarray, z0: float, xy: Any) -> None:
    """Fill ``out`` (N, 3) with ``(x, y) ~ H (u, v, 1)`` and ``z = z0`` by ``cv2.perspectiveTransform``.

    Parameters
    ----------
    H : (3, 3) ndarray
        Pixel-to-robot matrix.
    uv : (N, 2) ndarray
    out : (N, 3) ndarray, C-contiguous
    z0 : float
    xy : callable
        ``xy(u, v) -> (x, y)``, the numpy evaluation of the same map, for the points where
        OpenCV's result is not numpy's (below).

    OpenCV maps a cache-sized chunk at a time into a (chunk, 1, 2) buffer, which is copied
    (one complex number per point: one strided copy, not two) into the x, y columns of a
    (chunk, 3) buffer whose z column holds ``z0`` from the start; that buffer is then one
    contiguous copy into ``out``.  OpenCV writes (0, 0) where the projective denominator is
    NaN or ``|w| <= FLT_EPSILON`` (a NaN pixel, or a point near the horizon of the plane);
    those points, found by one comparison per chunk, get numpy's values, so the result is
    numpy's (the same arithmetic, to rounding) everywhere.
    """
    import cv2                      # here, not at import time: only mapping many points needs it

    n = uv.shape[0]
    if n == 0:
        return
    c = min(n, CHUNK)
    buf = np.empty((c, 1, 2))
    buf_c = buf.reshape(c, 2).view(np.complex128)[:, 0]
    rows = np.empty((c, 3))
    rows[:, 2] = z0
    rows_c = np.ndarray((c,), dtype=np.complex128, buffer=rows, strides=(rows.strides[0],))
    zero = np.empty(2 * c, dtype=bool)
    for s in range(0, n, c):
        e = min(s + c, n)
        m = e - s
        b = buf[:m]
        got = cv2.perspectiveTransform(np.ascontiguousarray(uv[s:e]).reshape(m, 1, 2), H, dst=b)
        if got is not b:                                      # pragma: no cover - OpenCV reallocated
            b[...] = got
        if np.equal(b.reshape(-1), 0.0, out=zero[:2 * m]).any():
            bad = np.flatnonzero(zero[0:2 * m:2] & zero[1:2 * m:2])
            if bad.size:
                x, y = xy(uv[s + bad, 0], uv[s + bad, 1])
                b[bad, 0, 0] = x
                b[bad, 0, 1] = y
        rows_c[:m] = buf_c[:m]
        out[s:e] = rows[:m]


def raw_matrix(Hn: np.ndarray, uv_ns: list[float], xy_ns: list[float]) -> np.ndarray:
    """Pixel-to-robot 3x3 matrices ``Tr^-1 Hn Tu`` for a batch ``Hn`` (..., 3, 3)."""
    return denorm_matrix(xy_ns) @ Hn @ norm_matrix(uv_ns)


def projective_coefs(H: np.ndarray) -> tuple:
    """Entries of a batch of 3x3 matrices as ``batch + (1,)`` arrays (scalars for one)."""
    if H.ndim == 2:
        return tuple(float(H[i, j]) for i in range(3) for j in range(3))
    return tuple(H[..., i, j, None] for i in range(3) for j in range(3))


def planar_flat_form(model: Any, projective: bool) -> dict[str, Any]:
    """The flat JSON form of a matrix model (affine, similarity, homography): the pixel-to-robot
    ``matrix`` (3x3, or its first two rows), the formula, and the model's own parameters with
    the normalisations they act between."""
    M = model.matrix()
    if projective:
        formula = ("w = M31*u + M32*v + M33; x = (M11*u + M12*v + M13) / w; y = (M21*u + M22*v + M23) / w; "
                   "z = z0; where Mij = matrix[i-1][j-1]")
    else:
        formula = "x = M11*u + M12*v + M13; y = M21*u + M22*v + M23; z = z0; where Mij = matrix[i-1][j-1]"
    return {"form": "projective" if projective else "affine", "matrix": rows(M if projective else M[:2]),
            "formula": formula, "params": named(model.names, model.params),
            "uv_norm": floats(model.state["uv_norm"]), "xy_norm": floats(model.state["xy_norm"]),
            "params_note": ("params: the model's own parameters, of the map between normalised pixels "
                            "un = uv_norm[0]*(u - uv_norm[1]), vn = uv_norm[0]*(v - uv_norm[2]) and normalised "
                            "robot points xn = xy_norm[0]*(x - xy_norm[1]), yn = xy_norm[0]*(y - xy_norm[2]); "
                            "matrix has the normalisations folded in")}


def affine_opencv_form(model: Any) -> OpenCVForm:
    """The OpenCV form of an affine map (affine, similarity): its 2x3 matrix for ``cv2.transform``."""
    return OpenCVForm({"pixel_to_robot": model.matrix()[:2].copy()},
                      f"{model.kind} (2x3): [x, y] = cv2.transform([[u, v]], pixel_to_robot); z is the node z")


# --------------------------------------------------------------------------- the model

def normalised_sampler(cls: type, pairs: PointPairs, k: int, solve: Any) -> MinimalSampler:
    """The minimal-sample solver of a planar matrix model: ``k`` pairs per sample, ``solve`` given
    the pixels and the robot points normalised as the model's own fit normalises them."""
    uvs, xys = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
    model = cls(np.zeros(len(cls.param_names)), {"uv_norm": uvs, "xy_norm": xys, "z0": 0.0})
    return MinimalSampler(model, k, apply_norm(uvs, pairs.uv), apply_norm(xys, pairs.xyz), solve, pairs)


class AffineModel(MatrixModel):
    """Affine map pixel -> robot (x, y) at one working height (6 parameters)."""

    kind = "affine"

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``uv_norm`` and ``xy_norm``."""
        check_state(cls.kind, state, {"uv_norm": 3, "xy_norm": 3}, None)
        return super().from_state(params, state)
    #: the fit is already the least-squares estimate in robot units
    fit_is_least_squares = True
    #: x and y are linear in the parameters: cross-validation by the hat matrix is exact
    linear_family = True
    summary = "affine pixel -> robot x, y at one height (6 parameters, linear least squares)"
    param_names = ["a11", "a12", "a13", "a21", "a22", "a23"]
    export_formats = (OPENCV, JSON, LUT)
    auto_candidate = True

    @classmethod
    def minimal_sampler(cls, pairs: PointPairs) -> MinimalSampler:
        """Three pairs per sample, the affine map solved exactly in normalised coordinates."""
        return normalised_sampler(cls, pairs, 3, _solve_samples)

    def opencv_form(self, z: float) -> OpenCVForm:
        """``pixel_to_robot`` (2x3) for ``cv2.transform``."""
        return affine_opencv_form(self)

    def flat_form(self) -> dict[str, Any]:
        return planar_flat_form(self, projective=False)

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "AffineModel":
        if options:
            raise TypeError(f"model 'affine' takes no options; got {', '.join(options)}")
        uvn_s, xyn_s = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
        un, xn = apply_norm(uvn_s, pairs.uv), apply_norm(xyn_s, pairs.xyz)
        D = np.column_stack([un, np.ones(len(un))])
        coef, cond = lstsq_cond(D, xn)                                  # (3, 2)
        state = planar_state(pairs)
        state.update({"uv_norm": uvn_s, "xy_norm": xyn_s, "condition_number": cond,
                      "solve": "linear least squares in normalised robot space"})
        return cls(coef.T.ravel(), state)

    def matrix(self, params: np.ndarray | None = None) -> np.ndarray:
        """Pixel-to-robot 3x3 matrices (..., 3, 3) (last row 0, 0, 1)."""
        p = self.params if params is None else np.asarray(params, dtype=float)
        Hn = np.zeros(p.shape[:-1] + (3, 3))
        Hn[..., :2, :] = p.reshape(p.shape[:-1] + (2, 3))
        Hn[..., 2, 2] = 1.0
        return raw_matrix(Hn, self.state["uv_norm"], self.state["xy_norm"])

    def _coefs(self, params: np.ndarray) -> Any:
        return projective_coefs(self.matrix(params))

    def linear_features(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``(u, v, 1)`` for every point, (N, 3)."""
        return np.column_stack([uv[:, 0], uv[:, 1], np.ones(len(uv))])

    def feature_coefs(self, params: np.ndarray) -> np.ndarray:
        """(..., 3, 3): columns x and y are rows 1-2 of :meth:`matrix`, column z is ``(0, 0, z0)``."""
        H = self.matrix(params)
        A = np.zeros(H.shape)
        A[..., :, :2] = np.swapaxes(H[..., :2, :], -1, -2)
        A[..., 2, 2] = float(self.state.get("z0", 0.0))
        return A

    def _xy(self, c: Any, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = c[0] * u
        x += c[1] * v
        x += c[2]
        y = c[3] * u
        y += c[4] * v
        y += c[5]
        return x, y


def _solve_samples(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Affine parameters (K, 6) through the three pairs of each sample (K, 3, 2), and which samples
    determine one (their pixels not on one line)."""
    K = src.shape[0]
    A = np.concatenate([src, np.ones((K, 3, 1))], axis=2)          # (K, 3, 3)
    ok = np.abs(np.linalg.det(A)) > 1e-9
    A[~ok] = np.eye(3)
    sol = np.linalg.solve(A, dst[..., :2])                         # (K, 3, 2)
    return np.swapaxes(sol, 1, 2).reshape(K, 6), ok
