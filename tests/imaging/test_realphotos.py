"""The real-photo data (benchmarks/data/realphotos/) and the machinery of ``python -m benchmarks realphotos``.

* the committed CSVs are what OpenCV detects in the committed JPEGs (0.01 px), and every CSV names
  a photo of the manifest with its SHA-256;
* the numbering is the plate's in every photo: the lattice is never mirrored, and on the
  three-camera rig the cameras' relative pose comes out the same in every shot (a half turn of one
  photo's numbering would turn it by 180 degrees);
* the reference's camera: ``cv2.calibrateCamera`` on the committed points reproduces BoofCV's own
  published calibration of the Sony camera, reprojects within a stated rms on every camera, and
  finds the dashcam's strong barrel distortion;
* the pair sets, the reference map, the hull distances and the summary against hand computations.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from benchmarks import bench_realphotos as br
from benchmarks import realphotos as rp

MANIFEST = rp.manifest()
JPEGS = [(cid, p) for cid, c in MANIFEST["cameras"].items() for p in c["photos"] if p.get("jpeg")]


# --------------------------------------------------------------------------- the committed data

@pytest.mark.parametrize("cam_id,photo", JPEGS, ids=[f"{c}/{p['file']}" for c, p in JPEGS])
def test_committed_csv_is_what_opencv_detects_in_the_committed_jpeg(cam_id, photo):
    """The detector (seeded as the extraction seeded it) finds the committed corners to 0.01 px, in
    OpenCV's order or its reverse (which end OpenCV starts from is not stable across versions and
    seeds; the committed numbering is the plate's, decided by the rules checked here and below)."""
    path = rp.DATA / cam_id / photo["jpeg"]
    assert rp.sha256(path) == photo["sha256"]
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert [gray.shape[1], gray.shape[0]] == photo["size"]
    cam = rp.CAMERAS[cam_id]
    uv, _ = rp.detect(gray, cam)
    assert uv is not None, f"{cam_id} {photo['file']}: the target is no longer found"
    ids, csv_uv, xy, colrow = rp.read_csv(rp.DATA / cam_id / photo["csv"])
    err = min(np.max(np.abs(uv - csv_uv)), np.max(np.abs(uv[::-1] - csv_uv)))
    assert err < 0.01                                                   # px
    want_xy, want_ids, want_cr = rp.plate_xy(cam)
    assert ids == want_ids and np.array_equal(xy, want_xy) and np.array_equal(colrow, want_cr)
    # the numbering rule of the board, on the committed numbering
    if cam.orientation == "symmetric":
        assert not rp.convention_turned(csv_uv, cam.cols)              # row 0 runs toward +u
    elif cam.orientation == "colours":
        turned, grey = rp.colours_turned(gray, csv_uv, cam.cols)
        assert not turned and grey > rp.COLOUR_MARGIN                   # the first cell is the black one


def test_every_csv_names_its_photo_and_holds_the_whole_lattice():
    seen = 0
    for cam_id, c in MANIFEST["cameras"].items():
        cam = rp.CAMERAS[cam_id]
        assert c["target"]["cols"] == cam.cols and c["target"]["rows"] == cam.rows
        for p in c["photos"]:
            if not p["csv"]:
                assert p["note"]
                continue
            text = (rp.DATA / cam_id / p["csv"]).read_text(encoding="utf-8")
            assert f"/{p['file']} " in text.splitlines()[0]
            assert re.search(rf"# sha256 {p['sha256']}, image {p['size'][0]} x {p['size'][1]} px", text)
            assert cam.detector["function"] in text and "# units: mm" in text
            ids, uv, xy, cr = rp.read_csv(rp.DATA / cam_id / p["csv"])
            assert len(uv) == cam.cols * cam.rows == p["points"]
            # the lattice turns like the image (a mirrored numbering would be -1)
            assert rp.handedness(uv, cam.cols) == 1
            seen += 1
    assert seen == 13 + 6 + 18 + 27 + 26 + 26


def test_the_rig_sees_one_numbering_in_every_shot():
    """The three trinocular cameras are fixed to each other: the pose of one relative to another,
    from each shot's plate pose, is the same in every shot only if every photo numbers the board's
    corners the same way.  Measured: 2.78-3.02 and 10.09-10.46 degrees over 26 shots."""
    R = {}
    for side in ("left", "middle", "right"):
        photos = rp.load_camera(f"tri-{side}")
        obj = [np.column_stack([p.xy, np.zeros(len(p.xy))]).astype(np.float32) for p in photos]
        _, _, _, rv, _ = cv2.calibrateCamera(obj, [p.uv.astype(np.float32) for p in photos], photos[0].size,
                                             None, None, flags=br.REF_FLAGS)
        for p, r in zip(photos, rv):
            R[side, int(re.findall(r"\d+", p.file)[0])] = cv2.Rodrigues(r)[0]
    for other, expected in (("middle", 2.9), ("right", 10.3)):
        shots = sorted(n for s, n in R if s == other and ("left", n) in R)
        assert len(shots) >= 25
        ang = np.array([np.degrees(np.linalg.norm(cv2.Rodrigues(R[other, n] @ R["left", n].T)[0])) for n in shots])
        assert np.all(np.abs(ang - expected) < 0.5), (other, ang.round(2))


# --------------------------------------------------------------------------- the reference's camera

def test_calibrate_camera_on_the_committed_points_gives_boofcvs_published_calibration():
    """BoofCV's intrinsic.yaml (the source's own calibration of these 13 photos, pinhole with k1, k2
    and no tangential terms) against cv2.calibrateCamera with the same model on the committed
    corners.  Measured: focal lengths 0.1 %, principal point 1.1 px, k1 0.002, k2 0.011 apart."""
    photos = rp.load_camera("sony-chess")
    pub = MANIFEST["cameras"]["sony-chess"]["published_intrinsics"]
    obj = [np.column_stack([p.xy, np.zeros(len(p.xy))]).astype(np.float32) for p in photos]
    rms, K, d, _, _ = cv2.calibrateCamera(obj, [p.uv.astype(np.float32) for p in photos], (640, 480), None, None,
                                          flags=cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    d = d.ravel()
    assert len(photos) == 13 and rms < 0.2
    assert K[0, 0] == pytest.approx(pub["fx"], rel=0.005) and K[1, 1] == pytest.approx(pub["fy"], rel=0.005)
    assert abs(K[0, 2] - pub["cx"]) < 2.0 and abs(K[1, 2] - pub["cy"]) < 2.0
    assert abs(d[0] - pub["k1"]) < 0.01 and abs(d[1] - pub["k2"]) < 0.03


#: reprojection rms (px) of the reference's camera model on all of a camera's photos, bound and
#: measured: the dashcam's JPEGs are heavily compressed and its board is likely not flat (the worst
#: photos 1.1-1.3 px); the circle grid's centres are blob centroids, biased under perspective
RMS_BOUND = {"sony-chess": 0.2, "sony-circles": 0.5, "udacity": 0.9, "tri-left": 0.32, "tri-middle": 0.32,
             "tri-right": 0.32}


@pytest.mark.parametrize("cam_id", list(rp.CAMERAS))
def test_the_reference_camera_and_its_leave_one_out(cam_id):
    photos = rp.load_camera(cam_id)
    full = br.calibrate_lens(photos)
    assert full.views == len(photos) and full.rms < RMS_BOUND[cam_id]
    out = br.calibrate_lens(photos, leave_out=photos[0].file)
    assert out.views == len(photos) - 1
    # one photo fewer moves the camera little: focal length within 1 %, the lens within 0.02 in k1
    assert out.K[0, 0] == pytest.approx(full.K[0, 0], rel=0.01)
    assert abs(out.dist[0] - full.dist[0]) < 0.02
    if cam_id == "udacity":                # the dashcam's barrel distortion (k1 -0.257 measured)
        assert full.dist[0] < -0.2
    if cam_id.startswith("tri-"):          # a long lens: 1833-1842 px measured on 1224 px
        assert 1800 < full.K[0, 0] < 1880


# --------------------------------------------------------------------------- the machinery

def test_axis_choices_and_placements_by_hand():
    # 3 of 4 indices: the whole axis with even gaps first, then every spread choice
    assert br.axis_choices(4, 3) == [(0, 2, 3), (0, 1, 2), (0, 1, 3), (1, 2, 3)]
    assert br.axis_choices(6, 3)[0] == (0, 2, 5)
    assert br.axis_choices(4, 4) == [(0, 1, 2, 3)]
    for m, k in ((13, 3), (13, 5), (9, 4), (6, 5), (10, 4)):
        for ch in br.axis_choices(m, k):
            g = np.diff(ch)
            assert len(ch) == k and ch[0] <= 1 and ch[-1] >= m - 2 and g.min() >= 1 and g.max() - g.min() <= 1
    rng = np.random.default_rng(0)
    # the 4 x 6 Sony board: 9 pairs are columns (0, 2, 3) x rows (0, 2, 5), the other 15 are check points
    first = br.placements(4, 6, 9, 3, rng)
    assert first[0].tolist() == [0, 2, 3, 8, 10, 11, 20, 22, 23]
    assert len(first) == 3 and len({tuple(p) for p in first}) == 3
    assert br.shape(4, 6, 15) == (3, 5) and br.shape(13, 9, 15) == (5, 3)
    assert br.placements(4, 6, 20, 1, rng) == []      # 4 check points left, fewer than MIN_CHECK
    assert br.placements(4, 6, 25, 1, rng) == []      # no 5 x 5 sub-grid on 4 columns
    # the seed decides the draws, and the same seed draws the same
    a = br.placements(13, 9, 9, 4, np.random.default_rng(5))
    b = br.placements(13, 9, 9, 4, np.random.default_rng(5))
    assert [x.tolist() for x in a] == [x.tolist() for x in b]


def test_outside_distance_by_hand():
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    d = br.outside_px(sq, np.array([[5.0, 5.0], [12.0, 5.0], [10.0, 10.0], [10.5, 5.0], [13.0, 14.0]]))
    assert np.allclose(d, [0.0, 2.0, 0.0, 0.5, 5.0], atol=1e-6)


def _synthetic_photo(noise_px: float) -> rp.Photo:
    """A 4 x 6 lattice (the Sony board, 30 mm) seen through a known homography, with seeded noise."""
    xy, ids, cr = rp.plate_xy(rp.CAMERAS["sony-chess"])
    H = np.array([[3.1, 0.3, 160.0], [-0.2, 2.2, 60.0], [2e-4, -3e-4, 1.0]])
    q = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    uv = q[:, :2] / q[:, 2:] + np.random.default_rng(3).normal(0, noise_px, (len(xy), 2))
    return rp.Photo("sony-chess", "synthetic.jpg", (640, 480), uv, xy, ids, cr, False)


def test_reference_is_a_least_squares_homography_when_the_lens_is_none():
    """With no distortion and K = I the reference is the homography fitted by least squares in mm
    to the raw pixels: on a noise-free projective view it is exact, and on noisy pixels it is the
    same fit as eyetohand's ``homography`` and OpenCV's findHomography (method 0, refined in mm), so
    both score 1.00 against it; the set has the 15 other corners as check points."""
    lens = br.Lens(np.eye(3), np.zeros(5), 0.0, 0)
    exact = _synthetic_photo(0.0)
    idx = br.placements(4, 6, 9, 1, np.random.default_rng(0))[0]
    f = br.reference_map(lens, exact.uv[idx], exact.xy[idx])
    assert np.max(np.abs(f(exact.uv) - exact.xy)) < 1e-6              # mm
    rec = br.run_set("sony-chess", _synthetic_photo(0.3), lens, 9, 0, idx)
    assert rec["n_check"] == 15 and rec["ids"] == ["r0c0", "r0c2", "r0c3", "r2c0", "r2c2", "r2c3", "r5c0", "r5c2",
                                                    "r5c3"]
    assert rec["ref_rms"] > 0.01
    assert rec["fits"]["homography"]["ratio"] == pytest.approx(1.0, abs=1e-5)
    assert rec["fits"]["cv2.findHomography"]["ratio"] == pytest.approx(1.0, abs=1e-5)
    assert rec["fits"]["pinhole"]["rms"] is None and "12 pairs" in rec["fits"]["pinhole"]["refused"]
    # every check point of this view is inside or on the hull (a homography keeps lines straight):
    # the distance outside is noise, well under a pixel
    assert rec["outside"]["max_px"] < 1.0


def test_reference_undoes_a_known_lens():
    """Pixels of a plate made with cv2.projectPoints through a known lens (k1 = -0.25): undistorted
    with that lens, a homography maps them to the plate to 1e-4 mm (what undistortPoints' iteration
    leaves on a 30 mm grid)."""
    K = np.array([[700.0, 0, 310], [0, 700.0, 245], [0, 0, 1]])
    dist = np.array([-0.25, 0.1, 0.0, 0.0, 0.0])
    xy, ids, cr = rp.plate_xy(rp.CAMERAS["sony-chess"])
    obj = np.column_stack([xy - xy.mean(axis=0), np.zeros(len(xy))])
    uv, _ = cv2.projectPoints(obj, np.array([0.2, -0.3, 0.1]), np.array([0.0, 0.0, 400.0]), K, dist)
    uv = uv.reshape(-1, 2)
    idx = br.placements(4, 6, 9, 1, np.random.default_rng(0))[0]
    f = br.reference_map(br.Lens(K, dist, 0.0, 0), uv[idx], obj[idx, :2])
    assert np.max(np.abs(f(uv) - obj[:, :2])) < 1e-4
    # the homography alone, on the distorted pixels, is far off (the lens is strong)
    H, _ = cv2.findHomography(uv[idx], obj[idx, :2], 0)
    q = np.column_stack([uv, np.ones(len(uv))]) @ H.T
    assert np.max(np.abs(q[:, :2] / q[:, 2:] - obj[:, :2])) > 0.3


def test_summary_by_hand():
    """Two sets with ratios 1 and 4: geometric mean 2, worst 4; a refused fit is counted, not scored."""
    def rec(ratio, model, rejected):
        fits = {c.name: {"ratio": ratio, "rms": ratio, "cpu_s": 0.5} for c in br.CONTENDERS}
        for a in br.AUTOS:
            fits[a].update(model=model, rejected=rejected, n_outside=1)
        fits["pinhole"] = {"ratio": None, "rms": None, "refused": "needs 12 pairs", "cpu_s": 0.0}
        return {"camera": "sony-chess", "n": 9, "ref_rms": 0.1, "n_check": 15, "fits": fits,
                "outside": {"n_out": 2, "n_out_edge": 2, "n_hair": 1, "n_few": 1, "n_far": 0}}
    rows = br.summarise([rec(1.0, "lens-k1", []), rec(4.0, "homography", ["r0c0", "r5c3"])])
    assert [r["camera"] for r in rows] == ["sony-chess", "all"]
    r = rows[0]
    assert r["sets"] == 2 and r["geomean"]["auto"] == pytest.approx(2.0) and r["worst"]["auto"] == 4.0
    assert r["geomean"]["pinhole"] is None and r["refused"]["pinhole"] == 2
    assert r["chosen"]["auto"] == {"lens-k1": 1, "homography": 1}
    assert r["rejections"]["auto"] == {"sets": 1, "pairs": 2}
    assert r["warning_sets"] == 2 and r["outside"]["n_out"] == 4 and r["n_check"] == 30


# --------------------------------------------------------------------------- the docs

def test_the_docs_table_is_the_benchmarks_last_run():
    """docs/accuracy.md's real-photo table against benchmarks/results/realphotos.json, number by
    number with the rounding of the printed digits as tolerance (an iterative fit's last digits
    differ between machines; habit 20)."""
    import json
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    text = (root / "docs" / "accuracy.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- realphotos-table: begin[^\n]*-->\n\n(.*?)\n\n<!-- realphotos-table: end -->", text, re.S)
    assert m, "docs/accuracy.md: no real-photo table between the markers"
    summary = {(r["camera"], r["n"]): r for r in
               json.loads((root / "benchmarks" / "results" / "realphotos.json").read_text(encoding="utf-8"))["summary"]}
    lines = [l for l in m.group(1).splitlines() if l.startswith("| ") and "---" not in l]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert head[4:] == [c.name for c in br.CONTENDERS]
    seen = set()
    for line in lines[1:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        key = (cells[0].strip("*"), int(cells[1]))
        r = summary[key]
        seen.add(key)
        assert int(cells[2]) == r["sets"]
        assert abs(float(cells[3]) - r["ref_rms_median"]) <= 6e-5
        for name, cell in zip(head[4:], cells[4:]):
            if r["geomean"][name] is None:
                assert cell == "-"
                continue
            g, w = map(float, re.match(r"([\d.]+) \(([\d.]+)\)", cell).groups())
            assert abs(g - r["geomean"][name]) <= 0.006 and abs(w - r["worst"][name]) <= 0.006, (key, name)
    want = {k for k in summary if k[0] == "all" or k[1] in br.DOCS_PAIRS}
    assert seen == want, "the docs table must show every camera at 9 and 15 pairs and all cameras at each count"
