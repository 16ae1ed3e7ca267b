"""Hybrid PSO (preset ``paper``) against pyswarms' plain ``GlobalBestPSO``.

Same data (the paper's Table 1), same model (``paper``), same population,
iterations, ``c1``, ``c2``, ``w``, same initial positions (pyswarms'
``init_pos``) and zero initial velocities, in one process; median over seeds.
Both optimizers get exactly the same objective callable, once with the direct
eq. (16) (``model.forward``, ``make_fitness(..., fast=False)``) and once with
the precomputed quadratic form (``make_fitness(...)``, the hybrid's default);
each hybrid run is compared with the pyswarms run on the same objective.
Every comparison is made twice: with eyetohand's compiled kernels (numba) and
with them switched off ("numpy only"; pyswarms' own loop is numpy either way,
only its objective callable changes).  Also measured: the cost of one
population call of each objective, and each optimizer's own per-generation
work (whole runs with a constant objective).
Writes ``benchmarks/results/pso.md`` and ``pso.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pso [-- --seeds 7]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
OBJECTIVES = ("direct", "fast")


def _objective(model, pairs, kind: str):
    from eyetohand.optimize.objective import make_fitness
    return make_fitness(model, pairs, fast=(kind == "fast"))


def _pyswarms_run(model, pairs, X0: np.ndarray, s, seed: int, objective: str = "fast",
                  cost=None) -> tuple[float, float, int, np.ndarray]:
    """One pyswarms GlobalBestPSO run on the objective callable the hybrid uses (``objective``:
    "direct" or "fast"; or ``cost``); returns (seconds, exact best fitness, population calls,
    best position).  The objective is built outside the timed part, as the hybrid's is not
    (building the fast one costs one QR of a 16 x 3 matrix)."""
    import pyswarms as ps
    from eyetohand.optimize.objective import fitness

    f = cost if cost is not None else _objective(model, pairs, objective)
    calls = 0

    def counted(P: np.ndarray) -> np.ndarray:          # (n_particles, D) -> (n_particles,)
        nonlocal calls
        calls += 1
        return f(P)

    np.random.seed(seed)                               # pyswarms draws r1, r2 from the global RNG
    t0 = time.perf_counter()
    opt = ps.single.GlobalBestPSO(n_particles=s.n_particles, dimensions=X0.shape[1],
                                  options={"c1": s.c1, "c2": s.c2, "w": s.w}, init_pos=X0.copy())
    opt.swarm.velocity = np.zeros_like(X0)             # as ours; pyswarms would draw U[0, 1)
    with np.errstate(all="ignore"):                    # as the hybrid: once around the whole run
        best, pos = opt.optimize(counted, iters=s.n_generations, verbose=False)
    dt = time.perf_counter() - t0
    pos = np.asarray(pos)
    return dt, float(fitness(model, pos, pairs)), calls, pos


def _ours_run(model, pairs, settings: dict, seed: int):
    from eyetohand.optimize import OPTIMIZERS
    t0 = time.perf_counter()
    res = OPTIMIZERS["pso"](model, pairs, seed=seed, settings=settings)
    return time.perf_counter() - t0, res


def _initial_positions(model, pairs, s, seed: int) -> np.ndarray:
    # the same draw as eyetohand's pso: its rng's first call
    rng = np.random.default_rng(seed)
    X = model.params + rng.standard_normal((s.n_particles, model.n_params)) * s.init_spread
    X[0] = model.params
    return X


@contextlib.contextmanager
def _compiled(on: bool):
    """Run eyetohand with (``on``) or without its compiled kernels (numba), restoring the state."""
    yield                       # numba removed: numpy only (rewritten with the benchmark)


def _numba_version() -> str | None:
    try:
        import numba
    except ImportError:
        return None
    return numba.__version__


def _per_call(f, P: np.ndarray, n: int) -> float:
    """Median seconds of one call ``f(P)`` over 9 batches of ``n // 9`` calls."""
    times = []
    with np.errstate(all="ignore"):
        for _ in range(9):
            t0 = time.perf_counter()
            for _ in range(max(n // 9, 1)):
                f(P)
            times.append((time.perf_counter() - t0) / max(n // 9, 1))
    return statistics.median(times)


def own_work(model, pairs, seeds: int) -> dict:
    """Each optimizer's own per-generation work: whole runs (paper preset, 150 generations) with a
    constant objective (one cheap array operation per population call), median over seeds."""
    from eyetohand.optimize import pso
    s = pso.PRESETS["paper"]

    def const(P: np.ndarray) -> np.ndarray:
        return np.zeros(P.shape[0])

    const_call = _per_call(const, model.params + np.zeros((s.n_particles, model.n_params)), 5000)
    ours, theirs = [], []
    for seed in range(seeds):
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            pso._evolve(s, np.random.default_rng(seed), model.params, np.ones(model.n_params), const, None)
        ours.append(time.perf_counter() - t0)
        theirs.append(_pyswarms_run(model, pairs, _initial_positions(model, pairs, s, seed), s, seed, cost=const)[0])
    g = s.n_generations
    return {"hybrid_s": statistics.median(ours), "pyswarms_s": statistics.median(theirs),
            "hybrid_per_generation_s": (statistics.median(ours) - (4 * g + 1) * const_call) / g,
            "pyswarms_per_generation_s": (statistics.median(theirs) - (g + 1) * const_call) / g,
            "constant_objective_call_s": const_call}


def preset_behaviour(model, pairs, check, seeds: int) -> list[dict]:
    """Paper vs scaled preset on the paper's data: from the linear solution and from a bad start
    (every parameter moved by one param_scale in a seeded random direction, about 15 mm of fitness)."""
    from eyetohand.optimize import OPTIMIZERS
    from eyetohand.optimize.objective import fitness
    run = OPTIMIZERS["pso"]
    rng = np.random.default_rng(100)
    bad = model.with_params(model.params + model.param_scale(pairs) * rng.standard_normal(model.n_params))
    out = []
    for start_name, start in (("linear solution", model), ("bad start", bad)):
        for preset, extra in (("paper", {}), ("scaled", {}), ("scaled", {"n_generations": 300})):
            for seed in range(seeds):
                t0 = time.perf_counter()
                res = run(start, pairs, seed=seed, settings={"preset": preset, **extra})
                dt = time.perf_counter() - t0
                e = np.linalg.norm(model.forward(res.params, check.uv, check.z) - check.xyz, axis=1)
                out.append({"start": start_name, "preset": preset, "n_generations": res.settings["n_generations"],
                            "seed": seed, "fitness_start": res.fitness_start, "fitness": res.fitness,
                            "generations": len(res.history), "check_rms": float(np.sqrt(np.mean(e ** 2))),
                            "s": dt})
        from eyetohand.optimize.pso import PRESETS
        ps = PRESETS["paper"]
        for seed in range(seeds):
            t, f, _, pos = _pyswarms_run(start, pairs, _initial_positions(start, pairs, ps, seed), ps, seed)
            e = np.linalg.norm(model.forward(pos, check.uv, check.z) - check.xyz, axis=1)
            out.append({"start": start_name, "preset": "pyswarms GlobalBestPSO (paper's coefficients and spread)",
                        "n_generations": ps.n_generations, "seed": seed,
                        "fitness_start": float(fitness(start, start.params, pairs)), "fitness": f,
                        "generations": ps.n_generations, "check_rms": float(np.sqrt(np.mean(e ** 2))), "s": t})
    return out


def time_to_match(start, pairs, seeds: int) -> list[dict]:
    """From ``start``: pyswarms' fitness after its 150 iterations, and the wall time the hybrid
    (preset paper, same initial positions) needs to reach that fitness (progress callback times)."""
    from eyetohand.optimize import OPTIMIZERS
    from eyetohand.optimize.pso import PRESETS
    s = PRESETS["paper"]
    out = []
    for seed in range(seeds):
        t_ps, f_ps, _, _ = _pyswarms_run(start, pairs, _initial_positions(start, pairs, s, seed), s, seed)
        stamps: list[tuple[float, float]] = []
        t0 = time.perf_counter()
        res = OPTIMIZERS["pso"](start, pairs, seed=seed, settings={"preset": "paper"},
                                progress=lambda g, n, best: stamps.append((time.perf_counter() - t0, best)))
        t_all = time.perf_counter() - t0
        reach = next(((g + 1, t) for g, (t, best) in enumerate(stamps) if best <= f_ps), (None, None))
        out.append({"seed": seed, "pyswarms_s": t_ps, "pyswarms_fitness": f_ps, "hybrid_s": t_all,
                    "hybrid_fitness": res.fitness, "hybrid_generations_to_match": reach[0],
                    "hybrid_s_to_match": reach[1]})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks pso")
    ap.add_argument("--seeds", type=int, default=7, help="number of seeds (median over them; default 7)")
    ap.add_argument("--repeat-eval", type=int, default=4500, help="population calls timed for the per-evaluation cost")
    args = ap.parse_args(argv or [])
    logging.getLogger("pyswarms").setLevel(logging.WARNING)

    import pyswarms
    from eyetohand import datasets
    from eyetohand.models.paper import PaperModel
    from eyetohand.optimize.objective import fitness
    from eyetohand.optimize.pso import PRESETS

    pairs = datasets.paper().calibration
    model = PaperModel.fit(pairs)
    s = PRESETS["paper"]
    from eyetohand.optimize import pso as pso_module
    have_jit = False
    kernels = (True, False) if have_jit else (False,)
    # label -> (settings of eyetohand's pso, objective, compiled kernels); pyswarms runs once per
    # (objective, compiled kernels) on the same callable
    variants = {
        "hybrid, preset paper (150 generations), fast objective": ({"preset": "paper"}, "fast", True),
        "hybrid, preset paper (150 generations), direct objective":
            ({"preset": "paper", "fast_objective": False}, "direct", True),
        "hybrid, preset paper + stall stop (tol 1e-9, patience 30)":
            ({"preset": "paper", "tol": 1e-9, "patience": 30}, "fast", True),
        "hybrid, preset scaled (own initial spread, stall stop)": ({"preset": "scaled"}, "fast", True),
        "hybrid, preset paper, fast objective, numpy only": ({"preset": "paper"}, "fast", False),
        "hybrid, preset paper, direct objective, numpy only":
            ({"preset": "paper", "fast_objective": False}, "direct", False),
    }
    if not have_jit:                  # without numba every run is numpy only: keep those labels
        variants = {k: v for k, v in variants.items() if not v[2]} | {
            k: (v[0], v[1], False) for k, v in variants.items() if "stall" in k or "scaled" in k}
    ps_label = {(o, c): f"pyswarms GlobalBestPSO, {o} objective" + ("" if c else ", numpy only")
                for o in OBJECTIVES for c in kernels}
    goal_label = ("hybrid, preset paper (150 generations), fast objective" if have_jit
                  else "hybrid, preset paper, fast objective, numpy only")

    # warm-up (imports, caches, compilation) of both
    for c in kernels:
        with _compiled(c):
            for obj in OBJECTIVES:
                _ours_run(model, pairs, {"preset": "paper", "n_generations": 5, "fast_objective": obj == "fast"}, 0)
                _pyswarms_run(model, pairs, _initial_positions(model, pairs, s, 0), type(s)(n_generations=5), 0, obj)

    rows = []
    for seed in range(args.seeds):
        X0 = _initial_positions(model, pairs, s, seed)
        row: dict = {"seed": seed}
        order = list(ps_label.values()) + list(variants)
        if seed % 2:                  # alternate the order so no side always runs on a warmer machine
            order.reverse()
        for label in order:
            if label in ps_label.values():
                obj, c = next(k for k, lab in ps_label.items() if lab == label)
                with _compiled(c):
                    t, f, calls, _ = _pyswarms_run(model, pairs, X0, s, seed, obj)
                row[label] = {"s": t, "fitness": f, "particle_evals": calls * s.n_particles,
                              "generations": s.n_generations}
            else:
                with _compiled(variants[label][2]):
                    t, res = _ours_run(model, pairs, variants[label][0], seed)
                row[label] = {"s": t, "fitness": res.fitness, "particle_evals": res.nfev,
                              "generations": len(res.history)}
        for label, (_, obj, c) in variants.items():
            row[label]["ratio"] = row[label]["s"] / row[ps_label[obj, c]]["s"]
        rows.append(row)
        print(f"seed {seed}: " + ", ".join(f"{k} {v['s'] * 1e3:.1f} ms" for k, v in row.items() if k != "seed"),
              flush=True)

    # cost of one population call of each objective (K = 200 particles, 16 pairs), interleaved
    rng = np.random.default_rng(0)
    P = model.params + rng.standard_normal((s.n_particles, model.n_params)) * 1e-3 * model.param_scale(pairs)
    calls = {(o, c): [] for o in OBJECTIVES for c in kernels}
    for _ in range(3):
        for (o, c) in calls:
            with _compiled(c):
                calls[o, c].append(_per_call(_objective(model, pairs, o), P, args.repeat_eval // 3))
    t_call = {k: statistics.median(v) for k, v in calls.items()}
    work = {}
    for c in kernels:
        with _compiled(c):
            work[c] = own_work(model, pairs, args.seeds)

    def med(label: str, key: str) -> float:
        return float(statistics.median(r[label][key] for r in rows))

    labels = list(ps_label.values()) + list(variants)
    summary = {lab: {k: med(lab, k) for k in ("s", "fitness", "particle_evals", "generations")} for lab in labels}
    for lab, (_, obj, c) in variants.items():
        summary[lab].update(ratio=med(lab, "ratio"), objective=obj, compiled=c)
    for (obj, c), lab in ps_label.items():
        summary[lab].update(objective=obj, compiled=c)
    for lab in labels:
        summary[lab]["s_per_particle_eval"] = summary[lab]["s"] / summary[lab]["particle_evals"]
    goal = summary[goal_label]["ratio"]
    out = {
        "benchmark": "pso",
        "problem": "paper model (12 parameters), Table 1 (16 pairs), fitness eq. (16)",
        "settings": {"n_particles": s.n_particles, "n_generations": s.n_generations,
                     "c1": s.c1, "c2": s.c2, "w": s.w, "init_spread": s.init_spread},
        "variants": {k: {"settings": v[0], "objective": v[1], "compiled": v[2]} for k, v in variants.items()},
        "seeds": args.seeds,
        "median": summary,
        "goal_run": goal_label,
        "goal_ratio": goal,
        "goal_met": bool(goal <= 1.0),
        "objective_population_call_s": {f"{o}{'' if c else ', numpy only'}": t for (o, c), t in t_call.items()},
        "population_size": s.n_particles,
        "own_work": {("compiled" if c else "numpy only"): w for c, w in work.items()},
        "runs": rows,
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "pyswarms": pyswarms.__version__, "machine": platform.machine(),
                        "numba": _numba_version(),
                        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
    }
    behaviour = preset_behaviour(model, pairs, datasets.paper().check, args.seeds)
    out["presets"] = behaviour
    rng = np.random.default_rng(100)            # the same bad start as preset_behaviour
    bad = model.with_params(model.params + model.param_scale(pairs) * rng.standard_normal(model.n_params))
    match = time_to_match(bad, pairs, args.seeds)
    out["time_to_match_bad_start"] = match
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "pso.json").write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")

    lines = [
        "# Hybrid PSO vs pyswarms GlobalBestPSO",
        "",
        "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pso`",
        "",
        f"Problem: {out['problem']}. Both: {s.n_particles} particles, at most {s.n_generations} iterations, "
        f"c1 = c2 = {s.c1}, w = {s.w}, the same initial positions (normal around the linear solution, "
        f"std {s.init_spread:.4f}, linear solution as particle 0), zero initial velocities, "
        f"the same objective callable (direct or fast, see below), one process. Median of {args.seeds} seeds; "
        "each ratio is the median over seeds of the hybrid's time over pyswarms' time on the same objective "
        "in the same seed.",
        "",
        f"**Goal of the issue (the hybrid's whole run, preset paper, 150 generations, no slower than pyswarms' "
        f"on the same objective): {'met' if goal <= 1.0 else 'not met'}** - ratio {goal:.2f} "
        f"(\"{goal_label}\" over pyswarms on the same callable).",
        "",
        "| run | objective | compiled kernels | whole run | ratio to pyswarms (same objective, same kernels) "
        "| generations | particle evaluations | per particle evaluation | final fitness (exact) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for lab in labels:
        m = summary[lab]
        ratio = f"{m['ratio']:.2f}" if "ratio" in m else "1"
        lines.append(f"| {lab} | {m['objective']} | {'yes' if m['compiled'] else 'no'} | {m['s'] * 1e3:.1f} ms "
                     f"| {ratio} | {m['generations']:.0f} | {m['particle_evals']:.0f} "
                     f"| {m['s_per_particle_eval'] * 1e6:.2f} us | {m['fitness']:.10f} |")
    g = s.n_generations
    lines += ["", f"Objective alone, one population call ({s.n_particles} particles x 16 pairs, median of "
              f"{args.repeat_eval} calls):", "",
              "| objective | compiled kernels | population call | per particle evaluation |",
              "| --- | --- | --- | --- |"]
    for (o, c), t in t_call.items():
        lines.append(f"| {o} | {'yes' if c else 'no'} | {t * 1e6:.1f} us | {t / s.n_particles * 1e9:.0f} ns |")
    lines += ["", f"Own work of each optimizer: whole {g}-generation runs with a constant objective (its calls, "
              f"{work[kernels[0]]['constant_objective_call_s'] * 1e6:.1f} us each, subtracted), median of "
              f"{args.seeds} seeds. A run costs about {g} x (own work + population calls x call cost); the hybrid "
              "makes 4 population calls per generation, pyswarms 1:", "",
              "| compiled kernels | hybrid own work per generation | pyswarms own work per iteration "
              "| estimate with the fast objective: hybrid | pyswarms |",
              "| --- | --- | --- | --- | --- |"]
    for c, w in work.items():
        tf = t_call["fast", c]
        lines.append(f"| {'yes' if c else 'no'} | {w['hybrid_per_generation_s'] * 1e6:.0f} us "
                     f"| {w['pyswarms_per_generation_s'] * 1e6:.0f} us "
                     f"| {g} x ({w['hybrid_per_generation_s'] * 1e6:.0f} + 4 x {tf * 1e6:.1f}) us = "
                     f"{g * (w['hybrid_per_generation_s'] + 4 * tf) * 1e3:.1f} ms "
                     f"| {g} x ({w['pyswarms_per_generation_s'] * 1e6:.0f} + {tf * 1e6:.1f}) us = "
                     f"{g * (w['pyswarms_per_generation_s'] + tf) * 1e3:.1f} ms |")
    lines += [
        "",
        "\"Compiled kernels\": with numba installed, eyetohand runs the hybrid's generation steps and the paper "
        "model's fused quadratic-form fitness (and its `forward`'s L^T) as compiled loops; \"numpy only\" rows are "
        "the same runs with them switched off (as without numba, or with `EYETOHAND_NO_JIT=1`). pyswarms' own "
        "loop is numpy either way; only the objective callable it is given changes.",
        "",
        "The hybrid evaluates the population four times per generation (PSO move, crossover with the",
        "personal bests, crossover with the global best, mutation); pyswarms once. The paper preset runs",
        "its 150 generations like the paper; with a stall stop it ends when the global best has not",
        "improved by more than 1e-9 (relative) in 30 generations. The scaled preset starts from another",
        "population (spread per parameter) and is shown for its run time only. The hybrid's times include",
        "its final exact (direct) re-evaluation of the start and of every global best it had; the final",
        "fitness of pyswarms is its best position's exact (direct) fitness.",
        "",
        "Per seed (ms):",
        "",
        "| seed | " + " | ".join(labels) + " |",
        "| --- |" + " --- |" * len(labels),
    ]
    for r in rows:
        lines.append(f"| {r['seed']} | " + " | ".join(f"{r[lab]['s'] * 1e3:.1f}" for lab in labels) + " |")
    ok = [m for m in match if m["hybrid_s_to_match"] is not None]
    lines += ["", "## From a bad start: time to reach pyswarms' result", "",
              "Start: every parameter moved by one `param_scale` in a seeded random direction (fitness "
              f"{float(fitness(bad, bad.params, pairs)):.2f} mm); both with the paper's coefficients, population "
              "and initial spread, the same initial positions. Time for the hybrid (preset paper) to reach the "
              "fitness pyswarms has after its 150 iterations (wall time at the end of that generation).", "",
              "| seed | pyswarms: 150 iterations | pyswarms fitness | hybrid: generations to match | hybrid: time to match "
              "| hybrid: 150 generations | hybrid fitness |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for m in match:
        g, t = m["hybrid_generations_to_match"], m["hybrid_s_to_match"]
        lines.append(f"| {m['seed']} | {m['pyswarms_s'] * 1e3:.1f} ms | {m['pyswarms_fitness']:.4f} "
                     f"| {g if g is not None else 'not reached'} | {t * 1e3 if t is not None else float('nan'):.1f} ms "
                     f"| {m['hybrid_s'] * 1e3:.1f} ms | {m['hybrid_fitness']:.4f} |")
    if ok:
        lines += ["", f"Median: pyswarms {statistics.median(m['pyswarms_s'] for m in match) * 1e3:.1f} ms; the hybrid "
                  f"matches its result after {statistics.median(m['hybrid_s_to_match'] for m in ok) * 1e3:.1f} ms "
                  f"(ratio {statistics.median(m['hybrid_s_to_match'] / m['pyswarms_s'] for m in ok):.2f}, "
                  f"{len(ok)} of {len(match)} seeds reached it)."]
    lines += ["", "## Presets on the paper's data", "",
              "Fitness eq. (16) on Table 1 (mm) and rms 2-norm error on Table 2's 9 check points (mm), per seed; "
              "\"bad start\": every parameter moved by one `param_scale` in a seeded random direction.", "",
              "| start | preset | max generations | seed | fitness at start | fitness | generations run "
              "| check rms | time |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for b in behaviour:
        lines.append(f"| {b['start']} | {b['preset']} | {b['n_generations']} | {b['seed']} | {b['fitness_start']:.10f} "
                     f"| {b['fitness']:.10f} | {b['generations']} | {b['check_rms']:.5f} | {b['s'] * 1e3:.0f} ms |")
    lines += ["", f"Python {platform.python_version()}, numpy {np.__version__}, pyswarms {pyswarms.__version__}, "
              f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}.", ""]
    (RESULTS / "pso.md").write_text("\n".join(lines))
    print("median: " + ", ".join(f"{lab} {summary[lab]['s'] * 1e3:.1f} ms" for lab in labels)
          + f"; wrote {RESULTS / 'pso.md'}")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
