"""Calibration files: round trip, atomic writes, and validation on load."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.calibration.record import SCHEMA_VERSION
from eyetohand.core.errors import CalibrationFileError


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


def test_schema_1_files_still_load():
    """A file of schema version 1 (outliers and selection inside diagnostics, no optimizer status)
    loads into the same typed records and the same mapping."""
    import copy
    import json as _json
    import eyetohand as eh
    from eyetohand.simulate import CELLS
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=1)
    cal = eh.calibrate(pairs)
    d = _json.loads(cal.to_json())
    v1 = copy.deepcopy(d)
    v1["schema_version"] = 1
    v1["diagnostics"]["outliers"] = v1.pop("outliers")
    v1["diagnostics"]["selection"] = v1.pop("selection")
    v1.pop("tool_offset")
    for key in ("status", "success"):
        v1["optimizer"].pop(key)
    old = eh.Calibration.from_dict(v1)
    assert old.rejected_ids == cal.rejected_ids and old.rejected_ids
    assert old.selection.kind == cal.selection.kind
    assert [r.cv_rms for r in old.selection.rows] == [r.cv_rms for r in cal.selection.rows]
    assert old.optimizer.status == 1 and old.optimizer.success
    assert "outliers" not in old.diagnostics and "selection" not in old.diagnostics
    uv = pairs.uv[:5]
    assert np.array_equal(old.map(uv), cal.map(uv))
    # and it is written back as schema 2
    assert _json.loads(old.to_json())["schema_version"] == 2


def test_typed_records_refuse_malformed_fields():
    import json as _json
    import eyetohand as eh
    from eyetohand.core.errors import CalibrationFileError
    from eyetohand.simulate import CELLS
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=1)
    d = _json.loads(eh.calibrate(pairs).to_json())
    cases = [
        (("outliers",), "x", "'outliers' must be an object"),
        (("outliers", "rejected"), [{"id": "nope", "residual": 1.0}], "names pair 'nope'"),
        (("optimizer", "status"), 99, "'optimizer.status' must be one of"),
        (("optimizer", "nfev"), "many", "'optimizer.nfev' must be an integer"),
        (("metrics", "rms"), None, "'metrics.rms' must be a finite number"),
        (("tool_offset",), {"offset": [1, 2]}, "'tool_offset.rz_ref' must be a finite number"),
        (("tool_offset",), {"offset": [1, 2], "cov": [[1, 0], [0, 1]], "rz_ref": 0, "angles": [0, 90, 180]},
         "'tool_offset' is given but the pairs have no tool angle"),
    ]
    for path, value, msg in cases:
        bad = _json.loads(_json.dumps(d))
        node = bad
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        with pytest.raises(CalibrationFileError, match=msg):
            eh.Calibration.from_dict(bad)


@pytest.mark.parametrize("kind", ["homography", "homography+rbf"])
def test_infinite_condition_number_saves_as_null(tmp_path, kind):
    """A singular linear solve leaves ``condition_number`` inf in a model's state (the held-out
    benchmark found one: the pinhole fit of ``benchmarks/bench_heldout.py`` rotation-hard seed
    14003, whose save() then raised "Out of range float values are not JSON compliant"); the file
    stores null there (the format's "not determined"), and the calibration saves, loads and maps
    the same."""
    from eyetohand.fitting.diagnostics import describe_fit
    pairs = eh.datasets.paper().calibration
    c = eh.calibrate(pairs, model=kind, outliers="none")
    c.model.state["condition_number"] = float("inf")
    if "base" in c.model.state:
        c.model.state["base"]["condition_number"] = float("inf")
    c.diagnostics = describe_fit(pairs, c.model)
    assert c.diagnostics["condition_number"] is None
    assert any("badly conditioned (condition number inf" in w for w in c.diagnostics["warnings"])
    p = tmp_path / "c.json"
    c.save(p)
    d = json.loads(p.read_text())
    assert d["model"]["state"]["condition_number"] is None and d["diagnostics"]["condition_number"] is None
    back = eh.Calibration.load(p)
    uv = eh.datasets.paper().check.uv
    np.testing.assert_array_equal(back.map(uv), c.map(uv))
    assert back.model.state["condition_number"] is None


def test_a_file_written_by_an_earlier_version_loads():
    """tests/fixtures/calibration-0.1.0-09cb459-homography.json was written by the commit before this
    session's package layout (`calibrate(paper Table 1, model="homography")`): it must load as it is
    (the schema name is the file format's, not a module's) and map as a fit made now does."""
    old = eh.Calibration.load(Path(__file__).resolve().parents[1] / "fixtures"
                              / "calibration-0.1.0-09cb459-homography.json")
    assert old.to_dict()["schema"] == "eyetohand.calibration"
    now = eh.calibrate(eh.datasets.paper().calibration, model="homography")
    uv = eh.datasets.paper().check.uv
    np.testing.assert_allclose(old.map(uv), now.map(uv), rtol=0, atol=1e-9)
