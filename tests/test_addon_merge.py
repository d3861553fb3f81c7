"""Importing image measurements the project already has (Import Observations, the measurements
of a gcp_list.txt in Import Control Points): the ``existing`` policy replaces or keeps them and
the report says how many were added / replaced / kept; invoked from the UI the operator asks
first (a dialog) and stores nothing until the user chose."""
from __future__ import annotations

import inspect
from types import SimpleNamespace

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import _RecordingLayout, _gcp_text, _store, _synthetic  # noqa: E402
from test_addon_guard import _assert_same, _scene_state  # noqa: E402


@pytest.fixture
def block(blender, tmp_path):
    """The synthetic block in the scene and an observations.csv with one measurement it has
    (IMG_1/G01, moved by 0.75 px) and one it has not (IMG_1/NEW)."""
    p, _ = _synthetic()
    _store(p)
    old = {(o.image, o.point): o.uv.copy() for o in p.observations}
    u, v = old["IMG_1", "G01"] + 0.75
    f = tmp_path / "observations.csv"
    f.write_text(f"image,point,x,y,sx,sy\nIMG_1,G01,{u!r},{v!r},0.5,0.5\nIMG_1,NEW,120.5,130.25,0.5,0.5\n")
    return f, old


def _uv(image, point):
    for o in bpy.context.scene.pglab.observations:
        if (o.image, o.point) == (image, point):
            return np.array([float(t) for t in o.uv_repr.split()])
    return None


def test_keep_then_replace_and_the_report_counts(block, capsys):
    f, old = block
    n0 = len(bpy.context.scene.pglab.observations)
    assert bpy.ops.pglab.import_observations(filepath=str(f), existing="keep") == {'FINISHED'}
    line = "Imported 2 image measurements: 1 added, 1 already measured (kept)"
    assert bpy.context.scene.pglab.status == line and f"Info: {line}" in capsys.readouterr().out
    np.testing.assert_array_equal(_uv("IMG_1", "G01"), old["IMG_1", "G01"])
    np.testing.assert_array_equal(_uv("IMG_1", "NEW"), [120.5, 130.25])
    assert len(bpy.context.scene.pglab.observations) == n0 + 1
    assert bpy.ops.pglab.import_observations(filepath=str(f)) == {'FINISHED'}  # the default: replace
    assert bpy.context.scene.pglab.status == "Imported 2 image measurements: 0 added, 2 replaced"
    np.testing.assert_allclose(_uv("IMG_1", "G01"), old["IMG_1", "G01"] + 0.75, atol=1e-12)
    assert len(bpy.context.scene.pglab.observations) == n0 + 1  # replaced, never duplicated


def test_gcp_list_measurements_keep(blender, tmp_path):
    p, _ = _synthetic()
    _store(p)
    f = tmp_path / "gcp_list.txt"
    f.write_text(_gcp_text(p, ["G01", "G02"]))  # 2 points × 2 photos the project has measured
    before = {(o.image, o.point): o.uv_repr for o in bpy.context.scene.pglab.observations}
    assert bpy.ops.pglab.import_control_points(filepath=str(f), existing="keep") == {'FINISHED'}
    assert "image measurements: 0 added, 4 already measured (kept)" in bpy.context.scene.pglab.status
    assert {(o.image, o.point): o.uv_repr for o in bpy.context.scene.pglab.observations} == before


class _WM:
    def __init__(self):
        self.calls = []

    def fileselect_add(self, op):
        self.calls.append("fileselect")

    def invoke_props_dialog(self, op, **kw):
        self.calls.append(("dialog", kw.get("title")))
        return {'RUNNING_MODAL'}


def _stand_in(cls, **props):
    """A plain-Python stand-in of the registered operator ``cls`` (its and its mixins' add-on
    functions, its property defaults, a report recorder)."""
    ns = {}
    for klass in reversed(cls.__mro__):
        if klass.__module__.startswith("addon"):
            ns.update({k: v for k, v in vars(klass).items() if inspect.isfunction(v)})
    ns.update(bl_idname=cls.bl_idname, bl_label=cls.bl_label,
              report=lambda self, kind, msg: self.reports.append((next(iter(kind)), msg)))
    op = type(f"Plain{cls.__name__}", (), ns)()
    op.reports = []
    mod, _, name = cls.bl_idname.partition(".")
    rna = getattr(getattr(bpy.ops, mod), name).get_rna_type()
    op.properties = SimpleNamespace(bl_rna=rna)
    for p in rna.properties:
        if p.identifier != "rna_type":
            setattr(op, p.identifier, [] if p.type == "COLLECTION" else getattr(p, "default", None))
    for k, v in props.items():
        setattr(op, k, v)
    return op


def test_the_ui_asks_before_replacing_or_keeping(block):
    from addon.ops_import import PGLAB_OT_import_observations
    f, old = block
    ctx = SimpleNamespace(scene=bpy.context.scene, view_layer=bpy.context.view_layer, window=object(),
                          window_manager=_WM())
    op = _stand_in(PGLAB_OT_import_observations)
    assert op.invoke(ctx, None) == {'RUNNING_MODAL'} and op.ask
    op.filepath = str(f)  # chosen in the file browser, whose side panel shows the policy
    log = []
    op.layout = _RecordingLayout(log)
    op.draw(ctx)
    assert ("prop", "existing") in log and ("prop", "replace") in log and ("prop", "ask") not in log
    before = _scene_state()
    assert op.execute(ctx) == {'RUNNING_MODAL'}  # 1 of the 2 exists: the question, nothing stored
    assert ctx.window_manager.calls == ["fileselect", ("dialog", "Existing Measurements")]
    assert op.n_existing == 1 and not op.ask
    _assert_same(_scene_state(), before)
    log.clear()
    op.draw(ctx)
    assert log == [("label", "1 measurement(s) of photo/point pairs the project already has:"), ("prop", "existing")]
    op.existing = "keep"  # the user's answer, then OK runs execute again
    assert op.execute(ctx) == {'FINISHED'}
    assert op.reports == [("INFO", "Imported 2 image measurements: 1 added, 1 already measured (kept)")]
    np.testing.assert_array_equal(_uv("IMG_1", "G01"), old["IMG_1", "G01"])


def test_the_ui_does_not_ask_when_nothing_exists(blender, tmp_path):
    from addon.ops_import import PGLAB_OT_import_observations
    p, _ = _synthetic()
    _store(p)
    f = tmp_path / "observations.csv"
    f.write_text("image,point,x,y,sx,sy\nIMG_2,NEW,120.5,130.25,0.5,0.5\n")
    ctx = SimpleNamespace(scene=bpy.context.scene, view_layer=bpy.context.view_layer, window=object(),
                          window_manager=_WM())
    op = _stand_in(PGLAB_OT_import_observations)
    op.invoke(ctx, None)
    op.filepath = str(f)
    assert op.execute(ctx) == {'FINISHED'}
    assert ctx.window_manager.calls == ["fileselect"]
    assert op.reports == [("INFO", "Imported 1 image measurements: 1 added")]


def test_measuring_again_says_it_replaced(blender):
    p, _ = _synthetic()
    _store(p)
    assert bpy.ops.pglab.measure_point(image="IMG_1", point="Q1", u=100.0, v=80.0, method="none",
                                       predict=False) == {'FINISHED'}
    assert bpy.context.scene.pglab.status == "Q1 measured in IMG_1 at (100.00, 80.00)"
    assert bpy.ops.pglab.measure_point(image="IMG_1", point="Q1", u=101.5, v=80.0, method="none",
                                       predict=False) == {'FINISHED'}
    assert bpy.context.scene.pglab.status == ("Q1 measured in IMG_1 at (101.50, 80.00) "
                                              "(replaced its earlier measurement there)")
    assert sum(1 for o in bpy.context.scene.pglab.observations if o.point == "Q1") == 1
