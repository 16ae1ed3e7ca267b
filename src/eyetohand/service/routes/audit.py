"""The registry's audit log: ``GET /api/audit``."""

from __future__ import annotations

from typing import Annotated, Any, Optional

from fastapi import APIRouter, Query

from ..state import State

router = APIRouter(tags=["cells"])


@router.get("/api/audit")
def audit_log(state: State, cell: Annotated[Optional[str], Query(max_length=64)] = None,
              limit: Annotated[int, Query(ge=1, le=10000)] = 100) -> list[dict[str, Any]]:
    """The audit log, newest first: id, at, actor, action (create-cell, create, upload, import,
    activate, delete, delete-cell, verify, import-folder), cell, calibration_id, detail."""
    return state.registry.audit(cell=cell, limit=limit)
