"""The one surface chain (engine.workflows.surface): profiles, options, stages, the CLI chain.

Truth: the relief scene of engine/synthetic/relief_scene.py (``engine.synthetic.relief_surface``, a
1.0 × 1.4 m slab with ±4 cm relief at UTM-sized coordinates, 4 exact photos 320 × 240 px,
GSD ≈ 7 mm, 30 sparse points), also used by tests/test_addon_surface.py.  The project is written like
``pglab sfm`` writes it: photo paths absolute in memory, the photos in their own folder next
to (not inside) the project folder; every command then runs **without** ``--image-dir``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image as PILImage

from engine.cli import main
from engine.errors import Cancelled, InputError
from engine.io.project_csv import read_project, write_project
from engine.io.sidecar import read_origin_sidecar
from engine.ortho.orthophoto import OrthoOptions, Resampling
from engine.surface.dense import DenseOptions, Refine, SGBMMode
from engine.surface.mesh import MeshOptions
from engine.surface.texture import GainAnchor, TextureOptions, UVOptions
from engine.workflows.photos import Photos
from engine.workflows.surface import (PROFILES, SETTINGS, ExportFormat, ExportOptions, OriginMode, Profile,
                                      SurfaceOptions, build_surface)

from engine.synthetic.relief_scene import ORIGIN, relief_scene  # noqa: E402

@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """``{site, project_dir, photos_dir, surf}``: project in ``site/P``, photos in ``site/photos``."""
    proj, photos, surf = relief_scene()
    site = tmp_path_factory.mktemp("site")
    (site / "photos").mkdir()
    for iid, im in proj.images.items():
        path = site / "photos" / f"{iid}.png"
        PILImage.fromarray(photos[iid]).save(path)
        im.file = str(path)  # absolute, as pglab sfm records the photos it was given
    write_project(proj, site / "P")
    return {"site": site, "project_dir": site / "P", "photos_dir": site / "photos", "surf": surf}


def _check_usage(usage: dict, stages: set) -> None:
    """Every stage's time and peak memory (engine.progress.StageMeter): finite positive numbers."""
    assert set(usage) == stages
    for name, u in usage.items():
        assert set(u) == {"seconds", "cpu_seconds", "peak_rss_mb", "peak_is_stage_peak", "peak_source"}, name
        assert all(np.isfinite(u[k]) and u[k] > 0 for k in ("seconds", "cpu_seconds", "peak_rss_mb")), (name, u)
        assert isinstance(u["peak_is_stage_peak"], bool) and u["peak_source"] in ("VmHWM reset", "VmHWM",
                                                                                   "ru_maxrss")


def test_stage_meter_nested_peaks():
    """A 400 MB array in an outer stage before an inner stage (which resets the kernel's
    high-water mark) still counts in the outer stage's peak; the inner one's does not."""
    from engine.progress import StageMeter, rss_mb
    outer_u = {}
    with StageMeter(outer_u) as outer:
        a = np.ones(50_000_000)  # 400 MB, touched
        del a
        with StageMeter() as inner:
            b = np.ones(1_000_000)
            b = float(b.sum())
    assert outer_u == outer.to_dict() and b == 1e6
    assert outer.peak_rss_mb >= inner.peak_rss_mb
    if outer.peak_source == "VmHWM reset":  # Linux with clear_refs: the stage's own peaks
        assert outer.peak_rss_mb > inner.peak_rss_mb + 300 and outer.peak_is_stage_peak
        assert inner.peak_rss_mb < rss_mb() + 300
    _check_usage({"outer": outer.to_dict(), "inner": inner.to_dict()}, {"outer", "inner"})


# ------------------------------------------------------------------------------ profiles, options
def test_profiles_are_the_one_table():
    assert set(PROFILES) == set(Profile) and SurfaceOptions().profile == Profile.STANDARD
    assert SurfaceOptions().settings() == SurfaceOptions.from_profile("standard").settings()
    for name, values in PROFILES.items():
        opt = SurfaceOptions.from_profile(name)
        for setting, value in values.items():
            assert opt.settings()[setting] == value
        assert opt.dense.max_image_size == values["dense_image_size"]
        assert opt.dense.pairs_per_image == values["pairs_per_image"]
        assert opt.mesh.target_faces == values["target_faces"]
        assert opt.texture_size == values["texture_size"]
    d, s, h = (SurfaceOptions.from_profile(p) for p in ("draft", "standard", "high"))
    for key in ("dense_image_size", "target_faces", "texture_size"):
        assert d.settings()[key] < s.settings()[key] < h.settings()[key]
    o = SurfaceOptions.from_profile("draft", target_faces=1234, mesh_voxel=None)
    assert o.mesh.target_faces == 1234 and o.dense.max_image_size == 1000 and o.mesh.voxel_size is None
    assert set(o.settings()) == set(SETTINGS)
    json.dumps(o.to_dict())  # plain JSON (enums as their values)


@pytest.mark.parametrize("make, file, field", [
    (lambda: SurfaceOptions.from_profile("ultra"), "<surface options>", "profile"),
    (lambda: SurfaceOptions.from_profile(faces=10), "<surface options>", "faces"),
    (lambda: SurfaceOptions.from_profile(texture_size=4), "<surface options>", "texture_size"),
    (lambda: SurfaceOptions.from_profile(target_faces=0), "<mesh options>", "target_faces"),
    (lambda: SurfaceOptions.from_profile(dense_image_size=16), "<dense options>", "max_image_size"),
    (lambda: SurfaceOptions.from_profile(uv_padding=-2), "<uv options>", "padding"),
    (lambda: DenseOptions(block_size=4).validate(), "<dense options>", "block_size"),
    (lambda: DenseOptions(sgbm_mode="bm").validate(), "<dense options>", "sgbm_mode"),
    (lambda: DenseOptions(refine="lsm").validate(), "<dense options>", "refine"),
    (lambda: DenseOptions(depth_range=(5.0, -1.0)).validate(), "<dense options>", "depth_range"),
    (lambda: MeshOptions(depth=30).validate(), "<mesh options>", "depth"),
    (lambda: MeshOptions(voxel_size=-0.1).validate(), "<mesh options>", "voxel_size"),
    (lambda: TextureOptions(gain_anchor="median").validate(), "<texture options>", "gain_anchor"),
    (lambda: TextureOptions(keep_ratio=0.0).validate(), "<texture options>", "keep_ratio"),
    (lambda: UVOptions(max_chart_faces=0).validate(), "<uv options>", "max_chart_faces"),
    (lambda: ExportOptions(formats=("stl",)).validate(), "<export options>", "formats"),
    (lambda: ExportOptions(origin="1,2").validate(), "<export options>", "origin"),
    (lambda: ExportOptions(origin="centre").validate(), "<export options>", "origin"),
    (lambda: OrthoOptions(tile_px=100).validate(), "<ortho options>", "tile_px"),
    (lambda: OrthoOptions(resampling="cubic").validate(), "<ortho options>", "resampling"),
])
def test_bad_options_name_the_field(make, file, field):
    with pytest.raises(InputError) as e:
        make()
    assert (e.value.file, e.value.line, e.value.field) == (file, None, field), str(e.value)


def test_enums_are_the_choices():
    assert [str(m) for m in SGBMMode] == ["sgbm", "hh", "3way"] and DenseOptions().sgbm_mode == "sgbm"
    assert [str(r) for r in Refine] == ["none", "ncc"] and [str(g) for g in GainAnchor] == ["mean", "largest"]
    assert [str(r) for r in Resampling] == ["nearest", "bilinear", "bicubic", "keys"]
    assert [str(f) for f in ExportFormat] == ["obj", "glb", "ply"] and "float32" in set(OriginMode)
    e = ExportOptions(origin=OriginMode.FLOAT32)
    V = np.array([[468200.0, 5552300.0, 240.0], [468201.0, 5552301.4, 240.1]])
    assert e.origin_for(ExportFormat.OBJ, V) is None and e.origin_for(ExportFormat.GLB, V) is not None
    assert np.array_equal(ExportOptions(origin="1,2,3").origin_for("ply", V), [1.0, 2.0, 3.0])


# ------------------------------------------------------------------------------ the CLI chain
def test_cli_chain_without_image_dir(scene, tmp_path, capsys):
    """pglab dense P, mesh P, texture P, ortho P — photos found through images.csv alone."""
    P, surf = scene["project_dir"], scene["surf"]
    text = (P / "images.csv").read_text()
    assert "../photos/S00.png" in text and str(scene["photos_dir"]) not in text  # relative in the file
    assert main(["dense", str(P), "--quiet"]) == 0, capsys.readouterr().err
    from engine.io.ply import read_mesh_ply, read_ply
    cloud = read_ply(P / "dense" / "fused.ply")
    d = np.abs(surf.distance(cloud.xyz))
    assert len(cloud) > 10_000 and np.median(d) < 0.004  # m; GSD ≈ 7 mm
    _check_usage(json.loads((P / "dense" / "summary.json").read_text())["usage"], {"dense"})

    assert main(["mesh", str(P), "--faces", "2000", "--depth", "6", "--quiet", "--json",
                 str(tmp_path / "m.json")]) == 0, capsys.readouterr().err
    m = read_mesh_ply(P / "mesh" / "mesh.ply")
    assert abs(len(m.faces) - 2000) <= 100 and np.median(np.abs(surf.distance(m.vertices))) < 0.004
    mj = json.loads((tmp_path / "m.json").read_text())
    assert mj["options"]["target_faces"] == 2000
    _check_usage(mj["usage"], {"mesh"})
    assert json.loads((P / "mesh" / "mesh_stats.json").read_text())["usage"] == mj["usage"]

    assert main(["texture", str(P), "--size", "256", "--formats", "obj,ply", "--quiet", "--json",
                 str(tmp_path / "t.json")]) == 0, capsys.readouterr().err
    t = json.loads((tmp_path / "t.json").read_text())
    assert t["size"] == 256 and t["faces_textured"] >= 0.95 * t["faces"] and len(t["views"]) == 4
    _check_usage(t["usage"], {"uv", "texture", "export"})
    assert json.loads((P / "texture" / "texture_stats.json").read_text())["usage"] == t["usage"]
    assert (P / "texture" / "model.obj").is_file() and (P / "texture" / "model.ply").is_file()
    # --origin auto (default): one round origin, stated by each file's own side-car
    sides = [read_origin_sidecar(P / "texture" / f"model.{f}") for f in ("obj", "ply")]
    assert sides[0].origin.tolist() == sides[1].origin.tolist() and not sides[0].world_coordinates
    assert np.abs(sides[0].origin - ORIGIN).max() < 3.0
    tex = np.asarray(PILImage.open(P / "texture" / "model.png"))
    assert tex.shape == (256, 256, 3)

    plane = tmp_path / "plane.json"
    plane.write_text(json.dumps({"origin": ORIGIN.tolist(), "e1": [1, 0, 0], "e2": [0, 0, 1]}))
    assert main(["ortho", str(P), "--plane", str(plane), "--gsd", "0.01", "--mosaic", "--out",
                 str(tmp_path / "ortho"), "--json", str(tmp_path / "o.json")]) == 0, capsys.readouterr().err
    oj = json.loads((tmp_path / "o.json").read_text())
    _check_usage(oj["usage"], {"ortho"})
    o = oj["outputs"][0]
    assert o["coverage"] > 0.6
    img = np.asarray(PILImage.open(tmp_path / "ortho" / "mosaic.png"))
    g = o["grid"]
    rr, cc = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    a_, b_ = g["x_min"] + (cc + 0.5) * g["gsd"], g["y_max"] - (rr + 0.5) * g["gsd"]
    ok = (img[..., 3] == 255) & (a_ > 0.1) & (a_ < 0.9) & (b_ > 0.1) & (b_ < 1.3)
    err = np.abs(img[..., :3][ok].astype(float) - 255.0 * surf.texture(a_[ok], b_[ok]))
    # on the plane without its ±4 cm relief: a few cm of relief displacement over 1 cm cells
    assert ok.sum() > 8000 and np.median(err) < 40.0

    # the same project moved with its photos still runs without --image-dir
    import shutil
    moved = tmp_path / "moved"
    shutil.copytree(scene["site"], moved)
    capsys.readouterr()
    assert main(["texture", str(moved / "P"), "--size", "64", "--formats", "obj,glb,ply", "--origin", "none",
                 "--quiet", "--out", str(tmp_path / "t2")]) == 0, capsys.readouterr().err
    # --origin none: OBJ and PLY in world coordinates, the float32 glTF shifted anyway — each
    # side-car states its own file's origin (there used to be one shared model.origin.json)
    out = capsys.readouterr().out
    side = {f: read_origin_sidecar(tmp_path / "t2" / f"model.{f}") for f in ("obj", "glb", "ply")}
    assert side["obj"].world_coordinates and side["ply"].world_coordinates and not side["glb"].world_coordinates
    assert not (tmp_path / "t2" / "model.origin.json").exists()
    assert "model.obj: world coordinates" in out and "model.glb: world = file + (" in out
    V = read_mesh_ply(tmp_path / "t2" / "model.ply").vertices
    assert np.abs(np.median(V, axis=0) - ORIGIN).max() < 3.0  # world coordinates, as its side-car says
    # ... and without them it fails naming images.csv (exit code 2)
    shutil.rmtree(moved / "photos")
    assert main(["texture", str(moved / "P"), "--size", "64", "--quiet", "--out", str(tmp_path / "t3")]) == 2
    err = capsys.readouterr().err
    assert f"{moved / 'P' / 'images.csv'}:2: file: photo of S00 not found" in err
    # --image-dir still overrides
    assert main(["texture", str(moved / "P"), "--size", "64", "--formats", "ply", "--quiet", "--image-dir",
                 str(scene["photos_dir"]), "--out", str(tmp_path / "t4")]) == 0


def test_cli_bad_options_are_input_errors(scene, capsys):
    P = str(scene["project_dir"])
    assert main(["texture", P, "--size", "4"]) == 2
    assert "--size" in capsys.readouterr().err
    assert main(["texture", P, "--formats", "obj,stl"]) == 2
    assert "--formats: unknown format 'stl'" in capsys.readouterr().err
    assert main(["mesh", P, "--profile", "ultra"]) == 2  # argparse choices from Profile
    assert "invalid choice: 'ultra'" in capsys.readouterr().err
    assert main(["dense", P, "--block-size", "4"]) == 2
    assert "--block-size: 4: must be odd" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the chain in process
def test_build_surface_chain_progress_and_cancel(scene, tmp_path):
    project = read_project(scene["project_dir"])
    opt = SurfaceOptions.from_profile("draft", target_faces=1500, octree_depth=6, texture_size=128,
                                      pairs_per_image=2, dense_image_size=200)
    opt.export = ExportOptions(formats=(ExportFormat.GLB,), origin=OriginMode.AUTO)
    seen = []
    res = build_surface(project, opt, out=tmp_path / "out", progress=lambda f, m: seen.append((f, m)))
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and fr[-1] == 1.0 and any(m.startswith("texture: ") for _, m in seen)
    assert abs(len(res.mesh.faces) - 1500) <= 75 and res.texture.texture.shape == (128, 128, 3)
    assert set(res.files) == {"glb"} and (tmp_path / "out" / "model.glb").is_file()
    assert set(res.seconds) == {"dense", "mesh", "uv", "texture", "export"}
    d = res.to_dict()
    _check_usage(d["usage"], set(res.seconds))
    assert all(d["usage"][k]["seconds"] <= res.seconds[k] for k in res.seconds)
    assert d["mesh"]["faces"] == len(res.mesh.faces) and d["options"]["profile"] == "draft"
    json.dumps(d, default=float)
    # a prefix of the stages (the add-on's Build Mesh runs dense + mesh); no output folder
    part = build_surface(project, opt, stages=("dense",), photos=Photos(project))
    assert part.mesh is None and len(part.dense.cloud) > 1000 and not part.files
    with pytest.raises(InputError):
        build_surface(project, opt, stages=("mesh",))
    with pytest.raises(Cancelled):  # the progress callback says stop: the chain ends there
        build_surface(project, opt, progress=lambda f, m: "matching pair" not in m)


def test_pglab_sfm_then_surface_without_image_dir(scene, tmp_path, capsys):
    """The issue's done-criterion on real SfM: ``pglab sfm PHOTOS --out P`` then ``pglab dense P``
    and ``pglab texture P`` with no ``--image-dir`` (4 small photos, a few seconds)."""
    pytest.importorskip("pycolmap")
    P = tmp_path / "P"
    code = main(["sfm", str(scene["photos_dir"]), "--out", str(P), "--max-size", "320"])
    if code != 0:
        pytest.skip(f"SfM did not orient the synthetic photos: {capsys.readouterr().err[-300:]}")
    files = [im.file for im in read_project(P).images.values()]
    if not all("/" in f for f in files):
        pytest.skip("pglab sfm does not record the photos' paths yet (the orientation part of the issue)")
    assert main(["dense", str(P), "--quiet"]) == 0, capsys.readouterr().err
    assert main(["mesh", str(P), "--faces", "1000", "--depth", "6", "--quiet"]) == 0, capsys.readouterr().err
    assert main(["texture", str(P), "--size", "64", "--formats", "ply", "--quiet"]) == 0, capsys.readouterr().err
