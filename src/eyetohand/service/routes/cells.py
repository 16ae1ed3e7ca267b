"""Cells and their calibration versions: create, list, upload a version, activate one (with its
preview), compare two."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from ...core.errors import InputError
from ...registry import Conflict, compare_maps
from ..schemas import CELL, ERRORS, ActivateIn, CellIn, CellOut, CellSummary, CompareOut, PreviewOut
from ..state import Actor, State
from .mapping import require_json

router = APIRouter(tags=["cells"])

#: ``?confirm=geometry`` of an activation
Confirm = Optional[Literal["geometry"]]


@router.get("/api/cells", response_model=list[CellSummary])
def list_cells(state: State) -> list[dict[str, Any]]:
    """Every cell with its active calibration and number of versions, by name."""
    return state.registry.cells()


@router.post("/api/cells", status_code=201, response_model=CellOut, responses=ERRORS)
def create_cell(req: CellIn, state: State, actor: Actor) -> dict[str, Any]:
    """Create a cell (a camera, a robot and their working area); 409 when the name is taken."""
    return state.registry.create_cell(req.name, req.description, actor=actor)


@router.get("/api/cells/{name}", response_model=CellOut, responses=ERRORS)
def get_cell(name: CELL, state: State) -> dict[str, Any]:
    """A cell and its calibration versions, newest first (which one is active)."""
    return state.registry.cell(name)


@router.delete("/api/cells/{name}", status_code=204, responses=ERRORS)
def delete_cell(name: CELL, state: State, actor: Actor) -> Response:
    """Delete an empty cell (409 while it has calibrations)."""
    state.registry.delete_cell(name, actor=actor)
    return Response(status_code=204)


@router.post("/api/cells/{name}/calibrations", status_code=201, responses={
    **ERRORS, 201: {"description": "{\"id\": the new calibration's id}"}},
    openapi_extra={"requestBody": {"required": True, "description": "a calibration file (eyetohand.calibration "
                                   "JSON, as `eyetohand calibrate --out` writes)",
                                   "content": {"application/json": {}}}})
async def upload_calibration(name: CELL, request: Request, state: State, actor: Actor,
                             activate: Annotated[Optional[bool], Query(
                                 description="make it active (default: only when the cell has none)")] = None,
                             confirm: Annotated[Confirm, Query(
                                 description="with activate=true: activate it even when its geometry differs "
                                             "from the active version's (else 409, nothing stored)")] = None,
                             filename: Annotated[Optional[str], Query(
                                 max_length=255, pattern=r"^[^/\\\x00-\x1f]+$",
                                 description="the file's name, for messages and the audit log "
                                             "(default: upload.json)")] = None
                             ) -> JSONResponse:
    """Upload an existing calibration file as a new version of the cell.  It is validated as
    ``Calibration.load`` validates a file (422 naming the problem) and stored byte for byte."""
    require_json(request)
    body = await request.body()
    shown = filename or "upload.json"

    def work() -> str:
        state.registry.active_id(name)                  # 404 for an unknown cell before the file is read
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"{shown}: not UTF-8 text (byte {exc.start})") from None
        return state.registry.upload(text.removeprefix("\ufeff"), cell=name, activate=activate, actor=actor,
                                     source_name=shown, confirm=confirm)
    cid = await run_in_threadpool(work)
    return JSONResponse({"id": cid}, status_code=201)


@router.post("/api/cells/{name}/activate", response_model=CellOut, responses=ERRORS)
def activate_version(name: CELL, req: ActivateIn, state: State, actor: Actor, confirm: Annotated[
        Confirm, Query(description="activate a version whose geometry (units, heights, "
                                   "calibrated area) differs from the active one's")] = None) -> dict[str, Any]:
    """Make one of the cell's versions its active calibration (what the cell's map uses).  A
    version of another geometry than the active one is refused (409, the differences named)
    unless ``confirm=geometry``; GET /api/cells/{name}/activate-preview shows them beforehand."""
    return state.registry.activate(name, req.id, actor=actor, confirm=confirm)


@router.get("/api/cells/{name}/activate-preview", response_model=PreviewOut, responses=ERRORS)
def activate_preview(name: CELL, state: State, version: Annotated[str, Query(
        max_length=64, description="calibration id of one of the cell's versions, or vN")]) -> dict[str, Any]:
    """What activating the version would change: the cell's map, the version in use, their
    units, heights and calibrated areas, the largest difference of the two maps over their
    common area, and whether it needs ``confirm=geometry``.  Nothing is changed."""
    return state.registry.preview_activation(name, version).to_dict()


@router.get("/api/cells/{name}/compare", response_model=CompareOut, responses=ERRORS)
def compare_versions(name: CELL, state: State, a: Annotated[str, Query(max_length=64, description="calibration id")],
                     b: Annotated[str, Query(max_length=64, description="calibration id")],
                     grid: Annotated[int, Query(ge=2, le=201, description="points per side")] = 41
                     ) -> dict[str, Any]:
    """How far apart two versions' maps are: the largest and rms |b - a| over a grid on the
    bounding box of both calibrations' pairs (at each map's working height)."""
    for cid in (a, b):
        if state.registry.info(cid)["cell"] != name:
            raise Conflict(f"calibration {cid!r} is not a version of cell {name!r}")
    return compare_maps(state.registry.get(a), state.registry.get(b), grid=grid)
