"""The paper's 12-parameter model: matrix B of eq. (8)-(9), mapped by eq. (10)-(13).

Forward (robot to image), eq. (9)::

    u = b11 x + b12 y + b13 z + b14
    v = b21 x + b22 y + b23 z + b24
    1 = b31 x + b32 y + b33 z + b34

Inverse (image to robot), eq. (10)-(13): with ``M = B[:, :3]`` and
``P = (u - b14, v - b24, 1 - b34)``, ``R = M^-1 P``.  The parameter vector is
the paper's encoding ``[b11 .. b14, b21 .. b24, b31 .. b34]`` (section IV.B.1).

Estimation
----------
The paper derives B from the 3x4 projection A of eq. (2)-(7) by DLT with
``a34 = 1`` and then ``b_ij = a_ij / Z_c`` for a fixed camera distance Z_c.

* Points at two or more heights: the 11-unknown system of eq. (5)-(6) is
  solved by least squares on Hartley-normalised points (robot points centred
  and scaled to rms radius sqrt(3), pixels to sqrt(2)), denormalised, scaled to
  ``a34 = 1``, and divided by the mean depth ``Z_c = mean(a3 . X_i)``.
* All points at one height z0 (the paper's own data): eq. (5)-(6) have rank
  8, not 11 - the z column of A cannot be told from its constant column, and
  the projective row loses one more degree of freedom.  The well-posed
  problem that remains under the paper's own assumption of a constant Z_c is
  rows 1-2 of eq. (9) on the plane: ``u = b11 x + b12 y + c1`` and
  ``v = b21 x + b22 y + c2``, six unknowns solved by linear least squares in
  the image (normalised).  The unidentifiable entries are fixed by a gauge:
  ``b13 = b23 = 0``, ``b14 = c1``, ``b24 = c2``, ``b31 = b32 = 0``,
  ``b33 = 1/s`` and ``b34 = 1 - z0/s`` with ``s = max(|z0|, robot spread)``,
  so that row 3 of eq. (9) holds exactly for every point and eq. (13)
  returns z = z0.  Every gauge gives the same mapping.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import DegenerateError
from ..data.pairs import PointPairs
from .affine import AffineModel
from .base import HeightMode, Model, Sampling, height_groups, normalisation, planar_state
from .forms import JSON, LUT, OPENCV, OpenCVForm, rows
from .multiheight import MultiHeightModel, norm3_state, solve_dlt3

NAMES = [f"b{r}{c}" for r in (1, 2, 3) for c in (1, 2, 3, 4)]


class PaperModel(Model):
    """The paper's matrix B (12 parameters), eq. (8)-(13)."""

    kind = "paper"
    summary = "the paper's 3x4 matrix B, eq. (8)-(13): affine at one working height"
    param_names = NAMES
    #: one height: affine; several heights: eq. (5)-(6) by DLT, each pixel mapped to its own z
    height_mode = HeightMode.EITHER
    export_formats = (OPENCV, JSON, LUT)
    # not an automatic candidate: at one height its 12 parameters span the same family of maps as
    # the affine model's 6 (an affine map of the image onto the plane), so it would only duplicate it

    def __init__(self, params: Any, state: dict[str, Any] | None = None):
        super().__init__(params, state)
        # at one height the maps of eq. (10)-(13) are every affine map of the image onto the plane,
        # a linear space (cross-validation by the hat matrix is exact); at several, 3x4 projections
        self.linear_family = str(self.state.get("solve", "")).startswith("coplanar")

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        super().check(pairs)
        if not pairs.is_coplanar() and len(pairs) < 6:
            # 2n > 11 of section V.1
            raise DegenerateError(
                f"model 'paper' with points at several heights solves eq. (5)-(6) for 11 unknowns and "
                f"needs 2n > 11, at least 6 pairs; got {len(pairs)}")

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """Hypotheses by the affine map (three pairs each) at one height, by the 3x4 projection (six)
        at several."""
        return Sampling(MultiHeightModel) if len(height_groups(pairs)) > 1 else Sampling(AffineModel)

    @classmethod
    def same_family(cls, pairs: PointPairs) -> type[Model] | None:
        """At one height the maps of eq. (10)-(13) are the affine maps of the image onto the plane:
        the affine model (closed-form least squares) represents the same x, y maps."""
        if pairs.is_coplanar():
            return AffineModel
        return None

    @property
    def B(self) -> np.ndarray:
        """The 3x4 matrix B of eq. (8)."""
        return self.params.reshape(3, 4)

    def _inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, str]:
        """Rows 1-2 of eq. (9), the paper's own projection of a robot point: ``(u, v) = B[:2] (x, y, z, 1)``
        (at one height the inverse of the affine map eq. (10)-(13) is; at several, the pixel that
        eq. (10)-(13) maps to the point of the model's plane ``B[2] (x, y, z, 1) = 1`` seen there)."""
        B = self.B
        uv = xy @ B[:2, :2].T + np.outer(z, B[:2, 2]) + B[:2, 3]
        return uv, "the paper's matrix B is singular"

    def pixel_to_xyz(self) -> np.ndarray:
        """Eq. (10)-(13) as one matrix (3, 3): ``[x, y, z] = pixel_to_xyz [u, v, 1]``."""
        B = self.B
        P = np.array([[1.0, 0.0, -B[0, 3]], [0.0, 1.0, -B[1, 3]], [0.0, 0.0, 1.0 - B[2, 3]]])   # w - b4
        return np.linalg.solve(B[:, :3], P)

    def opencv_form(self, z: float) -> OpenCVForm:
        """B itself, and the map as ``pixel_to_xyz`` (3x3) for ``cv2.transform``."""
        return OpenCVForm({"B": self.B.copy(), "pixel_to_xyz": self.pixel_to_xyz()}, (
            "the matrix B of the paper (Huang & Liu, eq. 9): [u, v, 1] = B [x, y, z, 1]; a pixel maps by "
            "eq. (10)-(13): [x, y, z] = inv(B[:, 0:3]) ([u, v, 1] - B[:, 3]), which is "
            "[x, y, z] = cv2.transform([[u, v]], pixel_to_xyz) (3x3). B is not an OpenCV camera matrix"))

    def flat_form(self) -> dict[str, Any]:
        return {"form": "paper", "B": rows(self.B),
                "formula": ("Huang & Liu eq. (10)-(13): M = B[:, 0:3]; [x, y, z] = inv(M) ([u, v, 1] - B[:, 3]) "
                            "(B[i][j] row-major)")}

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "PaperModel":
        state = planar_state(pairs)
        if pairs.is_coplanar():
            b, cond = _fit_coplanar(pairs)
            state["solve"] = "coplanar: rows 1-2 of eq. (9) by least squares, gauge-fixed row 3"
        else:
            b, cond = _fit_dlt(pairs)
            state["solve"] = "eq. (5)-(6) by least squares (normalised), B = A / mean(Zc)"
        state["condition_number"] = cond
        return cls(b.ravel(), state)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        # eq. (11)-(13): R = M^-1 P with P = (u - b14, v - b24, 1 - b34) = w - b4, w = (u, v, 1),
        # so R = L w where L is M^-1 with its last column replaced by M^-1 (e3 - b4).  M^-1 is
        # the adjugate over the determinant, all nine cofactors of all K parameter vectors in a
        # few operations on (9, K) arrays; one matrix product (N, 3) @ (3, 3K) then maps every
        # point under every vector.  The (K, N, 3) result is a view with K innermost, which
        # keeps the population's residual sums fast.  (The fitness of 200 parameter vectors
        # is about 6x faster than with the batched einsum this replaced; same values to ~1e-16
        # relative; see docs/optimizer.md.)
        # One vector and many points: the same product a cache-sized chunk at a time, W's
        # chunk in a (chunk, 3) buffer whose column of ones is written once and whose (u, v) is
        # one strided copy (a complex number per point), the product written straight into the
        # output: no (N, 3) W.
        lead = params.shape[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):       # singular M: inf/NaN, fitness inf
            Lt = _lt(params)
        n = uv.shape[0]
        if params.ndim == 1 and n > 1 << 14:
            L = Lt.reshape(3, 3)
            out = np.empty((n, 3))
            chunk = 1 << 14
            W = np.empty((chunk, 3))
            W[:, 2] = 1.0
            W_uv = np.ndarray((chunk,), dtype=np.complex128, buffer=W, strides=(W.strides[0],))
            for s in range(0, n, chunk):
                e = min(s + chunk, n)
                W_uv[:e - s] = np.ascontiguousarray(uv[s:e], dtype=float).view(np.complex128)[:, 0]
                np.matmul(W[:e - s], L, out=out[s:e])
            return out
        k = Lt.shape[-1]
        R = (self.linear_features(uv, z) @ Lt.reshape(3, -1)).reshape(n, 3, k).transpose(2, 0, 1)   # (K, N, 3)
        return R.reshape(lead + (n, 3))

    def linear_features(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``w = (u, v, 1)`` for every point, (N, 3): ``R = L w`` (see :meth:`forward`)."""
        n = uv.shape[0]
        W = np.empty((n, 3))
        W[:, :2] = uv
        W[:, 2] = 1.0
        return W

    def feature_coefs(self, params: np.ndarray) -> np.ndarray:
        """``L^T`` (..., 3, 3) of every parameter vector (a view with the batch innermost in
        memory); inf/NaN where ``M`` is singular (floating-point warnings are the caller's)."""
        params = np.asarray(params, dtype=float)
        return _lt(params).reshape(3, 3, -1).transpose(2, 0, 1).reshape(params.shape[:-1] + (3, 3))

    def linear_form_fitness(self, params: np.ndarray, R: np.ndarray, Y: np.ndarray,
                            sse_perp: float) -> np.ndarray | None:
        """Eq. (16) by the quadratic form, ``sqrt(||R L^T - Y||^2 + sse_perp)``, for ``params``
        (K, 12) without forming ``L^T``: a few operations on (., K) arrays and one matrix product
        (see :func:`_linear_form_fitness`); ``inf`` where ``M`` is singular (floating-point
        warnings are the caller's).  ``None`` (the generic path) unless ``R`` is (3, 3)."""
        if params.ndim != 2 or R.shape != (3, 3) or Y.shape != (3, 3):
            return None
        return _linear_form_fitness(params, _fitness_weights(R, Y), sse_perp)


def _lt(params: np.ndarray) -> np.ndarray:
    # (9, K): row 3 j + r is L[r, j] for the K = prod(batch) parameter vectors (see forward), in
    # few operations on whole (., K) arrays: one gather of every factor, then products and sums
    # (the same arithmetic, in the same order, as the per-row form it replaced)
    P = params.reshape(-1, 12)
    K = P.shape[0]
    g = P.T.take(_GATHER, axis=0)                                   # (42, K)
    c = g[:36].reshape(4, 9, K)
    b = g[36:]                                                      # b11 b12 b13 b14 b24 b34
    cof = c[0] * c[1]                                               # (9, K): cofactor C[r, c] at 3 r + c
    cof -= c[2] * c[3]
    det = (b[0:3] * cof[0:3]).sum(axis=0)                           # b11 C11 + b12 C12 + b13 C13
    # M^-1[r, j] = C[j, r] / det, so row 3 j + r of L^T (column j of L) is cof[3 j + r];
    # the last column becomes M^-1[:, 2] (1 - b34) - M^-1[:, 0] b14 - M^-1[:, 1] b24
    last = cof[6:] * (1.0 - b[5])
    last -= cof[0:3] * b[3]
    last -= cof[3:6] * b[4]
    cof[6:] = last
    cof /= det
    return cof


def _cofactor_index(dr: int, dc: int) -> np.ndarray:
    # index into the flat B (12,) of M[r + dr, c + dc] (mod 3) for the nine (r, c) of M
    return np.array([4 * ((r + dr) % 3) + (c + dc) % 3 for r in range(3) for c in range(3)])


# cofactor C[r, c] = M[r+1, c+1] M[r+2, c+2] - M[r+1, c+2] M[r+2, c+1]  (indices mod 3)
_C1, _C2, _C3, _C4 = (_cofactor_index(1, 1), _cofactor_index(2, 2),
                      _cofactor_index(1, 2), _cofactor_index(2, 1))
# rows gathered by _lt: the four cofactor factors, b11 b12 b13, b14 b24 b34
_GATHER = np.concatenate([_C1, _C2, _C3, _C4, [0, 1, 2], [3, 7, 11]])


# --------------------------------------------------------------------------- fast fitness
# The quadratic form of eq. (16) (optimize.objective.LinearFormFitness) for this model, without
# the inverse.  With C[j, r] the cofactors of M (adj(M)[r, j] = C[j, r]), det = det M and
# T = [[1, 0, -b14], [0, 1, -b24], [0, 0, 1 - b34]] (so that P of eq. (11)-(13) is T w):
#
#     L = M^-1 T = N / det,   N = adj(M) T:  N[r, 0] = C[0, r],  N[r, 1] = C[1, r],
#                                            N[r, 2] = C[2, r] - sum_j C[j, r] b_j4,
#     R L^T - Y = E / det,    E[i, r] = sum_m R[i, m] N[r, m] - det Y[i, r],
#     det = sum_j C[j, 0] b_j1                                   (expansion along column 0).
#
# E and det are linear in the 12 cofactors C4[j, q] (q = 0 .. 3; q = 3 repeats C[j, 0]) and the
# 12 products Z[j, q] = C4[j, q] F[j, q] with F[j, q] = b_j4 (q < 3), b_j1 (q = 3): one matrix
# product W (10, 24) @ [C4; Z] (24, K), W built once from R and Y.  Same values as
# LinearFormFitness's generic path (R @ feature_coefs - Y) to ~1e-12 relative (tests/optimize/test_pso.py).

def _cofactor_factors(j: int, r: int) -> tuple[int, int, int, int]:
    # C[j, r] = M[j+1, r+1] M[j+2, r+2] - M[j+1, r+2] M[j+2, r+1] (mod 3) as a b - c d: flat indices
    j1, j2, r1, r2 = (j + 1) % 3, (j + 2) % 3, (r + 1) % 3, (r + 2) % 3
    return 4 * j1 + r1, 4 * j2 + r2, 4 * j1 + r2, 4 * j2 + r1


_JQ = [(j, q) for j in range(3) for q in range(4)]                 # row 4 j + q of C4 and of Z
_ABCD = np.array([_cofactor_factors(j, q % 3) for j, q in _JQ])     # (12, 4); q = 3 -> r = 0
# gathered rows: a, c | b, d (so that [a b; c d] is one product) | F
_FIT_GATHER = np.concatenate([_ABCD[:, 0], _ABCD[:, 2], _ABCD[:, 1], _ABCD[:, 3],
                              [4 * j + (3 if q < 3 else 0) for j, q in _JQ]])


def _linear_form_fitness(params: np.ndarray, W: np.ndarray, sse_perp: float) -> np.ndarray:
    # params (K, 12), W (10, 24) from _fitness_weights: (K,) fitness, inf where M is singular
    PT = params.T                                                  # (12, K); contiguous for F-ordered params
    g = PT.take(_FIT_GATHER, axis=0)                               # (60, K): a, c, b, d, F
    ab_cd = g[:24] * g[24:48]                                      # a b (12 rows), c d (12 rows)
    V = np.empty((24, PT.shape[1]))
    np.subtract(ab_cd[:12], ab_cd[12:], out=V[:12])                # C4
    np.multiply(V[:12], g[48:], out=V[12:])                        # Z = C4 F
    E = W @ V                                                      # (10, K): E (9 rows), det
    det = E[9]
    sq = E[:9]
    sq *= sq
    sse = sq.sum(axis=0)                                           # ||E||^2
    det *= det
    sse /= det                                                     # ||R L^T - Y||^2
    sse += sse_perp
    np.sqrt(sse, out=sse)                                          # eq. (16)
    return np.fmin(sse, np.inf, out=sse)                           # NaN (0/0) -> inf


def _weights(R: np.ndarray, Y: np.ndarray) -> np.ndarray:
    # W (10, 24) of _linear_form_fitness: rows 3 i + r are E[i, r], row 9 is det
    W = np.zeros((10, 24))
    for i in range(3):
        for r in range(3):
            row = W[3 * i + r]
            row[[r, 4 + r, 8 + r]] = R[i]                          # R[i, m] N[r, m], cofactor terms
            row[[12 + r, 16 + r, 20 + r]] = -R[i, 2]               # - R[i, 2] sum_j C[j, r] b_j4
            row[[15, 19, 23]] = -Y[i, r]                           # - det Y[i, r]
    W[9, [15, 19, 23]] = 1.0                                       # det = sum_j C[j, 0] b_j1
    return W


_WEIGHTS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _fitness_weights(R: np.ndarray, Y: np.ndarray) -> np.ndarray:
    # _weights(R, Y), kept for the few (R, Y) of the fitness callables in use (each calls with
    # the same two arrays every time; they are held here, so an id is not reused while cached)
    key = (id(R), id(Y))
    hit = _WEIGHTS.get(key)
    if hit is not None and hit[0] is R and hit[1] is Y:
        return hit[2]
    W = _weights(R, Y)
    if len(_WEIGHTS) >= 8:
        _WEIGHTS.pop(next(iter(_WEIGHTS)), None)
    _WEIGHTS[key] = (R, Y, W)
    return W


def _fit_coplanar(pairs: PointPairs) -> tuple[np.ndarray, float]:
    xy, uv = pairs.xyz[:, :2], pairs.uv
    T = normalisation(xy)
    S = normalisation(uv)
    xn = (T[:2, :2] @ xy.T).T + T[:2, 2]
    un = (S[:2, :2] @ uv.T).T + S[:2, 2]
    D = np.column_stack([xn, np.ones(len(xn))])                    # (N, 3)
    coef, *_ = np.linalg.lstsq(D, un, rcond=None)                  # (3, 2): un = D @ coef
    Hn = np.vstack([coef.T, [0.0, 0.0, 1.0]])                      # normalised affine 3x3
    H = np.linalg.inv(S) @ Hn @ T                                   # pixel = H [x, y, 1]
    z0 = float(np.mean(pairs.z))
    s = max(abs(z0), float(np.sqrt(np.mean(np.sum((xy - xy.mean(0)) ** 2, axis=1)))))
    B = np.array([
        [H[0, 0], H[0, 1], 0.0, H[0, 2]],
        [H[1, 0], H[1, 1], 0.0, H[1, 2]],
        [0.0, 0.0, 1.0 / s, 1.0 - z0 / s],
    ])
    return B, float(np.linalg.cond(D))


def _fit_dlt(pairs: PointPairs) -> tuple[np.ndarray, float]:
    # eq. (5): the homogeneous form of the 2n equations (4), solved by SVD in normalised
    # coordinates (the multi-height models' 3-D DLT), then denormalised
    xyz, uv = pairs.xyz, pairs.uv
    s3, *c = norm3_state(xyz)
    T3 = np.diag([s3, s3, s3, 1.0])
    T3[:3, 3] = -s3 * np.asarray(c)
    S = normalisation(uv)
    un = (S[:2, :2] @ uv.T).T + S[:2, 2]
    pn, cond = solve_dlt3(un, s3 * (xyz - np.asarray(c)), "paper", pairs)
    A = np.linalg.inv(S) @ pn.reshape(3, 4) @ T3
    A = A / A[2, 3]                                                 # a34 = 1, as in eq. (5)
    Zc = np.column_stack([xyz, np.ones(len(xyz))]) @ A[2]
    B = A / float(np.mean(Zc))                                      # b_ij = a_ij / Zc, eq. (8)
    return B, cond
