"""How accurate is a fitted calibration: noise level, parameter covariance, predicted error.

What this covers
----------------
The random error of the *fitted mapping* caused by measurement noise in the
calibration pairs (pixel detection noise and robot repeatability during
calibration), propagated through the least-squares fit to first order:

* the noise level from the residuals with the degrees-of-freedom correction,
  ``sigma^2 = SSR / (m - p)``, with ``m`` the residual components that carry
  information (x and y of every pair for the planar models: components that
  no parameter moves are left out) and ``p`` the number of identifiable
  parameters (the rank of the Jacobian; the paper model has redundant ones);
* the parameter covariance ``C = sigma^2 (J^T J)^+`` with ``J`` (m, D) the
  Jacobian of the robot-space residuals (numeric, central differences,
  evaluated for all perturbed parameter vectors in one batched
  :meth:`Model.forward` call);
* the predicted 1-sigma error of the mapped point at any pixel,
  ``sqrt(trace(J_pix C J_pix^T))`` (radial: the rms length of the error
  vector), in robot units, and a map of it over the image.

What it does not cover
----------------------
* model bias: a model too simple for the lens or the perspective has a
  systematic error that the residuals show but the covariance does not (the
  cross-validation estimate of :mod:`eyetohand.fitting.crossval` does include it);
* the robot's repeatability when it later moves to a mapped point;
* the detection error of the new point itself (a pixel measured with noise
  ``s`` px adds about ``s`` times the local scale in robot units);
* outliers left in the data, and errors in the stated height ``z``.

The noise is assumed independent, zero-mean and of one size in x and y;
sigma is per coordinate (the rms length of a 2-D error vector is
``sqrt(2) * sigma``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import numerics
from ..data.pairs import PointPairs
from ..models.base import Model
from .crossval import cv_estimate


def jacobian(model: Model, uv: np.ndarray, z: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian (N, 3, D) of the mapped points ``uv`` (N, 2) at heights ``z``
    (N,) w.r.t. the parameters, steps ``h`` (D,) (:func:`eyetohand.core.numerics.central_jacobian`)."""
    return numerics.central_jacobian(model.bound(uv, z), model.params, h)


@dataclass
class FitUncertainty:
    """Noise level and parameter covariance of a fitted model.

    Attributes
    ----------
    sigma : float
        Noise per robot coordinate, robot units, ``sqrt(SSR / dof)``.
    dof : int
        ``m - p``.
    m : int
        Residual components that carry information.
    p : int
        Identifiable parameters (rank of the Jacobian).
    ssr : float
        Sum of squared residuals over those components.
    cov : (D, D) ndarray
        Parameter covariance ``sigma^2 (J^T J)^+`` (symmetric).
    components : (3,) bool ndarray
        Which of x, y, z are used (x and y).
    steps : (D,) ndarray
        Finite-difference steps used.
    """

    model: Model
    sigma: float
    dof: int
    m: int
    p: int
    ssr: float
    cov: np.ndarray
    components: np.ndarray
    steps: np.ndarray

    def predicted_error(self, uv: Any, z: Any = None) -> np.ndarray:
        """Predicted 1-sigma radial error (N,) of the mapped point at pixels ``uv`` (N, 2).

        ``sqrt(trace(J_pix C J_pix^T))`` over the informative components, in
        robot units: the rms length of the error vector that the calibration
        noise puts on the mapped point (see the module docstring for what it
        leaves out).  ``z`` as for :meth:`Model.__call__`.
        """
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        zz = self.model.heights_for(z, len(uv))
        out = np.empty(len(uv))
        for s in range(0, len(uv), 4096):                    # bounded memory for big grids
            J = jacobian(self.model, uv[s:s + 4096], zz[s:s + 4096], self.steps)[:, self.components, :]
            # trace(J C J^T) per point = sum_k sum_ij J_ki C_ij J_kj
            out[s:s + 4096] = np.sqrt(np.maximum(np.einsum("nki,ij,nkj->n", J, self.cov, J), 0.0))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"noise_sigma": float(self.sigma), "dof": int(self.dof), "n_residuals": int(self.m),
                "n_params_identifiable": int(self.p), "ssr": float(self.ssr)}


def fit_uncertainty(pairs: PointPairs, model: Model) -> FitUncertainty:
    """Noise level (degrees-of-freedom corrected) and parameter covariance of
    ``model`` fitted to ``pairs`` (see the module docstring).

    Parameters
    ----------
    model : Model
        A fitted model (at its least-squares solution for the covariance to mean
        what it says).
    pairs : PointPairs
        The pairs it was fitted to (inliers only).

    Returns
    -------
    FitUncertainty
        ``sigma`` is NaN when there are no degrees of freedom left.
    """
    h = model.fd_steps(pairs)
    J = jacobian(model, pairs.uv, pairs.z, h)                # (N, 3, D)
    # x and y carry the information: z is the given height (multi-height models) or the
    # constant working height, which a single-height model's z output (the paper model's)
    # reproduces without telling anything about the noise
    comp = np.array([True, True, False])
    r = model.residuals(pairs)[:, comp]                      # (N, k)
    Jm = J[:, comp, :].reshape(-1, J.shape[-1])               # (m, D)
    m = Jm.shape[0]
    # rank-revealing pseudo-inverse: redundant parameters (the paper model's) get no variance
    _, sk, Vk = numerics.rank_basis(Jm)
    p = int(sk.size)
    ssr = float(np.sum(r * r))
    # a smoother (a residual-corrected model ``<base>+rbf``) spends its effective number of
    # parameters (trace of its hat matrix), not the base's, on the pairs
    dof = m - int(math.ceil(model.dof - 1e-9)) if model.smoother else m - p
    sigma = float(np.sqrt(ssr / dof)) if dof > 0 else float("nan")
    cov = (Vk.T / sk ** 2) @ Vk * (sigma ** 2 if dof > 0 else np.nan)
    cov = 0.5 * (cov + cov.T)
    return FitUncertainty(model, sigma, dof, m, p, ssr, cov, comp, h)


def image_grid(pairs: PointPairs, shape: tuple[int, int] = (60, 80), margin: float = 0.15,
               size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel grid ``(U, V)``, each (rows, cols), over the image area.

    The area is ``[0, width-1] x [0, height-1]`` when ``size = (width, height)``
    is known, else the bounding box of the calibration pixels grown by
    ``margin`` of its size on each side (and not below 0).
    """
    if size is not None:
        lo = np.array([0.0, 0.0])
        hi = np.array([size[0] - 1.0, size[1] - 1.0])
    else:
        lo, hi = pairs.uv.min(0), pairs.uv.max(0)
        pad = margin * (hi - lo)
        lo, hi = np.maximum(lo - pad, 0.0), hi + pad
    u = np.linspace(lo[0], hi[0], shape[1])
    v = np.linspace(lo[1], hi[1], shape[0])
    return np.meshgrid(u, v)


def error_map(unc: FitUncertainty, pairs: PointPairs, shape: tuple[int, int] = (60, 80),
              z: float | None = None, margin: float = 0.15,
              size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted 1-sigma error on a pixel grid (:func:`image_grid`).

    Returns
    -------
    U, V, E : (rows, cols) ndarrays
        Pixel coordinates and the predicted error there, robot units.
    """
    U, V = image_grid(pairs, shape, margin, size)
    zz = z
    if unc.model.multi_height and z is None:
        zz = float(np.mean(pairs.z))           # a multi-height model needs a height: the mean one
    E = unc.predicted_error(np.column_stack([U.ravel(), V.ravel()]), zz).reshape(U.shape)
    return U, V, E


#: how an expected error was obtained (:attr:`ExpectedError.method`)
EXPECTED_METHODS = ("cross-validation", "leave-one-out", "predicted", "none")


@dataclass(frozen=True)
class ExpectedError:
    """A calibration's expected error on new points, and how it was obtained: the one error
    figure that stands for a calibration wherever one is shown (:func:`expected_error`).

    Attributes
    ----------
    rms : float or None
        The expected rms 2-norm error of a mapped new point against the robot's, robot units;
        None when the calibration holds no estimate (``note`` says why).
    method : str
        One of :data:`EXPECTED_METHODS`: ``cross-validation`` (held-out pairs, refitted without
        them: model bias and the new point's noise included), ``leave-one-out`` (a smoother's
        closed-form leave-one-out at its chosen smoothing, when no cross-validation is stored:
        optimistic, the smoothing was chosen on it), ``predicted`` (the uncertainty model:
        ``sqrt(2 sigma^2 + p^2)``, ``p`` the rms predicted 1-sigma map error at the calibration
        pixels; no model bias), ``none``.
    scheme : str or None
        The cross-validation scheme (``leave-one-out``, ``10-fold``).
    se : float or None
        Standard error of a cross-validation rms.
    max : float or None
        Largest held-out error of a cross-validation.
    training_rms : float
        rms of the fit's own residuals on the pairs fitted (smaller than the error on new
        points; nearly zero for a smoother).
    note : str
        Why there is no estimate (``method`` none), else empty.
    """

    rms: float | None
    method: str
    training_rms: float
    scheme: str | None = None
    se: float | None = None
    max: float | None = None
    note: str = ""

    @property
    def how(self) -> str:
        """How the figure was obtained, in a few words (``leave-one-out``, ``10-fold
        cross-validation``, ``predicted from the fit's noise``, ...)."""
        if self.method == "cross-validation":
            return self.scheme if self.scheme == "leave-one-out" else f"{self.scheme or 'k-fold'} cross-validation"
        if self.method == "leave-one-out":
            return "closed-form leave-one-out at the chosen smoothing"
        if self.method == "predicted":
            return "predicted from the fit's noise, no cross-validation"
        return "training rms, no held-out estimate"

    def text(self, fmt: Any, units: str) -> str:
        """``expected error on new points 0.0199 mm rms (leave-one-out)``; without an estimate,
        ``no expected error on new points (why); training rms ...``.  ``fmt(values)`` formats
        lengths (:func:`eyetohand.core.formatting.format_lengths` with the unit)."""
        if self.rms is None:
            return (f"training rms {fmt([self.training_rms])[0]} {units}, no held-out estimate of the error on "
                    f"new points" + (f" ({self.note})" if self.note else ""))
        return f"expected error on new points {fmt([self.rms])[0]} {units} rms ({self.how})"

    def to_dict(self) -> dict[str, Any]:
        return {"rms": self.rms, "method": self.method, "how": self.how, "scheme": self.scheme, "se": self.se,
                "max": self.max, "training_rms": self.training_rms, "note": self.note}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ExpectedError":
        """The record of :meth:`to_dict` (``how`` is derived, not read)."""
        return cls(d["rms"], d["method"], d["training_rms"], d.get("scheme"), d.get("se"), d.get("max"),
                   d.get("note", ""))


def expected_error(diagnostics: Any, training_rms: float, smoother_loo: float | None = None) -> ExpectedError:
    """The expected error on new points of a calibration, from what its file stores.

    In order: the cross-validation estimate (``diagnostics["cv"]``: the model choice's, or
    computed for a named model by :func:`describe`, :func:`eyetohand.fitting.crossval.cv_estimate`); for a smoother without one, its
    closed-form leave-one-out rms ``smoother_loo`` (``model.state.correction.loo_rms``); for a
    parametric model, the uncertainty model's prediction ``sqrt(2 sigma^2 + p^2)``
    (``diagnostics["uncertainty"]``); else none, with the training rms and the reason.

    Parameters
    ----------
    diagnostics : dict
        The calibration's ``diagnostics`` (files of any schema version; missing fields are
        read as absent).
    training_rms : float
        ``metrics.rms``.
    smoother_loo : float, optional
        A smoother's stored closed-form leave-one-out rms (None for a parametric model).
    """
    d = diagnostics if isinstance(diagnostics, dict) else {}

    def num(v: Any) -> float | None:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return float(v) if ok else None

    train = float(training_rms)
    cv = d.get("cv") if isinstance(d.get("cv"), dict) else {}
    rms = num(cv.get("rms"))
    if rms is not None:
        return ExpectedError(rms, "cross-validation", train, scheme=cv.get("scheme") or None,
                             se=num(cv.get("se")), max=num(cv.get("max")))
    notes = [str(n) for n in (cv.get("note"), d.get("uncertainty_note")) if n]
    if smoother_loo is not None:
        loo = num(smoother_loo)
        if loo is not None:
            return ExpectedError(loo, "leave-one-out", train, scheme="leave-one-out")
    else:
        unc = d.get("uncertainty") if isinstance(d.get("uncertainty"), dict) else {}
        sigma, pe = num(unc.get("noise_sigma")), num(unc.get("predicted_error_rms_at_pairs"))
        if sigma is not None and pe is not None:
            return ExpectedError(float(np.sqrt(2 * sigma ** 2 + pe ** 2)), "predicted", train)
        if unc:
            notes.append("no degrees of freedom left for a noise estimate")
    if not notes:
        notes = ["the file holds neither a cross-validation nor a noise estimate"]
    return ExpectedError(None, "none", train, note="; ".join(dict.fromkeys(notes)))


def describe(model: Model, pairs: PointPairs, cv: bool = True, selection: Any = None) -> dict[str, Any]:
    """The uncertainty diagnostics stored in a calibration file (JSON-able).

    ``noise_sigma`` and ``dof`` (:func:`fit_uncertainty`), ``uncertainty``
    (those plus the predicted error at the calibration pixels), and ``cv``:
    the cross-validation estimate of the error on new points, taken from
    ``selection`` (a :class:`~eyetohand.fitting.choice.Selection`) when the model was
    chosen automatically, else computed (:func:`cv_estimate`) when ``cv``.
    """
    out: dict[str, Any] = {}
    if selection is not None:
        row = selection.chosen_row()
        if row is not None and row.ok and row.model == model.kind:
            out["cv"] = {"scheme": selection.scheme, "refine": selection.refine, "rms": row.cv_rms,
                         "se": row.cv_se, "max": row.max, "n": selection.n_scored, "source": "model selection"}
            cv = False
    if model.smoother:
        # a smoother: its error at a new point is not the propagation of a parameter covariance
        out["uncertainty_note"] = ("not computed for a residual-corrected model (a smoother); the "
                                   "cross-validation error is its error estimate")
        if cv:
            out["cv"] = cv_estimate(pairs, model)
        return out
    try:
        unc = fit_uncertainty(pairs, model)
    except Exception as exc:  # never fail a calibration over its error report
        out["uncertainty_note"] = f"not computed: {exc}"
        return out
    d = unc.to_dict()
    if np.isfinite(unc.sigma):
        pe = unc.predicted_error(pairs.uv, pairs.z if model.multi_height else None)
        d["predicted_error_rms_at_pairs"] = float(np.sqrt(np.mean(pe ** 2)))
        d["predicted_error_max_at_pairs"] = float(pe.max())
    else:
        d["noise_sigma"] = None
    out["uncertainty"] = d
    out["noise_sigma"] = d["noise_sigma"]
    out["dof"] = d["dof"]
    if cv:
        out["cv"] = cv_estimate(pairs, model)
    return out
