"""Running the service on uvicorn with limits on what a connection may hold.

uvicorn's own options cover the connection count (``limit_concurrency``:
503 beyond it) and the idle time between two requests of a keep-alive
connection (``timeout_keep_alive``), and, for its h11 parser only, the size
of a request head (``h11_max_incomplete_event_size``).  Its default parser,
httptools, has no head limit and no read timeout: a client can send a 50 MB
header or keep a half-sent request open for ever.  :class:`LimitedHttpTools`
adds both, and refuses an absolute-form request line
(``GET http://evil.example/ HTTP/1.1``, whose target host a Host check of the
header would not see):

* a request head (request line and headers) over ``max_head`` bytes gets 431;
* a request (head and body) must arrive within ``timeout_request`` seconds of
  its first byte, and a new connection must send its first byte within the
  same time, else 408 (the connection is closed);
* a request target that is not a path (``/...``, or ``*`` for OPTIONS) gets 400;
* over uvicorn's ``limit_concurrency`` (connections or requests in progress),
  503 as uvicorn would answer, but in JSON and closing the connection, which
  frees its place.

Answers are JSON (``{"detail": ...}``) and close the connection.
:func:`server_config` builds the :class:`uvicorn.Config` that ``eyetohand
serve`` (and the tests) run.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

#: defaults of ``eyetohand serve`` (docs/service.md, "Limits")
MAX_HEAD = 64 * 1024
TIMEOUT_REQUEST = 15.0
TIMEOUT_KEEP_ALIVE = 5
MAX_CONNECTIONS = 200

_REASONS = {400: b"Bad Request", 408: b"Request Timeout", 431: b"Request Header Fields Too Large",
            503: b"Service Unavailable"}

try:
    import httptools
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
except ImportError:  # pragma: no cover - httptools is a dependency; h11 then carries the head limit
    HttpToolsProtocol = None


class _Refused(Exception):
    """Raised inside a parser callback to stop parsing; the answer is in ``_refusal``."""


if HttpToolsProtocol is not None:
    class LimitedHttpTools(HttpToolsProtocol):
        """uvicorn's httptools protocol with a head-size limit, a request read timeout and
        origin-form request targets only (class attributes set by :func:`protocol_class`)."""

        max_head = MAX_HEAD
        timeout_request = TIMEOUT_REQUEST

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._head_open = True      # waiting for (the rest of) a request head
            self._head_bytes = 0
            self._refusal: tuple[int, str] | None = None
            self._read_timer: asyncio.TimerHandle | None = None
            self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        # ----------------------------------------------------------------- timer
        def _arm(self) -> None:
            if self._read_timer is None:
                self._read_timer = self.loop.call_later(self.timeout_request, self._read_timeout)

        def _disarm(self) -> None:
            if getattr(self, "_read_timer", None) is not None:
                self._read_timer.cancel()
                self._read_timer = None

        def _read_timeout(self) -> None:
            self._read_timer = None
            self._refuse(408, f"the request did not arrive within {self.timeout_request:g} s")

        # ----------------------------------------------------------------- parsing
        def data_received(self, data: bytes) -> None:
            self._unset_keepalive_if_required()
            if self._head_open:
                self._head_bytes += len(data)
            try:
                self.parser.feed_data(data)
            except httptools.HttpParserUpgrade:
                if self._should_upgrade():
                    self.handle_websocket_upgrade()
                else:
                    self._unsupported_upgrade_warning()
                return
            except httptools.HttpParserError:
                if self._refusal is not None:
                    self._refuse(*self._refusal)
                else:
                    self._refuse(400, "invalid HTTP request")
                return
            if self._head_open and self._head_bytes > self.max_head:
                self._refuse(431, f"the request head is over the limit of {self.max_head} bytes")

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._arm()

        def on_headers_complete(self) -> None:
            url = self.url
            if not (url.startswith(b"/") or url == b"*"):
                self._refusal = (400, "the request target must be a path (/...); absolute-form and "
                                      "authority-form targets are refused")
                raise _Refused()
            limit = self.limit_concurrency
            if limit is not None and (len(self.connections) >= limit or len(self.tasks) >= limit):
                self._refusal = (503, f"the server is at its limit of {limit} connections or requests in "
                                      "progress; try again")
                raise _Refused()
            self._head_open = False
            self._head_bytes = 0
            super().on_headers_complete()

        def on_message_complete(self) -> None:
            self._disarm()
            self._head_open = True
            super().on_message_complete()

        def _refuse(self, status: int, message: str) -> None:
            """Answer ``status`` (JSON) unless a response is under way, and close the connection."""
            self._disarm()
            if self.transport.is_closing():
                return
            if self.cycle is None or self.cycle.response_complete or not self.cycle.response_started:
                body = json.dumps({"detail": message}).encode()
                self.transport.write(b"HTTP/1.1 %d %s\r\ncontent-type: application/json\r\n"
                                     b"content-length: %d\r\nconnection: close\r\n\r\n%s"
                                     % (status, _REASONS[status], len(body), body))
                if self.cycle is not None and not self.cycle.response_complete:
                    self.cycle.response_complete = True   # the application's answer, if any, is dropped
                    self.cycle.disconnected = True
                    self.cycle.message_event.set()
            self.transport.close()
else:  # pragma: no cover
    LimitedHttpTools = None


def protocol_class(max_head: int = MAX_HEAD, timeout_request: float = TIMEOUT_REQUEST) -> Any:
    """A :class:`LimitedHttpTools` subclass with these limits (None without httptools)."""
    if LimitedHttpTools is None:  # pragma: no cover
        return None
    return type("LimitedHttpTools", (LimitedHttpTools,),
                {"max_head": int(max_head), "timeout_request": float(timeout_request)})


def server_config(app: Any, host: str = "127.0.0.1", port: int = 8000, *, max_head: int = MAX_HEAD,
                  timeout_request: float = TIMEOUT_REQUEST, timeout_keep_alive: int = TIMEOUT_KEEP_ALIVE,
                  max_connections: int = MAX_CONNECTIONS, **kw: Any):
    """The :class:`uvicorn.Config` of ``eyetohand serve``: the limits above plus uvicorn's
    ``limit_concurrency`` (connections and requests in progress; 503 beyond),
    ``timeout_keep_alive`` and, should uvicorn fall back to h11, ``h11_max_incomplete_event_size``."""
    import uvicorn
    proto = protocol_class(max_head, timeout_request)
    kw.setdefault("log_level", "warning")
    return uvicorn.Config(app, host=host, port=port, http=proto if proto is not None else "h11",
                          limit_concurrency=max_connections, timeout_keep_alive=timeout_keep_alive,
                          h11_max_incomplete_event_size=max_head, **kw)
