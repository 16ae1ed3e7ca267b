"""Which calibration a cell's map uses: activating a version (roll back, roll forward), what an
activation or a deletion would change (:mod:`.actions`), and resolving a cell name or an id to
the calibration a robot gets (:meth:`Activation.resolve`), the active id cached for ``cache_ttl``
seconds (another process's activation is seen here within that time, at once for changes made
through this object)."""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa

from ..calibration.record import Calibration
from ..core.errors import InputError
from . import actions as A
from . import schema as S
from .actions import ChangePreview
from .audit import append_audit
from .cells import Cells, cell_row
from .database import Database
from .errors import Conflict, NeedsConfirmation, NoActiveCalibration, UnknownCalibration, UnknownCell
from .versions import ID_RE, Versions


class Activation:
    """Which version of each cell is active, in the registry's database ``db``, its ``cells`` and
    calibration ``versions``."""

    def __init__(self, db: Database, cells: Cells, versions: Versions):
        self.db = db
        self.cells = cells
        self.versions = versions

    def version_id(self, name: str, key: str) -> str:
        """The calibration id of ``key`` among the versions of cell ``name``: an id, or ``vN`` / ``N``
        for version N.  UnknownCell, UnknownCalibration; Conflict for another cell's calibration;
        InputError naming the versions for a version number the cell does not have."""
        versions = self.cells.get(name)["versions"]
        if any(v["id"] == key for v in versions):
            return key
        k = key[1:] if key[:1] in ("v", "V") else key
        if k.isdigit():
            for v in versions:
                if v["version"] == int(k):
                    return v["id"]
            listed = ", ".join(f"v{v['version']} {v['id']}" for v in versions[:10]) or "none"
            raise InputError(f"cell {name!r} has no version {key!r}; its versions: {listed}")
        if self.versions.info(key)["cell"] != name:                   # UnknownCalibration when it is no calibration
            raise Conflict(f"calibration {key!r} is not a version of cell {name!r}")
        return key                                           # added since the list was read


    def preview_activation(self, name: str, key: str) -> ChangePreview:
        """What activating version ``key`` (an id or ``vN``) of cell ``name`` would change: the
        cell's map, the version in use, their comparison, and what it must be confirmed with
        (:class:`~.actions.ChangePreview`).  Nothing is changed."""
        cid = self.version_id(name, key)
        active, active_cal = self.versions.active_of(self.active_id(name), cid)
        return A.activation_preview(name, self.versions.info(cid), self.versions.get(cid), active, active_cal)

    def preview_deletion(self, cid: str) -> ChangePreview:
        """What deleting calibration ``cid`` would change (its cell's map, or none).  Nothing is changed."""
        target = self.versions.info(cid)
        cell = target["cell"]
        if cell is None:
            return A.deletion_preview(None, target, self.versions.get(cid), None, None, 0)
        c = self.cells.get(cell)
        active, active_cal = self.versions.active_of(c["active_id"], cid)
        return A.deletion_preview(cell, target, self.versions.get(cid), active, active_cal, len(c["versions"]) - 1)

    def activate(self, name: str, cid: str, actor: str = "eyetohand", confirm: str | None = None) -> dict[str, Any]:
        """Make ``cid`` (a version of cell ``name``: an id or ``vN``) the cell's active calibration.

        A version of another geometry than the active one (units, heights, calibrated area:
        :func:`~.compare.compare_geometry`) is refused with :class:`NeedsConfirmation` unless
        ``confirm="geometry"``; the check is made under the lock of the cell's row, against the
        version active then."""
        A.check_confirm(confirm)
        cid = self.version_id(name, cid)
        target, cal = self.versions.info(cid), self.versions.get(cid)
        with self.db.write() as conn:
            row = cell_row(conn, name, lock=True)
            owner = conn.execute(sa.select(S.calibrations.c.cell).where(S.calibrations.c.id == cid)).first()
            if owner is None:
                raise UnknownCalibration(cid)
            if owner[0] != name:
                raise Conflict(f"calibration {cid!r} is not a version of cell {name!r}")
            active, active_cal = self.versions.active_of(row["active_id"], cid)
            pv = A.activation_preview(name, target, cal, active, active_cal, maps=False)
            if pv.needs is not None and confirm != pv.needs:
                raise NeedsConfirmation(pv)
            conn.execute(S.cells.update().where(S.cells.c.name == name).values(active_id=cid))
            append_audit(conn, "activate", actor, cell=name, cid=cid, previous=row["active_id"],
                         **({"confirmed": confirm, "differs": pv.differs} if pv.needs else {}))
        self.db.cache.set_active(name, cid)
        return self.cells.get(name)

    def fresh_active(self, name: str) -> str | None:
        """The cached active id of cell ``name`` when it is fresh (no database query), else None."""
        return self.db.cache.active(name)[1]

    def active_id(self, name: str) -> str | None:
        """The active calibration of cell ``name`` (UnknownCell; cached for ``cache_ttl`` s)."""
        hit, cid = self.db.cache.active(name)
        if hit:
            return cid
        row = self.db.first(sa.select(S.cells.c.active_id).where(S.cells.c.name == name))
        if row is None:
            self.db.cache.drop_active(name)
            raise UnknownCell(name)
        self.db.cache.set_active(name, row["active_id"])
        return row["active_id"]

    def resolve(self, name_or_id: str) -> Calibration:
        """A cell name -> its active calibration; else a calibration id -> that calibration.
        UnknownCalibration / UnknownCell when neither (or the cell has no active calibration)."""
        return self.versions.get(self.resolve_id(name_or_id))

    def resolve_id(self, name_or_id: str) -> str:
        """The calibration id :meth:`resolve` would use.  No database query when the cell's active id,
        or the calibration itself, is in the cache and fresh."""
        hit, cid = self.db.cache.active(name_or_id)
        if not hit:
            if self.versions.cached(name_or_id):
                return name_or_id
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


__all__ = ["Activation"]
