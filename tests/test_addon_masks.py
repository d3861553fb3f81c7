"""Issue 15 item 1 — masks in the add-on (pip ``bpy``): the scene's mask mode (the engine's
items and default), ``pglab.preview_mask`` on the active photo (user mask file, automatic mask),
the orient operator's SfM options carrying the mode, and failures leaving the scene unchanged."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")

from test_addon_guard import _assert_same, _scene_state  # noqa: E402


def _disc_photo(path, H=120, W=160, seed=3):
    """A textured disc on a dark noisy background → the truth mask ``(H, W)``."""
    from PIL import Image as PILImage
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    truth = (xx - 85) ** 2 + (yy - 60) ** 2 <= 40 ** 2
    img = rng.normal(10.0, 4.0, (H, W, 3))
    img[truth] = 150 + 50 * np.sin(xx[truth] / 3.0)[:, None] + rng.normal(0, 8, (int(truth.sum()), 3))
    PILImage.fromarray(np.clip(np.round(img), 0, 255).astype(np.uint8)).save(path)
    return truth


@pytest.fixture
def photos(blender, tmp_path):
    from addon import api
    folder = tmp_path / "photos"
    folder.mkdir()
    truths = {f"{n}.png": _disc_photo(folder / f"{n}.png", seed=i) for i, n in enumerate(("IMG_1", "IMG_2"))}
    from engine.io.masks import write_mask
    user = np.zeros((120, 160), dtype=bool)
    user[:, :80] = True
    write_mask(folder / "IMG_2.png.mask.png", user)  # a user mask beside the second photo
    api.import_images(folder)
    return folder, truths, user


def _state():
    bpy.context.view_layer.update()
    return _scene_state()


def test_mask_mode_property_is_the_engines(blender):
    from engine.options import choices, option_default
    from engine.sfm.options import SfMOptions
    from engine.surface.masks import MaskMode, MaskOptions
    settings = bpy.types.Scene.bl_rna.properties["pglab"].fixed_type.properties["settings"].fixed_type
    prop = settings.properties["mask_mode"]
    assert [i.identifier for i in prop.enum_items] == choices(MaskMode)
    assert prop.default == str(option_default(MaskOptions, "mode"))
    orient = bpy.ops.pglab.orient.get_rna_type().properties["masks"]
    assert [i.identifier for i in orient.enum_items] == choices(MaskMode)
    assert orient.default == str(option_default(SfMOptions, "masks"))


def test_mask_files_are_not_imported_as_photos(photos):
    assert sorted(i.name for i in bpy.context.scene.pglab.images) == ["IMG_1.png", "IMG_2.png"]


def test_preview_user_mask_and_auto_mask(photos):
    from addon import api
    _folder, truths, user = photos
    pg = bpy.context.scene.pglab
    pg.active_image_index = [i.name for i in pg.images].index("IMG_2.png")
    img = api.preview_mask()  # mode files (default): the user's file
    assert img["pglab_mask"] == "IMG_2.png" and tuple(img.size) == (160, 120) and img.packed_file is not None
    px = np.array(img.pixels[:], dtype=np.float32).reshape(120, 160, 4)[::-1]  # rows top first
    from addon.ops_masks import _KEEP, _TINT
    bg = px[:, 80:, :3]
    # background: tinted (red dominates); object: the photo itself
    assert np.all(bg[..., 0] >= (1 - _KEEP) * _TINT[0] - 1e-3)
    from PIL import Image as PILImage
    photo = np.asarray(PILImage.open(_folder / "IMG_2.png")).astype(np.float32) / 255.0
    assert np.abs(px[:, :80, :3] - photo[:, :80]).max() < 1.0 / 255 + 1e-6
    assert "50% object" in pg.status
    # automatic mask of the first photo
    pg.settings.mask_mode = "auto"
    img1 = api.preview_mask("IMG_1.png")
    px1 = np.array(img1.pixels[:], dtype=np.float32).reshape(120, 160, 4)[::-1]
    shown_object = np.abs(px1[..., :3] - np.asarray(PILImage.open(_folder / "IMG_1.png"),
                                                    np.float32) / 255.0).max(axis=2) < 1e-3
    t = truths["IMG_1.png"]
    assert (shown_object & t).sum() / (shown_object | t).sum() >= 0.97
    n_images = len(bpy.data.images)
    api.preview_mask("IMG_1.png")  # again: the same image is reused
    assert len(bpy.data.images) == n_images


def test_preview_failures_leave_scene_unchanged(photos, tmp_path):
    from addon import api
    folder, _truths, _user = photos
    pg = bpy.context.scene.pglab
    before = _state()
    for mode, image, expect in (("files", "IMG_1.png", "No mask file for IMG_1.png"),
                                ("none", "IMG_2.png", "Mask mode is None"),
                                ("files", "NOPE", "Unknown photo")):
        pg.settings.mask_mode = mode
        before = _state()
        with pytest.raises(api.OperatorError, match=expect):
            api.preview_mask(image)
        _assert_same(before, _state())
    # a broken mask file: the engine's message names the file and the field
    (folder / "IMG_1.png.mask.png").write_bytes(b"not a png")
    pg.settings.mask_mode = "files"
    before = _state()
    with pytest.raises(api.OperatorError, match=r"IMG_1\.png\.mask\.png: file: "):
        api.preview_mask("IMG_1.png")
    _assert_same(before, _state())
    assert not [i for i in bpy.data.images if i.get("pglab_mask")]


def test_orient_operator_passes_the_mask_mode(photos):
    """The SfM options the orient operator builds carry the mode (and an auto masker for auto)."""
    from addon.ops_orient import PGLAB_OT_orient

    class _Op:  # the operator's properties without running it
        method, images, left, right, self_calibrate = "sfm", "", "", "", ""
        robust, snoop, remove_blunders, image_sigma_px, datum = "none", False, False, 1.0, "free"
        max_image_size, max_num_features, matcher = 3000, 8192, "exhaustive"
        _datum_note = None

    for mode in ("none", "files", "auto"):
        op = _Op()
        op.masks = mode
        opts, photos_ = PGLAB_OT_orient._options(op, bpy.context)
        assert str(opts.sfm.masks) == mode and (opts.sfm.auto_masker is not None) == (mode == "auto")
        opts.sfm.validate()
        assert sorted(photos_) == ["IMG_1.png", "IMG_2.png"]
