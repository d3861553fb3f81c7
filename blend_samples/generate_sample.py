"""Generate the embedded sample ``blend_samples/relief_sample/`` with Blender (Cycles).

A carved relief slab (a tombstone: 1.00 × 1.40 × 0.15 m, raised frame, a rosette, an
inscription tablet with carved pseudo-letters and a garland, relief 3 cm) with a procedural
stone texture stands on a textured ground plane.  15 circular signalised targets (black disc,
30 mm, on a white 80 mm square) sit on the slab's frame, on its two sides and on the ground, so
that the control is not coplanar.  16 photos are rendered with Cycles from a convergent
close-range set of known cameras (two heights, ±40° around the front, rolled portrait views,
two closer views).

Lighting.  Every surface is shaded in its own material by a Lambert term of a fixed world
direction, ``colour × (0.30 + 0.70·max(0, n·L))``, emitted (no light sampling): soft, constant,
view-independent, and free of Monte-Carlo noise, so 8 anti-aliasing samples per pixel and no
denoiser suffice (16 photos in ~5-8 min on 2 shared cores).

Camera model.  Blender renders an ideal pinhole image (a slightly larger frame, so that the
distortion can be applied everywhere); the Brown distortion of the truth camera is then applied
in numpy by inverse mapping: for every pixel centre ``(u, v)`` of the distorted photo the ideal
normalised coordinates are ``Camera.pixel_to_normalized`` (iterative undistortion, seed 62-71)
and the ideal image is sampled there with ``cv2.remap``.  The truth interior orientation is
therefore *exactly* the engine's camera model.  The Blender camera is placed with
:func:`engine.geometry.blender_frame.blender_matrix_world` (the one engine → Blender conversion), and the
generator checks the chain on the rendered photos: every visible target is located by the
engine's circular-target operator and compared with the projection of its truth coordinates.

Outputs (``--out``, default ``blend_samples/relief_sample``)::

    images/IMG_0001.jpg ...    16 photos, JPEG quality 90
    points.csv                 targets (engine project format: control with σ, check without)
    gcp_list.txt               ODM format: target coordinates + approximate image measurements
    observations_approx.csv    the same approximate measurements (engine format, σ = 2 px)
    cameras.csv                the nominal camera (EXIF-like f, centre principal point, no
                               distortion) — what a user would know before calibration
    dataset.json               hints for blend_samples/pipeline.py (ortho plane, object size)
    truth.json                 camera poses (X0, ω φ κ in degrees), truth IO, targets, settings,
                               the Blender version, the target-centre check
    reference_mesh.ply         the true surface (slab + ground), decimated

Usage::

    .venv/bin/python blend_samples/generate_sample.py --out blend_samples/relief_sample
    .venv/bin/python blend_samples/generate_sample.py --quick --out /tmp/rs   # 4 small photos

Deterministic: fixed seeds for the texture, the noise of the approximate measurements and
Cycles' sampling pattern.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from engine.geometry.blender_frame import blender_matrix_world  # noqa: E402
from engine.geometry.camera import Camera  # noqa: E402
from engine.geometry.collinearity import project_with_depth  # noqa: E402
from engine.geometry.rotation import opk_from_matrix  # noqa: E402
from engine.synthetic import look_at  # noqa: E402

#: world = local + ORIGIN (a UTM-like survey frame, so that float32 pitfalls show)
ORIGIN = np.array([468215.000, 5552350.000, 245.000])
PROJECTION = "WGS84 UTM 32N"
SEED = 20261213
APPROX_NOISE_PX = 2.0
W, H = 1600, 1200
#: truth camera (pixels of the full photo): mild barrel distortion, off-centre principal point
CAMERA = Camera("relief_cam", W, H, f=1450.0, cx=803.4, cy=596.1, k1=-0.03, k2=0.008, k3=0.0,
                p1=2.0e-4, p2=-1.5e-4, b1=0.0, b2=0.0, pixel_size_mm=0.0045)
SLAB = dict(width=1.00, height=1.40, thickness=0.15, frame=0.09, relief=0.03)
TARGET_DISC_D = 0.030
TARGET_SQUARE = 0.080
TARGET_OFFSET = 0.0008      # disc above the surface (m); the target coordinate is the disc centre
CONTROL_SIGMA = 0.0002      # σ of the surveyed control coordinates (m)
#: hints for blend_samples/pipeline.py (dataset.json)
DATASET_HINTS = {
    "name": "relief_sample",
    "description": "synthetic carved relief slab (1.0 x 1.4 x 0.15 m) with 15 circular targets, 16 Cycles photos",
    "object_size_m": 1.4,
    "target_diameter_m": TARGET_DISC_D,
    "ortho_plane_points": ["F1", "F2", "F3", "F4", "F5", "F6", "F7", "F8"],
    "ortho_margin_m": 0.04,
    "ortho_gsd_m": 0.001,
    "relief_depth_m": 0.08,
    "roi_margin_m": 0.15,
    "render_planes": ["FRONT"],
    "sfm_max_image_size": 1200,     # the job's SfM settings (pipeline.py --sfm-size / --sfm-features)
    "sfm_max_num_features": 4096,
}


# ============================================================================ geometry
def height_map(x, z):
    """Relief ``H(x, z)`` (m, towards −Y) of the slab face; x ∈ [−0.5, 0.5], z ∈ [0, 1.4].

    Raised frame (H = relief) with a 1 cm bevel, recessed panel (H = 0.005), a rosette, an
    inscription tablet with carved pseudo-letters, a garland along the bottom.
    """
    w, h, fr, rel = SLAB["width"], SLAB["height"], SLAB["frame"], SLAB["relief"]
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    # distance inside the frame's inner edge (positive inside the panel)
    d_edge = np.minimum.reduce([x + w / 2, w / 2 - x, z, h - z]) - fr
    bevel = np.clip(d_edge / 0.01, 0.0, 1.0)   # 0 on the frame, 1 inside the panel
    panel = 0.005
    Hm = rel - (rel - panel) * (3 * bevel ** 2 - 2 * bevel ** 3)
    inside = d_edge > 0.01
    # rosette (8 petals) centred at (0, 1.03)
    r = np.hypot(x, z - 1.03)
    th = np.arctan2(z - 1.03, x)
    petal = (0.55 + 0.45 * np.cos(8 * th)) * 0.20
    ros = np.where(r < petal, 0.018 * np.sqrt(np.clip(1 - (r / np.maximum(petal, 1e-9)) ** 2, 0, 1)), 0.0)
    ros += np.where(r < 0.045, 0.006 * np.sqrt(np.clip(1 - (r / 0.045) ** 2, 0, 1)), 0.0)
    ring = 0.010 * np.exp(-((r - 0.235) / 0.008) ** 2)
    # inscription tablet z ∈ [0.34, 0.74], x ∈ [−0.33, 0.33], raised 10 mm, with carved strokes
    tab = (np.abs(x) < 0.33) & (z > 0.34) & (z < 0.74)
    tablet = np.where(tab, 0.010, 0.0)
    rng = np.random.default_rng(SEED + 5)
    strokes = np.zeros_like(x)
    for row, zc in enumerate((0.66, 0.54, 0.42)):
        xs = -0.29
        while xs < 0.27:
            lw = rng.uniform(0.035, 0.055)  # letter width
            for _ in range(rng.integers(2, 4)):
                kind = rng.integers(0, 3)
                if kind == 0:      # vertical stroke
                    xc = xs + rng.uniform(0, lw)
                    m = (np.abs(x - xc) < 0.004) & (np.abs(z - zc) < 0.04)
                elif kind == 1:    # horizontal stroke
                    zz = zc + rng.uniform(-0.035, 0.035)
                    m = (np.abs(z - zz) < 0.004) & (x > xs) & (x < xs + lw)
                else:              # diagonal stroke
                    s = rng.choice([-1.0, 1.0]) * 0.08 / lw
                    m = (np.abs((z - zc) - s * (x - xs - lw / 2)) < 0.005) & (np.abs(z - zc) < 0.04) & \
                        (x > xs) & (x < xs + lw)
                strokes = np.where(m & tab, -0.006, strokes)
            xs += lw + 0.02
    # garland along the bottom z ∈ [0.12, 0.26]
    g = np.exp(-((z - 0.19 - 0.045 * np.sin(2 * np.pi * x / 0.2)) / 0.022) ** 2) * 0.014
    g *= (np.abs(x) < 0.38)
    leaves = 0.004 * np.sin(2 * np.pi * x / 0.03) ** 2 * (g > 0.004)
    Hm = np.where(inside, panel + ros + ring + tablet + strokes + g + leaves, Hm)
    return Hm


def slab_grid(step=0.0025):
    """Vertex grid of the relief face: ``X (nz, nx)``, ``Z``, ``Hm`` (smoothed σ = 1 mm)."""
    from scipy import ndimage
    w, h = SLAB["width"], SLAB["height"]
    nx = int(round(w / step)) + 1
    nz = int(round(h / step)) + 1
    xs = np.linspace(-w / 2, w / 2, nx)
    zs = np.linspace(0.0, h, nz)
    X, Z = np.meshgrid(xs, zs)
    # supersample ×2 then smooth, so that steep walls are not aliased
    fine = height_map(*np.meshgrid(np.linspace(-w / 2, w / 2, 2 * nx - 1), np.linspace(0, h, 2 * nz - 1)))
    fine = ndimage.gaussian_filter(fine, 1.0e-3 / (step / 2), mode="nearest")
    return X, Z, fine[::2, ::2].copy()


def slab_mesh(step=0.0025):
    """Closed slab mesh (local frame): relief face at ``y = −H``, flat back at ``y = thickness``.

    Returns ``V (N, 3)``, triangles of the face ``F_face (M, 3)``, other polygons (list of lists:
    sides as quads, the back as one n-gon) and the grid shape.
    """
    X, Z, Hm = slab_grid(step)
    nz, nx = X.shape
    t = SLAB["thickness"]
    Vf = np.column_stack([X.ravel(), -Hm.ravel(), Z.ravel()])
    idx = np.arange(nz * nx).reshape(nz, nx)
    # border ring of the grid, counter-clockwise seen from the front (−Y)
    ring = np.concatenate([idx[0, :], idx[1:, -1], idx[-1, -2::-1], idx[-2:0:-1, 0]])
    Vb = Vf[ring].copy()
    Vb[:, 1] = t
    # the slab is sunk 3 cm into the ground: bottom row of the face and of the back ring
    Vb[:, 2] = np.where(Vb[:, 2] <= 1e-9, -0.03, Vb[:, 2])
    Vf[ring[Vf[ring, 2] <= 1e-9], 2] = -0.03
    V = np.vstack([Vf, Vb])
    nb = len(ring)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    # front faces seen from −Y: x right, z up → (a, b, c) is counter-clockwise from −Y when the
    # normal b−a × c−a points to −Y: (+x) × (+z) = −y ✓
    F_face = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    polys = []
    off = len(Vf)
    for k in range(nb):
        k2 = (k + 1) % nb
        polys.append([int(ring[k2]), int(ring[k]), off + k, off + k2])
    polys.append([off + k for k in range(nb - 1, -1, -1)])
    return V, F_face, polys, (nz, nx)


def targets() -> dict:
    """Target id → dict(local XYZ of the disc centre, unit normal, role)."""
    w, h, fr, rel = SLAB["width"], SLAB["height"], SLAB["frame"], SLAB["relief"]
    e = w / 2 - fr / 2
    zt, zb, zm = h - fr / 2, 0.05, 0.70
    y_face = -rel - TARGET_OFFSET
    nF = np.array([0.0, -1.0, 0.0])
    t = {
        "F1": ((-e, y_face, zb), nF, "control"), "F2": ((e, y_face, zb), nF, "control"),
        "F3": ((-e, y_face, zt), nF, "control"), "F4": ((e, y_face, zt), nF, "control"),
        "F5": ((-e, y_face, zm), nF, "check"), "F6": ((e, y_face, zm), nF, "check"),
        "F7": ((0.0, y_face, zt), nF, "check"), "F8": ((0.0, y_face, zb), nF, "check"),
        "G1": ((-0.85, -0.30, TARGET_OFFSET), (0, 0, 1), "control"),
        "G2": ((0.85, -0.30, TARGET_OFFSET), (0, 0, 1), "control"),
        "G3": ((-0.35, -0.75, TARGET_OFFSET), (0, 0, 1), "control"),
        "G4": ((0.35, -0.75, TARGET_OFFSET), (0, 0, 1), "check"),
        "G5": ((0.0, -0.40, TARGET_OFFSET), (0, 0, 1), "control"),
        "S1": ((-w / 2 - TARGET_OFFSET, 0.06, 0.55), (-1, 0, 0), "control"),
        "S2": ((w / 2 + TARGET_OFFSET, 0.06, 0.55), (1, 0, 0), "check"),
    }
    return {k: {"XYZ": np.array(p, float), "normal": np.array(n, float), "role": r} for k, (p, n, r) in t.items()}


def camera_poses(quick=False) -> list:
    """``[(id, R world_from_photo (local frame), X0 local)]`` of the convergent set."""
    aim = np.array([0.0, 0.0, 0.65])
    st = []
    for hgt in (0.90, 1.65):
        for az in (-40, -20, 0, 20, 40):
            st.append((az, 2.05, hgt, 0.0))
    for az, roll in ((-30, 90.0), (0, -90.0), (30, 90.0), (12, -90.0)):
        st.append((az, 2.15, 1.25, roll))
    for az in (-10, 10):
        st.append((az, 1.55, 1.05, 0.0))
    if quick:
        st = [st[1], st[3], st[7], st[10]]
    out = []
    for i, (az, rad, hgt, roll) in enumerate(st, 1):
        a = np.radians(az)
        X0 = np.array([rad * np.sin(a), -rad * np.cos(a), hgt])
        tgt = aim + np.array([0.0, 0.0, 0.04 * np.sin(3 * a)])
        R = look_at(X0, tgt)
        if roll:
            c, s = np.cos(np.radians(roll)), np.sin(np.radians(roll))
            R = R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        out.append((f"IMG_{i:04d}", R, X0))
    return out


def visible(XYZ, normal, R, X0, cam: Camera, margin=25.0, max_angle_deg=72.0):
    """Pixel of a target in a photo, or None when outside the frame / behind / too oblique."""
    v = X0 - XYZ
    if normal @ v / np.linalg.norm(v) < np.cos(np.radians(max_angle_deg)):
        return None
    xy, dz = project_with_depth(XYZ[None], R, X0, cam.f)
    if dz[0] >= 0:
        return None
    uv = cam.photo_to_pixel_distorted(xy)[0]
    if margin <= uv[0] <= cam.width - margin and margin <= uv[1] <= cam.height - margin:
        return uv
    return None


def target_radius_range(XYZ, R, X0, cam: Camera):
    """Expected radius range (px) of a target's disc in a photo (from its depth)."""
    depth = float(-(R.T @ (XYZ - X0))[2])
    r = cam.f * TARGET_DISC_D / 2 / depth
    return (0.55 * r, 1.35 * r)


def overscan_margin(cam: Camera) -> int:
    """Pixels needed around the ideal render so that every distorted pixel has a source."""
    u = np.concatenate([np.linspace(0, cam.width, 200), np.full(200, cam.width), np.linspace(0, cam.width, 200),
                        np.zeros(200)])
    v = np.concatenate([np.zeros(200), np.linspace(0, cam.height, 200), np.full(200, cam.height),
                        np.linspace(0, cam.height, 200)])
    n = cam.pixel_to_normalized(np.column_stack([u, v]))
    ui, vi = cam.cx + cam.f * n[:, 0], cam.cy + cam.f * n[:, 1]
    need = max(-ui.min(), ui.max() - cam.width, -vi.min(), vi.max() - cam.height, 0.0)
    return int(np.ceil(need)) + 8


def distort_image(ideal: np.ndarray, cam: Camera, m: int) -> np.ndarray:
    """Apply the camera's distortion to an ideal render with ``m`` px overscan on every side.

    For each output pixel centre ``(u, v)`` (engine convention, corner origin) the ideal pixel is
    ``(cx + f x, cy + f y)`` with ``(x, y) = cam.pixel_to_normalized((u, v))``; cv2 pixel
    centres are integers, hence −0.5.
    """
    import cv2
    uu, vv = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    n = cam.pixel_to_normalized(np.stack([uu, vv], -1).reshape(-1, 2))
    mx = (cam.cx + m + cam.f * n[:, 0] - 0.5).reshape(cam.height, cam.width).astype(np.float32)
    my = (cam.cy + m + cam.f * n[:, 1] - 0.5).reshape(cam.height, cam.width).astype(np.float32)
    return cv2.remap(ideal, mx, my, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


# ============================================================================ Blender scene
#: direction towards the (fixed, world-frame) light used by the view-independent shading
LIGHT_DIR = np.array([-0.45, -0.55, 0.70]) / np.linalg.norm([-0.45, -0.55, 0.70])


def _shaded_emission(nt, color_socket, out):
    """Emission = colour × (0.30 + 0.70·max(0, n·L)): Lambert shading evaluated in the shader.

    The light is constant and view-independent (no light sampling, hence no render noise with
    a few anti-aliasing samples) and the relief still shows by its normals.
    """
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    dot = nt.nodes.new("ShaderNodeVectorMath")
    dot.operation = "DOT_PRODUCT"
    dot.inputs[1].default_value = tuple(float(v) for v in LIGHT_DIR)
    mr = nt.nodes.new("ShaderNodeMapRange")
    mr.inputs["From Min"].default_value = 0.0
    mr.inputs["From Max"].default_value = 1.0
    mr.inputs["To Min"].default_value = 0.30
    mr.inputs["To Max"].default_value = 1.0
    mr.clamp = True
    mul = nt.nodes.new("ShaderNodeMix")
    mul.data_type = "RGBA"
    mul.blend_type = "MULTIPLY"
    mul.inputs["Factor"].default_value = 1.0
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(geo.outputs["Normal"], dot.inputs[0])
    nt.links.new(dot.outputs["Value"], mr.inputs["Value"])
    nt.links.new(color_socket, mul.inputs["A"])
    nt.links.new(mr.outputs["Result"], mul.inputs["B"])
    nt.links.new(mul.outputs["Result"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])


def _node_material(bpy, name):
    """A new material with an empty node tree but its output node: (material, tree, output)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    return mat, nt, nt.nodes.new("ShaderNodeOutputMaterial")


def _stone_material(bpy):
    mat, nt, out = _node_material(bpy, "stone")
    tc = nt.nodes.new("ShaderNodeTexCoord")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 40.0
    noise.inputs["Detail"].default_value = 12.0
    noise.inputs["Roughness"].default_value = 0.72
    vor = nt.nodes.new("ShaderNodeTexVoronoi")
    vor.inputs["Scale"].default_value = 180.0
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].position = 0.30
    ramp.color_ramp.elements[0].color = (0.16, 0.14, 0.12, 1.0)
    ramp.color_ramp.elements[1].position = 0.70
    ramp.color_ramp.elements[1].color = (0.78, 0.72, 0.62, 1.0)
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    mix.inputs["Factor"].default_value = 0.6
    ramp2 = nt.nodes.new("ShaderNodeValToRGB")
    ramp2.color_ramp.elements[0].color = (0.45, 0.50, 0.38, 1.0)   # lichen-green spots
    ramp2.color_ramp.elements[1].position = 0.75
    ramp2.color_ramp.elements[1].color = (1.0, 1.0, 1.0, 1.0)
    nt.links.new(tc.outputs["Object"], noise.inputs["Vector"])
    nt.links.new(tc.outputs["Object"], vor.inputs["Vector"])
    nt.links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    nt.links.new(vor.outputs["Distance"], ramp2.inputs["Fac"])
    nt.links.new(ramp.outputs["Color"], mix.inputs["A"])
    nt.links.new(ramp2.outputs["Color"], mix.inputs["B"])
    _shaded_emission(nt, mix.outputs["Result"], out)
    return mat


def _ground_material(bpy):
    mat, nt, out = _node_material(bpy, "ground")
    tc = nt.nodes.new("ShaderNodeTexCoord")
    vor = nt.nodes.new("ShaderNodeTexVoronoi")
    vor.inputs["Scale"].default_value = 60.0
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 12.0
    noise.inputs["Detail"].default_value = 8.0
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (0.10, 0.09, 0.07, 1.0)
    ramp.color_ramp.elements[1].color = (0.60, 0.55, 0.45, 1.0)
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "FLOAT"
    mix.inputs["Factor"].default_value = 0.5
    nt.links.new(tc.outputs["Object"], vor.inputs["Vector"])
    nt.links.new(tc.outputs["Object"], noise.inputs["Vector"])
    nt.links.new(vor.outputs["Distance"], mix.inputs["A"])
    nt.links.new(noise.outputs["Fac"], mix.inputs["B"])
    nt.links.new(mix.outputs["Result"], ramp.inputs["Fac"])
    _shaded_emission(nt, ramp.outputs["Color"], out)
    return mat


def _emission_material(bpy, name, value):
    mat, nt, out = _node_material(bpy, name)
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (value, value, value, 1.0)
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def _add_mesh(bpy, name, V, faces, mat, smooth_faces=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in V], [], [list(map(int, f)) for f in faces])
    me.update()
    if smooth_faces is not None:
        flags = np.zeros(len(me.polygons), dtype=bool)
        flags[:smooth_faces] = True
        me.polygons.foreach_set("use_smooth", flags)
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _add_target(bpy, name, XYZ, normal, white, black):
    n = normal / np.linalg.norm(normal)
    a = np.cross(n, [0, 0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    s = TARGET_SQUARE / 2
    base = XYZ - n * (TARGET_OFFSET / 2)
    sq = [base + s * (i * a + j * b) for i, j in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    # orient the quad towards the normal
    if np.cross(sq[1] - sq[0], sq[2] - sq[0]) @ n < 0:
        sq = sq[::-1]
    _add_mesh(bpy, name + "_sq", sq, [[0, 1, 2, 3]], white)
    k = 96
    ang = 2 * np.pi * np.arange(k) / k
    r = TARGET_DISC_D / 2
    ring = [XYZ + r * (np.cos(t) * a + np.sin(t) * b) for t in ang]
    ring = ring if np.cross(ring[1] - ring[0], ring[2] - ring[0]) @ n > 0 else ring[::-1]
    _add_mesh(bpy, name + "_disc", ring, [list(range(k))], black)


def build_scene(bpy, step):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    V, F_face, polys, _ = slab_mesh(step)
    _add_mesh(bpy, "slab", V, [list(f) for f in F_face] + polys, _stone_material(bpy), smooth_faces=len(F_face))
    G = 1.6
    _add_mesh(bpy, "ground", [(-G, -G, 0), (G, -G, 0), (G, G, 0), (-G, G, 0)], [[0, 1, 2, 3]], _ground_material(bpy))
    white = _emission_material(bpy, "target_white", 0.85)
    black = _emission_material(bpy, "target_black", 0.02)
    for k, t in targets().items():
        _add_target(bpy, k, t["XYZ"], t["normal"], white, black)
    # sky background (seen only directly: all surfaces are lit by their own shader, see
    # _shaded_emission — soft, constant and view-independent light)
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = (0.62, 0.68, 0.78, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    sc.world = world
    return sc


def configure_render(bpy, sc, cam: Camera, m: int, samples: int, threads: int):
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = samples
    sc.cycles.use_adaptive_sampling = False
    sc.cycles.seed = SEED % 100000
    sc.cycles.max_bounces = 0          # emission-only shading: camera rays only
    sc.cycles.use_denoising = False    # nothing to denoise (no light sampling)
    denoise = False
    sc.render.threads_mode = "FIXED"
    sc.render.threads = threads
    sc.render.resolution_x = cam.width + 2 * m
    sc.render.resolution_y = cam.height + 2 * m
    sc.render.resolution_percentage = 100
    sc.render.pixel_aspect_x = sc.render.pixel_aspect_y = 1.0
    sc.render.film_transparent = False
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_depth = "8"
    sc.render.image_settings.color_mode = "RGB"
    cd = bpy.data.cameras.new("cam")
    cd.sensor_fit = "HORIZONTAL"
    cd.sensor_width = 36.0
    Wr, Hr = cam.width + 2 * m, cam.height + 2 * m
    cd.lens = cam.f * cd.sensor_width / Wr
    # Blender's shift is in units of the larger render dimension; +x shifts the frustum right
    # (principal point moves left), +y up (principal point moves down in pixel v)
    cd.shift_x = (Wr / 2 - (cam.cx + m)) / max(Wr, Hr)
    cd.shift_y = ((cam.cy + m) - Hr / 2) / max(Wr, Hr)
    cd.clip_start = 0.05
    cd.clip_end = 50.0
    co = bpy.data.objects.new("cam", cd)
    sc.collection.objects.link(co)
    sc.camera = co
    return co, denoise


def render_photo(bpy, sc, co, R, X0_local, path_png):
    import mathutils
    M = blender_matrix_world(R, X0_local)  # Blender scene = local frame (origin subtracted)
    co.matrix_world = mathutils.Matrix([list(r) for r in M])
    sc.render.filepath = path_png
    bpy.ops.render.render(write_still=True)


# ============================================================================ outputs
def write_outputs(out, cam, poses, tg, approx, check, meta, mesh_V, mesh_F):
    from engine.io.atomic import write_files_atomically
    from engine.io.odm import write_gcp_list
    files = {}
    lines = ["point,X,Y,Z,sX,sY,sZ,role"]
    for k, t in tg.items():
        X = t["XYZ"] + ORIGIN
        s = f"{CONTROL_SIGMA},{CONTROL_SIGMA},{CONTROL_SIGMA}" if t["role"] == "control" else ",,"
        lines.append(f"{k},{X[0]:.5f},{X[1]:.5f},{X[2]:.5f},{s},{t['role']}")
    files[os.path.join(out, "points.csv")] = "\n".join(lines) + "\n"
    lines = ["image,point,x,y,sx,sy"]
    for iid, pid, uv in approx:
        lines.append(f"{iid},{pid},{uv[0]:.2f},{uv[1]:.2f},{APPROX_NOISE_PX},{APPROX_NOISE_PX}")
    files[os.path.join(out, "observations_approx.csv")] = "\n".join(lines) + "\n"
    nominal_f = round(cam.f / 50.0) * 50.0 + 25.0   # an "EXIF" focal length, ~1.7 % off
    files[os.path.join(out, "cameras.csv")] = (
        "camera,width,height,f,cx,cy,k1,k2,k3,p1,p2,b1,b2,pixel_size_mm\n"
        f"{cam.id},{cam.width},{cam.height},{nominal_f},{cam.width / 2},{cam.height / 2},0,0,0,0,0,0,0,"
        f"{cam.pixel_size_mm}\n")
    truth = dict(meta)
    truth.update({
        "origin": ORIGIN.tolist(), "projection": PROJECTION, "camera": cam.to_dict(),
        "images": {iid: {"file": f"images/{iid}.jpg", "X0": (X0 + ORIGIN).tolist(),
                         "opk_deg": np.degrees(opk_from_matrix(R)).tolist()} for iid, R, X0 in poses},
        "targets": {k: {"XYZ": (t["XYZ"] + ORIGIN).tolist(), "normal": t["normal"].tolist(), "role": t["role"]}
                    for k, t in tg.items()},
        "target_check": check,
        "object_size_m": 1.4,
        # the carved front face (the object of interest for the mesh-to-truth distances), world box
        "relief_face_box": [(ORIGIN + [-SLAB["width"] / 2, -SLAB["relief"] - 0.01, 0.02]).tolist(),
                            (ORIGIN + [SLAB["width"] / 2, 0.0, SLAB["height"]]).tolist()],
    })
    files[os.path.join(out, "truth.json")] = json.dumps(truth, indent=1) + "\n"
    files[os.path.join(out, "dataset.json")] = json.dumps(DATASET_HINTS, indent=1) + "\n"
    files[os.path.join(out, "reference_mesh.ply")] = ply_bytes(mesh_V, mesh_F)
    write_files_atomically(files)
    write_gcp_list(os.path.join(out, "gcp_list.txt"), PROJECTION,
                   {k: t["XYZ"] + ORIGIN for k, t in tg.items()}, [(f"{i}.jpg", p, uv) for i, p, uv in approx])


def ply_bytes(V, F) -> bytes:
    """Binary little-endian PLY in the *local* frame (float32; world = local + ORIGIN)."""
    V = np.asarray(V, "<f4")
    F = np.asarray(F, "<i4")
    head = ("ply\nformat binary_little_endian 1.0\ncomment relief_sample reference surface, local frame: "
            f"world = local + ({ORIGIN[0]:.3f} {ORIGIN[1]:.3f} {ORIGIN[2]:.3f})\n"
            f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    fa = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fa["n"] = 3
    fa["i"] = F
    return head + V.tobytes() + fa.tobytes()


def reference_mesh(step, target_faces=40000):
    """The true surface (relief face, slab sides/top, ground 3.2 × 3.2 m) in the local frame,
    decimated by ``fast_simplification``; returns ``V, F, max decimation error (m)``."""
    import fast_simplification
    from pipeline import point_mesh_distance
    V, F_face, polys, _ = slab_mesh(step)
    tris = [F_face]
    for p in polys[:-1]:
        tris.append(np.array([[p[0], p[1], p[2]], [p[0], p[2], p[3]]]))
    F = np.vstack(tris)
    if len(F) > target_faces:
        Vd, Fd = fast_simplification.simplify(V.astype(np.float64), F.astype(np.int64),
                                              target_reduction=1 - target_faces / len(F))
    else:  # a coarse --step already gives fewer faces than the target
        Vd, Fd = V.astype(np.float64), F.astype(np.int64)
    # ground (a fine-enough grid, holes do not matter: distances are taken to the nearest face)
    G = 1.6
    g = np.linspace(-G, G, 9)
    gx, gy = np.meshgrid(g, g)
    Vg = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    idx = np.arange(81).reshape(9, 9)
    Fg = np.concatenate([np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3),
                         np.stack([idx[:-1, :-1], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 3)])
    # decimation error on the relief face: distance of the full-resolution face vertices
    rng = np.random.default_rng(SEED + 9)
    sample = V[rng.choice(len(V), min(len(V), 20000), replace=False)]
    dist = point_mesh_distance(sample, Vd, Fd)
    Vall = np.vstack([Vd, Vg])
    Fall = np.vstack([Fd, Fg + len(Vd)])
    return Vall, Fall, float(np.max(dist)), float(np.percentile(dist, 95))


def target_check(out, poses, tg, cam: Camera) -> dict:
    """Locate every visible target in the written JPEGs with the engine's circular-target operator
    and compare with the projection of its truth coordinates (checks the whole chain: Blender
    camera placement, principal point shift, distortion warp, pixel convention)."""
    import cv2
    from engine.measurement.matching import circular_target_center, TargetNotFoundError
    d, failed = [], []
    for iid, R, X0 in poses:
        grey = cv2.imread(os.path.join(out, "images", iid + ".jpg"), cv2.IMREAD_GRAYSCALE).astype(float)
        for pid, t in tg.items():
            uv = visible(t["XYZ"], t["normal"], R, X0, cam)
            if uv is None:
                continue
            try:
                c, _, _ = circular_target_center(grey, uv, target_radius_range(t["XYZ"], R, X0, cam),
                                                 min_contrast=40.0)
                d.append(np.asarray(c) - uv)
            except TargetNotFoundError as e:
                failed.append(f"{iid}/{pid}: {e}")
    d = np.array(d, float).reshape(-1, 2)
    return {"what": "engine circular_target_center on the JPEG photos minus the projection of the truth "
                    "target coordinates through the truth camera (px)",
            "n": int(len(d)), "failed": failed,
            "mean_du_dv_px": d.mean(axis=0).tolist() if len(d) else None,
            "rms_du_dv_px": np.sqrt((d ** 2).mean(axis=0)).tolist() if len(d) else None,
            "max_px": float(np.max(np.hypot(d[:, 0], d[:, 1]))) if len(d) else None}


# ============================================================================ main
def main(argv=None) -> int:
    if argv is None and "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1:]
    ap = argparse.ArgumentParser(description="generate the embedded relief sample with Blender/Cycles")
    ap.add_argument("--out", default=os.path.join(HERE, "relief_sample"))
    ap.add_argument("--samples", type=int, default=8, help="Cycles anti-aliasing samples per pixel")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quality", type=int, default=90)
    ap.add_argument("--step", type=float, default=0.0025, help="relief mesh spacing (m)")
    ap.add_argument("--quick", action="store_true", help="4 photos (a smoke test)")
    ap.add_argument("--keep-png", action="store_true")
    ap.add_argument("--check-only", action="store_true",
                    help="only recompute the target-centre check of truth.json from the existing photos")
    a = ap.parse_args(argv)
    import bpy
    import cv2
    t0 = time.time()
    out = os.path.abspath(a.out)
    if a.check_only:
        path = os.path.join(out, "truth.json")
        truth = json.load(open(path, encoding="utf-8"))
        truth["target_check"] = target_check(out, camera_poses(a.quick), targets(), CAMERA)
        from engine.io.atomic import write_files_atomically
        write_files_atomically({path: json.dumps(truth, indent=1) + "\n"})
        print("target-centre check:", json.dumps(truth["target_check"]))
        return 0
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    tmp = os.path.join(out, "_render")
    os.makedirs(tmp, exist_ok=True)
    cam = CAMERA
    m = overscan_margin(cam)
    sc = build_scene(bpy, a.step)
    co, denoise = configure_render(bpy, sc, cam, m, a.samples, a.threads)
    poses = camera_poses(a.quick)
    tg = targets()
    rng = np.random.default_rng(SEED)
    approx = []
    for iid, R, X0 in poses:
        t1 = time.time()
        png = os.path.join(tmp, iid + ".png")
        render_photo(bpy, sc, co, R, X0, png)
        ideal = cv2.imread(png, cv2.IMREAD_COLOR)
        photo = distort_image(ideal, cam, m)
        cv2.imwrite(os.path.join(out, "images", iid + ".jpg"), photo, [cv2.IMWRITE_JPEG_QUALITY, a.quality])
        if not a.keep_png:
            os.remove(png)
        n_vis = 0
        for pid, t in tg.items():
            uv = visible(t["XYZ"], t["normal"], R, X0, cam)
            if uv is None:
                continue
            n_vis += 1
            approx.append((iid, pid, uv + rng.normal(0.0, APPROX_NOISE_PX, 2)))
        print(f"[{time.strftime('%H:%M:%S')}] {iid}: rendered in {time.time() - t1:.1f} s, {n_vis} targets", flush=True)
    if not a.keep_png:
        os.rmdir(tmp)
    check = target_check(out, poses, tg, cam)
    print("target-centre check:", json.dumps(check))
    Vm, Fm, dec_max, dec_p95 = reference_mesh(a.step)
    meta = {"generator": "blend_samples/generate_sample.py", "blender_version": bpy.app.version_string,
            "render": {"engine": "CYCLES", "device": "CPU", "samples": a.samples, "denoise": denoise,
                       "overscan_px": m, "jpeg_quality": a.quality, "seed": SEED, "view_transform": "Standard"},
            "approx_noise_px": APPROX_NOISE_PX, "control_sigma_m": CONTROL_SIGMA,
            "slab": SLAB, "target_disc_diameter_m": TARGET_DISC_D, "target_offset_m": TARGET_OFFSET,
            "reference_mesh": {"file": "reference_mesh.ply", "frame": "local (world = local + origin)",
                               "faces": int(len(Fm)),
                               "decimation_error_max_m": dec_max, "decimation_error_p95_m": dec_p95,
                               "relief_step_m": a.step}}
    write_outputs(out, cam, poses, tg, approx, check, meta, Vm, Fm)
    size = sum(os.path.getsize(os.path.join(dp, f)) for dp, _, fs in os.walk(out) for f in fs)
    print(f"wrote {out}: {len(poses)} photos, {len(approx)} approximate measurements, {size / 1e6:.2f} MB, "
          f"{time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
