"""Start-up and the fit pipeline: import time, calibrate() on 16-10000 pairs, beside OpenCV.

Measured in one run, medians over repeats (CPU time of this process, the
steadier number on a shared machine; wall time beside it):

* ``python -c "import eyetohand"`` and ``eyetohand --help`` as fresh processes;
* ``eyetohand.calibrate(pairs)`` with its defaults (model ``auto``, ``lsq``,
  outliers ``auto``) and with ``outliers="none"``, on the paper's Table 1 (16
  pairs) and on simulated ``paper-like`` cells of 25 (5 x 5 grid) and 100 pairs;
  beside it OpenCV's ``cv2.findHomography`` on the same pairs, least squares
  (method 0) and RANSAC: the usual "N-point calibration" recipe, which fits one
  model and reports nothing else;
* ``calibrate`` on 1000 and 10000 random pairs (fresh processes: seconds and
  peak resident memory), and the refusal of more than ``MAX_PAIRS`` pairs.

Writes ``benchmarks/results/pipeline.md`` and ``pipeline.json``.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pipeline [-- --repeats 9]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TARGET_IMPORT = 0.25
TARGET_CALIBRATE_25 = 0.030

_BIG = """
import resource, sys, time
import numpy as np
import eyetohand as eh
from eyetohand.simulate import CELLS
n = int(sys.argv[1])
pairs, _ = CELLS["paper-like"]().calibration_pairs(n=n, seed=0)
t = time.perf_counter()
try:
    cal = eh.calibrate(pairs)
    out = {"model": cal.model.kind, "rms": cal.metrics["rms"], "refused": None}
except eh.EyetohandError as exc:
    out = {"refused": str(exc)}
out["seconds"] = time.perf_counter() - t
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(__import__("json").dumps(out))
"""


def _times(fn, repeats: int) -> tuple[float, float]:
    """Median CPU and wall seconds of ``fn()`` after one warm-up call."""
    from benchmarks.bench_mapping import median_times
    wall, cpu = median_times(fn, repeats)
    return cpu, wall


def _process(cmd: list[str], repeats: int) -> float:
    """Median wall seconds of a fresh process running ``cmd``, after one run that writes the byte-code
    cache (as an installed package has it: PYTHONDONTWRITEBYTECODE, set in some shells, would time
    the compilation of every module instead)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks pipeline", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args(argv)
    import cv2

    import eyetohand as eh
    from eyetohand.calibration import MAX_PAIRS
    from eyetohand.simulate import CELLS

    exe = Path(sys.executable)
    cli = exe.parent / "eyetohand"
    startup = {"import eyetohand": _process([str(exe), "-c", "import eyetohand"], args.repeats),
               "eyetohand --help": _process([str(cli), "--help"], args.repeats),
               "python -c pass": _process([str(exe), "-c", "pass"], args.repeats)}
    print("start-up (s):", {k: round(v, 3) for k, v in startup.items()}, flush=True)

    cell = CELLS["paper-like"]()
    sets = {"paper Table 1 (16)": eh.datasets.paper().calibration,
            "paper-like 5x5 (25)": cell.calibration_pairs(grid=(5, 5), seed=0)[0],
            "paper-like 10x10 (100)": cell.calibration_pairs(grid=(10, 10), seed=0)[0]}
    rows = []
    for name, pairs in sets.items():
        src = pairs.uv.astype(np.float64)
        dst = pairs.xyz[:, :2].astype(np.float64)
        row = {"pairs": name, "n": len(pairs)}
        for label, kw in (("auto", {}), ("auto, outliers none", {"outliers": "none"})):
            cpu, wall = _times(lambda: eh.calibrate(pairs, **kw), args.repeats)
            row[label] = {"cpu": cpu, "wall": wall}
        for label, method in (("cv2.findHomography least squares", 0), ("cv2.findHomography RANSAC", cv2.RANSAC)):
            cpu, wall = _times(lambda: cv2.findHomography(src, dst, method, 0.1), args.repeats * 20)
            row[label] = {"cpu": cpu, "wall": wall}
        cal = eh.calibrate(pairs)
        row["chosen"] = cal.model.kind
        rows.append(row)
        print(name, {k: (round(v["cpu"] * 1e3, 2) if isinstance(v, dict) else v) for k, v in row.items()}, flush=True)

    big = []
    for n in (1000, 10000, 1_000_000):
        if n > MAX_PAIRS:
            pairs = eh.pairs_from_arrays(np.zeros((n, 2)) + np.arange(n)[:, None] * [1.0, 0.5],
                                         np.zeros((n, 3)) + np.arange(n)[:, None] * [0.1, 0.2, 0.0])
            t = time.perf_counter()
            try:
                eh.calibrate(pairs)
                refused = None
            except eh.EyetohandError as exc:
                refused = str(exc)
            big.append({"n": n, "seconds": time.perf_counter() - t, "refused": refused})
        else:
            out = subprocess.run([str(exe), "-c", _BIG, str(n)], check=True, capture_output=True, text=True)
            big.append({"n": n, **json.loads(out.stdout.strip().splitlines()[-1])})
        print(big[-1], flush=True)

    env = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
           "machine": platform.machine(), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "pipeline.json").write_text(json.dumps({"startup": startup, "calibrate": rows, "large": big,
                                                       "env": env}, indent=2) + "\n")
    md = ["# Start-up and the fit pipeline", "",
          "Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks pipeline` "
          f"(medians of {args.repeats} runs; {env}).", "",
          "## Start-up (fresh processes, wall seconds)", "",
          "| command | seconds | target |", "| --- | ---: | ---: |"]
    md += [f"| `{k}` | {v:.3f} | {'' if k.startswith('python -c pass') else f'<= {TARGET_IMPORT}'} |"
           for k, v in startup.items()]
    md += ["", "## calibrate() (CPU milliseconds; wall in brackets)", "",
           "| pairs | chosen | auto (outliers auto) | auto, outliers none | cv2.findHomography LS | "
           "cv2.findHomography RANSAC | auto / RANSAC |", "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        def c(k: str) -> str:
            return f"{r[k]['cpu'] * 1e3:.2f} ({r[k]['wall'] * 1e3:.2f})"
        ratio = r["auto"]["cpu"] / r["cv2.findHomography RANSAC"]["cpu"]
        md.append(f"| {r['pairs']} | {r['chosen']} | {c('auto')} | {c('auto, outliers none')} | "
                  f"{c('cv2.findHomography least squares')} | {c('cv2.findHomography RANSAC')} | {ratio:.0f}x |")
    md += ["", f"Target: auto on 25 pairs <= {TARGET_CALIBRATE_25 * 1e3:.0f} ms. OpenCV fits one homography "
           "and reports nothing else; calibrate() fits and cross-validates seven candidate models, searches "
           "each for outliers, and computes the uncertainty report.", "",
           "## Many pairs", "", "| pairs | seconds | peak RSS (MB) | result |", "| ---: | ---: | ---: | --- |"]
    for b in big:
        res = f"refused: {b['refused']}" if b.get("refused") else f"{b.get('model')}, rms {b.get('rms', 0):.4g}"
        md.append(f"| {b['n']} | {b['seconds']:.2f} | {b.get('peak_rss_mb', float('nan')):.0f} | {res} |")
    (RESULTS / "pipeline.md").write_text("\n".join(md) + "\n")
    print(f"wrote {RESULTS / 'pipeline.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
