"""The fit path's public entries speak one API (issue 19, point 8) and check their arguments once
(point 5): the pairs come first, and ``model`` is a kind name or a Model instance (which stands for
its kind) in calibrate, fit_model, find_outliers and choose_model's candidates; each bad argument
gets its own message, naming the argument, before any work.
"""

from __future__ import annotations

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.fitting.choice import choose_model
from eyetohand.fitting.outliers import find_outliers
from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import MODELS
from eyetohand.simulate import CELLS


@pytest.fixture(scope="module")
def pairs():
    return CELLS["tilt"]().calibration_pairs(seed=0, n_outliers=2)[0]


def test_a_model_instance_stands_for_its_kind(pairs):
    """The same fit, outlier report, calibration and candidate rows from a model as from its kind's name."""
    other = fit_model(pairs.subset(np.arange(12)), "homography").model       # fitted elsewhere: only its kind counts
    a, b = fit_model(pairs, "homography"), fit_model(pairs, other)
    np.testing.assert_array_equal(a.model.params, b.model.params)
    assert find_outliers(pairs, other, seed=3).rejected_ids == find_outliers(pairs, "homography", seed=3).rejected_ids
    by_name = eh.calibrate(pairs, model="homography")
    by_model = eh.calibrate(pairs, model=other)
    assert by_model.model.kind == "homography"
    assert by_model.rejected_ids == by_name.rejected_ids and len(by_name.rejected_ids) == 2
    np.testing.assert_array_equal(by_model.map(pairs.uv), by_name.map(pairs.uv))
    kinds = ["affine", "homography"]
    rows = [(r.model, r.cv_rms) for r in choose_model(pairs, candidates=kinds).rows]
    affine = fit_model(pairs, "affine").model
    assert [(r.model, r.cv_rms) for r in choose_model(pairs, candidates=[affine, other]).rows] == rows


@pytest.mark.parametrize("call", ["calibrate", "fit_model", "find_outliers", "choose_model"])
def test_pairs_come_first_and_are_checked(pairs, call):
    f = {"calibrate": eh.calibrate, "fit_model": fit_model, "find_outliers": find_outliers,
         "choose_model": choose_model}[call]
    args = () if call == "choose_model" else ("affine",)
    with pytest.raises(eh.InputError, match=r"^`pairs` must be PointPairs \(use eyetohand.load_pairs"):
        f(pairs.uv, *args)
    with pytest.raises(eh.InputError, match=r"`seed` must be a non-negative integer or None; got -1"):
        f(pairs, *args, seed=-1)


@pytest.mark.parametrize("bad", [MODELS["affine"], 3, "affine2"])
def test_a_model_that_is_neither_kind_nor_model_is_refused(pairs, bad):
    """A class (not an instance), a number or an unknown name: an InputError naming the kinds."""
    for f in (lambda: eh.calibrate(pairs, model=bad), lambda: fit_model(pairs, bad),
              lambda: find_outliers(pairs, bad), lambda: choose_model(pairs, candidates=[bad])):
        with pytest.raises(eh.InputError, match="homography") as e:
            f()
        assert "affine" in str(e.value)


def test_outlier_mode_and_optimizer_checked_once_with_their_own_words(pairs):
    with pytest.raises(eh.InputError, match=r"outlier mode must be one of none, auto, ransac; got 'always'"):
        eh.calibrate(pairs, outliers="always")
    with pytest.raises(eh.InputError, match=r"outlier mode must be one of auto, ransac; got 'none'"):
        find_outliers(pairs, "affine", mode="none")
    with pytest.raises(eh.InputError, match="pso"):
        eh.calibrate(pairs, model="affine", optimizer="gradient")
    with pytest.raises(eh.InputError, match="n_particles"):
        fit_model(pairs, "affine", "pso", settings={"n_particles": 1})
