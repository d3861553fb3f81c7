"""Where the .blend finds its photos: paths relative to the .blend, found again after a move,
and photos packed into the file.

A photo of the project is recorded twice in the .blend: as the image item's ``filepath``
(``scene.pglab.images[i].filepath``, what the engine reads) and as the Blender image (a
``bpy.types.Image`` tagged ``img["pglab_image"] = <image id>``, the camera background, the
Image Editor).  Both are kept **relative to the .blend** (``//photos/IMG_1.jpg``) whenever the
.blend has been saved and the photo is on the same drive:

* :func:`stored_path` is the form written to the image item (by
  :func:`addon.scene_project.store_project`), :func:`load_photo` loads or reuses the tagged
  Blender image and gives it the same relative path;
* when the .blend is saved (:func:`register` adds a ``save_pre`` handler) every item path is
  rewritten relative to the file being written, so *Save As* into another folder and the first
  save of a new file keep the photos found; Blender itself does the same for the images (it
  remaps relative image paths on *Save As* and makes them all relative at the first save);
  a copy (*Save Copy*) or a failed save puts the item paths back afterwards;
* :func:`resolve` is the one lookup: the item's path, else the path of its tagged Blender
  image (Blender keeps that one up to date), else — for a packed image — the packed bytes
  written once to a file under :func:`extract_dir` (Blender's session temporary folder), so
  the engine reads a packed photo exactly as it was imported;
* :func:`pack_photos` (operator ``pglab.pack_photos``, ``addon.api.pack_photos``) packs every
  photo of the project into the .blend: the file then holds its photos and still resolves them
  when the photo folder is moved or deleted.  All or nothing: a photo that cannot be found is
  named before anything is packed, and a failure while packing unpacks what this run packed.

Moving the folder of the .blend together with its photos (``site/survey.blend`` and
``site/photos/``) therefore keeps every photo; moving the .blend alone keeps them through the
tagged images only when the photos stay where the relative path points, and always when they
are packed.
"""
from __future__ import annotations

import os

import bpy
from bpy.app.handlers import persistent
from bpy.types import Operator

from .guard import UserError, guarded

__all__ = ["stored_path", "absolute", "load_photo", "tagged_images", "resolve", "extract_dir", "pack_photos",
           "PGLAB_OT_pack_photos", "register", "unregister"]

#: folder for the files of packed photos (None: ``<Blender's session temp folder>/pglab_packed``)
EXTRACT_DIR: str | None = None


def absolute(path: str) -> str:
    """``path`` (``//`` relative to the .blend, or absolute) as a normalised absolute path."""
    return os.path.normpath(os.path.abspath(bpy.path.abspath(path))) if path else ""


def _relative_to(path: str, blend_file: str) -> str:
    """``path`` relative to the folder of ``blend_file`` (``//…``); absolute when there is no
    such file yet or the two are on different drives."""
    path = absolute(path)
    if not blend_file:
        return path
    try:
        return bpy.path.relpath(path, start=os.path.dirname(os.path.abspath(blend_file)))
    except ValueError:  # another drive (Windows)
        return path


def stored_path(path: str) -> str:
    """The form of a photo path kept in the .blend: relative (``//…``) once the .blend has
    been saved, absolute before."""
    return _relative_to(path, bpy.data.filepath)


def tagged_images(image_id: str):
    """The Blender images of a project image (``img["pglab_image"] == image_id``)."""
    return [img for img in bpy.data.images if img.get("pglab_image") == image_id]


def extract_dir() -> str:
    """The folder the packed photos are written to for the engine (see :data:`EXTRACT_DIR`)."""
    import tempfile
    return EXTRACT_DIR or os.path.join(bpy.app.tempdir or tempfile.gettempdir(), "pglab_packed")


def _safe(name: str) -> str:
    return "".join(c if (c.isalnum() or c in "-_.") else "_" for c in name) or "image"


def _unpacked_file(img) -> str:
    """The file holding the packed bytes of ``img`` (written when missing or of another size)."""
    packed = img.packed_file
    base = os.path.basename(bpy.path.abspath(img.filepath)) if img.filepath else ""
    path = os.path.join(extract_dir(), _safe(img.name), _safe(base or img.name))
    if not (os.path.isfile(path) and os.path.getsize(path) == packed.size):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.part"
        with open(tmp, "wb") as fh:
            fh.write(packed.data)  # (a copy of the bytes: read only when the file is written)
        os.replace(tmp, path)
    return path


def resolve(image_item) -> str | None:
    """The photo file of an image item of ``scene.pglab.images`` on disk, or None.

    In order: the item's ``filepath``; the file of a Blender image tagged with the item's id;
    the packed bytes of such an image, as a file under :func:`extract_dir`.
    """
    p = absolute(image_item.filepath)
    if p and os.path.isfile(p):
        return p
    images = tagged_images(image_item.name)
    for img in images:
        p = absolute(img.filepath)
        if p and os.path.isfile(p):
            return p
    for img in images:
        if img.packed_file is not None:
            return _unpacked_file(img)
    return None


def _is_file_of(img, path: str) -> bool:
    path = os.path.normpath(os.path.abspath(path))
    if img.filepath and absolute(img.filepath) == path:
        return True
    return img.packed_file is not None and os.path.normpath(_unpacked_file(img)) == path


def load_photo(path: str, image_id: str):
    """The Blender image of the photo ``path`` of image ``image_id``: its tagged image when that
    holds this file (or its packed bytes), else the image loaded (or reused) by Blender, tagged
    and given the relative path of :func:`stored_path`.  Raises RuntimeError for a file
    Blender cannot read."""
    for img in tagged_images(image_id):
        if _is_file_of(img, path):
            return img
    img = bpy.data.images.load(path, check_existing=True)
    img["pglab_image"] = image_id
    if img.packed_file is None and img.library is None and not img.filepath.startswith("//"):
        img.filepath_raw = stored_path(path)  # the same file: nothing is reloaded
    return img


# ============================================================================ pack
def _pack(img) -> None:
    img.pack()


def pack_photos(scene) -> dict:
    """Pack every photo of the scene's project into the .blend (see the module docstring).

    Returns
    -------
    dict
        ``{"packed": n newly packed, "already": n packed before, "images": n project images}``.
    """
    items = list(scene.pglab.images)
    if not items:
        raise UserError("the scene has no photos to pack (import images or a project first)")
    from .scene_project import photo_path
    todo, missing = [], []
    for item in items:
        packed = [img for img in tagged_images(item.name) if img.packed_file is not None]
        if packed:
            todo.append((item.name, packed[0], None))
            continue
        path = photo_path(scene, item)
        (todo.append((item.name, None, path)) if path else missing.append(item.name))
    if missing:
        more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
        raise UserError(f"photo file not found for {', '.join(missing[:5])}{more}: relink or re-import them first")
    done, already = [], 0
    try:
        for iid, img, path in todo:
            if img is not None:
                already += 1
                continue
            img = load_photo(path, iid)
            if img.packed_file is not None:
                already += 1
                continue
            done.append(img)  # unpacked until now: rolled back if anything fails from here
            _pack(img)
    except BaseException:
        for img in done:  # all or nothing: unpack what this run packed (the file path is kept)
            if img.packed_file is not None:
                img.unpack(method='REMOVE')
        raise
    return {"packed": len(done), "already": already, "images": len(items)}


class PGLAB_OT_pack_photos(Operator):
    """Pack the project's photos into the .blend file (found again after the photo folder is moved or deleted)"""

    bl_idname = "pglab.pack_photos"
    bl_label = "Pack Photos"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        def work():
            n = pack_photos(context.scene)
            return f"Packed {n['packed']} photos into the .blend ({n['already']} were packed already)"

        return guarded(self, context, work)


# ============================================================================ save handlers
_PENDING: list = []  # (target file, [(item, previous path)]) of the save in progress


@persistent
def _save_pre(filepath="", *args):
    """Before a save: every image item path relative to the file being written."""
    target = filepath if isinstance(filepath, str) else ""
    changed = []
    if target:
        for scene in bpy.data.scenes:
            pg = getattr(scene, "pglab", None)
            for item in (pg.images if pg is not None else ()):
                if item.filepath:
                    new = _relative_to(item.filepath, target)
                    if new != item.filepath:
                        changed.append((scene.name, item.name, item.filepath))
                        item.filepath = new
    _PENDING[:] = [(target, changed)]


def _put_back():
    for target, changed in _PENDING:
        for scene_name, iid, old in changed:
            scene = bpy.data.scenes.get(scene_name)
            item = scene.pglab.images.get(iid) if scene is not None else None
            if item is not None:
                item.filepath = old
    _PENDING.clear()


@persistent
def _save_post(filepath="", *args):
    """After a save: a copy (the open file is still the old one) gets its item paths back."""
    target = next((t for t, _ in _PENDING), "")
    if target and os.path.normpath(os.path.abspath(bpy.data.filepath or "")) != os.path.normpath(
            os.path.abspath(target)):
        _put_back()
    _PENDING.clear()


@persistent
def _save_post_fail(filepath="", *args):
    _put_back()


_HANDLERS = (("save_pre", _save_pre), ("save_post", _save_post), ("save_post_fail", _save_post_fail))


def register():
    """Add the save handlers (once)."""
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name, None)
        if lst is not None and fn not in lst:
            lst.append(fn)


def unregister():
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name, None)
        while lst is not None and fn in lst:
            lst.remove(fn)
