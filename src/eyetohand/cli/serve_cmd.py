"""``eyetohand serve [--host 127.0.0.1] [--port 8000] [--data-dir DIR] [--token TOKEN]``"""

from __future__ import annotations

import argparse
import os
import re

from ..errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve", help="run the web interface and the mapping service",
        description="Serve the calibration web page at / and the JSON API at /api (OpenAPI schema at /openapi.json). "
                    "Binds to loopback only unless --host says otherwise, which then requires --token.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: %(default)s, this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default: %(default)s)")
    p.add_argument("--data-dir", default=None,
                   help="folder of the calibration files (default: the user data folder, eyetohand/calibrations)")
    p.add_argument("--token", default=None,
                   help="require this token on every request (Authorization: Bearer TOKEN or X-Eyetohand-Token); "
                        "required with a non-loopback --host; default from $EYETOHAND_TOKEN")
    p.add_argument("--max-body", type=int, default=None, metavar="BYTES",
                   help="largest request body accepted (default: 32 MiB); larger gets 413")
    p.add_argument("--jobs", type=int, default=2, help="calibration jobs run at once (default: %(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..service.app import DEFAULT_MAX_BODY, create_app
    from ..service.security import host_names, is_loopback_bind
    from ..service.storage import default_data_dir

    token = args.token or os.environ.get("EYETOHAND_TOKEN") or None
    if not 0 < args.port < 65536:
        raise InputError(f"--port must be 1-65535; got {args.port}")
    max_body = DEFAULT_MAX_BODY if args.max_body is None else args.max_body
    if max_body < 1024:
        raise InputError(f"--max-body must be at least 1024 bytes; got {max_body}")
    if args.jobs < 1:
        raise InputError(f"--jobs must be at least 1; got {args.jobs}")
    if token is not None and not re.fullmatch(r"[A-Za-z0-9._~+/=-]+", token):
        raise InputError("--token may hold letters, digits and . _ ~ + / = - only (it travels in a header and a cookie)")
    allowed: set[str] = set()
    if not is_loopback_bind(args.host):
        if not token:
            raise InputError(
                f"--host {args.host} exposes the service beyond this machine; give --token TOKEN "
                "(or set EYETOHAND_TOKEN) so that every request must carry it")
        if len(token) < 16:
            raise InputError("--token must be at least 16 characters")
        if args.host in ("0.0.0.0", "::", ""):
            allowed.add("*")  # every address of the machine; the token guards it
        else:
            allowed |= host_names(args.host)
    if args.data_dir is not None and os.path.exists(args.data_dir) and not os.path.isdir(args.data_dir):
        raise InputError(f"--data-dir {args.data_dir}: exists and is not a folder")
    import uvicorn
    data_dir = args.data_dir or default_data_dir()
    app = create_app(data_dir, token=token, allowed_hosts=tuple(allowed), max_body=max_body, max_jobs=args.jobs)
    shown = f"[{args.host}]" if ":" in args.host else args.host
    print(f"eyetohand serve: http://{shown}:{args.port}/  (calibrations in {data_dir}"
          f"{'; token required' if token else ''})", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False,
                timeout_graceful_shutdown=3)
    return 0
