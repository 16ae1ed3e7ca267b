"""Calibrations: fit one (``POST /api/calibrations``), list, read, export and delete them."""

from __future__ import annotations

from typing import Annotated, Any, Optional

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from ...core.errors import InputError
from ...exchange.export import FILE_TYPES, render
from .. import fits
from ..schemas import CID, ERRORS, CalibrationRequest, CalibrationResult, CalibrationSummary, PreviewOut, Problem
from ..state import Actor, State
from ..views import calibration_view

router = APIRouter(tags=["calibrations"])


@router.post("/api/calibrations", status_code=201, response_model=CalibrationResult,
             responses={**ERRORS, 429: {"model": Problem, "description": "too many fits queued or running"}})
async def create_calibration(req: CalibrationRequest, request: Request, state: State, actor: Actor) -> Any:
    """Fit a calibration, store it, and return its id, metrics and per-pair residuals.
    The fit runs as a job (the same limit as POST /api/jobs: 429 when full); a client that
    disconnects cancels it.  For long optimizer runs use POST /api/jobs to follow the progress."""
    pairs, kw = await run_in_threadpool(fits.checked, req, state.registry)
    job = fits.submit(state, req, pairs, kw, actor)
    stopped = await fits.wait(state, job, request)
    if stopped is not None:
        return stopped
    return await run_in_threadpool(lambda: calibration_view(job.result, state.registry.get(job.result)))


@router.get("/api/calibrations", response_model=list[CalibrationSummary])
def list_calibrations(state: State) -> list[dict[str, Any]]:
    """Stored calibrations, newest first."""
    return state.registry.list()


@router.get("/api/calibrations/{cid}", responses={
    200: {"description": "the calibration file (JSON, schema eyetohand.calibration)",
          "content": {"application/json": {}}}, 404: ERRORS[404]})
def get_calibration(cid: CID, state: State,
                    download: Annotated[bool, Query(description="as an attachment")] = False) -> Response:
    """The calibration file, byte for byte as stored (``eyetohand map`` reads it)."""
    text = state.registry.text(cid)
    headers = {"content-disposition": f'attachment; filename="{cid}.json"'} if download else None
    return Response(text, media_type="application/json", headers=headers)


@router.get("/api/calibrations/{cid}/export", responses={
    200: {"description": "the exported file, as an attachment",
          "content": {"application/x-yaml": {}, "application/json": {}, "text/csv": {}}}, **ERRORS})
def export_calibration(
        cid: CID, state: State,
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
    text, _, _ = render(state.registry.get(cid), format, **{k: v for k, v in given.items() if v is not None})
    ext, media = FILE_TYPES[format]
    return Response(text, media_type=media,
                    headers={"content-disposition": f'attachment; filename="{cid}-{format}.{ext}"'})


@router.get("/api/calibrations/{cid}/result", response_model=CalibrationResult, responses=ERRORS)
def get_result(cid: CID, state: State) -> dict[str, Any]:
    """The same view as POST /api/calibrations returns (metrics, residuals, ...)."""
    return calibration_view(cid, state.registry.get(cid))


@router.delete("/api/calibrations/{cid}", status_code=204, responses=ERRORS)
def delete_calibration(cid: CID, state: State, actor: Actor, deactivate: Annotated[bool, Query(
        description="delete it even when it is its cell's active version, leaving the cell with no active "
                    "calibration (without it: 409 naming the cell)")] = False) -> Response:
    """Delete the calibration and its verifications.  The active version of a cell is refused
    (409: the robot uses its map; activate another version first) unless ``deactivate=true``.
    GET /api/calibrations/{cid}/delete-preview says beforehand which cell's map it changes."""
    state.registry.delete(cid, actor=actor, deactivate=deactivate)
    return Response(status_code=204)


@router.get("/api/calibrations/{cid}/delete-preview", response_model=PreviewOut, responses=ERRORS)
def delete_preview(cid: CID, state: State) -> dict[str, Any]:
    """What deleting the calibration would change: its cell and the cell's map, whether it is the
    active version (then the delete needs ``deactivate=true``), and its comparison with the
    version in use.  Nothing is changed."""
    return state.registry.preview_deletion(cid).to_dict()
