"""Point pairs as the commands take them: a pair file, or images / detections with a robot log."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from ..core.errors import InputError
from ..data.pairs import PointPairs, csv_stated_units


def image_pairs(pairs: str | None, detections: str | None, images: str | None, robot: str | None,
                units: str, polarity: str = "dark", progress: bool = False) -> PointPairs:
    """``--detections D.csv --robot R.csv`` or ``--images DIR --robot R.csv`` (of ``calibrate`` and
    ``verify``): the target detected in the images (or read from the detections), paired with the
    robot log by image name (:mod:`eyetohand.imaging.pairing`).  Prints to stderr which images
    were left out and why.  ``pairs`` is the pair file given too, if any (refused)."""
    from ..imaging.pairing import pairs_from_detections, pairs_from_images   # OpenCV: only when asked for
    if pairs:
        raise InputError("give a point-pair file or --detections/--images, not both")
    if detections and images:
        raise InputError("give --detections or --images, not both")
    if not robot:
        raise InputError(f"--{'images' if images else 'detections'} needs --robot ROBOT.csv "
                         "(the robot log, columns image,x,y,z)")
    if images:
        out, report, _ = pairs_from_images([images], robot, units=units, progress=progress, polarity=polarity)
    else:
        out, report = pairs_from_detections(detections, robot, units=units)
    for line in report.lines():
        print(line, file=sys.stderr)
    return out


def in_units(pairs: PointPairs, path: str | None, given: str | None, cal_units: str) -> PointPairs:
    """``pairs`` in the calibration's unit when no unit was stated: a CSV without a ``# units:``
    line and no --units takes the calibration's; a JSON file's own ``units`` or --units stand (and a
    mismatch is then refused by the library)."""
    if (given is None and pairs.units != cal_units and not (path and Path(path).suffix.lower() == ".json")
            and not (path and csv_stated_units(path))):
        return dataclasses.replace(pairs, units=cal_units)      # keeps the file lines for messages
    return pairs


__all__ = ["image_pairs", "in_units"]
