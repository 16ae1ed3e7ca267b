"""Running the service on uvicorn with limits on what a connection may hold.

uvicorn's own settings cover the connection count (``limit_concurrency``:
503 beyond it) and the idle time between two requests of a keep-alive
connection (``timeout_keep_alive``).  Its parsers have no read timeout, and
httptools, the fast one, no head limit either: a client could send a 50 MB
header or keep a half-sent request open for ever.  None of that is visible
to an ASGI middleware, which is only called once a request head is complete,
so :class:`LimitedHTTP` sits one level lower, between the socket and
uvicorn's httptools protocol, and watches the bytes with its own httptools
parser:

* a request head (request line and headers) over ``max_head`` bytes gets 431;
* a request (head and body) must arrive within ``timeout_request`` seconds of
  its first byte, and a new connection must send its first byte within the
  same time, else 408 (the connection is closed);
* a request target that is not a path (``/...``, or ``*`` for OPTIONS) gets 400
  (``GET http://evil.example/ HTTP/1.1``, whose target host a Host check of
  the header would not see), and so does a request httptools cannot parse;
* at ``max_connections`` open connections, 503 in JSON, closing the
  connection, which frees its place (uvicorn's ``limit_concurrency`` is set to
  the same number: it also counts requests still running for a client that
  has gone, and answers those 503 in plain text).

Answers are JSON (``{"detail": ...}``) and close the connection.  A request
whose answer has begun is not answered again: the connection is only closed.

What it relies on: uvicorn's ``Config(http=...)``, which takes an
:class:`asyncio.Protocol` class, here one that holds the protocol uvicorn's
``--http httptools`` names (created with the arguments uvicorn passes, which
it does not read) and talks to it only through the :class:`asyncio.Protocol`
and :class:`asyncio.Transport` interfaces; httptools' parser; asyncio's
timers.  No private name or method of uvicorn is used, and
``tests/service/test_service_limits.py`` runs the limit tests against the oldest
and the newest uvicorn that ``pyproject.toml`` allows.

:func:`server_config` builds the :class:`uvicorn.Config` that ``eyetohand
serve`` (and the tests) run; :func:`event_loop_factory` the event loop it runs
in (uvloop when installed, as uvicorn's ``loop="auto"``).
"""

from __future__ import annotations

import asyncio
import json
import os
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any, Callable, ClassVar, Optional

import httptools
import uvicorn
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from .robotlink import RobotLink

#: defaults of ``eyetohand serve`` (docs/service.md, "Limits")
MAX_HEAD = 64 * 1024
TIMEOUT_REQUEST = 15.0
TIMEOUT_KEEP_ALIVE = 5
MAX_CONNECTIONS = 200

#: bytes of a request line besides its target: method, two spaces, "HTTP/1.1", CRLF (at most)
_LINE_OVERHEAD = 24


@dataclass(eq=False)
class Limits:
    """The limits of one server, and the connections it has open now (shared by them)."""

    max_head: int = MAX_HEAD
    timeout_request: float = TIMEOUT_REQUEST
    max_connections: int = MAX_CONNECTIONS
    open: set["LimitedHTTP"] = field(default_factory=set, repr=False)


class _Refused(Exception):
    """Raised inside a parser callback to stop parsing; the answer is in ``LimitedHTTP.refusal``."""


class _Transport:
    """The transport uvicorn's protocol writes to: the connection's own, which notes that an answer
    has begun, and drops what is written after a refusal."""

    __slots__ = ("_transport", "_guard")

    def __init__(self, transport: asyncio.Transport, guard: "LimitedHTTP"):
        self._transport = transport
        self._guard = guard

    def write(self, data: bytes) -> None:
        guard = self._guard
        if guard.refused:
            return
        if not guard.answered and not data.startswith(b"HTTP/1.1 100 "):   # "100 Continue" is no answer
            guard.answered = True
        self._transport.write(data)

    def writelines(self, lines: Any) -> None:
        self.write(b"".join(lines))

    def is_closing(self) -> bool:
        return self._guard.refused or self._transport.is_closing()

    def set_protocol(self, protocol: asyncio.BaseProtocol) -> None:   # an upgrade: the guard steps out
        self._guard.limits.open.discard(self._guard)
        self._transport.set_protocol(protocol)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class LimitedHTTP(asyncio.Protocol):
    """One connection: uvicorn's httptools protocol behind a parser of the same kind that applies
    :class:`Limits` (class attributes, set by :func:`protocol_class`)."""

    limits: ClassVar[Limits] = Limits()
    inner_class: ClassVar[type[asyncio.Protocol]] = HttpToolsProtocol

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.inner = self.inner_class(*args, **kwargs)    # uvicorn's arguments, passed on unread
        self.parser = httptools.HttpRequestParser(self)
        self.transport: Optional[asyncio.Transport] = None
        self.timer: Optional[asyncio.TimerHandle] = None
        self.head_open = False      # inside a request head
        self.head_bytes = 0         # bytes received since the head began (whole reads)
        self.head_len = 0           # the head's size as parsed: target, names and values
        self.url = b""
        self.answered = False       # uvicorn has written (part of) an answer since this request began
        self.refused = False
        self.refusal: Optional[tuple[int, str]] = None
        self.upgraded = False

    # ----------------------------------------------------------------- asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport                         # type: ignore[assignment]
        self.limits.open.add(self)
        self._arm()                                        # the first byte must come in time too
        self.inner.connection_made(_Transport(transport, self))   # type: ignore[arg-type]

    def connection_lost(self, exc: Optional[Exception]) -> None:
        self._disarm()
        self.limits.open.discard(self)
        self.inner.connection_lost(exc)

    def eof_received(self) -> Optional[bool]:
        return self.inner.eof_received()

    def pause_writing(self) -> None:
        self.inner.pause_writing()

    def resume_writing(self) -> None:
        self.inner.resume_writing()

    def data_received(self, data: bytes) -> None:
        if self.refused:
            return
        if not self.upgraded:
            try:
                self.parser.feed_data(data)
            except httptools.HttpParserUpgrade:
                # uvicorn (ws="none") answers it as a plain request; the connection is of no
                # further use, so it must close within the request time
                self.upgraded = True
                self._arm()
            except httptools.HttpParserError:
                self._refuse(*(self.refusal or (400, "invalid HTTP request")))
                return
            if self.head_open:
                self.head_bytes += len(data)
                if self.head_bytes > self.limits.max_head:
                    self._refuse(431, f"the request head is over the limit of {self.limits.max_head} bytes")
                    return
        self.inner.data_received(data)

    # ----------------------------------------------------------------- httptools callbacks
    def on_message_begin(self) -> None:
        self._arm()
        self.head_open, self.head_bytes, self.head_len, self.url = True, 0, 0, b""
        self.answered = False

    def on_url(self, url: bytes) -> None:
        self.url += url

    def on_header(self, name: bytes, value: bytes) -> None:
        self.head_len += len(name) + len(value) + 4        # ": " and CRLF

    def on_headers_complete(self) -> None:
        self.head_open = False
        limits = self.limits
        if len(self.url) + self.head_len + _LINE_OVERHEAD > limits.max_head:
            self.refusal = (431, f"the request head is over the limit of {limits.max_head} bytes")
        elif not (self.url.startswith(b"/") or self.url == b"*"):
            self.refusal = (400, "the request target must be a path (/...); absolute-form and "
                                 "authority-form targets are refused")
        elif len(limits.open) >= limits.max_connections:
            self.refusal = (503, f"the server is at its limit of {limits.max_connections} connections or "
                                 "requests in progress; try again")
        if self.refusal is not None:
            raise _Refused()

    def on_message_complete(self) -> None:
        self._disarm()

    # ----------------------------------------------------------------- the request timer
    def _arm(self) -> None:
        if self.timer is None:
            self.timer = asyncio.get_running_loop().call_later(self.limits.timeout_request, self._timed_out)

    def _disarm(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None

    def _timed_out(self) -> None:
        self.timer = None
        self._refuse(408, f"the request did not arrive within {self.limits.timeout_request:g} s")

    def _refuse(self, status: int, message: str) -> None:
        """Answer ``status`` in JSON unless an answer to this request has begun, and close."""
        self._disarm()
        transport = self.transport
        if self.refused or transport is None or transport.is_closing():
            return
        self.refused = True                                # uvicorn's later writes are dropped
        if not self.answered:
            body = json.dumps({"detail": message}).encode()
            transport.write(b"HTTP/1.1 %d %s\r\ncontent-type: application/json\r\ncontent-length: %d\r\n"
                            b"connection: close\r\n\r\n%s"
                            % (status, HTTPStatus(status).phrase.encode(), len(body), body))
        transport.close()                                  # uvicorn's protocol hears of it in connection_lost


def protocol_class(max_head: int = MAX_HEAD, timeout_request: float = TIMEOUT_REQUEST,
                   max_connections: int = MAX_CONNECTIONS) -> type[LimitedHTTP]:
    """A :class:`LimitedHTTP` class with these limits (one per server: it counts its connections)."""
    limits = Limits(int(max_head), float(timeout_request), int(max_connections))
    return type("LimitedHTTP", (LimitedHTTP,), {"limits": limits})


def server_config(app: Any, host: str = "127.0.0.1", port: int = 8000, *, max_head: int = MAX_HEAD,
                  timeout_request: float = TIMEOUT_REQUEST, timeout_keep_alive: int = TIMEOUT_KEEP_ALIVE,
                  max_connections: int = MAX_CONNECTIONS, **kw: Any) -> uvicorn.Config:
    """The :class:`uvicorn.Config` of ``eyetohand serve``: the limits above, uvicorn's
    ``limit_concurrency`` (503 beyond) and ``timeout_keep_alive``, and no WebSocket upgrade (the
    service has no WebSocket route).  ``.http.limits`` are the limits."""
    kw.setdefault("log_level", "warning")
    return uvicorn.Config(app, host=host, port=port, http=protocol_class(max_head, timeout_request, max_connections),
                          ws="none", limit_concurrency=max_connections, timeout_keep_alive=timeout_keep_alive, **kw)


class LinkPortError(OSError):
    """The robot link's port cannot be listened on (the message says why); nothing was started."""


def serve(config: uvicorn.Config, link: Optional[RobotLink] = None, link_port: int = 0,
          started: Optional[Callable[[], None]] = None) -> bool:
    """Run uvicorn with ``config`` until it stops (a signal, or its startup failing), and ``link``
    on ``link_port`` of the same host beside it, in the same event loop (one process, one
    registry); ``started`` is called once the link listens, before uvicorn binds.  True when
    uvicorn started (else it has logged why).  :class:`LinkPortError` when the link's port
    cannot be bound."""
    server = uvicorn.Server(config)

    async def main() -> None:
        if link is not None:
            try:
                await link.start(config.host, link_port)
            except OSError as exc:
                raise LinkPortError(os.strerror(exc.errno) if exc.errno else str(exc)) from None
        try:
            if started is not None:
                started()
            await server.serve()
        finally:
            if link is not None:
                await link.close()

    with asyncio.Runner(loop_factory=event_loop_factory()) as runner:
        runner.run(main())
    return server.started


def event_loop_factory() -> Optional[Callable[[], asyncio.AbstractEventLoop]]:
    """The event loop the service runs in: uvloop's when it is installed (what uvicorn's
    ``loop="auto"`` picks), else asyncio's default (None)."""
    try:
        import uvloop
    except ImportError:     # pragma: no cover - a dependency except on Windows
        return None
    return uvloop.new_event_loop
