"""The paper's model, eq. (8)-(13): exact recovery, the coplanar reduction, batching."""

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import DegenerateError, MappingError
from eyetohand.models import MODELS

rng = np.random.default_rng(7)


def affine_pairs(n=16, z0=167.4166, seed=0):
    r = np.random.default_rng(seed)
    xy = r.uniform([0, 560], [65, 665], size=(n, 2))
    H = np.array([[-10.56, -7.50, 5463.1], [-7.47, 10.58, -5452.0]])  # robot -> pixel, like the paper's
    uv = xy @ H[:, :2].T + H[:, 2]
    return eh.pairs_from_arrays(uv, np.column_stack([xy, np.full(n, z0)])), H


def test_coplanar_recovers_known_linear_mapping_to_1e9():
    pairs, H = affine_pairs()
    m = MODELS["paper"].fit(pairs)
    # residuals on the calibration pairs and on new pixels, in mm
    assert np.abs(m.residuals(pairs)).max() < 1e-9
    check, _ = affine_pairs(n=50, seed=1)
    np.testing.assert_allclose(m(check.uv), check.xyz, atol=1e-9, rtol=0)
    B = m.B
    np.testing.assert_allclose(B[:2, [0, 1, 3]], H, rtol=1e-10)
    # gauge: row 3 of eq. (9) holds exactly on the plane, and eq. (13) returns z0
    np.testing.assert_allclose(np.column_stack([pairs.xyz, np.ones(len(pairs))]) @ B[2], 1.0, atol=1e-12)


def test_non_coplanar_solves_eq5_6_dlt():
    # a projective camera A (3x4), points at several heights: the DLT of eq. (5)-(6) recovers A up to scale
    A = np.array([[-10.0, -7.0, 0.8, 5400.0], [-7.0, 10.0, -0.5, -5300.0], [1e-5, 2e-5, -1e-3, 1.0]])
    X = np.column_stack([rng.uniform(0, 60, 30), rng.uniform(560, 660, 30), rng.uniform(100, 200, 30)])
    h = np.column_stack([X, np.ones(30)]) @ A.T
    uv = h[:, :2] / h[:, 2:]
    pairs = eh.pairs_from_arrays(uv, X)
    m = MODELS["paper"].fit(pairs)
    B = m.B
    np.testing.assert_allclose(B / B[2, 3], A / A[2, 3], rtol=1e-7, atol=1e-12)
    # b = a / Zc with Zc the mean depth: row 3 of eq. (9) holds on average
    assert abs(np.mean(np.column_stack([X, np.ones(30)]) @ B[2]) - 1.0) < 1e-12


def test_non_coplanar_needs_2n_over_11():
    X = np.column_stack([rng.uniform(0, 60, 5), rng.uniform(560, 660, 5), [100, 120, 140, 160, 180.0]])
    pairs = eh.pairs_from_arrays(rng.uniform(0, 1000, (5, 2)), X)
    with pytest.raises(DegenerateError, match=r"needs 2n > 11, at least 6 pairs; got 5"):
        MODELS["paper"].fit(pairs)


def test_too_few_and_collinear():
    pairs, _ = affine_pairs(n=2)
    with pytest.raises(DegenerateError, match="model 'paper' needs at least 3 pairs; got 2"):
        MODELS["paper"].fit(pairs)
    t = np.linspace(0, 1, 5)
    line = eh.pairs_from_arrays(np.column_stack([t * 100, t * 50]), np.column_stack([t, 2 * t + 1, np.zeros(5)]))
    with pytest.raises(DegenerateError, match="not all on one line"):
        MODELS["paper"].fit(line)


def test_batched_forward_matches_single():
    pairs, _ = affine_pairs()
    m = MODELS["paper"].fit(pairs)
    P = m.params + rng.normal(scale=1e-4, size=(7, 12)) * np.abs(m.params + 1e-3)
    batch = m.forward(P, pairs.uv, pairs.z)
    assert batch.shape == (7, 16, 3)
    for k in range(7):
        np.testing.assert_allclose(batch[k], m.forward(P[k], pairs.uv, pairs.z), rtol=1e-13, atol=1e-12)
    # eq. (13) against a generic solver
    B = P[3].reshape(3, 4)
    rhs = np.column_stack([pairs.uv - B[:2, 3], np.full(16, 1 - B[2, 3])])
    np.testing.assert_allclose(batch[3], np.linalg.solve(B[:, :3], rhs.T).T, rtol=1e-10)


def test_single_height_refuses_other_heights():
    pairs, _ = affine_pairs()
    m = MODELS["paper"].fit(pairs)
    np.testing.assert_allclose(m(pairs.uv[:2], z=167.4166), m(pairs.uv[:2]))
    with pytest.raises(MappingError, match=r"working height z = 167.417 only \(point 0 asks for z = 100\)"):
        m(pairs.uv[:2], z=100.0)


def test_paper_data_linear_solution():
    d = eh.datasets.paper()
    m = MODELS["paper"].fit(d.calibration)
    e = np.linalg.norm(m(d.check.uv) - d.check.xyz, axis=1)
    # what ordinary least squares gives on Table 1 -> Table 2 (the paper's Table 3 says ~0.2 mm; not reproducible)
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(0.03243, abs=5e-5)
    assert e.max() == pytest.approx(0.08236, abs=5e-5)
    assert m.state["condition_number"] < 10
