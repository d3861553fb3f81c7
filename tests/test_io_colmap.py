"""COLMAP text models (engine.io.colmap_text) against pycolmap, plus malformed input."""
from __future__ import annotations

import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.errors import InputError
from engine.io.colmap_text import read_colmap_text, write_colmap_text
from engine.project import Image, ObjectPoint, Observation, Project

pycolmap = pytest.importorskip("pycolmap")

pytestmark = pytest.mark.pycolmap


MODELS = {
    "OPENCV": [1280.0, 1270.5, 512.25, 384.75, 0.05, -0.01, 0.001, -0.002],
    "FULL_OPENCV": [1100.0, 1101.0, 500.0, 390.0, -0.08, 0.02, 0.0005, 0.0007, -0.003, 0.0, 0.0, 0.0],
    "SIMPLE_RADIAL": [1280.0, 512.0, 384.0, 0.05],
    "RADIAL": [1000.0, 510.0, 380.0, -0.1, 0.03],
    "PINHOLE": [900.0, 905.0, 520.0, 370.0],
    "SIMPLE_PINHOLE": [1200.0, 512.0, 384.0],
}


def _synthetic(model: str, rigs=1, cams_per_rig=1, frames=3, points=40, seed=0):
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_cameras_per_rig, o.num_frames_per_rig = rigs, cams_per_rig, frames
    o.num_points3D = points
    o.camera_model_id = getattr(pycolmap.CameraModelId, model)
    o.camera_params = MODELS[model]
    return pycolmap.synthesize_dataset(o)


def _by_name(rec):
    return {im.name: im for im in rec.images.values()}


@pytest.fixture(params=list(MODELS))
def model_dir(request, tmp_path):
    rigs, per = (2, 2) if request.param == "OPENCV" else (1, 1)  # a multi-camera rig too
    rec = _synthetic(request.param, rigs=rigs, cams_per_rig=per)
    d = tmp_path / "colmap"
    d.mkdir()
    rec.write_text(str(d))
    return request.param, rec, d


def test_read_reprojects_pycolmap_observations(model_dir):
    model, rec, d = model_dir
    prj = read_colmap_text(d)
    assert len(prj.cameras) == len(rec.cameras) and len(prj.images) == len(rec.images)
    assert len(prj.points) == len(rec.points3D)
    assert len(prj.observations) == sum(len(p.track.elements) for p in rec.points3D.values())
    for cid, c in rec.cameras.items():
        cam = prj.cameras[str(cid)]
        assert (cam.width, cam.height) == (c.width, c.height)
        assert (cam.cx, cam.cy) == (c.principal_point_x, c.principal_point_y)
    n = 0
    for name, im in _by_name(rec).items():
        img = prj.images[name]
        assert img.file == name and img.camera == str(im.camera_id)
        np.testing.assert_allclose(img.X0, im.projection_center(), atol=1e-12)
        obs = prj.observations_of_image(name)
        X = np.array([prj.points[o.point].XYZ for o in obs])
        uv = np.array([o.uv for o in obs])
        ref = np.array([p.xy for p in im.points2D if p.has_point3D()])
        np.testing.assert_array_equal(uv, ref)
        pred = project_pixels(prj.camera_of(name), img.R(), img.X0, X)
        assert np.abs(pred - uv).max() < 1e-6, model
        n += len(obs)
    assert n == len(prj.observations)


def test_pycolmap_reads_our_model(model_dir, tmp_path):
    model, rec, d = model_dir
    prj, ex = read_colmap_text(d, return_extras=True)
    out = tmp_path / "ours"
    write_colmap_text(prj, out, extras=ex)
    back = pycolmap.Reconstruction(str(out))
    assert len(back.images) == len(rec.images) and len(back.points3D) == len(rec.points3D)
    for cid, c in rec.cameras.items():
        b = back.cameras[cid]
        assert b.model.name == c.model.name and (b.width, b.height) == (c.width, c.height)
        np.testing.assert_array_equal(b.params, c.params)
    theirs, ours = _by_name(rec), _by_name(back)
    assert set(theirs) == set(ours)
    for name, a in theirs.items():
        b = ours[name]
        assert b.image_id == a.image_id and b.camera_id == a.camera_id
        ta, tb = a.cam_from_world(), b.cam_from_world()
        np.testing.assert_allclose(tb.rotation.matrix(), ta.rotation.matrix(), atol=1e-14)
        np.testing.assert_allclose(tb.translation, ta.translation, atol=1e-13)
        # same 2D points in the same order (POINT2D_IDX is what a COLMAP database links to)
        np.testing.assert_array_equal(np.array([p.xy for p in b.points2D]),
                                      np.array([p.xy for p in a.points2D]))
        assert [p.point3D_id for p in b.points2D] == [p.point3D_id for p in a.points2D]
    for pid, p in rec.points3D.items():
        q = back.points3D[pid]
        np.testing.assert_array_equal(q.xyz, p.xyz)
        np.testing.assert_array_equal(q.color, p.color)
        assert q.error == p.error

        def track(r, pt):
            return sorted((r.images[e.image_id].name, tuple(r.images[e.image_id].points2D[e.point2D_idx].xy))
                          for e in pt.track.elements)
        assert track(back, q) == track(rec, p)
        assert sorted((e.image_id, e.point2D_idx) for e in q.track.elements) == \
            sorted((e.image_id, e.point2D_idx) for e in p.track.elements)


def test_our_round_trip(model_dir, tmp_path):
    _, _, d = model_dir
    prj, ex = read_colmap_text(d, return_extras=True)
    write_colmap_text(prj, tmp_path / "a", extras=ex)
    back, ex2 = read_colmap_text(tmp_path / "a", return_extras=True)
    _assert_same(prj, back)
    assert ex2["image_ids"] == ex["image_ids"] and ex2["colors"] == ex["colors"]
    assert ex2["models"] == ex["models"]
    for key in ("unmatched", "unmatched_index"):
        assert {k: v.tolist() for k, v in ex2[key].items()} == {k: v.tolist() for k, v in ex[key].items()}
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.endswith(".tmp")]


def _assert_same(a: Project, b: Project, pose_tol=1e-13):
    assert list(a.cameras) == list(b.cameras)
    for cid in a.cameras:
        assert a.cameras[cid] == b.cameras[cid]  # intrinsics exactly
    assert list(a.images) == list(b.images)
    for iid in a.images:
        ia, ib = a.images[iid], b.images[iid]
        assert (ia.camera, ia.file) == (ib.camera, ib.file)
        np.testing.assert_allclose(ib.R(), ia.R(), atol=pose_tol)
        np.testing.assert_allclose(ib.X0, ia.X0, atol=pose_tol * max(1.0, np.abs(ia.X0).max()))
    assert list(a.points) == list(b.points)
    for pid in a.points:
        np.testing.assert_array_equal(a.points[pid].XYZ, b.points[pid].XYZ)
    assert [(o.image, o.point) for o in a.observations] == [(o.image, o.point) for o in b.observations]
    np.testing.assert_array_equal([o.uv for o in a.observations], [o.uv for o in b.observations])


# ========================================================================= writing our projects
def _project(cam: Camera) -> Project:
    prj = Project()
    prj.cameras[cam.id] = cam
    rng = np.random.default_rng(5)
    for i in range(3):
        iid = f"img_{i}.jpg"
        prj.images[iid] = Image(iid, cam.id, file=iid, X0=np.array([i * 1.0, 0.5, 10.0]),
                                opk=np.array([0.02 * i, -0.03, 0.5 + i]))
    for j in range(6):
        prj.points[f"P{j}"] = ObjectPoint(f"P{j}", rng.normal(size=3))
    prj.points["T"] = ObjectPoint("T")  # tie point without XYZ
    for iid in prj.images:
        for j in range(6):
            prj.observations.append(Observation(iid, f"P{j}", rng.uniform(0, 1000, 2)))
        prj.observations.append(Observation(iid, "T", np.array([1.5, 2.5])))
    return prj


@pytest.mark.parametrize("kw, model", [
    ({}, "SIMPLE_PINHOLE"),
    ({"k1": -0.1}, "SIMPLE_RADIAL"),
    ({"k1": -0.1, "k2": 0.01}, "RADIAL"),
    ({"k2": 0.01}, "RADIAL"),
    ({"b1": 0.5}, "PINHOLE"),
    ({"b1": 0.5, "k1": 0.1}, "OPENCV"),
    ({"p1": 1e-4}, "OPENCV"),
    ({"k3": 1e-3}, "FULL_OPENCV"),
    ({"k3": 1e-3, "b1": -0.25, "p2": 2e-4}, "FULL_OPENCV"),
])
def test_write_picks_simplest_exact_model(tmp_path, kw, model):
    cam = Camera("cam A", 1000, 800, 1234.5, 501.25, 399.75, **kw)
    prj = _project(cam)
    write_colmap_text(prj, tmp_path)
    line = [ln for ln in (tmp_path / "cameras.txt").read_text().splitlines() if not ln.startswith("#")][0]
    assert line.split()[:4] == ["1", model, "1000", "800"]  # non-integer camera id renumbered
    back = read_colmap_text(tmp_path)
    assert back.cameras["1"] == Camera("1", 1000, 800, 1234.5, 501.25, 399.75, **kw)
    # points without XYZ are not 3D points; their measurements stay as POINT3D_ID -1
    assert len(back.points) == 6 and len(back.observations) == 18
    assert sorted(back.points) == [str(i) for i in range(1, 7)]
    _, ex = read_colmap_text(tmp_path, return_extras=True)
    assert ex["unmatched"]["img_0.jpg"].tolist() == [[1.5, 2.5]]
    rec = pycolmap.Reconstruction(str(tmp_path))
    assert rec.cameras[1].model.name == model
    # pycolmap projects our points where our engine does
    for name, img in back.images.items():
        im = [x for x in rec.images.values() if x.name == name][0]
        for o in back.observations_of_image(name):
            X = back.points[o.point].XYZ
            ours = project_pixels(back.cameras["1"], img.R(), img.X0, X[None])[0]
            theirs = rec.cameras[1].img_from_cam(im.cam_from_world() * X)
            np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_b1_round_trip_is_stable(tmp_path):
    """fx = f + b1 is kept bit for bit; b1 read back is fx − f (exact by Sterbenz)."""
    cam = Camera("1", 1000, 800, 1000.1, 500.0, 400.0, b1=0.3, k1=0.01)
    write_colmap_text(_project(cam), tmp_path / "a")
    c1 = read_colmap_text(tmp_path / "a").cameras["1"]
    assert c1.f + c1.b1 == cam.f + cam.b1 and c1.f == cam.f
    assert abs(c1.b1 - cam.b1) < 1e-12
    p = read_colmap_text(tmp_path / "a")
    write_colmap_text(p, tmp_path / "b")
    assert read_colmap_text(tmp_path / "b").cameras["1"] == c1


def test_write_errors(tmp_path):
    prj = _project(Camera("1", 100, 100, 100.0, 50.0, 50.0, b2=0.1))
    with pytest.raises(ValueError, match="shear"):
        write_colmap_text(prj, tmp_path / "x")
    prj = _project(Camera("1", 100, 100, 100.0, 50.0, 50.0))
    prj.images["img_1.jpg"].X0 = None
    with pytest.raises(ValueError, match="not oriented"):
        write_colmap_text(prj, tmp_path / "x")
    prj = _project(Camera("1", 100, 100, 100.0, 50.0, 50.0))
    prj.images["a b.jpg"] = Image("a b.jpg", "1", X0=np.zeros(3), opk=np.zeros(3))
    with pytest.raises(ValueError, match="whitespace"):
        write_colmap_text(prj, tmp_path / "x")
    assert not (tmp_path / "x" / "cameras.txt").exists()


def test_stale_rig_files_removed(tmp_path):
    rec = _synthetic("SIMPLE_RADIAL")
    rec.write_text(str(tmp_path))
    assert (tmp_path / "frames.txt").exists()
    prj = read_colmap_text(tmp_path)
    write_colmap_text(prj, tmp_path)
    assert not (tmp_path / "frames.txt").exists() and not (tmp_path / "rigs.txt").exists()
    assert len(pycolmap.Reconstruction(str(tmp_path)).images) == len(rec.images)


# ========================================================================= malformed input
CAMS = "# c\n1 SIMPLE_PINHOLE 100 80 100 50 40\n2 OPENCV 100 80 100 101 50 40 0.1 0 0 0\n"
IMGS = ("# i\n# two lines each\n"
        "1 1 0 0 0 0 0 5 1 a.jpg\n"
        "10 20 1 30 40 -1\n"
        "2 0 1 0 0 0 0 5 2 b.jpg\n"
        "\n"
        "3 1 0 0 0 1 0 5 2 c.jpg\n"
        "11 21 1\n")
PTS = "# p\n1 0 0 1 10 20 30 0.5 1 0 3 0\n"


def _write(d, cams=CAMS, imgs=IMGS, pts=PTS):
    d.mkdir(exist_ok=True)
    (d / "cameras.txt").write_text(cams)
    (d / "images.txt").write_text(imgs)
    (d / "points3D.txt").write_text(pts)
    return d


def test_small_model(tmp_path):
    d = _write(tmp_path / "m")
    prj, ex = read_colmap_text(d, return_extras=True)
    assert list(prj.cameras) == ["1", "2"] and prj.cameras["2"].b1 == -1.0 and prj.cameras["2"].f == 101
    assert list(prj.images) == ["a.jpg", "b.jpg", "c.jpg"]
    assert [(o.image, o.point, o.uv.tolist()) for o in prj.observations] == [
        ("a.jpg", "1", [10.0, 20.0]), ("c.jpg", "1", [11.0, 21.0])]
    assert ex["unmatched"]["a.jpg"].tolist() == [[30.0, 40.0]] and ex["unmatched"]["b.jpg"].shape == (0, 2)
    assert ex["colors"] == {"1": (10, 20, 30)} and ex["errors"] == {"1": 0.5}
    # identity cam_from_world: camera at t → X0 = -t, looking along world +z
    np.testing.assert_array_equal(prj.images["a.jpg"].X0, [0, 0, -5])
    np.testing.assert_allclose(prj.images["a.jpg"].R() @ [0, 0, -1], [0, 0, 1], atol=1e-15)
    rec = pycolmap.Reconstruction(str(d))  # the same file is valid for COLMAP
    assert len(rec.images) == 3 and rec.images[2].num_points2D() == 0


def _replace(text, old, new):
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("which, old, new, line, field, problem", [
    ("cameras", "1 SIMPLE_PINHOLE 100 80 100 50 40", "1 SIMPLE_PINHOLE 100 80 100 50", 2, "PARAMS",
     "SIMPLE_PINHOLE has 3 parameters"),
    ("cameras", "1 SIMPLE_PINHOLE", "1 FOO", 2, "MODEL", "unknown camera model 'FOO'"),
    ("cameras", "1 SIMPLE_PINHOLE 100 80 100 50 40", "1 OPENCV_FISHEYE 100 80 100 100 50 40 0 0 0 0", 2,
     "MODEL", "OPENCV_FISHEYE cannot be represented"),
    ("cameras", "1 SIMPLE_PINHOLE 100 80 100 50 40", "1 FULL_OPENCV 100 80 100 100 50 40 0 0 0 0 0 0.1 0 0", 2,
     "k4", "FULL_OPENCV with k4 = 0.1"),
    ("cameras", "1 SIMPLE_PINHOLE 100 80 100 50 40", "1 SIMPLE_PINHOLE 100 80 -100 50 40", 2, "f",
     "must be positive"),
    ("cameras", "1 SIMPLE_PINHOLE 100 80", "1 SIMPLE_PINHOLE 100 0", 2, "HEIGHT", "integer ≥ 1"),
    ("cameras", "2 OPENCV", "1 OPENCV", 3, "CAMERA_ID", "duplicate camera 1 (first on line 2)"),
    ("cameras", "100 50 40\n", "100 x 40\n", 2, "cx", "'x' is not a number"),
    ("images", "1 1 0 0 0 0 0 5 1 a.jpg", "1 1 0 0 0 0 0 5 1 a.jpg extra", 3, "image", "got 11"),
    ("images", "1 1 0 0 0 0 0 5 1 a.jpg", "1 1 0 0 0 0 0 5 9 a.jpg", 3, "CAMERA_ID", "unknown camera 9"),
    ("images", "1 1 0 0 0 0 0 5 1 a.jpg", "1 2 0 0 0 0 0 5 1 a.jpg", 3, "QW", "quaternion norm is 2"),
    ("images", "2 0 1 0 0 0 0 5 2 b.jpg", "2 0 1 0 0 0 0 5 2 a.jpg", 5, "NAME", "duplicate image name 'a.jpg'"),
    ("images", "2 0 1 0 0 0 0 5 2 b.jpg", "1 0 1 0 0 0 0 5 2 b.jpg", 5, "IMAGE_ID", "duplicate image 1"),
    ("images", "10 20 1 30 40 -1", "10 20 1 30 40", 4, "POINTS2D", "got 5 values"),
    ("images", "10 20 1 30 40 -1", "10 20 7 30 40 -1", 4, "POINT3D_ID", "unknown point 7"),
    ("images", "10 20 1 30 40 -1", "10 20 1 30 40 -2", 4, "POINT3D_ID", "integer ≥ -1"),
    ("images", "10 20 1 30 40 -1", "10 20 1 30 40 1", 4, "POINT3D_ID", "observed twice"),
    ("images", "10 20 1 30 40 -1", "10 y 1 30 40 -1", 4, "Y", "'y' is not a number"),
    ("images", "c.jpg\n11 21 1\n", "c.jpg", 8, "POINTS2D", "missing POINTS2D line"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0 3", 2, "point", "got 11 values"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 300 0.5 1 0 3 0", 2, "B", "0..255"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0", 2, "TRACK",
     "(IMAGE_ID 3, POINT2D_IDX 0) is in one but not the other"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0 3 0 4 0", 2, "TRACK IMAGE_ID",
     "unknown image 4"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0 3 5", 2, "TRACK POINT2D_IDX",
     "index 5 is out of range"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0 3 0 1 0", 2, "TRACK", "twice"),
    ("points3D", "1 0 0 1 10 20 30 0.5 1 0 3 0", "1 0 0 1 10 20 30 0.5 1 0 3 0\n1 0 0 0 0 0 0 0", 3,
     "POINT3D_ID", "duplicate point 1"),
])
def test_malformed(tmp_path, which, old, new, line, field, problem):
    texts = {"cameras": CAMS, "images": IMGS, "points3D": PTS}
    texts[which] = _replace(texts[which], old, new)
    d = _write(tmp_path / "m", texts["cameras"], texts["images"], texts["points3D"])
    with pytest.raises(InputError) as ei:
        read_colmap_text(d)
    e = ei.value
    assert (e.line, e.field) == (line, field), str(e)
    assert problem in e.problem, str(e)
    assert e.file == str(d / f"{which}.txt")
    assert str(e).startswith(f"{d / (which + '.txt')}:{line}: {field}: ")


def test_missing_files(tmp_path):
    with pytest.raises(InputError, match="is not a folder"):
        read_colmap_text(tmp_path / "nope")
    d = _write(tmp_path / "m")
    (d / "points3D.txt").unlink()
    with pytest.raises(InputError, match="points3D.txt: file: file does not exist"):
        read_colmap_text(d)
