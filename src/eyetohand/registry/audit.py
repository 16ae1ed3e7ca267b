"""The audit log: every change of the registry appends its entry in the change's own transaction
(so a change and its entry are stored together or not at all), and is read back newest first."""

from __future__ import annotations

import json
from typing import Any

import sqlalchemy as sa

from . import schema as S
from .database import Database
from .schema import now


def append_audit(conn: sa.Connection, action: str, actor: str, cell: str | None = None, cid: str | None = None,
                 **detail: Any) -> None:
    """Append an entry to the audit log in the transaction of ``conn``."""
    conn.execute(S.audit.insert().values(at=now(), actor=actor[:200], action=action, cell=cell,
                                         calibration_id=cid, detail=json.dumps(detail, sort_keys=True,
                                                                               default=str)))


class AuditLog:
    """Reading the audit log of the registry's database ``db``."""

    def __init__(self, db: Database):
        self.db = db

    def entries(self, cell: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Audit entries, newest first (of one cell when given)."""
        q = sa.select(S.audit).order_by(S.audit.c.id.desc()).limit(limit)
        if cell is not None:
            q = q.where(S.audit.c.cell == cell)
        with self.db.engine.connect() as conn:
            rows = conn.execute(q).mappings().all()
        return [{"id": r["id"], "at": r["at"], "actor": r["actor"], "action": r["action"], "cell": r["cell"],
                 "calibration_id": r["calibration_id"], "detail": json.loads(r["detail"])} for r in rows]


__all__ = ["AuditLog", "append_audit"]
