"""UV atlas and texture baking from oriented photos (the "texture" step of seed 1501-1513).

:func:`uv_atlas`
    Charts and packs the mesh with xatlas; vertices are split along chart seams (``vmapping``
    maps each new vertex to the original one).  UV convention (OBJ / trimesh): ``u`` right,
    ``v`` **up**; texel ``(col, row)`` of an ``S × S`` texture image (row 0 at the top) has its
    centre at ``u = (col + 0.5)/S``, ``v = 1 − (row + 0.5)/S``.

:func:`bake_texture`
    1. **Visibility and score per face and view.**  Every vertex is projected with the full
       camera model (collinearity, seed 19-20, plus Brown distortion, as
       :func:`engine.geometry.collinearity.project_pixels`; directions far outside the frame are
       rejected before distortion, which would fold them back into the image).  A face is a candidate for a view when it
       lies in front of the camera and inside the frame, faces it (``cos θ ≥ min_cos``, θ
       between the face normal and the direction to the projection centre) and passes the
       **depth test**: the mesh itself is rasterised into a z-buffer of the image (at most
       ``zbuffer_max_side`` px, perspective-correct 1/z interpolation) and at least
       ``min_visible_fraction`` of four sample points of the face (centroid and three points
       half-way to the corners) must not be behind the buffer by more than
       ``depth · (depth_tol_rel + 1.5 / f_buffer)`` (relative tolerance plus the depth change
       of one and a half buffer pixels on a steep face).  Score = projected area in px² ×
       ``cos θ ^ angle_weight`` (resolution and viewing angle) × ``(1 − edge_penalty ×
       share of the face's seven points — corners, centroid, half-way points — near an edge)``
       (see 4), so that a view that sees the face away from its edges is chosen.  Faces with
       more than half their sample points on a mask's background are not candidates.
    2. **View selection**: the best-scoring view per face, then ``smooth_iterations`` rounds
       of iterated conditional modes on a Potts model: each face takes, among the views that
       score at least ``keep_ratio`` of its best, the one maximising
       ``score / best + smooth_weight · (neighbours with that view) / 3`` — fewer, larger
       patches and so fewer seams.
    3. **Texel rasterisation**: every UV triangle is rasterised into the atlas (texel centres,
       barycentric coordinates); the texel's object point is the barycentric combination of
       the face's corners (float64).
    4. **Sampling**: the texel point is projected into its view (distortion included, so the
       texture is undistorted through the camera model) and sampled bilinearly — only where
       the sample is *clean*: not behind the z-buffer (per-sample depth test), no bilinear tap
       on a background pixel of the mask (``masks``; a mask at camera resolution is scaled by
       nearest neighbour to the image array), and not within ``edge_margin_px`` of a **depth
       edge** (z-buffer neighbours differing by more than ``edge_depth_rel`` of the depth, or
       mesh against empty buffer: the silhouette) or of the mask border.  Such pixels mix the
       object with what lies behind it (dark fringes along silhouettes).  A texel that its
       views cannot sample cleanly takes the next views of its face by score (**fallback**,
       up to four ranks); a texel that no view samples cleanly takes its chosen view anyway
       when that sample is only near an edge (**forced**); otherwise it is **unsampled** and
       filled from its sampled neighbours by the padding (or ``fill_color``).  The shares of
       texels from the chosen view, fallback views, forced and unsampled are in the stats
       (``texels_*_share``, summing to 1).
    5. **Seam levelling** (``levelling``): at every vertex shared by faces of different views
       the views' colours are sampled on a slightly blurred copy (σ = 1.5 px; samples near
       edges, on masks' background or saturated are dropped).  ``"colour"`` (default): per
       view and channel a gain and an offset, ``c' = g c + o``, solved jointly over all seam
       vertices (each vertex one unknown colour seen through every view's inverse transform;
       alternating least squares, robust Cauchy weights, ridge towards the identity
       ``colour_reg``): exposure, white balance, haze / black-level offsets are removed.  ``"gain"``: per-view, per-channel gains ``g`` solve
       ``log g_a − log g_b = log c_b − log c_a`` (regularised by ``gain_reg · log g = 0``, two
       passes, the worst 10 % of the pairs dropped in the second).  Only relative transforms
       are observable; the common one is fixed by ``gain_anchor``: ``"mean"`` (the
       face-count-weighted mean transform / mean of ``log g`` is the identity: overall colour
       kept) or ``"largest"`` (the view used by most faces keeps the identity).  Limits:
       gains in ``[1/gain_limit, gain_limit]``, offsets ``± colour_offset_limit``.
       ``"none"``: photos as they are.
    6. **Seam blending**: each vertex gets view weights = the fraction of its incident faces
       that use each view, widened by ``blend_rings − 1`` rounds of averaging over the
       vertex neighbours; a texel's weight for view ``l`` is the barycentric interpolation of
       its face's corner weights (views that cannot see the face, and unclean samples, are
       dropped).  Inside a patch this is the face's own view; across ``blend_rings`` rings of
       faces on either side of a seam the views are cross-faded, and both sides meet at the
       same colour on the seam.
    7. **Padding**: ``padding`` rounds of dilation (mean of the covered 8-neighbours) grow
       every chart from its sampled texels (into unsampled texels too) so that bilinear
       filtering and mip-mapping in viewers do not bleed the background into the model.

Speed: the rasteriser is vectorised over texels: triangles are grouped by the size of their
texel bounding box and every group is processed as one ``(faces × box cells)`` array
(chunked to bounded memory), so there is no per-triangle Python loop.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Callable

import numpy as np

from ..progress import report as report_progress
from ..geometry.collinearity import project
from ..errors import DegenerateGeometryError, InputError
from ..options import check as _check, check_int, check_real, enum_option, is_int

__all__ = ["uv_atlas", "UVOptions", "Levelling", "GainAnchor", "TextureOptions", "TextureResult", "bake_texture", "rasterize_triangles",
           "NoTextureViewsError", "mesh_uv"]


class NoTextureViewsError(DegenerateGeometryError):
    """No oriented image sees any face of the mesh."""




# ----------------------------------------------------------------------------- UV atlas
def uv_atlas(mesh, resolution: int = 2048, padding: int = 2, max_chart_faces: int | None = 1000, progress=None):
    """UV-unwrap ``mesh`` (trimesh.Trimesh) with xatlas.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    resolution : int
        Texture size the charts are packed for (S × S texels).
    padding : int
        Texels between charts (at ``resolution``).
    max_chart_faces : int or None
        Limit the chart area to about this many average faces: xatlas' chart growing is
        roughly quadratic in the chart size (a 14 k-face height field as one chart takes
        ~10 s, in charts of 1000 faces ~1 s); None = xatlas' default (no limit).

    xatlas may return a slightly larger or non-square atlas than ``resolution``; the UVs are
    scaled uniformly (aspect kept) so that the atlas fits the unit square.

    Returns
    -------
    mesh_uv : trimesh.Trimesh
        New mesh (vertices split along chart seams, float64 positions) with
        ``visual = TextureVisuals(uv)``, ``uv`` (V', 2) in [0, 1].
    vmapping : (V',) int
        Index of the original vertex of every new vertex.
    """
    import trimesh
    import xatlas

    V = np.asarray(mesh.vertices, float)
    F = np.asarray(mesh.faces, np.int64)
    if len(F) == 0:
        raise DegenerateGeometryError("cannot UV-unwrap a mesh without faces")
    report_progress(progress, 0.0, f"UV atlas of {len(F)} faces")
    t0 = time.perf_counter()
    centre = 0.5 * (V.min(0) + V.max(0))
    atlas = xatlas.Atlas()
    atlas.add_mesh((V - centre).astype(np.float32), F.astype(np.uint32))
    co = xatlas.ChartOptions()
    if max_chart_faces:
        area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
        co.max_chart_area = float(area * max_chart_faces / len(F))
    po = xatlas.PackOptions()
    po.resolution = int(resolution)
    po.padding = int(padding)
    po.bilinear = True
    atlas.generate(co, po)
    if atlas.atlas_count != 1:
        raise DegenerateGeometryError(f"xatlas produced {atlas.atlas_count} atlases; increase the resolution")
    vmapping, indices, uvs = atlas[0]
    vmapping = np.asarray(vmapping, np.int64)
    w, h = int(atlas.width), int(atlas.height)
    uv = np.asarray(uvs, np.float64) * (np.array([w, h], float) / max(w, h))
    out = trimesh.Trimesh(V[vmapping], np.asarray(indices, np.int64), process=False,
                          visual=trimesh.visual.TextureVisuals(uv=uv))
    out.metadata["atlas_size"] = [w, h]
    out.metadata["atlas_charts"] = int(atlas.chart_count)
    out.metadata["atlas_utilization"] = float(np.mean(atlas.utilization)) if np.size(atlas.utilization) else 0.0
    out.metadata["atlas_time_s"] = time.perf_counter() - t0
    report_progress(progress, 1.0, f"UV atlas: {atlas.chart_count} charts, {len(vmapping)} vertices")
    return out, vmapping


def mesh_uv(mesh) -> np.ndarray:
    """Per-vertex UVs ``(V, 2)`` of a textured trimesh (raises InputError without them)."""
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError("<mesh>", None, "uv", "the mesh has no per-vertex UV coordinates (run uv_atlas first)")
    return np.asarray(uv, float)


# ----------------------------------------------------------------------------- rasteriser
def rasterize_triangles(tri, shape, max_cells: int = 2_000_000, eps: float = 1e-9, bary_dtype=np.float64):
    """All pixel centres covered by 2-D triangles.

    Parameters
    ----------
    tri : (F, 3, 2) float
        Triangle corners in pixel units (x right, y down; pixel ``(r, c)`` has its centre at
        ``(c + 0.5, r + 0.5)``).
    shape : (H, W)

    Returns
    -------
    pix : (M,) int64 flat pixel index ``r·W + c``
    face : (M,) int64 triangle index
    bary : (M, 3) barycentric coordinates of the pixel centre (``bary_dtype``; float32 halves
        the memory of a 4096² atlas)
        A pixel covered by several triangles appears once per triangle.
    """
    tri = np.asarray(tri, float)
    H, W = int(shape[0]), int(shape[1])
    out_p, out_f, out_b = [], [], []
    if len(tri) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    fin = np.isfinite(tri).all(axis=(1, 2))
    tri = np.where(fin[:, None, None], tri, 0.0)       # non-finite triangles are skipped below
    x, y = tri[..., 0], tri[..., 1]
    c0 = np.clip(np.ceil(x.min(1) - 0.5), 0, W).astype(np.int64)
    c1 = np.clip(np.floor(x.max(1) - 0.5), -1, W - 1).astype(np.int64)
    r0 = np.clip(np.ceil(y.min(1) - 0.5), 0, H).astype(np.int64)
    r1 = np.clip(np.floor(y.max(1) - 0.5), -1, H - 1).astype(np.int64)
    bw = c1 - c0 + 1
    bh = r1 - r0 + 1
    x0, y0, x1, y1, x2, y2 = x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2]
    den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
    ok = fin & (bw > 0) & (bh > 0) & (np.abs(den) > 1e-12)
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    key = bw[idx] * (int(bh[idx].max()) + 1) + bh[idx]
    order = np.argsort(key, kind="stable")
    idx, key = idx[order], key[order]
    starts = np.r_[0, np.nonzero(np.diff(key))[0] + 1, len(key)]
    for s, e in zip(starts[:-1], starts[1:]):
        g = idx[s:e]
        w, h = int(bw[g[0]]), int(bh[g[0]])
        cells = w * h
        oy, ox = np.divmod(np.arange(cells), w)
        step = max(1, max_cells // cells)
        for k in range(0, len(g), step):
            gg = g[k:k + step]
            px = c0[gg, None] + ox[None, :]
            py = r0[gg, None] + oy[None, :]
            xc = px + 0.5
            yc = py + 0.5
            d = den[gg, None]
            l0 = ((y1[gg, None] - y2[gg, None]) * (xc - x2[gg, None]) + (x2[gg, None] - x1[gg, None]) * (yc - y2[gg, None])) / d
            l1 = ((y2[gg, None] - y0[gg, None]) * (xc - x2[gg, None]) + (x0[gg, None] - x2[gg, None]) * (yc - y2[gg, None])) / d
            l2 = 1.0 - l0 - l1
            inside = (l0 >= -eps) & (l1 >= -eps) & (l2 >= -eps)
            fi, ci = np.nonzero(inside)
            out_p.append(py[fi, ci] * W + px[fi, ci])
            out_f.append(gg[fi])
            out_b.append(np.stack([l0[fi, ci], l1[fi, ci], l2[fi, ci]], -1).astype(bary_dtype, copy=False))
    return np.concatenate(out_p), np.concatenate(out_f), np.concatenate(out_b)


# ----------------------------------------------------------------------------- options/result
class Levelling(StrEnum):
    """How the views' colours are levelled at the seams (:attr:`TextureOptions.levelling`)."""

    NONE = "none"        #: the photos' colours as they are
    GAIN = "gain"        #: per-view, per-channel gains (log least squares)
    COLOUR = "colour"    #: per-view, per-channel gain and offset, solved jointly over all seams


class GainAnchor(StrEnum):
    """How the common factor of the seam-levelling gains is fixed."""

    MEAN = "mean"          #: the face-count-weighted mean of log g is 0 (overall brightness kept)
    LARGEST = "largest"    #: the view used by most faces keeps g = 1


@dataclass
class UVOptions:
    """Options of the UV atlas (:func:`uv_atlas`); the atlas size is the texture size."""

    padding: int | None = None          #: texels between charts (None = max(2, size // 1024 + 1))
    max_chart_faces: int | None = 1000  #: chart area limit in average faces (None = xatlas' default)

    def chart_padding(self, size: int) -> int:
        """Texels between charts for an ``size × size`` atlas."""
        return int(self.padding) if self.padding is not None else max(2, int(size) // 1024 + 1)

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    def validate(self) -> None:
        """Raise ``InputError("<uv options>", None, field, problem)`` for a bad value."""
        _check(self.padding is None or (is_int(self.padding) and 0 <= self.padding <= 1024), "uv options", "padding",
               f"{self.padding}: must be ≥ 0 (or None for automatic)")
        _check(self.max_chart_faces is None or (is_int(self.max_chart_faces) and self.max_chart_faces >= 1),
               "uv options", "max_chart_faces", f"{self.max_chart_faces}: must be ≥ 1 (or None for no limit)")


@dataclass
class TextureOptions:
    """Options of :func:`bake_texture` (see the module docstring for the method)."""

    min_cos: float = 0.1                #: a face is seen only when cos θ ≥ this (θ: normal vs view ray)
    angle_weight: float = 1.0           #: score = projected area × cos θ ^ angle_weight
    zbuffer_max_side: int = 1024        #: longest side of the depth-test buffer [px]
    depth_tol_rel: float = 0.005        #: relative depth tolerance of the depth test
    min_visible_fraction: float = 0.75  #: sample points of a face that must pass the depth test
    frame_margin_px: float = 1.0        #: faces must project this far inside the frame [px]
    smooth_iterations: int = 3          #: rounds of view-label smoothing (Potts ICM)
    smooth_weight: float = 0.5          #: weight of agreeing neighbours in the smoothing
    keep_ratio: float = 0.3             #: views scoring below this fraction of the best are not used
    levelling: Levelling = Levelling.COLOUR  #: seam levelling of the views' colours (none, gain, colour)
    gain_reg: float = 0.01              #: regularisation of log g towards 0 (levelling "gain")
    colour_reg: float = 0.01            #: regularisation of the colour transforms towards identity ("colour")
    gain_anchor: GainAnchor = GainAnchor.MEAN  #: how the common gain / colour transform is fixed
    gain_limit: float = 2.0             #: gains clipped to [1/limit, limit]
    colour_offset_limit: float = 64.0   #: colour offsets clipped to ± this [grey levels]
    blend_seams: bool = True            #: cross-fade the views across the seams
    blend_rings: int = 1                #: width of the cross-fade on either side of a seam [rings of faces]
    edge_margin_px: float = 2.0         #: no samples this close to a depth edge / silhouette / mask border [px] (0 = off)
    edge_depth_rel: float = 0.02        #: relative depth jump between z-buffer pixels that makes a depth edge
    edge_penalty: float = 0.9           #: face score × (1 − penalty × share of its points near an edge)
    padding: int = 4                    #: rounds of chart dilation [texels]
    fill_color: tuple = (128, 128, 128)  #: RGB of texels of unseen faces
    level_gains: bool | None = None     #: deprecated: True = levelling "gain", False = "none" (None = unused)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, StrEnum) else v)
                for k, v in self.__dict__.items() if not (k == "level_gains" and v is None)}

    def validate(self) -> None:
        """Raise ``InputError("<texture options>", None, field, problem)`` for a bad value (wrong
        type, NaN, ±inf, out of range); the choice becomes its enum.  The deprecated
        ``level_gains`` (bool) is translated into ``levelling`` (with a DeprecationWarning)."""
        o = "texture options"
        if self.level_gains is not None:
            import warnings

            _check(isinstance(self.level_gains, (bool, np.bool_)), o, "level_gains",
                   f"{self.level_gains!r}: expected True, False or None")
            warnings.warn("TextureOptions.level_gains is deprecated: use levelling='gain' / 'none' / 'colour'",
                          DeprecationWarning, stacklevel=2)
            self.levelling = Levelling.GAIN if self.level_gains else Levelling.NONE
            self.level_gains = None

        def real(name, lo, hi=None, lo_open=False, hi_open=False):
            check_real(self, o, name, lo, hi, lo_open, hi_open)

        def integer(name, lo, hi=None):
            check_int(self, o, name, lo, hi)

        real("min_cos", -1.0, 1.0)
        real("angle_weight", 0.0)
        integer("zbuffer_max_side", 16, 16384)
        real("depth_tol_rel", 0.0)
        real("min_visible_fraction", 0.0, 1.0)
        real("frame_margin_px", 0.0)
        integer("smooth_iterations", 0, 1000)
        real("smooth_weight", 0.0)
        real("keep_ratio", 0.0, 1.0, lo_open=True)
        self.levelling = enum_option(Levelling, self.levelling, o, "levelling")
        real("gain_reg", 0.0)
        real("colour_reg", 0.0)
        self.gain_anchor = enum_option(GainAnchor, self.gain_anchor, o, "gain_anchor")
        real("gain_limit", 1.0)
        real("colour_offset_limit", 0.0, 255.0)
        _check(isinstance(self.blend_seams, (bool, np.bool_)), o, "blend_seams", f"{self.blend_seams!r}: expected True or False")
        integer("blend_rings", 1, 64)
        real("edge_margin_px", 0.0, 255.0)
        real("edge_depth_rel", 0.0, lo_open=True)
        real("edge_penalty", 0.0, 1.0)
        integer("padding", 0, 4096)
        try:
            ok = len(self.fill_color) == 3 and all(0 <= float(c) <= 255 for c in self.fill_color)
        except (TypeError, ValueError):
            ok = False
        _check(ok, o, "fill_color", f"{self.fill_color!r}: expected three values 0–255")


@dataclass
class TextureResult:
    """A baked texture.

    ``texture`` (S, S, 3) uint8 (row 0 = top = v 1); ``face_view`` (F,) index into ``view_ids``
    of the view chosen per face (−1 = seen by no image); ``coverage`` (S, S) bool texels that
    belong to a face; ``gains`` {view: [gR, gG, gB]} (the diagonal of the colour matrix with
    levelling "colour"); ``colour_transforms`` {view: {"matrix": 3 × 3 (diagonal), "offset": [3] grey
    levels}}: a photo colour ``c`` (RGB row, 0–255) of that view enters the texture as
    ``matrix @ c + offset`` (:meth:`level`); ``stats`` counts, texel shares and timings.
    """

    texture: np.ndarray = field(repr=False)
    face_view: np.ndarray = field(repr=False)
    view_ids: list
    coverage: np.ndarray = field(repr=False)
    gains: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    colour_transforms: dict = field(default_factory=dict)

    def face_view_ids(self) -> list:
        """Chosen image id per face (None for unseen faces)."""
        return [self.view_ids[i] if i >= 0 else None for i in self.face_view]

    def level(self, view_id: str, rgb) -> np.ndarray:
        """Photo colours ``(N, 3)`` (0–255) of ``view_id`` as the seam levelling put them into the
        texture (``matrix @ c + offset``, not clipped); identity for a view without a transform."""
        c = np.asarray(rgb, float)
        t = self.colour_transforms.get(view_id)
        if t is None:
            return c.copy()
        return c @ np.asarray(t["matrix"], float).T + np.asarray(t["offset"], float)

    def to_dict(self) -> dict:
        d = {"size": int(self.texture.shape[0]), "views": list(self.view_ids),
             "gains": {k: [float(x) for x in v] for k, v in self.gains.items()},
             "colour_transforms": {k: {"matrix": [[float(x) for x in r] for r in v["matrix"]],
                                       "offset": [float(x) for x in v["offset"]]}
                                   for k, v in self.colour_transforms.items()}}
        d.update(self.stats)
        return d


# ----------------------------------------------------------------------------- helpers
def _as_rgb(img) -> np.ndarray:
    """(H, W, 3) view of an image array, kept in its dtype (uint8 photos stay 1 byte per sample)."""
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] < 3:
        raise InputError("<images>", None, "image", f"expected an (H, W, 3) or (H, W) array, got shape {a.shape}")
    if a.dtype != np.uint8:
        a = a.astype(np.float32, copy=False)
    return np.ascontiguousarray(a[..., :3])


def _bilinear(img, u, v):
    """Sample ``img`` (H, W, C) at pixel coordinates (corner origin) ``u, v`` (N,); returns (N, C)
    and a validity mask (inside the pixel-centre hull, edges clamped by half a pixel)."""
    H, W = img.shape[:2]
    x = np.asarray(u, np.float64) - 0.5
    y = np.asarray(v, np.float64) - 0.5
    valid = np.isfinite(x) & np.isfinite(y) & (x >= -0.5) & (x <= W - 0.5) & (y >= -0.5) & (y <= H - 0.5)
    x = np.clip(np.nan_to_num(x), 0, W - 1)
    y = np.clip(np.nan_to_num(y), 0, H - 1)
    xi = np.minimum(np.floor(x).astype(np.int64), max(W - 2, 0))
    yi = np.minimum(np.floor(y).astype(np.int64), max(H - 2, 0))
    tx = (x - xi).astype(np.float32)[:, None]
    ty = (y - yi).astype(np.float32)[:, None]
    x1 = np.minimum(xi + 1, W - 1)
    y1 = np.minimum(yi + 1, H - 1)
    f32 = np.float32
    out = ((1 - ty) * ((1 - tx) * img[yi, xi].astype(f32) + tx * img[yi, x1].astype(f32)) +
           ty * ((1 - tx) * img[y1, xi].astype(f32) + tx * img[y1, x1].astype(f32)))
    return out, valid


@dataclass
class _View:
    id: str
    camera: object
    R: np.ndarray
    X0: np.ndarray
    image: np.ndarray       # (H, W, 3) uint8 or float32
    sx: float               # image px per camera px
    sy: float
    mask: np.ndarray | None = None   # (H, W) bool at the image array's size (True = object), or None

    r_max: float = 0.0      # largest ideal normalised radius that is projected (see pixels)

    def pixels(self, X):
        """Image-array pixel coordinates (corner origin) and depth along the viewing axis.

        Points whose ideal (undistorted) direction is far outside the frame (normalised radius
        > 1.25 × that of the frame corners) get NaN: the distortion polynomial folds such
        points back into the frame.
        """
        X = np.asarray(X, float)
        cam = self.camera
        if not self.r_max:
            corners = cam.pixel_to_normalized(cam.corners_px())
            self.r_max = 1.25 * float(np.max(np.linalg.norm(corners, axis=1)))
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = project(X, self.R, self.X0, cam.f)
            far = ~(np.linalg.norm(xy, axis=1) <= self.r_max * cam.f)
            uv = cam.photo_to_pixel_distorted(xy)
        uv[far] = np.nan
        depth = -((X - self.X0) @ self.R[:, 2])
        return uv[:, 0] * self.sx, uv[:, 1] * self.sy, depth


def _scaled_mask(mask, shape, iid) -> np.ndarray | None:
    """A mask (any 2-D size, normally the camera's) scaled by nearest neighbour to ``shape``
    (H, W) of the image array; None when it keeps every pixel."""
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.ndim != 2 or m.size == 0:
        raise InputError("<masks>", None, "mask", f"mask of image '{iid}': expected a 2-D (H, W) array, got shape {m.shape}")
    m = m.astype(bool, copy=False)
    H, W = int(shape[0]), int(shape[1])
    if m.shape != (H, W):
        rows = np.minimum(((np.arange(H) + 0.5) * (m.shape[0] / H)).astype(np.int64), m.shape[0] - 1)
        cols = np.minimum(((np.arange(W) + 0.5) * (m.shape[1] / W)).astype(np.int64), m.shape[1] - 1)
        m = m[rows[:, None], cols[None, :]]
    return None if m.all() else np.ascontiguousarray(m)


def _collect_views(project, images, masks=None):
    views = []
    for iid in sorted(images):
        if iid not in project.images:
            raise InputError("<images>", None, "image", f"image '{iid}' is not in the project")
        im = project.images[iid]
        if not im.oriented:
            continue
        cam = project.camera_of(iid)
        arr = _as_rgb(images[iid])
        sx = arr.shape[1] / float(cam.width)
        sy = arr.shape[0] / float(cam.height)
        m = None
        if masks is not None:
            m = masks(iid) if callable(masks) else masks.get(iid)
        views.append(_View(iid, cam, im.R(), np.asarray(im.X0, float), arr, sx, sy, _scaled_mask(m, arr.shape[:2], iid)))
    if not views:
        raise NoTextureViewsError("no oriented image to texture from")
    return views


def _zbuffer(view: _View, V, F, max_side: int):
    """Depth buffer of the mesh in ``view`` at reduced resolution; returns (zbuf, scale, f_buf)."""
    H, W = view.image.shape[:2]
    s = min(1.0, float(max_side) / max(H, W))   # buffer px per image px
    Hb, Wb = max(1, int(round(H * s))), max(1, int(round(W * s)))
    u, v, d = view.pixels(V)
    front = d > 1e-9
    fv = front[F].all(axis=1)
    tri = np.stack([u[F] * (Wb / W), v[F] * (Hb / H)], axis=-1)[fv]
    inv = (1.0 / np.where(front, d, np.nan))[F][fv]
    zbuf = np.full(Hb * Wb, np.inf)
    pix, fi, bary = rasterize_triangles(tri, (Hb, Wb))
    if len(pix):
        depth = 1.0 / np.einsum("ij,ij->i", bary, inv[fi])
        np.minimum.at(zbuf, pix, depth)
    f_buf = view.camera.f * view.sy * Hb / H
    return zbuf.reshape(Hb, Wb), (Wb / W, Hb / H), f_buf


@dataclass
class _Edges:
    """Where a view must not be sampled.  ``dist_buf`` (Hb, Wb) uint8: distance [buffer px,
    rounded, clipped at 255; 5 × 5 chamfer L2] to the nearest depth-edge pixel of the z-buffer (None: no edge, or
    ``edge_margin_px`` = 0); ``kx, ky`` buffer px per image px; ``mask_dist`` (H, W) uint8:
    distance [image px, clipped] of an object pixel to the nearest background pixel of the mask
    (0 on the background; None without a mask); ``zbuf`` the depth buffer (float16, relative
    to ``zscale``: ~5e-4 relative precision) for the depth test of every sample."""

    kx: float
    ky: float
    dist_buf: np.ndarray | None = None
    mask_dist: np.ndarray | None = None
    zbuf: np.ndarray | None = None      # (Hb, Wb) float16 depth / zscale (inf = empty)
    zscale: float = 1.0
    ztol: float = 0.0                   # relative depth tolerance of the per-sample depth test


def _edge_maps(view: _View, zbuf, scale, f_buf, opt: TextureOptions) -> _Edges:
    """Depth edges of the z-buffer ``zbuf`` (inf = empty) and the mask border of ``view``.

    A buffer pixel is a depth-edge pixel when it shows the mesh and a 4-neighbour is empty
    (silhouette against nothing) or lies deeper / nearer by more than ``edge_depth_rel`` of the
    nearer depth (occlusion boundary; both sides are marked).
    """
    import cv2

    e = _Edges(float(scale[0]), float(scale[1]))
    fz = zbuf[np.isfinite(zbuf)]
    if fz.size:
        e.zscale = float(fz.max())
        e.zbuf = (zbuf / e.zscale).astype(np.float16)
        e.ztol = opt.depth_tol_rel + 1.5 / f_buf + 1e-3      # + the float16 rounding
    if opt.edge_margin_px > 0:
        fin = np.isfinite(zbuf)
        edge = np.zeros(zbuf.shape, bool)
        thr = opt.edge_depth_rel
        with np.errstate(invalid="ignore"):
            for za, zb, fa, fb, ea, eb in ((zbuf[:, :-1], zbuf[:, 1:], fin[:, :-1], fin[:, 1:], edge[:, :-1], edge[:, 1:]),
                                           (zbuf[:-1], zbuf[1:], fin[:-1], fin[1:], edge[:-1], edge[1:])):
                jump = (fa != fb) | (fa & fb & (np.abs(za - zb) > thr * np.minimum(za, zb)))
                ea |= jump & fa
                eb |= jump & fb
        if edge.any():
            d = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
            e.dist_buf = np.minimum(np.round(d), 255).astype(np.uint8)
    if view.mask is not None:
        d = cv2.distanceTransform(view.mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
        e.mask_dist = np.minimum(np.round(d), 255).astype(np.uint8)
    return e


def _edge_state(e: _Edges, u, v, margin: float, depth=None):
    """``(hard, near)`` (N,) bool for image points ``u, v`` (N,) [px, corner origin]: ``hard`` =
    a tap of the bilinear sample may be a background pixel of the mask or lies within about
    ``margin`` px of the mask border, or (with ``depth`` (N,) of the points) the point lies
    behind the z-buffer (occluded; never sampled); ``near`` = within about ``margin`` px of a
    depth edge or silhouette of the mesh (sampled only when no view is clean: without a mask
    the open border of a facade is such a silhouette, and its photo is not background)."""
    n = len(u)
    hard = np.zeros(n, bool)
    near = np.zeros(n, bool)
    use_z = depth is not None and e.zbuf is not None
    use_e = e.dist_buf is not None and margin > 0
    with np.errstate(invalid="ignore"):             # NaN (not projected) → any index; such samples are invalid
        if use_z or use_e:
            Hb, Wb = (e.zbuf if use_z else e.dist_buf).shape
            flat = np.clip((v * e.ky).astype(np.int64), 0, Hb - 1) * Wb + np.clip((u * e.kx).astype(np.int64), 0, Wb - 1)
        if use_z:
            zb = e.zbuf.reshape(-1)[flat]
            hard = np.asarray(depth) > zb.astype(np.float32) * np.float32(e.zscale * (1.0 + e.ztol))
        if e.mask_dist is not None:
            H, W = e.mask_dist.shape
            d = e.mask_dist[np.clip(np.asarray(v).astype(np.int64), 0, H - 1), np.clip(np.asarray(u).astype(np.int64), 0, W - 1)]
            # the 2 × 2 taps lie within √2 px of the nearest pixel; within the margin of the mask
            # border the photo mixes the object with the background (never sampled, not even forced)
            hard |= d < 2 + (margin if margin > 0 else 0)
        if use_e:
            d = e.dist_buf.reshape(-1)[flat]
            near |= d < margin * e.kx + 1.0   # + one buffer pixel: the edge lies between pixel centres
    return hard, near


def _face_scores(view: _View, V, F, fn, opt: TextureOptions):
    """Score (F,) (0 = not a candidate), visibility (F,) bool of every face in ``view``, the
    view's :class:`_Edges` and (F,) bool: all seven sample points of the face (corners,
    centroid, half-way points) lie near an edge.  Faces whose sample points lie near an edge
    are penalised; faces mostly on the mask's background are neither candidates nor visible."""
    H, W = view.image.shape[:2]
    u, v, d = view.pixels(V)
    m = opt.frame_margin_px
    inframe = np.isfinite(u) & np.isfinite(v) & (u >= m) & (u <= W - m) & (v >= m) & (v <= H - m) & (d > 1e-9)
    cand = inframe[F].all(axis=1)
    cen = V[F].mean(axis=1)
    to_cam = view.X0 - cen
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    cosang = np.einsum("ij,ij->i", fn, to_cam)
    cand &= cosang >= opt.min_cos
    uf, vf = u[F], v[F]
    area = 0.5 * np.abs((uf[:, 1] - uf[:, 0]) * (vf[:, 2] - vf[:, 0]) - (uf[:, 2] - uf[:, 0]) * (vf[:, 1] - vf[:, 0]))
    area = np.nan_to_num(area)
    # depth test
    zbuf, (kx, ky), f_buf = _zbuffer(view, V, F, opt.zbuffer_max_side)
    edges = _edge_maps(view, zbuf, (kx, ky), f_buf, opt)
    Hb, Wb = zbuf.shape
    ci = np.nonzero(cand)[0]
    vis = np.zeros(len(F), bool)
    penalty = np.ones(len(F))
    all_near = np.zeros(len(F), bool)
    if ci.size:
        P = V[F[ci]]                                       # (n, 3, 3)
        c = P.mean(axis=1, keepdims=True)
        samples = np.concatenate([c, 0.5 * (P + c)], axis=1).reshape(-1, 3)   # (n·4, 3)
        su, sv, sd = view.pixels(samples)
        col = np.clip((su * kx).astype(np.int64), 0, Wb - 1)
        row = np.clip((sv * ky).astype(np.int64), 0, Hb - 1)
        zb = zbuf[row, col]
        tol = sd * (opt.depth_tol_rel + 1.5 / f_buf)
        ok = (sd <= zb + tol).reshape(-1, 4)
        vis[ci] = ok.mean(axis=1) >= opt.min_visible_fraction - 1e-9
        hard, near = _edge_state(edges, su, sv, opt.edge_margin_px)
        hc, nc = _edge_state(edges, uf[ci].ravel(), vf[ci].ravel(), opt.edge_margin_px)
        vis[ci] &= hard.reshape(-1, 4).mean(axis=1) <= 0.5
        frac = (near.reshape(-1, 4).sum(axis=1) + (nc | hc).reshape(-1, 3).sum(axis=1)) / 7.0
        penalty[ci] = 1.0 - opt.edge_penalty * frac
        all_near[ci] = frac >= 1.0
    cand &= vis
    score = np.where(cand, area * np.clip(cosang, 0, 1) ** opt.angle_weight * penalty, 0.0)
    return score, vis & inframe[F].all(axis=1), edges, all_near


def _face_adjacency(F):
    """Pairs of faces sharing an edge ``(E, 2)``."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fid = np.tile(np.arange(len(F)), 3)
    e.sort(axis=1)
    key = e[:, 0] * (int(F.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, fid = key[order], fid[order]
    same = np.nonzero(key[1:] == key[:-1])[0]
    return np.stack([fid[same], fid[same + 1]], axis=1)


def _select_views(scores, adj, opt: TextureOptions):
    best = scores.max(axis=1)
    label = np.where(best > 0, scores.argmax(axis=1), -1)
    if opt.smooth_iterations <= 0 or len(adj) == 0:
        return label
    rel = np.where(best[:, None] > 0, scores / np.where(best > 0, best, 1.0)[:, None], 0.0)
    allowed = rel >= opt.keep_ratio
    seen = best > 0
    for _ in range(opt.smooth_iterations):
        cnt = np.zeros_like(scores)
        a, b = adj[:, 0], adj[:, 1]
        la, lb = label[a], label[b]
        m = lb >= 0
        np.add.at(cnt, (a[m], lb[m]), 1.0)
        m = la >= 0
        np.add.at(cnt, (b[m], la[m]), 1.0)
        energy = np.where(allowed, rel + opt.smooth_weight * cnt / 3.0, -np.inf)
        new = np.where(seen, energy.argmax(axis=1), -1)
        if np.array_equal(new, label):
            break
        label = new
    return label


def _seam_samples(views, edges, V, F, label, opt: TextureOptions, sigma: float = 1.5):
    """Colours of the views at vertices shared by faces of different views.

    Every (vertex, view) incidence of the labelled faces at a seam vertex is sampled on a
    slightly blurred copy of the view (σ = 1.5 px); samples near an edge (``edge_margin_px``
    + 4 px for the blur) or on the mask's background and saturated samples (a channel ≥ 250)
    are dropped, and so are vertices left with fewer than two views.  Returns ``(vert, view,
    col)``: seam-vertex number (n,) (0 … vertices − 1, sorted), view index (n,) and colour
    (n, 3) [0–255] of every kept sample.
    """
    import cv2

    seen = label >= 0
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)))
    if len(views) < 2 or not seen.any():
        return empty
    vv = np.stack([F[seen].ravel(), np.repeat(label[seen], 3)], axis=1)
    vv = np.unique(vv, axis=0)                          # sorted by vertex, then view
    counts = np.bincount(vv[:, 0], minlength=len(V))
    vv = vv[counts[vv[:, 0]] > 1]
    if len(vv) == 0:
        return empty
    col = np.full((len(vv), 3), np.nan)
    for k, view in enumerate(views):
        m = vv[:, 1] == k
        if not m.any():
            continue
        blur = cv2.GaussianBlur(view.image.astype(np.float32), (0, 0), sigma)
        u, v, dep = view.pixels(V[vv[m, 0]])
        c, ok = _bilinear(blur, u, v)
        hard, near = _edge_state(edges[k], u, v, opt.edge_margin_px + 2.5 * sigma if opt.edge_margin_px > 0 else 0.0,
                                 dep)
        c[~ok | hard | near | (c >= 250).any(axis=1)] = np.nan
        col[m] = c
    ok = np.isfinite(col).all(axis=1)
    vv, col = vv[ok], col[ok]
    counts = np.bincount(vv[:, 0], minlength=len(V)) if len(vv) else np.zeros(len(V), np.int64)
    keep = counts[vv[:, 0]] > 1
    vv, col = vv[keep], col[keep]
    _, vert = np.unique(vv[:, 0], return_inverse=True)
    return np.asarray(vert).reshape(-1), vv[:, 1], col


def _level_gains(samples, n_faces, opt: TextureOptions):
    """Per-view RGB gains (nv, 3) from the seam samples (levelling "gain"): ``log g_a − log g_b
    = log c_b − log c_a`` for every later view of a vertex against its first one."""
    vert, view, col = samples
    nv = len(n_faces)
    gains = np.ones((nv, 3))
    if len(vert) == 0:
        return gains
    first = np.r_[True, vert[1:] != vert[:-1]]
    head = np.maximum.accumulate(np.where(first, np.arange(len(vert)), 0))
    pi, pj = head[~first], np.nonzero(~first)[0]
    a, b = view[pi], view[pj]
    la, lb = np.log(np.clip(col[pi], 2.0, None)), np.log(np.clip(col[pj], 2.0, None))
    A = np.zeros((len(a) + nv, nv))
    A[np.arange(len(a)), a] = 1.0
    A[np.arange(len(a)), b] = -1.0
    A[len(a) + np.arange(nv), np.arange(nv)] = opt.gain_reg * math.sqrt(max(len(a), 1) / nv)
    for ch in range(3):
        rhs = np.r_[lb[:, ch] - la[:, ch], np.zeros(nv)]
        # robust: two passes, the second without the worst 10 % residuals
        w = np.ones(len(rhs))
        for _ in range(2):
            sol, *_ = np.linalg.lstsq(A * w[:, None], rhs * w, rcond=None)
            r = np.abs(A @ sol - rhs)[:len(a)]
            if len(r) > 10:
                w[:len(a)] = (r <= np.quantile(r, 0.9)).astype(float)
        gains[:, ch] = np.exp(sol)
    # gauge: a common factor is not observable from the seams
    if opt.gain_anchor == GainAnchor.LARGEST:
        gains /= gains[int(np.argmax(n_faces))]
    else:  # GainAnchor.MEAN (TextureOptions.validate checked the choice)
        gains /= np.exp((n_faces[:, None] * np.log(gains)).sum(0) / n_faces.sum())
    return np.clip(gains, 1.0 / opt.gain_limit, opt.gain_limit)


def _level_colour(samples, n_faces, opt: TextureOptions, iterations: int = 10):
    """Per-view colour transforms ``c' = M c + o`` (``M`` diagonal: a gain and an offset per
    channel) from the seam samples (levelling "colour").

    Model (colours in units of full scale, c / 255, every channel on its own): every seam
    vertex ``v`` has one unknown colour ``y_v``; view ``k`` observes it as ``c_vk = a_k y_v +
    b_k`` (+ noise), so the noise sits in the observations only and the slopes are not diluted
    as in a regression of one noisy view on another.  Alternating least squares, ``iterations``
    rounds: the views' ``(a_k, b_k)`` (ridge towards ``(1, 0)``: rows of weight ``colour_reg ·
    √(samples / views)``; the view with most faces is held at the identity: a common transform
    of all views is not observable), then every ``y_v``; robust from the second round on with
    the Cauchy weight ``1 / (1 + (r / 2.5 s)²)`` of the residual norm ``r`` of a sample over
    the channels (s = 1.4826 · median r).  The transform into the texture is the inverse
    ``gain = 1 / a``, ``offset = −b / a``.  (A full 3 × 3 colour matrix is not identifiable on
    real photos, whose channels are strongly correlated: its cross terms ran to the limits on
    the Sceaux castle.)  Gauge (``gain_anchor``): "largest" keeps that view at the identity,
    "mean" composes every transform with the inverse of the face-count-weighted mean
    transform.  Limits: gains to ``[1/gain_limit, gain_limit]``, offsets to
    ``± colour_offset_limit``.

    Returns ``M`` (nv, 3, 3) (diagonal) and ``o`` (nv, 3) [grey levels].
    """
    vert, view, col = samples
    nv = len(n_faces)
    M = np.tile(np.eye(3), (nv, 1, 1))
    o = np.zeros((nv, 3))
    if len(vert) == 0 or nv < 2:
        return M, o
    ref = int(np.argmax(n_faces))
    c = col / 255.0
    n, nvert = len(vert), int(vert.max()) + 1
    A = np.ones((nv, 3))
    B = np.zeros((nv, 3))
    w = np.ones(n)
    lam = opt.colour_reg ** 2 * n / nv                 # as the rows colour_reg · √(samples / views)
    free = np.arange(nv) != ref

    def bsum(idx, x, m):
        return np.bincount(idx, weights=x, minlength=m)

    def solve_y():
        a = A[view]
        y = np.empty((nvert, 3))
        for ch in range(3):
            num = bsum(vert, w * a[:, ch] * (c[:, ch] - B[view, ch]), nvert)
            den = bsum(vert, w * a[:, ch] ** 2, nvert)
            y[:, ch] = num / np.maximum(den, 1e-12)
        return y

    y = solve_y()
    for it in range(iterations):
        s1 = bsum(view, w, nv) + lam
        for ch in range(3):
            z = y[vert, ch]
            szz = bsum(view, w * z * z, nv) + lam
            sz = bsum(view, w * z, nv)
            szc = bsum(view, w * z * c[:, ch], nv) + lam          # prior a = 1
            sc = bsum(view, w * c[:, ch], nv)                     # prior b = 0
            det = szz * s1 - sz * sz
            ok = free & (det > 1e-12)
            A[ok, ch] = (szc * s1 - sz * sc)[ok] / det[ok]
            B[ok, ch] = (szz * sc - sz * szc)[ok] / det[ok]
        y = solve_y()
        r = np.linalg.norm(c - A[view] * y[vert] - B[view], axis=1)
        sc_ = max(1.4826 * float(np.median(r)), 0.5 / 255.0)
        w = 1.0 / (1.0 + (r / (2.5 * sc_)) ** 2)
    good = (A > 1e-6).all(axis=1)
    g = np.where(good[:, None], 1.0 / np.where(A > 1e-6, A, 1.0), 1.0)
    off = np.where(good[:, None], -B * g, 0.0)
    if opt.gain_anchor != GainAnchor.LARGEST:           # "mean": the weighted mean transform → identity
        wf = n_faces / n_faces.sum()
        gm = wf @ g
        om = wf @ off
        g = g / gm
        off = (off - om) / gm
    g = np.clip(g, 1.0 / opt.gain_limit, opt.gain_limit)
    o = np.clip(off * 255.0, -opt.colour_offset_limit, opt.colour_offset_limit)
    M = np.eye(3)[None] * g[:, None, :]
    return M, o


def _dilate(tex, mask, iterations):
    """Grow the covered texels by ``iterations`` rings: each new texel = mean of its covered
    8-neighbours.  Only the one-texel ring around the mask is touched per round."""
    import cv2

    tex = tex.astype(np.float32, copy=False)
    m = mask.astype(np.uint8)
    H, W = m.shape
    k = np.ones((3, 3), np.uint8)
    offs = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    for _ in range(int(iterations)):
        ring = (cv2.dilate(m, k) > 0) & (m == 0)
        r, c = np.nonzero(ring)
        if r.size == 0:
            break
        acc = np.zeros((r.size, tex.shape[2]), np.float32)
        n = np.zeros(r.size, np.float32)
        for dr, dc in offs:
            rr = np.clip(r + dr, 0, H - 1)
            cc = np.clip(c + dc, 0, W - 1)
            w = m[rr, cc].astype(np.float32)
            acc += tex[rr, cc] * w[:, None]
            n += w
        tex[r, c] = acc / np.maximum(n, 1.0)[:, None]
        m[r, c] = 1
    return tex, m > 0


# ----------------------------------------------------------------------------- baking
def bake_texture(mesh_with_uv, project, images: dict, size: int = 2048, options: TextureOptions | None = None,
                 progress: Callable[[float, str], bool | None] | None = None, masks=None) -> TextureResult:
    """Bake a texture for a UV-mapped mesh from the project's oriented photos.

    Parameters
    ----------
    mesh_with_uv : trimesh.Trimesh
        Mesh with per-vertex ``visual.uv`` (from :func:`uv_atlas`), object coordinates,
        face normals pointing towards the cameras.
    project : engine.project.Project
        Cameras and oriented images.
    images : dict
        ``{image id: (H, W, 3) or (H, W) array}``; an array may be a scaled copy of the photo
        (pixel coordinates are scaled by array size / camera size).
    size : int
        Texture side S in texels.
    options : TextureOptions
    progress : callable(fraction, message) → bool or None
    masks : mapping or callable, optional
        ``image id → (H, W) bool or None`` (True = object pixel), normally at the camera's full
        resolution; scaled by nearest neighbour to the image array.  Background pixels are
        never sampled (no bilinear tap touches one); None = no mask for that photo.

    Returns
    -------
    TextureResult

    Raises
    ------
    NoTextureViewsError
        No oriented image, or no image sees any face.
    """
    opt = options or TextureOptions()
    opt.validate()
    t0 = time.perf_counter()
    S = int(size)
    if S < 8:
        raise InputError("<options>", None, "size", f"{S}: texture size must be at least 8")
    V = np.asarray(mesh_with_uv.vertices, float)
    F = np.asarray(mesh_with_uv.faces, np.int64)
    UV = mesh_uv(mesh_with_uv)
    if len(F) == 0:
        raise DegenerateGeometryError("the mesh has no faces")
    views = _collect_views(project, images, masks)
    nv = len(views)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fnl = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.where(fnl > 0, fn / np.where(fnl > 0, fnl, 1.0), 0.0)
    # 1. scores, visibility, edges
    scores = np.zeros((len(F), nv))
    visible = np.zeros((len(F), nv), bool)
    all_near = np.zeros((len(F), nv), bool)
    edges = []
    for k, view in enumerate(views):
        report_progress(progress, 0.4 * k / nv, f"visibility in {view.id}")
        scores[:, k], visible[:, k], e, all_near[:, k] = _face_scores(view, V, F, fn, opt)
        edges.append(e)
    t_vis = time.perf_counter() - t0
    if not (scores > 0).any():
        raise NoTextureViewsError("no image sees any face of the mesh (check orientation and normals)")
    # 2. view selection.  The atlas splits vertices along chart cuts; neighbourhood (label
    # smoothing, levelling, seam blending) must see across them: use welded vertices.
    Vw, weld = np.unique(V, axis=0, return_inverse=True)
    Fw = np.asarray(weld).reshape(-1)[F]
    adj = _face_adjacency(Fw)
    label = _select_views(scores, adj, opt)
    report_progress(progress, 0.45, "rasterising the UV atlas")
    # 3. texel rasterisation
    t1 = time.perf_counter()
    tri = np.stack([UV[F][..., 0] * S, (1.0 - UV[F][..., 1]) * S], axis=-1)
    pix, fi, bary = rasterize_triangles(tri, (S, S), bary_dtype=np.float32)
    # one face per texel (texels on shared edges are reported by both faces: keep the last)
    owner = np.full(S * S, -1, np.int64)
    owner[pix] = np.arange(len(pix))
    keep = owner[pix] == np.arange(len(pix))
    pix, fi, bary = pix[keep], fi[keep], bary[keep]
    del owner, keep
    # texel points by barycentric interpolation about a local origin: the float32 barycentrics
    # sum to 1 only to ~6e-8, which times survey-sized coordinates (5.5e6 m) would be 0.3 m
    X = np.empty((len(pix), 3))
    c0 = V.mean(axis=0)
    Vl = V - c0
    for s0 in range(0, len(pix), 1_000_000):
        sl = slice(s0, s0 + 1_000_000)
        X[sl] = np.einsum("ij,ijk->ik", bary[sl].astype(np.float64), Vl[F[fi[sl]]]) + c0
    t_raster = time.perf_counter() - t1
    # 5. levelling: per view c' = M c + o
    t1 = time.perf_counter()
    seen = label >= 0
    n_faces = np.bincount(label[seen], minlength=nv).astype(float)
    Mc = np.tile(np.eye(3), (nv, 1, 1))
    oc = np.zeros((nv, 3))
    if opt.levelling != Levelling.NONE and nv > 1:
        samples = _seam_samples(views, edges, Vw, Fw, label, opt)
        if opt.levelling == Levelling.GAIN:
            Mc = np.eye(3)[None] * _level_gains(samples, n_faces, opt)[:, None, :]
        else:  # Levelling.COLOUR (validated)
            Mc, oc = _level_colour(samples, n_faces, opt)
        n_samples = int(len(samples[0]))
    else:
        n_samples = 0
    identity = [bool(np.allclose(Mc[k], np.eye(3)) and np.allclose(oc[k], 0.0)) for k in range(nv)]
    g32 = [np.diag(Mc[k]).astype(np.float32) for k in range(nv)]      # the transforms are diagonal
    o32 = [oc[k].astype(np.float32) for k in range(nv)]

    def levelled(k, c):
        if identity[k]:
            return c
        c *= g32[k]
        c += o32[k]
        return c
    t_level = time.perf_counter() - t1
    # 6. per-vertex view weights (fraction of incident faces per view, widened by blend_rings)
    t1 = time.perf_counter()
    if opt.blend_seams:
        from scipy import sparse
        rows = Fw[seen].ravel()
        cols = np.repeat(label[seen], 3)
        Wv = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(Vw), nv))
        if opt.blend_rings > 1:
            e = np.concatenate([Fw[:, [0, 1]], Fw[:, [1, 2]], Fw[:, [2, 0]]])
            Av = sparse.csr_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                                   shape=(len(Vw), len(Vw)))
            Av.data[:] = 1.0
            Av = Av + sparse.identity(len(Vw), format="csr")
            Av = sparse.diags(1.0 / np.asarray(Av.sum(axis=1)).ravel()) @ Av
            rs = np.asarray(Wv.sum(axis=1)).ravel()
            Wv = sparse.diags(1.0 / np.where(rs > 0, rs, 1.0)) @ Wv
            for _ in range(opt.blend_rings - 1):
                Wv = Av @ Wv
        rs = np.asarray(Wv.sum(axis=1)).ravel()
        Wv = sparse.diags(1.0 / np.where(rs > 0, rs, 1.0)) @ Wv
        Wv = Wv.tocsc()
    t_prep = time.perf_counter() - t1
    # 4. sampling: the blend of the views, each sample only where clean (no edge, no mask)
    t1 = time.perf_counter()
    margin = opt.edge_margin_px
    acc = np.zeros((len(pix), 3), np.float32)
    wsum = np.zeros(len(pix), np.float32)
    best_ok = np.zeros(len(pix), bool)
    forced_idx, forced_col = [], []                 # the chosen view's samples that are only near an edge
    tlab = label[fi]
    CH = 1_000_000
    for k, view in enumerate(views):
        report_progress(progress, 0.5 + 0.4 * k / nv, f"sampling {view.id}")
        if opt.blend_seams:
            col = np.asarray(Wv[:, k].todense()).ravel()
            face_k = (col[Fw] > 0).any(axis=1) & visible[:, k] & seen
            sel = np.nonzero(face_k[fi])[0]
            wk = np.einsum("ij,ij->i", bary[sel], col[Fw[fi[sel]]])
            good_w = wk > 1e-6
            sel, wk = sel[good_w], wk[good_w]
        else:
            sel = np.nonzero(tlab == k)[0]
            wk = np.ones(len(sel))
        if sel.size == 0:
            continue
        for s0 in range(0, sel.size, CH):
            ss = sel[s0:s0 + CH]
            u, v, dep = view.pixels(X[ss])
            c, ok = _bilinear(view.image, u, v)
            hard, near = _edge_state(edges[k], u, v, margin, dep)
            own = tlab[ss] == k
            fm = ok & near & ~hard & own
            ok &= ~(hard | near)
            c = levelled(k, c)
            w = (wk[s0:s0 + CH] * ok).astype(np.float32)
            acc[ss] += w[:, None] * c
            wsum[ss] += w
            best_ok[ss] |= ok & own
            if fm.any():
                forced_idx.append(ss[fm])
                forced_col.append(c[fm])
    # fallback: texels no blended view could sample cleanly take the next views of their face
    # by score (up to 4 ranks; views where all the face's sample points are near an edge are
    # skipped); texels no view samples cleanly take their chosen view anyway ("forced")
    rem = np.nonzero((wsum <= 0) & (tlab >= 0))[0]
    n_ranks = min(nv, 4)
    if rem.size and nv > 1:
        order = np.argsort(-scores, axis=1, kind="stable")[:, :n_ranks]
        for r in range(n_ranks):
            if rem.size == 0:
                break
            vk = order[fi[rem], r]
            okv = (scores[fi[rem], vk] > 0) & (vk != tlab[rem]) & ~all_near[fi[rem], vk]
            for k in np.unique(vk[okv]):
                idx = rem[okv & (vk == k)]
                u, v, dep = views[k].pixels(X[idx])
                c, ok = _bilinear(views[k].image, u, v)
                hard, near = _edge_state(edges[k], u, v, margin, dep)
                ok &= ~(hard | near)
                acc[idx[ok]] = levelled(k, c[ok])
                wsum[idx[ok]] = 1.0
            rem = rem[wsum[rem] <= 0]
    forced = np.zeros(len(pix), bool)
    if forced_idx:
        fidx = np.concatenate(forced_idx)
        fcol = np.concatenate(forced_col)
        m = wsum[fidx] <= 0
        fidx, fcol = fidx[m], fcol[m]
        acc[fidx] = fcol
        wsum[fidx] = 1.0
        forced[fidx] = True
    del forced_idx, forced_col
    t_sample = time.perf_counter() - t1
    good = wsum > 0
    tex = np.zeros((S * S, 3), np.float32)
    tex[:] = np.asarray(opt.fill_color, np.float32)
    tex[pix[good]] = acc[good] / wsum[good, None]
    coverage = np.zeros(S * S, bool)
    coverage[pix] = True
    # the padding grows from the sampled texels (and those of unseen faces, fill colour) into the
    # unsampled texels of seen faces and around the charts
    filled = np.zeros(S * S, bool)
    filled[pix[good | (tlab < 0)]] = True
    tex = tex.reshape(S, S, 3)
    t1 = time.perf_counter()
    tex, grown = _dilate(tex, filled.reshape(S, S), opt.padding)
    t_pad = time.perf_counter() - t1
    tex[~grown & ~coverage.reshape(S, S)] = 0.0
    texture = np.clip(np.round(tex), 0, 255).astype(np.uint8)
    seam_edges = int(np.sum((label[adj[:, 0]] != label[adj[:, 1]]))) if len(adj) else 0
    n_tex = max(len(pix), 1)
    n_best = int(best_ok.sum())
    n_forced = int(forced.sum())
    n_unsampled = int((~good).sum())
    n_fallback = len(pix) - n_best - n_forced - n_unsampled
    stats = {"faces": int(len(F)), "faces_textured": int(seen.sum()), "faces_unseen": int((~seen).sum()),
             "faces_per_view": {views[k].id: int(n_faces[k]) for k in range(nv)},
             "seam_edges": seam_edges, "edges": int(len(adj)),
             "texels_covered": int(len(pix)), "coverage": float(len(pix)) / (S * S),
             "texels_unsampled": n_unsampled, "texels_best": n_best, "texels_fallback": n_fallback,
             "texels_forced": n_forced,
             "texels_best_share": n_best / n_tex, "texels_fallback_share": n_fallback / n_tex,
             "texels_forced_share": n_forced / n_tex, "texels_unsampled_share": n_unsampled / n_tex,
             "levelling": str(opt.levelling), "levelling_samples": n_samples,
             "views_masked": int(sum(v.mask is not None for v in views)),
             "time_visibility_s": t_vis, "time_raster_s": t_raster, "time_levelling_s": t_level,
             "time_blend_weights_s": t_prep, "time_sampling_s": t_sample, "time_padding_s": t_pad,
             "time_total_s": time.perf_counter() - t0}
    report_progress(progress, 1.0, f"texture {S}×{S}: {seen.sum()} of {len(F)} faces textured")
    transforms = {views[k].id: {"matrix": Mc[k].tolist(), "offset": oc[k].tolist()} for k in range(nv)}
    return TextureResult(texture=texture, face_view=label.astype(np.int64), view_ids=[v.id for v in views],
                         coverage=coverage.reshape(S, S),
                         gains={views[k].id: np.diag(Mc[k]).tolist() for k in range(nv)},
                         stats=stats, colour_transforms=transforms)
