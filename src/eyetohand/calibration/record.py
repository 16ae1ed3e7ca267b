"""A calibration: a fitted model with everything it was computed from (:class:`Calibration`), and its
file (:meth:`Calibration.save`, :meth:`Calibration.load`); :mod:`.calibrate` makes one.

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
from typing import Any, Callable

import numpy as np

from ..core.errors import CalibrationFileError, InputError, MappingError
from ..core.formatting import format_lengths
from ..core.io import atomic_write_text, read_input_text
from ..core.units import check_units
from ..data.pairs import PointPairs, load_json, pairs_from_records
from ..fitting.choice import Selection
from ..fitting.crossval import cv_estimate
from ..fitting.diagnostics import calibrated_hull, inside_hull
from ..fitting.outliers import OutlierReport
from ..fitting.rotation import ToolOffset, angle_groups, angle_refusal, other_angle
from ..fitting.uncertainty import ExpectedError, expected_error
from ..models import Model, model_from_dict
from ..models.base import checked_points
from ..optimize import OptimResult
from ..version import __version__

SCHEMA = "eyetohand.calibration"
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

    def inverse(self, xyz: Any, rz: Any = None) -> np.ndarray:
        """Pixels where the camera sees the target when the robot is at ``xyz``: the inverse of
        :meth:`map`, ``inverse(map(uv, z, rz), rz) == uv``.

        Parameters
        ----------
        xyz : (N, 3) or (3,) array_like
            Robot positions (as :meth:`map` returns them: with a tool offset, the position commanded
            at tool angle ``rz``), each at its own height z; a single-height calibration refuses
            heights other than its working one.
        rz : float or (N,) array_like, optional
            Tool angle (degrees about +z) of each position, as for :meth:`map`: with a tool offset
            the target sits at ``xyz + R(rz) o`` (default: the reference angle); otherwise ``rz``,
            if given, must be the pairs' own single angle.

        Returns
        -------
        (N, 2) or (2,) ndarray

        Raises
        ------
        MappingError
            Naming the first position with no pixel (:meth:`eyetohand.models.Model.inverse`: behind
            the camera, beyond the lens distortion's fold, Newton's method not converging, another
            height), or a tool angle the calibration cannot command.

        In closed form where the model has one; the polynomials and the residual-corrected kinds
        by Newton's method on the map's pixel Jacobian, from the affine map of the calibration
        pairs' robot points to their pixels.
        """
        pts, single = checked_points(xyz, "xyz", 3)
        angles = self._angles(rz, pts[0] if single else pts)
        if self.tool_offset is not None:
            ang = np.broadcast_to(np.asarray(self.tool_offset.rz_ref if angles is None else angles, dtype=float),
                                  (len(pts),))
            pts = pts.copy()
            pts[:, :2] += self.tool_offset.shift(ang)
        with np.errstate(all="ignore"):
            start = self._inverse_start(pts)
        uv = self.model.inverse(pts, start=start)
        return uv[0] if single else uv

    def _inverse_start(self, xyz: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) near those of the target points ``xyz`` (N, 3): the least-squares affine
        map of the fitted pairs' robot points (x, y, and z at several heights) to their pixels, where
        Newton's method of a model without a closed-form inverse starts."""
        p = self.fitted_pairs()
        cols = [p.xyz[:, 0], p.xyz[:, 1]] + ([p.xyz[:, 2]] if self.model.multi_height else [])
        A, *_ = np.linalg.lstsq(np.column_stack(cols + [np.ones(len(p))]), p.uv, rcond=None)
        X = np.column_stack([xyz[:, 0], xyz[:, 1]] + ([xyz[:, 2]] if self.model.multi_height else [])
                            + [np.ones(len(xyz))])
        return X @ A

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
            est = expected_error({"cv": cv_estimate(self.fitted_pairs(), self.model)}, self.metrics["rms"])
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
        """Calibration from :meth:`to_dict` output, validated: the header, the pairs and the
        model, the records, then the stored fit reproduced by the parameters."""
        def bad(msg: str) -> CalibrationFileError:
            return CalibrationFileError(f"{source}: {msg}")

        ver = _checked_header(data, bad)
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
        diagnostics = _checked_diagnostics(data, bad)
        records = _records(data, diagnostics, ver, model, pairs, hist, bad)
        cal = cls(model=model, pairs=pairs, metrics=data["metrics"], diagnostics=diagnostics, **records,
                  created=str(data.get("created", "")), eyetohand_version=str(data.get("eyetohand_version", "?")))
        _check_stored_fit(cal, data["metrics"], bad)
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



def _checked_header(data: Any, bad: Callable[[str], Exception]) -> int:
    """The schema, its version (returned) and the top-level keys of a calibration file's object."""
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
    return ver


def _checked_diagnostics(data: dict, bad: Callable[[str], Exception]) -> dict:
    """The file's diagnostics object (a copy; {} when absent), checked, and the records' types."""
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
    return diagnostics


def _records(data: dict, diagnostics: dict, ver: int, model: Any, pairs: PointPairs, hist: list,
             bad: Callable[[str], Exception]) -> dict[str, Any]:
    """The typed records of a calibration file: optimizer result, outlier report, selection, tool
    offset and the on-axis declaration (keyword arguments of :class:`Calibration`)."""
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
    return {"optimizer": optim, "outliers": report, "selection": selection, "tool_offset": tool_offset,
            "target_on_axis": on_axis}


def _check_stored_fit(cal: "Calibration", metrics: dict, bad: Callable[[str], Exception]) -> None:
    """The parameters must reproduce the stored fit: catches edited or truncated files."""
    stored = metrics.get("rms")
    if not _finite(stored):
        raise bad("'metrics.rms' must be a finite number (the rms the parameters give on the pairs fitted)")
    for key in ("mean", "max"):
        if not _finite(metrics.get(key)):
            raise bad(f"'metrics.{key}' must be a finite number")
    n = metrics.get("n")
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
