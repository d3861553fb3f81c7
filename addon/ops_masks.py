"""Masks in the add-on: the scene's mask mode and ``pglab.preview_mask``.

The mask mode (``scene.pglab.settings.mask_mode``: ``none``, ``files`` — the user's
``<photo>.mask.png`` beside each photo —, ``auto`` — those files, else an automatic background
mask) is the engine's :class:`engine.surface.masks.MaskMode` (items and default from there); the
SfM of ``pglab.orient`` gets it (no features in the background).

``pglab.preview_mask`` shows the mask of a photo (default the active one of the image list) as
an image datablock "PGLab Mask <id>" (tagged ``img["pglab_mask"] = <id>``, packed, reused on
the next preview of that photo): the photo where it is object, darkened and tinted red where it
is background, at most :data:`PREVIEW_SIDE` px on its longer side; an open Image Editor shows
it.  The mask is computed by the engine (:meth:`engine.workflows.photos.Photos.mask`) before
any Blender data is touched, under the one guarded runner: a failure (no photo, no mask in
mode ``files``, a bad mask file) reports the engine's message and leaves the scene unchanged.
"""
from __future__ import annotations

import bpy
from bpy.props import StringProperty
from bpy.types import Operator

from .engine.options import choices, option_default
from .engine.surface.masks import MaskMode, MaskOptions
from .guard import UserError, guarded

__all__ = ["MASK_ITEMS", "MASK_DEFAULT", "PREVIEW_SIDE", "PGLAB_OT_preview_mask", "mask_options", "preview_pixels"]

_DESCRIPTIONS = {"none": "No masks: every pixel is used",
                 "files": "The user's mask beside each photo (<photo>.mask.png, black = background)",
                 "auto": "The user's mask files, else an automatic mask of a uniform or dark background"}
#: the mask modes (the engine's MaskMode, in its order)
MASK_ITEMS = [(m, m.capitalize(), _DESCRIPTIONS.get(m, m)) for m in choices(MaskMode)]
#: the engine's default mode
MASK_DEFAULT = str(option_default(MaskOptions, "mode"))
#: longer side of the preview image [px]
PREVIEW_SIDE = 1024
#: background tint of the preview (RGB 0–1) and the share of the photo kept there
_TINT, _KEEP = (0.8, 0.05, 0.05), 0.3


def mask_options(scene) -> MaskOptions:
    """The engine's mask options of the scene (its mode; the automatic mask's defaults)."""
    return MaskOptions(mode=scene.pglab.settings.mask_mode).validate()


def preview_pixels(rgb, mask):
    """The preview ``(h, w, 4)`` float32 RGBA 0–1, rows top to bottom: ``rgb`` ``(h, w, 3)``
    uint8 where ``mask`` (any size, scaled nearest-neighbour to ``rgb``) is True, darkened and
    tinted where it is False."""
    import numpy as np
    h, w = rgb.shape[:2]
    H, W = mask.shape
    rows = np.minimum((np.arange(h) + 0.5) * H / h, H - 1).astype(int)
    cols = np.minimum((np.arange(w) + 0.5) * W / w, W - 1).astype(int)
    m = mask[rows[:, None], cols[None, :]]
    out = np.ones((h, w, 4), dtype=np.float32)
    c = rgb.astype(np.float32) / 255.0
    out[..., :3] = np.where(m[..., None], c, _KEEP * c + (1 - _KEEP) * np.asarray(_TINT, np.float32))
    return out, float(m.mean())


def _show(context, img) -> None:
    """Show ``img`` in the open Image Editors (none in background mode)."""
    screen = getattr(context, "screen", None)
    for area in (screen.areas if screen is not None else ()):
        if area.type == 'IMAGE_EDITOR':
            area.spaces.active.image = img


class PGLAB_OT_preview_mask(Operator):
    """Show the background mask of the active photo (mask mode of the scene) as an image"""

    bl_idname = "pglab.preview_mask"
    bl_label = "Preview Mask"
    bl_options = {'REGISTER', 'UNDO'}

    image: StringProperty(name="Photo", default="",
                          description="Image id of the photo (empty: the active photo of the image list)")

    def _image_id(self, context) -> str:
        pg = context.scene.pglab
        if self.image:
            if self.image not in pg.images:
                raise UserError(f"Unknown photo {self.image!r}")
            return self.image
        if not len(pg.images):
            raise UserError("No photos in the scene: import photos (1 Images) or a project first")
        return pg.images[min(max(pg.active_image_index, 0), len(pg.images) - 1)].name

    def _run(self, context):
        import numpy as np

        from .scene_project import scene_photos
        iid = self._image_id(context)
        opts = mask_options(context.scene)
        photos = scene_photos(context.scene)
        mask = photos.mask(iid, opts)  # the engine's errors name the photo / mask file
        if mask is None:
            if opts.mode == MaskMode.NONE:
                raise UserError("Mask mode is None: choose Files or Auto to preview a mask")
            import os

            from .engine.io.masks import mask_candidates
            raise UserError(f"No mask file for {iid}: put {os.path.basename(mask_candidates(photos.path(iid))[0])} "
                            "beside its photo (black = background), or choose Auto for an automatic mask")
        rgb = photos.scaled(PREVIEW_SIDE).rgb(iid)
        px, share = preview_pixels(np.asarray(rgb), np.asarray(mask))
        h, w = px.shape[:2]
        # Blender data only from here on (the engine work has succeeded)
        name = f"PGLab Mask {iid}"
        img = next((i for i in bpy.data.images if i.get("pglab_mask") == iid), None)
        if img is None:
            img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=False)
            img["pglab_mask"] = iid
        elif tuple(img.size) != (w, h):
            img.scale(w, h)
        img.pixels.foreach_set(np.ascontiguousarray(px[::-1]).ravel())  # Blender rows: bottom first
        img.update()
        img.pack()
        _show(context, img)
        return f"Mask of {iid} ({opts.mode}): {share:.0%} object, shown as image '{img.name}'"

    def execute(self, context):
        return guarded(self, context, lambda: self._run(context))
