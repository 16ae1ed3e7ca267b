"""The registry's tables and its versioned schema.

``TABLES`` (SQLAlchemy Core) describe the current schema, version
:data:`SCHEMA_VERSION`; the queries of the registry's parts use them.
A database records the version it is at in the ``schema_version`` table (one
row per applied step).  :func:`upgrade` applies the missing steps of
:data:`STEPS` in order, each in its own transaction, under a lock that a
second process starting at the same time waits for (SQLite: ``BEGIN
IMMEDIATE``; PostgreSQL: a transaction-level advisory lock).  A step is
written once and never changed: a later schema is a new step.  A database at
a newer version than this code knows is refused (:class:`RegistryError`).

Times are ISO 8601 UTC strings (the same text on SQLite and PostgreSQL).
"""

from __future__ import annotations

import json
import datetime as dt
from typing import Any, Callable

import sqlalchemy as sa

from ..calibration.record import Calibration
from ..core.errors import EyetohandError

#: the schema this code reads and writes
SCHEMA_VERSION = 3
#: PostgreSQL advisory lock key held while the schema is upgraded
MIGRATION_LOCK = 0x6579_6574


class RegistryError(EyetohandError):
    """The registry database cannot be used (newer schema, bad URL, ...)."""


def now() -> str:
    """The current UTC time, ISO 8601 with microseconds (sortable as text)."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="microseconds")


metadata = sa.MetaData()

schema_version = sa.Table(
    "schema_version", metadata,
    sa.Column("version", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("applied", sa.String(40), nullable=False),
)

meta = sa.Table(
    "meta", metadata,
    sa.Column("key", sa.String(400), primary_key=True),
    sa.Column("value", sa.Text, nullable=False),
)

cells = sa.Table(
    "cells", metadata,
    sa.Column("name", sa.String(64), primary_key=True),
    sa.Column("description", sa.Text, nullable=False, default=""),
    sa.Column("created", sa.String(40), nullable=False),
    sa.Column("active_id", sa.String(64), nullable=True),
    # the active calibration is one of the cell's own versions (checked by the database)
    sa.ForeignKeyConstraint(["name", "active_id"], ["calibrations.cell", "calibrations.id"],
                            name="fk_cells_active", use_alter=True),
)

calibrations = sa.Table(
    "calibrations", metadata,
    sa.Column("id", sa.String(64), primary_key=True),
    sa.Column("cell", sa.String(64), sa.ForeignKey("cells.name", name="fk_calibrations_cell"), nullable=True),
    sa.Column("version", sa.Integer, nullable=True),          # 1, 2, ... within the cell (NULL: no cell)
    sa.Column("json", sa.Text, nullable=False),               # the calibration file, byte for byte
    sa.Column("created", sa.String(40), nullable=True),       # the calibration's own 'created'
    sa.Column("stored", sa.String(40), nullable=False),       # when it entered the registry
    sa.Column("created_by", sa.String(200), nullable=False),
    sa.Column("source", sa.String(40), nullable=False),       # fit, upload, import
    sa.Column("model", sa.String(64), nullable=True),
    sa.Column("optimizer", sa.String(64), nullable=True),
    sa.Column("units", sa.String(16), nullable=True),
    sa.Column("n", sa.Integer, nullable=True),
    sa.Column("rms", sa.Float, nullable=True),
    sa.Column("max", sa.Float, nullable=True),
    sa.Column("settings", sa.Text, nullable=True),            # JSON: optimizer name, seed, settings (step 2)
    # the expected error on new points and how it was obtained (step 3; Calibration.expected_error)
    sa.Column("expected_rms", sa.Float, nullable=True),
    sa.Column("expected_how", sa.String(120), nullable=True),
    sa.UniqueConstraint("cell", "id", name="uq_calibrations_cell_id"),
    sa.UniqueConstraint("cell", "version", name="uq_calibrations_cell_version"),
)

audit = sa.Table(
    "audit", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("at", sa.String(40), nullable=False),
    sa.Column("actor", sa.String(200), nullable=False),
    sa.Column("action", sa.String(32), nullable=False),
    sa.Column("cell", sa.String(64), nullable=True),
    sa.Column("calibration_id", sa.String(64), nullable=True),
    sa.Column("detail", sa.Text, nullable=False, default="{}"),   # JSON
)

verifications = sa.Table(
    "verifications", metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("calibration_id", sa.String(64), sa.ForeignKey("calibrations.id", name="fk_verifications_cal"),
              nullable=False),
    sa.Column("cell", sa.String(64), nullable=True),
    sa.Column("verified", sa.String(40), nullable=False),
    sa.Column("stored", sa.String(40), nullable=False),
    sa.Column("actor", sa.String(200), nullable=False),
    sa.Column("passed", sa.Boolean, nullable=False),
    sa.Column("rms", sa.Float, nullable=True),
    sa.Column("max", sa.Float, nullable=True),
    sa.Column("n", sa.Integer, nullable=False),
    sa.Column("diagnosis", sa.String(32), nullable=True),
    sa.Column("record", sa.Text, nullable=False),             # eyetohand.verification JSON
)

jobs = sa.Table(
    "jobs", metadata,
    sa.Column("id", sa.String(32), primary_key=True),
    sa.Column("state", sa.String(16), nullable=False),
    sa.Column("created", sa.String(40), nullable=False),
    sa.Column("updated", sa.String(40), nullable=False),
    sa.Column("owner", sa.String(200), nullable=False),      # the instance running it
    sa.Column("record", sa.Text, nullable=False),            # JSON (no history)
)

instances = sa.Table(
    "instances", metadata,
    sa.Column("id", sa.String(64), primary_key=True),
    sa.Column("host", sa.String(255), nullable=False),
    sa.Column("pid", sa.Integer, nullable=False),
    sa.Column("started", sa.String(40), nullable=False),
    sa.Column("heartbeat", sa.String(40), nullable=False),
)

sa.Index("ix_calibrations_cell", calibrations.c.cell)
sa.Index("ix_audit_cell", audit.c.cell, audit.c.id)
sa.Index("ix_verifications_cell", verifications.c.cell, verifications.c.id)
sa.Index("ix_verifications_cal", verifications.c.calibration_id)


# --------------------------------------------------------------------------- the steps

def _step1(conn: sa.Connection) -> None:
    """Cells, calibrations (without ``settings``), the audit log, key/value meta."""
    m = sa.MetaData()
    sa.Table("meta", m, sa.Column("key", sa.String(400), primary_key=True),
             sa.Column("value", sa.Text, nullable=False))
    sa.Table("cells", m, sa.Column("name", sa.String(64), primary_key=True),
             sa.Column("description", sa.Text, nullable=False), sa.Column("created", sa.String(40), nullable=False),
             sa.Column("active_id", sa.String(64), nullable=True),
             sa.ForeignKeyConstraint(["name", "active_id"], ["calibrations.cell", "calibrations.id"],
                                     name="fk_cells_active", use_alter=True))
    cal = sa.Table(
        "calibrations", m, sa.Column("id", sa.String(64), primary_key=True),
        sa.Column("cell", sa.String(64), sa.ForeignKey("cells.name", name="fk_calibrations_cell"), nullable=True),
        sa.Column("version", sa.Integer, nullable=True), sa.Column("json", sa.Text, nullable=False),
        sa.Column("created", sa.String(40), nullable=True), sa.Column("stored", sa.String(40), nullable=False),
        sa.Column("created_by", sa.String(200), nullable=False), sa.Column("source", sa.String(40), nullable=False),
        sa.Column("model", sa.String(64), nullable=True), sa.Column("optimizer", sa.String(64), nullable=True),
        sa.Column("units", sa.String(16), nullable=True), sa.Column("n", sa.Integer, nullable=True),
        sa.Column("rms", sa.Float, nullable=True), sa.Column("max", sa.Float, nullable=True),
        sa.UniqueConstraint("cell", "id", name="uq_calibrations_cell_id"),
        sa.UniqueConstraint("cell", "version", name="uq_calibrations_cell_version"))
    aud = sa.Table(
        "audit", m, sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("at", sa.String(40), nullable=False), sa.Column("actor", sa.String(200), nullable=False),
        sa.Column("action", sa.String(32), nullable=False), sa.Column("cell", sa.String(64), nullable=True),
        sa.Column("calibration_id", sa.String(64), nullable=True), sa.Column("detail", sa.Text, nullable=False))
    sa.Index("ix_calibrations_cell", cal.c.cell)
    sa.Index("ix_audit_cell", aud.c.cell, aud.c.id)
    m.create_all(conn)


def _step2(conn: sa.Connection) -> None:
    """The optimizer settings of each calibration (filled from its file), verifications, jobs, instances."""
    conn.execute(sa.text("ALTER TABLE calibrations ADD COLUMN settings TEXT"))
    rows = conn.execute(sa.text("SELECT id, json FROM calibrations")).all()
    for cid, text in rows:
        conn.execute(sa.text("UPDATE calibrations SET settings = :s WHERE id = :i"),
                     {"s": settings_summary(json.loads(text)), "i": cid})
    m = sa.MetaData()
    sa.Table("calibrations", m, sa.Column("id", sa.String(64), primary_key=True))   # for the foreign key
    ver = sa.Table(
        "verifications", m, sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("calibration_id", sa.String(64), sa.ForeignKey("calibrations.id", name="fk_verifications_cal"),
                  nullable=False),
        sa.Column("cell", sa.String(64), nullable=True), sa.Column("verified", sa.String(40), nullable=False),
        sa.Column("stored", sa.String(40), nullable=False), sa.Column("actor", sa.String(200), nullable=False),
        sa.Column("passed", sa.Boolean, nullable=False), sa.Column("rms", sa.Float, nullable=True),
        sa.Column("max", sa.Float, nullable=True), sa.Column("n", sa.Integer, nullable=False),
        sa.Column("diagnosis", sa.String(32), nullable=True), sa.Column("record", sa.Text, nullable=False))
    sa.Table("jobs", m, sa.Column("id", sa.String(32), primary_key=True),
             sa.Column("state", sa.String(16), nullable=False), sa.Column("created", sa.String(40), nullable=False),
             sa.Column("updated", sa.String(40), nullable=False), sa.Column("owner", sa.String(200), nullable=False),
             sa.Column("record", sa.Text, nullable=False))
    sa.Table("instances", m, sa.Column("id", sa.String(64), primary_key=True),
             sa.Column("host", sa.String(255), nullable=False), sa.Column("pid", sa.Integer, nullable=False),
             sa.Column("started", sa.String(40), nullable=False), sa.Column("heartbeat", sa.String(40), nullable=False))
    sa.Index("ix_verifications_cell", ver.c.cell, ver.c.id)
    sa.Index("ix_verifications_cal", ver.c.calibration_id)
    m.create_all(conn, tables=[m.tables[t] for t in ("verifications", "jobs", "instances")])


def _step3(conn: sa.Connection) -> None:
    """The expected error on new points of each calibration (filled from its file: the stored
    ``rms`` column is the training rms, which for a smoother is nearly zero)."""
    conn.execute(sa.text("ALTER TABLE calibrations ADD COLUMN expected_rms FLOAT"))
    conn.execute(sa.text("ALTER TABLE calibrations ADD COLUMN expected_how VARCHAR(120)"))
    rows = conn.execute(sa.text("SELECT id, json FROM calibrations")).all()
    for cid, text in rows:
        rms, how = expected_summary(text)
        conn.execute(sa.text("UPDATE calibrations SET expected_rms = :r, expected_how = :h WHERE id = :i"),
                     {"r": rms, "h": how, "i": cid})


def expected_summary(text: str) -> tuple[float | None, str]:
    """``(rms, how)`` of a calibration file's expected error on new points
    (:meth:`eyetohand.calibration.record.Calibration.expected_error`, from what the file stores); a file
    that no longer loads gives ``(None, why)``."""
    try:
        e = Calibration.from_json(text, source="stored calibration").expected_error()
    except (EyetohandError, ValueError) as exc:
        return None, f"not read: {exc}"[:120]
    return e.rms, e.how[:120]


def settings_summary(data: dict) -> str:
    """JSON text of a calibration file's optimizer name, seed and settings (the ``settings`` column)."""
    opt = data.get("optimizer") if isinstance(data, dict) else None
    opt = opt if isinstance(opt, dict) else {}
    return json.dumps({k: opt.get(k) for k in ("name", "seed", "settings")}, sort_keys=True, default=str)


def summary_columns() -> list[sa.Column]:
    """The columns of a calibration's summary (:func:`summary`)."""
    c = calibrations.c
    return [c.id, c.cell, c.version, c.created, c.stored, c.created_by, c.source, c.model, c.optimizer,
            c.units, c.n, c.rms, c.max, c.settings, c.expected_rms, c.expected_how]


def summary(r: Any) -> dict[str, Any]:
    """A calibration's summary (cell, version, who, when, model, rms, ...) from a row of
    :func:`summary_columns`."""
    return {"id": r["id"], "cell": r["cell"], "version": r["version"], "created": r["created"],
            "stored": r["stored"], "created_by": r["created_by"], "source": r["source"], "model": r["model"],
            "optimizer": r["optimizer"], "units": r["units"], "n": r["n"],
            "expected_rms": r["expected_rms"], "expected_how": r["expected_how"],
            "rms": r["rms"], "max": r["max"],
            "settings": json.loads(r["settings"]) if r["settings"] else None}


#: version -> step; step ``k`` takes a database at version ``k - 1`` to ``k``
STEPS: dict[int, Callable[[sa.Connection], None]] = {1: _step1, 2: _step2, 3: _step3}
assert sorted(STEPS) == list(range(1, SCHEMA_VERSION + 1))


def current_version(conn: sa.Connection) -> int:
    """The database's schema version (0: empty)."""
    if not sa.inspect(conn).has_table("schema_version"):
        return 0
    v = conn.execute(sa.select(sa.func.max(schema_version.c.version))).scalar()
    return int(v or 0)


def upgrade(engine: sa.Engine, target: int = SCHEMA_VERSION) -> list[int]:
    """Bring the database to ``target`` (default: the current schema); returns the steps applied."""
    if target > SCHEMA_VERSION:
        raise ValueError(f"target {target} > {SCHEMA_VERSION}")
    applied = []
    while True:
        with engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": MIGRATION_LOCK})
            schema_version.create(conn, checkfirst=True)
            v = current_version(conn)
            if v > SCHEMA_VERSION:
                raise RegistryError(f"the registry database has schema version {v}; this eyetohand reads up to "
                                    f"{SCHEMA_VERSION} (upgrade eyetohand)")
            if v >= target:
                return applied
            STEPS[v + 1](conn)
            conn.execute(schema_version.insert().values(version=v + 1, applied=now()))
            applied.append(v + 1)


__all__ = ["SCHEMA_VERSION", "STEPS", "RegistryError", "audit", "calibrations", "cells", "current_version",
           "expected_summary", "instances", "jobs", "meta", "metadata", "now", "schema_version", "settings_summary",
           "summary", "summary_columns", "upgrade", "verifications"]
