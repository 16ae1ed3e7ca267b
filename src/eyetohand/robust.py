"""Outlier rejection: find mis-detected or mis-paired calibration pairs.

:func:`find_outliers` returns an :class:`OutlierReport`; every rejected pair is
listed by id with its residual, nothing is dropped silently.

Method
------
1. **Hypotheses (LMedS-scored random sampling).**  Minimal samples of a
   simple *sampling model* (3 pairs for ``affine``, ``similarity`` and the
   coplanar ``paper``; 4 for every other single-height model, sampled with a
   homography; 6 for multi-height models, sampled with the 3x4 projection),
   every combination when there are at most 2000, else 1000 seeded random
   ones.  Each hypothesis maps every pair; it is scored by the ``h``-th
   smallest squared residual, ``h = floor((n + k + 1) / 2)`` (least median of
   squares, which needs no threshold and resists up to half the pairs being
   wrong).  The best gives a robust noise scale ``sigma0`` (the ``h``-th
   residual over the matching Rayleigh quantile, with the finite-sample
   factor ``1 + 5 / (n - k)`` of Rousseeuw & Leroy) and a first consensus set:
   residual <= 3.03 sigma0 (the 99 % point of a 2-D normal).  A sampling model
   simpler than the target only loosens this first set.
2. **Verification with the target model (re-decided until stable).**  Fit
   the target model on the consensus set (least squares in robot units), then
   test every pair with its *studentized* residual, ``q`` = 2 components::

       in the set:   t^2 = r^2 / ((1 - h_i) s_(i)^2),  ~ q F(q, nu - q)
       outside it:   t^2 = r^2 / ((1 + h_i) s^2),      ~ q F(q, nu)

   ``h_i`` is the pair's leverage from the model's Jacobian (for the linear
   models the exact hat-matrix diagonal), ``nu = q n_in - D`` the residual
   degrees of freedom, ``s^2 = SSE / nu`` the noise variance with the
   degrees-of-freedom correction and ``s_(i)^2`` the same without pair ``i``.
   A pair is an outlier when ``t^2`` exceeds the ``1 - alpha / n`` quantile
   (Bonferroni: family-wise false-alarm rate ``alpha``, default 0.1 %, on clean
   Gaussian data with a linear model).  ``s`` has a floor of 0.01 px expressed
   in robot units (the robot-per-pixel scale of the pairs), so that noiseless
   data do not turn rounding into outliers.  Refit, re-decide, until the set
   stops changing.
3. **Confirmation.**  Every rejection is re-checked with a flexible
   reference model (``lens``, else ``poly3``; ``multiheight-lens`` for
   several heights), verified as in step 2 from the same inlier set; pairs
   it keeps are model misfit, not outliers, and are kept (``note`` says so).
4. **Limits.**  A pair with leverage above 0.999 (it alone fixes some
   parameter) cannot be tested and is kept.  At most half of the pairs may be
   rejected, and the inliers must still determine the model with at least
   one spare pair; otherwise :class:`DegenerateError` says how many pairs
   disagree and which.  With too few pairs to test at all (``nu < 3``) mode
   ``"auto"`` keeps every pair and says so in ``note``; mode ``"ransac"``
   refuses.

The reported ``threshold`` is ``t_crit * s``: the residual (robot units) above
which a pair of zero leverage in the consensus set is rejected.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from .errors import DegenerateError, EyetohandError, InputError
from .models import get_model
from .models.affine import AffineModel, apply_norm, norm_state
from .models.base import height_groups
from .models.base import Model
from .models.homography import HomographyModel
from .models.lens import distortion_state
from .models.multiheight import MultiHeightModel, norm3_state
from .pairs import PointPairs

MODES = ("auto", "ransac")
#: at most this many hypotheses; every combination when there are no more
MAX_HYPOTHESES = 1000
ALL_COMBINATIONS = 2000
#: the noise floor in pixels (converted to robot units with the pairs' scale)
FLOOR_PX = 0.01


@dataclass
class OutlierReport:
    """Which pairs were kept.

    Attributes
    ----------
    inliers : (N,) ndarray of bool
    rejected : list of dict
        ``{"id": str, "residual": float}`` for every rejected pair: 2-norm
        of its residual (robot units) under the model fitted on the inliers.
    threshold : float
        Rejection residual for a pair of zero leverage, robot units.
    sigma : float
        Noise estimate per coordinate (robot units) from the inliers, with the
        degrees-of-freedom correction.
    mode : str
    model : str
    note : str
    """

    inliers: np.ndarray
    rejected: list[dict[str, Any]]
    threshold: float
    sigma: float
    mode: str = "auto"
    model: str = ""
    note: str = ""
    alpha: float = 0.001
    iterations: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_inliers(self) -> int:
        return int(np.sum(self.inliers))

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "model": self.model, "threshold": _f(self.threshold),
                "sigma": _f(self.sigma), "alpha": self.alpha,
                "rejected": [{"id": str(r["id"]), "residual": float(r["residual"])} for r in self.rejected],
                "n_inliers": self.n_inliers, "n_pairs": int(self.inliers.size),
                "iterations": self.iterations, "note": self.note}


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# --------------------------------------------------------------------------- sampling models

class _Sampler:
    """Minimal-sample solver of one simple model, batched over hypotheses."""

    def __init__(self, pairs: PointPairs, kind: str):
        self.kind = kind
        self.pairs = pairs
        if kind == "affine":
            self.k = 3
            uvs, xys = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
            self.model: Model = AffineModel(np.zeros(6), {"uv_norm": uvs, "xy_norm": xys, "z0": 0.0})
            self.src, self.dst = apply_norm(uvs, pairs.uv), apply_norm(xys, pairs.xyz)
        elif kind == "homography":
            self.k = 4
            uvs, xys = norm_state(pairs.uv), norm_state(pairs.xyz[:, :2])
            self.model = HomographyModel(np.zeros(8), {"uv_norm": uvs, "xy_norm": xys, "z0": 0.0})
            self.src, self.dst = apply_norm(uvs, pairs.uv), apply_norm(xys, pairs.xyz)
        else:  # multiheight
            self.k = 6
            ds, n3 = distortion_state(pairs.uv), norm3_state(pairs.xyz)
            self.model = MultiHeightModel(np.zeros(11), {"distortion_norm": ds, "xyz_norm": n3})
            self.src = (pairs.uv - ds[1:]) / ds[0]
            self.dst = n3[0] * (pairs.xyz - n3[1:])

    def params(self, idx: np.ndarray) -> np.ndarray:
        """(K, D) normalised parameters from samples ``idx`` (K, k); NaN rows for degenerate samples."""
        src, dst = self.src[idx], self.dst[idx]                       # (K, k, 2|3)
        K = idx.shape[0]
        with np.errstate(all="ignore"):
            if self.kind == "affine":
                A = np.concatenate([src, np.ones((K, 3, 1))], axis=2)  # (K, 3, 3)
                det = np.linalg.det(A)
                ok = np.abs(det) > 1e-9
                A[~ok] = np.eye(3)
                sol = np.linalg.solve(A, dst[..., :2])                # (K, 3, 2)
                P = np.swapaxes(sol, 1, 2).reshape(K, 6)
            elif self.kind == "homography":
                G = np.zeros((K, 8, 9))
                sh = np.concatenate([src, np.ones((K, 4, 1))], axis=2)
                G[:, 0::2, 0:3] = sh
                G[:, 0::2, 6:9] = -dst[..., :1] * sh
                G[:, 1::2, 3:6] = sh
                G[:, 1::2, 6:9] = -dst[..., 1:2] * sh
                _, sv, vt = np.linalg.svd(G)
                h = vt[:, -1, :]
                ok = sv[:, -1] > 1e-9 * sv[:, 0]                       # 8 equations: rank 8 wanted
                P = h[:, :8] / h[:, 8:9]
            else:
                G = np.zeros((K, 2 * self.k, 12))
                Xh = np.concatenate([dst, np.ones((K, self.k, 1))], axis=2)
                G[:, 0::2, 0:4] = Xh
                G[:, 0::2, 8:12] = -src[..., :1] * Xh
                G[:, 1::2, 4:8] = Xh
                G[:, 1::2, 8:12] = -src[..., 1:2] * Xh
                _, sv, vt = np.linalg.svd(G)
                p = vt[:, -1, :]
                ok = sv[:, -2] > 1e-9 * sv[:, 0]
                P = p[:, :11] / p[:, 11:12]
        P[~ok | ~np.isfinite(P).all(axis=1)] = np.nan
        return P

    def residuals(self, P: np.ndarray) -> np.ndarray:
        """(K, n) residual norms (x, y) of every hypothesis on every pair (inf where undefined)."""
        with np.errstate(all="ignore"):
            out = self.model.forward(P, self.pairs.uv, self.pairs.z)
            r = np.hypot(out[..., 0] - self.pairs.xyz[:, 0], out[..., 1] - self.pairs.xyz[:, 1])
        return np.where(np.isfinite(r), r, np.inf)


def sampler_for(kind: str, pairs: PointPairs) -> str:
    """Name of the sampling model for target ``kind``."""
    if len(height_groups(pairs)) > 1:
        return "multiheight"
    if kind in ("affine", "similarity", "paper"):
        return "affine"
    return "homography"


def _samples(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    if math.comb(n, k) <= ALL_COMBINATIONS:
        return np.array(list(itertools.combinations(range(n), k)), dtype=int)
    return np.argsort(rng.random((MAX_HYPOTHESES, n)), axis=1)[:, :k]


def _lmeds(pairs: PointPairs, kind: str, rng: np.random.Generator, floor: float) -> tuple | None:
    """First consensus set (N,) bool, the robust scale sigma0, the residuals (K, N) of every
    hypothesis and the sample size; None when sampling is impossible."""
    s = _Sampler(pairs, kind)
    n = len(pairs)
    if n < s.k + 3:
        return None
    idx = _samples(n, s.k, rng)
    P = s.params(idx)
    good = np.isfinite(P).all(axis=1)
    if not good.any():
        return None
    r = s.residuals(P[good])                                         # (K, n)
    h = (n + s.k + 1) // 2
    score = np.partition(r, h - 1, axis=1)[:, h - 1]
    best = int(np.argmin(score))
    rb = r[best]
    # h-th smallest of n Rayleigh(sigma) residuals: quantile p = h / n
    p = min(h / n, 0.999)
    sigma0 = float(score[best]) / math.sqrt(-2.0 * math.log1p(-p)) * (1.0 + 5.0 / max(n - s.k, 1))
    sigma0 = max(sigma0, floor)
    return rb <= math.sqrt(stats.chi2.ppf(0.99, 2)) * sigma0, sigma0, r, s.k


# --------------------------------------------------------------------------- target model

def _fit_target(cls: type[Model], pairs: PointPairs) -> Model:
    model = cls.fit(pairs)
    if not getattr(cls, "fit_is_least_squares", False):
        from .optimize.lsq import refine
        model = model.with_params(refine(model, pairs).params)
    return model


def _jacobian(model: Model, pairs: PointPairs) -> tuple[np.ndarray, list[int]]:
    """(N, q, D) Jacobian of the informative residual components, and which components."""
    from .optimize.lsq import _Problem
    prob = _Problem(model, pairs, None, 1)
    J = prob._jac3(model.params)
    comps = [c for c in prob.comps if c < 2] or [0, 1]
    return J[:, comps, :], comps


#: singular values below this fraction of the largest are a gauge freedom (finite differences leave ~1e-10)
RANK_RTOL = 1e-8


def _rank(J: np.ndarray) -> int:
    """Number of parameters the pairs determine, from the (N, q, D) Jacobian."""
    sv = np.linalg.svd(J.reshape(-1, J.shape[-1]), compute_uv=False)
    return int(np.sum(sv > RANK_RTOL * sv[0])) if sv[0] > 0 else 0


def _scale_floor(pairs: PointPairs) -> float:
    """FLOOR_PX pixels in robot units (rms radius of the robot x, y over that of the pixels)."""
    def rms(p: np.ndarray) -> float:
        c = p - p.mean(axis=0)
        return float(np.sqrt(np.mean(np.sum(c * c, axis=1))))
    ru = rms(pairs.uv)
    return FLOOR_PX * rms(pairs.xyz[:, :2]) / ru if ru > 0 else 1e-12


def find_outliers(pairs: PointPairs, model_kind: str, mode: str = "auto", seed: int | None = 0,
                  alpha: float = 0.001) -> OutlierReport:
    """Find the pairs that disagree with ``model_kind`` (see the module docstring).

    Parameters
    ----------
    pairs : PointPairs
    model_kind : str
        Target model (a key of :data:`eyetohand.models.MODELS`).
    mode : {"auto", "ransac"}
        ``"auto"`` keeps every pair when there are too few to test; ``"ransac"``
        refuses then (DegenerateError), and always samples hypotheses.
    seed : int, optional
        Seed of the random samples (used only when there are more than 2000
        combinations); the same seed gives the same report.
    alpha : float
        Family-wise false-alarm rate of the test on clean data.

    Returns
    -------
    OutlierReport

    Raises
    ------
    DegenerateError
        When more than half of the pairs, or so many that the rest cannot
        determine the model, disagree.
    """
    if mode not in MODES:
        raise InputError(f"outlier mode must be one of none, {', '.join(MODES)}; got {mode!r}")
    if not 0 < alpha < 1:
        raise InputError(f"`alpha` must be in (0, 1); got {alpha!r}")
    cls = get_model(model_kind)
    cls.check(pairs)
    n = len(pairs)
    q = 2
    floor = _scale_floor(pairs)
    rng = np.random.default_rng(seed)

    # degrees of freedom of the full fit decide whether anything can be tested
    full = _fit_target(cls, pairs)
    J, _ = _jacobian(full, pairs)
    d_eff = _rank(J)
    if q * n - d_eff < 3 + q or n < cls.min_pairs() + 2:
        msg = (f"too few pairs to detect outliers: {n} pairs for model {model_kind!r} with {d_eff} "
               f"effective parameters leave {q * n - d_eff} degrees of freedom")
        if mode == "ransac":
            raise DegenerateError(msg + "; give more pairs or use outliers='none'")
        return _report(full, pairs, np.ones(n, bool), np.nan, np.nan, mode, model_kind, msg + "; kept every pair",
                       alpha, 0)

    inl = np.ones(n, bool)
    first = _lmeds(pairs, sampler_for(model_kind, pairs), rng, floor)
    if first is None:
        if mode == "ransac":
            raise DegenerateError(f"too few pairs ({n}) to sample hypotheses for model {model_kind!r}")
    else:
        cand = first[0]
        if cand.sum() >= cls.min_pairs() + 1 and _determines(cls, pairs.subset(cand)):
            inl = cand

    inl, model, thr, sigma, it = _verify(cls, pairs, inl, full, floor, alpha, q, model_kind)
    note = ""
    if not inl.all():
        inl, note = _confirm_with_reference(cls, pairs, inl, floor, alpha, q, model_kind)
        model = _fit_target(cls, pairs.subset(inl)) if not inl.all() else full
        _, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
    if first is not None:
        _check_minority(pairs, first[2], first[3], sigma, floor, model_kind)
    return _report(model, pairs, inl, thr, sigma, mode, model_kind, note, alpha, it)


def _verify(cls: type[Model], pairs: PointPairs, inl: np.ndarray, full: Model, floor: float, alpha: float,
            q: int, kind: str) -> tuple[np.ndarray, Model, float, float, int]:
    """Refit ``cls`` on the inliers and re-decide every pair until the set is stable."""
    seen: set[bytes] = set()
    model, thr, sigma, it = full, np.nan, np.nan, 0
    for it in range(1, 31):
        model = _fit_target(cls, pairs.subset(inl)) if not inl.all() else full
        new, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
        if np.array_equal(new, inl) or new.tobytes() in seen:
            break
        seen.add(inl.tobytes())
        _guard(cls, pairs, new, kind)
        inl = new
    _guard(cls, pairs, inl, kind)
    if not inl.all():
        model = _fit_target(cls, pairs.subset(inl))
        _, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
    return inl, model, thr, sigma, it


#: flexible models that confirm a rejection (the first one that can test the pairs is used)
REFERENCES = {"planar": ("lens", "poly3"), "multi": ("multiheight-lens",)}


def _confirm_with_reference(cls: type[Model], pairs: PointPairs, inl: np.ndarray, floor: float, alpha: float,
                            q: int, kind: str) -> tuple[np.ndarray, str]:
    """Keep only the rejections that a flexible reference model confirms.

    A model that cannot represent the data (an affine map under lens
    distortion) has its largest residuals where its misfit is largest; the
    reference (``lens``, else ``poly3``; ``multiheight-lens`` for several
    heights) fits those pairs and does not reject them, while it rejects
    gross errors as the target does.  Without a reference that can test the
    pairs (too few of them), the target's decision stands.
    """
    refs = REFERENCES["multi" if cls.multi_height else "planar"]
    for ref in refs:
        if ref == kind:
            return inl, ""
        rcls = get_model(ref)
        if not _determines(rcls, pairs) or len(pairs) < rcls.min_pairs() + 2:
            continue
        try:
            full = _fit_target(rcls, pairs)
            J, _ = _jacobian(full, pairs)
            d_eff = _rank(J)
            if q * len(pairs) - d_eff < 3 + q or not _determines(rcls, pairs.subset(inl)):
                continue
            rin, *_ = _verify(rcls, pairs, inl, full, floor, alpha, q, ref)
        except EyetohandError:
            continue
        kept = ~inl & rin
        if kept.any():
            ids = ", ".join(pairs.ids[i] for i in np.flatnonzero(kept))
            return inl | kept, (f"{int(kept.sum())} pair(s) (ids {ids}) with large residuals under {kind!r} fit "
                                f"the reference model {ref!r}: kept as model misfit, not outliers")
        return inl, ""
    return inl, ""


def _check_minority(pairs: PointPairs, r: np.ndarray, k: int, sigma: float, floor: float, kind: str) -> None:
    """Refuse when a minority of the pairs agrees far more tightly than the noise estimate allows.

    More than half of the pairs being wrong defeats least median of squares:
    the noise estimate then absorbs the garbage.  The tell is a hypothesis
    that at least ``k + 2`` pairs (its sample and two more) fit within a
    thousandth of that noise estimate (at least 1e-4 px) while they are at
    most half of the pairs.  On clean Gaussian data a pair that close to a
    minimal-sample fit has a probability of about 5e-7, two of them about
    1e-10 per hypothesis.  It catches gross mispairing when the good pairs
    are at least about a thousand times more precise than the garbage.
    """
    n = len(pairs)
    if not np.isfinite(sigma):
        return
    tight = r < max(sigma / 1000.0, floor / 100.0)
    support = tight.sum(axis=1)
    best = int(np.argmax(support))
    m = int(support[best])
    if k + 2 <= m <= n // 2:
        bad = [pairs.ids[i] for i in np.flatnonzero(~tight[best])]
        shown = ", ".join(bad[:10]) + (", ..." if len(bad) > 10 else "")
        raise DegenerateError(
            f"too many outliers for model {kind!r}: only {m} of {n} pairs agree closely with one another; "
            f"the other {n - m} (ids {shown}) disagree - check the pairing of pixels and robot positions")


def _determines(cls: type[Model], pairs: PointPairs) -> bool:
    try:
        cls.check(pairs)
    except EyetohandError:
        return False
    return True


def _guard(cls: type[Model], pairs: PointPairs, inl: np.ndarray, kind: str) -> None:
    n, k = len(pairs), int(np.sum(~inl))
    bad = [pairs.ids[i] for i in np.flatnonzero(~inl)]
    shown = ", ".join(bad[:10]) + (", ..." if len(bad) > 10 else "")
    if k > n // 2:
        raise DegenerateError(
            f"too many outliers: {k} of {n} pairs (ids {shown}) disagree with model {kind!r}; "
            "more than half cannot be rejected - check the pairing of pixels and robot positions")
    if inl.sum() < cls.min_pairs() + 1:
        raise DegenerateError(
            f"too many outliers: {k} of {n} pairs (ids {shown}) disagree with model {kind!r}, and the "
            f"other {int(inl.sum())} cannot determine it with a spare pair (it needs {cls.min_pairs() + 1}); "
            "add pairs or choose a simpler model")
    try:
        cls.check(pairs.subset(inl))
    except EyetohandError as exc:
        raise DegenerateError(f"after rejecting {k} outliers (ids {shown}) the rest is degenerate: {exc}") from None


def _decide(model: Model, pairs: PointPairs, inl: np.ndarray, floor: float, alpha: float,
            q: int) -> tuple[np.ndarray, float, float]:
    """New inlier mask from studentized residuals under ``model`` fitted on ``inl``."""
    n = len(pairs)
    res = model.residuals(pairs)[:, :2]
    r2 = np.sum(res * res, axis=1)
    J, _ = _jacobian(model, pairs)                                    # (n, q, D)
    JS = J[inl].reshape(-1, J.shape[-1])
    u, sv, vt = np.linalg.svd(JS, full_matrices=False)
    keep = sv > RANK_RTOL * sv[0]
    d_eff = int(keep.sum())
    # leverage: trace(J_i (JS^T JS)^+ J_i^T) / q, via the right singular vectors
    W = vt[keep].T / sv[keep]                                         # (D, d_eff)
    Z = J @ W                                                          # (n, q, d_eff)
    h = np.sum(Z * Z, axis=(1, 2)) / q
    nu = q * int(inl.sum()) - d_eff
    sse = float(np.sum(r2[inl]))
    s2 = max(sse / nu, floor ** 2)
    t2 = np.zeros(n)
    crit = np.empty(n)
    testable = np.ones(n, bool)
    ins = np.flatnonzero(inl)
    out = np.flatnonzero(~inl)
    if len(ins):
        one_h = 1.0 - h[ins]
        testable[ins] = one_h > 1e-3
        one_h = np.maximum(one_h, 1e-3)
        s2i = np.maximum((sse - r2[ins] / one_h) / (nu - q), floor ** 2) if nu > q else np.full(len(ins), s2)
        t2[ins] = r2[ins] / (one_h * s2i)
        crit[ins] = q * stats.f.ppf(1 - alpha / n, q, max(nu - q, 1))
    if len(out):
        t2[out] = r2[out] / ((1.0 + h[out]) * s2)
        crit[out] = q * stats.f.ppf(1 - alpha / n, q, nu)
    new = (t2 <= crit) | ~testable
    thr = math.sqrt(q * stats.f.ppf(1 - alpha / n, q, nu)) * math.sqrt(s2)
    return new, thr, math.sqrt(s2)


def _report(model: Model, pairs: PointPairs, inl: np.ndarray, thr: float, sigma: float, mode: str,
            kind: str, note: str, alpha: float, it: int) -> OutlierReport:
    r = np.linalg.norm(model.residuals(pairs), axis=1)
    rejected = [{"id": pairs.ids[i], "residual": float(r[i])} for i in np.flatnonzero(~inl)]
    return OutlierReport(inliers=inl.copy(), rejected=rejected, threshold=float(thr), sigma=float(sigma),
                         mode=mode, model=kind, note=note, alpha=alpha, iterations=it)


# --------------------------------------------------------------------------- calibrated area, conditioning

#: a linear solve losing more than this many digits gets a warning
COND_WARN = 1e6
#: spread across / spread along the main axis below this (but not degenerate) gets a warning
COLLINEAR_WARN = 0.05


def calibrated_hull(uv: np.ndarray) -> np.ndarray:
    """Convex hull (M, 2) of calibration pixels ``uv`` (N, 2), counter-clockwise in (u, v).

    ``cv2.convexHull`` gives the vertex indices (it works in float32); the
    vertices are the original float64 pixels.
    """
    import cv2
    uv = np.asarray(uv, dtype=float)
    idx = cv2.convexHull(uv.astype(np.float32), clockwise=False, returnPoints=False).ravel()
    hull = uv[idx]
    if len(hull) >= 3:
        a = hull - hull.mean(axis=0)
        area2 = np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1])
        if area2 < 0:
            hull = hull[::-1]
    return hull


def inside_hull(hull: np.ndarray, uv: Any, tol_px: float = 1e-6) -> np.ndarray:
    """(N,) bool: pixels ``uv`` (N, 2) inside or on the convex polygon ``hull`` (M, 2, counter-clockwise).

    A point is inside when it is on the inner side of every edge, within
    ``tol_px`` pixels (so the calibration pixels themselves are inside).
    """
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    hull = np.asarray(hull, dtype=float)
    if len(hull) < 3:
        return np.zeros(len(uv), bool)
    a = hull
    e = np.roll(hull, -1, axis=0) - a                                  # (M, 2) edges
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-300)
    out = np.ones(len(uv), bool)
    for s in range(0, len(uv), 1 << 16):                               # bounded (chunk, M) temporaries
        p = uv[s:s + (1 << 16)]
        cross = (e[:, 0] * (p[:, 1, None] - a[:, 1]) - e[:, 1] * (p[:, 0, None] - a[:, 0])) / length
        out[s:s + len(p)] = np.all(cross >= -tol_px, axis=1)
    return out


def conditioning_warnings(model: Model, pairs: PointPairs) -> list[str]:
    """Warnings about a fit that is determined but poorly: nearly collinear
    pixels or robot points, a badly conditioned linear solve."""
    from .pairs import collinearity
    out = []
    for name, pts in (("pixels", pairs.uv), ("robot points", pairs.xyz[:, :2])):
        c = collinearity(pts)
        if c < COLLINEAR_WARN:
            out.append(f"the calibration {name} are nearly on one line (spread across it {c:.2g} of the "
                       "spread along it): the mapping across that line is poorly determined; add pairs "
                       "away from the line")
    cond = model.state.get("condition_number")
    if cond is not None and (not np.isfinite(cond) or cond > COND_WARN):
        out.append(f"the linear solve of model {model.kind!r} is badly conditioned (condition number "
                   f"{cond:.3g} after normalisation): the parameters are poorly determined by these pairs")
    return out
