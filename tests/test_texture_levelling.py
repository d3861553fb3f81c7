"""bake_texture: joint colour levelling of the views, samples kept away from depth edges,
silhouettes and mask borders, masks, and the shares of texels by source (synthetic truth)."""
import warnings

import numpy as np
import pytest
import trimesh

from engine.errors import InputError
from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.synthetic import HeightSurface, look_at, relief_surface, render, synthetic_project
from engine.synthetic.scenes import noise_texture
from engine.surface.texture import Levelling, TextureOptions, bake_texture, rasterize_triangles, uv_atlas

SHARES = ("texels_best_share", "texels_fallback_share", "texels_forced_share", "texels_unsampled_share")


def texel_faces(mesh_uv, S):
    """Flat texel index, face and object point of every covered texel of an S × S atlas."""
    UV = mesh_uv.visual.uv
    Fm = mesh_uv.faces
    tri = np.stack([UV[Fm][..., 0] * S, (1 - UV[Fm][..., 1]) * S], -1)
    pix, fi, b = rasterize_triangles(tri, (S, S))
    return pix, fi, np.einsum("ij,ijk->ik", b, mesh_uv.vertices[Fm[fi]])


def check_shares(res):
    st = res.stats
    assert abs(sum(st[k] for k in SHARES) - 1.0) < 1e-9, {k: st[k] for k in SHARES}
    n = st["texels_best"] + st["texels_fallback"] + st["texels_forced"] + st["texels_unsampled"]
    assert n == st["texels_covered"]


# ------------------------------------------------------------------------- (a) colour casts
@pytest.fixture(scope="module")
def cast_scene():
    """The relief slab (albedo 0.2–0.7: no clipping after the cast) in two photos, left and
    right; the right photo has a colour cast ×(1.2, 1.0, 0.8) + 10; a 4500-face mesh, 512²."""
    surf = relief_surface()
    base = surf.texture
    surf.texture = lambda a, b: 0.2 + 0.5 * base(a, b)
    cam = Camera("c", 360, 480, 420.0, 180.0, 240.0)
    target = np.array([0.5, 0.0, 0.7])
    poses = [(look_at(X0, target), np.array(X0, float)) for X0 in ([-0.3, -2.0, 0.7], [1.3, -2.0, 0.7])]
    proj = synthetic_project(cam, poses)
    images = {iid: render(surf, cam, R, X0, supersample=1).image for iid, (R, X0) in zip(sorted(proj.images), poses)}
    cast = images["S01"].astype(float) * np.array([1.2, 1.0, 0.8]) + 10.0
    images["S01"] = np.clip(np.round(cast), 0, 255).astype(np.uint8)
    V, F = surf.mesh(0.025)
    mesh_uv, _ = uv_atlas(trimesh.Trimesh(V, F, process=False), resolution=512, padding=2)
    return surf, proj, images, F, mesh_uv


def seam_jump(res, surf, mesh_uv, F, S=512):
    """Mean over seam edges of |ē_f − ē_g| (grey levels, mean of RGB): ē = mean signed error of
    a face's texels against the true albedo; f, g adjacent faces of different views."""
    pix, fi, X = texel_faces(mesh_uv, S)
    abc = surf.local(X)
    err = res.texture.reshape(-1, 3)[pix].astype(float) - surf.texture(abc[:, 0], abc[:, 1]) * 255.0
    n = np.bincount(fi, minlength=len(F)).astype(float)
    e = np.stack([np.bincount(fi, err[:, c], minlength=len(F)) for c in range(3)], 1) / np.maximum(n, 1)[:, None]
    adj = trimesh.Trimesh(mesh_uv.vertices, F, process=False).face_adjacency   # the atlas keeps the face order
    lab = res.face_view
    seam = (lab[adj[:, 0]] != lab[adj[:, 1]]) & (lab[adj[:, 0]] >= 0) & (lab[adj[:, 1]] >= 0)
    seam &= (n[adj[:, 0]] >= 3) & (n[adj[:, 1]] >= 3)
    assert seam.sum() > 30
    return float(np.abs(e[adj[seam, 0]] - e[adj[seam, 1]]).mean()), float(np.abs(err).mean())


def test_colour_levelling_removes_a_colour_cast(cast_scene):
    surf, proj, images, F, mesh_uv = cast_scene
    jumps, maes = {}, {}
    for lv in Levelling:
        res = bake_texture(mesh_uv, proj, images, size=512,
                           options=TextureOptions(levelling=lv, blend_seams=False, gain_anchor="largest"))
        check_shares(res)
        jumps[str(lv)], maes[str(lv)] = seam_jump(res, surf, mesh_uv, F)
        if lv == Levelling.COLOUR:
            colour = res
    print("seam jump", jumps, "texel MAE", maes)
    # measured: none 18.8, gain 2.6, colour 1.2 grey levels
    assert jumps["none"] > 12.0
    assert jumps["colour"] < 1.6, jumps
    assert jumps["colour"] < 0.6 * jumps["gain"], jumps
    # S00 has more faces and keeps the identity ("largest"); S01's transform undoes the cast
    t = colour.colour_transforms
    big, small = (("S00", "S01") if colour.stats["faces_per_view"]["S00"] >= colour.stats["faces_per_view"]["S01"]
                  else ("S01", "S00"))
    assert np.allclose(t[big]["matrix"], np.eye(3)) and np.allclose(t[big]["offset"], 0.0)
    c = np.array([[40.0, 60, 80], [120, 120, 120], [180, 150, 100]])
    cast = c * np.array([1.2, 1.0, 0.8]) + 10.0
    fwd = (lambda x: colour.level("S01", cast)) if small == "S01" else (lambda x: colour.level("S00", c))
    want = c if small == "S01" else cast
    assert np.abs(fwd(None) - want).max() < 2.5, (fwd(None), want)
    # with blending (2 rings) and the default "mean" gauge the texture is close to the truth up
    # to the common transform: the cast is shared by both views (half the faces each)
    res = bake_texture(mesh_uv, proj, images, size=512, options=TextureOptions(blend_rings=2))
    check_shares(res)
    j, _ = seam_jump(res, surf, mesh_uv, F)
    assert j < 1.6, j


# ------------------------------------------------------------------------- (b) silhouettes
def _grid(origin, e1, e2, extent, step):
    s = HeightSurface(origin=origin, e1=e1, e2=e2, extent=extent,
                      height=lambda a, b: np.zeros(np.broadcast(a, b).shape), texture=None, h_range=(-0.01, 0.01))
    return s.mesh(step)


def render_mesh(V, F, albedo, cam, R, X0, ss=3):
    """Photo of a mesh (no distortion): ``ss × ss`` supersampled z-buffer, perspective-correct
    object point per sub-pixel, colour ``albedo(X, face)`` (N,) grey in [0, 1]; black where
    no face is hit (the dark background)."""
    H, W = int(cam.height), int(cam.width)
    uv = project_pixels(cam, R, X0, V) * ss
    d = -((V - X0) @ R[:, 2])
    pix, fi, b = rasterize_triangles(uv[F], (H * ss, W * ss))
    w = b / d[F[fi]]
    depth = 1.0 / w.sum(1)
    X = np.einsum("ij,ijk->ik", w * depth[:, None], V[F[fi]])
    order = np.argsort(-depth)                      # the nearest is written last
    owner = np.full(H * ss * W * ss, -1)
    owner[pix[order]] = order
    img = np.zeros(H * ss * W * ss)
    hit = owner >= 0
    img[hit] = albedo(X[owner[hit]], fi[owner[hit]])
    img = img.reshape(H, ss, W, ss).mean(axis=(1, 3))
    return np.repeat(np.round(img * 255.0).astype(np.uint8)[..., None], 3, axis=2)


@pytest.fixture(scope="module")
def bar_scene():
    """A bright bar (albedo 0.55–0.9, 0.1 m deep) on a dark wall (0.03–0.07), photographed from
    the front and obliquely from above and below; the bar runs beyond every frame."""
    Vw, Fw = _grid((-0.6, 0.0, -1.0), (1, 0, 0), (0, 0, 1), (0, 2.2, 0, 3.0), 0.05)        # wall, normal −Y
    parts = [(Vw, Fw)]
    parts.append(_grid((-0.6, -0.1, 0.4), (1, 0, 0), (0, 0, 1), (0, 2.2, 0, 0.2), 0.02))    # front, −Y
    parts.append(_grid((-0.6, -0.1, 0.6), (1, 0, 0), (0, 1, 0), (0, 2.2, 0, 0.1), 0.02))    # top, +Z
    parts.append(_grid((-0.6, 0.0, 0.4), (1, 0, 0), (0, -1, 0), (0, 2.2, 0, 0.1), 0.02))    # bottom, −Z
    Vs, Fs, off = [], [], 0
    for V, F in parts:
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    V = np.round(np.vstack(Vs), 9)
    F = np.vstack(Fs)
    n_wall = len(Fw)
    noise = noise_texture(5, (-1.0, 2.0, -1.0, 2.0))

    def albedo_of(X, bar):
        n = noise(X[:, 0], X[:, 2] + 3.0 * X[:, 1])[:, 0]
        return np.where(bar, 0.55 + 0.35 * n, 0.03 + 0.04 * n)

    cam = Camera("c", 320, 240, 400.0, 160.0, 120.0)
    target = [0.5, 0.0, 0.5]
    poses = [(look_at(X0, target), np.array(X0, float)) for X0 in ([0.5, -2.0, 0.5], [0.5, -1.5, 1.9], [0.5, -1.5, -0.9])]
    proj = synthetic_project(cam, poses, ids=["front", "top", "bottom"])
    images = {iid: render_mesh(V, F, lambda X, f: albedo_of(X, f >= n_wall), cam, R, X0)
              for iid, (R, X0) in zip(["front", "top", "bottom"], poses)}
    # the atlas welds nothing: vertices on the creases are shared after the rounding above
    mesh = trimesh.Trimesh(V, F, process=True)
    assert len(mesh.faces) == len(F)
    mesh_uv, _ = uv_atlas(mesh, resolution=512, padding=2)
    cen = mesh_uv.vertices[mesh_uv.faces].mean(axis=1)
    bar = cen[:, 1] < -1e-6                       # the wall lies at y = 0
    return proj, images, mesh_uv, bar, albedo_of, cam


def test_silhouettes_and_depth_edges_leave_no_dark_fringe(bar_scene):
    proj, images, mesh_uv, bar, albedo_of, _ = bar_scene
    S = 512
    pix, fi, X = texel_faces(mesh_uv, S)
    on_bar = bar[fi]
    truth = albedo_of(X, on_bar) * 255.0
    darkest = truth[on_bar].min()
    brightest_wall = truth[~on_bar].max()
    # checked: the middle of the frames (the bar's ends lie outside them), without the texels
    # within 12 mm (2.4 px) of the albedo step where the bar meets the wall (a concave crease
    # without a depth edge: any resampling mixes the two albedos there)
    check = (X[:, 0] > 0.0) & (X[:, 0] < 1.0)
    check &= np.where(on_bar, X[:, 1] < -0.012, (np.abs(X[:, 2] - 0.4) > 0.012) & (np.abs(X[:, 2] - 0.6) > 0.012))

    def extremes(res):
        g = res.texture.reshape(-1, 3)[pix].astype(float).mean(axis=1)
        m = check & (res.face_view[fi] >= 0)
        return g[on_bar & m].min(), g[~on_bar & m].max(), (g[on_bar & m] < darkest - 5.0).sum(), (on_bar & m).sum()

    old = bake_texture(mesh_uv, proj, images, size=S, options=TextureOptions(edge_margin_px=0.0))
    res = bake_texture(mesh_uv, proj, images, size=S)
    check_shares(old)
    check_shares(res)
    lo_old, hi_old, n_dark_old, _ = extremes(old)
    lo, hi, n_dark, n_bar = extremes(res)
    st = res.stats
    print("darkest bar albedo", darkest, "bar min: without / with edge margin", lo_old, lo, "texels darker",
          n_dark_old, n_dark, "| brightest wall albedo", brightest_wall, "wall max", hi_old, hi,
          {k: round(st[k], 4) for k in SHARES})
    assert n_bar > 5000
    # without the edge margin the front view's samples along the bar's outline mix in the dark
    # wall: measured 654 texels darker than the darkest albedo (140) − 5, the darkest 111 (the
    # code before the margin: 825, 113)
    assert lo_old < darkest - 20 and n_dark_old > 100
    # measured: bar ≥ 140 (darkest albedo 140.25), wall ≤ 18 (brightest albedo 17.85)
    assert lo >= darkest - 5.0, (lo, darkest)
    assert hi <= brightest_wall + 5.0, (hi, brightest_wall)
    # measured shares: best 0.615, fallback 0.0013 (texels the chosen view saw only near an edge),
    # forced 0.0025, unsampled 0.382 (the wall behind the bar, faces at the frame borders)
    assert st["texels_fallback_share"] > 0.001 and st["texels_best_share"] > 0.5
    assert st["texels_forced_share"] < 0.01


# ------------------------------------------------------------------------- (c) masks
def test_masked_background_is_never_sampled(bar_scene):
    proj, images, mesh_uv, bar, _, cam = bar_scene
    S = 512
    W, H = cam.width, cam.height
    masks = {"front": np.ones((H, W), bool), "top": np.ones((H, W), bool), "bottom": None}
    masks["front"][:, : W // 2] = False                 # as if the left half were background
    masks["top"][:, W // 2 + 20:] = False
    masks["top"][40:60, :] = False                      # a strip across the bar too
    painted = {}
    for iid, img in images.items():
        im = img.copy()
        if masks[iid] is not None:
            im[~masks[iid]] = (255, 0, 0)
        painted[iid] = im
    small = {k: v[::2, ::2] for k, v in painted.items()}  # the photos at half size, masks at full size
    for imgs in (painted, small):
        res = bake_texture(mesh_uv, proj, imgs, size=S, masks=masks)
        check_shares(res)
        t = res.texture.reshape(-1, 3).astype(int)
        red = t[:, 0] - np.maximum(t[:, 1], t[:, 2])
        st = res.stats
        print("max red excess", red.max(), {k: round(st[k], 4) for k in SHARES}, st["views_masked"])
        assert red.max() <= 3, red.max()
        # faces mostly on a view's background are not candidates there (another view is chosen);
        # texels near the mask borders come from other views (measured shares at full size:
        # best 0.530, fallback 0.0022, forced 0.0053, unsampled 0.463 against 0.382 without masks)
        assert st["views_masked"] == 2 and st["texels_fallback_share"] > 0.001
        assert st["texels_unsampled_share"] > 0.42
    # the mask alone (no edge margin, no score penalty: views are used right up to the mask
    # border) still keeps every bilinear tap off the background; measured 192 when only the
    # background pixel itself is excluded
    res = bake_texture(mesh_uv, proj, painted, size=S, masks=masks,
                       options=TextureOptions(edge_margin_px=0.0, edge_penalty=0.0))
    t = res.texture.reshape(-1, 3).astype(int)
    assert (t[:, 0] - np.maximum(t[:, 1], t[:, 2])).max() <= 3
    # a callable works the same; without masks the red paint shows
    res2 = bake_texture(mesh_uv, proj, painted, size=S, masks=lambda iid: masks[iid])
    assert np.array_equal(res2.texture, bake_texture(mesh_uv, proj, painted, size=S, masks=masks).texture)
    t = bake_texture(mesh_uv, proj, painted, size=S).texture.reshape(-1, 3).astype(int)
    assert (t[:, 0] - np.maximum(t[:, 1], t[:, 2])).max() > 100
    with pytest.raises(InputError, match="mask"):
        bake_texture(mesh_uv, proj, painted, size=S, masks={"front": np.ones(5, bool)})


# ------------------------------------------------------------------------- options
def test_new_options_are_validated_and_level_gains_is_deprecated():
    for bad in (dict(levelling="median"), dict(blend_rings=0), dict(edge_margin_px=-1.0),
                dict(edge_depth_rel=0.0), dict(edge_penalty=1.5), dict(colour_reg=float("nan")),
                dict(colour_offset_limit=-1.0), dict(blend_seams="yes"), dict(level_gains="no")):
        with pytest.raises(InputError) as ei:
            TextureOptions(**bad).validate()
        assert ei.value.field == next(iter(bad)), (bad, str(ei.value))
    o = TextureOptions()
    o.validate()
    assert o.levelling is Levelling.COLOUR and "level_gains" not in o.to_dict()
    assert o.to_dict()["levelling"] == "colour"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        o = TextureOptions(level_gains=False)
        o.validate()
    assert o.levelling is Levelling.NONE and any(issubclass(x.category, DeprecationWarning) for x in w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        o = TextureOptions(level_gains=True)
        o.validate()
    assert o.levelling is Levelling.GAIN and o.level_gains is None
