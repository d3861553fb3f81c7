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
from .engine.adjustment.bundle.options import Datum
from .engine.errors import PglabError
from .engine.options import choices
from .engine.sfm.options import ROBUST_LOSSES, Matcher, SfMOptions
from .engine.workflows.orient import METHOD_DESCRIPTIONS, OrientMethod, OrientOptions, option_default
from .guard import UserError
from .jobs import JobOperator
from .ops_masks import MASK_ITEMS

__all__ = ["PGLAB_OT_orient", "METHOD_ITEMS", "ROBUST_ITEMS", "DATUM_ITEMS", "MATCHER_ITEMS", "LONG_METHODS",
           "scale_source", "resolve_datum", "camera_calibration"]

_LABELS = {OrientMethod.RESECTION: "Resection", OrientMethod.DLT: "DLT", OrientMethod.STEPWISE: "Stepwise Stereo",
           OrientMethod.SFM: "SfM", OrientMethod.BUNDLE: "Bundle Adjustment"}
#: the methods of the panel (EnumProperty items from the engine's enum)
METHOD_ITEMS = [(m.value, _LABELS[m], METHOD_DESCRIPTIONS[m]) for m in OrientMethod if m in _LABELS]
ROBUST_ITEMS = [(r, r.capitalize(), "") for r in ROBUST_LOSSES]
_DATUM_TEXT = {
    Datum.AUTO: ("Automatic", "Control points if observed, else GNSS positions, else a fixed image scaled by "
                              "the scale bars, else a free network (unscaled)"),
    Datum.CONTROL: ("Control", "Control points (fixed or weighted)"),
    Datum.GNSS: ("GNSS", "Weighted GNSS camera positions"),
    Datum.FREE: ("Free Network", "Inner constraints on the cameras: shape only (scaled by scale bars if any)"),
    Datum.FIXED_IMAGE: ("Fixed Image", "One photo fixed; the scale from the scale bars (else one base component)"),
}
#: the datum choices of the bundle (the engine's Datum, without "none": a BAL-only minimisation)
DATUM_ITEMS = [(d, *_DATUM_TEXT.get(Datum(d), (d.replace("_", " ").title(), ""))) for d in choices(Datum)
               if d != Datum.NONE]
MATCHER_ITEMS = [(m, m.capitalize(), "All photo pairs" if m == Matcher.EXHAUSTIVE
                  else "Each photo with its successors in file-name order") for m in choices(Matcher)]
#: the camera editor's self-calibration flags → IO parameters
CAMERA_FLAGS = (("calib_f", ("f",)), ("calib_pp", ("cx", "cy")), ("calib_k1", ("k1",)), ("calib_k2", ("k2",)),
                ("calib_k3", ("k3",)), ("calib_p", ("p1", "p2")))
#: next steps appended to engine messages (substring → hint)
_HINTS = {
    "no photo has measured control points": "measure control points (2 Control), or choose Method SfM for "
                                            "photos without control",
    "no datum": "choose a Datum (Free Network, or Fixed Image with scale bars) in 3 Orient, or add control",
    "but no control point is observed": "measure control points (2 Control), or choose Datum Free Network",
    "DLT needs at least 6 control points": "measure more control points (2 Control) or use Resection / SfM",
}


def scale_source(project) -> str | None:
    """What gives the block its scale (:func:`engine.measurement.project_frame.scale_source`):
    ``"control"``, ``"gnss"``, ``"scale bars"`` or None (unscaled)."""
    from .engine.measurement.project_frame import scale_source as engine_scale_source
    return engine_scale_source(project)


def resolve_datum(project, datum) -> tuple[str, str | None]:
    """The bundle datum for ``datum`` (an item of :data:`DATUM_ITEMS`) and a note: ``auto``
    without control and GNSS becomes ``fixed_image`` with scale bars, else ``free`` (the engine's
    own ``auto`` needs control or GNSS)."""
    src = scale_source(project)
    if datum != Datum.AUTO:
        if src is None and datum in (Datum.FREE, Datum.FIXED_IMAGE):
            return str(datum), (f"datum: {'free network' if datum == Datum.FREE else 'fixed image'} without control, "
                                "GNSS or scale bar: lengths are unscaled — add a scale bar (2 Control) or control points")
        return str(datum), None
    if src in ("control", "gnss"):
        return str(Datum.AUTO), None
    if src == "scale bars":
        return str(Datum.FIXED_IMAGE), "datum: fixed image, scaled by the scale bars (no control, no GNSS)"
    return str(Datum.FREE), ("datum: free network (no control, no GNSS, no scale bar): lengths are unscaled — "
                             "add a scale bar (2 Control) or control points")


def camera_calibration(scene, names: tuple):
    """The bundle's ``self_calibrate``: ``names`` for every camera, or per camera id ``names``
    plus the flags ticked in the camera editor when any camera has some."""
    per = {}
    for cam in scene.pglab.cameras:
        own = [n for flag, params in CAMERA_FLAGS if getattr(cam, flag) for n in params]
        per[cam.name] = tuple(dict.fromkeys(tuple(names) + tuple(own)))
    if not any(len(v) > len(names) for v in per.values()):
        return tuple(names)
    return per


def _with_hint(err: PglabError):
    text = str(err)
    for key, hint in _HINTS.items():
        if key in text:
            return UserError(f"{text}: {hint}")
    return None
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
    max_num_features: IntProperty(name="SfM Features", default=option_default(SfMOptions, "max_num_features"),
                                  min=16, description="SIFT features per photo at most")
    matcher: EnumProperty(name="SfM Matcher", items=MATCHER_ITEMS, default=str(option_default(SfMOptions, "matcher")))
    masks: EnumProperty(name="SfM Masks", items=MASK_ITEMS, default=str(option_default(SfMOptions, "masks")),
                        description="No SfM features in the background (the photos' mask files, or automatic)")
    datum: EnumProperty(name="Datum", items=DATUM_ITEMS, default=str(option_default(BundleOptions, "datum")),
                        description="How position, attitude and scale of the block are defined (bundle)")

    _datum_note = None

    # ------------------------------------------------------------------ inputs
    def _options(self, context):
        """The operator's properties as (OrientOptions, photos for SfM or None)."""
        from .engine.workflows.orient import parse_self_calibrate
        from .scene_project import project_from_scene
        calib = parse_self_calibrate(self.self_calibrate)
        datum, self._datum_note = resolve_datum(project_from_scene(context.scene), self.datum)
        bundle = BundleOptions(self_calibrate=camera_calibration(context.scene, calib), robust=self.robust,
                               snoop=self.snoop or self.remove_blunders, datum=datum,
                               remove_blunders=self.remove_blunders, image_sigma_px=self.image_sigma_px)
        masker = None
        if self.masks == "auto":
            from .engine.surface.masks import MaskOptions
            from .engine.workflows.photos import auto_masker
            masker = auto_masker(MaskOptions(mode=self.masks))
        sfm = SfMOptions(max_image_size=int(self.max_image_size), max_num_features=int(self.max_num_features),
                         matcher=self.matcher, self_calibrate=calib or option_default(SfMOptions, "self_calibrate"),
                         masks=self.masks, auto_masker=masker)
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
        if not project.images:
            raise UserError("No photos in the scene: import photos (1 Images) or a project first")
        if method == OrientMethod.SFM and not photos:
            raise UserError("SfM needs the photo files: none of the scene's photos was found on disk — "
                            "import them again (1 Images)")

        def work(progress):
            try:
                return orient_project(project, method, opts, progress, photos=photos)
            except PglabError as err:
                hinted = _with_hint(err)
                if hinted is None:
                    raise
                raise hinted from err
        return work

    def finish(self, context, result):
        from .ops_scale import remember_result
        from .scene_project import store_project
        store_project(context.scene, result.project, result)
        remember_result(result.project, result.bundle)
        s0 = result.sigma0
        msg = f"{self.method}: σ0 = " + ("-" if s0 is None else f"{s0:.4g}")
        chk = result.check_rmse
        if chk:
            msg += "; check RMSE " + " ".join("-" if v is None else f"{v:.4f}" for v in chk) + " m"
        n_images = max(len(result.project.images), result.n_oriented + len(result.unregistered))
        msg += f"; {result.n_oriented} of {n_images} cameras oriented"
        stats = getattr(getattr(result.detail, "sfm", None), "stats", None) or {}
        if stats.get("n_verified_pairs") is not None:
            msg += f", {stats['n_verified_pairs']} photo pairs matched"
        if result.unregistered:
            msg += " (not oriented: " + ", ".join(result.unregistered[:5]) + ("…" if len(result.unregistered) > 5
                                                                              else "") + ")"
        note = getattr(self, "_datum_note", None) if self.method == OrientMethod.BUNDLE else None
        if note:
            msg += "; " + note
        st = context.scene.pglab.settings
        if self.method == OrientMethod.SFM and st.orient_method == OrientMethod.SFM:
            st.orient_method = OrientMethod.BUNDLE.value  # the next step: the bundle (datum automatic)
        if self.method == OrientMethod.SFM and scale_source(result.project) is None:
            msg += "; unscaled (free SfM frame): add a scale bar or control, then Bundle Adjustment"
        for w in result.warnings[:3]:
            self.report({'WARNING'}, str(w))
        return msg
