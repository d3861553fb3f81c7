"""UV seams: from UVs per face corner (Blender's loops) to UVs per vertex (trimesh, OBJ, the
texture stage).

A mesh whose UV map is stored per face corner has, along a seam, one vertex with two or more
UVs.  :func:`split_uv_seams` gives every distinct (vertex, UV) pair a vertex of its own, so
that positions and UVs can be indexed together; corners whose UVs agree to ``resolution``
share a vertex.
"""
from __future__ import annotations

import numpy as np

__all__ = ["split_uv_seams"]


def split_uv_seams(faces, corner_uv, *, resolution: float = 2.0 ** -20):
    """One vertex per distinct (vertex, UV) pair of a triangle mesh with per-corner UVs.

    Parameters
    ----------
    faces : (F, 3) int
        Vertex indices of the triangles.
    corner_uv : (F, 3, 2) or (3F, 2) float
        The UV of every corner, in the order of ``faces`` (UV units, 0–1 on the texture).
    resolution : float
        UVs of a vertex's corners that round to the same multiple of ``resolution`` are one.

    Returns
    -------
    vertex_index : (V', ) int64
        The source vertex of every new vertex (positions, colours: ``values[vertex_index]``).
    faces : (F, 3) int64
        The triangles on the new vertices.
    uv : (V', 2) float64
        The UV of every new vertex.
    """
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    uv_c = np.asarray(corner_uv, dtype=float).reshape(-1, 2)
    if len(uv_c) != F.size:
        raise ValueError(f"corner_uv has {len(uv_c)} corners for {len(F)} triangles ({F.size} corners)")
    key = np.column_stack([F.ravel(), np.round(uv_c / float(resolution))])
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    uv = np.zeros((len(uniq), 2))
    uv[inv] = uv_c
    return uniq[:, 0].astype(np.int64), inv.reshape(-1, 3), uv
