"""The virtual cell: exact geometry, handedness, units, noise and outliers as set."""

import json

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.simulate import CELLS, Camera, Cell


@pytest.mark.parametrize("name", list(CELLS))
def test_project_backproject_round_trip(name):
    cell = CELLS[name]()
    chk = cell.check_pairs(200, seed=3)
    # pixels -> plane -> pixels, to 1e-9 px
    np.testing.assert_allclose(cell.project(chk.xyz), chk.uv, atol=1e-9, rtol=0)
    # robot -> pixel -> robot at every work-plane height, to 1e-9 robot units (scaled)
    for h in cell.heights:
        xyz = cell.backproject(chk.uv, h)
        back = cell.backproject(cell.project(xyz), h)
        np.testing.assert_allclose(back, xyz, atol=1e-9 * cell.scale ** -1 * 1e3, rtol=0)
        assert np.all(xyz[:, 2] == h)


@pytest.mark.parametrize("name", ["wide-angle", "strong-wide-angle", "tilt", "metres"])
def test_projection_matches_opencv(name):
    cell = CELLS[name]()
    chk = cell.check_pairs(50, seed=5)
    rvec, tvec = cell.rvec_tvec()
    uv, _ = cv2.projectPoints(chk.xyz * cell.scale, rvec, tvec, cell.camera.K, cell.camera.dist)
    np.testing.assert_allclose(uv[:, 0], cell.project(chk.xyz), atol=1e-8)


def test_undistort_strong_barrel_exact():
    cam = CELLS["wide-angle"]().camera
    rng = np.random.default_rng(0)
    xn = rng.uniform(-0.6, 0.6, (500, 2))
    np.testing.assert_allclose(cam.undistort(cam.distort(xn)), xn, atol=1e-13, rtol=0)


def test_strong_wide_angle_preset_is_what_it_says():
    # the accuracy issue's strong lens: k1 -0.3, k2 0.1, k3 -0.01 (OpenCV normalised), small tangential
    # terms, principal point several px off the image centre, 5 x 5 pairs filling a 1920 x 1080 view
    cell = CELLS["strong-wide-angle"]()
    cam = cell.camera
    assert (cam.width, cam.height) == (1920, 1080)
    assert (cam.k1, cam.k2, cam.k3) == (-0.3, 0.1, -0.01)
    assert 0 < abs(cam.p1) <= 1e-3 and 0 < abs(cam.p2) <= 1e-3
    off = np.hypot(cam.cx - (cam.width - 1) / 2, cam.cy - (cam.height - 1) / 2)
    assert 3 <= off <= 15                                              # px
    pairs, _ = cell.calibration_pairs(seed=0)
    assert len(pairs) == 25
    span = np.ptp(pairs.uv, axis=0)
    assert span[0] >= 0.85 * cam.width and span[1] >= 0.85 * cam.height
    # strong: the corner of the view is displaced by over 10 % of its radius; and the lens stays
    # invertible (distorted radius increasing) out to the corners, so every pixel has one ray
    corner = np.array([[0.0, 0.0]])
    xd = (corner - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
    xn = cam.undistort(xd)
    assert np.linalg.norm(xn) / np.linalg.norm(xd) > 1.10
    r = np.linspace(0, 1.05 * np.linalg.norm(xn), 400)
    rd = np.linalg.norm(cam.distort(np.column_stack([r, np.zeros_like(r)])), axis=1)
    assert np.all(np.diff(rd) > 0)


def test_presets_of_the_accuracy_issue():
    nine, _ = CELLS["nine-points"]().calibration_pairs(seed=0)
    cam = CELLS["nine-points"]().camera
    assert len(nine) == 9 and 0 < abs(cam.k1) <= 0.1 and cam.k2 == cam.k3 == cam.p1 == cam.p2 == 0  # mild lens
    two, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    assert len(two.heights()) == 2
    metres, _ = CELLS["metres"]().calibration_pairs(seed=0)
    assert metres.units == "m" and np.ptp(metres.xyz[:, :2], axis=0).max() < 2.0     # metres, not mm


def test_handedness_and_mirrored_preset():
    assert CELLS["mirrored"]().handedness == -1
    assert CELLS["paper-like"]().handedness == -1       # like the paper's data
    assert CELLS["tilt"]().handedness == 1
    cell = CELLS["mirrored"]()
    flipped = cell.with_(mirrored=False)
    chk = cell.check_pairs(20, seed=0)
    a = cell.backproject(chk.uv, cell.heights[0])
    b = flipped.backproject(chk.uv, cell.heights[0])
    # the same world point, robot frame turned 180 deg about x: x kept, y and z negated
    np.testing.assert_allclose(b[:, 0], a[:, 0], atol=1e-9)
    # paper's data: local Jacobian of uv -> xy has a negative determinant
    d = eh.datasets.paper().calibration
    A = np.column_stack([d.uv, np.ones(len(d))])
    coef, *_ = np.linalg.lstsq(A, d.xyz[:, :2], rcond=None)
    assert np.linalg.det(coef[:2]) < 0


def test_metres_scaling():
    mm = CELLS["metres"]().with_(units="mm", heights=(200.0,), robot_noise=0.01)
    m = CELLS["metres"]()
    pm, _ = m.calibration_pairs(seed=4)
    pmm, _ = mm.calibration_pairs(seed=4)
    assert pm.units == "m" and pmm.units == "mm"
    np.testing.assert_allclose(pm.xyz * 1000.0, pmm.xyz, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(pm.uv, pmm.uv, atol=1e-9)


def test_noise_statistics_match_settings():
    cell = CELLS["tilt"]()
    sp, sr = 0.3, 0.02
    pix, rob = [], []
    for seed in range(20):
        pairs, info = cell.calibration_pairs(grid=(6, 6), pixel_noise=sp, robot_noise=sr, seed=seed)
        # the recorded pixel minus the projection of the actual robot position is the pixel noise
        e = pairs.uv - cell.project(pairs.xyz + info["robot_noise"])
        np.testing.assert_allclose(e, info["pixel_noise"], atol=1e-9)
        pix.append(e)
        rob.append(info["robot_noise"])
    pix, rob = np.concatenate(pix), np.concatenate(rob)
    # 1440 and 2160 samples: std within 5 % (about 3 standard errors)
    assert abs(pix.std() / sp - 1) < 0.05
    assert abs(rob.std() / sr - 1) < 0.05
    assert abs(pix.mean()) < 0.03 and abs(rob.mean()) < 0.002


def test_noise_free_pairs_are_exact():
    cell = CELLS["wide-angle"]()
    pairs, info = cell.calibration_pairs(pixel_noise=0, robot_noise=0, seed=0)
    np.testing.assert_allclose(cell.project(pairs.xyz), pairs.uv, atol=1e-9)


def test_outliers_planted_exactly():
    cell = CELLS["outliers"]()
    pairs, info = cell.calibration_pairs(seed=7)
    assert len(pairs) == 25 and len(info["outlier_ids"]) == 3
    e = np.linalg.norm(pairs.uv - info["uv_true"] - info["pixel_noise"], axis=1)
    flagged = {pairs.ids[i] for i in np.nonzero(e > 1e-9)[0]}
    assert flagged == set(info["outlier_ids"])
    assert np.all((e[info["outlier_index"]] >= 5) & (e[info["outlier_index"]] <= 30))


def test_seeded_bit_reproducible():
    cell = CELLS["two-heights"]()
    a, _ = cell.calibration_pairs(seed=11)
    b, _ = cell.calibration_pairs(seed=11)
    c, _ = cell.calibration_pairs(seed=12)
    assert np.array_equal(a.uv, b.uv) and np.array_equal(a.xyz, b.xyz)
    assert not np.array_equal(a.uv, c.uv)
    np.testing.assert_allclose(a.heights(), [0.0, 80.0])
    assert cell.check_pairs(10).z[0] == 40.0


def test_random_points_cover_fraction():
    cell = Cell(Camera(), coverage=0.5)
    pairs, _ = cell.calibration_pairs(n=400, seed=0)
    w, h = cell.camera.width - 1, cell.camera.height - 1
    assert pairs.uv[:, 0].min() >= cell.camera.cx - 0.25 * w - 0.5
    assert pairs.uv[:, 0].max() <= cell.camera.cx + 0.25 * w + 0.5
    assert np.ptp(pairs.uv[:, 1]) > 0.45 * h


def test_cli_writes_readable_files(tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--cell", "outliers", "--grid", "4x5", "--seed", "3", "-o", str(out)]) == 0
    cal = eh.load_pairs(out / "calibration.csv")
    chk = eh.load_pairs(out / "check.csv")
    truth = json.loads((out / "truth.json").read_text())
    cell = CELLS["outliers"]()
    ref, info = cell.calibration_pairs(grid=(4, 5), seed=3)
    np.testing.assert_array_equal(cal.uv, ref.uv)
    np.testing.assert_array_equal(cal.xyz, ref.xyz)
    assert truth["outlier_ids"] == info["outlier_ids"] and len(truth["outlier_ids"]) == 3
    np.testing.assert_allclose(cell.project(chk.xyz), chk.uv, atol=1e-9)
    assert truth["camera"]["fx"] == cell.camera.fx


def test_cli_metres_and_bad_grid(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["simulate", "--cell", "metres", "--n", "12", "-o", str(out)]) == 0
    assert len(eh.load_pairs(out / "calibration.csv")) == 12
    with pytest.raises(SystemExit):
        main(["simulate", "--grid", "3", "-o", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()


def test_two_heights_noise_free_pixels_distinct():
    cell = CELLS["two-heights"]()
    pairs, _ = cell.calibration_pairs(pixel_noise=0, robot_noise=0, seed=0)   # loads: no shared pixel
    a, b = pairs.uv[pairs.z == 0.0], pairs.uv[pairs.z == 80.0]
    assert len(a) == len(b) == 16
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    assert d.min() > 10
    w, h = cell.camera.width, cell.camera.height
    assert pairs.uv.min() >= 0 and pairs.uv[:, 0].max() <= w - 1 and pairs.uv[:, 1].max() <= h - 1
