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
from conftest import free_port
from fastapi.testclient import TestClient

import eyetohand
from eyetohand.calibration import MAX_PAIRS
from eyetohand.cli import main as cli_main
from eyetohand.optimize import check_settings
from eyetohand.service import create_app
from eyetohand.registry import Registry, UnknownCalibration, sqlite_url

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

BASE = "http://127.0.0.1:8000"
LONG_PSO = {"n_generations": 100000, "patience": 100000, "n_particles": 20}


@pytest.fixture(scope="module")
def records():
    return eyetohand.data.datasets.paper().calibration.to_records()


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
        self.port = free_port()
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
        with pytest.raises(eyetohand.core.errors.InputError, match=word):
            check_settings("pso", bad)
    assert check_settings("pso", {"n_particles": 200, "n_generations": 100000})["n_generations"] == 100000
    assert 200 * 100000 <= MAX_PARTICLE_GENERATIONS


def test_synchronous_calibration_is_under_the_job_limit(data_dir, records):
    with TestClient(create_app(data_dir, max_jobs=1, max_pending=2), base_url=BASE) as c:
        for _ in range(2):
            assert c.post("/api/jobs", json=body(records, optimizer="pso", settings=LONG_PSO)).status_code == 202
        r = c.post("/api/calibrations", json=body(records))
        assert r.status_code == 429 and "2 jobs are queued or running" in r.json()["detail"]
        assert c.get("/api/calibrations").json() == []                  # nothing fitted, nothing stored
        cancel_all(c)
        r = c.post("/api/calibrations", json=body(records))            # room again: served, as a job
        assert r.status_code == 201 and r.json()["metrics"]["n"] == 16
        done = [j for j in c.get("/api/jobs").json() if j["state"] == "done"]
        assert [j["result"] for j in done] == [r.json()["id"]]


def test_a_client_that_disconnects_cancels_its_fit(tmp_path, records):
    app = create_app(tmp_path / "cal")
    srv = Live(app)
    try:
        payload = json.dumps(body(records, optimizer="pso", settings=LONG_PSO)).encode()
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        s.sendall(b"POST /api/calibrations HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                  b"Content-Length: %d\r\n\r\n%s" % (len(payload), payload))
        jobs = app.state.service.jobs
        t0 = time.monotonic()
        while not (jobs.list() and jobs.list()[0].generation > 2):
            assert time.monotonic() - t0 < 20, "the fit did not start"
            time.sleep(0.05)
        s.close()                                                          # the client goes away
        job = jobs.list()[0]
        job.future.result(timeout=20)                                      # the worker stops...
        assert job.state == "cancelled" and job.result is None             # ...cancelled, nothing stored
        assert not list((tmp_path / "cal").glob("*.json"))
    finally:
        srv.stop()


# --------------------------------------------------------------------------- 10: refused up front, in JSON

@pytest.mark.parametrize("path", ["/api/calibrations", "/api/jobs"])
@pytest.mark.parametrize("extra, word", [
    ({"seed": -1}, "seed must be an integer greater than or equal to 0; got -1"),
    ({"outliers": "x"}, "outlier mode must be one of none, auto, ransac; got 'x'"),
    ({"optimizer": "pso", "settings": {"n_particles": 10 ** 9}}, "pso setting 'n_particles' must be an integer"),
    ({"optimizer": "pso", "settings": {"n_particles": 1e9}}, "pso setting 'n_particles' must be an integer"),
    ({"optimizer": "pso", "settings": {"n_particles": 20000, "n_generations": 3000}},
     "n_particles x n_generations must be at most"),
])
def test_bad_settings_are_422_before_any_job(client, data_dir, records, path, extra, word):
    r = client.post(path, json=body(records, **extra))
    assert r.status_code == 422 and r.headers["content-type"] == "application/json", r.text
    assert word in r.json()["detail"]
    nothing_stored(client, data_dir)


@pytest.mark.parametrize("path", ["/api/calibrations", "/api/jobs"])
def test_too_many_pairs_is_422(client, data_dir, path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1000, size=(MAX_PAIRS + 1, 2))
    recs = [{"u": float(u), "v": float(v), "x": float(u), "y": float(v), "z": 0.0} for u, v in pts]
    r = client.post(path, json={"pairs": recs})
    assert r.status_code == 422 and f"pairs has too many entries (at most {MAX_PAIRS})" in r.json()["detail"]
    nothing_stored(client, data_dir)


@pytest.mark.parametrize("text, name, word", [
    ("u,v,x,y,z\n1,2,3,4,5\n" + "1" * 10 ** 7 + ",2,3,4,5\n", "a.csv", "a.csv line 3: 10000008 characters"),
    ("[" * 100000 + "]" * 100000, "a.json", "a.json: JSON nested"),
    ('{"pairs": ' + "[" * 100000 + "]" * 100000 + "}", "a.json", "a.json: JSON nested"),
])
def test_parse_refuses_huge_lines_and_deep_nesting(client, text, name, word):
    r = client.post("/api/pairs/parse", json={"text": text, "name": name})
    assert r.status_code == 422, r.text[:300]
    assert word in r.json()["detail"]


def test_parse_refuses_a_lone_surrogate(client):
    r = client.post("/api/pairs/parse", content=b'{"text": "u,v,x,y,z\\n\\ud800,2,3,4,5\\n"}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422 and "lone surrogate" in r.json()["detail"]


def _full_disk(*a, **k):
    import sqlite3

    import sqlalchemy.exc
    raise sqlalchemy.exc.OperationalError("INSERT INTO calibrations", {}, sqlite3.OperationalError(
        "database or disk is full"))


def test_a_full_registry_is_json_507(client, data_dir, records, monkeypatch):
    # what SQLite raises when its disk is full (SQLITE_FULL), from the calibration's write...
    monkeypatch.setattr(client.app.state.registry, "add", _full_disk)
    r = client.post("/api/calibrations", json=body(records))
    assert r.status_code == 507 and "the registry database is full" in r.json()["detail"]
    # a queued job whose calibration cannot be written fails with the reason, not "internal error"
    jid = client.post("/api/jobs", json=body(records)).json()["id"]
    j = wait_state(client, jid, {"failed"})
    assert j["error"] == "cannot write the registry: database or disk is full"
    # and with no room even for the job's record, the job is refused at once
    monkeypatch.setattr(client.app.state.registry, "save_job", _full_disk)
    n = len(client.get("/api/jobs").json())
    r = client.post("/api/jobs", json=body(records))
    assert r.status_code == 507 and "full" in r.json()["detail"]
    assert len(client.get("/api/jobs").json()) == n
    assert client.get("/api/calibrations").json() == []


# --------------------------------------------------------------------------- 11: the paper comparison

@pytest.fixture()
def fake_reproduce(monkeypatch):
    """paper_repro.reproduce, counted and instant (the route's handling is what is tested)."""
    import eyetohand.analysis.paper as repro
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


def test_compare_cache_is_bounded_and_runs_under_the_job_limit(data_dir, records, fake_reproduce):
    from eyetohand.service.state import COMPARE_CACHE
    with TestClient(create_app(data_dir, max_jobs=1, max_pending=1), base_url=BASE) as c:
        for seed in range(COMPARE_CACHE + 5):
            assert c.get(f"/api/paper/compare?seed={seed}").status_code == 200
        assert len(c.app.state.service.compare_cache) == COMPARE_CACHE
        assert c.get("/api/paper/compare?seed=-1").status_code == 422
        r = c.get("/api/paper/compare?preset=bogus")
        assert r.status_code == 422 and "preset" in r.json()["detail"]
        jid = c.post("/api/jobs", json=body(records, optimizer="pso", settings=LONG_PSO)).json()["id"]
        n = len(fake_reproduce)
        r = c.get("/api/paper/compare?seed=999")
        assert r.status_code == 429 and "queued or running" in r.json()["detail"]
        assert len(fake_reproduce) == n
        assert c.get(f"/api/paper/compare?seed={COMPARE_CACHE + 4}").status_code == 200   # cached: no fit
        c.delete(f"/api/jobs/{jid}")
        wait_state(c, jid, {"cancelled"})


# --------------------------------------------------------------------------- 12: heavy work off the loop

@pytest.mark.slow
def test_large_map_requests_run_off_the_event_loop(client, records, monkeypatch):
    cid = client.post("/api/calibrations", json=body(records)).json()["id"]
    on_loop = []
    orig = eyetohand.Calibration.map

    def spy(self, *a, **k):
        try:
            asyncio.get_running_loop()
            on_loop.append(True)
        except RuntimeError:
            on_loop.append(False)
        return orig(self, *a, **k)
    monkeypatch.setattr(eyetohand.Calibration, "map", spy)
    assert client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 700, "v": 800}]}).status_code == 200
    big = {"points": [{"u": 700.0 + i % 100, "v": 800.0} for i in range(100_000)]}
    r = client.post(f"/api/calibrations/{cid}/map", json=big)
    assert r.status_code == 200 and len(r.json()["points"]) == 100_000
    assert on_loop == [True, False]                      # one point inline; 100000 in a worker thread
    r = client.post(f"/api/calibrations/{cid}/map", json={"points": big["points"] + [{"u": 1, "v": 2}]})
    assert r.status_code == 422 and "at most 100000" in r.json()["detail"] and len(on_loop) == 2


# --------------------------------------------------------------------------- 13: header size, timeouts, connections

def test_a_huge_header_is_431_and_the_server_keeps_serving(live):
    out = live.raw(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 200_000 + b"\r\n\r\n")
    status, detail = status_and_detail(out)
    assert status == 431 and "request head is over the limit of 8192 bytes" in detail
    assert live.get("/api/health")[0] == 200


def test_a_head_over_the_limit_is_431_even_when_it_arrives_whole(live):
    # 9 KB of headers in one write and one read: the head is complete when the limit is checked
    head = b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"".join(
        b"X-Pad-%d: %s\r\n" % (i, b"b" * 80) for i in range(100)) + b"\r\n"
    assert 8192 < len(head) < 65536
    status, detail = status_and_detail(live.raw(head))
    assert status == 431 and "request head is over the limit of 8192 bytes" in detail


def test_keep_alive_pipelining_and_a_refusal_after_an_answer(live):
    ok = b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    s = socket.create_connection(("127.0.0.1", live.port), timeout=5)
    try:
        s.sendall(ok + ok)                                   # two requests in one write: two answers
        got = b""
        while got.count(b"HTTP/1.1 200 ") < 2:
            got += s.recv(65536)
        # the same connection, a request whose head is too large: refused in JSON, then closed
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 20000 + b"\r\n\r\n")
        status, detail = status_and_detail(_read_all(s))
        assert status == 431 and "over the limit of 8192 bytes" in detail
    finally:
        s.close()


def test_an_answered_request_whose_body_never_comes_is_closed_without_a_second_answer():
    # an application that answers before reading the body (no "connection: close"): when the
    # rest of the body does not come in time, the connection is closed and nothing is added
    async def app(scope, receive, send):
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"2")]})
            await send({"type": "http.response.body", "body": b"ok"})
    srv = Live(app, timeout_request=0.3)
    try:
        out = srv.raw(b"POST / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n\r\nabc")
        assert out.startswith(b"HTTP/1.1 200 ") and out.endswith(b"\r\n\r\nok") and out.count(b"HTTP/1.1") == 1
    finally:
        srv.stop()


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
        status, detail = status_and_detail(srv.raw(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"))
        assert status == 503 and "at its limit of 5 connections" in detail
    finally:
        for s in socks:
            s.close()
        time.sleep(0.2)
        assert srv.get("/api/health")[0] == 200
        srv.stop()


def test_serve_passes_its_limits_to_uvicorn(tmp_path, monkeypatch):
    import uvicorn
    seen = {}

    async def fake_serve(self, sockets=None):
        seen["config"] = self.config
    monkeypatch.setattr(uvicorn.Server, "serve", fake_serve)
    assert cli_main(["serve", "--port", "8123", "--data-dir", str(tmp_path), "--max-head", "4096",
                     "--timeout-request", "3", "--timeout-keep-alive", "2", "--max-connections", "50"]) in (0, 1)
    cfg = seen["config"]
    assert cfg.limit_concurrency == 50 and cfg.timeout_keep_alive == 2 and cfg.port == 8123
    limits = cfg.http.limits
    assert (limits.max_head, limits.timeout_request, limits.max_connections) == (4096, 3.0, 50)
    assert cli_main(["serve", "--data-dir", str(tmp_path), "--max-head", "10"]) == 2
    assert cli_main(["serve", "--data-dir", str(tmp_path), "--max-pending", "1", "--jobs", "2"]) == 2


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


def test_short_tokens_are_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="at least 16 characters"):
        create_app(tmp_path, token="x")
    assert cli_main(["serve", "--token", "x", "--data-dir", str(tmp_path)]) == 2
    assert "at least 16 characters" in capsys.readouterr().err


def test_id_with_a_trailing_newline_is_not_an_id(client, data_dir, records):
    cid = client.post("/api/calibrations", json=body(records)).json()["id"]
    store = Registry(sqlite_url(data_dir))
    with pytest.raises(UnknownCalibration):
        store.text(cid + "\n")
    assert store.text(cid) == client.get(f"/api/calibrations/{cid}").text
    store.close()
    assert client.get(f"/api/calibrations/{cid}%0A").status_code == 404
    assert client.post(f"/api/calibrations/{cid}%0A/map", json={"points": [{"u": 1, "v": 2}]}).status_code == 404


@pytest.mark.parametrize("ctype", ["text/plain; charset=json", "text/json-ish", "application/jsonx",
                                   "multipart/form-data; boundary=json"])
def test_map_needs_a_json_content_type(client, records, ctype):
    cid = client.post("/api/calibrations", json=body(records)).json()["id"]
    r = client.post(f"/api/calibrations/{cid}/map", content=b'{"points": [{"u": 1, "v": 2}]}',
                    headers={"content-type": ctype})
    assert r.status_code == 422 and "must be JSON" in r.json()["detail"]
    r = client.post(f"/api/calibrations/{cid}/map", content=b'{"points": [{"u": 1, "v": 2}]}',
                    headers={"content-type": "application/json; charset=utf-8"})
    assert r.status_code == 200


# --------------------------------------------------------------------------- 15: no stale cache

def test_a_calibration_deleted_by_another_process_is_not_served_from_memory(data_dir, records):
    ttl = 0.2
    with TestClient(create_app(data_dir, cache_ttl=ttl), base_url=BASE) as client:
        a = client.post("/api/calibrations", json=body(records)).json()["id"]
        pt = {"points": [{"u": 700, "v": 800}]}
        assert client.post(f"/api/calibrations/{a}/map", json=pt).status_code == 200
        other = Registry(sqlite_url(data_dir))                      # another process on the same database
        other.delete(a, actor="test")
        other.close()
        time.sleep(ttl + 0.05)                                      # the cache trusts its check this long
        for r in (client.get(f"/api/calibrations/{a}"), client.get(f"/api/calibrations/{a}/result"),
                  client.post(f"/api/calibrations/{a}/map", json=pt)):
            assert r.status_code == 404 and r.json()["detail"] == f"no calibration with id {a!r}"


# --------------------------------------------------------------------------- 16: jobs across a restart

def test_a_job_running_when_the_service_stops_is_interrupted_after_a_restart(data_dir, records):
    with TestClient(create_app(data_dir), base_url=BASE) as c:
        done = c.post("/api/jobs", json=body(records)).json()["id"]
        wait_state(c, done, {"done"})
        result = c.get(f"/api/jobs/{done}").json()["result"]
        jid = c.post("/api/jobs", json=body(records, optimizer="pso", settings=LONG_PSO)).json()["id"]
        wait_state(c, jid, {"running"})
        # a second instance on the same registry sees the first one's job as it is: running
        with TestClient(create_app(data_dir), base_url=BASE) as c2:
            j = c2.get(f"/api/jobs/{jid}").json()
            assert j["state"] == "running" and j["error"] is None
            d = c2.get(f"/api/jobs/{done}").json()
            assert d["state"] == "done" and d["result"] == result
            assert c2.get(f"/api/calibrations/{result}").status_code == 200
    # the first instance stopped with the job unfinished: a restart reports it interrupted
    with TestClient(create_app(data_dir), base_url=BASE) as c3:
        j = c3.get(f"/api/jobs/{jid}").json()
        assert j["state"] == "interrupted" and "stopped before this job finished" in j["error"]
        assert c3.get(f"/api/jobs/{done}").json()["result"] == result


@pytest.mark.slow
def test_kill_9_then_restart_reports_the_job_interrupted(tmp_path, records):
    data = tmp_path / "cal"

    def start():
        port = free_port()
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        proc = subprocess.Popen([sys.executable, "-m", "eyetohand", "serve", "--port", str(port),
                                 "--data-dir", str(data)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        t0 = time.monotonic()
        while True:
            try:
                c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
                c.request("GET", "/api/health")
                if c.getresponse().status == 200:
                    return proc, port
            except OSError:
                pass
            assert proc.poll() is None and time.monotonic() - t0 < 20, "server did not start"
            time.sleep(0.1)

    def call(port, method, path, payload=None):
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        c.request(method, path, body=None if payload is None else json.dumps(payload),
                  headers={"content-type": "application/json"})
        r = c.getresponse()
        return r.status, json.loads(r.read())

    proc, port = start()
    try:
        status, job = call(port, "POST", "/api/jobs", body(records, optimizer="pso", settings=LONG_PSO))
        assert status == 202
        t0 = time.monotonic()
        while call(port, "GET", f"/api/jobs/{job['id']}")[1]["state"] != "running":
            assert time.monotonic() - t0 < 20
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    proc, port = start()
    try:
        status, j = call(port, "GET", f"/api/jobs/{job['id']}")
        assert status == 200 and j["state"] == "interrupted"
    finally:
        proc.terminate()
        proc.wait(10)


def test_huge_and_subnormal_coordinates_are_422_not_500(client, data_dir, records):
    # robot x, y times 1e200 were a 500 "internal error (ZeroDivisionError)" from the model
    # choice; found by fuzzing (docs/conventions.md, "Hostile inputs")
    big = [{**r, "x": r["x"] * 1e200, "y": r["y"] * 1e200} for r in records]
    r = client.post("/api/calibrations", json={"pairs": big, "model": "auto"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"] == (f"request: pairs[0].x is {records[0]['x'] * 1e200:g}; coordinates larger than "
                                  "1e+09 robot units in magnitude are not read")
    tiny = [{**r, "u": 1e-320 * (i + 1), "v": 1e-320 * (i * i + 1)} for i, r in enumerate(records)]
    r = client.post("/api/calibrations", json={"pairs": tiny, "model": "similarity", "optimizer": "none"})
    assert r.status_code == 422, r.text
    assert "model 'similarity' needs pairs at different places; the pixels span only" in r.json()["detail"]
    r = client.post("/api/pairs/parse", json={"text": "u,v,x,y,z\n1e200,2,3,4,5\n", "name": "x.csv"})
    assert r.status_code == 422
    assert r.json()["detail"] == "x.csv line 2: column 'u' is 1e+200; coordinates larger than 1e+09 px in magnitude are not read"
    nothing_stored(client, data_dir)


# --------------------------------------------------------------------------- 13b: the uvicorn versions allowed

#: the tests above that need a real uvicorn (its sockets, its parser, ``eyetohand serve``)
LIMIT_TESTS = ("tests/service/test_service_limits.py", "tests/service/test_robotlink.py", "tests/service/test_service.py", "-k",
               "huge_header or arrives_whole or pipelining or never_comes or idle_and_partial or connection_limit "
               "or absolute_form or disconnects or serve_passes or serve_robot_port or serve_with_a_token "
               "or chunked_body_on_a_real_socket")
#: what pip says when it cannot read the package index (then the test is skipped)
OFFLINE = ("from versions: none", "NewConnectionError", "Network is unreachable", "Temporary failure in name "
           "resolution", "Max retries exceeded", "Could not fetch URL", "ProxyError", "Name or service not known")


def _uvicorn_floor() -> str:
    import tomllib
    deps = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(d for d in deps if d.replace(" ", "").startswith("uvicorn>="))
    return spec.replace(" ", "").split(">=")[1].split(",")[0]


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("EYETOHAND_UVICORN_VENV") == "1", reason="already inside a throwaway venv")
@pytest.mark.parametrize("which", ["oldest", "newest"])
def test_the_limits_hold_on_the_oldest_and_the_newest_uvicorn(tmp_path, which):
    """The limit tests in a throwaway venv with the oldest uvicorn pyproject.toml allows (its
    floor, exactly) or the newest (the package index's latest; pyproject.toml sets no upper
    bound), the rest of the environment this one's."""
    import site

    from packaging.version import Version
    floor = _uvicorn_floor()
    if which == "oldest":
        version = floor
    else:                                      # the newest the package index offers
        index = subprocess.run([sys.executable, "-m", "pip", "index", "versions", "uvicorn", "--timeout", "20",
                                "--retries", "1"], capture_output=True, text=True, timeout=600)
        said = index.stdout + index.stderr
        if index.returncode != 0 or not index.stdout.startswith("uvicorn ("):
            pytest.skip(f"the package index cannot be reached to find the newest uvicorn ({said.strip()[-200:]})")
        version = index.stdout.split("(", 1)[1].split(")", 1)[0]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--timeout", "20",
                          "--retries", "1", f"uvicorn=={version}"], capture_output=True, text=True, timeout=600)
    if pip.returncode != 0:
        said = pip.stdout + pip.stderr
        if any(s in said for s in OFFLINE):
            pytest.skip(f"the package index cannot be reached to install uvicorn {version} "
                        f"({said.strip().splitlines()[-1]})")
        raise AssertionError(f"pip could not install uvicorn {version}: {said}")
    # this environment's packages (eyetohand, FastAPI, httptools, pytest, ...) after the venv's own uvicorn
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    ours = [p for p in site.getsitepackages() if Path(p).is_dir()]
    Path(purelib, "eyetohand_env.pth").write_text("".join(f"import site; site.addsitedir({p!r})\n" for p in ours))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "EYETOHAND_UVICORN_VENV": "1"}
    got = subprocess.run([str(python), "-c", "import uvicorn; print(uvicorn.__version__, uvicorn.__file__)"],
                         capture_output=True, text=True, check=True, env=env).stdout.split()
    assert got[1].startswith(purelib), got                 # the venv's uvicorn, not this environment's
    assert Version(got[0]) == Version(version), got
    run = subprocess.run([str(python), "-m", "pytest", "-q", "-p", "no:cacheprovider", *LIMIT_TESTS],
                         cwd=Path(__file__).resolve().parents[2], capture_output=True, text=True, env=env, timeout=900)
    summary = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr
    assert run.returncode == 0, f"uvicorn {got[0]}: {run.stdout[-4000:]}{run.stderr[-2000:]}"
    assert " passed" in summary and "skipped" not in summary and "deselected" in summary, summary
