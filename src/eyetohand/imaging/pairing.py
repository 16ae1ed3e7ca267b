"""From images of the target to point pairs: detect, then pair with the robot log.

The paper's procedure (section V): the robot moves the target to ``n``
positions at one height and rotation, and the camera takes one image at each.
The robot log names the image taken at each position::

    image,x,y,z
    pos_01.png,412.5,-87.25,167.4166
    ...

and :func:`pairs_from_detections` joins it with the detections written by
``eyetohand detect`` (columns ``image,u,v,radius,status``) **by image file
name** (folders are ignored, so ``shots/pos_01.png`` and ``pos_01.png`` are
the same image).  The rules, chosen so that no pixel is ever paired with
another image's robot position:

* an image whose detection status is not ``ok`` (no target, cut by the
  border, ...) is left out and reported with its status;
* a robot row whose image has no detection row, and a detected image that
  the robot log does not list, are left out and reported;
* the same image name twice in either file is an error (which row would be
  right is unknowable), as is a malformed row (named by file and line);
* a robot-log name without an extension matches a detection of the same
  name with any image extension, if exactly one matches;
* no pairs left at all is an error.

Pair ids are the image names.
"""

from __future__ import annotations

import stat as _stat
import csv
import io
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Iterable, Sequence

import cv2
import numpy as np

from .detect import IMAGE_EXTENSIONS, OK, UNREADABLE, Detection, detect_file, draw_detection, image_size, read_image
from ..core.errors import InputError
from ..core.io import atomic_write_bytes, atomic_write_text, file_kind
from ..data.pairs import PointPairs, parse_number, pairs_from_arrays, read_table

DETECTION_COLUMNS = ("image", "u", "v", "radius", "status")


@dataclass
class PairingReport:
    """What :func:`pairs_from_detections` used and what it left out, and why.

    Attributes
    ----------
    used : list of str
        Image names that became pairs, in robot-log order.
    skipped : list of (str, str)
        ``(image name, reason)`` of every image or robot row left out.
    """

    used: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"{len(self.used)} image pairs used, {len(self.skipped)} left out"]
        out += [f"  left out {name}: {why}" for name, why in self.skipped]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"used": list(self.used), "skipped": [{"image": n, "reason": r} for n, r in self.skipped]}


def image_key(name: str) -> str:
    """The file name of ``name`` without folders (``/`` or ``\\`` separated)."""
    return PurePosixPath(name.strip().replace("\\", "/")).name


# --------------------------------------------------------------------------- images

def list_images(paths: Iterable[str | Path]) -> list[Path]:
    """Image files named by ``paths``: files as given, folders expanded to their
    images (by extension, :data:`~eyetohand.imaging.detect.IMAGE_EXTENSIONS`), sorted by name.

    Raises
    ------
    InputError
        A path that does not exist, or a folder with no images.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        try:
            mode = p.stat().st_mode
        except (FileNotFoundError, NotADirectoryError):
            raise InputError(f"{p}: no such file or folder") from None
        if not (_stat.S_ISDIR(mode) or _stat.S_ISREG(mode)):
            raise InputError(f"{p}: is {file_kind(mode)}, not an image file or a folder of them")
        if p.is_dir():
            found = sorted((q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_EXTENSIONS),
                           key=lambda q: q.name)
            if not found:
                raise InputError(f"{p}: the folder holds no images ({', '.join(IMAGE_EXTENSIONS)})")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not out:
        raise InputError("no images given")
    return out


def detect_images(paths: Sequence[Path], progress: bool = False,
                  **options: Any) -> list[tuple[Path, Detection]]:
    """:func:`~eyetohand.imaging.detect.detect_file` on every path, with a progress bar on a
    terminal (tqdm on stderr) when ``progress`` and there are several images."""
    items: Iterable[Path] = paths
    bar = None
    if progress and len(paths) > 1 and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(paths, desc="detect", unit="image", file=sys.stderr, leave=False)
        items = bar
    try:
        return [(p, detect_file(p, **options)) for p in items]
    finally:
        if bar is not None:
            bar.close()


def detections_csv(results: Sequence[tuple[Path | str, Detection]]) -> str:
    """The detections file: ``image,u,v,radius,status`` (u, v, radius empty unless ok)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DETECTION_COLUMNS)
    for path, d in results:
        if d.ok:
            w.writerow([str(path), f"{d.u:.4f}", f"{d.v:.4f}", f"{d.radius:.3f}", d.status])
        else:
            w.writerow([str(path), "", "", "", d.status])
    return buf.getvalue()


def write_detections(path: str | Path, results: Sequence[tuple[Path | str, Detection]]) -> None:
    """Write :func:`detections_csv` atomically."""
    atomic_write_text(path, detections_csv(results))


def check_overlay_folder(folder: str | Path, images: Sequence[str | Path]) -> None:
    """InputError when an overlay :func:`write_overlays` may write into ``folder`` is one of
    ``images`` (``detect imgs/ --overlay imgs/`` replaced every image with its overlay)."""
    folder = Path(folder)
    stems: dict[str, int] = {}
    for p in images:
        stems[Path(p).stem] = stems.get(Path(p).stem, 0) + 1
    for p in images:
        stem = Path(p).stem
        for k in range(1, stems[stem] + 1):
            target = folder / (f"{stem}.png" if k == 1 else f"{stem}-{k}.png")
            try:
                same = target.exists() and os.path.samefile(target, p)
            except OSError:
                same = False
            if same:
                raise InputError(f"{target}: the overlay would replace the input image {p}; choose another "
                                 "--overlay folder")


def write_overlays(folder: str | Path, results: Sequence[tuple[Path, Detection]]) -> list[Path]:
    """A PNG per image in ``folder`` with its detection drawn (``<stem>.png``;
    ``<stem>-2.png``... when two images share a stem).  Unreadable images get none; an overlay
    that would replace one of the images is an InputError before anything is written
    (:func:`check_overlay_folder`)."""
    check_overlay_folder(folder, [p for p, _ in results])
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    used: dict[str, int] = {}
    for path, det in results:
        if det.status == UNREADABLE:
            continue
        try:
            img = read_image(path, max_pixels=2 ** 62)     # detection already read it within its limit
        except InputError:
            continue
        if img is None:
            continue
        stem = Path(path).stem
        used[stem] = used.get(stem, 0) + 1
        name = f"{stem}.png" if used[stem] == 1 else f"{stem}-{used[stem]}.png"
        try:
            drawn = draw_detection(img, det, label=Path(path).name)
        except InputError:
            continue
        ok, buf = cv2.imencode(".png", drawn)
        if ok:
            atomic_write_bytes(folder / name, buf.tobytes())
            written.append(folder / name)
    return written


# --------------------------------------------------------------------------- pairing

@dataclass
class _Row:
    name: str           # image key
    line: int
    det: Detection | None = None
    xyz: np.ndarray | None = None


def read_detections(path: str | Path) -> list[_Row]:
    """Rows of a detections CSV (``image,u,v,radius,status``), validated."""
    cols, lines, _ = read_table(path, ("image", "status"), ("u", "v", "radius"))
    name = Path(path).name
    rows: list[_Row] = []
    for i, line in enumerate(lines):
        where = f"{name} line {line}"
        image = _image(cols, i, where)
        status = cols["status"][i].strip()
        if not status:
            raise InputError(f"{where}: column 'status' is empty (expected 'ok' or the reason there is no target)")
        if status == OK:
            for c in ("u", "v"):
                if c not in cols:
                    raise InputError(f"{name}: missing column {c!r}; a row with status 'ok' needs u and v")
            u = parse_number(cols["u"][i], where, "u")
            v = parse_number(cols["v"][i], where, "v")
            r = cols.get("radius", [""] * len(lines))[i].strip()
            radius = parse_number(r, where, "radius") if r else math.nan
            det = Detection(u=u, v=v, radius=radius, status=OK)
        else:
            det = Detection(status=status)
        rows.append(_Row(image_key(image), line, det=det))
    _no_duplicates(rows, name, "detection")
    return rows


def read_robot_log(path: str | Path) -> list[_Row]:
    """Rows of a robot log CSV (``image,x,y,z``), validated."""
    cols, lines, _ = read_table(path, ("image", "x", "y", "z"))
    name = Path(path).name
    rows: list[_Row] = []
    for i, line in enumerate(lines):
        where = f"{name} line {line}"
        image = _image(cols, i, where)
        xyz = np.array([parse_number(cols[c][i], where, c) for c in ("x", "y", "z")])
        rows.append(_Row(image_key(image), line, xyz=xyz))
    _no_duplicates(rows, name, "robot position")
    return rows


def _image(cols: dict[str, list[str]], i: int, where: str) -> str:
    """Row ``i``'s image name (the column both files share), refused when empty."""
    image = cols["image"][i].strip()
    if not image:
        raise InputError(f"{where}: column 'image' is empty")
    return image


def _no_duplicates(rows: list[_Row], name: str, what: str) -> None:
    seen: dict[str, int] = {}
    for r in rows:
        if r.name in seen:
            raise InputError(f"{name} line {r.line}: image {r.name!r} is also on line {seen[r.name]}; "
                             f"one image can have only one {what}")
        seen[r.name] = r.line


def pair_rows(detections: list[_Row], robot: list[_Row], units: str = "mm",
              source: str = "<images>") -> tuple[PointPairs, PairingReport]:
    """Join detection rows and robot rows by image name (the rules in the module docstring)."""
    by_name = {d.name: d for d in detections}
    by_stem: dict[str, list[_Row]] = {}
    for d in detections:
        by_stem.setdefault(PurePosixPath(d.name).stem, []).append(d)
    report = PairingReport()
    uv, xyz, ids = [], [], []
    matched: set[str] = set()
    for r in robot:
        d = by_name.get(r.name)
        if d is None and not PurePosixPath(r.name).suffix:
            cands = [c for c in by_stem.get(r.name, []) if PurePosixPath(c.name).suffix.lower() in IMAGE_EXTENSIONS]
            if len(cands) == 1:
                d = cands[0]
            elif len(cands) > 1:
                raise InputError(f"robot log line {r.line}: image {r.name!r} matches several detections "
                                 f"({', '.join(c.name for c in cands)}); give the extension")
        if d is None:
            report.skipped.append((r.name, f"no detection row (robot log line {r.line})"))
            continue
        matched.add(d.name)
        assert d.det is not None and r.xyz is not None
        if not d.det.ok:
            report.skipped.append((d.name, d.det.status))
            continue
        uv.append((d.det.u, d.det.v))
        xyz.append(r.xyz)
        ids.append(d.name)
        report.used.append(d.name)
    for d in detections:
        if d.name not in matched:
            report.skipped.append((d.name, "not in the robot log"))
    if not ids:
        why = "; ".join(f"{n}: {w}" for n, w in report.skipped[:5])
        raise InputError(f"no image could be paired with a robot position ({why})")
    pairs = pairs_from_arrays(np.array(uv), np.array(xyz), ids=ids, units=units, source=source)
    return pairs, report


def pairs_from_detections(detections_csv: str | Path, robot_csv: str | Path,
                          units: str = "mm") -> tuple[PointPairs, PairingReport]:
    """Point pairs from a detections CSV and a robot log CSV, joined by image name.

    Parameters
    ----------
    detections_csv : str or Path
        From ``eyetohand detect`` (columns ``image,u,v,radius,status``).
    robot_csv : str or Path
        Robot log, columns ``image,x,y,z`` (robot position when each image was taken).
    units : str
        Robot unit of the log.

    Returns
    -------
    pairs : PointPairs
        One pair per image with a target and a robot position; ids are image names.
    report : PairingReport
        Images left out and why.
    """
    det = read_detections(detections_csv)
    rob = read_robot_log(robot_csv)
    return pair_rows(det, rob, units=units, source=Path(detections_csv).name)


def pairs_from_images(paths: Sequence[str | Path], robot_csv: str | Path, units: str = "mm",
                      progress: bool = False, **options: Any) -> tuple[PointPairs, PairingReport,
                                                                       list[tuple[Path, Detection]]]:
    """Detect the target in every image (folders expanded), then pair with the robot log.

    Returns the pairs, the report and the detections.
    """
    images = list_images(paths)
    seen: dict[str, Path] = {}
    for p in images:
        if p.name in seen:
            raise InputError(f"{p} and {seen[p.name]} have the same file name; the robot log could not tell them apart")
        seen[p.name] = p
    results = detect_images(images, progress=progress, **options)
    rows = [_Row(image_key(p.name), i + 1, det=d) for i, (p, d) in enumerate(results)]
    rob = read_robot_log(robot_csv)
    pairs, report = pair_rows(rows, rob, units=units, source="images")
    # the camera's image size, from the headers of the images paired (one size: one camera)
    used = {image_key(p.name) for p, d in results if d.ok}
    sizes = {image_size(p.read_bytes()) for p in images if image_key(p.name) in used}
    sizes.discard(None)
    if len(sizes) == 1:
        pairs = pairs.with_image_size(sizes.pop())
    return pairs, report, results
