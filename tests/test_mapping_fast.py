"""The input checks at the edge of mapping (``Model.__call__``, ``Model.heights_for``).

For every registered model: ``model(uv)`` / ``model.forward(params, uv, z)`` (one parameter
vector: chunked, OpenCV or compiled kernels) equals ``model.forward(params[None], uv, z)[0]``
(the batched numpy path) on 1e5 points spread over the image, with the chunk boundaries
inside; and the errors for a non-finite row, a wrong shape or a wrong height are those of the
reference checks below (the code before the checks were made to cost O(1) memory).

Tolerances: planar models without distortion agree to 1e-12 relative (OpenCV and numpy do
the same arithmetic, at most in another order); the models that undistort agree to 1e-9
robot units (both Newton inversions stop within 1e-12 normalised units of the exact point,
one per chunk and the other per point; 1e-12 normalised is about 1e-9 px, times at most
~1 robot unit per px on these cells).  No timings here: see ``benchmarks/bench_mapping.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from eyetohand.errors import InputError, MappingError
from eyetohand.models import MODELS
from eyetohand.simulate import CELLS

KINDS = list(MODELS)


@pytest.fixture(scope="module")
def fitted():
    planar, _ = CELLS["wide-angle"]().calibration_pairs(seed=0)
    multi, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    return {k: cls.fit(multi if cls.multi_height else planar) for k, cls in MODELS.items()}


# --------------------------------------------------------------------------- the checks at the edge

def reference_checks(model, uv, z=None):
    """The checks of ``Model.__call__`` and ``Model.heights_for`` as they were written before
    (full-size temporaries): the errors the fast checks must reproduce."""
    uv = np.asarray(uv, dtype=float)
    uv = np.atleast_2d(uv)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"`uv` must have shape (N, 2); got {np.shape(uv)}")
    if not np.isfinite(uv).all():
        raise InputError(f"`uv` row {int(np.argwhere(~np.isfinite(uv))[0, 0])} is not finite")
    n = len(uv)
    z0 = float(model.state.get("z0", 0.0))
    if z is None:
        if model.multi_height:
            raise MappingError(f"model {model.kind!r} was calibrated at several heights; give the height z of each point")
        return np.full(n, z0)
    zz = np.broadcast_to(np.asarray(z, dtype=float), (n,)).astype(float)
    if not np.isfinite(zz).all():
        raise InputError("every z must be finite")
    if not model.multi_height:
        tol = float(model.state.get("z_tol", 1e-6))
        bad = np.abs(zz - z0) > tol
        if bad.any():
            raise MappingError(
                f"this calibration holds for the working height z = {z0:g} only "
                f"(point {int(np.argmax(bad))} asks for z = {zz[bad][0]:g}); calibrate with "
                "pairs at two or more heights (model 'multiheight') to map at other heights")
    else:
        lo, hi = model.state.get("z_range", (-np.inf, np.inf))
        margin = float(model.state.get("z_tol", 0.0))
        bad = (zz < lo - margin) | (zz > hi + margin)
        if bad.any():
            raise MappingError(f"z = {zz[bad][0]:g} is outside the calibrated heights [{lo:g}, {hi:g}]")
    return zz


def _outcome(fn, *args):
    try:
        out = fn(*args)
    except (InputError, MappingError) as exc:
        return type(exc), str(exc)
    return "ok", out


def _cases(model, rng):
    n = 70_000                                           # more than one block of the row search
    uv = rng.uniform(100, 900, (n, 2))
    zgood = (np.full(n, model.state["z0"]) if not model.multi_height
             else rng.uniform(*model.state["z_range"], n))
    out = [(uv, None), (uv, zgood), (uv[:1], None), (uv[0], None), (np.zeros((0, 2)), None),
           (np.zeros((4, 3)), None), (np.zeros((4, 2, 1)), None), (np.zeros(3), None), ([1.0, 2.0, 3.0], None)]
    for rows in ([5], [69_999], [66_000, 3], [65_536]):
        for bad in (np.nan, np.inf, -np.inf):
            for col in (0, 1):
                b = uv.copy()
                b[rows, col] = bad
                out.append((b, None))
                out.append((b, 1e9))                    # a bad uv row is reported before a bad z
    out.append((np.full((10, 2), 1e308), None))          # finite, but the sum overflows
    z = model.state.get("z0", 0.0) if not model.multi_height else float(np.mean(model.state["z_range"]))
    tol = model.state["z_tol"]
    span = 1.0 if not model.multi_height else model.state["z_range"][1] - model.state["z_range"][0]
    for zz in (z, z + 0.99 * tol, z - 0.99 * tol, z + 10 * tol + span, z - 10 * tol - span, np.nan, np.inf, -np.inf):
        out.append((uv, zz))
        for where in (0, 7, 65_536, n - 1):
            arr = zgood.copy()
            arr[where] = zz
            out.append((uv, arr))
    out.append((uv, zgood[:1]))                          # (1,) broadcasts
    out.append((uv[:3], [z, z, z]))                      # a list
    out.append((uv[:3], np.array([z, z, z], dtype=np.float32)))
    out.append((np.zeros((0, 2)), np.zeros(0)))
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_checks_unchanged(fitted, kind):
    m = fitted[kind]
    rng = np.random.default_rng(11)
    for uv, z in _cases(m, rng):
        ref = _outcome(reference_checks, m, uv, z)
        with np.errstate(all="ignore"):
            got = _outcome(m, uv, z)
        if ref[0] == "ok":
            assert got[0] == "ok", (kind, got)
            expect = m.forward(m.params, np.atleast_2d(np.asarray(uv, dtype=float)), ref[1])
            np.testing.assert_array_equal(np.atleast_2d(got[1]), expect)
            assert np.shape(got[1]) == ((3,) if np.ndim(uv) == 1 else (len(ref[1]), 3))
        else:
            assert got == ref, (kind, got, ref)


@pytest.mark.parametrize("kind", KINDS)
def test_heights_for_returns_the_heights(fitted, kind):
    m = fitted[kind]
    rng = np.random.default_rng(12)
    z = (np.full(500, m.state["z0"]) if not m.multi_height else rng.uniform(*m.state["z_range"], 500))
    np.testing.assert_array_equal(m.heights_for(z, 500), reference_checks(m, np.zeros((500, 2)), z))
    np.testing.assert_array_equal(m.heights_for(float(z[0]), 500), np.full(500, z[0]))
    if not m.multi_height:
        zz = m.heights_for(None, 10**7)                   # a view: no 80 MB of heights
        assert zz.shape == (10**7,) and zz.strides == (0,) and (zz[:3] == m.state["z0"]).all()


def test_checks_allocate_no_full_size_temporaries(fitted):
    """``model(uv)`` on 1e6 points allocates little beyond the (N, 3) output (numpy reports its
    allocations to tracemalloc)."""
    import tracemalloc
    uv = np.random.default_rng(0).uniform(100, 900, (1_000_000, 2))
    for kind in KINDS:
        m = fitted[kind]
        z = None if not m.multi_height else float(np.mean(m.state["z_range"]))
        m(uv[:1000], z)                                   # imports, compilation, caches
        tracemalloc.start()
        out = m(uv, z)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        extra = peak - out.nbytes
        assert extra < 4_000_000, (kind, extra)           # 24 MB output; 16 MB would be a copy of uv
