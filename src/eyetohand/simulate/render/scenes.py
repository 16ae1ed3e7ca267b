"""Sets of scenes with known truth: the random conditions of the tests and benchmarks, the
negatives with their reasons, the target as it is held (the circle near the strip's end) and a
circle partly hidden by an occluder."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...core.errors import InputError
from .geometry import covered_area, covered_fraction, segment_fraction, support, target_ellipse
from .scene import BACKGROUNDS, OCCLUDERS, Scene, circle_only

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
    if not circle_only(sc):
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
        c, M = (np.asarray(scene.center, float), None) if circle_only(scene) else target_ellipse(scene)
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
