"""From a folder of rendered images and a robot log to a calibration; pairing rules; the CLI."""

import csv

import cv2
import numpy as np
import pytest

from eyetohand import Calibration
from eyetohand.cli import main
from eyetohand.core.errors import InputError
from eyetohand.simulate.render import render_target
from eyetohand.imaging.pairing import image_key, list_images, pairs_from_detections

SHAPE = (480, 640)
Z = 167.4166
# robot x, y (mm) -> pixel: a mild perspective view, 0.5 mm per pixel, v pointing against y
H = np.array([[2.0, 0.04, -60.0], [-0.03, -2.0, 520.0], [2e-5, 3e-5, 1.0]])


def project(xy):
    p = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return p[:, :2] / p[:, 2:]


def make_cell(folder, noise=4.0, blur=1.4, extra_missing=True, polarity="dark"):
    """12 target images on a 4 x 3 grid plus one without a circle; returns the robot log path."""
    img_dir = folder / "images"
    img_dir.mkdir()
    xs, ys = np.meshgrid(np.linspace(70, 270, 4), np.linspace(60, 190, 3))
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    uv = project(xy)
    rows = []
    for k, ((x, y), (u, v)) in enumerate(zip(xy, uv)):
        img, t = render_target(shape=SHAPE, center=(u, v), radius=9.0, blur=blur, noise=noise, strip_angle=25.0,
                               gradient=0.4, gradient_angle=30.0, background="noise", texture=12.0, seed=k,
                               polarity=polarity)
        assert t["expected"] == "ok"
        cv2.imwrite(str(img_dir / f"pos_{k:02d}.png"), img)
        rows.append((f"pos_{k:02d}.png", x, y, Z))
    if extra_missing:
        img, _ = render_target(shape=SHAPE, center=None, strip_center=(300.0, 240.0), noise=noise, seed=99,
                               polarity=polarity)
        cv2.imwrite(str(img_dir / "pos_99.png"), img)
        rows.append(("pos_99.png", 5.0, 5.0, Z))
    robot = folder / "robot.csv"
    with robot.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "x", "y", "z"])
        # the log lists the positions in another order than the file names: pairing is by name
        for r in rows[::-1]:
            w.writerow(r)
    return img_dir, robot


def check_errors(cal_path):
    """Check errors (mm) of a calibration on noise-free points that took no part in the fit."""
    cal = Calibration.load(cal_path)
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(80, 260, 50), rng.uniform(70, 180, 50)])
    xyz = cal.map(project(xy))
    return np.linalg.norm(xyz[:, :2] - xy, axis=1), cal


def test_folder_to_calibration(tmp_path, capsys):
    img_dir, robot = make_cell(tmp_path)
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(out),
                 "--model", "homography", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "left out pos_99.png: no circle on the strip" in err and "12 image pairs used" in err
    e, cal = check_errors(out)
    assert sorted(cal.pairs.ids) == [f"pos_{k:02d}.png" for k in range(12)]
    # detection noise of about 0.05 px at 0.5 mm/px, spread over 12 pairs: well under 0.05 mm
    assert np.sqrt(np.mean(e ** 2)) < 0.05 and e.max() < 0.12
    # each pair holds its own robot position (names matched, log order ignored)
    for rid, xyz in zip(cal.pairs.ids, cal.pairs.xyz):
        k = int(rid[4:6])
        assert xyz[0] == pytest.approx(np.linspace(70, 270, 4)[k % 4])
        assert xyz[1] == pytest.approx(np.linspace(60, 190, 3)[k // 4])


@pytest.mark.slow
@pytest.mark.parametrize("polarity", ["bright", "auto"])
def test_folder_to_calibration_bright_circles(tmp_path, capsys, polarity):
    """`calibrate --images --polarity bright|auto` on bright circles on a dark strip: the same
    calibration as from dark circles; the default (dark) finds no target in them."""
    img_dir, robot = make_cell(tmp_path, polarity="bright")
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(out),
                 "--model", "homography", "--quiet", "--polarity", polarity]) == 0
    err = capsys.readouterr().err
    assert "left out pos_99.png: no circle on the strip" in err and "12 image pairs used" in err
    e, cal = check_errors(out)
    assert sorted(cal.pairs.ids) == [f"pos_{k:02d}.png" for k in range(12)]
    assert np.sqrt(np.mean(e ** 2)) < 0.05 and e.max() < 0.12
    # the same images checked by verify with the same option pass against this calibration
    assert main(["verify", str(out), "--images", str(img_dir), "--robot", str(robot),
                 "--polarity", polarity]) == 0
    capsys.readouterr()
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(tmp_path / "c2.json"),
                 "--model", "homography", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no image could be paired" in err and "pos_11.png: no target" in err
    assert not (tmp_path / "c2.json").exists()


def test_detect_then_calibrate(tmp_path, capsys):
    img_dir, robot = make_cell(tmp_path)
    det = tmp_path / "det.csv"
    ov = tmp_path / "overlays"
    assert main(["detect", str(img_dir), "-o", str(det), "--overlay", str(ov), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert "pos_99.png: no circle on the strip" in captured.err
    rows = list(csv.DictReader(det.open()))
    assert [r["image"].split("/")[-1] for r in rows] == [f"pos_{k:02d}.png" for k in range(12)] + ["pos_99.png"]
    assert list(rows[0]) == ["image", "u", "v", "radius", "status"]
    assert rows[-1]["status"] == "no circle on the strip" and rows[-1]["u"] == "" and rows[-1]["v"] == ""
    truth = project(np.column_stack([np.tile(np.linspace(70, 270, 4), 3), np.repeat(np.linspace(60, 190, 3), 4)]))
    uv = np.array([[float(r["u"]), float(r["v"])] for r in rows[:12]])
    assert np.abs(uv - truth).max() < 0.2
    overlays = sorted(p.name for p in ov.iterdir())
    assert overlays == [f"pos_{k:02d}.png" for k in range(12)] + ["pos_99.png"]
    drawn = cv2.imread(str(ov / "pos_00.png"))
    u, v = np.rint(truth[0]).astype(int)
    assert drawn.shape == SHAPE + (3,) and drawn[v, u, 1] > 150 and drawn[v, u, 2] < 120  # green cross
    assert main(["detect", str(img_dir), "-o", str(det), "--allow-missing", "--quiet"]) == 0
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--detections", str(det), "--robot", str(robot), "-o", str(out),
                 "--model", "homography", "--quiet"]) == 0
    e, _ = check_errors(out)
    assert np.sqrt(np.mean(e ** 2)) < 0.05


def test_map_an_image(tmp_path, capsys):
    img_dir, robot = make_cell(tmp_path)
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(out),
                 "--model", "homography", "--quiet"]) == 0
    capsys.readouterr()
    xy = np.array([[151.3, 97.7]])
    img, _ = render_target(shape=SHAPE, center=tuple(project(xy)[0]), radius=9.0, blur=1.4, noise=4.0, seed=5)
    p = tmp_path / "new.png"
    cv2.imwrite(str(p), img)
    assert main(["map", str(out), str(p)]) == 0
    line = capsys.readouterr().out.strip()
    left, right = line.split("->")
    x, y, z = map(float, right.split()[:3])
    assert abs(x - 151.3) < 0.1 and abs(y - 97.7) < 0.1 and z == pytest.approx(Z)
    assert "status ok" in line
    assert main(["map", str(out), str(img_dir / "pos_99.png")]) == 2
    err = capsys.readouterr().err
    assert "pos_99.png: no circle on the strip" in err and "Traceback" not in err


def _write(path, text):
    path.write_text(text)
    return path


def test_pairing_rules(tmp_path):
    det = _write(tmp_path / "det.csv", "image,u,v,radius,status\n"
                 "shots/a.png,10.5,20.25,9,ok\nshots/b.png,,,,no target\nc.png,30,40,9,ok\nd.png,50,60,9,ok\n")
    robot = _write(tmp_path / "robot.csv", "image,x,y,z\nd,4,4,0\nb.png,2,2,0\na.png,1,1,0\nzz.png,9,9,0\n")
    pairs, report = pairs_from_detections(det, robot)
    assert pairs.ids == ("d.png", "a.png")                         # robot-log order; 'd' matched by stem
    assert pairs.uv.tolist() == [[50, 60], [10.5, 20.25]] and pairs.xyz[:, 0].tolist() == [4, 1]
    assert dict(report.skipped) == {"b.png": "no target", "zz.png": "no detection row (robot log line 5)",
                                    "c.png": "not in the robot log"}
    assert report.used == ["d.png", "a.png"]


@pytest.mark.parametrize("det, robot, message", [
    ("image,u,v,radius,status\na.png,1,2,3,ok\nx/a.png,4,5,6,ok\n", "image,x,y,z\na.png,1,1,0\n",
     "det.csv line 3: image 'a.png' is also on line 2"),
    ("image,u,v,radius,status\na.png,1,2,3,ok\n", "image,x,y,z\na.png,1,1,0\na.png,2,2,0\n",
     "robot.csv line 3: image 'a.png' is also on line 2; one image can have only one robot position"),
    ("image,u,v,radius,status\na.png,1,x,3,ok\n", "image,x,y,z\na.png,1,1,0\n",
     "det.csv line 2: column 'v' is not a number ('x')"),
    ("image,u,v,radius,status\na.png,1,2,3,ok\n", "image,x,y,z\na.png,1,1;5,0\n",
     "robot.csv line 2: column 'y' is not a number"),
    ("image,u,v,radius,status\na.png,1,2,3,\n", "image,x,y,z\na.png,1,1,0\n",
     "det.csv line 2: column 'status' is empty"),
    ("image,u,v,radius,status\na.png,,,,no target\n", "image,x,y,z\na.png,1,1,0\n",
     "no image could be paired with a robot position (a.png: no target)"),
    ("image,u,v,radius\na.png,1,2,3\n", "image,x,y,z\na.png,1,1,0\n", "missing column 'status'"),
    ("image,u,v,radius,status\na.png,1,2,3,ok\n", "img,x,y,z\na.png,1,1,0\n", "missing column 'image'"),
])
def test_pairing_errors(tmp_path, det, robot, message):
    with pytest.raises(InputError) as exc:
        pairs_from_detections(_write(tmp_path / "det.csv", det), _write(tmp_path / "robot.csv", robot))
    assert message in str(exc.value)


def test_cli_errors(tmp_path, capsys):
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(tmp_path), "-o", str(out)]) == 2
    assert "--images needs --robot" in capsys.readouterr().err
    assert main(["calibrate", "--images", str(tmp_path), "--robot", "r.csv", "-o", str(out)]) == 2
    assert "holds no images" in capsys.readouterr().err
    det = tmp_path / "det.csv"
    det.write_text("keep me")
    assert main(["detect", str(tmp_path / "nope.png"), "-o", str(det)]) == 2
    assert "nope.png: no such file or folder" in capsys.readouterr().err
    assert det.read_text() == "keep me" and not out.exists()
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    assert main(["detect", str(bad), "-o", str(det), "--quiet"]) == 2
    assert det.read_text().splitlines()[1] == f"{bad},,,,unreadable image"


def test_list_images(tmp_path):
    for name in ("b.PNG", "a.jpg", "c.txt", "d.tiff"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_images([tmp_path])] == ["a.jpg", "b.PNG", "d.tiff"]
    assert image_key("C:\\shots\\a.png") == "a.png" and image_key(" x/y/b.png ") == "b.png"


@pytest.mark.slow
def test_virtual_cell_images_to_calibration(tmp_path, capsys):
    """Images rendered where eyetohand.simulate's paper-like cell projects the robot positions:
    the calibration from the detected centres maps check points as well as the detection noise allows."""
    from eyetohand.simulate import CELLS
    from eyetohand.calibration.calibrate import calibrate

    cell = CELLS["paper-like"]()
    exact, info = cell.calibration_pairs(pixel_noise=0.0, robot_noise=0.0, seed=0)
    shape = (cell.camera.height, cell.camera.width)
    img_dir = tmp_path / "shots"
    img_dir.mkdir()
    rows = ["image,x,y,z"]
    for k, (uv, xyz) in enumerate(zip(info["uv_true"], exact.xyz)):
        img, t = render_target(shape=shape, center=tuple(uv), radius=10.0, blur=1.5, noise=6.0, gradient=0.4,
                               gradient_angle=120.0, vignetting=0.2, background="belt", texture=15.0,
                               strip_angle=float(30 + 7 * k), seed=k)
        assert t["expected"] == "ok"
        cv2.imwrite(str(img_dir / f"p{k:02d}.png"), img)
        rows.append(f"p{k:02d}.png," + ",".join(repr(float(c)) for c in xyz))
    (tmp_path / "robot.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(tmp_path / "robot.csv"), "-o", str(out),
                 "--model", "lens", "--quiet"]) == 0
    assert f"{len(exact)} image pairs used, 0 left out" in capsys.readouterr().err
    cal = Calibration.load(out)
    detected = np.array([cal.pairs.uv[cal.pairs.ids.index(f"p{k:02d}.png")] for k in range(len(exact))])
    px_err = np.linalg.norm(detected - info["uv_true"], axis=1)
    assert np.sqrt(np.mean(px_err ** 2)) < 0.08          # the hard-image goal of the detector
    check = cell.check_pairs(100)
    e = np.linalg.norm(cal.map(check.uv, check.z) - check.xyz, axis=1)
    e_exact = np.linalg.norm(calibrate(exact, model="lens").map(check.uv, check.z) - check.xyz, axis=1)
    mm_per_px = float(np.mean(np.ptp(exact.xyz[:, :2], axis=0) / np.ptp(exact.uv, axis=0)))
    # the pixel error of the detections, carried through the 12-parameter fit (a factor of 2 allowed)
    allowed = 2.0 * np.sqrt(np.mean(px_err ** 2)) * mm_per_px
    assert np.sqrt(np.mean(e ** 2)) <= np.sqrt(np.mean(e_exact ** 2)) + allowed


def test_images_give_the_image_size(tmp_path):
    """pairs_from_images reads the camera's image size from the image headers, and the camera model
    stores it (the principal point starts at the image centre)."""
    from eyetohand.imaging.pairing import pairs_from_images
    img_dir, robot = make_cell(tmp_path)
    pairs, _, _ = pairs_from_images([img_dir], robot)
    assert pairs.image_size == (SHAPE[1], SHAPE[0])
    out = tmp_path / "calib.json"
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(out),
                 "--model", "lens-free", "--quiet"]) == 0
    cal = Calibration.load(out)
    assert cal.model.state["image_size"] == [SHAPE[1], SHAPE[0]]
    f, cu, cv = cal.model.state["distortion_norm"]
    assert (cu, cv) == ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    # a size that disagrees with the images' is refused
    assert main(["calibrate", "--images", str(img_dir), "--robot", str(robot), "-o", str(out),
                 "--image-size", "1000", "1000", "--quiet"]) == 2
