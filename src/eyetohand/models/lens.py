"""Lens model: homography plus radial (k1, k2) and tangential (p1, p2) distortion.

Pixels are first normalised about a distortion centre ``c`` with a scale
``f`` (``pd = (uv - c) / f``; by default the centre of the pixels' bounding
box and half its diagonal, or given as options ``centre=(cu, cv)``,
``scale=f``).  The distortion is Brown-Conrady, as in OpenCV, acting on the
*undistorted* normalised point ``p = (x, y)``, ``r2 = x^2 + y^2``::

    xd = x (1 + k1 r2 + k2 r2^2) + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y (1 + k1 r2 + k2 r2^2) + p1 (r2 + 2 y^2) + 2 p2 x y

Mapping a pixel inverts it (Newton's method, vectorised, a few steps from
``p = pd - D(pd)``), then applies the homography ``Hn`` (``Hn[2,2] = 1``) from
``p`` to Hartley-normalised robot coordinates.  With the distortion centre at
the principal point and square pixels, this represents a pinhole camera with
OpenCV's (k1, k2, p1, p2) looking at a plane exactly; a centre that is off
only changes how well the four coefficients absorb it.

Parameters: ``h11 .. h32`` (8) then ``k1, k2, p1, p2``.  The linear start is
the normalised DLT with zero distortion; the fit pipeline
(:func:`eyetohand.fitting.pipeline.fit_model`, ``needs_refinement``) then refines all of them in robot units (``scipy.optimize.least_squares``), so the fitted model
is the least-squares estimate.  It needs at least 8 pairs: 12 unknowns and
some redundancy to tell distortion from noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..data.pairs import PointPairs, image_norm
from .affine import apply_norm, denorm_matrix, norm_state, projective_fill
from .base import (
    DOMAIN_BLOCK,
    HORIZON_TOL,
    Model,
    check_state,
    complex_rows,
    first_at_or_below,
    horizon_why,
    planar_state,
)
from .forms import JSON, LENS_APPLY, LUT, OPENCV, UNDISTORT, UNDISTORT5, OpenCVForm, floats, named, rows
from .homography import NAMES as H_NAMES, solve_dlt

DIST_NAMES = ["k1", "k2", "p1", "p2"]
#: Newton steps of the undistortion (it stops after the first step below NEWTON_TOL)
NEWTON_MAX = 12
NEWTON_TOL = 1e-6
#: points per chunk of the single-vector forward (about 30 temporaries stay in cache)
LENS_CHUNK = 1 << 14


def distortion_state(uv: np.ndarray, centre: Any = None, scale: Any = None) -> list[float]:
    """``[f, cu, cv]`` with ``pd = (uv - c) / f``: bounding-box centre and half diagonal by default."""
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    try:
        c = (lo + hi) / 2 if centre is None else np.asarray(centre, dtype=float).reshape(2)
        f = float(np.hypot(*(hi - lo)) / 2) if scale is None else float(scale)
    except (TypeError, ValueError):
        raise InputError(f"`centre` must be two numbers (u, v) and `scale` a number; got {centre!r}, {scale!r}") from None
    if not np.isfinite(c).all():
        raise InputError(f"the distortion `centre` must be finite; got {centre!r}")
    if not np.isfinite(f) or f <= 0:
        raise InputError(f"the distortion `scale` must be a positive number of pixels; got {scale!r}")
    return [f, float(c[0]), float(c[1])]


def distort(x: np.ndarray, y: np.ndarray, k1, k2, p1, p2) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady distortion of normalised points (any broadcastable shapes)."""
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + k2 * r2)
    xy2 = 2 * x * y
    return x * rad + p1 * xy2 + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + p2 * xy2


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


def undistort(xd: np.ndarray, yd: np.ndarray, k1, k2, p1, p2) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by Newton's method (vectorised over points and parameter vectors):
    :func:`undistort5` without the third radial term."""
    return undistort5(xd, yd, k1, k2, 0.0, p1, p2)


def undistort5(xd: np.ndarray, yd: np.ndarray, k1, k2, k3, p1, p2) -> tuple[np.ndarray, np.ndarray]:
    """Invert the Brown-Conrady distortion (OpenCV's ``k1, k2, p1, p2, k3``: ``rad = 1 + k1 r2 +
    k2 r2^2 + k3 r2^3``) by Newton's method, vectorised over points and parameter vectors.

    The start is the series inverse of the radial part in k1 and k2 (Drap & Lefevre 2016,
    to r^8) minus the tangential shift at the distorted point, so that two or
    three Newton steps reach machine precision even for a wide-angle lens.
    Newton converges quadratically, so it stops after the first step below
    1e-6 (normalised units): what is left is about the square of that step,
    1e-12 or less (below 1e-9 px for any focal length under 1000 px).  With ``k3``
    the scalar 0 its terms are left out of the arithmetic (in-place, as on the hot path).
    """
    with_k3 = not (np.ndim(k3) == 0 and k3 == 0)
    P1, P2 = 2.0 * p1, 2.0 * p2
    K2, K3 = 4.0 * k2, 6.0 * k3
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
    for _ in range(NEWTON_MAX):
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
        ex = x * rad                                  # distorted minus target, x and y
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
        x -= dx
        y -= dy
        # NaN (a parameter vector whose lens folds over) keeps iterating to NEWTON_MAX, harmlessly
        if max(np.abs(dx, out=dx).max(initial=0.0), np.abs(dy, out=dy).max(initial=0.0)) <= NEWTON_TOL:
            break
    return x, y


def homography_xy(Hn, x, y, xy_norm):
    """Robot x, y from undistorted normalised pixels through normalised ``Hn`` entries."""
    h11, h12, h13, h21, h22, h23, h31, h32 = Hn
    sr, cx, cy = xy_norm
    w = h31 * x + h32 * y + 1.0
    w = 1.0 / (sr * w)
    return (h11 * x + h12 * y + h13) * w + cx, (h21 * x + h22 * y + h23) * w + cy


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


def full_distortion(dist: list) -> list:
    """``dist`` padded with zeros to the four coefficients (k1, k2, p1, p2) of :func:`undistort`."""
    return list(dist) + [0.0] * (4 - len(dist))


def split_params(params: np.ndarray, n_first: int) -> tuple[list, list]:
    """Entries as scalars (one vector) or ``batch + (1,)`` arrays."""
    if params.ndim == 1:
        vals = [float(v) for v in params]
    else:
        vals = [params[..., k, None] for k in range(params.shape[-1])]
    return vals[:n_first], vals[n_first:]


# --------------------------------------------------------------------------- where the map is meaningful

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
        Brown-Conrady coefficients of the normalised points (:func:`undistort5`).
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


def distort5(x: np.ndarray, y: np.ndarray, k1, k2, k3, p1, p2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brown-Conrady distortion with OpenCV's five terms of normalised points (the forward of
    :func:`undistort5`), and the determinant of its Jacobian there."""
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    g = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))             # 2 d rad / d(r2)
    P1, P2 = 2.0 * p1, 2.0 * p2
    xd = x * rad + P1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * rad + p1 * (r2 + 2.0 * y2) + P2 * xy
    a = g * x2 + rad + P1 * y + 3.0 * P2 * x
    b = g * xy + P1 * x + P2 * y
    d = g * y2 + rad + 3.0 * P1 * y + P2 * x
    return xd, yd, a * d - b * b


def undistortion_paths(dist: Distortion) -> list:
    """The undistortion functions ``(xd, yd) -> (x, y)`` the model's mapping may use: Newton on the
    five terms (:func:`undistort5`), and the radial one (:func:`radial_undistort`) when the model
    takes it for a radial lens."""
    k1, k2, k3, p1, p2 = dist.coefs
    paths = [lambda a, b: undistort5(a, b, k1, k2, k3, p1, p2)]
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
            bx, by, det = distort5(x, y, k1, k2, k3, p1, p2)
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
    ``tests/test_lens_models.py`` the fitted pinhole's Newton, from its series start, lands on the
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
                    x, y = undistort5((blk.real - cx) * sx, (blk.imag - cy) * sy, *dist.coefs)
                    w = l0 * x + l1 * y + l2
                bad = ~(w > HORIZON_TOL)
                if bad.any():
                    i = s + int(np.argmax(bad))
                    break
        return None if i is None else (i, horizon_why(self.kind))


class LensModel(DistortionDomain, Model):
    """Homography with radial (k1, k2) and tangential (p1, p2) distortion (12 parameters)."""

    kind = "lens"

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked: the normalisations ``distortion_norm`` and ``xy_norm``."""
        check_state(cls.kind, state, {"distortion_norm": 3, "xy_norm": 3}, None)
        return super().from_state(params, state)
    #: the linear fit sets the distortion to zero: the fit pipeline refines all parameters
    needs_refinement = True
    fit_is_least_squares = True
    summary = "homography plus lens distortion k1, k2, p1, p2 (12 parameters, refined in robot units)"
    param_names = H_NAMES + DIST_NAMES
    #: distortion coefficients estimated (the first n of k1, k2, p1, p2; the rest are zero)
    n_dist = 4
    export_formats = (OPENCV, JSON, LUT)
    #: the flat form's family and formula: undistort about the distortion centre, then the homography
    form_name = "lens"
    formula = ("f, cu, cv = distortion_norm; xd = (u - cu)/f; yd = (v - cv)/f; " + UNDISTORT + "; "
               "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
               "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently [x, y] = plane_homography "
               "applied to (xp, yp))")

    @classmethod
    def min_pairs(cls) -> int:
        return 8

    @classmethod
    def pairs_reason(cls) -> str:
        what = "four distortion coefficients" if cls.n_dist == 4 else "one radial coefficient"
        return (f"{len(cls.param_names)} parameters: a homography and {what}, with redundancy to tell "
                "distortion from noise")

    @classmethod
    def _fit(cls, pairs: PointPairs, centre: Any = None, scale: Any = None, **options: Any) -> "LensModel":
        """The linear start: the normalised DLT with zero distortion (the fit pipeline,
        :func:`eyetohand.fitting.pipeline.fit_model`, refines it by least squares in robot units)."""
        if options:
            raise TypeError(f"model {cls.kind!r} takes the options centre, scale; got {', '.join(options)}")
        ds = distortion_state(pairs.uv, centre, scale)
        xyn_s = norm_state(pairs.xyz[:, :2])
        pd = (pairs.uv - ds[1:]) / ds[0]
        Hn, cond = solve_dlt(pd, apply_norm(xyn_s, pairs.xyz), cls.kind)
        state = planar_state(pairs)
        state.update({"distortion_norm": ds, "xy_norm": xyn_s, "condition_number": cond,
                      "solve": "normalised DLT with zero distortion, then least squares in robot units"})
        return cls(np.concatenate([Hn.ravel()[:8], np.zeros(cls.n_dist)]), state)

    def opencv_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(camera matrix K (3, 3), distortion (k1, k2, p1, p2) or with k3, plane homography (3, 3)):
        ``cv2.undistortPoints`` with K and the distortion gives the undistorted normalised point, the
        homography maps it to robot x, y.  K is the pixel normalisation (distortion centre and
        scale), not a calibrated focal length."""
        f, cu, cv = (float(v) for v in self.state["distortion_norm"])
        H, dist = split_params(self.params, 8)
        K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
        Hn = np.append(H, 1.0).reshape(3, 3)
        return K, np.array(full_distortion(dist)), denorm_matrix(self.state["xy_norm"]) @ Hn

    def opencv_form(self, z: float) -> OpenCVForm:
        K, dist, H = self.opencv_parts()
        return OpenCVForm({"camera_matrix": K, "distortion_coefficients": dist[None, :], "plane_homography": H},
                          LENS_APPLY + "; z is the node z. camera_matrix is the pixel normalisation of the "
                          "model (distortion centre, scale), not a calibrated focal length")

    def flat_form(self) -> dict[str, Any]:
        """The named parameters (absent coefficients as 0), the normalisations, the OpenCV parts
        and the formula with the undistortion written out."""
        K, dist, H = self.opencv_parts()
        params = named(self.names, self.params)
        for name in DIST_NAMES:
            params.setdefault(name, 0.0)
        return {"form": self.form_name, "params": params,
                "distortion_norm": floats(self.state["distortion_norm"]), "xy_norm": floats(self.state["xy_norm"]),
                "camera_matrix": rows(K), "distortion_coefficients": floats(dist), "plane_homography": rows(H),
                "formula": self.formula}

    def distortion(self) -> Distortion:
        """The pixels normalised by ``distortion_norm``, k1, k2, p1, p2, and the homography's
        denominator ``h31 x + h32 y + 1`` (1 at the distortion centre)."""
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(self.params, 8)
        k1, k2, p1, p2 = full_distortion(dist)
        return Distortion((cu, cv), (1.0 / f, 1.0 / f), (k1, k2, 0.0, p1, p2), (H[6], H[7], 1.0), radial_path=True)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        # one vector and more than one chunk of points: numpy chunks (Newton on one unknown per
        # point when the lens is radial) and OpenCV for the homography; up to one chunk (the fits)
        # the plain numpy code, so fitted values do not depend on the path
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(params, 8)
        dist = full_distortion(dist)
        z0 = float(self.state.get("z0", 0.0))
        out = np.empty(params.shape[:-1] + (n, 3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if params.ndim == 1 and n > LENS_CHUNK:
                # numpy chunks; the homography by cv2.perspectiveTransform (projective_fill) of
                # the undistorted points, written interleaved for it
                G = denorm_matrix(self.state["xy_norm"]) @ np.append(H, 1.0).reshape(3, 3)
                radial = dist[2] == 0.0 and dist[3] == 0.0
                p = np.empty((LENS_CHUNK, 2))
                for s in range(0, n, LENS_CHUNK):
                    e = min(s + LENS_CHUNK, n)
                    xd = (uv[s:e, 0] - cu) / f
                    yd = (uv[s:e, 1] - cv) / f
                    if radial:
                        radial_undistort(xd, yd, *dist[:2], out=p[:e - s])
                    else:
                        p[:e - s, 0], p[:e - s, 1] = undistort(xd, yd, *dist)
                    projective_fill(G, p[:e - s], out[s:e], z0,
                                    lambda x, y: homography_xy(H, x, y, self.state["xy_norm"]))
            elif params.ndim == 1:
                for s in range(0, n, LENS_CHUNK):
                    e = min(s + LENS_CHUNK, n)
                    xd = (uv[s:e, 0] - cu) / f
                    yd = (uv[s:e, 1] - cv) / f
                    x, y = undistort(xd, yd, *dist)
                    out[s:e, 0], out[s:e, 1] = homography_xy(H, x, y, self.state["xy_norm"])
                    out[s:e, 2] = z0                          # while the chunk is in cache
            else:
                xd, yd = (uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f
                if self.n_dist == 1:      # radial: Newton on one unknown (k2 = p1 = p2 = 0, scalars)
                    x, y = radial_undistort(xd, yd, dist[0], 0.0)
                else:
                    x, y = undistort(xd, yd, *dist)
                out[..., 0], out[..., 1] = homography_xy(H, x, y, self.state["xy_norm"])
                out[..., 2] = z0
        return out


class RadialLensModel(LensModel):
    """Homography with one radial distortion coefficient k1 (9 parameters).

    The lens model with ``k2 = p1 = p2 = 0``: most industrial lenses are well
    described by k1 alone over the area a robot works in, and three fewer
    parameters mean less variance, which matters with few pairs.
    """

    kind = "lens-k1"
    summary = "homography plus radial distortion k1 (9 parameters, refined in robot units)"
    param_names = H_NAMES + DIST_NAMES[:1]
    n_dist = 1

    @classmethod
    def min_pairs(cls) -> int:
        return 6


class FreeCentreLensModel(LensModel):
    """Homography with k1, k2, k3, p1, p2 about a free distortion centre (15 parameters).

    :class:`LensModel` with OpenCV's third radial term and the distortion
    centre fitted jointly: ``pd = (uv - c0) / f - (du, dv)``, where ``c0`` is
    the image centre when the image size is known (``PointPairs.image_size``)
    and else the pixels' bounding-box centre, ``f`` half the image's (or the
    bounding box's) diagonal, and ``(du, dv)`` the centre's offset in those
    units (two parameters, zero at the start).  A strong wide-angle lens needs
    all three additions together (``docs/models.md``).
    """

    kind = "lens-free"
    summary = ("homography plus lens distortion k1, k2, k3, p1, p2 about a free distortion centre "
               "(15 parameters, refined in robot units)")
    param_names = H_NAMES + ["k1", "k2", "p1", "p2", "k3", "du", "dv"]
    n_dist = 7
    form_name = "lens-free"
    formula = ("f, cu, cv = distortion_norm; xd = (u - cu)/f - du; yd = (v - cv)/f - dv; "
               + UNDISTORT5 + "; xp = xp + du; yp = yp + dv; "
               "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
               "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently: cv2.undistortPoints with camera_matrix "
               "and distortion_coefficients, then plane_homography)")

    def opencv_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`LensModel.opencv_parts`, with OpenCV's five terms (k1, k2, p1, p2, k3): the model
        distorts about its fitted centre ``c + f (du, dv)``, which is K's, and its homography acts on
        the undistorted point shifted back by ``(du, dv)``."""
        f, cu, cv = (float(v) for v in self.state["distortion_norm"])
        H, (k1, k2, p1, p2, k3, du, dv) = split_params(self.params, 8)
        K = np.array([[f, 0.0, cu + f * du], [0.0, f, cv + f * dv], [0.0, 0.0, 1.0]])
        shift = np.array([[1.0, 0.0, du], [0.0, 1.0, dv], [0.0, 0.0, 1.0]])
        Hn = np.append(H, 1.0).reshape(3, 3)
        return K, np.array([k1, k2, p1, p2, k3]), denorm_matrix(self.state["xy_norm"]) @ Hn @ shift

    @classmethod
    def min_pairs(cls) -> int:
        # 15 parameters: on fewer than 12 pairs the centre trades against p1, p2 (docs/models.md)
        return 12

    @classmethod
    def pairs_reason(cls) -> str:
        return ("15 parameters: a homography, five distortion terms and the distortion centre, with "
                "redundancy to tell the centre from the tangential terms")

    @classmethod
    def from_state(cls, params: Any, state: dict[str, Any]) -> "Model":
        """The stored model, its state checked (``image_size`` if known)."""
        check_state(cls.kind, state, {}, {"image_size": 2})
        return super().from_state(params, state)

    @classmethod
    def _fit(cls, pairs: PointPairs, centre: Any = None, scale: Any = None, **options: Any) -> "LensModel":
        size = getattr(pairs, "image_size", None)
        if centre is None and scale is None and size is not None:
            scale, *centre = image_norm(size)
        model = super()._fit(pairs, centre, scale, **options)
        if size is not None:
            model.state["image_size"] = [int(size[0]), int(size[1])]
        return model

    def param_scale(self, pairs: PointPairs) -> np.ndarray:
        """:meth:`Model.param_scale`, except that the centre's offset, which moves nothing while
        the distortion is zero (the linear start), gets the scale 0.01 (about 1 % of the half
        diagonal, 10 px on a 1920 x 1080 image) there."""
        ps = super().param_scale(pairs)
        dead = ~np.isfinite(ps[-2:]) | (ps[-2:] > 1e100)
        ps[-2:] = np.where(dead, 0.01, ps[-2:])
        return ps

    def distortion(self) -> Distortion:
        """About the free centre ``c + f (du, dv)``: k1, k2, k3, p1, p2, and the homography's
        denominator of the undistorted point about the start's centre, ``(x + du, y + dv)``."""
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(self.params, 8)
        k1, k2, p1, p2, k3, du, dv = dist
        return Distortion((cu + f * du, cv + f * dv), (1.0 / f, 1.0 / f), (k1, k2, k3, p1, p2),
                          (H[6], H[7], 1.0 + H[6] * du + H[7] * dv))

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        params = np.asarray(params, dtype=float)
        uv = np.asarray(uv, dtype=float)
        n = uv.shape[0]
        f, cu, cv = self.state["distortion_norm"]
        H, dist = split_params(params, 8)
        k1, k2, p1, p2, k3, du, dv = dist
        z0 = float(self.state.get("z0", 0.0))
        out = np.empty(params.shape[:-1] + (n, 3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for s in range(0, n, LENS_CHUNK):
                e = min(s + LENS_CHUNK, n)
                xd = (uv[s:e, 0] - cu) / f - du
                yd = (uv[s:e, 1] - cv) / f - dv
                x, y = undistort5(xd, yd, k1, k2, k3, p1, p2)
                # the homography acts on the undistorted point about the start's centre
                out[..., s:e, 0], out[..., s:e, 1] = homography_xy(H, x + du, y + dv, self.state["xy_norm"])
                out[..., s:e, 2] = z0
        return out
