"""Sidebar panels of Photogrammetry Lab (3D View ▸ N panel ▸ PGLab).

``PGLAB_PT_main`` holds the project (folder, import/export, scene origin, status); the
workflow sections are sub-panels in order (``bl_order``): Images 10, Control 20, Orient 30
(here), Inspect 40, Surface 50, Ortho 60, Export 70 (their own modules).  Panels only draw;
every button is a ``pglab.*`` operator that also works from ``bpy.ops`` (headless).
"""
from __future__ import annotations

import math

from bpy.types import Panel, UIList

from . import scene_origin

__all__ = ["PGLAB_PT_main", "PGLAB_PT_images", "PGLAB_PT_control", "PGLAB_PT_orient",
           "PGLAB_PT_image_measure", "CLASSES",
           "format_rmse"]


def format_rmse(values) -> str:
    """``[X, Y, Z]`` RMSE (m) → ``"X 0.0012  Y 0.0010  Z 0.0031 m"`` ("-" for unknown axes)."""
    if values is None:
        return "-"
    parts = []
    for axis, v in zip("XYZ", values):
        parts.append(f"{axis} " + ("-" if v is None or not math.isfinite(float(v)) else f"{float(v):.4f}"))
    return "  ".join(parts) + " m"


class PGLAB_UL_images(UIList):
    """Photos of the project: id, camera, oriented or not."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=item.name, icon='CHECKMARK' if item.oriented else 'BLANK1')
        row.label(text=item.camera)


class PGLAB_UL_points(UIList):
    """Object points: id and an editable role."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=item.name, icon='EMPTY_AXIS' if item.xyz_repr else 'DOT')
        row.prop(item, "role", text="")


class _PGLabPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "PGLab"


class PGLAB_PT_main(_PGLabPanel, Panel):
    bl_idname = "PGLAB_PT_main"
    bl_label = "Photogrammetry Lab"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        pg = scene.pglab

        layout.prop(pg, "project_path")
        row = layout.row(align=True)
        op = row.operator("pglab.import_project", icon='IMPORT')
        op.directory = pg.project_path
        row.operator("pglab.export_project", icon='EXPORT')
        row.operator("pglab.clear", icon='TRASH')

        box = layout.box()
        box.label(text="Scene origin (world):")
        box.label(text=scene_origin.format_origin(scene, decimals=4))
        row = box.row()
        row.enabled = False
        row.prop(pg, "sigma0")

        if pg.status:
            layout.label(text=pg.status, icon='INFO')


class PGLAB_PT_images(_PGLabPanel, Panel):
    bl_idname = "PGLAB_PT_images"
    bl_label = "1 Images"
    bl_parent_id = "PGLAB_PT_main"
    bl_order = 10

    def draw(self, context):
        from .scene_project import scene_counts
        layout = self.layout
        pg = context.scene.pglab
        c = scene_counts(context.scene)
        layout.label(text=f"{c['images']} images, {c['cameras']} cameras, {c['oriented']} oriented")
        row = layout.row(align=True)
        row.operator("pglab.import_images", icon='IMAGE_DATA')
        layout.prop(pg.settings, "image_planes")
        if len(pg.images):
            layout.template_list("PGLAB_UL_images", "", pg, "images", pg, "active_image_index", rows=4)


class PGLAB_PT_control(_PGLabPanel, Panel):
    bl_idname = "PGLAB_PT_control"
    bl_label = "2 Control"
    bl_parent_id = "PGLAB_PT_main"
    bl_order = 20

    def draw(self, context):
        from .scene_project import scene_counts
        layout = self.layout
        pg = context.scene.pglab
        c = scene_counts(context.scene)
        layout.label(text=f"{c['control']} control, {c['check']} check, {c['tie']} tie points")
        layout.label(text=f"{c['observations']} image measurements")
        if len(pg.points):
            layout.template_list("PGLAB_UL_points", "", pg, "points", pg, "active_point_index", rows=4)
        col = layout.column(align=True)
        col.operator("pglab.import_control_points", icon='EMPTY_AXIS')
        col.operator("pglab.import_observations", icon='IMPORT')
        layout.prop(pg.settings, "gcp_sigma")
        layout.prop(pg.settings, "measure_method")
        layout.operator("pglab.measure_point", icon='PIVOT_CURSOR')
        obj = context.active_object
        if obj is not None and obj.get("pglab_point") is not None:
            layout.prop(obj.pglab, "role", text=f"Role of {obj['pglab_point']}")


class PGLAB_PT_orient(_PGLabPanel, Panel):
    bl_idname = "PGLAB_PT_orient"
    bl_label = "3 Orient"
    bl_parent_id = "PGLAB_PT_main"
    bl_order = 30

    def draw(self, context):
        from .properties import self_calibrate_text
        from .scene_project import result_rmse
        layout = self.layout
        pg = context.scene.pglab
        st = pg.settings
        layout.prop(st, "orient_method")
        if st.orient_method == "stepwise":
            layout.prop_search(st, "left_image", pg, "images")
            layout.prop_search(st, "right_image", pg, "images")
        if st.orient_method in ("bundle", "sfm"):
            box = layout.box()
            box.label(text="Self-calibration:")
            row = box.row(align=True)
            for flag in ("calib_f", "calib_pp", "calib_k1", "calib_k2"):
                row.prop(st, flag, toggle=True)
            row = box.row(align=True)
            for flag in ("calib_k3", "calib_p", "calib_b"):
                row.prop(st, flag, toggle=True)
            box.prop(st, "self_calibrate", text="Other")
        if st.orient_method == "bundle":
            layout.prop(st, "robust")
            layout.prop(st, "snoop")
            layout.prop(st, "remove_blunders")
            layout.prop(st, "image_sigma_px")
        op = layout.operator("pglab.orient", icon='ORIENTATION_GIMBAL')
        op.method = st.orient_method
        op.left = st.left_image
        op.right = st.right_image
        op.self_calibrate = self_calibrate_text(st)
        op.robust = st.robust
        op.snoop = st.snoop
        op.remove_blunders = st.remove_blunders
        op.image_sigma_px = st.image_sigma_px

        res = pg.result
        box = layout.box()
        if not res.method:
            box.label(text="No orientation yet")
            return
        box.label(text=f"Last: {res.method}")
        box.label(text=("σ0 = " + (f"{res.sigma0:.4f}" if res.has_sigma0 else "-")
                        + f"   redundancy {res.redundancy}"))
        box.label(text="control RMSE " + format_rmse(result_rmse(context.scene, "control")))
        box.label(text="check RMSE " + format_rmse(result_rmse(context.scene, "check")))
        box.label(text=f"{len(res.image_residuals)} image residuals, {len(res.point_residuals)} point residuals")
        for w in res.warnings.splitlines()[:3]:
            box.label(text=w, icon='ERROR')


class PGLAB_PT_image_measure(Panel):
    """Image Editor ▸ sidebar ▸ PGLab: measure the point under the 2D cursor on the shown photo."""

    bl_idname = "PGLAB_PT_image_measure"
    bl_label = "Photogrammetry Lab"
    bl_space_type = 'IMAGE_EDITOR'
    bl_region_type = 'UI'
    bl_category = "PGLab"

    def draw(self, context):
        from .ops_measure import image_id_of
        layout = self.layout
        st = context.scene.pglab.settings
        space = getattr(context, "space_data", None)
        iid = image_id_of(context.scene, getattr(space, "image", None))
        layout.label(text=f"Photo: {iid}" if iid else "Show one of the project's photos")
        layout.prop(st, "measure_point_id")
        layout.prop(st, "measure_method")
        op = layout.operator("pglab.measure_point", icon='PIVOT_CURSOR')
        op.point = st.measure_point_id
        op.method = st.measure_method
        import json
        raw = context.scene.pglab.get("pglab_predictions")
        if raw:
            pred = json.loads(raw)
            box = layout.box()
            box.label(text=f"{pred['point']} from {pred['image']}:")
            for row in pred["rows"][:12]:
                uv = row.get("uv") or row.get("predicted_uv")
                where = "-" if uv is None else f"{uv[0]:.1f}, {uv[1]:.1f}"
                box.label(text=f"{row['image']}: {where} {'ok' if row['ok'] else row['reason']}")


CLASSES = (PGLAB_UL_images, PGLAB_UL_points, PGLAB_PT_main, PGLAB_PT_images, PGLAB_PT_control, PGLAB_PT_orient, PGLAB_PT_image_measure)
