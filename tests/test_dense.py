"""Dense matching and fusion (engine.surface.dense) on synthetic truth.

Scenes (engine.synthetic, rendered once per module, supersample=1):

* relief: the carved slab ``relief_surface()`` (1.0 × 1.4 m, relief ±4 cm) photographed by 5
  convergent 640×480 cameras (f = 620 px, k1 = −0.04) from 2.2 m, centres spread over 1.7 m
  along X (neighbour base/distance ≈ 0.23, view angles 13–42°); GSD ≈ 3.5 mm.
* terrain: ``terrain_surface()`` (400 × 400 m, ±20 m) by a nadir pair from 300 m above the
  datum, f = 600 px, base 90 m (B/D ≈ 0.3), matched downscaled to 480 px (s = 0.75).

Sparse points: 300 random surface points, observed in the images where they are visible.
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import Cancelled
from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.surface.dense import (DenseOptions, DepthMap, NoStereoPairsError, dense_reconstruct, downscale_image,
                          fuse_depth_maps, match_pair, scaled_camera, select_pairs, voxel_downsample)
from engine.pointcloud import PointCloud
from engine.project import Observation, ObjectPoint
from engine.synthetic import look_at, relief_surface, render, synthetic_project, terrain_surface


def _add_sparse(proj, surf, renders, cam, n=300, seed=0):
    rng = np.random.default_rng(seed)
    a0, a1, b0, b1 = surf.extent
    P = surf.point(rng.uniform(a0, a1, n), rng.uniform(b0, b1, n))
    for k, X in enumerate(P):
        proj.points[f"P{k}"] = ObjectPoint(f"P{k}", X, None, "tie")
    for (iid, im), rr in zip(proj.images.items(), renders):
        uv = project_pixels(cam, im.R(), im.X0, P)
        D = -(P - im.X0) @ im.R()[:, 2]
        for k in range(n):
            u, v = uv[k]
            if 0 <= u < cam.width and 0 <= v < cam.height:
                dr = rr.depth[int(v), int(u)]
                if np.isfinite(dr) and abs(dr - D[k]) < 0.01 * D[k]:
                    proj.observations.append(Observation(iid, f"P{k}", uv[k]))
    return proj


def _strip_scene(surf, cam, target, xs, y, z, dz):
    """Photos of ``surf`` from a strip of cameras at ``(x, y, z ± dz)`` (alternating) looking at
    ``target``, rendered (supersample=1), with 300 tie points: (project, renders, poses)."""
    poses = []
    for k, x in enumerate(xs):
        X0 = np.array([x, y, z + dz * (-1) ** k])
        poses.append((look_at(X0, target, up=(0, 0, 1)), X0))
    renders = [render(surf, cam, R, X0, supersample=1) for R, X0 in poses]
    return _add_sparse(synthetic_project(cam, poses), surf, renders, cam), renders, poses


@pytest.fixture(scope="module")
def relief():
    surf = relief_surface()
    cam = Camera("C", 640, 480, 620.0, 322.0, 238.0, k1=-0.04)
    proj, renders, _ = _strip_scene(surf, cam, np.array([0.5, 0.0, 0.7]), np.linspace(-0.35, 1.35, 5), -2.2, 0.7, 0.15)
    images = {iid: r.image for iid, r in zip(proj.images, renders)}
    return {"surf": surf, "cam": cam, "proj": proj, "renders": dict(zip(proj.images, renders)), "images": images}


@pytest.fixture(scope="module")
def relief_result(relief):
    return dense_reconstruct(relief["proj"], relief["images"], DenseOptions())


@pytest.fixture(scope="module")
def terrain():
    surf = terrain_surface()
    cam = Camera("A", 640, 480, 600.0, 320.0, 240.0)
    poses = []
    for x in (155.0, 245.0):
        X0 = np.array([x, 200.0, 400.0])
        poses.append((look_at(X0, (x, 200.0, 100.0)), X0))
    renders = [render(surf, cam, R, X0, supersample=1) for R, X0 in poses]
    proj = _add_sparse(synthetic_project(cam, poses), surf, renders, cam, n=200, seed=1)
    images = {iid: r.image for iid, r in zip(proj.images, renders)}
    return {"surf": surf, "cam": cam, "proj": proj, "renders": dict(zip(proj.images, renders)), "images": images}


def _true_normals(surf, xyz, h=1e-4):
    abc = surf.local(xyz)
    a, b = abc[:, 0], abc[:, 1]
    ha = (surf.height(a + h, b) - surf.height(a - h, b)) / (2 * h)
    hb = (surf.height(a, b + h) - surf.height(a, b - h)) / (2 * h)
    n = surf.normal[None] - ha[:, None] * surf.e1[None] - hb[:, None] * surf.e2[None]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ------------------------------------------------------------------------------- helpers
def test_scaled_camera_maps_pixels_by_scale():
    cam = Camera("c", 1000, 750, 900.0, 503.0, 371.0, k1=-0.1, k2=0.02, p1=1e-4, b1=0.5, b2=0.2)
    s = 0.4
    cs = scaled_camera(cam, s)
    assert (cs.width, cs.height) == (400, 300)
    R = look_at((0.3, -5.0, 0.2), (0, 0, 0))
    X = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    uv = project_pixels(cam, R, (0.3, -5.0, 0.2), X)
    uvs = project_pixels(cs, R, (0.3, -5.0, 0.2), X)
    np.testing.assert_allclose(uvs, s * uv, atol=1e-9)


def test_downscale_image_keeps_pixel_corner_convention():
    # a linear ramp in u: the value at output pixel centre u' must be the input value at u'/s
    W, H = 200, 100
    ramp = np.tile((np.arange(W) + 0.5)[None, :], (H, 1)).astype(np.float32)  # value = u of the pixel centre
    out = downscale_image(ramp, 0.5)
    assert out.shape == (50, 100)
    centre_u = (np.arange(100) + 0.5) / 0.5
    np.testing.assert_allclose(out[25, 5:-5], centre_u[5:-5], atol=1e-3)


# ------------------------------------------------------------------------ pair selection
@pytest.mark.slow
def test_select_pairs_by_base_ratio_angle_and_overlap(relief):
    opt = DenseOptions(pairs_per_image=2)
    cands = select_pairs(relief["proj"], opt)
    assert len(cands) == 10
    by = {(c.left, c.right): c for c in cands}
    # neighbours: B/D ≈ 0.23, angle ≈ 13°, all sparse points in common → selected
    for k in range(4):
        c = by[(f"S0{k}", f"S0{k + 1}")]
        assert c.selected and 0.2 < c.base_ratio < 0.26 and 12 < c.angle_deg < 14.5
        assert c.overlap > 0.95 and c.n_common > 250
    # the outermost pair exceeds the base-ratio window and is rejected with a reason
    assert not by[("S00", "S04")].selected and "base/distance" in by[("S00", "S04")].reason
    assert by[("S00", "S04")].score == 0.0
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    # a narrow angle window removes the wider pairs
    cands = select_pairs(relief["proj"], DenseOptions(max_angle_deg=15.0))
    assert {(c.left, c.right) for c in cands if c.selected} == {(f"S0{k}", f"S0{k + 1}") for k in range(4)}


@pytest.mark.slow
def test_select_pairs_without_sparse_points_uses_depth_range(relief):
    import copy

    proj = copy.deepcopy(relief["proj"])
    proj.points.clear()
    proj.observations.clear()
    assert not any(c.selected for c in select_pairs(proj, DenseOptions()))
    cands = select_pairs(proj, DenseOptions(depth_range=(2.0, 2.5)))
    sel = [c for c in cands if c.selected]
    assert sel and all(c.overlap > 0.5 for c in sel)
    with pytest.raises(NoStereoPairsError):
        dense_reconstruct(proj, relief["images"], DenseOptions())


# ------------------------------------------------------------------------------ matching
@pytest.mark.slow
def test_match_pair_depth_maps_against_rendered_depth(relief, relief_result):
    """Depth maps (in the distorted image geometry) vs the renderer's exact depth."""
    for iid, dm in relief_result.depth_maps.items():
        true = relief["renders"][iid].depth
        e = (dm.depth - true)[np.isfinite(dm.depth) & np.isfinite(true)]
        assert np.median(np.abs(e)) < 1.5e-3, iid  # measured 0.95–1.12 mm at D ≈ 2.2 m
        assert np.percentile(np.abs(e), 90) < 4e-3, iid  # measured 2.1–2.7 mm
        assert np.mean(np.abs(e) > 0.01) < 1e-3
        on_slab = np.isfinite(true)
        cover = np.isfinite(dm.depth[on_slab]).mean()
        assert cover > 0.8, iid  # measured 0.93-0.99 on the slab pixels


@pytest.mark.slow
def test_lr_check_removes_mismatches_of_a_one_sided_patch(relief):
    """A patch of foreign texture pasted into the right photo only (something seen by one
    camera): the left pixels matching into it get wrong disparities; the left–right check
    removes most of them (uniqueness ratio and speckle filter as by default)."""
    proj, imgs = relief["proj"], relief["images"]
    I1, I2 = proj.images["S01"], proj.images["S02"]
    cam = relief["cam"]
    right = imgs["S02"].copy()
    right[150:330, 250:430] = imgs["S02"][0:180, 0:180][::-1, ::-1]  # another part of the scene
    xyz = np.array([p.XYZ for p in proj.points.values()])
    true = relief["renders"]["S01"].depth
    ideal = cam.undistort_pixels(np.column_stack([np.tile(np.arange(640) + 0.5, 480),
                                                  np.repeat(np.arange(480) + 0.5, 640)]))
    from engine.surface.dense import _depth_from_match

    bad = {}
    for lr in (False, True):
        opt = DenseOptions(lr_check=lr)
        pm = match_pair(cam, I1.R(), I1.X0, imgs["S01"], cam, I2.R(), I2.X0, right, xyz, opt)
        D, _ = _depth_from_match(pm, 1, ideal, (480, 640), I1.R(), I1.X0, 0.3)
        e = np.abs(D - true)
        bad[lr] = int(np.sum(e > 0.01))
    assert bad[False] > 4000  # measured 6964 wrong pixels (> 1 cm) without the check
    assert bad[True] < 0.25 * bad[False]  # measured 1160 with it


@pytest.mark.slow
def test_subpixel_refinement_and_sgbm_modes(relief):
    """One pair (S01/S02, B/D 0.23): depth maps of both images vs the rendered depth. SGBM's
    1/16-px cost parabola locks to pixels; the NCC parabola halves the median error."""
    proj, imgs, cam = relief["proj"], relief["images"], relief["cam"]
    I1, I2 = proj.images["S01"], proj.images["S02"]
    xyz = np.array([p.XYZ for p in proj.points.values()])
    ideal = cam.undistort_pixels(np.column_stack([np.tile(np.arange(640) + 0.5, 480),
                                                  np.repeat(np.arange(480) + 0.5, 640)]))
    from engine.surface.dense import _depth_from_match

    med = {}
    for name, kw in (("sgbm", {}), ("ncc", {"refine": "ncc"}), ("hh", {"sgbm_mode": "hh"}),
                     ("3way", {"sgbm_mode": "3way"})):
        pm = match_pair(cam, I1.R(), I1.X0, imgs["S01"], cam, I2.R(), I2.X0, imgs["S02"], xyz, DenseOptions(**kw))
        assert pm.stats["num_disparities"] % 16 == 0 and pm.stats["valid_left"] > 90_000
        errs = []
        for which, iid, im in ((1, "S01", I1), (2, "S02", I2)):
            D, _ = _depth_from_match(pm, which, ideal, (480, 640), im.R(), im.X0, 0.3)
            e = np.abs(D - relief["renders"][iid].depth)
            errs.append(e[np.isfinite(e)])
        med[name] = float(np.median(np.concatenate(errs)))
    assert med["sgbm"] < 2.5e-3 and med["hh"] < 2.5e-3 and med["3way"] < 2.5e-3  # measured 1.9, 1.7, 1.9 mm
    assert med["ncc"] < 1.2e-3 and med["ncc"] < 0.7 * med["sgbm"]  # measured 0.85 mm


# -------------------------------------------------------------------------------- fusion
@pytest.mark.slow
def test_dense_relief_fused_cloud_accuracy_and_coverage(relief, relief_result):
    surf = relief["surf"]
    cloud = relief_result.cloud
    d = surf.distance(cloud.xyz)
    assert len(cloud) > 80_000
    assert np.median(np.abs(d)) < 1.0e-3  # measured 0.68 mm (GSD 3.5 mm, σ_D ≈ 4.5 mm per pair)
    assert np.percentile(np.abs(d), 90) < 2.5e-3  # measured 1.69 mm (1.74 before issue 15)
    assert np.percentile(np.abs(d), 99) < 4e-3  # measured 2.73 mm (3.2 before issue 15)
    abc = surf.local(cloud.xyz)
    beyond = (abc[:, 0] < -0.005) | (abc[:, 0] > 1.005) | (abc[:, 1] < -0.005) | (abc[:, 1] > 1.405)
    assert beyond.sum() < 50  # fringes beyond the slab's silhouette: measured 2 (3240 before issue 15)
    H, _, _ = np.histogram2d(abc[:, 0], abc[:, 1], bins=[50, 70], range=[[0, 1.0], [0, 1.4]])
    assert np.mean(H > 0) > 0.97  # 2 cm cells of the slab with points
    assert cloud.n_views.min() >= 3 and np.median(cloud.n_views) >= 4  # min_views 3 on this 5-image block
    assert set(relief_result.stats["fusion"]["min_views_effective"].values()) == {3}
    assert cloud.confidence.min() >= 0 and cloud.confidence.max() <= 1 and np.median(cloud.confidence) > 0.8
    # normals: from the depth-map gradient, towards the cameras (−Y side)
    nt = _true_normals(surf, cloud.xyz)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", cloud.normals, nt), -1, 1)))
    assert np.median(ang) < 8.0 and np.percentile(ang, 90) < 20.0
    assert np.all(cloud.normals[:, 1] < 0.2)
    # colours: mean of the photos ≈ the texture
    tex = surf.texture(abc[:, 0], abc[:, 1]) * 255
    assert np.median(np.abs(cloud.rgb.astype(float) - tex)) < 12
    assert cloud.sigma is not None and np.all(cloud.sigma > 0)
    # statistics and JSON summary
    d = relief_result.to_dict()
    assert d["cloud"]["points"] == len(cloud)
    assert set(d["stats"]["seconds"]) >= {"pairs", "matching", "fusion", "total"}
    import json
    json.dumps(d)


@pytest.mark.slow
def test_fusion_removes_depths_that_disagree_between_views(relief, relief_result):
    """Planted outliers: a 120×120 px block of one depth map pushed 5 % too far. With
    min_views = 2 none of it survives; with min_views = 1 it does."""
    surf = relief["surf"]
    dms = {k: DepthMap(v.image, v.camera, v.R, v.X0, v.depth.copy(), v.sigma, v.scale, v.pairs)
           for k, v in relief_result.depth_maps.items()}
    blk = (slice(180, 300), slice(260, 380))
    dms["S02"].depth[blk] *= 1.05
    planted = int(np.isfinite(dms["S02"].depth[blk]).sum())
    assert planted > 10000
    out = {}
    for mv in (1, 2):
        cloud, stats = fuse_depth_maps(dms, None, DenseOptions(min_views=mv))
        out[mv] = int(np.sum(np.abs(surf.distance(cloud.xyz)) > 0.05))
    assert out[1] > 0.9 * planted
    assert out[2] == 0


def test_voxel_downsample():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 1, (5000, 3))
    n = rng.normal(size=(5000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    c = PointCloud(xyz, rng.integers(0, 255, (5000, 3)), n, np.full(5000, 2), np.full(5000, 0.01))
    v = voxel_downsample(c, 0.25)
    assert len(v) == 64
    assert np.allclose(np.linalg.norm(v.normals, axis=1), 1)
    assert v.n_views.max() == 2
    key = np.floor(v.xyz / 0.25)
    assert len(np.unique(key, axis=0)) == 64  # means stay in their voxels


# ------------------------------------------------------------------------------- terrain
def test_terrain_nadir_pair_downscaled(terrain):
    surf = terrain["surf"]
    opt = DenseOptions(max_image_size=480)
    res = dense_reconstruct(terrain["proj"], terrain["images"], opt)
    dm = res.depth_maps["S00"]
    assert dm.depth.shape == (360, 480) and dm.scale == pytest.approx(0.75)
    c = res.cloud
    dz = surf.distance(c.xyz)  # vertical for terrain
    assert len(c) > 60_000
    # metres at D ≈ 300 m; GSD 0.67 m (scaled), σ_D = D²/(f·B)·σ_d ≈ 0.67 m per 0.3 px
    assert np.median(np.abs(dz)) < 0.4  # measured 0.28 m
    assert np.percentile(np.abs(dz), 95) < 1.0  # measured 0.70 m
    assert np.percentile(np.abs(dz), 99.9) < 3.5  # no gross errors (measured 2.4 m; max 4.4 m)
    assert np.abs(dz).max() < 10.0  # window-border blunders were 52 m before the range-end mask
    # the overlap area (≈ 230 × 240 m) is covered
    H, _, _ = np.histogram2d(c.xyz[:, 0], c.xyz[:, 1], bins=[20, 20], range=[[100, 300], [100, 300]])
    assert np.mean(H > 0) > 0.95


# --------------------------------------------------------------------------- robustness
def test_progress_and_cancel(terrain):
    seen = []

    def prog(f, m):
        seen.append(f)
        return len(seen) < 3

    with pytest.raises(Cancelled):
        dense_reconstruct(terrain["proj"], terrain["images"], DenseOptions(max_image_size=320), progress=prog)
    seen.clear()
    res = dense_reconstruct(terrain["proj"], terrain["images"], DenseOptions(max_image_size=320),
                            progress=lambda f, m: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == pytest.approx(1.0) and np.all(np.diff(seen) >= 0)
    assert len(res.cloud) > 1000


def test_bad_options_and_image_size(terrain):
    with pytest.raises(ValueError):
        DenseOptions(block_size=4).validate()
    with pytest.raises(ValueError):
        DenseOptions(sgbm_mode="bm").validate()
    imgs = {k: v[:100] for k, v in terrain["images"].items()}
    from engine.errors import DegenerateGeometryError
    with pytest.raises(DegenerateGeometryError):
        dense_reconstruct(terrain["proj"], imgs, DenseOptions())


# ----------------------------------------------------------------------------------- CLI
def test_cli_dense_writes_cloud_depth_maps_summary_and_dsm(terrain, tmp_path, capsys):
    import json

    from PIL import Image as PILImage

    from engine.cli import main
    from engine.io.ply import read_ply
    from engine.io.project_csv import write_project

    proj_dir = tmp_path / "proj"
    write_project(terrain["proj"], proj_dir)
    (proj_dir / "images").mkdir()
    for iid, img in terrain["images"].items():
        PILImage.fromarray(img).save(proj_dir / "images" / f"{iid}.png")
    dsm, dtm = tmp_path / "dsm.tif", tmp_path / "dtm.tif"
    code = main(["dense", str(proj_dir), "--max-size", "320", "--dsm", str(dsm), "--dtm", str(dtm), "--gsd", "4",
                 "--json", str(tmp_path / "r.json")])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "[100.0%]" in cap.err and "matching pair S00/S01" in cap.err
    out = proj_dir / "dense"
    cloud = read_ply(out / "fused.ply")
    summary = json.loads((out / "summary.json").read_text())
    assert len(cloud) == summary["cloud"]["points"] > 10_000
    assert cloud.rgb is not None and cloud.normals is not None and cloud.n_views.min() >= 2
    d = np.load(out / "depth" / "S00.npz")
    assert d["depth"].shape == (240, 320) and float(d["scale"]) == pytest.approx(0.5)
    assert set(summary["stats"]["seconds"]) >= {"matching", "fusion", "writing"}
    from engine.io.raster import read_geotiff
    dem, _ = read_geotiff(dsm, as_dem=True)
    assert dem.dx == 4.0 and np.isfinite(dem.z).mean() > 0.5
    ok = np.isfinite(dem.z)
    r, c = np.nonzero(ok)
    X, Y = dem.x_min + (c + 0.5) * 4.0, dem.y_max - (r + 0.5) * 4.0
    truth = terrain["surf"].origin[2] + terrain["surf"].height(X, Y)
    assert np.median(np.abs(dem.z[ok] - truth)) < 1.0  # DSM (max per 4 m cell) vs the terrain
    assert dtm.exists() and summary["dtm"]["windows_cells"][0] == 3
    # a photo folder that does not exist → input error naming it (exit code 2)
    code = main(["dense", str(proj_dir), "--image-dir", str(tmp_path / "nowhere"), "--overwrite"])
    err = capsys.readouterr().err
    assert code == 2 and "nowhere: image_dir: photo folder does not exist" in err
    # missing photos → input error (exit code 2) naming images.csv and the image
    (proj_dir / "images").rename(tmp_path / "elsewhere")
    code = main(["dense", str(proj_dir), "--overwrite"])
    err = capsys.readouterr().err
    assert code == 2 and "images.csv" in err and "file: photo of S0" in err and "not found: tried" in err


# ------------------------------------------------------------------------------ real data
@pytest.mark.pycolmap
@pytest.mark.slow
def test_sceaux_castle_subset_dense(data_dir):
    """Four central Sceaux castle photos: SfM (engine.sfm.reconstruction, 800 px SIFT) → dense at 480 px
    (≈ 20 s). The fused cloud must run through the SfM points: nearly every sparse point has
    dense neighbours and lies on their local plane within 0.2 % of the object distance."""
    from scipy.spatial import cKDTree

    from engine.io.raster import read_image
    from engine.sfm.reconstruction import SfMOptions, run_sfm

    folder = data_dir / "sceaux_castle" / "images"
    if not folder.is_dir():
        pytest.skip("sceaux_castle not present")
    paths = [folder / f"100_710{k}.JPG" for k in (3, 4, 5, 6)]
    res = run_sfm(paths, SfMOptions(max_image_size=800, num_threads=2, max_num_features=4000))
    proj = res.project
    assert len(res.registered) == 4
    byfile = {im.file: iid for iid, im in proj.images.items()}
    imgs = {byfile[p.name] if p.name in byfile else p.name: read_image(p) for p in paths}
    dres = dense_reconstruct(proj, imgs, DenseOptions(max_image_size=480))
    cloud = dres.cloud
    assert len(cloud) > 30_000
    sp = np.array([q.XYZ for q in proj.points.values() if q.XYZ is not None])
    X0 = np.array([im.X0 for im in proj.images.values()])
    D = np.median(np.linalg.norm(sp[:, None] - X0[None], axis=2))
    dk, ik = cKDTree(cloud.xyz).query(sp, k=12)
    near = dk[:, -1] < 0.01 * D  # 12 dense neighbours within 1 % of the distance
    assert near.mean() > 0.9  # measured 0.98
    P = cloud.xyz[ik[near]]
    c = P.mean(axis=1)
    n = np.linalg.svd(P - c[:, None], full_matrices=False)[2][:, 2]
    dp = np.abs(np.einsum("ij,ij->i", sp[near] - c, n))  # sparse point to the local dense plane
    assert np.median(dp) / D < 2e-3  # measured 1.0e-3 (≈ 0.5 px at the 480 px matching scale)
    assert np.median(cloud.n_views) >= 3
