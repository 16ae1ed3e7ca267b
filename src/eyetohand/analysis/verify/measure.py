""":func:`verify`: a calibration measured on fresh pairs against what it predicts there."""

from __future__ import annotations

import datetime as _dt
import math
from typing import Any

import numpy as np

from ...calibration.record import Calibration, residual_metrics
from ...core.errors import InputError, MappingError
from ...data.pairs import PointPairs
from ...fitting.checks import check_pairs
from .diagnosis import diagnose
from .record import Verification, calibration_key
from .statistics import default_tolerance, expectation, working_height


def _checked_tolerance(tolerance: Any, units: str) -> float | None:
    if tolerance is None:
        return None
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.integer, np.floating)) \
            or not math.isfinite(tolerance) or tolerance <= 0:
        raise InputError(f"the tolerance must be a positive number of {units}; got {tolerance!r}")
    return float(tolerance)


def _heights(cal: Calibration, pairs: PointPairs) -> np.ndarray | None:
    """The z to map the fresh pairs at: None (the working height) for a single-height model,
    after checking that they are at it; their own z for a multi-height model."""
    model = cal.model
    if model.multi_height:
        model.heights_for(pairs.z, len(pairs))          # MappingError outside the calibrated heights
        return pairs.z
    z0, tol = working_height(cal)
    bad = np.abs(pairs.z - z0) > tol
    if bad.any():
        i = int(np.argmax(bad))
        raise MappingError(
            f"{pairs.where(i)}: z = {pairs.z[i]:g} but this calibration holds at its working height "
            f"z = {z0:g} only (within {tol:.2g} {cal.units}); verify with pairs at that height, or "
            "calibrate at two or more heights (model 'multiheight')")
    return None


def _residuals(cal: Calibration, pairs: PointPairs, z: np.ndarray | None) -> np.ndarray:
    """Mapped minus actual (N, 3).  Fresh pairs at their own tool angles: the position the
    calibration would command at that angle (with a tool offset) against the robot's point; a
    one-angle calibration refuses others."""
    try:
        with np.errstate(all="ignore"):
            mapped = cal.map(pairs.uv, z, rz=pairs.rz)
    except MappingError as exc:       # a tool angle it cannot command, a pixel beyond the model's domain
        raise exc.named(pairs.where) from None
    if not np.isfinite(mapped).all():
        i = int(np.argwhere(~np.isfinite(mapped))[0, 0])
        raise MappingError(f"{pairs.where(i)}: the pixel maps to a position that is not finite "
                           "(the calibration is singular there)")
    return mapped - pairs.xyz


def _input_warnings(cal: Calibration, pairs: PointPairs, inside: np.ndarray) -> list[str]:
    """Fresh pixels outside the calibrated area, and calibration pairs given as fresh ones."""
    warnings: list[str] = []
    n_out = int(np.sum(~inside))
    if n_out:
        warnings.append(f"{n_out} of {len(pairs)} fresh pixels are outside the calibrated area (the convex hull "
                        "of the calibration pixels); their errors measure an extrapolation")
    own = {tuple(row) for row in np.column_stack([cal.pairs.uv, cal.pairs.xyz]).tolist()}
    n_own = sum(tuple(row) in own for row in np.column_stack([pairs.uv, pairs.xyz]).tolist())
    if n_own:
        warnings.append(f"{n_own} of {len(pairs)} pairs are the calibration's own pairs, not fresh ones: "
                        "their errors are fit errors, smaller than the error on new points")
    return warnings


def verify(cal: Calibration, pairs: PointPairs, tolerance: float | None = None,
           calibration_file: str | None = None) -> Verification:
    """Measure ``cal`` on fresh pairs and compare with what it predicts.

    Parameters
    ----------
    cal : Calibration
        The calibration to check; it is not changed.
    pairs : PointPairs
        Fresh pairs (not used in the fit), in the calibration's units; at its
        working height for a single-height model, inside its heights otherwise.
    tolerance : float, optional
        rms error allowed, robot units.  Default: :data:`DEFAULT_FACTOR` times
        the expected rms error of these pairs (:mod:`.statistics`), at least
        :data:`FLOOR_FRACTION` of the calibration's x-y span.
    calibration_file : str, optional
        The calibration's file name, kept in the record.

    Returns
    -------
    Verification

    Raises
    ------
    InputError
        Pairs in other units, a bad tolerance, no tolerance and no noise estimate.
    MappingError
        Pairs at a height the calibration does not map.
    """
    if not isinstance(cal, Calibration):
        raise InputError("`cal` must be a Calibration (use eyetohand.Calibration.load)")
    check_pairs(pairs)
    if pairs.units != cal.units:
        raise InputError(f"{pairs.source}: the pairs are in {pairs.units} but the calibration is in {cal.units}; "
                         f"give the pairs in {cal.units}")
    tolerance = _checked_tolerance(tolerance, cal.units)

    z = _heights(cal, pairs)
    uv = pairs.uv
    res = _residuals(cal, pairs, z)
    zz = cal.model.heights_for(z, len(pairs))
    inside = cal.inside(uv)
    warnings = _input_warnings(cal, pairs, inside)
    exp = expectation(cal, uv, z, zz)
    if tolerance is None:
        tolerance, rule, few = default_tolerance(cal, exp, len(pairs))
        warnings += few
    else:
        rule = "given"
    pattern = diagnose(cal, uv, zz, res[:, :2], exp.sigma, exp.dof, exp.map_cov, expected=exp.expected,
                       ids=list(pairs.ids))
    rms = residual_metrics(res)["rms"]
    key = {"key": calibration_key(cal), "created": cal.created, "model": cal.model.kind,
           "hull": np.asarray(cal.diagnostics.get("hull") or [], dtype=float).reshape(-1, 2).tolist()}
    if calibration_file is not None:
        key["file"] = str(calibration_file)
    return Verification(
        calibration=key, verified=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        source=pairs.source, units=cal.units, ids=list(pairs.ids), uv=uv.copy(), xyz=pairs.xyz.copy(),
        residuals=res, duv=cal.model.pixel_shifts(uv, zz, res), predicted=exp.predicted, expected=exp.expected,
        inside=inside, noise_sigma=exp.sigma, dof=exp.dof, expected_rms=exp.expected_rms,
        tolerance=float(tolerance), tolerance_rule=rule, passed=bool(rms <= tolerance), pattern=pattern,
        warnings=warnings)


__all__ = ["verify"]
