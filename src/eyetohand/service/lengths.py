"""The length rule of :mod:`eyetohand.core.formatting` as data, for the page.

``GET /api/features`` serves it as ``length_format``; the page's ``static/format.js`` applies it,
so the page prints a length with the digits the command line prints for it
(``tests/service/test_browser.py`` compares the two on a grid of values in every unit).
"""

from __future__ import annotations

from typing import Any

from ..core.formatting import EXPONENT_AFTER, SIGNIFICANT, length_decimals
from ..core.units import UNIT_TO_MM


def length_format() -> dict[str, Any]:
    """``{"significant", "decimals": {unit: d}, "exponent_after", "unit_to_mm": {unit: factor}}``.

    A group of lengths in ``unit`` whose smallest non-zero magnitude is ``s`` is printed with
    ``max(decimals[unit], significant - 1 - floor(log10(s)))`` decimals
    (:func:`~eyetohand.core.formatting.length_decimals`), or with ``significant`` significant
    digits in Python's ``g`` form when that is more than ``decimals[unit] + exponent_after``
    (:func:`~eyetohand.core.formatting.format_lengths`).
    """
    return {"significant": SIGNIFICANT,
            "decimals": {u: length_decimals([], u) for u in UNIT_TO_MM},
            "exponent_after": EXPONENT_AFTER,
            "unit_to_mm": dict(UNIT_TO_MM)}
