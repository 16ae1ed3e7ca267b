"""The numerical core below the models: steps, Jacobians, rank, hat matrices and the DLT.

Every part of the package that differentiates a mapping, decides a rank or
solves a DLT system calls these functions; none of them knows what a model
is.  A mapping is given as a callable ``f(P) -> (..., N, 3)`` of a batch of
parameter vectors ``P`` (..., D) (a bound :meth:`Model.forward`), so one call
evaluates every perturbed vector of a Jacobian, or every fold of a
cross-validation, at once.

One tolerance decides every rank: singular values at or below :data:`RTOL`
times the largest are zero.  Central differences of a well-scaled mapping
(steps from :func:`fd_steps`) leave about 1e-10 of the largest singular value
in an exact null direction (the paper model's gauge freedom), and the
condition numbers of the normalised design and DLT matrices the models solve
stay far below 1e8 for any pairs that determine them, so one threshold
serves both.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

#: singular values at or below RTOL times the largest count as zero (rank, pseudo-inverse, DLT)
RTOL = 1e-8
#: central-difference step: moves the mapped points by this fraction of their rms radius
FD_STEP = 1e-6

Mapping = Callable[[np.ndarray], np.ndarray]


# --------------------------------------------------------------------------- sizes and steps

def rms_radius(pts: np.ndarray) -> float:
    """Root-mean-square distance of ``pts`` (N, k) from their centroid (0 for one point)."""
    pts = np.asarray(pts, dtype=float)
    c = pts - pts.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(c * c, axis=1))))


def param_scale(f: Mapping, p: np.ndarray) -> np.ndarray:
    """Typical size of a meaningful change of each parameter (D,).

    The step that moves the mapped points by about one robot unit rms: the
    inverse of the rms sensitivity of the mapping to each parameter, from
    central differences with a step relative to the parameter itself
    (``1e-6 * max(|p|, 1e-6)``).  A parameter the mapping does not depend on
    gets a huge (but finite) scale.
    """
    p = np.asarray(p, dtype=float)
    h = 1e-6 * np.maximum(np.abs(p), 1e-6)
    J = central_jacobian(f, p, h)                                      # (N, 3, D)
    sens = np.sqrt(np.mean(np.sum(J * J, axis=1), axis=0))             # robot units per unit parameter
    with np.errstate(divide="ignore"):
        return 1.0 / np.maximum(np.where(np.isfinite(sens), sens, 0.0), 1e-300)


def fd_steps(f: Mapping, p: np.ndarray, spread: float, scale: np.ndarray | None = None) -> np.ndarray:
    """Central-difference steps (D,): each moves the mapped points by about
    ``FD_STEP * spread`` robot units (``spread``: the rms radius of the robot
    points; ``scale``: :func:`param_scale` if already known); parameters
    without a usable scale get ``1e-8 * max(|p|, 1)``."""
    p = np.asarray(p, dtype=float)
    h = FD_STEP * (spread if spread > 0 else 1.0) * (param_scale(f, p) if scale is None else scale)
    bad = ~np.isfinite(h) | (h <= 0)
    return np.where(bad, 1e-8 * np.maximum(np.abs(p), 1.0), h)


def central_jacobian(f: Mapping, p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of a batched mapping, every perturbation in one call.

    Parameters
    ----------
    f : callable
        ``f(P)`` maps parameter vectors ``P`` (..., D) to points (..., N, k).
    p : (..., D) ndarray
        Where to differentiate: one vector, or a batch (e.g. one per fold).
    h : (D,) ndarray
        Step of each parameter.

    Returns
    -------
    (..., N, k, D) ndarray
        ``d f(p)[..., n, c] / d p[d]``.
    """
    p = np.asarray(p, dtype=float)
    D = p.shape[-1]
    E = np.diag(h)
    P = np.concatenate([p[..., None, :] + E, p[..., None, :] - E], axis=-2)   # (..., 2D, D)
    with np.errstate(all="ignore"):
        out = f(P)                                                      # (..., 2D, N, k)
    d = (out[..., :D, :, :] - out[..., D:, :, :]) / (2.0 * h[:, None, None])
    return np.moveaxis(d, -3, -1)


# --------------------------------------------------------------------------- rank, pseudo-inverse, hat matrix

def rank_basis(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin SVD of ``A`` (m, D) cut to its numerical rank (:data:`RTOL`).

    Returns
    -------
    U : (m, r) ndarray
    s : (r,) ndarray
    Vt : (r, D) ndarray
        ``A ~= U diag(s) Vt`` with the ``r`` singular values above ``RTOL * s_max``.
    """
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    keep = s > RTOL * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, dtype=bool)
    return U[:, keep], s[keep], Vt[keep]


def rank(A: np.ndarray) -> int:
    """Numerical rank of ``A`` (m, D) (:data:`RTOL`)."""
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > RTOL * s[0])) if s.size and s[0] > 0 else 0


def pinv(A: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of ``A`` (..., m, D) with the one tolerance :data:`RTOL`."""
    return np.linalg.pinv(A, rcond=RTOL)


def condition(A: np.ndarray) -> float:
    """Ratio of the largest to the smallest singular value of ``A`` (inf when rank-deficient)."""
    s = np.linalg.svd(A, compute_uv=False)
    return float(s[0] / s[-1]) if s.size and s[-1] > RTOL * s[0] else float("inf")


def hat_blocks(J: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Leverage blocks of a least-squares fit with Jacobian ``J`` (N, q, D).

    ``H = J_fit (J_fit^T J_fit)^+ J_fit^T`` over the pairs ``rows`` (bool (N,),
    default all) that the fit uses; returned are the (N, q, q) blocks
    ``J_i (J_fit^T J_fit)^+ J_i^T`` of every pair (fitted or not) and the rank.
    For a pair in the fit this is its diagonal block of the hat matrix.
    """
    N, q, D = J.shape
    Jf = J if rows is None else J[rows]
    _, s, Vt = rank_basis(Jf.reshape(-1, D))
    Z = J @ (Vt.T / s)                                                  # (N, q, r)
    return Z @ np.swapaxes(Z, 1, 2), int(s.size)


def held_out_residuals(J: np.ndarray, r: np.ndarray, folds: list[np.ndarray]) -> np.ndarray:
    """Exact held-out residuals of a fit that is linear in its parameters.

    For a least-squares fit whose residuals are affine in the parameters with
    Jacobian ``J`` (N, q, D) and residuals ``r`` (N, q) at the fit on all
    pairs, the residual of the pairs in fold ``f`` under the fit to all the
    others is ``(I - H_ff)^-1 r_f`` (``H`` the hat matrix; for leave-one-out
    ``e_i / (1 - h_ii)`` in the scalar case).  No refit is made.

    Returns
    -------
    (N, q) ndarray
        Held-out residual of every pair in some fold (NaN elsewhere).
    """
    N, q, D = J.shape
    _, s, Vt = rank_basis(J.reshape(-1, D))
    Z = (J @ (Vt.T / s)).reshape(N * q, -1)                             # rows of an orthonormal basis
    out = np.full((N, q), np.nan)
    if all(len(f) == 1 for f in folds):                                 # leave-one-out: (N, q, q) at once
        idx = np.concatenate(folds)
        Zi = Z.reshape(N, q, -1)[idx]
        A = np.eye(q) - Zi @ np.swapaxes(Zi, 1, 2)
        with np.errstate(all="ignore"):
            out[idx] = np.linalg.solve(A, r[idx][..., None])[..., 0]
        return out
    for f in folds:
        sel = (f[:, None] * q + np.arange(q)).ravel()
        A = np.eye(sel.size) - Z[sel] @ Z[sel].T
        with np.errstate(all="ignore"):
            out[f] = np.linalg.solve(A, r[f].ravel()).reshape(-1, q)
    return out


# --------------------------------------------------------------------------- normalisation and DLT

def hartley(pts: np.ndarray) -> list[float]:
    """Hartley normalisation ``[s, c_1, ..., c_k]`` of ``pts`` (N, k): ``pn = s (p - c)`` has
    centroid 0 and rms radius ``sqrt(k)``."""
    pts = np.asarray(pts, dtype=float)
    c = pts.mean(axis=0)
    r = rms_radius(pts)
    return [float(np.sqrt(pts.shape[1]) / r) if r > 0 else 1.0, *map(float, c)]


def dlt_system(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The DLT system ``G h = 0`` of ``dst ~ H src`` (Hartley & Zisserman, alg. 4.1).

    Parameters
    ----------
    src : (..., N, m) ndarray
        Source points (m = 2 for a homography, 3 for a 3x4 projection).
    dst : (..., N, 2) ndarray
        Their images.

    Returns
    -------
    (..., 2N, 3 (m + 1)) ndarray
        Rows ``[s, 0, -x s]`` and ``[0, s, -y s]`` for ``s = (src, 1)``; the
        unknowns are the rows of the (3, m + 1) matrix ``H``, row by row.
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    lead, n, m = src.shape[:-2], src.shape[-2], src.shape[-1]
    w = m + 1
    s1 = np.concatenate([src, np.ones(lead + (n, 1))], axis=-1)        # (..., N, m+1)
    G = np.zeros(lead + (2 * n, 3 * w))
    G[..., 0::2, 0:w] = s1
    G[..., 0::2, 2 * w:] = -dst[..., :1] * s1
    G[..., 1::2, w:2 * w] = s1
    G[..., 1::2, 2 * w:] = -dst[..., 1:2] * s1
    return G


def dlt_solve(G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Null vector of DLT systems ``G`` (..., R, C), scaled to a last entry of 1.

    For a batch of minimal samples (``R = C - 1`` equations, ``G.ndim > 2``)
    each system is solved directly with the last unknown fixed to 1 (exact for
    a sample in general position, and an order of magnitude faster than an
    SVD; a degenerate sample gives a meaningless hypothesis, which the caller's
    scoring discards); otherwise the right singular vector of the smallest
    singular value (total least squares), with the rank test.

    Returns
    -------
    h : (..., C) ndarray
        The solution with ``h[..., -1] = 1``; NaN where the last entry of the
        null vector is zero (the point that it normalises maps to infinity).
    ok : (...) bool ndarray
        The null space is one-dimensional: second-smallest singular value
        above :data:`RTOL` of the largest (for minimal samples: the direct
        solve is finite).
    cond : (...) ndarray
        Largest over second-smallest singular value (NaN for minimal samples).
    """
    G = np.asarray(G, dtype=float)
    R, C = G.shape[-2:]
    lead = G.shape[:-2]
    with np.errstate(all="ignore"):
        if R == C - 1 and G.ndim > 2:
            try:
                x = np.linalg.solve(G[..., :C - 1], -G[..., C - 1:])[..., 0]
            except np.linalg.LinAlgError:                               # an exactly singular sample
                return dlt_solve(np.concatenate([G, np.zeros(lead + (1, C))], axis=-2))
            h = np.concatenate([x, np.ones(lead + (1,))], axis=-1)
            ok = np.isfinite(h).all(axis=-1)
            return np.where(ok[..., None], h, np.nan), ok, np.full(lead, np.nan)
        if R < C:                                                       # keep the null space in the thin SVD
            G = np.concatenate([G, np.zeros(lead + (C - R, C))], axis=-2)
        _, sv, vt = np.linalg.svd(G, full_matrices=False)
        v = vt[..., -1, :]
        last = v[..., -1]
        ok = sv[..., -2] > RTOL * sv[..., 0]
        finite = np.abs(last) > 1e-12 * np.abs(v).max(axis=-1)
        h = v / np.where(finite, last, np.nan)[..., None]
        cond = sv[..., 0] / sv[..., -2]
    return h, ok, cond
