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


def start_server(app, timeout: float = 15.0):
    """Run ``app`` on uvicorn in a daemon thread on a free loopback port; returns
    ``(base_url, stop)``.  For the tests that need a real socket (browser, live HTTP)."""
    import socket
    import threading
    import time

    import uvicorn
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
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
