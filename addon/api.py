"""Scripting API of Photogrammetry Lab: thin functions over the ``pglab.*`` operators.

Everything here calls the same operators as the sidebar panel (``bpy.ops.pglab.*``; one
function per operator), so a script, ``blender --background --python script.py`` and plain
``python`` with the pip ``bpy`` module behave exactly like the UI.  The operators run
synchronously (``EXEC``: long ones return when done).  A failing operator raises
:class:`OperatorError` with the operator's report text (the engine's ``file:line: field:
problem`` for bad files) and leaves the scene unchanged; a cancelled one raises it too.

Example (see ``blend_samples/headless_pipeline.py`` for the full pipeline)::

    import addon.api as pglab          # or <extension package>.api
    pglab.new_scene()
    pglab.import_project("blend_samples/tombstone_targets")
    pglab.orient("resection"); pglab.orient("bundle", snoop=True)
    mesh = pglab.build_mesh(target_faces=50000)
    pglab.uv_unwrap(mesh, texture_size=4096); pglab.texture(mesh, texture_size=4096)
    meta = pglab.render_ortho("out/front", plane="FRONT", scale=50, dpi=300, objects=[mesh])
    pglab.export_model("out/model.obj", objects=[mesh], coordinates="WORLD")
    pglab.save("out/project.blend")

Lengths in metres, angles in degrees (UI convention); coordinates passed to / returned by
these functions are *world* coordinates unless a name says ``blender``.
"""
from __future__ import annotations

import json
import os

import bpy

__all__ = ["OperatorError", "enable", "new_scene", "call", "import_project", "export_project", "clear",
           "import_images", "pack_photos", "preview_mask", "import_control_points", "import_observations", "edit_camera", "measure_point",
           "add_scale_bar", "remove_scale_bar", "orient", "set_local_frame", "undo_local_frame",
           "measure_distance", "remove_measurement",
           "show_rays", "show_residuals", "show_ellipsoids", "show_sparse_cloud", "clear_inspect", "build_mesh",
           "uv_unwrap", "texture", "render_ortho", "section", "render_development", "export_model", "export_report",
           "save", "open", "result", "scene_origin", "mesh_objects", "select"]

_PACKAGE = __package__ or "addon"


class OperatorError(RuntimeError):
    """An operator reported an error or was cancelled (the message is the operator's report)."""


# =============================================================================== plumbing
def enable() -> None:
    """Enable the add-on in the running Blender / bpy module (no-op when it is enabled)."""
    if hasattr(bpy.types, "PGLAB_OT_import_project") and hasattr(bpy.types.Scene, "pglab"):
        return
    import addon_utils
    mod = addon_utils.enable(_PACKAGE, default_set=True)
    if mod is None:
        raise OperatorError(f"could not enable the add-on {_PACKAGE!r}")


def new_scene() -> None:
    """An empty factory-fresh file with the add-on enabled (preferences are never saved)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.use_preferences_save = False
    enable()


def call(idname: str, **props) -> set:
    """Run ``bpy.ops.<idname>(**props)``; raise :class:`OperatorError` unless it FINISHED."""
    mod, _, name = idname.partition(".")
    op = getattr(getattr(bpy.ops, mod), name)
    try:
        res = op(**props)
    except RuntimeError as err:  # operator reports of type ERROR
        msg = str(err).strip()
        if msg.startswith("Error: "):
            msg = msg[len("Error: "):]
        raise OperatorError(msg) from None
    if 'FINISHED' not in res:
        status = bpy.context.scene.pglab.status if hasattr(bpy.context.scene, "pglab") else ""
        raise OperatorError(f"{idname} was cancelled" + (f": {status}" if status else ""))
    return res


def select(objects) -> None:
    """Select exactly ``objects`` (the first becomes active)."""
    objs = [o for o in (objects or ()) if o is not None]
    vl = bpy.context.view_layer
    for o in vl.objects:
        if o.select_get():
            o.select_set(False)
    for o in objs:
        o.select_set(True)
    if objs:
        vl.objects.active = objs[0]


def mesh_objects(kind: str = "mesh") -> list:
    """Objects made by the Surface section (``kind`` "mesh" or "dense_cloud")."""
    return [o for o in bpy.data.objects if o.get("pglab_surface") == kind]


def result() -> dict | None:
    """The scene's last bundle result (``engine.adjustment.bundle.BundleResult.to_dict()``) or None."""
    from .ops_inspect import stored_result
    return stored_result(bpy.context.scene)


def scene_origin():
    """The float64 scene origin offset ``(3,)`` (Blender = world − origin)."""
    from . import scene_origin as so
    return so.get_origin(bpy.context.scene)


# =============================================================================== import / orient
def import_project(path, image_dir: str | None = None) -> None:
    """Import a project folder (or COLMAP text model); photos in ``PROJECT/images`` by default."""
    props = {"directory": os.path.abspath(os.fspath(path))}
    if image_dir:
        props["image_dir"] = os.path.abspath(os.fspath(image_dir))
    call("pglab.import_project", **props)


def export_project(directory, format: str = "project") -> None:  # noqa: A002 — the operator's name
    """Write the scene's project as a project folder (``format="project"``) or a COLMAP text model."""
    call("pglab.export_project", directory=os.path.abspath(os.fspath(directory)), format=format)


def clear(reset_origin: bool = False, keep_data: bool = False) -> None:
    """Remove the project from the scene (objects, and the project data unless ``keep_data``)."""
    call("pglab.clear", reset_origin=reset_origin, keep_data=keep_data)


def import_images(directory, **props) -> None:
    call("pglab.import_images", directory=os.path.abspath(os.fspath(directory)), **props)


def pack_photos() -> None:
    """Pack the project's photos into the .blend (:mod:`addon.photo_links`)."""
    call("pglab.pack_photos")


def preview_mask(image: str = ""):
    """Show the mask of a photo (default the active one) in the scene's mask mode
    (``scene.pglab.settings.mask_mode``) as an image datablock; returns that ``bpy.types.Image``."""
    call("pglab.preview_mask", image=image)
    iid = image or bpy.context.scene.pglab.images[bpy.context.scene.pglab.active_image_index].name
    return next(i for i in bpy.data.images if i.get("pglab_mask") == iid)


def import_control_points(filepath, **props) -> None:
    call("pglab.import_control_points", filepath=os.path.abspath(os.fspath(filepath)), **props)


def import_observations(filepath, **props) -> None:
    call("pglab.import_observations", filepath=os.path.abspath(os.fspath(filepath)), **props)


def edit_camera(camera: str = "", **values) -> dict:
    """Set values of a camera's interior orientation (``pglab.edit_camera``): ``f_px``, or
    ``focal_mm`` with ``sensor_width_mm``; ``cx``, ``cy`` (px); ``k1 k2 k3 p1 p2``; and
    ``calibrate="f,k1"`` (what the bundle estimates for it).  Only the values given change.
    Returns the camera ``{"id", "width", "height", "f", "cx", "cy", "k1", …}``."""
    if "focal_mm" in values:
        values.setdefault("focal_unit", "MM")
    call("pglab.edit_camera", camera=camera, **values)
    from .scene_project import project_from_scene
    cams = project_from_scene(bpy.context.scene).cameras
    return cams[camera].to_dict() if camera else next(iter(cams.values())).to_dict()


def add_scale_bar(point_a: str = "", point_b: str = "", distance: float = 1.0, sigma: float = 0.001) -> None:
    """A known distance [m] ± σ between two points (``pglab.add_scale_bar``; empty ids: the two
    selected point empties); the bundle uses it for the scale."""
    call("pglab.add_scale_bar", point_a=point_a, point_b=point_b, distance=float(distance), sigma=float(sigma))


def remove_scale_bar(index: int = -1) -> None:
    call("pglab.remove_scale_bar", index=int(index))


def measure_distance(point_a: str = "", point_b: str = "") -> dict:
    """Distance between two adjusted points with its σ (``pglab.measure_distance``); returns the
    new measurement ``{"points", "distance", "sigma", "scaled"}`` (m; ``scaled`` False: the block has
    no scale, the length is in the arbitrary SfM unit)."""
    from .properties import decode_floats
    call("pglab.measure_distance", point_a=point_a, point_b=point_b)
    m = bpy.context.scene.pglab.measurements[-1]
    s = decode_floats(m.sigma_repr, 1)
    return {"points": (m.point1, m.point2), "distance": float(decode_floats(m.distance_repr, 1)[0]),
            "sigma": None if s is None else float(s[0]), "scaled": bool(m.scaled)}


def remove_measurement(index: int = -1) -> None:
    call("pglab.remove_measurement", index=int(index))


def set_local_frame(origin: str, x_point: str, plane_point: str = "", mode: str = "points", **props):
    """Put the scene's project and objects into a local frame (``pglab.set_local_frame``): mode
    ``points`` (origin, +X point, XY-plane point), ``vertical_edge`` (``edge_bottom``, ``edge_top``
    give +Z) or ``camera_up`` (+Z the photos' mean up); returns the applied 4 × 4
    ``local_from_world`` (world coordinates)."""
    import numpy as np
    call("pglab.set_local_frame", mode=mode, origin=origin, x_point=x_point, plane_point=plane_point, **props)
    from .ops_frame import applied_frames
    return np.array([[float(v) for v in row] for row in applied_frames(bpy.context.scene)[-1]["matrix"]])


def undo_local_frame() -> None:
    call("pglab.undo_local_frame")


def measure_point(image: str, u: float, v: float, point: str = "", **props) -> dict:
    """Measure ``point`` (default: a new id) at pixel ``(u, v)`` (u right, v down) of photo
    ``image`` and predict it in the other oriented photos (``pglab.measure_point``); returns the
    predictions ``{"point", "image", "rows"}``."""
    from .ops_measure import PREDICTIONS_KEY
    call("pglab.measure_point", image=image, u=float(u), v=float(v), point=point, **props)
    return json.loads(bpy.context.scene.pglab.get(PREDICTIONS_KEY, "{}"))


def orient(method: str = "bundle", **props) -> dict:
    """Run ``pglab.orient`` (method resection | dlt | stepwise | sfm | bundle, options as the
    operator's properties, e.g. ``snoop=True, self_calibrate="f,k1,k2"``) synchronously; returns
    the stored bundle result (or the scene's normalised result summary for other methods)."""
    call("pglab.orient", method=method, **props)
    res = result()
    if res is not None:
        return res
    r = bpy.context.scene.pglab.result
    return {"method": r.method, "sigma0": r.sigma0 if r.has_sigma0 else None}


# =============================================================================== inspect
def show_rays(**props) -> None:
    call("pglab.show_rays", **props)


def show_residuals(**props) -> None:
    call("pglab.show_residuals", **props)


def show_ellipsoids(**props) -> None:
    call("pglab.show_ellipsoids", **props)


def show_sparse_cloud(**props) -> None:
    call("pglab.show_sparse_cloud", **props)


def clear_inspect() -> None:
    """Remove everything the Inspect section drew."""
    call("pglab.clear_inspect")


# =============================================================================== surface
def _sized(props, **sizes):
    """``props`` plus the sizes that are given (None: the operator's default, the engine's profile)."""
    return {**props, **{k: int(v) for k, v in sizes.items() if v is not None}}


def build_mesh(target_faces: int | None = None, **props):
    """Dense cloud → mesh (synchronously); returns the new mesh object.

    Settings not given take the operator's defaults: the engine's ``standard`` profile
    (engine.workflows.surface.PROFILES), the same as the CLI's."""
    call("pglab.build_mesh", **_sized(props, target_faces=target_faces))
    objs = mesh_objects("mesh")
    return objs[0] if objs else None


def _active(obj):
    if obj is None:
        objs = mesh_objects("mesh")
        if len(objs) != 1:
            raise OperatorError("pass the mesh object (no single PGLab mesh in the scene)")
        obj = objs[0]
    select([obj])
    return obj


def uv_unwrap(obj=None, texture_size: int | None = None, **props):
    """UV atlas of ``obj`` (default: the PGLab mesh); returns the object (size: as build_mesh)."""
    obj = _active(obj)
    call("pglab.uv_unwrap", **_sized(props, texture_size=texture_size))
    return obj


def texture(obj=None, texture_size: int | None = None, **props):
    """Bake the texture of ``obj`` from the photos (UV atlas first if it has none)."""
    obj = _active(obj)
    if obj.data.uv_layers.active is None:
        call("pglab.uv_unwrap", **_sized({}, texture_size=texture_size))
    call("pglab.texture", **_sized(props, texture_size=texture_size))
    return obj


# =============================================================================== ortho / export
def render_ortho(filepath, plane: str = "TOP", gsd: float | None = None, scale: float | None = None,
                 dpi: float = 300.0, objects=None, png: bool = True, tiff: bool = False, **props) -> dict:
    """Render an ortho of ``objects`` (only they are rendered; default: the model meshes, view
    limits the current selection) and return its metadata (the JSON side-car: plane frame,
    world file numbers, size).  Give ``gsd`` (m) or ``scale`` (1:scale at ``dpi``)."""
    if objects is not None:
        select(objects)
        props.setdefault("objects", 'SELECTED')
    if scale is not None:
        props.update(resolution_mode='SCALE', scale=float(scale), dpi=float(dpi))
    else:
        props.update(resolution_mode='GSD', gsd=float(gsd if gsd is not None else 0.005))
    base = os.path.splitext(os.path.abspath(os.fspath(filepath)))[0]
    call("pglab.render_ortho", filepath=base, plane=plane, png=png, tiff=tiff, **props)
    from .ops_render import metadata_path
    with _open(metadata_path(base)) as fh:
        return json.load(fh)


def _mesh_name(obj) -> str:
    return "" if obj is None else (obj if isinstance(obj, str) else obj.name)


def _section_result(tag_key: str) -> dict:
    """The JSON tag of the newest object carrying ``tag_key`` (the one the operator just made)."""
    objs = [o for o in bpy.data.objects if o.get(tag_key) is not None]
    obj = max(objs, key=lambda o: o.session_uid)  # session uids grow: the newest
    return {**json.loads(obj[tag_key]), "object": obj}


def section(obj=None, plane: str = "horizontal", height: float = 0.0, point_a: str = "", point_b: str = "",
            scale: float = 50, out="//section", formats: str = "dxf,svg", overwrite: bool = False) -> dict:
    """Cut the mesh ``obj`` (default: the active mesh, else the PGLab model) by a plane
    (``pglab.section``): ``horizontal`` at the world height ``height`` [m], ``vertical`` through
    the points ``point_a`` – ``point_b`` (empty: the two selected point empties), ``view`` across
    the current view (background: the scene camera's); writes ``<out>.dxf`` / ``<out>.svg`` at
    1:``scale``.  Returns the section's record ``{"plane", "frame", "scale", "files", "polylines",
    "closed", "length", "scaled", "object"}`` (lengths in m; ``scaled`` False: the arbitrary unit
    of a free network)."""
    call("pglab.section", mesh=_mesh_name(obj), plane=plane, height=float(height), point_a=point_a,
         point_b=point_b, scale=float(scale), out=os.fspath(out), formats=formats, overwrite=bool(overwrite))
    return _section_result("pglab_section")


def render_development(axis_a: str = "", axis_b: str = "", radius: float = 0.0, scale: float = 50,
                       dpi: float = 300, gsd: float | None = None, view: str = "outside", out="//development",
                       use_mesh: bool = True, obj=None, overwrite: bool = False, show_plane: bool = True) -> dict:
    """Develop the cylinder of axis ``axis_a`` → ``axis_b`` (point ids; empty: the two selected
    point empties) and ``radius`` [m] (0: fitted to the mesh ``obj`` — default the active mesh,
    else the PGLab model — or to the other selected points) from the oriented photos
    (``pglab.render_development``): cell size ``gsd`` [m] or 1:``scale`` at ``dpi``; ``view``
    outside | inside; ``use_mesh``: cell points on the mesh.  Writes ``out`` (``.png`` unless it
    ends with ``.tif``) with its world file and ``<name>.sheet.json``; returns the sheet plus
    ``"files"``, ``"image"`` (the Blender image) and ``"object"`` (its plane, or None)."""
    call("pglab.render_development", axis_a=axis_a, axis_b=axis_b, radius=float(radius), scale=float(scale),
         dpi=float(dpi), gsd=float(gsd or 0.0), view=view, out=os.fspath(out), use_mesh=bool(use_mesh),
         mesh=_mesh_name(obj), overwrite=bool(overwrite), show_plane=bool(show_plane))
    image = max((im for im in bpy.data.images if im.get("pglab_development") is not None),
                key=lambda im: im.session_uid)
    planes = [o for o in bpy.data.objects if o.get("pglab_development") == image["pglab_development"]]
    return {**json.loads(image["pglab_development"]), "image": image, "object": planes[-1] if planes else None}


def _open(path):
    import builtins  # this module defines its own open()
    return builtins.open(path, encoding="utf-8")


def export_model(filepath, objects=None, format: str | None = None, coordinates: str = "SCENE",
                 write_report: bool = True, **props) -> dict:
    """Export ``objects`` (default: the selection) as OBJ / PLY / glTF (from the extension when
    ``format`` is None); returns the side-car metadata."""
    path = os.path.abspath(os.fspath(filepath))
    ext = os.path.splitext(path)[1].lower()
    fmt = format or {".obj": "OBJ", ".ply": "PLY", ".glb": "GLTF", ".gltf": "GLTF"}.get(ext, "OBJ")
    if objects is not None:
        select(objects)
    call("pglab.export_model", filepath=path, format=fmt, coordinates=coordinates,
         write_report=write_report, **props)
    from .engine.io.sidecar import read_origin_sidecar
    from .ops_export import model_path
    return read_origin_sidecar(model_path(path, fmt)).to_dict()


def export_report(filepath) -> None:
    """``<filepath>_adjustment.json`` and ``.html`` of the last bundle adjustment."""
    call("pglab.export_report", filepath=os.path.abspath(os.fspath(filepath)))


def save(filepath) -> str:
    """Save the .blend (photos and textures packed when ``pack`` images exist)."""
    path = os.path.abspath(os.fspath(filepath))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False)
    return path


def open(filepath) -> None:  # noqa: A001 — mirrors bpy.ops.wm.open_mainfile
    """Open a .blend and make sure the add-on is enabled."""
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(os.fspath(filepath)))
    enable()
