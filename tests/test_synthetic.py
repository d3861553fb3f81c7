"""The synthetic ground truth used by the surface/ortho tests is itself exact."""
from __future__ import annotations

import numpy as np

from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.synthetic import look_at, relief_surface, render, synthetic_project, terrain_surface


def test_look_at_frame():
    X0 = np.array([0.5, -2.0, 0.7])
    R = look_at(X0, [0.5, 0.0, 0.7])
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 2], [0, -1, 0])      # photo +z points back to the camera
    assert np.allclose(R[:, 0], [1, 0, 0])       # looking north: east is to the right
    Rn = look_at([0, 0, 100], [0, 0, 0])          # nadir with up = Z falls back to +Y up
    assert np.allclose(Rn[:, 1], [0, 1, 0]) and np.allclose(Rn[:, 2], [0, 0, 1])


def test_render_is_exact_with_distortion():
    """Every hit pixel's object point lies on the surface and projects to the pixel centre."""
    s = relief_surface(seed=7)
    cam = Camera("c", 160, 120, 180.0, 81.0, 59.5, k1=-0.08, k2=0.01, p1=1e-3)
    X0 = np.array([1.2, -1.3, 0.9])
    R = look_at(X0, [0.5, 0.0, 0.7])
    r = render(s, cam, R, X0, supersample=1)
    hit = np.isfinite(r.xyz[..., 0])
    assert 0.3 < hit.mean() < 1.0
    v, u = np.mgrid[0:120, 0:160] + 0.5
    uv = project_pixels(cam, R, X0, r.xyz[hit])
    assert np.abs(uv - np.stack([u[hit], v[hit]], -1)).max() < 1e-6
    assert np.abs(s.distance(r.xyz[hit])).max() < 1e-9
    assert np.all(r.image[~hit] == 128)  # background grey
    assert r.image[hit].std() > 30       # a rich texture
    # depth along the viewing axis is positive and consistent with xyz
    d = -((r.xyz[hit] - X0) @ R[:, 2])
    assert np.allclose(d, r.depth[hit]) and d.min() > 0


def test_terrain_mesh_and_project():
    s = terrain_surface(seed=3, size=100.0, relief=5.0)
    V, F = s.mesh(10.0)
    assert V.shape == (121, 3) and F.shape == (200, 3)
    assert np.abs(s.distance(V)).max() < 1e-9
    cam = Camera("a", 64, 48, 60.0, 32, 24)
    X0 = np.array([50.0, 50.0, 300.0])
    p = synthetic_project(cam, [(look_at(X0, [50, 50, 100]), X0)])
    im = p.images["S00"]
    assert im.oriented and np.allclose(im.R(), look_at(X0, [50, 50, 100]), atol=1e-12)
