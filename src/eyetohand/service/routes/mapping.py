"""Mapping pixels to robot coordinates: ``POST /api/calibrations/{cid}/map`` and
``POST /api/cells/{name}/map``, the service's hot path.

Each is served by a plain Starlette route placed before the documented FastAPI
route of the same path, which it shadows: it skips FastAPI's dependency
solving (roughly half of the in-process cost of a one-point map), validates
the body with pydantic's JSON parser in one call, and writes the answer
directly, with the same error handlers.  Bodies up to :data:`MAP_INLINE_BYTES`
for a calibration the registry holds in memory are mapped on the event loop
(a few hundred points, well under a millisecond); larger ones, and a
calibration's first load, in a worker thread.
"""

from __future__ import annotations

import json
import math

import numpy as np
from fastapi import APIRouter, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.routing import Route

from ...calibration.record import Calibration
from ...core.errors import MappingError
from ..schemas import CELL, CID, ERRORS, MapRequest, MapResponse
from ..state import State, service_state

#: /map bodies up to this size are answered on the event loop; larger ones in a worker thread
MAP_INLINE_BYTES = 16 * 1024

router = APIRouter(tags=["mapping"])


def is_json(content_type: str) -> bool:
    """``application/json`` or a ``+json`` type, parameters ignored (what FastAPI's own routes accept)."""
    media = content_type.split(";", 1)[0].strip().lower()
    main, _, sub = media.partition("/")
    return main == "application" and (sub == "json" or sub.endswith("+json"))


def require_json(request: Request) -> None:
    """The validation error FastAPI gives a body that is not JSON, for routes that read it themselves."""
    if not is_json(request.headers.get("content-type", "")):
        raise RequestValidationError([{"type": "model_attributes_type", "loc": ("body",), "msg": "", "input": b""}])


def parse_map_body(body: bytes) -> MapRequest:
    """The body as a :class:`MapRequest` (pydantic's JSON parser), or the validation error."""
    if not body:
        raise RequestValidationError([{"type": "missing", "loc": ("body",), "msg": "Field required"}])
    try:
        return MapRequest.model_validate_json(body)
    except ValidationError as exc:
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]) from None


def map_answer(cal: Calibration, req: MapRequest) -> Response:
    """:meth:`Calibration.map` of the request's points, with ``inside`` (and ``robot_angle``), as JSON."""
    pts = req.points
    uvs = [(p.u, p.v) for p in pts]
    zs = [p.z for p in pts] if pts[0].z is not None else None
    try:
        arr = cal.map(uvs, zs, rz=[p.rz for p in pts] if pts[0].rz is not None else None)
    except MappingError as exc:   # a tool angle it cannot command, a pixel beyond the model's domain
        raise exc.named(lambda i: f"points[{i}]") from None
    angles = cal.robot_angle(uvs, [p.angle for p in pts], zs).tolist() if pts[0].angle is not None else None
    if not np.isfinite(arr).all():
        i = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise MappingError(f"points[{i}] maps to a position that is not finite (the calibration is "
                           "singular there); it cannot be mapped")
    # whether each pixel is inside the calibrated area (else the mapping extrapolates)
    flags = cal.inside(np.array(uvs)).tolist()
    rows = [{"x": a, "y": b, "z": c, "inside": f} for (a, b, c), f in zip(arr.tolist(), flags)]
    if angles is not None:
        for r, a in zip(rows, angles):
            r["robot_angle"] = a if math.isfinite(a) else None
    return Response(json.dumps({"points": rows}, allow_nan=False), media_type="application/json")


async def map_calibration_fast(request: Request) -> Response:
    require_json(request)
    state = service_state(request)
    cid, body = request.path_params["cid"], await request.body()

    def answer() -> Response:
        req = parse_map_body(body)
        return map_answer(state.registry.get(cid), req)
    if len(body) > MAP_INLINE_BYTES or not state.registry.cached(cid):
        return await run_in_threadpool(answer)
    return answer()


async def map_cell_fast(request: Request) -> Response:
    require_json(request)
    state = service_state(request)
    registry, name, body = state.registry, request.path_params["name"], await request.body()
    cid = registry.fresh_active(name)

    def answer() -> Response:
        active = registry.active_calibration_id(name) if cid is None else cid   # 404 before the body
        return map_answer(registry.get(active), parse_map_body(body))
    if cid is None or len(body) > MAP_INLINE_BYTES or not registry.cached(cid):
        return await run_in_threadpool(answer)
    return answer()


# first in the router (and the router first in the app): matched before the documented routes
router.routes.append(Route("/api/cells/{name}/map", map_cell_fast, methods=["POST"]))
router.routes.append(Route("/api/calibrations/{cid}/map", map_calibration_fast, methods=["POST"]))


@router.post("/api/calibrations/{cid}/map", response_model=MapResponse, responses=ERRORS)
def map_points(cid: CID, req: MapRequest, state: State) -> Response:
    """Map pixels to robot coordinates, in order (body: MapRequest).  The hot path of the
    service: the calibration is cached in memory, the body is validated by pydantic's JSON
    parser in one call, and the answer is written directly."""
    return map_answer(state.registry.get(cid), req)


@router.post("/api/cells/{name}/map", response_model=MapResponse, responses=ERRORS)
def map_cell(name: CELL, req: MapRequest, state: State) -> Response:
    """Map pixels with the cell's active calibration (same body and answer as
    /api/calibrations/{cid}/map)."""
    return map_answer(state.registry.get(state.registry.active_calibration_id(name)), req)
