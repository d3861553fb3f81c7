"""DSM from a cloud and DTM by the progressive morphological filter (engine.surface.dsm).

Synthetic truth: ``terrain_surface()`` (400 × 400 m, ±20 m rolling terrain) with box
"buildings" added to the surface (seed 1460-1491: a matched DSM runs over roofs, the DTM must
not)."""
from __future__ import annotations

import numpy as np
import pytest

from engine.geometry.collinearity import DEM
from engine.surface.dsm import GroundFilterOptions, dsm_from_cloud, dtm_from_dsm, fill_holes
from engine.errors import DegenerateGeometryError
from engine.pointcloud import PointCloud
from engine.synthetic import terrain_surface

BUILDINGS = [  # (x0, y0, width, depth, height) in metres
    (40, 60, 30, 20, 12.0), (150, 150, 25, 25, 8.0), (260, 90, 12, 35, 15.0), (300, 300, 35, 30, 6.0),
    (90, 300, 15, 15, 20.0), (200, 250, 20, 10, 4.0),
]


def _terrain(relief=10.0):
    return terrain_surface(relief=relief)  # rolling terrain, steepest slope ≈ 0.35


def _terrain_grid(cell=1.0):
    surf = _terrain()
    n = int(400 / cell)
    c = (np.arange(n) + 0.5) * cell
    X, Y = np.meshgrid(c, c[::-1])  # north-up rows
    Z = surf.origin[2] + surf.height(X, Y)
    return X, Y, Z


def _with_buildings(X, Y, Z):
    S = Z.copy()
    mask = np.zeros(Z.shape, bool)
    for x0, y0, w, d, h in BUILDINGS:
        m = (X >= x0) & (X < x0 + w) & (Y >= y0) & (Y < y0 + d)
        S[m] = Z[m].max() + h  # flat roof above the highest ground under it
        mask |= m
    return S, mask


def test_dsm_from_cloud_statistics_and_georeference():
    rng = np.random.default_rng(0)
    # ~40 points per 1 m cell of a tilted plane z = 0.1 x + 0.2 y
    xy = rng.uniform(0, 20, (16000, 2)) + np.array([1000.0, 5000.0])
    z = 0.1 * (xy[:, 0] - 1000) + 0.2 * (xy[:, 1] - 5000)
    pts = np.column_stack([xy, z])
    dem = dsm_from_cloud(PointCloud(pts), 1.0, stat="mean", fill_max_cells=0)
    assert dem.x_min == 1000.0 and dem.y_max == 5020.0 and dem.z.shape == (20, 20)
    # cell centre heights of the plane (mean of uniform points ≈ plane at the centre)
    zc = dem.sample(np.array([1010.5]), np.array([5010.5]))[0]
    assert zc == pytest.approx(0.1 * 10.5 + 0.2 * 10.5, abs=0.03)  # (1010.5, 5010.5) is a cell centre
    # max / min / median on an exact configuration
    pts = np.array([[0.2, 0.2, 1.0], [0.7, 0.4, 3.0], [0.5, 0.9, 2.0], [1.5, 0.5, 7.0]])
    for stat, want in (("max", 3.0), ("min", 1.0), ("median", 2.0), ("mean", 2.0)):
        d = dsm_from_cloud(pts, 1.0, stat=stat, bounds=(0, 0, 3, 1), fill_max_cells=0)
        assert d.z.shape == (1, 3)
        assert d.z[0, 0] == pytest.approx(want) and d.z[0, 1] == 7.0 and np.isnan(d.z[0, 2])
    with pytest.raises(DegenerateGeometryError):
        dsm_from_cloud(np.zeros((0, 3)), 1.0)
    with pytest.raises(ValueError):
        dsm_from_cloud(pts, 1.0, stat="mode")


def test_fill_holes_laplace_and_linear_with_distance_limit():
    y, x = np.mgrid[0:40, 0:40].astype(float)
    z = 2.0 * x + 0.5 * y
    h = z.copy()
    h[10:14, 10:16] = np.nan  # small hole: filled exactly (linear surface)
    h[25:40, 25:40] = np.nan  # big corner gap: only up to 3 cells filled
    for method in ("laplace", "linear"):
        f = fill_holes(h, 3.0, method=method)
        np.testing.assert_allclose(f[10:14, 10:16], z[10:14, 10:16], atol=1e-6)  # planes are reproduced
        assert np.isfinite(f[25:28, 25:40]).all()
        assert np.isnan(f[32:, 32:]).all()
        # the 3-cell band next to the unfilled gap: near the plane (slope 2 per cell); the
        # membrane bends towards its free edge (measured 2.7), linear is exact inside the hull
        assert np.max(np.abs(f[25:28, 25:37] - z[25:28, 25:37])) < 3.5
    np.testing.assert_allclose(fill_holes(h, 3.0, method="linear")[25:28, 25:37], z[25:28, 25:37], atol=1e-9)
    with pytest.raises(ValueError):
        fill_holes(h, 3.0, method="cubic")
    # everything filled when no limit is given; the Laplace fill stays within the data range
    f = fill_holes(h)
    assert np.isfinite(f).all() and f.min() >= np.nanmin(h) - 1e-9 and f.max() <= np.nanmax(h) + 1e-9


def test_dtm_removes_buildings_and_keeps_terrain():
    X, Y, Z = _terrain_grid(1.0)
    S, bmask = _with_buildings(X, Y, Z)
    rng = np.random.default_rng(1)
    S = S + rng.normal(0, 0.1, S.shape)  # matching noise
    S[200:203, 50:60] = np.nan  # a few no-data cells stay no data
    dsm = DEM(S, 0.0, 400.0, 1.0, 1.0)
    slope = np.max(np.hypot(*np.gradient(Z, 1.0)))
    assert slope < 0.5  # the terrain's steepest slope (measured 0.35): the filter's slope option
    res = dtm_from_dsm(dsm, GroundFilterOptions(max_window_m=40.0, slope=0.5, dh0=0.5, dh_max=3.0))
    assert res.windows == [3, 5, 9, 17, 33, 41]
    dtm = res.dtm.z
    assert np.isnan(dtm[200:203, 50:60]).all() and np.isfinite(dtm).sum() == S.size - 30
    err = np.abs(dtm - Z)
    ok = np.isfinite(err)
    # the DSM is not the DTM: roofs stand 4-20 m above the ground
    assert np.nanmin((S - Z)[bmask]) > 3.5
    # ... but the DTM is the ground, under the buildings too
    assert np.percentile(err[bmask & ok], 95) < 0.8  # measured 0.51 m (interpolated under the roofs)
    assert np.max(err[bmask & ok]) < 1.0  # measured 0.60 m
    assert np.percentile(err[~bmask & ok], 95) < 0.3  # measured 0.20 m (the DSM noise is σ = 0.1 m)
    # the object mask finds the buildings and leaves most terrain as ground
    assert (~res.ground[bmask]).mean() > 0.95
    assert (~res.ground[~bmask & ok]).mean() < 0.01
    d = res.to_dict()
    assert d["object_fraction"] == pytest.approx(bmask.mean(), abs=0.01)  # 1.9 % of the area is buildings


def test_dsm_dtm_from_cloud_roundtrip():
    """Cloud sampled from terrain + buildings → DSM (max) at 2 m → DTM within 0.6 m of the terrain."""
    surf = _terrain()
    rng = np.random.default_rng(2)
    n = 120_000
    X = rng.uniform(0, 400, n)
    Y = rng.uniform(0, 400, n)
    Zg = surf.origin[2] + surf.height(X, Y)
    Z = Zg.copy()
    for x0, y0, w, d, h in BUILDINGS:
        m = (X >= x0) & (X < x0 + w) & (Y >= y0) & (Y < y0 + d)
        Z[m] = Zg[m].max() + h
    keep = ~((X > 320) & (Y < 60))  # an unobserved corner: no data
    cloud = PointCloud(np.column_stack([X, Y, Z])[keep])
    dsm = dsm_from_cloud(cloud, 2.0, stat="max", fill_max_cells=2)
    assert dsm.z.shape == (200, 200)
    assert np.isnan(dsm.z[-25:, -35:]).all()  # the gap is too large to fill
    res = dtm_from_dsm(dsm, GroundFilterOptions(max_window_m=40.0))
    xc = dsm.x_min + (np.arange(200) + 0.5) * 2.0
    yc = dsm.y_max - (np.arange(200) + 0.5) * 2.0
    XX, YY = np.meshgrid(xc, yc)
    truth = surf.origin[2] + surf.height(XX, YY)
    err = np.abs(res.dtm.z - truth)
    assert np.nanpercentile(err, 95) < 0.6
    assert np.nanmax(err) < 1.5  # measured 0.76 m
