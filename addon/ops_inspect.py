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
``image_orientations``, ``point_coordinates``, ``point_covariance``, ``camera_of``); point
colours come from ``engine.workflows.photos.observation_colours``.  The add-on only converts
world coordinates to Blender coordinates (``world − scene origin``,
:mod:`engine.geometry.blender_frame`) and builds meshes.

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
           "adjusted_result", "output_path", "mesh_from_arrays", "local_mesh", "tagged_collection",
           "replace_tagged_object", "PGLAB_OT_show_rays",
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
        raise UserError("No project in the scene: import a project first")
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
        raise UserError("No adjustment result in the scene: run Orient (bundle adjustment) first")
    if not project.observations:
        raise UserError("The project has no image observations: orient the images first")
    from .engine.errors import Cancelled, PglabError
    from .engine.workflows.orient import OrientMethod, orient_project
    from .scene_project import store_result as store_orientation
    try:
        out = orient_project(_copy_project(project), OrientMethod.BUNDLE)
    except Cancelled:
        raise
    except PglabError as err:
        raise UserError(f"Bundle adjustment failed ({err}): orient the images first") from err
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
    return replace_tagged_object(context, INSPECT_COLLECTION, "inspect", kind, name, data,
                                 location=location)


def _camera_object(image_id):
    for obj in bpy.data.objects:
        if obj.type == 'CAMERA' and obj.get("pglab_image") == image_id:
            return obj
    return None


def _unit_sphere(segments: int = 12, rings: int = 6):
    """Vertices ``(V, 3)`` and triangles ``(F, 3)`` of a UV unit sphere."""
    import numpy as np
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    F = []
    s = segments
    for j in range(s):  # top cap
        F.append([0, 1 + j, 1 + (j + 1) % s])
    for r in range(rings - 2):
        for j in range(s):
            a = 1 + r * s + j
            b = 1 + r * s + (j + 1) % s
            c = a + s
            d = b + s
            F += [[a, c, d], [a, d, b]]
    last = len(V) - 1
    base = 1 + (rings - 2) * s
    for j in range(s):
        F.append([base + j, last, base + (j + 1) % s])
    return V, np.array(F, dtype=np.int64)


# =============================================================================== operators
class _InspectOperator:
    """Mixin of the drawing operators: ``execute`` runs ``self._do(context)`` (→ message) under
    the one guarded runner."""

    def execute(self, context):
        return guarded(self, context, lambda: self._do(context))


class PGLAB_OT_show_rays(_InspectOperator, Operator):
    """Draw the image rays: from each camera centre through its measured image points towards
    the object points (one mesh object with edges)"""

    bl_idname = "pglab.show_rays"
    bl_label = "Show Rays"
    bl_options = {'REGISTER', 'UNDO'}

    extend: FloatProperty(
        name="Extend", description="Ray length as a multiple of the distance to the object point",
        default=1.0, min=0.01, max=100.0)
    length: FloatProperty(
        name="Length (unknown points)", description="Ray length in metres for points without coordinates "
        "(0 = median distance of the known points)", default=0.0, min=0.0, unit='LENGTH')
    use_result: BoolProperty(
        name="Use Adjusted Values", description="Take orientations and points from the adjustment result "
        "(runs the bundle when the scene has none)", default=True)

    def _do(self, context):
        import numpy as np
        from .engine.geometry.collinearity import rays_from_pixels
        project = scene_project(context)
        result = adjusted_result(context, project) if self.use_result else None
        ori = result.image_orientations(project) if result else project.image_orientations()
        pts = result.point_coordinates(project) if result else project.point_coordinates()
        origin = scene_origin.get_origin(context.scene)
        starts, dirs, t = [], [], []
        by_image = {}
        for k, o in enumerate(project.observations):
            if o.image in ori:
                by_image.setdefault(o.image, []).append(k)
        order = []
        for iid, ks in by_image.items():  # vectorised per image (SfM blocks: 10⁵ observations)
            R, X0 = ori[iid]
            cam = result.camera_of(project, iid) if result else project.camera_of(iid)
            obs = [project.observations[k] for k in ks]
            d = rays_from_pixels(cam, R, np.array([o.uv for o in obs], float).reshape(-1, 2), unit=True)
            X = np.array([pts.get(o.point, np.full(3, np.nan)) for o in obs], float).reshape(-1, 3)
            starts.append(np.broadcast_to(X0, d.shape))
            dirs.append(d)
            t.append(np.einsum("ij,ij->i", X - X0, d))
            order += ks
        if not order:
            raise UserError("No observation in an oriented image: nothing to draw")
        back = np.argsort(np.array(order), kind="stable")  # keep the observation order
        starts, dirs, t = np.vstack(starts)[back], np.vstack(dirs)[back], np.concatenate(t)[back]
        known = np.isfinite(t) & (t > 0)
        default_len = self.length or (float(np.median(t[known])) if known.any() else 1.0)
        t = np.where(known, t * self.extend, default_len)
        ends = starts + dirs * t[:, None]
        # shared vertex per camera centre
        centres, inv = np.unique(np.round(starts, 9), axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        V = np.vstack([centres, ends]) - origin
        E = np.column_stack([inv, len(centres) + np.arange(len(ends))])
        me, c = local_mesh("PGLab Rays", V, edges=E)
        _link_inspect(context, "rays", "PGLab Rays", me, c)
        return f"Drew {len(E)} rays from {len(centres)} cameras"


class PGLAB_OT_show_residuals(_InspectOperator, Operator):
    """Draw scaled residual vectors: image residuals in each camera's image plane (on the camera
    frame drawn by Blender) and object residuals at the control and check points"""

    bl_idname = "pglab.show_residuals"
    bl_label = "Show Residuals"
    bl_options = {'REGISTER', 'UNDO'}

    scale_image: FloatProperty(
        name="Image Scale", description="Exaggeration of the image residuals (pixels drawn per pixel)",
        default=50.0, min=0.0, soft_max=10000.0)
    scale_object: FloatProperty(
        name="Object Scale", description="Exaggeration of the control/check point residual vectors",
        default=100.0, min=0.0, soft_max=1e6)
    plane_distance: FloatProperty(
        name="Image Plane Distance", description="Distance of the drawn image plane from the camera centre "
        "(0 = the camera frame Blender draws: display size × f / width)", default=0.0, min=0.0, unit='LENGTH')
    image: BoolProperty(name="Image Residuals", default=True)
    points: BoolProperty(name="Point Residuals", default=True)

    def _do(self, context):
        import numpy as np
        project = scene_project(context)
        result = adjusted_result(context, project)
        origin = scene_origin.get_origin(context.scene)
        ori = result.image_orientations(project)
        msg = []
        if self.image:
            obs = {(o.image, o.point): o for o in project.observations}
            by_image = {}
            for r in result.residuals:
                o = obs.get((r["image"], r["point"]))
                if o is not None and r["image"] in ori:
                    by_image.setdefault(r["image"], []).append((o.uv, r["vx"], r["vy"]))
            V, E, mag = [], [], []
            for iid, rows in by_image.items():  # vectorised per image
                R, X0 = ori[iid]
                cam = result.camera_of(project, iid)
                cam_obj = _camera_object(iid)
                if self.plane_distance > 0:
                    dist = self.plane_distance
                elif cam_obj is not None:
                    dist = cam_obj.data.display_size * cam.f / cam.width
                else:
                    dist = 1.0
                k = dist / cam.f  # metres per photo pixel on the drawn plane
                uv = np.array([r[0] for r in rows], float).reshape(-1, 2)
                v = np.array([[r[1], r[2]] for r in rows], float).reshape(-1, 2)
                xy = cam.pixel_to_photo_corrected(uv)
                P = X0 + k * (np.column_stack([xy, np.full(len(xy), -cam.f)]) @ R.T)
                dv = np.column_stack([v[:, 0], -v[:, 1], np.zeros(len(v))])  # pixel (v down) → photo
                Q = P + k * self.scale_image * (dv @ R.T)
                n0 = 2 * len(E)
                E += [[n0 + 2 * j, n0 + 2 * j + 1] for j in range(len(P))]
                V += list(np.stack([P, Q], axis=1).reshape(-1, 3))
                mag += list(np.hypot(v[:, 0], v[:, 1]))
            if V:
                me, c = local_mesh("PGLab Image Residuals", np.array(V) - origin, edges=E)
                _add_edge_attribute(me, "residual_px", mag)
                _link_inspect(context, "image_residuals", "PGLab Image Residuals", me, c)
                msg.append(f"{len(E)} image residuals (×{self.scale_image:g})")
        if self.points:
            V, E, mag = [], [], []
            # control: adjusted − given (vX vY vZ); check: estimated − surveyed (dX dY dZ)
            for rows, keys in ((result.control, ("vX", "vY", "vZ")), (result.check, ("dX", "dY", "dZ"))):
                for row in rows:
                    p = project.points.get(row["point"])
                    if p is None or p.XYZ is None:
                        continue
                    v = np.array([row.get(k) or 0.0 for k in keys], float)
                    E.append([len(V), len(V) + 1])
                    V += [p.XYZ, p.XYZ + self.scale_object * v]
                    mag.append(float(np.linalg.norm(v)))
            if V:
                me, c = local_mesh("PGLab Point Residuals", np.array(V, float) - origin, edges=E)
                _add_edge_attribute(me, "residual_m", mag)
                _link_inspect(context, "point_residuals", "PGLab Point Residuals", me, c)
                msg.append(f"{len(E)} point residuals (×{self.scale_object:g})")
        if not msg:
            raise UserError("The adjustment result has no residuals to draw")
        return "Drew " + ", ".join(msg)


def _add_edge_attribute(me, name, values):
    import numpy as np
    attr = me.attributes.new(name, 'FLOAT', 'EDGE')
    attr.data.foreach_set("value", np.asarray(values, dtype=np.float32))


class PGLAB_OT_show_ellipsoids(_InspectOperator, Operator):
    """Draw the error ellipsoids of the adjusted points (eigen decomposition of each point's
    covariance matrix from the bundle adjustment), exaggerated"""

    bl_idname = "pglab.show_ellipsoids"
    bl_label = "Show Error Ellipsoids"
    bl_options = {'REGISTER', 'UNDO'}

    exaggeration: FloatProperty(
        name="Exaggeration", description="Scale factor applied to the 1σ semi-axes",
        default=100.0, min=0.0, soft_max=1e6)
    sigma_level: FloatProperty(
        name="σ Level", description="Semi-axes in multiples of σ (1 = standard ellipsoid)",
        default=1.0, min=0.01, max=10.0)
    segments: IntProperty(name="Segments", default=12, min=4, max=64)

    def _do(self, context):
        import numpy as np
        project = scene_project(context)
        result = adjusted_result(context, project)
        origin = scene_origin.get_origin(context.scene)
        coords = result.point_coordinates()
        Vs, Fs = _unit_sphere(self.segments, max(3, self.segments // 2))
        verts, faces, axes = [], [], []
        for pid in result.points:
            C = result.point_covariance(pid)
            if C is None or pid not in coords:
                continue
            w, U = np.linalg.eigh(0.5 * (C + C.T))
            semi = np.sqrt(np.maximum(w, 0.0)) * self.sigma_level * self.exaggeration
            A = U * semi  # columns = semi-axis vectors
            centre = coords[pid] - origin
            faces.append(Fs + len(verts) * len(Vs))
            verts.append(Vs @ A.T + centre)
            axes.append(semi[::-1])
        if not verts:
            raise UserError("The adjustment result has no point precision (σ) to draw; "
                            "adjust with covariance computation and a datum")
        V = np.vstack(verts)
        F = np.vstack(faces)
        me, c = local_mesh("PGLab Ellipsoids", V, faces=F)
        attr = me.attributes.new("semi_axis_max_m", 'FLOAT', 'POINT')
        per_vertex = np.repeat([a[0] / max(self.exaggeration, 1e-300) for a in axes], len(Vs))
        attr.data.foreach_set("value", per_vertex.astype(np.float32))
        for poly in me.polygons:
            poly.use_smooth = True
        _link_inspect(context, "ellipsoids", "PGLab Ellipsoids", me, c)
        return f"Drew {len(verts)} error ellipsoids (×{self.exaggeration:g}, {self.sigma_level:g}σ)"


_ROLE_RGB = {"control": (230, 40, 40), "check": (40, 110, 230), "tie": (200, 200, 200)}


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
    bl_options = {'REGISTER', 'UNDO'}

    colour_from_photos: BoolProperty(
        name="Colours from Photos", description="Sample each point's colour in the first photo that sees it "
        "(else colour by role: control red, check blue, tie grey)", default=True)
    use_result: BoolProperty(
        name="Use Adjusted Values", description="Use the adjusted points of the last adjustment "
        "(runs the bundle when the scene has none)", default=True)

    def _do(self, context):
        import numpy as np
        project = scene_project(context)
        result = adjusted_result(context, project) if self.use_result else None
        pts = result.point_coordinates(project) if result else project.point_coordinates()
        if not pts:
            raise UserError("No object point with coordinates: orient the images first")
        origin = scene_origin.get_origin(context.scene)
        ids = list(pts)
        roles = {}
        for pid in ids:
            p = project.points.get(pid)
            role = p.role if p is not None else result.points.get(pid, {}).get("role", "tie")
            roles[pid] = role
        sampled = _photo_colours(project, context.scene, ids) if self.colour_from_photos else {}
        rgb = np.array([sampled.get(pid, _ROLE_RGB.get(roles[pid], _ROLE_RGB["tie"])) for pid in ids], float)
        V = np.array([pts[pid] for pid in ids]) - origin
        me, c = local_mesh("PGLab Sparse Cloud", V)
        col = me.color_attributes.new("Col", 'FLOAT_COLOR', 'POINT')
        rgba = np.column_stack([_srgb_to_linear(rgb / 255.0), np.ones(len(ids))])
        col.data.foreach_set("color", rgba.astype(np.float32).ravel())
        me.color_attributes.active_color = col
        obj = _link_inspect(context, "sparse_cloud", "PGLab Sparse Cloud", me, c)
        obj["pglab_point_ids"] = json.dumps(ids)
        return f"Sparse cloud: {len(ids)} points ({len(sampled)} coloured from photos)"


def _srgb_to_linear(c):
    import numpy as np
    c = np.asarray(c, float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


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
