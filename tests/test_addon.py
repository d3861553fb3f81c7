"""Blender add-on core tests (pip ``bpy`` 5.0.1, run in the pytest process itself).

``bpy`` can be imported only once per process (the Blender test modules share it) and each
test starts from ``bpy.ops.wm.read_factory_settings(use_empty=True)`` with the add-on
enabled.  Covered here: registration, the scene project storage (float64 through a .blend),
every core operator (import project / images / control points / observations, measure, orient
with resection, DLT, stepwise, SfM (mocked and real pycolmap on 3 Sceaux photos), bundle;
export project / COLMAP; clear), camera ``matrix_world`` against
``engine.geometry.blender_frame.blender_matrix_world`` of the engine's orientation, the panels, the
modal progress/cancel path, and failures that must leave the scene unchanged.  Real data (RC-30,
Sceaux) is used when ``../shared/data`` is present.  Undo itself needs a window (not
available with the background ``bpy`` module); every operator declares ``{'REGISTER', 'UNDO'}``.

How the add-on is found
-----------------------
``addon_utils.enable(name)`` does not search ``addon_utils.paths()`` itself: for a
non-extension module name it simply calls ``importlib.import_module(name)`` (Blender puts
the add-on folders on ``sys.path`` at startup; ``paths()`` is only used for listing add-ons
in the preferences).  With the repository root on ``sys.path`` the top-level package
``addon`` is therefore importable and ``addon_utils.enable("addon", default_set=True)``
registers it — no symlink or script-path tweak is needed.  ``read_factory_settings`` resets
the preferences and unregisters every add-on that the factory preferences do not list, which
gives each test a clean registration.
"""
from __future__ import annotations

import os
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")
import addon_utils  # noqa: E402  (only importable after bpy)
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

from engine.geometry.blender_frame import blender_matrix_world  # noqa: E402
from engine.geometry.rotation import matrix_from_opk  # noqa: E402

ADDON = "addon"
READER_MISSING = ("engine.io.project_csv (read_project) is not in the engine yet; "
                  "the import-operator tests need it")


def _reader():
    """The real project reader; skips the calling test while it does not exist."""
    return pytest.importorskip("engine.io.project_csv", reason=READER_MISSING)


# --------------------------------------------------------------------------- fixtures
# the `blender` fixture (fresh file, add-on enabled) is in tests/conftest.py


# ----------------------------------------------------------------- synthetic project
# World coordinates of a survey-sized project: its centre is ~13 m from the round origin
# (4213000, 3182000, 0) that engine.geometry.blender_frame.choose_origin picks.
CAMERAS = [
    # camera, width, height, f, cx, cy  (principal points off centre on purpose)
    ("land", 4000, 3000, 3500.0, 2123.5, 1422.25),
    ("port", 3000, 4000, 3100.0, 1440.0, 2090.5),
]
IMAGES = [
    # image, camera, file, X0, Y0, Z0, omega, phi, kappa (deg); None = unknown
    ("IMG_1", "land", "img1.jpg", 4213010.25, 3182020.75, 377.5, 2.5, -3.0, 30.0),
    ("IMG_2", "port", "img2.jpg", 4213035.5, 3182030.125, 380.0, -4.0, 1.5, -120.0),
    ("IMG_3", "land", "img3.jpg", None, None, None, None, None, None),
]
POINTS = [
    # point, X, Y, Z, role
    ("C1", 4213005.1234, 3182015.5678, 277.559, "control"),
    ("C2", 4213040.5, 3182040.25, 280.125, "control"),
    ("C3", 4213020.0, 3182045.75, 276.0, "control"),
    ("K1", 4213030.375, 3182012.5, 279.25, "check"),
    ("T1", None, None, None, "tie"),
]


def _cell(v):
    return "" if v is None else repr(v) if isinstance(v, float) else str(v)


def _engine_pixel(cam_row, R, X0, XYZ):
    """Collinearity: pixel (u right, v down) of world point XYZ, computed independently here."""
    _, _, _, f, cx, cy = cam_row
    d = R.T @ (np.asarray(XYZ, float) - np.asarray(X0, float))
    xp = -f * d[0] / d[2]
    yp = -f * d[1] / d[2]
    return np.array([cx + xp, cy - yp])


def _image_geometry(row):
    R = matrix_from_opk(*np.radians(row[6:9]))
    return R, np.array(row[3:6], dtype=float)


def write_project(folder: Path, cameras=CAMERAS, images=IMAGES, points=POINTS) -> Path:
    """Write the four project CSVs by hand (format of docs/project_format.md)."""
    folder.mkdir(parents=True, exist_ok=True)
    cams = {c[0]: c for c in cameras}
    lines = ["camera,width,height,f,cx,cy,k1,k2,k3,p1,p2,b1,b2"]
    for c in cameras:
        lines.append(",".join(_cell(v) for v in c) + ",0,0,0,0,0,0,0")
    (folder / "cameras.csv").write_text("\n".join(lines) + "\n")

    lines = ["image,camera,file,X0,Y0,Z0,omega,phi,kappa"]
    lines += [",".join(_cell(v) for v in im) for im in images]
    (folder / "images.csv").write_text("\n".join(lines) + "\n")

    lines = ["point,X,Y,Z,sX,sY,sZ,role"]
    for pid, X, Y, Z, role in points:
        s = "" if X is None else "0.01"
        lines.append(",".join([pid, _cell(X), _cell(Y), _cell(Z), s, s, s, role]))
    (folder / "points.csv").write_text("\n".join(lines) + "\n")

    lines = ["image,point,x,y,sx,sy"]
    for im in images:
        if im[3] is None:
            continue
        R, X0 = _image_geometry(im)
        for pid, X, Y, Z, _ in points:
            if X is None:
                continue
            u, v = _engine_pixel(cams[im[1]], R, X0, (X, Y, Z))
            lines.append(f"{im[0]},{pid},{u:.4f},{v:.4f},0.5,0.5")
    (folder / "observations.csv").write_text("\n".join(lines) + "\n")
    return folder


def _pglab_type_names():
    return sorted(n for n in dir(bpy.types) if n.startswith("PGLAB_"))


def _set_resolution(scene, width, height):
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0


def _blender_pixel(scene, cam_obj, width, height, blender_xyz):
    n = world_to_camera_view(scene, cam_obj, Vector([float(v) for v in blender_xyz]))
    assert n.z > 0, "point behind the camera"
    return np.array([n.x * width, (1.0 - n.y) * height])


def _data_counts():
    return {k: len(getattr(bpy.data, k)) for k in
            ("objects", "collections", "cameras", "meshes", "materials", "images")}


def _pg_state(scene):
    pg = scene.pglab
    return (len(pg.cameras), len(pg.images), len(pg.points), len(pg.observations), pg.origin_repr,
            [(p.name, p.xyz_repr, p.role) for p in pg.points])


def _assert_cameras_match_engine(scene, project):
    """Every camera object's matrix_world is blender_matrix_world of the engine EO (minus origin)."""
    from addon.scene_origin import get_origin
    origin = get_origin(scene)
    n = 0
    for obj in bpy.data.collections["PGLab Cameras"].objects:
        if obj.type != 'CAMERA':
            continue
        im = project.images[obj["pglab_image"]]
        if not im.oriented:
            continue
        want = blender_matrix_world(im.R(), im.X0, origin)
        np.testing.assert_allclose(np.array(obj.matrix_world), want, atol=2e-5)
        n += 1
    return n


def _synthetic(n_images=3, noise_px=0.0, seed=11, n_check=2, strip=False):
    """A survey-size block: 12 non-coplanar targets around (4213000, 3182000, 250), photos
    from ~60 m; observations by the engine's own projection (exact, or with noise)."""
    from engine.geometry.camera import Camera
    from engine.geometry.collinearity import project_pixels
    from engine.project import Image, ObjectPoint, Observation, Project
    from engine.synthetic import look_at

    rng = np.random.default_rng(seed)
    base = np.array([4213012.5, 3182034.25, 250.0])
    XYZ = base + rng.uniform([-20, -20, -6], [20, 20, 6], (12, 3))
    cam = Camera("cam", 3000, 2000, 2500.0, 1510.5, 990.25)
    p = Project()
    p.cameras["cam"] = cam
    truth = {}
    for k in range(n_images):
        ang = 2 * np.pi * k / n_images
        if strip:  # vertical photos along X (the normal case of the stepwise method)
            X0 = base + np.array([-12.0 + 24.0 * k / max(n_images - 1, 1), 0.5 * k, 60.0])
            R = np.eye(3)
        else:  # convergent ring
            X0 = base + np.array([25 * np.cos(ang), 25 * np.sin(ang), 60.0])
            R = look_at(X0, base, up=(0.0, 1.0, 0.0))
        iid = f"IMG_{k + 1}"
        p.images[iid] = Image(iid, "cam", f"{iid}.jpg")
        truth[iid] = (R, X0)
    for j, X in enumerate(XYZ):
        pid = f"G{j + 1:02d}"
        role = "check" if j >= len(XYZ) - n_check else "control"
        p.points[pid] = ObjectPoint(pid, X.copy(), np.full(3, 0.005) if role == "control" else None, role)
    for j in range(5):
        pid = f"T{j + 1}"
        p.points[pid] = ObjectPoint(pid)
    ties = base + rng.uniform([-15, -15, -3], [15, 15, 3], (5, 3))
    for iid, (R, X0) in truth.items():
        pts = list(zip([f"G{j + 1:02d}" for j in range(12)], XYZ)) + list(zip([f"T{j + 1}" for j in range(5)], ties))
        for pid, X in pts:
            uv = project_pixels(cam, R, X0, X[None])[0] + rng.normal(0, noise_px, 2)
            p.observations.append(Observation(iid, pid, uv, np.array([0.5, 0.5])))
    return p, truth


def _store(project):
    from addon.scene_project import store_project
    return store_project(bpy.context.scene, project)


# ------------------------------------------------------------------- registration
def test_manifest_fields():
    m = tomllib.loads((ROOT / "addon" / "blender_manifest.toml").read_text())
    assert m["schema_version"] == "1.0.0"
    assert m["id"] == "photogrammetry_lab"
    assert m["name"] == "Photogrammetry Lab"
    assert m["version"] == "0.1.0"
    assert m["type"] == "add-on"
    assert m["blender_version_min"] == "4.2.0"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert m["tagline"] and m["maintainer"]
    assert "files" in m["permissions"]


def test_manifest_passes_blenders_extension_validator():
    """``blender_ext.py validate`` is the check ``blender --command extension validate`` runs."""
    import subprocess

    cli = Path(bpy.utils.system_resource('SCRIPTS')) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    if not cli.is_file():
        pytest.skip(f"Blender's extension CLI not found at {cli}")
    proc = subprocess.run([sys.executable, str(cli), "validate", str(ROOT / "addon")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


class _RecordingLayout:
    """Stand-in for ``bpy.types.UILayout`` (panels cannot draw in background mode)."""

    def __init__(self, log):
        self.log = log
        self.enabled = True

    def prop(self, data, name, **kw):
        assert hasattr(data, name), name
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        mod, _, op = idname.partition(".")
        cls = getattr(bpy.types, f"{mod.upper()}_OT_{op}", None)
        assert hasattr(cls, "bl_idname") and hasattr(getattr(bpy.ops, mod), op), idname
        self.log.append(("operator", idname))
        return SimpleNamespace()

    def label(self, text="", **kw):
        self.log.append(("label", text))

    def separator(self, **kw):
        pass

    def prop_search(self, data, name, search_data, search_name, **kw):
        assert hasattr(data, name) and hasattr(search_data, search_name), (name, search_name)
        self.log.append(("prop_search", name))

    def template_list(self, listtype, list_id, data, propname, active_data, active_propname, **kw):
        assert getattr(bpy.types, listtype, None) is not None, listtype
        assert hasattr(data, propname) and hasattr(active_data, active_propname)
        self.log.append(("template_list", listtype))

    def row(self, **kw):
        return self

    box = column = split = row


CORE_OPERATORS = ["PGLAB_OT_clear", "PGLAB_OT_export_project", "PGLAB_OT_import_control_points",
                  "PGLAB_OT_import_images", "PGLAB_OT_import_observations", "PGLAB_OT_import_project",
                  "PGLAB_OT_measure_point", "PGLAB_OT_orient"]
CORE_PANELS = ["PGLAB_PT_control", "PGLAB_PT_images", "PGLAB_PT_main", "PGLAB_PT_orient"]


def test_panel_draws_path_origin_status_and_buttons(blender):
    from addon.scene_origin import set_origin
    from addon.ui import PGLAB_PT_main

    scene = bpy.context.scene
    set_origin(scene, (4213000.0, 3182000.0, 0.0))
    scene.pglab.status = "Imported 2 cameras and 4 points"
    scene.pglab.project_path = "/some/project"
    log = []
    PGLAB_PT_main.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert ("prop", "project_path") in log and ("prop", "sigma0") in log
    assert ("operator", "pglab.import_project") in log and ("operator", "pglab.clear") in log
    assert ("operator", "pglab.export_project") in log
    assert ("label", "4213000.0000, 3182000.0000, 0.0000") in log
    assert ("label", "Imported 2 cameras and 4 points") in log


def test_subpanels_in_workflow_order_show_numbers(blender):
    from addon import ui

    p, _ = _synthetic(noise_px=0.3)
    _store(p)
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    subs = [ui.PGLAB_PT_images, ui.PGLAB_PT_control, ui.PGLAB_PT_orient]
    assert [c.bl_order for c in subs] == [10, 20, 30]
    assert all(c.bl_parent_id == "PGLAB_PT_main" and c.bl_category == "PGLab" for c in subs)
    logs = {}
    for cls in subs:
        log = []
        cls.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
        logs[cls.__name__] = log
    assert ("label", "3 photos, 3 of 3 cameras oriented, 1 camera model(s)") in logs["PGLAB_PT_images"]
    assert {("operator", "pglab.edit_camera"), ("prop", "calib_k1")} <= set(logs["PGLAB_PT_images"])
    assert ("operator", "pglab.add_scale_bar") in logs["PGLAB_PT_control"]
    assert ("operator", "pglab.import_images") in logs["PGLAB_PT_images"]
    assert ("label", "10 control, 2 check, 5 tie points") in logs["PGLAB_PT_control"]
    assert ("operator", "pglab.measure_point") in logs["PGLAB_PT_control"]
    assert ("template_list", "PGLAB_UL_images") in logs["PGLAB_PT_images"]
    assert ("template_list", "PGLAB_UL_points") in logs["PGLAB_PT_control"]
    olog = logs["PGLAB_PT_orient"]
    assert ("operator", "pglab.orient") in olog
    s0 = bpy.context.scene.pglab.result.sigma0
    assert any(t == "label" and text.startswith(f"σ0 = {s0:.4f}") for t, text in olog)
    assert any(t == "label" and text.startswith("check RMSE X 0.0") for t, text in olog)
    # bundle settings: self-calibration toggles → the operator's parameter list
    from addon.properties import self_calibrate_text
    st = bpy.context.scene.pglab.settings
    st.orient_method = "bundle"
    st.calib_f = st.calib_pp = True
    st.self_calibrate = "k1, f"
    assert self_calibrate_text(st) == "f,cx,cy,k1"
    log = []
    ui.PGLAB_PT_orient.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert ("prop", "calib_k3") in log and ("prop", "robust") in log and ("prop", "remove_blunders") in log
    assert ("prop", "datum") in log and ("operator", "pglab.set_local_frame") in log
    assert ("label", "Scale: known (control, GNSS or scale bars)") in log
    assert ("label", "3 of 3 cameras oriented") in log and ("label", "datum: control") in log
    st.orient_method = "sfm"
    log = []
    ui.PGLAB_PT_orient.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert {("prop", "sfm_max_image_size"), ("prop", "sfm_matcher"), ("prop", "sfm_max_features")} <= set(log)
    st.orient_method = "stepwise"
    log = []
    ui.PGLAB_PT_orient.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert ("prop_search", "left_image") in log and ("prop_search", "right_image") in log


def test_register_unregister_cycle(blender):
    import addon
    from addon import ui

    names = _pglab_type_names()
    assert set(CORE_OPERATORS + CORE_PANELS) <= set(names)
    # one class list: every PGLAB_ type of Blender is in it (property groups are not in bpy.types), once
    assert sorted(c.__name__ for c in addon.CLASSES if not issubclass(c, bpy.types.PropertyGroup)) == names
    assert len(set(addon.CLASSES)) == len(addon.CLASSES)
    assert all(cls.is_registered for cls in addon.CLASSES)
    for owner, attr, group in addon.POINTERS:
        assert isinstance(getattr(bpy.context.scene if owner is bpy.types.Scene else bpy.data.objects.new("o", None),
                                  attr), group)
    assert {a for o, a, _ in addon.POINTERS if o is bpy.types.Scene} == \
        {"pglab", "pglab_surface", "pglab_ortho", "pglab_export"}
    # every panel is on the one sidebar definition, sub-panels after their parent
    panels = [c for c in addon.CLASSES if issubclass(c, bpy.types.Panel)]
    assert all(issubclass(c, ui._PGLabPanel) and c.bl_category == "PGLab" and c.bl_region_type == 'UI'
               for c in panels)
    order = [c.bl_idname for c in panels]
    assert all(order.index(c.bl_parent_id) < order.index(c.bl_idname) for c in panels if getattr(c, "bl_parent_id", ""))
    assert bpy.context.scene.pglab.origin_repr == ""
    assert ui.PGLAB_PT_main.bl_category == "PGLab"
    assert ui.PGLAB_PT_main.bl_space_type == 'VIEW_3D' and ui.PGLAB_PT_main.bl_region_type == 'UI'
    for name in CORE_OPERATORS:
        assert getattr(bpy.types, name).bl_options >= {'REGISTER', 'UNDO'}, name

    addon_utils.disable(ADDON, default_set=True)
    assert _pglab_type_names() == []
    assert not any(hasattr(owner, attr) for owner, attr, _ in addon.POINTERS)
    assert not any(cls.is_registered for cls in addon.CLASSES)

    # re-enabling works and the property group is usable again
    assert addon_utils.enable(ADDON, default_set=True) is not None
    assert _pglab_type_names() == names
    bpy.context.scene.pglab.status = "again"
    assert bpy.context.scene.pglab.status == "again"


def test_api_has_a_function_per_operator(blender, tmp_path):
    import addon
    from addon import api
    ops = {c.bl_idname.split(".")[1] for c in addon.CLASSES if issubclass(c, bpy.types.Operator)}
    assert ops <= set(api.__all__) and all(callable(getattr(api, name)) for name in ops)
    p, _ = _synthetic()
    _store(p)
    pred = api.measure_point("IMG_1", 1500.0, 1000.0, point="NEW", method="none")
    assert pred["point"] == "NEW" and pred["image"] == "IMG_1" and "NEW" in bpy.context.scene.pglab.points
    api.export_project(tmp_path / "out")
    assert (tmp_path / "out" / "observations.csv").is_file()
    api.show_rays()
    api.clear_inspect()
    assert not [o for o in bpy.data.objects if o.get("pglab_inspect")]
    api.clear(reset_origin=True)
    assert len(bpy.context.scene.pglab.images) == 0 and bpy.context.scene.pglab.origin_repr == ""
    with pytest.raises(api.OperatorError, match="the scene holds no project to export"):
        api.export_project(tmp_path / "empty")


def test_addon_imports_the_engine_as_its_own_subpackage():
    """No add-on module imports the global ``engine`` (in the installed extension there is none):
    every engine import is relative, ``from .engine… import``."""
    import ast
    for path in sorted((ROOT / "addon").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name == "engine" or a.name.startswith("engine.") for a in node.names), path
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                assert not (node.module == "engine" or node.module.startswith("engine.")), (path, node.module)


def test_sigma0_is_read_only(blender):
    from addon.properties import set_sigma0

    pg = bpy.context.scene.pglab
    assert pg.sigma0 == 0.0
    with pytest.raises(AttributeError):
        pg.sigma0 = 1.0
    set_sigma0(bpy.context.scene, 0.8125)
    assert pg.sigma0 == pytest.approx(0.8125)


def test_origin_float64_roundtrip_through_blend_file(blender, tmp_path):
    from addon.scene_origin import get_origin, set_origin, has_origin

    xyz = (4213013.1234, 3182528.5678, 277.559)
    # the reason for the text storage: float32 would lose the millimetres
    assert abs(float(np.float32(xyz[0])) - xyz[0]) > 1e-3

    scene = bpy.context.scene
    assert not has_origin(scene)
    set_origin(scene, xyz)
    path = tmp_path / "origin.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable(ADDON, default_set=True)
    assert not has_origin(bpy.context.scene)

    bpy.ops.wm.open_mainfile(filepath=str(path))
    got = get_origin(bpy.context.scene)
    assert got.dtype == np.float64
    assert np.max(np.abs(got - np.array(xyz))) < 1e-6
    assert tuple(got) == xyz  # repr() text round-trips bit-exactly


# ------------------------------------------------------------- camera projection
@pytest.mark.parametrize("cam_row", CAMERAS, ids=[c[0] for c in CAMERAS])
def test_blender_camera_projection_matches_collinearity(blender, cam_row):
    """Shift sign/units: Blender's view of a point equals the engine's pixel to 1e-3 px."""
    from addon.camera_params import blender_camera_params

    _, width, height, f, cx, cy = cam_row
    scene = bpy.context.scene
    _set_resolution(scene, width, height)
    data = bpy.data.cameras.new("probe")
    for attr, value in blender_camera_params(width, height, f, cx, cy).items():
        setattr(data, attr, value)
    obj = bpy.data.objects.new("probe", data)
    scene.collection.objects.link(obj)

    # exterior orientation in local (origin-reduced) coordinates, then world points around
    origin = np.array([4213000.0, 3182500.0, 0.0])
    R = matrix_from_opk(*np.radians([7.0, -11.0, 63.0]))
    X0 = origin + np.array([12.5, -8.25, 95.0])
    obj.matrix_world = Matrix(blender_matrix_world(R, X0, origin).tolist())

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        # a ray through a random pixel (including far off-centre), 60-140 m in front
        uv = rng.uniform([0, 0], [width, height])
        d_photo = np.array([uv[0] - cx, cy - uv[1], -f])
        XYZ = X0 + R @ (d_photo / np.linalg.norm(d_photo)) * rng.uniform(60, 140)
        expected = _engine_pixel(cam_row, R, X0, XYZ)
        assert np.allclose(expected, uv, atol=1e-6)
        got = _blender_pixel(scene, obj, width, height, XYZ - origin)
        assert np.max(np.abs(got - expected)) < 1e-3, (got, expected)
        checked += 1
    assert checked == 40

    # the documented sign: principal point right of / below centre -> negative / positive shift
    p = blender_camera_params(4000, 3000, 3500.0, 2100.0, 1600.0)
    assert p["shift_x"] == pytest.approx(-100.0 / 4000) and p["shift_y"] == pytest.approx(100.0 / 4000)


# ----------------------------------------------------------------- scene project storage
def _assert_same_project(a, b, tol=1e-9):
    assert list(a.cameras) == list(b.cameras)
    for k, c in a.cameras.items():
        d = b.cameras[k]
        assert (c.width, c.height) == (d.width, d.height)
        np.testing.assert_allclose(c.params(), d.params(), rtol=0, atol=tol)
        assert c.pixel_size_mm == d.pixel_size_mm
    assert list(a.images) == list(b.images)
    for k, im in a.images.items():
        jm = b.images[k]
        assert (im.camera, im.file) == (jm.camera, jm.file)
        for attr in ("X0", "opk", "sigma_X0", "sigma_opk"):
            x, y = getattr(im, attr), getattr(jm, attr)
            assert (x is None) == (y is None), (k, attr)
            if x is not None:
                np.testing.assert_allclose(x, y, rtol=0, atol=tol)
    assert list(a.points) == list(b.points)
    for k, p in a.points.items():
        q = b.points[k]
        assert p.role == q.role
        for attr in ("XYZ", "sigma"):
            x, y = getattr(p, attr), getattr(q, attr)
            assert (x is None) == (y is None), (k, attr)
            if x is not None:
                np.testing.assert_array_equal(np.isfinite(x), np.isfinite(y))
                np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], rtol=0, atol=tol)
    assert len(a.observations) == len(b.observations)
    for o, q in zip(a.observations, b.observations):
        assert (o.image, o.point) == (q.image, q.point)
        np.testing.assert_allclose(o.uv, q.uv, rtol=0, atol=tol)
        assert (o.sigma is None) == (q.sigma is None)
    assert [(d.point1, d.point2, d.distance, d.sigma) for d in a.distances] == \
           [(d.point1, d.point2, d.distance, d.sigma) for d in b.distances]


def test_project_save_reload_keeps_float64(blender, tmp_path):
    """7-digit survey coordinates, σ with unobserved axes (inf), XY-only control (nan),
    distances and image σ survive store → .blend → reload bit-exactly (asserted to 1e-9)."""
    from engine.project import Distance
    from addon.scene_project import project_from_scene

    p, truth = _synthetic()
    from engine.geometry.rotation import opk_from_matrix
    for iid, (R, X0) in truth.items():
        p.images[iid].X0 = X0 + 1e-4 * np.arange(3)  # sub-mm digits
        p.images[iid].opk = np.array(opk_from_matrix(R))
    p.images["IMG_1"].sigma_X0 = np.array([0.05, 0.05, 0.1])
    p.points["G01"].XYZ[2] = np.nan
    p.points["G01"].sigma = np.array([0.01, 0.01, np.inf])
    p.points["G02"].XYZ = p.points["G02"].XYZ + 0.00012345
    p.distances.append(Distance("G03", "G04", 12.3456789, 0.001))
    p.cameras["cam"].k1 = -0.0123456789012
    p.cameras["cam"].pixel_size_mm = 0.0043
    assert abs(float(np.float32(p.points["G02"].XYZ[0])) - p.points["G02"].XYZ[0]) > 1e-3
    _store(p)
    q = project_from_scene(bpy.context.scene)
    _assert_same_project(p, q, tol=0.0)

    path = tmp_path / "project.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable(ADDON, default_set=True)
    assert len(bpy.context.scene.pglab.points) == 0
    bpy.ops.wm.open_mainfile(filepath=str(path))
    r = project_from_scene(bpy.context.scene)
    _assert_same_project(p, r, tol=1e-9)
    # objects came back too, and still match the engine orientation
    assert _assert_cameras_match_engine(bpy.context.scene, r) == 3


# -------------------------------------------------------------------------- import project
def test_import_project_creates_cameras_and_points(blender, tmp_path):
    _reader()
    from addon.scene_origin import get_origin

    folder = write_project(tmp_path / "proj")
    scene = bpy.context.scene
    result = bpy.ops.pglab.import_project(directory=str(folder))
    assert result == {'FINISHED'}

    origin = get_origin(scene)
    assert origin.dtype == np.float64
    np.testing.assert_array_equal(origin, [4213000.0, 3182000.0, 0.0])
    pg = scene.pglab
    assert pg.project_path == str(folder)
    assert "3 cameras" in pg.status and "4 points" in pg.status

    cams = bpy.data.collections["PGLab Cameras"]
    pts = bpy.data.collections["Control"]
    assert cams.name in scene.collection.children and pts.name in scene.collection.children
    # one camera per image; IMG_3 has no orientation: hidden at the origin
    assert sorted(o.name for o in cams.objects) == ["IMG_1", "IMG_2", "IMG_3"]
    assert cams.objects["IMG_3"].hide_viewport and not cams.objects["IMG_3"]["pglab_oriented"]
    assert (scene.render.resolution_x, scene.render.resolution_y) == (4000, 3000)

    cam_rows = {c[0]: c for c in CAMERAS}
    for im in IMAGES[:2]:
        obj = cams.objects[im[0]]
        assert obj.type == 'CAMERA' and not obj.hide_viewport
        assert obj["pglab_image"] == im[0]
        R, X0 = _image_geometry(im)
        expected = blender_matrix_world(R, X0, origin)
        np.testing.assert_allclose(np.array(obj.matrix_world), expected, atol=1e-4)
        _, width, height, f, cx, cy = cam_rows[im[1]]
        assert obj.data.sensor_fit == 'HORIZONTAL'
        assert obj.data.sensor_width == pytest.approx(36.0)
        assert obj.data.lens == pytest.approx(f / width * 36.0, rel=1e-6)

        # the imported camera sees every known point where the engine's model says
        _set_resolution(scene, width, height)
        for pid, X, Y, Z, _ in POINTS:
            if X is None:
                continue
            want = _engine_pixel(cam_rows[im[1]], R, X0, (X, Y, Z))
            got = _blender_pixel(scene, obj, width, height, np.array([X, Y, Z]) - origin)
            assert np.max(np.abs(got - want)) < 1e-3, (im[0], pid, got, want)

    # one labelled empty per surveyed point (the tie point T1 has no XYZ)
    assert sorted(o.name for o in pts.objects) == ["C1", "C2", "C3", "K1"]
    for pid, X, Y, Z, role in POINTS[:4]:
        obj = pts.objects[pid]
        assert obj.type == 'EMPTY' and obj.empty_display_type == 'PLAIN_AXES' and obj.show_name
        assert obj["role"] == role and obj.pglab.role == role
        np.testing.assert_allclose(np.array(obj.location), np.array([X, Y, Z]) - origin, atol=1e-4)
    assert len(pg.images) == 3 and len(pg.points) == 5 and len(pg.observations) == 8


def test_reimport_replaces_and_keeps_origin(blender, tmp_path):
    _reader()
    from addon.scene_origin import get_origin, set_origin

    folder = write_project(tmp_path / "proj")
    scene = bpy.context.scene
    set_origin(scene, (4213001.5, 3182501.25, 100.0))  # an existing origin is kept
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    assert tuple(get_origin(scene)) == (4213001.5, 3182501.25, 100.0)
    assert len(bpy.data.collections) == 2
    assert len(bpy.data.objects) == 3 + 4
    assert len(bpy.data.cameras) == 3
    assert len(scene.pglab.images) == 3 and len(scene.pglab.observations) == 8
    loc = np.array(bpy.data.collections["Control"].objects["C1"].location)
    np.testing.assert_allclose(loc, np.array(POINTS[0][1:4]) - [4213001.5, 3182501.25, 100.0], atol=1e-4)


def test_clear_removes_collections_objects_and_data(blender, tmp_path):
    _reader()
    from addon.scene_origin import has_origin

    folder = write_project(tmp_path / "proj")
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    assert bpy.ops.pglab.clear() == {'FINISHED'}
    assert len(bpy.data.collections) == 0
    assert len(bpy.data.objects) == 0
    assert len(bpy.data.cameras) == 0
    assert len(bpy.context.scene.pglab.points) == 0 and len(bpy.context.scene.pglab.images) == 0
    assert has_origin(bpy.context.scene)  # kept unless asked
    assert bpy.ops.pglab.clear(reset_origin=True) == {'FINISHED'}
    assert not has_origin(bpy.context.scene)


def test_malformed_project_cancels_and_leaves_scene_unchanged(blender, tmp_path):
    _reader()
    from addon.operators import PGLAB_OT_import_project

    folder = write_project(tmp_path / "bad")
    text = (folder / "cameras.csv").read_text().replace("3500.0", "abc")
    (folder / "cameras.csv").write_text(text)
    scene = bpy.context.scene
    before = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.cameras),
              scene.pglab.origin_repr)

    # bpy.ops turns the operator's ERROR report into RuntimeError (return value {'CANCELLED'})
    with pytest.raises(RuntimeError, match=r"cameras\.csv:2"):
        bpy.ops.pglab.import_project(directory=str(folder))
    after = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.cameras),
             scene.pglab.origin_repr)
    assert after == before == (0, 0, 0, "")

    # the return value itself, through execute() with a stand-in operator instance
    reports = []
    fake = SimpleNamespace(directory=str(folder), image_dir="", _what="project",
                           report=lambda kind, msg: reports.append((kind, msg)))
    fake._default_folder = lambda context: ""
    fake._run = lambda context, folder: PGLAB_OT_import_project._run(fake, context, folder)
    assert PGLAB_OT_import_project.execute(fake, bpy.context) == {'CANCELLED'}
    assert reports and reports[0][0] == {'ERROR'} and "cameras.csv:2" in reports[0][1]
    assert ": f: " in reports[0][1]
    assert len(bpy.data.objects) == 0 and len(bpy.data.collections) == 0


def test_export_project_folder_and_colmap_roundtrip(blender, tmp_path):
    from engine.io.colmap_text import read_colmap_text
    from engine.io.project_csv import read_project
    from addon.scene_project import project_from_scene

    p, truth = _synthetic()
    from engine.geometry.rotation import opk_from_matrix
    for iid, (R, X0) in truth.items():
        p.images[iid].X0, p.images[iid].opk = X0.copy(), np.array(opk_from_matrix(R))
    _store(p)
    assert bpy.ops.pglab.export_project(directory=str(tmp_path / "out")) == {'FINISHED'}
    _assert_same_project(p, read_project(tmp_path / "out"), tol=0.0)
    assert bpy.ops.pglab.export_project(directory=str(tmp_path / "colmap"), format="colmap") == {'FINISHED'}
    q = read_colmap_text(tmp_path / "colmap")
    for iid, (R, X0) in truth.items():
        np.testing.assert_allclose(q.images[iid].X0, X0, atol=1e-8)
    # a COLMAP model imports back as a project (cameras at the same place)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable(ADDON, default_set=True)
    assert bpy.ops.pglab.import_project(directory=str(tmp_path / "colmap")) == {'FINISHED'}
    assert _assert_cameras_match_engine(bpy.context.scene, project_from_scene(bpy.context.scene)) == 3


# ------------------------------------------------------------------------------ orient
def test_orient_resection_equals_engine_and_truth(blender):
    import copy
    from engine.orientation.resection import resect_image

    p, truth = _synthetic(noise_px=0.2)
    ref = copy.deepcopy(p)
    _store(p)
    n_obj = len(bpy.data.objects)
    assert bpy.ops.pglab.orient(method="resection") == {'FINISHED'}
    from addon.scene_project import project_from_scene
    q = project_from_scene(bpy.context.scene)
    for iid in truth:
        r = resect_image(ref, iid, use_initial=False)
        np.testing.assert_allclose(q.images[iid].X0, r.X0, atol=1e-9)
        np.testing.assert_allclose(q.images[iid].opk, r.opk, atol=1e-12)
        assert np.linalg.norm(q.images[iid].X0 - truth[iid][1]) < 0.05
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 3
    res = bpy.context.scene.pglab.result
    assert res.method == "resection" and res.has_sigma0 and res.redundancy == 3 * (2 * 10 - 6)
    assert len(res.image_residuals) == 30
    chk = [r for r in res.point_residuals if r.kind == "check"]
    assert sorted(r.point for r in chk) == ["G11", "G12"]
    rmse = np.array([float(t) for t in res.check_rmse_repr.split()])
    assert np.all(rmse < 0.02)
    # tie points were intersected and are shown as empties
    assert q.points["T1"].XYZ is not None
    assert len(bpy.data.collections["PGLab Tie Points"].objects) == 5
    assert len(bpy.data.objects) == n_obj + 5


def test_orient_dlt_recovers_exact_orientation(blender):
    p, truth = _synthetic()
    _store(p)
    assert bpy.ops.pglab.orient(method="dlt", images="IMG_1,IMG_2") == {'FINISHED'}
    from addon.scene_project import project_from_scene
    q = project_from_scene(bpy.context.scene)
    for iid in ("IMG_1", "IMG_2"):
        np.testing.assert_allclose(q.images[iid].X0, truth[iid][1], atol=1e-5)
        np.testing.assert_allclose(q.images[iid].R(), truth[iid][0], atol=1e-8)
    assert not q.images["IMG_3"].oriented
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 2
    assert bpy.context.scene.pglab.result.redundancy == 2 * (2 * 10 - 11)


def test_orient_bundle_equals_engine(blender):
    import copy
    from engine.adjustment.bundle import BundleOptions, bundle_adjust
    from addon.scene_project import project_from_scene

    p, truth = _synthetic(noise_px=0.3)
    ref = copy.deepcopy(p)
    _store(p)
    assert bpy.ops.pglab.orient(method="bundle", self_calibrate="f", snoop=True) == {'FINISHED'}
    r = bundle_adjust(ref, BundleOptions(self_calibrate=("f",), snoop=True))
    q = project_from_scene(bpy.context.scene)
    for iid in truth:
        np.testing.assert_allclose(q.images[iid].X0, ref.images[iid].X0, atol=1e-9)
        np.testing.assert_allclose(q.images[iid].opk, ref.images[iid].opk, atol=1e-12)
    assert q.cameras["cam"].f == pytest.approx(ref.cameras["cam"].f, abs=1e-9)
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 3
    res = bpy.context.scene.pglab.result
    assert res.sigma0 == pytest.approx(r.sigma0, rel=1e-6) and bpy.context.scene.pglab.sigma0 == pytest.approx(r.sigma0)
    assert res.redundancy == r.redundancy
    np.testing.assert_allclose([float(t) for t in res.check_rmse_repr.split()], r.check_rmse, rtol=1e-12)
    assert len(res.image_residuals) == len(r.residuals)
    assert len([x for x in res.point_residuals if x.kind == "control"]) == 10
    import json
    assert json.loads(res.details_json)["redundancy"] == r.redundancy


def test_orient_stepwise_pair(blender):
    p, truth = _synthetic(n_images=2, noise_px=0.0, strip=True)
    _store(p)
    assert bpy.ops.pglab.orient(method="stepwise", left="IMG_1", right="IMG_2") == {'FINISHED'}
    from addon.scene_project import project_from_scene
    q = project_from_scene(bpy.context.scene)
    for iid in ("IMG_1", "IMG_2"):
        np.testing.assert_allclose(q.images[iid].X0, truth[iid][1], atol=1e-4)
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 2
    np.testing.assert_allclose(q.points["T1"].XYZ, p.points["T1"].XYZ if p.points["T1"].XYZ is not None
                               else q.points["T1"].XYZ)
    res = bpy.context.scene.pglab.result
    assert res.method == "stepwise" and res.redundancy == 3 * 10 - 7
    rmse = [float(t) for t in res.check_rmse_repr.split()]
    assert max(rmse) < 1e-4


def test_orient_rc30_stepwise_and_bundle(blender, rc30):
    from test_bundle import PUBLISHED, _rc30_project
    from addon.scene_project import project_from_scene

    _store(_rc30_project(rc30))
    assert bpy.ops.pglab.orient(method="stepwise", left="P62_15", right="P63_15") == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    for ph, pub in PUBLISHED.items():
        np.testing.assert_allclose(q.images[ph].X0, [pub["X0"], pub["Y0"], pub["Z0"]], atol=5e-3)
        np.testing.assert_allclose(np.degrees(q.images[ph].opk), [pub["omega"], pub["phi"], pub["kappa"]],
                                   atol=2e-4)
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 2
    assert bpy.context.scene.pglab.result.redundancy == 2 * 24 - 12 - 18
    assert len(bpy.data.collections["Control"].objects) == 6
    assert len(bpy.data.collections["PGLab Tie Points"].objects) == 6


def test_tombstone_sample_resection_then_bundle(blender):
    import json
    from addon.scene_project import project_from_scene

    sample = ROOT / "blend_samples" / "tombstone_targets"
    truth = json.loads((sample / "truth.json").read_text())
    assert bpy.ops.pglab.import_project(directory=str(sample)) == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="resection") == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="bundle", snoop=True) == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 6
    err = [np.linalg.norm(q.images[i].X0 - np.array(t["X0"])) for i, t in truth["images"].items()]
    assert np.sqrt(np.mean(np.square(err))) < 0.002
    rmse = [float(t) for t in bpy.context.scene.pglab.result.check_rmse_repr.split()]
    assert max(rmse) < 0.0005
    assert len(bpy.data.collections["Control"].objects) == 27
    assert len(bpy.data.collections["PGLab Cameras"].objects) == 6


def test_orient_failures_leave_scene_unchanged(blender):
    p, _ = _synthetic()
    for k in ("G05", "G06", "G07", "G08", "G09", "G10"):
        p.points[k].role, p.points[k].XYZ, p.points[k].sigma = "tie", None, None
    _store(p)
    scene = bpy.context.scene
    before = (_data_counts(), _pg_state(scene), scene.pglab.result.method)
    with pytest.raises(RuntimeError, match="DLT needs at least 6 control points, got 4"):
        bpy.ops.pglab.orient(method="dlt")
    with pytest.raises(RuntimeError, match="self_calibrate: parameter: unknown zz"):
        bpy.ops.pglab.orient(method="bundle", self_calibrate="f,zz")
    with pytest.raises(RuntimeError, match="unknown image 'NOPE'"):
        bpy.ops.pglab.orient(method="stepwise", left="NOPE", right="IMG_1")
    assert (_data_counts(), _pg_state(scene), scene.pglab.result.method) == before
    assert scene.pglab.status.startswith("Failed:")


# ------------------------------------------------------------------------------ SfM (mocked)
def _photos(folder, ids, size=(96, 64)):
    from PIL import Image as PILImage
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    out = {}
    for iid in ids:
        path = folder / f"{iid}.jpg"
        PILImage.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)).save(path)
        out[iid] = str(path)
    return out


def _fake_sfm_factory(truth, ties, log):
    """A stand-in for engine.sfm.reconstruction.run_sfm: the true block in an arbitrary similarity frame."""
    from engine.errors import Cancelled
    from engine.geometry.collinearity import project_pixels
    from engine.project import ObjectPoint, Observation, Project
    from engine.geometry.rotation import matrix_from_opk, opk_from_matrix
    from engine.sfm.reconstruction import SfMResult
    from engine.geometry.camera import Camera

    Q = matrix_from_opk(0.3, -0.2, 1.1)
    s, t, c = 0.05, np.array([1.0, 2.0, 3.0]), np.array([4213012.5, 3182034.25, 250.0])

    def T(X):
        return s * (np.asarray(X, float) - c) @ Q.T + t

    def run(paths, options):
        log.append(("paths", sorted(os.path.basename(x) for x in paths)))
        for k in range(5):
            if options.progress is not None and options.progress(k / 5, f"stage {k}") is False:
                raise Cancelled("SfM cancelled")
        cam = Camera("1", 3000, 2000, 2500.0, 1510.5, 990.25)
        p = Project(cameras={"1": cam})
        from engine.project import Image
        for iid, (R, X0) in truth.items():
            p.images[iid + ".jpg"] = Image(iid + ".jpg", "1", iid + ".jpg", X0=T(X0),
                                           opk=np.array(opk_from_matrix(Q @ R)))
            for j, X in enumerate(ties):
                uv = project_pixels(cam, R, X0, X[None])[0]
                p.observations.append(Observation(iid + ".jpg", str(j + 1), uv))
        for j, X in enumerate(ties):
            p.points[str(j + 1)] = ObjectPoint(str(j + 1), T(X), None, "tie")
        return SfMResult(project=p, bundle=None, registered=list(p.images), unregistered=[], stats={})
    return run


def test_orient_sfm_georeferenced_with_mocked_colmap(blender, tmp_path, monkeypatch):
    import engine.sfm.reconstruction as rec
    from addon.scene_project import project_from_scene, store_project

    p, truth = _synthetic(noise_px=0.0)
    rng = np.random.default_rng(3)
    ties = np.array([4213012.5, 3182034.25, 250.0]) + rng.uniform(-15, 15, (20, 3))
    p.observations = [o for o in p.observations if o.point.startswith("G")]
    for k in list(p.points):
        if k.startswith("T"):
            del p.points[k]
    paths = _photos(tmp_path / "photos", list(truth))
    store_project(bpy.context.scene, p, filepaths=paths)
    log = []
    monkeypatch.setattr(rec, "run_sfm", _fake_sfm_factory(truth, ties, log))
    assert bpy.ops.pglab.orient(method="sfm") == {'FINISHED'}
    assert log == [("paths", ["IMG_1.jpg", "IMG_2.jpg", "IMG_3.jpg"])]
    q = project_from_scene(bpy.context.scene)
    assert sorted(q.images) == sorted(truth)
    for iid, (R, X0) in truth.items():
        np.testing.assert_allclose(q.images[iid].X0, X0, atol=1e-5)
        np.testing.assert_allclose(q.images[iid].R(), R, atol=1e-8)
        assert bpy.context.scene.pglab.images[iid].filepath == paths[iid]
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 3
    res = bpy.context.scene.pglab.result
    assert res.method == "sfm" and res.has_sigma0
    assert max(float(v) for v in res.check_rmse_repr.split()) < 1e-4
    assert sum(1 for x in q.points.values() if x.role == "tie") == 20
    import json
    d = json.loads(res.details_json)  # OrientationResult.to_dict(): the georeferenced bundle + the SfM detail
    assert d["method"] == "sfm" and d["georeference"] == "control" and d["registered"]
    assert "points" in d["bundle"] and "residuals" in d["bundle"] and d["detail"]["sfm"]["registered"]
    assert "similarity" in d["detail"]["georeference"]


def test_sfm_job_reports_progress_and_cancels(blender, tmp_path, monkeypatch):
    """The modal path's worker: progress is recorded, cancel → engine Cancelled, scene unchanged."""
    import threading
    import engine.sfm.reconstruction as rec
    from engine.errors import Cancelled
    from engine.workflows.orient import orient_project
    from addon.jobs import Job
    from addon.scene_project import project_from_scene, store_project

    p, truth = _synthetic()
    paths = _photos(tmp_path / "photos", list(truth))
    store_project(bpy.context.scene, p, filepaths=paths)
    started, release = threading.Event(), threading.Event()

    def slow_sfm(paths, options):
        options.progress(0.25, "features")
        started.set()
        release.wait(5)
        if options.progress(0.5, "matching") is False:
            raise Cancelled("cancelled by the user")
        raise AssertionError("not cancelled")

    monkeypatch.setattr(rec, "run_sfm", slow_sfm)
    project = project_from_scene(bpy.context.scene)
    job = Job(lambda progress: orient_project(project, "sfm", None, progress, photos=paths)).start()
    assert started.wait(5)
    # SfM reports on [0, 0.9] of the job (the georeferencing to the 10 control points follows)
    assert job.state() == (pytest.approx(0.25 * 0.9), "features") and not job.done
    job.cancel()
    release.set()
    assert job.wait(5)
    assert isinstance(job.error, Cancelled) and job.output is None
    with pytest.raises(Cancelled):
        job.result()

    # through the operator (synchronous in background mode): cancelled → a warning, CANCELLED, unchanged
    before = (_data_counts(), _pg_state(bpy.context.scene))

    def cancelled_sfm(paths, options):
        raise Cancelled("cancelled by the user")
    monkeypatch.setattr(rec, "run_sfm", cancelled_sfm)
    assert bpy.ops.pglab.orient(method="sfm") == {'CANCELLED'}
    assert bpy.context.scene.pglab.status == "Cancelled: Orient (by the user)"
    assert (_data_counts(), _pg_state(bpy.context.scene)) == before


# ------------------------------------------------------------------ control / observations
# the synthetic block's coordinates (E ≈ 4.2e6 m) are no UTM eastings (0..1e6 m): a projection
# kept as text, used unconverted
SYNTHETIC_PROJECTION = "+proj=tmerc +lon_0=9 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"


def _gcp_text(p, names, images=("IMG_1", "IMG_2")):
    lines = [SYNTHETIC_PROJECTION]
    obs = {(o.image, o.point): o for o in p.observations}
    for n in names:
        X = p.points[n].XYZ
        for iid in images:
            u, v = obs[iid, n].uv
            lines.append(f"{X[0]!r} {X[1]!r} {X[2]!r} {u - 0.5!r} {v - 0.5!r} {iid}.jpg {n}")
    return "\n".join(lines) + "\n"


def test_import_control_points_csv_with_sigma_and_editable_role(blender, tmp_path):
    from addon.scene_project import project_from_scene

    f = tmp_path / "gcp.csv"
    f.write_text("id,X,Y,Z,sigma\nA1,4213001.1234,3182002.5678,251.25,0.02\n"
                 "A2,4213041.0,3182010.0,249.5,0.03\nA3,4213020.0,3182044.0,252.0,0.02\n")
    assert bpy.ops.pglab.import_control_points(filepath=str(f), check_ids="A3") == {'FINISHED'}
    coll = bpy.data.collections["Control"]
    assert sorted(o.name for o in coll.objects) == ["A1", "A2", "A3"]
    assert all(o.show_name for o in coll.objects)
    q = project_from_scene(bpy.context.scene)
    assert q.points["A1"].XYZ[0] == 4213001.1234 and q.points["A1"].role == "control"
    np.testing.assert_array_equal(q.points["A2"].sigma, [0.03, 0.03, 0.03])
    assert q.points["A3"].role == "check"
    # the role is editable on the empty, stored on the scene's point
    obj = coll.objects["A1"]
    assert obj.pglab.role == "control"
    obj.pglab.role = "check"
    assert bpy.context.scene.pglab.points["A1"].role == "check"
    assert project_from_scene(bpy.context.scene).points["A1"].role == "check"


def test_import_gcp_list_points_and_measurements(blender, tmp_path):
    from addon.scene_project import project_from_scene

    p, truth = _synthetic()
    ref = {(o.image, o.point): o.uv.copy() for o in p.observations}
    p.observations = [o for o in p.observations if not o.point.startswith("G")]
    for k in list(p.points):
        if k.startswith("G"):
            del p.points[k]
    _store(p)
    full, _ = _synthetic()
    f = tmp_path / "gcp_list.txt"
    f.write_text(_gcp_text(full, ["G01", "G02", "G03", "G04"]))
    assert bpy.ops.pglab.import_control_points(filepath=str(f)) == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    for n in ("G01", "G02", "G03", "G04"):
        np.testing.assert_array_equal(q.points[n].XYZ, full.points[n].XYZ)
        np.testing.assert_array_equal(q.points[n].sigma, [0.01] * 3)  # the scene default σ
    got = {(o.image, o.point): o.uv for o in q.observations if o.point.startswith("G")}
    assert len(got) == 8
    for k, uv in got.items():
        np.testing.assert_allclose(uv, ref[k], atol=1e-9)
    assert len(bpy.data.collections["Control"].objects) == 4
    # import_observations of the same gcp list replaces, never duplicates
    assert bpy.ops.pglab.import_observations(filepath=str(f)) == {'FINISHED'}
    assert len(bpy.context.scene.pglab.observations) == len(q.observations)


def test_malformed_gcp_file_leaves_scene_unchanged(blender, tmp_path):
    p, _ = _synthetic()
    _store(p)
    scene = bpy.context.scene
    before = (_data_counts(), _pg_state(scene))
    f = tmp_path / "gcp_list.txt"
    text = _gcp_text(p, ["G01", "G02"]).splitlines()
    text[2] = text[2].replace(text[2].split()[0], "abc", 1)
    f.write_text("\n".join(text) + "\n")
    with pytest.raises(RuntimeError, match=r"gcp_list\.txt:3: geo_x: "):
        bpy.ops.pglab.import_control_points(filepath=str(f))
    f2 = tmp_path / "pts.csv"
    f2.write_text("A1,1.0,2.0,3.0\nA2,1.0,x,3.0\n")
    with pytest.raises(RuntimeError, match=r"pts\.csv:2: Y: 'x' is not a number"):
        bpy.ops.pglab.import_control_points(filepath=str(f2))
    f3 = tmp_path / "gcp_unknown.txt"
    X = p.points["G01"].XYZ
    f3.write_text(f"{SYNTHETIC_PROJECTION}\n{X[0]!r} {X[1]!r} {X[2]!r} 100.0 200.0 IMG_9.jpg G01\n")
    with pytest.raises(RuntimeError, match=r"gcp_unknown\.txt:2: image_name: unknown image 'IMG_9.jpg'"):
        bpy.ops.pglab.import_control_points(filepath=str(f3))
    assert (_data_counts(), _pg_state(scene)) == before
    assert "Control" in bpy.data.collections  # still the old one, same objects
    assert len(bpy.data.collections["Control"].objects) == 12


def test_import_observations_from_project_file(blender, tmp_path):
    p, _ = _synthetic()
    obs = list(p.observations)
    p.observations = []
    _store(p)
    f = tmp_path / "observations.csv"
    f.write_text("image,point,x,y,sx,sy\n" + "".join(
        f"{o.image},{o.point},{o.uv[0]!r},{o.uv[1]!r},0.5,0.5\n" for o in obs))
    assert bpy.ops.pglab.import_observations(filepath=str(f)) == {'FINISHED'}
    from addon.scene_project import project_from_scene
    q = project_from_scene(bpy.context.scene)
    assert len(q.observations) == len(obs)
    np.testing.assert_array_equal(q.observations[5].uv, obs[5].uv)
    bad = tmp_path / "bad" / "observations.csv"
    bad.parent.mkdir()
    bad.write_text("image,point,x,y\nIMG_7,G01,1.0,2.0\n")
    before = (_data_counts(), _pg_state(bpy.context.scene))
    with pytest.raises(RuntimeError, match=r"observations\.csv:2: image: unknown image 'IMG_7'"):
        bpy.ops.pglab.import_observations(filepath=str(bad.parent))
    assert (_data_counts(), _pg_state(bpy.context.scene)) == before


# ------------------------------------------------------------------------------ images
def _exif_jpeg(path, size=(320, 240), gps=None):
    from PIL import Image as PILImage
    im = PILImage.new("RGB", size, (90, 120, 150))
    ex = PILImage.Exif()
    ex[0x010F] = "Acme"
    ex[0x0110] = "Cam 1"
    ex[0x8769] = {0x920A: 4.5, 0xA405: 28}
    if gps is not None:
        ex[0x8825] = gps
    im.save(path, exif=ex)


def test_import_images_cameras_background_and_planes(blender, tmp_path):
    from addon.scene_project import project_from_scene

    folder = tmp_path / "photos"
    folder.mkdir()
    for k in range(3):
        _exif_jpeg(folder / f"DSC_{k}.jpg", gps={1: "N", 2: (50.0, 5.0, 10.0 + k), 3: "E",
                                                 4: (14.0, 25.0, 0.0), 5: b"\x00", 6: 300.0 + k})
    assert bpy.ops.pglab.import_images(directory=str(folder), image_planes=True) == {'FINISHED'}
    scene = bpy.context.scene
    q = project_from_scene(scene)
    assert sorted(q.images) == ["DSC_0.jpg", "DSC_1.jpg", "DSC_2.jpg"] and len(q.cameras) == 1
    cam = next(iter(q.cameras.values()))
    assert cam.f == pytest.approx(28 / 36 * 320)  # 35 mm equivalent
    coll = bpy.data.collections["PGLab Cameras"]
    cams = [o for o in coll.objects if o.type == 'CAMERA']
    planes = [o for o in coll.objects if o.get("pglab_plane")]
    assert len(cams) == 3 and len(planes) == 3
    for obj in cams:
        assert obj.data.lens == pytest.approx(cam.f / 320 * 36)
        assert obj.data.shift_x == pytest.approx(0.0) and obj.data.show_background_images
        bg = obj.data.background_images[0].image
        assert bg["pglab_image"] == obj["pglab_image"]
        assert not obj.hide_viewport  # GPS gives a position (ENU metres)
        np.testing.assert_allclose(np.array(obj.matrix_world)[:3, 3],
                                   q.images[obj["pglab_image"]].X0 - np.array([float(v) for v in scene.pglab.origin_repr.split()]),
                                   atol=1e-4)
    for pl in planes:
        assert pl.parent is not None and pl.data.materials[0].node_tree.nodes.get("Image Texture").image is not None
    assert len(bpy.data.images) == 3
    assert scene.pglab.images["DSC_1.jpg"].filepath == str(folder / "DSC_1.jpg")
    assert '"enu"' in scene.pglab.frame_json
    # importing the same photos again adds nothing and fails cleanly
    before = (_data_counts(), _pg_state(scene))
    with pytest.raises(RuntimeError, match="already in the project"):
        bpy.ops.pglab.import_images(directory=str(folder))
    assert (_data_counts(), _pg_state(scene)) == before
    with pytest.raises(RuntimeError, match="the photo folder does not exist: choose the folder of the photos"):
        bpy.ops.pglab.import_images(directory=str(tmp_path / "nope"))
    # the planes' photo materials are PGLab's: rebuilt without leftovers, removed by Clear; a
    # material of the user's on a plane stays
    from addon.scene_project import store_project
    plane_mats = {m.name for m in bpy.data.materials if m.get("pglab_plane")}
    assert len(plane_mats) == 3
    store_project(scene, project_from_scene(scene), image_planes=True)
    assert len([m for m in bpy.data.materials if m.get("pglab_plane")]) == 3
    assert len(bpy.data.materials) == 3
    mine = bpy.data.materials.new("mine")
    next(o for o in coll.objects if o.get("pglab_plane")).data.materials.append(mine)
    assert bpy.ops.pglab.clear() == {'FINISHED'}
    assert [m.name for m in bpy.data.materials] == ["mine"]


# ------------------------------------------------------------------------------ measure
@pytest.fixture(scope="module")
def relief_pair():
    """Two 320×240 photos of the textured relief slab (engine.synthetic), rendered once."""
    from engine.geometry.camera import Camera
    from engine.synthetic import look_at, relief_surface, render

    surf = relief_surface(seed=5)
    cam = Camera("syn", 320, 240, 420.0, 160.0, 120.0)
    target = surf.point(np.array(0.5), np.array(0.7))
    poses = {}
    imgs = {}
    for iid, dx in (("S00", -0.35), ("S01", 0.35)):
        X0 = target + np.array([dx, -2.0, 0.1])
        R = look_at(X0, target)
        poses[iid] = (R, X0)
        imgs[iid] = render(surf, cam, R, X0, supersample=1).image
    return surf, cam, poses, imgs


def test_measure_point_lsm_in_other_photo(blender, tmp_path, relief_pair):
    import json
    from PIL import Image as PILImage
    from engine.geometry.collinearity import project_pixels
    from engine.project import Image, ObjectPoint, Project
    from engine.geometry.rotation import opk_from_matrix
    from addon.scene_project import project_from_scene, store_project

    surf, cam, poses, imgs = relief_pair
    X = surf.point(np.array(0.45), np.array(0.72))
    p = Project(cameras={"syn": cam})
    paths = {}
    for iid, (R, X0) in poses.items():
        p.images[iid] = Image(iid, "syn", f"{iid}.png", X0=X0, opk=np.array(opk_from_matrix(R)))
        paths[iid] = str(tmp_path / f"{iid}.png")
        PILImage.fromarray(imgs[iid]).save(paths[iid])
    p.points["M1"] = ObjectPoint("M1", X.copy(), np.full(3, 0.001), "control")
    store_project(bpy.context.scene, p, filepaths=paths)
    uv0 = project_pixels(cam, *poses["S00"], X[None])[0]
    uv1 = project_pixels(cam, *poses["S01"], X[None])[0]
    assert bpy.ops.pglab.measure_point(image="S00", point="M1", u=uv0[0], v=uv0[1], method="lsm") == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    obs = {o.image: o.uv for o in q.observations if o.point == "M1"}
    np.testing.assert_allclose(obs["S00"], uv0, atol=1e-9)
    assert "S01" in obs and np.linalg.norm(obs["S01"] - uv1) < 0.5  # LSM on 320×240 renders
    # exactly what the engine's measure_point gives on the same input
    import copy
    from engine.measurement.measure import measure_point
    from engine.project import Observation
    ref = copy.deepcopy(p)
    ref.observations.append(Observation("S00", "M1", uv0.copy(), np.array([0.5, 0.5])))
    from engine.workflows.photos import grey_from_rgb  # the engine's one grey scale (0–255)
    grey = {k: grey_from_rgb(np.asarray(PILImage.open(v).convert("RGB"))) for k, v in paths.items()}
    r = measure_point(ref, "M1", grey.__getitem__, reference="S00", method="lsm")
    np.testing.assert_allclose(obs["S01"], r.rows[0]["uv"], atol=1e-9)
    pred = json.loads(bpy.context.scene.pglab["pglab_predictions"])
    assert pred["point"] == "M1" and pred["rows"][0]["image"] == "S01"
    assert np.linalg.norm(np.array(pred["rows"][0]["predicted_uv"]) - uv1) < 1e-6
    # a new point without coordinates: stored, no prediction possible yet
    assert bpy.ops.pglab.measure_point(image="S01", u=100.0, v=80.0, method="none") == {'FINISHED'}
    assert "P1" in bpy.context.scene.pglab.points
    with pytest.raises(RuntimeError, match="outside the 320x240 photo"):
        bpy.ops.pglab.measure_point(image="S01", u=400.0, v=80.0)


def test_failure_inside_store_restores_project_and_objects(blender, tmp_path, monkeypatch):
    """A failure after the scene was partly written (here: the object update) restores it."""
    import addon.scene_project as sp

    p, _ = _synthetic()
    _store(p)
    scene = bpy.context.scene
    names = sorted(o.name for o in bpy.data.objects)
    before = _pg_state(scene)
    real = sp.update_objects
    calls = []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("simulated failure while updating the objects")
        return real(*a, **k)

    monkeypatch.setattr(sp, "update_objects", failing)
    f = tmp_path / "gcp.csv"
    f.write_text("Z1,4213001.0,3182002.0,251.0\nZ2,4213002.0,3182003.0,252.0\n")
    with pytest.raises(RuntimeError, match="simulated failure"):
        bpy.ops.pglab.import_control_points(filepath=str(f))
    assert len(calls) == 2  # the failing update, then the rebuild of the old state
    assert _pg_state(scene) == before
    assert sorted(o.name for o in bpy.data.objects) == names


def test_import_images_from_file_list(blender, tmp_path):
    folder = tmp_path / "pics"
    folder.mkdir()
    for k in range(2):
        _exif_jpeg(folder / f"A{k}.jpg", size=(240, 320))  # portrait, no GPS
    res = bpy.ops.pglab.import_images(directory=str(folder), files=[{"name": "A1.jpg"}])
    assert res == {'FINISHED'}
    pg = bpy.context.scene.pglab
    assert [im.name for im in pg.images] == ["A1.jpg"]
    obj = bpy.data.collections["PGLab Cameras"].objects["A1.jpg"]
    assert obj.hide_viewport and not obj["pglab_oriented"]  # no position yet
    assert obj.data.lens == pytest.approx(28 / 36 * 320 / 240 * 36)  # f from the long side
    assert obj.data.sensor_height == pytest.approx(36 * 320 / 240)
    assert bpy.ops.pglab.import_images(directory=str(folder), files=[{"name": "A0.jpg"}]) == {'FINISHED'}
    assert [im.name for im in pg.images] == ["A1.jpg", "A0.jpg"] and len(pg.cameras) == 1


class _FakeWorkspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


@pytest.mark.pycolmap
def test_sfm_with_pycolmap_on_three_sceaux_photos(blender, sceaux_images):
    """Real SfM (pycolmap) from the panel operator on a tiny input: 3 photos at 480 px."""
    pytest.importorskip("pycolmap")
    folder = sceaux_images
    import pycolmap
    from addon.scene_project import project_from_scene
    pycolmap.logging.minloglevel = 2
    names = sorted(p.name for p in folder.glob("*.JPG"))[:3]
    assert bpy.ops.pglab.import_images(directory=str(folder), files=[{"name": n} for n in names]) == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="sfm", max_image_size=480) == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    assert sorted(q.images) == names and all(im.oriented for im in q.images.values())
    assert _assert_cameras_match_engine(bpy.context.scene, q) == 3
    res = bpy.context.scene.pglab.result
    assert res.method == "sfm" and 0.2 < res.sigma0 < 1.5
    assert sum(1 for p in q.points.values() if p.role == "tie" and p.XYZ is not None) > 200
    assert "not georeferenced" in res.warnings
    for im in bpy.context.scene.pglab.images:  # photos stay linked for the Image Editor / textures
        assert im.filepath.endswith(im.name)


def test_measure_click_maps_image_editor_position_to_pixels(blender):
    """The click path of pglab.measure_point: window → view (normalised, y up) → pixel (v down)."""
    from addon.ops_measure import PGLAB_OT_measure_point as M
    from addon import ui

    image = SimpleNamespace(size=(320, 240), get=lambda k, d=None: "S00" if k == "pglab_image" else d,
                            filepath="", name="S00.png")
    region = SimpleNamespace(type='WINDOW', x=10, y=20, width=200, height=100,
                             view2d=SimpleNamespace(region_to_view=lambda x, y: (x / 200.0, y / 100.0)))
    area = SimpleNamespace(type='IMAGE_EDITOR', regions=[SimpleNamespace(type='HEADER', x=0, y=0, width=5,
                                                                            height=5), region],
                           spaces=SimpleNamespace(active=SimpleNamespace(image=image)))
    assert M._uv_at(area, image, 10 + 50, 20 + 25) == (0.25 * 320, 0.75 * 240)
    assert M._uv_at(area, image, 5, 5) is None  # not over the photo

    p, _ = _synthetic()
    _store(p)
    calls = []
    op = SimpleNamespace(u=-1.0, v=-1.0, image="", _area=area, _uv_at=M._uv_at,
                         execute=lambda ctx: calls.append((op.u, op.v, op.image)) or {'FINISHED'})
    ws = _FakeWorkspace()
    ctx = SimpleNamespace(scene=bpy.context.scene, workspace=ws)
    ev = SimpleNamespace(type='LEFTMOUSE', value='PRESS', mouse_x=5, mouse_y=5)
    assert M.modal(op, ctx, ev) == {'PASS_THROUGH'} and not calls
    ev.mouse_x, ev.mouse_y = 10 + 100, 20 + 50
    assert M.modal(op, ctx, ev) == {'FINISHED'}
    assert calls == [(160.0, 120.0, "")] and ws.texts[-1] is None  # "S00" is not a project image
    assert M.modal(op, ctx, SimpleNamespace(type='ESC', value='PRESS')) == {'CANCELLED'}

    # the Image Editor panel draws the point field, the refine method and the button
    log = []
    ui.PGLAB_PT_image_measure.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert ("prop", "measure_point_id") in log and ("operator", "pglab.measure_point") in log


def test_import_project_links_photos_from_images_folder(blender, tmp_path):
    from engine.io.project_csv import write_project as write_engine_project

    p, truth = _synthetic()
    folder = tmp_path / "proj"
    write_engine_project(p, folder)
    paths = _photos(folder / "images", list(truth))
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    pg = bpy.context.scene.pglab
    for iid in truth:
        assert pg.images[iid].filepath == paths[iid]
        cam = bpy.data.collections["PGLab Cameras"].objects[iid]
        assert cam.data.background_images[0].image["pglab_image"] == iid
    assert len(bpy.data.images) == 3


def test_gcp_list_converted_to_the_photos_gps_frame(blender, tmp_path):
    """Photos with GPS define a local ENU frame; WGS84 GCPs are brought into it."""
    from addon.scene_project import project_from_scene

    folder = tmp_path / "photos"
    folder.mkdir()
    for k in range(2):
        _exif_jpeg(folder / f"D{k}.jpg", gps={1: "N", 2: (50.0, 5.0, 10.0 + k), 3: "E",
                                               4: (14.0, 25.0, 0.0), 5: b"\x00", 6: 300.0})
    assert bpy.ops.pglab.import_images(directory=str(folder)) == {'FINISHED'}
    lat0 = 50 + 5 / 60 + 10 / 3600
    f = tmp_path / "gcp_list.txt"
    f.write_text("WGS84\n"
                 f"{14 + 25 / 60!r} {lat0!r} 300.0 100 100 D0.jpg A\n"
                 f"{14 + 25 / 60!r} {lat0 + 1e-4!r} 290.0 120 100 D0.jpg B\n")
    assert bpy.ops.pglab.import_control_points(filepath=str(f)) == {'FINISHED'}
    q = project_from_scene(bpy.context.scene)
    # A is at D0's GPS position; B ~11.1 m north of it and 10 m lower
    np.testing.assert_allclose(q.points["A"].XYZ, q.images["D0.jpg"].X0, atol=1e-3)
    d = q.points["B"].XYZ - q.points["A"].XYZ
    assert abs(d[0]) < 0.01 and 11.0 < d[1] < 11.2 and abs(d[2] + 10.0) < 0.01
    assert len([o for o in q.observations if o.image == "D0.jpg"]) == 2
