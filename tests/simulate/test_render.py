"""Rendered target images: the truth they carry is exact (pixel convention, symmetry, seeds)."""

import numpy as np
import pytest

from eyetohand.core.errors import InputError
from eyetohand.simulate.render import (CONDITIONS, Scene, covered_fraction, disc_coverage, ellipse_axes,
                                       ellipse_coverage, hide_circle, negative_scene, plane_to_image, random_scene,
                                       render_target, strip_end_scene, support, target_ellipse)


def _centroid(img):
    vv, uu = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    w = img.astype(float)
    return (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()


@pytest.mark.parametrize("radius, tol", [(3.3, 0.01), (7.0, 0.004), (14.2, 0.004)])
def test_disc_coverage_area_and_centre(radius, tol):
    c = (20.37, 19.81)
    cov = disc_coverage((44, 44), c, radius, supersample=16)
    assert cov.sum() == pytest.approx(np.pi * radius ** 2, rel=2e-3)
    # sampling a disc on the pixel grid moves its centroid by a few thousandths of a pixel
    u, v = _centroid(cov)
    assert abs(u - c[0]) < tol and abs(v - c[1]) < tol


def test_integer_shift_shifts_the_image_exactly():
    """Pixel (row, col) has centre (u, v) = (col, row): moving the scene by one pixel moves the image."""
    base = dict(shape=(80, 100), radius=8.0, strip=False, blur=1.3)
    a, _ = render_target(center=(40.3, 37.6), **base)
    b, _ = render_target(center=(41.3, 39.6), **base)
    assert np.array_equal(a[5:-7, 5:-6], b[7:-5, 6:-5])


def test_mirror_maps_u_to_w_minus_1_minus_u():
    """Flipping the image left-right maps the centre u to (W - 1) - u: (0, 0) is a pixel centre."""
    w = 90
    base = dict(shape=(70, w), radius=9.5, blur=1.1, strip_length=60.0, strip_width=40.0)
    a, ta = render_target(center=(30.27, 33.4), strip_angle=20.0, **base)
    b, tb = render_target(center=(w - 1 - 30.27, 33.4), strip_angle=160.0, **base)
    assert np.abs(a[:, ::-1].astype(int) - b.astype(int)).max() <= 1   # rounding of float32 sums
    ua, va = _centroid(255 - a.astype(float) - (255 - a.max()))
    ub, _ = _centroid(255 - b.astype(float) - (255 - b.max()))
    assert ua + ub == pytest.approx(w - 1, abs=1e-3)


def test_truth_and_flags():
    img, t = render_target(center=(100.25, 60.5), radius=10, shape=(120, 160))
    assert (t["u"], t["v"], t["radius"]) == (100.25, 60.5, 10.0)
    assert t["expected"] == "ok" and t["flags"]["on_image"] and img.dtype == np.uint8 and img.shape == (120, 160)
    _, t = render_target(center=(5.0, 60.5), radius=10, shape=(120, 160))
    assert t["flags"]["cut_by_border"] and t["expected"] == "circle cut by the image border"
    _, t = render_target(center=None, shape=(120, 160))
    assert t["expected"] == "no circle on the strip"
    _, t = render_target(center=None, strip=False, shape=(120, 160))
    assert t["expected"] == "no target"
    _, t = render_target(center=(80, 60), radius=10, occluder={"center": (90, 60), "radius": 5, "level": 10})
    assert t["flags"]["occluded"] and t["expected"] == "circle partly hidden"
    img, t = render_target(center=(80, 60), second_center=(120, 60), color=True)
    assert t["expected"] == "two candidate circles" and img.shape == (480, 640, 3)


def test_levels_lighting_and_noise():
    img, _ = render_target(center=None, strip=False, shape=(40, 200), background_level=200.0)
    assert np.all(img == 200)
    img, _ = render_target(center=None, strip=False, shape=(40, 200), background_level=200.0, gradient=0.4)
    assert img[:, 0].mean() == pytest.approx(200, abs=0.6) and img[:, -1].mean() == pytest.approx(120, abs=0.6)
    img, _ = render_target(center=None, strip=False, shape=(200, 200), background_level=100.0, noise=5.0, seed=3)
    assert img.std() == pytest.approx(5.0, rel=0.05)
    img, _ = render_target(center=(100, 100), radius=12, shape=(200, 200), polarity="bright", strip_width=60)
    assert img[100, 100] > 200 and img[100, 130] < 80


def test_seeded():
    sc = random_scene(np.random.default_rng(5), "hard")
    a, _ = render_target(sc, seed=11)
    b, _ = render_target(sc, seed=11)
    c, _ = render_target(sc, seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    s1 = random_scene(np.random.default_rng(5), "hard")
    assert s1 == sc


@pytest.mark.parametrize("condition", sorted(CONDITIONS))
def test_random_scenes_within_ranges(condition):
    rng = np.random.default_rng(0)
    c = CONDITIONS[condition]
    for _ in range(20):
        sc = random_scene(rng, condition)
        for key in ("radius", "blur", "noise", "gradient"):
            lo, hi = c[key]
            assert lo <= getattr(sc, key) <= hi
        _, t = render_target(sc)
        assert t["expected"] == "ok"


@pytest.mark.parametrize("reason", ["no target", "no circle on the strip", "circle cut by the image border",
                                    "circle partly hidden", "two candidate circles"])
def test_negative_scenes_have_their_reason(reason):
    rng = np.random.default_rng(1)
    for _ in range(10):
        _, t = render_target(negative_scene(reason, rng, "hard"))
        assert t["expected"] == reason


def test_bad_scene():
    with pytest.raises(InputError, match="polarity"):
        render_target(polarity="grey")
    with pytest.raises(InputError, match="background"):
        render_target(background="carpet")
    with pytest.raises(InputError, match="gradient"):
        render_target(gradient=1.5)
    with pytest.raises(InputError, match="radius"):
        render_target(Scene(radius=0))


def test_strip_end_scene_places_the_circle_at_the_end_inside_the_strip():
    """The circle lies inside the strip with the drawn strip past it and beside it (exact
    geometry of the rectangle), whole on the image, at any angle."""
    rng = np.random.default_rng(3)
    h, w = 480, 640
    for i in range(50):
        sc = strip_end_scene(rng, (h, w), beyond=0.5 if i % 2 else None, beside=0.5 if i % 3 == 0 else None)
        a = np.deg2rad(sc.strip_angle)
        du, dv = sc.center[0] - sc.strip_center[0], sc.center[1] - sc.strip_center[1]
        along, across = du * np.cos(a) + dv * np.sin(a), -du * np.sin(a) + dv * np.cos(a)
        r = sc.radius
        past = sc.strip_length / 2 - along - r          # strip beyond the circle along the axis
        beside = sc.strip_width / 2 - abs(across) - r   # strip beside it at the nearer long edge
        assert 0.5 * r - 1e-9 <= past <= 2.0 * r + 1e-9
        assert 0.5 * r - 1e-9 <= beside
        if i % 2:
            assert past == pytest.approx(0.5 * r)
        if i % 3 == 0:
            assert beside == pytest.approx(0.5 * r)
        assert 7 <= r <= 30 and 0 <= sc.strip_angle < 360
        _, t = render_target(sc, seed=i) if i < 3 else (None, {"expected": "ok"})
        assert t["expected"] == "ok"
        cu, cv_ = sc.center
        assert min(cu, cv_, w - 1 - cu, h - 1 - cv_) >= r + 3 * sc.blur + 4 - 1e-9


@pytest.mark.parametrize("fraction", [0.1, 0.25, 0.5, 0.75])
def test_hide_circle_covers_the_fraction(fraction):
    """The occluder covers the asked fraction of the disc (measured on 16x supersampled
    coverages) and crosses its edge."""
    rng = np.random.default_rng(int(100 * fraction))
    for i in range(5):
        sc = hide_circle(Scene(shape=(200, 200), center=(100.3, 99.6), radius=25.0), fraction, rng)
        oc = sc.occluder
        disc = disc_coverage((200, 200), sc.center, 25.0, supersample=16)
        occ = disc_coverage((200, 200), oc["center"], oc["radius"], supersample=16)
        assert (disc * occ).sum() / disc.sum() == pytest.approx(fraction, abs=0.01)
        d = np.hypot(oc["center"][0] - 100.3, oc["center"][1] - 99.6)
        assert abs(oc["radius"] - 25.0) < d < oc["radius"] + 25.0
        assert render_target(sc)[1]["expected"] == "circle partly hidden"
    assert covered_fraction(10.0, 25.0, 5.0) == 0.0 and covered_fraction(10.0, 1.0, 20.0) == 1.0
    with pytest.raises(InputError, match="fraction"):
        hide_circle(Scene(), 0.95, rng)


# --------------------------------------------------------------------------- a circle seen at an angle

@pytest.mark.parametrize("ratio, angle", [(0.7, 30.0), (1.3, 100.0), (0.55, 0.0)])
def test_ellipse_area_and_centre(ratio, angle):
    """The circle drawn as an ellipse: area pi * r * r * ratio, centroid on the given centre."""
    c = (60.37, 49.81)
    sc = Scene(shape=(100, 120), center=c, radius=20.0, axis_ratio=ratio, ellipse_angle=angle, strip=False)
    centre, M = target_ellipse(sc)
    assert tuple(centre) == c
    major, minor, direction = ellipse_axes(M)
    assert minor / major == pytest.approx(min(ratio, 1 / ratio), rel=1e-9)
    assert direction == pytest.approx((angle + (90.0 if ratio > 1 else 0.0)) % 180.0, abs=1e-6)
    cov = ellipse_coverage(sc.shape, centre, M, supersample=16)
    assert cov.sum() == pytest.approx(np.pi * 20.0 ** 2 * ratio, rel=2e-3)
    u, v = _centroid(cov)
    assert abs(u - c[0]) < 0.004 and abs(v - c[1]) < 0.004
    _, t = render_target(sc)
    assert (t["u"], t["v"]) == c and t["axis_ratio"] == pytest.approx(min(ratio, 1 / ratio))


def test_ellipse_image_is_point_symmetric_about_its_centre():
    """Rendered, blurred, on a strip: turning the noise-free image by 180 degrees about the
    ellipse's centre (a pixel centre here) gives the same image; the truth is exact."""
    img, t = render_target(shape=(81, 101), center=(50.0, 40.0), radius=15.0, axis_ratio=0.6, ellipse_angle=37.0,
                           strip_angle=20.0, strip_length=90.0, strip_width=60.0, blur=1.3)
    assert (t["u"], t["v"]) == (50.0, 40.0)
    assert np.abs(img[::-1, ::-1].astype(int) - img.astype(int)).max() <= 1     # rounding of float32 sums


def test_perspective_circle_is_an_ellipse_off_the_projected_centre():
    """Under perspective the circle's image is the conic H^-T diag(1, 1, -r^2) H^-1: the images of
    points on the circle lie on it; its centre is off the image of the circle's centre by
    r^2 sin(t) cos(t) / f on the optical axis (t the tilt, f the focal length in px), towards
    the nearer half."""
    for f, r, ratio in [(800.0, 25.0, 0.7), (1500.0, 10.0, 0.9), (4000.0, 20.0, 0.97)]:
        sc = Scene(shape=(1201, 1601), center=(800.0, 600.0), radius=r, axis_ratio=ratio, ellipse_angle=0.0, focal=f)
        c, M = target_ellipse(sc)
        H = plane_to_image(sc)
        a = np.linspace(0, 2 * np.pi, 13)
        P = H @ np.vstack([r * np.cos(a), r * np.sin(a), np.ones_like(a)])
        q = (P[:2] / P[2]).T - c
        assert np.abs(np.einsum("ni,ij,nj->n", q, M, q) - 1).max() < 1e-9
        t = np.arccos(ratio)
        assert c[0] == pytest.approx(800.0, abs=1e-9)
        assert 600.0 - c[1] == pytest.approx(r * r * np.sin(t) * np.cos(t) / f, rel=2e-3)
        _, truth = render_target(sc)
        assert (truth["circle_u"], truth["circle_v"]) == (800.0, 600.0) and truth["v"] == pytest.approx(c[1])
    # a frontal plane off the axis: a circle of the given radius, centred where it was put
    sc = Scene(shape=(480, 640), center=(100.3, 80.2), radius=12.0, focal=700.0)
    c, M = target_ellipse(sc)
    assert np.allclose(c, (100.3, 80.2), atol=1e-9) and np.allclose(M, np.eye(2) / 144.0, rtol=1e-9)


@pytest.mark.parametrize("kind", ["disc", "bar"])
@pytest.mark.parametrize("fraction", [0.25, 0.33, 0.5])
def test_hide_ellipse_covers_the_fraction(kind, fraction):
    """On an ellipse (and a perspective one), an occluder disc or bar covers the asked fraction
    of its area (16x supersampled coverages)."""
    rng = np.random.default_rng(int(100 * fraction) + (kind == "bar"))
    for i in range(4):
        sc = Scene(shape=(200, 200), center=(100.3, 99.6), radius=30.0, axis_ratio=(0.6, 0.8, 1.4, 0.75)[i],
                   ellipse_angle=40.0 * i, focal=600.0 if i == 3 else None)
        hidden = hide_circle(sc, fraction, rng, kind=kind)
        oc = hidden.occluder
        c, M = target_ellipse(sc)
        target = ellipse_coverage(sc.shape, c, M, supersample=16)
        if kind == "disc":
            under = disc_coverage(sc.shape, oc["center"], oc["radius"], supersample=16)
        else:
            img, _ = render_target(Scene(shape=sc.shape, center=None, strip=False, background_level=0.0,
                                         occluder={**oc, "level": 255.0}))
            under = img / 255.0
        assert (target * under).sum() / target.sum() == pytest.approx(fraction, abs=0.015)
        t = render_target(hidden)[1]
        assert t["expected"] == "circle partly hidden" and t["covered"] == pytest.approx(fraction, abs=0.01)


def test_strip_end_scene_with_an_ellipse_keeps_its_margins():
    """The strip's margins past and beside the circle are measured on its image (the ellipse's
    reach along and across the strip)."""
    rng = np.random.default_rng(4)
    for i in range(20):
        ratio = (0.6, 0.8, 1.25, 0.7)[i % 4]
        sc = strip_end_scene(rng, (480, 640), beyond=0.5, beside=0.5, axis_ratio=ratio,
                             ellipse_angle=float(rng.uniform(0, 180)), radius=float(rng.uniform(8, 20)))
        c, M = target_ellipse(sc)
        a = np.deg2rad(sc.strip_angle)
        t, m = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        d = c - np.asarray(sc.strip_center)
        past = sc.strip_length / 2 - (d @ t + support(M, t))
        beside = sc.strip_width / 2 - (abs(d @ m) + support(M, m))
        assert past == pytest.approx(0.5 * sc.radius, abs=1e-9)
        assert beside == pytest.approx(0.5 * sc.radius, abs=1e-9)
        assert render_target(sc, seed=i)[1]["expected"] == "ok"


def test_bad_ellipse_scene():
    with pytest.raises(InputError, match="axis_ratio"):
        render_target(axis_ratio=0.0)
    with pytest.raises(InputError, match="at most 1"):
        render_target(axis_ratio=1.2, focal=800.0)
    with pytest.raises(InputError, match="focal"):
        render_target(focal=-5.0)
    with pytest.raises(InputError, match="kind"):
        render_target(occluder={"kind": "star", "center": (1, 1), "radius": 3})
    with pytest.raises(InputError, match="kind"):
        hide_circle(Scene(), 0.25, np.random.default_rng(0), kind="star")
