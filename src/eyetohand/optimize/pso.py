"""The hybrid particle swarm optimizer of section IV (PSO with GA crossover and mutation).

One generation, in the order of the paper's step list (section IV.B):

1. move every particle by the standard PSO update, eq. (14)-(15), and
   evaluate the fitness of eq. (16) for the whole population at once;
2. update the personal bests ``pbest`` and the global best ``gbest``;
3. crossover with the personal best: each particle takes the segment
   ``[i, j)`` of its encoding (random per particle) from its ``pbest``;
4. crossover with the global best: the same with ``gbest`` (a new segment);
5. mutation: each particle is perturbed by normally distributed noise;
6. after each of 3-5 the new individual replaces the particle only if its
   fitness is better ("best individual strategy": elitist retention);
7. stop after ``n_generations`` or when the global best has not improved by
   more than ``tol`` (relative) over the last ``patience`` generations.

The optimizer is generic: it moves ``model.params`` (any registered model)
and evaluates populations with :func:`eyetohand.optimize.objective.make_fitness`:
for models whose mapping is linear in fixed pixel features (``paper``,
``affine``, ``poly2``, ``poly3``) a precomputed quadratic form of eq. (16)
(equal to the direct :func:`~eyetohand.optimize.objective.fitness` to ~1e-12
relative), else the direct path (setting ``fast_objective``).  The reported
numbers are exact: the start and every global best the run had are evaluated
again, in one direct call, at the end; the history is the best of those so far
after each generation, and the result the best of them.  (``progress`` and the
stall rule see the running objective's values.)

Speed: one generation runs as a handful of numpy calls on preallocated buffers.
See docs/optimizer.md for the measured times against pyswarms.

Where this departs from or reads into the paper
-----------------------------------------------
* Encoding: real-valued (the paper says "integer encoding" of 12 real
  parameters; see the paper's README).
* Initial population: normal around the starting (linear) solution, eq. (8).
  The paper's "variance sqrt(2)" is read literally as variance, i.e.
  standard deviation ``2 ** 0.25 = 1.189`` for every raw parameter ``b_ij``
  (preset ``paper``).  The ``b_ij`` differ by orders of magnitude in size and
  sensitivity: on the paper's data one unit of ``b14`` moves the mapped points
  by about 0.08 mm rms, one unit of ``b32`` by about 1e5 mm, so this spread is
  negligible for some entries and enormous for others, and nearly every
  random particle is far worse than the start.  Preset ``scaled`` instead
  spreads each parameter by a factor times
  :meth:`~eyetohand.models.base.Model.param_scale` (the step that moves the
  mapped points by one robot unit rms).
* The starting solution itself is particle 0 of the initial population, so
  the result is never worse than it (elitism from generation 0).
* Initial velocities are zero (the paper does not say); no velocity clamp.
* Crossover copies the segment from the best (the paper: "the intermediate
  individual coding is crossed with the individual extremes and the
  population extremes"); the segment start ``i`` is uniform on ``0 .. D-1``
  and its end ``j`` uniform on ``i+1 .. D``.  Mutation adds normal noise to
  every coordinate of such a segment (the paper: "randomly generating
  particles by normal distribution").  The paper gives no mutation spread:
  preset ``paper`` uses its initial spread, preset ``scaled`` 0.01 x
  ``param_scale``.
* Accepted crossover/mutation children move the particle but keep its
  velocity.
* Termination: preset ``paper`` runs its 150 generations (the paper chose 150
  from Fig. 4); preset ``scaled`` also stops when the global best has not
  improved by more than 1e-9 (relative) in 30 generations.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..models.base import Model
from ..pairs import PointPairs
from . import OptimResult, Progress, register_optimizer
from .objective import fitness, make_fitness

SPREAD_MODES = ("absolute", "scaled")


@dataclass(frozen=True)
class PSOSettings:
    """Settings of the hybrid PSO (all JSON-able).

    Attributes
    ----------
    preset : str
        ``"paper"`` or ``"scaled"``: where the defaults came from.
    n_particles : int
        Population size (paper: 200).
    n_generations : int
        Maximum number of generations (paper: 150).
    w, c1, c2 : float
        Inertia weight and acceleration factors of eq. (14) (paper: 0.7153,
        1.4801, 1.4801).
    spread_mode : str
        ``"absolute"``: ``init_spread`` and ``mutation_spread`` are standard
        deviations in raw parameter units, the same for every parameter (the
        paper's rule); ``"scaled"``: they are factors times
        ``model.param_scale(pairs)`` (per parameter).
    init_spread : float
        Standard deviation (or factor) of the normal initial population
        around the starting solution.
    mutation_spread : float
        Standard deviation (or factor) of the mutation noise.
    crossover : bool
        Apply the two crossover steps of IV.B.3.
    mutation : bool
        Apply the mutation step of IV.B.4.
    tol : float
        Relative improvement of the global best that counts as progress.
    patience : int
        Stop when the global best improved by no more than ``tol`` (relative)
        over this many generations.
    fast_objective : bool
        Evaluate populations with the precomputed quadratic form of eq. (16)
        when the model has a linear form
        (:func:`eyetohand.optimize.objective.make_fitness`); ``False``: with
        ``model.forward``.  The reported fitness is recomputed directly either way.
    """

    preset: str = "paper"
    n_particles: int = 200
    n_generations: int = 150
    w: float = 0.7153
    c1: float = 1.4801
    c2: float = 1.4801
    spread_mode: str = "absolute"
    init_spread: float = 2.0 ** 0.25       # "variance sqrt(2)": std = 2**(1/4)
    mutation_spread: float = 2.0 ** 0.25
    crossover: bool = True
    mutation: bool = True
    tol: float = 0.0
    patience: int = 150
    fast_objective: bool = True

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: the two presets; ``settings={"preset": ..., <field>: value}`` overrides fields
PRESETS: dict[str, PSOSettings] = {
    "paper": PSOSettings(),
    "scaled": PSOSettings(preset="scaled", spread_mode="scaled", init_spread=0.05, mutation_spread=0.01,
                          tol=1e-9, patience=30),
}

_INT_KEYS = {"n_particles": 2, "n_generations": 1, "patience": 1}       # key -> minimum
_FLOAT_KEYS = ("w", "c1", "c2", "init_spread", "mutation_spread", "tol")
_BOOL_KEYS = ("crossover", "mutation", "fast_objective")


def resolve_settings(settings: dict[str, Any] | None) -> PSOSettings:
    """Validated :class:`PSOSettings` from a settings dict (InputError naming the key).

    Parameters
    ----------
    settings : dict or None
        ``{"preset": "paper" | "scaled", <field>: value, ...}``; ``None`` is the
        paper preset.
    """
    if settings is None:
        settings = {}
    if isinstance(settings, PSOSettings):
        settings = settings.to_dict()
    if not isinstance(settings, dict):
        raise InputError(f"pso settings must be a dict; got {type(settings).__name__}")
    fields = {f.name for f in dataclasses.fields(PSOSettings)}
    unknown = sorted(str(k) for k in settings if k not in fields)
    if unknown:
        raise InputError(f"unknown pso setting {unknown[0]!r}; known: {', '.join(sorted(fields))}")
    preset = settings.get("preset") or "paper"
    if preset not in PRESETS:
        raise InputError(f"pso setting 'preset' must be one of {', '.join(PRESETS)}; got {preset!r}")
    values: dict[str, Any] = {}
    for key, val in settings.items():
        if key == "preset":
            continue
        if key in _INT_KEYS:
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < _INT_KEYS[key]:
                raise InputError(f"pso setting {key!r} must be an integer >= {_INT_KEYS[key]}; got {val!r}")
            val = int(val)
        elif key in _FLOAT_KEYS:
            if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(val) or val < 0:
                raise InputError(f"pso setting {key!r} must be a finite number >= 0; got {val!r}")
            val = float(val)
        elif key in _BOOL_KEYS:
            if not isinstance(val, (bool, np.bool_)):
                raise InputError(f"pso setting {key!r} must be true or false; got {val!r}")
            val = bool(val)
        elif key == "spread_mode":
            if val not in SPREAD_MODES:
                raise InputError(f"pso setting 'spread_mode' must be one of {', '.join(SPREAD_MODES)}; got {val!r}")
        values[key] = val
    out = dataclasses.replace(PRESETS[preset], **values)
    if out.init_spread == 0:
        raise InputError("pso setting 'init_spread' must be > 0")
    return out


# --------------------------------------------------------------------------- operators
# Pure functions over whole populations, (K, D) in and out; the random numbers are drawn by
# the caller, a few calls per generation.

def velocity_update(V: np.ndarray, X: np.ndarray, pbest: np.ndarray, gbest: np.ndarray,
                    w: float, c1: float, c2: float, r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Eq. (14): ``V <- w V + c1 r1 (pbest - X) + c2 r2 (gbest - X)``.

    Parameters
    ----------
    V, X, pbest : (K, D) ndarray
        Velocities, positions and personal bests.
    gbest : (D,) ndarray
        Global best.
    w, c1, c2 : float
        Inertia weight and acceleration factors.
    r1, r2 : (K, D) ndarray
        Uniform random numbers on [0, 1), one per particle and dimension.

    Returns
    -------
    (K, D) ndarray, the new velocities (``V`` is not modified).
    """
    out = pbest - X
    out *= r1
    out *= c1
    t = gbest - X
    t *= r2
    t *= c2
    out += t
    out += w * V
    return out


def segment_masks(u: np.ndarray, d: int) -> np.ndarray:
    """Random segments ``[i, j)`` of a ``d``-element encoding from uniform numbers.

    ``i`` is uniform on ``0 .. d-1`` and, given ``i``, ``j`` is uniform on
    ``i+1 .. d``, so every segment holds at least one coordinate.

    Parameters
    ----------
    u : (...) ndarray
        Uniform numbers on [0, 1), one per segment wanted.
    d : int

    Returns
    -------
    (..., d) bool ndarray, True inside each segment.
    """
    table, cdf = _segments(d)
    return table[np.searchsorted(cdf, u, side="right")]


def _segments(d: int, _cache: dict = {}) -> tuple[np.ndarray, np.ndarray]:
    # every segment [i, j) of 0 .. d-1 as a (S, d) bool table, with the cumulative probability
    # of drawing it: P(i, j) = 1/d * 1/(d - i)
    if d not in _cache:
        ij = [(i, j) for i in range(d) for j in range(i + 1, d + 1)]
        k = np.arange(d)
        table = np.array([(k >= i) & (k < j) for i, j in ij])
        prob = np.array([1.0 / (d * (d - i)) for i, _ in ij])
        cdf = np.cumsum(prob)
        cdf[-1] = 1.0
        _cache[d] = (table, cdf[:-1])          # searchsorted(cdf[:-1], u) in 0 .. S-1
    return _cache[d]


def segment_mask(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) bool: one random segment per particle (see :func:`segment_masks`)."""
    return segment_masks(rng.random(n), d)


def crossover(X: np.ndarray, best: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Section IV.B.3: each particle takes the segment ``mask`` of its encoding from ``best``.

    Parameters
    ----------
    X : (K, D) ndarray
    best : (K, D) or (D,) ndarray
        Personal bests, or the global best.
    mask : (K, D) bool ndarray
        The segment of each particle (:func:`segment_masks`).

    Returns
    -------
    (K, D) ndarray, new individuals.
    """
    return np.where(mask, best, X)


def mutate(X: np.ndarray, noise: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Section IV.B.4: normally distributed perturbation of a segment of each particle.

    Parameters
    ----------
    X : (K, D) ndarray
    noise : (K, D) ndarray
        Normal noise already scaled by each parameter's mutation spread.
    mask : (K, D) bool ndarray
        Which coordinates change.

    Returns
    -------
    (K, D) ndarray, new individuals.
    """
    return X + noise * mask


def keep_better(X: np.ndarray, f: np.ndarray, C: np.ndarray, fc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best individual strategy: a child replaces its parent only if it is fitter.

    Parameters
    ----------
    X, C : (K, D) ndarray
        Parents and children.
    f, fc : (K,) ndarray
        Their fitness (eq. (16)); never NaN (the objective returns inf instead).

    Returns
    -------
    X, f : the retained population and its fitness (``X`` and ``f`` are updated in place).
    """
    np.copyto(X, C, where=(fc < f)[:, None])
    np.minimum(f, fc, out=f)
    return X, f


def update_bests(X: np.ndarray, f: np.ndarray, pbest: np.ndarray, pbest_f: np.ndarray,
                 gbest: np.ndarray, gbest_f: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Personal bests (K, D), their fitness (K,), global best (D,) and its fitness after
    seeing population ``X`` (K, D) with fitness ``f`` (K,); ``pbest`` and ``pbest_f`` are
    updated in place."""
    np.copyto(pbest, X, where=(f < pbest_f)[:, None])
    np.minimum(pbest_f, f, out=pbest_f)
    k = int(np.argmin(pbest_f))
    if pbest_f[k] < gbest_f:
        gbest, gbest_f = pbest[k].copy(), float(pbest_f[k])
    return pbest, pbest_f, gbest, gbest_f


# --------------------------------------------------------------------------- driver

@register_optimizer("pso", "hybrid particle swarm with GA crossover and mutation, section IV (presets paper, scaled)")
def run(model: Model, pairs: PointPairs, *, seed: int | None = 0, settings: dict[str, Any] | None = None,
        progress: Progress | None = None) -> OptimResult:
    """Refine ``model.params`` by the hybrid PSO of section IV.

    Parameters
    ----------
    model : Model
        A fitted model; its ``params`` (D,) are the starting (linear) solution.
    pairs : PointPairs
        The calibration pairs of the fitness, eq. (16).
    seed : int, optional
        Seed of ``np.random.default_rng``; the same seed gives a bit-identical
        result and history.
    settings : dict, optional
        ``{"preset": "paper" | "scaled", ...}`` with overrides of any
        :class:`PSOSettings` field.
    progress : callable, optional
        ``progress(generation, n_generations, best_fitness)`` after every generation.

    Returns
    -------
    OptimResult
        ``history[g]`` is the global best fitness after generation ``g + 1``
        (by the direct eq. (16), like ``fitness`` and ``fitness_start``);
        ``nfev`` counts particle evaluations of the run (not the final re-evaluation).
    """
    s = resolve_settings(settings)
    rng = np.random.default_rng(seed)
    p0 = np.asarray(model.params, dtype=float)
    D = p0.size
    if s.spread_mode == "scaled":
        scale = np.asarray(model.param_scale(pairs), dtype=float)
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, np.maximum(np.abs(p0), 1.0))
    else:
        scale = np.ones(D)
    # eq. (16) for a whole population per call: the precomputed quadratic form of models with a
    # linear form (``fast_objective``), else model.forward (objective.make_fitness)
    evaluate = make_fitness(model, pairs, fast=s.fast_objective)
    with np.errstate(all="ignore"):                  # singular mappings have fitness inf, silently
        bests, best_of_gen, nfev, message = _evolve(s, rng, p0, scale, evaluate, progress)
        # The reported numbers are exact: the start and every global best the run had, by one
        # direct eq. (16) call (model.forward).  The history is the best of these so far after
        # each generation; the result is the best of them (the last global best, unless the fast
        # objective ranked two within its ~1e-12 relative error the other way round).
        exact = fitness(model, np.vstack([p0[None]] + bests), pairs)
    best_so_far = np.minimum.accumulate(exact)
    f_start = float(exact[0])
    history = [float(best_so_far[i + 1]) for i in best_of_gen]
    k = int(np.argmin(exact))       # p0 is a candidate: never worse than the start
    params = p0.copy() if k == 0 else bests[k - 1]
    return OptimResult(params=params, fitness=float(exact[k]), fitness_start=f_start, history=history,
                       nfev=nfev, message=message, settings=s.to_dict())


def _evolve(s: PSOSettings, rng: np.random.Generator, p0: np.ndarray, scale: np.ndarray, evaluate,
            progress: Progress | None) -> tuple[list[np.ndarray], list[int], int, str]:
    # The generations of section IV.B on preallocated (K, D) buffers, updated in place: the same
    # steps as velocity_update, crossover, mutate, keep_better and update_bests, with fewer
    # temporaries.  Returns every global best the run had (in order), the index into them of the
    # global best after each generation, nfev and the stop message.
    D, K = p0.size, s.n_particles
    init_sd = s.init_spread * scale
    mut_sd = s.mutation_spread * scale

    # initial population: normal around the linear solution, which is particle 0
    X = p0 + rng.standard_normal((K, D)) * init_sd
    X[0] = p0
    V = np.zeros_like(X)
    f = evaluate(X)
    nfev = K
    B = np.empty((2, K, D))          # B[0]: personal bests; B[1]: the global best, in every row
    pbest, grow = B[0], B[1]
    pbest[...] = X
    pbest_f = f.copy()
    g = int(np.argmin(f))
    grow[...] = X[g]
    gbest_f = float(f[g])
    bests = [X[g].copy()]
    best_of_gen: list[int] = []

    coef = np.array([s.c1, s.c2])[:, None, None]
    U = np.empty(2 * K * D + 3 * K)                 # one generation's uniform numbers
    R12 = U[:2 * K * D].reshape(2, K, D)            # r1, r2 of eq. (14)
    Useg = U[2 * K * D:].reshape(3, K)              # segments: crossover with pbest, with gbest, mutation
    C = np.empty((K, D))
    table, cdf = _segments(D)
    w, c1, c2, crossover, mutation = s.w, s.c1, s.c2, s.crossover, s.mutation

    T = np.empty((2, K, D))
    noise = np.zeros((K, D))
    sd = np.empty((K, D))

    def generation(gbest_f: float) -> float:
        rng.random(out=U)
        masks = table.take(np.searchsorted(cdf, Useg, side="right"), axis=0)      # (3, K, D)
        # eq. (14): V <- w V + c1 r1 (pbest - X) + c2 r2 (gbest - X); eq. (15): X <- X + V
        np.multiply(R12, coef, out=R12)
        np.subtract(B, X, out=T)
        np.multiply(T, R12, out=T)
        np.multiply(V, w, out=V)
        np.add(V, T[0], out=V)
        np.add(V, T[1], out=V)
        np.add(X, V, out=X)
        f = evaluate(X)                                                          # eq. (16)
        gbest_f = _update_bests(X, f, pbest, pbest_f, grow, gbest_f, bests)
        if crossover:
            np.copyto(C, X)                                                      # IV.B.3, with pbest
            np.copyto(C, pbest, where=masks[0])
            _keep_better(X, f, C, evaluate(C))
            gbest_f = _update_bests(X, f, pbest, pbest_f, grow, gbest_f, bests)
            np.copyto(C, X)                                                      # IV.B.3, with gbest
            np.copyto(C, grow, where=masks[1])
            _keep_better(X, f, C, evaluate(C))
        if mutation:                                                             # IV.B.4
            # normal numbers for the coordinates inside the segments only (the others get none)
            m = masks[2]
            np.place(noise, m, rng.standard_normal(int(np.count_nonzero(m))))
            np.multiply(m, mut_sd, out=sd)                                       # spread inside, 0 outside
            np.multiply(noise, sd, out=noise)
            np.add(X, noise, out=C)
            _keep_better(X, f, C, evaluate(C))
        return _update_bests(X, f, pbest, pbest_f, grow, gbest_f, bests)

    per_gen = K * (1 + 2 * crossover + mutation)
    f_init = gbest_f
    history: list[float] = []
    message = f"reached {s.n_generations} generations"
    for gen in range(1, s.n_generations + 1):
        gbest_f = generation(gbest_f)
        nfev += per_gen
        history.append(gbest_f)
        best_of_gen.append(len(bests) - 1)
        if progress is not None:
            progress(gen, s.n_generations, gbest_f)
        if s.patience <= gen < s.n_generations:
            ref = history[gen - 1 - s.patience] if gen > s.patience else f_init
            progressed = (ref - gbest_f > s.tol * abs(ref)) if math.isfinite(ref) else math.isfinite(gbest_f)
            if not progressed:
                message = (f"stalled: no relative improvement above {s.tol:g} in {s.patience} generations "
                           f"(stopped after {gen})")
                break
    return bests, best_of_gen, nfev, message


def _keep_better(X: np.ndarray, f: np.ndarray, C: np.ndarray, fc: np.ndarray) -> None:
    # keep_better, in place
    np.copyto(X, C, where=(fc < f)[:, None])
    np.minimum(f, fc, out=f)


def _update_bests(X: np.ndarray, f: np.ndarray, pbest: np.ndarray, pbest_f: np.ndarray, grow: np.ndarray,
                  gbest_f: float, bests: list[np.ndarray]) -> float:
    # update_bests, in place; the global best (every row of ``grow``) can only change to a member
    # of X, since every earlier personal best is >= gbest_f: one argmin over f.  A new global
    # best is appended to ``bests``.
    np.copyto(pbest, X, where=(f < pbest_f)[:, None])
    np.minimum(pbest_f, f, out=pbest_f)
    k = int(f.argmin())
    if f[k] < gbest_f:
        grow[...] = X[k]
        gbest_f = float(f[k])
        bests.append(X[k].copy())
    return gbest_f


__all__ = ["PRESETS", "PSOSettings", "crossover", "keep_better", "mutate", "resolve_settings", "run",
           "segment_mask", "segment_masks", "update_bests", "velocity_update"]
