"""The robot link: a line protocol over TCP for robot controllers (``eyetohand serve --robot-port``).

Robot controllers (URScript, ABB RAPID, a PLC) speak plain TCP sockets far
more easily than HTTP and JSON.  :class:`RobotLink` listens on its own port,
in the same process and event loop as the web service, and answers one ASCII
line per request line::

    MAP <cell-or-calibration-id> <u> <v> [<rz>]   ->  OK <x> <y> <z> <inside 0|1>
    MAPT <cell-or-calibration-id> <u> <v> [<rz>]  ->  (1,<x>,<y>,<z>,<inside>)   or (<code>,0,0,0,0)
    MAPZ / MAPZT <cell-or-calibration-id> <u> <v> <z> [<rz>]   the same at robot height z
    PING                                          ->  PONG
    AUTH <token>                                  ->  OK   (ERR and close on a wrong token)
    QUIT                                          ->  OK, then the server closes the connection
    anything else, a bad number, an unknown cell  ->  ERR <message>   (the connection stays usable)

The numbers are :meth:`Calibration.map` and :meth:`Calibration.inside` of the
calibration the key resolves to, exactly what ``POST
/api/calibrations/{id}/map`` returns for ``{"u", "v", "rz"}``, written in
fixed point with 1 nm resolution in the calibration's units (6 decimals in
mm, 9 in m; :func:`eyetohand.core.formatting.csv_decimals`, as ``eyetohand map`` writes them).  ``MAPT`` is the same answer as a bracketed,
comma-separated list, which URScript's ``socket_read_ascii_float(5)`` reads
directly.  The protocol and client examples: ``docs/robot-link.md``.

Where the calibration comes from is the caller's: ``resolve(key)`` returns
the :class:`~eyetohand.calibration.record.Calibration` for a cell name or a
calibration id and raises :class:`KeyError` (or a subclass, or another
:class:`LookupError`, whose message is used) for an unknown one.  ``fast(key)``, when given, says that ``resolve``
will answer from memory: then it runs inline on the event loop (the mapping
itself takes tens of microseconds); otherwise, and always without ``fast``,
``resolve`` runs in a small thread pool, so a slow lookup (a first read from
disk, a database) holds up only the connection that asked.  ``MAP``
requests of several connections that are ready in the same turn of the
event loop are mapped in one vectorised call per calibration
(:meth:`RobotLink.submit`; the same floats as one by one).

Limits: a line longer than :data:`MAX_LINE` bytes (without its ``\\n`` or
``\\r\\n``) is refused and the rest of it discarded; a connection that sends
no complete line for ``idle`` seconds is told so and closed; beyond
``max_connections`` open connections a new one is told so and closed.  When
a token is set (``eyetohand serve`` requires one on a non-loopback bind, as
for HTTP) the first line must be ``AUTH <token>`` (compared in constant
time); any other command before it gets ``ERR``, a wrong token ``ERR`` and
the connection is closed; a connection that has not authenticated within
``auth_window`` seconds (10) is closed whatever else it sent.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import math
import re
import socket
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Optional

import numpy as np

from ..calibration.record import Calibration
from ..core.errors import EyetohandError, MappingError
from ..core.formatting import csv_decimals

log = logging.getLogger("eyetohand.robotlink")

#: longest request line, in bytes, without its terminator
MAX_LINE = 1024
#: seconds a connection may go without sending a complete line (``--robot-idle``)
IDLE = 300.0
#: open connections at once (``--robot-max-connections``)
MAX_CONNECTIONS = 64
#: seconds a connection has to authenticate when a token is set (its other lines do not extend it)
AUTH_WINDOW = 10.0
#: threads that run ``resolve`` when it is not known to answer from memory
RESOLVE_THREADS = 4

#: ``MAPT`` status codes (the first value of its reply)
CODE_OK = 1
CODE_BAD_REQUEST = -1       # field count, a number that is not one, non-ASCII
CODE_UNKNOWN = -2           # no such cell or calibration
CODE_CANNOT_MAP = -3        # the calibration cannot be used, or cannot map this request
CODE_AUTH = -4              # AUTH <token> has not been sent
CODE_INTERNAL = -5          # a bug; the server's log has the traceback

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_COMMANDS = "MAP, MAPT, MAPZ, MAPZT, PING, AUTH or QUIT"

Resolver = Callable[[str], Calibration]
NOT_FINITE = "the pixel maps to a position that is not finite (the calibration is singular there); it cannot be mapped"
#: largest coordinate a reply carries, robot units: a reply then stays under 80 characters in any
#: unit (RAPID's string limit); a pixel far outside the calibrated area (u = 1e150 through a
#: homography, or near its horizon) maps beyond it and would get a reply hundreds of digits long
MAX_REPLY_COORDINATE = 1e9


def check_mapped(xyz: Any, units: str) -> None:
    """MappingError unless the mapped position ``xyz`` (3,) is finite and within
    :data:`MAX_REPLY_COORDINATE` in every coordinate."""
    a = np.asarray(xyz, dtype=float)
    if not np.isfinite(a).all():
        raise MappingError(NOT_FINITE)
    k = int(np.argmax(np.abs(a)))
    if abs(a[k]) > MAX_REPLY_COORDINATE:
        raise MappingError(f"the pixel maps to {'xyz'[k]} = {a[k]:.3g} {units}, beyond {MAX_REPLY_COORDINATE:g} "
                           f"{units} (far outside the calibrated area); it cannot be mapped")


class RequestError(Exception):
    """A request line the link refuses; ``code`` is its ``MAPT`` status."""

    def __init__(self, message: str, code: int = CODE_BAD_REQUEST):
        super().__init__(message)
        self.code = code


def _show(token: str) -> str:
    """A request token for an error message (quoted, at most 40 characters)."""
    # cut by its printed length: 100 NUL bytes are 400 characters of escapes (a 234-byte reply)
    shown = repr(token)
    return shown if len(shown) <= 42 else shown[:41] + "...'"


def parse_number(name: str, token: str) -> float:
    """``token`` as a finite float (decimal notation, optional exponent), else :class:`RequestError`."""
    if not _NUMBER.fullmatch(token):
        raise RequestError(f"{name} is not a number ({_show(token)}); every value must be a finite number")
    value = float(token)
    if not math.isfinite(value):
        raise RequestError(f"{name} is not finite ({_show(token)}); every value must be a finite number")
    return value


def parse_map(fields: list[str], with_z: bool = False
              ) -> tuple[str, float, float, Optional[float], Optional[float]]:
    """``[command, key, u, v, rz?]`` (``with_z``: ``[command, key, u, v, z, rz?]``) as
    (key, u, v, rz or None, z or None)."""
    names = ["u", "v", "z"] if with_z else ["u", "v"]
    if len(fields) not in (len(names) + 2, len(names) + 3):
        need = " ".join(f"<{n}>" for n in names)
        raise RequestError(f"{fields[0].upper()} takes <cell-or-calibration-id> {need} [<rz>]; got "
                           f"{len(fields) - 1} field{'s' if len(fields) != 2 else ''}")
    key = fields[1]
    vals = [parse_number(n, t) for n, t in zip(names, fields[2:])]
    rz = parse_number("rz", fields[-1]) if len(fields) == len(names) + 3 else None
    return key, vals[0], vals[1], rz, (vals[2] if with_z else None)


def map_point(cal: Calibration, u: float, v: float, rz: Optional[float], z: Optional[float] = None
              ) -> tuple[float, float, float, bool]:
    """(x, y, z, inside) of pixel (u, v) at tool angle ``rz`` and height ``z`` (None: the working
    height): :meth:`Calibration.map` and :meth:`Calibration.inside`, as ``POST
    /api/calibrations/{id}/map`` computes them."""
    xyz = cal.map((u, v), z, rz)
    check_mapped(xyz, cal.units)
    inside = bool(cal.inside(np.array([[u, v]]))[0])
    return float(xyz[0]), float(xyz[1]), float(xyz[2]), inside


def map_points(cal: Calibration, uv: np.ndarray, rz: Optional[np.ndarray], z: Optional[np.ndarray] = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) positions and (N,) inside flags of pixels ``uv`` (N, 2) at tool angles ``rz`` and
    heights ``z`` ((N,) or None each): :func:`map_point` for N points in one vectorised call (the
    same numbers; rows that are not finite are the caller's to refuse)."""
    return cal.map(uv, z, rz), cal.inside(uv)


def format_ok(cal: Calibration, x: float, y: float, z: float, inside: bool, tuple_reply: bool) -> str:
    """The reply line (without ``\\n``) of a mapped point."""
    d = csv_decimals(cal.units)
    if tuple_reply:
        return f"({CODE_OK},{x:.{d}f},{y:.{d}f},{z:.{d}f},{int(inside)})"
    return f"OK {x:.{d}f} {y:.{d}f} {z:.{d}f} {int(inside)}"


def _one_line(message: str) -> str:
    return " ".join(str(message).split()) or "error"


def _key_message(exc: LookupError, key: str) -> str:
    if type(exc).__str__ is KeyError.__str__ or not str(exc):    # a plain KeyError: its str is the key's repr
        return f"unknown cell or calibration {_show(key)}"
    return str(exc)


class RobotLink:
    """The robot link's TCP server (asyncio streams).

    Parameters
    ----------
    resolve : callable ``(key: str) -> Calibration``
        A cell name or calibration id to its calibration; :class:`KeyError` for an unknown key.
    fast : callable ``(key: str) -> bool``, optional
        True when ``resolve(key)`` answers from memory (then it runs inline on the event loop);
        without it every ``resolve`` runs in a worker thread.
    token : str, optional
        When given, a connection must send ``AUTH <token>`` before anything else.
    idle : float
        Seconds a connection may go without sending a complete line; then it is closed.
    max_connections : int
        Open connections at once; a connection beyond is told so and closed.
    max_line : int
        Longest request line in bytes (without its terminator).
    auth_window : float
        With a token: seconds from connecting to a successful ``AUTH`` (at most ``idle``); other
        lines before it do not extend it, so that unauthenticated clients cannot hold connections.
    """

    def __init__(self, resolve: Resolver, *, fast: Optional[Callable[[str], bool]] = None,
                 token: Optional[str] = None, idle: float = IDLE, max_connections: int = MAX_CONNECTIONS,
                 max_line: int = MAX_LINE, auth_window: float = AUTH_WINDOW):
        if idle <= 0:
            raise ValueError(f"idle must be positive; got {idle}")
        if max_connections < 1:
            raise ValueError(f"max_connections must be at least 1; got {max_connections}")
        self.resolve = resolve
        self.fast = fast
        self.token = token.encode() if token else None
        self.idle = float(idle)
        self.max_connections = int(max_connections)
        self.max_line = int(max_line)
        self.auth_window = min(float(auth_window), self.idle)
        self.server: Optional[asyncio.base_events.Server] = None
        self.executor: Optional[ThreadPoolExecutor] = None
        self.tasks: set[asyncio.Task] = set()
        # MAP requests that arrived in the same turn of the event loop, mapped together (_flush)
        self.pending: list[tuple[Calibration, float, float, Optional[float], Optional[float], asyncio.Future]] = []
        self.flush_scheduled = False

    # ----------------------------------------------------------------- lifetime
    async def start(self, host: str, port: int) -> "RobotLink":
        """Listen on ``host:port`` (port 0: a free port, see :attr:`port`).  Raises OSError when the
        address cannot be bound."""
        self.executor = ThreadPoolExecutor(RESOLVE_THREADS, thread_name_prefix="eyetohand-robotlink")
        try:
            self.server = await asyncio.start_server(self._accept, host, port)
        except BaseException:
            self.executor.shutdown(wait=False)
            self.executor = None
            raise
        return self

    @property
    def port(self) -> int:
        """The port listened on (the first socket's)."""
        assert self.server is not None and self.server.sockets
        return self.server.sockets[0].getsockname()[1]

    @property
    def connections(self) -> int:
        """Connections open now."""
        return len(self.tasks)

    async def close(self) -> None:
        """Stop listening, close every connection and wait for their handlers to end."""
        if self.server is not None:
            self.server.close()
        for t in list(self.tasks):
            t.cancel()
        if self.tasks:
            await asyncio.gather(*self.tasks, return_exceptions=True)
        if self.server is not None:
            await self.server.wait_closed()      # (since Python 3.12 it waits for the connections too)
        if self.executor is not None:
            self.executor.shutdown(wait=False, cancel_futures=True)
            self.executor = None

    # ----------------------------------------------------------------- one connection
    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self.tasks) >= self.max_connections:
            try:
                writer.write(f"ERR the robot link is at its limit of {self.max_connections} connections; "
                             "try again later\n".encode())
                writer.close()
            except OSError:
                pass
            return
        task = asyncio.current_task()
        assert task is not None
        self.tasks.add(task)
        try:
            await self._serve(reader, writer)
        except (OSError, asyncio.IncompleteReadError):
            pass                                   # the client went away
        except asyncio.CancelledError:
            pass                                   # the service is stopping
        finally:
            self.tasks.discard(task)
            try:
                writer.close()
            except OSError:
                pass

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)   # one short reply per request
            except (OSError, AttributeError):
                pass
        loop = asyncio.get_running_loop()
        authed = self.token is None
        buf = bytearray()
        discarding = False          # inside the rest of a refused long line
        try:
            async with asyncio.timeout(self.idle if authed else self.auth_window) as deadline:
                while True:
                    nl = buf.find(b"\n")
                    if nl < 0:
                        if not discarding and len(buf) > self.max_line + 1:   # +1: a "\r" before "\n"
                            writer.write(f"ERR line longer than {self.max_line} bytes\n".encode())
                            buf.clear()
                            discarding = True
                        chunk = await reader.read(65536)
                        if not chunk:
                            return                 # end of stream: a partial line is dropped
                        if discarding:
                            end = chunk.find(b"\n")
                            if end < 0:
                                continue
                            chunk = chunk[end + 1:]
                            discarding = False
                            if authed:
                                deadline.reschedule(loop.time() + self.idle)
                        buf += chunk
                        continue
                    raw = bytes(buf[:nl])
                    del buf[:nl + 1]
                    if raw.endswith(b"\r"):
                        raw = raw[:-1]
                    reply, close, authed = await self._answer(raw, authed)
                    if authed:
                        deadline.reschedule(loop.time() + self.idle)
                    writer.write(reply.encode() + b"\n")
                    if close:
                        await writer.drain()
                        return
                    if b"\n" not in buf:           # pipelined requests: one flush for the batch
                        await writer.drain()
        except TimeoutError:
            if authed:
                writer.write(f"ERR no request for {self.idle:g} s; closing the connection\n".encode())
            else:
                writer.write(f"ERR no AUTH within {self.auth_window:g} s; closing the connection\n".encode())
            try:
                await asyncio.wait_for(writer.drain(), 1.0)
            except (OSError, TimeoutError):
                pass

    async def _answer(self, raw: bytes, authed: bool) -> tuple[str, bool, bool]:
        """(reply line, close the connection after it, authenticated) for one request line."""
        if len(raw) > self.max_line:
            return f"ERR line longer than {self.max_line} bytes", False, authed
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return "ERR the line is not ASCII text", False, authed
        fields = line.split()
        if not fields:
            return f"ERR empty line; send {_COMMANDS}", False, authed
        cmd = fields[0].upper()
        if cmd == "AUTH":
            if len(fields) != 2:
                return "ERR AUTH takes one field, the token", self.token is not None and not authed, authed
            if self.token is None:
                return "OK", False, True
            if hmac.compare_digest(fields[1].encode(), self.token):
                return "OK", False, True
            return "ERR wrong token; closing the connection", True, False
        if cmd == "QUIT":
            return "OK", True, authed
        tuple_reply = cmd in ("MAPT", "MAPZT")
        if not authed:
            if tuple_reply:
                return f"({CODE_AUTH},0,0,0,0)", False, authed
            return "ERR send AUTH <token> first", False, authed
        if cmd == "PING":
            return ("PONG", False, authed) if len(fields) == 1 else ("ERR PING takes no fields", False, authed)
        if cmd not in ("MAP", "MAPT", "MAPZ", "MAPZT"):
            return f"ERR unknown command {_show(fields[0])}; send {_COMMANDS}", False, authed
        try:
            key, u, v, rz, z_in = parse_map(fields, with_z=cmd.startswith("MAPZ"))
            cal = await self._resolve(key)
            x, y, z, inside = await self.submit(cal, u, v, rz, z_in)
            return format_ok(cal, x, y, z, inside, tuple_reply), False, authed
        except RequestError as exc:
            return self._error(str(exc), exc.code, tuple_reply), False, authed
        except LookupError as exc:               # KeyError and the resolver's own lookup errors
            return self._error(_key_message(exc, fields[1]), CODE_UNKNOWN, tuple_reply), False, authed
        except EyetohandError as exc:
            return self._error(str(exc), CODE_CANNOT_MAP, tuple_reply), False, authed
        except OSError as exc:                   # the store could not be read (as HTTP's 503)
            return self._error(f"the calibration store cannot be used ({exc.strerror or exc})", CODE_CANNOT_MAP,
                               tuple_reply), False, authed
        except asyncio.CancelledError:
            raise
        except Exception as exc:   # a bug: still a one-line answer, and the connection stays usable
            log.exception("robot link: %s failed", cmd)
            return self._error(f"internal error ({type(exc).__name__})", CODE_INTERNAL, tuple_reply), False, authed

    @staticmethod
    def _error(message: str, code: int, tuple_reply: bool) -> str:
        if tuple_reply:
            return f"({code},0,0,0,0)"
        return f"ERR {_one_line(message)}"

    def submit(self, cal: Calibration, u: float, v: float, rz: Optional[float], z: Optional[float] = None
               ) -> asyncio.Future:
        """(x, y, z, inside), as :func:`map_point`.  Requests of several connections that are ready
        in the same turn of the event loop are mapped in one vectorised call per calibration
        (:meth:`_flush`, scheduled with ``call_soon``): with 8 busy clients that is up to 8 points
        for about the cost of one (``Calibration.map`` and ``inside`` cost tens of microseconds per
        call, nearly all of it per call, not per point)."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self.pending.append((cal, u, v, rz, z, fut))
        if not self.flush_scheduled:
            self.flush_scheduled = True
            loop.call_soon(self._flush)
        return fut

    def _flush(self) -> None:
        self.flush_scheduled = False
        batch, self.pending = self.pending, []
        groups: dict[tuple[int, bool, bool], list] = {}
        for item in batch:
            if not item[5].done():               # (a connection closed meanwhile)
                groups.setdefault((id(item[0]), item[3] is None, item[4] is None), []).append(item)
        for items in groups.values():
            if len(items) > 1:
                cal = items[0][0]
                uv = np.array([(it[1], it[2]) for it in items])
                rz = None if items[0][3] is None else np.array([it[3] for it in items])
                z = None if items[0][4] is None else np.array([it[4] for it in items])
                try:
                    xyz, inside = map_points(cal, uv, rz, z)
                except Exception:                # one request's fault (an angle refused): one by one
                    pass
                else:
                    for it, row, flag in zip(items, xyz.tolist(), inside.tolist()):
                        try:
                            check_mapped(row, cal.units)
                        except MappingError as exc:
                            it[5].set_exception(exc)
                        else:
                            it[5].set_result((row[0], row[1], row[2], bool(flag)))
                    continue
            for it in items:
                try:
                    it[5].set_result(map_point(it[0], it[1], it[2], it[3], it[4]))
                except Exception as exc:
                    it[5].set_exception(exc)

    async def _resolve(self, key: str) -> Calibration:
        if self.fast is not None and self.fast(key):
            return self.resolve(key)
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, self.resolve, key)


def registry_link(registry: Any, **kw: Any) -> RobotLink:
    """The link of ``eyetohand serve``: a key is a cell name (its active calibration) or a
    calibration id of ``registry`` (:class:`eyetohand.registry.Registry`), looked up inline when
    the registry has it in memory and fresh, else in the link's worker threads (a database
    query).  ``kw``: :class:`RobotLink`'s options."""

    def in_memory(key: str) -> bool:
        cid = registry.fresh_active(key)
        return registry.cached(key if cid is None else cid)

    return RobotLink(registry.resolve, fast=in_memory, **kw)
