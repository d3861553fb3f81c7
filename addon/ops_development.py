"""Developments (unrolled cylindrical orthophotos) from the oriented photos (``pglab.render_development``).

The cylinder's axis runs through two points (``axis_a``, ``axis_b``: point ids of the project,
or the two selected point empties), ``t`` from 0 at ``axis_a`` to the distance of ``axis_b``; the
radius is given, or (``radius`` 0) fitted with :func:`engine.ortho.development.fit_cylinder`
(the axis as its hint) to the vertices of the mesh (``mesh``: an object name; empty: the active
mesh, else the one PGLab model mesh) between the two axis points, or — no mesh — to the other
selected point empties (≥ 5); the axis stays the one through the two points, the fitted radius
is used.  The cell size is ``gsd`` [m], or 0: a drawing at 1:``scale`` printed at ``dpi``
(:func:`engine.ortho.development.development_gsd`).

The image is :func:`engine.ortho.development.development` of the scene's oriented photos — the
views of the ortho workflow (:func:`engine.workflows.ortho.oriented_image_ids`,
:func:`~engine.workflows.ortho.ortho_views` on the scene's photos,
:func:`addon.scene_project.scene_photos`) — on the cylinder, or with ``use_mesh`` on the mesh
hit by the radial rays; ``view`` ``outside`` (a tower) or ``inside`` (an apse, not mirrored).
Before anything is read the size is estimated (``⌈2πr/gsd⌉ × ⌈L/gsd⌉`` cells) and refused above
the engine's grid limit (:data:`engine.ortho.development.MAX_CELLS`,
:func:`~engine.ortho.orthophoto.check_grid_size`).

Files (:func:`engine.ortho.development.write_development`): ``<out>.png`` (or ``.tif`` when
``out`` ends so) with its world file in ``(s, t)`` metres and ``<out>.sheet.json``; existing
files are refused unless ``overwrite``; they are written into a temporary folder beside the
target and moved into place only when all are written, and removed again when a later step
fails.  The image is loaded into Blender (``image["pglab_development"]``: the sheet) and, with
``show_plane``, shown on a plane in the collection *PGLab Developments* (excluded from
renders), tangent to the cylinder's angle origin at twice the radius from the axis.

Built on the job framework (:mod:`addon.jobs`: ``prepare`` on the main thread — options, size
estimate, photo lookup —, ``work`` reading the photos one by one and developing, ``finish``
writing the files and the Blender data).  The panel button opens the settings in a dialog whose
OK starts the job: the photos are read one by one in a worker thread, then developed, with the
progress bar and the stage in the status bar; Esc cancels at the next step (before anything is
written).  Scripts and background mode run it synchronously.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator

from . import scene_origin
from .guard import UserError
from .jobs import JobOperator
from .ops_scale import _typed
from .ops_section import (_unit, axis_points, helper_collection, mesh_world, output_files, point_xyz,
                          remove_files, section_mesh_object)

__all__ = ["PGLAB_OT_render_development", "DEVELOPMENT_COLLECTION", "development_cylinder", "development_size",
           "show_on_plane"]

DEVELOPMENT_COLLECTION = "PGLab Developments"


def _fit_points(context, V, Xa, Xb, ids_used):
    """The points the radius is fitted to: the mesh vertices ``V`` between the two axis points
    (None: no mesh), else the selected point empties other than the axis points."""
    import numpy as np
    axis = (Xb - Xa) / np.linalg.norm(Xb - Xa)
    if V is not None:
        t = (V - Xa) @ axis
        return V[(t >= 0) & (t <= float(np.linalg.norm(Xb - Xa)))], "mesh vertices"
    from .ops_inspect import scene_project
    from .ops_scale import selected_point_ids
    project = scene_project(context)
    ids = [p for p in selected_point_ids(context) if p not in ids_used]
    P = np.array([point_xyz(project, p) for p in ids]) if ids else np.zeros((0, 3))
    return P, "selected points"


def development_cylinder(context, a: str, b: str, radius: float, V=None):
    """``(cylinder, text)``: the :class:`engine.ortho.development.Cylinder` of the axis ``a → b``
    (point ids; empty: the two selected point empties) and ``radius`` [m] (0: fitted, see the
    module docstring), and a text naming how the radius was found."""
    import numpy as np
    from .engine.ortho.development import cylinder_from_axis, fit_cylinder
    a, b, Xa, Xb = axis_points(context, a, b)
    if radius > 0:
        return cylinder_from_axis(Xa, Xb, radius), f"axis {a}–{b}, r = {radius:.4f}"
    P, source = _fit_points(context, V, Xa, Xb, {a, b})
    if len(P) < 5:
        raise UserError(f"radius 0 fits the radius to {source}: {len(P)} found between {a} and {b}, need 5 "
                        "(give the radius, make the mesh active or select more point empties)")
    fit = fit_cylinder(P, axis_hint=Xb - Xa)
    cyl = cylinder_from_axis(Xa, Xb, fit.radius)
    tilt = float(np.degrees(np.arccos(min(1.0, abs(float(fit.axis @ cyl.axis))))))
    return cyl, (f"axis {a}–{b}, r = {fit.radius:.4f} fitted to {len(P)} {source} (rms {fit.rms:.4f}, "
                 f"fitted axis {tilt:.2f}° off)")


def development_size(cylinder, gsd: float, max_pixels=None) -> tuple[int, int]:
    """``(width, height)`` cells of the full turn of ``cylinder`` at cell size ``gsd`` [m];
    refused (InputError naming the estimate) above ``max_pixels`` (default the engine's
    :data:`engine.ortho.development.MAX_CELLS`)."""
    import math
    from .engine.ortho.development import BYTES_PER_CELL, MAX_CELLS
    from .engine.ortho.orthophoto import check_grid_size
    t0, t1 = cylinder.t_range
    s = 2 * math.pi * cylinder.radius
    check_grid_size(0.0, t0, s, t1, gsd, MAX_CELLS if max_pixels is None else max_pixels, BYTES_PER_CELL)
    return math.ceil(s / gsd), math.ceil((t1 - t0) / gsd)


def _write(dev, image_path: str) -> list[str]:
    """Write the development into a temporary folder beside ``image_path`` and move the files
    into place once all are written; returns the paths written."""
    from .engine.ortho.development import write_development
    folder = os.path.dirname(image_path)
    tmp = tempfile.mkdtemp(prefix=".pglab_dev_", dir=folder)
    moved = []
    try:
        files = write_development(os.path.join(tmp, os.path.basename(image_path)), dev)
        for f in files:
            target = os.path.join(folder, os.path.basename(f))
            os.replace(f, target)
            moved.append(target)
    except BaseException:
        remove_files(moved)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return moved


def show_on_plane(context, image, dev, name: str):
    """A plane showing ``image`` at the development's size [m], tangent to the cylinder at its
    angle origin (at twice the radius from the axis), in the *PGLab Developments* collection
    (hidden in renders); returns the object."""
    import numpy as np
    from .ops_inspect import local_mesh
    cyl, g = dev.cylinder, dev.grid
    e1 = np.cross(cyl.axis, cyl.ref) * (1.0 if dev.view == "outside" else -1.0)
    centre = cyl.base + 2 * cyl.radius * cyl.ref
    corners = [(g.x_min, g.y_min), (g.x_max, g.y_min), (g.x_max, g.y_max), (g.x_min, g.y_max)]
    s_mid = 0.5 * (g.x_min + g.x_max)
    origin = scene_origin.get_origin(context.scene)
    V = np.array([centre + (s - s_mid) * e1 + t * cyl.axis for s, t in corners]) - origin
    me, loc = local_mesh(name, V, faces=np.array([[0, 1, 2], [0, 2, 3]]))
    uv = me.uv_layers.new(name="UVMap")
    per_loop = {0: (0, 0), 1: (1, 0), 2: (1, 1), 3: (0, 1)}
    for loop in me.loops:
        uv.data[loop.index].uv = per_loop[loop.vertex_index]
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5: node trees are opt-in
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    bsdf = next((n for n in nodes if n.type == 'BSDF_PRINCIPLED'), None)
    if bsdf is not None:
        mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    me.materials.append(mat)
    obj = bpy.data.objects.new(name, me)
    obj.location = [float(v) for v in loc]
    obj.hide_render = True
    obj["pglab_development"] = image["pglab_development"]
    helper_collection(context, DEVELOPMENT_COLLECTION, "developments").objects.link(obj)
    return obj


_VIEWS = [("outside", "Outside", "Seen from outside (a tower, a column): s = r·θ to the right"),
          ("inside", "Inside", "Seen from inside (an apse): s = −r·θ, not mirrored")]


class PGLAB_OT_render_development(JobOperator, Operator):
    """Unroll a cylinder (axis through two points, radius given or fitted) into a development
    image from the oriented photos, with its world file and sheet"""

    bl_idname = "pglab.render_development"
    bl_label = "Render Development"
    bl_options = {'REGISTER', 'UNDO'}

    axis_a: StringProperty(name="Axis A", description="First axis point, t = 0 (empty: the two selected point "
                                                      "empties)")
    axis_b: StringProperty(name="Axis B", description="Second axis point")
    radius: FloatProperty(name="Radius", default=0.0, min=0.0, unit='LENGTH', precision=4,
                          description="Cylinder radius [m] (0: fitted to the mesh or the selected points)")
    gsd: FloatProperty(name="GSD", default=0.0, min=0.0, unit='LENGTH', precision=5,
                       description="Cell size [m] (0: from the drawing scale and dpi)")
    scale: FloatProperty(name="Scale 1:", default=50.0, min=1.0)
    dpi: FloatProperty(name="dpi", default=300.0, min=1.0)
    view: EnumProperty(name="View", items=_VIEWS, default="outside")
    use_mesh: BoolProperty(name="On the Mesh", default=True,
                           description="Cell points on the mesh hit by the radial rays (else on the cylinder)")
    mesh: StringProperty(name="Mesh", description="Mesh object (empty: the active mesh, else the model)")
    out: StringProperty(name="Output", default="//development", subtype='FILE_PATH',
                        description="Output image (.png, or .tif); world file and .sheet.json beside it")
    overwrite: BoolProperty(name="Overwrite", default=False, description="Replace existing files")
    show_plane: BoolProperty(name="Show on a Plane", default=True,
                             description="Show the development on a plane beside the object")

    _plan = None

    from_panel: BoolProperty(name="From the Panel", default=False, options={'HIDDEN', 'SKIP_SAVE'},
                             description="Set by the panel's dialog: run as a job")

    def invoke(self, context, event):
        """From the panel: the settings in a dialog; its OK runs :meth:`execute` as a job."""
        self.from_panel = True
        return context.window_manager.invoke_props_dialog(self, width=360)

    def execute(self, context):
        """After the panel's dialog (a UI session, ``use_job``): a job with the progress bar and
        Esc (:meth:`addon.jobs.JobOperator.invoke`); else (scripts, background) synchronously."""
        if self.from_panel and self.runs_modal(context):
            return JobOperator.invoke(self, context, None)
        return JobOperator.execute(self, context)

    def prepare(self, context):
        from .engine.ortho.development import development_gsd
        from .engine.workflows.ortho import oriented_image_ids
        from .ops_inspect import scene_project
        from .scene_project import scene_photos
        out = self.out.strip()
        ext = os.path.splitext(out)[1].lower()
        if ext not in (".png", ".tif", ".tiff"):
            ext = ".png"
        world = ".tfw" if ext.startswith(".tif") else ".pgw"
        _base, paths = output_files(out, [ext, world, ".sheet.json"], self.overwrite)
        context.view_layer.update()
        radius = _typed(self.radius)
        mesh = None
        if self.use_mesh or radius <= 0:
            try:
                obj = section_mesh_object(context, self.mesh, "develop (or untick On the Mesh and give the radius)")
            except UserError:
                if self.use_mesh or self.mesh:
                    raise
                obj = None
            if obj is not None:
                mesh = mesh_world(context, obj)
                if not len(mesh[1]):
                    raise UserError(f"{obj.name} has no faces")
        cyl, how = development_cylinder(context, self.axis_a, self.axis_b, radius,
                                        None if mesh is None else mesh[0])
        gsd = development_gsd(_typed(self.gsd) if self.gsd > 0 else None, _typed(self.scale), _typed(self.dpi))
        W, H = development_size(cyl, gsd)
        project = scene_project(context)
        ids = oriented_image_ids(project)
        photos = scene_photos(context.scene, project)
        photos.paths(ids)  # every photo found before the long work
        from .ops_export import _scaled
        self._plan = dict(cylinder=cyl, how=how, gsd=gsd, size=(W, H), image=paths[ext], view=self.view,
                          scaled=_scaled(context), n_photos=len(ids))
        view, use = self.view, mesh if self.use_mesh else None

        def work(progress):
            from .engine.errors import Cancelled
            from .engine.ortho.development import development
            from .engine.workflows.ortho import ortho_views
            views = []
            for k, iid in enumerate(ids):
                if progress(0.5 * k / len(ids), f"reading photo {iid}") is False:
                    raise Cancelled(f"cancelled: reading photo {iid}")
                views += ortho_views(project, photos, [iid])
            if progress(0.5, f"developing {W} × {H} cells from {len(ids)} photos") is False:
                raise Cancelled("cancelled: development")
            dev = development(views, cyl, gsd, view=view, mesh=use)
            progress(1.0, "developed")
            return dev
        return work

    def finish(self, context, dev):
        plan = self._plan
        written = _write(dev, plan["image"])
        try:
            sheet = dev.sheet()
            image = bpy.data.images.load(plan["image"], check_existing=False)
            image.name = os.path.basename(plan["image"])
            image["pglab_development"] = json.dumps({**sheet, "files": sorted(written)})
            if self.show_plane:
                show_on_plane(context, image, dev, f"Development {os.path.splitext(image.name)[0]}")
            note = "" if plan["scaled"] else f"; {_unit(False)}: the block has no scale"
        except BaseException:
            remove_files(written)
            raise
        W, H = dev.grid.width, dev.grid.height
        return (f"Development {plan['view']}: {W} × {H} px at {plan['gsd'] * 1000:.3f} mm ({plan['how']}"
                f"{note}), {100 * sheet['valid_fraction']:.0f} % covered by {plan['n_photos']} photos → "
                + ", ".join(os.path.basename(p) for p in written))
