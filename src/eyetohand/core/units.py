"""Robot length units and their factors to millimetres."""

from __future__ import annotations

from .errors import InputError

#: factor that turns one unit into millimetres
UNIT_TO_MM = {"mm": 1.0, "m": 1000.0, "cm": 10.0, "um": 1e-3, "in": 25.4}


def check_units(units: str) -> str:
    """Return ``units`` if it is known, else raise :class:`InputError`."""
    if units not in UNIT_TO_MM:
        raise InputError(
            f"unknown robot unit {units!r}; use one of {', '.join(UNIT_TO_MM)}"
        )
    return units
