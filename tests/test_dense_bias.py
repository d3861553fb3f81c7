"""The per-pair disparity-bias correction of dense matching (engine.surface.dense, ``bias_correction``).

Scene: the carved slab ``relief_surface()`` photographed by three convergent 640×480 cameras
from 2.2 m (f = 620 px, GSD ≈ 3.5 mm), rendered exactly (engine.synthetic); 600 sparse
"tie points" on the surface with their true coordinates (what a bundle adjustment gives to
within its precision).  A depth map is compared with the renderer's exact depth.

* Exact orientation: SGBM's own bias is small here (−0.12 mm, +0.008 px); the correction may
  only move the depths by its own noise (≈ 0.01–0.02 px from 600 tie points, ≈ 0.3 mm at this
  D²/(f·B) ≈ 19 mm/px).
* Orientation that the pair gets slightly wrong (the second image's projection centre moved
  by 1 mm along the base, −0.23 px of disparity): the pair's depths are 3.6 mm off, a smooth
  systematic error that the correction removes while the tie points stay right.
* (On the embedded relief sample the bundle's residual image deformation leaves single pairs
  0.1–0.3 px off, of either sign by region and pair: −1.1 mm on the relief face for one pair,
  −0.3 mm after the correction.)
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.surface.dense import DenseOptions, dense_reconstruct
from engine.synthetic import look_at, relief_surface, render, synthetic_project
from test_dense import _add_sparse

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene():
    surf = relief_surface()
    cam = Camera("C", 640, 480, 620.0, 322.0, 238.0)
    target = np.array([0.5, 0.0, 0.7])
    poses = []
    for k, x in enumerate((0.1, 0.55, 1.0)):
        X0 = np.array([x, -2.2, 0.7 + 0.15 * (-1) ** k])
        poses.append((look_at(X0, target, up=(0, 0, 1)), X0))
    renders = [render(surf, cam, R, X0, supersample=2) for R, X0 in poses]
    return {"surf": surf, "cam": cam, "poses": poses, "renders": renders}


def _project(scene, shift=0.0):
    """The project of the scene (the second projection centre moved by ``shift`` along X) with
    the tie points (true coordinates) of test_dense's helper."""
    poses = list(scene["poses"])
    if shift:
        R, X0 = poses[1]
        poses[1] = (R, X0 + np.array([shift, 0.0, 0.0]))
    return _add_sparse(synthetic_project(scene["cam"], poses), scene["surf"], scene["renders"], scene["cam"],
                       n=600, seed=5)


def _depth_errors(scene, proj, **kw):
    ids = list(proj.images)
    images = {iid: r.image for iid, r in zip(ids, scene["renders"])}
    res = dense_reconstruct(proj, images, DenseOptions(min_views=1, **kw), pairs=[(ids[0], ids[1])])
    true = scene["renders"][0].depth
    dm = res.depth_maps[ids[0]]
    e = (dm.depth - true)[np.isfinite(dm.depth) & np.isfinite(true)]
    return e[np.abs(e) < 0.02], res.stats["pairs"][0]["bias_correction"]


def test_bias_correction_keeps_an_exact_pair(scene):
    proj = _project(scene)
    e0, b0 = _depth_errors(scene, proj, bias_correction=False)
    e1, b1 = _depth_errors(scene, proj)
    assert not b0["applied"] and b1["applied"] and b1["points_used"] > 500
    assert abs(np.median(e0)) < 0.35e-3       # measured −0.12 mm
    assert abs(np.median(e1)) < 0.35e-3       # measured +0.20 mm
    assert np.percentile(np.abs(e1), 90) < 1.05 * np.percentile(np.abs(e0), 90)  # 3.43 vs 3.48 mm


def test_bias_correction_removes_a_pair_specific_orientation_error(scene):
    proj = _project(scene, shift=0.001)   # one projection centre 1 mm off along the base
    e0, _ = _depth_errors(scene, proj, bias_correction=False)
    e1, b1 = _depth_errors(scene, proj)
    assert np.median(e0) > 2.5e-3             # measured 3.61 mm
    assert abs(np.median(e1)) < 0.4e-3        # measured 0.16 mm
    assert np.percentile(np.abs(e1), 90) < 0.7 * np.percentile(np.abs(e0), 90)  # 3.56 vs 6.48 mm
    assert b1["median_before_px"] < -0.15 and abs(b1["median_after_px"]) < 0.02   # −0.226 → 0.002 px


def test_bias_correction_needs_enough_tie_points(scene):
    proj = _project(scene)
    e, b = _depth_errors(scene, proj, bias_min_points=10_000)
    assert not b["applied"] and b["points"] < 10_000
