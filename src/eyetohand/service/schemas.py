"""The request and response models of the service's JSON API (pydantic), and the checks of a
request body that are the HTTP edge's own.

A body is validated here once, into typed values the routes pass to the library; what the
library checks itself (pairs, settings, model choices, a calibration file) is left to it.
The models' field descriptions are the API reference (``/openapi.json``, drawn by
``/api-docs``).  A check that is not a field's type raises :func:`refusal`, whose message
names the field itself and is answered as it is (:mod:`.errors`).
"""

from __future__ import annotations

import math
import re
from pathlib import PurePosixPath
from typing import Annotated, Any, Literal, Optional, Union

from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator
from pydantic_core import PydanticCustomError

from ..calibration.calibrate import MAX_PAIRS
from ..core.errors import InputError
from ..fitting.outliers import OUTLIER_MODES, check_mode

#: points in one /map request
MAX_POINTS = 100_000
#: longest line of a pasted CSV (the csv module refuses fields over 131072 characters)
MAX_LINE = 100_000
#: the pydantic error type of :func:`refusal` (its message is the answer)
REFUSAL = "eyetohand"


def refusal(message: str) -> PydanticCustomError:
    """A validation error whose message, which names the field, is the answer as it is."""
    return PydanticCustomError(REFUSAL, message.replace("{", "{{").replace("}", "}}"))


def safe_file_name(name: str | None) -> str:
    """The base name of an uploaded or pasted file's name, kept to letters, digits and ``._ -``
    (others become ``_``), at most 120 characters, no leading dot (``""`` when nothing is left)."""
    base = PurePosixPath((name or "").replace("\\", "/")).name
    return re.sub(r"[^A-Za-z0-9._ -]", "_", base)[:120].lstrip(".")


def check_finite(obj: Any, where: str) -> None:
    """A :func:`refusal` for NaN or Infinity anywhere in a free-form JSON value (Python's json
    reads them)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        raise refusal(f"{where} is {obj}; every value must be a finite number")
    if isinstance(obj, dict):
        for k, v in obj.items():
            check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            check_finite(v, f"{where}[{i}]")


OutlierMode = Literal[OUTLIER_MODES]  # type: ignore[valid-type]
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
CID = Annotated[str, PathParam(description="calibration id", max_length=64)]
CELL = Annotated[str, PathParam(description="cell name", max_length=64)]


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
    outliers: Optional[OutlierMode] = Field(None, description="outlier rejection mode from GET /api/features; "
                                            "'none' keeps every pair (omitted: eyetohand.calibrate's default)")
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

    @field_validator("outliers", mode="before")
    @classmethod
    def _outlier_mode(cls, mode: Any) -> Any:
        # the library's one check and its sentence for an unknown mode (a non-string is pydantic's)
        if isinstance(mode, str):
            try:
                check_mode(mode, allow_none=True)
            except InputError as exc:
                raise refusal(str(exc)) from None
        return mode

    @field_validator("settings")
    @classmethod
    def _settings_are_finite(cls, settings: Optional[dict[str, Any]]) -> Optional[dict[str, Any]]:
        if settings is not None:
            check_finite(settings, "settings")
        return settings

    @model_validator(mode="after")
    def _activate_needs_a_cell(self) -> "CalibrationRequest":
        if self.cell is None and self.activate is not None:
            raise refusal("activate: give a cell to activate the result in")
        return self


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

    @model_validator(mode="after")
    def _all_or_none(self) -> "MapRequest":
        # z, rz and angle: for every point or for none (the map takes one array of each)
        for key in ("z", "rz", "angle"):
            given = [getattr(p, key) is not None for p in self.points]
            if any(given) and not all(given):
                raise refusal(f"points[{given.index(not given[0])}].{key}: give {key} for every point or for none")
        return self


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


#: a stored version's figures, the registry's columns that GET /api/calibrations and GET
#: /api/cells/{name} both answer (in this order, within each record's own fields)
_FIGURES: dict[str, Any] = {
    "units": (Optional[str], ...),
    "n": (Optional[int], ...),
    "expected_rms": (Optional[float], Field(None, description="the expected error on new points (null: no estimate)")),
    "expected_how": (Optional[str], Field(None, description="how it was obtained ('leave-one-out', ...)")),
    "rms": (Optional[float], Field(description="training rms")),
    "max": (Optional[float], Field(description="training max")),
}

CalibrationSummary = create_model(
    "CalibrationSummary",
    id=(str, ...),
    cell=(Optional[str], Field(None, description="the cell it is a version of (null: none)")),
    version=(Optional[int], Field(None, description="its version number within the cell")),
    created_by=(Optional[str], None),
    created=(Optional[str], ...),
    model=(Optional[str], ...),
    optimizer=(Optional[str], ...),
    **_FIGURES,
    error=(Optional[str], None),
)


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
    # the description of the schema (a docstring cannot name MAX_LINE's value)
    model_config = ConfigDict(extra="forbid", json_schema_extra={"description": (
        "A pair file to parse: its name is kept to a safe file name (.csv added unless it ends in .csv, .json "
        f"or .txt), and a CSV's lines may hold at most {MAX_LINE} characters.")})
    text: str = Field(description="contents of a pair file: CSV with header u,v,x,y,z (any order, optional id), or JSON")
    name: str = Field("pasted.csv", description="file name, for messages and to tell CSV from JSON (.json)")
    units: Optional[str] = Field(None, description="robot unit (default mm, or the JSON file's)")

    @field_validator("text")
    @classmethod
    def _utf8(cls, text: str) -> str:
        try:
            text.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise refusal(f"text: character {exc.start} is a lone surrogate ({text[exc.start]!r}); "
                          "send the file as UTF-8 text") from None
        return text

    @field_validator("name")
    @classmethod
    def _safe_name(cls, name: str) -> str:
        name = safe_file_name(name) or "pasted.csv"
        return name if name.lower().endswith((".csv", ".json", ".txt")) else name + ".csv"

    @model_validator(mode="after")
    def _line_length(self) -> "ParseRequest":
        if not self.name.lower().endswith(".json"):
            lines = self.text.splitlines()
            longest = max(map(len, lines), default=0)
            if longest > MAX_LINE:
                line = next(i for i, t in enumerate(lines, 1) if len(t) == longest)
                raise refusal(f"{self.name} line {line}: {longest} characters; a line may hold at most {MAX_LINE}")
        return self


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


VersionOut = create_model(
    "VersionOut",
    id=(str, ...),
    version=(Optional[int], ...),
    created=(Optional[str], Field(description="the calibration's own creation time")),
    stored=(str, Field(description="when it entered the registry")),
    created_by=(str, ...),
    source=(str, Field(description="fit, upload or import")),
    model=(Optional[str], ...),
    optimizer=(Optional[str], ...),
    settings=(Optional[dict[str, Any]], Field(description="optimizer name, seed and settings")),
    **_FIGURES,
    active=(bool, ...),
)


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
    versions: list[VersionOut] = Field(description="newest first")  # type: ignore[valid-type]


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


