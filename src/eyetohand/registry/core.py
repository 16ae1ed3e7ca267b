"""The calibration registry: cells, their calibration versions, verifications, jobs, audit log.

One database (SQLAlchemy Core) shared by every process that opens it:
SQLite (a file, WAL mode, busy timeout; the default, in the data folder) or
PostgreSQL (``postgresql+psycopg://...``) for several machines.

Every change is one transaction that also appends its audit entry, so a
process killed in the middle of a change leaves either all of it or none.
The active calibration of a cell is the ``cells.active_id`` column: one
value, changed by one ``UPDATE`` (so two activations at once leave the last
one, never two), and a foreign key ``(name, active_id) -> calibrations
(cell, id)`` makes the database itself refuse an active id that is not one
of the cell's versions.  A new version takes the next ``version`` number of
its cell under a lock of the cell's row (``SELECT ... FOR UPDATE`` on
PostgreSQL; SQLite writes take the database lock with ``BEGIN IMMEDIATE``),
and ``UNIQUE (cell, version)`` backs it.

Reads for mapping are cached in the process: a calibration is immutable once
written, so its parsed :class:`~eyetohand.Calibration` is kept by id; whether
it still exists (another process may delete it) and which calibration a cell
has active are re-read at most every ``cache_ttl`` seconds (default 1 s):
another process's activation or deletion is seen here within that time, and
at once for changes made through this object.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.exc import IntegrityError

from ..calibration.record import Calibration
from ..core.errors import CalibrationFileError, InputError
from . import actions as A
from . import schema as S
from .actions import ChangePreview
from .schema import RegistryError, now, settings_summary
from ..data.pairs import load_json

#: a calibration id (matched whole)
ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
#: a cell name: letters, digits, '.', '_', '-', at most 64 characters, starting with a letter or digit
CELL_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: the SQLite file of a data folder
SQLITE_NAME = "registry.sqlite3"
#: seconds between an instance's heartbeats, and after which a silent instance counts as gone
HEARTBEAT = 5.0
STALE = 30.0


class UnknownCalibration(KeyError):
    """No calibration with this id (the service answers 404)."""

    def __init__(self, cid: str):
        super().__init__(cid)
        self.cid = cid

    def __str__(self) -> str:
        return f"no calibration with id {self.cid!r}"


class UnknownCell(KeyError):
    """No cell of this name (404)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"no cell named {self.name!r}"


class Conflict(Exception):
    """The change contradicts the registry's state (409): the cell exists, is not empty, ..."""


class NoActiveCalibration(KeyError):
    """The cell exists and has no active calibration (409); its message is
    :func:`~.actions.no_active_sentence`, what every interface answers."""

    def __init__(self, cell: str):
        super().__init__(cell)
        self.cell = cell

    def __str__(self) -> str:
        return A.no_active_sentence(self.cell)


class NeedsConfirmation(Conflict):
    """The action changes what the robot gets in a way that must be confirmed (409): activating a
    version of another geometry (``needs`` ``geometry``) or deleting the active version
    (``deactivate``).  ``preview`` is the :class:`~.actions.ChangePreview` that says why."""

    def __init__(self, preview: ChangePreview, message: str | None = None):
        super().__init__(message or preview.refusal)
        self.preview = preview
        self.needs = preview.needs


def check_cell_name(name: Any) -> str:
    if not isinstance(name, str) or not CELL_RE.fullmatch(name):
        raise InputError(f"cell name {name!r}: use 1-64 letters, digits, '.', '_' or '-', starting with a letter "
                         "or digit (e.g. line-3-pick)")
    return name


def sqlite_url(folder: str | Path) -> str:
    """The URL of the SQLite registry of a data folder."""
    return f"sqlite:///{Path(folder).resolve() / SQLITE_NAME}"


def make_engine(url: str) -> sa.Engine:
    """An engine for ``url`` set up for the registry: SQLite gets WAL mode, a 30 s busy timeout,
    foreign keys, and ``BEGIN IMMEDIATE`` for write transactions (see :meth:`Registry.write`)."""
    try:
        u = sa.make_url(url)
    except sa.exc.ArgumentError:
        raise RegistryError(f"--db {url!r}: not a database URL (sqlite:///FILE or "
                            "postgresql+psycopg://USER@HOST/DB)") from None
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        eng = sa.create_engine(u, connect_args={"timeout": 30, "check_same_thread": False},
                               poolclass=sa.pool.QueuePool, pool_size=8, max_overflow=8)

        @event.listens_for(eng, "connect")
        def _connect(dbapi, record):  # noqa: ANN001
            dbapi.isolation_level = None            # the driver opens no transactions; "begin" below does
            cur = dbapi.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        @event.listens_for(eng, "begin")
        def _begin(conn):  # noqa: ANN001
            conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.get_execution_options().get("registry_write")
                                 else "BEGIN")
        return eng
    if u.get_backend_name() == "postgresql":
        return sa.create_engine(u, pool_pre_ping=True, pool_size=8, max_overflow=8)
    raise RegistryError(f"--db {u.render_as_string(hide_password=True)}: only sqlite and postgresql are supported")


@dataclass
class _Entry:
    cal: Calibration | None
    text: str | None
    checked: float


class Registry:
    """The registry at ``url`` (its schema is created or upgraded on open).

    Parameters
    ----------
    url : str
        ``sqlite:///path/registry.sqlite3`` or ``postgresql+psycopg://user@host/db``.
    cache_ttl : float
        Seconds a cached existence check or active id is trusted (see the module's docstring).
    """

    def __init__(self, url: str, *, cache_ttl: float = 1.0):
        self.url = url
        self.engine = make_engine(url)
        self._writer = self.engine.execution_options(registry_write=True)
        try:
            S.upgrade(self._writer)
        except sa.exc.OperationalError as exc:
            raise RegistryError(f"cannot open the registry database {self.shown_url}: "
                                f"{str(exc.orig).strip().splitlines()[0]}") from None
        self.cache_ttl = float(cache_ttl)
        self._lock = threading.RLock()
        self._cache: dict[str, _Entry] = {}
        self._active: dict[str, tuple[str | None, float]] = {}
        self.instance = f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(4)}"
        self._beat: threading.Thread | None = None
        self._stop = threading.Event()

    @classmethod
    def for_data_dir(cls, folder: str | Path, url: str | None = None, **kw: Any) -> "Registry":
        """The registry at ``url``, or at ``$EYETOHAND_DB``, or the SQLite file in ``folder``."""
        url = url or os.environ.get("EYETOHAND_DB") or sqlite_url(folder)
        return cls(url, **kw)

    @property
    def shown_url(self) -> str:
        return sa.make_url(self.url).render_as_string(hide_password=True)

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    def write(self) -> Any:
        """A write transaction (``with reg.write() as conn``)."""
        return self._writer.begin()

    def close(self) -> None:
        self.stop_heartbeat()
        self.engine.dispose()

    # ----------------------------------------------------------------- audit
    @staticmethod
    def append_audit(conn: sa.Connection, action: str, actor: str, cell: str | None = None, cid: str | None = None,
               **detail: Any) -> None:
        conn.execute(S.audit.insert().values(at=now(), actor=actor[:200], action=action, cell=cell,
                                             calibration_id=cid, detail=json.dumps(detail, sort_keys=True,
                                                                                   default=str)))

    def audit(self, cell: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Audit entries, newest first (of one cell when given)."""
        q = sa.select(S.audit).order_by(S.audit.c.id.desc()).limit(limit)
        if cell is not None:
            q = q.where(S.audit.c.cell == cell)
        with self.engine.connect() as conn:
            rows = conn.execute(q).mappings().all()
        return [{"id": r["id"], "at": r["at"], "actor": r["actor"], "action": r["action"], "cell": r["cell"],
                 "calibration_id": r["calibration_id"], "detail": json.loads(r["detail"])} for r in rows]

    # ----------------------------------------------------------------- cells
    def create_cell(self, name: str, description: str = "", actor: str = "eyetohand") -> dict[str, Any]:
        check_cell_name(name)
        try:
            with self.write() as conn:
                conn.execute(S.cells.insert().values(name=name, description=description or "", created=now()))
                self.append_audit(conn, "create-cell", actor, cell=name, description=description or "")
        except IntegrityError:
            raise Conflict(f"cell {name!r} exists") from None
        return self.cell(name)

    def _cell_row(self, conn: sa.Connection, name: str, lock: bool = False) -> Any:
        q = sa.select(S.cells).where(S.cells.c.name == name)
        if lock:
            q = q.with_for_update()
        row = conn.execute(q).mappings().first()
        if row is None:
            raise UnknownCell(name)
        return row

    def cells(self) -> list[dict[str, Any]]:
        """Every cell: name, description, created, active_id, versions (count), by name."""
        n = (sa.select(S.calibrations.c.cell, sa.func.count().label("n"))
             .where(S.calibrations.c.cell.is_not(None)).group_by(S.calibrations.c.cell).subquery())
        q = (sa.select(S.cells, sa.func.coalesce(n.c.n, 0).label("versions"))
             .outerjoin(n, n.c.cell == S.cells.c.name).order_by(S.cells.c.name))
        with self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    def cell(self, name: str) -> dict[str, Any]:
        """A cell with its versions (newest first)."""
        with self.engine.connect() as conn:
            row = self._cell_row(conn, name)
            vers = conn.execute(sa.select(*self._summary_cols()).where(S.calibrations.c.cell == name)
                                .order_by(S.calibrations.c.version.desc())).mappings().all()
        self._set_active(name, row["active_id"])
        return {"name": row["name"], "description": row["description"], "created": row["created"],
                "active_id": row["active_id"],
                "no_active": None if row["active_id"] else A.no_active_sentence(name),
                "versions": [{**self._summary(v), "active": v["id"] == row["active_id"]} for v in vers]}

    def delete_cell(self, name: str, actor: str = "eyetohand") -> None:
        """Delete an empty cell (Conflict when it has versions)."""
        with self.write() as conn:
            row = self._cell_row(conn, name, lock=True)
            n = conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)
                             .where(S.calibrations.c.cell == name)).scalar()
            if n:
                last = f" (its active version {row['active_id']} last, with deactivate)" if row["active_id"] else ""
                raise Conflict(f"cell {name!r} has {n} calibration{'s' if n > 1 else ''}; delete them first{last}")
            conn.execute(S.cells.delete().where(S.cells.c.name == name))
            self.append_audit(conn, "delete-cell", actor, cell=name)
        with self._lock:
            self._active.pop(name, None)

    def version_id(self, name: str, key: str) -> str:
        """The calibration id of ``key`` among the versions of cell ``name``: an id, or ``vN`` / ``N``
        for version N.  UnknownCell, UnknownCalibration; Conflict for another cell's calibration;
        InputError naming the versions for a version number the cell does not have."""
        versions = self.cell(name)["versions"]
        if any(v["id"] == key for v in versions):
            return key
        k = key[1:] if key[:1] in ("v", "V") else key
        if k.isdigit():
            for v in versions:
                if v["version"] == int(k):
                    return v["id"]
            listed = ", ".join(f"v{v['version']} {v['id']}" for v in versions[:10]) or "none"
            raise InputError(f"cell {name!r} has no version {key!r}; its versions: {listed}")
        if self.info(key)["cell"] != name:                   # UnknownCalibration when it is no calibration
            raise Conflict(f"calibration {key!r} is not a version of cell {name!r}")
        return key                                           # added since the list was read

    def _active_of(self, active_id: str | None,
                   but: str | None) -> tuple[dict | None, Calibration | CalibrationFileError | None]:
        """The summary and calibration of the active version ``active_id`` (None, None when it is
        None; no calibration when it is ``but``; the error when its stored file cannot be read, so
        that a damaged active version can still be replaced)."""
        if active_id is None or active_id == but:
            return (None, None) if active_id is None else (self.info(active_id), None)
        try:
            cal = self.get(active_id)
        except CalibrationFileError as exc:
            cal = exc
        return self.info(active_id), cal

    def preview_activation(self, name: str, key: str) -> ChangePreview:
        """What activating version ``key`` (an id or ``vN``) of cell ``name`` would change: the
        cell's map, the version in use, their comparison, and what it must be confirmed with
        (:class:`~.actions.ChangePreview`).  Nothing is changed."""
        cid = self.version_id(name, key)
        active, active_cal = self._active_of(self.active_id(name), cid)
        return A.activation_preview(name, self.info(cid), self.get(cid), active, active_cal)

    def preview_deletion(self, cid: str) -> ChangePreview:
        """What deleting calibration ``cid`` would change (its cell's map, or none).  Nothing is changed."""
        target = self.info(cid)
        cell = target["cell"]
        if cell is None:
            return A.deletion_preview(None, target, self.get(cid), None, None, 0)
        c = self.cell(cell)
        active, active_cal = self._active_of(c["active_id"], cid)
        return A.deletion_preview(cell, target, self.get(cid), active, active_cal, len(c["versions"]) - 1)

    def activate(self, name: str, cid: str, actor: str = "eyetohand", confirm: str | None = None) -> dict[str, Any]:
        """Make ``cid`` (a version of cell ``name``: an id or ``vN``) the cell's active calibration.

        A version of another geometry than the active one (units, heights, calibrated area:
        :func:`~.compare.compare_geometry`) is refused with :class:`NeedsConfirmation` unless
        ``confirm="geometry"``; the check is made under the lock of the cell's row, against the
        version active then."""
        A.check_confirm(confirm)
        cid = self.version_id(name, cid)
        target, cal = self.info(cid), self.get(cid)
        with self.write() as conn:
            row = self._cell_row(conn, name, lock=True)
            owner = conn.execute(sa.select(S.calibrations.c.cell).where(S.calibrations.c.id == cid)).first()
            if owner is None:
                raise UnknownCalibration(cid)
            if owner[0] != name:
                raise Conflict(f"calibration {cid!r} is not a version of cell {name!r}")
            active, active_cal = self._active_of(row["active_id"], cid)
            pv = A.activation_preview(name, target, cal, active, active_cal, maps=False)
            if pv.needs is not None and confirm != pv.needs:
                raise NeedsConfirmation(pv)
            conn.execute(S.cells.update().where(S.cells.c.name == name).values(active_id=cid))
            self.append_audit(conn, "activate", actor, cell=name, cid=cid, previous=row["active_id"],
                              **({"confirmed": confirm, "differs": pv.differs} if pv.needs else {}))
        self._set_active(name, cid)
        return self.cell(name)

    def _set_active(self, name: str, cid: str | None) -> None:
        with self._lock:
            self._active[name] = (cid, time.monotonic())

    def fresh_active(self, name: str) -> str | None:
        """The cached active id of cell ``name`` when it is fresh (no database query), else None."""
        hit = self._active.get(name)
        if hit is not None and time.monotonic() - hit[1] < self.cache_ttl:
            return hit[0]
        return None

    def active_id(self, name: str) -> str | None:
        """The active calibration of cell ``name`` (UnknownCell; cached for ``cache_ttl`` s)."""
        hit = self._active.get(name)
        if hit is not None and time.monotonic() - hit[1] < self.cache_ttl:
            return hit[0]
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(S.cells.c.active_id).where(S.cells.c.name == name)).first()
        if row is None:
            with self._lock:
                self._active.pop(name, None)
            raise UnknownCell(name)
        self._set_active(name, row[0])
        return row[0]

    def resolve(self, name_or_id: str) -> Calibration:
        """A cell name -> its active calibration; else a calibration id -> that calibration.
        UnknownCalibration / UnknownCell when neither (or the cell has no active calibration)."""
        cid = self.resolve_id(name_or_id)
        return self.get(cid)

    def resolve_id(self, name_or_id: str) -> str:
        """The calibration id :meth:`resolve` would use.  No database query when the cell's active id,
        or the calibration itself, is in the cache and fresh."""
        hit = self._active.get(name_or_id)
        if hit is not None and time.monotonic() - hit[1] < self.cache_ttl:
            cid = hit[0]
        elif self.cached(name_or_id):
            return name_or_id
        else:
            try:
                cid = self.active_id(name_or_id)
            except UnknownCell:
                if isinstance(name_or_id, str) and ID_RE.fullmatch(name_or_id):
                    return name_or_id
                raise
        if cid is None:
            raise NoActiveCalibration(name_or_id)
        return cid

    def active_calibration_id(self, name: str) -> str:
        """The id of the calibration the map of cell ``name`` uses: UnknownCell when there is no
        such cell, NoActiveCalibration when it has none active (cached as :meth:`active_id`)."""
        cid = self.active_id(name)
        if cid is None:
            raise NoActiveCalibration(name)
        return cid

    # ----------------------------------------------------------------- calibrations: write
    def new_id(self) -> str:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        return f"{stamp}-{secrets.token_hex(3)}"

    def add(self, cal: Calibration, *, cell: str | None = None, activate: bool | None = None,
            actor: str = "eyetohand", source: str = "fit", text: str | None = None, cid: str | None = None,
            action: str = "create", confirm: str | None = None) -> str:
        """Store ``cal`` (its file ``text``, default ``cal.to_json()``) as a new calibration, a new version
        of ``cell`` when given: activated when ``activate``, or when None and the cell has none.
        Returns its id.

        ``activate=True`` in a cell whose active version is of another geometry is refused as
        :meth:`activate` refuses it (:class:`NeedsConfirmation`, nothing stored) unless
        ``confirm="geometry"``."""
        A.check_confirm(confirm)
        text = cal.to_json() if text is None else text
        data = json.loads(text)
        m = data.get("metrics", {})
        expected = cal.expected_error()
        if cid is not None and not ID_RE.fullmatch(cid):
            raise InputError(f"calibration id {cid!r}: use 1-64 letters, digits, '_' or '-'")
        while True:
            new = cid or self.new_id()
            try:
                with self.write() as conn:
                    version = None
                    activated = False
                    if cell is not None:
                        row = self._cell_row(conn, cell, lock=True)
                        version = 1 + int(conn.execute(sa.select(sa.func.coalesce(sa.func.max(
                            S.calibrations.c.version), 0)).where(S.calibrations.c.cell == cell)).scalar())
                        pv = None
                        if activate and row["active_id"] is not None:
                            active, active_cal = self._active_of(row["active_id"], None)
                            pv = A.activation_preview(cell, {"id": None, "cell": cell, "model": data["model"]["kind"],
                                                             "units": data.get("units"), "n": m.get("n")},
                                                      cal, active, active_cal, maps=False)
                            if pv.needs is not None and confirm != pv.needs:
                                raise NeedsConfirmation(pv, f"{pv.refusal}; nothing was stored")
                    conn.execute(S.calibrations.insert().values(
                        id=new, cell=cell, version=version, json=text, created=data.get("created"), stored=now(),
                        created_by=actor[:200], source=source, model=data["model"]["kind"],
                        optimizer=(data.get("optimizer") or {}).get("name"), units=data.get("units"),
                        n=m.get("n"), rms=m.get("rms"), max=m.get("max"), settings=settings_summary(data),
                        expected_rms=expected.rms, expected_how=expected.how[:120]))
                    self.append_audit(conn, action, actor, cell=cell, cid=new, source=source, version=version,
                                model=data["model"]["kind"], rms=m.get("rms"), expected_rms=expected.rms)
                    if cell is not None and (activate or (activate is None and row["active_id"] is None)):
                        conn.execute(S.cells.update().where(S.cells.c.name == cell).values(active_id=new))
                        self.append_audit(conn, "activate", actor, cell=cell, cid=new, previous=row["active_id"],
                                          **({"confirmed": confirm, "differs": pv.differs} if pv and pv.needs else {}))
                        activated = True
            except IntegrityError:
                if cid is not None:
                    raise Conflict(f"calibration id {cid!r} exists") from None
                continue                              # an id drawn twice in the same second: draw again
            break
        with self._lock:
            self._cache[new] = _Entry(cal, text, time.monotonic())
        if activated:
            self._set_active(cell, new)
        return new

    def upload(self, text: str, *, cell: str | None = None, activate: bool | None = None,
               actor: str = "eyetohand", source_name: str = "upload", confirm: str | None = None) -> str:
        """Validate ``text`` as a calibration file (as :meth:`Calibration.load` does) and store it
        (``activate`` and ``confirm`` as :meth:`add`)."""
        cal = parse_calibration(text, source_name)
        return self.add(cal, cell=cell, activate=activate, actor=actor, source="upload", text=text,
                        action="upload", confirm=confirm)

    def delete(self, cid: str, actor: str = "eyetohand", deactivate: bool = False) -> None:
        """Delete a calibration and its verifications.

        The active version of a cell is refused (:class:`NeedsConfirmation`, naming the cell: the
        robot uses its map) unless ``deactivate``: then the cell is left with no active
        calibration, and its map answers :class:`NoActiveCalibration`."""
        with self.write() as conn:
            row = conn.execute(sa.select(S.calibrations.c.cell, S.calibrations.c.version)
                               .where(S.calibrations.c.id == cid)).first()
            if row is None:
                raise UnknownCalibration(cid)
            cell, was_active = row[0], False
            if cell is not None:
                was_active = self._cell_row(conn, cell, lock=True)["active_id"] == cid
                if was_active and not deactivate:
                    others = int(conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)
                                              .where(S.calibrations.c.cell == cell)).scalar()) - 1
                    target = {"id": cid, "cell": cell, "version": row[1]}
                    raise NeedsConfirmation(A.deletion_preview(cell, target, None, target, None, others))
                if was_active:
                    conn.execute(S.cells.update().where(S.cells.c.name == cell).values(active_id=None))
            conn.execute(S.verifications.delete().where(S.verifications.c.calibration_id == cid))
            conn.execute(S.calibrations.delete().where(S.calibrations.c.id == cid))
            self.append_audit(conn, "delete", actor, cell=cell, cid=cid,
                              **({"deactivated": True} if was_active else {}))
        with self._lock:
            self._cache.pop(cid, None)
            if cell is not None:
                self._active.pop(cell, None)

    # ----------------------------------------------------------------- calibrations: read
    def cached(self, cid: str) -> bool:
        """``cid`` is parsed in memory and its existence was checked within ``cache_ttl`` seconds
        (then :meth:`get` answers without touching the database)."""
        e = self._cache.get(cid)
        return e is not None and e.cal is not None and time.monotonic() - e.checked < self.cache_ttl

    def _fresh(self, cid: str) -> _Entry | None:
        e = self._cache.get(cid)
        if e is None:
            return None
        if time.monotonic() - e.checked < self.cache_ttl:
            return e
        with self.engine.connect() as conn:
            ok = conn.execute(sa.select(S.calibrations.c.id).where(S.calibrations.c.id == cid)).first()
        if ok is None:
            with self._lock:
                self._cache.pop(cid, None)
            raise UnknownCalibration(cid)
        e.checked = time.monotonic()
        return e

    def text(self, cid: str) -> str:
        """The calibration file of ``cid``, as stored."""
        e = self._fresh(cid)
        if e is not None and e.text is not None:
            return e.text
        if not isinstance(cid, str) or not ID_RE.fullmatch(cid):
            raise UnknownCalibration(cid)
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(S.calibrations.c.json).where(S.calibrations.c.id == cid)).first()
        if row is None:
            raise UnknownCalibration(cid)
        with self._lock:
            self._cache[cid] = _Entry(None, row[0], time.monotonic())
        return row[0]

    def get(self, cid: str) -> Calibration:
        """The calibration ``cid``: parsed and validated once (:meth:`Calibration.from_dict`), then cached."""
        e = self._fresh(cid)
        if e is not None and e.cal is not None:
            return e.cal
        text = self.text(cid)
        cal = parse_calibration(text, f"{cid}.json")
        with self._lock:
            self._cache[cid] = _Entry(cal, text, time.monotonic())
        return cal

    @staticmethod
    def _summary_cols() -> list[Any]:
        c = S.calibrations.c
        return [c.id, c.cell, c.version, c.created, c.stored, c.created_by, c.source, c.model, c.optimizer,
                c.units, c.n, c.rms, c.max, c.settings, c.expected_rms, c.expected_how]

    @staticmethod
    def _summary(r: Any) -> dict[str, Any]:
        return {"id": r["id"], "cell": r["cell"], "version": r["version"], "created": r["created"],
                "stored": r["stored"], "created_by": r["created_by"], "source": r["source"], "model": r["model"],
                "optimizer": r["optimizer"], "units": r["units"], "n": r["n"],
                "expected_rms": r["expected_rms"], "expected_how": r["expected_how"],
                "rms": r["rms"], "max": r["max"],
                "settings": json.loads(r["settings"]) if r["settings"] else None}

    def info(self, cid: str) -> dict[str, Any]:
        """The registry's summary of one calibration (cell, version, who, when, model, rms, ...)."""
        with self.engine.connect() as conn:
            r = conn.execute(sa.select(*self._summary_cols()).where(S.calibrations.c.id == cid)).mappings().first()
        if r is None:
            raise UnknownCalibration(cid)
        return self._summary(r)

    def list(self, cell: str | None = None) -> list[dict[str, Any]]:
        """Summaries of every calibration (of one cell when given), newest first."""
        q = sa.select(*self._summary_cols())
        if cell is not None:
            q = q.where(S.calibrations.c.cell == cell)
        with self.engine.connect() as conn:
            rows = [self._summary(r) for r in conn.execute(q).mappings()]
        rows.sort(key=lambda s: (s.get("created") or "", s["id"]), reverse=True)
        return rows

    def ids(self) -> list[str]:
        with self.engine.connect() as conn:
            return [r[0] for r in conn.execute(sa.select(S.calibrations.c.id).order_by(S.calibrations.c.id))]

    def __len__(self) -> int:
        with self.engine.connect() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)).scalar())

    # ----------------------------------------------------------------- verifications
    def add_verification(self, cid: str, record: dict[str, Any], actor: str = "eyetohand") -> int:
        """Store a verification record (:meth:`eyetohand.analysis.verify.Verification.to_dict`) of calibration ``cid``."""
        with self.write() as conn:
            row = conn.execute(sa.select(S.calibrations.c.cell).where(S.calibrations.c.id == cid)).first()
            if row is None:
                raise UnknownCalibration(cid)
            res = conn.execute(S.verifications.insert().values(
                calibration_id=cid, cell=row[0], verified=str(record.get("verified")), stored=now(),
                actor=actor[:200], passed=bool(record.get("passed")), rms=record.get("rms"),
                max=record.get("max"), n=int(record.get("n") or 0),
                diagnosis=(record.get("pattern") or {}).get("kind"), record=json.dumps(record, allow_nan=False)))
            vid = int(res.inserted_primary_key[0])
            self.append_audit(conn, "verify", actor, cell=row[0], cid=cid, verification=vid,
                        verdict=record.get("verdict"), rms=record.get("rms"))
        return vid

    def verifications(self, cell: str | None = None, calibration: str | None = None,
                      limit: int = 1000) -> list[dict[str, Any]]:
        """Verification summaries, oldest first (a history to plot)."""
        v = S.verifications
        q = sa.select(v.c.id, v.c.calibration_id, v.c.cell, v.c.verified, v.c.actor, v.c.passed, v.c.rms, v.c.max,
                      v.c.n, v.c.diagnosis, v.c.record).order_by(v.c.id.desc()).limit(limit)
        if cell is not None:
            q = q.where(v.c.cell == cell)
        if calibration is not None:
            q = q.where(v.c.calibration_id == calibration)
        with self.engine.connect() as conn:
            if cell is not None:
                self._cell_row(conn, cell)
            rows = conn.execute(q).mappings().all()
        out = []
        for r in reversed(rows):
            rec = json.loads(r["record"])
            out.append({"id": r["id"], "time": r["verified"], "calibration_id": r["calibration_id"],
                        "cell": r["cell"], "actor": r["actor"], "status": "pass" if r["passed"] else "fail",
                        "passed": bool(r["passed"]), "rms": r["rms"], "max": r["max"], "n": r["n"],
                        "tolerance": rec.get("tolerance"), "expected_rms": rec.get("expected_rms"),
                        "units": rec.get("units"), "diagnosis": r["diagnosis"],
                        "text": (rec.get("pattern") or {}).get("text")})
        return out

    def verification(self, vid: int) -> dict[str, Any]:
        """The whole record of verification ``vid`` (KeyError when unknown)."""
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(S.verifications.c.record).where(S.verifications.c.id == vid)).first()
        if row is None:
            raise KeyError(vid)
        return json.loads(row[0])

    # ----------------------------------------------------------------- meta
    def get_meta(self, key: str) -> str | None:
        with self.engine.connect() as conn:
            r = conn.execute(sa.select(S.meta.c.value).where(S.meta.c.key == key)).first()
        return None if r is None else r[0]

    # ----------------------------------------------------------------- jobs (records for JobManager)
    def start_heartbeat(self) -> None:
        """Register this instance and refresh its heartbeat every HEARTBEAT seconds (a daemon thread):
        jobs of an instance that stopped beating are reported as interrupted."""
        if self._beat is not None:
            return
        t = now()
        day_ago = (_dt.datetime.now(_dt.timezone.utc) - _dt.timedelta(days=1)).isoformat(timespec="microseconds")
        with self.write() as conn:
            # instances silent for a day are long gone (killed ones never remove themselves)
            conn.execute(S.instances.delete().where(S.instances.c.heartbeat < day_ago))
            conn.execute(S.instances.insert().values(id=self.instance, host=socket.gethostname(), pid=os.getpid(),
                                                     started=t, heartbeat=t))

        def beat() -> None:
            while not self._stop.wait(HEARTBEAT):
                try:
                    with self.write() as conn:
                        conn.execute(S.instances.update().where(S.instances.c.id == self.instance)
                                     .values(heartbeat=now()))
                except sa.exc.SQLAlchemyError:
                    pass                    # the database is away for a moment; the next beat tries again
        self._beat = threading.Thread(target=beat, name="eyetohand-heartbeat", daemon=True)
        self._beat.start()

    def stop_heartbeat(self) -> None:
        if self._beat is None:
            return
        self._stop.set()
        self._beat.join(2)
        self._beat = None
        try:
            with self.write() as conn:
                conn.execute(S.instances.delete().where(S.instances.c.id == self.instance))
        except sa.exc.SQLAlchemyError:
            pass

    def save_job(self, record: dict[str, Any]) -> None:
        """Insert or replace the record of a job run by this instance."""
        vals = dict(state=record["state"], created=record["created"], updated=now(), owner=self.instance,
                    record=json.dumps(record, default=str))
        with self.write() as conn:
            n = conn.execute(S.jobs.update().where(S.jobs.c.id == record["id"]).values(**vals)).rowcount
            if not n:
                conn.execute(S.jobs.insert().values(id=record["id"], **vals))

    def _owner_alive(self, conn: sa.Connection, owner: str) -> bool:
        if owner == self.instance:
            return True
        row = conn.execute(sa.select(S.instances).where(S.instances.c.id == owner)).mappings().first()
        if row is None:
            return False
        if row["host"] == socket.gethostname():
            try:
                os.kill(int(row["pid"]), 0)
            except ProcessLookupError:
                return False
            except PermissionError:
                pass
        age = (_dt.datetime.now(_dt.timezone.utc) - _dt.datetime.fromisoformat(row["heartbeat"])).total_seconds()
        return age < STALE

    def job_records(self, jid: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Job records, newest first; a job left queued or running by an instance that is gone is
        reported as ``interrupted``."""
        q = sa.select(S.jobs).order_by(S.jobs.c.created.desc(), S.jobs.c.id).limit(limit)
        if jid is not None:
            q = q.where(S.jobs.c.id == jid)
        out = []
        with self.engine.connect() as conn:
            alive: dict[str, bool] = {}
            for r in conn.execute(q).mappings().all():
                rec = json.loads(r["record"])
                if rec.get("state") in ("queued", "running"):
                    if r["owner"] not in alive:
                        alive[r["owner"]] = self._owner_alive(conn, r["owner"])
                    if not alive[r["owner"]]:
                        rec["state"] = "interrupted"
                        rec["error"] = "the service stopped before this job finished; submit it again"
                rec["owner"] = r["owner"]
                out.append(rec)
        return out

    def prune_jobs(self, keep: int) -> None:
        """Forget all but the ``keep`` newest finished jobs."""
        with self.write() as conn:
            old = conn.execute(sa.select(S.jobs.c.id).where(S.jobs.c.state.in_(
                ("done", "failed", "cancelled", "interrupted"))).order_by(S.jobs.c.created.desc(), S.jobs.c.id)
                .offset(keep)).scalars().all()
            if old:
                conn.execute(S.jobs.delete().where(S.jobs.c.id.in_(old)))

    def interrupt_own(self) -> None:
        """Mark this instance's unfinished jobs interrupted (on shutdown)."""
        for rec in self.job_records(limit=10_000):
            if rec.get("owner") == self.instance and rec.get("state") in ("queued", "running"):
                rec.pop("owner", None)
                rec["state"] = "interrupted"
                rec["error"] = "the service stopped before this job finished; submit it again"
                self.save_job(rec)


def parse_calibration(text: str, name: str) -> Calibration:
    """Validate a calibration file's text exactly as :meth:`Calibration.load` does."""
    if not isinstance(text, str) or not text.lstrip().startswith("{"):
        raise CalibrationFileError(f"{name}: not a calibration file (a calibration file is a JSON object written "
                                   "by 'eyetohand calibrate')")
    data = load_json(text, name, CalibrationFileError)
    return Calibration.from_dict(data, source=name)


__all__ = ["CELL_RE", "Conflict", "ID_RE", "NeedsConfirmation", "NoActiveCalibration", "Registry", "RegistryError",
           "SQLITE_NAME", "UnknownCalibration", "UnknownCell", "check_cell_name", "make_engine", "parse_calibration",
           "sqlite_url"]
