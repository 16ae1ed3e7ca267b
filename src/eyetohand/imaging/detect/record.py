"""What a detection says: the statuses, the polarities and the :class:`Detection` record."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

OK = "ok"
NO_TARGET = "no target"
NO_CIRCLE = "no circle on the strip"
CUT = "circle cut by the image border"
HIDDEN = "circle partly hidden"
TWO = "two candidate circles"
UNREADABLE = "unreadable image"

#: the ``polarity`` of :func:`~eyetohand.imaging.detect.detect_target`: dark circle on a bright strip, bright on dark,
#: or either (each image looked at both ways)
POLARITIES = ("dark", "bright", "auto")
#: every status a detection can have
STATUSES = (OK, NO_TARGET, NO_CIRCLE, CUT, HIDDEN, TWO, UNREADABLE)


@dataclass
class Detection:
    """The target found in one image, or why there is none.

    Attributes
    ----------
    u, v : float
        Circle centre in pixels (NaN when ``status`` is not ``"ok"``).
    radius : float
        Circle radius in pixels (edge of the fitted blurred disc).
    contrast : float
        Strip level minus circle level at the circle, in grey levels.
    circularity : float
        ``4 pi area / perimeter^2`` of the thresholded circle (1 for a disc;
        a digitised disc of radius 7 px scores about 0.9).
    axis_ratio, angle : float
        The circle seen at an angle is an ellipse: minor over major axis (1 for a
        circle) and the major axis' direction (degrees 0-180 from ``+u`` towards
        ``+v``).  ``radius`` is then the radius of the circle of the same area.
    status : str
        ``"ok"`` or the reason there is no target (one of :data:`STATUSES`).
    message : str
        Details for people: what was measured and which test failed.
    """

    u: float = math.nan
    v: float = math.nan
    radius: float = math.nan
    contrast: float = math.nan
    circularity: float = math.nan
    axis_ratio: float = math.nan
    angle: float = math.nan
    status: str = OK
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def uv(self) -> np.ndarray:
        return np.array([self.u, self.v])

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def fail(status: str, message: str, **known: float) -> Detection:
    """A detection with no target: its reason ``status`` and the ``message`` saying why."""
    return Detection(status=status, message=message, **known)


@dataclass(frozen=True)
class Limits:
    """The checked options of :func:`~eyetohand.imaging.detect.detect_target` (see there): the
    radius range (px), the least contrast (grey levels), the strip's brightness ratio, the
    residual limit (in noise sigmas) and the flattest axis ratio taken for a circle."""

    min_radius: float
    max_radius: float
    min_contrast: float
    strip_ratio: float
    max_residual: float
    min_axis_ratio: float
