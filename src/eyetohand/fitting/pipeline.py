"""The one fit pipeline: linear start, then the refinement the model and the caller ask for.

Every fit in the package goes through :func:`fit_model`: :func:`eyetohand.calibrate`,
the automatic model choice and its folds, the outlier search, the paper
reproduction and the service.  The steps:

1. **Linear start**: ``cls.fit(pairs)`` (checks that the pairs determine the
   model, then the closed-form or DLT solve).
2. **Declared refinement**: a model class with ``needs_refinement`` (its
   linear fit is only a start: lens distortion set to zero, an algebraic
   DLT) is refined by least squares in robot units (optimizer ``lsq``,
   default settings) whatever the optimizer asked for.
3. **The optimizer asked for** (a key of :data:`eyetohand.optimize.OPTIMIZERS`),
   from there.  ``lsq`` with its default (linear) loss on a model whose fit is
   already the least-squares estimate (``fit_is_least_squares``: affine,
   similarity, polynomials, and the models refined in step 2) is not run: the
   result says so (status 4), with the fitness of the start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..models import CorrectedModel, get_model
from ..models.base import Model
from ..optimize import OPTIMIZERS, STATUS_MESSAGES, OptimResult, Progress, get_optimizer
from ..optimize.lsq import refine
from ..optimize.objective import fitness
from ..data.pairs import PointPairs


@dataclass
class Fit:
    """Result of :func:`fit_model`.

    Attributes
    ----------
    model : Model
        The fitted model (after every step).
    start : Model
        The linear start of step 1.
    result : OptimResult
        The run of the optimizer asked for (step 3), with its name and seed.
    """

    model: Model
    start: Model
    result: OptimResult


def fit_model(model: str | type[Model], pairs: PointPairs, optimizer: str = "lsq", *,
              settings: Any = None, seed: int | None = 0, progress: Progress | None = None,
              options: dict[str, Any] | None = None) -> Fit:
    """Fit ``model`` to ``pairs``: linear start, declared refinement, then ``optimizer``.

    Parameters
    ----------
    model : str or Model class
        A key of :data:`eyetohand.models.MODELS` or the class.
    pairs : PointPairs
    optimizer : str
        A key of :data:`eyetohand.optimize.OPTIMIZERS`.
    settings : dict or settings dataclass, optional
        Settings of ``optimizer`` (checked by its spec).
    seed : int, optional
        Seed of a stochastic optimizer.
    progress : callable, optional
        ``progress(generation, n_generations, best_fitness)``.
    options : dict, optional
        Options of the model's linear fit (e.g. ``{"centre": (u, v)}`` for the lens models).

    Returns
    -------
    Fit
    """
    cls = get_model(model)
    spec = get_optimizer(optimizer)
    checked = spec.settings(settings)
    options = dict(options or {})
    if issubclass(cls, CorrectedModel) and options.get("base_model") is None:
        # a residual correction is fitted to its base's least-squares fit (the base's own pipeline)
        options["base_model"] = fit_model(cls.base, pairs, "lsq", seed=seed).model
    start = cls.fit(pairs, **options)
    current = start
    if cls.needs_refinement and optimizer != "lsq":
        current = start.with_params(refine(start, pairs).params)
    if optimizer == "lsq" and cls.fit_is_least_squares and not cls.needs_refinement and checked.loss == "linear":
        f = float(fitness(current, current.params, pairs))
        res = OptimResult(current.params.copy(), f, f, [], 1, STATUS_MESSAGES[4], dict(checked.__dict__),
                          status=4, name="lsq", seed=seed)
    else:
        res = spec(current, pairs, seed=seed, settings=checked, progress=progress)
    return Fit(current.with_params(res.params), start, res)




class FitCache:
    """Results computed once for one set of pairs: fits to subsets of them, outlier searches,
    samplings.  :func:`eyetohand.fitting.choice.choose_model` shares one between its candidates, the
    outlier search (:func:`eyetohand.fitting.outliers.find_outliers`) and the final fit of
    :func:`eyetohand.calibrate`, so that no computation with the same inputs is made twice.

    Parameters
    ----------
    pairs : PointPairs
        The pairs every cached result refers to (subsets are given as boolean masks).
    """

    def __init__(self, pairs: PointPairs):
        self.pairs = pairs
        self._store: dict[tuple, Any] = {}

    def get(self, key: tuple, compute: Any) -> Any:
        """The value stored under ``key``, computed by ``compute()`` the first time (an exception
        is raised again each time and nothing is stored)."""
        if key not in self._store:
            self._store[key] = compute()
        return self._store[key]

    def subset(self, mask: np.ndarray | None) -> PointPairs:
        """The pairs where ``mask`` (N,) is True (all of them for None)."""
        return self.pairs if mask is None or mask.all() else self.pairs.subset(np.flatnonzero(mask))

    def fit_result(self, model: str | type[Model], mask: np.ndarray | None = None, optimizer: str = "lsq",
                   seed: int | None = 0) -> Fit:
        """:func:`fit_model` of ``model`` on the pairs in ``mask`` with ``optimizer`` (default
        settings), once (the seed is part of the key only for a stochastic optimizer)."""
        cls = get_model(model)
        spec = get_optimizer(optimizer)
        key = ("fit", cls.kind, optimizer, None if spec.deterministic else seed,
               None if mask is None or mask.all() else np.asarray(mask, bool).tobytes())
        return self.get(key, lambda: fit_model(cls, self.subset(mask), optimizer, seed=seed))

    def fit(self, model: str | type[Model], mask: np.ndarray | None = None, optimizer: str = "lsq") -> Model:
        """The fitted model of :meth:`fit_result`."""
        return self.fit_result(model, mask, optimizer).model


__all__ = ["Fit", "FitCache", "OPTIMIZERS", "fit_model"]
