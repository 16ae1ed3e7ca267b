"""The calibrate and map commands: outputs, and bad input that loses nothing."""

import csv
import subprocess
import sys

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.data.datasets import paper_csv


@pytest.fixture()
def table1(tmp_path):
    p = tmp_path / "t1.csv"
    p.write_bytes(paper_csv("calibration").read_bytes())
    return p


def test_calibrate_and_map(tmp_path, table1, capsys):
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(table1), "-o", str(out), "--model", "paper", "--optimizer", "none"]) == 0
    text = capsys.readouterr().out
    cal = eh.Calibration.load(out)
    assert f"rms {cal.metrics['rms']:.4f} mm" in text and "model paper" in text
    pts = tmp_path / "pts.csv"
    pts.write_text("id,u,v\na,329.15,1440.61\nb,554.166,1283.44\n")
    res = tmp_path / "res.csv"
    assert main(["map", str(out), str(pts), "-o", str(res)]) == 0
    rows = list(csv.DictReader(res.open()))
    assert [r["id"] for r in rows] == ["a", "b"]
    xyz = cal.map([[329.15, 1440.61], [554.166, 1283.44]])
    got = np.array([[float(r[c]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(got, xyz, atol=1e-6)


def test_bad_row_keeps_existing_calibration(tmp_path, table1):
    out = tmp_path / "cal.json"
    out.write_text("precious")
    lines = table1.read_text().splitlines()
    lines[5] = lines[5].replace("337.659", "33x.659")
    table1.write_text("\n".join(lines) + "\n")
    r = subprocess.run([sys.executable, "-m", "eyetohand.cli", "calibrate", str(table1), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "t1.csv line 6: column 'u' is not a number ('33x.659')" in r.stderr
    assert "Traceback" not in r.stderr
    assert out.read_text() == "precious"


def test_map_at_other_height_is_an_error(tmp_path, table1, capsys):
    out = tmp_path / "cal.json"
    eh.calibrate(eh.load_pairs(table1), model="paper", optimizer="none").save(out)
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v,z\n329.15,1440.61,100\n")
    dest = tmp_path / "res.csv"
    assert main(["map", str(out), str(pts), "-o", str(dest)]) == 2
    assert "working height z = 167.417 only" in capsys.readouterr().err
    assert not dest.exists()


def test_bad_calibration_file(tmp_path, capsys):
    bad = tmp_path / "c.json"
    bad.write_text("[]")
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v\n1,2\n")
    assert main(["map", str(bad), str(pts)]) == 2
    assert "c.json: not a calibration file" in capsys.readouterr().err


def test_no_input(tmp_path, capsys):
    assert main(["calibrate", "-o", str(tmp_path / "c.json")]) == 2
    assert "give a point-pair file" in capsys.readouterr().err
