"""What the pattern of a verification's errors suggests: drift modes fitted to the fresh residuals.

The residual vectors ``r_i`` (x, y) are fitted, by generalised least squares,
with a field of drift modes in robot coordinates around the centre ``c`` of
the calibrated area (the centre of the bounding box of the calibration
pixels, mapped), ``q_i = map(uv_i) - map(c_uv)``, ``rho`` the largest
distance of the calibrated area's corners (hull vertices) from ``c``::

    r_i = t + theta * R90 q_i + s * q_i + k * (|q_i| / rho)^2 q_i

``t`` is a uniform shift (the camera or the robot moved), ``theta`` a
rotation (radians, counter-clockwise in the robot's x-y plane), ``s`` a
scale change (the working height or the camera distance changed) and ``k``
a growth toward the edges (lens distortion or focus).  Each mode is one row
of :data:`MODES`: its design columns, from how many fresh pairs it is fitted,
its size at the edge and its words.  The covariance of the residuals is
``sigma^2 I + G C G^T`` (``G`` the Jacobian of the mapped points w.r.t. the
calibration's parameters, ``C`` their covariance): the map's own error is one
smooth field shared by all fresh points, so it is not mistaken for a drift
when there are many of them.  With fewer than 4 fresh pairs only ``t, theta,
s`` (3 pairs) or ``t`` (1-2 pairs) are fitted.

The tests, each at level :data:`ALPHA` (1e-3), with ``sigma`` estimated
from the calibration's ``dof`` degrees of freedom:

* shift: ``t^T cov(t)^-1 t / 2`` against ``F(2, dof)``;
* rotation, scale, radial growth: ``(b / se(b))^2`` against ``F(1, dof)``;
* scatter: the generalised chi-square of the residuals about the fitted
  field per degree of freedom, against ``F(2n - terms, dof)``.

The modes enter by forward selection (the one that explains most while it is
significant), so that correlated modes, scale and radial growth, are not both
credited with one change.  The diagnosis names the significant terms, the one
explaining most of the error first (rms over the fresh pairs of its part of
the field); when no term is significant but the scatter is, "scattered points
(detections)"; when nothing is, the errors are what the calibration predicts.
Each term's size is given as the displacement it causes at the edge of the
calibrated area.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ...calibration.record import Calibration
from ...core.formatting import ESTIMATE, length, significant
from .statistics import span

#: level of every significance test of the pattern diagnosis
ALPHA = 1e-3

#: term -> what it suggests (the diagnosis' words)
MEANING = {
    "shift": "uniform shift: the camera or the robot moved",
    "rotation": "rotation: the camera or the robot turned",
    "scale": "scale change (working height changed?)",
    "radial": "growth toward the edges (lens or focus)",
    "scatter": "scattered points (detections)",
    "none": "no pattern: the errors are what the calibration predicts",
    "untested": "not tested (the calibration has no noise estimate)",
}


# --------------------------------------------------------------------------- records

@dataclass
class Term:
    """One fitted drift mode of the residual field.

    Attributes
    ----------
    name : str
        ``shift``, ``rotation``, ``scale`` or ``radial``.
    value : list of float
        ``[tx, ty]`` (robot units) for the shift; ``[theta]`` (radians) for the
        rotation; ``[s]`` (relative) for the scale; ``[k]`` (relative, at the
        edge of the calibrated area) for the radial growth.
    edge : float
        Displacement the term causes at the edge of the calibrated area, robot units.
    rms : float
        rms over the fresh pairs of the term's part of the fitted field, robot units.
    stat : float
        The test statistic (F value, see the module docstring).
    p : float
        Its p-value.
    significant : bool
        ``p < ALPHA``.
    """

    name: str
    value: list[float]
    edge: float
    rms: float
    stat: float
    p: float
    significant: bool

    def describe(self, units: str) -> str:
        """The term in words, with its size and direction."""
        return f"{MEANING[self.name]}, {MODES[self.name].words(self, units)}"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": [float(v) for v in self.value], "edge": float(self.edge),
                "rms": float(self.rms), "stat": float(self.stat), "p": float(self.p),
                "significant": bool(self.significant)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Term":
        f = lambda v: float("nan") if v is None else float(v)          # noqa: E731  (JSON null: not tested)
        return cls(str(d["name"]), [float(v) for v in d["value"]], f(d["edge"]), f(d["rms"]),
                   f(d["stat"]), f(d["p"]), bool(d["significant"]))


@dataclass
class Pattern:
    """What the residual field suggests (the module docstring says how it is tested).

    Attributes
    ----------
    kind : str
        The main finding: a key of :data:`MEANING`.
    findings : list of str
        Every significant finding, the main one first (keys of :data:`MEANING`).
    text : str
        The diagnosis in words.
    terms : list of Term
        Every fitted term.
    scatter : float or None
        rms of the residuals about the fitted field relative to their expected
        size (1 when the points scatter as the noise predicts); None when not tested.
    scatter_p : float or None
        p-value of the scatter test.
    centre_uv : (2,) list
        The pixel the rotation, scale and radial terms are taken about.
    radius : float
        Distance (robot units) from that centre to the edge of the calibrated area.
    suspects : list of str
        Ids of the pairs far off the fitted pattern (see :func:`diagnose`), worst first.
    """

    kind: str
    findings: list[str]
    text: str
    terms: list[Term]
    scatter: float | None
    scatter_p: float | None
    centre_uv: list[float]
    radius: float
    suspects: list[str] = field(default_factory=list)

    def term(self, name: str) -> Term | None:
        return next((t for t in self.terms if t.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "findings": list(self.findings), "text": self.text,
                "terms": [t.to_dict() for t in self.terms],
                "scatter": None if self.scatter is None else float(self.scatter),
                "scatter_p": None if self.scatter_p is None else float(self.scatter_p),
                "centre_uv": [float(c) for c in self.centre_uv], "radius": float(self.radius),
                "suspects": list(self.suspects)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Pattern":
        return cls(str(d["kind"]), [str(f) for f in d["findings"]], str(d["text"]),
                   [Term.from_dict(t) for t in d["terms"]],
                   None if d.get("scatter") is None else float(d["scatter"]),
                   None if d.get("scatter_p") is None else float(d["scatter_p"]),
                   [float(c) for c in d["centre_uv"]], float(d["radius"]),
                   [str(s) for s in d.get("suspects", [])])


# --------------------------------------------------------------------------- the drift modes

@dataclass(frozen=True)
class Mode:
    """One drift mode of the residual field (a row of :data:`MODES`).

    ``columns(q, rho)``: its columns of the (2N, P) design at the mapped points ``q`` (N, 2),
    rows x0, y0, x1, y1, ...; ``width`` = P, its number of values; ``min_pairs``: fitted from
    this many fresh pairs on; ``edge(b, rho)``: the displacement its values ``b`` cause at the
    edge of the calibrated area; ``words(term, units)``: its size and direction in words."""

    name: str
    width: int
    min_pairs: int
    columns: Callable[[np.ndarray, float], list[np.ndarray]]
    edge: Callable[[np.ndarray, float], float]
    words: Callable[[Term, str], str]


def _shift_columns(q: np.ndarray, rho: float) -> list[np.ndarray]:
    cx = np.zeros((len(q), 2, 2))
    cx[:, 0, 0] = 1.0
    cx[:, 1, 1] = 1.0
    return [cx[:, :, 0].ravel(), cx[:, :, 1].ravel()]


def _shift_words(t: Term, units: str) -> str:
    tx, ty = t.value
    return (f"{length(math.hypot(tx, ty), units, ESTIMATE)} (dx {significant(tx, ESTIMATE, sign=True)}, "
            f"dy {significant(ty, ESTIMATE, sign=True)})")


def _rotation_words(t: Term, units: str) -> str:
    return f"{significant(math.degrees(t.value[0]), ESTIMATE, sign=True)} deg ({length(t.edge, units, ESTIMATE)} at the edge)"


def _scale_words(t: Term, units: str) -> str:
    s = t.value[0]
    return (f"{significant(s * 100, ESTIMATE, sign=True)} % ({length(t.edge, units, ESTIMATE)} at the edge; the "
            f"target looks {'larger' if s > 0 else 'smaller'} than at calibration)")


def _radial_words(t: Term, units: str) -> str:
    return f"{length(math.copysign(t.edge, t.value[0]), units, ESTIMATE, sign=True)} at the edge"


def _edge_of_vector(b: np.ndarray, rho: float) -> float:
    return float(np.hypot(*b))


def _edge_of_factor(b: np.ndarray, rho: float) -> float:
    return float(abs(b[0]) * rho)


#: the drift modes, in the order they are fitted and shown
MODES = {m.name: m for m in (
    Mode("shift", 2, 1, _shift_columns, _edge_of_vector, _shift_words),
    Mode("rotation", 1, 3, lambda q, rho: [np.column_stack([-q[:, 1], q[:, 0]]).ravel()], _edge_of_factor,
         _rotation_words),
    Mode("scale", 1, 3, lambda q, rho: [q.ravel()], _edge_of_factor, _scale_words),
    Mode("radial", 1, 4, lambda q, rho: [(q * (np.sum(q * q, axis=1, keepdims=True) / rho ** 2)).ravel()],
         _edge_of_factor, _radial_words),
)}


def design(q: np.ndarray, rho: float, names: list[str]) -> np.ndarray:
    """(2N, P) design of the drift modes ``names`` at points ``q`` (N, 2), rows x0, y0, x1, y1, ..."""
    return np.column_stack([c for name in names for c in MODES[name].columns(q, rho)])


def field_frame(cal: Calibration, uv: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The frame of the drift modes: centre pixel ``c_uv`` (2,), ``q`` (N, 2) (the mapped fresh
    pixels minus the mapped centre, robot x-y, at each pixel's height) and ``rho`` (the largest
    distance of the calibrated area's hull vertices from the mapped centre)."""
    fp = cal.fitted_pairs()
    lo, hi = fp.uv.min(axis=0), fp.uv.max(axis=0)
    c_uv = 0.5 * (lo + hi)
    with np.errstate(all="ignore"):
        q = cal.model.forward(cal.model.params, uv, z)[:, :2] - \
            cal.model.forward(cal.model.params, np.repeat(c_uv[None], len(uv), 0), z)[:, :2]
        hull = np.asarray(cal.diagnostics.get("hull") or fp.uv, dtype=float).reshape(-1, 2)
        zh = np.full(len(hull), float(np.mean(z)))
        hv = cal.model.forward(cal.model.params, hull, zh)[:, :2] - \
            cal.model.forward(cal.model.params, c_uv[None], zh[:1])[:, :2]
    rho = float(np.max(np.linalg.norm(hv, axis=1)))
    if not (np.isfinite(rho) and rho > 0):
        rho = max(float(np.max(np.linalg.norm(q, axis=1), initial=0.0)), span(cal), 1e-300)
    return c_uv, q, rho


# --------------------------------------------------------------------------- the fit

def _weighting(sigma: float, map_cov: tuple[np.ndarray, np.ndarray], floor: float
               ) -> Callable[[np.ndarray], np.ndarray]:
    """``X -> Sigma^-1 X`` for the residuals' covariance ``Sigma = s2 I + G C G^T`` (module
    docstring), ``s2 = max(sigma, floor)^2`` (noise-free data: the covariance kept invertible)."""
    s2 = max(sigma, floor) ** 2
    G, C = map_cov
    # Sigma = s2 (I + M M^T), M = G L / sigma with C = L L^T (C may be singular)
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    keep = w > max(w.max(initial=0.0), 0.0) * 1e-12
    M = (G @ (V[:, keep] * np.sqrt(w[keep]))) / math.sqrt(s2)
    K = np.linalg.inv(np.eye(M.shape[1]) + M.T @ M)

    def sinv(X: np.ndarray) -> np.ndarray:                  # Sigma^-1 X (Woodbury)
        return (X - M @ (K @ (M.T @ X))) / s2
    return sinv


class _Field:
    """Generalised least-squares fits of drift modes to the residuals ``r`` (2N,) at ``q``."""

    def __init__(self, q: np.ndarray, rho: float, r: np.ndarray, sinv: Callable[[np.ndarray], np.ndarray]):
        self.q, self.rho, self.r, self.sinv = q, rho, r, sinv
        self.r_w = sinv(r)
        self.r_chi2 = float(r @ self.r_w)

    def fit(self, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """GLS fit of the modes ``names``: design (2N, P), values (P,), their covariance, chi2 left."""
        if not names:
            return np.zeros((len(self.r), 0)), np.zeros(0), np.zeros((0, 0)), self.r_chi2
        A = design(self.q, self.rho, names)
        sc = np.maximum(np.linalg.norm(A, axis=0), 1e-300)     # drift modes in units of the area
        As = A / sc
        Ninv = np.linalg.pinv(As.T @ self.sinv(As))
        bs = Ninv @ (As.T @ self.r_w)
        return A, bs / sc, Ninv / np.outer(sc, sc), max(self.r_chi2 - float(bs @ (As.T @ self.r_w)), 0.0)

    def identifiable(self, names: list[str]) -> bool:
        A = design(self.q, self.rho, names)
        As = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        ev = np.linalg.eigvalsh(As.T @ self.sinv(As))
        return bool(ev[0] > 1e-10 * ev[-1])

    def modes(self, n: int) -> list[str]:
        """The modes ``n`` fresh pairs can tell from the noise (:attr:`Mode.min_pairs`), less the
        last ones while they cannot be told apart (collinear or coincident pixels)."""
        names = [m.name for m in MODES.values() if n >= m.min_pairs]
        while len(names) > 1 and not self.identifiable(names):
            names = names[:-1]
        return names


@dataclass
class _Tests:
    """The F tests of adding a mode to a field (module docstring): against the calibration's
    noise (``dof`` degrees of freedom), or, when the points scatter more than it predicts,
    against the scatter seen (``inflate`` its square, ``dof`` the scatter's)."""

    gls: _Field
    inflate: float
    dof: int | None

    def test(self, base: list[str], name: str) -> tuple[float, float]:
        """F statistic and p-value of adding ``name`` to the modes ``base``."""
        from scipy import stats
        width = MODES[name].width
        drop = self.gls.fit(base)[3] - self.gls.fit(base + [name])[3]
        stat = drop / width / self.inflate
        return float(stat), float(stats.f.sf(stat, width, self.dof)) if self.dof and self.dof > 0 else float("nan")

    def select(self, names: list[str]) -> list[str]:
        """Forward selection: add the mode that explains most while it is significant."""
        chosen: list[str] = []
        while True:
            cands = [(self.test(chosen, nm), nm) for nm in names if nm not in chosen]
            if not cands:
                break
            (stat, p), best = min(cands, key=lambda c: (c[0][1], -c[0][0]))
            if not p < ALPHA:
                break
            chosen.append(best)
        return chosen


def _scatter(gls: _Field, names: list[str], dof: int | None, tested: bool
             ) -> tuple[float | None, float | None, int]:
    """The residuals about the fullest field against the noise: ``scatter`` (rms relative to
    the expected), its p-value (None when not tested) and the field's degrees of freedom left."""
    from scipy import stats
    _, _, _, chi2_full = gls.fit(names)
    dof_full = 2 * len(gls.q) - sum(MODES[nm].width for nm in names)
    if tested and dof_full > 0:
        return float(math.sqrt(chi2_full / dof_full)), float(stats.f.sf(chi2_full / dof_full, dof_full, dof)), dof_full
    return None, None, dof_full


def _terms(gls: _Field, tests: _Tests | None, names: list[str], chosen: list[str],
           final: tuple[np.ndarray, np.ndarray]) -> list[Term]:
    """Every mode of ``names`` as a :class:`Term`: its value in the ``final`` field (design and
    values of the ``chosen`` modes; of all of them when untested, ``tests`` None), or, for one
    not chosen, its value were it added to the final field; with its test against the rest."""
    tested = tests is not None
    order = [nm for nm in names if nm in chosen]
    shown = order if tested else names
    A, b = final
    terms: list[Term] = []
    for name in names:
        width = MODES[name].width
        if name in shown:                       # its value in the final field
            j = sum(MODES[nm].width for nm in shown[:shown.index(name)])
            Ak, bk = A[:, j:j + width], b[j:j + width]
            rest = [nm for nm in order if nm != name]
        else:                                   # its value were it added to the final field
            Ae, be, _, _ = gls.fit(order + [name])
            j = sum(MODES[nm].width for nm in order)
            Ak, bk = Ae[:, j:], be[j:]
            rest = order
        stat, p = tests.test(rest, name) if tested else (float("nan"), float("nan"))
        part = (Ak @ bk).reshape(-1, 2)
        terms.append(Term(name, [float(v) for v in bk], MODES[name].edge(bk, gls.rho),
                          float(np.sqrt(np.mean(np.sum(part ** 2, axis=1)))), stat, p, name in chosen))
    return terms


def _far_off(gls: _Field, final: tuple[np.ndarray, np.ndarray], expected: np.ndarray,
             ids: list[str] | None) -> list[str]:
    """Ids of the pairs whose error about the ``final`` field (design, values) exceeds
    ``sqrt(ln(N / ALPHA))`` times their ``expected`` error, worst first."""
    n = len(gls.q)
    A, b = final
    left = np.linalg.norm((gls.r - A @ b).reshape(-1, 2), axis=1) if A.shape[1] else \
        np.linalg.norm(gls.r.reshape(-1, 2), axis=1)
    ratio = left / np.maximum(expected, 1e-300)
    far = np.flatnonzero(ratio > math.sqrt(math.log(n / ALPHA)))
    far = far[np.argsort(-ratio[far])]
    names_ = ids if ids is not None else [str(i) for i in range(n)]
    return [names_[i] for i in far]


def _words(terms: list[Term], tested: bool, scatter: float | None, scattered: bool, suspects: list[str],
           n: int, units: str) -> tuple[str, list[str], str]:
    """The main finding, every finding and the diagnosis in words."""
    if not tested:
        fitted = ", ".join(f"{t.name} {length(t.edge, units, ESTIMATE)}" for t in terms)
        return "untested", [], f"{MEANING['untested']}; fitted at the edge: {fitted}"
    sig = sorted((t for t in terms if t.significant), key=lambda t: -t.rms)
    findings = [t.name for t in sig] + (["scatter"] if scattered else [])
    if not findings:
        kind, text = "none", MEANING["none"]
    else:
        kind = findings[0]
        parts = [t.describe(units) for t in sig]
        if scattered:
            parts.append(f"{MEANING['scatter']}: {scatter:.2g} x the expected noise about the fitted pattern")
        text = "; ".join(parts)
    if suspects:
        shown_ids = ", ".join(suspects[:8]) + (f" and {len(suspects) - 8} more" if len(suspects) > 8 else "")
        text += (f"; {len(suspects)} pair{'s' if len(suspects) > 1 else ''} far off "
                 f"(over {math.sqrt(math.log(n / ALPHA)):.2g} x the expected error): {shown_ids}")
    return kind, findings, text


def diagnose(cal: Calibration, uv: np.ndarray, z: np.ndarray, r: np.ndarray, sigma: float | None,
             dof: int | None, map_cov: tuple[np.ndarray, np.ndarray] | None,
             expected: np.ndarray | None = None, ids: list[str] | None = None) -> Pattern:
    """Fit the drift modes to the residuals ``r`` (N, 2) at pixels ``uv`` (N, 2), heights ``z`` (N,),
    and test them (module docstring).

    ``sigma`` and ``dof`` are the calibration's noise and its degrees of freedom, ``map_cov``
    ``(G, C)``: the (2N, D) Jacobian of the mapped points and the parameter covariance; without
    them (no noise estimate) every term is fitted by ordinary least squares and none is tested.
    ``expected`` (N,) is each pair's expected error and ``ids`` their names: a pair whose error
    about the fitted field exceeds ``sqrt(ln(N / ALPHA))`` times its expected error (the
    Rayleigh tail, ``P = exp(-t^2)``, at level ALPHA over the N pairs) is named as far off.
    """
    n = len(uv)
    c_uv, q, rho = field_frame(cal, uv, z)
    tested = sigma is not None and dof is not None and map_cov is not None
    sinv = _weighting(sigma, map_cov, 1e-9 * span(cal)) if tested else (lambda X: X)
    gls = _Field(q, rho, np.asarray(r, dtype=float).ravel(), sinv)      # x0, y0, x1, y1, ...
    names = gls.modes(n)
    scatter, scatter_p, dof_full = _scatter(gls, names, dof, tested)
    scattered = scatter_p is not None and scatter_p < ALPHA
    # points that scatter more than the noise predicts make every term look significant: then the
    # terms are tested against the scatter seen (its square as the variance factor, dof_full dof)
    inflate = scatter ** 2 if scattered and scatter > 1 else 1.0
    tests = _Tests(gls, inflate, dof_full if inflate > 1 else dof) if tested else None
    chosen = tests.select(names) if tests is not None else []
    A, b, _, _ = gls.fit([nm for nm in names if nm in chosen] if tested else names)
    terms = _terms(gls, tests, names, chosen, (A, b))
    suspects = _far_off(gls, (A, b), expected, ids) if tested and expected is not None else []
    kind, findings, text = _words(terms, tested, scatter, scattered, suspects, n, cal.units)
    return Pattern(kind, findings, text, terms, scatter, scatter_p, [float(c) for c in c_uv], rho, suspects)


__all__ = ["ALPHA", "MEANING", "MODES", "Mode", "Pattern", "Term", "design", "diagnose", "field_frame"]
