"""Blender tests of the Inspect section (``addon/ops_inspect.py``): rays, residual vectors,
error ellipsoids and the sparse cloud, on a synthetic block with survey-sized coordinates.

Runs with the pip ``bpy`` module in the pytest process (see tests/test_addon.py for how the
add-on is enabled); every test starts from a factory-fresh empty file.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from engine.geometry.camera import Camera  # noqa: E402
from engine.geometry.collinearity import project_pixels  # noqa: E402
from engine.project import Image, ObjectPoint, Observation, Project  # noqa: E402
from engine.geometry.rotation import opk_from_matrix  # noqa: E402
from engine.synthetic import look_at  # noqa: E402

ADDON = "addon"


# the `blender` fixture (fresh file, add-on enabled) is in tests/conftest.py


# ------------------------------------------------------------------ synthetic block
BASE = np.array([468200.0, 5552300.0, 240.0])  # UTM-sized: exercises the scene origin offset
CAM = Camera("cam", 1000, 800, 1000.0, 497.5, 402.0)
SIGMA_PX = 0.3


def make_block(seed: int = 1):
    """4 convergent photos of 20 points on a wavy 2 m × 1.5 m wall (truth project, observations)."""
    rng = np.random.default_rng(seed)
    a, b = np.meshgrid(np.linspace(0.1, 1.9, 5), np.linspace(0.1, 1.4, 4))
    a, b = a.ravel(), b.ravel()
    XYZ = BASE + np.column_stack([a, 0.05 * np.sin(3 * a) + 0.03 * b, b])
    roles = ["tie"] * len(XYZ)
    for k in (0, 4, 15, 19, 9):
        roles[k] = "control"
    for k in (6, 13):
        roles[k] = "check"
    target = BASE + [1.0, 0.0, 0.75]
    images, obs = {}, []
    for n, dx in enumerate((-0.9, -0.3, 0.3, 0.9)):
        X0 = target + [dx, -3.0, 0.2 * (n % 2)]
        R = look_at(X0, target)
        iid = f"P{n + 1}"
        images[iid] = Image(iid, CAM.id, f"{iid}.png", X0=X0, opk=np.array(opk_from_matrix(R)))
        uv = project_pixels(CAM, R, X0, XYZ) + rng.normal(0, SIGMA_PX, (len(XYZ), 2))
        for k in range(len(XYZ)):
            if CAM.in_frame(uv[k:k + 1])[0]:
                obs.append(Observation(iid, f"T{k:02d}", uv[k], np.array([SIGMA_PX, SIGMA_PX])))
    points = {}
    for k, (X, role) in enumerate(zip(XYZ, roles)):
        pid = f"T{k:02d}"
        if role == "tie":
            points[pid] = ObjectPoint(pid, None, None, "tie")
        else:
            points[pid] = ObjectPoint(pid, X.copy(), np.full(3, 0.002), role)
    # approximate orientations: truth perturbed (the bundle adjusts them)
    for im in images.values():
        im.X0 = im.X0 + rng.normal(0, 0.01, 3)
        im.opk = im.opk + rng.normal(0, 0.002, 3)
    proj = Project(cameras={CAM.id: CAM}, images=images, points=points, observations=obs)
    return proj, XYZ


@pytest.fixture(scope="module")
def block_dir(tmp_path_factory):
    from engine.io.project_csv import write_project
    folder = tmp_path_factory.mktemp("inspect_block")
    proj, _ = make_block()
    write_project(proj, folder)
    return folder


@pytest.fixture(scope="module")
def block_result(block_dir):
    from engine.adjustment.bundle import bundle_adjust
    from engine.io.project_csv import read_project
    return bundle_adjust(read_project(block_dir)).to_dict()


def _import(block_dir):
    assert bpy.ops.pglab.import_project(directory=str(block_dir)) == {'FINISHED'}
    from addon.scene_origin import get_origin
    return get_origin(bpy.context.scene)


def _obj(kind):
    objs = [o for o in bpy.data.objects if o.get("pglab_inspect") == kind]
    assert len(objs) == 1, [o.name for o in bpy.data.objects]
    return objs[0]


def _verts(obj):
    n = len(obj.data.vertices)
    co = np.zeros(3 * n, np.float32)
    obj.data.vertices.foreach_get("co", co)
    assert obj.rotation_euler[:] == (0, 0, 0) and obj.scale[:] == (1, 1, 1)
    return co.reshape(-1, 3).astype(float) + np.array(obj.location, dtype=float)


def _edges(obj):
    n = len(obj.data.edges)
    e = np.zeros(2 * n, np.int32)
    obj.data.edges.foreach_get("vertices", e)
    return e.reshape(-1, 2)


# ------------------------------------------------------------------------------ tests
def test_show_rays_end_at_the_adjusted_points(blender, block_dir, block_result):
    origin = _import(block_dir)
    assert bpy.ops.pglab.show_rays() == {'FINISHED'}
    obj = _obj("rays")
    assert obj.users_collection[0].name == "PGLab Inspect"
    proj, _ = make_block()
    n_obs = len(proj.observations)
    V, E = _verts(obj), _edges(obj)
    assert len(E) == n_obs
    assert len(V) == 4 + n_obs  # one shared vertex per camera centre
    # every camera centre is an adjusted projection centre
    centres = np.array([[d["X0"], d["Y0"], d["Z0"]] for d in block_result["images"].values()]) - origin
    starts = V[np.unique(E[:, 0])]
    assert np.abs(np.sort(starts, axis=0) - np.sort(centres, axis=0)).max() < 2e-4  # float32 storage
    # ray ends: closest approach to the adjusted point, off it by ~ residual × distance / f
    pts = block_result["points"]
    obs_pts = [o.point for o in proj.observations]
    for (i, j), pid in zip(E, obs_pts):
        if pid in pts:
            X = np.array([pts[pid]["X"], pts[pid]["Y"], pts[pid]["Z"]]) - origin
        else:  # check points are not adjusted: the ray aims at the surveyed point
            X = proj.points[pid].XYZ - origin
        miss = np.linalg.norm(V[j] - X)
        assert miss < 3.5 * 5 * SIGMA_PX / CAM.f + 1e-4, (pid, miss)  # 3.2 m distance, 5σ


def test_show_residuals_scaled_vectors(blender, block_dir, block_result):
    origin = _import(block_dir)
    scale = 200.0
    assert bpy.ops.pglab.show_residuals(scale_image=scale, scale_object=50.0) == {'FINISHED'}
    img = _obj("image_residuals")
    V, E = _verts(img), _edges(img)
    res = block_result["residuals"]
    assert len(E) == len(res)
    # on the Blender camera frame: k = display_size · f / width / f metres per pixel
    cam_obj = next(o for o in bpy.data.objects if o.get("pglab_image") == "P1")
    k = cam_obj.data.display_size / CAM.width
    lengths = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    expect = k * scale * np.hypot([r["vx"] for r in res], [r["vy"] for r in res])
    assert np.allclose(lengths, expect, rtol=1e-4, atol=2e-7)
    # the measured image points lie on the drawn camera frame plane: depth = display_size·f/width
    from engine.geometry.rotation import matrix_from_opk
    d = block_result["images"]["P1"]
    R = matrix_from_opk(*np.radians([d["omega_deg"], d["phi_deg"], d["kappa_deg"]]))
    X0 = np.array([d["X0"], d["Y0"], d["Z0"]]) - origin
    rows = [n for n, r in enumerate(res) if r["image"] == "P1"]
    depth = -(V[E[rows, 0]] - X0) @ R[:, 2]
    assert np.allclose(depth, cam_obj.data.display_size * CAM.f / CAM.width, rtol=1e-4)
    # object residuals at 5 control + 2 check points
    pt = _obj("point_residuals")
    Vp, Ep = _verts(pt), _edges(pt)
    assert len(Ep) == 7
    ctrl = {r["point"]: r for r in block_result["control"]["residuals"]}
    first = next(iter(ctrl.values()))
    v = np.array([first["vX"], first["vY"], first["vZ"]])
    assert np.linalg.norm(Vp[Ep[0, 1]] - Vp[Ep[0, 0]]) == pytest.approx(50.0 * np.linalg.norm(v), rel=1e-3, abs=2e-5)
    # a second run replaces the objects instead of adding more
    assert bpy.ops.pglab.show_residuals(scale_image=scale) == {'FINISHED'}
    assert sum(1 for o in bpy.data.objects if o.get("pglab_inspect")) == 2
    assert sum(1 for m in bpy.data.meshes if m.name.startswith("PGLab")) == 2


def test_show_ellipsoids_semi_axes(blender, block_dir, block_result):
    origin = _import(block_dir)
    ex = 500.0
    assert bpy.ops.pglab.show_ellipsoids(exaggeration=ex, segments=12) == {'FINISHED'}
    obj = _obj("ellipsoids")
    from engine.workflows.inspect import unit_sphere
    from engine.adjustment.bundle.result import point_covariance
    nv = len(unit_sphere(12, 6)[0])
    V = _verts(obj)
    with_sigma = [(pid, d) for pid, d in block_result["points"].items() if point_covariance(d) is not None]
    assert len(V) == nv * len(with_sigma)
    # each ellipsoid: centred on the adjusted point, extent along each axis ≤ ex · σ_axis·(1+ε)
    for n, (pid, d) in enumerate(with_sigma):
        blk = V[n * nv:(n + 1) * nv]
        c = np.array([d["X"], d["Y"], d["Z"]]) - origin
        assert np.abs(blk.mean(axis=0) - c).max() < 1e-4
        C = point_covariance(d)
        w, U = np.linalg.eigh(C)
        # the points lie on the ellipsoid x^T (ex² C)^-1 x = 1
        q = np.einsum("ij,jk,ik->i", blk - c, np.linalg.inv(ex ** 2 * C), blk - c)
        assert np.allclose(q, 1.0, atol=2e-2), pid
        assert np.abs(blk - c).max() <= ex * np.sqrt(w.max()) * 1.001 + 1e-5


def test_show_sparse_cloud_colours_by_role_without_photos(blender, block_dir, block_result):
    origin = _import(block_dir)
    assert bpy.ops.pglab.show_sparse_cloud() == {'FINISHED'}
    obj = _obj("sparse_cloud")
    ids = json.loads(obj["pglab_point_ids"])
    assert len(ids) == 20 and len(obj.data.vertices) == 20
    V = _verts(obj)
    pts = block_result["points"]
    proj, _ = make_block()
    X = np.array([[pts[p]["X"], pts[p]["Y"], pts[p]["Z"]] if p in pts else proj.points[p].XYZ
                  for p in ids]) - origin  # check points: surveyed coordinates
    assert np.abs(V - X).max() < 1e-5
    col = obj.data.color_attributes["Col"]
    rgba = np.zeros(4 * len(ids), np.float32)
    col.data.foreach_get("color", rgba)
    rgba = rgba.reshape(-1, 4)
    k = ids.index("T00")  # a control point: red
    assert rgba[k, 0] > 0.7 and rgba[k, 1] < 0.1


def test_sparse_cloud_colours_from_photos(blender, tmp_path, block_dir):
    """With photos in PROJECT/images/, each point takes the colour at its first observation."""
    import shutil
    from PIL import Image as PILImage
    folder = tmp_path / "proj"
    shutil.copytree(block_dir, folder)
    (folder / "images").mkdir()
    for n in range(4):
        a = np.zeros((800, 1000, 3), np.uint8)
        a[..., 1] = 255  # pure green photos
        PILImage.fromarray(a).save(folder / "images" / f"P{n + 1}.png")
    _import(folder)
    assert bpy.ops.pglab.show_sparse_cloud() == {'FINISHED'}
    obj = _obj("sparse_cloud")
    rgba = np.zeros(4 * len(obj.data.vertices), np.float32)
    obj.data.color_attributes["Col"].data.foreach_get("color", rgba)
    rgba = rgba.reshape(-1, 4)
    assert np.allclose(rgba[:, :3], [0.0, 1.0, 0.0], atol=1e-6)


def test_failure_leaves_the_scene_unchanged(blender):
    """Without a project every operator reports an error and creates nothing."""
    before = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections))
    for op in (bpy.ops.pglab.show_rays, bpy.ops.pglab.show_residuals, bpy.ops.pglab.show_ellipsoids,
               bpy.ops.pglab.show_sparse_cloud):
        with pytest.raises(RuntimeError, match="import photos \(1 Images\) or a project folder"):
            op()
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections)) == before


def test_inspect_panel_is_a_sub_panel(blender):
    from addon.ui import PGLAB_PT_inspect
    assert PGLAB_PT_inspect.bl_parent_id == "PGLAB_PT_main" and PGLAB_PT_inspect.bl_order == 40
    assert PGLAB_PT_inspect.is_registered


def test_uses_the_result_stored_by_orient(blender, block_dir):
    """After pglab.orient (bundle) the Inspect operators read its stored result (no re-run)."""
    from addon.ops_inspect import stored_result
    from addon.scene_project import result_details
    _import(block_dir)
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    res = stored_result(bpy.context.scene)
    assert res is not None and res["sigma0"] == pytest.approx(1.0, abs=0.4)
    assert bpy.ops.pglab.show_residuals() == {'FINISHED'}
    assert "fingerprint" not in result_details(bpy.context.scene)  # no re-run: the orient result was used
    n_img = len(_edges(_obj("image_residuals")))
    assert n_img == len(res["residuals"])


def test_cached_result_is_dropped_when_the_project_changes(blender, block_dir):
    from addon.ops_inspect import scene_project, stored_result
    from addon.scene_project import result_details
    _import(block_dir)
    assert bpy.ops.pglab.show_sparse_cloud() == {'FINISHED'}  # runs the bundle, stored as the scene's result
    assert bpy.context.scene.pglab.result.method == "bundle" and "fingerprint" in result_details(bpy.context.scene)
    proj = scene_project(bpy.context)
    assert stored_result(bpy.context.scene, proj) is not None
    proj.observations = proj.observations[:-1]
    assert stored_result(bpy.context.scene, proj) is None


def test_section_panels_draw(blender, block_dir):
    from types import SimpleNamespace
    from addon import ui
    from test_addon import _RecordingLayout
    _import(block_dir)
    assert bpy.ops.pglab.show_rays() == {'FINISHED'}
    bpy.context.scene.pglab_ortho.resolution_mode = 'SCALE'
    for panel, ops in ((ui.PGLAB_PT_inspect, {"pglab.show_rays", "pglab.show_residuals", "pglab.show_ellipsoids",
                                              "pglab.show_sparse_cloud"}),
                       (ui.PGLAB_PT_surface, {"pglab.build_mesh", "pglab.uv_unwrap", "pglab.texture"}),
                       (ui.PGLAB_PT_ortho, {"pglab.render_ortho"}),
                       (ui.PGLAB_PT_export, {"pglab.export_model", "pglab.export_report"})):
        log = []
        panel.draw(SimpleNamespace(layout=_RecordingLayout(log)), bpy.context)
        assert ops <= {v for k, v in log if k == "operator"}, panel.__name__
        if panel is ui.PGLAB_PT_inspect:
            assert any(k == "label" and v.startswith("σ0 = ") for k, v in log)
        if panel is ui.PGLAB_PT_ortho:
            assert ("label", "gsd = 4.233 mm") in log


def test_embedded_sample_inspect(blender):
    """The embedded tombstone sample: resection + bundle through pglab.orient, then every
    Inspect operator; counts match the project, ellipsoid sizes match the bundle's σ."""
    from engine.io.project_csv import read_project
    sample = ROOT / "blend_samples" / "tombstone_targets"
    proj = read_project(sample)
    _import(sample)
    assert bpy.ops.pglab.orient(method="resection") == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    from addon.ops_inspect import stored_result
    from engine.adjustment.bundle.result import point_covariance
    res = stored_result(bpy.context.scene)
    assert res["sigma0"] == pytest.approx(1.0, abs=0.5)  # σ 0.3 px given, noise 0.25 px
    for op in (bpy.ops.pglab.show_rays, bpy.ops.pglab.show_residuals, bpy.ops.pglab.show_ellipsoids,
               bpy.ops.pglab.show_sparse_cloud):
        assert op() == {'FINISHED'}
    assert len(_edges(_obj("rays"))) == len(proj.observations)
    assert len(_edges(_obj("image_residuals"))) == len(res["residuals"])
    n_ctrl_check = sum(1 for p in proj.points.values() if p.role in ("control", "check"))
    assert len(_edges(_obj("point_residuals"))) == len(res["control"]["residuals"]) + len(res["check"]["residuals"])
    assert len(res["check"]["residuals"]) <= n_ctrl_check
    n_ell = sum(1 for d in res["points"].values() if point_covariance(d) is not None)
    assert n_ell > 0 and len(_obj("ellipsoids").data.vertices) % n_ell == 0
    assert len(_obj("sparse_cloud").data.vertices) == len(proj.points)
    coll = bpy.data.collections["PGLab Inspect"]
    assert len(coll.objects) == 5


def test_rc30_aerial_pair_residuals_and_ellipsoids(blender, rc30):
    """RC-30 aerial pair (../shared/data): after stepwise + bundle, the residual vectors are drawn
    for every image observation and the ellipsoid of each adjusted point is that of its covariance
    (vertices on xᵀ(k²C)⁻¹x = 1, bounding box within ±k·σ per axis)."""
    from test_bundle import _rc30_project
    from addon.scene_project import store_project
    from addon.scene_origin import get_origin
    from addon.ops_inspect import stored_result
    from engine.adjustment.bundle.result import point_covariance
    store_project(bpy.context.scene, _rc30_project(rc30))
    assert bpy.ops.pglab.orient(method="stepwise", left="P62_15", right="P63_15") == {'FINISHED'}
    assert bpy.ops.pglab.orient(method="bundle") == {'FINISHED'}
    res = stored_result(bpy.context.scene)
    ex = 1000.0
    assert bpy.ops.pglab.show_residuals(scale_image=10.0) == {'FINISHED'}
    assert bpy.ops.pglab.show_ellipsoids(exaggeration=ex, segments=8) == {'FINISHED'}
    assert len(_edges(_obj("image_residuals"))) == len(res["residuals"]) == 24
    V = _verts(_obj("ellipsoids"))
    pts = [(pid, d) for pid, d in res["points"].items() if point_covariance(d) is not None]
    nv = len(V) // len(pts)
    origin = get_origin(bpy.context.scene)
    for n, (pid, d) in enumerate(pts):
        blk = V[n * nv:(n + 1) * nv] - (np.array([d["X"], d["Y"], d["Z"]]) - origin)
        C = point_covariance(d)  # the bundle's full 3×3 covariance: a rotated ellipsoid
        q = np.einsum("ij,jk,ik->i", blk, np.linalg.inv(ex ** 2 * C), blk)
        assert np.allclose(q, 1.0, rtol=1e-3, atol=1e-3), pid  # every vertex on xᵀ(k²C)⁻¹x = 1
        half = 0.5 * (blk.max(axis=0) - blk.min(axis=0))
        sig = np.sqrt(np.diag(C))  # the bounding box of the true ellipsoid is ±k·σ per axis
        assert np.all(half <= ex * sig * (1 + 1e-3) + 1e-4) and np.all(half >= 0.7 * ex * sig), pid


def test_ellipsoids_use_a_full_covariance_when_given(blender, block_dir, block_result):
    """A point entry with ``cov`` (6 upper-triangle values, m²) gives a rotated ellipsoid whose
    vertices lie on xᵀ(k²C)⁻¹x = 1 (the eigen decomposition, not the σ's)."""
    import copy
    from addon.ops_inspect import store_result, scene_project
    origin = _import(block_dir)
    res = copy.deepcopy(block_result)
    pid = next(p for p, d in res["points"].items() if "sX" in d)
    C = np.array([[4.0, 1.5, 0.5], [1.5, 2.0, -0.7], [0.5, -0.7, 1.0]]) * 1e-6
    res["points"][pid]["cov"] = [C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2]]
    for q in list(res["points"]):
        if q != pid:
            res["points"][q].pop("sX", None)  # only this point has a precision
            res["points"][q].pop("cov", None)
    store_result(bpy.context.scene, res, scene_project(bpy.context))
    ex = 200.0
    assert bpy.ops.pglab.show_ellipsoids(exaggeration=ex) == {'FINISHED'}
    d = res["points"][pid]
    X = _verts(_obj("ellipsoids")) - (np.array([d["X"], d["Y"], d["Z"]]) - origin)
    q = np.einsum("ij,jk,ik->i", X, np.linalg.inv(ex ** 2 * C), X)
    assert np.allclose(q, 1.0, atol=1e-3)
