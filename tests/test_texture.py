"""UV atlas and texture baking against the synthetic relief's true texture; occlusion; gains."""
import copy
import os

import numpy as np
import pytest
import trimesh

from engine.errors import Cancelled
from engine.geometry.camera import Camera
from engine.synthetic import HeightSurface, look_at, relief_surface, render, synthetic_project
from engine.surface.texture import TextureOptions, bake_texture, rasterize_triangles, uv_atlas

S = 1024


@pytest.fixture(scope="module")
def scene():
    """The relief slab, three photos (centre, left, right; k1 = −0.08) and a 7000-face mesh."""
    surf = relief_surface()
    cam = Camera("c", 360, 480, 420.0, 180.0, 240.0, k1=-0.08)
    target = np.array([0.5, 0.0, 0.7])
    poses = [(look_at(X0, target), np.array(X0, float)) for X0 in ([0.5, -2.2, 0.7], [-0.4, -2.0, 0.8],
                                                                   [1.4, -2.0, 0.6])]
    proj = synthetic_project(cam, poses)
    images = {iid: render(surf, cam, R, X0, supersample=1).image for iid, (R, X0) in zip(sorted(proj.images), poses)}
    V, F = surf.mesh(0.02)
    mesh_uv, vmap = uv_atlas(trimesh.Trimesh(V, F, process=False), resolution=S, padding=3)
    return surf, proj, images, (V, F), mesh_uv, vmap


def texel_truth(surf, mesh_uv):
    """Object point, true colour and face of every covered texel."""
    UV = mesh_uv.visual.uv
    Fm = mesh_uv.faces
    tri = np.stack([UV[Fm][..., 0] * S, (1 - UV[Fm][..., 1]) * S], -1)
    pix, fi, b = rasterize_triangles(tri, (S, S))
    X = np.einsum("ij,ijk->ik", b, mesh_uv.vertices[Fm[fi]])
    abc = surf.local(X)
    return pix, fi, surf.texture(abc[:, 0], abc[:, 1]) * 255.0


def mae(result, pix, ref):
    got = result.texture.reshape(-1, 3)[pix].astype(float)
    return np.abs(got - ref).mean(axis=1)


def test_rasterizer_exact_coverage():
    # a 10 × 6 px rectangle as two triangles covers exactly 60 pixel centres, each once
    tri = np.array([[[2, 1], [12, 1], [12, 7]], [[2, 1], [12, 7], [2, 7]]], float)
    pix, fi, b = rasterize_triangles(tri, (10, 20))
    assert len(np.unique(pix)) == 60
    r, c = np.divmod(pix, 20)
    assert r.min() == 1 and r.max() == 6 and c.min() == 2 and c.max() == 11
    # barycentrics reproduce the pixel centres
    P = np.einsum("ij,ijk->ik", b, tri[fi])
    assert np.allclose(P, np.stack([c + 0.5, r + 0.5], -1))
    # clipped to the image
    pix, _, _ = rasterize_triangles(tri - 5.0, (10, 20))
    assert len(np.unique(pix)) == 7 * 2


@pytest.mark.slow
def test_uv_atlas(scene):
    surf, _, _, (V, F), mesh_uv, vmap = scene
    uv = mesh_uv.visual.uv
    assert len(mesh_uv.faces) == len(F)
    assert uv.min() >= 0 and uv.max() <= 1
    assert np.allclose(mesh_uv.vertices, V[vmap])
    # every face keeps its corners (up to the vertex split)
    assert sorted(map(tuple, np.sort(vmap[mesh_uv.faces], 1))) == sorted(map(tuple, np.sort(F, 1)))
    # charts are nearly isometric: UV area ∝ 3-D area (xatlas stretch is small)
    a3 = mesh_uv.area_faces
    u = uv[mesh_uv.faces]
    a2 = 0.5 * np.abs((u[:, 1, 0] - u[:, 0, 0]) * (u[:, 2, 1] - u[:, 0, 1]) - (u[:, 2, 0] - u[:, 0, 0]) * (u[:, 1, 1] - u[:, 0, 1]))
    ratio = a2 / a3
    assert np.percentile(np.abs(ratio / np.median(ratio) - 1), 90) < 0.15
    # charts do not overlap: no texel centre inside two faces except on shared edges
    tri = np.stack([u[..., 0] * S, (1 - u[..., 1]) * S], -1)
    pix, _, b = rasterize_triangles(tri, (S, S))
    interior = (b > 1e-6).all(axis=1)
    assert len(np.unique(pix[interior])) == interior.sum()


@pytest.mark.slow
def test_bake_matches_true_texture(scene):
    surf, proj, images, _, mesh_uv, _ = scene
    res = bake_texture(mesh_uv, proj, images, size=S)
    assert res.texture.shape == (S, S, 3) and res.texture.dtype == np.uint8
    st = res.stats
    assert st["faces_unseen"] == 0 and all(v > 0 for v in st["faces_per_view"].values())
    pix, fi, ref = texel_truth(surf, mesh_uv)
    err = mae(res, pix, ref)
    # measured 4.8 mean (resampling the 8 mm texture noise from 5 mm pixels, 2 cm mesh chords)
    assert err.mean() < 6.0, err.mean()
    assert np.percentile(err, 95) < 14.0, np.percentile(err, 95)
    # the gains of three equally exposed photos stay at 1
    assert all(np.allclose(g, 1.0, atol=0.01) for g in res.gains.values())
    # the padding grew the charts: texels next to the covered ones are coloured
    assert (res.texture.reshape(-1, 3)[~res.coverage.ravel()].sum(1) > 0).sum() > 0.02 * S * S
    d = res.to_dict()
    assert d["size"] == S and d["views"] == ["S00", "S01", "S02"]

    # the camera's distortion is applied: ignoring k1 makes the texture clearly worse
    p2 = copy.deepcopy(proj)
    p2.cameras["c"].k1 = 0.0
    err2 = mae(bake_texture(mesh_uv, p2, images, size=S), pix, ref)
    print("MAE with / without distortion", err.mean(), np.percentile(err, 95), err2.mean())
    assert err2.mean() > 1.3 * err.mean(), (err2.mean(), err.mean())


@pytest.mark.slow
def test_bake_with_survey_sized_coordinates(scene):
    """The same scene shifted to UTM-sized coordinates (E 468 215, N 5 552 350) bakes the same
    texture: texel points are interpolated about a local origin (float32 barycentrics times
    5.5e6 m would otherwise move them by decimetres — a radial smear in the photos)."""
    surf, proj, images, _, mesh_uv, _ = scene
    shift = np.array([468215.0, 5552350.0, 246.0])
    p2 = copy.deepcopy(proj)
    for im in p2.images.values():
        im.X0 = im.X0 + shift
    m2 = mesh_uv.copy()
    m2.vertices = np.asarray(mesh_uv.vertices) + shift
    ref = bake_texture(mesh_uv, proj, images, size=S)
    got = bake_texture(m2, p2, images, size=S)
    diff = np.abs(got.texture.astype(int) - ref.texture.astype(int))
    assert diff.mean() < 0.05 and np.percentile(diff, 99.9) <= 2, (diff.mean(), diff.max())


@pytest.mark.slow
def test_gain_levelling_removes_an_exposure_difference(scene):
    surf, proj, images, _, mesh_uv, _ = scene
    imgs = dict(images)
    imgs["S01"] = np.clip(images["S01"].astype(float) * 0.8, 0, 255).astype(np.uint8)
    pix, fi, ref = texel_truth(surf, mesh_uv)
    raw = bake_texture(mesh_uv, proj, imgs, size=S, options=TextureOptions(levelling="none", blend_seams=False))
    lab = raw.face_view[fi]
    k = raw.view_ids.index("S01")
    assert mae(raw, pix, ref)[lab == k].mean() > 15.0          # the dark patch
    res = bake_texture(mesh_uv, proj, imgs, size=S, options=TextureOptions(gain_anchor="largest"))
    g = np.array(res.gains["S01"]) / np.array(res.gains["S00"])
    assert np.allclose(g, 1.25, rtol=0.03), g
    assert mae(res, pix, ref).mean() < 6.0
    # the default anchor keeps the face-weighted mean log-gain at zero; the ratio is the same
    res2 = bake_texture(mesh_uv, proj, imgs, size=S)
    g2 = np.array(res2.gains["S01"]) / np.array(res2.gains["S00"])
    assert np.allclose(g2, g, rtol=0.01)


def _plane(origin, size, step):
    s = HeightSurface(origin=origin, e1=(1, 0, 0), e2=(0, 0, 1), extent=(0, size, 0, size),
                      height=lambda a, b: np.zeros(np.broadcast(a, b).shape), texture=None, h_range=(-0.01, 0.01))
    return s.mesh(step)


def test_occluded_faces_do_not_take_colour_from_a_view_that_cannot_see_them():
    # a back wall (y = 0) and a small panel 0.3 m in front of it (normals −Y)
    Vb, Fb = _plane((0, 0, 0), 1.0, 0.025)
    Vo, Fo = _plane((0.3, -0.3, 0.3), 0.4, 0.05)
    V = np.vstack([Vb, Vo])
    F = np.vstack([Fb, Fo + len(Vb)])
    mesh_uv, _ = uv_atlas(trimesh.Trimesh(V, F, process=False), resolution=512, padding=2)
    n_back = len(Fb)
    cam = Camera("c", 320, 240, 300.0, 160.0, 120.0)
    A = (look_at([0.5, -2.0, 0.5], [0.5, 0, 0.5]), np.array([0.5, -2.0, 0.5]))      # frontal, close
    B = (look_at([3.0, -2.0, 0.5], [0.5, 0, 0.5]), np.array([3.0, -2.0, 0.5]))      # oblique, far
    proj = synthetic_project(cam, [A, B], ids=["A", "B"])
    red = np.zeros((240, 320, 3), np.uint8)
    red[:] = (200, 30, 30)
    green = np.zeros((240, 320, 3), np.uint8)
    green[:] = (30, 200, 30)
    opts = TextureOptions(levelling="none", blend_seams=False)
    res = bake_texture(mesh_uv, proj, {"A": red, "B": green}, size=512, options=opts)
    # which back-wall faces does the panel hide from A (x, z ∈ [0.265, 0.735]) but not from B (x < 0.294)?
    # match the atlas faces back to the original faces by their centroids
    cen = mesh_uv.vertices[mesh_uv.faces].mean(axis=1)
    back = cen[:, 1] > -0.15
    x, z = cen[:, 0], cen[:, 2]
    hidden_a = back & (x > 0.33) & (x < 0.71) & (z > 0.3) & (z < 0.7)
    free = back & ((x > 0.8) | (z > 0.8) | (z < 0.2))
    lab = np.array(res.face_view_ids(), dtype=object)
    assert hidden_a.sum() > 100 and (back.sum() == n_back)
    assert np.all(lab[hidden_a] == "B")
    assert np.all(lab[free] == "A")                  # A has the better score where it sees the wall
    assert np.all(lab[~back] == "A")                 # the panel itself
    # texels of the hidden faces are green (taken from B), never red
    UV = mesh_uv.visual.uv
    tri = np.stack([UV[mesh_uv.faces][..., 0] * 512, (1 - UV[mesh_uv.faces][..., 1]) * 512], -1)
    pix, fi, _ = rasterize_triangles(tri, (512, 512))
    col = res.texture.reshape(-1, 3)[pix[hidden_a[fi]]].astype(int)
    assert np.all(np.abs(col - (30, 200, 30)).max(axis=1) <= 1)
    # with seam blending on, the hidden faces still never use A
    res2 = bake_texture(mesh_uv, proj, {"A": red, "B": green}, size=512, options=TextureOptions(levelling="none"))
    col2 = res2.texture.reshape(-1, 3)[pix[hidden_a[fi]]].astype(int)
    assert np.all(col2[:, 0] < 60)


@pytest.mark.slow
def test_cancel(scene):
    _, proj, images, _, mesh_uv, _ = scene
    with pytest.raises(Cancelled):
        bake_texture(mesh_uv, proj, images, size=256, progress=lambda f, m: f < 0.3)


@pytest.mark.slow
def test_exports_reload_with_trimesh(tmp_path, scene):
    import json

    from engine.io.mesh_export import export_model

    _, _, _, _, mesh_uv, _ = scene
    off = np.array([654321.0, 5123456.0, 250.0])
    m = mesh_uv.copy()
    m.vertices = np.asarray(m.vertices) + off + 0.12345          # survey coordinates
    tex = np.zeros((256, 256, 3), np.uint8)
    tex[..., 0] = np.arange(256)[None, :]
    tex[..., 1] = np.arange(256)[:, None]
    files = export_model(tmp_path / "out", m, tex, formats=("obj", "glb", "ply"), name="model", origin="auto")
    names = sorted(os.path.basename(p) for v in files.values() for p in v)
    assert {"model.obj", "model.mtl", "model.png", "model.glb", "model.ply", "model.obj.json", "model.glb.json",
            "model.ply.json"} <= set(names)
    origin = np.array(json.loads((tmp_path / "out" / "model.obj.json").read_text())["origin"])
    for f in ("model.glb.json", "model.ply.json"):  # one origin for every format of this export
        assert json.loads((tmp_path / "out" / f).read_text())["origin"] == origin.tolist()
    centre = 0.5 * (m.vertices.min(0) + m.vertices.max(0))
    assert np.all(np.abs(origin - centre) <= 0.5 + 1e-9) and np.allclose(origin, np.round(origin))  # round, central
    assert "map_Kd model.png" in (tmp_path / "out" / "model.mtl").read_text()
    nv, nf = len(m.vertices), len(m.faces)
    # OBJ: vertices, UVs and the texture image come back
    o = trimesh.load(tmp_path / "out" / "model.obj", process=False, maintain_order=True)
    assert len(o.vertices) == nv and len(o.faces) == nf
    assert np.abs(o.vertices + origin - m.vertices).max() < 2e-6
    assert np.abs(o.visual.uv - m.visual.uv).max() < 1e-6
    assert o.visual.material.image.size == (256, 256)
    # GLB: float32 positions relative to the origin keep 0.1 mm
    g = trimesh.load(tmp_path / "out" / "model.glb", process=False)
    gm = next(iter(g.geometry.values())) if isinstance(g, trimesh.Scene) else g
    assert len(gm.vertices) == nv and len(gm.faces) == nf
    assert np.abs(np.asarray(gm.vertices, float) + origin - m.vertices).max() < 1e-4
    assert np.abs(gm.visual.uv - m.visual.uv).max() < 1e-6
    img = gm.visual.material.baseColorTexture
    assert img.size == (256, 256)
    # PLY: vertex colours sampled from the texture at the UVs
    p = trimesh.load(tmp_path / "out" / "model.ply", process=False)
    assert len(p.vertices) == nv
    uv = m.visual.uv
    exp_r = np.clip(uv[:, 0] * 256 - 0.5, 0, 255)
    assert np.abs(p.visual.vertex_colors[:, 0].astype(float) - exp_r).max() <= 1.0
    from engine.io.ply import read_mesh_ply
    pm = read_mesh_ply(tmp_path / "out" / "model.ply")
    assert np.abs(pm.vertices + origin - m.vertices).max() < 1e-9


@pytest.mark.slow
def test_cli_mesh_and_texture(tmp_path, scene, capsys):
    import json

    from PIL import Image

    from engine.cli import main
    from engine.io.ply import write_ply
    from engine.io.project_csv import write_project
    from engine.pointcloud import PointCloud

    surf, proj, images, _, _, _ = scene
    root = tmp_path / "proj"
    write_project(proj, str(root))
    (root / "images").mkdir()
    for iid, img in images.items():
        Image.fromarray(img).save(root / "images" / proj.images[iid].file)
    # a "fused" cloud: samples of the slab with normals towards the cameras (−Y)
    rng = np.random.default_rng(9)
    a, b = rng.uniform(0, 1.0, 8000), rng.uniform(0, 1.4, 8000)
    e = 1e-4
    n = np.cross(surf.point(a + e, b) - surf.point(a - e, b), surf.point(a, b + e) - surf.point(a, b - e))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    write_ply(root / "dense" / "fused.ply", PointCloud(surf.point(a, b), None, n))
    assert main(["mesh", str(root), "--faces", "3000", "--depth", "6", "--threads", "1",
                 "--json", str(tmp_path / "m.json")]) == 0
    err = capsys.readouterr().err
    assert "[mesh]" in err and "%" in err
    st = json.loads((root / "mesh" / "mesh_stats.json").read_text())
    assert abs(st["faces"] - 3000) <= 90 and os.path.exists(root / "mesh" / "mesh.ply")
    assert main(["texture", str(root), "--size", "512", "--formats", "obj,glb"]) == 0
    out = root / "texture"
    for f in ("model.obj", "model.mtl", "model.png", "model.glb", "texture_stats.json"):
        assert (out / f).exists(), f
    ts = json.loads((out / "texture_stats.json").read_text())
    assert ts["faces_textured"] >= 0.98 * ts["faces"]
    assert Image.open(out / "model.png").size == (512, 512)
    # the exported model (Poisson mesh of the samples, baked texture) against the true texture
    origin = np.array(json.loads((out / "model.obj.json").read_text())["origin"])
    o = trimesh.load(out / "model.obj", process=False, maintain_order=True)
    tex = np.asarray(Image.open(out / "model.png").convert("RGB"))
    UV = np.asarray(o.visual.uv)
    tri = np.stack([UV[o.faces][..., 0] * 512, (1 - UV[o.faces][..., 1]) * 512], -1)
    pix, fi, bb = rasterize_triangles(tri, (512, 512))
    X = np.einsum("ij,ijk->ik", bb, np.asarray(o.vertices)[o.faces[fi]]) + origin
    abc = surf.local(X)
    inside = surf.inside(abc[:, 0], abc[:, 1])
    err = np.abs(tex.reshape(-1, 3)[pix].astype(float) - surf.texture(abc[:, 0], abc[:, 1]) * 255).mean(1)[inside]
    print("pipeline texel MAE", err.mean())
    assert err.mean() < 8.0, err.mean()
    # bad input: exit code 2 with file:line: field: problem
    assert main(["texture", str(root), "--mesh", str(tmp_path / "nope.ply")]) == 2
    assert main(["texture", str(root), "--formats", "fbx"]) == 2


# ------------------------------------------------------------------------- real data
NGI = "/work/shared/data/orthority_ngi_odm_testdata"


@pytest.mark.data
@pytest.mark.slow
def test_real_ngi_frames_texture_a_dem_mesh():
    """Four NGI aerial frames texture the 2.5D mesh of the NGI DEM; overlapping frames agree."""
    import csv

    if not os.path.exists(os.path.join(NGI, "ngi", "dem.tif")):
        pytest.skip("orthority test data not available")
    from engine.io.raster import read_geotiff, read_image
    from engine.surface.mesh import mesh_from_dem
    from engine.project import Image as PImage, Project
    from engine.geometry.rotation import opk_from_matrix, matrix_from_opk

    dem, _ = read_geotiff(os.path.join(NGI, "ngi", "dem.tif"))
    W, H = 640, 1152
    cam = Camera("dmc", W, H, f=120.0 * W / 92.16, cx=W / 2, cy=H / 2)   # orthority int. param (see test_ortho)
    imgs, pimgs = {}, {}
    with open(os.path.join(NGI, "io", "ngi_xyz_opk.csv")) as fh:
        for row in csv.DictReader(fh):
            iid = row["filename"]
            R = matrix_from_opk(*np.radians([float(row[k]) for k in ("omega", "phi", "kappa")]))
            pimgs[iid] = PImage(id=iid, camera="dmc", X0=np.array([float(row[k]) for k in "xyz"]),
                                opk=np.array(opk_from_matrix(R)))
            imgs[iid] = read_image(os.path.join(NGI, "ngi", iid + ".tif"))[..., :3]
    proj = Project(cameras={"dmc": cam}, images=pimgs, points={}, observations=[])
    mesh = mesh_from_dem(dem, step=4).mesh                         # 96 m vertex spacing, 20 k faces
    mesh_uv, _ = uv_atlas(mesh, resolution=512, padding=2)
    opts = TextureOptions(levelling="none", blend_seams=False, smooth_iterations=0, padding=0)
    ids = sorted(imgs)
    full = bake_texture(mesh_uv, proj, imgs, size=512)
    assert full.stats["faces_textured"] > 0.6 * len(mesh_uv.faces)
    assert sum(v > 0 for v in full.stats["faces_per_view"].values()) == 4
    # frames 0182 and 0184 alone: where both texture a face, their texels must agree
    a = bake_texture(mesh_uv, proj, {ids[0]: imgs[ids[0]]}, size=512, options=opts)
    b = bake_texture(mesh_uv, proj, {ids[1]: imgs[ids[1]]}, size=512, options=opts)
    UV = mesh_uv.visual.uv
    tri = np.stack([UV[mesh_uv.faces][..., 0] * 512, (1 - UV[mesh_uv.faces][..., 1]) * 512], -1)
    pix, fi, _ = rasterize_triangles(tri, (512, 512))
    both = (a.face_view[fi] >= 0) & (b.face_view[fi] >= 0)
    assert both.sum() > 5000
    ga = a.texture.reshape(-1, 3)[pix[both]].astype(float).mean(1)
    gb = b.texture.reshape(-1, 3)[pix[both]].astype(float).mean(1)
    r = np.corrcoef(ga, gb)[0, 1]
    # a shift of the texture by a few texels decorrelates: the agreement is geometric
    print("NGI cross-frame texel correlation", r, both.sum(), full.stats["time_total_s"], a.stats["time_total_s"])
    assert r > 0.8, r
