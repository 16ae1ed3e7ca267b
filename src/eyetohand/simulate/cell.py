"""A virtual robot cell: a distorted pinhole camera above the robot's work plane(s).

Everything here is ground truth for tests and benchmarks.  Frames:

* **world**: millimetres, ``z`` up (towards the camera); the camera looks at
  the world origin, which lies on the main work plane.
* **camera**: OpenCV convention, ``x`` right, ``y`` down, ``z`` along the
  optical axis; pixel ``(u, v)`` with ``(0, 0)`` at the centre of the top-left
  pixel, ``u`` right, ``v`` down (``docs/conventions.md``).
* **robot**: the robot base frame, in the cell's ``units`` (``"mm"`` or
  ``"m"``), a rotation about world ``z`` plus an offset of the world frame,
  with ``z`` either up (``mirrored=True``) or down (``mirrored=False``).

Handedness: a camera whose ``v`` points down, looking down at a robot whose
``z`` points up, sees the robot's ``x, y`` with the opposite handedness to its
``u, v``: ``det d(x, y)/d(u, v) < 0``.  This is the usual case (and the
paper's data): ``mirrored=True``.  ``mirrored=False`` turns the robot frame by
180 degrees about its ``x`` axis (``z`` pointing away from the camera, as for
a ceiling-mounted robot), so that image and robot frames have the same
handedness.  Both frames are proper right-handed frames, so the cell is
physically possible either way.

Projection uses the Brown-Conrady model of OpenCV (``k1, k2, p1, p2, k3``; the package's one
implementation, :mod:`eyetohand.models.distortion`); :meth:`Cell.backproject` inverts it exactly
(Newton's method on the distortion, converged to 1e-15 in normalised coordinates) and intersects the
ray with the plane robot-``z`` = ``z``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable

import numpy as np

from ..core.errors import InputError
from ..data.pairs import MAX_ROWS, PointPairs, pairs_from_arrays
from ..fitting.rotation import rot
from ..models.distortion import distort, undistort

_UNIT_MM = {"mm": 1.0, "m": 1000.0}


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    """Rotation matrix (3, 3) by ``deg`` degrees about unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    t = np.deg2rad(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * (K @ K)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with Brown-Conrady distortion, looking at the world origin.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float, optional
        Principal point in pixels (default: the image centre, ``(width-1)/2``,
        ``(height-1)/2`` in the pixel-centre convention).
    k1, k2, k3, p1, p2 : float
        Radial and tangential distortion of normalised coordinates (OpenCV order
        ``(k1, k2, p1, p2, k3)``).
    distance : float
        Distance in mm from the camera centre to the world origin, along the
        optical axis.
    tilt : float
        Angle in degrees between the optical axis and the world vertical.
    tilt_axis : float
        Direction in degrees (in the world x-y plane, from world x) of the axis
        the camera is tilted about.
    yaw : float
        Rotation in degrees of the camera about its optical axis.
    """

    width: int = 1280
    height: int = 1024
    fx: float = 2000.0
    fy: float = 2000.0
    cx: float | None = None
    cy: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    distance: float = 600.0
    tilt: float = 0.0
    tilt_axis: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if self.cx is None:
            object.__setattr__(self, "cx", (self.width - 1) / 2.0)
        if self.cy is None:
            object.__setattr__(self, "cy", (self.height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """Distortion coefficients (5,) in OpenCV order ``k1, k2, p1, p2, k3``."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    @property
    def R_wc(self) -> np.ndarray:
        """Rotation (3, 3) taking camera-frame vectors to the world frame."""
        down = np.diag([1.0, -1.0, -1.0])           # camera x = world x, y = -world y, z = -world z
        tilt_axis = np.array([np.cos(np.deg2rad(self.tilt_axis)), np.sin(np.deg2rad(self.tilt_axis)), 0.0])
        return _rot(tilt_axis, self.tilt) @ down @ _rot(np.array([0.0, 0.0, 1.0]), self.yaw)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre (3,) in world mm."""
        return -self.distance * self.R_wc[:, 2]

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates (N, 2) of ideal ones ``xn`` (N, 2)
        (:func:`eyetohand.models.distortion.distort`)."""
        xd, yd = distort(xn[:, 0], xn[:, 1], self.k1, self.k2, self.k3, self.p1, self.p2)
        return np.column_stack([xd, yd])

    def undistort(self, xd: np.ndarray, tol: float = 1e-15, max_iter: int = 50) -> np.ndarray:
        """Ideal normalised coordinates (N, 2) whose distortion is ``xd`` (N, 2).

        Newton's method (:func:`eyetohand.models.distortion.undistort`) started from ``xd``,
        vectorised over the points; stops when every point's step ``|dx| + |dy|`` is below ``tol``.
        """
        xy = undistort(xd[:, 0], xd[:, 1], self.k1, self.k2, self.k3, self.p1, self.p2, start=(xd[:, 0].copy(),
                       xd[:, 1].copy()), tol=tol, max_iter=max_iter, step="sum", residual="simulator")
        return np.column_stack(xy)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Cell:
    """A camera and a robot base frame, with default calibration settings.

    Parameters
    ----------
    camera : Camera
    mirrored : bool
        True (usual): robot ``z`` up, robot ``x, y`` of the opposite handedness
        to the image ``u, v``.  False: robot turned 180 deg about its ``x`` axis
        (``z`` down), same handedness as the image.  See the module docstring.
    robot_rotation : float
        Rotation in degrees of the robot frame about world ``z``.
    robot_offset : (2,) tuple of float
        World position (mm) of the robot origin's projection on the main plane
        (world x, y); the robot origin's world height follows from ``heights[0]``.
    units : {"mm", "m"}
        Robot length unit; robot coordinates, heights and robot noise are in it.
    heights : tuple of float
        Robot ``z`` of the work plane(s) where calibration points lie, in
        ``units``.  The first one is the main plane (through the world origin).
    check_z : float, optional
        Robot ``z`` of the check points (default ``heights[0]``).
    grid : (2,) tuple of int
        Default calibration grid (rows, columns) per height.
    n : int, optional
        Default number of random calibration points per height (used instead of
        ``grid`` when set).
    coverage : float
        Fraction of the image width and height (centred) that the calibration
        and check points cover.
    pixel_noise : float
        Default detection noise, px (standard deviation per coordinate).
    robot_noise : float
        Default robot repeatability noise, in ``units`` (std per coordinate).
    n_outliers : int
        Default number of planted gross pixel errors.
    name : str
    """

    camera: Camera = field(default_factory=Camera)
    mirrored: bool = True
    robot_rotation: float = 0.0
    robot_offset: tuple[float, float] = (0.0, 0.0)
    units: str = "mm"
    heights: tuple[float, ...] = (0.0,)
    check_z: float | None = None
    grid: tuple[int, int] = (5, 5)
    n: int | None = None
    coverage: float = 0.8
    pixel_noise: float = 0.1
    robot_noise: float = 0.01
    n_outliers: int = 0
    name: str = "custom"

    def __post_init__(self) -> None:
        if self.units not in _UNIT_MM:
            raise InputError(f"cell units must be 'mm' or 'm'; got {self.units!r}")
        if len(self.heights) < 1:
            raise InputError("a cell needs at least one work-plane height")
        object.__setattr__(self, "heights", tuple(float(h) for h in self.heights))
        if self.check_z is None:
            object.__setattr__(self, "check_z", self.heights[0])

    # ------------------------------------------------------------ frames
    @property
    def scale(self) -> float:
        """Millimetres per robot unit."""
        return _UNIT_MM[self.units]

    @property
    def R_wr(self) -> np.ndarray:
        """Rotation (3, 3) taking robot-frame vectors to the world frame."""
        flip = np.eye(3) if self.mirrored else np.diag([1.0, -1.0, -1.0])
        return _rot(np.array([0.0, 0.0, 1.0]), self.robot_rotation) @ flip

    @property
    def t_wr(self) -> np.ndarray:
        """World position (3,) of the robot origin, mm (main plane at world z = 0)."""
        up = self.R_wr[2, 2]
        return np.array([self.robot_offset[0], self.robot_offset[1], -up * self.heights[0] * self.scale])

    def robot_to_world(self, xyz: np.ndarray) -> np.ndarray:
        """World mm (N, 3) of robot points ``xyz`` (N, 3) in ``units``."""
        return (np.asarray(xyz, float) * self.scale) @ self.R_wr.T + self.t_wr

    def world_to_robot(self, w: np.ndarray) -> np.ndarray:
        """Robot points (N, 3) in ``units`` of world points ``w`` (N, 3) in mm."""
        return ((np.asarray(w, float) - self.t_wr) @ self.R_wr) / self.scale

    @property
    def handedness(self) -> int:
        """Sign of ``det d(x, y)/d(u, v)``: -1 when ``mirrored``, +1 otherwise."""
        uv = np.array([[self.camera.cx, self.camera.cy], [self.camera.cx + 10, self.camera.cy],
                       [self.camera.cx, self.camera.cy + 10]])
        xy = self.backproject(uv, self.heights[0])[:, :2]
        return int(np.sign(np.linalg.det(np.stack([xy[1] - xy[0], xy[2] - xy[0]]))))

    # ------------------------------------------------------------ geometry
    def project(self, xyz: Any) -> np.ndarray:
        """Pixels (N, 2) of robot points ``xyz`` (N, 3), through the distorted pinhole.

        Equal to ``cv2.projectPoints`` with :meth:`rvec_tvec`, ``camera.K`` and
        ``camera.dist`` (tested).
        """
        xyz = np.atleast_2d(np.asarray(xyz, dtype=float))
        cam = self.camera
        pc = (self.robot_to_world(xyz) - cam.centre) @ cam.R_wc      # camera frame
        xn = pc[:, :2] / pc[:, 2:3]
        xd = cam.distort(xn)
        return np.column_stack([cam.fx * xd[:, 0] + cam.cx, cam.fy * xd[:, 1] + cam.cy])

    def rvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV ``rvec`` (3,), ``tvec`` (3,) of the robot frame in the camera frame
        (robot points in mm: multiply robot coordinates by :attr:`scale` first)."""
        import cv2
        cam = self.camera
        R_cr = cam.R_wc.T @ self.R_wr
        t_cr = cam.R_wc.T @ (self.t_wr - cam.centre)
        rvec, _ = cv2.Rodrigues(R_cr)
        return rvec.ravel(), t_cr

    def backproject(self, uv: Any, z: Any) -> np.ndarray:
        """Exact robot points (N, 3) seen at pixels ``uv`` (N, 2) on the plane robot-z = ``z``.

        Parameters
        ----------
        uv : (N, 2) array_like
        z : float or (N,) array_like
            Robot z of the plane(s), in ``units``.

        Returns
        -------
        (N, 3) ndarray
            Robot coordinates; column 2 equals ``z``.
        """
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        zz = np.broadcast_to(np.asarray(z, dtype=float), (len(uv),))
        cam = self.camera
        xd = np.column_stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy])
        xn = cam.undistort(xd)
        ray_r = np.column_stack([xn, np.ones(len(xn))]) @ (cam.R_wc.T @ self.R_wr)   # ray in robot axes
        c_r = self.world_to_robot(cam.centre[None, :])[0]                           # camera centre, robot units
        t = (zz - c_r[2]) / ray_r[:, 2]
        out = c_r + t[:, None] * ray_r
        out[:, 2] = zz
        return out

    def oracle_map(self, uv: Any, z: Any) -> np.ndarray:
        """What an oracle knowing camera, lens and pose exactly maps ``uv`` (N, 2) to
        at robot height ``z``: the exact back-projection (N, 3)."""
        return self.backproject(uv, z)

    # ------------------------------------------------------------ point sets
    def _pixels(self, rng: np.random.Generator, n: int | None, grid: tuple[int, int], k: int = 0) -> np.ndarray:
        """Random pixels or a grid in the covered area; the grid of the ``k``-th
        height is shifted by a quarter of its spacing (alternately), so that
        two heights never share a pixel."""
        cam = self.camera
        f = self.coverage
        lo = np.array([cam.cx - f * (cam.width - 1) / 2, cam.cy - f * (cam.height - 1) / 2])
        hi = np.array([cam.cx + f * (cam.width - 1) / 2, cam.cy + f * (cam.height - 1) / 2])
        if n is not None:
            if not 1 <= int(n) <= MAX_ROWS:      # more than a pair file may hold: unbounded memory
                raise InputError(f"the number of points must be between 1 and {MAX_ROWS}; got {int(n)}")
            return lo + (hi - lo) * rng.random((int(n), 2))
        rows, cols = int(grid[0]), int(grid[1])
        if rows < 1 or cols < 1:
            raise InputError(f"grid must be at least 1x1; got {rows}x{cols}")
        if rows * cols > MAX_ROWS:
            raise InputError(f"grid {rows}x{cols} has {rows * cols} points; at most {MAX_ROWS} "
                             "(what a pair file may hold)")
        if k:
            spacing = (hi - lo) / np.maximum(np.array([cols, rows]) - 1, 1)
            margin = np.minimum(lo, np.array([cam.width - 1.0, cam.height - 1.0]) - hi)
            shift = (1 if k % 2 else -1) * np.minimum(0.25 * spacing, np.maximum(margin, 0.0))
            lo, hi = lo + shift, hi + shift
        vv, uu = np.meshgrid(np.linspace(lo[1], hi[1], rows), np.linspace(lo[0], hi[0], cols), indexing="ij")
        return np.column_stack([uu.ravel(), vv.ravel()])

    def calibration_pairs(self, n: int | None = None, grid: tuple[int, int] | None = None,
                          z: float | None = None, heights: Any = None,
                          pixel_noise: float | None = None, robot_noise: float | None = None,
                          n_outliers: int | None = None, outlier_px: tuple[float, float] = (5.0, 30.0),
                          seed: int | None = 0) -> tuple[PointPairs, dict[str, Any]]:
        """Noisy calibration pairs, as a robot and a detector would record them.

        The robot is commanded to the positions seen at a pixel grid (or at
        random pixels) on each work plane; it actually stops at the commanded
        position plus repeatability noise; the camera sees that actual
        position, and the detector adds pixel noise.  A pair records the
        detected pixel and the *commanded* robot position, so its robot ``z``
        is exactly the plane height.

        Parameters
        ----------
        n : int, optional
            Random pixels per height instead of a grid (default: the cell's).
        grid : (rows, cols), optional
            Pixel grid per height (default: the cell's ``grid``).
        z : float, optional
            One height (robot units); shorthand for ``heights=[z]``.
        heights : sequence of float, optional
            Heights of the work planes (default: the cell's ``heights``).
        pixel_noise : float, optional
            Std of the detection noise per coordinate, px.
        robot_noise : float, optional
            Std of the repeatability noise per coordinate, robot units.
        n_outliers : int, optional
            Number of pairs given a gross pixel error (a mis-detection).
        outlier_px : (lo, hi)
            Range of the gross error's length, px (uniform, random direction).
        seed : int, optional
            Seed; the same seed gives bit-identical pairs.

        Returns
        -------
        pairs : PointPairs
            ``N = (points per height) * (number of heights)`` pairs, ids
            ``"0"``, ``"1"``, ...
        info : dict
            ``outlier_ids`` (sorted list of str), ``outlier_index`` (N_out,)
            int array, ``pixel_noise`` (N, 2) and ``robot_noise`` (N, 3)
            arrays of the injected noise (outlier errors are not included in
            ``pixel_noise``), ``outlier_error`` (N_out, 2), ``uv_true`` (N, 2)
            (where the actual robot position projects), ``xyz_actual`` (N, 3),
            and the settings used.
        """
        if n is None and grid is None:
            n, grid = self.n, self.grid
        grid = grid if grid is not None else self.grid
        hs, sp, sr, k = self._pair_settings(z, heights, pixel_noise, robot_noise, n_outliers)
        rng = np.random.default_rng(seed)
        xyz_cmd = np.concatenate([self.backproject(self._pixels(rng, n, grid, j), h) for j, h in enumerate(hs)])
        N = len(xyz_cmd)
        if N > MAX_ROWS:
            raise InputError(f"{N} pairs over {len(hs)} heights; at most {MAX_ROWS} (what a pair file may hold)")
        if not 0 <= k <= N:
            raise InputError(f"n_outliers must be between 0 and {N}; got {k}")
        rnoise = rng.normal(0.0, sr, (N, 3)) if sr > 0 else np.zeros((N, 3))
        pnoise = rng.normal(0.0, sp, (N, 2)) if sp > 0 else np.zeros((N, 2))
        xyz_act = xyz_cmd + rnoise
        uv_true = self.project(xyz_act)
        uv = uv_true + pnoise
        out_idx, err = _gross_errors(rng, N, k, outlier_px)
        uv[out_idx] += err
        ids = [str(i) for i in range(N)]
        pairs = pairs_from_arrays(uv, xyz_cmd, ids=ids, units=self.units, source=f"simulated cell {self.name!r}")
        info = {"outlier_ids": [ids[i] for i in out_idx], "outlier_index": out_idx, "outlier_error": err,
                "pixel_noise": pnoise, "robot_noise": rnoise, "uv_true": uv_true, "xyz_actual": xyz_act,
                "settings": {"n": n, "grid": list(grid) if n is None else None, "heights": hs, "pixel_noise": sp,
                             "robot_noise": sr, "n_outliers": k, "outlier_px": list(outlier_px), "seed": seed}}
        return pairs, info

    def _pair_settings(self, z: float | None, heights: Any, pixel_noise: float | None, robot_noise: float | None,
                       n_outliers: int | None) -> tuple[list[float], float, float, int]:
        """The heights, noise levels and number of gross errors of :meth:`calibration_pairs`: those
        given, else the cell's; checked."""
        if z is not None and heights is not None:
            raise InputError("give either `z` or `heights`, not both")
        hs = [float(z)] if z is not None else [float(h) for h in (heights if heights is not None else self.heights)]
        sp = self.pixel_noise if pixel_noise is None else float(pixel_noise)
        sr = self.robot_noise if robot_noise is None else float(robot_noise)
        k = self.n_outliers if n_outliers is None else int(n_outliers)
        if not (0 <= sp < np.inf and 0 <= sr < np.inf):          # (NaN fails both)
            raise InputError(f"noise levels must be finite and >= 0; got pixel {sp:g}, robot {sr:g}")
        return hs, sp, sr, k

    def rotation_pairs(self, offset: tuple[float, float] = (20.0, 0.0), rz_ref: float = 0.0, arc: float = 90.0,
                       n_poses: int = 5, grid: tuple[int, int] | None = None, z: float | None = None,
                       pixel_noise: float | None = None, robot_noise: float | None = None,
                       seed: int | None = 0) -> tuple[PointPairs, dict[str, Any]]:
        """Calibration pairs with the target at an ``offset`` from the robot's point: a grid at
        the tool angle ``rz_ref`` plus ``n_poses`` poses rotated about one position.

        The robot reports its point ``F`` and tool angle ``rz``; the target is at
        ``F + R(rz) offset`` (offset in the tool frame, robot units).  Grid pairs: targets on
        the pixel grid of the cell (``grid``, default the cell's), the robot commanded to
        ``F = T - R(rz_ref) offset``.  Rotation poses: the robot's point fixed at the grid
        target nearest the image centre, the angles ``rz_ref + arc * k / n_poses`` for
        ``k = 1 .. n_poses``.  Noise as in :meth:`calibration_pairs` (on the actual ``F``
        and on the detected pixel); pairs record the commanded ``F`` and ``rz``.

        Returns
        -------
        pairs : PointPairs
            With ``rz``.
        info : dict
            ``offset`` (2,), ``rz_ref``, ``angles`` of the rotation poses, ``targets`` (N, 3)
            (actual target positions).
        """
        grid = grid if grid is not None else self.grid
        h = self.heights[0] if z is None else float(z)
        sp = self.pixel_noise if pixel_noise is None else float(pixel_noise)
        sr = self.robot_noise if robot_noise is None else float(robot_noise)
        if not 0 <= n_poses <= MAX_ROWS:
            raise InputError(f"n_poses must be between 0 and {MAX_ROWS}; got {n_poses}")
        if not (0 <= sp < np.inf and 0 <= sr < np.inf):
            raise InputError(f"noise levels must be finite and >= 0; got pixel {sp:g}, robot {sr:g}")
        o = np.asarray(offset, dtype=float)
        if o.shape != (2,) or not np.isfinite(o).all() or not (np.isfinite(arc) and np.isfinite(rz_ref)):
            raise InputError(f"the tool offset (2 numbers), arc and rz_ref must be finite; got offset {offset!r}, "
                             f"arc {arc!r}, rz_ref {rz_ref!r}")
        rng = np.random.default_rng(seed)
        T_grid = self.backproject(self._pixels(rng, None, grid), h)
        F_grid = T_grid.copy()
        F_grid[:, :2] -= rot(np.array([rz_ref]))[0] @ o
        centre = self.backproject(np.array([[self.camera.cx, self.camera.cy]]), h)[0]
        F_c = F_grid[np.argmin(np.linalg.norm(T_grid[:, :2] - centre[:2], axis=1))]
        angles = rz_ref + arc * np.arange(1, n_poses + 1) / max(n_poses, 1)
        F = np.vstack([F_grid, np.repeat(F_c[None, :], n_poses, axis=0)])
        rz = np.concatenate([np.full(len(F_grid), float(rz_ref)), angles])
        N = len(F)
        rnoise = rng.normal(0.0, sr, (N, 3)) if sr > 0 else np.zeros((N, 3))
        rnoise[:, 2] = 0.0                                 # the plane's height stays the plane's
        F_act = F + rnoise
        T = F_act.copy()
        T[:, :2] += rot(rz) @ o
        uv = self.project(T)
        if sp > 0:
            uv = uv + rng.normal(0.0, sp, (N, 2))
        pairs = pairs_from_arrays(uv, F, ids=[str(i) for i in range(N)], units=self.units,
                                  source=f"simulated rotation scene of cell {self.name!r}", rz=rz)
        return pairs, {"offset": o, "rz_ref": float(rz_ref), "angles": angles, "targets": T,
                       "settings": {"offset": o.tolist(), "rz_ref": rz_ref, "arc": arc, "n_poses": n_poses,
                                    "grid": list(grid), "z": h, "pixel_noise": sp, "robot_noise": sr,
                                    "seed": seed}}

    def check_pairs(self, n: int = 100, z: float | None = None, seed: int | None = 1) -> PointPairs:
        """Noise-free check pairs: ``n`` random pixels in the covered area and
        their exact robot points at height ``z`` (default ``check_z``)."""
        rng = np.random.default_rng(seed)
        zz = self.check_z if z is None else float(z)
        uv = self._pixels(rng, int(n), self.grid)
        xyz = self.backproject(uv, zz)
        return pairs_from_arrays(uv, xyz, ids=[f"c{i}" for i in range(len(uv))], units=self.units,
                                 source=f"check points of cell {self.name!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (camera, frames, defaults, and derived handedness)."""
        d = {k: v for k, v in asdict(self).items() if k != "camera"}
        d["heights"] = list(self.heights)
        d["grid"] = list(self.grid)
        d["robot_offset"] = list(self.robot_offset)
        d["handedness"] = self.handedness
        rvec, tvec = self.rvec_tvec()
        d["rvec"] = rvec.tolist()
        d["tvec_mm"] = tvec.tolist()
        return {"camera": self.camera.to_dict(), "cell": d}

    def with_(self, **changes: Any) -> "Cell":
        """A copy with some fields changed."""
        return replace(self, **changes)


def _gross_errors(rng: np.random.Generator, n: int, k: int,
                  length_px: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``k`` of ``n`` pairs (sorted indices) and their gross pixel errors (k, 2): a length uniform in
    ``length_px``, a random direction (a mis-detection)."""
    idx = np.sort(rng.choice(n, size=k, replace=False)) if k else np.zeros(0, dtype=int)
    length = rng.uniform(length_px[0], length_px[1], k)
    ang = rng.uniform(0.0, 2 * np.pi, k)
    return idx, np.column_stack([length * np.cos(ang), length * np.sin(ang)])


# ---------------------------------------------------------------- presets

def _paper_like() -> Cell:
    # about 0.075 mm/px at 1200 mm with f = 16000 px: near-orthographic; 1280x1500 like the paper's
    cam = Camera(width=1280, height=1500, fx=16000.0, fy=16000.0, k1=0.2, distance=1200.0,
                 tilt=1.5, tilt_axis=30.0, yaw=-35.0)
    return Cell(cam, mirrored=True, robot_rotation=0.0, robot_offset=(-35.0, -610.0), heights=(167.4166,),
                grid=(4, 4), coverage=0.7, pixel_noise=0.1, robot_noise=0.01, name="paper-like")


def _tilt() -> Cell:
    cam = Camera(width=1280, height=1024, fx=1800.0, fy=1800.0, k1=-0.05, distance=600.0,
                 tilt=25.0, tilt_axis=20.0, yaw=10.0)
    return Cell(cam, mirrored=False, robot_rotation=30.0, robot_offset=(-400.0, 150.0), heights=(50.0,),
                name="tilt")


def _wide_angle() -> Cell:
    cam = Camera(width=1280, height=1024, fx=1400.0, fy=1400.0, k1=-0.3, k2=0.1, p1=0.001, p2=-0.0005,
                 distance=500.0, tilt=5.0, tilt_axis=60.0, yaw=-20.0)
    return Cell(cam, mirrored=False, robot_rotation=-50.0, robot_offset=(300.0, -200.0), heights=(0.0,),
                coverage=0.85, name="wide-angle")


def _strong_wide_angle() -> Cell:
    # a wide-angle lens on a 1920 x 1080 camera (62 deg across), 0.25 mm/px at 400 mm: barrel
    # distortion of 12 % at the corners (OpenCV normalised k1 = -0.3, k2 = 0.1, k3 = -0.01, small
    # tangential terms), the principal point 6 px right of and 4 px above the image centre, and
    # the 5 x 5 grid filling 90 % of the view
    cam = Camera(width=1920, height=1080, fx=1600.0, fy=1600.0, cx=959.5 + 6.0, cy=539.5 - 4.0,
                 k1=-0.3, k2=0.1, k3=-0.01, p1=4e-4, p2=-3e-4, distance=400.0, tilt=5.0, tilt_axis=60.0,
                 yaw=-20.0)
    return Cell(cam, mirrored=True, robot_rotation=35.0, robot_offset=(150.0, -300.0), heights=(25.0,),
                coverage=0.9, name="strong-wide-angle")


def _mirrored() -> Cell:
    cam = Camera(width=1280, height=1024, fx=2400.0, fy=2400.0, k1=-0.08, distance=800.0,
                 tilt=8.0, tilt_axis=-40.0, yaw=70.0)
    return Cell(cam, mirrored=True, robot_rotation=120.0, robot_offset=(250.0, 350.0), heights=(20.0,),
                name="mirrored")


def _outliers() -> Cell:
    cam = Camera(width=1280, height=1024, fx=2200.0, fy=2200.0, k1=-0.1, distance=700.0,
                 tilt=6.0, tilt_axis=10.0, yaw=5.0)
    return Cell(cam, mirrored=True, robot_rotation=15.0, robot_offset=(-100.0, -500.0), heights=(10.0,),
                n_outliers=3, name="outliers")


def _nine_points() -> Cell:
    cam = Camera(width=1280, height=1024, fx=2200.0, fy=2200.0, k1=-0.05, distance=700.0,
                 tilt=4.0, tilt_axis=80.0, yaw=-15.0)
    return Cell(cam, mirrored=True, robot_rotation=-10.0, robot_offset=(50.0, 400.0), heights=(0.0,),
                grid=(3, 3), name="nine-points")


def _metres() -> Cell:
    cam = Camera(width=1280, height=1024, fx=2000.0, fy=2000.0, k1=-0.1, k2=0.02, distance=650.0,
                 tilt=10.0, tilt_axis=45.0, yaw=30.0)
    return Cell(cam, mirrored=True, robot_rotation=60.0, robot_offset=(400.0, 100.0), units="m",
                heights=(0.2,), robot_noise=1e-5, name="metres")


def _two_heights() -> Cell:
    cam = Camera(width=1280, height=1024, fx=2000.0, fy=2000.0, k1=-0.08, distance=700.0,
                 tilt=12.0, tilt_axis=-30.0, yaw=20.0)
    return Cell(cam, mirrored=True, robot_rotation=25.0, robot_offset=(-200.0, 300.0), heights=(0.0, 80.0),
                check_z=40.0, grid=(4, 4), name="two-heights")


#: name -> factory of a preset cell (call it: ``CELLS["tilt"]()``)
CELLS: dict[str, Callable[[], Cell]] = {
    "paper-like": _paper_like,
    "tilt": _tilt,
    "wide-angle": _wide_angle,
    "strong-wide-angle": _strong_wide_angle,
    "mirrored": _mirrored,
    "outliers": _outliers,
    "nine-points": _nine_points,
    "metres": _metres,
    "two-heights": _two_heights,
}


def get_cell(name: str) -> Cell:
    """The preset cell ``name`` (InputError naming the choices if unknown)."""
    try:
        return CELLS[name]()
    except KeyError:
        raise InputError(f"unknown cell {name!r}; choose one of {', '.join(CELLS)}") from None
