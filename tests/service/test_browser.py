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
from eyetohand.core.formatting import format_lengths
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
    # the headline is the expected error on new points (the paper model's leave-one-out), the
    # training residuals a line of their own, labelled
    exp = api["expected_error"]
    assert exp["method"] == "cross-validation" and exp["rms"] > rms
    assert page.text_content("#sum-expected").strip() == f"{exp['rms']:.4f} mm rms"
    assert page.get_attribute("#sum-expected", "class") == "big"
    assert page.text_content("#sum-how").startswith("leave-one-out")
    assert page.text_content("#sum-training").startswith(f"rms {rms:.4f} mm,")
    assert page.text_content("#sum-model") == "paper (12 parameters)"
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
    eyetohand.data.datasets.paper().calibration.subset(range(10)).to_csv(csv)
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
    pytest.importorskip("eyetohand.imaging.pairing")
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
    _run_auto(page)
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


def test_map_at_a_tool_angle_without_angles_shows_the_refusal(server, page):
    """The paper pairs have no rz: the page showed the reference angle's position for rz = 30; now
    the library's sentence, and the same for a pixel beyond the homography's horizon.  Declared on
    the rotation axis, the summary says so and rz = 30 maps to the same point."""
    from eyetohand.fitting.rotation import angle_refusal
    base, _ = server
    _ready(page, base)
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    cid = _run(page, "homography", "lsq")
    assert page.get_attribute("#map-rz", "placeholder") == "none"
    assert page.locator("#sum-tool-angle").count() == 0
    page.fill("#map-u", "700")
    page.fill("#map-v", "800")
    page.fill("#map-rz", "30")
    page.click("#map-btn")
    page.wait_for_selector("#map-status.error")
    assert page.text_content("#map-status") == "points[0]: " + angle_refusal(30.0, None)
    assert page.text_content("#map-x") == "–"
    cal = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{cid}").json())
    try:
        cal.map([-1e6, 800.0])
    except Exception as exc:              # noqa: BLE001 - the library's refusal, compared below
        why = exc.reason
    page.fill("#map-u", "-1e6")
    page.fill("#map-rz", "")
    page.click("#map-btn")
    page.wait_for_function("(w) => document.querySelector('#map-status').textContent.endsWith(w)",
                           arg="it cannot be mapped")
    assert page.text_content("#map-status") == "points[0]: " + why
    assert "beyond the horizon of the homography" in why
    # the explicit choice: the target on the rotation axis
    page.check("#on-axis")
    axis_id = _run(page, "homography", "lsq")
    assert page.text_content("#sum-tool-angle").startswith("the target was declared on the rotation axis")
    assert page.get_attribute("#map-rz", "placeholder") == "any"
    axis = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{axis_id}").json())
    assert axis.target_on_axis
    page.fill("#map-u", "700")
    page.fill("#map-rz", "30")
    page.click("#map-btn")
    page.wait_for_selector("#map-status.ok")
    want = axis.map([700.0, 800.0])
    assert float(page.get_attribute("#map-x", "data-value")) == pytest.approx(want[0], abs=1e-9)
    assert float(page.get_attribute("#map-y", "data-value")) == pytest.approx(want[1], abs=1e-9)
    assert page.errors == []


def _ready(page, base, path="/"):
    page.goto(base + path)
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")


def _run_auto(page):
    """Model auto, least squares, run; until the result is shown."""
    page.select_option("#model", "auto")
    page.select_option("#optimizer", "lsq")
    page.click("#run")
    page.wait_for_selector("#results-card:not([hidden])")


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


def _page_magnification(uv: np.ndarray, duv: np.ndarray) -> float:
    """The residual arrows' magnification as drawResiduals in app.js computes it (a 640 x 480
    drawing, margin 44, the pixels' box grown by 8 % of its span, the longest arrow 0.09 x 640)."""
    W, H, M = 640, 480, 44
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = max(*(hi - lo), 1.0)
    lo, hi = lo - 0.08 * span, hi + 0.08 * span
    k = min((W - 2 * M) / (hi[0] - lo[0]), (H - 2 * M) / (hi[1] - lo[1]))
    return 0.09 * max(W, H) / k / float(np.max(np.hypot(duv[:, 0], duv[:, 1])))


def test_a_smoothers_headline_is_its_expected_error_on_new_points(server, page):
    """The paper data's automatic calibration is homography+rbf, which nearly interpolates its 16
    pairs (training rms 5e-6 mm): the page's headline is its leave-one-out CV (0.0199 mm), its size
    its 32 effective parameters, the per-pair table and the arrows its leave-one-out residuals (the
    magnification follows from them: about 1000x, not the 774000x of the training residuals), and
    the stored list and the cell's versions show the same figure, labelled.  The training residuals,
    far below the unit's resolution, are printed as the command line prints them (5.46e-06 mm)."""
    base, _ = server
    assert httpx.post(f"{base}/api/cells", json={"name": "smooth-1"}).status_code == 201
    r = httpx.post(f"{base}/api/calibrations", json={"pairs": _paper_records(), "cell": "smooth-1"}, timeout=120)
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    cal = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{cid}").json())
    assert cal.model.kind == "homography+rbf" and cal.metrics["rms"] < 1e-4
    exp = cal.expected_error()
    assert exp.rms == pytest.approx(0.0199, abs=5e-4)
    _ready(page, base, f"/?calibration={cid}")
    page.wait_for_function("() => document.querySelectorAll('#results-table tbody tr').length === 16")
    assert page.text_content("#sum-expected") == f"{exp.rms:.4f} mm rms" == "0.0199 mm rms"
    assert page.get_attribute("#sum-expected", "class") == "big"
    assert page.text_content("#sum-how").startswith("leave-one-out; se ")
    rms_s, max_s = format_lengths((cal.metrics["rms"], cal.metrics["max"]), "mm")
    assert f"training residuals: rms {rms_s} mm, max {max_s} mm" in cal.summary() and rms_s == "5.46e-06"
    training = page.text_content("#sum-training")
    assert training.startswith(f"rms {rms_s} mm, ") and f", max {max_s} mm on the pairs fitted" in training
    assert page.text_content("#sum-model") == f"homography+rbf ({cal.model.dof:.1f} effective parameters: homography's 8 and a residual correction)"
    assert page.text_content("#residuals-title") == "Per-pair leave-one-out residuals"
    sel = page.eval_on_selector_all("#selection tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))")
    sizes = {x[0]: x[1] for x in sel}
    assert sizes["homography+rbf"] == f"{cal.selection.chosen_row().dof:.1f}" == "32.0" and sizes["homography"] == "8"
    trains = {x[0]: x[4] for x in sel}                   # the train rms column, printed as one group
    train = {r.model: r.train_rms for r in cal.selection.rows if r.train_rms is not None}
    assert trains == dict(zip(train, format_lengths(train.values(), "mm")))
    assert trains["homography+rbf"] == "5.46e-06" and trains["homography"] == f"{train['homography']:.3g}"
    loo = cal.pair_residuals()
    rows = page.eval_on_selector_all("#results-table tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))")
    np.testing.assert_allclose([float(x[6]) for x in rows], np.linalg.norm(loo, axis=1), rtol=0, atol=5e-5)
    legend = page.text_content("#plot-legend")
    shown = float(re.search(r"magnified ([0-9.e+]+)×", legend).group(1))
    want = _page_magnification(cal.pairs.uv, cal.pixel_residuals())
    assert shown == pytest.approx(want, rel=5e-3) and shown < 1e4
    assert "leave-one-out residual" in legend
    # the stored list and the cell's versions
    page.wait_for_selector(f"#stored tbody tr[data-id='{cid}']")
    stored = page.eval_on_selector(f"#stored tbody tr[data-id='{cid}']", "r => [...r.cells].map(c => c.textContent)")
    assert stored[5] == "0.0199 mm (leave-one-out)"
    _open_cell(page, base, "smooth-1")
    heads = page.eval_on_selector_all("#versions-table thead th", "hs => hs.map(h => h.textContent)")
    tds = _versions_shown(page)[0][1]
    assert tds[heads.index("expected error on new points")] == "0.0199 (leave-one-out)"
    assert tds[heads.index("training rms")] == rms_s
    assert page.errors == []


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
    pairs = eyetohand.data.datasets.paper().calibration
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
    assert page.text_content("#sum-expected").endswith(" m rms")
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
    from eyetohand.imaging.detect import IMAGE_EXTENSIONS
    assert page.evaluate("async () => (await import('/static/detect.js')).IMAGE_EXTENSIONS") == list(IMAGE_EXTENSIONS)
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
    eyetohand.data.datasets.paper().calibration.subset(range(12)).to_csv(csv)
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
    pairs = getattr(eyetohand.data.datasets.paper(), which)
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
        assert tds[col["expected error on new points"]] == f"{v['expected_rms']:.4f} (leave-one-out)"
        assert v["expected_rms"] > v["rms"]
        assert float(tds[col["training rms"]]) == pytest.approx(v["rms"], abs=5e-5)
        assert tds[col["created (UTC)"]].startswith(v["created"][:19].replace("T", " "))
        assert marked == v["active"] and has_button == (not v["active"])
    assert sum(s[2] for s in shown) == 1 and cell["active_id"] == cell["versions"][-1]["id"]   # the first stays active

    # Activate the other version: a dialog names the cell and the change first (the same pairs: the same
    # geometry), then the table, the list and the audit log follow
    target = cell["versions"][0]["id"]
    page.click(f"#versions-table tbody tr[data-id='{target}'] button.activate")
    page.wait_for_selector("#action-dialog[open]")
    assert page.text_content("#action-title") == f"Activate v2 ({target}) in cell ui-line-1?"
    assert page.is_hidden("#action-warning")
    page.click("#action-ok")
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


def _affine_records(shift=(0.0, 0.0), z=10.0, n=12, seed=5):
    """Noise-free pairs of x = 0.1 u + 50 + dx, y = -0.1 v + 300 + dy at height z: an affine fit of
    two shifts differs by exactly |shift| everywhere."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform([100, 100], [1100, 900], size=(n, 2))
    return [{"u": u, "v": v, "x": 0.1 * u + 50 + shift[0], "y": -0.1 * v + 300 + shift[1], "z": z}
            for u, v in uv.tolist()]


def _sentence(message):
    return message[0].upper() + message[1:] + "."


def _open_dialog(page, selector):
    page.click(selector)
    page.wait_for_selector("#action-dialog[open]")
    rows = page.eval_on_selector_all("#action-compare tbody td[data-key]",
                                     "tds => Object.fromEntries(tds.map(t => [t.dataset.key, [t.textContent, t.dataset.value ?? null]]))")
    return {"title": page.text_content("#action-title"), "message": page.text_content("#action-message"),
            "warning": None if page.is_hidden("#action-warning") else page.text_content("#action-warning"),
            "ok": page.text_content("#action-ok"), "rows": rows,
            "cell": page.get_attribute("#action-dialog", "data-cell")}


def test_activate_and_delete_ask_first_naming_the_cell_and_the_difference(server, page, tmp_path):
    """Activate and delete open a dialog that names the cell, says what its map becomes and shows the
    comparison with the version in use (a 0.5 mm shift: 0.5 mm); another geometry, and the active
    version's deletion, need their own confirmation; Cancel changes nothing."""
    base, _ = server
    name = "ui-press-3"
    assert httpx.post(f"{base}/api/cells", json={"name": name}).status_code == 201
    ids = []
    for recs in (_affine_records(), _affine_records(shift=(0.3, -0.4)), _affine_records(z=50.0)):
        r = httpx.post(f"{base}/api/calibrations", json={"pairs": recs, "model": "affine", "optimizer": "none",
                                                         "cell": name}, timeout=60)
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    v1, v2, v3 = ids
    _open_cell(page, base, name)
    cell = lambda: httpx.get(f"{base}/api/cells/{name}").json()  # noqa: E731

    # v2: the same geometry, its map 0.5 mm from v1's everywhere; Cancel first, then Activate
    want = httpx.get(f"{base}/api/cells/{name}/activate-preview", params={"version": v2}).json()
    assert want["difference"]["max_difference"] == pytest.approx(0.5, abs=1e-9) and want["needs"] is None
    d = _open_dialog(page, f"#versions-table tbody tr[data-id='{v2}'] button.activate")
    assert d["title"] == f"Activate v2 ({v2}) in cell {name}?" and d["cell"] == name
    assert d["message"] == _sentence(want["message"]) and f"the map of cell '{name}'" in d["message"]
    assert f"replaces v1 ({v1})" in d["message"]
    assert float(d["rows"]["max"][1]) == want["difference"]["max_difference"]
    shown, unit = d["rows"]["max"][0].split()[:2]
    assert float(shown) == pytest.approx(0.5, abs=5e-4) and unit == "mm"
    assert d["rows"]["units"][0] == "mm in v1, mm in v2"
    assert d["rows"]["heights"][0] == "working height z = 10 mm in v1, working height z = 10 mm in v2"
    assert float(d["rows"]["area"][1]) == pytest.approx(1.0) and d["warning"] is None
    assert d["ok"] == f"Activate v2 ({v2}) in {name}"
    page.click("#action-cancel")
    page.wait_for_selector("#action-dialog:not([open])", state="hidden")
    assert page.text_content("#cell-status") == f"v2 ({v2}) was not activated; {name} keeps v1 ({v1})"
    assert cell()["active_id"] == v1
    _open_dialog(page, f"#versions-table tbody tr[data-id='{v2}'] button.activate")
    page.click("#action-ok")
    page.wait_for_selector(f"#versions-table tbody tr[data-id='{v2}'] .active-mark")
    assert cell()["active_id"] == v2

    # v3: another working height; the dialog says what differs in the service's words, and its
    # button sends confirm=geometry
    want = httpx.get(f"{base}/api/cells/{name}/activate-preview", params={"version": "v3"}).json()
    assert want["needs"] == "geometry" and want["differs"] == [
        "the heights differ: the version in use maps at the one working height z = 10 mm, this version at the one "
        "working height z = 50 mm"]
    assert httpx.post(f"{base}/api/cells/{name}/activate", json={"id": v3}).status_code == 409
    d = _open_dialog(page, f"#versions-table tbody tr[data-id='{v3}'] button.activate")
    assert d["warning"] == f"The geometry differs: {want['differs'][0]}."
    assert d["ok"] == f"Activate anyway (another geometry) in {name}"
    assert float(d["rows"]["max"][1]) == pytest.approx(want["difference"]["max_difference"])     # 40 mm of z
    assert d["rows"]["heights"][0] == "working height z = 10 mm in v2, working height z = 50 mm in v3"
    page.click("#action-ok")
    page.wait_for_selector(f"#versions-table tbody tr[data-id='{v3}'] .active-mark")
    entry = httpx.get(f"{base}/api/audit", params={"cell": name, "limit": 1}).json()[0]
    assert (entry["action"], entry["calibration_id"], entry["detail"]["confirmed"]) == ("activate", v3, "geometry")

    # an upload with "make it the active version": stored, then the same dialog (v1's file, z = 10
    # against v3's z = 50); Cancel leaves it a version that is not active
    f = tmp_path / "back-to-10.json"
    f.write_text(httpx.get(f"{base}/api/calibrations/{v1}").text)
    page.check("#cell-upload-activate")
    page.set_input_files("#cell-upload", str(f))
    page.wait_for_selector("#action-dialog[open]")
    v4 = cell()["versions"][0]["id"]
    assert page.text_content("#action-title") == f"Activate v4 ({v4}) in cell {name}?"
    assert page.text_content("#action-warning").startswith("The geometry differs: the heights differ")
    page.click("#action-cancel")
    page.wait_for_function("() => /not activated$/.test(document.querySelector('#cell-status').textContent)")
    assert page.text_content("#cell-status") == f"back-to-10.json added to {name} as {v4}, not activated"
    assert cell()["active_id"] == v3 and len(cell()["versions"]) == 4
    page.uncheck("#cell-upload-activate")

    # Stored calibrations -> delete of the active version: the dialog names the cell and says it would
    # have no active calibration; Cancel keeps it
    page.wait_for_selector(f"#stored tbody tr[data-id='{v3}']")
    want = httpx.get(f"{base}/api/calibrations/{v3}/delete-preview").json()
    d = _open_dialog(page, f"#stored tbody tr[data-id='{v3}'] button:has-text('delete')")
    assert d["title"] == f"Delete v3 ({v3}) of cell {name}?" and d["cell"] == name
    assert d["warning"] == want["refusal"] + "." and f"is the active version of cell '{name}'" in d["warning"]
    assert d["ok"] == f"Delete it and leave {name} with no active calibration"
    page.click("#action-cancel")
    assert httpx.get(f"{base}/api/calibrations/{v3}").status_code == 200 and cell()["active_id"] == v3
    r = httpx.delete(f"{base}/api/calibrations/{v3}")
    assert r.status_code == 409 and r.json()["detail"] == want["refusal"]

    # a version the robot does not use: the map stays, and the comparison with the one in use is shown
    want = httpx.get(f"{base}/api/calibrations/{v1}/delete-preview").json()
    d = _open_dialog(page, f"#stored tbody tr[data-id='{v1}'] button:has-text('delete')")
    assert d["warning"] is None and d["ok"] == "Delete"
    assert d["message"] == _sentence(want["message"]) and "does not change" in d["message"]
    assert float(d["rows"]["max"][1]) == pytest.approx(want["difference"]["max_difference"])
    page.click("#action-ok")
    page.wait_for_selector(f"#stored tbody tr[data-id='{v1}']", state="detached")
    assert httpx.get(f"{base}/api/calibrations/{v1}").status_code == 404

    # the active one, knowingly: the cell then answers one sentence, on the page as over HTTP
    _open_dialog(page, f"#stored tbody tr[data-id='{v3}'] button:has-text('delete')")
    page.click("#action-ok")
    page.wait_for_selector(f"#stored tbody tr[data-id='{v3}']", state="detached")
    r = httpx.post(f"{base}/api/cells/{name}/map", json={"points": [{"u": 500.0, "v": 500.0}]})
    assert r.status_code == 409
    assert r.json()["detail"] == (f"cell '{name}' has no active calibration: activate a version "
                                  f"(eyetohand registry activate {name} vN or the page's Activate)")
    page.wait_for_selector("#cell-no-active:not([hidden])")
    assert page.text_content("#cell-no-active") == r.json()["detail"]
    assert page.text_content(f"#cells-table tbody tr[data-name='{name}'] td:nth-child(2)") == "none"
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
    from eyetohand.core.units import UNIT_TO_MM           # the page converts with the served factors
    assert page.evaluate("async () => { const f = await import('/static/format.js');"
                         " return Object.fromEntries(Object.keys(f.lengthRule().unit_to_mm).map(u => [u, f.unitToMm(u)])); }") == UNIT_TO_MM

    # a verification run on the page (step 5) on a version of the cell is added to the plot
    page.click(f"#versions-table tbody tr[data-id='{cid}'] button:has-text('open')")
    page.wait_for_selector("#verify-card:not([hidden])")
    import eyetohand
    csv = tmp_path / "fresh.csv"
    eyetohand.data.datasets.paper().check.to_csv(csv)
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


# ----------------------------------------------------------------------------- exports (export.js)

def test_export_downloads_a_yaml_and_shows_a_refusal(server, page, tmp_path):
    """The paper data choose homography+rbf: its OpenCV export is refused on the page with the
    library's message (naming json and lut), its flat JSON downloads; calibrated again with "Deliver
    as opencv", the page says what the restriction costs and the YAML downloads and maps, read by
    OpenCV, as the calibration does."""
    import json as _json
    import cv2
    base, _ = server
    _ready(page, base)
    page.click("#load-paper")
    page.wait_for_selector("#pairs-status.ok")
    _run_auto(page)
    page.wait_for_function("() => document.querySelector('#run-status').textContent.startsWith('done')")
    cid = page.text_content("#result-id").strip()
    assert httpx.get(f"{base}/api/calibrations/{cid}/result").json()["model"] == "homography+rbf"
    assert [o for o in page.eval_on_selector_all("#export-format option", "os => os.map(o => o.value)")] == \
        ["opencv", "json", "lut"]
    page.select_option("#export-format", "opencv")
    assert page.is_hidden("#export-step-label") and page.is_visible("#export-z-label")
    page.click("#export-btn")
    page.wait_for_selector("#export-status.error")
    refused = page.text_content("#export-status")
    assert refused.startswith("format 'opencv' cannot express model 'homography+rbf' exactly: a residual correction")
    assert "use format 'json' (its parameters and formula) or 'lut' (a lookup table)" in refused
    page.select_option("#export-format", "json")
    assert page.text_content("#export-status") == ""
    with page.expect_download() as dl:
        page.click("#export-btn")
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    assert dl.value.suggested_filename == f"{cid}-json.json"
    d = _json.loads(path.read_text())
    assert d["model"] == "homography+rbf" and d["form"] == "projective+rbf"
    page.wait_for_selector("#export-status.ok")

    # again, for a user who must deliver an OpenCV file
    page.select_option("#exportable", "opencv")
    page.click("#run")
    page.wait_for_function(f"() => document.querySelector('#result-id').textContent.trim() !== '{cid}'")
    page.wait_for_function("() => document.querySelector('#run-status').textContent.startsWith('done')")
    cid2 = page.text_content("#result-id").strip()
    view = httpx.get(f"{base}/api/calibrations/{cid2}/result").json()
    assert view["model"] == "homography"
    assert "the unrestricted choice would be homography+rbf with CV rms 0.01987 mm against homography's 0.03084 mm" \
        in page.text_content("#selection")
    page.select_option("#export-format", "opencv")
    with page.expect_download() as dl:
        page.click("#export-btn")
    yml = tmp_path / "c.yml"
    dl.value.save_as(yml)
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ)
    H = fs.getNode("pixel_to_robot").mat()
    cal = Calibration.from_dict(httpx.get(f"{base}/api/calibrations/{cid2}").json())
    uv = np.array([[500.0, 600.0], [812.5, 903.25]])
    np.testing.assert_allclose(cv2.perspectiveTransform(uv.reshape(-1, 1, 2), H).reshape(-1, 2),
                               cal.map(uv)[:, :2], rtol=0, atol=1e-9)
    assert page.errors == []


# ----------------------------------------------------------------------------- the page's modules

def _length_grid() -> list[float]:
    """Lengths from 1e-9 to 1e6 (seeded), the powers of ten and their neighbours, zero, and values
    exactly halfway between two printed ones (0.03125 at 4 decimals, 1.0625 at 3 significant
    digits, 0.25 at 1), where JavaScript's and Python's rounding differ; each with both signs."""
    rng = np.random.default_rng(19)
    vals = list(10.0 ** rng.uniform(-9, 6, 150)) + [10.0 ** k for k in range(-9, 7)]
    vals += [np.nextafter(10.0 ** k, 0) for k in range(-9, 7)] + [0.0, 0.03125, 0.0625, 1.0625, 0.25, 0.75, 5.46e-6, 0.0199]
    return [float(s * v) for v in vals for s in (1, -1) if not (v == 0 and s < 0)]


def test_the_page_prints_lengths_with_the_command_lines_digits(server, page):
    """format.js has no rule of its own: the decimals and the exponent form come from GET
    /api/features (`length_format`, eyetohand.core.formatting's constants), and a length printed
    alone, or in a group whose smallest magnitude is given, reads as format_lengths prints it, in
    every unit, for 379 values of both signs between 1e-9 and 1e6 (ties included); so does a robot
    position."""
    from eyetohand.core import formatting
    from eyetohand.core.units import UNIT_TO_MM
    base, _ = server
    served = httpx.get(f"{base}/api/features").json()["length_format"]
    assert served == {"significant": formatting.SIGNIFICANT, "exponent_after": formatting.EXPONENT_AFTER,
                      "decimals": {u: formatting.length_decimals([], u) for u in UNIT_TO_MM},
                      "unit_to_mm": UNIT_TO_MM}
    assert served["decimals"] == {"mm": 4, "m": 7, "cm": 5, "um": 1, "in": 6}
    _ready(page, base)
    vals = _length_grid()
    scales = [1e-9, 5.46e-6, 2e-5, 1.5e-4, 0.0199, 0.35, 100.0]
    shown = page.evaluate("""async ([vals, scales, units]) => {
        const f = await import('/static/format.js');
        return Object.fromEntries(units.map((u) => [u, {
          alone: vals.map((v) => f.lengthText(v, u, v)),
          grouped: scales.map((s) => vals.filter((v) => Math.abs(v) >= s).map((v) => f.lengthText(v, u, s))),
          decimals: scales.map((s) => f.lengthDecimals([s, ...vals.filter((v) => Math.abs(v) >= s)], u)),
          position: vals.map((v) => f.positionText(v, u)) }]));
      }""", [vals, scales, list(UNIT_TO_MM)])
    for u in UNIT_TO_MM:
        assert shown[u]["alone"] == [formatting.format_lengths([v], u)[0] for v in vals], u
        for s, got, d in zip(scales, shown[u]["grouped"], shown[u]["decimals"]):
            group = [v for v in vals if abs(v) >= s]
            assert got == formatting.format_lengths([s] + group, u)[1:], (u, s)
            assert d == formatting.length_decimals([s] + group, u)
        # a position: the unit's resolution, as `eyetohand map` prints the image's position (a
        # value that rounds to zero without its sign: the page has no "-0.0000")
        want = [f"{v:.{formatting.length_decimals([], u)}f}" for v in vals]
        assert shown[u]["position"] == [re.sub(r"^-(0\.?0*)$", r"\1", w) for w in want], u
    assert page.errors == []


def _top_level_names() -> list[str]:
    """The names the page's scripts declare at their top level."""
    names = set()
    for f in STATIC.glob("*.js"):
        names |= set(re.findall(r"^(?:export )?(?:async )?(?:function\*? |const |let |var |class )([\w$]+)",
                                f.read_text(), flags=re.M))
    return sorted(names)


STATIC = Path(__file__).resolve().parents[2] / "src" / "eyetohand" / "service" / "static"


def test_the_page_leaves_no_names_in_the_global_scope(server, browser):
    """The scripts are ES modules: after the page (and the API reference) has loaded and run,
    window has no property it did not have on an empty page of the same origin, and none of the
    names the scripts declare at their top level is visible as a global (a plain script's
    top-level const or function would be: the page of plain scripts it replaced had 104 such
    names, 86 of them properties of window)."""
    base, _ = server
    ctx = browser.new_context()
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.route(f"{base}/empty-page-for-the-test", lambda route: route.fulfill(
        status=200, content_type="text/html", body="<!doctype html><title>empty</title>"))
    names = _top_level_names()
    assert {"api", "state", "showCalibration", "lengthText", "IMAGE_EXTENSIONS"} <= set(names)   # the regex finds them
    # (an element with an id is a name on window too: <button id="run">)
    seen = "() => [" + ", ".join(f"typeof {n} !== 'undefined' && !({n} instanceof Element)" for n in names) + "]"
    own = "() => Object.getOwnPropertyNames(window)"
    try:
        pg.goto(f"{base}/empty-page-for-the-test")
        before, builtin = set(pg.evaluate(own)), {n for n, b in zip(names, pg.evaluate(seen)) if b}
        pg.goto(base + "/")
        pg.wait_for_function("() => document.querySelector('#health').textContent.startsWith('service')")
        pg.wait_for_function("() => document.querySelector('#stored-status').textContent !== ''"
                             " || document.querySelectorAll('#stored tbody tr').length > 0")
        assert set(pg.evaluate(own)) - before == set()
        assert [n for n, b in zip(names, pg.evaluate(seen)) if b and n not in builtin] == []
        pg.goto(base + "/api-docs")
        pg.wait_for_selector(".api-op")
        assert set(pg.evaluate(own)) - before == set()
        assert [n for n, b in zip(names, pg.evaluate(seen)) if b and n not in builtin] == []
        assert errors == []
    finally:
        ctx.close()
