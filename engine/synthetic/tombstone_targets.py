"""The embedded tombstone sample's geometry and truth (``blend_samples/tombstone_targets/``).

A standing tombstone (slab 0.80 × 1.20 × 0.15 m on a 1.20 × 0.50 × 0.30 m base) carries
signalised targets; six convergent photos are taken from 1.8-2.2 m with a 4000 × 3000 px
camera with mild lens distortion.  Coordinates are in a 7-digit survey grid (UTM-like
E/N/height) so that float32 pitfalls show.  Image measurements get Gaussian noise
σ = 0.25 px (fixed seed).  ``blend_samples/make_sample_project.py`` writes :func:`build`'s
project and truth as the sample folder.
"""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Camera
from ..geometry.collinearity import project_with_depth
from ..geometry.rotation import matrix_from_opk, opk_from_matrix
from ..project import Image, ObjectPoint, Observation, Project
from .scenes import look_at

ORIGIN = np.array([468215.000, 5552350.000, 245.000])  # local survey origin (E, N, H)
NOISE_PX = 0.25
SEED = 20261213
CAMERA = Camera("canon_r5_35mm", 4000, 3000, f=3400.0, cx=2010.5, cy=1493.0,
                k1=-0.08, k2=0.05, k3=0.0, p1=2e-4, p2=-1e-4, b1=0.0, b2=0.0, pixel_size_mm=0.0064)


def targets() -> dict:
    """Target id → (local XYZ, role).  Slab front face is the plane Y = 0 (facing −Y)."""
    t = {}
    # front face of the slab: 4 columns × 4 rows, x ∈ [-0.35, 0.35], z ∈ [0.40, 1.45]
    k = 1
    for z in (0.42, 0.76, 1.10, 1.44):
        for x in (-0.34, -0.11, 0.12, 0.35):
            t[f"F{k:02d}"] = np.array([x, 0.0, z])
            k += 1
    # base top (in front of the slab) and base front face
    for i, x in enumerate((-0.55, -0.18, 0.20, 0.56), 1):
        t[f"B{i}"] = np.array([x, -0.22, 0.30])
    for i, x in enumerate((-0.50, 0.02, 0.52), 1):
        t[f"S{i}"] = np.array([x, -0.25, 0.12])
    # top edge of the slab (slightly set back) and ground markers
    t["T1"] = np.array([-0.30, 0.07, 1.50])
    t["T2"] = np.array([0.30, 0.07, 1.50])
    t["G1"] = np.array([-0.85, -0.60, 0.0])
    t["G2"] = np.array([0.85, -0.60, 0.0])
    control = {"F01", "F04", "F13", "F16", "B1", "B4", "S2", "G1", "G2", "T1"}
    return {k: (v, "control" if k in control else "check") for k, v in t.items()}


def cameras_truth() -> list:
    """Six convergent stations on an arc in front of the stone."""
    out = []
    aim = np.array([0.0, 0.0, 0.75])
    for i, (az, dist, h) in enumerate([(-40, 2.0, 1.1), (-20, 1.9, 1.5), (0, 1.8, 0.9),
                                       (0, 2.2, 1.8), (20, 1.9, 1.4), (40, 2.0, 1.0)], 1):
        a = np.radians(az)
        C = np.array([dist * np.sin(a), -dist * np.cos(a), h])
        R = look_at(C, aim + [0.05 * np.sin(3 * a), 0.0, 0.0])
        if i == 4:  # one photo rotated by 90° (portrait), as photographers do
            R = R @ matrix_from_opk(0.0, 0.0, np.pi / 2)
        out.append((f"IMG_{i:04d}", C, R))
    return out


def build() -> tuple[Project, dict]:
    rng = np.random.default_rng(SEED)
    tg = targets()
    proj = Project()
    proj.cameras[CAMERA.id] = CAMERA
    for pid, (xyz, role) in tg.items():
        sig = np.array([0.001, 0.001, 0.001]) if role == "control" else None
        proj.points[pid] = ObjectPoint(pid, ORIGIN + xyz, sig, role)
    truth = {"origin": ORIGIN.tolist(), "noise_px": NOISE_PX, "camera": CAMERA.to_dict(), "images": {}, "points": {}}
    normals = {"F": np.array([0, -1.0, 0]), "B": np.array([0, 0, 1.0]), "S": np.array([0, -1.0, 0]),
               "T": np.array([0, 0, 1.0]), "G": np.array([0, 0, 1.0])}
    for iid, C, R in cameras_truth():
        Cw = ORIGIN + C
        proj.images[iid] = Image(iid, CAMERA.id, f"{iid}.JPG")  # EO unknown: found by resection
        truth["images"][iid] = {"X0": Cw.tolist(), "opk_deg": np.degrees(opk_from_matrix(R)).tolist()}
        for pid, (xyz, role) in tg.items():
            n = normals[pid[0]]
            view = C - xyz
            if n @ view / np.linalg.norm(view) < 0.25:  # target seen too obliquely / from behind
                continue
            xy, dz = project_with_depth((ORIGIN + xyz)[None], R, Cw, CAMERA.f)
            if dz[0] >= 0:
                continue
            uv = CAMERA.photo_to_pixel_distorted(xy)[0]
            if not (20 <= uv[0] <= CAMERA.width - 20 and 20 <= uv[1] <= CAMERA.height - 20):
                continue
            uv_noisy = uv + rng.normal(0.0, NOISE_PX, 2)
            proj.observations.append(Observation(iid, pid, np.round(uv_noisy, 3), np.array([0.3, 0.3])))
    for pid, (xyz, role) in tg.items():
        truth["points"][pid] = {"XYZ": (ORIGIN + xyz).tolist(), "role": role}
    return proj, truth
