"""The scene: everything :func:`~eyetohand.simulate.render.render_target` draws, and its checks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...core.errors import InputError

#: background kinds understood by :func:`render_target`
BACKGROUNDS = ("plain", "noise", "belt")
#: occluder kinds: a disc, or a bar with straight edges
OCCLUDERS = ("disc", "bar")


@dataclass
class Scene:
    """Everything :func:`render_target` draws (all lengths in pixels, levels in grey values 0-255).

    Attributes
    ----------
    shape : (int, int)
        Image ``(height, width)``.
    center : (float, float)
        Circle centre ``(u, v)``; ``None`` draws no circle.
    radius : float
        Circle radius.
    axis_ratio, ellipse_angle : float
        The circle seen at an angle: drawn as an ellipse with semi-axis ``radius`` along
        ``ellipse_angle`` (degrees from ``+u`` towards ``+v``) and ``radius * axis_ratio`` across
        it (a ratio above 1 stretches across; 1: a circle).  A ratio of ``cos t`` is the circle
        on a plane tilted by ``t`` about that direction.
    focal : float, optional
        Perspective: the circle is then the disc of ``radius`` on a plane tilted by
        ``acos(axis_ratio)`` (``axis_ratio <= 1``) about the direction ``ellipse_angle``, its
        centre on the ray through ``center`` at depth ``focal``, seen by a pinhole camera of
        focal length ``focal`` px with its principal point at the image centre.  Its image is
        an ellipse whose centre is not ``center`` (:func:`target_ellipse`).  ``None``: a
        distant (affine) view, the ellipse centred on ``center``.
    strip_center : (float, float), optional
        Strip centre ``(u, v)``; default: the circle centre.  ``strip=False``
        draws no strip.
    strip_angle : float
        Direction of the strip's long axis, degrees from ``+u`` towards ``+v``.
    strip_length, strip_width : float, optional
        Default: ``12 * radius`` and ``2 * radius + 2 * max(radius, 10)``.
    strip_level, circle_level, background_level : float
        Grey levels under full light.
    polarity : {"dark", "bright"}
        ``"bright"`` swaps the default levels: a bright circle on a dark strip.
    background : {"plain", "noise", "belt"}
        Conveyor texture: uniform, seeded low-pass noise, or belt stripes with noise.
    texture : float
        Standard deviation (grey levels) of the texture.
    gradient : float
        Fraction by which the light falls off across the image along
        ``gradient_angle`` (0.4: the far side gets 60 % of the light).
    vignetting : float
        Fraction of light lost in the image corners (quadratic in radius).
    blur : float
        Gaussian blur sigma in pixels (0: none).
    noise : float
        Sensor noise sigma in grey levels.
    occluder : dict, optional
        Something drawn over everything: a disc ``{"center": (u, v), "radius": r, "level": g}``,
        or a bar with straight edges ``{"kind": "bar", "center": (u, v), "angle": a (degrees,
        its long axis), "length": l, "width": w, "level": g}``.
    second_center : (float, float), optional
        Centre of a second circle of the same radius.
    supersample : int
        Sub-samples per pixel side for the circle(s).
    """

    shape: tuple[int, int] = (480, 640)
    center: tuple[float, float] | None = (320.0, 240.0)
    radius: float = 10.0
    axis_ratio: float = 1.0
    ellipse_angle: float = 0.0
    focal: float | None = None
    strip: bool = True
    strip_center: tuple[float, float] | None = None
    strip_angle: float = 0.0
    strip_length: float | None = None
    strip_width: float | None = None
    strip_level: float | None = None
    circle_level: float | None = None
    background_level: float | None = None
    polarity: str = "dark"
    background: str = "plain"
    texture: float = 0.0
    texture_scale: float = 3.0
    belt_period: float = 24.0
    belt_angle: float = 90.0
    gradient: float = 0.0
    gradient_angle: float = 0.0
    vignetting: float = 0.0
    blur: float = 0.0
    noise: float = 0.0
    occluder: dict[str, Any] | None = None
    second_center: tuple[float, float] | None = None
    supersample: int = 8

    def levels(self) -> tuple[float, float, float]:
        """(strip, circle, background) grey levels under full light."""
        if self.polarity == "dark":
            s, c, b = 210.0, 35.0, 80.0
        else:
            s, c, b = 55.0, 225.0, 150.0
        return (s if self.strip_level is None else float(self.strip_level),
                c if self.circle_level is None else float(self.circle_level),
                b if self.background_level is None else float(self.background_level))


def check_scene(scene: Scene) -> None:
    """Refuses a scene that cannot be drawn, naming the field and the problem."""
    h, w = scene.shape
    if int(h) < 16 or int(w) < 16:
        raise InputError(f"`shape` must be at least (16, 16); got {scene.shape}")
    if scene.polarity not in ("dark", "bright"):
        raise InputError(f"`polarity` must be 'dark' or 'bright'; got {scene.polarity!r}")
    if scene.background not in BACKGROUNDS:
        raise InputError(f"`background` must be one of {', '.join(BACKGROUNDS)}; got {scene.background!r}")
    if not scene.radius > 0:
        raise InputError(f"`radius` must be positive; got {scene.radius}")
    if scene.supersample < 1:
        raise InputError(f"`supersample` must be at least 1; got {scene.supersample}")
    for name in ("blur", "noise", "texture", "gradient", "vignetting"):
        val = getattr(scene, name)
        if not (np.isfinite(val) and val >= 0):
            raise InputError(f"`{name}` must be a non-negative number; got {val}")
    if scene.gradient >= 1 or scene.vignetting >= 1:
        raise InputError("`gradient` and `vignetting` must be below 1 (fractions of the light)")
    if not (np.isfinite(scene.axis_ratio) and scene.axis_ratio > 0):
        raise InputError(f"`axis_ratio` must be a positive number; got {scene.axis_ratio}")
    if not np.isfinite(scene.ellipse_angle):
        raise InputError(f"`ellipse_angle` must be a number of degrees; got {scene.ellipse_angle}")
    if scene.focal is not None:
        if not (np.isfinite(scene.focal) and scene.focal > 0):
            raise InputError(f"`focal` must be a positive number of pixels; got {scene.focal}")
        if scene.axis_ratio > 1:
            raise InputError(f"with `focal` (perspective), `axis_ratio` is the cosine of the tilt and at most 1; "
                             f"got {scene.axis_ratio}")
    if scene.occluder and scene.occluder.get("kind", "disc") not in OCCLUDERS:
        raise InputError(f"occluder `kind` must be one of {', '.join(OCCLUDERS)}; got {scene.occluder['kind']!r}")


def circle_only(scene: Scene) -> bool:
    """The scene's circle is a circle in the image (drawn as before ellipses existed)."""
    return scene.axis_ratio == 1.0 and scene.focal is None
