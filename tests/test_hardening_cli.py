"""The command line under bad input: every case ends with exit status 2, one line on stderr,
no traceback, and nothing changed on disk (the CLI half of the hardening issue)."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.datasets import paper_csv

SRC = str(Path(eh.__file__).resolve().parents[1])


# --------------------------------------------------------------------------- helpers

def snapshot(folder: Path) -> dict:
    """Every entry under ``folder``: its type, mode and (for regular files) bytes."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for n in dirs + files:
            p = Path(root) / n
            st = os.lstat(p)
            data = p.read_bytes() if stat.S_ISREG(st.st_mode) else None
            out[str(p.relative_to(folder))] = (stat.S_IFMT(st.st_mode), stat.S_IMODE(st.st_mode), data)
    return out


def refused(capsys, argv, fragment, folder=None):
    """Run ``eyetohand argv`` in-process; assert exit 2, one line naming ``fragment``, no traceback,
    and (with ``folder``) nothing changed under ``folder``.  Returns the message."""
    before = snapshot(folder) if folder is not None else None
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"eyetohand {argv[0]}: error: "), err
    assert fragment in lines[0], err
    assert "Traceback" not in err
    if folder is not None:
        assert snapshot(folder) == before
    return lines[0]


def run_cli(args, timeout=60, **kw):
    env = {**os.environ, "PYTHONPATH": SRC, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "eyetohand"] + [str(a) for a in args], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


@pytest.fixture()
def table1(tmp_path):
    p = tmp_path / "t1.csv"
    p.write_bytes(paper_csv("calibration").read_bytes())
    return p


@pytest.fixture(scope="module")
def cal_dict():
    cal = eh.calibrate(eh.load_pairs(paper_csv("calibration")), model="homography", optimizer="none")
    return cal.to_dict()


@pytest.fixture()
def calfile(tmp_path, cal_dict):
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(cal_dict, indent=2) + "\n")
    return p


@pytest.fixture()
def points(tmp_path):
    p = tmp_path / "pts.csv"
    p.write_text("id,u,v\na,329.15,1440.61\nb,554.166,1283.44\n")
    return p


# --------------------------------------------------------------------------- 1. one handler

def test_seed_minus_one_is_one_line(tmp_path, table1, capsys):
    refused(capsys, ["calibrate", table1, "-o", tmp_path / "c.json", "--seed", "-1"], "seed", tmp_path)
    refused(capsys, ["simulate", "-o", tmp_path / "sim", "--seed", "-1"], "--seed must be a non-negative", tmp_path)


def test_serve_data_dir_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    refused(capsys, ["serve", "--data-dir", f], "exists and is not a folder", tmp_path)


@pytest.mark.parametrize("exc, fragment", [
    (OSError(28, "No space left on device", "out.json"), "out.json: No space left on device"),
    (ValueError("a bad\nvalue"), "a bad value"),
    (RecursionError("maximum recursion depth exceeded"), "nested too deeply"),
    (MemoryError(), "too large for the memory"),
    (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), "not a text file"),
    (__import__("csv").Error("field larger than field limit (131072)"), "field larger"),
])
def test_system_errors_become_one_line(monkeypatch, capsys, tmp_path, exc, fragment):
    # whatever the library lets through from the system or the standard library
    import eyetohand.cli.report_cmd as report_cmd

    def boom(args):
        raise exc
    monkeypatch.setattr(report_cmd, "run", boom)
    refused(capsys, ["report", "x.json", "-o", tmp_path / "r"], fragment, tmp_path)


def test_broken_pipe_exits_quietly(tmp_path, table1):
    out = tmp_path / "c.json"
    # `calibrate ... | head -0`: the reader closes the pipe before the summary is printed
    r = subprocess.run(f"{sys.executable} -m eyetohand calibrate {table1} -o {out} --model homography "
                       f"--optimizer none | head -c 0; exit ${{PIPESTATUS[0]}}", shell=True, executable="/bin/bash",
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": SRC, "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr
    assert r.stderr.strip() == ""
