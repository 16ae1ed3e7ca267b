"""A calibration: a fitted model with everything it was computed from.

The file is self-describing (``docs/calibration-file.md``): model kind and
parameters, units, the input pairs, the optimizer with its settings and seed,
its fitness history, the metrics, the package version and a schema version.
Any diagnostic can be redone from the file alone.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..version import __version__
from ..core.errors import CalibrationFileError, DegenerateError, InputError, MappingError
from ..fitting.pipeline import FitCache, fit_model
from ..core.io import atomic_write_text, read_input_text
from ..models import MODELS, CorrectedModel, Model, get_model, model_from_dict
from ..optimize import OptimResult, Progress, get_optimizer
from ..data.pairs import PointPairs, pairs_from_records, load_json
from ..fitting.outliers import (
    OUTLIER_MODES,
    OutlierReport,
    calibrated_hull,
    conditioning_warnings,
    find_outliers,
    inside_hull,
)
from ..fitting.rotation import (
    ANGLE_TOL,
    ToolOffset,
    angle_groups,
    angle_refusal,
    other_angle,
    check_identifiable,
    estimate,
    initial_offset,
    reference_angle,
)
from ..fitting.choice import Selection, check_exportable, choose_model
from ..fitting.uncertainty import ExpectedError, cv_estimate, expected_error, describe as describe_uncertainty
from ..core.units import check_units
from ..core.formatting import format_lengths

SCHEMA = "eyetohand.calibration"
#: most pairs :func:`calibrate` takes (memory and time stay linear in the number of pairs below it)
MAX_PAIRS = 10_000
#: 2: the outlier report and the model selection at the top level, the optimizer's status;
#: files of version 1 (both inside ``diagnostics``, no status) still load
SCHEMA_VERSION = 2


def residual_metrics(residuals: np.ndarray) -> dict[str, float]:
    """rms, mean and max of the per-pair 2-norm of ``residuals`` (N, 3)."""
    e = np.linalg.norm(residuals, axis=1)
    return {
        "rms": float(np.sqrt(np.mean(e ** 2))),
        "mean": float(np.mean(e)),
        "max": float(np.max(e)),
        "n": int(e.size),
    }


@dataclass
class Calibration:
    """A fitted model and its provenance.

    Use :func:`calibrate` to make one and :meth:`load` to read one.

    Attributes
    ----------
    model : Model
    pairs : PointPairs
        Every pair given, rejected outliers included.
    optimizer : OptimResult
        The run that produced ``model.params``: name, seed, settings, fitness, status.
    metrics : dict
        rms, mean, max and n of the residual norms on the pairs fitted.
    outliers : OutlierReport or None
        The outlier search (None when it was not asked for).
    selection : Selection or None
        The automatic model choice (None when the model was named).
    tool_offset : ToolOffset or None
        The target's offset from the robot's point, estimated from poses at several tool angles
        (None when the pairs have one angle or none): the model then maps a pixel to the target
        point itself, and :meth:`map` returns the position to command at a tool angle.
    target_on_axis : bool
        The user declared the target on the tool's rotation axis (``calibrate(...,
        target_on_axis=True)``): its offset is zero, so :meth:`map` gives the same position at any
        tool angle.  Without it and without a tool offset, :meth:`map` refuses a tool angle other
        than the pairs' own (:func:`eyetohand.fitting.rotation.angle_refusal`).
    diagnostics : dict
        Conditioning, calibrated area (``hull``), warnings, noise and uncertainty, CV estimate.
    """

    model: Model
    pairs: PointPairs
    optimizer: OptimResult
    metrics: dict[str, Any]
    outliers: OutlierReport | None = None
    selection: Selection | None = None
    tool_offset: ToolOffset | None = None
    target_on_axis: bool = False
    diagnostics: dict[str, Any] = field(default_factory=dict)
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    eyetohand_version: str = __version__
    #: :meth:`pair_residuals`, computed once (a smoother's leave-one-out is O(N^3))
    _shown: Any = field(default=None, init=False, repr=False, compare=False)

    @property
    def units(self) -> str:
        return self.pairs.units

    @property
    def history(self) -> list[float]:
        """Best fitness after each generation or iteration of the optimizer."""
        return self.optimizer.history

    @property
    def tool_angle(self) -> float | None:
        """The one tool angle of the calibration pairs (degrees), when they have ``rz`` and all
        share it: the map holds at that angle only.  None otherwise."""
        if self.pairs.rz is None or self.tool_offset is not None:
            return None
        angles, _ = angle_groups(self.pairs.rz)
        return float(angles[0]) if len(angles) == 1 else None

    def map(self, uv: Any, z: Any = None, rz: Any = None) -> np.ndarray:
        """Robot coordinates of pixels ``uv`` at height ``z``.

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Pixels, finite.
        z : float or (N,) array_like, optional
            Height of each point; default: the working height of a single-height model.
        rz : float or (N,) array_like, optional
            Tool angle (degrees about +z) at which the robot will go there.  With a tool offset
            (:attr:`tool_offset`) the result is the position to command at that angle so that the
            target lands on the pixel's robot position (default: the reference angle); with the
            target declared on the axis (:attr:`target_on_axis`) the same position at any angle;
            otherwise ``rz``, if given, must be the pairs' own single angle: a calibration whose
            pairs have no ``rz`` knows no tool angle and refuses any (MappingError,
            :func:`eyetohand.fitting.rotation.angle_refusal`).

        Returns
        -------
        (N, 3) or (3,) ndarray

        Raises
        ------
        MappingError
            For a tool angle the calibration cannot command (above), and for a pixel outside the
            model's domain (:meth:`eyetohand.models.Model.domain_check`: beyond a homography's
            horizon, beyond the radius where a lens model folds back, ...); its ``index`` names
            the point.

        ``self.model(uv, z)`` (:meth:`eyetohand.models.Model.__call__`): the checks cost O(1)
        memory and the mapping O(chunk) beyond the output; speed per model in ``docs/models.md``
        (mapping speed).
        """
        uv = np.asarray(uv, dtype=float)
        angles = self._angles(rz, uv)
        xyz = self.model(uv, z)
        if self.tool_offset is not None:
            one = xyz.ndim == 1
            out = self.tool_offset.command(np.atleast_2d(xyz), angles)
            return out[0] if one else out
        return xyz

    def _angles(self, rz: Any, uv: np.ndarray) -> np.ndarray | None:
        """``rz`` checked for :meth:`map` of pixels ``uv``: None, or a scalar or (N,) array of finite
        angles this calibration can command (MappingError naming the first point it cannot)."""
        if rz is None:
            return None
        n = len(uv) if uv.ndim == 2 else 1
        try:
            r = np.asarray(rz, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"`rz` must be a number or one number per point; got {rz!r:.60}") from None
        if r.ndim > 1 or (r.ndim == 1 and r.size != n):
            raise InputError(f"`rz` must be one angle or one per point ({n}); got shape {r.shape}")
        flat = np.atleast_1d(r)
        if not np.isfinite(flat).all():
            raise InputError(f"point {int(np.argmin(np.isfinite(flat)))}: rz is not finite; every tool angle "
                             "must be a finite number of degrees")
        if self.tool_offset is not None or self.target_on_axis or n == 0:
            return r
        angles = None if self.pairs.rz is None else angle_groups(self.pairs.rz)[0]
        i = other_angle(flat, float(angles[0])) if angles is not None and len(angles) == 1 else 0
        if i is None:
            return r
        raise MappingError.at(i, angle_refusal(float(flat[min(i, flat.size - 1)]), angles), single=uv.ndim == 1)

    def robot_angle(self, uv: Any, angle: Any, z: Any = None) -> np.ndarray:
        """Direction in the robot frame (degrees about +z, (N,)) of image angles ``angle``
        (degrees from the image u axis toward v, (N,) or scalar) at pixels ``uv`` (N, 2), through
        the map's local Jacobian there (so perspective, lens distortion and mirrored frames are
        accounted for)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        zz = self.model.heights_for(z, len(uv))
        a = np.radians(np.broadcast_to(np.asarray(angle, dtype=float), (len(uv),)))
        J = self.model.pixel_jacobian(uv, zz)[:, :2, :]                     # (N, 2, 2)
        d = np.einsum("nij,nj->ni", J, np.column_stack([np.cos(a), np.sin(a)]))
        return np.degrees(np.arctan2(d[:, 1], d[:, 0]))

    def target_pairs(self) -> PointPairs:
        """The calibration pairs as the map was fitted to them: with a tool offset, each robot
        point replaced by the target's position ``F + R(rz) o``; else the pairs themselves."""
        return self.pairs if self.tool_offset is None else self.tool_offset.targets(self.pairs)

    def residuals(self) -> np.ndarray:
        """Mapped minus actual robot position of every calibration pair (N, 3),
        rejected outliers included (of the target point, with a tool offset)."""
        return self.model.residuals(self.target_pairs())

    def pair_residuals(self) -> np.ndarray:
        """The per-pair residuals shown for the calibration (N, 3), mapped minus actual, rejected
        outliers included: of the kind :attr:`residual_kind` says.  For a parametric model its
        training residuals (:meth:`residuals`); for a smoother, which nearly interpolates its
        pairs, each fitted pair's leave-one-out residual (:meth:`Model.pair_residuals`), and a
        rejected pair's own residual (it was held out of the fit already)."""
        key = (id(self.model), id(self.pairs), id(self.tool_offset), id(self.outliers))
        if self._shown is None or self._shown[0] != key:
            res = self.residuals()
            if self.model.pair_residual_kind != "training":
                res[self.inliers] = self.model.pair_residuals(self.fitted_pairs())
            self._shown = (key, res)
        return self._shown[1].copy()

    @property
    def residual_kind(self) -> str:
        """What :meth:`pair_residuals` are: ``training`` or ``leave-one-out``."""
        return self.model.pair_residual_kind

    def pixel_residuals(self) -> np.ndarray:
        """Every pair's residual (:meth:`pair_residuals`) as a pixel shift (N, 2): the shift ``d``
        of its pixel with ``J d = (dx, dy)``, ``J`` the local d(x, y)/d(u, v) of the mapping there
        (for drawing residuals over the image).  NaN where the mapping is singular."""
        p = self.target_pairs()
        return self.model.pixel_shifts(p.uv, p.z, self.pair_residuals())

    def expected_error(self, compute: bool = False) -> ExpectedError:
        """The calibration's expected error on new points and how it was obtained
        (:func:`eyetohand.fitting.uncertainty.expected_error`): the one figure that stands for it.

        Parameters
        ----------
        compute : bool
            When the file holds no estimate (an old file, say), compute the cross-validation
            of its model on the pairs fitted (:func:`eyetohand.fitting.uncertainty.cv_estimate`;
            seconds for a smoother of many pairs).  Default: only what is stored.
        """
        loo = self.model.state.get("correction", {}).get("loo_rms") if self.model.smoother else None
        out = expected_error(self.diagnostics, self.metrics["rms"], smoother_loo=loo)
        if compute and out.method in ("none", "leave-one-out", "predicted") \
                and not (isinstance(self.diagnostics.get("cv"), dict) and "rms" in self.diagnostics["cv"]):
            est = expected_error({"cv": cv_estimate(self.model, self.fitted_pairs())}, self.metrics["rms"])
            if est.rms is not None:
                return est
        return out

    @property
    def inliers(self) -> np.ndarray:
        """(N,) bool: the pairs the model was fitted to (all but rejected outliers)."""
        if self.outliers is None:
            return np.ones(len(self.pairs), dtype=bool)
        return self.outliers.inliers.copy()

    @property
    def rejected_ids(self) -> list[str]:
        """Ids of the pairs rejected as outliers."""
        return [] if self.outliers is None else self.outliers.rejected_ids

    def fitted_pairs(self) -> PointPairs:
        """The pairs the model was fitted to (:meth:`target_pairs` less rejected outliers)."""
        inl = self.inliers
        t = self.target_pairs()
        return t if inl.all() else t.subset(np.flatnonzero(inl))

    def hull(self) -> np.ndarray:
        """(M, 2) the calibrated area: the convex hull of the calibration pixels, counter-clockwise
        (``diagnostics["hull"]``, else computed from the pairs)."""
        hull = self.diagnostics.get("hull")
        return np.asarray(hull, dtype=float) if hull else calibrated_hull(self.pairs.uv)

    def inside(self, uv: Any, tol_px: float = 1e-6) -> np.ndarray:
        """(N,) bool: pixel ``uv`` (N, 2) is inside or on (within ``tol_px``) the convex hull of the
        calibration pixels (:meth:`hull`)."""
        return inside_hull(self.hull(), uv, tol_px)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "eyetohand_version": self.eyetohand_version,
            "created": self.created,
            "units": self.units,
            "model": _condition_numbers_finite(self.model.to_dict()),
            "optimizer": self.optimizer.to_dict(),
            "history": [float(f) for f in self.history],
            "metrics": self.metrics,
            "outliers": None if self.outliers is None else self.outliers.to_dict(),
            "selection": None if self.selection is None else self.selection.to_dict(),
            "tool_offset": None if self.tool_offset is None else self.tool_offset.to_dict(),
            "target_on_axis": bool(self.target_on_axis),
            "diagnostics": self.diagnostics,
            "pairs": self.pairs.to_records(),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    def save(self, path: str | Path) -> None:
        """Write the calibration as JSON, atomically (an existing file is
        replaced only once the new one is complete on disk)."""
        atomic_write_text(path, self.to_json())

    @classmethod
    def from_dict(cls, data: Any, source: str = "<calibration>") -> "Calibration":
        """Calibration from :meth:`to_dict` output, validated."""
        def bad(msg: str) -> CalibrationFileError:
            return CalibrationFileError(f"{source}: {msg}")

        if not isinstance(data, dict):
            raise bad("not a calibration file (expected a JSON object)")
        if data.get("schema") != SCHEMA:
            raise bad(f"not an eyetohand calibration ('schema' is {data.get('schema')!r}, expected {SCHEMA!r})")
        ver = data.get("schema_version")
        if not isinstance(ver, int) or isinstance(ver, bool) or ver < 1:
            raise bad("'schema_version' must be a positive integer")
        if ver > SCHEMA_VERSION:
            raise bad(f"written by a newer eyetohand (schema version {ver}); this one reads up to {SCHEMA_VERSION}")
        for key, typ in (("model", dict), ("optimizer", dict), ("metrics", dict), ("pairs", list), ("units", str)):
            if key not in data:
                raise bad(f"missing {key!r}")
            if not isinstance(data[key], typ):
                raise bad(f"{key!r} must be a{'n' if typ is dict else ''} {'object' if typ is dict else typ.__name__ if typ is str else 'list'}")
        try:
            check_units(data["units"])
            pairs = pairs_from_records({"units": data["units"], "pairs": data["pairs"]}, source="pairs")
        except InputError as exc:
            raise bad(str(exc)) from None
        try:
            model = model_from_dict(data["model"])
        except CalibrationFileError as exc:
            raise bad(str(exc)) from None
        hist = data.get("history", [])
        if not isinstance(hist, list) or not all(_finite(f) for f in hist):
            raise bad("'history' must be a list of finite numbers")
        for key in ("created", "eyetohand_version"):
            if not isinstance(data.get(key, ""), str):
                raise bad(f"{key!r} must be a string")
        diagnostics = data.get("diagnostics", {})
        if diagnostics is None:
            diagnostics = {}
        if not isinstance(diagnostics, dict):
            raise bad("'diagnostics' must be an object")
        diagnostics = dict(diagnostics)
        _check_diagnostics(diagnostics, bad)
        for key in ("outliers", "selection", "tool_offset"):
            for where, rec in ((key, data.get(key)), (f"diagnostics.{key}", diagnostics.get(key))):
                if rec is not None and not isinstance(rec, dict):
                    raise bad(f"{where!r} must be an object or null")
        # schema 1 kept the outlier report and the selection inside the diagnostics
        outl, sel = diagnostics.pop("outliers", None), diagnostics.pop("selection", None)
        if ver >= 2:
            outl, sel = data.get("outliers", outl), data.get("selection", sel)
        try:
            optim = OptimResult.from_dict(data["optimizer"], model.params, [float(f) for f in hist])
            report = None if outl is None else OutlierReport.from_dict(outl, pairs.ids)
            selection = None if sel is None else Selection.from_dict(sel)
            toff = data.get("tool_offset")
            tool_offset = None if toff is None else ToolOffset.from_dict(toff)
            if tool_offset is not None and pairs.rz is None:
                raise ValueError("'tool_offset' is given but the pairs have no tool angle 'rz'")
            on_axis = data.get("target_on_axis", False)       # absent in files before it existed
            if not isinstance(on_axis, bool):
                raise ValueError("'target_on_axis' must be true or false")
            if on_axis and tool_offset is not None:
                raise ValueError("'target_on_axis' is true but the file holds an estimated 'tool_offset'; "
                                 "the two exclude each other")
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise bad(str(exc) if isinstance(exc, ValueError) else f"a malformed record ({exc!r})") from None
        cal = cls(model=model, pairs=pairs, optimizer=optim, metrics=data["metrics"], outliers=report,
                  selection=selection, tool_offset=tool_offset, target_on_axis=on_axis, diagnostics=diagnostics,
                  created=str(data.get("created", "")), eyetohand_version=str(data.get("eyetohand_version", "?")))
        # the parameters must reproduce the stored fit: catches edited or truncated files
        stored = data["metrics"].get("rms")
        if not _finite(stored):
            raise bad("'metrics.rms' must be a finite number (the rms the parameters give on the pairs fitted)")
        for key in ("mean", "max"):
            if not _finite(data["metrics"].get(key)):
                raise bad(f"'metrics.{key}' must be a finite number")
        n = data["metrics"].get("n")
        n_fit = int(cal.inliers.sum())
        if not isinstance(n, int) or isinstance(n, bool) or n != n_fit:
            raise bad(f"'metrics.n' must be the number of pairs fitted ({n_fit}); the file says {n!r}")
        try:
            with np.errstate(all="ignore"):
                now = residual_metrics(cal.residuals()[cal.inliers])["rms"]
        except (ArithmeticError, ValueError, TypeError, IndexError, KeyError) as exc:
            # a state that passed its type checks but cannot be evaluated (a normalisation scale of
            # 0 divides by zero; a correction's arrays of mismatched lengths do not broadcast)
            raise bad(f"the model cannot be evaluated on the stored pairs ({type(exc).__name__}: "
                      f"{' '.join(str(exc).split())[:120]}); the file was edited or damaged") from None
        if not np.isfinite(now) or abs(now - stored) > 1e-6 * max(1.0, abs(stored)) + 1e-9:
            raise bad(f"the parameters give rms {now:.6g} on the stored pairs but the file says {stored:.6g}; "
                      "the file was edited or damaged")
        return cal

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        """Read and validate a calibration file (CalibrationFileError says what is wrong)."""
        path = Path(path)
        try:
            text = read_input_text(path, CalibrationFileError, what="calibration file")
        except CalibrationFileError as exc:
            if "not a text file" in str(exc):
                raise CalibrationFileError(f"{path}: not a calibration file (not a text file)") from None
            raise
        return cls.from_json(text, source=path.name)

    @classmethod
    def from_json(cls, text: str, source: str = "<calibration>") -> "Calibration":
        """Calibration from the text of a calibration file (what :meth:`load` reads from a file, the
        registry from its database), validated as :meth:`from_dict` does; ``source`` names it in
        the messages (CalibrationFileError says what is wrong)."""
        if not isinstance(text, str) or not text.lstrip().startswith("{"):   # a CSV, a YAML file, ...
            raise CalibrationFileError(f"{source}: not a calibration file (a calibration file is a JSON "
                                       "object written by 'eyetohand calibrate')")
        return cls.from_dict(load_json(text, source, CalibrationFileError), source=source)

    def summary(self) -> str:
        """Model and its size, optimizer, pairs and the expected error on new points
        (:meth:`expected_error`), then the training residuals' rms and max, labelled as such
        (lengths with enough digits for the unit: :func:`eyetohand.core.formatting.format_lengths`),
        then the tool offset."""
        m = self.metrics
        opt = self.optimizer.name or "none"
        u = self.units
        rejected = len(self.pairs) - m["n"]
        fitted = f"{m['n']} pairs" + (f" ({rejected} outlier{'s' if rejected > 1 else ''} left out)" if rejected else "")
        rms, mx = format_lengths((m["rms"], m["max"]), u)
        exp = self.expected_error()
        out = (f"model {self.model.kind} ({self.model.size_text()}), optimizer {opt}, {fitted}: "
               f"{exp.text(lambda v: format_lengths(v, u), u)}")
        if exp.rms is not None:
            out += f"\ntraining residuals: rms {rms} {u}, max {mx} {u}"
        else:
            out += f"\ntraining residuals: max {mx} {u}"
        angle = self.describe_tool_angle()
        return out if angle is None else out + "\n" + angle

    def describe_tool_angle(self) -> str | None:
        """The summary's line on tool angles: the tool offset, the target declared on the axis, or
        the pairs' one angle; None when the pairs have no ``rz`` (then :meth:`map` takes none)."""
        if self.tool_offset is not None:
            return self.tool_offset.describe(self.units)
        if self.target_on_axis:
            return ("tool angle: the target was declared on the rotation axis (--target-on-axis): its offset "
                    "from the robot's point is zero, so the map gives the same position at any rz")
        if self.tool_angle is not None:
            return (f"tool angle: every pair at rz = {self.tool_angle:g}; the target's offset from the robot's "
                    "point is not identifiable, and the map holds at that angle only")
        return None


def _condition_numbers_finite(d: Any) -> Any:
    """``d`` with every ``condition_number`` that is not finite (a singular linear solve gives
    ``inf``) replaced by None, recursively: JSON has no infinity, and the file format stores an
    undetermined condition number as null (the warning in ``diagnostics.warnings`` says why)."""
    if isinstance(d, dict):
        return {k: (None if k == "condition_number" and isinstance(v, (int, float)) and not _finite(v)
                    else _condition_numbers_finite(v)) for k, v in d.items()}
    if isinstance(d, list):
        return [_condition_numbers_finite(v) for v in d]
    return d


def _finite(v: Any) -> bool:
    """``v`` is a finite JSON number (not a bool, not an integer too large for a float)."""
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e308
            and bool(np.isfinite(float(v))))


def _check_diagnostics(d: dict[str, Any], bad: Any) -> None:
    """The diagnostics fields the tools read, checked (``bad(message)`` makes the error)."""
    hull = d.get("hull")
    if hull is not None:
        ok = (isinstance(hull, list) and len(hull) >= 3
              and all(isinstance(p, list) and len(p) == 2 and all(_finite(c) for c in p) for p in hull))
        if not ok:
            raise bad("'diagnostics.hull' must be a list of at least 3 points [u, v] of finite numbers, or absent")
    warns = d.get("warnings")
    if warns is not None and not (isinstance(warns, list) and all(isinstance(w, str) for w in warns)):
        raise bad("'diagnostics.warnings' must be a list of strings")
    for key in ("condition_number", "noise_sigma"):
        v = d.get(key)
        if v is not None and not _finite(v):
            raise bad(f"'diagnostics.{key}' must be a finite number or null")
    dof = d.get("dof")
    if dof is not None and (not isinstance(dof, int) or isinstance(dof, bool) or dof < 0):
        raise bad("'diagnostics.dof' must be a non-negative integer or null")
    for key in ("cv", "uncertainty"):
        rec = d.get(key)
        if rec is None:
            continue
        if not isinstance(rec, dict):
            raise bad(f"'diagnostics.{key}' must be an object or null")
        for k, v in rec.items():
            if k in ("rms", "se", "max", "noise_sigma", "predicted_error_rms_at_pairs",
                     "predicted_error_max_at_pairs", "ssr") and v is not None and not _finite(v):
                raise bad(f"'diagnostics.{key}.{k}' must be a finite number or null")


def calibrate(pairs: PointPairs, model: str = "auto", optimizer: str = "lsq", seed: int | None = 0,
              settings: dict[str, Any] | None = None, progress: Progress | None = None,
              outliers: str = "auto", exportable: str | None = None,
              target_on_axis: bool = False) -> Calibration:
    """Fit ``model`` to ``pairs`` and refine it with ``optimizer``.

    Parameters
    ----------
    pairs : PointPairs
        From :func:`eyetohand.load_pairs` or :func:`eyetohand.pairs_from_arrays`.
    model : str
        A key of :data:`eyetohand.models.MODELS`, or ``"auto"`` (the default)
        to choose one by cross-validation (:mod:`eyetohand.fitting.choice`).
    optimizer : str
        A key of :data:`eyetohand.optimize.OPTIMIZERS` (default ``lsq``: exact
        least squares in robot units; ``none``, ``pso``, ...).
    seed : int, optional
        Seed of every random choice; the same seed gives the same calibration.
    settings : dict, optional
        Optimizer settings (for ``pso``: ``{"preset": "paper"}`` and overrides).
    progress : callable, optional
        ``progress(generation, n_generations, best_fitness)``.
    outliers : str
        ``"none"`` keeps every pair; ``"auto"`` (the default) and ``"ransac"``
        (:mod:`eyetohand.fitting.outliers`) reject mis-detected pairs before the fit and
        report them by id in :attr:`Calibration.outliers`.
    exportable : str, optional
        An export format (``"opencv"``, ``"json"``, ``"lut"``, :mod:`eyetohand.exchange.export`) the
        calibration must be delivered in: the automatic choice considers only the models it can
        express exactly, and its reason says what that costs in CV error
        (:func:`eyetohand.fitting.choice.choose_model`); a model given by name must be one of them.
    target_on_axis : bool
        The target sits on the tool's rotation axis (its offset from the robot's point is zero),
        as the user knows: recorded in the file, and :meth:`Calibration.map` then gives the same
        position at any tool angle.  For pairs with no ``rz`` or all at one angle; pairs at several
        angles estimate the offset instead, and are refused with it.

    Returns
    -------
    Calibration
    """
    if not isinstance(pairs, PointPairs):
        raise InputError("`pairs` must be PointPairs (use eyetohand.load_pairs or pairs_from_arrays)")
    if len(pairs) > MAX_PAIRS:
        raise InputError(f"calibrate takes at most {MAX_PAIRS} pairs; got {len(pairs)} (tens to a few thousand "
                         "pairs spread over the image determine any model: use a subset)")
    if outliers not in OUTLIER_MODES:
        raise InputError(f"outlier mode must be one of {', '.join(OUTLIER_MODES)}; got {outliers!r}")
    check_exportable(model, exportable)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError(f"`seed` must be a non-negative integer or None; got {seed!r}")
    check_target_on_axis(pairs, target_on_axis)
    spec = get_optimizer(optimizer)
    checked = spec.settings(settings)                 # bad settings fail before any work
    if pairs.rz is not None and len(angle_groups(pairs.rz)[0]) > 1:
        return _calibrate_rotation(pairs, model, optimizer, seed, checked, progress, outliers, exportable)
    cal = _calibrate(pairs, model, optimizer, seed, settings, checked, progress, outliers, exportable)
    cal.target_on_axis = bool(target_on_axis)
    return cal


def check_target_on_axis(pairs: PointPairs, target_on_axis: Any) -> None:
    """InputError unless ``target_on_axis`` is a bool that ``pairs`` allow: pairs at several tool
    angles estimate the target's offset (zero if it is on the axis), so the declaration is for
    pairs with no ``rz`` or all at one angle."""
    if not isinstance(target_on_axis, (bool, np.bool_)):
        raise InputError(f"`target_on_axis` must be true or false; got {target_on_axis!r}")
    angles = None if pairs.rz is None else angle_groups(pairs.rz)[0]
    if target_on_axis and angles is not None and len(angles) > 1:
        raise InputError(
            f"target on axis: the pairs hold poses at {len(angles)} tool angles, from which the target's offset "
            "is estimated (zero if it is on the axis); calibrate without --target-on-axis (target_on_axis), "
            "which is for pairs at one tool angle or with no rz")


def _calibrate(pairs: PointPairs, model: str, optimizer: str, seed: int | None, settings: Any, checked: Any,
               progress: Progress | None, outliers: str, exportable: str | None = None) -> Calibration:
    """:func:`calibrate` of pairs whose robot points are the target's (no tool offset to estimate)."""
    cache = FitCache(pairs)
    selection = None
    if model == "auto":
        selection = choose_model(pairs, optimizer=optimizer, seed=seed, outliers=outliers, cache=cache,
                                 exportable=exportable)
        model = selection.kind
    cls = get_model(model)
    report = None
    fit_pairs, mask = pairs, None
    if outliers != "none":
        # a corrected model ``<base>+rbf`` keeps its base's inliers (the model choice scored it on them)
        searched = cls.base if issubclass(cls, CorrectedModel) else cls
        report = find_outliers(pairs, searched.kind, mode=outliers, seed=seed, cache=cache)
        mask = report.inliers
        fit_pairs = cache.subset(mask)
    if settings is None and progress is None:          # the same fit as the model choice's, once
        fit = cache.fit_result(cls, mask, optimizer, seed)
    else:
        fit = fit_model(cls, fit_pairs, optimizer, settings=checked, seed=seed, progress=progress)
    final = fit.model
    diagnostics = describe_fit(final, fit_pairs, selection=selection)
    return Calibration(model=final, pairs=pairs, optimizer=fit.result,
                       metrics=residual_metrics(final.residuals(fit_pairs)),  # on the pairs fitted
                       outliers=report, selection=selection, diagnostics=diagnostics)



#: pairs at the reference angle needed to start from a map fitted there (else from a zero offset)
GRID_MIN = 8


def _calibrate_rotation(pairs: PointPairs, model: str, optimizer: str, seed: int | None, checked: Any,
                        progress: Progress | None, outliers: str, exportable: str | None = None) -> Calibration:
    """:func:`calibrate` of pairs at several tool angles: the map and the target's offset together.

    1. The pairs at the reference angle (the grid) choose the model, reject outliers and give a
       first map; it sends a pixel to the robot's point at that angle.  With fewer than
       :data:`GRID_MIN` pairs there (every pose at its own angle), the offset starts at zero and is
       refined with a homography, then with the lens model (with 12 pairs or more), and the
       model is then chosen on the targets at that offset, the offset refined with it, until the
       choice stands.
    2. The rotated poses give a first offset by linear least squares through that map
       (:func:`eyetohand.fitting.rotation.initial_offset`).
    3. Outliers are searched on all pairs with the robot points moved to the target at that
       offset; the offset is then refined jointly with the map on the inliers
       (:func:`eyetohand.fitting.rotation.estimate`).
    4. The final calibration is the chosen model fitted (with the optimizer asked for) to the
       targets at the refined offset, outliers searched again there.
    """
    check_identifiable(pairs)
    ref = reference_angle(pairs.rz)
    at_ref = np.flatnonzero(np.abs(pairs.rz - ref) <= ANGLE_TOL)
    grid = pairs.subset(at_ref)
    lsq = get_optimizer("lsq").settings(None)
    first = None
    if len(grid) >= GRID_MIN:
        first = _calibrate(grid, model, "lsq", seed, None, lsq, None, outliers, exportable)
        kind = first.model.kind
        f = first.model.forward(first.model.params, pairs.uv, pairs.z)
        o0 = initial_offset(f, pairs, ref)
    else:
        # no grid at one angle (every pose at its own angle, say): from a zero offset with a
        # homography (a 3x4 projection at several heights), then on from there with the flexible
        # model (the lens model, one radial coefficient at several heights) when the pairs allow
        n_heights = len(pairs.heights())
        steps = [model] if model != "auto" else [
            c.kind for c in MODELS.values() if c.offset_start_pairs is not None
            and c.height_mode.takes(n_heights) and len(pairs) >= c.offset_start_pairs]
        o0 = np.zeros(2)
        for kind in steps:
            o0 = estimate(pairs, lambda t, k=kind: fit_model(k, t, "lsq").model, o0, ref)[0].offset
    start = ToolOffset(o0, np.zeros((2, 2)), ref, [])
    mask = np.ones(len(pairs), dtype=bool)
    if outliers != "none":
        mask = find_outliers(start.targets(pairs), kind, mode=outliers, seed=seed).inliers
    fit_pairs = pairs if mask.all() else pairs.subset(np.flatnonzero(mask))
    if not mask.all():
        # the offset is estimated on the inliers: they must still determine it
        try:
            check_identifiable(fit_pairs)
        except DegenerateError as exc:
            turned = np.abs((pairs.rz - ref + 180.0) % 360.0 - 180.0) > ANGLE_TOL
            lost = [pairs.ids[i] for i in np.flatnonzero(~mask & turned)]
            raise DegenerateError(
                f"the outlier search rejected {len(lost)} of the {int(turned.sum())} turned poses "
                f"({', '.join(lost)}); without them {exc}; check those poses' detections, or add poses "
                "at other angles") from None
    offset, _ = estimate(fit_pairs, lambda t: fit_model(kind, t, "lsq").model, o0, ref)
    targets = offset.targets(pairs)
    chosen = None
    for _ in range(3 if first is None and model == "auto" else 0):
        # the model chosen on the targets at the current offset, the offset refined with it, until
        # the choice stands (a homography's offset is biased under a strong lens)
        chosen = _calibrate(targets, "auto", "lsq", seed, None, lsq, None, outliers, exportable)
        changed = chosen.model.kind != kind
        kind = chosen.model.kind
        inl = chosen.inliers
        sub = pairs if inl.all() else pairs.subset(np.flatnonzero(inl))
        offset, _ = estimate(sub, lambda t: fit_model(kind, t, "lsq").model, offset.offset, ref)
        targets = offset.targets(pairs)
        if not changed:
            break
    cal = _calibrate(targets, kind, optimizer, seed, checked, checked, progress, outliers)
    cal.pairs = pairs
    cal.tool_offset = offset
    if first is not None:
        cal.selection = first.selection   # the model was chosen on the grid, at the reference angle
    elif chosen is not None:
        cal.selection = chosen.selection
    return cal


def describe_fit(model: Model, pairs: PointPairs, selection: Selection | None = None) -> dict[str, Any]:
    """Diagnostics stored with every calibration: conditioning, calibrated area,
    noise and uncertainty (JSON-serialisable)."""
    out: dict[str, Any] = describe_uncertainty(model, pairs, selection=selection)  # noise_sigma, dof, cv
    cond = model.state.get("condition_number")
    if cond is not None:          # null when not finite (a singular solve): JSON has no infinity
        out["condition_number"] = float(cond) if np.isfinite(cond) else None
    out["hull"] = calibrated_hull(pairs.uv).tolist()
    out.setdefault("warnings", []).extend(conditioning_warnings(model, pairs))
    return out
