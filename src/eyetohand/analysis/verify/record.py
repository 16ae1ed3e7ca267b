"""The record of a verification (:class:`Verification`), its identity of a calibration and its history file.

History
-------
:func:`append_history` adds a verification to a JSON-lines file (one
:meth:`Verification.to_dict` object per line, the file rewritten atomically
with :func:`eyetohand.core.io.atomic_write_text`); :func:`read_history` reads it
back.  Each record names its calibration by :func:`calibration_key` (a hash of
the model kind, parameters and creation time), so one file can hold the
verifications of several calibrations of a cell.  One writer at a time: two
processes appending at the same instant can lose one record.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...calibration.record import Calibration, residual_metrics
from ...core.errors import InputError
from ...core.formatting import length
from ...core.io import atomic_write_text, jsonable, read_input_text
from .diagnosis import Pattern

SCHEMA = "eyetohand.verification"
SCHEMA_VERSION = 1


@dataclass
class Verification:
    """The result of :func:`verify`: errors on fresh pairs, what was expected, verdict, pattern.

    Attributes
    ----------
    calibration : dict
        Which calibration: ``key`` (:func:`calibration_key`), ``created``, ``model``, ``file``.
    verified : str
        UTC time of the verification, ISO 8601.
    source : str
        Where the fresh pairs came from.
    units : str
        Robot unit of every length.
    ids : list of str
        Fresh pair ids, length N.
    uv : (N, 2) ndarray
        Their pixels.
    xyz : (N, 3) ndarray
        Their robot positions (actual).
    residuals : (N, 3) ndarray
        Mapped minus actual, robot units.
    duv : (N, 2) ndarray
        The residuals as pixel shifts (for drawing; NaN where the map is singular).
    predicted : (N,) ndarray
        The calibration's predicted 1-sigma error of the map at each pixel (NaN without a noise estimate).
    expected : (N,) ndarray
        Expected rms error of each fresh pair, ``sqrt(2 sigma^2 + predicted^2)``.
    inside : (N,) bool ndarray
        The pixel is inside the calibrated area.
    noise_sigma : float or None
        The calibration's noise per coordinate.
    dof : int or None
        Its degrees of freedom.
    expected_rms : float or None
        ``sqrt(mean(expected^2))``.
    tolerance : float
        The rms error allowed.
    tolerance_rule : str
        Where the tolerance came from, in words.
    passed : bool
        ``rms <= tolerance``.
    pattern : Pattern
    warnings : list of str
    """

    calibration: dict[str, Any]
    verified: str
    source: str
    units: str
    ids: list[str]
    uv: np.ndarray
    xyz: np.ndarray
    residuals: np.ndarray
    duv: np.ndarray
    predicted: np.ndarray
    expected: np.ndarray
    inside: np.ndarray
    noise_sigma: float | None
    dof: int | None
    expected_rms: float | None
    tolerance: float
    tolerance_rule: str
    passed: bool
    pattern: Pattern
    warnings: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def errors(self) -> np.ndarray:
        """(N,) 2-norm of every residual."""
        return np.linalg.norm(self.residuals, axis=1)

    @property
    def metrics(self) -> dict[str, float]:
        """rms, mean, max and n of the errors (:func:`eyetohand.calibration.record.residual_metrics`)."""
        return residual_metrics(self.residuals)

    @property
    def rms(self) -> float:
        return self.metrics["rms"]

    @property
    def max(self) -> float:
        return self.metrics["max"]

    @property
    def worst_id(self) -> str:
        return self.ids[int(np.argmax(self.errors))]

    @property
    def verdict(self) -> str:
        return "pass" if self.passed else "fail"

    def summary(self) -> str:
        """One line: verdict, rms against tolerance, max, diagnosis."""
        u = self.units
        op = "<=" if self.passed else ">"
        return (f"{self.verdict.upper()}: rms {length(self.rms, u)} {op} tolerance {length(self.tolerance, u)} "
                f"(max {length(self.max, u)}, {self.n} pairs); {self.pattern.text}")

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        m = self.metrics
        points = []
        for i, pid in enumerate(self.ids):
            e = float(np.linalg.norm(self.residuals[i]))
            points.append({"id": pid, "u": float(self.uv[i, 0]), "v": float(self.uv[i, 1]),
                           "x": float(self.xyz[i, 0]), "y": float(self.xyz[i, 1]), "z": float(self.xyz[i, 2]),
                           "dx": float(self.residuals[i, 0]), "dy": float(self.residuals[i, 1]),
                           "dz": float(self.residuals[i, 2]), "error": e,
                           "du": _num(self.duv[i, 0]), "dv": _num(self.duv[i, 1]),
                           "predicted": _num(self.predicted[i]), "expected": _num(self.expected[i]),
                           "inside": bool(self.inside[i])})
        return jsonable({
            "schema": SCHEMA, "schema_version": SCHEMA_VERSION,
            "calibration": dict(self.calibration), "verified": self.verified, "source": self.source,
            "units": self.units, "n": self.n, "rms": m["rms"], "mean": m["mean"], "max": m["max"],
            "worst_id": self.worst_id, "noise_sigma": self.noise_sigma, "dof": self.dof,
            "expected_rms": self.expected_rms, "tolerance": self.tolerance, "tolerance_rule": self.tolerance_rule,
            "passed": self.passed, "verdict": self.verdict, "pattern": self.pattern.to_dict(),
            "warnings": list(self.warnings), "points": points,
        }, nonfinite_as_null=True)

    @classmethod
    def from_dict(cls, d: Any, source: str = "<verification>") -> "Verification":
        """A verification from :meth:`to_dict` output (InputError saying what is wrong)."""
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise InputError(f"{source}: not an eyetohand verification record")
        ver = d.get("schema_version")
        if not isinstance(ver, int) or ver > SCHEMA_VERSION:
            raise InputError(f"{source}: verification schema version {ver!r}; this eyetohand reads up to "
                             f"{SCHEMA_VERSION}")
        pts = d.get("points")
        if not isinstance(pts, list) or not all(isinstance(p, dict) for p in pts):
            raise InputError(f"{source}: 'points' must be a list of objects")
        # the numbers the table, the figure and the rms are made of: finite JSON numbers (a
        # hand-edited null, NaN or "nan" in them was read as nan and printed as such)
        for i, p in enumerate(pts):
            for key in ("u", "v", "x", "y", "z", "dx", "dy", "dz"):
                if not _finite_number(p.get(key)):
                    raise InputError(f"{source}: points[{i}].{key} must be a finite number; got {p.get(key)!r:.40}")
        for key in ("rms", "max", "tolerance"):
            if not _finite_number(d.get(key)):
                raise InputError(f"{source}: {key!r} must be a finite number; got {d.get(key)!r:.40}")
        try:
            nan = float("nan")
            f = lambda v: nan if v is None else float(v)        # noqa: E731
            return cls(
                calibration=dict(d["calibration"]), verified=str(d["verified"]), source=str(d["source"]),
                units=str(d["units"]), ids=[str(p["id"]) for p in pts],
                uv=np.array([[p["u"], p["v"]] for p in pts], dtype=float).reshape(-1, 2),
                xyz=np.array([[p["x"], p["y"], p["z"]] for p in pts], dtype=float).reshape(-1, 3),
                residuals=np.array([[p["dx"], p["dy"], p["dz"]] for p in pts], dtype=float).reshape(-1, 3),
                duv=np.array([[f(p["du"]), f(p["dv"])] for p in pts], dtype=float).reshape(-1, 2),
                predicted=np.array([f(p["predicted"]) for p in pts]),
                expected=np.array([f(p["expected"]) for p in pts]),
                inside=np.array([bool(p["inside"]) for p in pts], dtype=bool),
                noise_sigma=None if d["noise_sigma"] is None else float(d["noise_sigma"]),
                dof=None if d["dof"] is None else int(d["dof"]),
                expected_rms=None if d["expected_rms"] is None else float(d["expected_rms"]),
                tolerance=float(d["tolerance"]), tolerance_rule=str(d["tolerance_rule"]),
                passed=bool(d["passed"]), pattern=Pattern.from_dict(d["pattern"]),
                warnings=[str(w) for w in d.get("warnings", [])])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: a malformed verification record ({exc!r})") from None


def _finite_number(v: Any) -> bool:
    """``v`` is a JSON number (not a bool), finite and of a size a length can have."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= 1e300


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# --------------------------------------------------------------------------- identity

def calibration_key(cal: Calibration) -> str:
    """A short identity of a calibration: the first 16 hex digits of the SHA-256 of its model
    kind, parameters and creation time (the same for the file and every copy of it)."""
    blob = json.dumps({"kind": cal.model.kind, "params": [float(p) for p in cal.model.params],
                       "created": cal.created}, sort_keys=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:16]


# --------------------------------------------------------------------------- history

def append_history(path: str | Path, v: Verification) -> None:
    """Add ``v`` to the JSON-lines history file ``path`` (created when missing).

    The file is read, checked (:func:`read_history`) and rewritten atomically
    with the new record as its last line: a crash leaves the old file or the new
    one, and a damaged file is refused rather than extended.
    """
    path = Path(path)
    old = ""
    if path.exists():
        read_history(path)
        old = read_input_text(path, InputError, "verification history (JSON lines)")
        if old and not old.endswith("\n"):
            old += "\n"
    line = json.dumps(v.to_dict(), allow_nan=False, separators=(",", ":"))
    atomic_write_text(path, old + line + "\n")


def read_history(path: str | Path) -> list[Verification]:
    """Every verification in the history file ``path``, in file order (InputError naming the line)."""
    path = Path(path)
    text = read_input_text(path, InputError, "verification history (JSON lines)")
    out = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path.name} line {i}: not valid JSON ({exc.msg}); "
                             "a history file holds one verification per line") from None
        out.append(Verification.from_dict(d, source=f"{path.name} line {i}"))
    return out


__all__ = ["SCHEMA", "SCHEMA_VERSION", "Verification", "append_history", "calibration_key", "read_history"]
