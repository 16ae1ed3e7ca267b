"""Calibration models: one interface (:class:`Model`) and one registry (:data:`MODELS`).

:data:`MODELS` is a literal mapping, in the order the CLI, the web page and the
candidates table list the models; nothing registers itself on import.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import CalibrationFileError, InputError
from .affine import AffineModel
from .base import Model
from .correction import SUFFIX as CORRECTION_SUFFIX, CorrectedModel, corrected
from .homography import HomographyModel
from .lens import FreeCentreLensModel, LensModel, RadialLensModel
from .multiheight import MultiHeightLensModel, MultiHeightModel, MultiHeightRadialModel
from .paper import PaperModel
from .pinhole import (
    MultiHeightPinholeModel,
    MultiHeightPinholeRadialModel,
    PinholeAspectModel,
    PinholeModel,
    PinholeRadialModel,
)
from .poly import Poly2Model, Poly3Model
from .similarity import SimilarityModel

#: model kind -> class
MODELS: dict[str, type[Model]] = {
    "paper": PaperModel,
    "affine": AffineModel,
    "similarity": SimilarityModel,
    "homography": HomographyModel,
    "poly2": Poly2Model,
    "poly3": Poly3Model,
    "lens": LensModel,
    "lens-k1": RadialLensModel,
    "lens-free": FreeCentreLensModel,
    "pinhole-k1": PinholeRadialModel,
    "pinhole": PinholeModel,
    "pinhole-aspect": PinholeAspectModel,
    "multiheight": MultiHeightModel,
    "multiheight-lens": MultiHeightLensModel,
    "multiheight-k1": MultiHeightRadialModel,
    "multiheight-pinhole-k1": MultiHeightPinholeRadialModel,
    "multiheight-pinhole": MultiHeightPinholeModel,
}
assert all(k == c.kind for k, c in MODELS.items())
#: the residual-corrected kinds ``<base>+rbf`` of the single-height models (made on demand by
#: :func:`get_model`; not in :data:`MODELS`, whose entries every generic test and list runs over)
CORRECTED_KINDS: list[str] = [k + CORRECTION_SUFFIX for k, c in MODELS.items() if not c.multi_height]


def get_model(kind: Any) -> type[Model]:
    """The model class named ``kind`` (InputError naming the choices if none).

    ``"<base>+rbf"`` is the single-height model ``<base>`` of :data:`MODELS` with a smooth
    residual correction (:mod:`eyetohand.models.correction`); those kinds are made on demand,
    not listed in :data:`MODELS`."""
    if isinstance(kind, type) and issubclass(kind, Model):
        return kind
    if isinstance(kind, str) and kind.endswith(CORRECTION_SUFFIX):
        return corrected(get_model(kind[:-len(CORRECTION_SUFFIX)]))
    try:
        return MODELS[kind]
    except (KeyError, TypeError):
        raise InputError(f"unknown model {kind!r}; choose one of {', '.join(MODELS)} "
                         f"(or a single-height one with {CORRECTION_SUFFIX})") from None


def model_from_dict(data: Any) -> Model:
    """Model from :meth:`Model.to_dict` output, checked (CalibrationFileError says what is wrong)."""
    if not isinstance(data, dict):
        raise CalibrationFileError("'model' must be an object")
    kind = data.get("kind")
    try:
        cls = get_model(kind) if isinstance(kind, str) else None
    except InputError:
        cls = None
    if cls is None:
        raise CalibrationFileError(f"'model.kind' is {kind!r}; known kinds: {', '.join(MODELS)} "
                                   f"(and single-height ones with {CORRECTION_SUFFIX})")
    params = data.get("params")
    if not isinstance(params, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in params):
        raise CalibrationFileError("'model.params' must be a list of numbers")
    if any(isinstance(v, int) and abs(v) > 1e308 for v in params):     # beyond float: not finite
        raise CalibrationFileError("'model.params' holds a value that is not finite")
    arr = np.asarray(params, dtype=float)
    if not np.isfinite(arr).all():
        raise CalibrationFileError("'model.params' holds a value that is not finite")
    state = data.get("state", {})
    if not isinstance(state, dict):
        raise CalibrationFileError("'model.state' must be an object")
    expected = len(cls.param_names) if getattr(cls, "param_names", None) is not None else None
    if expected is not None and arr.size != expected:
        raise CalibrationFileError(f"model {kind!r} has {expected} parameters; the file has {arr.size}")
    return cls.from_state(arr, state)


__all__ = ["CORRECTED_KINDS", "CorrectedModel", "MODELS", "Model", "corrected", "get_model", "model_from_dict"]
