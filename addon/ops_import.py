"""Import operators: photos (EXIF), control points (point lists, ODM gcp_list.txt), observations.

Each operator reads and validates its input completely with the engine's readers first
(errors ``file:line: field: problem``), merges it into a copy of the scene's project
(:func:`addon.scene_project.project_from_scene`) and only then writes the result to the scene
(:func:`addon.scene_project.store_project`), so a bad file leaves the scene unchanged.
"""
from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Operator, OperatorFileListElement

from .operators import guarded

__all__ = ["PGLAB_OT_import_images", "PGLAB_OT_import_control_points", "PGLAB_OT_import_observations",
           "CLASSES", "is_gcp_list", "read_control_file", "metric_gcps", "add_observations"]


def _store(context, project, **kw):
    from .scene_project import store_project
    return store_project(context.scene, project, **kw)


class _FileInput:
    """Mixin of the single-file import operators (a ``filepath`` property): the file browser on
    invoke, and the absolute input path (or an error report) in execute."""

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def _input_path(self, what: str) -> str:
        path = bpy.path.abspath(self.filepath)
        if not path:
            self.report({'ERROR'}, f"No {what} file given")
        return path


# ============================================================================ images
class PGLAB_OT_import_images(Operator):
    """Import photos (files or a folder): cameras from EXIF, GPS positions, photos as camera backgrounds"""

    bl_idname = "pglab.import_images"
    bl_label = "Import Images"
    bl_options = {'REGISTER', 'UNDO'}

    files: CollectionProperty(type=OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(name="Folder", subtype='DIR_PATH', default="",
                              description="Folder of photos (all .jpg/.jpeg/.tif images), or the folder of 'files'")
    filepath: StringProperty(name="File", subtype='FILE_PATH', default="", options={'SKIP_SAVE'})
    filter_image: BoolProperty(default=True, options={'HIDDEN', 'SKIP_SAVE'})
    image_planes: BoolProperty(name="Image Planes", default=False,
                               description="Also show each photo on a plane in front of its camera")
    frame: EnumProperty(name="GPS Frame", default="enu", items=[
        ("enu", "Local ENU", "East-north-up metres around the mean GPS position"),
        ("utm", "UTM", "UTM easting / northing / height")])

    def invoke(self, context, event):
        self.image_planes = context.scene.pglab.settings.image_planes
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def _paths(self):
        folder = bpy.path.abspath(self.directory) if self.directory else ""
        names = [f.name for f in self.files if f.name]
        if names:
            return [os.path.join(folder, n) for n in names]
        if self.filepath:
            return [bpy.path.abspath(self.filepath)]
        return folder or None

    def execute(self, context):
        scene = context.scene
        src = self._paths()
        if not src:
            self.report({'ERROR'}, "No photos given (files or a folder)")
            return {'CANCELLED'}

        def work():
            from .engine.io.exif import images_from_exif
            from .scene_project import project_from_scene

            pg = scene.pglab
            origin = None
            old_frame = json.loads(pg.frame_json) if pg.frame_json else None
            if old_frame and old_frame.get("type") == "enu" and old_frame.get("origin"):
                origin = tuple(old_frame["origin"])
            new, info = images_from_exif(src, frame=self.frame, origin=origin)
            project = project_from_scene(scene)
            skipped = [iid for iid in new.images if iid in project.images]
            for cid, cam in new.cameras.items():
                if cid not in project.cameras:
                    project.cameras[cid] = cam
            paths = {}
            folder = src if isinstance(src, str) else None
            for iid, im in new.images.items():
                if iid in project.images:
                    continue
                project.images[iid] = im
                e = info["exif"][iid]
                paths[iid] = os.path.abspath(e.path if folder is None else os.path.join(folder, e.file))
            if not paths:
                raise ValueError(f"all {len(skipped)} photos are already in the project")
            _store(context, project, filepaths=paths, image_planes=self.image_planes)
            if not old_frame and info.get("frame") and any(im.X0 is not None for im in new.images.values()):
                pg.frame_json = json.dumps(info["frame"])
            for iid, path in paths.items():  # every photo available to the Image Editor
                img = bpy.data.images.load(path, check_existing=True)
                img["pglab_image"] = iid
            n_gps = sum(1 for iid in paths if new.images[iid].X0 is not None)
            msg = f"Imported {len(paths)} photos ({len(new.cameras)} camera(s), {n_gps} with GPS)"
            if skipped:
                msg += f"; {len(skipped)} already in the project skipped"
            for w in info.get("warnings", [])[:2]:
                self.report({'WARNING'}, w)
            return msg

        return guarded(self, context, work)


# ============================================================================ control points
def is_gcp_list(path) -> bool:
    """True when ``path`` looks like an ODM gcp list: a projection line without commas (UTM,
    EPSG, +proj, WGS84 — or any text when the next line has ≥ 6 whitespace-separated fields)."""
    from .engine.errors import InputError
    from .engine.io.odm import parse_projection
    lines = []
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            for raw in fh:
                s = raw.strip()
                if s and not s.startswith("#"):
                    lines.append(s)
                if len(lines) == 2:
                    break
    except OSError:
        return False
    if not lines or "," in lines[0]:
        return False
    try:
        crs = parse_projection(lines[0], path, 1)
    except InputError:
        return True  # a broken projection line: let the gcp reader report it
    if crs["type"] != "other":
        return True
    return len(lines) > 1 and "," not in lines[1] and len(lines[1].split()) >= 6


def metric_gcps(gl) -> tuple[dict, str]:
    """GCPs of an ODM gcp list in a metric frame (see :func:`engine.io.odm.metric_gcps`)."""
    from .engine.io.odm import metric_gcps as _metric
    return _metric(gl)


def read_control_file(path, sigma_m: float | None = None, frame: dict | None = None):
    """Control points of a file: ``(ids, XYZ (N, 3), sigma (N, 3) or None, gcp_list or None)``.

    ODM ``gcp_list.txt`` (detected by its projection line) or a point list
    ``id,X,Y,Z[,sigma]`` (:func:`engine.io.project_csv.read_point_list`).  GCPs of a gcp list
    are converted to the project's object ``frame`` (``scene.pglab.frame_json``, e.g. the local
    ENU frame of photos with GPS) when there is one, else WGS84 is converted to UTM.  A σ column
    gives the same σ on all three axes; ``sigma_m`` is used when the file gives none (0 / None
    = fixed control).
    """
    import numpy as np
    if is_gcp_list(path):
        from .engine.io.odm import convert_to_frame, read_gcp_list
        gl = read_gcp_list(path)
        if frame and frame.get("type") in ("enu", "utm") and gl.gcps:
            ids = list(gl.gcps)
            raw = np.array([gl.gcps[k] for k in ids], float).reshape(-1, 3)
            xyz = convert_to_frame(raw, gl.crs, frame, path, gl.gcp_lines[ids[0]])
        else:
            gcps, _ = metric_gcps(gl)
            ids = list(gcps)
            xyz = np.array([gcps[k] for k in ids], float).reshape(-1, 3)
        sig = None
        gcp_list = gl
    else:
        from .engine.io.project_csv import read_point_list
        ids, xyz, s = read_point_list(path, 3)
        sig = None if s is None else np.repeat(np.asarray(s, float)[:, None], 3, axis=1)
        gcp_list = None
    if sig is None and sigma_m:
        sig = np.full((len(ids), 3), float(sigma_m))
    return ids, xyz, sig, gcp_list


class PGLAB_OT_import_control_points(_FileInput, Operator):
    """Import control points (id,X,Y,Z[,sigma] list or ODM gcp_list.txt) as labelled empties in 'Control'"""

    bl_idname = "pglab.import_control_points"
    bl_label = "Import Control Points"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File", subtype='FILE_PATH', default="")
    filter_glob: StringProperty(default="*.csv;*.txt", options={'HIDDEN'})
    role: EnumProperty(name="Role", default="control", items=[
        ("control", "Control", "Use the points as control"), ("check", "Check", "Use the points as check points")])
    check_ids: StringProperty(name="Check Points", default="",
                              description="Comma-separated ids that become check points")
    sigma: FloatProperty(name="σ [m]", default=-1.0, min=-1.0,
                         description="σ of the coordinates when the file has none (−1: the scene setting, 0: fixed)")
    with_observations: BoolProperty(name="Image Measurements", default=True,
                                    description="gcp_list.txt: also import the image measurements of the GCPs")

    def execute(self, context):
        path = self._input_path("control point")
        if not path:
            return {'CANCELLED'}

        def work():
            import numpy as np
            from .engine.errors import InputError
            from .engine.project import ObjectPoint
            from .scene_project import project_from_scene

            s = context.scene.pglab.settings.gcp_sigma if self.sigma < 0 else self.sigma
            s = float(f"{s:.6g}")  # a float32 property: 0.01 is 0.009999999776…
            frame = json.loads(context.scene.pglab.frame_json) if context.scene.pglab.frame_json else None
            ids, xyz, sig, gl = read_control_file(path, s, frame)
            checks = {c.strip() for c in self.check_ids.split(",") if c.strip()}
            unknown = sorted(checks - set(ids))
            if unknown:
                raise InputError(path, None, "check_ids", f"unknown point(s) {', '.join(unknown)}")
            project = project_from_scene(context.scene)
            updated = 0
            for k, pid in enumerate(ids):
                role = "check" if pid in checks else self.role
                sg = None if sig is None else sig[k].copy()
                if pid in project.points:
                    updated += 1
                project.points[pid] = ObjectPoint(pid, np.array(xyz[k], float), sg, role)
            n_obs = 0
            if gl is not None and self.with_observations and project.images:
                n_obs = merge_gcp_observations(project, gl)
            counts = _store(context, project)
            msg = f"Imported {len(ids)} control points ({updated} updated)"
            if n_obs:
                msg += f" and {n_obs} image measurements"
            return msg + f"; {counts['control']} in 'Control'"

        return guarded(self, context, work)


# ============================================================================ observations
def merge_gcp_observations(project, gl) -> int:
    """Add the image measurements of an ODM gcp list to ``project`` (replacing equal pairs).

    Images are matched by id or by file name; the measurement must lie inside the image.
    Raises ``InputError`` at the gcp file's line otherwise.
    """
    from .engine.errors import InputError
    from .engine.io.odm import ODM_PIXEL_OFFSET
    from .engine.project import Observation
    import numpy as np

    by_file = {}
    for im in project.images.values():
        if im.file:
            by_file[im.file] = im.id
            by_file[os.path.basename(im.file)] = im.id
    new = []
    for o in gl.observations:
        iid = o.image if o.image in project.images else by_file.get(o.image, by_file.get(os.path.basename(o.image)))
        if iid is None:
            raise InputError(gl.path, o.line, "image_name", f"unknown image {o.image!r}")
        cam = project.cameras[project.images[iid].camera]
        u, v = o.uv
        if not (0.0 <= u <= cam.width and 0.0 <= v <= cam.height):
            raise InputError(gl.path, o.line, "im_x" if not 0.0 <= u <= cam.width else "im_y",
                             f"pixel ({u - ODM_PIXEL_OFFSET:g}, {v - ODM_PIXEL_OFFSET:g}) outside the "
                             f"{cam.width}x{cam.height} image {o.image!r}")
        new.append(Observation(iid, o.gcp, np.array(o.uv, float)))
    add_observations(project, new)
    return len(new)


def add_observations(project, obs) -> None:
    """Add observations to ``project``: each replaces a measurement of the same (image, point)
    pair; points not yet in the project are added as unknown tie points."""
    from .engine.project import ObjectPoint
    obs = list(obs)
    keys = {(o.image, o.point) for o in obs}
    project.observations = [o for o in project.observations if (o.image, o.point) not in keys] + obs
    for o in obs:
        if o.point not in project.points:
            project.points[o.point] = ObjectPoint(o.point)


def _read_observations_file(project, path):
    """Observations of a project-format ``observations.csv`` checked against ``project``."""
    from .engine.io.project_csv import read_observations
    return read_observations(path, project)


class PGLAB_OT_import_observations(_FileInput, Operator):
    """Import image measurements: a project folder / observations.csv, or the measurements of a gcp_list.txt"""

    bl_idname = "pglab.import_observations"
    bl_label = "Import Observations"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File or Folder", subtype='FILE_PATH', default="",
                             description="observations.csv, a project folder, or an ODM gcp_list.txt")
    replace: BoolProperty(name="Replace", default=False, description="Replace all existing observations")

    def execute(self, context):
        path = self._input_path("observation")
        if not path:
            return {'CANCELLED'}

        def work():
            from .engine.errors import InputError
            from .scene_project import project_from_scene

            project = project_from_scene(context.scene)
            if not project.images:
                raise InputError(path, None, "image", "the scene has no images: import photos or a project first")
            if self.replace:
                project.observations = []
            if os.path.isdir(path):
                path_obs = os.path.join(path, "observations.csv")
                obs = _read_observations_file(project, path_obs)
            elif is_gcp_list(path):
                from .engine.io.odm import read_gcp_list
                n = merge_gcp_observations(project, read_gcp_list(path))
                _store(context, project)
                return f"Imported {n} GCP image measurements"
            else:
                obs = _read_observations_file(project, path)
            add_observations(project, obs)
            _store(context, project)
            return f"Imported {len(obs)} image measurements"

        return guarded(self, context, work)


CLASSES = (PGLAB_OT_import_images, PGLAB_OT_import_control_points, PGLAB_OT_import_observations)
