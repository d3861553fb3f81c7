"""The textured cylinder of the development tests (tests/test_development.py,
tests/test_addon_development.py): a cylinder of radius 0.5 m and height 1 m (axis +Z through
``BASE``) with a smooth grey pattern and one dark mark, and photos of it rendered by exact
ray–cylinder intersection."""
from __future__ import annotations

import numpy as np

from engine.geometry.camera import Camera
from engine.geometry.collinearity import rays_from_pixels
from engine.synthetic.scenes import look_at

__all__ = ["R_CYL", "HEIGHT", "BASE", "MARK", "MARK_R", "texture", "render", "outside_photos"]

R_CYL, HEIGHT = 0.5, 1.0
BASE = np.array([10.0, 20.0, 100.0])
MARK = (np.radians(75.0), 0.62)  # (θ, t) of a dark disc of radius 3 cm on the texture
MARK_R = 0.03


def texture(theta, t):
    """Grey values in [0, 255]: a smooth pattern and the dark mark."""
    g = 150 + 60 * np.sin(6 * theta) * np.cos(9 * t)
    ds = R_CYL * ((theta - MARK[0] + np.pi) % (2 * np.pi) - np.pi)
    g = np.where(np.hypot(ds, t - MARK[1]) < MARK_R, 10.0, g)
    return np.clip(g, 0, 255)


def render(cam, R, X0, inside=False):
    """Photo (H, W, 3) uint8 of the textured cylinder (axis +Z through BASE, t from BASE), seen
    from outside or (``inside``) from a camera within it."""
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = rays_from_pixels(cam, R, np.column_stack([u.ravel(), v.ravel()]))
    o = X0 - BASE
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - R_CYL ** 2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        lam = (-b + (1 if inside else -1) * np.sqrt(disc)) / (2 * a)
    P = o + lam[:, None] * d
    hit = (disc > 0) & (lam > 0) & (P[:, 2] >= 0) & (P[:, 2] <= HEIGHT)
    g = np.where(hit, texture(np.arctan2(P[:, 1], P[:, 0]), P[:, 2]), 0.0)
    img = np.round(g).astype(np.uint8).reshape(cam.height, cam.width)
    return np.repeat(img[..., None], 3, axis=2)




def outside_photos(n: int = 6):
    """``[(id, camera, R world_from_photo, X0, image (H, W, 3) uint8)]``: ``n`` photos on a ring
    of radius 1.8 m around the cylinder at mid height, looking at its axis."""
    cam = Camera("c", 480, 400, f=520.0, cx=240.0, cy=200.0)
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.2
        X0 = BASE + np.array([1.8 * np.cos(a), 1.8 * np.sin(a), 0.5])
        R = look_at(X0, BASE + [0, 0, 0.5])
        out.append((f"V{k}", cam, R, X0, render(cam, R, X0)))
    return out
