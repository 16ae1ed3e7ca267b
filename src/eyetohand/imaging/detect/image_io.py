"""Reading images: the file's header checked before decoding, and any array to grey levels.

A file is read only if it is a regular file of at most :data:`MAX_IMAGE_BYTES`; the size its
header declares (PNG, JPEG and BMP read here, other formats by Pillow) is checked against
:data:`MAX_PIXELS` before OpenCV decodes it, and PNGs that libpng would refuse with a message of
its own on stderr are refused first.
"""

from __future__ import annotations

import io as _io
import math
import re
import warnings
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ...core.errors import InputError
from ...core.io import read_input_bytes

#: file name extensions read as images (lower case)
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: largest image decoded, pixels (width x height; 50 megapixels: an 8-bit colour image of this
#: size takes 150 MB decoded, and detection a few times that).  The size is read from the file's
#: header before decoding; larger images are refused (``max_pixels`` of :func:`read_image`,
#: ``eyetohand detect --max-megapixels``)
MAX_PIXELS = 50_000_000
#: largest image file read, bytes
MAX_IMAGE_BYTES = 512 * 2 ** 20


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


def noise_sigma(img: np.ndarray) -> float:
    """Robust noise sigma of a float image (median of the absolute Laplacian)."""
    lap = np.abs(cv2.Laplacian(img, cv2.CV_32F, ksize=1)).ravel()
    if lap.size > 40000:  # the median of a regular sample is as good and much faster
        lap = lap[:: lap.size // 40000]
    # the 5-point Laplacian multiplies white-noise variance by 20
    return float(np.median(lap) / 0.6745 / math.sqrt(20.0))

