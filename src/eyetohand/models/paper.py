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
        lead = params.shape[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):       # singular M: inf/NaN, fitness inf
            Lt = _lt(params)
        n = uv.shape[0]
        R = (self.linear_features(uv, z) @ Lt.reshape(3, -1)).reshape(n, 3, -1).transpose(2, 0, 1)   # (K, N, 3)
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
