"""``eyetohand registry {import,export,cells,list,add,activate,delete,audit} [--db URL | --data-dir DIR]``

The registry of ``eyetohand serve`` (docs/service.md, "The registry"): import a folder of
calibration files into it, export its calibrations back as files, list its cells and
calibrations, add one calibration file as a cell's new version, make a version the cell's
active one (roll back), delete a version, and read the audit log.  ``activate`` and ``delete``
print what they change for the robot first (the cell's map, the comparison with the version in
use; ``--dry-run``: only that); a version of another geometry needs ``--confirm-geometry``, the
active version's deletion ``--deactivate``.  The database is ``--db URL``, else ``$EYETOHAND_DB``, else the SQLite file of
``--data-dir`` (default: the service's default data folder)."""

from __future__ import annotations

import argparse
import getpass
import json
import os
from typing import Any

from ..core.errors import InputError
from ..core.io import read_input_text


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("registry", help="import, export and list the service's calibration registry",
                       description="The calibration registry of 'eyetohand serve' (cells, versions, audit log).")
    rs = p.add_subparsers(dest="action", metavar="ACTION", required=True)

    def common(q: argparse.ArgumentParser, geometry: str | None = None, dry_run: bool = False) -> None:
        # geometry: the help of --confirm-geometry (the commands that activate); dry_run: --dry-run
        if geometry is not None:
            q.add_argument("--confirm-geometry", action="store_true",
                           help=f"{geometry} even when its units, heights or calibrated area differ from the active "
                                "version's")
        if dry_run:
            q.add_argument("--dry-run", action="store_true", help="only print what would change")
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
    common(q, geometry="with --activate: activate it")
    q = rs.add_parser("activate", help="make a version the cell's active calibration (e.g. roll back)",
                      description="Make a version the cell's active calibration: the map the robot gets for the cell. "
                                  "Prints what changes first (the version in use, units, heights, calibrated area, the "
                                  "largest difference of the two maps); a version of another geometry is refused "
                                  "without --confirm-geometry.")
    q.add_argument("cell", help="the cell")
    q.add_argument("id", help="calibration id of one of its versions (registry list --cell CELL), or vN")
    common(q, geometry="activate it", dry_run=True)
    q = rs.add_parser("delete", help="delete a calibration (a version of a cell)",
                      description="Delete a calibration and its verifications. The active version of a cell is "
                                  "refused (the robot uses its map) unless --deactivate, which leaves the cell with "
                                  "no active calibration.")
    q.add_argument("id", help="calibration id, or vN with --cell")
    q.add_argument("--cell", default=None, help="the cell whose version vN is meant")
    q.add_argument("--deactivate", action="store_true",
                   help="delete it even when it is the cell's active version: the cell then has no active calibration")
    common(q, dry_run=True)
    q = rs.add_parser("audit", help="the audit log, newest first")
    q.add_argument("--cell", default=None, help="only this cell's entries")
    q.add_argument("--limit", type=int, default=50, help="at most this many entries (default 50)")
    q.add_argument("--json", action="store_true", help="print JSON")
    common(q)


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import SQLAlchemyError

    from ..registry import Conflict, RegistryError
    reg = _open(args)
    try:
        return _ACTIONS.get(args.action, _list)(reg, args, f"cli:{getpass.getuser()}")
    except SQLAlchemyError as exc:
        raise RegistryError(f"the registry database: {str(getattr(exc, 'orig', exc)).strip()}") from None
    except KeyError as exc:              # UnknownCell / UnknownCalibration / NoActiveCalibration
        raise InputError(str(exc)) from None
    except Conflict as exc:
        raise InputError(str(exc)) from None
    finally:
        reg.close()


def _open(args: argparse.Namespace) -> Any:
    """The registry the arguments name; reading commands do not create one."""
    from sqlalchemy.exc import SQLAlchemyError

    from ..registry import Registry, RegistryError, default_data_dir, sqlite_url
    folder = args.data_dir or default_data_dir()
    url = args.db or os.environ.get("EYETOHAND_DB") or sqlite_url(folder)
    creates = args.action == "import" or (args.action == "add" and args.create)
    if not creates and url.startswith("sqlite:///"):
        path = url[len("sqlite:///"):]
        if not os.path.isfile(path):
            raise InputError(f"no registry at {path}: give --db URL or --data-dir DIR")
    try:
        return Registry(url)
    except SQLAlchemyError as exc:
        raise RegistryError(f"cannot open the registry: {str(getattr(exc, 'orig', exc)).strip()}") from None


def _ensure_cell(reg: Any, cell: str, actor: str, create: bool) -> None:
    """Make sure the (checked) cell exists: create it, or refuse naming --create."""
    from ..registry import UnknownCell
    try:
        reg.active_id(cell)
    except UnknownCell:
        if not create:
            raise InputError(f"no cell {cell!r} in the registry; add --create to create it") from None
        reg.create_cell(cell, actor=actor)


def _import(reg: Any, args: argparse.Namespace, actor: str) -> int:
    from ..registry import check_cell_name, import_folder
    if args.cell is not None:
        check_cell_name(args.cell)
        _ensure_cell(reg, args.cell, actor, create=True)
    rep = import_folder(reg, args.folder, actor=actor, cell=args.cell)
    for p in rep.problems:
        print(f"left out: {p}")
    print(f"{args.folder}: {rep.summary()} (registry {reg.shown_url})")
    return 1 if rep.problems else 0


def _export(reg: Any, args: argparse.Namespace, actor: str) -> int:
    from ..registry import export_folder
    ids = None if args.cell is None else [v["id"] for v in reg.cell(args.cell)["versions"]]
    done = export_folder(reg, args.folder, ids=ids, force=args.force)
    print(f"{len(done)} calibration files in {args.folder}")
    return 0


def _add(reg: Any, args: argparse.Namespace, actor: str) -> int:
    from ..registry import check_cell_name
    check_cell_name(args.cell)
    text = read_input_text(args.file, InputError, "calibration file")
    _ensure_cell(reg, args.cell, actor, create=args.create)
    cid = reg.upload(text, cell=args.cell, activate=True if args.activate else None, actor=actor,
                     source_name=str(args.file), confirm="geometry" if args.confirm_geometry else None)
    info = reg.info(cid)
    active = reg.active_id(args.cell) == cid
    print(f"added {cid} as version {info['version']} of cell {args.cell}"
          f"{' (active)' if active else ''} (registry {reg.shown_url})")
    return 0


def _activate(reg: Any, args: argparse.Namespace, actor: str) -> int:
    pv = reg.preview_activation(args.cell, args.id)
    _print_preview(pv)
    if args.dry_run:
        return 0
    reg.activate(args.cell, pv.target["id"], actor=actor, confirm="geometry" if args.confirm_geometry else None)
    print(f"cell {args.cell}: active {pv.target['id']} (was {(pv.active or {}).get('id') or '-'})")
    return 0


def _delete(reg: Any, args: argparse.Namespace, actor: str) -> int:
    from ..registry import no_active_sentence
    cid = args.id if args.cell is None else reg.version_id(args.cell, args.id)
    pv = reg.preview_deletion(cid)
    _print_preview(pv)
    if args.dry_run:
        return 0
    reg.delete(cid, actor=actor, deactivate=args.deactivate)
    print(f"deleted {cid}" + (f"; {no_active_sentence(pv.cell)}" if pv.after is None and pv.changes_map else ""))
    return 0


def _audit(reg: Any, args: argparse.Namespace, actor: str) -> int:
    if args.limit < 1 or args.limit > 100_000:
        raise InputError(f"--limit must be 1-100000; got {args.limit}")
    return _show(reg.audit(cell=args.cell, limit=args.limit), args.json, "entries",
                 lambda r: f"{r['at']}  {r['actor']:<20} {r['action']:<12} {r['cell'] or '-':<20} "
                           f"{r['calibration_id'] or '-'}")


def _cells(reg: Any, args: argparse.Namespace, actor: str) -> int:
    from ..registry import no_active_sentence
    return _show(reg.cells(), args.json, "cells",
                 lambda c: f"{c['name']:<24} {c['versions']:>3} versions  "
                           f"{'active ' + c['active_id'] if c['active_id'] else no_active_sentence(c['name'])}"
                           f"  {c['description']}")


def _list(reg: Any, args: argparse.Namespace, actor: str) -> int:
    return _show(reg.list(cell=args.cell), args.json, "calibrations",
                 lambda r: f"{r['id']:<24} {r['cell'] or '-':<20} v{r['version'] or '-':<3} "
                           f"{r['model'] or '-':<12} {_expected(r)}  {r['created_by']}")


_ACTIONS = {"import": _import, "export": _export, "add": _add, "activate": _activate, "delete": _delete,
            "audit": _audit, "cells": _cells}


def _expected(r: dict) -> str:
    """A registry row's one error figure: the expected error on new points and how it was obtained,
    or the training rms labelled as such (``eyetohand.fitting.uncertainty.ExpectedError``)."""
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


def _print_preview(pv) -> None:
    """What an action changes (a :class:`~eyetohand.registry.ChangePreview`), on stdout."""
    print(pv.message)
    g, d = pv.geometry, pv.difference
    if g is not None:
        h = g["heights"]
        u = g["units"]
        z = lambda e, unit: (f"z = {e['z'][0]:.6g} to {e['z'][1]:.6g} {unit}" if e["multi_height"]  # noqa: E731
                             else f"working height z = {e['z'][0]:.6g} {unit}")
        a = g["area"]
        cover = "-" if a["covered"] is None else f"{a['covered']:.0%}"
        print(f"  units:      {u['in_use']} in use, {u['other']} in {pv.target['id']}")
        print(f"  heights:    {z(h['in_use'], u['in_use'])} in use, {z(h['other'], u['other'])} in {pv.target['id']}")
        print(f"  area:       {a['in_use_px2']:.6g} px^2 in use, {a['other_px2']:.6g} px^2 in {pv.target['id']}; "
              f"it covers {cover} of the area in use")
    if d is not None:
        at = f", z = {d['at_z']:.6g}" if d["at_z"] is not None else ""
        print(f"  difference: at most {d['max_difference']:.4g} {d['units']} (at pixel ({d['at_pixel'][0]:.1f}, "
              f"{d['at_pixel'][1]:.1f}){at}), rms {d['rms_difference']:.4g} {d['units']}, over {d['points']} pixels "
              "of the area both were calibrated on")
    elif pv.not_compared:
        print(f"  difference: not compared: {pv.not_compared}")
    for line in pv.differs:
        print(f"  differs:    {line}")
