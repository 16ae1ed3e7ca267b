"""Point-pair loading and validation: every message names the file, line and column."""

import json

import numpy as np
import pytest

import eyetohand as eh
from eyetohand.core.errors import DegenerateError, InputError
from eyetohand.data.pairs import check_geometry

GOOD = "id,u,v,x,y,z\n0,10,20,1,2,5\n1,30,20,3,2,5\n2,10,50,1,6,5\n"


def write(tmp_path, text, name="pairs.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_loads_columns_in_any_order_and_ignores_others(tmp_path):
    p = write(tmp_path, "z,note,y,x,v,u\n5,a,2,1,20,10\n5,b,2,3,20,30\n5,c,6,1,50,10\n")
    pairs = eh.load_pairs(p)
    np.testing.assert_array_equal(pairs.uv, [[10, 20], [30, 20], [10, 50]])
    np.testing.assert_array_equal(pairs.xyz, [[1, 2, 5], [3, 2, 5], [1, 6, 5]])
    assert pairs.ids == ("0", "1", "2")
    assert pairs.units == "mm"


def test_ids_semicolons_and_bom(tmp_path):
    p = write(tmp_path, "\ufeffID;U;V;X;Y;Z\na;10;20;1;2;5\nb;30;20;3;2;5\n")
    pairs = eh.load_pairs(p)
    assert pairs.ids == ("a", "b")
    assert pairs.uv[1, 0] == 30.0


def test_json_forms(tmp_path):
    recs = [{"u": 10, "v": 20, "x": 1, "y": 2, "z": 5}, {"u": 30, "v": 20, "x": 3, "y": 2, "z": 5, "id": "q"}]
    p = write(tmp_path, json.dumps({"units": "m", "pairs": recs}), "p.json")
    pairs = eh.load_pairs(p)
    assert pairs.units == "m" and pairs.ids == ("0", "q")
    p2 = write(tmp_path, json.dumps(recs), "q.json")
    assert eh.load_pairs(p2).units == "mm"


def test_paper_dataset_bundled():
    d = eh.datasets.paper()
    assert len(d.calibration) == 16 and len(d.check) == 9
    assert d.calibration.is_coplanar() and np.allclose(d.calibration.z, 167.4166)
    np.testing.assert_allclose(d.calibration.uv[0], [441.615, 1362.01])
    np.testing.assert_allclose(d.check.xyz[8], [51.2399, 610.268, 167.4166])
    assert d.printed["hybrid_pso"].shape == (9, 2)


@pytest.mark.parametrize("text, message", [
    ("", "pairs.csv: the file is empty"),
    ("\n\n", "pairs.csv: the file is empty"),
    ("u,v,x,y,z\n", "pairs.csv: the file has a header but no rows"),
    ("u,v,x,y\n1,2,3,4\n", "pairs.csv: missing column 'z' in the header line"),
    ("u,x,z\n1,2,3\n", "pairs.csv: missing columns 'v', 'y' in the header line"),
    ("u,v,x,y,z,y\n1,2,3,4,5,6\n", "pairs.csv: column 'y' appears more than once"),
    ("u,v,x,y,z\n1,2,3,4,5\n1,2,3,12;5,5\n", "pairs.csv line 3: column 'y' is not a number ('12;5')"),
    ("u,v,x,y,z\n1,2,3,4,5\n1,2,3,\"12,5\",5\n", "pairs.csv line 3: column 'y' is not a number ('12,5') (use '.' as the decimal mark)"),
    ("u,v,x,y,z\n1,2,3,4,5\n\n7,8,9,,5\n", "pairs.csv line 4: column 'y' is empty"),
    ("u,v,x,y,z\n1,2,3,4,5\n7,nan,9,3,5\n", "pairs.csv line 3: column 'v' is 'nan'; every value must be finite"),
    ("u,v,x,y,z\n1,2,3,4,5\n7,8,inf,3,5\n", "pairs.csv line 3: column 'x' is 'inf'"),
    ("u,v,x,y,z\n1,2,3,4,5\n7,8,9\n", "pairs.csv line 3: column 'y' is empty"),
    ("u,v,x,y,z\n1,2,3,4,5\n6,7,8,9,5\n1,2,3,4,5\n", "pairs.csv line 4: duplicates the pair at line 2"),
    ("u,v,x,y,z\n1,2,3,4,5\n6,7,8,9,5\n1,2,30,4,5\n", "pairs.csv line 4: pixel (1, 2) is also at line 2 with a different robot position"),
    ("id,u,v,x,y,z\na,1,2,3,4,5\na,6,7,8,9,5\n", "pairs.csv line 3: id 'a' is used twice (also at line 2)"),
    ("id,u,v,x,y,z\na,1,2,3,4,5\n,6,7,8,9,5\n", "pairs.csv line 3: column 'id' is empty"),
])
def test_bad_csv_messages(tmp_path, text, message):
    p = write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        eh.load_pairs(p)
    assert message in str(exc.value)


@pytest.mark.parametrize("data, message", [
    ("{", "p.json: not valid JSON (line 1"),
    ('{"units": "mm"}', "p.json: expected an object with a 'pairs' list"),
    ('{"pairs": []}', "p.json: 'pairs' is empty"),
    ('{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4}]}', "p.json: pairs[0]: missing field 'z'"),
    ('{"pairs": [{"u": 1, "v": "2", "x": 3, "y": 4, "z": 5}]}', "p.json: pairs[0].v is not a number ('2')"),
    ('{"pairs": [{"u": 1, "v": 2, "x": NaN, "y": 4, "z": 5}]}', "p.json: pairs[0].x is nan; every value must be finite"),
    ('{"pairs": [{"u": 1, "v": 2, "x": 3, "y": 4, "z": true}]}', "p.json: pairs[0].z is not a number (True)"),
    ('{"pairs": [1]}', "p.json: pairs[0] must be an object"),
    ('{"units": "furlong", "pairs": [{"u": 1, "v": 2, "x": 3, "y": 4, "z": 5}]}', "unknown robot unit 'furlong'"),
])
def test_bad_json_messages(tmp_path, data, message):
    p = write(tmp_path, data, "p.json")
    with pytest.raises(InputError) as exc:
        eh.load_pairs(p)
    assert message in str(exc.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        eh.load_pairs(tmp_path / "nope.csv")


def test_arrays_validation():
    with pytest.raises(InputError, match=r"`uv` must have shape \(N, 2\); got \(3,\)"):
        eh.pairs_from_arrays([1, 2, 3], [[1, 2, 3]])
    with pytest.raises(InputError, match="`uv` has 2 rows but `xyz` has 1"):
        eh.pairs_from_arrays([[1, 2], [3, 4]], [[1, 2, 3]])
    with pytest.raises(InputError, match="pair 1: v is nan"):
        eh.pairs_from_arrays([[1, 2], [3, np.nan]], [[1, 2, 3], [4, 5, 6]])
    p = eh.pairs_from_arrays([[1, 2], [3, 4]], [[1, 2], [3, 5]])
    np.testing.assert_array_equal(p.z, [0, 0])


def test_geometry_checks():
    uv = np.array([[0, 0], [1, 1], [2, 2], [3, 3.0]])
    xyz = np.column_stack([np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]]), np.zeros(4)])
    pairs = eh.pairs_from_arrays(uv, xyz)
    with pytest.raises(DegenerateError, match="model 'affine' needs pairs that are not all on one line; the pixels are collinear"):
        check_geometry(pairs, "affine", 3)
    with pytest.raises(DegenerateError, match="model 'poly2' needs at least 6 pairs; got 4"):
        check_geometry(pairs, "poly2", 6)
    uv2 = np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]])
    pairs2 = eh.pairs_from_arrays(uv2, np.column_stack([uv[:, 0], uv[:, 0] * 2, np.zeros(4)]))
    with pytest.raises(DegenerateError, match="the robot points are collinear"):
        check_geometry(pairs2, "affine", 3)


def test_same_pixel_at_two_heights_is_allowed():
    p = eh.pairs_from_arrays([[1, 2], [1, 2], [5, 6]], [[0, 0, 10], [1, 1, 20], [3, 4, 10]])
    assert len(p) == 3
    with pytest.raises(InputError, match="pair 2 \\(id .2.\\): pixel \\(1, 2\\) is also at pair 0 with a different robot position at the same height"):
        eh.pairs_from_arrays([[1, 2], [1, 2.5], [1, 2]], [[0, 0, 10], [1, 1, 20], [3, 4, 10]])


def test_heights_and_subset():
    xyz = np.array([[0, 0, 10], [1, 0, 10.0], [0, 1, 20], [1, 1, 20]])
    p = eh.pairs_from_arrays(np.array([[0, 0], [5, 0], [0, 5], [5, 5.0]]), xyz, ids=list("abcd"))
    np.testing.assert_allclose(p.heights(), [10, 20])
    assert not p.is_coplanar()
    s = p.subset([3, 1])
    assert s.ids == ("d", "b") and s.xyz[0, 2] == 20
    s2 = p.subset(np.array([True, False, True, False]))
    assert s2.ids == ("a", "c")
