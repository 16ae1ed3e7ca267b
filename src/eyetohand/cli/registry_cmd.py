"""``eyetohand registry {import,export,cells,list,add,activate,audit} [--db URL | --data-dir DIR]``

The registry of ``eyetohand serve`` (docs/service.md, "The registry"): import a folder of
calibration files into it, export its calibrations back as files, list its cells and
calibrations, add one calibration file as a cell's new version, make a version the cell's
active one (roll back), and read the audit log.  The database is ``--db URL``, else ``$EYETOHAND_DB``, else the SQLite file of
``--data-dir`` (default: the service's default data folder)."""

from __future__ import annotations

import argparse
import getpass
import json
import os

from ..errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("registry", help="import, export and list the service's calibration registry",
                       description="The calibration registry of 'eyetohand serve' (cells, versions, audit log).")
    rs = p.add_subparsers(dest="action", metavar="ACTION", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--db", default=None, help="database URL (sqlite:///FILE or postgresql+psycopg://USER@HOST/DB; "
                                                  "default $EYETOHAND_DB, else the SQLite file of --data-dir)")
        q.add_argument("--data-dir", default=None, help="the service's data folder (default: the user data folder, "
                                                        "eyetohand/calibrations)")
        q.set_defaults(func=run)

    q = rs.add_parser("import", help="import a folder of calibration files (<id>.json); idempotent")
    q.add_argument("folder", help="folder of calibration files (the service's data folder before the registry)")
    q.add_argument("--cell", default=None, help="make them versions of this cell (created when missing)")
    common(q)
    q = rs.add_parser("export", help="write every calibration as <id>.json (eyetohand map reads them)")
    q.add_argument("folder", help="where to write (created when missing)")
    q.add_argument("--cell", default=None, help="only the versions of this cell")
    q.add_argument("--force", action="store_true", help="replace files that exist with other content")
    common(q)
    q = rs.add_parser("cells", help="list the cells: name, active calibration, versions")
    q.add_argument("--json", action="store_true", help="print JSON")
    common(q)
    q = rs.add_parser("list", help="list the calibrations (newest first)")
    q.add_argument("--cell", default=None, help="only the versions of this cell")
    q.add_argument("--json", action="store_true", help="print JSON")
    common(q)
    q = rs.add_parser("add", help="add a calibration file as a new version of a cell",
                      description="Add a calibration file (validated as 'eyetohand map' reads it) as the next "
                                  "version of CELL. It becomes the active one with --activate, or when the cell "
                                  "has none yet.")
    q.add_argument("file", help="calibration file (eyetohand calibrate -o ...)")
    q.add_argument("--cell", required=True, help="the cell (see --create)")
    q.add_argument("--activate", action="store_true", help="make it the cell's active calibration")
    q.add_argument("--create", action="store_true", help="create the cell when it does not exist")
    common(q)
    q = rs.add_parser("activate", help="make a version the cell's active calibration (e.g. roll back)")
    q.add_argument("cell", help="the cell")
    q.add_argument("id", help="calibration id of one of its versions (registry list --cell CELL), or vN")
    common(q)
    q = rs.add_parser("audit", help="the audit log, newest first")
    q.add_argument("--cell", default=None, help="only this cell's entries")
    q.add_argument("--limit", type=int, default=50, help="at most this many entries (default 50)")
    q.add_argument("--json", action="store_true", help="print JSON")
    common(q)


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import SQLAlchemyError

    from ..registry import (Conflict, Registry, RegistryError, UnknownCell, check_cell_name, default_data_dir,
                            export_folder, import_folder, sqlite_url)
    folder = args.data_dir or default_data_dir()
    url = args.db or os.environ.get("EYETOHAND_DB") or sqlite_url(folder)
    creates = args.action == "import" or (args.action == "add" and args.create)
    if not creates and url.startswith("sqlite:///"):
        path = url[len("sqlite:///"):]
        if not os.path.isfile(path):               # reading commands do not create a registry
            raise InputError(f"no registry at {path}: give --db URL or --data-dir DIR")
    try:
        reg = Registry(url)
    except SQLAlchemyError as exc:
        raise RegistryError(f"cannot open the registry: {str(getattr(exc, 'orig', exc)).strip()}") from None
    actor = f"cli:{getpass.getuser()}"
    try:
        if args.action == "import":
            if args.cell is not None:
                check_cell_name(args.cell)
                try:
                    reg.active_id(args.cell)
                except UnknownCell:
                    reg.create_cell(args.cell, actor=actor)
            rep = import_folder(reg, args.folder, actor=actor, cell=args.cell)
            for p in rep.problems:
                print(f"left out: {p}")
            print(f"{args.folder}: {rep.summary()} (registry {reg.shown_url})")
            return 1 if rep.problems else 0
        if args.action == "export":
            ids = None if args.cell is None else [v["id"] for v in reg.cell(args.cell)["versions"]]
            done = export_folder(reg, args.folder, ids=ids, force=args.force)
            print(f"{len(done)} calibration files in {args.folder}")
            return 0
        if args.action == "add":
            from ..io import read_input_text
            check_cell_name(args.cell)
            text = read_input_text(args.file, InputError, "calibration file")
            try:
                reg.active_id(args.cell)
            except UnknownCell:
                if not args.create:
                    raise InputError(f"no cell {args.cell!r} in the registry; add --create to create it") from None
                reg.create_cell(args.cell, actor=actor)
            cid = reg.upload(text, cell=args.cell, activate=True if args.activate else None, actor=actor,
                             source_name=str(args.file))
            info = reg.info(cid)
            active = reg.active_id(args.cell) == cid
            print(f"added {cid} as version {info['version']} of cell {args.cell}"
                  f"{' (active)' if active else ''} (registry {reg.shown_url})")
            return 0
        if args.action == "activate":
            cid = _version_id(reg, args.cell, args.id)
            prev = reg.active_id(args.cell)
            reg.activate(args.cell, cid, actor=actor)
            print(f"cell {args.cell}: active {cid} (was {prev or '-'})")
            return 0
        if args.action == "audit":
            if args.limit < 1 or args.limit > 100_000:
                raise InputError(f"--limit must be 1-100000; got {args.limit}")
            return _show(reg.audit(cell=args.cell, limit=args.limit), args.json, "entries",
                         lambda r: f"{r['at']}  {r['actor']:<20} {r['action']:<12} {r['cell'] or '-':<20} "
                                   f"{r['calibration_id'] or '-'}")
        if args.action == "cells":
            return _show(reg.cells(), args.json, "cells",
                         lambda c: f"{c['name']:<24} {c['versions']:>3} versions  active {c['active_id'] or '-'}  "
                                   f"{c['description']}")
        return _show(reg.list(cell=args.cell), args.json, "calibrations",
                     lambda r: f"{r['id']:<24} {r['cell'] or '-':<20} v{r['version'] or '-':<3} "
                               f"{r['model'] or '-':<12} {_expected(r)}  {r['created_by']}")
    except SQLAlchemyError as exc:
        raise RegistryError(f"the registry database: {str(getattr(exc, 'orig', exc)).strip()}") from None
    except KeyError as exc:              # UnknownCell / UnknownCalibration
        raise InputError(str(exc)) from None
    except Conflict as exc:
        raise InputError(str(exc)) from None
    finally:
        reg.close()


def _expected(r: dict) -> str:
    """A registry row's one error figure: the expected error on new points and how it was obtained,
    or the training rms labelled as such (``eyetohand.uncertainty.ExpectedError``)."""
    u = r["units"] or ""
    if r.get("expected_rms") is not None:
        return f"expected {r['expected_rms']:.4g} {u} rms ({r['expected_how']})"
    train = "-" if r["rms"] is None else format(r["rms"], ".4g")
    return f"training rms {train} {u}, no held-out estimate"


def _show(rows: list, as_json: bool, what: str, line) -> int:
    """Print ``rows`` as JSON, or one ``line(row)`` each and their count; exit status 0."""
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(line(r))
        print(f"{len(rows)} {what}")
    return 0


def _version_id(reg, cell: str, key: str) -> str:
    """The calibration id of ``key`` among the versions of ``cell``: an id, or ``vN`` / ``N`` for
    version N (InputError naming the versions when it is neither)."""
    versions = reg.cell(cell)["versions"]
    for v in versions:
        if v["id"] == key:
            return key
    k = key[1:] if key[:1] in ("v", "V") else key
    if k.isdigit():
        for v in versions:
            if v["version"] == int(k):
                return v["id"]
    shown = ", ".join(f"v{v['version']} {v['id']}" for v in versions[:10]) or "none"
    raise InputError(f"cell {cell!r} has no version {key!r}; its versions: {shown}")
