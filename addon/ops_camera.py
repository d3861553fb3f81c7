"""The camera editor of the Images section: ``pglab.edit_camera``.

A camera's interior orientation (engine :class:`~engine.geometry.camera.Camera`: f, cx, cy in
pixels, Brown distortion k1 k2 k3 p1 p2) is typed in: the principal distance in pixels, or in
millimetres with the sensor width (``f_px = f_mm / sensor_mm · width``; the pixel pitch
``sensor_mm / width`` is kept as the camera's pixel size), the principal point in pixels (u
right, v down, corner origin) and the distortion coefficients.  Only the values given change
(headless: the properties set; from the panel a dialog opens filled with the current values).
``calibrate`` sets the camera's self-calibration flags (the parameters the bundle estimates
for this camera; the others stay fixed), e.g. ``"f,cx,cy,k1"``; "" fixes all.

The edited project is written back through :func:`addon.scene_project.store_project`, which
refuses values a Blender camera cannot show (f ≤ 0, a principal point far off the photo); the
camera objects follow.  The operator runs under the one guarded runner.
"""
from __future__ import annotations

from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator

from .guard import UserError, guarded
from .ops_orient import CAMERA_FLAGS

__all__ = ["PGLAB_OT_edit_camera", "camera_label"]

#: the distortion coefficients of the editor (engine names)
_DISTORTION = ("k1", "k2", "k3", "p1", "p2")


def camera_label(item) -> str:
    """The panel's line of a camera item: its id, the size and f (px)."""
    return f"{item.name}: {item.width}×{item.height} px, f {item.f_px:.1f} px"


class PGLAB_OT_edit_camera(Operator):
    """Set a camera's focal length (mm with the sensor width, or px), principal point and distortion,
    and which of them the bundle estimates (self-calibration)"""

    bl_idname = "pglab.edit_camera"
    bl_label = "Edit Camera"
    bl_options = {'REGISTER', 'UNDO'}

    camera: StringProperty(name="Camera", description="Id of the camera (empty: the only camera)")
    focal_unit: EnumProperty(name="Focal Length in", default='PX', items=[
        ('PX', "Pixels", "Principal distance f in pixels"),
        ('MM', "Millimetres", "Focal length in mm with the sensor width in mm")])
    f_px: FloatProperty(name="f [px]", min=0.0, precision=3, description="Principal distance in pixels")
    focal_mm: FloatProperty(name="f [mm]", min=0.0, precision=3, description="Focal length in millimetres")
    sensor_width_mm: FloatProperty(name="Sensor Width [mm]", min=0.0, precision=3,
                                   description="Width of the sensor in millimetres (the photo's width)")
    cx: FloatProperty(name="cx [px]", precision=3, description="Principal point, pixels from the left edge")
    cy: FloatProperty(name="cy [px]", precision=3, description="Principal point, pixels from the top edge")
    k1: FloatProperty(name="k1", precision=6)
    k2: FloatProperty(name="k2", precision=6)
    k3: FloatProperty(name="k3", precision=6)
    p1: FloatProperty(name="p1", precision=6)
    p2: FloatProperty(name="p2", precision=6)
    calibrate: StringProperty(name="Calibrate", description="Parameters the bundle estimates for this camera "
                                                            "(f, cx, cy, k1, k2, k3, p1, p2); the others are fixed")

    def _item(self, context):
        cams = context.scene.pglab.cameras
        if not len(cams):
            raise UserError("No camera in the scene: import photos (1 Images) or a project first")
        name = self.camera or (cams[0].name if len(cams) == 1 else "")
        if not name:
            raise UserError(f"choose the camera to edit (one of {', '.join(c.name for c in cams)})")
        item = cams.get(name)
        if item is None:
            raise UserError(f"unknown camera {name!r} (the scene has {', '.join(c.name for c in cams)})")
        return item

    def invoke(self, context, event):
        try:
            item = self._item(context)
        except UserError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        from .properties import decode_floats
        self.camera = item.name
        io = decode_floats(item.io_repr, 10)
        self.f_px, self.cx, self.cy = (float(v) for v in io[:3])
        for k, name in enumerate(_DISTORTION):
            setattr(self, name, float(io[3 + k]))
        px = decode_floats(item.pixel_size_repr, 1)
        if px is not None:
            self.sensor_width_mm = float(px[0]) * item.width
            self.focal_mm = float(io[0] * px[0])
        self.calibrate = ",".join(n for flag, params in CAMERA_FLAGS if getattr(item, flag) for n in params)
        return context.window_manager.invoke_props_dialog(self, width=360)

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _given(self, name) -> bool:
        return self.properties.is_property_set(name)

    def _run(self, context):
        import dataclasses
        from .engine.workflows.orient import parse_self_calibrate
        from .properties import _typed_float as _typed
        from .scene_project import project_from_scene, store_project

        item = self._item(context)
        project = project_from_scene(context.scene)
        cam = project.cameras[item.name]
        new = {}
        if self.focal_unit == 'MM':
            if not self.focal_mm > 0:
                raise UserError("give the focal length in mm (> 0), or choose Focal Length in Pixels")
            sensor = _typed(self.sensor_width_mm) if self.sensor_width_mm > 0 else (
                None if cam.pixel_size_mm is None else cam.pixel_size_mm * cam.width)
            if sensor is None:
                raise UserError(f"camera {cam.id}: give the sensor width in mm with the focal length in mm "
                                "(or the focal length in pixels)")
            new["f"] = _typed(self.focal_mm) / sensor * cam.width
            new["pixel_size_mm"] = sensor / cam.width
        elif self._given("f_px"):
            new["f"] = _typed(self.f_px)
        for name in ("cx", "cy") + _DISTORTION:
            if self._given(name):
                new[name] = _typed(getattr(self, name))
        if "f" in new and not new["f"] > 0:
            raise UserError(f"camera {cam.id}: the principal distance must be positive")
        project.cameras[item.name] = dataclasses.replace(cam, **new)
        flags = None
        if self._given("calibrate"):
            names = set(parse_self_calibrate(self.calibrate, "calibrate"))
            allowed = {n for _, params in CAMERA_FLAGS for n in params}
            extra = sorted(names - allowed)
            if extra:
                raise UserError(f"calibrate: {', '.join(extra)} cannot be set per camera "
                                f"(one of {', '.join(sorted(allowed))})")
            flags = {flag: all(n in names for n in params) for flag, params in CAMERA_FLAGS}
        store_project(context.scene, project)
        item = context.scene.pglab.cameras[cam.id]
        for flag, on in (flags or {}).items():
            setattr(item, flag, on)
        c = project.cameras[cam.id]
        est = [n for flag, params in CAMERA_FLAGS if getattr(item, flag) for n in params]
        return (f"Camera {c.id}: f {c.f:.2f} px, principal point ({c.cx:.2f}, {c.cy:.2f}) px, "
                f"k1 {c.k1:.3g}; bundle estimates " + (", ".join(est) if est else "none of them (all fixed)"))

    def draw(self, context):
        layout = self.layout
        layout.label(text=self.camera)
        layout.prop(self, "focal_unit", expand=True)
        if self.focal_unit == 'MM':
            layout.prop(self, "focal_mm")
            layout.prop(self, "sensor_width_mm")
        else:
            layout.prop(self, "f_px")
        row = layout.row(align=True)
        row.prop(self, "cx")
        row.prop(self, "cy")
        for names in (("k1", "k2", "k3"), ("p1", "p2")):
            row = layout.row(align=True)
            for n in names:
                row.prop(self, n)
        layout.prop(self, "calibrate")
