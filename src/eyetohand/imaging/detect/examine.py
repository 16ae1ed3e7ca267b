"""Is the candidate the whole circle: its shape, the strip around it and the sub-pixel fit's
residuals (the package docstring, steps 4 and 5).

:func:`examine` runs the tests in order, each a function named by what it decides; the first
that refuses the candidate gives the detection's status and message.  The tests look at the
circle's own edge and at the strip around it where there is strip: a circle near the strip's end
or a long edge has conveyor within its window, which says nothing about the circle.  The circle
may be seen at an angle: every test is about an ellipse (a circle is one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .candidates import Candidate
from .geometry import (angle_on, distance, ellipse_matrix, ellipse_params, ellipse_shape, robust_ellipse,
                       rotated_rect_ellipse, shape_measures)
from .image_io import noise_sigma
from .record import CUT, HIDDEN, NO_CIRCLE, OK, Detection, Limits, fail
from .subpixel import DiscFit, fit_disc

#: a round, whole circle has at least these shape measures (whole discs of radius 7-14 px under
#: blur 1.2-2 px and noise 5-9 grey levels scored >= 0.85 / 0.95 / 0.96 in 60 rendered images);
#: the sector test of the fit is the finer check for a partly hidden edge
SHAPE_LIMITS = {"elliptic_circularity": 0.80, "convexity": 0.92}

#: an edge with a three-fold deformation over this fraction of the radius, and over this many
#: times its noise, is no ellipse (whole ellipses of axis ratio 0.6-1, radius 7-30 px: at most
#: 0.010 of the radius; a quarter or a half of the circle hidden by a straight edge or a disc:
#: 0.04 or more in 95 of 100)
THREEFOLD, THREEFOLD_Z = 0.025, 5.0

#: the circle's contour is divided into this many arcs for :func:`_arc_coverage`
ARC_BINS = 48


def _arc_tolerance(r_eq: float) -> float:
    """How far (px) a whole circle's thresholded outline may lie from the fitted ellipse."""
    return max(1.0, 0.06 * r_eq)


def _arc_coverage(points: np.ndarray, u: float, v: float, M: np.ndarray) -> tuple[float, float]:
    """How much of the fitted ellipse ``(u, v, M)`` the outline ``points`` (boundary pixel
    centres of the thresholded spot, half a pixel inside its threshold line) follows: the
    fraction of up to :data:`ARC_BINS` arcs (equal angles on the unit circle the ellipse is an
    affine image of, at least 3 px each where they are shortest) in which an outline point lies within
    :func:`_arc_tolerance` of the ellipse, and the worst arc's distance (px; inf for an arc
    with no outline point)."""
    R, e1, e2 = ellipse_params(M)
    r_eq, ratio, _ = ellipse_shape(R, e1, e2)
    if not len(points):
        return 0.0, math.inf
    ex, ey = points[:, 0] - u, points[:, 1] - v
    dev = np.abs(distance(ex, ey, M) + 0.5)
    # the shortest arcs, at the ends of the major axis, are the minor semi-axis times their angle
    n = int(np.clip(round(2 * math.pi * r_eq * math.sqrt(ratio) / 3), 12, ARC_BINS))    # arcs of >= 3 px
    arc = ((angle_on(ex, ey, M) + np.pi) / (2 * np.pi) * n).astype(int) % n
    best = np.full(n, np.inf)
    np.minimum.at(best, arc, dev)
    return float(np.mean(best <= _arc_tolerance(r_eq))), float(best.max())


class _Refused(Exception):
    """One of :func:`examine`'s tests decided that the candidate is not the whole circle."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.detection = fail(status, message)


@dataclass
class _Window:
    """The window of the full-resolution image around a candidate (cut to the image)."""

    roi: np.ndarray          # the image's pixels in the window
    x0: int                  # the window's first column and row in the image
    y0: int
    at_border: tuple[bool, bool, bool, bool]   # the window's left, top, right, bottom edge is the image's
    xx: np.ndarray           # column and row of every window pixel (window coordinates)
    yy: np.ndarray
    inside: np.ndarray       # inside the strip's filled outline
    clear: np.ndarray        # the same, clear of the strip's blurred edge
    where: str               # "spot at (u, v)", for the messages


def examine(work: np.ndarray, c: Candidate, limits: Limits, outline: np.ndarray | None = None,
            inner: np.ndarray | None = None) -> Detection:
    """Shape tests and the sub-pixel fit of one candidate (full-resolution ``work`` image).

    ``outline`` (full resolution): inside the strip's filled outline; ``inner``: the same kept
    clear of the strip's blurred edge.  The tests look at the circle's own edge and at the
    strip around it where there is strip: a circle near the strip's end or a long edge has
    conveyor within its window, which says nothing about the circle.  The circle may be seen
    at an angle: every test is about an ellipse (a circle is one).
    """
    win = _window(work, c, outline, inner)
    try:
        strip_level, disc_level, dist = _levels(win, c)
        _dark_at_its_centre(win, strip_level, disc_level, dist, limits.min_contrast)
        sm = _outline_measures(win, _dark_region(win, c, strip_level, disc_level), limits)
        u1, v1, M1 = _whole_elliptic_outline(win, sm, strip_level - disc_level)
        fit = _edge_fit(win, u1, v1, M1, strip_level, disc_level)
        return _fit_tests(win, fit, sm, u1, v1, M1, limits)
    except _Refused as refused:
        return refused.detection


def _window(work: np.ndarray, c: Candidate, outline: np.ndarray | None, inner: np.ndarray | None) -> _Window:
    """The window around the candidate: one and a half radii or three quarters of its extent,
    and 12 px more, each way."""
    h, w = work.shape
    extent = max(c.box[2] - c.box[0], c.box[3] - c.box[1])
    half = int(math.ceil(max(1.5 * c.radius, 0.75 * extent) + 12))
    x0, x1 = int(round(c.u)) - half, int(round(c.u)) + half + 1
    y0, y1 = int(round(c.v)) - half, int(round(c.v)) + half + 1
    # a window that leaves the image is cut to it: what lies beyond says nothing about the
    # circle, and a circle whose own dark region reaches the border is found so below
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, w), min(y1, h)
    roi = work[y0:y1, x0:x1]
    hh, ww = roi.shape
    yy, xx = np.mgrid[0:hh, 0:ww]
    inside = np.ones((hh, ww), bool) if outline is None else outline[y0:y1, x0:x1] > 0
    clear = np.ones((hh, ww), bool) if inner is None else inner[y0:y1, x0:x1] > 0
    return _Window(roi=roi, x0=x0, y0=y0, at_border=(x0 == 0, y0 == 0, x1 == w, y1 == h), xx=xx, yy=yy,
                   inside=inside, clear=clear, where=f"spot at ({c.u:.0f}, {c.v:.0f})")


def _levels(win: _Window, c: Candidate) -> tuple[float, float, np.ndarray]:
    """The strip's level, from a ring outside the spot's ellipse (where it shows the strip), the
    circle's, from its darkest core, and every window pixel's distance to the spot's ellipse."""
    roi, xx, yy = win.roi, win.xx, win.yy
    cu, cv_ = c.u - win.x0, c.v - win.y0
    Mc = c.matrix()
    dist = distance(xx - cu, yy - cv_, Mc)
    ring = (dist >= 4) & (dist <= 4 + max(3.0, 0.4 * c.radius))
    strip_level = float(np.median(roi[ring & win.clear] if (ring & win.clear).sum() >= 8 else roi[ring]))
    rho = np.sqrt(np.maximum(Mc[0, 0] * (xx - cu) ** 2 + 2 * Mc[0, 1] * (xx - cu) * (yy - cv_)
                             + Mc[1, 1] * (yy - cv_) ** 2, 0.0))
    core = rho <= max(0.4, 1.5 * math.sqrt(np.linalg.eigvalsh(Mc)[1]))
    disc_level = float(np.median(roi[core]))
    return strip_level, disc_level, dist


def _dark_at_its_centre(win: _Window, strip_level: float, disc_level: float, dist: np.ndarray,
                        min_contrast: float) -> None:
    """Refuses a spot whose centre is less than ``min_contrast`` darker than the strip: partly
    hidden if it is dark enough elsewhere (the visible crescent of a circle whose other part lies
    under something strip-bright), else no circle."""
    contrast = strip_level - disc_level
    if contrast >= min_contrast:
        return
    dark_part = float(np.percentile(win.roi[dist <= 0], 10))
    if strip_level - dark_part >= min_contrast:
        raise _Refused(HIDDEN, f"{win.where}: dark ({strip_level - dark_part:.0f} grey levels) but not at its "
                               f"centre (contrast {contrast:.0f} there): part of a circle")
    raise _Refused(NO_CIRCLE, f"{win.where}: contrast {contrast:.0f} < {min_contrast:g}")


def _dark_region(win: _Window, c: Candidate, strip_level: float, disc_level: float) -> np.ndarray:
    """The spot's dark region (uint8 mask of the window), thresholded half-way between the
    circle's and the strip's level; refuses one with no dark core at the spot's centre, one
    reaching the image border (cut by it) and one running on to the window's edge (a blob
    beside the circle)."""
    roi = win.roi
    hh, ww = roi.shape
    cu, cv_ = c.u - win.x0, c.v - win.y0
    # smoothing first keeps sensor noise out of the contour (it would lower the circularity);
    # replicated, not mirrored, at the image border: a mirrored circle close to it would merge
    # with the circle there
    smooth = cv2.GaussianBlur(roi, (0, 0), 1.5, borderType=cv2.BORDER_REPLICATE)
    # the conveyor beyond the strip's edge is dark too: only the strip's outline can hold the circle
    mask = ((smooth < (strip_level + disc_level) / 2) & win.inside).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    ic, jc = int(round(cv_)), int(round(cu))
    k = lab[ic, jc] if 0 <= ic < hh and 0 <= jc < ww else 0
    if k == 0:
        raise _Refused(HIDDEN, f"{win.where}: no dark core at the spot centre")
    # a one-pixel opening drops the spurs of pixels that sit right at the threshold
    comp = cv2.morphologyEx((lab == k).astype(np.uint8), cv2.MORPH_OPEN,
                            cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)))
    x, y, bw, bh_, _ = st[k]
    left, top, right, bottom = win.at_border
    if (x == 0 and left) or (y == 0 and top) or (x + bw >= ww and right) or (y + bh_ >= hh and bottom):
        raise _Refused(CUT, f"{win.where}: its dark region reaches the image border")
    if x == 0 or y == 0 or x + bw >= ww or y + bh_ >= hh:
        raise _Refused(HIDDEN, f"{win.where}: the dark region runs on beyond the circle (a blob beside it?)")
    return comp


def _outline_measures(win: _Window, comp: np.ndarray, limits: Limits) -> dict:
    """The dark region's shape measures (:func:`~.geometry.shape_measures`); refuses a region too
    small to measure or of a radius outside the limits (no circle)."""
    sm = shape_measures(comp)
    if sm is None:
        raise _Refused(NO_CIRCLE, f"{win.where}: too small")
    radius = sm["radius"]
    if radius < 0.8 * limits.min_radius or radius > 1.2 * limits.max_radius:
        raise _Refused(NO_CIRCLE, f"{win.where}: radius {radius:.1f} px outside "
                                  f"{limits.min_radius:g}-{limits.max_radius:g}")
    return sm


def _whole_elliptic_outline(win: _Window, sm: dict, contrast: float) -> tuple[float, float, np.ndarray]:
    """The outline's own ellipse ``(u, v, M)`` (window coordinates), fitted robustly; refuses
    (partly hidden) an outline that is not round enough (:data:`SHAPE_LIMITS`), not an ellipse
    all round (:func:`_arc_coverage`) or whose surrounding ring is darker on one side, naming
    every test it fails."""
    shape_bad = []
    for key, low in SHAPE_LIMITS.items():
        if sm[key] < low:
            shape_bad.append(f"{key.replace('_', ' ')} {sm[key]:.2f} < {low:g}")
    # the outline's own ellipse, fitted robustly: an occluder's part of the outline is left out
    # of it and lies off it (the outline runs through boundary pixel centres: half a pixel in)
    box = robust_ellipse(sm["points"], _arc_tolerance(sm["radius"]))
    if box is None:
        raise _Refused(HIDDEN, f"{win.where}: its outline is no ellipse (no fit)")
    u1, v1, M1 = rotated_rect_ellipse(box, grow=0.5)
    seen0, worst0 = _arc_coverage(sm["points"], u1, v1, M1)
    if seen0 < 1.0:
        shape_bad.append(f"its outline follows an ellipse on {100 * seen0:.0f} % of it (worst arc "
                         f"{worst0:.1f} px off)")
    darker = _ring_darker_side(win, u1, v1, M1, sm["radius"])
    if darker is not None and darker > 0.15 * contrast:
        shape_bad.append(f"the ring around it is darker on one side ({darker:.0f} grey levels)")
    if shape_bad:
        raise _Refused(HIDDEN, f"{win.where}: " + "; ".join(shape_bad))
    return u1, v1, M1


def _ring_darker_side(win: _Window, u1: float, v1: float, M1: np.ndarray, radius: float) -> float | None:
    """How much darker (grey levels) than a plane through them the darkest of sixteen sectors of
    the ring just outside the ellipse ``(u1, v1, M1)`` is, where the ring shows the strip (inside
    its outline, clear of its edge); None with fewer than six such sectors (no test)."""
    roi, xx, yy = win.roi, win.xx, win.yy
    ex1, ey1 = xx - u1, yy - v1
    d1 = distance(ex1, ey1, M1)
    ring_all = (d1 >= 3) & (d1 <= 3 + max(3.0, 0.3 * radius))
    ring = ring_all & win.clear
    # (beyond the image border a sector has no pixels at all and is not used either)
    sect_all = ((angle_on(ex1[ring_all], ey1[ring_all], M1) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    sect = ((angle_on(ex1[ring], ey1[ring], M1) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    sums = np.bincount(sect, weights=roi[ring], minlength=16)
    cnt = np.bincount(sect, minlength=16)
    use = cnt >= np.maximum(3, 0.25 * np.bincount(sect_all, minlength=16))
    if use.sum() < 6:
        return None
    means = sums[use] / cnt[use]
    # the light may vary across the ring: compare with a plane through the sector means
    a = ((np.arange(16) + 0.5) / 16 * 2 * np.pi - np.pi)[use]
    A = np.column_stack([np.ones(a.size), np.cos(a), np.sin(a)])
    coef, *_ = np.linalg.lstsq(A, means, rcond=None)
    dev = means - A @ coef
    return float(-dev.min())


def _edge_fit(win: _Window, u1: float, v1: float, M1: np.ndarray, strip_level: float,
              disc_level: float) -> DiscFit:
    """The sub-pixel fit in the band around the edge, started from the outline's ellipse; under
    strong blur the band is widened and the fit made again."""
    width = 7.0
    fit = fit_disc(win.roi, u1, v1, M1, strip_level, disc_level, width, win.clear)
    if fit.p[5] > 2.2:  # strong blur: widen the band and fit again
        fit = fit_disc(win.roi, fit.p[0], fit.p[1], ellipse_matrix(*fit.p[2:5]), strip_level, disc_level,
                       3.2 * fit.p[5] + 1, win.clear, s0=fit.p[5])
    return fit


def _fit_tests(win: _Window, fit: DiscFit, sm: dict, u1: float, v1: float, M1: np.ndarray,
               limits: Limits) -> Detection:
    """The detection of a candidate whose fit passes every test of its edge, in order: the
    model fits near the outline's ellipse, the contour follows the fitted ellipse all round, the
    residuals are near the noise and even on every side, the edge has no three-fold
    deformation, and the ellipse is not too flat."""
    u, v, R, e1, e2, s, a0, _, _, kk = fit.p
    fitted_contrast = float(a0 * kk)
    r_fit, ratio, angle = _model_fits(win, fit, sm["radius"], u1, v1, M1)
    # is the circle's whole contour seen: the thresholded spot's outline on the fitted ellipse
    # in every arc (whole circles: worst arc 0.62 px off in 150 renders near the strip's end)
    seen, worst = _arc_coverage(sm["points"], u, v, ellipse_matrix(R, e1, e2))
    if seen < 1.0:
        raise _Refused(HIDDEN, f"{win.where}: its edge follows the fitted ellipse on {100 * seen:.0f} % of the "
                               f"contour (worst arc {worst:.1f} px off)")
    sigma = noise_sigma(win.roi)
    z3 = _residuals_like_noise(win, fit, sigma, fitted_contrast, r_fit, limits.max_residual)
    # a whole ellipse, but too flat to be taken for the circle (the tests above first: a flat
    # remainder of a hidden circle is partly hidden)
    if ratio < limits.min_axis_ratio:
        raise _Refused(NO_CIRCLE, f"{win.where}: an ellipse of axis ratio {ratio:.3f} < {limits.min_axis_ratio:g} "
                                  f"(a circle seen more than {math.degrees(math.acos(limits.min_axis_ratio)):.0f} "
                                  "degrees off its axis, or no circle)")
    return Detection(u=float(u + win.x0), v=float(v + win.y0), radius=float(r_fit), contrast=fitted_contrast,
                     circularity=float(sm["circularity"]), axis_ratio=float(ratio), angle=float(angle), status=OK,
                     message=(f"fit of {fit.n} px: rms residual {fit.rms:.2f} (noise {sigma:.2f}), blur {s:.2f} px, "
                              f"axis ratio {ratio:.3f} at {angle:.0f} deg, "
                              f"contour seen all round (worst arc {worst:.2f} px off), "
                              f"worst edge sector {fit.dmax:.1f} grey levels ({fit.zmax:.1f} sigma), "
                              f"three-fold deformation {fit.threefold:.3f} px ({z3:.1f} sigma); "
                              f"circularity {sm['circularity']:.3f}, convexity {sm['convexity']:.3f}"))


def _model_fits(win: _Window, fit: DiscFit, radius: float, u1: float, v1: float, M1: np.ndarray
                ) -> tuple[float, float, float]:
    """The fitted ellipse's equal-area radius, axis ratio and angle; refuses (partly hidden) a
    fit that failed, or whose centre or shape moved far from the outline's ellipse."""
    u, v, R, e1, e2 = fit.p[:5]
    ok_fit = np.isfinite(fit.p).all() and R > 0 and math.hypot(e1, e2) < 1
    r_fit, ratio, angle = ellipse_shape(R, e1, e2) if ok_fit else (math.nan, math.nan, math.nan)
    ratio0 = ellipse_shape(*ellipse_params(M1))[1]
    if not (ok_fit and math.hypot(u - u1, v - v1) < 0.5 * radius + 1 and 0.5 * radius < r_fit < 1.5 * radius
            and ratio >= 0.8 * ratio0):
        raise _Refused(HIDDEN, f"{win.where}: the disc model does not fit (centre or shape moved too far)")
    return r_fit, ratio, angle


def _residuals_like_noise(win: _Window, fit: DiscFit, sigma: float, fitted_contrast: float, r_fit: float,
                          max_residual: float) -> float:
    """Refuses (partly hidden) a fit whose residuals say the edge is disturbed: an rms above
    ``max_residual`` noise sigmas (in quadrature with 3 % of the contrast), a systematic residual
    in one sector of the edge, a three-fold deformation (:data:`THREEFOLD`).  Returns the
    three-fold deformation in units of its noise."""
    limit = math.hypot(max_residual * sigma, 0.03 * fitted_contrast)
    if fit.rms > limit:
        raise _Refused(HIDDEN, f"{win.where}: edge not elliptic (fit residual {fit.rms:.1f} > {limit:.1f} grey levels)")
    if fit.zmax > 5.0 and fit.dmax > 0.05 * fitted_contrast:
        raise _Refused(HIDDEN, f"{win.where}: the edge departs from the ellipse on one side (mean residual "
                               f"{fit.dmax:.1f} grey levels in a sector, {fit.zmax:.1f} times its noise)")
    z3 = fit.threefold_z / max(sigma, 1e-6)
    if z3 > THREEFOLD_Z and fit.threefold > THREEFOLD * r_fit:
        raise _Refused(HIDDEN, f"{win.where}: the edge is no ellipse: a three-fold deformation of "
                               f"{fit.threefold:.2f} px ({z3:.0f} times its noise), as an occluder over part of it "
                               "leaves")
    return z3
