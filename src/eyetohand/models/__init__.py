"""Calibration models, one interface (:class:`Model`) and one registry (:data:`MODELS`)."""

from .base import MODELS, Model, get_model, register_model
from . import paper  # noqa: F401  (registers)

__all__ = ["MODELS", "Model", "get_model", "register_model"]
