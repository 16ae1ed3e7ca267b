"""Hybrid PSO (preset ``paper``) against pyswarms' plain ``GlobalBestPSO``.

Same data (the paper's Table 1), same model (``paper``), same objective
(eq. (16), :func:`eyetohand.optimize.objective.fitness`, batched over the
population), same population, iterations, ``c1``, ``c2``, ``w``, same initial
positions (pyswarms' ``init_pos``) and zero initial velocities, in one
process; median over seeds.  Writes ``benchmarks/results/pso.md`` and
``pso.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pso [-- --seeds 7]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _pyswarms_run(model, pairs, X0: np.ndarray, s, seed: int) -> tuple[float, float, int, np.ndarray]:
    """One pyswarms GlobalBestPSO run; returns (seconds, best fitness, population calls, best position)."""
    import pyswarms as ps
    from eyetohand.optimize.objective import fitness

    calls = 0

    def cost(P: np.ndarray) -> np.ndarray:            # (n_particles, D) -> (n_particles,)
        nonlocal calls
        calls += 1
        with np.errstate(all="ignore"):
            return fitness(model, P, pairs)

    np.random.seed(seed)                               # pyswarms draws r1, r2 from the global RNG
    t0 = time.perf_counter()
    opt = ps.single.GlobalBestPSO(n_particles=s.n_particles, dimensions=X0.shape[1],
                                  options={"c1": s.c1, "c2": s.c2, "w": s.w}, init_pos=X0.copy())
    opt.swarm.velocity = np.zeros_like(X0)             # as ours; pyswarms would draw U[0, 1)
    best, pos = opt.optimize(cost, iters=s.n_generations, verbose=False)
    return time.perf_counter() - t0, float(best), calls, np.asarray(pos)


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
    ap.add_argument("--repeat-eval", type=int, default=2000, help="population calls timed for the per-evaluation cost")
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
    variants = {   # label -> settings of eyetohand's pso
        "hybrid, preset paper (150 generations)": {"preset": "paper"},
        "hybrid, preset paper + stall stop (tol 1e-9, patience 30)": {"preset": "paper", "tol": 1e-9, "patience": 30},
        "hybrid, preset scaled (own initial spread, stall stop)": {"preset": "scaled"},
    }

    # warm-up (imports, caches) of both
    _ours_run(model, pairs, {"preset": "paper", "n_generations": 5}, 0)
    _pyswarms_run(model, pairs, _initial_positions(model, pairs, s, 0), type(s)(n_generations=5), 0)

    rows = []
    for seed in range(args.seeds):
        X0 = _initial_positions(model, pairs, s, seed)
        row: dict = {"seed": seed}
        order = ["pyswarms"] + list(variants)
        if seed % 2:                  # alternate the order so no side always runs on a warmer machine
            order.reverse()
        for label in order:
            if label == "pyswarms":
                t, f, calls, _ = _pyswarms_run(model, pairs, X0, s, seed)
                row["pyswarms"] = {"s": t, "fitness": f, "particle_evals": calls * s.n_particles,
                                   "generations": s.n_generations}
            else:
                t, res = _ours_run(model, pairs, variants[label], seed)
                row[label] = {"s": t, "fitness": res.fitness, "particle_evals": res.nfev,
                              "generations": len(res.history)}
        for label in variants:
            row[label]["ratio"] = row[label]["s"] / row["pyswarms"]["s"]
        rows.append(row)
        print(f"seed {seed}: " + ", ".join(f"{k} {v['s'] * 1e3:.1f} ms" for k, v in row.items() if k != "seed"),
              flush=True)

    # cost of one population call of the objective (K = 200 particles, 16 pairs)
    rng = np.random.default_rng(0)
    P = model.params + rng.standard_normal((s.n_particles, model.n_params)) * 1e-3 * model.param_scale(pairs)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(args.repeat_eval // 5):
            fitness(model, P, pairs)
        times.append((time.perf_counter() - t0) / (args.repeat_eval // 5))
    t_call = statistics.median(times)

    def med(label: str, key: str) -> float:
        return float(statistics.median(r[label][key] for r in rows))

    labels = ["pyswarms"] + list(variants)
    summary = {lab: {k: med(lab, k) for k in ("s", "fitness", "particle_evals", "generations")} for lab in labels}
    for lab in variants:
        summary[lab]["ratio"] = med(lab, "ratio")
    for lab in labels:
        summary[lab]["s_per_particle_eval"] = summary[lab]["s"] / summary[lab]["particle_evals"]
    out = {
        "benchmark": "pso",
        "problem": "paper model (12 parameters), Table 1 (16 pairs), fitness eq. (16)",
        "settings": {"n_particles": s.n_particles, "n_generations": s.n_generations,
                     "c1": s.c1, "c2": s.c2, "w": s.w, "init_spread": s.init_spread},
        "variants": variants,
        "seeds": args.seeds,
        "median": summary,
        "objective": {"population_call_s": t_call, "per_particle_evaluation_s": t_call / s.n_particles,
                      "population_size": s.n_particles},
        "runs": rows,
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "pyswarms": pyswarms.__version__, "machine": platform.machine(),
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
        f"the same batched objective, one process. Median of {args.seeds} seeds.",
        "",
        "| run | whole run | ratio to pyswarms | generations | particle evaluations | per particle evaluation "
        "| final fitness |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for lab in labels:
        m = summary[lab]
        ratio = f"{m['ratio']:.2f}" if "ratio" in m else "1"
        lines.append(f"| {lab if lab != 'pyswarms' else 'pyswarms GlobalBestPSO'} | {m['s'] * 1e3:.1f} ms | {ratio} "
                     f"| {m['generations']:.0f} | {m['particle_evals']:.0f} | {m['s_per_particle_eval'] * 1e6:.2f} us "
                     f"| {m['fitness']:.10f} |")
    lines += [
        "",
        f"Objective alone: one population call ({s.n_particles} particles x 16 pairs) takes "
        f"{t_call * 1e6:.1f} us, {t_call / s.n_particles * 1e9:.0f} ns per particle evaluation.",
        "",
        "The hybrid evaluates the population four times per generation (PSO move, crossover with the",
        "personal bests, crossover with the global best, mutation); pyswarms once. The paper preset runs",
        "its 150 generations like the paper; with a stall stop it ends when the global best has not",
        "improved by more than 1e-9 (relative) in 30 generations. The scaled preset starts from another",
        "population (spread per parameter) and is shown for its run time only.",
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
