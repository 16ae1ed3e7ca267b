"""The ``lsq`` optimizer: reaches the least-squares optimum, robust losses, settings."""

from __future__ import annotations

import numpy as np
import pytest

from eyetohand import calibrate
from eyetohand.core.errors import InputError
from eyetohand.models import MODELS
from eyetohand.optimize import OPTIMIZERS, get_optimizer
from eyetohand.optimize.lsq import refine
from eyetohand.data.pairs import pairs_from_arrays
from eyetohand.simulate import CELLS


def _noisy(kind="outliers", seed=0, **kw):
    cell = CELLS[kind]()
    return cell, *cell.calibration_pairs(seed=seed, **kw)


def test_registered_with_summary():
    assert "lsq" in OPTIMIZERS and "least-squares" in OPTIMIZERS["lsq"].summary


def test_affine_matches_direct_linear_least_squares():
    _, pairs, _ = _noisy(n_outliers=0)
    m = MODELS["affine"].fit(pairs)
    # direct linear least squares in robot units on raw pixels
    D = np.column_stack([pairs.uv, np.ones(len(pairs))])
    coef, *_ = np.linalg.lstsq(D, pairs.xyz[:, :2], rcond=None)
    start = m.with_params(m.params * (1 + 0.05 * np.random.default_rng(0).standard_normal(6)))
    res = get_optimizer("lsq")(start, pairs, seed=0)
    fitted = m.with_params(res.params)
    np.testing.assert_allclose(fitted(pairs.uv)[:, :2], D @ coef, atol=1e-9)
    assert res.fitness <= res.fitness_start
    assert res.nfev > 0 and "status" in res.message


@pytest.mark.parametrize("kind", ["homography", "lens", "poly3", "paper"])
def test_gradient_vanishes_at_the_result(kind):
    """J^T r = 0 at a least-squares minimum: relative to |J| |r| it is tiny."""
    _, pairs, _ = _noisy(n_outliers=0, seed=2)
    m = MODELS[kind].fit(pairs)
    res = refine(m, pairs)
    fitted = m.with_params(res.params)
    from eyetohand.optimize.lsq import Problem
    prob = Problem(fitted, pairs, None, 1)
    r = prob.fun(res.params)
    J = prob.jac(res.params)
    g = J.T @ r
    assert np.linalg.norm(g) <= 1e-6 * np.linalg.norm(J) * np.linalg.norm(r)
    assert res.fitness <= res.fitness_start + 1e-12
    # the fitness is eq. (16): the stacked 2-norm
    assert res.fitness == pytest.approx(np.linalg.norm(fitted.residuals(pairs)), rel=1e-12)


def test_homography_refinement_improves_on_dlt():
    _, pairs, _ = _noisy("tilt", n_outliers=0, seed=1)
    m = MODELS["homography"].fit(pairs)
    res = refine(m, pairs)
    assert res.fitness < res.fitness_start


def test_never_worse_than_start_at_the_optimum():
    _, pairs, _ = _noisy(n_outliers=0)
    m = MODELS["poly2"].fit(pairs)                          # already the least-squares optimum
    res = refine(m, pairs)
    assert res.fitness <= res.fitness_start * (1 + 1e-12)


def test_robust_loss_resists_gross_errors():
    """Robot-space gross errors on 3 of 25 pairs: soft_l1 lands far closer to the truth."""
    import dataclasses
    cell = CELLS["tilt"]()
    cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=0.0))     # a homography exactly
    pairs, _ = cell.calibration_pairs(seed=4, n_outliers=0)
    xyz = pairs.xyz.copy()
    xyz[[2, 11, 19], 0] += [5.0, -7.0, 6.0]
    bad = pairs_from_arrays(pairs.uv, xyz)
    chk = cell.check_pairs(200, seed=3)
    m = MODELS["homography"].fit(bad)
    errs = {}
    for loss in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
        res = refine(m, bad, {"loss": loss})
        errs[loss] = np.sqrt(np.mean(np.sum((m.with_params(res.params)(chk.uv) - chk.xyz) ** 2, axis=1)))
        assert res.settings["loss"] == loss
    for loss in ("soft_l1", "huber", "cauchy", "arctan"):
        assert errs[loss] < 0.3 * errs["linear"], errs
    res = refine(m, bad, {"loss": "cauchy", "f_scale": 0.05})
    assert res.settings["f_scale"] == 0.05


@pytest.mark.parametrize("settings, key", [
    ({"loss": "l1"}, "loss"),
    ({"f_scale": -1.0}, "f_scale"),
    ({"f_scale": "big"}, "f_scale"),
    ({"max_nfev": 0}, "max_nfev"),
    ({"max_nfev": 2.5}, "max_nfev"),
    ({"ftol": 0}, "ftol"),
    ({"x_scale": "auto"}, "x_scale"),
    ({"step": 1}, "step"),
    ({"preset": "paper"}, "preset"),
])
def test_bad_settings_name_the_key(settings, key):
    _, pairs, _ = _noisy(n_outliers=0)
    m = MODELS["affine"].fit(pairs)
    with pytest.raises(InputError, match=key):
        get_optimizer("lsq")(m, pairs, settings=settings)


def test_x_scale_jac_and_max_nfev():
    _, pairs, _ = _noisy(n_outliers=0)
    m = MODELS["lens"].fit(pairs)
    a = refine(m, pairs, {"x_scale": "jac"})
    b = refine(m, pairs)
    assert a.fitness == pytest.approx(b.fitness, rel=1e-6)
    short = refine(m, pairs, {"max_nfev": 2})
    assert short.fitness <= short.fitness_start


def test_progress_and_history():
    _, pairs, _ = _noisy(n_outliers=0)
    m = MODELS["lens"].fit(pairs)
    calls = []
    res = refine(m, pairs, progress=lambda k, n, f: calls.append((k, n, f)))
    assert calls and all(b <= a for a, b in zip(res.history, res.history[1:]))
    assert res.history[-1] == pytest.approx(res.fitness)


def test_calibrate_with_lsq_is_deterministic():
    _, pairs, _ = _noisy(n_outliers=0)
    a = calibrate(pairs, model="homography", optimizer="lsq", outliers="none")
    b = calibrate(pairs, model="homography", optimizer="lsq", outliers="none")
    assert np.array_equal(a.model.params, b.model.params)
    assert a.optimizer.fitness <= a.optimizer.fitness_start
