"""Verification on fresh pairs, drift history and calibrate --update, against ground truth.

Ground truth: the simulated paper-like cell (``eyetohand.simulate.CELLS``), calibrated once
on its 4x4 grid; fresh pairs are new noisy pairs of the same cell (random pixels, another
seed).  Perturbations are planted two ways: physically (the robot base moved, the camera
turned about its axis, moved away, its lens distortion changed, the detector got noisier)
and exactly in robot coordinates (a known field added to the residuals), so that the
diagnosis and the fitted sizes can be checked.  Expected error of a fresh pair here: about
0.017 mm (noise sigma 0.011 mm per coordinate, predicted map error 0.0065 mm).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.core.errors import InputError, MappingError
from eyetohand.simulate import CELLS
from eyetohand.fitting.uncertainty import fit_uncertainty
from eyetohand.analysis.compare import compare_maps
from eyetohand.analysis.verify import (
    ALPHA,
    DEFAULT_FACTOR,
    Verification,
    append_history,
    calibration_key,
    field_frame,
    merged_pairs,
    read_history,
    update_calibration,
    verify,
)

N_FRESH = 30


@pytest.fixture(scope="module")
def cell():
    return CELLS["paper-like"]()


@pytest.fixture(scope="module")
def cal(cell):
    return eh.calibrate(cell.calibration_pairs(seed=0)[0])


def fresh(c, n=N_FRESH, seed=31, **kw):
    return c.calibration_pairs(n=n, seed=seed, **kw)[0]


def with_field(pairs, field_xy):
    """The pairs with ``field_xy`` (N, 2) added to their residuals (actual = given - field)."""
    xyz = pairs.xyz.copy()
    xyz[:, :2] -= field_xy
    return eh.pairs_from_arrays(pairs.uv, xyz, ids=pairs.ids, units=pairs.units, source="planted")


# --------------------------------------------------------------------------- what is expected

def test_clean_fresh_pairs_pass_with_the_stated_expectation(cal, cell):
    fp = fresh(cell)
    v = verify(cal, fp)
    unc = fit_uncertainty(cal.fitted_pairs(), cal.model)
    sigma = cal.diagnostics["noise_sigma"]
    assert v.noise_sigma == pytest.approx(sigma, rel=1e-12)
    pred = unc.predicted_error(fp.uv)
    np.testing.assert_allclose(v.predicted, pred, rtol=1e-12)
    np.testing.assert_allclose(v.expected, np.sqrt(2 * sigma ** 2 + pred ** 2), rtol=1e-12)
    assert v.expected_rms == pytest.approx(math.sqrt(np.mean(v.expected ** 2)), rel=1e-12)
    assert v.tolerance == pytest.approx(DEFAULT_FACTOR * v.expected_rms, rel=1e-12)
    assert "2 x the expected rms" in v.tolerance_rule
    np.testing.assert_allclose(v.residuals, cal.map(fp.uv) - fp.xyz, atol=1e-12)
    assert v.passed and v.verdict == "pass"
    assert v.pattern.kind == "none" and v.pattern.findings == []
    assert 0.7 < v.rms / v.expected_rms < 1.4
    assert v.inside.all() and not v.warnings


@pytest.mark.parametrize("name", ["paper-like", "tilt", "wide-angle", "two-heights"])
def test_clean_pairs_of_other_cells_pass_without_a_pattern(name):
    c = CELLS[name]()
    cal = eh.calibrate(c.calibration_pairs(seed=0)[0])
    for seed in (40, 41, 42):
        v = verify(cal, c.calibration_pairs(n=25, seed=seed, heights=c.heights)[0])
        assert v.passed, v.summary()
        assert v.pattern.kind == "none", v.summary()


def test_a_verification_never_changes_the_calibration(cal, cell, tmp_path):
    path = tmp_path / "cal.json"
    cal.save(path)
    before = path.read_bytes()
    params = cal.model.params.copy()
    verify(eh.Calibration.load(path), fresh(cell.with_(robot_offset=(-34.8, -610.0))))
    assert path.read_bytes() == before
    verify(cal, fresh(cell))
    np.testing.assert_array_equal(cal.model.params, params)


# --------------------------------------------------------------------------- planted perturbations

def physical(cell, what):
    cam = cell.camera
    return {
        # robot base moved 0.1 mm along its x: the pixel sees robot coordinates 0.1 mm off
        "shift": cell.with_(robot_offset=(cell.robot_offset[0] + 0.1, cell.robot_offset[1])),
        # camera turned 0.1 deg about its optical axis: 0.09 mm at the edge of the area
        "rotation": cell.with_(camera=replace(cam, yaw=cam.yaw + 0.1)),
        # camera 2 mm farther away (1200 -> 1202 mm): the target looks 0.17 % smaller
        "scale": cell.with_(camera=replace(cam, distance=cam.distance + 2.0)),
        # lens distortion k1 0.2 -> 2.2 (refocused): about 0.2 mm at the corners, 0 in the centre
        "radial": cell.with_(camera=replace(cam, k1=cam.k1 + 2.0)),
        # detector 6x noisier (0.6 px): scattered points, no pattern
        "scatter": cell.with_(pixel_noise=0.6),
    }[what]


@pytest.mark.parametrize("what", ["shift", "rotation", "scale", "radial", "scatter"])
@pytest.mark.parametrize("seed", [31, 32])
def test_physical_perturbation_is_diagnosed_and_fails(cal, cell, what, seed):
    v = verify(cal, fresh(physical(cell, what), seed=seed))
    assert v.pattern.kind == what, v.summary()
    assert not v.passed and v.rms > v.tolerance
    from eyetohand.analysis.verify import MEANING
    assert v.pattern.text.startswith(MEANING[what])
    if what == "shift":          # mapped minus actual: +0.1 mm in robot x
        tx, ty = v.pattern.term("shift").value
        assert tx == pytest.approx(0.1, abs=0.02) and abs(ty) < 0.02
    if what == "scale":          # farther away: smaller in the image
        assert v.pattern.term("scale").value[0] < 0
        assert "smaller" in v.pattern.text
    if what == "scatter":
        assert v.pattern.scatter > 3


@pytest.mark.parametrize("what", ["shift", "rotation", "scale", "radial"])
def test_planted_field_is_recovered(cal, cell, what):
    """A field of exactly one drift mode, 5 (radial: 10) x the expected rms at the edge, added to the
    residuals: the diagnosis names it and its fitted value is within 25 % of the planted one."""
    fp = fresh(cell, seed=33)
    E = verify(cal, fp).expected_rms
    _, q, rho = field_frame(cal, fp.uv, fp.z)
    size = (10 if what == "radial" else 5) * E
    field, want = {
        "shift": (np.tile([0.6 * size, -0.8 * size], (len(q), 1)), [0.6 * size, -0.8 * size]),
        "rotation": (size / rho * np.column_stack([-q[:, 1], q[:, 0]]), [size / rho]),
        "scale": (-size / rho * q, [-size / rho]),
        "radial": (size / rho * q * np.sum(q * q, axis=1, keepdims=True) / rho ** 2, [size / rho]),
    }[what]
    v = verify(cal, with_field(fp, field))
    assert v.pattern.kind == what, v.summary()
    got = np.array(v.pattern.term(what).value)
    assert np.max(np.abs(got - want)) < 0.25 * np.max(np.abs(want)), (got, want)
    assert v.pattern.term(what).significant and v.pattern.term(what).p < ALPHA
    assert v.pattern.term(what).edge == pytest.approx(size, rel=0.25)


def test_verdict_flips_at_the_tolerance(cal, cell):
    fp = fresh(cell, seed=34)
    E = verify(cal, fp).expected_rms
    # a shift adds in quadrature: sqrt(E^2 + d^2) crosses 2 E at d = 1.7 E
    small = verify(cal, with_field(fp, np.tile([1.0 * E, 0.0], (len(fp), 1))))
    large = verify(cal, with_field(fp, np.tile([3.0 * E, 0.0], (len(fp), 1))))
    assert small.passed and not large.passed
    assert large.pattern.kind == "shift"
    # a given tolerance is the rms bound, exactly
    shifted = with_field(fp, np.tile([3.0 * E, 0.0], (len(fp), 1)))
    assert verify(cal, shifted, tolerance=large.rms * 1.001).passed
    assert not verify(cal, shifted, tolerance=large.rms * 0.999).passed
    given = verify(cal, fp, tolerance=0.5)
    assert given.tolerance == 0.5 and given.tolerance_rule == "given"


def test_mis_detections_are_named(cal, cell):
    fp = fresh(cell, seed=35)
    uv = fp.uv.copy()
    uv[[4, 17]] += [[6.0, -3.0], [-2.0, 5.0]]          # 0.5 and 0.4 mm worth of pixels
    bad = eh.pairs_from_arrays(uv, fp.xyz, ids=fp.ids)
    v = verify(cal, bad)
    assert v.pattern.kind == "scatter" and not v.passed
    assert v.pattern.suspects == ["4", "17"]
    assert "far off" in v.pattern.text and "4, 17" in v.pattern.text


def test_two_heights_calibration_maps_at_each_pairs_height():
    c = CELLS["two-heights"]()
    cal = eh.calibrate(c.calibration_pairs(seed=0)[0])
    assert cal.model.multi_height
    moved = c.with_(robot_offset=(c.robot_offset[0] + 0.4, c.robot_offset[1]))
    v = verify(cal, moved.calibration_pairs(n=25, seed=44, heights=c.heights)[0])
    assert v.pattern.kind == "shift" and not v.passed
    assert set(np.round(v.xyz[:, 2], 6)) == {0.0, 80.0}


def test_outside_the_calibrated_area_is_flagged(cal, cell):
    fp = cell.with_(coverage=0.95).calibration_pairs(n=20, seed=36)[0]
    v = verify(cal, fp)
    assert (~v.inside).any()
    assert any("outside the calibrated area" in w for w in v.warnings)


def test_own_pairs_are_not_fresh(cal):
    v = verify(cal, cal.pairs)
    assert any("the calibration's own pairs" in w for w in v.warnings)


# --------------------------------------------------------------------------- bad input

def test_other_height_is_refused_naming_it(cal, cell, tmp_path):
    fp = fresh(cell)
    xyz = fp.xyz.copy()
    xyz[3, 2] = 150.0
    with pytest.raises(MappingError, match=r"pair 3 \(id '3'\): z = 150 but this calibration holds at its working "
                                           r"height z = 167\.417 only"):
        verify(cal, eh.pairs_from_arrays(fp.uv, xyz, ids=fp.ids))
    # robot z reported with repeatability noise (within 1e-3 of the span) is the same height
    xyz[3, 2] = 167.4166 + 0.02
    verify(cal, eh.pairs_from_arrays(fp.uv, xyz, ids=fp.ids))


@pytest.mark.parametrize("tol", [0.0, -1.0, math.nan, math.inf, True, "1"])
def test_bad_tolerance(cal, cell, tol):
    with pytest.raises(InputError, match="the tolerance must be a positive number of mm"):
        verify(cal, fresh(cell, n=5), tolerance=tol)


def test_units_must_agree(cal, cell):
    fp = fresh(cell, n=5)
    with pytest.raises(InputError, match="the pairs are in m but the calibration is in mm"):
        verify(cal, eh.pairs_from_arrays(fp.uv, fp.xyz / 1000, units="m"))


def test_no_noise_estimate_needs_a_tolerance(cell):
    p = cell.calibration_pairs(seed=0)[0]
    exact = eh.calibrate(p.subset([0, 3, 12]), model="affine", outliers="none")     # 6 equations, 6 parameters
    fp = fresh(cell, n=8)
    with pytest.raises(InputError, match="no noise estimate .*3 pairs for a 6-parameter affine model.*give one"):
        verify(exact, fp)
    v = verify(exact, fp, tolerance=1.0)
    assert v.pattern.kind == "untested" and v.expected_rms is None and v.passed
    d = json.loads(json.dumps(v.to_dict(), allow_nan=False))
    assert d["points"][0]["expected"] is None and d["pattern"]["terms"][0]["p"] is None
    assert Verification.from_dict(d).to_dict() == d


def test_few_pairs(cal, cell):
    for n in (1, 2, 3, 4):
        v = verify(cal, fresh(cell, n=n, seed=37))
        assert v.n == n
        # P(chi2_2n > 2n 2^2): one pair of a calibration that holds fails with probability exp(-4)
        few = [w for w in v.warnings if w.startswith(f"only {n} fresh pair")]
        assert bool(few) == (n < 4)
        if n == 1:
            assert "with probability 0.02" in few[0]
        assert [t.name for t in v.pattern.terms] == (["shift", "rotation", "scale", "radial"] if n >= 4 else
                                                     ["shift", "rotation", "scale"] if n == 3 else ["shift"])


# --------------------------------------------------------------------------- records and history

def test_record_round_trip(cal, cell):
    v = verify(cal, fresh(physical(cell, "shift")), calibration_file="cal.json")
    d = v.to_dict()
    text = json.dumps(d, allow_nan=False)
    w = Verification.from_dict(json.loads(text))
    assert w.to_dict() == d
    assert d["calibration"]["key"] == calibration_key(cal) and d["calibration"]["file"] == "cal.json"
    assert d["verdict"] == "fail" and d["pattern"]["kind"] == "shift" and len(d["points"]) == N_FRESH


def test_calibration_key_survives_the_file(cal, tmp_path):
    cal.save(tmp_path / "c.json")
    assert calibration_key(eh.Calibration.load(tmp_path / "c.json")) == calibration_key(cal)
    assert len(calibration_key(cal)) == 16


def test_history_appends_and_refuses_a_damaged_file(cal, cell, tmp_path):
    h = tmp_path / "h.jsonl"
    v1 = verify(cal, fresh(cell))
    v2 = verify(cal, fresh(physical(cell, "scale")))
    append_history(h, v1)
    append_history(h, v2)
    got = read_history(h)
    assert [r.rms for r in got] == [v1.rms, v2.rms] and [r.passed for r in got] == [True, False]
    assert len(h.read_text().splitlines()) == 2
    h.write_text(h.read_text() + "{not json\n")
    before = h.read_text()
    with pytest.raises(InputError, match="h.jsonl line 3: not valid JSON"):
        append_history(h, v1)
    assert h.read_text() == before
    h.write_text('{"schema": "other"}\n')
    with pytest.raises(InputError, match="h.jsonl line 1: not an eyetohand verification record"):
        read_history(h)


# --------------------------------------------------------------------------- update

def test_update_refits_with_old_and_new_and_measures_the_move(cal, cell):
    new_pairs = fresh(cell, n=12, seed=38)
    upd, moved, renamed = update_calibration(cal, new_pairs)
    assert upd.model.kind == cal.model.kind and upd.optimizer.name == cal.optimizer.name
    assert len(upd.pairs) == len(cal.pairs) + 12 and len(set(upd.pairs.ids)) == len(upd.pairs)
    assert renamed == {f"{i}-2": str(i) for i in range(12)}       # ids 0..11 were taken
    # the move is the one map difference (the registry's previews too), over the common area
    assert moved == compare_maps(cal, upd) and moved["heights"] is None and moved["points"] > 1000
    # same cell: the map barely moves (less than the predicted error of the old map)
    assert moved["max_difference"] < 2 * cal.diagnostics["uncertainty"]["predicted_error_max_at_pairs"]
    # check against a direct evaluation on the old calibrated area (the old pixels are compared)
    uv = cal.fitted_pairs().uv
    assert moved["max_difference"] >= np.max(np.linalg.norm(upd.map(uv) - cal.map(uv), axis=1)) - 1e-12
    assert calibration_key(upd) != calibration_key(cal)


def test_update_after_a_shift_moves_the_map(cal, cell):
    moved_cell = physical(cell, "shift")
    _, moved, _ = update_calibration(cal, fresh(moved_cell, n=16, seed=39))
    # 16 old and 16 new pairs, the new ones 0.1 mm off: the refit lands about half-way
    assert 0.03 < moved["rms_difference"] < 0.07


def test_merged_ids_stay_unique(cal):
    a = eh.pairs_from_arrays([[0, 0], [1, 0], [0, 1]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]], ids=["a", "b", "a-2"])
    b = eh.pairs_from_arrays([[5, 5], [6, 5]], [[5, 5, 0], [6, 5, 0]], ids=["a", "c"])
    m, renamed = merged_pairs(a, b)
    assert list(m.ids) == ["a", "b", "a-2", "a-3", "c"] and renamed == {"a-3": "a"}


def test_map_difference_of_a_calibration_with_itself_is_zero(cal):
    d = compare_maps(cal, cal)
    assert d["max_difference"] == 0.0 and d["rms_difference"] == 0.0 and d["points"] > 100


# --------------------------------------------------------------------------- command line

@pytest.fixture()
def files(tmp_path, cal, cell):
    calf = tmp_path / "calib.json"
    cal.save(calf)
    fresh(cell, n=12, seed=11).to_csv(tmp_path / "fresh.csv")
    fresh(physical(cell, "shift"), n=12, seed=12).to_csv(tmp_path / "bumped.csv")
    return tmp_path


def test_cli_verify_pass_fail_and_history(files, capsys):
    t = files
    h = t / "h.jsonl"
    assert main(["verify", str(t / "calib.json"), str(t / "fresh.csv"), "--history", str(h),
                 "--plot", str(t / "v.png"), "--csv", str(t / "v.csv")]) == 0
    out = capsys.readouterr().out
    assert "verdict: PASS" in out and "pattern: no pattern" in out
    assert "default: 2 x the expected rms" in out
    assert (t / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (t / "v.csv").read_text().splitlines()
    assert rows[0].startswith("id,u,v,dx,dy,dz,error,expected") and len(rows) == 13
    assert main(["verify", str(t / "calib.json"), str(t / "bumped.csv"), "--history", str(h)]) == 1
    out = capsys.readouterr().out
    assert "verdict: FAIL" in out and "pattern: uniform shift: the camera or the robot moved" in out
    assert "calibrate anew" in out
    assert main(["verify", str(t / "calib.json"), str(t / "bumped.csv"), "--tolerance", "1"]) == 0
    assert "tolerance 1 mm on the rms (given)" in capsys.readouterr().out
    assert len(read_history(h)) == 2

    assert main(["history", str(h), "--plot", str(t / "hist.png")]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["time", "(UTC)", "calibration", "n"]
    assert lines[1].split()[-2:] == ["pass", "-"] and lines[2].split()[-2:] == ["fail", "shift"]
    assert "2 verifications of 1 calibration, 1 failed" in out
    assert (t / "hist.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["history", str(h), "--calibration", str(t / "calib.json")]) == 0


def test_cli_verify_bad_input(files, capsys):
    t = files
    lines = (t / "fresh.csv").read_text().splitlines()
    lines[3] = ",".join(lines[3].split(",")[:-1] + ["100"])
    (t / "high.csv").write_text("\n".join(lines) + "\n")
    assert main(["verify", str(t / "calib.json"), str(t / "high.csv")]) == 2
    err = capsys.readouterr().err
    assert "high.csv line 4: z = 100 but this calibration holds at its working height z = 167.417" in err
    assert main(["verify", str(t / "calib.json"), str(t / "fresh.csv"), "--tolerance", "-2"]) == 2
    assert "the tolerance must be a positive number of mm; got -2.0" in capsys.readouterr().err
    assert main(["verify", str(t / "missing.json"), str(t / "fresh.csv")]) == 2
    assert "missing.json: no such file" in capsys.readouterr().err
    (t / "h.jsonl").write_text("garbage\n")
    assert main(["verify", str(t / "calib.json"), str(t / "fresh.csv"), "--history", str(t / "h.jsonl"),
                 "--plot", str(t / "never.png")]) == 2
    assert "h.jsonl line 1: not valid JSON" in capsys.readouterr().err
    assert not (t / "never.png").exists() and (t / "h.jsonl").read_text() == "garbage\n"
    assert main(["history", str(t / "nothing.jsonl")]) == 2
    assert "nothing.jsonl: no such file" in capsys.readouterr().err
    (t / "empty.jsonl").write_text("")
    assert main(["history", str(t / "empty.jsonl")]) == 2
    assert "the history is empty" in capsys.readouterr().err


def test_cli_verify_exit_status_without_traceback(files):
    t = files
    r = subprocess.run([sys.executable, "-m", "eyetohand.cli", "verify", str(t / "calib.json"), str(t / "bumped.csv")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "verdict: FAIL" in r.stdout and r.stderr == ""


def test_cli_calibrate_update(files, capsys):
    t = files
    before = (t / "calib.json").read_bytes()
    assert main(["calibrate", "--update", str(t / "calib.json"), str(t / "fresh.csv"), "-o", str(t / "new.json")]) == 0
    out = capsys.readouterr().out
    assert "refit of" in out and "with its 16 pairs and 12 new ones" in out
    assert "the map moved by max" in out and "over the area both were calibrated on" in out
    assert "renamed 12 new ids already in" in out
    assert (t / "calib.json").read_bytes() == before
    new = eh.Calibration.load(t / "new.json")
    assert len(new.pairs) == 28 and new.model.kind == eh.Calibration.load(t / "calib.json").model.kind
    assert main(["calibrate", "--update", str(t / "calib.json"), str(t / "fresh.csv"), "-o", str(t / "x.json"),
                 "--model", "affine"]) == 2
    assert "--update refits with the model, optimizer, settings, seed, outlier mode and on-axis choice of" in capsys.readouterr().err
    assert not (t / "x.json").exists()
    assert main(["calibrate", "--update", str(t / "nope.json"), str(t / "fresh.csv"), "-o", str(t / "x.json")]) == 2
    assert "nope.json: no such file" in capsys.readouterr().err


# --------------------------------------------------------------------------- service

@pytest.fixture()
def client(tmp_path):
    import warnings
    with warnings.catch_warnings():            # starlette's notice about httpx, on import
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    from eyetohand.service import create_app
    with TestClient(create_app(tmp_path / "data"), base_url="http://127.0.0.1:8000") as c:
        yield c


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_service_verify(client, cell):
    cal_pairs = cell.calibration_pairs(seed=0)[0]
    r = client.post("/api/calibrations", json={"pairs": cal_pairs.to_records()})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    stored = eh.Calibration.from_dict(client.get(f"/api/calibrations/{cid}").json())
    before = client.get(f"/api/calibrations/{cid}").text
    for c, passed in ((cell, True), (physical(cell, "shift"), False)):
        fp = fresh(c, n=12, seed=11)
        r = client.post(f"/api/calibrations/{cid}/verify", json={"pairs": fp.to_records()})
        assert r.status_code == 200, r.text
        d = r.json()
        want = verify(stored, fp).to_dict()
        for k in ("rms", "max", "expected_rms", "tolerance"):
            assert d[k] == pytest.approx(want[k], rel=1e-12), k
        assert (d["passed"], d["verdict"]) == (want["passed"], want["verdict"])
        assert d["passed"] is passed and d["pattern"]["kind"] == want["pattern"]["kind"]
        assert d["schema"] == "eyetohand.verification" and len(d["points"]) == 12
    r = client.post(f"/api/calibrations/{cid}/verify", json={"pairs": fp.to_records(), "tolerance": 1.0})
    assert r.json()["tolerance"] == 1.0 and r.json()["passed"] is True
    assert client.get(f"/api/calibrations/{cid}").text == before            # never changed
    assert "/api/calibrations/{cid}/verify" in client.get("/openapi.json").json()["paths"]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_service_verify_errors(client, cell):
    cid = client.post("/api/calibrations", json={"pairs": cell.calibration_pairs(seed=0)[0].to_records()}).json()["id"]
    recs = fresh(cell, n=6).to_records()
    r = client.post("/api/calibrations/nope/verify", json={"pairs": recs})
    assert r.status_code == 404 and r.json()["detail"] == "no calibration with id 'nope'"
    cases = [
        ({"pairs": recs, "tolerance": -1}, "the tolerance must be a positive number of mm; got -1.0"),
        ({"pairs": recs, "tolerance": "x"}, "tolerance is not a number ('x')"),
        ({"pairs": []}, "pairs is empty; give at least 1"),
        ({"pairs": recs, "units": "m"}, "the pairs are in m but the calibration is in mm"),
        ({"pairs": [{**recs[0], "z": 10.0}] + recs[1:]}, "z = 10 but this calibration holds at its working height"),
        ({"pairs": [{k: v for k, v in recs[0].items() if k != "x"}]}, "pairs[0].x: missing field"),
        ({"pairs": recs, "extra": 1}, "extra: unknown field"),
    ]
    for body, msg in cases:
        r = client.post(f"/api/calibrations/{cid}/verify", json=body)
        assert r.status_code == 422, (body, r.text)
        assert msg in r.json()["detail"]


# --------------------------------------------------------------------------- the page (headless Chromium)

@pytest.mark.browser
def test_page_verify_panel(tmp_path, cell):
    """Open a stored calibration, upload fresh pairs in the Verify panel: the page shows the API's
    verdict, rms, diagnosis and one row per pair."""
    import os
    import httpx
    from eyetohand.service import create_app

    chromium = "/usr/bin/chromium"
    if not os.path.exists(chromium):
        pytest.fail(f"{chromium} is missing: install Debian's chromium (apt-get install -y chromium)")
    from conftest import start_server
    base, stop = start_server(create_app(tmp_path / "data"))
    try:
        cid = httpx.post(f"{base}/api/calibrations",
                         json={"pairs": cell.calibration_pairs(seed=0)[0].to_records()}).json()["id"]
        fp = fresh(physical(cell, "shift"), n=12, seed=12)
        fp.to_csv(tmp_path / "bumped.csv")
        want = httpx.post(f"{base}/api/calibrations/{cid}/verify", json={"pairs": fp.to_records()}).json()
        from playwright.sync_api import sync_playwright
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=["--headless", "--no-sandbox", "--disable-gpu"])
            page = b.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(20_000)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/")
            page.click(f"#stored tbody tr[data-id='{cid}'] button:text('open')")
            page.wait_for_selector("#verify-card:not([hidden])")
            page.set_input_files("#verify-file", str(tmp_path / "bumped.csv"))
            page.wait_for_selector("#verify-status.ok")
            page.click("#verify-run")
            page.wait_for_selector("#verify-out:not([hidden])")
            assert page.text_content("#verify-verdict").startswith("FAIL: rms")
            assert "fail" in page.get_attribute("#verify-verdict", "class")
            assert page.text_content("#verify-rms").strip() == f"{want['rms']:.4f} mm"
            assert page.text_content("#verify-diagnosis").startswith("uniform shift: the camera or the robot moved")
            assert page.locator("#verify-table tbody tr").count() == 12
            page.fill("#verify-tol", "1")
            page.click("#verify-run")
            page.wait_for_function("() => document.querySelector('#verify-verdict').textContent.startsWith('PASS')")
            page.screenshot(path=str(tmp_path / "verify.png"), full_page=True)
            assert not errors, errors
            b.close()
    finally:
        stop()
