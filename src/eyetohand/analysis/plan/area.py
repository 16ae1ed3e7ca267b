"""The work area of a plan: its corners (parsed, checked, completed), the bilinear map over it and its
sides (the module docstring of :mod:`eyetohand.analysis.plan`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...core.errors import DegenerateError, InputError


def parse_corners(text: str) -> np.ndarray:
    """Corners (K, 3) from ``"x,y,z;x,y,z;x,y,z[;x,y,z]"`` (InputError naming the bad part)."""
    if not isinstance(text, str) or not text.strip():
        raise InputError("--corners is empty; give 3 or 4 corners as 'x,y,z;x,y,z;x,y,z'")
    parts = [p for p in text.strip().strip(";").split(";")]
    if len(parts) not in (3, 4):
        raise InputError(f"--corners: give 3 or 4 corners separated by ';'; got {len(parts)}")
    out = []
    for k, part in enumerate(parts, 1):
        vals = [v.strip() for v in part.split(",")]
        if len(vals) != 3:
            hint = " (use '.' as the decimal mark)" if len(vals) > 3 else ""
            raise InputError(f"corner {k} ({part.strip()!r}) must be three numbers x,y,z{hint}")
        row = []
        for name, v in zip("xyz", vals):
            try:
                f = float(v)
            except ValueError:
                raise InputError(f"corner {k}: {name} is not a number ({v!r})") from None
            if not math.isfinite(f):
                raise InputError(f"corner {k}: {name} is {v!r}; every value must be finite")
            row.append(f)
        out.append(row)
    return check_corners(np.array(out))


def check_corners(corners: Any) -> np.ndarray:
    """Validated corners (K, 3), K = 3 or 4 (InputError saying what is wrong)."""
    try:
        c = np.asarray(corners, dtype=float)
    except (TypeError, ValueError):
        raise InputError("`corners` must be 3 or 4 points x, y, z") from None
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] not in (3, 4):
        raise InputError(f"`corners` must be 3 or 4 points x, y, z (shape (3, 3) or (4, 3)); got shape {c.shape}")
    if not np.isfinite(c).all():
        raise InputError(f"corner {int(np.argwhere(~np.isfinite(c))[0, 0]) + 1} is not finite")
    return c


def area_corners(corners: Any) -> tuple[np.ndarray, str]:
    """The four corners (4, 3) of the area and its shape (``"parallelogram"`` or ``"quadrilateral"``).

    Raises
    ------
    DegenerateError
        Two corners are the same point, or the corners are (nearly) on one line.
    InputError
        The corners are at different heights, or four corners are not in order around a convex area.
    """
    c = check_corners(corners)
    xy = c[:, :2]
    span = float(np.ptp(xy, axis=0).max())
    for i in range(len(c)):
        for j in range(i + 1, len(c)):
            if np.linalg.norm(xy[i] - xy[j]) <= 1e-6 * max(span, 1e-300):
                raise DegenerateError(f"corners {i + 1} and {j + 1} are the same point; the corners must span an area")
    s = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    if s[1] < 1e-3 * s[0]:
        raise DegenerateError(
            f"the corners are on one line (spread across it {s[1] / s[0]:.1e} of the spread along it); "
            "they must span the work area")
    tol = max(1e-3 * span, 1e-9)                 # one height, as docs/conventions.md counts it
    if np.ptp(c[:, 2]) > tol:
        raise InputError(
            f"the corners are at different heights (z = {c[:, 2].min():g} .. {c[:, 2].max():g}, more than "
            f"1e-3 of the area's span apart); jog every corner at the working height")
    shape = "quadrilateral"
    if len(c) == 3:
        c = np.vstack([c, c[0] + c[2] - c[1]])
        shape = "parallelogram"
    e = np.roll(c[:, :2], -1, axis=0) - c[:, :2]
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    if not (np.all(cross > 0) or np.all(cross < 0)):
        raise InputError(
            "the four corners are not in order around a convex area (give them in order around it, "
            "for example clockwise; two of them may be swapped)")
    return c, shape


def bilinear(corners4: np.ndarray, s: Any, t: Any) -> np.ndarray:
    """Points (N, 3) ``X(s, t)`` of the bilinear area over ``corners4`` (4, 3) at ``s, t`` (N,)."""
    s = np.asarray(s, dtype=float)[:, None]
    t = np.asarray(t, dtype=float)[:, None]
    c0, c1, c2, c3 = corners4
    return (1 - s) * (1 - t) * c0 + s * (1 - t) * c1 + s * t * c2 + (1 - s) * t * c3


def side_lengths(corners4: np.ndarray) -> tuple[float, float]:
    """Mean lengths of the sides along ``s`` (c0-c1, c3-c2) and along ``t`` (c0-c3, c1-c2)."""
    c = corners4[:, :2]
    ls = 0.5 * (np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[3]))
    lt = 0.5 * (np.linalg.norm(c[3] - c[0]) + np.linalg.norm(c[2] - c[1]))
    return float(ls), float(lt)
