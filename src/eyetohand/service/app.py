"""The eyetohand web service: a JSON API over the library and the operator's web page.

A thin shell: a request body is validated once into typed values
(:mod:`.schemas`), handed to the library (:func:`eyetohand.pairs_from_records`,
:func:`eyetohand.calibrate`, :meth:`Calibration.map`, the registry, ...), and
its answer formatted (:mod:`.views`, :mod:`.errors`).  No calibration logic
lives in the service.

:func:`create_app` assembles the application: the shared state
(:class:`.state.ServiceState`, which the routes get through FastAPI
dependencies), the request guards (:mod:`.security`), the error answers
(:mod:`.errors`) and the routers, one module per resource (:mod:`.routes`).
``eyetohand serve`` runs it on uvicorn (:mod:`.server`).  The API is described
by its OpenAPI schema at ``/openapi.json``; ``docs/service.md`` is the guide.
"""

from __future__ import annotations

import os
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool

from ..registry import Registry, auto_import, default_data_dir
from ..version import __version__
from . import errors
from .jobs import JobManager
from .routes import ROUTERS, page
from .security import MIN_TOKEN, Guard
from .state import ServiceState

#: largest request body by default (``eyetohand serve --max-body``)
DEFAULT_MAX_BODY = 32 * 1024 * 1024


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
    registry = Registry.for_data_dir(folder, db, cache_ttl=cache_ttl)
    auto_import(registry, folder)
    # every fit (jobs, the synchronous endpoint, the paper comparison) runs here, under one limit
    state = ServiceState(registry, JobManager(max_workers=max_jobs, max_pending=max_pending, records=registry))

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await run_in_threadpool(registry.start_heartbeat)
        yield
        state.jobs.shutdown()
        registry.close()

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
    app.state.service = state
    app.state.registry = registry            # the service's registry (docs/service.md)
    app.add_middleware(Guard, token=token, allowed_hosts=tuple(allowed_hosts), max_body=max_body)
    errors.install(app)
    for router in ROUTERS:
        app.include_router(router)
    app.mount("/static", page.static_files(), name="static")
    return app
