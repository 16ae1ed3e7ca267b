"""The smooth residual correction ``<base>+rbf`` against ground truth.

Tolerances: closed-form leave-one-out agrees with scipy RBFInterpolator refits to 1e-8 of the largest
held-out residual, and affine+rbf with RBFInterpolator to 1e-9 mm (rounding and central-difference
Jacobians); units (mm vs m) to 1e-6 relative.  Factors
on simulated cells are measured over the seeds shown and stated with margin (docs/models.md).
"""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

import eyetohand as eh
from eyetohand.core.errors import CalibrationFileError, InputError
from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import CorrectedModel, get_model, model_from_dict
from eyetohand.models import correction as C
from eyetohand.data.pairs import pairs_from_arrays
from eyetohand.fitting.choice import Selection, choose_model
from eyetohand.simulate import CELLS


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(a[:, :2] ** 2, axis=1))))


@pytest.fixture(scope="module")
def paper():
    return eh.datasets.paper()


def test_kinds_resolve_and_multiheight_is_refused():
    cls = get_model("homography+rbf")
    assert issubclass(cls, CorrectedModel) and cls.base is get_model("homography")
    assert get_model("homography+rbf") is cls                       # one class per base
    with pytest.raises(InputError, match="several heights"):
        get_model("multiheight+rbf")
    with pytest.raises(InputError, match="unknown model"):
        get_model("nosuch+rbf")


def test_closed_form_leave_one_out_equals_refits(paper):
    """For a base linear in its parameters (affine) the fit is penalised least squares, so the
    closed-form held-out residuals equal 16 refits without the pair (scipy's RBFInterpolator,
    Gaussian kernel with an affine polynomial, in the same normalised frame), to rounding."""
    pairs = paper.calibration
    n = len(pairs)
    for choice in [(0.7, 1e-6), (1.0, 1e-3), (0.5, 1.0)]:
        full = fit_model(pairs, "affine").model
        T = C.normalisation(pairs.uv)
        p = C.normalised(pairs.uv, [T[0, 0], T[0, 2], T[1, 2]])
        U, _, _ = C.base_tangent(full, pairs)
        closed, _ = C.Spectrum(p, C.complement(U), choice[0]).loo(choice[1], -full.residuals(pairs)[:, :2])
        brute = np.empty((n, 2))
        for i in range(n):
            keep = np.delete(np.arange(n), i)
            ref = RBFInterpolator(p[keep], pairs.xyz[keep, :2], kernel="gaussian", epsilon=choice[0],
                                  smoothing=choice[1], degree=1)
            brute[i] = pairs.xyz[i, :2] - ref(p[i:i + 1])[0]
        np.testing.assert_allclose(closed, brute, rtol=0, atol=1e-8 * np.abs(brute).max())


def test_affine_base_is_scipy_rbf_interpolator(paper):
    """affine+rbf with fixed hyper-parameters is scipy's Gaussian RBFInterpolator with an affine
    polynomial on the normalised pixels (the same penalised least squares)."""
    pairs, chk = paper.calibration, paper.check
    eps, lam = 0.7, 1e-3
    m = fit_model(pairs, "affine+rbf", options={"choice": (eps, lam)}).model
    norm = m.state["correction"]["uv_norm"]
    ref = RBFInterpolator(C.normalised(pairs.uv, norm), pairs.xyz[:, :2], kernel="gaussian",
                          epsilon=eps, smoothing=lam, degree=1)
    field = np.abs(m(chk.uv)[:, :2] - m.base_model(chk.uv)[:, :2]).max()
    got = m(chk.uv)[:, :2]
    want = ref(C.normalised(chk.uv, norm))
    assert np.abs(got - want).max() < 1e-9 * max(field, 1.0)
    assert field > 1e-3                                             # a correction of the size that matters


def test_noiseless_exact_model_gets_no_correction():
    cell = CELLS["tilt"]().with_(camera=dataclasses.replace(CELLS["tilt"]().camera, k1=0.0))
    pairs, _ = cell.calibration_pairs(pixel_noise=0.0, robot_noise=0.0, seed=0)
    chk = cell.check_pairs(50, seed=5)
    m = fit_model(pairs, "homography+rbf").model
    assert m.state["correction"]["kernel"] == "none"
    assert np.abs(m(chk.uv) - chk.xyz).max() < 1e-6


def test_strong_lens_corrected_by_factor():
    """Wide-angle lens (k1 = -0.3, k2 = 0.1): a homography leaves a smooth field of about 3.7 mm
    rms; the correction, from the 25 pairs alone, brings the error at 400 fresh points down by
    16-20x (seeds 0-2); asserted: at least 10x."""
    cell = CELLS["wide-angle"]()
    for seed in range(3):
        pairs, _ = cell.calibration_pairs(seed=seed)
        chk = cell.check_pairs(400, seed=500 + seed)
        h = fit_model(pairs, "homography").model
        c = fit_model(pairs, "homography+rbf").model
        assert rms(h(chk.uv) - chk.xyz) > 10 * rms(c(chk.uv) - chk.xyz), seed


@pytest.mark.slow
def test_pure_noise_not_chosen_and_correction_collapses():
    """An exact homography (no lens) plus robot noise: nothing to correct.  The model choice never
    takes a corrected candidate (10 seeds); fitted by name, the correction's own leave-one-out
    gives exactly zero correction in most seeds (8 of 10 measured; asserted at least 7)."""
    base = CELLS["tilt"]()
    cell = base.with_(camera=dataclasses.replace(base.camera, k1=0.0), pixel_noise=0.0, robot_noise=0.02)
    zero = 0
    for seed in range(10):
        pairs, _ = cell.calibration_pairs(seed=seed)
        assert not choose_model(pairs).kind.endswith("+rbf"), seed
        zero += fit_model(pairs, "homography+rbf").model.state["correction"]["kernel"] == "none"
    assert zero >= 7


def test_nine_pairs_not_chosen():
    cell = CELLS["nine-points"]()
    for seed in range(6):
        sel = choose_model(cell.calibration_pairs(seed=seed)[0])
        assert not sel.kind.endswith("+rbf"), seed


def test_paper_automatic_choice_from_table1_alone(paper):
    """The automatic choice sees Table 1 only; on Table 2 it gives 0.0183 mm (homography+rbf; homography alone:
    0.0269).  Asserted: at or below the issue's 0.020 mm."""
    cal = eh.calibrate(paper.calibration)
    assert cal.model.kind.endswith("+rbf")
    assert rms(cal.map(paper.check.uv) - paper.check.xyz) <= 0.020
    row = cal.selection.chosen_row()
    assert row is not None and row.dof > row.n_params


def test_units_mm_and_m_give_the_same_map(paper):
    mm = paper.calibration
    m_pairs = pairs_from_arrays(mm.uv, mm.xyz / 1000.0, units="m")
    a = fit_model(mm, "homography+rbf").model
    b = fit_model(m_pairs, "homography+rbf").model
    ca, cb = a.state["correction"], b.state["correction"]
    assert (ca["epsilon"], ca["smoothing"]) == (cb["epsilon"], cb["smoothing"])
    uv = paper.check.uv
    ya, yb = a(uv)[:, :2], 1000.0 * b(uv)[:, :2]
    assert np.abs(ya - yb).max() <= 1e-6 * np.abs(ya).max()


def test_batched_forward_equals_per_vector(paper):
    m = fit_model(paper.calibration, "lens-k1+rbf").model
    rng = np.random.default_rng(3)
    P = m.params + 1e-4 * np.abs(m.params).max() * rng.standard_normal((2, 3, m.n_params))
    uv = paper.check.uv
    out = m.forward(P, uv, np.full(len(uv), m.state["z0"]))
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(out[i, j], m.forward(P[i, j], uv, np.full(len(uv), m.state["z0"])),
                                       rtol=1e-12, atol=1e-9)
    big = rng.uniform([300, 500], [1200, 1500], (3 * C.BLOCK + 5, 2))      # several blocks
    one = np.concatenate([m(big[i:i + 7]) for i in range(0, len(big), 7)])
    np.testing.assert_allclose(m(big), one, rtol=1e-13, atol=1e-9)


def test_calibration_file_round_trip(tmp_path, paper):
    cal = eh.calibrate(paper.calibration, model="homography+rbf")
    path = tmp_path / "c.json"
    cal.save(path)
    back = eh.Calibration.load(path)
    assert back.model.kind == "homography+rbf"
    grid = np.random.default_rng(0).uniform([300, 500], [1200, 1500], (1000, 2))
    np.testing.assert_array_equal(back.map(grid), cal.map(grid))
    d = json.loads(path.read_text())["model"]
    c = d["state"]["correction"]
    assert c["kernel"] == "gaussian" and len(c["centres"]) == len(c["weights"]) == 16
    assert d["state"]["base"]["uv_norm"] and len(d["params"]) == 8


def test_selection_rows_keep_dof(paper):
    sel = choose_model(paper.calibration)
    back = Selection.from_dict(json.loads(json.dumps(sel.to_dict())))
    assert [r.dof for r in back.rows if r.model.endswith("+rbf")] == \
        [pytest.approx(r.dof) for r in sel.rows if r.model.endswith("+rbf")]
    assert back.kind == sel.kind and "t = " in back.chosen_row().note


def _hostile(d: dict, change) -> dict:
    d = copy.deepcopy(d)
    change(d["model"]["state"])
    return d


HOSTILE = {
    "weights one short": (lambda s: s["correction"]["weights"].pop(), "'weights' must be 16 rows"),
    "NaN weight": (lambda s: s["correction"]["weights"][3].__setitem__(0, float("nan")), "'weights'"),
    "weight row of 3": (lambda s: s["correction"]["weights"][0].append(1.0), "'weights'"),
    "no centres": (lambda s: s["correction"].__setitem__("centres", []), "'centres'"),
    "inf centre": (lambda s: s["correction"]["centres"][0].__setitem__(1, float("inf")), "'centres'"),
    "negative smoothing": (lambda s: s["correction"].__setitem__("smoothing", -1.0), "'smoothing'"),
    "zero epsilon": (lambda s: s["correction"].__setitem__("epsilon", 0.0), "'epsilon'"),
    "unknown kernel": (lambda s: s["correction"].__setitem__("kernel", "cubic"), "'kernel'"),
    "bad norm": (lambda s: s["correction"].__setitem__("uv_norm", [1.0, 2.0]), "uv_norm"),
    "no correction": (lambda s: s.pop("correction"), "'model.state.correction'"),
    "no base": (lambda s: s.pop("base"), "'model.state.base'"),
    "bad base": (lambda s: s["base"].pop("uv_norm"), "uv_norm"),
    "none with weights": (lambda s: s["correction"].__setitem__("kernel", "none"), "must be empty"),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_files_refused(tmp_path, paper, name):
    cal = eh.calibrate(paper.calibration, model="homography+rbf")
    change, message = HOSTILE[name]
    d = _hostile(cal.to_dict(), change)
    with pytest.raises(CalibrationFileError, match=message.replace("(", r"\(")):
        model_from_dict(d["model"])
    path = tmp_path / "c.json"
    path.write_text(json.dumps(d))
    with pytest.raises(CalibrationFileError):
        eh.Calibration.load(path)


def test_wrong_parameter_count_refused(paper):
    d = fit_model(paper.calibration, "homography+rbf").model.to_dict()
    d["params"] = d["params"][:-1]
    with pytest.raises(CalibrationFileError, match="has 8 parameters"):
        model_from_dict(d)
