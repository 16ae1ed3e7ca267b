"""The one error figure of a calibration is its expected error on new points, everywhere.

The paper's Table 1 chooses ``homography+rbf``, a smoother that nearly interpolates its 16 pairs
(training rms 5e-6 mm); its expected error on new points is its nested leave-one-out CV, about
0.0199 mm.  Every interface that shows one figure for a calibration must show that one, labelled,
and the training residuals labelled as such; a smoother's per-pair residuals are its leave-one-out
residuals and its size its effective number of parameters.

Tolerances: a cross-validation recomputed by refits without each pair agrees with the stored one
to 1e-6 relative (1e-3 for the lens model: Gauss-Newton folds against refits to their own
convergence, 1.3e-4 measured); a smoother's
closed-form leave-one-out residuals agree with refits without each pair (same hyper-parameters and
pixel normalisation, base refitted by least squares) to 5e-3 of the largest held-out residual
(1.3e-3 measured: the homography base is linearised at the full fit), their rms with the
pipeline's own refits (whose pixel normalisation moves with the pairs) to 5 % (2.6 % measured).
"""

from __future__ import annotations

import copy
import csv
import json
import math
from importlib import resources

import numpy as np
import pytest
from fastapi.testclient import TestClient

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import correction as C
from eyetohand.registry import Registry
from eyetohand.analysis.report import make_report
from eyetohand.service import create_app
from eyetohand.fitting.uncertainty import ExpectedError, expected_error, fit_uncertainty
from eyetohand.analysis.verify import verify

BASE = "http://127.0.0.1:8000"


@pytest.fixture(scope="module")
def paper():
    return eh.datasets.paper()


@pytest.fixture(scope="module")
def auto(paper):
    """The paper data's automatic calibration, as ``eyetohand calibrate table1.csv`` makes it."""
    cal = eh.calibrate(paper.calibration)
    assert cal.model.kind == "homography+rbf"
    return cal


def _norms(res: np.ndarray) -> np.ndarray:
    return np.linalg.norm(res, axis=1)


def _rms(res: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(res[:, :2] ** 2, axis=1))))


def _loo_by_refits(kind: str, pairs, optimizer: str = "lsq", options=None) -> np.ndarray:
    """Held-out residuals (N, 2), mapped minus actual, by refitting without each pair."""
    n = len(pairs)
    out = np.empty((n, 2))
    for i in range(n):
        keep = np.delete(np.arange(n), i)
        m = fit_model(pairs.subset(keep), kind, optimizer, options=options).model
        out[i] = m(pairs.uv[i:i + 1])[0, :2] - pairs.xyz[i, :2]
    return out


# --------------------------------------------------------------------------- the library

def test_a_smoothers_expected_error_is_its_cross_validation_not_its_training_rms(auto):
    exp = auto.expected_error()
    assert exp.method == "cross-validation" and exp.scheme == "leave-one-out" and exp.how == "leave-one-out"
    assert exp.rms == auto.selection.chosen_row().cv_rms == auto.diagnostics["cv"]["rms"]
    assert exp.rms == pytest.approx(0.0199, abs=5e-4)
    assert exp.training_rms == auto.metrics["rms"] < 1e-4
    assert auto.model.effective_params == pytest.approx(32.0, abs=0.05) == auto.model.dof
    assert auto.model.size_text() == f"{auto.model.dof:.1f} effective parameters: homography's 8 and a residual correction"


def test_smoother_pair_residuals_are_leave_one_out_equal_to_refits(auto, paper, monkeypatch):
    """Calibration.pair_residuals of the smoother against 16 refits without each pair at the stored
    hyper-parameters, in the full set's normalised pixel frame (the closed form's) and in each
    refit's own (the fit pipeline's)."""
    pairs = paper.calibration
    c = auto.model.state["correction"]
    choice = (c["epsilon"], c["smoothing"])
    loo = auto.pair_residuals()
    assert auto.residual_kind == "leave-one-out"
    # what the fit chose the smoothing on (there at the base's own fit, here at the stored base
    # parameters, one Gauss-Newton step away: 1.7e-5 relative measured)
    assert _rms(loo) == pytest.approx(c["loo_rms"], rel=1e-4)
    own = _loo_by_refits("homography+rbf", pairs, options={"choice": choice})
    assert _rms(loo) == pytest.approx(_rms(own), rel=0.05)
    T = C.normalisation(pairs.uv)
    monkeypatch.setattr(C, "normalisation", lambda pts: T)
    fixed = _loo_by_refits("homography+rbf", pairs, options={"choice": choice})
    np.testing.assert_allclose(loo[:, :2], fixed, rtol=0, atol=5e-3 * np.abs(fixed).max())
    # they are the held-out size, not the training one
    assert np.median(_norms(loo)) > 100 * np.max(_norms(auto.residuals()))
    # and the pixel shifts drawn over the image are theirs
    p = auto.target_pairs()
    np.testing.assert_allclose(auto.pixel_residuals(), auto.model.pixel_shifts(p.uv, p.z, loo), rtol=1e-12)


def test_an_affine_smoother_leave_one_out_is_exact_and_no_correction_gives_the_bases(paper, monkeypatch):
    """A base linear in its parameters (affine): the closed form equals the refits to rounding (1e-8
    of the largest held-out residual) in the full set's pixel frame; a correction the leave-one-out
    turned down ("none") gives the base's own least-squares leave-one-out."""
    pairs = paper.calibration
    choice = (0.7, 1e-3)
    m = fit_model(pairs, "affine+rbf", options={"choice": choice}).model
    assert m.state["correction"]["kernel"] == "gaussian"
    got = m.pair_residuals(pairs)[:, :2]
    none = fit_model(pairs, "affine+rbf", options={"choice": (1.0, math.inf)}).model
    assert none.state["correction"]["kernel"] == "none"
    np.testing.assert_allclose(none.pair_residuals(pairs)[:, :2], _loo_by_refits("affine", pairs),
                               rtol=0, atol=1e-9)
    T = C.normalisation(pairs.uv)
    monkeypatch.setattr(C, "normalisation", lambda pts: T)
    brute = _loo_by_refits("affine+rbf", pairs, options={"choice": choice})
    np.testing.assert_allclose(got, brute, rtol=0, atol=1e-8 * np.abs(brute).max())
    with pytest.raises(ValueError, match="the 16 pairs it was fitted to; got 15 other pairs"):
        m.pair_residuals(pairs.subset(np.arange(15)))


@pytest.mark.parametrize("kind, rel", [("paper", 1e-6), ("affine", 1e-6), ("homography", 1e-6), ("lens-k1", 1e-3)])
def test_a_named_models_expected_error_is_its_leave_one_out(kind, rel, paper):
    """For every parametric kind the figure is the leave-one-out of least-squares refits (the lens
    model's fold fits are Gauss-Newton steps from the full fit, the refits here least squares to
    their own tolerance: 1.3e-4 relative measured)."""
    pairs = paper.calibration
    cal = eh.calibrate(pairs, model=kind, outliers="none")
    exp = cal.expected_error()
    assert exp.method == "cross-validation" and exp.how == "leave-one-out"
    assert exp.rms == pytest.approx(_rms(_loo_by_refits(kind, pairs)), rel=rel)
    assert exp.rms > exp.training_rms == cal.metrics["rms"]
    assert cal.residual_kind == "training"
    np.testing.assert_array_equal(cal.pair_residuals(), cal.residuals())
    assert cal.model.effective_params == cal.model.n_params
    assert cal.model.size_text() == f"{cal.model.n_params} parameters"


@pytest.mark.parametrize("optimizer", ["pso", "none"])
def test_the_expected_error_of_a_fit_away_from_the_least_squares_start_is_still_its_kinds(optimizer, paper):
    """The folds start from the least-squares fit: a particle swarm's result (or the paper model's
    linear fit) used as the start gave 0.047 and 0.049 mm for the paper model against its 0.0346."""
    pairs = paper.calibration
    cal = eh.calibrate(pairs, model="paper", optimizer=optimizer, outliers="none",
                       settings={"preset": "paper"} if optimizer == "pso" else None)
    assert cal.expected_error().rms == pytest.approx(_rms(_loo_by_refits("paper", pairs)), rel=1e-6)


def test_files_without_a_cross_validation_show_the_prediction_or_say_they_have_none(auto, paper):
    pairs = paper.calibration
    cal = eh.calibrate(pairs, model="homography", outliers="none")
    d = copy.deepcopy(cal.to_dict())
    del d["diagnostics"]["cv"]
    old = eh.Calibration.from_dict(d)
    exp = old.expected_error()
    unc = fit_uncertainty(old.fitted_pairs(), old.model)
    pe = unc.predicted_error(pairs.uv)
    assert exp.method == "predicted" and exp.how == "predicted from the fit's noise, no cross-validation"
    assert exp.rms == pytest.approx(math.sqrt(2 * unc.sigma ** 2 + np.mean(pe ** 2)), rel=1e-9)
    # computed when asked (the report does): the cross-validation the file would have held
    assert old.expected_error(compute=True).rms == pytest.approx(cal.expected_error().rms, rel=1e-9)
    # nothing at all (a file of an early version): the training rms, labelled as such
    d["diagnostics"] = {}
    bare = eh.Calibration.from_dict(d).expected_error()
    assert bare.rms is None and bare.method == "none" and bare.how == "training rms, no held-out estimate"
    line = bare.text(lambda v: [f"{x:.4g}" for x in v], "mm")
    assert line.startswith(f"training rms {cal.metrics['rms']:.4g} mm, no held-out estimate of the error on new points")
    # a smoother without its cross-validation: the correction's own closed-form leave-one-out
    d = copy.deepcopy(auto.to_dict())
    del d["diagnostics"]["cv"]
    sm = eh.Calibration.from_dict(d).expected_error()
    assert sm.method == "leave-one-out" and sm.rms == auto.model.state["correction"]["loo_rms"]
    assert sm.how == "closed-form leave-one-out at the chosen smoothing"
    # a record saves and loads itself
    assert ExpectedError.from_dict(auto.expected_error().to_dict()) == auto.expected_error()


def test_too_few_pairs_for_any_estimate_says_so(paper):
    pairs = paper.calibration.subset(np.arange(4))
    cal = eh.calibrate(pairs, model="homography", outliers="none")
    exp = cal.expected_error()
    assert exp.rms is None and exp.method == "none"
    assert "a fold has 3" in exp.note and "no degrees of freedom" in exp.note
    assert expected_error({}, 0.5).note == "the file holds neither a cross-validation nor a noise estimate"
    assert cal.summary().splitlines()[0].endswith(
        f"4 pairs: training rms {cal.metrics['rms']:.3g} mm, no held-out estimate of the error on new points "
        f"({exp.note})")


# --------------------------------------------------------------------------- every interface

def test_cli_calibrate_headline(tmp_path, capsys):
    with resources.as_file(eh.datasets.paper_csv("calibration")) as p:
        assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out.splitlines()
    cal = eh.Calibration.load(tmp_path / "c.json")
    i = next(i for i, s in enumerate(out) if s.startswith("model homography+rbf ("))
    assert out[i] == (f"model homography+rbf ({cal.model.dof:.1f} effective parameters: homography's 8 and a residual "
                      f"correction), optimizer lsq, 16 pairs: expected error on new points "
                      f"{cal.expected_error().rms:.3g} mm rms (leave-one-out)")
    assert "0.0199 mm rms" in out[i] and "e-06" not in out[i]
    assert out[i + 1].startswith("training residuals: rms 5.46e-06 mm, max ")


def test_report_headline_and_leave_one_out_residuals(auto, tmp_path, capsys):
    rep = make_report(auto, tmp_path / "r")
    md = (tmp_path / "r" / "report.md").read_text()
    exp = auto.expected_error()
    assert f"| **expected error on new points** (leave-one-out) | **{exp.rms:.4g} mm** rms" in md
    assert md.index("expected error on new points") < md.index("training rms residual")
    assert f"| training rms residual, all pairs | {auto.metrics['rms']:.4g} mm |" in md
    assert rep["expected"]["rms"] == exp.rms and rep["residual_kind"] == "leave-one-out"
    with open(tmp_path / "r" / "residuals.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    got = np.array([[float(r[k]) for k in ("dx", "dy", "dz")] for r in rows])
    np.testing.assert_allclose(got, auto.pair_residuals(), rtol=0, atol=1e-12)
    mapped = np.array([[float(r[k]) for k in ("x_mapped", "y_mapped")] for r in rows])
    np.testing.assert_allclose(mapped - auto.pairs.xyz[:, :2], got[:, :2], rtol=0, atol=1e-9)
    auto.save(tmp_path / "c.json")
    assert main(["report", str(tmp_path / "c.json"), "-o", str(tmp_path / "r2")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("expected error on new points 0.0199 mm rms (leave-one-out)")
    assert lines[2] == f"leave-one-out residuals (residuals.csv, residuals.png): rms {_rms(auto.pair_residuals()):.3g} mm on the pairs fitted"


def test_service_registry_and_cli_list_show_the_expected_error(auto, paper, tmp_path, capsys):
    data = tmp_path / "data"
    with TestClient(create_app(data), base_url=BASE) as c:
        assert c.post("/api/cells", json={"name": "line-1"}).status_code == 201
        r = c.post("/api/calibrations", json={"pairs": paper.calibration.to_records(), "cell": "line-1"})
        assert r.status_code == 201, r.text
        view = r.json()
        cid = view["id"]
        cal = eh.Calibration.from_dict(c.get(f"/api/calibrations/{cid}").json())
        exp = cal.expected_error()
        assert view["model"] == "homography+rbf" and exp.rms == pytest.approx(auto.expected_error().rms, rel=1e-12)
        assert view["expected_error"] == exp.to_dict()
        assert view["effective_params"] == cal.model.dof and view["size"] == cal.model.size_text()
        assert view["residual_kind"] == "leave-one-out"
        loo = cal.pair_residuals()
        duv = cal.pixel_residuals()
        for row, d, q in zip(view["residuals"], loo, duv):
            assert [row["dx"], row["dy"], row["dz"]] == pytest.approx(d.tolist(), abs=1e-15)
            assert [row["du"], row["dv"]] == pytest.approx(q.tolist(), abs=1e-12)
        listed = next(x for x in c.get("/api/calibrations").json() if x["id"] == cid)
        assert listed["expected_rms"] == exp.rms and listed["expected_how"] == "leave-one-out"
        assert listed["rms"] == cal.metrics["rms"]                     # the training rms, named as such
        version = c.get("/api/cells/line-1").json()["versions"][0]
        assert version["expected_rms"] == exp.rms and version["expected_how"] == "leave-one-out"
    reg = Registry.for_data_dir(data)
    assert reg.info(cid)["expected_rms"] == exp.rms
    reg.close()
    assert main(["registry", "list", "--data-dir", str(data)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert f"expected {exp.rms:.4g} mm rms (leave-one-out)" in line and "5.46e-06" not in line


def test_verify_expects_the_expected_error(auto, paper):
    v = verify(auto, paper.check)
    assert v.expected_rms == auto.expected_error().rms
    d = copy.deepcopy(auto.to_dict())
    del d["diagnostics"]["cv"]
    v = verify(eh.Calibration.from_dict(d), paper.check)
    assert v.expected_rms == auto.model.state["correction"]["loo_rms"]
    assert json.dumps(v.to_dict(), allow_nan=False)
