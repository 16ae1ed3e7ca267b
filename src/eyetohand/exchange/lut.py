"""The lookup table read back (:func:`read_lut`, :class:`LookupTable`): what a robot program does
with the CSV grid :func:`eyetohand.exchange.export.export` writes (format ``lut``), bilinear
interpolation of x, y and z between the four nodes around a pixel, the header's tool applied."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError, MappingError
from ..core.io import read_input_text
from .tool import Tool


@dataclass
class LookupTable:
    """A lookup table read back (:func:`read_lut`): nodes every ``step`` px from ``(u0, v0)``.

    Attributes
    ----------
    u0, v0, step : float
    x, y : (nv, nu) ndarray
        Robot x, y at node ``[i, j]`` = pixel ``(u0 + j step, v0 + i step)``.
    z : float
        The height the table holds at (its header's).
    units, model : str
    header : dict of str
        Every ``key = value`` of the header lines.
    tool : Tool
        The tool offset (the nodes are then the target point) or the one tool angle, if any.
    zs : (nv, nu) ndarray or None
        Robot z at the nodes, when not all ``z`` (a model that maps each pixel to its own z, as the
        paper's at several heights).
    """

    u0: float
    v0: float
    step: float
    x: np.ndarray
    y: np.ndarray
    z: float
    units: str
    model: str
    header: dict[str, str] = field(default_factory=dict)
    tool: Tool = field(default_factory=Tool)
    zs: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.zs is not None and np.all(self.zs == self.z):
            self.zs = None

    def map(self, uv: Any, rz: Any = None) -> np.ndarray:
        """Robot points (N, 3) of pixels ``uv`` (N, 2) by bilinear interpolation (MappingError
        for a pixel outside the table); with a tool offset, the position to command at tool angle
        ``rz`` (default the reference angle), as ``Calibration.map``."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        nv, nu = self.x.shape
        a = (uv[:, 0] - self.u0) / self.step
        b = (uv[:, 1] - self.v0) / self.step
        eps = 1e-9
        bad = ~((a >= -eps) & (a <= nu - 1 + eps) & (b >= -eps) & (b <= nv - 1 + eps))
        if bad.any():
            i = int(np.argmax(bad))
            raise MappingError(f"pixel {i} ({uv[i, 0]:g}, {uv[i, 1]:g}) is outside the lookup table "
                               f"(u {self.u0:g} .. {self.u0 + (nu - 1) * self.step:g}, "
                               f"v {self.v0:g} .. {self.v0 + (nv - 1) * self.step:g})")
        j = np.clip(np.floor(a).astype(int), 0, nu - 2)
        i = np.clip(np.floor(b).astype(int), 0, nv - 2)
        s, t = a - j, b - i
        out = np.empty((len(uv), 3))
        out[:, 2] = self.z
        for k, T in enumerate((self.x, self.y) if self.zs is None else (self.x, self.y, self.zs)):
            out[:, k] = ((1 - s) * (1 - t) * T[i, j] + s * (1 - t) * T[i, j + 1]
                         + (1 - s) * t * T[i + 1, j] + s * t * T[i + 1, j + 1])
        return self.tool.command(out, rz)


def read_lut(path: str | Path) -> LookupTable:
    """Read a lookup table written by :func:`export` (format ``lut``), checking its grid."""
    path = Path(path)
    text = read_input_text(path, InputError, "lookup table")
    header: dict[str, str] = {}
    data = []
    lines = text.splitlines()
    for n, line in enumerate(lines, 1):
        if line.startswith("#"):
            if " = " in line:
                k, v = line[1:].split(" = ", 1)
                header[k.strip()] = v.strip()
            continue
        if not line.strip() or line.startswith("u,"):
            continue
        try:
            data.append([float(c) for c in line.split(",")[:5]])
        except ValueError:
            raise InputError(f"{path.name} line {n}: not a row of numbers u,v,x,y,z") from None
    try:
        u0, v0, step = (float(header[k]) for k in ("u0", "v0", "step"))
        nu, nv = int(header["nu"]), int(header["nv"])
        z = float(header["z"])
    except (KeyError, ValueError):
        raise InputError(f"{path.name}: not an eyetohand lookup table "
                         "(the header lacks u0, v0, step, nu, nv or z)") from None
    d = np.array(data)
    if d.shape != (nu * nv, 5):
        raise InputError(f"{path.name}: {len(d)} rows for a grid of {nu} x {nv} nodes")
    U, V = np.meshgrid(u0 + step * np.arange(nu), v0 + step * np.arange(nv))
    if np.max(np.abs(d[:, 0] - U.ravel())) > 1e-6 * step or np.max(np.abs(d[:, 1] - V.ravel())) > 1e-6 * step:
        raise InputError(f"{path.name}: the rows are not the grid the header describes")
    tool = Tool()
    try:
        if "tool_offset_x" in header:
            tool = Tool(np.array([float(header["tool_offset_x"]), float(header["tool_offset_y"])]),
                        float(header["tool_rz_ref"]))
        elif "tool_rz" in header:
            tool = Tool(angle=float(header["tool_rz"]))
    except (KeyError, ValueError):
        raise InputError(f"{path.name}: the tool offset in the header needs tool_offset_x, tool_offset_y and "
                         "tool_rz_ref, numbers") from None
    return LookupTable(u0, v0, step, d[:, 2].reshape(nv, nu), d[:, 3].reshape(nv, nu), z,
                       header.get("units", ""), header.get("model", ""), header, tool, d[:, 4].reshape(nv, nu))
