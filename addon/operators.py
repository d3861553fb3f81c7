"""Project-level operators (import / export a project folder, clear) and the shared error handling.

Engine modules are imported lazily inside ``execute()`` so that registering the add-on
never imports numpy/scipy code paths it does not need, and so that a broken engine shows
up as an operator error instead of a failed add-on registration.

Error contract of every operator (:func:`guarded`): the work is done on an engine
:class:`~engine.project.Project` copy first; only a successful result is written to the scene
(:func:`addon.scene_project.store_project`).  Engine errors (``InputError`` with
``file:line: field: problem``, ``DegenerateGeometryError``, ``Cancelled``), ``OSError`` and
``ValueError`` go to the report area as ``{'ERROR'}`` and the operator returns
``{'CANCELLED'}`` with the scene unchanged.
"""
from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy.types import Operator

from . import scene_origin

__all__ = ["PGLAB_OT_import_project", "PGLAB_OT_export_project", "PGLAB_OT_clear", "CLASSES",
           "CAMERAS_COLLECTION", "POINTS_COLLECTION", "find_collection", "clear_imported",
           "guarded", "user_errors", "DataSnapshot"]

CAMERAS_COLLECTION = "PGLab Cameras"
POINTS_COLLECTION = "Control"


def find_collection(kind: str):
    """The PGLab collection of ``kind`` ('cameras', 'control'/'points', 'tie') or None."""
    from .scene_project import find_collection as _find
    return _find(kind)


def clear_imported() -> int:
    """Remove the PGLab collections with their objects and data; returns #objects removed."""
    from .scene_project import clear_objects
    return clear_objects()


def user_errors() -> tuple:
    """Exception classes that are user mistakes / expected failures (no traceback)."""
    from .engine.errors import Cancelled
    from .engine.errors import PglabError
    return (PglabError, Cancelled, OSError, ValueError, KeyError)


class DataSnapshot:
    """Names of the data blocks that exist now; :meth:`remove_new` deletes everything created since.

    Used to leave no stray data blocks behind when an operator fails after creating some.
    """

    KINDS = ("objects", "cameras", "meshes", "materials", "images", "collections")

    def __init__(self):
        self.before = {k: {x.as_pointer() for x in getattr(bpy.data, k)} for k in self.KINDS}

    def new(self, kind):
        return [x for x in getattr(bpy.data, kind) if x.as_pointer() not in self.before[kind]]

    def remove_new(self) -> None:
        for kind in ("objects", "collections", "cameras", "meshes", "materials", "images"):
            coll = getattr(bpy.data, kind)
            for x in self.new(kind):
                try:
                    coll.remove(x)
                except (ReferenceError, RuntimeError):
                    pass


def guarded(op, context, fn):
    """Run ``fn()`` (which returns a message or a set); errors → report + ``{'CANCELLED'}``.

    If ``fn`` fails after creating data blocks they are removed and the scene's project is
    restored from a snapshot taken before, so a failing operator leaves the scene unchanged.
    """
    try:
        errors = user_errors()
    except ImportError as err:
        op.report({'ERROR'}, f"Photogrammetry engine not available: {err}")
        return {'CANCELLED'}
    snap = DataSnapshot()
    scene = context.scene
    saved = _save_pg(scene)
    try:
        out = fn()
    except errors as err:
        _restore(scene, saved, snap)
        msg = str(err) or type(err).__name__
        if type(err).__name__ == "Cancelled":
            msg = f"Cancelled: {msg}" if msg != "Cancelled" else "Cancelled"
        op.report({'ERROR'}, msg)
        scene.pglab.status = f"Failed: {msg}"
        return {'CANCELLED'}
    except ImportError as err:
        _restore(scene, saved, snap)
        op.report({'ERROR'}, f"missing dependency: {err}")
        return {'CANCELLED'}
    if isinstance(out, set):
        return out
    if out:
        scene.pglab.status = str(out)
        op.report({'INFO'}, str(out))
    return {'FINISHED'}


def _save_pg(scene):
    """Everything of ``scene.pglab`` as plain Python (to restore after a failure)."""
    from .scene_project import project_from_scene
    pg = scene.pglab
    try:
        project = project_from_scene(scene)
    except Exception:  # noqa: BLE001 - an unreadable state is restored as is
        project = None
    from . import scene_project
    return {"project": project, "origin": pg.origin_repr, "status": pg.status,
            "paths": {im.name: im.filepath for im in pg.images}, "n": _pg_sizes(scene),
            "stores": scene_project.STORE_COUNT}


def _pg_sizes(scene):
    pg = scene.pglab
    return (len(pg.cameras), len(pg.images), len(pg.points), len(pg.observations), pg.origin_repr)


def _restore(scene, saved, snap):
    from . import scene_project
    snap.remove_new()
    started = scene_project.STORE_COUNT != saved["stores"]
    if (started or _pg_sizes(scene) != saved["n"]) and saved["project"] is not None:
        scene.pglab.origin_repr = saved["origin"]
        scene_project._write_pg(scene, saved["project"], saved["paths"])
        if started:  # objects may have been half updated: rebuild them from the old project
            try:
                scene_project.update_objects(scene, saved["project"], scene.pglab.settings.image_planes)
            except Exception as err:  # noqa: BLE001 - keep the original error for the user
                print(f"Photogrammetry Lab: could not rebuild the objects: {err}")
    scene.pglab.origin_repr = saved["origin"]


def _report_store(counts) -> str:
    msg = f"{counts['cameras']} cameras, {counts['control']} control/check points"
    if counts.get("tie"):
        msg += f", {counts['tie']} tie points"
    if counts.get("tie_hidden"):
        msg += f" ({counts['tie_hidden']} tie points not shown as empties)"
    return msg


class PGLAB_OT_import_project(Operator):
    """Import a project folder (cameras.csv, images.csv, points.csv, observations.csv) or a COLMAP text model"""

    bl_idname = "pglab.import_project"
    bl_label = "Import Project"
    bl_options = {'REGISTER', 'UNDO'}

    directory: StringProperty(
        name="Project Folder",
        description="Folder with cameras.csv, images.csv, points.csv and observations.csv "
                    "(or cameras.txt, images.txt, points3D.txt of COLMAP)",
        subtype='DIR_PATH',
        default="",
    )
    image_dir: StringProperty(name="Photos", subtype='DIR_PATH', default="",
                              description="Folder of the photos (default <project>/images)")

    def invoke(self, context, event):
        if not self.directory:
            self.directory = context.scene.pglab.project_path
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        pg = context.scene.pglab
        folder = bpy.path.abspath(self.directory or pg.project_path)
        if not folder:
            self.report({'ERROR'}, "No project folder given")
            return {'CANCELLED'}

        def work():
            from .engine.io.project_csv import read_project
            from .scene_project import clear_objects, clear_result, store_project

            if os.path.isfile(os.path.join(folder, "images.txt")) and not os.path.isfile(
                    os.path.join(folder, "images.csv")):
                from .engine.io.colmap_text import read_colmap_text
                project = read_colmap_text(folder)
            else:
                project = read_project(folder)
            photo_dir = bpy.path.abspath(self.image_dir) if self.image_dir else os.path.join(folder, "images")
            paths = {}
            for im in project.images.values():
                for cand in (os.path.join(photo_dir, im.file or im.id), os.path.join(folder, im.file or im.id)):
                    if im.file and os.path.isfile(cand):
                        paths[im.id] = cand
                        break
            # a re-import replaces the previous project (the origin is kept)
            clear_objects()
            pg.images.clear()
            clear_result(context.scene)
            pg.project_path = self.directory or pg.project_path
            counts = store_project(context.scene, project, filepaths=paths)
            n_un = sum(1 for im in project.images.values() if not im.oriented)
            msg = (f"Imported {counts['cameras']} cameras and {counts['control'] + counts['tie']} points "
                   f"({len(project.images)} images, {len(project.observations)} observations)")
            if n_un:
                msg += f"; {n_un} images without orientation"
            return msg

        return guarded(self, context, work)


class PGLAB_OT_export_project(Operator):
    """Write the scene's project as a project folder or as a COLMAP text model"""

    bl_idname = "pglab.export_project"
    bl_label = "Export Project"
    bl_options = {'REGISTER', 'UNDO'}

    directory: StringProperty(name="Folder", subtype='DIR_PATH', default="")
    format: EnumProperty(name="Format", default="project", items=[
        ("project", "Project Folder", "cameras.csv, images.csv, points.csv, observations.csv"),
        ("colmap", "COLMAP Text", "cameras.txt, images.txt, points3D.txt (oriented images only)")])

    def invoke(self, context, event):
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        folder = bpy.path.abspath(self.directory)
        if not folder:
            self.report({'ERROR'}, "No output folder given")
            return {'CANCELLED'}

        def work():
            from .scene_project import project_from_scene
            project = project_from_scene(context.scene)
            if not project.cameras:
                raise ValueError("the scene holds no project to export")
            if self.format == "colmap":
                from .engine.io.colmap_text import write_colmap_text
                from .engine.project import Project
                oriented = {k: v for k, v in project.images.items() if v.oriented}
                if not oriented:
                    raise ValueError("COLMAP export needs oriented images; the project has none")
                sub = Project(cameras=project.cameras, images=oriented, points=project.points,
                              observations=[o for o in project.observations if o.image in oriented])
                files = write_colmap_text(sub, folder)
            else:
                from .engine.io.project_csv import write_project
                files = write_project(project, folder)
            return f"Wrote {len(files)} files to {folder}"

        return guarded(self, context, work)


class PGLAB_OT_clear(Operator):
    """Remove the project from the scene (collections, objects, camera data and the stored project)"""

    bl_idname = "pglab.clear"
    bl_label = "Clear Project"
    bl_options = {'REGISTER', 'UNDO'}

    reset_origin: BoolProperty(
        name="Reset Origin",
        description="Also forget the scene origin offset (the next import chooses a new one)",
        default=False,
    )
    keep_data: BoolProperty(name="Keep Project Data", default=False,
                            description="Only remove the objects, keep the project on the scene")

    def execute(self, context):
        from .scene_project import clear_objects, clear_result
        pg = context.scene.pglab
        n = clear_objects()
        for coll in list(bpy.data.collections):  # empty PGLab collections of other modules
            if coll.get("pglab_collection") and not coll.all_objects and not coll.children:
                bpy.data.collections.remove(coll)
        if not self.keep_data:
            for coll in (pg.cameras, pg.images, pg.points, pg.observations, pg.distances):
                coll.clear()
            try:
                clear_result(context.scene)
            except ImportError:
                pass
        if self.reset_origin:
            scene_origin.clear_origin(context.scene)
        msg = f"Removed {n} objects"
        pg.status = msg
        self.report({'INFO'}, msg)
        return {'FINISHED'}


CLASSES = (PGLAB_OT_import_project, PGLAB_OT_export_project, PGLAB_OT_clear)
