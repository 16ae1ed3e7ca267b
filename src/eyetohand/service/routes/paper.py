"""The paper-style comparison of methods: ``GET /api/paper/compare``."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from ...analysis import paper as repro
from ...core.io import jsonable
from ...optimize import check_settings
from .. import fits
from ..jobs import Job
from ..schemas import ERRORS, Problem
from ..state import State

router = APIRouter(tags=["paper"])


@router.get("/api/paper/compare", responses={
    **ERRORS, 429: {"model": Problem, "description": "too many fits queued or running"}, 501: {"model": Problem}})
async def paper_compare(request: Request, state: State,
                        seed: Annotated[int, Query(ge=0, lt=2 ** 32, description="seed of the PSO")] = 0,
                        preset: Annotated[str, Query(max_length=32, description="PSO preset")] = "paper"
                        ) -> Any:
    """The paper-style comparison of methods on the paper's check points
    (eyetohand.analysis.paper.reproduce).  Its PSO runs as a job (429 when the queue is full);
    the last few answers are remembered.  Browsers may ask for it from the service's own
    page only (the Guard refuses cross-site requests by their Sec-Fetch-Site header)."""
    check_settings("pso", {"preset": preset})
    key = (seed, preset)
    if key in state.compare_cache:
        state.compare_cache.move_to_end(key)
        return state.compare_cache[key]
    box: dict[str, Any] = {}

    def work(job: Job, progress) -> None:
        box["out"] = jsonable(repro.reproduce(seed=seed, preset=preset).to_dict(), nonfinite_as_null=True)
    job = state.jobs.submit({"model": "paper", "optimizer": "pso", "kind": "paper comparison"}, work)
    stopped = await fits.wait(state, job, request)
    if stopped is not None:
        return stopped
    state.remember_comparison(key, box["out"])
    return box["out"]
