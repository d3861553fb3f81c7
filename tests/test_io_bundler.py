"""Bundler v0.3 bundle files (engine.io.bundler) on the Balbianello reconstruction and synthetic cases."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine.geometry.collinearity import project_pixels, project_with_depth
from engine.errors import InputError
from engine.io.bundler import read_bundler, read_image_list, write_bundler

NAMES = [f"BalbianelloMedium-{i}.jpg" for i in range(1, 6)]


@pytest.fixture
def balbianello(data_dir):
    d = data_dir / "gtsam_balbianello"
    if not (d / "Balbianello.out").is_file():
        pytest.skip("gtsam_balbianello not present")
    return d


def _residuals(prj, camera=lambda c: c):
    """Engine reprojection minus stored observation, all images, and the camera-frame depths."""
    res, dz = [], []
    for iid, img in prj.images.items():
        obs = prj.observations_of_image(iid)
        if not obs or not img.oriented:
            continue
        X = np.array([prj.points[o.point].XYZ for o in obs])
        uv = np.array([o.uv for o in obs])
        res.append(project_pixels(camera(prj.camera_of(iid)), img.R(), img.X0, X) - uv)
        dz.append(project_with_depth(X, img.R(), img.X0, 1.0)[1])
    return np.concatenate(res), np.concatenate(dz)


def test_balbianello_counts_and_sizes(balbianello):
    prj, ex = read_bundler(balbianello / "Balbianello.out",
                           image_list=[balbianello / n for n in NAMES], return_extras=True)
    # README: header "5 544" = 5 cameras, 544 points
    assert len(prj.cameras) == len(prj.images) == 5
    assert len(prj.points) == 544
    assert len(prj.observations) == 1417
    assert list(prj.images) == NAMES
    assert ex["size_source"] == "files" and ex["unregistered"] == []
    for cam in prj.cameras.values():  # README: 640x427 JPEGs
        assert (cam.width, cam.height, cam.cx, cam.cy) == (640, 427, 320.0, 213.5)
    cam0 = prj.cameras[NAMES[0]]
    assert (cam0.f, cam0.k1, cam0.k2) == (5.1869203975e+02, -1.1457014134e-01, -3.4479818947e-02)
    assert ex["colors"]["0"] == (70, 74, 54)
    first = prj.observations_of_point("0")
    assert [o.image for o in first] == [NAMES[0], NAMES[3], NAMES[1]]  # "3  0 27 …  3 20 …  1 17 …"
    assert ex["keys"][(NAMES[0], "0")] == 27 and ex["keys"][(NAMES[3], "0")] == 20
    np.testing.assert_allclose(first[0].uv, [320 + 45.27, 213.5 + 38.37])
    assert all(img.oriented for img in prj.images.values())


def test_balbianello_reprojection_through_engine(balbianello):
    """Bundler's own solution reprojects through our collinearity + distortion with ~0.3 px RMS.

    Measured: RMS 0.299 px per coordinate (0.423 px 2-D), max 6.8 px (a few outlier
    matches Bundler kept).  Bound 0.5 px: any convention slip shows up as several px
    (dropping k1/k2 alone gives 2.16 px, flipping their sign 4.3 px, a y or centre slip
    hundreds).
    """
    prj = read_bundler(balbianello / "Balbianello.out", image_list=balbianello)
    r, dz = _residuals(prj)
    rms = float(np.sqrt(np.mean(r ** 2)))
    assert rms < 0.5
    assert np.median(np.abs(r)) < 0.3
    assert (dz < 0).all()  # every point in front of every camera that sees it
    no_dist, _ = _residuals(prj, lambda c: dataclasses.replace(c, k1=0.0, k2=0.0))
    assert np.sqrt(np.mean(no_dist ** 2)) > 4 * rms
    flipped, _ = _residuals(prj, lambda c: dataclasses.replace(c, k1=-c.k1, k2=-c.k2))
    assert np.sqrt(np.mean(flipped ** 2)) > 4 * rms


def test_balbianello_image_list_forms(balbianello, tmp_path):
    out = balbianello / "Balbianello.out"
    lst = tmp_path / "list.txt"
    lst.write_text("".join(f"{balbianello / n} 0 518.7\n" for n in NAMES))
    by_list = read_bundler(out, image_list=lst)
    by_dir = read_bundler(out, image_list=balbianello)
    assert list(by_dir.images) == NAMES
    assert [c.width for c in by_list.cameras.values()] == [640] * 5
    assert read_image_list(balbianello)[0][0] == NAMES[0]
    given = read_bundler(out, image_sizes=[(640, 427)] * 5)
    assert list(given.images) == ["0", "1", "2", "3", "4"]
    np.testing.assert_array_equal(given.observations[0].uv, by_dir.observations[0].uv)
    nominal, ex = read_bundler(out, return_extras=True)
    assert ex["size_source"] == "nominal"
    for c in nominal.cameras.values():
        assert c.width == c.height and c.cx == c.width / 2
    r, _ = _residuals(nominal)  # the frame size does not change the geometry
    assert np.sqrt(np.mean(r ** 2)) < 0.5
    with pytest.raises(InputError, match="4 images for 5 cameras"):
        read_bundler(out, image_list=[balbianello / n for n in NAMES[:4]])
    with pytest.raises(InputError, match="cannot open"):
        read_bundler(out, image_list=[balbianello / n for n in NAMES[:4]] + [out])


def test_balbianello_round_trip(balbianello, tmp_path):
    prj, ex = read_bundler(balbianello / "Balbianello.out", image_list=balbianello, return_extras=True)
    write_bundler(prj, tmp_path / "b.out", extras=ex)
    back, ex2 = read_bundler(tmp_path / "b.out", image_list=balbianello, return_extras=True)
    _assert_same(prj, back)
    assert ex2["colors"] == ex["colors"] and ex2["keys"] == ex["keys"]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def _assert_same(a, b):
    assert list(a.cameras) == list(b.cameras) and list(a.images) == list(b.images)
    for cid in a.cameras:
        assert a.cameras[cid] == b.cameras[cid]
    for iid in a.images:
        ia, ib = a.images[iid], b.images[iid]
        assert ia.oriented == ib.oriented
        if ia.oriented:
            np.testing.assert_allclose(ib.R(), ia.R(), atol=1e-14)
            np.testing.assert_allclose(ib.X0, ia.X0, rtol=1e-14, atol=1e-14)
    assert list(a.points) == list(b.points)
    for pid in a.points:
        np.testing.assert_array_equal(a.points[pid].XYZ, b.points[pid].XYZ)
    assert [(o.image, o.point) for o in a.observations] == [(o.image, o.point) for o in b.observations]
    np.testing.assert_allclose([o.uv for o in b.observations], [o.uv for o in a.observations],
                               rtol=0, atol=1e-9)


# ======================================================================== synthetic
SMALL = """# Bundle file v0.3
3 2
500 -0.1 0.02
1 0 0
0 1 0
0 0 1
0 0 -10
0 0 0
0 0 0
0 0 0
0 0 0
0 0 0
-600 0 0
-1 0 0
0 -1 0
0 0 1
0.5 0.25 -12
1 2 3
255 0 10
2 0 5 10.5 -20.25 2 -1 3 4
-1 0.5 2
1 1 1
1 0 7 -30 40
"""


def test_small_file_unregistered_and_negative_f(tmp_path):
    p = tmp_path / "s.out"
    p.write_text(SMALL)
    prj, ex = read_bundler(p, image_sizes=[(200, 100), (300, 300), (200, 100)], return_extras=True)
    assert ex["unregistered"] == ["1"] and ex["flipped"] == ["2"]
    assert not prj.images["1"].oriented and prj.images["0"].oriented
    assert prj.cameras["1"].f == 300.0  # placeholder max(W, H)
    assert prj.cameras["2"].f == 600.0
    np.testing.assert_allclose(prj.images["0"].X0, [0, 0, 10])
    np.testing.assert_allclose(prj.images["0"].R(), np.eye(3), atol=1e-15)
    o = prj.observations
    assert [(x.image, x.point) for x in o] == [("0", "0"), ("2", "0"), ("0", "1")]
    np.testing.assert_array_equal(o[0].uv, [110.5, 70.25])
    np.testing.assert_array_equal(o[1].uv, [103.0, 46.0])
    assert ex["colors"] == {"0": (255, 0, 10), "1": (1, 1, 1)}
    # the flipped camera projects exactly like the Snavely model with f = -600
    img, cam = prj.images["2"], prj.cameras["2"]
    X = np.array([1.0, 2.0, 3.0])
    P = np.diag([-1.0, -1.0, 1.0]) @ X + [0.5, 0.25, -12]
    pp = -P[:2] / P[2]
    xy = -600 * pp  # k1 = k2 = 0
    np.testing.assert_allclose(project_pixels(cam, img.R(), img.X0, X[None])[0],
                               [xy[0] + 100, 50 - xy[1]], atol=1e-9)
    write_bundler(prj, tmp_path / "w.out", extras=ex)
    back = read_bundler(tmp_path / "w.out", image_sizes=[(200, 100), (300, 300), (200, 100)])
    _assert_same(prj, back)


def test_write_rejects_unrepresentable(tmp_path):
    p = tmp_path / "s.out"
    p.write_text(SMALL)
    prj = read_bundler(p, image_sizes=[(200, 100)] * 3)
    prj.cameras["0"].cx = 101.0
    with pytest.raises(ValueError, match="principal point"):
        write_bundler(prj, tmp_path / "x.out")
    prj.cameras["0"].cx = 100.0
    prj.cameras["0"].p2 = 1e-5
    with pytest.raises(ValueError, match="p2"):
        write_bundler(prj, tmp_path / "x.out")
    assert not (tmp_path / "x.out").exists()


def _lines(text):
    return text.split("\n")


def _replace_line(n, new):
    ls = _lines(SMALL)
    ls[n - 1] = new
    return "\n".join(ls)


# one edited line of SMALL per row: line number | new text | line reported | field | problem
_EDITS = """
1  | # Bundle file v0.1          | 1  | header                 | unsupported Bundler version v0.1
1  | # something else            | 1  | header                 | expected '# Bundle file v0.3'
2  | 3                           | 2  | header                 | expected 2 values
2  | 3 two                       | 2  | num_points             | not a non-negative integer
3  | 500 -0.1                    | 3  | camera 0               | expected 3 values (f k1 k2), got 2
4  | 1 0 zero                    | 4  | camera 0 R row 1 r3    | 'zero' is not a number
4  | 2 0 0                       | 4  | camera 0 R             | is not a rotation matrix
16 | 0 0 -1                      | 14 | camera 2 R             | det = -1
12 | 1 0 nan                     | 12 | camera 1 t tz          | not a finite
19 | 256 0 10                    | 19 | point 0 colour R       | 0..255
19 | 255 0                       | 19 | point 0 colour         | expected 3 values
20 | 2 0 5 10.5 -20.25 2 -1 3    | 20 | point 0 view list      | 2 views need 9 values
20 | 2 0 5 10.5 -20.25 3 -1 3 4  | 20 | point 0 view 2 camera  | not a camera index 0..2
20 | 2 0 5 10.5 -20.25 0 -1 3 4  | 20 | point 0 view 2 camera  | listed twice
20 | 2 0 5 10.5 y 2 -1 3 4       | 20 | point 0 view 1 y       | 'y' is not a number
20 | x                           | 20 | point 0 view list      | not a view count
"""
_EDITED = [(_replace_line(int(n), new), int(line), field, problem)
           for n, new, line, field, problem in (map(str.strip, row.split("|")) for row in _EDITS.strip().split("\n"))]
# (row 16 holds a reflection: det = -1)


@pytest.mark.parametrize("text, line, field, problem", [
    ("", 1, "header", "empty"),
    *_EDITED,
    (SMALL.replace("1 0 7 -30 40\n", ""), 23, "point 1 view list", "truncated"),
    (SMALL + "1 2 3\n", 24, "end of file", "unexpected data '1 2 3'"),
    (SMALL + "# late comment\n", 24, "line", "comment lines are allowed only as the first line"),
])
def test_malformed(tmp_path, text, line, field, problem):
    p = tmp_path / "b.out"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        read_bundler(p, image_sizes=[(200, 100)] * 3)
    e = ei.value
    assert (e.line, e.field) == (line, field), str(e)
    assert problem in e.problem, str(e)
    assert str(e).startswith(f"{p}:{line}: {field}: ")


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_bundler(tmp_path / "nope.out")
    (tmp_path / "b.out").write_text(SMALL)
    with pytest.raises(InputError, match="image_sizes"):
        read_bundler(tmp_path / "b.out", image_sizes=[(200, 100)] * 2)
