"""The one fit pipeline: linear start, then the refinement the model and the caller ask for.

Every fit in the package goes through :func:`fit` (:func:`fit_model` is its public entry, which
checks the arguments first): :func:`eyetohand.calibrate`, the automatic model choice and its
folds, the outlier search, the paper reproduction and the service.  The steps:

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

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..core.errors import InputError
from ..data.pairs import PointPairs
from ..models import CorrectedModel
from ..models.base import Model
from ..optimize import OPTIMIZERS, STATUS_MESSAGES, OptimizerSpec, OptimResult, Progress, get_optimizer
from ..optimize.lsq import refine
from ..optimize.objective import fitness
from .checks import check_optimizer, check_pairs, check_seed, model_class

#: the least-squares refinement: the optimizer of the declared refinement, of a corrected model's
#: base and of the model choice's folds
LSQ = get_optimizer("lsq")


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


def fit_model(pairs: PointPairs, model: str | Model, optimizer: str = "lsq", *, settings: Any = None,
              seed: int | None = 0, progress: Progress | None = None,
              options: dict[str, Any] | None = None) -> Fit:
    """Fit ``model`` to ``pairs``: linear start, declared refinement, then ``optimizer``.

    Parameters
    ----------
    pairs : PointPairs
    model : str or Model
        A kind (a key of :data:`eyetohand.models.MODELS`, or ``"<base>+rbf"``), or a model whose
        kind is fitted.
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

    The arguments are checked here, once (:mod:`eyetohand.fitting.checks`); the package's own
    fits call :func:`fit`, which trusts them.
    """
    pairs = check_pairs(pairs)
    cls = model_class(model)
    spec, checked = check_optimizer(optimizer, settings)
    if options is not None and not isinstance(options, dict):
        raise InputError(f"`options` must be a dict of the model's fit options; got {type(options).__name__}")
    return fit(pairs, cls, spec, checked, check_seed(seed), progress, options)


def fit(pairs: PointPairs, cls: type[Model], spec: OptimizerSpec = LSQ, settings: Any = None, seed: int | None = 0,
        progress: Progress | None = None, options: dict[str, Any] | None = None) -> Fit:
    """The pipeline of :func:`fit_model` on checked arguments: the model class ``cls``, the
    optimizer ``spec`` and its checked ``settings`` (None: its defaults).  Every fit in the package
    goes through here."""
    if settings is None:
        settings = default_settings(spec)
    options = dict(options or {})
    if issubclass(cls, CorrectedModel) and options.get("base_model") is None:
        # a residual correction is fitted to its base's least-squares fit (the base's own pipeline)
        options["base_model"] = fit(pairs, cls.base, LSQ, None, seed).model
    start = cls.fit(pairs, **options)
    current = start
    if cls.needs_refinement and spec.name != LSQ.name:
        current = start.with_params(refine(start, pairs).params)
    if spec.name == LSQ.name and cls.fit_is_least_squares and not cls.needs_refinement and settings.loss == "linear":
        f = float(fitness(current, current.params, pairs))
        res = OptimResult(current.params.copy(), f, f, [], 1, STATUS_MESSAGES[4], dict(settings.__dict__),
                          status=4, name=spec.name, seed=seed)
    else:
        res = spec.run_checked(current, pairs, seed=seed, settings=settings, progress=progress)
    return Fit(current.with_params(res.params), start, res)


_DEFAULTS: dict[str, Any] = {}


def default_settings(spec: OptimizerSpec) -> Any:
    """The checked default settings of optimizer ``spec`` (made once)."""
    if spec.name not in _DEFAULTS:
        _DEFAULTS[spec.name] = spec.settings(None)
    return _DEFAULTS[spec.name]


class FitCache:
    """What is computed once for one set of pairs: the fits to subsets of them, and what the outlier
    search derives from them.  :func:`eyetohand.calibrate` makes one per calibration and passes it
    down: the model choice (:mod:`.choice`), the outlier search (:mod:`.outliers`) and the final fit
    share it, so that no computation with the same inputs is made twice.

    Contract
    --------
    Fits (:meth:`fit_result`, :meth:`fit`)
        Keyed on the model class, the subset of the pairs (a boolean mask; None or all True: all of
        them), the optimizer, its checked settings (compared by value; None: its defaults) and, for a
        stochastic optimizer only, the seed.  Not on the progress callback, which does not change the
        result: a fit found here reports no progress.  The first call computes :func:`fit`; every
        later call with the same key returns that fit (the same model objects: callers must not
        modify them), its optimizer record stamped with the seed asked for.  Written and read by
        every caller: the model choice (each candidate on its inliers, with the folds' optimizer),
        the outlier search (the target and the reference models on trial inlier sets), the nested
        cross-validation of a corrected model, and the final fit of ``calibrate``, which so reuses
        the choice's fit of the chosen model when it asks for the same optimizer and settings.
    Module results (:meth:`memo`)
        Anything else a module computes once per set of pairs, under its own name (``owner``, the
        module's ``__name__``) and a key it chooses; read and written by that module only (the
        outlier search keeps its reports, samplings and verifications there, so that the search of
        the chosen model in ``calibrate`` returns the report the model choice made).
    Errors
        A computation that raises stores nothing: the next call computes (and raises) again.

    Parameters
    ----------
    pairs : PointPairs
        The pairs every cached result refers to (subsets are given as boolean masks).
    """

    def __init__(self, pairs: PointPairs):
        self.pairs = pairs
        self._fits: dict[tuple, Fit] = {}
        self._memo: dict[tuple, Any] = {}

    def subset(self, mask: np.ndarray | None) -> PointPairs:
        """The pairs where ``mask`` (N,) is True (all of them for None)."""
        return self.pairs if mask is None or mask.all() else self.pairs.subset(np.flatnonzero(mask))

    def fit_result(self, cls: type[Model], mask: np.ndarray | None = None, optimizer: str | OptimizerSpec = "lsq",
                   settings: Any = None, seed: int | None = 0, progress: Progress | None = None) -> Fit:
        """:func:`fit` of the model class ``cls`` on the pairs in ``mask`` with ``optimizer`` and its
        checked ``settings`` (None: the defaults), once per key (see the class's contract)."""
        spec = optimizer if isinstance(optimizer, OptimizerSpec) else OPTIMIZERS[optimizer]
        settings = default_settings(spec) if settings is None else settings
        part = None if mask is None or mask.all() else np.asarray(mask, bool).tobytes()
        key = (cls, part, spec.name, settings, None if spec.deterministic else seed)
        got = self._fits.get(key)
        if got is None:
            got = self._fits[key] = fit(self.subset(mask), cls, spec, settings, seed, progress)
        if got.result.seed != seed:
            got = Fit(got.model, got.start, dataclasses.replace(got.result, seed=seed))
        return got

    def fit(self, cls: type[Model], mask: np.ndarray | None = None, optimizer: str | OptimizerSpec = "lsq") -> Model:
        """The fitted model of :meth:`fit_result` (default settings)."""
        return self.fit_result(cls, mask, optimizer).model

    def memo(self, owner: str, key: tuple, compute: Callable[[], Any]) -> Any:
        """The value module ``owner`` stored under ``key``, computed by ``compute()`` the first time."""
        full = (owner,) + tuple(key)
        if full not in self._memo:
            self._memo[full] = compute()
        return self._memo[full]


__all__ = ["Fit", "FitCache", "OPTIMIZERS", "fit", "fit_model"]
