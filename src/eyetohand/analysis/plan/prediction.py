"""The predicted error of a set of calibration positions: the nominal virtual cell, the simulated
check error over noise draws and the predicted 1-sigma error (the module docstring of
:mod:`eyetohand.analysis.plan`, "Predicted error")."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from ...core.errors import DegenerateError, InputError
from ...core.units import UNIT_TO_MM, check_units
from ...data.pairs import PointPairs, pairs_from_arrays
from ...fitting.pipeline import fit_model
from ...fitting.uncertainty import fit_uncertainty
from ...models import LensModel, get_model
from ...simulate.cell import Camera, Cell
from .area import area_corners, bilinear, side_lengths

#: what ``model="auto"`` plans for
AUTO_PLANS_FOR = LensModel.kind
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


def has_lens(cls: type) -> bool:
    """True for model classes with lens-distortion coefficients."""
    return int(getattr(cls, "n_dist", 0) or 0) > 0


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
    cell = _prediction_cell(cell, c4, heights, has_lens(cls), units, camera)
    to_cell = UNIT_TO_MM[units] / UNIT_TO_MM[cell.units]      # robot units -> the cell's units
    cscale = 1.0 / to_cell
    xyz_c = xyz * to_cell
    _check_in_image(cell, xyz, xyz_c)
    # the area grid, at the mean height of a multi-height plan
    z_map = float(np.mean(heights))
    g = np.linspace(0.0, 1.0, MAP_NODES)
    S, T = np.meshgrid(g, g)
    area = bilinear(c4, S.ravel(), T.ravel())
    area[:, 2] = z_map
    uv_area = cell.project(area * to_cell)
    z_arg = np.full(len(area), z_map * to_cell) if cls.multi_height else None
    errs, fitted, pairs = _simulated_check(cls, kind, cell, xyz_c, area[:, :2] * to_cell, uv_area, z_arg,
                                           trials, seed)
    errs = errs * cscale
    pe, sigma, robot_per_px = _predicted_error(cls, kind, cell, fitted, pairs, uv_area, z_arg)
    pe = pe * cscale
    return Prediction(model=kind, n_pairs=len(xyz), xyz=area.reshape(MAP_NODES, MAP_NODES, 3),
                      error=pe.reshape(MAP_NODES, MAP_NODES), rms=float(np.sqrt(np.mean(pe ** 2))),
                      max=float(pe.max()), check_rms=float(np.sqrt(np.mean(errs ** 2))),
                      check_max=float(np.mean(errs.max(axis=1))), noise_sigma=sigma * cscale,
                      robot_per_px=robot_per_px * cscale, trials=int(trials), units=units, z=z_map, cell=cell)


def _checked_positions(positions: Any, trials: Any) -> np.ndarray:
    """:func:`evaluate`'s positions (N, 3), finite, and its number of noise draws, checked."""
    xyz = np.asarray(positions, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise InputError(f"`positions` must have shape (N, 3); got {xyz.shape}")
    if not np.isfinite(xyz).all():
        raise InputError(f"position {int(np.argwhere(~np.isfinite(xyz))[0, 0]) + 1} is not finite")
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or not 1 <= trials <= MAX_TRIALS:
        raise InputError(f"`trials` must be an integer from 1 to {MAX_TRIALS}; got {trials!r}")
    return xyz


def _prediction_cell(cell: Any, c4: np.ndarray, heights: list[float], lens: bool, units: str,
                     camera: dict[str, Any]) -> Any:
    """The virtual cell of the prediction: the one given, else :func:`nominal_cell` with the camera
    settings (at the first height)."""
    if cell is None:
        c4z = c4.copy()
        c4z[:, 2] = heights[0]
        return nominal_cell(c4z, heights, lens, units, **camera)
    if camera:
        raise InputError(f"give either `cell` or camera settings ({', '.join(camera)}), not both")
    return cell


def _check_in_image(cell: Any, xyz: np.ndarray, xyz_c: np.ndarray) -> None:
    """InputError naming the first position (robot units ``xyz``, the cell's ``xyz_c``) that the
    cell's camera does not see."""
    uv0 = cell.project(xyz_c)
    w, h = cell.camera.width, cell.camera.height
    out = (uv0[:, 0] < -0.5) | (uv0[:, 0] > w - 0.5) | (uv0[:, 1] < -0.5) | (uv0[:, 1] > h - 0.5)
    if out.any():
        i = int(np.argmax(out))
        raise InputError(f"position {i + 1} ({', '.join(f'{v:g}' for v in xyz[i])}) is outside the simulated "
                         f"camera's image ({w} x {h} px)")


def _simulated_check(cls: type, kind: str, cell: Any, xyz_c: np.ndarray, area_xy: np.ndarray,
                     uv_area: np.ndarray, z_arg: np.ndarray | None, trials: int,
                     seed: int) -> tuple[np.ndarray, Any, PointPairs]:
    """The simulated check error (trials, nodes) over the area (``area_xy``, its pixels ``uv_area``),
    in the cell's units: a fit of ``cls`` to each noise draw of the positions ``xyz_c``; with the
    first draw's fitted model and pairs."""
    rng = np.random.default_rng(seed)
    errs, first = [], None
    for _ in range(trials):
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
        # formula's, as before the domain check (tests/analysis/test_plan.py: far above a good plan's)
        got = fitted.forward(fitted.params, uv_area, fitted.heights_for(z_arg, len(uv_area)))[:, :2]
        errs.append(np.linalg.norm(got - area_xy, axis=1))
    return np.array(errs), first[0], first[1]


def _predicted_error(cls: type, kind: str, cell: Any, fitted: Any, pairs: PointPairs, uv_area: np.ndarray,
                     z_arg: np.ndarray | None) -> tuple[np.ndarray, float, float]:
    """The predicted 1-sigma error at ``uv_area`` of ``fitted`` (fitted to ``pairs``), its covariance
    scaled to the cell's known noise; with that noise per coordinate and the local scale per pixel
    (the cell's units)."""
    J = fitted.pixel_jacobian(pairs.uv, pairs.z)[:, :2, :]
    robot_per_px = float(np.mean(np.sqrt(np.abs(np.linalg.det(J)))))
    sigma = math.sqrt(cell.robot_noise ** 2 + (cell.pixel_noise * robot_per_px) ** 2)
    unc = fit_uncertainty(pairs, fitted)
    if not (np.isfinite(unc.sigma) and unc.sigma > 0):
        raise DegenerateError(f"these {len(pairs)} positions leave no spare equations for model {kind!r} "
                              f"({cls.n_parameters()} parameters): the error cannot be predicted; add positions")
    unc = replace(unc, sigma=sigma, cov=unc.cov * (sigma / unc.sigma) ** 2)
    return unc.predicted_error(uv_area, z_arg), sigma, robot_per_px
