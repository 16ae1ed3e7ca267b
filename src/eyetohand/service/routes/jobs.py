"""Calibration jobs: queue one (``POST /api/jobs``), follow it (state, event stream), cancel it."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse

from .. import fits
from ..jobs import Job
from ..schemas import ERRORS, CalibrationRequest, JobOut, Problem
from ..state import Actor, NotFound, ServiceState, State

router = APIRouter(tags=["jobs"])

#: seconds between two looks at a job's progress in its event stream, and of silence before a keep-alive
_POLL, _KEEP_ALIVE = 0.1, 15.0


def _job(state: ServiceState, jid: str) -> Job:
    job = state.jobs.get(jid)
    if job is None:
        raise NotFound(f"no job with id {jid!r}")
    return job


@router.post("/api/jobs", status_code=202, response_model=JobOut, responses={
    **ERRORS, 429: {"model": Problem, "description": "too many jobs queued"}})
def create_job(req: CalibrationRequest, state: State, actor: Actor) -> dict[str, Any]:
    """Queue a calibration (same body as POST /api/calibrations) and return the job; follow it with
    GET /api/jobs/{id} or the event stream GET /api/jobs/{id}/events."""
    pairs, kw = fits.checked(req, state.registry)
    return fits.submit(state, req, pairs, kw, actor).snapshot()


@router.get("/api/jobs", response_model=list[JobOut])
def list_jobs(state: State) -> list[dict[str, Any]]:
    """Jobs of this process (without their histories), newest first, then the recorded jobs of other
    instances and of earlier runs (a job whose process is gone: ``interrupted``)."""
    return [j.snapshot(since=len(j.history)) for j in state.jobs.list()]


@router.get("/api/jobs/{jid}", response_model=JobOut, responses=ERRORS)
def get_job(jid: str, state: State,
            since: Annotated[int, Query(ge=0, description="send history from this index")] = 0) -> dict[str, Any]:
    """State of a job: generation, fitness history, the calibration id when done."""
    return _job(state, jid).snapshot(since)


@router.delete("/api/jobs/{jid}", response_model=JobOut, responses=ERRORS)
def cancel_job(jid: str, state: State) -> dict[str, Any]:
    """Cancel a queued or running job of this process (it stops at the next generation); a job
    of another instance is answered as it is."""
    job = _job(state, jid)
    return (state.jobs.cancel(jid) or job).snapshot()


@router.get("/api/jobs/{jid}/events", responses={
    200: {"description": "text/event-stream: `progress` events (JobOut with the new history entries) "
                         "and one final `end` event (the whole JobOut)",
          "content": {"text/event-stream": {}}}, 404: ERRORS[404]})
async def job_events(jid: str, request: Request, state: State) -> StreamingResponse:
    """Server-sent events of a job's progress, until it ends."""
    job = _job(state, jid)
    return StreamingResponse(_events(job, request), media_type="text/event-stream",
                             headers={"cache-control": "no-cache", "x-accel-buffering": "no"})


async def _events(job: Job, request: Request):
    """The job's events: ``progress`` with the new history entries on each change, ``end`` with the
    whole job, a keep-alive comment after a silence; until the job ends or the client goes."""
    seen, sent, idle = -1, 0, 0.0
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
        elif idle > _KEEP_ALIVE:
            yield ": keep-alive\n\n"
            idle = 0.0
        if await request.is_disconnected():
            return
        await asyncio.sleep(_POLL)
        idle += _POLL
