"""The conventional method of the paper's reference [19] (``eyetohand.analysis.baseline``) against ground truth.

Ground truth: simulated cells whose camera the method can represent exactly (square pixels, the
principal point at the image centre, the lens terms it fits) give noise-free pairs that it must map
exactly; on any pairs the mapped robot point must project back to its pixel through the fitted camera
(``cv2.projectPoints``, an independent implementation of the projection the mapping inverts).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand import DegenerateError, InputError, MappingError
from eyetohand.analysis import baseline
from eyetohand.simulate import CELLS


def _size(cell):
    return (cell.camera.width, cell.camera.height)


def _reproject(ref: baseline.ConventionalCalibration, xyz: np.ndarray) -> np.ndarray:
    obj = (xyz - ref.centre) * ref.scale
    uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), ref.rvec, ref.tvec, ref.K, ref.dist)
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("with_size", [True, False])
def test_noise_free_exact_on_a_camera_it_can_represent(with_size):
    # tilt cell: k1 only, square pixels, principal point at the image centre; its grid is centred on
    # the principal point, so the bounding-box centre is the principal point too
    cell = CELLS["tilt"]()
    pairs, _ = cell.calibration_pairs(seed=0, pixel_noise=0, robot_noise=0)
    ref = baseline.fit(pairs, _size(cell) if with_size else None)
    assert ref.principal_point_source == ("image centre" if with_size else "bounding box of the calibration pixels")
    np.testing.assert_allclose(ref.K[:2, 2], [cell.camera.cx, cell.camera.cy], atol=1e-9)
    assert ref.K[0, 0] == pytest.approx(cell.camera.fx, rel=1e-6) and ref.K[1, 1] == ref.K[0, 0]
    np.testing.assert_allclose(ref.dist, [cell.camera.k1, 0, 0, 0, 0], atol=1e-6)
    assert ref.reprojection_rms < 1e-6                                  # px
    chk = cell.check_pairs(200, seed=5)
    np.testing.assert_allclose(ref.map(chk.uv), chk.xyz, atol=1e-6)     # mm
    assert ref.map(chk.uv[0]).shape == (3,)


def test_all_five_lens_terms_when_asked():
    # the strong wide-angle lens with its principal point put at the image centre: k1..k3, p1, p2 free
    cell = CELLS["strong-wide-angle"]()
    cell = cell.with_(camera=dataclasses.replace(cell.camera, cx=None, cy=None))
    pairs, _ = cell.calibration_pairs(seed=0, pixel_noise=0, robot_noise=0)
    ref = baseline.fit(pairs, _size(cell), radial=3, tangential=True)
    np.testing.assert_allclose(ref.dist, cell.camera.dist, atol=1e-6)
    chk = cell.check_pairs(200, seed=5)
    np.testing.assert_allclose(ref.map(chk.uv), chk.xyz, atol=1e-5)
    # the default (k1, k2) cannot follow that lens: what is left is its misfit, not noise
    default = baseline.fit(pairs, _size(cell))
    assert np.abs(default.map(chk.uv) - chk.xyz).max() > 1e-2
    assert "CALIB_FIX_K3" in default.flags and "CALIB_ZERO_TANGENT_DIST" in default.flags
    assert default.n_params == 9 and ref.n_params == 12


@pytest.mark.parametrize("name", ["strong-wide-angle", "outliers", "paper-like"])
def test_mapped_points_project_back_to_their_pixels(name):
    cell = CELLS[name]()
    pairs, _ = cell.calibration_pairs(seed=3)
    ref = baseline.fit(pairs, _size(cell))
    chk = cell.check_pairs(100, seed=9)
    xyz = ref.map(chk.uv)
    assert np.abs(xyz[:, 2] - pairs.z[0]).max() == 0
    np.testing.assert_allclose(_reproject(ref, xyz), chk.uv, atol=1e-6)      # px
    # the reported rms is the reprojection error of the calibration pairs
    e = np.linalg.norm(_reproject(ref, pairs.xyz) - pairs.uv, axis=1)
    assert ref.reprojection_rms == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-6)


def test_robot_unit_does_not_change_the_answer():
    m = CELLS["metres"]()
    mm = m.with_(units="mm", heights=(200.0,), robot_noise=0.01)
    pm, _ = m.calibration_pairs(seed=2)
    pmm, _ = mm.calibration_pairs(seed=2)
    np.testing.assert_allclose(pm.xyz * 1000, pmm.xyz, rtol=0, atol=1e-9)
    chk = m.check_pairs(100, seed=4)
    a = baseline.fit(pm, _size(m)).map(chk.uv) * 1000
    b = baseline.fit(pmm, _size(mm)).map(chk.uv)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)                       # mm


def test_several_heights():
    cell = CELLS["two-heights"]()
    pairs, _ = cell.calibration_pairs(seed=0, pixel_noise=0, robot_noise=0)
    ref = baseline.fit(pairs, _size(cell))
    assert ref.multi_height and len(ref.heights) == 2
    chk = cell.check_pairs(100, seed=6)                                       # at z = 40, between the two
    np.testing.assert_allclose(ref.map(chk.uv, chk.z), chk.xyz, atol=1e-6)
    with pytest.raises(MappingError, match="several heights; give the height z"):
        ref.map(chk.uv)
    with pytest.raises(MappingError, match=r"point 0 asks for z = 200; .*calibrated heights \[0, 80\]"):
        ref.map(chk.uv, 200.0)


def test_one_height_maps_there_only():
    cell = CELLS["tilt"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    ref = baseline.fit(pairs, _size(cell))
    uv = cell.check_pairs(5, seed=1).uv
    np.testing.assert_array_equal(ref.map(uv), ref.map(uv, 50.0))
    with pytest.raises(MappingError, match="point 2 asks for z = 60; this calibration holds for the working height z = 50 only"):
        ref.map(uv, [50, 50, 60, 50, 50])


def test_image_size_carried_by_the_pairs_is_used():
    cell = CELLS["strong-wide-angle"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    if not hasattr(pairs, "with_image_size"):
        pytest.skip("PointPairs carries no image size in this version")
    a = baseline.fit(pairs.with_image_size(_size(cell)))
    b = baseline.fit(pairs, _size(cell))
    np.testing.assert_array_equal(a.K, b.K)


def test_to_dict_is_json():
    import json
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=0)
    d = baseline.fit(pairs, (1280, 1024)).to_dict()
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert d["image_size"] == [1280, 1024] and d["principal_point_source"] == "image centre"


def test_bad_input_one_message_each():
    cell = CELLS["tilt"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    with pytest.raises(InputError, match=r"needs at least 5 pairs for its 9 unknowns .*; got 4"):
        baseline.fit(pairs.subset(range(4)))
    with pytest.raises(InputError, match=r"needs at least 7 pairs for its 12 unknowns .*; got 6"):
        baseline.fit(pairs.subset(range(6)), radial=3, tangential=True)
    two, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    with pytest.raises(InputError, match="needs at least 6 pairs"):
        baseline.fit(two.subset([0, 1, 2, 16, 17]))
    with pytest.raises(InputError, match="`pairs` must be PointPairs"):
        baseline.fit(np.zeros((10, 5)))
    with pytest.raises(InputError, match="`radial` must be 1, 2 or 3"):
        baseline.fit(pairs, radial=4)
    with pytest.raises(InputError, match=r"`image_size` must be \(width, height\)"):
        baseline.fit(pairs, image_size=1280)
    with pytest.raises(InputError, match="`image_size` width must be an integer of at least 2 pixels; got 12.5"):
        baseline.fit(pairs, image_size=(12.5, 1024))
    with pytest.raises(InputError, match=r"pair 4 \(id '4'\): pixel \(1.*\) is outside the image of 1000 x 1024 px"):
        baseline.fit(pairs, image_size=(1000, 1024))
    line = eh.pairs_from_arrays(np.column_stack([np.arange(8.0) * 10, np.arange(8.0) * 5]),
                                np.column_stack([np.arange(8.0), np.arange(8.0) * 3, np.zeros(8)]))
    with pytest.raises(DegenerateError, match="not all on one line"):
        baseline.fit(line)
    ref = baseline.fit(pairs, (1280, 1024))
    with pytest.raises(InputError, match=r"`uv` must have shape \(N, 2\)"):
        ref.map(np.zeros((3, 3)))
    with pytest.raises(InputError, match="`uv` row 1 is not finite"):
        ref.map([[1.0, 2.0], [np.nan, 3.0]])
    with pytest.raises(InputError, match="`z` entry 0 is not finite"):
        ref.map([[1.0, 2.0]], np.inf)


def test_paper_data_reference19():
    # the paper gives no image size: the principal point is the centre of Table 1's pixel box
    d = eh.datasets.paper()
    ref = baseline.fit(d.calibration)
    box = (d.calibration.uv.min(axis=0) + d.calibration.uv.max(axis=0)) / 2
    np.testing.assert_allclose(ref.K[:2, 2], box, atol=1e-9)
    xyz = ref.map(d.check.uv)
    np.testing.assert_allclose(_reproject(ref, xyz), d.check.uv, atol=1e-6)
    e = np.linalg.norm(_reproject(ref, d.calibration.xyz) - d.calibration.uv, axis=1)
    assert ref.reprojection_rms == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-6)
