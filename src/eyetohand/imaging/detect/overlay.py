"""The overlay: a detection drawn on its image (circle or ellipse, centre cross, status)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from .image_io import to_gray
from .record import Detection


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
