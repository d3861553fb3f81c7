"""Sceaux castle surface chain on real photos (issue 6): SfM → dense → mesh → atlas → texture → export.

The engine's workflow (:func:`engine.workflows.orient.orient_photos`, then
:func:`engine.workflows.surface.build_surface`), reduced from ``benchmarks/bench_surface_sceaux.py``
(which runs the same stage functions one by one for its timings): the four central photos
100_7103…7106 (2832×2128), SfM at 640 px (4000 SIFT features), dense matching at 480 px,
Poisson depth 8 with one thread, decimated to 20 000 faces, a 1024² texture baked from three of
the photos (downscaled to 1024 px) — 100_7105 is held out and serves as an independent colour
check — exported to OBJ and GLB and re-loaded with trimesh.

Quality asserted against the data (:mod:`engine.surface.quality`; the free SfM network has an
arbitrary scale, so distances are in % of the object distance D = median distance of the SfM
points to the projection centres): the fused cloud runs through the SfM points, the mesh
vertices lie on the fused cloud, the atlas texels are filled and the texture's colours agree
with the photo it was baked from and with the held-out photo at the same surface points
(visibility from that photo's own dense depth map).  Measured values are quoted next to each bound.

Runtime (measured): 19 s wall at load 5 on the shared 2-core machine, 33–38 s with the full
benchmark running beside it (load 8–9).
Skips when ``../shared/data/sceaux_castle`` is absent.
"""
from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest

PHOTOS = ("100_7103.JPG", "100_7104.JPG", "100_7105.JPG", "100_7106.JPG")
HELD_OUT = "100_7105.JPG"

pytestmark = [pytest.mark.pycolmap, pytest.mark.data, pytest.mark.slow]


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    from conftest import DATA
    from scipy.spatial import cKDTree

    from engine.sfm.options import SfMOptions
    from engine.surface.quality import colour_agreement, object_distance, sparse_to_dense
    from engine.workflows.orient import GeoreferencePolicy, OrientOptions, orient_photos
    from engine.workflows.photos import Photos
    from engine.workflows.surface import ExportOptions, OriginMode, SurfaceOptions, build_surface

    folder = DATA / "sceaux_castle" / "images"
    if not folder.is_dir():
        pytest.skip("sceaux_castle not present")
    out = tmp_path_factory.mktemp("sceaux_surface")
    sfm = SfMOptions(max_image_size=640, max_num_features=4000, num_threads=2, output_dir=str(out / "project"))
    oriented = orient_photos([folder / p for p in PHOTOS], OrientOptions(sfm=sfm, georeference=GeoreferencePolicy.NONE))
    proj = oriented.project
    opt = SurfaceOptions.from_profile("standard", dense_image_size=480, target_faces=20_000, octree_depth=8,
                                      texture_size=1024, texture_photo_max_side=1024)
    opt.mesh.num_threads = 1
    opt.export = ExportOptions(formats=("obj", "glb"), origin=OriginMode.NONE)
    photos = Photos(proj)
    views = sorted(i for i, im in proj.images.items() if im.oriented)
    held = [i for i in views if os.path.basename(proj.images[i].file) == HELD_OUT]
    res = build_surface(proj, opt, out, photos=photos, texture_images=[i for i in views if i not in held])
    full = {i: photos.rgb(i) for i in views}
    maps = res.dense.depth_maps
    dv = cKDTree(res.dense.cloud.xyz).query(res.mesh.vertices)[0]
    return SimpleNamespace(
        oriented=oriented, project=proj, res=res, out=out, held=held,
        sparse_to_dense=sparse_to_dense(proj, res.dense.cloud.xyz),
        vertex_to_cloud_pct=100 * dv / object_distance(proj),
        colour=colour_agreement(res.mesh_uv, res.texture, proj, full, maps, n=20_000, seed=0),
        held_colour=colour_agreement(res.mesh_uv, res.texture, proj, full, maps, views=held, n=20_000, seed=1))


def test_sfm_and_dense(chain):
    sfm = chain.oriented.detail.sfm
    assert len(chain.oriented.registered) == 4
    assert sfm.stats["mean_reprojection_error_px"] < 1.0  # measured 0.54 px
    cloud = chain.res.dense.cloud
    assert len(cloud) >= 60_000  # measured 104 k
    q = chain.sparse_to_dense
    assert q["median_pct_of_distance"] < 0.3  # measured 0.135 % of D
    assert q["p90_pct_of_distance"] < 0.7  # measured 0.32 %
    assert np.median(cloud.n_views) >= 3


def test_mesh_on_cloud(chain):
    m = chain.res.mesh
    assert abs(len(m.faces) - 20_000) <= 200
    assert m.stats["depth"] == 8
    assert np.median(chain.vertex_to_cloud_pct) < 0.25  # measured 0.11 % at depth 9
    assert np.percentile(chain.vertex_to_cloud_pct, 95) < 0.7
    assert np.all(np.isfinite(m.vertices))


def test_texture_filled_and_consistent(chain):
    tres = chain.res.texture
    t = tres.stats
    assert len(tres.view_ids) == 3 and len(chain.held) == 1 and chain.held[0] not in tres.view_ids
    assert t["faces_textured"] / t["faces"] > 0.9  # faces seen by the held-out photo only stay untextured
    assert t["coverage"] > 0.4  # share of the 1024² square inside charts
    assert t["texels_unsampled"] < 0.05 * t["texels_covered"]
    tex, cov = tres.texture, tres.coverage
    assert (tex[cov].max(axis=1) > 0).mean() > 0.97  # chart texels carry photo colour, not black
    c = chain.colour
    assert c["samples"] > 15_000
    assert c["chosen_view_mad"] < 9.0  # grey levels; measured 5.6 (gains and blending included)
    assert c["chosen_view_mad_levelled"] < 8.0  # photo × the view's seam gain: measured 5.0
    h = chain.held_colour
    assert h["other_views_pairs"] > 8000  # surface points visible in the held-out photo: measured 15.8 k
    assert h["other_views_mad"] < 15.0  # measured 9.2 grey levels (another exposure, 1024 px photos)
    assert h["other_views_median_ad"] < 9.0  # measured 5.2
    assert c["shuffled_mad"] > 3 * h["other_views_mad"]  # randomly paired points: no agreement (measured 55)
    # the texture agrees with the held-out photo as well as the baking photo itself does (measured 9.1 vs 9.9)
    assert h["other_views_mad_gain_fitted"] < 1.2 * h["photo_pairs_mad_gain_fitted"]


def test_exports_reload(chain):
    import trimesh
    from scipy.spatial import cKDTree

    out = chain.out
    mesh_uv = chain.res.mesh_uv
    obj = trimesh.load(out / "model.obj", force="mesh", process=False)
    glb = trimesh.load(out / "model.glb", force="mesh", process=False)
    F = len(mesh_uv.faces)
    assert len(obj.faces) == F and len(glb.faces) == F
    scale = chain.sparse_to_dense["object_distance"]
    tree = cKDTree(np.asarray(mesh_uv.vertices))
    for m in (obj, glb):  # every re-loaded vertex is a vertex of the baked mesh (OBJ 6 decimals, GLB float32)
        assert tree.query(np.asarray(m.vertices))[0].max() < 1e-5 * scale
    img = obj.visual.material.image
    assert img is not None and img.size == (1024, 1024)
    assert (out / "model.png").is_file() and (out / "project" / "images.csv").is_file()
