"""After a verification: refit with the old and the fresh pairs (:func:`update_calibration`), and
say how far the map moved (:func:`eyetohand.analysis.compare.compare_maps`, the difference of the
old and the new map over the area both were calibrated on)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ...calibration.calibrate import calibrate
from ...calibration.record import Calibration
from ...core.errors import InputError
from ...data.pairs import PointPairs, pairs_from_arrays
from ...fitting.checks import check_pairs
from ...optimize import get_optimizer
from ..compare import compare_maps
from .statistics import working_height


def merged_pairs(old: PointPairs, new: PointPairs) -> tuple[PointPairs, dict[str, str]]:
    """``old`` followed by ``new`` with unique ids: a new id already used becomes ``id-2``
    (``id-3``, ... when that is taken too), their tool angles ``rz`` kept (both have them or
    neither).  Returns the pairs and the renames (new id -> given id)."""
    if new.units != old.units:
        raise InputError(f"{new.source}: the new pairs are in {new.units} but the calibration is in {old.units}; "
                         f"give them in {old.units}")
    if (old.rz is None) != (new.rz is None):
        raise InputError(f"{new.source}: the calibration's pairs {'have no' if old.rz is None else 'have'} tool "
                         f"angles (column rz) but the new pairs {'do' if old.rz is None else 'do not'}; give rz "
                         "for both or for neither")
    used = set(old.ids)
    ids, renamed = [], {}
    for s in new.ids:
        t, k = s, 2
        while t in used:
            t, k = f"{s}-{k}", k + 1
        used.add(t)
        ids.append(t)
        if t != s:
            renamed[t] = s
    merged = pairs_from_arrays(np.vstack([old.uv, new.uv]), np.vstack([old.xyz, new.xyz]),
                               ids=list(old.ids) + ids, units=old.units,
                               source=f"{old.source} and {new.source}",
                               rz=None if old.rz is None else np.concatenate([old.rz, new.rz]))
    return merged, renamed


def _check_height(cal: Calibration, new_pairs: PointPairs) -> None:
    """A one-height calibration takes new pairs at its working height only."""
    if cal.model.multi_height:
        return
    z0, tol = working_height(cal)
    bad = np.abs(new_pairs.z - z0) > tol
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{new_pairs.where(i)}: z = {new_pairs.z[i]:g} but the calibration's pairs are at "
                         f"z = {z0:g} (model {cal.model.kind} fits one height); give pairs at that height "
                         "or calibrate anew at several heights (model 'multiheight')")


def update_calibration(cal: Calibration, new_pairs: PointPairs, seed: int | None = None
                       ) -> tuple[Calibration, dict[str, Any], dict[str, str]]:
    """Refit ``cal`` with its own pairs and ``new_pairs``: the same model kind, optimizer,
    settings, seed, outlier mode and declared on-axis target as ``cal`` (its file says which),
    rejected outliers included (the outlier search runs again on all pairs).

    Returns the new calibration, how far the map moved (:func:`~eyetohand.analysis.compare.compare_maps`
    of ``cal`` and the new calibration) and the renamed new ids (:func:`merged_pairs`).  ``cal``
    is not changed.
    """
    check_pairs(new_pairs, "new_pairs")
    _check_height(cal, new_pairs)
    merged, renamed = merged_pairs(cal.pairs, new_pairs)
    # the camera's image size: the new pairs', else the one the calibration's model kept
    size = new_pairs.image_size or cal.model.state.get("image_size")
    if size is not None:
        merged = merged.with_image_size(tuple(size))
    opt = cal.optimizer
    # the settings as run, without what the optimizer derived (lsq records its `method`)
    known = {f.name for f in dataclasses.fields(get_optimizer(opt.name or "none").settings_cls)}
    settings = {k: v for k, v in (opt.settings or {}).items() if k in known} or None
    outliers = cal.outliers.mode if cal.outliers is not None else "none"
    new = calibrate(merged, model=cal.model.kind, optimizer=opt.name or "none",
                    seed=opt.seed if seed is None else seed, settings=settings, outliers=outliers,
                    target_on_axis=cal.target_on_axis)
    return new, compare_maps(cal, new), renamed


__all__ = ["merged_pairs", "update_calibration"]
