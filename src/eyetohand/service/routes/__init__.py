"""The service's routes, one module per resource; :data:`ROUTERS` in the order the application
includes them (the map routes first: their fast routes shadow the documented ones)."""

from . import audit, calibrations, cells, detect, jobs, mapping, meta, page, pairs, paper, verify

ROUTERS = [mapping.router, meta.router, pairs.router, detect.router, calibrations.router, verify.router,
           cells.router, audit.router, jobs.router, paper.router, page.router]

__all__ = ["ROUTERS"]
