"""User masks of photos: their file names, the reader and the writer of COLMAP's mask folder.

A mask is a numpy bool array ``(H, W)`` at the photo's full resolution: True = object pixel
(used), False = background (ignored by feature extraction, dense matching, fusion and texturing).

Files (the COLMAP / ODM conventions)
------------------------------------
Beside a photo ``IMG_1.JPG`` its mask is ``IMG_1.JPG.mask.png`` (COLMAP's naming with the
``.mask`` infix, as in OpenMVS / Meshroom exports) or ``IMG_1_mask.JPG`` / ``IMG_1_mask.png``
(ODM's ``<stem>_mask.<ext>``), tried in that order (:func:`mask_candidates`).  In the file,
**black (0) = background**, any other value = object, in every channel layout: 8-bit grey, grey
+ alpha, RGB, RGBA (the alpha channel is ignored; a pixel is background when all its colour
channels are 0), 16-bit grey, palette and 1-bit PNGs.  JPEG masks (lossy: their black is not
exactly 0) count a pixel as background below half the full scale (value < 128).

The reader shares the photo loader's limits (``engine.io.limits.MAX_BYTES["photo"]`` and
``MAX_PHOTO_PIXELS``, checked before decoding, :func:`engine.io.raster.read_image`); every bad
file is ``InputError(<mask>, None, field, problem)``: field ``file`` for a missing, empty,
truncated, undecodable or too large file, ``size`` for a mask whose size is not the photo's.

:class:`MaskMode` (which masks are used) lives here, the lowest layer that needs it
(:class:`engine.sfm.options.SfMOptions` and :mod:`engine.surface.masks` both use it).
"""
from __future__ import annotations

import os
from enum import StrEnum

import numpy as np

from ..errors import InputError

__all__ = ["MaskMode", "MASK_SUFFIX", "mask_candidates", "find_mask", "is_mask_file", "without_masks", "photo_shape", "read_mask",
           "write_mask"]

#: suffix of the COLMAP-style mask beside a photo: ``<photo>.mask.png``
MASK_SUFFIX = ".mask.png"
#: ODM's mask name: ``<stem>_mask<ext>``
_ODM_INFIX = "_mask"


class MaskMode(StrEnum):
    """Which masks a stage uses."""

    NONE = "none"    #: no masks: every pixel is used
    FILES = "files"  #: the user's mask files (:func:`find_mask`) where they exist, no mask elsewhere
    AUTO = "auto"    #: the user's mask files where they exist, automatic background masks elsewhere


def mask_candidates(photo_path) -> list[str]:
    """The mask files tried for a photo, in order.

    Parameters
    ----------
    photo_path : str or os.PathLike
        The photo, e.g. ``/data/IMG_1.JPG``.

    Returns
    -------
    list of str
        ``IMG_1.JPG.mask.png``, ``IMG_1_mask.JPG``, ``IMG_1_mask.png`` (in the photo's folder;
        the last one only when the photo is not a PNG itself).
    """
    p = os.fspath(photo_path)
    stem, ext = os.path.splitext(p)
    out = [p + MASK_SUFFIX, stem + _ODM_INFIX + ext]
    if ext.lower() != ".png":
        out.append(stem + _ODM_INFIX + ".png")
    return out


def find_mask(photo_path) -> str | None:
    """The first existing file of :func:`mask_candidates`, else None."""
    for c in mask_candidates(photo_path):
        if os.path.isfile(c):
            return c
    return None


def is_mask_file(path, others=()) -> bool:
    """True if ``path`` is a mask of another photo: it ends with :data:`MASK_SUFFIX`, or it is
    ``<stem>_mask.<ext>`` and one of ``others`` (paths or names, same folder convention) is a
    photo whose candidates include it.  A folder listing uses this to leave masks out."""
    p = os.fspath(path)
    if p.lower().endswith(MASK_SUFFIX):
        return True
    stem = os.path.splitext(p)[0]
    if not stem.endswith(_ODM_INFIX):
        return False
    return any(p in mask_candidates(o) for o in others if os.fspath(o) != p)


def photo_shape(photo_path) -> tuple[int, int]:
    """``(H, W)`` of a photo [px] from its header (Pillow), else from its decoded raster
    (:func:`engine.io.raster.read_image`: TIFF variants Pillow cannot open); InputError as there."""
    from PIL import Image as PILImage
    from .raster import read_image
    path = os.fspath(photo_path)
    try:
        with PILImage.open(path) as im:
            return int(im.size[1]), int(im.size[0])
    except Exception:  # noqa: BLE001 - let the photo reader decide (and name the problem)
        return tuple(int(s) for s in np.asarray(read_image(path)).shape[:2])


def without_masks(names) -> list:
    """``names`` (file names of one folder) without the masks of the photos among them
    (:func:`is_mask_file`), order kept: the photos of a folder listing."""
    names = list(names)
    return [n for n in names if not is_mask_file(n, names)]


def read_mask(path, shape=None) -> np.ndarray:
    """Read a mask file (module docstring): True = object, False = background.

    Parameters
    ----------
    path : str or os.PathLike
        PNG (8/16-bit grey, grey + alpha, RGB, RGBA, palette, 1-bit), or another raster the photo
        loader reads (JPEG: threshold 128).
    shape : (int, int), optional
        ``(H, W)`` of the photo [px]: the mask must have exactly this size.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.

    Raises
    ------
    InputError
        ``(path, None, "file", …)`` missing, not a regular file, empty, truncated, not an image,
        larger than the photo limits; ``(path, None, "size", …)`` not ``shape``.
    """
    from .raster import read_image
    path = os.fspath(path)
    try:
        a = np.asarray(read_image(path))
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - read_image converts the decoder's errors; anything left is a bad file
        raise InputError(path, None, "file", f"not a readable mask ({type(e).__name__}: {e})") from None
    if a.ndim == 3 and a.shape[2] in (2, 4):
        a = a[..., :-1]  # the alpha channel is not part of the mask
    if a.ndim == 3 and a.shape[2] in (1, 3):
        a = a.max(axis=2)
    if a.ndim != 2 or a.size == 0 or a.dtype.kind not in "uifb":
        raise InputError(path, None, "file", f"not a readable mask (raster of shape {a.shape}, type {a.dtype})")
    if shape is not None:
        H, W = (int(s) for s in tuple(shape)[:2])
        if a.shape != (H, W):
            raise InputError(path, None, "size", f"mask of {a.shape[1]} × {a.shape[0]} px, the photo is "
                                                 f"{W} × {H} px (a mask has the photo's full size)")
    if a.dtype.kind == "f":
        a = np.nan_to_num(a, nan=0.0)
    if path.lower().endswith((".jpg", ".jpeg")):
        return a >= 128  # 8-bit JPEG
    return a > 0


def write_mask(path, mask) -> str:
    """Write ``mask`` ``(H, W)`` bool as an 8-bit grey PNG (0 = background, 255 = object), the
    file COLMAP's ``ImageReaderOptions.mask_path`` expects; parent folders are created.

    Returns
    -------
    str
        ``path``.
    """
    from PIL import Image as PILImage
    path = os.fspath(path)
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"a mask is (H, W), got shape {m.shape}")
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    PILImage.fromarray(np.where(m, 255, 0).astype(np.uint8)).save(path, format="PNG")
    return path
