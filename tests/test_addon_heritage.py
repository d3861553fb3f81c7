"""Issue 14 — heritage documentation without surveyed control, the add-on side (pip ``bpy``).

Photos without EXIF in any format SfM reads (PNG, TIFF, any case) and readable camera names;
the camera editor (focal length in mm or px, principal point, distortion, per-camera
self-calibration flags into the bundle options); the bundle's datum choice (a block without
control and GNSS adjusts as a free network, with scale bars as a fixed image scaled by them);
scale bars; the local frame (three points, levelled) moving the whole scene and its undo;
distance measurements; orthos of the model only (Inspect drawings never rendered) with the
ellipsoid exaggeration following the block size; messages naming the next step.

The block: the survey-size synthetic block of tests/test_addon.py (12 targets, convergent
photos) put into an arbitrary similarity frame (scale 0.05, as SfM leaves it) with every point
a tie point — what SfM gives for a heritage object without control.
"""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import _assert_cameras_match_engine, _store, _synthetic  # noqa: E402
from test_addon_guard import _assert_same, _scene_state  # noqa: E402

#: the arbitrary frame of the "SfM" block: X' = S (X − C) Qᵀ + T
S, C, T = 0.05, np.array([4213012.5, 3182034.25, 250.0]), np.array([1.0, 2.0, 3.0])


def _sfm_frame(X):
    from engine.geometry.rotation import matrix_from_opk
    Q = matrix_from_opk(0.3, -0.2, 1.1)
    return S * (np.asarray(X, float) - C) @ Q.T + T


def _free_block(noise_px=0.0, n_images=4):
    """The synthetic block oriented in the arbitrary frame, all 12 targets as tie points with
    coordinates (the tie points without coordinates dropped); returns (project, world XYZ)."""
    from engine.geometry.rotation import matrix_from_opk, opk_from_matrix
    p, truth = _synthetic(noise_px=noise_px, n_images=n_images)
    Q = matrix_from_opk(0.3, -0.2, 1.1)
    world = {pid: pt.XYZ.copy() for pid, pt in p.points.items() if pt.XYZ is not None}
    for iid, (R, X0) in truth.items():
        p.images[iid].X0 = _sfm_frame(X0)
        p.images[iid].opk = np.array(opk_from_matrix(Q @ R))
    for pid in list(p.points):
        if pid not in world:
            del p.points[pid]
        else:
            pt = p.points[pid]
            pt.role, pt.sigma, pt.XYZ = "tie", None, _sfm_frame(world[pid])
    p.observations = [o for o in p.observations if o.point in world]
    return p, world


def _state():
    """The scene fingerprint of tests/test_addon_guard.py, objects evaluated first."""
    bpy.context.view_layer.update()
    return _scene_state()


def _project():
    from addon.scene_project import project_from_scene
    return project_from_scene(bpy.context.scene)


def _dist(P, a, b):
    return float(np.linalg.norm(np.asarray(P[a]) - np.asarray(P[b])))


# ------------------------------------------------------------------------------ 1 images
def _png(path, size, rgb=(120, 90, 60)):
    from PIL import Image as PILImage
    rng = np.random.default_rng(len(str(path)))
    a = np.clip(np.array(rgb) + rng.integers(-20, 20, (size[1], size[0], 3)), 0, 255).astype(np.uint8)
    PILImage.fromarray(a).save(path)


def test_import_png_tiff_folder_without_exif_readable_cameras_and_next_step(blender, tmp_path):
    from addon import api
    folder = tmp_path / "photos"
    folder.mkdir()
    _png(folder / "a.png", (64, 48))
    _png(folder / "b.PNG", (64, 48))
    _png(folder / "c.tiff", (80, 60))
    (folder / "notes.txt").write_text("not a photo\n")
    api.import_images(folder)
    pg = bpy.context.scene.pglab
    assert [im.name for im in pg.images] == ["a.png", "b.PNG", "c.tiff"]
    assert sorted(c.name for c in pg.cameras) == ["camera 1 (64×48)", "camera 2 (80×60)"]
    assert pg.images["c.tiff"].camera == "camera 2 (80×60)"
    # photos without control: Orient defaults to SfM; the message names the next step
    assert pg.settings.orient_method == "sfm"
    assert "next: check the cameras (1 Images), then 3 Orient with SfM" in pg.status
    # photos of a size imported before join its camera
    more = tmp_path / "more"
    more.mkdir()
    _png(more / "d.png", (64, 48))
    api.import_images(more)
    assert pg.images["d.png"].camera == "camera 1 (64×48)" and len(pg.cameras) == 2
    # a folder without photos: the error names the formats and what to do; scene unchanged
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("x\n")
    before = _state()
    with pytest.raises(api.OperatorError, match=r"no photos \(\.jpg \.jpeg \.png \.tif \.tiff \.bmp \.ppm \.pgm, any case\) in "
                                                r"the folder: choose the folder of the photos"):
        api.import_images(empty)
    _assert_same(_state(), before)


def test_camera_editor_mm_px_principal_point_distortion_and_calibration_flags(blender, monkeypatch):
    from addon import api
    import engine.workflows.orient as wo
    p, _ = _synthetic(noise_px=0.2)
    _store(p)
    cam = api.edit_camera("cam", focal_mm=24.0, sensor_width_mm=36.0)
    assert cam["f"] == pytest.approx(24.0 / 36.0 * 3000, rel=1e-12)
    assert cam["pixel_size_mm"] == pytest.approx(36.0 / 3000, rel=1e-12)
    assert (cam["cx"], cam["cy"]) == (1510.5, 990.25)  # not given: unchanged
    obj = bpy.data.objects["IMG_1"]
    assert obj.data.lens == pytest.approx(24.0, rel=1e-6)  # the Blender camera follows
    cam = api.edit_camera("cam", f_px=2500.0, cx=1500.0, cy=1000.0, k1=-0.05, p2=1e-4, calibrate="f,cx,cy,k1")
    assert (cam["f"], cam["cx"], cam["cy"], cam["k1"], cam["k2"], cam["p2"]) == (2500.0, 1500.0, 1000.0, -0.05, 0.0,
                                                                                   1e-4)
    item = bpy.context.scene.pglab.cameras["cam"]
    assert (item.calib_f, item.calib_pp, item.calib_k1, item.calib_k2, item.calib_p) == (True, True, True, False,
                                                                                         False)
    # the flags go into the bundle options, per camera, with the Orient panel's list
    seen = []
    real = wo.orient_project

    def spy(project, method, options=None, progress=None, **kw):
        seen.append(options.bundle.self_calibrate)
        return real(project, method, options, progress, **kw)

    monkeypatch.setattr(wo, "orient_project", spy)
    api.orient("bundle", self_calibrate="k2")
    assert seen == [{"cam": ("k2", "f", "cx", "cy", "k1")}]
    api.edit_camera("cam", calibrate="")
    api.orient("bundle")
    assert seen[-1] == ()
    # bad values: the message says what to give; the scene is unchanged
    before = _state()
    with pytest.raises(api.OperatorError, match="principal distance must be positive"):
        api.edit_camera("cam", f_px=0.0)
    with pytest.raises(api.OperatorError, match=r"unknown camera 'nope' \(the scene has cam\)"):
        api.edit_camera("nope", f_px=100.0)
    with pytest.raises(api.OperatorError, match="b1 cannot be set per camera"):
        api.edit_camera("cam", calibrate="f,b1")
    _assert_same(_state(), before)


# ------------------------------------------------------------------------------ 2/3 datum, scale bars
def test_bundle_without_control_is_a_free_network_then_scale_bars_give_the_scale(blender, tmp_path):
    from addon import api
    from addon.scene_project import scene_counts
    p, world = _free_block(noise_px=0.2)
    _store(p)
    assert not scene_counts(bpy.context.scene)["scaled"]
    from types import SimpleNamespace
    from addon import ui
    from test_addon import _RecordingLayout
    log = []
    ui.PGLAB_PT_orient.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert ("label", "Scale: unscaled — add a scale bar (2 Control) or control points") in log
    # an export says its lengths are not metres yet
    P = _project().point_coordinates()
    tri = _user_triangle([P["G01"], P["G02"], P["G03"]], api.scene_origin())
    assert api.export_model(tmp_path / "m.obj", objects=[tri], write_report=False)["scaled"] is False
    res = api.orient("bundle")  # datum automatic: no control, no GNSS → free network instead of "no datum"
    assert res["datum"] == "free" and 0.2 < res["sigma0"] < 2.0  # noise 0.2 px, σ 0.5 px
    status = bpy.context.scene.pglab.status
    assert "4 of 4 cameras oriented" in status and "free network" in status and "lengths are unscaled" in status
    res = api.orient("bundle", datum="free")  # chosen explicitly: the status says so too
    assert res["datum"] == "free" and "free network without control, GNSS or scale bar: lengths are unscaled" \
        in bpy.context.scene.pglab.status
    # a scale bar G01–G02 of the true length: the bundle scales the block by it (fixed image)
    d12 = _dist(world, "G01", "G02")
    api.add_scale_bar("G01", "G02", d12, 0.0005)
    pg = bpy.context.scene.pglab
    assert [(d.point1, d.point2, d.distance, d.sigma) for d in pg.distances] == \
        [("G01", "G02", pytest.approx(d12, rel=1e-6), pytest.approx(0.0005, rel=1e-6))]
    assert scene_counts(bpy.context.scene)["scaled"]
    assert api.export_model(tmp_path / "m.obj", objects=[tri], write_report=False)["scaled"] is True
    res = api.orient("bundle")
    assert res["datum"] == "fixed_image" and "fixed image, scaled by the scale bars" in pg.status
    q = _project().point_coordinates()
    assert _dist(q, "G01", "G02") == pytest.approx(d12, abs=2e-3)
    for a, b in (("G03", "G07"), ("G05", "G10"), ("G04", "G12")):  # other lengths: true to 1/1000
        assert _dist(q, a, b) == pytest.approx(_dist(world, a, b), rel=1e-3)
    # the panels: the scale-bar list (editable, removable), "Scale: known", the local frame,
    # the distance measurements, the ortho's object choice
    logs = {}
    for cls in (ui.PGLAB_PT_control, ui.PGLAB_PT_orient, ui.PGLAB_PT_inspect, ui.PGLAB_PT_ortho):
        logs[cls.__name__] = log = []
        cls.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
    assert {("template_list", "PGLAB_UL_distances"), ("operator", "pglab.remove_scale_bar"),
            ("prop_search", "point_a"), ("prop", "bar_distance")} <= set(logs["PGLAB_PT_control"])
    assert {("label", "Scale: known (control, GNSS or scale bars)"), ("prop_search", "frame_origin"),
            ("operator", "pglab.set_local_frame")} <= set(logs["PGLAB_PT_orient"])
    assert ("operator", "pglab.measure_distance") in logs["PGLAB_PT_inspect"]
    assert ("prop", "objects") in logs["PGLAB_PT_ortho"]
    log = []
    ui.PGLAB_UL_distances.draw_item(None, bpy.context, _RecordingLayout(log), pg, pg.distances[0], 0, pg,
                                    "active_distance_index")
    assert log == [("label", "G01–G02"), ("prop", "distance"), ("prop", "sigma")]
    # the project's distances are written to distances.csv
    api.export_project(tmp_path / "out")
    assert "G01,G02" in (tmp_path / "out" / "distances.csv").read_text()
    # edited in the panel's list (float32 view of the float64 text), replaced, removed
    pg.distances[0].distance = 12.5
    assert pg.distances[0].value_repr == "12.5"
    api.add_scale_bar("G02", "G01", 12.0, 0.001)
    assert len(pg.distances) == 1 and pg.distances[0].distance == 12.0
    before = _state()
    with pytest.raises(api.OperatorError, match=r"unknown point 'NOPE': measure it in the photos first"):
        api.add_scale_bar("G01", "NOPE", 1.0)
    with pytest.raises(api.OperatorError, match="select exactly two point empties"):
        api.add_scale_bar("", "", 1.0)
    with pytest.raises(api.OperatorError, match="the distance G01–G03 must be a positive length"):
        api.add_scale_bar("G01", "G03", 0.0)
    with pytest.raises(api.OperatorError, match=r"but no control point is observed.*: measure control points "
                                                r"\(2 Control\), or choose Datum Free Network"):
        api.orient("bundle", datum="control")
    _assert_same(_state(), before)
    api.remove_scale_bar(0)
    assert len(pg.distances) == 0


def test_resection_without_control_names_the_next_step(blender):
    from addon import api
    p, _ = _free_block()
    for im in p.images.values():
        im.X0 = im.opk = None
    _store(p)
    before = _state()
    with pytest.raises(api.OperatorError, match=r"no photo has measured control points: measure control points "
                                                r"\(2 Control\), or choose Method SfM for photos without control"):
        api.orient("resection")
    _assert_same(_state(), before)


def test_sfm_reports_what_happened_and_the_next_step(blender, tmp_path, monkeypatch):
    """Photos without control: SfM (mocked COLMAP) in the free frame; the message counts the
    oriented photos and the matched pairs, says "unscaled" and the panel moves on to the bundle."""
    import engine.sfm.reconstruction as rec
    from addon import api
    from addon.scene_project import store_project
    from engine.project import Image
    from test_addon import _fake_sfm_factory, _photos
    p, truth = _synthetic()
    for pt in p.points.values():
        pt.role, pt.XYZ, pt.sigma = "tie", None, None
    p.images["IMG_9"] = Image("IMG_9", "cam", "IMG_9.jpg")
    paths = _photos(tmp_path / "photos", list(truth) + ["IMG_9"])
    store_project(bpy.context.scene, p, filepaths=paths)
    ties = C + np.random.default_rng(3).uniform(-15, 15, (20, 3))
    fake = _fake_sfm_factory(truth, ties, [])

    def run(paths, options):
        r = fake(paths, options)
        r.stats, r.unregistered = {"n_verified_pairs": 3}, ["IMG_9.jpg"]
        return r

    monkeypatch.setattr(rec, "run_sfm", run)
    st = bpy.context.scene.pglab.settings
    st.orient_method = "sfm"
    api.orient("sfm")
    status = bpy.context.scene.pglab.status
    assert "3 of 4 cameras oriented, 3 photo pairs matched (not oriented: IMG_9.jpg)" in status
    assert "unscaled (free SfM frame): add a scale bar or control, then Bundle Adjustment" in status
    assert st.orient_method == "bundle"


# ------------------------------------------------------------------------------ 4 local frame
def _user_triangle(points, origin):
    """A mesh of the user's through three world points (Blender = world − origin)."""
    from addon.ops_inspect import mesh_from_arrays
    me = mesh_from_arrays("wall", np.array(points) - origin, faces=[[0, 1, 2]])
    obj = bpy.data.objects.new("wall", me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def test_local_frame_three_points_moves_the_whole_scene_and_undo_goes_back(blender):
    from addon import api
    from addon.ops_inspect import world_vertices
    p, _ = _free_block(noise_px=0.2)
    _store(p)
    api.orient("bundle")
    scene = bpy.context.scene
    origin0, before = scene.pglab.origin_repr, _project()
    P0 = before.point_coordinates()
    wall = _user_triangle([P0["G05"], P0["G06"], P0["G07"]], api.scene_origin())
    scene.pglab.frame_json = '{"type": "enu", "origin": [50.0, 14.0, 300.0]}'
    M = api.set_local_frame("G01", "G02", "G03")
    assert '"type": "local"' in scene.pglab.frame_json
    q = _project()
    P = q.point_coordinates()
    np.testing.assert_allclose(P["G01"], 0.0, atol=1e-12)
    assert P["G02"][0] > 0 and abs(P["G02"][1]) < 1e-12 and abs(P["G02"][2]) < 1e-12
    assert P["G03"][1] > 0 and abs(P["G03"][2]) < 1e-12
    for a, b in (("G04", "G09"), ("G05", "G11")):  # a rigid frame: lengths unchanged
        assert _dist(P, a, b) == pytest.approx(_dist(P0, a, b), rel=1e-12)
    np.testing.assert_allclose(M[:3, :3] @ P0["G08"] + M[:3, 3], P["G08"], atol=1e-12)
    assert _assert_cameras_match_engine(scene, q) == 4
    np.testing.assert_allclose(api.scene_origin(), 0.0)  # the new frame is small: origin 0
    # the user's mesh followed (float32 vertices: to 1e-5 of the 2.5 m block)
    np.testing.assert_allclose(world_vertices(wall, api.scene_origin()), [P["G05"], P["G06"], P["G07"]], atol=1e-5)
    assert scene.pglab.result.method == ""  # the old frame's result is forgotten
    assert "next: 3 Orient ▸ Bundle Adjustment" in scene.pglab.status
    api.undo_local_frame()
    assert scene.pglab.origin_repr == origin0 and scene.pglab.local_frame_json == ""
    assert scene.pglab.frame_json == '{"type": "enu", "origin": [50.0, 14.0, 300.0]}'

    back = _project()
    for pid, X in P0.items():
        np.testing.assert_allclose(back.points[pid].XYZ, X, atol=1e-12)
    for iid, im in before.images.items():
        np.testing.assert_allclose(back.images[iid].X0, im.X0, atol=1e-12)
        np.testing.assert_allclose(back.images[iid].R(), im.R(), atol=1e-12)
    np.testing.assert_allclose(world_vertices(wall, api.scene_origin()), [P0["G05"], P0["G06"], P0["G07"]],
                               atol=1e-5)
    before_state = _state()
    with pytest.raises(api.OperatorError, match="No local frame to undo: set one first"):
        api.undo_local_frame()
    with pytest.raises(api.OperatorError, match=r"X Point: point 'NOPE' has no coordinates"):
        api.set_local_frame("G01", "NOPE", "G03")
    with pytest.raises(api.OperatorError, match="collinear"):
        api.set_local_frame("G01", "G02", "G02")
    _assert_same(_state(), before_state)


def test_levelled_frames_vertical_edge_and_camera_up(blender):
    from addon import api
    p, _ = _free_block()
    _store(p)
    P0 = _project().point_coordinates()
    api.set_local_frame("G01", "G02", mode="vertical_edge", edge_bottom="G03", edge_top="G04")
    P = _project().point_coordinates()
    edge = P["G04"] - P["G03"]
    np.testing.assert_allclose(edge, [0.0, 0.0, _dist(P0, "G03", "G04")], atol=1e-12)  # +Z along the edge
    assert abs(P["G02"][1]) < 1e-12 and P["G02"][0] > 0  # +X towards G02 (levelled)
    # frames stack: a second one on top, undone one after the other
    api.set_local_frame("G01", "G02", mode="camera_up")
    q = _project()
    up = np.mean([im.R()[:, 1] for im in q.images.values()], axis=0)
    np.testing.assert_allclose(up / np.linalg.norm(up), [0.0, 0.0, 1.0], atol=1e-12)
    api.undo_local_frame()
    api.undo_local_frame()
    for pid, X in P0.items():
        np.testing.assert_allclose(_project().points[pid].XYZ, X, atol=1e-12)


def test_measure_distance_lists_unscaled_then_scaled_lengths(blender):
    pytest.importorskip("engine.measurement.distance")
    from addon import api
    from addon.ui import PGLAB_UL_measurements
    p, world = _free_block(noise_px=0.2)
    _store(p)
    api.orient("bundle")
    m = api.measure_distance("G03", "G07")
    assert m["points"] == ("G03", "G07") and not m["scaled"]
    assert m["distance"] == pytest.approx(S * _dist(world, "G03", "G07"), rel=3e-3)  # the free scale: SfM's
    assert m["sigma"] is not None and 0 < m["sigma"] < 1e-2 * m["distance"]
    # σ from the joint covariance of the two points (the free network's datum cancels)
    from addon.ops_scale import live_result
    from engine.measurement.distance import distance_with_sigma
    ref = distance_with_sigma(live_result(bpy.context, _project()), "G03", "G07")
    assert m["sigma"] == pytest.approx(ref.sigma, rel=1e-12) and ref.sigma < ref.sigma_independent
    assert "unscaled" in bpy.context.scene.pglab.status
    api.add_scale_bar("G01", "G02", _dist(world, "G01", "G02"), 0.0005)
    api.orient("bundle")
    m2 = api.measure_distance("G03", "G07")
    assert m2["scaled"] and m2["distance"] == pytest.approx(_dist(world, "G03", "G07"), rel=1e-3)
    pg = bpy.context.scene.pglab
    assert len(pg.measurements) == 2
    from test_addon import _RecordingLayout
    log = []
    PGLAB_UL_measurements.draw_item(None, bpy.context, _RecordingLayout(log), pg, pg.measurements[0], 0, pg,
                                    "active_measurement_index")
    assert any(t == "label" and "unscaled" in text for t, text in log)
    api.remove_measurement(0)
    assert len(pg.measurements) == 1


# ------------------------------------------------------------------------------ 5 orthos
def _emission(name, rgb):
    from test_addon_surface import _emission as make
    return make(name, rgb)


def _quad(name, z, half, centre, rgb):
    from test_addon_surface import _quad as make
    c = np.asarray(centre, float)
    corners = [[c[0] - half, c[1] - half, z], [c[0] + half, c[1] - half, z], [c[0] + half, c[1] + half, z],
               [c[0] - half, c[1] + half, z]]
    return make(name, corners, _emission(name, rgb))


def _colour(a, rgb):
    return (np.abs(a[..., :3].astype(int) - np.array(rgb)).max(axis=-1) < 40) & (a[..., 3] > 200)


def test_ortho_renders_the_model_never_the_inspect_drawings(blender, tmp_path):
    from addon import api
    from addon.ops_inspect import INSPECT_COLLECTION
    from test_addon_surface import _read_png
    p, _ = _synthetic(noise_px=0.2)
    _store(p)
    api.orient("bundle")
    api.show_rays()
    api.show_ellipsoids()  # exaggeration automatic
    ell = bpy.data.objects["PGLab Ellipsoids"]
    ell.data.materials.append(_emission("helper green", (0, 1, 0)))
    coll = bpy.data.collections[INSPECT_COLLECTION]
    assert coll.hide_render and ell.hide_render and bpy.data.objects["PGLab Rays"].hide_render
    origin = api.scene_origin()
    P = np.array(list(_project().point_coordinates().values())) - origin
    centre = P.mean(axis=0)
    white = _quad("user floor", P[:, 2].min() - 3.0, 26.0, centre, (1, 1, 1))
    model = _quad("model", P[:, 2].min() - 2.0, 10.0, centre, (1, 0, 0))
    model["pglab_surface"] = "mesh"
    api.select([white])
    box = dict(limits='BOX', box_min=tuple(centre - [27, 27, 20]), box_max=tuple(centre + [27, 27, 20]))

    def render(name, **props):
        bpy.ops.pglab.render_ortho(plane='TOP', gsd=0.5, samples=1, filepath=str(tmp_path / name),
                                   keep_camera=False, **box, **props)
        return _read_png(tmp_path / f"{name}.png")

    a = render("model")  # default: the model meshes only
    assert _colour(a, (255, 0, 0)).sum() > 1000 and not _colour(a, (255, 255, 255)).any()
    assert not _colour(a, (0, 255, 0)).any()
    b = render("visible", objects='VISIBLE')  # every visible object — helpers never
    assert _colour(b, (255, 255, 255)).sum() > 1000 and not _colour(b, (0, 255, 0)).any()
    assert not any(o.hide_render for o in (white, model))  # render visibility put back
    # the test sees helpers when they are not helpers: the same drawing as a user's object renders
    del ell["pglab_inspect"]
    ell.hide_render = coll.hide_render = False
    c = render("seen", objects='VISIBLE')
    assert _colour(c, (0, 255, 0)).sum() > 10
    api.select([])
    with pytest.raises(RuntimeError, match="select the objects to render"):
        bpy.ops.pglab.render_ortho(plane='TOP', gsd=0.5, filepath=str(tmp_path / "x"), objects='SELECTED', **box)


def test_ellipsoid_exaggeration_follows_the_block_size(blender):
    from addon import api
    from addon.ops_inspect import ELLIPSOID_FRACTION, adjusted_result
    from engine.workflows.inspect import error_ellipsoids
    p, _ = _synthetic(noise_px=0.2)
    _store(p)
    api.orient("bundle")
    api.show_ellipsoids()
    project = _project()
    result = adjusted_result(bpy.context, project)
    ell = error_ellipsoids(result, exaggeration=1.0, segments=12)
    pts = list(result.point_coordinates(project).values()) + [X0 for _R, X0 in
                                                              result.image_orientations(project).values()]
    size = float(np.ptp(np.array(pts), axis=0).max())
    ex = ELLIPSOID_FRACTION * size / ell.semi_axes.max()
    assert f"(×{ex:.3g}, 1σ)" in bpy.context.scene.pglab.status
    obj = bpy.data.objects["PGLab Ellipsoids"]
    co = np.zeros(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    V = co.reshape(len(ell.point_ids), ell.vertices_per_ellipsoid, 3).astype(float)
    radius = np.linalg.norm(V - V.mean(axis=1, keepdims=True), axis=2).max()
    assert 0.85 * ELLIPSOID_FRACTION * size < radius <= 1.0001 * ELLIPSOID_FRACTION * size


def test_ortho_plane_fitted_to_selected_points_or_named_points(blender, tmp_path):
    """More than three selected objects: the least-squares plane (engine OrthoPlane.fit); the
    plane of named project points (3 ids: through them, more: fitted)."""
    import json
    from addon import api
    from engine.ortho.orthophoto import OrthoPlane
    from engine.workflows.ortho import plane_from_points
    wall = _quad("wall", 0.0, 1.0, (0.0, 0.0), (0, 0, 1))
    rng = np.random.default_rng(5)
    xy = rng.uniform(-1, 1, (5, 2))
    P = np.column_stack([xy, 0.3 * xy[:, 0] + 0.1 * xy[:, 1] + rng.normal(0, 0.01, 5)])
    empties = []
    for k, X in enumerate(P):
        e = bpy.data.objects.new(f"E{k}", None)
        e.location = [float(v) for v in X]
        bpy.context.scene.collection.objects.link(e)
        empties.append(e)
    api.select(empties)
    box = dict(limits='BOX', box_min=(-1, -1, -1), box_max=(1, 1, 1))
    bpy.ops.pglab.render_ortho(plane='THREE_POINTS', gsd=0.05, samples=1, filepath=str(tmp_path / "fit"),
                               keep_camera=False, objects='VISIBLE', **box)
    meta = json.loads((tmp_path / "fit.json").read_text())
    want = OrthoPlane.fit(P, toward=P.mean(axis=0) + [0.0, 0.0, 1e3])
    np.testing.assert_allclose(meta["frame"]["n"], want.normal, atol=1e-6)  # float32 locations
    assert meta["frame"]["n"][2] > 0 and meta["objects"] == ["wall"] and meta["scaled"] is True
    # named points of the project
    p, _ = _synthetic()
    _store(p)
    api.select([wall])
    for ids in ("G01,G02,G03", "G01,G02,G03,G04,G05"):
        bpy.ops.pglab.render_ortho(plane='THREE_POINTS', plane_points=ids, gsd=0.05, samples=1,
                                   filepath=str(tmp_path / "named"), keep_camera=False, objects='VISIBLE', **box)
        meta = json.loads((tmp_path / "named.json").read_text())
        from addon.ops_render import _camera_centre
        want = plane_from_points(_project(), ids.split(","), toward=_camera_centre(bpy.context))
        np.testing.assert_allclose(meta["frame"]["n"], want.normal, atol=1e-12)
        np.testing.assert_allclose(meta["frame"]["o"], want.origin, atol=1e-9)
    with pytest.raises(RuntimeError, match="a plane needs at least 3 point ids"):
        bpy.ops.pglab.render_ortho(plane='THREE_POINTS', plane_points="G01,G02", gsd=0.05,
                                   filepath=str(tmp_path / "bad"), **box)
