"""Issue 14's "Done when": heritage documentation without surveyed control, headless, end to end.

The embedded tombstone project (``blend_samples/tombstone_targets/``: six convergent 4000 × 3000
photos of a standing tombstone — measurements only, no image files — 27 signalised targets, 25 of
them measured (T1, T2 are in no photo) with 0.25 px noise, the truth in ``truth.json``) is driven
through the add-on's scripting API (``addon/api.py``):

1. import; every control point loses its survey (no control, no GNSS): the ten former control
   targets become measured targets without coordinates (tie points the bundle estimates — the
   engine leaves check points out of the bundle, and this sample has no natural tie points, so
   without them nothing would be adjusted), the 17 check points stay check points; the block
   starts from SfM-like initial values in an arbitrary similarity frame (no SfM run: minutes,
   and the relief sample's approximate 2 px target measurements could not reach 1/5000);
2. bundle as a free network (inner constraints);
3. one scale bar of the true length (σ 0.1 mm), re-adjusted (fixed image scaled by the bar);
4. a local frame from three of the targets; the truth of every measured target (the former
   control targets too) goes into the same frame from the same three targets' TRUE
   coordinates, and the 3D RMSE must be within 1/5000 of the object;
5. a distance with its σ from the joint covariance;
6. a section of the mesh written as DXF, parsed here, its length the engine's;
7. an ortho of the mesh with the Inspect drawings shown: no helper pixel;
8. a development of the textured cylinder of the synthetic renderer (tests/_development_scene.py);
9. the report exported with matplotlib unimportable.

The mesh: this sample has no photos to build one from, so the true surface of the embedded relief
sample (``blend_samples/relief_sample/reference_mesh.ply``, same survey origin, face on the same
plane) stands in for it, put into the local frame by the truth frame.
"""
from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.bpy  # 2 s + 1 s on 2 loaded cores: not slow

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "blend_samples" / "tombstone_targets"
RELIEF = ROOT / "blend_samples" / "relief_sample"

#: the targets of the three-point frame (origin, +X, XY plane) and of the scale bar
FRAME = ("F01", "F04", "F13")
BAR = ("G1", "G2")
BAR_SIGMA = 1e-4  # m
#: the arbitrary "SfM" frame the block starts in: X' = S·Q·(X − C) + C + T (metres of the survey)
S, T = 0.4, np.array([0.8, -0.5, 0.3])


def _truth():
    t = json.loads((SAMPLE / "truth.json").read_text())
    return ({pid: np.array(v["XYZ"], float) for pid, v in t["points"].items()},
            {iid: (np.array(v["X0"], float), np.radians(v["opk_deg"])) for iid, v in t["images"].items()})


def _project():
    from addon.scene_project import project_from_scene
    return project_from_scene(bpy.context.scene)


def _sfm_like_start(world, poses):
    """Every control point becomes an unsurveyed target (tie point); the photos and targets get
    initial values in an arbitrary similarity frame (scale 0.4, turned, shifted) with errors of
    a few cm and 0.3° — what SfM leaves for a block without control."""
    from addon.scene_project import store_project
    from engine.geometry.rotation import matrix_from_opk, opk_from_matrix
    p = _project()
    assert sorted(pt.role for pt in p.points.values()).count("control") == 10
    C = np.mean([world[k] for k in world], axis=0)
    Q = matrix_from_opk(0.3, -0.2, 1.1)
    rng = np.random.default_rng(14)

    def frame(X):
        return S * (Q @ (X - C)) + C + T

    for iid, (X0, opk) in poses.items():
        R = matrix_from_opk(*opk)
        p.images[iid].X0 = frame(X0) + rng.normal(0, S * 0.02, 3)
        p.images[iid].opk = np.array(opk_from_matrix(Q @ R)) + np.radians(rng.normal(0, 0.3, 3))
    for pid, pt in p.points.items():
        if pt.role == "control":
            pt.role, pt.sigma = "tie", None
            pt.XYZ = frame(world[pid]) + rng.normal(0, S * 0.02, 3)
    store_project(bpy.context.scene, p)
    return frame


def _set_coordinates(values):
    """Write float64 coordinates of points into the scene's project (exact text)."""
    from addon.properties import encode_floats
    pts = bpy.context.scene.pglab.points
    for pid, X in values.items():
        pts[pid].xyz_repr = encode_floats([float(v) for v in X])


def test_heritage_path_without_control(blender, tmp_path, monkeypatch):
    from addon import api
    from engine.geometry.local_frame import local_frame
    world, poses = _truth()
    L = float(np.ptp(np.array(list(world.values())), axis=0).max())  # object size: target extent, 1.70 m
    assert L == pytest.approx(1.70, abs=1e-9)

    # ---------------------------------------------------------------- 1 import, no control
    api.import_project(SAMPLE)
    pg = bpy.context.scene.pglab
    assert len(pg.images) == 6 and len(pg.points) == 27
    _sfm_like_start(world, poses)
    roles = [pt.role for pt in _project().points.values()]
    assert roles.count("control") == 0 and roles.count("tie") == 10 and roles.count("check") == 17
    assert all(im.sigma_X0 is None and im.X0_gnss is None for im in _project().images.values())  # no GNSS

    # ---------------------------------------------------------------- 2 free network
    res = api.orient("bundle", datum="free")
    assert res["datum"] == "free"
    # observations: noise 0.25 px, declared σ 0.3 px → σ0 ≈ 0.83; bound 0.5 … 1.2
    assert 0.5 < res["sigma0"] < 1.2, res["sigma0"]
    from addon.scene_project import scene_counts
    assert not scene_counts(bpy.context.scene)["scaled"]  # lengths unscaled until the scale bar
    P = _project().point_coordinates()
    free_len = np.linalg.norm(P[BAR[1]] - P[BAR[0]])
    true_bar = float(np.linalg.norm(world[BAR[1]] - world[BAR[0]]))
    assert free_len == pytest.approx(S * true_bar, rel=0.02)  # the arbitrary start's scale (± its errors)

    # ---------------------------------------------------------------- 3 one scale bar, re-adjusted
    api.add_scale_bar(*BAR, true_bar, BAR_SIGMA)
    res = api.orient("bundle")  # datum automatic: no control, no GNSS, a scale bar → fixed image
    assert res["datum"] == "fixed_image" and "scaled by the scale bars" in pg.status
    P = _project().point_coordinates()
    # the bar within 3σ of its length (σ 0.1 mm, the photos agree with it to well under that)
    assert abs(np.linalg.norm(P[BAR[1]] - P[BAR[0]]) - true_bar) < 3 * BAR_SIGMA

    # ---------------------------------------------------------------- 4 local frame, check points
    M = api.set_local_frame(*FRAME)
    truth_frame = local_frame(*(world[k] for k in FRAME))
    local_truth = {pid: truth_frame.apply(X) for pid, X in world.items()}
    # the check points are compared in the local frame: their surveyed coordinates in it
    check_ids = [pid for pid, pt in _project().points.items() if pt.role == "check"]
    _set_coordinates({pid: local_truth[pid] for pid in check_ids})
    res = api.orient("bundle")  # the adjustment in the new frame (the old result was forgotten)
    assert res["datum"] == "fixed_image"
    P = _project().point_coordinates()
    observed = {o.point for o in _project().observations}  # 25 targets: T1, T2 are in no photo
    est = {pid: P[pid] for pid, pt in _project().points.items() if pt.role == "tie" and pid in observed}
    for row in res["check"]["residuals"]:  # intersected − surveyed (= truth in the local frame)
        est[row["point"]] = local_truth[row["point"]] + [row["dX"], row["dY"], row["dZ"]]
    assert sorted(est) == sorted(observed) == sorted(set(world) - {"T1", "T2"})  # every target seen
    err = np.array([est[k] - local_truth[k] for k in sorted(est)])
    rmse = float(np.sqrt((err ** 2).sum(axis=1).mean()))
    # issue 14: check-point RMSE (3D) within 1/5000 of the object (1.70 m → 0.34 mm)
    assert rmse <= L / 5000, (rmse, L / 5000)
    np.testing.assert_allclose(P[FRAME[0]], 0.0, atol=L / 5000)  # the frame itself is right
    assert M.shape == (4, 4)

    # ---------------------------------------------------------------- 5 a distance with its σ
    a, b = "F16", "B1"
    m = api.measure_distance(a, b)
    true_d = float(np.linalg.norm(world[b] - world[a]))
    assert m["scaled"] and m["sigma"] is not None and math.isfinite(m["sigma"]) and m["sigma"] > 0
    # the value within 3σ and within 0.5 mm of the truth
    assert abs(m["distance"] - true_d) <= 3 * m["sigma"], (m, true_d)
    assert abs(m["distance"] - true_d) <= 5e-4
    print(f"acceptance: RMSE {rmse * 1e3:.3f} mm (bound {L / 5 :.3f} mm), {a}-{b} "
          f"{m['distance']:.5f} ± {m['sigma'] * 1e3:.3f} mm (truth {true_d:.5f})")

    # ---------------------------------------------------------------- 7 ortho of the mesh, helpers shown
    api.show_rays()
    api.show_residuals()
    api.show_ellipsoids()
    mesh, face = _reference_mesh(truth_frame)
    _ortho_shows_no_helpers(api, mesh, face, tmp_path)

    # ---------------------------------------------------------------- 6 a section as DXF
    _section_as_dxf(api, mesh, tmp_path)

    # ---------------------------------------------------------------- 9 the report without matplotlib
    _report_without_matplotlib(api, tmp_path, monkeypatch)


# ------------------------------------------------------------------------------ helpers of the steps
def _reference_mesh(truth_frame):
    """The relief sample's true surface (float32 PLY, world = local + origin) as a model mesh
    of the scene, in the local frame of the three targets (through their truth frame); returns
    the object and the local corners ``(2, 3)`` of its slab's face (x ±0.5 m, z 0 … 1.4 m)."""
    from addon.ops_inspect import mesh_from_arrays
    from addon import api
    from engine.io.ply import read_mesh_ply
    from engine.synthetic.relief_sample import ORIGIN
    ply = read_mesh_ply(str(RELIEF / "reference_mesh.ply"))
    V = truth_frame.apply(np.asarray(ply.vertices, float) + ORIGIN)
    me = mesh_from_arrays("stone", V - api.scene_origin(), faces=np.asarray(ply.faces))
    obj = bpy.data.objects.new("stone", me)
    bpy.context.scene.collection.objects.link(obj)
    obj["pglab_surface"] = "mesh"  # a model mesh, as Build Mesh makes it
    bpy.context.view_layer.update()
    return obj, truth_frame.apply(ORIGIN + np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 1.4]]))


def _ortho_shows_no_helpers(api, mesh, face, tmp_path):
    """Render Ortho of the model with rays, residuals and ellipsoids in the scene (coloured pure
    green here so that a helper pixel would show): the mesh (pure red) fills the picture, no
    pixel is helper-green; the same drawing made an ordinary object does show (the check sees)."""
    from addon.ops_inspect import INSPECT_COLLECTION
    from test_addon_heritage import _colour, _emission
    from test_addon_surface import _read_png
    coll = bpy.data.collections[INSPECT_COLLECTION]
    helpers = [o for o in coll.all_objects if o.type == 'MESH']
    assert {"PGLab Rays", "PGLab Image Residuals", "PGLab Point Residuals", "PGLab Ellipsoids"} <= {
        o.name for o in helpers}
    green = _emission("helper green", (0, 1, 0))
    for o in helpers:
        o.data.materials.clear()
        o.data.materials.append(green)
    mesh.data.materials.append(_emission("stone red", (1, 0, 0)))
    origin = api.scene_origin()
    # the slab's face and the cameras (local +Z, 1.6-2.3 m in front of it) inside the box: the
    # rays and the face targets' ellipsoids lie between the view and the mesh
    F = face - origin
    lo, hi = F.min(axis=0) - [0.0, 0.0, 0.3], F.max(axis=0) + [0.0, 0.0, 2.5]
    box = dict(limits='BOX', box_min=tuple(lo), box_max=tuple(hi), samples=1, keep_camera=False)
    meta = api.render_ortho(tmp_path / "ortho", plane="TOP", gsd=0.005, **box)
    assert meta["objects"] == ["stone"] and meta["scaled"] is True
    a = _read_png(tmp_path / "ortho.png")
    red = _colour(a, (255, 0, 0)).mean()
    assert red > 0.99, red  # the mesh covers the face (1.0 × 1.4 m), the box
    assert not _colour(a, (0, 255, 0)).any()
    # the check sees helpers when they are not helpers: the ellipsoids as an ordinary object
    ell = bpy.data.objects["PGLab Ellipsoids"]
    del ell["pglab_inspect"]
    ell.hide_render = coll.hide_render = False
    api.render_ortho(tmp_path / "seen", plane="TOP", gsd=0.005, objects=[mesh, ell], **box)
    assert _colour(_read_png(tmp_path / "seen.png"), (0, 255, 0)).sum() > 10


def _dxf_polylines(path):
    """The polylines ``[(points (n, 2) paper mm, closed)]`` of an ASCII DXF R12 (``LINE``,
    ``POLYLINE``/``VERTEX``/``SEQEND``): a group-code parser, code and value line by line."""
    lines = pathlib.Path(path).read_text(encoding="ascii").splitlines()
    pairs = [(int(lines[i].strip()), lines[i + 1].strip()) for i in range(0, len(lines) - 1, 2)]
    out, cur, kind, closed = [], None, None, False
    for code, value in pairs:
        if code == 0:
            if kind == "LINE" and cur is not None:
                out.append((np.array([[cur[10], cur[20]], [cur[11], cur[21]]]), False))
            if value == "POLYLINE":
                poly, closed = [], False
            elif value == "SEQEND":
                out.append((np.array(poly), closed))
            kind, cur = value, {}
        elif kind == "VERTEX" and code in (10, 20):
            cur[code] = float(value)
            if code == 20:
                poly.append([cur[10], cur[20]])
        elif kind == "POLYLINE" and code == 70:
            closed = bool(int(value) & 1)
        elif kind == "LINE" and code in (10, 20, 11, 21):
            cur[code] = float(value)
    return out


def _section_as_dxf(api, mesh, tmp_path):
    """A plan section of the mesh 2 cm in front of the face plane (through the raised frame and
    the rosette) at 1:50: the DXF parses, and its length is the engine's ``section_mesh`` of the
    same float64 world vertices and plane."""
    from addon.ops_inspect import world_vertices
    from engine.surface.section import polyline_length, section_mesh
    z, scale = 0.02, 50
    rec = api.section(mesh, plane="horizontal", height=z, scale=scale, out=str(tmp_path / "plan"), formats="dxf")
    dxf = tmp_path / "plan.dxf"
    assert dxf.is_file() and rec["scaled"] is True
    polys = _dxf_polylines(dxf)
    V = world_vertices(mesh, api.scene_origin())
    ref = section_mesh(V, np.array([list(p.vertices) for p in mesh.data.polygons]), [0.0, 0.0, z], [0.0, 0.0, 1.0])
    assert len(polys) == len(ref) > 3  # frame outside and inside, rosette, ring, ground, …
    ref_len = sum(polyline_length(q) for q in ref)
    # paper mm at 1:50 → m: × scale / 1000; a closed polyline's last edge back to its start
    dxf_len = sum(np.linalg.norm(np.diff(np.vstack([q, q[:1]]) if c else q, axis=0), axis=1).sum()
                  for q, c in polys) * scale / 1000
    assert dxf_len == pytest.approx(ref_len, rel=1e-6) and rec["length"] == pytest.approx(ref_len, rel=1e-9)
    assert ref_len > 2 * (1.0 + 1.4)  # at least the slab's outline
    print(f"acceptance: section {len(polys)} polylines, {dxf_len:.6f} m (engine {ref_len:.6f} m)")


def _report_without_matplotlib(api, tmp_path, monkeypatch):
    """Export Report with matplotlib unimportable: the HTML with every table, no figure, the note
    that the figures are left out; the modules are restored afterwards."""
    from test_report_no_matplotlib import MPL_MODULES, _parse
    with monkeypatch.context() as mp:
        for name in MPL_MODULES:
            mp.setitem(sys.modules, name, None)
        api.export_report(tmp_path / "report")
        status = bpy.context.scene.pglab.status
    assert "Wrote report_adjustment.json, report_adjustment.html" in status and "Traceback" not in status
    doc = _parse((tmp_path / "report_adjustment.html").read_text(encoding="utf-8"))
    assert not doc.imgs and "no-plots" in doc.ids and "figures of this report are left out" in doc.alltext
    assert f"{bpy.context.scene.pglab.result.sigma0:.4f}" in doc.alltext
    assert sys.modules.get("matplotlib", "absent") is not None  # restored



# ------------------------------------------------------------------------------ 8 development
def test_development_of_a_cylinder_from_the_synthetic_renderer(blender, tmp_path):
    """Render Development of the textured cylinder (tests/_development_scene.py: r 0.5 m, 1 m high,
    six photos rendered by exact ray–cylinder intersection) through the add-on: a full turn at
    5 mm is ⌈2π·0.5/0.005⌉ × ⌈1/0.005⌉ = 629 × 200 cells, covered, with the dark mark where its
    (θ, t) puts it."""
    from PIL import Image as PILImage
    from addon import api
    from addon.scene_project import store_project
    from engine.geometry.rotation import opk_from_matrix
    from engine.project import Image, ObjectPoint, Project
    from test_addon_surface import _read_png
    from _development_scene import BASE, HEIGHT, MARK, R_CYL, outside_photos
    p, paths = Project(), {}
    (tmp_path / "photos").mkdir()
    for iid, cam, R, X0, img in outside_photos():
        p.cameras[cam.id] = cam
        p.images[iid] = Image(iid, cam.id, f"{iid}.png", X0=np.asarray(X0, float), opk=np.array(opk_from_matrix(R)))
        paths[iid] = str(tmp_path / "photos" / f"{iid}.png")
        PILImage.fromarray(img).save(paths[iid])
    p.points["A"] = ObjectPoint("A", XYZ=BASE.astype(float), role="tie")
    p.points["B"] = ObjectPoint("B", XYZ=BASE + [0.0, 0.0, HEIGHT], role="tie")
    store_project(bpy.context.scene, p, filepaths=paths)
    gsd = 0.005
    sheet = api.render_development("A", "B", radius=R_CYL, gsd=gsd, out=str(tmp_path / "dev"), use_mesh=False)
    W, H = math.ceil(2 * math.pi * R_CYL / gsd), math.ceil(HEIGHT / gsd)
    assert (W, H) == (629, 200)
    assert (sheet["width"], sheet["height"]) == (W, H) and sheet["cell_size_m"] == gsd
    assert sheet["cylinder"]["radius"] == R_CYL and sheet["view"] == "outside"
    # whole cells: the last column reaches just past the full turn
    assert 360.0 <= sheet["extent"]["theta_max_deg"] < 360.0 + math.degrees(gsd / R_CYL)
    a = _read_png(tmp_path / "dev.png")
    assert a.shape[:2] == (H, W)
    wf = [float(x) for x in (tmp_path / "dev.pgw").read_text().split()]
    np.testing.assert_allclose(wf, [gsd, 0, 0, -gsd, 0.5 * gsd, HEIGHT - 0.5 * gsd], atol=1e-9)
    # the mark (a 3 cm disc of grey 10 at θ 75°, t 0.62 m; angle origin world +X) within 2 cells
    g = a[..., 0].astype(float)
    valid = a[..., 3] > 0 if a.shape[2] == 4 else np.ones(g.shape, bool)
    assert valid.mean() > 0.97  # the six photos see the whole turn
    rr, cc = np.nonzero((g < 60) & valid)
    exp_c, exp_r = R_CYL * MARK[0] / gsd - 0.5, (HEIGHT - MARK[1]) / gsd - 0.5
    assert abs(cc.mean() - exp_c) <= 2 and abs(rr.mean() - exp_r) <= 2, (rr.mean(), cc.mean(), exp_r, exp_c)
