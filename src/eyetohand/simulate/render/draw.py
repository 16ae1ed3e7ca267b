"""Drawing the scene: conveyor texture, strip, circle(s), occluder, then what a real cell does to
an image (light fall-off, blur, sensor noise); and the truth a correct detector reports."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .geometry import covered_area, disc_coverage, ellipse_axes, ellipse_coverage, rect_sd, target_ellipse
from .scene import Scene, check_scene, circle_only



def _texture(scene: Scene, rng: np.random.Generator, level: float) -> np.ndarray:
    """The conveyor: ``level`` plus the scene's texture (seeded low-pass noise, or belt stripes)."""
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



def _light(scene: Scene) -> np.ndarray:
    """The light's gain over the image: the linear gradient times the vignetting."""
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
    check_scene(scene)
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
        a = _ramp(rect_sd(u, v, sc, scene.strip_angle, length, width))
        img = img * (1 - a) + s_level * a
    centers = [c for c in (scene.center, scene.second_center) if c is not None]
    for c in centers:
        if circle_only(scene):
            cov = disc_coverage(scene.shape, c, r, scene.supersample)
        else:
            cov = ellipse_coverage(scene.shape, *target_ellipse(scene, c), supersample=scene.supersample)
        img = img * (1 - cov) + c_level * cov
    if scene.occluder:
        oc = scene.occluder
        if oc.get("kind", "disc") == "bar":
            a = _ramp(rect_sd(u, v, oc["center"], float(oc["angle"]), float(oc["length"]), float(oc["width"])))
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
    """The ``truth`` of :func:`render_target` (see there)."""
    h, w = scene.shape
    r = float(scene.radius)
    flags: dict[str, Any] = {"circle": scene.center is not None, "strip": bool(scene.strip),
                             "occluded": False, "second_circle": scene.second_center is not None}
    truth: dict[str, Any] = {"shape": [int(h), int(w)], "radius": r, "polarity": scene.polarity,
                             "blur": scene.blur, "noise": scene.noise, "flags": flags}
    if scene.center is not None:
        cu, cv_ = map(float, scene.center)
        ru = rv = r
        if not circle_only(scene):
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
            if circle_only(scene) and oc.get("kind", "disc") == "disc":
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

