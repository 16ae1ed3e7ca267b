"""The fit path's checks of what a caller passes: once, at the public entry points.

:func:`eyetohand.calibrate`, :func:`~eyetohand.fitting.pipeline.fit_model`,
:func:`~eyetohand.fitting.outliers.find_outliers` and :func:`~eyetohand.fitting.choice.choose_model`
turn their arguments into typed values with these functions (InputError naming the argument), then
call their private entries (``fit``, ``search``, ``choose``), which trust them; so does every inner
call between the fitting modules.  The outlier mode's check is the outlier search's own
(:func:`eyetohand.fitting.outliers.check_mode`).

A ``model`` argument is a kind name (a key of :data:`eyetohand.models.MODELS`, or
``"<base>+rbf"``) or a :class:`~eyetohand.models.Model` instance, which stands for its kind.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import InputError
from ..data.pairs import PointPairs
from ..models import MODELS, Model, get_model
from ..optimize import OptimizerSpec, get_optimizer


def check_pairs(pairs: Any, name: str = "pairs") -> PointPairs:
    """``pairs`` if it is :class:`~eyetohand.data.pairs.PointPairs`, else InputError naming the
    argument ``name``."""
    if not isinstance(pairs, PointPairs):
        raise InputError(f"`{name}` must be PointPairs (use eyetohand.load_pairs or pairs_from_arrays)")
    return pairs


def check_seed(seed: Any) -> int | None:
    """``seed``: None or a non-negative integer (InputError otherwise), as an int."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"`seed` must be a non-negative integer or None; got {seed!r}")
    return int(seed)


def model_class(model: Any) -> type[Model]:
    """The model class of ``model``: a kind name (InputError naming the choices if unknown) or a
    :class:`~eyetohand.models.Model` instance (its class)."""
    if isinstance(model, Model):
        return type(model)
    if isinstance(model, str):
        return get_model(model)
    raise InputError(f"`model` must be a model kind (one of {', '.join(MODELS)}, or a single-height one with "
                     f"+rbf) or a Model; got {model!r:.80}")


def check_optimizer(optimizer: Any, settings: Any = None) -> tuple[OptimizerSpec, Any]:
    """The optimizer named ``optimizer`` and its ``settings`` checked and completed (the optimizer's
    settings dataclass; InputError naming the optimizer or the key)."""
    spec = get_optimizer(optimizer)
    return spec, spec.settings(settings)


__all__ = ["check_optimizer", "check_pairs", "check_seed", "model_class"]
