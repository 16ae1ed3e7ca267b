"""The front: :func:`detect_target` on an image array, :func:`detect_file` on an image file.

:func:`detect_target` checks its options once, then for each polarity runs the steps of the
package docstring in order (shrink, strip, candidates, the tests of each candidate) and decides
from what the candidates were found to be; ``polarity="auto"`` reads the image both ways
(:func:`_either`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ...core.errors import InputError
from .candidates import Candidate, cut_by_border, find_candidates
from .examine import examine
from .image_io import ImageTooLarge, noise_sigma, read_image, to_gray
from .record import CUT, HIDDEN, NO_CIRCLE, NO_TARGET, POLARITIES, TWO, UNREADABLE, Detection, Limits, fail
from .strip import StripMasks, find_strip

#: with no strip in view, the least contrast of the circle, in units of the image's noise sigma
WHOLE_VIEW_CONTRAST = 10.0


def detect_target(image: Any, polarity: str = "dark", min_radius: float = 5.0,
                  max_radius: float | None = None, min_contrast: float = 20.0,
                  strip_ratio: float = 1.6, max_residual: float = 1.3, min_axis_ratio: float = 0.5) -> Detection:
    """Find the one solid circle on the strip and its sub-pixel centre.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) ndarray
        Grayscale or BGR image (uint8, uint16 or float).
    polarity : {"dark", "bright", "auto"}
        ``"dark"``: dark circle on a bright strip (the paper's target);
        ``"bright"``: bright circle on a dark strip; ``"auto"``: both are looked for, and the
        one found is taken (both found: "two candidate circles"; neither: the reason of
        the reading whose strip is the smaller part of the image).
    min_radius, max_radius : float
        Radius range of the circle in pixels (default maximum: 50, or a
        quarter of the smaller image side if less).
    min_contrast : float
        Smallest strip-minus-circle difference, in grey levels, taken for a circle.
    strip_ratio : float
        How much brighter than the conveyor the strip is, at least (for
        ``polarity="bright"``: how much darker).
    max_residual : float
        A fit whose rms residual exceeds this many times the image noise
        (added in quadrature to 3 % of the contrast, for the model's own
        shape error) is a disturbed circle: "circle partly hidden".
    min_axis_ratio : float
        The circle seen at an angle is an ellipse; one whose minor over major axis is below
        this (0.5: seen more than 60 degrees off the circle's axis) is "no circle on the strip".

    Returns
    -------
    Detection
        ``status == "ok"`` with ``u, v, radius, contrast, circularity``, or
        the reason there is no target.
    """
    if polarity not in POLARITIES:
        raise InputError(f"`polarity` must be 'dark', 'bright' or 'auto'; got {polarity!r}")
    gray = to_gray(image)
    h, w = gray.shape
    if max_radius is None:
        max_radius = min(50.0, min(h, w) / 4)
    if not (isinstance(min_axis_ratio, (int, float)) and 0 < min_axis_ratio <= 1):
        raise InputError(f"`min_axis_ratio` must be in (0, 1]; got {min_axis_ratio!r}")
    if not (0 < min_radius <= max_radius):
        raise InputError(f"need 0 < `min_radius` <= `max_radius`; got {min_radius} and {max_radius}")
    if min_radius > min(h, w) / 2:                 # (the image shrunk by min_radius / 2.5 would be empty)
        raise InputError(f"`min_radius` {min_radius:g} px is more than half the {w} x {h} px image; "
                         "no whole circle that large fits in it")
    # no circle seen in the image is larger than the image: the search's square kernel grows
    # with max_radius (--max-radius 100000 asked OpenCV for 14 GB on a 600 x 400 image)
    max_radius = max(min_radius, min(max_radius, float(max(h, w))))
    limits = Limits(min_radius=min_radius, max_radius=max_radius, min_contrast=min_contrast,
                    strip_ratio=strip_ratio, max_residual=max_residual, min_axis_ratio=min_axis_ratio)
    if polarity != "auto":
        return _detect(gray, polarity, limits)[0]
    return _either(_detect(gray, "dark", limits), _detect(gray, "bright", limits))



def detect_file(path: str | Path, max_pixels: int | None = None, **options: Any) -> Detection:
    """:func:`detect_target` on the image file ``path`` (PNG, JPEG, BMP, TIFF, ...).

    A file that does not exist, cannot be decoded, or whose header declares more than
    ``max_pixels`` (default :data:`MAX_PIXELS`) gives status ``"unreadable image"``, not an
    exception.
    """
    try:
        img = read_image(path, max_pixels)
    except ImageTooLarge as exc:
        return fail(UNREADABLE, str(exc))
    if img is None:
        return fail(UNREADABLE, f"{Path(path).name}: cannot be read as an image")
    try:
        return detect_target(img, **options)
    except InputError as exc:
        if "`image`" in str(exc):
            return fail(UNREADABLE, f"{Path(path).name}: {exc}")
        raise



@dataclass
class _Examined:
    """What the candidates of one reading were found to be."""

    good: list[Detection] = field(default_factory=list)          # whole circles
    good_cands: list[Candidate] = field(default_factory=list)    # their candidates
    hidden: list[tuple[float, str]] = field(default_factory=list)   # (candidate radius, message): partly hidden
    cut: list[tuple[float, str]] = field(default_factory=list)      # the same, cut by the image border
    rejected: list[str] = field(default_factory=list)            # messages of the spots that are no circle
    others: list[Candidate] = field(default_factory=list)        # circle-like spots refused as hidden or cut


def _detect(gray: np.ndarray, polarity: str, limits: Limits) -> tuple[Detection, float]:
    """:func:`detect_target` for one polarity on a checked grayscale image; also the fraction
    of the image taken for the strip (0 when none stands out)."""
    work = gray if polarity == "dark" else np.float32(255.0) - gray
    f, small8, sigma_small = _shrunk(work, limits.min_radius)
    masks = find_strip(small8, polarity, limits.strip_ratio, limits.min_radius, limits.max_radius, f, work.shape)
    cands = find_candidates(small8, sigma_small, masks, limits)
    return _verdict(work, _examine_all(work, cands, masks, limits), masks, limits), masks.fraction


def _shrunk(work: np.ndarray, min_radius: float) -> tuple[int, np.ndarray, float]:
    """The candidate image: ``work`` shrunk by an integer factor ``f`` (area averaging) so that
    the smallest circle keeps a radius of >= 2.5 px; ``(f, its uint8 pixels, its noise sigma)``."""
    h, w = work.shape
    f = max(1, int(min_radius // 2.5))
    hs, ws = h // f, w // f
    small = cv2.resize(work[:hs * f, :ws * f], (ws, hs), interpolation=cv2.INTER_AREA)
    return f, np.clip(small, 0, 255).astype(np.uint8), noise_sigma(small)


def _examine_all(work: np.ndarray, cands: list[Candidate], masks: StripMasks, limits: Limits) -> _Examined:
    """Every candidate examined at full resolution (shape and fit), sorted by what it is."""
    seen = _Examined()
    for c in cands:
        if c.border:
            _examine_at_border(work, c, masks, limits, seen)
            continue
        det = examine(work, c, limits, masks.outline, masks.inner)
        if det.ok:
            seen.good.append(det)
            seen.good_cands.append(c)
        elif det.status == HIDDEN:
            seen.hidden.append((c.radius, det.message))
            seen.others.append(c)
        elif det.status == CUT:
            seen.cut.append((c.radius, det.message))
            seen.others.append(c)
        else:
            seen.rejected.append(det.message)
    return seen


def _examine_at_border(work: np.ndarray, c: Candidate, masks: StripMasks, limits: Limits, seen: _Examined) -> None:
    """A candidate touching the image border: a circle cut by it, a whole circle touching it with
    its blurred edge, or, if circle-sized, a dark region on the strip there that is no circle."""
    msg = cut_by_border(work, c, limits)
    if msg:
        seen.cut.append((c.radius, msg))
        seen.others.append(c)
        return
    # a whole circle close to the border can touch it with its blurred edge
    det = examine(work, c, limits, masks.outline, masks.inner)
    if det.ok:
        seen.good.append(det)
        seen.good_cands.append(c)
    elif c.radius >= limits.min_radius:
        # a circle-sized dark region on the strip at the border that is no cut circle
        seen.hidden.append((c.radius, f"dark region at ({c.u:.0f}, {c.v:.0f}) on the strip at the image "
                                      "border, not a circle"))


def _verdict(work: np.ndarray, seen: _Examined, masks: StripMasks, limits: Limits) -> Detection:
    """The detection from what the candidates were found to be: one whole circle, two, or the
    reason there is none."""
    good = seen.good
    if masks.whole_view:
        # without a strip nothing vouches for the surface around the spot: a textured conveyor
        # can make a round dark blob, so one that is small or faint against the image noise
        # is no target (measured: texture blobs of radius < 5 px, contrast 4-6x the noise)
        noise = noise_sigma(work)
        good = [d for d in good if d.radius >= limits.min_radius and d.contrast >= WHOLE_VIEW_CONTRAST * noise]
        if len(good) != 1:
            return fail(NO_TARGET, "no bright strip found (nothing brighter than "
                                   f"{limits.strip_ratio:g} x the conveyor and larger than a dozen circles), "
                                   + ("and no single round dark spot on the whole image" if not good else
                                      f"and {len(good)} round dark spots on the whole image"))
        return good[0]
    if len(good) >= 2:
        where = ", ".join(f"({d.u:.1f}, {d.v:.1f})" for d in good[:4])
        return fail(TWO, f"{len(good)} circles on the strip, at {where}")
    if len(good) == 1:
        return _alone_on_the_strip(good[0], seen)
    return _why_no_circle(seen, masks, limits)


def _alone_on_the_strip(det: Detection, seen: _Examined) -> Detection:
    """The one whole circle, unless another circle-sized dark spot on the strip (partly hidden
    or cut) makes it ambiguous."""
    r0 = seen.good_cands[0].radius
    other = [c for c in seen.others if 0.7 * r0 <= c.radius <= 1.4 * r0]
    if other:
        c = other[0]
        return fail(TWO, f"a circle at ({det.u:.1f}, {det.v:.1f}) and another circle-sized dark "
                         f"spot on the strip at ({c.u:.0f}, {c.v:.0f})")
    return det


def _why_no_circle(seen: _Examined, masks: StripMasks, limits: Limits) -> Detection:
    """The reason a strip holds no whole circle: a spot cut by the border or partly hidden, a
    bite into the strip, a spot that is no circle, or no spot at all."""
    # the largest of the spots refused gives the reason (the first of equals, a cut one first): a
    # blob of conveyor texture at the border that passes for a cut ellipse says nothing of a
    # partly hidden circle in the middle of the strip
    refused = [(r, CUT, m) for r, m in seen.cut] + [(r, HIDDEN, m) for r, m in seen.hidden]
    if refused:
        _, status, message = max(refused, key=lambda e: e[0])
        return fail(status, message)
    bite = masks.deepest_bite()
    if bite[0] >= max(10.0, 2.0 * limits.min_radius):
        return fail(HIDDEN, f"something dark cuts {bite[0]:.0f} px deep into the strip at "
                            f"({bite[1]:.0f}, {bite[2]:.0f}), and no whole circle is visible")
    if seen.rejected:
        return fail(NO_CIRCLE, f"no round dark spot on the strip; {seen.rejected[0]}")
    return fail(NO_CIRCLE, "a strip is visible but no round dark spot on it of radius "
                           f"{limits.min_radius:g}-{limits.max_radius:g} px and contrast >= {limits.min_contrast:g}")


def _either(dark_reading: tuple[Detection, float], bright_reading: tuple[Detection, float]) -> Detection:
    """``polarity="auto"``: the one of a dark-circle and a bright-circle detection that found
    its target; both: "two candidate circles"; neither: the reading that saw two circles, else
    the reason of the reading whose strip is the smaller part of the image (the true strip covers less than half of it; read the
    wrong way round, the conveyor can pass for one)."""
    dark, bright = dark_reading[0], bright_reading[0]
    if dark.ok and bright.ok:
        return fail(TWO, f"a dark circle at ({dark.u:.1f}, {dark.v:.1f}) and a bright one at "
                          f"({bright.u:.1f}, {bright.v:.1f}); give the polarity")
    for name, d in (("dark", dark), ("bright", bright)):
        if d.ok:
            return Detection(**{**d.to_dict(), "message": f"{name} circle; {d.message}"})
    # the image read the wrong way round shows things of its own: the conveyor, more than half
    # the view, taken for the strip.  The reason is that of the reading whose strip is the
    # smaller (a reading that saw none counts as the largest); the dark one on a tie
    def size(fraction: float) -> float:
        return fraction if fraction > 0 else 2.0
    name, d = (("bright", bright) if size(bright_reading[1]) < size(dark_reading[1]) else ("dark", dark))
    if (dark.status == TWO) != (bright.status == TWO):      # whole circles seen: that reading
        name, d = ("dark", dark) if dark.status == TWO else ("bright", bright)
    return fail(d.status, f"{name} circle: {d.message}")
