"""The embedded relief sample's geometry and truth (``blend_samples/relief_sample/``).

A carved relief slab (a tombstone: 1.00 × 1.40 × 0.15 m, raised frame, a rosette, an
inscription tablet with carved pseudo-letters and a garland, relief 3 cm), 15 circular
signalised targets on its frame, sides and the ground, and the 16 convergent truth cameras —
everything of ``blend_samples/generate_sample.py`` that needs no Blender: the generator renders
the photos of exactly this geometry, and ``blend_samples/pipeline.py`` measures the
reconstructed mesh against it.

Frame: local, ``world = local + ORIGIN``; the slab face is the plane ``y = 0`` facing −Y with
the relief towards −Y, x right, z up (metres).
"""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Camera
from ..geometry.collinearity import project_with_depth
from .scenes import look_at

#: world = local + ORIGIN (a UTM-like survey frame, so that float32 pitfalls show)
ORIGIN = np.array([468215.000, 5552350.000, 245.000])
SEED = 20261213
W, H = 1600, 1200
#: truth camera (pixels of the full photo): mild barrel distortion, off-centre principal point
CAMERA = Camera("relief_cam", W, H, f=1450.0, cx=803.4, cy=596.1, k1=-0.03, k2=0.008, k3=0.0,
                p1=2.0e-4, p2=-1.5e-4, b1=0.0, b2=0.0, pixel_size_mm=0.0045)
SLAB = dict(width=1.00, height=1.40, thickness=0.15, frame=0.09, relief=0.03)
TARGET_DISC_D = 0.030
TARGET_SQUARE = 0.080
TARGET_OFFSET = 0.0008      # disc above the surface (m); the target coordinate is the disc centre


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


def slab_triangles(step=0.0025):
    """The slab of :func:`slab_mesh` as triangles only: ``V (N, 3)``, ``F (M, 3)`` (local frame).

    The relief face as it is, each side quad split in two; the flat back (the last polygon of
    :func:`slab_mesh`) is left out: it is never seen and never measured against.
    """
    V, F_face, polys, _ = slab_mesh(step)
    tris = [F_face] + [np.array([[q[0], q[1], q[2]], [q[0], q[2], q[3]]]) for q in polys[:-1]]
    return V, np.vstack(tris)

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
