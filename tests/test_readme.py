"""The README's commands, run as written: their output is the README's text."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _session() -> list[tuple[str, list[str]]]:
    """(command, expected output lines) of the README's first shell session."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"## On the bundled paper data.*?```\n(.*?)```", text, re.S).group(1)
    out: list[tuple[str, list[str]]] = []
    for line in block.splitlines():
        if line.startswith("$ "):
            out.append((line[2:].split("  #")[0].strip(), []))
        else:
            out[-1][1].append(line)
    return out


def test_readme_session_as_written(tmp_path):
    session = _session()
    assert [c.split()[0] for c, _ in session][:2] == ["cp", "cp"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    for cmd, expected in session:
        args = shlex.split(cmd)
        if args[0] == "cp":                             # the copies are made from the repository's folder
            args = ["cp", str(ROOT / args[1]), str(tmp_path / args[2])]
        run = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, (cmd, run.stderr)
        got = (run.stderr + run.stdout).splitlines() if args[0] == "eyetohand" and "map" in args else \
            (run.stdout + run.stderr).splitlines()
        while expected and not expected[-1].strip():   # a blank line between commands
            expected = expected[:-1]
        assert got == expected, f"{cmd}:\n" + "\n".join(got)


def _own_cell() -> tuple[str, list[tuple[str, list[str]]]]:
    """(make_shots.py, [(command, expected lines)]) of the README's own-cell section."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    sec = re.search(r"## From your own cell.*?```python\n(.*?)```.*?```\n(.*?)```", text, re.S)
    out: list[tuple[str, list[str]]] = []
    for line in sec.group(2).splitlines():
        if line.startswith("$ "):
            out.append((line[2:].strip(), []))
        else:
            out[-1][1].append(line)
    return sec.group(1), out


def test_readme_own_cell_session(tmp_path):
    """Images and a robot log: detect, calibrate, verify, map, as the README prints them (stdout and
    stderr in the order a terminal shows them; the calibration's creation time left out)."""
    script, session = _own_cell()
    assert [c.split()[:2] for c, _ in session] == [["python", "make_shots.py"], ["eyetohand", "detect"],
                                                  ["eyetohand", "calibrate"], ["eyetohand", "detect"],
                                                  ["eyetohand", "verify"], ["eyetohand", "map"]]
    (tmp_path / "make_shots.py").write_text(script)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    created = re.compile(r"created [0-9T:+\-]+\)")
    for cmd, expected in session:
        args = shlex.split(cmd)
        if args[0] == "python":
            args[0] = sys.executable
        run = subprocess.run(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, timeout=300)
        assert run.returncode == 0, (cmd, run.stdout)
        while expected and not expected[-1].strip():
            expected = expected[:-1]
        got = [created.sub("created -)", s) for s in run.stdout.splitlines()]
        assert got == [created.sub("created -)", s) for s in expected], f"{cmd}:\n" + "\n".join(got)
