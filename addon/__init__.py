"""Photogrammetry Lab — Blender add-on (extension, Blender 4.2+).

The add-on is a thin Blender front end over the pure numpy/scipy engine, which it imports as
its own subpackage ``<addon>.engine`` (vendored in the installed extension, an alias of the
repository's ``engine`` in developer mode: :mod:`.engine_access`), never as a global
``engine``.  The engine never imports ``bpy``.

Every Blender location is ``world − origin`` with a float64 scene origin offset stored on
the scene as exact text (:mod:`.scene_origin`, :mod:`engine.geometry.blender_frame`).

Registration
------------
This module is the one place: :data:`CLASSES` lists every class in registration order
(property groups before the groups and operators that use them, operators, UI lists, panels:
the parent panel before its sub-panels); :func:`register` registers them and attaches the
pointer properties of :data:`POINTERS` (``Scene.pglab``, ``Object.pglab`` and the section
settings ``Scene.pglab_surface``, ``Scene.pglab_ortho``, ``Scene.pglab_export``);
:func:`unregister` removes the pointers and the classes in reverse order.
"""
from __future__ import annotations

import os

import bpy

from . import engine_access

engine_access.install(__name__, os.path.dirname(os.path.abspath(__file__)))  # <addon>.engine

from . import (ops_camera, ops_development, ops_export, ops_frame, ops_import, ops_inspect,  # noqa: E402
               ops_masks, ops_measure, ops_orient, ops_render, ops_scale, ops_section, ops_surface, operators, photo_links,
               properties, ui)

__all__ = ["CLASSES", "POINTERS", "register", "unregister"]


def _named(module, kind: str, names: str) -> tuple:
    """The classes ``PGLAB_<kind>_<name>`` of ``module`` for the space-separated ``names``."""
    return tuple(getattr(module, f"PGLAB_{kind}_{name}") for name in names.split())


#: every class of the add-on, in registration order
CLASSES = (
    # property groups (items before the groups holding them)
    *_named(properties, "PG", "camera image point observation distance measurement image_residual point_residual "
                              "result "
                              "settings scene object"),
    ops_surface.PGLAB_PG_surface, ops_render.PGLAB_PG_ortho, ops_export.PGLAB_PG_export,
    # operators, in workflow order
    *_named(operators, "OT", "import_project export_project clear"),
    *_named(ops_import, "OT", "import_images import_control_points import_observations"),
    photo_links.PGLAB_OT_pack_photos, ops_masks.PGLAB_OT_preview_mask,
    ops_camera.PGLAB_OT_edit_camera, ops_measure.PGLAB_OT_measure_point,
    *_named(ops_scale, "OT", "add_scale_bar remove_scale_bar"), ops_orient.PGLAB_OT_orient,
    *_named(ops_frame, "OT", "set_local_frame undo_local_frame"),
    *_named(ops_scale, "OT", "measure_distance remove_measurement"),
    *_named(ops_inspect, "OT", "show_rays show_residuals show_ellipsoids show_sparse_cloud clear_inspect"),
    *_named(ops_surface, "OT", "build_mesh uv_unwrap texture"),
    ops_render.PGLAB_OT_render_ortho, ops_section.PGLAB_OT_section,
    ops_development.PGLAB_OT_render_development, *_named(ops_export, "OT", "export_model export_report"),
    # UI lists and panels (the main panel before its sub-panels)
    *_named(ui, "UL", "images points distances measurements"),
    *_named(ui, "PT", "main images control orient inspect surface ortho export image_measure"),
)

#: ``(owner type, attribute, property group)`` attached by :func:`register`
POINTERS = (
    (bpy.types.Scene, "pglab", properties.PGLAB_PG_scene),
    (bpy.types.Object, "pglab", properties.PGLAB_PG_object),
    (bpy.types.Scene, "pglab_surface", ops_surface.PGLAB_PG_surface),
    (bpy.types.Scene, "pglab_ortho", ops_render.PGLAB_PG_ortho),
    (bpy.types.Scene, "pglab_export", ops_export.PGLAB_PG_export),
)


def register():
    for cls in CLASSES:
        if getattr(cls, "is_registered", False):  # left over from a failed unregister
            bpy.utils.unregister_class(cls)
        bpy.utils.register_class(cls)
    for owner, attr, group in POINTERS:
        setattr(owner, attr, bpy.props.PointerProperty(type=group))
    photo_links.register()  # the save handler keeping photo paths relative to the .blend


def unregister():
    photo_links.unregister()
    for owner, attr, _group in reversed(POINTERS):
        if hasattr(owner, attr):
            delattr(owner, attr)
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
