"""Residual correction ``<base>+rbf``: paper data, simulated cells with it on and off, mapping speed.

(a) The paper's data: every single-height model with and without the correction, fitted on
    Table 1 alone: leave-one-out rms on Table 1 (the plain models by the model choice's exact
    folds; the corrected ones nested: base refitted and hyper-parameters chosen again in every
    fold), and the rms error on Table 2 (looked at only here, never by a fit or a choice); then
    ``calibrate(model="auto")`` with the corrections on and off.
(b) Simulated cells (``eyetohand.simulate.CELLS``, seeds 0..S-1): the automatic choice with the
    corrected candidates on and off, median rms error at 200 fresh noiseless check points, and
    which model was chosen; plus the strong-lens cell at 5 x 5 with ``homography`` and
    ``homography+rbf`` by name (what the correction does when the base cannot express the lens).
(c) Speed: mapping 1e6 pixels through ``Calibration.map`` (homography vs homography+rbf with 16,
    25 and 100 centres) and the time of the automatic choice with and without the corrections.

Writes ``benchmarks/results/correction.md`` and ``correction.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks correction [-- --seeds 5 --repeats 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import eyetohand as eh  # noqa: E402
from eyetohand.fitting import choice as select, crossval
from eyetohand.fitting.pipeline import FitCache, fit_model
from eyetohand.models import CORRECTED_KINDS, MODELS, get_model  # noqa: E402
from eyetohand.simulate import CELLS  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _rms(pred: np.ndarray, xyz: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((pred[:, :2] - xyz[:, :2]) ** 2, axis=1))))


def _loo(kind: str, pairs: eh.PointPairs) -> float:
    """Leave-one-out rms of ``kind`` on ``pairs`` as the model choice computes it."""
    cls = get_model(kind)
    cache = FitCache(pairs)
    mask = np.ones(len(pairs), dtype=bool)
    if kind.endswith("+rbf"):
        err = crossval.corrected_held_out(cls, pairs, mask, mask, 0, cache)[1]
    else:
        folds, _ = crossval.folds_for(len(pairs), 0)
        err = crossval.held_out_errors(cls, pairs, mask, folds, "lsq", 0, start=cache.fit(cls, mask, "lsq"))
    return float(np.sqrt(np.mean(err ** 2)))


def _auto(pairs: eh.PointPairs, on: bool, seed: int = 0) -> tuple[eh.Calibration, float]:
    select.CORRECTION = on
    try:
        t0 = time.perf_counter()
        cal = eh.calibrate(pairs, model="auto", optimizer="lsq", outliers="auto", seed=seed)
        return cal, time.perf_counter() - t0
    finally:
        select.CORRECTION = True


def _t_values(cal: eh.Calibration) -> list[float]:
    """The paired t of every corrected row of the candidates table (from its note)."""
    out = []
    for r in cal.selection.rows if cal.selection else []:
        if r.model.endswith("+rbf") and r.note.startswith("t = "):
            out.append(float(r.note.split()[2]))
    return out


def paper_data() -> dict:
    d = eh.datasets.paper()
    rows = []
    for kind, cls in MODELS.items():
        if cls.multi_height or kind == "paper":
            continue
        for k in (kind, kind + "+rbf"):
            m = fit_model(d.calibration, k, "lsq").model
            c = m.state.get("correction", {})
            rows.append({"model": k, "loo_table1": _loo(k, d.calibration),
                         "table2": _rms(m(d.check.uv), d.check.xyz),
                         "epsilon": c.get("epsilon"), "smoothing": c.get("smoothing"), "dof": c.get("dof")})
        print(f"  {rows[-2]['model']:12s} LOO {rows[-2]['loo_table1']:.4f} T2 {rows[-2]['table2']:.4f} | "
              f"+rbf LOO {rows[-1]['loo_table1']:.4f} T2 {rows[-1]['table2']:.4f}", flush=True)
    auto = {}
    for on in (False, True):
        cal, t = _auto(d.calibration, on)
        auto["on" if on else "off"] = {"chosen": cal.model.kind, "table2": _rms(cal.map(d.check.uv), d.check.xyz),
                                       "cv_rms": cal.selection.chosen_row().cv_rms, "seconds": t,
                                       "table": cal.selection.format_table()}
    return {"rows": rows, "auto": auto}


def cells(seeds: int) -> dict:
    out = {}
    for name, make in CELLS.items():
        cell = make()
        rec = {"off": [], "on": [], "chosen_on": [], "t_off": [], "t_on": []}
        for seed in range(seeds):
            pairs, _ = cell.calibration_pairs(seed=seed)
            chk = cell.check_pairs(200, seed=10_000 + seed)
            for on in (False, True):
                cal, t = _auto(pairs, on, seed)
                z = chk.z if cal.model.multi_height else None
                rec["on" if on else "off"].append(_rms(cal.map(chk.uv, z), chk.xyz))
                rec["t_on" if on else "t_off"].append(t)
                if on:
                    rec["chosen_on"].append(cal.model.kind)
                    rec.setdefault("t", []).extend(_t_values(cal))
        s = {"n_pairs": len(pairs), "units": cell.units, "off": statistics.median(rec["off"]),
             "on": statistics.median(rec["on"]), "worst_seed_ratio": max(a / b for a, b in zip(rec["on"], rec["off"])),
             "chosen_on": rec["chosen_on"], "seconds_off": statistics.median(rec["t_off"]),
             "seconds_on": statistics.median(rec["t_on"]), "per_seed_on": rec["on"], "per_seed_off": rec["off"],
             "max_t": max(rec.get("t", []), default=None), "n_t": len(rec.get("t", []))}
        out[name] = s
        print(f"  {name:12s} off {s['off']:.4g} on {s['on']:.4g} worst {s['worst_seed_ratio']:.3f} "
              f"{s['seconds_off']:.2f}s/{s['seconds_on']:.2f}s {rec['chosen_on']}", flush=True)
    lens = []
    cell = CELLS["wide-angle"]()
    for seed in range(seeds):
        pairs, _ = cell.calibration_pairs(seed=seed)
        chk = cell.check_pairs(400, seed=500 + seed)
        lens.append({k: _rms(fit_model(pairs, k).model(chk.uv), chk.xyz) for k in ("homography", "homography+rbf")})
    out["_strong_lens_by_name"] = lens
    return out


def speed(repeats: int) -> dict:
    rng = np.random.default_rng(0)
    cell = CELLS["wide-angle"]()
    uv = rng.uniform([0, 0], [cell.camera.width - 1, cell.camera.height - 1], (1_000_000, 2))
    out = {}
    for grid in ((4, 4), (5, 5), (10, 10)):
        pairs, _ = cell.calibration_pairs(grid=grid, seed=0)
        for kind in ("homography", "homography+rbf"):
            m = fit_model(pairs, kind, "lsq").model
            cal = eh.Calibration(model=m, pairs=pairs, optimizer={"name": "lsq"}, metrics={})
            cal.map(uv[:1000])
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                cal.map(uv)
                ts.append(time.perf_counter() - t0)
            t = statistics.median(ts)
            out[f"{kind} ({len(pairs)} pairs)"] = {"seconds_1e6": t, "points_per_s": 1e6 / t}
            print(f"  {kind:16s} {len(pairs):4d} pairs: 1e6 points in {t * 1e3:.1f} ms", flush=True)
    return out


def _f(v, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def write(res: dict, argv: list[str]) -> str:
    p = res["paper"]
    L = ["# Residual correction (`<base>+rbf`)", "",
         f"Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks correction{' -- ' + ' '.join(argv) if argv else ''}`"
         f" (eyetohand {eh.__version__}, {res['seconds']:.0f} s).", "",
         "## (a) The paper's data (fitted on Table 1 only; Table 2 looked at here only)", "",
         "| model | LOO rms on Table 1 (mm) | rms on Table 2 (mm) | eps | lambda | dof |", "|---|---|---|---|---|---|"]
    for r in p["rows"]:
        L.append(f"| {r['model']} | {r['loo_table1']:.4f} | {r['table2']:.4f} | {_f(r['epsilon'], 3)} | "
                 f"{_f(r['smoothing'], 3)} | {_f(r['dof'], 3)} |")
    L += ["", "LOO of a `+rbf` row is nested: in every fold the base is refitted and eps, lambda are chosen "
          "again by the closed-form leave-one-out on the 15 training pairs.", ""]
    for key in ("off", "on"):
        a = p["auto"][key]
        L += [f"`calibrate(model=\"auto\")`, corrections {key}: chose **{a['chosen']}**, CV rms {a['cv_rms']:.4f} mm, "
              f"Table 2 rms **{a['table2']:.4f} mm** ({a['seconds']:.2f} s)", "", "```", a["table"], "```", ""]
    L += ["## (b) Simulated cells: automatic choice with the corrected candidates off and on", "",
          f"Median over seeds 0-{res['seeds'] - 1} of the rms error at 200 noiseless check points (robot units).", "",
          "| cell | pairs | off | on | on / off | worst seed on / off | chosen (on) | largest t (rows) | choice time off / on (s) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, s in res["cells"].items():
        if name.startswith("_"):
            continue
        chosen = ", ".join(sorted(set(s["chosen_on"])))
        L.append(f"| {name} | {s['n_pairs']} | {s['off']:.4g} | {s['on']:.4g} | {s['on'] / s['off']:.3f} | "
                 f"{s['worst_seed_ratio']:.3f} | {chosen} | {_f(s['max_t'], 3)} ({s['n_t']}) | "
                 f"{s['seconds_off']:.2f} / {s['seconds_on']:.2f} |")
    lens = res["cells"]["_strong_lens_by_name"]
    L += ["", "Strong lens (`wide-angle`, 25 pairs) by name, rms at 400 check points (mm): " + "; ".join(
        f"seed {i}: homography {r['homography']:.3f}, homography+rbf {r['homography+rbf']:.3f} "
        f"({r['homography'] / r['homography+rbf']:.1f}x)" for i, r in enumerate(lens)), "",
        "## (c) Mapping 1e6 pixels (`Calibration.map`, one core)", "", "| model | seconds | points/s |", "|---|---|---|"]
    for k, v in res["speed"].items():
        L.append(f"| {k} | {v['seconds_1e6']:.3f} | {v['points_per_s']:.3g} |")
    return "\n".join(L) + "\n"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="bench_correction")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    res: dict = {"seeds": args.seeds, "corrected_kinds": CORRECTED_KINDS}
    print("(a) paper data", flush=True)
    res["paper"] = paper_data()
    print("(b) cells", flush=True)
    res["cells"] = cells(args.seeds)
    print("(c) speed", flush=True)
    res["speed"] = speed(args.repeats)
    res["seconds"] = time.perf_counter() - t0
    RESULTS.mkdir(exist_ok=True)
    md = write(res, argv)
    (RESULTS / "correction.md").write_text(md)
    (RESULTS / "correction.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
