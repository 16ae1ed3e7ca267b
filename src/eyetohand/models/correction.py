"""Smooth residual correction on top of any single-height model: ``<base>+rbf``.

The corrected model maps ``uv -> base(uv; theta) + c(uv)`` with a Gaussian radial-basis
correction of the pixel in robot x, y,

    c(p) = sum_j w_j exp(-(eps |p - p_j|)^2),    p = Hartley-normalised pixel, w_j in R^2,

one centre per calibration pair.  ``theta`` and ``w`` are the penalised least-squares fit

    min  |d - f(theta) - K w|^2 + lambda w^T K w

(``K`` the kernel matrix, the same for x and y), linearised at the base model's least-squares
fit ``theta0``: with ``J`` the base Jacobian there and ``r`` its residuals, ``[w; delta]`` solves
the saddle system

    [K + lambda I   U] [w]   [r]
    [U^T            0] [c] = [0],      theta = theta0 + J^+ U c

(``U`` an orthonormal basis of the columns of ``J``), which is the smoothing RBF of
:class:`scipy.interpolate.RBFInterpolator` with the base model's tangent space in place of its
polynomial (for the ``affine`` base, exactly ``RBFInterpolator(kernel="gaussian", degree=1)``:
the test suite compares the two).  The base is not penalised, so the correction only holds what
the base cannot express; for a base linear in its parameters the fit is exact, for the others
it is one Gauss-Newton step from ``theta0`` (the step is of the size of the correction, so its
second-order error is below 1e-3 of it).

Fitted values are ``H r`` with the hat matrix ``H = [K U] S`` (2N x 2N, pairs interleaved
x, y), so the residual of pair i held out of the fit to the others is exactly (for a linear
base) ``(I - H_ii)^-1 (r - H r)_i`` with ``H_ii`` its 2 x 2 block: leave-one-out without refits,
base refitted included.  ``trace(H)`` is the effective number of parameters of base and
correction together (the base alone: its rank).

Hyper-parameters ``eps`` and ``lambda`` are chosen by that leave-one-out on the calibration pairs
alone among :data:`GRID`, beside "no correction" (the base's own leave-one-out), which wins
unless a smoother predicts the held-out pairs better; then the correction is exactly zero.

Units: pixels are Hartley-normalised, so ``eps`` and ``lambda`` are unit-free; the fit is linear
in the robot points, so robot units in m or mm give the same choice and the same map (scaled).
The model's parameter vector is the base model's; the correction lives in ``state``
(optimizers never move it).  Single-height bases only: at several heights the residual field
depends on z.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from ..core import numerics
from ..core.errors import CalibrationFileError, DegenerateError, InputError
from ..data.pairs import PointPairs
from .base import Model, Sampling, check_state, normalisation
from .forms import OPENCV, floats, rows

#: the kernel (named as in scipy.interpolate.RBFInterpolator)
KERNEL = "gaussian"
#: inverse length scales eps, in normalised-pixel units (the pixels' rms radius is sqrt(2)):
#: length scales 0.7 to 2, from about the spacing of a 4 x 4 grid to the half-width of the view
EPSILONS = (0.5, 0.7, 1.0, 1.4)
#: smoothing lambda (noise variance over the field's, the kernel's diagonal being 1): near
#: interpolation, light, heavy
SMOOTHINGS = (1e-6, 1e-3, 1.0)
#: the leave-one-out grid (eps, lambda); see docs/models.md for how it was set
GRID: list[tuple[float, float]] = [(e, lam) for e in EPSILONS for lam in SMOOTHINGS]
#: suffix of a corrected model's kind
SUFFIX = "+rbf"
#: most pairs a correction is fitted to (the solves are O(N^3), mapping O(N) per point)
MAX_PAIRS = 1000
#: base residuals below this fraction of the robot points' rms radius are rounding: no correction
ROUNDING = 1e-10
#: points per block when mapping (bounds the (block, N) kernel matrix)
BLOCK = 1 << 14


def kernel_matrix(a: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    """``exp(-(eps |a_i - b_j|)^2)`` (len(a), len(b)) for normalised pixels."""
    d2 = np.sum(a * a, axis=1)[:, None] - 2.0 * (a @ b.T) + np.sum(b * b, axis=1)
    np.maximum(d2, 0.0, out=d2)
    d2 *= -(eps * eps)
    return np.exp(d2, out=d2)


def normalised(uv: np.ndarray, norm: Any) -> np.ndarray:
    """Pixels ``uv`` (N, 2) in the normalised frame ``norm = [s, cu, cv]`` (``p = s uv + c``)."""
    s, cu, cv = norm
    return uv * s + np.array([cu, cv])


def base_tangent(base: Model, pairs: PointPairs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(U, s, Vt): orthonormal basis U (2N, r) of the base model's x, y Jacobian columns at its
    parameters (rows interleaved x, y per pair) and the rest of its thin SVD."""
    J = base.jacobian(pairs)[:, :2, :].reshape(2 * len(pairs), -1)
    return numerics.rank_basis(J)


def complement(U: np.ndarray) -> np.ndarray:
    """An orthonormal basis (2N, 2N - r) of the complement of the orthonormal columns ``U``."""
    Qf, _ = np.linalg.qr(U, mode="complete")
    return Qf[:, U.shape[1]:]


class Spectrum:
    """The smoothers of one length scale for every ``lambda`` at once.

    With ``K`` the kernel matrix (the same for x and y, pairs interleaved), ``Q`` (2N, m) an orthonormal
    basis of the complement of the base tangent ``U`` and the eigendecomposition
    ``Q^T K Q = V diag(mu) V^T`` (``M = Q V``), the saddle system of the module docstring
    (``U^T w = 0``, so ``w = Q a``) gives ``w = M diag(1 / (mu + lambda)) M^T r`` and the fitted values
    ``H r = r - lambda w``: so ``H = I - lambda M diag(1 / (mu + lambda)) M^T``, its trace
    ``r + sum mu / (mu + lambda)``, and its 2 x 2 diagonal blocks from the rows of ``M``; one
    eigendecomposition per ``eps`` instead of a solve per ``(eps, lambda)``.
    """

    def __init__(self, p: np.ndarray, Q: np.ndarray, eps: float):
        self.n = len(p)
        self.K = np.kron(kernel_matrix(p, p, eps), np.eye(2))
        B = Q.T @ self.K @ Q
        mu, V = np.linalg.eigh(0.5 * (B + B.T))
        self.mu = np.maximum(mu, 0.0)                  # the kernel is positive definite: rounding only
        self.M = Q @ V
        self.r = 2 * self.n - Q.shape[1]               # the base tangent's rank

    def weights(self, lam: float, r: np.ndarray) -> np.ndarray:
        """``w`` (2N,) for interleaved residuals ``r`` (2N,)."""
        return self.M @ ((self.M.T @ r) / (self.mu + lam))

    def loo(self, lam: float, r: np.ndarray) -> tuple[np.ndarray, float]:
        """Held-out residuals (N, 2) of the smoother with ``lam`` on residuals ``r`` (N, 2)
        (as :func:`loo_residuals`) and the smoother's trace."""
        d = 1.0 / (self.mu + lam)
        res = (lam * self.weights(lam, r.ravel())).reshape(self.n, 2)     # r - H r
        return self.held_out(lam, res), float(self.r + np.sum(self.mu * d))

    def held_out(self, lam: float, res: np.ndarray) -> np.ndarray:
        """Held-out residuals (N, 2) ``(I - H_ii)^-1 res_i`` from the smoother's own residuals
        ``res = r - H r = lambda w`` (N, 2); inf where a block is singular."""
        G = self.M.reshape(self.n, 2, -1)
        B = np.einsum("nak,nbk,k->nab", G, G, lam / (self.mu + lam))      # I - H_ii
        with np.errstate(all="ignore"):
            bad = np.abs(np.linalg.det(B)) < 1e-12
            B[bad] = np.eye(2)
            e = np.linalg.solve(B, res[..., None])[..., 0]
        e[bad] = np.inf
        return e


def loo_residuals(r: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Held-out residuals (N, 2) of the linear smoother ``H`` (2N, 2N) on residuals ``r`` (N, 2):
    ``(I - H_ii)^-1 (r - H r)_i`` with the 2 x 2 diagonal blocks; inf where a block is singular."""
    n = len(r)
    res = (r.ravel() - H @ r.ravel()).reshape(n, 2)
    idx = np.arange(n)
    B = np.eye(2) - H.reshape(n, 2, n, 2)[idx, :, idx, :]              # (N, 2, 2)
    with np.errstate(all="ignore"):
        bad = np.abs(np.linalg.det(B)) < 1e-12
        B[bad] = np.eye(2)
        e = np.linalg.solve(B, res[..., None])[..., 0]
    e[bad] = np.inf
    return e


def loo_rms(e: np.ndarray) -> float:
    """rms of the 2-norms of held-out residuals ``e`` (N, 2)."""
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def fit_correction(base: Model, pairs: PointPairs, grid: Any = None,
                   choice: tuple[float, float] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """The corrected model's base parameters and correction state, fitted to ``pairs``.

    Parameters
    ----------
    base : Model
        The base model's least-squares fit to ``pairs``.
    grid : list of (eps, lambda), optional
        Hyper-parameters to choose from by leave-one-out (default :data:`GRID`).
    choice : (eps, lambda), optional
        Fixed hyper-parameters (no choice); ``lambda = inf``: no correction.

    Returns
    -------
    params : (D,) ndarray
        The base parameters (``theta0 + J^+ U c``; ``theta0`` without correction).
    state : dict
        JSON-ready correction state (fields as in ``docs/calibration-file.md``).
    """
    n = len(pairs)
    T = normalisation(pairs.uv)
    norm = [float(T[0, 0]), float(T[0, 2]), float(T[1, 2])]
    p = normalised(pairs.uv, norm)
    r = -base.residuals(pairs)[:, :2]                                 # actual minus mapped
    U, s, Vt = base_tangent(base, pairs)
    none_loo = loo_rms(loo_residuals(r, U @ U.T))
    best = (none_loo, math.inf, math.inf, float(U.shape[1]))         # (loo, eps, lambda, dof)
    options = [choice] if choice is not None else (GRID if grid is None else grid)
    if loo_rms(r) <= ROUNDING * numerics.rms_radius(pairs.xyz[:, :2]):
        options = []                                # the base fits to rounding: nothing to correct
    if n > MAX_PAIRS:
        raise DegenerateError(f"the residual correction is fitted to at most {MAX_PAIRS} pairs; got {n}")
    Q = None
    spectra: dict[float, Spectrum | None] = {}
    for eps, lam in options:
        if not (math.isfinite(eps) and math.isfinite(lam)) or eps <= 0 or lam < 0:
            continue
        if Q is None:
            Q = complement(U)
        if eps not in spectra:
            try:
                with np.errstate(all="ignore"):
                    spectra[eps] = Spectrum(p, Q, eps)
            except (np.linalg.LinAlgError, ValueError):
                spectra[eps] = None
        sp = spectra[eps]
        if sp is None or not (np.isfinite(sp.mu).all() and np.isfinite(sp.M).all()):
            continue
        if lam == 0 and sp.mu.min() <= 0:
            continue                                   # interpolation with a singular kernel
        with np.errstate(all="ignore"):
            e, dof = sp.loo(lam, r)
        v = loo_rms(e)
        if choice is not None or v < best[0] * (1 - 1e-9):
            best = (v, float(eps), float(lam), dof)
    state: dict[str, Any] = {"kernel": KERNEL, "uv_norm": norm, "loo_rms": best[0], "loo_rms_base": none_loo,
                             "dof": best[3], "base_dof": float(U.shape[1])}
    if not math.isfinite(best[2]):
        state.update(kernel="none", epsilon=None, smoothing=None, centres=[], weights=[])
        return base.params.copy(), state
    sp = spectra[best[1]]
    w2 = sp.weights(best[2], r.ravel())
    # U c = r - (K + lambda I) w: the base's share of the fit, in its tangent space
    c = U.T @ (r.ravel() - sp.K @ w2 - best[2] * w2)
    w = w2.reshape(n, 2)
    params = base.params + (Vt.T / s) @ c
    state.update(epsilon=best[1], smoothing=best[2], centres=p.tolist(), weights=w.tolist())
    return params, state


def _finite_rows(v: Any, rows: int | None) -> bool:
    if not isinstance(v, list) or (rows is not None and len(v) != rows):
        return False
    for row in v:
        if not (isinstance(row, list) and len(row) == 2):
            return False
        for x in row:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not abs(x) < 1e308 \
                    or not math.isfinite(float(x)):
                return False
    return True


def check_correction(kind: str, c: Any) -> None:
    """CalibrationFileError unless ``c`` is a well-formed correction state (field named)."""
    where = f"'model.state.correction' of model {kind!r}"
    if not isinstance(c, dict):
        raise CalibrationFileError(f"{where} must be an object")
    k = c.get("kernel")
    if k not in ("none", KERNEL):
        raise CalibrationFileError(f"{where}: 'kernel' is {k!r}; one of none, {KERNEL}")
    check_state(kind + " correction", c, {"uv_norm": 3}, {"dof": "number", "base_dof": "number",
                                                         "loo_rms": "number", "loo_rms_base": "number"})
    if not c["uv_norm"][0] > 0:
        raise CalibrationFileError(f"{where}: 'uv_norm' scale must be positive")
    if k == "none":
        for key in ("centres", "weights"):
            if c.get(key, []) != []:
                raise CalibrationFileError(f"{where}: '{key}' must be empty when the kernel is 'none'")
        return
    for key, lo in (("epsilon", 0.0), ("smoothing", -1.0)):
        v = c.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) < 1e308 \
                or not math.isfinite(float(v)) or not v > lo or (key == "smoothing" and v < 0):
            raise CalibrationFileError(f"{where}: '{key}' must be a {'positive' if lo == 0 else 'non-negative'} "
                                       "finite number")
    centres = c.get("centres")
    if not _finite_rows(centres, None) or len(centres) == 0:
        raise CalibrationFileError(f"{where}: 'centres' must be a non-empty list of [u, v] finite numbers")
    n = len(centres)
    if not _finite_rows(c.get("weights"), n):
        raise CalibrationFileError(f"{where}: 'weights' must be {n} rows of 2 finite numbers (one per centre)")


class Evaluator:
    """Vectorised evaluation of a stored correction (arrays built once)."""

    def __init__(self, c: dict[str, Any]):
        self.none = c.get("kernel", "none") == "none"
        if self.none:
            return
        self.norm = [float(v) for v in c["uv_norm"]]
        self.eps = float(c["epsilon"])
        self.centres = np.asarray(c["centres"], float)
        self.w = np.asarray(c["weights"], float)

    def __call__(self, uv: np.ndarray) -> np.ndarray:
        """Correction (N, 2) at pixels ``uv`` (N, 2), :data:`BLOCK` points at a time.

        ``exp(-e |p - c|^2) = exp(-e |p|^2) exp(2e p.c) exp(-e |c|^2)``: one exponential per
        point and centre, the two other factors folded into the weights and the result (3x
        fewer passes over the (block, N) matrix than forming the distances); blocks whose
        largest ``2e |p| |c|`` could overflow use the distances."""
        out = np.zeros((len(uv), 2))
        if self.none:
            return out
        e = self.eps * self.eps
        c = self.centres
        wc = self.w * np.exp(-e * np.sum(c * c, axis=1))[:, None]
        ct = (2.0 * e) * c.T
        cmax = float(np.sqrt(np.max(np.sum(c * c, axis=1))))
        for s in range(0, len(uv), BLOCK):
            p = normalised(uv[s:s + BLOCK], self.norm)
            p2 = np.sum(p * p, axis=1)
            if 2.0 * e * float(np.sqrt(p2.max())) * cmax > 600.0:
                K = kernel_matrix(p, c, self.eps)
                np.matmul(K, self.w, out=out[s:s + BLOCK])
                continue
            M = p @ ct
            np.exp(M, out=M)
            blk = np.matmul(M, wc, out=out[s:s + BLOCK])
            blk *= np.exp(-e * p2)[:, None]
        return out


class CorrectedModel(Model):
    """Base model plus a smooth residual correction (see the module docstring).

    Subclasses are made per base by :func:`corrected` (``kind = base.kind + "+rbf"``).
    ``state`` holds ``base`` (the base model's state), ``correction`` and the common fields.
    """

    base: ClassVar[type[Model]]
    #: the refinements of the base apply at fit time; the stored map is not refined again
    fit_is_least_squares = True
    smoother = True
    opencv_refusal = ("a residual correction (a sum of Gaussian radial basis functions of the pixel) is no "
                      "OpenCV function")

    def __init__(self, params: Any, state: dict[str, Any] | None = None):
        super().__init__(params, state)
        self.base_model = self.base(self.params, self.state.get("base", {}))
        self._eval = Evaluator(self.state.get("correction", {"kernel": "none"}))

    @classmethod
    def min_pairs(cls) -> int:
        return cls.base.min_pairs()

    @classmethod
    def outlier_target(cls) -> type[Model]:
        """The base: a calibration of the corrected model keeps its base's inliers."""
        return cls.base

    @classmethod
    def sampling(cls, pairs: PointPairs) -> Sampling:
        """The base's (the correction holds what the base cannot; outliers are the base's)."""
        return cls.base.sampling(pairs)

    @classmethod
    def check(cls, pairs: PointPairs) -> None:
        cls.base.check(pairs)

    @classmethod
    def _fit(cls, pairs: PointPairs, **options: Any) -> "CorrectedModel":
        """The correction of ``base_model``'s residuals (:func:`fit_correction`).  Options:
        ``base_model`` (the base fitted to these pairs; :func:`eyetohand.fitting.pipeline.fit_model` gives it
        the base's least-squares fit, a bare ``fit`` the base's own linear fit), ``choice``
        ((eps, lambda): fixed hyper-parameters), ``grid``."""
        unknown = set(options) - {"choice", "base_model", "grid"}
        if unknown:
            raise TypeError(f"model {cls.kind!r} takes the options choice, base_model, grid; got "
                            f"{', '.join(sorted(unknown))}")
        if len(pairs) > MAX_PAIRS:
            raise DegenerateError(f"model {cls.kind!r} fits its correction to at most {MAX_PAIRS} pairs; "
                                  f"got {len(pairs)}")
        base = options.get("base_model") or cls.base.fit(pairs)
        if not isinstance(base, cls.base):
            raise TypeError(f"`base_model` of model {cls.kind!r} must be a fitted {cls.base.kind!r} model")
        params, corr = fit_correction(base, pairs, grid=options.get("grid"), choice=options.get("choice"))
        state = {k: v for k, v in base.state.items() if k in ("z0", "z_tol")}
        state.update({"condition_number": base.state.get("condition_number"), "base": dict(base.state),
                      "correction": corr,
                      "solve": f"{cls.base.kind} least squares, then a Gaussian smoothing RBF of its residuals "
                               "(base tangent unpenalised; eps, lambda by leave-one-out)"})
        return cls(params, state)

    @property
    def names(self) -> list[str]:
        return self.base_model.names

    #: a smoother nearly interpolates its pairs: the residuals worth showing are held out
    pair_residual_kind = "leave-one-out"

    @property
    def dof(self) -> float:
        """Effective number of parameters of base and correction (trace of the hat matrix)."""
        return float(self.state["correction"].get("dof", self.n_params))

    @property
    def effective_params(self) -> float:
        return self.dof

    def size_text(self) -> str:
        return (f"{self.dof:.1f} effective parameters: {self.base.kind}'s {self.n_params} and a "
                "residual correction")

    def pair_residuals(self, pairs: PointPairs) -> np.ndarray:
        """Leave-one-out residuals (N, 3) on ``pairs``, the pairs the model was fitted to, in their
        order: each pair's mapped position by the smoother fitted to the others (same
        hyper-parameters and pixel normalisation, base refitted) minus its actual one, in closed
        form (:meth:`Spectrum.held_out`, the hat matrix's 2 x 2 diagonal blocks at the stored base
        parameters); z as :meth:`residuals`.  For a base linear in its parameters this is exact;
        otherwise to first order (the tests compare with refits)."""
        c = self.state["correction"]
        out = self.residuals(pairs)
        n = len(pairs)
        U = base_tangent(self.base_model, pairs)[0]
        if c.get("kernel", "none") == "none":
            # no correction: the base's own least-squares leave-one-out
            out[:, :2] = -loo_residuals(-out[:, :2], U @ U.T)
            return out
        centres = np.asarray(c["centres"], float)
        if len(centres) != n or not np.allclose(centres, normalised(pairs.uv, c["uv_norm"]), rtol=0, atol=1e-9):
            raise ValueError(f"model {self.kind!r}: the leave-one-out residuals are those of the {len(centres)} "
                             f"pairs it was fitted to; got {n} other pairs")
        lam = float(c["smoothing"])
        # the smoother's residuals are lambda w exactly (the stored weights); the base's
        # linearisation error in the mapped training residuals would be magnified by (I - H_ii)^-1
        res = lam * np.asarray(c["weights"], float)
        with np.errstate(all="ignore"):
            sp = Spectrum(centres, complement(U), float(c["epsilon"]))
        out[:, :2] = -sp.held_out(lam, res)
        return out

    def inverse_start(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Newton's start: the base model's inverse (its pixels, NaN where it has none)."""
        return self.base_model._inverse(xy, z, None)[0]

    def correction(self, uv: np.ndarray) -> np.ndarray:
        """The correction (N, 2) in robot x, y at pixels ``uv`` (N, 2)."""
        return self._eval(np.asarray(uv, float))

    def flat_form(self) -> dict[str, Any]:
        """The base's flat form, then the correction: its kernel, inverse length scale, pixel
        normalisation, centres and weights, and the formula's last step that adds it."""
        out = self.base_model.flat_form()
        c = self.state["correction"]
        out["form"] = out["form"] + SUFFIX
        out["correction_kernel"] = c["kernel"]
        if c["kernel"] == "none":
            out["formula"] += ("; no residual correction (none predicted the held-out pairs better): the map is "
                               "the base's")
            return out
        out.update({"correction_epsilon": float(c["epsilon"]), "correction_uv_norm": floats(c["uv_norm"]),
                    "correction_centres": rows(c["centres"]), "correction_weights": rows(c["weights"])})
        out["formula"] += ("; then the residual correction (Gaussian radial basis functions of the pixel, length "
                           "scale 1/correction_epsilon in normalised pixels): pu = n0*u + n1, pv = n0*v + n2 with "
                           "[n0, n1, n2] = correction_uv_norm; for every centre j, [cu_j, cv_j] = "
                           "correction_centres[j] and [wx_j, wy_j] = correction_weights[j], k_j = "
                           "exp(-correction_epsilon^2 * ((pu - cu_j)^2 + (pv - cv_j)^2)); x = x + sum_j wx_j*k_j; "
                           "y = y + sum_j wy_j*k_j; z unchanged")
        return out

    def domain_check(self, uv: np.ndarray, z: np.ndarray) -> tuple[int, str] | None:
        """The base model's domain (the correction is defined everywhere)."""
        return self.base_model.domain_check(uv, z)

    def forward(self, params: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        out = self.base_model.forward(params, uv, z)
        if not self._eval.none:
            out[..., :2] += self._eval(uv)
        return out

    @classmethod
    def from_state(cls, params: np.ndarray, state: dict[str, Any]) -> "Model":
        """The stored model: ``base`` checked by the base's own ``from_state``, ``correction`` by
        :func:`check_correction`."""
        if not isinstance(state, dict):
            raise CalibrationFileError("'model.state' must be an object")
        if "base" not in state:
            raise CalibrationFileError(f"'model.state.base' of model {cls.kind!r} is missing")
        if "correction" not in state:
            raise CalibrationFileError(f"'model.state.correction' of model {cls.kind!r} is missing")
        if np.size(params) != cls.n_parameters():
            raise CalibrationFileError(f"model {cls.kind!r} has {cls.n_parameters()} parameters (its base's); "
                                       f"the file has {np.size(params)}")
        cls.base.from_state(params, state["base"])
        check_correction(cls.kind, state["correction"])
        check_state(cls.kind, state, {}, {"z0": "number", "z_tol": "number", "condition_number": "number?",
                                          "solve": "str"})
        return cls(params, state)


_CLASSES: dict[str, type[CorrectedModel]] = {}


def corrected(base: type[Model]) -> type[CorrectedModel]:
    """The corrected-model class of ``base`` (one class per base, made once)."""
    if issubclass(base, CorrectedModel):
        raise InputError(f"model {base.kind!r} is already corrected")
    if base.multi_height:
        raise InputError(f"model {base.kind!r} maps several heights; the residual correction is a "
                         "function of the pixel and holds at one height only")
    kind = base.kind + SUFFIX
    if kind not in _CLASSES:
        _CLASSES[kind] = type(f"Corrected{base.__name__}", (CorrectedModel,), {
            "kind": kind, "base": base, "height_mode": base.height_mode, "param_names": base.param_names,
            # every format of the base but OpenCV's (opencv_refusal): a correction is no OpenCV function
            "export_formats": tuple(f for f in base.export_formats if f != OPENCV),
            "summary": f"{base.kind} plus a smooth residual correction (smoothing RBF of the pixel, "
                       "leave-one-out hyper-parameters)",
            "__module__": __name__})
    return _CLASSES[kind]
