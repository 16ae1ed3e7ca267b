"""Lengths as the tools print them: enough digits for the robot unit and for the size of the error.

A fixed ``.4f`` reads well in millimetres (0.1 um) but prints a 30 um error in metres as
``0.0000 m``.  Here the number of decimals is the unit's (the same resolution, 1e-4 mm, in every
unit), or more when that would leave fewer than three significant digits of the smallest value
shown; values far below that resolution are printed in exponent form rather than as a row of zeros.
"""

from __future__ import annotations

import math
from typing import Iterable

from .units import UNIT_TO_MM

#: significant digits every printed length keeps (at least)
SIGNIFICANT = 3
#: resolution of a printed length when its size does not ask for more, in mm
RESOLUTION_MM = 1e-4
#: decimals beyond the unit's own (:func:`length_decimals` of no values) past which
#: :func:`format_lengths` writes exponent form
EXPONENT_AFTER = 3


def decimals_for(resolution_mm: float, units: str) -> int:
    """Decimals that write a length in ``units`` to ``resolution_mm`` millimetres."""
    return max(0, math.ceil(-math.log10(resolution_mm / UNIT_TO_MM.get(units, 1.0)) - 1e-9))


def length_decimals(values: Iterable[float], units: str) -> int:
    """Decimals that print every one of ``values`` (in ``units``) with the unit's resolution and
    at least :data:`SIGNIFICANT` significant digits of the smallest non-zero one."""
    base = decimals_for(RESOLUTION_MM, units)
    finite = [abs(v) for v in values if math.isfinite(v) and v != 0]
    if not finite:
        return base
    need = SIGNIFICANT - 1 - math.floor(math.log10(min(finite)))
    return max(base, need)


#: resolution of a coordinate written to a CSV file (``map``), in mm: 1 nm, far below any cell's error
CSV_RESOLUTION_MM = 1e-6


def csv_decimals(units: str) -> int:
    """Decimals of a coordinate in a CSV file: :data:`CSV_RESOLUTION_MM` in every unit
    (6 in mm, 9 in m, 3 in um)."""
    return decimals_for(CSV_RESOLUTION_MM, units)


def format_lengths(values: Iterable[float], units: str) -> list[str]:
    """``values`` printed with one number of decimals (:func:`length_decimals`); a value
    below a thousandth of the unit's resolution in exponent form (``3.2e-09``)."""
    values = [float(v) for v in values]
    d = length_decimals(values, units)
    base = length_decimals([], units)
    if d > base + EXPONENT_AFTER:       # far below the resolution: a noise-free fit, say
        return [f"{v:.{SIGNIFICANT}g}" for v in values]
    return [f"{v:.{d}f}" for v in values]


def fit_summary(cal) -> str:
    """The lines ``calibrate`` prints after the fit (:meth:`Calibration.summary`)."""
    return cal.summary()
