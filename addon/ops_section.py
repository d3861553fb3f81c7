"""Sections of a mesh by a plane, drawn as DXF and SVG at a drawing scale (``pglab.section``).

The operator cuts a mesh (``mesh``: an object name; empty: the active mesh object, else the one
PGLab model mesh) by a plane of :mod:`engine.surface.section` — ``horizontal`` at the world
height ``height`` (a plan; in the local frame when one is set: the scene is in it then),
``vertical`` through two points (point ids of the project, or the two selected point empties:
:func:`addon.ops_scale.point_pair`), or ``view``: across the current view (the 3D View's view
direction through its pivot; in background mode the scene camera's view direction through the
mesh centre; ``point_a`` when given is the plane point) — with
:func:`engine.surface.section.section_2d` on the mesh's float64 world vertices
(:func:`addon.ops_inspect.world_vertices`, the evaluated mesh).

The polylines become one curve object (one poly spline per polyline, closed ones cyclic) in the
collection *PGLab Sections*, which is excluded from renders like the Inspect drawings (the
collection's and the object's ``hide_render``); the object carries ``obj["pglab_section"]``
(the plane, its 2D frame and the files as JSON).  The drawing is written as
``<out>.dxf`` and/or ``<out>.svg`` (``formats``) at 1:``scale`` (paper millimetres,
:mod:`engine.io.dxf`, :mod:`engine.io.svg`) in one atomic write; an existing file is refused
unless ``overwrite`` is set.  Nothing is written and the scene is unchanged when any step fails
(files written before a later failure are removed again).

The report gives the number of polylines, the closed ones, the total length and "unscaled"
when the block has no scale (:func:`addon.ops_export._scaled`: no control, GNSS or scale bar).

This module also holds the helpers :mod:`addon.ops_development` shares: the mesh, the points,
the output files and the collections excluded from renders.
"""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator

from . import scene_origin
from .guard import UserError, guarded
from .ops_scale import _typed

__all__ = ["PGLAB_OT_section", "SECTION_COLLECTION", "section_mesh_object", "mesh_world", "point_xyz",
           "axis_points", "output_files", "remove_files", "helper_collection", "link_section", "PLANES"]

SECTION_COLLECTION = "PGLab Sections"

#: the section planes of the operator (engine: horizontal_plane, vertical_plane, view_plane)
PLANES = [
    ("horizontal", "Horizontal", "A plan: the horizontal plane at the height Z (world, or the local frame)"),
    ("vertical", "Vertical", "The vertical plane through two points (ids, or the two selected point empties)"),
    ("view", "View", "The plane across the current view direction (background mode: the scene camera's)"),
]


# =============================================================================== shared helpers
def section_mesh_object(context, name: str = "", what: str = "cut"):
    """The mesh object to cut / develop (``what``, for the message): ``name``, else the active
    mesh object, else the one PGLab model mesh (:mod:`addon.ops_surface`)."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != 'MESH':
            raise UserError(f"no mesh object {name!r} in the scene")
        return obj
    obj = getattr(context, "active_object", None)
    if obj is not None and obj.type == 'MESH':
        return obj
    model = [o for o in context.scene.objects if o.type == 'MESH' and o.get("pglab_surface") == "mesh"]
    if len(model) == 1:
        return model[0]
    raise UserError(f"make the mesh to {what} the active object (or build one: 5 Surface)")


def mesh_world(context, obj):
    """``(vertices (V, 3) float64 world [m], faces (F, 3) int)`` of the evaluated mesh of
    ``obj`` (modifiers applied), triangulated (polygons fanned)."""
    import numpy as np
    from .ops_inspect import world_vertices
    depsgraph = context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        V = world_vertices(obj, scene_origin.get_origin(context.scene), me)
        me.calc_loop_triangles()
        F = np.zeros(3 * len(me.loop_triangles), np.int32)
        me.loop_triangles.foreach_get("vertices", F)
    finally:
        ev.to_mesh_clear()
    return V, F.reshape(-1, 3).astype(np.int64)


def point_xyz(project, pid: str):
    """World coordinates ``(3,)`` [m] of the project point ``pid`` (it must have XYZ)."""
    import numpy as np
    pt = project.points.get(pid)
    if pt is None or pt.XYZ is None or not np.all(np.isfinite(pt.XYZ)):
        raise UserError(f"point {pid!r} has no coordinates: orient the photos (3 Orient) so that it is adjusted")
    return np.asarray(pt.XYZ, float)


def axis_points(context, a: str, b: str):
    """``(id a, id b, X_a (3,), X_b (3,))`` of two points of the scene's project: ``a`` and ``b``,
    or (both empty) the two selected point empties."""
    from .ops_inspect import scene_project
    from .ops_scale import point_pair
    project = scene_project(context)
    a, b = point_pair(context, project, a.strip(), b.strip())
    return a, b, point_xyz(project, a), point_xyz(project, b)


def output_files(out: str, extensions, overwrite: bool) -> tuple[str, dict]:
    """``(base path without extension, {extension: path})`` of the files of an output path;
    refuses existing files unless ``overwrite``.  ``out`` may end with one of the extensions."""
    from .ops_inspect import output_path
    if not out or out.rstrip().endswith(("/", os.sep)):
        raise UserError("give an output file path (e.g. //drawings/plan)")
    path = output_path(out)
    base, ext = os.path.splitext(path)
    if ext.lower() not in extensions:
        base = path
    paths = {e: base + e for e in extensions}
    if not overwrite:
        there = [p for p in paths.values() if os.path.exists(p)]
        if there:
            raise UserError(f"{there[0]} exists: choose another output path or tick Overwrite")
    folder = os.path.dirname(base)
    if not os.path.isdir(folder):
        raise UserError(f"the output folder {folder} does not exist")
    return base, paths


def remove_files(paths) -> None:
    """Remove files written by a run that then failed (missing ones ignored)."""
    for p in paths:
        try:
            os.remove(p)
        except FileNotFoundError:
            pass


def helper_collection(context, name: str, tag: str):
    """The collection ``name`` (tagged ``tag``) of drawings excluded from renders, as the Inspect
    collection: its ``hide_render`` is set."""
    from .ops_inspect import tagged_collection
    coll = tagged_collection(context.scene, name, tag)
    if not coll.hide_render:
        coll.hide_render = True
    return coll


def _unit(scaled: bool) -> str:
    """The unit of the lengths reported: metres, or "unscaled" (a block without scale)."""
    from .ops_scale import UNSCALED
    return "m" if scaled else UNSCALED


# =============================================================================== the plane
def _view_plane(context, V, point_id: str):
    """``(point (3,), view direction (3,), up (3,))`` of the current view, world coordinates."""
    import numpy as np
    origin = scene_origin.get_origin(context.scene)
    point = None
    if point_id.strip():
        from .ops_inspect import scene_project
        point = point_xyz(scene_project(context), point_id.strip())
    r3d = getattr(getattr(context, "space_data", None), "region_3d", None)
    if r3d is not None and not bpy.app.background:
        R = np.array(r3d.view_rotation.to_matrix(), float)
        d, up = -R[:, 2], R[:, 1]
        if point is None:
            point = np.array(r3d.view_location, float) + origin
        return point, d, up
    cam = context.scene.camera
    if cam is None:
        raise UserError("no view: run from the 3D View, or set a scene camera (background mode)")
    M = np.array(cam.matrix_world, float)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    d, up = -R[:, 2], R[:, 1]
    if point is None:  # through the mesh centre, across the camera's view
        C = M[:3, 3] + origin
        centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
        point = C + d * float((centre - C) @ d)
    return point, d, up


def _plane(op, context, V):
    """The :class:`engine.surface.section.SectionPlane` of the operator's properties and a text
    naming it."""
    from .engine.surface.section import horizontal_plane, vertical_plane, view_plane
    if op.plane == "horizontal":
        z = _typed(op.height)
        return horizontal_plane(z), f"horizontal at Z = {z:.4f}"
    if op.plane == "vertical":
        a, b, Xa, Xb = axis_points(context, op.point_a, op.point_b)
        return vertical_plane(Xa, Xb), f"vertical through {a}–{b}"
    point, d, up = _view_plane(context, V, op.point_a)
    return view_plane(point, d, up), "across the view"


# =============================================================================== Blender data
def link_section(context, name: str, lines3d, tag: dict):
    """A curve object of the 3D polylines ``lines3d`` (world [m], closed ones repeat their first
    point) in the *PGLab Sections* collection, hidden in renders; returns it."""
    import numpy as np
    origin = scene_origin.get_origin(context.scene)
    allp = np.concatenate(lines3d)
    centre = np.asarray(np.float32(0.5 * (allp.min(axis=0) + allp.max(axis=0)) - origin), float)
    cu = bpy.data.curves.new(name, 'CURVE')
    try:
        cu.dimensions = '3D'
        for line in lines3d:
            closed = len(line) >= 4 and bool(np.array_equal(line[0], line[-1]))
            P = np.asarray(line[:-1] if closed else line, float) - origin - centre
            sp = cu.splines.new('POLY')
            sp.points.add(len(P) - 1)
            co = np.column_stack([P, np.ones(len(P))]).astype(np.float32)
            sp.points.foreach_set("co", co.ravel())
            sp.use_cyclic_u = closed
        obj = bpy.data.objects.new(name, cu)
    except BaseException:
        bpy.data.curves.remove(cu)
        raise
    obj.location = [float(v) for v in centre]
    obj.hide_render = True
    obj["pglab_section"] = json.dumps(tag)
    helper_collection(context, SECTION_COLLECTION, "sections").objects.link(obj)
    return obj


# =============================================================================== operator
class PGLAB_OT_section(Operator):
    """Cut the mesh by a plane (horizontal at a height, vertical through two points, across the
    view) into polylines: a curve object and DXF / SVG drawings at a scale"""

    bl_idname = "pglab.section"
    bl_label = "Section"
    bl_options = {'REGISTER', 'UNDO'}

    mesh: StringProperty(name="Mesh", description="Mesh object to cut (empty: the active mesh, else the model)")
    plane: EnumProperty(name="Plane", items=PLANES, default="horizontal")
    height: FloatProperty(name="Height Z", default=0.0, unit='LENGTH', precision=4,
                          description="Height of the horizontal plane (world Z, or Z of the local frame) [m]")
    point_a: StringProperty(name="Point A", description="Vertical: first point (empty: the two selected point "
                                                        "empties); View: the plane point (empty: the view's)")
    point_b: StringProperty(name="Point B", description="Vertical: second point")
    scale: FloatProperty(name="Scale 1:", default=50.0, min=1.0, description="Drawing scale denominator")
    out: StringProperty(name="Output", default="//section", subtype='FILE_PATH',
                        description="Output path without extension (.dxf / .svg are added)")
    formats: StringProperty(name="Formats", default="dxf,svg", description="Comma-separated: dxf, svg")
    overwrite: BoolProperty(name="Overwrite", default=False, description="Replace existing files")

    def invoke(self, context, event):
        """From the panel: the settings in a dialog first."""
        return context.window_manager.invoke_props_dialog(self, width=360)

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))

    def _formats(self) -> list[str]:
        fm = [f.strip().lower().lstrip(".") for f in self.formats.split(",") if f.strip()]
        bad = [f for f in fm if f not in ("dxf", "svg")]
        if bad or not fm:
            raise UserError(f"formats {self.formats!r}: choose dxf and/or svg (comma-separated)")
        return list(dict.fromkeys(fm))

    def _run(self, context):
        from .engine.io.atomic import write_files_atomically
        from .engine.io.dxf import dxf_text
        from .engine.io.svg import svg_text
        from .engine.surface.section import is_closed, polyline_length, section_2d
        fm = self._formats()
        scale = _typed(self.scale)
        _base, paths = output_files(self.out, [f".{f}" for f in fm], self.overwrite)
        context.view_layer.update()
        obj = section_mesh_object(context, self.mesh)
        V, F = mesh_world(context, obj)
        if not len(F):
            raise UserError(f"{obj.name} has no faces to cut")
        plane, what = _plane(self, context, V)
        lines2d = section_2d(V, F, plane)
        if not lines2d:
            raise UserError(f"the {what} plane does not cut {obj.name}: choose another height / points")
        closed = sum(is_closed(q) for q in lines2d)
        length = sum(polyline_length(q) for q in lines2d)
        title = f"{obj.name}: section {what}, 1:{scale:g}"
        texts = {".dxf": lambda: dxf_text(lines2d, scale), ".svg": lambda: svg_text(lines2d, scale, title=title)}
        files = {paths[e]: texts[e]() for e in paths}
        written = write_files_atomically(files)
        try:
            from .ops_export import _scaled
            scaled = _scaled(context)
            lines3d = [plane.to_world(q) for q in lines2d]
            tag = {"plane": self.plane, "frame": plane.to_dict(), "scale": scale, "mesh": obj.name,
                   "files": sorted(written), "polylines": len(lines2d), "closed": closed, "length": length,
                   "scaled": scaled}
            link_section(context, f"Section {obj.name}", lines3d, tag)
            unit = _unit(scaled)
        except BaseException:
            remove_files(written)
            raise
        return (f"Section {what}: {len(lines2d)} polyline(s), {closed} closed, total length {length:.4f} {unit}"
                f" → {', '.join(os.path.basename(p) for p in written)} at 1:{scale:g}"
                + ("" if scaled else " (no scale: add a scale bar or control points)"))
