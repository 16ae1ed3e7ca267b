"""What the registry's operations refuse with, each mapped by the service to its HTTP status."""

from __future__ import annotations

from . import actions as A
from .actions import ChangePreview
from .schema import RegistryError


class UnknownCalibration(KeyError):
    """No calibration with this id (the service answers 404)."""

    def __init__(self, cid: str):
        super().__init__(cid)
        self.cid = cid

    def __str__(self) -> str:
        return f"no calibration with id {self.cid!r}"


class UnknownCell(KeyError):
    """No cell of this name (404)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"no cell named {self.name!r}"


class Conflict(Exception):
    """The change contradicts the registry's state (409): the cell exists, is not empty, ..."""


class NoActiveCalibration(KeyError):
    """The cell exists and has no active calibration (409); its message is
    :func:`~.actions.no_active_sentence`, what every interface answers."""

    def __init__(self, cell: str):
        super().__init__(cell)
        self.cell = cell

    def __str__(self) -> str:
        return A.no_active_sentence(self.cell)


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
