"""The calibration registry (eyetohand.registry) on SQLite and on a real PostgreSQL server.

Every test taking ``db_url`` runs twice: on a SQLite file and on a fresh database of the
throwaway PostgreSQL server of conftest.py (skipped, and said so at the end of the run, when
no server can be started; a failure under ``EYETOHAND_REQUIRE_POSTGRES=1``).
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port
import sqlalchemy as sa
from fastapi.testclient import TestClient

import eyetohand
from eyetohand import Calibration, calibrate, pairs_from_records
from eyetohand.registry import (SCHEMA_VERSION, Conflict, NeedsConfirmation, NoActiveCalibration, Registry,
                                UnknownCalibration, UnknownCell, export_folder, import_folder)
from eyetohand.registry import schema as S
from eyetohand.service import create_app

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

BASE = "http://127.0.0.1:8000"
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def paper_cal():
    return calibrate(eyetohand.data.datasets.paper().calibration, model="paper", optimizer="none")


def affine_cal(shift=(0.0, 0.0), angle_deg=0.0, n=12, seed=5) -> Calibration:
    """An exact affine calibration of x = 0.1 u + 50, y = -0.1 v + 300 (then rotated by ``angle_deg``
    about the image-area centre's robot point and shifted by ``shift``), from noise-free pairs."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform([100, 100], [1100, 900], size=(n, 2))
    xy = np.column_stack([0.1 * uv[:, 0] + 50, -0.1 * uv[:, 1] + 300])
    c = np.array([0.1 * 600 + 50, -0.1 * 500 + 300])
    a = np.radians(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    xy = (xy - c) @ R.T + c + np.asarray(shift)
    recs = [{"u": u, "v": v, "x": x, "y": y, "z": 10.0} for (u, v), (x, y) in zip(uv.tolist(), xy.tolist())]
    return calibrate(pairs_from_records({"units": "mm", "pairs": recs}), model="affine", optimizer="none")


@pytest.fixture()
def reg(db_url):
    r = Registry(db_url, cache_ttl=0)
    yield r
    r.close()


def check_consistent(reg: Registry) -> dict:
    """Every invariant of a registry: returns counts.  Each calibration parses and validates; each
    cell's active id is one of its own versions; versions are 1..n without gaps or repeats; the
    audit log has exactly one create/upload/import entry per stored calibration."""
    with reg.engine.connect() as conn:
        cals = conn.execute(sa.select(S.calibrations.c.id, S.calibrations.c.cell, S.calibrations.c.version,
                                      S.calibrations.c.json)).all()
        cells = conn.execute(sa.select(S.cells.c.name, S.cells.c.active_id)).all()
        made = conn.execute(sa.select(S.audit.c.calibration_id).where(
            S.audit.c.action.in_(("create", "upload", "import")))).scalars().all()
        deleted = conn.execute(sa.select(S.audit.c.calibration_id).where(S.audit.c.action == "delete")).scalars().all()
    by_cell: dict = {}
    for cid, cell, version, text in cals:
        Calibration.from_dict(json.loads(text))
        by_cell.setdefault(cell, []).append((version, cid))
    for name, active in cells:
        ids = {cid for _, cid in by_cell.get(name, [])}
        assert active is None or active in ids, (name, active)
        vers = sorted(v for v, _ in by_cell.get(name, []))
        assert len(vers) == len(set(vers))
    assert sorted(made) == sorted([c[0] for c in cals] + deleted)
    return {"calibrations": len(cals), "cells": {n: a for n, a in cells},
            "versions": {k: len(v) for k, v in by_cell.items()}}


# --------------------------------------------------------------------------- CRUD

def test_cells_versions_activate_delete(reg, paper_cal):
    assert reg.cells() == []
    reg.create_cell("line-3-pick", "pick station of line 3", actor="alice")
    with pytest.raises(Conflict, match="exists"):
        reg.create_cell("line-3-pick")
    with pytest.raises(eyetohand.core.errors.InputError, match="cell name"):
        reg.create_cell("bad name!")
    a = reg.add(paper_cal, cell="line-3-pick", actor="alice")          # the first version becomes active
    b = reg.add(affine_cal(), cell="line-3-pick", actor="bob")         # later ones do not, unless asked
    c = reg.add(paper_cal, cell="line-3-pick", activate=True, actor="bob")
    cell = reg.cell("line-3-pick")
    assert cell["active_id"] == c and [v["id"] for v in cell["versions"]] == [c, b, a]
    assert [v["version"] for v in cell["versions"]] == [3, 2, 1]
    assert [v["active"] for v in cell["versions"]] == [True, False, False]
    vb = cell["versions"][1]
    assert (vb["model"], vb["n"], vb["created_by"], vb["source"]) == ("affine", 12, "bob", "fit")
    assert vb["rms"] == pytest.approx(affine_cal().metrics["rms"], abs=0)
    assert vb["settings"] == {"name": "none", "seed": 0, "settings": {}}
    assert reg.cells() == [{"name": "line-3-pick", "description": "pick station of line 3",
                            "created": cell["created"], "active_id": c, "versions": 3}]
    # the active calibration resolves by the cell's name; an id resolves to itself.  b is of another
    # geometry than the paper calibration (another working height, another pixel area): refused
    # unless confirmed, and nothing changes
    with pytest.raises(NeedsConfirmation, match="of another geometry than v3 .* the active version of cell "
                                                "'line-3-pick': the heights differ") as refused:
        reg.activate("line-3-pick", b, actor="carol")
    assert refused.value.needs == "geometry" and reg.active_id("line-3-pick") == c
    assert reg.activate("line-3-pick", b, actor="carol", confirm="geometry")["active_id"] == b
    entry = reg.audit(cell="line-3-pick", limit=1)[0]
    assert (entry["action"], entry["detail"]["confirmed"], entry["detail"]["previous"]) == ("activate", "geometry", c)
    assert reg.resolve("line-3-pick").model.kind == "affine"
    assert reg.resolve(a).model.kind == "paper"
    with pytest.raises(UnknownCalibration):
        reg.resolve("no-such-thing")
    # another cell's version cannot be activated here; nor can the database be made to hold it
    reg.create_cell("line-4")
    d = reg.add(paper_cal, cell="line-4")
    with pytest.raises(Conflict, match="not a version of cell 'line-3-pick'"):
        reg.activate("line-3-pick", d)
    with pytest.raises(sa.exc.IntegrityError):
        with reg.write() as conn:
            conn.execute(S.cells.update().where(S.cells.c.name == "line-3-pick").values(active_id=d))
    assert reg.active_id("line-3-pick") == b
    # deleting the active version is refused, naming the cell; with deactivate the cell has none
    # and answers the one sentence; a cell with versions is not deleted
    with pytest.raises(Conflict, match="has 3 calibrations; delete them first \\(its active version"):
        reg.delete_cell("line-3-pick")
    with pytest.raises(NeedsConfirmation, match=f"^v2 \\({b}\\) is the active version of cell 'line-3-pick', "
                                                "the map the robot gets .*: activate another version first"):
        reg.delete(b, actor="carol")
    assert reg.active_id("line-3-pick") == b and b in reg.ids()
    reg.delete(b, actor="carol", deactivate=True)
    assert reg.active_id("line-3-pick") is None
    assert reg.audit(cell="line-3-pick", limit=1)[0]["detail"] == {"deactivated": True}
    with pytest.raises(NoActiveCalibration) as none:
        reg.resolve("line-3-pick")
    assert str(none.value) == ("cell 'line-3-pick' has no active calibration: activate a version "
                               "(eyetohand registry activate line-3-pick vN or the page's Activate)")
    assert reg.cell("line-3-pick")["no_active"] == str(none.value)
    with pytest.raises(Conflict, match="has 2 calibrations; delete them first$"):
        reg.delete_cell("line-3-pick")
    reg.delete(a)
    reg.delete(c)
    reg.delete_cell("line-3-pick", actor="carol")
    with pytest.raises(UnknownCell):
        reg.cell("line-3-pick")
    actions = [e["action"] for e in reg.audit(cell="line-3-pick", limit=100)]
    assert actions == ["delete-cell", "delete", "delete", "delete", "activate", "activate", "create", "create",
                       "activate", "create", "create-cell"]
    assert reg.audit(cell="line-3-pick", limit=2)[1]["calibration_id"] == c
    assert check_consistent(reg)["calibrations"] == 1


def test_upload_is_validated_and_stored_byte_for_byte(reg, paper_cal):
    reg.create_cell("cell-a")
    text = paper_cal.to_json()
    cid = reg.upload(text, cell="cell-a", actor="alice")
    assert reg.text(cid) == text and reg.info(cid)["source"] == "upload"
    data = json.loads(text)
    data["model"]["params"][0] *= 1.01
    with pytest.raises(eyetohand.core.errors.CalibrationFileError, match="edited or damaged"):
        reg.upload(json.dumps(data), cell="cell-a")
    with pytest.raises(eyetohand.core.errors.CalibrationFileError, match="not valid JSON"):
        reg.upload("{\"schema\": ", cell="cell-a")
    with pytest.raises(eyetohand.core.errors.CalibrationFileError, match="not a calibration file"):
        reg.upload("u,v,x,y,z\n", cell="cell-a")
    assert len(reg) == 1


def test_the_registry_reads_a_calibration_file_as_calibration_load_does(reg, paper_cal, tmp_path):
    """One loader (issue 19, point 5): an upload, a file the command line reads and a folder import
    refuse a bad calibration file with the same message, and a good one maps the same."""
    data = json.loads(paper_cal.to_json())
    data["model"]["params"][0] *= 1.01
    bad = [json.dumps(data), "{\"schema\": ", "u,v,x,y,z\n", "[1, 2]"]
    for i, text in enumerate(bad):
        path = tmp_path / f"bad{i}" / "20240101-000000-aaaaaa.json"
        path.parent.mkdir()
        path.write_text(text)
        with pytest.raises(eyetohand.core.errors.CalibrationFileError) as by_load:
            Calibration.load(path)
        with pytest.raises(eyetohand.core.errors.CalibrationFileError) as by_upload:
            reg.upload(text, source_name=path.name)
        assert str(by_upload.value) == str(by_load.value)
        assert import_folder(reg, path.parent).problems == [str(by_load.value)]
    assert len(reg) == 0
    cid = reg.upload(paper_cal.to_json())
    uv = np.array([[100.0, 200.0], [640.0, 480.0]])
    np.testing.assert_array_equal(reg.get(cid).map(uv), paper_cal.map(uv))


# --------------------------------------------------------------------------- concurrency

def test_concurrent_activations_and_versions_in_threads(db_url, paper_cal):
    regs = [Registry(db_url, cache_ttl=0) for _ in range(2)]        # two engines: two processes' pools
    regs[0].create_cell("busy")
    first = regs[0].add(paper_cal, cell="busy")
    errors: list = []
    made: list = []
    barrier = threading.Barrier(6)

    def work(k: int) -> None:
        r = regs[k % 2]
        try:
            barrier.wait()
            for i in range(8):
                cid = r.add(paper_cal, cell="busy", activate=(i % 2 == 0), actor=f"t{k}")
                made.append(cid)
                r.activate("busy", cid if i % 3 else first, actor=f"t{k}")
        except Exception as exc:  # noqa: BLE001 - any failure fails the test below
            errors.append(exc)
    ts = [threading.Thread(target=work, args=(k,)) for k in range(6)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(120)
    assert errors == []
    cell = regs[0].cell("busy")
    assert len(cell["versions"]) == 49 and {v["id"] for v in cell["versions"]} == set(made) | {first}
    assert sorted(v["version"] for v in cell["versions"]) == list(range(1, 50))
    assert sum(v["active"] for v in cell["versions"]) == 1
    n_activate = len([e for e in regs[0].audit(cell="busy", limit=1000) if e["action"] == "activate"])
    assert n_activate == 1 + 6 * 8 + 6 * 4                      # first version, every activate() and activate=True
    check_consistent(regs[0])
    for r in regs:
        r.close()


def _worker(url: str, cell: str, n: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HERE / "registry_worker.py"), url, cell, str(n)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


@pytest.mark.slow
def test_two_processes_add_and_activate_at_once(reg, db_url):
    reg.create_cell("shared")
    procs = [_worker(db_url, "shared", 25) for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    got = check_consistent(reg)
    assert got["versions"]["shared"] == 50
    cell = reg.cell("shared")
    assert sorted(v["version"] for v in cell["versions"]) == list(range(1, 51))
    assert sum(v["active"] for v in cell["versions"]) == 1
    actors = {v["created_by"] for v in cell["versions"]}
    assert len(actors) == 2                                         # both processes' versions are there


@pytest.mark.slow
def test_a_process_killed_mid_write_leaves_the_registry_consistent(reg, db_url):
    reg.create_cell("victim")
    for round_ in range(3):
        p = _worker(db_url, "victim", 0)                            # writes until killed
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        before = len(reg)
        t0 = time.monotonic()
        while len(reg) < before + 5 + 3 * round_:                   # let it write, then kill it mid-loop
            assert time.monotonic() - t0 < 60 and p.poll() is None
            time.sleep(0.01)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        got = check_consistent(reg)
        assert got["versions"]["victim"] >= before + 5
        assert got["cells"]["victim"] is not None                   # exactly one active (never zero here)
    if reg.dialect == "sqlite":
        with reg.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    # the registry still takes writes after the kills (no stale lock left behind)
    cid = reg.add(reg.resolve("victim"), cell="victim", activate=True)
    assert reg.active_id("victim") == cid


# --------------------------------------------------------------------------- import / export

def test_import_loses_nothing_and_export_is_byte_identical(reg, tmp_path, paper_cal):
    src = tmp_path / "old-data"
    src.mkdir()
    cals = {"20240101-000000-aaaaaa": paper_cal, "20240102-000000-bbbbbb": affine_cal(),
            "20240103-000000-cccccc": affine_cal(shift=(1, 2))}
    for cid, cal in cals.items():
        cal.save(src / f"{cid}.json")
    # a hand-formatted file (other indentation, key order): kept byte for byte too
    odd = json.dumps(json.loads(paper_cal.to_json()), sort_keys=True, separators=(",", ":"))
    (src / "hand-made.json").write_text(odd)
    (src / "broken.json").write_text("{\"schema\": ")
    (src / "not an id.json").write_text(paper_cal.to_json())
    (src / "jobs").mkdir()
    (src / "jobs" / "0123456789ab.json").write_text(json.dumps(
        {"id": "0123456789ab", "state": "running", "created": "2024-01-01T00:00:00+00:00", "request": {}}))
    rep = import_folder(reg, src, actor="test")
    assert sorted(rep.imported) == sorted([*cals, "hand-made"]) and rep.jobs == 1
    assert len(rep.problems) == 2 and any("broken.json: not valid JSON" in p for p in rep.problems)
    assert any("not an id.json" in p for p in rep.problems)
    again = import_folder(reg, src, actor="test")                   # idempotent
    assert again.imported == [] and sorted(again.skipped) == sorted(rep.imported)
    # a different file under a stored id is reported, not overwritten
    (src / "hand-made.json").write_text(paper_cal.to_json())
    third = import_folder(reg, src, actor="test")
    assert any("different calibration under id 'hand-made'" in p for p in third.problems)
    assert reg.text("hand-made") == odd
    out = tmp_path / "exported"
    assert sorted(export_folder(reg, out)) == sorted(rep.imported)
    for cid in cals:
        assert (out / f"{cid}.json").read_bytes() == (src / f"{cid}.json").read_bytes()
    assert (out / "hand-made.json").read_text() == odd
    # eyetohand map reads the exported files
    back = Calibration.load(out / "20240102-000000-bbbbbb.json")
    assert back.map([[600.0, 500.0]]).tolist() == affine_cal().map([[600.0, 500.0]]).tolist()
    (job,) = reg.job_records(jid="0123456789ab")
    assert job["state"] == "interrupted"
    assert check_consistent(reg)["calibrations"] == 4


def test_serve_imports_its_data_folder_once_on_first_start(tmp_path, paper_cal):
    data = tmp_path / "data"
    data.mkdir()
    paper_cal.save(data / "20240101-000000-aaaaaa.json")
    with TestClient(create_app(data), base_url=BASE) as c:
        assert [x["id"] for x in c.get("/api/calibrations").json()] == ["20240101-000000-aaaaaa"]
        entry = c.get("/api/audit").json()[0]
        assert entry["action"] == "import-folder" and entry["detail"]["imported"] == 1
        assert c.get("/api/calibrations/20240101-000000-aaaaaa").text == (data / "20240101-000000-aaaaaa.json").read_text()
        assert c.delete("/api/calibrations/20240101-000000-aaaaaa").status_code == 204
    with TestClient(create_app(data), base_url=BASE) as c:              # not imported again
        assert c.get("/api/calibrations").json() == []
        assert [e["action"] for e in c.get("/api/audit").json()] == ["delete", "import-folder", "import"]


def test_registry_cli_import_export_list(tmp_path, paper_cal, capsys):
    from eyetohand.cli import main as cli_main
    src = tmp_path / "old"
    src.mkdir()
    paper_cal.save(src / "20240101-000000-aaaaaa.json")
    db = f"sqlite:///{tmp_path / 'r.sqlite3'}"
    assert cli_main(["registry", "import", str(src), "--db", db, "--cell", "line-1"]) == 0
    assert "1 imported, 0 already there" in capsys.readouterr().out
    assert cli_main(["registry", "import", str(src), "--db", db, "--cell", "line-1"]) == 0
    assert "0 imported, 1 already there" in capsys.readouterr().out
    assert cli_main(["registry", "cells", "--db", db]) == 0
    assert "line-1" in capsys.readouterr().out
    assert cli_main(["registry", "list", "--db", db, "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert (row["id"], row["cell"], row["version"], row["source"]) == ("20240101-000000-aaaaaa", "line-1", 1, "import")
    assert cli_main(["registry", "export", str(tmp_path / "out"), "--db", db]) == 0
    assert (tmp_path / "out" / "20240101-000000-aaaaaa.json").read_bytes() == \
        (src / "20240101-000000-aaaaaa.json").read_bytes()
    (tmp_path / "pts.csv").write_text("u,v\n700,600\n")
    capsys.readouterr()
    assert cli_main(["map", str(tmp_path / "out" / "20240101-000000-aaaaaa.json"), str(tmp_path / "pts.csv")]) == 0
    x, y, z = paper_cal.map([[700.0, 600.0]])[0]
    row = capsys.readouterr().out.splitlines()[1].split(",")
    assert [float(t) for t in row[2:5]] == pytest.approx([x, y, z], abs=1e-6)      # printed with 6 decimals
    assert cli_main(["registry", "cells", "--db", f"sqlite:///{tmp_path / 'none' / 'r.sqlite3'}"]) == 2
    assert "no registry at" in capsys.readouterr().err and not (tmp_path / "none").exists()
    assert cli_main(["registry", "list", "--db", "nosuch"]) == 2
    assert "not a database URL" in capsys.readouterr().err
    assert cli_main(["registry", "list", "--db", "mysql://u@h/db"]) == 2
    assert "only sqlite and postgresql are supported" in capsys.readouterr().err


def test_registry_cli_add_activate_audit(tmp_path, paper_cal, capsys):
    """A calibration made by the CLI goes into a cell, a newer one becomes active, the operator rolls
    back to version 1, the audit log shows each step; bad input gets one line and exit 2, nothing
    changed."""
    from eyetohand.cli import main as cli_main
    from eyetohand.registry import Registry
    db = f"sqlite:///{tmp_path / 'r.sqlite3'}"
    f1, f2 = tmp_path / "a.json", tmp_path / "b.json"
    paper_cal.save(f1)
    other = affine_cal()
    other.save(f2)
    assert cli_main(["registry", "add", str(f1), "--cell", "line-1", "--db", db]) == 2
    assert "no registry at" in capsys.readouterr().err and not (tmp_path / "r.sqlite3").exists()
    assert cli_main(["registry", "add", str(f1), "--cell", "line-1", "--create", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "as version 1 of cell line-1 (active)" in out
    assert cli_main(["registry", "add", str(f1), "--cell", "line-2", "--db", db]) == 2
    assert "no cell 'line-2' in the registry; add --create" in capsys.readouterr().err
    assert cli_main(["registry", "add", str(f2), "--cell", "line-1", "--db", db]) == 0
    assert "(active)" not in capsys.readouterr().out                 # the cell has an active one already
    # the affine file is of another geometry (another working height and pixel area): --activate
    # alone is refused and stores nothing; --confirm-geometry activates it
    assert cli_main(["registry", "add", str(f2), "--cell", "line-1", "--activate", "--db", db]) == 2
    err = capsys.readouterr().err
    assert "the new calibration is of another geometry than v1" in err and err.strip().endswith("nothing was stored")
    assert cli_main(["registry", "add", str(f2), "--cell", "line-1", "--activate", "--confirm-geometry",
                     "--db", db]) == 0
    assert "as version 3 of cell line-1 (active)" in capsys.readouterr().out
    reg = Registry(db)
    try:
        v = {x["version"]: x["id"] for x in reg.cell("line-1")["versions"]}
        assert reg.active_id("line-1") == v[3]
        assert reg.text(v[1]) == f1.read_text()                       # stored byte for byte
    finally:
        reg.close()
    # activate prints what changes for the robot first; --dry-run only that
    assert cli_main(["registry", "activate", "line-1", "v1", "--dry-run", "--db", db]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"activating v1 ({v[1]}) in cell 'line-1' replaces v3 ({v[3]}) as the map of cell 'line-1'")
    assert f"  heights:    working height z = 10 mm in use, working height z = 167.417 mm in {v[1]}\n" in out
    assert "  differs:    the heights differ" in out and "  difference: " in out
    assert cli_main(["registry", "activate", "line-1", "v1", "--db", db]) == 2
    assert "is of another geometry than v3" in capsys.readouterr().err
    assert cli_main(["registry", "activate", "line-1", "v1", "--confirm-geometry", "--db", db]) == 0
    assert f"active {v[1]} (was {v[3]})" in capsys.readouterr().out
    assert cli_main(["registry", "activate", "line-1", v[2], "--confirm-geometry", "--db", db]) == 0
    capsys.readouterr()
    reg = Registry(db)
    try:
        assert reg.active_id("line-1") == v[2]
        assert reg.resolve("line-1").map([[700.0, 600.0]]).tolist() == other.map([[700.0, 600.0]]).tolist()
    finally:
        reg.close()
    assert cli_main(["registry", "audit", "--cell", "line-1", "--json", "--db", db]) == 0
    acts = [(e["action"], e["calibration_id"]) for e in json.loads(capsys.readouterr().out)]
    assert acts[:3] == [("activate", v[2]), ("activate", v[1]), ("activate", v[3])]
    assert ("create-cell", None) == acts[-1]
    # bad input: one line on stderr, exit 2, nothing changed
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "eyetohand-calibration", "model": {"kind": "nosuch"}}')
    for argv, msg in ((["add", str(bad), "--cell", "line-1"], "bad.json"),
                      (["add", str(tmp_path / "missing.json"), "--cell", "line-1"], "missing.json"),
                      (["activate", "line-1", "v9"], "has no version 'v9'"),
                      (["activate", "nosuch", "v1"], "nosuch"),
                      (["delete", "v2", "--cell", "line-1"], f"v2 ({v[2]}) is the active version of cell 'line-1'"),
                      (["delete", "nosuch"], "no calibration with id 'nosuch'"),
                      (["audit", "--limit", "0"], "--limit")):
        assert cli_main(["registry", *argv, "--db", db]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)
    reg = Registry(db)
    try:
        assert len(reg.cell("line-1")["versions"]) == 3 and reg.active_id("line-1") == v[2]
    finally:
        reg.close()
    # deleting a version the robot does not use; then the active one, knowingly: the cell says so
    assert cli_main(["registry", "delete", v[1], "--db", db]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"v1 ({v[1]}) is not the active version of cell 'line-1'; the map of cell 'line-1'")
    assert out.strip().endswith(f"deleted {v[1]}")
    none = ("cell 'line-1' has no active calibration: activate a version (eyetohand registry activate line-1 vN "
            "or the page's Activate)")
    assert cli_main(["registry", "delete", "v2", "--cell", "line-1", "--deactivate", "--db", db]) == 0
    assert capsys.readouterr().out.strip().endswith(f"deleted {v[2]}; {none}")
    assert cli_main(["registry", "cells", "--db", db]) == 0
    assert f"line-1                     1 versions  {none}" in capsys.readouterr().out
    assert cli_main(["registry", "audit", "--cell", "line-1", "--json", "--db", db]) == 0
    acts = json.loads(capsys.readouterr().out)
    assert [(e["action"], e["calibration_id"], e["detail"]) for e in acts[:2]] == [
        ("delete", v[2], {"deactivated": True}), ("delete", v[1], {})]


# --------------------------------------------------------------------------- schema versions

def test_an_older_schema_is_upgraded_with_its_data(db_url, paper_cal):
    eng = sa.create_engine(db_url)
    assert S.upgrade(eng, target=1) == [1]
    text = paper_cal.to_json()
    with eng.begin() as conn:                                       # a version-1 registry, as v1 code wrote it
        conn.execute(sa.text("INSERT INTO cells (name, description, created) VALUES ('old', '', '2024')"))
        conn.execute(sa.text(
            "INSERT INTO calibrations (id, cell, version, json, created, stored, created_by, source, model, units, "
            "n, rms, max) VALUES ('v1cal', 'old', 1, :j, '2024', '2024', 'someone', 'fit', 'paper', 'mm', 16, "
            ":rms, :max)"), {"j": text, "rms": paper_cal.metrics["rms"], "max": paper_cal.metrics["max"]})
        conn.execute(sa.text("UPDATE cells SET active_id = 'v1cal' WHERE name = 'old'"))
    with eng.connect() as conn:
        assert "settings" not in {c["name"] for c in sa.inspect(conn).get_columns("calibrations")}
        assert not sa.inspect(conn).has_table("verifications")
    eng.dispose()
    reg = Registry(db_url)                                          # opening upgrades it
    with reg.engine.connect() as conn:
        assert S.current_version(conn) == SCHEMA_VERSION == 3
        assert [r[0] for r in conn.execute(sa.select(S.schema_version.c.version).order_by("version"))] == [1, 2, 3]
        insp = sa.inspect(conn)
        for table in S.metadata.sorted_tables:                       # the upgraded schema is the current one
            assert {c["name"] for c in insp.get_columns(table.name)} == set(table.c.keys()), table.name
    assert reg.text("v1cal") == text and reg.active_id("old") == "v1cal"
    assert reg.info("v1cal")["settings"] == {"name": "none", "seed": 0, "settings": {}}
    # step 3 fills the expected error on new points from the file (its cross-validation here)
    want = paper_cal.expected_error()
    assert want.method == "cross-validation"
    assert reg.info("v1cal")["expected_rms"] == pytest.approx(want.rms, rel=1e-12)
    assert reg.info("v1cal")["expected_how"] == want.how == "leave-one-out"
    v = reg.add_verification("v1cal", {"verified": "2024-02-01", "passed": True, "rms": 0.1, "max": 0.2, "n": 3,
                                       "verdict": "pass", "pattern": {"kind": "none", "text": "no pattern"}})
    assert reg.verifications(cell="old")[0]["id"] == v
    reg.close()
    # a database written by a newer eyetohand is refused with a message
    eng = sa.create_engine(db_url)
    with eng.begin() as conn:
        conn.execute(S.schema_version.insert().values(version=SCHEMA_VERSION + 1, applied="later"))
    eng.dispose()
    with pytest.raises(eyetohand.registry.RegistryError, match="schema version 4; this eyetohand reads up to 3"):
        Registry(db_url)


# --------------------------------------------------------------------------- the HTTP API on both databases

@pytest.fixture()
def api(db_url, tmp_path):
    with TestClient(create_app(tmp_path / "data", db=db_url), base_url=BASE) as c:
        yield c


def test_cell_endpoints(api, paper_cal):
    assert api.post("/api/cells", json={"name": "line-3-pick", "description": "pick"}).status_code == 201
    r = api.post("/api/cells", json={"name": "line-3-pick"})
    assert r.status_code == 409 and "exists" in r.json()["detail"]
    r = api.post("/api/cells", json={"name": "../etc"})
    assert r.status_code == 422 and "cell name" in r.json()["detail"]
    # upload a calibration file; a damaged one is 422 naming the problem
    r = api.post("/api/cells/line-3-pick/calibrations", content=paper_cal.to_json(),
                 headers={"content-type": "application/json", "x-eyetohand-user": "alice"})
    assert r.status_code == 201
    up = r.json()["id"]
    bad = json.loads(paper_cal.to_json())
    del bad["metrics"]
    r = api.post("/api/cells/line-3-pick/calibrations", json=bad)
    assert r.status_code == 422 and r.json()["detail"] == "upload.json: missing 'metrics'"
    assert api.post("/api/cells/nope/calibrations", content=paper_cal.to_json(),
                    headers={"content-type": "application/json"}).status_code == 404
    # a fit into the cell, activated on request: of another geometry than the paper version (another
    # working height and pixel area), so it is kept as the cell's next version, not activated (409)
    recs = [{"u": p[0], "v": p[1], "x": q[0], "y": q[1], "z": q[2]}
            for p, q in zip(affine_cal().pairs.uv.tolist(), affine_cal().pairs.xyz.tolist())]
    r = api.post("/api/calibrations", json={"pairs": recs, "model": "affine", "optimizer": "none",
                                            "cell": "line-3-pick", "activate": True})
    assert r.status_code == 409
    fit = api.get("/api/cells/line-3-pick").json()["versions"][0]["id"]
    assert r.json()["detail"].startswith(f"stored as version v2 ({fit}) of cell 'line-3-pick' but not activated: "
                                         f"the new calibration is of another geometry than v1 ({up})")
    assert api.get("/api/cells/line-3-pick").json()["active_id"] == up
    r = api.post("/api/cells/line-3-pick/activate?confirm=geometry", json={"id": fit})
    assert r.status_code == 200 and r.json()["active_id"] == fit
    assert api.post("/api/calibrations", json={"pairs": recs, "model": "affine", "optimizer": "none",
                                               "cell": "nope"}).status_code == 404
    cell = api.get("/api/cells/line-3-pick").json()
    assert cell["active_id"] == fit and [v["id"] for v in cell["versions"]] == [fit, up]
    assert cell["versions"][1]["created_by"] == "alice" and cell["versions"][1]["model"] == "paper"
    assert api.get("/api/cells").json() == [{"name": "line-3-pick", "description": "pick", "created": cell["created"],
                                             "active_id": fit, "versions": 2}]
    # the cell's map is its active calibration's map
    pts = {"points": [{"u": 700.0, "v": 600.0}, {"u": 300.0, "v": 200.0}]}
    want = api.post(f"/api/calibrations/{fit}/map", json=pts).json()
    assert api.post("/api/cells/line-3-pick/map", json=pts).json() == want
    r = api.post("/api/cells/line-3-pick/activate", json={"id": up})
    assert r.status_code == 409 and "is of another geometry than v2" in r.json()["detail"]
    assert api.post("/api/cells/line-3-pick/activate?confirm=yes", json={"id": up}).status_code == 422
    r = api.post("/api/cells/line-3-pick/activate?confirm=geometry", json={"id": up})
    assert r.status_code == 200 and r.json()["active_id"] == up
    assert api.post("/api/cells/line-3-pick/map", json=pts).json() == api.post(f"/api/calibrations/{up}/map",
                                                                                 json=pts).json()
    assert api.post("/api/cells/line-3-pick/activate", json={"id": "nope"}).status_code == 404
    assert api.post("/api/cells/nope/map", json=pts).status_code == 404
    # a version of another cell, or a calibration of none, is not this cell's
    other = api.post("/api/calibrations", json={"pairs": recs, "model": "affine", "optimizer": "none"}).json()["id"]
    r = api.post("/api/cells/line-3-pick/activate", json={"id": other})
    assert r.status_code == 409 and "not a version" in r.json()["detail"]
    assert api.delete("/api/cells/line-3-pick").status_code == 409
    log = api.get("/api/audit?cell=line-3-pick&limit=3").json()
    assert [e["action"] for e in log] == ["activate", "activate", "create"]
    assert log[0]["calibration_id"] == up and log[0]["detail"]["previous"] == fit
    assert log[0]["detail"]["confirmed"] == "geometry" and log[0]["detail"]["differs"][0].startswith("the heights differ")
    assert api.post("/api/cells", json={"name": "empty"}).status_code == 201
    assert api.delete("/api/cells/empty").status_code == 204
    assert api.get("/api/cells/empty").status_code == 404


def _clip(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the convex polygon ``subject`` clipped by the convex ``clip`` (both
    counter-clockwise), in float64 -- the reference for the service's float32 OpenCV corners."""
    out = [np.asarray(p, float) for p in subject]
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        side = lambda p: (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])  # noqa: E731
        src, out = out, []
        for j in range(len(src)):
            p, q = src[j], src[(j + 1) % len(src)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if sp * sq < 0:
                out.append(p + (q - p) * (sp / (sp - sq)))
    return np.array(out)


def test_compare_two_versions_against_the_exact_difference(api):
    api.post("/api/cells", json={"name": "c"})
    a = affine_cal()
    b = affine_cal(shift=(0.3, -0.4))                               # the map moves by 0.5 mm everywhere
    r = affine_cal(angle_deg=1.0, seed=9)                           # a rotation: largest at a corner
    ids = [api.post("/api/cells/c/calibrations", content=cal.to_json(),
                    headers={"content-type": "application/json"}).json()["id"] for cal in (a, b, r)]
    out = api.get(f"/api/cells/c/compare?a={ids[0]}&b={ids[1]}").json()
    assert out["units"] == "mm" and out["grid"] == 41 and out["points"] > 41 * 41 // 2   # the grid points inside the area, and its corners
    assert out["max_difference"] == pytest.approx(0.5, abs=1e-9)
    assert out["rms_difference"] == pytest.approx(0.5, abs=1e-9)
    out = api.get(f"/api/cells/c/compare?a={ids[0]}&b={ids[2]}").json()
    # over the area both cover: |R p - p| for a rotation by 1 degree about the robot point of pixel
    # (600, 500) is 2 sin(0.5 deg) |p - c|, largest at a corner of the common area (the hulls'
    # intersection, computed here with shapely-free exact arithmetic: clip a's hull by r's)
    corners = _clip(a.hull(), r.hull())
    dist = np.linalg.norm((corners - [600, 500]) * 0.1, axis=1)
    assert out["max_difference"] == pytest.approx(2 * np.sin(np.radians(0.5)) * dist.max(), rel=1e-6)
    assert out["at_pixel"] == pytest.approx(corners[np.argmax(dist)].tolist(), abs=1e-3)
    assert out["area"] == pytest.approx([*corners.min(axis=0), *corners.max(axis=0)], abs=1e-3)
    assert a.inside([out["at_pixel"]], 1e-2)[0] and r.inside([out["at_pixel"]], 1e-2)[0]
    other = api.post("/api/calibrations", json={"pairs": eyetohand.data.datasets.paper().calibration.to_records(),
                                                "model": "paper", "optimizer": "none"}).json()["id"]
    assert api.get(f"/api/cells/c/compare?a={ids[0]}&b={other}").status_code == 409


def test_verifications_are_kept_per_cell(api, paper_cal):
    api.post("/api/cells", json={"name": "v"})
    cid = api.post("/api/cells/v/calibrations", content=paper_cal.to_json(),
                   headers={"content-type": "application/json"}).json()["id"]
    check = eyetohand.data.datasets.paper().check.to_records()
    r1 = api.post(f"/api/calibrations/{cid}/verify", json={"pairs": check})
    r2 = api.post(f"/api/calibrations/{cid}/verify", json={"pairs": check, "tolerance": 1e-6})
    assert r1.status_code == r2.status_code == 200
    hist = api.get("/api/cells/v/verifications").json()
    assert [h["calibration_id"] for h in hist] == [cid, cid]
    assert [h["status"] for h in hist] == [r1.json()["verdict"], "fail"]
    assert hist[0]["rms"] == r1.json()["rms"] and hist[0]["diagnosis"] == r1.json()["pattern"]["kind"]
    assert hist[0]["time"] == r1.json()["verified"] and hist[1]["tolerance"] == 1e-6
    full = api.get(r1.headers["location"]).json()
    assert full == r1.json()
    assert api.get("/api/cells/nope/verifications").status_code == 404
    assert [e["action"] for e in api.get("/api/audit?cell=v&limit=2").json()] == ["verify", "verify"]


# --------------------------------------------------------------------------- real processes



def _serve(db_url: str, data: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "eyetohand", "serve", "--port", str(port), "--data-dir", str(data),
                             "--db", db_url, *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    t0 = time.monotonic()
    while True:
        try:
            if _call(port, "GET", "/api/health")[0] == 200:
                return proc, port
        except OSError:
            pass
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() - t0 < 30, "server did not start"
        time.sleep(0.1)


def _call(port: int, method: str, path: str, payload=None, raw: str | None = None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    body = raw if raw is not None else (None if payload is None else json.dumps(payload))
    c.request(method, path, body=body, headers={"content-type": "application/json"})
    r = c.getresponse()
    data = r.read()
    return r.status, (json.loads(data) if data else None)


@pytest.mark.slow
def test_two_serve_processes_on_one_database(db_url, tmp_path, paper_cal):
    ttl = 0.3
    a, pa = _serve(db_url, tmp_path / "a", "--cache-ttl", str(ttl))
    b, pb = _serve(db_url, tmp_path / "b", "--cache-ttl", str(ttl))
    try:
        assert _call(pa, "POST", "/api/cells", {"name": "line-1", "description": "shared"})[0] == 201
        assert _call(pb, "POST", "/api/cells", {"name": "line-1"})[0] == 409        # B sees A's cell
        s, v1 = _call(pa, "POST", "/api/cells/line-1/calibrations", raw=paper_cal.to_json())
        assert s == 201
        s, v2 = _call(pb, "POST", "/api/cells/line-1/calibrations", raw=affine_cal().to_json())
        assert s == 201
        ca, cb = _call(pa, "GET", "/api/cells/line-1")[1], _call(pb, "GET", "/api/cells/line-1")[1]
        assert ca == cb and [v["id"] for v in ca["versions"]] == [v2["id"], v1["id"]]
        assert ca["active_id"] == v1["id"]
        pts = {"points": [{"u": 700.0, "v": 600.0}]}
        want1 = paper_cal.map([[700.0, 600.0]])[0].tolist()
        want2 = affine_cal().map([[700.0, 600.0]])[0].tolist()
        got = _call(pa, "POST", "/api/cells/line-1/map", pts)[1]["points"][0]
        assert [got["x"], got["y"], got["z"]] == pytest.approx(want1, abs=1e-9)
        # B activates version 2 (of another geometry: confirmed); A's map follows within the cache time
        assert _call(pb, "POST", "/api/cells/line-1/activate?confirm=geometry", {"id": v2["id"]})[0] == 200
        time.sleep(ttl + 0.1)
        got = _call(pa, "POST", "/api/cells/line-1/map", pts)[1]["points"][0]
        assert [got["x"], got["y"], got["z"]] == pytest.approx(want2, abs=1e-9)
        assert _call(pa, "GET", "/api/audit?cell=line-1&limit=1")[1][0]["action"] == "activate"
    finally:
        for p in (a, b):
            p.terminate()
            p.wait(10)


@pytest.mark.slow
def test_a_job_of_a_killed_server_is_interrupted_not_404(db_url, tmp_path):
    recs = eyetohand.data.datasets.paper().calibration.to_records()
    body = {"pairs": recs, "model": "paper", "optimizer": "pso", "seed": 0,
            "settings": {"n_generations": 100000, "patience": 100000, "n_particles": 20}}
    a, pa = _serve(db_url, tmp_path / "a")
    try:
        s, job = _call(pa, "POST", "/api/jobs", body)
        assert s == 202
        t0 = time.monotonic()
        while _call(pa, "GET", f"/api/jobs/{job['id']}")[1]["state"] != "running":
            assert time.monotonic() - t0 < 30
            time.sleep(0.05)
    finally:
        a.send_signal(signal.SIGKILL)
        a.wait(10)
    b, pb = _serve(db_url, tmp_path / "b")
    try:
        s, j = _call(pb, "GET", f"/api/jobs/{job['id']}")
        assert s == 200 and j["state"] == "interrupted" and "stopped before" in j["error"]
        assert job["id"] in [x["id"] for x in _call(pb, "GET", "/api/jobs")[1]]
    finally:
        b.terminate()
        b.wait(10)


def test_a_fresh_cache_maps_without_touching_the_database(db_url, tmp_path, paper_cal):
    with TestClient(create_app(tmp_path / "data", db=db_url, cache_ttl=60), base_url=BASE) as c:
        c.post("/api/cells", json={"name": "hot"})
        cid = c.post("/api/cells/hot/calibrations", content=paper_cal.to_json(),
                     headers={"content-type": "application/json"}).json()["id"]
        reg = c.app.state.registry
        pts = {"points": [{"u": 700.0, "v": 600.0}]}
        want = c.post(f"/api/calibrations/{cid}/map", json=pts).json()
        assert c.post("/api/cells/hot/map", json=pts).json() == want
        statements: list[str] = []
        sa.event.listen(reg.engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
        for _ in range(25):
            assert c.post(f"/api/calibrations/{cid}/map", json=pts).json() == want
            assert c.post("/api/cells/hot/map", json=pts).json() == want
            assert reg.resolve("hot") is reg.resolve(cid)
        assert statements == []                                     # not one query for 75 look-ups
        # once the trust has run out, one query re-reads the active id (and one the calibration's existence)
        reg.cache_ttl = 0
        assert c.post("/api/cells/hot/map", json=pts).json() == want
        queries = [s for s in statements if s.strip().upper() != "BEGIN"]       # SQLite's BEGIN is a statement
        assert len(queries) == 2 and all(q.lstrip().upper().startswith("SELECT") for q in queries), queries


def test_upload_names_the_file_in_its_message(api, paper_cal):
    api.post("/api/cells", json={"name": "named"})
    d = json.loads(paper_cal.to_json())
    d["metrics"]["rms"] *= 2                                       # the file no longer matches its pairs
    r = api.post("/api/cells/named/calibrations?filename=line-3.json", content=json.dumps(d),
                 headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"].startswith("line-3.json: ")
    r = api.post("/api/cells/named/calibrations", content=json.dumps(d), headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"].startswith("upload.json: ")
    for bad in ("a/b.json", "x" * 256):                           # no folder in a name, bounded
        r = api.post("/api/cells/named/calibrations", params={"filename": bad}, content=paper_cal.to_json(),
                     headers={"content-type": "application/json"})
        assert r.status_code == 422 and "filename" in r.text
    assert api.get("/api/cells/named").json()["versions"] == []


# --------------------------------------------------------------------------- actions that change what the robot gets

def _area(poly: np.ndarray) -> float:
    """Shoelace area of a polygon (M, 2): the reference for the service's OpenCV areas."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _upload(api, cell, cal, **params):
    return api.post(f"/api/cells/{cell}/calibrations", params=params, content=cal.to_json(),
                    headers={"content-type": "application/json"})


def test_activate_preview_against_the_exact_difference(api):
    """The preview of an activation: the cell, the version in use, units, heights, the calibrated
    areas (against a float64 polygon clip) and the largest difference of the maps (a 0.5 mm shift:
    0.5 everywhere; a 1 degree rotation: 2 sin(0.5 deg) |p - c| at the farthest corner of the common
    area); nothing changes until the activation is sent."""
    api.post("/api/cells", json={"name": "press-3"})
    a, b, r = affine_cal(), affine_cal(shift=(0.3, -0.4)), affine_cal(angle_deg=1.0, seed=9)
    ids = [_upload(api, "press-3", cal).json()["id"] for cal in (a, b, r)]
    pv = api.get("/api/cells/press-3/activate-preview", params={"version": "v2"}).json()
    assert (pv["action"], pv["cell"], pv["target"]["id"], pv["active"]["id"], pv["after"]) == \
        ("activate", "press-3", ids[1], ids[0], ids[1])
    assert pv["changes_map"] and pv["needs"] is None and pv["refusal"] is None and pv["differs"] == []
    assert pv["message"] == (f"activating v2 ({ids[1]}) in cell 'press-3' replaces v1 ({ids[0]}) as the map of cell "
                             "'press-3' (POST /api/cells/press-3/map, robot link MAP press-3); over their common "
                             "area the maps differ by at most 0.5 mm (rms 0.5 mm)")
    assert pv["difference"]["max_difference"] == pytest.approx(0.5, abs=1e-9)
    assert pv["difference"]["rms_difference"] == pytest.approx(0.5, abs=1e-9)
    g = pv["geometry"]
    assert g["units"] == {"in_use": "mm", "other": "mm"}
    assert g["heights"]["in_use"] == g["heights"]["other"] == {"multi_height": False, "z": [10.0, 10.0]}
    assert g["area"]["in_use_px2"] == pytest.approx(_area(a.hull()), rel=1e-6)
    assert g["area"]["covered"] == pytest.approx(1.0, abs=1e-6)
    # the rotated version, calibrated on other pixels: its area covers the clip of the two hulls
    pv = api.get("/api/cells/press-3/activate-preview", params={"version": ids[2]}).json()
    corners = _clip(a.hull(), r.hull())
    dist = np.linalg.norm((corners - [600, 500]) * 0.1, axis=1)
    assert pv["difference"]["max_difference"] == pytest.approx(2 * np.sin(np.radians(0.5)) * dist.max(), rel=1e-6)
    assert pv["difference"]["at_pixel"] == pytest.approx(corners[np.argmax(dist)].tolist(), abs=1e-3)
    assert pv["geometry"]["area"]["common_px2"] == pytest.approx(_area(corners), rel=1e-5)
    covered = _area(corners) / _area(a.hull())
    assert pv["geometry"]["area"]["covered"] == pytest.approx(covered, rel=1e-5)
    assert covered == pytest.approx(0.8176, abs=1e-4)      # above MIN_COVER = 0.8: the same pixel area
    assert pv["needs"] is None and pv["differs"] == []
    assert api.get("/api/cells/press-3").json()["active_id"] == ids[0]          # a preview changes nothing
    assert api.post("/api/cells/press-3/activate", json={"id": ids[2]}).json()["active_id"] == ids[2]
    pts = {"points": [{"u": 600.0, "v": 500.0}, {"u": 250.0, "v": 800.0}]}
    assert api.post("/api/cells/press-3/map", json=pts).json() == api.post(f"/api/calibrations/{ids[2]}/map",
                                                                             json=pts).json()
    # the preview is the library's
    reg = api.app.state.registry
    assert reg.preview_activation("press-3", "v2").to_dict() == \
        api.get("/api/cells/press-3/activate-preview", params={"version": "v2"}).json()
    r404 = api.get("/api/cells/press-3/activate-preview", params={"version": "nope"})
    assert r404.status_code == 404 and r404.json()["detail"] == "no calibration with id 'nope'"
    assert api.get("/api/cells/press-3/activate-preview", params={"version": "v9"}).status_code == 422


def _multiheight_cal() -> Calibration:
    """An exact multi-height calibration of a camera looking straight down from z = 1000 (f = 1000 px),
    pairs at z = 0 and z = 50 over the pixels of affine_cal()."""
    rng = np.random.default_rng(5)
    uv = rng.uniform([100, 100], [1100, 900], size=(24, 2))
    z = np.repeat([0.0, 50.0], 12)
    x, y = (uv[:, 0] - 600) * (1000 - z) / 1000 + 100, -(uv[:, 1] - 500) * (1000 - z) / 1000 + 200
    recs = [{"u": p, "v": q, "x": s, "y": t, "z": h} for (p, q), s, t, h in zip(uv.tolist(), x, y, z)]
    return calibrate(pairs_from_records({"units": "mm", "pairs": recs}), model="multiheight", optimizer="none")


def _metres(cal: Calibration) -> Calibration:
    p = cal.pairs
    recs = [{"u": u, "v": v, "x": x / 1000, "y": y / 1000, "z": z / 1000} for (u, v), (x, y, z) in
            zip(p.uv.tolist(), p.xyz.tolist())]
    return calibrate(pairs_from_records({"units": "m", "pairs": recs}), model=cal.model.kind, optimizer="none")


def _moved(cal: Calibration, du: float) -> Calibration:
    p = cal.pairs
    recs = [{"u": u + du, "v": v, "x": x, "y": y, "z": z} for (u, v), (x, y, z) in zip(p.uv.tolist(), p.xyz.tolist())]
    return calibrate(pairs_from_records({"units": "mm", "pairs": recs}), model=cal.model.kind, optimizer="none")


@pytest.mark.parametrize("kind", ["units", "heights", "multi-height", "area"])
def test_activating_another_geometry_needs_its_confirmation(api, kind):
    """A version in other units, at another height (or at several), or calibrated on another part of the
    image is refused, naming the cell and what differs, until confirmed; an upload with activate=true
    likewise (nothing stored); each is audited."""
    base = affine_cal()
    at_60 = lambda: calibrate(pairs_from_records({"units": "mm", "pairs": [  # noqa: E731
        {**r, "z": 60.0} for r in base.pairs.to_records()]}), model="affine", optimizer="none")
    other = {"units": lambda: _metres(base), "heights": at_60, "multi-height": _multiheight_cal,
             "area": lambda: _moved(base, 600.0)}[kind]()
    want = {"units": "the units differ: mm in use, m in this version (every coordinate the robot receives would be "
                     "in m)",
            "heights": "the heights differ: the version in use maps at the one working height z = 10 mm, this "
                       "version at the one working height z = 60 mm",
            "multi-height": "the heights differ: the version in use maps at the one working height z = 10 mm, this "
                            "version at z = 0 to 50 mm",
            "area": "this version's calibrated area covers"}[kind]
    api.post("/api/cells", json={"name": "press-3"})
    v1 = _upload(api, "press-3", base).json()["id"]
    v2 = _upload(api, "press-3", other).json()["id"]
    pv = api.get("/api/cells/press-3/activate-preview", params={"version": v2}).json()
    assert pv["needs"] == "geometry" and pv["differs"][0].startswith(want), pv["differs"]
    if kind == "area":
        covered = _area(_clip(base.hull(), other.hull())) / _area(base.hull())
        assert pv["differs"] == [f"this version's calibrated area covers {covered:.0%} of the area the version in use "
                                 "was calibrated on: the robot's points in the rest of it would be extrapolated"]
    if kind == "units":
        assert pv["difference"] is None and pv["not_compared"].startswith("the calibrations are in different units")
    else:
        assert pv["difference"]["max_difference"] > 0
    r = api.post("/api/cells/press-3/activate", json={"id": v2})
    assert r.status_code == 409 and r.json()["detail"] == pv["refusal"]
    assert r.json()["detail"].startswith(f"v2 ({v2}) is of another geometry than v1 ({v1}), the active version of "
                                         f"cell 'press-3': {want}")
    assert api.get("/api/cells/press-3").json()["active_id"] == v1
    # an upload that asks to be active: refused whole, then stored and activated when confirmed
    r = _upload(api, "press-3", other, activate="true")
    assert r.status_code == 409 and r.json()["detail"].startswith("the new calibration is of another geometry")
    assert r.json()["detail"].endswith("; nothing was stored") and len(api.get("/api/cells/press-3").json()["versions"]) == 2
    r = _upload(api, "press-3", other, activate="true", confirm="geometry")
    assert r.status_code == 201
    cell = api.get("/api/cells/press-3").json()
    assert cell["active_id"] == r.json()["id"] and len(cell["versions"]) == 3
    entry = api.get("/api/audit", params={"cell": "press-3", "limit": 1}).json()[0]
    assert (entry["action"], entry["detail"]["confirmed"], entry["detail"]["previous"]) == ("activate", "geometry", v1)
    assert entry["detail"]["differs"] == pv["differs"]
    # back to v1 needs it too (the geometry differs both ways); the same geometry does not
    assert api.post("/api/cells/press-3/activate", json={"id": v1}).status_code == 409
    assert api.post("/api/cells/press-3/activate", json={"id": v2}).status_code == 200
    assert api.post("/api/cells/press-3/activate?confirm=geometry", json={"id": v1}).status_code == 200


def test_deleting_the_active_version_needs_deactivate_and_the_cell_says_so(api, capsys):
    """Deleting the active version is refused in the library, over HTTP and on the command line, naming
    the cell; with the explicit flag the cell has no active calibration, and its map, the robot link's
    MAP of its name, the cell and the command line answer one sentence."""
    from eyetohand.cli import main as cli_main
    from eyetohand.service.robotlink import RobotLink
    from linkclient import Running
    api.post("/api/cells", json={"name": "press-3"})
    v1, v2 = (_upload(api, "press-3", cal).json()["id"] for cal in (affine_cal(), affine_cal(shift=(0.3, -0.4))))
    reg = api.app.state.registry
    # a version the robot does not use goes at once; the preview says the map stays
    pv = api.get(f"/api/calibrations/{v2}/delete-preview").json()
    assert (pv["needs"], pv["changes_map"], pv["after"]) == (None, False, v1)
    assert pv["difference"]["max_difference"] == pytest.approx(0.5, abs=1e-9)
    pv = api.get(f"/api/calibrations/{v1}/delete-preview").json()
    assert (pv["needs"], pv["changes_map"], pv["after"], pv["cell"]) == ("deactivate", True, None, "press-3")
    refusal = (f"v1 ({v1}) is the active version of cell 'press-3', the map the robot gets (POST "
               "/api/cells/press-3/map, robot link MAP press-3): activate another version first (eyetohand registry "
               "activate press-3 vN or the page's Activate), or delete it with deactivate (HTTP ?deactivate=true, "
               "eyetohand registry delete --deactivate) to leave cell 'press-3' with no active calibration")
    assert pv["refusal"] == refusal
    r = api.delete(f"/api/calibrations/{v1}")
    assert r.status_code == 409 and r.json()["detail"] == refusal
    with pytest.raises(NeedsConfirmation) as exc:
        reg.delete(v1)
    assert str(exc.value) == refusal and exc.value.needs == "deactivate"
    db = reg.url
    capsys.readouterr()
    assert cli_main(["registry", "delete", v1, "--db", db]) == 2
    assert capsys.readouterr().err.strip() == f"eyetohand registry: error: {refusal}"
    assert reg.active_id("press-3") == v1 and v1 in reg.ids()
    pts = {"points": [{"u": 600.0, "v": 500.0}]}
    assert api.post("/api/cells/press-3/map", json=pts).status_code == 200
    # knowingly: the cell is left with none
    assert api.delete(f"/api/calibrations/{v1}?deactivate=true").status_code == 204
    none = ("cell 'press-3' has no active calibration: activate a version (eyetohand registry activate press-3 vN "
            "or the page's Activate)")
    r = api.post("/api/cells/press-3/map", json=pts)
    assert r.status_code == 409 and r.json() == {"detail": none}
    assert api.get("/api/cells/press-3").json()["no_active"] == none
    assert api.get(f"/api/audit?cell=press-3&limit=1").json()[0]["detail"] == {"deactivated": True}
    run = Running(RobotLink(reg.resolve))
    try:
        c = run.connect()
        assert c.ask("MAP press-3 600 500") == f"ERR {none}"
        assert c.ask("MAPT press-3 600 500") == "(-2,0,0,0,0)"
        c.close()
    finally:
        run.stop()
    assert cli_main(["registry", "cells", "--db", db]) == 0
    assert none in capsys.readouterr().out
    # the cell's only version left is not active: deleting it needs no flag; then the empty cell goes
    assert api.get(f"/api/calibrations/{v2}/delete-preview").json()["message"].endswith(
        "which has none; the map of cell 'press-3' (POST /api/cells/press-3/map, robot link MAP press-3) does not "
        "change")
    assert api.delete(f"/api/calibrations/{v2}").status_code == 204
    assert api.delete("/api/cells/press-3").status_code == 204
    assert api.post("/api/cells/press-3/map", json=pts).json() == {"detail": "no cell named 'press-3'"}


def test_compare_maps_at_the_heights_both_map():
    """Multi-height maps are compared at the lowest, middle and highest height both map (a 0.5 mm shift:
    0.5 at each); a one-height map against a multi-height one at its working height; none in common is
    refused with a message."""
    mh = _multiheight_cal()
    p = mh.pairs
    moved = calibrate(pairs_from_records({"units": "mm", "pairs": [
        {"u": u, "v": v, "x": x + 0.3, "y": y - 0.4, "z": z} for (u, v), (x, y, z) in zip(p.uv.tolist(), p.xyz.tolist())]}),
        model="multiheight", optimizer="none")
    out = eyetohand.registry.compare_maps(mh, moved)
    assert out["heights"] == [0.0, 25.0, 50.0] and out["at_z"] in out["heights"]
    assert out["max_difference"] == pytest.approx(0.5, abs=1e-9) and out["rms_difference"] == pytest.approx(0.5, abs=1e-9)
    at_0 = p.subset(np.flatnonzero(p.z == 0.0))
    flat = calibrate(at_0, model="homography", optimizer="none")            # exact at z = 0 (a plane's homography)
    out = eyetohand.registry.compare_maps(flat, mh)
    assert out["heights"] == [0.0] and out["max_difference"] < 1e-9
    high = calibrate(pairs_from_records({"units": "mm", "pairs": [{**r, "z": 500.0} for r in at_0.to_records()]}),
                     model="homography", optimizer="none")
    with pytest.raises(eyetohand.core.errors.InputError, match="map at no common height .*z = 0 to 50 mm"):
        eyetohand.registry.compare_maps(high, mh)


def test_a_damaged_active_version_can_still_be_replaced(db_url, paper_cal):
    """An active version whose stored file no longer validates (edited in the database) blocks nothing:
    the preview says it cannot be read, and another version is activated without a confirmation."""
    reg = Registry(db_url, cache_ttl=0)
    try:
        reg.create_cell("press-3")
        v1 = reg.add(affine_cal(), cell="press-3")
        v2 = reg.add(paper_cal, cell="press-3")                     # another geometry altogether
        d = json.loads(reg.text(v1))
        d["metrics"]["rms"] = 1.0
        with reg.write() as conn:
            conn.execute(S.calibrations.update().where(S.calibrations.c.id == v1).values(json=json.dumps(d)))
    finally:
        reg.close()
    reg = Registry(db_url, cache_ttl=0)                             # nothing cached
    try:
        pv = reg.preview_activation("press-3", v2)
        assert pv.needs is None and pv.not_compared.startswith(f"the version in use cannot be read ({v1}.json: ")
        assert reg.activate("press-3", v2)["active_id"] == v2
    finally:
        reg.close()
