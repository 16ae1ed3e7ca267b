"""Run the benchmarks: ``python -m benchmarks [NAME ...] [-- ARGS]``."""

from __future__ import annotations

import importlib
import importlib.util
import os
import pkgutil
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


USAGE = """usage: python -m benchmarks [NAME ...] [-- ARGS]

Runs the named benchmarks (all of them without a name), each writing its results to
benchmarks/results/NAME.md and .json; ARGS after -- go to every benchmark named
(python -m benchmarks NAME -- --help lists a benchmark's own options).

benchmarks:
"""


def main(argv: list[str]) -> int:
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    here = os.path.dirname(__file__)
    names = sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([here]) if m.name.startswith("bench_"))
    if any(a in ("-h", "--help") for a in argv):
        lines = []
        for n in names:
            spec = importlib.util.find_spec(f"benchmarks.bench_{n}")
            doc = ""
            if spec and spec.origin:
                import ast
                with open(spec.origin, encoding="utf-8") as fh:
                    doc = (ast.get_docstring(ast.parse(fh.read())) or "").strip().splitlines()[0]
            lines.append(f"  {n:<12} {doc}")
        print(USAGE + "\n".join(lines))
        return 0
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
