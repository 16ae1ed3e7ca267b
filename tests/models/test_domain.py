"""Where a model's map is meaningful (``Model.domain_check``), against ground truth.

A projective map (a homography, a 3x4 projection, a pinhole camera) has a horizon: pixels beyond it
see nothing of the robot plane in front of the camera, and the map sends them to a finite point
without a word.  A lens model's radial polynomial folds back beyond some radius: past it no
undistorted point exists, and Newton's method returned one anyway (a wrong position).  Those pixels
are refused, by every interface, with a sentence naming the pixel and why; pixels inside the
domain map as before (``inside = 0`` outside the calibrated area).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import MappingError
from eyetohand.models import MODELS, get_model
from eyetohand.models.base import HORIZON_TOL
from eyetohand.models.distortion import distort_det, domain_limits, fold_radius, undistort
from eyetohand.models.lens import RadialLensModel
from eyetohand.models.multiheight import MultiHeightModel
from eyetohand.models.pinhole import PinholeModel, PinholeRadialModel, rodrigues
from eyetohand.simulate import CELLS

#: a pixel-to-robot homography seen very obliquely: its horizon w = 0 is the line
#: 1e-3 u + 2e-3 v + 1 = 0, through (0, -500) and (-1000, 0)
H = np.array([[1.0, 0.2, 100.0], [0.05, 1.1, 50.0], [1e-3, 2e-3, 1.0]])


def homography_pairs(n: int = 20, seed: int = 0) -> eh.PointPairs:
    uv = np.random.default_rng(seed).uniform(0, 300, (n, 2))
    return eh.pairs_from_arrays(uv, np.column_stack([apply_h(uv), np.zeros(n)]))


def apply_h(uv: np.ndarray) -> np.ndarray:
    w = uv @ H[2, :2] + H[2, 2]
    return (uv @ H[:2, :2].T + H[:2, 2]) / w[:, None]


def test_homography_horizon_against_the_known_line():
    pairs = homography_pairs()
    m = get_model("homography").fit(pairs)
    w_c = float(np.mean(pairs.uv, axis=0) @ H[2, :2] + H[2, 2])  # the denominator at the pixel centroid
    # pixels whose true denominator is 1e-6 w_c before the horizon, and as much after it
    u = np.linspace(-3000.0, 3000.0, 13)
    v_h = -(1.0 + 1e-3 * u) / 2e-3                                   # on the horizon
    before = np.column_stack([u, v_h + 1e-6 * w_c / 2e-3])
    after = np.column_stack([u, v_h - 1e-6 * w_c / 2e-3])
    # before it: mapped, to the true (huge) position within 1e-6 relative
    got = m(before)
    truth = apply_h(before)
    assert np.allclose(got[:, :2], truth, rtol=1e-6, atol=0), np.abs(got[:, :2] / truth - 1).max()
    assert np.abs(got[:, :2]).max() > 1e8                              # far away, on the near side
    for p in after:
        with pytest.raises(MappingError) as exc:
            m(p)
        assert str(exc.value) == (f"pixel ({p[0]:g}, {p[1]:g}) is beyond the horizon of the homography (the robot "
                                  "plane's vanishing line, where the map's projective denominator changes sign): "
                                  "what it sees is not a point of the robot plane in front of the camera; it "
                                  "cannot be mapped")
    # in a batch: the first pixel beyond, by its index
    batch = np.vstack([before[:5], after[7], after[2]])
    with pytest.raises(MappingError) as exc:
        m(batch)
    assert exc.value.index == 5 and str(exc.value).startswith(f"point 5: pixel ({after[7, 0]:g}, ")
    # the tolerance: refused where the normalised denominator is 1e-9 or less (a billion times the
    # calibrated area's distance), mapped just above it
    at = np.array([0.0, -(1.0 - 0.5 * HORIZON_TOL * w_c) / 2e-3])
    with pytest.raises(MappingError, match="beyond the horizon"):
        m(at)
    m(np.array([0.0, -(1.0 - 2.0 * HORIZON_TOL * w_c) / 2e-3]))


def test_far_pixels_on_the_near_side_still_map():
    """A pixel far out on the near side of the horizon maps to a finite point (the pixels toward
    the image of the camera's own plane), as before: only beyond the horizon is refused."""
    m = get_model("homography").fit(homography_pairs())
    for p in ([1e150, 800.0], [1e6, 1e6], [5000.0, -400.0]):
        p = np.array(p)
        assert np.allclose(m(p)[:2], apply_h(p[None])[0], rtol=1e-6)


def test_models_without_a_horizon_map_every_pixel():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    for kind in ("affine", "similarity", "paper", "poly2", "poly3"):
        m = get_model(kind).fit(pairs)
        far = np.array([[-1e9, 3e8], [1e12, -1e12], [0.0, 0.0]])
        assert m.domain_check(far, np.zeros(3)) is None
        assert np.array_equal(m(far), m.forward(m.params, far, np.zeros(3)))


def radial_lens(k1: float, f: float = 500.0, centre=(640.0, 512.0)) -> RadialLensModel:
    """A lens-k1 model whose homography is the identity: the robot point (x, y) is the undistorted
    normalised pixel itself, so the truth is the root of r (1 + k1 r^2) = rd on the first branch."""
    params = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, k1])
    state = {"distortion_norm": [f, centre[0], centre[1]], "xy_norm": [1.0, 0.0, 0.0], "z0": 0.0, "z_tol": 1e-6}
    return RadialLensModel.from_state(params, state)


def first_branch(rd: float, k1: float) -> float:
    """The undistorted radius of distorted radius ``rd`` on the first branch of r (1 + k1 r^2)."""
    roots = np.roots([k1, 0.0, 1.0, -rd])
    real = sorted(float(r.real) for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
    return real[0]


@pytest.mark.parametrize("k1", [-0.2, -0.05, -0.5])
def test_lens_fold_radius_is_the_analytic_one(k1):
    r_max = 1.0 / math.sqrt(-3.0 * k1)                    # where d/dr r (1 + k1 r^2) = 0
    rd_max = r_max * (1.0 + k1 * r_max ** 2)              # = 2 r_max / 3
    assert fold_radius(k1) == pytest.approx((r_max, rd_max), rel=1e-12)
    m = radial_lens(k1)
    f, cu, cv = m.state["distortion_norm"]
    R, kind, _ = m.domain_limits()[1:]
    assert kind == "fold" and R == pytest.approx(rd_max, rel=1e-12)
    th = np.radians([0.0, 33.0, 90.0, 200.0, 311.0])
    for frac in (0.5, 0.99, 0.9999):
        rd = frac * rd_max
        uv = np.column_stack([cu + f * rd * np.cos(th), cv + f * rd * np.sin(th)])
        xyz = m(uv)
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        assert np.allclose(r, first_branch(rd, k1), rtol=1e-9, atol=0), (frac, r)
        assert np.allclose(np.arctan2(xyz[:, 1], xyz[:, 0]) % (2 * np.pi), th, atol=1e-9)
    for frac in (1.0001, 1.01, 1.1, 2.0, 1e6):
        rd = frac * rd_max
        u, v = cu + f * rd * math.cos(0.3), cv + f * rd * math.sin(0.3)
        with pytest.raises(MappingError) as exc:
            m((u, v))
        assert str(exc.value) == (
            f"pixel ({u:g}, {v:g}) is beyond the radius where the lens-k1 model's lens distortion folds back "
            f"({f * rd_max:.6g} px from its distortion centre ({cu:.1f}, {cv:.1f})): past it the distortion is not "
            "one-to-one, so no position there is meaningful; it cannot be mapped")


def test_beyond_the_fold_newton_returned_a_wrong_position():
    """The defect the check closes: past the fold, the undistortion (Newton from its series start)
    returned a finite point that is no solution at all (the distortion does not take it back)."""
    k1 = -0.2
    rd = 1.1 * fold_radius(k1)[1]
    x, y = undistort(np.array([rd]), np.array([0.0]), k1, 0.0, 0.0, 0.0, 0.0)
    back = distort_det(x, y, k1, 0.0, 0.0, 0.0, 0.0)[0]
    assert np.isfinite(x).all() and abs(back[0] - rd) > 0.1            # finite, and wrong
    m = radial_lens(k1)
    f, cu, cv = m.state["distortion_norm"]
    assert np.isfinite(m.forward(m.params, np.array([[cu + f * rd, cv]]), np.zeros(1))).all()
    with pytest.raises(MappingError, match="folds back"):
        m((cu + f * rd, cv))


def test_a_lens_without_a_fold_is_refused_where_its_undistortion_fails():
    """k1 > 0 never folds, but Newton from the series start diverges far out (at 5 half diagonals it
    returned r = 1270 for the true 2.3): inside the fast path's radius every pixel maps right; beyond
    it each pixel is verified on its own, mapped right where the undistortion converges to the one
    preimage, refused where it does not."""
    k1 = 0.2
    m = radial_lens(k1)
    f, cu, cv = m.state["distortion_norm"]
    R, kind, _ = m.domain_limits()[1:]
    assert fold_radius(k1) == (math.inf, math.inf) and kind == "verified" and 1.5 < R < 5.0
    for rd in np.linspace(0.01, 0.999 * R, 40):
        xyz = m((cu + f * rd, cv))
        assert xyz[0] == pytest.approx(first_branch(rd, k1), rel=1e-9)
    mapped = refused = 0
    for rd in np.linspace(R, 6.0, 200):
        try:
            xyz = m((cu + f * rd, cv))
        except MappingError as exc:
            assert "undistortion does not converge" in str(exc)
            refused += 1
        else:
            assert xyz[0] == pytest.approx(first_branch(rd, k1), rel=1e-9)     # never a wrong position
            mapped += 1
    assert mapped > 0 and refused > 0
    with pytest.raises(MappingError, match="undistortion does not converge"):
        m((cu + f * 5.0, cv))
    x, _ = undistort(np.array([5.0]), np.array([0.0]), k1, 0.0, 0.0, 0.0, 0.0)
    assert abs(x[0] - first_branch(5.0, k1)) > 100                      # the wrong answer it gave


def test_lens_with_tangential_terms_inside_its_fold():
    """With p1, p2 the fold is not a circle: the radius is verified along 16 directions; every pixel
    inside it maps to a point the distortion takes back to the pixel, on the near side of the fold."""
    from eyetohand.models.distortion import Distortion
    coefs = (-0.2, 0.01, 0.0, 1e-3, -2e-3)
    R, kind, _ = domain_limits(Distortion((0.0, 0.0), (1.0, 1.0), coefs, None))
    assert kind == "fold" and 0.8 * fold_radius(*coefs[:3])[1] < R < fold_radius(*coefs[:3])[1]
    rng = np.random.default_rng(3)
    rho, th = R * np.sqrt(rng.uniform(0, 1, 5000)), rng.uniform(0, 2 * np.pi, 5000)
    xd, yd = rho * np.cos(th), rho * np.sin(th)
    x, y = undistort(xd.copy(), yd.copy(), *coefs)
    bx, by, det = distort_det(x, y, *coefs)
    assert np.hypot(bx - xd, by - yd).max() < 1e-9 and det.min() > 0


def test_beyond_the_fast_radius_each_pixel_is_verified_on_its_own():
    """With p1, p2 the fast path's radius is the smallest fold over 16 sampled directions, in 3 %
    steps: pixels beyond it but in front of the fold along their own direction are mapped (they
    were refused, and with them check points of held-out mixed scene 12006), each to the point
    the distortion takes back to it; pixels past their fold are refused."""
    from eyetohand.models.distortion import Distortion, DistortionDomain, verify_undistortion

    coefs = (-0.2, 0.01, 0.0, 1e-3, -2e-3)
    dist = Distortion((0.0, 0.0), (1.0, 1.0), coefs, None)
    R = domain_limits(dist)[0]
    rng = np.random.default_rng(4)
    th = rng.uniform(0, 2 * np.pi, 4000)
    rho = rng.uniform(R, 1.2 * fold_radius(*coefs[:3])[1], 4000)
    xd, yd = rho * np.cos(th), rho * np.sin(th)
    good, x, y, det = verify_undistortion(dist, xd, yd)
    assert 200 < good.sum() < len(good) - 200                    # some beyond R are in front of the fold
    bx, by, d2 = distort_det(x[good], y[good], *coefs)
    assert np.hypot(bx - xd[good], by - yd[good]).max() < 1e-8 and d2.min() > 0

    class Toy(DistortionDomain):
        kind = "toy"

        def distortion(self):
            return dist

        def cached(self, key, make):
            return make()

    m = Toy()
    uv = np.column_stack([xd, yd])
    assert m.domain_check(uv[good], np.zeros(int(good.sum()))) is None
    i_bad = int(np.flatnonzero(~good)[0])
    i, why = m.domain_check(uv[: i_bad + 1], np.zeros(i_bad + 1))
    assert i == i_bad and "folds back" in why


def test_fitted_lens_fold_is_its_own_k1s():
    """A lens-k1 fitted to a barrel lens: its domain radius is the fold of its own fitted k1."""
    cell = CELLS["wide-angle"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, model="lens-k1")
    k1 = float(cal.model.params[8])
    assert k1 < 0
    f, cu, cv = cal.model.state["distortion_norm"]
    R = cal.model.domain_limits()[1]
    assert R == pytest.approx(fold_radius(k1)[1], rel=1e-12)
    inside = np.array([[cu + 0.999 * R * f, cv]])
    assert np.isfinite(cal.map(inside)).all()
    with pytest.raises(MappingError, match="folds back"):
        cal.map(np.array([[cu + 1.001 * R * f, cv]]))
    # every pixel of the image is inside it
    w, h = cell.camera.width, cell.camera.height
    U, V = np.meshgrid(np.linspace(0, w - 1, 50), np.linspace(0, h - 1, 50))
    assert cal.model.domain_check(np.column_stack([U.ravel(), V.ravel()]), np.zeros(2500)) is None


def tilted_camera(kind=PinholeRadialModel, k1: float = -0.01, tilt: float = 70.0) -> PinholeRadialModel:
    """A pinhole camera tilted ``tilt`` degrees from straight down: the plane's horizon is in its view."""
    a = math.radians(180.0 - tilt)                      # about x: looking down, then tilted
    R = rodrigues(a, 0.0, 0.0)
    assert abs(R[2][2] - math.cos(a)) < 1e-12
    # inv_f, cu, cv, k1, rx, ry, rz, tx, ty, tz_f: the robot centroid at depth 1 (tz_f = a = 1)
    params = np.array([0.8, 0.0, 0.0, k1, a, 0.0, 0.0, 0.0, 0.0, 1.0])
    if kind is PinholeModel:
        params = np.array([0.8, 0.0, 0.0, k1, 0.0, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, 0.0, 1.0])
    state = {"distortion_norm": [800.0, 640.0, 512.0], "xyz_norm": [1.0, 0.0, 0.0, 0.0], "z0": 0.0, "z_tol": 1e-6}
    return kind.from_state(params, state)


def depth(m, xyz: np.ndarray) -> np.ndarray:
    """Camera-frame depth (the pinhole's ``a + w (R Xn)_z``) of robot points: negative behind."""
    w, *_ = m.params
    a = m.params[-1]
    rx, ry, rz = m._unpack(m.params)[9:12]
    R = rodrigues(rx, ry, rz)
    s3, mx, my, mz = m.state["xyz_norm"]
    Xn = s3 * (xyz - [mx, my, mz])
    return a + w * (R[2][0] * Xn[:, 0] + R[2][1] * Xn[:, 1] + R[2][2] * Xn[:, 2])


@pytest.mark.parametrize("kind, k1", [(PinholeRadialModel, -0.01), (PinholeRadialModel, 0.0), (PinholeModel, -0.02)])
def test_pinhole_ray_behind_the_camera_is_refused(kind, k1):
    m = tilted_camera(kind, k1)
    rng = np.random.default_rng(5)
    uv = rng.uniform([-2000, -3000], [3000, 3000], (4000, 2))
    raw = m.forward(m.params, uv, np.zeros(len(uv)))
    d = depth(m, raw)
    # inside the lens's own domain (its fold radius), away from the horizon's thin band
    dist, R = m.domain_limits()[:2]
    rd = np.hypot(*((uv - dist.centre) * dist.scale).T)
    ok = rd < 0.999 * R
    front, behind = ok & (d > 1e-6) & (d < 1e6), ok & (d < 0)
    assert front.sum() > 500 and behind.sum() > 500
    for i in np.flatnonzero(front)[:300]:
        xyz = m(uv[i])
        assert np.allclose(xyz, raw[i], rtol=1e-9, atol=1e-12)      # (Newton stops per batch)
        assert np.allclose(m.project(m.params, xyz[None])[0], uv[i], atol=1e-6)   # it sees that point
    for i in np.flatnonzero(behind)[:300]:
        with pytest.raises(MappingError, match="beyond the horizon of the pinhole"):
            m(uv[i])


def test_multiheight_projection_behind_the_camera_is_refused():
    cell = CELLS["two-heights"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    m = MultiHeightModel.fit(pairs)
    P = np.append(m.params, 1.0).reshape(3, 4)
    rng = np.random.default_rng(6)
    uv = rng.uniform(-3e5, 3e5, (4000, 2))
    z = rng.uniform(*m.state["z_range"], len(uv))
    raw = m.forward(m.params, uv, z)
    s3, cx, cy, cz = m.state["xyz_norm"]
    w = (s3 * (raw - [cx, cy, cz])) @ P[2, :3] + 1.0                 # the projection's depth, 1 at the centroid
    front, behind = (w > 1e-6) & (w < 1e6), w < 0
    assert front.sum() > 300 and behind.sum() > 300
    for i in np.flatnonzero(front)[:200]:
        assert np.array_equal(m(uv[i], z[i]), raw[i])
    for i in np.flatnonzero(behind)[:200]:
        with pytest.raises(MappingError, match="beyond the horizon of the multiheight map"):
            m(uv[i], z[i])


@pytest.mark.parametrize("kind", list(MODELS) + ["homography+rbf", "lens-k1+rbf"])
def test_every_model_maps_its_whole_view(kind):
    """No model refuses a pixel of the simulated camera's image, or its calibration pixels."""
    cls = get_model(kind)
    cell = CELLS["two-heights" if cls.multi_height else "wide-angle"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, model=kind, outliers="none")
    w, h = cell.camera.width, cell.camera.height
    U, V = np.meshgrid(np.linspace(0, w - 1, 60), np.linspace(0, h - 1, 60))
    uv = np.vstack([np.column_stack([U.ravel(), V.ravel()]), pairs.uv])
    z = np.full(len(uv), float(np.mean(pairs.z)))
    assert cal.model.domain_check(uv, z) is None
    assert np.isfinite(cal.map(uv, z if cls.multi_height else None)).all()


def test_the_check_is_the_corrected_models_base():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, model="homography+rbf", outliers="none")
    line = cal.model.base_model.matrix()[2]
    u = -(line[1] * 500.0 + line[2]) / line[0]                        # the horizon at v = 500
    far = np.array([[u - abs(u) * 1e-3, 500.0], [u + abs(u) * 1e-3, 500.0]])
    beyond = int(np.argmin(far @ line[:2] + line[2]))
    with pytest.raises(MappingError, match="beyond the horizon of the homography"):
        cal.map(far[beyond])
    cal.map(far[1 - beyond])


def test_the_check_takes_any_memory_layout_and_names_the_first_point():
    m = get_model("homography").fit(homography_pairs())
    lens = radial_lens(-0.2)
    f, cu, cv = lens.state["distortion_norm"]
    rng = np.random.default_rng(8)
    for model, bad in ((m, np.array([0.0, -600.0])), (lens, np.array([cu + 2 * f, cv]))):
        uv = rng.uniform(0, 300, (70_000, 2)) if model is m else rng.uniform([cu - 50, cv - 50], [cu + 50, cv + 50],
                                                                            (70_000, 2))
        uv[[40_000, 66_000]] = bad                                  # in the second and third blocks
        z = np.zeros(len(uv))
        for arr in (uv, np.asfortranarray(uv), uv[::-1][::-1], np.repeat(uv, 2, axis=0)[::2]):
            got = model.domain_check(arr, z)
            assert got is not None and got[0] == 40_000, got
        assert model.domain_check(np.delete(uv, [40_000, 66_000], axis=0), z[:-2]) is None
