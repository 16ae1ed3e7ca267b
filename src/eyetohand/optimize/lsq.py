"""Exact least-squares refinement in robot units (``scipy.optimize.least_squares``).

The residuals are mapped minus actual robot coordinates of every pair, in
robot units, for the components that depend on the parameters (x and y; z
too for models whose z output moves with the parameters, like ``paper``).
With the default linear loss the minimum is the minimum of eq. (16), since
eq. (16) is the 2-norm of the same stacked residual vector (plus constant
components).  A robust loss (``soft_l1``, ``huber``, ``cauchy``,
``arctan``) down-weights residuals beyond ``f_scale`` robot units; by default
``f_scale`` is 1.4826 times the median absolute residual component of the
start (a robust noise estimate), with a floor of 1e-9 of the coordinate span.

The Jacobian is by central differences, all 2D perturbed parameter vectors
evaluated in one batched :meth:`Model.forward` call, each step moving the
mapped points by about 1e-5 of the robot coordinates' rms radius.  The result
is never worse than the start in the objective minimised (for the linear
loss: eq. (16)).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError
from ..models.base import Model
from ..pairs import PointPairs
from . import OptimResult, Progress, register_optimizer
from .objective import fitness

LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
DEFAULTS: dict[str, Any] = {"loss": "linear", "f_scale": None, "x_scale": "param", "max_nfev": None,
                            "ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}


def check_settings(settings: dict[str, Any] | None) -> dict[str, Any]:
    """Settings merged over :data:`DEFAULTS`; InputError naming the key when one is bad."""
    if settings is None:
        settings = {}
    if not isinstance(settings, dict):
        raise InputError("lsq settings must be a dict")
    out = dict(DEFAULTS)
    for key, val in settings.items():
        if key == "preset":
            if val not in (None, "default"):
                raise InputError(f"optimizer 'lsq' has no preset {val!r} (presets belong to 'pso')")
            continue
        if key not in DEFAULTS:
            raise InputError(f"unknown lsq setting {key!r}; known settings: {', '.join(DEFAULTS)}")
        if key == "loss":
            if val not in LOSSES:
                raise InputError(f"lsq setting 'loss' must be one of {', '.join(LOSSES)}; got {val!r}")
        elif key == "f_scale":
            if val is not None and (isinstance(val, bool) or not isinstance(val, (int, float))
                                    or not np.isfinite(val) or val <= 0):
                raise InputError(f"lsq setting 'f_scale' must be a positive number (robot units); got {val!r}")
        elif key == "x_scale":
            if val not in ("param", "jac"):
                raise InputError(f"lsq setting 'x_scale' must be 'param' or 'jac'; got {val!r}")
        elif key == "max_nfev":
            if val is not None and (isinstance(val, bool) or not isinstance(val, int) or val < 1):
                raise InputError(f"lsq setting 'max_nfev' must be a positive integer; got {val!r}")
        else:  # tolerances
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not 1e-15 <= val < 1:
                raise InputError(f"lsq setting {key!r} must be a number in [1e-15, 1); got {val!r}")
        out[key] = val
    return out


def _coordinate_scale(pairs: PointPairs) -> float:
    c = pairs.xyz - pairs.xyz.mean(axis=0)
    return float(max(np.sqrt(np.mean(np.sum(c * c, axis=1))), 1e-12))


class _Problem:
    """Residuals and batched central-difference Jacobian of one model on one set of pairs."""

    def __init__(self, model: Model, pairs: PointPairs, progress: Progress | None, max_nfev: int):
        self.model, self.pairs = model, pairs
        self.uv, self.z, self.xyz = pairs.uv, pairs.z, pairs.xyz
        self.progress, self.max_nfev = progress, max_nfev
        self.best = np.inf
        self.history: list[float] = []
        self.n_single = 0
        self.scale = _coordinate_scale(pairs)
        p0 = model.params
        self.h = 1e-5 * self.scale * model.param_scale(pairs)
        self.h = np.where(np.isfinite(self.h) & (self.h > 0), self.h, 1e-8 * np.maximum(np.abs(p0), 1.0))
        # components whose value depends on the parameters (z of a single-height planar model does not)
        J = self._jac3(p0)                                               # (N, 3, D)
        self.comps = [c for c in range(3) if np.any(np.abs(J[:, c, :]) > 0)] or [0, 1]

    def _jac3(self, p: np.ndarray) -> np.ndarray:
        D = p.size
        P = np.concatenate([p + np.diag(self.h), p - np.diag(self.h)])  # (2D, D)
        out = self.model.forward(P, self.uv, self.z)                     # (2D, N, 3)
        self.n_single += 2 * D
        return np.moveaxis((out[:D] - out[D:]) / (2 * self.h[:, None, None]), 0, -1)

    def fun(self, p: np.ndarray) -> np.ndarray:
        r3 = self.model.forward(p, self.uv, self.z) - self.xyz          # (N, 3)
        self.n_single += 1
        f = float(np.sqrt(np.sum(r3 * r3)))
        if np.isfinite(f) and f < self.best:
            self.best = f
        self.history.append(self.best)
        if self.progress is not None:
            self.progress(min(len(self.history), self.max_nfev), self.max_nfev, self.best)
        r = r3[:, self.comps].ravel()
        return np.where(np.isfinite(r), r, 1e150)

    def jac(self, p: np.ndarray) -> np.ndarray:
        J = self._jac3(p)[:, self.comps, :]
        return J.reshape(-1, p.size)


def refine(model: Model, pairs: PointPairs, settings: dict[str, Any] | None = None,
           progress: Progress | None = None) -> OptimResult:
    """Least-squares refinement of ``model.params`` on ``pairs`` (settings as :func:`check_settings`).

    Returns
    -------
    OptimResult
        ``params`` (D,), eq. (16) ``fitness`` there and at the start, the
        best eq. (16) after each residual evaluation as ``history``, the
        number of single-vector model evaluations (residuals and Jacobian
        columns) as ``nfev``, scipy's termination message.
    """
    s = check_settings(settings)
    p0 = np.asarray(model.params, dtype=float)
    D = p0.size
    max_nfev = s["max_nfev"] or 100 * D
    prob = _Problem(model, pairs, progress, max_nfev)
    r0 = prob.fun(p0)
    f_scale = s["f_scale"]
    if s["loss"] != "linear" and f_scale is None:
        f_scale = max(1.4826 * float(np.median(np.abs(r0))), 1e-9 * prob.scale)
    if s["x_scale"] == "jac":
        x_scale: Any = "jac"
    else:
        ps = model.param_scale(pairs)
        x_scale = np.where(np.isfinite(ps) & (ps > 0), ps, 1.0)
    used = {k: v for k, v in s.items()}
    used["f_scale"] = f_scale
    used["max_nfev"] = max_nfev
    if not np.all(np.isfinite(model.forward(p0, pairs.uv, pairs.z))):
        return OptimResult(p0.copy(), float(fitness(model, p0, pairs)), float(fitness(model, p0, pairs)),
                           prob.history, prob.n_single, "the start maps some pair to no finite point; kept", used)
    # Levenberg-Marquardt (MINPACK) copes with the exactly rank-deficient Jacobians of models with a
    # gauge freedom (the paper's B); the trust-region method is needed for robust losses
    method = "lm" if s["loss"] == "linear" and r0.size >= D else "trf"
    res = least_squares(prob.fun, p0, jac=prob.jac, method=method, loss=s["loss"],
                        f_scale=1.0 if f_scale is None else f_scale, x_scale=x_scale,
                        ftol=s["ftol"], xtol=s["xtol"], gtol=s["gtol"], max_nfev=max_nfev)
    used["method"] = method
    f_start = float(fitness(model, p0, pairs))

    def cost(p: np.ndarray) -> float:
        r = (model.forward(p, pairs.uv, pairs.z) - pairs.xyz)[:, prob.comps].ravel()
        if not np.all(np.isfinite(r)):
            return np.inf
        if s["loss"] == "linear":
            return 0.5 * float(r @ r)
        z = (r / f_scale) ** 2
        rho = {"soft_l1": lambda t: 2 * (np.sqrt(1 + t) - 1),
               "huber": lambda t: np.where(t <= 1, t, 2 * np.sqrt(t) - 1),
               "cauchy": np.log1p, "arctan": np.arctan}[s["loss"]](z)
        return 0.5 * f_scale ** 2 * float(np.sum(rho))

    params, msg = res.x, f"{res.message} (scipy status {res.status})"
    if not cost(params) <= cost(p0):
        params, msg = p0.copy(), msg + "; no improvement on the start, start kept"
    return OptimResult(np.asarray(params, dtype=float), float(fitness(model, params, pairs)), f_start,
                       prob.history, prob.n_single, msg, used)


@register_optimizer("lsq", "exact least-squares refinement in robot units (scipy least_squares)")
def run_lsq(model: Model, pairs: PointPairs, *, seed: int | None = None,
            settings: dict[str, Any] | None = None, progress: Progress | None = None) -> OptimResult:
    """Optimizer ``lsq``: :func:`refine` (deterministic; ``seed`` is unused)."""
    return refine(model, pairs, settings, progress)
