"""Orthophotos (engine.ortho.orthophoto): synthetic truth, tiling, true ortho, mosaic, plane, real frames."""
import json
import os

import numpy as np
import pytest

from engine.errors import Cancelled
from engine.geometry.camera import Camera
from engine.geometry.collinearity import DEM
from engine.errors import CollinearPointsError, TooFewPointsError
from engine.ortho.orthophoto import (OrthoPlane, OrthoView, gsd_from_scale, orthomosaic, orthorectify, visible_from,
                          write_orthophoto)
from engine.geometry.rotation import matrix_from_opk
from engine.io.opk_csv import read_opk_csv
from engine.synthetic import look_at, relief_surface, render, terrain_surface

DATA = "/work/shared/data/orthority_ngi_odm_testdata"


def _terrain_dem(surf, step=1.0):
    A, B, H = surf.grid(step)
    # surf.grid rows go along +b (north); DEM rows go south: flip; cell centres on the grid nodes
    return DEM(z=(H[::-1] + surf.origin[2]), x_min=A[0, 0] - step / 2, y_max=B[-1, 0] + step / 2, dx=step, dy=step)


def _cell_centres(grid):
    a = grid.x_min + (np.arange(grid.width) + 0.5) * grid.gsd
    b = grid.y_max - (np.arange(grid.height) + 0.5) * grid.gsd
    return np.meshgrid(a, b)


@pytest.fixture(scope="module")
def terrain():
    surf = terrain_surface(seed=3, size=400.0, relief=20.0)
    cam = Camera("c", 320, 240, f=300.0, cx=161.3, cy=119.2, k1=-0.05, k2=0.01, p1=1e-4, p2=-2e-4)
    X0 = np.array([200.0, 190.0, 400.0])
    R = look_at(X0, [205.0, 200.0, 100.0], up=(0, 1, 0))
    rr = render(surf, cam, R, X0, supersample=2)
    return surf, cam, R, X0, rr, _terrain_dem(surf)


@pytest.mark.parametrize("method,tol", [("nearest", 7.0), ("bilinear", 3.0), ("bicubic", 1.3), ("keys", 1.5)])
def test_ortho_equals_surface_texture(terrain, method, tol):
    surf, cam, R, X0, rr, dem = terrain
    res = orthorectify(rr.image, cam, R, X0, dem, gsd_m=1.0, resampling=method)
    AA, BB = _cell_centres(res.grid)
    tex = surf.texture(AA, BB) * 255.0
    d = np.abs(res.image.astype(float) - tex)[res.valid]
    # the photo has ~1.0 m pixels; nadir view of 351 × 263 m; distortion included
    assert res.image.dtype == np.uint8 and res.image.shape == (res.grid.height, res.grid.width, 3)
    assert 0.8 < res.coverage < 0.9
    assert d.mean() < tol, (method, d.mean())
    assert np.all(res.image[~res.valid] == 0)  # nodata outside the photo


def test_ortho_geometry_from_xyz_image(terrain):
    """Orthorectify the renderer's per-pixel object coordinates: each cell must get its own X, Y."""
    surf, cam, R, X0, rr, dem = terrain
    res = orthorectify(rr.xyz.astype(np.float32), cam, R, X0, dem, gsd_m=1.0, resampling="bilinear")
    assert res.image.dtype == np.float32
    AA, BB = _cell_centres(res.grid)
    ok = res.valid & np.isfinite(res.image).all(axis=-1)
    ex = np.abs(res.image[..., 0] - AA)[ok]
    ey = np.abs(res.image[..., 1] - BB)[ok]
    assert np.percentile(ex, 99) < 0.05 and np.percentile(ey, 99) < 0.05   # 5 % of a pixel
    assert np.all(np.isnan(res.image[~res.valid]))  # float photos: NaN nodata


@pytest.mark.parametrize("method", ["nearest", "bilinear", "bicubic"])
def test_tiling_is_identical(terrain, method):
    surf, cam, R, X0, rr, dem = terrain
    one = orthorectify(rr.image, cam, R, X0, dem, gsd_m=0.7, resampling=method, tile_px=4096)
    many = orthorectify(rr.image, cam, R, X0, dem, gsd_m=0.7, resampling=method, tile_px=48)
    np.testing.assert_array_equal(one.image, many.image)
    np.testing.assert_array_equal(one.valid, many.valid)


def test_multiband_bounds_nodata_progress(terrain, tmp_path):
    surf, cam, R, X0, rr, dem = terrain
    img = np.concatenate([rr.image.astype(np.uint16) * 200, rr.image[..., :2].astype(np.uint16)], axis=2)  # 5 bands
    res = orthorectify(img, cam, R, X0, dem, gsd_m=2.0, bounds=(0.0, 0.0, 400.0, 400.0), resampling="bilinear",
                       nodata=65535)
    assert res.image.shape == (200, 200, 5) and res.image.dtype == np.uint16
    assert np.all(res.image[~res.valid] == 65535) and 0.3 < res.coverage < 0.7
    ref = orthorectify(rr.image, cam, R, X0, dem, gsd_m=2.0, bounds=(0.0, 0.0, 400.0, 400.0))
    np.testing.assert_array_equal(res.valid, ref.valid)
    assert np.abs(res.image[..., 3:].astype(int) - ref.image[..., :2])[res.valid].max() <= 1
    # a camera looking up sees nothing: all nodata
    up = look_at(X0, X0 + [0, 0, 10.0], up=(0, 1, 0))
    assert orthorectify(rr.image, cam, up, X0, dem, gsd_m=4.0).n_valid == 0
    calls = []
    orthorectify(rr.image, cam, R, X0, dem, gsd_m=2.0, tile_px=64, progress=lambda f, m: calls.append(f))
    assert calls[0] == 0.0 and calls[-1] == 1.0 and len(calls) > 4
    with pytest.raises(Cancelled):
        orthorectify(rr.image, cam, R, X0, dem, gsd_m=2.0, tile_px=64, progress=lambda f, m: f < 0.5)
    # streamed GeoTIFF equals the in-memory ortho
    from engine.io.raster import read_geotiff
    out = write_orthophoto(tmp_path / "o.tif", rr.image, cam, R, X0, dem, 2.0, tile_px=64, epsg=32633)
    arr, g = read_geotiff(tmp_path / "o.tif")
    mem = orthorectify(rr.image, cam, R, X0, dem, gsd_m=2.0)
    np.testing.assert_array_equal(arr, mem.image)
    assert (g.x_min, g.y_max, g.dx, g.epsg) == (mem.grid.x_min, mem.grid.y_max, 2.0, 32633)
    assert out.n_valid == mem.n_valid and json.dumps(out.to_dict())


def _block_dsm():
    """Flat ground Z = 0 with a 20 × 20 × 10 m block over [40, 60]²; 1 m cells over [0, 100]²."""
    z = np.zeros((100, 100))
    z[40:60, 40:60] = 10.0  # rows 40..59 ↔ Y in [40, 60]
    return DEM(z=z, x_min=0.0, y_max=100.0, dx=1.0, dy=1.0)


def _analytic_visible(P, X0):
    """Segment P→X0 misses the block [40, 60]² × [0, 10] (slab test, block slightly shrunk)."""
    lo, hi = np.array([40.5, 40.5, -1.0]), np.array([59.5, 59.5, 10.0])
    D = X0 - P
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - P) / D
        t2 = (hi - P) / D
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= np.maximum(tmin, 1e-9)) & (tmin <= 1)
    return ~hit


def test_visibility_against_analytic_shadow():
    dsm = _block_dsm()
    X0 = np.array([50.0, -60.0, 60.0])  # camera south of the block, 45°-ish view
    a = np.arange(0.5, 100, 1.0)
    A, B = np.meshgrid(a, a)
    P = np.column_stack([A.ravel(), B.ravel(), dsm.sample(A.ravel(), B.ravel())])
    ground = P[:, 2] == 0.0
    vis = visible_from(P, X0, dsm)
    truth = _analytic_visible(P, X0)
    # away from the shadow boundary (±1.5 m) the test must be exact
    Pg, vg, tg = P[ground], vis[ground], truth[ground]
    far = np.array([np.all(_analytic_visible(Pg[i:i + 1] + off, X0) == tg[i]) for i in range(len(Pg))
                    for off in [np.zeros(3)]])
    near_edge = np.zeros(len(Pg), bool)
    for dx in (-1.5, 0, 1.5):
        for dy in (-1.5, 0, 1.5):
            near_edge |= _analytic_visible(Pg + [dx, dy, 0], X0) != tg
    assert far.all()
    assert np.all(vg[~near_edge] == tg[~near_edge])
    n_shadow = int((~tg).sum())
    assert n_shadow > 400  # the block hides a large strip north of it
    assert vis[~ground].all() or vis[~ground].mean() > 0.95  # roofs are visible


def test_true_ortho_and_mosaic_fill_occlusions():
    dsm = _block_dsm()
    cam = Camera("c", 200, 200, f=150.0, cx=100.0, cy=100.0)
    # "photos" whose pixel values encode the ground X coordinate: any ray gives its first hit
    views = []
    for X0 in (np.array([50.0, -40.0, 80.0]), np.array([50.0, 140.0, 80.0])):
        R = look_at(X0, [50.0, 50.0, 0.0], up=(0, 0, 1))
        v, u = np.mgrid[0:200, 0:200] + 0.5
        nrm = cam.pixel_to_normalized(np.column_stack([u.ravel(), v.ravel()]))
        d = np.column_stack([nrm[:, 0], -nrm[:, 1], -np.ones(len(nrm))]) @ R.T
        # first hit: the block [40, 60]² × [0, 10] (slab test) or else the ground Z = 0
        lo, hi = np.array([40.0, 40.0, -1e-9]), np.array([60.0, 60.0, 10.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - X0) / d, (hi - X0) / d
        tmin = np.max(np.minimum(t1, t2), axis=1)
        tmax = np.min(np.maximum(t1, t2), axis=1)
        t = np.where((tmax >= tmin) & (tmin > 0), tmin, -X0[2] / d[:, 2])
        img = (X0[0] + t * d[:, 0]).astype(np.float32)
        views.append(OrthoView(img.reshape(200, 200), cam, R, X0, f"v{len(views)}"))
    one = orthorectify(views[0].image, cam, views[0].R, views[0].X0, dsm, 1.0, bounds=(20, 20, 80, 80),
                       true_ortho=True)
    plain = orthorectify(views[0].image, cam, views[0].R, views[0].X0, dsm, 1.0, bounds=(20, 20, 80, 80))
    AA, BB = _cell_centres(one.grid)
    assert one.n_occluded > 300 and plain.n_valid - one.n_valid == one.n_occluded
    err_true = np.abs(one.image - AA)[one.valid]
    err_plain = np.abs(plain.image - AA)[plain.valid]
    assert np.percentile(err_true, 99) < 1.0        # visible cells carry their own X
    assert np.percentile(err_plain, 99) > 1.0 or err_plain.max() > 5.0   # the plain ortho has ghosts
    mos = orthomosaic(views, dsm, 1.0, bounds=(20, 20, 80, 80), resampling="bilinear", true_ortho=True,
                      feather_px=3, tile_px=16)
    mos1 = orthomosaic(views, dsm, 1.0, bounds=(20, 20, 80, 80), resampling="bilinear", true_ortho=True,
                       feather_px=3, tile_px=1000)
    np.testing.assert_array_equal(mos.image, mos1.image)
    assert mos.n_occluded == mos1.n_occluded  # counted once per cell, not again in tile margins
    solo = orthomosaic(views[:1], dsm, 1.0, bounds=(20, 20, 80, 80), resampling="bilinear", true_ortho=True,
                       feather_px=3, tile_px=16)
    assert solo.n_occluded == one.n_occluded  # one photo: the single-image true ortho's count
    assert mos.coverage > one.coverage + 0.05 and mos.coverage > 0.97
    e = np.abs(mos.image - AA)[mos.valid]
    assert np.percentile(e, 99) < 1.0
    assert set(mos.source_counts) == {"v0", "v1"} and min(mos.source_counts.values()) > 500


def test_mosaic_terrain_two_views(terrain):
    surf, cam, R, X0, rr, dem = terrain
    X1 = np.array([200.0, 300.0, 400.0])
    R1 = look_at(X1, [200.0, 300.0, 100.0], up=(0, 1, 0))
    rr1 = render(surf, cam, R1, X1, supersample=1)
    views = [OrthoView(rr.image, cam, R, X0, "a"), OrthoView(rr1.image, cam, R1, X1, "b")]
    mos = orthomosaic(views, dem, 2.0, true_ortho=False, feather_px=4)
    AA, BB = _cell_centres(mos.grid)
    d = np.abs(mos.image.astype(float) - surf.texture(AA, BB) * 255.0)[mos.valid]
    assert d.mean() < 4.0
    a = orthorectify(rr.image, cam, R, X0, dem, 2.0, bounds=(mos.grid.x_min, mos.grid.y_min, mos.grid.x_max,
                                                             mos.grid.y_max))
    assert mos.n_valid > a.n_valid * 1.3   # the second view extends the coverage


def test_plane_ortho_facade_relief():
    surf = relief_surface(seed=7)
    cam = Camera("c", 240, 320, f=330.0, cx=120.0, cy=160.0)
    X0 = np.array([0.55, -1.7, 0.72])
    R = look_at(X0, [0.5, 0.0, 0.7], up=(0, 0, 1))
    rr = render(surf, cam, R, X0, supersample=2)
    plane = OrthoPlane.from_points([0, 0, 0], [1, 0, 0], [0, 0, 1], up=(0, 0, 1), toward=X0)
    np.testing.assert_allclose(plane.normal, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(plane.e1, [1, 0, 0], atol=1e-12)
    step = 0.0025
    A, B, Hh = surf.grid(step)
    relief = DEM(z=Hh[::-1], x_min=-step / 2, y_max=B[-1, 0] + step / 2, dx=step, dy=step)
    gsd = gsd_from_scale(50, 300)   # 1:50 at 300 dpi
    assert abs(gsd - 0.0042333) < 1e-6
    bounds = (0.05, 0.05, 0.95, 1.35)
    res = orthorectify(rr.image, cam, R, X0, plane, gsd, relief=relief, bounds=bounds)
    flat = orthorectify(rr.image, cam, R, X0, plane, gsd, bounds=bounds)
    AA, BB = _cell_centres(res.grid)
    assert res.grid.width == 213 and res.grid.height == 308 and res.coverage > 0.95
    tex = surf.texture(AA, BB) * 255.0
    d = np.abs(res.image.astype(float) - tex)[res.valid]
    dflat = np.abs(flat.image.astype(float) - tex)[flat.valid]
    # the photo pixel (5 mm) is coarser than the finest texture octave: MAD is resolution-bound
    assert d.mean() < 8.0 and dflat.mean() > d.mean() + 3.0   # ignoring the 4 cm relief shifts texture
    # geometry: orthorectify the renderer's plane coordinates (a, b) of every photo pixel
    ab = plane.to_map(rr.xyz.reshape(-1, 3)).reshape(rr.xyz.shape).astype(np.float32)
    for rel, lo, hi in ((relief, 0.0, 0.0005), (None, 0.002, 1.0)):
        g = orthorectify(ab, cam, R, X0, plane, gsd, relief=rel, bounds=bounds)
        ok = g.valid & np.isfinite(g.image).all(axis=-1)
        e95 = np.percentile(np.hypot(g.image[..., 0] - AA, g.image[..., 1] - BB)[ok], 95)
        assert lo <= e95 < hi, (rel is None, e95)   # with relief: < 0.5 mm (0.1 photo px)
    # best-fit plane of points with an up vector
    pts = surf.point(*np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1.4, 5)))
    fit = OrthoPlane.fit(pts.reshape(-1, 3), up=(0, 0, 1), toward=X0)
    assert abs(fit.normal @ [0, -1, 0]) > 0.999 and fit.e2 @ [0, 0, 1] > 0.999
    with pytest.raises(CollinearPointsError):
        OrthoPlane.from_points([0, 0, 0], [1, 0, 0], [2, 0, 0])
    with pytest.raises(TooFewPointsError):
        OrthoPlane.fit(np.zeros((2, 3)))


# ------------------------------------------------------------------------- real data
def _ngi():
    if not os.path.exists(os.path.join(DATA, "ngi", "dem.tif")):
        pytest.skip("orthority test data not available")
    from engine.io.raster import read_geotiff, read_image
    dem, g = read_geotiff(os.path.join(DATA, "ngi", "dem.tif"))
    W, H = 640, 1152
    # orthority int. param: focal_len 120 with sensor 92.16 × 165.888 (same unit) → f = 833.3 px;
    # cx = cy = 0 (normalised offsets) → principal point at the frame centre
    cam = Camera("dmc", W, H, f=120.0 * W / 92.16, cx=W / 2, cy=H / 2)
    # orthority's ω, φ, κ rotate the PATB camera frame (x right, y up, z back) to world with
    # R = Rx Ry Rz: exactly the engine's world_from_photo (docs/conventions.md)
    views = [OrthoView(read_image(os.path.join(DATA, "ngi", row.name + ".tif")), cam, matrix_from_opk(*row.opk),
                       row.X0, row.name) for row in read_opk_csv(os.path.join(DATA, "io", "ngi_xyz_opk.csv"))]
    return dem, g, views


@pytest.mark.data
def test_ngi_frames_orthos_and_cross_frame_agreement():
    dem, g, views = _ngi()
    res = [orthorectify(v.image, v.camera, v.R, v.X0, dem, gsd_m=10.0) for v in views]
    for r in res:
        assert 0.8 < r.coverage < 0.95 and 300 < r.grid.height < 800
    # frames 0182 and 0184 overlap: on a common grid their orthos must agree (geometry + DEM)
    b = (-57700.0, -3731000.0, -55100.0, -3724000.0)
    o1 = orthorectify(views[0].image, views[0].camera, views[0].R, views[0].X0, dem, 10.0, bounds=b)
    o2 = orthorectify(views[1].image, views[1].camera, views[1].R, views[1].X0, dem, 10.0, bounds=b)
    both = o1.valid & o2.valid
    assert both.sum() > 20000
    g1 = o1.image.astype(float).mean(axis=2)[both]
    g2 = o2.image.astype(float).mean(axis=2)[both]
    assert np.corrcoef(g1, g2)[0, 1] > 0.85
    # a 1-cell (10 m) shift decorrelates markedly: the agreement is at the cell level
    s1 = o1.image.astype(float).mean(axis=2)[:, 2:]
    s2 = o2.image.astype(float).mean(axis=2)[:, :-2]
    m = both[:, 2:] & both[:, :-2]
    assert np.corrcoef(s1[m], s2[m])[0, 1] < np.corrcoef(g1, g2)[0, 1] - 0.05


@pytest.mark.data
def test_odm_frames_true_ortho():
    p = os.path.join(DATA, "odm", "odm_dem", "dsm.tif")
    if not os.path.exists(p):
        pytest.skip("orthority test data not available")
    from engine.io.raster import read_geotiff, read_image
    dsm, g = read_geotiff(p)
    with open(os.path.join(DATA, "odm", "opensfm", "reconstruction.json")) as fh:
        c = list(json.load(fh)[0]["cameras"].values())[0]
    W, H = c["width"], c["height"]
    m = max(W, H)  # OpenSfM normalises focal and principal point offsets by the larger side
    cam = Camera("dji", W, H, f=c["focal_x"] * m, cx=W / 2 + c["c_x"] * m, cy=H / 2 + c["c_y"] * m,
                 k1=c["k1"], k2=c["k2"], k3=c["k3"], p1=c["p1"], p2=c["p2"])
    row = read_opk_csv(os.path.join(DATA, "io", "odm_xyz_opk.csv"))[1]  # space-separated, quoted with '
    name, X0, R = row.name, row.X0, matrix_from_opk(*row.opk)  # 100_0005_0018
    assert name == "100_0005_0018" and row.camera == "dji fc6310r 5472 3648 brown 0.6666"
    img = read_image(os.path.join(DATA, "odm", "images", name + ".tif"))
    plain = orthorectify(img, cam, R, X0, dsm, gsd_m=0.5)
    true = orthorectify(img, cam, R, X0, dsm, gsd_m=0.5, true_ortho=True)
    assert 0.45 < plain.coverage < 0.65
    assert 0.02 < true.n_occluded / plain.n_valid < 0.4
    assert true.n_valid + true.n_occluded == plain.n_valid


def test_cli_ortho_dem_mosaic_plane(terrain, tmp_path):
    from PIL import Image

    from engine.cli import main
    from engine.io.project_csv import write_project
    from engine.io.raster import read_geotiff, write_geotiff
    from engine.project import ObjectPoint
    from engine.synthetic import synthetic_project
    surf, cam, R, X0, rr, dem = terrain
    proj = synthetic_project(cam, [(R, X0)], ids=["IMG1"])
    for pid, xyz in (("A", (100.0, 100.0, 100.0)), ("B", (300.0, 100.0, 100.0)), ("C", (100.0, 300.0, 100.0))):
        proj.points[pid] = ObjectPoint(id=pid, XYZ=np.array(xyz), role="check")
    pdir = tmp_path / "proj"
    write_project(proj, pdir)
    (pdir / "images").mkdir()
    Image.fromarray(rr.image).save(pdir / "images" / "IMG1.png")
    write_geotiff(tmp_path / "dem.tif", dem.z.astype(np.float32), dem.x_min, dem.y_max, dem.dx, dem.dy,
                  epsg=32633, nodata=np.nan)
    out = tmp_path / "out"
    assert main(["ortho", str(pdir), "--dem", str(tmp_path / "dem.tif"), "--gsd", "2", "--resampling", "bicubic",
                 "--out", str(out), "--json", str(tmp_path / "o.json")]) == 0
    arr, g = read_geotiff(out / "IMG1_ortho.tif")
    dem32, _ = read_geotiff(tmp_path / "dem.tif")   # float32 heights as the CLI sees them
    ref = orthorectify(rr.image, cam, R, X0, dem32, 2.0, resampling="bicubic")
    np.testing.assert_array_equal(arr, ref.image)
    assert g.epsg == 32633 and (out / "IMG1_ortho.tfw").exists() and "UTM_Zone_33N" in open(out / "IMG1_ortho.prj").read()
    assert main(["ortho", str(pdir), "--dem", str(tmp_path / "dem.tif"), "--gsd", "4", "--mosaic", "--true-ortho",
                 "--out", str(out), "--overwrite"]) == 0
    m, gm = read_geotiff(out / "mosaic.tif")
    assert m.shape[2] == 3 and (out / "mosaic.png").exists() and gm.dx == 4.0
    # a horizontal plane through A, B, C (Z = 100) instead of the DEM; bad ids are input errors
    assert main(["ortho", str(pdir), "--plane", "A,B,C", "--gsd", "4", "--out", str(tmp_path / "pl")]) == 0
    pl, gp = read_geotiff(tmp_path / "pl" / "IMG1_ortho.tif")
    assert gp.epsg is None and (pl > 0).any()
    assert main(["ortho", str(pdir), "--plane", "A,B,Z", "--gsd", "4", "--out", str(tmp_path / "pl"),
                 "--overwrite"]) == 2
    assert main(["ortho", str(pdir), "--gsd", "4", "--out", str(tmp_path / "pl"), "--overwrite"]) == 2
    # a non-empty output folder needs --overwrite (checked before any work)
    assert main(["ortho", str(pdir), "--plane", "A,B,C", "--gsd", "4", "--out", str(tmp_path / "pl")]) == 2


def test_memmap_window_reads_equal_in_memory(tmp_path):
    """A photo on disk (np.memmap: per-tile windows) gives the same ortho as the in-memory photo."""
    import tifffile
    cam = Camera("c", 400, 300, f=400.0, cx=200.0, cy=150.0, k1=-0.03)
    X0 = np.array([50.0, 50.0, 300.0])
    R = look_at(X0, [52.0, 48.0, 0.0], up=(0, 1, 0))
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (300, 400), dtype=np.uint8)
    dem = DEM(z=rng.normal(0, 1, (120, 120)), x_min=-10.0, y_max=110.0, dx=1.0, dy=1.0)
    tifffile.imwrite(tmp_path / "p.tif", img)
    mm = tifffile.memmap(tmp_path / "p.tif", mode="r")
    for m in ("nearest", "bilinear", "bicubic", "keys"):
        a = orthorectify(img, cam, R, X0, dem, 0.4, resampling=m, tile_px=100)
        b = orthorectify(mm, cam, R, X0, dem, 0.4, resampling=m, tile_px=64, workers=1)
        assert a.image.shape == (300, 300) and a.image.dtype == np.uint8
        np.testing.assert_array_equal(a.valid, b.valid)
        d = np.abs(a.image.astype(int) - b.image.astype(int))
        # in memory OpenCV rounds u − ½ to 1/32 px itself, windows are pre-snapped: exact ties
        # may fall on the neighbouring 1/32 position (≤ 255/32 DN on this noise, at a few cells)
        assert d.max() <= 9 and (d > 0).mean() < 1e-3, (m, d.max(), (d > 0).mean())
