"""Mesh cleaning (engine.surface.mesh_clean, engine.surface.mesh.clean_mesh) on meshes with a known
truth: a sphere with a floating blob, a flap bridging to it and small and large holes; a plane
patch with holes and a hanging strip; the region of interest."""
import numpy as np
import pytest

from engine.errors import InputError
from engine.surface import mesh_clean as mc
from engine.surface.mesh import MeshOptions, clean_mesh, mesh_from_cloud
from engine.surface.quality import boundary_edges, face_components, mesh_report


def grid_patch(side=1.0, n=20, z=0.0, origin=(0.0, 0.0)):
    """A square ``side × side`` patch of ``n × n`` quads (two triangles each) in the plane
    ``Z = z``, wound counter-clockwise seen from +Z.  Returns ``V, F, index grid``."""
    t = np.linspace(0, side, n + 1)
    X, Y = np.meshgrid(t + origin[0], t + origin[1])
    V = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return V, F, idx


def quad_faces(F, idx, rows, cols):
    """Mask of the faces of the quads ``rows × cols`` of a :func:`grid_patch`."""
    n = idx.shape[0] - 1
    q = np.zeros((n, n), bool)
    q[np.ix_(rows, cols)] = True
    return np.concatenate([q.ravel(), q.ravel()])


def sphere(subdivisions=4, radius=1.0, center=(0, 0, 0)):
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices) + center, np.asarray(s.faces, np.int64)


# ------------------------------------------------------------------------------ the report
def test_report_of_a_square_patch():
    V, F, _ = grid_patch(side=2.0, n=16)
    r = mesh_report(V, F)
    assert r["area_m2"] == pytest.approx(4.0, rel=1e-12)
    assert r["open_boundary_edges"] == 4 * 16
    assert r["open_boundary_length_m"] == pytest.approx(8.0, rel=1e-12)     # 4 · side
    assert r["components"] == 1 and r["floating_components"] == 0 and r["non_manifold_edges"] == 0
    Vs, Fs = sphere(3)
    r = mesh_report(Vs, Fs)
    assert r["open_boundary_edges"] == 0 and r["components"] == 1
    assert r["area_m2"] == pytest.approx(4 * np.pi, rel=0.01)              # icosphere: inscribed


def test_roi_from_points_and_validation():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, (2000, 3))
    lo, hi = mc.roi_from_points(P, 0.1)
    assert np.allclose(lo, P.min(0) - 0.1) and np.allclose(hi, P.max(0) + 0.1)
    P2 = np.vstack([P, [[50.0, 50.0, 50.0], [-40.0, 0.5, 0.5]]])    # two far outliers of a sparse cloud
    lo, hi = mc.roi_from_points(P2, 0.05, percentiles=(1, 99))
    assert np.all(np.array(hi) < 1.1) and np.all(np.array(lo) > -0.1)
    assert mc.points_in_box(P2, (lo, hi)).sum() > 1900
    for bad in [((0, 0, 0), (1, 1)), ((0, 0, 0), (0, 1, 1)), ((0, 0, np.nan), (1, 1, 1)), "box"]:
        with pytest.raises(InputError) as e:
            MeshOptions(roi=bad).validate()
        assert e.value.field == "roi"
    assert MeshOptions(roi=((0, 0, 0), (1, 2, 3))).to_dict()["roi"] == [[0, 0, 0], [1, 2, 3]]
    with pytest.raises(InputError) as e:
        MeshOptions(max_hole_edges=-1).validate()
    assert e.value.field == "max_hole_edges"


# ------------------------------------------------------------------------------ holes
def test_small_holes_filled_large_hole_and_outer_border_kept():
    V, F, idx = grid_patch(side=1.0, n=30)
    small1 = quad_faces(F, idx, [5], [5])                   # one quad: a loop of 4 edges
    small2 = quad_faces(F, idx, [20, 21], [8, 9])           # 2 × 2 quads: 8 edges
    large = quad_faces(F, idx, range(12, 20), range(15, 25))  # 8 × 10 quads: 36 edges
    F = F[~(small1 | small2 | large)]
    assert len(mc.boundary_loops(F)) == 4
    V2, F2, c = mc.fill_holes(V, F, max_edges=10_000)
    # every hole is filled whatever its length, the outer border (120 edges) never
    assert c["holes_filled"] == 3 and c["holes_left"] == 1
    r = mesh_report(V2, F2)
    assert r["open_boundary_edges"] == 120 and r["area_m2"] == pytest.approx(1.0, rel=1e-9)
    # with a limit of 10 edges only the two small holes
    V3, F3, c = mc.fill_holes(V, F, max_edges=10)
    assert c["holes_filled"] == 2 and c["holes_left"] == 2
    r = mesh_report(V3, F3)
    assert r["open_boundary_edges"] == 120 + 36
    assert r["area_m2"] == pytest.approx(1.0 - 80 / 900, rel=1e-9)
    # the fill faces are wound like the patch (normals +Z), and the mesh stays manifold
    T = V3[F3[len(F):]]
    nz = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])[:, 2]
    assert len(T) == 4 + 8 and np.all(nz > 0)
    assert r["non_manifold_edges"] == 0


def test_outer_border_of_a_small_disc_is_not_filled():
    V, F, _ = grid_patch(side=0.1, n=3)                    # 12 border edges < the limit
    _, F2, c = mc.fill_holes(V, F, max_edges=50)
    assert c["holes_filled"] == 0 and c["holes_left"] == 1 and len(F2) == len(F)


# ------------------------------------------------------------------------------ flaps, strips, components
def test_flap_and_strip_removal_on_a_patch():
    V, F, idx = grid_patch(side=1.0, n=20)                  # edges 0.05 (and 0.071 diagonals)
    # a bridge of long triangles from the border x = 1 to a far column at x = 1.6
    col_v = np.array([[1.6, y, 0.0] for y in np.linspace(0, 1, 21)])
    Vb = np.vstack([V, col_v])
    right = idx[:, -1]
    far = len(V) + np.arange(21)
    bridge = np.concatenate([np.stack([right[:-1], far[:-1], far[1:]], 1),
                             np.stack([right[:-1], far[1:], right[1:]], 1)])
    # a one-face-wide tongue of short triangles hanging from one edge of the top border (y = 1)
    x0, x1 = V[idx[-1, 5], 0], V[idx[-1, 6], 0]
    ys = 1.0 + 0.05 * np.arange(1, 9)
    left = np.concatenate([[idx[-1, 5]], len(Vb) + np.arange(8)])
    rght = np.concatenate([[idx[-1, 6]], len(Vb) + 8 + np.arange(8)])
    Vb = np.vstack([Vb, np.column_stack([np.full(8, x0), ys, np.zeros(8)]),
                    np.column_stack([np.full(8, x1), ys, np.zeros(8)])])
    ribbon = np.concatenate([np.stack([left[:-1], rght[:-1], rght[1:]], 1),
                             np.stack([left[:-1], rght[1:], left[1:]], 1)])
    Fb = np.vstack([F, bridge, ribbon])
    keep, counts = mc.flap_keep(Vb, Fb, factor=5.0, strip_iterations=3)
    assert counts["long_edges"] == len(bridge)
    assert not keep[len(F):].any()                         # bridge and ribbon gone
    assert keep[:len(F)].sum() >= len(F) - 2                # the patch: at most its two corner triangles
    # without the strip rounds the tongue stays
    keep, counts = mc.flap_keep(Vb, Fb, factor=5.0, strip_iterations=0)
    assert counts["strips"] == 0 and keep[len(F) + len(bridge):].all()


def test_sphere_with_blob_flap_and_holes_cleaned():
    Vs, Fs = sphere(4)                                      # 5120 faces, edges ≈ 0.06
    Vb, Fb = sphere(1, radius=0.1, center=(3.0, 0, 0))      # a floating blob of 80 faces
    V = np.vstack([Vs, Vb])
    F = np.vstack([Fs, Fb + len(Vs)])
    # a flap: a fan of long triangles from the sphere's +X pole region to the blob
    px = int(np.argmax(Vs[:, 0]))
    nb = np.unique(Fs[np.any(Fs == px, axis=1)])
    nb = nb[nb != px][:3]
    flap = np.array([[nb[0], nb[1], len(Vs)], [nb[1], nb[2], len(Vs) + 1]])
    F = np.vstack([F, flap])
    # holes: the star of one vertex (a loop of 5-6 edges), the star of another one, and a cap z > 0.8
    def star(v):
        return np.any(Fs == v, axis=1)
    v1 = int(np.argmin(np.linalg.norm(Vs - [0, 1, 0], axis=1)))
    v2 = int(np.argmin(np.linalg.norm(Vs - [0, -1, 0], axis=1)))
    cap = Vs[Fs][:, :, 2].min(axis=1) > 0.8
    holes = np.concatenate([star(v1) | star(v2) | cap, np.zeros(len(Fb) + len(flap), bool)])
    F = F[~holes]
    pts = np.vstack([Vs, Vb])
    nrm = pts - np.where(np.arange(len(pts))[:, None] < len(Vs), 0.0, [[3.0, 0, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    opt = MeshOptions(min_density_fraction=0.0, max_edge_factor=5.0, max_hole_edges=20, min_component_faces=10,
                      min_component_fraction=0.0, min_component_of_largest=0.05)
    mesh, s = clean_mesh(V, F, pts, nrm, max_dist=10.0, options=opt)
    Vc = np.asarray(mesh.vertices)
    assert s["faces_removed_long_edges"] == 2                 # the flap
    assert s["components_removed"] == 1 and s["faces_removed_components"] == 80   # the blob
    assert np.linalg.norm(Vc, axis=1).max() < 1.0 + 1e-9
    assert s["holes_filled"] == 2 and s["holes_left"] == 1     # the two stars, not the cap
    r = mesh_report(Vc, mesh.faces)
    cap_edges = len(boundary_edges(Fs[~cap]))
    assert r["open_boundary_edges"] == cap_edges > 20
    assert r["components"] == 1 and r["floating_components"] == 0
    # outward normals everywhere (the cloud's normals), fill faces included
    fn = np.asarray(mesh.face_normals)
    assert np.all(np.einsum("ij,ij->i", fn, np.asarray(mesh.triangles_center)) > 0)


def test_component_keep_relative_to_largest():
    V1, F1 = sphere(3)                                       # 1280 faces
    V2, F2 = sphere(2, center=(5, 0, 0))                     # 320 faces = 25 % of the largest
    V3, F3 = sphere(1, center=(-5, 0, 0))                    # 80 faces = 6 %
    F = np.vstack([F1, F2 + len(V1), F3 + len(V1) + len(V2)])
    lab = face_components(F)
    assert lab.max() == 2
    keep, n = mc.component_keep(F, of_largest=0.1)
    assert n == 1 and keep.sum() == 1600
    keep, n = mc.component_keep(F, min_faces=5000)            # the largest always stays
    assert n == 2 and keep.sum() == 1280


def test_density_trim_removes_a_membrane_without_points():
    from scipy.spatial import cKDTree
    V, F, idx = grid_patch(side=1.0, n=40)
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, 1, 20000), rng.uniform(0, 1, 20000), np.zeros(20000)])
    pts = pts[(pts[:, 0] < 0.4) | (pts[:, 0] > 0.6)]         # a gap of 0.2 between two "columns"
    spacing = np.sqrt(1.0 / 20000)
    keep, support = mc.support_keep(V, F, cKDTree(pts), radius=2.5 * spacing, min_fraction=0.1)
    cx = V[F].mean(axis=1)[:, 0]
    assert not keep[(cx > 0.42) & (cx < 0.58)].any()         # the membrane over the gap
    assert keep[(cx < 0.38) | (cx > 0.62)].all()             # the data, borders of the patch included


# ------------------------------------------------------------------------------ the whole step
def test_mesh_from_cloud_roi_and_report():
    from engine.pointcloud import PointCloud
    rng = np.random.default_rng(5)
    n = 12000
    P = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.normal(0, 0.0005, n)])
    N = np.tile([0.0, 0.0, 1.0], (n, 1))
    box = ((0.2, 0.2, -0.1), (0.8, 0.8, 0.1))
    res = mesh_from_cloud(PointCloud(P, None, N), MeshOptions(depth=6, num_threads=1, quality_samples=5000), roi=box)
    Vm = res.vertices
    assert np.all(Vm >= np.array(box[0]) - 1e-12) and np.all(Vm <= np.array(box[1]) + 1e-12)
    s = res.stats
    assert s["points_in_roi"] == pytest.approx(0.36 * n, rel=0.05)
    assert s["roi"] == [list(box[0]), list(box[1])]
    assert s["components"] == 1 and s["floating_components"] == 0
    # a 0.6 × 0.6 plane: the area, the open border ≈ 4 · 0.6 (a jagged cut: longer by < 15 %)
    assert s["area_m2"] == pytest.approx(0.36, rel=0.06)
    assert 0.85 * 2.4 < s["open_boundary_length_m"] < 1.15 * 2.4
    assert s["cloud_to_mesh_m"]["p50"] < 0.001 and s["cloud_within_2_spacing"] > 0.98
    assert s["mesh_to_cloud_m"]["p90"] < 2 * s["spacing_m"]
    assert np.mean(np.abs(Vm[:, 2])) < 0.001
