"""Calibrations and the versions of a cell: stored, read (parsed once, then cached), deleted.

A calibration is stored as its file's text, byte for byte, with a summary in columns (who, when,
model, units, rms, expected error, ...).  A new version of a cell takes the next ``version``
number of the cell under a lock of the cell's row (``SELECT ... FOR UPDATE`` on PostgreSQL;
SQLite writes take the database lock with ``BEGIN IMMEDIATE``), and ``UNIQUE (cell, version)``
backs it.  Reading validates the text once (:meth:`Calibration.from_json`, as a file is read) and
keeps the parsed calibration by id (:class:`~.cache.Cache`).
"""

from __future__ import annotations

import datetime as _dt
import json
import re
import secrets
from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError

from ..calibration.record import Calibration
from ..core.errors import CalibrationFileError, InputError
from . import actions as A
from . import schema as S
from .audit import append_audit
from .cache import Entry
from .cells import cell_row
from .database import Database
from .errors import Conflict, NeedsConfirmation, UnknownCalibration
from .schema import now, settings_summary, summary, summary_columns

#: a calibration id (matched whole)
ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def new_id() -> str:
    """A new calibration id: the UTC time and six random hex digits (``20261212-110513-a2546c``)."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-{secrets.token_hex(3)}"


class Versions:
    """Storing and reading the calibrations of the registry's database ``db``."""

    def __init__(self, db: Database):
        self.db = db

    # ----------------------------------------------------------------- write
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
            new = cid or new_id()
            try:
                with self.db.write() as conn:
                    version = None
                    activated = False
                    if cell is not None:
                        row = cell_row(conn, cell, lock=True)
                        version = 1 + int(conn.execute(sa.select(sa.func.coalesce(sa.func.max(
                            S.calibrations.c.version), 0)).where(S.calibrations.c.cell == cell)).scalar())
                        pv = None
                        if activate and row["active_id"] is not None:
                            active, active_cal = self.active_of(row["active_id"], None)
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
                    append_audit(conn, action, actor, cell=cell, cid=new, source=source, version=version,
                                 model=data["model"]["kind"], rms=m.get("rms"), expected_rms=expected.rms)
                    if cell is not None and (activate or (activate is None and row["active_id"] is None)):
                        conn.execute(S.cells.update().where(S.cells.c.name == cell).values(active_id=new))
                        append_audit(conn, "activate", actor, cell=cell, cid=new, previous=row["active_id"],
                                     **({"confirmed": confirm, "differs": pv.differs} if pv and pv.needs else {}))
                        activated = True
            except IntegrityError:
                if cid is not None:
                    raise Conflict(f"calibration id {cid!r} exists") from None
                continue                              # an id drawn twice in the same second: draw again
            break
        self.db.cache.put(new, cal, text)
        if activated:
            self.db.cache.set_active(cell, new)
        return new

    def upload(self, text: str, *, cell: str | None = None, activate: bool | None = None,
               actor: str = "eyetohand", source_name: str = "upload", confirm: str | None = None) -> str:
        """Validate ``text`` as a calibration file (:meth:`Calibration.from_json`, as a file is read)
        and store it (``activate`` and ``confirm`` as :meth:`add`)."""
        cal = Calibration.from_json(text, source_name)
        return self.add(cal, cell=cell, activate=activate, actor=actor, source="upload", text=text,
                        action="upload", confirm=confirm)

    def delete(self, cid: str, actor: str = "eyetohand", deactivate: bool = False) -> None:
        """Delete a calibration and its verifications.

        The active version of a cell is refused (:class:`NeedsConfirmation`, naming the cell: the
        robot uses its map) unless ``deactivate``: then the cell is left with no active
        calibration, and its map answers :class:`NoActiveCalibration`."""
        with self.db.write() as conn:
            row = conn.execute(sa.select(S.calibrations.c.cell, S.calibrations.c.version)
                               .where(S.calibrations.c.id == cid)).first()
            if row is None:
                raise UnknownCalibration(cid)
            cell, was_active = row[0], False
            if cell is not None:
                was_active = cell_row(conn, cell, lock=True)["active_id"] == cid
                if was_active and not deactivate:
                    others = int(conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)
                                              .where(S.calibrations.c.cell == cell)).scalar()) - 1
                    target = {"id": cid, "cell": cell, "version": row[1]}
                    raise NeedsConfirmation(A.deletion_preview(cell, target, None, target, None, others))
                if was_active:
                    conn.execute(S.cells.update().where(S.cells.c.name == cell).values(active_id=None))
            conn.execute(S.verifications.delete().where(S.verifications.c.calibration_id == cid))
            conn.execute(S.calibrations.delete().where(S.calibrations.c.id == cid))
            append_audit(conn, "delete", actor, cell=cell, cid=cid, **({"deactivated": True} if was_active else {}))
        self.db.cache.drop(cid)
        if cell is not None:
            self.db.cache.drop_active(cell)

    # ----------------------------------------------------------------- read
    def cached(self, cid: str) -> bool:
        """``cid`` is parsed in memory and its existence was checked within ``cache_ttl`` seconds
        (then :meth:`get` answers without touching the database)."""
        return self.db.cache.parsed(cid)

    def _fresh(self, cid: str) -> Entry | None:
        """The cache's entry of ``cid``, its existence checked again when the check is older than
        ``cache_ttl`` (UnknownCalibration when it was deleted); None when it is not cached."""
        e = self.db.cache.entry(cid)
        if e is None:
            return None
        if self.db.cache.is_fresh(e):
            return e
        if self.db.first(sa.select(S.calibrations.c.id).where(S.calibrations.c.id == cid)) is None:
            self.db.cache.drop(cid)
            raise UnknownCalibration(cid)
        self.db.cache.confirmed(e)
        return e

    def text(self, cid: str) -> str:
        """The calibration file of ``cid``, as stored."""
        e = self._fresh(cid)
        if e is not None and e.text is not None:
            return e.text
        if not isinstance(cid, str) or not ID_RE.fullmatch(cid):
            raise UnknownCalibration(cid)
        row = self.db.first(sa.select(S.calibrations.c.json).where(S.calibrations.c.id == cid))
        if row is None:
            raise UnknownCalibration(cid)
        self.db.cache.put(cid, None, row["json"])
        return row["json"]

    def get(self, cid: str) -> Calibration:
        """The calibration ``cid``: parsed and validated once (:meth:`Calibration.from_json`), then cached."""
        e = self._fresh(cid)
        if e is not None and e.cal is not None:
            return e.cal
        text = self.text(cid)
        cal = Calibration.from_json(text, f"{cid}.json")
        self.db.cache.put(cid, cal, text)
        return cal

    def info(self, cid: str) -> dict[str, Any]:
        """The registry's summary of one calibration (cell, version, who, when, model, rms, ...)."""
        r = self.db.first(sa.select(*summary_columns()).where(S.calibrations.c.id == cid))
        if r is None:
            raise UnknownCalibration(cid)
        return summary(r)

    def list(self, cell: str | None = None) -> list[dict[str, Any]]:
        """Summaries of every calibration (of one cell when given), newest first."""
        q = sa.select(*summary_columns())
        if cell is not None:
            q = q.where(S.calibrations.c.cell == cell)
        with self.db.engine.connect() as conn:
            rows = [summary(r) for r in conn.execute(q).mappings()]
        rows.sort(key=lambda s: (s.get("created") or "", s["id"]), reverse=True)
        return rows

    def active_of(self, active_id: str | None,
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

    def ids(self) -> list[str]:
        """Every calibration's id, sorted."""
        with self.db.engine.connect() as conn:
            return [r[0] for r in conn.execute(sa.select(S.calibrations.c.id).order_by(S.calibrations.c.id))]

    def count(self) -> int:
        """How many calibrations are stored."""
        with self.db.engine.connect() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)).scalar())


__all__ = ["ID_RE", "Versions", "new_id"]
