"""Exports read back by OpenCV, by json and csv, and by the package, against ``Calibration.map``.

Every model kind (the registry and the corrected kinds ``<base>+rbf``), at one height, at several
heights where the kind allows and with a tool offset, in every format: the OpenCV YAML and the flat
JSON reproduce ``Calibration.map`` (with ``rz``) to ``TOL`` (1e-11) of the robot span when read by
OpenCV's functions and by numpy following the formula; the lookup table's stated interpolation
error holds at random pixels to 2 %; a format that cannot carry a kind refuses and names the ones
that can.
"""

import json

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand.cli import main
from eyetohand.exchange.export import FORMATS, export
from eyetohand.exchange.lut import read_lut
from eyetohand.simulate import CELLS

CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)
#: OpenCV YAML and flat JSON against Calibration.map, relative to the robot span (measured over every
#: kind and scene: at most 2e-15 for the YAML, 8e-14 for the JSON, whose Gaussian sums are written out)
TOL = 1e-11


@pytest.fixture(scope="module")
def paper_pairs():
    return eh.datasets.paper().calibration


@pytest.fixture(scope="module")
def cals(paper_pairs):
    """Calibrations of every kind the exports treat: the paper data and simulated cells."""
    out = {kind: eh.calibrate(paper_pairs, model=kind, outliers="none")
           for kind in ("homography", "affine", "similarity", "lens-k1", "poly2")}
    out["paper"] = eh.calibrate(paper_pairs, model="paper", optimizer="none", outliers="none")
    out["auto"] = eh.calibrate(paper_pairs)
    wide = CELLS["wide-angle"]()
    out["lens"] = (eh.calibrate(wide.calibration_pairs(seed=0)[0], model="lens", outliers="none"), wide)
    mirrored = CELLS["mirrored"]()
    out["similarity-mirrored"] = eh.calibrate(mirrored.calibration_pairs(seed=0)[0], model="similarity",
                                              outliers="none")
    two = CELLS["two-heights"]()
    pairs2 = two.calibration_pairs(seed=0)[0]
    out["multiheight"] = eh.calibrate(pairs2, model="multiheight", outliers="none")
    out["multiheight-lens"] = eh.calibrate(pairs2, model="multiheight-lens", outliers="none")
    return out


def random_pixels(cal, n=2000, seed=0, size=None):
    rng = np.random.default_rng(seed)
    if size is not None:
        return rng.uniform([0, 0], [size[0] - 1, size[1] - 1], (n, 2))
    lo, hi = cal.pairs.uv.min(0), cal.pairs.uv.max(0)
    pad = 0.1 * (hi - lo)
    return rng.uniform(lo - pad, hi + pad, (n, 2))


def span(cal):
    return float(np.ptp(cal.pairs.xyz[:, :2], axis=0).max())


def read_cv(path, *names):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    out = {n: fs.getNode(n) for n in names}
    return fs, out


# --------------------------------------------------------------------------- opencv

def test_default_corrected_model_refuses_opencv_and_goes_to_json(tmp_path, cals):
    """The automatic choice on the paper data is a residual-corrected homography: OpenCV has no
    function for its correction, so the YAML refuses and names the formats that carry it; the flat
    JSON does, exactly (its formula, by numpy)."""
    cal = cals["auto"]
    assert cal.model.kind == "homography+rbf"
    assert cal.model.state["correction"]["kernel"] == "gaussian"
    with pytest.raises(eh.InputError, match=r"^format 'opencv' cannot express model 'homography\+rbf' exactly: a "
                                            r"residual correction .* is no OpenCV function; use format 'json' "
                                            r"\(its parameters and formula\) or 'lut' \(a lookup table\)$"):
        export(cal, "opencv", tmp_path / "cal.yml")
    assert not (tmp_path / "cal.yml").exists()
    d = load_flat(cal, tmp_path)
    assert d["form"] == "projective+rbf" and len(d["correction_centres"]) == 16
    uv = random_pixels(cal)
    np.testing.assert_allclose(flat_reader(d, uv), cal.map(uv), rtol=0, atol=TOL * span(cal))
    # the correction matters: the homography part alone is off by up to its size
    base = flat_reader({**d, "form": "projective"}, uv)
    assert np.abs(base - cal.map(uv)).max() > 1e-3


@pytest.mark.parametrize("kind", ["homography"])
def test_opencv_homography_is_exact(tmp_path, cals, kind):
    cal = cals[kind]
    assert cal.model.kind == "homography"
    path = tmp_path / "cal.yml"
    export(cal, "opencv", path)
    fs, n = read_cv(path, "model", "units", "z", "pixel_to_robot", "note")
    assert n["model"].string() == "homography" and n["units"].string() == "mm"
    assert n["z"].real() == pytest.approx(cal.model.state["z0"], abs=1e-12)
    H = n["pixel_to_robot"].mat()
    assert H.shape == (3, 3)
    uv = random_pixels(cal)
    got = cv2.perspectiveTransform(uv.reshape(-1, 1, 2), H).reshape(-1, 2)
    np.testing.assert_allclose(got, cal.map(uv)[:, :2], rtol=0, atol=TOL * span(cal))


@pytest.mark.parametrize("kind", ["affine", "similarity", "similarity-mirrored"])
def test_opencv_affine_and_similarity_are_exact(tmp_path, cals, kind):
    cal = cals[kind]
    path = tmp_path / "cal.yml"
    export(cal, "opencv", path)
    fs, n = read_cv(path, "pixel_to_robot", "note")
    A = n["pixel_to_robot"].mat()
    assert A.shape == (2, 3)
    assert "cv2.transform" in n["note"].string()
    uv = random_pixels(cal)
    got = cv2.transform(uv.reshape(-1, 1, 2), A).reshape(-1, 2)
    np.testing.assert_allclose(got, cal.map(uv)[:, :2], rtol=0, atol=TOL * span(cal))


@pytest.mark.parametrize("kind", ["lens", "lens-k1"])
def test_opencv_lens_is_camera_matrix_distortion_and_homography(tmp_path, cals, kind):
    cal = cals[kind]
    size = None
    if isinstance(cal, tuple):
        cal, cell = cal
        size = (cell.camera.width, cell.camera.height)
    path = tmp_path / "lens.yml"
    export(cal, "opencv", path)
    fs, n = read_cv(path, "camera_matrix", "distortion_coefficients", "plane_homography", "note")
    K, D, H = (n[k].mat() for k in ("camera_matrix", "distortion_coefficients", "plane_homography"))
    assert K.shape == (3, 3) and D.shape == (1, 4) and H.shape == (3, 3)
    if kind == "lens-k1":
        assert np.all(D[0, 1:] == 0)
    assert "not a calibrated focal length" in n["note"].string()
    uv = random_pixels(cal, size=size)                  # the whole wide-angle image, corners included
    p = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=CRITERIA)
    got = cv2.perspectiveTransform(p, H).reshape(-1, 2)
    np.testing.assert_allclose(got, cal.map(uv)[:, :2], rtol=0, atol=TOL * span(cal))


def test_opencv_paper_matrix_B(tmp_path, cals):
    cal = cals["paper"]
    path = tmp_path / "paper.yml"
    export(cal, "opencv", path)
    fs, n = read_cv(path, "B", "note")
    B = n["B"].mat()
    assert B.shape == (3, 4)
    assert "eq. (10)-(13)" in n["note"].string()
    uv = random_pixels(cal)
    w = np.column_stack([uv, np.ones(len(uv))])
    xyz = np.linalg.solve(B[:, :3], (w - B[:, 3]).T).T          # the note's formula
    np.testing.assert_allclose(xyz, cal.map(uv), rtol=0, atol=TOL * span(cal))


def test_opencv_multiheight_needs_a_height_and_is_exact_there(tmp_path, cals):
    cal = cals["multiheight"]
    path = tmp_path / "mh.yml"
    with pytest.raises(eh.InputError, match=r"maps at any height in \[0, 80\].*give the height z"):
        export(cal, "opencv", path)
    assert not path.exists()
    with pytest.raises(eh.MappingError, match="outside the calibrated heights"):
        export(cal, "opencv", path, z=500.0)
    export(cal, "opencv", path, z=40.0)
    fs, n = read_cv(path, "pixel_to_robot", "z")
    assert n["z"].real() == 40.0
    uv = random_pixels(cal)
    got = cv2.perspectiveTransform(uv.reshape(-1, 1, 2), n["pixel_to_robot"].mat()).reshape(-1, 2)
    np.testing.assert_allclose(got, cal.map(uv, 40.0)[:, :2], rtol=0, atol=TOL * span(cal))

    cal = cals["multiheight-lens"]
    export(cal, "opencv", path, z=10.0)
    fs, n = read_cv(path, "camera_matrix", "distortion_coefficients", "plane_homography")
    p = cv2.undistortPoints(uv.reshape(-1, 1, 2), n["camera_matrix"].mat(), n["distortion_coefficients"].mat(),
                            criteria=CRITERIA)
    got = cv2.perspectiveTransform(p, n["plane_homography"].mat()).reshape(-1, 2)
    np.testing.assert_allclose(got, cal.map(uv, 10.0)[:, :2], rtol=0, atol=TOL * span(cal))


def test_opencv_refuses_a_polynomial_and_keeps_the_file(tmp_path, cals):
    path = tmp_path / "poly.yml"
    path.write_text("precious")
    with pytest.raises(eh.InputError, match="cannot express model 'poly2' exactly: a polynomial map is not a "
                                            "camera matrix.*use format 'json'.*or 'lut'"):
        export(cals["poly2"], "opencv", path)
    assert path.read_text() == "precious"


# --------------------------------------------------------------------------- json

def load_flat(cal, tmp_path):
    path = tmp_path / "flat.json"
    export(cal, "json", path)
    d = json.loads(path.read_text())
    assert d["format"] == "eyetohand-map" and d["model"] == cal.model.kind and d["units"] == cal.units
    assert all(not isinstance(v, dict) or all(isinstance(x, float) for x in v.values()) for v in d.values())
    return d


@pytest.mark.parametrize("kind", ["homography", "affine", "similarity", "similarity-mirrored"])
def test_json_matrix_formula_reimplemented(tmp_path, cals, kind):
    cal = cals[kind]
    d = load_flat(cal, tmp_path)
    M = d["matrix"]
    uv = random_pixels(cal)
    u, v = uv[:, 0], uv[:, 1]
    if cal.model.kind == "homography":                     # the formula string, by hand
        w = M[2][0] * u + M[2][1] * v + M[2][2]
        x = (M[0][0] * u + M[0][1] * v + M[0][2]) / w
        y = (M[1][0] * u + M[1][1] * v + M[1][2]) / w
    else:
        assert len(M) == 2
        x = M[0][0] * u + M[0][1] * v + M[0][2]
        y = M[1][0] * u + M[1][1] * v + M[1][2]
    ref = cal.map(uv)
    np.testing.assert_allclose(np.column_stack([x, y]), ref[:, :2], rtol=0, atol=TOL * span(cal))
    assert d["z0"] == ref[0, 2]
    assert len(d["calibrated_area"]) >= 3


def test_json_poly_formula_from_the_parameter_names(tmp_path, cals):
    cal = cals["poly2"]
    d = load_flat(cal, tmp_path)
    uv = random_pixels(cal)
    s, cu, cv = d["uv_norm"]
    un, vn = s * (uv[:, 0] - cu), s * (uv[:, 1] - cv)
    sr, cx, cy = d["xy_norm"]
    acc = {"x": np.zeros(len(uv)), "y": np.zeros(len(uv))}
    for name, c in d["params"].items():
        axis, term = name.split("_")
        mono = np.ones(len(uv))
        for letter in term.replace("1", ""):
            mono = mono * (un if letter == "u" else vn)
        acc[axis] += c * mono
    got = np.column_stack([cx + acc["x"] / sr, cy + acc["y"] / sr])
    np.testing.assert_allclose(got, cal.map(uv)[:, :2], rtol=0, atol=TOL * span(cal))


def undistort_newton(xd, yd, k1, k2, p1, p2, k3=0.0):
    """The formula's undistortion, written from its description (Newton from (xd, yd) with a numeric
    Jacobian)."""
    def dist(x, y):
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        return x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    x, y = xd.copy(), yd.copy()
    h = 1e-7
    for _ in range(40):
        fx, fy = dist(x, y)
        ex, ey = fx - xd, fy - yd
        ax, ay = dist(x + h, y)
        bx, by = dist(x, y + h)
        a, b, c, e = (ax - fx) / h, (bx - fx) / h, (ay - fy) / h, (by - fy) / h
        det = a * e - b * c
        x, y = x - (e * ex - b * ey) / det, y - (a * ey - c * ex) / det
    return x, y


def test_json_lens_formula_reimplemented(tmp_path, cals):
    cal, cell = cals["lens"]
    d = load_flat(cal, tmp_path)
    P = d["params"]
    f, cu, cv = d["distortion_norm"]
    uv = random_pixels(cal)
    xp, yp = undistort_newton((uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f, P["k1"], P["k2"], P["p1"], P["p2"])
    s, cx, cy = d["xy_norm"]
    w = s * (P["h31"] * xp + P["h32"] * yp + 1)
    got = np.column_stack([(P["h11"] * xp + P["h12"] * yp + P["h13"]) / w + cx,
                           (P["h21"] * xp + P["h22"] * yp + P["h23"]) / w + cy])
    np.testing.assert_allclose(got, cal.map(uv)[:, :2], rtol=0, atol=TOL * span(cal))


def test_json_multiheight_formula_reimplemented(tmp_path, cals):
    cal = cals["multiheight-lens"]
    d = load_flat(cal, tmp_path)
    P = d["params"]
    f, cu, cv = d["distortion_norm"]
    s, cx, cy, cz = d["xyz_norm"]
    uv = random_pixels(cal)
    z = np.random.default_rng(3).uniform(0, 80, len(uv))
    xp, yp = undistort_newton((uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f, P["k1"], P["k2"], P["p1"], P["p2"])
    zn = s * (z - cz)
    A = np.stack([np.stack([P["p11"] - xp * P["p31"], P["p12"] - xp * P["p32"]], -1),
                  np.stack([P["p21"] - yp * P["p31"], P["p22"] - yp * P["p32"]], -1)], -2)
    b = np.stack([(xp * P["p33"] - P["p13"]) * zn + xp * P["p34"] - P["p14"],
                  (yp * P["p33"] - P["p23"]) * zn + yp * P["p34"] - P["p24"]], -1)
    xn = np.linalg.solve(A, b[..., None])[..., 0]
    got = np.column_stack([xn[:, 0] / s + cx, xn[:, 1] / s + cy])
    np.testing.assert_allclose(got, cal.map(uv, z)[:, :2], rtol=0, atol=TOL * span(cal))
    assert d["z_range"] == [0.0, 80.0]


def test_json_paper_formula(tmp_path, cals):
    cal = cals["paper"]
    d = load_flat(cal, tmp_path)
    B = np.array(d["B"])
    uv = random_pixels(cal)
    xyz = np.linalg.solve(B[:, :3], (np.column_stack([uv, np.ones(len(uv))]) - B[:, 3]).T).T
    np.testing.assert_allclose(xyz, cal.map(uv), rtol=0, atol=TOL * span(cal))


# --------------------------------------------------------------------------- lookup table

def bilinear_from_csv(path, uv):
    """Bilinear interpolation of the table written by export, from the CSV alone (numpy)."""
    head = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") and " = " in line:
            k, v = line[1:].split(" = ", 1)
            head[k.strip()] = v.strip()
    data = np.loadtxt(path, delimiter=",", skiprows=_header_lines(path), ndmin=2)
    nu, nv, step = int(head["nu"]), int(head["nv"]), float(head["step"])
    u0, v0 = float(head["u0"]), float(head["v0"])
    X, Y, Z = data[:, 2].reshape(nv, nu), data[:, 3].reshape(nv, nu), data[:, 4].reshape(nv, nu)
    a, b = (uv[:, 0] - u0) / step, (uv[:, 1] - v0) / step
    j, i = np.minimum(a.astype(int), nu - 2), np.minimum(b.astype(int), nv - 2)
    s, t = a - j, b - i
    out = []
    for T in (X, Y, Z):
        out.append((1 - s) * (1 - t) * T[i, j] + s * (1 - t) * T[i, j + 1] + (1 - s) * t * T[i + 1, j]
                   + s * t * T[i + 1, j + 1])
    return np.column_stack(out), head, data


def _header_lines(path):
    n = 0
    for line in path.read_text().splitlines():
        n += 1
        if line.startswith("u,v,"):
            return n
    raise AssertionError("no column header")


@pytest.mark.parametrize("kind, step, whole_image", [("homography", 10.0, False), ("lens-k1", 7.0, False),
                                                     ("lens", 16.0, True), ("poly2", 10.0, False)])
def test_lut_interpolation_error_is_stated_and_holds(tmp_path, cals, kind, step, whole_image):
    cal = cals[kind]
    size = None
    if isinstance(cal, tuple):
        cal, cell = cal
        size = (cell.camera.width, cell.camera.height) if whole_image else None
    path = tmp_path / "lut.csv"
    res = export(cal, "lut", path, step=step, **({"size": size} if size else {}))
    stated = res.details["interpolation_error_max"]
    _, head, data = bilinear_from_csv(path, np.zeros((0, 2)))
    assert float(head["interpolation_error_max"]) == pytest.approx(stated, rel=1e-3)
    assert head["model"] == cal.model.kind and head["units"] == cal.units
    # nodes: the model itself, written to the last digit
    np.testing.assert_array_equal(data[:, 2:5], cal.map(data[:, :2]))
    # random pixels inside the table: the stated maximum holds (to 2 %: it is measured at the
    # cell centres and edge midpoints, exactly the maximum for a locally quadratic map)
    nu, nv = int(head["nu"]), int(head["nv"])
    u0, v0 = float(head["u0"]), float(head["v0"])
    rng = np.random.default_rng(1)
    uv = rng.uniform([u0, v0], [u0 + (nu - 1) * step, v0 + (nv - 1) * step], (20000, 2))
    got, _, _ = bilinear_from_csv(path, uv)
    err = np.linalg.norm(got - cal.map(uv), axis=1)
    assert err.max() <= 1.02 * stated
    assert err.max() >= 0.5 * stated                      # and it is not a loose bound
    # the package's reader gives the same interpolation
    table = read_lut(path)
    np.testing.assert_allclose(table.map(uv), got, rtol=0, atol=TOL * span(cal))
    if whole_image:
        assert (u0, v0) == (0.0, 0.0) and u0 + (nu - 1) * step >= size[0] - 1 and v0 + (nv - 1) * step >= size[1] - 1


def test_lut_of_an_affine_map_is_exact_to_rounding(tmp_path, cals):
    res = export(cals["affine"], "lut", tmp_path / "a.csv", step=25)
    assert res.details["interpolation_error_max"] < 1e-8


def test_lut_scales_with_step_squared(tmp_path, cals):
    cal = cals["lens-k1"]
    e = [export(cal, "lut", tmp_path / f"l{s}.csv", step=s).details["interpolation_error_max"] for s in (5, 20)]
    assert 10 < e[1] / e[0] < 22                         # bilinear: error ~ step^2 (16x)


def test_lut_bad_options(tmp_path, cals):
    cal = cals["homography"]
    path = tmp_path / "t.csv"
    with pytest.raises(eh.InputError, match="`step` must be a positive number of pixels"):
        export(cal, "lut", path, step=0)
    with pytest.raises(eh.InputError, match="more than 4000000 nodes"):
        export(cal, "lut", path, step=0.01)
    with pytest.raises(eh.InputError, match="a lookup table holds at one: give the height z"):
        export(cals["multiheight"], "lut", path)
    with pytest.raises(eh.InputError, match="format 'json' takes no option 'step'"):
        export(cal, "json", path, step=3)
    with pytest.raises(eh.InputError, match="unknown export format 'xml'; choose one of opencv, json, lut"):
        export(cal, "xml", path)
    assert not path.exists()
    table = export(cals["multiheight"], "lut", path, z=40.0, step=20)
    assert read_lut(path).z == 40.0 and table.details["nu"] > 2
    with pytest.raises(eh.MappingError, match="outside the lookup table"):
        read_lut(path).map([[-1000.0, 0.0]])


def test_formats_registry_lists_all():
    assert list(FORMATS) == ["opencv", "json", "lut"]


# --------------------------------------------------------------------------- command line

def test_cli_export(tmp_path, cals, capsys):
    calfile = tmp_path / "cal.json"
    cals["homography"].save(calfile)
    out = tmp_path / "t.csv"
    assert main(["export", str(calfile), "--format", "lut", "--step", "20", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "bilinear interpolation error" in text and f"wrote {out}" in text
    yml = tmp_path / "h.yml"
    assert main(["export", str(calfile), "--format", "opencv", "-o", str(yml)]) == 0
    assert cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ).getNode("pixel_to_robot").mat().shape == (3, 3)


def test_cli_export_refusals_exit_2_and_keep_files(tmp_path, cals, capsys):
    calfile = tmp_path / "poly.json"
    cals["poly2"].save(calfile)
    out = tmp_path / "p.yml"
    out.write_text("precious")
    assert main(["export", str(calfile), "--format", "opencv", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("eyetohand export: error: format 'opencv' cannot express model 'poly2'")
    assert "Traceback" not in err
    assert out.read_text() == "precious"
    assert main(["export", str(calfile), "--format", "json", "-o", str(calfile)]) == 2
    assert "is the calibration file itself" in capsys.readouterr().err
    assert eh.Calibration.load(calfile).model.kind == "poly2"
    assert main(["export", str(calfile), "--format", "json", "--step", "3", "-o", str(out)]) == 2
    assert "--step does not apply to --format json" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["export", str(bad), "--format", "lut", "-o", str(out)]) == 2
    assert out.read_text() == "precious"


@pytest.fixture(scope="module")
def pinhole_cals():
    strong = CELLS["strong-wide-angle"]()
    size = (strong.camera.width, strong.camera.height)
    pairs = strong.calibration_pairs(seed=0)[0].with_image_size(size)
    two = CELLS["two-heights"]()
    return {"pinhole": (eh.calibrate(pairs, model="pinhole", outliers="none"), size),
            "pinhole-k1": (eh.calibrate(pairs, model="pinhole-k1", outliers="none"), size),
            "multiheight-pinhole": (eh.calibrate(two.calibration_pairs(seed=0)[0], model="multiheight-pinhole",
                                                 outliers="none"), None)}


@pytest.mark.parametrize("kind", ["pinhole", "pinhole-k1", "multiheight-pinhole"])
def test_opencv_pinhole_is_a_calibrated_camera(tmp_path, pinhole_cals, kind):
    """The exported camera reproduces the map through OpenCV twice: undistortPoints + the plane's
    homography, and (the camera itself) projectPoints of the mapped robot points back to their pixels."""
    cal, size = pinhole_cals[kind]
    path = tmp_path / "cam.yml"
    z = 40.0 if cal.model.multi_height else None
    if z is not None:
        with pytest.raises(eh.InputError, match="give the height z"):
            export(cal, "opencv", path)
        assert not path.exists()
    export(cal, "opencv", path, z=z)
    names = ("camera_matrix", "distortion_coefficients", "rvec", "tvec", "plane_homography", "z")
    fs, n = read_cv(path, *names)
    K, D, rvec, tvec, H = (n[k].mat() for k in names[:5])
    assert K.shape == (3, 3) and D.shape == (1, 5) and rvec.shape == (3, 1) and tvec.shape == (3, 1)
    if kind == "pinhole-k1":
        assert np.all(D[0, 1:] == 0)
    zz = n["z"].real()
    uv = random_pixels(cal, size=size)
    want = cal.map(uv, zz if cal.model.multi_height else None)
    p = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=CRITERIA)
    got = cv2.perspectiveTransform(p, H).reshape(-1, 2)
    np.testing.assert_allclose(got, want[:, :2], rtol=0, atol=TOL * span(cal))
    back, _ = cv2.projectPoints(np.column_stack([want[:, :2], np.full(len(uv), zz)]), rvec, tvec, K, D)
    np.testing.assert_allclose(back.reshape(-1, 2), uv, rtol=0, atol=1e-6)


def test_json_pinhole_formula_reimplemented(tmp_path, pinhole_cals):
    """The json formula, done by hand: undistort by Newton, the ray from the camera centre, the plane z0."""
    cal, size = pinhole_cals["pinhole"]
    path = tmp_path / "cam.json"
    export(cal, "json", path)
    d = json.loads(path.read_text())
    K = np.array(d["camera_matrix"])
    k1, k2, p1, p2, k3 = d["distortion_coefficients"]
    uv = random_pixels(cal, n=300, size=size)
    xd, yd = (uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]
    xp, yp = xd.copy(), yd.copy()
    for _ in range(200):                                   # fixed point, as OpenCV does
        r2 = xp ** 2 + yp ** 2
        rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        xp = (xd - (2 * p1 * xp * yp + p2 * (r2 + 2 * xp ** 2))) / rad
        yp = (yd - (p1 * (r2 + 2 * yp ** 2) + 2 * p2 * xp * yp)) / rad
    R, _ = cv2.Rodrigues(np.array(d["rvec"]))
    C = -R.T @ np.array(d["tvec"])
    ray = (R.T @ np.vstack([xp, yp, np.ones_like(xp)])).T
    X = C + ray * ((d["z0"] - C[2]) / ray[:, 2])[:, None]
    np.testing.assert_allclose(X[:, :2], cal.map(uv)[:, :2], rtol=0, atol=1e-8 * span(cal))


def test_lens_free_exports_exactly(tmp_path):
    """lens-free in OpenCV's terms (its fitted distortion centre in the camera matrix) and as json."""
    strong = CELLS["strong-wide-angle"]()
    size = (strong.camera.width, strong.camera.height)
    cal = eh.calibrate(strong.calibration_pairs(seed=0)[0].with_image_size(size), model="lens-free",
                       outliers="none")
    assert abs(cal.model.params[-2:]).max() > 1e-4              # the centre did move off its start
    export(cal, "opencv", tmp_path / "lf.yml")
    fs, n = read_cv(tmp_path / "lf.yml", "camera_matrix", "distortion_coefficients", "plane_homography")
    K, D, H = (n[k].mat() for k in ("camera_matrix", "distortion_coefficients", "plane_homography"))
    assert D.shape == (1, 5)
    uv = random_pixels(cal, size=size)
    p = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, criteria=CRITERIA)
    np.testing.assert_allclose(cv2.perspectiveTransform(p, H).reshape(-1, 2), cal.map(uv)[:, :2], rtol=0,
                               atol=TOL * span(cal))
    export(cal, "json", tmp_path / "lf.json")
    d = json.loads((tmp_path / "lf.json").read_text())
    assert d["model"] == "lens-free" and "- du" in d["formula"] and d["distortion_coefficients"] == D[0].tolist()


# --------------------------------------------------------------------------- every kind, every format
#
# Every registered model kind and every corrected kind <base>+rbf, fitted at one height, at several
# heights where the kind allows, and with a tool offset (poses at several tool angles), is written in
# every format.  A format either reproduces Calibration.map (with rz: the position to command) when
# read by an independent reader (OpenCV's FileStorage and functions; numpy following the JSON's
# formula text; bilinear interpolation of the CSV) or refuses, naming the formats that can carry it.
# Tolerances: OpenCV YAML and flat JSON TOL (1e-11) of the robot span; the lookup table within its
# stated interpolation error (+2 %, and 1e-12 of the span for the tables exact to rounding) at random
# pixels.

from functools import lru_cache

from eyetohand.models import CORRECTED_KINDS, MODELS, HeightMode, get_model
from eyetohand.models.forms import EXPORT_FORMATS

KINDS = list(MODELS) + CORRECTED_KINDS
OFFSET_ONE, OFFSET_HEIGHTS = (25.0, -8.0), (10.0, 4.0)


@lru_cache(maxsize=None)
def scene_pairs(scene):
    """The pairs of a scene: ``one`` (the wide-angle cell, one height), ``heights`` (two heights),
    ``offset-one`` and ``offset-heights`` (the same with a target off the tool axis and poses turned
    about one position)."""
    wide = CELLS["wide-angle"]()
    size = (wide.camera.width, wide.camera.height)
    two = CELLS["two-heights"]()
    if scene == "one":
        return wide.calibration_pairs(seed=0)[0].with_image_size(size)
    if scene == "heights":
        return two.calibration_pairs(seed=0)[0]
    if scene == "offset-one":
        return wide.rotation_pairs(offset=OFFSET_ONE, arc=120.0, n_poses=5, seed=0)[0].with_image_size(size)
    a, _ = two.rotation_pairs(offset=OFFSET_HEIGHTS, arc=90.0, n_poses=4, z=two.heights[0], seed=3)
    b, _ = two.rotation_pairs(offset=OFFSET_HEIGHTS, arc=90.0, n_poses=0, z=two.heights[1], seed=4)
    return eh.pairs_from_arrays(np.vstack([a.uv, b.uv]), np.vstack([a.xyz, b.xyz]), rz=np.concatenate([a.rz, b.rz]))


def scenes_of(kind):
    cls = get_model(kind)
    out = [] if cls.multi_height else ["one", "offset-one"]
    return out + ([] if cls.height_mode is HeightMode.ONE else ["heights", "offset-heights"])


CASES = [(k, s) for k in KINDS for s in scenes_of(k)]


@lru_cache(maxsize=None)
def fitted(kind, scene):
    cal = eh.calibrate(scene_pairs(scene), model=kind, outliers="none")
    assert cal.model.kind == kind
    assert (cal.tool_offset is not None) == scene.startswith("offset")
    return cal


def heights_to_export(cal):
    """The heights a test exports at: the working height, or three heights of a multi-height model."""
    if not cal.model.multi_height:
        return [None]
    lo, hi = cal.model.state["z_range"]
    return [lo, 0.5 * (lo + hi), hi]


def pixels_and_angles(cal, n=1500, seed=0):
    uv = random_pixels(cal, n=n, seed=seed)
    rz = np.random.default_rng(seed + 1).uniform(-180, 180, n) if cal.tool_offset is not None else None
    return uv, rz


def rotate_offset(xyz, o, rz_deg):
    """The position to command: target - R(rz) o, as the files' words say."""
    a = np.radians(rz_deg)
    out = np.array(xyz, dtype=float, copy=True)
    out[:, 0] -= np.cos(a) * o[0] - np.sin(a) * o[1]
    out[:, 1] -= np.sin(a) * o[0] + np.cos(a) * o[1]
    return out


def opencv_reader(path, uv, rz=None, apply_tool=True):
    """What an OpenCV user does with the YAML: read the nodes, apply OpenCV's functions as the note
    says, then the tool offset (unless not ``apply_tool``)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    pts = uv.reshape(-1, 1, 2)
    z = fs.getNode("z").real()
    if not fs.getNode("camera_matrix").empty():
        K, D, H = (fs.getNode(k).mat() for k in ("camera_matrix", "distortion_coefficients", "plane_homography"))
        p = cv2.undistortPoints(pts, K, D, criteria=CRITERIA)
        xyz = np.column_stack([cv2.perspectiveTransform(p, H).reshape(-1, 2), np.full(len(uv), z)])
    elif not fs.getNode("pixel_to_xyz").empty():
        xyz = cv2.transform(pts, fs.getNode("pixel_to_xyz").mat()).reshape(-1, 3)
    else:
        M = fs.getNode("pixel_to_robot").mat()
        xy = (cv2.perspectiveTransform(pts, M) if M.shape == (3, 3) else cv2.transform(pts, M)).reshape(-1, 2)
        xyz = np.column_stack([xy, np.full(len(uv), z)])
    o = fs.getNode("tool_offset")
    if not o.empty() and apply_tool:
        xyz = rotate_offset(xyz, o.mat().ravel(), fs.getNode("tool_rz_ref").real() if rz is None else rz)
    return xyz


def flat_reader(d, uv, z=None, rz=None):
    """A few lines of numpy per formula family (the JSON's ``form``), following its ``formula`` text."""
    u, v = uv[:, 0], uv[:, 1]
    form = d["form"]
    base = form[:-4] if form.endswith("+rbf") else form
    zz = np.full(len(uv), d["z0"] if z is None else z)
    if base in ("projective", "affine"):
        M = d["matrix"]
        w = M[2][0] * u + M[2][1] * v + M[2][2] if base == "projective" else 1.0
        x, y = (M[0][0] * u + M[0][1] * v + M[0][2]) / w, (M[1][0] * u + M[1][1] * v + M[1][2]) / w
    elif base == "polynomial":
        s, cu, cv = d["uv_norm"]
        un, vn = s * (u - cu), s * (v - cv)
        sr, cx, cy = d["xy_norm"]
        acc = {"x": 0.0, "y": 0.0}
        for name, c in d["params"].items():
            axis, term = name.split("_")
            acc[axis] = acc[axis] + c * np.prod([un if t == "u" else vn for t in term.replace("1", "")], axis=0)
        x, y = cx + acc["x"] / sr, cy + acc["y"] / sr
    elif base in ("lens", "lens-free"):
        P = d["params"]
        f, cu, cv = d["distortion_norm"]
        du, dv = (P["du"], P["dv"]) if base == "lens-free" else (0.0, 0.0)
        xp, yp = undistort_newton((u - cu) / f - du, (v - cv) / f - dv, P["k1"], P["k2"], P["p1"], P["p2"], P.get("k3", 0.0))
        xp, yp = xp + du, yp + dv
        s, cx, cy = d["xy_norm"]
        w = s * (P["h31"] * xp + P["h32"] * yp + 1)
        x, y = (P["h11"] * xp + P["h12"] * yp + P["h13"]) / w + cx, (P["h21"] * xp + P["h22"] * yp + P["h23"]) / w + cy
    elif base == "multiheight":
        P = d["params"]
        f, cu, cv = d["distortion_norm"]
        s, cx, cy, cz = d["xyz_norm"]
        xp, yp = undistort_newton((u - cu) / f, (v - cv) / f, P["k1"], P["k2"], P["p1"], P["p2"])
        zn = s * (zz - cz)
        a11, a12, b1 = P["p11"] - xp * P["p31"], P["p12"] - xp * P["p32"], (xp * P["p33"] - P["p13"]) * zn + xp * P["p34"] - P["p14"]
        a21, a22, b2 = P["p21"] - yp * P["p31"], P["p22"] - yp * P["p32"], (yp * P["p33"] - P["p23"]) * zn + yp * P["p34"] - P["p24"]
        det = a11 * a22 - a12 * a21
        x, y = (b1 * a22 - a12 * b2) / det / s + cx, (a11 * b2 - a21 * b1) / det / s + cy
    elif base == "pinhole":
        K = np.array(d["camera_matrix"])
        k1, k2, p1, p2, k3 = d["distortion_coefficients"]
        xp, yp = undistort_newton((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], k1, k2, p1, p2, k3)
        R, _ = cv2.Rodrigues(np.array(d["rvec"]))
        C = -R.T @ np.array(d["tvec"])
        ray = (R.T @ np.vstack([xp, yp, np.ones_like(xp)])).T
        X = C + ray * ((zz - C[2]) / ray[:, 2])[:, None]
        x, y = X[:, 0], X[:, 1]
    elif base == "paper":
        B = np.array(d["B"])
        xyz = np.linalg.solve(B[:, :3], (np.column_stack([uv, np.ones(len(uv))]) - B[:, 3]).T).T
        x, y, zz = xyz.T
    else:
        raise AssertionError(f"no reader for form {form!r}")
    if form.endswith("+rbf") and d["correction_kernel"] != "none":
        n0, n1, n2 = d["correction_uv_norm"]
        pu, pv = n0 * u + n1, n0 * v + n2
        C, W = np.array(d["correction_centres"]), np.array(d["correction_weights"])
        k = np.exp(-d["correction_epsilon"] ** 2 * ((pu[:, None] - C[:, 0]) ** 2 + (pv[:, None] - C[:, 1]) ** 2))
        x, y = x + k @ W[:, 0], y + k @ W[:, 1]
    xyz = np.column_stack([x, y, zz])
    if "tool_offset" in d:
        xyz = rotate_offset(xyz, d["tool_offset"], d["tool_rz_ref"] if rz is None else rz)
    return xyz


def lut_reader(path, uv, rz=None):
    """Bilinear interpolation of the CSV (:func:`bilinear_from_csv`), then the tool offset of its header."""
    xyz, head, _ = bilinear_from_csv(path, uv)
    if "tool_offset_x" in head:
        o = (float(head["tool_offset_x"]), float(head["tool_offset_y"]))
        xyz = rotate_offset(xyz, o, float(head["tool_rz_ref"]) if rz is None else rz)
    return xyz, head


def assert_refused(cal, fmt, path):
    """The format refuses the kind (the class says it cannot carry it), names the formats that can,
    and writes nothing."""
    cls = type(cal.model)
    assert fmt not in cls.export_formats
    can = [f for f in EXPORT_FORMATS if f in cls.export_formats]
    assert can, "every model has a format that carries it"
    with pytest.raises(eh.InputError) as err:
        export(cal, fmt, path)
    msg = str(err.value)
    assert msg.startswith(f"format {fmt!r} cannot express model {cal.model.kind!r} exactly: ")
    assert all(f"'{f}'" in msg.split("; use ")[1] for f in can), msg
    assert not path.exists()


def test_every_kind_has_a_flat_form_and_a_table():
    """The flat JSON carries every kind, residual-corrected ones included; OpenCV every parametric
    kind but the polynomials."""
    for kind in KINDS:
        cls = get_model(kind)
        assert "json" in cls.export_formats and "lut" in cls.export_formats, kind
        assert ("opencv" in cls.export_formats) == (not kind.endswith("+rbf") and not kind.startswith("poly")), kind


@pytest.mark.parametrize("kind, scene", CASES)
def test_opencv_yaml_reproduces_the_map_or_refuses(tmp_path, kind, scene):
    cal = fitted(kind, scene)
    path = tmp_path / "cal.yml"
    if "opencv" not in type(cal.model).export_formats:
        assert_refused(cal, "opencv", path)
        return
    uv, rz = pixels_and_angles(cal)
    for z in heights_to_export(cal):
        export(cal, "opencv", path, **({} if z is None else {"z": z}))
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        assert fs.getNode("model").string() == kind and fs.getNode("units").string() == cal.units
        assert ("tool_offset" in fs.getNode("note").string().lower()) == (cal.tool_offset is not None)
        for angles in (rz, None):
            want = cal.map(uv, z, rz=angles)
            got = opencv_reader(path, uv, angles)
            np.testing.assert_allclose(got, want, rtol=0, atol=TOL * span(cal))
        if cal.tool_offset is not None:     # the offset is really carried: without it, off by |R o|
            assert np.abs(fs.getNode("tool_offset").mat().ravel() - cal.tool_offset.offset).max() == 0


@pytest.mark.parametrize("kind, scene", CASES)
def test_flat_json_formula_reproduces_the_map(tmp_path, kind, scene):
    cal = fitted(kind, scene)
    d = load_flat(cal, tmp_path)
    uv, rz = pixels_and_angles(cal)
    z = None
    if cal.model.multi_height:
        lo, hi = d["z_range"]
        z = np.random.default_rng(5).uniform(lo, hi, len(uv))
    for angles in (rz, None):
        np.testing.assert_allclose(flat_reader(d, uv, z, angles), cal.map(uv, z, rz=angles), rtol=0,
                                   atol=TOL * span(cal))
    assert ("tool_offset" in d) == (cal.tool_offset is not None)
    if kind.endswith("+rbf") and d["correction_kernel"] != "none":
        assert len(d["correction_centres"]) == len(d["correction_weights"]) == len(cal.fitted_pairs())


@pytest.mark.parametrize("kind, scene", CASES)
def test_lookup_table_holds_within_its_stated_error(tmp_path, kind, scene):
    cal = fitted(kind, scene)
    path = tmp_path / "t.csv"
    z = heights_to_export(cal)[len(heights_to_export(cal)) // 2]
    res = export(cal, "lut", path, step=12.0, **({} if z is None else {"z": z}))
    stated = res.details["interpolation_error_max"]
    _, head, data = bilinear_from_csv(path, np.zeros((0, 2)))
    # the nodes are the model's map (the target point with a tool offset), to the last digit
    np.testing.assert_array_equal(data[:, 2:5], cal.model(data[:, :2], None if z is None else z))
    nu, nv, step = int(head["nu"]), int(head["nv"]), float(head["step"])
    u0, v0 = float(head["u0"]), float(head["v0"])
    rng = np.random.default_rng(2)
    uv = rng.uniform([u0, v0], [u0 + (nu - 1) * step, v0 + (nv - 1) * step], (4000, 2))
    rz = rng.uniform(-180, 180, len(uv)) if cal.tool_offset is not None else None
    for angles in (rz, None):
        got, _ = lut_reader(path, uv, angles)
        want = cal.map(uv, z, rz=angles)
        err = np.linalg.norm(got - want, axis=1)
        assert err.max() <= 1.02 * stated + 1e-12 * span(cal)
        # the package's reader gives the same
        np.testing.assert_allclose(read_lut(path).map(uv, angles), got, rtol=0, atol=TOL * span(cal))


def test_workflow_rotation_scene_exports_carry_the_offset(tmp_path, capsys):
    """docs/workflow.md's rotation scene (mirrored cell, target 25, -8 mm off the tool axis, lens-k1
    chosen): every export, read back by its independent reader and with the tool offset its file
    states, gives what ``eyetohand map`` prints at each tool angle; without the offset the YAML's
    map is the whole offset (26 mm) away.  The defect this catches: the YAML and the table held the
    target point and said nothing of the offset."""
    cell, calib = tmp_path / "cell", tmp_path / "calib.json"
    assert main(["simulate", "--cell", "mirrored", "--tool-offset", "25", "-8", "--arc", "120", "--poses", "5",
                 "-o", str(cell)]) == 0
    assert main(["calibrate", str(cell / "calibration.csv"), "-o", str(calib), "--quiet"]) == 0
    cal = eh.Calibration.load(calib)
    assert cal.model.kind == "lens-k1" and cal.tool_offset is not None
    rng = np.random.default_rng(4)
    uv = rng.uniform(cal.pairs.uv.min(0), cal.pairs.uv.max(0), (40, 2))      # inside the table
    rz = rng.uniform(-90, 90, len(uv))
    pts = tmp_path / "pts.csv"
    pts.write_text("u,v,rz\n" + "".join(f"{a!r},{b!r},{c!r}\n" for (a, b), c in zip(uv.tolist(), rz.tolist())))
    capsys.readouterr()
    assert main(["map", str(calib), str(pts)]) == 0
    mapped = np.loadtxt(capsys.readouterr().out.splitlines()[1:], delimiter=",")[:, 3:6]
    for fmt, name, extra in (("opencv", "c.yml", []), ("json", "c.json", []), ("lut", "c.csv", ["--step", "5"])):
        assert main(["export", str(calib), "--format", fmt, "-o", str(tmp_path / name)] + extra) == 0
        out = capsys.readouterr().out
        assert "tool offset dx 24.99, dy -8.006 mm (tool frame), reference rz = 0" in out
    tol = 1e-6                                   # eyetohand map prints 6 decimals
    np.testing.assert_allclose(opencv_reader(tmp_path / "c.yml", uv, rz), mapped, rtol=0, atol=tol)
    d = json.loads((tmp_path / "c.json").read_text())
    np.testing.assert_allclose(flat_reader(d, uv, None, rz), mapped, rtol=0, atol=tol)
    got, head = lut_reader(tmp_path / "c.csv", uv, rz)
    assert np.linalg.norm(got - mapped, axis=1).max() <= float(head["interpolation_error_max"]) + tol
    # what a reader that ignores the offset would command: the whole offset away
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_READ)
    assert "the position to command at tool angle rz" in fs.getNode("note").string()
    fs.release()
    raw = opencv_reader(tmp_path / "c.yml", uv, rz, apply_tool=False)
    np.testing.assert_allclose(np.linalg.norm(raw - mapped, axis=1), cal.tool_offset.radius, rtol=0, atol=tol)
    assert cal.tool_offset.radius > 26.0


def test_one_tool_angle_is_written_as_the_only_angle(tmp_path):
    """Pairs all at rz = 30 and no offset: the map holds at that angle only, and every export says so."""
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, 0.0), rz_ref=30.0, n_poses=0, seed=1)
    cal = eh.calibrate(pairs, model="homography")
    assert cal.tool_offset is None and cal.tool_angle == 30.0
    export(cal, "opencv", tmp_path / "a.yml")
    fs = cv2.FileStorage(str(tmp_path / "a.yml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("tool_rz").real() == 30.0 and "at that angle only" in fs.getNode("note").string()
    assert fs.getNode("tool_offset").empty()
    export(cal, "json", tmp_path / "a.json")
    d = json.loads((tmp_path / "a.json").read_text())
    assert d["tool_rz"] == 30.0 and "tool_offset" not in d and "rz = tool_rz only" in d["formula"]
    export(cal, "lut", tmp_path / "a.csv", step=40)
    table = read_lut(tmp_path / "a.csv")
    assert table.tool.angle == 30.0
    uv = cal.pairs.uv[:3]
    np.testing.assert_allclose(table.map(uv, 30.0), cal.map(uv, rz=30.0), rtol=0,
                               atol=float(table.header["interpolation_error_max"]) + 1e-9)
    # the package's table reader refuses as Calibration.map does, with the same sentence
    with pytest.raises(eh.MappingError) as exc:
        cal.map(uv, rz=90.0)
    with pytest.raises(eh.MappingError) as got:
        table.map(uv, 90.0)
    assert str(got.value) == str(exc.value)
    plain = fitted("homography", "one")
    export(plain, "lut", tmp_path / "b.csv", step=40)
    with pytest.raises(eh.MappingError) as exc:
        plain.map(uv, rz=90.0)
    with pytest.raises(eh.MappingError) as got:
        read_lut(tmp_path / "b.csv").map(uv, 90.0)
    assert str(got.value) == str(exc.value) and "its pairs have no tool angle" in str(got.value)


def test_a_target_declared_on_the_axis_exports_a_zero_offset(tmp_path):
    """calibrate(target_on_axis=True): every format carries the zero offset, and the package's table
    reader gives the same position at any rz, as Calibration.map does."""
    cal = eh.calibrate(eh.datasets.paper().calibration, model="homography", target_on_axis=True)
    uv = cal.pairs.uv[:4]
    export(cal, "opencv", tmp_path / "a.yml")
    fs = cv2.FileStorage(str(tmp_path / "a.yml"), cv2.FILE_STORAGE_READ)
    assert np.array_equal(fs.getNode("tool_offset").mat().ravel(), [0.0, 0.0])
    export(cal, "json", tmp_path / "a.json")
    assert json.loads((tmp_path / "a.json").read_text())["tool_offset"] == [0.0, 0.0]
    export(cal, "lut", tmp_path / "a.csv", step=40)
    table = read_lut(tmp_path / "a.csv")
    tol = float(table.header["interpolation_error_max"]) + 1e-9
    for rz in (0.0, 30.0, -135.0):
        np.testing.assert_allclose(table.map(uv, rz), cal.map(uv, rz=rz), rtol=0, atol=tol)


def test_every_format_carries_the_expected_error_labelled(tmp_path):
    """The one figure that stands for a calibration (its expected error on new points) travels with
    every export, labelled, beside the training rms: for the paper data's smoother the two differ by
    a factor 3600, and a training rms alone would mislead."""
    cal = eh.calibrate(eh.datasets.paper().calibration)
    exp = cal.expected_error()
    assert cal.model.smoother and exp.rms == pytest.approx(0.01987, abs=5e-5)
    export(cal, "json", tmp_path / "a.json")
    d = json.loads((tmp_path / "a.json").read_text())
    assert d["expected_error_rms"] == exp.rms and d["expected_error_how"] == exp.how
    assert d["training_rms"] == cal.metrics["rms"] and "fit_rms" not in d
    export(cal, "lut", tmp_path / "a.csv", step=40)
    head = read_lut(tmp_path / "a.csv").header
    assert float(head["expected_error_rms"]) == pytest.approx(exp.rms, rel=1e-3)
    assert head["expected_error_how"] == exp.how
    assert float(head["training_rms"]) == pytest.approx(cal.metrics["rms"], rel=1e-3)
    named = eh.calibrate(eh.datasets.paper().calibration, model="homography")
    export(named, "opencv", tmp_path / "h.yml")
    fs = cv2.FileStorage(str(tmp_path / "h.yml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("expected_error_rms").real() == pytest.approx(named.expected_error().rms, rel=1e-12)
    assert fs.getNode("expected_error_how").string() == named.expected_error().how
    assert fs.getNode("training_rms").real() == pytest.approx(named.metrics["rms"], rel=1e-12)
