"""Optimizers that refine a model's parameter vector, and their registry.

Every optimizer is a function ``run(model, pairs, *, seed, settings,
progress) -> OptimResult``; :data:`OPTIMIZERS` names them.  ``none`` keeps
the linear solution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from ..errors import InputError
from ..models.base import Model
from ..pairs import PointPairs
from .objective import fitness

#: progress callback: (generation, n_generations, best fitness so far)
Progress = Callable[[int, int, float], None]


@dataclass
class OptimResult:
    """What every optimizer returns.

    Attributes
    ----------
    params : (D,) ndarray
        Best parameter vector found (never worse than the start).
    fitness : float
        Eq. (16) at ``params``.
    fitness_start : float
        Eq. (16) at the starting (linear) solution.
    history : list of float
        Best fitness after each generation or iteration (empty for ``none``).
    nfev : int
        Number of single-vector objective evaluations.
    message : str
        Why it stopped.
    settings : dict
        The settings actually used (JSON-serialisable).
    """

    params: np.ndarray
    fitness: float
    fitness_start: float
    history: list[float] = field(default_factory=list)
    nfev: int = 0
    message: str = ""
    settings: dict[str, Any] = field(default_factory=dict)


class Optimizer(Protocol):
    def __call__(self, model: Model, pairs: PointPairs, *, seed: int | None = None,
                 settings: dict[str, Any] | None = None, progress: Progress | None = None) -> OptimResult: ...


OPTIMIZERS: dict[str, Optimizer] = {}
OPTIMIZER_SUMMARIES: dict[str, str] = {}


def register_optimizer(name: str, summary: str) -> Callable[[Optimizer], Optimizer]:
    def deco(fn: Optimizer) -> Optimizer:
        OPTIMIZERS[name] = fn
        OPTIMIZER_SUMMARIES[name] = summary
        return fn
    return deco


def get_optimizer(name: str) -> Optimizer:
    try:
        return OPTIMIZERS[name]
    except KeyError:
        raise InputError(f"unknown optimizer {name!r}; choose one of {', '.join(OPTIMIZERS)}") from None


@register_optimizer("none", "keep the linear least-squares solution")
def run_none(model: Model, pairs: PointPairs, *, seed: int | None = None,
             settings: dict[str, Any] | None = None, progress: Progress | None = None) -> OptimResult:
    f = float(fitness(model, model.params, pairs))
    return OptimResult(model.params.copy(), f, f, [], 1, "linear solution kept", {})


# the other optimizers register themselves on import, one module each
from . import lsq, pso  # noqa: E402,F401

__all__ = ["OPTIMIZERS", "OptimResult", "fitness", "get_optimizer", "register_optimizer"]
