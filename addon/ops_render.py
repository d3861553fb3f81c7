"""Ortho section: measurable orthographic renders at drawing scale (``pglab.render_ortho``).

An orthographic camera is put on a *plane frame* and the scene is rendered with Cycles; the
image is written as PNG and/or TIFF (GeoTIFF tags) with a world file and a JSON side-car.

Plane frame, window and world file
----------------------------------
The geometry is :mod:`engine.ortho.frames` (the table of the named planes TOP, FRONT, BACK,
RIGHT, LEFT and the THREE_POINTS / FACE rules are there): a right-handed frame ``(o, e1, e2, n)``
in **world** coordinates (float64, scene origin offset added back), ``e1`` = image right,
``e2`` = image up, ``n`` towards the viewer; the world file (``.pgw`` / ``.tfw``) holds the
plane coordinates **(a, b)** of the centre of the upper-left pixel (map coordinates for TOP).
This operator supplies the points: for THREE_POINTS three selected objects sorted by name
(normal flipped to face the PGLab cameras when there are any, else upwards), for FACE the active
face of the active mesh; the view limits are the selection's / visible meshes' vertices or a box.
The JSON side-car (``<name>.json``, :func:`engine.ortho.frames.ortho_metadata`) holds the full
frame, gsd, size, the corners in 3D and the pixel → world formula
``X = o + a·e1 + b·e2`` with ``a = a_ul + (col + ½)·gsd``, ``b = b_ul − (row + ½)·gsd``.
The TIFF carries the same numbers as GeoTIFF tags (pixel scale + tie point, no CRS).

Resolution: ``gsd`` directly, or from a drawing scale and printer resolution,
``gsd = 0.0254 m · scale / dpi`` (1:50 at 300 dpi → 4.233 mm).  With ``snap`` the upper-left
corner is moved outwards to a multiple of the gsd so that renders of neighbouring areas share
one pixel grid (:meth:`engine.ortho.orthophoto.OrthoGrid.covering`).
"""
from __future__ import annotations

import json
import os
import tempfile

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty, StringProperty
from bpy.types import Operator, PropertyGroup

from . import scene_origin
from .engine.errors import Cancelled
from .engine.ortho.frames import (PlaneFrame, PlaneKind, RenderWindow, ortho_camera, ortho_metadata, plane_frame,
                                  view_window)
from .engine.ortho.orthophoto import gsd_from_scale
from .guard import UserError
from .jobs import JobOperator
from .ops_inspect import output_path, tagged_collection, world_vertices

__all__ = ["gsd_from_scale", "OrthoRender", "RenderJob", "PGLAB_OT_render_ortho", "PGLAB_PG_ortho",
           "ORTHO_COLLECTION", "metadata_path", "render_objects", "is_helper", "HELPER_KEYS"]

ORTHO_COLLECTION = "PGLab Ortho"


def metadata_path(base: str) -> str:
    """The JSON side-car of the render ``base`` (the output path without extension): ``<base>.json``."""
    return base + ".json"


# =============================================================================== Blender side
def _world_vertices(context, objs):
    """World coordinates (float64, origin added) of the vertices / bounding boxes of ``objs``."""
    import numpy as np
    origin = scene_origin.get_origin(context.scene)
    depsgraph = context.evaluated_depsgraph_get()
    out = []
    for obj in objs:
        if obj.type == 'MESH':
            ev = obj.evaluated_get(depsgraph)
            try:
                out.append(world_vertices(obj, origin, ev.to_mesh()))
            finally:
                ev.to_mesh_clear()
            continue
        M = np.array(obj.matrix_world, dtype=float)
        P = np.zeros((1, 3)) if obj.type in ('EMPTY', 'CAMERA', 'LIGHT') else \
            np.array([list(c) for c in obj.bound_box], dtype=float)
        out.append(P @ M[:3, :3].T + M[:3, 3] + origin)
    return np.vstack(out) if out else np.zeros((0, 3))


def _camera_centre(context):
    import numpy as np
    origin = scene_origin.get_origin(context.scene)
    C = [np.array(o.matrix_world.translation, float) for o in context.scene.objects
         if o.type == 'CAMERA' and o.get("pglab_image") is not None]
    return np.mean(C, axis=0) + origin if C else None


class _Saved:
    """Remember attributes of Blender structs and put them back (scene left unchanged)."""

    def __init__(self):
        self.items = []

    def set(self, struct, attr, value):
        self.items.append((struct, attr, getattr(struct, attr)))
        setattr(struct, attr, value)

    def restore(self):
        for struct, attr, value in reversed(self.items):
            try:
                setattr(struct, attr, value)
            except (AttributeError, TypeError, ReferenceError):
                pass
        self.items.clear()


#: object types that can appear in a render (cameras, empties, lights never do)
_RENDERABLE = {'MESH', 'CURVE', 'CURVES', 'SURFACE', 'META', 'FONT', 'POINTCLOUD', 'VOLUME', 'GREASEPENCIL',
               'GPENCIL'}
#: custom keys of the add-on's helpers: never in an ortho (Inspect drawings, image planes)
HELPER_KEYS = ("pglab_inspect", "pglab_plane")


def is_helper(obj) -> bool:
    """An object the add-on draws to inspect the block (rays, residuals, ellipsoids, sparse cloud,
    image planes, point empties, camera frusta): never rendered into an ortho."""
    return any(obj.get(k) is not None for k in HELPER_KEYS + ("pglab_point", "pglab_image"))


def render_objects(context, which: str) -> list:
    """The objects an ortho renders: ``MODEL`` the PGLab model meshes (Surface section) when there
    are any, else every visible mesh; ``SELECTED`` the selected objects; ``VISIBLE`` every
    visible object — helpers (:func:`is_helper`) never."""
    scene = context.scene
    if which == 'SELECTED':
        objs = list(getattr(context, "selected_objects", None) or [])
    else:
        objs = [o for o in scene.objects if o.visible_get()]
        if which == 'MODEL':
            model = [o for o in objs if o.get("pglab_surface") == "mesh"]
            objs = model or [o for o in objs if o.type == 'MESH']
    return [o for o in objs if o.type in _RENDERABLE and not is_helper(o)]


def _setup_render(scene, cam_obj, width, height, samples, transparent, shown=None):
    saved = _Saved()
    if shown is not None:  # only these objects render
        keep = {o.name for o in shown}
        for obj in scene.objects:
            if obj.type in _RENDERABLE and obj.name not in keep and not obj.hide_render:
                saved.set(obj, "hide_render", True)
    r = scene.render
    saved.set(scene, "camera", cam_obj)
    saved.set(r, "engine", 'CYCLES')
    saved.set(r, "resolution_x", int(width))
    saved.set(r, "resolution_y", int(height))
    saved.set(r, "resolution_percentage", 100)
    saved.set(r, "pixel_aspect_x", 1.0)
    saved.set(r, "pixel_aspect_y", 1.0)
    saved.set(r, "use_border", False)
    saved.set(r, "film_transparent", bool(transparent))
    saved.set(r, "use_compositing", False)
    saved.set(r, "use_sequencer", False)
    saved.set(scene.cycles, "device", 'CPU')
    saved.set(scene.cycles, "samples", int(samples))
    saved.set(scene.cycles, "use_denoising", False)
    saved.set(scene.cycles, "use_adaptive_sampling", False)
    saved.set(scene.cycles, "pixel_filter_type", 'BOX')
    saved.set(scene.cycles, "filter_width", 1.0)
    saved.set(scene.view_settings, "view_transform", 'Standard')
    saved.set(scene.view_settings, "look", 'None')
    saved.set(scene.view_settings, "exposure", 0.0)
    saved.set(scene.view_settings, "gamma", 1.0)
    s = r.image_settings
    saved.set(s, "file_format", 'PNG')
    saved.set(s, "color_mode", 'RGBA')
    saved.set(s, "color_depth", '8')
    saved.set(s, "compression", 15)
    return saved


def _make_camera(context, frame: PlaneFrame, window: RenderWindow):
    """A new (unlinked) orthographic camera object on ``frame`` framing ``window``
    (:func:`engine.ortho.frames.ortho_camera`)."""
    import numpy as np
    from mathutils import Matrix
    cam = ortho_camera(frame, window)
    data = bpy.data.cameras.new(f"Ortho {frame.name}")
    data.type = 'ORTHO'
    data.sensor_fit = 'AUTO'
    data.ortho_scale = cam.ortho_scale
    data.shift_x = data.shift_y = 0.0
    data.clip_start = cam.clip_start
    data.clip_end = cam.clip_end
    obj = bpy.data.objects.new(f"Ortho {frame.name}", data)
    M = np.eye(4)
    M[:3, :3] = cam.world_from_camera
    M[:3, 3] = cam.location - scene_origin.get_origin(context.scene)
    obj.matrix_world = Matrix([[float(v) for v in row] for row in M])
    return obj


class OrthoRender:
    """One ortho render: :meth:`begin` (camera + render settings), Blender renders,
    :meth:`write` (files), :meth:`end` (settings restored; camera kept or removed).

    Split so that the operator can render synchronously (scripts, background mode) or as a
    :class:`RenderJob` with Blender's progress bar and Esc (``render.render('INVOKE_DEFAULT')``).
    """

    def __init__(self, context, frame: PlaneFrame, window: RenderWindow, gsd: float, filepath: str, formats,
                 samples: int = 4, transparent: bool = True, keep_camera: bool = True, shown=None):
        self.scene = context.scene
        self.shown = shown
        self.context = context
        self.frame, self.window, self.gsd = frame, window, float(gsd)
        if not filepath or filepath.rstrip().endswith(("/", os.sep)):
            raise UserError("give an output file path for the ortho (e.g. //ortho/front)")
        path = output_path(filepath)
        base, ext = os.path.splitext(path)
        self.base = base if ext.lower() in (".png", ".tif", ".tiff", ".json") else path
        self.formats = set(formats) or {"PNG"}
        self.samples, self.transparent, self.keep_camera = int(samples), bool(transparent), bool(keep_camera)
        self.meta = ortho_metadata(frame, window, scene_origin.get_origin(self.scene))
        self.cam = None
        self.temp_world = None
        self.saved = None

    def begin(self):
        scene = self.scene
        self.cam = _make_camera(self.context, self.frame, self.window)
        scene.collection.objects.link(self.cam)
        try:
            if scene.world is None:  # uniform white light, removed afterwards
                w = self.temp_world = bpy.data.worlds.new("PGLab Ortho Light")
                w.color = (1.0, 1.0, 1.0)
                if w.node_tree is not None:  # Blender 5: worlds come with a node tree
                    for node in w.node_tree.nodes:
                        if node.type == 'BACKGROUND':
                            node.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
                            node.inputs["Strength"].default_value = 1.0
            self.saved = _setup_render(scene, self.cam, self.window.width, self.window.height,
                                       self.samples, self.transparent, self.shown)
            if self.temp_world is not None:
                self.saved.set(scene, "world", self.temp_world)
        except Exception:
            self.end(ok=False)
            raise

    def write(self) -> dict:
        """Save the Render Result as the requested files (atomically); returns the metadata."""
        import io
        import numpy as np
        from PIL import Image as PILImage
        from .engine.io.atomic import write_files_atomically
        from .engine.io.raster import world_file_text, write_geotiff
        img = bpy.data.images.get("Render Result")
        if img is None:
            raise UserError("Cycles produced no image")
        with tempfile.TemporaryDirectory(prefix="pglab_ortho_") as tmp:
            png_tmp = os.path.join(tmp, "render.png")
            img.save_render(png_tmp, scene=self.scene)
            with open(png_tmp, "rb") as fh:
                png_bytes = fh.read()
        arr = np.asarray(PILImage.open(io.BytesIO(png_bytes)))
        W, H = self.window.width, self.window.height
        if arr.shape[:2] != (H, W):
            raise UserError(f"render size {arr.shape[1]} × {arr.shape[0]} differs from the requested {W} × {H}")
        base, meta, gsd = self.base, self.meta, self.gsd
        x_min, y_max = self.window.a_ul, self.window.b_ul
        files = {}
        if "PNG" in self.formats:
            files[base + ".png"] = png_bytes
            files[base + ".pgw"] = world_file_text(x_min, y_max, gsd, gsd)
        meta["files"] = sorted(os.path.basename(p) for p in files)
        if "TIFF" in self.formats:
            meta["files"] += [os.path.basename(base + ".tif"), os.path.basename(base + ".tfw")]
        meta["files"].append(os.path.basename(metadata_path(base)))
        meta["camera"] = self.cam.name if self.keep_camera else None
        if self.shown is not None:
            meta["objects"] = sorted(o.name for o in self.shown)
        from .ops_export import _scaled
        meta["scaled"] = _scaled(self.context)  # False: lengths in the unit of a free SfM network
        meta["samples"] = self.samples
        files[metadata_path(base)] = json.dumps(meta, indent=2) + "\n"
        written = []
        try:
            if "TIFF" in self.formats:
                written += write_geotiff(base + ".tif", arr, x_min, y_max, gsd, gsd, world_file=True, prj=False)
            written += write_files_atomically(files)
        except Exception:
            for p in written:
                if os.path.exists(p):
                    os.remove(p)
            raise
        meta["written"] = written
        return meta

    def end(self, ok: bool) -> None:
        """Restore the render settings; keep (ok and keep_camera) or remove the camera."""
        if self.saved is not None:
            self.saved.restore()
            self.saved = None
        if self.temp_world is not None:
            bpy.data.worlds.remove(self.temp_world)
            self.temp_world = None
        cam, self.cam = self.cam, None
        if cam is None:
            return
        if ok and self.keep_camera:
            self.scene.collection.objects.unlink(cam)
            tagged_collection(self.scene, ORTHO_COLLECTION, "ortho").objects.link(cam)
            cam["pglab_ortho"] = json.dumps({k: self.meta[k] for k in (
                "plane", "frame", "gsd_m", "width_px", "height_px", "upper_left_ab", "world_file")})
        else:
            data = cam.data
            bpy.data.objects.remove(cam, do_unlink=True)
            if data is not None and data.users == 0:
                bpy.data.cameras.remove(data)


class RenderJob:
    """Blender's own render job (``render.render('INVOKE_DEFAULT')``) as a job of :mod:`addon.jobs`.

    Blender renders on its side (its progress bar, Esc in its render window); the job is done
    when the ``render_complete`` or ``render_cancel`` handler fires.  A cancelled render (or
    Esc in the operator) gives ``Cancelled`` from :meth:`result`.
    """

    def __init__(self):
        self.done = False
        self.cancelled = False
        self._handlers = ((bpy.app.handlers.render_complete, self._on_complete),
                          (bpy.app.handlers.render_cancel, self._on_cancel))

    def _on_complete(self, *_args):
        self.done = True

    def _on_cancel(self, *_args):
        self.cancelled = self.done = True

    def start(self) -> "RenderJob":
        for handlers, fn in self._handlers:
            handlers.append(fn)
        try:
            res = bpy.ops.render.render('INVOKE_DEFAULT', write_still=False)
        except BaseException:
            self.close()
            raise
        if 'RUNNING_MODAL' not in res:
            self.close()
            raise UserError("the render could not start")
        return self

    def state(self) -> tuple[float, str]:
        return 0.0, "rendering"

    def cancel(self) -> None:
        self.cancelled = True

    def close(self) -> None:
        """Remove the render handlers."""
        for handlers, fn in self._handlers:
            if fn in handlers:
                handlers.remove(fn)

    def result(self):
        self.close()
        if self.cancelled:
            raise Cancelled("render cancelled")
        return None


# =============================================================================== settings
#: the panel's text of the engine's planes (:class:`engine.ortho.frames.PlaneKind`)
_PLANE_TEXT = {
    PlaneKind.TOP: ("Top", "Horizontal plane seen from above (a = X, b = Y: a north-up map)"),
    PlaneKind.FRONT: ("Front", "Vertical XZ plane seen from −Y (a = X, b = Z)"),
    PlaneKind.BACK: ("Back", "Vertical XZ plane seen from +Y (a = −X, b = Z)"),
    PlaneKind.RIGHT: ("Right", "Vertical YZ plane seen from +X (a = Y, b = Z)"),
    PlaneKind.LEFT: ("Left", "Vertical YZ plane seen from −X (a = −Y, b = Z)"),
    PlaneKind.THREE_POINTS: ("Points", "Plane through three selected objects (sorted by name), or fitted to "
                                       "more of them, or to the points of 'Plane Points'"),
    PlaneKind.FACE: ("Active Face", "Plane of the active face of the active mesh object"),
}
#: the plane items: every engine plane, in the engine's order (a new one gets its name as text)
_PLANES = [(k.value, *_PLANE_TEXT.get(k, (k.value.replace("_", " ").title(), ""))) for k in PlaneKind]
_LIMITS = [
    ('SELECTION', "Selection", "Bounding box of the selected objects (mesh vertices)"),
    ('VISIBLE', "Visible Meshes", "All visible mesh objects of the scene"),
    ('BOX', "Box", "A box given in Blender scene coordinates (world − scene origin)"),
]


_OBJECTS = [
    ('MODEL', "Model", "The PGLab model meshes (else every visible mesh); Inspect drawings never"),
    ('SELECTED', "Selected", "Only the selected objects"),
    ('VISIBLE', "Visible", "Every visible object except the add-on's drawings (rays, ellipsoids, …)"),
]


def _settings_props():
    return dict(
        plane=EnumProperty(name="Plane", items=_PLANES, default=PlaneKind.TOP.value),
        resolution_mode=EnumProperty(name="Resolution", items=[
            ('GSD', "GSD", "Ground sampling distance in metres per pixel"),
            ('SCALE', "Scale + dpi", "Drawing scale 1:N printed at the given dpi: gsd = 0.0254·N/dpi")],
            default='GSD'),
        gsd=FloatProperty(name="GSD", description="Pixel size on the plane", default=0.005, min=1e-6,
                          precision=5, unit='LENGTH'),
        scale=FloatProperty(name="Scale 1:", default=50.0, min=1.0),
        dpi=FloatProperty(name="dpi", default=300.0, min=1.0),
        plane_points=StringProperty(name="Plane Points", default="", description=(
            "Points plane: comma-separated point ids (3: the plane through them, more: the fitted plane); "
            "empty: the selected objects")),
        objects=EnumProperty(name="Render", items=_OBJECTS, default='MODEL'),
        limits=EnumProperty(name="Limits", items=_LIMITS, default='SELECTION'),
        box_min=FloatVectorProperty(name="Box Min", size=3, default=(-1.0, -1.0, -1.0), unit='LENGTH'),
        box_max=FloatVectorProperty(name="Box Max", size=3, default=(1.0, 1.0, 1.0), unit='LENGTH'),
        margin=FloatProperty(name="Margin", default=0.0, min=0.0, unit='LENGTH'),
        snap=BoolProperty(name="Snap to Grid", description="Upper-left corner on a multiple of the gsd",
                          default=True),
        samples=IntProperty(name="Samples", description="Cycles samples (CPU)", default=16, min=1, max=4096),
        transparent=BoolProperty(name="Transparent Background", default=True),
        png=BoolProperty(name="PNG", default=True),
        tiff=BoolProperty(name="TIFF", default=False),
        keep_camera=BoolProperty(name="Keep Camera", description="Keep the ortho camera in the scene",
                                 default=True),
        filepath=StringProperty(name="Output", description="Output path without extension",
                                default="//ortho", subtype='FILE_PATH'),
    )


PGLAB_PG_ortho = type("PGLAB_PG_ortho", (PropertyGroup,), {
    "__annotations__": _settings_props(),
    "__doc__": "Settings of the Ortho section (scene.pglab_ortho)"})


def _typed(v) -> float:
    """The decimal value a user typed into a float32 property (shortest float32 repr)."""
    import numpy as np
    return float(str(np.float32(v)))


class PGLAB_OT_render_ortho(JobOperator, Operator):
    """Render an orthographic view on a plane at a given GSD or drawing scale with Cycles and
    write it as PNG/TIFF with a world file and a JSON side-car (plane frame)"""

    bl_idname = "pglab.render_ortho"
    bl_label = "Render Ortho"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = dict(_settings_props(), use_scene_settings=BoolProperty(
        name="Use Panel Settings", description="Take the settings from the Ortho panel (scene.pglab_ortho)",
        default=False, options={'SKIP_SAVE'}))

    #: the render settings and the camera belong to the job: a failure restores the state before it
    snapshot_at_start = True
    _ortho = None

    def invoke(self, context, event):
        """From the panel: a render job with Blender's progress bar; Esc cancels it."""
        self.use_scene_settings = True
        return JobOperator.invoke(self, context, event)

    def prepare(self, context):
        self._ortho = ortho = self._make_job(context, self._opts(context))

        def work(progress):  # the synchronous path runs on the main thread
            ortho.begin()
            bpy.ops.render.render(write_still=False)
        return work

    def start_job(self, context, work):
        self._ortho.begin()
        return RenderJob().start()

    def finish(self, context, _payload):
        meta = self._ortho.write()
        self._ortho.end(ok=True)
        return (f"Ortho {meta['plane']}: {meta['width_px']} × {meta['height_px']} px at "
                f"{meta['gsd_m'] * 1000:.3f} mm → {', '.join(meta['files'])}")

    def abort(self, context):
        if self._ortho is not None:
            self._ortho.end(ok=False)

    def _opts(self, context):
        src = context.scene.pglab_ortho if self.use_scene_settings else self
        o = {k: getattr(src, k) for k in _settings_props()}
        # Blender float properties are float32: 0.005 comes back as 0.0049999999; take the
        # shortest decimal that round-trips in float32 (what the user typed)
        for k in ("gsd", "scale", "dpi", "margin"):
            o[k] = _typed(o[k])
        for k in ("box_min", "box_max"):
            o[k] = [_typed(v) for v in o[k]]
        return o

    def _make_job(self, context, o) -> "OrthoRender":
        import numpy as np
        scene = context.scene
        context.view_layer.update()  # matrix_world of objects moved by a script
        origin = scene_origin.get_origin(scene)
        gsd = o["gsd"] if o["resolution_mode"] == 'GSD' else gsd_from_scale(o["scale"], o["dpi"])
        selected = [ob for ob in context.selected_objects] if hasattr(context, "selected_objects") else []
        plane = o["plane"]
        if plane == PlaneKind.THREE_POINTS and o["plane_points"].strip():
            from .engine.workflows.ortho import plane_from_points
            from .scene_project import project_from_scene
            ids = [t.strip() for t in o["plane_points"].split(",") if t.strip()]
            frame = PlaneFrame(str(plane), plane_from_points(project_from_scene(scene), ids,
                                                             toward=_camera_centre(context)))
        elif plane == PlaneKind.THREE_POINTS:
            objs = sorted(selected, key=lambda ob: ob.name)
            P = np.array([np.array(ob.matrix_world.translation, float) for ob in objs]) + origin \
                if objs else np.zeros((0, 3))
            if len(P) > 3:  # the least-squares plane of the selected points (engine: OrthoPlane.fit)
                from .engine.ortho.orthophoto import OrthoPlane
                towards = _camera_centre(context)
                if towards is None:
                    towards = P.mean(axis=0) + np.array([0.0, 0.0, 1e3])
                frame = PlaneFrame(str(plane), OrthoPlane.fit(P, toward=towards))
            else:
                frame = plane_frame(plane, points=P, towards=_camera_centre(context))
        elif plane == PlaneKind.FACE:
            ob = context.active_object
            if ob is None or ob.type != 'MESH':
                raise UserError("make a mesh object active (with an active face) for the FACE plane")
            if ob.mode == 'EDIT':
                ob.update_from_editmode()
            me = ob.data
            idx = me.polygons.active
            if idx < 0 or idx >= len(me.polygons):
                raise UserError(f"{ob.name} has no active face")
            poly = me.polygons[idx]
            M = np.array(ob.matrix_world, float)
            normal = np.linalg.inv(M[:3, :3]).T @ np.array(poly.normal, float)
            centre = M[:3, :3] @ np.array(poly.center, float) + M[:3, 3] + origin
            frame = plane_frame(plane, normal=normal, centre=centre)
        else:
            frame = plane_frame(plane)
        if o["limits"] == 'BOX':
            lo = np.minimum(o["box_min"], o["box_max"])
            hi = np.maximum(o["box_min"], o["box_max"])
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                               float) + origin
        else:
            if o["limits"] == 'SELECTION':
                objs = [ob for ob in selected if ob.type == 'MESH'] or selected
                if not objs:
                    raise UserError("select the objects to render (view limits = selection)")
            else:
                objs = [ob for ob in scene.objects if ob.type == 'MESH' and ob.visible_get() and not is_helper(ob)]
                if not objs:
                    raise UserError("no visible mesh object to render")
            corners = _world_vertices(context, objs)
        window = view_window(frame, corners, gsd, margin=o["margin"], snap=o["snap"])
        formats = {f for f, on in (("PNG", o["png"]), ("TIFF", o["tiff"])) if on}
        if not formats:
            raise UserError("choose PNG and/or TIFF output")
        shown = render_objects(context, o["objects"])
        if not shown:
            raise UserError({'MODEL': "no model to render: build a mesh (5 Surface) or choose Render Visible",
                             'SELECTED': "select the objects to render (Render: Selected)",
                             'VISIBLE': "no visible object to render"}[o["objects"]])
        return OrthoRender(context, frame, window, gsd, o["filepath"], formats, samples=o["samples"],
                           transparent=o["transparent"], keep_camera=o["keep_camera"], shown=shown)
