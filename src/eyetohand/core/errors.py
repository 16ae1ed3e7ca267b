"""Exception types of eyetohand.

Every problem a user can cause has its own type, all derived from
:class:`EyetohandError`.  The CLI and the web service catch that base class
and print its message; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from typing import Any


class EyetohandError(Exception):
    """Base class of every error that is the input's fault, not the code's."""


class InputError(EyetohandError, ValueError):
    """A point-pair file, array or request is malformed (names row and column)."""


class DegenerateError(EyetohandError, ValueError):
    """The pairs cannot determine the chosen model (too few, collinear, ...)."""


class CalibrationFileError(EyetohandError, ValueError):
    """A calibration file cannot be read or fails validation."""


class MappingError(EyetohandError, ValueError):
    """A calibration is asked to map a point it cannot map (e.g. another height).

    When one point of a request is at fault, ``index`` is its position in the request and
    ``reason`` the message without the point's name (:meth:`at` makes such an error, its
    message ``"point i: reason"``); an interface that names its points otherwise (a file's line,
    ``points[i]``) says so with :meth:`named`.  Else ``index`` is None and ``reason`` the message.
    """

    def __init__(self, message: str, index: int | None = None, reason: str | None = None):
        super().__init__(message)
        self.index = index
        self.reason = message if reason is None else reason

    @classmethod
    def at(cls, index: int, reason: str, single: bool = False) -> "MappingError":
        """The error of point ``index`` (``single``: the request was one point, which is not numbered)."""
        return cls(reason if single else f"point {index}: {reason}", index, reason)

    def named(self, name: Any) -> "MappingError":
        """This error with its point called ``name(index)`` (or ``name`` itself, a string) instead of
        ``point i``; itself when it is not about one point."""
        if self.index is None:
            return self
        label = name(self.index) if callable(name) else name
        return MappingError(f"{label}: {self.reason}", self.index, self.reason)


class DetectionError(EyetohandError):
    """An image could not be read or holds no usable target."""
