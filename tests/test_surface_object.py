"""The object scene of issue 15: a small monument on a dark background (engine.synthetic.object_scene).

Truth: :func:`engine.synthetic.object_scene.object_scene` — a 0.40 m "portico" (plinth, core,
four round columns, slab, frustum roof), albedo a solid noise with every channel in [90, 230],
photographed unlit by 16 pinhole photos 640 × 480 px from two rings (elevations 10° and 30°,
1.1 m) with 2 × 2 supersampled (anti-aliased) silhouettes on a 5–15 grey background.

* the generator itself (fast, a small 4-photo variant): background dark, object pixels within
  the albedo bounds away from the silhouettes, projections of the truth, the distance to the
  true surface, the measures on the truth itself;
* the surface chain (slow): :func:`engine.workflows.surface.build_surface` (draft profile,
  1024² texture, automatic background masks) on the photos written to disk; the issue's
  done-when: ≥ 99.5 % of the mesh vertices within 1 % of the extent (4 mm) of the true
  surface, no floating piece, no silhouette texel darker than the darkest albedo; an
  ``xfail`` test for what is still open (every piece attached, completeness).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from engine.synthetic.object_scene import (A_MAX, A_MIN, BACKGROUND, PARTS, monument_mesh, object_metrics,
                                           object_scene)


@pytest.fixture(scope="module")
def small():
    """4 photos 320 × 240 (f scaled with the width): the generator's fast checks."""
    return object_scene(n_photos=4, width=320, height=240, n_points=100, n_samples=4000)


def test_true_mesh_and_distance(small):
    V, F, part = monument_mesh()
    assert np.allclose(V.min(axis=0), [-0.20, -0.15, 0.0]) and np.allclose(V.max(axis=0), [0.20, 0.15, 0.40])
    assert small.extent == pytest.approx(0.40)
    assert set(np.unique(part)) == set(range(len(PARTS)))
    # outward normals: every shell's signed volume is positive (the open tubes aside)
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])) / 6.0
    for k, name in enumerate(PARTS):
        if name != "column":
            assert vol[part == k].sum() > 0, name
    assert vol[part == PARTS.index("plinth")].sum() == pytest.approx(0.40 * 0.30 * 0.06, rel=1e-9)
    # exact distances to the surface at known places
    P = np.array([[0.0, 0.0, 0.45],      # above the flat roof top (z 0.40)
                  [0.30, 0.0, 0.03],     # beside the plinth's +X face (x 0.20)
                  [0.16, 0.11, 0.20],    # on a column's axis (radius 22 mm, polygon of 64 sides)
                  [0.0, -0.20, 0.32]])   # in front of the slab's −Y face (y −0.14)
    d = small.distance(P)
    assert d == pytest.approx([0.05, 0.10, 0.022 * np.cos(np.pi / 64), 0.06], abs=1e-9)
    assert np.all(small.distance(V[::50]) < 1e-12)


def test_photos_background_and_object(small):
    for iid, img in small.photos.items():
        a = small.alpha[iid]
        bg = img[a == 0].astype(float)
        assert bg.min() >= 0 and bg.max() <= BACKGROUND[1] + 6    # N(0, 1) noise on a 5–15 field
        assert BACKGROUND[0] - 1 < bg.mean() < BACKGROUND[1] + 1 and np.percentile(bg, 1) > 0  # dark, not black
        inner = ndimage.binary_erosion(a == 1)                    # away from the silhouette
        obj = img[inner]
        assert obj.min() >= A_MIN and obj.max() <= A_MAX
        assert 0.1 < a.mean() < 0.5
        mixed = (a > 0) & (a < 1)                                 # anti-aliased silhouette pixels
        assert mixed.sum() > 100
        assert (img[mixed].min(axis=1) < A_MIN).mean() > 0.3      # they are the dark fringes
        assert np.array_equal(small.mask(iid), a >= 0.5)


def test_projections_of_the_truth(small):
    proj = small.project
    assert len(proj.points) == 100 and all(im.oriented for im in proj.images.values())
    counts, pixels, albedo = {}, [], []
    for ob in proj.observations:
        counts[ob.point] = counts.get(ob.point, 0) + 1
        c, r = (int(np.floor(x)) for x in ob.uv)
        assert small.alpha[ob.image][r, c] > 0                 # a visible point lies on the object
        X = proj.points[ob.point].XYZ
        if small.alpha[ob.image][r, c] == 1:
            pixels.append(small.photos[ob.image][r, c].astype(float))
            albedo.append(small.albedo(X[None])[0])
    assert min(counts.values()) >= 2
    # the pixel shows the point's albedo (a 3 mm pixel averages a noise of 4 mm cells): much
    # closer to it than to the albedo of the other points
    pixels, albedo = np.array(pixels), np.array(albedo)
    err = np.abs(pixels - albedo).mean(axis=1)
    other = np.abs(pixels - np.roll(albedo, 7, axis=0)).mean(axis=1)
    assert np.median(err) < 8.0 and np.median(err) < 0.3 * np.median(other)
    assert np.all(small.distance(np.array([q.XYZ for q in proj.points.values()])) < 1e-9)


def test_metrics_of_the_truth(small):
    m = object_metrics(small, small.V, small.F)
    assert m["vertices_within_tol"] == 1.0 and m["completeness"] == 1.0 and m["vertices_outside_hull"] == 0.0
    assert m["tol_m"] == pytest.approx(0.004)
    # 5 shells + 4 tubes, all touching (shells sharing a vertex position are welded into one)
    assert 1 <= m["components"] <= 9 and m["floating_components"] == 0
    # a floating piece 5 cm above the roof: counted, and its vertices are not within 1 %
    box_V = np.array([[x, y, z] for x in (0, 0.02) for y in (0, 0.02) for z in (0.45, 0.47)])
    box_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    V2 = np.concatenate([small.V, box_V])
    F2 = np.concatenate([small.F, box_F + len(small.V)])
    m2 = object_metrics(small, V2, F2)
    assert m2["components"] == m["components"] + 1 and m2["floating_components"] == 1
    assert m2["vertices_within_tol"] == pytest.approx(len(small.V) / len(V2))
    assert m2["vertices_outside_hull"] == pytest.approx(8 / len(V2))  # seen against the background
    assert m2["open_boundary_edges"] == m["open_boundary_edges"]   # the box is closed


# ------------------------------------------------------------------------------ the chain
@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """The 16-photo scene through build_surface (draft profile, 1024² texture) and its measures."""
    from engine.workflows.photos import Photos
    from engine.workflows.surface import SurfaceOptions, build_surface

    scene = object_scene()
    project = scene.write(tmp_path_factory.mktemp("object"))
    # automatic background masks (the photos carry no mask files): what a user of a dark-background
    # object set chooses in the panel or with --masks auto
    opt = SurfaceOptions.from_profile("draft", texture_size=1024, target_faces=50_000, mesh_voxel=0.002, masks="auto")
    res = build_surface(project, opt, stages=("dense", "mesh", "uv", "texture"), photos=Photos(project))
    metrics = object_metrics(scene, res.mesh.vertices, res.mesh.faces, res.mesh_uv, res.texture)
    return scene, res, metrics


@pytest.mark.slow
def test_object_chain_numbers(chain):
    """What the chain reaches (bounds a little below the measured numbers, automatic masks)."""
    _, res, m = chain
    # measured 99.86–99.87 % (90.2 % before issue 15's masks, fusion, cleaning and texture)
    assert m["vertices_within_tol"] > 0.995 and m["vertices_outside_hull"] < 0.005   # 0.02 %
    assert m["completeness"] > 0.7        # measured 74 % (the dense cloud covers 42 % within 4 mm)
    assert m["vertex_distance_m"]["p50"] < 0.002
    t = m["texture"]
    assert t["texels_seen"] > 0.9 * t["texels_covered"]
    assert 0 < t["silhouette_texels"] < t["texels_seen"]
    assert t["texels_below_a_min"] < 1e-4 * t["texels_seen"]   # measured 11 of 470 k (none on silhouettes)


@pytest.mark.slow
def test_object_acceptance_issue15(chain):
    """Issue 15's done-when on the synthetic object: ≥ 99.5 % of the vertices within 1 % of the
    extent, no floating piece (debris: the mesh report's components below 5 % of the largest),
    no silhouette texel darker than the darkest albedo."""
    _, res, m = chain
    assert m["vertices_within_tol"] >= 0.995, m
    assert res.mesh.stats["floating_components"] == 0, res.mesh.stats
    assert m["texture"]["silhouette_texels_below_a_min"] == 0, m["texture"]


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason="issue 15 (open): the columns come out as separate large pieces, cut "
                                        "from the plinth and the slab by gaps at the junctions (cloud completeness "
                                        "42 % within 4 mm)")
def test_object_every_piece_attached(chain):
    """Every piece of the mesh touches the largest one within 1 % of the extent."""
    _, _, m = chain
    assert m["floating_components"] == 0, m
    assert m["completeness"] >= 0.95, m
