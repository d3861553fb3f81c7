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
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.types import Operator, OperatorFileListElement

from .engine.io.control import MergePolicy, merge_measurements
from .engine.options import param_default
from .guard import UserError, guarded

__all__ = ["PGLAB_OT_import_images", "PGLAB_OT_import_control_points", "PGLAB_OT_import_observations",
           "folder_photos", "camera_names"]


def _store(context, project, **kw):
    from .scene_project import store_project
    return store_project(context.scene, project, **kw)


#: what happens to a measurement of a photo/point pair the project already has (the engine's
#: policies of :func:`engine.io.control.merge_measurements` and its default)
_EXISTING_TEXT = {
    MergePolicy.REPLACE: ("Replace", "A new measurement of a photo/point pair that already exists replaces it"),
    MergePolicy.KEEP: ("Keep", "Existing measurements stay; new measurements of the same photo/point are dropped")}
_EXISTING_ITEMS = [(m.value, *_EXISTING_TEXT[m]) for m in MergePolicy]
_EXISTING_DEFAULT = str(param_default(merge_measurements, "policy"))
#: properties the file browser shows itself
_BROWSER_PROPS = {"rna_type", "filepath", "directory", "files"}


class _FileInput:
    """Mixin of the single-file import operators that add image measurements (a ``filepath``
    property): the file browser on invoke, the absolute input path (or an error report) in
    execute, and the ``existing`` policy for measurements the project already has.

    Invoked from the UI the operator *asks*: the file browser shows ``existing``, and when the
    file holds measurements of photo/point pairs that the project already has, :meth:`_merge`
    opens a dialog (how many, replace or keep) before anything is stored; scripts (execute)
    take the property.  The report says what was done (added / replaced / kept).
    """

    existing: EnumProperty(name="Existing Measurements", default=_EXISTING_DEFAULT, items=_EXISTING_ITEMS,
                           description="A measurement of a photo/point pair the project already has")
    ask: BoolProperty(default=False, options={'HIDDEN', 'SKIP_SAVE'},
                      description="Ask before replacing or keeping existing measurements (set by invoke)")
    n_existing: IntProperty(default=0, options={'HIDDEN', 'SKIP_SAVE'})

    def invoke(self, context, event):
        self.ask = True
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        """``self._run(context, absolute path)`` (→ message) under the one guarded runner, or
        the report that no ``_what`` file was given."""
        path = bpy.path.abspath(self.filepath)
        if not path:
            self.report({'ERROR'}, f"No {self._what} file given")
            return {'CANCELLED'}
        return guarded(self, context, lambda: self._run(context, path))

    def _merge(self, context, project, observations):
        """``merge_measurements`` of ``observations`` into ``project`` with the ``existing``
        policy — or, invoked from the UI and some measurements already exist, the question
        first: ``(None, {'RUNNING_MODAL'})`` (the dialog runs execute again on OK)."""
        from .engine.io.control import merge_measurements as merge  # the engine's one merge rule
        merged = merge(project, observations, self.existing)
        n = merged.replaced + merged.kept
        if self.ask and n and getattr(context, "window", None) is not None:
            self.ask = False
            self.n_existing = n
            return None, context.window_manager.invoke_props_dialog(
                self, width=360, title="Existing Measurements", confirm_text="Import")
        return merged, None

    def draw(self, context):
        layout = self.layout
        if self.n_existing:
            layout.label(text=f"{self.n_existing} measurement(s) of photo/point pairs the project already has:")
            layout.prop(self, "existing", expand=True)
            return
        for p in self.properties.bl_rna.properties:
            if p.identifier not in _BROWSER_PROPS and not p.is_hidden:
                layout.prop(self, p.identifier)


# ============================================================================ images
def folder_photos(folder: str) -> list:
    """The photos of ``folder``: every file whose name ends with one of the engine's photo
    extensions (:data:`engine.workflows.photos.IMAGE_EXTENSIONS`, any case), sorted by name; the
    masks of the photos (``<photo>.mask.png``, :func:`engine.io.masks.without_masks`) are not photos."""
    from .engine.io.masks import without_masks
    from .engine.workflows.photos import IMAGE_EXTENSIONS
    if not os.path.isdir(folder):
        if os.path.isfile(folder):
            return [folder]
        raise UserError(f"{folder}: the photo folder does not exist: choose the folder of the photos")
    names = without_masks(sorted(n for n in os.listdir(folder) if n.lower().endswith(IMAGE_EXTENSIONS)
                                 and os.path.isfile(os.path.join(folder, n))))
    if not names:
        raise UserError(f"{folder}: no photos ({' '.join(IMAGE_EXTENSIONS)}, any case) in the folder: "
                        "choose the folder of the photos")
    return [os.path.join(folder, n) for n in names]


def camera_names(new, info, existing) -> dict:
    """Readable ids of the cameras of ``new`` (:func:`engine.io.exif.images_from_exif`): a camera
    whose photos carry no make/model (``unknown f? 640x480``) becomes ``camera N (640×480)``, N
    the next number free in ``existing`` (camera ids); a camera with make/model keeps the EXIF
    key (make, model, focal length, size); photos of a size imported before join that camera.
    Returns old id → new id."""
    import re
    taken = set(existing)
    out = {}
    n = 1
    for cid, cam in new.cameras.items():
        exifs = [info["exif"][iid] for iid in info["cameras"].get(cid, {}).get("images", ())]
        if any((e.make or e.model) for e in exifs) or cid in taken:
            out[cid] = cid
            continue
        size = re.escape(f"({cam.width}×{cam.height})")
        same = [c for c in existing if re.fullmatch(rf"camera \d+ {size}", c)]
        if same:  # photos of that camera imported before
            out[cid] = same[0]
            continue
        while True:
            name = f"camera {n} ({cam.width}×{cam.height})"
            n += 1
            if name not in taken:
                break
        taken.add(name)
        out[cid] = name
    return out


class PGLAB_OT_import_images(Operator):
    """Import photos (files or a folder): cameras from EXIF, GPS positions, photos as camera backgrounds"""

    bl_idname = "pglab.import_images"
    bl_label = "Import Images"
    bl_options = {'REGISTER', 'UNDO'}

    files: CollectionProperty(type=OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(name="Folder", subtype='DIR_PATH', default="",
                              description="Folder of photos (every .jpg .jpeg .png .tif .tiff .bmp .ppm .pgm), or the folder "
                                          "of 'files'")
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
        return folder_photos(folder) if folder else None

    def execute(self, context):
        scene = context.scene

        def work():
            src = self._paths()
            if not src:
                raise UserError("No photos given: choose photo files or a folder of photos")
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
            names = camera_names(new, info, project.cameras)
            for cid, cam in new.cameras.items():
                if names[cid] not in project.cameras:
                    cam.id = names[cid]
                    project.cameras[names[cid]] = cam
            paths = {}
            for iid, im in new.images.items():
                if iid in project.images:
                    continue
                im.camera = names.get(im.camera, im.camera)
                project.images[iid] = im
                paths[iid] = os.path.abspath(info["exif"][iid].path)
            if not paths:
                raise UserError(f"all {len(skipped)} photos are already in the project")
            _store(context, project, filepaths=paths, image_planes=self.image_planes)
            if not old_frame and info.get("frame") and any(im.X0 is not None for im in new.images.values()):
                pg.frame_json = json.dumps(info["frame"])
            from .photo_links import load_photo
            for iid, path in paths.items():  # every photo available to the Image Editor
                load_photo(path, iid)
            n_gps = sum(1 for iid in paths if new.images[iid].X0 is not None)
            msg = f"Imported {len(paths)} photos ({len(new.cameras)} camera(s), {n_gps} with GPS)"
            if skipped:
                msg += f"; {len(skipped)} already in the project skipped"
            from .ops_orient import scale_source
            if scale_source(project) is None and not any(p.role == "control" for p in project.points.values()):
                scene.pglab.settings.orient_method = "sfm"  # photos without control: SfM comes next
                msg += "; next: check the cameras (1 Images), then 3 Orient with SfM"
            else:
                msg += "; next: measure control points (2 Control) or 3 Orient"
            for w in info.get("warnings", [])[:2]:
                self.report({'WARNING'}, w)
            return msg

        return guarded(self, context, work)


# ============================================================================ control points
class PGLAB_OT_import_control_points(_FileInput, Operator):
    """Import control points (id,X,Y,Z[,sigma] list or ODM gcp_list.txt) as labelled empties in 'Control'"""

    bl_idname = "pglab.import_control_points"
    bl_label = "Import Control Points"
    _what = "control point"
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

    def _run(self, context, path):
        import numpy as np
        from .engine.errors import InputError
        from .engine.project import ObjectPoint
        from .scene_project import project_from_scene

        s = context.scene.pglab.settings.gcp_sigma if self.sigma < 0 else self.sigma
        s = float(f"{s:.6g}")  # a float32 property: 0.01 is 0.009999999776…
        frame = json.loads(context.scene.pglab.frame_json) if context.scene.pglab.frame_json else None
        from .engine.io.control import read_control_file
        from .engine.io.odm import gcp_observations
        cf = read_control_file(path, s, frame)
        ids, xyz, sig = cf.ids, cf.XYZ, cf.sigma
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
        merged = None
        if cf.gcp_list is not None and self.with_observations and project.images:
            merged, asked = self._merge(context, project, gcp_observations(project, cf.gcp_list))
            if asked is not None:
                return asked
        counts = _store(context, project)
        msg = f"Imported {len(ids)} control points ({updated} updated)"
        if merged is not None:
            msg += f"; image measurements: {merged.summary()}"
        return msg + f"; {counts['control']} in 'Control'"


# ============================================================================ observations

class PGLAB_OT_import_observations(_FileInput, Operator):
    """Import image measurements: a project folder / observations.csv, or the measurements of a gcp_list.txt"""

    bl_idname = "pglab.import_observations"
    bl_label = "Import Observations"
    _what = "observation"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File or Folder", subtype='FILE_PATH', default="",
                             description="observations.csv, a project folder, or an ODM gcp_list.txt")
    replace: BoolProperty(name="Replace All", default=False, description="Remove all existing observations first")

    def _run(self, context, path):
        from .engine.errors import InputError
        from .scene_project import project_from_scene

        project = project_from_scene(context.scene)
        if not project.images:
            raise InputError(path, None, "image", "the scene has no images: import photos or a project first")
        from .engine.io.control import is_gcp_list
        from .engine.io.project_csv import read_observations
        if self.replace:
            project.observations = []
        if os.path.isdir(path):
            obs = read_observations(os.path.join(path, "observations.csv"), project)
        elif is_gcp_list(path):
            from .engine.io.odm import gcp_observations, read_gcp_list
            obs = gcp_observations(project, read_gcp_list(path))
        else:
            obs = read_observations(path, project)
        merged, asked = self._merge(context, project, obs)
        if asked is not None:
            return asked
        _store(context, project)
        return f"Imported {len(obs)} image measurements: {merged.summary()}"

