"""The tool part of an exported map: the target's offset from the robot's point and its reference
angle, or the one tool angle a calibration holds at (:class:`Tool`), as every export format writes it
and the lookup table's reader applies it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import MappingError
from ..fitting.rotation import ToolOffset, angle_refusal, other_angle

#: how to command the robot at tool angle rz from a target point and the offset (every format says it)
COMMAND = ("x_cmd = x - (cos(rz)*ox - sin(rz)*oy), y_cmd = y - (sin(rz)*ox + cos(rz)*oy), z_cmd = z, "
           "rz in degrees about robot +z")


@dataclass
class Tool:
    """The tool angle part of a calibration's map, as the exports write it.

    Attributes
    ----------
    offset : (2,) ndarray or None
        The target's offset ``o`` from the robot's point (tool frame): the exported map gives the
        target point, the position to command is ``T - R(rz) o``.
    rz_ref : float or None
        The reference angle of the offset (``map`` without ``rz``), degrees.
    angle : float or None
        The one tool angle of a calibration without an offset whose pairs all share it: the map
        holds there only.
    """

    offset: np.ndarray | None = None
    rz_ref: float | None = None
    angle: float | None = None

    @classmethod
    def of(cls, cal: Any) -> "Tool":
        to = cal.tool_offset
        if to is not None:
            return cls(np.asarray(to.offset, dtype=float).copy(), float(to.rz_ref))
        if cal.target_on_axis:
            # declared on the rotation axis: a zero offset, the same position at any angle
            return cls(np.zeros(2), 0.0 if cal.tool_angle is None else float(cal.tool_angle))
        return cls(angle=cal.tool_angle)

    def command(self, xyz: np.ndarray, rz: Any = None) -> np.ndarray:
        """The position to command (N, 3) at tool angle ``rz`` (default the reference) for the
        target points ``xyz`` (N, 3), by :meth:`eyetohand.fitting.rotation.ToolOffset.command` (the package's
        table reader; as ``Calibration.map``, another angle than a one-angle table's is refused)."""
        if self.offset is not None:
            return ToolOffset(self.offset, np.zeros((2, 2)), self.rz_ref, []).command(xyz, rz)
        if rz is None:
            return xyz
        flat = np.atleast_1d(np.asarray(rz, dtype=float))
        i = 0 if self.angle is None else other_angle(flat, self.angle)
        if i is not None and flat.size:
            angles = None if self.angle is None else [self.angle]
            raise MappingError(f"point {i}: " + angle_refusal(float(flat[min(i, flat.size - 1)]), angles))
        return xyz

    def words(self, units: str) -> str:
        """How to apply it, one sentence (the YAML's note); empty without a tool part."""
        if self.offset is not None:
            return (f"Tool offset: the map gives the target point (x, y, z); the position to command at tool "
                    f"angle rz is {COMMAND}, where [ox, oy] = tool_offset ({self.offset[0]:.6g}, "
                    f"{self.offset[1]:.6g} {units}, tool frame) and rz = tool_rz_ref ({self.rz_ref:g}) when no "
                    "angle is given")
        if self.angle is not None:
            return (f"Tool angle: every calibration pair was at rz = {self.angle:g} (tool_rz): the map holds with "
                    "the tool at that angle only (the target's offset from the robot's point is unknown)")
        return ""

    def summary(self, units: str) -> list[str]:
        """The line the CLI prints about it."""
        if self.offset is not None:
            return [f"tool offset dx {self.offset[0]:.4g}, dy {self.offset[1]:.4g} {units} (tool frame), reference "
                    f"rz = {self.rz_ref:g}: written with how to command at any angle (target - R(rz) offset)"]
        if self.angle is not None:
            return [f"tool angle rz = {self.angle:g} only: written"]
        return []
