"""The operator's experience at the command line: what a user reads, line by line."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

import eyetohand
from eyetohand.cli import main
from eyetohand.simulate.render import render_target

SHAPE = (480, 640)


def _affine_pairs(path, units_line=""):
    """A 4 x 3 grid of pixels, u 200..440, v 150..330, 0.5 mm per pixel, at z = 20."""
    rows = ["id,u,v,x,y,z"]
    k = 0
    for v in (150.0, 240.0, 330.0):
        for u in (200.0, 280.0, 360.0, 440.0):
            rows.append(f"{k},{u},{v},{0.5 * u + 10},{-0.5 * v + 300},20")
            k += 1
    path.write_text(units_line + "\n".join(rows) + "\n")
    return path


@pytest.fixture
def affine_cal(tmp_path, capsys):
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(_affine_pairs(tmp_path / "pairs.csv")), "-o", str(cal),
                 "--model", "affine", "--quiet"]) == 0
    capsys.readouterr()
    return cal


def _shot(path, center):
    img, _ = render_target(shape=SHAPE, center=center, radius=9.0, blur=1.2, noise=2.0,
                           strip_center=center, seed=3)
    cv2.imwrite(str(path), img)
    return path


# item 13: map CALIB IMAGE says when the target is outside the calibrated area, and its CSV has `inside`
def test_map_image_outside_warns_and_csv_has_inside(tmp_path, affine_cal, capsys):
    out = tmp_path / "one.csv"
    assert main(["map", str(affine_cal), str(_shot(tmp_path / "far.png", (100.0, 80.0))), "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.err.splitlines() == [
        "warning: the point is outside the calibrated area (the convex hull of the calibration pixels); "
        "its mapping is an extrapolation (column inside = 0)"]
    first = cap.out.splitlines()[0]
    assert " -> 59.99" in first and first.endswith(" mm (status ok)")
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["image", "u", "v", "x", "y", "z", "inside"] and rows[0]["inside"] == "0"


def test_map_image_inside_is_silent(tmp_path, affine_cal, capsys):
    out = tmp_path / "one.csv"
    assert main(["map", str(affine_cal), str(_shot(tmp_path / "near.png", (300.0, 200.0))), "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    assert list(csv.DictReader(out.open()))[0]["inside"] == "1"


def test_map_points_warning_unchanged(tmp_path, affine_cal, capsys):
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v\n300,200\n100,80\n")
    assert main(["map", str(affine_cal), str(pts)]) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("warning: 1 of 2 points are outside the calibrated area")
    assert cap.out.splitlines()[0] == "u,v,x,y,z,inside"


# item 16: too few pairs for any model: one sentence, the service's
@pytest.mark.parametrize("n", [1, 2])
def test_too_few_pairs_one_line(tmp_path, capsys, n):
    p = tmp_path / "p.csv"
    p.write_text("u,v,x,y,z\n" + "".join(f"{10 * i},{7 * i * i},{i},{2 * i},5\n" for i in range(n)))
    assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"eyetohand calibrate: error: every model needs at least 3 pairs; got {n}"]
    assert not (tmp_path / "c.json").exists()


def test_too_few_pairs_same_as_service(tmp_path):
    pytest.importorskip("fastapi")
    from fastapi.testclient import TestClient
    from eyetohand.core.errors import DegenerateError
    from eyetohand.data.pairs import pairs_from_arrays
    from eyetohand.fitting.choice import choose_model
    from eyetohand.service import create_app
    with TestClient(create_app(tmp_path / "cals"), base_url="http://127.0.0.1:8000") as client:
        r = client.post("/api/calibrations", json={"pairs": [{"u": 0, "v": 0, "x": 0, "y": 0, "z": 5},
                                                             {"u": 10, "v": 7, "x": 1, "y": 2, "z": 5}]})
    with pytest.raises(DegenerateError) as exc:
        choose_model(pairs_from_arrays(np.array([[0, 0], [10, 7]]), np.array([[0, 0, 5], [1, 2, 5]])))
    assert r.status_code == 422 and r.json()["detail"] == str(exc.value) == "every model needs at least 3 pairs; got 2"


# item 14: the unit travels with the pair file, and the printed lengths keep their digits
def test_simulate_metres_unit_travels_to_calibrate(tmp_path, capsys):
    cell = tmp_path / "cell"
    assert main(["simulate", "--cell", "metres", "-o", str(cell)]) == 0
    assert (cell / "calibration.csv").read_text().splitlines()[:2] == ["# units: m", "id,u,v,x,y,z"]
    assert (cell / "check.csv").read_text().splitlines()[0] == "# units: m"
    capsys.readouterr()
    assert main(["calibrate", str(cell / "calibration.csv"), "-o", str(tmp_path / "c.json"), "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "model choice by leave-one-out cross-validation (errors in m):"
    i = next(i for i, s in enumerate(out) if s.startswith("model lens-k1"))
    assert out[i] == ("model lens-k1 (9 parameters), optimizer lsq, 25 pairs: expected error on new points "
                      "0.0000553 m rms (leave-one-out)")
    assert out[i + 1] == "training residuals: rms 0.0000438 m, max 0.0000928 m"
    assert "0.0000 " not in "\n".join(out)
    import eyetohand as eh
    assert eh.Calibration.load(tmp_path / "c.json").units == "m"


def test_units_line_disagreeing_with_units_option(tmp_path, capsys):
    p = _affine_pairs(tmp_path / "p.csv", "# units: m\n")
    assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json"), "--units", "mm"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "eyetohand calibrate: error: p.csv line 1: the file's robot unit is m but mm was asked for "
        "(leave the unit out to use the file's, or correct the file)"]
    bad = _affine_pairs(tmp_path / "bad.csv", "# units: parsec\n")
    assert main(["calibrate", str(bad), "-o", str(tmp_path / "c.json")]) == 2
    assert "bad.csv line 1: unknown robot unit 'parsec'" in capsys.readouterr().err


def test_units_line_semicolon_file_and_roundtrip(tmp_path):
    import eyetohand as eh
    p = tmp_path / "p.csv"
    p.write_text("# units: cm\n\nu;v;x;y;z\n0;0;0;0;1\n10;0;1;0;1\n0;10;0;1;1\n")
    pairs = eh.load_pairs(p)
    assert pairs.units == "cm" and len(pairs) == 3
    pairs.to_csv(tmp_path / "q.csv")
    assert eh.load_pairs(tmp_path / "q.csv").units == "cm"
    assert eh.load_pairs(_affine_pairs(tmp_path / "plain.csv")).units == "mm"     # no line: mm


def test_length_formatting():
    from eyetohand.core.formatting import format_lengths
    assert format_lengths((0.0219, 0.0363), "mm") == ["0.0219", "0.0363"]       # as before in mm
    assert format_lengths((2.39, 7.908), "mm") == ["2.3900", "7.9080"]
    assert format_lengths((3.2e-5, 1.1e-4), "m") == ["0.0000320", "0.0001100"]
    assert format_lengths((21.9, 36.3), "um") == ["21.9", "36.3"]
    assert format_lengths((1e-12, 2e-12), "m") == ["1e-12", "2e-12"]             # noise-free, not 0.000...


# item 15: report's headline is calibrate's (the expected error on new points), then the training
# residuals of the pairs fitted (calibrate's) and of all pairs, each labelled
def test_report_headline_says_both(tmp_path, capsys):
    cell = tmp_path / "cell"
    assert main(["simulate", "--cell", "outliers", "-o", str(cell)]) == 0
    assert main(["calibrate", str(cell / "calibration.csv"), "-o", str(tmp_path / "c.json"), "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    i = next(i for i, s in enumerate(out) if s.startswith("model lens-k1 ("))
    cal = eyetohand.Calibration.load(tmp_path / "c.json")
    assert cal.expected_error().rms == pytest.approx(cal.diagnostics["cv"]["rms"], rel=1e-15)
    assert out[i].endswith("22 pairs (3 outliers left out): expected error on new points 0.0566 mm rms "
                           "(leave-one-out)")
    assert out[i + 1] == "training residuals: rms 0.0452 mm, max 0.0866 mm"
    assert main(["report", str(tmp_path / "c.json"), "-o", str(tmp_path / "rep")]) == 0
    head = capsys.readouterr().out.splitlines()
    assert head[0] == "model lens-k1 (9 parameters): expected error on new points 0.0566 mm rms (leave-one-out)"
    assert head[1].startswith("training residuals: 22 pairs fitted: rms 0.0452 mm, max 0.0866 mm; "
                              "all 25 pairs, 3 rejected included: rms 2.3904 mm, max 7.9083 mm; noise sigma ")


def test_report_headline_without_outliers(tmp_path, affine_cal, capsys):
    assert main(["report", str(affine_cal), "-o", str(tmp_path / "rep")]) == 0
    head = capsys.readouterr().out.splitlines()
    assert head[0].startswith("model affine (6 parameters): expected error on new points ")
    assert head[1].startswith("training residuals: 12 pairs fitted, none rejected: rms ")


def test_verify_needs_pairs_or_detections(tmp_path, affine_cal, capsys):
    assert main(["verify", str(affine_cal)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "eyetohand verify: error: give a fresh point-pair file, or --detections/--images with --robot"]


def test_three_pairs_auto_says_why(tmp_path, capsys):
    p = tmp_path / "p.csv"
    p.write_text("u,v,x,y,z\n0,0,0,0,5\n10,0,1,0,5\n0,10,0,1,5\n")
    assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "eyetohand calibrate: error: the automatic choice needs at least 4 pairs (every model needs 3, and "
        "cross-validation holds one out); got 3; give a model by name"]
    assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json"), "--model", "affine", "--quiet"]) == 0


def test_map_image_in_metres_keeps_the_digits(tmp_path, capsys):
    cal = tmp_path / "cal_m.json"
    assert main(["calibrate", str(_affine_pairs(tmp_path / "pairs.csv")), "-o", str(cal), "--model", "affine",
                 "--units", "m", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["map", str(cal), str(_shot(tmp_path / "near.png", (300.0, 200.0)))]) == 0
    right = capsys.readouterr().out.split("->")[1].split()
    assert right[3] == "m" and all(len(c.split(".")[1]) == 7 for c in right[:3])


def test_map_csv_in_metres_keeps_nanometres(tmp_path, capsys):
    """map's CSV writes coordinates to 1 nm in every unit (9 decimals in m, 6 in mm), equal to the library's."""
    import eyetohand as eh
    cal = tmp_path / "cal_m.json"
    assert main(["calibrate", str(_affine_pairs(tmp_path / "pairs.csv")), "-o", str(cal), "--model", "affine",
                 "--units", "m", "--quiet"]) == 0
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v\n123.4,56.7\n300,200\n")
    capsys.readouterr()
    assert main(["map", str(cal), str(pts)]) == 0
    rows = capsys.readouterr().out.splitlines()[1:]
    want = eh.Calibration.load(cal).map(np.array([[123.4, 56.7], [300.0, 200.0]]))
    for row, w in zip(rows, want):
        cells = row.split(",")[2:5]
        assert all(len(c.split(".")[1]) == 9 for c in cells)
        np.testing.assert_allclose([float(c) for c in cells], w, rtol=0, atol=5e-10)
