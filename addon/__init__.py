"""Photogrammetry Lab — Blender add-on (extension, Blender 4.2+).

The add-on is a thin Blender front end over the pure numpy/scipy engine, which it imports as
its own subpackage ``<addon>.engine`` (vendored in the installed extension, an alias of the
repository's ``engine`` in developer mode: :mod:`.engine_access`).  The engine never imports
``bpy``; the add-on imports engine modules lazily inside operators.

Every Blender location is ``world − origin`` with a float64 scene origin offset stored on
the scene as exact text (:mod:`.scene_origin`, :mod:`engine.geometry.blender_frame`).

Registration
------------
The modules of :data:`_MODULE_NAMES` are imported in that order; a module that does not exist
(yet) is skipped — only when the ``ModuleNotFoundError`` names that very module, so a broken
import *inside* a module still fails loudly.  ``register()`` registers each module's
``CLASSES`` tuple and then calls its optional ``register()`` function; ``unregister()`` calls
the optional ``unregister()`` functions and unregisters the classes in reverse order.
"""
from __future__ import annotations

import importlib
import os

import bpy

from . import engine_access

__all__ = ["register", "unregister", "loaded_modules"]

engine_access.install(__name__, os.path.dirname(os.path.abspath(__file__)))  # <addon>.engine

# registration order: property groups first (operators/panels may reference them), ui last
_MODULE_NAMES = ("properties", "operators", "ops_import", "ops_orient", "ops_measure", "scene_project",
                 "ops_inspect", "ops_surface", "ops_render", "ops_export", "ui")


def _import_modules():
    mods = []
    for name in _MODULE_NAMES:
        full = f"{__name__}.{name}"
        try:
            mods.append(importlib.import_module(full))
        except ModuleNotFoundError as err:
            if err.name != full:
                raise
    return tuple(mods)


_MODULES = _import_modules()


def loaded_modules() -> tuple:
    """The add-on modules that exist and are registered, in registration order."""
    return _MODULES


def _classes():
    for mod in _MODULES:
        yield from getattr(mod, "CLASSES", ())


def register():
    for cls in _classes():
        if getattr(cls, "is_registered", False):  # left over from a failed unregister
            bpy.utils.unregister_class(cls)
        bpy.utils.register_class(cls)
    for mod in _MODULES:
        hook = getattr(mod, "register", None)
        if callable(hook):
            hook()


def unregister():
    for mod in reversed(_MODULES):
        hook = getattr(mod, "unregister", None)
        if callable(hook):
            try:
                hook()
            except Exception as err:  # keep unregistering the rest
                print(f"Photogrammetry Lab: {mod.__name__}.unregister failed: {err}")
    for cls in reversed(tuple(_classes())):
        if getattr(cls, "is_registered", True):
            try:
                bpy.utils.unregister_class(cls)
            except RuntimeError:
                pass  # was not registered
