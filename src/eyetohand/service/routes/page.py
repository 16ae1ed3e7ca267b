"""The operator's page (``/``), the API reference page (``/api-docs``) and their static files."""

from __future__ import annotations

import mimetypes
from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

#: the page's folder, in the package
STATIC = Path(str(resources.files("eyetohand.service").joinpath("static")))
#: what the page may load and who may frame it
PAGE_HEADERS = {
    "cache-control": "no-cache",
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "content-security-policy": ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
                                "img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'"),
}

router = APIRouter(include_in_schema=False)


@router.get("/")
async def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", headers=PAGE_HEADERS)


@router.get("/api-docs")
async def api_docs() -> FileResponse:
    # the API reference, drawn from /openapi.json by the package's own api.js (no CDN)
    return FileResponse(STATIC / "api.html", headers=PAGE_HEADERS)


def static_files() -> StaticFiles:
    """The page's scripts, styles and images, for ``app.mount("/static", ...)`` (a router cannot
    hold a mount)."""
    # the page's scripts are ES modules, which a browser runs only when served as JavaScript (the
    # MIME type of .js can come from the system, e.g. text/plain from a Windows registry)
    mimetypes.add_type("text/javascript", ".js")
    return StaticFiles(directory=STATIC)
