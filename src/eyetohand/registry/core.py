"""The calibration registry: cells, their calibration versions, verifications, jobs, audit log.

One database (SQLAlchemy Core) shared by every process that opens it (:mod:`.database`).  Every
change is one transaction that also appends its audit entry (:mod:`.audit`), so a process killed
in the middle of a change leaves either all of it or none.  :class:`Registry` is the one object
the service and the command line use, a facade over its parts, one concern each in its own
module (each part gets the :class:`~.database.Database` and the parts it reads from):

* :mod:`.cells`: the cells;
* :mod:`.versions`: storing, reading and deleting calibrations (a new version numbered under a
  lock of its cell's row), read once and cached (:mod:`.cache`);
* :mod:`.activation`: the active version of a cell (a version named by id or ``vN``), what an activation or a deletion would change
  (:mod:`.actions`), and resolving a cell name or an id to the calibration a robot gets;
* :mod:`.verifications`: the verification records;
* :mod:`.jobs`: the service's job records and the heartbeats of the instances running them;
* :mod:`.audit`: the audit log.

Reads for mapping are cached in the process: a calibration is immutable once written, so its
parsed :class:`~eyetohand.Calibration` is kept by id; whether it still exists (another process
may delete it) and which calibration a cell has active are re-read at most every ``cache_ttl``
seconds (default 1 s): another process's activation or deletion is seen here within that time,
and at once for changes made through this object.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Callable

from .activation import Activation
from .audit import AuditLog
from .cells import Cells
from .database import Database, sqlite_url
from .jobs import Jobs
from .verifications import Verifications
from .versions import Versions


def _part(part: str, method: Callable[..., Any]) -> Any:
    """A method of :class:`Registry` that is ``method`` of its part ``part`` (its signature and
    docstring shown as the part's)."""
    @functools.wraps(method)
    def call(self: "Registry", *args: Any, **kw: Any) -> Any:
        return method(getattr(self, part), *args, **kw)
    return call


class Registry:
    """The registry at ``url`` (its schema is created or upgraded on open).

    Each method is one of a part's, named here as the service and the command line call it.

    Parameters
    ----------
    url : str
        ``sqlite:///path/registry.sqlite3`` or ``postgresql+psycopg://user@host/db``.
    cache_ttl : float
        Seconds a cached existence check or active id is trusted (see the module's docstring).
    """

    def __init__(self, url: str, *, cache_ttl: float = 1.0):
        self.db = Database(url, cache_ttl=cache_ttl)
        self._cells = Cells(self.db)
        self._versions = Versions(self.db)
        self._activation = Activation(self.db, self._cells, self._versions)
        self._verifications = Verifications(self.db)
        self._jobs = Jobs(self.db)
        self._audit = AuditLog(self.db)

    @classmethod
    def for_data_dir(cls, folder: str | Path, url: str | None = None, **kw: Any) -> "Registry":
        """The registry at ``url``, or at ``$EYETOHAND_DB``, or the SQLite file in ``folder``."""
        return cls(url or os.environ.get("EYETOHAND_DB") or sqlite_url(folder), **kw)

    def close(self) -> None:
        """Stop this instance's heartbeat and close the database's connections."""
        self._jobs.stop_heartbeat()
        self.db.engine.dispose()

    # ----------------------------------------------------------------- the database
    url = property(lambda self: self.db.url, doc="The database's URL.")
    engine = property(lambda self: self.db.engine, doc="The SQLAlchemy engine.")
    shown_url = property(lambda self: self.db.shown_url, doc="The URL without its password.")
    dialect = property(lambda self: self.db.dialect, doc="``sqlite`` or ``postgresql``.")
    cache_ttl = property(lambda self: self.db.cache_ttl, lambda self, v: setattr(self.db, "cache_ttl", v),
                         doc=Database.cache_ttl.__doc__)
    write = _part("db", Database.write)
    get_meta = _part("db", Database.get_meta)

    # ----------------------------------------------------------------- cells
    create_cell = _part("_cells", Cells.create)
    cells = _part("_cells", Cells.all)
    cell = _part("_cells", Cells.get)
    delete_cell = _part("_cells", Cells.delete)

    # ----------------------------------------------------------------- calibrations
    add = _part("_versions", Versions.add)
    upload = _part("_versions", Versions.upload)
    delete = _part("_versions", Versions.delete)
    cached = _part("_versions", Versions.cached)
    text = _part("_versions", Versions.text)
    get = _part("_versions", Versions.get)
    info = _part("_versions", Versions.info)
    list = _part("_versions", Versions.list)
    ids = _part("_versions", Versions.ids)
    __len__ = _part("_versions", Versions.count)

    # ----------------------------------------------------------------- active versions
    version_id = _part("_activation", Activation.version_id)
    preview_activation = _part("_activation", Activation.preview_activation)
    preview_deletion = _part("_activation", Activation.preview_deletion)
    activate = _part("_activation", Activation.activate)
    fresh_active = _part("_activation", Activation.fresh_active)
    active_id = _part("_activation", Activation.active_id)
    active_calibration_id = _part("_activation", Activation.active_calibration_id)
    resolve = _part("_activation", Activation.resolve)
    resolve_id = _part("_activation", Activation.resolve_id)

    # ----------------------------------------------------------------- verifications, audit
    add_verification = _part("_verifications", Verifications.add)
    verifications = _part("_verifications", Verifications.history)
    verification = _part("_verifications", Verifications.record)
    audit = _part("_audit", AuditLog.entries)

    # ----------------------------------------------------------------- jobs
    instance = property(lambda self: self._jobs.instance, doc="This instance's id in the job records.")
    start_heartbeat = _part("_jobs", Jobs.start_heartbeat)
    stop_heartbeat = _part("_jobs", Jobs.stop_heartbeat)
    save_job = _part("_jobs", Jobs.save)
    job_records = _part("_jobs", Jobs.records)
    prune_jobs = _part("_jobs", Jobs.prune)
    interrupt_own = _part("_jobs", Jobs.interrupt_own)


__all__ = ["Registry"]
