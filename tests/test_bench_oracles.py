"""The accuracy benchmark's oracles are exact on noiseless pairs: they are the yardstick of the
accuracy claims in docs/accuracy.md, so they are checked against the simulator's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_accuracy import FormOracle, Oracle, PoseOracle
from eyetohand.simulate import CELLS


@pytest.mark.parametrize("name", ["tilt", "wide-angle", "strong-wide-angle", "mirrored", "metres", "two-heights"])
@pytest.mark.parametrize("oracle", [Oracle, PoseOracle, FormOracle])
def test_oracles_are_exact_without_noise(name, oracle):
    cell = CELLS[name]()
    pairs, _ = cell.calibration_pairs(seed=0, pixel_noise=0.0, robot_noise=0.0, n_outliers=0)
    chk = cell.check_pairs(200, seed=1)
    err = np.linalg.norm(oracle(cell, pairs).map(chk.uv, chk.z)[:, :2] - chk.xyz[:, :2], axis=1)
    span = np.ptp(pairs.xyz[:, :2], axis=0).max()
    # 1e-7 of the span: the form oracle's calibrateCamera stops at its own tolerance
    assert err.max() < 1e-7 * span, (name, oracle.__name__, err.max())


def test_form_oracle_fits_only_the_cells_terms():
    """On the wide-angle cell (k1, k2, p1, p2; no k3) the form oracle holds k3 at zero and recovers
    the others from noiseless pairs."""
    cell = CELLS["wide-angle"]()
    pairs, _ = cell.calibration_pairs(seed=0, pixel_noise=0.0, robot_noise=0.0)
    fo = FormOracle(cell, pairs)
    k1, k2, p1, p2, k3 = np.ravel(fo.dist)[:5]
    cam = cell.camera
    assert k3 == 0.0
    assert [k1, k2, p1, p2] == pytest.approx([cam.k1, cam.k2, cam.p1, cam.p2], rel=1e-4, abs=1e-7)
    assert fo.K[0, 0] == pytest.approx(cam.fx, rel=1e-6)
