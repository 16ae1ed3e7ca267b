"""Rotation centre and tool offset, and part angles, against simulated ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import DegenerateError, InputError, MappingError
from eyetohand.fitting.rotation import ANGLE_TOL, angle_refusal, rot
from eyetohand.simulate import CELLS


def _commanded_error(cal, cell, offset, seed=7, n=60):
    """rms and max of the commanded-position error (x, y) at random pixels and tool angles."""
    chk = cell.check_pairs(n, seed=seed)
    rz = np.random.default_rng(seed).uniform(-180, 180, len(chk))
    truth = chk.xyz.copy()
    truth[:, :2] -= rot(rz) @ np.asarray(offset, dtype=float)
    e = np.linalg.norm(cal.map(chk.uv, rz=rz)[:, :2] - truth[:, :2], axis=1)
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


@pytest.mark.parametrize("name,offset,arc,poses", [
    ("paper-like", (20.0, -7.0), 90.0, 5),
    ("mirrored", (35.0, 10.0), 270.0, 6),
    ("metres", (0.02, 0.005), 60.0, 4),
])
def test_offset_and_commanded_positions(name, offset, arc, poses):
    cell = CELLS[name]()
    pairs, info = cell.rotation_pairs(offset=offset, arc=arc, n_poses=poses, seed=1)
    cal = eh.calibrate(pairs)
    to = cal.tool_offset
    assert to is not None and to.rz_ref == 0.0
    # the offset within 5 of its own standard deviations, and the standard deviation plausible
    err = np.abs(to.offset - np.asarray(offset))
    assert np.all(err <= 5 * to.sigma + 1e-12), (to.offset, to.sigma)
    assert np.all(to.sigma < 0.01 * np.hypot(*offset))
    # commanded positions at any angle: at the calibration's own noise level (a map that ignored
    # the offset would miss by up to twice its length)
    rms, mx = _commanded_error(cal, cell, offset)
    scale = 1.0 if cell.units == "mm" else 1e-3
    assert rms < 0.05 * scale and mx < 0.12 * scale, (rms, mx)
    # without rz: the position to command at the reference angle
    chk = cell.check_pairs(5, seed=3)
    ref = chk.xyz.copy()
    ref[:, :2] -= rot(np.zeros(5)) @ np.asarray(offset)
    assert np.allclose(cal.map(chk.uv)[:, :2], ref[:, :2], atol=0.12 * scale)
    # the file keeps the offset and gives the same mapping
    back = eh.Calibration.from_dict(json.loads(cal.to_json()))
    assert np.allclose(back.tool_offset.offset, to.offset, rtol=0, atol=1e-12)
    assert np.array_equal(back.map(chk.uv, rz=30.0), cal.map(chk.uv, rz=30.0))
    assert "target offset from the robot's point" in cal.summary()


def test_rotation_keeps_outlier_rejection():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(15.0, 5.0), arc=120.0, n_poses=5, seed=2)
    uv = pairs.uv.copy()
    uv[3] += (12.0, -9.0)                                       # a mis-detection in the grid
    bad = eh.pairs_from_arrays(uv, pairs.xyz, ids=pairs.ids, rz=pairs.rz)
    cal = eh.calibrate(bad)
    assert cal.rejected_ids == ["3"]
    assert np.allclose(cal.tool_offset.offset, (15.0, 5.0), atol=0.05)
    rms, _ = _commanded_error(cal, cell, (15.0, 5.0))
    assert rms < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name,offset,arc,shift", [
    ("paper-like", (15.0, 5.0), 120.0, (16.0, -12.0)),
    ("mirrored", (25.0, -8.0), 120.0, (-14.0, 10.0)),
    ("metres", (0.02, 0.005), 90.0, (15.0, 11.0)),
])
def test_one_bad_turned_pose_of_three(name, offset, arc, shift):
    """A mis-detection on one of three turned poses is rejected alone. The first offset was the
    least-squares solution of all poses, which the bad pose pulled so far that the outlier search
    then rejected all three turned poses and the offset came out with a standard deviation of
    metres to kilometres (benchmarks/bench_heldout.py rotation-hard seed 14000)."""
    cell = CELLS[name]()
    pairs, _ = cell.rotation_pairs(offset=offset, arc=arc, n_poses=3, seed=2 if name == "paper-like" else 1)
    turned = np.flatnonzero(pairs.rz != 0)
    assert turned.size == 3
    uv = pairs.uv.copy()
    uv[turned[0]] += shift
    cal = eh.calibrate(eh.pairs_from_arrays(uv, pairs.xyz, ids=pairs.ids, rz=pairs.rz, units=pairs.units))
    assert cal.rejected_ids == [pairs.ids[turned[0]]]
    scale = np.hypot(*offset)
    assert np.all(np.abs(cal.tool_offset.offset - offset) < 0.003 * scale), cal.tool_offset.offset
    assert np.all(cal.tool_offset.sigma < 0.002 * scale)


def test_turned_poses_all_rejected_say_so():
    """Two bad turned poses of three: the outlier search leaves too few angles, and calibrate says
    which poses it rejected instead of returning an offset the inliers do not determine."""
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(15.0, 5.0), arc=120.0, n_poses=3, seed=2)
    turned = np.flatnonzero(pairs.rz != 0)
    uv = pairs.uv.copy()
    uv[turned[0]] += (16.0, -12.0)
    uv[turned[1]] += (-15.0, -13.0)
    bad = eh.pairs_from_arrays(uv, pairs.xyz, ids=pairs.ids, rz=pairs.rz)
    with pytest.raises(DegenerateError, match=r"the outlier search rejected 3 of the 3 turned poses \(16, 17, 18\); "
                                              r"without them the tool angles span only 0 degrees"):
        eh.calibrate(bad)


def test_rotation_at_two_heights():
    cell = CELLS["two-heights"]()
    a, _ = cell.rotation_pairs(offset=(10.0, 4.0), arc=90.0, n_poses=4, z=cell.heights[0], seed=3)
    b, _ = cell.rotation_pairs(offset=(10.0, 4.0), arc=90.0, n_poses=0, z=cell.heights[1], seed=4)
    pairs = eh.pairs_from_arrays(np.vstack([a.uv, b.uv]), np.vstack([a.xyz, b.xyz]),
                                 rz=np.concatenate([a.rz, b.rz]))
    cal = eh.calibrate(pairs)
    assert cal.model.multi_height
    assert np.allclose(cal.tool_offset.offset, (10.0, 4.0), atol=0.1)


def test_two_angles_say_what_to_add():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, 0.0), arc=90.0, n_poses=1, seed=1)
    with pytest.raises(DegenerateError, match="three or more angles.*third angle"):
        eh.calibrate(pairs)


def test_angles_too_close_say_so():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, 0.0), arc=6.0, n_poses=3, seed=1)
    with pytest.raises(DegenerateError, match="span only 6 degrees"):
        eh.calibrate(pairs)


def test_one_angle_holds_at_that_angle_only():
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, 0.0), rz_ref=30.0, n_poses=0, seed=1)
    cal = eh.calibrate(pairs)
    assert cal.tool_offset is None and cal.tool_angle == 30.0
    assert "not identifiable" in cal.summary()
    uv = pairs.uv[:3]
    assert np.array_equal(cal.map(uv, rz=30.0), cal.map(uv))
    with pytest.raises(MappingError) as exc:
        cal.map(uv, rz=[30.0, 30.0, 75.0])
    assert exc.value.index == 2 and str(exc.value) == "point 2: " + angle_refusal(75.0, [30.0])
    assert "all taken at rz = 30, where alone the map holds" in str(exc.value)
    # within ANGLE_TOL, and a turn of 360 degrees, are that angle
    assert np.array_equal(cal.map(uv, rz=[30.0 + 0.5 * ANGLE_TOL, 390.0, -330.0]), cal.map(uv))


def test_rz_column_in_files(tmp_path):
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, 0.0), n_poses=3, seed=1)
    p = tmp_path / "rot.csv"
    pairs.to_csv(p)
    back = eh.load_pairs(p)
    assert np.array_equal(back.rz, pairs.rz) and np.array_equal(back.uv, pairs.uv)
    recs = pairs.to_records()
    assert recs[0]["rz"] == 0.0
    again = eh.pairs_from_records({"units": "mm", "pairs": recs})
    assert np.array_equal(again.rz, pairs.rz)
    del recs[2]["rz"]
    with pytest.raises(InputError, match=r"pairs\[2\]: give the tool angle 'rz' for every pair or for none"):
        eh.pairs_from_records({"units": "mm", "pairs": recs})
    bad = tmp_path / "bad.csv"
    bad.write_text("u,v,x,y,z,rz\n1,2,3,4,5,abc\n")
    with pytest.raises(InputError, match="bad.csv line 2: column 'rz' is not a number"):
        eh.load_pairs(bad)


@pytest.mark.parametrize("name", ["paper-like", "mirrored", "wide-angle"])
def test_robot_angle_follows_the_map(name):
    cell = CELLS[name]()
    pairs, _ = cell.calibration_pairs(seed=0)
    cal = eh.calibrate(pairs)
    rng = np.random.default_rng(5)
    uv = cell.check_pairs(20, seed=9).uv
    ang = rng.uniform(-180, 180, len(uv))
    got = cal.robot_angle(uv, ang)
    # the direction of a short image segment along the angle, mapped through the true camera
    d = 0.5 * np.column_stack([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
    a = cell.backproject(uv - d, cell.heights[0])
    b = cell.backproject(uv + d, cell.heights[0])
    want = np.degrees(np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0]))
    diff = (got - want + 180.0) % 360.0 - 180.0
    assert np.abs(diff).max() < 0.05, np.abs(diff).max()          # degrees


def test_cli_map_with_rz_and_angle(tmp_path, capsys):
    from eyetohand.cli import main
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    src = tmp_path / "rot.csv"
    pairs.to_csv(src)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(src), "-o", str(out), "--quiet"]) == 0
    assert "target offset from the robot's point" in capsys.readouterr().out
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v,rz,angle\n800,600,0,0\n800,600,90,45\n")
    res = tmp_path / "mapped.csv"
    assert main(["map", str(out), str(pts), "-o", str(res)]) == 0
    lines = res.read_text().splitlines()
    assert lines[0] == "u,v,rz,angle,x,y,z,robot_angle,inside"
    a, b = (np.array([float(v) for v in line.split(",")[4:6]]) for line in lines[1:])
    # the same pixel commanded at 0 and 90 degrees: the robot points differ by R(0) o - R(90) o
    o = np.array([20.0, -7.0])
    assert np.allclose(a - b, (rot(np.array([90.0]))[0] - np.eye(2)) @ o, atol=0.05)


def test_verify_with_rotation_poses():
    from eyetohand.analysis.verify import verify
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    cal = eh.calibrate(pairs)
    fresh, _ = cell.rotation_pairs(offset=(20.0, -7.0), grid=(3, 3), n_poses=4, arc=180.0, seed=11)
    assert verify(cal, fresh).passed
    # the target moved on the tool by 0.5 mm: the commanded positions no longer match
    moved, _ = cell.rotation_pairs(offset=(20.5, -7.0), grid=(3, 3), n_poses=4, arc=180.0, seed=11)
    assert not verify(cal, moved).passed


def test_json_export_carries_the_tool_offset(tmp_path):
    import json as _json
    from eyetohand.exchange.export import export
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    cal = eh.calibrate(pairs, model="homography")
    export(cal, "json", tmp_path / "flat.json")
    d = _json.loads((tmp_path / "flat.json").read_text())
    o = np.array(d["tool_offset"])
    assert np.allclose(o, cal.tool_offset.offset)
    # the formula as a robot program would apply it
    uv = np.array([[700.0, 500.0]])
    t = cal.model(uv)[0]
    a = np.radians(45.0)
    cmd = t[:2] - np.array([np.cos(a) * o[0] - np.sin(a) * o[1], np.sin(a) * o[0] + np.cos(a) * o[1]])
    assert np.allclose(cmd, cal.map(uv, rz=45.0)[0, :2], atol=1e-9)


@pytest.mark.parametrize("name,offset", [("mirrored", (35.0, 10.0)), ("wide-angle", (40.0, 5.0)),
                                         ("nine-points", (15.0, 3.0))])
def test_every_pose_at_its_own_angle(name, offset):
    """No grid at one angle (a turntable-like set: every pose at its own tool angle): the offset
    starts from zero and is still found, within 5 of its standard deviations."""
    cell = CELLS[name]()
    pairs, info = cell.rotation_pairs(offset=offset, n_poses=0, seed=1)
    rz = np.linspace(-150.0, 150.0, len(pairs))
    robot = info["targets"].copy()
    robot[:, :2] -= rot(rz) @ np.asarray(offset)
    cal = eh.calibrate(eh.pairs_from_arrays(pairs.uv, robot, rz=rz))
    to = cal.tool_offset
    assert np.all(np.abs(to.offset - np.asarray(offset)) <= 5 * to.sigma + 1e-9), (to.offset, to.sigma)
    rms, _ = _commanded_error(cal, cell, offset)
    assert rms < 0.08, rms


# --------------------------------------------------------------------------- no tool angle known
def _paper_cal(**kw):
    return eh.calibrate(eh.datasets.paper().calibration, model="homography", **kw)


def test_no_rz_column_refuses_every_tool_angle():
    """Pairs without rz know no tool angle: map at rz = 30 returned the reference angle's position
    (the defect); now any rz, 0 included, is refused with the one sentence, naming the point."""
    cal = _paper_cal()
    assert cal.pairs.rz is None and cal.tool_offset is None and not cal.target_on_axis
    uv = np.array([[700.0, 800.0], [650.0, 900.0]])
    for rz in (30.0, 0.0, [0.0, 0.0], -720.0):
        with pytest.raises(MappingError) as exc:
            cal.map(uv, rz=rz)
        asked = float(np.atleast_1d(rz)[0])
        assert exc.value.index == 0 and exc.value.reason == angle_refusal(asked, None)
        assert str(exc.value) == "point 0: " + angle_refusal(asked, None)
    with pytest.raises(MappingError) as exc:
        cal.map(uv[0], rz=30.0)                          # one pixel: not numbered
    assert str(exc.value) == angle_refusal(30.0, None) == (
        "this calibration cannot give the position to command at tool angle rz = 30: its pairs have no tool "
        "angle (no column rz), so the target's offset from the robot's point is unknown; map without rz, or "
        "calibrate with poses at three or more tool angles about one position (column rz) to map at any angle, "
        "or with --target-on-axis (target_on_axis=True) if the target sits on the rotation axis")
    assert np.isfinite(cal.map(uv)).all()               # without rz, as before
    assert cal.describe_tool_angle() is None and "tool angle" not in cal.summary()
    for bad, what in ((np.nan, "not finite"), ([1.0, 2.0, 3.0], "one angle or one per point"), ("x", "a number")):
        with pytest.raises(InputError, match=what):
            cal.map(uv, rz=bad)


def test_target_on_axis_is_an_explicit_choice_stored_in_the_file(tmp_path):
    cal = _paper_cal(target_on_axis=True)
    uv = np.array([[700.0, 800.0], [650.0, 900.0]])
    plain = cal.map(uv)
    for rz in (30.0, 0.0, [-45.0, 170.0]):
        assert np.array_equal(cal.map(uv, rz=rz), plain)         # the same point at any angle
    assert cal.summary().splitlines()[-1] == (
        "tool angle: the target was declared on the rotation axis (--target-on-axis): its offset from the "
        "robot's point is zero, so the map gives the same position at any rz")
    path = tmp_path / "axis.json"
    cal.save(path)
    d = json.loads(path.read_text())
    assert d["target_on_axis"] is True and d["tool_offset"] is None
    back = eh.Calibration.load(path)
    assert back.target_on_axis and np.array_equal(back.map(uv, rz=30.0), plain)
    # a file without the key (written before it existed) loads as no tool angle known
    d.pop("target_on_axis")
    old = eh.Calibration.from_dict(d)
    assert not old.target_on_axis
    with pytest.raises(MappingError):
        old.map(uv, rz=30.0)
    # checked when loaded
    for value, msg in ((1, "'target_on_axis' must be true or false"), ("yes", "must be true or false")):
        with pytest.raises(eh.CalibrationFileError, match=msg):
            eh.Calibration.from_dict({**d, "target_on_axis": value})
    # with pairs at one angle, the declaration lets it command any angle too
    one, _ = CELLS["paper-like"]().rotation_pairs(offset=(0.0, 0.0), rz_ref=30.0, n_poses=0, seed=1)
    c1 = eh.calibrate(one, target_on_axis=True)
    assert np.array_equal(c1.map(one.uv[:2], rz=75.0), c1.map(one.uv[:2]))


def test_target_on_axis_is_refused_with_poses_at_several_angles(tmp_path):
    pairs, _ = CELLS["paper-like"]().rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    with pytest.raises(InputError, match="the pairs hold poses at 6 tool angles, from which the target's offset is "
                                         "estimated"):
        eh.calibrate(pairs, target_on_axis=True)
    cal = eh.calibrate(pairs)
    d = cal.to_dict()
    d["target_on_axis"] = True
    with pytest.raises(eh.CalibrationFileError, match="'target_on_axis' is true but the file holds an "
                                                               "estimated 'tool_offset'"):
        eh.Calibration.from_dict(d)
    with pytest.raises(InputError, match="`target_on_axis` must be true or false"):
        eh.calibrate(pairs, target_on_axis="yes")


def test_update_keeps_the_on_axis_choice_and_the_tool_angles(tmp_path):
    from eyetohand.analysis.verify import update_calibration
    paper = eh.datasets.paper()
    cal = eh.calibrate(paper.calibration, model="homography", target_on_axis=True)
    new, _, _ = update_calibration(cal, paper.check)
    assert new.target_on_axis
    # a rotation calibration refitted with more poses keeps its tool offset (the merged pairs lost
    # their rz, and the refit had none: every rz was then mapped as the reference angle's)
    cell = CELLS["paper-like"]()
    a, _ = cell.rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    b, _ = cell.rotation_pairs(offset=(20.0, -7.0), n_poses=3, seed=2)
    rot_cal = eh.calibrate(a)
    again, _, _ = update_calibration(rot_cal, b)
    assert again.tool_offset is not None and np.allclose(again.tool_offset.offset, [20.0, -7.0], atol=0.1)
    with pytest.raises(InputError, match="the calibration's pairs have tool angles \\(column rz\\) but the new "
                                         "pairs do not"):
        update_calibration(rot_cal, paper.check)


def test_cli_map_with_rz_on_a_calibration_without_angles(tmp_path, capsys):
    from eyetohand.cli import main
    pairs = tmp_path / "pairs.csv"
    eh.datasets.paper().calibration.to_csv(pairs)
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(pairs), "-o", str(cal), "--model", "homography", "--quiet"]) == 0
    capsys.readouterr()
    pts = tmp_path / "pts.csv"
    pts.write_text("id,u,v,rz\na,700,800,0\nb,650,900,30\n")
    out = tmp_path / "out.csv"
    assert main(["map", str(cal), str(pts), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"eyetohand map: error: pts.csv line 2: {angle_refusal(0.0, None)}\n"
    assert not out.exists()
    # declared on the axis: recorded, shown, and the same point at any rz
    axis = tmp_path / "axis.json"
    assert main(["calibrate", str(pairs), "-o", str(axis), "--model", "homography", "--quiet",
                 "--target-on-axis"]) == 0
    assert "tool angle: the target was declared on the rotation axis" in capsys.readouterr().out
    assert main(["map", str(axis), str(pts), "-o", str(out)]) == 0
    got = np.loadtxt(out, delimiter=",", skiprows=1, usecols=(4, 5, 6))
    want = eh.Calibration.load(axis).map(np.array([[700.0, 800.0], [650.0, 900.0]]))
    assert np.allclose(got, want, atol=1e-6)
    # --update keeps it, and refuses to be told again
    rot, _ = CELLS["paper-like"]().rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    rpairs = tmp_path / "rot.csv"
    rot.to_csv(rpairs)
    assert main(["calibrate", str(rpairs), "-o", str(tmp_path / "r.json"), "--quiet", "--target-on-axis"]) == 2
    assert "the pairs hold poses at 6 tool angles" in capsys.readouterr().err
    assert main(["calibrate", str(pairs), "--update", str(axis), "-o", str(tmp_path / "u.json"),
                 "--target-on-axis"]) == 2
    assert "drop --target-on-axis" in capsys.readouterr().err
