"""Project-level operators: import / export a project folder, clear the project.

Every operator runs its work through the one guarded runner (:func:`addon.guard.guarded`):
the work is done on an engine :class:`~engine.project.Project` copy first and only a successful
result is written to the scene (:func:`addon.scene_project.store_project`); any failure leaves
the scene as it was and reports the engine's message (``file:line: field: problem`` for bad
files).
"""
from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy.types import Operator

from . import scene_origin
from .guard import UserError, guarded, remove_later

__all__ = ["PGLAB_OT_import_project", "PGLAB_OT_export_project", "PGLAB_OT_clear"]


class _FolderOperator:
    """Mixin of the operators on a project folder (a ``directory`` property): invoked, they run
    at once on the folder given (:meth:`_default_folder` when none is), else open the file
    browser; ``execute`` runs ``self._run(context, absolute folder)`` (→ message) under the one
    guarded runner, or reports that no ``_what`` folder was given."""

    bl_options = {'REGISTER', 'UNDO'}
    _what = "project"

    def _default_folder(self, context) -> str:
        return ""

    def invoke(self, context, event):
        self.directory = self.directory or self._default_folder(context)
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        folder = bpy.path.abspath(self.directory or self._default_folder(context))
        if not folder:
            self.report({'ERROR'}, f"No {self._what} folder given")
            return {'CANCELLED'}
        return guarded(self, context, lambda: self._run(context, folder))


class PGLAB_OT_import_project(_FolderOperator, Operator):
    """Import a project folder (cameras.csv, images.csv, points.csv, observations.csv) or a COLMAP text model"""

    bl_idname = "pglab.import_project"
    bl_label = "Import Project"

    directory: StringProperty(name="Project Folder", subtype='DIR_PATH', default="", description=(
        "Folder with cameras.csv, images.csv, points.csv and observations.csv (or cameras.txt, images.txt, "
        "points3D.txt of COLMAP)"))
    image_dir: StringProperty(name="Photos", subtype='DIR_PATH', default="",
                              description="Folder of the photos (default <project>/images)")

    def _default_folder(self, context) -> str:
        return context.scene.pglab.project_path

    def _run(self, context, folder):
        from .engine.errors import InputError
        from .engine.io.project_csv import read_project
        from .engine.workflows.photos import photo_path
        from .scene_project import check_project, clear_objects, clear_result, store_project

        pg = context.scene.pglab
        if os.path.isfile(os.path.join(folder, "images.txt")) and not os.path.isfile(
                os.path.join(folder, "images.csv")):
            from .engine.io.colmap_text import read_colmap_text
            project = read_colmap_text(folder)
        else:
            project = read_project(folder)
        check_project(context.scene, project)  # before the scene's project is cleared
        image_dir = bpy.path.abspath(self.image_dir) if self.image_dir else None
        paths = {}
        for iid in project.images:  # the engine's one photo rule; photos not found stay unlinked
            try:
                paths[iid] = os.path.abspath(photo_path(project, iid, image_dir=image_dir))
            except InputError:
                continue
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


class PGLAB_OT_export_project(_FolderOperator, Operator):
    """Write the scene's project as a project folder or as a COLMAP text model"""

    bl_idname = "pglab.export_project"
    bl_label = "Export Project"
    _what = "output"

    directory: StringProperty(name="Folder", subtype='DIR_PATH', default="")
    format: EnumProperty(name="Format", default="project", items=[
        ("project", "Project Folder", "cameras.csv, images.csv, points.csv, observations.csv"),
        ("colmap", "COLMAP Text", "cameras.txt, images.txt, points3D.txt (oriented images only)")])

    def _run(self, context, folder):
        from .scene_project import project_from_scene
        project = project_from_scene(context.scene)
        if not project.cameras:
            raise UserError("the scene holds no project to export: import photos (1 Images) or a project first")
        if self.format == "colmap":
            from .engine.io.colmap_text import write_colmap_text
            from .engine.project import Project
            oriented = {k: v for k, v in project.images.items() if v.oriented}
            if not oriented:
                raise UserError("COLMAP export needs oriented images; the project has none: orient the photos first "
                                "(3 Orient)")
            sub = Project(cameras=project.cameras, images=oriented, points=project.points,
                          observations=[o for o in project.observations if o.image in oriented])
            files = write_colmap_text(sub, folder)
        else:
            from .engine.io.project_csv import write_project
            files = write_project(project, folder)
        return f"Wrote {len(files)} files to {folder}"


class PGLAB_OT_clear(Operator):
    """Remove the project from the scene (collections, objects, camera data and the stored project)"""

    bl_idname = "pglab.clear"
    bl_label = "Clear Project"
    bl_options = {'REGISTER', 'UNDO'}

    reset_origin: BoolProperty(name="Reset Origin", default=False,
                               description="Also forget the scene origin offset (the next import chooses a new one)")
    keep_data: BoolProperty(name="Keep Project Data", default=False,
                            description="Only remove the objects, keep the project on the scene")

    def execute(self, context):
        def work():
            from .scene_project import clear_objects, clear_result
            pg = context.scene.pglab
            n = clear_objects()
            for coll in list(bpy.data.collections):  # empty PGLab collections of the other sections
                if coll.get("pglab_collection") and not coll.all_objects and not coll.children:
                    remove_later(coll, bpy.data.collections.remove)
            if not self.keep_data:
                for coll in (pg.cameras, pg.images, pg.points, pg.observations, pg.distances):
                    coll.clear()
                clear_result(context.scene)
            if self.reset_origin:
                scene_origin.clear_origin(context.scene)
            return f"Removed {n} objects"

        return guarded(self, context, work)
