"""The reproduction's records: one method's predictions of the check points, and the whole
comparison with its stable JSON form (``schema_version`` changes when its keys do)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...data.pairs import PointPairs
from ...version import __version__


SCHEMA = "eyetohand.paper_reproduction"
#: 2: the computed reference [19] method (key ``reference19``) among the methods
SCHEMA_VERSION = 2
#: label of the reference [19] method as computed here (the printed Table 2 keeps its own label)
REFERENCE19_LABEL = "reference [19] method, computed by this package (OpenCV calibrateCamera + plane intersection)"

#: the paper's printed tables: key in ``datasets.paper().printed`` -> (method key, label)
PRINTED = {
    "reference19": ("paper_table2_reference19", "paper's Table 2 (method of ref. [19]), printed"),
    "linear": ("paper_table3_linear", "paper's Table 3 (linear, unoptimised), printed"),
    "hybrid_pso": ("paper_table4_hybrid_pso", "paper's Table 4 (hybrid PSO), printed"),
}


def error_summary(norm: np.ndarray) -> dict[str, float]:
    """rms, mean and max of per-point 2-norm errors ``norm`` (M,)."""
    return {"rms": float(np.sqrt(np.mean(norm ** 2))), "mean": float(np.mean(norm)),
            "max": float(np.max(norm)), "n": int(norm.size)}


@dataclass
class MethodResult:
    """One method's predictions of the check points.

    Attributes
    ----------
    key, label : str
        Short key (``linear``, ``hybrid_pso``, ``lsq``, ``paper_table3_linear``, ...)
        and a label for tables.
    source : str
        ``"computed"`` (here, from Table 1) or ``"printed"`` (the paper's table).
    predicted : (9, 3) or (9, 2) ndarray
        Robot coordinates of the check points (printed tables give x, y only).
    error : same shape as ``predicted``
        Predicted minus actual.
    norm : (9,) ndarray
        2-norm of each row of ``error``.
    info : dict
        For computed methods: model, optimizer, settings, seed, fitness
        (eq. (16) on Table 1), fitness_start, calibration error summary,
        optimizer message, nfev, seconds, params; empty for printed ones.
    history : list of float
        Best fitness after each generation (PSO) or iteration.
    """

    key: str
    label: str
    source: str
    predicted: np.ndarray
    error: np.ndarray
    norm: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    history: list[float] = field(default_factory=list)

    @property
    def summary(self) -> dict[str, float]:
        return error_summary(self.norm)

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "label": self.label, "source": self.source,
                "predicted": self.predicted.tolist(), "error": self.error.tolist(),
                "norm": self.norm.tolist(), "summary": self.summary, "info": self.info,
                "history": [float(h) for h in self.history]}


@dataclass
class PaperReproduction:
    """The section V reproduction: computed and printed methods on the 9 check points.

    Attributes
    ----------
    seed : int
    preset : str
        PSO preset used for ``hybrid_pso``.
    check : PointPairs
        Table 2's check points with their actual robot coordinates.
    calibration : PointPairs
        Table 1.
    methods : list of MethodResult
        Computed methods first, then the paper's printed ones.
    implied : dict
        What the paper's printed Tables 3 and 4 imply about their mapping
        (see :func:`implied_by_printed`).
    as_written : dict
        Check errors of eq. (5)-(6) solved as written (:func:`solve_as_written`).
    files : dict of str -> str
        Files written (name -> path), empty without ``out_dir``.
    seconds : float
        Wall time of the computation (without writing files).
    """

    seed: int
    preset: str
    check: PointPairs
    calibration: PointPairs
    methods: list[MethodResult]
    implied: dict[str, Any] = field(default_factory=dict)
    as_written: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    def method(self, key: str) -> MethodResult:
        for m in self.methods:
            if m.key == key:
                return m
        raise KeyError(key)

    def summary_rows(self) -> list[dict[str, Any]]:
        """One row per method: key, label, source, rms, mean, max (mm) on the check points."""
        return [{"key": m.key, "label": m.label, "source": m.source, **m.summary} for m in self.methods]

    def summary_table(self) -> str:
        """The summary as aligned plain text (what ``eyetohand paper`` prints)."""
        u = self.check.units
        rows = self.summary_rows()
        w = max(len(r["label"]) for r in rows)
        head = f"{'method':<{w}}  {'rms':>8}  {'mean':>8}  {'max':>8}   (2-norm error on the {len(self.check)} check points, {u})"
        lines = [head]
        for r in rows:
            lines.append(f"{r['label']:<{w}}  {r['rms']:8.5f}  {r['mean']:8.5f}  {r['max']:8.5f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "eyetohand_version": __version__,
            "seed": self.seed,
            "preset": self.preset,
            "units": self.check.units,
            "calibration": {"n": len(self.calibration), "ids": list(self.calibration.ids)},
            "check": {"ids": list(self.check.ids), "uv": self.check.uv.tolist(), "xyz": self.check.xyz.tolist()},
            "methods": [m.to_dict() for m in self.methods],
            "summary": self.summary_rows(),
            "implied_by_printed": self.implied,
            "as_written": self.as_written,
            "files": dict(self.files),
            "seconds": self.seconds,
        }

