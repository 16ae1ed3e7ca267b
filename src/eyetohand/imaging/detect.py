"""Find the calibration target in a camera image: the solid circle on the strip.

The paper's target (section V) is a long bright metal strip carrying one
solid dark circle; each image of it gives one pixel ``(u, v)``, the circle's
centre.  :func:`detect_target` returns that centre with sub-pixel accuracy,
or says why there is no usable target instead of guessing.

Pipeline (all image filtering is OpenCV's):

1. **Shrink** by an integer factor (``cv2.resize``, area averaging) so that
   the smallest circle keeps a radius of >= 2.5 px (factor 2 by default).
2. **The strip**: the conveyor's log grey level is fitted by a quadratic
   surface in ``u, v`` (a smooth light fall-off: gradient, vignetting),
   started from the darker half of a first fit's residuals and trimmed of the
   bright minority; pixels brighter than ``strip_ratio`` times that level,
   opened by 3x3 and grown back 8 px inside the thresholded pixels (so a
   one-pixel margin of strip beside a small circle stays), in components
   larger than a dozen smallest circles, are strip.  No strip that stands out (the surface the circle sits on
   fills the view): the whole image is searched, and anything but one whole
   circle is "no target".  The strip's outline is filled
   (``cv2.findContours``/``cv2.drawContours``), with gaps of up to two circle
   diameters along the image border closed first, so a circle inside the
   strip or in a notch of it at the border lies inside the filled outline.
3. **Candidates**: a morphological black-hat (``cv2.morphologyEx``, a square
   larger than the largest circle) turns every dark spot smaller than the
   square into a bright one, whatever the lighting around it; its pixels
   above a threshold (``min_contrast / 2`` above the black-hat's median on
   the strip, and at least 2.5 noise sigmas), inside the filled strip outline and opened by
   3x3 (to cut bridges along the strip's blurred edge), are labelled
   (``cv2.connectedComponentsWithStats``); a spot touching the image border is
   cut down to its pixels of at least half its peak (vignetting in a corner
   and conveyor closed into the outline there lift the black-hat too).  A
   spot counts if its size fits,
   its peak contrast is at least ``min_contrast`` and the ring around it is
   mostly strip (a ring of the spot's own shape, from its second moments: a
   circle seen at an angle is an ellipse).  A spot touching the image border
   must have an edge on a circle (algebraic least-squares fit), or on an
   ellipse whose part in the image is the spot, that runs over the border:
   "circle cut by the image border"; one that is not is examined as a whole
   circle touching the border with its blurred edge, and failing that, a
   circle-sized one is "circle partly hidden".
4. **Shape** at full resolution in a small window: the spot is thresholded
   half-way between its own level and the strip's (after a Gaussian of
   1.5 px, and a one-pixel opening).  The circle may be seen at an angle, so
   every test is about an ellipse (a circle is one): its contour's
   circularity ``4 pi A / P^2`` over that of the ellipse of the same
   second-moment axis ratio, and its convexity (area over hull area), have
   the limits of :data:`SHAPE_LIMITS`; an ellipse is fitted to the contour
   robustly (:func:`_robust_ellipse`: ``cv2.fitEllipseDirect``, refitted on
   the points near it), and the contour must follow it all round
   (:func:`_arc_coverage`: an occluder's chord, bite or blob is left out of
   the fit and lies off it); sixteen sectors of the ring just outside the
   ellipse must all be strip-bright.  Failing any of these: "circle partly
   hidden".  The tests look at the circle and at
   the strip around it only where there is strip: the spot's mask is taken
   inside the strip's filled outline, and the ring's sectors, the strip level
   and the fit below use only pixels inside the outline and clear of its
   blurred edge (a circle near the strip's end or a long edge has conveyor in
   its window, which says nothing about the circle); a window that leaves the
   image is cut to it.
5. **Sub-pixel centre**: a least-squares fit (``scipy.optimize.least_squares``,
   Levenberg-Marquardt, analytic Jacobian) of a blurred-ellipse model to the
   pixels of a band around the edge::

       I(x, y) = (a0 + a1 dx + a2 dy) * (1 - k * erfc(D / (sqrt(2) s)) / 2)

   with ``D`` the signed distance to the ellipse ``q^T M q = 1`` about the
   centre ``(u, v)`` (to first order, :func:`_distance`; exactly ``r - R``
   for a circle), ``M = [[1 + e1, e2], [e2, 1 - e1]] / R^2``.  The plane
   ``a0 + a1 dx + a2 dy`` is the locally lit strip, so a lighting gradient or
   vignetting (multiplicative) shifts neither the edge nor the centre; ``s``
   absorbs the optical blur and the pixel area.  The model is point-symmetric
   about its centre, as the image of a circle is (an ellipse, also under
   perspective), so its remaining shape error (an erf edge is not exactly a
   blurred ellipse's edge) biases the axes a little but not the centre.  A fit
   whose residuals are much larger than the image noise means a disturbed
   edge: "circle partly hidden"; so does a systematic residual on one side:
   the signed mean residual in 16 sectors of the edge band, over 5 times its
   own noise and over 5 % of the contrast, is what an occluder over part of
   the edge leaves; and so does a three-fold deformation of the edge (the
   residual's component along the edge slope times ``cos 3t``, ``sin 3t``)
   over :data:`THREEFOLD` of the radius and 5 times its noise, which no
   ellipse has and every occluder of a quarter or more leaves (a D-shaped
   half disc passes for an ellipse of axis ratio 0.54 otherwise).  And the
   whole contour must be seen: the outline of the thresholded spot lies
   within ``max(1, 0.06 R)`` px of the fitted ellipse in every one of up to
   48 arcs.  A whole ellipse flatter than ``min_axis_ratio`` (0.5, 60 degrees
   of tilt) is "no circle on the strip".

The centre reported is the centre of the image ellipse.  Under perspective
that is not the image of the circle's centre: ``docs/detection.md`` gives
the difference (about ``r^2 sin t cos t / f`` px for a circle of image radius
``r`` on a plane tilted by ``t``, seen by a camera of focal length ``f`` px).

Reasons for no target (``Detection.status``): "unreadable image" (from
:func:`detect_file`), "no target" (no strip), then, in this order, "two
candidate circles" (two whole circles, or a whole one and another
circle-sized spot on the strip), "circle cut by the image border",
"circle partly hidden" (a spot on the strip failing the shape or fit tests,
or something dark biting at least ``max(10, 2 min_radius)`` px into the
strip's outline), "no circle on the strip".

Coordinates follow ``docs/conventions.md``: ``(0, 0)`` is the centre of the
top-left pixel, ``u`` right, ``v`` down.
"""

from __future__ import annotations

import io as _io
import math
import re
import warnings
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares
from scipy.special import erfc

from ..core.errors import InputError
from ..core.io import read_input_bytes

OK = "ok"
NO_TARGET = "no target"
#: with no strip in view, the least contrast of the circle, in units of the image's noise sigma
WHOLE_VIEW_CONTRAST = 10.0
NO_CIRCLE = "no circle on the strip"
CUT = "circle cut by the image border"
HIDDEN = "circle partly hidden"
TWO = "two candidate circles"
UNREADABLE = "unreadable image"

#: the ``polarity`` of :func:`detect_target`: dark circle on a bright strip, bright on dark,
#: or either (each image looked at both ways)
POLARITIES = ("dark", "bright", "auto")
#: every status a detection can have
STATUSES = (OK, NO_TARGET, NO_CIRCLE, CUT, HIDDEN, TWO, UNREADABLE)

#: file name extensions read as images (lower case)
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: largest image decoded, pixels (width x height; 50 megapixels: an 8-bit colour image of this
#: size takes 150 MB decoded, and detection a few times that).  The size is read from the file's
#: header before decoding; larger images are refused (``max_pixels`` of :func:`read_image`,
#: ``eyetohand detect --max-megapixels``)
MAX_PIXELS = 50_000_000
#: largest image file read, bytes
MAX_IMAGE_BYTES = 512 * 2 ** 20


@dataclass
class Detection:
    """The target found in one image, or why there is none.

    Attributes
    ----------
    u, v : float
        Circle centre in pixels (NaN when ``status`` is not ``"ok"``).
    radius : float
        Circle radius in pixels (edge of the fitted blurred disc).
    contrast : float
        Strip level minus circle level at the circle, in grey levels.
    circularity : float
        ``4 pi area / perimeter^2`` of the thresholded circle (1 for a disc;
        a digitised disc of radius 7 px scores about 0.9).
    axis_ratio, angle : float
        The circle seen at an angle is an ellipse: minor over major axis (1 for a
        circle) and the major axis' direction (degrees 0-180 from ``+u`` towards
        ``+v``).  ``radius`` is then the radius of the circle of the same area.
    status : str
        ``"ok"`` or the reason there is no target (one of :data:`STATUSES`).
    message : str
        Details for people: what was measured and which test failed.
    """

    u: float = math.nan
    v: float = math.nan
    radius: float = math.nan
    contrast: float = math.nan
    circularity: float = math.nan
    axis_ratio: float = math.nan
    angle: float = math.nan
    status: str = OK
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def uv(self) -> np.ndarray:
        return np.array([self.u, self.v])

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _fail(status: str, message: str, **known: float) -> Detection:
    return Detection(status=status, message=message, **known)


# --------------------------------------------------------------------------- input

def to_gray(image: Any) -> np.ndarray:
    """Grayscale float32 image on the 0-255 scale from a grayscale or BGR(A) array.

    ``uint8`` is taken as is, ``uint16`` scaled by 255/65535, floats with a
    maximum <= 1 scaled by 255.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"`image` must be a numpy array; got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        if image.dtype not in (np.uint8, np.uint16, np.float32):
            image = image.astype(np.float32)
        image = cv2.cvtColor(image, code)
    if image.ndim != 2:
        raise InputError(f"`image` must be (H, W) grayscale or (H, W, 3) BGR; got shape {image.shape}")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise InputError(f"`image` is {image.shape[1]}x{image.shape[0]} px; at least 16x16 is needed")
    if image.dtype == np.uint8:
        return image.astype(np.float32)
    if image.dtype == np.uint16:
        return image.astype(np.float32) * np.float32(255.0 / 65535.0)
    if image.dtype.kind in "fiu":
        g = image.astype(np.float32)
        if not np.isfinite(g).all():
            raise InputError("`image` contains NaN or infinite values")
        return g * np.float32(255.0) if g.max() <= 1.0 else g
    raise InputError(f"`image` has unsupported dtype {image.dtype}")


class ImageTooLarge(InputError):
    """An image whose header declares more pixels than the limit (nothing was decoded)."""


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) declared by the header of an encoded image, without decoding it;
    None when the header cannot be read.  PNG, JPEG and BMP headers are read here, other
    formats (TIFF) by Pillow (installed with matplotlib), which reads headers lazily."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:2] == b"BM" and len(data) >= 26:
        w = int.from_bytes(data[18:22], "little", signed=True)
        h = int.from_bytes(data[22:26], "little", signed=True)
        return abs(w), abs(h)
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(_io.BytesIO(data)) as im:
                return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as exc:     # Pillow's own limit, far above ours
        m = re.search(r"\((\d+) pixels\)", str(exc))
        return (int(m.group(1)), 1) if m else (2 ** 40, 1)
    except Exception:                     # not an image Pillow knows: OpenCV may still decode it
        return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of the first frame header (SOF0-SOF15 but DHT, JPG and DAC) of a JPEG."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:                  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                return None
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        if marker == 0xDA:                  # start of scan before any frame header
            return None
        i += 2 + length
    return None


def _plausible_png(data: bytes) -> bool:
    """False for a PNG that libpng would refuse with a message of its own on stderr (beside
    ours): a header chunk whose CRC is wrong, or no image data chunk at all.  Not a PNG: True."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return True
    if len(data) < 33 or data[12:16] != b"IHDR" or b"IDAT" not in data:
        return False
    return zlib.crc32(data[12:29]) & 0xFFFFFFFF == int.from_bytes(data[29:33], "big")


def read_image(path: str | Path, max_pixels: int | None = None) -> np.ndarray | None:
    """The image at ``path`` as read by OpenCV (any depth, grayscale or colour), or None.

    Only a regular file is read (not a FIFO or a device), of at most :data:`MAX_IMAGE_BYTES`;
    its header's size is checked against ``max_pixels`` (default :data:`MAX_PIXELS`) before
    it is decoded: :class:`ImageTooLarge` when above.
    """
    limit = MAX_PIXELS if max_pixels is None else int(max_pixels)
    try:
        raw = read_input_bytes(path, what="image", max_bytes=MAX_IMAGE_BYTES)
    except (InputError, OSError):
        return None
    if not raw:
        return None
    if not _plausible_png(raw):
        return None
    size = image_size(raw)
    if size is not None and min(size) == 0:      # 0 x 0: nothing to decode (libpng would print its error)
        return None
    if size is not None and size[0] * size[1] > limit:
        w, h = size
        shown = f"{w} x {h} pixels ({w * h / 1e6:.0f} megapixels)" if h > 1 else f"{w / 1e6:.0f} megapixels"
        raise ImageTooLarge(f"{Path(path).name}: {shown}; images of at most {limit / 1e6:g} megapixels "
                            "are decoded (--max-megapixels)")
    return cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)


def detect_file(path: str | Path, max_pixels: int | None = None, **options: Any) -> Detection:
    """:func:`detect_target` on the image file ``path`` (PNG, JPEG, BMP, TIFF, ...).

    A file that does not exist, cannot be decoded, or whose header declares more than
    ``max_pixels`` (default :data:`MAX_PIXELS`) gives status ``"unreadable image"``, not an
    exception.
    """
    try:
        img = read_image(path, max_pixels)
    except ImageTooLarge as exc:
        return _fail(UNREADABLE, str(exc))
    if img is None:
        return _fail(UNREADABLE, f"{Path(path).name}: cannot be read as an image")
    try:
        return detect_target(img, **options)
    except InputError as exc:
        if "`image`" in str(exc):
            return _fail(UNREADABLE, f"{Path(path).name}: {exc}")
        raise


# --------------------------------------------------------------------------- helpers

def _noise_sigma(img: np.ndarray) -> float:
    """Robust noise sigma of a float image (median of the absolute Laplacian)."""
    lap = np.abs(cv2.Laplacian(img, cv2.CV_32F, ksize=1)).ravel()
    if lap.size > 40000:  # the median of a regular sample is as good and much faster
        lap = lap[:: lap.size // 40000]
    # the 5-point Laplacian multiplies white-noise variance by 20
    return float(np.median(lap) / 0.6745 / math.sqrt(20.0))


def _shape_measures(mask: np.ndarray) -> dict[str, Any] | None:
    """Area, circularity, convexity, axis ratio, centroid and outline of the largest contour in
    ``mask`` (``points``: its boundary pixel centres, ``(N, 2)``)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    area = float(cv2.contourArea(c))
    if area < 3:
        return None
    per = float(cv2.arcLength(c, True))
    hull = float(cv2.contourArea(cv2.convexHull(c)))
    m = cv2.moments(mask, binaryImage=True)
    mu20, mu02, mu11 = m["mu20"], m["mu02"], m["mu11"]
    common = math.sqrt(max((mu20 - mu02) ** 2 + 4 * mu11 ** 2, 0.0))
    l1, l2 = (mu20 + mu02 + common) / 2, (mu20 + mu02 - common) / 2
    ratio = math.sqrt(l2 / l1) if l1 > 0 else 0.0
    # the outer pixel contour runs through boundary pixel centres: add half a pixel
    r_eq = math.sqrt(area / math.pi) + 0.5
    area_c = math.pi * r_eq ** 2
    per_c = per + math.pi
    circularity = min(4 * math.pi * area_c / per_c ** 2, 1.0)
    return {"area": float(m["m00"]), "circularity": circularity,
            # against the ellipse of the same axis ratio (1 for a whole ellipse, as for a disc)
            "elliptic_circularity": min(circularity / _ellipse_circularity(ratio), 1.0) if ratio > 0 else 0.0,
            "convexity": area / hull if hull > 0 else 0.0, "axis_ratio": ratio,
            "u": m["m10"] / m["m00"], "v": m["m01"] / m["m00"], "radius": math.sqrt(m["m00"] / math.pi),
            "points": c[:, 0, :].astype(float)}


def _ellipse_circularity(ratio: float) -> float:
    """``4 pi A / P^2`` of an ellipse of axis ratio ``ratio`` (Ramanujan's perimeter)."""
    a, b = 1.0, ratio
    per = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    return 4 * math.pi * (math.pi * a * b) / per ** 2


# An ellipse is kept as ``(u, v, R, e1, e2)``: the points ``q = (x - u, y - v)`` with
# ``q^T M q <= 1``, ``M = [[1 + e1, e2], [e2, 1 - e1]] / R^2``.  A circle is ``e1 = e2 = 0``
# (no angle to lose there); the semi-axes are ``R / sqrt(1 -+ |e|)``.

def _ellipse_matrix(R: float, e1: float, e2: float) -> np.ndarray:
    return np.array([[1 + e1, e2], [e2, 1 - e1]]) / (R * R)


def _ellipse_params(M: np.ndarray) -> tuple[float, float, float]:
    """``(R, e1, e2)`` of the ellipse matrix ``M``."""
    R2 = 2.0 / (M[0, 0] + M[1, 1])
    return math.sqrt(R2), 0.5 * (M[0, 0] - M[1, 1]) * R2, M[0, 1] * R2


def ellipse_shape(R: float, e1: float, e2: float) -> tuple[float, float, float]:
    """Equal-area radius, axis ratio (minor over major) and the major axis' direction (degrees
    0-180 from ``+u`` towards ``+v``) of the ellipse ``(R, e1, e2)``."""
    e = min(math.hypot(e1, e2), 1 - 1e-12)
    r_eq = R * (1 - e * e) ** -0.25
    # the major axis is the eigenvector of M's smaller eigenvalue (1 - e) / R^2
    angle = math.degrees(0.5 * math.atan2(-e2, -e1)) % 180.0 if e > 0 else 0.0
    return r_eq, math.sqrt((1 - e) / (1 + e)), angle


def _rotated_rect_ellipse(box: tuple, grow: float = 0.0) -> tuple[float, float, np.ndarray]:
    """Centre and matrix ``M`` of an OpenCV ellipse ``((cx, cy), (w, h), angle)`` (``w`` along
    ``angle``), its semi-axes grown by ``grow`` px."""
    (cx, cy), (w, h), ang = box
    a, b = w / 2 + grow, h / 2 + grow
    t = math.radians(ang)
    Rm = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    return cx, cy, Rm @ np.diag([1 / (a * a), 1 / (b * b)]) @ Rm.T


def _distance(ex: np.ndarray, ey: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Signed distance (px, outside positive) of the points ``(ex, ey)`` from the centre to the
    ellipse ``q^T M q = 1``, to first order: ``(rho - 1) rho / |M q|`` with ``rho^2 = q^T M q``
    (exactly ``r - R`` for a circle; point-symmetric, so it biases no centre)."""
    wx, wy = M[0, 0] * ex + M[0, 1] * ey, M[0, 1] * ex + M[1, 1] * ey
    rho = np.sqrt(np.maximum(ex * wx + ey * wy, 1e-18))
    return (rho - 1.0) * rho / np.maximum(np.hypot(wx, wy), 1e-12)


def _angle_on(ex: np.ndarray, ey: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Angle (-pi..pi) of the points around the ellipse ``M``, measured on the unit circle it is
    an affine image of (equal angles: equal fractions of the ellipse's area)."""
    lam, vec = np.linalg.eigh(M)
    a = (vec[0, 0] * ex + vec[1, 0] * ey) * math.sqrt(lam[0])
    b = (vec[0, 1] * ex + vec[1, 1] * ey) * math.sqrt(lam[1])
    return np.arctan2(b, a)


def _robust_ellipse(points: np.ndarray, tol: float) -> tuple | None:
    """Ellipse through the outline ``points`` (boundary pixel centres), fitted robustly: a
    direct least-squares fit (``cv2.fitEllipseDirect``), then refitted on the points within
    ``max(tol, 3 robust sigmas)`` of it, four times.  A whole ellipse's outline lies on it all
    round; an occluder's part of the outline (a chord, a bite, a blob beside it) is left out of
    the fit and lies off it.  The ellipse as OpenCV gives it, ``((u, v), (w, h), angle)``, or
    None (too few points, degenerate fit)."""
    keep = np.ones(len(points), bool)
    fit = None
    for _ in range(5):
        if keep.sum() < 6:
            return fit
        box = cv2.fitEllipseDirect(points[keep].astype(np.float32))
        if not (np.isfinite(box[0]).all() and np.isfinite(box[1]).all() and min(box[1]) > 0):
            return fit
        fit = box
        u, v, M = _rotated_rect_ellipse(box)
        d = np.abs(_distance(points[:, 0] - u, points[:, 1] - v, M))
        sig = 1.4826 * float(np.median(d[keep]))
        new = d <= max(tol, 3 * sig)
        if (new == keep).all():
            break
        keep = new
    return fit


def _disc_model(p: np.ndarray, x: np.ndarray, y: np.ndarray, dx: np.ndarray, dy: np.ndarray,
                jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The blurred-ellipse model ``(a0 + a1 dx + a2 dy) * (1 - k erfc(D / (sqrt(2) s)) / 2)``,
    ``D`` the distance to the ellipse (:func:`_distance`), and its Jacobian in
    ``p = (u, v, R, e1, e2, s, a0, a1, a2, k)``."""
    u, v, R, e1, e2, s, a0, a1, a2, k = p
    ex, ey = x - u, y - v
    M = _ellipse_matrix(R, e1, e2)
    wx, wy = M[0, 0] * ex + M[0, 1] * ey, M[0, 1] * ex + M[1, 1] * ey
    rho2 = np.maximum(ex * wx + ey * wy, 1e-18)
    rho = np.sqrt(rho2)
    nw = np.maximum(np.hypot(wx, wy), 1e-12)
    D = (rho2 - rho) / nw
    s = max(abs(s), 0.05)
    t = D / (math.sqrt(2.0) * s)
    E = 0.5 * erfc(t)
    P = a0 + a1 * dx + a2 * dy
    g = 1.0 - k * E
    f = P * g
    if not jac:
        return f, None
    dE_dt = -np.exp(-t * t) / math.sqrt(math.pi)
    cD = -P * k * dE_dt / (math.sqrt(2.0) * s)          # d f / d D
    R2 = R * R
    # d(rho^2) and d(w) for u, v, R, e1, e2
    drho2 = (-2 * wx, -2 * wy, -2 * rho2 / R, (ex * ex - ey * ey) / R2, 2 * ex * ey / R2)
    dw = ((-M[0, 0], -M[0, 1]), (-M[0, 1], -M[1, 1]), (-2 * wx / R, -2 * wy / R), (ex / R2, -ey / R2),
          (ey / R2, ex / R2))
    J = np.empty((x.size, 10))
    for i in range(5):
        dnw = (wx * dw[i][0] + wy * dw[i][1]) / nw
        dD = (drho2[i] * (1 - 0.5 / rho) - D * dnw) / nw
        J[:, i] = cD * dD
    J[:, 5] = -P * k * dE_dt * (-t / s)
    J[:, 6] = g
    J[:, 7] = dx * g
    J[:, 8] = dy * g
    J[:, 9] = -P * E
    return f, J


@dataclass
class _Fit:
    """The blurred-ellipse fit of :func:`_fit_disc`."""

    p: np.ndarray        # (u, v, R, e1, e2, s, a0, a1, a2, k), ROI coordinates
    rms: float           # rms residual, grey levels
    n: int               # pixels fitted
    zmax: float          # worst sector's signed mean residual over its noise (from the residuals)
    dmax: float          # worst sector's |mean residual|, grey levels
    threefold: float     # amplitude of the edge's three-fold deformation, px
    threefold_z: float   # the same over its noise, times the image noise sigma


def _fit_disc(roi: np.ndarray, u0: float, v0: float, M0: np.ndarray, strip: float, disc: float,
              width: float, valid: np.ndarray | None = None, s0: float = 1.0) -> _Fit:
    """Fit the blurred-ellipse model to the band of ``roi`` within ``width`` px of the ellipse
    ``(u0, v0, M0)``.

    ``valid``: the pixels outside the ellipse that show the strip (the rest, the conveyor
    beyond a near strip edge, is not part of the model and left out).
    Coordinates are the ROI's, the parameters as in :func:`_disc_model`.
    """
    h, w = roi.shape
    yy, xx = np.mgrid[0:h, 0:w]
    dist = _distance(xx - u0, yy - v0, M0)
    sel = np.abs(dist) <= width
    if valid is not None:
        sel &= valid | (dist <= 0)
    x = xx[sel].astype(float)
    y = yy[sel].astype(float)
    z = roi[sel].astype(float)
    R0, e10, e20 = _ellipse_params(M0)
    scale = R0 + width
    dx, dy = (x - u0) / scale, (y - v0) / scale
    k0 = 1.0 - disc / strip if strip > 0 else 0.8
    p0 = np.array([u0, v0, R0, e10, e20, s0, strip, 0.0, 0.0, k0])

    def fun(p: np.ndarray) -> np.ndarray:
        return _disc_model(p, x, y, dx, dy, False)[0] - z

    def jac(p: np.ndarray) -> np.ndarray:
        return _disc_model(p, x, y, dx, dy, True)[1]

    with np.errstate(all="ignore"):   # a hidden circle can send the fit far off; it is caught after
        res = least_squares(fun, p0, jac=jac, method="lm", x_scale="jac", max_nfev=80)
    p = res.x.copy()
    p[5] = abs(p[5])
    rms = float(np.sqrt(np.mean(res.fun ** 2)))
    if not (np.isfinite(p).all() and p[2] > 0 and math.hypot(p[3], p[4]) < 1):
        return _Fit(p, rms, int(z.size), math.inf, math.inf, math.inf, math.inf)
    # signed mean residual in 16 sectors of the edge band (|D| < 2 s + 1): an occluder
    # leaves a systematic residual where it covers the edge
    M = _ellipse_matrix(*p[2:5])
    ex, ey = x - p[0], y - p[1]
    band = np.abs(_distance(ex, ey, M)) < 2 * p[5] + 1
    sect = ((_angle_on(ex[band], ey[band], M) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    cnt = np.bincount(sect, minlength=16)
    mean = np.bincount(sect, weights=res.fun[band], minlength=16) / np.maximum(cnt, 1)
    # in units of each sector mean's noise (sigma / sqrt(n), sigma from the residuals)
    z_sect = mean * np.sqrt(np.maximum(cnt, 1)) / max(rms, 1e-6)
    # a three-fold deformation of the edge (in px, least squares: the residual on the edge
    # profile's slope times cos / sin 3t).  The image of a circle is an ellipse, point-symmetric:
    # it has none, and the model's own shape error, symmetric too, puts none there; an occluder
    # over part of the edge (a chord, a bite, a blob) does
    th = _angle_on(ex, ey, M)
    tt = _distance(ex, ey, M) / (math.sqrt(2.0) * max(p[5], 0.05))
    slope = (p[6] + p[7] * dx + p[8] * dy) * p[9] * np.exp(-tt * tt) / (math.sqrt(2.0 * math.pi) * max(p[5], 0.05))
    G = np.column_stack([slope * np.cos(3 * th), slope * np.sin(3 * th)])
    GG = G.T @ G
    c3 = np.linalg.solve(GG + 1e-12 * np.eye(2), G.T @ res.fun)
    return _Fit(p, rms, int(z.size), float(np.abs(z_sect).max()), float(np.abs(mean).max()),
                float(np.hypot(*c3)), float(math.sqrt(max(c3 @ GG @ c3, 0.0))))


# --------------------------------------------------------------------------- detection

#: steps of one pixel by which the opened strip mask grows back into the thresholded one
RECONSTRUCT_STEPS = 8

#: a round, whole circle has at least these shape measures (whole discs of radius 7-14 px under
#: blur 1.2-2 px and noise 5-9 grey levels scored >= 0.85 / 0.95 / 0.96 in 60 rendered images);
#: the sector test of the fit is the finer check for a partly hidden edge
SHAPE_LIMITS = {"elliptic_circularity": 0.80, "convexity": 0.92}

#: an edge with a three-fold deformation over this fraction of the radius, and over this many
#: times its noise, is no ellipse (whole ellipses of axis ratio 0.6-1, radius 7-30 px: at most
#: 0.010 of the radius; a quarter or a half of the circle hidden by a straight edge or a disc:
#: 0.04 or more in 95 of 100)
THREEFOLD, THREEFOLD_Z = 0.025, 5.0

@dataclass
class _Candidate:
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
    options = dict(min_radius=min_radius, max_radius=max_radius, min_contrast=min_contrast,
                   strip_ratio=strip_ratio, max_residual=max_residual, min_axis_ratio=min_axis_ratio)
    if polarity != "auto":
        return _detect(gray, polarity, **options)[0]
    return _either(_detect(gray, "dark", **options), _detect(gray, "bright", **options))


def _detect(gray: np.ndarray, polarity: str, min_radius: float, max_radius: float, min_contrast: float,
            strip_ratio: float, max_residual: float, min_axis_ratio: float) -> tuple[Detection, float]:
    """:func:`detect_target` for one polarity on a checked grayscale image; also the fraction
    of the image taken for the strip (0 when none stands out)."""
    h, w = gray.shape
    work = gray if polarity == "dark" else np.float32(255.0) - gray

    # 1. shrink: the smallest circle keeps a radius of >= 2.5 px ----------------------------
    f = max(1, int(min_radius // 2.5))
    hs, ws = h // f, w // f
    small = cv2.resize(work[:hs * f, :ws * f], (ws, hs), interpolation=cv2.INTER_AREA)
    sigma_small = _noise_sigma(small)
    small8 = np.clip(small, 0, 255).astype(np.uint8)

    # 2. the strip ------------------------------------------------------------------------
    # found in the candidate image itself (g = 1): the strip's margin beside a circle may be
    # only 10 px, which a coarser image would lose
    g = 1
    if polarity == "dark":
        strip = (small8 > _strip_threshold(small8, strip_ratio)).astype(np.uint8)
    else:
        # a dark strip: found in the image as taken, where the light multiplies the levels
        orig8 = 255 - small8
        strip = (orig8 < _strip_threshold(orig8, 1.0 / strip_ratio, darker=True)).astype(np.uint8)
    # a small opening drops texture specks; it also drops a margin of strip one pixel wide (half
    # a radius beside a circle of 7 px, in this image at half size), which a few steps of
    # reconstruction inside the thresholded pixels give back
    raw = strip
    strip = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    grow = np.ones((3, 3), np.uint8)
    for _ in range(RECONSTRUCT_STEPS):
        strip = cv2.dilate(strip, grow) & raw
    ns, slab, sstats, _ = cv2.connectedComponentsWithStats(strip, connectivity=8)
    min_strip_area = 12 * math.pi * (min_radius / (f * g)) ** 2
    good_strip = np.zeros(ns, bool)
    good_strip[1:] = sstats[1:, cv2.CC_STAT_AREA] >= min_strip_area
    strip = good_strip[slab].astype(np.uint8)
    # No strip stands out from its surroundings: the circle may sit on a surface that fills the
    # view (a close-up of the strip, a plain target sheet). Search the whole image then; any
    # outcome but a whole, single circle is "no target".
    whole_view = not strip.any()
    strip_fraction = 0.0 if whole_view else float(strip.mean())
    if whole_view:
        strip = np.ones_like(strip)
    # where a circle may be: inside the strip's outline with its holes filled, and for a
    # circle cut by the image border, in a notch of the strip at the border (the border
    # closes every gap of up to two circle diameters between strip pixels on it)
    gap = 2 * int(math.ceil(1.2 * max_radius / (f * g))) + 3
    frame = np.pad(strip, 1)

    def closed(row: np.ndarray) -> np.ndarray:
        out = row.copy()
        on = np.flatnonzero(row)
        for a, b in zip(on[:-1], on[1:]):
            if 1 < b - a <= gap:
                out[a:b] = 1
        return out

    frame[0, 1:-1], frame[-1, 1:-1] = closed(strip[0]), closed(strip[-1])
    frame[1:-1, 0], frame[1:-1, -1] = closed(strip[:, 0]), closed(strip[:, -1])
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
    holes = _upsample(holes, g, hs, ws)

    # 3. candidates: dark spots smaller than the square, on the strip -----------------------
    smooth = cv2.GaussianBlur(small8, (0, 0), 0.8)
    ksz = 2 * int(math.ceil(1.2 * max_radius / f)) + 3
    # mirrored borders: with OpenCV's default (the outside ignored) a bright spot near a border
    # survives the closing as a plateau and shows up as a dark "spot" around it
    bh = cv2.morphologyEx(smooth, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (ksz, ksz)),
                          borderType=cv2.BORDER_REFLECT_101)
    # the closing lifts noise and lighting ripples on the strip itself; the threshold sits well
    # above what the black-hat gives on the strip (a Gaussian of 0.8 px leaves ~0.3 of the noise)
    on_strip = bh[strip > 0]
    if on_strip.size > 40000:
        on_strip = on_strip[:: on_strip.size // 40000]
    med = float(np.median(on_strip)) if on_strip.size else 0.0
    thr = max(0.5 * min_contrast, 2.5 * sigma_small, med + 0.5 * min_contrast)
    dark = bh > thr
    # an opening cuts the one-pixel bridges that the strip's blurred edge can make
    spots = cv2.morphologyEx((dark & (holes > 0)).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    spots = _split_at_border(spots, bh)
    cands = _spots(spots, bh, strip, f, g, min_radius, max_radius, min_contrast)

    # 3./4. shape and fit at full resolution -----------------------------------------------
    good: list[Detection] = []
    # (candidate radius, message) of the spots refused as hidden / cut by the border
    hidden: list[tuple[float, str]] = []
    cut: list[tuple[float, str]] = []
    rejected: list[str] = []
    good_cands: list[_Candidate] = []
    others: list[_Candidate] = []
    for c in cands:
        if c.border:
            msg = _border_circle(work, c, min_radius, max_radius, min_contrast, min_axis_ratio)
            if msg:
                cut.append((c.radius, msg))
                others.append(c)
                continue
            # a whole circle close to the border can touch it with its blurred edge
            det = _examine(work, c, min_radius, max_radius, min_contrast, max_residual, outline, inner,
                           min_axis_ratio)
            if det.ok:
                good.append(det)
                good_cands.append(c)
            elif c.radius >= min_radius:
                # a circle-sized dark region on the strip at the border that is no cut circle
                hidden.append((c.radius, f"dark region at ({c.u:.0f}, {c.v:.0f}) on the strip at the image "
                                         "border, not a circle"))
            continue
        det = _examine(work, c, min_radius, max_radius, min_contrast, max_residual, outline, inner,
                       min_axis_ratio)
        if det.ok:
            good.append(det)
            good_cands.append(c)
        elif det.status == HIDDEN:
            hidden.append((c.radius, det.message))
            others.append(c)
        elif det.status == CUT:
            cut.append((c.radius, det.message))
            others.append(c)
        else:
            rejected.append(det.message)
    if whole_view:
        # without a strip nothing vouches for the surface around the spot: a textured conveyor
        # can make a round dark blob, so one that is small or faint against the image noise
        # is no target (measured: texture blobs of radius < 5 px, contrast 4-6x the noise)
        noise = _noise_sigma(work)
        good = [d for d in good if d.radius >= min_radius and d.contrast >= WHOLE_VIEW_CONTRAST * noise]
    if whole_view and len(good) != 1:
        return _fail(NO_TARGET, "no bright strip found (nothing brighter than "
                                f"{strip_ratio:g} x the conveyor and larger than a dozen circles), "
                                + ("and no single round dark spot on the whole image" if not good else
                                   f"and {len(good)} round dark spots on the whole image")), strip_fraction
    if len(good) >= 2:
        where = ", ".join(f"({d.u:.1f}, {d.v:.1f})" for d in good[:4])
        return _fail(TWO, f"{len(good)} circles on the strip, at {where}"), strip_fraction
    if len(good) == 1:
        # another circle-sized dark spot on the strip (partly hidden or cut) makes it ambiguous
        r0 = good_cands[0].radius
        other = [c for c in others if 0.7 * r0 <= c.radius <= 1.4 * r0]
        if other and not whole_view:
            c = other[0]
            return _fail(TWO, f"a circle at ({good[0].u:.1f}, {good[0].v:.1f}) and another circle-sized dark "
                              f"spot on the strip at ({c.u:.0f}, {c.v:.0f})"), strip_fraction
        return good[0], strip_fraction
    # the largest of the spots refused gives the reason (the first of equals, a cut one first): a
    # blob of conveyor texture at the border that passes for a cut ellipse says nothing of a
    # partly hidden circle in the middle of the strip
    refused = [(r, CUT, m) for r, m in cut] + [(r, HIDDEN, m) for r, m in hidden]
    if refused:
        _, status, message = max(refused, key=lambda e: e[0])
        return _fail(status, message), strip_fraction
    # on the strip opened again: the reconstruction's thin spurs of conveyor texture along the
    # strip's edge make notches between them that are no bite
    bite = _deepest_bite(cv2.morphologyEx(strip, cv2.MORPH_OPEN,
                                          cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))), f)
    if bite[0] >= max(10.0, 2.0 * min_radius):
        return _fail(HIDDEN, f"something dark cuts {bite[0]:.0f} px deep into the strip at "
                             f"({bite[1]:.0f}, {bite[2]:.0f}), and no whole circle is visible"), strip_fraction
    if rejected:
        return _fail(NO_CIRCLE, f"no round dark spot on the strip; {rejected[0]}"), strip_fraction
    return _fail(NO_CIRCLE, "a strip is visible but no round dark spot on it of radius "
                            f"{min_radius:g}-{max_radius:g} px and contrast >= {min_contrast:g}"), strip_fraction


def _either(dark_reading: tuple[Detection, float], bright_reading: tuple[Detection, float]) -> Detection:
    """``polarity="auto"``: the one of a dark-circle and a bright-circle detection that found
    its target; both: "two candidate circles"; neither: the reading that saw two circles, else
    the reason of the reading whose strip is the smaller part of the image (the true strip covers less than half of it; read the
    wrong way round, the conveyor can pass for one)."""
    dark, bright = dark_reading[0], bright_reading[0]
    if dark.ok and bright.ok:
        return _fail(TWO, f"a dark circle at ({dark.u:.1f}, {dark.v:.1f}) and a bright one at "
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
    return _fail(d.status, f"{name} circle: {d.message}")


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
           max_radius: float, min_contrast: float) -> list[_Candidate]:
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
        out.append(_Candidate(u=f * cents[lab, 0] + (f - 1) / 2, v=f * cents[lab, 1] + (f - 1) / 2,
                              radius=f * float(req[j]), on_strip=float(frac[j]), border=bool(touch[j]),
                              box=box, shape=shapes[j]))
    return out


def _border_circle(work: np.ndarray, c: _Candidate, min_radius: float, max_radius: float,
                   min_contrast: float, min_axis_ratio: float = 0.5) -> str:
    """A message if the border-touching spot ``c`` is a circle cut by the border, else "".

    The spot's edge away from the border must lie on a circle (algebraic
    least-squares fit) of an allowed radius that reaches beyond the image, or on
    an ellipse (``cv2.fitEllipseDirect``) of an allowed radius and axis ratio
    that does and whose part in the image is the dark region (intersection over
    union >= 0.85).
    """
    h, w = work.shape
    pad = 8
    x0, y0 = max(c.box[0] - pad, 0), max(c.box[1] - pad, 0)
    x1, y1 = min(c.box[2] + pad, w), min(c.box[3] + pad, h)
    roi = work[y0:y1, x0:x1]
    if roi.size < 16:
        return ""
    smooth = cv2.GaussianBlur(roi, (0, 0), 1.0)
    dark = float(np.percentile(smooth, 2))
    bright = float(np.percentile(smooth, 90))
    if bright - dark < min_contrast:
        return ""
    mask = (smooth < (dark + bright) / 2).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return ""
    k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours((lab == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=len)[:, 0, :].astype(float) + (x0, y0)
    keep = (pts[:, 0] > 1) & (pts[:, 1] > 1) & (pts[:, 0] < w - 2) & (pts[:, 1] < h - 2)
    pts = pts[keep]
    if len(pts) < 8:
        return ""
    A = np.column_stack([2 * pts, np.ones(len(pts))])
    sol, *_ = np.linalg.lstsq(A, (pts ** 2).sum(1), rcond=None)
    cu, cv_ = sol[0], sol[1]
    R = math.sqrt(max(sol[2] + cu * cu + cv_ * cv_, 0.0)) + 0.5
    res = np.hypot(pts[:, 0] - cu, pts[:, 1] - cv_) - (R - 0.5)
    rms = float(np.sqrt(np.mean(res ** 2)))
    beyond = min(cu + 0.5, cv_ + 0.5, w - 0.5 - cu, h - 0.5 - cv_) < R
    if 0.7 * min_radius <= R <= 1.1 * max_radius and rms <= max(0.8, 0.03 * R) and beyond:
        return f"a circle of radius {R:.1f} px at ({cu:.1f}, {cv_:.1f}) runs over the image border"
    # a circle seen at an angle: an ellipse (direct fit) that runs over the border
    box = cv2.fitEllipseDirect(pts.astype(np.float32)) if len(pts) >= 12 else None
    if box is None or not (np.isfinite(box[0]).all() and np.isfinite(box[1]).all() and min(box[1]) > 0):
        return ""
    eu, ev, M = _rotated_rect_ellipse(box, grow=0.5)
    rms = float(np.sqrt(np.mean((_distance(pts[:, 0] - eu, pts[:, 1] - ev, M) + 0.5) ** 2)))
    r_eq, ratio, _ = ellipse_shape(*_ellipse_params(M))
    Mi = np.linalg.inv(M)
    ru, rv = math.sqrt(Mi[0, 0]), math.sqrt(Mi[1, 1])          # its reach along u and v
    beyond = eu - ru < -0.5 or ev - rv < -0.5 or eu + ru > w - 0.5 or ev + rv > h - 0.5
    # and the dark region is the ellipse's part in the image (an ellipse also fits the edge of
    # many a blob of conveyor texture at the border, reaching far beyond it)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = _distance(xx - eu, yy - ev, M) <= 0
    spot = lab == k
    overlap = float((inside & spot).sum() / max((inside | spot).sum(), 1))
    if (ratio >= min_axis_ratio and 0.7 * min_radius <= r_eq <= 1.1 * max_radius and rms <= max(0.8, 0.03 * r_eq)
            and beyond and overlap >= 0.85):
        return (f"an ellipse (a circle seen at an angle, axis ratio {ratio:.2f}) of radius {r_eq:.1f} px at "
                f"({eu:.1f}, {ev:.1f}) runs over the image border")
    return ""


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
    R, e1, e2 = _ellipse_params(M)
    r_eq, ratio, _ = ellipse_shape(R, e1, e2)
    if not len(points):
        return 0.0, math.inf
    ex, ey = points[:, 0] - u, points[:, 1] - v
    dev = np.abs(_distance(ex, ey, M) + 0.5)
    # the shortest arcs, at the ends of the major axis, are the minor semi-axis times their angle
    n = int(np.clip(round(2 * math.pi * r_eq * math.sqrt(ratio) / 3), 12, ARC_BINS))    # arcs of >= 3 px
    arc = ((_angle_on(ex, ey, M) + np.pi) / (2 * np.pi) * n).astype(int) % n
    best = np.full(n, np.inf)
    np.minimum.at(best, arc, dev)
    return float(np.mean(best <= _arc_tolerance(r_eq))), float(best.max())


def _examine(work: np.ndarray, c: _Candidate, min_radius: float, max_radius: float,
             min_contrast: float, max_residual: float, outline: np.ndarray | None = None,
             inner: np.ndarray | None = None, min_axis_ratio: float = 0.5) -> Detection:
    """Shape tests and the sub-pixel fit of one candidate (full-resolution ``work`` image).

    ``outline`` (full resolution): inside the strip's filled outline; ``inner``: the same kept
    clear of the strip's blurred edge.  The tests look at the circle's own edge and at the
    strip around it where there is strip: a circle near the strip's end or a long edge has
    conveyor within its window, which says nothing about the circle.  The circle may be seen
    at an angle: every test is about an ellipse (a circle is one).
    """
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
    cu, cv_ = c.u - x0, c.v - y0
    # levels: strip from a ring outside the spot's ellipse (where it shows the strip), circle
    # from its darkest core
    Mc = c.matrix()
    dist = _distance(xx - cu, yy - cv_, Mc)
    ring = (dist >= 4) & (dist <= 4 + max(3.0, 0.4 * c.radius))
    strip_level = float(np.median(roi[ring & clear] if (ring & clear).sum() >= 8 else roi[ring]))
    rho = np.sqrt(np.maximum(Mc[0, 0] * (xx - cu) ** 2 + 2 * Mc[0, 1] * (xx - cu) * (yy - cv_)
                             + Mc[1, 1] * (yy - cv_) ** 2, 0.0))
    core = rho <= max(0.4, 1.5 * math.sqrt(np.linalg.eigvalsh(Mc)[1]))
    disc_level = float(np.median(roi[core]))
    contrast = strip_level - disc_level
    where = f"spot at ({c.u:.0f}, {c.v:.0f})"
    if contrast < min_contrast:
        # a spot dark enough but not at its centre: the visible crescent of a circle whose
        # other part lies under something strip-bright
        dark_part = float(np.percentile(roi[dist <= 0], 10))
        if strip_level - dark_part >= min_contrast:
            return _fail(HIDDEN, f"{where}: dark ({strip_level - dark_part:.0f} grey levels) but not at its "
                                 f"centre (contrast {contrast:.0f} there): part of a circle")
        return _fail(NO_CIRCLE, f"{where}: contrast {contrast:.0f} < {min_contrast:g}")
    # smoothing first keeps sensor noise out of the contour (it would lower the circularity);
    # replicated, not mirrored, at the image border: a mirrored circle close to it would merge
    # with the circle there
    smooth = cv2.GaussianBlur(roi, (0, 0), 1.5, borderType=cv2.BORDER_REPLICATE)
    # the conveyor beyond the strip's edge is dark too: only the strip's outline can hold the circle
    mask = ((smooth < (strip_level + disc_level) / 2) & inside).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    ic, jc = int(round(cv_)), int(round(cu))
    k = lab[ic, jc] if 0 <= ic < hh and 0 <= jc < ww else 0
    if k == 0:
        return _fail(HIDDEN, f"{where}: no dark core at the spot centre")
    # a one-pixel opening drops the spurs of pixels that sit right at the threshold
    comp = cv2.morphologyEx((lab == k).astype(np.uint8), cv2.MORPH_OPEN,
                            cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)))
    x, y, bw, bh_, _ = st[k]
    if (x == 0 and x0 == 0) or (y == 0 and y0 == 0) or (x + bw >= ww and x1 == w) or (y + bh_ >= hh and y1 == h):
        return _fail(CUT, f"{where}: its dark region reaches the image border")
    if x == 0 or y == 0 or x + bw >= ww or y + bh_ >= hh:
        return _fail(HIDDEN, f"{where}: the dark region runs on beyond the circle (a blob beside it?)")
    sm = _shape_measures(comp)
    if sm is None:
        return _fail(NO_CIRCLE, f"{where}: too small")
    radius = sm["radius"]
    if radius < 0.8 * min_radius or radius > 1.2 * max_radius:
        return _fail(NO_CIRCLE, f"{where}: radius {radius:.1f} px outside {min_radius:g}-{max_radius:g}")
    shape_bad = []
    for key, low in SHAPE_LIMITS.items():
        if sm[key] < low:
            shape_bad.append(f"{key.replace('_', ' ')} {sm[key]:.2f} < {low:g}")
    # the outline's own ellipse, fitted robustly: an occluder's part of the outline is left out
    # of it and lies off it (the outline runs through boundary pixel centres: half a pixel in)
    box = _robust_ellipse(sm["points"], _arc_tolerance(radius))
    if box is None:
        return _fail(HIDDEN, f"{where}: its outline is no ellipse (no fit)")
    u1, v1, M1 = _rotated_rect_ellipse(box, grow=0.5)
    seen0, worst0 = _arc_coverage(sm["points"], u1, v1, M1)
    if seen0 < 1.0:
        shape_bad.append(f"its outline follows an ellipse on {100 * seen0:.0f} % of it (worst arc "
                         f"{worst0:.1f} px off)")
    # sixteen sectors of the ring just outside the edge: where the ring shows the strip (inside
    # its outline, clear of its edge), each sector must be strip-bright
    ex1, ey1 = xx - u1, yy - v1
    d1 = _distance(ex1, ey1, M1)
    ring_all = (d1 >= 3) & (d1 <= 3 + max(3.0, 0.3 * radius))
    ring = ring_all & clear
    # (beyond the image border a sector has no pixels at all and is not used either)
    sect_all = ((_angle_on(ex1[ring_all], ey1[ring_all], M1) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    sect = ((_angle_on(ex1[ring], ey1[ring], M1) + np.pi) / (2 * np.pi) * 16).astype(int) % 16
    sums = np.bincount(sect, weights=roi[ring], minlength=16)
    cnt = np.bincount(sect, minlength=16)
    use = cnt >= np.maximum(3, 0.25 * np.bincount(sect_all, minlength=16))
    if use.sum() >= 6:
        means = sums[use] / cnt[use]
        # the light may vary across the ring: compare with a plane through the sector means
        a = ((np.arange(16) + 0.5) / 16 * 2 * np.pi - np.pi)[use]
        A = np.column_stack([np.ones(a.size), np.cos(a), np.sin(a)])
        coef, *_ = np.linalg.lstsq(A, means, rcond=None)
        dev = means - A @ coef
        if dev.min() < -0.15 * contrast:
            shape_bad.append(f"the ring around it is darker on one side ({-dev.min():.0f} grey levels)")
    if shape_bad:
        return _fail(HIDDEN, f"{where}: " + "; ".join(shape_bad))
    ratio0 = ellipse_shape(*_ellipse_params(M1))[1]
    # sub-pixel fit in the band around the edge
    width = 7.0
    fit = _fit_disc(roi, u1, v1, M1, strip_level, disc_level, width, clear)
    if fit.p[5] > 2.2:  # strong blur: widen the band and fit again
        fit = _fit_disc(roi, fit.p[0], fit.p[1], _ellipse_matrix(*fit.p[2:5]), strip_level, disc_level,
                        3.2 * fit.p[5] + 1, clear, s0=fit.p[5])
    p, rms, npx, zmax, dmax = fit.p, fit.rms, fit.n, fit.zmax, fit.dmax
    u, v, R, e1, e2, s, a0, _, _, kk = p
    fitted_contrast = float(a0 * kk)
    ok_fit = np.isfinite(p).all() and R > 0 and math.hypot(e1, e2) < 1
    r_fit, ratio, angle = ellipse_shape(R, e1, e2) if ok_fit else (math.nan, math.nan, math.nan)
    if not (ok_fit and math.hypot(u - u1, v - v1) < 0.5 * radius + 1 and 0.5 * radius < r_fit < 1.5 * radius
            and ratio >= 0.8 * ratio0):
        return _fail(HIDDEN, f"{where}: the disc model does not fit (centre or shape moved too far)")
    # is the circle's whole contour seen: the thresholded spot's outline on the fitted ellipse
    # in every arc (whole circles: worst arc 0.62 px off in 150 renders near the strip's end)
    M = _ellipse_matrix(R, e1, e2)
    seen, worst = _arc_coverage(sm["points"], u, v, M)
    if seen < 1.0:
        return _fail(HIDDEN, f"{where}: its edge follows the fitted ellipse on {100 * seen:.0f} % of the contour "
                             f"(worst arc {worst:.1f} px off)")
    sigma = _noise_sigma(roi)
    limit = math.hypot(max_residual * sigma, 0.03 * fitted_contrast)
    if rms > limit:
        return _fail(HIDDEN, f"{where}: edge not elliptic (fit residual {rms:.1f} > {limit:.1f} grey levels)")
    if zmax > 5.0 and dmax > 0.05 * fitted_contrast:
        return _fail(HIDDEN, f"{where}: the edge departs from the ellipse on one side (mean residual "
                             f"{dmax:.1f} grey levels in a sector, {zmax:.1f} times its noise)")
    z3 = fit.threefold_z / max(sigma, 1e-6)
    if z3 > THREEFOLD_Z and fit.threefold > THREEFOLD * r_fit:
        return _fail(HIDDEN, f"{where}: the edge is no ellipse: a three-fold deformation of {fit.threefold:.2f} px "
                             f"({z3:.0f} times its noise), as an occluder over part of it leaves")
    # a whole ellipse, but too flat to be taken for the circle (the tests above first: a flat
    # remainder of a hidden circle is partly hidden)
    if ratio < min_axis_ratio:
        return _fail(NO_CIRCLE, f"{where}: an ellipse of axis ratio {ratio:.3f} < {min_axis_ratio:g} (a circle "
                                f"seen more than {math.degrees(math.acos(min_axis_ratio)):.0f} degrees off its axis, "
                                "or no circle)")
    return Detection(u=float(u + x0), v=float(v + y0), radius=float(r_fit), contrast=fitted_contrast,
                     circularity=float(sm["circularity"]), axis_ratio=float(ratio), angle=float(angle), status=OK,
                     message=(f"fit of {npx} px: rms residual {rms:.2f} (noise {sigma:.2f}), blur {s:.2f} px, "
                              f"axis ratio {ratio:.3f} at {angle:.0f} deg, "
                              f"contour seen all round (worst arc {worst:.2f} px off), "
                              f"worst edge sector {dmax:.1f} grey levels ({zmax:.1f} sigma), "
                              f"three-fold deformation {fit.threefold:.3f} px ({z3:.1f} sigma); "
                              f"circularity {sm['circularity']:.3f}, convexity {sm['convexity']:.3f}"))


# --------------------------------------------------------------------------- overlay

def draw_detection(image: Any, det: Detection, label: str | None = None) -> np.ndarray:
    """A BGR copy of ``image`` with the detection drawn: circle (or ellipse), centre cross,
    status text."""
    gray = to_gray(image)
    img = cv2.cvtColor(np.clip(gray, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    h, w = gray.shape
    th = max(1, int(round(max(h, w) / 800)))
    colour = (0, 200, 0) if det.ok else (0, 0, 255)
    if det.ok:
        sh = 4  # fixed-point drawing: 1/16 px, and pixel centres at integer coordinates
        c = (int(round(det.u * 16)), int(round(det.v * 16)))
        q = det.axis_ratio if np.isfinite(det.axis_ratio) and det.axis_ratio > 0 else 1.0
        axes = (int(round(det.radius / math.sqrt(q) * 16)), int(round(det.radius * math.sqrt(q) * 16)))
        angle = det.angle if np.isfinite(det.angle) else 0.0
        cv2.ellipse(img, c, axes, angle, 0, 360, colour, th, cv2.LINE_AA, sh)
        arm = int(round(max(det.radius * 0.6, 4) * 16))
        cv2.line(img, (c[0] - arm, c[1]), (c[0] + arm, c[1]), colour, th, cv2.LINE_AA, sh)
        cv2.line(img, (c[0], c[1] - arm), (c[0], c[1] + arm), colour, th, cv2.LINE_AA, sh)
        text = f"ok  u={det.u:.2f} v={det.v:.2f} r={det.radius:.1f}"
    else:
        text = det.status
    if label:
        text = f"{label}: {text}"
    # the text once, on a dark box: a thicker copy underneath as an outline is wider than the
    # text (Hershey glyphs advance with the thickness) and ran out of register with it
    box = label_box(text, th)
    cv2.rectangle(img, box[:2], box[2:], (0, 0, 0), cv2.FILLED)
    cv2.putText(img, text, label_origin(th), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * th, colour, th, cv2.LINE_AA)
    return img


def label_origin(th: int) -> tuple[int, int]:
    """Where :func:`draw_detection` puts its label's baseline (x, y), for a line thickness ``th``."""
    return 8, int(22 * th)


def label_box(text: str, th: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the dark box behind :func:`draw_detection`'s label ``text``."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * th, th)
    x, y = label_origin(th)
    pad = 3 * th
    return x - pad, y - h - pad, x + w + pad, y + base + pad
