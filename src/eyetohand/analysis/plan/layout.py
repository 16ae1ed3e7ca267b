"""The plan itself: the grid over the area, the edge positions, the heights and the rotation poses in
visiting order (:func:`plan`), its CSV and summary (:class:`Plan`), and a plan read back from its CSV
(:func:`read_positions`); the module docstring of :mod:`eyetohand.analysis.plan`."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ...core.errors import InputError
from ...core.io import atomic_write_text
from ...core.units import UNIT_TO_MM, check_units
from ...data.pairs import parse_number, read_table
from ...models import MODELS, HomographyModel
from .area import area_corners, bilinear, side_lengths
from .prediction import AUTO_PLANS_FOR, Prediction, evaluate, has_lens

#: default grid: at least this many positions per model parameter
POSITIONS_PER_PARAMETER = 1.5
#: default margin: this fraction of the shorter side
MARGIN_FRACTION = 0.05


def default_grid(cls: type, ls: float, lt: float, n_heights: int = 1) -> tuple[int, int]:
    """(rows along t, cols along s): the smallest grid with at least
    :data:`POSITIONS_PER_PARAMETER` positions per parameter over all heights,
    at least 3 along each side, spacing nearly equal along the two sides."""
    need = max(math.ceil(POSITIONS_PER_PARAMETER * cls.n_parameters() / n_heights), int(cls.min_pairs()), 9)
    long_, short = max(ls, lt), min(ls, lt)
    n_short = 3
    while True:
        n_long = max(3, round((n_short - 1) * long_ / short) + 1)
        if n_short * n_long >= need:
            break
        n_short += 1
    return (n_short, n_long) if lt <= ls else (n_long, n_short)


# --------------------------------------------------------------------------- the plan

@dataclass
class Plan:
    """Robot positions to visit for a calibration, and their predicted error.

    Attributes
    ----------
    positions : (M, 3) ndarray
        Robot x, y, z in visiting order, robot units.
    rz : (M,) ndarray or None
        Tool angle about its z axis, degrees from the jog orientation (0 for the
        calibration positions); None without rotation poses.
    kinds : list of str
        ``"grid"``, ``"edge"`` (extra position on the outer ring) or ``"rotation"`` per position.
    model : str
        The model planned for.
    corners : (4, 3) ndarray
        The area (a completed parallelogram when three corners were given).
    shape : str
        ``"parallelogram"`` or ``"quadrilateral"``.
    grid : (rows, cols)
        Rows along the side c0-c3, columns along c0-c1.
    margin : float
        Inset of the grid, robot units.
    heights : list of float
    units : str
    prediction : Prediction
    """

    positions: np.ndarray
    rz: np.ndarray | None
    kinds: list[str]
    model: str
    corners: np.ndarray
    shape: str
    grid: tuple[int, int]
    margin: float
    heights: list[float]
    units: str
    prediction: Prediction

    @property
    def calibration_positions(self) -> np.ndarray:
        """The positions (N, 3) that become calibration pairs (all but the rotation poses)."""
        return self.positions[np.array([k != "rotation" for k in self.kinds])]

    def to_csv(self) -> str:
        """``id,x,y,z[,rz]``, one row per position in visiting order (ids 1, 2, ...)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["id", "x", "y", "z"] + (["rz"] if self.rz is not None else []))
        d = decimals(self.corners)
        for i, p in enumerate(self.positions):
            row = [str(i + 1)] + [f"{v:.{d}f}" for v in p]
            if self.rz is not None:
                row.append(f"{self.rz[i]:.3f}")
            w.writerow(row)
        return buf.getvalue()

    def save(self, path: str | Path) -> None:
        """Write :meth:`to_csv` atomically."""
        atomic_write_text(path, self.to_csv())

    def summary(self) -> list[str]:
        """What was planned and its predicted error, one line each."""
        u = self.units
        n_grid = self.kinds.count("grid")
        n_edge = self.kinds.count("edge")
        n_rot = self.kinds.count("rotation")
        cls = MODELS[self.model]
        ls, lt = side_lengths(self.corners)
        at = (f"z = {self.heights[0]:g}" if len(self.heights) == 1
              else "heights z = " + ", ".join(f"{h:g}" for h in self.heights))
        lines = [f"area: {self.shape} {ls:.4g} x {lt:.4g} {u} at {at}"
                 + ("; fourth corner completed at " + ", ".join(f"{v:g}" for v in self.corners[3])
                    if self.shape == "parallelogram" else "")]
        per = f" at each of {len(self.heights)} heights" if len(self.heights) > 1 else ""
        what = f"{n_grid} grid positions ({self.grid[0]} x {self.grid[1]}{per}, margin {self.margin:.4g} {u})"
        if n_edge:
            what += f" + {n_edge} edge positions"
        if n_rot:
            r = self.rz[np.array([k == "rotation" for k in self.kinds])]
            what += f" + {n_rot} rotation poses (rz {r.min():g} .. {r.max():g} deg at the centre)"
        lines.append(f"plan for model {self.model} ({cls.n_parameters()} parameters): {what}")
        p = self.prediction
        lines.append(p.line())
        cam = p.cell.camera
        robot = p.cell.robot_noise * UNIT_TO_MM[p.cell.units] / UNIT_TO_MM[u]
        lines.append(f"simulated camera: {cam.width} x {cam.height} px, {p.robot_per_px:.4g} {u}/px, "
                     f"k1 = {cam.k1:g}; noise per coordinate {p.cell.pixel_noise:g} px and "
                     f"{robot:g} {u} (robot), {p.noise_sigma:.3g} {u} together")
        return lines


def decimals(corners: np.ndarray) -> int:
    """Decimals of the written positions: a resolution of at most 1e-5 of the area's span."""
    span = float(np.ptp(corners[:, :2], axis=0).max())
    return int(min(9, max(3, math.ceil(-math.log10(1e-5 * span)))))


def serpentine(rows: int, cols: int) -> np.ndarray:
    """Indices (rows*cols,) into a row-major grid, rows alternating direction (short robot travel)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    idx[1::2] = idx[1::2, ::-1]
    return idx.ravel()


def insert_cheapest(route: np.ndarray, extra: np.ndarray) -> list[int]:
    """Order of ``route`` (N, 2) points with each ``extra`` (K, 2) point inserted where it adds the
    least travel (never before the first); returns indices into ``concat(route, extra)``."""
    order = list(range(len(route)))
    pts = np.vstack([route, extra])
    for k in range(len(extra)):
        q = pts[len(route) + k]
        p = pts[order]
        d_prev = np.linalg.norm(p - q, axis=1)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        cost = d_prev[:-1] + d_prev[1:] - seg                  # insert between i and i + 1
        best = int(np.argmin(cost)) if len(cost) else 0
        if len(cost) == 0 or d_prev[-1] < cost[best]:      # the route keeps its first position
            order.append(len(route) + k)
        else:
            order.insert(best + 1, len(route) + k)
    return order


def plan(corners: Any, model: str = HomographyModel.kind, grid: tuple[int, int] | None = None,
         margin: float | None = None, rotation_poses: int = 0, rotation_arc: float = 90.0,
         heights: Sequence[float] | None = None, edges: bool | None = None, units: str = "mm",
         cell: Any = None, trials: int = 5, seed: int = 0, **camera: Any) -> Plan:
    """Robot positions for calibrating ``model`` over the area of ``corners``, and their predicted error.

    Parameters
    ----------
    corners : (3, 3) or (4, 3) array_like
        Robot x, y, z of three consecutive corners of a parallelogram, or of the four
        corners of a convex quadrilateral in order (module docstring).
    model : str
        A key of :data:`eyetohand.models.MODELS`, or ``"auto"`` (plans for ``lens``).
    grid : (rows, cols), optional
        Rows along c0-c3, columns along c0-c1 (default: :func:`default_grid`).
    margin : float, optional
        Inset of the grid from the area's sides, robot units (default: 5 % of the shorter side).
    rotation_poses : int
        Poses with the tool turned about its z axis at the area centre (0, or at least 2).
    rotation_arc : float
        Degrees spanned by the rotation poses (centred on the jog orientation), 0 < arc <= 360.
    heights : sequence of float, optional
        Heights of the grid for a multi-height model (at least two); the corners then give x, y only.
    edges : bool, optional
        Extra positions midway on the outer ring (default: for models with lens distortion).
    units : str
        Robot unit of ``corners``.
    cell : Cell, optional
        Virtual cell of the predicted error (default: :func:`nominal_cell`; ``camera`` settings
        ``image_size``, ``fill``, ``pixel_noise``, ``robot_noise`` adjust it).
    trials : int
        Noise draws of the simulated check error.
    seed : int

    Returns
    -------
    Plan
    """
    check_units(units)
    kind = AUTO_PLANS_FOR if model == "auto" else model
    if kind not in MODELS:
        raise InputError(f"unknown model {model!r}; choose one of auto, {', '.join(MODELS)}")
    cls = MODELS[kind]
    c4, shape = area_corners(corners)
    hs = _plan_heights(cls, kind, c4, heights)
    ls, lt = side_lengths(c4)
    margin = _checked_margin(margin, ls, lt, units)
    rows, cols = default_grid(cls, ls, lt, len(hs)) if grid is None else _checked_grid(grid)
    _check_rotation(rotation_poses, rotation_arc)
    use_edges = has_lens(cls) if edges is None else bool(edges)
    layer, layer_kinds = _one_height_route(c4, rows, cols, margin / ls, margin / lt, use_edges)
    positions, kinds = [], []
    for k, h in enumerate(hs):
        L = layer.copy() if k % 2 == 0 else layer[::-1].copy()  # the next height starts where this one ended
        L[:, 2] = h
        positions.append(L)
        kinds += layer_kinds if k % 2 == 0 else layer_kinds[::-1]
    rz = None
    if rotation_poses:
        centre = bilinear(c4, [0.5], [0.5])
        centre[:, 2] = hs[0]
        positions.append(np.repeat(centre, rotation_poses, axis=0))
        kinds += ["rotation"] * rotation_poses
        n_cal = sum(len(p) for p in positions[:-1])
        rz = np.concatenate([np.zeros(n_cal), np.linspace(-rotation_arc / 2, rotation_arc / 2, rotation_poses)])
    pos = np.round(np.vstack(positions), decimals(c4))          # the plan is what the CSV says
    cal_pos = pos[np.array([k != "rotation" for k in kinds])]
    pred = evaluate(cal_pos, kind, c4, cell=cell, units=units, trials=trials, seed=seed, heights=hs, **camera)
    return Plan(positions=pos, rz=rz, kinds=kinds, model=kind, corners=c4, shape=shape, grid=(rows, cols),
                margin=margin, heights=hs, units=units, prediction=pred)


def _plan_heights(cls: type, kind: str, c4: np.ndarray, heights: Sequence[float] | None) -> list[float]:
    """The grid's heights: two or more given ones for a multi-height model, else the one working
    height (the corners', or the one given)."""
    if heights is not None:
        heights = list(heights)
        if not heights or not all(isinstance(h, (int, float, np.number)) and math.isfinite(h) for h in heights):
            raise InputError(f"`heights` must be finite numbers (one or more); got {heights!r}")
    if cls.multi_height:
        if heights is None or len({float(h) for h in heights}) < 2:
            raise InputError(f"model {kind!r} maps at several heights: give two or more `heights` for the grid")
        hs = [float(h) for h in heights]
        if not all(math.isfinite(h) for h in hs):
            raise InputError("every height must be finite")
        return hs
    if heights is not None and len({float(h) for h in heights}) > 1:
        raise InputError(f"model {kind!r} maps one working height; `heights` are only for the multi-height "
                         "models (or leave them out: the corners give the height)")
    return [float(c4[:, 2].mean())] if heights is None else [float(next(iter(heights)))]


def _checked_margin(margin: Any, ls: float, lt: float, units: str) -> float:
    """The grid's inset (default :data:`MARGIN_FRACTION` of the shorter side), below a quarter of
    the shorter side."""
    if margin is None:
        margin = MARGIN_FRACTION * min(ls, lt)
    try:
        margin = float(margin)
    except (TypeError, ValueError):
        raise InputError(f"`margin` must be a number; got {margin!r}") from None
    if not math.isfinite(margin) or margin < 0:
        raise InputError(f"`margin` must be >= 0; got {margin!r}")
    if margin >= 0.25 * min(ls, lt):
        raise InputError(f"the margin {margin:g} {units} leaves too little of the area ({ls:.4g} x {lt:.4g} {units}); "
                         f"it must be below a quarter of the shorter side ({0.25 * min(ls, lt):.4g} {units})")
    return margin


def _checked_grid(grid: Any) -> tuple[int, int]:
    """A given grid (rows, cols): two integers, at least 2 x 2, at most 10000 positions."""
    try:
        rows, cols = (int(g) for g in grid)
    except (TypeError, ValueError):
        raise InputError(f"`grid` must be two integers (rows, cols); got {grid!r}") from None
    if rows < 2 or cols < 2:
        raise InputError(f"`grid` must be at least 2 x 2; got {rows} x {cols}")
    if rows * cols > 10_000:
        raise InputError(f"`grid` {rows} x {cols} has more than 10000 positions")
    return rows, cols


def _check_rotation(rotation_poses: Any, rotation_arc: Any) -> None:
    if isinstance(rotation_poses, bool) or not isinstance(rotation_poses, (int, np.integer)) \
            or rotation_poses < 0 or rotation_poses == 1:
        raise InputError(f"`rotation_poses` must be 0 or at least 2; got {rotation_poses!r}")
    if rotation_poses and not (0 < float(rotation_arc) <= 360):
        raise InputError(f"`rotation_arc` must be in (0, 360] degrees; got {rotation_arc!r}")


def _one_height_route(c4: np.ndarray, rows: int, cols: int, ms: float, mt: float,
                      use_edges: bool) -> tuple[np.ndarray, list[str]]:
    """The positions (P, 3) of one height in visiting order and their kinds: the grid inset by the
    margins ``ms``, ``mt`` (fractions of the sides) in serpentine order, with the edge positions
    (midway on the outer ring) inserted where they add the least travel."""
    s_nodes = np.linspace(ms, 1 - ms, cols)
    t_nodes = np.linspace(mt, 1 - mt, rows)
    TT, SS = np.meshgrid(t_nodes, s_nodes, indexing="ij")        # row-major: t outer, s inner
    order = serpentine(rows, cols)
    st_grid = np.column_stack([SS.ravel(), TT.ravel()])[order]
    st_edge = np.zeros((0, 2))
    if use_edges:
        sm = 0.5 * (s_nodes[1:] + s_nodes[:-1])
        tm = 0.5 * (t_nodes[1:] + t_nodes[:-1])
        st_edge = np.vstack([np.column_stack([sm, np.full_like(sm, t_nodes[0])]),
                             np.column_stack([np.full_like(tm, s_nodes[-1]), tm]),
                             np.column_stack([sm[::-1], np.full_like(sm, t_nodes[-1])]),
                             np.column_stack([np.full_like(tm, s_nodes[0]), tm[::-1]])])
    xy_grid = bilinear(c4, st_grid[:, 0], st_grid[:, 1])
    xy_edge = bilinear(c4, st_edge[:, 0], st_edge[:, 1]) if len(st_edge) else np.zeros((0, 3))
    route = insert_cheapest(xy_grid[:, :2], xy_edge[:, :2])
    layer = np.vstack([xy_grid, xy_edge])[route]
    return layer, [("grid" if i < len(xy_grid) else "edge") for i in route]


def read_positions(path: str | Path) -> np.ndarray:
    """Calibration positions (N, 3) from a CSV with columns ``x,y,z`` (optional ``rz``: rows
    with ``rz`` other than 0 are rotation poses and are left out)."""
    cols, lines, _ = read_table(path, ("x", "y", "z"), ("rz",))
    name = Path(path).name
    out = []
    for i, ln in enumerate(lines):
        where = f"{name} line {ln}"
        row = [parse_number(cols[c][i], where, c) for c in "xyz"]
        if "rz" in cols and cols["rz"][i].strip() and parse_number(cols["rz"][i], where, "rz") != 0:
            continue
        out.append(row)
    if not out:
        raise InputError(f"{name}: no calibration positions (every row is a rotation pose)")
    return np.array(out)
