"""Sceaux castle surface chain on real photos (issue 6): SfM → dense → mesh → atlas → texture → export.

A reduced version of ``benchmarks/bench_surface_sceaux.py`` (same :func:`run_chain`): the four
central photos 100_7103…7106 (2832×2128), SfM at 640 px (4000 SIFT features), dense matching at
480 px, Poisson depth 8 with one thread, decimated to 20 000 faces, a 1024² texture baked from
three of the photos (downscaled to 1024 px) — 100_7105 is held out and serves as an independent
colour check — exported to OBJ and GLB and re-loaded with trimesh.

Quality asserted against the data (the free SfM network has an arbitrary scale, so distances
are in % of the object distance D = median distance of the SfM points to the projection centres):
the fused cloud runs through the SfM points, the mesh vertices lie on the fused cloud, the
atlas texels are filled and the texture's colours agree with the photo it was baked from and
with the held-out photo at the same surface points (visibility from that photo's own dense
depth map).  Measured values are quoted next to each bound.

Runtime (measured): 19 s wall at load 5 on the shared 2-core machine, 33–38 s with the full
benchmark running beside it (load 8–9).
Skips when ``../shared/data/sceaux_castle`` is absent.
"""
from __future__ import annotations

import importlib.util
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PHOTOS = ("100_7103.JPG", "100_7104.JPG", "100_7105.JPG", "100_7106.JPG")
HELD_OUT = "100_7105.JPG"

pytestmark = [pytest.mark.pycolmap, pytest.mark.data, pytest.mark.slow]



def _bench():
    spec = importlib.util.spec_from_file_location("bench_surface_sceaux", ROOT / "benchmarks" / "bench_surface_sceaux.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    from conftest import DATA

    folder = DATA / "sceaux_castle" / "images"
    if not folder.is_dir():
        pytest.skip("sceaux_castle not present")
    b = _bench()
    opt = b.ChainOptions(sfm_size=640, sfm_features=4000, dense_size=480, faces=20_000, poisson_depth=8,
                         poisson_threads=1, texture=1024, texture_photo_side=1024, threads=2,
                         formats=("obj", "glb"), colour_samples=20_000, quality_quarter=False, seed=0)
    out = tmp_path_factory.mktemp("sceaux_surface")
    rep, art = b.run_chain([folder / p for p in PHOTOS], opt, out_dir=out, log=None,
                           texture_views=[p for p in PHOTOS if p != HELD_OUT])
    held = {iid for iid, im in art["project"].images.items() if im.file == HELD_OUT}
    art["held_colour"] = b.colour_agreement(art["mesh_uv"], art["texture"], art["project"], art["photos"],
                                            art["dense"].depth_maps, views=sorted(held), n=20_000, seed=1)
    return rep, art, out


def test_sfm_and_dense(chain):
    rep, art, _ = chain
    s = rep["stages"]
    assert s["sfm"]["registered"] == 4
    assert s["sfm"]["mean_reprojection_error_px"] < 1.0  # measured 0.54 px
    assert s["dense"]["points"] >= 60_000  # measured 104 k
    q = s["dense"]["sparse_to_dense"]
    assert q["median_pct_of_distance"] < 0.3  # measured 0.135 % of D
    assert q["p90_pct_of_distance"] < 0.7  # measured 0.32 %
    assert s["dense"]["median_n_views"] >= 3


def test_mesh_on_cloud(chain):
    rep, art, _ = chain
    m = rep["stages"]["mesh"]
    assert abs(m["faces"] - 20_000) <= 200
    assert m["poisson_depth"] == 8
    vc = m["vertex_to_cloud"]
    assert vc["median_pct_of_distance"] < 0.25  # measured 0.11 % at depth 9
    assert vc["p95_pct_of_distance"] < 0.7
    assert np.all(np.isfinite(art["mesh"].vertices))


def test_texture_filled_and_consistent(chain):
    rep, art, _ = chain
    t = rep["stages"]["texture"]
    assert t["views"] == 3
    assert t["faces_textured_fraction"] > 0.9  # faces seen by the held-out photo only stay untextured
    assert t["texel_coverage"] > 0.4  # share of the 1024² square inside charts
    assert t["texels_unsampled"] < 0.05 * t["texels_covered"]
    tex = art["texture"].texture
    cov = art["texture"].coverage
    assert (tex[cov].max(axis=1) > 0).mean() > 0.97  # chart texels carry photo colour, not black
    c = rep["colour"]
    assert c["samples"] > 15_000
    assert c["chosen_view_mad"] < 9.0  # grey levels; measured 5.6 (gains and blending included)
    assert c["chosen_view_mad_levelled"] < 8.0  # photo × the view's seam gain: measured 5.0
    h = art["held_colour"]
    assert h["other_views_pairs"] > 8000  # surface points visible in the held-out photo: measured 15.8 k
    assert h["other_views_mad"] < 15.0  # measured 9.2 grey levels (another exposure, 1024 px photos)
    assert h["other_views_median_ad"] < 9.0  # measured 5.2
    assert c["shuffled_mad"] > 3 * h["other_views_mad"]  # randomly paired points: no agreement (measured 55)
    # the texture agrees with the held-out photo as well as the baking photo itself does (measured 9.1 vs 9.9)
    assert h["other_views_mad_gain_fitted"] < 1.2 * h["photo_pairs_mad_gain_fitted"]


def test_exports_reload(chain):
    import trimesh
    from scipy.spatial import cKDTree

    rep, art, out = chain
    mesh_uv = art["mesh_uv"]
    obj = trimesh.load(out / "model.obj", force="mesh", process=False)
    glb = trimesh.load(out / "model.glb", force="mesh", process=False)
    F = len(mesh_uv.faces)
    assert len(obj.faces) == F and len(glb.faces) == F
    scale = rep["stages"]["dense"]["sparse_to_dense"]["object_distance"]
    tree = cKDTree(np.asarray(mesh_uv.vertices))
    for m in (obj, glb):  # every re-loaded vertex is a vertex of the baked mesh (OBJ 6 decimals, GLB float32)
        assert tree.query(np.asarray(m.vertices))[0].max() < 1e-5 * scale
    img = obj.visual.material.image
    assert img is not None and img.size == (1024, 1024)
    assert (out / "model.png").is_file() and (out / "project" / "images.csv").is_file()
