"""Verifications of stored calibrations: each record (:meth:`eyetohand.analysis.verify.Verification.to_dict`)
kept whole, with its calibration, cell, verdict, rms, max and diagnosis in columns for the history."""

from __future__ import annotations

import json
from typing import Any

import sqlalchemy as sa

from . import schema as S
from .audit import append_audit
from .cells import cell_row
from .database import Database
from .errors import UnknownCalibration
from .schema import now


class Verifications:
    """The verification records of the registry's database ``db``."""

    def __init__(self, db: Database):
        self.db = db

    def add(self, cid: str, record: dict[str, Any], actor: str = "eyetohand") -> int:
        """Store a verification record (:meth:`eyetohand.analysis.verify.Verification.to_dict`) of calibration ``cid``."""
        with self.db.write() as conn:
            row = conn.execute(sa.select(S.calibrations.c.cell).where(S.calibrations.c.id == cid)).first()
            if row is None:
                raise UnknownCalibration(cid)
            res = conn.execute(S.verifications.insert().values(
                calibration_id=cid, cell=row[0], verified=str(record.get("verified")), stored=now(),
                actor=actor[:200], passed=bool(record.get("passed")), rms=record.get("rms"),
                max=record.get("max"), n=int(record.get("n") or 0),
                diagnosis=(record.get("pattern") or {}).get("kind"), record=json.dumps(record, allow_nan=False)))
            vid = int(res.inserted_primary_key[0])
            append_audit(conn, "verify", actor, cell=row[0], cid=cid, verification=vid,
                         verdict=record.get("verdict"), rms=record.get("rms"))
        return vid

    def history(self, cell: str | None = None, calibration: str | None = None,
                      limit: int = 1000) -> list[dict[str, Any]]:
        """Verification summaries, oldest first (a history to plot)."""
        v = S.verifications
        q = sa.select(v.c.id, v.c.calibration_id, v.c.cell, v.c.verified, v.c.actor, v.c.passed, v.c.rms, v.c.max,
                      v.c.n, v.c.diagnosis, v.c.record).order_by(v.c.id.desc()).limit(limit)
        if cell is not None:
            q = q.where(v.c.cell == cell)
        if calibration is not None:
            q = q.where(v.c.calibration_id == calibration)
        with self.db.engine.connect() as conn:
            if cell is not None:
                cell_row(conn, cell)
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

    def record(self, vid: int) -> dict[str, Any]:
        """The whole record of verification ``vid`` (KeyError when unknown)."""
        row = self.db.first(sa.select(S.verifications.c.record).where(S.verifications.c.id == vid))
        if row is None:
            raise KeyError(vid)
        return json.loads(row["record"])


__all__ = ["Verifications"]
