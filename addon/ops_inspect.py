"""Inspect section: rays, residual vectors, error ellipsoids and the sparse cloud in 3D.

Operators ``pglab.show_rays``, ``pglab.show_residuals``, ``pglab.show_ellipsoids`` and
``pglab.show_sparse_cloud`` draw what the last adjustment says about the block as mesh objects
in the "PGLab Inspect" collection.  Every number comes from the engine: the scene project
(:func:`scene_project`) and the bundle adjustment result (:func:`bundle_result`, the
``engine.adjustment.bundle.BundleResult.to_dict()`` of the scene's last orientation result
``scene.pglab.result``, the add-on's one result cache; if it holds no bundle, the bundle is run
on a copy of the scene project and stored there as the scene's result, tagged with the
fingerprint of that project, ``engine.project.Project.fingerprint``).  The adjusted values are
the engine's accessors (:func:`adjusted_result`: ``BundleResult.from_dict`` and its
``image_orientations``, ``point_coordinates``, ``point_covariance``, ``camera_of``).  The
geometry drawn — rays, residual vectors, error ellipsoids, the coloured sparse cloud — is
:mod:`engine.workflows.inspect` (point colours sampled by
``engine.workflows.photos.observation_colours``).  The add-on only converts world coordinates
to Blender coordinates (``world − scene origin``, :mod:`engine.geometry.blender_frame`) and
builds meshes.

This module also holds the helpers shared by the other surface-side modules
(:mod:`.ops_surface`, :mod:`.ops_render`, :mod:`.ops_export`): finding the project, the bundle
result, output paths, building mesh data blocks from numpy arrays and tagged collections.
Every operator runs under the one guarded runner (:func:`addon.guard.guarded`): a failure
leaves the scene unchanged.
"""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty
from bpy.types import Operator

from . import scene_origin
from .datablocks import remove_object
from .guard import UserError, guarded, remove_later

__all__ = ["INSPECT_COLLECTION", "scene_project", "bundle_result", "store_result", "stored_result",
           "adjusted_result", "output_path", "mesh_from_arrays", "world_vertices", "local_mesh", "tagged_collection",
           "replace_tagged_object", "auto_exaggeration", "PGLAB_OT_show_rays",
           "PGLAB_OT_show_residuals", "PGLAB_OT_show_ellipsoids", "PGLAB_OT_show_sparse_cloud",
           "PGLAB_OT_clear_inspect"]

INSPECT_COLLECTION = "PGLab Inspect"
_COLLECTION_TAG = "pglab_collection"


# =============================================================================== project
def scene_project(context):
    """The scene's ``engine.project.Project`` (full float64 coordinates).

    The project stored on the scene (:func:`addon.scene_project.project_from_scene`) when it
    has images or points; otherwise the project folder ``scene.pglab.project_path`` is read.
    Raises :class:`UserError` when there is neither.
    """
    from .engine.io.project_csv import read_project
    from .scene_project import project_from_scene
    scene = context.scene
    project = project_from_scene(scene)
    if project.images or project.points:
        if not getattr(project, "path", None):
            project.path = bpy.path.abspath(scene.pglab.project_path) or None
        return project
    folder = bpy.path.abspath(scene.pglab.project_path) if scene.pglab.project_path else ""
    if not folder:
        raise UserError("No project in the scene: import photos (1 Images) or a project folder first")
    return read_project(folder)


def _copy_project(project):
    import copy
    return copy.deepcopy(project)


def store_result(scene, result_dict: dict, project=None) -> None:
    """Put a ``BundleResult.to_dict()`` into the scene's result (``scene.pglab.result``,
    details only), tagged with the fingerprint of ``project`` when given."""
    from .scene_project import result_details, write_result_details
    doc = result_details(scene) or {}
    doc["bundle"] = dict(result_dict)
    doc.pop("fingerprint", None)
    if project is not None:
        doc["fingerprint"] = project.fingerprint()
    write_result_details(scene, doc)


def stored_result(scene, project=None) -> dict | None:
    """The bundle result (``BundleResult.to_dict()``) of the scene's last result, or None.

    None when the last result holds no bundle, or when it was computed for a project with
    another fingerprint than ``project`` (given: a result tagged by :func:`bundle_result`).
    """
    from .scene_project import result_details
    doc = result_details(scene)
    if doc is None:
        return None
    res = doc.get("bundle") if "bundle" in doc else doc  # before the typed result: the bundle itself
    if not (isinstance(res, dict) and isinstance(res.get("points"), dict) and "residuals" in res):
        return None
    fp = doc.get("fingerprint")
    if fp is not None and project is not None and fp != project.fingerprint():
        return None  # computed for a project that has changed since
    return res


def bundle_result(context, project=None, run: bool = True) -> dict:
    """The bundle adjustment result of the scene as ``BundleResult.to_dict()``.

    When none is stored and ``run`` is true, the bundle (default options) is run on a copy of
    the scene project through ``engine.workflows.orient`` and stored as the scene's result.
    """
    project = project if project is not None else scene_project(context)
    res = stored_result(context.scene, project)
    if res is not None:
        return res
    if not run:
        raise UserError("No adjustment result in the scene: run 3 Orient (Bundle Adjustment) first")
    if not project.observations:
        raise UserError("The project has no image observations: orient the photos first (3 Orient: SfM for "
                        "photos without control)")
    from .engine.adjustment.bundle import BundleOptions
    from .engine.errors import Cancelled, PglabError
    from .engine.workflows.orient import OrientMethod, OrientOptions, orient_project
    from .ops_orient import resolve_datum
    from .scene_project import store_result as store_orientation
    datum, _note = resolve_datum(project, str(BundleOptions().datum))
    try:
        out = orient_project(_copy_project(project), OrientMethod.BUNDLE,
                             OrientOptions(bundle=BundleOptions(datum=datum)))
    except Cancelled:
        raise
    except PglabError as err:
        raise UserError(f"Bundle adjustment failed ({err}): orient the photos first (3 Orient)") from err
    out.warnings.append("computed for Inspect on a copy: the scene's orientations are unchanged")
    store_orientation(context.scene, out, fingerprint=project.fingerprint())
    return stored_result(context.scene, project)


def adjusted_result(context, project, run: bool = True):
    """The scene's bundle result (:func:`bundle_result`) as an
    ``engine.adjustment.bundle.BundleResult``: its accessors give the adjusted orientations,
    points, covariances and cameras."""
    from .engine.adjustment.bundle.result import BundleResult
    return BundleResult.from_dict(bundle_result(context, project, run))


def output_path(path: str) -> str:
    """Absolute output path; ``//`` (relative to the .blend) needs a saved file."""
    path = (path or "").strip()
    if not path:
        raise UserError("give an output path")
    if path.startswith("//") and not bpy.data.filepath:
        raise UserError(f"{path} is relative to the .blend file: save the .blend first or choose an absolute path")
    return os.path.abspath(bpy.path.abspath(path))


# =============================================================================== Blender data
def mesh_from_arrays(name: str, verts, edges=None, faces=None):
    """A new mesh data block from numpy arrays (Blender coordinates, float).

    ``verts (V, 3)``, ``edges (E, 2)`` int, ``faces (F, 3)`` int triangles (or None).
    """
    import numpy as np
    V = np.ascontiguousarray(np.asarray(verts, dtype=np.float32).reshape(-1, 3))
    me = bpy.data.meshes.new(name)
    try:
        me.vertices.add(len(V))
        me.vertices.foreach_set("co", V.ravel())
        if faces is not None and len(faces):
            F = np.ascontiguousarray(np.asarray(faces, dtype=np.int32).reshape(-1, 3))
            me.loops.add(F.size)
            me.loops.foreach_set("vertex_index", F.ravel())
            me.polygons.add(len(F))
            me.polygons.foreach_set("loop_start", np.arange(0, F.size, 3, dtype=np.int32))
        if edges is not None and len(edges):
            E = np.ascontiguousarray(np.asarray(edges, dtype=np.int32).reshape(-1, 2))
            n0 = len(me.edges)
            me.edges.add(len(E))
            flat = np.zeros(2 * len(me.edges), dtype=np.int32)
            me.edges.foreach_get("vertices", flat)
            flat[2 * n0:] = E.ravel()
            me.edges.foreach_set("vertices", flat)
        me.update(calc_edges=faces is not None and len(faces) > 0)
        me.validate(clean_customdata=False)
    except Exception:
        bpy.data.meshes.remove(me)
        raise
    return me


def world_vertices(obj, origin, mesh=None):
    """World coordinates ``(V, 3)`` float64 [m] of the vertices of ``mesh`` (default
    ``obj.data``): Blender's float32 local coordinates through ``obj.matrix_world`` (float64),
    plus the scene ``origin`` ``(3,)``."""
    import numpy as np
    me = obj.data if mesh is None else mesh
    co = np.zeros(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    M = np.array(obj.matrix_world, float)
    return co.reshape(-1, 3).astype(float) @ M[:3, :3].T + M[:3, 3] + np.asarray(origin, float)


def local_mesh(name: str, verts, edges=None, faces=None):
    """Like :func:`mesh_from_arrays` but with the vertices relative to their bounding-box centre
    (kept small so float32 storage keeps sub-millimetre detail); returns ``(mesh, centre (3,))``
    — put the object at ``centre``."""
    import numpy as np
    V = np.asarray(verts, dtype=float).reshape(-1, 3)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0)) if len(V) else np.zeros(3)
    centre = np.asarray(np.float32(centre), dtype=float)  # exactly representable location
    return mesh_from_arrays(name, V - centre, edges, faces), centre


def tagged_collection(scene, name: str, tag: str, create: bool = True):
    """The collection tagged ``pglab_collection = tag`` (created and linked to the scene)."""
    for coll in bpy.data.collections:
        if coll.get(_COLLECTION_TAG) == tag:
            if coll.name not in scene.collection.children:
                try:
                    scene.collection.children.link(coll)
                except RuntimeError:
                    pass
            return coll
    if not create:
        return None
    coll = bpy.data.collections.new(name)
    coll[_COLLECTION_TAG] = tag
    scene.collection.children.link(coll)
    return coll


def replace_tagged_object(context, coll_name: str, coll_tag: str, kind: str, obj_name: str, data,
                          key: str = "pglab_inspect", location=None):
    """Link a new object holding ``data`` into the tagged collection, replacing (removing) the
    previous object whose ``obj[key] == kind``.  Returns the new object."""
    scene = context.scene
    obj = bpy.data.objects.new(obj_name, data)
    obj[key] = kind
    if location is not None:
        obj.location = [float(v) for v in location]
    coll = tagged_collection(scene, coll_name, coll_tag)
    for old in [o for o in bpy.data.objects if o.get(key) == kind and o is not obj]:
        remove_later(old, remove_object)
    coll.objects.link(obj)
    obj.name = obj_name
    return obj


def _link_inspect(context, kind, name, data, location=None):
    """A drawing of the Inspect section: in its own collection, excluded from renders (the
    collection's and the object's ``hide_render``) so that an ortho shows the model only."""
    obj = replace_tagged_object(context, INSPECT_COLLECTION, "inspect", kind, name, data, location=location)
    obj.hide_render = True
    coll = tagged_collection(context.scene, INSPECT_COLLECTION, "inspect")
    if not coll.hide_render:
        coll.hide_render = True
    return obj


# =============================================================================== operators
def _exaggeration(name: str, description: str, default: float, soft_max: float):
    """A scale factor property of the drawn vectors / ellipsoids (≥ 0)."""
    return FloatProperty(name=name, description=description, default=default, min=0.0, soft_max=soft_max)


def _use_result(what: str):
    """The property choosing the adjusted values of the last adjustment over the project's."""
    return BoolProperty(name="Use Adjusted Values", default=True, description=f"Take {what} from the adjustment "
                        "result (runs the bundle when the scene has none)")


class _InspectOperator:
    """Mixin of the drawing operators: ``execute`` runs ``self._do(context)`` (→ message) under
    the one guarded runner."""

    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        return guarded(self, context, lambda: self._do(context))


class PGLAB_OT_show_rays(_InspectOperator, Operator):
    """Draw the image rays: from each camera centre through its measured image points towards
    the object points (one mesh object with edges)"""

    bl_idname = "pglab.show_rays"
    bl_label = "Show Rays"

    extend: FloatProperty(
        name="Extend", description="Ray length as a multiple of the distance to the object point",
        default=1.0, min=0.01, max=100.0)
    length: FloatProperty(
        name="Length (unknown points)", description="Ray length in metres for points without coordinates "
        "(0 = median distance of the known points)", default=0.0, min=0.0, unit='LENGTH')
    use_result: _use_result("orientations and points")

    def _do(self, context):
        from .engine.workflows.inspect import ray_geometry
        project = scene_project(context)
        result = adjusted_result(context, project) if self.use_result else None
        rays = ray_geometry(project, result, extend=self.extend, length=self.length)
        if not len(rays):
            raise UserError("No observation in an oriented image: nothing to draw — orient the photos first "
                            "(3 Orient)")
        me, c = local_mesh("PGLab Rays", rays.vertices - scene_origin.get_origin(context.scene), edges=rays.edges)
        _link_inspect(context, "rays", "PGLab Rays", me, c)
        return f"Drew {len(rays)} rays from {rays.n_cameras} cameras"


class PGLAB_OT_show_residuals(_InspectOperator, Operator):
    """Draw scaled residual vectors: image residuals in each camera's image plane (on the camera
    frame drawn by Blender) and object residuals at the control and check points"""

    bl_idname = "pglab.show_residuals"
    bl_label = "Show Residuals"

    scale_image: _exaggeration("Image Scale", "Exaggeration of the image residuals (pixels drawn per pixel)",
                               50.0, 10000.0)
    scale_object: _exaggeration("Object Scale", "Exaggeration of the control/check point residual vectors",
                                100.0, 1e6)
    plane_distance: FloatProperty(
        name="Image Plane Distance", description="Distance of the drawn image plane from the camera centre "
        "(0 = the camera frame Blender draws: display size × f / width)", default=0.0, min=0.0, unit='LENGTH')
    image: BoolProperty(name="Image Residuals", default=True)
    points: BoolProperty(name="Point Residuals", default=True)

    def _do(self, context):
        from .engine.workflows.inspect import image_residual_vectors, point_residual_vectors
        project = scene_project(context)
        result = adjusted_result(context, project)
        msg = []
        if self.image:
            frames = {}  # the camera frame Blender draws: display_size wide
            for obj in bpy.data.objects:
                if obj.type == 'CAMERA' and obj.get("pglab_image") is not None:
                    frames.setdefault(obj["pglab_image"], obj.data.display_size)
            vec = image_residual_vectors(project, result, scale=self.scale_image,
                                         plane_distance=self.plane_distance, frame_width=frames)
            if len(vec):
                self._draw(context, vec, "image_residuals", "PGLab Image Residuals", "residual_px")
                msg.append(f"{len(vec)} image residuals (×{self.scale_image:g})")
        if self.points:
            vec = point_residual_vectors(project, result, scale=self.scale_object)
            if len(vec):
                self._draw(context, vec, "point_residuals", "PGLab Point Residuals", "residual_m")
                msg.append(f"{len(vec)} point residuals (×{self.scale_object:g})")
        if not msg:
            raise UserError("The adjustment result has no residuals to draw: run 3 Orient (Bundle Adjustment)")
        return "Drew " + ", ".join(msg)

    @staticmethod
    def _draw(context, vec, kind, name, attribute):
        me, c = local_mesh(name, vec.vertices - scene_origin.get_origin(context.scene), edges=vec.edges)
        _add_edge_attribute(me, attribute, vec.magnitude)
        _link_inspect(context, kind, name, me, c)


def _add_edge_attribute(me, name, values):
    import numpy as np
    attr = me.attributes.new(name, 'FLOAT', 'EDGE')
    attr.data.foreach_set("value", np.asarray(values, dtype=np.float32))


#: the automatic exaggeration draws the largest ellipsoid this fraction of the block's size
ELLIPSOID_FRACTION = 0.02


def auto_exaggeration(project, result, sigma_level: float = 1.0) -> float:
    """The exaggeration that draws the largest error ellipsoid (``sigma_level`` σ) at
    :data:`ELLIPSOID_FRACTION` of the block's size (the largest side of the bounding box of the
    adjusted points and camera centres); 1 when nothing has a precision."""
    import numpy as np
    from .engine.workflows.inspect import error_ellipsoids
    ell = error_ellipsoids(result, sigma_level=sigma_level, exaggeration=1.0, segments=4)
    if not ell.point_ids:
        return 1.0
    axis = float(np.max(ell.semi_axes))
    P = list(result.point_coordinates(project).values())
    P += [X0 for _R, X0 in result.image_orientations(project).values()]
    P = np.array(P, float).reshape(-1, 3)
    size = float(np.max(P.max(axis=0) - P.min(axis=0))) if len(P) > 1 else 0.0
    if not (axis > 0 and size > 0 and np.isfinite(axis) and np.isfinite(size)):
        return 1.0
    return ELLIPSOID_FRACTION * size / axis


class PGLAB_OT_show_ellipsoids(_InspectOperator, Operator):
    """Draw the error ellipsoids of the adjusted points (eigen decomposition of each point's
    covariance matrix from the bundle adjustment), exaggerated"""

    bl_idname = "pglab.show_ellipsoids"
    bl_label = "Show Error Ellipsoids"

    exaggeration: _exaggeration("Exaggeration", "Scale factor applied to the semi-axes (0: automatic, the "
                                "largest ellipsoid 2 % of the block's size)", 0.0, 1e6)
    sigma_level: FloatProperty(
        name="σ Level", description="Semi-axes in multiples of σ (1 = standard ellipsoid)",
        default=1.0, min=0.01, max=10.0)
    segments: IntProperty(name="Segments", default=12, min=4, max=64)

    def _do(self, context):
        import numpy as np
        from .engine.workflows.inspect import error_ellipsoids
        project = scene_project(context)
        result = adjusted_result(context, project)
        ex = self.exaggeration or auto_exaggeration(project, result, self.sigma_level)
        ell = error_ellipsoids(result, sigma_level=self.sigma_level, exaggeration=ex, segments=self.segments)
        if not ell.point_ids:
            raise UserError("The adjustment result has no point precision (σ) to draw; "
                            "adjust with covariance computation and a datum")
        me, c = local_mesh("PGLab Ellipsoids", ell.vertices - scene_origin.get_origin(context.scene), faces=ell.faces)
        attr = me.attributes.new("semi_axis_max_m", 'FLOAT', 'POINT')
        per_vertex = np.repeat(ell.semi_axes[:, 0], ell.vertices_per_ellipsoid)
        attr.data.foreach_set("value", per_vertex.astype(np.float32))
        me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), bool))
        _link_inspect(context, "ellipsoids", "PGLab Ellipsoids", me, c)
        return f"Drew {len(ell.point_ids)} error ellipsoids (×{ex:.3g}, {self.sigma_level:g}σ)"


def _photo_colours(project, scene, point_ids) -> dict:
    """RGB (0–255) of the points sampled in the scene's photos
    (:func:`engine.workflows.photos.observation_colours` on :func:`addon.scene_project.scene_photos`:
    the paths Import Images / Import Project recorded, else ``file`` against the project folder);
    points whose photo is missing keep their role colour."""
    from .engine.workflows.photos import observation_colours
    from .scene_project import scene_photos
    photos = scene_photos(scene, project)
    try:
        return observation_colours(project, photos, point_ids)
    finally:
        photos.drop()


class PGLAB_OT_show_sparse_cloud(_InspectOperator, Operator):
    """Show the adjusted object points as a point mesh with a colour attribute (sampled from the
    photos, or by role when the photos are not found)"""

    bl_idname = "pglab.show_sparse_cloud"
    bl_label = "Show Sparse Cloud"

    colour_from_photos: BoolProperty(
        name="Colours from Photos", description="Sample each point's colour in the first photo that sees it "
        "(else colour by role: control red, check blue, tie grey)", default=True)
    use_result: _use_result("the points")

    def _do(self, context):
        import numpy as np
        from .engine.workflows.inspect import sparse_cloud, srgb_to_linear
        project = scene_project(context)
        result = adjusted_result(context, project) if self.use_result else None
        ids = list(result.point_coordinates(project) if result else project.point_coordinates())
        if not ids:
            raise UserError("No object point with coordinates: orient the photos first (3 Orient)")
        sampled = _photo_colours(project, context.scene, ids) if self.colour_from_photos else {}
        cloud = sparse_cloud(project, result, sampled)
        me, c = local_mesh("PGLab Sparse Cloud", cloud.xyz - scene_origin.get_origin(context.scene))
        col = me.color_attributes.new("Col", 'FLOAT_COLOR', 'POINT')
        rgba = np.column_stack([srgb_to_linear(cloud.rgb / 255.0), np.ones(len(cloud.point_ids))])
        col.data.foreach_set("color", rgba.astype(np.float32).ravel())
        me.color_attributes.active_color = col
        obj = _link_inspect(context, "sparse_cloud", "PGLab Sparse Cloud", me, c)
        obj["pglab_point_ids"] = json.dumps(cloud.point_ids)
        return f"Sparse cloud: {len(cloud.point_ids)} points ({cloud.n_from_photos} coloured from photos)"


class PGLAB_OT_clear_inspect(Operator):
    """Remove everything the Inspect section drew"""

    bl_idname = "pglab.clear_inspect"
    bl_label = "Clear Inspect"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        def work():
            objs = [o for o in bpy.data.objects if o.get("pglab_inspect")]
            for o in objs:
                remove_later(o, remove_object)
            coll = tagged_collection(context.scene, INSPECT_COLLECTION, "inspect", create=False)
            if coll is not None and not coll.all_objects:
                remove_later(coll, bpy.data.collections.remove)
            return f"Removed {len(objs)} objects"

        return guarded(self, context, work)
