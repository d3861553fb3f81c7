"""Issue 14 item 4 — sections of a mesh in the add-on (``pglab.section``, pip ``bpy``).

A box and a 64-sided cylinder made here (vertices exact in float32), in a scene whose origin
is far from Blender's (world = Blender + origin): horizontal, vertical and view sections give
the expected closed polylines, the DXF re-read at 1:50 has the section's numbers in paper mm
(within 1e-6 mm), the SVG exists, the curve object has one spline per polyline in the excluded
*PGLab Sections* collection; a refused run (existing output without ``overwrite``, a plane
missing the mesh) writes nothing and leaves the scene unchanged.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon_guard import _assert_same, _scene_state  # noqa: E402

ORIGIN = np.array([4213000.0, 3182000.0, 250.0])
#: box in world coordinates: x 0.5 … 2.5, y −1 … 0, z 0 … 3 (relative to ORIGIN)
BOX_LO, BOX_HI = np.array([0.5, -1.0, 0.0]), np.array([2.5, 0.0, 3.0])
N_CYL, R_CYL = 64, 0.5


def _state():
    bpy.context.view_layer.update()
    return _scene_state()


def _mesh_object(name, V, F, location=(0.0, 0.0, 0.0)):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in V], [], [tuple(map(int, f)) for f in F])
    obj = bpy.data.objects.new(name, me)
    obj.location = location
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _box(name="Box"):
    lo, hi = BOX_LO, BOX_HI
    V = [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return _mesh_object(name, V, quads, location=(1.0, 2.0, 0.0))   # Blender location: world − origin


def _cylinder(name="Cylinder"):
    th = 2 * np.pi * np.arange(N_CYL) / N_CYL
    ring = np.column_stack([R_CYL * np.cos(th), R_CYL * np.sin(th)])
    V = [[x, y, z] for z in (0.0, 2.0) for x, y in ring]
    F = [(i, (i + 1) % N_CYL, N_CYL + (i + 1) % N_CYL, N_CYL + i) for i in range(N_CYL)]
    return _mesh_object(name, V, F, location=(-3.0, 0.0, 0.0))


@pytest.fixture
def scene(blender):
    from addon import scene_origin
    scene_origin.set_origin(bpy.context.scene, ORIGIN)
    box, cyl = _box(), _cylinder()
    bpy.context.view_layer.objects.active = box
    bpy.context.view_layer.update()
    return box, cyl


def _read_dxf(path):
    """``[(closed, (K, 2) vertices)]`` of the POLYLINE entities and the header's $INSUNITS."""
    lines = path.read_text().splitlines()
    pairs = [(int(lines[i]), lines[i + 1]) for i in range(0, len(lines) - 1, 2)]
    out, cur, units, k = [], None, None, 0
    while k < len(pairs):
        code, value = pairs[k]
        if code == 9 and value == "$INSUNITS":
            units = int(pairs[k + 1][1])
        if code == 0 and value == "POLYLINE":
            cur = [False, []]
        elif code == 70 and cur is not None and not cur[1]:
            cur[0] = bool(int(value) & 1)
        elif code == 0 and value == "VERTEX":
            cur[1].append([None, None])
        elif code in (10, 20) and cur is not None and cur[1]:
            cur[1][-1][code // 10 - 1] = float(value)
        elif code == 0 and value == "SEQEND":
            out.append((cur[0], np.array(cur[1])))
            cur = None
        k += 1
    return out, units


def _perimeter(P, closed=True):
    Q = np.vstack([P, P[:1]]) if closed else P
    return float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))


def test_horizontal_section_of_a_box_and_a_cylinder(scene, tmp_path):
    from addon import api
    box, cyl = scene
    rec = api.section(box, plane="horizontal", height=ORIGIN[2] + 1.25, scale=50, out=tmp_path / "plan")
    assert rec["polylines"] == 1 and rec["closed"] == 1 and rec["scale"] == 50.0
    assert rec["length"] == pytest.approx(6.0, abs=1e-9)
    assert rec["scaled"] is True  # no photos: lengths are the model's metres
    assert sorted(rec["files"]) == [str(tmp_path / "plan.dxf"), str(tmp_path / "plan.svg")]
    assert "<svg" in (tmp_path / "plan.svg").read_text()
    ents, units = _read_dxf(tmp_path / "plan.dxf")
    assert units == 4 and len(ents) == 1 and ents[0][0]
    P = ents[0][1]
    # paper mm at 1:50: u, v = world X, Y [m] × 20 (the box at Blender x + 1, y + 2, world + origin)
    lo = (BOX_LO[:2] + [1.0, 2.0] + ORIGIN[:2]) * 20.0
    hi = (BOX_HI[:2] + [1.0, 2.0] + ORIGIN[:2]) * 20.0
    np.testing.assert_allclose(P.min(axis=0), lo, rtol=0, atol=1e-6)
    np.testing.assert_allclose(P.max(axis=0), hi, rtol=0, atol=1e-6)
    assert _perimeter(P) == pytest.approx(6.0 * 20.0, abs=1e-6)
    obj = rec["object"]
    assert obj.type == 'CURVE' and len(obj.data.splines) == 1 and obj.data.splines[0].use_cyclic_u
    assert len(obj.data.splines[0].points) == len(P) == 8  # the corners and the side faces' diagonals
    coll = obj.users_collection[0]
    assert coll.name == "PGLab Sections" and coll.hide_render and obj.hide_render
    # the curve lies on the section in Blender coordinates (world − origin)
    M = np.array(obj.matrix_world)
    pts = np.array([list(p.co)[:3] for p in obj.data.splines[0].points]) @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(pts[:, 2], 1.25, atol=1e-6)
    # the 64-sided cylinder: its polygon perimeter, within 1e-6 m (float32 vertices)
    rec = api.section(cyl, plane="horizontal", height=ORIGIN[2] + 1.0, scale=50, out=tmp_path / "cyl",
                      formats="dxf")
    expected = 2 * N_CYL * R_CYL * math.sin(math.pi / N_CYL)
    assert rec["polylines"] == 1 and rec["closed"] == 1
    assert rec["length"] == pytest.approx(expected, abs=1e-6)
    ents, _ = _read_dxf(tmp_path / "cyl.dxf")
    assert len(ents[0][1]) == 2 * N_CYL and _perimeter(ents[0][1]) == pytest.approx(20.0 * expected, abs=2e-5)
    assert not (tmp_path / "cyl.svg").exists()
    centre = ents[0][1].mean(axis=0) / 20.0 - ORIGIN[:2]
    np.testing.assert_allclose(centre, [-3.0, 0.0], atol=1e-6)


def test_vertical_section_through_two_points_and_across_the_view(scene, tmp_path):
    from addon import api
    from addon.scene_project import store_project
    from engine.project import ObjectPoint, Project
    box, _ = scene
    # two tie points of the project (world), the plane y = world −0.5 + 2 (through the box)
    y = ORIGIN[1] + 2.0 - 0.5
    pts = {"A": ObjectPoint("A", np.array([ORIGIN[0], y, ORIGIN[2]]), role="tie"),
           "B": ObjectPoint("B", np.array([ORIGIN[0] + 5.0, y, ORIGIN[2]]), role="tie")}
    store_project(bpy.context.scene, Project(points=pts))
    rec = api.section(box, plane="vertical", point_a="A", point_b="B", scale=50, out=tmp_path / "v")
    assert rec["polylines"] == 1 and rec["closed"] == 1
    assert rec["length"] == pytest.approx(2 * (2.0 + 3.0), abs=1e-9)
    ents, _ = _read_dxf(tmp_path / "v.dxf")
    P = ents[0][1] / 20.0  # u from A along +X, v = Z − Z of A
    np.testing.assert_allclose(P.min(axis=0), [1.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(P.max(axis=0), [3.5, 3.0], atol=1e-9)
    # the two selected point empties give the same plane
    empties = [o for o in bpy.data.objects if o.get("pglab_point") in ("A", "B")]
    api.select(empties)
    rec2 = api.section(box, plane="vertical", scale=50, out=tmp_path / "v2")
    assert rec2["length"] == pytest.approx(rec["length"], abs=1e-12)
    assert rec2["frame"] == rec["frame"]
    # across the view of the scene camera (background mode), looking down: a plan through the centre
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    bpy.context.scene.collection.objects.link(cam)
    cam.location = (2.5, 1.5, 20.0)
    bpy.context.scene.camera = cam
    rec3 = api.section(box, plane="view", scale=100, out=tmp_path / "view")
    assert rec3["polylines"] == 1 and rec3["length"] == pytest.approx(6.0, abs=1e-6)
    np.testing.assert_allclose(rec3["frame"]["normal"], [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(rec3["frame"]["point"][2], ORIGIN[2] + 1.5, atol=1e-6)
    assert len([o for o in bpy.data.objects if o.get("pglab_section")]) == 3


def test_refused_sections_write_nothing_and_leave_the_scene(scene, tmp_path, monkeypatch):
    from addon import api
    box, _ = scene
    api.section(box, plane="horizontal", height=ORIGIN[2] + 1.0, out=tmp_path / "plan")
    dxf_before = (tmp_path / "plan.dxf").read_bytes()
    before = _state()
    with pytest.raises(api.OperatorError, match=r"plan\.dxf exists: choose another output path or tick Overwrite"):
        api.section(box, plane="horizontal", height=ORIGIN[2] + 2.0, out=tmp_path / "plan")
    _assert_same(_state(), before)
    assert (tmp_path / "plan.dxf").read_bytes() == dxf_before
    # a plane missing the mesh: nothing written
    with pytest.raises(api.OperatorError, match="does not cut Box"):
        api.section(box, plane="horizontal", height=ORIGIN[2] + 10.0, out=tmp_path / "miss")
    _assert_same(_state(), before)
    assert not list(tmp_path.glob("miss*"))
    # bad formats, unknown points
    with pytest.raises(api.OperatorError, match="choose dxf and/or svg"):
        api.section(box, formats="pdf", out=tmp_path / "x")
    with pytest.raises(api.OperatorError, match="No project in the scene"):
        api.section(box, plane="vertical", point_a="Q1", point_b="Q2", out=tmp_path / "x")
    _assert_same(_state(), before)
    # a failure after the files were written and the curve object made removes them again
    import addon.ops_section as S
    real = S.link_section

    def fail(*args, **kwargs):
        real(*args, **kwargs)
        raise MemoryError("injected failure")

    curves = sorted(c.name for c in bpy.data.curves)
    with monkeypatch.context() as mp:
        mp.setattr(S, "link_section", fail)
        with pytest.raises(api.OperatorError, match="MemoryError: injected failure"):
            api.section(box, plane="horizontal", height=ORIGIN[2] + 1.0, out=tmp_path / "late")
    _assert_same(_state(), before)
    assert sorted(c.name for c in bpy.data.curves) == curves  # the guard removes the new curve data too
    assert not list(tmp_path.glob("late*"))
    # overwrite replaces the files
    rec = api.section(box, plane="horizontal", height=ORIGIN[2] + 2.0, out=tmp_path / "plan", overwrite=True)
    assert (tmp_path / "plan.dxf").read_bytes() != dxf_before and rec["closed"] == 1
    assert json.loads(rec["object"]["pglab_section"])["mesh"] == "Box"
