"""Every panel of Photogrammetry Lab (3D View ▸ sidebar ▸ PGLab; Image Editor ▸ sidebar ▸ PGLab).

``PGLAB_PT_main`` holds the project (folder, import/export, scene origin, status); the
workflow sections are its sub-panels in order (``bl_order``): 1 Images 10, 2 Control 20,
3 Orient 30, Inspect 40, Surface 50, Ortho 60, Export 70.  ``PGLAB_PT_image_measure`` is the
measuring panel of the Image Editor.  Every panel is on the one sidebar definition
:class:`_PGLabPanel`.  Panels only draw; every button is a ``pglab.*`` operator that also
works from ``bpy.ops`` (headless).
"""
from __future__ import annotations

import json
import math

import bpy
from bpy.types import Panel, UIList

from . import scene_origin

__all__ = ["PGLAB_UL_images", "PGLAB_UL_points", "PGLAB_PT_main", "PGLAB_PT_images", "PGLAB_PT_control",
           "PGLAB_PT_orient", "PGLAB_PT_inspect", "PGLAB_PT_surface", "PGLAB_PT_ortho", "PGLAB_PT_export",
           "PGLAB_PT_image_measure", "format_rmse"]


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
    """The sidebar tab of every panel (the Image Editor panel changes the space only)."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "PGLab"


class _Section(_PGLabPanel):
    """A workflow section: a sub-panel of the main panel."""

    bl_parent_id = "PGLAB_PT_main"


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


class PGLAB_PT_images(_Section, Panel):
    bl_idname = "PGLAB_PT_images"
    bl_label = "1 Images"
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


class PGLAB_PT_control(_Section, Panel):
    bl_idname = "PGLAB_PT_control"
    bl_label = "2 Control"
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


class PGLAB_PT_orient(_Section, Panel):
    bl_idname = "PGLAB_PT_orient"
    bl_label = "3 Orient"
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


class PGLAB_PT_inspect(_Section, Panel):
    bl_idname = "PGLAB_PT_inspect"
    bl_label = "Inspect"
    bl_order = 40

    def draw(self, context):
        from .ops_inspect import stored_result
        layout = self.layout
        res = stored_result(context.scene)
        if res is not None:
            box = layout.box()
            s0 = res.get("sigma0")
            box.label(text=f"σ0 = {s0:.3f}" if s0 is not None else "σ0: –")
            rm = (res.get("check") or {}).get("rmse")
            if rm:
                box.label(text="check RMSE " + " ".join("–" if v is None else f"{v * 1000:.1f}" for v in rm) + " mm")
            box.label(text=f"{len(res.get('points', {}))} points, {len(res.get('residuals', []))} image obs.")
        else:
            layout.label(text="No adjustment result yet", icon='INFO')
        col = layout.column(align=True)
        col.operator("pglab.show_rays", icon='LIGHT_SUN')
        col.operator("pglab.show_residuals", icon='FORWARD')
        col.operator("pglab.show_ellipsoids", icon='MESH_UVSPHERE')
        col.operator("pglab.show_sparse_cloud", icon='POINTCLOUD_DATA')
        col.operator("pglab.clear_inspect", icon='TRASH')


class PGLAB_PT_surface(_Section, Panel):
    bl_idname = "PGLAB_PT_surface"
    bl_label = "Surface"
    bl_order = 50

    def draw(self, context):
        layout = self.layout
        s = context.scene.pglab_surface
        layout.prop(s, "profile")
        col = layout.column(align=True)
        for name in ("target_faces", "max_image_size", "pairs_per_image", "octree_depth", "voxel_size",
                     "show_cloud"):
            col.prop(s, name)
        layout.operator("pglab.build_mesh", icon='MESH_DATA')
        row = layout.row(align=True)
        row.prop(s, "texture_size")
        row.prop(s, "padding")
        layout.operator("pglab.uv_unwrap", icon='UV')
        layout.operator("pglab.texture", icon='TEXTURE')
        meshes = [o for o in bpy.data.objects if o.get("pglab_surface") == "mesh"]
        for o in meshes[:1]:
            textured = any(m and m.get("pglab_texture") for m in o.data.materials)
            layout.label(text=f"{o.name}: {len(o.data.polygons)} faces, {'UV' if o.data.uv_layers else 'no UV'}, "
                              f"{'textured' if textured else 'untextured'}")


class PGLAB_PT_ortho(_Section, Panel):
    bl_idname = "PGLAB_PT_ortho"
    bl_label = "Ortho"
    bl_order = 60

    def draw(self, context):
        from .engine.ortho.orthophoto import gsd_from_scale
        layout = self.layout
        s = context.scene.pglab_ortho
        layout.prop(s, "plane")
        layout.prop(s, "resolution_mode")
        if s.resolution_mode == 'GSD':
            layout.prop(s, "gsd")
        else:
            row = layout.row(align=True)
            row.prop(s, "scale")
            row.prop(s, "dpi")
            layout.label(text=f"gsd = {gsd_from_scale(s.scale, s.dpi) * 1000:.3f} mm")
        layout.prop(s, "limits")
        if s.limits == 'BOX':
            layout.prop(s, "box_min")
            layout.prop(s, "box_max")
        layout.prop(s, "margin")
        row = layout.row(align=True)
        row.prop(s, "png")
        row.prop(s, "tiff")
        layout.prop(s, "samples")
        layout.prop(s, "filepath")
        layout.operator("pglab.render_ortho", icon='RENDER_STILL')


class PGLAB_PT_export(_Section, Panel):
    bl_idname = "PGLAB_PT_export"
    bl_label = "Export"
    bl_order = 70

    def draw(self, context):
        layout = self.layout
        s = context.scene.pglab_export
        for name in ("format", "coordinates", "filepath", "write_report"):
            layout.prop(s, name)
        layout.operator("pglab.export_model", icon='EXPORT')
        layout.operator("pglab.export_report", icon='TEXT')


class PGLAB_PT_image_measure(_PGLabPanel, Panel):
    """Image Editor ▸ sidebar ▸ PGLab: measure the point under the 2D cursor on the shown photo."""

    bl_idname = "PGLAB_PT_image_measure"
    bl_label = "Photogrammetry Lab"
    bl_space_type = 'IMAGE_EDITOR'

    def draw(self, context):
        from .ops_measure import PREDICTIONS_KEY, image_id_of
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
        raw = context.scene.pglab.get(PREDICTIONS_KEY)
        if raw:
            pred = json.loads(raw)
            box = layout.box()
            box.label(text=f"{pred['point']} from {pred['image']}:")
            for row in pred["rows"][:12]:
                uv = row.get("uv") or row.get("predicted_uv")
                where = "-" if uv is None else f"{uv[0]:.1f}, {uv[1]:.1f}"
                box.label(text=f"{row['image']}: {where} {'ok' if row['ok'] else row['reason']}")
