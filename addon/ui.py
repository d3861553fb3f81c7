"""Every panel of Photogrammetry Lab (3D View ▸ sidebar ▸ PGLab; Image Editor ▸ sidebar ▸ PGLab).

``PGLAB_PT_main`` holds the project (folder, import/export, scene origin, status); the
workflow sections are its sub-panels in order (``bl_order``): 1 Images 10, 2 Control 20,
3 Orient 30, 4 Inspect 40, 5 Surface 50, 6 Ortho 60, 7 Export 70.  ``PGLAB_PT_image_measure`` is the
measuring panel of the Image Editor.  Every panel is on the one sidebar definition
:class:`_PGLabPanel`; a section is made by :func:`_section` from a list of items (properties of
a settings group, operator buttons, counts, lists, conditions and a few drawing functions).  Panels only draw; every button is a ``pglab.*`` operator that also
works from ``bpy.ops`` (headless).
"""
from __future__ import annotations

import json
import math

import bpy
from bpy.types import Panel, UIList

from . import scene_origin

__all__ = ["PGLAB_UL_images", "PGLAB_UL_points", "PGLAB_UL_distances", "PGLAB_UL_measurements", "PGLAB_PT_main",
           "PGLAB_PT_images", "PGLAB_PT_control",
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


class PGLAB_UL_distances(UIList):
    """Scale bars: the two points, an editable distance and σ."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=f"{item.point1}–{item.point2}", icon='DRIVER_DISTANCE')
        row.prop(item, "distance", text="")
        row.prop(item, "sigma", text="σ")


class PGLAB_UL_measurements(UIList):
    """Measured distances: the points and the length with its σ ("unscaled" without a scale)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        from .ops_scale import length_text
        from .properties import decode_floats
        d = decode_floats(item.distance_repr, 1)
        s = decode_floats(item.sigma_repr, 1)
        row = layout.row(align=True)
        row.label(text=f"{item.point1}–{item.point2}")
        row.label(text=length_text(None if d is None else float(d[0]), item.scaled,
                                   None if s is None else float(s[0])))


class _PGLabPanel:
    """The sidebar tab of every panel (the Image Editor panel changes the space only)."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "PGLab"


class _Section(_PGLabPanel):
    """A workflow section: a sub-panel of the main panel (made by :func:`_section`)."""

    bl_parent_id = "PGLAB_PT_main"


# ----------------------------------------------------------------------------- section items
# A section is a sequence of items, each a function ``item(layout, context)`` made by these.
def _group(context, path: str):
    """The property group at ``path`` below the scene (``"pglab_surface"``, ``"pglab.settings"``)."""
    data = context.scene
    for attr in path.split("."):
        data = getattr(data, attr)
    return data


def _props(path: str, *names, align: str | None = None):
    """The properties ``names`` of the group at ``path``: one a line, or in one aligned
    ``"row"`` / ``"column"``."""
    def item(layout, context):
        data = _group(context, path)
        box = getattr(layout, align)(align=True) if align else layout
        for name in names:
            box.prop(data, name)
    return item


def _ops(*buttons, align: str | None = None):
    """Operator buttons ``(idname, icon)``: one a line, or in one aligned ``"column"``."""
    def item(layout, context):
        box = getattr(layout, align)(align=True) if align else layout
        for idname, icon in buttons:
            box.operator(idname, icon=icon)
    return item


def _when(test, *then, otherwise=()):
    """The items ``then`` when ``test(context)``, else ``otherwise``."""
    def item(layout, context):
        for sub in (then if test(context) else otherwise):
            sub(layout, context)
    return item


def _counts(*lines):
    """Labels of the scene's counts (:func:`addon.scene_project.scene_counts`), e.g.
    ``"{images} images"``."""
    def item(layout, context):
        from .scene_project import scene_counts
        c = scene_counts(context.scene)
        for text in lines:
            layout.label(text=text.format(**c))
    return item


def _list(listtype: str, prop: str, active: str, remove: str | None = None):
    """The UI list of ``scene.pglab.<prop>`` when it has items (with the ``remove`` operator's
    button for the active item)."""
    def item(layout, context):
        pg = context.scene.pglab
        if len(getattr(pg, prop)):
            layout.template_list(listtype, "", pg, prop, pg, active, rows=4)
            if remove:
                layout.operator(remove, icon='X')
    return item


def _point_fields(*names):
    """Point-id fields of the panel settings, each searching the scene's points."""
    def item(layout, context):
        pg = context.scene.pglab
        for name in names:
            layout.prop_search(pg.settings, name, pg, "points")
    return item


def _section(idname: str, label: str, order: int, *items):
    """A section panel class drawing ``items`` in order."""
    def draw(self, context):
        for item in items:
            item(self.layout, context)
    return type(idname, (_Section, Panel), {"bl_idname": idname, "bl_label": label, "bl_order": order,
                                            "draw": draw, "__module__": __name__})


# ----------------------------------------------------------------------------- custom items
def _active_point_role(layout, context):
    obj = context.active_object
    if obj is not None and obj.get("pglab_point") is not None:
        layout.prop(obj.pglab, "role", text=f"Role of {obj['pglab_point']}")


#: the orient operator's properties copied from the panel settings of the same name
_ORIENT_COPIED = ("robust", "snoop", "remove_blunders", "image_sigma_px", "datum")
#: the orient operator's SfM properties ← the panel settings
_SFM_COPIED = (("max_image_size", "sfm_max_image_size"), ("matcher", "sfm_matcher"),
               ("max_num_features", "sfm_max_features"), ("masks", "mask_mode"))


def _camera_editor(layout, context):
    """The active camera's interior orientation, its self-calibration flags and Edit Camera."""
    from .ops_orient import CAMERA_FLAGS
    pg = context.scene.pglab
    if not len(pg.cameras):
        return
    box = layout.box()
    box.prop_search(pg.settings, "active_camera", pg, "cameras")
    cam = pg.cameras.get(pg.settings.active_camera) or pg.cameras[0]
    box.label(text=f"{cam.name}: {cam.width}×{cam.height} px")
    box.label(text=f"f {cam.f_px:.2f} px, principal point {cam.cx:.2f}, {cam.cy:.2f} px")
    box.label(text=f"k1 {cam.k1:.4g}  k2 {cam.k2:.4g}  k3 {cam.k3:.4g}  p1 {cam.p1:.4g}  p2 {cam.p2:.4g}")
    box.label(text="Bundle estimates (else fixed):")
    row = box.row(align=True)
    for flag, _params in CAMERA_FLAGS:
        row.prop(cam, flag, toggle=True)
    op = box.operator("pglab.edit_camera", icon='OUTLINER_DATA_CAMERA')
    op.camera = cam.name


def _scale_bars(layout, context):
    """Scale bars: the list (editable distance, σ; remove) and Add Scale Bar from the fields."""
    pg = context.scene.pglab
    st = pg.settings
    box = layout.box()
    box.label(text=f"Scale bars: {len(pg.distances)}")
    _list("PGLAB_UL_distances", "distances", "active_distance_index", "pglab.remove_scale_bar")(box, context)
    _point_fields("point_a", "point_b")(box, context)
    row = box.row(align=True)
    row.prop(st, "bar_distance")
    row.prop(st, "bar_sigma")
    op = box.operator("pglab.add_scale_bar", icon='DRIVER_DISTANCE')
    op.point_a, op.point_b, op.distance, op.sigma = st.point_a, st.point_b, st.bar_distance, st.bar_sigma


def _scale_state(layout, context):
    """Whether the block has a scale; lengths read "unscaled" until it has."""
    from .scene_project import scene_counts
    if not len(context.scene.pglab.images):
        return
    if scene_counts(context.scene)["scaled"]:
        layout.label(text="Scale: known (control, GNSS or scale bars)")
    else:
        layout.label(text="Scale: unscaled — add a scale bar (2 Control) or control points", icon='ERROR')


def _local_frame(layout, context):
    """Set Local Frame (three points, vertical edge, camera up) and Undo Local Frame."""
    from .ops_frame import applied_frames
    pg = context.scene.pglab
    st = pg.settings
    box = layout.box()
    box.label(text="Local frame")
    box.prop(st, "frame_mode")
    fields = {"points": ("frame_origin", "frame_x", "frame_plane"),
              "vertical_edge": ("frame_origin", "frame_x", "frame_edge_bottom", "frame_edge_top"),
              "camera_up": ("frame_origin", "frame_x")}[st.frame_mode]
    _point_fields(*fields)(box, context)
    op = box.operator("pglab.set_local_frame", icon='ORIENTATION_LOCAL')
    op.mode, op.origin, op.x_point = st.frame_mode, st.frame_origin, st.frame_x
    op.plane_point, op.edge_bottom, op.edge_top = st.frame_plane, st.frame_edge_bottom, st.frame_edge_top
    n = len(applied_frames(context.scene))
    if n:
        box.label(text=f"{n} local frame(s) applied")
        box.operator("pglab.undo_local_frame", icon='LOOP_BACK')


def _measurements(layout, context):
    """Measure Distance between two points and the list of measurements."""
    box = layout.box()
    box.label(text="Distances")
    _point_fields("point_a", "point_b")(box, context)
    st = context.scene.pglab.settings
    op = box.operator("pglab.measure_distance", icon='DRIVER_DISTANCE')
    op.point_a, op.point_b = st.point_a, st.point_b
    _list("PGLAB_UL_measurements", "measurements", "active_measurement_index", "pglab.remove_measurement")(box,
                                                                                                       context)


def _orient_settings(layout, context):
    from .properties import self_calibrate_text
    pg = context.scene.pglab
    st = pg.settings
    layout.prop(st, "orient_method")
    if st.orient_method == "stepwise":
        layout.prop_search(st, "left_image", pg, "images")
        layout.prop_search(st, "right_image", pg, "images")
    if st.orient_method in ("bundle", "sfm"):
        box = layout.box()
        box.label(text="Self-calibration:")
        for flags in (("calib_f", "calib_pp", "calib_k1", "calib_k2"), ("calib_k3", "calib_p", "calib_b")):
            row = box.row(align=True)
            for flag in flags:
                row.prop(st, flag, toggle=True)
        box.prop(st, "self_calibrate", text="Other")
    if st.orient_method == "bundle":
        for name in _ORIENT_COPIED:
            layout.prop(st, name)
    if st.orient_method == "sfm":
        box = layout.box()
        box.label(text="SfM:")
        for _op_name, name in _SFM_COPIED:
            box.prop(st, name)
    op = layout.operator("pglab.orient", icon='ORIENTATION_GIMBAL')
    op.method, op.left, op.right = st.orient_method, st.left_image, st.right_image
    op.self_calibrate = self_calibrate_text(st)
    for name in _ORIENT_COPIED:
        setattr(op, name, getattr(st, name))
    for op_name, name in _SFM_COPIED:
        setattr(op, op_name, getattr(st, name))


def _orient_result(layout, context):
    from .scene_project import result_rmse
    res = context.scene.pglab.result
    box = layout.box()
    if not res.method:
        box.label(text="No orientation yet")
        return
    box.label(text=f"Last: {res.method}")
    box.label(text=("σ0 = " + (f"{res.sigma0:.4f}" if res.has_sigma0 else "-")
                    + f"   redundancy {res.redundancy}"))
    for kind in ("control", "check"):
        box.label(text=f"{kind} RMSE " + format_rmse(result_rmse(context.scene, kind)))
    box.label(text=f"{len(res.image_residuals)} image residuals, {len(res.point_residuals)} point residuals")
    details = _result_details(context)
    n_img = len(context.scene.pglab.images)
    if details and details.get("n_oriented") is not None:
        box.label(text=f"{details['n_oriented']} of {n_img} cameras oriented")
    pairs = (((details or {}).get("detail") or {}).get("sfm") or {}).get("stats", {}).get("n_verified_pairs")
    if pairs is not None:
        box.label(text=f"{pairs} photo pairs matched")
    datum = ((details or {}).get("bundle") or {}).get("datum")
    if datum:
        box.label(text=f"datum: {datum}")
    for w in res.warnings.splitlines()[:3]:
        box.label(text=w, icon='ERROR')


def _result_details(context):
    from .scene_project import result_details
    return result_details(context.scene)


def _inspect_result(layout, context):
    from .ops_inspect import stored_result
    res = stored_result(context.scene)
    if res is None:
        layout.label(text="No adjustment result yet", icon='INFO')
        return
    box = layout.box()
    s0 = res.get("sigma0")
    box.label(text=f"σ0 = {s0:.3f}" if s0 is not None else "σ0: –")
    rm = (res.get("check") or {}).get("rmse")
    if rm:
        box.label(text="check RMSE " + " ".join("–" if v is None else f"{v * 1000:.1f}" for v in rm) + " mm")
    box.label(text=f"{len(res.get('points', {}))} points, {len(res.get('residuals', []))} image obs.")


def _surface_mesh(layout, context):
    for o in [o for o in bpy.data.objects if o.get("pglab_surface") == "mesh"][:1]:
        textured = any(m and m.get("pglab_texture") for m in o.data.materials)
        layout.label(text=f"{o.name}: {len(o.data.polygons)} faces, {'UV' if o.data.uv_layers else 'no UV'}, "
                          f"{'textured' if textured else 'untextured'}")


def _ortho_gsd(layout, context):
    from .engine.ortho.orthophoto import gsd_from_scale
    s = context.scene.pglab_ortho
    layout.label(text=f"gsd = {gsd_from_scale(s.scale, s.dpi) * 1000:.3f} mm")


def _ortho_is(attr: str, value: str):
    return lambda context: getattr(context.scene.pglab_ortho, attr) == value


_SURFACE, _ORTHO, _SETTINGS = "pglab_surface", "pglab_ortho", "pglab.settings"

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


PGLAB_PT_images = _section(
    "PGLAB_PT_images", "1 Images", 10,
    _counts("{images} photos, {oriented} of {images} cameras oriented, {cameras} camera model(s)"),
    _ops(("pglab.import_images", 'IMAGE_DATA'), ("pglab.pack_photos", 'PACKAGE'), align="row"),
    _props(_SETTINGS, "image_planes"),
    _list("PGLAB_UL_images", "images", "active_image_index"),
    _props(_SETTINGS, "mask_mode"),
    _ops(("pglab.preview_mask", 'MOD_MASK')),
    _camera_editor)

PGLAB_PT_control = _section(
    "PGLAB_PT_control", "2 Control", 20,
    _counts("{control} control, {check} check, {tie} tie points", "{observations} image measurements"),
    _list("PGLAB_UL_points", "points", "active_point_index"),
    _ops(("pglab.import_control_points", 'EMPTY_AXIS'), ("pglab.import_observations", 'IMPORT'), align="column"),
    _props(_SETTINGS, "gcp_sigma", "measure_method"),
    _ops(("pglab.measure_point", 'PIVOT_CURSOR')),
    _active_point_role,
    _scale_bars)

PGLAB_PT_orient = _section("PGLAB_PT_orient", "3 Orient", 30, _orient_settings, _orient_result, _scale_state,
                           _local_frame)

PGLAB_PT_inspect = _section(
    "PGLAB_PT_inspect", "4 Inspect", 40, _inspect_result,
    _ops(("pglab.show_rays", 'LIGHT_SUN'), ("pglab.show_residuals", 'FORWARD'),
         ("pglab.show_ellipsoids", 'MESH_UVSPHERE'), ("pglab.show_sparse_cloud", 'POINTCLOUD_DATA'),
         ("pglab.clear_inspect", 'TRASH'), align="column"),
    _measurements)

PGLAB_PT_surface = _section(
    "PGLAB_PT_surface", "5 Surface", 50,
    _props(_SURFACE, "profile"),
    _props(_SURFACE, "target_faces", "max_image_size", "pairs_per_image", "octree_depth", "voxel_size",
           "show_cloud", align="column"),
    _ops(("pglab.build_mesh", 'MESH_DATA')),
    _props(_SURFACE, "texture_size", "padding", align="row"),
    _ops(("pglab.uv_unwrap", 'UV'), ("pglab.texture", 'TEXTURE')),
    _surface_mesh)

PGLAB_PT_ortho = _section(
    "PGLAB_PT_ortho", "6 Ortho", 60,
    _props(_ORTHO, "objects", "plane"),
    _when(_ortho_is("plane", 'THREE_POINTS'), _props(_ORTHO, "plane_points")),
    _props(_ORTHO, "resolution_mode"),
    _when(_ortho_is("resolution_mode", 'GSD'), _props(_ORTHO, "gsd"),
          otherwise=(_props(_ORTHO, "scale", "dpi", align="row"), _ortho_gsd)),
    _props(_ORTHO, "limits"),
    _when(_ortho_is("limits", 'BOX'), _props(_ORTHO, "box_min", "box_max")),
    _props(_ORTHO, "margin"),
    _props(_ORTHO, "png", "tiff", align="row"),
    _props(_ORTHO, "samples", "filepath"),
    _ops(("pglab.render_ortho", 'RENDER_STILL')),
    _ops(("pglab.section", 'MOD_BOOLEAN'), ("pglab.render_development", 'MESH_CYLINDER'), align="row"))

PGLAB_PT_export = _section(
    "PGLAB_PT_export", "7 Export", 70,
    _props("pglab_export", "format", "coordinates", "filepath", "write_report"),
    _ops(("pglab.export_model", 'EXPORT'), ("pglab.export_report", 'TEXT')))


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
