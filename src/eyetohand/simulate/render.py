"""Rendered images of the paper's calibration target, with known truth.

The target (paper, section V) is a long bright metal strip carrying one solid
dark circle.  :func:`render_target` draws it at a given pose on a plain or
textured conveyor, then applies what a real cell does to an image: uneven
lighting (a linear gradient and vignetting), optical blur and sensor noise.
It returns the image and a ``truth`` dict with the exact centre.

Pixel convention (``docs/conventions.md``): ``(0, 0)`` is the centre of the
top-left pixel, ``u`` right, ``v`` down; pixel ``[row, col]`` spans
``u = col - 0.5 .. col + 0.5``.

Why the centre is exact
-----------------------
The disc is anti-aliased by supersampling every pixel with an ``n x n`` grid
of sub-samples placed symmetrically about the pixel centre.  The rendered
value of a pixel is then a sample, at the pixel centre, of the disc convolved
with a point-symmetric comb; lighting is applied before the blur (as optics
do) and the Gaussian blur is symmetric too, so the noise-free image of the
disc is a sampling of a function that is point-symmetric about exactly the
given ``(u, v)``.  No rounding or half-pixel shift enters.

The same holds for a circle seen at an angle: its image is an ellipse
(:func:`target_ellipse`), in a distant view centred on ``center``, under
perspective (``focal``) centred at the conic's centre, which is not the image
of the circle's centre (``truth`` gives both).  Sub-samples are tested against
the image conic, which is point-symmetric about its centre.

The strip and the occluder use a one-pixel linear ramp of the signed
distance (exact area coverage for axis-aligned edges, within a few percent
otherwise); their edges carry no truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..core.errors import InputError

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


def _check(scene: Scene) -> None:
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


def _texture(scene: Scene, rng: np.random.Generator, level: float) -> np.ndarray:
    h, w = scene.shape
    img = np.full((h, w), level, np.float32)
    if scene.background == "plain" or scene.texture == 0:
        return img
    noise = rng.standard_normal((h, w)).astype(np.float32)
    s = max(float(scene.texture_scale), 0.3)
    noise = cv2.GaussianBlur(noise, (0, 0), s, borderType=cv2.BORDER_REFLECT)
    noise *= 1.0 / max(float(noise.std()), 1e-6)
    if scene.background == "noise":
        return img + scene.texture * noise
    # belt: stripes across the belt plus a weaker noise weave
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    a = np.deg2rad(scene.belt_angle)
    phase = (u * np.cos(a) + v * np.sin(a)) * (2 * np.pi / scene.belt_period)
    stripes = np.sign(np.sin(phase)) * 0.8 + 0.2 * np.sin(3 * phase)
    return img + scene.texture * (0.8 * stripes + 0.5 * noise).astype(np.float32)


def _ramp(sd: np.ndarray) -> np.ndarray:
    """Coverage from a signed distance (negative inside), one-pixel linear ramp."""
    return np.clip(0.5 - sd, 0.0, 1.0).astype(np.float32)


def _rect_sd(u: np.ndarray, v: np.ndarray, c: tuple[float, float], angle: float, length: float,
             width: float) -> np.ndarray:
    a = np.deg2rad(angle)
    du, dv = u - c[0], v - c[1]
    qx = np.abs(du * np.cos(a) + dv * np.sin(a)) - length / 2
    qy = np.abs(-du * np.sin(a) + dv * np.cos(a)) - width / 2
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    return outside + np.minimum(np.maximum(qx, qy), 0)


def disc_coverage(shape: tuple[int, int], center: tuple[float, float], radius: float,
                  supersample: int = 8) -> np.ndarray:
    """Fraction of every pixel covered by a disc, by symmetric supersampling.

    Parameters
    ----------
    shape : (int, int)
        ``(height, width)``.
    center : (float, float)
        Disc centre ``(u, v)`` in the pixel-centre convention.
    radius : float
    supersample : int
        ``n``: each pixel is sampled on an ``n x n`` grid at offsets
        ``(k + 0.5) / n - 0.5``, symmetric about the pixel centre.

    Returns
    -------
    (H, W) ndarray of float32 in [0, 1]
    """
    h, w = shape
    out = np.zeros((h, w), np.float32)
    cu, cv_ = center
    r = float(radius)
    c0, c1 = max(int(np.floor(cu - r - 1)), 0), min(int(np.ceil(cu + r + 1)) + 1, w)
    r0, r1 = max(int(np.floor(cv_ - r - 1)), 0), min(int(np.ceil(cv_ + r + 1)) + 1, h)
    if c0 >= c1 or r0 >= r1:
        return out
    n = int(supersample)
    off = (np.arange(n) + 0.5) / n - 0.5
    du = (np.arange(c0, c1)[:, None] + off[None, :]).ravel() - cu      # (cols*n,)
    dv = (np.arange(r0, r1)[:, None] + off[None, :]).ravel() - cv_     # (rows*n,)
    inside = (dv[:, None] ** 2 + du[None, :] ** 2) <= r * r
    cov = inside.reshape(r1 - r0, n, c1 - c0, n).mean(axis=(1, 3))
    out[r0:r1, c0:c1] = cov
    return out


def plane_to_image(scene: Scene, center: tuple[float, float] | None = None) -> np.ndarray:
    """(3, 3) homography from the circle's plane (origin at the circle's centre, unit: the
    scene's ``radius`` unit) to the image, for the circle at ``center`` (default: the scene's).

    Distant view (``focal`` None): the affine map taking the circle to the ellipse with
    semi-axis ``radius`` along ``ellipse_angle`` and ``radius * axis_ratio`` across.
    Perspective: ``K [e1 e2 P0]``, the plane through ``P0 = (u - cx, v - cy, f)`` tilted by
    ``acos(axis_ratio)`` about the image direction ``ellipse_angle``.
    """
    cu, cv_ = map(float, scene.center if center is None else center)
    phi = np.deg2rad(scene.ellipse_angle)
    a = np.array([np.cos(phi), np.sin(phi)])
    b = np.array([-np.sin(phi), np.cos(phi)])
    q = float(scene.axis_ratio)
    if scene.focal is None:
        return np.array([[a[0], q * b[0], cu], [a[1], q * b[1], cv_], [0.0, 0.0, 1.0]])
    h, w = scene.shape
    f = float(scene.focal)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    sin_t = np.sqrt(max(1.0 - q * q, 0.0))
    e1, e2 = np.array([a[0], a[1], 0.0]), np.array([q * b[0], q * b[1], sin_t])
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return K @ np.column_stack([e1, e2, [cu - cx, cv_ - cy, f]])


def target_ellipse(scene: Scene, center: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The image of the scene's circle (at ``center``, default the scene's): ``(c, M)``, the
    ellipse ``(p - c)^T M (p - c) <= 1`` in pixels.  ``c`` is the exact centre of the image
    ellipse: ``center`` itself in a distant view, not under perspective (the image conic
    ``H^-T diag(1, 1, -r^2) H^-1``'s centre)."""
    cu, cv_ = map(float, scene.center if center is None else center)
    r = float(scene.radius)
    H = plane_to_image(scene, (cu, cv_))
    if scene.focal is None:
        L = H[:2, :2] * r                       # unit circle -> ellipse about (u, v)
        Li = np.linalg.inv(L)
        return np.array([cu, cv_]), Li.T @ Li
    return image_ellipse(H, r)


def image_ellipse(H: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The image ``(c, M)`` (the ellipse ``(p - c)^T M (p - c) <= 1``) of the circle of
    ``radius`` about the origin of a plane that the (3, 3) homography ``H`` maps to the image:
    the conic ``H^-T diag(1, 1, -r^2) H^-1``.  Its centre ``c`` is not the image of the circle's
    centre ``H (0, 0, 1)`` unless the plane is seen face on (or ``H`` is affine)."""
    r = float(radius)
    Hi = np.linalg.inv(H)
    Q = Hi.T @ np.diag([1.0, 1.0, -r * r]) @ Hi
    A, bq = Q[:2, :2], Q[:2, 2]
    c = -np.linalg.solve(A, bq)
    k = float(Q[2, 2] + bq @ c)
    M = A / -k
    if not (np.linalg.eigvalsh(M) > 0).all():
        raise InputError("the tilted circle reaches the camera's horizon: its image is no ellipse")
    return c, M


def ellipse_axes(M: np.ndarray) -> tuple[float, float, float]:
    """Semi-axes ``(major, minor)`` (px) and the major axis' direction (degrees, 0-180, from
    ``+u`` towards ``+v``) of the ellipse ``q^T M q <= 1``."""
    lam, vec = np.linalg.eigh(M)
    major, minor = 1.0 / np.sqrt(lam[0]), 1.0 / np.sqrt(lam[1])
    return float(major), float(minor), float(np.rad2deg(np.arctan2(vec[1, 0], vec[0, 0])) % 180.0)


def support(M: np.ndarray, n: np.ndarray) -> float:
    """How far the ellipse ``q^T M q <= 1`` reaches from its centre along the unit vector ``n``."""
    return float(np.sqrt(n @ np.linalg.solve(M, n)))


def _grid(c: np.ndarray, half: tuple[float, float], supersample: int, shape: tuple[int, int] | None = None
          ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray]:
    """The box of pixels within ``half`` (u, v) of ``c`` (+1 px; cut to the image ``shape`` if
    given), and its symmetric sub-sample offsets from ``c``: ``(c0, c1, r0, r1), du (cols * n,),
    dv (rows * n,)``."""
    c0, c1 = int(np.floor(c[0] - half[0] - 1)), int(np.ceil(c[0] + half[0] + 1)) + 1
    r0, r1 = int(np.floor(c[1] - half[1] - 1)), int(np.ceil(c[1] + half[1] + 1)) + 1
    if shape is not None:
        c0, c1, r0, r1 = max(c0, 0), min(c1, shape[1]), max(r0, 0), min(r1, shape[0])
    n = int(supersample)
    off = (np.arange(n) + 0.5) / n - 0.5
    du = (np.arange(c0, max(c1, c0))[:, None] + off[None, :]).ravel() - c[0]
    dv = (np.arange(r0, max(r1, r0))[:, None] + off[None, :]).ravel() - c[1]
    return (c0, c1, r0, r1), du, dv


def ellipse_coverage(shape: tuple[int, int], c: np.ndarray, M: np.ndarray, supersample: int = 8) -> np.ndarray:
    """Fraction of every pixel covered by the ellipse ``(p - c)^T M (p - c) <= 1``, by the
    symmetric supersampling of :func:`disc_coverage`: a sampling of a function point-symmetric
    about exactly ``c``.  Returns (H, W) float32 in [0, 1]."""
    out = np.zeros(shape, np.float32)
    Mi = np.linalg.inv(M)
    (c0, c1, r0, r1), du, dv = _grid(np.asarray(c, float), (np.sqrt(Mi[0, 0]), np.sqrt(Mi[1, 1])), supersample,
                                     shape)
    if c0 >= c1 or r0 >= r1:
        return out
    n = int(supersample)
    inside = (M[0, 0] * du[None, :] ** 2 + 2 * M[0, 1] * du[None, :] * dv[:, None]
              + M[1, 1] * dv[:, None] ** 2) <= 1.0
    out[r0:r1, c0:c1] = inside.reshape(r1 - r0, n, c1 - c0, n).mean(axis=(1, 3))
    return out


def _occluder_inside(oc: dict[str, Any], u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Whether the points ``(u, v)`` lie under the occluder (exact geometry, no ramp)."""
    if oc.get("kind", "disc") == "bar":
        return _rect_sd(u, v, oc["center"], float(oc["angle"]), float(oc["length"]), float(oc["width"])) <= 0
    return np.hypot(u - oc["center"][0], v - oc["center"][1]) <= float(oc["radius"])


def _circle_only(scene: Scene) -> bool:
    """The scene's circle is a circle in the image (drawn as before ellipses existed)."""
    return scene.axis_ratio == 1.0 and scene.focal is None


def covered_area(scene: Scene, supersample: int = 8) -> float:
    """Fraction of the image of the scene's circle (disc or ellipse) under its occluder: the
    exact lens area (:func:`covered_fraction`) for a disc over a circle, else counted on
    ``supersample`` x ``supersample`` sub-samples per pixel."""
    oc = scene.occluder
    if not oc or scene.center is None:
        return 0.0
    if _circle_only(scene) and oc.get("kind", "disc") == "disc":
        d = float(np.hypot(oc["center"][0] - scene.center[0], oc["center"][1] - scene.center[1]))
        return covered_fraction(float(scene.radius), d, float(oc["radius"]))
    c, M = target_ellipse(scene)
    Mi = np.linalg.inv(M)
    _, du, dv = _grid(c, (np.sqrt(Mi[0, 0]), np.sqrt(Mi[1, 1])), supersample)   # not cut to the image
    inside = (M[0, 0] * du[None, :] ** 2 + 2 * M[0, 1] * du[None, :] * dv[:, None]
              + M[1, 1] * dv[:, None] ** 2) <= 1.0
    uu, vv = np.broadcast_to(du[None, :] + c[0], inside.shape), np.broadcast_to(dv[:, None] + c[1], inside.shape)
    under = _occluder_inside(oc, uu[inside], vv[inside])
    return float(under.mean()) if under.size else 0.0


def _light(scene: Scene) -> np.ndarray:
    h, w = scene.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    a = np.deg2rad(scene.gradient_angle)
    t = u * np.cos(a) + v * np.sin(a)
    t = (t - t.min()) / max(float(t.max() - t.min()), 1.0)
    gain = 1.0 - scene.gradient * t
    if scene.vignetting:
        rho2 = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
        gain = gain * (1.0 - scene.vignetting * rho2)
    return gain.astype(np.float32)


def render_target(scene: Scene | None = None, seed: int | np.random.Generator | None = 0,
                  color: bool = False, **changes: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """Render the calibration target.

    Parameters
    ----------
    scene : Scene, optional
        What to draw; keyword ``changes`` override its fields
        (``render_target(center=(100.5, 80.25), radius=9, blur=1.5)``).
    seed : int or numpy.random.Generator, optional
        Seed of the texture and the noise.
    color : bool
        Return a BGR image (a slightly tinted grey scene) instead of grayscale.

    Returns
    -------
    image : (H, W) or (H, W, 3) ndarray of uint8
    truth : dict
        ``u, v, radius`` (exact), ``shape``, ``polarity``, ``flags`` (``circle``,
        ``on_image`` (the whole disc inside the image), ``cut_by_border``,
        ``occluded``, ``second_circle``, ``strip``) and ``expected``: the status
        a correct detector reports (``"ok"`` or its reason).  A circle drawn as an
        ellipse adds ``axis_ratio`` (minor over major), ``ellipse_angle`` (the major
        axis, degrees 0-180), ``semi_axes`` and ``circle_u, circle_v`` (the image of
        the circle's centre, the scene's ``center``); ``u, v`` are then the exact
        centre of the image ellipse, which differs from ``circle_u, circle_v`` under
        perspective.  ``covered``: the fraction of the ellipse under the occluder.
    """
    scene = Scene() if scene is None else scene
    if changes:
        scene = Scene(**{**scene.__dict__, **changes})
    _check(scene)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    h, w = scene.shape
    s_level, c_level, b_level = scene.levels()
    img = _texture(scene, rng, b_level)
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    r = float(scene.radius)
    if scene.strip:
        sc = scene.strip_center or scene.center or ((w - 1) / 2, (h - 1) / 2)
        length = scene.strip_length if scene.strip_length is not None else 12 * r
        width = scene.strip_width if scene.strip_width is not None else 2 * r + 2 * max(r, 10.0)
        a = _ramp(_rect_sd(u, v, sc, scene.strip_angle, length, width))
        img = img * (1 - a) + s_level * a
    centers = [c for c in (scene.center, scene.second_center) if c is not None]
    for c in centers:
        if _circle_only(scene):
            cov = disc_coverage(scene.shape, c, r, scene.supersample)
        else:
            cov = ellipse_coverage(scene.shape, *target_ellipse(scene, c), supersample=scene.supersample)
        img = img * (1 - cov) + c_level * cov
    if scene.occluder:
        oc = scene.occluder
        if oc.get("kind", "disc") == "bar":
            a = _ramp(_rect_sd(u, v, oc["center"], float(oc["angle"]), float(oc["length"]), float(oc["width"])))
        else:
            a = _ramp(np.hypot(u - oc["center"][0], v - oc["center"][1]) - float(oc["radius"]))
        img = img * (1 - a) + float(oc.get("level", 20.0)) * a
    if scene.gradient or scene.vignetting:
        img = img * _light(scene)
    if scene.blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(scene.blur), borderType=cv2.BORDER_REFLECT)
    if scene.noise > 0:
        img = img + rng.standard_normal(img.shape).astype(np.float32) * np.float32(scene.noise)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if color:
        out = cv2.cvtColor(out, cv2.COLOR_GRAY2BGR)
        tint = np.array([0.97, 1.0, 1.03], np.float32)
        out = np.clip(np.rint(out * tint), 0, 255).astype(np.uint8)
    return out, _truth(scene)


def _truth(scene: Scene) -> dict[str, Any]:
    h, w = scene.shape
    r = float(scene.radius)
    flags: dict[str, Any] = {"circle": scene.center is not None, "strip": bool(scene.strip),
                             "occluded": False, "second_circle": scene.second_center is not None}
    truth: dict[str, Any] = {"shape": [int(h), int(w)], "radius": r, "polarity": scene.polarity,
                             "blur": scene.blur, "noise": scene.noise, "flags": flags}
    if scene.center is not None:
        cu, cv_ = map(float, scene.center)
        ru = rv = r
        if not _circle_only(scene):
            # the exact centre of the image ellipse; the image of the circle's centre is
            # (circle_u, circle_v), away from it under perspective
            c, M = target_ellipse(scene)
            major, minor, angle = ellipse_axes(M)
            truth["circle_u"], truth["circle_v"] = cu, cv_
            cu, cv_ = float(c[0]), float(c[1])
            truth.update(axis_ratio=minor / major, ellipse_angle=angle, semi_axes=[major, minor])
            Mi = np.linalg.inv(M)
            ru, rv = float(np.sqrt(Mi[0, 0])), float(np.sqrt(Mi[1, 1]))
        truth["u"], truth["v"] = cu, cv_
        # the image covers u, v in [-0.5, w - 0.5] x [-0.5, h - 0.5]
        flags["on_image"] = bool(cu - ru >= -0.5 and cv_ - rv >= -0.5 and cu + ru <= w - 0.5 and cv_ + rv <= h - 0.5)
        flags["cut_by_border"] = not flags["on_image"]
        if scene.occluder:
            oc = scene.occluder
            if _circle_only(scene) and oc.get("kind", "disc") == "disc":
                d = float(np.hypot(oc["center"][0] - cu, oc["center"][1] - cv_))
                flags["occluded"] = bool(d < r + float(oc["radius"]))
            else:
                truth["covered"] = covered_area(scene)
                flags["occluded"] = truth["covered"] > 0
    if scene.center is None:
        expected = "no circle on the strip" if scene.strip else "no target"
    elif flags["second_circle"]:
        expected = "two candidate circles"
    elif flags["cut_by_border"]:
        expected = "circle cut by the image border"
    elif flags["occluded"]:
        expected = "circle partly hidden"
    else:
        expected = "ok"
    truth["expected"] = expected
    return truth


# --------------------------------------------------------------------------- random sets

#: condition sets used by tests and benchmarks: name -> ranges (lo, hi) drawn uniformly
CONDITIONS: dict[str, dict[str, Any]] = {
    "clean": {"radius": (7.0, 30.0), "blur": (0.6, 1.0), "noise": (0.0, 2.0), "gradient": (0.0, 0.1),
              "vignetting": (0.0, 0.0), "texture": (0.0, 0.0), "backgrounds": ("plain",)},
    "hard": {"radius": (7.0, 14.0), "blur": (1.2, 2.0), "noise": (5.0, 9.0), "gradient": (0.3, 0.6),
             "vignetting": (0.0, 0.3), "texture": (10.0, 25.0), "backgrounds": ("noise", "belt", "plain")},
}


def random_scene(rng: np.random.Generator, condition: str = "clean", shape: tuple[int, int] = (480, 640),
                 **fixed: Any) -> Scene:
    """A random target scene from a condition set of :data:`CONDITIONS`.

    The circle centre is uniform in the image (sub-pixel, whole disc and a
    margin inside), the strip at a random angle; ``fixed`` fields override
    the draw (``radius=10``).
    """
    if condition not in CONDITIONS:
        raise InputError(f"unknown condition {condition!r}; use one of {', '.join(CONDITIONS)}")
    c = CONDITIONS[condition]
    h, w = shape

    def draw(key: str) -> float:
        lo, hi = c[key]
        return float(rng.uniform(lo, hi)) if hi > lo else float(lo)

    radius = float(fixed.pop("radius", draw("radius")))
    # (a circle drawn as an ellipse stretched across reaches further than its radius)
    margin = radius * max(1.0, float(fixed.get("axis_ratio", 1.0))) + 4 * c["blur"][1] + 6
    sc = Scene(
        shape=(h, w), radius=radius,
        center=(float(rng.uniform(margin, w - 1 - margin)), float(rng.uniform(margin, h - 1 - margin))),
        strip_angle=float(rng.uniform(0, 180)),
        blur=draw("blur"), noise=draw("noise"), gradient=draw("gradient"),
        gradient_angle=float(rng.uniform(0, 360)), vignetting=draw("vignetting"),
        background=str(rng.choice(c["backgrounds"])), texture=draw("texture"),
        belt_angle=float(rng.uniform(0, 180)), belt_period=float(rng.uniform(12, 40)),
    )
    for k, val in fixed.items():
        setattr(sc, k, val)
    return sc


def negative_scene(reason: str, rng: np.random.Generator, condition: str = "clean",
                   shape: tuple[int, int] = (480, 640), **fixed: Any) -> Scene:
    """A scene a detector must reject with ``reason`` (one of the detector's reasons)."""
    sc = random_scene(rng, condition, shape, **fixed)
    r = sc.radius
    h, w = shape
    if reason == "no target":
        sc.center, sc.strip = None, False
    elif reason == "no circle on the strip":
        sc.strip_center, sc.center = sc.center, None
    elif reason == "circle cut by the image border":
        side = int(rng.integers(4))
        f = float(rng.uniform(-0.5, 0.5))        # centre from half outside to half inside
        cu, cv_ = sc.center
        if side == 0:
            cu = -0.5 + f * r
        elif side == 1:
            cu = w - 0.5 - f * r
        elif side == 2:
            cv_ = -0.5 + f * r
        else:
            cv_ = h - 0.5 - f * r
        sc.center = (cu, cv_)
        sc.strip_angle = 0.0 if side < 2 else 90.0   # the strip leaves the image there too
    elif reason == "circle partly hidden":
        ang = float(rng.uniform(0, 2 * np.pi))
        orad = float(rng.uniform(0.5, 0.9)) * r
        d = r + orad * float(rng.uniform(-0.3, 0.3))    # hides 20 to 50 % of the edge region
        dark = bool(rng.integers(2))
        s_level, c_level, _ = sc.levels()
        sc.occluder = {"center": (sc.center[0] + d * np.cos(ang), sc.center[1] + d * np.sin(ang)),
                       "radius": orad, "level": 15.0 if dark else min(s_level + 20, 250.0)}
        if sc.polarity == "bright":
            sc.occluder["level"] = 240.0 if dark else 30.0
    elif reason == "two candidate circles":
        a = np.deg2rad(sc.strip_angle)
        half = 1.75 * r * np.array([np.cos(a), np.sin(a)])
        m = r + 10
        # keep both circles inside: move the pair's midpoint into the allowed box
        lo = np.abs(half) + m
        hi = np.array([w - 1, h - 1]) - np.abs(half) - m
        mid = np.clip(np.asarray(sc.center), lo, np.maximum(lo, hi))
        sc.strip_center = (float(mid[0]), float(mid[1]))
        sc.strip_length = 14 * r
        sc.center = (float(mid[0] - half[0]), float(mid[1] - half[1]))
        sc.second_center = (float(mid[0] + half[0]), float(mid[1] + half[1]))
    else:
        raise InputError(f"unknown negative case {reason!r}")
    return sc


# --------------------------------------------------------------------------- the target as it is held

def strip_end_scene(rng: np.random.Generator, shape: tuple[int, int] = (480, 640), beyond: float | None = None,
                    beside: float | None = None, **fixed: Any) -> Scene:
    """A whole circle where the paper's target carries it: near one end of the strip, often
    near one of its long edges, anywhere in the view, the strip at any angle (0-360 degrees).

    Radius 7-30 px; strip beyond the circle along the axis 0.5-2 radii, beside it on the near
    long edge 0.5-1.5 radii (70 % of scenes; else centred across the strip), strip width up to
    two radii more, length 8-16 radii (it may run out of the image); blur 0.5-2 px, noise 0-8
    grey levels, light gradient 0-60 % at any angle, vignetting 0-40 %, plain, noise or belt
    conveyor with texture sigma 0-20.  The whole disc stays at least ``radius + 3 blur + 4`` px
    inside the image.  ``beyond`` and ``beside`` (in radii) fix the strip past the circle and
    beside it (``beside`` then always on one long edge); ``fixed`` fields override the draw
    after it (``radius=9``, ``strip_angle=30``, ``blur=2``; the strip is placed for them).
    A circle seen at an angle (``axis_ratio``, ``ellipse_angle``, ``focal`` in ``fixed``) gets
    the same margins beyond and beside its image (the ellipse's reach along and across the
    strip), and a strip wide enough for it.
    """
    h, w = shape
    r = float(fixed.get("radius", rng.uniform(7.0, 30.0)))
    blur = float(rng.uniform(0.5, 2.0))
    noise = float(rng.uniform(0.0, 8.0))
    angle = float(fixed.get("strip_angle", rng.uniform(0.0, 360.0)))
    at_edge = beside is not None
    beyond_r = float(rng.uniform(0.5, 2.0)) if beyond is None else float(beyond)
    beside_r = float(rng.uniform(0.5, 1.5)) if beside is None else float(beside)
    beyond, beside = beyond_r * r, beside_r * r           # strip past the circle / beside it
    width = float(rng.uniform(2 * r + 2 * beside, 4 * r + 2 * beside))
    length = float(rng.uniform(8.0, 16.0)) * r
    m = r * max(1.0, float(fixed.get("axis_ratio", 1.0))) + 3 * float(fixed.get("blur", blur)) + 4
    cu, cv_ = float(rng.uniform(m, w - 1 - m)), float(rng.uniform(m, h - 1 - m))
    on_edge = rng.random() < 0.7 or at_edge
    side = int(rng.choice([-1, 1])) if on_edge else 0
    sc = Scene(shape=(h, w), center=(cu, cv_), radius=r, strip_angle=angle, strip_length=length,
               strip_width=width, blur=blur, noise=noise, gradient=float(rng.uniform(0.0, 0.6)),
               gradient_angle=float(rng.uniform(0.0, 360.0)), vignetting=float(rng.uniform(0.0, 0.4)),
               background=str(rng.choice(BACKGROUNDS)), texture=float(rng.uniform(0.0, 20.0)),
               belt_angle=float(rng.uniform(0.0, 180.0)), belt_period=float(rng.uniform(12.0, 40.0)))
    for k, val in fixed.items():
        setattr(sc, k, val)
    # the strip's centre behind the circle along the axis, and off it across towards the far edge
    a = np.deg2rad(sc.strip_angle)
    r = float(sc.radius)
    reach_along = reach_across = r          # how far the circle's image reaches along / across the strip
    if not _circle_only(sc):
        c, M = target_ellipse(sc)
        t = np.array([np.cos(a), np.sin(a)])
        m_ = np.array([-np.sin(a), np.cos(a)]) * (side or 1)
        off = c - np.asarray(sc.center, float)
        reach_along = support(M, t) + float(off @ t)
        reach_across = support(M, m_) + float(off @ m_)
        if "strip_width" not in fixed:
            sc.strip_width = max(sc.strip_width, 2 * (support(M, m_) + abs(float(off @ m_)) + beside))
    along = sc.strip_length / 2 - reach_along - beyond
    across = side * (sc.strip_width / 2 - reach_across - beside)
    cu, cv_ = sc.center
    sc.strip_center = (float(cu - along * np.cos(a) + across * np.sin(a)),
                       float(cv_ - along * np.sin(a) - across * np.cos(a)))
    return sc


def covered_fraction(r: float, d: float, r_occ: float) -> float:
    """Fraction of a disc of radius ``r`` covered by a disc of radius ``r_occ`` whose centre
    is ``d`` away (the area of the two discs' lens over the first disc's area)."""
    if d >= r + r_occ:
        return 0.0
    if d <= abs(r_occ - r):
        return min(r, r_occ) ** 2 / r ** 2
    c1 = np.clip((d * d + r * r - r_occ * r_occ) / (2 * d * r), -1.0, 1.0)
    c2 = np.clip((d * d + r_occ * r_occ - r * r) / (2 * d * r_occ), -1.0, 1.0)
    k = max((-d + r + r_occ) * (d + r - r_occ) * (d - r + r_occ) * (d + r + r_occ), 0.0)
    lens = r * r * np.arccos(c1) + r_occ * r_occ * np.arccos(c2) - 0.5 * np.sqrt(k)
    return float(lens / (np.pi * r * r))


def segment_fraction(t: float) -> float:
    """Fraction of a unit disc beyond a chord at signed distance ``t`` (-1..1) from its centre."""
    t = float(np.clip(t, -1.0, 1.0))
    return float((np.arccos(t) - t * np.sqrt(1.0 - t * t)) / np.pi)


def _bisect(fraction_at: Any, lo: float, hi: float, fraction: float) -> float:
    """The distance in ``lo..hi`` at which ``fraction_at`` (decreasing) gives ``fraction``."""
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if fraction_at(mid) > fraction else (lo, mid)
    return (lo + hi) / 2


def hide_circle(scene: Scene, fraction: float, rng: np.random.Generator, dark: bool | None = None,
                kind: str = "disc") -> Scene:
    """``scene`` with an occluder over ``fraction`` (0-0.9) of the circle's image (a disc or an
    ellipse), from a random side: dark (grey 15, or 240 for a bright circle) or strip-bright
    (230, or 30).

    ``kind="disc"``: an occluder disc of radius 0.7-1.4 circle radii (1.0-1.6 from a fraction of
    one half up, so that it covers the fraction while crossing the circle's edge, never inside
    it; for an ellipse the radii are those of the equal-area circle); its distance is solved for
    the fraction (:func:`covered_fraction` for a circle, :func:`covered_area` for an ellipse,
    bisection).  ``kind="bar"``: a straight edge, a bar 6-12 radii long and 2.2-4 times the
    ellipse's reach across it wide, whose edge cuts the fraction off as a segment (exact: an
    ellipse's segment is an affine image of a disc's, :func:`segment_fraction`).
    """
    if not 0 < fraction < 0.9:
        raise InputError(f"`fraction` must be between 0 and 0.9; got {fraction}")
    if scene.center is None:
        raise InputError("the scene has no circle to hide")
    if kind not in OCCLUDERS:
        raise InputError(f"`kind` must be one of {', '.join(OCCLUDERS)}; got {kind!r}")
    r = float(scene.radius)
    out = Scene(**scene.__dict__)
    if kind == "bar":
        c, M = target_ellipse(scene)
        width_f, length_f = float(rng.uniform(2.2, 4.0)), float(rng.uniform(6.0, 12.0))
        ang = float(rng.uniform(0.0, 2 * np.pi))
        n = np.array([np.cos(ang), np.sin(ang)])
        reach = support(M, n)
        # the chord at t (in units of the reach) leaves the fraction beyond it (decreasing in t)
        t = _bisect(lambda x: segment_fraction(x), -1.0, 1.0, fraction)
        bar_w = width_f * reach
        mid = c + (t * reach + bar_w / 2) * n
        out.occluder = {"kind": "bar", "center": (float(mid[0]), float(mid[1])), "angle": float(np.rad2deg(ang)) + 90.0,
                        "length": length_f * max(r, r * scene.axis_ratio), "width": bar_w}
    else:
        c, M = (np.asarray(scene.center, float), None) if _circle_only(scene) else target_ellipse(scene)
        r_eq = r if M is None else float(np.linalg.det(M) ** -0.25)
        r_occ = float(rng.uniform(1.0, 1.6) if fraction >= 0.5 else rng.uniform(0.7, 1.4)) * r_eq
        if M is None:
            lo, hi = abs(r_occ - r), r + r_occ
            d = _bisect(lambda x: covered_fraction(r, x, r_occ), lo, hi, fraction)
            ang = float(rng.uniform(0.0, 2 * np.pi))
        else:
            ang = float(rng.uniform(0.0, 2 * np.pi))
            n = np.array([np.cos(ang), np.sin(ang)])
            probe = Scene(**scene.__dict__)

            def at(x: float) -> float:
                probe.occluder = {"center": (float(c[0] + x * n[0]), float(c[1] + x * n[1])), "radius": r_occ}
                return covered_area(probe, supersample=6)

            d = _bisect(at, 0.0, support(M, n) + r_occ, fraction)
        out.occluder = {"center": (float(c[0] + d * np.cos(ang)), float(c[1] + d * np.sin(ang))), "radius": r_occ}
    dark = bool(rng.integers(2)) if dark is None else bool(dark)
    out.occluder["level"] = (15.0 if dark else 230.0) if scene.polarity == "dark" else (240.0 if dark else 30.0)
    return out
