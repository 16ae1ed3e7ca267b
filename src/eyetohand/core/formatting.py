"""Lengths as the tools print them: the one rule of the command line, the library's sentences and
(served by the service, :func:`length_rule`) the page.

Two forms, each chosen by what is shown:

* **A column of lengths** (a table, the fit's rms and max, a position): one number of decimals for
  the column, :func:`length_decimals`, written by :func:`format_lengths`.  A fixed ``.4f`` reads
  well in millimetres (0.1 um) but prints a 30 um error in metres as ``0.0000 m``; here the number
  of decimals is the unit's (the same resolution, :data:`RESOLUTION_MM`, in every unit), or more
  when that would leave fewer than :data:`SIGNIFICANT` significant digits of the smallest value
  shown; values far below that resolution are printed in exponent form rather than as a row of
  zeros.  A coordinate written to a CSV file has :func:`csv_decimals`.
* **A length in a sentence** (``rms 0.01234 mm``): :func:`length`, with the significant digits of
  its role: :data:`MEASURED` (4) for a measured or computed value the reader may compare (an rms,
  a max, a tolerance, a noise sigma), :data:`ESTIMATE` (3) for a size said in words (a drift's
  size, a figure's label, an expected error quoted in advice), :data:`SPREAD` (2) for the
  uncertainty of a length (a standard error).  :func:`significant` is the same without the unit
  (a table column headed by its unit).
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
    base = unit_decimals(units)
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
    base = unit_decimals(units)
    if d > base + EXPONENT_AFTER:       # far below the resolution: a noise-free fit, say
        return [f"{v:.{SIGNIFICANT}g}" for v in values]
    return [f"{v:.{d}f}" for v in values]


#: significant digits of a length in a sentence: a measured or computed value (rms, max, tolerance, sigma)
MEASURED = 4
#: ... a size said in words (a drift's size, a figure's label, an expected error quoted in advice)
ESTIMATE = 3
#: ... the uncertainty of a length (a standard error)
SPREAD = 2


def significant(value: float, digits: int = MEASURED, sign: bool = False) -> str:
    """``value`` with ``digits`` significant digits (``%g``: exponent form below 1e-4), ``+`` on
    positive values with ``sign``."""
    return f"{value:{'+' if sign else ''}.{digits}g}"


def length(value: float, units: str, digits: int = MEASURED, sign: bool = False) -> str:
    """A length in a sentence: ``value`` with ``digits`` significant digits (the role's:
    :data:`MEASURED`, :data:`ESTIMATE`, :data:`SPREAD`), then its unit: ``0.01234 mm``."""
    return f"{significant(value, digits, sign)} {units}"


def unit_decimals(units: str) -> int:
    """Decimals of a length in ``units`` at :data:`RESOLUTION_MM` (4 in mm, 7 in m, 1 in um): a
    column of lengths before anything says how small they are (:func:`length_decimals` of no value)."""
    return decimals_for(RESOLUTION_MM, units)


def length_rule() -> dict[str, object]:
    """The column rule as data, for a client that formats lengths itself (the page): the
    significant digits kept, the resolution, and each known unit's decimals at that resolution
    (``unit_decimals``) and in a CSV file (``csv_decimals``).  A client prints a column of values
    with ``max(unit_decimals[u], significant - 1 - floor(log10(smallest non-zero |value|)))``
    decimals, as :func:`length_decimals` does."""
    return {"significant": SIGNIFICANT, "resolution_mm": RESOLUTION_MM,
            "unit_decimals": {u: unit_decimals(u) for u in UNIT_TO_MM},
            "csv_decimals": {u: csv_decimals(u) for u in UNIT_TO_MM}}
