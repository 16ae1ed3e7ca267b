"""The eyetohand web service: a JSON API over the library and the operator's web page.

A thin shell: every request is parsed and validated here, handed to the
library (:func:`eyetohand.pairs_from_records`, :func:`eyetohand.calibrate`,
:meth:`Calibration.map`, ...), and its answer formatted.  No calibration
logic lives in this module.

Make the application with :func:`create_app`; ``eyetohand serve`` runs it on
uvicorn.  The API is described by its OpenAPI schema at ``/openapi.json``;
``docs/service.md`` is the guide.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import errno
import importlib
import inspect
import json
import math
import mimetypes
import os
import re
import tempfile
from collections import OrderedDict
from contextlib import asynccontextmanager
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from fastapi import FastAPI, File, Form, Path as PathParam, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.routing import Route
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy.exc import IntegrityError, OperationalError, SQLAlchemyError

from ..version import __version__
from ..calibration.record import MAX_PAIRS, Calibration, calibrate, check_target_on_axis
from ..core.errors import EyetohandError, InputError, MappingError
from ..exchange.export import FILE_TYPES, FORMATS, render
from ..core.io import jsonable
from ..models import CORRECTED_KINDS, MODELS, get_model
from ..optimize import OPTIMIZERS, check_settings
from ..fitting.outliers import OUTLIER_MODES
from ..fitting.choice import check_exportable, check_auto
from ..data.pairs import PointPairs, load_pairs, pairs_from_records
from ..registry import (
    Conflict,
    NeedsConfirmation,
    NoActiveCalibration,
    Registry,
    UnknownCalibration,
    UnknownCell,
    auto_import,
    check_cell_name,
    compare_maps,
    default_data_dir,
)
from .jobs import Job, JobManager, TooManyJobs
from .lengths import length_format
from .security import MIN_TOKEN, Guard
from ..data.datasets import paper
from ..analysis.verify import verify
from ..analysis import paper as repro

DEFAULT_MAX_BODY = 32 * 1024 * 1024
MAX_POINTS = 100_000
#: longest line of a pasted CSV (the csv module refuses fields over 131072 characters)
MAX_LINE = 100_000
#: /map bodies up to this size are answered on the event loop (a few hundred points, well under a
#: millisecond); larger ones, and a calibration's first load from disk, run in a worker thread
MAP_INLINE_BYTES = 16 * 1024
#: images in one POST /api/detect
MAX_IMAGES = 1000
#: paper comparisons remembered (each is a PSO run; the oldest is forgotten first)
COMPARE_CACHE = 16

# --------------------------------------------------------------------------- request / response models

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
CID = Annotated[str, PathParam(description="calibration id", max_length=64)]
CELL = Annotated[str, PathParam(description="cell name", max_length=64)]
#: the optional header naming who makes a change (the audit log's actor; else the client's address)
USER_HEADER = "x-eyetohand-user"


class PairIn(BaseModel):
    """One calibration pair: a pixel and the robot position seen there."""

    model_config = ConfigDict(extra="ignore")
    u: Finite = Field(description="pixel column (px), origin at the centre of the top-left pixel, u to the right")
    v: Finite = Field(description="pixel row (px), v downwards")
    x: Finite = Field(description="robot x in the robot base frame, in `units`")
    y: Finite = Field(description="robot y, in `units`")
    z: Finite = Field(description="robot z (the working height), in `units`")
    id: Optional[Union[str, int]] = Field(None, description="name of the pair (default: its index)")
    rz: Optional[Finite] = Field(None, description="tool angle of the robot at this pair, degrees about +z (give it "
                                 "for every pair or for none; poses at three or more angles estimate the target's "
                                 "offset from the robot's point)")


class CalibrationRequest(BaseModel):
    """Pairs to fit and how to fit them (the same choices as ``eyetohand calibrate``)."""

    model_config = ConfigDict(extra="forbid")
    pairs: list[PairIn] = Field(max_length=MAX_PAIRS, description=f"the calibration pairs, at least as many as "
                                f"the model needs and at most {MAX_PAIRS} (eyetohand.calibration.MAX_PAIRS)")
    units: Optional[str] = Field(None, description="robot length unit of x, y, z (default mm)")
    model: Optional[str] = Field(None, description="a model kind from GET /api/models, or 'auto' where offered "
                                                   "(omitted: eyetohand.calibrate's default)")
    optimizer: Optional[str] = Field(None, description="an optimizer from GET /api/optimizers "
                                                       "(omitted: eyetohand.calibrate's default)")
    seed: Optional[int] = Field(0, ge=0, lt=2 ** 64,
                                description="seed of every random choice (a non-negative integer); the same seed "
                                            "gives the same result (omitted: eyetohand.calibrate's default)")
    settings: Optional[dict[str, Any]] = Field(None, description="optimizer settings, e.g. {\"preset\": \"paper\"}")
    outliers: Optional[str] = Field(None, description="outlier rejection mode from GET /api/features; 'none' keeps "
                                                      "every pair (omitted: eyetohand.calibrate's default)")
    cell: Optional[str] = Field(None, max_length=64, description="store the result as a new version of this cell "
                                "(GET /api/cells); omitted: a calibration of no cell")
    activate: Optional[bool] = Field(None, description="with `cell`: make the result the cell's active "
                                     "calibration (default: only when the cell has none)")
    confirm: Optional[Literal["geometry"]] = Field(None, description="with `activate`: activate the result even when "
                                                   "its geometry (units, heights, calibrated area) differs from the "
                                                   "cell's active version's; without it such a result is stored as "
                                                   "the cell's next version, not activated, and the answer is 409")
    exportable: Optional[str] = Field(None, description="an export format from GET /api/features "
                                      "(`export_formats`) the result must be delivered in: the automatic choice "
                                      "considers only the models it can express exactly, and its reason says what "
                                      "that costs (eyetohand.calibrate's `exportable`)")
    target_on_axis: Optional[bool] = Field(None, description="the target sits on the tool's rotation axis (its "
                                           "offset from the robot's point is zero): recorded in the calibration, "
                                           "whose map then gives the same position at any rz (pairs with no rz or "
                                           "all at one angle; omitted: false, and a map with rz is refused unless "
                                           "the pairs' tool angles determine the offset)")


class PointIn(BaseModel):
    """A pixel to map."""

    model_config = ConfigDict(extra="ignore")
    u: Finite = Field(description="pixel column (px)")
    v: Finite = Field(description="pixel row (px)")
    z: Optional[Finite] = Field(None, description="robot height to map at (default: the calibration's working height)")
    rz: Optional[Finite] = Field(None, description="tool angle (degrees about robot +z) the robot will have there: "
                                 "the answer is the position to command at that angle (calibrations with a tool "
                                 "offset; default: the reference angle; with the target declared on the axis, "
                                 "the same position at any angle); a calibration that cannot command it (pairs "
                                 "with no rz, or all at another angle) refuses it (422)")
    angle: Optional[Finite] = Field(None, description="an image angle at the pixel (degrees from u toward v): the "
                                    "answer adds robot_angle, its direction in the robot frame")


class MapRequest(BaseModel):
    """Pixels to map with a stored calibration."""

    model_config = ConfigDict(extra="forbid")
    points: list[PointIn] = Field(min_length=1, max_length=MAX_POINTS,
                                  description=f"1 to {MAX_POINTS} pixels; give z for every point or for none")


class PointOut(BaseModel):
    x: float = Field(description="robot x, in the calibration's units")
    y: float = Field(description="robot y")
    z: float = Field(description="robot z")
    inside: Optional[bool] = Field(None, description="the pixel is inside the calibrated area (the convex hull of "
                                                     "the calibration pixels); false: the mapping extrapolates")
    robot_angle: Optional[float] = Field(None, description="direction of the point's image angle in the robot "
                                         "frame, degrees about +z (when the point has an angle)")


class MapResponse(BaseModel):
    points: list[PointOut] = Field(description="robot positions, in the order of the request")


class Residual(BaseModel):
    """A pair's residual of the kind ``residual_kind`` of the calibration says: training (the fit's
    own), or for a smoother leave-one-out (mapped by the fit to the other pairs)."""
    id: str = Field(description="pair id")
    u: float = Field(description="pixel column of the pair")
    v: float = Field(description="pixel row of the pair")
    dx: float = Field(description="mapped minus actual robot x")
    dy: float = Field(description="mapped minus actual robot y")
    dz: float = Field(description="mapped minus actual robot z")
    norm: float = Field(description="2-norm of (dx, dy, dz)")
    du: Optional[float] = Field(description="the residual as a pixel shift (for drawing), u component")
    dv: Optional[float] = Field(description="the residual as a pixel shift, v component")
    outlier: bool = Field(description="true when the pair was rejected as an outlier and not used in the fit")


class CalibrationResult(BaseModel):
    id: str = Field(description="id of the stored calibration")
    created: str
    units: str
    model: str = Field(description="model kind")
    n_params: int = Field(description="length of the parameter vector (a smoother's: its base's)")
    effective_params: float = Field(description="the model's size: its number of parameters, or a smoother's "
                                                "effective number (trace of its hat matrix)")
    size: str = Field(description="the size as the tools print it ('32.0 effective parameters: ...')")
    expected_error: dict[str, Any] = Field(description="the expected error on new points, the calibration's one "
                                                       "error figure: rms (null: no estimate), method, how, scheme, "
                                                       "se, max, training_rms, note")
    residual_kind: str = Field(description="what the residuals are: 'training' or 'leave-one-out' (a smoother)")
    optimizer: dict[str, Any] = Field(description="optimizer name, seed, settings, fitness before/after, nfev")
    metrics: dict[str, Any] = Field(description="rms, mean, max of the training residuals (robot units) on the "
                                                "pairs fitted, n")
    diagnostics: dict[str, Any] = Field(description="condition number, model selection, outliers, ... (as present)")
    tool_offset: Optional[dict[str, Any]] = Field(None, description="the target's offset from the robot's point "
                                                  "(tool frame), its covariance and the reference angle, when the "
                                                  "pairs had three or more tool angles")
    target_on_axis: bool = Field(False, description="the target was declared on the rotation axis: the map gives "
                                 "the same position at any rz")
    tool_angle: Optional[str] = Field(None, description="what the calibration knows of tool angles, as its summary "
                                      "says it (the tool offset, the declared on-axis target, or the pairs' one "
                                      "angle); null: its pairs have no rz, and a map with rz is refused")
    history: list[float] = Field(description="best fitness after each optimizer generation")
    residuals: list[Residual] = Field(description="one per pair, in input order")


class CalibrationSummary(BaseModel):
    id: str
    cell: Optional[str] = Field(None, description="the cell it is a version of (null: none)")
    version: Optional[int] = Field(None, description="its version number within the cell")
    created_by: Optional[str] = None
    created: Optional[str]
    model: Optional[str]
    optimizer: Optional[str]
    units: Optional[str]
    n: Optional[int]
    expected_rms: Optional[float] = Field(None, description="the expected error on new points (null: no estimate)")
    expected_how: Optional[str] = Field(None, description="how it was obtained ('leave-one-out', ...)")
    rms: Optional[float] = Field(description="training rms")
    max: Optional[float] = Field(description="training max")
    error: Optional[str] = None


class JobOut(BaseModel):
    id: str
    state: str = Field(description="queued, running, done, failed, cancelled, or interrupted (the service "
                                   "stopped while it was queued or running)")
    generation: int = Field(description="last generation reported by the optimizer")
    n_generations: int = Field(description="generations planned (0 until the first report)")
    best: Optional[float] = Field(description="best fitness so far")
    history_from: int = Field(description="index of the first entry of `history`")
    history: list[float] = Field(description="best fitness per generation, from `history_from` on")
    result: Optional[str] = Field(description="calibration id when done")
    error: Optional[str] = Field(description="why it failed")
    created: str
    model: Optional[str]
    optimizer: Optional[str]


class ParseRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: str = Field(description="contents of a pair file: CSV with header u,v,x,y,z (any order, optional id), or JSON")
    name: str = Field("pasted.csv", description="file name, for messages and to tell CSV from JSON (.json)")
    units: Optional[str] = Field(None, description="robot unit (default mm, or the JSON file's)")


class PairsOut(BaseModel):
    source: str
    units: str
    pairs: list[dict[str, Any]] = Field(description="records {id, u, v, x, y, z}, ready for POST /api/calibrations")


class DetectOut(PairsOut):
    report: Optional[dict[str, Any]] = Field(None, description="images used and left out, with the reason")
    detections: Optional[list[dict[str, Any]]] = Field(
        None, description="one per image: image, status ('ok' or why there is no target), u, v, radius, message")


class VerifyRequest(BaseModel):
    """Fresh pairs to check a stored calibration on (``eyetohand verify``); the calibration is not changed."""

    model_config = ConfigDict(extra="forbid")
    pairs: list[PairIn] = Field(min_length=1, max_length=MAX_POINTS,
                                description="fresh pairs, not used in the fit, at the calibration's working height "
                                            "(same records as POST /api/calibrations)")
    units: Optional[str] = Field(None, description="robot length unit of x, y, z (default: the calibration's)")
    tolerance: Optional[Finite] = Field(None, description="rms error allowed, robot units (default: 2 x the rms "
                                                          "error the calibration expects on these pairs)")


class VerifyPoint(BaseModel):
    id: str
    u: float
    v: float
    x: float = Field(description="actual robot x")
    y: float
    z: float
    dx: float = Field(description="mapped minus actual robot x")
    dy: float
    dz: float
    error: float = Field(description="2-norm of (dx, dy, dz)")
    du: Optional[float] = Field(description="the residual as a pixel shift (for drawing), u component")
    dv: Optional[float] = Field(description="v component")
    predicted: Optional[float] = Field(description="the calibration's predicted 1-sigma map error at the pixel")
    expected: Optional[float] = Field(description="expected error of a fresh pair there, sqrt(2 sigma^2 + predicted^2)")
    inside: bool = Field(description="the pixel is inside the calibrated area")


class VerificationOut(BaseModel):
    """eyetohand.analysis.verify.Verification.to_dict(): the record ``eyetohand verify --history`` keeps."""

    model_config = ConfigDict(populate_by_name=True)
    schema_: str = Field(alias="schema", description="eyetohand.verification")
    schema_version: int
    calibration: dict[str, Any] = Field(description="key (identity of the calibration), created, model, file, hull")
    verified: str = Field(description="UTC time of the verification")
    source: str
    units: str
    n: int
    rms: float
    mean: float
    max: float
    worst_id: str
    noise_sigma: Optional[float] = Field(description="the calibration's noise per coordinate")
    dof: Optional[int]
    expected_rms: Optional[float] = Field(description="rms error the calibration expects on these pairs")
    tolerance: float = Field(description="rms error allowed")
    tolerance_rule: str = Field(description="where the tolerance came from")
    passed: bool = Field(description="rms <= tolerance")
    verdict: str = Field(description="pass or fail")
    pattern: dict[str, Any] = Field(description="diagnosis: kind (shift, rotation, scale, radial, scatter, none), "
                                                "findings, text, fitted terms with their tests, scatter, suspects")
    warnings: list[str]
    points: list[VerifyPoint]


class CellIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(max_length=200, description="1-64 letters, digits, '.', '_' or '-' (e.g. line-3-pick)")
    description: str = Field("", max_length=2000)


class ActivateIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str = Field(max_length=64, description="a calibration id: one of the cell's versions")


class VersionOut(BaseModel):
    id: str
    version: Optional[int]
    created: Optional[str] = Field(description="the calibration's own creation time")
    stored: str = Field(description="when it entered the registry")
    created_by: str
    source: str = Field(description="fit, upload or import")
    model: Optional[str]
    optimizer: Optional[str]
    settings: Optional[dict[str, Any]] = Field(description="optimizer name, seed and settings")
    units: Optional[str]
    n: Optional[int]
    expected_rms: Optional[float] = Field(None, description="the expected error on new points (null: no estimate)")
    expected_how: Optional[str] = Field(None, description="how it was obtained ('leave-one-out', ...)")
    rms: Optional[float] = Field(description="training rms")
    max: Optional[float] = Field(description="training max")
    active: bool


class CellSummary(BaseModel):
    name: str
    description: str
    created: str
    active_id: Optional[str]
    versions: int = Field(description="number of calibration versions")


class CellOut(BaseModel):
    name: str
    description: str
    created: str
    active_id: Optional[str]
    no_active: Optional[str] = Field(None, description="when the cell has no active calibration: the sentence its "
                                     "map answers (null when it has one)")
    versions: list[VersionOut] = Field(description="newest first")


class CompareOut(BaseModel):
    max_difference: float = Field(description="largest |b.map - a.map| over the grid, in `units`")
    at_pixel: list[float] = Field(description="[u, v] where it is largest")
    rms_difference: float
    units: str
    grid: int = Field(description="grid points per side over the area")
    points: int
    area: list[float] = Field(description="[u_min, v_min, u_max, v_max]: the bounding box of the compared pixels")
    heights: Optional[list[float]] = Field(None, description="the heights z both maps were compared at (null: two "
                                           "maps of one working height each, each at its own, as /map without z)")
    at_z: Optional[float] = Field(None, description="the height of the largest difference (null as `heights`)")


class VersionBrief(BaseModel):
    id: Optional[str] = Field(description="calibration id (null: not stored yet)")
    cell: Optional[str]
    version: Optional[int]
    created: Optional[str] = None
    model: Optional[str] = None
    units: Optional[str] = None
    n: Optional[int] = None


class PreviewOut(BaseModel):
    """eyetohand.registry.ChangePreview: what an activation or a deletion would change for the robot."""

    action: str = Field(description="activate or delete")
    cell: Optional[str] = Field(description="the cell whose map it changes (null: a calibration of no cell)")
    target: VersionBrief = Field(description="the version acted on")
    active: Optional[VersionBrief] = Field(description="the cell's active version now (null: none)")
    after: Optional[str] = Field(description="the calibration id the cell's map uses after the action (null: no "
                                             "active calibration)")
    changes_map: bool = Field(description="the cell's map (POST /api/cells/{name}/map, robot link MAP) changes")
    message: str = Field(description="one sentence: what the action does to the cell's map")
    geometry: Optional[dict[str, Any]] = Field(description="eyetohand.registry.compare_geometry of the active version "
                                               "(in_use) and the target (other): units, heights {multi_height, z: "
                                               "[lo, hi]} and the calibrated areas {in_use_px2, other_px2, "
                                               "common_px2, covered}")
    difference: Optional[CompareOut] = Field(description="compare_maps of the active version (a) and the target "
                                             "(b), as GET /api/cells/{name}/compare")
    not_compared: Optional[str] = Field(description="why the maps could not be compared")
    needs: Optional[str] = Field(description="what the action must be confirmed with: geometry (?confirm=geometry) "
                                             "or deactivate (?deactivate=true); null: nothing")
    refusal: Optional[str] = Field(description="the sentence the action is refused with (409) without it")
    differs: list[str] = Field(description="how the target's geometry differs from the active version's, one "
                                           "sentence each")


class Problem(BaseModel):
    detail: str = Field(description="what is wrong, naming the field")


ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": Problem, "description": "malformed request"},
    404: {"model": Problem, "description": "unknown id"},
    409: {"model": Problem, "description": "conflicts with the registry's state"},
    413: {"model": Problem, "description": "body over the size limit"},
    422: {"model": Problem, "description": "invalid field; the message names it"},
}


# --------------------------------------------------------------------------- helpers

def _loc(loc: tuple[Any, ...]) -> str:
    """``("body", "pairs", 3, "x")`` -> ``pairs[3].x``."""
    out = ""
    for part in loc[1:] if loc and loc[0] in ("body", "query", "path") else loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _validation_message(exc: RequestValidationError) -> tuple[int, str]:
    errs = exc.errors()
    if not errs:
        return 422, "invalid request"
    e = errs[0]
    if e.get("type") == "json_invalid":
        ctx = e.get("ctx", {}) or {}
        at = e["loc"][-1] if e.get("loc") else None
        where_txt = f", at character {at}" if isinstance(at, int) else ""
        return 400, f"malformed JSON in the request body ({ctx.get('error', e.get('msg'))}{where_txt})"
    where = _loc(tuple(e.get("loc", ())))
    typ = e.get("type", "")
    if typ == "missing":
        msg = "the request body is missing; send JSON (Content-Type: application/json)" if not where \
            else f"{where}: missing field"
    elif typ == "finite_number":
        msg = f"{where} is {e.get('input')!r}; every value must be a finite number"
    elif typ in ("float_type", "float_parsing", "int_type", "int_parsing", "int_from_float"):
        msg = f"{where} is not a number ({e.get('input')!r})"
    elif typ == "extra_forbidden":
        msg = f"{where}: unknown field"
    elif typ in ("model_attributes_type", "dict_type", "model_type") and not where:
        msg = ("the request body must be JSON (Content-Type: application/json)"
               if isinstance(e.get("input"), (bytes, str)) else "the request body must be a JSON object")
    elif typ == "too_short":
        msg = f"{where} is empty; give at least {(e.get('ctx') or {}).get('min_length', 1)}"
    elif typ in ("greater_than_equal", "less_than"):
        bound = (e.get("msg") or "").replace("Input should be ", "")
        msg = f"{where} must be an integer {bound}; got {e.get('input')!r}"
    elif typ == "too_long":
        msg = f"{where} has too many entries (at most {(e.get('ctx') or {}).get('max_length')})"
    else:
        msg = f"{where}: {e.get('msg')}" if where else str(e.get("msg"))
    more = len(errs) - 1
    return 422, msg + (f" (and {more} more problem{'s' if more > 1 else ''})" if more else "")


def _check_finite(obj: Any, where: str) -> None:
    """Reject NaN/Infinity anywhere in a free-form JSON value (Python's json accepts them)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        raise InputError(f"{where} is {obj}; every value must be a finite number")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")


def _is_json(content_type: str) -> bool:
    """``application/json`` or a ``+json`` type, parameters ignored (what FastAPI's own routes accept)."""
    media = content_type.split(";", 1)[0].strip().lower()
    main, _, sub = media.partition("/")
    return main == "application" and (sub == "json" or sub.endswith("+json"))


def _pairs(req: CalibrationRequest) -> PointPairs:
    records = [p.model_dump(exclude_none=True) for p in req.pairs]
    return pairs_from_records({"units": req.units or "mm", "pairs": records}, source="request")


def residual_rows(cal: Calibration) -> list[dict[str, Any]]:
    """Per-pair residual records: :meth:`Calibration.pair_residuals` (training, or a smoother's
    leave-one-out) formatted for the page.

    ``du, dv`` express the residual in pixels, for drawing it over the image
    (:meth:`Calibration.pixel_residuals`).
    """
    res = cal.pair_residuals()
    outlier = ~cal.inliers
    norms = np.linalg.norm(res, axis=1)
    uv = cal.pairs.uv
    duv = cal.pixel_residuals()
    out = []
    for pid, p, d, n, q, o in zip(cal.pairs.ids, uv.tolist(), res.tolist(), norms.tolist(), duv.tolist(), outlier):
        out.append({"id": pid, "u": p[0], "v": p[1], "dx": d[0], "dy": d[1], "dz": d[2], "norm": n,
                    "du": q[0] if math.isfinite(q[0]) else None, "dv": q[1] if math.isfinite(q[1]) else None,
                    "outlier": bool(o)})
    return out


def calibration_view(cid: str, cal: Calibration) -> dict[str, Any]:
    return {"id": cid, "created": cal.created, "units": cal.units, "model": cal.model.kind,
            "n_params": cal.model.n_params, "effective_params": cal.model.effective_params,
            "size": cal.model.size_text(), "expected_error": cal.expected_error().to_dict(),
            "residual_kind": cal.residual_kind, "optimizer": cal.optimizer.to_dict(), "metrics": cal.metrics,
            "diagnostics": diagnostics_view(cal), "history": cal.history, "residuals": residual_rows(cal),
            "tool_offset": None if cal.tool_offset is None else cal.tool_offset.to_dict(),
            "target_on_axis": cal.target_on_axis, "tool_angle": cal.describe_tool_angle()}


def diagnostics_view(cal: Calibration) -> dict[str, Any]:
    """The calibration's diagnostics for the page, with its outlier report and model selection."""
    out = dict(cal.diagnostics)
    if cal.selection is not None:
        out["selection"] = cal.selection.to_dict()
    if cal.outliers is not None:
        out["outliers"] = cal.outliers.to_dict()
    return out


def library_defaults() -> dict[str, Any]:
    """The defaults of :func:`eyetohand.calibrate` (model, optimizer, seed, outliers), read from
    its signature so that the service and the page follow the library."""
    sig = inspect.signature(calibrate)
    return {k: p.default for k, p in sig.parameters.items()
            if k in ("model", "optimizer", "seed", "outliers") and p.default is not inspect.Parameter.empty}


def _static_dir() -> Path:
    return Path(str(resources.files(__package__).joinpath("static")))


# --------------------------------------------------------------------------- the application

def create_app(data_dir: str | Path | None = None, *, token: str | None = None,
               allowed_hosts: tuple[str, ...] | list[str] = (), max_body: int = DEFAULT_MAX_BODY,
               max_jobs: int = 2, max_pending: int = 8, db: str | None = None, cache_ttl: float = 1.0) -> FastAPI:
    """The service as an ASGI application.

    Parameters
    ----------
    data_dir : str or Path, optional
        The data folder (default ``platformdirs.user_data_dir("eyetohand")/calibrations``):
        the SQLite registry ``registry.sqlite3`` lives there unless ``db`` says otherwise, and
        its calibration files (``<id>.json``, the service's format before the registry) are
        imported into the registry once, on the first start.
    token : str, optional
        When given, every request must carry it (``Authorization: Bearer``,
        ``X-Eyetohand-Token``, or the cookie set by ``/?token=``); at least 16 characters.
    allowed_hosts : sequence of str
        Host names accepted besides the loopback names (the bound address).
    max_body : int
        Largest request body in bytes (413 above).
    max_jobs : int
        Calibration jobs running at once.
    max_pending : int
        Fits queued or running at once (jobs, synchronous calibrations and paper comparisons
        together); more get 429.
    db : str, optional
        Registry database URL (``sqlite:///FILE`` or ``postgresql+psycopg://...``); default
        ``$EYETOHAND_DB``, else the SQLite file in ``data_dir``.
    cache_ttl : float
        Seconds a cached calibration's existence and a cell's active id are trusted before one
        query re-reads them (changes by other processes are seen within this time).
    """
    if token is not None and len(token) < MIN_TOKEN:      # checked here: the middleware is built lazily
        raise ValueError(f"the token must be at least {MIN_TOKEN} characters; got {len(token)}")
    folder = Path(data_dir if data_dir is not None else default_data_dir())
    if db is None and not os.environ.get("EYETOHAND_DB"):
        folder.mkdir(parents=True, exist_ok=True)
    store = Registry.for_data_dir(folder, db, cache_ttl=cache_ttl)
    auto_import(store, folder)
    # every fit (jobs, the synchronous endpoint, the paper comparison) runs here, under one limit
    jobs = JobManager(max_workers=max_jobs, max_pending=max_pending, records=store)
    compare_cache: OrderedDict[tuple[int, str], dict[str, Any]] = OrderedDict()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await run_in_threadpool(store.start_heartbeat)
        yield
        jobs.shutdown()
        store.close()

    app = FastAPI(
        title="eyetohand",
        version=__version__,
        summary="Eye-to-hand calibration service: fit calibrations, map pixels to robot coordinates.",
        description=("JSON API of `eyetohand serve`. Errors are `{\"detail\": message}` with a message that names "
                     "the field. Lengths are in the calibration's `units` (mm by default); pixels follow "
                     "docs/conventions.md."),
        lifespan=lifespan,
        # no Swagger/ReDoc pages: they load their JavaScript from a CDN into this origin, which holds
        # the API; the schema itself is at /openapi.json, and /api-docs draws it with the package's JS
        docs_url=None, redoc_url=None,
    )
    app.state.store = store
    app.state.registry = store
    app.state.jobs = jobs
    app.state.compare_cache = compare_cache
    app.add_middleware(Guard, token=token, allowed_hosts=tuple(allowed_hosts), max_body=max_body)

    # ----------------------------------------------------------------- errors
    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        status, msg = _validation_message(exc)
        return JSONResponse({"detail": msg}, status_code=status)

    def _detail(status: int):
        async def handler(request: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=status)
        return handler

    # the message of the error, with its status: a library error 422, an unknown id or cell 404, a conflict 409
    # a cell with no active calibration: 409, with the one sentence every interface answers
    for error, status in ((EyetohandError, 422), (UnknownCalibration, 404), (UnknownCell, 404), (Conflict, 409),
                          (NoActiveCalibration, 409)):
        app.add_exception_handler(error, _detail(status))

    @app.exception_handler(SQLAlchemyError)
    async def _database(request: Request, exc: SQLAlchemyError) -> JSONResponse:
        msg = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        if isinstance(exc, OperationalError) and "full" in msg.lower():
            return JSONResponse({"detail": f"the registry database is full ({msg}); free some space"},
                                status_code=507)
        if isinstance(exc, IntegrityError):
            return JSONResponse({"detail": f"the change conflicts with the registry ({msg})"}, status_code=409)
        return JSONResponse({"detail": f"the registry database cannot be used ({msg})"}, status_code=503)

    @app.exception_handler(TooManyJobs)
    async def _busy(request: Request, exc: TooManyJobs) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=429)

    @app.exception_handler(OSError)
    async def _storage(request: Request, exc: OSError) -> JSONResponse:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return JSONResponse({"detail": f"the data folder is full ({exc.strerror}); free some space"},
                                status_code=507)
        return JSONResponse({"detail": f"the data folder cannot be used ({exc.strerror or exc})"}, status_code=503)

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:
        # a bug: still a JSON answer (the traceback goes to the server's log)
        return JSONResponse({"detail": f"internal error ({type(exc).__name__})"}, status_code=500)

    # ----------------------------------------------------------------- the hot path (first route: matched first)
    @app.post("/api/calibrations/{cid}/map", tags=["mapping"], response_model=MapResponse, responses=ERRORS,
              openapi_extra={"requestBody": {"required": True, "content": {
                  "application/json": {"schema": {"$ref": "#/components/schemas/MapRequest"}}}}})
    async def map_points(cid: CID, request: Request) -> Response:
        """Map pixels to robot coordinates, in order (body: MapRequest).  The hot path of the
        service: the calibration is cached in memory, the body is validated by pydantic's JSON
        parser in one call, and the answer is written directly."""
        body = await request.body()
        if len(body) > MAP_INLINE_BYTES or not store.cached(cid):
            return await run_in_threadpool(map_body, cid, body)
        return map_body(cid, body)

    def map_body(cid: str, body: bytes) -> Response:
        if not body:
            raise RequestValidationError([{"type": "missing", "loc": ("body",), "msg": "Field required"}])
        try:
            req = MapRequest.model_validate_json(body)
        except ValidationError as exc:
            raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]) from None
        cal = store.get(cid)
        pts = req.points
        zs = [p.z for p in pts]
        given = [z is not None for z in zs]
        if any(given) and not all(given):
            i = given.index(not given[0])
            raise InputError(f"points[{i}].z: give z for every point or for none")
        for key in ("rz", "angle"):
            vals = [getattr(p, key) is not None for p in pts]
            if any(vals) and not all(vals):
                raise InputError(f"points[{vals.index(not vals[0])}].{key}: give {key} for every point or for none")
        uvs = [(p.u, p.v) for p in pts]
        zz = zs if given[0] else None
        try:
            arr = cal.map(uvs, zz, rz=[p.rz for p in pts] if pts[0].rz is not None else None)
        except MappingError as exc:   # a tool angle it cannot command, a pixel beyond the model's domain
            raise exc.named(lambda i: f"points[{i}]") from None
        angles = cal.robot_angle(uvs, [p.angle for p in pts], zz).tolist() if pts[0].angle is not None else None
        if not np.isfinite(arr).all():
            i = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise MappingError(f"points[{i}] maps to a position that is not finite (the calibration is "
                               "singular there); it cannot be mapped")
        xyz = arr.tolist()
        # whether each pixel is inside the calibrated area (else the mapping extrapolates)
        flags = cal.inside(np.array(uvs)).tolist()
        rows = [{"x": a, "y": b, "z": c, "inside": f} for (a, b, c), f in zip(xyz, flags)]
        if angles is not None:
            for r, a in zip(rows, angles):
                r["robot_angle"] = a if math.isfinite(a) else None
        out = json.dumps({"points": rows}, allow_nan=False)
        return Response(out, media_type="application/json")

    async def map_fast(request: Request) -> Response:
        if not _is_json(request.headers.get("content-type", "")):
            raise RequestValidationError([{"type": "model_attributes_type", "loc": ("body",), "msg": "",
                                           "input": b""}])
        cid, body = request.path_params["cid"], await request.body()
        if len(body) > MAP_INLINE_BYTES or not store.cached(cid):
            return await run_in_threadpool(map_body, cid, body)
        return map_body(cid, body)

    # The documented route above is shadowed by this plain Starlette route on the same path, placed
    # first: it skips FastAPI's dependency solving (roughly half of the in-process cost of a
    # one-point map) and runs the same code, with the same error handlers.
    app.router.routes.insert(0, Route("/api/calibrations/{cid}/map", map_fast, methods=["POST"]))

    def map_cell_body(name: str, body: bytes) -> Response:
        return map_body(store.active_calibration_id(name), body)

    async def map_cell_fast(request: Request) -> Response:
        if not _is_json(request.headers.get("content-type", "")):
            raise RequestValidationError([{"type": "model_attributes_type", "loc": ("body",), "msg": "",
                                           "input": b""}])
        name, body = request.path_params["name"], await request.body()
        cid = store.fresh_active(name)
        if cid is None or len(body) > MAP_INLINE_BYTES or not store.cached(cid):
            return await run_in_threadpool(map_cell_body, name, body)
        return map_body(cid, body)

    app.router.routes.insert(0, Route("/api/cells/{name}/map", map_cell_fast, methods=["POST"]))

    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        # the map route reads its body itself (for speed); put its schema in the document
        if app.openapi_schema is None:
            spec = base_openapi()
            schema = MapRequest.model_json_schema(ref_template="#/components/schemas/{model}")
            comps = spec.setdefault("components", {}).setdefault("schemas", {})
            comps.update(schema.pop("$defs", {}))
            comps["MapRequest"] = schema
        return app.openapi_schema

    app.openapi = openapi

    # ----------------------------------------------------------------- registries
    @app.get("/api/health", tags=["service"])
    def health() -> dict[str, Any]:
        """Liveness: version and number of stored calibrations."""
        return {"status": "ok", "version": __version__, "calibrations": len(store)}

    @app.get("/api/models", tags=["registries"])
    async def models() -> list[dict[str, Any]]:
        """The model registry (for the model menu): kind, summary, whether it maps at several heights;
        then the residual-corrected kinds ``<base>+rbf`` (``corrected``: true) of the single-height ones."""
        out = [{"kind": k, "summary": cls.summary, "multi_height": bool(cls.multi_height),
                "min_pairs": int(cls.min_pairs()), "corrected": False,
                "export_formats": list(cls.export_formats)} for k, cls in MODELS.items()]
        for k in CORRECTED_KINDS:
            cls = get_model(k)
            out.append({"kind": k, "summary": cls.summary, "multi_height": False,
                        "min_pairs": int(cls.min_pairs()), "corrected": True,
                        "export_formats": list(cls.export_formats)})
        out.append({"kind": "auto", "summary": "choose the model by cross-validation",
                    "multi_height": False, "min_pairs": 0, "corrected": False, "export_formats": []})
        return out

    @app.get("/api/optimizers", tags=["registries"])
    async def optimizers() -> list[dict[str, Any]]:
        """The optimizer registry (for the optimizer menu): name, summary and presets where defined."""
        return [{"name": name, "summary": spec.summary, "presets": sorted(spec.presets) if len(spec.presets) > 1 else []}
                for name, spec in OPTIMIZERS.items()]

    @app.get("/api/features", tags=["registries"])
    async def features() -> dict[str, Any]:
        """What the page offers: the library's defaults, the outlier modes, automatic model choice,
        detection and the paper comparison; and how it prints lengths (`length_format`, the rule of
        eyetohand.core.formatting: eyetohand.service.lengths)."""
        return {"defaults": library_defaults(), "auto": True, "outliers": list(OUTLIER_MODES),
                "detect": True, "paper_compare": True,
                "export_formats": [{"name": k, "summary": summary} for k, (summary, _) in FORMATS.items()],
                "length_format": length_format()}

    # ----------------------------------------------------------------- pairs
    @app.get("/api/datasets/paper", tags=["pairs"], response_model=PairsOut)
    def paper_dataset() -> dict[str, Any]:
        """The paper's Table 1 (16 calibration pairs), bundled with the package."""
        d = paper()
        return {"source": "paper Table 1", "units": d.calibration.units, "pairs": d.calibration.to_records()}

    @app.post("/api/pairs/parse", tags=["pairs"], response_model=PairsOut, responses=ERRORS)
    def parse_pairs(req: ParseRequest) -> dict[str, Any]:
        """Parse a pair file (CSV or JSON text) with the library's loader; errors name the line and column."""
        name = Path(req.name.replace("\\", "/")).name or "pasted.csv"
        name = re.sub(r"[^A-Za-z0-9._ -]", "_", name)[:100] or "pasted.csv"
        if not name.lower().endswith((".csv", ".json", ".txt")):
            name += ".csv"
        try:
            data = req.text.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise InputError(f"text: character {exc.start} is a lone surrogate ({req.text[exc.start]!r}); "
                             "send the file as UTF-8 text") from None
        if not name.lower().endswith(".json"):
            longest = max(map(len, req.text.splitlines()), default=0)
            if longest > MAX_LINE:
                line = next(i for i, t in enumerate(req.text.splitlines(), 1) if len(t) == longest)
                raise InputError(f"{name} line {line}: {longest} characters; a line may hold at most {MAX_LINE}")
        with tempfile.TemporaryDirectory(prefix="eyetohand-parse-") as tmp:
            path = Path(tmp) / name
            path.write_bytes(data)
            try:
                pairs = load_pairs(path, units=req.units)
            except EyetohandError:
                raise
            except RecursionError:
                raise InputError(f"{name}: the JSON is nested too deeply to be a pair file") from None
            except (csv.Error, ValueError, TypeError, UnicodeError) as exc:
                raise InputError(f"{name}: cannot be read as pairs ({exc})") from None
        if len(pairs) > MAX_PAIRS:
            raise InputError(f"{name}: {len(pairs)} pairs; a calibration takes at most {MAX_PAIRS}")
        return {"source": name, "units": pairs.units, "pairs": pairs.to_records()}

    @app.post("/api/detect", tags=["pairs"], response_model=DetectOut, responses={**ERRORS, 501: {"model": Problem}})
    def detect_pairs(images: Annotated[list[UploadFile], File(description="target images")],
                     robot: Annotated[UploadFile, File(description="robot log CSV (columns image,x,y,z)")],
                     units: Annotated[Optional[str], Form(description="robot unit (default mm)")] = None
                     ) -> dict[str, Any]:
        """Detect the target in each image and pair the detections with the robot log."""
        if len(images) > MAX_IMAGES:
            raise InputError(f"images: {len(images)} files; send at most {MAX_IMAGES} at once")
        return jsonable(_pairs_from_uploads(images, robot, units), nonfinite_as_null=True)

    # ----------------------------------------------------------------- calibrations
    def _validated(req: CalibrationRequest) -> tuple[PointPairs, dict[str, Any]]:
        # only the fields the client gave are passed on: the others take calibrate()'s own defaults
        given = req.model_fields_set & {"model", "optimizer", "seed", "settings", "outliers", "exportable",
                                        "target_on_axis"}
        kw = {k: getattr(req, k) for k in given if getattr(req, k) is not None or k == "seed"}
        lib = library_defaults()
        if req.settings is not None:
            _check_finite(req.settings, "settings")
        pairs = _pairs(req)
        check_target_on_axis(pairs, bool(req.target_on_axis))
        # optimizer settings are checked now (422 at once), not in the job's worker thread
        check_settings(kw.get("optimizer", lib.get("optimizer", "lsq")), req.settings)
        if kw.get("outliers", lib.get("outliers")) not in OUTLIER_MODES:
            raise InputError(f"outlier mode must be one of {', '.join(OUTLIER_MODES)}; got {kw.get('outliers')!r}")
        model = kw.get("model", lib.get("model", "auto"))
        check_exportable(model, kw.get("exportable"))
        if model != "auto":
            get_model(model).check(pairs)
        else:  # automatic choice: the library says whether any candidate can be chosen; refuse now
            check_auto(pairs)
        return pairs, kw

    async def _wait(job: Job, request: Request) -> Optional[JSONResponse]:
        """Until ``job`` ends; a client that goes away cancels it (a PSO stops at its next generation).
        Raises what made the job fail; returns the answer when it did not finish."""
        fut = asyncio.wrap_future(job.future)
        while not fut.done():
            await asyncio.wait({fut}, timeout=0.25)
            if not fut.done() and await request.is_disconnected():
                jobs.cancel(job.id)
                return JSONResponse({"detail": "cancelled: the client disconnected"}, status_code=499)
        if job.failure is not None:
            raise job.failure
        if job.state != "done":
            return JSONResponse({"detail": f"the fit was cancelled (job {job.id})"}, status_code=409)
        return None

    @app.post("/api/calibrations", tags=["calibrations"], status_code=201, response_model=CalibrationResult,
              responses={**ERRORS, 429: {"model": Problem, "description": "too many fits queued or running"}})
    async def create_calibration(req: CalibrationRequest, request: Request) -> Any:
        """Fit a calibration, store it, and return its id, metrics and per-pair residuals.
        The fit runs as a job (the same limit as POST /api/jobs: 429 when full); a client that
        disconnects cancels it.  For long optimizer runs use POST /api/jobs to follow the progress."""
        pairs, kw = await run_in_threadpool(_validated, req)
        job = jobs.submit(_shown(kw, req), _job_work(pairs, kw, req, actor_of(request)))
        stopped = await _wait(job, request)
        if stopped is not None:
            return stopped
        return await run_in_threadpool(lambda: calibration_view(job.result, store.get(job.result)))

    @app.get("/api/calibrations", tags=["calibrations"], response_model=list[CalibrationSummary])
    def list_calibrations() -> list[dict[str, Any]]:
        """Stored calibrations, newest first."""
        return store.list()

    @app.get("/api/calibrations/{cid}", tags=["calibrations"], responses={
        200: {"description": "the calibration file (JSON, schema eyetohand.calibration)",
              "content": {"application/json": {}}}, 404: ERRORS[404]})
    def get_calibration(cid: CID, download: Annotated[bool, Query(description="as an attachment")] = False
                        ) -> Response:
        """The calibration file, byte for byte as stored (``eyetohand map`` reads it)."""
        text = store.text(cid)
        headers = {"content-disposition": f'attachment; filename="{cid}.json"'} if download else None
        return Response(text, media_type="application/json", headers=headers)

    @app.get("/api/calibrations/{cid}/export", tags=["calibrations"], responses={
        200: {"description": "the exported file, as an attachment",
              "content": {"application/x-yaml": {}, "application/json": {}, "text/csv": {}}}, **ERRORS})
    def export_calibration(
            cid: CID,
            format: Annotated[str, Query(max_length=16, description="an export format of GET /api/features "
                                                                     "(`export_formats`): opencv, json or lut")],
            step: Annotated[Optional[float], Query(description="lut: node spacing, px (default 10)")] = None,
            z: Annotated[Optional[float], Query(description="the height of a multi-height model (opencv, lut)")] = None,
            width: Annotated[Optional[int], Query(ge=2, le=100_000, description="lut: cover the whole image, "
                                                                                 "with height (px)")] = None,
            height: Annotated[Optional[int], Query(ge=2, le=100_000, description="lut: image height (px)")] = None
    ) -> Response:
        """The calibration as ``eyetohand export`` writes it (eyetohand.exchange.export): an OpenCV FileStorage
        YAML, a flat JSON or a lookup table, each with the tool offset where the calibration has one.
        A format that cannot express the model exactly is refused (422) with the reason and the
        formats that can; so is an option the format does not take."""
        if (width is None) != (height is None):
            raise InputError("width and height: give both (the image size to cover) or neither")
        given = {"step": step, "z": z, "size": None if width is None else (width, height)}
        text, _, _ = render(store.get(cid), format, **{k: v for k, v in given.items() if v is not None})
        ext, media = FILE_TYPES[format]
        return Response(text, media_type=media,
                        headers={"content-disposition": f'attachment; filename="{cid}-{format}.{ext}"'})

    @app.get("/api/calibrations/{cid}/result", tags=["calibrations"], response_model=CalibrationResult,
             responses=ERRORS)
    def get_result(cid: CID) -> dict[str, Any]:
        """The same view as POST /api/calibrations returns (metrics, residuals, ...)."""
        return calibration_view(cid, store.get(cid))

    @app.post("/api/calibrations/{cid}/verify", tags=["calibrations"], response_model=VerificationOut,
              response_model_by_alias=True, responses=ERRORS)
    def verify_calibration(cid: CID, req: VerifyRequest, request: Request, response: Response) -> dict[str, Any]:
        """Check a stored calibration on fresh pairs (eyetohand.analysis.verify.verify): errors, the error it
        expects there, verdict against the tolerance and the pattern's diagnosis.  The record is kept
        in the registry's verification history (its cell's, GET /api/cells/{name}/verifications;
        the Location header names it); the calibration is not changed."""
        cal = store.get(cid)
        records = [p.model_dump(exclude_none=True) for p in req.pairs]
        pairs = pairs_from_records({"units": req.units or cal.units, "pairs": records}, source="request")
        out = verify(cal, pairs, tolerance=req.tolerance, calibration_file=f"{cid}.json").to_dict()
        vid = store.add_verification(cid, out, actor=actor_of(request))
        response.headers["location"] = f"/api/verifications/{vid}"
        return out

    @app.delete("/api/calibrations/{cid}", tags=["calibrations"], status_code=204, responses=ERRORS)
    def delete_calibration(cid: CID, request: Request, deactivate: Annotated[bool, Query(
            description="delete it even when it is its cell's active version, leaving the cell with no active "
                        "calibration (without it: 409 naming the cell)")] = False) -> Response:
        """Delete the calibration and its verifications.  The active version of a cell is refused
        (409: the robot uses its map; activate another version first) unless ``deactivate=true``.
        GET /api/calibrations/{cid}/delete-preview says beforehand which cell's map it changes."""
        store.delete(cid, actor=actor_of(request), deactivate=deactivate)
        return Response(status_code=204)

    @app.get("/api/calibrations/{cid}/delete-preview", tags=["calibrations"], response_model=PreviewOut,
             responses=ERRORS)
    def delete_preview(cid: CID) -> dict[str, Any]:
        """What deleting the calibration would change: its cell and the cell's map, whether it is the
        active version (then the delete needs ``deactivate=true``), and its comparison with the
        version in use.  Nothing is changed."""
        return store.preview_deletion(cid).to_dict()

    # ----------------------------------------------------------------- the registry: cells
    @app.get("/api/cells", tags=["cells"], response_model=list[CellSummary])
    def list_cells() -> list[dict[str, Any]]:
        """Every cell with its active calibration and number of versions, by name."""
        return store.cells()

    @app.post("/api/cells", tags=["cells"], status_code=201, response_model=CellOut, responses=ERRORS)
    def create_cell(req: CellIn, request: Request) -> dict[str, Any]:
        """Create a cell (a camera, a robot and their working area); 409 when the name is taken."""
        return store.create_cell(req.name, req.description, actor=actor_of(request))

    @app.get("/api/cells/{name}", tags=["cells"], response_model=CellOut, responses=ERRORS)
    def get_cell(name: CELL) -> dict[str, Any]:
        """A cell and its calibration versions, newest first (which one is active)."""
        return store.cell(name)

    @app.delete("/api/cells/{name}", tags=["cells"], status_code=204, responses=ERRORS)
    def delete_cell(name: CELL, request: Request) -> Response:
        """Delete an empty cell (409 while it has calibrations)."""
        store.delete_cell(name, actor=actor_of(request))
        return Response(status_code=204)

    @app.post("/api/cells/{name}/calibrations", tags=["cells"], status_code=201, responses={
        **ERRORS, 201: {"description": "{\"id\": the new calibration's id}"}},
        openapi_extra={"requestBody": {"required": True, "description": "a calibration file (eyetohand.calibration "
                                       "JSON, as `eyetohand calibrate --out` writes)",
                                       "content": {"application/json": {}}}})
    async def upload_calibration(name: CELL, request: Request,
                                 activate: Annotated[Optional[bool], Query(
                                     description="make it active (default: only when the cell has none)")] = None,
                                 confirm: Annotated[Optional[Literal["geometry"]], Query(
                                     description="with activate=true: activate it even when its geometry differs "
                                                 "from the active version's (else 409, nothing stored)")] = None,
                                 filename: Annotated[Optional[str], Query(
                                     max_length=255, pattern=r"^[^/\\\x00-\x1f]+$",
                                     description="the file's name, for messages and the audit log "
                                                 "(default: upload.json)")] = None
                                 ) -> JSONResponse:
        """Upload an existing calibration file as a new version of the cell.  It is validated as
        ``Calibration.load`` validates a file (422 naming the problem) and stored byte for byte."""
        if not _is_json(request.headers.get("content-type", "")):
            raise RequestValidationError([{"type": "model_attributes_type", "loc": ("body",), "msg": "",
                                           "input": b""}])
        body = await request.body()
        actor = actor_of(request)
        shown = filename or "upload.json"

        def work() -> str:
            store.active_id(name)                  # 404 for an unknown cell before the file is read
            try:
                text = body.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise InputError(f"{shown}: not UTF-8 text (byte {exc.start})") from None
            if text.startswith("\ufeff"):
                text = text[1:]
            return store.upload(text, cell=name, activate=activate, actor=actor, source_name=shown, confirm=confirm)
        cid = await run_in_threadpool(work)
        return JSONResponse({"id": cid}, status_code=201)

    @app.post("/api/cells/{name}/activate", tags=["cells"], response_model=CellOut, responses=ERRORS)
    def activate_version(name: CELL, req: ActivateIn, request: Request, confirm: Annotated[
            Optional[Literal["geometry"]], Query(description="activate a version whose geometry (units, heights, "
                                                             "calibrated area) differs from the active one's")] = None
                         ) -> dict[str, Any]:
        """Make one of the cell's versions its active calibration (what the cell's map uses).  A
        version of another geometry than the active one is refused (409, the differences named)
        unless ``confirm=geometry``; GET /api/cells/{name}/activate-preview shows them beforehand."""
        return store.activate(name, req.id, actor=actor_of(request), confirm=confirm)

    @app.get("/api/cells/{name}/activate-preview", tags=["cells"], response_model=PreviewOut, responses=ERRORS)
    def activate_preview(name: CELL, version: Annotated[str, Query(
            max_length=64, description="calibration id of one of the cell's versions, or vN")]) -> dict[str, Any]:
        """What activating the version would change: the cell's map, the version in use, their
        units, heights and calibrated areas, the largest difference of the two maps over their
        common area, and whether it needs ``confirm=geometry``.  Nothing is changed."""
        return store.preview_activation(name, version).to_dict()

    @app.get("/api/cells/{name}/compare", tags=["cells"], response_model=CompareOut, responses=ERRORS)
    def compare_versions(name: CELL, a: Annotated[str, Query(max_length=64, description="calibration id")],
                         b: Annotated[str, Query(max_length=64, description="calibration id")],
                         grid: Annotated[int, Query(ge=2, le=201, description="points per side")] = 41
                         ) -> dict[str, Any]:
        """How far apart two versions' maps are: the largest and rms |b - a| over a grid on the
        bounding box of both calibrations' pairs (at each map's working height)."""
        for cid in (a, b):
            if store.info(cid)["cell"] != name:
                raise Conflict(f"calibration {cid!r} is not a version of cell {name!r}")
        return compare_maps(store.get(a), store.get(b), grid=grid)

    @app.get("/api/cells/{name}/verifications", tags=["cells"], responses=ERRORS)
    def cell_verifications(name: CELL, limit: Annotated[int, Query(ge=1, le=10000)] = 1000
                           ) -> list[dict[str, Any]]:
        """The cell's verification history, oldest first: id, time, calibration_id, status (pass or
        fail), rms, max, n, tolerance, expected_rms, units, diagnosis (the pattern's kind) and its text."""
        return store.verifications(cell=name, limit=limit)

    @app.get("/api/verifications/{vid}", tags=["cells"], response_model=VerificationOut,
             response_model_by_alias=True, responses=ERRORS)
    def get_verification(vid: int) -> dict[str, Any]:
        """One stored verification record, whole (as POST /api/calibrations/{id}/verify answered)."""
        try:
            return store.verification(vid)
        except KeyError:
            raise _NotFound(f"no verification with id {vid}") from None

    @app.get("/api/audit", tags=["cells"])
    def audit_log(cell: Annotated[Optional[str], Query(max_length=64)] = None,
                  limit: Annotated[int, Query(ge=1, le=10000)] = 100) -> list[dict[str, Any]]:
        """The audit log, newest first: id, at, actor, action (create-cell, create, upload, import,
        activate, delete, delete-cell, verify, import-folder), cell, calibration_id, detail."""
        return store.audit(cell=cell, limit=limit)

    @app.post("/api/cells/{name}/map", tags=["mapping"], response_model=MapResponse, responses=ERRORS,
              openapi_extra={"requestBody": {"required": True, "content": {
                  "application/json": {"schema": {"$ref": "#/components/schemas/MapRequest"}}}}})
    async def map_cell(name: CELL, request: Request) -> Response:
        """Map pixels with the cell's active calibration (same body and answer as
        /api/calibrations/{cid}/map)."""
        return await map_cell_fast(request)

    # ----------------------------------------------------------------- jobs
    def _shown(kw: dict[str, Any], req: CalibrationRequest | None = None) -> dict[str, Any]:
        out = {**library_defaults(), **{k: v for k, v in kw.items() if k != "settings"}}
        if req is not None and req.cell is not None:
            out["cell"] = req.cell
        return out

    def _job_work(pairs: PointPairs, kw: dict[str, Any], req: CalibrationRequest, actor: str):
        if req.cell is not None:
            check_cell_name(req.cell)
            store.active_id(req.cell)               # UnknownCell now (404), not when the fit is done
        elif req.activate is not None:
            raise InputError("activate: give a cell to activate the result in")

        def work(job: Job, progress) -> str:
            cal = calibrate(pairs, progress=progress, **kw)
            try:
                return store.add(cal, cell=req.cell, activate=req.activate, actor=actor, confirm=req.confirm)
            except NeedsConfirmation as exc:      # the fit is kept: stored as a version, not activated
                cid = store.add(cal, cell=req.cell, activate=False, actor=actor)
                raise Conflict(f"stored as version v{store.info(cid)['version']} ({cid}) of cell {req.cell!r} but "
                               f"not activated: {exc.preview.refusal}") from None
        return work

    @app.post("/api/jobs", tags=["jobs"], status_code=202, response_model=JobOut, responses={
        **ERRORS, 429: {"model": Problem, "description": "too many jobs queued"}})
    def create_job(req: CalibrationRequest, request: Request) -> dict[str, Any]:
        """Queue a calibration (same body as POST /api/calibrations) and return the job; follow it with
        GET /api/jobs/{id} or the event stream GET /api/jobs/{id}/events."""
        pairs, kw = _validated(req)
        job = jobs.submit(_shown(kw, req), _job_work(pairs, kw, req, actor_of(request)))
        return job.snapshot()

    @app.get("/api/jobs", tags=["jobs"], response_model=list[JobOut])
    def list_jobs() -> list[dict[str, Any]]:
        """Jobs of this process (without their histories), newest first, then the recorded jobs of other
        instances and of earlier runs (a job whose process is gone: ``interrupted``)."""
        return [j.snapshot(since=len(j.history)) for j in jobs.list()]

    def _job(jid: str) -> Job:
        job = jobs.get(jid)
        if job is None:
            raise _NotFound(f"no job with id {jid!r}")
        return job

    @app.exception_handler(_NotFound)
    async def _nf(request: Request, exc: _NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.get("/api/jobs/{jid}", tags=["jobs"], response_model=JobOut, responses=ERRORS)
    def get_job(jid: str, since: Annotated[int, Query(ge=0, description="send history from this index")] = 0
                ) -> dict[str, Any]:
        """State of a job: generation, fitness history, the calibration id when done."""
        return _job(jid).snapshot(since)

    @app.delete("/api/jobs/{jid}", tags=["jobs"], response_model=JobOut, responses=ERRORS)
    def cancel_job(jid: str) -> dict[str, Any]:
        """Cancel a queued or running job of this process (it stops at the next generation); a job
        of another instance is answered as it is."""
        job = _job(jid)
        return (jobs.cancel(jid) or job).snapshot()

    @app.get("/api/jobs/{jid}/events", tags=["jobs"], responses={
        200: {"description": "text/event-stream: `progress` events (JobOut with the new history entries) "
                             "and one final `end` event (the whole JobOut)",
              "content": {"text/event-stream": {}}}, 404: ERRORS[404]})
    async def job_events(jid: str, request: Request) -> StreamingResponse:
        """Server-sent events of a job's progress, until it ends."""
        job = _job(jid)

        async def stream():
            seen, sent = -1, 0
            idle = 0.0
            while True:
                if job.version != seen:
                    seen = job.version
                    snap = job.snapshot(sent)
                    sent += len(snap["history"])
                    if job.finished:
                        yield f"event: end\ndata: {json.dumps(job.snapshot())}\n\n"
                        return
                    yield f"event: progress\ndata: {json.dumps(snap)}\n\n"
                    idle = 0.0
                elif idle > 15:
                    yield ": keep-alive\n\n"
                    idle = 0.0
                if await request.is_disconnected():
                    return
                await asyncio.sleep(0.1)
                idle += 0.1

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"cache-control": "no-cache", "x-accel-buffering": "no"})

    # ----------------------------------------------------------------- paper comparison
    @app.get("/api/paper/compare", tags=["paper"], responses={
        **ERRORS, 429: {"model": Problem, "description": "too many fits queued or running"}, 501: {"model": Problem}})
    async def paper_compare(request: Request,
                            seed: Annotated[int, Query(ge=0, lt=2 ** 32, description="seed of the PSO")] = 0,
                            preset: Annotated[str, Query(max_length=32, description="PSO preset")] = "paper"
                            ) -> Any:
        """The paper-style comparison of methods on the paper's check points
        (eyetohand.analysis.paper.reproduce).  Its PSO runs as a job (429 when the queue is full);
        the last few answers are remembered.  Browsers may ask for it from the service's own
        page only (the Guard refuses cross-site requests by their Sec-Fetch-Site header)."""
        check_settings("pso", {"preset": preset})
        key = (seed, preset)
        if key not in compare_cache:
            box: dict[str, Any] = {}

            def work(job: Job, progress) -> None:
                box["out"] = jsonable(repro.reproduce(seed=seed, preset=preset).to_dict(), nonfinite_as_null=True)
                return None
            job = jobs.submit({"model": "paper", "optimizer": "pso", "kind": "paper comparison"}, work)
            stopped = await _wait(job, request)
            if stopped is not None:
                return stopped
            compare_cache[key] = box["out"]
            while len(compare_cache) > COMPARE_CACHE:
                compare_cache.popitem(last=False)
        compare_cache.move_to_end(key)
        return compare_cache[key]

    # ----------------------------------------------------------------- the page
    static = _static_dir()
    page_headers = {
        "cache-control": "no-cache",
        "x-content-type-options": "nosniff",
        "referrer-policy": "no-referrer",
        "content-security-policy": ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
                                    "img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'"),
    }

    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(static / "index.html", headers=page_headers)

    @app.get("/api-docs", include_in_schema=False)
    async def api_docs() -> FileResponse:
        # the API reference, drawn from /openapi.json by the package's own api.js (no CDN)
        return FileResponse(static / "api.html", headers=page_headers)

    # the page's scripts are ES modules, which a browser runs only when served as JavaScript (the
    # MIME type of .js can come from the system, e.g. text/plain from a Windows registry)
    mimetypes.add_type("text/javascript", ".js")
    app.mount("/static", StaticFiles(directory=static), name="static")
    return app


class _NotFound(Exception):
    pass


def actor_of(request: Request) -> str:
    """Who makes a change, for the audit log: the X-Eyetohand-User header (printable, at most 100
    characters), else ``http:<client address>``."""
    user = request.headers.get(USER_HEADER, "").strip()
    if user and len(user) <= 100 and user.isprintable():
        return user
    host = request.client.host if request.client else "?"
    return f"http:{host}"


def _safe_name(name: str | None) -> str:
    base = Path((name or "").replace("\\", "/")).name
    return re.sub(r"[^A-Za-z0-9._ -]", "_", base)[:120].lstrip(".")


def _pairs_from_uploads(images: list[UploadFile], robot: UploadFile, units: str | None) -> dict[str, Any]:
    """Save the uploads in a temporary folder and hand them to the library's image workflow
    (:func:`eyetohand.imaging.pairing.pairs_from_images`, what ``eyetohand calibrate --images DIR
    --robot LOG`` does).  Returns the pairs with the pairing report and every detection."""
    workflow = importlib.import_module("eyetohand.imaging.pairing")
    with tempfile.TemporaryDirectory(prefix="eyetohand-detect-") as tmp:
        folder = Path(tmp) / "images"
        folder.mkdir()
        for i, f in enumerate(images):
            name = _safe_name(f.filename)
            if not name:
                raise InputError(f"images[{i}]: the upload has no file name")
            if (folder / name).exists():
                raise InputError(f"images[{i}]: {name!r} is uploaded twice")
            (folder / name).write_bytes(f.file.read())
        log = Path(tmp) / (_safe_name(robot.filename) or "robot.csv")
        log.write_bytes(robot.file.read())
        try:
            if hasattr(workflow, "pairs_from_images"):
                pairs, report, results = workflow.pairs_from_images([folder], log, units=units or "mm")
                detections = [{"image": p.name, "status": d.status, "u": d.u if d.ok else None,
                               "v": d.v if d.ok else None, "radius": d.radius if d.ok else None,
                               "message": d.message} for p, d in results]
                report = report.to_dict()
            else:
                args = argparse.Namespace(pairs=None, detections=None, images=str(folder), robot=str(log),
                                          units=units, quiet=True)
                pairs, report, detections = workflow.pairs_for_cli(args), None, None
        except EyetohandError as exc:  # name files by the uploaded names, not the temporary folder
            raise type(exc)(str(exc).replace(str(folder) + "/", "").replace(str(Path(tmp)) + "/", "")) from None
    return {"source": f"{len(images)} images and {log.name}", "units": pairs.units, "pairs": pairs.to_records(),
            "report": report, "detections": detections}
