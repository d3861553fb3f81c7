"""Masks: the user's mask files (naming, reader, writer), the automatic background mask, the
photo loader's ``Photos.mask`` and the feature extraction of SfM honouring the masks."""
from __future__ import annotations

import os

import numpy as np
import pytest
from PIL import Image as PILImage

from engine.errors import Cancelled, InputError
from engine.io.masks import MaskMode, find_mask, is_mask_file, mask_candidates, read_mask, write_mask
from engine.surface.masks import MaskOptions, auto_mask


# ------------------------------------------------------------------------------ synthetic photos
def _ellipse_scene(bg, seed, H=240, W=320):
    """A textured ellipse on a noisy background of colour ``bg``, with a background-coloured disc
    inside the object (pure thresholding punches a hole there) → (rgb uint8, truth, hole)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    truth = ((xx - 170) / 90.0) ** 2 + ((yy - 115) / 70.0) ** 2 <= 1.0
    img = np.empty((H, W, 3))
    img[:] = bg
    img += rng.normal(0.0, 6.0, (H, W, 3))
    tex = 120 + 60 * (np.sin(xx / 5.0) * np.cos(yy / 7.0))[..., None] + rng.normal(0.0, 10.0, (H, W, 3))
    img[truth] = tex[truth]
    hole = truth & ((xx - 150) ** 2 + (yy - 100) ** 2 < 15 ** 2)
    img[hole] = np.asarray(bg, float) + rng.normal(0.0, 6.0, (int(hole.sum()), 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8), truth, hole


def _polygon_scene(seed, H=200, W=260):
    """A textured pentagon with dark speckles inside on a black noisy background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    ang = np.radians(np.arange(5) * 72.0 + 10.0)
    vx, vy = 130 + 80 * np.cos(ang), 100 + 75 * np.sin(ang)
    inside = np.ones((H, W), dtype=bool)
    for i in range(5):  # convex polygon: on the inner side of every edge (counter-clockwise in y-down)
        x0, y0, x1, y1 = vx[i], vy[i], vx[(i + 1) % 5], vy[(i + 1) % 5]
        inside &= (x1 - x0) * (yy - y0) - (y1 - y0) * (xx - x0) >= 0
    img = rng.normal(4.0, 4.0, (H, W, 3))
    tex = rng.uniform(60, 220, (H // 4 + 1, W // 4 + 1, 3)).repeat(4, 0).repeat(4, 1)[:H, :W]
    img[inside] = tex[inside]
    speck = inside & (rng.random((H, W)) < 0.08)
    img[speck] = 3.0  # dark pixels inside the object
    return np.clip(np.round(img), 0, 255).astype(np.uint8), inside


def _iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


# ------------------------------------------------------------------------------ auto_mask
@pytest.mark.parametrize("bg", [(12, 10, 8), (225, 228, 230)], ids=["dark", "light"])
def test_auto_mask_ellipse_with_hole(bg):
    rgb, truth, hole = _ellipse_scene(bg, seed=7)
    m = auto_mask(rgb, MaskOptions(max_hole_fraction=None))
    assert m.shape == truth.shape and m.dtype == bool
    assert _iou(m, truth) >= 0.98
    assert m[hole].all()  # the background-coloured part inside is filled
    # pure thresholding of the same image would punch the hole: the filling matters
    no_fill = auto_mask(rgb, MaskOptions(fill_holes=False))
    assert no_fill[hole].mean() < 0.2
    # by default a hole of more than 0.1 % of the image (here 0.9 %) is a see-through gap
    # (between columns, an arm and the body) and stays background; a small one is filled
    assert auto_mask(rgb)[hole].mean() < 0.2
    assert auto_mask(rgb, MaskOptions(max_hole_fraction=0.01))[hole].all()


def test_auto_mask_polygon_dark_speckles():
    rgb, truth = _polygon_scene(seed=3)
    m = auto_mask(rgb)
    assert _iou(m, truth) >= 0.98
    assert not (truth & ~m).sum() > 0.01 * truth.sum()


def test_auto_mask_fixed_threshold_and_margin():
    rgb, truth, _ = _ellipse_scene((12, 10, 8), seed=11)
    m = auto_mask(rgb, MaskOptions(threshold=40.0, max_hole_fraction=None))
    assert _iou(m, truth) >= 0.98
    grown = auto_mask(rgb, MaskOptions(threshold=40.0, margin_px=5.0, max_hole_fraction=None))
    assert grown[m].all()  # the margin only adds
    from scipy import ndimage
    ring = ndimage.distance_transform_edt(~m)
    assert grown[(ring > 0) & (ring <= 4.9)].all() and not grown[ring > 5.5].any()


def test_auto_mask_pure_background_is_all_false():
    """The stated rule: no component reaches min_object_fraction → all False (no error)."""
    rng = np.random.default_rng(5)
    for bg in (15.0, 230.0):
        img = np.clip(rng.normal(bg, 6.0, (150, 200, 3)), 0, 255).astype(np.uint8)
        m = auto_mask(img)
        assert m.shape == (150, 200) and not m.any()


def test_auto_mask_small_specks_are_background():
    rgb, truth, _ = _ellipse_scene((12, 10, 8), seed=2)
    rgb = rgb.copy()
    rgb[10:14, 10:14] = 250  # a 16 px bright speck: below min_object_fraction
    assert not auto_mask(rgb)[10:14, 10:14].any()


@pytest.mark.parametrize("field, value", [("mode", "sometimes"), ("border_fraction", 0.0), ("border_fraction", 0.5),
                                          ("smooth_px", -1.0), ("threshold", 0.0), ("threshold", float("nan")),
                                          ("noise_factor", -1.0), ("min_object_fraction", 0.0),
                                          ("open_px", -2.0), ("close_px", "3"), ("margin_px", float("inf")),
                                          ("fill_holes", 1)])
def test_mask_options_validate(field, value):
    with pytest.raises(InputError) as e:
        MaskOptions(**{field: value}).validate()
    assert e.value.field == field and e.value.file == "<mask options>"


def test_mask_options_defaults():
    o = MaskOptions().validate()
    assert o.mode is MaskMode.FILES and o.threshold is None and o.fill_holes is True


# ------------------------------------------------------------------------------ files
def test_mask_candidates_and_find(tmp_path):
    photo = tmp_path / "IMG_1.JPG"
    assert mask_candidates(photo) == [str(photo) + ".mask.png", str(tmp_path / "IMG_1_mask.JPG"),
                                      str(tmp_path / "IMG_1_mask.png")]
    assert mask_candidates(tmp_path / "a.png") == [str(tmp_path / "a.png.mask.png"), str(tmp_path / "a_mask.png")]
    assert find_mask(photo) is None
    (tmp_path / "IMG_1_mask.png").write_bytes(b"x")
    assert find_mask(photo) == str(tmp_path / "IMG_1_mask.png")
    (tmp_path / "IMG_1.JPG.mask.png").write_bytes(b"x")
    assert find_mask(photo) == str(photo) + ".mask.png"  # the COLMAP name first
    assert is_mask_file("IMG_1.JPG.mask.png") and is_mask_file("IMG_1_mask.JPG", ["IMG_1.JPG", "IMG_1_mask.JPG"])
    assert not is_mask_file("IMG_1_mask.JPG", ["IMG_1_mask.JPG"])  # no partner photo: a photo
    assert not is_mask_file("IMG_1.JPG", ["IMG_1.JPG"])


def _truth_mask(H=30, W=40):
    m = np.zeros((H, W), dtype=bool)
    m[5:20, 8:33] = True
    return m


@pytest.mark.parametrize("kind", ["L", "LA", "RGB", "RGBA", "I;16", "1", "P"])
def test_read_mask_channel_layouts(tmp_path, kind):
    m = _truth_mask()
    v = np.where(m, 255, 0).astype(np.uint8)
    if kind == "L":
        im = PILImage.fromarray(v)
    elif kind == "LA":
        im = PILImage.fromarray(np.dstack([v, np.full_like(v, 77)]), "LA")
    elif kind == "RGB":
        rgb = np.zeros(m.shape + (3,), np.uint8)
        rgb[m, 1] = 9  # any non-zero channel keeps the pixel
        im = PILImage.fromarray(rgb)
    elif kind == "RGBA":
        im = PILImage.fromarray(np.dstack([v, v, v, np.where(m, 0, 255).astype(np.uint8)]))  # alpha ignored
    elif kind == "I;16":
        im = PILImage.fromarray(np.where(m, 1000, 0).astype(np.uint16))
    elif kind == "1":
        im = PILImage.fromarray(v).convert("1")
    else:
        im = PILImage.fromarray(v).convert("P")
    path = tmp_path / f"m_{kind.replace(';', '')}.png"
    im.save(path)
    got = read_mask(path, shape=m.shape)
    assert got.dtype == bool and np.array_equal(got, m)


def test_write_read_round_trip(tmp_path):
    m = _truth_mask()
    p = write_mask(tmp_path / "sub" / "a.jpg.png", m)
    assert np.array_equal(read_mask(p), m)
    a = np.asarray(PILImage.open(p))
    assert a.dtype == np.uint8 and set(np.unique(a)) == {0, 255}


def test_read_mask_jpeg_threshold(tmp_path):
    m = _truth_mask(64, 64)
    p = tmp_path / "x_mask.jpg"
    PILImage.fromarray(np.where(m, 250, 3).astype(np.uint8)).save(p, quality=70)
    got = read_mask(p)
    assert (got == m).mean() > 0.97


def test_read_mask_errors(tmp_path):
    m = _truth_mask()
    good = write_mask(tmp_path / "good.png", m)
    with pytest.raises(InputError) as e:
        read_mask(good, shape=(31, 40))
    assert e.value.field == "size" and e.value.file == good and e.value.line is None
    cases = {"empty.png": b"", "text.png": b"this is not a png\n",
             "trunc.png": open(good, "rb").read()[:60]}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError) as e:
            read_mask(tmp_path / name)
        assert e.value.field == "file" and e.value.file == str(tmp_path / name), name
    with pytest.raises(InputError) as e:
        read_mask(tmp_path / "missing.png")
    assert e.value.field == "file"
    with pytest.raises(InputError) as e:
        read_mask(tmp_path)
    assert e.value.field == "file"


def test_read_mask_huge_dimensions_refused_before_decoding(tmp_path):
    """A PNG header announcing 10⁵ × 10⁵ px (a decompression bomb): refused by the photo limits."""
    import struct
    import zlib
    p = tmp_path / "bomb.png"

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 0, 0, 0, 0)
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 100))
                  + chunk(b"IEND", b""))
    with pytest.raises(InputError) as e:
        read_mask(p)
    assert e.value.field == "file" and "limit" in e.value.problem


# ------------------------------------------------------------------------------ Photos.mask
def _photo_project(tmp_path, rgb, name="IMG_1.png"):
    from engine.geometry.camera import Camera
    from engine.project import Image, Project
    PILImage.fromarray(rgb).save(tmp_path / name)
    H, W = rgb.shape[:2]
    prj = Project(path=str(tmp_path))
    prj.cameras["C"] = Camera("C", W, H, f=float(W), cx=W / 2, cy=H / 2)
    prj.images["I1"] = Image("I1", "C", file=name)
    return prj


def test_photos_mask_modes(tmp_path):
    from engine.workflows.photos import Photos
    rgb, truth, _ = _ellipse_scene((12, 10, 8), seed=4)
    prj = _photo_project(tmp_path, rgb)
    ph = Photos(prj, max_side=100)
    assert ph.mask("I1") is None  # default mode files, no file
    assert ph.mask("I1", MaskOptions(mode="none")) is None
    auto = ph.mask("I1", MaskOptions(mode="auto", max_hole_fraction=None))
    assert auto.shape == truth.shape and _iou(auto, truth) >= 0.98  # full resolution despite max_side
    assert ph.mask("I1", MaskOptions(mode="auto", max_hole_fraction=None)) is auto  # cached
    assert not auto.flags.writeable
    user = np.zeros(truth.shape, dtype=bool)
    user[:, :50] = True
    write_mask(tmp_path / "IMG_1.png.mask.png", user)
    ph.drop()
    for mode in ("files", "auto"):  # the user's file wins in both
        assert np.array_equal(ph.mask("I1", MaskOptions(mode=mode)), user)
    write_mask(tmp_path / "IMG_1.png.mask.png", user[:-1])
    ph.drop()
    with pytest.raises(InputError) as e:
        ph.mask("I1")
    assert e.value.field == "size" and e.value.file.endswith("IMG_1.png.mask.png")
    with pytest.raises(InputError) as e:
        ph.mask("I1", MaskOptions(mode="always"))
    assert e.value.field == "mode"


# ------------------------------------------------------------------------------ SfM features
def _texture(seed, H=240, W=320):
    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, (H // 6 + 2, W // 6 + 2))
    from scipy import ndimage
    big = ndimage.zoom(small, 6, order=1)[:H, :W]
    return np.repeat(np.clip(big, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def _extract_only(images, opt, work):
    """Run ``run_sfm`` until the matching starts (cancelled there): the database of the
    feature extraction stays in ``work``."""
    import dataclasses

    from engine.sfm.reconstruction import run_sfm

    def stop(frac, msg):
        return not msg.startswith("matching")
    with pytest.raises(Cancelled):
        run_sfm(images, dataclasses.replace(opt, work_dir=str(work), progress=stop, num_threads=1))


def _keypoints(db_path) -> dict:
    import pycolmap
    db = pycolmap.Database.open(str(db_path))
    try:
        return {im.name: np.asarray(db.read_keypoints(im.image_id))[:, :2] for im in db.read_all_images()}
    finally:
        db.close()


def test_sfm_features_not_in_masked_areas(tmp_path):
    pytest.importorskip("pycolmap")
    from engine.sfm.options import SfMOptions
    from engine.workflows.photos import auto_masker
    img_dir = tmp_path / "photos"
    img_dir.mkdir()
    rgb = _texture(1)
    H, W = rgb.shape[:2]
    for n in ("a.png", "b.png"):
        PILImage.fromarray(rgb).save(img_dir / n)
    keep = np.zeros((H, W), dtype=bool)
    keep[:, : W // 2] = True  # left half is object
    write_mask(img_dir / "a.png.mask.png", keep)
    before = sorted(os.listdir(img_dir))
    opt = SfMOptions(max_image_size=-1, max_num_features=2000)
    _extract_only(str(img_dir), opt, tmp_path / "work")
    kp = _keypoints(tmp_path / "work" / "database.db")
    assert sorted(kp) == ["a.png", "b.png"]  # the mask file is no image
    assert len(kp["a.png"]) > 20 and (kp["a.png"][:, 0] <= W / 2 + 1.0).all()
    assert (kp["b.png"][:, 0] > W / 2 + 1.0).sum() > 20  # no mask on b: features everywhere
    assert os.path.isfile(tmp_path / "work" / "masks" / "a.png.png")
    assert read_mask(tmp_path / "work" / "masks" / "b.png.png").all()  # COLMAP drops a photo without one
    # downscaled extraction: COLMAP scales the mask with the image
    _extract_only(str(img_dir), SfMOptions(max_image_size=160, max_num_features=2000), tmp_path / "work2")
    kp2 = _keypoints(tmp_path / "work2" / "database.db")
    assert len(kp2["a.png"]) > 5 and (kp2["a.png"][:, 0] <= W / 2 + 2.0).all()
    # mode none: the user's mask is ignored
    _extract_only(str(img_dir), SfMOptions(max_image_size=-1, max_num_features=2000, masks="none"),
                  tmp_path / "work3")
    assert (_keypoints(tmp_path / "work3" / "database.db")["a.png"][:, 0] > W / 2 + 1.0).sum() > 20
    # mode auto: the photos without a file get the auto masker's mask
    right = ~keep
    _extract_only(str(img_dir), SfMOptions(max_image_size=-1, max_num_features=2000, masks="auto",
                                           auto_masker=lambda path: right), tmp_path / "work4")
    kp4 = _keypoints(tmp_path / "work4" / "database.db")
    assert (kp4["a.png"][:, 0] <= W / 2 + 1.0).all() and (kp4["b.png"][:, 0] >= W / 2 - 1.0).all()
    assert sorted(os.listdir(img_dir)) == before  # nothing written beside the photos
    assert callable(auto_masker(MaskOptions(mode="auto")))


def test_sfm_mask_options_validate():
    from engine.sfm.options import SfMOptions
    with pytest.raises(InputError) as e:
        SfMOptions(masks="auto").validate()
    assert e.value.field == "auto_masker"
    with pytest.raises(InputError) as e:
        SfMOptions(masks="maybe").validate()
    assert e.value.field == "masks"
    assert SfMOptions().validate().masks is MaskMode.FILES


def test_cli_sfm_masks_flag():
    from engine.cli import sfm
    from engine.cli.app import build_parser
    ap = build_parser()
    o = sfm.orient_options(ap.parse_args(["sfm", "IMAGES", "--out", "O"])).validate()
    assert o.sfm.masks is MaskMode.FILES and o.sfm.auto_masker is None
    o = sfm.orient_options(ap.parse_args(["sfm", "IMAGES", "--out", "O", "--masks", "auto"])).validate()
    assert o.sfm.masks is MaskMode.AUTO and callable(o.sfm.auto_masker)
    with pytest.raises(SystemExit):
        ap.parse_args(["sfm", "IMAGES", "--out", "O", "--masks", "some"])
