"""Exception types of eyetohand.

Every problem a user can cause has its own type, all derived from
:class:`EyetohandError`.  The CLI and the web service catch that base class
and print its message; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class EyetohandError(Exception):
    """Base class of every error that is the input's fault, not the code's."""


class InputError(EyetohandError, ValueError):
    """A point-pair file, array or request is malformed (names row and column)."""


class DegenerateError(EyetohandError, ValueError):
    """The pairs cannot determine the chosen model (too few, collinear, ...)."""


class CalibrationFileError(EyetohandError, ValueError):
    """A calibration file cannot be read or fails validation."""


class MappingError(EyetohandError, ValueError):
    """A calibration is asked to map a point it cannot map (e.g. another height)."""


class DetectionError(EyetohandError):
    """An image could not be read or holds no usable target."""
