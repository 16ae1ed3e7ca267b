"""Every registered model against ground truth: exact recovery, noise, mirroring,
several heights, degenerate input, files and batched evaluation.

Tolerances: exact recovery within 1e-6 robot units (mm) on calibration and on
fresh check points; noise estimates within 12 % of the injected variance
(mean over 40 seeds; the standard error of that mean is about 3.5 %).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from eyetohand.core.errors import DegenerateError, MappingError
from eyetohand.fitting.pipeline import fit_model
from eyetohand.models import MODELS, model_from_dict
from eyetohand.optimize.lsq import refine
from eyetohand.data.pairs import pairs_from_arrays
from eyetohand.simulate import CELLS

KINDS = list(MODELS)
MULTI = [k for k in KINDS if MODELS[k].multi_height]
PLANAR = [k for k in KINDS if not MODELS[k].multi_height]
EXACT_TOL = 1e-6   # robot units


def _grid(n_side: int, lo=(100.0, 80.0), hi=(1180.0, 940.0)) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(lo[0], hi[0], n_side), np.linspace(lo[1], hi[1], n_side))
    return np.column_stack([u.ravel(), v.ravel()])


def _camera_cell(distortion: bool | str, heights=(0.0,), mirrored=True):
    """The tilt preset without distortion, with k1, k2, p1, p2 (True), with k1 alone ("k1") or with
    k1, k2, k3, p1, p2 and the principal point off the image centre ("k3")."""
    cell = CELLS["tilt"]().with_(mirrored=mirrored, heights=heights, check_z=float(np.mean(heights)))
    if not distortion:
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=0.0, k2=0.0, p1=0.0, p2=0.0))
    elif distortion == "k1":
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=-0.12, k2=0.0, p1=0.0, p2=0.0))
    elif distortion == "k3":
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=-0.12, k2=0.03, k3=-0.005, p1=4e-4,
                                                     p2=-3e-4, cx=cell.camera.cx + 9, cy=cell.camera.cy - 7))
    else:
        cell = cell.with_(camera=dataclasses.replace(cell.camera, k1=-0.12, k2=0.03, p1=4e-4, p2=-3e-4))
    return cell


#: kinds whose exact ground truth is a camera with k1, k2, k3, p1, p2 and an off-centre principal
#: point, and those whose is a camera with k1 alone
FULL_LENS = ("lens-free", "pinhole", "pinhole-aspect", "multiheight-pinhole")
K1_LENS = ("pinhole-k1", "multiheight-pinhole-k1")


def _distortion(kind: str) -> bool | str:
    """The lens of ``kind``'s ground-truth cell (see :func:`_camera_cell`)."""
    return "k3" if kind in FULL_LENS else "k1" if kind in K1_LENS else kind in ("lens", "multiheight-lens")


def ground_truth(kind: str, seed: int = 0):
    """(pairs, check uv, check xyz, fit options) from a mapping ``kind`` represents exactly (noiseless)."""
    rng = np.random.default_rng(seed)
    if kind in ("affine", "paper", "similarity", "poly2", "poly3"):
        uv = _grid(5) + rng.uniform(-20, 20, (25, 2))
        chk = rng.uniform([150, 120], [1130, 900], (50, 2))
        s = rng.uniform(-1, 1, 6)

        def f(p):
            u, v = (p[:, 0] - 640) / 500, (p[:, 1] - 512) / 500
            if kind == "similarity":
                a, b = 60 * np.cos(s[0]), 60 * np.sin(s[0])
                return np.column_stack([300 + a * u + b * v, -200 + b * u - a * v])   # mirrored
            x = 300 + 60 * u + 8 * s[1] * v
            y = -200 + 5 * s[2] * u - 55 * v
            if kind in ("poly2", "poly3"):
                x = x + 2.0 * s[3] * u * v + 1.5 * v * v
                y = y - 1.0 * u * u + 0.7 * s[4] * u * v
            if kind == "poly3":
                x = x + 0.8 * u ** 3 - 0.5 * s[5] * u * v * v
                y = y + 0.6 * v ** 3 + 0.4 * u * u * v
            return np.column_stack([x, y])
        z0 = 167.4166
        xyz = np.column_stack([f(uv), np.full(len(uv), z0)])
        return pairs_from_arrays(uv, xyz), chk, np.column_stack([f(chk), np.full(len(chk), z0)]), {}
    multi = kind.startswith("multiheight")
    lens = kind in ("lens", "multiheight-lens")
    cell = _camera_cell(_distortion(kind), heights=(0.0, 60.0) if multi else (0.0,))
    # random pixels: a noiseless grid repeated at two heights gives the same pixel twice, which
    # pairs.py refuses (it does not look at z)
    pairs, _ = cell.calibration_pairs(n=25, pixel_noise=0.0, robot_noise=0.0, seed=seed) if multi else \
        cell.calibration_pairs(grid=(5, 5), pixel_noise=0.0, robot_noise=0.0, seed=seed)
    chk = cell.check_pairs(50, z=30.0 if multi else 0.0, seed=seed + 100)
    opts = {"centre": (cell.camera.cx, cell.camera.cy)} if lens else {}
    return pairs, chk.uv, chk.xyz, opts


@pytest.mark.parametrize("kind", KINDS)
def test_exact_recovery_from_noiseless_pairs(kind):
    pairs, cuv, cxyz, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "lsq", options=opts).model
    assert np.abs(m.residuals(pairs)).max() < EXACT_TOL
    z = cxyz[:, 2] if m.multi_height else None
    assert np.abs(m(cuv, z) - cxyz).max() < EXACT_TOL


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_noise_level_matches_injected_noise(kind):
    """sum of squared residuals / (2N - D) estimates the injected variance (robot-space noise)."""
    base, _, _, opts = ground_truth(kind)
    sigma = 0.02
    ratios = []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        xyz = base.xyz.copy()
        xyz[:, :2] += rng.normal(0, sigma, (len(base), 2))
        pairs = pairs_from_arrays(base.uv, xyz)
        m = fit_model(pairs, kind, "none", options=opts).model
        m = m.with_params(refine(m, pairs).params)
        r = m.residuals(pairs)[:, :2]
        J = m.jacobian(pairs)[:, :2, :]
        d_eff = np.linalg.matrix_rank(J.reshape(-1, J.shape[-1]), tol=1e-8 * np.abs(J).max())
        ratios.append(np.sum(r * r) / (2 * len(pairs) - d_eff) / sigma ** 2)
    assert abs(np.mean(ratios) - 1.0) < 0.12, np.mean(ratios)


def test_similarity_mirrored_and_not():
    for mirrored in (True, False):
        cell = CELLS["tilt"]().with_(mirrored=mirrored)
        cell = cell.with_(camera=dataclasses.replace(cell.camera, tilt=0.0, k1=0.0))  # straight down: a similarity
        pairs, _ = cell.calibration_pairs(pixel_noise=0.0, robot_noise=0.0, seed=3)
        m = MODELS["similarity"].fit(pairs)
        assert m.state["reflect"] is mirrored
        assert np.abs(m.residuals(pairs)).max() < EXACT_TOL
        with pytest.raises(DegenerateError, match="are mirrored" if mirrored else "not mirrored"):
            MODELS["similarity"].fit(pairs, reflect=not mirrored)
        # the affine and homography fits handle either handedness without a flag
        assert np.abs(MODELS["homography"].fit(pairs).residuals(pairs)).max() < EXACT_TOL


def test_similarity_on_mirrored_preset_cell():
    cell = CELLS["mirrored"]()
    assert cell.handedness == -1
    pairs, _ = cell.calibration_pairs(seed=0)
    m = MODELS["similarity"].fit(pairs)
    assert m.state["reflect"] is True
    with pytest.raises(DegenerateError, match="mirrored"):
        MODELS["similarity"].fit(pairs, reflect=False)


@pytest.mark.parametrize("kind", MULTI)
def test_multiheight_maps_intermediate_height(kind):
    pairs, cuv, cxyz, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "none", options=opts).model
    assert m.state["z_range"] == [0.0, 60.0]
    for z in (0.0, 17.5, 30.0, 60.0):
        cell = _camera_cell(_distortion(kind), heights=(0.0, 60.0))
        truth = cell.backproject(cuv, z)
        assert np.abs(m(cuv, z) - truth).max() < EXACT_TOL
    with pytest.raises(MappingError, match="outside the calibrated heights"):
        m(cuv, 90.0)
    with pytest.raises(MappingError, match="give the height"):
        m(cuv)


def test_multiheight_on_two_height_preset_with_noise():
    cell = CELLS["two-heights"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    chk = cell.check_pairs(200, seed=5)                     # at z = 40, between the two planes
    m = fit_model(pairs, "multiheight-lens", "none").model
    err = np.linalg.norm(m(chk.uv, chk.z) - chk.xyz, axis=1)
    # 0.1 px noise at about 0.3 mm/px: each pair is known to about 0.03 mm
    assert np.sqrt(np.mean(err ** 2)) < 0.05


@pytest.mark.parametrize("kind", PLANAR)
def test_single_height_models_refuse_other_heights(kind):
    pairs, cuv, _, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "none", options=opts).model
    with pytest.raises(MappingError, match="working height"):
        m(cuv, pairs.z[0] + 10.0)
    assert np.allclose(m(cuv)[:, 2], pairs.z[0])


@pytest.mark.parametrize("kind", KINDS)
def test_too_few_pairs(kind):
    pairs, _, _, opts = ground_truth(kind)
    k = MODELS[kind].min_pairs() - 1
    # keep both heights for the multi-height models
    idx = np.r_[0:k // 2, len(pairs) - (k - k // 2):len(pairs)] if MODELS[kind].multi_height else np.arange(k)
    with pytest.raises(DegenerateError, match=f"needs at least {k + 1} pairs"):
        MODELS[kind].fit(pairs.subset(idx), **opts)


@pytest.mark.parametrize("kind", KINDS)
def test_collinear_pixels(kind):
    n = 12
    t = np.linspace(0, 1, n)
    uv = np.column_stack([100 + 900 * t, 50 + 600 * t])
    xyz = np.column_stack([10 * t, 3 * t ** 2 + t, np.where(np.arange(n) % 2, 0.0, 40.0)
                           if MODELS[kind].multi_height else np.zeros(n)])
    with pytest.raises(DegenerateError, match="collinear"):
        MODELS[kind].fit(pairs_from_arrays(uv, xyz))


@pytest.mark.parametrize("kind", MULTI)
def test_multiheight_refuses_single_height(kind):
    pairs, _, _, _ = ground_truth("homography")
    with pytest.raises(DegenerateError, match=r"needs pairs at two or more heights; all pairs are at z = 0"):
        MODELS[kind].fit(pairs)


@pytest.mark.parametrize("kind", [k for k in PLANAR if k != "paper"])
def test_single_height_models_refuse_two_heights(kind):
    pairs, _, _, _ = ground_truth("multiheight")
    with pytest.raises(DegenerateError, match="maps one working height, but the pairs are at 2 heights"):
        MODELS[kind].fit(pairs)


def test_multiheight_needs_two_pairs_at_second_height():
    pairs, _, _, _ = ground_truth("multiheight")
    at0 = np.flatnonzero(pairs.z == 0.0)
    idx = np.r_[at0, np.flatnonzero(pairs.z == 60.0)[:1]]
    with pytest.raises(DegenerateError, match=r"more than one solution \(pairs per height: z = 0: 25, z = 60: 1\)"):
        MODELS["multiheight"].fit(pairs.subset(idx))


def test_homography_three_of_four_collinear():
    uv = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0], [50.0, 80.0]])
    xyz = np.array([[0.0, 0.0, 0], [10.0, 0.0, 0], [20.0, 0.0, 0], [5.0, 8.0, 0]])
    with pytest.raises(DegenerateError, match="no 3 of them on one line"):
        MODELS["homography"].fit(pairs_from_arrays(uv, xyz))


def test_poly3_on_three_columns():
    u, v = np.meshgrid([100.0, 500.0, 900.0], [100.0, 300.0, 500.0, 700.0])
    uv = np.column_stack([u.ravel(), v.ravel()])
    xyz = np.column_stack([uv / 10, np.zeros(len(uv))])
    with pytest.raises(DegenerateError, match=r"linearly dependent on them \(rank 9 of 10\)"):
        MODELS["poly3"].fit(pairs_from_arrays(uv, xyz))
    MODELS["poly2"].fit(pairs_from_arrays(uv, xyz))          # degree 2 is determined by the same grid


def test_lens_says_why_it_needs_eight():
    pairs, _, _, _ = ground_truth("lens")
    with pytest.raises(DegenerateError, match="needs at least 8 pairs .*homography and four distortion"):
        MODELS["lens"].fit(pairs.subset(np.arange(7)))


@pytest.mark.parametrize("kind", KINDS)
def test_to_dict_from_dict_identical_mapping(kind):
    pairs, cuv, cxyz, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "none", options=opts).model
    back = model_from_dict(json.loads(json.dumps(m.to_dict())))
    assert type(back) is type(m)
    z = cxyz[:, 2] if m.multi_height else None
    assert np.array_equal(back(cuv, z), m(cuv, z))
    assert back.names == m.names and len(m.names) == m.n_params


@pytest.mark.parametrize("kind", KINDS)
def test_batched_forward_equals_per_vector(kind):
    pairs, cuv, cxyz, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "none", options=opts).model
    rng = np.random.default_rng(7)
    P = m.params + 1e-3 * np.abs(m.params).max() * rng.standard_normal((6, m.n_params))
    P = P.reshape(2, 3, -1)                                   # two batch dimensions
    out = m.forward(P, cuv, cxyz[:, 2])
    assert out.shape == (2, 3, len(cuv), 3)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(out[i, j], m.forward(P[i, j], cuv, cxyz[:, 2]), rtol=1e-12, atol=1e-9)
    # the chunked single-vector path on many points equals the batched path
    big = rng.uniform([100, 80], [1180, 940], (40000, 2))
    zb = np.full(len(big), cxyz[0, 2])
    np.testing.assert_allclose(m.forward(m.params, big, zb), m.forward(m.params[None], big, zb)[0],
                               rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_param_names_and_condition_number(kind):
    pairs, _, _, opts = ground_truth(kind)
    m = fit_model(pairs, kind, "none", options=opts).model
    assert len(m.names) == m.n_params
    cond = m.state["condition_number"]
    assert np.isfinite(cond) and 1.0 <= cond < 1e6          # normalisation keeps the solves well conditioned


def test_lens_default_centre_close_to_oracle():
    """With the default distortion centre (bounding-box centre) on a real preset, the lens
    model maps check points nearly as well as the exact back-projection allows."""
    cell = CELLS["wide-angle"]()
    pairs, _ = cell.calibration_pairs(seed=0)
    chk = cell.check_pairs(200, seed=9)
    m = fit_model(pairs, "lens", "none").model
    err = np.linalg.norm(m(chk.uv) - chk.xyz, axis=1)
    hom = np.linalg.norm(MODELS["homography"].fit(pairs)(chk.uv) - chk.xyz, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.1 * np.sqrt(np.mean(hom ** 2))
    assert np.sqrt(np.mean(err ** 2)) < 0.05                  # mm; noise 0.1 px at about 0.35 mm/px


@pytest.mark.parametrize("coefs", [(-0.075, 0.0064, 5e-4, -4e-4), (-0.3, 0.1, 2e-3, -1e-3), (0.05, 0.0, 0.0, 0.0),
                                   (0.2, 0.05, 3e-3, 3e-3)])
def test_undistort_inverts_distort(coefs):
    """Newton inversion of Brown-Conrady: the distortion equations hold to 1e-12 (normalised units),
    and the result equals OpenCV's undistortPoints iterated to convergence."""
    import cv2
    from eyetohand.models.distortion import distort, undistort
    rng = np.random.default_rng(0)
    xd, yd = rng.uniform(-0.8, 0.8, 20000), rng.uniform(-0.7, 0.7, 20000)
    k1, k2, p1, p2 = coefs
    x, y = undistort(xd, yd, k1, k2, 0.0, p1, p2)
    fx, fy = distort(x, y, k1, k2, 0.0, p1, p2)
    assert max(np.abs(fx - xd).max(), np.abs(fy - yd).max()) < 1e-12
    cv = cv2.undistortPoints(np.column_stack([xd, yd]).reshape(-1, 1, 2), np.eye(3), np.array(coefs), None, None,
                             None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-16)).reshape(-1, 2)
    assert np.abs(cv - np.column_stack([x, y])).max() < 1e-9


def test_bad_model_options():
    from eyetohand.core.errors import InputError
    pairs, _, _, _ = ground_truth("lens")
    with pytest.raises(InputError, match="`scale` must be a positive"):
        MODELS["lens"].fit(pairs, scale=-3.0)
    with pytest.raises(InputError, match="`centre` must be two numbers"):
        MODELS["lens"].fit(pairs, centre=(1.0, 2.0, 3.0))
    pairs, _, _, _ = ground_truth("similarity")
    with pytest.raises(InputError, match="`reflect` must be None"):
        MODELS["similarity"].fit(pairs, reflect="yes")
    with pytest.raises(TypeError, match="takes no options"):
        MODELS["affine"].fit(pairs, degree=2)
