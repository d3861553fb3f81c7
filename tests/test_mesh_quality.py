"""Mesh quality numbers (engine.surface.quality): point-to-mesh distance, completeness, the
distances between a mesh and its cloud, area sampling."""
import numpy as np
import pytest

from engine.surface.quality import completeness, mesh_cloud_distances, point_mesh_distance, sample_mesh
from test_mesh_clean import grid_patch


def test_point_mesh_distance_regions():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float) + [654321.0, 5123456.0, 250.0]
    F = np.array([[0, 1, 2]])
    o = V[0]
    P = o + np.array([[0.25, 0.25, 0.3],     # above the face
                      [-1.0, -1.0, 0.0],     # vertex region of A
                      [0.5, -2.0, 0.0],      # edge AB
                      [1.0, 1.0, 0.0]])      # edge BC, distance sqrt(2)/2
    np.testing.assert_allclose(point_mesh_distance(P, V, F), [0.3, np.sqrt(2), 2.0, np.sqrt(0.5)], atol=1e-9)
    assert np.all(np.isinf(point_mesh_distance(P, V, np.zeros((0, 3), int))))


def test_completeness_of_a_half_covered_plane():
    V, F, idx = grid_patch(side=1.0, n=10)
    half = V[F].mean(axis=1)[:, 0] < 0.5
    rng = np.random.default_rng(2)
    P = np.column_stack([rng.uniform(0, 1, 20000), rng.uniform(0, 1, 20000), rng.normal(0, 0.001, 20000)])
    # the mesh covers x < 0.5; truth points beyond x > 0.5 + tol are missed
    c = completeness(P, V, F[half], tol=0.01)
    assert c == pytest.approx(0.51, abs=0.01)
    assert completeness(P, V, F, tol=0.01) == 1.0


def test_mesh_cloud_distances_of_an_offset_cloud():
    V, F, _ = grid_patch(side=1.0, n=10)
    rng = np.random.default_rng(4)
    n = 30000
    C = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), np.full(n, 0.004)])
    # the mesh reaches to x = 1.5 where there are no points: a flap 0.5 wide
    Vf = np.vstack([V, [[1.5, 0, 0], [1.5, 1, 0]]])
    right = np.flatnonzero(np.isclose(V[:, 0], 1.0) & (np.isclose(V[:, 1], 0) | np.isclose(V[:, 1], 1)))
    lo, hi = right[np.argsort(V[right, 1])]
    Ff = np.vstack([F, [[lo, len(V), len(V) + 1], [lo, len(V) + 1, hi]]])
    q = mesh_cloud_distances(Vf, Ff, C, n=20000, tol=0.005)
    assert q["cloud_to_mesh_m"]["p50"] == pytest.approx(0.004, abs=1e-9)
    assert q["cloud_to_mesh_m"]["p95"] == pytest.approx(0.004, abs=1e-9)
    assert q["cloud_within_tol"] == 1.0
    # a third of the mesh area is the flap: p90 of mesh → cloud ≈ the distance to x = 1 of its far part
    m = q["mesh_to_cloud_m"]
    assert m["p50"] < 0.01 and m["p95"] > 0.3


def test_sample_mesh_is_uniform_by_area():
    V, F, _ = grid_patch(side=2.0, n=4)
    S = sample_mesh(V, F, 40000, seed=1)
    assert S.shape == (40000, 3) and np.all(S[:, 2] == 0)
    assert np.mean(S[:, 0] < 0.5) == pytest.approx(0.25, abs=0.01)
    assert np.all((S[:, :2] >= 0) & (S[:, :2] <= 2))
