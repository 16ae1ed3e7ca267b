"""Export a calibration for other programs: OpenCV FileStorage YAML, flat JSON, a lookup table.

:func:`export` writes one of the :data:`FORMATS`:

``opencv``
    An OpenCV FileStorage YAML (written and read by ``cv2.FileStorage``) holding
    the map in OpenCV's own terms, where the model is exactly one of them:

    * ``homography``: ``pixel_to_robot`` (3x3), ``cv2.perspectiveTransform`` maps pixels to x, y;
    * ``affine``, ``similarity``: ``pixel_to_robot`` (2x3), ``cv2.transform``;
    * ``lens``, ``lens-k1``, ``lens-free``: ``camera_matrix`` (3x3), ``distortion_coefficients``
      (1x4: k1, k2, p1, p2; 1x5 with k3 for ``lens-free``, whose fitted centre is the matrix's)
      and ``plane_homography`` (3x3): ``cv2.undistortPoints``
      then ``cv2.perspectiveTransform``.  The camera matrix is the model's pixel
      normalisation (distortion centre and scale), not the physical camera's:
      the map is exact, the focal length is not a calibrated one;
    * ``multiheight`` models at one height ``z`` (option ``z``): the same, with the
      homography of the plane robot-z = z;
    * ``pinhole``, ``pinhole-aspect``, ``pinhole-k1`` and their ``multiheight-`` kinds (at one height ``z``, the working
      height by default for the single-height ones): a calibrated camera, ``camera_matrix``,
      ``distortion_coefficients`` (1x5: k1, k2, p1, p2, k3), ``rvec``, ``tvec`` (the robot frame in
      the camera frame, as ``cv2.projectPoints`` takes them) and ``plane_homography`` of the plane
      robot-z = z: ``cv2.undistortPoints`` then ``cv2.perspectiveTransform``;
    * ``paper``: its 3x4 matrix ``B`` (eq. 9) with a note on eq. (10)-(13).

    Every other model (the polynomials) is refused with the reason.  Nodes
    ``model``, ``units``, ``z`` and ``note`` say what the matrices mean.

``json``
    A flat JSON object for robot programs: model kind, units, working height,
    the matrix or the named parameters, the normalisations of the model state,
    the calibrated area, and ``formula``: how to apply it, step by step.

``lut``
    A CSV grid of pixel -> robot x, y, z every ``step`` px over the calibrated
    area (the bounding box of the calibration pixels' convex hull) or over the
    whole image (option ``size``), for any model.  Header lines starting with
    ``#`` hold ``key = value`` pairs, among them the table's own error: bilinear
    interpolation of the written nodes against the model at every cell centre
    and cell-edge midpoint (where the error of bilinear interpolation of a
    smooth map is largest; for a locally quadratic map its maximum over a cell
    is at one of them).  :func:`read_lut` reads it back.

Files are written atomically; nothing is written when the export is refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import InputError, MappingError
from .io import read_input_text
from .version import __version__

PIXEL_CONVENTION = ("pixel (u, v): (0, 0) is the centre of the top-left pixel, u to the right (columns), "
                    "v down (rows)")
#: OpenCV's undistortPoints must iterate to convergence to reproduce the lens map (its default is 5 steps)
UNDISTORT_CRITERIA = "cv2.TermCriteria(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)"
#: most nodes of a lookup table
MAX_LUT_NODES = 4_000_000


@dataclass
class ExportResult:
    """What :func:`export` wrote.

    Attributes
    ----------
    format : str
    path : str
    lines : list of str
        A summary for people (the CLI prints it).
    details : dict
        Format-specific numbers (the lookup table's size and interpolation error).
    """

    format: str
    path: str
    lines: list[str]
    details: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- the maps in closed form

def _check_names(model: Any, expected: list[str]) -> None:
    if list(model.names) != list(expected):
        raise InputError(f"model {model.kind!r} has parameters {', '.join(model.names)}, which this export does "
                         "not know how to write; use format 'lut'")


def _z0(model: Any) -> float:
    return float(model.state.get("z0", 0.0))


def _denorm(ns: list[float]) -> np.ndarray:
    s, cx, cy = (float(v) for v in ns)
    return np.array([[1.0 / s, 0.0, cx], [0.0, 1.0 / s, cy], [0.0, 0.0, 1.0]])


def _norm(ns: list[float]) -> np.ndarray:
    s, cx, cy = (float(v) for v in ns)
    return np.array([[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]])


def _lens_parts(model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(camera matrix K, distortion (k1, k2, p1, p2[, k3]), plane homography) of a lens model.

    ``lens-free`` distorts about its fitted centre ``c + f (du, dv)``: that centre is K's, and its
    homography acts on the undistorted point shifted back by ``(du, dv)``."""
    f, cu, cv = (float(v) for v in model.state["distortion_norm"])
    Hn = np.append(model.params[:8], 1.0).reshape(3, 3)
    if model.kind == "lens-free":
        k1, k2, p1, p2, k3, du, dv = (float(v) for v in model.params[8:])
        K = np.array([[f, 0.0, cu + f * du], [0.0, f, cv + f * dv], [0.0, 0.0, 1.0]])
        shift = np.array([[1.0, 0.0, du], [0.0, 1.0, dv], [0.0, 0.0, 1.0]])
        return K, np.array([k1, k2, p1, p2, k3]), _denorm(model.state["xy_norm"]) @ Hn @ shift
    K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
    dist = np.zeros(4)
    nd = len(model.params) - 8
    dist[:nd] = model.params[8:]
    return K, dist, _denorm(model.state["xy_norm"]) @ Hn


def _multiheight_parts(model: Any, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, distortion, homography of the plane robot-z = z from undistorted normalised pixels)."""
    f, cu, cv = (float(v) for v in model.state["distortion_norm"])
    s3, cx, cy, cz = (float(v) for v in model.state["xyz_norm"])
    K = np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])
    dist = np.zeros(4)
    dist[:len(model.params) - 11] = model.params[11:]
    P = np.append(model.params[:11], 1.0).reshape(3, 4)
    zn = s3 * (z - cz)
    G = np.column_stack([P[:, 0], P[:, 1], P[:, 2] * zn + P[:, 3]])     # pn ~ G [xn, yn, 1]
    D = np.array([[1.0 / s3, 0.0, cx], [0.0, 1.0 / s3, cy], [0.0, 0.0, 1.0]])
    return K, dist, D @ np.linalg.inv(G)


def _expected(model: Any) -> list[str]:
    from .models.homography import NAMES as H_NAMES
    from .models.lens import DIST_NAMES
    from .models.multiheight import P_NAMES
    if model.kind == "lens-free":
        return H_NAMES + ["k1", "k2", "p1", "p2", "k3", "du", "dv"]
    n = {"lens": 4, "lens-k1": 1, "multiheight": 0, "multiheight-k1": 1, "multiheight-lens": 4}[model.kind]
    return (P_NAMES if model.kind.startswith("multiheight") else H_NAMES) + DIST_NAMES[:n]


# ---- OpenCV nodes: name -> value (str, float or ndarray), per model kind

def _cv_planar(model: Any, z: float | None) -> dict[str, Any]:
    M = model.matrix()
    if model.kind == "homography":
        return {"pixel_to_robot": M,
                "note": "homography: [x, y] = cv2.perspectiveTransform([[u, v]], pixel_to_robot); z is the node z"}
    return {"pixel_to_robot": M[:2].copy(),
            "note": f"{model.kind} (2x3): [x, y] = cv2.transform([[u, v]], pixel_to_robot); z is the node z"}


def _cv_lens(model: Any, z: float | None) -> dict[str, Any]:
    _check_names(model, _expected(model))
    K, dist, H = _lens_parts(model)
    return {"camera_matrix": K, "distortion_coefficients": dist[None, :], "plane_homography": H,
            "note": ("p = cv2.undistortPoints([[u, v]], camera_matrix, distortion_coefficients, criteria="
                     f"{UNDISTORT_CRITERIA}) (undistorted normalised point; the default 5 iterations are not "
                     "converged), then [x, y] = cv2.perspectiveTransform(p, plane_homography); z is the node z. "
                     "camera_matrix is the pixel normalisation of the model (distortion centre, scale), not a "
                     "calibrated focal length")}


def _cv_multiheight(model: Any, z: float | None) -> dict[str, Any]:
    _check_names(model, _expected(model))
    lo, hi = model.state.get("z_range", (float("nan"), float("nan")))
    if z is None:
        raise InputError(f"model {model.kind!r} maps at any height in [{lo:g}, {hi:g}]; an OpenCV homography holds "
                         "at one: give the height z")
    K, dist, H = _multiheight_parts(model, z)
    if model.n_dist == 0:
        return {"pixel_to_robot": H @ _norm([1.0 / K[0, 0], K[0, 2], K[1, 2]]),
                "note": f"homography of the plane z = {z:g}: [x, y] = cv2.perspectiveTransform([[u, v]], "
                        "pixel_to_robot)"}
    return {"camera_matrix": K, "distortion_coefficients": dist[None, :], "plane_homography": H,
            "note": (f"at the plane z = {z:g} only: p = cv2.undistortPoints([[u, v]], camera_matrix, "
                     f"distortion_coefficients, criteria={UNDISTORT_CRITERIA}), then [x, y] = "
                     "cv2.perspectiveTransform(p, plane_homography). camera_matrix is the pixel normalisation "
                     "of the model, not a calibrated focal length")}


def _pinhole_parts(model: Any, z: float, cam: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """A pinhole model's camera in OpenCV's terms (``cam``: its :meth:`camera`, when already made),
    and the homography of the plane robot-z = ``z`` from undistorted normalised image points to robot x, y."""
    cam = model.camera() if cam is None else cam
    R = cam["R"]
    # an undistorted normalised point p of a robot point X = (x, y, z): p ~ R X + t = G [x, y, 1]
    G = np.column_stack([R[:, 0], R[:, 1], R[:, 2] * z + cam["tvec"]])
    return {"camera_matrix": cam["K"], "distortion_coefficients": cam["dist"][None, :],
            "rvec": np.asarray(cam["rvec"], float).reshape(3, 1), "tvec": np.asarray(cam["tvec"], float).reshape(3, 1),
            "plane_homography": np.linalg.inv(G)}


def _cv_pinhole(model: Any, z: float | None) -> dict[str, Any]:
    if z is None:
        lo, hi = model.state.get("z_range", (float("nan"), float("nan")))
        raise InputError(f"model {model.kind!r} maps at any height in [{lo:g}, {hi:g}]; an OpenCV homography holds "
                         "at one: give the height z")
    nodes: dict[str, Any] = dict(_pinhole_parts(model, z))
    nodes["note"] = (f"a calibrated camera: camera_matrix, distortion_coefficients (k1, k2, p1, p2, k3) and the "
                     f"robot frame's pose in the camera frame (rvec, tvec; cv2.projectPoints maps robot points to "
                     f"pixels). A pixel maps to the plane z = {z:g}: p = cv2.undistortPoints([[u, v]], camera_matrix, "
                     f"distortion_coefficients, criteria={UNDISTORT_CRITERIA}), then [x, y] = "
                     "cv2.perspectiveTransform(p, plane_homography)")
    return nodes


def _cv_paper(model: Any, z: float | None) -> dict[str, Any]:
    return {"B": model.B.copy(),
            "note": ("the matrix B of the paper (Huang & Liu, eq. 9): [u, v, 1] = B [x, y, z, 1] at the working "
                     "height; "
                     "a pixel maps by eq. (10)-(13): [x, y, z] = inv(B[:, 0:3]) ([u, v, 1] - B[:, 3]). "
                     "B is not an OpenCV camera matrix")}


#: model kind -> the OpenCV nodes of its exact form (kinds not listed are refused)
OPENCV_FORMS: dict[str, Callable[[Any, float | None], dict[str, Any]]] = {
    "homography": _cv_planar,
    "affine": _cv_planar,
    "similarity": _cv_planar,
    "lens": _cv_lens,
    "lens-k1": _cv_lens,
    "lens-free": _cv_lens,
    "multiheight": _cv_multiheight,
    "multiheight-k1": _cv_multiheight,
    "multiheight-lens": _cv_multiheight,
    "pinhole": _cv_pinhole,
    "pinhole-aspect": _cv_pinhole,
    "pinhole-k1": _cv_pinhole,
    "multiheight-pinhole": _cv_pinhole,
    "multiheight-pinhole-k1": _cv_pinhole,
    "paper": _cv_paper,
}

OPENCV_REFUSALS: dict[str, str] = {
    "poly2": "a polynomial map is not a camera matrix with distortion and a homography",
    "poly3": "a polynomial map is not a camera matrix with distortion and a homography",
}


# ---- flat JSON forms, per model kind

def _rows(a: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.atleast_2d(a)]


def _json_planar(model: Any) -> dict[str, Any]:
    M = model.matrix()
    out: dict[str, Any] = {}
    if model.kind == "homography":
        out["matrix"] = _rows(M)
        out["formula"] = ("w = M31*u + M32*v + M33; x = (M11*u + M12*v + M13) / w; y = (M21*u + M22*v + M23) / w; "
                          "z = z0; where Mij = matrix[i-1][j-1]")
    else:
        out["matrix"] = _rows(M[:2])
        out["formula"] = "x = M11*u + M12*v + M13; y = M21*u + M22*v + M23; z = z0; where Mij = matrix[i-1][j-1]"
    out["params"] = dict(zip(model.names, (float(v) for v in model.params)))
    out["uv_norm"] = [float(v) for v in model.state["uv_norm"]]
    out["xy_norm"] = [float(v) for v in model.state["xy_norm"]]
    out["params_note"] = ("params: the model's own parameters, of the map between normalised pixels "
                          "un = uv_norm[0]*(u - uv_norm[1]), vn = uv_norm[0]*(v - uv_norm[2]) and normalised robot "
                          "points xn = xy_norm[0]*(x - xy_norm[1]), yn = xy_norm[0]*(y - xy_norm[2]); "
                          "matrix has the normalisations folded in")
    if model.kind == "similarity":
        out["reflect"] = bool(model.state.get("reflect", False))
    return out


def _json_poly(model: Any) -> dict[str, Any]:
    return {"params": dict(zip(model.names, (float(v) for v in model.params))),
            "uv_norm": [float(v) for v in model.state["uv_norm"]],
            "xy_norm": [float(v) for v in model.state["xy_norm"]],
            "formula": ("un = uv_norm[0]*(u - uv_norm[1]); vn = uv_norm[0]*(v - uv_norm[2]); "
                        "x = xy_norm[1] + (sum over the parameters x_T of x_T * T) / xy_norm[0]; "
                        "y = xy_norm[2] + (sum over the parameters y_T of y_T * T) / xy_norm[0]; z = z0; "
                        "where the term T of a parameter name is the product of its letters after the '_' "
                        "(u = un, v = vn; '1' = 1: x_uv = coefficient of un*vn)")}


_UNDISTORT = ("find (xp, yp) with xd = xp*(1 + k1*r2 + k2*r2^2) + 2*p1*xp*yp + p2*(r2 + 2*xp^2) and "
              "yd = yp*(1 + k1*r2 + k2*r2^2) + p1*(r2 + 2*yp^2) + 2*p2*xp*yp, r2 = xp^2 + yp^2 "
              "(Brown-Conrady as in OpenCV; Newton's method from (xd, yd), or cv2.undistortPoints with "
              "camera_matrix and distortion_coefficients iterated to convergence)")
#: the same with OpenCV's third radial term
_UNDISTORT5 = _UNDISTORT.replace("k2*r2^2)", "k2*r2^2 + k3*r2^3)")


_LENS_FREE_FORMULA = (
    "f, cu, cv = distortion_norm; xd = (u - cu)/f - du; yd = (v - cv)/f - dv; "
    + _UNDISTORT5 + "; xp = xp + du; yp = yp + dv; "
    "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
    "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently: cv2.undistortPoints with camera_matrix and "
    "distortion_coefficients, then plane_homography)")


def _json_lens(model: Any) -> dict[str, Any]:
    _check_names(model, _expected(model))
    K, dist, H = _lens_parts(model)
    params = dict(zip(model.names, (float(v) for v in model.params)))
    for name in ("k1", "k2", "p1", "p2"):
        params.setdefault(name, 0.0)
    return {"params": params,
            "distortion_norm": [float(v) for v in model.state["distortion_norm"]],
            "xy_norm": [float(v) for v in model.state["xy_norm"]],
            "camera_matrix": _rows(K), "distortion_coefficients": [float(v) for v in dist],
            "plane_homography": _rows(H),
            "formula": _LENS_FREE_FORMULA if model.kind == "lens-free" else
            ("f, cu, cv = distortion_norm; xd = (u - cu)/f; yd = (v - cv)/f; " + _UNDISTORT + "; "
             "s, cx, cy = xy_norm; w = s*(h31*xp + h32*yp + 1); x = (h11*xp + h12*yp + h13)/w + cx; "
             "y = (h21*xp + h22*yp + h23)/w + cy; z = z0 (equivalently [x, y] = plane_homography "
             "applied to (xp, yp))")}


def _json_multiheight(model: Any) -> dict[str, Any]:
    _check_names(model, _expected(model))
    params = dict(zip(model.names, (float(v) for v in model.params)))
    params["p34"] = 1.0
    for name in ("k1", "k2", "p1", "p2"):
        params.setdefault(name, 0.0)
    return {"params": params,
            "distortion_norm": [float(v) for v in model.state["distortion_norm"]],
            "xyz_norm": [float(v) for v in model.state["xyz_norm"]],
            "formula": ("f, cu, cv = distortion_norm; xd = (u - cu)/f; yd = (v - cv)/f; " + _UNDISTORT + " "
                        "(xp, yp = xd, yd when k1 = k2 = p1 = p2 = 0); s, cx, cy, cz = xyz_norm; "
                        "zn = s*(z - cz) for the height z of the point; solve for xn, yn: "
                        "(p11 - xp*p31)*xn + (p12 - xp*p32)*yn = (xp*p33 - p13)*zn + xp*p34 - p14 and "
                        "(p21 - yp*p31)*xn + (p22 - yp*p32)*yn = (yp*p33 - p23)*zn + yp*p34 - p24; "
                        "x = xn/s + cx; y = yn/s + cy; z as given (inside z_range)")}


def _json_pinhole(model: Any) -> dict[str, Any]:
    cam = model.camera()
    out: dict[str, Any] = {"camera_matrix": _rows(cam["K"]),
                           "distortion_coefficients": [float(v) for v in cam["dist"]],
                           "rvec": [float(v) for v in cam["rvec"]], "tvec": [float(v) for v in cam["tvec"]]}
    out["formula"] = ("a calibrated camera (OpenCV's pinhole model with k1, k2, p1, p2, k3; rvec, tvec: the robot "
                      "frame in the camera frame). xd = (u - K[0][2])/K[0][0]; yd = (v - K[1][2])/K[1][1]; "
                      + _UNDISTORT5
                      + "; R = Rodrigues(rvec); the ray d = R^T (xp, yp, 1), from C = -R^T tvec; "
                      "X = C + d (z - C_z) / d_z at the height z" + (" (z0)" if not model.multi_height else ""))
    if not model.multi_height:
        out["plane_homography"] = _rows(_pinhole_parts(model, _z0(model), cam)["plane_homography"])
    return out


def _json_paper(model: Any) -> dict[str, Any]:
    return {"B": _rows(model.B),
            "formula": ("Huang & Liu eq. (10)-(13): M = B[:, 0:3]; [x, y, z] = inv(M) ([u, v, 1] - B[:, 3]) "
                        "(B[i][j] row-major)")}


#: model kind -> the flat JSON fields of its map (kinds not listed are refused)
JSON_FORMS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "homography": _json_planar,
    "affine": _json_planar,
    "similarity": _json_planar,
    "poly2": _json_poly,
    "poly3": _json_poly,
    "lens": _json_lens,
    "lens-k1": _json_lens,
    "lens-free": _json_lens,
    "multiheight": _json_multiheight,
    "multiheight-k1": _json_multiheight,
    "multiheight-lens": _json_multiheight,
    "pinhole": _json_pinhole,
    "pinhole-aspect": _json_pinhole,
    "pinhole-k1": _json_pinhole,
    "multiheight-pinhole": _json_pinhole,
    "multiheight-pinhole-k1": _json_pinhole,
    "paper": _json_paper,
}


# --------------------------------------------------------------------------- the formats

def _height(cal: Any, z: Any) -> float | None:
    """The height to export at: validated ``z`` (a MappingError outside the calibration's), or
    the working height of a single-height model, or None for a multi-height one without ``z``."""
    if z is None:
        return None if cal.model.multi_height else _z0(cal.model)
    try:
        z = float(z)
    except (TypeError, ValueError):
        raise InputError(f"`z` must be a number; got {z!r}") from None
    return float(cal.model.heights_for(z, 1)[0])


def _header(cal: Any) -> dict[str, Any]:
    m = cal.model
    out: dict[str, Any] = {"format": "eyetohand-map", "format_version": 1, "eyetohand_version": __version__,
                           "model": m.kind, "units": cal.units, "pixel_convention": PIXEL_CONVENTION}
    if m.multi_height:
        out["z_range"] = [float(v) for v in m.state["z_range"]]
    else:
        out["z0"] = _z0(m)
    return out


def _opencv(cal: Any, z: Any = None) -> tuple[str, list[str], dict[str, Any]]:
    import cv2
    kind = cal.model.kind
    form = OPENCV_FORMS.get(kind)
    if form is None:
        why = OPENCV_REFUSALS.get(kind, "no exact OpenCV form is known for it")
        alt = ("format 'json' (its parameters and formula) or 'lut' (a lookup table)" if kind in JSON_FORMS
               else "format 'lut' (a lookup table)")
        raise InputError(f"format 'opencv' cannot express model {kind!r} exactly: {why}; use {alt}")
    zz = _height(cal, z)
    nodes = form(cal.model, zz)
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.writeComment(f"eyetohand {__version__}: calibration exported for OpenCV; {PIXEL_CONVENTION}")
    fs.write("model", kind)
    fs.write("units", cal.units)
    if zz is not None:
        fs.write("z", float(zz))
    for name, value in nodes.items():
        if name != "note":
            fs.write(name, np.asarray(value, dtype=np.float64))
    fs.write("note", nodes["note"])
    text = fs.releaseAndGetString()
    names = [n for n in nodes if n != "note"]
    return text, [f"OpenCV FileStorage YAML of model {kind}: {', '.join(names)}"], {"nodes": names}


def _json(cal: Any) -> tuple[str, list[str], dict[str, Any]]:
    kind = cal.model.kind
    form = JSON_FORMS.get(kind)
    if form is None:
        raise InputError(f"format 'json' has no flat form for model {kind!r}; use format 'lut'")
    out = _header(cal)
    out.update(form(cal.model))
    out["calibrated_area"] = [[float(a), float(b)] for a, b in _hull(cal)]
    out["fit_rms"] = float(cal.metrics["rms"])
    to = getattr(cal, "tool_offset", None)
    if to is not None:      # the map is to the target point: command = map(uv) - R(rz) offset
        out["tool_offset"] = {"offset": [float(v) for v in to.offset], "rz_ref_deg": float(to.rz_ref),
                              "command": "x_cmd = x - (cos(rz) ox - sin(rz) oy), y_cmd = y - (sin(rz) ox + "
                                         "cos(rz) oy); rz in degrees about +z (default rz_ref_deg)"}
    # one key a line, each value compact: flat for people and for programs
    text = "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in out.items()) + "\n}\n"
    return text, [f"flat JSON of model {kind}: {', '.join(k for k in out)}"], {}


def _hull(cal: Any) -> np.ndarray:
    from .robust import calibrated_hull
    hull = cal.diagnostics.get("hull")
    return np.asarray(hull, dtype=float).reshape(-1, 2) if hull else calibrated_hull(cal.fitted_pairs().uv)


def _lut(cal: Any, step: Any = 10.0, size: Any = None, z: Any = None) -> tuple[str, list[str], dict[str, Any]]:
    try:
        step = float(step)
    except (TypeError, ValueError):
        raise InputError(f"`step` must be a number of pixels; got {step!r}") from None
    if not (math.isfinite(step) and step > 0):
        raise InputError(f"`step` must be a positive number of pixels; got {step!r}")
    zz = _height(cal, z)
    if zz is None:
        lo, hi = cal.model.state["z_range"]
        raise InputError(f"model {cal.model.kind!r} maps at any height in [{lo:g}, {hi:g}]; a lookup table holds "
                         "at one: give the height z")
    if size is not None:
        try:
            w, h = (int(s) for s in size)
        except (TypeError, ValueError):
            raise InputError(f"`size` must be the image width and height in pixels; got {size!r}") from None
        if w < 2 or h < 2:
            raise InputError(f"`size` must be at least 2 x 2 px; got {w} x {h}")
        lo, hi = np.zeros(2), np.array([w - 1.0, h - 1.0])
        area = f"the image {w} x {h} px"
    else:
        hull = _hull(cal)
        lo, hi = hull.min(axis=0), hull.max(axis=0)
        area = "the calibrated area (bounding box of the calibration pixels' convex hull)"
    extent = float(max(hi - lo))
    if step > extent:             # --step 1e308: nodes at 1e308 px, the errors overflowed to nan and inf
        raise InputError(f"`step` {step:g} px is larger than {area}, whose longer side is {extent:.4g} px")
    u0, v0 = (math.floor(lo[k] / step) * step for k in range(2))
    nu = int(math.ceil((hi[0] - u0) / step - 1e-9)) + 1
    nv = int(math.ceil((hi[1] - v0) / step - 1e-9)) + 1
    nu, nv = max(nu, 2), max(nv, 2)
    if nu * nv > MAX_LUT_NODES:
        raise InputError(f"a table of {nu} x {nv} nodes at step {step:g} px is more than {MAX_LUT_NODES} nodes; "
                         "use a larger step")
    us = u0 + step * np.arange(nu)
    vs = v0 + step * np.arange(nv)
    U, V = np.meshgrid(us, vs)                                   # (nv, nu): rows by v, then u
    uv = np.column_stack([U.ravel(), V.ravel()])
    xyz = cal.map(uv, np.full(len(uv), zz) if cal.model.multi_height else None)
    if not np.isfinite(xyz).all():
        raise MappingError(f"the model does not map every node of the table over {area} (the map is undefined "
                           "beyond the calibrated area there); use the calibrated area or a smaller image")
    inside = cal.inside(uv)
    # shortest round-trip decimals: the table read back holds exactly the values its error is measured on
    rows = "".join([f"{a!r},{b!r},{x!r},{y!r},{z!r},{i:d}\n" for a, b, x, y, z, i in
                    zip(uv[:, 0].tolist(), uv[:, 1].tolist(), xyz[:, 0].tolist(), xyz[:, 1].tolist(),
                        xyz[:, 2].tolist(), inside.astype(int).tolist())])
    table = LookupTable(u0, v0, step, xyz[:, 0].reshape(nv, nu).copy(), xyz[:, 1].reshape(nv, nu).copy(), zz,
                        cal.units, cal.model.kind)
    probes, cell_inside = _probes(us, vs, step, cal)
    ref = cal.map(probes, np.full(len(probes), zz) if cal.model.multi_height else None)[:, :2]
    err = np.linalg.norm(table.map(probes)[:, :2] - ref, axis=1)
    e_max, e_rms = float(err.max()), float(np.sqrt(np.mean(err ** 2)))
    # None when no cell has its four nodes inside the calibrated area (was nan, written as such)
    e_in = float(err[cell_inside].max()) if cell_inside.any() else None
    none_inside = "none (no cell has its four nodes inside the calibrated area)"
    u = cal.units
    head = [
        "# eyetohand lookup table: pixel (u, v) -> robot (x, y, z); interpolate bilinearly between the four "
        "nodes around a pixel",
        f"# {PIXEL_CONVENTION}",
        f"# model = {cal.model.kind}",
        f"# units = {u}",
        f"# z = {zz!r}",
        f"# u0 = {u0!r}",
        f"# v0 = {v0!r}",
        f"# step = {step!r}",
        f"# nu = {nu}",
        f"# nv = {nv}",
        "# order = rows by v, then u: data row k (from 0) is the node u = u0 + (k mod nu)*step, "
        "v = v0 + (k div nu)*step",
        f"# area = {area}",
        f"# interpolation_error_max = {e_max:.3e}",
        f"# interpolation_error_rms = {e_rms:.3e}",
        f"# interpolation_error_max_inside = {none_inside if e_in is None else format(e_in, '.3e')}",
        "# interpolation_error = 2-norm of (x, y) of the table interpolated bilinearly against the model, at "
        "every cell centre and cell-edge midpoint (the _inside value over the cells whose four nodes are "
        "inside the calibrated area), in units",
        "# inside = 1: the node is inside the calibrated area (convex hull of the calibration pixels); "
        "0: the model extrapolates there",
        "u,v,x,y,z,inside",
    ]
    text = "\n".join(head) + "\n" + rows
    lines = [f"lookup table of model {cal.model.kind}: {nu} x {nv} nodes every {step:g} px over {area}, "
             f"z = {zz:g} {u}",
             f"bilinear interpolation error (at cell centres and edge midpoints): max {e_max:.3g} {u}, "
             f"rms {e_rms:.3g} {u}; "
             + ("no cell has its four nodes inside the calibrated area" if e_in is None
                else f"inside the calibrated area max {e_in:.3g} {u}")]
    details = {"nu": nu, "nv": nv, "step": step, "u0": u0, "v0": v0, "interpolation_error_max": e_max,
               "interpolation_error_rms": e_rms, "interpolation_error_max_inside": e_in}
    return text, lines, details


def _probes(us: np.ndarray, vs: np.ndarray, step: float, cal: Any) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres and cell-edge midpoints (K, 2) of the node grid, and for each whether the
    cells it belongs to have all their nodes inside the calibrated area."""
    h = 0.5 * step
    U, V = np.meshgrid(us, vs)
    inside = cal.inside(np.column_stack([U.ravel(), V.ravel()])).reshape(U.shape)
    cell_in = inside[:-1, :-1] & inside[1:, :-1] & inside[:-1, 1:] & inside[1:, 1:]
    parts, flags = [], []
    cu, cv = np.meshgrid(us[:-1] + h, vs[:-1] + h)                       # centres
    parts.append(np.column_stack([cu.ravel(), cv.ravel()]))
    flags.append(cell_in.ravel())
    hu, hv = np.meshgrid(us[:-1] + h, vs)                                # midpoints of the edges along u
    parts.append(np.column_stack([hu.ravel(), hv.ravel()]))
    flags.append((inside[:, :-1] & inside[:, 1:]).ravel())
    wu, wv = np.meshgrid(us, vs[:-1] + h)                                # midpoints of the edges along v
    parts.append(np.column_stack([wu.ravel(), wv.ravel()]))
    flags.append((inside[:-1, :] & inside[1:, :]).ravel())
    return np.vstack(parts), np.concatenate(flags)


@dataclass
class LookupTable:
    """A lookup table read back (:func:`read_lut`): nodes every ``step`` px from ``(u0, v0)``.

    Attributes
    ----------
    u0, v0, step : float
    x, y : (nv, nu) ndarray
        Robot x, y at node ``[i, j]`` = pixel ``(u0 + j step, v0 + i step)``.
    z : float
    units, model : str
    header : dict of str
        Every ``key = value`` of the header lines.
    """

    u0: float
    v0: float
    step: float
    x: np.ndarray
    y: np.ndarray
    z: float
    units: str
    model: str
    header: dict[str, str] = field(default_factory=dict)

    def map(self, uv: Any) -> np.ndarray:
        """Robot points (N, 3) of pixels ``uv`` (N, 2) by bilinear interpolation (MappingError
        for a pixel outside the table)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        nv, nu = self.x.shape
        a = (uv[:, 0] - self.u0) / self.step
        b = (uv[:, 1] - self.v0) / self.step
        eps = 1e-9
        bad = ~((a >= -eps) & (a <= nu - 1 + eps) & (b >= -eps) & (b <= nv - 1 + eps))
        if bad.any():
            i = int(np.argmax(bad))
            raise MappingError(f"pixel {i} ({uv[i, 0]:g}, {uv[i, 1]:g}) is outside the lookup table "
                               f"(u {self.u0:g} .. {self.u0 + (nu - 1) * self.step:g}, "
                               f"v {self.v0:g} .. {self.v0 + (nv - 1) * self.step:g})")
        j = np.clip(np.floor(a).astype(int), 0, nu - 2)
        i = np.clip(np.floor(b).astype(int), 0, nv - 2)
        s, t = a - j, b - i
        out = np.empty((len(uv), 3))
        for k, T in enumerate((self.x, self.y)):
            out[:, k] = ((1 - s) * (1 - t) * T[i, j] + s * (1 - t) * T[i, j + 1]
                         + (1 - s) * t * T[i + 1, j] + s * t * T[i + 1, j + 1])
        out[:, 2] = self.z
        return out


def read_lut(path: str | Path) -> LookupTable:
    """Read a lookup table written by :func:`export` (format ``lut``), checking its grid."""
    path = Path(path)
    text = read_input_text(path, InputError, "lookup table")
    header: dict[str, str] = {}
    data = []
    lines = text.splitlines()
    for n, line in enumerate(lines, 1):
        if line.startswith("#"):
            if " = " in line:
                k, v = line[1:].split(" = ", 1)
                header[k.strip()] = v.strip()
            continue
        if not line.strip() or line.startswith("u,"):
            continue
        try:
            data.append([float(c) for c in line.split(",")[:5]])
        except ValueError:
            raise InputError(f"{path.name} line {n}: not a row of numbers u,v,x,y,z") from None
    try:
        u0, v0, step = (float(header[k]) for k in ("u0", "v0", "step"))
        nu, nv = int(header["nu"]), int(header["nv"])
        z = float(header["z"])
    except (KeyError, ValueError):
        raise InputError(f"{path.name}: not an eyetohand lookup table "
                         "(the header lacks u0, v0, step, nu, nv or z)") from None
    d = np.array(data)
    if d.shape != (nu * nv, 5):
        raise InputError(f"{path.name}: {len(d)} rows for a grid of {nu} x {nv} nodes")
    U, V = np.meshgrid(u0 + step * np.arange(nu), v0 + step * np.arange(nv))
    if np.max(np.abs(d[:, 0] - U.ravel())) > 1e-6 * step or np.max(np.abs(d[:, 1] - V.ravel())) > 1e-6 * step:
        raise InputError(f"{path.name}: the rows are not the grid the header describes")
    return LookupTable(u0, v0, step, d[:, 2].reshape(nv, nu), d[:, 3].reshape(nv, nu), z,
                       header.get("units", ""), header.get("model", ""), header)


#: format name -> (summary, function(cal, **options) -> (text, summary lines, details))
FORMATS: dict[str, tuple[str, Callable[..., tuple[str, list[str], dict[str, Any]]]]] = {
    "opencv": ("OpenCV FileStorage YAML: homography, affine matrix, or camera matrix + distortion + plane "
               "homography (refused for models OpenCV cannot express exactly)", _opencv),
    "json": ("flat JSON for robot programs: matrix or named parameters, normalisations, formula", _json),
    "lut": ("CSV lookup table pixel -> robot every STEP px, with its interpolation error", _lut),
}
#: options each format takes
OPTIONS: dict[str, tuple[str, ...]] = {"opencv": ("z",), "json": (), "lut": ("step", "size", "z")}


def export(cal: Any, fmt: str, path: str | Path, **options: Any) -> ExportResult:
    """Write calibration ``cal`` in format ``fmt`` to ``path`` (atomically).

    Parameters
    ----------
    cal : Calibration or path
        A calibration, or a calibration file to load.
    fmt : str
        A key of :data:`FORMATS`: ``opencv``, ``json`` or ``lut``.
    path : str or Path
    **options
        ``z``: the height for a multi-height model (``opencv``, ``lut``); ``step``: node
        spacing of the lookup table, px (default 10); ``size``: ``(width, height)`` of the image
        to cover with the lookup table (default: the calibrated area).

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        An unknown format or option, or a model the format cannot express exactly (the message says why).
    """
    from .calibration import Calibration
    if not isinstance(cal, Calibration):
        if isinstance(cal, (str, Path)):
            cal = Calibration.load(cal)
        else:
            raise InputError("`cal` must be a Calibration or the path of a calibration file")
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    unknown = [k for k in options if k not in OPTIONS[fmt]]
    if unknown:
        takes = ", ".join(OPTIONS[fmt]) or "none"
        raise InputError(f"format {fmt!r} takes no option {unknown[0]!r} (its options: {takes})")
    text, lines, details = FORMATS[fmt][1](cal, **options)
    from .io import atomic_write_text
    atomic_write_text(path, text)
    return ExportResult(fmt, str(path), lines, details)
