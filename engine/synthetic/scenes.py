"""Synthetic ground truth: a textured height surface and exact photos of it.

Used by the tests of dense matching, meshing, texturing and orthophotos (and by the embedded
sample's checks): a surface with known geometry and a rich, deterministic texture is
photographed by pinhole cameras with the engine's camera model (Brown distortion included), so
every reconstructed point, depth, texel and ortho pixel has an exact reference.

The surface is a height field over a plane in any orientation — terrain (plane = XY, normal up),
a facade or a relief slab (vertical plane)::

    P(a, b) = origin + a·e1 + b·e2 + h(a, b)·n,    n = e1 × e2,   a ∈ [a0, a1], b ∈ [b0, b1]

Rendering casts the ray of every pixel centre (seed lines 9-33, image → object, here against a
height field instead of a plane) and finds its *first* intersection by marching along the ray
between the planes h = h_max and h = h_min and refining by bisection, so self-occlusion of
steep relief is exact at the marching step.  No photogrammetric code depends on this module.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import ndimage

from ..geometry.camera import Camera
from ..geometry.collinearity import rays_from_pixels
from ..project import Image, Project

__all__ = ["HeightSurface", "noise_texture", "relief_surface", "terrain_surface", "look_at",
           "render", "RenderResult", "synthetic_project"]


def look_at(X0, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``world_from_photo`` rotation of a camera at ``X0`` looking at ``target``.

    Photo frame: x right, y up, the camera looks along −z (docs/conventions.md).  ``up`` is the
    world direction that appears upwards in the photo; if it is parallel to the viewing
    direction (a nadir photo with up = Z), world +Y is used instead.
    """
    X0 = np.asarray(X0, float)
    z = X0 - np.asarray(target, float)
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def noise_texture(seed: int, extent, octaves=((8, 0.45), (32, 0.3), (128, 0.25))) -> Callable:
    """A deterministic RGB texture ``c(a, b) → (N, 3)`` in [0, 1] over ``extent = (a0, a1, b0, b1)``.

    Sum of bicubically interpolated random grids (value noise) with ``(cells, weight)`` octaves,
    independent per channel, contrast-stretched: rich in texture at all scales, which is what
    area-based matching needs.
    """
    rng = np.random.default_rng(seed)
    a0, a1, b0, b1 = (float(v) for v in extent)
    grids = [(n, w, rng.random((3, n + 3, n + 3))) for n, w in octaves]

    def colour(a, b):
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        sa = (a - a0) / (a1 - a0)
        sb = (b - b0) / (b1 - b0)
        out = np.zeros(a.shape + (3,))
        for n, w, g in grids:
            coords = np.stack([sb.ravel() * n + 1.0, sa.ravel() * n + 1.0])
            for ch in range(3):
                out[..., ch] += w * ndimage.map_coordinates(g[ch], coords, order=3, mode="nearest").reshape(a.shape)
        return np.clip(0.5 + 2.2 * (out - 0.5), 0.0, 1.0)

    return colour


@dataclass
class HeightSurface:
    """A height field over a plane frame; see the module docstring.

    ``height(a, b)`` and ``texture(a, b)`` take arrays of equal shape; ``h_range`` must bound
    the heights (it limits the ray march).
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    extent: tuple
    height: Callable
    texture: Callable
    h_range: tuple
    background: tuple = (0.5, 0.5, 0.5)

    def __post_init__(self):
        self.origin = np.asarray(self.origin, float)
        self.e1 = np.asarray(self.e1, float) / np.linalg.norm(self.e1)
        e2 = np.asarray(self.e2, float)
        e2 = e2 - self.e1 * (e2 @ self.e1)
        self.e2 = e2 / np.linalg.norm(e2)

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)

    def point(self, a, b) -> np.ndarray:
        """Object coordinates ``(..., 3)`` of the surface at plane coordinates ``a, b``."""
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        h = self.height(a, b)
        return (self.origin + a[..., None] * self.e1 + b[..., None] * self.e2 + h[..., None] * self.normal)

    def local(self, X) -> np.ndarray:
        """Plane coordinates ``(N, 3)`` = (a, b, c) of object points ``(N, 3)``."""
        d = np.asarray(X, float) - self.origin
        return np.stack([d @ self.e1, d @ self.e2, d @ self.normal], axis=-1)

    def distance(self, X) -> np.ndarray:
        """Signed distance along the normal from the surface, ``c − h(a, b)`` ``(N,)``."""
        abc = self.local(X)
        return abc[:, 2] - self.height(abc[:, 0], abc[:, 1])

    def inside(self, a, b) -> np.ndarray:
        a0, a1, b0, b1 = self.extent
        return (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)

    def grid(self, step: float):
        """Regular grid of the height field: ``(a, b, h)`` 2-D arrays (rows along b, cols along a)."""
        a0, a1, b0, b1 = self.extent
        a = np.arange(a0, a1 + step * 0.5, step)
        b = np.arange(b0, b1 + step * 0.5, step)
        A, B = np.meshgrid(a, b)
        return A, B, self.height(A, B)

    def mesh(self, step: float):
        """Triangle mesh of the surface: vertices ``(V, 3)`` and faces ``(F, 3)`` (outward = +n)."""
        A, B, _ = self.grid(step)
        V = self.point(A, B).reshape(-1, 3)
        nr, nc = A.shape
        idx = np.arange(nr * nc).reshape(nr, nc)
        q00, q01, q10, q11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        F = np.concatenate([np.stack([q00, q01, q11], -1).reshape(-1, 3),
                            np.stack([q00, q11, q10], -1).reshape(-1, 3)])
        return V, F


def relief_surface(seed: int = 7, width: float = 1.0, height: float = 1.4, relief: float = 0.04,
                   origin=(0.0, 0.0, 0.0)) -> HeightSurface:
    """A carved slab in the vertical XZ plane (a tombstone / facade), relief towards −Y.

    ``e1`` = +X (width), ``e2`` = +Z (height), normal = e1 × e2 = −Y: cameras stand at −Y.
    Relief: smooth bumps and grooves up to ``relief`` metres.
    """
    rng = np.random.default_rng(seed)
    n = 12
    ca = rng.uniform(0.1, 0.9, n) * width
    cb = rng.uniform(0.1, 0.9, n) * height
    s = rng.uniform(0.04, 0.12, n) * width
    amp = rng.uniform(-1.0, 1.0, n) * relief

    def h(a, b):
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        out = 0.25 * relief * np.sin(2 * np.pi * a / width * 3) * np.cos(2 * np.pi * b / height * 2)
        for i in range(n):
            out = out + amp[i] * np.exp(-((a - ca[i]) ** 2 + (b - cb[i]) ** 2) / (2 * s[i] ** 2))
        return out

    extent = (0.0, width, 0.0, height)
    A, B = np.meshgrid(np.linspace(0, width, 401), np.linspace(0, height, 401))
    hs = h(A, B)
    margin = max(0.1 * relief, 1e-4 * max(width, height))  # > 0 also for a flat slab
    return HeightSurface(origin=origin, e1=(1, 0, 0), e2=(0, 0, 1), extent=extent, height=h,
                         texture=noise_texture(seed + 1, extent),
                         h_range=(float(hs.min()) - margin, float(hs.max()) + margin))


def terrain_surface(seed: int = 3, size: float = 400.0, relief: float = 20.0, origin=(0.0, 0.0, 100.0)) -> HeightSurface:
    """Rolling terrain over the XY plane (normal +Z) of ``size`` × ``size`` metres."""
    rng = np.random.default_rng(seed)
    k = rng.uniform(1.0, 3.0, (4, 2)) * 2 * np.pi / size
    ph = rng.uniform(0, 2 * np.pi, 4)
    w = rng.uniform(0.3, 1.0, 4)
    w = w / w.sum() * relief

    def h(a, b):
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        out = np.zeros(np.broadcast(a, b).shape)
        for i in range(4):
            out = out + w[i] * np.sin(k[i, 0] * a + k[i, 1] * b + ph[i])
        return out

    extent = (0.0, size, 0.0, size)
    return HeightSurface(origin=origin, e1=(1, 0, 0), e2=(0, 1, 0), extent=extent, height=h,
                         texture=noise_texture(seed + 1, extent), h_range=(-relief, relief))


@dataclass
class RenderResult:
    """A rendered photo: ``image`` (H, W, 3) uint8, ``xyz`` (H, W, 3) object point per pixel
    centre (NaN where the ray misses the surface), ``depth`` (H, W) distance along the
    viewing axis (NaN on misses)."""

    image: np.ndarray
    xyz: np.ndarray = field(repr=False)
    depth: np.ndarray = field(repr=False)


def _first_hit(surface: HeightSurface, X0, d, steps: int, iters: int = 30):
    """Ray parameters ``t`` (N,) of the first hit of rays ``X0 + t·d`` (NaN on misses)."""
    o = surface.local(X0[None])[0]
    n = surface.normal
    da, db, dc = d @ surface.e1, d @ surface.e2, d @ n
    hmin, hmax = surface.h_range
    with np.errstate(divide="ignore", invalid="ignore"):
        t_in = np.maximum((hmax - o[2]) / dc, 0.0)
        t_out = (hmin - o[2]) / dc
    valid = (dc < 0) & (t_out > t_in)
    t = np.full(d.shape[0], np.nan)
    if not valid.any():
        return t
    idx = np.nonzero(valid)[0]
    ti, to = t_in[idx], t_out[idx]
    da, db, dc = da[idx], db[idx], dc[idx]

    def g(tt):
        return o[2] + tt * dc - surface.height(o[0] + tt * da, o[1] + tt * db)

    s = np.linspace(0.0, 1.0, steps + 1)
    lo = ti.copy()
    hi = to.copy()
    found = np.zeros(idx.size, bool)
    active = np.arange(idx.size)
    for k in range(1, steps + 1):
        tk = ti[active] + s[k] * (to[active] - ti[active])
        gk = o[2] + tk * dc[active] - surface.height(o[0] + tk * da[active], o[1] + tk * db[active])
        hit = gk <= 0
        hi[active[hit]] = tk[hit]
        found[active[hit]] = True
        lo[active[~hit]] = tk[~hit]
        active = active[~hit]
        if active.size == 0:
            break
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        gm = g(mid)
        above = gm > 0
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    tt = 0.5 * (lo + hi)
    a = o[0] + tt * da
    b = o[1] + tt * db
    ok = found & surface.inside(a, b)
    t[idx[ok]] = tt[ok]
    return t


def render(surface: HeightSurface, camera: Camera, R, X0, supersample: int = 2, steps: int = 32,
           chunk: int = 200_000) -> RenderResult:
    """Render the photo of ``surface`` seen by ``camera`` at ``(R = world_from_photo, X0)``.

    Pixel colour = mean of ``supersample²`` sub-pixel rays (box filter); lens distortion of
    ``camera`` is applied exactly (the ray of a measured pixel is that of its undistorted
    normalised coordinates).  ``xyz``/``depth`` refer to the pixel centres.
    """
    R = np.asarray(R, float)
    X0 = np.asarray(X0, float)
    W, H = int(camera.width), int(camera.height)
    ss = max(int(supersample), 1)

    def trace(u, v):
        uv = np.stack([u.ravel(), v.ravel()], axis=-1)
        rgb = np.empty((uv.shape[0], 3))
        xyz = np.full((uv.shape[0], 3), np.nan)
        for s in range(0, uv.shape[0], chunk):
            d = rays_from_pixels(camera, R, uv[s:s + chunk])
            t = _first_hit(surface, X0, d, steps)
            hit = ~np.isnan(t)
            P = X0 + t[:, None] * d
            abc = surface.local(P[hit])
            c = np.empty((len(d), 3))
            c[:] = surface.background
            c[hit] = surface.texture(abc[:, 0], abc[:, 1])
            rgb[s:s + chunk] = c
            xyz[s:s + chunk] = P
        return rgb, xyz

    offs = (np.arange(ss) + 0.5) / ss
    acc = np.zeros((H, W, 3))
    for oy in offs:
        for ox in offs:
            v, u = np.mgrid[0:H, 0:W].astype(float)
            rgb, _ = trace(u + ox, v + oy)
            acc += rgb.reshape(H, W, 3)
    acc /= ss * ss
    v, u = np.mgrid[0:H, 0:W].astype(float)
    _, xyz = trace(u + 0.5, v + 0.5)
    xyz = xyz.reshape(H, W, 3)
    depth = -((xyz - X0) @ R[:, 2])
    img = np.clip(np.round(acc * 255.0), 0, 255).astype(np.uint8)
    return RenderResult(image=img, xyz=xyz, depth=depth)


def synthetic_project(camera: Camera, poses, ids=None) -> Project:
    """A :class:`Project` with one oriented image per ``(R, X0)`` pose (ids ``S00``, ``S01``, …)."""
    from ..geometry.rotation import opk_from_matrix

    ids = ids or [f"S{i:02d}" for i in range(len(poses))]
    images = {}
    for iid, (R, X0) in zip(ids, poses):
        images[iid] = Image(id=iid, camera=camera.id, file=f"{iid}.png", X0=np.asarray(X0, float),
                            opk=np.array(opk_from_matrix(np.asarray(R, float))))
    return Project(cameras={camera.id: camera}, images=images, points={}, observations=[])
