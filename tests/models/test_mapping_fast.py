"""The fast single-vector mapping paths against the batched path, and the input checks at the edge.

For every registered model: ``model(uv)`` / ``model.forward(params, uv, z)`` (one parameter
vector: chunked numpy, or OpenCV for the projective maps) equals ``model.forward(params[None], uv, z)[0]``
(the batched numpy path) on 1e5 points spread over the image, with the chunk boundaries
inside; and the errors for a non-finite row, a wrong shape or a wrong height are those of the
reference checks below (the code before the checks were made to cost O(1) memory).

Tolerances: models without an iteration agree to 1e-12 relative (the OpenCV path measured:
4e-16).  The models that undistort stop their Newton iteration per chunk on the
single-vector paths and once for all points on the batched one, so a chunk may stop one step
earlier: within 1e-12 normalised units of the same point (the square of the last step below
1e-6), about 1e-9 robot units on these cells (measured: 8e-11 mm at the image corners).  No
timings here: see ``benchmarks/bench_mapping.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from eyetohand.core.errors import InputError, MappingError
from eyetohand.models import MODELS
from eyetohand.simulate import CELLS

KINDS = list(MODELS)
N = 100_003                       # not a multiple of any chunk size: a partial last chunk


@pytest.fixture
def path():
    """The single-vector path (numpy, and OpenCV for the projective maps)."""
    return "numpy"


@pytest.fixture(scope="module")
def fitted():
    planar, _ = CELLS["wide-angle"]().calibration_pairs(seed=0)
    multi, _ = CELLS["two-heights"]().calibration_pairs(seed=0)
    return {k: cls.fit(multi if cls.multi_height else planar) for k, cls in MODELS.items()}


def _points(model, n=N, seed=0):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([0.0, 0.0], [1280.0, 1024.0], (n, 2))
    corners = np.array([[0.0, 0.0], [1280.0, 0.0], [0.0, 1024.0], [1280.0, 1024.0]])
    uv[:4] = corners[:min(n, 4)]                                             # image corners
    if model.multi_height:
        lo, hi = model.state["z_range"]
        return uv, rng.uniform(lo, hi, n)
    return uv, np.full(n, model.state["z0"])


TOL = dict(rtol=1e-12, atol=1e-12)
NEWTON_TOL = dict(rtol=1e-12, atol=1e-9)
#: the models that undistort (Newton)
UNDISTORT = {k for k, cls in MODELS.items() if getattr(cls, "n_dist", 0)}


def _same(path, kind, actual, desired):
    """A single-vector result against the batched one (see the module docstring)."""
    if kind in UNDISTORT:
        np.testing.assert_allclose(actual, desired, **NEWTON_TOL)
    else:
        np.testing.assert_allclose(actual, desired, **TOL)


# --------------------------------------------------------------------------- fast path == batched path

@pytest.mark.parametrize("kind", KINDS)
def test_single_vector_equals_batched(fitted, kind, path):
    m = fitted[kind]
    uv, z = _points(m)
    batched = m.forward(m.params[None], uv, z)[0]
    single = m.forward(m.params, uv, z)
    assert single.shape == (N, 3) and single.flags.c_contiguous
    _same(path, kind, single, batched)
    # the public call: same values, and the working height exactly for single-height models
    called = m(uv, z if m.multi_height else None)
    np.testing.assert_array_equal(called, single)
    if not m.multi_height and kind != "paper":
        assert (called[:, 2] == m.state["z0"]).all()
    if m.multi_height:
        assert np.array_equal(called[:, 2], z)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [0, 1, 2, 7, 4095, 4096, 4097, 16383, 16384, 16385, 32769])
def test_chunk_boundaries(fitted, kind, n, path):
    m = fitted[kind]
    uv, z = _points(m, n, seed=n)
    single = m.forward(m.params, uv, z)
    assert single.shape == (n, 3)
    _same(path, kind, single, m.forward(m.params[None], uv, z)[0])


@pytest.mark.parametrize("kind", KINDS)
def test_non_contiguous_input(fitted, kind, path):
    """A column slice or a Fortran-ordered array maps like its contiguous copy."""
    m = fitted[kind]
    uv, z = _points(m, 20_001, seed=3)
    wide = np.zeros((len(uv), 5))
    wide[:, 1:3] = uv
    ref = m.forward(m.params, np.ascontiguousarray(uv), z)
    np.testing.assert_array_equal(m.forward(m.params, wide[:, 1:3], z), ref)
    np.testing.assert_array_equal(m.forward(m.params, np.asfortranarray(uv), z), ref)


@pytest.mark.parametrize("kind", KINDS)
def test_single_vector_nan_propagates(fitted, kind, path):
    """``forward`` called directly (no checks) gives NaN for a NaN pixel, like the batched path,
    and the other points are unaffected."""
    m = fitted[kind]
    uv, z = _points(m, 5000, seed=4)
    uv[[17, 4000]] = [[np.nan, 3.0], [np.inf, 5.0]]
    with np.errstate(all="ignore"):
        single = m.forward(m.params, uv, z)
        batched = m.forward(m.params[None], uv, z)[0]
    assert not np.isfinite(single[17, :2]).any() and not np.isfinite(single[4000, :2]).any()
    ok = np.ones(len(uv), bool)
    ok[[17, 4000]] = False
    _same(path, kind, single[ok], batched[ok])


def test_homography_near_the_horizon(path):
    """Pixels whose projective denominator is tiny (near the plane's horizon) map like numpy, not
    to the (0, 0) that cv2.perspectiveTransform writes when |w| <= FLT_EPSILON."""
    m = MODELS["homography"](np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.25, 0.0]),
                             {"uv_norm": [1.0, 0.0, 0.0], "xy_norm": [1.0, 0.0, 0.0], "z0": 0.0})
    u = np.array([-4.0, -4.0 + 1e-9, -4.0 - 1e-9, 0.0, -3.0])            # w = 1 + u / 4
    uv = np.column_stack([u, np.ones_like(u)])
    with np.errstate(all="ignore"):
        single = m.forward(m.params, uv, np.zeros(len(u)))
        batched = m.forward(m.params[None], uv, np.zeros(len(u)))[0]
    np.testing.assert_allclose(single, batched, rtol=1e-15)
    assert np.abs(single[1, 0]) > 1e9 and not np.isfinite(single[0, 0])


@pytest.mark.parametrize("coefs", [(-0.075, 0.0064), (-0.3, 0.1), (0.05, 0.0), (0.2, 0.05), (-0.065, 0.0)])
def test_radial_undistort_inverts_distort(coefs):
    """The radial-lens Newton (one unknown per point) meets the tolerance of the 2-D one
    (tests/models/test_models.py::test_undistort_inverts_distort) and agrees with it."""
    from eyetohand.models.distortion import distort, radial_undistort, undistort
    rng = np.random.default_rng(0)
    xd, yd = rng.uniform(-0.8, 0.8, 20000), rng.uniform(-0.7, 0.7, 20000)
    x, y = radial_undistort(xd, yd, *coefs)
    fx, fy = distort(x, y, *coefs, 0.0, 0.0, 0.0)
    assert max(np.abs(fx - xd).max(), np.abs(fy - yd).max()) < 1e-12
    x2, y2 = undistort(xd, yd, *coefs, 0.0, 0.0, 0.0)
    assert max(np.abs(x - x2).max(), np.abs(y - y2).max()) < 1e-13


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
def test_checks_unchanged(fitted, kind, path):
    m = fitted[kind]
    rng = np.random.default_rng(11)
    for uv, z in _cases(m, rng):
        ref = _outcome(reference_checks, m, uv, z)
        with np.errstate(all="ignore"):
            got = _outcome(m, uv, z)
        if ref[0] == "ok":
            uv2 = np.atleast_2d(np.asarray(uv, dtype=float))
            outside = m.domain_check(uv2, ref[1])      # (its own tests: tests/models/test_domain.py)
            if outside is not None:                     # 1e308 px is beyond a lens's fold or a horizon
                assert got[0] is MappingError and outside[1] in got[1], (kind, got, outside)
                continue
            assert got[0] == "ok", (kind, got)
            expect = m.forward(m.params, uv2, ref[1])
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


@pytest.mark.slow
def test_checks_allocate_no_full_size_temporaries(fitted, path):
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
