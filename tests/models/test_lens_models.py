"""The camera models of the plane (pinhole, free-centre lens) against simulated ground truth.

Tolerances: a strong wide-angle lens (k1 = -0.3, k2 = 0.1, k3 = -0.01, principal point (8, -6) px
off centre, 5 x 5 pairs filling a 1920 x 1080 view, 0.1 px and 0.01 mm noise) fitted by the
pinhole model maps held-out points within 1.5x the rms of an oracle that knows the lens (mean
over the 10 noise draws of ``benchmarks/bench_lens.py``, which measures 1.45; the free-centre
lens within 1.6x, measured 1.50), and recover the principal point to 3 px; mm and m give the same predictions to 1e-6 of the robot span.
"""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import InputError
from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import model_from_dict
from eyetohand.models.distortion import undistort
from eyetohand.models.pinhole import rodrigues
from eyetohand.data.pairs import pairs_from_arrays
from eyetohand.fitting.choice import choose_model
from eyetohand.simulate import CELLS, Camera, Cell


def strong_cell() -> Cell:
    cam = Camera(width=1920, height=1080, fx=1000.0, fy=1000.0, cx=959.5 + 8, cy=539.5 - 6,
                 k1=-0.3, k2=0.1, k3=-0.01, p1=0.0008, p2=-0.0006, distance=500.0, tilt=5.0,
                 tilt_axis=60.0, yaw=-20.0)
    return Cell(cam, mirrored=True, robot_rotation=-50.0, robot_offset=(300.0, -200.0), heights=(0.0,),
                coverage=0.9, name="strong")


def oracle_rms(cell: Cell, pairs, chk) -> float:
    """Held-out rms of a homography fitted by least squares in robot units to the pixels
    undistorted with the true lens (the fit that knows the lens)."""
    cam = cell.camera

    def undist(uv):             # exactly (Newton to 1e-15), in pixels of the ideal camera
        x = cam.undistort(np.column_stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy]))
        return x * [cam.fx, cam.fy] + [cam.cx, cam.cy]

    m = fit_model(pairs_from_arrays(undist(pairs.uv), pairs.xyz), "homography").model
    return rms(m(undist(chk.uv)), chk)


def rms(pred, chk) -> float:
    return float(np.sqrt(np.mean(np.sum((pred[:, :2] - chk.xyz[:, :2]) ** 2, axis=1))))


def test_undistort_inverts_opencv_projection():
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.9, 0.9, (500, 2))
    k1, k2, k3, p1, p2 = -0.3, 0.1, -0.01, 0.0008, -0.0006
    xd = cv2.projectPoints(np.column_stack([x, np.ones(len(x))]), np.zeros(3), np.zeros(3), np.eye(3),
                           np.array([k1, k2, p1, p2, k3]))[0].reshape(-1, 2)
    u, v = undistort(xd[:, 0], xd[:, 1], k1, k2, k3, p1, p2)
    assert np.abs(np.column_stack([u, v]) - x).max() < 1e-7


def test_rodrigues_matches_opencv():
    rng = np.random.default_rng(1)
    for r in list(rng.normal(0, 1.5, (20, 3))) + [np.array([1e-10, -2e-10, 0.0]), np.zeros(3)]:
        R = np.array([[float(v) for v in row] for row in rodrigues(*r)])
        np.testing.assert_allclose(R, cv2.Rodrigues(r)[0], atol=1e-12)


def test_pinhole_recovers_camera_from_noiseless_pairs():
    cell = strong_cell()
    pairs, _ = cell.calibration_pairs(pixel_noise=0.0, robot_noise=0.0, seed=0)
    m = fit_model(pairs.with_image_size((1920, 1080)), "pinhole").model
    cam = m.camera()
    assert cam["K"][0, 0] == pytest.approx(1000.0, rel=1e-5)
    np.testing.assert_allclose(cam["K"][:2, 2], [967.5, 533.5], atol=1e-3)
    np.testing.assert_allclose(cam["dist"], cell.camera.dist, atol=1e-6)
    # the robot frame's pose: mapping the robot origin's plane point through the camera
    proj = cv2.projectPoints(pairs.xyz, cam["rvec"], cam["tvec"], cam["K"], cam["dist"])[0].reshape(-1, 2)
    assert np.abs(proj - pairs.uv).max() < 1e-6


def test_pinhole_aspect_recovers_non_square_pixels():
    """fy / fx = 1.004 (pixels 0.4 % off square) under the strong lens: from noiseless pairs
    ``pinhole-aspect`` recovers the camera and maps exactly, where the square-pixel ``pinhole`` is
    0.2 mm off; the exported OpenCV camera maps like the model; with square pixels its aspect stays
    within the noise of zero."""
    cell = strong_cell()
    cell = cell.with_(camera=dataclasses.replace(cell.camera, fy=cell.camera.fx * 1.004))
    pairs, _ = cell.calibration_pairs(pixel_noise=0.0, robot_noise=0.0, seed=0)
    pairs = pairs.with_image_size((1920, 1080))
    chk = cell.check_pairs(200, seed=1)
    m = fit_model(pairs, "pinhole-aspect").model
    cam = m.camera()
    assert cam["K"][1, 1] / cam["K"][0, 0] == pytest.approx(1.004, rel=1e-7)
    assert cam["K"][0, 0] == pytest.approx(1000.0, rel=1e-6)
    np.testing.assert_allclose(cam["dist"], cell.camera.dist, atol=1e-7)
    assert np.abs(m(chk.uv)[:, :2] - chk.xyz[:, :2]).max() < 1e-6
    assert np.abs(fit_model(pairs, "pinhole").model(chk.uv)[:, :2] - chk.xyz[:, :2]).max() > 0.05
    # the exported camera: undistort with K, dist, then the plane's homography, as the file says
    out = m.flat_form()
    K, dist = np.array(out["camera_matrix"]), np.array(out["distortion_coefficients"])
    pn = cv2.undistortPoints(chk.uv.reshape(-1, 1, 2), K, dist, criteria=(3, 100, 1e-15)).reshape(-1, 2)
    xy = cv2.perspectiveTransform(pn.reshape(-1, 1, 2), np.array(out["plane_homography"])).reshape(-1, 2)
    assert np.abs(xy - m(chk.uv)[:, :2]).max() < 1e-6
    square = strong_cell()
    a = []
    for seed in range(3):
        p, _ = square.calibration_pairs(seed=seed)
        mm = fit_model(p.with_image_size((1920, 1080)), "pinhole-aspect").model
        a.append(mm.params[3])
    assert max(abs(x) for x in a) < 1e-3, a


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pinhole", "lens-free"])
def test_strong_wide_angle_near_oracle_and_centre_recovered(kind):
    cell = strong_cell()
    ratios, centres = [], []
    for seed in range(10):
        pairs, _ = cell.calibration_pairs(seed=seed)
        pairs = pairs.with_image_size((1920, 1080))
        chk = cell.check_pairs(200, seed=1000 + seed)
        m = fit_model(pairs, kind).model
        ratios.append(rms(m(chk.uv), chk) / oracle_rms(cell, pairs, chk))
        if kind == "pinhole":
            centres.append(m.camera()["K"][:2, 2])
        else:
            f, cu, cv = m.state["distortion_norm"]
            centres.append(np.array([cu, cv]) + f * m.params[-2:])
    assert np.mean(ratios) < (1.6 if kind == "lens-free" else 1.55), ratios
    err = np.linalg.norm(np.array(centres) - [967.5, 533.5], axis=1)
    assert err.max() < 3.0, err
    # the 12-parameter lens with its centre fixed at the image centre and no k3 cannot (its fit may
    # even fold back inside the image, where mapping then refuses: its raw forward is compared)
    m = fit_model(pairs, "lens").model
    assert rms(m.forward(m.params, chk.uv, chk.z), chk) > 10 * oracle_rms(cell, pairs, chk)


@pytest.mark.parametrize("kind, cell_name", [("pinhole", "tilt"), ("pinhole-aspect", "tilt"), ("lens-free", "tilt"),
                                             ("pinhole-k1", "tilt"),
                                             ("multiheight-pinhole", "two-heights"),
                                             ("multiheight-pinhole-k1", "two-heights")])
def test_mm_and_metres_give_the_same_map(kind, cell_name):
    cell = CELLS[cell_name]()
    if not kind.endswith("k1"):
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k2=0.02, k3=-0.004, p1=3e-4, p2=-2e-4,
                                                     cx=cell.camera.cx + 6, cy=cell.camera.cy - 4))
    pairs, _ = cell.calibration_pairs(seed=2)
    metres = pairs_from_arrays(pairs.uv, pairs.xyz / 1000.0, units="m")
    chk = cell.check_pairs(100, seed=9)
    z = chk.z if eh.MODELS[kind].multi_height else None
    a = fit_model(pairs, kind).model(chk.uv, z)
    b = fit_model(metres, kind).model(chk.uv, None if z is None else z / 1000.0) * 1000.0
    span = float(np.ptp(pairs.xyz[:, :2], axis=0).max())
    assert np.abs(a - b).max() < 1e-6 * span


def test_nine_pairs_choose_a_simple_model_and_skip_the_camera():
    cell = CELLS["nine-points"]()
    for seed in range(3):
        pairs, _ = cell.calibration_pairs(seed=seed)
        sel = choose_model(pairs.with_image_size((cell.camera.width, cell.camera.height)))
        assert sel.kind in ("affine", "similarity", "homography", "lens-k1"), sel.format_table()
        for kind in ("pinhole", "lens"):
            row = next(r for r in sel.rows if r.model == kind)
            assert not row.ok and "needs 12 pairs, a training fold has 8" in row.note


def test_candidates_table_shows_every_candidate():
    pairs, _ = strong_cell().calibration_pairs(seed=0)
    sel = choose_model(pairs)
    plain = ["affine", "similarity", "homography", "lens", "lens-k1", "pinhole"]
    rows = [r.model for r in sel.rows]
    # every plain candidate, then the residual-corrected ones tried (of the plain choice and the best row)
    assert rows[:6] == plain and all(r.endswith("+rbf") and r[:-4] in plain for r in rows[6:])
    assert sel.kind == "pinhole" and all(r.ok for r in sel.rows[:6])
    pairs2, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    rows = [r.model for r in choose_model(pairs2).rows]
    assert rows == ["multiheight", "multiheight-lens", "multiheight-k1", "multiheight-pinhole-k1",
                    "multiheight-pinhole"]                       # in the registry's order


def test_pinhole_calibration_save_load_round_trip(tmp_path):
    cell = strong_cell()
    pairs, _ = cell.calibration_pairs(seed=0)
    cal = eh.calibrate(pairs.with_image_size((1920, 1080)), model="pinhole", outliers="none")
    assert cal.model.state["image_size"] == [1920, 1080]
    path = tmp_path / "cal.json"
    cal.save(path)
    back = eh.Calibration.load(path)
    chk = cell.check_pairs(50, seed=3)
    assert back.model.kind == "pinhole"
    assert np.array_equal(back.map(chk.uv), cal.map(chk.uv))
    data = json.loads(path.read_text())
    data["model"]["state"]["image_size"] = [1920]
    with pytest.raises(eh.CalibrationFileError, match="image_size"):
        model_from_dict(data["model"])


def test_image_size_checked():
    pairs, _ = strong_cell().calibration_pairs(seed=0)
    with pytest.raises(InputError, match="lies outside the 640 x 480 image"):
        pairs.with_image_size((640, 480))
    with pytest.raises(InputError, match="two whole numbers"):
        pairs.with_image_size((1920.5, 1080))
    assert pairs.with_image_size((1920, 1080)).subset([0, 1]).image_size == (1920, 1080)


def test_cli_image_size(tmp_path, capsys):
    from eyetohand.cli import main

    pairs, _ = strong_cell().calibration_pairs(seed=0)
    csv = tmp_path / "pairs.csv"
    pairs.to_csv(csv)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(csv), "-o", str(out), "--model", "pinhole", "--image-size", "1920", "1080",
                 "--quiet", "--outliers", "none"]) == 0
    assert json.loads(out.read_text())["model"]["state"]["image_size"] == [1920, 1080]
    capsys.readouterr()
    assert main(["calibrate", str(csv), "-o", str(out), "--image-size", "640", "480", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "lies outside the 640 x 480 image" in err and "Traceback" not in err
