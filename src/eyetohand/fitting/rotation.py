"""Rotation centre and tool offset: where the target sits on the tool, from poses at several angles.

The robot reports a point ``F`` (its flange or TCP) and a tool angle ``rz``
(degrees about the robot's +z axis).  The target the camera sees sits at an
offset ``o`` in the tool frame, so it is at ``T = F + R(rz) o`` (``R`` the
rotation about z; only the x, y part of the offset is seen by rotations about
z).  A map fitted at one angle maps a pixel to ``F`` *at that angle*; at
another angle the robot misses by ``|R(rz) o - R(rz_ref) o|``, up to ``2 |o|``.

With poses at three or more distinct angles, :func:`estimate` finds ``o``
jointly with the map, by least squares (variable projection: for a trial
``o`` the map is fitted to the targets ``T(o)`` by the fit pipeline, and ``o``
minimises what is left), with its covariance from the Jacobian of that reduced
problem (which equals the joint problem's marginal covariance).  The fitted
map then sends a pixel to the target point itself; the position to command at
tool angle ``rz`` so that the target lands there is ``T - R(rz) o``
(:meth:`ToolOffset.command`).

Conventions: angles in degrees, positive counter-clockwise about +z seen from
above (x towards y); the reference angle is the most frequent angle of the
pairs (the calibration grid's), ties to the first in file order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import DegenerateError
from ..data.pairs import PointPairs

#: angles closer than this (degrees) are one angle
ANGLE_TOL = 0.01
#: the angles must span at least this arc (degrees) for the offset to be determined
MIN_ARC = 20.0


def rot(rz_deg: np.ndarray) -> np.ndarray:
    """Rotation matrices about +z, (N, 2, 2), for angles (N,) in degrees."""
    a = np.radians(np.asarray(rz_deg, dtype=float))
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def angle_groups(rz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct angles (sorted) and how many pairs have each (angles within ANGLE_TOL merged)."""
    z = np.sort(np.asarray(rz, dtype=float))
    groups = np.split(z, np.nonzero(np.diff(z) > ANGLE_TOL)[0] + 1)
    return np.array([g.mean() for g in groups]), np.array([g.size for g in groups])


def reference_angle(rz: np.ndarray) -> float:
    """The most frequent angle of ``rz`` (ties: the first in order)."""
    angles, counts = angle_groups(rz)
    best = angles[counts == counts.max()]
    first = next(a for a in rz if np.any(np.abs(best - a) <= ANGLE_TOL))
    return float(angles[np.argmin(np.abs(angles - first))])


def _arc(angles: np.ndarray) -> float:
    """Smallest arc (degrees) that holds every angle (on the circle)."""
    a = np.sort(np.mod(angles, 360.0))
    if a.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 360.0]]))
    return float(360.0 - gaps.max())


def check_identifiable(pairs: PointPairs) -> None:
    """DegenerateError saying which poses to add when the tool angles cannot determine the offset.

    Needs three or more distinct angles spanning at least :data:`MIN_ARC` degrees (two angles fix
    the offset only without redundancy: one bad pose would go unnoticed).
    """
    angles, _ = angle_groups(pairs.rz)
    ref = reference_angle(pairs.rz)
    if len(angles) == 2:
        other = float(angles[np.argmax(np.abs(angles - ref))])
        third = ref + (other - ref) / 2 if abs(other - ref) >= 2 * MIN_ARC else ref - (other - ref)
        raise DegenerateError(
            f"the pairs hold tool angles rz = {angles[0]:g} and {angles[1]:g} only: the target's offset "
            f"from the robot's point needs poses at three or more angles; add at least one pose about the "
            f"same position at a third angle (for example rz = {third:g}), or give all pairs one angle")
    arc = _arc(angles)
    if arc < MIN_ARC:
        raise DegenerateError(
            f"the tool angles span only {arc:.3g} degrees (rz = {', '.join(f'{a:g}' for a in angles[:6])}): "
            f"too close to determine the target's offset; add poses about one position spread over at "
            f"least {MIN_ARC:g} degrees (for example rz = {ref:g}, {ref + 45:g}, {ref + 90:g})")


@dataclass
class ToolOffset:
    """The target's offset from the robot's point, in the tool frame.

    Attributes
    ----------
    offset : (2,) ndarray
        ``o`` (x, y in the tool frame, robot units): the target is at ``F + R(rz) o``.
    cov : (2, 2) ndarray
        Covariance of ``offset`` (robot units squared).
    rz_ref : float
        Reference angle (degrees): ``map`` without an angle gives the position to command there.
    angles : list of float
        The distinct tool angles of the calibration pairs.
    """

    offset: np.ndarray
    cov: np.ndarray
    rz_ref: float
    angles: list[float]

    @property
    def radius(self) -> float:
        """``|o|``: the distance of the target from the rotation axis."""
        return float(np.hypot(*self.offset))

    @property
    def sigma(self) -> np.ndarray:
        """1-sigma of the offset's x and y (2,)."""
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    def shift(self, rz: Any) -> np.ndarray:
        """``R(rz) o`` (N, 2) for angles ``rz`` (N,), degrees."""
        return rot(np.atleast_1d(np.asarray(rz, dtype=float))) @ self.offset

    def targets(self, pairs: PointPairs) -> PointPairs:
        """The pairs with each robot point replaced by the target's position ``F + R(rz) o``."""
        xyz = pairs.xyz.copy()
        xyz[:, :2] += self.shift(pairs.rz)
        return pairs.with_xyz(xyz)

    def command(self, target_xyz: np.ndarray, rz: Any = None) -> np.ndarray:
        """Position to command (N, 3) at tool angle ``rz`` (scalar or (N,), default the reference)
        so that the target lands on ``target_xyz`` (N, 3)."""
        n = len(target_xyz)
        angle = np.broadcast_to(np.asarray(self.rz_ref if rz is None else rz, dtype=float), (n,))
        out = np.array(target_xyz, dtype=float, copy=True)
        out[:, :2] -= self.shift(angle)
        return out

    def describe(self, units: str) -> str:
        sx, sy = self.sigma
        return (f"target offset from the robot's point (tool frame): dx {self.offset[0]:.4g} +- {sx:.2g}, "
                f"dy {self.offset[1]:.4g} +- {sy:.2g} {units}, radius {self.radius:.4g} {units} "
                f"(from {len(self.angles)} tool angles; map without rz commands rz = {self.rz_ref:g})")

    def to_dict(self) -> dict[str, Any]:
        return {"offset": [float(v) for v in self.offset], "cov": [[float(v) for v in r] for r in self.cov],
                "rz_ref": float(self.rz_ref), "angles": [float(a) for a in self.angles],
                "radius": self.radius}

    @classmethod
    def from_dict(cls, d: Any) -> "ToolOffset":
        """ValueError naming the field when the record is malformed."""
        if not isinstance(d, dict):
            raise ValueError("'tool_offset' must be an object")

        def arr(key: str, shape: tuple[int, ...]) -> np.ndarray:
            try:
                a = np.asarray(d.get(key), dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"'tool_offset.{key}' must be numbers") from None
            if a.shape != shape or not np.isfinite(a).all():
                raise ValueError(f"'tool_offset.{key}' must be {shape} finite numbers")
            return a
        rz_ref = d.get("rz_ref")
        if isinstance(rz_ref, bool) or not isinstance(rz_ref, (int, float)) or not math.isfinite(rz_ref):
            raise ValueError("'tool_offset.rz_ref' must be a finite number (degrees)")
        angles = d.get("angles", [])
        if not isinstance(angles, list) or not all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                  for a in angles):
            raise ValueError("'tool_offset.angles' must be a list of numbers")
        return cls(arr("offset", (2,)), arr("cov", (2, 2)), float(rz_ref), [float(a) for a in angles])


def initial_offset(predicted_f: np.ndarray, pairs: PointPairs, rz_ref: float) -> np.ndarray:
    """``o`` (2,) from a map fitted at the reference angle, robust to a bad pose.

    Such a map sends a pixel to ``T - R(rz_ref) o``; for a pose at angle ``rz``,
    ``(R(rz) - R(rz_ref)) o = map(uv) - F``: two equations per pose, which one
    turned pose solves on its own.  The candidates are the least-squares solution
    of all poses and each turned pose's own solution; the one with the least
    median (over the turned poses) of the equations' residual is taken, and the
    least-squares solution of the turned poses within three robust standard
    deviations of it is returned (on clean poses: of all of them).  Least
    squares alone let one mis-detected pose among three pull ``o`` so far that the
    outlier search then rejected every turned pose (``benchmarks/bench_heldout.py``
    rotation-hard seed 14000).
    """
    A = rot(pairs.rz) - rot(np.array([rz_ref]))[0]                      # (N, 2, 2)
    b = predicted_f[:, :2] - pairs.xyz[:, :2]                           # (N, 2)
    o, *_ = np.linalg.lstsq(A.reshape(-1, 2), b.reshape(-1), rcond=None)
    d = np.abs((np.asarray(pairs.rz, dtype=float) - rz_ref + 180.0) % 360.0 - 180.0)
    turned = np.flatnonzero(d > ANGLE_TOL)
    if turned.size < 3:                  # no majority to take: the least-squares solution
        return o
    candidates = [o] + [np.linalg.solve(A[i], b[i]) for i in turned]

    def residual(c: np.ndarray) -> np.ndarray:
        return np.linalg.norm(A[turned] @ c - b[turned], axis=1)
    best = min(candidates, key=lambda c: float(np.median(residual(c))))
    # least squares again on the turned poses that agree with it (all of them on clean poses: the
    # least-squares solution of all poses, as without a bad one)
    r = residual(best)
    keep = turned[r <= 3.0 * 1.4826 * float(np.median(r)) + 1e-12 * (1.0 + float(np.abs(b).max()))]
    if keep.size >= 2:
        best, *_ = np.linalg.lstsq(A[keep].reshape(-1, 2), b[keep].reshape(-1), rcond=None)
    return best


def estimate(pairs: PointPairs, fit, start: np.ndarray, rz_ref: float) -> tuple[ToolOffset, Any]:
    """Least-squares offset jointly with the map (variable projection).

    Parameters
    ----------
    pairs : PointPairs
        The pairs (with ``rz``) the map is fitted to.
    fit : callable
        ``fit(target_pairs) -> model``: the fit pipeline for the chosen model.
    start : (2,) ndarray
        Starting offset (:func:`initial_offset`).
    rz_ref : float

    Returns
    -------
    (ToolOffset, model)
        The offset with its covariance, and the map fitted to the targets at that offset.
    """
    from scipy.optimize import least_squares

    def targets(o: np.ndarray) -> PointPairs:
        return ToolOffset(o, np.zeros((2, 2)), rz_ref, []).targets(pairs)

    def resid(o: np.ndarray) -> np.ndarray:
        t = targets(o)
        return fit(t).residuals(t)[:, :2].ravel()

    scale = max(float(np.sqrt(np.mean(np.sum((pairs.xyz[:, :2] - pairs.xyz[:, :2].mean(0)) ** 2, axis=1)))), 1e-12)
    res = least_squares(resid, np.asarray(start, dtype=float), method="lm", x_scale=np.array([scale, scale]),
                        diff_step=1e-6, xtol=1e-12, ftol=1e-12)
    o = res.x
    t = targets(o)
    model = fit(t)
    r = model.residuals(t)[:, :2].ravel()
    J = res.jac
    dof = r.size - model.n_params - 2
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((2, 2), np.inf)
    angles, _ = angle_groups(pairs.rz)
    return ToolOffset(o, 0.5 * (cov + cov.T), rz_ref, [float(a) for a in angles]), model


#: how a user declares the target on the rotation axis, in the CLI and in the library and the service
ON_AXIS_OPTION = "--target-on-axis (target_on_axis=True)"


def angle_refusal(asked: float, angles: Any) -> str:
    """The one sentence (no point named) with which every interface refuses the position to
    command at tool angle ``asked`` (degrees) from a calibration that has no tool offset and no
    declared on-axis target: why it cannot give it, and what pairs would.

    ``angles`` are the distinct tool angles of the calibration pairs (:func:`angle_groups`), or None
    when the pairs have no ``rz``.  Used by :meth:`eyetohand.Calibration.map`, so by the CLI, the
    service, the robot link and the page alike."""
    remedy = (f"calibrate with poses at three or more tool angles about one position (column rz) to map at "
              f"any angle, or with {ON_AXIS_OPTION} if the target sits on the rotation axis")
    if angles is None:
        why = "its pairs have no tool angle (no column rz)"
        own = "map without rz"
    elif len(angles) == 1:
        why = f"its pairs were all taken at rz = {float(angles[0]):g}, where alone the map holds"
        own = f"map at rz = {float(angles[0]):g}"
    else:
        shown = ", ".join(f"{float(a):g}" for a in list(angles)[:6])
        why = f"its pairs are at tool angles rz = {shown} but it holds no estimated tool offset"
        own = "map without rz"
    return (f"this calibration cannot give the position to command at tool angle rz = {asked:g}: {why}, so the "
            f"target's offset from the robot's point is unknown; {own}, or {remedy}")


def other_angle(rz: np.ndarray, rz_cal: float) -> int | None:
    """Index of the first angle of ``rz`` (N,) that is not ``rz_cal`` (within :data:`ANGLE_TOL`,
    modulo 360), or None."""
    bad = np.abs((rz - rz_cal + 180.0) % 360.0 - 180.0) > ANGLE_TOL
    return int(np.argmax(bad)) if bad.any() else None
