"""Calibrations on disk: one JSON file per calibration, cached in memory.

Files are the calibration files of :meth:`eyetohand.Calibration.save`
(``<id>.json`` in the data folder), written atomically, so the folder can be
copied, backed up or read by ``eyetohand map`` directly.  A file is parsed
(:meth:`Calibration.from_dict`, which validates it) the first time it is
asked for and then kept in memory.  Every read checks the file's stamp
(one ``stat``: modification time, size, inode): a file deleted from the
folder is no longer served (404), and a file replaced or edited there is
read and validated again.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
import secrets
import threading
from pathlib import Path
from typing import Any

from ..calibration import Calibration
from ..errors import CalibrationFileError
from ..io import atomic_write_text

#: a calibration id (matched whole: ``fullmatch``, so no trailing newline slips through as ``$`` would let it)
ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


class UnknownCalibration(KeyError):
    """No calibration with this id (the service answers 404)."""

    def __init__(self, cid: str):
        super().__init__(cid)
        self.cid = cid

    def __str__(self) -> str:
        return f"no calibration with id {self.cid!r}"


def default_data_dir() -> Path:
    """``<user data folder>/eyetohand/calibrations`` (platformdirs)."""
    import platformdirs
    return Path(platformdirs.user_data_dir("eyetohand")) / "calibrations"


class CalibrationStore:
    """Thread-safe store of calibrations in ``folder``.

    Parameters
    ----------
    folder : str or Path
        Created when missing.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._cal: dict[str, Calibration] = {}
        self._json: dict[str, str] = {}
        self._summary: dict[str, tuple[float, dict[str, Any]]] = {}
        self._stamp: dict[str, tuple[int, int, int]] = {}
        self._files: dict[str, str] = {}        # id -> file name, for the stat on the map path (no pathlib)

    def path(self, cid: str) -> Path:
        if not ID_RE.fullmatch(cid):
            raise UnknownCalibration(cid)
        return self.folder / f"{cid}.json"

    def new_id(self) -> str:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        while True:
            cid = f"{stamp}-{secrets.token_hex(3)}"
            if not self.path(cid).exists():
                return cid

    # ----------------------------------------------------------------- write
    def add(self, cal: Calibration) -> str:
        """Save ``cal`` under a new id and return the id."""
        text = cal.to_json()
        with self._lock:
            cid = self.new_id()
            atomic_write_text(self.path(cid), text)
            self._cal[cid] = cal
            self._json[cid] = text
            self._stamp[cid] = self._stat(cid)
        return cid

    def delete(self, cid: str) -> None:
        p = self.path(cid)
        with self._lock:
            try:
                p.unlink()
            except FileNotFoundError:
                raise UnknownCalibration(cid) from None
            self._forget(cid)

    def _forget(self, cid: str) -> None:
        self._cal.pop(cid, None)
        self._json.pop(cid, None)
        self._summary.pop(cid, None)
        self._stamp.pop(cid, None)
        self._files.pop(cid, None)

    def _stat(self, cid: str) -> tuple[int, int, int]:
        """The file's stamp; UnknownCalibration when it is gone."""
        name = self._files.get(cid) or str(self.path(cid))
        try:
            st = os.stat(name)
        except (FileNotFoundError, NotADirectoryError):
            with self._lock:
                self._forget(cid)
            raise UnknownCalibration(cid) from None
        self._files[cid] = name
        return st.st_mtime_ns, st.st_size, st.st_ino

    def _current(self, cid: str) -> bool:
        """The cached entry of ``cid`` still describes its file (else it is dropped)."""
        stamp = self._stat(cid)
        if self._stamp.get(cid) == stamp:
            return True
        with self._lock:
            self._cal.pop(cid, None)
            self._json.pop(cid, None)
        return False

    def cached(self, cid: str) -> bool:
        """``cid`` is in memory (a read may still find its file changed)."""
        return cid in self._cal

    # ----------------------------------------------------------------- read
    def get(self, cid: str) -> Calibration:
        """The calibration ``cid`` (parsed and validated once, then cached)."""
        cal = self._cal.get(cid)
        if cal is not None and self._current(cid):
            return cal
        text = self.text(cid)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationFileError(f"{cid}.json: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        cal = Calibration.from_dict(data, source=f"{cid}.json")
        with self._lock:
            self._cal[cid] = cal
        return cal

    def text(self, cid: str) -> str:
        """The calibration file of ``cid``, as stored."""
        text = self._json.get(cid)
        if text is not None and self._current(cid):
            return text
        stamp = self._stat(cid)
        try:
            text = self.path(cid).read_text(encoding="utf-8")
        except (FileNotFoundError, IsADirectoryError):
            raise UnknownCalibration(cid) from None
        with self._lock:
            self._cal.pop(cid, None)
            self._json[cid] = text
            self._stamp[cid] = stamp
        return text

    def list(self) -> list[dict[str, Any]]:
        """One summary per stored file (id, created, model, optimizer, units,
        n, rms, max), newest first.  Files that cannot be read are listed with
        an ``error``."""
        out = []
        for p in self.folder.glob("*.json"):
            cid = p.stem
            if not ID_RE.fullmatch(cid):
                continue
            try:
                mtime = p.stat().st_mtime
            except FileNotFoundError:
                continue
            hit = self._summary.get(cid)
            if hit is None or hit[0] != mtime:
                hit = (mtime, self._summarise(cid, p))
                self._summary[cid] = hit
            out.append(hit[1])
        out.sort(key=lambda s: (s.get("created") or "", s["id"]), reverse=True)
        return out

    def _summarise(self, cid: str, p: Path) -> dict[str, Any]:
        try:
            data = json.loads(self._json.get(cid) or p.read_text(encoding="utf-8"))
            m = data.get("metrics", {})
            return {"id": cid, "created": data.get("created"), "model": data["model"]["kind"],
                    "optimizer": data.get("optimizer", {}).get("name"), "units": data.get("units"),
                    "n": m.get("n"), "rms": m.get("rms"), "max": m.get("max")}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            return {"id": cid, "created": None, "model": None, "optimizer": None, "units": None,
                    "n": None, "rms": None, "max": None, "error": f"cannot read {p.name}: {exc}"}

    def __len__(self) -> int:
        return sum(1 for p in self.folder.glob("*.json") if ID_RE.fullmatch(p.stem))


__all__ = ["CalibrationStore", "UnknownCalibration", "default_data_dir"]
