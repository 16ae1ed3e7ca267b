"""Section V reproduction from the bundled data (``eyetohand paper``)."""

import csv
import json

import numpy as np
import pytest

from eyetohand import InputError
from eyetohand.analysis import baseline
from eyetohand.data import datasets
from eyetohand.cli import main
from eyetohand.optimize import OPTIMIZERS
from eyetohand.analysis.paper import reproduce


@pytest.fixture(scope="module")
def rep(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return reproduce(seed=0, preset="paper", out_dir=out), out


def test_linear_check_errors_against_independent_fit(rep):
    r, _ = rep
    d = datasets.paper()
    # ground truth: the linear solution is the least-squares affine map (x, y) -> (u, v) of Table 1, inverted
    c, k = d.calibration, d.check
    coef, *_ = np.linalg.lstsq(np.column_stack([c.xyz[:, :2], np.ones(len(c))]), c.uv, rcond=None)
    H = np.vstack([coef.T, [0, 0, 1]])                                  # pixel = H (x, y, 1)
    xy = (np.linalg.solve(H, np.column_stack([k.uv, np.ones(len(k))]).T).T)[:, :2]
    lin = r.method("linear")
    assert np.abs(lin.predicted[:, :2] - xy).max() < 1e-9             # mm
    assert np.abs(lin.predicted[:, 2] - k.z).max() < 1e-9
    # what the code gives (the paper's Table 3 prints 0.1953 mm rms; not reproducible, see the report)
    s = lin.summary
    assert s["rms"] == pytest.approx(0.03243, abs=5e-5)
    assert s["mean"] == pytest.approx(0.02344, abs=5e-5)
    assert s["max"] == pytest.approx(0.08236, abs=5e-5)


def test_hybrid_pso_seed0(rep):
    r, _ = rep
    pso, lin = r.method("hybrid_pso"), r.method("linear")
    info = pso.info
    assert info["optimizer"] == "pso" and info["settings"]["preset"] == "paper"
    assert info["fitness"] <= info["fitness_start"]
    assert info["fitness_start"] == pytest.approx(lin.info["fitness"], rel=1e-14)
    assert info["fitness_start"] == pytest.approx(0.1058335, abs=1e-7)
    assert len(pso.history) == 150 and pso.history[-1] == info["fitness"]
    assert pso.summary["rms"] == pytest.approx(0.03244, abs=1e-4)
    if "lsq" in OPTIMIZERS:
        assert r.method("lsq").info["fitness"] <= info["fitness"] + 1e-12
    # seeded: the same call gives the same numbers
    again = reproduce(seed=0, preset="paper")
    assert again.method("hybrid_pso").history == pso.history


@pytest.mark.skipif("lsq" not in OPTIMIZERS, reason="optimizer 'lsq' not registered")
def test_least_squares_is_closed_form_optimum(rep):
    # for the paper model at one height the mapping is affine in (u, v): the optimum of eq. (16) is
    # the linear regression of (x, y, z) on (u, v, 1)
    r, _ = rep
    c = datasets.paper().calibration
    A = np.column_stack([c.uv, np.ones(len(c))])
    coef, *_ = np.linalg.lstsq(A, c.xyz, rcond=None)
    f_opt = float(np.sqrt(np.sum((A @ coef - c.xyz) ** 2)))
    assert r.method("lsq").info["fitness"] == pytest.approx(f_opt, abs=1e-9)


def test_printed_tables_match_the_papers_error_columns(rep):
    # errors of the printed predictions against the actual coordinates = the paper's printed ε columns
    r, _ = rep
    t2, t3, t4 = (r.method(k) for k in ("paper_table2_reference19", "paper_table3_linear",
                                        "paper_table4_hybrid_pso"))
    assert all(m.source == "printed" and "printed" in m.label for m in (t2, t3, t4))
    assert np.allclose(t2.error[0], [-0.0202, -0.6498], atol=1e-4)
    assert np.allclose(t3.error[0], [0.2395, -0.2758], atol=1e-4)
    assert np.allclose(t3.error[5], [-0.1990, 0.1446], atol=1e-4)
    assert np.allclose(t4.error[8], [-0.0443, -0.0097], atol=1e-4)
    # Table 4's text: "the error ... does not exceed 0.0898"
    assert t4.norm.max() < 0.0898
    assert t3.summary["rms"] == pytest.approx(0.1953, abs=1e-4)
    assert t4.summary["rms"] == pytest.approx(0.0330, abs=1e-4)


def test_report_files(rep):
    r, out = rep
    names = {"report.md", "summary.csv", "results.json", "fig4_fitness.png", "fig5_errors.png",
             "check_linear.csv", "check_hybrid_pso.csv", "check_paper_table3_linear.csv",
             "check_paper_table4_hybrid_pso.csv", "check_paper_table2_reference19.csv", "check_reference19.csv"}
    assert names <= {p.name for p in out.iterdir()}
    for png in ("fig4_fitness.png", "fig5_errors.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text()
    assert "| method | source | rms | mean | max |" in md
    assert md.count("| id | image (u, v) | actual (x, y, z) |") == len(r.methods)
    assert "Table 3" in md and "does not reproduce" in md
    assert "Reference [19] (Table 2) does not reproduce" in md
    lin = r.method("linear")
    assert f"| {lin.label} | computed | {lin.summary['rms']:.5f} |" in md
    with open(out / "check_linear.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 and {"u", "v", "x", "y", "z", "x_calc", "ex", "norm"} <= set(rows[0])
    assert float(rows[0]["norm"]) == pytest.approx(lin.norm[0], abs=1e-6)
    with open(out / "summary.csv", newline="") as fh:
        summary = list(csv.DictReader(fh))
    assert [s["key"] for s in summary] == [m.key for m in r.methods]
    data = json.loads((out / "results.json").read_text())
    assert data == json.loads(json.dumps(r.to_dict()))


def test_to_dict_keys(rep):
    r, _ = rep
    d = r.to_dict()
    assert {"schema", "schema_version", "seed", "preset", "units", "check", "methods", "summary",
            "implied_by_printed", "as_written", "files"} <= set(d)
    m = d["methods"][0]
    assert {"key", "label", "source", "predicted", "error", "norm", "summary", "info", "history"} <= set(m)
    json.dumps(reproduce(seed=1, preset="scaled").to_dict(), allow_nan=False)     # JSON-able, no files


def test_bad_arguments_write_nothing(tmp_path):
    with pytest.raises(InputError, match="`preset` must be one of"):
        reproduce(preset="fast", out_dir=tmp_path / "x")
    with pytest.raises(InputError, match="`seed` must be a non-negative integer"):
        reproduce(seed=-1, out_dir=tmp_path / "x")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_cli(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["paper", "--out", str(out), "--seed", "0"]) == 0
    text = capsys.readouterr().out
    assert "linear (computed)" in text and "paper's Table 4 (hybrid PSO), printed" in text
    assert "reference [19] method, computed by this package (OpenCV calibrateCamera + plane intersection)" in text
    assert (out / "report.md").is_file()
    assert main(["paper", "--out", str(tmp_path / "bad"), "--seed", "-2"]) == 2
    assert "seed" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    with pytest.raises(SystemExit):
        main(["paper", "--preset", "fast"])


def test_eyetohand_default_beside_the_paper(rep):
    # the package's defaults on the same split: the same calibration as eyetohand.calibrate gives
    import eyetohand as eh
    rep, _ = rep
    own = rep.method("eyetohand_default")
    d = eh.datasets.paper()
    cal = eh.calibrate(d.calibration, seed=rep.seed)
    np.testing.assert_allclose(own.predicted, cal.map(d.check.uv), rtol=0, atol=1e-12)
    e = np.linalg.norm(cal.map(d.check.uv) - d.check.xyz, axis=1)
    assert own.summary["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    # what the code gives today (docs/accuracy.md): below the paper model's 0.0324 mm
    assert own.summary["rms"] < rep.method("linear").summary["rms"]


def test_reference19_computed_beside_the_printed_table(rep):
    # the method of the paper's ref. [19] run here: the same as eyetohand.analysis.baseline on Table 1, labelled as
    # computed, beside the paper's printed Table 2, labelled as the paper's
    import cv2
    r, _ = rep
    d = datasets.paper()
    ref = r.method("reference19")
    t2 = r.method("paper_table2_reference19")
    assert ref.source == "computed" and "computed by this package" in ref.label and "calibrateCamera" in ref.label
    assert t2.source == "printed" and "paper's Table 2" in t2.label and "printed" in t2.label
    keys = [m.key for m in r.methods]
    assert keys.index("reference19") < keys.index("paper_table2_reference19")
    # own recomputation: the baseline fitted to Table 1 maps the check pixels to the same points
    fit = baseline.fit(d.calibration)
    np.testing.assert_allclose(ref.predicted, fit.map(d.check.uv), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.error, ref.predicted - d.check.xyz, rtol=0, atol=1e-12)
    e = np.linalg.norm(ref.predicted - d.check.xyz, axis=1)
    assert ref.summary["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    # ground truth of the geometry: each predicted point, seen through the fitted camera, is its check pixel
    cam = ref.info["camera"]
    obj = (ref.predicted - np.array(cam["centre"])) * cam["scale"]
    uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), np.array(cam["rvec"]), np.array(cam["tvec_object_units"]),
                              np.array(cam["K"]), np.array(cam["dist"]))
    np.testing.assert_allclose(uv.reshape(-1, 2), d.check.uv, atol=1e-6)                 # px
    assert cam["principal_point_source"] == "bounding box of the calibration pixels"
    # what the code gives (the paper prints 0.3696 mm rms for [19]; not reproducible, see docs/paper.md):
    # the check points within the 0.02-0.03 mm of the other fits of Table 1
    assert ref.summary["rms"] == pytest.approx(0.0189, abs=5e-4)
    assert ref.info["fitness"] == pytest.approx(np.linalg.norm(fit.residuals(d.calibration)), rel=1e-12)


def test_the_report_labels_training_rms_and_shows_the_expected_error(rep):
    """paper-results/report.md: the fit table's Table 1 column is the training rms, labelled, and each
    computed method's expected error on new points stands beside it (the default homography+rbf:
    its leave-one-out CV 0.0199 mm, not its training 5.46e-06 mm)."""
    import eyetohand as eh
    r, out = rep
    md = (out / "report.md").read_text()
    assert "| training rms on Table 1 (mm) | expected error on new points (mm) |" in md
    cal = eh.calibrate(datasets.paper().calibration, seed=0)
    exp = cal.expected_error()
    row = [s for s in md.splitlines() if s.startswith("| eyetohand default: homography+rbf")][-1]   # the fit table
    assert f"| 5.46e-06 | {exp.rms:.4f} (leave-one-out) |" in row and f"{exp.rms:.4f}" == "0.0199"
    # the paper model's three fits: the leave-one-out of its kind, whatever the optimizer
    paper = eh.calibrate(datasets.paper().calibration, model="paper", outliers="none").expected_error()
    for key in ("linear", "hybrid_pso", "lsq"):
        assert r.method(key).info["expected"]["rms"] == pytest.approx(paper.rms, rel=1e-6)
