"""The add-on's one job framework (addon/jobs.py): the worker thread, and the modal operator
mixin driven with stand-in window-manager events (modal operators cannot run in background
mode): progress bar and status text, Esc → the engine's ``Cancelled`` → a warning and the scene
unchanged, a failure in ``finish`` → the scene restored; the orient, build-mesh and ortho
operators on it."""
from __future__ import annotations

import inspect
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import _data_counts, _pg_state, _store, _synthetic  # noqa: E402


class _FakeWM:
    def __init__(self):
        self.progress = []
        self.timers = 0

    def event_timer_add(self, step, window=None):
        self.timers += 1
        return object()

    def event_timer_remove(self, t):
        self.timers -= 1

    def progress_begin(self, a, b):
        self.progress.append("begin")

    def progress_update(self, f):
        self.progress.append(f)

    def progress_end(self):
        self.progress.append("end")

    def modal_handler_add(self, op):
        pass


TIMER = SimpleNamespace(type='TIMER', value='NOTHING')
ESC = SimpleNamespace(type='ESC', value='PRESS')


@pytest.fixture
def ui_session(monkeypatch):
    """``bpy.app.background`` False for addon.jobs (a UI session), and a stand-in context with
    the real scene, a fake window manager and a status-text recorder."""
    import addon.jobs as jobs
    monkeypatch.setattr(jobs, "bpy", SimpleNamespace(app=SimpleNamespace(background=False)))

    def make():
        status = []
        c = bpy.context
        return SimpleNamespace(window=object(), window_manager=_FakeWM(), scene=c.scene, view_layer=c.view_layer,
                               selected_objects=list(c.selected_objects), active_object=c.active_object,
                               evaluated_depsgraph_get=c.evaluated_depsgraph_get,
                               workspace=SimpleNamespace(status_text_set=status.append)), status
    return make


def _plain(cls, **props):
    """A plain-Python stand-in of the registered operator ``cls`` (its functions, its property
    defaults, a report recorder): Blender operator instances cannot be made from Python."""
    from addon.jobs import JobOperator
    ns = {k: v for k, v in vars(cls).items() if inspect.isfunction(v)
          or (k.startswith("_") and not k.startswith("__") and isinstance(v, (str, tuple, bool, int, float)))}
    ns.update(bl_idname=cls.bl_idname, bl_label=cls.bl_label,
              snapshot_at_start=getattr(cls, "snapshot_at_start", False),
              report=lambda self, kind, msg: self.reports.append((next(iter(kind)), msg)))
    op = type(f"Plain{cls.__name__}", (JobOperator,), ns)()
    op.reports = []
    mod, _, name = cls.bl_idname.partition(".")
    for p in getattr(getattr(bpy.ops, mod), name).get_rna_type().properties:
        if p.identifier != "rna_type":
            setattr(op, p.identifier, tuple(p.default_array) if getattr(p, "array_length", 0) else p.default)
    for k, v in props.items():
        setattr(op, k, v)
    return op


def _job_operator(prepare, finish=None):
    from addon.jobs import JobOperator

    class Job(JobOperator):
        bl_label = "Job"
        bl_idname = "pglab.fake_job"

        def __init__(self):
            self.reports, self.finished, self.use_job = [], [], True

        def prepare(self, context):
            return prepare(context)

        def finish(self, context, payload):
            self.finished.append(payload)
            return finish(context, payload) if finish else f"done {payload}"

        def report(self, kind, msg):
            self.reports.append((next(iter(kind)), msg))
    return Job()


def _drive(op, ctx, esc_after=None, limit=1000):
    assert op.invoke(ctx, None) == {'RUNNING_MODAL'}
    for n in range(limit):
        if esc_after is not None and n == esc_after:
            assert op.modal(ctx, ESC) == {'PASS_THROUGH'}
        out = op.modal(ctx, TIMER)
        if out != {'PASS_THROUGH'}:
            return out
        time.sleep(0.01)
    raise AssertionError("the job did not end")


# ------------------------------------------------------------------------------- Job
def test_job_records_progress_cancels_and_hands_over_the_result():
    from addon.jobs import Job
    from engine.errors import Cancelled
    from engine.progress import report

    gate = threading.Event()

    def work(progress):
        report(progress, 0.25, "features")
        gate.wait(5)
        report(progress, 0.5, "matching")
        return 42

    job = Job(work).start()
    for _ in range(500):
        if job.state() == (0.25, "features"):
            break
        time.sleep(0.01)
    assert job.state() == (0.25, "features") and not job.done
    gate.set()
    assert job.wait(5) and job.result() == 42

    gate.clear()
    job = Job(work).start()
    job.cancel()  # Esc: the next report returns False → the engine raises Cancelled
    gate.set()
    assert job.wait(5)
    assert isinstance(job.error, Cancelled) and "matching" in str(job.error)
    with pytest.raises(Cancelled):
        job.result()

    # a cancel after the last report still cancels (Esc leaves the scene unchanged)
    job = Job(lambda progress: 7).start()
    assert job.wait(5)
    job.cancel()
    with pytest.raises(Cancelled):
        job.result()


# --------------------------------------------------------------------- modal operator
def test_modal_job_progress_finish_and_escape(blender, ui_session):
    """The worker's progress reaches the progress bar and the status text; Esc makes the
    progress callback return False → Cancelled → a warning, CANCELLED without finish(); a
    normal run calls finish() on the main thread and reports its message."""
    from engine.errors import Cancelled

    def endless(context):
        def work(progress):
            k = 0
            while True:
                if progress(min(k / 100, 0.99), f"step {k}") is False:
                    raise Cancelled("cancelled: step")
                k += 1
                time.sleep(0.005)
        return work

    ctx, status = ui_session()
    before = (_data_counts(), _pg_state(bpy.context.scene))
    op = _job_operator(endless)
    assert _drive(op, ctx, esc_after=5) == {'CANCELLED'}
    assert op.finished == [] and op.reports == [("WARNING", "Cancelled: Job (step)")]
    assert bpy.context.scene.pglab.status == "Cancelled: Job (step)"
    assert ctx.window_manager.timers == 0 and ctx.window_manager.progress[-1] == "end"
    assert any(isinstance(s, str) and s.startswith("Job: ") and "% step" in s for s in status)
    assert status[-1] is None and (_data_counts(), _pg_state(bpy.context.scene)) == before

    def quick(context):
        def work(progress):
            for k in range(5):
                progress(k / 5, f"k={k}")
            return 42
        return work

    ctx, status = ui_session()
    op = _job_operator(quick)
    assert _drive(op, ctx) == {'FINISHED'}
    assert op.finished == [42] and bpy.context.scene.pglab.status == "done 42"
    assert ("INFO", "done 42") in op.reports
    assert all(0 <= f <= 100 for f in ctx.window_manager.progress if not isinstance(f, str))


def test_modal_job_failure_in_finish_restores_the_scene(blender, ui_session, capsys):
    """A failure while finish() builds the Blender data: what it made is removed, the error is
    reported with its type and the traceback goes to the console."""
    from addon.ops_inspect import local_mesh

    def make_then_fail(context, payload):
        me, _ = local_mesh("half made", np.eye(3))
        obj = bpy.data.objects.new("half made", me)
        context.scene.collection.objects.link(obj)
        context.scene.pglab.status = "changed"
        context.scene.pglab.settings.gcp_sigma = 0.5
        raise MemoryError("out of memory while building the mesh")

    ctx, _ = ui_session()
    before = (_data_counts(), _pg_state(bpy.context.scene), bpy.context.scene.pglab.settings.gcp_sigma)
    op = _job_operator(lambda context: (lambda progress: 1), make_then_fail)
    assert _drive(op, ctx) == {'CANCELLED'}
    assert op.reports == [("ERROR", "MemoryError: out of memory while building the mesh")]
    assert (_data_counts(), _pg_state(bpy.context.scene), bpy.context.scene.pglab.settings.gcp_sigma) == before
    assert "Traceback" in capsys.readouterr().err


def test_modal_orient_progress_finish_and_escape(blender, ui_session):
    """pglab.orient (bundle) as a modal job: progress and stage in the status bar, the result is
    stored on completion; Esc cancels through the engine's callback and changes nothing."""
    import engine.workflows.orient as wo
    from addon.ops_orient import PGLAB_OT_orient
    from addon.scene_project import project_from_scene
    from engine.errors import Cancelled
    from test_addon import _assert_cameras_match_engine

    p, _ = _synthetic(noise_px=0.2)
    _store(p)
    gate = threading.Event()
    real = wo.orient_project

    def slow_orient(project, method, options=None, progress=None, **kw):
        progress(0.4, "iteration 3")
        gate.wait(5)
        if progress(0.9, "iteration 7") is False:
            raise Cancelled("cancelled: iteration 7")
        return real(project, method, options, progress, **kw)

    patch = pytest.MonkeyPatch()
    patch.setattr(wo, "orient_project", slow_orient)
    try:
        ctx, status = ui_session()
        op = _plain(PGLAB_OT_orient, method="bundle")
        assert op.runs_modal(ctx) and not _plain(PGLAB_OT_orient, method="resection").runs_modal(ctx)
        assert op.invoke(ctx, None) == {'RUNNING_MODAL'}
        for _ in range(500):
            if op._job.state()[0] == 0.4:
                break
            time.sleep(0.01)
        assert op.modal(ctx, TIMER) == {'PASS_THROUGH'}
        assert ctx.window_manager.progress[-1] == 40 and "iteration 3" in status[-1]
        assert op.modal(ctx, SimpleNamespace(type='MOUSEMOVE', value='NOTHING')) == {'PASS_THROUGH'}
        gate.set()
        assert op._job.wait(10)
        assert op.modal(ctx, TIMER) == {'FINISHED'}
        assert ctx.window_manager.progress[-1] == "end" and status[-1] is None
        assert bpy.context.scene.pglab.result.method == "bundle"
        assert _assert_cameras_match_engine(bpy.context.scene, project_from_scene(bpy.context.scene)) == 3

        gate.clear()
        before = (_data_counts(), _pg_state(bpy.context.scene), bpy.context.scene.pglab.result.sigma0)
        ctx, status = ui_session()
        op = _plain(PGLAB_OT_orient, method="bundle")
        assert op.invoke(ctx, None) == {'RUNNING_MODAL'}
        assert op.modal(ctx, ESC) == {'PASS_THROUGH'}
        assert op._job.cancelled and "cancelling" in status[-1]
        gate.set()
        assert op._job.wait(10)
        assert op.modal(ctx, TIMER) == {'CANCELLED'}
        assert op.reports[-1] == ("WARNING", "Cancelled: Orient (iteration 7)")
        assert (_data_counts(), _pg_state(bpy.context.scene), bpy.context.scene.pglab.result.sigma0) == before
    finally:
        patch.undo()


def test_modal_orient_bad_options_fail_before_the_worker(blender, ui_session):
    from addon.ops_orient import PGLAB_OT_orient
    p, _ = _synthetic()
    _store(p)
    ctx, _ = ui_session()
    op = _plain(PGLAB_OT_orient, method="bundle", self_calibrate="f,zz")
    assert op.invoke(ctx, None) == {'CANCELLED'}
    assert op._job is None and ctx.window_manager.timers == 0
    assert op.reports[-1][0] == "ERROR" and "unknown zz" in op.reports[-1][1]


def test_modal_ortho_render_cancelled_restores_camera_and_settings(blender, ui_session, tmp_path, monkeypatch):
    """The ortho render as a job: Blender's render job stands in (its handlers fire), a cancelled
    render restores the render settings and removes the ortho camera."""
    import addon.ops_render as R
    from addon.ops_render import PGLAB_OT_render_ortho
    from test_addon_surface import _emission, _quad, _select_only

    wall = _quad("wall", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], _emission("w", (1, 1, 1)))
    _select_only(wall)
    scene = bpy.context.scene
    before = (_data_counts(), sorted(o.name for o in bpy.data.objects), scene.render.resolution_x,
              scene.render.engine, scene.camera)
    started = []

    class FakeRender(R.RenderJob):  # Blender's render job: started, then cancelled in its window
        def start(self):
            for handlers, fn in self._handlers:
                handlers.append(fn)
            started.append((scene.camera.name, scene.render.resolution_x, scene.render.engine))
            return self

    monkeypatch.setattr(R, "RenderJob", FakeRender)
    settings = scene.pglab_ortho  # invoked from the panel: its settings
    settings.plane, settings.gsd, settings.samples, settings.filepath = 'TOP', 0.05, 1, str(tmp_path / "o")
    ctx, _ = ui_session()
    op = _plain(PGLAB_OT_render_ortho)
    assert op.invoke(ctx, None) == {'RUNNING_MODAL'}, op.reports
    assert started == [("Ortho TOP", 20, 'CYCLES')]
    assert op.modal(ctx, TIMER) == {'PASS_THROUGH'}
    ours = [fn for fn in bpy.app.handlers.render_cancel if isinstance(getattr(fn, "__self__", None), FakeRender)]
    assert len(ours) == 1
    ours[0](scene)  # Blender cancels the render (Esc in its window)
    assert op.modal(ctx, TIMER) == {'CANCELLED'}
    assert op.reports[-1] == ("WARNING", "Cancelled: Render Ortho (render cancelled)")
    assert (_data_counts(), sorted(o.name for o in bpy.data.objects), scene.render.resolution_x,
            scene.render.engine, scene.camera) == before
    assert not [fn for fn in bpy.app.handlers.render_cancel if isinstance(getattr(fn, "__self__", None), FakeRender)]
    assert not list(tmp_path.iterdir())
