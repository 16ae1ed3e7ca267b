"""The eyetohand web service and operator page (``eyetohand serve``).

:func:`create_app` assembles the FastAPI application from its routers
(:mod:`.routes`, one module per resource), its request and response models
(:mod:`.schemas`) and its shared state (:mod:`.state`); :mod:`.security` guards
it (loopback Host check, token, body size); the registry (:mod:`eyetohand.registry`)
keeps the calibration files; :mod:`.jobs` runs long calibrations in worker
threads; :mod:`.server` runs it on uvicorn with its connection limits, and
:mod:`.robotlink` serves robot controllers beside it.
"""

from .app import create_app

__all__ = ["create_app"]
