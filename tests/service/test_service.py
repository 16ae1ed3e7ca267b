"""The web service's JSON API: every endpoint, every bad request, persistence, Host check, token, 413, jobs.

Ground truth: pairs made from a known affine map (exact, so the fit must
recover it to 1e-6 mm), and the library called directly with the same
inputs (the service must return its numbers unchanged).
"""

from __future__ import annotations

import http.client
import json
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

import eyetohand
from eyetohand import Calibration, calibrate, pairs_from_records
from eyetohand.cli import main as cli_main
from eyetohand.registry import Registry, UnknownCalibration, export_folder, sqlite_url
from eyetohand.service import create_app
import sqlalchemy as sa

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

BASE = "http://127.0.0.1:8000"
A = np.array([[0.21, -0.03], [0.02, -0.19]])     # mm per px
B = np.array([35.0, 710.0])
Z0 = 120.5


def truth(uv: np.ndarray) -> np.ndarray:
    xy = uv @ A.T + B
    return np.column_stack([xy, np.full(len(uv), Z0)])


def synthetic_records(n: int = 12, seed: int = 3) -> list[dict]:
    rng = np.random.default_rng(seed)
    uv = rng.uniform([50, 40], [1230, 980], size=(n, 2))
    xyz = truth(uv)
    return [{"id": f"p{i}", "u": float(a), "v": float(b), "x": float(c), "y": float(d), "z": float(e)}
            for i, ((a, b), (c, d, e)) in enumerate(zip(uv, xyz))]


@pytest.fixture()
def paper_records():
    return eyetohand.data.datasets.paper().calibration.to_records()


def registry_text(data_dir, cid):
    """The calibration file ``cid`` as the data folder's registry holds it (read by another connection)."""
    reg = Registry(sqlite_url(data_dir))
    try:
        return reg.text(cid)
    finally:
        reg.close()


def export_folder_of(data_dir, out):
    reg = Registry(sqlite_url(data_dir))
    try:
        return export_folder(reg, out)
    finally:
        reg.close()


def post_cal(client, records, **kw):
    body = {"pairs": records, "model": "paper", "optimizer": "none", "seed": 0, **kw}
    r = client.post("/api/calibrations", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def raw(client, method, path, body: bytes, ctype="application/json"):
    return client.request(method, path, content=body, headers={"content-type": ctype})


# --------------------------------------------------------------------------- registries, health, page

def test_health_models_optimizers_features(client):
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["version"] == eyetohand.__version__ and h["calibrations"] == 0
    kinds = [m["kind"] for m in client.get("/api/models").json()]
    assert set(eyetohand.MODELS) <= set(kinds)
    for m in client.get("/api/models").json():
        if m["kind"] in eyetohand.MODELS:
            assert m["summary"] == eyetohand.MODELS[m["kind"]].summary and not m["corrected"]
    from eyetohand.models import CORRECTED_KINDS, get_model
    listed = {m["kind"]: m for m in client.get("/api/models").json() if m["corrected"]}
    assert list(listed) == CORRECTED_KINDS and "homography+rbf" in listed
    assert all(m["summary"] == get_model(k).summary for k, m in listed.items())
    opts = client.get("/api/optimizers").json()
    assert [o["name"] for o in opts] == list(eyetohand.OPTIMIZERS)
    from eyetohand.optimize import OPTIMIZERS
    assert all(o["summary"] == OPTIMIZERS[o["name"]].summary for o in opts)
    f = client.get("/api/features").json()
    assert set(f) == {"defaults", "auto", "outliers", "detect", "paper_compare", "export_formats", "length_format"}
    assert "none" in f["outliers"]
    from eyetohand.exchange.export import FORMATS
    assert [e["name"] for e in f["export_formats"]] == list(FORMATS)
    for m in client.get("/api/models").json():
        if m["kind"] != "auto":
            assert m["export_formats"] == list(get_model(m["kind"]).export_formats)
    import inspect
    sig = inspect.signature(calibrate).parameters
    assert f["defaults"] == {k: sig[k].default for k in ("model", "optimizer", "seed", "outliers")}


def test_page_and_static_files(client):
    r = client.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert "script-src 'self'" in r.headers["content-security-policy"]
    assert 'id="load-paper"' in r.text
    for name in ("main.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200


def test_openapi_documents_every_endpoint_with_field_descriptions(client):
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for p, methods in {"/api/health": ["get"], "/api/models": ["get"], "/api/optimizers": ["get"],
                       "/api/calibrations": ["get", "post"], "/api/calibrations/{cid}": ["get", "delete"],
                       "/api/calibrations/{cid}/map": ["post"], "/api/jobs": ["post", "get"],
                       "/api/jobs/{jid}": ["get", "delete"], "/api/jobs/{jid}/events": ["get"],
                       "/api/pairs/parse": ["post"], "/api/datasets/paper": ["get"]}.items():
        assert set(methods) <= set(paths[p]), p
    pair = spec["components"]["schemas"]["PairIn"]["properties"]
    assert all(pair[k].get("description") for k in "uvxyz")
    assert spec["components"]["schemas"]["MapRequest"]["properties"]["points"]["description"]


# --------------------------------------------------------------------------- pairs

def test_paper_dataset(client):
    d = client.get("/api/datasets/paper").json()
    assert d["units"] == "mm" and len(d["pairs"]) == 16
    assert d["pairs"] == eyetohand.data.datasets.paper().calibration.to_records()


def test_parse_csv_and_its_errors(client):
    recs = synthetic_records(5)
    text = "id,u,v,x,y,z\n" + "\n".join(f"{r['id']},{r['u']!r},{r['v']!r},{r['x']!r},{r['y']!r},{r['z']!r}" for r in recs)
    r = client.post("/api/pairs/parse", json={"text": text, "name": "cell.csv"})
    assert r.status_code == 200, r.text
    assert r.json()["pairs"] == recs and r.json()["source"] == "cell.csv"
    bad = "u,v,x,y,z\n1,2,3,4,5\n6,7,8,abc,9\n"
    r = client.post("/api/pairs/parse", json={"text": bad, "name": "cell.csv"})
    assert r.status_code == 422 and r.json()["detail"] == "cell.csv line 3: column 'y' is not a number ('abc')"
    r = client.post("/api/pairs/parse", json={"text": "u,v,x,y\n1,2,3,4\n"})
    assert r.status_code == 422 and "missing column 'z'" in r.json()["detail"]
    r = client.post("/api/pairs/parse", json={"text": "u,v,x,y,z\n1,2,3,4,5\n", "name": "../../etc/evil"})
    assert r.status_code == 200 and r.json()["source"] == "evil.csv"


# --------------------------------------------------------------------------- calibrations

def test_create_recovers_a_known_map_and_matches_the_library(client):
    recs = synthetic_records(12)
    view = post_cal(client, recs, model="paper")
    assert view["metrics"]["n"] == 12 and view["metrics"]["rms"] < 1e-6       # exact data: mm
    assert [r["id"] for r in view["residuals"]] == [r["id"] for r in recs]
    direct = calibrate(pairs_from_records({"pairs": recs}), model="paper", optimizer="none", seed=0)
    assert view["metrics"]["rms"] == pytest.approx(direct.metrics["rms"], rel=1e-12, abs=1e-15)
    for row, d in zip(view["residuals"], direct.residuals()):
        assert (row["dx"], row["dy"], row["dz"]) == pytest.approx(tuple(d), abs=1e-12)
        assert row["norm"] == pytest.approx(float(np.linalg.norm(d)), abs=1e-12)
        assert row["outlier"] is False
    # map: the known truth, in order
    uv = np.array([[100.0, 900.0], [640.0, 512.0], [1200.0, 60.0]])
    r = client.post(f"/api/calibrations/{view['id']}/map", json={"points": [{"u": a, "v": b} for a, b in uv]})
    assert r.status_code == 200
    got = np.array([[p["x"], p["y"], p["z"]] for p in r.json()["points"]])
    np.testing.assert_allclose(got, truth(uv), atol=1e-6)
    if hasattr(Calibration, "inside"):
        cal = Calibration.from_dict(client.get(f"/api/calibrations/{view['id']}").json())
        assert [p["inside"] for p in r.json()["points"]] == cal.inside(uv).tolist()
        far = client.post(f"/api/calibrations/{view['id']}/map", json={"points": [{"u": -5000.0, "v": -5000.0}]})
        assert far.json()["points"][0]["inside"] is False
    # z equal to the working height is accepted
    r = client.post(f"/api/calibrations/{view['id']}/map", json={"points": [{"u": 1.0, "v": 2.0, "z": Z0}]})
    assert r.status_code == 200 and r.json()["points"][0]["z"] == pytest.approx(Z0)


def test_residual_pixel_shift_maps_back_to_the_residual(client, paper_records):
    view = post_cal(client, paper_records)
    cal = Calibration.from_dict(client.get(f"/api/calibrations/{view['id']}").json())
    for row in view["residuals"]:
        uv = np.array([[row["u"], row["v"]]])
        moved = cal.map(uv + [row["du"], row["dv"]]) - cal.map(uv)       # affine model: exact
        assert moved[0, :2] == pytest.approx([row["dx"], row["dy"]], abs=1e-9)


def test_list_get_delete(client, data_dir, paper_records):
    v1 = post_cal(client, paper_records)
    v2 = post_cal(client, synthetic_records(8))
    listed = client.get("/api/calibrations").json()
    assert {c["id"] for c in listed} == {v1["id"], v2["id"]}
    one = next(c for c in listed if c["id"] == v1["id"])
    assert one["rms"] == v1["metrics"]["rms"] and one["model"] == "paper" and one["n"] == 16
    r = client.get(f"/api/calibrations/{v1['id']}")
    assert r.status_code == 200
    assert r.text == registry_text(data_dir, v1["id"])                     # the calibration file, as stored
    cal = Calibration.from_dict(r.json())
    assert cal.metrics["rms"] == v1["metrics"]["rms"]
    assert client.get(f"/api/calibrations/{v1['id']}?download=true").headers["content-disposition"].startswith("attachment")
    assert client.get(f"/api/calibrations/{v1['id']}/result").json() == v1
    assert client.delete(f"/api/calibrations/{v1['id']}").status_code == 204
    with pytest.raises(UnknownCalibration):
        registry_text(data_dir, v1["id"])
    assert client.get(f"/api/calibrations/{v1['id']}").status_code == 404
    assert [c["id"] for c in client.get("/api/calibrations").json()] == [v2["id"]]


def test_persistence_across_a_new_app_on_the_same_folder(data_dir, paper_records):
    uv = [{"u": 700.0, "v": 600.0}, {"u": 400.0, "v": 1000.0}]
    with TestClient(create_app(data_dir), base_url=BASE) as c1:
        view = post_cal(c1, paper_records)
        before = c1.post(f"/api/calibrations/{view['id']}/map", json={"points": uv}).json()
    with TestClient(create_app(data_dir), base_url=BASE) as c2:      # a restart
        assert [c["id"] for c in c2.get("/api/calibrations").json()] == [view["id"]]
        assert c2.post(f"/api/calibrations/{view['id']}/map", json={"points": uv}).json() == before
        assert c2.get(f"/api/calibrations/{view['id']}/result").json() == view
        assert c2.get("/api/health").json()["calibrations"] == 1
    export_folder_of(data_dir, data_dir.parent / "exported")
    cal = Calibration.load(data_dir.parent / "exported" / f"{view['id']}.json")
    first = before["points"][0]
    assert cal.map([[700.0, 600.0]])[0].tolist() == pytest.approx([first["x"], first["y"], first["z"]], abs=1e-12)


def test_a_damaged_file_is_reported_not_served(client, data_dir, paper_records):
    view = post_cal(client, paper_records)
    data = json.loads(registry_text(data_dir, view["id"]))
    data["model"]["params"][0] *= 1.01
    reg = Registry(sqlite_url(data_dir))                # the stored text edited behind the registry's back
    with reg.write() as conn:
        conn.execute(sa.text("UPDATE calibrations SET json = :j WHERE id = :i"),
                     {"j": json.dumps(data), "i": view["id"]})
    reg.close()
    with TestClient(create_app(data_dir), base_url=BASE) as c2:
        r = c2.post(f"/api/calibrations/{view['id']}/map", json={"points": [{"u": 1, "v": 2}]})
        assert r.status_code == 422 and "edited or damaged" in r.json()["detail"]
        assert c2.get("/api/health").status_code == 200


# --------------------------------------------------------------------------- bad requests

@pytest.fixture()
def cid(client, paper_records):
    return post_cal(client, paper_records)["id"]


@pytest.mark.parametrize("body, status, message", [
    (b'{"pairs": [{"u": 1, "v": ', 400, "malformed JSON"),
    (b'not json at all', 400, "malformed JSON"),
    (b'[1, 2, 3]', 422, "must be a JSON object"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4}]}', 422, "pairs[0].z: missing field"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": "3", "y": 4, "z": 5}]}', 422, "pairs[0].x is not a number ('3')"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": true, "y": 4, "z": 5}]}', 422, "pairs[0].x is not a number (True)"),
    (b'{"pairs": [{"u": NaN, "v": 2, "x": 3, "y": 4, "z": 5}]}', 422, "pairs[0].u is nan; every value must be a finite number"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": -Infinity, "z": 5}]}', 422, "pairs[0].y is -inf"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 1e999, "z": 5}]}', 422, "pairs[0].y is inf"),
    (b'{"pairs": [], "model": "paper"}', 422, "'pairs' is empty"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4, "z": 5}, {"u": 9, "v": 2, "x": 7, "y": 4, "z": 5}], '
     b'"model": "paper"}', 422, "model 'paper' needs at least 3 pairs; got 2"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4, "z": 5}, {"u": 9, "v": 2, "x": 7, "y": 4, "z": 5}]}', 422,
     "pairs; got 2"),
    (b'{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4, "z": 5}], "colour": "red"}', 422, "colour: unknown field"),
    (b'', 422, "request body is missing"),
])
def test_bad_calibration_requests(client, body, status, message):
    r = raw(client, "POST", "/api/calibrations", body)
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    assert client.get("/api/health").status_code == 200           # still serving


def test_bad_choices_and_geometry(client, paper_records):
    def err(**kw):
        r = client.post("/api/calibrations", json={"pairs": paper_records, **kw})
        assert r.status_code == 422, r.text
        return r.json()["detail"]
    assert err(model="nonesuch").startswith("unknown model 'nonesuch'; choose one of")
    assert err(optimizer="gradient-magic").startswith("unknown optimizer 'gradient-magic'")
    # NaN inside free-form settings (httpx will not send NaN, so the body is written by hand)
    r = raw(client, "POST", "/api/calibrations",
            json.dumps({"pairs": paper_records, "settings": {"w": 1}}).replace('"w": 1', '"w": NaN').encode())
    assert r.status_code == 422 and r.json()["detail"] == "settings.w is nan; every value must be a finite number"
    if "pso" in eyetohand.OPTIMIZERS:
        assert "unknown pso setting 'bogus'" in err(optimizer="pso", settings={"bogus": 1})
    line = [{"u": float(i), "v": 2.0 * i, "x": float(i), "y": 3.0 * i, "z": 5.0} for i in range(6)]
    assert "collinear" in err(pairs=line)
    dup = paper_records[:4] + [dict(paper_records[0], id="again")]
    assert "duplicates the pair" in err(pairs=dup)
    assert err(seed="zero") == "seed is not a number ('zero')"


@pytest.mark.slow
@pytest.mark.parametrize("body, status, message", [
    (b'{"points": [{"u": 1, "v": ', 400, "malformed JSON"),
    (b'{"points": []}', 422, "points is empty"),
    (b'{"points": [{"u": 1}]}', 422, "points[0].v: missing field"),
    (b'{"points": [{"u": 1, "v": "2"}]}', 422, "points[0].v is not a number ('2')"),
    (b'{"points": [{"u": 1, "v": 2}, {"u": NaN, "v": 2}]}', 422, "points[1].u is nan"),
    (b'{"points": [{"u": 1, "v": 2}, {"u": 1, "v": 2, "z": Infinity}]}', 422, "points[1].z is inf"),
    (b'{"points": [{"u": 1, "v": 2}, {"u": 1, "v": 2, "z": 167.4166}]}', 422,
     "points[1].z: give z for every point or for none"),
    (b'{"points": [{"u": 1, "v": 2, "z": 20}]}', 422, "working height"),
    (b'{"pts": [{"u": 1, "v": 2}]}', 422, "points: missing field"),
])
def test_bad_map_requests(client, cid, body, status, message):
    r = raw(client, "POST", f"/api/calibrations/{cid}/map", body)
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    ok = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 1, "v": 2}]})
    assert ok.status_code == 200


def test_not_json_content_type(client, cid):
    for ctype in ("text/plain", "application/x-www-form-urlencoded", None):
        headers = {"content-type": ctype} if ctype else {}
        for path in (f"/api/calibrations/{cid}/map", "/api/calibrations"):
            r = client.post(path, content=b'{"points": [{"u": 1, "v": 2}]}', headers=headers)
            assert r.status_code == 422 and "Content-Type: application/json" in r.json()["detail"], (ctype, path)


def test_unknown_ids_are_404(client):
    for method, path, body in [("GET", "/api/calibrations/nope", None), ("GET", "/api/calibrations/nope/result", None),
                               ("DELETE", "/api/calibrations/nope", None),
                               ("POST", "/api/calibrations/nope/map", {"points": [{"u": 1, "v": 2}]}),
                               ("GET", "/api/jobs/nope", None), ("DELETE", "/api/jobs/nope", None),
                               ("GET", "/api/jobs/nope/events", None)]:
        r = client.request(method, path, json=body)
        assert r.status_code == 404, (method, path, r.text)
        assert "no " in r.json()["detail"] and "id" in r.json()["detail"]
    # an id that tries to leave the data folder is just unknown
    for cid in ("..%2F..%2Fetc%2Fpasswd", "..", ".hidden", "a" * 65):
        assert client.get(f"/api/calibrations/{cid}").status_code in (404, 422)


# --------------------------------------------------------------------------- size limit

def test_413_on_content_length_and_on_a_streamed_body(data_dir, paper_records):
    with TestClient(create_app(data_dir, max_body=4096), base_url=BASE) as c:
        big = json.dumps({"pairs": paper_records * 4}).encode()
        assert len(big) > 4096
        r = raw(c, "POST", "/api/calibrations", big)
        assert r.status_code == 413 and "over the limit of 4096 bytes" in r.json()["detail"]

        def chunks():
            for i in range(0, len(big), 1000):
                yield big[i:i + 1000]
        r = c.post("/api/calibrations", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413
        assert r.request.headers.get("transfer-encoding") == "chunked"
        small = post_cal(c, paper_records[:6])                 # under the limit: served
        assert small["metrics"]["n"] == 6


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    """The app on real uvicorn (loopback, free port), for what only a socket shows."""
    from conftest import start_server
    base, stop = start_server(create_app(tmp_path_factory.mktemp("live"), max_body=4096), timeout=10)
    yield int(base.rsplit(":", 1)[1])
    stop()


def test_413_for_chunked_body_on_a_real_socket_and_server_keeps_serving(live_server):
    conn = http.client.HTTPConnection("127.0.0.1", live_server, timeout=5)
    conn.putrequest("POST", "/api/calibrations")
    conn.putheader("Content-Type", "application/json")
    conn.putheader("Transfer-Encoding", "chunked")
    conn.endheaders()
    try:
        for _ in range(10):
            chunk = b"[" + b" " * 998 + b"]"
            conn.send(b"%x\r\n%s\r\n" % (len(chunk), chunk))
        conn.send(b"0\r\n\r\n")
    except (BrokenPipeError, ConnectionResetError):
        pass                                       # the server may cut us off once it has answered
    r = conn.getresponse()
    assert r.status == 413 and "over the limit" in json.loads(r.read())["detail"]
    conn.close()
    c2 = http.client.HTTPConnection("127.0.0.1", live_server, timeout=5)
    c2.request("GET", "/api/health")
    r = c2.getresponse()
    assert r.status == 200 and json.loads(r.read())["status"] == "ok"
    c2.request("GET", "/api/health", headers={"Host": "attacker.example:80"})
    r = c2.getresponse()
    assert r.status == 400 and "not allowed" in json.loads(r.read())["detail"]


# --------------------------------------------------------------------------- Host check and token

@pytest.mark.parametrize("host, ok", [
    ("localhost", True), ("localhost:8000", True), ("127.0.0.1", True), ("127.0.0.1:1", True),
    ("127.45.6.7:8000", True), ("[::1]:8000", True), ("[::1]", True),
    ("evil.example", False), ("evil.example:8000", False), ("127.0.0.1.evil.example", False),
    ("localhost.evil.example", False), ("192.168.1.10:8000", False), ("0.0.0.0:8000", False),
    ("[::ffff:7f00:1]:80", False), ("", False),
])
def test_host_header_check(client, host, ok):
    r = client.get("/api/health", headers={"host": host})
    assert (r.status_code == 200) is ok, (host, r.status_code)
    if not ok:
        assert r.status_code == 400 and "DNS-rebinding" in r.json()["detail"]


@pytest.mark.parametrize("origin, ok", [
    (None, True), ("http://127.0.0.1:8000", True), ("http://localhost:5000", True), ("http://[::1]:8000", True),
    ("https://evil.example", False), ("http://127.0.0.1.evil.example", False), ("null", False),
])
def test_origin_check_blocks_other_sites(client, cid, origin, ok):
    headers = {"origin": origin} if origin else {}
    r = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 1, "v": 2}]}, headers=headers)
    assert r.status_code == (200 if ok else 403), (origin, r.text)
    if not ok:
        assert "cross-origin request" in r.json()["detail"]


def test_token_mode(data_dir):
    token = "s3cret-token-0123456789"
    app = create_app(data_dir, token=token, allowed_hosts=("192.168.1.10",))
    with TestClient(app, base_url="http://192.168.1.10:8000") as c:
        assert c.get("/api/health").status_code == 401
        assert c.get("/").status_code == 401
        assert c.get("/api/health", headers={"authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/health", headers={"x-eyetohand-token": token[:-1]}).status_code == 401
        assert c.get("/api/health", headers={"authorization": f"Bearer {token}"}).status_code == 200
        assert c.get("/api/health", headers={"x-eyetohand-token": token}).status_code == 200
        # the bound address is accepted with the token; other names are not, token or not
        assert c.get("/api/health", headers={"x-eyetohand-token": token, "host": "localhost"}).status_code == 200
        assert c.get("/api/health", headers={"x-eyetohand-token": token, "host": "evil.example"}).status_code == 400
        # a browser: /?token= once, then the cookie
        r = c.get(f"/?token={token}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        assert "HttpOnly" in r.headers["set-cookie"] and "SameSite=Strict" in r.headers["set-cookie"]
        assert c.get("/api/health").status_code == 200             # cookie kept by the client
        c.cookies.clear()
        assert c.get("/?token=wrong", follow_redirects=False).status_code == 401
        assert c.get("/api/health").status_code == 401


def test_serve_refuses_a_public_address_without_token(capsys, tmp_path):
    assert cli_main(["serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--token" in err and "Traceback" not in err
    assert cli_main(["serve", "--host", "192.168.1.10", "--token", "short", "--data-dir", str(tmp_path)]) == 2
    assert "at least 16 characters" in capsys.readouterr().err
    assert cli_main(["serve", "--port", "70000", "--data-dir", str(tmp_path)]) == 2
    assert cli_main(["serve", "--host", "192.168.1.10", "--token", "has space; and=semicolon1234",
                     "--data-dir", str(tmp_path)]) == 2
    assert "letters, digits" in capsys.readouterr().err


# --------------------------------------------------------------------------- jobs

def wait_job(client, jid, timeout=25.0):
    seen = []
    t0 = time.monotonic()
    while True:
        j = client.get(f"/api/jobs/{jid}").json()
        seen.append(j["generation"])
        if j["state"] in ("done", "failed", "cancelled"):
            return j, seen
        assert time.monotonic() - t0 < timeout, "job did not finish"
        time.sleep(0.02)


needs_pso = pytest.mark.skipif("pso" not in eyetohand.OPTIMIZERS, reason="pso optimizer not in this tree")


@needs_pso
def test_job_progress_until_done_matches_the_library(client, paper_records):
    settings = {"preset": "scaled", "n_particles": 40, "n_generations": 60, "patience": 60}
    body = {"pairs": paper_records, "model": "paper", "optimizer": "pso", "seed": 7, "settings": settings}
    r = client.post("/api/jobs", json=body)
    assert r.status_code == 202 and r.json()["state"] in ("queued", "running", "done")
    j, seen = wait_job(client, r.json()["id"])
    assert j["state"] == "done", j
    assert seen == sorted(seen)                                   # generations only go up
    assert j["n_generations"] == 60 and j["generation"] == len(j["history"]) <= 60
    assert all(b <= a + 1e-15 for a, b in zip(j["history"], j["history"][1:]))   # best-so-far never rises
    view = client.get(f"/api/calibrations/{j['result']}/result").json()
    direct = calibrate(pairs_from_records({"pairs": paper_records}), model="paper", optimizer="pso", seed=7,
                       settings=settings)
    assert view["metrics"]["rms"] == direct.metrics["rms"]       # same seed: bit-identical
    assert view["history"] == pytest.approx(direct.history, rel=0, abs=0)
    # the progress callback reports the swarm's objective, the stored history its exact re-evaluation
    assert j["history"] == pytest.approx(view["history"], rel=1e-9)
    assert client.get(f"/api/jobs/{j['id']}?since=10").json()["history"] == j["history"][10:]
    assert any(x["id"] == j["id"] for x in client.get("/api/jobs").json())


@needs_pso
def test_job_event_stream(client, paper_records):
    body = {"pairs": paper_records, "optimizer": "pso", "seed": 1,
            "settings": {"preset": "scaled", "n_particles": 30, "n_generations": 40, "patience": 40}}
    jid = client.post("/api/jobs", json=body).json()["id"]
    events = []
    with client.stream("GET", f"/api/jobs/{jid}/events") as s:
        assert s.headers["content-type"].startswith("text/event-stream")
        name = None
        for line in s.iter_lines():
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                events.append((name, json.loads(line[6:])))
                if name == "end":
                    break
    assert events[-1][0] == "end" and events[-1][1]["state"] == "done"
    final = events[-1][1]
    # the progress events' history pieces join up to the final history
    pieces: list[float] = []
    for name, snap in events[:-1]:
        assert name == "progress" and snap["history_from"] == len(pieces)
        pieces += snap["history"]
    assert pieces == final["history"][:len(pieces)]
    assert client.get(f"/api/calibrations/{final['result']}").status_code == 200


@needs_pso
def test_job_cancel_and_validation_up_front(client, paper_records):
    r = client.post("/api/jobs", json={"pairs": paper_records[:2], "optimizer": "pso"})
    assert r.status_code == 422 and "at least 3 pairs" in r.json()["detail"]
    r = client.post("/api/jobs", json={"pairs": paper_records, "optimizer": "pso", "settings": {"n_particles": 0}})
    assert r.status_code == 422 and "n_particles" in r.json()["detail"]
    body = {"pairs": paper_records, "optimizer": "pso", "settings": {"n_generations": 100000, "patience": 100000}}
    jid = client.post("/api/jobs", json=body).json()["id"]
    t0 = time.monotonic()
    while client.get(f"/api/jobs/{jid}").json()["generation"] < 2:
        assert time.monotonic() - t0 < 20
        time.sleep(0.02)
    assert client.delete(f"/api/jobs/{jid}").status_code == 200
    j, _ = wait_job(client, jid)
    assert j["state"] == "cancelled" and j["result"] is None
    assert client.get("/api/health").status_code == 200


# --------------------------------------------------------------------------- later library parts, when present

@pytest.mark.skipif(not hasattr(eyetohand, "MODELS") or "affine" not in eyetohand.MODELS,
                    reason="robust fitting needs the affine model")
def test_outlier_flags_are_the_planted_ones(client):
    pytest.importorskip("eyetohand.fitting.outliers")
    recs = synthetic_records(20, seed=5)
    rng = np.random.default_rng(11)
    for r in recs:                                   # 0.01 mm of seeded noise on every pair
        r["x"] += float(rng.normal(0, 0.01))
        r["y"] += float(rng.normal(0, 0.01))
    planted = {"p3", "p11"}
    for r in recs:
        if r["id"] in planted:
            r["x"] += 4.0                            # a mis-detection: 4 mm off
    view = post_cal(client, recs, model="affine", outliers="auto")
    assert {r["id"] for r in view["residuals"] if r["outlier"]} == planted
    assert {r["id"] for r in view["diagnostics"]["outliers"]["rejected"]} == planted
    assert client.get("/api/features").json()["outliers"][0] == "none"


def test_auto_model_reports_its_selection(client, paper_records):
    pytest.importorskip("eyetohand.fitting.choice")
    r = client.post("/api/calibrations", json={"pairs": paper_records})      # the library's default model
    assert r.status_code == 201, r.text
    view = r.json()
    sel = view["diagnostics"]["selection"]
    assert view["model"] == sel["chosen"] and sel["candidates"]
    direct = calibrate(pairs_from_records({"pairs": paper_records}))
    assert view["model"] == direct.model.kind and view["metrics"]["rms"] == direct.metrics["rms"]


def test_detect_endpoint_needs_the_image_workflow(client):
    import importlib.util
    files = [("images", ("a.png", b"\x89PNG not really", "image/png")), ("robot", ("robot.csv", b"image,x,y,z\n", "text/csv"))]
    r = client.post("/api/detect", files=files)
    if importlib.util.find_spec("eyetohand.imaging.pairing") is None:
        assert r.status_code == 501 and "no target detection" in r.json()["detail"]
        assert client.get("/api/features").json()["detect"] is False
    else:
        assert r.status_code == 422 and "/tmp" not in r.json()["detail"], r.text


def test_detect_pairs_rendered_images_with_the_robot_log(client):
    """Rendered targets with exact centres; the pairs must hold those centres (0.1 px) and the
    logged robot positions, and the image without a target must be reported, not paired."""
    pytest.importorskip("eyetohand.imaging.pairing")
    render = pytest.importorskip("eyetohand.simulate.render")
    import cv2
    rng = np.random.default_rng(21)
    centres = rng.uniform([90, 90], [550, 390], size=(6, 2))
    files, log = [], ["image,x,y,z"]
    for i, (u, v) in enumerate(centres):
        img, truth = render.render_target(center=(float(u), float(v)), radius=12.0, blur=0.8, noise=1.0, seed=i)
        assert truth["u"] == pytest.approx(u)
        ok, png = cv2.imencode(".png", img)
        files.append(("images", (f"pos_{i:02d}.png", png.tobytes(), "image/png")))
        x, y, z = truth_to_robot(u, v)
        log.append(f"pos_{i:02d}.png,{x!r},{y!r},{z!r}")
    empty, _ = render.render_target(center=None, seed=99)
    files.append(("images", ("pos_99.png", cv2.imencode(".png", empty)[1].tobytes(), "image/png")))
    log.append("pos_99.png,1.0,2.0,120.5")
    files.append(("robot", ("robot.csv", ("\n".join(log) + "\n").encode(), "text/csv")))
    r = client.post("/api/detect", files=files)
    assert r.status_code == 200, r.text
    out = r.json()
    got = {p["id"]: p for p in out["pairs"]}
    assert sorted(got) == [f"pos_{i:02d}.png" for i in range(6)]
    for i, (u, v) in enumerate(centres):
        p = got[f"pos_{i:02d}.png"]
        assert (p["u"], p["v"]) == pytest.approx((u, v), abs=0.1)
        assert (p["x"], p["y"], p["z"]) == pytest.approx(truth_to_robot(u, v), abs=1e-12)
    skipped = {s["image"]: s["reason"] for s in out["report"]["skipped"]}
    assert list(skipped) == ["pos_99.png"] and skipped["pos_99.png"] != "ok"
    assert {d["image"]: d["status"] for d in out["detections"]}["pos_99.png"] == skipped["pos_99.png"]
    # and they calibrate
    view = post_cal(client, out["pairs"], model="affine" if "affine" in eyetohand.MODELS else "paper")
    assert view["metrics"]["n"] == 6


def truth_to_robot(u: float, v: float) -> tuple[float, float, float]:
    x, y, z = truth(np.array([[u, v]]))[0]
    return float(x), float(y), float(z)


def test_no_cdn_documentation_pages(client):
    assert client.get("/docs").status_code == 404 and client.get("/redoc").status_code == 404
    assert client.get("/openapi.json").status_code == 200


@needs_pso
def test_too_many_jobs_is_429(data_dir, paper_records):
    with TestClient(create_app(data_dir, max_jobs=1), base_url=BASE) as c:
        body = {"pairs": paper_records, "model": "paper", "optimizer": "pso",
                "settings": {"n_generations": 100000, "patience": 100000, "n_particles": 20}}
        ids = []
        for _ in range(8):
            r = c.post("/api/jobs", json=body)
            assert r.status_code == 202
            ids.append(r.json()["id"])
        r = c.post("/api/jobs", json=body)
        assert r.status_code == 429 and "8 jobs are queued or running" in r.json()["detail"]
        states = {c.get(f"/api/jobs/{j}").json()["state"] for j in ids}
        assert states <= {"queued", "running"} and "queued" in states      # one worker: the rest wait
        for j in ids:
            c.delete(f"/api/jobs/{j}")
        for j in ids:
            assert wait_job(c, j)[0]["state"] == "cancelled"
        assert c.post("/api/jobs", json={**body, "settings": {"n_generations": 3}}).status_code == 202


def test_corrected_kind_by_name_maps_as_the_library(client):
    """A residual-corrected kind listed by /api/models fits through the service as calibrate() fits it."""
    pairs = eyetohand.data.datasets.paper().calibration
    r = client.post("/api/calibrations", json={"pairs": pairs.to_records(), "model": "homography+rbf",
                                               "optimizer": "lsq", "outliers": "none"})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    want = eyetohand.calibrate(pairs, model="homography+rbf", optimizer="lsq", outliers="none")
    uv = [[500.0, 600.0], [900.0, 1100.0]]
    got = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": u, "v": v} for u, v in uv]}).json()
    xyz = np.array([[p["x"], p["y"], p["z"]] for p in got["points"]])
    np.testing.assert_allclose(xyz, want.map(np.array(uv)), rtol=0, atol=1e-9)


def test_export_endpoint_and_the_choice_restricted_to_opencv(client, tmp_path):
    """GET /api/calibrations/{id}/export is `eyetohand export` over HTTP: the library's text byte for
    byte, as an attachment; a model the format cannot express is refused with the library's message
    (422); POST with `exportable` chooses among the models the format can express, and says what that
    costs."""
    import cv2
    from eyetohand.exchange.export import render
    pairs = eyetohand.data.datasets.paper().calibration
    r = client.post("/api/calibrations", json={"pairs": pairs.to_records()})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    assert r.json()["model"] == "homography+rbf"
    cal = Calibration.from_dict(client.get(f"/api/calibrations/{cid}").json())
    bad = client.get(f"/api/calibrations/{cid}/export", params={"format": "opencv"})
    assert bad.status_code == 422
    assert bad.json()["detail"] == ("format 'opencv' cannot express model 'homography+rbf' exactly: a residual "
                                    "correction (a sum of Gaussian radial basis functions of the pixel) is no OpenCV "
                                    "function; use format 'json' (its parameters and formula) or 'lut' (a lookup "
                                    "table)")
    js = client.get(f"/api/calibrations/{cid}/export", params={"format": "json"})
    assert js.status_code == 200 and js.headers["content-type"].startswith("application/json")
    assert js.headers["content-disposition"] == f'attachment; filename="{cid}-json.json"'
    assert js.text == render(cal, "json")[0]
    lut = client.get(f"/api/calibrations/{cid}/export", params={"format": "lut", "step": 25})
    assert lut.status_code == 200 and lut.text == render(cal, "lut", step=25.0)[0]
    for params, message in (({"format": "xml"}, "unknown export format 'xml'"),
                            ({"format": "json", "step": 3}, "format 'json' takes no option 'step'"),
                            ({"format": "lut", "width": 1280}, "width and height: give both"),
                            ({"format": "lut", "step": 0}, "`step` must be a positive number of pixels")):
        r = client.get(f"/api/calibrations/{cid}/export", params=params)
        assert r.status_code == 422 and message in r.json()["detail"], (params, r.text)
    assert client.get("/api/calibrations/nope/export", params={"format": "json"}).status_code == 404

    r = client.post("/api/calibrations", json={"pairs": pairs.to_records(), "exportable": "opencv"})
    assert r.status_code == 201, r.text
    view = r.json()
    sel = view["diagnostics"]["selection"]
    assert view["model"] == "homography" and sel["exportable"] == "opencv" and sel["unrestricted"] == "homography+rbf"
    assert "the unrestricted choice would be homography+rbf with CV rms 0.01987 mm" in sel["reason"]
    yml = client.get(f"/api/calibrations/{view['id']}/export", params={"format": "opencv"})
    assert yml.status_code == 200 and yml.headers["content-disposition"].endswith('-opencv.yml"')
    (tmp_path / "c.yml").write_text(yml.text)
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_READ)
    H = fs.getNode("pixel_to_robot").mat()
    uv = np.array([[500.0, 600.0], [900.0, 1100.0]])
    want = eyetohand.calibrate(pairs, exportable="opencv").map(uv)[:, :2]
    np.testing.assert_allclose(cv2.perspectiveTransform(uv.reshape(-1, 1, 2), H).reshape(-1, 2), want, rtol=0,
                               atol=1e-9)
    # checked before any job is queued
    for body, message in (({"exportable": "yaml"}, "`exportable` must be one of opencv, json, lut"),
                          ({"exportable": "opencv", "model": "poly2"}, "cannot express model 'poly2' exactly")):
        r = client.post("/api/jobs", json={"pairs": pairs.to_records(), **body})
        assert r.status_code == 422 and message in r.json()["detail"], r.text


# --------------------------------------------------------------------------- tool angles and the map's domain
def test_map_with_rz_on_a_calibration_without_angles_is_refused(client, paper_records):
    """The paper pairs have no rz: /map with rz = 30 answered the reference angle's position (200);
    now 422 with the library's sentence, for the calibration's map and its cell's."""
    from eyetohand.fitting.rotation import angle_refusal
    assert client.post("/api/cells", json={"name": "no-angles"}).status_code == 201
    cid = post_cal(client, paper_records, model="homography", cell="no-angles")["id"]
    pts = [{"u": 700.0, "v": 800.0, "rz": 0.0}, {"u": 650.0, "v": 900.0, "rz": 30.0}]
    for path in (f"/api/calibrations/{cid}/map", "/api/cells/no-angles/map"):
        r = client.post(path, json={"points": [{"u": 700.0, "v": 800.0, "rz": 30.0}]})
        assert r.status_code == 422 and r.json()["detail"] == "points[0]: " + angle_refusal(30.0, None), r.text
        r = client.post(path, json={"points": pts})
        assert r.status_code == 422 and r.json()["detail"] == "points[0]: " + angle_refusal(0.0, None)
        assert client.post(path, json={"points": [{"u": 700.0, "v": 800.0}]}).status_code == 200


def test_target_on_axis_through_the_service(client, paper_records):
    r = client.post("/api/calibrations", json={"pairs": paper_records, "model": "homography", "target_on_axis": True})
    assert r.status_code == 201, r.text
    view = r.json()
    assert view["target_on_axis"] is True and view["tool_angle"].startswith("tool angle: the target was declared")
    cid = view["id"]
    cal = Calibration.from_dict(client.get(f"/api/calibrations/{cid}").json())
    assert cal.target_on_axis
    a = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 700.0, "v": 800.0, "rz": 30.0}]}).json()
    b = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 700.0, "v": 800.0}]}).json()
    assert a == b and a["points"][0]["x"] == cal.map([700.0, 800.0])[0]
    # refused at once with pairs whose tool angles estimate the offset (not in a job that fails later)
    from eyetohand.simulate import CELLS
    rot, _ = CELLS["paper-like"]().rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    for path in ("/api/calibrations", "/api/jobs"):
        r = client.post(path, json={"pairs": rot.to_records(), "target_on_axis": True})
        assert r.status_code == 422 and "the pairs hold poses at 6 tool angles" in r.json()["detail"], r.text
    plain = client.post("/api/calibrations", json={"pairs": paper_records, "model": "homography"}).json()
    assert plain["target_on_axis"] is False and plain["tool_angle"] is None


def test_map_refuses_a_pixel_beyond_the_homographys_horizon(client, paper_records):
    cid = post_cal(client, paper_records, model="homography")["id"]
    cal = Calibration.from_dict(client.get(f"/api/calibrations/{cid}").json())
    with pytest.raises(eyetohand.core.errors.MappingError) as exc:
        cal.map([-1e6, 800.0])
    r = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 700.0, "v": 800.0}, {"u": -1e6, "v": 800.0}]})
    assert r.status_code == 422 and r.json()["detail"] == "points[1]: " + exc.value.reason
    assert "beyond the horizon of the homography" in exc.value.reason
    # a pixel far out on its near side maps, flagged outside the calibrated area
    r = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": -1e5, "v": 800.0}]})
    assert r.status_code == 200 and r.json()["points"][0]["inside"] is False


def test_map_refuses_a_position_that_is_not_finite(client, paper_records):
    """Inside its domain a map can still overflow far out (a cubic polynomial at u = 1e150)."""
    cid = post_cal(client, paper_records, model="poly3", outliers="none")["id"]
    r = client.post(f"/api/calibrations/{cid}/map", json={"points": [{"u": 700.0, "v": 800.0}, {"u": 1e150, "v": 800.0}]})
    assert r.status_code == 422 and r.json()["detail"] == ("points[1] maps to a position that is not finite (the "
                                                           "calibration is singular there); it cannot be mapped")
