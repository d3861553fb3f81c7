"""Removing the add-on's Blender data: one object remover for every section.

:func:`remove_object` removes an object with its data and the PGLab materials on it once nothing
else uses them; :func:`remove_unused` removes one data block nobody uses (a PGLab texture
material takes its PGLab texture images along).  Used directly or through
:func:`addon.guard.remove_later` (removed only after the guarded work succeeded).
"""
from __future__ import annotations

import bpy

__all__ = ["remove_unused", "remove_object"]


def remove_unused(idblock) -> None:
    """Remove a data block nothing uses any more; a PGLab texture material (made by
    ``pglab.texture``) takes its PGLab texture images along."""
    if idblock is None or idblock.users:
        return
    images = []
    if isinstance(idblock, bpy.types.Material) and idblock.node_tree is not None:
        images = [n.image for n in idblock.node_tree.nodes
                  if getattr(n, "image", None) is not None and n.image.get("pglab_texture")]
    bpy.data.batch_remove([idblock])
    for im in images:
        remove_unused(im)


def remove_object(obj) -> None:
    """Remove an object, its data and its PGLab texture when nothing else uses them."""
    data = obj.data
    textures = {m for m in getattr(data, "materials", ()) if m is not None and m.get("pglab_texture")}
    bpy.data.objects.remove(obj, do_unlink=True)
    remove_unused(data)
    for m in textures:
        remove_unused(m)

