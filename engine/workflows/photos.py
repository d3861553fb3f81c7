"""The photos of a project: one rule from image id to photo file, one loader.

Where a photo is (docs/project_format.md, "Photo paths")
--------------------------------------------------------
``Image.file`` holds the photo's path: absolute in memory (``pglab sfm`` records the photos it
was given), or relative to the project folder ``Project.path`` (as
:func:`engine.io.project_csv.write_project` stores it).  :func:`photo_path` tries, in order,

1. with an explicit ``image_dir`` (``--image-dir``, a photo folder given by the user):
   ``image_dir/<file>`` (a relative ``file`` that stays inside the folder, e.g. ``sub/a.jpg``),
   ``image_dir/<file name>``, ``image_dir/<id>``, ``image_dir/<id><ext>``;
2. ``file`` itself (absolute) or resolved against ``Project.path``;
3. the legacy places of older projects: ``PROJECT/images/<file>``, then
   ``PROJECT/images/<id>[<ext>]`` and ``PROJECT/<id>[<ext>]`` for the usual extensions
   :data:`IMAGE_EXTENSIONS`;

and raises ``InputError(<project>/images.csv, <line>, "file", "photo of <id> not found:
tried …")`` when none exists.

Pixels
------
:class:`Photos` reads the photos (JPEG, PNG, TIFF through :func:`engine.io.raster.read_image`;
the stored raster, no EXIF rotation: the engine's pixel frame) and gives

* :meth:`Photos.rgb`: ``(H, W, 3)`` uint8 (grey photos replicated, alpha dropped, 16-bit
  scaled by 1/257);
* :meth:`Photos.grey`: ``(H, W)`` float32 grey values on **0–255**, the one grey scale of the
  engine: ``0.299 R + 0.587 G + 0.114 B`` (ITU-R BT.601 luma weights, :func:`grey_from_rgb`);
* :meth:`Photos.pixels`: the stored raster as read (any channels / bit depth; orthophotos keep
  16-bit radiometry).

:func:`observation_colours` samples the colour of observed points (a sparse cloud's colours).

Masks
-----
:meth:`Photos.mask` gives the background mask of a photo, ``(H, W)`` bool at full resolution
(True = object), by :class:`engine.surface.masks.MaskOptions` ``mode``: ``none`` → None;
``files`` → the user's mask file beside the photo (``<photo>.mask.png`` or ODM's
``<stem>_mask.<ext>``, :func:`engine.io.masks.find_mask`; it must have the photo's size) or None
when there is none; ``auto`` → that file, else :func:`engine.surface.masks.auto_mask` of the
photo.  Masks are cached with the photos.  :func:`photo_mask` is the same rule for a photo file
(the SfM's ``auto_masker``, :func:`auto_masker`).

With ``max_side`` the photos are downscaled (Pillow bilinear) to that longest side.  Arrays
are cached in a least-recently-used cache bounded in bytes and are read-only.  An unreadable
file (empty, truncated, not an image, not a regular file, larger than
``engine.io.limits.MAX_BYTES["photo"]``) or a raster announcing more than
``engine.io.limits.MAX_PHOTO_PIXELS`` pixels (Pillow's decompression-bomb limit, TIFF
included; checked before decoding) raises ``InputError(<photo>, None, "file", …)``.
"""
from __future__ import annotations

import os
import threading
from collections import OrderedDict

import numpy as np

from ..errors import InputError
from ..io.exif import IMAGE_EXTENSIONS

__all__ = ["IMAGE_EXTENSIONS", "GREY_WEIGHTS", "DEFAULT_CACHE_BYTES", "photo_candidates", "photo_path",
           "grey_from_rgb", "rgb8", "Photos", "observation_colours", "photo_mask", "auto_masker"]

#: photo file name endings tried after ``<id>`` (each also in upper case)
#: weights of R, G, B in the one grey scale (0–255)
GREY_WEIGHTS = (0.299, 0.587, 0.114)
#: default bound of the photo cache [bytes]
DEFAULT_CACHE_BYTES = 1 << 30


def _images_csv(project) -> str:
    return os.path.join(project.path if project.path else "<project>", "images.csv")


def _with_extensions(name: str) -> list[str]:
    return [name] + [name + e for ext in IMAGE_EXTENSIONS for e in (ext, ext.upper())]


def photo_candidates(project, image_id: str, image_dir=None) -> list[str]:
    """Every path :func:`photo_path` tries for ``image_id``, in order (duplicates removed).

    Parameters
    ----------
    project : engine.project.Project
    image_id : str
    image_dir : str or os.PathLike, optional
        Explicit photo folder, tried first.
    """
    if image_id not in project.images:
        raise InputError(_images_csv(project), None, "image", f"unknown image '{image_id}'")
    file = project.images[image_id].file or ""
    root = os.fspath(project.path) if project.path else None
    cands: list[str] = []
    if image_dir:
        d = os.fspath(image_dir)
        if file and not os.path.isabs(file) and not os.path.normpath(file).startswith(os.pardir):
            cands.append(os.path.join(d, file))  # a sub-path inside the folder
        if file:
            cands.append(os.path.join(d, os.path.basename(file)))
        cands += [os.path.join(d, n) for n in _with_extensions(image_id)]
    if file:
        cands.append(file if os.path.isabs(file) or root is None else os.path.join(root, file))
        if root is not None and not os.path.isabs(file):
            cands.append(os.path.join(root, "images", file))
    if root is not None:
        for d in (os.path.join(root, "images"), root):
            cands += [os.path.join(d, n) for n in _with_extensions(image_id)]
    seen, out = set(), []
    for c in cands:
        key = os.path.normpath(c)
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out


def photo_path(project, image_id: str, image_dir=None) -> str:
    """The photo file of ``image_id`` by the one rule (module docstring); raises InputError.

    Returns
    -------
    str
        The first existing candidate of :func:`photo_candidates` (as built, not normalised).

    Raises
    ------
    InputError
        ``<project>/images.csv:<line>: file: photo of <id> not found: tried …`` (or ``image``:
        unknown image id).
    """
    cands = photo_candidates(project, image_id, image_dir)
    for c in cands:
        if os.path.isfile(c):
            return c
    shown = ", ".join(cands[:4]) + (f" (and {len(cands) - 4} more)" if len(cands) > 4 else "")
    line = getattr(project.images[image_id], "line", None)
    raise InputError(_images_csv(project), line, "file", f"photo of {image_id} not found: tried {shown}")


def grey_from_rgb(rgb) -> np.ndarray:
    """Grey values ``(H, W)`` float32 on 0–255 of an ``(H, W, 3)`` image (``0.299 R + 0.587 G + 0.114 B``).

    Computed in float32 channel by channel (the sample's arithmetic, bit for bit).  A grey
    ``(H, W)`` image is returned as float32 unchanged.
    """
    a = np.asarray(rgb)
    if a.ndim == 2:
        return a.astype(np.float32)
    a = a.astype(np.float32)
    wr, wg, wb = GREY_WEIGHTS
    return wr * a[..., 0] + wg * a[..., 1] + wb * a[..., 2]


def rgb8(pixels) -> np.ndarray:
    """``(H, W, 3)`` uint8 of a raster as read: grey replicated, alpha dropped, 16-bit / 257,
    other integer or float rasters rounded and clipped to 0–255."""
    a = np.asarray(pixels)
    if a.ndim == 3 and a.shape[2] in (1, 2):
        a = a[..., 0]
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] < 3:
        raise ValueError(f"expected an (H, W) or (H, W, C) raster, got shape {a.shape}")
    a = a[..., :3]
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if a.dtype == np.uint16:
        return np.round(a.astype(np.float32) / 257.0).astype(np.uint8)
    return np.clip(np.round(a.astype(np.float64)), 0, 255).astype(np.uint8)


def _read(path: str) -> np.ndarray:
    """The raster of a photo file; every failure as InputError naming the file.

    Only a regular file (``limits.MAX_BYTES["photo"]``) is opened and only a raster of at most
    ``limits.MAX_PHOTO_PIXELS`` pixels is decoded (:func:`engine.io.raster.read_image`).
    """
    from ..io import limits
    from ..io.raster import read_image
    if limits.check_regular_file(path, limits.MAX_BYTES["photo"], "photo file not found") == 0:
        raise InputError(path, None, "file", "not a readable image (empty file)")
    try:
        a = np.asarray(read_image(path))
    except InputError:
        raise
    except MemoryError:
        raise InputError(path, None, "file", "not a readable image (too large to decode in memory)") from None
    except Exception as e:  # noqa: BLE001 - decoders raise OSError, ValueError, SyntaxError, ...
        raise InputError(path, None, "file", f"not a readable image ({type(e).__name__}: {e})") from None
    if a.ndim not in (2, 3) or a.size == 0 or (a.ndim == 3 and a.shape[2] not in (1, 2, 3, 4)):
        raise InputError(path, None, "file", f"not a readable image (raster of shape {a.shape})")
    if a.dtype.kind not in "uif" or (a.dtype.kind == "f" and not np.all(np.isfinite(a))):
        raise InputError(path, None, "file", f"not a readable image (pixels of type {a.dtype}"
                                             f"{'' if a.dtype.kind != 'f' else ' with non-finite values'})")
    return a


def _resized(rgb: np.ndarray, max_side: int | None) -> np.ndarray:
    """``rgb`` downscaled (Pillow bilinear) so that its longest side is ``max_side`` (never up)."""
    if not max_side or max(rgb.shape[:2]) <= max_side:
        return rgb
    from PIL import Image as PILImage
    s = max_side / max(rgb.shape[:2])
    im = PILImage.fromarray(rgb)
    size = (max(1, round(rgb.shape[1] * s)), max(1, round(rgb.shape[0] * s)))
    return np.asarray(im.resize(size, PILImage.BILINEAR))


class _ByteCache:
    """Least-recently-used cache of arrays bounded by their total ``nbytes``."""

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.items: OrderedDict = OrderedDict()
        self.nbytes = 0
        self.lock = threading.Lock()

    def get(self, key):
        with self.lock:
            a = self.items.get(key)
            if a is not None:
                self.items.move_to_end(key)
            return a

    def put(self, key, a: np.ndarray) -> np.ndarray:
        a.setflags(write=False)
        if a.nbytes > self.max_bytes:
            return a
        with self.lock:
            old = self.items.pop(key, None)
            if old is not None:
                self.nbytes -= old.nbytes
            while self.items and self.nbytes + a.nbytes > self.max_bytes:
                _, dropped = self.items.popitem(last=False)
                self.nbytes -= dropped.nbytes
            self.items[key] = a
            self.nbytes += a.nbytes
        return a

    def clear(self):
        with self.lock:
            self.items.clear()
            self.nbytes = 0


class Photos:
    """The photos of a project by image id: the one lookup and the one loader (module docstring).

    Parameters
    ----------
    project : engine.project.Project
    image_dir : str or os.PathLike, optional
        Explicit photo folder tried first (``--image-dir``).
    max_side : int, optional
        Downscale :meth:`rgb` / :meth:`grey` to this longest side [px] (None: full size).
    cache_bytes : int
        Bound of the array cache [bytes] (shared by :meth:`scaled` views).

    Raises
    ------
    InputError
        ``image_dir`` given but not a folder; ``max_side`` < 1.
    """

    def __init__(self, project, image_dir=None, max_side: int | None = None,
                 cache_bytes: int = DEFAULT_CACHE_BYTES, *, _cache: _ByteCache | None = None,
                 _paths: dict | None = None):
        if image_dir and not os.path.isdir(image_dir):
            raise InputError(os.fspath(image_dir), None, "image_dir", "photo folder does not exist")
        if max_side is not None and int(max_side) < 1:
            raise InputError("<photos>", None, "max_side", f"{max_side}: must be a positive number of pixels")
        self.project = project
        self.image_dir = os.fspath(image_dir) if image_dir else None
        self.max_side = int(max_side) if max_side else None
        self._cache = _cache if _cache is not None else _ByteCache(cache_bytes)
        self._paths = _paths if _paths is not None else {}

    def scaled(self, max_side: int | None) -> "Photos":
        """The same photos at another ``max_side`` (sharing the lookup and the cache)."""
        return Photos(self.project, self.image_dir, max_side, _cache=self._cache, _paths=self._paths)

    def path(self, image_id: str) -> str:
        """The photo file of ``image_id`` (:func:`photo_path`, remembered)."""
        p = self._paths.get(image_id)
        if p is None:
            p = self._paths[image_id] = photo_path(self.project, image_id, self.image_dir)
        return p

    def paths(self, image_ids=None, oriented_only: bool = False) -> dict[str, str]:
        """``{image id: photo file}`` of ``image_ids`` (default all images); raises for a missing one."""
        ids = list(self.project.images) if image_ids is None else list(image_ids)
        if oriented_only:
            ids = [i for i in ids if self.project.images[i].oriented]
        return {i: self.path(i) for i in ids}

    def _cached(self, key, make):
        a = self._cache.get(key)
        if a is None:
            a = self._cache.put(key, np.asarray(make()))
        return a

    def pixels(self, image_id: str) -> np.ndarray:
        """The stored raster of the photo, full size, as read (``(H, W)`` or ``(H, W, C)``, its dtype)."""
        return self._cached(("pixels", image_id), lambda: _read(self.path(image_id)))

    def rgb(self, image_id: str) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB of the photo (at ``max_side``)."""
        def make():
            full = self._cache.get(("pixels", image_id))
            a = rgb8(full if full is not None else _read(self.path(image_id)))
            return _resized(a, self.max_side)
        return self._cached(("rgb", image_id, self.max_side), make)

    def grey(self, image_id: str) -> np.ndarray:
        """``(H, W)`` float32 grey values on 0–255 (:func:`grey_from_rgb` of :meth:`rgb`)."""
        return self._cached(("grey", image_id, self.max_side), lambda: grey_from_rgb(self.rgb(image_id)))

    def __call__(self, image_id: str) -> np.ndarray:
        """Same as :meth:`rgb` (a loader ``image id → array`` for the engine's stage functions)."""
        return self.rgb(image_id)

    def mask(self, image_id: str, options=None) -> np.ndarray | None:
        """The background mask of the photo at full resolution (module docstring, "Masks").

        Parameters
        ----------
        image_id : str
        options : engine.surface.masks.MaskOptions, optional
            ``mode`` and the :func:`~engine.surface.masks.auto_mask` parameters (default
            ``MaskOptions()``: the user's mask files).

        Returns
        -------
        numpy.ndarray or None
            ``(H, W)`` bool (read-only, cached), True = object; None = no mask for that photo
            (mode ``none``, or no mask file in mode ``files``).

        Raises
        ------
        InputError
            Bad options; an unreadable mask file or one of another size than the photo
            (``<mask>: size: …``); the photo's own errors.
        """
        from ..surface.masks import MaskOptions
        opt = options if options is not None else MaskOptions()
        key = ("mask", image_id, opt.key())
        if str(opt.mode) == "none":
            return None
        hit = self._cache.get(key)
        if hit is not None:
            return None if hit.ndim == 0 else hit
        full = self.scaled(None)
        m = photo_mask(self.path(image_id), opt, rgb=lambda: full.rgb(image_id))
        self._cache.put(key, np.asarray(False) if m is None else m)  # a 0-d entry remembers "no mask"
        return m

    def drop(self) -> None:
        """Empty the cache."""
        self._cache.clear()


def photo_mask(path, options, rgb=None) -> np.ndarray | None:
    """The background mask of the photo file ``path`` by ``options.mode`` (module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The photo.
    options : engine.surface.masks.MaskOptions
    rgb : callable, optional
        ``rgb() -> (H, W, 3) uint8`` of the photo at full size (default: read ``path``).

    Returns
    -------
    numpy.ndarray or None
        ``(H, W)`` bool, or None (mode ``none``; mode ``files`` without a mask file).
    """
    from ..io.masks import find_mask, photo_shape, read_mask
    from ..surface.masks import auto_mask
    opt = options.validate()
    if str(opt.mode) == "none":
        return None
    path = os.fspath(path)
    load = rgb if rgb is not None else (lambda: rgb8(_read(path)))
    found = find_mask(path)
    if found is not None:
        return read_mask(found, shape=photo_shape(path))
    if str(opt.mode) == "files":
        return None
    return auto_mask(load(), opt)


def auto_masker(options):
    """``photo path -> (H, W) bool`` automatic mask (:func:`engine.surface.masks.auto_mask` of the
    photo, the user's file not looked at): the ``auto_masker`` of
    :class:`engine.sfm.options.SfMOptions` in mask mode ``auto``."""
    from ..surface.masks import auto_mask
    opt = options.validate()

    def masker(path):
        return auto_mask(rgb8(_read(os.fspath(path))), opt)
    return masker


def observation_colours(project, photos: Photos, point_ids=None) -> dict[str, np.ndarray]:
    """The colour of observed points, sampled in the photo of each point's first observation.

    For every point (of ``point_ids``, default all) its first observation in
    ``project.observations`` is taken; the colour is the mean RGB of the 3 × 3 pixels around the
    pixel holding ``(u, v)`` (pixel ``(floor u, floor v)``, docs/conventions.md; the window is
    cut at the photo's edges, a position outside the photo takes the nearest edge pixel).
    Each photo is read once.  A photo that is missing or unreadable (``InputError``) leaves
    its points out.

    Parameters
    ----------
    project : engine.project.Project
    photos : Photos
        The photos of ``project`` (:meth:`Photos.rgb` at full size: ``max_side`` None, else the
        pixel positions do not match).
    point_ids : iterable of str, optional
        The points to colour.

    Returns
    -------
    dict
        ``{point id: (3,) float64 RGB on 0–255}``, grouped by photo (photos in the order of the
        first observations).
    """
    wanted = None if point_ids is None else set(point_ids)
    first = {}
    for o in project.observations:
        if (wanted is None or o.point in wanted) and o.point not in first:
            first[o.point] = o
    by_image: dict[str, list] = {}
    for pid, o in first.items():
        by_image.setdefault(o.image, []).append((pid, o.uv))
    out = {}
    for iid, rows in by_image.items():
        if iid not in project.images:
            continue
        try:
            a = photos.rgb(iid)
        except InputError:
            continue
        H, W = a.shape[:2]
        for pid, uv in rows:
            c = int(np.clip(np.floor(uv[0]), 0, W - 1))
            r = int(np.clip(np.floor(uv[1]), 0, H - 1))
            out[pid] = a[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2].reshape(-1, 3).mean(axis=0)
    return out
