"""``eyetohand serve [--host 127.0.0.1] [--port 8000] [--data-dir DIR] [--db URL] [--token TOKEN] [--robot-port PORT] [limits...]``

The limits and their defaults: docs/service.md, "Limits"; the robot link: docs/robot-link.md."""

from __future__ import annotations

import asyncio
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
    from ..service.app import DEFAULT_MAX_BODY, create_app
    from ..service import server as limits
    from ..service.security import MIN_TOKEN, host_names, is_loopback_bind
    from ..registry import default_data_dir
    from ..service import robotlink

    token = args.token or os.environ.get("EYETOHAND_TOKEN") or None
    if not 0 < args.port < 65536:
        raise InputError(f"--port must be 1-65535; got {args.port}")
    max_body = DEFAULT_MAX_BODY if args.max_body is None else args.max_body
    if max_body < 1024:
        raise InputError(f"--max-body must be at least 1024 bytes; got {max_body}")
    if args.jobs < 1:
        raise InputError(f"--jobs must be at least 1; got {args.jobs}")
    if args.max_pending < args.jobs:
        raise InputError(f"--max-pending must be at least --jobs ({args.jobs}); got {args.max_pending}")
    max_head = limits.MAX_HEAD if args.max_head is None else args.max_head
    if max_head < 1024:
        raise InputError(f"--max-head must be at least 1024 bytes; got {max_head}")
    timeout_request = limits.TIMEOUT_REQUEST if args.timeout_request is None else args.timeout_request
    if not 0.1 <= timeout_request <= 3600:
        raise InputError(f"--timeout-request must be 0.1 to 3600 seconds; got {timeout_request:g}")
    keep_alive = limits.TIMEOUT_KEEP_ALIVE if args.timeout_keep_alive is None else args.timeout_keep_alive
    if not 1 <= keep_alive <= 3600:
        raise InputError(f"--timeout-keep-alive must be 1 to 3600 seconds; got {keep_alive}")
    max_connections = limits.MAX_CONNECTIONS if args.max_connections is None else args.max_connections
    if max_connections < 2:
        raise InputError(f"--max-connections must be at least 2; got {max_connections}")
    if token is not None and not re.fullmatch(r"[A-Za-z0-9._~+/=-]+", token):
        raise InputError("--token may hold letters, digits and . _ ~ + / = - only (it travels in a header and a cookie)")
    if token is not None and len(token) < MIN_TOKEN:
        raise InputError(f"--token must be at least {MIN_TOKEN} characters")
    allowed: set[str] = set()
    if not is_loopback_bind(args.host):
        if not token:
            raise InputError(
                f"--host {args.host} exposes the service beyond this machine; give --token TOKEN "
                "(or set EYETOHAND_TOKEN) so that every request must carry it")
        if args.host in ("0.0.0.0", "::", ""):
            allowed.add("*")  # every address of the machine; the token guards it
        else:
            allowed |= host_names(args.host)
    robot_idle = robotlink.IDLE if args.robot_idle is None else args.robot_idle
    robot_max = robotlink.MAX_CONNECTIONS if args.robot_max_connections is None else args.robot_max_connections
    if args.robot_port is None:
        if args.robot_idle is not None or args.robot_max_connections is not None:
            raise InputError("--robot-idle and --robot-max-connections need --robot-port PORT")
    else:
        if not 0 < args.robot_port < 65536:
            raise InputError(f"--robot-port must be 1-65535; got {args.robot_port}")
        if args.robot_port == args.port:
            raise InputError(f"--robot-port must differ from --port ({args.port})")
        if not 0.1 <= robot_idle <= 86400:     # also refuses nan
            raise InputError(f"--robot-idle must be 0.1 to 86400 seconds; got {robot_idle:g}")
        if robot_max < 1:
            raise InputError(f"--robot-max-connections must be at least 1; got {robot_max}")
    if args.data_dir is not None and os.path.exists(args.data_dir) and not os.path.isdir(args.data_dir):
        raise InputError(f"--data-dir {args.data_dir}: exists and is not a folder")
    if not 0 <= args.cache_ttl <= 3600:
        raise InputError(f"--cache-ttl must be 0 to 3600 seconds; got {args.cache_ttl:g}")
    import uvicorn
    from sqlalchemy.exc import SQLAlchemyError

    from ..registry import RegistryError
    data_dir = args.data_dir or default_data_dir()
    try:
        app = create_app(data_dir, token=token, allowed_hosts=tuple(allowed), max_body=max_body, max_jobs=args.jobs,
                         max_pending=args.max_pending, db=args.db, cache_ttl=args.cache_ttl)
    except SQLAlchemyError as exc:
        raise RegistryError(f"cannot open the registry: {str(getattr(exc, 'orig', exc)).strip()}") from None
    shown = f"[{args.host}]" if ":" in args.host else args.host
    robot = f", robot link tcp://{shown}:{args.robot_port}" if args.robot_port is not None else ""
    banner = (f"eyetohand serve: http://{shown}:{args.port}/{robot}  (registry {app.state.registry.shown_url}"
              f"{'; token required' if token else ''})")
    config = limits.server_config(app, args.host, args.port, max_head=max_head, timeout_request=timeout_request,
                                  timeout_keep_alive=keep_alive, max_connections=max_connections,
                                  log_level="warning", access_log=False, timeout_graceful_shutdown=3)
    server = uvicorn.Server(config)
    if args.robot_port is None:
        print(banner, flush=True)
        server.run()
        return 0 if server.started else 1      # 1: uvicorn could not start (port in use, ...); it said why
    # the robot link runs in uvicorn's event loop, beside it: one process, one registry.  A key is a
    # cell name (its active calibration) or a calibration id; looked up inline when the registry has
    # it in memory and fresh, else in the link's worker threads (a database query)
    registry = app.state.registry

    def in_memory(key: str) -> bool:
        cid = registry.fresh_active(key)
        return registry.cached(key if cid is None else cid)

    link = robotlink.RobotLink(registry.resolve, fast=in_memory, token=token, idle=robot_idle,
                               max_connections=robot_max)
    try:
        with asyncio.Runner(loop_factory=config.get_loop_factory()) as runner:
            runner.run(robotlink.serve_with(server, link, args.host, args.robot_port,
                                            started=lambda: print(banner, flush=True)))
    except OSError as exc:
        if server.started:
            raise
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        raise InputError(f"--robot-port {args.robot_port}: cannot listen on {args.host} ({why})") from None
    return 0 if server.started else 1          # 1: uvicorn could not start (port in use, ...); it said why
