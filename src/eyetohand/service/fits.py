"""Fits the service runs for a request: checked before they are queued, run as jobs, waited for.

``POST /api/calibrations`` and ``POST /api/jobs`` take the same body
(:class:`~.schemas.CalibrationRequest`); both queue the fit on the one
:class:`~.jobs.JobManager` (429 when it is full), the first waits for it.  The
paper comparison waits for its job the same way.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable, Optional

from fastapi import Request
from fastapi.responses import JSONResponse

from ..calibration.calibrate import calibrate, check_target_on_axis
from ..data.pairs import PointPairs, pairs_from_records
from ..fitting.choice import check_auto, check_exportable
from ..models import get_model
from ..optimize import check_settings
from ..registry import Conflict, NeedsConfirmation, Registry, check_cell_name
from .jobs import Job
from .schemas import CalibrationRequest
from .state import ServiceState
from .views import library_defaults

#: the request's fields that are calibrate()'s arguments
_ARGUMENTS = {"model", "optimizer", "seed", "settings", "outliers", "exportable", "target_on_axis"}


def checked(req: CalibrationRequest, registry: Registry) -> tuple[PointPairs, dict[str, Any]]:
    """The request's pairs and :func:`eyetohand.calibrate`'s keyword arguments, checked by the
    library now (422 at once, 404 for an unknown cell), not in the job's worker thread.  Only the
    fields the client gave are passed on: the others take calibrate()'s own defaults."""
    kw = {k: getattr(req, k) for k in req.model_fields_set & _ARGUMENTS if getattr(req, k) is not None or k == "seed"}
    lib = library_defaults()
    pairs = pairs_from_records({"units": req.units or "mm", "pairs": [p.model_dump(exclude_none=True)
                                                                      for p in req.pairs]}, source="request")
    check_target_on_axis(pairs, bool(req.target_on_axis))
    check_settings(kw.get("optimizer", lib.get("optimizer", "lsq")), req.settings)
    model = kw.get("model", lib.get("model", "auto"))
    check_exportable(model, kw.get("exportable"))
    if model != "auto":
        get_model(model).check(pairs)
    else:  # automatic choice: the library says whether any candidate can be chosen; refuse now
        check_auto(pairs)
    if req.cell is not None:
        check_cell_name(req.cell)
        registry.active_id(req.cell)               # UnknownCell now (404), not when the fit is done
    return pairs, kw


def submit(state: ServiceState, req: CalibrationRequest, pairs: PointPairs, kw: dict[str, Any],
           actor: str) -> Job:
    """Queue the fit of a :func:`checked` request; its result is stored in the registry (as a
    version of ``req.cell`` when given) and the job's result is the calibration id."""
    registry = state.registry

    def work(job: Job, progress: Callable[[int, int, float], None]) -> str:
        cal = calibrate(pairs, progress=progress, **kw)
        try:
            return registry.add(cal, cell=req.cell, activate=req.activate, actor=actor, confirm=req.confirm)
        except NeedsConfirmation as exc:      # the fit is kept: stored as a version, not activated
            cid = registry.add(cal, cell=req.cell, activate=False, actor=actor)
            raise Conflict(f"stored as version v{registry.info(cid)['version']} ({cid}) of cell {req.cell!r} but "
                           f"not activated: {exc.preview.refusal}") from None

    shown = {**library_defaults(), **{k: v for k, v in kw.items() if k != "settings"}}
    if req.cell is not None:
        shown["cell"] = req.cell
    return state.jobs.submit(shown, work)


async def wait(state: ServiceState, job: Job, request: Request) -> Optional[JSONResponse]:
    """Until ``job`` ends; a client that goes away cancels it (a PSO stops at its next generation).
    Raises what made the job fail; returns the answer when it did not finish."""
    fut = asyncio.wrap_future(job.future)
    while not fut.done():
        await asyncio.wait({fut}, timeout=0.25)
        if not fut.done() and await request.is_disconnected():
            state.jobs.cancel(job.id)
            return JSONResponse({"detail": "cancelled: the client disconnected"}, status_code=499)
    if job.failure is not None:
        raise job.failure
    if job.state != "done":
        return JSONResponse({"detail": f"the fit was cancelled (job {job.id})"}, status_code=409)
    return None
