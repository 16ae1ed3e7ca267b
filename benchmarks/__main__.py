"""Run the benchmarks: ``python -m benchmarks [NAME ...] [-- ARGS]``."""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


def main(argv: list[str]) -> int:
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    here = os.path.dirname(__file__)
    names = sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([here]) if m.name.startswith("bench_"))
    chosen = argv or names
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    status = 0
    for name in chosen:
        print(f"== benchmark {name} ==", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        status |= int(mod.main(extra) or 0)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
