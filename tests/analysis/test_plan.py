"""Point planning: the grid over the area, model-driven density, rotation poses, the predicted error.

Stated tolerances: positions lie inside the area inset by the margin to 1e-9 of its span; a
planned grid predicts at least 10x less error than nine positions in the middle fifth of the area
(measured, rms over the area: 12.5x for the homography; for lens the middle plan leaves the
distortion unconstrained, 1e3 mm and worse); nine positions on a line are refused with the
model's reason; the predicted 1-sigma error agrees with the simulated check error (20 noise draws)
to 25 % (measured: -3 % to +8 %).
"""

import csv

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.models import MODELS
from eyetohand.analysis.plan import (
    area_corners,
    bilinear,
    evaluate,
    parse_corners,
    plan,
    read_positions,
    side_lengths,
)
from eyetohand.simulate import CELLS

CORNERS3 = [[100.0, -200.0, 50.0], [500.0, -200.0, 50.0], [500.0, 100.0, 50.0]]


def st_of(c4, xy):
    """(s, t) of points ``xy`` (N, 2) in a parallelogram c4 (inverse of the bilinear map)."""
    A = np.column_stack([c4[1, :2] - c4[0, :2], c4[3, :2] - c4[0, :2]])
    return np.linalg.solve(A, (xy - c4[0, :2]).T).T


def test_three_corners_complete_a_parallelogram_and_the_grid_is_inset():
    p = plan(CORNERS3, model="homography", margin=20.0, trials=1)
    np.testing.assert_allclose(p.corners[3], [100.0, 100.0, 50.0])
    assert p.shape == "parallelogram"
    st = st_of(p.corners, p.positions[:, :2])
    ls, lt = side_lengths(p.corners)
    assert np.all(st[:, 0] >= 20 / ls - 1e-9) and np.all(st[:, 0] <= 1 - 20 / ls + 1e-9)
    assert np.all(st[:, 1] >= 20 / lt - 1e-9) and np.all(st[:, 1] <= 1 - 20 / lt + 1e-9)
    # the margin is met exactly at the outer ring: rectangle 400 x 300
    assert p.positions[:, 0].min() == pytest.approx(120.0) and p.positions[:, 0].max() == pytest.approx(480.0)
    assert p.positions[:, 1].min() == pytest.approx(-180.0) and p.positions[:, 1].max() == pytest.approx(80.0)
    assert np.all(p.positions[:, 2] == 50.0)
    assert p.rz is None and set(p.kinds) == {"grid"}


def test_four_corners_a_skewed_quadrilateral():
    c = [[0.0, 0.0, 10.0], [600.0, 50.0, 10.0], [550.0, 420.0, 10.0], [-40.0, 380.0, 10.0]]
    p = plan(c, model="homography", trials=1)
    assert p.shape == "quadrilateral"
    rows, cols = p.grid
    # grid nodes on the bilinear map, inside the quadrilateral
    e = np.roll(p.corners[:, :2], -1, axis=0) - p.corners[:, :2]
    rel = p.positions[:, None, :2] - p.corners[None, :, :2]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    assert np.all(cross > 0)                                      # counter-clockwise corners: inside
    assert len(p.positions) == rows * cols
    # the corners may also be given the other way round
    q = plan(c[::-1], model="homography", trials=1)
    assert len(q.positions) == len(p.positions)


@pytest.mark.parametrize("kind", [k for k, c in MODELS.items() if not c.multi_height])
def test_default_density_follows_the_model(kind):
    cls = MODELS[kind]
    p = plan(CORNERS3, model=kind, trials=1)
    rows, cols = p.grid
    n_params = len(cls.param_names)
    assert rows >= 3 and cols >= 3
    assert rows * cols >= 1.5 * n_params and rows * cols >= cls.min_pairs()
    assert cols >= rows                                           # 400 mm along c0-c1, 300 along c0-c3
    n_edge = p.kinds.count("edge")
    if getattr(cls, "n_dist", 0):
        assert n_edge == 2 * (rows - 1) + 2 * (cols - 1)          # midway on the outer ring
        st = st_of(p.corners, p.positions[np.array(p.kinds) == "edge", :2])
        ring = np.isclose(st, st.min(0)).any(1) | np.isclose(st, st.max(0)).any(1)
        assert ring.all()
    else:
        assert n_edge == 0
    assert np.isfinite(p.prediction.rms) and p.prediction.rms > 0


def test_edges_can_be_turned_off_and_a_grid_given():
    p = plan(CORNERS3, model="lens", grid=(5, 7), edges=False, trials=1)
    assert p.grid == (5, 7) and len(p.positions) == 35 and "edge" not in p.kinds


def test_serpentine_route_moves_one_spacing_at_a_time():
    p = plan(CORNERS3, model="poly2", margin=20.0, trials=1)
    steps = np.linalg.norm(np.diff(p.positions[:, :2], axis=0), axis=1)
    rows, cols = p.grid
    spacing = max((400 - 40) / (cols - 1), (300 - 40) / (rows - 1))
    assert steps.max() <= spacing + 1e-9
    assert np.allclose(p.positions[0, :2], [120.0, -180.0])       # starts at the first corner


def test_rotation_poses_at_the_centre(tmp_path):
    p = plan(CORNERS3, model="homography", rotation_poses=5, rotation_arc=90, trials=1)
    rot = np.array(p.kinds) == "rotation"
    assert rot.sum() == 5 and np.all(rot[-5:])
    np.testing.assert_allclose(p.positions[rot], [[300.0, -50.0, 50.0]] * 5)
    np.testing.assert_allclose(p.rz[rot], [-45, -22.5, 0, 22.5, 45])
    assert np.all(p.rz[~rot] == 0)
    assert p.prediction.n_pairs == int((~rot).sum())                # poses are not calibration pairs
    path = tmp_path / "plan.csv"
    p.save(path)
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["id", "x", "y", "z", "rz"]
    assert [r["id"] for r in rows] == [str(i) for i in range(1, len(p.positions) + 1)]
    np.testing.assert_allclose([[float(r[c]) for c in "xyz"] for r in rows], p.positions)
    # read back: every row at the jog orientation (the rz = 0 pose is a calibration position too)
    np.testing.assert_allclose(read_positions(path), p.positions[p.rz == 0])


def test_csv_without_rotation_has_four_columns():
    text = plan(CORNERS3, model="affine", trials=1).to_csv()
    assert text.splitlines()[0] == "id,x,y,z"


def test_a_good_plan_beats_nine_points_in_the_middle_and_a_line():
    for kind, factor in (("homography", 10.0), ("lens", 10.0)):
        p = plan(CORNERS3, model=kind)
        c4 = p.corners
        g = np.linspace(0.4, 0.6, 3)
        S, T = np.meshgrid(g, g)
        middle = bilinear(c4, S.ravel(), T.ravel())
        m = evaluate(middle, kind, c4, cell=p.prediction.cell)
        assert m.rms > factor * p.prediction.rms, (kind, m.rms, p.prediction.rms)
        assert m.check_rms > factor * p.prediction.check_rms
        assert m.max > factor * p.prediction.max
    line = bilinear(c4, np.linspace(0.05, 0.95, 9), np.full(9, 0.5))
    with pytest.raises(eh.DegenerateError, match="these 9 positions cannot determine model 'homography'.*one line"):
        evaluate(line, "homography", c4)


@pytest.mark.parametrize("kind", ["homography", "lens-k1", "lens"])
def test_predicted_error_agrees_with_the_simulation(kind):
    pr = plan(CORNERS3, model=kind, trials=20).prediction
    assert pr.check_rms == pytest.approx(pr.rms, rel=0.25)
    assert pr.rms < pr.max < 5 * pr.rms


def test_plan_in_a_given_cell():
    cell = CELLS["wide-angle"]()
    cam = cell.camera
    f = 0.9
    uv = np.array([[cam.cx - f * cam.cx, cam.cy - f * cam.cy], [cam.cx + f * cam.cx, cam.cy - f * cam.cy],
                   [cam.cx + f * cam.cx, cam.cy + f * cam.cy], [cam.cx - f * cam.cx, cam.cy + f * cam.cy]])
    corners = cell.backproject(uv, cell.heights[0])
    corners[:, 2] = 0.0
    p = plan(corners, model="lens", cell=cell, trials=10)
    assert p.prediction.cell is cell
    assert p.prediction.check_rms == pytest.approx(p.prediction.rms, rel=0.3)
    with pytest.raises(eh.InputError, match="either `cell` or camera settings"):
        plan(corners, model="lens", cell=cell, pixel_noise=0.2)


def test_units_scale_the_prediction():
    a = plan(CORNERS3, model="homography", trials=2).prediction
    b = plan(np.array(CORNERS3) / 1000, model="homography", units="m", trials=2).prediction
    assert b.units == "m"
    assert b.rms == pytest.approx(a.rms / 1000, rel=1e-6)
    assert b.check_rms == pytest.approx(a.check_rms / 1000, rel=1e-6)


def test_noise_and_camera_settings_scale_as_expected():
    a = plan(CORNERS3, model="homography", trials=1, robot_noise=0.0).prediction
    b = plan(CORNERS3, model="homography", trials=1, robot_noise=0.0, pixel_noise=0.2).prediction
    assert b.rms == pytest.approx(2 * a.rms, rel=1e-3)              # linear in the noise
    c = plan(CORNERS3, model="homography", trials=1, robot_noise=0.0, image_size=(2560, 2048)).prediction
    assert c.robot_per_px == pytest.approx(a.robot_per_px / 2, rel=0.01)
    assert c.rms == pytest.approx(a.rms / 2, rel=0.02)


def test_same_seed_same_plan():
    a, b = plan(CORNERS3, model="lens", seed=3, trials=2), plan(CORNERS3, model="lens", seed=3, trials=2)
    assert a.to_csv() == b.to_csv() and a.prediction.check_rms == b.prediction.check_rms


def test_multi_height_plan():
    p = plan(CORNERS3, model="multiheight", heights=[50.0, 130.0], trials=2)
    zs = p.positions[:, 2]
    assert set(zs) == {50.0, 130.0} and (zs == 50).sum() == (zs == 130).sum()
    assert len(p.positions) >= 1.5 * 11
    assert p.prediction.z == pytest.approx(90.0)
    with pytest.raises(eh.InputError, match="give two or more `heights`"):
        plan(CORNERS3, model="multiheight")
    with pytest.raises(eh.InputError, match="maps one working height"):
        plan(CORNERS3, model="homography", heights=[0, 80])


@pytest.mark.parametrize("corners, error, message", [
    ([[0, 0, 0], [100, 100, 0], [200, 200, 0]], eh.DegenerateError, "the corners are on one line"),
    ([[0, 0, 0], [0, 0, 0], [100, 100, 0]], eh.DegenerateError, "corners 1 and 2 are the same point"),
    ([[0, 0, 0], [100, 0, 0], [100, 100, 30]], eh.InputError, "the corners are at different heights"),
    ([[0, 0, 0], [100, 0, 0], [0, 100, 0], [100, 100, 0]], eh.InputError, "not in order around a convex area"),
    ([[0, 0, 0], [100, 0, 0]], eh.InputError, r"3 or 4 points x, y, z \(shape"),
    ([[0, 0, 0], [100, 0, float("nan")], [0, 100, 0]], eh.InputError, "corner 2 is not finite"),
])
def test_bad_corners(corners, error, message):
    with pytest.raises(error, match=message):
        area_corners(corners)


@pytest.mark.parametrize("kwargs, message", [
    ({"margin": 80.0}, "must be below a quarter of the shorter side"),
    ({"margin": -1.0}, "`margin` must be >= 0"),
    ({"grid": (1, 5)}, "`grid` must be at least 2 x 2"),
    ({"rotation_poses": 1}, "`rotation_poses` must be 0 or at least 2"),
    ({"rotation_poses": 3, "rotation_arc": 0}, r"`rotation_arc` must be in \(0, 360\]"),
    ({"model": "spline"}, "unknown model 'spline'; choose one of auto, paper"),
    ({"units": "ft"}, "unknown robot unit 'ft'"),
    ({"trials": 0}, "`trials` must be an integer from 1 to 1000; got 0"),
    # found by fuzzing: --trials 1000000 ran for minutes, --heights '' was a StopIteration
    # traceback, --heights nan planned at z = nan, --pixel-noise nan printed "rms nan mm"
    ({"trials": 1000000}, "`trials` must be an integer from 1 to 1000; got 1000000"),
    ({"heights": []}, r"`heights` must be finite numbers \(one or more\); got \[\]"),
    ({"heights": [float("nan")]}, r"`heights` must be finite numbers \(one or more\); got \[nan\]"),
    ({"model": "multiheight", "heights": [0.0, float("inf")]}, r"`heights` must be finite numbers"),
    ({"pixel_noise": float("nan")}, r"noise levels must be finite and >= 0; got pixel nan, robot 0.01"),
    ({"robot_noise": float("inf")}, r"noise levels must be finite and >= 0; got pixel 0.1, robot inf"),
    ({"image_size": (8, 8)}, "at least 16 x 16 px"),
])
def test_bad_plan_arguments(kwargs, message):
    with pytest.raises(eh.InputError, match=message):
        plan(CORNERS3, **{"model": "homography", "trials": 1, **kwargs})


def test_too_few_positions_are_refused_with_the_models_reason():
    with pytest.raises(eh.DegenerateError, match="cannot determine model 'lens'.*at least 8 pairs"):
        plan(CORNERS3, model="lens", grid=(2, 2), edges=False)


def test_positions_outside_the_simulated_image():
    p = plan(CORNERS3, model="homography", trials=1)
    far = np.vstack([p.calibration_positions, [[5000.0, 0.0, 50.0]]])
    with pytest.raises(eh.InputError, match=r"position 13 \(5000, 0, 50\) is outside the simulated camera's image"):
        evaluate(far, "homography", p.corners, cell=p.prediction.cell)


@pytest.mark.parametrize("text, message", [
    ("1,2,3;4,5,6", "give 3 or 4 corners separated by ';'; got 2"),
    ("1,2,3;4,5;7,8,9", r"corner 2 \('4,5'\) must be three numbers x,y,z"),
    ("1,2,3;4,5,6,5;7,8,9", r"corner 2 .* \(use '.' as the decimal mark\)"),
    ("1,2,3;4,x,6;7,8,9", r"corner 2: y is not a number \('x'\)"),
    ("1,2,3;4,inf,6;7,8,9", "corner 2: y is 'inf'; every value must be finite"),
])
def test_parse_corners_messages(text, message):
    with pytest.raises(eh.InputError, match=message):
        parse_corners(text)


def test_cli_plan_writes_csv_map_and_compares(tmp_path, capsys):
    mid = tmp_path / "middle.csv"
    mid.write_text("x,y,z\n" + "".join(f"{x},{y},50\n" for x in (280, 300, 320) for y in (-70, -50, -30)))
    out, png = tmp_path / "plan.csv", tmp_path / "plan.png"
    assert main(["plan", "--corners", "100,-200,50;500,-200,50;500,100,50", "--model", "homography",
                 "--rotation-poses", "3", "--arc", "60", "-o", str(out), "--error-map", str(png),
                 "--compare", str(mid), "--trials", "2"]) == 0
    text = capsys.readouterr().out
    assert "plan for model homography (8 parameters): 12 grid positions (3 x 4, margin 15 mm)" in text
    assert "+ 3 rotation poses (rz -30 .. 30 deg at the centre)" in text
    assert "compared with middle.csv (9 positions)" in text and "times lower than middle.csv's" in text
    assert f"wrote {out} (15 positions), {png}" in text
    assert out.read_text().splitlines()[0] == "id,x,y,z,rz"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_plan_errors_exit_2_and_keep_files(tmp_path, capsys):
    out = tmp_path / "plan.csv"
    out.write_text("precious")
    assert main(["plan", "--corners", "0,0,0;100,100,0;200,200,0", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eyetohand plan: error: the corners are on one line") and "Traceback" not in err
    assert main(["plan", "--corners", "0,0,0;100,0,0;100,100,0", "--compare", str(tmp_path / "none.csv"),
                 "-o", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert out.read_text() == "precious"
    line = tmp_path / "line.csv"
    line.write_text("x,y,z\n" + "".join(f"{x},50,0\n" for x in range(10, 100, 10)))
    assert main(["plan", "--corners", "0,0,0;100,0,0;100,100,0", "--model", "homography", "--trials", "1",
                 "--compare", str(line), "-o", str(out)]) == 0
    assert "compared with line.csv: these 9 positions cannot determine model 'homography'" in capsys.readouterr().out
