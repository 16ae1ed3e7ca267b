"""Moving calibrations between a data folder of calibration files and the registry.

:func:`import_folder` reads ``<id>.json`` files (what the service kept before
the registry, and what ``eyetohand calibrate --out`` writes), validates each
as :meth:`Calibration.load` does (:meth:`Calibration.from_json`), and stores its text byte for byte under its
id.  It is idempotent: a file whose id is already stored with the same text is
skipped; one stored with a different text is reported as a conflict and left
alone.  Job records of the old ``jobs/`` subfolder come along (a job that was
queued or running is recorded as interrupted).  Nothing in the folder is
changed or removed.

:func:`export_folder` writes every stored calibration back as ``<id>.json``
(``eyetohand map`` reads them), byte-identical to what was imported or fitted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from ..core.errors import EyetohandError
from ..core.io import atomic_write_text, read_input_text
from . import schema as S
from ..calibration.record import Calibration
from .audit import append_audit
from .core import Registry
from .versions import ID_RE

FINISHED = ("done", "failed", "cancelled", "interrupted")


@dataclass
class ImportReport:
    """What :func:`import_folder` did: ids imported, skipped (already there, same text), and
    files left out with the reason (invalid, or a different text under an existing id)."""

    imported: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    jobs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"imported": len(self.imported), "skipped": len(self.skipped), "problems": list(self.problems),
                "jobs": self.jobs}

    def summary(self) -> str:
        s = f"{len(self.imported)} imported, {len(self.skipped)} already there"
        if self.jobs:
            s += f", {self.jobs} job records"
        if self.problems:
            s += f", {len(self.problems)} left out"
        return s


def import_folder(reg: Registry, folder: str | Path, actor: str = "eyetohand", cell: str | None = None
                  ) -> ImportReport:
    """Import the calibration files ``folder/<id>.json`` (and ``folder/jobs/*.json``) into ``reg``."""
    folder = Path(folder)
    rep = ImportReport()
    if not folder.is_dir():
        raise EyetohandError(f"{folder}: not a folder")
    for p in sorted(folder.glob("*.json")):
        cid = p.stem
        if not ID_RE.fullmatch(cid):
            rep.problems.append(f"{p.name}: the file name is not a calibration id (letters, digits, '_', '-')")
            continue
        try:
            text = read_input_text(p, EyetohandError, "calibration file")
            cal = Calibration.from_json(text, p.name)
        except EyetohandError as exc:
            rep.problems.append(str(exc))
            continue
        try:
            have = reg.text(cid)
        except KeyError:
            have = None
        if have is not None:
            if have == text:
                rep.skipped.append(cid)
            else:
                rep.problems.append(f"{p.name}: the registry holds a different calibration under id {cid!r}; "
                                    "left as it is")
            continue
        try:
            reg.add(cal, cell=cell, actor=actor, source="import", text=text, cid=cid, action="import")
        except Exception as exc:                   # another process imported it just now
            if reg.text(cid) == text:
                rep.skipped.append(cid)
                continue
            rep.problems.append(f"{p.name}: {exc}")
            continue
        rep.imported.append(cid)
    rep.jobs = _import_jobs(reg, folder / "jobs")
    return rep


def _import_jobs(reg: Registry, folder: Path) -> int:
    if not folder.is_dir():
        return 0
    n = 0
    for p in sorted(folder.glob("*.json")):
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
            rec = {"id": p.stem, "state": str(d["state"]), "generation": int(d.get("generation") or 0),
                   "n_generations": int(d.get("n_generations") or 0), "best": d.get("best"),
                   "result": d.get("result"), "error": d.get("error"), "created": str(d.get("created") or ""),
                   "request": dict(d.get("request") or {})}
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if rec["state"] not in FINISHED:
            rec["state"] = "interrupted"
            rec["error"] = "the service stopped before this job finished; submit it again"
        with reg.engine.connect() as conn:
            if conn.execute(sa.select(S.jobs.c.id).where(S.jobs.c.id == rec["id"])).first() is not None:
                continue
        reg.save_job(rec)
        n += 1
    return n


def export_folder(reg: Registry, folder: str | Path, ids: list[str] | None = None, force: bool = False
                  ) -> list[str]:
    """Write each stored calibration (or those of ``ids``) to ``folder/<id>.json``; returns the ids
    written.  An existing file with other content is refused unless ``force``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for cid in ids if ids is not None else reg.ids():
        text = reg.text(cid)
        path = folder / f"{cid}.json"
        if path.exists() and not force:
            if path.read_text(encoding="utf-8") == text:
                out.append(cid)
                continue
            raise EyetohandError(f"{path}: exists with other content; give --force to replace it")
        atomic_write_text(path, text)
        out.append(cid)
    return out


def auto_import(reg: Registry, folder: str | Path) -> ImportReport | None:
    """Import ``folder``'s calibration files once (the first start of ``serve`` on it): the
    import is recorded in ``meta`` and in the audit log.  None when it was done before."""
    folder = Path(folder).resolve()
    key = f"imported:{folder}"
    if reg.get_meta(key) is not None:
        return None
    has_files = folder.is_dir() and (any(folder.glob("*.json")) or (folder / "jobs").is_dir())
    rep = import_folder(reg, folder, actor="serve (first start)") if has_files else ImportReport()
    try:
        with reg.write() as conn:
            conn.execute(S.meta.insert().values(key=key, value=json.dumps(rep.to_dict())))
            if has_files:
                append_audit(conn, "import-folder", "serve (first start)", folder=str(folder), **rep.to_dict())
    except sa.exc.IntegrityError:
        return None                               # another process did it at the same time
    return rep


__all__ = ["ImportReport", "auto_import", "export_folder", "import_folder"]
