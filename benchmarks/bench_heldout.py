"""Held-out evaluation with an independent scene generator (not eyetohand.simulate).

The scenes are generated here, from scratch, with OpenCV's ``cv2.projectPoints``
(a pinhole camera with ``K``, ``k1..k3``, ``p1, p2``, an arbitrary pose), so
that blind spots the package's own simulator shares with the package show up:
strong tilt (30-45 degrees), short focal lengths and strong barrel lenses,
principal points off the image centre, non-square images, robot frames turned,
offset and mirrored, robots in mm or m, grids 3x3..7x7 and random layouts, one
to three heights, pixel noise 0.05-0.3 px, robot noise, 1-3 gross
mis-detections, rotation scenes (the tool at several angles ``rz`` with an
unknown target offset), and the paper's published data.

Each scene is calibrated through the public API only (``pairs_from_arrays``,
``calibrate``, ``Calibration.map``, ``save``/``load``; one scene per category
also through the command line) and its check error measured on noise-free
held-out points over the calibrated area, against

- an **oracle** that knows the camera: the pixels undistorted with the true
  ``K`` and distortion, then a projective map fitted by least squares in robot
  units to the pairs that are not planted outliers (a homography at one height,
  a 3x4 projection at several; with a tool offset, jointly with the offset);
- **OpenCV's obvious recipe**: ``cv2.findHomography`` (RANSAC, 3 px) from the
  robot points to the pixels, inverted (one homography per height, linear in z
  between them; with a tool offset, the offset by linear least squares from
  the rotated poses through the grid's homography).

Command: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks heldout``
(``-- --scenes N`` scenes per category, default 10; ``-- --explain CATEGORY:SEED`` prints
the model choice, the outlier report and every model's check error on one scene).  Results:
``benchmarks/results/heldout.md`` and ``.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import eyetohand as eh  # noqa: E402

RESULTS = Path(__file__).parent / "results"
IMAGE_SIZES = [(640, 480), (800, 600), (1280, 960), (1280, 1024), (1920, 1080), (2048, 1536), (1024, 1024)]
N_CHECK = 200
#: models also fitted by name on a scene above 2x the oracle (beside the candidates the choice scored)
SINGLE_NAMED = ("homography", "lens-k1", "lens", "pinhole-k1", "pinhole", "lens-free")
MULTI_NAMED = ("multiheight", "multiheight-k1", "multiheight-lens", "multiheight-pinhole-k1", "multiheight-pinhole")


# ----------------------------------------------------------------------------- the generator

def rot_axis(axis: np.ndarray, deg: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))
    return R


def rz_mat(deg: np.ndarray) -> np.ndarray:
    a = np.radians(np.asarray(deg, float))
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


@dataclass
class Camera:
    """A camera in the world frame (z up, the work plane near z = 0) and a robot frame.

    ``robot_to_world``: world_xy = A robot_xy + b (A a rotation times diag(1, hand)),
    world_z = robot_z * scale_z; lengths of the robot in ``units`` (``scale`` robot units per mm).
    """

    K: np.ndarray
    dist: np.ndarray                 # k1, k2, p1, p2, k3 (OpenCV's order)
    rvec: np.ndarray
    tvec: np.ndarray
    size: tuple[int, int]
    A: np.ndarray                    # (2, 2) robot xy -> world xy (mm)
    b: np.ndarray                    # (2,) mm
    scale: float                     # robot units per mm (1 or 1e-3)

    def world(self, xyz: np.ndarray) -> np.ndarray:
        xyz = np.atleast_2d(xyz) / self.scale
        return np.column_stack([xyz[:, :2] @ self.A.T + self.b, xyz[:, 2]])

    def robot(self, w: np.ndarray) -> np.ndarray:
        xy = np.linalg.solve(self.A, (w[:, :2] - self.b).T).T
        return np.column_stack([xy, w[:, 2]]) * self.scale

    def project(self, xyz: np.ndarray) -> np.ndarray:
        uv, _ = cv2.projectPoints(self.world(xyz).reshape(-1, 1, 3), self.rvec, self.tvec, self.K, self.dist)
        return uv.reshape(-1, 2)

    def depth_ok(self, xyz: np.ndarray) -> np.ndarray:
        R, _ = cv2.Rodrigues(self.rvec)
        return (self.world(xyz) @ R.T + self.tvec.ravel())[:, 2] > 0

    def in_image(self, uv: np.ndarray, margin: float) -> np.ndarray:
        W, H = self.size
        return (uv[:, 0] > margin) & (uv[:, 0] < W - 1 - margin) & (uv[:, 1] > margin) & (uv[:, 1] < H - 1 - margin)

    def distort(self, n: np.ndarray) -> np.ndarray:
        """Pixels of normalised undistorted points ``n`` (N, 2): OpenCV's model, as projectPoints."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = n[:, 0], n[:, 1]
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.column_stack([self.K[0, 0] * xd + self.K[0, 2], self.K[1, 1] * yd + self.K[1, 2]])

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Normalised undistorted image coordinates: OpenCV's iteration, then Newton's method on
        the forward model to machine precision."""
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        n = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(float), self.K, self.dist, None, None, None,
                                crit).reshape(-1, 2)
        h = 1e-7
        for _ in range(20):
            r = self.distort(n) - uv
            if np.abs(r).max() < 1e-10:
                break
            Jx = (self.distort(n + [h, 0]) - self.distort(n - [h, 0])) / (2 * h)
            Jy = (self.distort(n + [0, h]) - self.distort(n - [0, h])) / (2 * h)
            J = np.stack([Jx, Jy], -1)                                   # (N, 2, 2)
            n = n - np.linalg.solve(J, r[..., None])[..., 0]
        return n

    def backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Robot points at robot heights ``z`` seen at pixels ``uv`` (exact)."""
        n = self.undistort(uv)
        R, _ = cv2.Rodrigues(self.rvec)
        C = -R.T @ self.tvec.ravel()
        d = np.column_stack([n, np.ones(len(n))]) @ R                # rays in the world frame (rows)
        zw = np.broadcast_to(np.asarray(z, float), (len(n),)) / self.scale
        s = (zw - C[2]) / d[:, 2]
        w = C + s[:, None] * d
        return self.robot(w)


@dataclass
class Spec:
    """What a category draws; ranges are (lo, hi) drawn uniformly per scene."""

    tilt: tuple[float, float] = (0.0, 15.0)
    focal: tuple[float, float] = (1.0, 1.6)        # focal length / image width
    lens: str = "mild"                             # none, mild, strong, real
    pp_off: float = 0.03                           # principal point offset, fraction of the size
    hand: str = "random"                           # usual, flipped, random
    units: str = "mm"
    grid: tuple[int, int] | str = (5, 5)           # (nx, ny), "random" (nx, ny in 3..7), "layout" (random points)
    heights: tuple[int, int] = (1, 1)              # how many heights
    noise_px: tuple[float, float] = (0.05, 0.3)
    noise_robot: tuple[float, float] = (0.002, 0.02)   # mm per coordinate
    outliers: tuple[int, int] = (0, 0)
    aspect: float = 0.001                          # |fy / fx - 1| at most (square pixels: 0)
    rotation: bool = False
    fill: float = 0.85                             # part of the image the grid spans
    name: str = ""
    about: str = ""


#: distortion of real lenses as OpenCV's calibration gives them (k1, k2, p1, p2, k3) with their
#: focal length / image width: a 2.8 mm, 3.6 mm M12 board lens, a 6 mm and 8 mm C-mount
#: machine-vision lens, a webcam (typical published values; the generator draws around them)
REAL_LENSES = [
    ((-0.38, 0.17, 0.0005, -0.0003, -0.04), 0.52),
    ((-0.33, 0.12, 0.0008, 0.0004, -0.02), 0.62),
    ((-0.12, 0.08, 0.0002, -0.0002, -0.02), 0.95),
    ((-0.08, 0.12, -0.0003, 0.0001, -0.05), 1.25),
    ((0.06, -0.21, 0.0010, -0.0006, 0.15), 0.85),
]


def draw_camera(spec: Spec, rng: np.random.Generator) -> Camera:
    W, H = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    if spec.lens == "real":
        d0, fw = REAL_LENSES[rng.integers(len(REAL_LENSES))]
        dist = np.array(d0) * rng.uniform(0.85, 1.15, 5)
        f = W * fw * rng.uniform(0.95, 1.05)
    else:
        f = W * rng.uniform(*spec.focal)
        if spec.lens == "none":
            dist = np.zeros(5)
        elif spec.lens == "mild":
            dist = np.array([rng.uniform(-0.12, 0.05), rng.uniform(-0.05, 0.08), rng.normal(0, 5e-4),
                             rng.normal(0, 5e-4), rng.uniform(-0.02, 0.02)])
        else:                                                        # strong wide-angle
            dist = np.array([rng.uniform(-0.4, -0.25), rng.uniform(0.06, 0.15), rng.normal(0, 1e-3),
                             rng.normal(0, 1e-3), rng.uniform(-0.03, 0.0)])
    aspect = 1.0 + rng.uniform(-1, 1) * spec.aspect
    cx = (W - 1) / 2 + rng.uniform(-1, 1) * spec.pp_off * W
    cy = (H - 1) / 2 + rng.uniform(-1, 1) * spec.pp_off * H
    K = np.array([[f, 0, cx], [0, f * aspect, cy], [0, 0, 1.0]])
    # the camera looks down: camera x = world x, y = -world y, z = -world z; turned about its axis
    # (yaw) and tilted about a horizontal axis of the camera
    R0 = np.diag([1.0, -1.0, -1.0])
    yaw = rng.uniform(-180, 180)
    tilt = rng.uniform(*spec.tilt)
    phi = rng.uniform(0, 2 * np.pi)
    R = rot_axis([np.cos(phi), np.sin(phi), 0.0], tilt) @ rot_axis([0, 0, 1.0], yaw) @ R0
    dist_mm = rng.uniform(400, 1200)                                 # along the optical axis to the plane
    axis = R.T @ np.array([0, 0, 1.0])                               # optical axis in the world
    C = -dist_mm * axis                                              # the axis meets z = 0 at the origin
    tvec = -R @ C
    rvec, _ = cv2.Rodrigues(R)
    hand = {"usual": -1.0, "flipped": 1.0}.get(spec.hand, rng.choice([-1.0, 1.0]))
    theta = rng.uniform(-180, 180)
    A = rz_mat(theta) @ np.diag([1.0, hand])
    b = rng.uniform(-600, 600, 2)
    scale = 1e-3 if spec.units == "m" else 1.0
    return Camera(K, dist, rvec.ravel(), tvec.reshape(3, 1), (W, H), A, b, scale)


def robot_rect(cam: Camera, zs: list[float], fill: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned rectangle in the robot frame whose image at every height ``zs`` lies inside
    the central ``fill`` of the image: (lo, hi), both (2,)."""
    z = zs[0]
    W, H = cam.size
    m = 0.5 * (1 - fill) * np.array([W, H])
    box = np.array([[m[0], m[1]], [W - 1 - m[0], m[1]], [W - 1 - m[0], H - 1 - m[1]], [m[0], H - 1 - m[1]]])
    # the inner part of the image seen at z, in the robot frame; its largest inscribed rectangle
    # is searched about the centre
    edge = np.concatenate([box[i] + np.linspace(0, 1, 30)[:, None] * (box[(i + 1) % 4] - box[i]) for i in range(4)])
    quad = cam.backproject(edge, np.full(len(edge), z))[:, :2]
    c = cam.backproject(np.array([[(W - 1) / 2, (H - 1) / 2]]), np.array([z]))[0, :2]
    # a length scale from the view's footprint; the rectangle's sides within 1:3 of each other (a
    # user's grid is roughly the shape of the view: the largest area alone would give a sliver
    # along the far side of a tilted wide-angle view)
    L = float(np.sqrt(np.prod(0.5 * (quad.max(0) - quad.min(0)))))
    best = None
    for aspect in np.logspace(-0.48, 0.48, 13):
        h = L * np.array([np.sqrt(aspect), 1 / np.sqrt(aspect)])
        lo_s, hi_s = 0.0, 1.5
        for _ in range(30):
            s = 0.5 * (lo_s + hi_s)
            t = np.linspace(-1, 1, 15)
            pts = np.concatenate([np.column_stack([t, np.full(15, e)]) for e in (-1, 1)] +
                                 [np.column_stack([np.full(15, e), t]) for e in (-1, 1)]) * (s * h) + c
            xyz = np.concatenate([np.column_stack([pts, np.full(len(pts), zz)]) for zz in zs])
            pts = xyz[:, :2]
            ok = cam.depth_ok(xyz).all() and cam.in_image(cam.project(xyz), 0.5 * m.min()).all()
            # the pixels must also come back to the robot points (no fold of a strong lens)
            if ok:
                back = cam.backproject(cam.project(xyz), xyz[:, 2])
                ok = np.abs(back[:, :2] - pts).max() < 1e-6 * max(1.0, np.abs(pts).max())
            lo_s, hi_s = (s, hi_s) if ok else (lo_s, s)
        area = np.prod(lo_s * h)
        if best is None or area > best[0]:
            best = (area, c - lo_s * h, c + lo_s * h)
    return best[1], best[2]


@dataclass
class Scene:
    name: str
    seed: int
    cam: Camera
    pairs: "eh.PointPairs"
    planted: list[str]
    heights: list[float]
    check_uv: np.ndarray
    check_xyz: np.ndarray          # robot points (targets) seen at check_uv
    check_rz: np.ndarray | None = None
    offset: np.ndarray | None = None      # tool offset (robot units)
    info: dict = field(default_factory=dict)


def make_scene(spec: Spec, seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    cam = draw_camera(spec, rng)
    units_scale = cam.scale
    nh = int(rng.integers(spec.heights[0], spec.heights[1] + 1))
    z0 = rng.uniform(-50, 200) * units_scale
    dz = rng.uniform(20, 80) * units_scale
    heights = [z0 + k * dz for k in range(nh)]
    lo, hi = robot_rect(cam, heights, spec.fill, rng)
    if spec.grid == "layout":
        n = int(rng.integers(12, 41))
        grids = [np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n)])]
    else:
        nx, ny = spec.grid if spec.grid != "random" else tuple(rng.integers(3, 8, 2))
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny))
        grids = [np.column_stack([gx.ravel(), gy.ravel()])]
    xyz = np.concatenate([np.column_stack([grids[0], np.full(len(grids[0]), z)]) for z in heights])
    rz = None
    offset = None
    if spec.rotation:
        for _ in range(100):                                         # every rotated target in view
            r = rng.uniform(5, 40) * units_scale
            a = rng.uniform(0, 2 * np.pi)
            offset = r * np.array([np.cos(a), np.sin(a)])
            k = int(rng.integers(3, 6))
            arc = rng.uniform(60, 240)
            angles = np.linspace(-arc / 2, arc / 2, k) + rng.uniform(-20, 20)
            centre = lo + (hi - lo) * rng.uniform(0.35, 0.65, 2)
            rz = np.concatenate([np.zeros(len(xyz)), angles])
            allxyz = np.concatenate([xyz, np.column_stack([np.tile(centre, (k, 1)), np.full(k, heights[0])])])
            t = allxyz.copy()
            t[:, :2] += rz_mat(rz) @ offset
            tuv = cam.project(t)
            # in view, and where the lens does not fold (the pixel comes back to the point)
            if cam.in_image(tuv, 40.0).all() and \
                    np.abs(cam.backproject(tuv, t[:, 2])[:, :2] - t[:, :2]).max() < 1e-6 * max(1.0, np.abs(t).max()):
                break
        xyz = allxyz
    target = xyz.copy()
    if offset is not None:
        target[:, :2] += rz_mat(rz) @ offset
    uv = cam.project(target)
    uv_true, xyz_true = uv.copy(), xyz.copy()
    uv += rng.normal(0, rng.uniform(*spec.noise_px), uv.shape)
    robot = xyz + rng.normal(0, rng.uniform(*spec.noise_robot) * units_scale, xyz.shape)
    n_out = int(rng.integers(spec.outliers[0], spec.outliers[1] + 1))
    planted_idx = rng.choice(len(uv), n_out, replace=False) if n_out else np.array([], int)
    for i in planted_idx:
        size = rng.uniform(5, 30)
        for _ in range(100):                                         # kept inside the image
            a = rng.uniform(0, 2 * np.pi)
            d = size * np.array([np.cos(a), np.sin(a)])
            if cam.in_image(uv[i:i + 1] + d, 0.0)[0]:
                break
        uv[i] += d
    ids = [f"p{i:02d}" for i in range(len(uv))]
    pairs = eh.pairs_from_arrays(uv, robot, ids=ids, units=spec.units, rz=rz).with_image_size(cam.size)
    # noise-free check points over the calibrated area: random pixels inside the hull of the
    # calibration pixels (of the grid's noise-free projection), at heights inside the range
    # (of the targets at the highest plane; in a rotation scene the grid's, at rz = 0, with the offset)
    top = np.column_stack([grids[0], np.full(len(grids[0]), max(heights))])
    if offset is not None:
        top[:, :2] += offset
    hull_uv = cam.project(top)
    hull = cv2.convexHull(hull_uv.astype(np.float32)).reshape(-1, 2).astype(float)
    W, H = cam.size
    pts = []
    while len(pts) < N_CHECK:
        q = rng.uniform([0, 0], [W - 1, H - 1], (4 * N_CHECK, 2))
        ins = [cv2.pointPolygonTest(hull.astype(np.float32), (float(a), float(b)), False) > 0 for a, b in q]
        pts.extend(q[np.array(ins)])
    cuv = np.array(pts[:N_CHECK])
    cz = (np.full(N_CHECK, heights[0]) if nh == 1 else rng.uniform(min(heights), max(heights), N_CHECK))
    cxyz = cam.backproject(cuv, cz)
    crz = rng.uniform(-180, 180, N_CHECK) if spec.rotation else None
    return Scene(spec.name, seed, cam, pairs, sorted(ids[i] for i in planted_idx), heights, cuv, cxyz, crz, offset,
                 {"size": cam.size, "f": float(cam.K[0, 0]), "dist": cam.dist.tolist(),
                  "n_pairs": len(uv), "n_heights": nh, "uv_true": uv_true, "xyz_true": xyz_true})


# ----------------------------------------------------------------------------- the references

def fit_projective(n_uv: np.ndarray, xyz: np.ndarray, multi: bool, rz: np.ndarray | None = None,
                   scale: float = 1.0):
    """Least-squares projective map (robot units) from normalised undistorted points to robot x, y:
    a homography (one height) or, with ``multi``, a 3x4 projection inverted at each z (a ray to the
    plane); with ``rz``, a target offset jointly.  Returns a function (uv_n, z) -> xy and the offset."""
    if multi:
        # camera projection P (3x4) from robot points to normalised pixels, DLT then least squares
        # in robot units through the ray-plane intersection
        def inter(P, nuv, z):
            # solve P [x y z 1] ~ [u v 1] for x, y
            out = np.empty((len(nuv), 2))
            for i, (u, v) in enumerate(nuv):
                A = np.array([P[0, :2] - u * P[2, :2], P[1, :2] - v * P[2, :2]])
                rhs = -np.array([P[0, 2] * z[i] + P[0, 3] - u * (P[2, 2] * z[i] + P[2, 3]),
                                 P[1, 2] * z[i] + P[1, 3] - v * (P[2, 2] * z[i] + P[2, 3])])
                out[i] = np.linalg.solve(A, rhs)
            return out
        X = np.column_stack([xyz, np.ones(len(xyz))])
        rows = []
        for (u, v), x in zip(n_uv, X):
            rows.append(np.concatenate([x, np.zeros(4), -u * x]))
            rows.append(np.concatenate([np.zeros(4), x, -v * x]))
        P0 = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 4)
        P0 /= np.linalg.norm(P0)
        res = least_squares(lambda p: (inter(p.reshape(3, 4), n_uv, xyz[:, 2]) - xyz[:, :2]).ravel(), P0.ravel(),
                            method="lm")
        P = res.x.reshape(3, 4)
        return (lambda nuv, z: inter(P, nuv, np.broadcast_to(z, (len(nuv),)))), None
    H0, _ = cv2.findHomography(n_uv, xyz[:, :2], 0)

    def hmap(h, nuv):
        Hm = np.append(h, 1.0).reshape(3, 3)
        p = np.column_stack([nuv, np.ones(len(nuv))]) @ Hm.T
        return p[:, :2] / p[:, 2:]

    x0 = (H0 / H0[2, 2]).ravel()[:8]
    if rz is None:
        res = least_squares(lambda h: (hmap(h, n_uv) - xyz[:, :2]).ravel(), x0, method="lm")
        h = res.x
        return (lambda nuv, z: hmap(h, nuv)), None
    R = rz_mat(rz)

    def resid(p):
        t = xyz[:, :2] + np.einsum("nij,j->ni", R, p[8:])
        return (hmap(p[:8], n_uv) - t).ravel()
    res = least_squares(resid, np.concatenate([x0, np.zeros(2)]), method="lm")
    # the homography above started from the robot points at their own angle: refit from the
    # converged offset (LM from a zero offset finds it in one basin: the problem is linear in o)
    h = res.x[:8]
    return (lambda nuv, z: hmap(h, nuv)), res.x[8:]


def oracle(sc: Scene) -> dict:
    p = sc.pairs
    keep = np.array([i not in sc.planted for i in p.ids])
    nuv = sc.cam.undistort(p.uv[keep])
    multi = len(sc.heights) > 1
    f, o = fit_projective(nuv, p.xyz[keep], multi, None if p.rz is None else p.rz[keep])
    xy = f(sc.cam.undistort(sc.check_uv), sc.check_xyz[:, 2])
    return {"xy": xy, "offset": o}


def opencv_recipe(sc: Scene) -> dict:
    """cv2.findHomography with RANSAC (3 px), robot -> pixel per height, inverted; linear in z
    between heights; a tool offset by linear least squares from the rotated poses."""
    p = sc.pairs
    zs = np.array(sc.heights)
    rz = p.rz if p.rz is not None else np.zeros(len(p))
    Hs = []
    for z in zs:
        sel = (np.abs(p.z - z) < 1e-3 * (np.ptp(p.xyz[:, :2]) + 1e-9) + 1e-9) & (np.abs(rz) < 1e-9)
        H, _ = cv2.findHomography(p.xyz[sel, :2], p.uv[sel], cv2.RANSAC, 3.0)
        Hs.append(np.linalg.inv(H))

    def hmap(Hm, uv):
        q = np.column_stack([uv, np.ones(len(uv))]) @ Hm.T
        return q[:, :2] / q[:, 2:]

    def mapz(uv, z):
        z = np.broadcast_to(z, (len(uv),))
        if len(zs) == 1:
            return hmap(Hs[0], uv)
        k = np.clip(np.searchsorted(zs, z) - 1, 0, len(zs) - 2)
        out = np.empty((len(uv), 2))
        for j in range(len(zs) - 1):
            s = k == j
            t = ((z[s] - zs[j]) / (zs[j + 1] - zs[j]))[:, None]
            out[s] = (1 - t) * hmap(Hs[j], uv[s]) + t * hmap(Hs[j + 1], uv[s])
        return out
    o = None
    if p.rz is not None:
        rot = np.abs(rz) > 1e-9
        A = (rz_mat(rz[rot]) - np.eye(2)).reshape(-1, 2)
        b = (mapz(p.uv[rot], p.z[rot]) - p.xyz[rot, :2]).reshape(-1)
        o = np.linalg.lstsq(A, b, rcond=None)[0]
        # the grid's homography maps to F = T - o at rz = 0: to the target add o back
    xy = mapz(sc.check_uv, sc.check_xyz[:, 2])
    if o is not None:
        xy = xy + o
    return {"xy": xy, "offset": o}


def _command_error(sc: Scene, xyz: np.ndarray) -> float:
    """rms x-y error of commanded positions ``xyz`` (N, 3) at the check angles."""
    want = sc.check_xyz[:, :2] - np.einsum("nij,j->ni", rz_mat(sc.check_rz), sc.offset)
    return float(np.sqrt(np.mean(np.sum((xyz[:, :2] - want) ** 2, axis=1))))


def check_error(sc: Scene, target_xy: np.ndarray, offset: np.ndarray | None) -> float:
    """rms of the x-y error: of the target point, or with a tool offset, of the position to command
    at the check angles (``target - R(rz) o``)."""
    want = sc.check_xyz[:, :2]
    got = target_xy
    if sc.offset is not None:
        R = rz_mat(sc.check_rz)
        want = want - np.einsum("nij,j->ni", R, sc.offset)
        got = got - np.einsum("nij,j->ni", R, offset)
    return float(np.sqrt(np.mean(np.sum((got - want) ** 2, axis=1))))


# ----------------------------------------------------------------------------- the categories

CATEGORIES = [
    Spec(name="strong-tilt", tilt=(30, 45), about="tilt 30-45 deg, mild lens, 5x5"),
    Spec(name="wide-angle", focal=(0.42, 0.6), lens="strong", pp_off=0.04, grid=(6, 6),
         about="f 0.42-0.6 W, k1 -0.25..-0.4, principal point up to 4 % off, 6x6"),
    Spec(name="mirrored", hand="flipped", tilt=(5, 25),
         about="robot x-y with the image's handedness (the other of the usual), tilt 5-25"),
    Spec(name="misdetections", outliers=(1, 3), grid=(6, 6), tilt=(5, 30), about="1-3 gross errors 5-30 px, 6x6"),
    Spec(name="nine-points", grid=(3, 3), tilt=(5, 30), about="3x3, mild lens"),
    Spec(name="nine+outlier", grid=(3, 3), tilt=(5, 30), outliers=(1, 1), about="3x3, one gross error"),
    Spec(name="metres", units="m", grid="random", tilt=(0, 35), about="robot in m, grids 3x3..7x7"),
    Spec(name="heights", heights=(2, 3), grid=(4, 4), tilt=(5, 30), about="2-3 heights 20-80 mm apart, 4x4 each"),
    Spec(name="layout", grid="layout", tilt=(0, 35), about="12-40 random points"),
    Spec(name="real-lens", lens="real", grid=(5, 5), tilt=(0, 30),
         about="distortion of published real lenses (M12 2.8/3.6 mm, C-mount 6/8 mm, webcam)"),
    Spec(name="rotation", rotation=True, tilt=(0, 30), about="5x5 at rz 0 + 3-5 poses over 60-240 deg, offset 5-40 mm"),
    Spec(name="mixed", tilt=(0, 45), focal=(0.5, 1.6), lens="strong", grid="random", outliers=(0, 3),
         heights=(1, 2), about="everything drawn at once: strong lens, 3x3..7x7, 0-3 gross, 1-2 heights"),
    Spec(name="wide+aspect", focal=(0.42, 0.6), lens="strong", pp_off=0.04, grid=(6, 6), aspect=0.005,
         about="the wide-angle scenes with pixels up to 0.5 % off square (fy / fx 0.995-1.005)"),
    Spec(name="rotation-hard", rotation=True, tilt=(20, 40), units="m", hand="random", outliers=(1, 2),
         lens="real", about="rotation scenes in m, tilt 20-40, real lenses, 1-2 gross errors"),
]


def run_scene(spec: Spec, seed: int, tmp: Path) -> dict:
    sc = make_scene(spec, seed)
    row = {"category": spec.name, "seed": seed, "units": spec.units, "n_pairs": len(sc.pairs),
           "planted": sc.planted, "image": list(sc.cam.size), "f": round(sc.info["f"], 1),
           "k1": round(float(sc.cam.dist[0]), 3)}
    ref = oracle(sc)
    cvr = opencv_recipe(sc)
    row["oracle"] = check_error(sc, ref["xy"], ref["offset"])
    row["opencv"] = check_error(sc, cvr["xy"], cvr["offset"])
    t = time.perf_counter()
    try:
        cal = eh.calibrate(sc.pairs, seed=0)
    except eh.EyetohandError as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    except Exception as exc:                                         # a bug: reported, not hidden
        row["error"] = f"EXCEPTION {type(exc).__name__}: {exc}"
        return row
    row["seconds"] = time.perf_counter() - t
    path = tmp / f"{spec.name}-{seed}.json"
    cal.save(path)
    cal2 = eh.Calibration.load(path)
    z = sc.check_xyz[:, 2] if cal.model.multi_height else None
    try:
        xyz = cal2.map(sc.check_uv, z, rz=sc.check_rz) if sc.offset is not None else cal2.map(sc.check_uv, z)
    except eh.MappingError as exc:
        # the calibration refuses a check pixel (outside its model's domain): a failed scene, said
        row["model"] = cal.model.kind
        row["error"] = f"refused a check point: {exc}"
        return row
    same = np.abs(xyz - (cal.map(sc.check_uv, z, rz=sc.check_rz) if sc.offset is not None
                         else cal.map(sc.check_uv, z))).max()
    row["reload_diff"] = float(same)
    if sc.offset is not None:
        row["auto"] = _command_error(sc, xyz)
        row["offset_err"] = float(np.hypot(*(cal.tool_offset.offset - sc.offset)))
    else:
        row["auto"] = float(np.sqrt(np.mean(np.sum((xyz[:, :2] - sc.check_xyz[:, :2]) ** 2, axis=1))))
    row["model"] = cal.model.kind
    row["rejected"] = sorted(cal.rejected_ids)
    row["exact"] = row["rejected"] == sc.planted
    row["ratio_oracle"] = row["auto"] / row["oracle"]
    row["ratio_opencv"] = row["auto"] / row["opencv"]
    if cal.model.kind.endswith("+rbf"):                               # the correction admitted: did it help?
        base = eh.calibrate(sc.pairs, model=cal.model.kind[:-len("+rbf")], seed=0)
        zb = sc.check_xyz[:, 2] if base.model.multi_height else None
        mb = base.map(sc.check_uv, zb, rz=sc.check_rz) if sc.offset is not None else base.map(sc.check_uv, zb)
        row["base_alone"] = check_error(sc, mb[:, :2], None) if sc.offset is None else _command_error(sc, mb)
    if row["ratio_oracle"] > 2.0:
        # above 2x the oracle: every candidate the choice scored, fitted by name (outliers "auto"):
        # was a better one there?
        cands = {}
        names = [c.model for c in (cal.selection.rows if cal.selection else [])
                 if c.ok and ("+rbf" not in c.model or c.model == cal.model.kind)]
        names += [k for k in (MULTI_NAMED if len(sc.heights) > 1 else SINGLE_NAMED) if k not in names]
        for name in names:
            try:
                cc = eh.calibrate(sc.pairs, model=name, seed=0)
            except eh.EyetohandError:
                continue
            zc = sc.check_xyz[:, 2] if cc.model.multi_height else None
            try:
                m = cc.map(sc.check_uv, zc, rz=sc.check_rz) if sc.offset is not None else cc.map(sc.check_uv, zc)
            except eh.MappingError:
                continue                    # that model refuses a check pixel (its lens folds there)
            cands[name] = check_error(sc, m[:, :2], None) if sc.offset is None else _command_error(sc, m)
        row["candidates"] = cands
        if cands:
            row["best_model"] = min(cands, key=cands.get)
            row["best"] = cands[row["best_model"]]
    return row


def run_cli(spec: Spec, seed: int, tmp: Path) -> dict:
    """The same scene through the command line: calibrate a CSV, map the check pixels, compare
    with the API's calibration (the mapped points must agree to the CSV's printed digits)."""
    sc = make_scene(spec, seed)
    d = tmp / f"cli-{spec.name}-{seed}"
    d.mkdir()
    sc.pairs.to_csv(d / "pairs.csv")
    with open(d / "pts.csv", "w") as fh:
        cols = "u,v" + (",z" if len(sc.heights) > 1 else "") + (",rz" if sc.offset is not None else "")
        fh.write(cols + "\n")
        for i, (u, v) in enumerate(sc.check_uv):
            extra = ([sc.check_xyz[i, 2]] if len(sc.heights) > 1 else []) + \
                    ([sc.check_rz[i]] if sc.offset is not None else [])
            fh.write(",".join(repr(float(t)) for t in [u, v] + extra) + "\n")
    exe = [sys.executable, "-m", "eyetohand"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    W, H = sc.cam.size
    r1 = subprocess.run(exe + ["calibrate", str(d / "pairs.csv"), "-o", str(d / "cal.json"), "--quiet",
                               "--image-size", str(W), str(H)], capture_output=True, text=True, env=env)
    if r1.returncode != 0:
        return {"category": spec.name, "seed": seed, "cli": f"calibrate exit {r1.returncode}: {r1.stderr.strip()[-300:]}"}
    r2 = subprocess.run(exe + ["map", str(d / "cal.json"), str(d / "pts.csv"), "-o", str(d / "mapped.csv")],
                        capture_output=True, text=True, env=env)
    if r2.returncode != 0:
        return {"category": spec.name, "seed": seed, "cli": f"map exit {r2.returncode}: {r2.stderr.strip()[-300:]}"}
    import csv
    with open(d / "mapped.csv") as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    cal = eh.calibrate(sc.pairs, seed=0)
    z = sc.check_xyz[:, 2] if cal.model.multi_height else None
    api = cal.map(sc.check_uv, z, rz=sc.check_rz) if sc.offset is not None else cal.map(sc.check_uv, z)
    return {"category": spec.name, "seed": seed, "cli_api_diff": float(np.abs(xy - api[:, :2]).max()),
            "cli_model": json.loads((d / "cal.json").read_text())["model"]["kind"], "api_model": cal.model.kind}


def paper_row() -> dict:
    """The published data: fit on Table 1, check on Table 2 (no oracle: the camera is unknown)."""
    t1 = eh.datasets.paper()
    cal, chk = None, None
    cal_pairs, chk_pairs = t1 if isinstance(t1, tuple) else (t1.calibration, t1.check)
    cal = eh.calibrate(cal_pairs, seed=0)
    e = np.linalg.norm(cal.map(chk_pairs.uv)[:, :2] - chk_pairs.xyz[:, :2], axis=1)
    H, _ = cv2.findHomography(cal_pairs.xyz[:, :2], cal_pairs.uv, cv2.RANSAC, 3.0)
    q = np.column_stack([chk_pairs.uv, np.ones(len(chk_pairs))]) @ np.linalg.inv(H).T
    eo = np.linalg.norm(q[:, :2] / q[:, 2:] - chk_pairs.xyz[:, :2], axis=1)
    return {"auto": float(np.sqrt(np.mean(e ** 2))), "opencv": float(np.sqrt(np.mean(eo ** 2))),
            "model": cal.model.kind, "rejected": cal.rejected_ids}


def explain(category: str, seed: int) -> None:
    """Print what happened on one scene: the model choice table, the outlier report, and the check
    error of every model fitted by name, with outliers "auto" and on the pairs that are not planted."""
    spec = next(c for c in CATEGORIES if c.name == category)
    sc = make_scene(spec, seed)
    p = sc.pairs
    ref = oracle(sc)
    print(f"{category} seed {seed}: {len(p)} pairs, image {sc.cam.size}, K {np.round(sc.cam.K, 2).tolist()}, "
          f"dist {np.round(sc.cam.dist, 4).tolist()}, planted {sc.planted}")
    print(f"oracle {check_error(sc, ref['xy'], ref['offset']):.4g}")
    cal = eh.calibrate(p, seed=0)

    def err(c) -> float:
        z = sc.check_xyz[:, 2] if c.model.multi_height else None
        if sc.offset is not None:
            return _command_error(sc, c.map(sc.check_uv, z, rz=sc.check_rz))
        return check_error(sc, c.map(sc.check_uv, z)[:, :2], None)
    print(cal.selection.format_table() if cal.selection else "(no selection)")
    print(f"auto: {cal.model.kind} {err(cal):.4g}, rejected {cal.rejected_ids}"
          + (f"; outlier note: {cal.outliers.note}" if cal.outliers and cal.outliers.note else ""))
    clean = p.subset([i for i, k in enumerate(p.ids) if k not in sc.planted])
    for name in (MULTI_NAMED if len(sc.heights) > 1 else SINGLE_NAMED):
        out = []
        for label, pairs, mode in (("outliers auto", p, "auto"), ("planted removed", clean, "none")):
            try:
                c = eh.calibrate(pairs, model=name, outliers=mode, seed=0)
                out.append(f"{label} {err(c):.4g}" + (f" (rejected {c.rejected_ids})" if c.rejected_ids else ""))
            except eh.EyetohandError as exc:
                out.append(f"{label} refused ({str(exc)[:60]})")
        print(f"  {name:24s} " + "; ".join(out))


def main(argv: list[str]) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m benchmarks heldout")
    ap.add_argument("--explain", metavar="CATEGORY:SEED", help="print what happened on one scene and stop")
    ap.add_argument("--scenes", type=int, default=10, help="scenes per category (seeds 0..N-1)")
    ap.add_argument("--only", default=None, help="comma-separated categories")
    ap.add_argument("--no-cli", action="store_true")
    args = ap.parse_args(argv)
    if args.explain:
        cat, seed = args.explain.rsplit(":", 1)
        explain(cat, int(seed))
        return 0
    cats = [c for c in CATEGORIES if args.only is None or c.name in args.only.split(",")]
    rows: list[dict] = []
    cli: list[dict] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for spec in cats:
            ci = [c.name for c in CATEGORIES].index(spec.name)
            for seed in range(args.scenes):
                s = 1000 * (ci + 1) + seed
                rows.append(run_scene(spec, s, tmp))
                r = rows[-1]
                print(f"{spec.name:14s} seed {s}: " + (r.get("error") or
                      f"auto {r['auto']:.4g} oracle {r['oracle']:.4g} opencv {r['opencv']:.4g} "
                      f"ratio {r['ratio_oracle']:.2f} {r['model']} rejected {r['rejected']} planted {r['planted']}"),
                      flush=True)
            if not args.no_cli:
                cli.append(run_cli(spec, 1000 * (ci + 1), tmp))
        paper = paper_row() if args.only is None else None
    elapsed = time.perf_counter() - t0
    L = write_report(rows, cli, paper, cats, args.scenes, elapsed)
    print("\n".join(L))
    return 0


def write_report(rows, cli, paper, cats, n, elapsed) -> list[str]:
    L = ["# Held-out evaluation with an independent scene generator", "",
         "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks heldout`", "",
         f"eyetohand {eh.__version__}; {n} scenes per category (seeds 1000k+0..{n - 1}), `calibrate(pairs)` with "
         f"its defaults, the image size given; check rms (x-y 2-norm, robot units) on {N_CHECK} noise-free "
         "pixels inside the calibrated area (at random heights in the range with several heights; with a tool "
         "offset, of the position to command at random angles). oracle: the true K and distortion, then a "
         "projective map by least squares in robot units on the non-planted pairs; OpenCV: findHomography RANSAC "
         "3 px. Ratios: median over the scenes of the per-scene ratio.", "",
         "| category | what | scenes | auto chose | median auto | auto / oracle | worst | auto / OpenCV "
         "| > 2x oracle | refused / exceptions | rejected = planted |",
         "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for spec in cats:
        sel = [r for r in rows if r["category"] == spec.name]
        ok = [r for r in sel if "error" not in r]
        if not ok:
            L.append(f"| {spec.name} | {spec.about} | {len(sel)} | - | - | - | - | - | - | {len(sel)} | - |")
            continue
        models: dict[str, int] = {}
        for r in ok:
            models[r["model"]] = models.get(r["model"], 0) + 1
        ro = [r["ratio_oracle"] for r in ok]
        L.append(f"| {spec.name} | {spec.about} | {len(sel)} | "
                 + ", ".join(f"{k} x{v}" for k, v in sorted(models.items(), key=lambda kv: -kv[1]))
                 + f" | {np.median([r['auto'] for r in ok]):.4g} | **{np.median(ro):.2f}** | {max(ro):.2f} "
                 f"| {np.median([r['ratio_opencv'] for r in ok]):.3g} | {sum(x > 2 for x in ro)} "
                 f"| {len(sel) - len(ok)} | {sum(r['exact'] for r in ok)}/{len(ok)} |")
    if paper:
        L += ["", f"Published data (the paper's Table 1 fit, Table 2 check, mm): auto {paper['auto']:.4g} "
              f"({paper['model']}), OpenCV findHomography {paper['opencv']:.4g}, ratio "
              f"{paper['auto'] / paper['opencv']:.2f}; no oracle (the camera is unknown)."]
    bad = [r for r in rows if "error" in r or r["ratio_oracle"] > 2 or not r["exact"]]
    L += ["", "Scenes refused, above 2x the oracle, or with rejected ids other than the planted:", "",
          "| category | seed | pairs | image, f, k1 | model | auto | oracle | ratio | best candidate by name | rejected | planted |",
          "| --- | ---: | ---: | --- | --- | ---: | ---: | ---: | --- | --- | --- |"]
    for r in bad:
        if "error" in r:
            L.append(f"| {r['category']} | {r['seed']} | {r['n_pairs']} | {r['image']}, {r['f']}, {r['k1']} | "
                     f"refused: {r['error'][:200]} | | {r['oracle']:.4g} | | | | {', '.join(r['planted']) or '-'} |")
        else:
            L.append(f"| {r['category']} | {r['seed']} | {r['n_pairs']} | {r['image'][0]}x{r['image'][1]}, {r['f']}, "
                     f"{r['k1']} | {r['model']} | {r['auto']:.4g} | {r['oracle']:.4g} | {r['ratio_oracle']:.2f} | "
                     + (f"{r['best_model']} {r['best']:.4g} ({r['best'] / r['oracle']:.2f}x) | " if "best" in r else "- | ")
                     + f"{', '.join(r['rejected']) or '-'} | {', '.join(r['planted']) or '-'} |")
    rbf = [r for r in rows if "base_alone" in r]
    if rbf:
        L += ["", f"A residual correction (`<base>+rbf`) was chosen in {len(rbf)} of {len(rows)} scenes; its check "
              "rms against its base fitted alone: " + ", ".join(
                  f"{r['category']} {r['seed']} {r['auto']:.3g} vs {r['base_alone']:.3g}" for r in rbf)
              + f" (better in {sum(r['auto'] < r['base_alone'] for r in rbf)})."]
    if cli:
        L += ["", "The command line (`eyetohand calibrate PAIRS.csv --image-size W H`, `eyetohand map`) on the "
              "first scene of each category, against the API's calibration of the same pairs:", ""]
        for c in cli:
            L.append(f"- {c['category']} seed {c['seed']}: " + (c.get("cli") or
                     f"{c['cli_model']} (API {c['api_model']}), largest difference of the mapped x, y "
                     f"{c['cli_api_diff']:.3g} (the CSV prints 6 decimals)"))
    rl = max((r.get("reload_diff", 0.0) for r in rows), default=0.0)
    L += ["", f"`Calibration.save` / `load` round trip: largest change of a mapped coordinate {rl:.3g}.",
          "", f"({elapsed:.0f} s)"]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "heldout.md").write_text("\n".join(L) + "\n")
    (RESULTS / "heldout.json").write_text(json.dumps({"rows": rows, "cli": cli, "paper": paper}, indent=1) + "\n")
    return L


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
