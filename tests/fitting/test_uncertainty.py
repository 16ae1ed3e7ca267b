"""Noise level, parameter covariance and predicted error against simulated truth."""

import dataclasses

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.models.base import Model, planar_state
from eyetohand.simulate import CELLS, Camera, Cell
from eyetohand.fitting.uncertainty import describe, error_map, fit_uncertainty, image_grid


class LocalAffine(Model):
    """Affine pixel -> robot x, y by linear least squares (independent of the registry)."""

    kind = "test-affine"
    param_names = ["a", "b", "c", "d", "e", "f"]

    @classmethod
    def _fit(cls, pairs):
        A = np.column_stack([pairs.uv, np.ones(len(pairs))])
        coef, *_ = np.linalg.lstsq(A, pairs.xyz[:, :2], rcond=None)
        return cls(coef.T.ravel(), planar_state(pairs))

    def forward(self, params, uv, z):
        C = params.reshape(params.shape[:-1] + (2, 3))
        xy = np.einsum("nj,...kj->...nk", np.column_stack([uv, np.ones(len(uv))]), C)
        return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), self.state["z0"])], axis=-1)


def affine_cell(**kw):
    # camera 60 m away with a 2e5 px lens: an affine map to far below the noise, 0.3 mm/px
    return Cell(Camera(fx=2e5, fy=2e5, distance=60000.0), grid=(5, 5), **kw)


def test_noise_sigma_unbiased_with_dof_correction():
    cell = affine_cell(pixel_noise=0.0, robot_noise=0.05)
    s2, raw = [], []
    for seed in range(400):
        pairs, _ = cell.calibration_pairs(seed=seed)
        u = fit_uncertainty(pairs, LocalAffine.fit(pairs))
        assert (u.m, u.p, u.dof) == (50, 6, 44)
        s2.append(u.sigma ** 2)
        raw.append(u.ssr / u.m)
    # E[sigma^2] = true variance; SE of the mean over 400 seeds is about 1.1 %: tolerance 4 %
    assert np.mean(s2) / 0.05 ** 2 == pytest.approx(1.0, abs=0.04)
    # without the correction the estimate is low by the factor (m - p) / m = 0.88
    assert np.mean(raw) / 0.05 ** 2 == pytest.approx(44 / 50, abs=0.04)


def test_noise_sigma_includes_pixel_noise():
    cell = affine_cell(pixel_noise=0.2, robot_noise=0.03)
    mmpx = np.linalg.norm(np.diff(cell.backproject([[600, 500], [601, 500]], 0.0), axis=0))
    expect = np.sqrt(0.03 ** 2 + (0.2 * mmpx) ** 2)
    s2 = [fit_uncertainty(p, LocalAffine.fit(p)).sigma ** 2
          for p, _ in (cell.calibration_pairs(seed=s) for s in range(300))]
    assert np.sqrt(np.mean(s2)) / expect == pytest.approx(1.0, abs=0.04)


def _replicates(cell, fit, n_rep=200):
    chk = cell.check_pairs(40, seed=123)
    err, pred = [], []
    for seed in range(n_rep):
        pairs, _ = cell.calibration_pairs(seed=seed)
        model = fit(pairs)
        err.append(np.linalg.norm(model(chk.uv, chk.z if model.multi_height else None) - chk.xyz, axis=1))
        pred.append(fit_uncertainty(pairs, model).predicted_error(chk.uv, chk.z if model.multi_height else None))
    return np.array(err), np.array(pred)


def test_predicted_error_matches_replicates_linear_model():
    err, pred = _replicates(affine_cell(pixel_noise=0.1, robot_noise=0.02), LocalAffine.fit)
    # per check point: rms over 200 replicates of the actual error vs the rms predicted 1-sigma
    ratio = np.sqrt(np.mean(err ** 2, 0)) / np.sqrt(np.mean(pred ** 2, 0))
    # stated factor: within 1.25x at every point, within 10 % on average
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("kind,cell_name", [("homography", "tilt"), ("lens", "wide-angle"),
                                            ("multiheight-lens", "two-heights")])
def test_predicted_error_matches_replicates_registered(kind, cell_name):
    if kind not in eh.MODELS:
        pytest.skip(f"model {kind!r} not registered")
    from eyetohand.fitting.pipeline import fit_model
    cell = CELLS[cell_name]()
    if kind == "homography":  # a homography is exact only without lens distortion
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=0.0))
    err, pred = _replicates(cell, lambda p: fit_model(p, kind, "lsq").model, n_rep=100)
    ratio = np.sqrt(np.mean(err ** 2, 0)) / np.sqrt(np.mean(pred ** 2, 0))
    # nonlinear models, first-order propagation: stated factor 1.5
    assert np.all((ratio > 0.67) & (ratio < 1.5)), ratio


def test_covariance_shape_symmetry_and_rank():
    pairs, _ = affine_cell(pixel_noise=0.1).calibration_pairs(seed=0)
    u = fit_uncertainty(pairs, LocalAffine.fit(pairs))
    assert u.cov.shape == (6, 6)
    np.testing.assert_allclose(u.cov, u.cov.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(u.cov) > 0)
    # equals sigma^2 (A^T A)^-1 kron I for the linear model, computed by hand
    A = np.column_stack([pairs.uv, np.ones(len(pairs))])
    ref = u.sigma ** 2 * np.kron(np.eye(2), np.linalg.inv(A.T @ A))
    np.testing.assert_allclose(u.cov, ref, rtol=1e-5, atol=1e-9 * np.abs(ref).max())
    if "paper" in eh.MODELS:  # 12 parameters of which 6 are identifiable at one height
        up = fit_uncertainty(pairs, eh.MODELS["paper"].fit(pairs))
        assert up.cov.shape == (12, 12) and up.p == 6 and up.dof == 44
        assert up.sigma == pytest.approx(u.sigma, rel=1e-4)
        np.testing.assert_allclose(up.predicted_error(pairs.uv), u.predicted_error(pairs.uv), rtol=1e-3)


def test_error_map_grid_and_growth_outside():
    pairs, _ = affine_cell(pixel_noise=0.1).calibration_pairs(seed=0)
    u = fit_uncertainty(pairs, LocalAffine.fit(pairs))
    U, V, E = error_map(u, pairs, shape=(30, 40))
    assert U.shape == V.shape == E.shape == (30, 40)
    assert U.min() >= 0 and np.all(np.isfinite(E))
    # the error is smallest near the centroid of the pixels and grows towards the border
    c = pairs.uv.mean(0)
    near = E.ravel()[np.argmin(np.hypot(U.ravel() - c[0], V.ravel() - c[1]))]
    assert near < E[0, 0] and near < E[-1, -1]
    U2, V2 = image_grid(pairs, shape=(5, 6), size=(1280, 1024))
    assert U2[0, 0] == 0 and U2[0, -1] == 1279 and V2[-1, 0] == 1023


def test_describe_is_jsonable_and_consistent():
    import json
    pairs, _ = affine_cell(pixel_noise=0.1).calibration_pairs(seed=0)
    m = LocalAffine.fit(pairs)
    d = describe(m, pairs)
    json.dumps(d, allow_nan=False)
    assert d["dof"] == 44 and d["noise_sigma"] == pytest.approx(fit_uncertainty(pairs, m).sigma)
    assert d["cv"]["scheme"] == "leave-one-out" and d["cv"]["rms"] > 0
    # no degrees of freedom: sigma is reported as unknown, not as 0 or NaN
    d3 = describe(LocalAffine.fit(pairs.subset([0, 4, 20])), pairs.subset([0, 4, 20]), cv=False)
    assert d3["noise_sigma"] is None and d3["dof"] == 0
