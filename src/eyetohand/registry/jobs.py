"""Job records of the service's :class:`~eyetohand.service.jobs.JobManager`, and the heartbeats
that tell a job of a running instance from one an instance left behind when it stopped.

Every instance (one process with a registry open that runs jobs) registers itself and refreshes
its heartbeat every :data:`HEARTBEAT` seconds from a daemon thread; a job left queued or running by
an instance that stopped beating (for :data:`STALE` seconds, or whose process is gone on this host)
is reported as ``interrupted``.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import secrets
import socket
import threading
from typing import Any

import sqlalchemy as sa

from . import schema as S
from .database import Database
from .schema import now

#: seconds between an instance's heartbeats, and after which a silent instance counts as gone
HEARTBEAT = 5.0
STALE = 30.0


class Jobs:
    """Job records and the heartbeat of this instance (``instance``: host, process id and a random
    part) in the registry's database ``db``."""

    def __init__(self, db: Database):
        self.db = db
        self.instance = f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(4)}"
        self._beat: threading.Thread | None = None
        self._stop = threading.Event()

    def start_heartbeat(self) -> None:
        """Register this instance and refresh its heartbeat every HEARTBEAT seconds (a daemon thread):
        jobs of an instance that stopped beating are reported as interrupted."""
        if self._beat is not None:
            return
        t = now()
        day_ago = (_dt.datetime.now(_dt.timezone.utc) - _dt.timedelta(days=1)).isoformat(timespec="microseconds")
        with self.db.write() as conn:
            # instances silent for a day are long gone (killed ones never remove themselves)
            conn.execute(S.instances.delete().where(S.instances.c.heartbeat < day_ago))
            conn.execute(S.instances.insert().values(id=self.instance, host=socket.gethostname(), pid=os.getpid(),
                                                     started=t, heartbeat=t))

        def beat() -> None:
            while not self._stop.wait(HEARTBEAT):
                try:
                    with self.db.write() as conn:
                        conn.execute(S.instances.update().where(S.instances.c.id == self.instance)
                                     .values(heartbeat=now()))
                except sa.exc.SQLAlchemyError:
                    pass                    # the database is away for a moment; the next beat tries again
        self._beat = threading.Thread(target=beat, name="eyetohand-heartbeat", daemon=True)
        self._beat.start()

    def stop_heartbeat(self) -> None:
        """Stop the heartbeat and remove this instance's registration (its jobs then count as gone)."""
        if self._beat is None:
            return
        self._stop.set()
        self._beat.join(2)
        self._beat = None
        try:
            with self.db.write() as conn:
                conn.execute(S.instances.delete().where(S.instances.c.id == self.instance))
        except sa.exc.SQLAlchemyError:
            pass

    def save(self, record: dict[str, Any]) -> None:
        """Insert or replace the record of a job run by this instance."""
        vals = dict(state=record["state"], created=record["created"], updated=now(), owner=self.instance,
                    record=json.dumps(record, default=str))
        with self.db.write() as conn:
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

    def records(self, jid: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Job records, newest first; a job left queued or running by an instance that is gone is
        reported as ``interrupted``."""
        q = sa.select(S.jobs).order_by(S.jobs.c.created.desc(), S.jobs.c.id).limit(limit)
        if jid is not None:
            q = q.where(S.jobs.c.id == jid)
        out = []
        with self.db.engine.connect() as conn:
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

    def prune(self, keep: int) -> None:
        """Forget all but the ``keep`` newest finished jobs."""
        with self.db.write() as conn:
            old = conn.execute(sa.select(S.jobs.c.id).where(S.jobs.c.state.in_(
                ("done", "failed", "cancelled", "interrupted"))).order_by(S.jobs.c.created.desc(), S.jobs.c.id)
                .offset(keep)).scalars().all()
            if old:
                conn.execute(S.jobs.delete().where(S.jobs.c.id.in_(old)))

    def interrupt_own(self) -> None:
        """Mark this instance's unfinished jobs interrupted (on shutdown)."""
        for rec in self.records(limit=10_000):
            if rec.get("owner") == self.instance and rec.get("state") in ("queued", "running"):
                rec.pop("owner", None)
                rec["state"] = "interrupted"
                rec["error"] = "the service stopped before this job finished; submit it again"
                self.save(rec)


__all__ = ["HEARTBEAT", "Jobs", "STALE"]
