"""Optimizers that refine a model's parameter vector: one result type, one spec, one registry.

Every optimizer is an :class:`OptimizerSpec`: a name, a one-line summary, a
``run(model, pairs, *, seed, settings, progress) -> OptimResult`` function, a
frozen settings dataclass and its named presets.  :data:`OPTIMIZERS` is the
literal registry the CLI, the web page and the tests read.  Settings are
checked by one validator (:func:`check_settings`) for the library, the CLI and
the service: each field of the settings dataclass declares its type and range
in its ``metadata``.  Every run returns an :class:`OptimResult` with a status
code and a success flag, its message taken from :data:`STATUS_MESSAGES` (as
scipy's ``OptimizeResult``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..core.errors import InputError
from ..models.base import Model
from ..data.pairs import PointPairs
from . import lsq, pso
from .base import STATUS_MESSAGES, NoSettings, OptimizerSpec, OptimResult, Progress, setting
from .objective import fitness


def check_settings(optimizer: str, settings: Any) -> dict[str, Any]:
    """The one settings validator: ``settings`` for ``optimizer`` checked and completed
    (JSON-able dict), or InputError naming the key."""
    return dataclasses.asdict(get_optimizer(optimizer).settings(settings))


def _run_none(model: Model, pairs: PointPairs, *, seed: int | None = None, settings: Any = None,
              progress: Progress | None = None) -> OptimResult:
    f = float(fitness(model, model.params, pairs))
    return OptimResult(model.params.copy(), f, f, [], 1, STATUS_MESSAGES[0], {}, status=0)


#: optimizer name -> spec, in the order the menus list them
OPTIMIZERS: dict[str, OptimizerSpec] = {
    "none": OptimizerSpec("none", "keep the linear least-squares solution", _run_none, NoSettings,
                          {"default": NoSettings()}),
    "lsq": OptimizerSpec("lsq", "exact least-squares refinement in robot units (scipy least_squares)",
                         lsq.run, lsq.LSQSettings, {"default": lsq.LSQSettings()}),
    "pso": OptimizerSpec("pso", "hybrid particle swarm with GA crossover and mutation, section IV "
                         "(presets paper, scaled)", pso.run, pso.PSOSettings, pso.PRESETS,
                         deterministic=False),
}


def get_optimizer(name: Any) -> OptimizerSpec:
    """The optimizer named ``name`` (InputError naming the choices if none)."""
    try:
        return OPTIMIZERS[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown optimizer {name!r}; choose one of {', '.join(OPTIMIZERS)}") from None


__all__ = ["OPTIMIZERS", "OptimResult", "OptimizerSpec", "STATUS_MESSAGES", "check_settings", "fitness",
           "get_optimizer", "setting"]
