"""The Brown-Conrady lens distortion: one implementation of its polynomial and of its inverse.

OpenCV's model of normalised image points (``k1, k2, k3`` radial, ``p1, p2`` tangential), acting
on the *undistorted* point ``p = (x, y)``, ``r2 = x^2 + y^2``::

    xd = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y

:func:`distort` evaluates it (the simulator's camera, the pinhole model's projection, the checks of
the lens models), :func:`undistort` inverts it by Newton's method (the lens, multi-height and pinhole
models' mapping, and the simulator's exact back-projection, which asks for convergence to 1e-15),
:func:`radial_undistort` inverts a radial lens with Newton on one unknown per point.  The domain
where the inverse is verified to give the one undistorted point in front of the distortion's fold
(:class:`DistortionDomain`) is here too: every model that undistorts mixes it in.

The arithmetic of :func:`distort` is the one the simulator has always used, and :func:`undistort`'s
Newton step computes the same residual, so that the simulated cells' data stay bit for bit what
they were when the simulator had its own copy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import DOMAIN_BLOCK, HORIZON_TOL, Model, complex_rows, first_at_or_below, horizon_why

#: Newton steps of the undistortion of the models (it stops after the first step below NEWTON_TOL)
NEWTON_MAX = 12
NEWTON_TOL = 1e-6


def distort(x: np.ndarray, y: np.ndarray, k1: Any, k2: Any, k3: Any, p1: Any, p2: Any
            ) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady distortion ``(xd, yd)`` of undistorted normalised points ``x, y`` (any
    broadcastable shapes; the coefficients scalars or arrays that broadcast against them)."""
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def distort_det(x: np.ndarray, y: np.ndarray, k1, k2, k3, p1, p2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`distort` of normalised points and the determinant of its Jacobian there (positive
    in front of the fold)."""
    xd, yd = distort(x, y, k1, k2, k3, p1, p2)
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    g = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))             # 2 d rad / d(r2)
    P1, P2 = 2.0 * p1, 2.0 * p2
    a = g * x2 + rad + P1 * y + 3.0 * P2 * x
    b = g * xy + P1 * x + P2 * y
    d = g * y2 + rad + 3.0 * P1 * y + P2 * x
    return xd, yd, a * d - b * b


def radial_series(r2: np.ndarray, k1: Any, k2: Any) -> np.ndarray:
    """``1 + b1 r2 + b2 r2^2 + b3 r2^3 + b4 r2^4``: the series inverse of the radial distortion
    ``1 + k1 r^2 + k2 r^4`` (Drap & Lefevre 2016, to r^8), the scale that takes a distorted
    normalised point most of the way to its undistorted one (the Newton start of
    :func:`undistort` and :func:`radial_undistort`).  ``r2`` (...) is the distorted point's squared
    radius; the coefficients are scalars or broadcast against it."""
    b1, b2 = -k1, 3.0 * k1 * k1 - k2
    b3 = -12.0 * k1 ** 3 + 8.0 * k1 * k2
    b4 = 55.0 * k1 ** 4 - 55.0 * k1 * k1 * k2 + 5.0 * k2 * k2
    s = r2 * b4
    s += b3
    s *= r2
    s += b2
    s *= r2
    s += b1
    s *= r2
    s += 1.0
    return s


def undistort(xd: np.ndarray, yd: np.ndarray, k1, k2, k3, p1, p2, *, start: tuple[np.ndarray, np.ndarray] | None = None,
              tol: float = NEWTON_TOL, max_iter: int = NEWTON_MAX, step: str = "max",
              residual: str = "models") -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by Newton's method, vectorised over points and parameter vectors.

    Parameters
    ----------
    xd, yd : ndarray
        Distorted normalised points (any broadcastable shapes).
    k1, k2, k3, p1, p2 : float or ndarray
        The coefficients (``k3`` the scalar 0: its terms are left out of the arithmetic).
    start : (x, y), optional
        Where Newton starts (arrays it may overwrite).  Default: the series inverse of the radial
        part in k1 and k2 (:func:`radial_series`, Drap & Lefevre 2016, to r^8) minus the tangential
        shift at the distorted point, so that two or three steps reach machine precision even for
        a wide-angle lens.
    tol, max_iter : float, int
        Newton stops after the first step below ``tol`` (normalised units), or after ``max_iter``
        steps.  Newton converges quadratically, so after a step below the models' 1e-6 what is
        left is about its square, 1e-12 or less (below 1e-9 px for any focal length under 1000 px).
    step : {"max", "sum"}
        How a step is measured: the largest ``|dx|`` or ``|dy|`` over the points (``<= tol``; the
        models), or the largest ``|dx| + |dy|`` (``< tol``; the simulator's exact back-projection).
    residual : {"models", "simulator"}
        The order of operations of the residual Newton drives to zero, the same sum either way:
        the models' (their fits, stopped at ``tol``, depend on its last bits: the held-out
        benchmark's rotation and wide-angle fits move by up to 12 % with the other order), or
        :func:`distort`'s (the simulator's, whose Newton runs to convergence, so that its data
        are the distortion's exact inverse in its own arithmetic).

    Returns
    -------
    x, y : ndarray

    The step is computed in place (the models' hot path); the residual it drives to zero is
    :func:`distort`'s, in its arithmetic.  NaN (a parameter vector whose lens folds over) keeps
    iterating to ``max_iter``, harmlessly.
    """
    with_k3 = not (np.ndim(k3) == 0 and k3 == 0)
    coeffs = (k1, k2, k3, p1, p2, 2.0 * p1, 2.0 * p2, 4.0 * k2, 6.0 * k3, with_k3, residual == "simulator")
    x, y = _series_start(xd, yd, k1, k2, p1, p2) if start is None else start
    for _ in range(max_iter):
        dx, dy = _newton_step(x, y, xd, yd, coeffs)
        x -= dx
        y -= dy
        np.abs(dx, out=dx)
        np.abs(dy, out=dy)
        if step == "sum":
            dx += dy
            if dx.max(initial=0.0) < tol:
                break
        elif max(dx.max(initial=0.0), dy.max(initial=0.0)) <= tol:
            break
    return x, y


def _series_start(xd: np.ndarray, yd: np.ndarray, k1, k2, p1, p2) -> tuple[np.ndarray, np.ndarray]:
    """Newton's start: the series inverse of the radial part minus the tangential shift at the
    distorted point."""
    P1, P2 = 2.0 * p1, 2.0 * p2
    x2, y2, xy = xd * xd, yd * yd, xd * yd
    r2 = x2 + y2
    s = radial_series(r2, k1, k2)
    x = xd * s
    x -= P1 * xy
    x -= p2 * r2
    x -= P2 * x2
    y = yd * s
    y -= p1 * r2
    y -= P1 * y2
    y -= P2 * xy
    return x, y


def _newton_step(x: np.ndarray, y: np.ndarray, xd: np.ndarray, yd: np.ndarray,
                 coeffs: tuple) -> tuple[np.ndarray, np.ndarray]:
    """One Newton step (dx, dy) of :func:`undistort` at (x, y): the residual is :func:`distort`'s
    minus the target, in its arithmetic, and the 2x2 Jacobian is solved in closed form."""
    k1, k2, k3, p1, p2, P1, P2, K2, K3, with_k3, as_distort = coeffs
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    if with_k3:
        rad = k3 * r2
        rad += k2
        rad *= r2
        g = K3 * r2                               # d rad / d(r2), times 2
        g += K2
        g *= r2
    else:
        rad = k2 * r2
        g = r2 * K2
    rad += k1
    rad *= r2
    rad += 1.0
    g += 2.0 * k1
    if as_distort:
        # distorted minus target, x and y, in distort()'s arithmetic (the simulator's)
        ex = x * rad
        t = P1 * x
        t *= y
        ex += t
        t = x2 + x2
        t += r2
        t *= p2
        ex += t
        ex -= xd
        ey = y * rad
        t = y2 + y2
        t += r2
        t *= p1
        ey += t
        t = P2 * x
        t *= y
        ey += t
        ey -= yd
    else:
        # the same residual in the models' order of operations (their fits depend on its last bits)
        ex = x * rad
        ex += P1 * xy
        ex += p2 * r2
        ex += P2 * x2
        ex -= xd
        ey = y * rad
        ey += p1 * r2
        ey += P1 * y2
        ey += P2 * xy
        ey -= yd
    b = g * xy                                    # Jacobian [[a, b], [b, d]]
    b += P1 * x
    b += P2 * y
    a = g * x2
    a += rad
    a += P1 * y
    a += (3.0 * P2) * x
    d = g * y2
    d += rad
    d += (3.0 * P1) * y
    d += P2 * x
    det = a * d
    det -= b * b
    dx = d * ex
    dx -= b * ey
    dx /= det
    dy = a * ey
    dy -= b * ex
    dy /= det
    return dx, dy


def radial_undistort(xd: np.ndarray, yd: np.ndarray, k1: float, k2: float,
                     out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`undistort` for a radial lens (``p1 = p2 = 0``, scalar coefficients): Newton on one
    unknown per point instead of two.

    Parameters
    ----------
    xd, yd : (N,) ndarray
        Distorted normalised points.
    k1, k2 : float
    out : (N, 2) ndarray, optional
        Written with ``x, y`` (and its columns returned).

    Returns
    -------
    x, y : (N,) ndarray

    The undistorted point is ``s (xd, yd)`` with ``s rad(s^2 rd2) = 1``,
    ``rd2 = xd^2 + yd^2``; Newton on ``s`` from :func:`undistort`'s series start
    (the same start) takes the same steps as the 2-D Newton there (a radial
    error is corrected radially) for about a fifth of the operations.  It
    stops after the first step with ``max |ds| * max rd`` below NEWTON_TOL:
    every point then moved less than that in each coordinate, as in
    :func:`undistort` (the bound, two reductions, is cheaper than the lengths).
    """
    mul = np.multiply
    rd2 = xd * xd
    rd2 += mul(yd, yd)
    s = radial_series(rd2, k1, k2)
    rd_max = float(np.sqrt(rd2.max(initial=0.0)))
    t, f, fp = np.empty_like(s), np.empty_like(s), np.empty_like(s)
    for _ in range(NEWTON_MAX):
        mul(s, s, out=t)
        t *= rd2                                      # r2 of the undistorted point
        if k2:
            mul(t, k2, out=f)
            f += k1
            f *= t
        else:                                         # k1 only (lens-k1): two operations fewer
            mul(t, k1, out=f)
        f += 1.0                                      # rad(r2)
        f *= s
        f -= 1.0                                      # s rad - 1
        if k2:
            mul(t, 5.0 * k2, out=fp)
            fp += 3.0 * k1
            fp *= t
        else:
            mul(t, 3.0 * k1, out=fp)
        fp += 1.0                                     # d(s rad) / ds
        f /= fp
        s -= f
        # NaN: on to NEWTON_MAX, harmlessly
        if max(f.max(initial=0.0), -f.min(initial=0.0)) * rd_max <= NEWTON_TOL:
            break
    if out is None:
        return mul(xd, s), mul(yd, s)
    return mul(xd, s, out=out[:, 0]), mul(yd, s, out=out[:, 1])



def fold_radius(k1: float, k2: float = 0.0, k3: float = 0.0) -> tuple[float, float]:
    """``(r, rd)``: the undistorted radius where the radial distortion ``rd = r (1 + k1 r^2 + k2 r^4 +
    k3 r^6)`` stops increasing (its first maximum, where ``1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 = 0``),
    and its distorted radius there; ``(inf, inf)`` when it increases for every ``r``.  For k1 < 0 alone:
    ``r = 1 / sqrt(-3 k1)``, ``rd = 2 r / 3``.  Past it the distortion folds back: two undistorted
    points share a pixel, and a pixel beyond ``rd`` has none."""
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0])
    real = [float(t.real) for t in roots if abs(t.imag) <= 1e-12 * max(1.0, abs(t)) and t.real > 0]
    if not real:
        return math.inf, math.inf
    t = min(real)
    return math.sqrt(t), math.sqrt(t) * (1.0 + t * (k1 + t * (k2 + t * k3)))



# --------------------------------------------------------------------------- where the inverse is verified

#: the domain check verifies the undistortion up to this normalised distorted radius (10^4 half
#: diagonals of the view: nothing farther is a pixel of it) ...
VERIFY_MAX = 1e4
#: ... on radii in this ratio (the last one at the limit, the first at VERIFY_FIRST) ...
VERIFY_RATIO = 1.03
VERIFY_FIRST = 1e-3
#: ... along this many directions (the fold of a lens with tangential terms is not a circle; a
#: radial lens is the same along every direction, and two are checked)
VERIFY_DIRECTIONS = 16
#: an undistorted point is verified when the distortion takes it back to the pixel within this
#: (normalised units, times max(1, radius); Newton stops after a step of NEWTON_TOL, leaving ~1e-12)
VERIFY_RESIDUAL = 1e-8
#: a failure where the distortion's Jacobian determinant has fallen below this (1 at the centre)
#: is its fold (Newton converges ever more slowly as the determinant goes to zero); elsewhere it
#: is the undistortion's (Newton's start leads it to the fold's far side, or it does not converge)
FOLD_DET = 0.25


@dataclass(frozen=True)
class Distortion:
    """What the domain check needs of a model that undistorts a pixel before a projective map.

    Attributes
    ----------
    centre : (float, float)
        The distortion centre, pixels.
    scale : (float, float)
        The normalised distorted point is ``(uv - centre) * scale``.
    coefs : (k1, k2, k3, p1, p2)
        Brown-Conrady coefficients of the normalised points (:func:`undistort`).
    line : (float, float, float) or None
        The map's projective denominator in undistorted normalised coordinates, scaled to 1 at the
        calibrated area's centre: ``line . (x, y, 1)`` is the depth of the calibrated centre over the
        depth of what the pixel sees (:data:`~eyetohand.models.base.HORIZON_TOL`).
    radial_path : bool
        The model may undistort with :func:`radial_undistort` (when its lens is radial).
    where : str
        What ``centre`` is, for the message.
    """

    centre: tuple[float, float]
    scale: tuple[float, float]
    coefs: tuple[float, float, float, float, float]
    line: tuple[float, float, float] | None
    radial_path: bool = False
    where: str = "its distortion centre"



def undistortion_paths(dist: Distortion) -> list:
    """The undistortion functions ``(xd, yd) -> (x, y)`` the model's mapping may use: Newton on the
    five terms (:func:`undistort`), and the radial one (:func:`radial_undistort`) when the model
    takes it for a radial lens."""
    k1, k2, k3, p1, p2 = dist.coefs
    paths = [lambda a, b: undistort(a, b, k1, k2, k3, p1, p2)]
    if dist.radial_path and k3 == 0.0 and p1 == 0.0 and p2 == 0.0:
        paths.append(lambda a, b: radial_undistort(a, b, k1, k2))
    return paths


def verify_undistortion(dist: Distortion, xd: np.ndarray, yd: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(good, x, y, det)`` of the normalised distorted points ``xd, yd`` (N,): ``good`` where every
    undistortion the model may use (:func:`undistortion_paths`) gives a finite point that the
    distortion takes back to the pixel (:data:`VERIFY_RESIDUAL`) and that lies inside the fold
    (undistorted radius below the radial fold's, :func:`fold_radius`, Jacobian determinant
    positive): the one undistorted point in front of the fold.  ``x, y`` are the first path's
    result, ``det`` the smallest determinant over the paths where good (1 elsewhere)."""
    k1, k2, k3, p1, p2 = dist.coefs
    r_fold = fold_radius(k1, k2, k3)[0]
    tol = VERIFY_RESIDUAL * np.maximum(1.0, np.hypot(xd, yd))
    good = np.ones(xd.size, dtype=bool)
    dets = np.ones(xd.size)
    first = None
    with np.errstate(all="ignore"):
        for undo in undistortion_paths(dist):
            x, y = undo(xd.copy(), yd.copy())
            bx, by, det = distort_det(x, y, k1, k2, k3, p1, p2)
            r2 = x * x + y * y
            ok = (np.isfinite(x) & np.isfinite(y) & (np.hypot(bx - xd, by - yd) <= tol)
                  & (r2 < r_fold * r_fold) & (det > 0))
            good &= ok
            dets = np.minimum(dets, np.where(ok, det, 1.0))
            if first is None:
                first = (x, y)
    return good, first[0], first[1], dets


def domain_limits(dist: Distortion) -> tuple[float, str, float]:
    """``(R, kind, r)``: a normalised distorted radius below which the model's undistortion is
    verified to give the one undistorted point inside the fold, what bounds it (``"fold"``: the
    distortion folds back there, :func:`fold_radius`; ``"verified"``: the undistortion does not
    converge beyond it, or :data:`VERIFY_MAX`), and the largest undistorted radius inside.

    The disc of radius ``R`` is the domain check's fast path: a pixel inside it is accepted by a
    radius test alone; one outside is verified on its own (:meth:`DistortionDomain.domain_check`).

    Radii from :data:`VERIFY_FIRST` in the ratio :data:`VERIFY_RATIO` up to the radial fold (or
    :data:`VERIFY_MAX`), along :data:`VERIFY_DIRECTIONS` directions, are verified
    (:func:`verify_undistortion`) in one vectorised call.  Along each direction ``R`` is the last
    radius before the first that fails (the radial fold itself when none does); the smallest over
    the directions is taken, and called the fold when the determinant has fallen below
    :data:`FOLD_DET` there.  Measured: on the strong wide-angle cell of
    ``tests/models/test_lens_models.py`` the fitted pinhole's Newton, from its series start, lands on the
    fold's far side from 4 % beyond the image corner on (a wrong position, mapped without a word
    before this check), well inside the radial fold.  For a radial lens (no p1, p2) this is the
    analytic fold whenever the undistortion converges up to it."""
    k1, k2, k3, p1, p2 = dist.coefs
    r_fold, rd_fold = fold_radius(k1, k2, k3)
    if not any(dist.coefs):
        return math.inf, "fold", math.inf
    top = min(rd_fold * (1.0 - 1e-9), VERIFY_MAX)
    n_r = max(2, int(math.ceil(math.log(top / VERIFY_FIRST) / math.log(VERIFY_RATIO))) + 1) if top > VERIFY_FIRST else 1
    radii = np.append(VERIFY_FIRST * VERIFY_RATIO ** np.arange(n_r - 1), top) if n_r > 1 else np.array([top])
    n_dir = VERIFY_DIRECTIONS if (p1 or p2) else 2
    th = 2.0 * np.pi * (np.arange(n_dir) + 0.123) / n_dir
    xd = (radii[:, None] * np.cos(th)).ravel()
    yd = (radii[:, None] * np.sin(th)).ravel()
    good, x, y, dets = verify_undistortion(dist, xd, yd)
    ok = good.reshape(len(radii), -1)
    r_und = np.where(good, np.hypot(x, y), 0.0).reshape(len(radii), -1)
    dets = dets.reshape(len(radii), -1)
    R, kind, r_in = top, ("fold" if math.isfinite(rd_fold) and top < VERIFY_MAX else "verified"), 0.0
    for j in range(ok.shape[1]):
        bad = np.flatnonzero(~ok[:, j])
        last = len(radii) - 1 if bad.size == 0 else bad[0] - 1
        r_in = max(r_in, float(r_und[max(last, 0), j]))
        if bad.size and (last < 0 or radii[last] < R):
            R = float(radii[last]) if last >= 0 else 0.0
            kind = "fold" if last < 0 or dets[last, j] < FOLD_DET else "verified"
    if R == top and kind == "fold":
        R = rd_fold
    return R, kind, r_in * 1.01


def domain_why(model: Model, dist: Distortion, R: float, kind: str) -> str:
    """The phrase of a pixel that has no verified undistorted point in front of the fold: past
    the fold (``kind`` ``"fold"``, at the normalised distorted radius ``R``: exact for a radial
    lens, about so with tangential terms), or where the undistortion does not converge."""
    px = R / dist.scale[0]
    k1, k2, k3, p1, p2 = dist.coefs
    about = "" if dist.scale[0] == dist.scale[1] and not (p1 or p2) else "about "
    if kind == "fold":
        return (f"beyond the radius where the {model.kind} model's lens distortion folds back ({about}{px:.6g} px "
                f"from {dist.where} ({dist.centre[0]:.1f}, {dist.centre[1]:.1f})): past it the distortion is "
                "not one-to-one, so no position there is meaningful")
    return (f"where the {model.kind} model's undistortion does not converge (beyond {about}{px:.6g} px from "
            f"{dist.where} ({dist.centre[0]:.1f}, {dist.centre[1]:.1f}), the radius up to which it is verified "
            "to converge)")


class DistortionDomain:
    """The domain of a model that undistorts a pixel and then maps it projectively (the lens,
    multi-height and pinhole kinds): the pixels whose undistorted point in front of the fold is
    verified (:func:`verify_undistortion`: inside the radius of :func:`domain_limits` by a radius
    test, beyond it pixel by pixel), on the near side of the map's horizon
    (:data:`~eyetohand.models.base.HORIZON_TOL`).  A class mixes it in before :class:`Model` and
    says what its distortion is (:meth:`distortion`)."""

    def distortion(self) -> Distortion:
        raise NotImplementedError

    def undistorted_of(self, xy: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The undistorted normalised points ``(x, y)`` (in the frame of :meth:`distortion`) the map
        sends to the robot points ``xy`` (N, 2) at heights ``z``, and their depth relative to the
        calibrated centre's (positive in front of the camera): the projective part of the inverse."""
        raise NotImplementedError

    def _inverse(self, xy: np.ndarray, z: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, str]:
        """In closed form: :meth:`undistorted_of`, then the distortion (:func:`distort`); NaN for a
        point behind the camera, or whose pixel's undistortion would not give it back (beyond the
        distortion's fold: :func:`verify_undistortion`)."""
        dist, R, kind, _ = self.domain_limits()
        x, y, depth = self.undistorted_of(xy, z)
        xd, yd = distort(x, y, *dist.coefs)
        good, bx, by, _ = verify_undistortion(dist, xd, yd)
        back = good & (np.hypot(bx - x, by - y) <= VERIFY_RESIDUAL * np.maximum(1.0, np.hypot(x, y)))
        behind = ~(depth > HORIZON_TOL)
        (cx, cy), (sx, sy) = dist.centre, dist.scale
        uv = np.column_stack([cx + xd / sx, cy + yd / sy])
        bad = behind | ~back
        uv[bad] = np.nan
        if bad.any() and behind[np.argmax(bad)]:
            return uv, f"it is behind the camera of the {self.kind} map (beyond its horizon)"
        return uv, "its pixel would be " + domain_why(self, dist, R, kind)

    def domain_limits(self) -> tuple[Distortion, float, str, float]:
        """(the distortion, and :func:`domain_limits` of it), once per parameter vector."""
        def make():
            d = self.distortion()
            return (d, *domain_limits(d))
        return self.cached("domain", make)

    def _far(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | tuple[int, str]:
        """The pixels beyond the fast path's radius, verified one by one: ``(indices, x, y)`` of
        their undistorted points, or ``(i, why)`` for the first that has none."""
        dist, R, kind, _ = self.domain_limits()
        (cx, cy), (sx, sy) = dist.centre, dist.scale
        idx: list[np.ndarray] = []
        xs: list[np.ndarray] = []
        ys: list[np.ndarray] = []
        if math.isfinite(R):
            lim = R * R
            with np.errstate(over="ignore", invalid="ignore"):
                for s in range(0, len(uv), DOMAIN_BLOCK):
                    blk = complex_rows(uv[s:s + DOMAIN_BLOCK])
                    xd, yd = (blk.real - cx) * sx, (blk.imag - cy) * sy
                    far = np.flatnonzero(~(xd * xd + yd * yd < lim))
                    if not far.size:
                        continue
                    good, x, y, _ = verify_undistortion(dist, xd[far], yd[far])
                    if not good.all():
                        j = int(np.argmin(good))
                        return s + int(far[j]), self._why_far(dist, R, kind, xd[far[j]], yd[far[j]])
                    idx.append(s + far)
                    xs.append(x)
                    ys.append(y)
        cat = (lambda a: np.concatenate(a)) if idx else (lambda a: np.zeros(0))
        return cat(idx), cat(xs), cat(ys)

    def _why_far(self, dist: Distortion, R: float, kind: str, xd: float, yd: float) -> str:
        k1, k2, k3, p1, p2 = dist.coefs
        rd_fold = fold_radius(k1, k2, k3)[1]
        if not (p1 or p2) and math.isfinite(rd_fold) and math.hypot(xd, yd) >= rd_fold * (1.0 - 1e-9):
            return domain_why(self, dist, rd_fold, "fold")        # no preimage in front of the fold at all
        return domain_why(self, dist, R, kind)

    def domain_check(self, uv: np.ndarray, z: np.ndarray) -> tuple[int, str] | None:
        """The first pixel with no verified undistorted point in front of the fold (a radius test
        inside :func:`domain_limits`'s radius, each pixel's own verification beyond it), then the
        first beyond the horizon: a linear test on the pixels when there is no distortion; none at
        all when no point inside the fast radius is beyond it (one test per model) but for the
        verified far pixels; else on the undistorted pixels."""
        dist, R, kind, r_in = self.domain_limits()
        far = self._far(uv)
        if isinstance(far[0], int):
            return far
        if dist.line is None:
            return None
        l0, l1, l2 = dist.line
        (cx, cy), (sx, sy) = dist.centre, dist.scale
        if not any(dist.coefs):
            i = first_at_or_below(uv, (l0 * sx, l1 * sy, l2 - l0 * sx * cx - l1 * sy * cy))
        elif l2 - r_in * math.hypot(l0, l1) > HORIZON_TOL:
            fi, fx, fy = far
            bad = ~(l0 * fx + l1 * fy + l2 > HORIZON_TOL)
            i = int(fi[np.argmax(bad)]) if bad.any() else None
        else:
            i = None
            for s in range(0, len(uv), DOMAIN_BLOCK):
                blk = complex_rows(uv[s:s + DOMAIN_BLOCK])
                with np.errstate(all="ignore"):
                    x, y = undistort((blk.real - cx) * sx, (blk.imag - cy) * sy, *dist.coefs)
                    w = l0 * x + l1 * y + l2
                bad = ~(w > HORIZON_TOL)
                if bad.any():
                    i = s + int(np.argmax(bad))
                    break
        return None if i is None else (i, horizon_why(self.kind))

