"""Point pairs: pixels ``(u, v)`` with the robot positions ``(x, y, z)`` seen there.

This module is the edge where user files and arrays are validated.  Every
problem gets an :class:`~eyetohand.core.errors.InputError` whose message names the
file, the line (as a spreadsheet counts rows: the header is line 1) and the
column.  Geometry checks that depend on the model (too few pairs, all on one
line) live in :func:`check_geometry`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..core.errors import DegenerateError, InputError
from ..core.units import check_units
from ..core.io import atomic_write_text, read_input_text

REQUIRED = ("u", "v", "x", "y", "z")
POINT_COLUMNS = ("u", "v")
#: most rows (CSV lines after the header, or JSON records) a pair file, point list, detections
#: file or robot log may hold; a longer file is refused before it is parsed (``calibrate``
#: itself takes at most :data:`eyetohand.calibration.MAX_PAIRS` pairs)
MAX_ROWS = 100_000
#: largest coordinate magnitude a pair may hold, pixels or robot units: no camera has a
#: billion pixels across and 1e9 um is a kilometre; beyond it the fits' sums of squares
#: overflow (1e200 squared is not a float) and every number they give is inf or NaN
MAX_COORDINATE = 1e9
#: lines of a table besides its header and rows (comments, blank lines) read before it is refused
MAX_OTHER_LINES = 1000
#: longest CSV field, characters (the csv module's default limit, which the reader keeps)
MAX_FIELD = 131_072
#: a number as written in a file: ASCII digits, '.', an exponent; no '_' (which Python's float()
#: would accept: '1_92.03' is 192.03), no other digits, no spaces inside
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def check_image_size(size: Any) -> tuple[int, int]:
    """``(W, H)`` as two whole numbers of pixels, each at least 2 (InputError naming the value otherwise)."""
    try:
        w, h = (int(v) for v in size)
        ok = len(size) == 2 and w == float(size[0]) and h == float(size[1]) and w >= 2 and h >= 2
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"the image size must be two whole numbers of pixels W H, each at least 2; got {size!r}")
    return w, h


def image_norm(size: Any) -> list[float]:
    """``[s, cu, cv]`` of a W x H image: its half diagonal and its centre in the pixel-centre
    convention, ``((W - 1) / 2, (H - 1) / 2)`` (the camera models' start of the principal point and
    their pixel normalisation when the image size is known)."""
    w, h = check_image_size(size)
    return [float(np.hypot(w, h) / 2), (w - 1) / 2.0, (h - 1) / 2.0]


@dataclass(frozen=True, eq=False)
class PointPairs:
    """Validated calibration pairs.

    Attributes
    ----------
    uv : (N, 2) ndarray of float64
        Pixel coordinates, convention of ``docs/conventions.md``.
    xyz : (N, 3) ndarray of float64
        Robot coordinates in the robot base frame, in ``units``.
    ids : tuple of str, length N
        A name for every pair (the ``id`` column, or ``"0"``, ``"1"``, ...).
    units : str
        Robot length unit (``"mm"`` by default).
    source : str
        Where the pairs came from, for messages.
    rz : (N,) ndarray of float64 or None
        The robot's tool angle at each pair, degrees about the robot's +z axis (the optional
        column ``rz``); None when the file has none.
    image_size : (W, H) tuple of int or None
        Size of the camera image the pixels come from, when known (``--image-size``, or the
        images of ``calibrate --images``): the camera models start their principal point at its
        centre.
    """

    uv: np.ndarray
    xyz: np.ndarray
    ids: tuple[str, ...]
    units: str = "mm"
    source: str = "<array>"
    _lines: tuple[int, ...] | None = field(default=None, repr=False)
    rz: np.ndarray | None = None
    image_size: tuple[int, int] | None = None

    def __len__(self) -> int:
        return self.uv.shape[0]

    @property
    def z(self) -> np.ndarray:
        return self.xyz[:, 2]

    def where(self, i: int) -> str:
        """Human-readable location of pair ``i`` (file line, or index and id)."""
        if self._lines is not None:
            return f"{self.source} line {self._lines[i]}"
        return f"pair {i} (id {self.ids[i]!r})"

    def subset(self, index: Sequence[int] | np.ndarray) -> "PointPairs":
        """Pairs ``index`` (integer indices or boolean mask), in that order."""
        idx = np.arange(len(self))[np.asarray(index)]
        lines = None if self._lines is None else tuple(self._lines[i] for i in idx)
        return PointPairs(
            self.uv[idx].copy(), self.xyz[idx].copy(),
            tuple(self.ids[i] for i in idx), self.units, self.source, lines,
            None if self.rz is None else self.rz[idx].copy(), self.image_size,
        )

    def with_xyz(self, xyz: np.ndarray) -> "PointPairs":
        """The same pairs (ids, pixels, angles) with other robot points ``xyz`` (N, 3)."""
        return PointPairs(self.uv, np.asarray(xyz, dtype=float), self.ids, self.units, self.source,
                          self._lines, self.rz, self.image_size)

    def with_image_size(self, size: Any) -> "PointPairs":
        """The same pairs with the camera image size ``(W, H)`` known (None: unknown); every pixel
        must lie inside the image (InputError naming the first one outside)."""
        if size is None:
            return replace(self, image_size=None)
        w, h = check_image_size(size)
        out = (self.uv[:, 0] < -0.5) | (self.uv[:, 0] > w - 0.5) | (self.uv[:, 1] < -0.5) | (self.uv[:, 1] > h - 0.5)
        if out.any():
            i = int(np.argmax(out))
            raise InputError(f"{self.where(i)}: pixel ({self.uv[i, 0]:g}, {self.uv[i, 1]:g}) lies outside "
                             f"the {w} x {h} image")
        return replace(self, image_size=(w, h))

    def to_records(self) -> list[dict[str, Any]]:
        out = [
            {"id": i, "u": float(a), "v": float(b), "x": float(c), "y": float(d), "z": float(e)}
            for i, (a, b), (c, d, e) in zip(self.ids, self.uv, self.xyz)
        ]
        if self.rz is not None:
            for rec, r in zip(out, self.rz):
                rec["rz"] = float(r)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"units": self.units, "pairs": self.to_records()}

    @classmethod
    def from_dict(cls, data: Any, source: str = "<json>") -> "PointPairs":
        """Pairs from ``{"units": ..., "pairs": [...]}`` or a bare list of records."""
        return pairs_from_records(data, source=source)

    def is_coplanar(self, tol: float | None = None) -> bool:
        """True when every robot z is the same (within ``tol``; default 1e-3 of the x-y span)."""
        return len(self.heights(tol)) == 1

    def height_tolerance(self) -> float:
        """z values closer than this are one working height (1e-3 of the robot x-y span: a robot
        that reports its z with repeatability noise has not moved to another height)."""
        return _plane_tol(self.xyz, None)

    def heights(self, tol: float | None = None) -> np.ndarray:
        """Distinct working heights, sorted (z values closer than ``tol``, default
        :meth:`height_tolerance`, merged)."""
        zs = np.sort(self.z)
        t = _plane_tol(self.xyz, tol)
        groups = np.split(zs, np.nonzero(np.diff(zs) > t)[0] + 1)
        return np.array([g.mean() for g in groups])

    def to_csv(self, path: str | Path) -> None:
        write_pairs_csv(path, self)


def _plane_tol(xyz: np.ndarray, tol: float | None) -> float:
    # z values closer than 1e-3 of the robot's x-y span are one working height: a robot that
    # reports its z with repeatability noise has not moved to another height
    if tol is not None:
        return tol
    span = float(np.ptp(xyz[:, :2], axis=0).max()) if len(xyz) else 0.0
    return max(1e-3 * span, 1e-6 * max(span, 1.0))


# --------------------------------------------------------------------------- parsing

def parse_number(text: str, where: str, col: str) -> float:
    s = text.strip()
    if s == "":
        raise InputError(f"{where}: column {col!r} is empty")
    if _NUMBER.fullmatch(s) is None:
        try:
            val = float(s)
        except ValueError:
            val = None
        if val is not None and not math.isfinite(val):
            raise InputError(f"{where}: column {col!r} is {s!r}; every value must be finite")
        hint = (" (use '.' as the decimal mark)" if "," in s else
                " (digits, '.' and an exponent only; no '_')" if "_" in s else "")
        raise InputError(f"{where}: column {col!r} is not a number ({s[:40]!r}){hint}") from None
    val = float(s)
    if not math.isfinite(val):
        raise InputError(f"{where}: column {col!r} is {s[:40]!r}; every value must be finite")
    return val


def _sniff_delimiter(header: str) -> str:
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] > 0 else ","


#: the comment line before a CSV's header that names its robot unit: ``# units: m``
UNITS_COMMENT = re.compile(r"#\s*units\s*[:=]\s*(\S*)\s*$", re.I)


def read_table(path: str | Path, required: Iterable[str], optional: Iterable[str] = (),
               meta: dict[str, Any] | None = None) -> tuple[dict[str, list[str]], list[int], list[str]]:
    """Read a CSV with a header into columns of strings.

    Returns ``(columns, lines, header)`` where ``columns`` maps each required
    and present optional column (lower-cased) to its cells and ``lines`` the
    file line of each row.  Blank lines are skipped; other columns ignored.
    Lines before the header that start with ``#`` are comments; a ``# units: m``
    among them puts ``units`` (as written) and ``units_line`` into ``meta``.
    """
    path = Path(path)
    name = path.name
    text = read_input_text(path, what="file")
    # before any parsing, a bounded amount of work; the header, comments ('# units: m', which
    # PointPairs.to_csv writes) and blank lines are allowed for, so that a file of MAX_ROWS rows
    # written here reads back; the rows themselves are counted once parsed, below
    if text.count("\n") > MAX_ROWS + 1 + MAX_OTHER_LINES:
        raise InputError(f"{name}: has more than {MAX_ROWS} rows; a table may hold at most {MAX_ROWS} "
                         "(split it, or use a subset)")
    lines_txt = text.splitlines()
    first = next((i for i, l in enumerate(lines_txt) if l.strip() and not l.lstrip().startswith("#")), None)
    if first is None:
        raise InputError(f"{name}: the file is empty; expected a header line and one row per pair")
    reader = csv.reader(io.StringIO(text), delimiter=_sniff_delimiter(lines_txt[first]))
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    try:                                       # the csv module refuses fields over MAX_FIELD
        for row in reader:
            lineno = reader.line_num
            if not any(c.strip() for c in row):
                continue
            if header is None:
                text_line = lines_txt[lineno - 1] if lineno <= len(lines_txt) else ""
                if text_line.lstrip().startswith("#"):          # a comment before the header
                    m = UNITS_COMMENT.match(text_line.strip())
                    if m and meta is not None:
                        meta["units"], meta["units_line"] = m.group(1), lineno
                    continue
                header = [c.strip().lower() for c in row]
                continue
            rows.append((lineno, row))
    except csv.Error as exc:
        where = reader.line_num or 1              # the line being read when the error came
        msg = (f"a field is longer than {MAX_FIELD} characters" if "field larger" in str(exc)
               else f"not a readable CSV ({exc})")
        raise InputError(f"{name} line {where}: {msg}") from None
    if len(rows) > MAX_ROWS:
        raise InputError(f"{name}: has {len(rows)} rows; a table may hold at most {MAX_ROWS} "
                         "(split it, or use a subset)")
    assert header is not None
    required = list(required)
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(
            f"{name}: missing column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(repr(c) for c in missing)} in the header line "
            f"(found {', '.join(repr(c) for c in header)}; needed {', '.join(required)})"
        )
    dup = sorted({c for c in header if header.count(c) > 1 and c in set(required) | set(optional)})
    if dup:
        raise InputError(f"{name}: column {dup[0]!r} appears more than once in the header line")
    if not rows:
        raise InputError(f"{name}: the file has a header but no rows")
    wanted = required + [c for c in optional if c in header]
    idx = {c: header.index(c) for c in wanted}
    cols: dict[str, list[str]] = {c: [] for c in wanted}
    lines: list[int] = []
    for lineno, row in rows:
        for c in wanted:
            j = idx[c]
            cols[c].append(row[j] if j < len(row) else "")
        lines.append(lineno)
    return cols, lines, header


def csv_stated_units(path: str | Path) -> str | None:
    """The unit a CSV states in a ``# units: ...`` comment before its header, or None."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            t = line.strip()
            if not t:
                continue
            if not t.startswith("#"):
                return None
            m = UNITS_COMMENT.match(t)
            if m:
                return m.group(1)
    return None


def load_pairs(path: str | Path, units: str | None = None) -> PointPairs:
    """Load point pairs from a CSV (columns ``u,v,x,y,z`` in any order, optional
    ``id``) or a JSON file (``{"units": "mm", "pairs": [{"u":..}, ...]}`` or a
    list of such records).

    Parameters
    ----------
    path : str or Path
    units : str, optional
        Robot unit; overrides a JSON file's ``units``.  A CSV names its unit in a
        comment line before the header, ``# units: m`` (what :meth:`PointPairs.to_csv`
        writes); ``units`` must then agree with it.  Default ``"mm"``.

    Raises
    ------
    InputError
        With the file, line and column of the first problem found.
    """
    path = Path(path)
    if path.suffix.lower() == ".json":
        data = load_json(read_input_text(path, what="pair file"), path.name, InputError)
        pairs = pairs_from_records(data, source=path.name, units=units)
        return pairs
    meta: dict[str, Any] = {}
    cols, lines, _ = read_table(path, REQUIRED, ("id", "rz"), meta=meta)
    name = path.name
    if "units" in meta:                 # the file says its unit: it must be known and agree with `units`
        where = f"{name} line {meta['units_line']}"
        try:
            check_units(meta["units"])
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        if units is not None and units != meta["units"]:
            raise InputError(f"{where}: the file's robot unit is {meta['units']} but {units} was asked for "
                             "(leave the unit out to use the file's, or correct the file)")
        units = meta["units"]
    n = len(lines)
    vals = np.empty((n, 5))
    for j, c in enumerate(REQUIRED):
        for i in range(n):
            vals[i, j] = parse_number(cols[c][i], f"{name} line {lines[i]}", c)
    rz = None
    if "rz" in cols:
        rz = np.array([parse_number(cols["rz"][i], f"{name} line {lines[i]}", "rz") for i in range(n)])
    ids = [s.strip() for s in cols["id"]] if "id" in cols else [str(i) for i in range(n)]
    for i, s in enumerate(ids):
        if s == "":
            raise InputError(f"{name} line {lines[i]}: column 'id' is empty")
    return _make(vals[:, :2], vals[:, 2:], ids, units or "mm", name, tuple(lines), rz)


#: deepest nesting of arrays and objects read from a JSON file (a calibration file needs 4)
MAX_JSON_DEPTH = 32


def load_json(text: str, name: str, error: type[Exception] = InputError) -> Any:
    """``json.loads(text)``, with ``error`` naming ``name`` when the text is not JSON or is
    nested deeper than :data:`MAX_JSON_DEPTH` (checked before parsing: Python's parser
    recurses once per level)."""
    depth = _json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise error(f"{name}: JSON nested {depth if depth < 10**6 else 'too'} levels deep; "
                    f"at most {MAX_JSON_DEPTH} are read")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{name}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise error(f"{name}: JSON nested too deeply") from None


def _json_depth(text: str) -> int:
    """Deepest nesting of '[' and '{' outside strings in ``text`` (a JSON document)."""
    # strings removed first (they may hold brackets), then the running depth of the brackets,
    # a megabyte at a time (memory stays small whatever the file's size)
    bare = re.sub(r'"[^"\\]*(?:\\.[^"\\]*)*"', '""', text).encode("utf-8", "surrogatepass")
    if bare.count(b"[") + bare.count(b"{") <= MAX_JSON_DEPTH:
        return bare.count(b"[") + bare.count(b"{")
    deepest, depth, chunk = 0, 0, 1 << 20
    for start in range(0, len(bare), chunk):
        ch = np.frombuffer(bare, dtype=np.uint8, count=min(chunk, len(bare) - start), offset=start)
        step = ((ch == 91) | (ch == 123)).astype(np.int32) - ((ch == 93) | (ch == 125)).astype(np.int32)
        run = np.cumsum(step, dtype=np.int64) + depth           # '[' '{' open, ']' '}' close
        if run.size:
            deepest = max(deepest, int(run.max()))
            depth = int(run[-1])
    return deepest


def pairs_from_records(data: Any, source: str = "<json>", units: str | None = None) -> PointPairs:
    """Pairs from JSON-like records; messages name ``pairs[i].field``."""
    file_units = None
    if isinstance(data, dict):
        if "pairs" not in data:
            raise InputError(f"{source}: expected an object with a 'pairs' list, or a list of pairs")
        file_units = data.get("units")
        data = data["pairs"]
    if not isinstance(data, list):
        raise InputError(f"{source}: 'pairs' must be a list of objects with u, v, x, y, z")
    if not data:
        raise InputError(f"{source}: 'pairs' is empty; expected one object per pair")
    if len(data) > MAX_ROWS:
        raise InputError(f"{source}: 'pairs' holds {len(data)} records; at most {MAX_ROWS} are read")
    n = len(data)
    vals = np.empty((n, 5))
    ids: list[str] = []
    with_rz = isinstance(data[0], dict) and "rz" in data[0]
    rz = np.empty(n) if with_rz else None
    for i, rec in enumerate(data):
        where = f"{source}: pairs[{i}]"
        if not isinstance(rec, dict):
            raise InputError(f"{where} must be an object with u, v, x, y, z; got {type(rec).__name__}")
        for j, c in enumerate(REQUIRED):
            if c not in rec:
                raise InputError(f"{where}: missing field {c!r}")
            v = rec[c]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"{where}.{c} is not a number ({_short_repr(v)})")
            if isinstance(v, int) and abs(v) > 1e300:
                raise InputError(f"{where}.{c} is too large a number")
            if not math.isfinite(v):
                raise InputError(f"{where}.{c} is {v}; every value must be finite")
            if abs(v) > MAX_COORDINATE:
                raise InputError(f"{where}.{c} is {float(v):g}; coordinates larger than {MAX_COORDINATE:g} "
                                 f"{'px' if j < 2 else 'robot units'} in magnitude are not read")
            vals[i, j] = float(v)
        if ("rz" in rec) != with_rz:
            raise InputError(f"{where}: give the tool angle 'rz' for every pair or for none "
                             f"(pairs[0] {'has' if with_rz else 'has no'} 'rz')")
        if with_rz:
            v = rec["rz"]
            if (isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, int) and abs(v) > 1e300)
                    or not math.isfinite(v)):
                raise InputError(f"{where}.rz is not a finite number ({_short_repr(v)})")
            rz[i] = float(v)
        rid = rec.get("id", i)
        if isinstance(rid, (dict, list)):
            raise InputError(f"{where}.id must be a string or a number; got {type(rid).__name__}")
        ids.append(str(rid))
    try:
        return _make(vals[:, :2], vals[:, 2:], ids, units or file_units or "mm", source, None, rz)
    except InputError as exc:
        raise InputError(str(exc)) from None


def _short_repr(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def pairs_from_arrays(uv: Any, xyz: Any, ids: Sequence[Any] | None = None, units: str = "mm",
                      source: str = "<array>", rz: Any = None) -> PointPairs:
    """Validated pairs from ``uv`` (N, 2) and ``xyz`` (N, 3) (or (N, 2) with z = 0), and the
    tool angles ``rz`` (N,) in degrees when the robot reports them."""
    try:
        uv = np.asarray(uv, dtype=float)
        xyz = np.asarray(xyz, dtype=float)
    except (TypeError, ValueError):
        raise InputError("`uv` and `xyz` must be numeric arrays") from None
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"`uv` must have shape (N, 2); got {uv.shape}")
    if xyz.ndim == 2 and xyz.shape[1] == 2:
        xyz = np.column_stack([xyz, np.zeros(len(xyz))])
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"`xyz` must have shape (N, 3); got {xyz.shape}")
    if len(uv) != len(xyz):
        raise InputError(f"`uv` has {len(uv)} rows but `xyz` has {len(xyz)}")
    if len(uv) == 0:
        raise InputError("no pairs given")
    bad = ~np.isfinite(np.column_stack([uv, xyz]))
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise InputError(f"pair {i}: {REQUIRED[j]} is {np.column_stack([uv, xyz])[i, j]}; every value must be finite")
    ids = [str(i) for i in range(len(uv))] if ids is None else [str(s) for s in ids]
    if len(ids) != len(uv):
        raise InputError(f"`ids` has {len(ids)} entries for {len(uv)} pairs")
    if rz is not None:
        try:
            rz = np.asarray(rz, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InputError("`rz` must be numbers (degrees)") from None
        if rz.size != len(uv):
            raise InputError(f"`rz` has {rz.size} entries for {len(uv)} pairs")
        if not np.isfinite(rz).all():
            raise InputError(f"pair {int(np.argmax(~np.isfinite(rz)))}: rz is not finite")
        rz = rz.copy()
    return _make(uv.copy(), xyz.copy(), ids, units, source, None, rz)


def _make(uv: np.ndarray, xyz: np.ndarray, ids: list[str], units: str, source: str,
          lines: tuple[int, ...] | None, rz: np.ndarray | None = None) -> PointPairs:
    check_units(units)
    pairs = PointPairs(uv, xyz, tuple(ids), units, source, lines, rz)
    _check_magnitude(pairs)
    _check_duplicates(pairs)
    return pairs


def _check_magnitude(p: PointPairs) -> None:
    """InputError naming the first coordinate beyond :data:`MAX_COORDINATE` (row and column)."""
    big = np.abs(np.column_stack([p.uv, p.xyz])) > MAX_COORDINATE
    if big.any():
        i, j = (int(k) for k in np.argwhere(big)[0])
        unit = "px" if j < 2 else p.units
        val = float(np.column_stack([p.uv, p.xyz])[i, j])
        raise InputError(f"{p.where(i)}: column {REQUIRED[j]!r} is {val:g}; coordinates larger than "
                         f"{MAX_COORDINATE:g} {unit} in magnitude are not read")


def _check_duplicates(p: PointPairs) -> None:
    seen_id: dict[str, int] = {}
    for i, s in enumerate(p.ids):
        if s in seen_id:
            raise InputError(f"{p.where(i)}: id {s!r} is used twice (also at {_short(p, seen_id[s])})")
        seen_id[s] = i
    # exact duplicates of (u, v, z): the same pair twice, or one pixel claimed by two robot
    # positions at the same height (the same pixel at two heights is a ray, and legitimate)
    key = np.column_stack([p.uv, p.xyz[:, 2]] + ([] if p.rz is None else [p.rz]))
    order = np.lexsort(key.T[::-1])
    same = np.all(key[order[1:]] == key[order[:-1]], axis=1)
    if same.any():
        k = int(np.argmax(same))
        a, b = sorted((int(order[k]), int(order[k + 1])))
        if np.all(p.xyz[a] == p.xyz[b]):
            raise InputError(f"{p.where(b)}: duplicates the pair at {_short(p, a)}; remove one of them")
        raise InputError(
            f"{p.where(b)}: pixel ({p.uv[b, 0]:g}, {p.uv[b, 1]:g}) is also at {_short(p, a)} "
            f"with a different robot position at the same height; one pixel cannot see two positions at one height")


def _short(p: PointPairs, i: int) -> str:
    return f"line {p._lines[i]}" if p._lines is not None else f"pair {i}"


# --------------------------------------------------------------------------- geometry

def check_count(pairs: PointPairs, model: str, min_pairs: int, why: str | None = None) -> None:
    """DegenerateError when there are fewer than ``min_pairs`` pairs for ``model``, the message
    saying ``why`` it needs them when given."""
    n = len(pairs)
    if n < min_pairs:
        raise DegenerateError(f"model {model!r} needs at least {min_pairs} pairs"
                              + (f" ({why})" if why else "") + f"; got {n}")


def check_geometry(pairs: PointPairs, model: str, min_pairs: int, need_plane: bool = True,
                   why: str | None = None) -> None:
    """Raise :class:`DegenerateError` when ``pairs`` cannot determine ``model``.

    Checks the count (``min_pairs``; :func:`check_count`, with ``why``) and that the pixels and
    the robot points are not all on one line (``need_plane``), with messages that say what the
    model needs.
    """
    check_count(pairs, model, min_pairs, why)
    if need_plane:
        for name, pts, unit in (("pixels", pairs.uv, "px"), ("robot points", pairs.xyz[:, :2], pairs.units)):
            # a spread of 1e-9 of the coordinates' size (or of 1 px or unit) is no spread: subnormal
            # numbers (1e-320) pass the ratio below but underflow to 0 in every fit's normalisation
            span = float(np.ptp(pts, axis=0).max())
            if span <= 1e-9 * max(1.0, float(np.abs(pts).max())):
                raise DegenerateError(
                    f"model {model!r} needs pairs at different places; the {name} span only {span:.3g} {unit} "
                    "(they are all at one point)")
            ratio = collinearity(pts)
            if ratio < 1e-6:
                raise DegenerateError(
                    f"model {model!r} needs pairs that are not all on one line; the {name} "
                    f"are collinear (spread across the line {ratio:.1e} of the spread along it)")


def collinearity(pts: np.ndarray) -> float:
    """Ratio of the smallest to the largest singular value of centred ``pts``
    (0 for points on one line, 1 for an isotropic cloud)."""
    c = pts - pts.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def write_pairs_csv(path: str | Path, pairs: PointPairs) -> None:
    buf = io.StringIO()
    buf.write(f"# units: {pairs.units}\n")         # the unit travels with the file (load_pairs reads it)
    w = csv.writer(buf, lineterminator="\n")
    extra = ["rz"] if pairs.rz is not None else []
    w.writerow(["id", "u", "v", "x", "y", "z"] + extra)
    for rec in pairs.to_records():
        w.writerow([rec["id"]] + [repr(rec[c]) for c in REQUIRED + tuple(extra)])
    atomic_write_text(path, buf.getvalue())
