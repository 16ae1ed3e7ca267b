"""Verifications: a stored calibration checked on fresh pairs, and the records kept of it."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from ...analysis.verify import verify
from ...data.pairs import pairs_from_records
from ..schemas import CELL, CID, ERRORS, VerificationOut, VerifyRequest
from ..state import Actor, NotFound, State

router = APIRouter()


@router.post("/api/calibrations/{cid}/verify", tags=["calibrations"], response_model=VerificationOut,
             response_model_by_alias=True, responses=ERRORS)
def verify_calibration(cid: CID, req: VerifyRequest, response: Response, state: State, actor: Actor) -> dict[str, Any]:
    """Check a stored calibration on fresh pairs (eyetohand.analysis.verify.verify): errors, the error it
    expects there, verdict against the tolerance and the pattern's diagnosis.  The record is kept
    in the registry's verification history (its cell's, GET /api/cells/{name}/verifications;
    the Location header names it); the calibration is not changed."""
    cal = state.registry.get(cid)
    records = [p.model_dump(exclude_none=True) for p in req.pairs]
    pairs = pairs_from_records({"units": req.units or cal.units, "pairs": records}, source="request")
    out = verify(cal, pairs, tolerance=req.tolerance, calibration_file=f"{cid}.json").to_dict()
    vid = state.registry.add_verification(cid, out, actor=actor)
    response.headers["location"] = f"/api/verifications/{vid}"
    return out


@router.get("/api/cells/{name}/verifications", tags=["cells"], responses=ERRORS)
def cell_verifications(name: CELL, state: State, limit: Annotated[int, Query(ge=1, le=10000)] = 1000
                       ) -> list[dict[str, Any]]:
    """The cell's verification history, oldest first: id, time, calibration_id, status (pass or
    fail), rms, max, n, tolerance, expected_rms, units, diagnosis (the pattern's kind) and its text."""
    return state.registry.verifications(cell=name, limit=limit)


@router.get("/api/verifications/{vid}", tags=["cells"], response_model=VerificationOut,
            response_model_by_alias=True, responses=ERRORS)
def get_verification(vid: int, state: State) -> dict[str, Any]:
    """One stored verification record, whole (as POST /api/calibrations/{id}/verify answered)."""
    try:
        return state.registry.verification(vid)
    except KeyError:
        raise NotFound(f"no verification with id {vid}") from None
