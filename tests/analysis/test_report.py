"""The report: numbers recomputed from the file, valid images, one-line errors."""

import csv
import json

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.analysis.report import FILES, make_report
from eyetohand.simulate import CELLS
from eyetohand.fitting.uncertainty import fit_uncertainty


@pytest.fixture(scope="module")
def outlier_calibration(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    pairs, info = CELLS["outliers"]().calibration_pairs(seed=0)
    cal = eh.calibrate(pairs, outliers="auto")
    path = d / "cal.json"
    cal.save(path)
    return path, info


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_report_values_from_file(outlier_calibration, tmp_path):
    path, info = outlier_calibration
    cal = eh.Calibration.load(path)
    out = tmp_path / "r"
    rep = make_report(path, out)
    for f in FILES:
        assert (out / f).is_file()
    # residuals.csv: mapped minus actual of every stored pair
    rows = _rows(out / "residuals.csv")
    assert [r["id"] for r in rows] == list(cal.pairs.ids)
    res = cal.residuals()
    got = np.array([[float(r[k]) for k in ("dx", "dy", "dz")] for r in rows])
    np.testing.assert_allclose(got, res, rtol=0, atol=1e-12)
    e = np.linalg.norm(res, axis=1)
    assert rep["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert rep["max"] == pytest.approx(e.max(), rel=1e-12)
    assert rep["rms_inliers"] == pytest.approx(cal.metrics["rms"], rel=1e-12)  # metrics: the pairs fitted
    # outliers: the rejected ids, flagged in the table, are the planted ones here
    rejected = cal.rejected_ids
    assert rep["outliers"] == rejected
    assert sorted(rejected) == sorted(info["outlier_ids"])
    assert {r["id"] for r in rows if r["outlier"] == "yes"} == set(rejected)
    inl = np.array([r["outlier"] == "no" for r in rows])
    assert rep["rms_inliers"] == pytest.approx(np.sqrt(np.mean(e[inl] ** 2)), rel=1e-12)
    # the predicted-error column is the covariance propagation on the inliers
    unc = fit_uncertainty(cal.pairs.subset(np.nonzero(inl)[0]), cal.model)
    pred = np.array([float(r["predicted_1sigma"]) for r in rows])
    np.testing.assert_allclose(pred, unc.predicted_error(cal.pairs.uv), rtol=1e-9)
    assert rep["noise_sigma"] == pytest.approx(unc.sigma, rel=1e-12)
    assert rep["dof"] == 2 * int(inl.sum()) - cal.model.n_params
    # CV table and report.md carry the stored numbers
    cv_rows = _rows(out / "cv.csv")
    sel = cal.selection.to_dict()
    assert [r["model"] for r in cv_rows] == [c["model"] for c in sel["candidates"]]
    chosen = next(r for r in cv_rows if r["chosen"] == "yes")
    assert chosen["model"] == cal.model.kind == sel["chosen"]
    md = (out / "report.md").read_text()
    assert f"{rep['rms']:.4g} mm" in md and f"{rep['noise_sigma']:.4g} mm" in md
    assert f"{rep['cv']['rms']:.4g} mm" in md
    for i in rejected:
        assert f"| {i} |" in md


def test_pngs_are_valid_images(outlier_calibration, tmp_path):
    path, _ = outlier_calibration
    make_report(path, tmp_path)
    for f in ("residuals.png", "predicted_error.png"):
        img = cv2.imread(str(tmp_path / f))
        assert img is not None and img.shape[0] > 300 and img.shape[1] > 300 and img.shape[2] == 3
        assert img.std() > 10          # not a blank canvas


def test_report_of_named_model_recomputes_cv_table(tmp_path):
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=1)
    cal = eh.calibrate(pairs, model="homography")
    cal.save(tmp_path / "c.json")
    rep = make_report(tmp_path / "c.json", tmp_path / "r")
    cv_rows = _rows(tmp_path / "r" / "cv.csv")
    assert "homography" in [r["model"] for r in cv_rows]
    assert "recomputed" in (tmp_path / "r" / "report.md").read_text()
    assert rep["outliers"] == [] and rep["rms"] == pytest.approx(cal.metrics["rms"], rel=1e-12)


def test_paper_data_report(tmp_path):
    cal = eh.calibrate(eh.datasets.paper().calibration, model="paper")
    rep = make_report(cal, tmp_path)
    assert rep["dof"] == 2 * 16 - 6          # 6 identifiable of the paper model's 12 at one height
    assert rep["condition_number"] == pytest.approx(cal.diagnostics["condition_number"])


def test_cli_report_and_bad_file(outlier_calibration, tmp_path, capsys):
    path, _ = outlier_calibration
    assert main(["report", str(path), "-o", str(tmp_path / "ok")]) == 0
    assert "rms" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    data = json.loads(path.read_text())
    data["model"]["params"][0] += 1.0          # edited parameters no longer reproduce the stored rms
    bad.write_text(json.dumps(data))
    assert main(["report", str(bad), "-o", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.json" in err and "Traceback" not in err
    assert not (tmp_path / "no").exists()
    assert main(["report", str(tmp_path / "missing.json"), "-o", str(tmp_path / "no")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_report_of_a_residual_corrected_model(tmp_path):
    """The paper's Table 1 gives homography+rbf, which spends 32.0 of the 32 degrees of freedom: the
    report says so instead of a noise sigma, lists each smoother with its effective size (as the
    CLI's table does, and the dof in cv.csv), and draws no parameter-covariance error map for it
    (the correction's own variance is not in that covariance)."""
    cal = eh.calibrate(eh.datasets.paper().calibration)
    assert cal.model.kind == "homography+rbf"
    path = tmp_path / "cal.json"
    cal.save(path)
    rep = make_report(path, tmp_path / "r")
    md = (tmp_path / "r" / "report.md").read_text()
    dof = cal.model.dof
    assert f"not available: the residual correction spends {dof:.1f} of the 32 degrees of freedom" in md
    assert f"| **homography+rbf** | {dof:.1f} effective |" in md
    assert "| homography | 8 |" in md
    rows = {r["model"]: r for r in _rows(tmp_path / "r" / "cv.csv")}
    assert float(rows["homography+rbf"]["dof"]) == pytest.approx(dof, rel=1e-12)
    assert rows["homography"]["dof"] == ""
    assert "predicted 1-sigma error over the map" not in md
    assert rep["noise_sigma"] is None
    from eyetohand.plotting.report import predicted_error_figure
    import matplotlib.pyplot as plt
    fig, stats = predicted_error_figure(cal)
    try:
        assert stats == {}
        assert "not available for a residual-corrected model" in fig.axes[0].get_title()
    finally:
        plt.close(fig)
