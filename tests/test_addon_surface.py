"""Blender tests of the Surface, Ortho and Export sections (addon/ops_surface.py,
addon/ops_render.py, addon/ops_export.py) and of the scripting API (addon/api.py).

* Ortho georeferencing on a tiny emission scene: a red 0.5 m square at a known place must land
  on the pixels the world file says (64 × 64 px, 1 Cycles sample).
* The surface pipeline on a synthetic relief: 4 photos (320 × 240) of
  ``engine.synthetic.relief_surface()`` at UTM-sized coordinates → project folder → import →
  build_mesh → uv_unwrap → texture, checked against the exact surface (geometry and colour),
  then a FRONT ortho of the textured mesh checked pixel-by-pixel against the true texture, and
  the exports.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import run_script

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from engine.synthetic.relief_scene import ORIGIN as SURF_ORIGIN, relief_scene  # noqa: E402

ADDON = "addon"
ORIGIN = np.array([468000.0, 5552000.0, 200.0])


# the `blender` fixture (fresh file, add-on enabled) is in tests/conftest.py


def _emission(name, rgb):
    m = bpy.data.materials.new(name)
    if m.node_tree is None:
        m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*rgb, 1.0)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(e.outputs[0], out.inputs[0])
    return m


def _quad(name, corners, mat):
    from addon.ops_inspect import mesh_from_arrays
    me = mesh_from_arrays(name, corners, faces=[[0, 1, 2], [0, 2, 3]])
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _read_png(path):
    from PIL import Image as PILImage
    return np.asarray(PILImage.open(path))


def _select_only(*objs):
    for o in bpy.context.scene.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


# ------------------------------------------------------------------------------ ortho
def test_gsd_from_scale_and_dpi():
    from addon.ops_render import gsd_from_scale
    assert gsd_from_scale(50, 300) == pytest.approx(0.0254 * 50 / 300, rel=1e-12)  # 4.233 mm


def test_render_ortho_top_world_file_and_georeferencing(blender, tmp_path):
    from addon.scene_origin import set_origin
    scene = bpy.context.scene
    set_origin(scene, ORIGIN)
    white = _quad("white", [[0, 0, 0], [8, 0, 0], [8, 8, 0], [0, 8, 0]], _emission("w", (1, 1, 1)))
    _quad("red", [[1.75, 5.75, 0.01], [2.25, 5.75, 0.01], [2.25, 6.25, 0.01], [1.75, 6.25, 0.01]],
          _emission("r", (1, 0, 0)))
    _select_only(white)
    n_obj, n_cam, n_world = len(bpy.data.objects), len(bpy.data.cameras), len(bpy.data.worlds)
    engine_before = scene.render.engine
    out = tmp_path / "top"
    assert bpy.ops.pglab.render_ortho(plane='TOP', gsd=0.125, samples=1, filepath=str(out), tiff=True,
                                      keep_camera=False) == {'FINISHED'}
    # scene unchanged: no camera left, render settings restored
    assert (len(bpy.data.objects), len(bpy.data.cameras), len(bpy.data.worlds)) == (n_obj, n_cam, n_world)
    assert scene.render.engine == engine_before and scene.camera is None
    a = _read_png(out.with_suffix(".png"))
    assert a.shape == (64, 64, 4)
    wf = [float(v) for v in out.with_suffix(".pgw").read_text().split()]
    assert wf == pytest.approx([0.125, 0, 0, -0.125, 468000.0625, 5552007.9375], abs=1e-9)
    assert [float(v) for v in out.with_suffix(".tfw").read_text().split()] == pytest.approx(wf, abs=1e-9)
    import tifffile
    t = tifffile.imread(out.with_suffix(".tif"))
    assert t.shape == (64, 64, 4) and np.array_equal(t, a)
    # the red square (world centre 468002.0, 5552006.0) lands where the world file says
    red = (a[..., 0] > 200) & (a[..., 1] < 60)
    rows, cols = np.nonzero(red)
    assert len(rows) == 16
    X = wf[4] + cols.mean() * wf[0]
    Y = wf[5] + rows.mean() * wf[3]
    assert (X, Y) == pytest.approx((468002.0, 5552006.0), abs=1e-9)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["plane"] == "TOP" and meta["width_px"] == 64 and meta["world_file"] == pytest.approx(wf)
    assert meta["scene_origin"] == list(ORIGIN)


def test_render_ortho_front_from_scale_and_three_points(blender, tmp_path):
    """FRONT plane: a = X, b = Z; resolution from 1:50 at 300 dpi; then the same wall through
    three selected empties gives the same pixel grid orientation (normal towards −Y)."""
    from addon.scene_origin import set_origin
    from addon.ops_render import gsd_from_scale
    scene = bpy.context.scene
    set_origin(scene, ORIGIN)
    wall = _quad("wall", [[0, 0, 0], [0.2, 0, 0], [0.2, 0, 0.1], [0, 0, 0.1]], _emission("w", (0, 0, 1)))
    _select_only(wall)
    gsd = gsd_from_scale(50, 300)
    out = tmp_path / "front"
    assert bpy.ops.pglab.render_ortho(plane='FRONT', resolution_mode='SCALE', scale=50, dpi=300, samples=1,
                                      filepath=str(out), snap=False) == {'FINISHED'}
    a = _read_png(out.with_suffix(".png"))
    assert a.shape[:2] == (int(np.ceil(0.1 / gsd - 1e-6)), int(np.ceil(0.2 / gsd - 1e-6))) == (24, 48)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["frame"]["n"] == pytest.approx([0, -1, 0]) and meta["frame"]["e2"] == pytest.approx([0, 0, 1])
    wf = [float(v) for v in out.with_suffix(".pgw").read_text().split()]
    assert wf == pytest.approx([gsd, 0, 0, -gsd, ORIGIN[0] + gsd / 2, ORIGIN[2] + 0.1 - gsd / 2], abs=1e-7)
    # the wall (0.2 m = 47.2 px) covers every pixel centre but those of the last column
    assert np.all(a[:, :47, 2] > 200) and np.all(a[:, :47, 3] == 255) and np.all(a[:, 47, 3] == 0)
    # kept camera: orthographic, in the "PGLab Ortho" collection, looking along +Y
    cam = next(o for o in bpy.data.objects if o.get("pglab_ortho"))
    assert cam.data.type == 'ORTHO' and cam.users_collection[0].name == "PGLab Ortho"
    assert np.allclose(np.array(cam.matrix_world)[:3, 2], [0, -1, 0], atol=1e-6)
    # three points on the wall (names sorted: p1 → p2 along +X, p3 up)
    empties = []
    for name, loc in (("A", (0, 0, 0)), ("B", (0.2, 0, 0)), ("C", (0, 0, 0.1))):
        e = bpy.data.objects.new(name, None)
        e.location = loc
        scene.collection.objects.link(e)
        empties.append(e)
    _select_only(*empties)
    out3 = tmp_path / "three"
    assert bpy.ops.pglab.render_ortho(plane='THREE_POINTS', limits='BOX', box_min=(0, -0.01, 0),
                                      box_max=(0.2, 0.01, 0.1), gsd=0.005, samples=1, filepath=str(out3),
                                      snap=False, keep_camera=False) == {'FINISHED'}
    meta3 = json.loads(out3.with_suffix(".json").read_text())
    assert meta3["width_px"] == 40 and meta3["height_px"] == 20
    # (B − A) × (C − A) = +X × +Z = −Y: the normal faces −Y (no PGLab cameras → the given order)
    assert meta3["frame"]["n"] == pytest.approx([0, -1, 0], abs=1e-9)
    assert meta3["frame"]["o"] == pytest.approx(list(ORIGIN))


def test_render_ortho_errors_leave_scene_unchanged(blender, tmp_path):
    before = (len(bpy.data.objects), len(bpy.data.cameras))
    with pytest.raises(RuntimeError, match="select the objects"):
        bpy.ops.pglab.render_ortho(plane='TOP', filepath=str(tmp_path / "x"))
    e = bpy.data.objects.new("A", None)
    bpy.context.scene.collection.objects.link(e)
    _select_only(e)
    with pytest.raises(RuntimeError, match="three"):
        bpy.ops.pglab.render_ortho(plane='THREE_POINTS', filepath=str(tmp_path / "x"))
    wall = _quad("wall", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], _emission("w", (1, 1, 1)))
    _select_only(wall)
    with pytest.raises(RuntimeError, match="save the .blend first"):
        bpy.ops.pglab.render_ortho(plane='TOP', filepath="//ortho")  # unsaved file
    with pytest.raises(RuntimeError, match="save the .blend first"):
        bpy.ops.pglab.export_model(filepath="//model")
    assert (len(bpy.data.objects), len(bpy.data.cameras)) == (before[0] + 2, before[1])
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------- surface pipeline
@pytest.fixture(scope="module")
def relief_project(tmp_path_factory):
    """4 photos of the relief at UTM-sized coordinates + 30 surface points (8 control, 2 check,
    20 tie; 0.2 px noise) as a folder with the photos in ``images/`` (engine/synthetic/relief_scene.py)."""
    from PIL import Image as PILImage
    from engine.io.project_csv import write_project
    proj, photos, surf = relief_scene(noise_px=0.2, control=True)
    folder = tmp_path_factory.mktemp("relief_project")
    write_project(proj, folder)
    (folder / "images").mkdir()
    for iid, im in proj.images.items():
        PILImage.fromarray(photos[iid]).save(folder / "images" / im.file)
    return {"folder": folder, "surf": surf}


def _obj_world_vertices(obj):
    from addon.scene_origin import get_origin
    co = np.zeros(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    M = np.array(obj.matrix_world, float)
    return co.reshape(-1, 3).astype(float) @ M[:3, :3].T + M[:3, 3] + get_origin(bpy.context.scene)


@pytest.mark.slow
def test_surface_pipeline_mesh_uv_texture_ortho_export(blender, relief_project, tmp_path):
    surf = relief_project["surf"]
    assert bpy.ops.pglab.import_project(directory=str(relief_project["folder"])) == {'FINISHED'}
    target = 2000
    assert bpy.ops.pglab.build_mesh(target_faces=target, octree_depth=6, voxel_size=0.01,
                                    max_image_size=320) == {'FINISHED'}
    meshes = [o for o in bpy.data.objects if o.get("pglab_surface") == "mesh"]
    assert len(meshes) == 1
    obj = meshes[0]
    assert obj.users_collection[0].name == "PGLab Surface"
    assert abs(len(obj.data.polygons) - target) <= 0.05 * target
    V = _obj_world_vertices(obj)
    d = np.abs(surf.distance(V))
    print(f"mesh: median |distance to the true surface| {np.median(d) * 1000:.2f} mm")
    assert np.median(d) < 0.004  # m (measured 1.5 mm); relief ±4 cm, 1.4 m slab at 2.2 m, GSD ≈ 7 mm
    assert "Col" in obj.data.color_attributes

    assert bpy.ops.pglab.uv_unwrap(texture_size=256, padding=2) == {'FINISHED'}
    obj = next(o for o in bpy.data.objects if o.get("pglab_surface") == "mesh")
    assert obj.data.uv_layers.active is not None and obj.data.uv_layers.active.name == "UVMap"
    assert abs(len(obj.data.polygons) - target) <= 0.05 * target
    assert np.abs(_obj_world_vertices(obj)[:, :] - SURF_ORIGIN).max() < 3.0  # still in place

    assert bpy.ops.pglab.texture(texture_size=256) == {'FINISHED'}
    mats = [m for m in obj.data.materials if m is not None]
    assert len(mats) == 1
    tex_nodes = [n for n in mats[0].node_tree.nodes if n.type == 'TEX_IMAGE']
    assert len(tex_nodes) == 1
    img = tex_nodes[0].image
    assert tuple(img.size) == (256, 256) and img.packed_file is not None
    # texel colour at face centroids vs the true surface texture
    me = obj.data
    me.calc_loop_triangles()
    nt = len(me.loop_triangles)
    loops = np.zeros(3 * nt, np.int32)
    me.loop_triangles.foreach_get("loops", loops)
    verts = np.zeros(3 * nt, np.int32)
    me.loop_triangles.foreach_get("vertices", verts)
    luv = np.zeros(2 * len(me.loops), np.float32)
    me.uv_layers.active.data.foreach_get("uv", luv)
    uvc = luv.reshape(-1, 2)[loops].reshape(-1, 3, 2).mean(axis=1)
    Vw = _obj_world_vertices(obj)
    Xc = Vw[verts.reshape(-1, 3)].mean(axis=1)
    px = np.zeros(256 * 256 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(256, 256, 4)  # row 0 = bottom (v = 0)
    col = np.clip((uvc[:, 0] * 256).astype(int), 0, 255)
    row = np.clip((uvc[:, 1] * 256).astype(int), 0, 255)
    baked = px[row, col, :3]
    abc = surf.local(Xc)
    inside = surf.inside(abc[:, 0], abc[:, 1]) & (abc[:, 0] > 0.05) & (abc[:, 0] < 0.95) & \
        (abc[:, 1] > 0.05) & (abc[:, 1] < 1.35)
    truth = surf.texture(abc[inside, 0], abc[inside, 1])
    err = np.abs(baked[inside] - truth)
    print(f"texture: median |baked − true| {np.median(err):.4f} of full scale")
    assert np.median(err) < 0.085  # of full scale (measured 0.068); photos ~7 mm/px, texels ~5 mm

    # a FRONT ortho of the textured mesh at 1 cm matches the true texture (Cycles, white world)
    _select_only(obj)
    out = tmp_path / "front"
    assert bpy.ops.pglab.render_ortho(plane='FRONT', gsd=0.01, samples=4, filepath=str(out),
                                      keep_camera=False) == {'FINISHED'}
    a = _read_png(out.with_suffix(".png"))
    wf = [float(v) for v in out.with_suffix(".pgw").read_text().split()]
    # the slab is 1.0 × 1.4 m; Poisson overshoots the border by a few cm
    assert 100 <= a.shape[1] <= 112 and 140 <= a.shape[0] <= 152
    rr, cc = np.mgrid[0:a.shape[0], 0:a.shape[1]]
    X = wf[4] + cc * wf[0]
    Z = wf[5] + rr * wf[3]
    aa, bb = X - SURF_ORIGIN[0], Z - SURF_ORIGIN[2]  # FRONT: a = X, b = Z
    ok = (a[..., 3] == 255) & (aa > 0.1) & (aa < 0.9) & (bb > 0.1) & (bb < 1.3)
    true_rgb = surf.texture(aa[ok], bb[ok]) * 255.0
    err = np.abs(a[..., :3][ok].astype(float) - true_rgb)
    print(f"ortho: median |rendered − true| {np.median(err):.2f} levels over {ok.sum()} px")
    assert ok.sum() > 5000 and np.median(err) < 27.0  # 8-bit levels (measured 22.5)

    # exports: OBJ with world coordinates + texture; glTF; report skipped without a result
    out_obj = tmp_path / "model.obj"
    assert bpy.ops.pglab.export_model(filepath=str(out_obj), format='OBJ', coordinates='WORLD') == {'FINISHED'}
    text = out_obj.read_text()
    v = np.array([[float(t) for t in line.split()[1:4]] for line in text.splitlines() if line.startswith("v ")])
    assert len(v) == len(obj.data.vertices)
    assert np.abs(np.sort(v, axis=0) - np.sort(Vw, axis=0)).max() < 2e-6 + 1e-6
    assert "map_Kd" in (tmp_path / "model.mtl").read_text()
    tex_files = [p for p in tmp_path.iterdir() if p.suffix == ".png" and p.stem != "front"]
    assert len(tex_files) == 1
    side = json.loads((tmp_path / "model.obj.json").read_text())
    assert side["coordinates"] == "WORLD" and side["scene_origin"] == [float(x) for x in
                                                                      _scene_origin()]
    assert bpy.ops.pglab.export_model(filepath=str(tmp_path / "model.glb"), format='GLTF') == {'FINISHED'}
    assert (tmp_path / "model.glb").stat().st_size > 256 * 256  # embedded texture
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".pglab_export_")]
    # nothing left behind by the exporters / images restored
    assert img.packed_file is not None and img.filepath_raw == ""


def _scene_origin():
    from addon.scene_origin import get_origin
    return get_origin(bpy.context.scene)


def test_build_mesh_without_photos_fails_cleanly(blender, relief_project, tmp_path):
    import shutil
    folder = tmp_path / "nophotos"
    shutil.copytree(relief_project["folder"], folder, ignore=shutil.ignore_patterns("images"))
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    before = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections))
    with pytest.raises(RuntimeError, match="No photo found"):
        bpy.ops.pglab.build_mesh(target_faces=1000)
    with pytest.raises(RuntimeError, match="mesh object active"):
        bpy.ops.pglab.uv_unwrap()
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections)) == before


def test_build_mesh_job_cancels_through_progress(blender, relief_project):
    """The job the modal operator runs in its worker raises Cancelled when the progress
    callback says stop (what Esc does), before any Blender data is made."""
    from engine.errors import Cancelled
    from addon.ops_surface import PGLAB_OT_build_mesh
    assert bpy.ops.pglab.import_project(directory=str(relief_project["folder"])) == {'FINISHED'}
    n_meshes = len(bpy.data.meshes)

    class Op:  # the operator's properties, without an operator instance (panel settings)
        use_scene_settings = True
        _KEYS = PGLAB_OT_build_mesh._KEYS
    op = Op()
    bpy.context.scene.pglab_surface.max_image_size = 320
    job = PGLAB_OT_build_mesh.prepare(op, bpy.context)
    with pytest.raises(Cancelled):
        job(lambda f, m: False)
    assert len(bpy.data.meshes) == n_meshes


@pytest.mark.slow
def test_headless_pipeline_script(blender, relief_project, tmp_path):
    """blend_samples/headless_pipeline.py (run as a script) through addon.api: orient (bundle) →
    mesh → texture → FRONT ortho → OBJ/GLB + report → .blend, then the .blend reopens here with
    the textured mesh."""
    out = tmp_path / "out"
    proc = run_script(
        "blend_samples/headless_pipeline.py",
        "--project", relief_project["folder"], "--out", out, "--orient", "bundle",
        "--target-faces", "1500", "--octree-depth", "6", "--voxel-size", "0.01", "--max-image-size", "320",
        "--texture-size", "128", "--planes", "FRONT", "--gsd", "0.02", "--samples", "1")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = json.loads((out / "pipeline.json").read_text())
    st = s["steps"]
    assert st["orient_bundle"]["sigma0"] == pytest.approx(1.0, abs=0.35)  # noise 0.2 px, σ 0.2 px
    assert max(st["orient_bundle"]["check_rmse"]) < 0.003  # m
    assert abs(s["faces"] - 1500) <= 75
    assert 50 <= st["orthos"]["FRONT"]["width_px"] <= 56
    for name in ("model.obj", "model.mtl", "model.glb", "model.obj.json", "model.glb.json", "model_adjustment.json",
                 "model_adjustment.html", "ortho_FRONT.png", "ortho_FRONT.pgw", "ortho_FRONT.json",
                 "project.blend", "pipeline.json"):
        assert (out / name).is_file(), name
    rep = json.loads((out / "model_adjustment.json").read_text())
    assert rep["result"]["sigma0"] == pytest.approx(st["orient_bundle"]["sigma0"])
    # reopen the .blend: textured mesh, ortho camera, project and result survive
    from addon import api
    api.open(out / "project.blend")
    meshes = api.mesh_objects()
    assert len(meshes) == 1 and meshes[0].data.uv_layers and meshes[0].data.materials[0] is not None
    img = next(n.image for n in meshes[0].data.materials[0].node_tree.nodes if n.type == 'TEX_IMAGE')
    assert tuple(img.size) == (128, 128) and img.packed_file is not None
    assert api.result()["sigma0"] == pytest.approx(st["orient_bundle"]["sigma0"])
    assert any(o.get("pglab_ortho") for o in bpy.data.objects)


def test_api_errors_are_operator_errors(blender, tmp_path):
    from addon import api
    with pytest.raises(api.OperatorError, match="project folder does not exist"):
        api.import_project(tmp_path / "missing")
    with pytest.raises(api.OperatorError, match="no single PGLab mesh"):
        api.uv_unwrap()


def test_headless_pipeline_help_runs_as_plain_python():
    import subprocess
    proc = subprocess.run([sys.executable, str(ROOT / "blend_samples" / "headless_pipeline.py"), "--help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "--project" in proc.stdout


def test_sub_panels_order(blender):
    from addon import ui
    panels = (ui.PGLAB_PT_images, ui.PGLAB_PT_control, ui.PGLAB_PT_orient, ui.PGLAB_PT_inspect,
              ui.PGLAB_PT_surface, ui.PGLAB_PT_ortho, ui.PGLAB_PT_export)
    got = {p.bl_label: (p.bl_parent_id, p.bl_order) for p in panels}
    assert got == {"1 Images": ("PGLAB_PT_main", 10), "2 Control": ("PGLAB_PT_main", 20),
                   "3 Orient": ("PGLAB_PT_main", 30), "4 Inspect": ("PGLAB_PT_main", 40),
                   "5 Surface": ("PGLAB_PT_main", 50), "6 Ortho": ("PGLAB_PT_main", 60),
                   "7 Export": ("PGLAB_PT_main", 70)}
    assert all(p.is_registered and p.bl_category == "PGLab" for p in panels)


def textured_mesh(vertices, faces, centre=(0.0, 0.0, 0.0)):
    """A "PGLab Mesh" object with a UV map and a PGLab texture (material + image), as
    pglab.texture leaves it."""
    from addon.ops_inspect import mesh_from_arrays
    from addon.ops_surface import _link_surface
    me = mesh_from_arrays("PGLab Mesh", vertices, faces=faces)
    me.uv_layers.new(name="UVMap")
    mat = bpy.data.materials.new("PGLab Mesh Texture")
    mat["pglab_texture"] = True
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = bpy.data.images.new("PGLab Mesh Texture", 8, 8)
    node.image["pglab_texture"] = "{}"
    me.materials.append(mat)
    return _link_surface(bpy.context, "mesh", "PGLab Mesh", me, centre)


def test_replacing_a_textured_mesh_leaves_no_orphans(blender):
    """A new PGLab Mesh replaces the old one together with its PGLab texture material/image."""
    from addon.ops_inspect import mesh_from_arrays
    from addon.ops_surface import _link_surface
    textured_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    counts = (len(bpy.data.meshes), len(bpy.data.materials), len(bpy.data.images), len(bpy.data.objects))
    me2 = mesh_from_arrays("m2", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]])
    obj = _link_surface(bpy.context, "mesh", "PGLab Mesh", me2, (0, 0, 0))
    assert obj.name == "PGLab Mesh" and obj.data == me2
    assert (len(bpy.data.meshes), len(bpy.data.materials), len(bpy.data.images), len(bpy.data.objects)) == \
        (counts[0], counts[1] - 1, counts[2] - 1, counts[3])
