"""Automatic model choice: cross-validation values, the one-standard-error rule,
candidate filtering and outlier-aware scoring.

The models here are small local polynomial maps, registered for these tests only (and given
as candidates by name), so the tests check the selection logic against hand-computed values
independently of the registry's own models; one test runs the registry as it stands.
"""

import math

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import DegenerateError
from eyetohand.models.base import Model, planar_state
from eyetohand.fitting.choice import Selection, choose_model
from eyetohand.fitting.crossval import cv_score, folds_for
from eyetohand.simulate import CELLS, Camera, Cell


def _features(uv, deg, ns):
    u = (uv[:, 0] - ns[0]) / ns[2]
    v = (uv[:, 1] - ns[1]) / ns[2]
    return np.stack([u ** i * v ** (d - i) for d in range(deg + 1) for i in range(d + 1)], axis=-1)


def poly_model(deg):
    nf = (deg + 1) * (deg + 2) // 2

    class Poly(Model):
        kind = f"tpoly{deg}"
        param_names = [f"c{i}" for i in range(2 * nf)]

        @classmethod
        def min_pairs(cls):
            return nf

        @classmethod
        def _fit(cls, pairs):
            c = pairs.uv.mean(0)
            ns = [float(c[0]), float(c[1]), float(np.sqrt(np.mean(np.sum((pairs.uv - c) ** 2, 1))))]
            F = _features(pairs.uv, deg, ns)
            coef, *_ = np.linalg.lstsq(F, pairs.xyz[:, :2], rcond=None)
            st = planar_state(pairs)
            st["ns"] = ns
            return cls(coef.T.ravel(), st)

        def forward(self, params, uv, z):
            F = _features(uv, deg, self.state["ns"])                       # (N, nf)
            C = params.reshape(params.shape[:-1] + (2, nf))
            xy = np.einsum("nf,...kf->...nk", F, C)
            zz = np.full(xy.shape[:-1] + (1,), self.state["z0"])
            return np.concatenate([xy, zz], axis=-1)

    return Poly


P1, P2, P3 = poly_model(1), poly_model(2), poly_model(3)
CANDS = [P1.kind, P2.kind, P3.kind]


@pytest.fixture(autouse=True)
def _local_models():
    """The local models in the registry for each test, and out of it after."""
    from eyetohand.models import CORRECTED_KINDS, MODELS, register_model
    before, corrected = dict(MODELS), list(CORRECTED_KINDS)
    for cls in (P1, P2, P3):
        register_model(cls)
    yield
    MODELS.clear()
    MODELS.update(before)
    CORRECTED_KINDS[:] = corrected


def test_cv_rms_equals_hand_computed_leave_one_out():
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=2)
    sel = choose_model(pairs, optimizer="none", candidates=CANDS)
    assert sel.scheme == "leave-one-out" and sel.n_scored == len(pairs)
    e = []
    for i in range(len(pairs)):
        keep = np.delete(np.arange(len(pairs)), i)
        A = np.column_stack([pairs.uv[keep], np.ones(len(keep))])
        coef, *_ = np.linalg.lstsq(A, pairs.xyz[keep, :2], rcond=None)
        e.append(np.linalg.norm(np.r_[pairs.uv[i], 1.0] @ coef - pairs.xyz[i, :2]))
    e = np.array(e)
    row = next(r for r in sel.rows if r.model == "tpoly1")
    assert row.cv_rms == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-9)
    assert row.max == pytest.approx(e.max(), rel=1e-9)
    se = np.std(e ** 2, ddof=1) / np.sqrt(len(e)) / (2 * row.cv_rms)
    assert row.cv_se == pytest.approx(se, rel=1e-9)
    A = np.column_stack([pairs.uv, np.ones(len(pairs))])
    coef, *_ = np.linalg.lstsq(A, pairs.xyz[:, :2], rcond=None)
    train = np.sqrt(np.mean(np.sum((A @ coef - pairs.xyz[:, :2]) ** 2, 1)))
    assert row.train_rms == pytest.approx(train, rel=1e-9)


def test_cv_score_delta_method():
    e = np.array([1.0, 2.0, 2.0, 3.0])
    rms, se, mx = cv_score(e)
    assert rms == pytest.approx(math.sqrt(4.5))
    assert se == pytest.approx(np.std(e ** 2, ddof=1) / 2 / (2 * math.sqrt(4.5)))
    assert mx == 3.0


def _affine_cell():
    # far camera, long lens, no distortion: the map is affine to about 1e-4 of the noise
    cam = Camera(fx=2e5, fy=2e5, distance=60000.0)
    return Cell(cam, grid=(3, 3), pixel_noise=0.3, robot_noise=0.0)


def test_nine_points_do_not_get_a_cubic():
    cell = _affine_cell()
    chosen = []
    for seed in range(10):
        pairs, _ = cell.calibration_pairs(seed=seed)
        sel = choose_model(pairs, optimizer="none", candidates=CANDS)
        row3 = next(r for r in sel.rows if r.model == "tpoly3")
        assert not row3.ok and "needs 10 pairs" in row3.note       # cubic cannot even be cross-validated
        chosen.append(sel.kind)
    # the truth is affine: the quadratic is never clearly better, so the simplest model wins
    assert chosen.count("tpoly1") >= 9, chosen


def test_strong_distortion_gets_the_flexible_model():
    cell = CELLS["wide-angle"]().with_(grid=(7, 7))
    for seed in range(3):
        pairs, _ = cell.calibration_pairs(seed=seed)
        sel = choose_model(pairs, optimizer="none", candidates=CANDS)
        assert sel.kind == "tpoly3"
        r = {row.model: row for row in sel.rows}
        assert r["tpoly3"].cv_rms < 0.3 * r["tpoly1"].cv_rms


def test_one_standard_error_rule():
    cell = _affine_cell().with_(grid=(6, 6))
    pairs, _ = cell.calibration_pairs(seed=0)
    sel = choose_model(pairs, optimizer="none", candidates=CANDS)
    ok = [r for r in sel.rows if r.ok]
    best = min(ok, key=lambda r: r.cv_rms)
    limit = best.cv_rms + best.cv_se
    within = [r for r in ok if r.cv_rms <= limit]
    assert sel.kind == min(within, key=lambda r: r.n_params).model
    chosen = next(r for r in sel.rows if r.model == sel.kind)
    assert chosen.n_params == min(r.n_params for r in within)


def test_kfold_above_forty_pairs_is_seeded():
    pairs, _ = CELLS["tilt"]().calibration_pairs(grid=(7, 7), seed=0)
    a = choose_model(pairs, optimizer="none", seed=3, candidates=CANDS)
    b = choose_model(pairs, optimizer="none", seed=3, candidates=CANDS)
    c = choose_model(pairs, optimizer="none", seed=4, candidates=CANDS)
    assert a.scheme == "10-fold"
    assert [r.cv_rms for r in a.rows] == [r.cv_rms for r in b.rows]
    assert [r.cv_rms for r in a.rows] != [r.cv_rms for r in c.rows]
    folds, scheme = folds_for(49, 3)
    assert scheme == "10-fold" and sorted(np.concatenate(folds).tolist()) == list(range(49))
    assert max(len(f) for f in folds) == 5


def test_to_dict_round_trip_and_table():
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=0)
    sel = choose_model(pairs, optimizer="none", candidates=CANDS)
    d = sel.to_dict()
    assert d["chosen"] == sel.kind and len(d["candidates"]) == 3
    back = Selection.from_dict(d)
    assert back.kind == sel.kind and [r.cv_rms for r in back.rows] == [r.cv_rms for r in sel.rows]
    text = sel.format_table()
    assert f"* {sel.kind}" in text and "leave-one-out" in text
    for r in sel.rows:
        assert r.model in text


def test_no_candidate_for_two_heights_raises_or_picks_multi_height():
    pairs, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    multi = [k for k, c in eh.MODELS.items() if c.multi_height]
    if not multi:
        with pytest.raises(DegenerateError, match="height"):
            choose_model(pairs)
    else:
        sel = choose_model(pairs)
        assert all(eh.MODELS[r.model].multi_height for r in sel.rows)


def test_registry_candidates_exclude_paper():
    """The automatic candidates: the coarse set the classes declare, in registry order, never 'paper'."""
    from eyetohand.fitting.choice import automatic_candidates
    pairs, _ = CELLS["tilt"]().calibration_pairs(seed=0)
    single = [c.kind for c in automatic_candidates(1)]
    assert single == ["affine", "similarity", "homography", "lens", "lens-k1", "pinhole"]
    assert [c.kind for c in automatic_candidates(2)] == ["multiheight", "multiheight-lens", "multiheight-k1",
                                                        "multiheight-pinhole-k1", "multiheight-pinhole"]
    # the 12-parameter lens competes from 12 pairs in a training fold, the others from their minimum
    assert {c.kind: c.auto_pairs() for c in automatic_candidates(1)} == {
        "affine": 3, "similarity": 3, "homography": 4, "lens": 12, "lens-k1": 6, "pinhole": 12}
    sel = choose_model(pairs, optimizer="none")
    assert [r.model for r in sel.rows if not r.model.endswith("+rbf")] == single
    # then the residual-corrected candidates (on the plain choice and the best plain row)
    assert {r.model for r in sel.rows if r.model.endswith("+rbf")} <= {k + "+rbf" for k in single}


def test_outlier_scoring_uses_consensus(monkeypatch):
    """With a stand-in outlier finder that flags the planted ids for good models
    and extra good points for the affine one, the scored set excludes exactly
    the planted outliers, and the affine model is still scored on the points
    it rejected."""
    cell = CELLS["outliers"]()
    pairs, info = cell.calibration_pairs(seed=1)
    planted = set(info["outlier_index"].tolist())

    class Report:
        def __init__(self, inliers):
            self.inliers = inliers

    def search_outliers(p, cls, mode="auto", seed=0, alpha=0.001, cache=None):
        bad = set(planted)
        if cls.kind == "tpoly1":
            bad |= {0, 4, 20, 24}                       # corners: wrongly rejected
        return Report(np.array([i for i in range(len(p)) if i not in bad]))

    import eyetohand.fitting.choice as choice
    monkeypatch.setattr(choice, "search_outliers", search_outliers)
    sel = choose_model(pairs, optimizer="none", outliers="auto", candidates=CANDS)
    r = {row.model: row for row in sel.rows}
    assert r["tpoly1"].n_outliers == 7 and r["tpoly2"].n_outliers == 3
    assert sel.n_scored == 22
    assert set(sel.excluded_ids) == set(info["outlier_ids"])
    # scored on the same 22 pairs: the affine row's max includes a corner it rejected
    clean = pairs.subset(np.array(sorted(set(range(25)) - planted)))
    ref = choose_model(clean, optimizer="none", candidates=[P2.kind])
    assert r["tpoly2"].cv_rms == pytest.approx(ref.rows[0].cv_rms, rel=1e-12)
    without = choose_model(pairs, optimizer="none", candidates=CANDS)
    assert min(x.cv_rms for x in sel.rows if x.ok) < 0.2 * min(x.cv_rms for x in without.rows if x.ok)


def test_calibrate_auto_is_default_and_stores_selection(tmp_path, capsys):
    single = [k for k, c in eh.MODELS.items() if not c.multi_height and k != "paper"]
    if not single:
        pytest.skip("no single-height model registered besides 'paper'")
    pairs, _ = CELLS["nine-points"]().calibration_pairs(seed=0)
    cal = eh.calibrate(pairs)
    sel = cal.selection.to_dict()
    assert cal.model.kind == sel["chosen"]
    assert sel["chosen"] != "poly3"
    row = next(r for r in sel["candidates"] if r["model"] == sel["chosen"])
    assert cal.diagnostics["cv"]["rms"] == row["cv_rms"]
    assert cal.diagnostics["dof"] == 2 * len(pairs) - cal.model.n_params
    # the command prints the table and the choice
    from eyetohand.cli import main
    src = tmp_path / "p.csv"
    pairs.to_csv(src)
    assert main(["calibrate", str(src), "-o", str(tmp_path / "c.json"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "leave-one-out" in out and f"* {sel['chosen']}" in out and f"chose {sel['chosen']}" in out
    assert eh.Calibration.load(tmp_path / "c.json").model.kind == sel["chosen"]


@pytest.mark.slow
def test_batched_gauss_newton_folds_equal_per_fold_least_squares(monkeypatch):
    import eyetohand.fitting.crossval as S
    if "lsq" not in eh.OPTIMIZERS or "lens" not in eh.MODELS:
        pytest.skip("needs the lsq optimizer and the lens model")
    for name in ("tilt", "wide-angle"):
        pairs, _ = CELLS[name]().calibration_pairs(seed=3)
        fast = choose_model(pairs, optimizer="lsq")
        monkeypatch.setattr(S, "FAST_FOLDS", False)
        slow = choose_model(pairs, optimizer="lsq")
        monkeypatch.setattr(S, "FAST_FOLDS", True)
        assert fast.kind == slow.kind
        for a, b in zip(fast.rows, slow.rows):
            if a.ok:
                # the same fold minima: CV rms to 1e-5 (the per-fold optimizer stops at 1e-8 tolerances).
                # The pinhole camera's folds are refitted in pixels, its own objective: the batched
                # Gauss-Newton steps (three and ten agree to 1e-6) and the per-fold trust-region
                # refinement (capped at 50 evaluations, as the model's own fit) stop at slightly
                # different points of the focal length's flat valley: 0.54 % on tilt, 0.36 % on
                # wide-angle (with pinhole+rbf, which starts from the same folds, 0.43 %), far below
                # the CV's standard error (about 10 %); docs/models.md
                assert a.cv_rms == pytest.approx(b.cv_rms, rel=1e-2 if "pinhole" in a.model else 1e-5)


def test_degenerate_pairs_name_every_candidate():
    # all pixels on one line: no candidate can be fitted, and the message says why for each
    uv = np.column_stack([np.linspace(0, 100, 6), np.linspace(0, 50, 6)])
    xyz = np.column_stack([np.linspace(0, 10, 6), np.linspace(3, 8, 6), np.zeros(6)])
    pairs = eh.pairs_from_arrays(uv, xyz)
    with pytest.raises(DegenerateError) as exc:
        choose_model(pairs, optimizer="none", candidates=CANDS)
    msg = str(exc.value)
    assert "tpoly1" in msg and "tpoly2" in msg and "tpoly3" in msg and "collinear" in msg
    # too few pairs for any fold of the cubic: skipped with its reason, the others still compared
    few, _ = CELLS["tilt"]().calibration_pairs(grid=(3, 3), seed=0)
    sel = choose_model(few, optimizer="none", candidates=CANDS)
    assert sel.kind in ("tpoly1", "tpoly2")
    assert "needs 10 pairs, a training fold has 8" in next(r.note for r in sel.rows if r.model == "tpoly3")


@pytest.mark.parametrize("cell_name, seed", [("nine-points", 0), ("nine-points", 1), ("tilt", 0), ("outliers", 1)])
def test_nine_pairs_with_one_misdetection(cell_name, seed):
    # 3x3 grid, one planted 5-30 px mis-detection: the candidates that misfit the distorted image
    # (affine, similarity, poly2) cannot see it; only the sharpest candidates decide what is scored,
    # so the default calibration rejects exactly the planted pair and stays at the noise level
    cell = CELLS[cell_name]()
    pairs, info = cell.calibration_pairs(grid=(3, 3), n_outliers=1, seed=seed)
    cal = eh.calibrate(pairs, seed=seed)
    rejected = cal.rejected_ids
    assert rejected == list(info["outlier_ids"])
    chk = cell.check_pairs(100, seed=99)
    e = np.linalg.norm(cal.map(chk.uv)[:, :2] - chk.xyz[:, :2], axis=1)
    # measured 0.026-0.066 mm rms; the mis-detection left in gives 0.9-2.3 mm
    assert np.sqrt(np.mean(e ** 2)) < 0.1


def test_robot_z_noise_is_not_a_second_height():
    # a robot that reports z with 0.01-0.05 mm of noise (1e-3 of the x-y span is the limit) has not
    # moved to another height: the same choice and map as with the exact z
    d = eh.datasets.paper()
    ref = eh.calibrate(d.calibration)
    for sd in (0.01, 0.05):
        xyz = d.calibration.xyz.copy()
        xyz[:, 2] += np.random.default_rng(0).normal(0, sd, len(xyz))
        pairs = eh.pairs_from_arrays(d.calibration.uv, xyz)
        assert len(pairs.heights()) == 1 and pairs.is_coplanar()
        cal = eh.calibrate(pairs)
        assert cal.model.kind == ref.model.kind
        np.testing.assert_allclose(cal.map(d.check.uv)[:, :2], ref.map(d.check.uv)[:, :2], atol=1e-9)


# --------------------------------------------------------------------------- restricted to an export format

def test_choice_restricted_to_opencv_says_what_it_costs(tmp_path):
    """The paper data choose homography+rbf, which OpenCV cannot express; asked for a model the
    OpenCV YAML can hold, the rule picks among the others (every candidate cross-validated the
    same way: the table's numbers are the unrestricted run's), and the reason names the
    unrestricted choice and both CV rms.  The file keeps the restriction; the YAML exports."""
    from eyetohand.exchange.export import export
    from eyetohand.fitting.choice import one_se_rule
    pairs = eh.datasets.paper().calibration
    free = choose_model(pairs)
    sel = choose_model(pairs, exportable="opencv")
    assert free.kind == "homography+rbf" and free.exportable is None and free.unrestricted is None
    assert sel.kind == "homography" and sel.exportable == "opencv" and sel.unrestricted == "homography+rbf"
    assert [(r.model, r.cv_rms, r.cv_se) for r in sel.rows] == [(r.model, r.cv_rms, r.cv_se) for r in free.rows]
    # the restricted choice is the rule over the rows OpenCV can express
    allowed = [r for r in sel.rows if r.ok and not r.model.endswith("+rbf")]
    assert one_se_rule(allowed, "mm")[0].model == sel.kind
    a, b = sel.unrestricted_row().cv_rms, sel.chosen_row().cv_rms
    assert (a, b) == (pytest.approx(0.01987, abs=5e-5), pytest.approx(0.03084, abs=5e-5))
    assert sel.reason.endswith(f"among the models format 'opencv' can express: the unrestricted choice would be "
                               f"homography+rbf with CV rms {a:.4g} mm against homography's {b:.4g} mm, "
                               f"{b / a:.3g} times as large")
    assert "not expressible as opencv" in next(r.note for r in sel.rows if r.model == "homography+rbf")
    back = Selection.from_dict(sel.to_dict())
    assert (back.exportable, back.unrestricted, back.reason) == ("opencv", "homography+rbf", sel.reason)
    cal = eh.calibrate(pairs, exportable="opencv")
    assert cal.model.kind == "homography" and cal.selection.unrestricted == "homography+rbf"
    cal.save(tmp_path / "c.json")
    assert eh.Calibration.load(tmp_path / "c.json").selection.exportable == "opencv"
    export(cal, "opencv", tmp_path / "c.yml")
    # a format that holds every candidate changes nothing, and says so
    js = choose_model(pairs, exportable="json")
    assert js.kind == free.kind and js.reason.endswith("which is the unrestricted choice too")


def test_export_restriction_bad_values_and_named_models():
    pairs = eh.datasets.paper().calibration
    with pytest.raises(eh.InputError, match=r"`exportable` must be one of opencv, json, lut; got 'yaml'"):
        eh.calibrate(pairs, exportable="yaml")
    with pytest.raises(eh.InputError, match=r"^format 'opencv' cannot express model 'poly2' exactly: a polynomial map "
                                            r".*; use format 'json' .* or 'lut' .*; or let the model be chosen "
                                            r"\(model 'auto'\) among those format 'opencv' can express$"):
        eh.calibrate(pairs, model="poly2", exportable="opencv")
    assert eh.calibrate(pairs, model="homography+rbf", exportable="json").model.kind == "homography+rbf"


def test_export_restriction_reaches_the_rotation_calibration():
    """With poses at several tool angles the model is chosen on the grid (and on the targets): the
    restriction applies there too."""
    wide = CELLS["wide-angle"]()
    pairs, _ = wide.rotation_pairs(offset=(25.0, -8.0), arc=120.0, n_poses=5, seed=0)
    cal = eh.calibrate(pairs, exportable="opencv")
    assert cal.tool_offset is not None
    assert cal.selection.exportable == "opencv" and "opencv" in type(cal.model).export_formats


def test_cli_calibrate_exportable(tmp_path, capsys):
    from eyetohand.cli import main
    src = tmp_path / "table1.csv"
    eh.datasets.paper().calibration.to_csv(src)
    assert main(["calibrate", str(src), "-o", str(tmp_path / "c.json"), "--exportable", "opencv", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "chose homography: " in out and "the unrestricted choice would be homography+rbf with CV rms" in out
    assert main(["export", str(tmp_path / "c.json"), "--format", "opencv", "-o", str(tmp_path / "c.yml")]) == 0
    assert main(["calibrate", str(src), "-o", str(tmp_path / "p.json"), "--model", "poly2",
                 "--exportable", "opencv"]) == 2
    assert "cannot express model 'poly2'" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


def test_export_restriction_without_corrected_candidates(monkeypatch):
    """Above CORRECTION_MAX_PAIRS no corrected candidate is cross-validated: the restricted choice is
    then the plain rule's, and says it is the unrestricted one too."""
    import eyetohand.fitting.choice as sel_mod
    monkeypatch.setattr(sel_mod, "CORRECTION_MAX_PAIRS", 10)
    pairs = eh.datasets.paper().calibration
    sel = choose_model(pairs, exportable="opencv")
    assert sel.kind == sel.unrestricted == "homography"
    assert not any(r.model.endswith("+rbf") for r in sel.rows)
    assert sel.reason.endswith("among the models format 'opencv' can express, which is the unrestricted choice too")
