"""Calibration models: one interface (:class:`Model`) and one registry (:data:`MODELS`).

:data:`MODELS` is a literal mapping, in the order the CLI, the web page and the
candidates table list the models; nothing registers itself on import.  A kind is one
file: its class declares what the rest of the package asks of it (:class:`Model`), and
:func:`register_model` adds it (the one public way), after which the command line's
choices, the automatic choice, the outlier search, the exporters, the service's model
list (:func:`catalogue`) and the calibration files know it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import CalibrationFileError, InputError
from .forms import EXPORT_FORMATS, LUT
from .affine import AffineModel
from .base import HeightMode, MinimalSampler, Model, Sampling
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
#: :func:`get_model`; not in :data:`MODELS`, whose entries every generic test and list runs over);
#: :func:`register_model` adds a registered kind's
CORRECTED_KINDS: list[str] = [k + CORRECTION_SUFFIX for k, c in MODELS.items() if not c.multi_height]


def register_model(cls: type[Model]) -> type[Model]:
    """Add the model class ``cls`` to the registry :data:`MODELS` under ``cls.kind`` (and its
    residual-corrected kind to :data:`CORRECTED_KINDS` when it maps one height); returns ``cls``,
    so that it serves as a class decorator.  The one public way to add a kind.

    The class is checked for what the rest of the package reads of it (InputError naming the
    declaration): a new ``kind`` (a non-empty name without the corrected suffix), ``param_names``,
    ``height_mode`` (a :class:`HeightMode`) and ``export_formats`` (formats of
    :data:`eyetohand.models.forms.EXPORT_FORMATS`, the lookup table among them)."""
    if not (isinstance(cls, type) and issubclass(cls, Model)):
        raise InputError(f"a model to register must be a subclass of Model; got {cls!r}")
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind.strip() or kind == "auto" or kind.endswith(CORRECTION_SUFFIX):
        raise InputError(f"{cls.__name__}.kind must be a name other than 'auto', without {CORRECTION_SUFFIX!r}; "
                         f"got {kind!r}")
    if MODELS.get(kind, cls) is not cls:
        raise InputError(f"model kind {kind!r} is registered already ({MODELS[kind].__name__})")
    names = getattr(cls, "param_names", None)
    if not (isinstance(names, (list, tuple)) and names and all(isinstance(n, str) for n in names)):
        raise InputError(f"{cls.__name__}.param_names must be a list of names, one per parameter")
    if not isinstance(cls.height_mode, HeightMode):
        raise InputError(f"{cls.__name__}.height_mode must be a HeightMode; got {cls.height_mode!r}")
    if LUT not in cls.export_formats or not set(cls.export_formats) <= set(EXPORT_FORMATS):
        raise InputError(f"{cls.__name__}.export_formats must be formats of {', '.join(EXPORT_FORMATS)}, with "
                         f"{LUT!r} (every map goes into a lookup table); got {cls.export_formats!r}")
    MODELS[kind] = cls
    if not cls.multi_height and kind + CORRECTION_SUFFIX not in CORRECTED_KINDS:
        CORRECTED_KINDS.append(kind + CORRECTION_SUFFIX)
    return cls


def catalogue() -> list[dict[str, Any]]:
    """Every kind :func:`get_model` knows, for a menu (the service's ``/api/models``): kind, summary,
    whether it maps at several heights, its fewest pairs, whether it is a corrected kind and its
    export formats; the registry's kinds first, in order, then the corrected ones."""
    out = []
    for kind in list(MODELS) + CORRECTED_KINDS:
        cls = get_model(kind)
        out.append({"kind": kind, "summary": cls.summary, "multi_height": bool(cls.multi_height),
                    "min_pairs": int(cls.min_pairs()), "corrected": issubclass(cls, CorrectedModel),
                    "export_formats": list(cls.export_formats)})
    return out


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
    expected = cls.n_parameters()
    if arr.size != expected:
        raise CalibrationFileError(f"model {kind!r} has {expected} parameters; the file has {arr.size}")
    return cls.from_state(arr, state)


__all__ = ["CORRECTED_KINDS", "CorrectedModel", "HeightMode", "MODELS", "MinimalSampler", "Model", "Sampling",
           "catalogue", "corrected", "get_model", "model_from_dict", "register_model"]
