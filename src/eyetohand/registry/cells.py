"""Cells: a camera, a robot and the calibration versions of that pair, one of them active.

A cell's active calibration is the ``cells.active_id`` column: one value, changed by one
``UPDATE`` (so two activations at once leave the last one, never two); a foreign key
``(name, active_id) -> calibrations (cell, id)`` makes the database itself refuse an active id
that is not one of the cell's versions.
"""

from __future__ import annotations

import re
from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import IntegrityError

from ..core.errors import InputError
from . import actions as A
from . import schema as S
from .audit import append_audit
from .database import Database
from .errors import Conflict, UnknownCell
from .schema import now, summary, summary_columns

#: a cell name: letters, digits, '.', '_', '-', at most 64 characters, starting with a letter or digit
CELL_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def check_cell_name(name: Any) -> str:
    if not isinstance(name, str) or not CELL_RE.fullmatch(name):
        raise InputError(f"cell name {name!r}: use 1-64 letters, digits, '.', '_' or '-', starting with a letter "
                         "or digit (e.g. line-3-pick)")
    return name


def cell_row(conn: sa.Connection, name: str, lock: bool = False) -> Any:
    """The row of cell ``name`` (UnknownCell), locked for the transaction when ``lock``."""
    q = sa.select(S.cells).where(S.cells.c.name == name)
    if lock:
        q = q.with_for_update()
    row = conn.execute(q).mappings().first()
    if row is None:
        raise UnknownCell(name)
    return row


class Cells:
    """The cells of the registry's database ``db`` (a cell's active id read here refreshes the
    cache's)."""

    def __init__(self, db: Database):
        self.db = db

    def create(self, name: str, description: str = "", actor: str = "eyetohand") -> dict[str, Any]:
        """Create cell ``name`` (Conflict when it exists); returns it as :meth:`get` does."""
        check_cell_name(name)
        try:
            with self.db.write() as conn:
                conn.execute(S.cells.insert().values(name=name, description=description or "", created=now()))
                append_audit(conn, "create-cell", actor, cell=name, description=description or "")
        except IntegrityError:
            raise Conflict(f"cell {name!r} exists") from None
        return self.get(name)

    def all(self) -> list[dict[str, Any]]:
        """Every cell: name, description, created, active_id, versions (count), by name."""
        n = (sa.select(S.calibrations.c.cell, sa.func.count().label("n"))
             .where(S.calibrations.c.cell.is_not(None)).group_by(S.calibrations.c.cell).subquery())
        q = (sa.select(S.cells, sa.func.coalesce(n.c.n, 0).label("versions"))
             .outerjoin(n, n.c.cell == S.cells.c.name).order_by(S.cells.c.name))
        with self.db.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    def get(self, name: str) -> dict[str, Any]:
        """A cell with its versions (newest first)."""
        with self.db.engine.connect() as conn:
            row = cell_row(conn, name)
            vers = conn.execute(sa.select(*summary_columns()).where(S.calibrations.c.cell == name)
                                .order_by(S.calibrations.c.version.desc())).mappings().all()
        self.db.cache.set_active(name, row["active_id"])
        return {"name": row["name"], "description": row["description"], "created": row["created"],
                "active_id": row["active_id"],
                "no_active": None if row["active_id"] else A.no_active_sentence(name),
                "versions": [{**summary(v), "active": v["id"] == row["active_id"]} for v in vers]}

    def delete(self, name: str, actor: str = "eyetohand") -> None:
        """Delete an empty cell (Conflict when it has versions)."""
        with self.db.write() as conn:
            row = cell_row(conn, name, lock=True)
            n = conn.execute(sa.select(sa.func.count()).select_from(S.calibrations)
                             .where(S.calibrations.c.cell == name)).scalar()
            if n:
                last = f" (its active version {row['active_id']} last, with deactivate)" if row["active_id"] else ""
                raise Conflict(f"cell {name!r} has {n} calibration{'s' if n > 1 else ''}; delete them first{last}")
            conn.execute(S.cells.delete().where(S.cells.c.name == name))
            append_audit(conn, "delete-cell", actor, cell=name)
        self.db.cache.drop_active(name)


__all__ = ["CELL_RE", "Cells", "cell_row", "check_cell_name"]
