"""The project on the scene: ``scene.pglab`` ↔ :class:`engine.project.Project`, and its objects.

``project_from_scene(scene)`` rebuilds the engine project (full float64) from the property
groups of :mod:`.properties`; ``store_project(scene, project, result=None)`` writes a project
(and optionally the last orientation result) back and brings the scene objects up to date:

* ``PGLab Cameras`` collection: one camera object per image (``obj["pglab_image"]`` = image
  id; ``matrix_world`` from the single conversion
  :func:`engine.geometry.blender_frame.blender_matrix_world`, minus the scene origin; images with a
  position but no attitude look straight down, images without a position sit at the origin
  hidden, both flagged ``obj["pglab_oriented"] = False``); the photo as camera background
  image (found by :func:`photo_path`: the item's ``filepath``, else the engine's one photo rule
  on its ``file`` and the project folder); optionally an
  image plane (a textured quad parented to the camera, in its field of view);
* ``Control`` collection: one labelled empty per control/check point with coordinates
  (``obj["pglab_point"]`` = point id, role editable as ``obj.pglab.role``);
* ``PGLab Tie Points`` collection: empties of tie points with coordinates, at most
  :data:`MAX_TIE_EMPTIES` of them (large SfM clouds are shown by ``pglab.show_sparse_cloud``).

The property groups are the one source of truth; objects are views that ``store_project``
rebuilds (camera objects are updated in place so that user settings on them survive).

The last orientation result is stored by :func:`store_result` in ``scene.pglab.result``, the
add-on's one result cache: the typed :class:`engine.workflows.orient.OrientationResult` as
method, σ0, redundancy, control / check RMSE, image residual rows (pixels,
``v = computed − observed``, u right / v down), point residual rows (metres: adjusted − given
for control, estimated − surveyed for check points), warnings and ``details_json`` =
``OrientationResult.to_dict(residual_rows=False)`` (with the bundle's ``to_dict()`` under
``"bundle"``, read by :func:`result_details`).
"""
from __future__ import annotations

import json
import math

import bpy

from . import photo_links, scene_origin
from .camera_params import blender_camera_params
from .datablocks import remove_object
from .properties import decode_floats, encode_floats, set_sigma0

__all__ = ["project_from_scene", "store_project", "check_project", "scene_origin_for", "store_result", "clear_result", "result_details",
           "write_result_details", "result_rmse", "update_objects", "photo_path", "photo_project", "scene_photos",
           "find_collection", "clear_objects", "scene_counts", "json_text",
           "CAMERAS_COLLECTION", "CONTROL_COLLECTION", "TIE_COLLECTION", "MAX_TIE_EMPTIES"]

CAMERAS_COLLECTION = "PGLab Cameras"
CONTROL_COLLECTION = "Control"
TIE_COLLECTION = "PGLab Tie Points"
MAX_TIE_EMPTIES = 500
#: the largest distance [m] from the scene origin of anything put into Blender: object matrices
#: are float32, whose spacing at 10⁷ m is 1 m (beyond 3.4·10³⁸ they overflow to inf)
MAX_OFFSET_M = 1.0e7
#: the largest photo side [px]: Blender's render resolution (and an image-size property in range)
MAX_IMAGE_PX = 65536
#: the focal lengths [mm] of a Blender camera (36 mm sensor width): Blender's minimum, and a
#: 0.002° field of view
MIN_LENS_MM, MAX_LENS_MM = 1.0, 1.0e6
#: the largest lens shift (principal point off the photo centre, in photo widths)
MAX_SHIFT = 100.0
_NAMES = {"cameras": CAMERAS_COLLECTION, "control": CONTROL_COLLECTION, "tie": TIE_COLLECTION}
# custom property on the collections, so that renamed collections are still found
_COLLECTION_TAG = "pglab_collection"


# ============================================================================ limits
def _bad_floats(values, n: int, allow_nan: bool = False) -> str | None:
    """Why ``values`` (n floats or None) cannot be stored, or None when they can."""
    import numpy as np
    if values is None:
        return None
    try:
        v = np.asarray(values, dtype=float).reshape(n)
    except (TypeError, ValueError):
        return f"{values!r} is not {n} number(s)"
    bad = np.isinf(v) | (np.isnan(v) & (not allow_nan))
    if bad.any():
        return f"({', '.join(f'{x:g}' for x in v)}) is not finite"
    return None


def scene_origin_for(scene, project):
    """The scene origin :func:`store_project` uses for ``project``: the scene's, or the round
    origin :func:`engine.geometry.blender_frame.choose_origin` picks near its finite points and
    camera centres when the scene has none yet (``(3,)`` float64, or None: nothing to place)."""
    import numpy as np
    from .engine.geometry.blender_frame import choose_origin
    if scene_origin.has_origin(scene):
        return scene_origin.get_origin(scene)
    xyz = [np.asarray(p.XYZ, float) for p in project.points.values() if p.XYZ is not None]
    xyz += [np.asarray(im.X0, float) for im in project.images.values() if im.X0 is not None]
    return choose_origin(np.array(xyz).reshape(-1, 3)) if xyz else None


def _camera_problems(c) -> list:
    """Why the camera ``c`` cannot be a Blender camera (empty: it can)."""
    import math
    import numpy as np
    out = []
    for attr in ("width", "height"):
        v = getattr(c, attr)
        ok = isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v) and v == int(v)
        if not ok or not 1 <= v <= MAX_IMAGE_PX:
            shown = f"{v:g}" if ok or isinstance(v, (float, np.floating)) else repr(v)
            out.append(f"camera {c.id}: {attr} {shown} px is not a whole number of 1 … {MAX_IMAGE_PX} px")
    why = _bad_floats(c.params(), len(c.params()))
    if why:
        out.append(f"camera {c.id}: interior orientation {why}")
    elif not c.f > 0:
        out.append(f"camera {c.id}: principal distance f = {c.f:g} px is not positive")
    if out:
        return out
    b = blender_camera_params(c.width, c.height, c.f, c.cx, c.cy)
    if not MIN_LENS_MM <= b["lens"] <= MAX_LENS_MM:
        out.append(f"camera {c.id}: f = {c.f:g} px on a {c.width} px wide photo is a {b['lens']:.3g} mm lens, "
                   f"outside the {MIN_LENS_MM:g} … {MAX_LENS_MM:g} mm of a Blender camera")
    if max(abs(b["shift_x"]), abs(b["shift_y"])) > MAX_SHIFT:
        out.append(f"camera {c.id}: the principal point ({c.cx:g}, {c.cy:g}) px is more than {MAX_SHIFT:g} "
                   "photo widths from the photo's centre")
    return out


def _observation_problems(observations) -> list:
    """The observations whose ``uv`` is not two finite numbers (one array test for them all)."""
    import numpy as np
    try:
        uv = np.array([o.uv for o in observations], dtype=float).reshape(len(observations), 2)
        bad = np.flatnonzero(~np.isfinite(uv).all(axis=1))
    except (TypeError, ValueError):  # a malformed one: find it
        bad = range(len(observations))
    out = []
    for k in bad:
        o = observations[k]
        why = _bad_floats(o.uv, 2)
        if why:
            out.append(f"observation {o.image}/{o.point}: {why}")
    return out


def _far_problems(scene, project) -> list:
    """The camera centres and points farther than :data:`MAX_OFFSET_M` from the scene origin,
    the farthest first."""
    import numpy as np
    origin = scene_origin_for(scene, project)
    if origin is None:
        return []
    places = [(f"image {im.id}: X0", im.X0) for im in project.images.values() if im.X0 is not None]
    places += [(f"point {pt.id}: XYZ", pt.XYZ) for pt in project.points.values() if pt.XYZ is not None]
    far = []
    for what, xyz in places:
        d = np.asarray(xyz, float) - origin
        dist = float(np.max(np.abs(d[np.isfinite(d)]), initial=0.0))
        if dist > MAX_OFFSET_M:
            far.append((dist, what))
    far.sort(key=lambda t: -t[0])
    where = ", ".join(f"{v:.10g}" for v in origin)
    return [f"{what} lies {dist:.3g} m from the scene origin ({where}), more than the {MAX_OFFSET_M:g} m "
            "Blender can place" for dist, what in far]


def check_project(scene, project) -> None:
    """Refuse a project the scene cannot hold, before anything is written.

    Every coordinate, angle, interior orientation value, pixel position and distance must be
    finite (a control point's axis that is not surveyed may be NaN; σ are stored as text and
    not checked: ``inf`` / NaN σ mark axes that are not observed); photo sides must be whole
    numbers of 1 … :data:`MAX_IMAGE_PX` px, principal distances positive and a Blender camera
    possible (lens :data:`MIN_LENS_MM` … :data:`MAX_LENS_MM` mm, the principal point within
    :data:`MAX_SHIFT` photo widths of the centre); every camera centre and point must lie within
    :data:`MAX_OFFSET_M` of the scene origin (:func:`scene_origin_for`): Blender's float32
    matrices keep less than a metre beyond it.

    Raises
    ------
    UserError
        Naming the first three items (the farthest first) and the limit.
    """
    from .guard import UserError

    problems = [p for c in project.cameras.values() for p in _camera_problems(c)]
    for im in project.images.values():
        for attr in ("X0", "opk", "X0_gnss"):
            why = _bad_floats(getattr(im, attr, None), 3)
            if why:
                problems.append(f"image {im.id}: {attr} {why}")
    for pt in project.points.values():
        for attr in ("XYZ", "XYZ_approx"):
            why = _bad_floats(getattr(pt, attr, None), 3, allow_nan=attr == "XYZ" and pt.role != "tie")
            if why:
                problems.append(f"point {pt.id}: {attr} {why}")
    problems += _observation_problems(project.observations)
    for d in project.distances:
        why = _bad_floats([d.distance], 1)
        if why:
            problems.append(f"distance {d.point1}-{d.point2}: {why}")
    problems = problems or _far_problems(scene, project)
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise UserError("cannot put the project into the scene: " + "; ".join(problems[:3]) + more)


# ============================================================================ PG ↔ Project
def project_from_scene(scene):
    """The scene's project as an :class:`engine.project.Project` (float64, radians)."""
    from .engine.geometry.camera import Camera
    from .engine.project import Distance, Image, ObjectPoint, Observation, Project

    pg = scene.pglab
    p = Project(path=bpy.path.abspath(pg.project_path) if pg.project_path else None)
    for c in pg.cameras:
        io = decode_floats(c.io_repr, 10)
        px = decode_floats(c.pixel_size_repr, 1)
        p.cameras[c.name] = Camera(c.name, int(c.width), int(c.height), *[float(v) for v in io],
                                   pixel_size_mm=None if px is None else float(px[0]))
    for im in pg.images:
        p.images[im.name] = Image(im.name, im.camera, im.file,
                                  X0=decode_floats(im.x0_repr, 3), opk=decode_floats(im.opk_repr, 3),
                                  sigma_X0=decode_floats(im.sigma_x0_repr, 3),
                                  sigma_opk=decode_floats(im.sigma_opk_repr, 3),
                                  X0_gnss=decode_floats(im.x0_gnss_repr, 3))
    for pt in pg.points:
        p.points[pt.name] = ObjectPoint(pt.name, decode_floats(pt.xyz_repr, 3), decode_floats(pt.sigma_repr, 3),
                                        pt.role, XYZ_approx=decode_floats(pt.xyz_approx_repr, 3))
    for o in pg.observations:
        p.observations.append(Observation(o.image, o.point, decode_floats(o.uv_repr, 2),
                                          decode_floats(o.sigma_repr, 2)))
        if o.point not in p.points:
            p.points[o.point] = ObjectPoint(o.point)
    for d in pg.distances:
        s = decode_floats(d.sigma_repr, 1)
        p.distances.append(Distance(d.point1, d.point2, float(decode_floats(d.value_repr, 1)[0]),
                                    None if s is None else float(s[0])))
    return p


def _write_pg(scene, project, filepaths: dict | None = None) -> None:
    pg = scene.pglab
    old_paths = {im.name: im.filepath for im in pg.images}
    if filepaths:  # relative to the .blend once it is saved (addon.photo_links)
        old_paths.update({iid: photo_links.stored_path(p) if p else "" for iid, p in filepaths.items()})
    for coll in (pg.cameras, pg.images, pg.points, pg.observations, pg.distances):
        coll.clear()
    for c in project.cameras.values():
        item = pg.cameras.add()
        item.name = c.id
        item.width, item.height = int(c.width), int(c.height)
        item.io_repr = encode_floats(c.params())
        item.pixel_size_repr = encode_floats(None if c.pixel_size_mm is None else [c.pixel_size_mm])
    for im in project.images.values():
        item = pg.images.add()
        item.name = im.id
        item.camera = im.camera
        item.file = im.file or ""
        item.filepath = old_paths.get(im.id, "")
        item.x0_repr = encode_floats(im.X0)
        item.opk_repr = encode_floats(im.opk)
        item.sigma_x0_repr = encode_floats(im.sigma_X0)
        item.sigma_opk_repr = encode_floats(im.sigma_opk)
        item.x0_gnss_repr = encode_floats(getattr(im, "X0_gnss", None))
    for pt in project.points.values():
        item = pg.points.add()
        item.name = pt.id
        item.xyz_repr = encode_floats(pt.XYZ)
        item.sigma_repr = encode_floats(pt.sigma)
        item.xyz_approx_repr = encode_floats(getattr(pt, "XYZ_approx", None))
        item.role = pt.role if pt.role in ("control", "check", "tie") else "tie"
    for o in project.observations:
        item = pg.observations.add()
        item.image, item.point = o.image, o.point
        item.uv_repr = encode_floats(o.uv)
        item.sigma_repr = encode_floats(o.sigma)
    for d in project.distances:
        item = pg.distances.add()
        item.point1, item.point2 = d.point1, d.point2
        item.value_repr = encode_floats([d.distance])
        item.sigma_repr = encode_floats(None if d.sigma is None else [d.sigma])


def store_project(scene, project, result=None, *, image_planes: bool | None = None,
                  filepaths: dict | None = None, build_objects: bool = True) -> dict:
    """Write ``project`` to ``scene.pglab`` and update the camera / point objects.

    A project the scene cannot hold (non-finite values, out-of-range sizes, positions too far
    from the scene origin: :func:`check_project`) is refused before anything is written.

    Parameters
    ----------
    scene : bpy.types.Scene
    project : engine.project.Project
    result : engine.workflows.orient.OrientationResult, optional
        Stored as the scene's last result (:func:`store_result`); None keeps the previous one.
    image_planes : bool, optional
        Build image planes (default: the scene setting ``settings.image_planes``).
    filepaths : dict, optional
        Image id → photo path on disk (kept from the previous state otherwise).

    Returns
    -------
    dict
        Object counts ``{"cameras", "control", "tie", "tie_hidden", "origin"}``.
    """
    check_project(scene, project)
    if not scene_origin.has_origin(scene):
        origin = scene_origin_for(scene, project)
        if origin is not None:
            scene_origin.set_origin(scene, origin)
    _write_pg(scene, project, filepaths)
    if result is not None:
        store_result(scene, result)
    counts = {"cameras": 0, "control": 0, "tie": 0, "tie_hidden": 0}
    if build_objects:
        planes = scene.pglab.settings.image_planes if image_planes is None else bool(image_planes)
        counts = update_objects(scene, project, image_planes=planes)
    counts["origin"] = scene_origin.get_origin(scene)
    return counts


def scene_counts(scene) -> dict:
    """Counts for the panel, without building the engine project; ``scaled``: whether the block
    has a scale (control coordinates, GNSS positions or scale bars)."""
    pg = scene.pglab
    roles = {"control": 0, "check": 0, "tie": 0}
    for p in pg.points:
        roles[p.role] = roles.get(p.role, 0) + 1
    # the engine's engine.measurement.project_frame.has_scale, read off the property groups
    scaled = bool(len(pg.distances)) or any(im.sigma_x0_repr.strip() for im in pg.images) or any(
        p.role == "control" and any(t not in ("nan", "inf", "-inf") for t in p.xyz_repr.split()) for p in pg.points)
    return {"cameras": len(pg.cameras), "images": len(pg.images), "scaled": scaled,
            "oriented": sum(1 for im in pg.images if im.x0_repr and im.opk_repr),
            "points": len(pg.points), "observations": len(pg.observations), "distances": len(pg.distances),
            "measurements": len(pg.measurements), **roles}


# ============================================================================ results
def json_text(d) -> str:
    """``d`` as JSON text by the engine's one converter (:func:`engine.io.jsonio.dumps`: numpy
    arrays and scalars as lists / numbers, objects by ``to_dict()``)."""
    from .engine.io.jsonio import dumps
    return dumps(d)


def _f32(v) -> float:
    return 0.0 if v is None or not math.isfinite(float(v)) else float(v)


def store_result(scene, result, *, fingerprint: str | None = None) -> None:
    """Write an :class:`engine.workflows.orient.OrientationResult` to ``scene.pglab.result``.

    ``fingerprint`` (of the project the result belongs to, when it was computed without
    changing the scene's project) is kept in the details: a reader can ignore the result once
    the project has changed.
    """
    r = scene.pglab.result
    r.method = str(result.method)
    s0 = result.sigma0
    r.has_sigma0 = s0 is not None
    r.sigma0 = _f32(s0)
    set_sigma0(scene, float(s0) if s0 is not None else 0.0)
    r.redundancy = int(result.redundancy or 0)
    for attr, v in (("control_rmse_repr", result.control_rmse), ("check_rmse_repr", result.check_rmse)):
        setattr(r, attr, "" if v is None else encode_floats([math.nan if x is None else x for x in v]))
    r.image_residuals.clear()
    for row in result.image_residuals:
        it = r.image_residuals.add()
        it.image, it.point = str(row.image), str(row.point)
        it.vx, it.vy = _f32(row.vx), _f32(row.vy)
    r.point_residuals.clear()
    for row in result.point_residuals:
        it = r.point_residuals.add()
        it.point, it.kind = str(row.point), str(row.kind)
        it.vX, it.vY, it.vZ = _f32(row.vX), _f32(row.vY), _f32(row.vZ)
    r.warnings = "\n".join(str(w) for w in result.warnings)
    details = result.to_dict(residual_rows=False)
    if fingerprint is not None:
        details["fingerprint"] = fingerprint
    write_result_details(scene, details)


def write_result_details(scene, details: dict | None) -> None:
    """Replace the JSON details of the scene's result (strict JSON: NaN → null)."""
    from .engine.io.jsonio import dumps
    scene.pglab.result.details_json = "" if details is None else dumps(details, strict=True)


def result_details(scene) -> dict | None:
    """The details of the scene's result (``OrientationResult.to_dict(residual_rows=False)``), or None."""
    res = getattr(getattr(scene, "pglab", None), "result", None)
    text = getattr(res, "details_json", "") if res is not None else ""
    if not text or not text.strip():
        return None
    try:
        d = json.loads(text)
    except ValueError:
        return None
    return d if isinstance(d, dict) else None


def clear_result(scene) -> None:
    """Forget the scene's last result."""
    r = scene.pglab.result
    r.method = ""
    r.has_sigma0 = False
    r.sigma0 = 0.0
    set_sigma0(scene, 0.0)
    r.redundancy = 0
    r.control_rmse_repr = r.check_rmse_repr = ""
    r.image_residuals.clear()
    r.point_residuals.clear()
    r.warnings = ""
    r.details_json = ""


def result_rmse(scene, kind: str = "check"):
    """``[X, Y, Z]`` RMSE (NaN for unknown axes) of the last result, or None."""
    text = scene.pglab.result.check_rmse_repr if kind == "check" else scene.pglab.result.control_rmse_repr
    return decode_floats(text, 3)


# ============================================================================ objects
def find_collection(kind: str):
    """The PGLab collection of ``kind`` ('cameras', 'control', 'tie'; 'points' = 'control')."""
    kind = "control" if kind == "points" else kind
    for coll in bpy.data.collections:
        if coll.get(_COLLECTION_TAG) == kind:
            return coll
    return None


def _ensure_collection(scene, kind: str):
    coll = find_collection(kind)
    if coll is None:
        coll = bpy.data.collections.new(_NAMES[kind])
        coll[_COLLECTION_TAG] = kind
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _remove_collection(coll) -> int:
    n = 0
    for obj in list(coll.all_objects):
        remove_object(obj)
        n += 1
    for child in list(coll.children):
        n += _remove_collection(child)
    bpy.data.collections.remove(coll)
    return n


def clear_objects(kinds=("cameras", "control", "tie")) -> int:
    """Remove the PGLab collections with their objects and object data; returns #objects."""
    n = 0
    for kind in kinds:
        coll = find_collection(kind)
        if coll is not None:
            n += _remove_collection(coll)
    return n


def _photo_file(scene, image_item) -> str:
    """The photo path the scene records for an image: the item's ``filepath`` (set by Import
    Images / Import Project), its Blender image's file or packed bytes
    (:func:`addon.photo_links.resolve`) when found, else its ``file`` column (relative to the
    project folder)."""
    return photo_links.resolve(image_item) or image_item.file or ""


def photo_project(scene, project=None):
    """``project`` (default the scene's) with every image's ``file`` set to its photo path as the
    scene records it (:func:`_photo_file`) and ``path`` the scene's project folder — the input of
    the engine's one photo rule (:mod:`engine.workflows.photos`).  The images are copies: the
    scene's project is not changed."""
    import dataclasses
    if project is None:
        project = project_from_scene(scene)
    items = {im.name: im for im in scene.pglab.images}
    out = dataclasses.replace(project, images=dict(project.images))
    if scene.pglab.project_path:
        out.path = bpy.path.abspath(scene.pglab.project_path)
    for iid, im in project.images.items():
        if iid in items:
            out.images[iid] = dataclasses.replace(im, file=_photo_file(scene, items[iid]))
    return out


def scene_photos(scene, project=None, max_side=None):
    """The scene's photos: :class:`engine.workflows.photos.Photos` of :func:`photo_project`."""
    from .engine.workflows.photos import Photos
    return Photos(photo_project(scene, project), max_side=max_side)


def photo_path(scene, image_item) -> str | None:
    """The photo file of an image item by the engine's one rule (as :func:`scene_photos`), or None."""
    from .engine.errors import InputError
    from .engine.project import Image, Project
    from .engine.workflows.photos import photo_path as find
    folder = bpy.path.abspath(scene.pglab.project_path) if scene.pglab.project_path else None
    one = Project(path=folder, images={image_item.name: Image(image_item.name, image_item.camera,
                                                               _photo_file(scene, image_item))})
    try:
        return find(one, image_item.name)
    except InputError:
        return None


def _load_photo(path: str, image_id: str):
    return photo_links.load_photo(path, image_id)


def _matrix(M):
    from mathutils import Matrix
    return Matrix([[float(v) for v in row] for row in M])


def _extent(project) -> float:
    import numpy as np
    P = [p.XYZ for p in project.points.values() if p.XYZ is not None]
    P += [im.X0 for im in project.images.values() if im.X0 is not None]
    if len(P) < 2:
        return 10.0
    P = np.array(P, float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 2:
        return 10.0
    e = float(np.max(P.max(axis=0) - P.min(axis=0)))
    return e if e > 0 else 10.0


def _image_plane(cam_obj, cam, photo, distance: float, image_id: str):
    """A quad in the camera's field of view at ``distance`` (camera frame), textured with the photo."""
    d = float(distance)
    W, H, f = float(cam.width), float(cam.height), float(cam.f)
    # photo frame: x' = u − cx, y' = cy − v; a pixel (u, v) is the ray (x', y', −f)
    corners = [(0.0, H), (W, H), (W, 0.0), (0.0, 0.0)]  # bottom-left, bottom-right, top-right, top-left
    verts = [((u - cam.cx) * d / f, (cam.cy - v) * d / f, -d) for u, v in corners]
    mesh = bpy.data.meshes.new(f"{image_id} plane")
    mesh.from_pydata(verts, [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, (s, t) in zip(uv.data, ((0, 0), (1, 0), (1, 1), (0, 1))):
        loop.uv = (s, t)
    obj = bpy.data.objects.new(f"{image_id} plane", mesh)
    obj["pglab_plane"] = image_id
    obj.hide_render = True  # a helper: never in an ortho or a render of the model
    obj.parent = cam_obj
    if photo is not None:
        mat = bpy.data.materials.new(f"{image_id} photo")
        mat["pglab_plane"] = image_id  # a PGLab material: removed with the plane
        if mat.node_tree is None:
            mat.use_nodes = True
        nt = mat.node_tree
        for n in list(nt.nodes):
            nt.nodes.remove(n)
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        emit = nt.nodes.new("ShaderNodeEmission")
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = photo
        nt.links.new(tex.outputs["Color"], emit.inputs["Color"])
        nt.links.new(emit.outputs["Emission"], out.inputs["Surface"])
        mesh.materials.append(mat)
    return obj


def update_objects(scene, project, image_planes: bool = False) -> dict:
    """Bring the camera and point objects in line with ``project`` (see the module docstring)."""
    import numpy as np
    from .engine.geometry.blender_frame import blender_matrix_world, world_to_blender

    origin = scene_origin.get_origin(scene)
    size = _extent(project)
    pg = scene.pglab
    items = {im.name: im for im in pg.images}

    # ---------------------------------------------------------------- cameras
    shown = [im for im in project.images.values() if im.camera in project.cameras]
    cam_coll = find_collection("cameras")
    if cam_coll is None and shown:
        cam_coll = _ensure_collection(scene, "cameras")
    existing = {}
    if cam_coll is not None:
        for obj in list(cam_coll.all_objects):
            if obj.get("pglab_plane") is not None:
                remove_object(obj)  # rebuilt below
            elif obj.type == 'CAMERA' and obj.get("pglab_image") is not None:
                existing[obj["pglab_image"]] = obj
    keep = {im.id for im in shown}
    for iid, obj in list(existing.items()):
        if iid not in keep:
            remove_object(obj)
            del existing[iid]
    first = None
    for im in shown:
        cam = project.cameras[im.camera]
        obj = existing.get(im.id)
        if obj is None:
            data = bpy.data.cameras.new(im.id)
            obj = bpy.data.objects.new(im.id, data)
            obj["pglab_image"] = im.id
            cam_coll.objects.link(obj)
        data = obj.data
        for attr, value in blender_camera_params(cam.width, cam.height, cam.f, cam.cx, cam.cy).items():
            setattr(data, attr, value)
        data.display_size = max(size / 50.0, 0.01)
        data.clip_end = max(10.0 * size, 1000.0)
        obj["pglab_camera"] = cam.id
        obj["pglab_oriented"] = bool(im.oriented)
        R = im.R() if im.oriented else np.eye(3)
        X0 = origin if im.X0 is None else im.X0
        obj.matrix_world = _matrix(blender_matrix_world(R, X0, origin))
        obj.hide_viewport = obj.hide_render = im.X0 is None  # no pose known yet
        # the photo as background image
        item = items.get(im.id)
        path = photo_path(scene, item) if item is not None else None
        photo = None
        if path is not None:
            try:
                photo = _load_photo(path, im.id)
            except RuntimeError:
                photo = None
        if photo is not None:
            data.show_background_images = True
            if not any(bg.image == photo for bg in data.background_images):
                data.background_images.clear()
                bg = data.background_images.new()
                bg.image = photo
        if image_planes:
            plane = _image_plane(obj, cam, photo, max(size / 20.0, 0.05), im.id)
            cam_coll.objects.link(plane)
        if first is None and im.oriented:
            first = (obj, cam)
    if first is None and shown:
        first = (existing.get(shown[0].id) or cam_coll.objects.get(shown[0].id), project.cameras[shown[0].camera])
    if first is not None:
        obj, cam = first
        scene.render.resolution_x = int(cam.width)
        scene.render.resolution_y = int(cam.height)
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
        if scene.camera is None and obj is not None:
            scene.camera = obj
    if cam_coll is not None and not shown and not cam_coll.all_objects:
        _remove_collection(cam_coll)

    # ---------------------------------------------------------------- points
    clear_objects(("control", "tie"))
    counts = {"cameras": len(shown), "control": 0, "tie": 0, "tie_hidden": 0}
    groups = {"control": [], "tie": []}
    for p in project.points.values():
        xyz = p.XYZ
        if xyz is None:
            continue
        xyz = np.asarray(xyz, float)
        if not np.all(np.isfinite(xyz)):  # XY- or Z-only control: the adjusted axes if known
            approx = getattr(p, "XYZ_approx", None)
            xyz = np.where(np.isfinite(xyz), xyz, 0.0 if approx is None else np.asarray(approx, float))
        groups["tie" if p.role == "tie" else "control"].append((p, xyz))
    if len(groups["tie"]) > MAX_TIE_EMPTIES:
        counts["tie_hidden"] = len(groups["tie"])
        groups["tie"] = []
    empty_size = max(size / 200.0, 0.01)
    for kind, rows in groups.items():
        if not rows:
            continue
        coll = _ensure_collection(scene, kind)
        local = world_to_blender(np.array([xyz for _, xyz in rows]), origin)
        for (p, _), loc in zip(rows, local):
            obj = bpy.data.objects.new(p.id, None)
            obj.empty_display_type = 'PLAIN_AXES' if kind == "control" else 'SPHERE'
            obj.empty_display_size = empty_size if kind == "control" else empty_size / 2
            obj.location = [float(v) for v in loc]
            obj.show_name = kind == "control"
            obj["pglab_point"] = p.id
            obj["role"] = p.role
            coll.objects.link(obj)
        counts[kind] = len(rows)
    return counts
