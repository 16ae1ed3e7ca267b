"""Seeded fuzzing of the command line's file inputs: mutated pair CSVs and calibration files.

``python -m benchmarks.fuzz_inputs [--seed 0] [--n 100] [--keep DIR]``

Writes a simulated cell's pairs and a few calibration files (homography, lens, lens+rbf,
multiheight-lens) into a temporary folder, then runs ``eyetohand calibrate``, ``verify`` and
``map`` in-process on ``n`` mutated pair files (cells replaced by NaN, inf, 1e308, 1e-320, ``''``,
garbage; bytes deleted, inserted, truncated) and ``map``, ``export`` and ``verify`` on ``n``
mutated calibration files (a field deleted, set to another type, NaN, a huge number, a list
truncated or extended).  A run is a finding when it raises (a traceback), exits with a status
other than 0, 1 or 2, prints anything but one ``error:`` line when it fails, changes an existing
output file when it fails, writes NaN or inf, or takes over 30 s.  Prints one line per kind of
finding and exits 1 when there is any.  About a minute for the defaults on one core.

Not run by ``python -m benchmarks`` (no ``bench_`` prefix): it measures robustness, not speed.
The larger campaigns of docs/conventions.md ("Hostile inputs") used the same checks.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import hashlib
import io
import json
import re
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

SPECIAL = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e309", "-0.0", "1e-320", "", " ", "1e", "0x10",
           "1_0", "--1", ".", "9" * 400, "1e30", "\x00", "1,5", "true", "\u0661"]
VALUES = [None, True, 0, -1, 2 ** 70, 1e308, float("nan"), float("inf"), -0.0, 1e-320, "", "x", [], {}, [1],
          [1.0] * 3, "homography", "lens+rbf", 99, [[0, 0], [0, 0], [0, 0]], [0] * 100]
#: NaN or infinity as JSON writes them (outside strings: an id may be the text "nan")
JSON_NAN = re.compile(r'(?<![\w"])-?(NaN|Infinity)(?![\w"])')


def _not_finite(body: str, json_file: bool) -> bool:
    """A JSON file holding NaN or Infinity, or a CSV on stdout (``eyetohand map``) with a value
    that is not finite in its x, y or z column."""
    if json_file:
        return bool(JSON_NAN.search(re.sub(r'"(?:[^"\\]|\\.)*"', '""', body)))
    import csv
    rows = list(csv.reader(io.StringIO(body)))
    if not rows or not {"x", "y", "z"} <= set(rows[0]):
        return False
    cols = [rows[0].index(c) for c in ("x", "y", "z")]
    for r in rows[1:]:
        try:
            if not all(np.isfinite(float(r[j])) for j in cols):
                return True
        except (ValueError, IndexError):
            return True
    return False


class _Timeout(BaseException):
    pass


def _alarm(*_: object) -> None:
    raise _Timeout()


def _digest(p: Path) -> str | None:
    return hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else None


def run_cli(argv: list, protect: Path | None = None, outputs: tuple = (), timeout: int = 30) -> list[str]:
    """Run ``eyetohand argv`` in-process; the problems found (empty: none)."""
    from eyetohand.cli import main
    before = _digest(protect) if protect else None
    out, err = io.StringIO(), io.StringIO()
    rc, exc = None, None
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(timeout)
    t0 = time.monotonic()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main([str(a) for a in argv])
    except SystemExit as e:              # argparse
        rc = e.code
    except _Timeout:
        exc = f"no answer within {timeout} s"
    except BaseException:               # noqa: BLE001 - every escape is a finding
        exc = traceback.format_exc().strip().splitlines()[-1]
    finally:
        signal.alarm(0)
    problems = []
    if exc:
        problems.append(exc)
    elif rc not in (0, 1, 2):
        problems.append(f"exit status {rc}")
    text = err.getvalue()
    if "Traceback" in text:
        problems.append("a traceback on stderr")
    if rc == 2 and not exc and sum(": error: " in ln for ln in text.splitlines()) != 1:
        problems.append(f"not one error line: {text.strip()[:200]!r}")
    if (exc or rc not in (0, None)) and protect is not None and _digest(protect) != before:
        problems.append(f"{protect.name} changed by a failing run")
    if rc in (0, 1) and not exc:
        for o in outputs:
            body = out.getvalue() if o == "-" else (Path(o).read_text(errors="replace") if Path(o).is_file() else "")
            if _not_finite(body, json_file=o != "-"):
                problems.append(f"NaN or inf written to {o}")
    if time.monotonic() - t0 > timeout / 2:
        problems.append(f"took {time.monotonic() - t0:.0f} s")
    return problems


def _paths(o, p=()):
    yield p
    if isinstance(o, dict):
        for k, v in o.items():
            yield from _paths(v, p + (k,))
    elif isinstance(o, list):
        for i in sorted({0, len(o) // 2, len(o) - 1} if o else set()):
            yield from _paths(o[i], p + (i,))


def mutate_json(d: dict, rng: np.random.Generator) -> str:
    """One random edit of ``d`` in place; what was done."""
    ps = [p for p in _paths(d) if p]
    p = ps[int(rng.integers(len(ps)))]
    parent = d
    for k in p[:-1]:
        parent = parent[k]
    key, op = p[-1], int(rng.integers(6))
    where = ".".join(map(str, p))
    if op == 5 and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
        factor = float(rng.choice([0.0, -1.0, 1e-10, 1e10, 1e200]))
        parent[key] = parent[key] * factor
        return f"{where} times {factor:g}"
    if op == 0 and isinstance(parent, dict):
        del parent[key]
        return f"{where} deleted"
    if op == 1 and isinstance(parent[key], list) and parent[key]:
        parent[key] = parent[key][:int(rng.integers(len(parent[key])))]
        return f"{where} truncated"
    if op == 2 and isinstance(parent[key], list):
        parent[key] = parent[key] + parent[key][:1]
        return f"{where} extended"
    v = copy.deepcopy(VALUES[int(rng.integers(len(VALUES)))])
    parent[key] = v
    return f"{where} = {v!r}"[:80]


def mutate_csv(text: str, rng: np.random.Generator) -> str:
    lines = text.splitlines()
    if rng.random() < 0.3:                       # a whole column scaled: huge, subnormal, all equal
        head = lines[1].split(",")
        group = [[head.index("u"), head.index("v")], [head.index("x"), head.index("y")], [head.index("z")]]
        cols = group[int(rng.integers(3))]
        factor = float(rng.choice([1e200, 1e-320, 1e-300]))
        for i in range(2, len(lines)):
            cells = lines[i].split(",")
            for j in cols:
                cells[j] = repr(float(cells[j]) * factor)
            lines[i] = ",".join(cells)
        return "\n".join(lines) + "\n"
    if rng.random() < 0.5:                       # a cell replaced by a special value
        i = int(rng.integers(2, len(lines)))
        cells = lines[i].split(",")
        cells[int(rng.integers(len(cells)))] = SPECIAL[int(rng.integers(len(SPECIAL)))]
        lines[i] = ",".join(cells)
        return "\n".join(lines) + "\n"
    b = bytearray(text.encode())
    for _ in range(int(rng.integers(1, 4))):
        i, op = int(rng.integers(len(b))), int(rng.integers(4))
        if op == 0:
            del b[i:i + int(rng.integers(1, 20))]
        elif op == 1:
            b[i:i] = bytes(rng.integers(0, 256, int(rng.integers(1, 8)), dtype=np.uint8))
        elif op == 2:
            b[i:i] = SPECIAL[int(rng.integers(len(SPECIAL)))].encode()
        else:
            b = b[:i]
    return bytes(b).decode("utf-8", "surrogateescape")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fuzz_inputs", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=100, help="mutated files of each kind (default: 100)")
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it")
    args = ap.parse_args(argv)
    import eyetohand as eh
    from eyetohand.simulate import CELLS

    work = args.keep or Path(tempfile.mkdtemp(prefix="eyetohand-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    pairs, _ = CELLS["paper-like"]().calibration_pairs(seed=1)
    pairs.to_csv(work / "pairs.csv")
    two, _ = CELLS["two-heights"]().calibration_pairs(seed=2)
    cals = {"homography": eh.calibrate(pairs, model="homography", optimizer="none"),
            "lens": eh.calibrate(pairs, model="lens"), "lens+rbf": eh.calibrate(pairs, model="lens+rbf"),
            "multiheight-lens": eh.calibrate(two, model="multiheight-lens")}
    for k, c in cals.items():
        c.save(work / f"cal-{k}.json")
    (work / "pts.csv").write_text("id,u,v\na,329.15,640.61\nb,554.166,683.44\n")
    findings: list[tuple[str, str]] = []
    base = (work / "pairs.csv").read_text()
    out = work / "existing.json"
    for i in range(args.n):
        f = work / "mutated.csv"
        f.write_bytes(mutate_csv(base, rng).encode("utf-8", "surrogateescape"))
        label = f"pairs mutation {i}"
        shutil.copy(work / "cal-homography.json", out)
        model = "auto" if i % 4 == 0 else "homography"       # the model choice fits every candidate
        for argv, o in ((["calibrate", f, "-o", out, "--model", model, "--optimizer", "none", "--quiet"], out),
                        (["verify", work / "cal-homography.json", f], None),
                        (["map", work / "cal-multiheight-lens.json", f], "-")):
            findings += [(f"{argv[0]} on {label}", p)
                         for p in run_cli(argv, protect=out, outputs=() if o is None else (o,))]
    dicts = {k: json.loads((work / f"cal-{k}.json").read_text()) for k in cals}
    for i in range(args.n):
        kind = list(dicts)[i % len(dicts)]
        d = copy.deepcopy(dicts[kind])
        what = "; ".join(mutate_json(d, rng) for _ in range(int(rng.integers(1, 3))))
        f = work / "mutated.json"
        f.write_text(json.dumps(d))
        label = f"{kind} file with {what}"
        for argv, o in ((["map", f, work / "pts.csv"], "-"),
                        (["export", f, "--format", "json", "-o", work / "e.json"], work / "e.json"),
                        (["verify", f, work / "pairs.csv"], None)):
            findings += [(f"{argv[0]} on {label}", p) for p in run_cli(argv, outputs=() if o is None else (o,))]
    kinds: dict[str, list[str]] = {}
    for label, p in findings:
        kinds.setdefault(p[:100], []).append(label)
    print(f"seed {args.seed}: {args.n} mutated pair files, {args.n} mutated calibration files, "
          f"{len(findings)} findings ({work})")
    for p, labels in sorted(kinds.items(), key=lambda kv: -len(kv[1])):
        print(f"  {len(labels):4d} x {p}   (first: {labels[0]})")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
