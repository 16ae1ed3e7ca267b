"""Outlier rejection, calibrated area and conditioning warnings, against planted ground truth.

Measured false-alarm rate on clean data (default alpha = 0.001): 0 of 100
seeds for homography, 0 of 40 for lens (asserted: at most 2 of 100 and 1 of
40, well above what the Bonferroni bound of 0.1 % predicts).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from eyetohand import Calibration, calibrate
from eyetohand.core.errors import DegenerateError, InputError
from eyetohand.models import MODELS
from eyetohand.data.pairs import pairs_from_arrays
from eyetohand.fitting.diagnostics import calibrated_hull, conditioning_warnings, inside_hull
from eyetohand.fitting.outliers import find_outliers
from eyetohand.simulate import CELLS


def _flat(name="outliers"):
    """Preset cell with the lens distortion removed: a homography represents it exactly."""
    cell = CELLS[name]()
    return cell.with_(camera=dataclasses.replace(cell.camera, k1=0.0, k2=0.0, p1=0.0, p2=0.0))


@pytest.mark.parametrize("kind, cell_fn, seeds", [
    ("homography", _flat, range(12)),
    ("lens", lambda: CELLS["outliers"](), range(8)),
    ("poly3", lambda: CELLS["outliers"](), range(6)),
    ("multiheight-lens", lambda: CELLS["two-heights"](), range(4)),
])
def test_planted_outliers_found_exactly(kind, cell_fn, seeds):
    cell = cell_fn()
    for seed in seeds:
        pairs, info = cell.calibration_pairs(seed=seed, n_outliers=3)
        rep = find_outliers(pairs, kind, seed=seed)
        assert sorted(r.id for r in rep.rejected) == sorted(info["outlier_ids"]), seed
        assert rep.n_inliers == len(pairs) - 3
        # residuals reported for the rejected pairs are the gross ones
        assert min(r.residual for r in rep.rejected) > rep.threshold


def test_affine_outliers_on_an_affine_truth():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1000, (20, 2))
    A = np.array([[0.11, 0.02, 30.0], [0.015, -0.1, 80.0]])
    for seed in range(10):
        r = np.random.default_rng(seed)
        xy = uv @ A[:, :2].T + A[:, 2] + r.normal(0, 0.01, (20, 2))
        bad = r.choice(20, 2, replace=False)
        xy[bad] += r.uniform(1, 3, (2, 2)) * r.choice([-1, 1], (2, 2))
        pairs = pairs_from_arrays(uv, np.column_stack([xy, np.zeros(20)]))
        rep = find_outliers(pairs, "affine", seed=seed)
        assert sorted(int(x.id) for x in rep.rejected) == sorted(bad.tolist())


@pytest.mark.slow
@pytest.mark.parametrize("kind, cell_fn, n_seeds, allowed", [
    ("homography", _flat, 100, 2),
    ("lens", lambda: CELLS["outliers"](), 40, 1),
])
def test_no_rejection_on_clean_data(kind, cell_fn, n_seeds, allowed):
    cell = cell_fn()
    flagged = 0
    for seed in range(n_seeds):
        pairs, _ = cell.calibration_pairs(seed=1000 + seed, n_outliers=0)
        flagged += len(find_outliers(pairs, kind, seed=seed).rejected) > 0
    assert flagged <= allowed


def test_noiseless_data_reject_nothing():
    pairs, _ = _flat().calibration_pairs(seed=0, n_outliers=0, pixel_noise=0.0, robot_noise=0.0)
    rep = find_outliers(pairs, "homography")
    assert rep.rejected == [] and rep.n_inliers == len(pairs)


def test_robust_fit_beats_plain_fit():
    cell = CELLS["outliers"]()
    chk = cell.check_pairs(300, seed=2)
    for seed in range(3):
        pairs, info = cell.calibration_pairs(seed=seed)
        plain = calibrate(pairs, model="lens", optimizer="lsq", outliers="none")
        robust = calibrate(pairs, model="lens", optimizer="lsq", outliers="auto")
        e_plain = np.sqrt(np.mean(np.sum((plain.map(chk.uv) - chk.xyz) ** 2, axis=1)))
        e_rob = np.sqrt(np.mean(np.sum((robust.map(chk.uv) - chk.xyz) ** 2, axis=1)))
        assert e_rob < 0.2 * e_plain
        assert e_rob < 0.05                                    # mm: at the noise level
        rej = robust.outliers.rejected
        assert sorted(r.id for r in rej) == sorted(info["outlier_ids"])


def test_report_is_json_and_deterministic():
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=5)
    a = find_outliers(pairs, "poly2", seed=3)
    b = find_outliers(pairs, "poly2", seed=3)
    d = json.loads(json.dumps(a.to_dict()))
    assert set(d) >= {"mode", "threshold", "sigma", "rejected", "n_inliers"}
    assert d == b.to_dict()
    assert all(set(r) == {"id", "residual"} for r in d["rejected"])


def test_sigma_estimates_the_noise():
    """The inlier noise estimate (dof-corrected) matches robot-space noise (mean of 30 seeds, 10 %)."""
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1000, (30, 2))
    sig = []
    for seed in range(30):
        r = np.random.default_rng(seed)
        xy = 0.1 * uv + r.normal(0, 0.02, (30, 2))
        rep = find_outliers(pairs_from_arrays(uv, np.column_stack([xy, np.zeros(30)])), "affine")
        sig.append(rep.sigma ** 2)
    assert np.sqrt(np.mean(sig)) == pytest.approx(0.02, rel=0.1)


def test_too_many_outliers_refused():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 1000, (12, 2))
    xy = 0.1 * uv
    xy[:7] = rng.uniform(0, 100, (7, 2))                      # 7 of 12 pairs are garbage
    pairs = pairs_from_arrays(uv, np.column_stack([xy, np.zeros(12)]))
    with pytest.raises(DegenerateError, match="too many outliers"):
        find_outliers(pairs, "affine")


def test_too_few_pairs_to_test():
    pairs, _ = CELLS["nine-points"]().calibration_pairs(seed=0)
    rep = find_outliers(pairs.subset(np.arange(5)), "homography")
    assert rep.n_inliers == 5 and "too few pairs" in rep.note
    with pytest.raises(DegenerateError, match="too few pairs to detect outliers"):
        find_outliers(pairs.subset(np.arange(5)), "homography", mode="ransac")


def test_nine_points_one_outlier():
    cell = CELLS["nine-points"]()
    hits = 0
    for seed in range(10):
        pairs, info = cell.calibration_pairs(seed=seed, n_outliers=1, outlier_px=(15.0, 30.0))
        rep = find_outliers(pairs, "homography", seed=seed)
        got = [r.id for r in rep.rejected]
        assert len(got) <= 1                                   # conservative with 9 pairs
        hits += got == info["outlier_ids"]
    assert hits >= 8


def test_bad_mode():
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=0)
    with pytest.raises(InputError, match="outlier mode"):
        find_outliers(pairs, "affine", mode="always")


# --------------------------------------------------------------------------- calibrated area, warnings

def test_hull_and_inside():
    rng = np.random.default_rng(0)
    uv = rng.uniform(100, 900, (40, 2))
    hull = calibrated_hull(uv)
    assert inside_hull(hull, uv).all()                         # every calibration pixel is inside or on it
    probe = rng.uniform(0, 1000, (5000, 2))
    from matplotlib.path import Path
    ref = Path(hull).contains_points(probe)
    got = inside_hull(hull, probe)
    # away from the boundary both agree
    edge = np.min(np.abs(probe[:, None, :] - hull[None]).sum(-1), axis=1) < 1e-3
    assert np.array_equal(got[~edge], ref[~edge])
    assert not inside_hull(hull, [[0.0, 0.0], [1000.0, 1000.0]]).any()


def test_calibration_inside_and_hull_in_file(tmp_path):
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=1)
    cal = calibrate(pairs, model="homography", optimizer="lsq", outliers="auto")
    hull = np.asarray(cal.diagnostics["hull"])
    assert hull.shape[1] == 2 and len(hull) >= 3
    cal.save(tmp_path / "c.json")
    back = Calibration.load(tmp_path / "c.json")
    uv = np.array([[640.0, 512.0], [5.0, 5.0], [3000.0, 10.0]])
    assert back.inside(uv).tolist() == [True, False, False]
    # the hull is of the inlier pixels: a rejected outlier pixel does not enlarge it
    assert np.array_equal(back.inside(pairs.uv), cal.inside(pairs.uv))


def test_nearly_collinear_warning():
    t = np.linspace(0, 1, 10)
    uv = np.column_stack([100 + 800 * t, 100 + 600 * t + 8 * np.sin(7 * t)])
    xyz = np.column_stack([0.1 * uv, np.zeros(10)])
    pairs = pairs_from_arrays(uv, xyz)
    warns = conditioning_warnings(MODELS["affine"].fit(pairs), pairs)
    assert any("pixels are nearly on one line" in w for w in warns)
    cal = calibrate(pairs, model="affine", optimizer="lsq", outliers="none")
    assert any("nearly on one line" in w for w in cal.diagnostics["warnings"])
    good, _ = CELLS["outliers"]().calibration_pairs(seed=0)
    assert conditioning_warnings(MODELS["affine"].fit(good), good) == []


def test_bad_conditioning_warning():
    pairs, _ = CELLS["outliers"]().calibration_pairs(seed=0)
    m = MODELS["affine"].fit(pairs)
    m.state["condition_number"] = 1e9
    assert any("badly conditioned" in w for w in conditioning_warnings(m, pairs))


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "eyetohand.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.slow
def test_cli_outliers_and_map_inside(tmp_path):
    cell = CELLS["outliers"]()
    pairs, info = cell.calibration_pairs(seed=3)
    pairs.to_csv(tmp_path / "pairs.csv")
    r = _cli("calibrate", "pairs.csv", "-o", "cal.json", "--model", "lens", "--optimizer", "lsq",
             "--outliers", "auto", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for i in info["outlier_ids"]:
        assert f"rejected pair {i}: residual" in r.stdout
    (tmp_path / "pts.csv").write_text("u,v\n640,512\n1,1\n")
    r = _cli("map", "cal.json", "pts.csv", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].endswith(",inside") and lines[1].endswith(",1") and lines[2].endswith(",0")
    assert "1 of 2 points are outside the calibrated area" in r.stderr


def test_model_misfit_is_not_called_outliers():
    """An affine map under strong lens distortion misfits the corners; the reference model
    (lens) fits them, so they are kept and the note says so - while planted errors are still found
    by a homography whose misfit is smaller than they are."""
    cell = CELLS["wide-angle"]()
    notes = 0
    for seed in range(4):
        pairs, _ = cell.calibration_pairs(seed=seed, n_outliers=0)
        rep = find_outliers(pairs, "affine", seed=seed)
        assert rep.rejected == []
        notes += "kept as model misfit" in rep.note
    assert notes >= 1
    pairs, info = CELLS["metres"]().calibration_pairs(seed=0, n_outliers=3)
    rep = find_outliers(pairs, "homography", seed=0)
    assert sorted(r.id for r in rep.rejected) == sorted(info["outlier_ids"])


@pytest.mark.slow
def test_strong_lens_keeps_an_edge_column():
    """Under a strong lens the homography sampler's consensus leaves out a whole edge column at
    times; the lens model fitted without it extrapolates to it badly, so re-deciding from that set
    alone rejected the column again (check rms 2 mm where 0.02 is possible, 10 of these 20 seeds).
    The verification started from all the pairs keeps it, and the extra-sum-of-squares test
    accepts it."""
    cell = CELLS["strong-wide-angle"]()
    flagged = 0
    for seed in range(100, 120):
        pairs, _ = cell.calibration_pairs(seed=seed)
        chk = cell.check_pairs(200, seed=10_000 + seed)
        cal = calibrate(pairs, model="lens", optimizer="lsq", outliers="auto", seed=seed)
        plain = calibrate(pairs, model="lens", optimizer="lsq", outliers="none")
        flagged += len(cal.rejected_ids) > 0
        err = np.linalg.norm(cal.map(chk.uv)[:, :2] - chk.xyz[:, :2], axis=1)
        ref = np.linalg.norm(plain.map(chk.uv)[:, :2] - chk.xyz[:, :2], axis=1)
        # the robust fit is the plain fit (nothing rejected) or within 20 % of it in rms
        assert np.sqrt(np.mean(err ** 2)) <= 1.2 * np.sqrt(np.mean(ref ** 2)), seed
    assert flagged <= 1


@pytest.mark.slow
def test_strong_lens_outliers_found_exactly():
    """Under the strong lens a homography misfits the corners by as much as a mis-detection (30 px),
    so its least median of squares was sampled on the raw pixels and its consensus kept planted
    errors that the pinhole then masked (3 of these 6 seeds found none or part).  Sampled on pixels
    undistorted by homography + k1, the pinhole and the default calibrate() reject exactly the
    planted mis-detections (5-30 px)."""
    cell = CELLS["strong-wide-angle"]()
    for seed in range(6):
        pairs, info = cell.calibration_pairs(seed=seed, n_outliers=3)
        rep = find_outliers(pairs, "pinhole", seed=seed)
        assert sorted(r.id for r in rep.rejected) == sorted(info["outlier_ids"]), seed
        cal = calibrate(pairs, seed=seed)
        assert sorted(cal.rejected_ids) == sorted(info["outlier_ids"]), seed
        chk = cell.check_pairs(200, seed=10_000 + seed)
        err = np.linalg.norm(cal.map(chk.uv)[:, :2] - chk.xyz[:, :2], axis=1)
        assert np.sqrt(np.mean(err ** 2)) < 0.05, seed       # noise-limited: 0.02 mm, vs 1-8 mm kept


def test_lens_rejections_confirmed_by_the_pinhole():
    """``lens`` is the reference of the other targets, so its own rejections are confirmed by the
    pinhole camera (free principal point, k3), which fits the corners of a strong lens that ``lens``
    misfits: only the planted errors are rejected, the misfit pairs are kept with a note."""
    cell = CELLS["strong-wide-angle"]()
    for seed, n_out in ((1, 1), (1, 0), (0, 3), (2, 3)):
        pairs, info = cell.calibration_pairs(seed=seed, n_outliers=n_out)
        rep = find_outliers(pairs, "lens", seed=seed)
        assert sorted(r.id for r in rep.rejected) == sorted(info["outlier_ids"]), seed
        if "kept as model misfit" in rep.note:
            assert "reference model 'pinhole'" in rep.note


@pytest.mark.slow
def test_a_far_worse_reference_does_not_veto_a_few_rejections():
    """Scenes of the independent generator (benchmarks/bench_heldout.py): under a strong lens the
    ``lens`` reference, with the planted error it would keep, has a noise estimate 80x the pinhole's;
    its veto kept the error (4-21x the oracle).  Now the planted pairs are rejected and the map is near
    the oracle; on a scene where the square-pixel pinhole rejects both edge columns (12 of 36 pairs, a
    misfit pattern, not a few errors) the reference's veto still stands."""
    from benchmarks.bench_heldout import CATEGORIES, check_error, make_scene, oracle
    spec = next(c for c in CATEGORIES if c.name == "rotation-hard")
    sc = make_scene(spec, 14003)
    cal = calibrate(sc.pairs, seed=0)
    assert set(sc.planted) <= set(cal.rejected_ids) and len(cal.rejected_ids) <= len(sc.planted) + 2
    ref = oracle(sc)
    from benchmarks.bench_heldout import _command_error
    err = _command_error(sc, cal.map(sc.check_uv, rz=sc.check_rz))
    assert err < 1.5 * check_error(sc, ref["xy"], ref["offset"])
    spec = next(c for c in CATEGORIES if c.name == "wide-angle")
    sc = make_scene(spec, 2002)
    rep = find_outliers(sc.pairs, "pinhole", seed=0)
    assert rep.rejected == [] and "fit the reference model 'lens'" in rep.note


def test_poly3_misfit_at_a_corner_is_confirmed_by_lens():
    """poly3's largest residuals on clean lens cells are at a grid corner; ``lens`` (its reference)
    fits that pair, so it is kept as model misfit.  (Giving ``lens`` its own reference had for a while
    left poly3 with none, and the corner pair was rejected on every seed.)"""
    for name in ("wide-angle", "tilt"):
        for seed in range(3):
            pairs, _ = CELLS[name]().calibration_pairs(seed=seed)
            rep = find_outliers(pairs, "poly3", seed=seed)
            assert rep.rejected == [], (name, seed, rep.note)
            assert "fit the reference model 'lens'" in rep.note
