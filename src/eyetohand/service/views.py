"""The JSON views of library objects that the service answers (formatting only)."""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np

from ..calibration.calibrate import calibrate
from ..calibration.record import Calibration


def residual_rows(cal: Calibration) -> list[dict[str, Any]]:
    """Per-pair residual records: :meth:`Calibration.pair_residuals` (training, or a smoother's
    leave-one-out) formatted for the page.

    ``du, dv`` express the residual in pixels, for drawing it over the image
    (:meth:`Calibration.pixel_residuals`).
    """
    res = cal.pair_residuals()
    outlier = ~cal.inliers
    norms = np.linalg.norm(res, axis=1)
    uv = cal.pairs.uv
    duv = cal.pixel_residuals()
    out = []
    for pid, p, d, n, q, o in zip(cal.pairs.ids, uv.tolist(), res.tolist(), norms.tolist(), duv.tolist(), outlier):
        out.append({"id": pid, "u": p[0], "v": p[1], "dx": d[0], "dy": d[1], "dz": d[2], "norm": n,
                    "du": q[0] if math.isfinite(q[0]) else None, "dv": q[1] if math.isfinite(q[1]) else None,
                    "outlier": bool(o)})
    return out


def diagnostics_view(cal: Calibration) -> dict[str, Any]:
    """The calibration's diagnostics for the page, with its outlier report and model selection."""
    out = dict(cal.diagnostics)
    if cal.selection is not None:
        out["selection"] = cal.selection.to_dict()
    if cal.outliers is not None:
        out["outliers"] = cal.outliers.to_dict()
    return out


def calibration_view(cid: str, cal: Calibration) -> dict[str, Any]:
    """The calibration as ``POST /api/calibrations`` answers it (schemas.CalibrationResult)."""
    return {"id": cid, "created": cal.created, "units": cal.units, "model": cal.model.kind,
            "n_params": cal.model.n_params, "effective_params": cal.model.effective_params,
            "size": cal.model.size_text(), "expected_error": cal.expected_error().to_dict(),
            "residual_kind": cal.residual_kind, "optimizer": cal.optimizer.to_dict(), "metrics": cal.metrics,
            "diagnostics": diagnostics_view(cal), "history": cal.history, "residuals": residual_rows(cal),
            "tool_offset": None if cal.tool_offset is None else cal.tool_offset.to_dict(),
            "target_on_axis": cal.target_on_axis, "tool_angle": cal.describe_tool_angle()}


def library_defaults() -> dict[str, Any]:
    """The defaults of :func:`eyetohand.calibrate` (model, optimizer, seed, outliers), read from
    its signature so that the service and the page follow the library."""
    sig = inspect.signature(calibrate)
    return {k: p.default for k, p in sig.parameters.items()
            if k in ("model", "optimizer", "seed", "outliers") and p.default is not inspect.Parameter.empty}
