"""What the routes share: one :class:`ServiceState` per application, reached through FastAPI
dependencies (:data:`State`, :data:`Actor`), and the errors the routes raise themselves."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Request

from ..registry import Registry
from .jobs import JobManager

#: paper comparisons remembered (each is a PSO run; the oldest is forgotten first)
COMPARE_CACHE = 16
#: the optional header naming who makes a change (the audit log's actor; else the client's address)
USER_HEADER = "x-eyetohand-user"


@dataclass(eq=False)
class ServiceState:
    """The application's shared state (``app.state.service``).

    Attributes
    ----------
    registry : Registry
        Cells, calibrations, verifications, jobs and the audit log (``app.state.registry`` too).
    jobs : JobManager
        Every fit the service runs (jobs, synchronous calibrations, paper comparisons), under one limit.
    compare_cache : OrderedDict
        ``(seed, preset)`` -> the paper comparison's answer, the :data:`COMPARE_CACHE` most recent.
    """

    registry: Registry
    jobs: JobManager
    compare_cache: OrderedDict[tuple[int, str], dict[str, Any]] = field(default_factory=OrderedDict)

    def remember_comparison(self, key: tuple[int, str], answer: dict[str, Any]) -> None:
        """Keep ``answer`` as the most recent comparison, forgetting the oldest beyond the limit."""
        self.compare_cache[key] = answer
        self.compare_cache.move_to_end(key)
        while len(self.compare_cache) > COMPARE_CACHE:
            self.compare_cache.popitem(last=False)


class NotFound(Exception):
    """An id the route looked up itself is unknown (404, the message)."""


def service_state(request: Request) -> ServiceState:
    """The application's :class:`ServiceState` (also called directly by the plain map routes)."""
    return request.app.state.service


async def _state(request: Request) -> ServiceState:   # async: FastAPI runs it on the event loop
    return service_state(request)


def actor_of(request: Request) -> str:
    """Who makes a change, for the audit log: the X-Eyetohand-User header (printable, at most 100
    characters), else ``http:<client address>``."""
    user = request.headers.get(USER_HEADER, "").strip()
    if user and len(user) <= 100 and user.isprintable():
        return user
    host = request.client.host if request.client else "?"
    return f"http:{host}"


async def _actor(request: Request) -> str:
    return actor_of(request)


#: a route's parameter ``state: State`` is the application's :class:`ServiceState`
State = Annotated[ServiceState, Depends(_state)]
#: a route's parameter ``actor: Actor`` is who makes the change (:func:`actor_of`)
Actor = Annotated[str, Depends(_actor)]
