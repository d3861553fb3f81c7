"""``pglab.measure_point``: measure a point on the active photo and predict/measure it in the others.

Workflow (engine.measurement.measure, seed 1400-1423 for LSM):

1. the photo is the image shown in the Image Editor (``space_data.image`` with
   ``image["pglab_image"]``) or the ``image`` property; the position is a click on the photo
   (the sidebar button waits for it; with the mouse over the photo the operator measures
   there at once), the Image Editor's 2D cursor (``use_cursor``), or the ``u, v`` properties
   (pixels, u right, v down — our pixel convention, docs/conventions.md);
2. :func:`engine.measurement.manual.add_manual_measurement` checks it against the photo,
   refines it with ``method="circle"`` to the circular target's centre and stores it as an
   observation (replacing an earlier one of the same point in that photo: the report says so);
4. with ``predict`` the point's object coordinates (surveyed, or intersected from ≥ 2 oriented
   measurements) are projected into every other oriented photo and refined there by LSM
   against this measurement (or the circle operator) — :func:`engine.measurement.measure.measure_point`;
   accepted measurements are stored, every prediction is kept in
   ``scene.pglab["pglab_predictions"]`` (JSON) for the panel.

Blender's 2D cursor of the Image Editor is in normalised image coordinates with the origin at
the bottom-left: ``u = x · W``, ``v = (1 − y) · H``.
"""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator

from .engine.measurement.manual import ManualMethod
from .engine.measurement.measure import measure_point
from .engine.options import param_default
from .guard import UserError, guarded

__all__ = ["PGLAB_OT_measure_point", "photo_loader", "image_id_of", "METHOD_ITEMS", "METHOD_DEFAULT"]

PREDICTIONS_KEY = "pglab_predictions"

#: the refinements of the operator and of the panel setting: the engine's manual-measurement
#: methods (:class:`engine.measurement.manual.ManualMethod`; "lsm" and "circle" are also the
#: methods of measure_point in the other photos, "none" does not refine the predictions)
_METHOD_TEXT = {
    ManualMethod.NONE: ("None", "Keep the position; predictions are not refined"),
    ManualMethod.LSM: ("LSM", "Keep the position; least-squares matching in the other photos"),
    ManualMethod.CIRCLE: ("Circle Target", "Circular-target centre here and in the other photos")}
METHOD_ITEMS = [(m.value, *_METHOD_TEXT[m]) for m in ManualMethod]
#: the engine's default method (:func:`engine.measurement.measure.measure_point`)
METHOD_DEFAULT = param_default(measure_point, "method")
_R_MIN, _R_MAX = param_default(measure_point, "radius_px_range")


def photo_loader(scene):
    """``load(image_id) -> (H, W) float32`` grey values (0–255, the engine's one grey scale) of the
    scene's photos, found by the engine's one rule on the scene's photo paths and cached
    (:func:`addon.scene_project.scene_photos`); a missing photo raises InputError naming it."""
    from .scene_project import scene_photos
    return scene_photos(scene).grey


def image_id_of(scene, image) -> str | None:
    """The project image id of a ``bpy.types.Image`` (``image["pglab_image"]`` or by file)."""
    if image is None:
        return None
    iid = image.get("pglab_image")
    if iid and iid in scene.pglab.images:
        return iid
    path = os.path.normpath(bpy.path.abspath(image.filepath)) if image.filepath else ""
    for item in scene.pglab.images:
        if item.filepath and os.path.normpath(bpy.path.abspath(item.filepath)) == path:
            return item.name
        if item.file and (item.file == image.name or item.file == os.path.basename(path)):
            return item.name
    return None


class PGLAB_OT_measure_point(Operator):
    """Measure a point on the active photo (click / 2D cursor), refine it, and predict it in the other oriented photos"""

    bl_idname = "pglab.measure_point"
    bl_label = "Measure Point"
    bl_options = {'REGISTER', 'UNDO'}

    image: StringProperty(name="Image", default="", description="Photo id (default: the Image Editor's image)")
    point: StringProperty(name="Point", default="", description="Point id (default: a new id P1, P2, …)")
    u: FloatProperty(name="u [px]", default=-1.0, description="Column (px, right); −1 = 2D cursor")
    v: FloatProperty(name="v [px]", default=-1.0, description="Row (px, down); −1 = 2D cursor")
    method: EnumProperty(name="Refine", default=METHOD_DEFAULT, items=METHOD_ITEMS)
    sigma_px: FloatProperty(name="σ [px]", default=0.5, min=1e-3, description="σ of the manual measurement")
    predict: BoolProperty(name="Predict in Other Photos", default=True)
    half_size: IntProperty(name="LSM Half Size", default=param_default(measure_point, "half_size"), min=3)
    r_min: FloatProperty(name="Min Radius [px]", default=_R_MIN, min=0.5)
    r_max: FloatProperty(name="Max Radius [px]", default=_R_MAX, min=1.0)

    use_cursor: BoolProperty(name="At 2D Cursor", default=False, options={'SKIP_SAVE'},
                             description="Image Editor: measure at the 2D cursor instead of waiting for a click")

    @staticmethod
    def _uv_at(area, image, x_win, y_win):
        """Pixel (u right, v down) of window coordinates over the image region of ``area``."""
        for region in area.regions:
            if region.type == 'WINDOW' and region.x <= x_win < region.x + region.width \
                    and region.y <= y_win < region.y + region.height:
                x, y = region.view2d.region_to_view(x_win - region.x, y_win - region.y)
                W, H = image.size
                if W and H and 0.0 <= x <= 1.0 and 0.0 <= y <= 1.0:
                    return x * W, (1.0 - y) * H
        return None

    def invoke(self, context, event):
        if not self.properties.is_property_set("method"):
            self.method = context.scene.pglab.settings.measure_method
        area, space = context.area, context.space_data
        if area is None or area.type != 'IMAGE_EDITOR' or space.image is None:
            return self.execute(context)
        if self.u >= 0 and self.v >= 0:
            return self.execute(context)
        uv = self._uv_at(area, space.image, event.mouse_x, event.mouse_y)
        if uv is not None:  # run with the mouse over the photo (shortcut / search menu)
            self.u, self.v = uv
            return self.execute(context)
        if self.use_cursor:
            return self.execute(context)
        # from the sidebar button: wait for a click on the photo
        self._area = area
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set("PGLab: click the point on the photo (Esc / right click cancels)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            context.workspace.status_text_set(None)
            return {'CANCELLED'}
        if event.type == 'LEFTMOUSE' and event.value == 'PRESS':
            image = self._area.spaces.active.image
            uv = self._uv_at(self._area, image, event.mouse_x, event.mouse_y) if image is not None else None
            if uv is None:
                return {'PASS_THROUGH'}
            context.workspace.status_text_set(None)
            self.u, self.v = uv
            self.image = self.image or (image_id_of(context.scene, image) or "")
            return self.execute(context)
        return {'PASS_THROUGH'}

    def _target(self, context):
        scene = context.scene
        space = context.space_data if context.area is not None else None
        image = getattr(space, "image", None) if space is not None and space.type == 'IMAGE_EDITOR' else None
        iid = self.image or image_id_of(scene, image)
        if not iid:
            raise UserError("No photo: show one of the project's photos in the Image Editor or set 'image'")
        if iid not in scene.pglab.images:
            raise UserError(f"unknown image {iid!r}: show one of the project's photos (1 Images)")
        uv = (self.u, self.v)
        if self.u < 0 or self.v < 0:
            if image is None:
                raise UserError("No position: click in the Image Editor or give u, v")
            x, y = space.cursor_location
            W, H = image.size
            uv = (x * W, (1.0 - y) * H)
        return iid, uv

    def execute(self, context):
        scene = context.scene

        def work():
            from .engine.errors import DegenerateGeometryError
            from .engine.measurement.manual import add_manual_measurement
            from .scene_project import project_from_scene, store_project

            iid, uv = self._target(context)
            project = project_from_scene(scene)
            load = photo_loader(scene)
            m = add_manual_measurement(project, iid, uv, point_id=self.point or None, sigma_px=self.sigma_px,
                                       method=self.method, load=load, radius_px_range=(self.r_min, self.r_max))
            pid, uv = m.point, m.uv
            msg = f"{pid} measured in {iid} at ({uv[0]:.2f}, {uv[1]:.2f})"
            if m.replaced:
                msg += " (replaced its earlier measurement there)"
            rows = []
            if self.predict and project.images[iid].oriented:
                try:
                    r = measure_point(project, pid, load, reference=iid,
                                      method="circle" if self.method == "circle" else "lsm",
                                      half_size=self.half_size, radius_px_range=(self.r_min, self.r_max),
                                      store=self.method != "none")
                    rows = r.to_dict()["rows"]
                    n_pred = sum(1 for row in rows if row["predicted_uv"] is not None)
                    msg += f"; predicted in {n_pred} photo(s), {len(r.added)} measured by {self.method}"
                except DegenerateGeometryError as err:  # not yet determinable: keep the measurement
                    msg += f"; no prediction ({err})"
            store_project(scene, project)
            scene.pglab[PREDICTIONS_KEY] = json.dumps({"point": pid, "image": iid, "rows": rows})
            return msg

        return guarded(self, context, work)

