"""The registry's cache in the process: parsed calibrations by id, active ids by cell.

A calibration is immutable once written, so its parsed :class:`~eyetohand.Calibration` (and its
file's text) is kept by id; whether it still exists (another process may delete it) and which
calibration a cell has active are trusted for ``ttl`` seconds, then read again.  Reads take no
lock (a dict read is atomic); writes hold one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from ..calibration.record import Calibration


@dataclass
class Entry:
    """A calibration's cached text, and its parsed form once asked for; ``checked`` is when its
    existence was last confirmed (``time.monotonic``)."""

    cal: Calibration | None
    text: str | None
    checked: float


class Cache:
    """Calibrations by id and active ids by cell name, each trusted for ``ttl`` seconds."""

    def __init__(self, ttl: float):
        self.ttl = float(ttl)
        self._lock = threading.RLock()
        self._entries: dict[str, Entry] = {}
        self._active: dict[str, tuple[str | None, float]] = {}

    # ----------------------------------------------------------------- calibrations
    def entry(self, cid: str) -> Entry | None:
        """The entry of ``cid``, fresh or not (None: not cached)."""
        return self._entries.get(cid)

    def is_fresh(self, e: Entry) -> bool:
        return time.monotonic() - e.checked < self.ttl

    def parsed(self, cid: str) -> bool:
        """``cid`` is parsed in memory and fresh."""
        e = self._entries.get(cid)
        return e is not None and e.cal is not None and self.is_fresh(e)

    def confirmed(self, e: Entry) -> None:
        """``e``'s calibration was found to exist just now."""
        e.checked = time.monotonic()

    def put(self, cid: str, cal: Calibration | None, text: str) -> None:
        with self._lock:
            self._entries[cid] = Entry(cal, text, time.monotonic())

    def drop(self, cid: str) -> None:
        with self._lock:
            self._entries.pop(cid, None)

    # ----------------------------------------------------------------- active ids
    def active(self, cell: str) -> tuple[bool, str | None]:
        """``(True, id)`` when the active id of ``cell`` (None: it has none) is cached and fresh,
        else ``(False, None)``."""
        hit = self._active.get(cell)
        if hit is not None and time.monotonic() - hit[1] < self.ttl:
            return True, hit[0]
        return False, None

    def set_active(self, cell: str, cid: str | None) -> None:
        with self._lock:
            self._active[cell] = (cid, time.monotonic())

    def drop_active(self, cell: str) -> None:
        with self._lock:
            self._active.pop(cell, None)


__all__ = ["Cache", "Entry"]
