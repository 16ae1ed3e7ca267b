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

Implementation: numpy only.  A generation calls the public operators below
(:func:`velocity_update`, :func:`segment_masks`, :func:`crossover`,
:func:`mutate`, :func:`keep_better`, :func:`update_bests`) with ``out=``
buffers allocated once per run, and draws its random numbers in two calls:
all uniform numbers (``r1``, ``r2`` and one per segment), then normal numbers
for the coordinates inside the mutation segments only.  See docs/optimizer.md
for the measured times against pyswarms.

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

from ..core.errors import InputError
from ..models.base import Model
from ..data.pairs import PointPairs
from .base import OptimResult, Progress, make_settings, setting
from .objective import fitness, make_fitness

SPREAD_MODES = ("absolute", "scaled")

#: Largest settings accepted (every entry point: library, CLI, service), so that no request can ask for
#: unbounded work or memory.  One run evaluates ``n_particles * n_generations`` particles: on the paper's
#: 16 pairs, one core, measured during development at load average 2-3, 1.5-2.6 us each for the paper
#: model (quadratic-form objective; 2e7 is 30-50 s) and 21-49 us for the lens model (direct objective;
#: 2e7 is 7-16 min).  2e7 is also what the service's tests use for a job long enough to cancel.
MAX_PARTICLES = 20_000
MAX_GENERATIONS = 100_000
MAX_PARTICLE_GENERATIONS = 20_000_000


#: the preset of the paper's own settings (section IV), the default (a preset's name, not a model kind)
PAPER_PRESET = "paper"


@dataclass(frozen=True)
class PSOSettings:
    """Settings of the hybrid PSO (all JSON-able).

    Attributes
    ----------
    preset : str
        ``"paper"`` or ``"scaled"``: where the defaults came from.
    n_particles : int
        Population size (paper: 200; at most :data:`MAX_PARTICLES`).
    n_generations : int
        Maximum number of generations (paper: 150; at most :data:`MAX_GENERATIONS`, and
        ``n_particles * n_generations`` at most :data:`MAX_PARTICLE_GENERATIONS`).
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

    preset: str = setting(PAPER_PRESET, "where the defaults came from", choices=(PAPER_PRESET, "scaled"))
    # the maxima are checked in check(), not by ``below=``: a ``below`` bound would change the wording of
    # the lower-bound message ("an integer >= 2 and < 20001"), which tests/optimize/test_pso.py pins
    n_particles: int = setting(200, f"population size (paper: 200; at most {MAX_PARTICLES})", minimum=2)
    n_generations: int = setting(150, f"most generations (paper: 150; at most {MAX_GENERATIONS})", minimum=1)
    w: float = setting(0.7153, "inertia weight of eq. (14)", minimum=0)
    c1: float = setting(1.4801, "acceleration towards the personal best, eq. (14)", minimum=0)
    c2: float = setting(1.4801, "acceleration towards the global best, eq. (14)", minimum=0)
    spread_mode: str = setting("absolute", "spreads in raw parameter units, or times param_scale",
                               choices=SPREAD_MODES)
    init_spread: float = setting(2.0 ** 0.25, "spread of the initial population "
                                 "(\"variance sqrt(2)\": std = 2**(1/4))", minimum=0)
    mutation_spread: float = setting(2.0 ** 0.25, "spread of the mutation noise", minimum=0)
    crossover: bool = setting(True, "apply the two crossover steps of IV.B.3")
    mutation: bool = setting(True, "apply the mutation step of IV.B.4")
    tol: float = setting(0.0, "relative improvement that counts as progress", minimum=0)
    patience: int = setting(150, "stop after this many generations without progress", minimum=1)
    fast_objective: bool = setting(True, "evaluate populations by the quadratic form of eq. (16)")

    def check(self) -> None:
        """Checks across fields (run by the settings validator)."""
        if self.init_spread == 0:
            raise InputError("pso setting 'init_spread' must be > 0")
        for name, most in (("n_particles", MAX_PARTICLES), ("n_generations", MAX_GENERATIONS)):
            if getattr(self, name) > most:
                raise InputError(f"pso setting {name!r} must be an integer at most {most}; got {getattr(self, name)!r}")
        work = self.n_particles * self.n_generations
        if work > MAX_PARTICLE_GENERATIONS:
            raise InputError(f"pso settings n_particles x n_generations must be at most {MAX_PARTICLE_GENERATIONS:g} "
                             f"(particle evaluations of one run); got {self.n_particles} x {self.n_generations} = "
                             f"{work:g}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: the two presets; ``settings={"preset": ..., <field>: value}`` overrides fields
PRESETS: dict[str, PSOSettings] = {
    PAPER_PRESET: PSOSettings(),
    "scaled": PSOSettings(preset="scaled", spread_mode="scaled", init_spread=0.05, mutation_spread=0.01,
                          tol=1e-9, patience=30),
}



def resolve_settings(settings: dict[str, Any] | PSOSettings | None) -> PSOSettings:
    """Validated :class:`PSOSettings` from a settings dict (InputError naming the key): the
    package's one settings validator (:func:`eyetohand.optimize.base.make_settings`) with this
    optimizer's presets.

    Parameters
    ----------
    settings : dict or None
        ``{"preset": "paper" | "scaled", <field>: value, ...}``; ``None`` is the
        paper preset.
    """
    if isinstance(settings, PSOSettings):
        return settings
    return make_settings("pso", PSOSettings, PRESETS, settings)


# --------------------------------------------------------------------------- operators
# Functions over whole populations, (K, D) in and out, vectorised (no loop over particles);
# ``out=`` (numpy style) writes the result into a given buffer, and the random numbers are drawn
# by the caller.  They are the only implementation of the generation's steps: _evolve calls them
# on buffers allocated once per run.

def velocity_update(V: np.ndarray, X: np.ndarray, pbest: np.ndarray, gbest: np.ndarray,
                    w: float, c1: float, c2: float, r1: np.ndarray, r2: np.ndarray, *,
                    out: np.ndarray | None = None) -> np.ndarray:
    """Eq. (14): ``w V + c1 r1 (pbest - X) + c2 r2 (gbest - X)``.

    Parameters
    ----------
    V, X, pbest : (K, D) ndarray
        Velocities, positions and personal bests.
    gbest : (D,) or (K, D) ndarray
        Global best (or it in every row).
    w, c1, c2 : float
        Inertia weight and acceleration factors.
    r1, r2 : (K, D) ndarray
        Uniform random numbers on [0, 1), one per particle and dimension.
    out : (K, D) ndarray, optional
        Where to write the new velocities; may be ``V`` (in place).

    Returns
    -------
    (K, D) ndarray, the new velocities (``out`` if given).
    """
    t = np.subtract(pbest, X)
    t *= r1
    u = np.subtract(gbest, X)
    u *= r2
    if c1 == c2:                                  # c (r1 (pbest - X) + r2 (gbest - X))
        t += u
        t *= c1
    else:
        t *= c1
        u *= c2
        t += u
    out = np.multiply(V, w, out=out)
    out += t
    return out


def segment_masks(u: np.ndarray, d: int, *, out: np.ndarray | None = None) -> np.ndarray:
    """Random segments ``[i, j)`` of a ``d``-element encoding from uniform numbers.

    ``i`` is uniform on ``0 .. d-1`` and, given ``i``, ``j`` is uniform on
    ``i+1 .. d``, so every segment holds at least one coordinate: ``i = floor(u d)``,
    and the fractional part of ``u d`` (uniform on [0, 1) given ``i``) picks ``j``.

    Parameters
    ----------
    u : (...) ndarray
        Uniform numbers on [0, 1), one per segment wanted.
    d : int
    out : (..., d) bool ndarray, optional
        Where to write the masks.

    Returns
    -------
    (..., d) bool ndarray, True inside each segment (``out`` if given).
    """
    table, first = _segments(d)
    # arithmetic, not a search: no data-dependent branches (a binary search over the cumulative
    # probabilities takes about 3x as long on fresh random numbers, mostly in mispredictions)
    t = np.multiply(u, d)
    i = t.astype(np.intp)
    t -= i                                      # uniform on [0, 1) given i
    t *= np.subtract(d, i)                      # d - i segments start at i: j - i - 1 = floor(t)
    k = t.astype(np.intp)
    k += first.take(i, mode="clip")             # row of [i, i + 1 + k) in the table
    # (mode "clip": u d rounded up to d is the last segment [d - 1, d))
    return np.take(table, k, axis=0, out=out, mode="clip")


def _segments(d: int, _cache: dict = {}) -> tuple[np.ndarray, np.ndarray]:
    # every segment [i, j) of 0 .. d-1 as a (S, d) bool table, ordered by (i, j), and the row of
    # the first segment starting at each i (d,)
    if d not in _cache:
        k = np.arange(d)
        table = np.array([(k >= i) & (k < j) for i in range(d) for j in range(i + 1, d + 1)])
        first = np.concatenate([[0], np.cumsum(d - k)[:-1]]).astype(np.intp)
        _cache[d] = (table, first)
    return _cache[d]


def segment_mask(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) bool: one random segment per particle (see :func:`segment_masks`)."""
    return segment_masks(rng.random(n), d)


def crossover(X: np.ndarray, best: np.ndarray, mask: np.ndarray, *,
              out: np.ndarray | None = None) -> np.ndarray:
    """Section IV.B.3: each particle takes the segment ``mask`` of its encoding from ``best``.

    Parameters
    ----------
    X : (K, D) ndarray
    best : (K, D) or (D,) ndarray
        Personal bests, or the global best.
    mask : (K, D) bool ndarray
        The segment of each particle (:func:`segment_masks`).
    out : (K, D) ndarray, optional
        Where to write the children (may be ``X``).

    Returns
    -------
    (K, D) ndarray, new individuals (``out`` if given).
    """
    child = np.where(mask, best, X)
    if out is None:
        return child
    np.copyto(out, child)
    return out


def mutate(X: np.ndarray, noise: np.ndarray, mask: np.ndarray, *,
           out: np.ndarray | None = None) -> np.ndarray:
    """Section IV.B.4: normally distributed perturbation of a segment of each particle.

    Parameters
    ----------
    X : (K, D) ndarray
    noise : (K, D) ndarray
        Normal noise already scaled by each parameter's mutation spread (only its
        entries inside ``mask`` are used).
    mask : (K, D) bool ndarray
        Which coordinates change.
    out : (K, D) ndarray, optional
        Where to write the children (may be ``X``).

    Returns
    -------
    (K, D) ndarray, new individuals ``X + noise * mask`` (``out`` if given).
    """
    return np.add(X, np.multiply(noise, mask), out=out)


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
    """Personal and global bests after seeing population ``X`` with fitness ``f``.

    Parameters
    ----------
    X, pbest : (K, D) ndarray
        Population and personal bests (``pbest`` is updated in place).
    f, pbest_f : (K,) ndarray
        Their fitness (``pbest_f`` is updated in place).
    gbest : (D,) ndarray
        Global best, with fitness ``gbest_f`` (float).

    Returns
    -------
    pbest, pbest_f, gbest, gbest_f
        ``gbest`` is a new (D,) array when ``X`` holds a better particle, else the one given.
    """
    np.copyto(pbest, X, where=(f < pbest_f)[:, None])
    np.minimum(pbest_f, f, out=pbest_f)
    return (pbest, pbest_f) + _global_best(pbest, pbest_f, gbest, gbest_f)


def _global_best(X: np.ndarray, f: np.ndarray, gbest: np.ndarray, gbest_f: float) -> tuple[np.ndarray, float]:
    # the global best after seeing X (K, D) with fitness f (K,): a copy of the fittest row of X
    # if it beats gbest_f, else gbest
    k = int(f.argmin())
    if f[k] < gbest_f:
        return X[k].copy(), float(f[k])
    return gbest, gbest_f


# --------------------------------------------------------------------------- driver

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
                       nfev=nfev, message=message, settings=s.to_dict(),
                       status=3 if message.startswith("stalled") else 2)


def _evolve(s: PSOSettings, rng: np.random.Generator, p0: np.ndarray, scale: np.ndarray, evaluate,
            progress: Progress | None) -> tuple[list[np.ndarray], list[int], int, str]:
    # The generations of section IV.B: the operators above, on buffers allocated once.  Returns
    # every global best the run had (in order), the index into them of the global best after
    # each generation, nfev and the stop message.
    D, K = p0.size, s.n_particles
    mut_sd = s.mutation_spread * scale

    X, V, f = _population(s, rng, p0, scale, evaluate)
    nfev = K
    B = np.empty((2, K, D))
    pbest, G = B                                    # personal bests; the global best in every row
    pbest[...] = X
    pbest_f = f.copy()
    g = int(f.argmin())
    gbest, gbest_f = X[g].copy(), float(f[g])
    G[...] = gbest
    bests = [gbest]
    best_of_gen: list[int] = []

    U = np.empty(2 * K * D + 3 * K)                 # one generation's uniform numbers
    r1, r2 = U[:2 * K * D].reshape(2, K, D)         # eq. (14)
    useg = U[2 * K * D:].reshape(3, K)              # segments: IV.B.3 with pbest, with gbest; IV.B.4
    masks = np.empty((3, K, D), dtype=bool)
    C = np.empty((K, D))                            # children
    noise = np.zeros((K, D))
    sd0 = float(mut_sd[0])
    scaled = None if np.all(mut_sd == sd0) else np.empty((K, D))     # one spread, or one per parameter

    def new_best(g: np.ndarray, g_f: float) -> float:
        # keep a new global best: in every row of G, and in the list of the run's global bests
        nonlocal gbest
        if g is not gbest:
            gbest = g
            G[...] = g
            bests.append(g)
        return g_f

    def generation(gbest_f: float) -> float:
        rng.random(out=U)
        segment_masks(useg, D, out=masks)
        velocity_update(V, X, pbest, G, s.w, s.c1, s.c2, r1, r2, out=V)     # eq. (14)
        np.add(X, V, out=X)                                                  # eq. (15)
        f = evaluate(X)                                                      # eq. (16)
        gbest_f = new_best(*update_bests(X, f, pbest, pbest_f, gbest, gbest_f)[2:])
        if s.crossover:                                                      # IV.B.3
            keep_better(X, f, C, evaluate(crossover(X, pbest, masks[0], out=C)))
            # (the personal bests can wait for the end of the generation: X only improves from here)
            gbest_f = new_best(*_global_best(X, f, gbest, gbest_f))
            keep_better(X, f, C, evaluate(crossover(X, G, masks[1], out=C)))
        if s.mutation:                                                       # IV.B.4
            # normal numbers for the coordinates inside the segments only (the others keep stale
            # values, which mutate masks out)
            z = rng.standard_normal(int(np.count_nonzero(masks[2])))
            if scaled is None:
                z *= sd0
                np.place(noise, masks[2], z)
                step = noise
            else:
                np.place(noise, masks[2], z)
                step = np.multiply(noise, mut_sd, out=scaled)
            keep_better(X, f, C, evaluate(mutate(X, step, masks[2], out=C)))
        return new_best(*update_bests(X, f, pbest, pbest_f, gbest, gbest_f)[2:])

    per_gen = K * (1 + 2 * s.crossover + s.mutation)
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
        stalled = _stalled(s, history, gen, f_init)
        if stalled:
            message = stalled
            break
    return bests, best_of_gen, nfev, message


def _population(s: PSOSettings, rng: np.random.Generator, p0: np.ndarray, scale: np.ndarray,
                evaluate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The initial population: normal around the linear solution, which is particle 0; zero
    velocities; the fitness of each particle."""
    X = p0 + rng.standard_normal((s.n_particles, p0.size)) * (s.init_spread * scale)
    X[0] = p0
    return X, np.zeros_like(X), evaluate(X)


def _stalled(s: PSOSettings, history: list[float], gen: int, f_init: float) -> str | None:
    """The stop message when the global best ``history[-1]`` improved by no more than ``s.tol``
    (relative) in the last ``s.patience`` generations (``f_init`` before the first), else None."""
    if not s.patience <= gen < s.n_generations:
        return None
    gbest_f = history[-1]
    ref = history[gen - 1 - s.patience] if gen > s.patience else f_init
    progressed = (ref - gbest_f > s.tol * abs(ref)) if math.isfinite(ref) else math.isfinite(gbest_f)
    if progressed:
        return None
    return f"stalled: no relative improvement above {s.tol:g} in {s.patience} generations (stopped after {gen})"


__all__ = ["PRESETS", "PSOSettings", "crossover", "keep_better", "mutate", "resolve_settings", "run",
           "segment_mask", "segment_masks", "update_bests", "velocity_update"]
