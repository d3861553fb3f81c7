"""The synthetic relief scene of the surface tests (tests/test_addon_surface.py,
tests/test_workflows_surface.py): :func:`engine.synthetic.scenes.relief_surface` (a 1.0 × 1.4 m slab with
±4 cm relief and a rich noise texture) at UTM-sized coordinates, photographed exactly by 4
cameras 320 × 240 px from 2.2 m (GSD ≈ 7 mm), with 30 surface points observed in the photos.
"""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Camera
from ..geometry.collinearity import project_pixels
from ..project import ObjectPoint, Observation
from .scenes import look_at, relief_surface, render, synthetic_project

__all__ = ["ORIGIN", "CAM", "relief_scene"]

ORIGIN = np.array([468200.0, 5552300.0, 240.0])
CAM = Camera("C", 320, 240, 310.0, 161.0, 119.0)


def relief_scene(noise_px: float = 0.0, control: bool = False, seed: int = 0):
    """``(project, photos {image id: (240, 320, 3) uint8}, surface)``.

    The points are 30 random surface points; with ``control`` 8 are control points (σ 1 mm)
    and 2 check points, else all are tie points with their true coordinates (an SfM's sparse
    cloud).  Observations: the exact projections plus N(0, ``noise_px``) (σ ``noise_px`` when > 0).
    """
    surf = relief_surface(origin=ORIGIN)
    target = ORIGIN + [0.5, 0.0, 0.7]
    poses = []
    for k, x in enumerate(np.linspace(-0.25, 1.25, 4)):
        X0 = ORIGIN + [x, -2.2, 0.7 + 0.15 * (-1) ** k]
        poses.append((look_at(X0, target, up=(0, 0, 1)), X0))
    proj = synthetic_project(CAM, poses)
    rng = np.random.default_rng(seed)
    P = surf.point(rng.uniform(0.05, 0.95, 30), rng.uniform(0.05, 1.35, 30))
    for k, X in enumerate(P):
        role = ("control" if k < 8 else "check" if k < 10 else "tie") if control else "tie"
        proj.points[f"P{k}"] = ObjectPoint(f"P{k}", X, None if role == "tie" else np.full(3, 0.001), role)
    sigma = np.array([noise_px, noise_px]) if noise_px > 0 else None
    for iid, im in proj.images.items():
        uv = project_pixels(CAM, im.R(), im.X0, P)
        if noise_px > 0:
            uv = uv + rng.normal(0.0, noise_px, (len(P), 2))
        for k in range(len(P)):
            if CAM.in_frame(uv[k:k + 1])[0]:
                proj.observations.append(Observation(iid, f"P{k}", uv[k], sigma))
    photos = {iid: render(surf, CAM, R, X0, supersample=1).image for iid, (R, X0) in zip(proj.images, poses)}
    return proj, photos, surf
