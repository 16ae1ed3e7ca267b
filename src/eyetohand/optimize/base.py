"""What every optimizer shares: the result type, the status table, the settings spec.

Kept apart from the registry (:mod:`eyetohand.optimize`) so that the optimizer
modules import it and the registry imports them, one way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..core.errors import InputError
from ..models.base import Model
from ..data.pairs import PointPairs

#: progress callback: (generation, n_generations, best fitness so far)
Progress = Callable[[int, int, float], None]

#: why an optimizer stopped; ``success`` is ``status >= 0``
STATUS_MESSAGES: dict[int, str] = {
    0: "the linear solution is kept (no optimizer)",
    1: "converged",
    2: "ran the number of generations asked for",
    3: "stopped early: the best fitness stopped improving",
    4: "the linear fit is already the least-squares minimum; nothing to refine",
    5: "no improvement on the start; the start is kept",
    -1: "stopped at the evaluation limit before converging",
    -2: "the start maps some pair to no finite point; the start is kept",
}


@dataclass
class OptimResult:
    """What every optimizer returns, and what a calibration file keeps of it.

    Attributes
    ----------
    params : (D,) ndarray
        Best parameter vector found (never worse than the start).
    fitness : float
        Eq. (16) at ``params``.
    fitness_start : float
        Eq. (16) at the starting (linear) solution.
    history : list of float
        Best fitness after each generation or iteration (empty for ``none``).
    nfev : int
        Number of single-vector objective evaluations.
    message : str
        Why it stopped, in words (the :data:`STATUS_MESSAGES` entry and details).
    settings : dict
        The settings actually used (JSON-serialisable).
    status : int
        A key of :data:`STATUS_MESSAGES`.
    name : str
        The optimizer (a key of :data:`OPTIMIZERS`).
    seed : int or None
        The seed the run was given.
    """

    params: np.ndarray
    fitness: float
    fitness_start: float
    history: list[float] = field(default_factory=list)
    nfev: int = 0
    message: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    status: int = 1
    name: str = ""
    seed: int | None = None

    @property
    def success(self) -> bool:
        """True when the optimizer ended on one of its termination rules (``status >= 0``)."""
        return self.status >= 0

    def to_dict(self) -> dict[str, Any]:
        """The record kept in a calibration file (the parameters and history live beside it)."""
        return {"name": self.name, "seed": self.seed, "settings": self.settings,
                "fitness_start": float(self.fitness_start), "fitness": float(self.fitness),
                "nfev": int(self.nfev), "status": int(self.status), "success": self.success,
                "message": self.message}

    @classmethod
    def from_dict(cls, d: dict[str, Any], params: np.ndarray, history: list[float]) -> "OptimResult":
        """The record of :meth:`to_dict` (schema 1 files have no status: 1 is assumed).

        Raises ValueError naming the field when one has the wrong type."""
        def num(key: str) -> float:
            v = d.get(key, math.nan)
            if v is None:
                return math.nan
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"'optimizer.{key}' must be a number")
            return float(v)
        name = d.get("name", "none")
        if not isinstance(name, str):
            raise ValueError("'optimizer.name' must be a string")
        seed = d.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError("'optimizer.seed' must be an integer or null")
        settings = d.get("settings", {})
        if not isinstance(settings, dict):
            raise ValueError("'optimizer.settings' must be an object")
        status = d.get("status", 1)
        if isinstance(status, bool) or not isinstance(status, int) or status not in STATUS_MESSAGES:
            raise ValueError(f"'optimizer.status' must be one of {', '.join(map(str, STATUS_MESSAGES))}")
        nfev = d.get("nfev", 0)
        if isinstance(nfev, bool) or not isinstance(nfev, int):
            raise ValueError("'optimizer.nfev' must be an integer")
        return cls(np.asarray(params, dtype=float).copy(), num("fitness"), num("fitness_start"), list(history),
                   nfev, str(d.get("message", "")), settings, status, name, seed)


# --------------------------------------------------------------------------- settings

def setting(default: Any, help: str, *, minimum: float | None = None, below: float | None = None,
            choices: tuple | None = None, optional: bool = False) -> Any:
    """A settings-dataclass field that declares its own check (read by :func:`check_settings`):
    ``minimum`` (inclusive) and ``below`` (exclusive) for numbers, ``choices`` for strings,
    ``optional``: ``None`` is allowed."""
    meta = {"help": help, "minimum": minimum, "below": below, "choices": choices, "optional": optional}
    return field(default=default, metadata=meta)


def _check_value(opt: str, f: dataclasses.Field, val: Any) -> Any:
    meta, typ = f.metadata, f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    typ = typ.replace(" | None", "").replace("Optional[", "").rstrip("]")
    if val is None:
        if meta.get("optional"):
            return None
        raise InputError(f"{opt} setting {f.name!r} must not be null")
    where = f"{opt} setting {f.name!r}"
    if typ == "bool":
        if not isinstance(val, (bool, np.bool_)):
            raise InputError(f"{where} must be true or false; got {val!r}")
        return bool(val)
    if typ == "str":
        if meta.get("choices") and val not in meta["choices"]:
            raise InputError(f"{where} must be one of {', '.join(map(str, meta['choices']))}; got {val!r}")
        if not isinstance(val, str):
            raise InputError(f"{where} must be a string; got {val!r}")
        return val
    lo, hi = meta.get("minimum"), meta.get("below")
    rng = (f" >= {lo:g}" if lo is not None else "") + (f" and < {hi:g}" if hi is not None else "")
    if typ == "int":
        if isinstance(val, (bool, np.bool_)) or not isinstance(val, (int, np.integer)) \
                or (lo is not None and val < lo) or (hi is not None and val >= hi):
            raise InputError(f"{where} must be an integer{rng}; got {val!r}")
        return int(val)
    if isinstance(val, (bool, np.bool_)) or not isinstance(val, (int, float, np.integer, np.floating)) \
            or not math.isfinite(val) or (lo is not None and val < lo) or (hi is not None and val >= hi):
        raise InputError(f"{where} must be a finite number{rng}; got {val!r}")
    return float(val)


def make_settings(name: str, settings_cls: type, presets: dict[str, Any], settings: Any = None) -> Any:
    """Checked settings of optimizer ``name`` (an instance of ``settings_cls``) from a dict, an
    instance or None: the preset named by ``"preset"`` (default: the first of ``presets``) with
    the other keys overriding its fields.  InputError names the key and what it must be; the
    checks are those each field declares (:func:`setting`)."""
    if settings is None:
        settings = {}
    if isinstance(settings, settings_cls):
        settings = dataclasses.asdict(settings)
    if not isinstance(settings, dict):
        raise InputError(f"{name} settings must be a dict; got {type(settings).__name__}")
    fields = {f.name: f for f in dataclasses.fields(settings_cls)}
    unknown = sorted(str(k) for k in settings if k not in fields)
    if unknown:
        known = ", ".join(sorted(k for k in fields if k != "preset")) or "none"
        raise InputError(f"unknown {name} setting {unknown[0]!r}; known settings: {known}")
    preset = settings.get("preset")
    if preset is None:
        preset = next(iter(presets))
    if preset not in presets:
        if len(presets) == 1:
            raise InputError(f"optimizer {name!r} has no preset {preset!r} (presets belong to 'pso')")
        raise InputError(f"{name} setting 'preset' must be one of {', '.join(presets)}; got {preset!r}")
    values = {k: _check_value(name, fields[k], v) for k, v in settings.items() if k != "preset"}
    out = dataclasses.replace(presets[preset], **values)
    check = getattr(out, "check", None)
    if callable(check):
        check()
    return out


# --------------------------------------------------------------------------- the spec and the registry

@dataclass(frozen=True)
class OptimizerSpec:
    """One optimizer: what the registry, the CLI, the service and the page know of it.

    Attributes
    ----------
    name, summary : str
    run : callable
        ``run(model, pairs, *, seed, settings, progress) -> OptimResult`` with
        ``settings`` an instance of ``settings_cls`` (already checked).
    settings_cls : type
        Frozen dataclass of the settings, fields made with :func:`setting`.
    presets : dict of str -> settings_cls instance
        Named starting points; ``{"preset": NAME, ...}`` overrides fields of one.
        The first is the default.
    deterministic : bool
        The result does not depend on the seed.
    """

    name: str
    summary: str
    run: Callable[..., OptimResult]
    settings_cls: type
    presets: dict[str, Any]
    deterministic: bool = True

    def settings(self, settings: Any = None) -> Any:
        """Checked settings (an instance of ``settings_cls``): :func:`make_settings`."""
        return make_settings(self.name, self.settings_cls, self.presets, settings)

    def __call__(self, model: Model, pairs: PointPairs, *, seed: int | None = 0, settings: Any = None,
                 progress: Progress | None = None) -> OptimResult:
        """Check ``settings``, then :meth:`run_checked`."""
        return self.run_checked(model, pairs, seed=seed, settings=self.settings(settings), progress=progress)

    def run_checked(self, model: Model, pairs: PointPairs, *, seed: int | None, settings: Any,
                    progress: Progress | None = None) -> OptimResult:
        """Run with ``settings`` already checked (what :meth:`settings` returned), and stamp the
        result with this optimizer's name and the seed (the fit pipeline's entry: it checks once)."""
        res = self.run(model, pairs, seed=seed, settings=settings, progress=progress)
        res.name, res.seed = self.name, seed
        return res


@dataclass(frozen=True)
class NoSettings:
    """The optimizer ``none`` has no settings."""

    preset: str = "default"


