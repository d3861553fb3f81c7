"""Export section: the textured model (OBJ / PLY / glTF) and the adjustment report.

``pglab.export_model`` writes the selected mesh objects with Blender's own exporters
(``wm.obj_export``, ``wm.ply_export``, ``export_scene.gltf``) and ``pglab.export_report``
(also run by ``export_model`` with ``report=True``) the last adjustment result as JSON and the
engine's HTML report (:func:`engine.report.html.write_html_report`).

Coordinates
-----------
Blender holds every location as ``world − scene origin`` (float32, see
:mod:`engine.geometry.blender_frame`).  Two choices:

* ``SCENE`` (default): the file holds Blender scene coordinates, i.e. world minus the scene
  origin; the origin (float64) is written to the file's origin side-car ``<file>.json`` (e.g.
  ``model.obj.json``; the one schema of :mod:`engine.io.sidecar`, ``"origin"``):
  ``world = file + origin``.  This is what viewers and other DCC tools handle best (small
  numbers, float32-safe).
* ``WORLD``: the scene origin is added back in float64 while the file is written — OBJ vertex
  lines (recomputed from the float32 mesh data with the float64 object matrix, ~1e-7 m) and an
  ASCII PLY with ``double`` coordinates (exporter's float32 world transform + origin: ~3e-5 m
  at 300 m from the scene origin) carry the full survey coordinates (text rewriting:
  :mod:`engine.io.obj`, :func:`engine.io.ply.offset_ply_ascii`); the side-car states origin
  [0, 0, 0], ``"world_coordinates": true``.  glTF stores float32 positions only and is always
  exported in scene coordinates (its side-car holds the origin).

Axes: OBJ and PLY are written Z-up as in the scene (``forward_axis='Y', up_axis='Z'``: file
axes = scene axes).  glTF is Y-up by specification: the exporter maps scene (X, Y, Z) to glTF
(X, Z, −Y).

Textures: OBJ copies the texture images next to the ``.mtl`` (``path_mode='COPY'``; packed
or generated images, which the exporter cannot copy, are saved under the name the ``.mtl``
references), glTF embeds them (``.glb``); PLY carries UVs and vertex colours,
no texture reference.  Every file is first written into a temporary folder beside the target and
moved into place only when the export succeeded (a failed export leaves no partial files).
"""
from __future__ import annotations

import os
import shutil
import tempfile

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy.types import Operator, PropertyGroup

from . import scene_origin
from .guard import UserError, guarded
from .ops_inspect import output_path, scene_project, stored_result, world_vertices

__all__ = ["PGLAB_PG_export", "PGLAB_OT_export_model", "PGLAB_OT_export_report", "export_report", "model_path"]

_EXT = {"OBJ": ".obj", "PLY": ".ply", "GLTF": ".glb"}


# =============================================================================== report
def export_report(context, base: str) -> list[str]:
    """Write ``<base>_adjustment.json`` (+ ``.html`` through engine.report.html) of the scene's
    last bundle result; returns the written paths (raises UserError without a result)."""
    from .engine.io.jsonio import write_json
    from .engine.report.html import write_html_report
    scene = context.scene
    res = stored_result(scene)
    if res is None:
        raise UserError("No adjustment result in the scene: run 3 Orient (Bundle Adjustment) first")
    try:
        project = scene_project(context)
    except UserError:
        project = None
    doc = {"scene_origin": [float(v) for v in scene_origin.get_origin(scene)],
           "project": project.summary() if project is not None else None, "result": res}
    written = [write_json(base + "_adjustment.json", doc, indent=1, strict=True)]
    written.append(write_html_report(base + "_adjustment.html", project, res))
    return written


# =============================================================================== export
def _selected_meshes(context, selected_only: bool):
    objs = [o for o in (context.selected_objects if selected_only else context.scene.objects) if o.type == 'MESH']
    if not objs and context.active_object is not None and context.active_object.type == 'MESH':
        objs = [context.active_object]
    return objs


class _Selection:
    """Select exactly ``objs`` for an exporter, restore the user's selection afterwards."""

    def __init__(self, context, objs):
        self.context = context
        self.objs = objs

    def __enter__(self):
        vl = self.context.view_layer
        self.before = [o for o in self.context.scene.objects if o.select_get()]
        self.active = vl.objects.active
        for o in self.before:
            o.select_set(False)
        for o in self.objs:
            o.select_set(True)
        vl.objects.active = self.objs[0]
        return self

    def __exit__(self, *exc):
        for o in self.context.scene.objects:
            o.select_set(o in self.before)
        self.context.view_layer.objects.active = self.active
        return False


def _texture_images(objs):
    """``{file name → image}`` candidates of the images used by the objects' materials."""
    out = {}
    for o in objs:
        for slot in o.material_slots:
            m = slot.material
            if m is None or m.node_tree is None:
                continue
            for node in m.node_tree.nodes:
                img = getattr(node, "image", None)
                if img is None:
                    continue
                names = {img.name, img.name + ".png", bpy.path.clean_name(img.name) + ".png"}
                if img.filepath_raw:
                    names.add(bpy.path.basename(img.filepath_raw))
                for n in names:
                    out.setdefault(n, img)
    return out


def _name_unsaved_images(images):
    """Give images without a file path (generated / packed) a file name for the OBJ exporter,
    which only writes ``map_Kd`` for images with a path; returns ``[(image, old path)]``."""
    done = []
    for img in set(images.values()):
        if not img.filepath_raw:
            done.append((img, img.filepath_raw))
            img.filepath_raw = "//" + bpy.path.clean_name(img.name) + ".png"
    return done


def _fill_missing_textures(folder, mtl_path, images) -> list[str]:
    """Write the texture files an exported .mtl references but the exporter could not copy
    (packed / generated images): the image pixels are saved under the referenced name."""
    written = []
    if not os.path.isfile(mtl_path):
        return written
    with open(mtl_path, encoding="utf-8", errors="replace") as fh:
        refs = [line.split(None, 1)[1].strip() for line in fh
                if line.strip().startswith(("map_", "bump", "disp", "norm")) and len(line.split(None, 1)) == 2]
    for ref in refs:
        name = ref.split()[-1]  # options such as "-bm 1.0 file.png" come first
        target = os.path.join(folder, name)
        if os.path.exists(target):
            continue
        img = images.get(name) or images.get(os.path.splitext(name)[0])
        if img is None:
            continue
        os.makedirs(os.path.dirname(target), exist_ok=True)
        img.save(filepath=target)  # the image keeps its own path / packed data
        written.append(target)
    return written


def _world_obj_vertices(objs, origin):
    """``{object name: (N, 3) float64}`` world coordinates of the objects' mesh vertices (local
    float32 coordinates × float64 matrix_world + origin: more precise than the exporter's float32
    world transform) for :func:`engine.io.obj.replace_obj_vertices`; None when an object has
    modifiers (the exported vertices are then not the mesh data's)."""
    out = {}
    for obj in objs:
        if obj.modifiers:
            return None
        out[obj.name] = world_vertices(obj, origin)
    return out


def model_path(filepath: str, fmt: str) -> str:
    """The model file written for ``filepath`` (the format's extension added when missing);
    its origin side-car is ``engine.io.sidecar.sidecar_path`` of it."""
    base, ext = os.path.splitext(filepath)
    return base + (ext.lower() if ext.lower() in (".obj", ".ply", ".glb", ".gltf") else _EXT[fmt])


def export_model(context, objs, filepath: str, fmt: str, coordinates: str = "SCENE") -> dict:
    """Export ``objs`` to ``filepath`` (see the module docstring); returns a summary dict."""
    scene = context.scene
    origin = scene_origin.get_origin(scene)
    if not filepath or filepath.rstrip().endswith(("/", os.sep)):
        raise UserError("give an output file for the model")
    target = model_path(output_path(filepath), fmt)
    ext = os.path.splitext(target)[1]
    if fmt == "GLTF" and coordinates == "WORLD":
        coordinates = "SCENE"  # glTF positions are float32: full coordinates would lose mm
    folder = os.path.dirname(target) or "."
    os.makedirs(folder, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".pglab_export_", dir=folder)
    target_name = os.path.basename(target)
    renamed = []
    try:
        out = os.path.join(tmp, target_name)
        with _Selection(context, objs):
            if fmt == "OBJ":
                images = _texture_images(objs)
                renamed = _name_unsaved_images(images)
                res = bpy.ops.wm.obj_export(filepath=out, export_selected_objects=True, forward_axis='Y',
                                            up_axis='Z', export_uv=True, export_normals=True,
                                            export_materials=True, path_mode='COPY', apply_modifiers=True,
                                            export_triangulated_mesh=False)
                for img, old in renamed:
                    img.filepath_raw = old
                renamed = []
            elif fmt == "PLY":
                res = bpy.ops.wm.ply_export(filepath=out, export_selected_objects=True, forward_axis='Y',
                                            up_axis='Z', export_uv=True, export_normals=True,
                                            export_colors='SRGB', apply_modifiers=True,
                                            ascii_format=coordinates == "WORLD")
            else:
                res = bpy.ops.export_scene.gltf(filepath=out, export_format='GLB' if ext == ".glb" else 'GLTF_SEPARATE',
                                                use_selection=True, export_yup=True, export_apply=True)
        if res != {'FINISHED'} or not os.path.isfile(out):
            raise UserError(f"the {fmt} exporter did not write {target_name}")
        if coordinates == "WORLD":
            with open(out, encoding="utf-8", errors="surrogateescape") as fh:
                text = fh.read()
            from .engine.io.obj import offset_obj_text, replace_obj_vertices
            from .engine.io.ply import offset_ply_ascii
            if fmt == "OBJ":
                world = _world_obj_vertices(objs, origin)
                text = ((replace_obj_vertices(text, world, target_name) if world is not None else None)
                        or offset_obj_text(text, origin, target_name))
            else:
                text = offset_ply_ascii(text, origin, target_name)
            with open(out, "w", encoding="utf-8", errors="surrogateescape") as fh:
                fh.write(text)
        if fmt == "OBJ":
            _fill_missing_textures(tmp, os.path.splitext(out)[0] + ".mtl", _texture_images(objs))

        from .engine.io.sidecar import Axes, write_origin_sidecar
        side = write_origin_sidecar(
            os.path.join(tmp, target_name), origin if coordinates == "SCENE" else None, files=os.listdir(tmp),
            axes=Axes.GLTF_Y_UP if fmt == "GLTF" else Axes.WORLD,
            extra={"format": fmt, "coordinates": coordinates, "scene_origin": [float(v) for v in origin],
                   "objects": [o.name for o in objs], "faces": int(sum(len(o.data.polygons) for o in objs)),
                   "scaled": _scaled(context)})
        meta = side.to_dict()
        written = []
        for name in sorted(os.listdir(tmp)):
            dst = os.path.join(folder, name)
            os.replace(os.path.join(tmp, name), dst)
            written.append(dst)
        meta["written"] = written
        return meta
    finally:
        for img, old in renamed:
            img.filepath_raw = old
        shutil.rmtree(tmp, ignore_errors=True)


def _scaled(context) -> bool:
    """Whether the model's lengths are metres: the block has a scale (control, GNSS or scale
    bars; False: the arbitrary unit of a free SfM network)."""
    from .scene_project import scene_counts
    return bool(scene_counts(context.scene)["scaled"]) if len(context.scene.pglab.images) else True


_FORMATS = [('OBJ', "OBJ", "Wavefront OBJ + MTL + texture images"),
            ('PLY', "PLY", "Stanford PLY (UVs, vertex colours; no texture reference)"),
            ('GLTF', "glTF (.glb)", "Binary glTF with embedded textures (Y-up, scene coordinates)")]
_COORDS = [('SCENE', "Scene", "Blender scene coordinates (world − scene origin; origin in the side-car)"),
           ('WORLD', "World", "Full world coordinates (float64 text; OBJ and PLY only)")]


def _export_props():
    return dict(
        filepath=StringProperty(name="File", subtype='FILE_PATH', default="//model"),
        format=EnumProperty(name="Format", items=_FORMATS, default='OBJ'),
        coordinates=EnumProperty(name="Coordinates", items=_COORDS, default='SCENE'),
        selected_only=BoolProperty(name="Selected Only", default=True),
        write_report=BoolProperty(name="Adjustment Report", description="Also write the adjustment report "
                            "(<name>_adjustment.json / .html) when the scene has a bundle result", default=True),
    )


PGLAB_PG_export = type("PGLAB_PG_export", (PropertyGroup,), {
    "__annotations__": _export_props(), "__doc__": "Settings of the Export section (scene.pglab_export)"})


class PGLAB_OT_export_model(Operator):
    """Export the selected mesh (with its texture) as OBJ, PLY or glTF, and the adjustment report"""

    bl_idname = "pglab.export_model"
    bl_label = "Export Model"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = dict(_export_props(), use_scene_settings=BoolProperty(
        name="Use Panel Settings", default=False, options={'SKIP_SAVE'}))

    def invoke(self, context, event):
        self.use_scene_settings = True
        return self.execute(context)

    def execute(self, context):
        o = {k: getattr(context.scene.pglab_export if self.use_scene_settings else self, k) for k in _export_props()}

        def work():
            objs = _selected_meshes(context, o["selected_only"])
            if not objs:
                raise UserError("select the mesh object(s) to export")
            meta = export_model(context, objs, o["filepath"], o["format"], o["coordinates"])
            msg = f"Exported {', '.join(meta['objects'])} as {meta['file']} ({meta['coordinates'].lower()} coordinates)"
            if o["write_report"]:
                base = os.path.splitext(output_path(o["filepath"]))[0]
                try:
                    rep = export_report(context, base)
                    msg += f"; report {', '.join(os.path.basename(p) for p in rep)}"
                except UserError as err:
                    msg += f"; no report ({err})"
            return msg

        return guarded(self, context, work)


class PGLAB_OT_export_report(Operator):
    """Write the adjustment report of the last bundle adjustment (JSON + HTML)"""

    bl_idname = "pglab.export_report"
    bl_label = "Export Report"
    bl_options = {'REGISTER'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', default="//report",
                             description="Base path: <base>_adjustment.json / .html are written")

    def execute(self, context):
        def work():
            written = export_report(context, os.path.splitext(output_path(self.filepath))[0])
            return "Wrote " + ", ".join(os.path.basename(p) for p in written)

        return guarded(self, context, work)
