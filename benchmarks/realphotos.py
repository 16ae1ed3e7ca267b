"""Real photos of calibration targets: the detected points, committed, and how they were made.

The photos come from public repositories (``benchmarks/data/realphotos/README.md`` gives their
provenance and ``ATTRIBUTION.md`` their licences).  What the benchmark and the tests read is in
``benchmarks/data/realphotos/``:

* ``cameras.json``: one entry per camera (a camera at one zoom setting), with its target, the
  detector and its settings, and every photo (file name, SHA-256, image size, points found);
* ``<camera>/<photo>.csv``: the points detected in one photo, a pair file ``eyetohand`` reads
  (``u, v`` pixel, ``x, y, z`` plate mm on the plate's own frame, z = 0), the source file, its
  SHA-256 and the detector settings in comment lines before the header;
* ``<camera>/<photo>.jpg``: a few of the photos themselves, for the test that re-detects them.

The numbering of the points is the plate's: id ``r{row}c{col}`` at plate ``(col * pitch, row *
pitch)``.  OpenCV's detectors number a lattice from either end (a half turn apart); the extraction
turns each photo's numbering so that one physical corner is ``r0c0`` in every photo of a board,
decided by the board itself where it can tell (:data:`ORIENTATION`):

* ``codes``: the ECoCheck board's dot codes (the cells' contents matched against the board's
  first photo, under both numberings);
* ``colours``: a chessboard whose half turn swaps black and white cells: the first cell (between
  ``r0c0`` and ``r1c1``) is a black one;
* ``symmetric``: a target that looks the same after a half turn (a chessboard of odd x odd squares,
  a regular circle grid): no photo can tell the two numberings apart, and either is the plate; by
  convention row 0 then runs toward +u in the image.

Made once from a copy of the source folders (never read at run time)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks.realphotos SOURCE_DIR

where ``SOURCE_DIR`` holds ``boofcv/...`` and ``udacity/...`` as listed in :data:`CAMERAS`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DATA = Path(__file__).resolve().parent / "data" / "realphotos"

BOOFCV = {"repo": "github.com/lessthanoptimal/BoofCV-Data", "commit": "cc6d8adf795be2e0c6cc12b42b9ed0c92cab0fcf",
          "folder": "example/calibration"}
UDACITY = {"repo": "github.com/udacity/CarND-Advanced-Lane-Lines",
           "commit": "91b080357290da37f533e2d0832f601c3e770d51", "folder": "camera_cal"}

#: how the numbering of a board is made the same in every photo (see the module docstring)
ORIENTATION = ("codes", "colours", "symmetric")
#: a board's half turn is decided by its dot codes when the match of one numbering beats the
#: other's by this much (correlations in [-1, 1]; measured: at least 0.7 on the trinocular board),
#: and by its colours when the first and last cells' grey levels differ by this many levels
ORIENTATION_MARGIN = 0.3
COLOUR_MARGIN = 40.0
#: side of the square patch (px) each lattice cell is warped to for that match, and the border
#: (px) left out of it: blur carries the neighbouring cells' colour into the cell's edge, the same
#: under either numbering (with the border kept, the margin on the trinocular board fell to 0.2)
CELL_PATCH = 16
CELL_BORDER = 3


@dataclass(frozen=True)
class Camera:
    """One camera (at one zoom setting) and the target in its photos.

    ``cols`` x ``rows`` is the lattice the detector reports (inner corners of a chessboard,
    circles of a grid), ``cols`` along OpenCV's pattern width.  ``board`` names the physical
    board: cameras that photographed the same board share its numbering."""

    id: str
    title: str
    folder: str                       # below SOURCE_DIR
    source: dict[str, str]
    licence: str
    copyright: str
    kind: str                         # "chessboard" or "circles"
    cols: int
    rows: int
    pitch_mm: float
    pitch_note: str
    board: str
    orientation: str
    jpegs: tuple[str, ...]            # photos committed beside their CSV (for the detection test)
    published: dict[str, Any] | None = None   # the source's own calibration, if it gives one

    @property
    def detector(self) -> dict[str, Any]:
        """The detector call, as recorded in the files (OpenCV names)."""
        if self.kind == "chessboard":
            return {"function": "cv2.findChessboardCornersSB", "pattern_size": [self.cols, self.rows],
                    "flags": ["CALIB_CB_EXHAUSTIVE", "CALIB_CB_ACCURACY"], "image": "grayscale (cv2.IMREAD_GRAYSCALE)"}
        return {"function": "cv2.findCirclesGrid", "pattern_size": [self.cols, self.rows],
                "flags": ["CALIB_CB_SYMMETRIC_GRID", "CALIB_CB_CLUSTERING"],
                "blob_detector": "cv2.SimpleBlobDetector default parameters", "image": "grayscale (cv2.IMREAD_GRAYSCALE)"}


_SONY = "Sony Cyber-shot DSC-HX5V, 640 x 480"
_TRI = "one camera of a three-camera rig, Bern University of Applied Sciences, 1224 x 1024"
_ECO = ("ECoCheck board of 10 x 14 squares (a chessboard with dot codes in its white squares); "
        "13 x 9 inner corners")

CAMERAS: dict[str, Camera] = {c.id: c for c in [
    Camera("sony-chess", _SONY + ", chessboard photos", "boofcv/Sony_DSC-HX5V_Chess",
           dict(BOOFCV, folder=BOOFCV["folder"] + "/Sony_DSC-HX5V_Chess"), "CC BY 4.0", "(c) Peter Abeles",
           "chessboard", 4, 6, 30.0, "30 mm squares (info.txt)", "sony-chess", "symmetric", ("frame05.jpg",),
           # the source's intrinsic.yaml: BoofCV's calibration of these 13 photos, pinhole + k1, k2
           {"by": "BoofCV (intrinsic.yaml in the source folder)", "fx": 701.0116882676376, "fy": 698.6537946928421,
            "cx": 308.4551818095542, "cy": 246.84300560315452, "k1": -0.25559248570886445,
            "k2": 0.09997127476560613, "p1": 0.0, "p2": 0.0}),
    Camera("sony-circles", _SONY + ", circle-grid photos (another zoom setting)",
           "boofcv/Sony_DSC-HX5V_CircleRegular", dict(BOOFCV, folder=BOOFCV["folder"] + "/Sony_DSC-HX5V_CircleRegular"),
           "CC BY 4.0", "(c) Peter Abeles", "circles", 10, 8, 25.0,
           "regular grid of 8 x 10 circles of 15 mm diameter, 25 mm centre distance (readme.md)", "sony-circles",
           "symmetric", ("image00002.jpg",)),
    Camera("udacity", "a car's dashboard camera (Udacity CarND), 1280 x 720, strong barrel distortion",
           "udacity/camera_cal", UDACITY, "MIT", "(c) 2016-2018 Udacity, Inc.", "chessboard", 9, 6, 25.0,
           "square size not published; 25 mm assumed (every error scales with it, no ratio does)", "udacity",
           "colours", ("calibration18.jpg",)),
    *[Camera(f"tri-{side}", f"{_TRI}, {side} camera", f"boofcv/trinocular/{side}",
             dict(BOOFCV, folder=BOOFCV["folder"] + f"/trinocular/{side}"), "public domain and CC BY 4.0",
             "(c) 2022 Peter Abeles, donated by Bern University of Applied Sciences", "chessboard", 13, 9, 30.0,
             _ECO + "; square size not stated, 30 mm assumed (every error scales with it, no ratio does)",
             "trinocular", "codes", ("left22.jpg",) if side == "left" else ())
      for side in ("left", "middle", "right")],
]}
assert all(c.orientation in ORIENTATION for c in CAMERAS.values())


# --------------------------------------------------------------------------- detection

#: ``findChessboardCornersSB`` draws from OpenCV's global random generator: on the 13 x 9 board the
#: order of the corners it returns, and whether it finds the board at all, change from call to call.
#: Each attempt seeds the generator (``cv2.setRNGSeed``) with the next of these seeds, so a
#: detection is reproducible; the corners' positions are the same in every attempt that finds them
DETECT_SEEDS = tuple(range(8))


def detect(gray: np.ndarray, cam: Camera) -> tuple[np.ndarray | None, int | None]:
    """``(uv, seed)``: (cols * rows, 2) float64 pixels in OpenCV's order and the seed of the attempt
    that found them (:data:`DETECT_SEEDS`), or ``(None, None)`` when no attempt finds the target.

    ``gray`` is the photo as ``cv2.imread(path, cv2.IMREAD_GRAYSCALE)`` gives it.  The settings
    are those of :attr:`Camera.detector`."""
    import cv2
    for seed in DETECT_SEEDS:
        cv2.setRNGSeed(seed)
        if cam.kind == "chessboard":
            ok, pts = cv2.findChessboardCornersSB(gray, (cam.cols, cam.rows),
                                                  flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        else:
            ok, pts = cv2.findCirclesGrid(gray, (cam.cols, cam.rows),
                                          flags=cv2.CALIB_CB_SYMMETRIC_GRID | cv2.CALIB_CB_CLUSTERING)
        if ok and pts is not None and len(pts) == cam.cols * cam.rows:
            return pts.reshape(-1, 2).astype(np.float64), seed
    return None, None


def handedness(uv: np.ndarray, cols: int) -> int:
    """+1 when the lattice's column and row directions (``r0c0`` to ``r0c{cols-1}``, to
    ``r{rows-1}c0``) turn like the image's u, v axes, -1 when mirrored."""
    g = uv.reshape(-1, cols, 2)
    a, b = g[0, -1] - g[0, 0], g[-1, 0] - g[0, 0]
    return int(np.sign(a[0] * b[1] - a[1] * b[0]))


def cell_signature(gray: np.ndarray, uv: np.ndarray, cols: int, what: str) -> np.ndarray:
    """What the board shows in the lattice's cells (the quadrilaterals between neighbouring
    points), in lattice order, independent of the view: each cell warped to a
    :data:`CELL_PATCH`-pixel square and its :data:`CELL_BORDER` cut off.  ``what="means"``: the
    cells' mean grey levels (0-255); ``"codes"``: the patches themselves, each less its own mean
    (the dots, not the cell's colour), flattened and normalised to zero mean and unit norm, so
    that two signatures' dot product is their correlation."""
    import cv2
    g = uv.reshape(-1, cols, 2)
    p = CELL_PATCH
    dst = np.float32([[0, 0], [p, 0], [p, p], [0, p]])
    out = []
    for r in range(g.shape[0] - 1):
        for c in range(cols - 1):
            src = np.float32([g[r, c], g[r, c + 1], g[r + 1, c + 1], g[r + 1, c]])
            H = cv2.getPerspectiveTransform(src, dst)
            patch = cv2.warpPerspective(gray, H, (p, p), flags=cv2.INTER_LINEAR).astype(float)
            patch = patch[CELL_BORDER:p - CELL_BORDER, CELL_BORDER:p - CELL_BORDER].ravel()
            out.append([patch.mean()] if what == "means" else patch - patch.mean())
    s = np.concatenate(out)
    if what == "means":
        return s
    s -= s.mean()
    return s / max(np.linalg.norm(s), 1e-12)


def convention_turned(uv: np.ndarray, cols: int) -> bool:
    """For a target symmetric under a half turn: whether to reverse OpenCV's order so that row 0
    runs toward +u (the image's right)."""
    g = uv.reshape(-1, cols, 2)
    return bool(g[0, -1, 0] - g[0, 0, 0] < 0)


def colours_turned(gray: np.ndarray, uv: np.ndarray, cols: int) -> tuple[bool, float]:
    """For a chessboard whose half turn swaps its colours: whether to reverse OpenCV's order so
    that the first cell (between ``r0c0`` and ``r1c1``) is a black one, and the evidence: the
    last cell's mean grey level less the first's (positive when the first is the darker)."""
    m = cell_signature(gray, uv, cols, "means")
    return bool(m[-1] < m[0]), float(m[-1] - m[0])


# --------------------------------------------------------------------------- the committed files

def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def photo_stem(name: str) -> str:
    return Path(name).stem


def plate_xy(cam: Camera) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Plate coordinates (N, 2) mm of the lattice in row-major order, ids ``r{row}c{col}``, and
    (N, 2) int (col, row)."""
    rows, cols = np.mgrid[0:cam.rows, 0:cam.cols]
    cr = np.column_stack([cols.ravel(), rows.ravel()])
    return cr * cam.pitch_mm, [f"r{r}c{c}" for c, r in cr], cr


def write_csv(path: Path, cam: Camera, photo: dict[str, Any], uv: np.ndarray, opencv: str) -> None:
    """One photo's points as a pair file (comment lines before the header)."""
    xy, ids, cr = plate_xy(cam)
    det = cam.detector
    flags = " | ".join(det["flags"])
    lines = [f"# real photo {cam.source['repo']} {cam.source['folder']}/{photo['file']} "
             f"(commit {cam.source['commit'][:12]}), {cam.licence}, {cam.copyright}",
             f"# sha256 {photo['sha256']}, image {photo['size'][0]} x {photo['size'][1]} px",
             f"# detector {det['function']}(gray, ({cam.cols}, {cam.rows}), {flags}) after "
             f"cv2.setRNGSeed({photo['rng_seed']}), OpenCV {opencv}; numbering "
             f"{'reversed' if photo['turned'] else 'as detected'} (orientation: {cam.orientation})",
             f"# plate x = col * {cam.pitch_mm:g} mm, y = row * {cam.pitch_mm:g} mm, z = 0: {cam.pitch_note}",
             "# units: mm"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "u", "v", "x", "y", "z", "col", "row"])
    for i in range(len(uv)):
        w.writerow([ids[i], f"{uv[i, 0]:.5f}", f"{uv[i, 1]:.5f}", f"{xy[i, 0]:g}", f"{xy[i, 1]:g}", "0",
                    int(cr[i, 0]), int(cr[i, 1])])
    path.write_text("\n".join(lines) + "\n" + buf.getvalue(), encoding="utf-8")


@dataclass
class Photo:
    """One photo's detected points, read from the committed files."""

    camera: str
    file: str
    size: tuple[int, int]
    uv: np.ndarray            # (N, 2) px, plate order
    xy: np.ndarray            # (N, 2) plate mm
    ids: list[str]
    colrow: np.ndarray        # (N, 2) int
    turned: bool

    @property
    def name(self) -> str:
        return photo_stem(self.file)


def manifest(data: Path = DATA) -> dict[str, Any]:
    return json.loads((data / "cameras.json").read_text(encoding="utf-8"))


def read_csv(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """``(ids, uv (N, 2), xy (N, 2), colrow (N, 2))`` of a committed CSV."""
    rows = [r for r in csv.reader(l for l in path.read_text(encoding="utf-8").splitlines()
                                  if l.strip() and not l.startswith("#"))]
    head, body = rows[0], rows[1:]
    col = {k: head.index(k) for k in ("id", "u", "v", "x", "y", "col", "row")}
    ids = [r[col["id"]] for r in body]
    f = np.array([[float(r[col[k]]) for k in ("u", "v", "x", "y")] for r in body])
    cr = np.array([[int(r[col["col"]]), int(r[col["row"]])] for r in body])
    return ids, f[:, :2], f[:, 2:], cr


def load_camera(cam_id: str, data: Path = DATA) -> list[Photo]:
    """The photos of ``cam_id`` in which the target was found, in the manifest's order."""
    entry = manifest(data)["cameras"][cam_id]
    out = []
    for p in entry["photos"]:
        if not p.get("csv"):
            continue
        ids, uv, xy, cr = read_csv(data / cam_id / p["csv"])
        out.append(Photo(cam_id, p["file"], tuple(p["size"]), uv, xy, ids, cr, bool(p["turned"])))
    return out


# --------------------------------------------------------------------------- extraction

def _number(name: str) -> int:
    m = re.findall(r"\d+", name)
    return int(m[-1]) if m else 0


def extract(source: Path, data: Path = DATA) -> dict[str, Any]:
    """Detect every photo of :data:`CAMERAS` under ``source``, write the CSVs, copy the few
    JPEGs and write ``cameras.json``.  Raises RuntimeError when a board's numbering cannot be
    decided or a photo's lattice is mirrored."""
    import cv2
    out: dict[str, Any] = {"made_by": "python -m benchmarks.realphotos SOURCE_DIR", "opencv": cv2.__version__,
                           "orientation_margin": ORIENTATION_MARGIN, "colour_margin": COLOUR_MARGIN,
                           "detect_seeds": list(DETECT_SEEDS), "cameras": {}}
    refs: dict[str, np.ndarray] = {}          # board -> the cell signature of its first photo
    for cam in CAMERAS.values():
        folder = source / cam.folder
        files = sorted((p for p in folder.iterdir() if p.suffix.lower() == ".jpg"), key=lambda p: _number(p.name))
        (data / cam.id).mkdir(parents=True, exist_ok=True)
        photos = []
        for f in files:
            gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            rec: dict[str, Any] = {"file": f.name, "sha256": sha256(f), "size": [gray.shape[1], gray.shape[0]],
                                   "csv": None, "turned": False}
            uv, seed = detect(gray, cam)
            if uv is None:
                rec["note"] = f"target not found by the detector (seeds {DETECT_SEEDS[0]}-{DETECT_SEEDS[-1]})"
                photos.append(rec)
                continue
            rec["rng_seed"] = seed
            if handedness(uv, cam.cols) != 1:
                raise RuntimeError(f"{cam.id} {f.name}: the detected lattice is mirrored")
            if cam.orientation == "symmetric":
                turned = convention_turned(uv, cam.cols)
            elif cam.orientation == "colours":
                turned, margin = colours_turned(gray, uv, cam.cols)
                if abs(margin) < COLOUR_MARGIN:
                    raise RuntimeError(f"{cam.id} {f.name}: the first and last cells are not of two colours "
                                       f"(grey levels {margin:.2f} apart)")
                rec["orientation_grey_levels"] = round(abs(margin), 1)
            else:
                raw = cell_signature(gray, uv, cam.cols, "codes")
                rev = cell_signature(gray, uv[::-1], cam.cols, "codes")
                if cam.board not in refs:            # the board's first photo fixes its numbering
                    turned = convention_turned(uv, cam.cols)
                    refs[cam.board] = rev if turned else raw
                    rec["orientation_match"] = 1.0
                else:
                    a, b = float(raw @ refs[cam.board]), float(rev @ refs[cam.board])
                    if abs(a - b) < ORIENTATION_MARGIN:
                        raise RuntimeError(f"{cam.id} {f.name}: the board's cells do not tell its half turn "
                                           f"(match {a:.2f} as detected, {b:.2f} reversed)")
                    turned = b > a
                    rec["orientation_match"] = round(max(a, b), 3)
                    rec["orientation_other"] = round(min(a, b), 3)
            uv = uv[::-1].copy() if turned else uv
            rec["turned"] = bool(turned)
            rec["csv"] = photo_stem(f.name) + ".csv"
            rec["points"] = int(len(uv))
            write_csv(data / cam.id / rec["csv"], cam, rec, uv, cv2.__version__)
            if f.name in cam.jpegs:
                shutil.copyfile(f, data / cam.id / f.name)
                rec["jpeg"] = f.name
            photos.append(rec)
        missing = [j for j in cam.jpegs if not any(p.get("jpeg") == j for p in photos)]
        if missing:
            raise RuntimeError(f"{cam.id}: the photos {missing} chosen for the detection test were not detected")
        out["cameras"][cam.id] = {
            "title": cam.title, "source": cam.source, "licence": cam.licence, "copyright": cam.copyright,
            "target": {"kind": cam.kind, "cols": cam.cols, "rows": cam.rows, "pitch_mm": cam.pitch_mm,
                       "note": cam.pitch_note, "board": cam.board},
            "detector": cam.detector, "orientation": cam.orientation, "published_intrinsics": cam.published,
            "photos": photos}
    (data / "cameras.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    src = Path(argv[0])
    if not src.is_dir():
        print(f"{src}: not a folder", file=sys.stderr)
        return 2
    res = extract(src)
    for cid, c in res["cameras"].items():
        n = sum(1 for p in c["photos"] if p["csv"])
        print(f"{cid}: {n} of {len(c['photos'])} photos detected")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
