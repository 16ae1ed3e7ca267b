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

The Jacobian is by central differences (:func:`eyetohand.core.numerics.central_jacobian`),
all 2D perturbed parameter vectors evaluated in one batched
:meth:`Model.forward` call, each step moving the mapped points by about 1e-6
of the robot coordinates' rms radius (:func:`eyetohand.core.numerics.fd_steps`).  The result
is never worse than the start in the objective minimised (for the linear
loss: eq. (16)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import numerics
from ..models.base import Model
from ..data.pairs import PointPairs
from .base import STATUS_MESSAGES, OptimResult, Progress, make_settings, setting
from .objective import fitness

LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


@dataclass(frozen=True)
class LSQSettings:
    """Settings of the least-squares refinement (``scipy.optimize.least_squares``)."""

    preset: str = setting("default", "the only preset", choices=("default",))
    loss: str = setting("linear", "residual loss; the robust ones down-weight residuals beyond f_scale",
                        choices=LOSSES)
    f_scale: float | None = setting(None, "robust loss scale, robot units (default: 1.4826 x the median "
                                    "absolute residual of the start)", minimum=1e-300, optional=True)
    x_scale: str = setting("param", "'param': the model's parameter scale; 'jac': scipy's Jacobian scaling",
                           choices=("param", "jac"))
    max_nfev: int | None = setting(None, "most residual evaluations (default 100 x parameters)", minimum=1,
                                   optional=True)
    ftol: float = setting(1e-12, "relative tolerance on the cost", minimum=1e-15, below=1.0)
    xtol: float = setting(1e-12, "relative tolerance on the parameters", minimum=1e-15, below=1.0)
    gtol: float = setting(1e-12, "tolerance on the gradient", minimum=1e-15, below=1.0)


class Problem:
    """Residuals and batched central-difference Jacobian of one model on one set of pairs.

    ``comps`` are the residual components that some parameter moves (x and y;
    z too for models whose z output moves, like ``paper``).
    """

    def __init__(self, model: Model, pairs: PointPairs, progress: Progress | None = None, max_nfev: int = 1,
                 scale: np.ndarray | None = None):
        self.model, self.pairs = model, pairs
        self.uv, self.z, self.xyz = pairs.uv, pairs.z, pairs.xyz
        self.progress, self.max_nfev = progress, max_nfev
        self.best = np.inf
        self.history: list[float] = []
        self.n_single = 0
        self.scale = max(numerics.rms_radius(pairs.xyz), 1e-12)
        self.f = model.bound(self.uv, self.z)
        self.h = model.fd_steps(pairs, scale)
        # components whose value depends on the parameters (z of a single-height planar model does not)
        J = self.jac3(model.params)                                      # (N, 3, D)
        self.comps = [c for c in range(3) if np.any(np.abs(J[:, c, :]) > 0)] or [0, 1]

    def jac3(self, p: np.ndarray) -> np.ndarray:
        """(N, 3, D) Jacobian of the mapped points at ``p``."""
        self.n_single += 2 * p.size
        return numerics.central_jacobian(self.f, p, self.h)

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
        J = self.jac3(p)[:, self.comps, :]
        return J.reshape(-1, p.size)


def refine(model: Model, pairs: PointPairs, settings: LSQSettings | None = None,
           progress: Progress | None = None) -> OptimResult:
    """Least-squares refinement of ``model.params`` on ``pairs``.

    Returns
    -------
    OptimResult
        ``params`` (D,), eq. (16) ``fitness`` there and at the start, the
        best eq. (16) after each residual evaluation as ``history``, the
        number of single-vector model evaluations (residuals and Jacobian
        columns) as ``nfev``, a status (:data:`~eyetohand.optimize.base.STATUS_MESSAGES`)
        and scipy's termination message.
    """
    from scipy.optimize import least_squares          # here: keeps `import eyetohand` light

    if not isinstance(settings, LSQSettings):
        settings = make_settings("lsq", LSQSettings, {"default": LSQSettings()}, settings)
    s = dict(settings.__dict__)
    p0 = np.asarray(model.params, dtype=float)
    D = p0.size
    # a model may set its own default (the pinhole camera: its focal length is not determined by a
    # view of one plane straight on, and the fit would crawl along that valley for no gain)
    max_nfev = s["max_nfev"] or getattr(model, "lsq_max_nfev", None) or 100 * D
    ps = model.param_scale(pairs)
    prob = Problem(model, pairs, progress, max_nfev, ps)
    r0 = prob.fun(p0)
    f_scale = s["f_scale"]
    if s["loss"] != "linear" and f_scale is None:
        f_scale = max(1.4826 * float(np.median(np.abs(r0))), 1e-9 * prob.scale)
    if s["x_scale"] == "jac":
        x_scale: Any = "jac"
    else:
        x_scale = np.where(np.isfinite(ps) & (ps > 0), ps, 1.0)
    used = {k: v for k, v in s.items()}
    used["f_scale"] = f_scale
    used["max_nfev"] = max_nfev
    if not np.all(np.isfinite(model.forward(p0, pairs.uv, pairs.z))):
        f0 = float(fitness(model, p0, pairs))
        return OptimResult(p0.copy(), f0, f0, prob.history, prob.n_single, STATUS_MESSAGES[-2], used, status=-2)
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

    params = res.x
    status = 1 if res.status > 0 else -1
    if not cost(params) <= cost(p0):
        params, status = p0.copy(), 5
    msg = f"{STATUS_MESSAGES[status]} ({res.message}, scipy status {res.status})"
    return OptimResult(np.asarray(params, dtype=float), float(fitness(model, params, pairs)), f_start,
                       prob.history, prob.n_single, msg, used, status=status)


def run(model: Model, pairs: PointPairs, *, seed: int | None = None, settings: LSQSettings | None = None,
        progress: Progress | None = None) -> OptimResult:
    """Optimizer ``lsq``: :func:`refine` (deterministic; ``seed`` is unused)."""
    return refine(model, pairs, settings, progress)
