"""What a model tells the exporter (:mod:`eyetohand.exchange.export`) about writing its map for other programs.

Every model class declares the export formats that carry its map exactly
(:attr:`Model.export_formats`, a subset of :data:`EXPORT_FORMATS`) and, for OpenCV, why it cannot
when it cannot (:attr:`Model.opencv_refusal`); a fitted model gives the parts:

* :meth:`Model.opencv_form` (``opencv``): FileStorage nodes (named matrices) and a note that says
  which OpenCV functions apply them (:class:`OpenCVForm`);
* :meth:`Model.flat_form` (``json``): the fields of a flat JSON object, among them ``form`` (the
  name of the formula's family, for a robot program to check that it knows it) and ``formula``
  (how to apply the fields, step by step, in words a few lines of code follow).

A lookup table (``lut``) holds any map; every model has it.  The exporter adds what is not the
model's (units, working height, tool offset, calibrated area) and refuses what a format cannot
hold, with the model's reason and the formats that can.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

OPENCV, JSON, LUT = "opencv", "json", "lut"
#: every export format, in the order the CLI and the page list them
EXPORT_FORMATS = (OPENCV, JSON, LUT)

#: OpenCV's undistortPoints must iterate to convergence to reproduce a lens map (its default is 5 steps)
UNDISTORT_CRITERIA = "cv2.TermCriteria(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)"

#: the undistortion of the lens formulas (OpenCV's Brown-Conrady k1, k2, p1, p2)
UNDISTORT = ("find (xp, yp) with xd = xp*(1 + k1*r2 + k2*r2^2) + 2*p1*xp*yp + p2*(r2 + 2*xp^2) and "
             "yd = yp*(1 + k1*r2 + k2*r2^2) + p1*(r2 + 2*yp^2) + 2*p2*xp*yp, r2 = xp^2 + yp^2 "
             "(Brown-Conrady as in OpenCV; Newton's method from (xd, yd), or cv2.undistortPoints with "
             "camera_matrix and distortion_coefficients iterated to convergence)")
#: the same with OpenCV's third radial term k3
UNDISTORT5 = UNDISTORT.replace("k2*r2^2)", "k2*r2^2 + k3*r2^3)")

#: how the lens and camera forms apply in OpenCV (the note's common part)
LENS_APPLY = ("p = cv2.undistortPoints([[u, v]], camera_matrix, distortion_coefficients, criteria="
              f"{UNDISTORT_CRITERIA}) (undistorted normalised point; the default 5 iterations are not "
              "converged), then [x, y] = cv2.perspectiveTransform(p, plane_homography)")


@dataclass
class OpenCVForm:
    """A map in OpenCV's terms: the matrices to write as FileStorage nodes, and how to apply them.

    Attributes
    ----------
    nodes : dict of str to ndarray
        Node name -> matrix (written as a FileStorage matrix, float64).
    note : str
        Which OpenCV functions map a pixel ``(u, v)`` to robot ``x, y`` (and ``z``) with them.
    """

    nodes: dict[str, np.ndarray]
    note: str


def rows(a: Any) -> list[list[float]]:
    """A matrix as nested lists of floats (JSON)."""
    return [[float(v) for v in row] for row in np.atleast_2d(np.asarray(a, dtype=float))]


def floats(a: Any) -> list[float]:
    """A vector as a list of floats (JSON)."""
    return [float(v) for v in np.ravel(np.asarray(a, dtype=float))]


def named(names: list[str], params: Any) -> dict[str, float]:
    """``{name: value}`` of a parameter vector (JSON)."""
    return dict(zip(names, floats(params)))


#: what each format is, for the refusals' "use ..." (in :data:`EXPORT_FORMATS` order)
FORMAT_WHAT = {OPENCV: "an OpenCV FileStorage YAML", JSON: "its parameters and formula", LUT: "a lookup table"}


def refusal(cls: Any, fmt: str) -> str | None:
    """Why format ``fmt`` cannot carry the map of model class ``cls`` exactly, naming the formats
    that can (None: it can).  The exporter raises it; the model choice restricted to a format
    (:func:`eyetohand.fitting.choice.choose_model`, ``exportable``) uses it for a model given by name."""
    if fmt in cls.export_formats:
        return None
    why = cls.opencv_refusal if fmt == OPENCV else "no flat formula is known for it"
    alt = " or ".join(f"'{f}' ({FORMAT_WHAT[f]})" for f in EXPORT_FORMATS if f in cls.export_formats)
    return f"format {fmt!r} cannot express model {cls.kind!r} exactly: {why}; use format {alt}"
