"""Hybrid PSO (preset ``paper``) against pyswarms' plain ``GlobalBestPSO``, numpy only.

Same data (the paper's Table 1), same model (``paper``), same population (200),
iterations (150), ``c1``, ``c2``, ``w``, same initial positions (pyswarms'
``init_pos``) and zero initial velocities, exactly the same objective callable
(``make_fitness(model, pairs)``, the quadratic form the hybrid uses), in one
process; median over seeds, the order of the runs alternating between seeds.
Compared with pyswarms' whole run, per seed:

* the optimizer alone: ``eyetohand.optimize.OPTIMIZERS["pso"](model, pairs,
  seed=seed, settings={"preset": "paper"})`` (it builds its own objective and
  re-evaluates its bests exactly at the end, both inside the timed part);
* the whole ``eyetohand.calibrate(pairs, model="paper", optimizer="pso",
  seed=seed, settings={"preset": "paper"})`` (fit, outlier check, optimizer,
  diagnostics).

Also measured, to explain the ratios: the cost of one population call of the
objective, and how each run splits into objective calls and everything else
(runs of the same seeds with a timing wrapper around the objective).  Then the
presets' behaviour on the paper's data and the time to reach pyswarms' result
from a bad start.  Writes ``benchmarks/results/pso.md`` and ``pso.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pso [-- --seeds 9]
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
SETTINGS = {"preset": "paper"}
#: the issue's targets, as ratios to pyswarms' whole run (measured here, never asserted in tests)
TARGETS = {"calibrate": 1.0, "calibrate_goal": 0.5, "optimizer": 0.6}


def _pyswarms_run(model, pairs, X0: np.ndarray, s, seed: int, cost=None) -> tuple[float, float, int, np.ndarray]:
    """One pyswarms GlobalBestPSO run on ``cost`` (default: the fast objective the hybrid uses);
    returns (seconds, exact best fitness, population calls, best position).  The objective is
    built outside the timed part (building it costs one QR of a 16 x 3 matrix)."""
    import pyswarms as ps
    from eyetohand.optimize.objective import fitness, make_fitness

    f = cost if cost is not None else make_fitness(model, pairs)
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


def _initial_positions(model, s, seed: int) -> np.ndarray:
    # the same draw as eyetohand's pso: its rng's first call
    rng = np.random.default_rng(seed)
    X = model.params + rng.standard_normal((s.n_particles, model.n_params)) * s.init_spread
    X[0] = model.params
    return X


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


def split(model, pairs, seeds: int) -> dict:
    """How a run splits into objective calls and the rest, for the hybrid (its generation loop,
    ``pso._evolve``, preset paper) and pyswarms, median over seeds: the objective is wrapped in a
    timer (the timer's own cost, about 0.1 us a call, counts as objective time)."""
    from eyetohand.optimize import pso
    from eyetohand.optimize.objective import make_fitness
    s = pso.PRESETS["paper"]
    f = make_fitness(model, pairs)
    spent = [0.0, 0]

    def timed(P: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        out = f(P)
        spent[0] += time.perf_counter() - t0
        spent[1] += 1
        return out

    out = {"hybrid": [], "pyswarms": []}
    for seed in range(seeds):
        for who in (("hybrid", "pyswarms") if seed % 2 == 0 else ("pyswarms", "hybrid")):
            spent[0], spent[1] = 0.0, 0
            if who == "hybrid":
                t0 = time.perf_counter()
                with np.errstate(all="ignore"):
                    pso._evolve(s, np.random.default_rng(seed), model.params, np.ones(model.n_params), timed, None)
                total = time.perf_counter() - t0
            else:
                total = _pyswarms_run(model, pairs, _initial_positions(model, s, seed), s, seed, cost=timed)[0]
            out[who].append((total, spent[0], spent[1]))
    g = s.n_generations
    res = {}
    for who, runs in out.items():
        total = statistics.median(r[0] for r in runs)
        obj = statistics.median(r[1] for r in runs)
        calls = runs[0][2]
        res[who] = {"s": total, "objective_s": obj, "rest_s": total - obj, "population_calls": calls,
                    "objective_per_call_s": obj / calls, "rest_per_generation_s": (total - obj) / g}
    return res


def preset_behaviour(model, pairs, check, seeds: int) -> list[dict]:
    """Paper vs scaled preset on the paper's data: from the linear solution and from a bad start
    (every parameter moved by one param_scale in a seeded random direction, about 15 mm of fitness)."""
    from eyetohand.optimize import OPTIMIZERS
    from eyetohand.optimize.objective import fitness
    from eyetohand.optimize.pso import PRESETS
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
        ps = PRESETS["paper"]
        for seed in range(seeds):
            t, f, _, pos = _pyswarms_run(start, pairs, _initial_positions(start, ps, seed), ps, seed)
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
        t_ps, f_ps, _, _ = _pyswarms_run(start, pairs, _initial_positions(start, s, seed), s, seed)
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
    ap.add_argument("--seeds", type=int, default=9, help="number of seeds (median over them; default 9)")
    ap.add_argument("--repeat-eval", type=int, default=4500, help="population calls timed for the per-call cost")
    args = ap.parse_args(argv or [])
    logging.getLogger("pyswarms").setLevel(logging.WARNING)

    import pyswarms
    import eyetohand
    from eyetohand.data import datasets
    from eyetohand.models.paper import PaperModel
    from eyetohand.optimize import OPTIMIZERS
    from eyetohand.optimize.objective import fitness, make_fitness
    from eyetohand.optimize.pso import PRESETS

    pairs = datasets.paper().calibration
    model = PaperModel.fit(pairs)
    s = PRESETS["paper"]
    run = OPTIMIZERS["pso"]

    def ours(seed: int, settings: dict) -> tuple[float, dict]:
        t0 = time.perf_counter()
        res = run(model, pairs, seed=seed, settings=settings)
        dt = time.perf_counter() - t0
        return dt, {"fitness": res.fitness, "generations": len(res.history), "particle_evals": res.nfev}

    def calibrate(seed: int) -> tuple[float, dict]:
        t0 = time.perf_counter()
        cal = eyetohand.calibrate(pairs, model="paper", optimizer="pso", seed=seed, settings=SETTINGS)
        dt = time.perf_counter() - t0
        return dt, {"fitness": float(fitness(cal.model, cal.model.params, pairs))}

    def theirs(seed: int) -> tuple[float, dict]:
        t, f, calls, _ = _pyswarms_run(model, pairs, _initial_positions(model, s, seed), s, seed)
        return t, {"fitness": f, "generations": s.n_generations, "particle_evals": calls * s.n_particles}

    # label -> what runs; "ratio" rows are divided by pyswarms' time in the same seed
    runs = {
        "pyswarms GlobalBestPSO (whole run)": theirs,
        "hybrid optimizer alone, preset paper (150 generations)": lambda seed: ours(seed, SETTINGS),
        "eyetohand.calibrate(model=paper, optimizer=pso, preset paper), whole call": calibrate,
        "hybrid optimizer alone, preset paper + stall stop (tol 1e-9, patience 30)":
            lambda seed: ours(seed, {"preset": "paper", "tol": 1e-9, "patience": 30}),
        "hybrid optimizer alone, preset scaled (own initial spread, stall stop)":
            lambda seed: ours(seed, {"preset": "scaled"}),
    }
    ref, opt_label, cal_label = list(runs)[:3]
    for fn in runs.values():                           # warm-up: imports, caches
        fn(0)

    rows = []
    for seed in range(args.seeds):
        order = list(runs) if seed % 2 == 0 else list(runs)[::-1]
        row: dict = {"seed": seed}
        for label in order:
            t, info = runs[label](seed)
            row[label] = {"s": t, **info}
        for label in runs:
            row[label]["ratio"] = row[label]["s"] / row[ref]["s"]
        rows.append(row)
        print(f"seed {seed}: pyswarms {row[ref]['s'] * 1e3:.1f} ms, optimizer {row[opt_label]['s'] * 1e3:.1f} ms "
              f"({row[opt_label]['ratio']:.2f}x), calibrate {row[cal_label]['s'] * 1e3:.1f} ms "
              f"({row[cal_label]['ratio']:.2f}x)", flush=True)

    def med(label: str, key: str) -> float:
        return float(statistics.median(r[label][key] for r in rows))

    summary = {lab: {k: med(lab, k) for k in rows[0][lab]} for lab in runs}
    ratio_opt, ratio_cal = summary[opt_label]["ratio"], summary[cal_label]["ratio"]

    # one population call of the objective (K = 200 particles, 16 pairs), and the split of the runs
    rng = np.random.default_rng(0)
    P = model.params + rng.standard_normal((s.n_particles, model.n_params)) * 1e-3 * model.param_scale(pairs)
    t_call = _per_call(make_fitness(model, pairs), P, args.repeat_eval)
    parts = split(model, pairs, args.seeds)

    out = {
        "benchmark": "pso",
        "problem": "paper model (12 parameters), Table 1 (16 pairs), fitness eq. (16)",
        "settings": {"n_particles": s.n_particles, "n_generations": s.n_generations,
                     "c1": s.c1, "c2": s.c2, "w": s.w, "init_spread": s.init_spread},
        "seeds": args.seeds,
        "targets": TARGETS,
        "median": summary,
        "ratio_optimizer": ratio_opt,
        "ratio_calibrate": ratio_cal,
        "optimizer_target_met": bool(ratio_opt <= TARGETS["optimizer"]),
        "calibrate_target_met": bool(ratio_cal <= TARGETS["calibrate"]),
        "objective_population_call_s": t_call,
        "population_size": s.n_particles,
        "split": parts,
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

    def verdict(ratio: float, target: float) -> str:
        if ratio <= target:
            return f"met ({ratio:.2f}x <= {target:g}x)"
        return f"not met: {ratio:.2f}x, {ratio / target:.2f} times the target {target:g}x"

    g = s.n_generations
    h, p = parts["hybrid"], parts["pyswarms"]
    lines = [
        "# Hybrid PSO vs pyswarms GlobalBestPSO",
        "",
        "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pso`",
        "",
        f"Problem: {out['problem']}. Both: {s.n_particles} particles, {s.n_generations} iterations, "
        f"c1 = c2 = {s.c1}, w = {s.w}, the same initial positions (normal around the linear solution, "
        f"std {s.init_spread:.4f}, linear solution as particle 0), zero initial velocities, exactly the same "
        "objective callable (`make_fitness(model, pairs)`, the quadratic form of eq. (16)), numpy only, one "
        f"process. Median of {args.seeds} seeds; each ratio is the median over seeds of a time over pyswarms' "
        "time in the same seed (the order of the runs alternates between seeds).",
        "",
        f"* **Optimizer alone** (`OPTIMIZERS[\"pso\"](model, pairs, seed=..., settings={{\"preset\": \"paper\"}})`) "
        f"against pyswarms' whole run: **{ratio_opt:.2f}x** - aim <= {TARGETS['optimizer']:g}x: "
        f"{verdict(ratio_opt, TARGETS['optimizer'])}.",
        f"* **Whole `eyetohand.calibrate(pairs, model=\"paper\", optimizer=\"pso\", settings={{\"preset\": "
        f"\"paper\"}})`** against pyswarms' whole run: **{ratio_cal:.2f}x** - target <= {TARGETS['calibrate']:g}x "
        f"(goal {TARGETS['calibrate_goal']:g}x): {verdict(ratio_cal, TARGETS['calibrate'])}.",
        "",
        "| run | median time | ratio to pyswarms | generations | particle evaluations | final fitness (exact) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for lab in runs:
        m = summary[lab]
        gens = f"{m['generations']:.0f}" if "generations" in m else "-"
        evals = f"{m['particle_evals']:.0f}" if "particle_evals" in m else "-"
        lines.append(f"| {lab} | {m['s'] * 1e3:.1f} ms | {m['ratio']:.2f} | {gens} | {evals} | {m['fitness']:.10f} |")
    lines += [
        "",
        f"Where the time goes (same seeds, the objective wrapped in a timer; the hybrid's generation loop "
        f"`pso._evolve` without the final exact re-evaluation). One population call of the objective on a "
        f"fixed population ({s.n_particles} particles x 16 pairs, median of {args.repeat_eval} calls): "
        f"{t_call * 1e6:.1f} us.",
        "",
        "| | whole run | objective calls | per call (in the run) | rest | rest per generation |",
        "| --- | --- | --- | --- | --- | --- |",
        f"| hybrid, preset paper | {h['s'] * 1e3:.1f} ms | {h['population_calls']} calls, "
        f"{h['objective_s'] * 1e3:.1f} ms | {h['objective_per_call_s'] * 1e6:.1f} us | {h['rest_s'] * 1e3:.1f} ms "
        f"| {h['rest_per_generation_s'] * 1e6:.0f} us |",
        f"| pyswarms GlobalBestPSO | {p['s'] * 1e3:.1f} ms | {p['population_calls']} calls, "
        f"{p['objective_s'] * 1e3:.1f} ms | {p['objective_per_call_s'] * 1e6:.1f} us | {p['rest_s'] * 1e3:.1f} ms "
        f"| {p['rest_per_generation_s'] * 1e6:.0f} us |",
        "",
        f"The hybrid evaluates the population four times per generation (PSO move, crossover with the personal "
        f"bests, crossover with the global best, mutation), pyswarms once: with the objective alone the hybrid's "
        f"{g} generations cost {h['objective_s'] * 1e3:.1f} ms, "
        f"{h['objective_s'] / p['s']:.2f}x pyswarms' whole run. \"Rest\" is everything else: the random numbers "
        "(pyswarms: two `np.random.uniform` draws per iteration; the hybrid: 5400 uniform and about 750 normal "
        "numbers per generation), the steps of eq. (14)-(15) and IV.B on (200, 12) arrays, bookkeeping (pyswarms: "
        "its reporter and history).",
        "",
        "The paper preset runs its 150 generations like the paper; with a stall stop it ends when the global "
        "best has not improved by more than 1e-9 (relative) in 30 generations. The scaled preset starts from "
        "another population (spread per parameter) and is shown for its run time only. The optimizer's times "
        "include building its objective and its final exact (direct) re-evaluation of the start and of every "
        "global best it had; the final fitness of pyswarms is its best position's exact (direct) fitness.",
        "",
        "Per seed (ms):",
        "",
        "| seed | " + " | ".join(runs) + " |",
        "| --- |" + " --- |" * len(runs),
    ]
    for r in rows:
        lines.append(f"| {r['seed']} | " + " | ".join(f"{r[lab]['s'] * 1e3:.1f}" for lab in runs) + " |")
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
        gm, t = m["hybrid_generations_to_match"], m["hybrid_s_to_match"]
        lines.append(f"| {m['seed']} | {m['pyswarms_s'] * 1e3:.1f} ms | {m['pyswarms_fitness']:.4f} "
                     f"| {gm if gm is not None else 'not reached'} | {t * 1e3 if t is not None else float('nan'):.1f} ms "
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
              f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, numba not used.", ""]
    (RESULTS / "pso.md").write_text("\n".join(lines))
    print(f"median: optimizer {summary[opt_label]['s'] * 1e3:.1f} ms ({ratio_opt:.2f}x), calibrate "
          f"{summary[cal_label]['s'] * 1e3:.1f} ms ({ratio_cal:.2f}x), pyswarms {summary[ref]['s'] * 1e3:.1f} ms; "
          f"wrote {RESULTS / 'pso.md'}")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
