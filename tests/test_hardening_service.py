"""The service's limits and strict parsing (the hardening issue's items 9-16).

Each test makes the request the issue describes and asserts the answer: the
status code, the JSON body's message naming the field or limit, and that
nothing changed (no job started, no file written).  What only a socket shows
(header size, read timeout, connection count, request-target form, a client
that goes away) runs on a real uvicorn built by ``server_config``, the
configuration ``eyetohand serve`` runs, on a free loopback port.
"""

from __future__ import annotations

import asyncio
import errno
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import eyetohand
from eyetohand.calibration import MAX_PAIRS
from eyetohand.cli import main as cli_main
from eyetohand.optimize import check_settings
from eyetohand.service import create_app
from eyetohand.service.storage import CalibrationStore, UnknownCalibration

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

BASE = "http://127.0.0.1:8000"
LONG_PSO = {"n_generations": 100000, "patience": 100000, "n_particles": 20}


@pytest.fixture()
def data_dir(tmp_path):
    return tmp_path / "calibrations"


@pytest.fixture()
def client(data_dir):
    with TestClient(create_app(data_dir), base_url=BASE) as c:
        yield c


@pytest.fixture(scope="module")
def records():
    return eyetohand.datasets.paper().calibration.to_records()


def body(records, **kw):
    return {"pairs": records, "model": "paper", "optimizer": "none", "seed": 0, **kw}


def wait_state(c, jid, states, timeout=20.0):
    t0 = time.monotonic()
    while True:
        j = c.get(f"/api/jobs/{jid}").json()
        if j["state"] in states:
            return j
        assert time.monotonic() - t0 < timeout, j
        time.sleep(0.05)


def nothing_stored(c, data_dir):
    assert c.get("/api/jobs").json() == []
    assert c.get("/api/calibrations").json() == []
    assert not list(Path(data_dir).glob("*.json"))


def cancel_all(c):
    for j in c.get("/api/jobs").json():
        c.delete(f"/api/jobs/{j['id']}")
    for j in c.get("/api/jobs").json():
        wait_state(c, j["id"], {"cancelled", "done", "failed"})


# --------------------------------------------------------------------------- a live server

class Live:
    def __init__(self, app, **limits):
        from eyetohand.service.server import server_config
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        sock.close()
        self.server = __import__("uvicorn").Server(server_config(app, "127.0.0.1", self.port, **limits))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            assert time.monotonic() - t0 < 10, "uvicorn did not start"
            time.sleep(0.02)

    def get(self, path, headers=None):
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        c.request("GET", path, headers=headers or {})
        r = c.getresponse()
        out = r.status, json.loads(r.read() or b"null")
        c.close()
        return out

    def raw(self, data: bytes, timeout=5.0) -> bytes:
        """Send ``data``, read until the server closes (bounded by ``timeout``)."""
        s = socket.create_connection(("127.0.0.1", self.port), timeout=timeout)
        try:
            s.sendall(data)
            return _read_all(s)
        finally:
            s.close()

    def stop(self):
        self.server.should_exit = True
        self.thread.join(5)


def _read_all(s: socket.socket) -> bytes:
    out = b""
    while True:
        try:
            got = s.recv(65536)
        except (ConnectionResetError, BrokenPipeError):
            return out
        if not got:
            return out
        out += got


def status_and_detail(response: bytes) -> tuple[int, str]:
    head, _, rest = response.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(rest)["detail"]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    srv = Live(create_app(tmp_path_factory.mktemp("live")), max_head=8192, timeout_request=0.5,
               max_connections=20)
    yield srv
    srv.stop()


# --------------------------------------------------------------------------- 9: one limit for every fit

def test_pso_sizes_are_bounded_in_the_library():
    from eyetohand.optimize.pso import MAX_PARTICLE_GENERATIONS
    for bad, word in (({"n_particles": 10 ** 9}, "n_particles"), ({"n_generations": 10 ** 6}, "n_generations"),
                      ({"n_particles": 20000, "n_generations": 2000}, "n_particles x n_generations")):
        with pytest.raises(eyetohand.errors.InputError, match=word):
            check_settings("pso", bad)
    assert check_settings("pso", {"n_particles": 200, "n_generations": 100000})["n_generations"] == 100000
    assert 200 * 100000 <= MAX_PARTICLE_GENERATIONS


# --------------------------------------------------------------------------- 10: refused up front, in JSON

def _full_disk(*a, **k):
    raise OSError(errno.ENOSPC, "No space left on device")


# --------------------------------------------------------------------------- 11: the paper comparison

@pytest.fixture()
def fake_reproduce(monkeypatch):
    """paper_repro.reproduce, counted and instant (the route's handling is what is tested)."""
    import eyetohand.paper_repro as repro
    calls = []

    class R:
        def __init__(self, seed, preset):
            self.d = {"seed": seed, "preset": preset}

        def to_dict(self):
            return self.d

    def fake(seed=0, preset="paper", out_dir=None):
        calls.append((seed, preset))
        return R(seed, preset)
    monkeypatch.setattr(repro, "reproduce", fake)
    return calls


def test_compare_refuses_cross_site_requests(client, fake_reproduce):
    # an <img src> on another site: no Origin, but Sec-Fetch-Site: cross-site
    r = client.get("/api/paper/compare?seed=7", headers={"sec-fetch-site": "cross-site", "sec-fetch-dest": "image"})
    assert r.status_code == 403 and "cross-site request refused" in r.json()["detail"]
    assert fake_reproduce == [] and client.get("/api/jobs").json() == []
    r = client.get("/api/paper/compare?seed=7", headers={"sec-fetch-site": "same-origin"})
    assert r.status_code == 200 and r.json() == {"seed": 7, "preset": "paper"}
    # a link from another site may still open the page itself
    assert client.get("/", headers={"sec-fetch-site": "cross-site", "sec-fetch-mode": "navigate"}).status_code == 200


# --------------------------------------------------------------------------- 12: heavy work off the loop

# --------------------------------------------------------------------------- 13: header size, timeouts, connections

def test_a_huge_header_is_431_and_the_server_keeps_serving(live):
    out = live.raw(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 200_000 + b"\r\n\r\n")
    status, detail = status_and_detail(out)
    assert status == 431 and "request head is over the limit of 8192 bytes" in detail
    assert live.get("/api/health")[0] == 200


def test_idle_and_partial_requests_are_closed(live):
    s = socket.create_connection(("127.0.0.1", live.port), timeout=5)     # never sends a byte
    s2 = socket.create_connection(("127.0.0.1", live.port), timeout=5)
    s2.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")         # a head never finished
    try:
        for sock in (s, s2):
            status, detail = status_and_detail(_read_all(sock))           # closed by the server (timeout 5 s)
            assert status == 408 and "did not arrive within 0.5 s" in detail
    finally:
        s.close()
        s2.close()
    body_ = b'{"points": [{"u": 1, "v": 2}]}'
    status, detail = status_and_detail(live.raw(b"POST /api/calibrations/x/map HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                                                b"Content-Type: application/json\r\nContent-Length: 100\r\n\r\n"
                                                + body_))                 # a body that never completes
    assert status == 408
    assert live.get("/api/health")[0] == 200


def test_connection_limit_is_503(tmp_path):
    srv = Live(create_app(tmp_path / "c"), max_connections=5, timeout_request=5)
    socks = []
    try:
        for _ in range(6):
            socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=5))
        time.sleep(0.2)
        c = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
        c.request("GET", "/api/health")
        assert c.getresponse().status == 503
        c.close()
    finally:
        for s in socks:
            s.close()
        time.sleep(0.2)
        assert srv.get("/api/health")[0] == 200
        srv.stop()


# --------------------------------------------------------------------------- 14: strict parsing

@pytest.mark.parametrize("host", ["[::1].evil", "[::1]evil:80", "[::1]:80x", "localhost:8000@evil", "[::1"])
def test_host_look_alikes_are_refused(client, host):
    r = client.get("/api/health", headers={"host": host})
    assert r.status_code == 400 and "DNS-rebinding" in r.json()["detail"]


@pytest.mark.parametrize("origin", ["http://[::1].evil", "http://[::1]:80.evil", "http://localhost@evil.example",
                                    "http://localhost/x"])
def test_origin_look_alikes_are_refused(client, origin):
    r = client.get("/api/health", headers={"origin": origin})
    assert r.status_code == 403 and "cross-origin request" in r.json()["detail"]


@pytest.mark.parametrize("name, values", [
    ("host", ["127.0.0.1", "evil.example"]), ("host", ["evil.example", "127.0.0.1"]),
    ("origin", ["http://127.0.0.1", "http://evil.example"]), ("x-eyetohand-token", ["a" * 16, "b" * 16]),
])
def test_repeated_headers_are_400(client, name, values):
    r = client.get("/api/health", headers=[(name, v) for v in values])
    assert r.status_code == 400 and "more than one" in r.json()["detail"]


def test_absolute_form_request_line_is_400(live):
    status, detail = status_and_detail(live.raw(b"GET http://evil.example/api/health HTTP/1.1\r\n"
                                                b"Host: 127.0.0.1\r\n\r\n"))
    assert status == 400 and "request target must be a path" in detail
    assert live.get("/api/health")[0] == 200


def test_wildcard_bind_still_checks_origin(data_dir):
    token = "t" * 20
    app = create_app(data_dir, token=token, allowed_hosts=("*",))
    with TestClient(app, base_url="http://192.168.1.10:8000") as c:
        auth = {"x-eyetohand-token": token}
        r = c.get("/api/health", headers={**auth, "origin": "http://evil.example"})
        assert r.status_code == 403 and "cross-origin" in r.json()["detail"]
        assert c.get("/api/health", headers={**auth, "origin": "http://192.168.1.10:8000"}).status_code == 200
        assert c.get("/api/health", headers=auth).status_code == 200


def test_id_with_a_trailing_newline_is_not_an_id(client, data_dir, records):
    cid = client.post("/api/calibrations", json=body(records)).json()["id"]
    store = CalibrationStore(data_dir)
    with pytest.raises(UnknownCalibration):
        store.path(cid + "\n")
    assert client.get(f"/api/calibrations/{cid}%0A").status_code == 404
    assert client.post(f"/api/calibrations/{cid}%0A/map", json={"points": [{"u": 1, "v": 2}]}).status_code == 404


# --------------------------------------------------------------------------- 15: no stale cache

def test_a_deleted_or_replaced_file_is_not_served_from_memory(client, data_dir, records):
    a = client.post("/api/calibrations", json=body(records)).json()["id"]
    b = client.post("/api/calibrations", json=body(records[:8], model="affine")).json()["id"]
    pt = {"points": [{"u": 700, "v": 800}]}
    assert client.post(f"/api/calibrations/{a}/map", json=pt).status_code == 200
    (Path(data_dir) / f"{a}.json").unlink()                          # deleted behind the service's back
    for r in (client.get(f"/api/calibrations/{a}"), client.get(f"/api/calibrations/{a}/result"),
              client.post(f"/api/calibrations/{a}/map", json=pt)):
        assert r.status_code == 404 and r.json()["detail"] == f"no calibration with id {a!r}"
    # replaced: the new file is read (and validated) again
    text_b = (Path(data_dir) / f"{b}.json").read_text()
    (Path(data_dir) / f"{a}.json").write_text(text_b)
    assert client.get(f"/api/calibrations/{a}").text == text_b
    assert client.get(f"/api/calibrations/{a}/result").json()["model"] == "affine"
    want = client.post(f"/api/calibrations/{b}/map", json=pt).json()
    assert client.post(f"/api/calibrations/{a}/map", json=pt).json() == want


# --------------------------------------------------------------------------- 16: jobs across a restart
