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

from .version import __version__
from .errors import CalibrationFileError, InputError
from .fit import FitCache, fit_model
from .io import atomic_write_text
from .models import Model, get_model, model_from_dict
from .optimize import OptimResult, Progress, get_optimizer
from .pairs import PointPairs, pairs_from_records
from .robust import OUTLIER_MODES, OutlierReport
from .select import Selection
from .units import check_units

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
    diagnostics : dict
        Conditioning, calibrated area (``hull``), warnings, noise and uncertainty, CV estimate.
    """

    model: Model
    pairs: PointPairs
    optimizer: OptimResult
    metrics: dict[str, Any]
    outliers: OutlierReport | None = None
    selection: Selection | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    eyetohand_version: str = __version__

    @property
    def units(self) -> str:
        return self.pairs.units

    @property
    def history(self) -> list[float]:
        """Best fitness after each generation or iteration of the optimizer."""
        return self.optimizer.history

    def map(self, uv: Any, z: Any = None) -> np.ndarray:
        """Robot coordinates (N, 3) of pixels ``uv`` (N, 2) at height ``z``
        (scalar or (N,); default: the working height of a single-height model)."""
        return self.model(uv, z)

    def residuals(self) -> np.ndarray:
        """Mapped minus actual robot position of every calibration pair (N, 3),
        rejected outliers included."""
        return self.model.residuals(self.pairs)

    def pixel_residuals(self) -> np.ndarray:
        """Every pair's residual as a pixel shift (N, 2): the shift ``d`` of its pixel with
        ``J d = (dx, dy)``, ``J`` the local d(x, y)/d(u, v) of the mapping there (for drawing
        residuals over the image).  NaN where the mapping is singular."""
        p = self.pairs
        J = self.model.pixel_jacobian(p.uv, p.z)[:, :2, :]                  # (N, 2, 2)
        res = self.residuals()[:, :2]
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        with np.errstate(all="ignore"):
            du = (J[:, 1, 1] * res[:, 0] - J[:, 0, 1] * res[:, 1]) / det
            dv = (J[:, 0, 0] * res[:, 1] - J[:, 1, 0] * res[:, 0]) / det
        out = np.column_stack([du, dv])
        return np.where(np.isfinite(out), out, np.nan)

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
        """The pairs the model was fitted to."""
        inl = self.inliers
        return self.pairs if inl.all() else self.pairs.subset(np.flatnonzero(inl))

    def inside(self, uv: Any) -> np.ndarray:
        """(N,) bool: pixel ``uv`` (N, 2) is inside or on the convex hull of the
        calibration pixels (``diagnostics["hull"]``, else computed from the pairs)."""
        from .robust import calibrated_hull, inside_hull
        hull = self.diagnostics.get("hull")
        hull = np.asarray(hull, dtype=float) if hull else calibrated_hull(self.pairs.uv)
        return inside_hull(hull, uv)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "eyetohand_version": self.eyetohand_version,
            "created": self.created,
            "units": self.units,
            "model": self.model.to_dict(),
            "optimizer": self.optimizer.to_dict(),
            "history": [float(f) for f in self.history],
            "metrics": self.metrics,
            "outliers": None if self.outliers is None else self.outliers.to_dict(),
            "selection": None if self.selection is None else self.selection.to_dict(),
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
        if not isinstance(ver, int) or ver < 1:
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
        if not isinstance(hist, list) or not all(isinstance(f, (int, float)) and not isinstance(f, bool)
                                                 for f in hist):
            raise bad("'history' must be a list of numbers")
        diagnostics = data.get("diagnostics", {})
        if diagnostics is None:
            diagnostics = {}
        if not isinstance(diagnostics, dict):
            raise bad("'diagnostics' must be an object")
        diagnostics = dict(diagnostics)
        # schema 1 kept the outlier report and the selection inside the diagnostics
        outl = data.get("outliers", diagnostics.pop("outliers", None)) if ver >= 2 else diagnostics.pop("outliers", None)
        sel = data.get("selection", diagnostics.pop("selection", None)) if ver >= 2 else diagnostics.pop("selection", None)
        diagnostics.pop("outliers", None)
        diagnostics.pop("selection", None)
        try:
            optim = OptimResult.from_dict(data["optimizer"], model.params, [float(f) for f in hist])
            report = None if outl is None else OutlierReport.from_dict(outl, pairs.ids)
            selection = None if sel is None else Selection.from_dict(sel)
        except (ValueError, TypeError, KeyError) as exc:
            raise bad(str(exc) if isinstance(exc, ValueError) else f"a malformed record ({exc!r})") from None
        cal = cls(model=model, pairs=pairs, optimizer=optim, metrics=data["metrics"], outliers=report,
                  selection=selection, diagnostics=diagnostics,
                  created=str(data.get("created", "")), eyetohand_version=str(data.get("eyetohand_version", "?")))
        # the parameters must reproduce the stored fit: catches edited or truncated files
        stored = data["metrics"].get("rms")
        if isinstance(stored, bool) or not isinstance(stored, (int, float)) or not np.isfinite(stored):
            raise bad("'metrics.rms' must be a finite number (the rms the parameters give on the pairs fitted)")
        with np.errstate(all="ignore"):
            now = residual_metrics(cal.residuals()[cal.inliers])["rms"]
        if not np.isfinite(now) or abs(now - stored) > 1e-6 * max(1.0, abs(stored)) + 1e-9:
            raise bad(f"the parameters give rms {now:.6g} on the stored pairs but the file says {stored:.6g}; "
                      "the file was edited or damaged")
        return cal

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        """Read and validate a calibration file (CalibrationFileError says what is wrong)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise CalibrationFileError(f"{path}: no such file") from None
        except (IsADirectoryError, UnicodeDecodeError):
            raise CalibrationFileError(f"{path}: not a calibration file") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationFileError(f"{path.name}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        return cls.from_dict(data, source=path.name)

    def summary(self) -> str:
        m = self.metrics
        opt = self.optimizer.name or "none"
        u = self.units
        rejected = len(self.pairs) - m["n"]
        fitted = f"{m['n']} pairs" + (f" ({rejected} outlier{'s' if rejected > 1 else ''} left out)" if rejected else "")
        return (f"model {self.model.kind} ({self.model.n_params} parameters), optimizer {opt}, "
                f"{fitted}: rms {m['rms']:.4f} {u}, max {m['max']:.4f} {u}")


def calibrate(pairs: PointPairs, model: str = "auto", optimizer: str = "lsq", seed: int | None = 0,
              settings: dict[str, Any] | None = None, progress: Progress | None = None,
              outliers: str = "auto") -> Calibration:
    """Fit ``model`` to ``pairs`` and refine it with ``optimizer``.

    Parameters
    ----------
    pairs : PointPairs
        From :func:`eyetohand.load_pairs` or :func:`eyetohand.pairs_from_arrays`.
    model : str
        A key of :data:`eyetohand.models.MODELS`, or ``"auto"`` (the default)
        to choose one by cross-validation (:mod:`eyetohand.select`).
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
        (:mod:`eyetohand.robust`) reject mis-detected pairs before the fit and
        report them by id in :attr:`Calibration.outliers`.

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
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError(f"`seed` must be a non-negative integer or None; got {seed!r}")
    spec = get_optimizer(optimizer)
    checked = spec.settings(settings)                 # bad settings fail before any work
    cache = FitCache(pairs)
    selection = None
    if model == "auto":
        from .select import choose_model
        selection = choose_model(pairs, optimizer=optimizer, seed=seed, outliers=outliers, cache=cache)
        model = selection.kind
    cls = get_model(model)
    report = None
    fit_pairs, mask = pairs, None
    if outliers != "none":
        from .robust import find_outliers
        report = find_outliers(pairs, cls.kind, mode=outliers, seed=seed, cache=cache)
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


def describe_fit(model: Model, pairs: PointPairs, selection: Selection | None = None) -> dict[str, Any]:
    """Diagnostics stored with every calibration: conditioning, calibrated area,
    noise and uncertainty (JSON-serialisable)."""
    from .uncertainty import describe as describe_uncertainty
    out: dict[str, Any] = describe_uncertainty(model, pairs, selection=selection)  # noise_sigma, dof, cv
    cond = model.state.get("condition_number")
    if cond is not None:
        out["condition_number"] = float(cond)
    from .robust import calibrated_hull, conditioning_warnings
    out["hull"] = calibrated_hull(pairs.uv).tolist()
    out.setdefault("warnings", []).extend(conditioning_warnings(model, pairs))
    return out
