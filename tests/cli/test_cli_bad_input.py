"""The command line under bad input: every case ends with exit status 2, one line on stderr,
no traceback, and nothing changed on disk (the CLI half of the hardening issue)."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.data.datasets import paper_csv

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


# --------------------------------------------------------------------------- 2, 3, 4. safe output writes

def test_calibrate_output_over_its_input(tmp_path, table1, capsys):
    refused(capsys, ["calibrate", table1, "-o", table1], "is also an input file", tmp_path)
    # the same file under another spelling, or a hard link to it
    refused(capsys, ["calibrate", table1, "-o", tmp_path / "." / "t1.csv"], "is also an input file", tmp_path)
    os.link(table1, tmp_path / "link.csv")
    refused(capsys, ["calibrate", table1, "-o", tmp_path / "link.csv"], "is also an input file", tmp_path)


def test_map_output_over_its_inputs(tmp_path, calfile, points, capsys):
    refused(capsys, ["map", calfile, points, "-o", calfile], "is also an input file", tmp_path)
    refused(capsys, ["map", calfile, points, "-o", points], "is also an input file", tmp_path)
    assert eh.Calibration.load(calfile).model.kind == "homography"


def _special(tmp_path, kind):
    p = tmp_path / f"out-{kind}"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "symlink":
        (tmp_path / "target.json").write_text("precious")
        p.symlink_to(tmp_path / "target.json")
    elif kind == "folder":
        p.mkdir()
    elif kind == "device":
        try:
            os.mknod(p, stat.S_IFCHR | 0o666, os.makedev(1, 3))      # a copy of /dev/null
        except (PermissionError, OSError):
            pytest.skip("cannot create a device node here")
    return p


@pytest.mark.parametrize("kind, fragment", [("fifo", "a FIFO"), ("symlink", "a symbolic link"),
                                            ("folder", "a folder"), ("device", "a device")])
def test_output_that_is_not_a_regular_file_is_refused(tmp_path, table1, calfile, points, capsys, kind, fragment):
    out = _special(tmp_path, kind)
    refused(capsys, ["calibrate", table1, "-o", out, "--model", "homography", "--optimizer", "none"],
            fragment, tmp_path)
    refused(capsys, ["map", calfile, points, "-o", out], fragment, tmp_path)


def test_dev_null_as_output_is_never_replaced(tmp_path, table1, capsys):
    before = os.lstat("/dev/null")
    refused(capsys, ["calibrate", table1, "-o", "/dev/null", "--model", "homography", "--optimizer", "none"],
            "a device", tmp_path)
    after = os.lstat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


def test_output_under_a_file(tmp_path, table1, capsys):
    (tmp_path / "existing.csv").write_text("a,b\n")
    refused(capsys, ["calibrate", table1, "-o", tmp_path / "existing.csv" / "x.json"], "is not a folder", tmp_path)


def test_output_to_a_read_only_filesystem(tmp_path, table1, capsys):
    refused(capsys, ["calibrate", table1, "-o", "/proc/x.json", "--model", "homography", "--optimizer", "none"],
            "/proc/x.json: cannot create a file in /proc", tmp_path)


@pytest.fixture()
def full_fs(tmp_path):
    """A 64 KiB tmpfs, nearly full."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        (mnt / "c.json").write_text("precious")
        with open(mnt / "filler", "wb") as fh:
            try:
                fh.write(b"x" * (64 * 1024 - 4096 - 2048))
                fh.flush()
            except OSError:
                pass
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_output_to_a_full_filesystem(tmp_path, table1, full_fs, capsys):
    out = full_fs / "c.json"
    before = snapshot(full_fs)
    msg = refused(capsys, ["calibrate", table1, "-o", out, "--model", "homography", "--optimizer", "none"],
                  "No space left on device")
    assert str(out) in msg and "left as it was" in msg
    assert snapshot(full_fs) == before                    # no temporary file left behind either


def test_existing_file_keeps_its_mode_and_new_files_follow_the_umask(tmp_path, table1, capsys):
    out = tmp_path / "c.json"
    out.write_text("old")
    out.chmod(0o644)
    assert main(["calibrate", str(table1), "-o", str(out), "--model", "homography", "--optimizer", "none"]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o644
    out.chmod(0o640)
    assert main(["calibrate", str(table1), "-o", str(out), "--model", "homography", "--optimizer", "none"]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o640
    old = os.umask(0o027)
    try:
        new = tmp_path / "new.json"
        assert main(["calibrate", str(table1), "-o", str(new), "--model", "homography", "--optimizer", "none"]) == 0
        assert stat.S_IMODE(new.stat().st_mode) == 0o640
        os.umask(0o022)
        new2 = tmp_path / "new2.csv"
        assert main(["map", str(new), str(table1), "-o", str(new2)]) == 0
        assert stat.S_IMODE(new2.stat().st_mode) == 0o644
    finally:
        os.umask(old)
    capsys.readouterr()


def _age(p, seconds):
    t = p.stat().st_mtime - seconds
    os.utime(p, (t, t))


def test_stale_temporary_files_are_removed(tmp_path):
    from eyetohand.core.io import STALE_DEAD_SECONDS, STALE_SECONDS, atomic_write_text
    out = tmp_path / "c.json"
    dead = 2 ** 22 + 12345                                   # above Linux's largest pid: never running
    stale_dead = tmp_path / f".c.json.{dead}.0a1b2c3d.tmp"
    fresh_dead = tmp_path / f".c.json.{dead}.ffffffff.tmp"
    live = tmp_path / f".c.json.{os.getppid()}.01234567.tmp"
    old_style = tmp_path / ".c.json.k3j4h5g6.tmp"            # mkstemp's name, from earlier versions
    other = tmp_path / f".other.json.{dead}.0a1b2c3d.tmp"
    users = tmp_path / ".c.json.backup-before-edit.tmp"       # a name of the user's, not ours
    for p in (stale_dead, fresh_dead, live, old_style, other, users):
        p.write_text("partial")
    _age(stale_dead, STALE_DEAD_SECONDS + 5)
    _age(other, STALE_SECONDS + 5)
    _age(users, STALE_SECONDS + 5)
    _age(live, STALE_DEAD_SECONDS + 5)
    _age(old_style, STALE_SECONDS + 5)
    atomic_write_text(out, "new")
    assert out.read_text() == "new"
    assert not stale_dead.exists() and not old_style.exists()
    assert fresh_dead.exists()                 # its writer may be in another pid namespace: wait
    assert live.exists()                       # a running writer's file is never touched
    assert other.exists()                      # another target's: not ours to judge
    assert users.exists()


def test_a_killed_write_leaves_a_file_the_next_write_removes(tmp_path):
    out = tmp_path / "c.json"
    out.write_text("old")
    code = ("import os, signal\n"
            "import eyetohand.core.io as io\n"
            "io.os.replace = lambda a, b: os.kill(os.getpid(), signal.SIGKILL)\n"
            f"io.atomic_write_text({str(out)!r}, 'new')\n")
    r = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": SRC}, timeout=60)
    assert r.returncode == -9
    left = [p for p in tmp_path.iterdir() if p.name.startswith(".c.json.")]
    assert len(left) == 1 and out.read_text() == "old"
    from eyetohand.core.io import STALE_DEAD_SECONDS, atomic_write_text
    _age(left[0], STALE_DEAD_SECONDS + 5)
    atomic_write_text(out, "newer")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]
    assert out.read_text() == "newer"


# --------------------------------------------------------------------------- 1, 6, 8. reading inputs

def test_pair_file_nested_too_deep(tmp_path, capsys):
    p = tmp_path / "p.json"
    p.write_text("[" * 100_000)
    refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json"], "p.json: JSON nested 100000 levels deep", tmp_path)


def test_calibration_file_nested_too_deep(tmp_path, points, capsys):
    p = tmp_path / "c.json"
    p.write_text('{"a": ' + "[" * 100_000)
    refused(capsys, ["map", p, points], "c.json: JSON nested", tmp_path)
    refused(capsys, ["report", p, "-o", tmp_path / "rep"], "c.json: JSON nested", tmp_path)


@pytest.mark.parametrize("name", ["p.json", "p.csv"])
def test_pair_file_not_utf8(tmp_path, capsys, name):
    p = tmp_path / name
    p.write_bytes(b"u,v,x,y,z\n1,2,3,4,5\n\xff\xfe,1,2,3,4\n")
    refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json"], f"{name}: not a text file (line 3", tmp_path)


def test_calibration_not_utf8(tmp_path, points, capsys):
    p = tmp_path / "c.json"
    p.write_bytes(b'{"schema": "\xff"}')
    refused(capsys, ["map", p, points], "not a calibration file (not a text file)", tmp_path)


def test_folder_as_input(tmp_path, calfile, points, capsys):
    (tmp_path / "x.json").mkdir()
    refused(capsys, ["calibrate", tmp_path / "x.json", "-o", tmp_path / "c.json"], "x.json: is a folder", tmp_path)
    refused(capsys, ["map", tmp_path / "x.json", points], "x.json: is a folder", tmp_path)
    refused(capsys, ["map", calfile, tmp_path / "x.json"], "x.json: is a folder", tmp_path)


def test_csv_field_too_long(tmp_path, capsys):
    p = tmp_path / "p.csv"
    p.write_text("u,v,x,y,z\n1,2,3,4,5\n1," + '"' + "9" * 200_000 + '"' + ",3,4,5\n")
    refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json"], "p.csv line 3: a field is longer than 131072",
            tmp_path)


@pytest.mark.parametrize("argv", [
    ["calibrate", "/dev/zero", "-o", "{t}/c.json"],
    ["calibrate", "{t}/p.json", "-o", "{t}/c.json"],          # a symlink to /dev/zero with a .json name
    ["map", "/dev/zero", "{cal}"],
    ["map", "{cal}", "/dev/zero"],
    ["report", "/dev/zero", "-o", "{t}/rep"],
    ["detect", "/dev/zero", "-o", "{t}/d.csv"],
])
def test_dev_zero_as_input(tmp_path, calfile, argv):
    (tmp_path / "p.json").symlink_to("/dev/zero")
    before = snapshot(tmp_path)
    r = run_cli([a.format(t=tmp_path, cal=calfile) for a in argv], timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "/dev/zero: is a device" in r.stderr or "p.json: is a device" in r.stderr
    assert snapshot(tmp_path) == before


def test_fifo_without_writer_does_not_hang(tmp_path, calfile):
    fifo = tmp_path / "p.csv"
    os.mkfifo(fifo)
    before = snapshot(tmp_path)
    for argv in (["calibrate", fifo, "-o", tmp_path / "c.json"], ["map", calfile, fifo], ["map", fifo, fifo]):
        r = run_cli(argv, timeout=60)
        assert r.returncode == 2 and "a FIFO (named pipe)" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    assert snapshot(tmp_path) == before


def test_underscore_in_a_number(tmp_path, table1, calfile, capsys):
    lines = table1.read_text().splitlines()
    cells = lines[2].split(",")
    cells[1] = cells[1][:1] + "_" + cells[1][1:]
    lines[2] = ",".join(cells)
    table1.write_text("\n".join(lines) + "\n")
    msg = refused(capsys, ["calibrate", table1, "-o", tmp_path / "c.json"], "t1.csv line 3: column", tmp_path)
    assert "is not a number" in msg and "no '_'" in msg
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v\n1_92.03,1000\n")
    msg = refused(capsys, ["map", calfile, pts], "pts.csv line 2: column 'u' is not a number ('1_92.03')", tmp_path)
    assert "no '_'" in msg


@pytest.mark.parametrize("text", ["١٢٣", "1 2", "0x10", "1e", "--1", "+-1"])
def test_other_things_float_accepts_or_not(text):
    from eyetohand.core.errors import InputError
    from eyetohand.data.pairs import parse_number
    with pytest.raises(InputError, match="is not a number"):
        parse_number(text, "f line 2", "u")


def test_numbers_still_read():
    from eyetohand.data.pairs import parse_number
    for text, val in [("1", 1.0), ("-1.5", -1.5), ("+.5", 0.5), ("3.", 3.0), ("1e3", 1000.0), ("2.5E-2", 0.025)]:
        assert parse_number(f" {text} ", "f", "u") == val


def test_detect_dev_null_is_not_no_such_file(tmp_path, capsys):
    msg = refused(capsys, ["detect", "/dev/null", "-o", tmp_path / "d.csv"],
                  "/dev/null: is a device, not an image file", tmp_path)
    assert "no such" not in msg


def test_map_a_table_as_the_calibration(tmp_path, capsys):
    t2 = tmp_path / "table2.csv"
    t2.write_bytes(paper_csv("check").read_bytes())
    refused(capsys, ["map", t2, t2], "table2.csv: not a calibration file", tmp_path)


def test_million_row_pair_file_refused_early(tmp_path, capsys):
    from eyetohand.data.pairs import MAX_ROWS
    p = tmp_path / "big.csv"
    p.write_text("u,v,x,y,z\n" + "1,2,3,4,5\n" * 1_000_000)
    refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json"], f"big.csv: has more than {MAX_ROWS} rows", tmp_path)
    q = tmp_path / "big.json"
    q.write_text(json.dumps([{"u": i, "v": 0, "x": 0, "y": 0, "z": 0} for i in range(MAX_ROWS + 1)]))
    refused(capsys, ["calibrate", q, "-o", tmp_path / "c.json"], f"holds {MAX_ROWS + 1} records", tmp_path)


def test_input_file_size_limit(tmp_path, monkeypatch, capsys):
    import eyetohand.core.io as eio
    monkeypatch.setattr(eio, "MAX_INPUT_BYTES", 1000)
    p = tmp_path / "p.csv"
    p.write_text("u,v,x,y,z\n" + "1,2,3,4,5\n" * 200)
    refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json"], "a file may hold at most", tmp_path)


# --------------------------------------------------------------------------- 1, 5. calibration files checked

def _edited(tmp_path, cal_dict, change):
    d = json.loads(json.dumps(cal_dict))
    change(d)
    p = tmp_path / "edited.json"
    p.write_text(json.dumps(d))
    return p


def _set(path, value=None, delete=False):
    def change(d):
        for k in path[:-1]:
            d = d[k]
        if delete:
            del d[path[-1]]
        else:
            d[path[-1]] = value
    return change


def _scaled_param_and(rms_change):
    def change(d):
        d["model"]["params"][0] *= 1.5              # moves x by millimetres
        rms_change(d)
    return change


@pytest.mark.parametrize("change, fragment", [
    (_set(["model", "kind"], ["homography"]), "'model.kind' is ['homography']"),
    (_set(["model", "state", "uv_norm"], delete=True), "'model.state.uv_norm' of model 'homography' is missing"),
    (_set(["model", "state", "uv_norm"], "abc"), "'model.state.uv_norm' of model 'homography' must be a list of 3"),
    (_set(["model", "state", "uv_norm"], [1.0, 2.0]), "must be a list of 3 finite numbers"),
    (_set(["model", "state", "z0"], "167"), "'model.state.z0' of model 'homography' must be a finite number"),
    (_set(["diagnostics", "outliers"], "x"), "'diagnostics.outliers' must be an object or null"),
    (_set(["outliers"], "x"), "'outliers' must be an object or null"),
    (_set(["selection"], "x"), "'selection' must be an object or null"),
    (_scaled_param_and(_set(["metrics", "rms"], delete=True)), "'metrics.rms' must be a finite number"),
    (_scaled_param_and(_set(["metrics", "rms"], None)), "'metrics.rms' must be a finite number"),
    (_scaled_param_and(_set(["metrics", "rms"], "0.02")), "'metrics.rms' must be a finite number"),
    (_scaled_param_and(_set(["metrics", "rms"], float("nan"))), "'metrics.rms' must be a finite number"),
    (_scaled_param_and(lambda d: None), "the file was edited or damaged"),
    (_set(["metrics", "max"], delete=True), "'metrics.max' must be a finite number"),
    (_set(["metrics", "n"], 3), "'metrics.n' must be the number of pairs fitted (16)"),
    (_set(["schema_version"], True), "'schema_version' must be a positive integer"),
    (_set(["diagnostics", "hull"], [[0, 0]]), "'diagnostics.hull' must be a list of at least 3 points"),
    (_set(["diagnostics", "hull"], [[0, 0], [1, 0], [0, "1"]]), "'diagnostics.hull' must be a list"),
    (_set(["diagnostics", "warnings"], "look"), "'diagnostics.warnings' must be a list of strings"),
    (_set(["diagnostics", "condition_number"], "big"), "'diagnostics.condition_number' must be a finite number"),
    (_set(["diagnostics", "cv"], "x"), "'diagnostics.cv' must be an object or null"),
    (_set(["created"], [2026]), "'created' must be a string"),
    (_set(["model", "params", 0], 10 ** 400), "'model.params' holds a value that is not finite"),
    (_set(["history"], [1, 10 ** 400]), "'history' must be a list of finite numbers"),
])
def test_edited_calibration_refused_by_map_and_report(tmp_path, cal_dict, points, capsys, change, fragment):
    p = _edited(tmp_path, cal_dict, change)
    refused(capsys, ["map", p, points, "-o", tmp_path / "out.csv"], fragment, tmp_path)
    refused(capsys, ["report", p, "-o", tmp_path / "rep"], fragment, tmp_path)


def test_unedited_calibration_still_loads(tmp_path, calfile, points, capsys):
    assert main(["map", str(calfile), str(points)]) == 0
    hull_free = _edited(tmp_path, json.loads(calfile.read_text()), _set(["diagnostics", "hull"], delete=True))
    assert main(["map", str(hull_free), str(points)]) == 0
    capsys.readouterr()


def _fitted_states():
    from eyetohand.fitting.pipeline import fit_model
    from eyetohand.models import MODELS
    from eyetohand.simulate.cell import get_cell
    one, _ = get_cell("paper-like").calibration_pairs(seed=0)
    two, _ = get_cell("two-heights").calibration_pairs(seed=0)
    out = {}
    for kind, cls in MODELS.items():
        out[kind] = fit_model(two if kind.startswith("multiheight") else one, kind, "none").model.to_dict()
    return out


REQUIRED_STATE = {"affine": ["uv_norm", "xy_norm"], "similarity": ["uv_norm", "xy_norm"],
                  "homography": ["uv_norm", "xy_norm"], "poly2": ["uv_norm", "xy_norm"],
                  "poly3": ["uv_norm", "xy_norm"], "lens": ["distortion_norm", "xy_norm"],
                  "lens-k1": ["distortion_norm", "xy_norm"], "multiheight": ["distortion_norm", "xyz_norm", "z_range"],
                  "multiheight-lens": ["distortion_norm", "xyz_norm", "z_range"],
                  "multiheight-k1": ["distortion_norm", "xyz_norm", "z_range"], "paper": [],
                  "lens-free": ["distortion_norm", "xy_norm"], "pinhole": ["distortion_norm", "xyz_norm"],
                  "pinhole-k1": ["distortion_norm", "xyz_norm"], "pinhole-aspect": ["distortion_norm", "xyz_norm"],
                  "multiheight-pinhole": ["distortion_norm", "xyz_norm", "z_range"],
                  "multiheight-pinhole-k1": ["distortion_norm", "xyz_norm", "z_range"]}


def test_every_model_checks_its_state():
    from eyetohand.core.errors import CalibrationFileError
    from eyetohand.models import MODELS, model_from_dict
    states = _fitted_states()
    assert set(REQUIRED_STATE) == set(MODELS)
    for kind, d in states.items():
        model_from_dict(d)                                         # as saved: loads
        for key in REQUIRED_STATE[kind]:
            for bad in (None, "x", [1.0], [float("nan")] * len(d["state"][key])):
                e = json.loads(json.dumps(d))
                if bad is None:
                    del e["state"][key]
                else:
                    e["state"][key] = bad
                with pytest.raises(CalibrationFileError, match=rf"'model.state.{key}' of model '{kind}'"):
                    model_from_dict(e)
        for key, bad in (("z_tol", "x"), ("z_tol", -1.0), ("solve", 3), ("condition_number", "x")):
            if key in d["state"]:
                e = json.loads(json.dumps(d))
                e["state"][key] = bad
                with pytest.raises(CalibrationFileError, match=rf"'model.state.{key}'"):
                    model_from_dict(e)
    e = json.loads(json.dumps(states["similarity"]))
    e["state"]["reflect"] = "no"
    with pytest.raises(CalibrationFileError, match="'model.state.reflect' of model 'similarity' must be true or false"):
        model_from_dict(e)


# --------------------------------------------------------------------------- 7. a pixel limit before decoding

def _png_header(path, w, h):
    """A PNG whose header says w x h (8-bit grey) followed by a token of image data: what a
    decoder would allocate for is in the header, so nothing more is needed to test the limit."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1000))
                     + chunk(b"IEND", b""))
    return path


def _jpeg_claiming(path, w, h):
    """A real 16 x 16 JPEG whose frame header is patched to claim w x h."""
    import io
    from PIL import Image
    buf = io.BytesIO()
    Image.new("L", (16, 16), 128).save(buf, format="JPEG")
    data = bytearray(buf.getvalue())
    i = data.index(b"\xff\xc0")
    data[i + 5:i + 7] = h.to_bytes(2, "big")
    data[i + 7:i + 9] = w.to_bytes(2, "big")
    path.write_bytes(bytes(data))
    return path


@pytest.fixture()
def no_decoding(monkeypatch):
    import eyetohand.imaging.detect.image_io as image_io

    def refuse(*a, **k):
        raise AssertionError("the image was decoded")
    monkeypatch.setattr(image_io.cv2, "imdecode", refuse)


@pytest.mark.parametrize("make, name", [(_png_header, "big.png"), (_jpeg_claiming, "big.jpg")])
def test_huge_image_refused_before_decoding(tmp_path, capsys, no_decoding, make, name):
    import csv as _csv
    from eyetohand.imaging.detect import UNREADABLE, detect_file
    img = make(tmp_path / name, 20000, 20000)
    d = detect_file(img)
    assert d.status == UNREADABLE
    assert f"{name}: 20000 x 20000 pixels (400 megapixels); images of at most 50 megapixels" in d.message
    out = tmp_path / "d.csv"
    assert main(["detect", str(img), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "400 megapixels" in err and "Traceback" not in err
    assert [r["status"] for r in _csv.DictReader(out.open())] == [UNREADABLE]


def test_map_of_a_huge_image_is_one_line(tmp_path, calfile, capsys, no_decoding):
    img = _png_header(tmp_path / "big.png", 20000, 20000)
    refused(capsys, ["map", calfile, img], "big.png: 20000 x 20000 pixels (400 megapixels)", tmp_path)


def test_pixel_limit_is_configurable(tmp_path, capsys):
    import cv2
    import numpy as np
    from eyetohand.imaging.detect import UNREADABLE, detect_file
    img = tmp_path / "small.png"
    cv2.imwrite(str(img), np.full((100, 200), 200, np.uint8))
    assert detect_file(img, max_pixels=19_999).status == UNREADABLE
    assert "20000 pixels" not in detect_file(img, max_pixels=19_999).message  # 200 x 100 as read
    assert "200 x 100 pixels" in detect_file(img, max_pixels=19_999).message
    assert detect_file(img, max_pixels=20_000).status != UNREADABLE
    out = tmp_path / "d.csv"
    assert main(["detect", str(img), "-o", str(out), "--max-megapixels", "0.01", "--allow-missing"]) == 0
    assert "200 x 100 pixels" in capsys.readouterr().err
    refused(capsys, ["detect", img, "-o", out, "--max-megapixels", "-1"], "--max-megapixels must be a positive")


def test_huge_bmp_and_tiff_headers(tmp_path, no_decoding):
    import io
    import struct
    from PIL import Image
    from eyetohand.imaging.detect import UNREADABLE, detect_file
    bmp = tmp_path / "big.bmp"
    bmp.write_bytes(b"BM" + b"\0" * 16 + struct.pack("<ii", 20000, -20000) + b"\0" * 64)
    assert "20000 x 20000 pixels" in detect_file(bmp).message
    buf = io.BytesIO()
    Image.new("L", (16, 16)).save(buf, format="TIFF")
    data = buf.getvalue()
    for tag in (256, 257):                                   # ImageWidth, ImageLength
        data = data.replace(struct.pack("<HHII", tag, 4, 1, 16), struct.pack("<HHII", tag, 4, 1, 20000))
    assert data.count(struct.pack("<I", 20000)) == 2
    tif = tmp_path / "big.tif"
    tif.write_bytes(data)
    d = detect_file(tif)
    assert d.status == UNREADABLE and "400 megapixels" in d.message


def test_broken_pipe_while_mapping_to_stdout(tmp_path, calfile):
    pts = tmp_path / "many.csv"
    pts.write_text("u,v\n" + "".join(f"{500 + i % 300},{900 + i // 300}\n" for i in range(3000)))
    r = subprocess.run(f"{sys.executable} -m eyetohand map {calfile} {pts} | head -c 0; "
                       "exit ${PIPESTATUS[0]}", shell=True, executable="/bin/bash", capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": SRC, "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr and "Exception ignored" not in r.stderr


def test_json_depth_counted_outside_strings_and_across_chunks():
    from eyetohand.core.errors import InputError
    from eyetohand.data.pairs import MAX_JSON_DEPTH, load_json
    n = MAX_JSON_DEPTH - 1                                   # inside the outer object
    ok = '{"s": "' + "[" * 1000 + '", "a": ' + "[" * n + "]" * n + "}"
    assert load_json(ok, "f.json")["s"] == "[" * 1000       # brackets inside a string do not count
    deep = '{"pad": "' + " " * (3 << 20) + '", "a": ' + "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH + "}"
    with pytest.raises(InputError, match=f"f.json: JSON nested {MAX_JSON_DEPTH + 1} levels deep"):
        load_json(deep, "f.json")
    escaped = '{"s": "a\\"[[[[", "t": [1]}'
    assert load_json(escaped, "f.json")["t"] == [1]


@pytest.mark.skipif(os.geteuid() != 0, reason="only root can give a file to another user")
def test_root_replacing_a_users_file_keeps_its_owner(tmp_path):
    from eyetohand.core.io import atomic_write_text
    out = tmp_path / "c.json"
    out.write_text("old")
    os.chown(out, 1234, 5678)
    out.chmod(0o664)
    atomic_write_text(out, "new")
    st = out.stat()
    assert (st.st_uid, st.st_gid, stat.S_IMODE(st.st_mode)) == (1234, 5678, 0o664)


# --------------------------------------------------------------------------- found by fuzzing (docs/errors.md)

def _table1_with(tmp_path, row, col, value):
    """Table 1 as a CSV with the cell on file line ``row + 1`` (the header is line 1), column
    ``col``, replaced by ``value``."""
    lines = paper_csv("calibration").read_text().splitlines()
    head = [c.strip().lower() for c in lines[0].split(",")]
    cells = lines[row].split(",")
    cells[head.index(col)] = value
    lines[row] = ",".join(cells)
    p = tmp_path / "t.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("value", ["1e200", "-1e308", "1.5e9"])
def test_coordinates_beyond_the_limit_are_refused(tmp_path, calfile, capsys, value):
    # robot x = 1e200: the fit's normalisation (1 / rms) underflowed to 0 and `calibrate --model
    # auto` died of a ZeroDivisionError; x = 1e308 made `verify` print nan and inf
    from eyetohand.data.pairs import MAX_COORDINATE
    assert MAX_COORDINATE == 1e9
    pairs = _table1_with(tmp_path, 3, "x", value)
    out = tmp_path / "c.json"
    out.write_text("precious")
    msg = f"t.csv line 4: column 'x' is {float(value):g}; coordinates larger than 1e+09 mm in magnitude are not read"
    assert refused(capsys, ["calibrate", pairs, "-o", out], msg, tmp_path).endswith(msg)
    assert out.read_text() == "precious"
    refused(capsys, ["verify", calfile, pairs], msg, tmp_path)
    # the same in a JSON pair file, named by element, and for a pixel
    recs = eh.load_pairs(paper_csv("calibration")).to_records()
    recs[2]["u"] = float(value)
    js = tmp_path / "p.json"
    js.write_text(json.dumps({"units": "mm", "pairs": recs}))
    refused(capsys, ["calibrate", js, "-o", out],
            f"p.json: pairs[2].u is {float(value):g}; coordinates larger than 1e+09 px in magnitude are not read",
            tmp_path)
    assert out.read_text() == "precious"


def test_the_limit_itself_is_read(tmp_path):
    from eyetohand.data.pairs import MAX_COORDINATE
    p = eh.pairs_from_arrays([[0, 0], [MAX_COORDINATE, 0]], [[-MAX_COORDINATE, 0, 0], [1, 2, 0]])
    assert p.uv[1, 0] == 1e9 and p.xyz[0, 0] == -1e9


@pytest.mark.parametrize("model", ["homography", "similarity", "auto"])
def test_subnormal_pixels_are_all_at_one_point(tmp_path, capsys, model):
    # pixels 1e-320 .. 2e-318 apart: not collinear to the ratio test, but every fit's
    # normalisation underflowed (the similarity fit died of a ZeroDivisionError)
    lines = paper_csv("calibration").read_text().splitlines()
    head = [c.strip().lower() for c in lines[0].split(",")]
    iu, iv = head.index("u"), head.index("v")
    for k in range(1, len(lines)):
        cells = lines[k].split(",")
        cells[iu], cells[iv] = repr(1e-320 * k), repr(1e-320 * k * k)
        lines[k] = ",".join(cells)
    p = tmp_path / "sub.csv"
    p.write_text("\n".join(lines) + "\n")
    msg = refused(capsys, ["calibrate", p, "-o", tmp_path / "c.json", "--model", model],
                  "needs pairs at different places; the pixels span only", tmp_path)
    assert "px (they are all at one point)" in msg
    assert not (tmp_path / "c.json").exists()


def test_a_state_that_cannot_be_evaluated_is_refused(tmp_path, cal_dict, points, capsys):
    # a normalisation scale of 0 passed the state's type checks and divided by zero in every
    # command that loads the file (map, export, verify, report, calibrate --update); the state check
    # now names the field
    d = json.loads(json.dumps(cal_dict))
    d["model"]["state"]["xy_norm"][0] = 0.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    msg = "bad.json: 'model.state.xy_norm' of model 'homography' must start with a positive scale; got 0.0"
    refused(capsys, ["map", bad, points], msg, tmp_path)
    refused(capsys, ["export", bad, "--format", "json", "-o", tmp_path / "e.json"], msg, tmp_path)
    refused(capsys, ["report", bad, "-o", tmp_path / "rep"], msg, tmp_path)
    (tmp_path / "t1.csv").write_bytes(paper_csv("calibration").read_bytes())
    refused(capsys, ["calibrate", tmp_path / "t1.csv", "--update", bad, "-o", tmp_path / "new.json"], msg, tmp_path)


def _png(width, height, ihdr_crc_ok=True, with_data=True):
    """A minimal 8-bit grayscale PNG declaring ``width x height`` (at most 10 rows of data)."""
    import struct
    import zlib

    def chunk(kind, data, ok=True):
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc if ok else crc ^ 1)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    raw = b"".join(b"\x00" + b"\x80" * width for _ in range(min(height, 10)))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr, ihdr_crc_ok)
            + (chunk(b"IDAT", zlib.compress(raw)) if with_data else b"") + chunk(b"IEND", b""))


@pytest.mark.parametrize("name, data", [("0x0.png", _png(0, 0)), ("0x10.png", _png(0, 10)),
                                        ("crc.png", _png(64, 64, ihdr_crc_ok=False)),
                                        ("nodata.png", _png(64, 64, with_data=False))])
def test_broken_png_headers_give_only_our_message(tmp_path, name, data):
    # libpng printed "libpng error: Invalid IHDR data" (0 x 0), "IHDR: CRC error", and OpenCV
    # "[ WARN:0@...] ... PNG input buffer is incomplete" on stderr beside our own line
    img = tmp_path / name
    img.write_bytes(data)
    r = run_cli(["detect", img, "-o", tmp_path / "d.csv", "--quiet"])
    assert r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [f"{img}: unreadable image ({name}: cannot be read as an image)",
                                     "eyetohand detect: 1 image(s) without a target (use --allow-missing to accept)"]


def test_detect_radius_options_beyond_the_image(tmp_path, capsys):
    # --max-radius 100000 on a 600 x 400 image asked OpenCV for a 240003 x 240003 kernel (14 GB:
    # a traceback, or the process killed); --min-radius 1e6 shrank the image to nothing
    # (cv2.error traceback).  Now the first finds the circle as the default does, the second is
    # one line.
    import cv2
    from eyetohand.simulate.render import render_target
    img, _ = render_target(shape=(400, 600), center=(180.25, 140.5), radius=9.0, strip_angle=25.0, seed=3)
    p = tmp_path / "im.png"
    cv2.imwrite(str(p), img)
    rows = {}
    for extra in ([], ["--max-radius", "100000"], ["--max-radius", "1e308"]):
        out = tmp_path / "d.csv"
        assert main([str(a) for a in ["detect", p, "-o", out, "--quiet"] + extra]) == 0
        rows[tuple(extra)] = out.read_text().splitlines()[1]
    assert len(set(rows.values())) == 1, rows
    u, v = (float(t) for t in rows[()].split(",")[1:3])
    assert abs(u - 180.25) < 0.05 and abs(v - 140.5) < 0.05
    capsys.readouterr()
    refused(capsys, ["detect", p, "-o", tmp_path / "e.csv", "--min-radius", "1e6", "--max-radius", "1e7"],
            "`min_radius` 1e+06 px is more than half the 600 x 400 px image; no whole circle that large fits in it",
            None)
    assert not (tmp_path / "e.csv").exists()


@pytest.mark.parametrize("args, fragment", [
    # --n-check 100000000 grew the process past 17 GB before anything was written
    (["--n-check", "100000000"], "the number of points must be between 1 and 100000; got 100000000"),
    (["--n-check", "-3"], "the number of points must be between 1 and 100000; got -3"),
    (["--n", "100000000"], "the number of points must be between 1 and 100000; got 100000000"),
    (["--grid", "10000x10000"], "grid 10000x10000 has 100000000 points; at most 100000 (what a pair file may hold)"),
    (["--cell", "two-heights", "--n", "60000"], "120000 pairs over 2 heights; at most 100000"),
    (["--tool-offset", "5", "3", "--poses", "1000000"], "n_poses must be between 0 and 100000; got 1000000"),
    # NaN noise or offset gave "pair 0: u is nan", about a pair the user never wrote
    (["--pixel-noise", "nan"], "noise levels must be finite and >= 0; got pixel nan, robot 0.01"),
    (["--tool-offset", "5", "3", "--arc", "nan"], "arc nan"),
    (["--tool-offset", "nan", "3"], "the tool offset (2 numbers), arc and rz_ref must be finite; got offset (nan, 3.0)"),
])
def test_simulate_sizes_and_values_are_bounded(tmp_path, capsys, args, fragment):
    refused(capsys, ["simulate", "-o", tmp_path / "sim"] + args, fragment, tmp_path)
    assert not (tmp_path / "sim").exists()


@pytest.mark.slow
def test_simulate_at_the_row_limit_reads_back(tmp_path, capsys):
    assert main(["simulate", "-o", str(tmp_path / "sim"), "--cell", "two-heights", "--n", "50000", "--n-check", "1"]) == 0
    pairs = eh.load_pairs(tmp_path / "sim" / "calibration.csv")
    assert len(pairs) == 100000 and len(pairs.heights()) == 2


def test_lut_step_beyond_the_area(tmp_path, calfile, capsys):
    # --step 1e308 put nodes at 1e308 px: the table's error estimate overflowed to inf and nan
    hull = np.asarray(eh.Calibration.load(calfile).diagnostics["hull"])
    extent = float((hull.max(axis=0) - hull.min(axis=0)).max())
    refused(capsys, ["export", calfile, "--format", "lut", "--step", "1e308", "-o", tmp_path / "t.csv"],
            f"`step` 1e+308 px is larger than the calibrated area (bounding box of the calibration pixels' convex "
            f"hull), whose longer side is {extent:.4g} px", tmp_path)
    assert main(["export", str(calfile), "--format", "lut", "--step", repr(extent), "-o", str(tmp_path / "t.csv")]) == 0
    from eyetohand.exchange.lut import read_lut
    table = read_lut(tmp_path / "t.csv")
    assert table.step == extent and np.isfinite(table.x).all()
    # no cell of so coarse a table lies wholly inside the hull: said so, not written as nan
    text = (tmp_path / "t.csv").read_text()
    assert "# interpolation_error_max_inside = none (no cell has its four nodes inside the calibrated area)" in text
    assert "nan" not in text.lower()


@pytest.mark.parametrize("value", [None, float("nan"), "nan", True, float("inf")])
def test_history_with_a_number_edited_away(tmp_path, calfile, capsys, value):
    # a point's dy set to null, NaN or "nan" was read as nan: `history` printed it and plotted it
    hist = tmp_path / "h.jsonl"
    assert main(["verify", str(calfile), str(paper_csv("check")), "--history", str(hist)]) in (0, 1)
    rec = json.loads(hist.read_text())
    rec["points"][3]["dy"] = value
    hist.write_text(json.dumps(rec) + "\n")
    capsys.readouterr()
    refused(capsys, ["history", hist], f"h.jsonl line 1: points[3].dy must be a finite number; got {value!r}", tmp_path)
    # and verify refuses to append to it: the file stays as it is
    refused(capsys, ["verify", calfile, paper_csv("check"), "--history", hist], "points[3].dy", tmp_path)


def test_map_refuses_a_pixel_the_model_cannot_map(tmp_path, capsys):
    # a pixel at u = 1e9 through the pinhole model (its undistortion has no answer there): `map`
    # wrote x, y = nan with exit status 0; then a refusal of the non-finite position; now the
    # library refuses the pixel as beyond its lens's fold (tests/models/test_domain.py), and `map` names
    # the line of the points file
    from eyetohand.core.errors import MappingError
    from eyetohand.simulate import CELLS
    pairs, _ = CELLS["paper-like"]().calibration_pairs(seed=1)
    cal = eh.calibrate(pairs, model="pinhole-k1", optimizer="none")
    assert not np.isfinite(cal.model.forward(cal.model.params, np.array([[1e9, 800.0]]), np.zeros(1))).all()
    with pytest.raises(MappingError) as exc:
        cal.map([[1e9, 800.0]])
    assert exc.value.reason.startswith("pixel (1e+09, 800) is beyond the radius where the pinhole-k1 model's lens "
                                       "distortion folds back (")
    cfile = tmp_path / "cal.json"
    cal.save(cfile)
    pts = tmp_path / "pts.csv"
    pts.write_text("id,u,v\na,700,800\nb,1e9,800\n")
    out = tmp_path / "out.csv"
    out.write_text("precious")
    refused(capsys, ["map", cfile, pts, "-o", out], "pts.csv line 3: " + exc.value.reason, tmp_path)
    assert out.read_text() == "precious"
    # a map defined everywhere can still overflow far out (a cubic at u = 1e150): refused as not finite
    poly = eh.calibrate(pairs, model="poly3", outliers="none")
    with np.errstate(all="ignore"):
        assert not np.isfinite(poly.map([[1e150, 800.0]])).all()
    poly.save(cfile)
    pts.write_text("id,u,v\na,700,800\nb,1e150,800\n")
    refused(capsys, ["map", cfile, pts, "-o", out],
            "pts.csv line 3: pixel (1e+150, 800) maps to a position that is not finite (far outside the calibrated "
            "area, where the model has no answer); it cannot be mapped", tmp_path)
    assert out.read_text() == "precious"


@pytest.mark.parametrize("flag", ["--csv", "--plot", "--history"])
def test_verify_outputs_over_its_inputs(tmp_path, calfile, capsys, flag):
    # `verify cal.json check.csv --csv check.csv` replaced the fresh pairs with the table of their
    # errors (exit status 0); --plot and --history onto an input did the same
    check = tmp_path / "check.csv"
    check.write_bytes(paper_csv("check").read_bytes())
    refused(capsys, ["verify", calfile, check, flag, check], f"{check}: is also an input file ({check})", tmp_path)
    refused(capsys, ["verify", calfile, check, flag, calfile], f"{calfile}: is also an input file ({calfile})",
            tmp_path)


def test_verify_history_is_not_also_its_csv_and_history_plot_not_its_file(tmp_path, calfile, capsys):
    check = tmp_path / "check.csv"
    check.write_bytes(paper_csv("check").read_bytes())
    hist = tmp_path / "h.jsonl"
    assert main(["verify", str(calfile), str(check), "--history", str(hist)]) in (0, 1)
    capsys.readouterr()
    refused(capsys, ["verify", calfile, check, "--history", hist, "--csv", hist], "is also an input file", tmp_path)
    refused(capsys, ["history", hist, "--plot", hist], f"{hist}: is also an input file ({hist})", tmp_path)


def test_detect_overlays_never_replace_the_images(tmp_path, capsys):
    # `detect imgs --overlay imgs` replaced every calibration image with its overlay (exit 0)
    import cv2
    from eyetohand.simulate.render import render_target
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in range(2):
        img, _ = render_target(shape=(200, 300), center=(100.0 + 50 * k, 90.0), radius=9.0, seed=k)
        cv2.imwrite(str(imgs / f"im{k}.png"), img)
    refused(capsys, ["detect", imgs, "-o", tmp_path / "d.csv", "--overlay", imgs, "--quiet"],
            f"{imgs / 'im0.png'}: the overlay would replace the input image {imgs / 'im0.png'}; choose another "
            "--overlay folder", tmp_path)
    assert not (tmp_path / "d.csv").exists()
    assert main([str(a) for a in ["detect", imgs, "-o", tmp_path / "d.csv", "--overlay", tmp_path / "ov", "--quiet"]]) == 0
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == ["im0.png", "im1.png"]
