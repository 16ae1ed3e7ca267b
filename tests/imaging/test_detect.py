"""Target detection against rendered truth: sub-pixel accuracy, and every negative with its reason."""

import re

import cv2
import numpy as np
import pytest

from eyetohand.imaging.detect import (
    CUT,
    HIDDEN,
    NO_CIRCLE,
    NO_TARGET,
    OK,
    TWO,
    UNREADABLE,
    detect_file,
    detect_target,
    draw_detection,
)
from eyetohand.core.errors import InputError
from eyetohand.simulate.render import hide_circle, negative_scene, random_scene, render_target, strip_end_scene

SHAPE = (480, 640)


def _errors(condition, radius, n, seed, shape=SHAPE, **fixed):
    rng = np.random.default_rng(seed)
    err, statuses = [], []
    for i in range(n):
        sc = random_scene(rng, condition, shape, radius=radius, **fixed)
        img, t = render_target(sc, seed=1000 * seed + i)
        d = detect_target(img, polarity=sc.polarity)
        statuses.append(d.status)
        if d.ok:
            err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
    return np.array(err), statuses


@pytest.mark.parametrize("radius", [7.0, 10.0, 14.0, 30.0])
def test_clean_accuracy(radius):
    """Clean images (blur 0.6-1 px, noise <= 2 grey levels): centre rms <= 0.03 px over 20 images."""
    err, statuses = _errors("clean", radius, 20, seed=int(radius))
    assert statuses == [OK] * 20
    assert np.sqrt(np.mean(err ** 2)) <= 0.03
    assert err.max() <= 0.06


@pytest.mark.parametrize("radius", [7.0, 10.0, 14.0])
def test_hard_accuracy(radius):
    """Blur 1.2-2 px, noise 5-9 grey levels, 30-60 % light gradient, vignetting, textured conveyor:
    centre rms <= 0.08 px over 20 images."""
    err, statuses = _errors("hard", radius, 20, seed=100 + int(radius))
    assert statuses.count(OK) >= 19          # at most one whole circle turned down, never a wrong centre
    assert np.sqrt(np.mean(err ** 2)) <= 0.08
    assert err.max() <= 0.25


@pytest.mark.parametrize("blur, noise", [(0.0, 0.0), (1.0, 3.0), (2.0, 9.0)])
def test_accuracy_by_blur_and_noise(blur, noise):
    rng = np.random.default_rng(int(10 * blur + noise))
    err = []
    for i in range(10):
        c = (rng.uniform(150, 490), rng.uniform(120, 360))
        img, t = render_target(center=c, radius=10.0, blur=blur, noise=noise, strip_angle=rng.uniform(0, 180),
                               seed=i)
        d = detect_target(img)
        assert d.ok, d.message
        err.append(np.hypot(d.u - c[0], d.v - c[1]))
        assert d.radius == pytest.approx(10.0, abs=0.3)
        assert d.contrast == pytest.approx(210 - 35, rel=0.1)
    assert np.sqrt(np.mean(np.square(err))) <= (0.03 if noise <= 3 else 0.08)


def test_full_size_image():
    err, statuses = _errors("hard", 9.0, 2, seed=7, shape=(1200, 1600))
    assert statuses == [OK, OK] and err.max() <= 0.2


REASONS = [NO_TARGET, NO_CIRCLE, CUT, HIDDEN, TWO]


@pytest.mark.parametrize("reason", REASONS)
@pytest.mark.parametrize("condition", ["clean", "hard"])
def test_negative_has_its_reason(reason, condition):
    rng = np.random.default_rng(10 * REASONS.index(reason) + (condition == "hard"))
    for i in range(6):
        img, t = render_target(negative_scene(reason, rng, condition), seed=i)
        assert t["expected"] == reason
        d = detect_target(img)
        assert d.status == reason, d.message
        assert np.isnan(d.u) and np.isnan(d.v)


def test_bright_polarity_and_input_types():
    c = (301.37, 222.81)
    img, _ = render_target(center=c, radius=11, blur=1.0, noise=2, polarity="bright", seed=1)
    d = detect_target(img, polarity="bright")
    assert d.ok and np.hypot(d.u - c[0], d.v - c[1]) < 0.05
    # the dark-circle detector does not find a dark circle there
    assert detect_target(img, polarity="dark").status != OK
    img, _ = render_target(center=c, radius=11, blur=1.0, noise=2, seed=2, color=True)
    ref = detect_target(img)
    assert ref.ok and np.hypot(ref.u - c[0], ref.v - c[1]) < 0.05
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    for variant in (gray.astype(np.uint16) * 257, gray.astype(np.float32) / 255.0, gray[:, :, None]):
        d = detect_target(variant)
        assert d.ok and np.hypot(d.u - ref.u, d.v - ref.v) < 0.01


@pytest.mark.parametrize("condition, limit", [("clean", 0.03), ("hard", 0.08)])
def test_bright_polarity_sets(condition, limit):
    """A bright circle on a dark strip under the same conditions (the light multiplies the levels)."""
    err, statuses = _errors(condition, 9.0, 10, seed=300, polarity="bright")
    assert statuses.count(OK) == 10 and np.sqrt(np.mean(err ** 2)) <= limit
    rng = np.random.default_rng(301)
    for reason in REASONS:
        img, _ = render_target(negative_scene(reason, rng, condition, polarity="bright"), seed=1)
        assert detect_target(img, polarity="bright").status == reason


def test_radius_limits():
    img, _ = render_target(center=(320, 240), radius=20, blur=1.0, seed=0)
    assert detect_target(img).ok
    assert detect_target(img, max_radius=12).status == NO_CIRCLE
    # a strip sized for a circle below min_radius is not taken for the target's strip either
    assert detect_target(img, min_radius=25).status in (NO_CIRCLE, NO_TARGET)


def test_files(tmp_path):
    c = (200.6, 150.2)
    img, _ = render_target(center=c, radius=9, blur=1.0, noise=2, seed=4)
    for ext in ("png", "bmp", "tif", "jpg"):
        p = tmp_path / f"t.{ext}"
        cv2.imwrite(str(p), img)
        d = detect_file(p)
        assert d.ok and np.hypot(d.u - c[0], d.v - c[1]) < (0.1 if ext == "jpg" else 0.03)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    assert detect_file(bad).status == UNREADABLE
    assert detect_file(tmp_path / "missing.png").status == UNREADABLE
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((5, 5), np.uint8))
    assert detect_file(tiny).status == UNREADABLE


def test_draw_detection():
    img, _ = render_target(center=(120.0, 100.0), radius=12, shape=(200, 260), seed=0)
    d = detect_target(img)
    out = draw_detection(img, d, label="x.png")
    assert out.shape == (200, 260, 3)
    # the circle is drawn in green on the edge, the centre cross through the centre
    assert out[100, 120, 1] > 150 and out[100, 120, 2] < 100
    assert out[100, 132, 1] > 150
    miss = draw_detection(img, detect_target(render_target(center=None, shape=(200, 260))[0]))
    assert (miss[..., 2] > 200).sum() > 20     # red status text


def test_bad_arguments():
    img, _ = render_target(shape=(100, 100), center=(50, 50), radius=8)
    with pytest.raises(InputError, match="polarity"):
        detect_target(img, polarity="red")
    with pytest.raises(InputError, match="min_radius"):
        detect_target(img, min_radius=20, max_radius=10)
    with pytest.raises(InputError, match="shape"):
        detect_target(np.zeros((10, 10, 2), np.uint8))
    with pytest.raises(InputError, match="numpy array"):
        detect_target([[1, 2], [3, 4]])


@pytest.mark.parametrize("bg, fg, radius, noise", [(220, 30, 20.0, 2.0), (200, 100, 8.0, 5.0), (180, 40, 40.0, 2.0)])
def test_plain_disc_without_strip(bg, fg, radius, noise):
    # a dark disc on a surface that fills the view (no strip stands out): searched on the whole
    # image; exact centre from 4x supersampled area coverage, pixel centres at integers
    h, w, s = 480, 640, 4
    cu, cv_ = 321.3, 204.7
    ys, xs = np.mgrid[0:h * s, 0:w * s].astype(float)
    img = np.full((h * s, w * s), float(bg))
    img[((xs + 0.5) / s - 0.5 - cu) ** 2 + ((ys + 0.5) / s - 0.5 - cv_) ** 2 <= radius ** 2] = fg
    img = img.reshape(h, s, w, s).mean(axis=(1, 3))
    img = np.clip(img + np.random.default_rng(1).normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    d = detect_target(img)
    assert d.status == "ok", d.message
    # measured 0.007-0.02 px
    assert np.hypot(d.u - cu, d.v - cv_) < 0.05
    assert d.radius == pytest.approx(radius, abs=0.2)
    # the same surface without the disc is no target
    blank = np.clip(np.full((h, w), float(bg)) + np.random.default_rng(2).normal(0, noise, (h, w)), 0, 255)
    assert detect_target(blank.astype(np.uint8)).status == "no target"


# --------------------------------------------------------------------------- the circle at the strip's end
# `python -m benchmarks detect` (docs/detection.md): on 100 strip_end_scene renders of 1600 x 1200
# px the detector before these tests refused 7 whole circles as "partly hidden" (0.019 px rms on
# the others); now none (0.017 px rms, 0.060 max).  The tolerances are those of the hard set above
# (rms <= 0.08 px, any image <= 0.25 px): these images are as blurred and noisy.

RADII = (7.0, 9.0, 12.0, 16.0, 22.0, 30.0)
BLURS = (0.6, 1.3, 2.0)


@pytest.mark.parametrize("angle", range(0, 360, 15))
def test_circle_at_the_strip_end_at_every_angle(angle):
    """Half a radius of strip past the circle and beside it on a long edge, at this strip angle:
    found, whatever the radius and blur."""
    rng = np.random.default_rng(angle)
    k = angle // 15
    err = []
    for j in range(3):
        sc = strip_end_scene(rng, SHAPE, beyond=0.5, beside=0.5, strip_angle=float(angle),
                             radius=RADII[(k + 2 * j) % 6], blur=BLURS[(k + j) % 3])
        img, t = render_target(sc, seed=angle + j)
        assert t["expected"] == OK
        d = detect_target(img)
        assert d.ok, f"r={sc.radius} blur={sc.blur}: {d.status}: {d.message}"
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
        assert d.radius == pytest.approx(sc.radius, abs=0.5)
    assert max(err) <= 0.25


@pytest.mark.slow
def test_circle_at_the_strip_end_random():
    """40 renders of strip_end_scene (any angle, radius 7-30, blur 0.5-2, noise 0-8, gradient,
    vignetting, textured conveyor): all found, centre rms <= 0.08 px."""
    rng = np.random.default_rng(2024)
    err = []
    for i in range(40):
        img, t = render_target(strip_end_scene(rng, SHAPE), seed=i)
        d = detect_target(img)
        assert d.ok, f"image {i}: {d.status}: {d.message}"
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
    err = np.array(err)
    assert np.sqrt(np.mean(err ** 2)) <= 0.08 and err.max() <= 0.25


@pytest.mark.parametrize("fraction", [0.25, 0.5])
@pytest.mark.parametrize("dark", [True, False])
def test_hidden_circle_at_the_strip_end_is_refused(fraction, dark):
    """A quarter or a half of the circle under a dark or a strip-bright occluder: refused as
    partly hidden (an occluder that itself runs over the image border merges with the circle
    into a dark region at the border: cut by the border is a right reason too)."""
    rng = np.random.default_rng(int(100 * fraction) + dark)
    h, w = SHAPE
    for i in range(12):
        sc = hide_circle(strip_end_scene(rng, SHAPE, strip_angle=30.0 * i), fraction, rng, dark=dark)
        img, t = render_target(sc, seed=i)
        assert t["expected"] == HIDDEN
        d = detect_target(img)
        (ou, ov), orad = sc.occluder["center"], sc.occluder["radius"]
        at_border = min(ou, ov, w - 1 - ou, h - 1 - ov) < orad + 2
        assert d.status == HIDDEN or (at_border and d.status == CUT), f"image {i}: {d.status}: {d.message}"
        assert np.isnan(d.u)


def _to_the_border(sc, side, inside):
    """Move the scene's circle, and its strip with it, so that its centre lies ``inside`` px
    within the image border (negative: outside) on ``side`` (left, right, top, bottom)."""
    h, w = SHAPE
    cu, cv_ = sc.center
    cu, cv_ = ((-0.5 + inside, cv_), (w - 0.5 - inside, cv_), (cu, -0.5 + inside), (cu, h - 0.5 - inside))[side]
    shift = (cu - sc.center[0], cv_ - sc.center[1])
    sc.center = (cu, cv_)
    sc.strip_center = (sc.strip_center[0] + shift[0], sc.strip_center[1] + shift[1])


@pytest.mark.parametrize("side", range(4))
def test_circle_at_the_strip_end_cut_by_the_border(side):
    """The circle at the strip's end with its centre from half a radius inside to half outside
    the image: cut by the border."""
    rng = np.random.default_rng(50 + side)
    for i in range(4):
        sc = strip_end_scene(rng, SHAPE, beside=0.5, strip_angle=(180.0, 0.0, 270.0, 90.0)[side] + 20 * (i - 1.5))
        _to_the_border(sc, side, rng.uniform(-0.5, 0.5) * sc.radius)
        img, t = render_target(sc, seed=i)
        assert t["expected"] == CUT
        d = detect_target(img)
        assert d.status == CUT, f"side {side} image {i}: {d.status}: {d.message}"


@pytest.mark.parametrize("polarity", ["dark", "bright"])
def test_auto_polarity(polarity):
    """`polarity="auto"` finds what the right polarity finds, at the same centre, and refuses
    each negative with its reason."""
    rng = np.random.default_rng(77)
    for i in range(6):
        sc = random_scene(rng, ("clean", "hard")[i % 2], SHAPE, polarity=polarity)
        img, t = render_target(sc, seed=i)
        ref, d = detect_target(img, polarity=polarity), detect_target(img, polarity="auto")
        assert ref.ok and d.ok and (d.u, d.v) == (ref.u, ref.v), d.message
        assert d.message.startswith(f"{polarity} circle")
    for reason in REASONS:
        img, _ = render_target(negative_scene(reason, rng, "clean", polarity=polarity), seed=3)
        d = detect_target(img, polarity="auto")
        assert d.status == reason, d.message


def test_whole_circle_close_to_the_image_border():
    """A whole circle 1.5-8 px from the image border is measured in the window cut to the image (the strip itself runs out of the image there)."""
    rng = np.random.default_rng(8)
    h, w = SHAPE
    for i in range(8):
        r, gap, side = rng.uniform(7, 20), 1.5 + 6.5 * i / 7, i % 4
        cu, cv_ = rng.uniform(100, 540), rng.uniform(100, 380)
        cu, cv_ = ((-0.5 + r + gap, cv_), (w - 0.5 - r - gap, cv_), (cu, -0.5 + r + gap), (cu, h - 0.5 - r - gap))[side]
        img, t = render_target(center=(cu, cv_), radius=r, blur=rng.uniform(0.6, 1.5), noise=3.0,
                               strip_angle=0.0 if side < 2 else 90.0, seed=i)
        assert t["expected"] == OK
        d = detect_target(img)
        assert d.ok, f"gap {gap:.1f} px, side {side}: {d.status}: {d.message}"
        assert np.hypot(d.u - cu, d.v - cv_) <= 0.1


# --------------------------------------------------------------------------- a circle seen at an angle
# A circle whose image is an ellipse (a camera tilted by t gives an axis ratio of cos t: 0.97 is
# 14 degrees, 0.7 is 45) is measured like a circle: the same tolerances as the strip-end tests
# above (rms <= 0.08 px, any image <= 0.25 px; these images are as blurred and noisy), and
# `python -m benchmarks detect` (docs/detection.md) for the rates by axis ratio.

def _seen_at_an_angle(rng, ratio, angle, stretched, **fixed):
    """strip_end_scene of a circle seen at an angle: the axis ratio ``ratio`` (< 1), the major
    axis along ``angle``; ``stretched``: drawn as the ratio 1 / ratio across ``angle`` + 90."""
    r = float(rng.uniform(9.0, 25.0))
    if stretched:
        fixed.update(axis_ratio=1.0 / ratio, radius=r * ratio, ellipse_angle=angle - 90.0)
    else:
        fixed.update(axis_ratio=ratio, radius=r, ellipse_angle=angle)
    return strip_end_scene(rng, SHAPE, **fixed)


@pytest.mark.parametrize("ratio", [0.7, 0.8, 0.9, 0.97])
def test_ellipse_is_accepted_at_any_orientation(ratio):
    """Visible ellipses of axis ratio 0.7-0.97 at eight orientations (half of them drawn as
    stretched across: ratio > 1), the strip's end near them: all found, centre as accurate as
    a circle's, and their axis ratio and orientation measured."""
    rng = np.random.default_rng(int(1000 * ratio))
    err = []
    for i, angle in enumerate(np.arange(0.0, 180.0, 22.5)):
        sc = _seen_at_an_angle(rng, ratio, angle, stretched=bool(i % 2))
        img, t = render_target(sc, seed=i)
        assert t["expected"] == OK and t["axis_ratio"] == pytest.approx(ratio)
        d = detect_target(img)
        assert d.ok, f"ratio {ratio} angle {angle}: {d.status}: {d.message}"
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
        assert d.axis_ratio == pytest.approx(ratio, abs=0.03)
        if ratio <= 0.9:
            assert abs((d.angle - angle + 90.0) % 180.0 - 90.0) < 4.0
        # the radius is the equal-area circle's
        assert d.radius == pytest.approx(np.sqrt(t["semi_axes"][0] * t["semi_axes"][1]), abs=0.5)
    err = np.array(err)
    assert np.sqrt(np.mean(err ** 2)) <= 0.08 and err.max() <= 0.25


@pytest.mark.parametrize("condition, limit", [("clean", 0.03), ("hard", 0.08)])
def test_ellipse_accuracy_clean_and_hard(condition, limit):
    """Ellipses of axis ratio 0.6-1 under the clean and hard conditions: the circles' limits."""
    rng = np.random.default_rng(400 + (condition == "hard"))
    err = []
    for i in range(12):
        sc = random_scene(rng, condition, SHAPE, radius=float(rng.uniform(9, 14)),
                          axis_ratio=float(rng.uniform(0.6, 1.0)), ellipse_angle=float(rng.uniform(0, 180)))
        img, t = render_target(sc, seed=i)
        d = detect_target(img)
        assert d.ok, f"image {i}: {d.status}: {d.message}"
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
    assert np.sqrt(np.mean(np.square(err))) <= limit


def test_noise_free_ellipse_centre():
    """Without noise a flat ellipse (axis ratio 0.65) is measured without bias, as a circle is
    (the model is point-symmetric about its centre): measured 0.003 px rms (docs/detection.md)."""
    rng = np.random.default_rng(12)
    err = []
    for i in range(8):
        c = (rng.uniform(200, 440), rng.uniform(150, 330))
        img, t = render_target(center=c, radius=float(rng.uniform(8, 25)), axis_ratio=0.65,
                               ellipse_angle=float(rng.uniform(0, 180)), blur=1.5, strip_angle=float(rng.uniform(0, 180)),
                               seed=i)
        d = detect_target(img)
        assert d.ok, d.message
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
    assert np.sqrt(np.mean(np.square(err))) <= 0.01


def test_bright_ellipse():
    rng = np.random.default_rng(5)
    for i in range(4):
        sc = _seen_at_an_angle(rng, 0.75, 45.0 * i, stretched=bool(i % 2), polarity="bright")
        img, t = render_target(sc, seed=i)
        d = detect_target(img, polarity="bright")
        assert d.ok and np.hypot(d.u - t["u"], d.v - t["v"]) <= 0.25, d.message


def test_perspective_ellipse_centre():
    """A circle on a tilted plane seen by a wide-angle camera (focal 700 px at 640 x 480): the
    detector finds the centre of its image ellipse (as accurately as a circle's), which is off
    the image of the circle's centre by the perspective bias (docs/detection.md)."""
    rng = np.random.default_rng(9)
    err, bias = [], []
    for i in range(10):
        sc = strip_end_scene(rng, SHAPE, radius=float(rng.uniform(10, 25)), axis_ratio=float(rng.uniform(0.75, 1.0)),
                             ellipse_angle=float(rng.uniform(0, 180)), focal=700.0)
        img, t = render_target(sc, seed=i)
        d = detect_target(img)
        assert d.ok, d.message
        err.append(np.hypot(d.u - t["u"], d.v - t["v"]))
        bias.append(np.hypot(t["u"] - t["circle_u"], t["v"] - t["circle_v"]))
    err = np.array(err)
    assert np.sqrt(np.mean(err ** 2)) <= 0.08 and err.max() <= 0.25
    # the bias is there, and larger than the detector's own error
    assert np.median(bias) > 2 * np.sqrt(np.mean(err ** 2))


def test_perspective_bias_yardstick():
    """The benchmark's calibration of a tilted plane (docs/detection.md): from the images of the
    circles' centres a homography and a two-height projection are exact; from the ellipse
    centres (what any detector measures) they absorb most of the bias but not all."""
    from benchmarks.bench_detect import bias_in_calibration
    r = bias_in_calibration((480, 640), 1200.0, 30.0)
    assert r["homography, circle centres"]["max"] < 1e-6 and r["multiheight, circle centres"]["max"] < 1e-6
    assert r["bias_px"]["median"] > 0.05
    for model in ("homography", "multiheight"):
        assert 0 < r[model]["max"] < 0.2 * r["bias_px"]["max"]


@pytest.mark.parametrize("kind", ["bar", "disc"])
@pytest.mark.parametrize("shape", ["circle", "ellipse"])
def test_quarter_hidden_circle_or_ellipse_is_refused(kind, shape):
    """A quarter of the circle or of an ellipse (axis ratio 0.6-0.95) under a straight edge (a
    bar) or a disc, dark or strip-bright, from every side: refused as partly hidden (an
    occluder that itself runs over the image border makes a dark region at the border: cut by
    the border is a right reason too; a crescent left too small for a circle: no circle)."""
    rng = np.random.default_rng(31 + 2 * (kind == "bar") + (shape == "ellipse"))
    h, w = SHAPE
    for i in range(12):
        if shape == "ellipse":
            sc = _seen_at_an_angle(rng, float(rng.uniform(0.6, 0.95)), float(rng.uniform(0, 180)),
                                   stretched=bool(i % 3 == 0))
        else:
            sc = strip_end_scene(rng, SHAPE, radius=float(rng.uniform(9, 25)))
        hidden = hide_circle(sc, 0.25, rng, dark=bool(i % 2), kind=kind)
        img, t = render_target(hidden, seed=i)
        assert t["expected"] == HIDDEN
        d = detect_target(img)
        assert not d.ok, f"image {i}: accepted: {d.message}"
        oc = hidden.occluder
        reach = oc["radius"] if kind == "disc" else 0.5 * np.hypot(oc["length"], oc["width"])
        at_border = min(oc["center"][0], oc["center"][1], w - 1 - oc["center"][0], h - 1 - oc["center"][1]) < reach + 2
        assert d.status == HIDDEN or (at_border and d.status == CUT), f"image {i}: {d.status}: {d.message}"


def test_too_flat_an_ellipse_is_no_circle():
    """An ellipse flatter than `min_axis_ratio` (default 0.5: 60 degrees of tilt) is refused as
    no circle, with its ratio; a lower limit takes it."""
    img, t = render_target(center=(320.3, 240.6), radius=24.0, axis_ratio=0.4, ellipse_angle=20.0, blur=1.0,
                           noise=2.0, seed=3)
    d = detect_target(img)
    assert d.status == NO_CIRCLE and re.search(r"axis ratio 0\.(39|4\d)\d < 0\.5", d.message), d.message
    d = detect_target(img, min_axis_ratio=0.3)
    assert d.ok and np.hypot(d.u - t["u"], d.v - t["v"]) <= 0.05 and d.axis_ratio == pytest.approx(0.4, abs=0.02)
    for bad in (0.0, 1.5, "x"):
        with pytest.raises(InputError, match="min_axis_ratio"):
            detect_target(img, min_axis_ratio=bad)


def test_ellipse_cut_by_the_border():
    """An ellipse whose centre lies from half a radius inside to half outside the image: cut by
    the border (its edge lies on an ellipse that runs over it)."""
    rng = np.random.default_rng(61)
    for i in range(8):
        side = i % 4
        sc = _seen_at_an_angle(rng, float(rng.uniform(0.6, 0.9)), float(rng.uniform(0, 180)), stretched=False,
                               beside=0.5, strip_angle=(180.0, 0.0, 270.0, 90.0)[side] + rng.uniform(-20, 20))
        _to_the_border(sc, side, rng.uniform(-0.5, 0.5) * sc.radius)
        img, t = render_target(sc, seed=i)
        assert t["expected"] == CUT
        d = detect_target(img)
        assert d.status == CUT, f"side {side} image {i}: {d.status}: {d.message}"


def test_blurred_ellipse_model_jacobian():
    """The analytic Jacobian of the blurred-ellipse model against central differences."""
    from eyetohand.imaging.detect.subpixel import disc_model
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 60, 400), rng.uniform(0, 60, 400)
    p = np.array([30.3, 29.1, 14.0, 0.2, -0.15, 1.3, 200.0, 5.0, -3.0, 0.8])
    dx, dy = (x - 30) / 20, (y - 30) / 20
    _, J = disc_model(p, x, y, dx, dy, True)
    for i in range(p.size):
        step = 1e-6 * max(1.0, abs(p[i]))
        hi, lo = p.copy(), p.copy()
        hi[i] += step
        lo[i] -= step
        num = (disc_model(hi, x, y, dx, dy, False)[0] - disc_model(lo, x, y, dx, dy, False)[0]) / (2 * step)
        assert np.abs(J[:, i] - num).max() <= 1e-6 * np.abs(num).max()
