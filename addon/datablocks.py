"""Removing the add-on's Blender data: one object remover for every section.

:func:`remove_object` removes an object with its data and the PGLab materials on it once nothing
else uses them; :func:`remove_unused` removes one data block nobody uses (a PGLab texture
material takes its PGLab texture images along).  Used directly or through
:func:`addon.guard.remove_later` (removed only after the guarded work succeeded).
"""
from __future__ import annotations

import bpy

__all__ = ["remove_unused", "remove_object", "PGLAB_MATERIAL_TAGS"]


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


#: custom properties that mark a material as made by PGLab (texture bake, image plane)
PGLAB_MATERIAL_TAGS = ("pglab_texture", "pglab_plane")


def _pglab_material(m) -> bool:
    return m is not None and any(m.get(tag) is not None for tag in PGLAB_MATERIAL_TAGS)


def remove_object(obj) -> None:
    """Remove an object, its data (mesh, camera …) and the PGLab materials on it (texture,
    image plane: :data:`PGLAB_MATERIAL_TAGS`) when nothing else uses them.  A material the user
    made is left to Blender (an orphan, not saved)."""
    data = obj.data
    mats = [s.material for s in getattr(obj, "material_slots", ())]
    mats += list(getattr(data, "materials", ()))
    mats = list(dict.fromkeys(m for m in mats if _pglab_material(m)))
    bpy.data.objects.remove(obj, do_unlink=True)
    remove_unused(data)
    for m in mats:
        remove_unused(m)
