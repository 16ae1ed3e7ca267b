"""A model kind added in one file (tests/models/toy_model.py) and registered in one call is handled by the
whole package with no other edit: the command line's choices, the automatic choice, the outlier
search (its own sampler), the inverse map, the exporters (its formula, and a refusal naming the
formats that can), the service's model list (which the page's menu is built from) and the
calibration registry.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from toy_model import ToyModel

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.exchange.export import export
from eyetohand.fitting.outliers import find_outliers
from eyetohand.models import CORRECTED_KINDS, MODELS, register_model

#: the toy camera: robot x = 0.2 u + 30, y = -0.15 v + 400 (mm), at z = 25
A, C, B, D, Z = 0.2, 30.0, -0.15, 400.0, 25.0
PLANTED = ["7", "20", "33"]


@pytest.fixture()
def toy():
    before, corrected = dict(MODELS), list(CORRECTED_KINDS)
    register_model(ToyModel)
    yield ToyModel
    MODELS.clear()
    MODELS.update(before)
    CORRECTED_KINDS[:] = corrected


def toy_pairs(outliers: bool = False, noise: float = 0.01, seed: int = 0) -> eh.PointPairs:
    """A 6 x 6 grid seen by the toy camera, robot noise ``noise`` mm; with ``outliers`` the pixels
    of the pairs :data:`PLANTED` moved by 20-30 px (mis-detections)."""
    rng = np.random.default_rng(seed)
    U, V = np.meshgrid(np.linspace(100, 1100, 6), np.linspace(100, 900, 6))
    uv = np.column_stack([U.ravel(), V.ravel()])
    xyz = np.column_stack([A * uv[:, 0] + C, B * uv[:, 1] + D, np.full(len(uv), Z)])
    xyz[:, :2] += rng.normal(0.0, noise, (len(uv), 2))
    if outliers:
        for i in map(int, PLANTED):
            uv[i] += rng.uniform(20.0, 30.0) * np.array([0.6, -0.8])
    return eh.pairs_from_arrays(uv, xyz, ids=[str(i) for i in range(len(uv))])


def test_register_refuses_what_the_package_could_not_handle(toy):
    assert register_model(ToyModel) is ToyModel                      # again: the same class, accepted
    with pytest.raises(eh.InputError, match="registered already"):
        register_model(type("Other", (ToyModel,), {}))
    with pytest.raises(eh.InputError, match="export_formats"):
        register_model(type("NoTable", (ToyModel,), {"kind": "notable", "export_formats": ("json",)}))
    with pytest.raises(eh.InputError, match="subclass of Model"):
        register_model(dict)
    with pytest.raises(TypeError, match="height_mode"):
        type("Flagged", (ToyModel,), {"kind": "flagged", "multi_height": True})


def test_command_line_takes_and_lists_it(toy, tmp_path, capsys):
    src = tmp_path / "pairs.csv"
    toy_pairs().to_csv(src)
    out = tmp_path / "toy.json"
    assert main(["calibrate", str(src), "-o", str(out), "--model", "toy", "--quiet"]) == 0
    cal = eh.Calibration.load(out)
    assert cal.model.kind == "toy"
    np.testing.assert_allclose(cal.model.params, [A, C, B, D], rtol=1e-3)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    assert "toy" in capsys.readouterr().out


def test_it_competes_in_the_automatic_choice(toy):
    """On data of the toy camera the automatic choice has a row for it and takes it: 4 parameters,
    as good as the affine map's 6 (the similarity, 4 too, cannot scale x and y apart)."""
    cal = eh.calibrate(toy_pairs(), outliers="none")
    rows = {r.model: r for r in cal.selection.rows}
    assert "toy" in rows and rows["toy"].ok
    assert cal.model.kind == "toy", cal.selection.format_table()
    assert rows["similarity"].cv_rms > 100 * rows["toy"].cv_rms


def test_outlier_search_uses_its_sampler(toy):
    calls = ToyModel.sampler_calls
    rep = find_outliers(toy_pairs(outliers=True), "toy", mode="ransac")
    assert ToyModel.sampler_calls > calls
    assert rep.rejected_ids == PLANTED
    cal = eh.calibrate(toy_pairs(outliers=True), model="toy")
    assert cal.rejected_ids == PLANTED
    assert np.abs(cal.model.params - [A, C, B, D]).max() < 1e-2


def test_inverse_and_exports(toy, tmp_path):
    cal = eh.calibrate(toy_pairs(), model="toy", outliers="none")
    uv = np.array([[150.0, 220.0], [800.0, 610.0]])
    np.testing.assert_allclose(cal.inverse(cal.map(uv)), uv, atol=1e-9)
    export(cal, "json", tmp_path / "toy-map.json")
    flat = json.loads((tmp_path / "toy-map.json").read_text())
    assert flat["form"] == "toy" and flat["model"] == "toy"
    x = flat["params"]["a"] * uv[:, 0] + flat["params"]["c"]
    np.testing.assert_allclose(x, cal.map(uv)[:, 0], rtol=1e-12)
    res = export(cal, "lut", tmp_path / "toy.csv", step=50.0)
    assert res.details["interpolation_error_max"] < 1e-9           # a map linear per axis: bilinear is exact
    with pytest.raises(eh.InputError, match="format 'opencv' cannot express model 'toy'.*'json'.*'lut'"):
        export(cal, "opencv", tmp_path / "toy.yml")
    assert not (tmp_path / "toy.yml").exists()


def test_service_lists_it_and_the_registry_keeps_it(toy, tmp_path):
    from fastapi.testclient import TestClient

    from eyetohand.registry import Registry, sqlite_url
    from eyetohand.service import create_app

    with TestClient(create_app(tmp_path / "data"), base_url="http://127.0.0.1:8000") as client:
        listed = {m["kind"]: m for m in client.get("/api/models").json()}
    assert listed["toy"] == {"kind": "toy", "summary": ToyModel.summary, "multi_height": False, "min_pairs": 2,
                             "corrected": False, "export_formats": ["json", "lut"]}
    assert listed["toy+rbf"]["corrected"] and listed["toy+rbf"]["export_formats"] == ["json", "lut"]
    cal = eh.calibrate(toy_pairs(), model="toy", outliers="none")
    reg = Registry(sqlite_url(tmp_path / "reg.sqlite3"), cache_ttl=0)
    cid = reg.add(cal)
    got = reg.get(cid)
    uv = np.array([[300.0, 400.0], [1000.0, 120.0]])
    assert got.model.kind == "toy"
    np.testing.assert_array_equal(got.map(uv), cal.map(uv))
