"""Photos of the .blend (addon/photo_links.py): stored relative to the .blend, found after the
folder of the .blend and its photos is moved, after *Save As* elsewhere and in a saved copy;
packed into the .blend (``pglab.pack_photos``) they are found after the photo folder is
deleted, byte for byte; packing is all or nothing.

Every scenario reads the photos the way the engine does (``addon.scene_project.scene_photos``:
the engine's one photo loader on the scene's photo paths) and compares the pixels with the
photo as written.
"""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon import _exif_jpeg  # noqa: E402

IDS = ("DSC_0.jpg", "DSC_1.jpg", "DSC_2.jpg")


def _site(root):
    """``root/site/photos/DSC_k.jpg`` (three EXIF photos of random pixels); their bytes."""
    folder = root / "site" / "photos"
    folder.mkdir(parents=True)
    from PIL import Image as PILImage
    rng = np.random.default_rng(3)
    out = {}
    for iid in IDS:
        _exif_jpeg(folder / iid, size=(64, 48))
        exif = PILImage.open(folder / iid).getexif()  # the camera of the photo, with other pixels
        PILImage.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(folder / iid, exif=exif)
        out[iid] = (folder / iid).read_bytes()
    return folder, out


def _engine_pixels(scene):
    """The photos as the engine reads them from the scene's paths: ``{id: (path, grey (H, W))}``."""
    from addon.scene_project import photo_project, scene_photos
    files = {iid: im.file for iid, im in photo_project(scene).images.items()}
    photos = scene_photos(scene)
    return {iid: (files[iid], np.asarray(photos.grey(iid))) for iid in IDS}


def _assert_photos_found(scene, inside, reference):
    got = _engine_pixels(scene)
    for iid in IDS:
        path, grey = got[iid]
        assert os.path.isfile(path) and str(path).startswith(str(inside)), (iid, path)
        assert grey.shape == (48, 64)
        np.testing.assert_array_equal(grey, reference[iid])  # exactly the same photo


def _import(folder):
    from addon import api
    api.import_images(folder)


def test_move_the_blend_folder_with_its_photos(blender, tmp_path):
    from addon import api
    folder, raw = _site(tmp_path)
    _import(folder)
    scene = bpy.context.scene
    ref = {iid: g for iid, (_, g) in _engine_pixels(scene).items()}
    assert all(os.path.isabs(it.filepath) for it in scene.pglab.images)  # not saved yet: absolute
    api.save(tmp_path / "site" / "survey.blend")
    pg = bpy.context.scene.pglab
    assert [it.filepath for it in pg.images] == [f"//photos/{iid}" for iid in IDS]
    imgs = {img["pglab_image"]: img for img in bpy.data.images if img.get("pglab_image")}
    assert sorted(imgs) == list(IDS) and all(imgs[i].filepath == f"//photos/{i}" for i in IDS)
    api.save(tmp_path / "site" / "survey.blend")  # saved again in place: unchanged
    assert [it.filepath for it in bpy.context.scene.pglab.images] == [f"//photos/{iid}" for iid in IDS]
    shutil.move(str(tmp_path / "site"), str(tmp_path / "moved"))
    api.open(tmp_path / "moved" / "survey.blend")
    _assert_photos_found(bpy.context.scene, tmp_path / "moved" / "photos", ref)
    cam = bpy.data.objects["DSC_1.jpg"].data
    assert os.path.normpath(bpy.path.abspath(cam.background_images[0].image.filepath)) == \
        str(tmp_path / "moved" / "photos" / "DSC_1.jpg")


def test_import_into_a_saved_blend_stores_relative_paths(blender, tmp_path):
    from addon import api
    folder, _ = _site(tmp_path)
    api.save(tmp_path / "site" / "survey.blend")
    _import(folder)
    pg = bpy.context.scene.pglab
    assert [it.filepath for it in pg.images] == [f"//photos/{iid}" for iid in IDS]
    assert sorted(img.filepath for img in bpy.data.images if img.get("pglab_image")) == \
        [f"//photos/{iid}" for iid in IDS]


def test_save_as_elsewhere_and_save_copy_keep_the_photos(blender, tmp_path):
    from addon import api
    folder, _ = _site(tmp_path)
    api.save(tmp_path / "site" / "survey.blend")
    _import(folder)
    ref = {iid: g for iid, (_, g) in _engine_pixels(bpy.context.scene).items()}
    other = tmp_path / "elsewhere" / "deep"
    api.save(other / "survey2.blend")  # Save As into another folder, the photos stay
    pg = bpy.context.scene.pglab
    assert [it.filepath for it in pg.images] == [f"//../../site/photos/{iid}" for iid in IDS]
    _assert_photos_found(bpy.context.scene, folder, ref)
    # a copy: the open file keeps its paths, the copy has paths relative to itself
    copy = tmp_path / "copies" / "c.blend"
    copy.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(copy), copy=True)
    assert os.path.normpath(bpy.data.filepath) == str(other / "survey2.blend")
    assert [it.filepath for it in bpy.context.scene.pglab.images] == [f"//../../site/photos/{iid}" for iid in IDS]
    api.open(copy)
    assert [it.filepath for it in bpy.context.scene.pglab.images] == [f"//../site/photos/{iid}" for iid in IDS]
    _assert_photos_found(bpy.context.scene, folder, ref)


def test_stale_item_path_falls_back_to_the_blender_image(blender, tmp_path):
    """An item path that no longer points at the photo (edited, or written by an older
    version) is backed by the path of the photo's Blender image, which Blender maintains."""
    from addon import api
    folder, _ = _site(tmp_path)
    _import(folder)
    ref = {iid: g for iid, (_, g) in _engine_pixels(bpy.context.scene).items()}
    api.save(tmp_path / "site" / "survey.blend")
    shutil.move(str(tmp_path / "site"), str(tmp_path / "moved"))  # the file column (absolute) is stale too
    api.open(tmp_path / "moved" / "survey.blend")
    for it in bpy.context.scene.pglab.images:
        it.filepath = "//nowhere/" + it.name
    _assert_photos_found(bpy.context.scene, tmp_path / "moved" / "photos", ref)


def test_packed_photos_resolve_after_the_photo_folder_is_deleted(blender, tmp_path, monkeypatch):
    import addon.photo_links as pl
    from addon import api
    monkeypatch.setattr(pl, "EXTRACT_DIR", str(tmp_path / "unpacked"))
    folder, raw = _site(tmp_path)
    _import(folder)
    ref = {iid: g for iid, (_, g) in _engine_pixels(bpy.context.scene).items()}
    n_images = len(bpy.data.images)
    api.pack_photos()
    assert bpy.context.scene.pglab.status == "Packed 3 photos into the .blend (0 were packed already)"
    imgs = [img for img in bpy.data.images if img.get("pglab_image")]
    assert len(imgs) == 3 and all(img.packed_file is not None for img in imgs)
    assert {img["pglab_image"]: bytes(img.packed_file.data) for img in imgs} == raw  # the files, unchanged
    api.pack_photos()
    assert bpy.context.scene.pglab.status == "Packed 0 photos into the .blend (3 were packed already)"
    api.save(tmp_path / "site" / "survey.blend")
    shutil.rmtree(folder)
    api.open(tmp_path / "site" / "survey.blend")
    scene = bpy.context.scene
    _assert_photos_found(scene, tmp_path / "unpacked", ref)
    for iid in IDS:  # the engine reads the packed bytes, byte for byte
        from addon.scene_project import photo_project
        assert open(photo_project(scene).images[iid].file, "rb").read() == raw[iid]
    # the scene is rebuilt from the packed photos: no second image of a photo
    from addon.scene_project import project_from_scene, update_objects
    update_objects(scene, project_from_scene(scene))
    assert len(bpy.data.images) == n_images
    assert bpy.data.objects["DSC_2.jpg"].data.background_images[0].image.packed_file is not None


def test_pack_with_a_missing_photo_packs_nothing(blender, tmp_path):
    from addon import api
    folder, _ = _site(tmp_path)
    _import(folder)
    for img in [img for img in bpy.data.images if img.get("pglab_image") == "DSC_1.jpg"]:
        bpy.data.images.remove(img)
    os.remove(folder / "DSC_1.jpg")
    with pytest.raises(api.OperatorError, match=r"photo file not found for DSC_1\.jpg"):
        api.pack_photos()
    assert not [img for img in bpy.data.images if img.packed_file is not None]


def test_pack_failure_unpacks_what_it_packed(blender, tmp_path, monkeypatch):
    import addon.photo_links as pl
    from addon import api
    folder, _ = _site(tmp_path)
    _import(folder)
    real, calls = pl._pack, []

    def pack_two_then_fail(img):
        real(img)
        calls.append(img.name)
        if len(calls) == 2:
            raise MemoryError("injected failure")
    monkeypatch.setattr(pl, "_pack", pack_two_then_fail)
    with pytest.raises(api.OperatorError, match="MemoryError: injected failure"):
        api.pack_photos()
    assert len(calls) == 2 and not [img for img in bpy.data.images if img.packed_file is not None]
    assert all(os.path.isfile(bpy.path.abspath(img.filepath)) for img in bpy.data.images if img.get("pglab_image"))


def test_no_photos_to_pack(blender):
    from addon import api
    with pytest.raises(api.OperatorError, match="no photos to pack"):
        api.pack_photos()


def test_stored_path_and_handlers(blender, tmp_path):
    import addon.photo_links as pl
    p = str(tmp_path / "a" / "b.jpg")
    assert pl.stored_path(p) == p  # unsaved .blend: absolute
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "x.blend"))
    assert pl.stored_path(p) == "//" + os.path.join("a", "b.jpg")
    assert pl.absolute("//a/b.jpg") == p
    assert pl._save_pre in bpy.app.handlers.save_pre and pl._save_post_fail in bpy.app.handlers.save_post_fail
    import addon_utils
    addon_utils.disable("addon", default_set=True)
    assert not [h for h in bpy.app.handlers.save_pre if getattr(h, "__module__", "").endswith("photo_links")]
    addon_utils.enable("addon", default_set=True)
    assert [h for h in bpy.app.handlers.save_pre if getattr(h, "__module__", "").endswith("photo_links")]
