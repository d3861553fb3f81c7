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

from . import (ops_export, ops_import, ops_inspect, ops_measure, ops_orient, ops_render,  # noqa: E402
               ops_surface, operators, properties, ui)

__all__ = ["CLASSES", "POINTERS", "register", "unregister"]

#: every class of the add-on, in registration order
CLASSES = (
    # property groups (items before the groups holding them)
    properties.PGLAB_PG_camera, properties.PGLAB_PG_image, properties.PGLAB_PG_point,
    properties.PGLAB_PG_observation, properties.PGLAB_PG_distance, properties.PGLAB_PG_image_residual,
    properties.PGLAB_PG_point_residual, properties.PGLAB_PG_result, properties.PGLAB_PG_settings,
    properties.PGLAB_PG_scene, properties.PGLAB_PG_object,
    ops_surface.PGLAB_PG_surface, ops_render.PGLAB_PG_ortho, ops_export.PGLAB_PG_export,
    # operators, in workflow order
    operators.PGLAB_OT_import_project, operators.PGLAB_OT_export_project, operators.PGLAB_OT_clear,
    ops_import.PGLAB_OT_import_images, ops_import.PGLAB_OT_import_control_points,
    ops_import.PGLAB_OT_import_observations, ops_measure.PGLAB_OT_measure_point, ops_orient.PGLAB_OT_orient,
    ops_inspect.PGLAB_OT_show_rays, ops_inspect.PGLAB_OT_show_residuals, ops_inspect.PGLAB_OT_show_ellipsoids,
    ops_inspect.PGLAB_OT_show_sparse_cloud, ops_inspect.PGLAB_OT_clear_inspect,
    ops_surface.PGLAB_OT_build_mesh, ops_surface.PGLAB_OT_uv_unwrap, ops_surface.PGLAB_OT_texture,
    ops_render.PGLAB_OT_render_ortho, ops_export.PGLAB_OT_export_model, ops_export.PGLAB_OT_export_report,
    # UI lists and panels (the main panel before its sub-panels)
    ui.PGLAB_UL_images, ui.PGLAB_UL_points,
    ui.PGLAB_PT_main, ui.PGLAB_PT_images, ui.PGLAB_PT_control, ui.PGLAB_PT_orient, ui.PGLAB_PT_inspect,
    ui.PGLAB_PT_surface, ui.PGLAB_PT_ortho, ui.PGLAB_PT_export, ui.PGLAB_PT_image_measure,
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


def unregister():
    for owner, attr, _group in reversed(POINTERS):
        if hasattr(owner, attr):
            delattr(owner, attr)
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
