"""Cross-validation of one model kind on the calibration pairs: folds, held-out errors, the score.

What the automatic model choice (:mod:`eyetohand.fitting.choice`) ranks its candidates by, and the
estimate of the error on new points a calibration of a named model stores
(:func:`cv_estimate`, through :mod:`eyetohand.fitting.uncertainty`).

* Folds (:func:`folds_for`): leave-one-out for ``n <= LOO_MAX`` pairs, else ``K_FOLDS``-fold with
  a seeded permutation.
* Held-out errors (:func:`held_out_errors`): every fold is the fold's own least-squares minimum on
  the model's own objective (:meth:`~eyetohand.models.Model.fold_objective`), reached from the
  least-squares fit to all the training pairs: by the hat matrix for a model whose maps form a
  linear space, else by batched Gauss-Newton steps (one refit per fold when a step does not
  descend); or, without refinement, the model's own linear fit per fold.  A residual-corrected
  model is cross-validated nested (:func:`corrected_held_out`): base and correction refitted in
  every fold, the correction's hyper-parameters chosen again on the training pairs alone.
* Score (:func:`cv_score`): the rms of the held-out x, y errors and its standard error by the delta
  method.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError
from ..data.pairs import PointPairs
from ..models.base import Model
from ..optimize import get_optimizer
from ..optimize.lsq import LSQSettings, refine as lsq_refine
from .pipeline import FitCache, fit

#: the optimizer of the folds without refinement (each fold its own linear fit)
NO_REFINEMENT = get_optimizer("none")
#: pair count up to which leave-one-out is used
LOO_MAX = 40
#: folds of the k-fold cross-validation for more pairs
K_FOLDS = 10
#: lsq settings inside the folds: CV needs the error to 1e-4, not the parameters to 1e-12
CV_LSQ_SETTINGS = LSQSettings(ftol=1e-8, xtol=1e-8, gtol=1e-8)
#: every fold its own Model.fit (its own normalisation and state) then refinement: the textbook
#: procedure, 4-6x slower; the default shares the all-pairs fit's state (see docs/errors.md)
OWN_FOLD_FITS = False
#: refit the folds by batched Gauss-Newton steps from the all-pairs fit (else one optimizer run per fold)
FAST_FOLDS = True
GN_STEPS = 3
#: halvings of a fold's Gauss-Newton step that does not descend before the fold refits fall back to lsq
GN_HALVINGS = 4
#: most numbers in one batched forward call of the fold refits (folds are taken in groups below it)
GN_BUDGET = 4_000_000
#: the fold refits stop once no fold's sum of squares falls by more than this (relative): the
#: ``ftol`` of :data:`CV_LSQ_SETTINGS`
GN_FTOL = 1e-8


def folds_for(n: int, seed: int | None) -> tuple[list[np.ndarray], str]:
    """Held-out index sets: leave-one-out for ``n <= LOO_MAX``, else seeded 10-fold."""
    if n <= LOO_MAX:
        return [np.array([i]) for i in range(n)], "leave-one-out"
    perm = np.random.default_rng(seed).permutation(n)
    return [np.sort(f) for f in np.array_split(perm, K_FOLDS)], f"{K_FOLDS}-fold"



def held_out_errors(cls: type[Model], pairs: PointPairs, train_mask: np.ndarray,
                     folds: list[np.ndarray], refine: str, seed: int | None,
                     start: Model | None = None, fold_params: dict | None = None) -> np.ndarray:
    """(N,) held-out error of every pair in a fold (NaN for pairs never held out).

    With ``refine`` not ``"none"`` and a ``start`` (the least-squares fit on
    all training-eligible pairs ``train_mask``), every fold is the fold's own
    least-squares minimum, reached from that start:

    * models whose maps form a linear space (``linear_family``) by the hat
      matrix, exactly and without a refit
      (:func:`eyetohand.core.numerics.held_out_residuals`);
    * the others by :func:`_gauss_newton_folds` (all folds at once), or, when
      a step fails to descend, by ``lsq`` fold by fold.

    A fold made of pairs outside ``train_mask`` (rejected as outliers) is
    predicted by ``start`` itself.  Otherwise (``refine == "none"``) each fold
    gets its own :func:`eyetohand.fitting.pipeline.fit_model` with ``"none"``.  ``fold_params`` (optional)
    receives the refitted parameters of each Gauss-Newton fold, keyed by :func:`fold_key`
    (the corrected candidates start their bases there).
    """
    n = len(pairs)
    err = np.full(n, np.nan)
    if OWN_FOLD_FITS:
        start = None
    if refine != "none" and start is not None:
        inner = [f for f in folds if train_mask[f].all()]
        outer = [f for f in folds if not train_mask[f].any()]
        for f in outer:                                  # rejected pairs: predicted by the fit to all inliers
            err[f] = _xy_error(start, pairs, f, start.params)
        if getattr(start, "linear_family", False):
            return _hat_folds(start, pairs, train_mask, inner, err)
        if FAST_FOLDS:
            fast = _gauss_newton_folds(start, pairs, train_mask, inner, thetas=fold_params)
            if fast is not None:
                return np.where(np.isnan(err), fast, err)
        for f in inner:
            keep = train_mask.copy()
            keep[f] = False
            train = pairs.subset(np.nonzero(keep)[0])
            cls.check(train)
            err[f] = _xy_error(start, pairs, f, _refit(start, train))
        return err
    for f in folds:
        keep = train_mask.copy()
        keep[f] = False
        model = fit(pairs.subset(np.nonzero(keep)[0]), cls, NO_REFINEMENT, None, seed).model
        err[f] = _xy_error(model, pairs, f, model.params)
    return err


def fold_key(idx: np.ndarray) -> tuple[int, ...]:
    """The key of a fold (its held-out pair indices) in the fold refits shared between candidates."""
    return tuple(int(j) for j in idx)


def _refit(start: Model, train: PointPairs) -> np.ndarray:
    """Parameters of ``start`` refitted to ``train`` on the model's own objective
    (:meth:`Model.own_refit`; least squares in robot units by default)."""
    own = start.own_refit(train)
    return own.params if own is not None else lsq_refine(start, train, CV_LSQ_SETTINGS).params


def _xy_error(model: Model, pairs: PointPairs, idx: np.ndarray, params: np.ndarray) -> np.ndarray:
    """x, y error (len(idx),) of pairs ``idx`` under ``params`` (inf where undefined; z is given or fixed)."""
    with np.errstate(all="ignore"):
        pred = model.forward(params, pairs.uv[idx], pairs.z[idx])
        e = np.linalg.norm(pred[:, :2] - pairs.xyz[idx, :2], axis=1)
    return np.where(np.isfinite(e), e, np.inf)


#: a held-out pair whose leverage block is this close to singular cannot be predicted by the others
LEVERAGE_MAX = 1 - 1e-9


def _hat_folds(start: Model, pairs: PointPairs, train_mask: np.ndarray, folds: list[np.ndarray],
               err: np.ndarray) -> np.ndarray:
    """Held-out errors of a linear-family model by the hat matrix of its fit to the training pairs.

    A pair that alone fixes some parameter (its leverage block has an eigenvalue of 1) gets an
    infinite error: the other pairs cannot predict it.
    """
    idx = np.flatnonzero(train_mask)
    pos = np.full(len(pairs), -1)
    pos[idx] = np.arange(idx.size)
    sub = pairs.subset(idx)
    J = start.jacobian(sub)[:, :2, :]                                  # (M, 2, D)
    r = start.residuals(sub)[:, :2]                                    # (M, 2)
    local = [pos[f] for f in folds]
    with np.errstate(all="ignore"):
        held = numerics.held_out_residuals(J, r, local)               # (M, 2)
        blocks, _ = numerics.hat_blocks(J)
        lev = np.linalg.eigvalsh(blocks).max(axis=1)                   # (M,)
    for f, lf in zip(folds, local):
        e = np.linalg.norm(held[lf], axis=1)
        e = np.where(np.isfinite(e) & (lev[lf] < LEVERAGE_MAX), e, np.inf)
        err[f] = e
    return err


def _gauss_newton_folds(start: Model, pairs: PointPairs, train_mask: np.ndarray,
                        folds: list[np.ndarray], steps: int = GN_STEPS,
                        thetas: dict | None = None) -> np.ndarray | None:
    """Held-out errors with every fold refitted by batched Gauss-Newton steps.

    All folds start from ``start`` (the least-squares fit on all training
    pairs) and take ``steps`` Gauss-Newton steps on their own training pairs,
    on the model's own objective (:meth:`Model.fold_objective`: robot x and y, or the
    reprojection in pixels of a camera model), the folds in groups: one batched :meth:`Model.forward` gives
    the residuals and the central-difference Jacobians
    (:func:`eyetohand.core.numerics.central_jacobian`) of a group at once, and
    the groups keep that call below :data:`GN_BUDGET` numbers.  From a start
    one pair away the steps converge quadratically; they stop once no fold's
    sum of squares falls by more than :data:`GN_FTOL` (relative).  All folds
    start at ``start``, so the first step's Jacobian is computed once for all.  A fold's step that
    does not lower its sum of squares is halved (up to :data:`GN_HALVINGS` times); returns None
    (the caller then refits each fold on its own objective, :func:`_refit`) when that does not help.  Raises DegenerateError when a training fold does
    not determine the model: its Gauss-Newton matrix has a lower rank
    (:data:`eyetohand.core.numerics.RTOL`) than that of all the training pairs.  ``thetas`` (optional)
    receives each fold's parameters, keyed by :func:`fold_key`.
    """
    n = len(pairs)
    p0 = start.params
    D = p0.size
    h = start.fd_steps(pairs)
    f, target = start.fold_objective(pairs)
    err = np.full(n, np.nan)
    group = max(1, GN_BUDGET // max(1, (2 * D + 1) * n * 3))
    for g0 in range(0, len(folds), group):
        chunk = folds[g0:g0 + group]
        F = len(chunk)
        W = np.repeat(train_mask[None, :], F, axis=0).astype(float)      # (F, N) training weights
        for i, fo in enumerate(chunk):
            W[i, fo] = 0.0
        theta = np.repeat(p0[None, :], F, axis=0)                          # (F, D)

        def ssr(th: np.ndarray) -> np.ndarray:
            r = f(th) - target                                             # (F, N, 2)
            return np.einsum("fn,fnk->f", W, r * r)

        with np.errstate(all="ignore"):
            s_prev = ssr(theta)
            J0 = numerics.central_jacobian(f, p0, h)[None]                    # every fold starts at p0
            for step in range(steps):
                # (F, N, 2, D): at the start one Jacobian serves every fold
                J = J0 if step == 0 else numerics.central_jacobian(f, theta, h)
                r = f(theta) - target                                      # (F, N, 2)
                Jb = np.broadcast_to(J, (F,) + J.shape[1:])
                A = np.einsum("fnkd,fn,fnke->fde", Jb, W, Jb)
                g = np.einsum("fnkd,fn,fnk->fd", Jb, W, r)
                if step == 0:
                    _check_fold_ranks(start, pairs, train_mask, chunk, J[0], A)
                delta = np.einsum("fde,fe->fd", numerics.pinv(A), g)
                new = theta - delta
                s_new = ssr(new)
                # a fold whose full step does not descend (a weakly determined direction, as a camera's
                # focal length against its distance) halves it, up to GN_HALVINGS times
                for _ in range(GN_HALVINGS + 1):
                    bad = ~np.isfinite(s_new) | (s_new > s_prev * (1 + 1e-6) + 1e-300)
                    if not bad.any():
                        break
                    delta[bad] *= 0.5
                    new = theta - delta
                    s_new = ssr(new)
                else:
                    return None
                done = np.all(s_prev - s_new <= GN_FTOL * s_prev)
                theta, s_prev = new, s_new
                if done:
                    break
            for i, fo in enumerate(chunk):
                err[fo] = _xy_error(start, pairs, fo, theta[i])
                if thetas is not None:
                    thetas[fold_key(fo)] = theta[i].copy()
    return err


def _check_fold_ranks(start: Model, pairs: PointPairs, train_mask: np.ndarray, folds: list[np.ndarray],
                      J: np.ndarray, A: np.ndarray) -> None:
    """DegenerateError when a training fold determines fewer parameters than all training pairs
    (``A`` (F, D, D): the folds' Gauss-Newton matrices; ``J`` (N, 2, D): the Jacobian at the start)."""
    full = numerics.rank(J[train_mask].reshape(-1, J.shape[-1]))
    with np.errstate(all="ignore"):
        ev = np.sqrt(np.maximum(np.linalg.eigvalsh(A), 0.0))            # singular values of each fold's J
    ranks = np.sum(ev > numerics.RTOL * ev.max(axis=1, keepdims=True), axis=1)
    low = np.flatnonzero(ranks < full)
    if low.size:
        ids = ", ".join(pairs.ids[i] for i in folds[low[0]][:5])
        raise DegenerateError(f"model {start.kind!r} cannot be determined from the pairs left when "
                              f"holding out {ids}")


def cv_score(err: np.ndarray) -> tuple[float, float, float]:
    """(rms, standard error of the rms, max) of held-out errors ``err`` (n,).

    The standard error is the delta method on the mean squared error:
    ``se(mse) = sd(e^2) / sqrt(n)``, ``se(rms) = se(mse) / (2 rms)``.
    """
    e2 = err ** 2
    n = e2.size
    mse = float(np.mean(e2))
    rms = math.sqrt(mse)
    se_mse = float(np.std(e2, ddof=1)) / math.sqrt(n) if n > 1 else math.inf
    se = se_mse / (2 * rms) if rms > 0 else 0.0
    return rms, se, float(np.max(err))



def corrected_held_out(cls: type[Model], pairs: PointPairs, mask: np.ndarray, scored: np.ndarray,
                       seed: int | None, cache: FitCache,
                       fold_params: dict | None = None) -> tuple[Model, np.ndarray]:
    """The corrected model ``cls`` (a ``<base>+rbf``) fitted to the pairs in ``mask``, and the
    (N,) held-out errors of its nested cross-validation (see :func:`correction_candidates`;
    NaN for pairs neither in a fold nor scored).  ``fold_params``: the base's own refits of the
    same folds in its cross-validation (by held-out indices), used instead of refitting it."""
    base = cls.base
    start = cache.fit(base, mask, "lsq")
    full = cache.fit(cls, mask, "lsq")                   # the fit calibrate() makes if it is chosen
    idx_in = np.flatnonzero(mask)
    folds, _ = folds_for(idx_in.size, seed)
    err = np.full(len(pairs), np.nan)
    for f in folds:
        keep = mask.copy()
        keep[idx_in[f]] = False
        train = pairs.subset(np.flatnonzero(keep))
        base.check(train)
        known = None if fold_params is None else fold_params.get(fold_key(idx_in[f]))
        b = start.with_params(known if known is not None else _refit(start, train))
        m = cls.fit(train, base_model=b)
        err[idx_in[f]] = _xy_error(m, pairs, idx_in[f], m.params)
    extra = np.flatnonzero(scored & ~mask)
    if extra.size:
        err[extra] = _xy_error(full, pairs, extra, full.params)
    return full, err


def cv_estimate(pairs: PointPairs, model: Model, refine: str | None = None, seed: int | None = 0) -> dict[str, Any]:
    """Cross-validation estimate of the error on new points for ``model``'s kind on ``pairs`` (the
    scheme of the model choice; ``refine`` ``"lsq"`` by default, ``"none"``: each fold its own
    linear fit), as stored in a calibration's ``diagnostics["cv"]``; ``rms`` None with a ``note``
    when a fold cannot be fitted or maps a held-out pair to nothing finite."""
    refine = refine if refine is not None else "lsq"
    n = len(pairs)
    folds, scheme = folds_for(n, seed)
    n_train = n - max(len(f) for f in folds)
    cls = type(model)
    if cls.min_pairs() > n_train:
        return {"scheme": scheme, "rms": None, "note": f"needs {cls.min_pairs()} pairs, a fold has {n_train}"}
    try:
        if model.smoother:                # a corrected model: nested folds (base and correction refitted)
            every = np.ones(n, dtype=bool)
            err = corrected_held_out(cls, pairs, every, every, seed, FitCache(pairs))[1]
        else:
            # the folds are Gauss-Newton steps from the least-squares fit to all pairs (as in the
            # model choice): from another start (a particle swarm's result, a linear fit that is
            # not least squares in robot units) the hat-matrix folds would not be the folds' minima
            start = fit(pairs, cls, seed=seed).model if refine != "none" else None
            err = held_out_errors(cls, pairs, np.ones(n, dtype=bool), folds, refine, seed, start=start)
    except Exception as exc:  # a fold that cannot be fitted: report, do not fail the calibration
        return {"scheme": scheme, "rms": None, "note": str(exc)}
    if not np.all(np.isfinite(err)):
        return {"scheme": scheme, "rms": None, "note": "a fold gives an undefined mapping"}
    rms, se, mx = cv_score(err)
    return {"scheme": scheme, "refine": refine, "rms": rms, "se": se, "max": mx, "n": n}
