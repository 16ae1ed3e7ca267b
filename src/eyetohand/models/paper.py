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

from .. import _jit
from ..errors import DegenerateError
from ..pairs import PointPairs
from .base import Model, normalisation, planar_state, register_model

NAMES = [f"b{r}{c}" for r in (1, 2, 3) for c in (1, 2, 3, 4)]


@register_model
class PaperModel(Model):
    """The paper's matrix B (12 parameters), eq. (8)-(13)."""

    kind = "paper"
    summary = "the paper's 3x4 matrix B, eq. (8)-(13): affine at one working height"
    param_names = NAMES
    single_height = False          # several heights: eq. (5)-(6) by DLT

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        super().check(pairs)
        if not pairs.is_coplanar() and len(pairs) < 6:
            # 2n > 11 of section V.1
            raise DegenerateError(
                f"model 'paper' with points at several heights solves eq. (5)-(6) for 11 unknowns and "
                f"needs 2n > 11, at least 6 pairs; got {len(pairs)}")

    @property
    def B(self) -> np.ndarray:
        """The 3x4 matrix B of eq. (8)."""
        return self.params.reshape(3, 4)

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

    def linear_form_fitness(self, params: np.ndarray, R: np.ndarray, Y: np.ndarray,
                            sse_perp: float) -> np.ndarray | None:
        """Fused quadratic-form fitness (compiled kernel when numba is installed, else ``None``)."""
        if not _JIT or params.ndim != 2 or R.shape[0] != 3:
            return None
        return _fitness_kernel(params, R, Y, sse_perp)

    def feature_coefs(self, params: np.ndarray) -> np.ndarray:
        """``L^T`` (..., 3, 3) of every parameter vector (a view with the batch innermost in
        memory); inf/NaN where ``M`` is singular (floating-point warnings are the caller's)."""
        params = np.asarray(params, dtype=float)
        if _JIT:                                            # (K, 9) from the kernel: already [k, j, r]
            return _lt_kernel(params.reshape(-1, 12), _C1, _C2, _C3, _C4).reshape(params.shape[:-1] + (3, 3))
        return _lt(params).reshape(3, 3, -1).transpose(2, 0, 1).reshape(params.shape[:-1] + (3, 3))


def _lt(params: np.ndarray) -> np.ndarray:
    # (9, K): row 3 j + r is L[r, j] for the K = prod(batch) parameter vectors (see forward), in
    # few operations on whole (., K) arrays: one gather of every factor, then products and sums
    # (the same arithmetic, in the same order, as the per-row form it replaced)
    P = params.reshape(-1, 12)
    if _JIT:
        return _lt_kernel(P, _C1, _C2, _C3, _C4).T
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

# Optional compiled _lt (eyetohand._jit): the same arithmetic in the same order, one loop over
# the K vectors instead of ~15 small array operations (same numbers).
_JIT = _jit.ENABLED

if _JIT:
    @_jit.kernel
    def _adjugate(P, k):                                                # pragma: no cover - compiled
        # for parameter vector k: the cofactors C[r, c] = M[r+1, c+1] M[r+2, c+2] - M[r+1, c+2]
        # M[r+2, c+1] (indices mod 3) of rows 0 and 1, the last column l of det * L (see _lt),
        # and det M, written out
        m00, m01, m02 = P[k, 0], P[k, 1], P[k, 2]
        m10, m11, m12 = P[k, 4], P[k, 5], P[k, 6]
        m20, m21, m22 = P[k, 8], P[k, 9], P[k, 10]
        c00 = m11 * m22 - m12 * m21
        c01 = m12 * m20 - m10 * m22
        c02 = m10 * m21 - m11 * m20
        c10 = m21 * m02 - m22 * m01
        c11 = m22 * m00 - m20 * m02
        c12 = m20 * m01 - m21 * m00
        c20 = m01 * m12 - m02 * m11
        c21 = m02 * m10 - m00 * m12
        c22 = m00 * m11 - m01 * m10
        det = m00 * c00 + m01 * c01
        det = det + m02 * c02
        a, b, c = 1.0 - P[k, 11], P[k, 3], P[k, 7]
        l0 = c20 * a - c00 * b - c10 * c
        l1 = c21 * a - c01 * b - c11 * c
        l2 = c22 * a - c02 * b - c12 * c
        return c00, c01, c02, c10, c11, c12, l0, l1, l2, det

    @_jit.kernel
    def _lt_kernel(P, C1, C2, C3, C4):                                  # pragma: no cover - compiled
        # (K, 9): the transpose of _lt's (9, K), i.e. L^T of every vector, row-major
        # (C1 .. C4 index the same factors as _adjugate; kept for the signature)
        K = P.shape[0]
        out = np.empty((K, 9))
        for k in range(K):
            c00, c01, c02, c10, c11, c12, l0, l1, l2, det = _adjugate(P, k)
            out[k, 0] = c00 / det
            out[k, 1] = c01 / det
            out[k, 2] = c02 / det
            out[k, 3] = c10 / det
            out[k, 4] = c11 / det
            out[k, 5] = c12 / det
            out[k, 6] = l0 / det
            out[k, 7] = l1 / det
            out[k, 8] = l2 / det
        return out

    @_jit.kernel
    def _fitness_kernel(P, R, Y, sse_perp):                             # pragma: no cover - compiled
        # sqrt(||R L^T - Y||^2 + sse_perp) per vector with L^T = adj / det as in _lt_kernel, the
        # division by det done once on the products (eq. (16) by the quadratic form)
        K = P.shape[0]
        out = np.empty(K)
        for k in range(K):
            c00, c01, c02, c10, c11, c12, l0, l1, l2, det = _adjugate(P, k)
            inv = 1.0 / det
            s = 0.0
            for i in range(3):
                r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
                d0 = (r0 * c00 + r1 * c10 + r2 * l0) * inv - Y[i, 0]
                d1 = (r0 * c01 + r1 * c11 + r2 * l1) * inv - Y[i, 1]
                d2 = (r0 * c02 + r1 * c12 + r2 * l2) * inv - Y[i, 2]
                s += d0 * d0 + d1 * d1 + d2 * d2
            f = np.sqrt(s + sse_perp)
            out[k] = f if f < np.inf else np.inf                        # NaN (det 0) -> inf
        return out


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
    from .multiheight import norm3_state, solve_dlt3     # here: keeps the registry's order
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
