"""Whether two calibrations have the same geometry for a robot -- units, the heights each maps at,
the calibrated pixel area (:func:`compare_geometry`): what an activation must be confirmed for.
How far apart their maps are is :func:`eyetohand.analysis.compare.compare_maps`."""

from __future__ import annotations

from typing import Any

from ..analysis.compare import common_area, heights_text, hull_area
from ..calibration.record import Calibration

#: a calibration whose calibrated area covers less than this share of the area of the calibration
#: in use is of another pixel area: the robot's points in the rest of the area in use would be
#: extrapolated
MIN_COVER = 0.8


def compare_geometry(in_use: Calibration, other: Calibration) -> dict[str, Any]:
    """Whether ``other`` has the geometry of ``in_use`` (a cell's active calibration): the same
    units, the same heights mapped (:meth:`Model.map_heights`, equal within the larger
    :meth:`PointPairs.height_tolerance` of the two), and a calibrated area that covers at least
    :data:`MIN_COVER` of the area of ``in_use``.

    Returns ``{units: {in_use, other}, heights: {in_use: {multi_height, z: [lo, hi]}, other: ...,
    tolerance}, area: {in_use_px2, other_px2, common_px2, covered}, differs: [sentence, ...]}``
    (``covered``: common / in-use area; ``differs`` empty when the geometry is the same).
    """
    differs = []
    if in_use.units != other.units:
        differs.append(f"the units differ: {in_use.units} in use, {other.units} in this version (every coordinate the "
                       f"robot receives would be in {other.units})")
    tol = max(in_use.fitted_pairs().height_tolerance(), other.fitted_pairs().height_tolerance())
    ha, hb = in_use.model.map_heights(), other.model.map_heights()
    same_heights = (in_use.model.multi_height == other.model.multi_height
                    and abs(ha[0] - hb[0]) <= tol and abs(ha[1] - hb[1]) <= tol)
    if in_use.units == other.units and not same_heights:
        differs.append(f"the heights differ: the version in use maps at {heights_text(in_use)}, this version at "
                       f"{heights_text(other)}")
    a_in, a_other = hull_area(in_use), hull_area(other)
    common, _ = common_area(in_use, other)
    covered = min(common / a_in, 1.0) if a_in > 0 else None
    if common <= 0:
        differs.append("the calibrated areas do not overlap: this version was calibrated on another part of the image")
    elif covered is not None and covered < MIN_COVER:
        differs.append(f"this version's calibrated area covers {covered:.0%} of the area the version in use was "
                       "calibrated on: the robot's points in the rest of it would be extrapolated")
    return {"units": {"in_use": in_use.units, "other": other.units},
            "heights": {"in_use": {"multi_height": bool(in_use.model.multi_height), "z": list(ha)},
                        "other": {"multi_height": bool(other.model.multi_height), "z": list(hb)},
                        "tolerance": float(tol)},
            "area": {"in_use_px2": a_in, "other_px2": a_other, "common_px2": common, "covered": covered},
            "differs": differs}


__all__ = ["MIN_COVER", "compare_geometry"]
