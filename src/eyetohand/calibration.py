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

from . import __version__
from .errors import CalibrationFileError, InputError
from .io import atomic_write_text
from .models import Model, get_model
from .optimize import OptimResult, Progress, get_optimizer
from .pairs import PointPairs, pairs_from_records
from .units import check_units

SCHEMA = "eyetohand.calibration"
SCHEMA_VERSION = 1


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
    """

    model: Model
    pairs: PointPairs
    optimizer: dict[str, Any]
    metrics: dict[str, Any]
    history: list[float] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    eyetohand_version: str = __version__

    @property
    def units(self) -> str:
        return self.pairs.units

    def map(self, uv: Any, z: Any = None) -> np.ndarray:
        """Robot coordinates of pixels ``uv`` at height ``z``.

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Pixels, finite.
        z : float or (N,) array_like, optional
            Height of each point; default: the working height of a single-height model.

        Returns
        -------
        (N, 3) or (3,) ndarray

        ``self.model(uv, z)`` (:meth:`eyetohand.models.Model.__call__`): the checks cost
        O(1) memory and the mapping O(chunk) beyond the output; speed per model in
        ``docs/models.md`` (mapping speed).
        """
        return self.model(uv, z)

    def residuals(self) -> np.ndarray:
        """Mapped minus actual robot position of every calibration pair (N, 3),
        rejected outliers included."""
        return self.model.residuals(self.pairs)

    @property
    def inliers(self) -> np.ndarray:
        """(N,) bool: the pairs the model was fitted to (all but rejected outliers)."""
        rejected = {r["id"] for r in (self.diagnostics.get("outliers") or {}).get("rejected", [])}
        return np.array([i not in rejected for i in self.pairs.ids], dtype=bool)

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
            "optimizer": self.optimizer,
            "history": [float(f) for f in self.history],
            "metrics": self.metrics,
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
            model = Model.from_dict(data["model"])
        except CalibrationFileError as exc:
            raise bad(str(exc)) from None
        hist = data.get("history", [])
        if not isinstance(hist, list) or not all(isinstance(f, (int, float)) for f in hist):
            raise bad("'history' must be a list of numbers")
        cal = cls(model=model, pairs=pairs, optimizer=data["optimizer"], metrics=data["metrics"],
                  history=[float(f) for f in hist], diagnostics=data.get("diagnostics", {}) or {},
                  created=str(data.get("created", "")), eyetohand_version=str(data.get("eyetohand_version", "?")))
        # the parameters must reproduce the stored fit: catches edited or truncated files
        stored = data["metrics"].get("rms")
        if isinstance(stored, (int, float)):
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
        opt = self.optimizer.get("name", "none")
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
        report them by id in ``diagnostics["outliers"]``.

    Returns
    -------
    Calibration
    """
    if not isinstance(pairs, PointPairs):
        raise InputError("`pairs` must be PointPairs (use eyetohand.load_pairs or pairs_from_arrays)")
    run = get_optimizer(optimizer)
    diagnostics: dict[str, Any] = {}
    if model == "auto":
        from .select import choose_model
        selection = choose_model(pairs, optimizer=optimizer, seed=seed, outliers=outliers)
        model = selection.kind
        diagnostics["selection"] = selection.to_dict()
    cls = get_model(model)
    fit_pairs = pairs
    if outliers != "none":
        from .robust import find_outliers
        report = find_outliers(pairs, model, mode=outliers, seed=seed)
        diagnostics["outliers"] = report.to_dict()
        fit_pairs = pairs.subset(report.inliers)
    fitted = cls.fit(fit_pairs)
    res: OptimResult = run(fitted, fit_pairs, seed=seed, settings=settings, progress=progress)
    final = fitted.with_params(res.params)
    diagnostics.update(describe_fit(final, fit_pairs, selection=diagnostics.get("selection")))
    return Calibration(
        model=final, pairs=pairs,
        optimizer={"name": optimizer, "seed": seed, "settings": res.settings,
                   "fitness_start": res.fitness_start, "fitness": res.fitness,
                   "nfev": res.nfev, "message": res.message},
        metrics=residual_metrics(final.residuals(fit_pairs)),  # on the pairs fitted; outliers listed apart
        history=list(res.history),
        diagnostics=diagnostics,
    )


def describe_fit(model: Model, pairs: PointPairs, selection: dict[str, Any] | None = None) -> dict[str, Any]:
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
