"""The inverse map: Calibration.inverse(xyz) -> uv for every model kind, the tool offset and several
heights, and its refusals.

Round trip: pixels inside the calibrated area are mapped to robot points and back; every kind of
the registry and every corrected kind returns them within 1e-6 px (the closed forms to rounding,
1e-10 px here; Newton's method stops after a step below 1e-10 px times the pixel's size).
"""

from __future__ import annotations

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import MappingError
from eyetohand.models import CORRECTED_KINDS, MODELS, get_model
from eyetohand.models.homography import HomographyModel
from eyetohand.models.lens import RadialLensModel
from eyetohand.models.poly import Poly2Model
from eyetohand.simulate import CELLS

#: round-trip tolerance, px
ROUND_TRIP_PX = 1e-6


@pytest.fixture(scope="module")
def cells():
    one, _ = CELLS["wide-angle"]().calibration_pairs(seed=0)
    two, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    return one, two


def _inside_grid(cal: eh.Calibration, n: int = 15) -> np.ndarray:
    """Pixels of an n x n grid over the calibrated area's bounding box that are inside the area."""
    hull = cal.hull()
    lo, hi = hull.min(axis=0), hull.max(axis=0)
    U, V = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    uv = np.column_stack([U.ravel(), V.ravel()])
    return uv[cal.inside(uv)]


@pytest.mark.parametrize("kind", list(MODELS) + CORRECTED_KINDS)
def test_round_trip_every_kind(kind, cells):
    """uv -> xyz -> uv within 1e-6 px inside the calibrated area (z per point at several heights)."""
    cls = get_model(kind)
    one, two = cells
    pairs = two if cls.multi_height else one
    cal = eh.calibrate(pairs, model=kind, outliers="none")
    uv = _inside_grid(cal)
    assert len(uv) > 100
    if cls.multi_height:
        z = np.random.default_rng(1).uniform(pairs.z.min(), pairs.z.max(), len(uv))
        xyz = cal.map(uv, z)
        np.testing.assert_allclose(xyz[:, 2], z, rtol=0, atol=0)
    else:
        xyz = cal.map(uv)
    back = cal.inverse(xyz)
    assert np.abs(back - uv).max() < ROUND_TRIP_PX
    # one point: a (2,) pixel
    one_back = cal.inverse(xyz[3])
    assert one_back.shape == (2,) and np.abs(one_back - uv[3]).max() < ROUND_TRIP_PX


def test_round_trip_with_tool_offset():
    """With a tool offset the position to command at angle rz maps back to the pixel at that angle."""
    cell = CELLS["tilt"]()
    pairs, info = cell.rotation_pairs(offset=(25.0, -10.0), seed=0)
    cal = eh.calibrate(pairs, model="homography", outliers="none")
    assert cal.tool_offset is not None
    uv = _inside_grid(cal)
    rz = np.linspace(-90.0, 90.0, len(uv))
    cmd = cal.map(uv, rz=rz)
    assert np.abs(cal.inverse(cmd, rz=rz) - uv).max() < ROUND_TRIP_PX
    ref = cal.map(uv)                                   # at the reference angle
    assert np.abs(cal.inverse(ref) - uv).max() < ROUND_TRIP_PX
    # at another angle the same commanded position shows the target elsewhere, by the offset's turn
    moved = cal.inverse(ref, rz=90.0)
    assert np.abs(moved - uv).max() > 10.0


def test_one_angle_calibration_refuses_other_angles():
    cell = CELLS["tilt"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    pairs = eh.pairs_from_arrays(pairs.uv, pairs.xyz, rz=np.full(len(pairs), 15.0))
    cal = eh.calibrate(pairs, model="homography", outliers="none")
    xyz = cal.map(pairs.uv[:3])
    assert np.abs(cal.inverse(xyz, rz=15.0) - pairs.uv[:3]).max() < ROUND_TRIP_PX
    with pytest.raises(MappingError, match="rz"):
        cal.inverse(xyz, rz=40.0)


def test_single_height_refuses_another_height():
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, model="lens-k1", outliers="none")
    xyz = cal.map(pairs.uv[:4])
    xyz[2, 2] += 50.0
    with pytest.raises(MappingError, match=r"working height z = 50 only \(point 2 asks for z = 100\)"):
        cal.inverse(xyz)


def test_homography_refuses_a_point_beyond_the_horizon():
    """A robot point on the far side of the image's vanishing line is behind the camera: no pixel."""
    # x = u / (1 + u/1000): u = 1000 x / (1000 - x); points with x >= 1000 have no pixel in front
    uvs = [1.0, 0.0, 0.0]
    m = HomographyModel(np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1e-3, 0.0]),
                        {"uv_norm": uvs, "xy_norm": uvs, "z0": 0.0, "z_tol": 1e-6})
    good = m.inverse(np.array([[500.0, 20.0, 0.0]]))
    np.testing.assert_allclose(m(good), [[500.0, 20.0, 0.0]], rtol=1e-12)
    with pytest.raises(MappingError, match="horizon") as e:
        m.inverse(np.array([[10.0, 0.0, 0.0], [2000.0, 0.0, 0.0]]))
    assert e.value.index == 1 and "has no pixel" in str(e.value)


def test_lens_refuses_a_point_whose_pixel_is_beyond_the_fold():
    """A strong barrel lens folds back beyond a radius: a robot point farther out than the fold's
    image has no pixel (its distorted point's undistortion would be another point)."""
    state = {"distortion_norm": [100.0, 0.0, 0.0], "xy_norm": [1.0, 0.0, 0.0], "z0": 0.0, "z_tol": 1e-6}
    m = RadialLensModel(np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, -0.2]), state)
    # the radial fold of k1 = -0.2: undistorted radius 1/sqrt(0.6) = 1.29 (robot units here)
    inside = m.inverse(np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(m(inside)[:, :2], [[1.0, 0.0]], atol=1e-9)
    with pytest.raises(MappingError, match="folds back"):
        m.inverse(np.array([[0.5, 0.5, 0.0], [1.6, 0.0, 0.0]]))


def test_newton_refuses_a_point_the_polynomial_never_reaches():
    """x = u + u^2 / 400 (normalised units 1) has its minimum -100 at u = -200: x = -150 has no
    pixel, and Newton's method does not converge to one."""
    T = 6                                    # terms 1, u, v, u^2, uv, v^2
    params = np.zeros(2 * T)
    params[1], params[3] = 1.0, 1.0 / 400.0   # x
    params[T + 2] = 1.0                       # y = v
    norm = [1.0, 0.0, 0.0]
    m = Poly2Model(params, {"uv_norm": norm, "xy_norm": norm, "z0": 0.0, "z_tol": 1e-6})
    ok = m.inverse(np.array([[50.0, 3.0, 0.0]]))
    np.testing.assert_allclose(m(ok)[:, :2], [[50.0, 3.0]], atol=1e-9)
    assert ok[0, 0] > -200.0                     # the root on the branch of the start
    with pytest.raises(MappingError, match="did not converge"):
        m.inverse(np.array([[50.0, 3.0, 0.0], [-150.0, 0.0, 0.0]]))


def test_inverse_of_the_paper_model_is_its_eq_9():
    """The paper's model: the pixel of a robot point is rows 1-2 of eq. (9), B (x, y, z, 1)."""
    d = eh.datasets.paper()
    cal = eh.calibrate(d.calibration, model="paper", outliers="none")
    B = cal.model.B
    xyz = d.check.xyz
    X = np.column_stack([xyz, np.ones(len(xyz))])
    np.testing.assert_allclose(cal.inverse(xyz), X @ B[:2].T, rtol=1e-12)


def test_inverse_checks_its_argument():
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, model="affine", outliers="none")
    with pytest.raises(eh.InputError, match=r"\(N, 3\)"):
        cal.inverse(np.zeros((4, 2)))
    with pytest.raises(eh.InputError, match="row 1 is not finite"):
        cal.model.inverse(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
