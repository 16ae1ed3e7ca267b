"""``eyetohand serve [--host 127.0.0.1] [--port 8000] [--data-dir DIR] [--db URL] [--token TOKEN] [--robot-port PORT] [limits...]``

The limits and their defaults: docs/service.md, "Limits"; the robot link: docs/robot-link.md."""

from __future__ import annotations

import argparse
import os
import re

from ..core.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve", help="run the web interface and the mapping service",
        description="Serve the calibration web page at / and the JSON API at /api (OpenAPI schema at /openapi.json). "
                    "Binds to loopback only unless --host says otherwise, which then requires --token.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: %(default)s, this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default: %(default)s)")
    p.add_argument("--data-dir", default=None,
                   help="data folder: the SQLite registry (unless --db) and the calibration files of earlier "
                        "versions, imported on the first start (default: the user data folder, eyetohand/calibrations)")
    p.add_argument("--db", default=None, metavar="URL",
                   help="registry database: sqlite:///FILE or postgresql+psycopg://USER@HOST/DB (default: "
                        "$EYETOHAND_DB, else registry.sqlite3 in --data-dir); several instances may share one")
    p.add_argument("--cache-ttl", type=float, default=1.0, metavar="S",
                   help="seconds a cached calibration and a cell's active id are trusted before one query "
                        "re-reads them: another instance's changes show within this time (default: %(default)s)")
    p.add_argument("--token", default=None,
                   help="require this token on every request (Authorization: Bearer TOKEN or X-Eyetohand-Token); "
                        "required with a non-loopback --host; default from $EYETOHAND_TOKEN")
    p.add_argument("--max-body", type=int, default=None, metavar="BYTES",
                   help="largest request body accepted (default: 32 MiB); larger gets 413")
    p.add_argument("--jobs", type=int, default=2, help="calibration jobs run at once (default: %(default)s)")
    p.add_argument("--max-pending", type=int, default=8, metavar="N",
                   help="fits queued or running at once, jobs and synchronous calibrations together; more get 429 "
                        "(default: %(default)s)")
    p.add_argument("--max-head", type=int, default=None, metavar="BYTES",
                   help="largest request line plus headers (default: 64 KiB); larger gets 431")
    p.add_argument("--timeout-request", type=float, default=None, metavar="S",
                   help="seconds a request (head and body) may take to arrive, and a new connection to send its "
                        "first byte (default: 15); then 408 and the connection is closed")
    p.add_argument("--timeout-keep-alive", type=int, default=None, metavar="S",
                   help="seconds an idle keep-alive connection stays open (default: 5)")
    p.add_argument("--max-connections", type=int, default=None, metavar="N",
                   help="open connections (and requests in progress) at once (default: 200); more get 503")
    p.add_argument("--robot-port", type=int, default=None, metavar="PORT",
                   help="also listen on this TCP port for the robot link, a line protocol for robot controllers "
                        "(MAP <cell-or-id> <u> <v> [<rz>]; docs/robot-link.md), on the same --host and with the "
                        "same token rule")
    p.add_argument("--robot-idle", type=float, default=None, metavar="S",
                   help="seconds a robot-link connection may go without sending a complete line before it is "
                        "closed (default: 300)")
    p.add_argument("--robot-max-connections", type=int, default=None, metavar="N",
                   help="robot-link connections open at once; more are told so and closed (default: 64)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # the service (FastAPI, uvicorn, SQLAlchemy) is imported for `serve` only
    from sqlalchemy.exc import SQLAlchemyError

    from ..registry import RegistryError, default_data_dir
    from ..service import robotlink, server
    from ..service.app import create_app

    if not 0 < args.port < 65536:
        raise InputError(f"--port must be 1-65535; got {args.port}")
    app_options = _app_options(args)
    limits = _connection_limits(args)
    token, allowed = _access(args)
    robot = _robot_options(args)
    if args.data_dir is not None and os.path.exists(args.data_dir) and not os.path.isdir(args.data_dir):
        raise InputError(f"--data-dir {args.data_dir}: exists and is not a folder")
    if not 0 <= args.cache_ttl <= 3600:
        raise InputError(f"--cache-ttl must be 0 to 3600 seconds; got {args.cache_ttl:g}")
    try:
        app = create_app(args.data_dir or default_data_dir(), token=token, allowed_hosts=tuple(allowed), db=args.db,
                         cache_ttl=args.cache_ttl, **app_options)
    except SQLAlchemyError as exc:
        raise RegistryError(f"cannot open the registry: {str(getattr(exc, 'orig', exc)).strip()}") from None
    shown = f"[{args.host}]" if ":" in args.host else args.host
    link = None if robot is None else robotlink.registry_link(app.state.registry, token=token, **robot)
    robot_url = f", robot link tcp://{shown}:{args.robot_port}" if link is not None else ""
    banner = (f"eyetohand serve: http://{shown}:{args.port}/{robot_url}  (registry {app.state.registry.shown_url}"
              f"{'; token required' if token else ''})")
    config = server.server_config(app, args.host, args.port, log_level="warning", access_log=False,
                                  timeout_graceful_shutdown=3, **limits)
    try:
        started = server.serve(config, link, args.robot_port, started=lambda: print(banner, flush=True))
    except server.LinkPortError as exc:
        raise InputError(f"--robot-port {args.robot_port}: cannot listen on {args.host} ({exc})") from None
    return 0 if started else 1          # 1: uvicorn could not start (port in use, ...); it said why


def _app_options(args: argparse.Namespace) -> dict[str, int]:
    """create_app's body and fit limits from --max-body, --jobs and --max-pending."""
    from ..service.app import DEFAULT_MAX_BODY

    max_body = DEFAULT_MAX_BODY if args.max_body is None else args.max_body
    if max_body < 1024:
        raise InputError(f"--max-body must be at least 1024 bytes; got {max_body}")
    if args.jobs < 1:
        raise InputError(f"--jobs must be at least 1; got {args.jobs}")
    if args.max_pending < args.jobs:
        raise InputError(f"--max-pending must be at least --jobs ({args.jobs}); got {args.max_pending}")
    return {"max_body": max_body, "max_jobs": args.jobs, "max_pending": args.max_pending}


def _connection_limits(args: argparse.Namespace) -> dict[str, float]:
    """server_config's limits from --max-head, --timeout-request, --timeout-keep-alive and --max-connections."""
    from ..service import server

    max_head = server.MAX_HEAD if args.max_head is None else args.max_head
    if max_head < 1024:
        raise InputError(f"--max-head must be at least 1024 bytes; got {max_head}")
    timeout_request = server.TIMEOUT_REQUEST if args.timeout_request is None else args.timeout_request
    if not 0.1 <= timeout_request <= 3600:
        raise InputError(f"--timeout-request must be 0.1 to 3600 seconds; got {timeout_request:g}")
    keep_alive = server.TIMEOUT_KEEP_ALIVE if args.timeout_keep_alive is None else args.timeout_keep_alive
    if not 1 <= keep_alive <= 3600:
        raise InputError(f"--timeout-keep-alive must be 1 to 3600 seconds; got {keep_alive}")
    max_connections = server.MAX_CONNECTIONS if args.max_connections is None else args.max_connections
    if max_connections < 2:
        raise InputError(f"--max-connections must be at least 2; got {max_connections}")
    return {"max_head": max_head, "timeout_request": timeout_request, "timeout_keep_alive": keep_alive,
            "max_connections": max_connections}


def _access(args: argparse.Namespace) -> tuple[str | None, set[str]]:
    """The token (--token or $EYETOHAND_TOKEN) and the Host names accepted besides loopback ones;
    a non-loopback --host needs a token."""
    from ..service.security import MIN_TOKEN, host_names, is_loopback_bind

    token = args.token or os.environ.get("EYETOHAND_TOKEN") or None
    if token is not None and not re.fullmatch(r"[A-Za-z0-9._~+/=-]+", token):
        raise InputError("--token may hold letters, digits and . _ ~ + / = - only (it travels in a header and a cookie)")
    if token is not None and len(token) < MIN_TOKEN:
        raise InputError(f"--token must be at least {MIN_TOKEN} characters")
    if is_loopback_bind(args.host):
        return token, set()
    if not token:
        raise InputError(
            f"--host {args.host} exposes the service beyond this machine; give --token TOKEN "
            "(or set EYETOHAND_TOKEN) so that every request must carry it")
    if args.host in ("0.0.0.0", "::", ""):
        return token, {"*"}          # every address of the machine; the token guards it
    return token, host_names(args.host)


def _robot_options(args: argparse.Namespace) -> dict[str, float] | None:
    """The robot link's idle time and connection limit (None: no --robot-port)."""
    from ..service import robotlink

    if args.robot_port is None:
        if args.robot_idle is not None or args.robot_max_connections is not None:
            raise InputError("--robot-idle and --robot-max-connections need --robot-port PORT")
        return None
    idle = robotlink.IDLE if args.robot_idle is None else args.robot_idle
    max_connections = robotlink.MAX_CONNECTIONS if args.robot_max_connections is None else args.robot_max_connections
    if not 0 < args.robot_port < 65536:
        raise InputError(f"--robot-port must be 1-65535; got {args.robot_port}")
    if args.robot_port == args.port:
        raise InputError(f"--robot-port must differ from --port ({args.port})")
    if not 0.1 <= idle <= 86400:     # also refuses nan
        raise InputError(f"--robot-idle must be 0.1 to 86400 seconds; got {idle:g}")
    if max_connections < 1:
        raise InputError(f"--robot-max-connections must be at least 1; got {max_connections}")
    return {"idle": idle, "max_connections": max_connections}
