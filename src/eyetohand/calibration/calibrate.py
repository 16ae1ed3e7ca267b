"""Make a calibration from pairs: :func:`calibrate`, top-down.

:func:`calibrate` checks its arguments once into a :class:`CalibrateRequest` (the inner steps trust
it), then :func:`run` reads as what it does:

1. **choose** the model by cross-validation, when none is named (:func:`eyetohand.fitting.choice.choose`);
2. **reject outliers** with the model's outlier search (:func:`eyetohand.fitting.outliers.search`);
3. **fit** the model to the inliers with the optimizer asked for (the fit pipeline,
   :meth:`eyetohand.fitting.pipeline.FitCache.fit_result`);
4. **describe** the fit: calibrated area, conditioning, noise, uncertainty
   (:func:`eyetohand.fitting.diagnostics.describe_fit`), into a :class:`~.record.Calibration`.

Each step is a call into one module of :mod:`eyetohand.fitting`, which does not call back; they share
one :class:`~eyetohand.fitting.pipeline.FitCache`, so that the final fit and the outlier report of a
chosen model are the choice's own.  Pairs at several tool angles go through :func:`calibrate_rotation`,
which estimates the target's offset on the tool with the same steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import DegenerateError, InputError
from ..data.pairs import PointPairs
from ..fitting.checks import check_optimizer, check_pairs, check_seed, model_class
from ..fitting.choice import candidate_classes, check_exportable, choose, refine_name
from ..fitting.diagnostics import describe_fit
from ..fitting.outliers import OutlierReport, check_mode, search
from ..fitting.pipeline import LSQ, FitCache, default_settings, fit
from ..fitting.rotation import (
    ANGLE_TOL,
    ToolOffset,
    angle_groups,
    check_identifiable,
    estimate,
    initial_offset,
    reference_angle,
)
from ..models import MODELS, Model, get_model
from ..optimize import OptimizerSpec, Progress
from .record import Calibration, residual_metrics

#: most pairs :func:`calibrate` takes (memory and time stay linear in the number of pairs below it)
MAX_PAIRS = 10_000
#: pairs at the reference angle needed to start from a map fitted there (else from a zero offset)
GRID_MIN = 8


@dataclass(frozen=True)
class CalibrateRequest:
    """What :func:`calibrate` is asked, checked (:meth:`check`): the steps trust it.

    Attributes
    ----------
    model : Model class or None
        The model to fit; None: chosen by cross-validation.
    optimizer : OptimizerSpec
    settings : settings dataclass
        The optimizer's settings, checked and completed.
    seed : int or None
    outliers : str
        ``"none"``, ``"auto"`` or ``"ransac"``.
    exportable : str or None
        The export format the automatic choice is restricted to.
    target_on_axis : bool
    progress : callable or None
        Progress of the final fit's optimizer (not part of what the calibration is).
    """

    model: type[Model] | None
    optimizer: OptimizerSpec
    settings: Any
    seed: int | None
    outliers: str
    exportable: str | None = None
    target_on_axis: bool = False
    progress: Progress | None = dataclasses.field(default=None, compare=False)

    @classmethod
    def check(cls, pairs: Any, model: Any = "auto", optimizer: Any = "lsq", seed: Any = 0, settings: Any = None,
              progress: Progress | None = None, outliers: Any = "auto", exportable: Any = None,
              target_on_axis: Any = False) -> "CalibrateRequest":
        """The arguments of :func:`calibrate` checked, each with its own message (InputError), before
        any work."""
        check_pairs(pairs)
        if len(pairs) > MAX_PAIRS:
            raise InputError(f"calibrate takes at most {MAX_PAIRS} pairs; got {len(pairs)} (tens to a few thousand "
                             "pairs spread over the image determine any model: use a subset)")
        outliers = check_mode(outliers, allow_none=True)
        auto = isinstance(model, str) and model == "auto"
        cls_ = None if auto else model_class(model)
        check_exportable("auto" if auto else cls_.kind, exportable)
        seed = check_seed(seed)
        check_target_on_axis(pairs, target_on_axis)
        spec, checked = check_optimizer(optimizer, settings)         # bad settings fail before any work
        return cls(cls_, spec, checked, seed, outliers, exportable, bool(target_on_axis), progress)

    def fixed(self, model: type[Model] | None) -> "CalibrateRequest":
        """The request for the steps of the rotation path before the final fit: ``model`` (None:
        chosen), least squares with its default settings, no progress."""
        return dataclasses.replace(self, model=model, optimizer=LSQ, settings=default_settings(LSQ), progress=None)


def calibrate(pairs: PointPairs, model: str | Model = "auto", optimizer: str = "lsq", seed: int | None = 0,
              settings: dict[str, Any] | None = None, progress: Progress | None = None,
              outliers: str = "auto", exportable: str | None = None,
              target_on_axis: bool = False) -> Calibration:
    """Fit ``model`` to ``pairs`` and refine it with ``optimizer``.

    Parameters
    ----------
    pairs : PointPairs
        From :func:`eyetohand.load_pairs` or :func:`eyetohand.pairs_from_arrays`.
    model : str or Model
        A kind (a key of :data:`eyetohand.models.MODELS`, or ``"<base>+rbf"``), a model of that
        kind, or ``"auto"`` (the default) to choose one by cross-validation
        (:mod:`eyetohand.fitting.choice`).
    optimizer : str
        A key of :data:`eyetohand.optimize.OPTIMIZERS` (default ``lsq``: exact
        least squares in robot units; ``none``, ``pso``, ...).
    seed : int, optional
        Seed of every random choice; the same seed gives the same calibration.
    settings : dict, optional
        Optimizer settings (for ``pso``: ``{"preset": "paper"}`` and overrides).
    progress : callable, optional
        ``progress(generation, n_generations, best_fitness)`` of the final fit's optimizer (a fit
        the model choice made already is not run again, and reports nothing).
    outliers : str
        ``"none"`` keeps every pair; ``"auto"`` (the default) and ``"ransac"``
        (:mod:`eyetohand.fitting.outliers`) reject mis-detected pairs before the fit and
        report them by id in :attr:`Calibration.outliers`.
    exportable : str, optional
        An export format (``"opencv"``, ``"json"``, ``"lut"``, :mod:`eyetohand.exchange.export`) the
        calibration must be delivered in: the automatic choice considers only the models it can
        express exactly, and its reason says what that costs in CV error
        (:func:`eyetohand.fitting.choice.choose_model`); a model given by name must be one of them.
    target_on_axis : bool
        The target sits on the tool's rotation axis (its offset from the robot's point is zero),
        as the user knows: recorded in the file, and :meth:`Calibration.map` then gives the same
        position at any tool angle.  For pairs with no ``rz`` or all at one angle; pairs at several
        angles estimate the offset instead, and are refused with it.

    Returns
    -------
    Calibration
    """
    request = CalibrateRequest.check(pairs, model, optimizer, seed, settings, progress, outliers, exportable,
                                     target_on_axis)
    if pairs.rz is not None and len(angle_groups(pairs.rz)[0]) > 1:
        return calibrate_rotation(pairs, request)
    cal = run(pairs, request)
    cal.target_on_axis = request.target_on_axis
    return cal


def run(pairs: PointPairs, request: CalibrateRequest) -> Calibration:
    """:func:`calibrate` of pairs whose robot points are the target's (no tool offset to estimate):
    choose, reject outliers, fit, describe."""
    cache = FitCache(pairs)
    selection = None
    cls = request.model
    if cls is None:
        selection = choose(pairs, candidate_classes(pairs), refine_name(request.optimizer.name), request.seed,
                           request.outliers, cache, request.exportable)
        cls = get_model(selection.kind)
    report = reject_outliers(pairs, cls, request, cache)
    mask = None if report is None else report.inliers
    fit_ = cache.fit_result(cls, mask, request.optimizer, request.settings, request.seed, request.progress)
    fit_pairs = cache.subset(mask)
    final = fit_.model
    return Calibration(model=final, pairs=pairs, optimizer=fit_.result,
                       metrics=residual_metrics(final.residuals(fit_pairs)),  # on the pairs fitted
                       outliers=report, selection=selection,
                       diagnostics=describe_fit(fit_pairs, final, selection=selection))


def reject_outliers(pairs: PointPairs, cls: type[Model], request: CalibrateRequest,
                    cache: FitCache | None = None) -> OutlierReport | None:
    """The outlier search of the request's mode for model ``cls`` (a corrected model: its base's,
    :meth:`~eyetohand.models.Model.outlier_target`); None for mode ``"none"``."""
    if request.outliers == "none":
        return None
    return search(pairs, cls.outlier_target(), request.outliers, request.seed, cache=cache)


def check_target_on_axis(pairs: PointPairs, target_on_axis: Any) -> None:
    """InputError unless ``target_on_axis`` is a bool that ``pairs`` allow: pairs at several tool
    angles estimate the target's offset (zero if it is on the axis), so the declaration is for
    pairs with no ``rz`` or all at one angle."""
    if not isinstance(target_on_axis, (bool, np.bool_)):
        raise InputError(f"`target_on_axis` must be true or false; got {target_on_axis!r}")
    angles = None if pairs.rz is None else angle_groups(pairs.rz)[0]
    if target_on_axis and angles is not None and len(angles) > 1:
        raise InputError(
            f"target on axis: the pairs hold poses at {len(angles)} tool angles, from which the target's offset "
            "is estimated (zero if it is on the axis); calibrate without --target-on-axis (target_on_axis), "
            "which is for pairs at one tool angle or with no rz")


# --------------------------------------------------------------------------- several tool angles

def calibrate_rotation(pairs: PointPairs, request: CalibrateRequest) -> Calibration:
    """:func:`calibrate` of pairs at several tool angles: the map and the target's offset together.

    1. The pairs at the reference angle (the grid) choose the model, reject outliers and give a
       first map; it sends a pixel to the robot's point at that angle.  With fewer than
       :data:`GRID_MIN` pairs there (every pose at its own angle), the offset starts at zero and is
       refined with the models that declare :attr:`~eyetohand.models.Model.offset_start_pairs` (a
       homography, then the lens model with 12 pairs or more; at several heights the 3x4
       projection, then with k1), and the model is then chosen on the targets at that offset, the
       offset refined with it, until the choice stands.
    2. The rotated poses give a first offset by linear least squares through that map
       (:func:`eyetohand.fitting.rotation.initial_offset`).
    3. Outliers are searched on all pairs with the robot points moved to the target at that
       offset; the offset is then refined jointly with the map on the inliers
       (:func:`eyetohand.fitting.rotation.estimate`).
    4. The final calibration is the chosen model fitted (with the optimizer asked for) to the
       targets at the refined offset, outliers searched again there.
    """
    check_identifiable(pairs)
    ref = reference_angle(pairs.rz)
    grid = pairs.subset(np.flatnonzero(np.abs(pairs.rz - ref) <= ANGLE_TOL))
    first = None
    if len(grid) >= GRID_MIN:
        first = run(grid, request.fixed(request.model))
        cls = type(first.model)
        o0 = initial_offset(first.model.forward(first.model.params, pairs.uv, pairs.z), pairs, ref)
    else:
        # no grid at one angle (every pose at its own angle, say): from a zero offset with the
        # start models, on from each to the next when the pairs allow
        o0 = np.zeros(2)
        steps = [request.model] if request.model is not None else offset_start_models(pairs)
        if not steps:
            raise DegenerateError(f"no registered model refines a tool offset from a zero start on these "
                                  f"{len(pairs)} pairs; give a model by name")
        for cls in steps:
            o0 = estimate(pairs, lambda t, c=cls: fit(t, c).model, o0, ref)[0].offset
    fit_pairs = _offset_inliers(pairs, cls, request, ToolOffset(o0, np.zeros((2, 2)), ref, []), ref)
    offset, _ = estimate(fit_pairs, lambda t: fit(t, cls).model, o0, ref)
    chosen = None
    for _ in range(3 if first is None and request.model is None else 0):
        # the model chosen on the targets at the current offset, the offset refined with it, until
        # the choice stands (a homography's offset is biased under a strong lens)
        chosen = run(offset.targets(pairs), request.fixed(None))
        changed = type(chosen.model) is not cls
        cls = type(chosen.model)
        inl = chosen.inliers
        sub = pairs if inl.all() else pairs.subset(np.flatnonzero(inl))
        offset, _ = estimate(sub, lambda t: fit(t, cls).model, offset.offset, ref)
        if not changed:
            break
    cal = run(offset.targets(pairs), dataclasses.replace(request, model=cls, exportable=None))
    cal.pairs = pairs
    cal.tool_offset = offset
    if first is not None:
        cal.selection = first.selection   # the model was chosen on the grid, at the reference angle
    elif chosen is not None:
        cal.selection = chosen.selection
    return cal


def offset_start_models(pairs: PointPairs) -> list[type[Model]]:
    """The models that refine a tool offset from a zero start on ``pairs``, in registry order:
    those that declare :attr:`~eyetohand.models.Model.offset_start_pairs`, for pairs at heights
    their height mode takes, when there are that many pairs."""
    n_heights = len(pairs.heights())
    return [c for c in MODELS.values() if c.offset_start_pairs is not None
            and c.height_mode.takes(n_heights) and len(pairs) >= c.offset_start_pairs]


def _offset_inliers(pairs: PointPairs, cls: type[Model], request: CalibrateRequest, start: ToolOffset,
                    ref: float) -> PointPairs:
    """The pairs the offset is estimated on: the inliers of the outlier search on the targets at the
    ``start`` offset (DegenerateError naming the turned poses rejected when the rest cannot
    determine the offset)."""
    if request.outliers == "none":
        return pairs
    mask = search(start.targets(pairs), cls, request.outliers, request.seed).inliers
    if mask.all():
        return pairs
    fit_pairs = pairs.subset(np.flatnonzero(mask))
    try:
        check_identifiable(fit_pairs)
    except DegenerateError as exc:
        turned = np.abs((pairs.rz - ref + 180.0) % 360.0 - 180.0) > ANGLE_TOL
        lost = [pairs.ids[i] for i in np.flatnonzero(~mask & turned)]
        raise DegenerateError(
            f"the outlier search rejected {len(lost)} of the {int(turned.sum())} turned poses "
            f"({', '.join(lost)}); without them {exc}; check those poses' detections, or add poses "
            "at other angles") from None
    return fit_pairs


__all__ = ["CalibrateRequest", "GRID_MIN", "MAX_PAIRS", "calibrate", "calibrate_rotation", "check_target_on_axis",
           "run"]
