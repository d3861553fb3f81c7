"""The one guarded runner (addon/guard.py): for every operator a failure injected after it has
started changing the scene — the engine or an add-on step raising once the first Blender data
exist — leaves the scene exactly as before (every PGLab property group value, every data block
name, every object's transform / visibility / data / collections / custom keys, the mesh
materials, the render resolution, the selection), reports ``{'ERROR'}`` with the exception's
type for unexpected errors (the traceback on the console) and returns ``{'CANCELLED'}``.
``Cancelled`` is a warning with the scene unchanged.

The scene of every case: a synthetic survey block (12 targets, 3 photos, bundle-adjusted) with
its rays drawn, a user's cube (selected, active, moved) and a small PGLab mesh with a UV map and
a PGLab texture.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import _exif_jpeg, _photos, _synthetic, write_project  # noqa: E402
from test_addon_jobs import ui_session  # noqa: E402,F401  (a fixture)
from test_addon_surface import textured_mesh  # noqa: E402

KINDS = ("objects", "collections", "cameras", "lights", "meshes", "materials", "node_groups", "textures",
         "images", "worlds")
INJECTED = "MemoryError: injected failure"


# ------------------------------------------------------------------------ scene state
def _value(v):
    if isinstance(v, float):
        return repr(v)  # NaN compares equal as text
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if hasattr(v, "to_list"):
        return v.to_list()
    return v


def _group(g) -> dict:
    """Every property (read-only views too) and custom key of a property group, recursively."""
    out = {}
    for p in g.bl_rna.properties:
        k = p.identifier
        if k == "rna_type":
            continue
        v = getattr(g, k)
        if p.type == 'POINTER':
            out[k] = _group(v) if isinstance(v, bpy.types.PropertyGroup) else v
        elif p.type == 'COLLECTION':
            out[k] = [_group(item) for item in v]
        elif getattr(p, "array_length", 0):
            out[k] = tuple(_value(x) for x in v)
        else:
            out[k] = _value(v)
    registered = {p.identifier for p in g.bl_rna.properties}
    for k in g.keys():
        if k not in registered:
            out["key:" + k] = _value(g[k])
    return out


def _mesh_state(me) -> tuple:
    """Counts and the vertex coordinates (float32, as stored) of a mesh."""
    co = np.zeros(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    return len(me.vertices), len(me.edges), len(me.polygons), co.tobytes()


def _scene_state() -> dict:
    """The scene fingerprint: every PGLab property group value (the project, its path and
    origin, the result), the data block names, every object's matrix / visibility / data /
    collections / custom keys, the meshes, the cameras' data, render settings, the selection."""
    scene = bpy.context.scene
    groups = {k: _group(getattr(scene, k)) for k in ("pglab", "pglab_surface", "pglab_ortho", "pglab_export")}
    groups["pglab"].pop("status")  # the report line of the last operation
    vl = bpy.context.view_layer
    return {
        "groups": groups,
        "data": {k: sorted(x.name for x in getattr(bpy.data, k)) for k in KINDS},
        "objects": {o.name: (tuple(tuple(r) for r in o.matrix_world), o.hide_viewport, o.hide_render,
                             o.data.name if o.data is not None else None, sorted(c.name for c in o.users_collection),
                             {k: repr(_value(o[k])) for k in o.keys()}) for o in bpy.data.objects},
        "materials": {m.name: [s.name if s else None for s in m.materials] for m in bpy.data.meshes},
        "meshes": {m.name: _mesh_state(m) for m in bpy.data.meshes},
        "cameras": {c.name: (c.lens, c.shift_x, c.shift_y, [b.image.name for b in c.background_images if b.image])
                    for c in bpy.data.cameras},
        "scene": (scene.camera.name if scene.camera else None, scene.world.name if scene.world else None,
                  scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage,
                  scene.render.engine),
        "selection": (sorted(o.name for o in vl.objects if o.select_get()),
                      vl.objects.active.name if vl.objects.active else None),
    }


def _diff(a, b, path=""):
    """The first place where two nested states differ (for the assertion message)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if a.get(k, "<missing>") != b.get(k, "<missing>"):
                return _diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}/{k}")
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for k, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return _diff(x, y, f"{path}[{k}]")
    return f"{path}: {a!r} != {b!r}"


def _assert_same(after, before):
    assert after == before, _diff(after, before)


# ------------------------------------------------------------------------ fixtures
@pytest.fixture
def scene(blender, tmp_path):
    """The scene of every case (module docstring); returns the photo paths."""
    from addon.scene_project import store_project
    p, truth = _synthetic(noise_px=0.2)
    paths = _photos(tmp_path / "photos", list(truth))
    store_project(bpy.context.scene, p, filepaths=paths)
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    textured_mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.2]], [[0, 1, 2], [0, 2, 3]], (0.5, 0.5, 0.0))
    assert bpy.ops.pglab.show_rays() == {'FINISHED'}
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(1.0, 2.0, 3.0))
    cube = bpy.context.active_object
    cube.name = "User Cube"
    assert bpy.context.view_layer.objects.active == cube and cube.select_get()
    return paths


def _fail_once_after(monkeypatch, owner, name, exc=MemoryError("injected failure")):
    """``owner.name`` runs as before, then raises ``exc`` — the first time only (the rebuild of
    the project objects after the failure calls it again)."""
    real = getattr(owner, name)
    calls = []

    def wrapper(*args, **kwargs):
        out = real(*args, **kwargs)
        calls.append(name)
        if len(calls) == 1:
            raise exc
        return out

    monkeypatch.setattr(owner, name, wrapper)
    return calls


def _raise(exc):
    def fail(*args, **kwargs):
        raise exc
    return fail


# ------------------------------------------------------------------------ cases
def _import_project(tmp, mp):
    import addon.scene_project as sp
    folder = write_project(tmp / "other_project")
    _fail_once_after(mp, sp, "update_objects")
    return lambda: bpy.ops.pglab.import_project(directory=str(folder))


def _export_project(tmp, mp):
    import engine.io.project_csv as pc
    mp.setattr(pc, "write_project", _raise(MemoryError("injected failure")))
    return lambda: bpy.ops.pglab.export_project(directory=str(tmp / "out"))


def _clear(tmp, mp):
    import addon.scene_project as sp
    _fail_once_after(mp, sp, "clear_objects")  # the objects are gone, then the failure
    return lambda: bpy.ops.pglab.clear()


def _import_images(tmp, mp):
    import addon.scene_project as sp
    folder = tmp / "more_photos"
    folder.mkdir()
    _exif_jpeg(folder / "NEW_1.jpg")
    _fail_once_after(mp, sp, "update_objects")
    return lambda: bpy.ops.pglab.import_images(directory=str(folder))


def _import_control_points(tmp, mp):
    import addon.scene_project as sp
    f = tmp / "gcp.csv"
    f.write_text("Z1,4213001.0,3182002.0,251.0\nG01,4213002.0,3182003.0,252.0\n")
    _fail_once_after(mp, sp, "update_objects")
    return lambda: bpy.ops.pglab.import_control_points(filepath=str(f))


def _import_observations(tmp, mp):
    import addon.scene_project as sp
    f = tmp / "observations.csv"
    f.write_text("image,point,x,y,sx,sy\nIMG_1,G01,101.5,202.25,0.5,0.5\n")
    _fail_once_after(mp, sp, "update_objects")
    return lambda: bpy.ops.pglab.import_observations(filepath=str(f))


def _measure_point(tmp, mp):
    import addon.scene_project as sp
    _fail_once_after(mp, sp, "update_objects")
    return lambda: bpy.ops.pglab.measure_point(image="IMG_1", u=100.0, v=80.0, method="none", predict=False)


def _orient(tmp, mp):
    import addon.scene_project as sp
    _fail_once_after(mp, sp, "update_objects")  # the cameras have moved, then the failure
    return lambda: bpy.ops.pglab.orient(method="resection")


def _inspect(idname):
    def case(tmp, mp):
        import addon.ops_inspect as oi
        _fail_once_after(mp, oi, "replace_tagged_object")  # the mesh object is linked, then the failure
        return lambda: getattr(bpy.ops.pglab, idname)()
    return case


def _clear_inspect(tmp, mp):
    import addon.ops_inspect as oi
    _fail_once_after(mp, oi, "remove_later")  # the rays are taken out of the scene, then the failure
    return lambda: bpy.ops.pglab.clear_inspect()


def _build_mesh(tmp, mp):
    import engine.workflows.surface as ws

    def fake_build_surface(project, options, progress=None, photos=None, stages=()):
        V = np.array([[4213010.0, 3182030.0, 250.0], [4213011.0, 3182030.0, 250.0], [4213010.0, 3182031.0, 250.5]])
        mesh = SimpleNamespace(vertices=V, faces=np.array([[0, 1, 2]]), vertex_colors=None,
                               to_dict=_raise(MemoryError("injected failure")))
        return SimpleNamespace(dense=SimpleNamespace(cloud=None, pairs=[]), mesh=mesh)

    mp.setattr(ws, "build_surface", fake_build_surface)
    return lambda: bpy.ops.pglab.build_mesh(target_faces=1000)


def _activate(name):
    from addon.api import select
    select([bpy.data.objects[name]])


def _uv_unwrap(tmp, mp):
    import addon.ops_surface as S
    _activate("PGLab Mesh")
    mp.setattr(S, "json_text", _raise(MemoryError("injected failure")))  # after the atlas mesh is made
    return lambda: bpy.ops.pglab.uv_unwrap(texture_size=64)


def _uv_unwrap_late(tmp, mp):
    import addon.ops_surface as S
    _activate("PGLab Mesh")
    _fail_once_after(mp, S, "remove_later")  # the object holds the atlas mesh, then the failure
    return lambda: bpy.ops.pglab.uv_unwrap(texture_size=64)


def _texture(late):
    def case(tmp, mp):
        import addon.ops_surface as S
        import engine.workflows.surface as ws

        def fake_texture_stage(mesh, project, photos, options, progress=None, image_ids=None):
            return SimpleNamespace(texture=np.zeros((8, 8, 3), np.uint8), to_dict=lambda: {"size": 8},
                                   coverage=np.ones((8, 8)), face_view=np.zeros(2, int), view_ids=["IMG_1"])

        mp.setattr(ws, "texture_stage", fake_texture_stage)
        _activate("PGLab Mesh")
        if late:  # the new material is on the mesh, the old one is going, then the failure
            _fail_once_after(mp, S, "remove_later")
        else:  # the image exists, then the failure
            mp.setattr(S, "json_text", _raise(MemoryError("injected failure")))
        return lambda: bpy.ops.pglab.texture(texture_size=8)
    return case


def _render_ortho(tmp, mp):
    import addon.ops_render as R
    mp.setattr(R.OrthoRender, "write", _raise(MemoryError("injected failure")))  # rendered, camera made
    return lambda: bpy.ops.pglab.render_ortho(plane='TOP', gsd=0.2, samples=1, filepath=str(tmp / "ortho"))


def _export_model(tmp, mp):
    import addon.ops_export as E
    _fail_once_after(mp, E, "export_model")  # the files are written, the selection changed, then the failure
    return lambda: bpy.ops.pglab.export_model(filepath=str(tmp / "model.obj"), selected_only=True)


def _pack_photos(tmp, mp):
    import addon.photo_links as pl
    _fail_once_after(mp, pl, "_pack")  # the first photo is packed, then the failure
    return lambda: bpy.ops.pglab.pack_photos()


def _auto_masks(*_args):
    bpy.context.scene.pglab.settings.mask_mode = "auto"  # the photos have no mask files


def _preview_mask(tmp, mp):
    import addon.ops_masks as M
    _auto_masks()
    _fail_once_after(mp, M, "_show")  # the mask image is made and packed, then the failure
    return lambda: bpy.ops.pglab.preview_mask(image="IMG_1")


def _export_report(tmp, mp):
    import engine.report.html as html
    mp.setattr(html, "write_html_report", _raise(MemoryError("injected failure")))
    return lambda: bpy.ops.pglab.export_report(filepath=str(tmp / "report"))


def _with_scale_bar():
    assert bpy.ops.pglab.add_scale_bar(point_a="G01", point_b="G02", distance=10.0, sigma=0.001) == {'FINISHED'}


def _with_measurement():
    item = bpy.context.scene.pglab.measurements.add()
    item.point1, item.point2, item.distance_repr, item.scaled = "G01", "G02", "10.0", True


def _with_local_frame():
    assert bpy.ops.pglab.set_local_frame(origin="G01", x_point="G02", plane_point="G03") == {'FINISHED'}


def _project_case(idname, setup=None, **props):
    """An operator that stores the project: the objects are rebuilt, then the failure."""
    def case(tmp, mp):
        import addon.scene_project as sp
        if setup is not None:
            setup()
        _fail_once_after(mp, sp, "update_objects")
        return lambda: getattr(bpy.ops.pglab, idname)(**props)
    return case


def _local_frame_case(setup=None, idname="set_local_frame", **props):
    def case(tmp, mp):
        import addon.ops_frame as F
        if setup is not None:
            setup()
        _fail_once_after(mp, F, "_move_objects")  # project stored, origin changed, objects moved
        return lambda: getattr(bpy.ops.pglab, idname)(**props)
    return case


def _measure_distance(tmp, mp):
    import addon.ops_scale as S
    mp.setattr(S, "_distance_with_sigma", lambda result, a, b: (10.0, 0.001))
    _fail_once_after(mp, S, "length_text")  # the measurement is in the list, then the failure
    return lambda: bpy.ops.pglab.measure_distance(point_a="G01", point_b="G02")


def _remove_measurement(tmp, mp):
    import addon.ops_scale as S
    _with_measurement()
    _fail_once_after(mp, S, "_clamp_active")
    return lambda: bpy.ops.pglab.remove_measurement(index=0)


def _section_plan(tmp):
    """The horizontal section of the User Cube (world Z of its middle) into ``tmp/plan``."""
    from addon import scene_origin
    z = float(scene_origin.get_origin(bpy.context.scene)[2]) + 3.0
    return lambda: bpy.ops.pglab.section(mesh="User Cube", plane="horizontal", height=z, out=str(tmp / "plan"))


def _section(tmp, mp):
    import addon.ops_section as S
    _fail_once_after(mp, S, "link_section")  # files written, the curve object linked, then the failure
    return _section_plan(tmp)


def _development(tmp):
    """A development of the cylinder of axis G01 → G02, radius 1 m, on the cylinder at 0.2 m cells."""
    return lambda: bpy.ops.pglab.render_development(axis_a="G01", axis_b="G02", radius=1.0, gsd=0.2,
                                                    use_mesh=False, out=str(tmp / "dev.png"))


def _render_development(tmp, mp):
    import addon.ops_development as D
    _fail_once_after(mp, D, "show_on_plane")  # files written, the image loaded, the plane made, then the failure
    return _development(tmp)


CASES = {
    "import_project": _import_project, "export_project": _export_project, "clear": _clear,
    "import_images": _import_images, "pack_photos": _pack_photos, "import_control_points": _import_control_points,
    "import_observations": _import_observations, "measure_point": _measure_point, "orient": _orient,
    "show_rays": _inspect("show_rays"), "show_residuals": _inspect("show_residuals"),
    "show_ellipsoids": _inspect("show_ellipsoids"), "show_sparse_cloud": _inspect("show_sparse_cloud"),
    "clear_inspect": _clear_inspect, "build_mesh": _build_mesh, "uv_unwrap": _uv_unwrap,
    "uv_unwrap_late": _uv_unwrap_late, "texture": _texture(False), "texture_late": _texture(True),
    "render_ortho": _render_ortho,
    "export_model": _export_model, "export_report": _export_report,
    "edit_camera": _project_case("edit_camera", camera="cam", f_px=2600.0, k1=0.01, calibrate="f,k1"),
    "add_scale_bar": _project_case("add_scale_bar", point_a="G01", point_b="G02", distance=10.0),
    "remove_scale_bar": _project_case("remove_scale_bar", _with_scale_bar, index=0),
    "set_local_frame": _local_frame_case(origin="G01", x_point="G02", plane_point="G03"),
    "set_local_frame_levelled": _local_frame_case(mode="vertical_edge", origin="G01", x_point="G02",
                                                  edge_bottom="G03", edge_top="G04"),
    "undo_local_frame": _local_frame_case(_with_local_frame, "undo_local_frame"),
    "measure_distance": _measure_distance, "remove_measurement": _remove_measurement,
    "section": _section, "render_development": _render_development, "preview_mask": _preview_mask,
}


def test_every_operator_has_a_case():
    import addon
    ops = {c.bl_idname.split(".")[1] for c in addon.CLASSES if issubclass(c, bpy.types.Operator)}
    assert ops <= set(CASES)


@pytest.mark.parametrize("name", list(CASES))
def test_failure_after_the_operator_started_leaves_the_scene_unchanged(scene, tmp_path, monkeypatch, capsys, name):
    call = CASES[name](tmp_path, monkeypatch)
    capsys.readouterr()
    before = _scene_state()
    with pytest.raises(RuntimeError, match=INJECTED):
        call()
    _assert_same(_scene_state(), before)
    assert bpy.context.scene.pglab.status == f"Failed: {INJECTED}"
    err = capsys.readouterr().err
    assert "Traceback" in err and "injected failure" in err


def test_engine_errors_are_reported_by_their_message_without_traceback(scene, tmp_path, capsys):
    folder = write_project(tmp_path / "bad")
    (folder / "cameras.csv").write_text((folder / "cameras.csv").read_text().replace("3500.0", "abc"))
    before = _scene_state()
    capsys.readouterr()
    with pytest.raises(RuntimeError, match=r"cameras\.csv:2: f: ") as info:
        bpy.ops.pglab.import_project(directory=str(folder))
    assert "InputError" not in str(info.value) and "Traceback" not in capsys.readouterr().err
    _assert_same(_scene_state(), before)
    with pytest.raises(RuntimeError, match="No photo: show one of the project's photos"):
        bpy.ops.pglab.measure_point(u=10.0, v=10.0)  # a UserError (a PglabError): its message only
    _assert_same(_scene_state(), before)


def test_cancelled_is_a_warning_and_changes_nothing(scene, monkeypatch):
    import engine.workflows.orient as wo
    import engine.workflows.surface as ws
    from engine.errors import Cancelled, PglabError
    assert issubclass(Cancelled, PglabError)
    before = _scene_state()
    monkeypatch.setattr(wo, "orient_project", _raise(Cancelled("cancelled: iteration 4")))
    assert bpy.ops.pglab.orient(method="bundle") == {'CANCELLED'}
    assert bpy.context.scene.pglab.status == "Cancelled: Orient (iteration 4)"
    monkeypatch.setattr(ws, "build_surface", _raise(Cancelled("cancelled: dense matching")))
    assert bpy.ops.pglab.build_mesh() == {'CANCELLED'}
    assert bpy.context.scene.pglab.status == "Cancelled: Build Mesh (dense matching)"
    _assert_same(_scene_state(), before)


def test_snapshot_restores_every_property_group_value(scene):
    """The snapshot of the guard round-trips every writable value (collections, nested groups,
    custom keys) of the scene's PGLab groups."""
    from addon.guard import SceneSnapshot
    snap = SceneSnapshot(bpy.context)
    before = _scene_state()
    pg = bpy.context.scene.pglab
    pg.points["G01"].xyz_repr = "1.0 2.0 3.0"
    pg.observations.remove(0)
    pg.settings.robust = pg.settings.bl_rna.properties["robust"].enum_items[-1].identifier
    pg["pglab_predictions"] = "{}"
    bpy.context.scene.pglab_ortho.box_min = (5.0, 6.0, 7.0)
    bpy.context.scene.pglab_surface.profile = "draft"  # its update callback changes the sizes too
    bpy.data.objects["User Cube"].location.x += 1.0
    bpy.data.objects["User Cube"].hide_render = True
    bpy.data.objects["IMG_1"]["pglab_oriented"] = False
    assert snap.changed_groups() == ["pglab", "pglab_surface", "pglab_ortho"]
    snap.restore()
    assert snap.changed_groups() == []
    _assert_same(_scene_state(), before)
    assert math.isclose(bpy.data.objects["User Cube"].location.x, 1.0)


# ------------------------------------------------------------------------ engine failures
# Every operator, with the engine call it makes raising a plain RuntimeError, a PglabError and
# a MemoryError (once: the restore may call it again): the scene fingerprint is unchanged, the
# report is the PglabError's message or ``<Type>: <message>`` (with the traceback on the
# console).  "late" cases fail after the operator has changed the scene; clear and
# clear_inspect make no engine call: an add-on step of theirs fails instead.
def _patch_once(mp, dotted: str, exc):
    import importlib
    mod_name, _, attr = dotted.rpartition(".")
    owner = importlib.import_module(mod_name)
    real = getattr(owner, attr)
    calls = []

    def once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise exc
        return real(*args, **kwargs)

    mp.setattr(owner, attr, once)
    return calls


def _other_project(tmp):
    return write_project(tmp / "other_project")


def _gcp_file(tmp):
    f = tmp / "gcp.csv"
    f.write_text("Z1,4213001.0,3182002.0,251.0\nG01,4213002.0,3182003.0,252.0\n")
    return f


def _obs_file(tmp):
    f = tmp / "observations.csv"
    f.write_text("image,point,x,y,sx,sy\nIMG_1,G01,101.5,202.25,0.5,0.5\n")
    return f


def _new_photo_folder(tmp):
    folder = tmp / "more_photos"
    folder.mkdir()
    _exif_jpeg(folder / "NEW_1.jpg")
    return folder


def _fake_surface(project, options, progress=None, photos=None, stages=()):
    V = np.array([[4213010.0, 3182030.0, 250.0], [4213011.0, 3182030.0, 250.0], [4213010.0, 3182031.0, 250.5]])
    mesh = SimpleNamespace(vertices=V, faces=np.array([[0, 1, 2]]), vertex_colors=None, to_dict=lambda: {"faces": 1})
    return SimpleNamespace(dense=SimpleNamespace(cloud=None, pairs=[]), mesh=mesh)


def _fake_texture(mesh, project, photos, options, progress=None, image_ids=None):
    return SimpleNamespace(texture=np.zeros((8, 8, 3), np.uint8), to_dict=lambda: {"size": 8},
                           coverage=np.ones((8, 8)), face_view=np.zeros(2, int), view_ids=["IMG_1"])


def _on_mesh(t, mp, fake=None):
    _activate("PGLab Mesh")
    if fake is not None:
        mp.setattr("engine.workflows.surface.texture_stage", fake)


#: case → (the call patched, the operator call of tmp, optional setup of tmp and monkeypatch)
ENGINE_CASES = {
    "import_project": ("engine.io.project_csv.read_project",
                       lambda t: lambda: bpy.ops.pglab.import_project(directory=str(_other_project(t))), None),
    "import_project_late": ("engine.geometry.blender_frame.blender_matrix_world",  # after clear + store
                            lambda t: lambda: bpy.ops.pglab.import_project(directory=str(_other_project(t))), None),
    "export_project": ("engine.io.project_csv.write_project",
                       lambda t: lambda: bpy.ops.pglab.export_project(directory=str(t / "out")), None),
    "clear": ("addon.scene_project.clear_result", lambda t: lambda: bpy.ops.pglab.clear(), None),
    "import_images": ("engine.io.exif.images_from_exif",
                      lambda t: lambda: bpy.ops.pglab.import_images(directory=str(_new_photo_folder(t))), None),
    "import_images_late": ("engine.geometry.blender_frame.blender_matrix_world",
                           lambda t: lambda: bpy.ops.pglab.import_images(directory=str(_new_photo_folder(t))), None),
    "pack_photos": ("engine.workflows.photos.photo_path", lambda t: lambda: bpy.ops.pglab.pack_photos(), None),
    "import_control_points": ("engine.io.control.read_control_file",
                              lambda t: lambda: bpy.ops.pglab.import_control_points(filepath=str(_gcp_file(t))), None),
    "import_control_points_late": ("engine.geometry.blender_frame.world_to_blender",
                                   lambda t: lambda: bpy.ops.pglab.import_control_points(filepath=str(_gcp_file(t))),
                                   None),
    "import_observations": ("engine.io.control.merge_measurements",
                            lambda t: lambda: bpy.ops.pglab.import_observations(filepath=str(_obs_file(t))), None),
    "measure_point": ("engine.measurement.manual.add_manual_measurement",
                      lambda t: lambda: bpy.ops.pglab.measure_point(image="IMG_1", u=100.0, v=80.0, method="none",
                                                                    predict=False), None),
    "measure_point_late": ("engine.geometry.blender_frame.blender_matrix_world",
                           lambda t: lambda: bpy.ops.pglab.measure_point(image="IMG_1", u=100.0, v=80.0, method="none",
                                                                         predict=False), None),
    "orient": ("engine.workflows.orient.orient_project", lambda t: lambda: bpy.ops.pglab.orient(method="bundle"), None),
    "orient_finish": ("engine.geometry.blender_frame.blender_matrix_world",
                      lambda t: lambda: bpy.ops.pglab.orient(method="resection"), None),
    "show_rays": ("engine.workflows.inspect.ray_geometry", lambda t: lambda: bpy.ops.pglab.show_rays(), None),
    "show_residuals": ("engine.workflows.inspect.point_residual_vectors",  # the image residuals are drawn
                       lambda t: lambda: bpy.ops.pglab.show_residuals(), None),
    "show_ellipsoids": ("engine.workflows.inspect.error_ellipsoids",
                        lambda t: lambda: bpy.ops.pglab.show_ellipsoids(), None),
    "show_sparse_cloud": ("engine.workflows.inspect.sparse_cloud",
                          lambda t: lambda: bpy.ops.pglab.show_sparse_cloud(), None),
    "clear_inspect": ("addon.ops_inspect.remove_later", lambda t: lambda: bpy.ops.pglab.clear_inspect(), None),
    "build_mesh": ("engine.workflows.surface.build_surface",
                   lambda t: lambda: bpy.ops.pglab.build_mesh(target_faces=1000), None),
    "build_mesh_finish": ("engine.io.jsonio.dumps",  # the mesh object is linked, then its stats fail
                          lambda t: lambda: bpy.ops.pglab.build_mesh(target_faces=1000),
                          lambda t, mp: mp.setattr("engine.workflows.surface.build_surface", _fake_surface)),
    "uv_unwrap": ("engine.workflows.surface.uv_stage", lambda t: lambda: bpy.ops.pglab.uv_unwrap(texture_size=64),
                  _on_mesh),
    "texture": ("engine.workflows.surface.texture_stage", lambda t: lambda: bpy.ops.pglab.texture(texture_size=8),
                _on_mesh),
    "texture_finish": ("engine.io.jsonio.dumps", lambda t: lambda: bpy.ops.pglab.texture(texture_size=8),
                       lambda t, mp: _on_mesh(t, mp, _fake_texture)),
    "render_ortho": ("engine.io.raster.world_file_text",  # rendered, the camera made
                     lambda t: lambda: bpy.ops.pglab.render_ortho(plane='TOP', gsd=0.2, samples=1,
                                                                  filepath=str(t / "ortho")), None),
    "export_model": ("engine.io.sidecar.write_origin_sidecar",  # the model written, the selection changed
                     lambda t: lambda: bpy.ops.pglab.export_model(filepath=str(t / "model.obj"), selected_only=False),
                     None),
    "export_report": ("engine.report.html.write_html_report",
                      lambda t: lambda: bpy.ops.pglab.export_report(filepath=str(t / "report")), None),
    "edit_camera": ("engine.geometry.blender_frame.blender_matrix_world",  # the camera stored, objects rebuilt
                    lambda t: lambda: bpy.ops.pglab.edit_camera(camera="cam", focal_unit='MM', focal_mm=24.0,
                                                                 sensor_width_mm=36.0), None),
    "add_scale_bar": ("engine.geometry.blender_frame.blender_matrix_world",
                      lambda t: lambda: bpy.ops.pglab.add_scale_bar(point_a="G01", point_b="G02", distance=10.0),
                      None),
    "remove_scale_bar": ("engine.geometry.blender_frame.blender_matrix_world",
                         lambda t: lambda: bpy.ops.pglab.remove_scale_bar(index=0), lambda t, mp: _with_scale_bar()),
    "set_local_frame": ("engine.measurement.project_frame.transform_project",
                        lambda t: lambda: bpy.ops.pglab.set_local_frame(origin="G01", x_point="G02",
                                                                         plane_point="G03"), None),
    "set_local_frame_late": ("engine.geometry.blender_frame.blender_matrix_world",  # the origin has moved
                             lambda t: lambda: bpy.ops.pglab.set_local_frame(mode="camera_up", origin="G01",
                                                                              x_point="G02"), None),
    "undo_local_frame": ("engine.measurement.project_frame.transform_project",
                         lambda t: lambda: bpy.ops.pglab.undo_local_frame(), lambda t, mp: _with_local_frame()),
    "measure_distance": ("addon.ops_scale._distance_with_sigma",
                         lambda t: lambda: bpy.ops.pglab.measure_distance(point_a="G01", point_b="G02"), None),
    "remove_measurement": ("addon.ops_scale._clamp_active",
                           lambda t: lambda: bpy.ops.pglab.remove_measurement(index=0),
                           lambda t, mp: _with_measurement()),
    "section": ("engine.surface.section.section_2d", _section_plan, None),
    "section_late": ("addon.ops_export._scaled", _section_plan, None),  # the files are written
    "render_development": ("engine.ortho.development.development", _development, None),
    "render_development_late": ("engine.io.jsonio.write_json", _development, None),  # the image written
    "preview_mask": ("engine.surface.masks.auto_mask", lambda t: lambda: bpy.ops.pglab.preview_mask(image="IMG_1"),
                     _auto_masks),
    "preview_mask_late": ("addon.ops_masks._show",  # the mask image is made and packed
                          lambda t: lambda: bpy.ops.pglab.preview_mask(image="IMG_1"), _auto_masks),
}


def _exceptions():
    from engine.errors import DegenerateGeometryError
    return {"RuntimeError": (RuntimeError("injected failure"), "RuntimeError: injected failure"),
            "PglabError": (DegenerateGeometryError("injected failure"), "injected failure"),
            "MemoryError": (MemoryError("injected failure"), "MemoryError: injected failure")}


def test_every_operator_has_an_engine_failure_case():
    import addon
    ops = {c.bl_idname.split(".")[1] for c in addon.CLASSES if issubclass(c, bpy.types.Operator)}
    assert ops <= set(ENGINE_CASES)


@pytest.mark.parametrize("kind", ["RuntimeError", "PglabError", "MemoryError"])
@pytest.mark.parametrize("name", list(ENGINE_CASES))
def test_engine_failure_leaves_the_scene_unchanged(scene, tmp_path, monkeypatch, capsys, name, kind):
    target, make_call, setup = ENGINE_CASES[name]
    exc, line = _exceptions()[kind]
    if setup is not None:
        setup(tmp_path, monkeypatch)
    call = make_call(tmp_path)
    before = _scene_state()
    calls = _patch_once(monkeypatch, target, exc)
    capsys.readouterr()
    with pytest.raises(RuntimeError) as info:
        call()
    assert calls, f"{target} was not called"
    assert str(info.value).strip() == f"Error: {line}"
    _assert_same(_scene_state(), before)
    assert bpy.context.scene.pglab.status == f"Failed: {line}"
    assert ("Traceback" in capsys.readouterr().err) == (kind != "PglabError")


def _sync_render(tmp, mp):
    """The ortho render as a job whose Blender render runs at once (background mode)."""
    import addon.ops_render as R

    class SyncRender(R.RenderJob):
        def start(self):
            bpy.ops.render.render(write_still=False)
            self.done = True
            return self

    mp.setattr(R, "RenderJob", SyncRender)
    o = bpy.context.scene.pglab_ortho  # invoked from the panel: its settings
    o.plane, o.gsd, o.samples, o.filepath = 'TOP', 0.2, 1, str(tmp / "ortho")


def _job_classes():
    from addon.ops_orient import PGLAB_OT_orient
    from addon.ops_render import PGLAB_OT_render_ortho
    from addon.ops_surface import PGLAB_OT_build_mesh, PGLAB_OT_texture
    return {"orient": PGLAB_OT_orient, "build_mesh": PGLAB_OT_build_mesh, "texture": PGLAB_OT_texture,
            "render_ortho": PGLAB_OT_render_ortho}


#: job → (operator properties, the worker's engine call, the finish step's engine call, setup
#: before a finish failure (tmp, monkeypatch), setup for both); the ortho render's worker is
#: Blender's render job (its cancel: tests/test_addon_jobs.py)
MODAL_JOBS = {
    "orient": (dict(method="bundle"), "engine.workflows.orient.orient_project",
               "engine.geometry.blender_frame.blender_matrix_world", None, None),
    "build_mesh": (dict(target_faces=1000), "engine.workflows.surface.build_surface", "engine.io.jsonio.dumps",
                   lambda t, mp: mp.setattr("engine.workflows.surface.build_surface", _fake_surface), None),
    "texture": (dict(texture_size=8), "engine.workflows.surface.texture_stage", "engine.io.jsonio.dumps",
                lambda t, mp: mp.setattr("engine.workflows.surface.texture_stage", _fake_texture), _on_mesh),
    "render_ortho": (dict(), None, "engine.io.raster.world_file_text", None, _sync_render),
}


@pytest.mark.parametrize("kind", ["RuntimeError", "PglabError", "MemoryError"])
@pytest.mark.parametrize("job, step", [(j, s) for j in MODAL_JOBS for s in ("worker", "finish")
                                       if MODAL_JOBS[j][1 if s == "worker" else 2]])
def test_modal_job_failure_leaves_the_scene_unchanged(scene, ui_session, tmp_path, monkeypatch, capsys, job, step,
                                                      kind):
    """The job operators as modal jobs (worker thread, then finish on the main thread): the
    engine call of the worker (orient_project, build_surface, texture_stage) or of the finish
    step (the camera matrices, the mesh / texture statistics, the ortho's world file) raising
    leaves the scene as it was."""
    from test_addon_jobs import _drive, _plain
    props, worker, finish, fake, setup = MODAL_JOBS[job]
    exc, line = _exceptions()[kind]
    if setup is not None:
        setup(tmp_path, monkeypatch)
    if step == "finish" and fake is not None:
        fake(tmp_path, monkeypatch)
    before = _scene_state()
    calls = _patch_once(monkeypatch, worker if step == "worker" else finish, exc)
    ctx, _ = ui_session()
    op = _plain(_job_classes()[job], **props)
    assert op.runs_modal(ctx)
    capsys.readouterr()
    assert _drive(op, ctx) == {'CANCELLED'}
    assert calls and op.reports[-1] == ("ERROR", line)
    _assert_same(_scene_state(), before)
    assert ("Traceback" in capsys.readouterr().err) == (kind != "PglabError")
