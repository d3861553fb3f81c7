"""Distance of points to a triangle mesh, for measuring a reconstruction against a known surface.

``blend_samples/pipeline.py`` measures the reconstructed mesh against the true surface of the
synthetic sample (:mod:`engine.synthetic.relief_sample`) or a ``reference_mesh.ply``, and
``blend_samples/generate_sample.py`` the decimation error of that reference mesh.
"""
from __future__ import annotations

import numpy as np


def _closest_on_triangles(P, A, B, C):
    """Closest points on triangles ``(A, B, C)`` (each ``(N, 3)``) to points ``P (N, 3)``.

    Region tests of the barycentric parametrisation (vertex, edge, face regions), vectorised.
    """
    ab, ac, ap = B - A, C - A, P - A
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = P - B
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = P - C
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    out = np.empty_like(P)
    done = np.zeros(len(P), bool)

    def put(mask, val):
        m = mask & ~done
        out[m] = val[m] if np.ndim(val) == 2 else val
        done[m] = True

    put((d1 <= 0) & (d2 <= 0), A)
    put((d3 >= 0) & (d4 <= d3), B)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), A + v[:, None] * ab)
        put((d6 >= 0) & (d5 <= d6), C)
        w = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), A + w[:, None] * ac)
        w2 = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), B + w2[:, None] * (C - B))
        denom = 1.0 / (va + vb + vc)
        v3 = vb * denom
        w3 = vc * denom
        put(np.ones(len(P), bool), A + v3[:, None] * ab + w3[:, None] * ac)
    return out


def point_mesh_distance(points, V, F, k_vertices: int = 8, k_faces: int = 16) -> np.ndarray:
    """Unsigned distance ``(N,)`` of ``points (N, 3)`` to the triangle mesh ``(V, F)``.

    Candidate triangles: those incident to the ``k_vertices`` nearest mesh vertices and the
    ``k_faces`` triangles with the nearest centroids (scipy KD-trees); the exact point-triangle
    distance is taken over the candidates.  Exact whenever the closest triangle is among them,
    which holds for meshes whose triangles are not much larger than their neighbours.
    """
    from scipy.spatial import cKDTree
    P = np.asarray(points, float).reshape(-1, 3)
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    c0 = V.mean(axis=0)          # work relative to the centre: survey coordinates are large
    P, V = P - c0, V - c0
    # vertex → incident faces (CSR)
    order = np.argsort(F.ravel(), kind="stable")
    counts = np.bincount(F.ravel(), minlength=len(V))
    start = np.concatenate([[0], np.cumsum(counts)])
    face_of = order // 3
    kv = min(k_vertices, len(V))
    _, vi = cKDTree(V).query(P, k=kv)
    vi = vi.reshape(len(P), -1)
    cen = V[F].mean(axis=1)
    kf = min(k_faces, len(F))
    _, fi = cKDTree(cen).query(P, k=kf)
    fi = fi.reshape(len(P), -1)
    best = np.full(len(P), np.inf)
    # faces of the nearest vertices, padded per point to the largest valence
    maxval = int(counts.max()) if len(counts) else 0
    cand = [fi]
    for j in range(kv):
        v = vi[:, j]
        for t in range(maxval):
            idx = np.minimum(start[v] + t, len(face_of) - 1)
            valid = t < counts[v]
            cand.append(np.where(valid, face_of[idx], fi[:, 0])[:, None])
    cand = np.concatenate(cand, axis=1)
    for j in range(cand.shape[1]):
        f = F[cand[:, j]]
        q = _closest_on_triangles(P, V[f[:, 0]], V[f[:, 1]], V[f[:, 2]])
        best = np.minimum(best, np.linalg.norm(P - q, axis=1))
    return best
