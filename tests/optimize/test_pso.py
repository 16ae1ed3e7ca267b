"""The hybrid PSO of section IV: determinism, elitism, convergence against ground truth, settings."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from eyetohand import InputError, pairs_from_arrays
from eyetohand.data import datasets
from eyetohand.models import MODELS
from eyetohand.models.paper import PaperModel
from eyetohand.optimize import OPTIMIZERS
from eyetohand.optimize.objective import LinearFormFitness, fitness, make_fitness
from eyetohand.optimize.pso import (PRESETS, crossover, keep_better, mutate, resolve_settings, segment_mask,
                                   segment_masks, velocity_update)

run = OPTIMIZERS["pso"]
SMALL = {"n_particles": 40, "n_generations": 30}


@pytest.fixture(scope="module")
def paper():
    pairs = datasets.paper().calibration
    return PaperModel.fit(pairs), pairs


@pytest.fixture(scope="module")
def lsq_optimum(paper):
    """Minimum of eq. (16) on Table 1 by scipy's least squares on the same model and pairs."""
    model, pairs = paper
    res = least_squares(lambda p: (model.forward(p, pairs.uv, pairs.z) - pairs.xyz).ravel(), model.params,
                        x_scale=model.param_scale(pairs), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return float(np.sqrt(2 * res.cost))


def perturbed(model, pairs, size, seed):
    """``model`` moved by ``size`` times its parameter scale in a random direction (a bad start)."""
    step = size * model.param_scale(pairs) * np.random.default_rng(seed).standard_normal(model.n_params)
    return model.with_params(model.params + step)


@pytest.mark.parametrize("preset", ["paper", "scaled"])
def test_same_seed_bit_identical(paper, preset):
    model, pairs = paper
    a = run(model, pairs, seed=3, settings={"preset": preset, **SMALL})
    b = run(model, pairs, seed=3, settings={"preset": preset, **SMALL})
    assert np.array_equal(a.params, b.params)
    assert a.history == b.history and a.fitness == b.fitness and a.nfev == b.nfev
    start = perturbed(model, pairs, 1.0, 0)
    c = run(start, pairs, seed=3, settings={"preset": preset, **SMALL})
    d = run(start, pairs, seed=4, settings={"preset": preset, **SMALL})
    assert c.history != d.history                 # the seed matters


@pytest.mark.parametrize("preset", ["paper", "scaled"])
@pytest.mark.parametrize("bad", [0.0, 3.0, 1e4])
def test_never_worse_than_start(paper, preset, bad):
    model, pairs = paper
    start = perturbed(model, pairs, bad, 1) if bad else model
    f0 = float(fitness(start, start.params, pairs))
    for seed in range(3):
        r = run(start, pairs, seed=seed, settings={"preset": preset, **SMALL})
        # (a fitness may differ in the last bit with the batch it is computed in)
        assert r.fitness_start == pytest.approx(f0, rel=1e-14)
        assert r.fitness <= r.fitness_start
        assert float(fitness(start, r.params, pairs)) == pytest.approx(r.fitness, rel=1e-14)
        h = np.array(r.history)
        assert np.all(np.diff(h) <= 0)                                   # best-so-far never increases
        assert h[0] <= r.fitness_start and h[-1] == r.fitness
        assert len(h) <= SMALL["n_generations"]


def test_reaches_least_squares_optimum_from_linear_start(paper, lsq_optimum):
    # the linear solution is 6e-8 mm above the optimum of eq. (16); the scaled preset closes that gap
    model, pairs = paper
    r = run(model, pairs, seed=0, settings={"preset": "scaled"})
    assert r.fitness_start - lsq_optimum > 5e-8
    assert r.fitness - lsq_optimum < 1e-9
    assert r.fitness >= lsq_optimum - 1e-12


@pytest.mark.parametrize("seed", [0, 1])
def test_reaches_least_squares_optimum_from_bad_start(paper, lsq_optimum, seed):
    # from about 15 mm of fitness to the optimum (0.1058 mm) within 1e-5 relative; seen: 1.2e-8, 1.7e-7
    model, pairs = paper
    start = perturbed(model, pairs, 1.0, 100 + seed)
    r = run(start, pairs, seed=seed, settings={"preset": "scaled", "n_generations": 300})
    assert r.fitness_start > 10
    assert (r.fitness - lsq_optimum) / lsq_optimum < 1e-5


def test_converges_on_noiseless_affine_mapping():
    rng = np.random.default_rng(7)
    uv = np.column_stack([rng.uniform(100, 1200, 20), rng.uniform(100, 1000, 20)])
    A = np.array([[0.05, -0.07], [0.07, 0.05]])
    xyz = np.column_stack([uv @ A.T + [40.0, 600.0], np.full(20, 150.0)])
    pairs = pairs_from_arrays(uv, xyz)
    truth = PaperModel.fit(pairs)
    assert np.abs(truth(uv) - xyz).max() < 1e-9                      # linear fit is exact here
    start = perturbed(truth, pairs, 1.0, 1)
    r = run(start, pairs, seed=1, settings={"preset": "scaled", "n_generations": 300})
    assert r.fitness_start > 5
    assert r.fitness < 1e-3                                           # seen: 2.8e-5
    assert np.abs(start.with_params(r.params)(uv) - xyz).max() < 5e-4  # mm; seen: 8.9e-6


def test_stall_termination(paper):
    model, pairs = paper
    start = perturbed(model, pairs, 1.0, 2)
    # no generation can improve by 1000x the best: stops once `patience` generations have passed
    r = run(start, pairs, seed=0, settings={"preset": "scaled", "tol": 1000.0, "patience": 4, "n_generations": 50})
    assert len(r.history) == 4 and r.message.startswith("stalled")
    assert r.nfev == 200 + 4 * 4 * 200          # initial population, then 4 evaluations per generation
    r = run(model, pairs, seed=0, settings={"preset": "paper", "n_generations": 7, "patience": 100})
    assert len(r.history) == 7 and r.message == "reached 7 generations"


def test_progress_called_every_generation(paper):
    model, pairs = paper
    seen = []
    r = run(model, pairs, seed=0, settings=SMALL, progress=lambda g, n, best: seen.append((g, n, best)))
    assert [s[0] for s in seen] == list(range(1, len(r.history) + 1))
    assert all(s[1] == SMALL["n_generations"] for s in seen)
    # progress sees the running (fast) objective's values, the history the exact ones
    assert np.allclose([s[2] for s in seen], r.history, rtol=1e-9, atol=0)


def test_settings_reported_and_presets(paper):
    model, pairs = paper
    r = run(model, pairs, seed=0, settings={"preset": "paper", "n_generations": 2})
    assert r.settings["preset"] == "paper" and r.settings["n_generations"] == 2
    assert r.settings["n_particles"] == 200 and r.settings["c1"] == r.settings["c2"] == 1.4801
    assert r.settings["w"] == 0.7153 and r.settings["init_spread"] == 2 ** 0.25
    assert resolve_settings(None) == PRESETS["paper"]
    assert resolve_settings({"preset": "scaled"}).spread_mode == "scaled"


@pytest.mark.parametrize("settings, words", [
    ({"n_particle": 10}, "unknown pso setting 'n_particle'"),
    ({"preset": "fast"}, "'preset' must be one of paper, scaled; got 'fast'"),
    ({"n_particles": 1}, "'n_particles' must be an integer >= 2; got 1"),
    ({"n_particles": 10.5}, "'n_particles' must be an integer >= 2"),
    ({"n_generations": 0}, "'n_generations' must be an integer >= 1; got 0"),
    ({"patience": True}, "'patience' must be an integer >= 1"),
    ({"w": -0.1}, "'w' must be a finite number >= 0; got -0.1"),
    ({"c1": float("nan")}, "'c1' must be a finite number >= 0"),
    ({"c2": "1.4"}, "'c2' must be a finite number >= 0; got '1.4'"),
    ({"tol": float("inf")}, "'tol' must be a finite number >= 0"),
    ({"crossover": "yes"}, "'crossover' must be true or false"),
    ({"spread_mode": "relative"}, "'spread_mode' must be one of absolute, scaled"),
    ({"init_spread": 0}, "'init_spread' must be > 0"),
    ([("w", 1)], "pso settings must be a dict"),
])
def test_bad_settings(paper, settings, words):
    model, pairs = paper
    with pytest.raises(InputError) as exc:
        run(model, pairs, seed=0, settings=settings)
    assert words in str(exc.value)


def test_operators():
    rng = np.random.default_rng(0)
    m = segment_mask(5000, 12, rng)
    assert m.any(axis=1).all()
    # one contiguous run of True per row
    assert np.all(np.sum(np.diff(m.astype(int), axis=1, prepend=0, append=0) == 1, axis=1) == 1)
    assert m[:, 0].any() and m[:, -1].any()                       # both ends reachable
    starts = np.argmax(m, axis=1)
    assert np.all(np.abs(np.bincount(starts, minlength=12) / 5000 - 1 / 12) < 0.02)   # i uniform
    assert segment_masks(np.array([0.0, 0.9999]), 4).tolist() == [[True, False, False, False],
                                                                 [False, False, False, True]]
    # P(i, j) = 1/d * 1/(d - i): segments starting at 0 end anywhere with probability 1/(d*d)
    ends0 = 12 - np.argmax(m[starts == 0][:, ::-1], axis=1)
    assert np.all(np.abs(np.bincount(ends0, minlength=13)[1:] / len(ends0) - 1 / 12) < 0.05)
    X, best = np.zeros((6, 12)), np.ones(12)
    mask = segment_mask(6, 12, np.random.default_rng(1))
    C = crossover(X, best, mask)
    assert np.array_equal(C, mask.astype(float))
    M = mutate(X, np.full((6, 12), 2.0), mask)
    assert np.array_equal(M, 2.0 * mask)
    V = velocity_update(np.ones((6, 12)), X, best + 1, best, 0.5, 1.0, 2.0, np.full((6, 12), 0.25),
                        np.full((6, 12), 0.5))
    assert np.allclose(V, 0.5 + 1.0 * 0.25 * 2 + 2.0 * 0.5 * 1)       # eq. (14) by hand
    f = np.ones(6)
    Xk, fk = keep_better(X.copy(), f.copy(), C, np.array([0., 2, 1, 0.5, 3, 1]))
    assert np.array_equal(fk, [0, 1, 1, 0.5, 1, 1])
    assert np.array_equal(Xk[[0, 3]], C[[0, 3]]) and np.array_equal(Xk[[1, 2, 4, 5]], X[[1, 2, 4, 5]])


def test_operators_out_buffers():
    # out= (numpy style) writes the same values into the given buffer and returns it
    rng = np.random.default_rng(2)
    X, P, V = rng.standard_normal((3, 7, 12))
    g = rng.standard_normal(12)
    r1, r2 = rng.random((2, 7, 12))
    u = rng.random((3, 7))
    masks = np.empty((3, 7, 12), dtype=bool)
    assert segment_masks(u, 12, out=masks) is masks and np.array_equal(masks, segment_masks(u, 12))
    for args in ((V, X, P, g, 0.7, 1.5, 1.5, r1, r2), (V, X, P, g, 0.7, 1.2, 2.0, r1, r2)):
        buf = np.empty((7, 12))
        assert velocity_update(*args, out=buf) is buf
        assert np.allclose(buf, 0.7 * V + args[5] * r1 * (P - X) + args[6] * r2 * (g - X), rtol=1e-14, atol=1e-14)
    Vin = V.copy()
    velocity_update(Vin, X, P, g, 0.7, 1.5, 1.5, r1, r2, out=Vin)        # in place
    assert np.array_equal(Vin, velocity_update(V, X, P, g, 0.7, 1.5, 1.5, r1, r2))
    buf = np.empty((7, 12))
    assert crossover(X, g, masks[0], out=buf) is buf and np.array_equal(buf, np.where(masks[0], g, X))
    assert mutate(X, P, masks[2], out=buf) is buf and np.array_equal(buf, X + P * masks[2])
    Xin = X.copy()
    mutate(Xin, P, masks[2], out=Xin)                                   # in place
    assert np.array_equal(Xin, X + P * masks[2])


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_generic_over_models(paper, kind):
    # every registered model, on Table 1 (one height) or, for multi-height models, on a simulated
    # two-height cell: seeded, never worse than its linear start
    _, pairs = paper
    if MODELS[kind].multi_height:
        from eyetohand.simulate import CELLS
        pairs, _ = CELLS["two-heights"]().calibration_pairs(seed=2)
    model = MODELS[kind].fit(pairs)
    s = {"preset": "scaled", "n_particles": 20, "n_generations": 10}
    a = run(model, pairs, seed=5, settings=s)
    b = run(model, pairs, seed=5, settings=s)
    assert np.array_equal(a.params, b.params)
    assert a.fitness <= a.fitness_start
    assert a.params.shape == model.params.shape


def test_singular_start(paper):
    # a start whose matrix M is singular maps nothing (fitness inf); the swarm still finds a mapping
    model, pairs = paper
    p = model.params.copy()
    p[[0, 1, 2]] = 0.0                         # first row of M zero: det 0
    start = model.with_params(p)
    r = run(start, pairs, seed=0, settings={"preset": "scaled", "n_generations": 40})
    assert r.fitness_start == np.inf
    assert np.isfinite(r.fitness) and len(r.history) == 40


LINEAR_FORM = ["paper", "affine", "poly2", "poly3"]


@pytest.mark.parametrize("kind", LINEAR_FORM)
def test_fast_objective_equals_direct(paper, kind):
    # the quadratic form of objective.make_fitness against model.forward, on populations around
    # the linear solution, around the least-squares optimum (fitness ~0.106 for paper / affine),
    # exactly at it, far off, and with the paper preset's absolute spread
    _, pairs = paper
    model = MODELS[kind].fit(pairs)
    fast = make_fitness(model, pairs)
    assert isinstance(fast, LinearFormFitness)
    opt = least_squares(lambda p: (model.forward(p, pairs.uv, pairs.z) - pairs.xyz).ravel(), model.params,
                        x_scale=model.param_scale(pairs), xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    rng = np.random.default_rng(11)
    scale = model.param_scale(pairs)
    D = model.n_params
    pops = [model.params + 1e-3 * scale * rng.standard_normal((100, D)),
            opt + 1e-6 * scale * rng.standard_normal((100, D)),
            np.vstack([opt, model.params]),
            model.params + 10 * scale * rng.standard_normal((100, D)),
            model.params + 2 ** 0.25 * rng.standard_normal((100, D))]
    for P in pops:
        with np.errstate(all="ignore"):
            a, b = fast(P), fitness(model, P, pairs)
        assert a.shape == b.shape == (len(P),)
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        ok = np.isfinite(b)
        assert np.all(np.abs(a[ok] - b[ok]) <= 1e-9 * b[ok])
    # one vector and a batch of batches
    assert float(fast(model.params)) == pytest.approx(float(fitness(model, model.params, pairs)), rel=1e-9)
    P3 = pops[0][:12].reshape(3, 4, D)
    assert np.allclose(fast(P3), fitness(model, P3, pairs), rtol=1e-9, atol=0)


def test_fast_objective_singular_and_fallback(paper):
    model, pairs = paper
    p = model.params.copy()
    p[[0, 1, 2]] = 0.0                                  # M singular: no mapping, fitness inf
    with np.errstate(all="ignore"):
        assert make_fitness(model, pairs)(np.vstack([p, model.params]))[0] == np.inf
    # without the linear form (or fast=False) make_fitness is the direct path, identical values
    P = model.params + 1e-3 * model.param_scale(pairs) * np.random.default_rng(0).standard_normal((20, 12))
    assert np.array_equal(make_fitness(model, pairs, fast=False)(P), fitness(model, P, pairs))
    if "homography" in MODELS:
        hom = MODELS["homography"].fit(pairs)
        assert hom.linear_features(pairs.uv, pairs.z) is None
        Q = hom.params + 1e-3 * hom.param_scale(pairs) * np.random.default_rng(0).standard_normal((20, hom.n_params))
        assert np.array_equal(make_fitness(hom, pairs)(Q), fitness(hom, Q, pairs))


def test_direct_and_fast_objective_runs(paper):
    # both objectives: seeded, never worse than the start, exact reported fitness; same optimum
    model, pairs = paper
    start = perturbed(model, pairs, 3.0, 2)
    out = {}
    for fast in (True, False):
        s = {"preset": "scaled", "n_particles": 40, "n_generations": 40, "fast_objective": fast}
        a = run(start, pairs, seed=7, settings=s)
        b = run(start, pairs, seed=7, settings=s)
        assert np.array_equal(a.params, b.params) and a.history == b.history
        assert a.fitness <= a.fitness_start
        assert float(fitness(start, a.params, pairs)) == pytest.approx(a.fitness, rel=1e-14)
        assert a.settings["fast_objective"] is fast
        out[fast] = a
    # the two objectives differ in the last bits only, so the runs end at nearly the same fitness
    assert out[True].fitness == pytest.approx(out[False].fitness, rel=1e-3)
