"""Request guards of the service: Host check, token, body size.

One pure ASGI middleware (:class:`Guard`) runs before the application on
every request, so that the checks cost a few microseconds on the hot
``/map`` path and a rejected request never reaches the handlers.

* **Host check** (DNS-rebinding protection).  A web page on another site can
  make the operator's browser send requests to ``127.0.0.1`` through a DNS
  name it controls; such requests carry that name in their ``Host`` header.
  Only loopback names (``localhost``, ``127.x.x.x``, ``[::1]``, any port) and
  the names the server was explicitly bound to are accepted; anything else
  gets 400.
* **Token.**  When a token is configured (required to bind to a non-loopback
  address), every request must carry it: ``Authorization: Bearer TOKEN`` or
  ``X-Eyetohand-Token: TOKEN``, or the ``eyetohand_token`` cookie that
  ``GET /?token=TOKEN`` sets for a browser (HttpOnly, SameSite=Strict, so
  other sites cannot make the browser send it).  Otherwise 401.
* **Origin check** (cross-site requests).  A page on another site can also
  send simple requests to ``http://127.0.0.1:PORT`` directly (then the Host
  header is a loopback name); browsers mark those with an ``Origin`` header.
  A request whose ``Origin`` is not a loopback or allowed name gets 403, so
  only the service's own page can use the API from a browser.  Programs
  (curl, the robot program) send no ``Origin`` and are not affected.
* **Cross-site reads** (Fetch Metadata).  A page on another site can make a
  browser send a plain GET with no ``Origin`` (``<img src=...>``); browsers
  mark every request with ``Sec-Fetch-Site``, and ``cross-site`` gets 403
  (except ``GET /``, the page itself, which a link may open), so no other
  site can start work on the service.
* **One of each.**  Two ``Host``, ``Origin``, ``Content-Length``, token or
  ``Sec-Fetch-Site`` headers get 400 (the checks must see the value the
  application sees).
* **Body size.**  A ``Content-Length`` over the limit gets 413 at once; a
  streamed (chunked) body is counted as it arrives and cut off with 413 as
  soon as it passes the limit.  The body is buffered (it is at most the
  limit) and replayed to the application.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from http.cookies import SimpleCookie
from typing import Any, Awaitable, Callable, Iterable
from urllib.parse import parse_qs

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]

TOKEN_COOKIE = "eyetohand_token"
TOKEN_HEADER = "x-eyetohand-token"


MIN_TOKEN = 16
_PORT_OK = frozenset("0123456789")
#: the headers the checks read, each of which a request may carry once (name as shown)
_ONCE = {b"host": "Host", b"content-length": "Content-Length", b"authorization": "Authorization",
         b"x-eyetohand-token": "X-Eyetohand-Token", b"origin": "Origin", b"sec-fetch-site": "Sec-Fetch-Site"}


def split_host(host: str) -> str:
    """The name part of a ``Host`` header value (port removed, lower case,
    IPv6 brackets kept: ``[::1]:8000`` -> ``[::1]``).  Anything after the
    closing bracket other than ``:port`` (``[::1].evil``) leaves the value
    whole, so that it matches no allowed name."""
    host = host.strip().lower()
    if host.startswith("["):
        end = host.find("]")
        if end < 0:
            return host
        rest = host[end + 1:]
        if rest == "" or (rest[0] == ":" and set(rest[1:]) <= _PORT_OK):
            return host[:end + 1]
        return host
    name, sep, port = host.rpartition(":")
    if sep and set(port) <= _PORT_OK:
        return name
    return host  # no port, or a malformed one: left whole (it will not match a loopback name)


def is_loopback_name(name: str) -> bool:
    """True for ``localhost``, ``127.0.0.0/8`` and ``[::1]`` (``name`` without port)."""
    if name in ("localhost", "localhost."):
        return True
    addr = name[1:-1] if name.startswith("[") and name.endswith("]") else name
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def is_loopback_bind(host: str) -> bool:
    """True when binding to ``host`` only exposes the server on this machine."""
    return is_loopback_name(host.strip().lower())


def host_names(host: str) -> set[str]:
    """The Host header names that address a server bound to ``host``."""
    host = host.strip().lower()
    try:
        ipaddress.IPv6Address(host)
        return {f"[{host}]"}
    except ValueError:
        return {host}


class Guard:
    """ASGI middleware: Host check, token check and body-size limit.

    Parameters
    ----------
    app : ASGI application
    token : str or None
        Required on every request when given.
    allowed_hosts : iterable of str
        Host names (without port) accepted besides the loopback names.
        ``"*"`` accepts every name (a server bound to a wildcard address;
        only allowed together with a token).
    max_body : int
        Largest accepted request body in bytes.
    """

    def __init__(self, app: Any, *, token: str | None, allowed_hosts: Iterable[str] = (),
                 max_body: int = 32 * 1024 * 1024):
        self.app = app
        if token is not None and len(token) < MIN_TOKEN:
            raise ValueError(f"the token must be at least {MIN_TOKEN} characters; got {len(token)}")
        self.token = token.encode() if token else None
        self.allowed = {h.strip().lower() for h in allowed_hosts}
        self.any_host = "*" in self.allowed
        self.max_body = int(max_body)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        found, cookie, dup = _read_headers(scope["headers"])
        if dup:       # the checks below must see the one value the application sees
            await _reply(send, 400, f"the request has more than one {dup} header")
            return
        refusal = self._refusal(scope, found)
        if refusal is not None:
            await _reply(send, *refusal)
            return
        if self.token is not None:
            ok, set_cookie = self._authorised(scope, found.get(b"authorization", b""),
                                              found.get(b"x-eyetohand-token", b""), cookie)
            if not ok:
                await _reply(send, 401, "missing or wrong token: send 'Authorization: Bearer TOKEN' or "
                             "'X-Eyetohand-Token: TOKEN' (browsers: open /?token=TOKEN once)",
                             extra=[(b"www-authenticate", b"Bearer")])
                return
            if set_cookie:
                await self._keep_token(send)
                return
        length = found.get(b"content-length")
        if length is not None:
            refusal = self._length_refusal(length)
            if refusal is not None:
                await _reply(send, *refusal)
                return
        if scope["method"] in ("GET", "HEAD", "DELETE", "OPTIONS") and length is None:
            await self.app(scope, receive, send)
            return
        await self._with_body(scope, receive, send)

    def _refusal(self, scope: Scope, found: dict[bytes, bytes]) -> tuple[int, str] | None:
        """(status, message) for a request of another Host, Origin or site; None for one that passes."""
        host = found.get(b"host", b"")
        name = split_host(host.decode("latin-1"))
        if not (is_loopback_name(name) or name in self.allowed or (self.any_host and name)):
            return 400, (f"Host header {host.decode('latin-1')!r} is not allowed: this server answers to loopback "
                         "names (localhost, 127.0.0.1, [::1]) and the address it is bound to (DNS-rebinding "
                         "protection)")
        origin = found.get(b"origin")
        if origin is not None and not self._same_site(origin.decode("latin-1"), name):
            return 403, (f"cross-origin request from {origin.decode('latin-1')!r} refused: the API serves its own "
                         "page only")
        fetch_site = found.get(b"sec-fetch-site")
        if fetch_site is not None and fetch_site.strip().lower() == b"cross-site" \
                and not (scope["path"] == "/" and scope["method"] == "GET"):   # a link to the page is fine
            return 403, "cross-site request refused (Sec-Fetch-Site: cross-site): the API serves its own page only"
        return None

    def _length_refusal(self, length: bytes) -> tuple[int, str] | None:
        try:
            n = int(length)
        except ValueError:
            return 400, "Content-Length is not a number"
        if n > self.max_body:
            return 413, f"request body of {n} bytes is over the limit of {self.max_body} bytes"
        return None

    async def _keep_token(self, send: Send) -> None:
        """The browser's first visit (``/?token=``): keep the token in a cookie and drop it from the URL."""
        assert self.token is not None
        await send({"type": "http.response.start", "status": 303, "headers": [
            (b"location", b"/"), (b"content-length", b"0"), (b"cache-control", b"no-store"),
            (b"referrer-policy", b"no-referrer"),
            (b"set-cookie", f"{TOKEN_COOKIE}={self.token.decode()}; HttpOnly; SameSite=Strict; Path=/".encode())]})
        await send({"type": "http.response.body", "body": b""})

    async def _with_body(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Buffer the body (bounded), so that a streamed body over the limit is refused before the
        application sees it, then replay it to the application."""
        chunks = []
        total = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            total += len(body)
            if total > self.max_body:
                await _reply(send, 413, f"request body is over the limit of {self.max_body} bytes")
                return
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        data = b"".join(chunks)
        sent = False

        async def replay() -> dict[str, Any]:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": data, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    def _same_site(self, origin: str, host: str) -> bool:
        """True when a browser's ``Origin`` names this server: a loopback or allowed name, or, on a
        wildcard bind, the name the request was sent to (``host``)."""
        scheme, sep, rest = origin.partition("://")
        if not sep or scheme not in ("http", "https") or "/" in rest or "@" in rest:
            return False            # "null" (sandboxed frames, file://) and anything odd
        name = split_host(rest)
        return is_loopback_name(name) or (name in self.allowed and name != "*") or (self.any_host and name == host)

    def _authorised(self, scope: Scope, auth: bytes, xtoken: bytes, cookie: bytes) -> tuple[bool, bool]:
        """(token accepted, came from ``/?token=`` and should become a cookie)."""
        assert self.token is not None
        candidates = []
        if auth[:7].lower() == b"bearer ":
            candidates.append(auth[7:].strip())
        if xtoken:
            candidates.append(xtoken.strip())
        if cookie:
            try:
                jar = SimpleCookie(cookie.decode("latin-1"))
                if TOKEN_COOKIE in jar:
                    candidates.append(jar[TOKEN_COOKIE].value.encode("latin-1"))
            except Exception:  # a malformed cookie header is just not a token
                pass
        if any(hmac.compare_digest(c, self.token) for c in candidates):
            return True, False
        if scope["path"] == "/" and scope.get("query_string"):
            q = parse_qs(scope["query_string"].decode("latin-1"))
            for t in q.get("token", []):
                if hmac.compare_digest(t.encode("latin-1"), self.token):
                    return True, True
        return False, False


def _read_headers(headers: Iterable[tuple[bytes, bytes]]) -> tuple[dict[bytes, bytes], bytes, str | None]:
    """The headers of :data:`_ONCE` the request carries, its (last) cookie header, and the name of
    one of them it carries more than once (None: none)."""
    found: dict[bytes, bytes] = {}
    cookie = b""
    dup = None
    for k, v in headers:
        if k in _ONCE:
            if dup is None and k in found:
                dup = _ONCE[k]
            found[k] = v
        elif k == b"cookie":
            cookie = v
    return found, cookie, dup


async def _reply(send: Send, status: int, message: str, extra: list[tuple[bytes, bytes]] = ()) -> None:
    body = json.dumps({"detail": message}).encode()
    await send({"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"), *extra]})
    await send({"type": "http.response.body", "body": body})
