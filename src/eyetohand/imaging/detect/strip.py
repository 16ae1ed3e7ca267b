"""The strip: where on the image a circle may be (the package docstring, step 2).

The conveyor's log grey level is fitted by a quadratic surface in ``u, v`` and trimmed of the
bright minority (:func:`_strip_threshold`); pixels brighter than ``strip_ratio`` times it, opened
and grown back inside the thresholded pixels, in components larger than a dozen smallest
circles, are strip.  Its outline is filled, with the gaps along the image border closed first, so
that a circle inside the strip or in a notch of it at the border lies inside the outline.  No
strip that stands out: the whole view is the strip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: steps of one pixel by which the opened strip mask grows back into the thresholded one
RECONSTRUCT_STEPS = 8
#: the strip is found in the candidate image itself (a factor 1 coarser): the strip's margin
#: beside a circle may be only 10 px, which a coarser image would lose
STRIP_STEP = 1


@dataclass
class StripMasks:
    """The strip found in the candidate image (shrunk by ``f``), and its outline.

    Attributes
    ----------
    strip : (hs, ws) uint8 array
        Strip pixels (all of them when ``whole_view``).
    whole_view : bool
        No strip stands out: the surface the circle sits on fills the view.
    fraction : float
        Fraction of the image taken for the strip (0 when none stands out).
    holes : (hs, ws) uint8 array
        The filled outline, clear of the strip's blurred edge: where a candidate may be.
    outline : (h, w) uint8 array
        The filled outline at full resolution: the circle and the strip around it lie inside.
    inner : (h, w) uint8 array
        The same kept clear of the strip's blurred edge: where the pixels around a circle show
        the strip (the ring test and the fit use only these).
    f, g : int
        The candidate image's shrink factor, and the strip image's beyond it (:data:`STRIP_STEP`).
    """

    strip: np.ndarray
    whole_view: bool
    fraction: float
    holes: np.ndarray
    outline: np.ndarray
    inner: np.ndarray
    f: int
    g: int

    def deepest_bite(self) -> tuple[float, float, float]:
        """How deep (full-resolution px) something dark bites into the strip's outline, and where
        (:func:`_deepest_bite`), on the strip opened again: the reconstruction's thin spurs of
        conveyor texture along the strip's edge make notches between them that are no bite."""
        return _deepest_bite(cv2.morphologyEx(self.strip, cv2.MORPH_OPEN,
                                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))), self.f)


def find_strip(small8: np.ndarray, polarity: str, strip_ratio: float, min_radius: float, max_radius: float,
               f: int, full_shape: tuple[int, int]) -> StripMasks:
    """The strip of the candidate image ``small8`` (the image shrunk by ``f``, inverted for
    ``polarity="bright"``) and its filled outline; ``full_shape``: the image's ``(h, w)``."""
    g = STRIP_STEP
    strip = _large_parts(_reconstructed(_strip_pixels(small8, polarity, strip_ratio)),
                         12 * math.pi * (min_radius / (f * g)) ** 2)
    # No strip stands out from its surroundings: the circle may sit on a surface that fills the
    # view (a close-up of the strip, a plain target sheet). Search the whole image then; any
    # outcome but a whole, single circle is "no target".
    whole_view = not strip.any()
    fraction = 0.0 if whole_view else float(strip.mean())
    if whole_view:
        strip = np.ones_like(strip)
    holes, outline, inner = _filled_outline(strip, 2 * int(math.ceil(1.2 * max_radius / (f * g))) + 3, f, g,
                                            small8.shape, full_shape)
    return StripMasks(strip=strip, whole_view=whole_view, fraction=fraction, holes=holes, outline=outline,
                      inner=inner, f=f, g=g)


def _strip_pixels(small8: np.ndarray, polarity: str, strip_ratio: float) -> np.ndarray:
    """Pixels of the candidate image beyond the strip threshold (uint8 mask)."""
    if polarity == "dark":
        return (small8 > _strip_threshold(small8, strip_ratio)).astype(np.uint8)
    # a dark strip: found in the image as taken, where the light multiplies the levels
    orig8 = 255 - small8
    return (orig8 < _strip_threshold(orig8, 1.0 / strip_ratio, darker=True)).astype(np.uint8)


def _reconstructed(raw: np.ndarray) -> np.ndarray:
    """``raw`` opened by 3 x 3, then grown back :data:`RECONSTRUCT_STEPS` px inside ``raw``.

    A small opening drops texture specks; it also drops a margin of strip one pixel wide (half
    a radius beside a circle of 7 px, in this image at half size), which a few steps of
    reconstruction inside the thresholded pixels give back.
    """
    strip = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    grow = np.ones((3, 3), np.uint8)
    for _ in range(RECONSTRUCT_STEPS):
        strip = cv2.dilate(strip, grow) & raw
    return strip


def _large_parts(strip: np.ndarray, min_area: float) -> np.ndarray:
    """The 8-connected components of ``strip`` of at least ``min_area`` pixels (uint8 mask)."""
    ns, slab, sstats, _ = cv2.connectedComponentsWithStats(strip, connectivity=8)
    good_strip = np.zeros(ns, bool)
    good_strip[1:] = sstats[1:, cv2.CC_STAT_AREA] >= min_area
    return good_strip[slab].astype(np.uint8)


def _close_gaps(row: np.ndarray, gap: int) -> np.ndarray:
    """``row`` (a border row of the strip mask) with every gap of at most ``gap`` pixels between
    strip pixels filled."""
    out = row.copy()
    on = np.flatnonzero(row)
    for a, b in zip(on[:-1], on[1:]):
        if 1 < b - a <= gap:
            out[a:b] = 1
    return out


def _filled_outline(strip: np.ndarray, gap: int, f: int, g: int, cand_shape: tuple[int, int],
                    full_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(holes, outline, inner)`` of :class:`StripMasks`: where a circle may be.

    Inside the strip's outline with its holes filled, and for a circle cut by the image border,
    in a notch of the strip at the border (the border closes every gap of up to ``gap`` pixels,
    two circle diameters, between strip pixels on it).  ``cand_shape``: the candidate image's
    ``(hs, ws)``, ``full_shape`` the image's ``(h, w)``.
    """
    (hs, ws), (h, w) = cand_shape, full_shape
    frame = np.pad(strip, 1)
    frame[0, 1:-1], frame[-1, 1:-1] = _close_gaps(strip[0], gap), _close_gaps(strip[-1], gap)
    frame[1:-1, 0], frame[1:-1, -1] = _close_gaps(strip[:, 0], gap), _close_gaps(strip[:, -1], gap)
    outlines, _ = cv2.findContours(cv2.dilate(frame, np.ones((3, 3), np.uint8)), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    holes = np.zeros_like(frame)
    cv2.drawContours(holes, outlines, -1, 1, thickness=cv2.FILLED)
    # undo the dilation and keep clear of the strip's blurred edge (about 4 px)
    e = 1 + max(1, int(round(4.0 / (f * g))))
    # the outline itself (the dilation undone), at full resolution: the circle and the strip
    # around it lie inside, the conveyor beyond the strip's edges does not
    outline = _upsample(cv2.erode(holes, np.ones((3, 3), np.uint8))[1:-1, 1:-1], f * g, h, w)
    holes = cv2.erode(holes, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * e + 1, 2 * e + 1)))[1:-1, 1:-1]
    # the outline kept clear of the strip's blurred edge, at full resolution: where the pixels
    # around the circle show the strip (the ring test and the fit use only these)
    inner = _upsample(holes, f * g, h, w)
    return _upsample(holes, g, hs, ws), outline, inner


def _strip_threshold(img: np.ndarray, ratio: float, darker: bool = False) -> np.ndarray:
    """Grey level beyond which a pixel of ``img`` is strip: ``ratio`` times the conveyor's level.

    ``darker``: the strip is darker than the conveyor (bright-circle targets); the
    trimming then drops the dark minority instead.

    Light falls off smoothly (a gradient, vignetting), so the conveyor's log
    level is close to a quadratic surface in ``u, v``.  It is fitted to a
    coarse grid of pixels, trimmed: pixels more than 2.5 robust sigmas above
    the fit (the strip, a bright minority) are dropped and the fit repeated,
    up to four times.
    """
    hq, wq = img.shape
    step = max(1, min(hq, wq) // 60)
    sub = img[step // 2::step, step // 2::step].astype(np.float32)
    lg = np.log(sub + 4.0).ravel()
    yy, xx = np.mgrid[0:sub.shape[0], 0:sub.shape[1]]
    x = (xx.ravel() - sub.shape[1] / 2) / sub.shape[1]
    y = (yy.ravel() - sub.shape[0] / 2) / sub.shape[0]
    A = np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])
    # start from the darker half of the residuals of a fit to all pixels (for ``darker``: the
    # brighter half): a large strip in a corner pulls that first surface up towards it, and a
    # trim of 2.5 sigmas from there can keep much of the strip
    coef = np.linalg.solve(A.T @ A + 1e-9 * np.eye(6), A.T @ lg)
    res = lg - A @ coef
    keep = (res > np.median(res)) if darker else (res < np.median(res))
    med = 0.0
    for _ in range(6):
        Ak = A[keep]
        coef = np.linalg.solve(Ak.T @ Ak + 1e-9 * np.eye(6), Ak.T @ lg[keep])
        res = lg - A @ coef
        med = float(np.median(res[keep]))
        mad = 1.4826 * float(np.median(np.abs(res[keep] - med)))
        new = (res > med - max(2.5 * mad, 0.05)) if darker else (res < med + max(2.5 * mad, 0.05))
        if new.sum() < 12 or (new == keep).all():
            break
        keep = new
    surf = (A @ coef).reshape(sub.shape) + med
    thr = np.exp(surf + math.log(ratio)).astype(np.float32) - np.float32(4.0)
    return cv2.resize(thr, (wq, hq), interpolation=cv2.INTER_LINEAR)


def _deepest_bite(strip: np.ndarray, f: int) -> tuple[float, float, float]:
    """Deepest concavity of the strip outline (full-resolution px) and where it is.

    The strip is a rectangle, convex; something dark lying across its edge
    (over the circle, say) bites into its outline.  The image border does
    not count: the outline is taken with the border rows padded as strip.
    """
    contours, _ = cv2.findContours(strip.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    best = (0.0, math.nan, math.nan)
    h, w = strip.shape
    for c in contours:
        if len(c) < 8:
            continue
        hull = cv2.convexHull(c, returnPoints=False)
        if len(hull) < 3:
            continue
        try:
            defects = cv2.convexityDefects(c, np.sort(hull, axis=0))
        except cv2.error:
            continue
        if defects is None:
            continue
        for s_, e_, far, depth in defects.reshape(-1, 4):
            p0, p1, pf = c[s_, 0], c[e_, 0], c[far, 0]
            # a concavity whose mouth runs along the image border is the border's doing
            on_border = [(p[0] <= 1 or p[1] <= 1 or p[0] >= w - 2 or p[1] >= h - 2) for p in (p0, p1)]
            if all(on_border):
                continue
            d = depth / 256.0 * f
            if d > best[0]:
                best = (float(d), float(f * pf[0] + (f - 1) / 2), float(f * pf[1] + (f - 1) / 2))
    return best


def _upsample(mask: np.ndarray, g: int, hs: int, ws: int) -> np.ndarray:
    """``mask`` of the strip image (1/g) at the size ``(hs, ws)`` of the candidate image."""
    if g > 1:
        mask = cv2.resize(mask, (mask.shape[1] * g, mask.shape[0] * g), interpolation=cv2.INTER_NEAREST)
    if mask.shape != (hs, ws):
        mask = cv2.copyMakeBorder(mask, 0, hs - mask.shape[0], 0, ws - mask.shape[1], cv2.BORDER_REPLICATE)
    return mask

