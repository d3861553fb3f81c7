"""``pglab.orient``: resection, DLT, stepwise stereo, SfM (pycolmap) and bundle adjustment.

Blender code only: the operator reads its properties into an
:class:`engine.workflows.orient.OrientOptions` (defaults and choices of the properties are the
engine's: :class:`~engine.workflows.orient.OrientMethod`, ``OrientOptions``,
:class:`~engine.sfm.options.SfMOptions`, ``BundleOptions``), calls
:func:`engine.workflows.orient.orient_project` — every chain and its georeferencing policy is
the engine's, documented there — and stores the typed
:class:`~engine.workflows.orient.OrientationResult` with the project
(:func:`addon.scene_project.store_project`, the add-on's one result cache
``scene.pglab.result``).

SfM runs on the photos linked to the scene's images and is georeferenced to the control points
measured in them when there are at least three (policy ``auto``: else the free SfM frame with a
warning).  SfM and bundle are long: in the UI they run as a modal operator (worker thread,
progress bar and status text, ESC cancels and leaves the scene unchanged); in background mode
(``bpy.app.background``) or with ``modal=False`` they run synchronously.
"""
from __future__ import annotations

import threading

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from engine.adjustment.bundle import BundleOptions
from engine.sfm.options import ROBUST_LOSSES, SfMOptions
from engine.workflows.orient import METHOD_DESCRIPTIONS, OrientMethod, OrientOptions, option_default

from .operators import guarded

__all__ = ["PGLAB_OT_orient", "CLASSES", "OrientJob", "METHOD_ITEMS", "ROBUST_ITEMS", "LONG_METHODS"]

_LABELS = {OrientMethod.RESECTION: "Resection", OrientMethod.DLT: "DLT", OrientMethod.STEPWISE: "Stepwise Stereo",
           OrientMethod.SFM: "SfM", OrientMethod.BUNDLE: "Bundle Adjustment"}
#: the methods of the panel (EnumProperty items from the engine's enum)
METHOD_ITEMS = [(m.value, _LABELS[m], METHOD_DESCRIPTIONS[m]) for m in OrientMethod if m in _LABELS]
ROBUST_ITEMS = [(r, r.capitalize(), "") for r in ROBUST_LOSSES]
LONG_METHODS = (OrientMethod.SFM, OrientMethod.BUNDLE)


# ============================================================================ modal job
class OrientJob:
    """A worker thread running :func:`engine.workflows.orient.orient_project`; progress and
    cancellation are polled.

    ``progress(fraction, message)`` (the engine callback) records the state and returns False
    once :meth:`cancel` was called, which makes the engine raise ``Cancelled``.  ``output`` is
    the :class:`~engine.workflows.orient.OrientationResult`.
    """

    def __init__(self, project, method, options=None, photos=None):
        self.project, self.method, self.options, self.photos = project, method, options, photos
        self.fraction, self.message = 0.0, "starting"
        self.cancelled = False
        self.done = False
        self.output = None
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def progress(self, fraction, message):
        self.fraction = float(fraction)
        self.message = str(message)
        return not self.cancelled

    def _run(self):
        from engine.workflows.orient import orient_project
        try:
            self.output = orient_project(self.project, self.method, self.options, self.progress, photos=self.photos)
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            self.error = err
        finally:
            self.done = True

    def start(self):
        self.thread.start()
        return self

    def cancel(self):
        self.cancelled = True

    def wait(self, timeout=None):
        self.thread.join(timeout)
        return self.done


# ============================================================================ operator
class PGLAB_OT_orient(Operator):
    """Orient the photos (resection, DLT, stepwise stereo, SfM or bundle adjustment); updates cameras and points"""

    bl_idname = "pglab.orient"
    bl_label = "Orient"
    bl_options = {'REGISTER', 'UNDO'}

    method: EnumProperty(name="Method", items=METHOD_ITEMS, default=OrientMethod.RESECTION.value)
    images: StringProperty(name="Images", default=",".join(option_default(OrientOptions, "images")),
                           description="Comma-separated photos for resection/DLT (empty: all with control)")
    left: StringProperty(name="Left", default=option_default(OrientOptions, "left"),
                         description="Left photo (stepwise)")
    right: StringProperty(name="Right", default=option_default(OrientOptions, "right"),
                          description="Right photo (stepwise)")
    self_calibrate: StringProperty(
        name="Self-calibrate", default=",".join(option_default(BundleOptions, "self_calibrate")),
        description="IO parameters to estimate, e.g. f,cx,cy,k1,k2,p1,p2 (SfM: empty = "
                    + ",".join(option_default(SfMOptions, "self_calibrate")) + ")")
    robust: EnumProperty(name="Robust", default=str(option_default(BundleOptions, "robust")), items=ROBUST_ITEMS)
    snoop: BoolProperty(name="Data Snooping", default=option_default(BundleOptions, "snoop"))
    remove_blunders: BoolProperty(name="Remove Blunders", default=option_default(BundleOptions, "remove_blunders"))
    image_sigma_px: FloatProperty(name="σ image [px]", default=option_default(BundleOptions, "image_sigma_px"),
                                  min=1e-4)
    max_image_size: IntProperty(name="SfM Image Size", default=option_default(SfMOptions, "max_image_size"), min=-1,
                                description="SfM features on photos downscaled to this size (px, −1 = full)")
    modal: BoolProperty(name="Run in Background", default=True, options={'SKIP_SAVE'},
                        description="SfM / bundle: run in a worker thread with a progress bar (UI only)")

    _job = None
    _timer = None

    # ------------------------------------------------------------------ inputs
    def _options(self, context):
        """The operator's properties as (OrientOptions, photos for SfM or None)."""
        from engine.workflows.orient import parse_self_calibrate
        calib = parse_self_calibrate(self.self_calibrate)
        bundle = BundleOptions(self_calibrate=calib, robust=self.robust, snoop=self.snoop or self.remove_blunders,
                               remove_blunders=self.remove_blunders, image_sigma_px=self.image_sigma_px)
        sfm = SfMOptions(max_image_size=int(self.max_image_size),
                         self_calibrate=calib or option_default(SfMOptions, "self_calibrate"))
        opts = OrientOptions(images=tuple(s.strip() for s in self.images.split(",") if s.strip()),
                             left=self.left, right=self.right, bundle=bundle, sfm=sfm)
        photos = None
        if self.method == OrientMethod.SFM:
            from .scene_project import photo_path
            photos = {}
            for item in context.scene.pglab.images:
                p = photo_path(context.scene, item)
                if p is not None:
                    photos[item.name] = p
        return opts, photos

    def _finish(self, context, result):
        from .scene_project import store_project
        counts = store_project(context.scene, result.project, result)
        s0 = result.sigma0
        msg = f"{self.method}: σ0 = " + ("-" if s0 is None else f"{s0:.4g}")
        chk = result.check_rmse
        if chk:
            msg += "; check RMSE " + " ".join("-" if v is None else f"{v:.4f}" for v in chk) + " m"
        msg += f"; {counts['cameras']} cameras"
        for w in result.warnings[:3]:
            self.report({'WARNING'}, str(w))
        return msg

    def execute(self, context):
        if self.method in LONG_METHODS and self.modal and not bpy.app.background and context.window is not None:
            return self._start_modal(context)

        def work():
            from engine.workflows.orient import orient_project
            from .scene_project import project_from_scene
            project = project_from_scene(context.scene)
            opts, photos = self._options(context)
            return self._finish(context, orient_project(project, self.method, opts, photos=photos))

        return guarded(self, context, work)

    # ------------------------------------------------------------------ modal
    def _start_modal(self, context):
        def prepare():
            from .scene_project import project_from_scene
            project = project_from_scene(context.scene)
            opts, photos = self._options(context)
            opts.validate(self.method, project)  # bad options fail now, not in the thread
            self._job = OrientJob(project, self.method, opts, photos).start()
            return {'RUNNING_MODAL'}

        out = guarded(self, context, prepare)
        if out != {'RUNNING_MODAL'}:
            return out
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        context.workspace.status_text_set(f"PGLab {self.method}: starting (Esc cancels)")
        return {'RUNNING_MODAL'}

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        try:
            context.workspace.status_text_set(None)
        except (AttributeError, TypeError):
            pass

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            context.workspace.status_text_set(f"PGLab {self.method}: cancelling…")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        context.window_manager.progress_update(int(100 * job.fraction))
        context.workspace.status_text_set(f"PGLab {self.method}: {100 * job.fraction:.0f} % {job.message}"
                                          " (Esc cancels)")
        if not job.done:
            return {'RUNNING_MODAL'}
        self._cleanup(context)

        def finish():
            if job.error is not None:
                raise job.error
            return self._finish(context, job.output)

        return guarded(self, context, finish)

    def cancel(self, context):
        if self._job is not None:
            self._job.cancel()
            self._job.wait(30)
        self._cleanup(context)


CLASSES = (PGLAB_OT_orient,)
