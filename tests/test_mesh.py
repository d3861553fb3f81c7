"""Meshing: Poisson mesh of noisy samples of the synthetic relief, cleaning, decimation, 2.5D DEM mesh."""
import numpy as np
import pytest

from engine.errors import Cancelled
from engine.geometry.collinearity import DEM
from engine.errors import InputError
from engine.surface.mesh import MeshOptions, mesh_from_cloud, mesh_from_dem, point_spacing
from engine.pointcloud import PointCloud
from engine.synthetic import relief_surface, terrain_surface


def surface_samples(surface, n, noise, n_outliers=0, seed=1, colour=True):
    """Random points of a synthetic surface with normals (finite differences), noise, outliers."""
    rng = np.random.default_rng(seed)
    a0, a1, b0, b1 = surface.extent
    a = rng.uniform(a0, a1, n)
    b = rng.uniform(b0, b1, n)
    P = surface.point(a, b)
    e = 1e-4 * max(a1 - a0, b1 - b0)
    nrm = np.cross(surface.point(a + e, b) - surface.point(a - e, b), surface.point(a, b + e) - surface.point(a, b - e))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    P = P + nrm * rng.normal(0, noise, n)[:, None]
    if n_outliers:
        P[:n_outliers] += rng.normal(0, 30 * noise, (n_outliers, 3))
    rgb = np.round(surface.texture(a, b) * 255).astype(np.uint8) if colour else None
    return PointCloud(P, rgb, nrm), (a, b)


@pytest.fixture(scope="module")
def relief():
    return relief_surface()


@pytest.fixture(scope="module")
def relief_mesh(relief):
    cloud, _ = surface_samples(relief, 30000, noise=0.0005, n_outliers=300)
    res = mesh_from_cloud(cloud, MeshOptions(depth=7, target_faces=8000, num_threads=1))
    return cloud, res


def test_poisson_mesh_matches_the_true_surface(relief, relief_mesh):
    cloud, res = relief_mesh
    d = np.abs(relief.distance(res.vertices))
    # Poisson at depth 7 (cell ≈ 13 mm) of points with 0.5 mm noise and 1 % outliers
    assert np.median(d) < 0.0008, np.median(d)
    assert np.percentile(d, 95) < 0.003, np.percentile(d, 95)
    s = res.stats
    assert s["depth"] == 7 and s["points"] == 30000
    assert s["faces_removed_far"] > 0           # the closed Poisson balloon was cut away
    # normals point towards the cameras (−Y for the relief)
    assert res.mesh.face_normals[:, 1].mean() < -0.9
    # vertex colours from the cloud
    assert res.vertex_colors is not None and res.vertex_colors.shape == (len(res.vertices), 3)
    d = res.to_dict()
    assert d["faces"] == len(res.faces) and "time_poisson_s" in d


def test_decimated_face_count_and_no_faces_outside(relief, relief_mesh):
    _, res = relief_mesh
    assert abs(len(res.faces) - 8000) <= 0.03 * 8000, len(res.faces)
    abc = relief.local(res.vertices)
    a0, a1, b0, b1 = relief.extent
    # nothing beyond the trim distance (2.5·max(spacing, cell/2)) + one Poisson cell outside the samples
    margin = res.stats["trim_distance_m"] + res.stats["cell_m"]
    assert abc[:, 0].min() > a0 - margin and abc[:, 0].max() < a1 + margin
    assert abc[:, 1].min() > b0 - margin and abc[:, 1].max() < b1 + margin
    assert np.abs(abc[:, 2]).max() < 0.1           # no balloon behind or in front of the slab
    # and the sampled area is covered: mesh area ≈ surface area (1.0 × 1.4 m plus relief)
    assert 1.35 < res.mesh.area < 1.6, res.mesh.area


def test_small_components_removed_and_large_coordinates(relief):
    # a survey-sized offset, a far away cluster of 60 points (a blob that Poisson meshes separately)
    off = np.array([654321.0, 5123456.0, 250.0])
    cloud, _ = surface_samples(relief, 6000, noise=0.0005, seed=3, colour=False)
    rng = np.random.default_rng(4)
    blob = rng.normal(0, 0.01, (60, 3)) + [0.5, -0.5, 0.7]
    bn = rng.normal(size=(60, 3))
    bn /= np.linalg.norm(bn, axis=1, keepdims=True)
    c2 = PointCloud(np.vstack([cloud.xyz, blob]) + off, None, np.vstack([cloud.normals, bn]))
    res = mesh_from_cloud(c2, MeshOptions(depth=6, min_component_faces=50, min_component_fraction=0.02, num_threads=1))
    V = res.vertices - off
    assert not np.any(np.linalg.norm(V - [0.5, -0.5, 0.7], axis=1) < 0.1)   # blob gone
    assert res.stats["faces_removed_components"] > 0
    assert np.median(np.abs(relief.distance(V))) < 0.002       # float64 kept through the local origin


def test_spacing_and_errors(relief):
    cloud, _ = surface_samples(relief, 14000, noise=0.0, seed=5, colour=False)
    # 14000 uniform points on ≈ 1.4 m² → spacing ≈ sqrt(1.4 / 14000) = 10 mm
    assert point_spacing(cloud.xyz) == pytest.approx(0.01, rel=0.15)
    with pytest.raises(InputError, match="normals"):
        mesh_from_cloud(PointCloud(cloud.xyz))
    with pytest.raises(Cancelled):
        mesh_from_cloud(cloud, MeshOptions(depth=5, num_threads=1), progress=lambda f, m: False)


def test_dem_mesh_reproduces_heights_exactly():
    t = terrain_surface()
    A, B, Hh = t.grid(10.0)                 # rows along +Y (b), cols along +X
    z = (Hh + t.origin[2])[::-1].copy()     # north-up: row 0 = largest Y
    dem = DEM(z=z, x_min=-5.0, y_max=405.0, dx=10.0, dy=10.0)
    z[5, 7] = np.nan                        # one no-data cell
    z[20:23, 30:33] = np.nan                # a 3×3 hole
    res = mesh_from_dem(dem)
    V, F = res.vertices, res.faces
    # every vertex is a valid cell centre with the grid height, exactly
    c = (V[:, 0] - dem.x_min) / dem.dx - 0.5
    r = (dem.y_max - V[:, 1]) / dem.dy - 0.5
    assert np.allclose(c, np.round(c)) and np.allclose(r, np.round(r))
    assert np.array_equal(V[:, 2], z[np.round(r).astype(int), np.round(c).astype(int)])
    assert len(V) == np.isfinite(z).sum()
    nr, nc = z.shape
    # full quads give 2 triangles; the quads touching the single hole cell give one each
    n_quads = (nr - 1) * (nc - 1)
    q = np.isfinite(z)
    nvalid = q[:-1, :-1].astype(int) + q[:-1, 1:] + q[1:, :-1] + q[1:, 1:]
    assert len(F) == 2 * (nvalid == 4).sum() + (nvalid == 3).sum()
    assert (nvalid == 4).sum() < n_quads
    assert np.all(res.mesh.face_normals[:, 2] > 0)      # up
    # the DEM's bilinear surface and the TIN agree at the vertices; the mesh is inside the grid
    zs = dem.sample(V[:, 0], V[:, 1])
    ok = np.isfinite(zs)                   # (bilinear sampling is NaN next to no-data cells)
    assert ok.mean() > 0.9 and np.allclose(zs[ok], V[ok, 2])
    # a strided mesh keeps exact heights too
    r2 = mesh_from_dem(dem, step=4)
    assert len(r2.faces) > 0 and np.all(np.isin(r2.vertices[:, 2], z[np.isfinite(z)]))


def test_cli_mesh_from_dsm(tmp_path):
    raster = pytest.importorskip("engine.io.raster")
    from engine.cli import main
    from engine.io.ply import read_mesh_ply

    t = terrain_surface()
    _, _, Hh = t.grid(10.0)
    z = (Hh + t.origin[2])[::-1].astype(np.float32)
    z[3, 4] = -9999.0
    raster.write_geotiff(str(tmp_path / "dsm.tif"), z, 500000.0, 5000400.0, 10.0, 10.0, nodata=-9999.0)
    assert main(["mesh", str(tmp_path / "proj"), "--dsm", str(tmp_path / "dsm.tif"), "--faces", "0",
                 "--out", str(tmp_path / "m")]) == 0
    m = read_mesh_ply(tmp_path / "m" / "mesh.ply")
    assert len(m.vertices) == z.size - 1
    assert np.abs(m.vertices[:, 0].min() - 500005.0) < 1e-9 and np.abs(m.vertices[:, 1].max() - 5000395.0) < 1e-9
    assert set(np.round(m.vertices[:, 2], 3)) <= set(np.round(z[z > -9999].astype(float), 3))
    assert main(["mesh", str(tmp_path / "proj"), "--dsm", str(tmp_path / "missing.tif")]) == 2


def test_terrain_cloud_mesh_automatic_depth():
    t = terrain_surface()
    cloud, _ = surface_samples(t, 20000, noise=0.05, seed=6)        # 400 × 400 m, 5 cm noise
    res = mesh_from_cloud(cloud, MeshOptions(num_threads=1, max_depth=7))
    # spacing ≈ 400 / sqrt(20000) = 2.8 m; automatic depth = round(log2(1.1·400 / (1.5·2.8))) = 7
    assert res.stats["spacing_m"] == pytest.approx(2.83, rel=0.15)
    assert res.stats["depth"] == 7
    d = np.abs(t.distance(res.vertices))
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.4, (np.median(d), np.percentile(d, 95))
    assert (res.mesh.face_normals[:, 2] > 0).mean() > 0.99            # up, towards the cameras


def test_cli_mesh_cleaning_flags_and_quality_numbers(tmp_path, capsys):
    import json

    from engine.cli import main
    from engine.io.ply import read_mesh_ply, write_ply

    rng = np.random.default_rng(7)
    n = 8000
    P = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.normal(0, 0.0005, n)]) + [500000.0, 0, 10]
    write_ply(str(tmp_path / "cloud.ply"), PointCloud(P, None, np.tile([0.0, 0, 1], (n, 1))))
    argv = ["mesh", str(tmp_path / "proj"), "--cloud", str(tmp_path / "cloud.ply"), "--depth", "6", "--faces", "0",
            "--threads", "1", "--roi", "500000.1,0.1,9,500000.9,0.9,11", "--max-hole-edges", "30",
            "--density-fraction", "0.05", "--out", str(tmp_path / "m")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "open boundary edges" in out and "mesh → cloud" in out and "faces removed" in out
    d = json.loads((tmp_path / "m" / "mesh_stats.json").read_text())
    assert d["options"]["max_hole_edges"] == 30 and d["options"]["min_density_fraction"] == 0.05
    assert d["options"]["roi"] == [[500000.1, 0.1, 9.0], [500000.9, 0.9, 11.0]]
    assert d["components"] == 1 and d["floating_components"] == 0
    assert d["area_m2"] == pytest.approx(0.64, rel=0.06)
    assert d["cloud_to_mesh_m"]["p90"] < 0.002
    m = read_mesh_ply(tmp_path / "m" / "mesh.ply")
    assert m.vertices[:, 0].min() >= 500000.1 - 1e-9 and m.vertices[:, 1].max() <= 0.9 + 1e-9
    # a bad value names the flag; --roi and --roi-from exclude each other
    assert main(argv[:-2] + ["--max-edge-factor", "0.5", "--out", str(tmp_path / "m2")]) == 2
    assert "--max-edge-factor" in capsys.readouterr().err
    assert main(argv[:-2] + ["--roi-from", "control", "--out", str(tmp_path / "m3")]) == 2
    assert "--roi-from" in capsys.readouterr().err


def test_roi_from_project_control_and_sparse():
    from engine.project import ObjectPoint, Project
    from engine.surface.mesh_clean import roi_from_project

    rng = np.random.default_rng(8)
    pr = Project()
    for i, xyz in enumerate([(0, 0, 0), (2, 0, 0), (2, 1, 0.5), (0, 1, 0.2)]):
        pr.points[f"G{i}"] = ObjectPoint(f"G{i}", np.array(xyz, float), role="control" if i < 3 else "check")
    for i, xyz in enumerate(rng.uniform(0, 1, (500, 3))):
        pr.points[f"t{i}"] = ObjectPoint(f"t{i}", xyz, role="tie")
    pr.points["far"] = ObjectPoint("far", np.array([100.0, 100, 100]), role="tie")
    lo, hi = roi_from_project(pr, "control", 0.1)
    assert np.allclose(lo, [-0.1, -0.1, -0.1]) and np.allclose(hi, [2.1, 1.1, 0.6])
    lo, hi = roi_from_project(pr, "control")                 # default margin: 10 % of the largest side (2 m)
    assert np.allclose(lo, [-0.2, -0.2, -0.2])
    lo, hi = roi_from_project(pr, "sparse", 0.0)              # the far tie point is ignored
    assert np.all(np.array(hi) < 1.0) and np.all(np.array(lo) > 0.0)
    with pytest.raises(InputError, match="source"):
        roi_from_project(pr, "everything")
