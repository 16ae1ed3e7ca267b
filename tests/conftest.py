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
