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
warning).  SfM and bundle are long: invoked from the panel they run as a job of
:mod:`addon.jobs` (worker thread, progress bar and status text, Esc cancels and leaves the
scene unchanged); ``execute`` (scripts), background mode and ``use_job=False`` run them
synchronously.  The other methods always run synchronously.
"""
from __future__ import annotations

from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from .engine.adjustment.bundle import BundleOptions
from .engine.sfm.options import ROBUST_LOSSES, SfMOptions
from .engine.workflows.orient import METHOD_DESCRIPTIONS, OrientMethod, OrientOptions, option_default
from .jobs import JobOperator

__all__ = ["PGLAB_OT_orient", "METHOD_ITEMS", "ROBUST_ITEMS", "LONG_METHODS"]

_LABELS = {OrientMethod.RESECTION: "Resection", OrientMethod.DLT: "DLT", OrientMethod.STEPWISE: "Stepwise Stereo",
           OrientMethod.SFM: "SfM", OrientMethod.BUNDLE: "Bundle Adjustment"}
#: the methods of the panel (EnumProperty items from the engine's enum)
METHOD_ITEMS = [(m.value, _LABELS[m], METHOD_DESCRIPTIONS[m]) for m in OrientMethod if m in _LABELS]
ROBUST_ITEMS = [(r, r.capitalize(), "") for r in ROBUST_LOSSES]
#: the methods run as a modal job from the panel
LONG_METHODS = (OrientMethod.SFM, OrientMethod.BUNDLE)


class PGLAB_OT_orient(JobOperator, Operator):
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

    # ------------------------------------------------------------------ inputs
    def _options(self, context):
        """The operator's properties as (OrientOptions, photos for SfM or None)."""
        from .engine.workflows.orient import parse_self_calibrate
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

    def runs_modal(self, context) -> bool:
        return self.method in LONG_METHODS and JobOperator.runs_modal(self, context)

    def prepare(self, context):
        from .engine.workflows.orient import orient_project
        from .scene_project import project_from_scene
        project = project_from_scene(context.scene)
        opts, photos = self._options(context)
        opts.validate(self.method, project)  # bad options fail now, not in the worker
        method = self.method

        def work(progress):
            return orient_project(project, method, opts, progress, photos=photos)
        return work

    def finish(self, context, result):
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
