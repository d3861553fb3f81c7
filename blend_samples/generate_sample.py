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

The geometry and the truth (slab, targets, cameras) are :mod:`engine.synthetic.relief_sample`,
so that the main job measures its mesh against exactly the rendered surface; this script adds
the Blender scene, the rendering and the output files.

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

from engine.geometry.blender_frame import blender_matrix_world
from engine.geometry.camera import Camera
from engine.geometry.rotation import opk_from_matrix
from engine.synthetic.relief_sample import (
    CAMERA, ORIGIN, SEED, SLAB, TARGET_DISC_D, TARGET_OFFSET, TARGET_SQUARE, camera_poses, slab_mesh,
    slab_triangles, target_radius_range, targets, visible,
)

HERE = os.path.dirname(os.path.abspath(__file__))

PROJECTION = "WGS84 UTM 32N"
APPROX_NOISE_PX = 2.0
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


def _link(nt, *pairs):
    """Link each (output socket, input socket) pair in the node tree ``nt``."""
    for a, b in pairs:
        nt.links.new(a, b)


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
    _link(
        nt,
        (geo.outputs["Normal"], dot.inputs[0]),
        (dot.outputs["Value"], mr.inputs["Value"]),
        (color_socket, mul.inputs["A"]),
        (mr.outputs["Result"], mul.inputs["B"]),
        (mul.outputs["Result"], em.inputs["Color"]),
        (em.outputs["Emission"], out.inputs["Surface"]),
    )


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
    _link(
        nt,
        (tc.outputs["Object"], noise.inputs["Vector"]),
        (tc.outputs["Object"], vor.inputs["Vector"]),
        (noise.outputs["Fac"], ramp.inputs["Fac"]),
        (vor.outputs["Distance"], ramp2.inputs["Fac"]),
        (ramp.outputs["Color"], mix.inputs["A"]),
        (ramp2.outputs["Color"], mix.inputs["B"]),
    )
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
    _link(
        nt,
        (tc.outputs["Object"], vor.inputs["Vector"]),
        (tc.outputs["Object"], noise.inputs["Vector"]),
        (vor.outputs["Distance"], mix.inputs["A"]),
        (noise.outputs["Fac"], mix.inputs["B"]),
        (mix.outputs["Result"], ramp.inputs["Fac"]),
    )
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
    from engine.synthetic.mesh_distance import point_mesh_distance
    V, F = slab_triangles(step)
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
