# Long: the outlier search is one procedure, specified in the docstring below (about 75 lines); its
# sampling, consensus, test and reference confirmation share that docstring's constants.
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
   simpler than the target only loosens this first set.  For a target with lens
   terms the homography also samples the pixels undistorted by ``lens-k1``
   fitted to that first set, and the sampling with the smaller least median of
   squares is kept (under a strong lens the raw homography misfits the
   corners by as much as a mis-detection).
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
   Step 2 is also run from all the pairs; when the two starts end at sets
   one inside the other, the larger is kept iff its extra pairs raise the
   sum of squares no more than noise does (the extra-sum-of-squares F test
   at ``alpha``), else the smaller: a sampling model simpler than the
   target can leave out a whole edge column of good pairs, to which the
   target fitted without them extrapolates badly, and on few pairs a
   mis-detection left out of the start can come back behind its leverage.
3. **Confirmation.**  Every rejection is re-checked with a flexible
   reference model (``lens``, else ``poly3``; ``multiheight-lens`` for
   several heights; for ``lens`` itself, ``pinhole``), verified as in step 2
   from the same inlier set; pairs it keeps are model misfit, not outliers,
   and are kept (``note`` says so).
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

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import numerics
from ..core.errors import DegenerateError, EyetohandError, InputError
from .checks import check_pairs, check_seed, model_class
from .pipeline import FitCache
from ..models.base import Model, Sampling
from ..models.lens import LensModel
from ..models.multiheight import MultiHeightLensModel
from ..models.pinhole import PinholeModel
from ..models.poly import Poly3Model
from ..data.pairs import PointPairs

#: outlier modes of :func:`find_outliers`, and ``"none"`` (keep every pair) for
#: :func:`eyetohand.calibrate`; the CLI and the service read this
MODES = ("auto", "ransac")
OUTLIER_MODES = ("none",) + MODES
#: hypotheses are scored on at most this many pairs (a seeded random subset beyond it): the
#: h-th smallest residual of a few thousand pairs ranks hypotheses as well as that of all of them
SCORE_MAX = 2000
#: at most this many hypotheses; every combination when there are no more
MAX_HYPOTHESES = 1000
ALL_COMBINATIONS = 2000
#: the noise floor in pixels (converted to robot units with the pairs' scale)
FLOOR_PX = 0.01


@dataclass(frozen=True)
class Rejection:
    """One rejected pair: its id and the 2-norm of its residual (robot units) under the model
    fitted on the inliers."""

    id: str
    residual: float


@dataclass
class OutlierReport:
    """Which pairs were kept; saved in and loaded from the calibration file.

    Attributes
    ----------
    inliers : (N,) ndarray of bool
    rejected : list of Rejection
        Every rejected pair, in pair order.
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
    rejected: list[Rejection]
    threshold: float
    sigma: float
    mode: str = "auto"
    model: str = ""
    note: str = ""
    alpha: float = 0.001
    iterations: int = 0

    @property
    def n_inliers(self) -> int:
        return int(np.sum(self.inliers))

    @property
    def rejected_ids(self) -> list[str]:
        return [r.id for r in self.rejected]

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "model": self.model, "threshold": _f(self.threshold),
                "sigma": _f(self.sigma), "alpha": self.alpha,
                "rejected": [{"id": str(r.id), "residual": float(r.residual)} for r in self.rejected],
                "n_inliers": self.n_inliers, "n_pairs": int(self.inliers.size),
                "iterations": self.iterations, "note": self.note}

    @classmethod
    def from_dict(cls, d: Any, ids: list[str]) -> "OutlierReport":
        """The report of :meth:`to_dict` for pairs with ``ids`` (ValueError naming what is wrong)."""
        if not isinstance(d, dict):
            raise ValueError("'outliers' must be an object")
        rej = d.get("rejected", [])
        if not isinstance(rej, list) or not all(isinstance(r, dict) and isinstance(r.get("id"), str)
                                                and isinstance(r.get("residual"), (int, float))
                                                and not isinstance(r.get("residual"), bool) for r in rej):
            raise ValueError("'outliers.rejected' must be a list of {id, residual} objects")
        known = set(ids)
        missing = [r["id"] for r in rej if r["id"] not in known]
        if missing:
            raise ValueError(f"'outliers.rejected' names pair {missing[0]!r}, which is not among the pairs")
        out = {r["id"] for r in rej}
        if len(out) > len(ids) // 2:
            raise ValueError("'outliers.rejected' holds more than half of the pairs")

        def num(key: str, default: float = math.nan) -> float:
            v = d.get(key, default)
            if v is None:
                return math.nan
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"'outliers.{key}' must be a number or null")
            return float(v)
        for key in ("mode", "model", "note"):
            if not isinstance(d.get(key, ""), str):
                raise ValueError(f"'outliers.{key}' must be a string")
        it = d.get("iterations", 0)
        if isinstance(it, bool) or not isinstance(it, int):
            raise ValueError("'outliers.iterations' must be an integer")
        return cls(np.array([i not in out for i in ids], dtype=bool),
                   [Rejection(r["id"], float(r["residual"])) for r in rej], num("threshold"), num("sigma"),
                   d.get("mode", "auto"), d.get("model", ""), d.get("note", ""), num("alpha", 0.001), it)


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# --------------------------------------------------------------------------- sampling

def _samples(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """(K, k) index sets of ``k`` distinct pairs: every combination when there are at most
    ALL_COMBINATIONS, else MAX_HYPOTHESES seeded random ones (memory O(K k), whatever ``n``)."""
    if math.comb(n, k) <= ALL_COMBINATIONS:
        return np.array(list(itertools.combinations(range(n), k)), dtype=int)
    idx = rng.integers(0, n, size=(MAX_HYPOTHESES, k))
    while True:                                    # redraw the rows that repeat a pair
        srt = np.sort(idx, axis=1)
        dup = np.any(srt[:, 1:] == srt[:, :-1], axis=1)
        if not dup.any():
            return idx
        idx[dup] = rng.integers(0, n, size=(int(dup.sum()), k))


def _undistorted_for_sampling(pairs: PointPairs, cls: type[Model], consensus: np.ndarray, cache: FitCache) -> PointPairs:
    """The pairs with their pixels undistorted (:meth:`~eyetohand.models.lens.LensModel.undistorted_pixels`)
    by the lens model ``cls`` (the target's :attr:`Sampling.undistort <eyetohand.models.Sampling>`:
    homography + k1 about the pixels' centre) fitted to the raw sampling's ``consensus`` (all the
    pairs when it cannot determine it); the pairs themselves when it cannot be fitted.

    Under a strong lens a homography misfits the edges by as much as a gross mis-detection (30 px
    at the corners of the strong wide-angle cell), so its least median of squares cannot tell them
    apart: its first consensus left out good edge pairs and kept mis-detections, which the target
    fitted to it then masked.  After k1 alone (fitted to the loose first consensus, which may
    still hold a few mis-detections: they move k1 little) the homography's misfit is a pixel or
    two.  On few pairs a mis-detection can bend k1 instead: the caller keeps the sampling of the
    raw pixels unless this one has the smaller least median of squares."""
    mask = consensus if _determines(cls, pairs.subset(np.flatnonzero(consensus))) else np.ones(len(pairs), bool)
    try:
        m = cache.fit(cls, mask)
    except (EyetohandError, np.linalg.LinAlgError):
        return pairs
    with np.errstate(all="ignore"):
        uv = m.undistorted_pixels(pairs.uv)
    if not np.isfinite(uv).all():
        return pairs
    return dataclasses.replace(pairs, uv=uv, image_size=None)      # undistorted pixels leave the image


def _lmeds(pairs: PointPairs, sampler: type[Model], rng: np.random.Generator, floor: float) -> tuple | None:
    """First consensus set (N,) bool, the robust scale sigma0, the residuals (K, M) of every
    hypothesis on the M scored pairs, the sample size and the scored pairs (M,) (all of them up to
    :data:`SCORE_MAX`) of the hypotheses of ``sampler``'s :meth:`~eyetohand.models.Model.minimal_sampler`;
    None when sampling is impossible."""
    s = sampler.minimal_sampler(pairs)
    n = len(pairs)
    if s is None or n < s.k + 3:
        return None
    idx = _samples(n, s.k, rng)
    P = s.params(idx)
    good = np.isfinite(P).all(axis=1)
    if not good.any():
        return None
    P = P[good]
    scored = np.arange(n) if n <= SCORE_MAX else np.sort(rng.choice(n, SCORE_MAX, replace=False))
    m = scored.size
    r = s.residuals(P, scored)                                       # (K, m)
    h = (m + s.k + 1) // 2
    score = np.partition(r, h - 1, axis=1)[:, h - 1]
    best = int(np.argmin(score))
    rb = s.residuals(P[best:best + 1])[0] if m < n else r[best]     # (n,)
    n = m
    # h-th smallest of n Rayleigh(sigma) residuals: quantile p = h / n
    p = min(h / n, 0.999)
    sigma0 = float(score[best]) / math.sqrt(-2.0 * math.log1p(-p)) * (1.0 + 5.0 / max(n - s.k, 1))
    sigma0 = max(sigma0, floor)
    # 99 % point of the 2-D normal's radius (chi-square with 2 degrees of freedom: -2 ln(1 - p))
    return rb <= math.sqrt(-2.0 * math.log(0.01)) * sigma0, sigma0, r, s.k, scored


# --------------------------------------------------------------------------- target model

def _jacobian(model: Model, pairs: PointPairs) -> np.ndarray:
    """(N, 2, D) Jacobian of the x, y residuals (the components the test uses)."""
    return model.jacobian(pairs)[:, :2, :]


def _effective_params(model: Model, pairs: PointPairs) -> int:
    """The parameters the pairs determine: the rank of the x, y Jacobian (the paper model's 12 give 6)."""
    return numerics.rank(_jacobian(model, pairs).reshape(-1, model.n_params))


def _scale_floor(pairs: PointPairs) -> float:
    """FLOOR_PX pixels in robot units (rms radius of the robot x, y over that of the pixels)."""
    ru = numerics.rms_radius(pairs.uv)
    return FLOOR_PX * numerics.rms_radius(pairs.xyz[:, :2]) / ru if ru > 0 else 1e-12


#: the family-wise false-alarm rate of the test on clean data, by default
ALPHA = 0.001


def check_mode(mode: Any, allow_none: bool = False) -> str:
    """``mode`` if it is an outlier mode (:data:`MODES`, and ``"none"`` with ``allow_none``), else
    InputError naming the modes: the one check of the outlier mode (``calibrate``, the model
    choice and the search itself)."""
    modes = OUTLIER_MODES if allow_none else MODES
    if not isinstance(mode, str) or mode not in modes:
        raise InputError(f"outlier mode must be one of {', '.join(modes)}; got {mode!r}")
    return mode


def find_outliers(pairs: PointPairs, model: str | Model, mode: str = "auto", seed: int | None = 0,
                  alpha: float = ALPHA, cache: FitCache | None = None) -> OutlierReport:
    """Find the pairs that disagree with ``model`` (see the module docstring).

    Parameters
    ----------
    pairs : PointPairs
    model : str or Model
        The target model's kind (a key of :data:`eyetohand.models.MODELS`), or a model of it.
    mode : {"auto", "ransac"}
        ``"auto"`` keeps every pair when there are too few to test; ``"ransac"``
        refuses then (DegenerateError), and always samples hypotheses.
    seed : int, optional
        Seed of the random samples (used only when there are more than 2000
        combinations); the same seed gives the same report.
    alpha : float
        Family-wise false-alarm rate of the test on clean data.
    cache : FitCache, optional
        Fits and samplings of these pairs shared with other searches (the model choice passes
        one to all its candidates); the report itself is kept in it too.

    Returns
    -------
    OutlierReport

    Raises
    ------
    DegenerateError
        When more than half of the pairs, or so many that the rest cannot
        determine the model, disagree.

    The arguments are checked here, once; the package's own searches call :func:`search`.
    """
    pairs = check_pairs(pairs)
    cls = model_class(model)
    mode = check_mode(mode)
    seed = check_seed(seed)
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0 < alpha < 1:
        raise InputError(f"`alpha` must be in (0, 1); got {alpha!r}")
    return search(pairs, cls, mode, seed, float(alpha), cache)


def search(pairs: PointPairs, cls: type[Model], mode: str, seed: int | None, alpha: float = ALPHA,
           cache: FitCache | None = None) -> OutlierReport:
    """:func:`find_outliers` on checked arguments (the model class ``cls``): the report, computed
    once per ``cache`` (a new one when none is given for these pairs)."""
    if cache is None or cache.pairs is not pairs:
        cache = FitCache(pairs)
    return cache.memo(__name__, ("report", cls, mode, seed, alpha),
                      lambda: _find_outliers(cls, pairs, mode, seed, alpha, cache))


def _find_outliers(cls: type[Model], pairs: PointPairs, mode: str, seed: int | None, alpha: float,
                   cache: FitCache) -> OutlierReport:
    target, model_kind = cls, cls.kind
    cls.check(pairs)
    sampling = cls.sampling(pairs)
    # a model with the same maps on these pairs gives the same residuals and leverages at the
    # least-squares fit, so the same decisions (the paper model at one height: the affine model)
    cls = cls.same_family(pairs) or cls
    n = len(pairs)
    q = 2
    floor = _scale_floor(pairs)

    # degrees of freedom of the full fit decide whether anything can be tested
    full = cache.fit(cls)
    d_eff = _effective_params(full, pairs)
    if q * n - d_eff < 3 + q or n < cls.min_pairs() + 2:
        msg = (f"too few pairs to detect outliers: {n} pairs for model {model_kind!r} with {d_eff} "
               f"effective parameters leave {q * n - d_eff} degrees of freedom")
        if mode == "ransac":
            raise DegenerateError(msg + "; give more pairs or use outliers='none'")
        return _report(full, pairs, np.ones(n, bool), np.nan, np.nan, mode, model_kind, msg + "; kept every pair",
                       alpha, 0)

    inl = np.ones(n, bool)
    first = _first_consensus(pairs, sampling, seed, floor, cache)
    if first is None:
        if mode == "ransac":
            raise DegenerateError(f"too few pairs ({n}) to sample hypotheses for model {model_kind!r}")
    else:
        cand = first[0]
        if cand.sum() >= cls.min_pairs() + 1 and _determines(cls, pairs.subset(np.flatnonzero(cand))):
            inl = cand

    start_all = bool(inl.all())
    found = _verify(cls, pairs, inl, floor, alpha, q, model_kind, cache)
    if not start_all:
        found = _settle(cls, pairs, found, floor, alpha, q, model_kind, cache)
    inl, model, thr, sigma, it = found
    note = ""
    if not inl.all():
        inl, note = _confirm_with_reference(cls, pairs, inl, sigma, floor, alpha, q, target, cache)
        model = cache.fit(cls, inl)
        _, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
    if first is not None:
        _check_minority(pairs, first[2], first[4], first[3], sigma, floor, model_kind)
    return _report(model, pairs, inl, thr, sigma, mode, model_kind, note, alpha, it)


def _first_consensus(pairs: PointPairs, sampling: Sampling, seed: int | None, floor: float,
                     cache: FitCache) -> tuple | None:
    """Step 1: the least-median-of-squares sampling (:func:`_lmeds`) the target's ``sampling``
    declares; with a lens to undistort by, also the sampling of the undistorted pixels, and the
    one with the smaller least median of squares.  The same seed gives the same samples: one
    sampling per sampling model, whichever target asks (kept in ``cache``)."""
    model = sampling.model
    first = cache.memo(__name__, ("lmeds", model, seed), lambda: _lmeds(pairs, model, np.random.default_rng(seed), floor))
    lens = sampling.undistort
    if first is not None and lens is not None:
        und = cache.memo(__name__, ("undistorted for sampling", lens, seed),
                        lambda: _undistorted_for_sampling(pairs, lens, first[0], cache))
        if und is not pairs:
            alt = cache.memo(__name__, ("lmeds undistorted", model, lens, seed),
                            lambda: _lmeds(und, model, np.random.default_rng(seed), floor))
            if alt is not None and alt[1] < first[1]:
                first = alt
    return first


def _verify(cls: type[Model], pairs: PointPairs, inl: np.ndarray, floor: float, alpha: float,
            q: int, kind: str, cache: FitCache) -> tuple[np.ndarray, Model, float, float, int]:
    """Refit ``cls`` on the inliers and re-decide every pair until the set is stable."""
    seen: set[bytes] = set()
    model, thr, sigma, it = cache.fit(cls), np.nan, np.nan, 0
    for it in range(1, 31):
        model = cache.fit(cls, inl)
        new, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
        if np.array_equal(new, inl) or new.tobytes() in seen:
            break
        seen.add(inl.tobytes())
        _guard(cls, pairs, new, kind)
        inl = new
    _guard(cls, pairs, inl, kind)
    if not inl.all():
        model = cache.fit(cls, inl)
        _, thr, sigma = _decide(model, pairs, inl, floor, alpha, q)
    return inl, model, thr, sigma, it


def _settle(cls: type[Model], pairs: PointPairs, found: tuple, floor: float, alpha: float, q: int, kind: str,
            cache: FitCache) -> tuple:
    """Step 2 also started from all the pairs; when the two starts end at different sets, one inside
    the other, the larger is kept iff the extra-sum-of-squares test accepts its extra ``k`` pairs:
    ``((SSE_big - SSE_small) / (q k)) / (SSE_small / nu_small) <= F(1 - alpha; q k, nu_small)``.
    Otherwise (or when neither set holds the other) the sampling's ``found`` stands.

    Both sets are fixed points of step 2, and which one it reaches depends on the start.  The
    sampling model's consensus can leave out a whole group of good pairs (an edge column of the grid
    under a strong lens, whose homography misfit is largest there); fitted without them, the
    target extrapolates to them badly and rejects them again, while from all the pairs they stay:
    the test accepts them.  On few pairs (nine, for nine parameters) a mis-detection left out of the
    start can come back, its large leverage outside the set hiding it, while from all the pairs the
    test inside the set rejects it: adding it raises the sum of squares far beyond noise.
    """
    try:
        wide = _verify(cls, pairs, np.ones(len(pairs), bool), floor, alpha, q, kind, cache)
    except EyetohandError:
        return found
    a, b = found[0], wide[0]
    if np.array_equal(a, b):
        return found
    if np.all(b[a]):
        small, big = found, wide
    elif np.all(a[b]):
        small, big = wide, found
    else:
        return found
    from scipy.stats import f as f_dist

    def sse(mask: np.ndarray) -> tuple[float, int]:
        sub = pairs.subset(np.flatnonzero(mask))
        m = cache.fit(cls, mask)
        r = m.residuals(sub)[:, :2]
        return float(np.sum(r * r)), q * int(mask.sum()) - _effective_params(m, sub)

    s_small, nu = sse(small[0])
    s_big, _ = sse(big[0])
    k = int(big[0].sum() - small[0].sum())
    s2 = max(s_small / max(nu, 1), floor ** 2)
    accept = (s_big - s_small) / (q * k) / s2 <= f_dist.ppf(1 - alpha, q * k, max(nu, 1))
    return big if accept else small


#: flexible models that confirm a rejection (the first one that can test the pairs is used), for a
#: target at one height and at several
REFERENCES = {False: (LensModel, Poly3Model), True: (MultiHeightLensModel,)}
#: the reference of a target that is itself a reference: a model that can represent what it cannot
#: (the pinhole camera's free principal point and k3, under a strong lens whose corners ``lens`` misfits)
NEXT_REFERENCE = {LensModel: (PinholeModel,)}
#: the reference's noise estimate (with the pairs it would keep) may exceed the target's (without them)
#: by this factor and still veto a rejection: two sound models' estimates on the same 20-50 pairs differ
#: by up to about 1.7x in sigma at the 0.1 % level (the F distribution of their variances), while a
#: reference that cannot represent the pairs, or that a gross error pulls off, is many times worse
REF_SIGMA_FACTOR = 2.0
#: ... but only for a few rejections (at most this fraction of the pairs): gross errors are few, while a
#: target that misfits rejects whole groups (edge columns of the grid), and there the reference's veto
#: stands however it fits (measured: the independent generator's wide-angle scene 2002, a pinhole with
#: square pixels rejecting both edge columns, 12 of 36 pairs: 59x the oracle without the veto)
REF_FEW = 0.2


def _confirm_with_reference(cls: type[Model], pairs: PointPairs, inl: np.ndarray, s_target: float, floor: float,
                            alpha: float, q: int, target: type[Model], cache: FitCache) -> tuple[np.ndarray, str]:
    """Keep only the rejections that a flexible reference model confirms.

    A model that cannot represent the data (an affine map under lens
    distortion) has its largest residuals where its misfit is largest; the
    reference (``lens``, else ``poly3``; ``multiheight-lens`` for several
    heights; ``pinhole`` for ``lens`` itself, :data:`NEXT_REFERENCE`) fits those
    pairs and does not reject them, while it rejects gross errors as the target
    does.  Without a reference that can test the
    pairs (too few of them), the target's decision stands, and so it does when
    the target rejects few pairs (:data:`REF_FEW`) and the reference, with the
    pairs it would keep, has a noise estimate more than :data:`REF_SIGMA_FACTOR`
    times the target's without them (a stiffer reference, or one the kept
    pairs pull off: it cannot tell the target's misfit from an error).
    """
    # a target that is itself a reference with a more flexible one after it (lens: the pinhole) is
    # confirmed by that one; any other target by the first reference that is not itself
    kind = target.kind
    refs = NEXT_REFERENCE.get(target, REFERENCES[cls.multi_height])
    for rcls in refs:
        ref = rcls.kind
        if rcls is target:
            return inl, ""
        if not _determines(rcls, pairs) or len(pairs) < rcls.min_pairs() + 2:
            continue
        try:
            full = cache.fit(rcls)
            d_eff = _effective_params(full, pairs)
            if q * len(pairs) - d_eff < 3 + q or not _determines(rcls, pairs.subset(np.flatnonzero(inl))):
                continue
            rin, _, _, s_ref, _ = cache.memo(__name__, ("verify", rcls, inl.tobytes(), alpha),
                                            lambda: _verify(rcls, pairs, inl, floor, alpha, q, ref, cache))
        except EyetohandError:
            continue
        kept = ~inl & rin
        if kept.any():
            # a reference that fits the pairs it keeps far worse than the target fits the others says
            # nothing about the target's misfit: its noise estimate with them must stay within
            # REF_SIGMA_FACTOR of the target's without them (``s_target``, step 2's on ``inl``)
            few = (~inl).sum() <= REF_FEW * len(pairs)
            if few and not s_ref <= REF_SIGMA_FACTOR * s_target:
                return inl, (f"the reference model {ref!r} would keep ids "
                             f"{', '.join(pairs.ids[i] for i in np.flatnonzero(kept))} but fits worse than "
                             f"{kind!r} (noise {s_ref:.3g} against {s_target:.3g}): rejected")
            ids = ", ".join(pairs.ids[i] for i in np.flatnonzero(kept))
            return inl | kept, (f"{int(kept.sum())} pair(s) (ids {ids}) with large residuals under {kind!r} fit "
                                f"the reference model {ref!r}: kept as model misfit, not outliers")
        return inl, ""
    return inl, ""


def _check_minority(pairs: PointPairs, r: np.ndarray, cols: np.ndarray, k: int, sigma: float, floor: float,
                    kind: str) -> None:
    """Refuse when a minority of the pairs agrees far more tightly than the noise estimate allows.

    More than half of the pairs being wrong defeats least median of squares:
    the noise estimate then absorbs the garbage.  The tell is a hypothesis
    that at least ``k + 2`` pairs (its sample and two more) fit within a
    thousandth of that noise estimate (at least 1e-4 px) while they are at
    most half of the pairs.  On clean Gaussian data a pair that close to a
    minimal-sample fit has a probability of about 5e-7, two of them about
    1e-10 per hypothesis.  It catches gross mispairing when the good pairs
    are at least about a thousand times more precise than the garbage.
    ``r`` (K, M) holds the residuals of the scored pairs ``cols`` (M,).
    """
    n = len(cols)
    if not np.isfinite(sigma):
        return
    tight = r < max(sigma / 1000.0, floor / 100.0)
    support = tight.sum(axis=1)
    best = int(np.argmax(support))
    m = int(support[best])
    if k + 2 <= m <= n // 2:
        bad = [pairs.ids[cols[i]] for i in np.flatnonzero(~tight[best])]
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


def f_quantile(p: float, d2: float) -> float:
    """Quantile ``p`` of the F distribution with (2, ``d2``) degrees of freedom, in closed form:
    its distribution function is ``1 - (1 + 2 x / d2) ** (-d2 / 2)``."""
    return d2 / 2.0 * ((1.0 - p) ** (-2.0 / d2) - 1.0)


def _decide(model: Model, pairs: PointPairs, inl: np.ndarray, floor: float, alpha: float,
            q: int) -> tuple[np.ndarray, float, float]:
    """New inlier mask from studentized residuals under ``model`` fitted on ``inl``."""
    n = len(pairs)
    res = model.residuals(pairs)[:, :2]
    r2 = np.sum(res * res, axis=1)
    blocks, d_eff = numerics.hat_blocks(_jacobian(model, pairs), inl)   # (n, q, q)
    # leverage: trace(J_i (JS^T JS)^+ J_i^T) / q over the fitted pairs' Jacobian JS
    h = np.trace(blocks, axis1=1, axis2=2) / q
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
        crit[ins] = q * f_quantile(1 - alpha / n, max(nu - q, 1))
    if len(out):
        t2[out] = r2[out] / ((1.0 + h[out]) * s2)
        crit[out] = q * f_quantile(1 - alpha / n, nu)
    new = (t2 <= crit) | ~testable
    thr = math.sqrt(q * f_quantile(1 - alpha / n, nu)) * math.sqrt(s2)
    return new, thr, math.sqrt(s2)


def _report(model: Model, pairs: PointPairs, inl: np.ndarray, thr: float, sigma: float, mode: str,
            kind: str, note: str, alpha: float, it: int) -> OutlierReport:
    r = np.linalg.norm(model.residuals(pairs), axis=1)
    rejected = [Rejection(pairs.ids[i], float(r[i])) for i in np.flatnonzero(~inl)]
    return OutlierReport(inliers=inl.copy(), rejected=rejected, threshold=float(thr), sigma=float(sigma),
                         mode=mode, model=kind, note=note, alpha=alpha, iterations=it)
