"""Quality of a reconstructed surface against its own data: the dense cloud against the SfM
points, the texture against the photos.

Distances are given absolute and in % of the object distance D (the median distance of the
sparse points to the projection centres; a free SfM network has an arbitrary scale).  Colours
are grey levels 0–255 (all three channels).  Used by the Sceaux benchmark
(benchmarks/bench_surface_sceaux.py) and its test (tests/test_surface_sceaux.py).
"""
from __future__ import annotations

import numpy as np

from ..geometry.collinearity import project_pixels

__all__ = ["object_distance", "sparse_to_dense", "depth_visible", "colour_agreement"]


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
