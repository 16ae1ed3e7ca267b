# Long: the model choice is one procedure, specified step by step in the docstring below (about 60 lines);
# its records, screening, scoring, rule and export restriction follow in that order.
"""Automatic model choice by cross-validation on the calibration pairs alone.

:func:`choose_model` is what ``calibrate(model="auto")`` and
``eyetohand calibrate --model auto`` use.

Procedure
---------
1. Candidates: the registered models that declare themselves automatic candidates
   (:attr:`Model.auto_candidate`) for pairs at the heights their :attr:`Model.height_mode` takes
   (:func:`automatic_candidates`), a coarse set: at one height affine, similarity, homography,
   homography + k1, homography + k1, k2, p1, p2, the pinhole camera with five lens terms and a
   free principal point; at two or more the 3x4 projection, 3x4 + k1, 3x4 + k1, k2, p1, p2,
   pinhole k1, pinhole five terms.  Models needing more pairs than a training fold holds (their
   minimum, or :attr:`Model.auto_min_pairs`) are skipped and listed with the reason: the pinhole
   with a free principal point and tangential terms and the 12-parameter lens need 12, so nine
   pairs get neither.  Every other registered model stays available by name; the paper's model
   is no candidate: at one height its 12 parameters span the same family of maps as the affine
   model (an affine map of the image onto the plane), so it would only duplicate that row.
2. Folds: leave-one-out for ``n <= 40`` pairs, else 10-fold with a seeded
   permutation.  In every fold the candidate is fitted on the training pairs
   by least squares on its own objective (:meth:`Model.fold_objective`: robot
   units, or the reprojection error in pixels of the pinhole kinds) when
   ``optimizer`` is not ``"none"`` (or when the model's own fit is least
   squares, ``fit_is_least_squares``): every fold starts from the candidate's
   least-squares fit to all pairs and takes Gauss-Newton steps on its own
   training pairs, all folds in one batched evaluation (exact in one step for
   models linear in their parameters; falls back to one refit per fold,
   :meth:`Model.own_refit` or ``lsq``, if a step does not descend).  Otherwise (``"none"`` with a non-least-squares linear fit,
   e.g. the homography's DLT) every fold gets its own :meth:`Model.fit` (the particle swarm is never
   used inside the cross-validation: it is slow, and least squares reaches the
   same minimum for these models); the held-out pairs are then mapped at their
   own heights.
3. Score: the CV rms of the held-out errors (2-norm of the x, y error in robot units;
   z is given to multi-height models and fixed for the others, so its error is no model's), and its
   standard error by the delta method on the mean squared error,
   ``se(rms) = sd(e_i^2) / (sqrt(n) * 2 * rms)`` over the held-out pairs.
4. Rule: the simplest model (fewest parameters) whose CV rms is within one
   standard error of the best (``cv_rms <= best + se(best)``), so that nine
   points do not get a cubic.

5. Export restriction (``exportable``, optional): a user who must deliver a file in one export
   format (:mod:`eyetohand.exchange.export`) has the rule of step 4 (and the admission of corrected
   candidates) applied to the candidates that format can express exactly
   (:attr:`Model.export_formats`) only.  The choice is made once over all candidates too, so that
   the reason says what the restriction costs: the unrestricted choice and its CV rms against the
   restricted one's.  Every candidate is cross-validated either way; the restriction is a
   parameter of the rule, not another procedure.

With ``outliers`` other than ``"none"`` (:func:`eyetohand.fitting.outliers.find_outliers`
with the same mode), every candidate rejects outliers once on all pairs
(``n_outliers`` in its row) and is trained on its own inliers.  To compare
candidates on the same data, the errors are scored on the pairs that at least
half of the *sharpest* candidates keep: a model that calls good points outliers
is still scored on them, and one that absorbs a mis-detection is not rewarded
for it.  The sharpest candidates are those whose robust noise estimate
(``OutlierReport.sigma``) is within :data:`SHARP_FACTOR` of the smallest one: a
model that misfits the data (an affine map of a tilted, distorted image) has a
noise estimate many times larger, cannot tell a mis-detection from its own
error, and so has no vote.  With nine pairs and one mis-detection of 5-30 px
the affine, similarity and quadratic candidates keep it while the radial lens
model rejects it; a plain majority would score every candidate on the
mis-detection and hand the choice to the simplest model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ..core.errors import DegenerateError, EyetohandError, InputError
from ..data.pairs import PointPairs
from ..models import MODELS, Model, catalogue, corrected, get_model
from ..models.forms import EXPORT_FORMATS, refusal
from ..optimize import get_optimizer
from .checks import check_pairs, check_seed, model_class
from .crossval import K_FOLDS, LOO_MAX, corrected_held_out, cv_score, folds_for, held_out_errors
from .outliers import check_mode, search as search_outliers
from .pipeline import FitCache

#: candidates whose robust noise estimate is within this factor of the smallest vote on the scored pairs
SHARP_FACTOR = 2.0
#: add the residual-corrected candidates ``<base>+rbf`` (:func:`correction_candidates`)
CORRECTION = True
#: most pairs for which the corrected candidates are cross-validated (their folds cost O(N^3) each)
CORRECTION_MAX_PAIRS = 300
#: a corrected candidate enters the rule only when its held-out squared errors are below those of
#: the plain choice by this many paired standard errors (see :func:`admit_corrections`)
CORRECTION_T = 2.0


@dataclass
class CandidateRow:
    """One line of the candidates table (robot units)."""

    model: str
    n_params: int
    cv_rms: float = math.nan
    cv_se: float = math.nan
    train_rms: float = math.nan
    max: float = math.nan          #: largest held-out error
    n_outliers: int = 0
    note: str = ""                 #: why it was skipped, if it was
    #: effective number of parameters (trace of the hat matrix) of a smoother (``<base>+rbf``);
    #: NaN for the parametric models, whose complexity is ``n_params``
    dof: float = math.nan

    @property
    def ok(self) -> bool:
        return math.isfinite(self.cv_rms)

    @property
    def complexity(self) -> float:
        """What "simpler" means in the rule: ``dof`` when known, else ``n_params``."""
        return self.dof if math.isfinite(self.dof) else float(self.n_params)

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"model": self.model, "n_params": self.n_params, "cv_rms": num(self.cv_rms),
                "cv_se": num(self.cv_se), "train_rms": num(self.train_rms), "max": num(self.max),
                "n_outliers": self.n_outliers, "note": self.note,
                **({"dof": float(self.dof)} if math.isfinite(self.dof) else {})}


@dataclass
class Selection:
    """Result of :func:`choose_model`.

    Attributes
    ----------
    kind : str
        The chosen model.
    reason : str
        One sentence: why this one.
    rows : list of CandidateRow
        Every candidate considered, in registry order (skipped ones with a note).
    scheme : str
        ``"leave-one-out"`` or ``"10-fold"``.
    refine : str
        Refinement used in the folds (``"lsq"`` or ``"none"``).
    n_pairs : int
        Pairs given.
    n_scored : int
        Pairs the CV errors are scored on (all of them without outlier rejection).
    units : str
    """

    kind: str
    reason: str
    rows: list[CandidateRow]
    scheme: str
    refine: str
    n_pairs: int
    n_scored: int
    units: str = "mm"
    excluded_ids: list[str] = field(default_factory=list)
    #: the export format the choice was restricted to (None: all candidates)
    exportable: str | None = None
    #: with ``exportable``: the choice the rule makes over all candidates (its row is in ``rows``)
    unrestricted: str | None = None
    #: each candidate's outlier report (not saved: the chosen one is the calibration's own)
    reports: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        out = {"chosen": self.kind, "reason": self.reason, "scheme": self.scheme, "refine": self.refine,
               "n_pairs": self.n_pairs, "n_scored": self.n_scored, "units": self.units,
               "rule": "fewest parameters (effective ones, dof, for a smoother) with cv_rms <= best cv_rms + "
                       "its standard error",
               "excluded_ids": list(self.excluded_ids),
               "candidates": [r.to_dict() for r in self.rows]}
        if self.exportable is not None:
            out.update(exportable=self.exportable, unrestricted=self.unrestricted)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Selection":
        def f(v: Any) -> float:
            return math.nan if v is None else float(v)
        rows = [CandidateRow(r["model"], int(r["n_params"]), f(r.get("cv_rms")), f(r.get("cv_se")),
                             f(r.get("train_rms")), f(r.get("max")), int(r.get("n_outliers", 0)),
                             str(r.get("note", "")), f(r.get("dof"))) for r in d.get("candidates", [])]
        exportable, unrestricted = d.get("exportable"), d.get("unrestricted")
        return cls(str(d.get("chosen")), str(d.get("reason", "")), rows, str(d.get("scheme", "")),
                   str(d.get("refine", "")), int(d.get("n_pairs", 0)), int(d.get("n_scored", 0)),
                   str(d.get("units", "mm")), list(d.get("excluded_ids", [])),
                   None if exportable is None else str(exportable), None if unrestricted is None else str(unrestricted))

    def chosen_row(self) -> CandidateRow | None:
        """The candidates-table row of the chosen model."""
        return next((r for r in self.rows if r.model == self.kind), None)

    def unrestricted_row(self) -> CandidateRow | None:
        """With an export restriction: the row of the choice over all candidates."""
        return next((r for r in self.rows if r.model == self.unrestricted), None)

    def format_table(self) -> str:
        """The candidates table as aligned text, with the choice marked ``*``."""
        return format_rows([r.to_dict() for r in self.rows], self.kind, self.units, self.scheme, self.reason)


def format_rows(rows: Sequence[dict[str, Any]], chosen: str, units: str, scheme: str = "", reason: str = "") -> str:
    """Text table of candidate rows (dicts as in :meth:`Selection.to_dict`)."""
    def fmt(v: Any) -> str:
        return "-" if v is None else f"{v:.4g}"
    head = f"  {'model':<16} {'params':>6} {'cv rms':>9} {'cv se':>9} {'train rms':>9} {'cv max':>9} {'outliers':>8}"
    lines = [f"model choice by {scheme} cross-validation (errors in {units}):" if scheme else f"errors in {units}:", head]
    for r in rows:
        mark = "*" if r["model"] == chosen else " "
        if r.get("cv_rms") is None:
            lines.append(f"{mark} {r['model']:<16} {r['n_params']:>6}  skipped: {r.get('note', '')}")
            continue
        size = f"{r['dof']:.1f}" if r.get("dof") is not None else f"{r['n_params']}"
        lines.append(f"{mark} {r['model']:<16} {size:>6} {fmt(r['cv_rms']):>9} {fmt(r['cv_se']):>9} "
                     f"{fmt(r['train_rms']):>9} {fmt(r['max']):>9} {r['n_outliers']:>8}"
                     + (f"  {r['note']}" if r.get("note") else ""))
    if reason:
        lines.append(f"chose {chosen}: {reason}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- helpers

def refine_name(optimizer: str) -> str:
    """The refinement used inside cross-validation for a requested ``optimizer``:
    ``"none"`` keeps the linear fits, anything else uses ``lsq``."""
    return "none" if optimizer == "none" else "lsq"


def automatic_candidates(n_heights: int) -> list[type[Model]]:
    """The registered models that compete in the automatic choice for pairs at ``n_heights``
    distinct heights, in registry order: those that declare :attr:`Model.auto_candidate` and whose
    :attr:`Model.height_mode` takes such pairs.  A coarse set, each model a clear step up from the
    one before (docs/models.md, "Automatic choice"): over a finely graded set the lowest CV overfits
    and the one-standard-error rule stops at a biased middle model."""
    return [c for c in MODELS.values() if c.auto_candidate and c.height_mode.takes(n_heights)]


def candidate_classes(pairs: PointPairs, candidates: Sequence[str | Model] | None = None) -> list[type[Model]]:
    """Model classes considered for ``pairs``: the automatic candidates (step 1), or the kinds of
    ``candidates`` (InputError naming an unknown one)."""
    if candidates is None:
        return automatic_candidates(len(pairs.heights()))
    if isinstance(candidates, (str, Model)):
        raise InputError("`candidates` must be a sequence of model kinds")
    return [model_class(c) for c in candidates]


def check_auto(pairs: PointPairs, classes: Sequence[type[Model]] | None = None) -> int:
    """DegenerateError, in one sentence, when no candidate can be chosen for ``pairs`` (none for
    their number of heights, or too few pairs for every candidate, or too few to hold one out);
    else the fewest pairs a candidate needs.  The service calls it before it queues a job."""
    classes = candidate_classes(pairs) if classes is None else classes
    n = len(pairs)
    if not classes:
        raise DegenerateError(f"no registered model can be chosen automatically for pairs at "
                              f"{len(pairs.heights())} height(s); give a model by name")
    fewest = min(cls.min_pairs() for cls in classes)
    if n < fewest:   # no candidate can have enough
        raise DegenerateError(f"every model needs at least {fewest} pairs; got {n}")
    if n == fewest:  # enough for a fit, not for a fit with one pair held out
        raise DegenerateError(f"the automatic choice needs at least {fewest + 1} pairs (every model needs "
                              f"{fewest}, and cross-validation holds one out); got {n}; give a model by name")
    return fewest


def one_se_rule(ok: Sequence[CandidateRow], units: str) -> tuple[CandidateRow, str]:
    """The rule of step 4 over the rows ``ok`` (all cross-validated): the simplest
    (:attr:`CandidateRow.complexity`) whose CV rms is within one standard error of the best;
    with the reason in one sentence."""
    best = min(ok, key=lambda r: r.cv_rms)
    limit = best.cv_rms + best.cv_se
    within = [r for r in ok if r.cv_rms <= limit]
    chosen = min(within, key=lambda r: (r.complexity, r.cv_rms))
    if chosen is best:
        return chosen, f"lowest CV rms ({best.cv_rms:.4g} {units})"
    return chosen, (f"fewest parameters with CV rms {chosen.cv_rms:.4g} within one standard error of the best "
                    f"({best.model}: {best.cv_rms:.4g} + {best.cv_se:.2g} {units})")


def ok_choice(ok: Sequence[CandidateRow], units: str) -> str:
    """The plain choice of :func:`one_se_rule` over ``ok``, as ``"name (cv rms)"``."""
    r = one_se_rule(ok, units)[0]
    return f"{r.model} ({r.cv_rms:.4g} {units})"


def admit_corrections(rows: Sequence[CandidateRow], errors: dict[str, np.ndarray],
                      plain: CandidateRow) -> list[CandidateRow]:
    """The corrected candidates allowed into the rule: those whose held-out squared errors are
    below the plain choice's by at least :data:`CORRECTION_T` paired standard errors,
    ``t = mean(d) / (sd(d) / sqrt(n))`` with ``d_i = e_plain,i^2 - e_corr,i^2`` over the scored
    pairs.  The one-standard-error rule alone does not protect against the extra candidates:
    with many smoothers tried, one of them beats the plain choice by chance on some noisy cells
    (measured in docs/models.md).  The others get a note with their ``t``."""
    out = []
    base = errors.get(plain.model)
    for r in rows:
        e = errors.get(r.model)
        if not r.ok or e is None or base is None:
            continue
        d = base ** 2 - e ** 2
        sd = float(np.std(d, ddof=1)) if d.size > 1 else math.inf
        t = float(np.mean(d)) / (sd / math.sqrt(d.size)) if sd > 0 else (math.inf if np.mean(d) > 0 else 0.0)
        if t >= CORRECTION_T:
            r.note = f"t = {t:.2f} against {plain.model}: admitted"
            out.append(r)
        else:
            r.note = f"t = {t:.2f} against {plain.model}: below {CORRECTION_T:g}, not admitted"
    return out


def scored_errors(row: CandidateRow, held_out: Callable[[], tuple[Any, np.ndarray]],
                  scored: np.ndarray) -> tuple[Any, np.ndarray] | None:
    """Score one candidates-table row: ``held_out()`` gives ``(fit, (N,) held-out errors)``; the
    row gets the CV rms, standard error and max of the errors on the ``scored`` pairs, and
    ``(fit, those errors)`` is returned.  None, with the row's note saying why, when a training
    fold cannot be fitted or maps a held-out pair to nothing finite."""
    try:
        fit, err = held_out()
    except (EyetohandError, np.linalg.LinAlgError) as exc:
        row.note = f"a training fold cannot be fitted: {exc}"
        return None
    e = err[scored]
    if not np.all(np.isfinite(e)):
        row.note = "a training fold gives an undefined mapping"
        return None
    row.cv_rms, row.cv_se, row.max = cv_score(e)
    return fit, e


def correction_candidates(pairs: PointPairs, bases: Sequence[type[Model]], masks: dict[str, np.ndarray],
                          scored: np.ndarray, seed: int | None, cache: FitCache,
                          errors: dict[str, np.ndarray] | None = None,
                          fold_params: dict[str, dict] | None = None) -> list[CandidateRow]:
    """Candidates-table rows of the residual-corrected models ``<base>+rbf``
    (:mod:`eyetohand.models.correction`), one per single-height base in ``bases``.

    Honest (nested) cross-validation: in every fold the base is refitted on the training pairs, on
    its own objective (the fold's refit from the base's own cross-validation when ``fold_params``
    has it, else :meth:`Model.own_refit` or ``lsq`` from its fit to all the base's inliers
    ``masks[base]``) and the
    correction is fitted to that fold's residuals with its hyper-parameters chosen again by
    leave-one-out on the training pairs alone; the held-out pairs are then predicted.  Pairs the
    base rejected as outliers but that are scored (``scored``) are predicted by the corrected fit
    to all the base's inliers.  The row's ``dof`` is the trace of the hat matrix of that fit
    (base and correction): the rule's measure of "simpler".  No rows for more than
    :data:`CORRECTION_MAX_PAIRS` pairs.  ``errors`` (optional) receives each row's held-out
    errors on the scored pairs.  ``fold_params`` (optional): per base kind, its fold refits from
    its own cross-validation (the same folds), which the nested folds start from instead of
    refitting the base.
    """
    rows: list[CandidateRow] = []
    if len(pairs) > CORRECTION_MAX_PAIRS:
        return rows
    for base in bases:
        if base.multi_height:
            continue
        cls = corrected(base)
        mask = masks[base.kind]
        row = CandidateRow(cls.kind, base.n_parameters(), n_outliers=int(len(pairs) - mask.sum()))
        rows.append(row)
        fp = None if fold_params is None else fold_params.get(base.kind)
        got = scored_errors(row, lambda: corrected_held_out(cls, pairs, mask, scored, seed, cache, fp), scored)
        if got is None:
            continue
        full, e = got
        row.n_params = full.n_params
        row.dof = full.dof
        row.train_rms = float(np.sqrt(np.mean(np.sum(full.residuals(cache.subset(mask))[:, :2] ** 2, axis=1))))
        if errors is not None:
            errors[cls.kind] = e
    return rows


# --------------------------------------------------------------------------- main

def check_exportable(model: Any, exportable: str | None) -> None:
    """InputError unless ``exportable`` is None or an export format, and a model given by name (not
    ``"auto"``) is one that format can express exactly (the message names the formats that can)."""
    if exportable is None:
        return
    if exportable not in EXPORT_FORMATS:
        raise InputError(f"`exportable` must be one of {', '.join(EXPORT_FORMATS)}; got {exportable!r}")
    if not (isinstance(model, str) and model == "auto"):
        why = refusal(model_class(model), exportable)
        if why is not None:
            raise InputError(f"{why}; or let the model be chosen (model 'auto') among those format {exportable!r} "
                             "can express")


def choose_model(pairs: PointPairs, optimizer: str = "lsq", seed: int | None = 0, outliers: str = "none",
                 candidates: Sequence[str | Model] | None = None, cache: FitCache | None = None,
                 exportable: str | None = None) -> Selection:
    """Choose a model for ``pairs`` by cross-validation (see the module docstring).

    Parameters
    ----------
    pairs : PointPairs
        The calibration pairs (nothing else is used).
    optimizer : str
        The optimizer the final fit will use; inside the folds ``"none"`` keeps
        the linear fits and anything else uses ``lsq``.
    seed : int, optional
        Seed of the k-fold permutation and of the outlier search.
    outliers : str
        ``"none"``, or a mode of :func:`eyetohand.fitting.outliers.find_outliers`.
    candidates : sequence of str or Model, optional
        Restrict (or extend) the candidates to these kinds (a model stands for its kind); default:
        the automatic candidates the model classes declare (step 1).
    cache : FitCache, optional
        Fits and outlier searches of these pairs to share with the caller (``calibrate`` reuses
        the chosen candidate's outlier report and fit from it).
    exportable : str, optional
        An export format (``opencv``, ``json``, ``lut``): choose only among the candidates it can
        express exactly, and say in the reason what that costs (step 5 of the module docstring).

    Returns
    -------
    Selection

    Raises
    ------
    DegenerateError
        When no candidate can be fitted (with each candidate's reason).
    """
    pairs = check_pairs(pairs)
    get_optimizer(optimizer)
    seed = check_seed(seed)
    outliers = check_mode(outliers, allow_none=True)
    check_exportable("auto", exportable)
    classes = candidate_classes(pairs, candidates)
    if cache is None or cache.pairs is not pairs:
        cache = FitCache(pairs)
    return choose(pairs, classes, refine_name(optimizer), seed, outliers, cache, exportable,
                  automatic=candidates is None)


def choose(pairs: PointPairs, classes: Sequence[type[Model]], refine: str, seed: int | None, outliers: str,
           cache: FitCache, exportable: str | None = None, automatic: bool = True) -> Selection:
    """:func:`choose_model` on checked arguments: the candidate classes, the folds' refinement
    (``"lsq"`` or ``"none"``), the outlier mode; ``automatic``: the candidates are the automatic
    ones (their :meth:`Model.auto_pairs` apply, and the corrected candidates are tried).  The
    entry of :func:`eyetohand.calibrate`."""
    n = len(pairs)
    fewest = check_auto(pairs, classes)
    cands = _screen(pairs, classes, refine, seed, outliers, cache, automatic)
    if not cands.usable:
        if n <= fewest:     # enough for a fit, not for a fit with one pair held out
            raise DegenerateError(f"the automatic choice needs at least {fewest + 1} pairs (every model needs "
                                  f"{fewest}, and cross-validation holds one out); got {n}; give a model by name")
        notes = "; ".join(f"{r.model}: {r.note}" for r in cands.rows)
        raise DegenerateError(f"no candidate model can be fitted from these {n} pairs ({notes})")
    scored = _scored_pairs(cands, n)
    _cross_validate(pairs, cands, scored, seed)
    ok = [r for r in cands.rows if r.ok]
    if not ok:
        notes = "; ".join(f"{r.model}: {r.note}" for r in cands.rows)
        raise DegenerateError(f"no candidate model survives cross-validation on these {n} pairs ({notes})")
    rule = _Rule(pairs, cands, ok, scored, seed, cache, corrections=CORRECTION and automatic)
    chosen, reason = rule(lambda kind: True)
    unrestricted = None
    if exportable is not None:
        chosen, reason, unrestricted = _restricted(rule, chosen, exportable, cands.rows, ok, pairs)
    excluded = [pairs.ids[i] for i in np.nonzero(~scored)[0]]
    scheme = "leave-one-out" if n <= LOO_MAX else f"{K_FOLDS}-fold"
    return Selection(chosen.model, reason, cands.rows, scheme, refine, n, int(scored.sum()), pairs.units, excluded,
                     exportable=exportable, unrestricted=unrestricted, reports=cands.reports)


@dataclass
class _Field:
    """The candidates as the choice goes through them (rows in order; the rest by kind)."""

    rows: list[CandidateRow] = field(default_factory=list)
    usable: list[type[Model]] = field(default_factory=list)     #: fitted on their inliers
    masks: dict[str, np.ndarray] = field(default_factory=dict)  #: each candidate's inliers
    sigmas: dict[str, float] = field(default_factory=dict)      #: each candidate's robust noise estimate
    fulls: dict[str, Model] = field(default_factory=dict)       #: each candidate's fit to its inliers
    refines: dict[str, str] = field(default_factory=dict)       #: each candidate's fold refits
    reports: dict[str, Any] = field(default_factory=dict)       #: each candidate's outlier report
    errors: dict[str, np.ndarray] = field(default_factory=dict)  #: held-out errors on the scored pairs
    fold_fits: dict[str, dict] = field(default_factory=dict)    #: each candidate's Gauss-Newton fold refits


def _screen(pairs: PointPairs, classes: Sequence[type[Model]], refine: str, seed: int | None, outliers: str,
            cache: FitCache, automatic: bool) -> _Field:
    """Every candidate's row: its outlier search (with ``outliers`` other than ``"none"``), whether
    a training fold holds the pairs it needs, and its fit to its inliers; the usable ones."""
    n = len(pairs)
    out = _Field()
    for cls in classes:
        row = CandidateRow(cls.kind, cls.n_parameters())
        out.rows.append(row)
        mask = np.ones(n, dtype=bool)
        if outliers != "none":
            try:
                rep = search_outliers(pairs, cls, outliers, seed, cache=cache)
                out.reports[cls.kind] = rep
                mask = np.zeros(n, dtype=bool)
                mask[np.asarray(rep.inliers)] = True
                out.sigmas[cls.kind] = float(getattr(rep, "sigma", math.nan))
            except (EyetohandError, np.linalg.LinAlgError) as exc:
                row.note = f"outlier search failed: {exc}"
                continue
            row.n_outliers = int(n - mask.sum())
        n_in = int(mask.sum())
        folds, _ = folds_for(n_in, seed)
        n_train = n_in - max(len(f) for f in folds)
        need = cls.auto_pairs() if automatic else cls.min_pairs()
        if need > n_train:
            row.note = f"needs {need} pairs, a training fold has {n_train}"
            continue
        try:
            full = cache.fit(cls, mask, refine)
        except (EyetohandError, np.linalg.LinAlgError) as exc:
            row.note = str(exc)
            continue
        row.n_params = full.n_params
        row.train_rms = float(np.sqrt(np.mean(np.sum(full.residuals(cache.subset(mask))[:, :2] ** 2, axis=1))))
        out.masks[cls.kind] = mask
        out.fulls[cls.kind] = full
        # folds: Gauss-Newton from the all-pairs least-squares fit when the final fit is least
        # squares (refinement asked for, or a model whose own fit is least squares); else
        # each fold gets the model's own linear fit
        out.refines[cls.kind] = "lsq" if (refine != "none" or cls.fit_is_least_squares) else "none"
        out.usable.append(cls)
    return out


def _scored_pairs(cands: _Field, n: int) -> np.ndarray:
    """(N,) bool: the pairs the candidates are scored on, those that at least half of the sharpest
    candidates keep (all of them without outlier rejection)."""
    sig = np.array([cands.sigmas.get(c.kind, math.nan) for c in cands.usable])
    voters = cands.usable
    if np.isfinite(sig).any():
        voters = [c for c, sg in zip(cands.usable, sig) if np.isfinite(sg) and sg <= SHARP_FACTOR * np.nanmin(sig)]
    votes = np.sum([cands.masks[c.kind] for c in voters], axis=0)
    scored = votes * 2 >= len(voters)
    return scored if scored.any() else np.ones(n, dtype=bool)


def _cross_validate(pairs: PointPairs, cands: _Field, scored: np.ndarray, seed: int | None) -> None:
    """Every usable candidate's row scored by the cross-validation on its inliers (:mod:`.crossval`),
    the pairs it rejected but that are scored predicted from all its inliers; its held-out errors
    and fold refits kept in ``cands``."""
    for cls in cands.usable:
        row = next(r for r in cands.rows if r.model == cls.kind)
        mask = cands.masks[cls.kind]
        folds, _ = folds_for(int(mask.sum()), seed)
        idx_in = np.nonzero(mask)[0]
        folds = [idx_in[f] for f in folds]
        extra = np.nonzero(scored & ~mask)[0]
        if extra.size:
            folds.append(extra)
        fold_fits = cands.fold_fits[cls.kind] = {}
        refine, start = cands.refines[cls.kind], cands.fulls[cls.kind]
        got = scored_errors(row, lambda: (None, held_out_errors(cls, pairs, mask, folds, refine, seed, start=start,
                                                                fold_params=fold_fits)), scored)
        if got is not None:
            cands.errors[cls.kind] = got[1]


class _Rule:
    """Step 4 over the rows whose model a predicate allows, with the corrected candidates of the
    plain choice and of the best plain row admitted when their held-out errors are clearly better
    (:func:`correction_candidates`, each cross-validated once, its row appended to the table)."""

    def __init__(self, pairs: PointPairs, cands: _Field, ok: list[CandidateRow], scored: np.ndarray,
                 seed: int | None, cache: FitCache, corrections: bool):
        self.pairs, self.cands, self.ok, self.scored = pairs, cands, ok, scored
        self.seed, self.cache, self.corrections = seed, cache, corrections
        self.tried: dict[str, CandidateRow] = {}        # corrected kind -> its row

    def __call__(self, allowed: Callable[[str], bool]) -> tuple[CandidateRow, str] | None:
        units = self.pairs.units
        ok_a = [r for r in self.ok if allowed(r.model)]
        if not ok_a:
            return None
        chosen, reason = one_se_rule(ok_a, units)
        if not self.corrections:
            return chosen, reason
        f = self.cands
        best_plain = min(ok_a, key=lambda r: r.cv_rms)
        tried = {chosen.model, best_plain.model}
        bases = [c for c in f.usable if c.kind in tried and f.errors.get(c.kind) is not None
                 and not c.multi_height and allowed(corrected(c).kind)]
        kinds = [corrected(c).kind for c in bases]
        new = [c for c, k in zip(bases, kinds) if k not in self.tried]
        for r in correction_candidates(self.pairs, new, f.masks, self.scored, self.seed, self.cache, f.errors,
                                       f.fold_fits):
            self.tried[r.model] = r
            f.rows.append(r)
        admitted = admit_corrections([self.tried[k] for k in kinds if k in self.tried], f.errors, chosen)
        if admitted:
            chosen, reason = one_se_rule(ok_a + admitted, units)
            if chosen in admitted:
                reason += (f"; its held-out errors beat {ok_choice(ok_a, units)} by "
                           f"{CORRECTION_T:g} paired standard errors or more")
        return chosen, reason


def _restricted(rule: _Rule, free: CandidateRow, exportable: str, rows: list[CandidateRow],
                ok: list[CandidateRow], pairs: PointPairs) -> tuple[CandidateRow, str, str]:
    """Step 5: the rule over the candidates format ``exportable`` can express exactly, its reason
    saying what that costs against the unrestricted choice ``free``; the rows it cannot express
    noted."""
    def expressible(kind: str) -> bool:
        return exportable in get_model(kind).export_formats

    got = rule(expressible)
    if got is None:
        raise DegenerateError(f"no candidate model that format {exportable!r} can express exactly can be "
                              f"chosen from these {len(pairs)} pairs; the candidates were "
                              f"{', '.join(r.model for r in ok)}")
    chosen, reason = got
    what = f"among the models format {exportable!r} can express"
    if chosen is free:
        reason += f"; {what}, which is the unrestricted choice too"
    else:
        u = pairs.units
        ratio = f", {chosen.cv_rms / free.cv_rms:.3g} times as large" if free.cv_rms > 0 else ""
        reason += (f"; {what}: the unrestricted choice would be {free.model} with CV rms {free.cv_rms:.4g} "
                   f"{u} against {chosen.model}'s {chosen.cv_rms:.4g} {u}{ratio}")
    for r in rows:
        if not expressible(r.model):
            r.note = "; ".join(x for x in (r.note, f"not expressible as {exportable}") if x)
    return chosen, reason, free.model


def model_menu() -> list[dict[str, Any]]:
    """The model menu of the service's ``/api/models`` and the page: every kind of the registry
    (:func:`eyetohand.models.catalogue`), then ``auto``, the automatic choice."""
    return catalogue() + [{"kind": "auto", "summary": "choose the model by cross-validation", "multi_height": False,
                           "min_pairs": 0, "corrected": False, "export_formats": []}]
