"""The one photo rule and loader (engine.workflows.photos) and the photo paths of project files.

* lookup: ``--image-dir`` override, ``file`` absolute or relative to the project folder, the
  legacy places of older projects (``PROJECT/images/<file>``, ``<id>`` + extension), and the
  error naming ``images.csv``, its line and the field ``file``;
* ``write_project`` stores photo paths relative to the folder written, so a project moved
  together with its photos still finds them; a project written elsewhere is re-based;
* the loader: RGB uint8, the one grey scale (0.299 R + 0.587 G + 0.114 B on 0–255, bit for bit
  the sample's float32 arithmetic), grey / RGBA / 16-bit photos, downscaling, the byte-bounded
  cache, and unreadable files as InputError;
* the colours of observed points (:func:`observation_colours`, the sparse cloud's colours), and
  the add-on colouring its sparse cloud from photos that came in through Import Images.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image as PILImage

from engine.errors import InputError
from engine.geometry.camera import Camera
from engine.io.project_csv import read_project, write_project
from engine.project import Image, Project
from engine.workflows.photos import Photos, grey_from_rgb, observation_colours, photo_candidates, photo_path

CAM = Camera("C", 40, 30, 50.0, 20.0, 15.0)


def _photo(path, seed=0, shape=(30, 40, 3), mode=None):
    a = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    PILImage.fromarray(a, mode).save(path)
    return a


def _project(path=None, **files):
    p = Project(cameras={"C": CAM}, path=None if path is None else str(path))
    for iid, f in files.items():
        p.images[iid] = Image(iid, "C", f, X0=np.zeros(3), opk=np.zeros(3))
    return p


# ------------------------------------------------------------------------------ lookup rule
def test_relative_absolute_and_legacy_places(tmp_path):
    proj = tmp_path / "proj"
    _photo(tmp_path / "photos" / "a.png")                 # relative to the project folder
    _photo(tmp_path / "abs" / "b.png")                    # absolute
    _photo(proj / "images" / "c.png")                     # legacy: bare name in PROJECT/images
    _photo(proj / "images" / "D.jpg")                     # legacy: <id> + extension, no file
    _photo(proj / "E.tif")                                # legacy: <id> + extension next to the CSVs
    p = _project(proj, A="../photos/a.png", B=str(tmp_path / "abs" / "b.png"), Cc="c.png", D="", E="")
    assert photo_path(p, "A") == str(proj / "../photos/a.png")
    assert photo_path(p, "B") == str(tmp_path / "abs" / "b.png")
    assert photo_path(p, "Cc") == str(proj / "images" / "c.png")
    assert photo_path(p, "D") == str(proj / "images" / "D.jpg")
    assert photo_path(p, "E") == str(proj / "E.tif")


def test_image_dir_is_tried_first(tmp_path):
    proj = tmp_path / "proj"
    proj.mkdir()
    _photo(tmp_path / "photos" / "a.png", seed=1)
    _photo(tmp_path / "override" / "a.png", seed=2)
    _photo(tmp_path / "override" / "B.png", seed=3)
    p = _project(proj, A="../photos/a.png", B=str(tmp_path / "gone" / "b.png"))
    assert photo_path(p, "A", image_dir=tmp_path / "override") == str(tmp_path / "override" / "a.png")
    assert photo_path(p, "B", image_dir=tmp_path / "override") == str(tmp_path / "override" / "B.png")  # <id>.png
    # not there: the recorded place is still found
    (tmp_path / "override" / "a.png").unlink()
    assert photo_path(p, "A", image_dir=tmp_path / "override") == str(proj / "../photos/a.png")
    cands = photo_candidates(p, "A", image_dir=tmp_path / "override")
    assert cands[0] == str(tmp_path / "override" / "a.png")  # "../photos/a.png" would leave the folder
    assert len(cands) == len({c for c in cands})
    p.images["S"] = Image("S", "C", "sub/s.png")
    _photo(tmp_path / "override" / "sub" / "s.png")
    assert photo_path(p, "S", image_dir=tmp_path / "override") == str(tmp_path / "override" / "sub" / "s.png")


def test_missing_photo_names_images_csv_line_and_field(tmp_path):
    proj = tmp_path / "proj"
    write_project(_project(None, A="a.png", B="b.png"), proj)
    _photo(proj / "images" / "a.png")
    p = read_project(proj)
    assert photo_path(p, "A") == str(proj / "images" / "a.png")
    with pytest.raises(InputError) as e:
        photo_path(p, "B")
    err = e.value
    assert (err.file, err.line, err.field) == (str(proj / "images.csv"), 3, "file")
    assert err.problem.startswith("photo of B not found: tried " + str(proj / "b.png"))
    assert str(err).startswith(f"{proj / 'images.csv'}:3: file: photo of B not found")
    with pytest.raises(InputError) as e:
        photo_path(p, "nope")
    assert e.value.field == "image" and "unknown image 'nope'" in e.value.problem
    with pytest.raises(InputError) as e:  # an in-memory project has no folder and no line
        photo_path(_project(None, A="x.png"), "A")
    assert (e.value.file, e.value.line) == ("<project>/images.csv", None)
    with pytest.raises(InputError) as e:
        Photos(p, image_dir=tmp_path / "nowhere")
    assert (e.value.field, e.value.problem) == ("image_dir", "photo folder does not exist")


# ------------------------------------------------------------------------------ project files
def test_written_paths_are_relative_and_survive_a_move(tmp_path):
    """SfM-like: absolute paths in memory → relative in images.csv → found after the project
    folder is moved together with its photos; written elsewhere → re-based."""
    site = tmp_path / "site"
    a = _photo(site / "photos" / "a.png", seed=4)
    _photo(site / "photos" / "sub" / "b.png", seed=5)
    p = _project(None, A=str(site / "photos" / "a.png"), B=str(site / "photos" / "sub" / "b.png"))
    write_project(p, site / "proj")
    text = (site / "proj" / "images.csv").read_text()
    assert "A,C,../photos/a.png," in text and "B,C,../photos/sub/b.png," in text
    shutil.move(str(site), str(tmp_path / "moved"))
    q = read_project(tmp_path / "moved" / "proj")
    assert q.images["A"].file == "../photos/a.png"  # kept as read
    assert photo_path(q, "A") == str(tmp_path / "moved" / "proj" / "../photos/a.png")
    assert np.array_equal(Photos(q).rgb("A"), a)
    # written to another folder: the paths are re-based onto that folder
    write_project(q, tmp_path / "elsewhere" / "copy")
    r = read_project(tmp_path / "elsewhere" / "copy")
    assert r.images["B"].file == "../../moved/photos/sub/b.png"
    assert np.array_equal(Photos(r).rgb("A"), a)
    # written back to its own folder: unchanged text
    before = (tmp_path / "moved" / "proj" / "images.csv").read_text()
    write_project(q, tmp_path / "moved" / "proj")
    assert (tmp_path / "moved" / "proj" / "images.csv").read_text() == before


def test_legacy_project_keeps_working_and_is_rebased(tmp_path):
    old = tmp_path / "old"
    write_project(_project(None, A="a.png", B="gone.png"), old)
    a = _photo(old / "images" / "a.png", seed=6)
    p = read_project(old)
    assert np.array_equal(Photos(p).rgb("A"), a)
    write_project(p, old)  # in place: bare names stay bare
    assert "A,C,a.png," in (old / "images.csv").read_text()
    write_project(p, tmp_path / "new")
    text = (tmp_path / "new" / "images.csv").read_text()
    assert "A,C,../old/images/a.png," in text   # found → re-based
    assert "B,C,gone.png," in text              # not found anywhere → kept as recorded
    assert np.array_equal(Photos(read_project(tmp_path / "new")).rgb("A"), a)


# ------------------------------------------------------------------------------ loader
def test_rgb_and_the_one_grey_scale(tmp_path):
    a = _photo(tmp_path / "a.png", seed=7)
    ph = Photos(_project(tmp_path, A="a.png"))
    rgb = ph.rgb("A")
    assert rgb.dtype == np.uint8 and rgb.shape == (30, 40, 3) and np.array_equal(rgb, a)
    g = ph.grey("A")
    f = a.astype(np.float32)
    expected = 0.299 * f[..., 0] + 0.587 * f[..., 1] + 0.114 * f[..., 2]  # the sample's arithmetic
    assert g.dtype == np.float32 and np.array_equal(g, expected)
    assert np.array_equal(grey_from_rgb(a), expected)
    assert 0.0 <= g.min() and g.max() <= 255.0 and g.max() > 200.0  # 0–255, not 0–1
    assert ph.rgb("A") is rgb and not rgb.flags.writeable          # cached, read-only
    assert ph("A") is rgb


def test_grey_rgba_and_16_bit_photos(tmp_path):
    grey = _photo(tmp_path / "g.png", seed=8, shape=(30, 40))
    rgba = _photo(tmp_path / "r.png", seed=9, shape=(30, 40, 4))
    w16 = np.random.default_rng(10).integers(0, 65536, (30, 40), dtype=np.uint16)
    import tifffile
    tifffile.imwrite(tmp_path / "w.tif", w16)
    ph = Photos(_project(tmp_path, G="g.png", R="r.png", W="w.tif"))
    assert np.array_equal(ph.rgb("G"), np.repeat(grey[..., None], 3, axis=2))
    assert np.allclose(ph.grey("G"), grey, atol=1e-4)
    assert np.array_equal(ph.rgb("R"), rgba[..., :3])
    assert np.array_equal(ph.rgb("W")[..., 0], np.round(w16 / 257.0).astype(np.uint8))
    assert ph.pixels("W").dtype == np.uint16 and np.array_equal(ph.pixels("W"), w16)  # as stored


def test_max_side_and_the_byte_bounded_cache(tmp_path):
    for k in range(4):
        _photo(tmp_path / f"{k}.png", seed=k, shape=(60, 80, 3))
    p = _project(tmp_path, **{f"I{k}": f"{k}.png" for k in range(4)})
    small = Photos(p, max_side=20)
    assert small.rgb("I0").shape == (15, 20, 3)
    full = small.scaled(None)
    assert full.rgb("I0").shape == (60, 80, 3)
    ph = Photos(p, cache_bytes=2 * 60 * 80 * 3)  # room for two RGB photos
    arrays = [ph.rgb(f"I{k}") for k in range(4)]
    c = ph._cache
    assert c.nbytes <= c.max_bytes and len(c.items) == 2
    assert ph.rgb("I3") is arrays[3] and ph.rgb("I0") is not arrays[0]  # least recently used dropped
    assert np.array_equal(ph.rgb("I0"), arrays[0])
    ph.drop()
    assert c.nbytes == 0 and not c.items


@pytest.mark.parametrize("content, problem", [
    (b"", "not a readable image (empty file)"),
    (b"this is not a picture", "not a readable image ("),
    ("truncated", "not a readable image ("),
])
def test_unreadable_photo_is_input_error(tmp_path, content, problem):
    path = tmp_path / "a.jpg"
    if content == "truncated":
        a = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
        PILImage.fromarray(a).save(path, quality=95)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    else:
        path.write_bytes(content)
    with pytest.raises(InputError) as e:
        Photos(_project(tmp_path, A="a.jpg")).rgb("A")
    assert (e.value.file, e.value.line, e.value.field) == (str(path), None, "file")
    assert e.value.problem.startswith(problem)


# ------------------------------------------------------------------------------ point colours
def test_observation_colours_are_the_mean_3x3_rgb_at_the_first_observation(tmp_path):
    from engine.project import Observation

    r, c = np.mgrid[0:30, 0:40]
    a = np.stack([5 * c, 7 * r, np.full_like(r, 100)], axis=-1).astype(np.uint8)  # R = 5 col, G = 7 row
    (tmp_path / "a.png").parent.mkdir(parents=True, exist_ok=True)
    PILImage.fromarray(a).save(tmp_path / "a.png")  # lossless
    p = _project(tmp_path, A="a.png", B="missing.png")
    obs = [("A", "P1", (10.3, 5.7)),     # pixel (col 10, row 5): window cols 9–11, rows 4–6
           ("A", "P2", (0.2, 0.9)),      # the corner pixel: a 2 × 2 window
           ("B", "P3", (5.0, 5.0)),      # first seen in a photo that is missing: left out …
           ("A", "P3", (5.0, 5.0)),      # … not sampled in the next photo
           ("A", "P4", (45.0, -3.0)),    # outside: the nearest edge pixel (col 39, row 0)
           ("A", "P5", (1.0, 1.0)),      # not asked for
           ("Z", "P6", (1.0, 1.0)),      # an image the project does not have
           ("A", "P1", (30.0, 20.0))]    # a second observation of P1: not used
    p.observations = [Observation(i, pt, np.array(uv)) for i, pt, uv in obs]
    got = observation_colours(p, Photos(p), ["P1", "P2", "P3", "P4", "P6"])
    assert list(got) == ["P1", "P2", "P4"]
    assert np.array_equal(got["P1"], [50.0, 35.0, 100.0])
    assert np.array_equal(got["P2"], [2.5, 3.5, 100.0])
    assert np.array_equal(got["P4"], [192.5, 3.5, 100.0])
    assert got["P1"].dtype == np.float64
    assert list(observation_colours(p, Photos(p))) == ["P1", "P2", "P4", "P5"]  # default: every point


# ------------------------------------------------------------------------------ add-on
def test_addon_sparse_cloud_coloured_from_imported_images(blender, tmp_path):
    """Photos that came in through Import Images (outside any project folder) colour the
    sparse cloud: the scene's photo paths go through the one rule."""
    import bpy
    from engine.project import ObjectPoint, Observation
    from addon.scene_project import photo_path, project_from_scene, store_project

    folder = tmp_path / "anywhere"
    for k in range(2):
        a = np.zeros((30, 40, 3), np.uint8)
        a[..., 2] = 255  # pure blue photos
        folder.mkdir(exist_ok=True)
        PILImage.fromarray(a).save(folder / f"P{k}.jpg", quality=100)
    assert bpy.ops.pglab.import_images(directory=str(folder)) == {'FINISHED'}
    scene = bpy.context.scene
    assert not scene.pglab.project_path
    assert all(photo_path(scene, item) == str(folder / item.file) for item in scene.pglab.images)
    # an orientation result: both photos oriented, four points seen in them
    p = project_from_scene(scene)
    ids = list(p.images)
    for k, iid in enumerate(ids):
        p.images[iid].X0 = np.array([k * 0.5, -3.0, 1.0])
        p.images[iid].opk = np.radians([90.0, 0.0, 0.0])
    for j in range(4):
        p.points[f"T{j}"] = ObjectPoint(f"T{j}", np.array([0.1 * j, 0.0, 1.0]), None, "tie")
        for iid in ids:
            p.observations.append(Observation(iid, f"T{j}", np.array([10.0 + 5 * j, 15.0])))
    store_project(scene, p)
    assert bpy.ops.pglab.show_sparse_cloud(use_result=False) == {'FINISHED'}
    obj = next(o for o in bpy.data.objects if o.get("pglab_inspect") == "sparse_cloud")
    rgba = np.zeros(4 * len(obj.data.vertices), np.float32)
    obj.data.color_attributes["Col"].data.foreach_get("color", rgba)
    assert len(obj.data.vertices) == 4
    assert np.allclose(rgba.reshape(-1, 4)[:, :3], [0.0, 0.0, 1.0], atol=0.02)  # JPEG of pure blue
