"""Calibration files: round trip, atomic writes, and validation on load."""

import json
import os

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.calibration import SCHEMA_VERSION
from eyetohand.errors import CalibrationFileError


@pytest.fixture(scope="module")
def cal():
    return eh.calibrate(eh.datasets.paper().calibration, model="paper", optimizer="none", seed=3)


def test_round_trip(tmp_path, cal):
    p = tmp_path / "c.json"
    cal.save(p)
    back = eh.Calibration.load(p)
    uv = eh.datasets.paper().check.uv
    np.testing.assert_array_equal(back.map(uv), cal.map(uv))
    assert back.model.kind == "paper" and back.units == "mm"
    assert back.pairs.ids == cal.pairs.ids
    np.testing.assert_array_equal(back.pairs.xyz, cal.pairs.xyz)
    d = json.loads(p.read_text())
    assert d["schema"] == "eyetohand.calibration" and d["schema_version"] == SCHEMA_VERSION
    assert d["eyetohand_version"] == eh.__version__
    assert d["optimizer"]["name"] == "none" and d["optimizer"]["seed"] == 3
    assert d["model"]["param_names"][:4] == ["b11", "b12", "b13", "b14"]
    assert d["metrics"]["n"] == 16
    assert d["metrics"]["rms"] == pytest.approx(np.sqrt(np.mean(np.sum(cal.residuals() ** 2, axis=1))))


def test_map_shapes(cal):
    assert cal.map([441.615, 1362.01]).shape == (3,)
    assert cal.map(np.zeros((4, 2))).shape == (4, 3)
    with pytest.raises(eh.InputError, match=r"`uv` must have shape \(N, 2\)"):
        cal.map(np.zeros((4, 3)))


def test_save_is_atomic(tmp_path, cal, monkeypatch):
    p = tmp_path / "c.json"
    p.write_text("old contents")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        cal.save(p)
    assert p.read_text() == "old contents"
    assert os.listdir(tmp_path) == ["c.json"]  # no temp file left behind


def edit(tmp_path, cal, change):
    d = cal.to_dict()
    change(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(schema="other"), "not an eyetohand calibration ('schema' is 'other'"),
    (lambda d: d.update(schema_version=99), "written by a newer eyetohand (schema version 99)"),
    (lambda d: d.pop("model"), "missing 'model'"),
    (lambda d: d.update(pairs={}), "'pairs' must be a list"),
    (lambda d: d["model"].update(kind="magic"), "'model.kind' is 'magic'"),
    (lambda d: d["model"].update(params=[1, 2]), "model 'paper' has 12 parameters; the file has 2"),
    (lambda d: d["model"].update(params=["a"] * 12), "'model.params' must be a list of numbers"),
    (lambda d: d["model"]["params"].__setitem__(0, d["model"]["params"][0] * 1.01),
     "the parameters give rms"),
    (lambda d: d["pairs"][2].pop("x"), "pairs: pairs[2]: missing field 'x'"),
    (lambda d: d.update(units="parsec"), "unknown robot unit 'parsec'"),
])
def test_load_validation(tmp_path, cal, change, message):
    p = edit(tmp_path, cal, change)
    with pytest.raises(CalibrationFileError) as exc:
        eh.Calibration.load(p)
    assert message in str(exc.value)
    assert str(exc.value).startswith("bad.json: ")


def test_load_not_json(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{ nope")
    with pytest.raises(CalibrationFileError, match=r"x.json: not valid JSON \(line 1"):
        eh.Calibration.load(p)
    with pytest.raises(CalibrationFileError, match="no such file"):
        eh.Calibration.load(tmp_path / "missing.json")
