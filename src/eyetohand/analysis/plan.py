"""Point planning: where to move the robot for a calibration, and how accurate that plan will be.

:func:`plan` takes the corners of the work area in robot coordinates (three or
four jog positions) and the model wanted, and returns the positions to visit
(:class:`Plan`): a grid over the area inset by a margin, extra positions on
its edges for models with lens distortion, optional rotation poses, and the
predicted error of the plan from the simulator (:class:`Prediction`).
:func:`evaluate` predicts the error of any set of positions in the same way,
so that a hand-made plan can be compared with the planned one before the
robot moves.

The area
--------
* Four corners: a quadrilateral, corners in order around it (either
  direction); it must be convex.
* Three corners: consecutive corners of a parallelogram (the second is the
  corner between the other two); the fourth is ``c0 + c2 - c1``.

The grid is bilinear over the area, ``X(s, t) = (1-s)(1-t) c0 + s(1-t) c1 +
s t c2 + (1-s) t c3``, with ``s`` along the side c0-c1 and ``t`` along c0-c3,
inset on every side by ``margin`` (robot units, measured along the sides:
exact for a parallelogram).

Density
-------
The default grid has at least 1.5 positions per parameter of the model
(``2N >= 3D``: of the ``2N`` equations, ``2D`` are spare), at least 3 along
each side, with nearly equal spacing along the two sides.  Models with lens
distortion (the classes with distortion coefficients, ``n_dist > 0``) get an
extra position midway between neighbouring positions on the outer ring: the
distortion grows with the distance from the image centre, so the edges carry
most of what tells the coefficients apart (measured: see
``docs/plan-and-export.md``).  ``model="auto"`` plans as for ``lens``, which
determines every candidate of the automatic choice.

Predicted error (what it covers)
--------------------------------
The plan is run through a virtual cell (:class:`eyetohand.simulate.Cell`):
unless one is given, a nominal camera straight above the area centre whose
image (``image_size``, default 1280 x 1024) the area fills to ``fill`` (0.9),
with focal length 1.2 image widths, radial distortion ``k1 = -0.1`` for lens
models and none otherwise, detection noise ``pixel_noise`` (0.1 px) and robot
repeatability ``robot_noise`` (0.01 mm) per coordinate.  The robot is
commanded to each position, stops with repeatability noise, the camera sees
it with detection noise (as in :meth:`Cell.calibration_pairs`), and the model
is fitted by the package's fit pipeline (:func:`eyetohand.fitting.pipeline.fit_model`,
least squares).  Two numbers come out:

* the **predicted 1-sigma error** over the whole area
  (:func:`eyetohand.fitting.uncertainty.fit_uncertainty`, its covariance scaled to the
  cell's known noise level instead of the one estimated from one draw of
  residuals, so that it depends on the positions and not on the draw): rms and
  max over a 25 x 25 grid of the area, margin included;
* the **simulated check error**: the fitted calibration against the cell's
  exact mapping on the same grid, rms over ``trials`` noise draws (model bias
  included, which the nominal cell makes zero for every model that represents
  a pinhole camera with its lens), and the largest error over the grid,
  averaged over the draws.

Both scale with the noise levels; the ratio between two plans in the same cell
does not, which is what the numbers are for: to compare plans.  They do not
know the real camera's tilt, lens or resolution (give ``cell`` to use a known
one), nor the robot's accuracy away from the calibration positions.

Rotation poses
--------------
``rotation_poses = K`` adds K poses at the area centre with the tool turned
about its z axis by ``rz`` evenly spread over ``rotation_arc`` degrees (centred
on the jog orientation, ``rz = 0`` for every other position).  A target that
is not on the tool axis moves on a circle about the tool point as the tool
turns; the circle's centre is the tool point's position and its radius the
target's offset.  The poses are not calibration pairs and take no part in the
predicted error.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.errors import DegenerateError, InputError
from ..models import MODELS, get_model
from ..models.homography import HomographyModel
from ..models.lens import LensModel
from ..core.units import UNIT_TO_MM, check_units
from ..simulate.cell import Camera, Cell
from ..fitting.pipeline import fit_model
from ..data.pairs import pairs_from_arrays, parse_number, PointPairs, read_table
from ..fitting.uncertainty import fit_uncertainty
from ..core.io import atomic_write_text

#: what ``model="auto"`` plans for: the lens model, which determines every candidate of the automatic choice
AUTO_PLANS_FOR = LensModel.kind
#: default grid: at least this many positions per model parameter
POSITIONS_PER_PARAMETER = 1.5
#: nominal camera of the predicted error
IMAGE_SIZE = (1280, 1024)
FILL = 0.9
FOCAL_PER_WIDTH = 1.2
NOMINAL_K1 = -0.1
PIXEL_NOISE = 0.1            # px, per coordinate
ROBOT_NOISE_MM = 0.01        # mm, per coordinate
#: most noise draws of the simulated check (each one a fit of the planned positions): bounded work
MAX_TRIALS = 1000
#: the error map: nodes along each side of the area
MAP_NODES = 25
#: default margin: this fraction of the shorter side
MARGIN_FRACTION = 0.05


# --------------------------------------------------------------------------- the area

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


def has_lens(cls: type) -> bool:
    """True for model classes with lens-distortion coefficients."""
    return int(getattr(cls, "n_dist", 0) or 0) > 0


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


# --------------------------------------------------------------------------- the virtual cell

def nominal_cell(corners4: np.ndarray, heights: Sequence[float], lens: bool, units: str = "mm",
                 image_size: tuple[int, int] = IMAGE_SIZE, fill: float = FILL,
                 pixel_noise: float = PIXEL_NOISE, robot_noise: float | None = None) -> Any:
    """A :class:`~eyetohand.simulate.Cell` (in mm) whose camera looks straight down at the area's
    centre and sees the area fill ``fill`` of the image (at the height nearest the camera).

    The longer side of the area lies along the longer side of the image; the robot's z
    points up, towards the camera.  ``robot_noise`` is in ``units`` (default 0.01 mm).
    """
    width, height = int(image_size[0]), int(image_size[1])
    if width < 16 or height < 16:
        raise InputError(f"the image size must be at least 16 x 16 px; got {width} x {height}")
    if not 0.1 <= fill <= 1.0:
        raise InputError(f"`fill` must be between 0.1 and 1; got {fill!r}")
    scale = UNIT_TO_MM[units]
    c = corners4 * scale
    hs = [float(h) * scale for h in heights]
    centre = c.mean(axis=0)
    ls, lt = side_lengths(c)
    e = (c[1] - c[0]) if ls >= lt else (c[3] - c[0])          # the longer side ...
    target = 0.0 if width >= height else 90.0                 # ... along the image's longer side
    rot = target - math.degrees(math.atan2(e[1], e[0]))
    a = math.radians(rot)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    w = (c[:, :2] - centre[:2]) @ R.T                        # the area in world x, y (mm)
    f = FOCAL_PER_WIDTH * width
    ax, ay = np.abs(w[:, 0]).max(), np.abs(w[:, 1]).max()
    rise = max(0.0, max(hs) - hs[0])                         # planes above the first are nearer the camera
    distance = f * max(ax / (fill * (width - 1) / 2), ay / (fill * (height - 1) / 2)) + rise
    offset = -(R @ centre[:2])
    cam = Camera(width=width, height=height, fx=f, fy=f, k1=NOMINAL_K1 if lens else 0.0, distance=distance)
    rn = ROBOT_NOISE_MM / scale if robot_noise is None else float(robot_noise)
    if not (0 <= pixel_noise < math.inf and 0 <= rn < math.inf):            # (NaN fails both)
        raise InputError(f"noise levels must be finite and >= 0; got pixel {pixel_noise:g}, robot {rn:g}")
    return Cell(cam, mirrored=True, robot_rotation=rot, robot_offset=(float(offset[0]), float(offset[1])),
                units="mm", heights=tuple(hs), pixel_noise=float(pixel_noise), robot_noise=rn * scale,
                name="nominal camera above the area")


# --------------------------------------------------------------------------- prediction

@dataclass
class Prediction:
    """Predicted accuracy of a set of calibration positions (see the module docstring).

    Attributes
    ----------
    model : str
    n_pairs : int
        Calibration positions used.
    xyz : (R, C, 3) ndarray
        The area grid the errors are given on (robot units), at height ``z``.
    error : (R, C) ndarray
        Predicted 1-sigma error (rms length of the error vector), robot units.
    rms, max : float
        Of ``error`` over the grid.
    check_rms, check_max : float
        Simulated check error over the grid: rms over all ``trials`` noise draws, and the
        largest error over the grid, averaged over the draws.
    noise_sigma : float
        Noise per robot coordinate of the simulated pairs, robot units
        (robot repeatability and detection noise at the local scale).
    robot_per_px : float
        Mean local scale of the simulated camera, robot units per pixel.
    units : str
    cell : Cell
        The virtual cell (in mm).
    """

    model: str
    n_pairs: int
    xyz: np.ndarray
    error: np.ndarray
    rms: float
    max: float
    check_rms: float
    check_max: float
    noise_sigma: float
    robot_per_px: float
    trials: int
    units: str
    z: float
    cell: Any = field(repr=False)

    def line(self) -> str:
        u = self.units
        return (f"predicted 1-sigma error over the area: rms {self.rms:.4g} {u}, max {self.max:.4g} {u}; "
                f"simulated check error ({self.trials} noise draws): rms {self.check_rms:.4g} {u}, "
                f"max {self.check_max:.4g} {u}")

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "n_pairs": self.n_pairs, "rms": self.rms, "max": self.max,
                "check_rms": self.check_rms, "check_max": self.check_max, "noise_sigma": self.noise_sigma,
                "robot_per_px": self.robot_per_px, "trials": self.trials, "units": self.units, "z": self.z}


def simulate_pairs(cell: Any, xyz_mm: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Detected pixels (N, 2) and commanded positions (N, 3, mm) for a robot sent to ``xyz_mm``:
    it stops with repeatability noise, the detector adds pixel noise (the recipe of
    :meth:`Cell.calibration_pairs`, for given robot positions instead of a pixel grid)."""
    act = xyz_mm + rng.normal(0.0, cell.robot_noise, xyz_mm.shape) if cell.robot_noise > 0 else xyz_mm
    uv = cell.project(act)
    if cell.pixel_noise > 0:
        uv = uv + rng.normal(0.0, cell.pixel_noise, uv.shape)
    return uv, xyz_mm


def evaluate(positions: Any, model: str, corners: Any, cell: Any = None, units: str = "mm",
             trials: int = 5, seed: int = 0, heights: Sequence[float] | None = None,
             **camera: Any) -> Prediction:
    """Predicted error of calibrating ``model`` from the robot positions ``positions`` (N, 3).

    Parameters
    ----------
    positions : (N, 3) array_like
        Calibration positions, robot units (rotation poses left out).
    model : str
        A key of :data:`eyetohand.models.MODELS` (or ``"auto"``: ``lens``).
    corners : (3 or 4, 3) array_like
        The work area (see the module docstring); the errors are given over it.
    cell : Cell, optional
        The virtual cell (its robot frame is the positions' one); default
        :func:`nominal_cell` with ``camera`` (``image_size``, ``fill``, ``pixel_noise``,
        ``robot_noise``).
    units : str
        Robot unit of ``positions`` and ``corners``.
    trials : int
        Noise draws of the simulated check error.
    seed : int
    heights : sequence of float, optional
        Heights of a multi-height plan (default: those of the positions); the map is at their mean.

    Returns
    -------
    Prediction

    Raises
    ------
    DegenerateError
        The positions cannot determine the model (with the model's reason).
    InputError
        A position is outside the simulated camera's image, or a bad argument.
    """

    check_units(units)
    kind = AUTO_PLANS_FOR if model == "auto" else model
    cls = get_model(kind)
    c4, _ = area_corners(corners)
    xyz = _checked_positions(positions, trials)
    if heights is None:                  # the package's one rule for what counts as one height
        heights = PointPairs(np.zeros((len(xyz), 2)), xyz, tuple(map(str, range(len(xyz))))).heights()
    heights = [float(h) for h in heights]
    if cell is None:
        c4z = c4.copy()
        c4z[:, 2] = heights[0]
        cell = nominal_cell(c4z, heights, has_lens(cls), units, **camera)
    elif camera:
        raise InputError(f"give either `cell` or camera settings ({', '.join(camera)}), not both")
    to_cell = UNIT_TO_MM[units] / UNIT_TO_MM[cell.units]      # robot units -> the cell's units
    xyz_c = xyz * to_cell
    _check_in_view(cell, xyz, xyz_c)
    # the area grid, at the mean height of a multi-height plan
    z_map = float(np.mean(heights))
    g = np.linspace(0.0, 1.0, MAP_NODES)
    S, T = np.meshgrid(g, g)
    area = bilinear(c4, S.ravel(), T.ravel())
    area[:, 2] = z_map
    uv_area = cell.project(area * to_cell)
    z_arg = np.full(len(area), z_map * to_cell) if cls.multi_height else None
    errs, (fitted, pairs) = _simulated_checks(cls, kind, cell, xyz_c, area, uv_area, z_arg, to_cell, trials, seed)
    J = fitted.pixel_jacobian(pairs.uv, pairs.z)[:, :2, :]
    robot_per_px = float(np.mean(np.sqrt(np.abs(np.linalg.det(J)))))
    sigma = math.sqrt(cell.robot_noise ** 2 + (cell.pixel_noise * robot_per_px) ** 2)
    unc = fit_uncertainty(fitted, pairs)
    if not (np.isfinite(unc.sigma) and unc.sigma > 0):
        raise DegenerateError(f"these {len(xyz)} positions leave no spare equations for model {kind!r} "
                              f"({cls.n_parameters()} parameters): the error cannot be predicted; add positions")
    unc = replace(unc, sigma=sigma, cov=unc.cov * (sigma / unc.sigma) ** 2)
    cscale = 1.0 / to_cell
    pe = unc.predicted_error(uv_area, z_arg) * cscale
    return Prediction(model=kind, n_pairs=len(xyz), xyz=area.reshape(MAP_NODES, MAP_NODES, 3),
                      error=pe.reshape(MAP_NODES, MAP_NODES), rms=float(np.sqrt(np.mean(pe ** 2))),
                      max=float(pe.max()), check_rms=float(np.sqrt(np.mean(errs ** 2))),
                      check_max=float(np.mean(errs.max(axis=1))), noise_sigma=sigma * cscale,
                      robot_per_px=robot_per_px * cscale, trials=int(trials), units=units, z=z_map, cell=cell)


def _checked_positions(positions: Any, trials: Any) -> np.ndarray:
    """``positions`` as an (N, 3) array of finite numbers and ``trials`` in range (InputError otherwise)."""
    xyz = np.asarray(positions, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise InputError(f"`positions` must have shape (N, 3); got {xyz.shape}")
    if not np.isfinite(xyz).all():
        raise InputError(f"position {int(np.argwhere(~np.isfinite(xyz))[0, 0]) + 1} is not finite")
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or not 1 <= trials <= MAX_TRIALS:
        raise InputError(f"`trials` must be an integer from 1 to {MAX_TRIALS}; got {trials!r}")
    return xyz


def _check_in_view(cell: Any, xyz: np.ndarray, xyz_c: np.ndarray) -> None:
    """InputError naming the first position (robot units ``xyz``, the cell's ``xyz_c``) outside the
    simulated camera's image."""
    uv0 = cell.project(xyz_c)
    w, h = cell.camera.width, cell.camera.height
    out = (uv0[:, 0] < -0.5) | (uv0[:, 0] > w - 0.5) | (uv0[:, 1] < -0.5) | (uv0[:, 1] > h - 0.5)
    if out.any():
        i = int(np.argmax(out))
        raise InputError(f"position {i + 1} ({', '.join(f'{v:g}' for v in xyz[i])}) is outside the simulated "
                         f"camera's image ({w} x {h} px)")


def _simulated_checks(cls: type, kind: str, cell: Any, xyz_c: np.ndarray, area: np.ndarray, uv_area: np.ndarray,
                      z_arg: np.ndarray | None, to_cell: float, trials: int, seed: int) -> tuple[np.ndarray, tuple]:
    """The simulated check errors (trials, M) of ``cls`` fitted to ``trials`` noise draws of the
    positions ``xyz_c`` (the cell's units) over the area grid (robot units), and the first draw's
    fitted model and pairs."""
    rng = np.random.default_rng(seed)
    errs, first = [], None
    for k in range(trials):
        uv, cmd = simulate_pairs(cell, xyz_c, rng)
        pairs = pairs_from_arrays(uv, cmd, units=cell.units, source="planned positions")
        try:
            fitted = fit_model(pairs, kind, "lsq").model
        except DegenerateError as exc:
            raise DegenerateError(f"these {len(xyz_c)} positions cannot determine model {kind!r}: {exc}") from None
        if first is None:
            first = (fitted, pairs)
        # the fitted formula over the whole area, as the simulation's error measure: a poor plan's
        # model may not even cover the area (a lens fitted to a few middle points is not verified
        # to undistort its corners, and a map call refuses them); the error there is the raw
        # formula's, as before the domain check (tests/test_plan.py: far above a good plan's)
        got = fitted.forward(fitted.params, uv_area, fitted.heights_for(z_arg, len(uv_area)))[:, :2]
        errs.append(np.linalg.norm(got - area[:, :2] * to_cell, axis=1) * (1.0 / to_cell))
    return np.array(errs), first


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
    hs = _plan_heights(cls, c4, heights)
    ls, lt = side_lengths(c4)
    margin = _checked_margin(margin, ls, lt, units)
    rows, cols = default_grid(cls, ls, lt, len(hs)) if grid is None else _checked_grid(grid)
    if isinstance(rotation_poses, bool) or not isinstance(rotation_poses, (int, np.integer)) \
            or rotation_poses < 0 or rotation_poses == 1:
        raise InputError(f"`rotation_poses` must be 0 or at least 2; got {rotation_poses!r}")
    if rotation_poses and not (0 < float(rotation_arc) <= 360):
        raise InputError(f"`rotation_arc` must be in (0, 360] degrees; got {rotation_arc!r}")
    use_edges = has_lens(cls) if edges is None else bool(edges)
    layer, layer_kinds = _layer(c4, rows, cols, margin / ls, margin / lt, use_edges)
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


def _plan_heights(cls: type, c4: np.ndarray, heights: Sequence[float] | None) -> list[float]:
    """The heights of the grid: two or more given ones for a multi-height model, else the
    corners' mean height or the one given (InputError for heights a model does not take)."""
    kind = cls.kind
    if heights is not None:
        heights = list(heights)
        if not heights or not all(isinstance(h, (int, float, np.number)) and math.isfinite(h) for h in heights):
            raise InputError(f"`heights` must be finite numbers (one or more); got {heights!r}")
    if cls.multi_height:
        if heights is None or len({float(h) for h in heights}) < 2:
            raise InputError(f"model {kind!r} maps at several heights: give two or more `heights` for the grid")
        return [float(h) for h in heights]
    if heights is not None and len({float(h) for h in heights}) > 1:
        raise InputError(f"model {kind!r} maps one working height; `heights` are only for the multi-height "
                         "models (or leave them out: the corners give the height)")
    return [float(c4[:, 2].mean())] if heights is None else [float(next(iter(heights)))]


def _checked_margin(margin: Any, ls: float, lt: float, units: str) -> float:
    """The grid's inset: ``margin`` checked (default 5 % of the shorter side)."""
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
    """A given ``grid`` (rows, cols) checked."""
    try:
        rows, cols = (int(g) for g in grid)
    except (TypeError, ValueError):
        raise InputError(f"`grid` must be two integers (rows, cols); got {grid!r}") from None
    if rows < 2 or cols < 2:
        raise InputError(f"`grid` must be at least 2 x 2; got {rows} x {cols}")
    if rows * cols > 10_000:
        raise InputError(f"`grid` {rows} x {cols} has more than 10000 positions")
    return rows, cols


def _layer(c4: np.ndarray, rows: int, cols: int, ms: float, mt: float, use_edges: bool) -> tuple[np.ndarray, list[str]]:
    """The positions of one height in visiting order (M, 3) and their kinds: the serpentine grid
    inset by ``ms``, ``mt`` (fractions of the sides) and, with ``use_edges``, the midpoints of the
    outer ring inserted where they add the least travel."""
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
