"""The fitness of eq. (16), evaluated for a whole population at once.

Two ways to compute the same number:

* :func:`fitness` - the direct path: map every pair under every parameter
  vector with ``model.forward`` and sum the squared residuals, O(K N) work for
  K vectors and N pairs.  Every model has it; it is the reference.
* :func:`make_fitness` - a callable bound to one model and one set of pairs.
  For a model whose mapping is linear in fixed features of the pixel,
  ``forward(params) = W @ A(params)`` with ``W`` (N, F) from
  :meth:`~eyetohand.models.base.Model.linear_features` and ``A`` (F, 3) from
  :meth:`~eyetohand.models.base.Model.feature_coefs` (models ``paper``,
  ``affine``, ``poly2``, ``poly3``), the sum of squared residuals is a
  quadratic form in ``A`` whose statistics of the pairs are computed once:
  with the thin QR factorisation ``W = Q R``,

      ||W A - X||^2 = ||R A - Q^T X||^2 + ||X - Q Q^T X||^2,

  exactly (Q has orthonormal columns, and ``X - Q Q^T X`` is orthogonal to
  them).  One population call then costs O(K F^2) instead of O(K N) and does
  not grow with the number of pairs.  Unlike the normal-equation form
  ``tr(A^T W^T W A) - 2 tr(A^T W^T X) + ||X||^2`` nothing here is a
  difference of large positive terms: both terms are sums of squares, the
  second (the residual of the unconstrained linear least-squares fit) is
  computed directly from the pairs, and the first is a residual ``R A - Q^T X``
  of the same size as the direct path's ``W A - X``.  The orthogonalisation
  plays the role of centring the data (a constant feature becomes the mean,
  the other features are made orthogonal to it).  Measured against
  :func:`fitness`: relative differences below 1e-12 near the optimum and on
  far-off populations (``tests/optimize/test_pso.py``).  A model may evaluate the
  form itself (:meth:`~eyetohand.models.base.Model.linear_form_fitness`; the
  ``paper`` model does, from the cofactors of its matrix, without forming
  ``L^T``).  Models without the linear form fall back to :func:`fitness`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..models.base import Model
from ..data.pairs import PointPairs


def fitness(model: Model, params: np.ndarray, pairs: PointPairs) -> np.ndarray:
    """Eq. (16): ``||P_w - P'_w||_2`` over the stacked vector of all pairs.

    The paper does not say whether the 2-norm is per point and summed, or of
    the stacked vector; we take the stacked vector (``sqrt(N) * rms``), which
    is the least-squares objective and matches the scale of Fig. 4 (about 0.1
    for 16 points at about 0.03 mm each).

    Parameters
    ----------
    params : (K, D) or (D,) ndarray
    Returns
    -------
    (K,) ndarray or float; ``inf`` where the mapping is undefined.
    """
    r = model.forward(params, pairs.uv, pairs.z) - pairs.xyz        # (..., N, 3)
    f = np.sqrt(np.sum(r * r, axis=(-1, -2)))
    return np.where(np.isfinite(f), f, np.inf)


class LinearFormFitness:
    """Eq. (16) for a model with a linear form, from statistics of the pairs (see the module).

    Parameters
    ----------
    model : Model
        A model whose :meth:`~eyetohand.models.base.Model.linear_features` is not ``None``.
    pairs : PointPairs
    W : (N, F) ndarray, optional
        ``model.linear_features(pairs.uv, pairs.z)`` if already computed.

    Attributes
    ----------
    R : (F', F) ndarray
        Triangular factor of ``W = Q R`` (``F' = min(N, F)``).
    Y : (F', 3) ndarray
        ``Q^T X`` for the robot points ``X`` (N, 3).
    sse_perp : float
        ``||X - Q Q^T X||^2``, the part of the squared error no coefficient can remove.
    """

    def __init__(self, model: Model, pairs: PointPairs, W: np.ndarray | None = None):
        if W is None:
            W = model.linear_features(pairs.uv, pairs.z)
        if W is None:
            raise ValueError(f"model {model.kind!r} has no linear form")
        X = np.asarray(pairs.xyz, dtype=float)
        Q, R = np.linalg.qr(np.asarray(W, dtype=float))
        self.model = model
        self.R = R
        self.Y = Q.T @ X
        self.sse_perp = float(np.sum((X - Q @ self.Y) ** 2))
        self._Yk = np.ascontiguousarray(self.Y)[:, :, None]          # (F', 3, 1): broadcast over K
        # a model's own fused evaluation, if it has one (Model.linear_form_fitness)
        self._fused = (model.linear_form_fitness
                       if type(model).linear_form_fitness is not Model.linear_form_fitness else None)

    def __call__(self, params: np.ndarray) -> np.ndarray:
        """Fitness (K,) of parameter vectors ``params`` (K, D) (a float-like 0-d array for (D,))."""
        params = np.asarray(params, dtype=float)
        if self._fused is not None and params.ndim == 2:     # the optimizers' case, shortest path
            f = self._fused(params, self.R, self.Y, self.sse_perp)
            if f is not None:
                return f
        lead = params.shape[:-1]
        if params.ndim != 2:
            params = params.reshape(-1, params.shape[-1])
        if self._fused is not None:                          # the model's own evaluation (paper)
            f = self._fused(params, self.R, self.Y, self.sse_perp)
            if f is not None:
                return f.reshape(lead)
        A = self.model.feature_coefs(params)                 # (K, F, 3)
        K, F = A.shape[0], A.shape[1]
        # (F, 3K): free for coefficients stored with K innermost (model paper), else one copy
        E = self.R @ A.transpose(1, 2, 0).reshape(F, 3 * K)
        E = E.reshape(-1, 3, K)                              # (F', 3, K): R A of every vector
        E -= self._Yk
        E *= E
        sse = E.reshape(-1, K).sum(axis=0)
        sse += self.sse_perp
        np.sqrt(sse, out=sse)
        # inf where the mapping is undefined (fmin drops NaN in favour of inf)
        return np.fmin(sse, np.inf, out=sse).reshape(lead)


def make_fitness(model: Model, pairs: PointPairs, *, fast: bool = True) -> Callable[[np.ndarray], np.ndarray]:
    """Eq. (16) bound to ``model`` and ``pairs``: ``f(params (K, D)) -> (K,)``.

    Parameters
    ----------
    model : Model
    pairs : PointPairs
    fast : bool
        Use the precomputed quadratic form (:class:`LinearFormFitness`) when the
        model has a linear form; ``False`` (or a model without one) gives the
        direct :func:`fitness`.

    Returns
    -------
    callable
        Population fitness; equal to :func:`fitness` to about 1e-12 relative on
        the fast path, identical on the direct one.  Floating-point warnings
        (singular mappings give ``inf``) are the caller's to silence.
    """
    if fast:
        W = model.linear_features(pairs.uv, pairs.z)
        if W is not None:
            return LinearFormFitness(model, pairs, W)

    def direct(params: np.ndarray) -> np.ndarray:
        return fitness(model, params, pairs)

    return direct


__all__ = ["LinearFormFitness", "fitness", "make_fitness"]
