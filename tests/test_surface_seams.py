"""engine.surface.seams.split_uv_seams: per-corner UVs → one vertex per (vertex, UV) pair."""
from __future__ import annotations

import numpy as np
import pytest

from engine.surface.seams import split_uv_seams


def test_shared_uvs_keep_vertices_and_seams_split_them():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    same = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float) * 0.5
    idx, F2, uv = split_uv_seams(F, same)
    assert len(idx) == 4  # the shared edge 0-2 has the same UVs on both sides
    np.testing.assert_array_equal(V[idx][F2], V[F])  # the same triangles
    np.testing.assert_array_equal(uv[F2].reshape(-1, 2), same.reshape(-1, 2))
    seam = same.copy()
    seam[1, :2] += 0.25  # the second triangle's copy of vertices 0 and 2 elsewhere in the atlas
    idx, F2, uv = split_uv_seams(F, seam.reshape(-1, 2))
    assert len(idx) == 6 and sorted(idx.tolist()) == [0, 0, 1, 2, 2, 3]
    np.testing.assert_array_equal(V[idx][F2], V[F])
    np.testing.assert_array_equal(uv[F2], seam)


def test_resolution_and_random_mesh():
    rng = np.random.default_rng(8)
    F = rng.integers(0, 50, (200, 3))
    base = rng.integers(0, 1024, (50, 2)) / 1024.0  # on the 2⁻²⁰ grid
    seam = np.zeros((200, 3), bool)
    seam[::7, 0] = True  # real seams: every 7th triangle's first corner elsewhere in the atlas
    corner = base[F] + 0.125 * seam[..., None] + rng.normal(0, 1e-9, (200, 3, 2))  # noise below the resolution
    idx, F2, uv = split_uv_seams(F, corner)
    np.testing.assert_array_equal(idx[F2], F)
    np.testing.assert_allclose(uv[F2], corner, atol=1e-8)
    want = {(v, bool(s)) for v, s in zip(F.ravel(), seam.ravel())}  # a vertex once plain, once moved
    assert len(idx) == len(want)
    with pytest.raises(ValueError, match="corner_uv has 5 corners for 200 triangles"):
        split_uv_seams(F, np.zeros((5, 2)))
