"""Candidates: dark spots on the strip smaller than the largest circle (the package docstring,
step 3), and the test of a spot at the image border for a circle cut by it.

A morphological black-hat (a square larger than the largest circle) turns every dark spot
smaller than the square into a bright one, whatever the lighting around it; its pixels above a
threshold, inside the strip's filled outline and opened by 3 x 3, are labelled, and a spot counts
if its size, its peak contrast and the ring around it (mostly strip) fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from .geometry import distance, ellipse_params, ellipse_shape, rotated_rect_ellipse
from .record import Limits
from .strip import StripMasks


@dataclass
class Candidate:
    """A dark spot on the strip, in full-resolution pixels."""

    u: float            # full-resolution centroid
    v: float
    radius: float       # equivalent radius of the black-hat spot, full resolution
    on_strip: float     # fraction of the ring around it that is strip
    border: bool        # touches the image border
    box: tuple[int, int, int, int]   # full-resolution bounding box x0, y0, x1, y1
    shape: np.ndarray = field(default_factory=lambda: np.eye(2))
    # (2, 2), determinant 1: the spot is about centre + radius * shape @ unit circle (its moments)

    def matrix(self) -> np.ndarray:
        """``M`` of the spot's ellipse ``q^T M q <= 1`` (full resolution)."""
        Li = np.linalg.inv(self.shape)
        return Li.T @ Li / self.radius ** 2


def find_candidates(small8: np.ndarray, sigma_small: float, masks: StripMasks, limits: Limits) -> list[Candidate]:
    """The candidate spots of the candidate image ``small8`` (noise sigma ``sigma_small``) on
    the strip ``masks``."""
    f = masks.f
    bh = _black_hat(small8, limits.max_radius, f)
    dark = bh > _spot_threshold(bh, masks.strip, limits.min_contrast, sigma_small)
    # an opening cuts the one-pixel bridges that the strip's blurred edge can make
    spots = cv2.morphologyEx((dark & (masks.holes > 0)).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    spots = _split_at_border(spots, bh)
    return _spots(spots, bh, masks.strip, f, masks.g, limits.min_radius, limits.max_radius, limits.min_contrast)


def _black_hat(small8: np.ndarray, max_radius: float, f: int) -> np.ndarray:
    """Closing minus image, with a square larger than the largest circle (candidate image px)."""
    smooth = cv2.GaussianBlur(small8, (0, 0), 0.8)
    ksz = 2 * int(math.ceil(1.2 * max_radius / f)) + 3
    # mirrored borders: with OpenCV's default (the outside ignored) a bright spot near a border
    # survives the closing as a plateau and shows up as a dark "spot" around it
    return cv2.morphologyEx(smooth, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (ksz, ksz)),
                            borderType=cv2.BORDER_REFLECT_101)


def _spot_threshold(bh: np.ndarray, strip: np.ndarray, min_contrast: float, sigma_small: float) -> float:
    """The black-hat level above which a pixel belongs to a spot.

    The closing lifts noise and lighting ripples on the strip itself; the threshold sits well
    above what the black-hat gives on the strip (a Gaussian of 0.8 px leaves ~0.3 of the noise).
    """
    on_strip = bh[strip > 0]
    if on_strip.size > 40000:
        on_strip = on_strip[:: on_strip.size // 40000]
    med = float(np.median(on_strip)) if on_strip.size else 0.0
    return max(0.5 * min_contrast, 2.5 * sigma_small, med + 0.5 * min_contrast)


def _split_at_border(mask: np.ndarray, bh: np.ndarray) -> np.ndarray:
    """``mask`` with every spot that touches the image border cut down to its pixels of at
    least half its peak black-hat.

    At the border the black-hat also lifts what is not a dark spot: the conveyor in a corner
    closed into the strip's outline, the steep light fall-off of vignetting in a corner.  A
    whole circle near the border can merge with such a region into one spot that is no
    circle; a circle is far darker than those, and half its own peak separates it.
    """
    n, lab = cv2.connectedComponents(mask, connectivity=8)
    if n < 2:
        return mask
    edge = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
    edge = edge[edge > 0]
    if not edge.size:
        return mask
    low = np.zeros(n, np.float32)
    low[edge] = 0.5 * np.asarray(ndimage.maximum(bh, lab, index=edge), np.float32)
    out = (mask > 0) & (bh >= low[lab])
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))


def _spots(mask: np.ndarray, bh: np.ndarray, strip: np.ndarray, f: int, g: int, min_radius: float,
           max_radius: float, min_contrast: float) -> list[Candidate]:
    """Candidate spots of ``mask`` (candidate image) of a plausible size and contrast whose
    surrounding ring lies on the ``strip`` (strip image)."""
    hs, ws = mask.shape
    hq, wq = strip.shape
    n_lab, labels, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    amin = 0.15 * math.pi * (min_radius / f) ** 2
    amax = 3.0 * math.pi * (1.3 * max_radius / f) ** 2
    areas = stats[1:, cv2.CC_STAT_AREA]
    idx = np.nonzero((areas >= amin) & (areas <= amax))[0] + 1
    if not idx.size:
        return []
    x0, y0 = stats[idx, cv2.CC_STAT_LEFT], stats[idx, cv2.CC_STAT_TOP]
    bw, bhh = stats[idx, cv2.CC_STAT_WIDTH], stats[idx, cv2.CC_STAT_HEIGHT]
    touch = (x0 == 0) | (y0 == 0) | (x0 + bw >= ws) | (y0 + bhh >= hs)
    keep = touch | (areas[idx - 1] >= 0.5 * math.pi * (min_radius / f) ** 2)
    strong = np.bincount(labels[bh >= min_contrast], minlength=n_lab) > 0
    keep &= strong[idx]
    idx, x0, y0, bw, bhh, touch = idx[keep], x0[keep], y0[keep], bw[keep], bhh[keep], touch[keep]
    if not idx.size:
        return []
    req = np.sqrt(stats[idx, cv2.CC_STAT_AREA] / math.pi)                     # candidate-image px
    # each spot's shape from its second moments (a circle seen at an angle is an ellipse)
    shapes = np.empty((idx.size, 2, 2))
    for j, lab in enumerate(idx):
        m = cv2.moments((labels[y0[j]:y0[j] + bhh[j], x0[j]:x0[j] + bw[j]] == lab).astype(np.uint8), True)
        lam, vec = np.linalg.eigh(np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"])
        lam = np.maximum(lam, 1e-3 * lam.max() + 1e-12)
        shapes[j] = vec @ np.diag(np.sqrt(lam)) @ vec.T / (lam[0] * lam[1]) ** 0.25
    rad_ring = (req + np.maximum(2.0, 0.3 * req))[:, None]
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)[None, :]
    # ring points around the spot (its ellipse grown), in the strip image's pixels
    cu_, su_ = np.cos(ang), np.sin(ang)
    ru = (cents[idx, 0][:, None] + rad_ring * (shapes[:, 0, 0, None] * cu_ + shapes[:, 0, 1, None] * su_)
          + 0.5) / g - 0.5
    rv = (cents[idx, 1][:, None] + rad_ring * (shapes[:, 1, 0, None] * cu_ + shapes[:, 1, 1, None] * su_)
          + 0.5) / g - 0.5
    inside = (ru > -0.5) & (rv > -0.5) & (ru < wq - 0.5) & (rv < hq - 0.5)
    ri = np.clip(np.rint(rv), 0, hq - 1).astype(int)
    ci = np.clip(np.rint(ru), 0, wq - 1).astype(int)
    on = (strip[ri, ci] > 0) & inside
    frac = on.sum(1) / np.maximum(inside.sum(1), 1)
    out = []
    for j, lab in enumerate(idx):
        if frac[j] < 0.5:
            continue
        box = (f * int(x0[j]), f * int(y0[j]), f * int(x0[j] + bw[j]), f * int(y0[j] + bhh[j]))
        out.append(Candidate(u=f * cents[lab, 0] + (f - 1) / 2, v=f * cents[lab, 1] + (f - 1) / 2,
                              radius=f * float(req[j]), on_strip=float(frac[j]), border=bool(touch[j]),
                              box=box, shape=shapes[j]))
    return out



def cut_by_border(work: np.ndarray, c: Candidate, limits: Limits) -> str:
    """A message if the border-touching spot ``c`` is a circle cut by the border, else "".

    The spot's edge away from the border must lie on a circle (algebraic
    least-squares fit) of an allowed radius that reaches beyond the image, or on
    an ellipse (``cv2.fitEllipseDirect``) of an allowed radius and axis ratio
    that does and whose part in the image is the dark region (intersection over
    union >= 0.85).
    """
    edge = _border_spot_edge(work, c, limits.min_contrast)
    if edge is None:
        return ""
    pts, spot, window = edge
    return (_cut_circle(pts, work.shape, limits)
            or _cut_ellipse(pts, spot, window, work.shape, limits))


def _border_spot_edge(work: np.ndarray, c: Candidate, min_contrast: float
                      ) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]] | None:
    """The edge of the border spot ``c`` away from the border: its outline points (image px),
    the dark region's mask in the window and the window ``(x0, y0, x1, y1)``; None when the
    window shows no dark region of ``min_contrast`` or too little of its edge."""
    h, w = work.shape
    pad = 8
    x0, y0 = max(c.box[0] - pad, 0), max(c.box[1] - pad, 0)
    x1, y1 = min(c.box[2] + pad, w), min(c.box[3] + pad, h)
    roi = work[y0:y1, x0:x1]
    if roi.size < 16:
        return None
    smooth = cv2.GaussianBlur(roi, (0, 0), 1.0)
    dark = float(np.percentile(smooth, 2))
    bright = float(np.percentile(smooth, 90))
    if bright - dark < min_contrast:
        return None
    mask = (smooth < (dark + bright) / 2).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours((lab == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=len)[:, 0, :].astype(float) + (x0, y0)
    keep = (pts[:, 0] > 1) & (pts[:, 1] > 1) & (pts[:, 0] < w - 2) & (pts[:, 1] < h - 2)
    pts = pts[keep]
    if len(pts) < 8:
        return None
    return pts, lab == k, (x0, y0, x1, y1)


def _cut_circle(pts: np.ndarray, shape: tuple[int, int], limits: Limits) -> str:
    """A message if the edge ``pts`` lies on a circle of an allowed radius that runs over the
    border of the image of ``shape``, else ""."""
    h, w = shape
    A = np.column_stack([2 * pts, np.ones(len(pts))])
    sol, *_ = np.linalg.lstsq(A, (pts ** 2).sum(1), rcond=None)
    cu, cv_ = sol[0], sol[1]
    R = math.sqrt(max(sol[2] + cu * cu + cv_ * cv_, 0.0)) + 0.5
    res = np.hypot(pts[:, 0] - cu, pts[:, 1] - cv_) - (R - 0.5)
    rms = float(np.sqrt(np.mean(res ** 2)))
    beyond = min(cu + 0.5, cv_ + 0.5, w - 0.5 - cu, h - 0.5 - cv_) < R
    if 0.7 * limits.min_radius <= R <= 1.1 * limits.max_radius and rms <= max(0.8, 0.03 * R) and beyond:
        return f"a circle of radius {R:.1f} px at ({cu:.1f}, {cv_:.1f}) runs over the image border"
    return ""


def _cut_ellipse(pts: np.ndarray, spot: np.ndarray, window: tuple[int, int, int, int], shape: tuple[int, int],
                 limits: Limits) -> str:
    """A message if the edge ``pts`` lies on an ellipse (a circle seen at an angle; direct fit)
    of an allowed radius and axis ratio that runs over the border and whose part in the image is
    the dark region ``spot`` (in ``window``), else ""."""
    h, w = shape
    x0, y0, x1, y1 = window
    box = cv2.fitEllipseDirect(pts.astype(np.float32)) if len(pts) >= 12 else None
    if box is None or not (np.isfinite(box[0]).all() and np.isfinite(box[1]).all() and min(box[1]) > 0):
        return ""
    eu, ev, M = rotated_rect_ellipse(box, grow=0.5)
    rms = float(np.sqrt(np.mean((distance(pts[:, 0] - eu, pts[:, 1] - ev, M) + 0.5) ** 2)))
    r_eq, ratio, _ = ellipse_shape(*ellipse_params(M))
    Mi = np.linalg.inv(M)
    ru, rv = math.sqrt(Mi[0, 0]), math.sqrt(Mi[1, 1])          # its reach along u and v
    beyond = eu - ru < -0.5 or ev - rv < -0.5 or eu + ru > w - 0.5 or ev + rv > h - 0.5
    # and the dark region is the ellipse's part in the image (an ellipse also fits the edge of
    # many a blob of conveyor texture at the border, reaching far beyond it)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = distance(xx - eu, yy - ev, M) <= 0
    overlap = float((inside & spot).sum() / max((inside | spot).sum(), 1))
    if (ratio >= limits.min_axis_ratio and 0.7 * limits.min_radius <= r_eq <= 1.1 * limits.max_radius
            and rms <= max(0.8, 0.03 * r_eq) and beyond and overlap >= 0.85):
        return (f"an ellipse (a circle seen at an angle, axis ratio {ratio:.2f}) of radius {r_eq:.1f} px at "
                f"({eu:.1f}, {ev:.1f}) runs over the image border")
    return ""
