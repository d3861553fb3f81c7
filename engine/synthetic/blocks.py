"""Synthetic blocks with known truth for the bundle-adjustment tests (fixed seeds)."""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Camera
from ..geometry.collinearity import project_with_depth
from ..geometry.rotation import matrix_from_opk, opk_from_matrix
from ..project import Distance, Image, ObjectPoint, Observation, Project


def aerial_block(seed=0, strips=3, per_strip=5, n_tie=120, n_gcp=8, noise_px=0.5, gnss_sigma=None,
                 camera_kw=None, eo_noise=(2.0, 0.01), lever=None):
    """A vertical aerial block over undulating terrain, 60 % / 30 % overlap (GSD ~10 cm)."""
    rng = np.random.default_rng(seed)
    cam = Camera("dmc", 6000, 4000, f=8000.0, cx=3002.5, cy=1997.0, **(camera_kw or {}))
    H = 800.0  # flying height above ground
    base, strip_sep = 0.4 * 600.0, 0.7 * 400.0  # footprint 600 m × 400 m at 0.1 m GSD
    truth_eo = {}
    p = Project()
    p.cameras[cam.id] = cam
    for s in range(strips):
        for k in range(per_strip):
            iid = f"S{s}_{k:02d}"
            X0 = np.array([468000.0 + k * base, 5552000.0 + s * strip_sep, 300.0 + H]) + rng.normal(0, [3, 3, 2])
            opk = rng.normal(0, np.radians(1.5), 3)
            if s % 2:
                opk[2] += np.pi  # alternate flight direction
            truth_eo[iid] = (X0, opk)
            Xa, oa = X0 + rng.normal(0, eo_noise[0], 3), opk + rng.normal(0, eo_noise[1], 3)
            img = Image(iid, cam.id, f"{iid}.tif", Xa, oa)
            if gnss_sigma is not None:
                R = matrix_from_opk(*opk)
                g = X0 + (R @ lever if lever is not None else 0) + rng.normal(0, gnss_sigma, 3)
                img.X0, img.sigma_X0 = g, np.full(3, gnss_sigma)
            p.images[iid] = img
    xmin, xmax = 468000.0 - 200, 468000.0 + (per_strip - 1) * base + 200
    ymin, ymax = 5552000.0 - 120, 5552000.0 + (strips - 1) * strip_sep + 120
    n = n_tie + n_gcp
    XY = np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])
    Z = 300 + 20 * np.sin((XY[:, 0] - xmin) / 150) + 10 * np.cos((XY[:, 1] - ymin) / 90)
    pts = np.column_stack([XY, Z])
    truth_pts = {}
    for j in range(n):
        pid = f"G{j:02d}" if j < n_gcp else f"T{j:03d}"
        truth_pts[pid] = pts[j]
        if j < n_gcp:
            p.points[pid] = ObjectPoint(pid, pts[j].copy(), np.array([0.02, 0.02, 0.03]), "control")
    for iid, (X0, opk) in truth_eo.items():
        R = matrix_from_opk(*opk)
        xy, dz = project_with_depth(pts, R, X0, cam.f)
        uv = cam.photo_to_pixel_distorted(xy)
        inside = (dz < 0) & (uv[:, 0] > 10) & (uv[:, 0] < cam.width - 10) & (uv[:, 1] > 10) & (uv[:, 1] < cam.height - 10)
        for j in np.where(inside)[0]:
            pid = f"G{j:02d}" if j < n_gcp else f"T{j:03d}"
            p.observations.append(Observation(iid, pid, uv[j] + rng.normal(0, noise_px, 2), np.array([noise_px, noise_px])))
    return p, truth_eo, truth_pts


def close_range(seed=1, n_img=10, n_pts=80, noise_px=0.3, camera_kw=None, scale_bar=True):
    """A convergent ring of photos around a 3D object (~2 m), with a scale bar and no control."""
    rng = np.random.default_rng(seed)
    cam = Camera("nikon", 6000, 4000, f=5000.0, cx=2995.0, cy=2004.0, **(camera_kw or {}))
    p = Project()
    p.cameras[cam.id] = cam
    pts = rng.uniform(-1, 1, (n_pts, 3)) * [1.0, 1.0, 0.5]
    truth_eo = {}
    for i in range(n_img):
        a = 2 * np.pi * i / n_img
        C = np.array([4.0 * np.cos(a), 4.0 * np.sin(a), 1.0 + 0.8 * np.sin(3 * a)])
        fwd = -C / np.linalg.norm(C)
        z = -fwd
        x = np.cross([0, 0, 1.0], z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z]) @ matrix_from_opk(0, 0, rng.choice([0, np.pi / 2, -np.pi / 2]))
        opk = np.array(opk_from_matrix(R))
        truth_eo[f"I{i:02d}"] = (C, opk)
        p.images[f"I{i:02d}"] = Image(f"I{i:02d}", cam.id, "", C + rng.normal(0, 0.05, 3), opk + rng.normal(0, 0.01, 3))
    truth_pts = {f"P{j:03d}": pts[j] for j in range(n_pts)}
    for iid, (C, opk) in truth_eo.items():
        R = matrix_from_opk(*opk)
        xy, dz = project_with_depth(pts, R, C, cam.f)
        uv = cam.photo_to_pixel_distorted(xy)
        for j in np.where(dz < 0)[0]:
            p.observations.append(Observation(iid, f"P{j:03d}", uv[j] + rng.normal(0, noise_px, 2), np.array([noise_px] * 2)))
    for pid, X in truth_pts.items():
        p.points[pid] = ObjectPoint(pid, X + rng.normal(0, 0.01, 3), None, "tie")
    if scale_bar:
        d = float(np.linalg.norm(pts[0] - pts[1]))
        p.distances.append(Distance("P000", "P001", d + rng.normal(0, 1e-4), 1e-4))
    return p, truth_eo, truth_pts
