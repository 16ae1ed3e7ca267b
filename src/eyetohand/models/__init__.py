"""Calibration models, one interface (:class:`Model`) and one registry (:data:`MODELS`)."""

from .base import MODELS, Model, get_model, register_model
from . import paper  # noqa: F401  (registers)
from . import affine, similarity, homography, poly, lens, multiheight  # noqa: F401,E402  (register)

__all__ = ["MODELS", "Model", "get_model", "register_model"]
