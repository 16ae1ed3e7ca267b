"""Export a calibration for other programs: OpenCV FileStorage YAML, flat JSON, a lookup table.

:func:`export` writes one of the :data:`FORMATS`.  What each model can be written as is the
model's own declaration (:attr:`eyetohand.models.Model.export_formats`; the parts come from
:meth:`~eyetohand.models.Model.opencv_form` and :meth:`~eyetohand.models.Model.flat_form`); this
module adds what every format carries besides the map and refuses, with the model's reason and
the formats that can carry it, what a format cannot express exactly.

``opencv``
    An OpenCV FileStorage YAML (written and read by ``cv2.FileStorage``) holding the map in
    OpenCV's own terms: a homography (``cv2.perspectiveTransform``), an affine matrix
    (``cv2.transform``), or a camera matrix, distortion and the plane's homography
    (``cv2.undistortPoints`` then ``cv2.perspectiveTransform``); the paper's B with its map as
    one matrix for ``cv2.transform``.  Multi-height models at one height ``z`` (option ``z``).
    Polynomials and residual-corrected models (``<base>+rbf``) are refused: no OpenCV function
    computes them.  Nodes ``model``, ``units``, ``z`` and ``note`` say what the matrices mean.

``json``
    A flat JSON object for robot programs: model kind, units, working height, the map's fields
    (matrix or named parameters, normalisations; a corrected model's centres and weights),
    ``form`` (the formula's family) and ``formula``: how to apply it, step by step.

``lut``
    A CSV grid of pixel -> robot x, y, z every ``step`` px over the calibrated area (the
    bounding box of the calibration pixels' convex hull) or over the whole image (option
    ``size``), for any model.  Header lines starting with ``#`` hold ``key = value`` pairs, among
    them the table's own error: bilinear interpolation of the written nodes against the model at
    every cell centre and cell-edge midpoint (where the error of bilinear interpolation of a
    smooth map is largest; for a locally quadratic map its maximum over a cell is at one of
    them).  :func:`eyetohand.exchange.lut.read_lut` reads it back.

Every format carries what the map uses besides the model: the units, the height, and the tool.
With a tool offset (:class:`eyetohand.fitting.rotation.ToolOffset`) the exported map gives the target
point ``T``, and every format holds the offset ``o`` and its reference angle and says how to get
the position to command at tool angle ``rz``: ``T - R(rz) o`` (what ``Calibration.map`` with
``rz`` returns; without ``rz``, at the reference angle).  A calibration whose pairs share one
tool angle says that the map holds at that angle only.

Files are written atomically; nothing is written when the export is refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.errors import InputError, MappingError
from ..core.io import atomic_write_text
from ..models.forms import EXPORT_FORMATS, JSON, LUT, OPENCV, refusal
from ..version import __version__
from ..fitting.diagnostics import calibrated_hull
from ..calibration.record import Calibration
from .lut import LookupTable
from .tool import COMMAND, Tool

PIXEL_CONVENTION = ("pixel (u, v): (0, 0) is the centre of the top-left pixel, u to the right (columns), "
                    "v down (rows)")
#: most nodes of a lookup table
MAX_LUT_NODES = 4_000_000
#: the position to command at tool angle rz, from the target point (x, y, z) and the offset [ox, oy]
#: (eyetohand.fitting.rotation.ToolOffset.command), in every format's words

@dataclass
class ExportResult:
    """What :func:`export` wrote.

    Attributes
    ----------
    format : str
    path : str
    lines : list of str
        A summary for people (the CLI prints it).
    details : dict
        Format-specific numbers (the lookup table's size and interpolation error).
    """

    format: str
    path: str
    lines: list[str]
    details: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- what every format carries

def _z0(model: Any) -> float:
    return float(model.state.get("z0", 0.0))


def _height(cal: Any, z: Any, fmt: str) -> float:
    """The height to export at: validated ``z`` (a MappingError outside the calibration's), or
    the working height of a single-height model; a multi-height model without ``z`` is refused
    (``fmt`` holds one height)."""
    if z is None:
        if cal.model.multi_height:
            lo, hi = cal.model.state.get("z_range", (float("nan"), float("nan")))
            what = "an OpenCV homography" if fmt == OPENCV else "a lookup table"
            raise InputError(f"model {cal.model.kind!r} maps at any height in [{lo:g}, {hi:g}]; {what} holds at "
                             "one: give the height z")
        return _z0(cal.model)
    try:
        z = float(z)
    except (TypeError, ValueError):
        raise InputError(f"`z` must be a number; got {z!r}") from None
    return float(cal.model.heights_for(z, 1)[0])


def _refuse(cal: Any, fmt: str) -> None:
    why = refusal(type(cal.model), fmt)
    if why is not None:
        raise InputError(why)


def _accuracy(cal: Any) -> dict[str, Any]:
    """The calibration's expected error on new points (robot units, None without an estimate)
    and how it was obtained (:meth:`eyetohand.Calibration.expected_error`), and the training rms,
    labelled: what every format carries of the calibration's accuracy."""
    exp = cal.expected_error()
    return {"expected_error_rms": exp.rms, "expected_error_how": exp.how, "training_rms": float(cal.metrics["rms"])}


def _header(cal: Any) -> dict[str, Any]:
    m = cal.model
    out: dict[str, Any] = {"format": "eyetohand-map", "format_version": 2, "eyetohand_version": __version__,
                           "model": m.kind, "units": cal.units, "pixel_convention": PIXEL_CONVENTION}
    if m.multi_height:
        out["z_range"] = [float(v) for v in m.state["z_range"]]
    else:
        out["z0"] = _z0(m)
    return out


# --------------------------------------------------------------------------- the formats

def _opencv(cal: Any, z: Any = None) -> tuple[str, list[str], dict[str, Any]]:
    import cv2
    _refuse(cal, OPENCV)
    kind = cal.model.kind
    zz = _height(cal, z, OPENCV)
    form = cal.model.opencv_form(zz)
    tool = Tool.of(cal)
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.writeComment(f"eyetohand {__version__}: calibration exported for OpenCV; {PIXEL_CONVENTION}")
    fs.write("model", kind)
    fs.write("units", cal.units)
    fs.write("z", float(zz))
    for name, value in form.nodes.items():
        fs.write(name, np.asarray(value, dtype=np.float64))
    names = list(form.nodes)
    if tool.offset is not None:
        fs.write("tool_offset", tool.offset.reshape(1, 2))
        fs.write("tool_rz_ref", tool.rz_ref)
        names += ["tool_offset", "tool_rz_ref"]
    elif tool.angle is not None:
        fs.write("tool_rz", tool.angle)
        names += ["tool_rz"]
    acc = _accuracy(cal)
    if acc["expected_error_rms"] is not None:
        fs.write("expected_error_rms", float(acc["expected_error_rms"]))
    fs.write("expected_error_how", acc["expected_error_how"])
    fs.write("training_rms", acc["training_rms"])
    words = tool.words(cal.units)
    fs.write("note", form.note + (". " + words if words else ""))
    text = fs.releaseAndGetString()
    return text, [f"OpenCV FileStorage YAML of model {kind}: {', '.join(names)}"] + tool.summary(cal.units), \
        {"nodes": names}


def _json(cal: Any) -> tuple[str, list[str], dict[str, Any]]:
    _refuse(cal, JSON)
    out = _header(cal)
    out.update(cal.model.flat_form())
    out["calibrated_area"] = [[float(a), float(b)] for a, b in _hull(cal)]
    out.update(_accuracy(cal))
    tool = Tool.of(cal)
    if tool.offset is not None:      # the map is to the target point: command = map(uv) - R(rz) offset
        out["tool_offset"] = [float(v) for v in tool.offset]
        out["tool_rz_ref"] = tool.rz_ref
        out["formula"] += (f"; then the position to command at tool angle rz (default tool_rz_ref): {COMMAND}, "
                           "where [ox, oy] = tool_offset")
    elif tool.angle is not None:
        out["tool_rz"] = tool.angle
        out["formula"] += "; the map holds with the tool at rz = tool_rz only"
    # one key a line, each value compact: flat for people and for programs
    text = "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in out.items()) + "\n}\n"
    return text, [f"flat JSON of model {cal.model.kind}: {', '.join(k for k in out)}"] + tool.summary(cal.units), {}


def _hull(cal: Any) -> np.ndarray:
    hull = cal.diagnostics.get("hull")
    return np.asarray(hull, dtype=float).reshape(-1, 2) if hull else calibrated_hull(cal.fitted_pairs().uv)


def _lut(cal: Any, step: Any = 10.0, size: Any = None, z: Any = None) -> tuple[str, list[str], dict[str, Any]]:
    step = _lut_step(step)
    zz = _height(cal, z, LUT)
    grid = _LutGrid.over(cal, step, size)
    uv = grid.nodes()
    # the target point (with a tool offset the header says how to command at an angle)
    xyz = cal.model(uv, np.full(len(uv), zz) if cal.model.multi_height else None)
    if not np.isfinite(xyz).all():
        raise MappingError(f"the model does not map every node of the table over {grid.area} (the map is "
                           "undefined beyond the calibrated area there); use the calibrated area or a smaller image")
    inside = cal.inside(uv)
    # shortest round-trip decimals: the table read back holds exactly the values its error is measured on
    rows = "".join([f"{a!r},{b!r},{x!r},{y!r},{z!r},{i:d}\n" for a, b, x, y, z, i in
                    zip(uv[:, 0].tolist(), uv[:, 1].tolist(), xyz[:, 0].tolist(), xyz[:, 1].tolist(),
                        xyz[:, 2].tolist(), inside.astype(int).tolist())])
    nu, nv = grid.nu, grid.nv
    table = LookupTable(grid.u0, grid.v0, grid.step, xyz[:, 0].reshape(nv, nu).copy(),
                        xyz[:, 1].reshape(nv, nu).copy(), zz, cal.units, cal.model.kind,
                        zs=xyz[:, 2].reshape(nv, nu).copy())
    errors = _lut_errors(cal, grid, table, zz)
    tool = Tool.of(cal)
    head = _lut_header(cal, grid, zz, errors, tool)
    text = "\n".join(head) + "\n" + rows
    e_max, e_rms, e_in = errors
    u = cal.units
    lines = [f"lookup table of model {cal.model.kind}: {nu} x {nv} nodes every {grid.step:g} px over {grid.area}, "
             f"z = {zz:g} {u}",
             f"bilinear interpolation error (at cell centres and edge midpoints): max {e_max:.3g} {u}, "
             f"rms {e_rms:.3g} {u}; "
             + ("no cell has its four nodes inside the calibrated area" if e_in is None
                else f"inside the calibrated area max {e_in:.3g} {u}")] + tool.summary(u)
    details = {"nu": nu, "nv": nv, "step": grid.step, "u0": grid.u0, "v0": grid.v0,
               "interpolation_error_max": e_max, "interpolation_error_rms": e_rms,
               "interpolation_error_max_inside": e_in}
    return text, lines, details


def _lut_step(step: Any) -> float:
    try:
        step = float(step)
    except (TypeError, ValueError):
        raise InputError(f"`step` must be a number of pixels; got {step!r}") from None
    if not (math.isfinite(step) and step > 0):
        raise InputError(f"`step` must be a positive number of pixels; got {step!r}")
    return step


@dataclass(frozen=True)
class _LutGrid:
    """The lookup table's nodes: every `step` px from (u0, v0), nu by nv, over `area`."""

    step: float
    u0: float
    v0: float
    nu: int
    nv: int
    area: str

    @classmethod
    def over(cls, cal: Any, step: float, size: Any) -> "_LutGrid":
        if size is not None:
            try:
                w, h = (int(s) for s in size)
            except (TypeError, ValueError):
                raise InputError(f"`size` must be the image width and height in pixels; got {size!r}") from None
            if w < 2 or h < 2:
                raise InputError(f"`size` must be at least 2 x 2 px; got {w} x {h}")
            lo, hi = np.zeros(2), np.array([w - 1.0, h - 1.0])
            area = f"the image {w} x {h} px"
        else:
            hull = _hull(cal)
            lo, hi = hull.min(axis=0), hull.max(axis=0)
            area = "the calibrated area (bounding box of the calibration pixels' convex hull)"
        extent = float(max(hi - lo))
        if step > extent:         # --step 1e308: nodes at 1e308 px, the errors overflowed to nan and inf
            raise InputError(f"`step` {step:g} px is larger than {area}, whose longer side is {extent:.4g} px")
        u0, v0 = (math.floor(lo[k] / step) * step for k in range(2))
        nu = int(math.ceil((hi[0] - u0) / step - 1e-9)) + 1
        nv = int(math.ceil((hi[1] - v0) / step - 1e-9)) + 1
        nu, nv = max(nu, 2), max(nv, 2)
        if nu * nv > MAX_LUT_NODES:
            raise InputError(f"a table of {nu} x {nv} nodes at step {step:g} px is more than {MAX_LUT_NODES} "
                             "nodes; use a larger step")
        return cls(step, u0, v0, nu, nv, area)

    @property
    def us(self) -> np.ndarray:
        return self.u0 + self.step * np.arange(self.nu)

    @property
    def vs(self) -> np.ndarray:
        return self.v0 + self.step * np.arange(self.nv)

    def nodes(self) -> np.ndarray:
        """(nu * nv, 2) pixels, rows by v, then u."""
        U, V = np.meshgrid(self.us, self.vs)
        return np.column_stack([U.ravel(), V.ravel()])


def _lut_errors(cal: Any, grid: _LutGrid, table: Any, zz: float) -> tuple[float, float, float | None]:
    """The table's bilinear interpolation error against the model's map (the target point: the tool
    offset is exact in every reader): max and rms over the probes, and max over the cells inside the
    calibrated area (None when no cell has its four nodes inside)."""
    probes, cell_inside = _probes(grid.us, grid.vs, grid.step, cal)
    ref = cal.model(probes, np.full(len(probes), zz) if cal.model.multi_height else None)
    err = np.linalg.norm(table.map(probes) - ref, axis=1)
    e_in = float(err[cell_inside].max()) if cell_inside.any() else None
    return float(err.max()), float(np.sqrt(np.mean(err ** 2))), e_in


def _lut_header(cal: Any, grid: _LutGrid, zz: float, errors: tuple, tool: Any) -> list[str]:
    e_max, e_rms, e_in = errors
    none_inside = "none (no cell has its four nodes inside the calibrated area)"
    head = [
        "# eyetohand lookup table: pixel (u, v) -> robot (x, y, z); interpolate x, y and z bilinearly between "
        "the four nodes around a pixel",
        f"# {PIXEL_CONVENTION}",
        f"# model = {cal.model.kind}",
        f"# units = {cal.units}",
        f"# z = {zz!r}",
        f"# u0 = {grid.u0!r}",
        f"# v0 = {grid.v0!r}",
        f"# step = {grid.step!r}",
        f"# nu = {grid.nu}",
        f"# nv = {grid.nv}",
        "# order = rows by v, then u: data row k (from 0) is the node u = u0 + (k mod nu)*step, "
        "v = v0 + (k div nu)*step",
        f"# area = {grid.area}",
        f"# interpolation_error_max = {e_max:.3e}",
        f"# interpolation_error_rms = {e_rms:.3e}",
        f"# interpolation_error_max_inside = {none_inside if e_in is None else format(e_in, '.3e')}",
        "# interpolation_error = 2-norm of (x, y, z) of the table interpolated bilinearly against the model, at "
        "every cell centre and cell-edge midpoint (the _inside value over the cells whose four nodes are "
        "inside the calibrated area), in units",
        "# inside = 1: the node is inside the calibrated area (convex hull of the calibration pixels); "
        "0: the model extrapolates there",
    ]
    acc = _accuracy(cal)
    expected = "none" if acc["expected_error_rms"] is None else format(acc["expected_error_rms"], ".4g")
    head += [
        f"# expected_error_rms = {expected}",
        f"# expected_error_how = {acc['expected_error_how']}",
        f"# training_rms = {acc['training_rms']:.4g}",
        "# expected_error = the calibration's expected rms error on new points (the table's interpolation error "
        "adds to it), in units; training_rms = of the calibration pairs, smaller",
    ]
    if tool.offset is not None:
        head += [f"# tool_offset_x = {float(tool.offset[0])!r}", f"# tool_offset_y = {float(tool.offset[1])!r}",
                 f"# tool_rz_ref = {tool.rz_ref!r}",
                 "# tool_offset = the nodes are the target point (x, y, z); the position to command at tool angle "
                 f"rz is {COMMAND}, where ox = tool_offset_x, oy = tool_offset_y and rz = tool_rz_ref when no angle "
                 "is given"]
    elif tool.angle is not None:
        head += [f"# tool_rz = {tool.angle!r}",
                 "# tool_angle = every calibration pair was at rz = tool_rz: the table holds with the tool at that "
                 "angle only (the target's offset from the robot's point is unknown)"]
    head.append("u,v,x,y,z,inside")
    return head


def _probes(us: np.ndarray, vs: np.ndarray, step: float, cal: Any) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres and cell-edge midpoints (K, 2) of the node grid, and for each whether the
    cells it belongs to have all their nodes inside the calibrated area."""
    h = 0.5 * step
    U, V = np.meshgrid(us, vs)
    inside = cal.inside(np.column_stack([U.ravel(), V.ravel()])).reshape(U.shape)
    cell_in = inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]
    parts, flags = [], []
    cu, cv = np.meshgrid(us[:-1] + h, vs[:-1] + h)                       # centres
    parts.append(np.column_stack([cu.ravel(), cv.ravel()]))
    flags.append(cell_in.ravel())
    hu, hv = np.meshgrid(us[:-1] + h, vs)                                # midpoints of the edges along u
    parts.append(np.column_stack([hu.ravel(), hv.ravel()]))
    flags.append((inside[:, :-1] & inside[:, 1:]).ravel())
    wu, wv = np.meshgrid(us, vs[:-1] + h)                                # midpoints of the edges along v
    parts.append(np.column_stack([wu.ravel(), wv.ravel()]))
    flags.append((inside[:-1, :] & inside[1:, :]).ravel())
    return np.vstack(parts), np.concatenate(flags)


#: format name -> (summary, function(cal, **options) -> (text, summary lines, details))
FORMATS: dict[str, tuple[str, Callable[..., tuple[str, list[str], dict[str, Any]]]]] = {
    OPENCV: ("OpenCV FileStorage YAML: homography, affine matrix, or camera matrix + distortion + plane "
             "homography (refused for models OpenCV cannot express exactly)", _opencv),
    JSON: ("flat JSON for robot programs: matrix or named parameters, normalisations, formula", _json),
    LUT: ("CSV lookup table pixel -> robot every STEP px, with its interpolation error", _lut),
}
assert tuple(FORMATS) == EXPORT_FORMATS
#: options each format takes
OPTIONS: dict[str, tuple[str, ...]] = {OPENCV: ("z",), JSON: (), LUT: ("step", "size", "z")}
#: file name extension and media type of each format (for a download)
FILE_TYPES: dict[str, tuple[str, str]] = {OPENCV: ("yml", "application/x-yaml"), JSON: ("json", "application/json"),
                                          LUT: ("csv", "text/csv")}


def render(cal: Any, fmt: str, **options: Any) -> tuple[str, list[str], dict[str, Any]]:
    """The text of ``cal`` exported as ``fmt`` (see :func:`export`), its summary lines and
    details, without writing a file (the service sends it as a download)."""
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    unknown = [k for k in options if k not in OPTIONS[fmt]]
    if unknown:
        takes = ", ".join(OPTIONS[fmt]) or "none"
        raise InputError(f"format {fmt!r} takes no option {unknown[0]!r} (its options: {takes})")
    return FORMATS[fmt][1](cal, **options)


def export(cal: Any, fmt: str, path: str | Path, **options: Any) -> ExportResult:
    """Write calibration ``cal`` in format ``fmt`` to ``path`` (atomically).

    Parameters
    ----------
    cal : Calibration or path
        A calibration, or a calibration file to load.
    fmt : str
        A key of :data:`FORMATS`: ``opencv``, ``json`` or ``lut``.
    path : str or Path
    **options
        ``z``: the height for a multi-height model (``opencv``, ``lut``); ``step``: node
        spacing of the lookup table, px (default 10); ``size``: ``(width, height)`` of the image
        to cover with the lookup table (default: the calibrated area).

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        An unknown format or option, or a model the format cannot express exactly (the message
        says why and names the formats that can).
    """
    if not isinstance(cal, Calibration):
        if isinstance(cal, (str, Path)):
            cal = Calibration.load(cal)
        else:
            raise InputError("`cal` must be a Calibration or the path of a calibration file")
    text, lines, details = render(cal, fmt, **options)
    atomic_write_text(path, text)
    return ExportResult(fmt, str(path), lines, details)
