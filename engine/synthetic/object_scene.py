"""A small monument on a dark background, photographed unlit: the object scene of issue 15.

The acceptance scene of the surface chain on a free-standing object (tests/test_surface_object.py):
a "portico" about 0.40 m wide and 0.40 m high standing at the origin (Z up, base at Z = 0)::

    plinth   box      x ±0.20, y ±0.15, z 0.00–0.06
    core     box      x ±0.11, y ±0.07, z 0.06–0.30   (the cella behind the columns)
    columns  4 tubes  radius 0.022 at (±0.16, ±0.11), z 0.06–0.30
    slab     box      x ±0.19, y ±0.14, z 0.30–0.34   (the entablature)
    roof     frustum  x ±0.17, y ±0.12 at z 0.34 → x ±0.07, y ±0.03 at z 0.40 (flat top)

Geometry
    The true surface is the triangle mesh :attr:`ObjectScene.V`, :attr:`ObjectScene.F` itself
    (no approximation: the photos are rendered from it): one closed shell per box and frustum,
    open tubes for the columns (their ends lie on the plinth's top and the slab's bottom, which
    seal them).  Internal pieces (the plinth's top under the core and the columns, …) are
    coplanar subsets of other shells' faces, so :meth:`ObjectScene.distance` — the unsigned
    distance to the union of the shells (:func:`engine.synthetic.mesh_distance.point_mesh_distance`)
    — is the exact distance to the object's surface for every point outside the solid.  The
    faces are gridded to ``step`` (8 mm) so that the distance's nearest-vertex candidates are
    exact.  The extent (largest side of the bounding box) is 0.40 m.
Albedo
    A solid (3-D) value noise, independent per channel, every channel within
    ``[a_min, a_max]`` = [90, 230] (0–255) by construction (:class:`SolidNoise`).  The photos are
    *unlit*: a pixel is the mean of the albedo at its 2 × 2 sub-pixel hits (box filter), no
    shading, no noise on the object, so every pixel entirely on the object lies within
    ``[a_min, a_max]`` and only the mixed silhouette pixels are darker.
Background
    Dark grey: a smooth field of 5–15 grey levels (a dark, unevenly lit cloth) plus N(0, 1)
    noise per pixel and channel, different in every photo (seeded); never pure black.
Photos
    ``n_photos`` (16, or 24, …) pinhole photos ``width × height`` (640 × 480) from two rings at
    elevations 10° and 30° around the object, 1.1 m from its centre, the second ring turned by
    half an azimuth step; f = 750 px, no distortion (so straight edges rasterise exactly).
    Rasterised with z-buffer (:func:`engine.surface.texture.rasterize_triangles`, perspective-
    correct hit points) at ``supersample`` × the resolution.
Sparse points
    The project (:func:`engine.synthetic.scenes.synthetic_project`) holds ``n_points`` true
    surface points seen in at least 2 photos (z-buffer test) as tie points, with their exact
    projections as observations in every photo that sees them (an SfM's sparse cloud).

Measuring (:func:`object_metrics`): the share of mesh vertices within 1 % of the extent of the
true surface, components and floating components, open boundary edges, completeness, and the
darkest texel along the silhouettes against ``a_min`` (the rule is in :func:`object_metrics`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..geometry.camera import Camera
from ..geometry.collinearity import project_pixels
from ..project import ObjectPoint, Observation
from .mesh_distance import point_mesh_distance
from .scenes import look_at, synthetic_project

__all__ = ["A_MIN", "A_MAX", "EXTENT", "SolidNoise", "monument_mesh", "render_object", "ObjectScene",
           "object_scene", "object_metrics", "mesh_topology", "texture_metrics", "outside_hull", "background"]

#: darkest / brightest albedo of every channel [0–255]
A_MIN, A_MAX = 90, 230
#: range of the background's smooth grey field (plus pixel noise, :func:`background`)
BACKGROUND = (5.0, 15.0)
#: largest side of the object's bounding box [m]
EXTENT = 0.40
#: Z of the parts' boundaries [m]: plinth top, slab bottom, slab top (roof base), roof top
Z_PLINTH, Z_SLAB, Z_ROOF, Z_TOP = 0.06, 0.30, 0.34, 0.40
#: part names, index = :attr:`ObjectScene.part`
PARTS = ("plinth", "core", "column", "slab", "roof")


# =============================================================================== geometry
def _patch(P00, P10, P11, P01, nu: int, nv: int):
    """Bilinear grid of a planar quad: vertices ``((nu+1)(nv+1), 3)``, faces ``(2·nu·nv, 3)``.

    Faces wind like ``P00 → P10 → P11`` (normal ``(P10 − P00) × (P01 − P00)``).
    """
    P = [np.asarray(p, float) for p in (P00, P10, P11, P01)]
    S, T = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    S, T = S[..., None], T[..., None]
    V = (1 - S) * (1 - T) * P[0] + S * (1 - T) * P[1] + S * T * P[2] + (1 - S) * T * P[3]
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nv + 1, nu + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V.reshape(-1, 3), F


def _weld(parts):
    """One mesh of ``[(V, F), …]`` with coincident vertices merged (rounded to 1 nm)."""
    Vs, Fs, off = [], [], 0
    for V, F in parts:
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    V = np.concatenate(Vs)
    F = np.concatenate(Fs)
    _, first, inv = np.unique(np.round(V * 1e9).astype(np.int64), axis=0, return_index=True, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    F = inv[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    return V[first], F


def _frustum(a, b, z0: float, z1: float, step: float):
    """Closed frustum (a box when ``a == b``) centred on the Z axis: half sides ``a = (ax, ay)`` at
    ``z0``, ``b = (bx, by)`` at ``z1``; outward normals."""
    ax, ay = a
    bx, by = b
    nx, ny = (max(1, math.ceil(2 * s / step)) for s in a)
    hip = math.dist((ax, ay, z0), (bx, by, z1))
    nh = max(1, math.ceil(hip / step))
    lo = [(-ax, -ay, z0), (ax, -ay, z0), (ax, ay, z0), (-ax, ay, z0)]
    hi = [(-bx, -by, z1), (bx, -by, z1), (bx, by, z1), (-bx, by, z1)]
    faces = [
        _patch(lo[0], lo[3], lo[2], lo[1], ny, nx),   # bottom (−Z)
        _patch(hi[0], hi[1], hi[2], hi[3], nx, ny),   # top (+Z)
        _patch(lo[0], lo[1], hi[1], hi[0], nx, nh),   # −Y side
        _patch(lo[1], lo[2], hi[2], hi[1], ny, nh),   # +X side
        _patch(lo[2], lo[3], hi[3], hi[2], nx, nh),   # +Y side
        _patch(lo[3], lo[0], hi[0], hi[3], ny, nh),   # −X side
    ]
    return _weld(faces)


def _tube(cx: float, cy: float, r: float, z0: float, z1: float, step: float, min_segments: int = 64):
    """Open cylinder (no caps) of radius ``r`` about the vertical through ``(cx, cy)``, outward normals."""
    n = max(min_segments, math.ceil(2 * math.pi * r / step))
    m = max(1, math.ceil((z1 - z0) / step))
    th = np.linspace(0.0, 2 * np.pi, n + 1)[:-1]
    z = np.linspace(z0, z1, m + 1)
    T, Z = np.meshgrid(th, z)
    V = np.stack([cx + r * np.cos(T), cy + r * np.sin(T), Z], -1).reshape(-1, 3)
    idx = np.arange((m + 1) * n).reshape(m + 1, n)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F


def monument_mesh(step: float = 0.008):
    """The true surface of the monument (module docstring).

    Parameters
    ----------
    step : float
        Largest grid spacing of the faces [m] (the geometry does not depend on it).

    Returns
    -------
    V : (N, 3) float vertices [m]
    F : (M, 3) int64 faces, outward normals
    part : (M,) int64 index into :data:`PARTS` per face
    """
    pieces = [(0, _frustum((0.20, 0.15), (0.20, 0.15), 0.0, Z_PLINTH, step)),
              (1, _frustum((0.11, 0.07), (0.11, 0.07), Z_PLINTH, Z_SLAB, step))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            pieces.append((2, _tube(0.16 * sx, 0.11 * sy, 0.022, Z_PLINTH, Z_SLAB, step)))
    pieces.append((3, _frustum((0.19, 0.14), (0.19, 0.14), Z_SLAB, Z_ROOF, step)))
    pieces.append((4, _frustum((0.17, 0.12), (0.07, 0.03), Z_ROOF, Z_TOP, step)))
    Vs, Fs, P, off = [], [], [], 0
    for k, (V, F) in pieces:
        Vs.append(V)
        Fs.append(F + off)
        P.append(np.full(len(F), k))
        off += len(V)
    return np.concatenate(Vs), np.concatenate(Fs).astype(np.int64), np.concatenate(P).astype(np.int64)


# =============================================================================== albedo
class SolidNoise:
    """Solid RGB value noise ``albedo(X (N, 3)) → (N, 3)`` in ``[lo, hi]`` (0–255 floats).

    Sum of trilinearly interpolated random grids with cells of ``cells`` metres and weights
    ``weights`` over the box ``bbox = (min (3,), max (3,))`` (clamped outside it), per channel,
    contrast-stretched by 2 about 0.5 and clipped to [0, 1] before the mapping to ``[lo, hi]``.
    """

    def __init__(self, seed: int, bbox, lo: float = A_MIN, hi: float = A_MAX,
                 cells=(0.04, 0.012, 0.004), weights=(0.45, 0.3, 0.25)):
        rng = np.random.default_rng(seed)
        self.lo, self.hi = float(lo), float(hi)
        self.b0 = np.asarray(bbox[0], float)
        size = np.asarray(bbox[1], float) - self.b0
        self.octaves = []
        for c, w in zip(cells, weights):
            shape = tuple(int(math.ceil(s / c)) + 2 for s in size)
            self.octaves.append((float(c), float(w), rng.random((3,) + shape)))

    def __call__(self, X) -> np.ndarray:
        X = np.asarray(X, float).reshape(-1, 3)
        out = np.zeros((len(X), 3))
        for c, w, g in self.octaves:
            coords = ((X - self.b0) / c + 0.5).T
            for ch in range(3):
                out[:, ch] += w * ndimage.map_coordinates(g[ch], coords, order=1, mode="nearest")
        t = np.clip(0.5 + 2.0 * (out / sum(w for _, w, _ in self.octaves) - 0.5), 0.0, 1.0)
        return self.lo + (self.hi - self.lo) * t


# =============================================================================== renderer
def _zbuffer_hits(V, F, camera: Camera, R, X0, scale: int):
    """Nearest surface hit of every sub-pixel of a ``scale``× grid: ``(pix, X, depth)`` of the
    covered sub-pixels (flat index into ``(scale·H, scale·W)``), back faces culled."""
    from ..surface.texture import rasterize_triangles
    H, W = camera.height * scale, camera.width * scale
    uv = project_pixels(camera, R, X0, V) * scale
    d = -((V - X0) @ R[:, 2])
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    front = (np.einsum("ij,ij->i", n, X0 - V[F[:, 0]]) > 0) & (d[F] > 1e-6).all(axis=1)
    Ff = F[front]
    pix, fi, bary = rasterize_triangles(uv[Ff], (H, W))
    w = bary / d[Ff[fi]]
    depth = 1.0 / w.sum(axis=1)
    # nearest fragment per sub-pixel: one sort by pixel, then depth (depth / 2·max < 0.5 < 1)
    order = np.argsort(pix + depth / (2.0 * depth.max()))
    pix = pix[order]
    first = order[np.r_[True, pix[1:] != pix[:-1]]]
    pix, fi, w, depth = pix[np.r_[True, pix[1:] != pix[:-1]]], fi[first], w[first], depth[first]
    X = np.einsum("ij,ijk->ik", w, V[Ff[fi]]) * depth[:, None]
    return pix, X, depth


def background(H: int, W: int, seed: int, noise: float = 1.0) -> np.ndarray:
    """Dark background ``(H·W, 3)`` float grey levels: a smooth field within :data:`BACKGROUND`
    (bilinear over a random 4 × 3 grid: a dark cloth, unevenly lit) plus N(0, ``noise``) per
    pixel and channel (sensor noise)."""
    rng = np.random.default_rng(seed)
    lo, hi = BACKGROUND
    grid = lo + (hi - lo) * rng.random((3, 4))
    r, c = np.mgrid[0:H, 0:W]
    field_ = ndimage.map_coordinates(grid, [r.ravel() * 2.0 / max(H - 1, 1), c.ravel() * 3.0 / max(W - 1, 1)],
                                     order=1, mode="nearest")
    return field_[:, None] + rng.normal(0.0, noise, (H * W, 3))


def render_object(V, F, albedo, camera: Camera, R, X0, *, supersample: int = 2, seed: int = 0, points=None,
                  noise: float = 1.0):
    """Unlit photo of the mesh ``(V, F)`` with colour ``albedo(X)`` on the dark background.

    Parameters
    ----------
    V, F : the mesh (outward normals: back faces are culled)
    albedo : callable ``(N, 3) points → (N, 3)`` colours 0–255
    camera : Camera without distortion (``W × H``); R, X0: ``world_from_photo`` and centre
    supersample : int
        Sub-pixels per pixel side (box filter; 2 = 2 × 2).
    seed : int
        Seed of the background (:func:`background`).
    points : (P, 3) array, optional
        Points whose visibility is wanted (depth within 0.1 % + 0.5 mm of the z-buffer's).
    noise : float
        σ of the background's pixel noise [grey levels].

    Returns
    -------
    image : (H, W, 3) uint8
    alpha : (H, W) float, share of the pixel's sub-pixels on the object
    visible : (P,) bool (empty without ``points``)
    """
    R = np.asarray(R, float)
    X0 = np.asarray(X0, float)
    s = max(int(supersample), 1)
    H, W = int(camera.height), int(camera.width)
    pix, X, depth = _zbuffer_hits(V, F, camera, R, X0, s)
    r, c = np.divmod(pix, W * s)
    big = (r // s) * W + (c // s)
    col = albedo(X)
    acc = np.stack([np.bincount(big, col[:, k], minlength=H * W) for k in range(3)], -1)
    n = np.bincount(big, minlength=H * W).astype(float)
    bg = background(H, W, seed, noise)
    img = (acc + (s * s - n)[:, None] * bg) / (s * s)
    image = np.clip(np.round(img), 0, 255).astype(np.uint8).reshape(H, W, 3)
    visible = np.zeros(0, bool)
    if points is not None:
        P = np.asarray(points, float).reshape(-1, 3)
        zb = np.full(H * W * s * s, np.inf)
        zb[pix] = depth
        uv = project_pixels(camera, R, X0, P) * s
        dp = -((P - X0) @ R[:, 2])
        cc = np.floor(uv[:, 0]).astype(np.int64)
        rr = np.floor(uv[:, 1]).astype(np.int64)
        inside = (dp > 0) & (cc >= 0) & (cc < W * s) & (rr >= 0) & (rr < H * s)
        visible = np.zeros(len(P), bool)
        k = np.nonzero(inside)[0]
        zk = zb[rr[k] * W * s + cc[k]]
        visible[k] = np.isfinite(zk) & (dp[k] <= zk + 1e-3 * dp[k] + 5e-4)
    return image, (n / (s * s)).reshape(H, W), visible


# =============================================================================== the scene
@dataclass
class ObjectScene:
    """The photographed monument with its truth (:func:`object_scene`)."""

    camera: Camera
    project: object                  #: engine.project.Project: true orientations, sparse tie points
    photos: dict = field(repr=False)   #: {image id: (H, W, 3) uint8}
    alpha: dict = field(repr=False)    #: {image id: (H, W) float} object share of each pixel
    V: np.ndarray = field(repr=False)  #: (N, 3) true surface vertices [m]
    F: np.ndarray = field(repr=False)  #: (M, 3) true surface faces
    part: np.ndarray = field(repr=False)  #: (M,) index into PARTS
    albedo: SolidNoise = field(repr=False)
    samples: np.ndarray = field(repr=False)  #: (K, 3) random true surface points
    sample_part: np.ndarray = field(repr=False)  #: (K,) their part (index into PARTS)
    sample_views: np.ndarray = field(repr=False)  #: (K,) photos seeing each sample
    a_min: float = A_MIN
    a_max: float = A_MAX

    @property
    def bbox(self) -> np.ndarray:
        """``(2, 3)`` min and max corner of the object [m]."""
        return np.stack([self.V.min(axis=0), self.V.max(axis=0)])

    @property
    def extent(self) -> float:
        """Largest side of the bounding box [m]."""
        return float(np.max(self.bbox[1] - self.bbox[0]))

    def distance(self, points) -> np.ndarray:
        """Unsigned distance ``(N,)`` [m] of ``points (N, 3)`` to the true surface (exact outside the solid)."""
        return point_mesh_distance(points, self.V, self.F)

    def mask(self, image_id: str) -> np.ndarray:
        """True object mask ``(H, W)`` bool: pixels at least half on the object."""
        return self.alpha[image_id] >= 0.5

    def write(self, folder, masks: bool = False):
        """Write the photos as ``<folder>/<id>.png`` (with ``masks`` also the true masks as
        ``<id>.png.mask.png``, 255 = object, 0 = background); returns the project with
        ``path = folder`` and relative photo files."""
        import copy
        from PIL import Image as PILImage
        folder = os.fspath(folder)
        os.makedirs(folder, exist_ok=True)
        proj = copy.deepcopy(self.project)
        proj.path = folder
        for iid, im in proj.images.items():
            im.file = f"{iid}.png"
            PILImage.fromarray(self.photos[iid]).save(os.path.join(folder, im.file))
            if masks:
                PILImage.fromarray(self.mask(iid).astype(np.uint8) * 255).save(
                    os.path.join(folder, im.file + ".mask.png"))
        return proj


def _sample_surface(V, F, part, n: int, rng):
    """``n`` area-uniform random points on the faces and their part."""
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    fi = rng.choice(len(F), size=n, p=A / A.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b = np.stack([1 - s, s * (1 - r2), s * r2], -1)
    return np.einsum("ij,ijk->ik", b, V[F[fi]]), part[fi]


def object_scene(n_photos: int = 16, width: int = 640, height: int = 480, *, seed: int = 0,
                 elevations_deg=(10.0, 30.0), distance: float = 1.1, f: float | None = None,
                 supersample: int = 2, n_points: int = 400, n_samples: int = 20000,
                 step: float = 0.008, noise: float = 1.0) -> ObjectScene:
    """The monument photographed from two rings (module docstring).

    Parameters
    ----------
    n_photos : int
        Photos, split evenly over the rings (``len(elevations_deg)``); ids ``S00``, ``S01``, …
        ring after ring.
    width, height : int
        Photo size [px].
    seed : int
        Seed of the albedo, the background noise and the sample points.
    elevations_deg : sequence of float
        Elevation of each ring above the object's centre (Z = 0.2 m) [deg].
    distance : float
        Distance of the projection centres from the object's centre [m].
    f : float, optional
        Principal distance [px] (default ``750 · width / 640``).
    supersample : int
        Sub-pixels per pixel side.
    n_points : int
        Tie points of the project (surface points seen in ≥ 2 photos).
    n_samples : int
        Random true surface points (:attr:`ObjectScene.samples`) whose visibility is counted.
    step : float
        Face grid of the true mesh [m].
    noise : float
        σ of the background's pixel noise [grey levels] (:func:`background`).
    """
    rng = np.random.default_rng(seed)
    V, F, part = monument_mesh(step)
    pad = 0.01
    albedo = SolidNoise(seed + 1, (V.min(axis=0) - pad, V.max(axis=0) + pad))
    f = 750.0 * width / 640.0 if f is None else float(f)
    cam = Camera("C", int(width), int(height), f, width / 2.0, height / 2.0)
    target = np.array([0.0, 0.0, 0.2])
    rings = len(elevations_deg)
    per = int(math.ceil(n_photos / rings))
    poses = []
    for k in range(n_photos):
        ring, j = divmod(k, per)
        az = 2 * np.pi * (j + 0.5 * (ring % 2)) / per + 0.3
        el = np.radians(elevations_deg[ring])
        X0 = target + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        poses.append((look_at(X0, target), X0))
    proj = synthetic_project(cam, poses)
    samples, sample_part = _sample_surface(V, F, part, n_samples, rng)
    views = np.zeros((len(poses), n_samples), bool)
    photos, alpha = {}, {}
    for k, (iid, (R, X0)) in enumerate(zip(proj.images, poses)):
        photos[iid], alpha[iid], views[k] = render_object(V, F, albedo, cam, R, X0, supersample=supersample,
                                                          seed=seed * 1000 + k, points=samples, noise=noise)
    seen = np.nonzero(views.sum(axis=0) >= 2)[0]
    chosen = rng.choice(seen, size=min(n_points, len(seen)), replace=False)
    uv = [project_pixels(cam, R, X0, samples) for R, X0 in poses]
    for j, si in enumerate(np.sort(chosen)):
        pid = f"P{j}"
        proj.points[pid] = ObjectPoint(pid, samples[si], None, "tie")
        for k, iid in enumerate(proj.images):
            if views[k, si]:
                proj.observations.append(Observation(iid, pid, uv[k][si]))
    return ObjectScene(camera=cam, project=proj, photos=photos, alpha=alpha, V=V, F=F, part=part, albedo=albedo,
                       samples=samples, sample_part=sample_part, sample_views=views.sum(axis=0))


# =============================================================================== measuring
def mesh_topology(V, F, tol: float = 0.0) -> dict:
    """Components and open edges of a triangle mesh (vertices welded by position first).

    Parameters
    ----------
    V : (N, 3), F : (M, 3)
    tol : float
        A component is *floating* when it does not touch the largest component, directly or
        through other components (touching: one of its vertices lies within ``tol`` of the
        other's surface); 0: every component but the largest is floating.

    Returns
    -------
    dict
        ``components``, ``floating_components``, ``largest_component_faces``,
        ``faces_outside_largest``, ``open_boundary_edges`` (edges of one face),
        ``nonmanifold_edges`` (edges of more than two faces), ``labels`` (M,) component per face.
    """
    from ..surface.quality import face_components
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    _, weld = np.unique(V, axis=0, return_inverse=True)
    Fw = np.asarray(weld).reshape(-1)[F]
    e = np.sort(np.concatenate([Fw[:, [0, 1]], Fw[:, [1, 2]], Fw[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    flab = face_components(Fw)
    sizes = np.bincount(flab)
    big = int(np.argmax(sizes)) if len(sizes) else -1
    # components touching (within tol) the largest, directly or through others, are attached
    attached = {big}
    if tol > 0 and len(sizes) > 1:
        verts = [np.unique(F[flab == k]) for k in range(len(sizes))]
        lo = np.array([V[v].min(axis=0) for v in verts]) - tol
        hi = np.array([V[v].max(axis=0) + tol for v in verts])
        todo = [big]
        while todo:
            j = todo.pop()
            for k in range(len(sizes)):
                if k in attached or np.any(lo[k] > hi[j]) or np.any(hi[k] < lo[j]):
                    continue
                if point_mesh_distance(V[verts[k]], V, F[flab == j]).min() <= tol:
                    attached.add(k)
                    todo.append(k)
    floating = int(len(sizes) - len(attached)) if len(sizes) else 0
    return {"components": int(len(sizes)), "floating_components": floating,
            "largest_component_faces": int(sizes[big]) if len(sizes) else 0,
            "faces_outside_largest": int(len(F) - (sizes[big] if len(sizes) else 0)),
            "open_boundary_edges": int((counts == 1).sum()), "nonmanifold_edges": int((counts > 2).sum()),
            "labels": flab}


def _texel_points(mesh_uv, S: int):
    """Covered texels of a UV atlas: flat texel index, face and object point (one face per texel)."""
    from ..surface.texture import mesh_uv as uv_of, rasterize_triangles
    UV = uv_of(mesh_uv)
    Fm = np.asarray(mesh_uv.faces, np.int64)
    Vm = np.asarray(mesh_uv.vertices, float)
    tri = np.stack([UV[Fm][..., 0] * S, (1.0 - UV[Fm][..., 1]) * S], -1)
    pix, fi, b = rasterize_triangles(tri, (S, S))
    owner = np.full(S * S, -1, np.int64)
    owner[pix] = np.arange(len(pix))
    keep = owner[pix] == np.arange(len(pix))
    pix, fi, b = pix[keep], fi[keep], b[keep]
    return pix, fi, np.einsum("ij,ijk->ik", b, Vm[Fm[fi]])


def texture_metrics(scene: ObjectScene, mesh_uv, texture, band_px: float = 2.0, tol_levels: float = 2.0) -> dict:
    """Darkness of the baked texture along the silhouettes (rule in :func:`object_metrics`)."""
    S = int(texture.texture.shape[0])
    pix, fi, X = _texel_points(mesh_uv, S)
    view = np.asarray(texture.face_view)[fi]
    tex = texture.texture.reshape(-1, 3)[pix].astype(float)
    darkest = tex.min(axis=1)
    truth = scene.albedo(X).min(axis=1)
    sil = np.zeros(len(pix), bool)
    outside = np.zeros(len(pix), bool)
    for k, iid in enumerate(texture.view_ids):
        sel = np.nonzero(view == k)[0]
        if not sel.size:
            continue
        im = scene.project.images[iid]
        m = scene.mask(iid)
        d_in = ndimage.distance_transform_edt(m)  # inside: distance to the nearest background pixel
        uv = project_pixels(scene.camera, im.R(), im.X0, X[sel])
        H, W = m.shape
        c = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, W - 1)
        r = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, H - 1)
        out_k = ~m[r, c]
        outside[sel] = out_k
        sil[sel] = out_k | (d_in[r, c] <= band_px)
    seen = view >= 0
    thr = scene.a_min - tol_levels
    s_dark = darkest[sil]
    return {"texels_covered": int(len(pix)), "texels_seen": int(seen.sum()),
            "silhouette_texels": int(sil.sum()), "texels_outside_silhouette": int(outside.sum()),
            "darkest_silhouette_texel": float(s_dark.min()) if s_dark.size else float("nan"),
            "silhouette_texels_below_a_min": int((s_dark < thr).sum()),
            "darkest_texel": float(darkest[seen].min()) if seen.any() else float("nan"),
            "texels_below_a_min": int((darkest[seen] < thr).sum()),
            "share_texels_below_a_min": float((darkest[seen] < thr).mean()) if seen.any() else 0.0,
            "texels_darker_than_truth": int((darkest[seen] < 0.8 * truth[seen]).sum()),
            "a_min": float(scene.a_min), "band_px": float(band_px), "tol_levels": float(tol_levels)}


def outside_hull(scene: ObjectScene, X, margin_px: float = 2.0) -> np.ndarray:
    """``(N,)`` bool: points ``(N, 3)`` outside the visual hull of the object — projected farther
    than ``margin_px`` from every pixel the object touches (``alpha > 0``) in at least one photo
    (such a point cannot be on the object: flaps, fringes, background; the margin covers the
    thin tips of sharp silhouette corners that no sub-pixel sample hits)."""
    X = np.asarray(X, float).reshape(-1, 3)
    out = np.zeros(len(X), bool)
    for iid, im in scene.project.images.items():
        m = scene.alpha[iid] > 0
        far = ndimage.distance_transform_edt(~m) > margin_px
        H, W = m.shape
        uv = project_pixels(scene.camera, im.R(), im.X0, X)
        c = np.floor(uv[:, 0]).astype(np.int64)
        r = np.floor(uv[:, 1]).astype(np.int64)
        ok = (c >= 0) & (c < W) & (r >= 0) & (r < H)
        out[ok] |= far[r[ok], c[ok]]
    return out


def object_metrics(scene: ObjectScene, V, F, mesh_uv=None, texture=None, *, tol_fraction: float = 0.01,
                   band_px: float = 2.0, tol_levels: float = 2.0) -> dict:
    """A reconstruction of the object against its truth (the numbers of issue 15's done-when).

    Parameters
    ----------
    scene : ObjectScene
    V, F : (N, 3), (M, 3)
        The reconstructed mesh [m] (e.g. ``MeshResult.vertices`` / ``.faces``).
    mesh_uv : trimesh.Trimesh, optional
        The UV-mapped mesh the texture was baked on (``uv_atlas``).
    texture : engine.surface.texture.TextureResult, optional
    tol_fraction : float
        Distance tolerance as a fraction of :attr:`ObjectScene.extent` (1 %).
    band_px : float
        Width of the silhouette band [px].
    tol_levels : float
        Grey levels a texel may fall below ``a_min`` (rounding, gain levelling).

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``tol_m``; ``vertices_within_tol`` (share of the mesh vertices
        within ``tol`` of the true surface), ``vertex_distance_m`` {p50, p95, p99, max};
        ``vertices_outside_hull`` (share of the vertices outside the true masks' visual hull,
        :func:`outside_hull`);
        :func:`mesh_topology` (``components``, ``floating_components`` — components not touching
        the largest within ``tol`` —, ``open_boundary_edges``, …); ``completeness`` (share
        of the true samples seen in ≥ 2 photos within ``tol`` of the mesh) and per part
        (``completeness_roof``, …).  With ``texture``, the texture rule:

        *silhouette texels* are the covered texels of textured faces whose object point, projected
        into the face's chosen view, falls outside the true object mask of that view or within
        ``band_px`` pixels of its border (:meth:`ObjectScene.mask`).  Since every channel of the
        albedo is ≥ ``a_min`` and the photos are unlit, a correct texel has every channel ≥
        ``a_min``; ``darkest_silhouette_texel`` is the smallest channel value over the silhouette
        texels and ``silhouette_texels_below_a_min`` counts those below ``a_min − tol_levels``
        (the issue's "no texel darker than the object's darkest albedo along the silhouette" is
        this count = 0).  The same over every textured texel: ``darkest_texel``,
        ``texels_below_a_min``; ``texels_darker_than_truth``: texels whose darkest channel is
        below 0.8 × the true albedo's at their point.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    tol = tol_fraction * scene.extent
    d = scene.distance(V)
    out = {"vertices": int(len(V)), "faces": int(len(F)), "tol_m": tol, "extent_m": scene.extent,
           "vertices_within_tol": float((d <= tol).mean()),
           "vertex_distance_m": {f"p{q}": float(np.percentile(d, q)) for q in (50, 95, 99)} | {"max": float(d.max())}}
    out["vertices_outside_hull"] = float(outside_hull(scene, V).mean())
    topo = mesh_topology(V, F, tol)
    topo.pop("labels")
    out.update(topo)
    seen = scene.sample_views >= 2
    ds = point_mesh_distance(scene.samples[seen], V, F)
    out["completeness"] = float((ds <= tol).mean())
    for k, name in enumerate(PARTS):
        sel = scene.sample_part[seen] == k
        out[f"completeness_{name}"] = float((ds[sel] <= tol).mean()) if sel.any() else float("nan")
    if texture is not None and mesh_uv is not None:
        out["texture"] = texture_metrics(scene, mesh_uv, texture, band_px, tol_levels)
    return out
