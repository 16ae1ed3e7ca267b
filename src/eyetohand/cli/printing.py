"""What several commands print the same way: the outlier report of a fit, its warnings, tables."""

from __future__ import annotations

import math
from typing import Any, Iterable

from ..core.formatting import length


def fit_lines(cal: Any) -> list[str]:
    """What ``calibrate`` (and ``calibrate --update``) print after the fit: the calibration's
    summary (:meth:`Calibration.summary`), its outlier report (how many pairs were rejected, above
    which residual, the report's note, then each rejected pair) and its warnings."""
    out = [cal.summary()]
    rep = cal.outliers
    if rep is not None:
        u = cal.units
        above = f" (residual above about {length(rep.threshold, u)})" if math.isfinite(rep.threshold) else ""
        note = f"; {rep.note}" if rep.note else ""
        out.append(f"outliers: {len(rep.rejected)} of {len(cal.pairs)} pairs rejected{above}{note}")
        out += [f"  rejected pair {r.id}: residual {length(r.residual, u)}" for r in rep.rejected]
    return out


def warning_lines(cal: Any) -> list[str]:
    """The fit's warnings, one ``warning: ...`` line each."""
    return [f"warning: {w}" for w in cal.diagnostics.get("warnings", [])]


def table(rows: list[list[str]], left: Iterable[int] = (0,), sep: str = " ", indent: str = "") -> list[str]:
    """``rows`` (the header first) as aligned text lines: the columns ``left`` flush left, the
    others flush right, ``sep`` between columns, each line after ``indent``, no trailing blanks."""
    left = set(left)
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    return [indent + sep.join(c.ljust(w) if j in left else c.rjust(w)
                              for j, (c, w) in enumerate(zip(r, widths))).rstrip() for r in rows]


__all__ = ["fit_lines", "table", "warning_lines"]
