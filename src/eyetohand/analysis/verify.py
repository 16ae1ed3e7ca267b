"""Does yesterday's calibration still hold?  Verification on fresh pairs, drift history, update.

A camera gets bumped, a lens refocused, a robot re-mastered.  :func:`verify`
measures the error of a calibration on *fresh* pairs (pairs that took no part
in the fit), compares it with the error the calibration itself predicts at
those pixels, gives a verdict against a tolerance and says what the pattern of
the errors suggests.  A verification never changes the calibration;
:func:`update_calibration` refits with the old and the new pairs when asked,
and :func:`map_change` says how much the map moved.

What a fresh pair's error is expected to be
-------------------------------------------
The residual of a fresh pair (mapped minus actual, robot units) has two
independent parts:

* the fresh pair's own noise (detection of its pixel, the robot's
  repeatability when it was recorded): the same process as the calibration
  pairs, so ``sigma`` per coordinate, ``sigma`` being the calibration's noise
  estimate (:func:`eyetohand.fitting.uncertainty.fit_uncertainty`, the
  ``noise_sigma`` of the file); radial mean square ``2 sigma^2``;
* the error of the fitted map at that pixel, whose radial 1-sigma size is
  the calibration's predicted error ``p`` there
  (:meth:`~eyetohand.fitting.uncertainty.FitUncertainty.predicted_error`).

So the expected rms length of a fresh residual at a pixel is
``e = sqrt(2 sigma^2 + p^2)`` and over the fresh pairs
``expected_rms = sqrt(mean(e^2))``.  Because ``sigma`` is estimated from the
calibration's residuals, it also carries the model's misfit (bias) on the
calibration pairs, on average.

Verdict
-------
The verification **passes** when the rms error over the fresh pairs is at
most the tolerance.  The default tolerance is :data:`DEFAULT_FACTOR` (2) times
``expected_rms``, and never below :data:`FLOOR_FRACTION` (1e-6) of the x-y
span of the calibration's robot points (a numerical floor, for calibrations
from noise-free data).  Under the noise model above ``rms^2 / expected_rms^2``
is about ``chi^2_{2n} / 2n``, so a calibration that still holds fails the
default tolerance with probability below 2 % for one fresh pair and below
1e-4 for four or more; a change is caught when it adds about ``sqrt(3) =
1.7`` times ``expected_rms`` to the error.  The max error is reported beside
it; it is not part of the verdict (one bad detection would decide it).

Pattern
-------
The residual vectors ``r_i`` (x, y) are fitted, by generalised least squares,
with a field of drift modes in robot coordinates around the centre ``c`` of
the calibrated area (the centre of the bounding box of the calibration
pixels, mapped), ``q_i = map(uv_i) - map(c_uv)``, ``rho`` the largest
distance of the calibrated area's corners (hull vertices) from ``c``::

    r_i = t + theta * R90 q_i + s * q_i + k * (|q_i| / rho)^2 q_i

``t`` is a uniform shift (the camera or the robot moved), ``theta`` a
rotation (radians, counter-clockwise in the robot's x-y plane), ``s`` a
scale change (the working height or the camera distance changed) and ``k``
a growth toward the edges (lens distortion or focus).  The covariance of the
residuals is ``sigma^2 I + G C G^T`` (``G`` the Jacobian of the mapped points
w.r.t. the calibration's parameters, ``C`` their covariance): the map's own
error is one smooth field shared by all fresh points, so it is not mistaken
for a drift when there are many of them.  With fewer than 4 fresh pairs only
``t, theta, s`` (3 pairs) or ``t`` (1-2 pairs) are fitted.

The tests, each at level :data:`ALPHA` (1e-3), with ``sigma`` estimated
from the calibration's ``dof`` degrees of freedom:

* shift: ``t^T cov(t)^-1 t / 2`` against ``F(2, dof)``;
* rotation, scale, radial growth: ``(b / se(b))^2`` against ``F(1, dof)``;
* scatter: the generalised chi-square of the residuals about the fitted
  field per degree of freedom, against ``F(2n - terms, dof)``.

The diagnosis names the significant terms, the one explaining most of the
error first (rms over the fresh pairs of its part of the field); when no term
is significant but the scatter is, "scattered points (detections)"; when
nothing is, the errors are what the calibration predicts.  Each term's size
is given as the displacement it causes at the edge of the calibrated area.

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

import io as _io
import textwrap
import dataclasses
import datetime as _dt
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.calibrate import calibrate
from ..calibration.record import Calibration, residual_metrics
from ..core.errors import InputError, MappingError
from ..core.io import atomic_write_text, jsonable, read_input_text
from ..data.pairs import PointPairs, pairs_from_arrays
from .report import nice_number
from ..fitting.uncertainty import fit_uncertainty, image_grid, jacobian
from ..optimize import get_optimizer

#: default tolerance = DEFAULT_FACTOR x the expected rms error of the fresh pairs
DEFAULT_FACTOR = 2.0
#: the default tolerance is at least FLOOR_FRACTION of the x-y span of the calibration's robot points
FLOOR_FRACTION = 1e-6
#: level of every significance test of the pattern diagnosis
ALPHA = 1e-3

SCHEMA = "eyetohand.verification"
SCHEMA_VERSION = 1

#: term -> what it suggests (the diagnosis' words)
MEANING = {
    "shift": "uniform shift: the camera or the robot moved",
    "rotation": "rotation: the camera or the robot turned",
    "scale": "scale change (working height changed?)",
    "radial": "growth toward the edges (lens or focus)",
    "scatter": "scattered points (detections)",
    "none": "no pattern: the errors are what the calibration predicts",
    "untested": "not tested (the calibration has no noise estimate)",
}


# --------------------------------------------------------------------------- records

@dataclass
class Term:
    """One fitted drift mode of the residual field.

    Attributes
    ----------
    name : str
        ``shift``, ``rotation``, ``scale`` or ``radial``.
    value : list of float
        ``[tx, ty]`` (robot units) for the shift; ``[theta]`` (radians) for the
        rotation; ``[s]`` (relative) for the scale; ``[k]`` (relative, at the
        edge of the calibrated area) for the radial growth.
    edge : float
        Displacement the term causes at the edge of the calibrated area, robot units.
    rms : float
        rms over the fresh pairs of the term's part of the fitted field, robot units.
    stat : float
        The test statistic (F value, see the module docstring).
    p : float
        Its p-value.
    significant : bool
        ``p < ALPHA``.
    """

    name: str
    value: list[float]
    edge: float
    rms: float
    stat: float
    p: float
    significant: bool

    def describe(self, units: str) -> str:
        """The term in words, with its size and direction."""
        if self.name == "shift":
            tx, ty = self.value
            what = f"{math.hypot(tx, ty):.3g} {units} (dx {tx:+.3g}, dy {ty:+.3g})"
        elif self.name == "rotation":
            what = f"{math.degrees(self.value[0]):+.3g} deg ({self.edge:.3g} {units} at the edge)"
        elif self.name == "scale":
            s = self.value[0]
            what = (f"{s * 100:+.3g} % ({self.edge:.3g} {units} at the edge; the target looks "
                    f"{'larger' if s > 0 else 'smaller'} than at calibration)")
        else:
            what = f"{math.copysign(self.edge, self.value[0]):+.3g} {units} at the edge"
        return f"{MEANING[self.name]}, {what}"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": [float(v) for v in self.value], "edge": float(self.edge),
                "rms": float(self.rms), "stat": float(self.stat), "p": float(self.p),
                "significant": bool(self.significant)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Term":
        f = lambda v: float("nan") if v is None else float(v)          # noqa: E731  (JSON null: not tested)
        return cls(str(d["name"]), [float(v) for v in d["value"]], f(d["edge"]), f(d["rms"]),
                   f(d["stat"]), f(d["p"]), bool(d["significant"]))


@dataclass
class Pattern:
    """What the residual field suggests (the module docstring says how it is tested).

    Attributes
    ----------
    kind : str
        The main finding: a key of :data:`MEANING`.
    findings : list of str
        Every significant finding, the main one first (keys of :data:`MEANING`).
    text : str
        The diagnosis in words.
    terms : list of Term
        Every fitted term.
    scatter : float or None
        rms of the residuals about the fitted field relative to their expected
        size (1 when the points scatter as the noise predicts); None when not tested.
    scatter_p : float or None
        p-value of the scatter test.
    centre_uv : (2,) list
        The pixel the rotation, scale and radial terms are taken about.
    radius : float
        Distance (robot units) from that centre to the edge of the calibrated area.
    suspects : list of str
        Ids of the pairs far off the fitted pattern (see :func:`diagnose`), worst first.
    """

    kind: str
    findings: list[str]
    text: str
    terms: list[Term]
    scatter: float | None
    scatter_p: float | None
    centre_uv: list[float]
    radius: float
    suspects: list[str] = field(default_factory=list)

    def term(self, name: str) -> Term | None:
        return next((t for t in self.terms if t.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "findings": list(self.findings), "text": self.text,
                "terms": [t.to_dict() for t in self.terms],
                "scatter": None if self.scatter is None else float(self.scatter),
                "scatter_p": None if self.scatter_p is None else float(self.scatter_p),
                "centre_uv": [float(c) for c in self.centre_uv], "radius": float(self.radius),
                "suspects": list(self.suspects)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Pattern":
        return cls(str(d["kind"]), [str(f) for f in d["findings"]], str(d["text"]),
                   [Term.from_dict(t) for t in d["terms"]],
                   None if d.get("scatter") is None else float(d["scatter"]),
                   None if d.get("scatter_p") is None else float(d["scatter_p"]),
                   [float(c) for c in d["centre_uv"]], float(d["radius"]),
                   [str(s) for s in d.get("suspects", [])])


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
        return (f"{self.verdict.upper()}: rms {self.rms:.4g} {u} {op} tolerance {self.tolerance:.4g} {u} "
                f"(max {self.max:.4g} {u}, {self.n} pairs); {self.pattern.text}")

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
                v = p.get(key)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e300:
                    raise InputError(f"{source}: points[{i}].{key} must be a finite number; got {v!r:.40}")
        for key in ("rms", "max", "tolerance"):
            v = d.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e300:
                raise InputError(f"{source}: {key!r} must be a finite number; got {v!r:.40}")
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


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# --------------------------------------------------------------------------- identity

def calibration_key(cal: Calibration) -> str:
    """A short identity of a calibration: the first 16 hex digits of the SHA-256 of its model
    kind, parameters and creation time (the same for the file and every copy of it)."""
    blob = json.dumps({"kind": cal.model.kind, "params": [float(p) for p in cal.model.params],
                       "created": cal.created}, sort_keys=True)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()[:16]


# --------------------------------------------------------------------------- verification

def _span(cal: Calibration) -> float:
    xy = cal.pairs.xyz[:, :2]
    return float(np.ptp(xy, axis=0).max()) if len(xy) else 1.0


def _heights(cal: Calibration, pairs: PointPairs) -> np.ndarray | None:
    """The z to map the fresh pairs at: None (the working height) for a single-height model,
    after checking that they are at it; their own z for a multi-height model."""
    model = cal.model
    if model.multi_height:
        model.heights_for(pairs.z, len(pairs))          # MappingError outside the calibrated heights
        return pairs.z
    z0 = float(model.state.get("z0", 0.0))
    # the conventions' rule for "one height" (a robot that reports z with repeatability noise)
    tol = max(float(model.state.get("z_tol", 0.0)), 1e-3 * _span(cal))
    bad = np.abs(pairs.z - z0) > tol
    if bad.any():
        i = int(np.argmax(bad))
        raise MappingError(
            f"{pairs.where(i)}: z = {pairs.z[i]:g} but this calibration holds at its working height "
            f"z = {z0:g} only (within {tol:.2g} {cal.units}); verify with pairs at that height, or "
            "calibrate at two or more heights (model 'multiheight')")
    return None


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
        the expected rms error of these pairs (module docstring), at least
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
    if not isinstance(pairs, PointPairs):
        raise InputError("`pairs` must be PointPairs (use eyetohand.load_pairs or pairs_from_arrays)")
    if pairs.units != cal.units:
        raise InputError(f"{pairs.source}: the pairs are in {pairs.units} but the calibration is in {cal.units}; "
                         f"give the pairs in {cal.units}")
    if tolerance is not None:
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.integer, np.floating)) \
                or not math.isfinite(tolerance) or tolerance <= 0:
            raise InputError(f"the tolerance must be a positive number of {cal.units}; got {tolerance!r}")
        tolerance = float(tolerance)

    z = _heights(cal, pairs)
    uv = pairs.uv
    # fresh pairs at their own tool angles: compare the position the calibration would command at
    # that angle (with a tool offset) with the robot's point; a one-angle calibration refuses others
    try:
        with np.errstate(all="ignore"):
            mapped = cal.map(uv, z, rz=pairs.rz)
    except MappingError as exc:       # a tool angle it cannot command, a pixel beyond the model's domain
        raise exc.named(pairs.where) from None
    if not np.isfinite(mapped).all():
        i = int(np.argwhere(~np.isfinite(mapped))[0, 0])
        raise MappingError(f"{pairs.where(i)}: the pixel maps to a position that is not finite "
                           "(the calibration is singular there)")
    res = mapped - pairs.xyz
    zz = cal.model.heights_for(z, len(pairs))
    inside = cal.inside(uv)
    warnings: list[str] = []
    n_out = int(np.sum(~inside))
    if n_out:
        warnings.append(f"{n_out} of {len(pairs)} fresh pixels are outside the calibrated area (the convex hull "
                        "of the calibration pixels); their errors measure an extrapolation")

    own = {tuple(row) for row in np.column_stack([cal.pairs.uv, cal.pairs.xyz]).tolist()}
    n_own = sum(tuple(row) in own for row in np.column_stack([uv, pairs.xyz]).tolist())
    if n_own:
        warnings.append(f"{n_own} of {len(pairs)} pairs are the calibration's own pairs, not fresh ones: "
                        "their errors are fit errors, smaller than the error on new points")

    # what the calibration predicts
    unc = fit_uncertainty(cal.model, cal.fitted_pairs())
    has_noise = bool(np.isfinite(unc.sigma)) and unc.dof > 0
    span = _span(cal)
    floor = FLOOR_FRACTION * span
    if has_noise:
        sigma = float(unc.sigma)
        pred = unc.predicted_error(uv, z)
        expected = np.sqrt(2 * sigma ** 2 + pred ** 2)
        expected_rms = float(np.sqrt(np.mean(expected ** 2)))
        G = jacobian(unc.model, uv, zz, unc.steps)[:, unc.components, :].reshape(2 * len(uv), -1)
    else:
        sigma, pred, expected, expected_rms, G = None, np.full(len(uv), np.nan), np.full(len(uv), np.nan), None, None
    if cal.model.smoother:
        # a residual-corrected model (a smoother): no parameter covariance to propagate; its
        # expected error on new points (held-out pairs, their noise included) is what a fresh pair
        # should show
        has_noise = False
        sigma, pred, G = None, np.full(len(uv), np.nan), None
        expected_rms = cal.expected_error().rms
        expected = np.full(len(uv), np.nan if expected_rms is None else expected_rms)
    if tolerance is None:
        if expected_rms is None and cal.model.smoother:
            raise InputError("the calibration (a residual-corrected model) holds no held-out error estimate, so "
                             "there is no default tolerance; give one")
        if expected_rms is None:
            raise InputError(f"the calibration has no noise estimate ({len(cal.fitted_pairs())} pairs for a "
                             f"{cal.model.n_params}-parameter {cal.model.kind} model leave no degrees of freedom), "
                             "so there is no default tolerance; give one")
        tolerance = max(DEFAULT_FACTOR * expected_rms, floor)
        rule = (f"default: {DEFAULT_FACTOR:g} x the expected rms {expected_rms:.3g} {cal.units}"
                if tolerance > floor else f"default: the floor {FLOOR_FRACTION:g} of the calibrated span")
        if len(pairs) < 4:
            from scipy import stats
            p_false = float(stats.chi2.sf(2 * len(pairs) * DEFAULT_FACTOR ** 2, 2 * len(pairs)))
            warnings.append(f"only {len(pairs)} fresh pair{'s' if len(pairs) > 1 else ''}: a calibration that still "
                            f"holds fails the default tolerance with probability {p_false:.1g}, and the pattern "
                            "cannot be told apart; use 4 or more pairs spread over the area")
    else:
        rule = "given"

    pattern = diagnose(cal, uv, zz, res[:, :2], sigma, unc.dof if has_noise else None,
                       None if G is None else (G, unc.cov), expected=expected, ids=list(pairs.ids))
    rms = residual_metrics(res)["rms"]
    key = {"key": calibration_key(cal), "created": cal.created, "model": cal.model.kind,
           "hull": np.asarray(cal.diagnostics.get("hull") or [], dtype=float).reshape(-1, 2).tolist()}
    if calibration_file is not None:
        key["file"] = str(calibration_file)
    return Verification(
        calibration=key, verified=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        source=pairs.source, units=cal.units, ids=list(pairs.ids), uv=uv.copy(), xyz=pairs.xyz.copy(),
        residuals=res, duv=_pixel_shifts(cal, uv, zz, res), predicted=pred, expected=expected, inside=inside,
        noise_sigma=sigma, dof=int(unc.dof) if has_noise else None, expected_rms=expected_rms,
        tolerance=float(tolerance), tolerance_rule=rule, passed=bool(rms <= tolerance), pattern=pattern,
        warnings=warnings)


def _pixel_shifts(cal: Calibration, uv: np.ndarray, z: np.ndarray, res: np.ndarray) -> np.ndarray:
    """Residuals (N, 3) at fresh pixels as pixel shifts (N, 2) (:meth:`Model.pixel_shifts`)."""
    return cal.model.pixel_shifts(uv, z, res)


# --------------------------------------------------------------------------- pattern

def field_frame(cal: Calibration, uv: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The frame of the drift modes: centre pixel ``c_uv`` (2,), ``q`` (N, 2) (the mapped fresh
    pixels minus the mapped centre, robot x-y, at each pixel's height) and ``rho`` (the largest
    distance of the calibrated area's hull vertices from the mapped centre)."""
    fp = cal.fitted_pairs()
    lo, hi = fp.uv.min(axis=0), fp.uv.max(axis=0)
    c_uv = 0.5 * (lo + hi)
    with np.errstate(all="ignore"):
        q = cal.model.forward(cal.model.params, uv, z)[:, :2] - \
            cal.model.forward(cal.model.params, np.repeat(c_uv[None], len(uv), 0), z)[:, :2]
        hull = np.asarray(cal.diagnostics.get("hull") or fp.uv, dtype=float).reshape(-1, 2)
        zh = np.full(len(hull), float(np.mean(z)))
        hv = cal.model.forward(cal.model.params, hull, zh)[:, :2] - \
            cal.model.forward(cal.model.params, c_uv[None], zh[:1])[:, :2]
    rho = float(np.max(np.linalg.norm(hv, axis=1)))
    if not (np.isfinite(rho) and rho > 0):
        rho = max(float(np.max(np.linalg.norm(q, axis=1), initial=0.0)), _span(cal), 1e-300)
    return c_uv, q, rho


def _design(q: np.ndarray, rho: float, names: list[str]) -> np.ndarray:
    """(2N, P) design of the drift modes ``names`` at points ``q`` (N, 2), rows x0, y0, x1, y1, ..."""
    n = len(q)
    cols = []
    for name in names:
        if name == "shift":
            cx = np.zeros((n, 2, 2))
            cx[:, 0, 0] = 1.0
            cx[:, 1, 1] = 1.0
            cols += [cx[:, :, 0].ravel(), cx[:, :, 1].ravel()]
        elif name == "rotation":
            cols.append(np.column_stack([-q[:, 1], q[:, 0]]).ravel())
        elif name == "scale":
            cols.append(q.ravel())
        elif name == "radial":
            cols.append((q * (np.sum(q * q, axis=1, keepdims=True) / rho ** 2)).ravel())
    return np.column_stack(cols)


def _terms_for(n: int) -> list[str]:
    # enough components left over to tell a term from the noise
    if n >= 4:
        return ["shift", "rotation", "scale", "radial"]
    if n == 3:
        return ["shift", "rotation", "scale"]
    return ["shift"]


def diagnose(cal: Calibration, uv: np.ndarray, z: np.ndarray, r: np.ndarray, sigma: float | None,
             dof: int | None, map_cov: tuple[np.ndarray, np.ndarray] | None,
             expected: np.ndarray | None = None, ids: list[str] | None = None) -> Pattern:
    """Fit the drift modes to the residuals ``r`` (N, 2) at pixels ``uv`` (N, 2), heights ``z`` (N,),
    and test them (module docstring).

    ``sigma`` and ``dof`` are the calibration's noise and its degrees of freedom, ``map_cov``
    ``(G, C)``: the (2N, D) Jacobian of the mapped points and the parameter covariance; without
    them (no noise estimate) every term is fitted by ordinary least squares and none is tested.
    ``expected`` (N,) is each pair's expected error and ``ids`` their names: a pair whose error
    about the fitted field exceeds ``sqrt(ln(N / ALPHA))`` times its expected error (the
    Rayleigh tail, ``P = exp(-t^2)``, at level ALPHA over the N pairs) is named as far off.
    """
    from scipy import stats

    n = len(uv)
    c_uv, q, rho = field_frame(cal, uv, z)
    r = np.asarray(r, dtype=float).ravel()                      # x0, y0, x1, y1, ...
    tested = sigma is not None and dof is not None and map_cov is not None
    if tested:
        s2 = max(sigma, 1e-9 * _span(cal)) ** 2                 # noise-free data: keep the covariance invertible
        G, C = map_cov
        # Sigma = s2 I + G C G^T = s2 (I + M M^T), M = G L / sigma with C = L L^T (C may be singular)
        w, V = np.linalg.eigh(0.5 * (C + C.T))
        keep = w > max(w.max(initial=0.0), 0.0) * 1e-12
        M = (G @ (V[:, keep] * np.sqrt(w[keep]))) / math.sqrt(s2)
        K = np.linalg.inv(np.eye(M.shape[1]) + M.T @ M)

        def sinv(X: np.ndarray) -> np.ndarray:                  # Sigma^-1 X (Woodbury)
            return (X - M @ (K @ (M.T @ X))) / s2
    else:
        def sinv(X: np.ndarray) -> np.ndarray:
            return X
    r_w = sinv(r)
    r_chi2 = float(r @ r_w)

    def fit(names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """GLS fit of the terms ``names``: design (2N, P), values (P,), their covariance, chi2 left."""
        if not names:
            return np.zeros((2 * n, 0)), np.zeros(0), np.zeros((0, 0)), r_chi2
        A = _design(q, rho, names)
        sc = np.maximum(np.linalg.norm(A, axis=0), 1e-300)     # drift modes in units of the area
        As = A / sc
        Ninv = np.linalg.pinv(As.T @ sinv(As))
        bs = Ninv @ (As.T @ r_w)
        return A, bs / sc, Ninv / np.outer(sc, sc), max(r_chi2 - float(bs @ (As.T @ r_w)), 0.0)

    def identifiable(names: list[str]) -> bool:
        A = _design(q, rho, names)
        As = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        ev = np.linalg.eigvalsh(As.T @ sinv(As))
        return bool(ev[0] > 1e-10 * ev[-1])

    names = _terms_for(n)
    while len(names) > 1 and not identifiable(names):     # collinear or coincident pixels
        names = names[:-1]
    width = {nm: 2 if nm == "shift" else 1 for nm in names}

    # scatter: the residuals about the fullest field against the noise
    _, _, _, chi2_full = fit(names)
    dof_full = 2 * n - sum(width.values())
    scatter = scatter_p = None
    if tested and dof_full > 0:
        scatter = float(math.sqrt(chi2_full / dof_full))
        scatter_p = float(stats.f.sf(chi2_full / dof_full, dof_full, dof))
    scattered = scatter_p is not None and scatter_p < ALPHA
    # points that scatter more than the noise predicts make every term look significant: then the
    # terms are tested against the scatter seen (its square as the variance factor, dof_full dof)
    inflate = scatter ** 2 if scattered and scatter > 1 else 1.0
    dof_t = dof_full if inflate > 1 else dof

    def test(base: list[str], name: str) -> tuple[float, float]:
        """F statistic and p-value of adding ``name`` to the terms ``base``."""
        drop = fit(base)[3] - fit(base + [name])[3]
        stat = drop / width[name] / inflate
        return float(stat), float(stats.f.sf(stat, width[name], dof_t)) if dof_t and dof_t > 0 else float("nan")

    # forward selection: add the term that explains most while it is significant (correlated
    # modes, scale and radial growth, are then not both credited with one change)
    chosen: list[str] = []
    if tested:
        while True:
            cands = [(test(chosen, nm), nm) for nm in names if nm not in chosen]
            if not cands:
                break
            (stat, p), best = min(cands, key=lambda c: (c[0][1], -c[0][0]))
            if not p < ALPHA:
                break
            chosen.append(best)
    order = [nm for nm in names if nm in chosen]
    A, b, _, _ = fit(order if tested else names)
    shown = order if tested else names

    terms: list[Term] = []
    for name in names:
        if name in shown:                       # its value in the final field
            j = sum(width[nm] for nm in shown[:shown.index(name)])
            Ak, bk = A[:, j:j + width[name]], b[j:j + width[name]]
            rest = [nm for nm in order if nm != name]
        else:                                   # its value were it added to the final field
            ext = order + [name]
            Ae, be, _, _ = fit(ext)
            j = sum(width[nm] for nm in order)
            Ak, bk = Ae[:, j:], be[j:]
            rest = order
        stat, p = test(rest, name) if tested else (float("nan"), float("nan"))
        part = (Ak @ bk).reshape(-1, 2)
        edge = float(np.hypot(*bk)) if name == "shift" else float(abs(bk[0]) * rho)
        terms.append(Term(name, [float(v) for v in bk], edge, float(np.sqrt(np.mean(np.sum(part ** 2, axis=1)))),
                          stat, p, name in chosen))

    suspects: list[str] = []
    if tested and expected is not None:
        left = np.linalg.norm((r - A @ b).reshape(-1, 2), axis=1) if A.shape[1] else np.linalg.norm(r.reshape(-1, 2), axis=1)
        ratio = left / np.maximum(expected, 1e-300)
        far = np.flatnonzero(ratio > math.sqrt(math.log(n / ALPHA)))
        far = far[np.argsort(-ratio[far])]
        names_ = ids if ids is not None else [str(i) for i in range(n)]
        suspects = [names_[i] for i in far]

    units = cal.units
    if not tested:
        kind, findings = "untested", []
        text = f"{MEANING['untested']}; fitted at the edge: " + ", ".join(f"{t.name} {t.edge:.3g} {units}" for t in terms)
    else:
        sig = sorted((t for t in terms if t.significant), key=lambda t: -t.rms)
        findings = [t.name for t in sig] + (["scatter"] if scattered else [])
        if not findings:
            kind, text = "none", MEANING["none"]
        else:
            kind = findings[0]
            parts = [t.describe(units) for t in sig]
            if scattered:
                parts.append(f"{MEANING['scatter']}: {scatter:.2g} x the expected noise about the fitted pattern")
            text = "; ".join(parts)
        if suspects:
            shown_ids = ", ".join(suspects[:8]) + (f" and {len(suspects) - 8} more" if len(suspects) > 8 else "")
            text += (f"; {len(suspects)} pair{'s' if len(suspects) > 1 else ''} far off "
                     f"(over {math.sqrt(math.log(n / ALPHA)):.2g} x the expected error): {shown_ids}")
    return Pattern(kind, findings, text, terms, scatter, scatter_p, [float(c) for c in c_uv], rho, suspects)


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


# --------------------------------------------------------------------------- update

@dataclass
class MapChange:
    """How much the map moved between two calibrations, over a pixel grid.

    Attributes
    ----------
    rms, max : float
        Of ``|new map - old map|`` (x, y, z) over the grid, robot units.
    n : int
        Grid pixels (inside the area).
    at_uv : (2,) list
        Where the largest move is.
    area : str
        What the grid covers.
    """

    rms: float
    max: float
    n: int
    at_uv: list[float]
    area: str

    def to_dict(self) -> dict[str, Any]:
        return {"rms": self.rms, "max": self.max, "n": self.n, "at_uv": list(self.at_uv), "area": self.area}


def map_change(old: Calibration, new: Calibration, shape: tuple[int, int] = (40, 40)) -> MapChange:
    """``|new.map - old.map|`` over a pixel grid on the old calibration's calibrated area (the
    convex hull of its calibration pixels: where the old map held), at its working height,
    or at the lowest, mean and highest height of its pairs for a multi-height model."""
    U, V = image_grid(old.fitted_pairs(), shape=shape, margin=0.0)
    uv = np.column_stack([U.ravel(), V.ravel()])
    uv = uv[old.inside(uv)]
    hull = np.asarray(old.diagnostics.get("hull") or old.fitted_pairs().uv, dtype=float).reshape(-1, 2)
    uv = np.vstack([uv, hull])                      # its corners too
    if old.model.multi_height:
        z = old.fitted_pairs().z
        heights = sorted({float(z.min()), float(z.mean()), float(z.max())})
        d = np.concatenate([np.linalg.norm(new.map(uv, h) - old.map(uv, h), axis=1) for h in heights])
        where = np.tile(uv, (len(heights), 1))
        area = f"the old calibrated area at z = {', '.join(f'{h:g}' for h in heights)}"
    else:
        d = np.linalg.norm(new.map(uv) - old.map(uv), axis=1)
        where = uv
        area = "the old calibrated area"
    i = int(np.argmax(d))
    return MapChange(float(np.sqrt(np.mean(d ** 2))), float(d[i]), int(len(d)),
                     [float(where[i, 0]), float(where[i, 1])], area)


def merged_pairs(old: PointPairs, new: PointPairs) -> tuple[PointPairs, dict[str, str]]:
    """``old`` followed by ``new`` with unique ids: a new id already used becomes ``id-2``
    (``id-3``, ... when that is taken too), their tool angles ``rz`` kept (both have them or
    neither).  Returns the pairs and the renames (new id -> given id)."""
    if new.units != old.units:
        raise InputError(f"{new.source}: the new pairs are in {new.units} but the calibration is in {old.units}; "
                         f"give them in {old.units}")
    if (old.rz is None) != (new.rz is None):
        raise InputError(f"{new.source}: the calibration's pairs {'have no' if old.rz is None else 'have'} tool "
                         f"angles (column rz) but the new pairs {'do' if old.rz is None else 'do not'}; give rz "
                         "for both or for neither")
    used = set(old.ids)
    ids, renamed = [], {}
    for s in new.ids:
        t, k = s, 2
        while t in used:
            t, k = f"{s}-{k}", k + 1
        used.add(t)
        ids.append(t)
        if t != s:
            renamed[t] = s
    merged = pairs_from_arrays(np.vstack([old.uv, new.uv]), np.vstack([old.xyz, new.xyz]),
                               ids=list(old.ids) + ids, units=old.units,
                               source=f"{old.source} and {new.source}",
                               rz=None if old.rz is None else np.concatenate([old.rz, new.rz]))
    return merged, renamed


def update_calibration(cal: Calibration, new_pairs: PointPairs, seed: int | None = None
                       ) -> tuple[Calibration, MapChange, dict[str, str]]:
    """Refit ``cal`` with its own pairs and ``new_pairs``: the same model kind, optimizer,
    settings, seed, outlier mode and declared on-axis target as ``cal`` (its file says which),
    rejected outliers included (the outlier search runs again on all pairs).

    Returns the new calibration, how much the map moved (:func:`map_change`) and the
    renamed new ids (:func:`merged_pairs`).  ``cal`` is not changed.
    """
    if not isinstance(new_pairs, PointPairs):
        raise InputError("`new_pairs` must be PointPairs (use eyetohand.load_pairs)")
    if not cal.model.multi_height:
        z0 = float(cal.model.state.get("z0", 0.0))
        tol = max(float(cal.model.state.get("z_tol", 0.0)), 1e-3 * _span(cal))
        bad = np.abs(new_pairs.z - z0) > tol
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{new_pairs.where(i)}: z = {new_pairs.z[i]:g} but the calibration's pairs are at "
                             f"z = {z0:g} (model {cal.model.kind} fits one height); give pairs at that height "
                             "or calibrate anew at several heights (model 'multiheight')")
    merged, renamed = merged_pairs(cal.pairs, new_pairs)
    # the camera's image size: the new pairs', else the one the calibration's model kept
    size = new_pairs.image_size or cal.model.state.get("image_size")
    if size is not None:
        merged = merged.with_image_size(tuple(size))
    opt = cal.optimizer
    # the settings as run, without what the optimizer derived (lsq records its `method`)
    known = {f.name for f in dataclasses.fields(get_optimizer(opt.name or "none").settings_cls)}
    settings = {k: v for k, v in (opt.settings or {}).items() if k in known} or None
    outliers = cal.outliers.mode if cal.outliers is not None else "none"
    new = calibrate(merged, model=cal.model.kind, optimizer=opt.name or "none",
                    seed=opt.seed if seed is None else seed, settings=settings, outliers=outliers,
                    target_on_axis=cal.target_on_axis)
    return new, map_change(cal, new), renamed


# --------------------------------------------------------------------------- figures

def plot_verification(v: Verification) -> bytes:
    """PNG: the fresh residuals over the image (as pixel shifts, magnified, with the fitted
    pattern) and every pair's error beside its expected size and the tolerance."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    u = v.units
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.4), gridspec_kw={"width_ratios": [1.15, 1]})
    uv, d = v.uv, v.duv
    ok = np.all(np.isfinite(d), axis=1)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = float(max(np.max(hi - lo), 1.0))
    big = float(np.max(np.linalg.norm(d[ok], axis=1), initial=0.0))
    scale = 0.12 * span / big if big > 0 else 1.0
    colours = np.where(v.inside, "tab:blue", "tab:purple")
    ax.scatter(uv[:, 0], uv[:, 1], s=10, c="k", zorder=3)
    q = ax.quiver(uv[ok, 0], uv[ok, 1], d[ok, 0] * scale, d[ok, 1] * scale, angles="xy", scale_units="xy",
                  scale=1, color=list(colours[ok]), width=0.004, zorder=4)
    if big > 0:
        err_per_px = float(np.median(v.errors[ok] / np.maximum(np.linalg.norm(d[ok], axis=1), 1e-300)))
        key = nice_number(0.5 * big * err_per_px)
        ax.quiverkey(q, X=0.70, Y=1.03, U=key / err_per_px * scale, coordinates="axes", labelpos="E",
                     label=f"{key:g} {u} (magnified {scale:.3g}x)", fontproperties={"size": 9})
    ax.plot(*v.pattern.centre_uv, "+", color="tab:gray", ms=12, zorder=2)
    hull = np.asarray(v.calibration.get("hull") or [], dtype=float).reshape(-1, 2)
    if len(hull) >= 3:
        hv = np.vstack([hull, hull[:1]])
        ax.plot(hv[:, 0], hv[:, 1], "--", color="tab:gray", lw=1.0, label="calibrated area")
        lo, hi = np.minimum(lo, hull.min(axis=0)), np.maximum(hi, hull.max(axis=0))
        span = float(max(np.max(hi - lo), 1.0))
    if (~v.inside).any():
        ax.plot([], [], color="tab:purple", label="outside the calibrated area")
    if len(hull) >= 3 or (~v.inside).any():
        ax.legend(fontsize=8, loc="lower right")
    pad = 0.12 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(hi[1] + pad, lo[1] - pad)             # v down, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"fresh residuals ({v.n} pairs): rms {v.rms:.3g} {u}, max {v.max:.3g} {u}\n"
                 + _wrap(v.pattern.text, 70), fontsize=9, loc="left", pad=16)
    x = np.arange(v.n)
    bx.bar(x, v.errors, color=np.where(v.errors > v.tolerance, "tab:red", "tab:blue"), width=0.7,
           label="error (red: above the tolerance)")
    if np.isfinite(v.expected).any():
        bx.plot(x, v.expected, "k_", ms=14, mew=2, label="expected (1 sigma)")
    bx.axhline(v.tolerance, color="tab:red", ls="--", lw=1.2, label=f"tolerance (rms) {v.tolerance:.3g} {u}")
    bx.axhline(v.rms, color="tab:green", lw=1.2, label=f"rms {v.rms:.3g} {u}")
    bx.set_xticks(x)
    bx.set_xticklabels(v.ids, rotation=90 if v.n > 12 else 0, fontsize=7 if v.n > 12 else 9)
    bx.set_xlabel("fresh pair")
    bx.set_ylabel(f"error ({u})")
    bx.legend(fontsize=8, loc="best")
    bx.set_title(f"{v.verdict.upper()} (rms against the tolerance: {v.tolerance_rule})", fontsize=9, loc="left")
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def plot_history(records: list[Verification]) -> bytes:
    """PNG: rms and max error of every verification over time, with the tolerance; a
    vertical line where the calibration changes."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not records:
        raise InputError("the history is empty: nothing to plot")
    t = [_dt.datetime.fromisoformat(r.verified) for r in records]
    rms = np.array([r.rms for r in records])
    mx = np.array([r.max for r in records])
    tol = np.array([r.tolerance for r in records])
    passed = np.array([r.passed for r in records])
    u = records[-1].units
    fig, ax = plt.subplots(figsize=(9, 4.6))
    keys = [r.calibration.get("key") for r in records]
    # one line per calibration: a refit starts a new one
    starts = [0] + [i for i in range(1, len(records)) if keys[i] != keys[i - 1]] + [len(records)]
    for j, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
        ax.plot(t[a:b], rms[a:b], "-", color="tab:blue", lw=1.2, label="rms" if j == 0 else None)
        ax.plot(t[a:b], mx[a:b], ".-", color="tab:orange", lw=1.0, alpha=0.8, label="max" if j == 0 else None)
        ax.step(t[a:b], tol[a:b], where="post", color="tab:red", ls="--", lw=1.2, marker="_", ms=12,
                label="tolerance (on the rms)" if j == 0 else None)
        if a:
            ax.axvline(t[a], color="tab:gray", lw=0.8, ls=":")
    ax.scatter([ti for ti, p in zip(t, passed) if p], rms[passed], c="tab:blue", zorder=3, s=22, label="pass")
    ax.scatter([ti for ti, p in zip(t, passed) if not p], rms[~passed], c="tab:red", marker="x", zorder=3, s=40,
               label="fail")
    top = float(max(mx.max(), tol.max())) * 1.25
    for a in starts[1:-1]:
        ax.text(t[a], top, f" calibration {keys[a][:8]}", fontsize=7, color="tab:gray", va="top", rotation=90)
    ax.set_ylim(0, top)
    ax.set_ylabel(f"error on fresh pairs ({u})")
    ax.set_title(f"verification history: {len(records)} verifications, "
                 f"{len(set(keys))} calibration{'s' if len(set(keys)) > 1 else ''}", fontsize=10, loc="left")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.autofmt_xdate()
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _wrap(text: str, width: int) -> str:
    return "\n".join(textwrap.wrap(text, width)[:3])
