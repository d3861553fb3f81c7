"""Values the scene cannot hold are refused before any Blender data is built
(:func:`addon.scene_project.check_project`): non-finite numbers, photo sizes outside
1 … 65536 px, camera centres and points farther than 10⁷ m from the scene origin (float32
matrices; 10³⁰⁸ would overflow to inf).  The scene stays exactly as it was (the fingerprint of
tests/test_addon_guard.py)."""
from __future__ import annotations

import copy
import dataclasses
import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import CAMERAS, IMAGES, POINTS, _synthetic, write_project  # noqa: E402
from test_addon_guard import _assert_same, _scene_state  # noqa: E402


@pytest.fixture
def imported(blender, tmp_path):
    """The scene after importing the project of tests/test_addon.py; returns its folder."""
    good = write_project(tmp_path / "good")
    assert bpy.ops.pglab.import_project(directory=str(good)) == {'FINISHED'}
    return good


def _variant(tmp_path, name, good, cameras=CAMERAS, images=IMAGES, points=POINTS):
    with np.errstate(over="ignore", invalid="ignore"):  # its own observations are replaced
        folder = write_project(tmp_path / name, cameras=cameras, images=images, points=points)
    shutil.copy(good / "observations.csv", folder / "observations.csv")  # the good measurements
    return folder


def _state():
    bpy.context.view_layer.update()  # matrix_world of objects made since the last update
    return _scene_state()


def _refused(call, match, status="Failed: cannot put the project into the scene: "):
    before = _state()
    with pytest.raises(RuntimeError, match=match):
        call()
    _assert_same(_scene_state(), before)
    assert bpy.context.scene.pglab.status.startswith(status)


# what the engine's reader already refuses (engine.io.limits) never reaches the add-on's check
READ_REFUSED = "Failed: "


def test_import_camera_width_1e20_is_refused(imported, tmp_path):
    cams = [("land", 1e20, 3000, 3500.0, 2123.5, 1422.25), CAMERAS[1]]
    folder = _variant(tmp_path, "wide", imported, cameras=cams)
    _refused(lambda: bpy.ops.pglab.import_project(directory=str(folder)),
             r"cameras\.csv:2: width: image size 100000000000000000000 is not an integer in \[1, 1000000\] px",
             status=READ_REFUSED)
    assert bpy.path.abspath(bpy.context.scene.pglab.project_path) == str(imported)


def test_import_camera_beyond_the_reader_limit_is_refused(imported, tmp_path):
    ims = [("IMG_1", "land", "img1.jpg", 1e308, 3182020.75, 377.5, 2.5, -3.0, 30.0)] + list(IMAGES[1:])
    folder = _variant(tmp_path, "far", imported, images=ims)
    _refused(lambda: bpy.ops.pglab.import_project(directory=str(folder)),
             r"images\.csv:2: X0: 1e\+308 is outside the accepted range ±1e\+08", status=READ_REFUSED)
    assert bpy.path.abspath(bpy.context.scene.pglab.project_path) == str(imported)


def test_import_camera_far_from_the_origin_is_refused(imported, tmp_path):
    ims = [("IMG_1", "land", "img1.jpg", 4213000.0 + 1.2e7, 3182020.75, 377.5, 2.5, -3.0, 30.0)] + list(IMAGES[1:])
    folder = _variant(tmp_path, "far", imported, images=ims)
    _refused(lambda: bpy.ops.pglab.import_project(directory=str(folder)),
             r"image IMG_1: X0 lies 1\.2e\+07 m from the scene origin \(4213000, 3182000, 0\), "
             r"more than the 1e\+07 m Blender can place")


def test_import_within_the_limit_places_finite_matrices(imported, tmp_path):
    X0 = 4213000.0 + 9.0e6
    ims = [("IMG_1", "land", "img1.jpg", X0, 3182020.75, 377.5, 2.5, -3.0, 30.0)] + list(IMAGES[1:])
    folder = _variant(tmp_path, "wide_block", imported, images=ims)
    assert bpy.ops.pglab.import_project(directory=str(folder)) == {'FINISHED'}
    M = np.array(bpy.data.objects["IMG_1"].matrix_world)
    assert np.all(np.isfinite(M)) and M[0, 3] == pytest.approx(9.0e6, abs=1.0)  # float32: 1 m spacing
    for obj in bpy.data.objects:
        assert np.all(np.isfinite(np.array(obj.matrix_world))), obj.name


def _corrupt(what):
    def nan_f(p):
        p.cameras["cam"] = dataclasses.replace(p.cameras["cam"], f=float("nan"))

    def zero_f(p):
        p.cameras["cam"] = dataclasses.replace(p.cameras["cam"], f=0.0)

    def lens(p):
        p.cameras["cam"] = dataclasses.replace(p.cameras["cam"], f=50.0)  # 0.6 mm: a 176° view

    def shift(p):
        p.cameras["cam"] = dataclasses.replace(p.cameras["cam"], cx=4.0e5)

    def height(p):
        p.cameras["cam"] = dataclasses.replace(p.cameras["cam"], height=70000)

    def opk(p):
        p.images["IMG_1"].opk = np.array([0.0, np.nan, 0.0])

    def x0_inf(p):
        p.images["IMG_1"].X0 = np.array([np.inf, 0.0, 0.0])

    def tie_nan(p):
        p.points["T1"].XYZ = np.array([4213010.0, np.nan, 250.0])

    def uv(p):
        p.observations[3].uv = np.array([np.nan, 10.0])

    def distance(p):
        from engine.project import Distance
        p.distances.append(Distance("G01", "G02", float("inf")))

    cases = {"nan_f": (nan_f, r"camera cam: interior orientation \(nan, "),
             "zero_f": (zero_f, "camera cam: principal distance f = 0 px is not positive"),
             "lens": (lens, "camera cam: f = 50 px on a 3000 px wide photo is a 0.6 mm lens, outside the "
                            "1 … 1e[+]06 mm of a Blender camera"),
             "shift": (shift, r"camera cam: the principal point \(400000, 990\.25\) px is more than 100 photo widths"),
             "height": (height, "camera cam: height 70000 px is not a whole number of 1 … 65536 px"),
             "opk": (opk, r"image IMG_1: opk \(0, nan, 0\) is not finite"),
             "x0_inf": (x0_inf, r"image IMG_1: X0 \(inf, 0, 0\) is not finite"),
             "tie_nan": (tie_nan, r"point T1: XYZ \(4\.21301e\+06, nan, 250\) is not finite"),
             "uv": (uv, r"observation IMG_1/G04: \(nan, 10\) is not finite"),
             "distance": (distance, r"distance G01-G02: \(inf\) is not finite")}
    return cases[what]


@pytest.mark.parametrize("what", ["nan_f", "zero_f", "lens", "shift", "height", "opk", "x0_inf", "tie_nan", "uv", "distance"])
def test_non_finite_values_are_refused_before_blender_data(blender, what):
    from addon.guard import UserError
    from addon.scene_project import store_project
    p, truth = _synthetic()
    for iid, (R, X0) in truth.items():  # oriented (the truth)
        from engine.geometry.rotation import opk_from_matrix
        p.images[iid].X0, p.images[iid].opk = X0.copy(), np.array(opk_from_matrix(R))
    store_project(bpy.context.scene, copy.deepcopy(p))
    change, match = _corrupt(what)
    change(p)
    before = _state()
    with pytest.raises(UserError, match=match):
        store_project(bpy.context.scene, p)
    _assert_same(_scene_state(), before)


def test_an_orientation_result_with_inf_is_not_stored(blender, monkeypatch):
    """The engine's result is checked like an import: an orientation that put a camera at inf
    is refused with the scene unchanged."""
    import engine.workflows.orient as wo
    from addon.scene_project import store_project
    p, _ = _synthetic()
    store_project(bpy.context.scene, p)
    real = wo.orient_project

    def diverged(project, method, options=None, progress=None, **kw):
        out = real(project, method, options, progress, **kw)
        out.project.images["IMG_2"].X0 = np.full(3, np.inf)
        return out

    monkeypatch.setattr(wo, "orient_project", diverged)
    _refused(lambda: bpy.ops.pglab.orient(method="resection"), r"image IMG_2: X0 \(inf, inf, inf\) is not finite")


def test_partial_control_with_nan_axes_is_accepted_and_the_outlier_named_first(blender):
    from addon.guard import UserError
    from addon.scene_project import store_project
    p, _ = _synthetic()
    p.points["G01"].XYZ = np.array([4213010.0, 3182030.0, np.nan])  # XY-only control
    p.points["G01"].sigma = np.array([0.01, 0.01, np.inf])
    q = copy.deepcopy(p)
    q.points["G02"].XYZ = np.array([4.0e12, 3182030.0, 250.0])  # a blunder in a fresh scene
    before = _state()
    with pytest.raises(UserError, match=r"^cannot put the project into the scene: point G02: XYZ lies 2e\+12 m"):
        store_project(bpy.context.scene, q)
    _assert_same(_scene_state(), before)
    counts = store_project(bpy.context.scene, p)
    assert counts["control"] == 12  # control and check points
    assert np.all(np.isfinite(np.array(bpy.data.objects["G01"].matrix_world)))
