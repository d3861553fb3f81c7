"""Quality of a reconstructed surface against its own data: the dense cloud against the SfM
points, the mesh against the cloud (distances both ways, completeness, components, open
boundary, area), the texture against the photos.

Distances are given absolute and in % of the object distance D (the median distance of the
sparse points to the projection centres; a free SfM network has an arbitrary scale).  Colours
are grey levels 0–255 (all three channels).  Used by the Sceaux benchmark
(benchmarks/bench_surface_sceaux.py) and its test (tests/test_surface_sceaux.py).
"""
from __future__ import annotations

import numpy as np

from ..geometry.collinearity import project_pixels

__all__ = ["object_distance", "sparse_to_dense", "depth_visible", "colour_agreement", "point_mesh_distance",
           "closest_on_triangles", "completeness", "mesh_cloud_distances", "mesh_report", "boundary_edges",
           "face_components", "sample_mesh", "triangle_areas"]

#: percentiles of the distance summaries (``{"p50", "p90", "p95"}``)
PERCENTILES = (50, 90, 95)


def object_distance(project) -> float:
    """Median distance of the sparse points to the projection centres (the scale of the scene)."""
    sp = np.array([q.XYZ for q in project.points.values() if q.XYZ is not None], float)
    X0 = np.array([im.X0 for im in project.images.values() if im.oriented], float)
    sub = sp[:: max(1, len(sp) // 5000)]
    return float(np.median(np.linalg.norm(sub[:, None] - X0[None], axis=2)))


def sparse_to_dense(project, cloud_xyz) -> dict:
    """Distance of every SfM point to the nearest fused point, absolute and in % of the distance."""
    from scipy.spatial import cKDTree

    sp = np.array([q.XYZ for q in project.points.values() if q.XYZ is not None], float)
    d = cKDTree(cloud_xyz).query(sp)[0]
    D = object_distance(project)
    return {"object_distance": D, "sparse_points": int(len(sp)),
            "median": float(np.median(d)), "p90": float(np.percentile(d, 90)),
            "median_pct_of_distance": float(100 * np.median(d) / D),
            "p90_pct_of_distance": float(100 * np.percentile(d, 90) / D)}


def depth_visible(dm, X, tol=0.01):
    """Points ``(N, 3)`` visible in depth map ``dm`` (in front, inside, |ΔD| ≤ tol·D); also pixels."""
    depth = -((X - dm.X0) @ dm.R[:, 2])
    with np.errstate(all="ignore"):
        uv = project_pixels(dm.camera, dm.R, dm.X0, X)
    H, W = dm.depth.shape
    c = np.floor(np.nan_to_num(uv[:, 0], nan=-1)).astype(np.int64)
    r = np.floor(np.nan_to_num(uv[:, 1], nan=-1)).astype(np.int64)
    inside = (depth > 0) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
    Dm = np.full(len(X), np.nan)
    Dm[inside] = dm.depth[r[inside], c[inside]]
    with np.errstate(invalid="ignore"):
        ok = inside & (np.abs(Dm - depth) <= tol * depth)
    return ok


def colour_agreement(mesh_uv, tex_result, project, photos, depth_maps=None, views=None, n: int = 20000,
                     seed: int = 0, min_cos: float = 0.3) -> dict:
    """Texture colour vs. photo colour at random points of textured faces.

    Parameters
    ----------
    mesh_uv : trimesh.Trimesh with UVs (the baked mesh); tex_result : TextureResult.
    photos : {image id: (H, W, 3) uint8}, any scale of the camera frame.
    depth_maps : {image id: engine.surface.dense.DepthMap} for the visibility in other views (None = skip).
    views : image ids to check "other views" in (default all ``photos`` with a depth map); views
        not used for baking may be given (a held-out photo).
    Returns mean absolute differences (grey levels, all channels) in the chosen view (raw and with
    the photo multiplied by the view's seam-levelling gain, ``_levelled``) and in the
    other views that see the point (raw and with a per-photo RGB gain fitted in least squares,
    ``_gain_fitted``: the photos have different exposures, 1/1000–1/400 s on Sceaux), and
    ``photo_pairs_mad_gain_fitted``: at the same points, the chosen photo against the other
    photo (gain fitted) — what the photos themselves disagree by (mesh error × parallax,
    lighting, resolution), the floor for the texture-vs-other-view figure (depth-map test, face facing the view with cos ≥ min_cos), and
    ``shuffled_mad``: the chosen-view comparison with randomly re-paired points (what "no
    agreement" looks like on this photo).
    """
    from ..io.mesh_export import sample_texture
    from .texture import _bilinear  # same sampler as the baker

    rng = np.random.default_rng(seed)
    V = np.asarray(mesh_uv.vertices, float)
    F = np.asarray(mesh_uv.faces, np.int64)
    UV = np.asarray(mesh_uv.visual.uv, float)
    lab = np.asarray(tex_result.face_view)
    tex_faces = np.flatnonzero(lab >= 0)
    fi = rng.choice(tex_faces, size=min(n, len(tex_faces)), replace=len(tex_faces) < n)
    b = rng.dirichlet((2.0, 2.0, 2.0), size=len(fi))  # away from the edges (texel bleeding)
    X = np.einsum("ij,ijk->ik", b, V[F[fi]])
    uv = np.einsum("ij,ijk->ik", b, UV[F[fi]])
    tcol = sample_texture(tex_result.texture, uv).astype(float)
    fn = np.cross(V[F[fi, 1]] - V[F[fi, 0]], V[F[fi, 2]] - V[F[fi, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)

    def photo_colour(iid, Xs):
        im = project.images[iid]
        cam = project.camera_of(iid)
        arr = photos[iid]
        with np.errstate(all="ignore"):
            pu = project_pixels(cam, im.R(), np.asarray(im.X0, float), Xs)
        sx, sy = arr.shape[1] / cam.width, arr.shape[0] / cam.height
        return _bilinear(arr, pu[:, 0] * sx, pu[:, 1] * sy)

    out = {"samples": int(len(fi))}
    chosen = np.array(tex_result.view_ids, object)[lab[fi]]
    diffs, levelled = [], []
    for iid in np.unique(chosen):
        sel = chosen == iid
        c, ok = photo_colour(iid, X[sel])
        diffs.append(np.abs(c[ok] - tcol[sel][ok]).ravel())
        g = np.asarray(tex_result.gains.get(iid, (1.0, 1.0, 1.0)), float)
        levelled.append(np.abs(np.clip(c[ok] * g, 0, 255) - tcol[sel][ok]).ravel())
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    out["chosen_view_mad"] = float(d.mean()) if d.size else None
    out["chosen_view_median_ad"] = float(np.median(d)) if d.size else None
    d = np.concatenate(levelled) if levelled else np.zeros(0)
    out["chosen_view_mad_levelled"] = float(d.mean()) if d.size else None  # photo × the view's seam gain
    # scale of the figures: the same comparison with the texture colours of randomly paired points
    perm = rng.permutation(len(fi))
    shuffled = []
    for iid in np.unique(chosen):
        sel = np.flatnonzero(chosen == iid)
        c, ok = photo_colour(iid, X[sel])
        shuffled.append(np.abs(c[ok] - tcol[perm[sel]][ok]).ravel())
    d = np.concatenate(shuffled) if shuffled else np.zeros(0)
    out["shuffled_mad"] = float(d.mean()) if d.size else None
    if depth_maps:
        views = [v for v in (views or sorted(photos)) if v in depth_maps]
        diffs, fitted, pairs, per_view = [], [], [], {}
        for iid in views:
            im = project.images[iid]
            dirn = np.asarray(im.X0, float) - X
            dirn /= np.linalg.norm(dirn, axis=1, keepdims=True)
            sel = (chosen != iid) & (np.einsum("ij,ij->i", dirn, fn) >= min_cos)
            sel[sel] = depth_visible(depth_maps[iid], X[sel])
            if not sel.any():
                continue
            c, ok = photo_colour(iid, X[sel])
            c, tt = c[ok].astype(float), tcol[sel][ok]
            dd = np.abs(c - tt)
            # exposure: per-channel gain of this photo fitted in least squares (texture ≈ g · photo)
            g = np.clip((c * tt).sum(0) / np.maximum((c * c).sum(0), 1e-9), 0.25, 4.0)
            dg = np.abs(np.clip(c * g, 0, 255) - tt)
            per_view[iid] = {"points": int(ok.sum()), "mad": float(dd.mean()) if dd.size else None,
                             "fitted_gain": g.tolist(), "mad_gain_fitted": float(dg.mean()) if dg.size else None}
            # the same points: chosen photo vs this photo (gain fitted) — the floor set by geometry,
            # lighting and resolution, independent of the texture
            pc = np.zeros_like(c)
            idx = np.flatnonzero(sel)[ok]
            okc = np.zeros(len(idx), bool)
            for jid in np.unique(chosen[idx]):
                mj = chosen[idx] == jid
                pc[mj], okc[mj] = photo_colour(jid, X[idx[mj]])
            gp = np.clip((c[okc] * pc[okc]).sum(0) / np.maximum((c[okc] ** 2).sum(0), 1e-9), 0.25, 4.0)
            dp = np.abs(np.clip(c[okc] * gp, 0, 255) - pc[okc])
            per_view[iid]["photo_pair_mad_gain_fitted"] = float(dp.mean()) if dp.size else None
            diffs.append(dd.ravel())
            fitted.append(dg.ravel())
            pairs.append(dp.ravel())
        d = np.concatenate(diffs) if diffs else np.zeros(0)
        out["other_views_mad"] = float(d.mean()) if d.size else None
        out["other_views_median_ad"] = float(np.median(d)) if d.size else None
        d = np.concatenate(fitted) if fitted else np.zeros(0)
        out["other_views_mad_gain_fitted"] = float(d.mean()) if d.size else None
        d = np.concatenate(pairs) if pairs else np.zeros(0)
        out["photo_pairs_mad_gain_fitted"] = float(d.mean()) if d.size else None
        out["other_views_pairs"] = int(d.size // 3)
        out["other_views"] = per_view
    return out


# =============================================================================== mesh against points
def closest_on_triangles(P, A, B, C):
    """Closest points ``(N, 3)`` on triangles ``(A, B, C)`` (each ``(N, 3)``) to points ``P (N, 3)``.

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
    """Unsigned distance ``(N,)`` of ``points (N, 3)`` to the triangle mesh ``(V (M, 3), F (K, 3))``.

    Candidate triangles: those incident to the ``k_vertices`` nearest mesh vertices and the
    ``k_faces`` triangles with the nearest centroids (scipy KD-trees); the exact point-triangle
    distance is taken over the candidates.  Exact whenever the closest triangle is among them,
    which holds for meshes whose triangles are not much larger than their neighbours.
    Units of the input (metres for a georeferenced mesh).
    """
    from scipy.spatial import cKDTree
    P = np.asarray(points, float).reshape(-1, 3)
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.full(len(P), np.inf)
    if len(P) == 0:
        return np.zeros(0)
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
        q = closest_on_triangles(P, V[f[:, 0]], V[f[:, 1]], V[f[:, 2]])
        best = np.minimum(best, np.linalg.norm(P - q, axis=1))
    return best


def _percentiles(d) -> dict:
    d = np.asarray(d, float)
    if d.size == 0:
        return {f"p{q}": None for q in PERCENTILES}
    return {f"p{q}": float(np.percentile(d, q)) for q in PERCENTILES}


def triangle_areas(T) -> np.ndarray:
    """Areas ``(K,)`` of triangles ``T (K, 3, 3)`` (corners on the second axis)."""
    return 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)


def sample_mesh(V, F, n: int, seed: int = 0) -> np.ndarray:
    """``n`` random points ``(n, 3)`` on the mesh surface, uniform by area (fixed ``seed``)."""
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0 or n <= 0:
        return np.zeros((0, 3))
    T = V[F]
    a = triangle_areas(T)
    rng = np.random.default_rng(seed)
    tot = a.sum()
    fi = rng.choice(len(F), size=int(n), p=a / tot) if tot > 0 else rng.integers(0, len(F), int(n))
    u, v = rng.random(int(n)), rng.random(int(n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    T = T[fi]
    return T[:, 0] + u[:, None] * (T[:, 1] - T[:, 0]) + v[:, None] * (T[:, 2] - T[:, 0])


def completeness(reference_points, V, F, tol: float) -> float:
    """Share (0–1) of ``reference_points (N, 3)`` within ``tol`` of the mesh ``(V, F)``.

    With points sampled on a true surface this is the completeness of the mesh (how much of the
    truth it covers); with the dense cloud it is how much of the data the mesh explains.
    """
    P = np.asarray(reference_points, float).reshape(-1, 3)
    if len(P) == 0:
        raise ValueError("completeness: no reference point")
    return float(np.mean(point_mesh_distance(P, V, F) <= tol))


def mesh_cloud_distances(V, F, cloud_xyz, n: int = 20000, seed: int = 0, tol: float | None = None) -> dict:
    """Distances between a mesh and the point cloud it was made from, both ways.

    Parameters
    ----------
    V, F : (M, 3) float, (K, 3) int
        The mesh.
    cloud_xyz : (N, 3) float
        The cloud (same units).
    n : int
        Points sampled on the mesh (uniform by area) and cloud points drawn (at most ``n``).
    tol : float or None
        Also the share of the cloud points within ``tol`` of the mesh (``cloud_within_tol``).

    Returns
    -------
    dict
        ``mesh_to_cloud_m`` {p50, p90, p95}: from points on the mesh to the nearest cloud point
        (large where the mesh bridges areas without data: flaps, balloons);
        ``cloud_to_mesh_m`` {p50, p90, p95}: from cloud points to the mesh (exact point-triangle
        distance; large where the mesh misses data: holes, over-smoothing, outliers);
        ``samples``; ``cloud_within_tol`` and ``tol_m`` when ``tol`` is given.
    """
    from scipy.spatial import cKDTree
    C = np.asarray(cloud_xyz, float).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    S = sample_mesh(V, F, n, seed)
    out = {"samples": int(len(S))}
    out["mesh_to_cloud_m"] = _percentiles(cKDTree(C).query(S)[0] if len(C) and len(S) else [])
    Q = C if len(C) <= n else C[rng.choice(len(C), n, replace=False)]
    d = point_mesh_distance(Q, V, F) if len(Q) else np.zeros(0)
    out["cloud_to_mesh_m"] = _percentiles(d)
    if tol is not None:
        out["tol_m"] = float(tol)
        out["cloud_within_tol"] = float(np.mean(d <= tol)) if d.size else None
    return out


def boundary_edges(F) -> np.ndarray:
    """The open (boundary) edges ``(E, 2)`` of faces ``F (K, 3)``: edges used by exactly one face,
    in the direction of that face's winding."""
    F = np.asarray(F, np.int64).reshape(-1, 3)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return e[cnt[inv.ravel()] == 1]


def face_components(F, n_vertices: int | None = None) -> np.ndarray:
    """Connected component label ``(K,)`` of every face (faces sharing a vertex are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.zeros(0, np.int64)
    nv = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    rows = np.repeat(np.arange(len(F)), 3)
    # bipartite face–vertex graph: node i < K a face, K + v a vertex
    A = coo_matrix((np.ones(rows.size), (rows, len(F) + F.ravel())), shape=(len(F) + nv, len(F) + nv))
    _, lab = connected_components(A, directed=False)
    _, lab = np.unique(lab[:len(F)], return_inverse=True)
    return lab.ravel()


def mesh_report(V, F, floating_fraction: float = 0.05) -> dict:
    """Counts and sizes of a triangle mesh (units of ``V``).

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``components`` (connected by shared vertices),
        ``largest_component_faces``, ``floating_components`` (components below
        ``floating_fraction`` of the largest one's faces), ``open_boundary_edges`` (edges of
        one face), ``open_boundary_length_m``, ``non_manifold_edges`` (edges of three or more
        faces), ``area_m2``.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    out = {"vertices": int(len(np.unique(F))) if len(F) else 0, "faces": int(len(F))}
    if len(F) == 0:
        out.update(components=0, largest_component_faces=0, floating_components=0, open_boundary_edges=0,
                   open_boundary_length_m=0.0, non_manifold_edges=0, area_m2=0.0)
        return out
    sizes = np.bincount(face_components(F, len(V)))
    be = boundary_edges(F)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    out.update(components=int(len(sizes)), largest_component_faces=int(sizes.max()),
               floating_components=int((sizes < floating_fraction * sizes.max()).sum()),
               open_boundary_edges=int(len(be)),
               open_boundary_length_m=float(np.linalg.norm(V[be[:, 1]] - V[be[:, 0]], axis=1).sum()),
               non_manifold_edges=int((cnt > 2).sum()),
               area_m2=float(triangle_areas(V[F]).sum()))
    return out
