"""Collinearity: projection, Jacobians (vs finite differences), back-projection to plane / DEM."""
import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.geometry.collinearity import (project, project_with_depth, collinearity_jacobian, backproject_to_plane,
                                 backproject_to_dem, DEM, project_pixels, rays_from_photo)
from engine.errors import DegenerateGeometryError
from engine.geometry.rotation import matrix_from_opk

RNG = np.random.default_rng(7)
OPK = np.array([0.04, -0.03, 0.7])
X0 = np.array([468500.0, 5552400.0, 1200.0])
R = matrix_from_opk(*OPK)
F = 10000.0
PTS = np.column_stack([RNG.uniform(468000, 469000, 30), RNG.uniform(5552000, 5553000, 30), RNG.uniform(200, 300, 30)])


def test_projection_formula_of_the_seed():
    xy = project(PTS, R, X0, F, 12.0, -7.0)
    D = PTS - X0
    num_x = D @ R[:, 0]
    num_y = D @ R[:, 1]
    den = D @ R[:, 2]
    assert np.allclose(xy[:, 0], 12.0 - F * num_x / den)
    assert np.allclose(xy[:, 1], -7.0 - F * num_y / den)
    # vertical photo, no rotation: a point straight below projects to the principal point
    xy0, dz = project_with_depth([[1.0, 2.0, 0.0]], np.eye(3), [1.0, 2.0, 100.0], 50.0)
    assert np.allclose(xy0, 0) and dz[0] < 0


def test_jacobians_match_finite_differences():
    xy, Je, JX, Jio = collinearity_jacobian(PTS, OPK, X0, F, 12.0, -7.0)
    p0 = np.concatenate([X0, OPK])
    for k in range(6):
        h = 1e-3 if k < 3 else 1e-8
        e = np.zeros(6)
        e[k] = h
        a, b = p0 + e, p0 - e
        num = (project(PTS, matrix_from_opk(*a[3:]), a[:3], F, 12, -7) - project(PTS, matrix_from_opk(*b[3:]), b[:3], F, 12, -7)) / (2 * h)
        assert np.allclose(Je[:, :, k], num, rtol=1e-6, atol=1e-6 * np.abs(num).max())
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-3
        num = (project(PTS + e, R, X0, F, 12, -7) - project(PTS - e, R, X0, F, 12, -7)) / 2e-3
        assert np.allclose(JX[:, :, k], num, rtol=1e-6, atol=1e-9)
    num_f = (project(PTS, R, X0, F + 1e-3, 12, -7) - project(PTS, R, X0, F - 1e-3, 12, -7)) / 2e-3
    assert np.allclose(Jio[:, :, 0], num_f, rtol=1e-7)
    assert np.all(Jio[:, 0, 1] == 1) and np.all(Jio[:, 1, 2] == 1)


def test_backproject_to_plane_inverts_projection():
    xy = project(PTS, R, X0, F)
    back = backproject_to_plane(xy, R, X0, F, PTS[:, 2])
    assert np.abs(back - PTS).max() < 1e-6


def test_backproject_plane_behind_camera_raises():
    xy = project(PTS[:3], R, X0, F)
    with pytest.raises(DegenerateGeometryError):
        backproject_to_plane(xy, R, X0, F, 2000.0)  # plane above the camera


def _dem():
    x = np.arange(467900.0, 469100.0, 10.0) + 5.0
    y = np.arange(5553100.0, 5551900.0, -10.0) - 5.0
    Xg, Yg = np.meshgrid(x, y)
    z = 250 + 40 * np.sin((Xg - 468000) / 150.0) * np.cos((Yg - 5552000) / 200.0)
    return DEM(z, 467900.0, 5553100.0, 10.0, 10.0), (lambda X, Y: 250 + 40 * np.sin((X - 468000) / 150.0) * np.cos((Y - 5552000) / 200.0))


def test_dem_sampling_bilinear_exact_at_cell_centres():
    dem, fn = _dem()
    X = 467900.0 + 10 * 13 + 5.0
    Y = 5553100.0 - 10 * 7 - 5.0
    assert np.isclose(dem.sample(X, Y), dem.z[7, 13])
    assert np.isnan(dem.sample(460000.0, 5552000.0))


def test_backproject_to_dem_iterative_and_marching():
    dem, fn = _dem()
    XY = np.column_stack([RNG.uniform(468100, 468900, 40), RNG.uniform(5552100, 5552900, 40)])
    Z = dem.sample(XY[:, 0], XY[:, 1])
    P = np.column_stack([XY, Z])
    for Rm, C in [(R, X0), (matrix_from_opk(0.6, 0.3, 0.2), np.array([468500.0, 5551500.0, 700.0]))]:  # vertical and oblique
        xy = project(P, Rm, C, F)
        back = backproject_to_dem(xy, Rm, C, F, dem, tol=1e-5)
        ok = np.all(np.isfinite(back), axis=1)
        assert ok.sum() >= 38
        # the intersection lies on the ray and on the DEM
        assert np.abs(back[ok, 2] - dem.sample(back[ok, 0], back[ok, 1])).max() < 1e-3
        # and it is the first surface hit: equal to the true point unless occluded
        d = np.linalg.norm(back[ok] - P[ok], axis=1)
        assert np.median(d) < 1e-3


def test_project_pixels_with_distortion_roundtrip():
    cam = Camera("c", 8000, 6000, F, 4000.5, 2999.5, k1=-0.05, p2=1e-4)
    uv = project_pixels(cam, R, X0, PTS)
    xy = cam.pixel_to_photo_corrected(uv)
    assert np.abs(xy - project(PTS, R, X0, F)).max() < 1e-6
    rays = rays_from_photo(xy, R, F)
    D = PTS - X0
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    assert np.abs(rays - D).max() < 1e-9
