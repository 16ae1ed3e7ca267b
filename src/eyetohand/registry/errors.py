"""What the registry's operations refuse with, each mapped by the service to its HTTP status."""

from __future__ import annotations

from . import actions as A
from .actions import ChangePreview
from .schema import RegistryError


class _Missing(KeyError):
    """A name or id the registry has nothing for; its message is ``sentence`` with it."""

    sentence = "{!r}"

    def __init__(self, key: str):
        super().__init__(key)
        self.key = key

    def __str__(self) -> str:
        return self.sentence.format(self.key)


class UnknownCalibration(_Missing):
    """No calibration with this id (the service answers 404); ``cid`` is the id."""

    sentence = "no calibration with id {!r}"
    cid = property(lambda self: self.key)


class UnknownCell(_Missing):
    """No cell of this name (404); ``name`` is the name."""

    sentence = "no cell named {!r}"
    name = property(lambda self: self.key)


class Conflict(Exception):
    """The change contradicts the registry's state (409): the cell exists, is not empty, ..."""


class NoActiveCalibration(_Missing):
    """The cell exists and has no active calibration (409); its message is
    :func:`~.actions.no_active_sentence`, what every interface answers; ``cell`` is the cell."""

    cell = property(lambda self: self.key)

    def __str__(self) -> str:
        return A.no_active_sentence(self.key)


class NeedsConfirmation(Conflict):
    """The action changes what the robot gets in a way that must be confirmed (409): activating a
    version of another geometry (``needs`` ``geometry``) or deleting the active version
    (``deactivate``).  ``preview`` is the :class:`~.actions.ChangePreview` that says why."""

    def __init__(self, preview: ChangePreview, message: str | None = None):
        super().__init__(message or preview.refusal)
        self.preview = preview
        self.needs = preview.needs


__all__ = ["Conflict", "NeedsConfirmation", "NoActiveCalibration", "RegistryError", "UnknownCalibration",
           "UnknownCell"]
