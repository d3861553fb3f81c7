"""The orthophoto workflow (engine.workflows.ortho) and the DSM stage (engine.workflows.surface.dsm_stage).

Synthetic truth: ``engine.synthetic.scenes`` renders exact photos of a textured height field
(terrain_surface seed 3, 400 × 400 m, ±20 m; two 320 × 240 px photos from 300 m and 280 m above
it, ≈ 1 m ground pixels, Brown distortion).  The workflow's rasters must equal the engine
stages called directly (``orthorectify`` / ``orthomosaic`` / ``rectify`` / ``dsm_from_cloud``
/ ``dtm_from_dsm``) pixel for pixel, ``pglab ortho`` must write the workflow's rasters, and
against the truth: the orthophoto of the renderer's object coordinates gives every cell its own
X, Y (99 % within 0.05 m at 1 m cells) and its grey values the surface texture (bilinear:
mean |Δ| < 3 DN, as tests/test_ortho.py).
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from engine.errors import Cancelled, CollinearPointsError, DegenerateGeometryError, InputError
from engine.geometry.camera import Camera
from engine.geometry.collinearity import DEM
from engine.io.project_csv import read_project, write_project
from engine.io.raster import read_geotiff, write_geotiff
from engine.ortho.orthophoto import OrthoOptions, OrthoPlane, OrthoView, orthomosaic, orthorectify
from engine.project import ObjectPoint
from engine.synthetic import look_at, render, synthetic_project, terrain_surface
from engine.workflows import ortho as wf
from engine.workflows.photos import Photos

POSES = (([200.0, 190.0, 400.0], [205.0, 200.0, 100.0]), ([260.0, 200.0, 380.0], [250.0, 205.0, 100.0]))
POINTS = {"A": (100.0, 100.0, 100.0), "B": (300.0, 100.0, 100.0), "C": (100.0, 300.0, 100.0),
          "D": (300.0, 300.0, 101.0)}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from PIL import Image
    tmp = tmp_path_factory.mktemp("wf_ortho")
    surf = terrain_surface(seed=3, size=400.0, relief=20.0)
    cam = Camera("c", 320, 240, f=300.0, cx=161.3, cy=119.2, k1=-0.05, k2=0.01, p1=1e-4, p2=-2e-4)
    poses = []
    for X0, target in POSES:
        X0 = np.array(X0)
        poses.append((look_at(X0, target, up=(0, 1, 0)), X0))
    proj = synthetic_project(cam, poses, ids=["IMG1", "IMG2"])
    for pid, xyz in POINTS.items():
        proj.points[pid] = ObjectPoint(id=pid, XYZ=np.array(xyz), role="check")
    pdir = tmp / "proj"
    write_project(proj, pdir)
    (pdir / "images").mkdir()
    renders = {}
    for iid, (R, X0) in zip(["IMG1", "IMG2"], poses):
        renders[iid] = render(surf, cam, R, X0, supersample=2)
        Image.fromarray(renders[iid].image).save(pdir / "images" / f"{iid}.png")
    A, B, H = surf.grid(1.0)
    dem = DEM(z=(H[::-1] + surf.origin[2]), x_min=A[0, 0] - 0.5, y_max=B[-1, 0] + 0.5, dx=1.0, dy=1.0)
    write_geotiff(tmp / "dem.tif", dem.z.astype(np.float32), dem.x_min, dem.y_max, 1.0, 1.0, epsg=32633,
                  nodata=np.nan)
    dem32, georef = read_geotiff(tmp / "dem.tif", as_dem=True)  # float32 heights as the workflow reads them
    project = read_project(pdir)
    return {"tmp": tmp, "surf": surf, "cam": cam, "poses": dict(zip(["IMG1", "IMG2"], poses)), "renders": renders,
            "pdir": pdir, "project": project, "dem_path": tmp / "dem.tif", "dem": dem32, "georef": georef}


def _photos(scene):
    return Photos(scene["project"])


def _cell_centres(grid):
    a = grid.x_min + (np.arange(grid.width) + 0.5) * grid.gsd
    b = grid.y_max - (np.arange(grid.height) + 0.5) * grid.gsd
    return np.meshgrid(a, b)


# ===================================================================== equal to the engine
@pytest.mark.parametrize("resampling,true_ortho", [("bilinear", False), ("bicubic", True), ("keys", False)])
def test_per_image_orthophotos_equal_orthorectify(scene, tmp_path, resampling, true_ortho):
    surface = wf.load_surface(scene["project"], dem=scene["dem_path"])
    opt = OrthoOptions(resampling=resampling, true_ortho=true_ortho, tile_px=64)
    res = wf.orthophotos(scene["project"], _photos(scene), surface, 2.0, tmp_path, opt)
    assert [o.image_id for o in res.outputs] == ["IMG1", "IMG2"] and not res.mosaic
    for o in res.outputs:
        R, X0 = scene["poses"][o.image_id]
        ref = orthorectify(scene["renders"][o.image_id].image, scene["cam"], R, X0, scene["dem"], 2.0,
                           resampling=resampling, true_ortho=true_ortho)
        arr, g = read_geotiff(tmp_path / f"{o.image_id}_ortho.tif")
        np.testing.assert_array_equal(arr, ref.image)
        assert (g.x_min, g.y_max, g.dx, g.epsg) == (ref.grid.x_min, ref.grid.y_max, 2.0, 32633)
        assert o.result.n_valid == ref.n_valid and o.result.n_occluded == ref.n_occluded
        assert o.files == [str(tmp_path / f"{o.image_id}_ortho{e}") for e in (".tif", ".tfw", ".prj")]
        wld = [float(v) for v in open(o.files[1]).read().split()]
        np.testing.assert_allclose(wld, ref.grid.world_file(), rtol=0, atol=1e-9)
    d = res.to_dict()
    assert d["gsd_m"] == 2.0 and d["resampling"] == resampling and d["surface"]["epsg"] == 32633
    assert [o["image"] for o in d["outputs"]] == ["IMG1", "IMG2"]
    json.dumps(d)  # plain JSON


def test_mosaic_equals_orthomosaic_and_the_texture(scene, tmp_path):
    surface = wf.load_surface(scene["project"], dem=scene["dem_path"])
    res = wf.orthophotos(scene["project"], _photos(scene), surface, 1.0, tmp_path, OrthoOptions(true_ortho=True),
                         mosaic=True)
    (o,) = res.outputs
    views = [OrthoView(scene["renders"][i].image, scene["cam"], *scene["poses"][i], id=i) for i in ("IMG1", "IMG2")]
    ref = orthomosaic(views, scene["dem"], 1.0, true_ortho=True)
    np.testing.assert_array_equal(o.result.image, ref.image)
    np.testing.assert_array_equal(o.result.valid, ref.valid)
    arr, g = read_geotiff(tmp_path / "mosaic.tif")
    np.testing.assert_array_equal(arr, ref.image)
    assert g.epsg == 32633 and g.nodata == 0.0
    assert [os.path.basename(f) for f in o.files] == ["mosaic.tif", "mosaic.tfw", "mosaic.prj", "mosaic.png",
                                                      "mosaic.pgw"]
    assert o.result.source_counts == ref.source_counts and o.to_dict()["files"] == o.files
    # synthetic truth: the mosaic's grey values are the surface texture (bilinear, ≈ 1 m photo pixels)
    AA, BB = _cell_centres(o.result.grid)
    tex = scene["surf"].texture(AA, BB) * 255.0
    assert o.result.coverage > 0.8
    assert np.abs(o.result.image.astype(float) - tex)[o.result.valid].mean() < 3.0


def test_cli_writes_the_workflows_rasters(scene, tmp_path):
    from engine.cli import main
    out = tmp_path / "cli"
    assert main(["ortho", str(scene["pdir"]), "--plane", "A,B,C,D", "--gsd", "4", "--mosaic", "--true-ortho",
                 "--feather", "4", "--out", str(out), "--json", str(tmp_path / "o.json")]) == 0
    cli, _ = read_geotiff(out / "mosaic.tif")
    surface = wf.load_surface(scene["project"], plane=["A", "B", "C", "D"])
    res = wf.orthophotos(scene["project"], _photos(scene), surface, 4.0, tmp_path / "wf",
                         OrthoOptions(true_ortho=True, feather_px=4), mosaic=True)
    np.testing.assert_array_equal(cli, res.outputs[0].result.image)
    d = json.load(open(tmp_path / "o.json"))
    assert d["mosaic"] is True and d["surface"]["kind"] == "plane" and d["outputs"][0]["coverage"] > 0.4


def test_orthophoto_of_object_coordinates_gives_each_cell_its_own_xy(scene, tmp_path):
    """Photos whose pixels are the renderer's X, Y, Z of the first hit (float32 TIFF)."""
    import tifffile
    project = read_project(scene["pdir"])
    folder = tmp_path / "xyz"
    folder.mkdir()
    for iid in ("IMG1", "IMG2"):
        tifffile.imwrite(folder / f"{iid}.tif", scene["renders"][iid].xyz.astype(np.float32), photometric="rgb")
    surface = wf.load_surface(project, dem=scene["dem"])
    res = wf.orthophotos(project, Photos(project, folder), surface, 1.0, tmp_path / "out", mosaic=True)
    r = res.outputs[0].result
    assert r.image.dtype == np.float32 and np.isnan(r.nodata)
    AA, BB = _cell_centres(r.grid)
    ok = r.valid & np.isfinite(r.image).all(axis=-1)
    assert ok.mean() > 0.8
    e = np.hypot(r.image[..., 0] - AA, r.image[..., 1] - BB)[ok]
    assert np.percentile(e, 99) < 0.05   # 5 % of a cell
    assert res.surface.georef is None and res.surface.sources["dem"] == "DEM"


def test_plane_relief_and_dsm_are_passed_through(scene, tmp_path):
    """A horizontal plane through A, B, C with the terrain as relief (heights along +Z − 100 m)
    equals orthorectify on that plane and relief; a DSM given separately is the visibility surface."""
    surf = scene["surf"]
    A, B, H = surf.grid(1.0)
    relief = DEM(z=H[::-1].astype(np.float32), x_min=-100.5, y_max=200.5, dx=1.0, dy=1.0)
    write_geotiff(tmp_path / "relief.tif", relief.z, relief.x_min, relief.y_max, 1.0, 1.0, nodata=np.nan)
    surface = wf.load_surface(scene["project"], plane=["A", "B", "C"], relief=tmp_path / "relief.tif",
                              dsm=scene["dem_path"])
    plane = surface.plane
    np.testing.assert_allclose(plane.origin, POINTS["A"])
    np.testing.assert_allclose(plane.normal, [0, 0, 1], atol=1e-12)   # towards the cameras
    assert surface.dsm is not None and surface.georef is None
    res = wf.orthophotos(scene["project"], _photos(scene), surface, 2.0, tmp_path / "o", image_ids=["IMG2"])
    (o,) = res.outputs
    R, X0 = scene["poses"]["IMG2"]
    rel, _ = read_geotiff(tmp_path / "relief.tif", as_dem=True)
    ref = orthorectify(scene["renders"]["IMG2"].image, scene["cam"], R, X0, plane, 2.0, relief=rel)
    arr, g = read_geotiff(tmp_path / "o" / "IMG2_ortho.tif")
    np.testing.assert_array_equal(arr, ref.image)
    assert g.epsg is None and not os.path.exists(tmp_path / "o" / "IMG2_ortho.prj")


# ================================================================================= planes
def test_plane_from_points_three_and_best_fit(scene):
    p = scene["project"]
    toward = np.mean([scene["poses"][i][1] for i in ("IMG1", "IMG2")], axis=0)
    three = wf.plane_from_points(p, ["A", "B", "C"], toward=toward)
    ref = OrthoPlane.from_points(POINTS["A"], POINTS["B"], POINTS["C"], toward=toward)
    for k in ("origin", "e1", "e2"):
        np.testing.assert_allclose(getattr(three, k), getattr(ref, k), rtol=0, atol=1e-12)
    four = wf.plane_from_points(p, ["A", "B", "C", "D"], toward=toward)
    ref = OrthoPlane.fit(np.array(list(POINTS.values())), toward=toward)
    np.testing.assert_allclose(four.origin, np.mean(list(POINTS.values()), axis=0), atol=1e-12)
    np.testing.assert_allclose(four.normal, ref.normal, atol=1e-12)
    assert four.normal[2] > 0.99   # the normal faces the cameras above


def test_plane_files(scene, tmp_path):
    f = tmp_path / "plane.json"
    f.write_text(json.dumps({"origin": [100, 100, 100], "e1": [2, 0, 0], "e2": [0, 1, 0.01]}))
    pl = wf.read_plane_file(f)
    np.testing.assert_allclose(pl.e1, [1, 0, 0])
    assert abs(pl.e2 @ pl.e1) < 1e-15 and abs(np.linalg.norm(pl.e2) - 1) < 1e-15
    f.write_text(json.dumps({"points": [[0, 0, 5], [10, 0, 5], [0, 10, 5], [10, 10, 5]]}))
    pl = wf.read_plane_file(f, toward=[5, 5, 100])
    np.testing.assert_allclose(pl.origin, [5, 5, 5])
    np.testing.assert_allclose(pl.normal, [0, 0, 1], atol=1e-12)
    pl = wf.read_plane_file(f, toward=[5, 5, -100])
    np.testing.assert_allclose(pl.normal, [0, 0, -1], atol=1e-12)   # a ceiling seen from below


@pytest.mark.parametrize("content,field", [
    ("not json", "json"),
    ("[1, 2, 3]", "plane"),
    ('{"origin": [0, 0, 0], "e1": [1, 0, 0]}', "e2"),
    ('{"e1": [1, 0, 0], "e2": [0, 1, 0]}', "origin"),
    ('{"origin": [0, 0], "e1": [1, 0, 0], "e2": [0, 1, 0]}', "origin"),
    ('{"origin": [0, 0, 0], "e1": [0, 0, 0], "e2": [0, 1, 0]}', "e1"),
    ('{"origin": [0, 0, 0], "e1": [1, 0, 0], "e2": [2, 0, 0]}', "e2"),
    ('{"origin": [0, 0, 0], "e1": ["x", 0, 0], "e2": [0, 1, 0]}', "e1"),
    ('{"points": [[0, 0, 0], [1, 0, 0]]}', "points"),
    ('{"points": [[0, 0, 0], [1, 0, 0], [0, 1, NaN]]}', "points"),
    ('{"points": "abc"}', "points"),
    ('{"points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "up": [0, 0]}', "up"),
])
def test_plane_file_errors_name_the_field(tmp_path, content, field):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(InputError) as e:
        wf.read_plane_file(f)
    assert e.value.file == str(f) and e.value.field == field, str(e.value)


def test_plane_point_errors(scene):
    p = scene["project"]
    with pytest.raises(InputError) as e:
        wf.plane_from_points(p, ["A", "B"])
    assert (e.value.file, e.value.field) == ("<ortho surface>", "plane")
    with pytest.raises(InputError) as e:
        wf.plane_from_points(p, ["A", "B", "Z"])
    assert e.value.file.endswith("points.csv") and e.value.field == "id" and "'Z'" in e.value.problem
    p2 = read_project(scene["pdir"])
    p2.points["E"] = ObjectPoint(id="E", XYZ=np.array([200.0, 100.0, 100.0]), role="check")
    with pytest.raises(CollinearPointsError):
        wf.plane_from_points(p2, ["A", "B", "E"])


# ================================================================================== errors
def test_surface_resolution_and_view_errors(scene, tmp_path):
    p = scene["project"]

    def field_of(fn, *a, **kw):
        with pytest.raises(InputError) as e:
            fn(*a, **kw)
        return e.value.file, e.value.field

    assert field_of(wf.load_surface, p) == ("<ortho surface>", "dem/plane")
    assert field_of(wf.load_surface, p, dem=scene["dem_path"], plane=["A", "B", "C"]) == ("<ortho surface>", "dem/plane")
    assert field_of(wf.load_surface, p, dem=scene["dem_path"], relief=scene["dem_path"]) == ("<ortho surface>", "relief")
    assert field_of(wf.load_surface, p, dem=tmp_path / "nope.tif")[0] == str(tmp_path / "nope.tif")
    assert field_of(wf.ortho_gsd) == ("<ortho resolution>", "gsd")
    assert field_of(wf.ortho_gsd, -1.0) == ("<ortho resolution>", "gsd")
    assert field_of(wf.ortho_gsd, float("nan")) == ("<ortho resolution>", "gsd")
    assert field_of(wf.ortho_gsd, scale=50, dpi=0) == ("<ortho resolution>", "dpi")
    assert wf.ortho_gsd(scale=50, dpi=300) == pytest.approx(0.0254 / 300 * 50, rel=1e-15)
    assert wf.ortho_gsd(0.5, scale=50, dpi=300) == 0.5
    f, fld = field_of(wf.oriented_image_ids, p, ["IMG1", "X"])
    assert f.endswith("images.csv") and fld == "id"
    p2 = read_project(scene["pdir"])
    p2.images["IMG2"].X0 = None
    with pytest.raises(DegenerateGeometryError, match="IMG2 is not oriented"):
        wf.oriented_image_ids(p2, ["IMG2"])
    assert wf.oriented_image_ids(p2) == ["IMG1"]
    p2.images["IMG1"].X0 = None
    with pytest.raises(DegenerateGeometryError, match="no oriented images"):
        wf.oriented_image_ids(p2)


def test_cli_names_the_flags(scene, tmp_path, capsys):
    from engine.cli import main
    P = str(scene["pdir"])
    dem = str(scene["dem_path"])
    for argv, text in ((["--plane", "A,B"], "<command line>: --plane: a plane needs at least 3 point ids"),
                       (["--gsd", "4"], "<command line>: --dem/--plane:"),
                       (["--dem", str(scene["dem_path"]), "--relief", str(scene["dem_path"])], "--relief:"),
                       (["--dem", dem, "--gsd", "0"], "argument --gsd: '0': expected a finite number > 0"),
                       (["--dem", str(scene["dem_path"]), "--gsd", "inf"], "argument --gsd: 'inf'"),
                       (["--dem", str(scene["dem_path"]), "--scale", "50", "--dpi", "-3"], "argument --dpi:"),
                       (["--dem", str(scene["dem_path"]), "--feather", "-1"], "argument --feather:"),
                       (["--dem", dem, "--tile", "24"], "<command line>: --tile: 24: must be a multiple"),
                       (["--dem", str(scene["dem_path"]), "--tile", "100000000"], "argument --tile:"),
                       (["--dem", dem, "--gsd", "1e-9"], "<command line>: --max-pixels: the ortho grid"),
                       (["--plane", "A,B,Z"], "points.csv: id: plane point 'Z'")):
        argv = ["ortho", P, *argv] + ([] if "--gsd" in argv or "--scale" in argv else ["--gsd", "4"])
        assert main(argv + ["--out", str(tmp_path / "o")]) == 2
        assert text in capsys.readouterr().err, argv


def test_missing_photo_before_anything_is_written_and_cancel(scene, tmp_path):
    import shutil
    shutil.copytree(scene["pdir"], tmp_path / "P")
    os.remove(tmp_path / "P" / "images" / "IMG2.png")
    p = read_project(tmp_path / "P")
    surface = wf.load_surface(p, dem=scene["dem"])
    with pytest.raises(InputError, match="photo of IMG2 not found"):
        wf.orthophotos(p, Photos(p), surface, 2.0, tmp_path / "o1")
    assert not os.path.exists(tmp_path / "o1") or not os.listdir(tmp_path / "o1")
    seen = []

    def progress(f, msg):
        seen.append(f)
        return not msg.startswith("IMG2")   # stop when the second image starts

    with pytest.raises(Cancelled):
        wf.orthophotos(scene["project"], _photos(scene), surface, 2.0, tmp_path / "o2", progress=progress)
    assert sorted(os.listdir(tmp_path / "o2")) == ["IMG1_ortho.tfw", "IMG1_ortho.tif"]  # a DEM object: no CRS
    assert seen == sorted(seen) and seen[-1] == pytest.approx(0.5)
    fr = []
    wf.orthophotos(scene["project"], _photos(scene), surface, 4.0, tmp_path / "o3", mosaic=True,
                   progress=lambda f, m: fr.append(f))
    assert fr == sorted(fr) and fr[-1] == 1.0


# =============================================================================== photoplan
def test_photoplan_equals_rectify(tmp_path):
    from PIL import Image

    from engine.geometry.collinearity import project_pixels
    from engine.ortho.rectify import rectify
    from engine.synthetic import relief_surface
    surf = relief_surface(seed=11, relief=1e-5)   # practically the plane Y = 0 (a = X, b = Z)
    cam = Camera("c", 320, 240, f=300.0, cx=160.0, cy=120.0)
    X0 = np.array([1.1, -1.6, 0.9])
    R = look_at(X0, [0.5, 0.0, 0.7], up=(0, 0, 1))
    rr = render(surf, cam, R, X0, supersample=1)
    ab = np.array([[0.1, 0.1], [0.9, 0.15], [0.85, 1.3], [0.15, 1.25], [0.5, 0.7], [0.3, 0.9]])
    uv = project_pixels(cam, R, X0, surf.point(ab[:, 0], ab[:, 1]))
    Image.fromarray(rr.image).save(tmp_path / "photo.png")
    rows = ["id,u,v,X,Y"] + [f"P{i},{u!r},{v!r},{a!r},{b!r}" for i, ((u, v), (a, b)) in enumerate(zip(uv, ab))]
    (tmp_path / "control.csv").write_text("\n".join(rows) + "\n")
    res = wf.photoplan(tmp_path / "photo.png", tmp_path / "control.csv", 0.01, tmp_path / "plan.tif",
                       resampling="bicubic", epsg=32633)
    ref = rectify(rr.image, uv, ab, 0.01, ids=[f"P{i}" for i in range(6)], resampling="bicubic")
    arr, g = read_geotiff(tmp_path / "plan.tif")
    np.testing.assert_array_equal(arr, ref.image)
    assert g.epsg == 32633 and max(r["v"] for r in res.result.residual_table) < 1e-4
    assert [os.path.basename(f) for f in res.files] == ["plan.tif", "plan.tfw", "plan.prj", "plan.png", "plan.pgw"]
    assert res.to_dict()["files"] == res.files
    with pytest.raises(InputError) as e:
        wf.photoplan(tmp_path / "photo.png", tmp_path / "control.csv", 0.0, tmp_path / "p2.tif")
    assert e.value.field == "gsd" and not os.path.exists(tmp_path / "p2.tif")


# ================================================================================ DSM / DTM
@pytest.fixture(scope="module")
def cloud():
    """Points on the terrain (seed 5; 60 000 points, uniform in X, Y) with one 30 × 30 × 12 m box."""
    from engine.pointcloud import PointCloud
    surf = terrain_surface(seed=3, size=400.0, relief=20.0)
    rng = np.random.default_rng(5)
    X = rng.uniform(20.0, 380.0, 60_000)
    Y = rng.uniform(20.0, 380.0, 60_000)
    Z = surf.origin[2] + surf.height(X, Y)
    box = (np.abs(X - 200.0) < 15.0) & (np.abs(Y - 150.0) < 15.0)
    Z = Z + np.where(box, 12.0, 0.0)
    return surf, PointCloud(xyz=np.column_stack([X, Y, Z])), box


def test_dsm_stage_written_and_read_back(cloud, tmp_path):
    from engine.surface.dsm import GroundFilterOptions, dsm_from_cloud, dtm_from_dsm
    from engine.workflows.surface import DSMOptions, dsm_stage
    surf, pc, box = cloud
    opt = DSMOptions(gsd_m=4.0, ground=GroundFilterOptions(max_window_m=60.0), epsg=32633)
    seen = []
    res = dsm_stage(pc, opt, tmp_path / "dsm.tif", tmp_path / "dtm.tif", progress=lambda f, m: seen.append(f))
    assert seen == sorted(seen) and seen[-1] == 1.0
    ref = dsm_from_cloud(pc, 4.0)
    np.testing.assert_array_equal(res.dsm.z, ref.z)
    g_ref = dtm_from_dsm(ref, GroundFilterOptions(max_window_m=60.0))
    np.testing.assert_array_equal(res.dtm.dtm.z, g_ref.dtm.z)
    for path, model in (("dsm.tif", res.dsm), ("dtm.tif", res.dtm.dtm)):
        back, geo = read_geotiff(tmp_path / path, as_dem=True)
        np.testing.assert_array_equal(back.z, model.z.astype(np.float32))
        assert (back.x_min, back.y_max, back.dx, back.dy, geo.epsg) == (model.x_min, model.y_max, 4.0, 4.0, 32633)
    assert [os.path.basename(f) for f in res.files] == ["dsm.tif", "dsm.tfw", "dsm.prj", "dtm.tif", "dtm.tfw",
                                                        "dtm.prj"]
    # truth: the DSM (max per 4 m cell) follows the terrain within the relief of a cell, the box
    # stands 12 m above it and the DTM removes it (within 1.5 m of the terrain there)
    z, dtm = back.z, res.dtm.dtm.z
    r, c = np.nonzero(np.isfinite(res.dsm.z))
    X, Y = res.dsm.x_min + (c + 0.5) * 4.0, res.dsm.y_max - (r + 0.5) * 4.0
    truth = surf.origin[2] + surf.height(X, Y)
    on_box = (np.abs(X - 200.0) < 13.0) & (np.abs(Y - 150.0) < 13.0)
    dz = res.dsm.z[r, c] - truth
    assert np.median(np.abs(dz[~on_box])) < 0.5 and np.all(np.abs(dz[on_box] - 12.0) < 1.5)
    dt = dtm[r, c] - truth
    assert np.all(np.abs(dt[on_box]) < 1.5) and np.median(np.abs(dt[~on_box])) < 0.5
    d = res.to_dict()
    assert d["dsm"]["path"] == str(tmp_path / "dsm.tif") and d["dsm"]["gsd"] == 4.0
    assert d["dtm"]["object_fraction"] > 0 and d["dtm"]["shape"] == list(dtm.shape)
    # without a DTM path or flag: the DSM only
    only = dsm_stage(pc, DSMOptions(gsd_m=8.0, stat="median"))
    assert only.dtm is None and only.files == [] and "dtm" not in only.to_dict()
    np.testing.assert_array_equal(only.dsm.z, dsm_from_cloud(pc, 8.0, stat="median").z)


@pytest.mark.parametrize("kw,field", [({}, "gsd_m"), ({"gsd_m": -1.0}, "gsd_m"), ({"gsd_m": 1.0, "stat": "avg"}, "stat"),
                                      ({"gsd_m": 1.0, "fill_max_cells": -1}, "fill_max_cells"),
                                      ({"gsd_m": 1.0, "epsg": -5}, "epsg")])
def test_dsm_options_errors_name_the_field(kw, field):
    from engine.workflows.surface import DSMOptions
    with pytest.raises(InputError) as e:
        DSMOptions(**kw).validate()
    assert (e.value.file, e.value.field) == ("<dsm options>", field)


def test_dsm_options_defaults_are_the_engines():
    from engine.options import param_default
    from engine.surface.dsm import GroundFilterOptions, dsm_from_cloud
    from engine.workflows.surface import DSMOptions
    o = DSMOptions()
    assert o.stat == param_default(dsm_from_cloud, "stat")
    assert o.fill_max_cells == param_default(dsm_from_cloud, "fill_max_cells")
    assert o.ground == GroundFilterOptions()
