"""End to end in real headless Chromium (Debian's /usr/bin/chromium driven by Playwright).

The service runs on uvicorn in a thread (loopback, free port, temporary data
folder).  The browser loads the bundled paper data, runs a calibration,
and the page must show what the API and the library say: 16 table rows, the
rms the API reports, the residual plot, a mapped point equal to
``Calibration.map`` within 1e-4 mm, and a download that loads with
``Calibration.load``.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import httpx
import numpy as np
import pytest

from eyetohand import Calibration
from eyetohand.service import create_app

pytestmark = pytest.mark.browser      # headless Chromium: not in make test-quick

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from conftest import start_server
    data = tmp_path_factory.mktemp("browser-data")
    base, stop = start_server(create_app(data))
    yield base, data
    stop()


@pytest.fixture(scope="module")
def browser():
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install -y chromium; .ci/run does)")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture()
def page(browser):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    pg = ctx.new_page()
    # file-chooser interception on from the start: Playwright turns it on when the first listener is
    # added, by a message it does not wait for, so a Space pressed right after expect_file_chooser()
    # could reach Chromium first and open no interceptable chooser (test_keyboard_only failed 1 in 6)
    pg.on("filechooser", lambda chooser: None)
    pg.set_default_timeout(20_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors
    yield pg
    ctx.close()


def test_calibrate_plot_map_download(server, page, tmp_path):
    base, data_dir = server
    page.goto(base + "/")
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    assert page.text_content("#pairs-status").startswith("16 pairs loaded")
    page.select_option("#model", "paper")
    page.select_option("#optimizer", "pso")
    if page.is_visible("#outliers"):
        page.select_option("#outliers", "none")
    page.click("#run")
    page.wait_for_selector("#results-card:not([hidden])")
    page.wait_for_function("() => document.querySelectorAll('#results-table tbody tr').length === 16")
    assert page.locator("#results-table tbody tr").count() == 16
    assert page.text_content("#run-status").startswith("done")

    cid = page.text_content("#result-id").strip()
    api = httpx.get(f"{base}/api/calibrations/{cid}/result").json()
    rms = api["metrics"]["rms"]
    assert page.text_content("#sum-rms").strip() == f"{rms:.4f} mm"
    # the table holds the API's residuals, row by row
    cells = page.eval_on_selector_all("#results-table tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))")
    for row, res in zip(cells, api["residuals"]):
        assert row[0] == res["id"]
        assert float(row[6]) == pytest.approx(res["norm"], abs=5e-5)

    # the plots: 16 calibration pixels with arrows and the convex hull; the fitness curve of the PSO
    assert page.locator("#residual-svg g.pt").count() == 16
    assert page.locator("#residual-svg g.pt line").count() == 16
    assert page.locator("#residual-svg polygon.hull").count() == 1
    assert page.locator("#fitness-plot polyline.fitness-line").count() == 1
    n_gen = len(api["history"])
    assert n_gen > 0
    pts = page.get_attribute("#fitness-plot polyline.fitness-line", "points").split()
    assert len(pts) == n_gen

    # map a point by typing it
    cal = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{cid}").json())
    uv = (812.5, 903.25)
    page.fill("#map-u", str(uv[0]))
    page.fill("#map-v", str(uv[1]))
    page.click("#map-btn")
    page.wait_for_function("() => document.querySelector('#map-x').textContent !== '–'")
    want = cal.map(np.array([uv]))[0]
    assert float(page.text_content("#map-x")) == pytest.approx(want[0], abs=1e-4)
    assert float(page.text_content("#map-y")) == pytest.approx(want[1], abs=1e-4)
    assert float(page.text_content("#map-zout")) == pytest.approx(want[2], abs=1e-4)

    # a height the calibration does not cover: the library's message, shown
    page.fill("#map-z", "10")
    page.click("#map-btn")
    page.wait_for_selector("#map-status.error")
    assert "working height" in page.text_content("#map-status")

    # download the calibration file
    with page.expect_download() as dl:
        page.click("#download")
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    loaded = Calibration.load(path)
    assert loaded.metrics["rms"] == rms
    from eyetohand.registry import Registry, sqlite_url
    reg = Registry(sqlite_url(data_dir))
    assert path.read_text() == reg.text(cid)                  # the file as the registry holds it
    reg.close()
    np.testing.assert_allclose(loaded.map(np.array([uv])), cal.map(np.array([uv])), atol=1e-12)

    # the stored list shows it
    assert page.locator(f"#stored tbody tr[data-id='{cid}']").count() == 1

    shot = os.environ.get("EYETOHAND_SCREENSHOT") or str(tmp_path / "page.png")
    page.screenshot(path=shot, full_page=True)
    assert Path(shot).stat().st_size > 10_000
    assert page.errors == []


def test_bad_csv_is_reported_with_its_line(server, page, tmp_path):
    base, _ = server
    page.goto(base + "/")
    page.click("#toggle-paste")
    page.fill("#paste-text", "u,v,x,y,z\n1,2,3,4,5\n6,7,8,12;5,9\n")
    page.click("#parse-paste")
    page.wait_for_selector("#pairs-status.error")
    assert page.text_content("#pairs-status") == "pasted.csv line 3: column 'y' is not a number ('12;5')"
    assert page.is_disabled("#run")
    # a good file, uploaded
    import eyetohand
    csv = tmp_path / "cell.csv"
    eyetohand.datasets.paper().calibration.subset(range(10)).to_csv(csv)
    page.set_input_files("#csv-file", str(csv))
    page.wait_for_selector("#pairs-status.ok")
    assert page.text_content("#pairs-status").startswith("10 pairs loaded from cell.csv")
    assert page.is_enabled("#run")
    assert page.errors == []


def test_paper_comparison(server, page):
    base, _ = server
    feats = httpx.get(f"{base}/api/features").json()
    page.goto(base + "/")
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    if not feats["paper_compare"]:
        assert page.is_hidden("#compare-card")
        return
    page.click("#compare-run")
    page.wait_for_selector("#compare-table")
    res = httpx.get(f"{base}/api/paper/compare?seed=0&preset=paper", timeout=60).json()
    n_check = len(res["check"]["ids"])
    assert page.locator("#compare-table tbody tr").count() == n_check
    assert page.locator("#compare-svg rect[fill-opacity]").count() == sum(
        sum(v is not None for v in m["norm"]) for m in res["methods"]) + len(res["methods"])
    shown = page.eval_on_selector_all("#compare-summary tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))")
    assert [r[0] for r in shown] == [m["label"] for m in res["methods"]]
    for r, m in zip(shown, res["methods"]):
        assert float(r[2]) == pytest.approx(m["summary"]["rms"], abs=5e-5)
    assert page.errors == []


def test_token_mode_page_works_after_opening_the_token_link(browser, tmp_path):
    from conftest import start_server
    token = "browser-token-0123456789"
    base, stop = start_server(create_app(tmp_path, token=token))
    port = int(base.rsplit(":", 1)[1])
    try:
        ctx = browser.new_context()
        pg = ctx.new_page()
        pg.set_default_timeout(20_000)
        assert pg.goto(f"http://127.0.0.1:{port}/").status == 401
        pg.goto(f"http://127.0.0.1:{port}/?token={token}")
        assert pg.url == f"http://127.0.0.1:{port}/"                 # the token left the address bar
        pg.wait_for_function("() => document.querySelector('#health').textContent.startsWith('service')")
        pg.click("#load-paper")
        pg.wait_for_selector("#pairs-status.ok")
        pg.select_option("#model", "paper")
        pg.select_option("#optimizer", "none")
        pg.click("#run")
        pg.wait_for_function("() => document.querySelectorAll('#results-table tbody tr').length === 16")
        ctx.close()
    finally:
        stop()


def test_live_fitness_curve_and_cancel(server, page):
    base, _ = server
    page.goto(base + "/")
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    page.select_option("#model", "paper")
    page.select_option("#optimizer", "pso")
    page.fill("#settings", '{"n_generations": 20000, "patience": 20000, "n_particles": 40}')
    page.click("#run")
    # while it runs: the status counts generations and the curve grows
    page.wait_for_function("() => /generation \\d+ \\/ 20000/.test(document.querySelector('#run-status').textContent)")
    page.wait_for_function("() => { const p = document.querySelector('#fitness-plot polyline');"
                           " return p && p.getAttribute('points').split(' ').length >= 5; }")
    n1 = len(page.get_attribute("#fitness-plot polyline", "points").split())
    page.wait_for_function(f"() => document.querySelector('#fitness-plot polyline').getAttribute('points').split(' ').length > {n1}")
    page.click("#cancel")
    page.wait_for_function("() => document.querySelector('#run-status').textContent === 'cancelled.'")
    assert page.is_enabled("#run")
    jobs = httpx.get(f"{base}/api/jobs").json()
    assert jobs[0]["state"] == "cancelled" and 0 < jobs[0]["generation"] < 20000
    assert page.errors == []


def test_images_and_robot_log_to_pairs(server, page, tmp_path):
    pytest.importorskip("eyetohand.workflow")
    render = pytest.importorskip("eyetohand.simulate.render")
    import cv2
    base, _ = server
    rng = np.random.default_rng(4)
    centres = rng.uniform([90, 90], [550, 390], size=(5, 2))
    paths, log = [], ["image,x,y,z"]
    for i, (u, v) in enumerate(centres):
        img, _ = render.render_target(center=(float(u), float(v)), radius=12.0, blur=0.8, noise=1.0, seed=i)
        p = tmp_path / f"shot_{i}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
        log.append(f"shot_{i}.png,{0.2 * u + 10:.4f},{-0.2 * v + 600:.4f},150.0")
    blank, _ = render.render_target(center=None, seed=7)
    cv2.imwrite(str(tmp_path / "shot_blank.png"), blank)
    paths.append(str(tmp_path / "shot_blank.png"))
    log.append("shot_blank.png,1,2,150.0")
    (tmp_path / "robot.csv").write_text("\n".join(log) + "\n")
    page.goto(base + "/")
    page.wait_for_selector("#detect-box:not([hidden])")
    page.set_input_files("#det-images", paths)
    page.set_input_files("#det-robot", str(tmp_path / "robot.csv"))
    page.click("#det-run")
    page.wait_for_selector("#pairs-status.ok")
    status = page.text_content("#pairs-status")
    assert status.startswith("5 pairs loaded from 6 images and robot.csv") and "Left out: shot_blank.png" in status
    # each image is shown with its detection drawn over it, where the library found the target
    page.wait_for_function("() => document.querySelectorAll('#detect-overlay figure').length === 6")
    circles = page.eval_on_selector_all(
        "#detect-overlay figure", "fs => fs.map(f => [f.dataset.image, f.querySelectorAll('image').length,"
        " f.querySelector('circle.det-circle') && [+f.querySelector('circle').getAttribute('cx'), +f.querySelector('circle').getAttribute('cy')]])")
    found = {name: c for name, n_img, c in circles if c}
    assert all(n_img == 1 for _, n_img, _ in circles)
    assert set(found) == {f"shot_{i}.png" for i in range(5)}
    for i, (u, v) in enumerate(centres):
        assert np.hypot(found[f"shot_{i}.png"][0] - u, found[f"shot_{i}.png"][1] - v) < 1.0
    assert "shot_blank.png" in page.text_content("#detect-overlay figure[data-image='shot_blank.png'] figcaption")
    page.select_option("#optimizer", "none")
    page.click("#run")
    page.wait_for_function("() => document.querySelectorAll('#results-table tbody tr').length === 5")
    ids = page.eval_on_selector_all("#results-table tbody tr", "rows => rows.map(r => r.cells[0].textContent)")
    assert sorted(ids) == [f"shot_{i}.png" for i in range(5)]
    assert page.errors == []


def test_rotation_scene_tool_offset_and_commanded_position(server, page):
    """Pairs with a tool angle column pasted on the page: the tool offset is shown as the API has it,
    and a point mapped at a tool angle is the position the library commands there."""
    import io as _io
    from eyetohand.simulate import CELLS
    base, _ = server
    pairs, _ = CELLS["paper-like"]().rotation_pairs(offset=(20.0, -7.0), n_poses=5, seed=1)
    buf = _io.StringIO()
    buf.write("id,u,v,x,y,z,rz\n")
    for r in pairs.to_records():
        buf.write(",".join(str(r[k]) for k in ("id", "u", "v", "x", "y", "z", "rz")) + "\n")
    page.goto(base + "/")
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.click("#toggle-paste")
    page.fill("#paste-text", buf.getvalue())
    page.click("#parse-paste")
    page.wait_for_selector("#pairs-status.ok")
    page.select_option("#model", "auto")
    page.select_option("#optimizer", "lsq")
    page.click("#run")
    page.wait_for_selector("#results-card:not([hidden])")
    page.wait_for_selector("#sum-tool-offset")
    cid = page.text_content("#result-id").strip()
    view = httpx.get(f"{base}/api/calibrations/{cid}/result").json()
    dx, dy = view["tool_offset"]["offset"]
    assert abs(dx - 20.0) < 0.05 and abs(dy + 7.0) < 0.05
    assert f"dx {dx:.4f}" in page.text_content("#sum-tool-offset")
    page.fill("#map-u", "640")
    page.fill("#map-v", "480")
    page.fill("#map-rz", "90")
    page.fill("#map-angle", "30")
    page.click("#map-btn")
    page.wait_for_function("() => document.querySelector('#map-x').textContent !== '–'")
    cal = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{cid}").json())
    want = cal.map([[640.0, 480.0]], rz=90.0)[0]
    assert float(page.get_attribute("#map-x", "data-value")) == pytest.approx(want[0], abs=1e-9)
    assert float(page.get_attribute("#map-y", "data-value")) == pytest.approx(want[1], abs=1e-9)
    assert float(page.text_content("#map-robot-angle")) == pytest.approx(
        float(cal.robot_angle([[640.0, 480.0]], 30.0)[0]), abs=1e-3)
    assert page.errors == []


def _ready(page, base, path="/"):
    page.goto(base + path)
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")


def test_failed_paste_disables_run_and_says_the_old_pairs_are_gone(server, page):
    base, _ = server
    _ready(page, base)
    assert page.is_hidden("#cancel")                      # no job: no Cancel
    assert page.eval_on_selector("#cancel", "b => getComputedStyle(b).display") == "none"
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    assert page.is_enabled("#run")
    page.click("#toggle-paste")
    page.fill("#paste-text", "u,v,x,y,z\n1,2,3,4,5\n6,7,8,12;5,9\n")
    page.click("#parse-paste")
    page.wait_for_selector("#pairs-status.error")
    assert page.is_disabled("#run")
    assert "the 16 pairs from before were dropped" in page.text_content("#run-status")
    assert page.is_hidden("#cancel")
    assert page.errors == []


def _run(page, model, optimizer, outliers="none"):
    page.select_option("#model", model)
    page.select_option("#optimizer", optimizer)
    if page.is_visible("#outliers"):
        page.select_option("#outliers", outliers)
    old = page.text_content("#result-id") or ""
    page.click("#run")
    page.wait_for_function("old => { const s = document.querySelector('#run-status');"
                           " return s.textContent.startsWith('done:') && document.querySelector('#result-id').textContent !== old; }",
                           arg=old)
    cid = page.text_content("#result-id").strip()
    return cid


@pytest.mark.parametrize("model", ["paper", "affine"])
def test_least_squares_run_says_what_it_did_and_draws_no_generation_chart(server, page, model):
    base, _ = server
    _ready(page, base)
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    cid = _run(page, model, "lsq")
    o = httpx.get(f"{base}/api/calibrations/{cid}/result").json()["optimizer"]
    status = page.text_content("#run-status")
    assert "generations" not in status
    if o["status"] == 4:
        assert "the linear fit is already the least-squares minimum" in status
    else:
        m = re.search(r"least squares: converged in (\d+) evaluations, fitness (\d+\.\d+) → (\d+\.\d+)", status)
        assert m and int(m.group(1)) == o["nfev"]
        a, b = m.group(2), m.group(3)
        assert len(b.split(".")[1]) >= 5 - math.floor(math.log10(o["fitness"]))   # six significant digits at least
        assert float(a) == pytest.approx(o["fitness_start"], rel=1e-5) and float(b) == pytest.approx(o["fitness"], rel=1e-5)
        assert (a != b) == (o["fitness_start"] != o["fitness"])                  # a change is visible
    assert page.is_hidden("#fitness-box")
    assert page.text_content("#sum-optimizer") in status
    cid = _run(page, model, "none")
    assert "no optimizer: the linear fit is kept" in page.text_content("#run-status")
    assert page.is_hidden("#fitness-box")
    assert page.errors == []


def _paste(page, text):
    if page.is_hidden("#paste-box"):
        page.click("#toggle-paste")
    page.fill("#paste-text", text)
    page.click("#parse-paste")
    page.wait_for_selector("#pairs-status.ok")


def _paper_csv(scale=1.0, shift=None):
    import eyetohand
    pairs = eyetohand.datasets.paper().calibration
    lines = ["id,u,v,x,y,z"]
    for i, r in enumerate(pairs.to_records()):
        x = r["x"] + (shift or {}).get(i, 0.0)
        lines.append(f"{r['id']},{r['u']},{r['v']},{x * scale!r},{r['y'] * scale!r},{r['z'] * scale!r}")
    return "\n".join(lines) + "\n"


def test_outliers_do_not_shrink_the_inlier_arrows(server, page):
    base, _ = server
    _ready(page, base)
    _paste(page, _paper_csv(shift={3: 4.0, 11: -5.0}))
    cid = _run(page, "homography", "lsq", outliers="auto")
    view = httpx.get(f"{base}/api/calibrations/{cid}/result").json()
    out = {r["id"] for r in view["residuals"] if r["outlier"]}
    assert len(out) == 2
    lines = page.eval_on_selector_all(
        "#residual-svg g.pt line", "ls => ls.map(l => [l.closest('g').classList.contains('outlier'), l.getAttribute('class'),"
        " Math.hypot(l.x2.baseVal.value - l.x1.baseVal.value, l.y2.baseVal.value - l.y1.baseVal.value)])")
    inl = [n for o, _, n in lines if not o]
    outl = [(c, n) for o, c, n in lines if o]
    assert len(outl) == 2 and all(c == "dir-only" for c, _ in outl)
    # the longest inlier arrow is the full arrow length (9 % of the 640-unit plot), not an arrowhead
    assert max(inl) == pytest.approx(0.09 * 640, rel=1e-6)
    assert all(n == pytest.approx(0.09 * 640, rel=1e-6) for _, n in outl)
    legend = page.text_content("#plot-legend")
    assert "directions only" in legend and "longest inlier" in legend
    assert page.errors == []


def test_units_selected_on_the_page_are_shown_everywhere(server, page):
    base, _ = server
    _ready(page, base)
    page.select_option("#units", "m")
    _paste(page, _paper_csv(scale=1e-3))
    status = page.text_content("#pairs-status")
    assert "(robot units m)" in status and " mm" not in status and "z 0.16742 m" in status
    cid = _run(page, "homography", "lsq")
    view = httpx.get(f"{base}/api/calibrations/{cid}/result").json()
    assert view["units"] == "m"
    heads = page.eval_on_selector_all("#results-table thead th", "hs => hs.map(h => h.textContent)")
    assert heads[3:7] == ["dx (m)", "dy (m)", "dz (m)", "|e| (m)"]
    cells = page.eval_on_selector_all("#results-table tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))")
    for col, key in ((3, "dx"), (4, "dy"), (6, "norm")):
        shown = [row[col] for row in cells]
        assert all("e" not in c for c in shown)
        assert len({len(c.split(".")[1]) for c in shown}) == 1          # one precision per column
        for c, r in zip(shown, view["residuals"]):
            assert float(c) != 0.0 and float(c) == pytest.approx(r[key], rel=0.06, abs=1e-7)
    assert page.text_content("#sum-rms").endswith(" m")
    summary = page.eval_on_selector_all("#summary td", "ts => ts.map(t => t.textContent)")
    assert not [t for t in summary if " mm" in t or re.search(r"\de-?\d", t)]
    assert page.errors == []


def test_a_csv_given_as_an_image_is_named(server, page, tmp_path):
    base, _ = server
    _ready(page, base)
    (tmp_path / "robot.csv").write_text("image,x,y,z\nshot_0.png,1,2,3\n")
    page.set_input_files("#det-images", str(tmp_path / "robot.csv"))
    page.set_input_files("#det-robot", str(tmp_path / "robot.csv"))
    page.click("#det-run")
    page.wait_for_selector("#pairs-status.error")
    msg = page.text_content("#pairs-status")
    assert msg.startswith("robot.csv: not an image") and "a robot log goes in Robot log CSV" in msg
    assert "holds no images" not in msg
    from eyetohand.detect import IMAGE_EXTENSIONS
    assert page.evaluate("IMAGE_EXTENSIONS") == list(IMAGE_EXTENSIONS)
    assert page.is_disabled("#run")
    assert page.errors == []


def test_reload_keeps_inputs_result_and_reattaches_a_running_job(server, page):
    base, _ = server
    _ready(page, base)
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    cid = _run(page, "homography", "none")
    assert f"calibration={cid}" in page.url
    page.reload()
    page.wait_for_selector("#results-card:not([hidden])")
    assert page.text_content("#result-id").strip() == cid
    assert page.text_content("#pairs-status").startswith("16 pairs loaded from paper Table 1")
    assert page.input_value("#model") == "homography" and page.input_value("#optimizer") == "none"

    # a long PSO: reload while it runs, and the page follows the same job on the server
    page.select_option("#model", "paper")
    page.select_option("#optimizer", "pso")
    settings = '{"n_generations": 20000, "patience": 20000, "n_particles": 40}'
    page.fill("#settings", settings)
    page.fill("#seed", "3")
    page.click("#run")
    page.wait_for_function("() => /generation \\d+ \\/ 20000/.test(document.querySelector('#run-status').textContent)")
    jid = re.search(r"job=([^&]+)", page.url).group(1)
    page.reload()
    page.wait_for_function("() => /generation \\d+ \\/ 20000/.test(document.querySelector('#run-status').textContent)")
    assert page.input_value("#settings") == settings and page.input_value("#seed") == "3"
    assert page.input_value("#optimizer") == "pso"
    assert page.is_visible("#cancel") and page.is_disabled("#run")
    page.wait_for_function("() => { const p = document.querySelector('#fitness-plot polyline');"
                           " return p && p.getAttribute('points').split(' ').length >= 3; }")
    n_before = httpx.get(f"{base}/api/jobs/{jid}").json()["generation"]
    # the curve holds the job's whole history, from generation 1
    n_pts = len(page.get_attribute("#fitness-plot polyline", "points").split())
    assert n_pts >= min(n_before, 3)
    page.click("#cancel")
    page.wait_for_function("() => document.querySelector('#run-status').textContent === 'cancelled.'")
    assert httpx.get(f"{base}/api/jobs/{jid}").json()["state"] == "cancelled"
    assert "job=" not in page.url
    assert page.errors == []


def _tab_to(page, target_id, limit=80):
    for _ in range(limit):
        page.keyboard.press("Tab")
        if page.evaluate("() => document.activeElement && document.activeElement.id") == target_id:
            return
    raise AssertionError(f"#{target_id} is not reachable with Tab")


def test_keyboard_only(server, page, tmp_path):
    base, _ = server
    _ready(page, base)
    # Upload CSV… is in the Tab order, and Space opens its file chooser
    _tab_to(page, "csv-file")
    import eyetohand
    csv = tmp_path / "cell.csv"
    eyetohand.datasets.paper().calibration.subset(range(12)).to_csv(csv)
    with page.expect_file_chooser() as fc:
        page.keyboard.press("Space")
    fc.value.set_files(str(csv))
    page.wait_for_selector("#pairs-status.ok")
    assert page.text_content("#pairs-status").startswith("12 pairs loaded from cell.csv")
    # choose the model and optimizer and run, all from the keyboard
    page.focus("body")
    page.evaluate("() => document.activeElement.blur()")
    _tab_to(page, "model")
    page.keyboard.type("homography")     # type-ahead on a focused <select>
    _tab_to(page, "optimizer")
    page.keyboard.type("none")
    assert page.input_value("#model") == "homography" and page.input_value("#optimizer") == "none"
    _tab_to(page, "run")
    page.keyboard.press("Enter")
    page.wait_for_function("() => document.querySelector('#run-status').textContent.startsWith('done:')")
    assert page.locator("#results-table tbody tr").count() == 12
    _tab_to(page, "map-u")
    page.keyboard.type("700")
    page.keyboard.press("Tab")
    page.keyboard.type("900")
    page.keyboard.press("Enter")
    page.wait_for_function("() => document.querySelector('#map-x').textContent !== '–'")
    _tab_to(page, "verify-file")
    assert page.errors == []


SVG_TEXT_OUTSIDE = """svgSel => [...document.querySelectorAll(svgSel + ' text')].filter(t => {
  const s = t.ownerSVGElement.getBoundingClientRect(), b = t.getBoundingClientRect();   // rotation included
  return b.left < s.left - 0.5 || b.top < s.top - 0.5 || b.right > s.right + 0.5 || b.bottom > s.bottom + 0.5;
}).map(t => t.textContent)"""

WIDER_THAN_VIEWPORT = """() => [...document.querySelectorAll('body *')].filter(e => {
  if (e.closest('.scroll') && !e.classList.contains('scroll')) return false;   // scrolls inside its box
  if (e.closest('svg') && e.tagName.toLowerCase() !== 'svg') return false;
  const r = e.getBoundingClientRect();
  if (r.width === 0 && r.height === 0) return false;
  const card = e.closest('.card');
  const c = card && card !== e ? card.getBoundingClientRect() : { left: 0, right: window.innerWidth };
  return r.left < Math.max(c.left, 0) - 0.5 || r.right > Math.min(c.right, window.innerWidth) + 0.5;
}).map(e => e.tagName + (e.id ? '#' + e.id : '') + '.' + e.className + ' ' + Math.round(e.getBoundingClientRect().right))"""


def test_phone_width_layout(server, browser):
    base, _ = server
    ctx = browser.new_context(viewport={"width": 375, "height": 740}, is_mobile=True, device_scale_factor=2)
    pg = ctx.new_page()
    pg.set_default_timeout(60_000)
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    # a cell with two versions and a verification history, shown in the cells panel
    cid, _ = _cell_with_versions(base, "ui-phone")
    for tol in (0.05, 0.01):
        httpx.post(f"{base}/api/calibrations/{cid}/verify", json={"pairs": _paper_records("check"), "tolerance": tol}, timeout=60)
    try:
        _ready(pg, base, "/?cell=ui-phone")
        pg.wait_for_selector("#vhist-svg")
        pg.click("#cmp-run")
        pg.wait_for_selector("#cmp-out:not([hidden])")
        pg.click("#load-paper")
        pg.wait_for_selector("#pairs-status.ok")
        pg.select_option("#model", "auto")
        pg.select_option("#optimizer", "pso")
        pg.fill("#settings", '{"n_generations": 30}')
        pg.click("#run")
        pg.wait_for_function("() => document.querySelector('#run-status').textContent.startsWith('done:')")
        pg.fill("#map-u", "700")
        pg.fill("#map-v", "900")
        pg.click("#map-btn")
        pg.wait_for_function("() => document.querySelector('#map-x').textContent !== '–'")
        if pg.is_visible("#compare-card"):
            pg.click("#compare-run")
            pg.wait_for_selector("#compare-table")
        assert pg.evaluate("() => document.documentElement.scrollWidth") <= 375
        assert pg.evaluate(WIDER_THAN_VIEWPORT) == []
        # the header does not break inside a word; map labels stay with their values
        assert pg.evaluate("() => document.querySelector('header .sub').getClientRects().length") == 1
        assert pg.evaluate("() => [...document.querySelectorAll('#map-out .pair')].filter(p => !p.hidden)"
                           ".every(p => p.getClientRects().length === 1 && p.getBoundingClientRect().height < 60)")
        # nothing drawn is cut at the edge of its plot: legends, axis labels
        for sel in ("#fitness-plot svg", "#residual-svg", "#compare-svg", "#vhist-svg"):
            assert pg.evaluate(SVG_TEXT_OUTSIDE, sel) == [], sel
        assert errors == []
    finally:
        ctx.close()


def test_api_reference_page_from_the_package(server, browser):
    base, _ = server
    spec = httpx.get(f"{base}/openapi.json").json()
    ctx = browser.new_context(viewport={"width": 375, "height": 740})
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    errors, foreign = [], []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.on("request", lambda r: foreign.append(r.url) if not r.url.startswith(base) and not r.url.startswith("data:") else None)
    try:
        pg.goto(base + "/")
        pg.click("#api-docs-link")
        pg.wait_for_selector(".api-op")
        assert pg.url == base + "/api-docs"
        n_ops = sum(1 for item in spec["paths"].values() for m in item if m in ("get", "post", "put", "patch", "delete"))
        assert pg.locator(".api-op").count() == n_ops
        shown = pg.eval_on_selector_all(".api-op", "cs => cs.map(c => c.dataset.method + ' ' + c.dataset.path)")
        assert "POST /api/calibrations/{cid}/map" in shown and "GET /api/jobs/{jid}/events" in shown
        # a request field with its description, and links to the schemas
        card = pg.locator("[data-path='/api/calibrations'][data-method='POST']")
        assert "CalibrationRequest" in card.text_content()
        assert spec["components"]["schemas"]["CalibrationRequest"]["properties"]["units"]["description"] in \
            pg.text_content("#schema-CalibrationRequest")
        assert foreign == []                                   # nothing from a CDN
        assert pg.evaluate("() => document.documentElement.scrollWidth") <= 375
        assert errors == []
    finally:
        ctx.close()


# ----------------------------------------------------------------------------- the cells panel (cells.js)

def _paper_records(which="calibration", ids=None):
    import eyetohand
    pairs = getattr(eyetohand.datasets.paper(), which)
    recs = [dict(r) for r in pairs.to_records()]
    return recs if ids is None else [recs[i] for i in ids]


def _cell_with_versions(base, name, models=("homography", "affine")):
    """A cell made through the API with one version per model (paper Table 1, no optimizer); the ids, oldest first."""
    assert httpx.post(f"{base}/api/cells", json={"name": name}).status_code == 201
    ids = []
    for m in models:
        r = httpx.post(f"{base}/api/calibrations", json={"pairs": _paper_records(), "model": m, "optimizer": "none",
                                                         "cell": name}, timeout=120)
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    return ids


def _open_cell(page, base, name):
    _ready(page, base, f"/?cell={name}")
    page.wait_for_selector("#cell-detail:not([hidden])")
    page.wait_for_function("n => document.querySelector('#cell-title').textContent === n", arg=name)


def _versions_shown(page):
    return page.eval_on_selector_all("#versions-table tbody tr", "rows => rows.map(r => [r.dataset.id,"
                                     " [...r.cells].map(c => c.textContent), !!r.querySelector('.active-mark'),"
                                     " !!r.querySelector('button.activate')])")


def test_cells_panel_create_list_activate_and_upload(server, page, tmp_path):
    base, _ = server
    _ready(page, base)
    # a bad name: the service's message, and no cell made
    bad = httpx.post(f"{base}/api/cells", json={"name": "line 3/pick"})
    assert bad.status_code == 422
    page.fill("#cell-name", "line 3/pick")
    page.click("#cell-create")
    page.wait_for_selector("#cell-create-status.error")
    assert page.text_content("#cell-create-status") == bad.json()["detail"]
    assert "line 3/pick" not in [c["name"] for c in httpx.get(f"{base}/api/cells").json()]
    page.fill("#cell-name", "ui-line-1")
    page.fill("#cell-description", "camera 2 over table B")
    page.click("#cell-create")
    page.wait_for_selector("#cell-create-status.ok")
    page.wait_for_selector("#cells-table tbody tr[data-name='ui-line-1']")
    row = page.eval_on_selector("#cells-table tbody tr[data-name='ui-line-1']", "r => [...r.cells].map(c => c.textContent)")
    assert row[:4] == ["ui-line-1", "none", "0", "camera 2 over table B"]
    page.fill("#cell-name", "ui-line-1")                        # taken: the 409's message
    page.click("#cell-create")
    page.wait_for_selector("#cell-create-status.error")
    assert page.text_content("#cell-create-status") == httpx.post(f"{base}/api/cells", json={"name": "ui-line-1"}).json()["detail"]

    # two versions (made through the API); the page lists them as GET /api/cells/{name} has them
    for m in ("homography", "affine"):
        assert httpx.post(f"{base}/api/calibrations", json={"pairs": _paper_records(), "model": m, "optimizer": "none",
                                                            "cell": "ui-line-1"}, timeout=120).status_code == 201
    page.reload()
    page.wait_for_selector("#cell-detail:not([hidden])")         # the cell shown is in the address
    page.wait_for_function("() => document.querySelectorAll('#versions-table tbody tr').length === 2")
    cell = httpx.get(f"{base}/api/cells/ui-line-1").json()
    shown = _versions_shown(page)
    assert [s[0] for s in shown] == [v["id"] for v in cell["versions"]]          # newest first
    heads = page.eval_on_selector_all("#versions-table thead th", "hs => hs.map(h => h.textContent)")
    col = {h: i for i, h in enumerate(heads)}
    for (_, tds, marked, has_button), v in zip(shown, cell["versions"]):
        assert tds[col["v"]] == str(v["version"]) and tds[col["id"]] == v["id"]
        assert tds[col["created by"]] == v["created_by"]
        assert tds[col["model (optimizer)"]] == f"{v['model']} ({v['optimizer']})"
        assert tds[col["units"]] == "mm" and tds[col["n"]] == "16"
        assert float(tds[col["rms"]]) == pytest.approx(v["rms"], abs=5e-5)
        assert float(tds[col["max"]]) == pytest.approx(v["max"], abs=5e-5)
        assert tds[col["created (UTC)"]].startswith(v["created"][:19].replace("T", " "))
        assert marked == v["active"] and has_button == (not v["active"])
    assert sum(s[2] for s in shown) == 1 and cell["active_id"] == cell["versions"][-1]["id"]   # the first stays active

    # Activate the other version: the table, the list and the audit log follow
    target = cell["versions"][0]["id"]
    page.click(f"#versions-table tbody tr[data-id='{target}'] button.activate")
    page.wait_for_selector(f"#versions-table tbody tr[data-id='{target}'] .active-mark")
    assert httpx.get(f"{base}/api/cells/ui-line-1").json()["active_id"] == target
    assert [s[2] for s in _versions_shown(page)] == [True, False]
    assert page.text_content("#cells-table tbody tr[data-name='ui-line-1'] td:nth-child(2)") == target
    page.wait_for_function("id => { const r = document.querySelector('#audit-table tbody tr');"
                           " return r && r.dataset.action === 'activate' && r.cells[3].textContent === id; }", arg=target)
    audit = httpx.get(f"{base}/api/audit", params={"cell": "ui-line-1"}).json()
    assert audit[0]["action"] == "activate" and audit[0]["calibration_id"] == target
    assert page.eval_on_selector_all("#audit-table tbody tr", "rs => rs.map(r => +r.dataset.id)") == [a["id"] for a in audit]

    # upload a calibration file into the cell, from the keyboard: Tab to the file input, Space opens it
    other = httpx.post(f"{base}/api/calibrations", json={"pairs": _paper_records(), "model": "homography",
                                                         "optimizer": "lsq"}, timeout=120).json()["id"]
    text = httpx.get(f"{base}/api/calibrations/{other}").text
    good = tmp_path / "station-7.json"
    good.write_text(text)
    page.focus("#cell-name")
    _tab_to(page, "cell-upload")
    with page.expect_file_chooser() as fc:
        page.keyboard.press("Space")
    fc.value.set_files(str(good))
    page.wait_for_selector("#cell-status.ok")
    page.wait_for_function("() => document.querySelectorAll('#versions-table tbody tr').length === 3")
    cell = httpx.get(f"{base}/api/cells/ui-line-1").json()
    new = cell["versions"][0]
    assert page.text_content("#cell-status") == f"station-7.json added to ui-line-1 as {new['id']}"
    assert new["source"] == "upload" and new["version"] == 3 and not new["active"]
    assert httpx.get(f"{base}/api/calibrations/{new['id']}").text == text          # stored byte for byte
    assert _versions_shown(page)[0][0] == new["id"]

    # a damaged file: the service's 422 message, and nothing added
    import json as _json
    d = _json.loads(text)
    d["metrics"]["rms"] *= 2
    bad_file = tmp_path / "edited.json"
    bad_file.write_text(_json.dumps(d))
    want = httpx.post(f"{base}/api/cells/ui-line-1/calibrations?filename=edited.json", content=bad_file.read_bytes(),
                      headers={"content-type": "application/json"})
    assert want.status_code == 422 and want.json()["detail"].startswith("edited.json: ")   # the file's own name
    page.set_input_files("#cell-upload", str(bad_file))
    page.wait_for_selector("#cell-status.error")
    assert page.text_content("#cell-status") == f"edited.json was not added: {want.json()['detail']}"
    assert len(httpx.get(f"{base}/api/cells/ui-line-1").json()["versions"]) == 3
    assert page.locator("#versions-table tbody tr").count() == 3

    # only an empty cell offers delete; it goes from the list and from the registry
    assert page.locator("#cells-table tbody tr[data-name='ui-line-1'] button.delete-cell").count() == 0
    page.fill("#cell-name", "ui-empty")
    page.click("#cell-create")
    page.wait_for_selector("#cells-table tbody tr[data-name='ui-empty'] button.delete-cell")
    page.once("dialog", lambda d: d.accept())
    page.click("#cells-table tbody tr[data-name='ui-empty'] button.delete-cell")
    page.wait_for_selector("#cells-table tbody tr[data-name='ui-empty']", state="detached")
    assert httpx.get(f"{base}/api/cells/ui-empty").status_code == 404
    assert page.is_hidden("#cell-detail")                      # it was the cell shown
    assert page.errors == []


def test_compare_two_versions_of_a_cell(server, page):
    base, _ = server
    old, new = _cell_with_versions(base, "ui-compare", ("homography", "affine"))
    _open_cell(page, base, "ui-compare")
    # by default B is the newest version and A the one before it
    assert page.input_value("#cmp-a") == old and page.input_value("#cmp-b") == new
    page.click("#cmp-run")
    page.wait_for_selector("#cmp-out:not([hidden])")
    want = httpx.get(f"{base}/api/cells/ui-compare/compare", params={"a": old, "b": new}).json()
    assert want["max_difference"] > 1e-3                       # a homography and an affine map do differ
    assert float(page.get_attribute("#cmp-max", "data-value")) == want["max_difference"]
    assert float(page.get_attribute("#cmp-rms", "data-value")) == want["rms_difference"]
    value, unit = page.text_content("#cmp-max").split()
    assert unit == "mm" and float(value) == pytest.approx(want["max_difference"], rel=0.01)
    u, v = map(float, re.fullmatch(r"\((.+), (.+)\) px", page.text_content("#cmp-at")).groups())
    assert u == pytest.approx(want["at_pixel"][0], abs=0.05) and v == pytest.approx(want["at_pixel"][1], abs=0.05)
    assert float(page.text_content("#cmp-rms").split()[0]) == pytest.approx(want["rms_difference"], rel=0.01)
    # the number is the library's: the largest |b.map - a.map| over the area both were calibrated on
    from eyetohand.registry import compare_maps
    a, b = (Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{c}").json()) for c in (old, new))
    assert compare_maps(a, b)["max_difference"] == want["max_difference"]
    assert page.text_content("#cmp-area").startswith(f"{want['points']} pixels of the area both versions")
    assert f"a {want['grid']} × {want['grid']} grid" in page.text_content("#cmp-area")
    # the page says whether the largest difference lies inside both areas (it does: the service
    # compares only there)
    ins = [bool(c.inside(np.array([want["at_pixel"]]))[0]) for c in (a, b)]
    where = page.text_content("#cmp-where")
    assert where == {(False, False): "(outside both versions' calibrated areas: the maps extrapolate there)",
                     (True, True): "(inside both calibrated areas)"}.get(tuple(ins), where)
    assert ("outside" in where) == (not all(ins))
    # a version against itself: no difference
    page.select_option("#cmp-a", new)
    page.click("#cmp-run")
    page.wait_for_function("() => document.querySelector('#cmp-max').dataset.value === '0'")
    assert page.text_content("#cmp-status") == "A and B are the same version"
    assert page.errors == []


def test_verification_history_plot_follows_the_records(server, page, tmp_path):
    import time
    base, _ = server
    cid, _ = _cell_with_versions(base, "ui-history")
    # four verifications on different fresh pairs and tolerances: passes and fails, one second apart
    for ids, tol in ((range(9), 0.05), (range(5), 0.01), (range(3, 9), 0.04), ([0, 2, 4, 6, 8], 0.02)):
        r = httpx.post(f"{base}/api/calibrations/{cid}/verify",
                       json={"pairs": _paper_records("check", list(ids)), "tolerance": tol}, timeout=60)
        assert r.status_code == 200, r.text
        time.sleep(1.05)                                       # the records' times are to the second
    recs = httpx.get(f"{base}/api/cells/ui-history/verifications").json()
    assert len(recs) == 4 and {r["status"] for r in recs} == {"pass", "fail"}
    _open_cell(page, base, "ui-history")
    page.wait_for_selector("#vhist-svg")
    pts = page.eval_on_selector_all("#vhist-svg g.vpt", "gs => gs.map(g => [+g.dataset.id, g.classList.contains('pass') ?"
                                    " 'pass' : 'fail', +g.dataset.rms, +g.querySelector('circle').getAttribute('cx'),"
                                    " +g.querySelector('circle').getAttribute('cy'), g.querySelector('circle').getAttribute('fill'),"
                                    " g.querySelector('line.tol') && +g.querySelector('line.tol').getAttribute('y1')])")
    assert [p[0] for p in pts] == [r["id"] for r in recs]          # one point per record, oldest first
    assert [p[1] for p in pts] == [r["status"] for r in recs]
    assert [p[2] for p in pts] == [r["rms"] for r in recs]
    assert {p[5] for p in pts if p[1] == "pass"} == {"#2e7d32"} and {p[5] for p in pts if p[1] == "fail"} == {"#c62828"}
    cx = [p[3] for p in pts]
    assert all(b > a for a, b in zip(cx, cx[1:]))                  # later to the right
    # the heights are one linear map of the values, rms and tolerances alike, larger is higher
    vals = np.array([r["rms"] for r in recs] + [r["tolerance"] for r in recs])
    ys = np.array([p[4] for p in pts] + [p[6] for p in pts])
    slope, icpt = np.polyfit(vals, ys, 1)
    assert slope < 0 and np.abs(slope * vals + icpt - ys).max() < 1e-6 * abs(slope) + 0.01
    t = [np.datetime64(r["time"][:19]).astype("datetime64[s]").astype(float) for r in recs]
    np.testing.assert_allclose(np.diff(cx) / np.diff(cx).sum(), np.diff(t) / np.diff(t).sum(), atol=1e-3)   # x is time
    assert page.locator("#vhist-svg g.vpt line.tol").count() == 4
    labels = page.eval_on_selector_all("#vhist-svg text", "ts => ts.map(t => t.textContent)")
    assert "rms error (mm)" in labels and any(s.startswith("verified (UTC") for s in labels)
    assert page.locator("#vhist-table tbody tr").count() == 4
    legend = page.text_content("#vhist-legend")
    n_pass = sum(r["passed"] for r in recs)
    assert f"pass ({n_pass})" in legend and f"fail ({4 - n_pass})" in legend
    from eyetohand.units import UNIT_TO_MM
    assert page.evaluate("UNIT_TO_MM") == UNIT_TO_MM

    # a verification run on the page (step 5) on a version of the cell is added to the plot
    page.click(f"#versions-table tbody tr[data-id='{cid}'] button:has-text('open')")
    page.wait_for_selector("#verify-card:not([hidden])")
    import eyetohand
    csv = tmp_path / "fresh.csv"
    eyetohand.datasets.paper().check.to_csv(csv)
    page.set_input_files("#verify-file", str(csv))
    page.wait_for_selector("#verify-status.ok")
    page.click("#verify-run")
    page.wait_for_function("() => document.querySelectorAll('#vhist-svg g.vpt').length === 5")
    recs = httpx.get(f"{base}/api/cells/ui-history/verifications").json()
    assert page.eval_on_selector_all("#vhist-svg g.vpt", "gs => gs.map(g => +g.dataset.id)") == [r["id"] for r in recs]
    # the panel as docs/service.md shows it (EYETOHAND_CELLS_SCREENSHOT=docs/service-cells.png)
    page.click("#cmp-run")
    page.wait_for_selector("#cmp-out:not([hidden])")
    shot = os.environ.get("EYETOHAND_CELLS_SCREENSHOT") or str(tmp_path / "cells.png")
    page.locator("#cells-card").screenshot(path=shot)
    assert Path(shot).stat().st_size > 10_000
    assert page.errors == []


def test_calibrate_into_a_cell_from_the_page(server, page):
    base, _ = server
    assert httpx.post(f"{base}/api/cells", json={"name": "ui-fit-cell"}).status_code == 201
    _ready(page, base)
    page.wait_for_function("() => [...document.querySelector('#cell').options].some(o => o.value === 'ui-fit-cell')")
    assert page.input_value("#cell") == ""                    # a calibration of no cell unless chosen
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    page.select_option("#cell", "ui-fit-cell")
    page.fill("#actor", "Łukasz")                                # not Latin-1: a header cannot carry it
    assert page.text_content("#actor-status").startswith("your name: at most 100 printable Latin-1 characters")
    page.fill("#actor", "José Ramos")                            # the audit log's actor, from now on
    assert page.text_content("#actor-status") == "changes are logged as José Ramos"
    cid = _run(page, "homography", "none")
    assert page.text_content("#run-status").endswith("; stored as a version of cell ui-fit-cell.")
    cell = httpx.get(f"{base}/api/cells/ui-fit-cell").json()
    assert [v["id"] for v in cell["versions"]] == [cid] and cell["active_id"] == cid     # the first is active
    assert cell["versions"][0]["created_by"] == "José Ramos"
    # the panel shows the cell with its new version
    page.wait_for_selector(f"#versions-table tbody tr[data-id='{cid}'] .active-mark")
    assert page.text_content("#cell-title") == "ui-fit-cell"
    assert page.text_content("#cells-table tbody tr[data-name='ui-fit-cell'] td:nth-child(3)") == "1"
    # the choice is kept across a reload; a second run is version 2, not active
    page.reload()
    page.wait_for_function("() => document.querySelector('#cell').value === 'ui-fit-cell'")
    assert page.input_value("#actor") == "José Ramos"
    cid2 = _run(page, "affine", "none")
    cell = httpx.get(f"{base}/api/cells/ui-fit-cell").json()
    assert [v["id"] for v in cell["versions"]] == [cid2, cid] and cell["active_id"] == cid
    page.wait_for_function("() => document.querySelectorAll('#versions-table tbody tr').length === 2")
    # a run into no cell leaves the cell as it is
    page.select_option("#cell", "")
    cid3 = _run(page, "homography", "none")
    assert httpx.get(f"{base}/api/calibrations/{cid3}/result").status_code == 200
    assert len(httpx.get(f"{base}/api/cells/ui-fit-cell").json()["versions"]) == 2
    assert page.errors == []
