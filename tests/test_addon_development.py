"""Issue 14 item 5 — developments in the add-on (``pglab.render_development``, pip ``bpy``).

The textured cylinder of tests/test_development.py (r = 0.5 m, 1 m high, six photos rendered by
exact ray–cylinder intersection: tests/_development_scene.py) as an oriented project in
Blender, with a 180-sided mesh of it: the operator fits the radius to the mesh, develops it at
1:50 / 300 dpi from the photos and writes the image (2πr × height in cells, within 1 cell), its
world file and sheet; the dark mark lands where it is on the cylinder; the image is loaded and
shown on a plane excluded from renders.  Refusals (existing files, a grid above the engine's
limit, too few points to fit) write nothing and leave the scene unchanged.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from _development_scene import BASE, HEIGHT, MARK, R_CYL, outside_photos  # noqa: E402
from test_addon_guard import _assert_same, _scene_state  # noqa: E402
from test_addon_jobs import ui_session  # noqa: E402,F401  (a fixture)


def _state():
    bpy.context.view_layer.update()
    return _scene_state()


def _cylinder_mesh(n=180):
    """The cylinder as a mesh object (world coordinates − scene origin)."""
    from addon import scene_origin
    th = 2 * np.pi * np.arange(n) / n
    V = np.concatenate([BASE + np.column_stack([R_CYL * np.cos(th), R_CYL * np.sin(th), np.full(n, z)])
                        for z in (0.0, 0.5, 1.0)]) - scene_origin.get_origin(bpy.context.scene)
    F = [(k * n + i, k * n + (i + 1) % n, (k + 1) * n + (i + 1) % n, (k + 1) * n + i)
         for k in range(2) for i in range(n)]
    me = bpy.data.meshes.new("Tower")
    me.from_pydata([tuple(map(float, v)) for v in V], [], F)
    obj = bpy.data.objects.new("Tower", me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@pytest.fixture
def tower(blender, tmp_path):
    """The oriented project of the six photos (PNG files), axis points A (base) and B (top),
    the tower mesh active."""
    from PIL import Image as PILImage
    from addon.scene_project import store_project
    from engine.geometry.rotation import opk_from_matrix
    from engine.project import Image, ObjectPoint, Project
    folder = tmp_path / "photos"
    folder.mkdir()
    p, paths = Project(), {}
    for iid, cam, R, X0, img in outside_photos():
        p.cameras[cam.id if hasattr(cam, "id") else "c"] = cam
        paths[iid] = str(folder / f"{iid}.png")
        PILImage.fromarray(img).save(paths[iid])
        p.images[iid] = Image(iid, "c", f"{iid}.png", np.array(X0, float), np.array(opk_from_matrix(R)))
    p.points = {"A": ObjectPoint("A", BASE.copy(), role="tie"),
                "B": ObjectPoint("B", BASE + [0.0, 0.0, HEIGHT], role="tie")}
    store_project(bpy.context.scene, p, filepaths=paths)
    obj = _cylinder_mesh()
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    return obj


def test_development_of_the_textured_cylinder(tower, tmp_path):
    from PIL import Image as PILImage
    from addon import api
    gsd = 0.0254 * 50 / 300
    (tmp_path / "dev").mkdir()
    rec = api.render_development("A", "B", radius=0, scale=50, dpi=300, out=tmp_path / "dev" / "tower.png")
    W, H = rec["width"], rec["height"]
    assert abs(W - 2 * math.pi * R_CYL / gsd) <= 1 and abs(H - HEIGHT / gsd) <= 1   # 742 × 237 cells
    assert rec["cell_size_m"] == pytest.approx(gsd, rel=1e-12)
    assert rec["cylinder"]["radius"] == pytest.approx(R_CYL, abs=1e-6)            # fitted to the mesh
    np.testing.assert_allclose(rec["cylinder"]["base"], BASE, atol=1e-12)
    assert rec["on_mesh"] and rec["view"] == "outside" and rec["valid_fraction"] > 0.97
    folder = tmp_path / "dev"
    assert sorted(p.name for p in folder.iterdir()) == ["tower.pgw", "tower.png", "tower.sheet.json"]
    sheet = json.loads((folder / "tower.sheet.json").read_text())
    assert (sheet["width"], sheet["height"]) == (W, H)
    wf = [float(x) for x in (folder / "tower.pgw").read_text().split()]
    np.testing.assert_allclose(wf, [gsd, 0, 0, -gsd, 0.5 * gsd, HEIGHT - 0.5 * gsd], atol=1e-9)
    # the Blender image, and the mark where it is on the cylinder (s = r θ, rows from the top)
    image = rec["image"]
    assert tuple(image.size) == (W, H) and image.filepath.endswith("tower.png")
    rgba = np.asarray(PILImage.open(folder / "tower.png").convert("RGBA"), float)
    rr, cc = np.nonzero((rgba[..., 0] < 60) & (rgba[..., 3] > 0))
    assert abs(cc.mean() - (R_CYL * MARK[0] / gsd - 0.5)) <= 2
    assert abs(rr.mean() - ((HEIGHT - MARK[1]) / gsd - 0.5)) <= 2
    plane = rec["object"]
    assert plane is not None and plane.hide_render and plane.users_collection[0].name == "PGLab Developments"
    assert plane.users_collection[0].hide_render
    dims = np.array(plane.dimensions)
    assert sorted(dims)[1:] == pytest.approx(sorted([W * gsd, H * gsd]), abs=1e-5)


def test_refused_developments_write_nothing(tower, tmp_path):
    from addon import api
    out = tmp_path / "dev.png"
    out.write_bytes(b"not mine")
    bpy.context.view_layer.objects.active = None  # no mesh: the radius is fitted to the selected points
    before = _state()
    with pytest.raises(api.OperatorError, match=r"dev\.png exists: choose another output path or tick Overwrite"):
        api.render_development("A", "B", radius=0.5, use_mesh=False, out=out)
    with pytest.raises(api.OperatorError, match=r"max_pixels: .* cells, about .* GiB > 250000000"):
        api.render_development("A", "B", radius=0.5, gsd=1e-5, use_mesh=False, out=tmp_path / "huge.png")
    with pytest.raises(api.OperatorError, match="radius 0 fits the radius to selected points: 0 found"):
        api.render_development("A", "B", radius=0, use_mesh=False, out=tmp_path / "fit.png")
    _assert_same(_state(), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dev.png", "photos"]
    assert out.read_bytes() == b"not mine"
    # on the cylinder itself (no mesh), inside view, a GSD, overwriting
    rec = api.render_development("A", "B", radius=0.5, gsd=0.01, view="inside", use_mesh=False, out=out,
                                 overwrite=True, show_plane=False)
    assert not rec["on_mesh"] and rec["view"] == "inside" and rec["object"] is None
    assert rec["width"] == math.ceil(2 * math.pi * 0.5 / 0.01) and rec["height"] == 100


def _run_job(op, ctx, esc=False, limit=2000):
    """The operator as the panel runs it after its dialog: ``execute`` starts the job, the timer
    drives it (``esc``: Esc pressed at the first tick)."""
    import time
    from test_addon_jobs import ESC, TIMER
    assert op.execute(ctx) == {'RUNNING_MODAL'}
    if esc:
        assert op.modal(ctx, ESC) == {'PASS_THROUGH'}
    for _ in range(limit):
        out = op.modal(ctx, TIMER)
        if out != {'PASS_THROUGH'}:
            return out
        time.sleep(0.01)
    raise AssertionError("the job did not end")


def test_development_from_the_panel_runs_as_a_job_and_esc_cancels(tower, tmp_path, ui_session):
    from addon.ops_development import PGLAB_OT_render_development
    from test_addon_jobs import _plain
    props = dict(axis_a="A", axis_b="B", radius=0.5, gsd=0.01, use_mesh=False, from_panel=True,
                 out=str(tmp_path / "job.png"))
    before = _state()
    ctx, status = ui_session()
    op = _plain(PGLAB_OT_render_development, **props)
    assert op.runs_modal(ctx)
    assert _run_job(op, ctx, esc=True) == {'CANCELLED'}
    assert op.reports[-1][0] == "WARNING" and op.reports[-1][1].startswith("Cancelled: Render Development")
    _assert_same(_state(), before)
    assert not list(tmp_path.glob("job*"))
    ctx, status = ui_session()
    op = _plain(PGLAB_OT_render_development, **props)
    assert _run_job(op, ctx) == {'FINISHED'}
    assert any("reading photo" in s or "developing" in s for s in status if s)
    assert sorted(p.name for p in tmp_path.glob("job*")) == ["job.pgw", "job.png", "job.sheet.json"]


@pytest.mark.parametrize("target", ["engine.ortho.development.development", "engine.io.jsonio.write_json"])
def test_development_job_failure_in_the_worker_or_the_finish_changes_nothing(tower, tmp_path, ui_session,
                                                                            monkeypatch, target):
    from addon.ops_development import PGLAB_OT_render_development
    from test_addon_jobs import _plain

    def fail(*args, **kwargs):
        raise MemoryError("injected failure")

    monkeypatch.setattr(target, fail)
    before = _state()
    ctx, _ = ui_session()
    op = _plain(PGLAB_OT_render_development, axis_a="A", axis_b="B", radius=0.5, gsd=0.01, use_mesh=False,
                from_panel=True, out=str(tmp_path / "job.png"))
    assert _run_job(op, ctx) == {'CANCELLED'}
    assert op.reports[-1] == ("ERROR", "MemoryError: injected failure")
    _assert_same(_state(), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos"]
