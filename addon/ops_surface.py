"""Surface section: dense cloud → mesh, UV atlas, texture from the photos.

Thin wrappers over the engine (no photogrammetry here):

* ``pglab.build_mesh``: :func:`engine.surface.dense.dense_reconstruct` (oriented photos → fused dense
  cloud) then :func:`engine.surface.mesh.mesh_from_cloud` (Poisson, trim, decimation to the target
  face count, vertex colours) → a mesh object "PGLab Mesh" in the "PGLab Surface" collection;
  optionally the dense cloud as a point mesh "PGLab Dense Cloud".
* ``pglab.uv_unwrap``: :func:`engine.surface.texture.uv_atlas` (xatlas) on the active mesh: the mesh
  data is replaced by the atlas mesh (vertices split along seams) with a UV layer "UVMap".
* ``pglab.texture``: :func:`engine.surface.texture.bake_texture` from the oriented photos into an
  ``S × S`` image (packed into the .blend) + a material "PGLab Texture" on the object.

``build_mesh`` and ``texture`` are long: invoked from the panel they run as jobs of
:mod:`addon.jobs` (the engine in a worker thread that never touches ``bpy``, a timer updating
the progress bar and the status text, Esc cancels through the engine's progress callback →
``Cancelled``); from ``bpy.ops`` in a script (EXEC), in background mode and with
``use_job=False`` they run synchronously.  Blender data is created only at the very end on the
main thread, under the one guarded runner (:func:`addon.guard.guarded`): a failed or cancelled
run leaves the scene unchanged.

Coordinates: the engine works in world coordinates (float64); Blender meshes get
``world − scene origin`` with the object placed at its bounding-box centre (vertices stay small
in float32, see :func:`addon.ops_inspect.local_mesh`).
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty
from bpy.types import Operator, PropertyGroup

from . import scene_origin
from .datablocks import remove_unused
from .guard import UserError, guarded, remove_later
from .jobs import JobOperator
from .ops_inspect import local_mesh, replace_tagged_object, scene_project, tagged_collection, world_vertices
from .scene_project import json_text

__all__ = ["SURFACE_COLLECTION", "PGLAB_PG_surface", "PGLAB_OT_build_mesh", "PGLAB_OT_uv_unwrap",
           "PGLAB_OT_texture", "trimesh_from_object", "photo_loader", "surface_options"]

SURFACE_COLLECTION = "PGLab Surface"


# =============================================================================== helpers
def photo_loader(context, project):
    """The project's photos and ``{image id: path}`` of the oriented images whose photo is found.

    The lookup is the engine's one rule on the scene's photo paths
    (:func:`addon.scene_project.scene_photos`), done now (main thread); reading happens lazily
    in the worker.  Raises UserError when no oriented image has a photo.
    """
    from .engine.errors import InputError
    from .scene_project import scene_photos
    photos = scene_photos(context.scene, project)
    paths = {}
    for iid, im in project.images.items():
        if im.oriented:
            try:
                paths[iid] = photos.path(iid)
            except InputError:
                continue
    if not paths:
        raise UserError("No photo found for the oriented images (import them with Import Images, or put them "
                        "where images.csv says)")
    return photos, paths


def _oriented_project(project):
    n = sum(1 for im in project.images.values() if im.oriented)
    if n < 2:
        raise UserError(f"{n} oriented image(s): orient at least two photos first (3 Orient)")
    return project


def trimesh_from_object(context, obj):
    """The object's mesh as a ``trimesh.Trimesh`` in world coordinates (float64, triangulated),
    per-vertex UVs ``(V, 2)`` or None (vertices are split where UVs differ) and the Blender
    vertex index of every trimesh vertex ``(V,)``."""
    import numpy as np
    import trimesh
    origin = scene_origin.get_origin(context.scene)
    me = obj.data
    me.calc_loop_triangles()
    nv, nt = len(me.vertices), len(me.loop_triangles)
    if nt == 0:
        raise UserError(f"{obj.name} has no faces")
    tri_v = np.zeros(3 * nt, np.int32)
    me.loop_triangles.foreach_get("vertices", tri_v)
    tri_l = np.zeros(3 * nt, np.int32)
    me.loop_triangles.foreach_get("loops", tri_l)
    V = world_vertices(obj, origin)
    F = tri_v.reshape(-1, 3)
    uv = None
    vert_index = np.arange(nv)
    if me.uv_layers.active is not None:  # one vertex per distinct (vertex, uv) pair
        from .engine.surface.seams import split_uv_seams
        luv = np.zeros(2 * len(me.loops), np.float32)
        me.uv_layers.active.data.foreach_get("uv", luv)
        vert_index, F, uv = split_uv_seams(F, luv.reshape(-1, 2).astype(float)[tri_l])
        V = V[vert_index]
    mesh = trimesh.Trimesh(V, F, process=False)
    if uv is not None:
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    return mesh, uv, vert_index


def _mesh_data(name, vertices_world, faces, origin, uv=None, colors=None):
    """Blender mesh (local to its bbox centre) from world vertices; returns ``(mesh, centre)``."""
    import numpy as np
    me, centre = local_mesh(name, np.asarray(vertices_world, float) - origin, faces=faces)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    if uv is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uv, np.float32)[F.ravel()].ravel())
    if colors is not None:
        col = me.color_attributes.new("Col", 'BYTE_COLOR', 'POINT')
        rgba = np.column_stack([np.asarray(colors)[:, :3] / 255.0, np.ones(len(colors))])
        col.data.foreach_set("color_srgb", rgba.astype(np.float32).ravel())
    for poly in me.polygons:
        poly.use_smooth = False
    return me, centre


def _link_surface(context, kind, name, me, centre, replace: bool = True):
    if replace:
        return replace_tagged_object(context, SURFACE_COLLECTION, "surface", kind, name, me,
                                     key="pglab_surface", location=centre)
    obj = bpy.data.objects.new(name, me)
    obj["pglab_surface"] = kind
    obj.location = [float(v) for v in centre]
    tagged_collection(context.scene, SURFACE_COLLECTION, "surface").objects.link(obj)
    return obj


def _set_active(context, obj):
    for o in context.view_layer.objects:
        if o.select_get():
            o.select_set(False)
    if obj.name in context.view_layer.objects:
        obj.select_set(True)
        context.view_layer.objects.active = obj


# =============================================================================== settings
_BUILD_KEYS = ("target_faces", "max_image_size", "pairs_per_image", "octree_depth", "voxel_size", "show_cloud")
#: add-on property → setting of engine.workflows.surface.SETTINGS, and the property value meaning None
_SETTING_OF = {"target_faces": ("target_faces", None), "max_image_size": ("dense_image_size", None),
               "pairs_per_image": ("pairs_per_image", None), "octree_depth": ("octree_depth", 0),
               "voxel_size": ("mesh_voxel", 0.0), "texture_size": ("texture_size", None),
               "padding": ("uv_padding", -1)}


def _defaults() -> dict:
    """Property defaults: the engine's default profile (engine.workflows.surface.PROFILES)."""
    from .engine.workflows.surface import SurfaceOptions
    st = SurfaceOptions().settings()
    return {prop: (none if st[name] is None else st[name]) for prop, (name, none) in _SETTING_OF.items()}


def _texture_side_max() -> int:
    """The largest texture side the engine accepts by default (√ SurfaceOptions.max_texture_pixels)."""
    import math
    from .engine.workflows.surface import SurfaceOptions
    return math.isqrt(SurfaceOptions().max_texture_pixels)


def _apply_profile(self, context):
    """``profile`` update: the profile's settings into the panel (like choosing a preset)."""
    from .engine.workflows.surface import PROFILES
    by_setting = {name: prop for prop, (name, _none) in _SETTING_OF.items()}
    for name, value in PROFILES[self.profile].items():
        if name in by_setting:
            setattr(self, by_setting[name], value)


def surface_options(values: dict):
    """:class:`engine.workflows.surface.SurfaceOptions` of the add-on's property values (``0`` /
    ``−1`` where a property means "automatic" or "off" give None)."""
    from .engine.workflows.surface import SurfaceOptions
    opt = SurfaceOptions.from_profile(values.get("profile"))
    for prop, (name, none) in _SETTING_OF.items():
        if prop in values:
            v = values[prop]
            opt.set_value(name, None if none is not None and v == none else v)
    opt.validate()
    return opt


def _scene_masks(context, opt):
    """``opt`` with the scene's mask mode (``scene.pglab.settings.mask_mode``, 1 Images: one mode
    for SfM, dense matching and texturing)."""
    opt.masks.mode = context.scene.pglab.settings.mask_mode
    opt.validate()
    return opt


def _surface_props(keys=None):
    from .engine.workflows.surface import DEFAULT_PROFILE, Profile
    dv = _defaults()
    d = dict(
        profile=EnumProperty(name="Profile", description="Quality profile: sets the fields below "
                             "(docs/mesh_texture.md)", default=str(DEFAULT_PROFILE), update=_apply_profile,
                             items=[(str(p), str(p).title(), f"The {p} settings") for p in Profile]),
        target_faces=IntProperty(name="Target Faces", description="Decimate the mesh to this many faces",
                                 default=dv["target_faces"], min=100, soft_max=2_000_000),
        max_image_size=IntProperty(name="Max Image Size", description="Longest photo side used for dense "
                                   "matching (photos are downscaled, never upscaled)",
                                   default=dv["max_image_size"], min=32),
        pairs_per_image=IntProperty(name="Pairs per Image", description="Stereo partners of each photo",
                                    default=dv["pairs_per_image"], min=1, max=16),
        octree_depth=IntProperty(name="Octree Depth", description="Poisson octree depth (0 = automatic "
                                 "from the point spacing)", default=dv["octree_depth"], min=0, max=14),
        voxel_size=FloatProperty(name="Voxel Size", description="Down-sample the dense cloud to this voxel "
                                 "size before meshing (0 = off)", default=dv["voxel_size"], min=0.0, unit='LENGTH'),
        show_cloud=BoolProperty(name="Show Dense Cloud", description="Also add the dense cloud as a point mesh",
                                default=False),
        texture_size=IntProperty(name="Texture Size", description="Texture (and UV atlas) side in texels",
                                 default=dv["texture_size"], min=8, max=_texture_side_max()),
        padding=IntProperty(name="Padding", description="Texels between UV charts (−1 = automatic: "
                            "max(2, size / 1024 + 1))", default=dv["padding"], min=-1, max=64),
    )
    return d if keys is None else {k: d[k] for k in keys}


PGLAB_PG_surface = type("PGLAB_PG_surface", (PropertyGroup,), {
    "__annotations__": _surface_props(), "__doc__": "Settings of the Surface section (scene.pglab_surface)"})


def _use_scene(op, context, keys):
    """The settings ``keys`` of the operator, or of the Surface panel (``use_scene_settings``)."""
    src = context.scene.pglab_surface if op.use_scene_settings else op
    return {k: getattr(src, k) for k in keys}


_USE_SCENE = BoolProperty(name="Use Panel Settings", description="Take the settings from the Surface panel",
                          default=False, options={'SKIP_SAVE'})


# =============================================================================== operators
class PGLAB_OT_build_mesh(JobOperator, Operator):
    """Dense matching of the oriented photos and Poisson meshing to a target face count
    (runs in the background with a progress bar; Esc cancels)"""

    bl_idname = "pglab.build_mesh"
    bl_label = "Build Mesh"
    bl_options = {'REGISTER', 'UNDO'}
    _KEYS = _BUILD_KEYS
    __annotations__ = dict(_surface_props(_BUILD_KEYS), use_scene_settings=_USE_SCENE)

    def invoke(self, context, event):
        self.use_scene_settings = True
        return JobOperator.invoke(self, context, event)

    def prepare(self, context):
        from .engine.workflows.surface import build_surface
        o = _use_scene(self, context, self._KEYS)
        self._opts = o
        opt = _scene_masks(context, surface_options(o))
        project = _oriented_project(scene_project(context))
        photos, _ = photo_loader(context, project)

        def job(progress):
            res = build_surface(project, opt, progress=progress, photos=photos, stages=("dense", "mesh"))
            return res.dense, res.mesh
        return job

    def finish(self, context, payload):
        import numpy as np
        dense, res = payload
        origin = scene_origin.get_origin(context.scene)
        me, centre = _mesh_data("PGLab Mesh", res.vertices, res.faces, origin, colors=res.vertex_colors)
        obj = _link_surface(context, "mesh", "PGLab Mesh", me, centre)
        obj["pglab_mesh_stats"] = json_text(res.to_dict())
        if self._opts["show_cloud"]:
            c = dense.cloud
            cm, cc = local_mesh("PGLab Dense Cloud", c.xyz - origin)
            if c.rgb is not None:
                col = cm.color_attributes.new("Col", 'BYTE_COLOR', 'POINT')
                rgba = np.column_stack([c.rgb / 255.0, np.ones(len(c))])
                col.data.foreach_set("color_srgb", rgba.astype(np.float32).ravel())
            _link_surface(context, "dense_cloud", "PGLab Dense Cloud", cm, cc)
        _set_active(context, obj)
        from .engine.surface.mesh import mesh_summary
        quality = "; ".join(line.strip() for line in mesh_summary(res.stats)[1:])
        return (f"Mesh: {len(res.faces)} faces, {len(res.vertices)} vertices from {len(dense.cloud)} dense points "
                f"({len(dense.pairs)} pairs); {quality}")


def _active_mesh(context):
    obj = context.active_object
    if obj is None or obj.type != 'MESH':
        meshes = [o for o in bpy.data.objects if o.get("pglab_surface") == "mesh"]
        if len(meshes) == 1:
            return meshes[0]
        raise UserError("make the mesh object active (build a mesh first: 5 Surface ▸ Build Mesh)")
    return obj


class PGLAB_OT_uv_unwrap(Operator):
    """UV-unwrap the active mesh into a texture atlas (xatlas; vertices split along seams)"""

    bl_idname = "pglab.uv_unwrap"
    bl_label = "UV Unwrap"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = dict(_surface_props(("texture_size", "padding")), use_scene_settings=_USE_SCENE)

    def invoke(self, context, event):
        self.use_scene_settings = True
        return self.execute(context)

    def execute(self, context):
        return guarded(self, context, lambda: self._do(context))

    def _do(self, context):
        import numpy as np
        from .engine.workflows.surface import uv_stage
        o = _use_scene(self, context, ("texture_size", "padding"))
        opt = surface_options(o)
        obj = _active_mesh(context)
        if obj.mode != 'OBJECT':
            raise UserError("switch to Object Mode first")
        mesh, _, vert_index = trimesh_from_object(context, obj)
        out, _vmap = uv_stage(mesh, opt)
        origin = scene_origin.get_origin(context.scene)
        colors = None
        old = obj.data
        src_col = old.color_attributes.get("Col")
        if src_col is not None and src_col.domain == 'POINT' and len(src_col.data) == len(old.vertices):
            # vertex colours follow the vertices through the seam split
            rgba = np.zeros(4 * len(old.vertices), np.float32)
            src_col.data.foreach_get("color_srgb", rgba)
            colors = (rgba.reshape(-1, 4)[vert_index[_vmap], :3] * 255.0).round().astype(np.uint8)
        me, centre = _mesh_data(old.name, out.vertices, out.faces, origin, uv=out.visual.uv, colors=colors)
        M = np.array(obj.matrix_world, float)
        for m in old.materials:
            me.materials.append(m)
        # keep the object where it is: put the data in its local frame
        if not np.allclose(M[:3, :3], np.eye(3)) or not np.allclose(M[:3, 3], centre, atol=0):
            Minv = np.linalg.inv(M)
            co = np.zeros(3 * len(me.vertices), np.float32)
            me.vertices.foreach_get("co", co)
            P = co.reshape(-1, 3).astype(float) + centre
            local = P @ Minv[:3, :3].T + Minv[:3, 3]
            me.vertices.foreach_set("co", local.astype(np.float32).ravel())
            me.update()
        obj["pglab_uv_atlas"] = json_text({"size": int(o["texture_size"]),
                                           "utilization": out.metadata.get("atlas_utilization"),
                                           "vertices": len(out.vertices), "faces": len(out.faces)})
        obj.data = me
        remove_later(old, remove_unused)
        if obj.get("pglab_surface") == "mesh":
            me.name = "PGLab Mesh"
        return f"UV atlas: {len(out.faces)} faces, {len(out.vertices)} vertices ({o['texture_size']} px)"


class PGLAB_OT_texture(JobOperator, Operator):
    """Bake a texture for the active UV-mapped mesh from the oriented photos (image texture +
    material); runs in the background with a progress bar, Esc cancels"""

    bl_idname = "pglab.texture"
    bl_label = "Texture"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = dict(_surface_props(("texture_size",)), use_scene_settings=_USE_SCENE)

    def invoke(self, context, event):
        self.use_scene_settings = True
        return JobOperator.invoke(self, context, event)

    def prepare(self, context):
        from .engine.workflows.surface import texture_stage
        o = _use_scene(self, context, ("texture_size",))
        opt = _scene_masks(context, surface_options(o))
        obj = _active_mesh(context)
        if obj.mode != 'OBJECT':
            raise UserError("switch to Object Mode first")
        if obj.data.uv_layers.active is None:
            raise UserError(f"{obj.name} has no UV map: run UV Unwrap first")
        mesh, _uv, _ = trimesh_from_object(context, obj)
        project = _oriented_project(scene_project(context))
        photos, paths = photo_loader(context, project)
        self._obj_name = obj.name

        def job(progress):
            return texture_stage(mesh, project, photos, opt, progress=progress, image_ids=list(paths))
        return job

    def finish(self, context, tex):
        import numpy as np
        obj = bpy.data.objects.get(self._obj_name)
        if obj is None:
            raise UserError(f"object {self._obj_name} was removed during texturing")
        S = int(tex.texture.shape[0])
        img = bpy.data.images.new(f"{obj.name} Texture", S, S, alpha=False)
        rgba = np.ones((S, S, 4), np.float32)
        rgba[..., :3] = tex.texture[::-1].astype(np.float32) / 255.0  # Blender rows go up
        img.pixels.foreach_set(rgba.ravel())
        img.pack()
        img["pglab_texture"] = json_text(tex.to_dict())
        mat = bpy.data.materials.new(f"{obj.name} Texture")
        if mat.node_tree is None:  # Blender < 5: node trees are opt-in
            mat.use_nodes = True
        nt = mat.node_tree
        bsdf = next((n for n in nt.nodes if n.type == 'BSDF_PRINCIPLED'), None)
        if bsdf is None:
            bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
        node = nt.nodes.new("ShaderNodeTexImage")
        node.image = img
        node.interpolation = 'Linear'
        node.location = (bsdf.location.x - 400, bsdf.location.y)
        nt.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
        if "Roughness" in bsdf.inputs:
            bsdf.inputs["Roughness"].default_value = 1.0
        for name in ("Specular IOR Level", "Specular"):
            if name in bsdf.inputs:
                bsdf.inputs[name].default_value = 0.0
        mat["pglab_texture"] = True
        cov = float(np.mean(tex.coverage)) if tex.coverage is not None else 0.0
        seen = int(np.sum(tex.face_view >= 0))
        msg = (f"Texture {S} × {S}: {seen}/{len(tex.face_view)} faces from {len(tex.view_ids)} photos "
               f"({cov * 100:.0f} % of the atlas covered)")
        old = [m for m in obj.data.materials if m is not None and m.get("pglab_texture")]
        obj.data.materials.clear()
        obj.data.materials.append(mat)
        for m in old:  # the previous PGLab texture goes once the run has succeeded
            remove_later(m, remove_unused)
        return msg
