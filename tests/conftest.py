import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

#: the base URL of the in-process service clients (a loopback host, as the Host check wants)
SERVICE_BASE = "http://127.0.0.1:8000"


@pytest.fixture()
def data_dir(tmp_path):
    """A fresh data folder for a service."""
    return tmp_path / "calibrations"


@pytest.fixture()
def client(data_dir):
    """The service on ``data_dir``, in process (FastAPI's TestClient)."""
    from fastapi.testclient import TestClient
    from eyetohand.service import create_app
    with TestClient(create_app(data_dir), base_url=SERVICE_BASE) as c:
        yield c


def free_port() -> int:
    """A free loopback TCP port (bound and released), for servers the tests start."""
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_server(app, timeout: float = 15.0):
    """Run ``app`` on uvicorn in a daemon thread on a free loopback port; returns
    ``(base_url, stop)``.  For the tests that need a real socket (browser, live HTTP)."""
    import threading
    import time

    import uvicorn
    port = free_port()
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    t0 = time.monotonic()
    while not srv.started:
        assert time.monotonic() - t0 < timeout, "uvicorn did not start"
        time.sleep(0.02)

    def stop() -> None:
        srv.should_exit = True
        th.join(5)
    return f"http://127.0.0.1:{port}", stop


# --------------------------------------------------------------------------- the registry's two databases

#: why PostgreSQL was not tested in this run (None: it was, or no test asked for it)
_PG_STATE: dict[str, object] = {"why": None, "used": False}


@pytest.fixture(scope="session")
def postgres():
    """A throwaway PostgreSQL server for this test session (tests/pgserver.py).  Skips when none
    can be started, unless
    ``$EYETOHAND_REQUIRE_POSTGRES=1`` (CI), which makes that a failure."""
    from pgserver import TempPostgres
    required = os.environ.get("EYETOHAND_REQUIRE_POSTGRES") == "1"
    pg = TempPostgres()
    why = pg.unavailable()
    if why is None:
        try:
            pg.start()
        except (RuntimeError, OSError) as exc:
            why = str(exc)
    if why is not None:
        _PG_STATE["why"] = why
        if required:
            pytest.fail(f"PostgreSQL is required (EYETOHAND_REQUIRE_POSTGRES=1) but: {why}")
        pytest.skip(f"PostgreSQL not available: {why}")
    _PG_STATE["used"] = True
    yield pg
    pg.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    """A fresh, empty registry database URL: a SQLite file, then a PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'registry.sqlite3'}"
    pg = request.getfixturevalue("postgres")
    return pg.new_database()


def pytest_collection_modifyitems(config, items):
    """Mark the tests that use the PostgreSQL server (directly, or as db_url's second half) ``postgres``."""
    for item in items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if params.get("db_url") == "postgresql" or ("postgres" in item.fixturenames and "db_url" not in params):
            item.add_marker(pytest.mark.postgres)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    why = _PG_STATE["why"]
    if why is not None:
        terminalreporter.write_sep("!", "PostgreSQL was NOT tested (only the SQLite half of the registry tests ran)",
                                   red=True)
        terminalreporter.write_line(f"reason: {why}")
    elif _PG_STATE["used"]:
        terminalreporter.write_line("registry tests ran against SQLite and a real PostgreSQL server")
