"""Depth-map fusion of engine.surface.dense: discontinuity/silhouette filter, photometric
consistency, masks, confidence and the effective number of views, on synthetic truth.

Scene "box" (rendered once per module, supersample=1, ≈ 4 s): a textured plane 1.2 × 1.0 m
(the XZ plane, normal −Y) with a 0.4 × 0.4 m box 0.15 m high in front of it, on a dark
background (grey 0.03), photographed by 5 cameras 320×240 (f = 300 px) from 2 m, centres spread
over 2 m along X (base/distance 0.25 between neighbours); GSD ≈ 6.7 mm.  Its depth
discontinuities: the box edges against the plane behind (15 cm, 7.5 %) and the plane's
silhouette against the empty background — where SGM leaves "fattened" foreground depths.
Truth: the exact distance of a point to the plane ∪ box top ∪ box walls (:func:`_true_distance`).
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import InputError
from engine.geometry.camera import Camera
from engine.pointcloud import PointCloud
from engine.surface.dense import (DenseOptions, DepthMap, dense_reconstruct, effective_min_views, filter_depth_map,
                                  fuse_depth_maps, voxel_downsample)
from engine.synthetic import synthetic_project
from engine.synthetic.scenes import HeightSurface, noise_texture
from test_dense import _add_sparse, _strip_scene  # the scene helpers of the dense tests

EXT = (0.0, 1.2, 0.0, 1.0)      # plane extent (a0, a1, b0, b1) [m]
BOX = (0.4, 0.8, 0.3, 0.7)      # box footprint [m]
HB = 0.15                       # box height [m]
#: the fusion before issue 15: 2 views, no photometric check, no depth-map filter
OLD = dict(min_views=2, photo_ncc_min=None, edge_filter_px=0, silhouette_erode_px=0)


def _box_surface() -> HeightSurface:
    def h(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return np.where((a >= BOX[0]) & (a <= BOX[1]) & (b >= BOX[2]) & (b <= BOX[3]), HB, 0.0)

    return HeightSurface(origin=(0, 0, 0), e1=(1, 0, 0), e2=(0, 0, 1), extent=EXT, height=h,
                         texture=noise_texture(11, EXT), h_range=(-0.01, HB + 0.01), background=(0.03, 0.03, 0.03))


def _rect_distance(a, b, r):
    """Distance of ``(a, b)`` to the rectangle ``r`` (0 inside) and to its boundary."""
    dx = np.maximum(np.maximum(r[0] - a, a - r[1]), 0)
    dy = np.maximum(np.maximum(r[2] - b, b - r[3]), 0)
    out = np.hypot(dx, dy)
    inner = np.minimum.reduce([a - r[0], r[1] - a, b - r[2], r[3] - b])
    return out, np.where(out == 0, inner, out)


def _true_distance(surf, X) -> np.ndarray:
    """Distance [m] of points (N, 3) to the plane (extent minus the box footprint), the box top
    and the four box walls."""
    a, b, c = surf.local(X).T
    out_ext, _ = _rect_distance(a, b, EXT)
    out_box, bnd_box = _rect_distance(a, b, BOX)
    d_plane = np.hypot(c, np.where(out_box == 0, bnd_box, out_ext))
    d_top = np.hypot(c - HB, out_box)
    d_wall = np.hypot(bnd_box, np.maximum(np.maximum(-c, c - HB), 0))
    return np.minimum.reduce([d_plane, d_top, d_wall])


@pytest.fixture(scope="module")
def box():
    surf = _box_surface()
    cam = Camera("B", 320, 240, 300.0, 161.0, 119.0)
    proj, renders, poses = _strip_scene(surf, cam, np.array([0.6, 0.0, 0.5]), np.linspace(-0.4, 1.6, 5), -2.0, 0.5, 0.1)
    return {"surf": surf, "cam": cam, "proj": proj, "poses": poses, "renders": dict(zip(proj.images, renders)),
            "images": {iid: r.image for iid, r in zip(proj.images, renders)}}


@pytest.fixture(scope="module")
def box_result(box):
    return dense_reconstruct(box["proj"], box["images"], DenseOptions())


def _cells(surf, xyz, step=0.02):
    """Occupied ``step`` cells of the plane frame and the cell centres ``(A, B)``."""
    abc = surf.local(xyz)
    na, nb = int(round((EXT[1] - EXT[0]) / step)), int(round((EXT[3] - EXT[2]) / step))
    H, _, _ = np.histogram2d(abc[:, 0], abc[:, 1], bins=[na, nb], range=[EXT[:2], EXT[2:]])
    A, B = np.meshgrid((np.arange(na) + 0.5) * step, (np.arange(nb) + 0.5) * step, indexing="ij")
    return H > 0, A, B


# ---------------------------------------------------------------------------- filters
def test_filter_depth_map_edges_and_silhouettes():
    """A 2 m plane with a 1.8 m square (10 % jump), a wide empty region and one failed pixel."""
    D = np.full((60, 80), 2.0, np.float32)
    D[20:40, 20:40] = 1.8
    D[:, 65:] = np.nan          # wide invalid region (background)
    D[50, 10] = np.nan          # a single failed pixel inside the surface
    out, st = filter_depth_map(D, DenseOptions(edge_filter_px=1, silhouette_erode_px=2))
    # the edge filter drops one pixel on both sides of the jump, nothing else
    ring = np.zeros_like(D, bool)
    ring[19:41, 19:41] = True
    ring[21:39, 21:39] = False
    assert np.all(np.isnan(out[ring])) and st["edge"] == int(ring.sum())
    assert np.all(np.isfinite(out[22:38, 22:38])) and np.isfinite(out[5, 5])
    # silhouette: 2 px in front of the wide region are dropped (columns 63, 64), not around the
    # single failed pixel and not at the frame border
    assert np.all(np.isnan(out[:, 63:65])) and np.all(np.isfinite(out[:19, 62]))
    assert st["silhouette"] == 2 * 60
    assert np.all(np.isfinite(out[49:52, 9:12][[0, 0, 1, 2, 2], [0, 2, 0, 0, 2]]))
    assert np.isfinite(out[0, 0]) and np.isfinite(out[59, 30])
    # switched off: nothing changes
    same, st0 = filter_depth_map(D, DenseOptions(edge_filter_px=0, silhouette_erode_px=0))
    assert st0 == {"edge": 0, "silhouette": 0} and np.array_equal(np.isnan(same), np.isnan(D))


def test_effective_min_views_and_option_checks():
    assert effective_min_views(3, 1) == 2       # two-image block
    assert effective_min_views(3, 0) == 2       # an image without neighbours keeps nothing
    assert effective_min_views(3, 4) == 3
    assert effective_min_views(5, 2) == 3
    assert effective_min_views(1, 4) == 1       # explicitly asked for single views
    d = DenseOptions().to_dict()
    assert d["min_views"] == 3 and d["photo_ncc_min"] == 0.5 and d["edge_filter_px"] == 1
    assert d["silhouette_erode_px"] == 2 and d["edge_depth_rel"] == 0.02 and d["photo_flat_std"] == 1.0
    for bad in ({"photo_ncc_min": 1.5}, {"photo_ncc_min": float("nan")}, {"photo_step_px": 0},
                {"photo_flat_std": -1.0}, {"edge_filter_px": -1}, {"edge_depth_rel": 0.0},
                {"silhouette_erode_px": 1.5}, {"min_views": 0}):
        with pytest.raises(InputError) as e:
            DenseOptions(**bad).validate()
        assert next(iter(bad)) in str(e.value)
    DenseOptions(photo_ncc_min=None).validate()


# ----------------------------------------------------------------- discontinuity (a)
@pytest.mark.slow
def test_fusion_removes_fringes_at_discontinuities_and_silhouettes(box, box_result):
    """Same depth maps fused the old way (2 views, no photo check, no filter) and with the
    defaults: the share of points farther than 1 cm (1.5 GSD, ≈ 7× the median error) from the
    true surface drops, near the box edges too, and almost no point floats beyond the plane's
    silhouette; the cells away from the edges stay covered."""
    surf, dms, imgs = box["surf"], box_result.depth_maps, box["images"]
    out = {}
    for name, opt in (("old", DenseOptions(**OLD)), ("new", DenseOptions())):
        cloud, _ = fuse_depth_maps(dms, imgs, opt)
        d = _true_distance(surf, cloud.xyz)
        a, b, _ = surf.local(cloud.xyz).T
        near_box = np.abs(_rect_distance(a, b, BOX)[1]) < 0.03
        beyond = _rect_distance(a, b, EXT)[0] > 0.01
        occ, A, B = _cells(surf, cloud.xyz)
        away = (np.abs(_rect_distance(A, B, BOX)[1]) > 0.03) & (_rect_distance(A, B, EXT)[1] > 0.03)
        out[name] = {"far": np.mean(d > 0.01), "far_box": np.mean(d[near_box] > 0.01), "beyond": int(beyond.sum()),
                     "p99": np.percentile(d, 99), "cover": occ.mean(), "cover_away": occ[away].mean(), "n": len(cloud)}
    old, new = out["old"], out["new"]
    assert old["far"] > 0.03 and old["far_box"] > 0.01     # measured 5.5 %, 1.8 % (within 3 cm of the box edges)
    assert old["beyond"] > 1000                            # measured 1857 points beyond the silhouette
    assert new["far"] < 0.005 and new["far_box"] < 0.005   # measured 0.19 %, 0
    assert new["beyond"] < 0.02 * old["beyond"]            # measured 1
    assert new["p99"] < 0.01 < old["p99"]                  # measured 6.7 mm vs 22 mm
    assert new["cover_away"] > 0.995                       # measured 1.0 (2 cm cells > 3 cm from the edges)
    assert new["cover"] > 0.97                             # measured 0.988 (all cells; old 1.0)
    assert new["n"] > 0.85 * old["n"]                      # measured 34558 vs 37669 points


# ------------------------------------------------------------------------ photometric (b)
@pytest.mark.slow
def test_photometric_check_rejects_a_view_with_foreign_content(box):
    """True depth maps; a patch of S02's photo is replaced by other content (an occluder seen
    only in that photo, textured, so not just flat).  The geometry agrees everywhere, so only
    the photometric check can exclude S02 there: the points of that patch lose one view and
    their colours no longer mix in the occluder's."""
    surf, cam = box["surf"], box["cam"]
    dms = {iid: DepthMap(iid, cam, im.R(), np.asarray(im.X0, float), r.depth.astype(np.float32))
           for (iid, im), r in zip(box["proj"].images.items(), box["renders"].values())}
    imgs = {k: v.copy() for k, v in box["images"].items()}
    a2, b2, _ = surf.local(box["renders"]["S02"].xyz.reshape(-1, 3)).T.reshape(3, 240, 320)
    with np.errstate(invalid="ignore"):
        patch = (a2 > 0.1) & (a2 < 0.3) & (b2 > 0.75) & (b2 < 0.95)
    assert patch.sum() > 600  # 920 px
    imgs["S02"][patch] = imgs["S02"][::-1, ::-1][patch]  # another part of the scene (rotated)
    res = {}
    for name, opt in (("off", DenseOptions(photo_ncc_min=None)), ("on", DenseOptions())):
        cloud, st = fuse_depth_maps(dms, imgs, opt)
        a, b, _ = surf.local(cloud.xyz).T
        inside = (a > 0.12) & (a < 0.28) & (b > 0.77) & (b < 0.93)
        outside = (a > 0.9) & (a < 1.1) & (b > 0.1) & (b < 0.9)
        tex = surf.texture(a[inside], b[inside]) * 255
        res[name] = {"nv_in": np.median(cloud.n_views[inside]), "nv_out": np.median(cloud.n_views[outside]),
                     "rgb_err": np.median(np.abs(cloud.rgb[inside].astype(float) - tex)), "rej": st["photo_rejected"],
                     "n_in": int(inside.sum())}
    off, on = res["off"], res["on"]
    assert off["nv_in"] == 5 and on["nv_in"] == 4          # S02 no longer counts inside the patch
    assert off["nv_out"] == on["nv_out"] == 5              # ... and still counts elsewhere
    assert on["rgb_err"] < 0.6 * off["rgb_err"]            # measured 7.6 vs 16.8 grey levels
    assert off["rej"] == 0 and on["rej"] > 0.5 * on["n_in"]
    assert on["n_in"] > 0.9 * off["n_in"]                  # the points themselves stay (4 ≥ 3 views)


# ------------------------------------------------------------------------------ masks (c)
@pytest.mark.slow
def test_masks_exclude_background_from_matching_and_fusion(box):
    """Masks (full camera resolution) that declare the left part of the plane (a < 0.5)
    background in every photo: no fused point there; the right part stays covered."""
    surf = box["surf"]
    abr = {iid: surf.local(r.xyz.reshape(-1, 3))[:, 0].reshape(240, 320) for iid, r in box["renders"].items()}

    def mask(iid):
        with np.errstate(invalid="ignore"):
            return ~(abr[iid] < 0.5)  # background (NaN) stays "object": it has no depth anyway

    res = dense_reconstruct(box["proj"], box["images"], DenseOptions(), masks=mask)
    a, b, _ = surf.local(res.cloud.xyz).T
    assert len(res.cloud) > 10_000
    assert np.sum(a < 0.5 - 0.007) == 0                     # none beyond one GSD into the masked part
    occ, A, B = _cells(surf, res.cloud.xyz)
    right = (A > 0.6) & (A < 1.17) & (B > 0.03) & (B < 0.97) & (np.abs(_rect_distance(A, B, BOX)[1]) > 0.03)
    assert occ[right].mean() > 0.99
    assert res.stats["masked_images"] == sorted(box["images"])
    for iid, dm in res.depth_maps.items():  # masked pixels have no depth
        assert not np.any(np.isfinite(dm.depth[~mask(iid)]))
    with pytest.raises(Exception, match="mask is 160×120 px"):
        dense_reconstruct(box["proj"], box["images"], DenseOptions(), masks={"S00": np.ones((120, 160), bool)})


# ------------------------------------------------------------------------- confidence (d)
@pytest.mark.slow
def test_confidence_in_unit_range_grows_with_views_and_is_stored(box, box_result, tmp_path):
    from engine.io.ply import read_ply, write_ply

    c = box_result.cloud
    assert c.confidence is not None and len(c.confidence) == len(c)
    assert c.confidence.min() >= 0.0 and c.confidence.max() <= 1.0
    means = [c.confidence[c.n_views == n].mean() for n in (3, 4, 5)]
    assert np.all(np.diff(means) > 0.05)                   # measured 0.64, 0.74, 0.83
    assert np.all(c.confidence[c.n_views == 3] <= 0.75 + 1e-12)  # 1 − 2^−2 times factors ≤ 1
    single, _ = fuse_depth_maps(box_result.depth_maps, box["images"], DenseOptions(min_views=1))
    one = single.n_views == 1
    assert one.any() and np.all(single.confidence[one] == 0.0)
    # carried by subset, voxel_downsample (mean) and the PLY file
    sub = c.subset(c.n_views == 5)
    assert np.array_equal(sub.confidence, c.confidence[c.n_views == 5])
    v = voxel_downsample(PointCloud(np.zeros((4, 3)) + [[0.1, 0.1, 0.1]], confidence=[0.2, 0.4, 0.6, 1.0]), 1.0)
    assert v.confidence == pytest.approx([0.55])
    path = write_ply(tmp_path / "c.ply", c)
    back = read_ply(path)
    np.testing.assert_allclose(back.confidence, c.confidence, atol=1e-7)
    path = write_ply(tmp_path / "a.ply", c.subset(np.arange(50)), binary=False)
    np.testing.assert_allclose(read_ply(path).confidence, c.confidence[:50], atol=1e-7)


# ------------------------------------------------------------------- two-image block (e)
@pytest.mark.slow
def test_min_views_three_falls_back_to_two_on_a_two_image_block(box):
    cam = box["cam"]
    poses = box["poses"][1:3]
    proj = _add_sparse(synthetic_project(cam, poses), box["surf"], [box["renders"]["S01"], box["renders"]["S02"]],
                       cam, seed=1)
    imgs = {"S00": box["images"]["S01"], "S01": box["images"]["S02"]}
    res = dense_reconstruct(proj, imgs, DenseOptions())
    assert DenseOptions().min_views == 3
    assert res.stats["fusion"]["min_views_effective"] == {"S00": 2, "S01": 2}
    assert len(res.cloud) > 10_000 and np.all(res.cloud.n_views == 2)
    d = _true_distance(box["surf"], res.cloud.xyz)
    assert np.median(d) < 5e-3  # measured 3.4 mm (GSD 6.7 mm, two views only)
