"""Dense surface reconstruction: stereo pairs → epipolar images → SGM disparity → depth maps → fused cloud.

Theory
------
* Seed 1458-1462 (digital orthophoto from a stereo pair): the horizontal parallaxes of *all*
  points of the overlap are measured by matching, the homologous image coordinates
  ``(x', y', x'', y'')`` are intersected to ``X, Y, Z`` and the matching window is moved pixel
  by pixel along the image row — here a semi-global matcher on normal-case images.
* Seed 1573-1623 (epipolar geometry, the normal case and the search interval for a height
  range Δz): the pair is transformed to the normal case by :mod:`engine.orientation.epipolar`, where
  homologous points share the row and the search interval is a disparity range
  ``[d_min, d_max]`` taken from the sparse points (or a depth range).
* Seed 1338-1423 (image correlation, NCC, subpixel peak by a 2nd-degree polynomial): the
  optional refinement of the SGM disparity fits a parabola through the NCC at ``d−1, d, d+1``.
* Seed 9-50 (collinearity, intersection of a stereo pair): in the normal case the intersection
  is closed form, depth ``D = f·B/d`` along the common axis, ``X = X01 + (D/f)·R·(x', y', −f)``.
* Seed 1492-1572 (SfM/IBMR workflow: sparse cloud → oriented images → *dense cloud*).

Pipeline (:func:`dense_reconstruct`), details and numbers in docs/dense.md
-----------------------------------------------------------------------
1. :func:`select_pairs` scores every pair of oriented images by base-to-distance ratio,
   view-angle difference and overlap on the sparse points; each image keeps its best
   ``pairs_per_image`` partners.
2. :func:`match_pair` resamples both photos (downscaled to ``max_image_size``) into the normal
   case, runs OpenCV StereoSGBM left→right *and* right→left (by mirroring), keeps disparities
   that pass the left–right consistency check, optionally refines them by an NCC parabola and
   turns them into a depth map of *each* image of the pair (depth along its own viewing axis,
   in its own — downscaled, distorted — pixel geometry).
3. :func:`filter_depth_map` removes, per depth map, the pixels near depth discontinuities
   (relative depth range in a small window) and near the border of large invalid regions
   (silhouettes against an empty background, mask borders), where SGM leaves "fattened"
   foreground depths with background colours.
4. :func:`fuse_depth_maps` re-projects every depth pixel into the other depth maps, keeps it
   when ≥ N maps agree both geometrically (relative depth tolerance) and photometrically (NCC of
   a small window warped into the other photo); N = ``min_views`` where the block allows it
   (per image ``min(min_views, max(2, 1 + neighbour depth maps))``); averages the agreeing
   depths along the ray, colours it from the photos, gives it a normal from the depth-map
   gradient (oriented towards the camera) and a confidence in [0, 1].

Masks (``dense_reconstruct(..., masks=...)``, True = object pixel at the photo's full
resolution): masked pixels are invalid for matching (set invalid in the rectified windows before
SGBM) and get no depth, so they never enter the fusion.

Depth-map geometry: for image ``i`` with a camera of ``W × H`` px and ``s = min(1,
max_image_size / max(W, H))`` the depth map is ``round(s·W) × round(s·H)`` and belongs to the
scaled camera of :func:`scaled_camera` (``f, cx, cy, b1, b2`` times ``s``; distortion
coefficients unchanged since they act on normalised coordinates).  ``depth[r, c]`` is the depth
of the pixel centred at ``(c + 0.5, r + 0.5)`` of that camera, NaN where unknown.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, asdict, replace
from enum import StrEnum
from typing import TYPE_CHECKING, Mapping

import numpy as np

from ..progress import report as report_progress
from ..geometry.camera import Camera
from ..geometry.collinearity import project_with_depth, rays_from_pixels
from ..errors import DegenerateGeometryError, TooFewPointsError
from ..options import check as _check, check_int, check_real, enum_option, is_int
from ..pointcloud import PointCloud

if TYPE_CHECKING:  # the epipolar module (scipy) is imported where it is used: light option imports
    from ..orientation.epipolar import Rectification

__all__ = ["DenseOptions", "SGBMMode", "Refine", "PairCandidate", "select_pairs", "scaled_camera", "downscale_image",
           "PairMatch", "match_pair", "DepthMap", "filter_depth_map", "effective_min_views", "fuse_depth_maps",
           "voxel_downsample",
           "DenseResult", "dense_reconstruct", "sparse_visibility", "NoStereoPairsError"]


class NoStereoPairsError(DegenerateGeometryError):
    """No pair of oriented images passes the pair-selection criteria (no dense cloud possible)."""


# =============================================================================== options
class SGBMMode(StrEnum):
    """OpenCV StereoSGBM mode (``cv2.STEREO_SGBM_MODE_*``)."""

    SGBM = "sgbm"        #: 5 path directions (OpenCV's default)
    HH = "hh"            #: full 8 directions (Hirschmüller's original; more memory)
    THREE_WAY = "3way"   #: 3-way parallel variant (faster, slightly noisier)


class Refine(StrEnum):
    """Subpixel refinement of the SGM disparities."""

    NONE = "none"        #: SGBM's own 1/16 px parabola
    NCC = "ncc"          #: NCC parabola through d−1, d, d+1 (seed 1390-1400)


@dataclass
class DenseOptions:
    """Options of the dense reconstruction (all lengths in object units, angles in degrees).

    Pair selection (:func:`select_pairs`)
        ``base_ratio_min``/``base_ratio_max``: window of the base-to-distance ratio ``B/D``;
        ``base_ratio_opt``: preferred ratio; ``max_angle_deg``: largest angle between the two
        viewing directions; ``min_common_points``: sparse points seen in both;
        ``pairs_per_image``: partners kept per image.
    Matching (:func:`match_pair`)
        ``max_image_size``: longest image side used for matching (images are downscaled, never
        upscaled; None = full size); ``depth_range``: ``(D_min, D_max)`` overriding the
        disparity range from the sparse points; ``disparity_margin_px`` and
        ``disparity_margin_rel`` (fraction of the sparse disparity spread, and of the median
        disparity) widen that range; ``block_size``, ``p1``, ``p2`` (None = ``8·b²`` and
        ``32·b²``), ``uniqueness``, ``speckle_window``, ``speckle_range``, ``sgbm_mode``
        (:class:`SGBMMode`) of OpenCV StereoSGBM; ``min_texture``: smallest grey-value
        standard deviation in the block around a pixel (textureless pixels, where SGM only
        propagates its smoothness prior, are dropped); ``lr_check`` and
        ``lr_tolerance_px``: left–right consistency; ``refine`` (:class:`Refine`): ``"none"``
        (SGBM's own 1/16 px parabola) or ``"ncc"`` (NCC parabola of seed 1390-1400,
        ``ncc_half_size``); ``max_rectified_size``: cap on the rectified window side (px);
        ``max_disparities``: cap on the disparity search range (px) — beyond it the range is
        taken from the 5th–95th percentile of the sparse disparities and then centred on their
        median (SGM time and memory grow linearly with the range).
    Depth-map filter (:func:`filter_depth_map`)
        ``edge_filter_px`` and ``edge_depth_rel``: a pixel is dropped when the depths in its
        ``(2·edge_filter_px + 1)²`` window span more than ``edge_depth_rel`` relative
        (``D_max / D_min − 1``); ``silhouette_erode_px``: pixels within that distance of an
        invalid region at least ``(2·silhouette_erode_px + 1)`` px wide (empty background, mask)
        are dropped.  0 switches a filter off.
    Fusion (:func:`fuse_depth_maps`)
        ``min_views``: depth maps that must agree (the reference included); per reference image
        the fusion requires ``N = min(min_views, max(2, 1 + n))`` with ``n`` its neighbour depth
        maps (so 3 falls back to 2 on a two-image block; ``min_views = 1`` keeps single-view
        depths);
        ``depth_tolerance``: relative depth agreement ``|D − D'| ≤ tol·D``;
        ``photo_ncc_min``: a geometrically agreeing view also has to agree photometrically: the
        NCC of the grey ``3 × 3`` window (samples ``photo_step_px`` apart) of the reference
        pixel and of the same window warped into the other photo must reach it (None = no
        photometric check); ``photo_flat_std``: grey-level std that regularises the NCC
        denominator, so that flat (textureless, e.g. background) windows score ≈ 0;
        ``voxel_size``: optional voxel down-sampling of the fused cloud;
        ``normal_smoothing_px``: half size of the depth smoothing before the normals;
        ``sigma_disparity_px``: a-priori disparity precision for the point σ.
    """

    max_image_size: int | None = 1600   #: longest photo side used for matching [px] (None = full size)
    pairs_per_image: int = 2            #: stereo partners kept per image
    base_ratio_min: float = 0.08        #: smallest base-to-distance ratio B/D of a pair
    base_ratio_max: float = 0.6         #: largest B/D of a pair
    base_ratio_opt: float = 0.25        #: preferred B/D (pair score)
    max_angle_deg: float = 40.0         #: largest angle between the two viewing directions [deg]
    min_common_points: int = 8          #: sparse points a pair must share
    depth_range: tuple | None = None    #: (D_min, D_max) search depths instead of the sparse points
    disparity_margin_px: float = 8.0    #: disparity range widened by this [px]
    disparity_margin_rel: float = 0.15  #: ... and by this fraction of the sparse spread / median disparity
    block_size: int = 5                 #: SGBM block size [px], odd
    p1: int | None = None               #: SGBM smoothness penalty P1 (None = 8·block²)
    p2: int | None = None               #: SGBM smoothness penalty P2 (None = 32·block²)
    uniqueness: int = 5                 #: SGBM uniqueness ratio [%]
    speckle_window: int = 100           #: SGBM speckle filter window [px]
    speckle_range: int = 2              #: SGBM speckle filter disparity range
    sgbm_mode: SGBMMode = SGBMMode.SGBM  #: StereoSGBM mode
    min_texture: float = 1.0            #: smallest grey std in the block (0–255 scale); lower = dropped
    lr_check: bool = True               #: keep only disparities that pass the left–right check
    lr_tolerance_px: float = 1.0        #: left–right agreement [px]
    refine: Refine = Refine.NONE        #: subpixel refinement
    ncc_half_size: int = 3              #: half window of the NCC refinement [px]
    max_rectified_size: int = 4096      #: cap on the rectified window side [px]
    max_disparities: int = 256          #: cap on the disparity search range [px]
    min_views: int = 3                  #: depth maps that must agree on a fused point (≥ 2 kept where fewer exist)
    depth_tolerance: float = 0.01       #: relative depth agreement in the fusion
    photo_ncc_min: float | None = 0.5   #: smallest NCC of a view agreeing photometrically (None = no check)
    photo_step_px: int = 1              #: spacing of the 3 × 3 NCC samples [depth-map px]
    photo_flat_std: float = 1.0         #: grey std regularising the NCC (flat windows score ≈ 0) [0–255]
    edge_filter_px: int = 1             #: half window of the depth-discontinuity filter [px] (0 = off)
    edge_depth_rel: float = 0.02        #: relative depth range in that window above which a pixel is dropped
    silhouette_erode_px: int = 2        #: depths this close to a wide invalid region / mask border dropped [px]
    voxel_size: float | None = None     #: voxel down-sampling of the fused cloud [object units] (None = off)
    normal_smoothing_px: int = 2        #: half size of the depth smoothing before the normals [px]
    sigma_disparity_px: float = 0.3     #: a-priori disparity precision for the point σ [px]
    max_pixels: int = 100_000_000       #: largest depth map [pixels]; a larger one is refused before matching
    bias_correction: bool = True        #: correct each pair's disparities by a smooth field fitted to the tie points
    bias_min_points: int = 30           #: tie points a pair needs for that correction (fewer: none)

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["depth_range"] is not None:
            d["depth_range"] = [float(v) for v in d["depth_range"]]
        for k in ("sgbm_mode", "refine"):
            d[k] = str(d[k])
        return d

    def validate(self) -> None:
        """Raise ``InputError("<dense options>", None, field, problem)`` for a bad value (wrong
        type, NaN, ±inf, out of range, min ≥ max); the choices become their enums."""
        o = "dense options"

        def integer(name, lo, hi=None, none=False):
            check_int(self, o, name, lo, hi, none)

        def real(name, lo=None, lo_open=False, hi=None, hi_open=False, none=False):
            check_real(self, o, name, lo, hi, lo_open, hi_open, none)

        integer("max_image_size", 32, none=True)
        integer("pairs_per_image", 1)
        _check(is_int(self.block_size) and 1 <= self.block_size <= 255 and self.block_size % 2 == 1, o, "block_size",
               f"{self.block_size}: must be odd and ≥ 1")
        for name in ("base_ratio_min", "base_ratio_max", "base_ratio_opt"):
            real(name, 0, lo_open=True)
        _check(self.base_ratio_min < self.base_ratio_max, o, "base_ratio_min",
               f"need 0 < base_ratio_min < base_ratio_max (got {self.base_ratio_min}, {self.base_ratio_max})")
        real("max_angle_deg", 0, lo_open=True, hi=180)
        integer("min_common_points", 1)
        real("disparity_margin_px", 0)
        real("disparity_margin_rel", 0)
        integer("p1", 0, none=True)
        integer("p2", 0, none=True)
        integer("uniqueness", 0, 100)
        integer("speckle_window", 0)
        integer("speckle_range", 0)
        self.sgbm_mode = enum_option(SGBMMode, self.sgbm_mode, o, "sgbm_mode")
        real("min_texture", 0)
        _check(isinstance(self.lr_check, (bool, np.bool_)), o, "lr_check", f"{self.lr_check!r}: expected True/False")
        real("lr_tolerance_px", 0)
        self.refine = enum_option(Refine, self.refine, o, "refine")
        integer("ncc_half_size", 1, 64)
        integer("max_rectified_size", 32, 65536)
        integer("max_disparities", 16, 4096)
        integer("min_views", 1)
        real("depth_tolerance", 0, lo_open=True)
        real("photo_ncc_min", -1, hi=1, none=True)
        integer("photo_step_px", 1, 16)
        real("photo_flat_std", 0)
        integer("edge_filter_px", 0, 64)
        real("edge_depth_rel", 0, lo_open=True)
        integer("silhouette_erode_px", 0, 64)
        real("voxel_size", 0, lo_open=True, none=True)
        integer("normal_smoothing_px", 0, 64)
        real("sigma_disparity_px", 0, lo_open=True)
        integer("max_pixels", 1)
        _check(isinstance(self.bias_correction, (bool, np.bool_)), o, "bias_correction",
               f"{self.bias_correction!r}: expected True/False")
        integer("bias_min_points", 3)
        if self.depth_range is not None:
            try:
                ok = len(self.depth_range) == 2 and all(0 < float(v) < float("inf") for v in self.depth_range)
                ok = ok and float(self.depth_range[0]) < float(self.depth_range[1])
            except (TypeError, ValueError):
                ok = False
            _check(ok, o, "depth_range", f"{self.depth_range!r}: expected (D_min, D_max), 0 < D_min < D_max")

    def check_size(self, cameras) -> None:
        """Refuse depth maps larger than :attr:`max_pixels` before any is computed.

        ``cameras``: the cameras of the images to match (their ``width``, ``height`` [px]); a
        depth map has the photo's size scaled to :attr:`max_image_size`.

        Raises
        ------
        InputError
            ``<dense options>: max_pixels:`` with the estimate.
        """
        for cam in cameras:
            W, H = float(cam.width), float(cam.height)
            s = 1.0 if self.max_image_size is None else min(1.0, self.max_image_size / max(W, H, 1.0))
            n = W * H * s * s
            _check(n <= self.max_pixels, "dense options", "max_pixels",
                   f"a depth map of camera {cam.id} would have {n:.3g} pixels ({W * s:.0f} × {H * s:.0f}) "
                   f"> {self.max_pixels}: lower the dense image size or raise max_pixels")


_SGBM_MODES = {SGBMMode.SGBM: "STEREO_SGBM_MODE_SGBM", SGBMMode.HH: "STEREO_SGBM_MODE_HH",
               SGBMMode.THREE_WAY: "STEREO_SGBM_MODE_SGBM_3WAY"}




# =========================================================================== geometry helpers
def scaled_camera(cam: Camera, scale: float) -> Camera:
    """The camera of an image resampled by ``scale`` (pixel ``u' = s·u``, corner origin).

    ``f, cx, cy, b1, b2`` scale with ``s``; the distortion coefficients act on normalised
    coordinates and are unchanged; the frame is ``round(s·W) × round(s·H)``.
    """
    s = float(scale)
    if s == 1.0:
        return cam
    return replace(cam, id=f"{cam.id}@{s:.4g}", width=int(round(cam.width * s)), height=int(round(cam.height * s)),
                   f=cam.f * s, cx=cam.cx * s, cy=cam.cy * s, b1=cam.b1 * s, b2=cam.b2 * s,
                   pixel_size_mm=None if cam.pixel_size_mm is None else cam.pixel_size_mm / s)


def _scale_of(cam: Camera, max_size) -> float:
    if max_size is None:
        return 1.0
    return min(1.0, float(max_size) / max(cam.width, cam.height))


def downscale_image(image: np.ndarray, scale: float, out_size: tuple[int, int] | None = None) -> np.ndarray:
    """Resample an image by ``scale`` keeping the pixel-corner convention exact.

    Output pixel centre ``(c' + 0.5)/s`` maps to input position ``c`` exactly (an affine warp,
    not ``cv2.resize``, whose rounding of the size changes the scale), after a Gaussian
    anti-alias blur of σ = 0.5/s input px.  ``out_size = (W', H')`` defaults to the rounded
    scaled size.  float32 output (uint8 input stays uint8).
    """
    import cv2

    img = np.asarray(image)
    s = float(scale)
    H, W = img.shape[:2]
    Wn, Hn = out_size if out_size is not None else (int(round(W * s)), int(round(H * s)))
    if s == 1.0 and (Wn, Hn) == (W, H):
        return img
    work = img.astype(np.float32)
    if s < 1.0:
        sig = 0.5 / s
        work = cv2.GaussianBlur(work, (0, 0), sigmaX=sig, sigmaY=sig, borderType=cv2.BORDER_REFLECT)
    # dst → src: c = (c' + 0.5)/s − 0.5
    M = np.array([[1.0 / s, 0.0, 0.5 / s - 0.5], [0.0, 1.0 / s, 0.5 / s - 0.5]])
    out = cv2.warpAffine(work, M, (Wn, Hn), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    if img.dtype == np.uint8:
        return np.clip(np.round(out), 0, 255).astype(np.uint8)
    return out


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    return img.astype(np.float32)


def _project(cam: Camera, R, X0, X):
    """Measured pixels ``(N, 2)`` and depth along the viewing axis ``(N,)`` (> 0 in front)."""
    xy, dz = project_with_depth(X, R, X0, cam.f)
    D = -dz
    uv = cam.photo_to_pixel_distorted(xy)
    uv[~(D > 0)] = np.nan
    return uv, D


def _pixel_grid(cam: Camera) -> np.ndarray:
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    return np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5]).astype(float)


# =========================================================================== pair selection
def sparse_visibility(project) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Sparse object points and, per oriented image, the indices of the points it sees.

    Points = every project point with known XYZ.  An image "sees" a point if it has an
    observation of it; images without any observation (e.g. a project with oriented images and
    a point list only) see every point that projects into the frame in front of the camera.

    Returns
    -------
    XYZ : (N, 3) array
    seen : dict image id → sorted index array into ``XYZ``
    """
    ids = [k for k, p in project.points.items() if p.XYZ is not None and np.all(np.isfinite(p.XYZ))]
    index = {k: i for i, k in enumerate(ids)}
    XYZ = np.array([project.points[k].XYZ for k in ids], float).reshape(-1, 3)
    seen: dict[str, set] = {k: set() for k, im in project.images.items() if im.oriented}
    for o in project.observations:
        if o.image in seen and o.point in index:
            seen[o.image].add(index[o.point])
    out = {}
    for iid, s in seen.items():
        if not s and len(XYZ):
            im = project.images[iid]
            cam = project.camera_of(iid)
            uv, D = _project(cam, im.R(), im.X0, XYZ)
            s = set(np.nonzero((D > 0) & cam.in_frame(np.nan_to_num(uv, nan=-1.0)))[0].tolist())
        out[iid] = np.array(sorted(s), dtype=np.int64)
    return XYZ, out


@dataclass
class PairCandidate:
    """A scored stereo pair (``left`` = reference image of the rectification).

    ``base`` (object units), ``distance`` (median depth of the common points), ``base_ratio``
    = base/distance, ``angle_deg`` between the viewing directions, ``n_common`` sparse points
    seen in both, ``overlap`` = n_common / min(points seen by either), ``score`` (see
    :func:`select_pairs`), ``selected``, and the reason a pair was rejected.
    """

    left: str
    right: str
    base: float
    distance: float
    base_ratio: float
    angle_deg: float
    n_common: int
    overlap: float
    score: float
    selected: bool = False
    reason: str = ""

    def to_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in asdict(self).items()}


def select_pairs(project, options: DenseOptions | None = None) -> list[PairCandidate]:
    """Score all pairs of oriented images and select each image's best partners.

    For images ``i, j`` with projection centres ``X0i, X0j``, viewing directions
    ``z_i = −R_i[:, 2]`` and sparse point sets ``S_i, S_j`` (:func:`sparse_visibility`):

    * common points ``C = S_i ∩ S_j`` (frustum overlap on the sparse cloud), ``n = |C|``,
      overlap ``o = n / min(|S_i|, |S_j|)``;
    * distance ``D`` = median over ``C`` of the mean depth of the point in both images, base
      ``B = |X0j − X0i|``, ratio ``r = B/D`` (seed 146-181: ``m_Z = (h/b)·m_s·m_p``, the
      height precision grows with the base; the matching gets harder with it);
    * view angle ``θ = ∠(z_i, z_j)``.

    A pair is eligible if ``base_ratio_min ≤ r ≤ base_ratio_max``, ``θ ≤ max_angle_deg`` and
    ``n ≥ min_common_points``; its score is ::

        score = o · exp(−ln²(r / r_opt) / (2 · 0.5²)) · cos θ

    (a log-normal preference for ``r_opt = base_ratio_opt``).  If the project has no sparse
    points but ``depth_range`` is set, ``D`` is the middle of the range and the overlap is
    the fraction of a 9×9 pixel grid of image ``i`` at depth ``D`` that falls into image
    ``j``.  Each image keeps its ``pairs_per_image`` best eligible partners; the union of those
    pairs is ``selected``.  The image listed first in the project is the pair's ``left``.

    Returns
    -------
    list of PairCandidate (every pair, selected ones marked), sorted by descending score.
    """
    opt = options or DenseOptions()
    ids = [k for k, im in project.images.items() if im.oriented]
    XYZ, seen = sparse_visibility(project)
    cands = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            i, j = ids[a], ids[b]
            Ii, Ij = project.images[i], project.images[j]
            Ri, Rj = Ii.R(), Ij.R()
            B = float(np.linalg.norm(np.asarray(Ij.X0) - Ii.X0))
            cosang = float(np.clip(Ri[:, 2] @ Rj[:, 2], -1, 1))
            ang = float(np.degrees(np.arccos(cosang)))
            common = np.intersect1d(seen[i], seen[j])
            n = int(len(common))
            if n:
                P = XYZ[common]
                Di = -(P - Ii.X0) @ Ri[:, 2]
                Dj = -(P - Ij.X0) @ Rj[:, 2]
                D = float(np.median(0.5 * (Di + Dj)))
                o = n / max(1, min(len(seen[i]), len(seen[j])))
            elif opt.depth_range is not None and len(XYZ) == 0:
                D = float(np.mean(opt.depth_range))
                o = _grid_overlap(project, i, j, D)
                n = opt.min_common_points if o > 0 else 0
            else:
                D, o = float("nan"), 0.0
            r = B / D if D > 0 else float("nan")
            reason = ""
            if not n >= opt.min_common_points:
                reason = f"{n} common sparse points < {opt.min_common_points}"
            elif not (opt.base_ratio_min <= r <= opt.base_ratio_max):
                reason = f"base/distance {r:.3f} outside [{opt.base_ratio_min}, {opt.base_ratio_max}]"
            elif ang > opt.max_angle_deg:
                reason = f"view angle {ang:.1f}° > {opt.max_angle_deg}°"
            else:
                bx = (np.asarray(Ij.X0) - Ii.X0) / max(B, 1e-300)
                zm = Ri[:, 2] + Rj[:, 2]
                zm /= max(np.linalg.norm(zm), 1e-300)
                if np.linalg.norm(zm - bx * (bx @ zm)) < np.sin(np.radians(10.0)):
                    reason = "base along the viewing direction (no normal case)"
            score = 0.0 if reason else o * np.exp(-np.log(r / opt.base_ratio_opt) ** 2 / 0.5) * cosang
            cands.append(PairCandidate(i, j, B, D, r, ang, n, float(o), float(score), False, reason))
    for iid in ids:
        mine = [c for c in cands if (c.left == iid or c.right == iid) and not c.reason]
        mine.sort(key=lambda c: -c.score)
        for c in mine[:max(0, opt.pairs_per_image)]:
            c.selected = True
    cands.sort(key=lambda c: (-c.score, c.left, c.right))
    return cands


def _grid_overlap(project, i, j, D) -> float:
    ci, cj = project.camera_of(i), project.camera_of(j)
    Ii, Ij = project.images[i], project.images[j]
    g = np.linspace(0.05, 0.95, 9)
    uv = np.array([[a * ci.width, b * ci.height] for b in g for a in g])
    X = Ii.X0 + D * rays_from_pixels(ci, Ii.R(), uv)
    uvj, Dj = _project(cj, Ij.R(), Ij.X0, X)
    return float(np.mean((Dj > 0) & cj.in_frame(np.nan_to_num(uvj, nan=-1.0))))


# =============================================================================== matching
@dataclass
class PairMatch:
    """Result of matching one normal-case pair (:func:`match_pair`).

    ``rect`` is the rectification (of the *scaled* cameras); the left window covers rectified
    pixels ``[u0_left, u0_left + width) × [v0, v0 + height)``, the right one starts at
    ``u0_right``.  ``disp_left[y, x]`` is the disparity ``d = u1' − u2'`` (rectified px) of the
    left window pixel ``(x, y)``, ``disp_right`` that of the right window pixel (NaN =
    invalid).  ``stats``: counts and the disparity range used.
    """

    rect: Rectification
    u0_left: float
    u0_right: float
    v0: float
    disp_left: np.ndarray = field(repr=False)
    disp_right: np.ndarray = field(repr=False)
    stats: dict = field(default_factory=dict)


def _border_points(cam: Camera, n: int = 48) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    W, H = float(cam.width), float(cam.height)
    return np.concatenate([np.column_stack([t * W, np.zeros(n)]), np.column_stack([t * W, np.full(n, H)]),
                           np.column_stack([np.zeros(n), t * H]), np.column_stack([np.full(n, W), t * H])])


def _rect_extent(rect: Rectification, which: int):
    from ..orientation.epipolar import rectify_points
    cam = rect.cam1 if which == 1 else rect.cam2
    p = rectify_points(rect, _border_points(cam), which, distorted=True)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 8:
        raise DegenerateGeometryError("an image does not map into the normal case (rays behind the common frame)")
    return p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()


def _sample_rectified(image: np.ndarray, rect: Rectification, which: int, u0: float, v0: float,
                      width: int, height: int):
    """Image ``which`` resampled onto rectified pixels ``(u0 + x + 0.5, v0 + y + 0.5)`` (bilinear).

    Uses :func:`engine.orientation.epipolar.unrectify_points` (rectified → measured pixel through the
    camera model), then ``cv2.remap``; returns (float32 image, bool valid mask).
    """
    import cv2

    from ..orientation.epipolar import unrectify_points
    y, x = np.mgrid[0:height, 0:width]
    uv_r = np.column_stack([u0 + x.ravel() + 0.5, v0 + y.ravel() + 0.5])
    src = unrectify_points(rect, uv_r, which, distorted=True)
    cam = rect.cam1 if which == 1 else rect.cam2
    ok = np.isfinite(src).all(axis=1)
    ok &= (src[:, 0] >= 0) & (src[:, 0] <= cam.width) & (src[:, 1] >= 0) & (src[:, 1] <= cam.height)
    mx = np.where(ok, src[:, 0] - 0.5, -10).astype(np.float32).reshape(height, width)
    my = np.where(ok, src[:, 1] - 0.5, -10).astype(np.float32).reshape(height, width)
    out = cv2.remap(np.asarray(image, np.float32), mx, my, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out, ok.reshape(height, width)


def _normal_case_positions(rect: Rectification, XYZ: np.ndarray):
    """Normal-case pixels of object points ``(N, 3)`` in front of both cameras: ``u1, u2, v``
    (M,) — columns in the left and right rectified image, the common row."""
    q1 = (XYZ - rect.X01) @ rect.R
    q2 = (XYZ - rect.X02) @ rect.R
    ok = (q1[:, 2] < 0) & (q2[:, 2] < 0)
    q1, q2 = q1[ok], q2[ok]
    return (rect.cx - rect.f * q1[:, 0] / q1[:, 2], rect.cx - rect.f * q2[:, 0] / q2[:, 2],
            rect.cy + rect.f * q1[:, 1] / q1[:, 2])


def _disparity_range(rect: Rectification, XYZ: np.ndarray, opt: DenseOptions):
    """``(d_min, d_max)`` of the sparse points in the normal case, widened by the margins."""
    d = np.empty(0)
    if len(XYZ):
        u1, u2, _ = _normal_case_positions(rect, XYZ)
        d = u1 - u2
        d = d[np.isfinite(d) & (d > 0)]
    if opt.depth_range is not None:
        Dmin, Dmax = sorted(float(v) for v in opt.depth_range)
        if not Dmin > 0:
            raise ValueError("depth_range must be positive")
        lo, hi = rect.f * rect.baseline / Dmax, rect.f * rect.baseline / Dmin
    elif len(d) >= 3:
        lo, hi = np.percentile(d, [1.0, 99.0]) if len(d) >= 50 else (d.min(), d.max())
    else:
        raise TooFewPointsError(f"{len(d)} sparse points in front of both cameras: no disparity range "
                                "(give DenseOptions.depth_range)")
    def widen(lo, hi):
        med = 0.5 * (lo + hi)
        m = max(opt.disparity_margin_px, opt.disparity_margin_rel * (hi - lo), 0.5 * opt.disparity_margin_rel * med)
        return float(lo - m), float(hi + m)

    a, b = widen(lo, hi)
    cap = float(opt.max_disparities)
    if b - a > cap and opt.depth_range is None:
        a, b = widen(*np.percentile(d, [5.0, 95.0]))
        if b - a > cap:
            c = float(np.median(d))
            a, b = c - cap / 2, c + cap / 2
    return a, b, int(len(d))


def _sgbm(left_u8, right_u8, min_d, num_d, opt: DenseOptions):
    import cv2

    b = int(opt.block_size)
    p1 = opt.p1 if opt.p1 is not None else 8 * b * b
    p2 = opt.p2 if opt.p2 is not None else 32 * b * b
    m = cv2.StereoSGBM_create(minDisparity=int(min_d), numDisparities=int(num_d), blockSize=b, P1=int(p1),
                              P2=int(p2), disp12MaxDiff=-1, preFilterCap=31, uniquenessRatio=int(opt.uniqueness),
                              speckleWindowSize=int(opt.speckle_window), speckleRange=int(opt.speckle_range),
                              mode=getattr(cv2, _SGBM_MODES[opt.sgbm_mode]))
    raw = m.compute(left_u8, right_u8).astype(np.float32) / 16.0
    raw[raw < min_d] = np.nan  # OpenCV marks invalid pixels with min_d − 1
    return raw


def _lr_consistent(dA, dB, sign, tol):
    """Mask of ``dA`` pixels whose match in B (at ``x − sign·dA``) has a disparity within ``tol``."""
    H, W = dA.shape
    x = np.arange(W, dtype=np.float32)[None, :]
    xb = np.rint(x - sign * dA)
    ok = np.isfinite(xb) & (xb >= 0) & (xb <= W - 1)
    xi = np.where(ok, xb, 0).astype(np.int64)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    other = dB[rows, xi]
    return ok & np.isfinite(other) & (np.abs(other - dA) <= tol)


def _box(a, half):
    import cv2
    k = 2 * half + 1
    return cv2.boxFilter(a, cv2.CV_32F, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT)


def _refine_ncc(L, Rimg, d, half):
    """NCC-parabola refinement of the disparity of the left image (seed 1390-1400).

    For every valid pixel the right image is sampled at ``x − (round(d) + k)`` for
    ``k = −1, 0, 1``, the NCC over a ``(2·half+1)²`` window is computed with box filters and a
    parabola through the three values gives the sub-pixel peak; pixels whose NCC is not
    maximal at ``k = 0`` keep the SGBM value.
    """
    H, W = L.shape
    di = np.where(np.isfinite(d), np.rint(d), 0).astype(np.int64)
    x = np.arange(W)[None, :]
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    mL = _box(L, half)
    vL = _box(L * L, half) - mL * mL
    c = []
    for s in (-1, 0, 1):
        xs = np.clip(x - di + s, 0, W - 1)
        Rs = Rimg[rows, xs]
        mR = _box(Rs, half)
        vR = _box(Rs * Rs, half) - mR * mR
        cov = _box(L * Rs, half) - mL * mR
        with np.errstate(invalid="ignore", divide="ignore"):
            c.append(cov / np.sqrt(np.maximum(vL * vR, 1e-12)))
    # xs = x − di + s samples the disparity di − s: s = −1 → di + 1, s = +1 → di − 1
    c_hi, c0, c_lo = c  # NCC at di + 1, di, di − 1
    den = c_lo - 2 * c0 + c_hi
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = 0.5 * (c_lo - c_hi) / den
    good = np.isfinite(d) & (c0 >= c_lo) & (c0 >= c_hi) & (den < 0) & (np.abs(delta) <= 0.5)
    return np.where(good, di + delta, d).astype(np.float32)


def match_pair(cam1: Camera, R1, X01, image1, cam2: Camera, R2, X02, image2, sparse_xyz,
               options: DenseOptions | None = None, mask1=None, mask2=None) -> PairMatch:
    """Dense disparity of one pair in the normal case (SGBM + left–right check + subpixel).

    Parameters
    ----------
    cam1, cam2 : Camera
        Cameras of the images *as given* (already scaled if the images are downscaled).
    R1, X01, R2, X02 : exterior orientations (``world_from_photo``, projection centres).
    image1, image2 : (H, W) or (H, W, 3) arrays (distorted photos, any numeric dtype 0..255).
    sparse_xyz : (N, 3) sparse points used for the disparity range (may be empty if
        ``options.depth_range`` is set).
    mask1, mask2 : optional (H, W) masks of the images *as given* (bool, or a float keep
        fraction in [0, 1]; True / ≥ 0.5 = object pixel): rectified pixels that fall on the
        background are invalid for SGBM (like pixels outside the photo), so no disparity of
        them or into them is produced.

    Steps: :func:`engine.orientation.epipolar.normal_case_rectification`; the rows common to both
    rectified images and, per image, the columns that can have a partner in the disparity
    range form the two windows; both photos are resampled onto them (grayscale, float32) via
    :func:`engine.orientation.epipolar.unrectify_points`; OpenCV StereoSGBM computes left→right and, on the
    mirrored pair, right→left disparities; the left–right check keeps pixels whose partner
    points back within ``lr_tolerance_px``; disparities of pixels outside either photo are
    removed; ``refine="ncc"`` replaces SGBM's 1/16-px value by an NCC parabola.

    Raises
    ------
    DegenerateGeometryError
        No normal case (base along the viewing axis), no common rows, or no disparity range.
    """
    import cv2

    opt = options or DenseOptions()
    R1, R2 = np.asarray(R1, float), np.asarray(R2, float)
    X01, X02 = np.asarray(X01, float), np.asarray(X02, float)
    from ..orientation.epipolar import normal_case_rectification
    rect = normal_case_rectification(cam1, R1, X01, cam2, R2, X02)
    dmin, dmax, n_sparse = _disparity_range(rect, np.asarray(sparse_xyz, float).reshape(-1, 3), opt)
    if not dmax > 0:
        raise DegenerateGeometryError("the disparity range has no positive disparities (points behind the pair)")
    dmin = max(dmin, 0.5)
    u1a, u1b, v1a, v1b = _rect_extent(rect, 1)
    u2a, u2b, v2a, v2b = _rect_extent(rect, 2)
    v0, v1 = np.floor(max(v1a, v2a)), np.ceil(min(v1b, v2b))
    L0, L1 = np.floor(max(u1a, u2a + dmin)), np.ceil(min(u1b, u2b + dmax))
    R0, R1_ = np.floor(max(u2a, u1a - dmax)), np.ceil(min(u2b, u1b - dmin))
    cap = int(opt.max_rectified_size)
    if v1 - v0 > cap:  # keep the middle part
        vc = 0.5 * (v0 + v1)
        v0, v1 = np.floor(vc - cap / 2), np.floor(vc - cap / 2) + cap
    if L1 - L0 > cap:
        L0, L1 = np.floor(0.5 * (L0 + L1) - cap / 2), np.floor(0.5 * (L0 + L1) - cap / 2) + cap
    if R1_ - R0 > cap:
        R0, R1_ = np.floor(0.5 * (R0 + R1_) - cap / 2), np.floor(0.5 * (R0 + R1_) - cap / 2) + cap
    Hh = int(v1 - v0)
    Ww = int(max(L1 - L0, R1_ - R0))
    if Hh < 16 or L1 - L0 < 16 or R1_ - R0 < 16:
        raise DegenerateGeometryError("the normal-case images of the pair do not overlap")
    sampled = []
    for img, m, which, u0 in ((image1, mask1, 1, L0), (image2, mask2, 2, R0)):
        g = _gray(img)
        if m is not None:  # the mask as a 2nd channel: one remap, the same geometry
            g = np.dstack([g, np.asarray(m, np.float32)])
        gi, ok = _sample_rectified(g, rect, which, u0, v0, Ww, Hh)
        if m is not None:
            gi, keep = np.ascontiguousarray(gi[..., 0]), gi[..., 1] >= 0.5
            ok &= keep
        sampled.append((gi, ok))
    (Limg, Lok), (Rimg, Rok) = sampled
    Lok[:, int(L1 - L0):] = False
    Rok[:, int(R1_ - R0):] = False
    # window disparity dc = d − (L0 − R0)
    off = L0 - R0
    min_d = int(np.floor(dmin - off))
    num_d = int(16 * np.ceil((np.ceil(dmax - off) - min_d + 1) / 16.0))
    pad = int(max(0, min_d + num_d, -min_d)) + opt.block_size
    Lu8 = np.clip(np.round(np.where(Lok, Limg, 0)), 0, 255).astype(np.uint8)
    Ru8 = np.clip(np.round(np.where(Rok, Rimg, 0)), 0, 255).astype(np.uint8)
    Lp = cv2.copyMakeBorder(Lu8, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    Rp = cv2.copyMakeBorder(Ru8, 0, 0, pad, pad, cv2.BORDER_CONSTANT, value=0)
    dL = _sgbm(Lp, Rp, min_d, num_d, opt)[:, pad:pad + Ww]
    dR = _sgbm(np.ascontiguousarray(Rp[:, ::-1]), np.ascontiguousarray(Lp[:, ::-1]), min_d, num_d, opt)
    dR = dR[:, ::-1][:, pad:pad + Ww]
    n_raw = int(np.isfinite(dL[Lok]).sum())
    if opt.lr_check:
        okL = _lr_consistent(dL, dR, +1, opt.lr_tolerance_px)
        okR = _lr_consistent(dR, dL, -1, opt.lr_tolerance_px)
    else:
        okL, okR = np.isfinite(dL), np.isfinite(dR)
    if opt.min_texture > 0:  # textureless blocks: SGM only interpolates there
        half = max(1, opt.block_size // 2)
        for img, ok in ((Limg, okL), (Rimg, okR)):
            m = _box(img, half)
            ok &= np.sqrt(np.maximum(_box(img * img, half) - m * m, 0)) >= opt.min_texture
    # partner must lie in the valid part of the other window
    H_, W_ = dL.shape
    xs = np.arange(W_)[None, :]
    rows = np.broadcast_to(np.arange(H_)[:, None], (H_, W_))
    for dA, okA, okSelf, okOther, sign in ((dL, okL, Lok, Rok, -1), (dR, okR, Rok, Lok, +1)):
        xo = np.rint(xs + sign * np.nan_to_num(dA, nan=-1e6))
        inside = (xo >= 0) & (xo <= W_ - 1)
        okA &= okSelf & inside & okOther[rows, np.where(inside, xo, 0).astype(np.int64)]
        # disparities at the ends of the search range are clipped, not measured
        okA &= (dA > min_d + 0.5) & (dA < min_d + num_d - 1.5)
    if opt.refine == "ncc":
        dL = _refine_ncc(np.where(Lok, Limg, 0).astype(np.float32), np.where(Rok, Rimg, 0).astype(np.float32),
                         dL, opt.ncc_half_size)
        dRm = _refine_ncc(np.ascontiguousarray(np.where(Rok, Rimg, 0)[:, ::-1]).astype(np.float32),
                          np.ascontiguousarray(np.where(Lok, Limg, 0)[:, ::-1]).astype(np.float32),
                          np.ascontiguousarray(dR[:, ::-1]), opt.ncc_half_size)
        dR = dRm[:, ::-1]
    dL = np.where(okL, dL + off, np.nan).astype(np.float32)
    dR = np.where(okR, dR + off, np.nan).astype(np.float32)
    dL[~(dL > 0)] = np.nan
    dR[~(dR > 0)] = np.nan
    bias = {"applied": False}
    if opt.bias_correction and len(sparse_xyz):
        bias = _correct_disparity_bias(rect, dL, dR, float(L0), float(R0), float(v0),
                                       np.asarray(sparse_xyz, float).reshape(-1, 3), opt.bias_min_points)
    stats = {"window": [Ww, Hh], "disparity_range_px": [float(dmin), float(dmax)], "num_disparities": num_d,
             "sparse_points": n_sparse, "valid_raw": n_raw, "valid_left": int(np.isfinite(dL).sum()),
             "valid_right": int(np.isfinite(dR).sum()), "baseline": rect.baseline, "bias_correction": bias}
    return PairMatch(rect=rect, u0_left=float(L0), u0_right=float(R0), v0=float(v0), disp_left=dL,
                     disp_right=np.ascontiguousarray(dR), stats=stats)


def _bias_terms(x, y, W, H, degree):
    """Polynomial terms ``(N, k)`` of window positions scaled to [−1, 1] (degree 0, 1 or 2)."""
    a = 2.0 * np.asarray(x, float) / max(W, 1) - 1.0
    b = 2.0 * np.asarray(y, float) / max(H, 1) - 1.0
    cols = [np.ones_like(a)]
    if degree >= 1:
        cols += [a, b]
    if degree >= 2:
        cols += [a * a, a * b, b * b]
    return np.stack(cols, axis=-1)


def _correct_disparity_bias(rect, dL, dR, L0, R0, v0, XYZ, min_points: int) -> dict:
    """Remove a pair's systematic disparity error, fitted to the bundle's tie points (in place).

    The tie points are triangulated from all their rays by the bundle adjustment; a single
    pair's dense disparities carry what the pair alone gets wrong: residual image deformation
    that the camera model leaves (systematic residuals of a few tenths of a pixel), the
    orientation error of the two images, and the matcher's own small bias (OpenCV's SGBM
    rounds its 1/16-px parabola upwards, ≈ +0.02 px).  Each tie point seen in the window
    gives ``r = d_SGBM(u1, v) − (u1 − u2)`` (``u1, u2, v`` its exact normal-case position);
    a polynomial ``δ(x, y)`` of the window position (constant below 60 points, affine below
    300, quadratic above) is fitted by least squares with two rounds dropping residuals
    beyond ``max(3·1.4826·MAD, 0.1 px)``; ``δ`` is subtracted from the left disparities at
    their own position and from the right ones at the left position they point to.

    Returns the statistics (points used, median residual before/after [px], the field's
    mean and range over the window [px]); nothing is changed below ``min_points`` points.
    """
    H, W = dL.shape
    u1, u2, v = _normal_case_positions(rect, XYZ)
    x, y = u1 - L0 - 0.5, v - v0 - 0.5
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    x, y, dt = x[inside], y[inside], (u1 - u2)[inside]
    out = {"applied": False, "points": int(len(x))}
    if len(x) < min_points:
        return out
    ds = _sample_disparity(dL, x.astype(np.float32)[:, None], y.astype(np.float32)[:, None]).ravel()
    r = ds - dt
    good = np.isfinite(r) & (np.abs(r) < 2.0)
    x, y, r = x[good], y[good], r[good]
    out["points"] = int(len(r))
    if len(r) < min_points:
        return out
    degree = 0 if len(r) < 60 else 1 if len(r) < 300 else 2
    A = _bias_terms(x, y, W, H, degree)
    use = np.ones(len(r), bool)
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(A[use], r[use], rcond=None)
        res = r - A @ coef
        mad = 1.4826 * np.median(np.abs(res[use] - np.median(res[use])))
        use = np.abs(res) <= max(3.0 * mad, 0.1)
        if use.sum() < max(min_points, A.shape[1] * 3):
            return out
    yy, xx = np.mgrid[0:H, 0:W]
    field = (_bias_terms(xx, yy, W, H, degree) @ coef).astype(np.float32)
    field += _local_bias(x[use], y[use], res[use], W, H)
    dL -= field
    # a right-window pixel x_R with disparity d points to the left-window position x_R + d − (L0 − R0)
    xl = np.clip(np.rint(xx + np.nan_to_num(dR, nan=0.0) - (L0 - R0)), 0, W - 1).astype(np.int64)
    dR -= field[yy, xl]
    out.update({"applied": True, "degree": degree, "points_used": int(use.sum()),
                "median_before_px": float(np.median(r[use])), "median_after_px": float(np.median(res[use])),
                "field_mean_px": float(field.mean()), "field_min_px": float(field.min()),
                "field_max_px": float(field.max())})
    return out


#: cell of the local part of the disparity-bias field [window px]
_BIAS_CELL = 16
#: tie points the Gaussian kernel of the local part should hold (its σ grows where they are sparse)
_BIAS_KERNEL_POINTS = 100
#: tie points' worth of zero residual added everywhere (shrinks thinly supported places towards 0)
_BIAS_PRIOR = 10.0


def _local_bias(x, y, r, W, H) -> np.ndarray:
    """Smooth local part ``(H, W)`` [px] of the bias field: a Gaussian-weighted mean of the
    residuals ``r`` at ``(x, y)``, shrunk towards 0 where few tie points are near.

    The kernel's σ is chosen so that it holds about ``_BIAS_KERNEL_POINTS`` tie points at their
    mean density (at least 3 cells of ``_BIAS_CELL`` px): the local mean of residuals with a
    scatter of ~0.2 px is then good to ~0.02 px, well below what it corrects.
    """
    import cv2

    gw, gh = W // _BIAS_CELL + 1, H // _BIAS_CELL + 1
    density = len(r) / float(max(W * H, 1))   # points per px²
    sigma_px = np.sqrt(_BIAS_KERNEL_POINTS / (2 * np.pi * max(density, 1e-12)))
    sigma = float(np.clip(sigma_px / _BIAS_CELL, 3.0, max(gw, gh)))
    ci = np.clip((x / _BIAS_CELL).astype(np.int64), 0, gw - 1)
    ri = np.clip((y / _BIAS_CELL).astype(np.int64), 0, gh - 1)
    s = np.zeros((gh, gw), np.float64)
    n = np.zeros((gh, gw), np.float64)
    np.add.at(s, (ri, ci), r)
    np.add.at(n, (ri, ci), 1.0)
    k = int(2 * np.ceil(3 * sigma) + 1)
    sb = cv2.GaussianBlur(s, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    nb = cv2.GaussianBlur(n, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    g = 2 * np.pi * sigma ** 2   # the blur's weights sum to 1: bring the sums back to points
    cell = (sb * g / (nb * g + _BIAS_PRIOR)).astype(np.float32)
    # cell centres at (c + 0.5)·cell: resize with the pixel-centre convention, then crop
    big = cv2.resize(cell, (gw * _BIAS_CELL, gh * _BIAS_CELL), interpolation=cv2.INTER_LINEAR)
    return big[:H, :W]


def _sample_disparity(disp, x, y):
    """Disparity at fractional window positions (bilinear where the 4 neighbours are valid and
    agree within 1 px, else nearest); NaN where unknown."""
    import cv2

    valid = np.isfinite(disp)
    filled = np.where(valid, disp, 0).astype(np.float32)
    mx, my = x.astype(np.float32), y.astype(np.float32)
    lin = cv2.remap(filled, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    w = cv2.remap(valid.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    near = cv2.remap(np.where(valid, disp, np.nan).astype(np.float32), mx, my, cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    use_lin = (w > 0.999) & (np.abs(lin - near) < 1.0)
    return np.where(use_lin, lin, near)


def _depth_from_match(pm: PairMatch, which: int, ideal_px: np.ndarray, shape, R_img, X0_img, sigma_d):
    """Depth map (and σ map) of image ``which`` of a matched pair, in that image's pixel grid.

    ``ideal_px`` are the undistorted ideal pixels of the image's pixel centres
    (:meth:`Camera.undistort_pixels`), computed once per image.
    """
    from ..orientation.epipolar import rectify_points
    rect = pm.rect
    ur = rectify_points(rect, ideal_px, which, distorted=False)
    u0 = pm.u0_left if which == 1 else pm.u0_right
    disp = pm.disp_left if which == 1 else pm.disp_right
    x = ur[:, 0] - u0 - 0.5
    y = ur[:, 1] - pm.v0 - 0.5
    fin = np.isfinite(x) & np.isfinite(y)
    x = np.where(fin, x, -10.0).reshape(shape)
    y = np.where(fin, y, -10.0).reshape(shape)
    d = _sample_disparity(disp, x, y).ravel()
    d[~fin] = np.nan
    ok = np.isfinite(d) & (d > 0)
    u1r = ur[ok, 0] if which == 1 else ur[ok, 0] + d[ok]  # rectified column in image 1
    v = ur[ok, 1]
    Dn = rect.f * rect.baseline / d[ok]
    p = np.column_stack([u1r - rect.cx, rect.cy - v, np.full(len(v), -rect.f)])
    X = rect.X01 + (Dn / rect.f)[:, None] * (p @ rect.R.T)
    depth = np.full(len(ur), np.nan, np.float32)
    depth[ok] = -(X - X0_img) @ R_img[:, 2]
    sig = np.full(len(ur), np.nan, np.float32)
    sig[ok] = depth[ok] * (Dn / (rect.f * rect.baseline)) * sigma_d  # σ_D ≈ D²/(f B) σ_d
    return depth.reshape(shape), sig.reshape(shape)


# ================================================================================ depth maps
@dataclass
class DepthMap:
    """Depth map of one image in its (scaled) pixel geometry, see the module docstring.

    ``depth`` (H, W) float32 depth along the viewing axis −z (NaN = unknown), ``sigma`` (H, W)
    a-priori σ of the depth, ``camera`` the scaled camera, ``scale`` = scaled / original px,
    ``pairs`` the partner images that contributed.
    """

    image: str
    camera: Camera
    R: np.ndarray
    X0: np.ndarray
    depth: np.ndarray = field(repr=False)
    sigma: np.ndarray | None = field(default=None, repr=False)
    scale: float = 1.0
    pairs: list = field(default_factory=list)

    def valid_fraction(self) -> float:
        return float(np.isfinite(self.depth).mean())

    def points(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Object points ``(N, 3)`` of the valid pixels and their flat pixel indices ``(N,)``."""
        H, W = self.depth.shape
        mask = np.isfinite(self.depth)
        if stride > 1:
            sub = np.zeros_like(mask)
            sub[::stride, ::stride] = True
            mask &= sub
        idx = np.flatnonzero(mask)
        uv = np.column_stack([idx % W + 0.5, idx // W + 0.5]).astype(float)
        X = self.X0 + self.depth.ravel()[idx, None].astype(float) * rays_from_pixels(self.camera, self.R, uv)
        return X, idx

    def to_npz_dict(self) -> dict:
        """Arrays for ``numpy.savez`` (depth, sigma, camera and orientation)."""
        c = self.camera
        return {"depth": self.depth, "sigma": self.sigma if self.sigma is not None else np.zeros(0, np.float32),
                "R": self.R, "X0": self.X0, "scale": np.float64(self.scale),
                "camera": np.array([c.width, c.height, c.f, c.cx, c.cy, c.k1, c.k2, c.k3, c.p1, c.p2, c.b1, c.b2]),
                "image": np.array(self.image), "pairs": np.array(self.pairs, dtype=str)}


def _merge_depths(stack: list[np.ndarray], sig: list[np.ndarray], tol: float):
    """Per-pixel merge of the depth maps of several pairs: values within ``tol`` (relative) of
    the median are averaged; a single value is kept."""
    if len(stack) == 1:
        return stack[0], sig[0]
    A = np.stack(stack)
    S = np.stack(sig)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(A, axis=0)
            keep = np.abs(A - med) <= tol * med
            n = keep.sum(axis=0)
            D = np.where(n > 0, np.nansum(np.where(keep, A, 0), axis=0) / np.maximum(n, 1), np.nan)
            s = np.where(n > 0, np.nansum(np.where(keep, S, 0), axis=0) / np.maximum(n, 1) / np.sqrt(np.maximum(n, 1)),
                         np.nan)
    return D.astype(np.float32), s.astype(np.float32)


# ==================================================================================== fusion
def _point_normals(dm: DepthMap, half: int, rays: np.ndarray | None = None) -> np.ndarray:
    """Unit normals (H·W, 3) from the (smoothed) depth-map gradient, towards the camera
    (``rays``: the (H·W, 3) rays of the pixel centres when already known)."""
    import cv2

    H, W = dm.depth.shape
    valid = np.isfinite(dm.depth)
    Dz = np.where(valid, dm.depth, 0).astype(np.float32)
    if half > 0:
        k = (2 * half + 1, 2 * half + 1)
        num = cv2.boxFilter(Dz, cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        den = cv2.boxFilter(valid.astype(np.float32), cv2.CV_32F, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        with np.errstate(invalid="ignore", divide="ignore"):
            Ds = np.where(valid, num / den, np.nan)
    else:
        Ds = np.where(valid, Dz, np.nan)
    if rays is None:
        rays = rays_from_pixels(dm.camera, dm.R, _pixel_grid(dm.camera))
    P = (dm.X0 + Ds.ravel()[:, None] * rays).reshape(H, W, 3)
    step = max(1, half)
    du = np.full_like(P, np.nan)
    dv = np.full_like(P, np.nan)
    du[:, step:-step] = P[:, 2 * step:] - P[:, :-2 * step]
    dv[step:-step] = P[2 * step:] - P[:-2 * step]
    n = np.cross(du.reshape(-1, 3), dv.reshape(-1, 3))
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / nn
    towards = dm.X0 - P.reshape(-1, 3)
    flip = np.einsum("ij,ij->i", n, towards) < 0
    n[flip] *= -1
    # fall back to the viewing direction where the gradient is unknown
    bad = ~np.isfinite(n).all(axis=1)
    if bad.any():
        t = towards[bad]
        n[bad] = t / np.linalg.norm(t, axis=1, keepdims=True)
    return n


def filter_depth_map(depth: np.ndarray, options: DenseOptions | None = None) -> tuple[np.ndarray, dict]:
    """Remove the depths near depth discontinuities and near silhouettes (a filtered copy).

    * Discontinuities: with ``e = edge_filter_px``, ``D_max`` and ``D_min`` the largest and
      smallest valid depth in the ``(2e + 1)²`` window of a pixel, the pixel is dropped when
      ``D_max > (1 + edge_depth_rel) · D_min`` — both sides of a depth jump lose ``e`` px, where
      SGM's block aggregation "fattens" the foreground and the depth interpolation leaves
      depths between the two surfaces.
    * Silhouettes: with ``r = silhouette_erode_px``, the invalid regions that contain a
      ``(2r + 1)²`` square (morphological opening of the invalid mask: empty background, a
      mask, an occluded strip — not a failed pixel or a thin crack inside the surface) are
      grown by ``r`` px (Chebyshev distance) and the valid pixels they cover are dropped.
      The frame border does not count as invalid.

    Parameters
    ----------
    depth : (H, W) depth map (NaN = unknown).
    options : DenseOptions (``edge_filter_px``, ``edge_depth_rel``, ``silhouette_erode_px``;
        0 switches a filter off).

    Returns
    -------
    depth : (H, W) float32 copy with the dropped pixels NaN.
    stats : ``{"edge": n, "silhouette": n}`` dropped pixels (a pixel counts once, as edge first).
    """
    import cv2

    opt = options or DenseOptions()
    D = np.asarray(depth, np.float32)
    valid = np.isfinite(D)
    drop_edge = np.zeros_like(valid)
    drop_sil = np.zeros_like(valid)
    if opt.edge_filter_px > 0 and valid.any():
        k = np.ones((2 * opt.edge_filter_px + 1,) * 2, np.uint8)
        hi = cv2.dilate(np.where(valid, D, 0).astype(np.float32), k)        # invalid never the max
        lo = cv2.erode(np.where(valid, D, np.inf).astype(np.float32), k)    # ... nor the min
        with np.errstate(over="ignore", invalid="ignore"):
            drop_edge = valid & (hi > lo * np.float32(1.0 + opt.edge_depth_rel))
    if opt.silhouette_erode_px > 0 and valid.any() and not valid.all():
        k = np.ones((2 * opt.silhouette_erode_px + 1,) * 2, np.uint8)
        wide = cv2.morphologyEx((~valid).astype(np.uint8), cv2.MORPH_OPEN, k)
        near = cv2.dilate(wide, k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        drop_sil = valid & near & ~drop_edge
    out = D.copy()
    out[drop_edge | drop_sil] = np.nan
    return out, {"edge": int(drop_edge.sum()), "silhouette": int(drop_sil.sum())}


#: 3 × 3 sample offsets (du, dv) of the photometric window, in units of ``photo_step_px``
_WINDOW = np.array([(du, dv) for dv in (-1, 0, 1) for du in (-1, 0, 1)], float)


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``img`` at pixel positions ``(x, y)`` (pixel-centre = integer convention of OpenCV),
    bilinear, replicated border; any shape (cv2.remap's size limit handled by blocks)."""
    import cv2

    shape = x.shape
    x = np.ascontiguousarray(x, np.float32).ravel()
    y = np.ascontiguousarray(y, np.float32).ravel()
    out = np.empty(x.size, np.float32)
    cols, rows = 4096, 4096
    block = cols * rows
    for s0 in range(0, x.size, block):
        xs, ys = x[s0:s0 + block], y[s0:s0 + block]
        n = xs.size
        pad = (-n) % cols
        mx = np.concatenate([xs, np.zeros(pad, np.float32)]).reshape(-1, cols)
        my = np.concatenate([ys, np.zeros(pad, np.float32)]).reshape(-1, cols)
        out[s0:s0 + n] = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()[:n]
    return out.reshape(shape)


def _window_ncc(gray_i: np.ndarray, pix_i: np.ndarray, depth_i: np.ndarray, dm_i: DepthMap, gray_j: np.ndarray,
                dm_j: DepthMap, X: np.ndarray, uv_j: np.ndarray, opt: DenseOptions) -> np.ndarray:
    """NCC ``(M,)`` of the grey 3 × 3 windows of reference pixels and of their warps into ``j``.

    The reference window of pixel ``p`` of image ``i`` has its samples at the pixel centres
    ``p + s·(du, dv)``, ``du, dv ∈ {−1, 0, 1}``, ``s = photo_step_px``.  Its image in ``j``:
    the same pixel steps at the reference depth ``D`` (the object displacements
    ``s·D/f_i · R_i[:, 0]`` and ``−s·D/f_i · R_i[:, 1]`` of a fronto-parallel patch of ``i``)
    mapped by the derivative of the pinhole projection into ``j`` (distortion neglected over a
    few pixels) give the local affine map; ``j`` is sampled bilinearly around the exact
    projection ``uv_j``.
    ``NCC = Σ a·b / √((Σ a² + 9 σ²)(Σ b² + 9 σ²))`` over the mean-free samples, with
    ``σ = photo_flat_std`` (a flat window scores ≈ 0, a perfectly matching window of grey std
    ``σ_w`` scores ``σ_w² / (σ_w² + σ²)``).
    """
    Hi, Wi = gray_i.shape
    st = opt.photo_step_px
    off = (st * _WINDOW).astype(np.int64)
    r, c = np.divmod(pix_i, Wi)
    inner = (c >= st) & (c < Wi - st) & (r >= st) & (r < Hi - st)
    flat = pix_i[:, None] + (off[:, 1] * Wi + off[:, 0])[None, :]  # one add in the interior ...
    if not inner.all():  # ... and the frame border clamped
        o = ~inner
        flat[o] = (np.clip(r[o, None] + off[None, :, 1], 0, Hi - 1) * Wi
                   + np.clip(c[o, None] + off[None, :, 0], 0, Wi - 1))
    a = gray_i.ravel()[flat]
    # local affine map i → j: the pinhole derivative of the projection into j (distortion
    # neglected over a few pixels) applied to the object steps of one pixel of i
    q = (X - dm_j.X0) @ dm_j.R
    step = st * depth_i / dm_i.camera.f
    fj = dm_j.camera.f
    with np.errstate(divide="ignore", invalid="ignore"):
        jac = []
        for e in (dm_j.R.T @ dm_i.R[:, 0], -(dm_j.R.T @ dm_i.R[:, 1])):
            dq = step[:, None] * e[None, :]
            du = -fj * (dq[:, 0] * q[:, 2] - q[:, 0] * dq[:, 2]) / q[:, 2] ** 2
            dv = fj * (dq[:, 1] * q[:, 2] - q[:, 1] * dq[:, 2]) / q[:, 2] ** 2
            jac.append((du, dv))
    wu, wv = _WINDOW[None, :, 0].astype(np.float32), _WINDOW[None, :, 1].astype(np.float32)
    pos = []
    for ax in (0, 1):  # pixel-centre convention → OpenCV's integer centres: −0.5
        p = (uv_j[:, ax:ax + 1] - 0.5).astype(np.float32) + wu * jac[0][ax][:, None].astype(np.float32) \
            + wv * jac[1][ax][:, None].astype(np.float32)
        p[~np.isfinite(p)] = -10.0
        pos.append(p)
    b = _bilinear(gray_j, pos[0], pos[1])
    a -= a.mean(axis=1, keepdims=True)
    b -= b.mean(axis=1, keepdims=True)
    eps = np.float32(len(_WINDOW) * opt.photo_flat_std ** 2)
    return np.einsum("ij,ij->i", a, b) / np.sqrt((np.einsum("ij,ij->i", a, a) + eps) *
                                                 (np.einsum("ij,ij->i", b, b) + eps))


def effective_min_views(min_views: int, n_neighbours: int) -> int:
    """Views that must agree on a point of an image with ``n_neighbours`` neighbour depth maps:
    ``min(min_views, max(2, 1 + n_neighbours))`` — ``min_views`` where the block allows it,
    never fewer than 2 (unless ``min_views`` itself is 1)."""
    return int(min(min_views, max(2, 1 + n_neighbours)))


def fuse_depth_maps(depth_maps: Mapping[str, DepthMap], colors: Mapping[str, np.ndarray] | None = None,
                    options: DenseOptions | None = None, progress=None,
                    neighbours: Mapping[str, set] | None = None) -> tuple[PointCloud, dict]:
    """Fuse depth maps into one cloud, keeping only points on which ≥ N views agree.

    Every depth map is first filtered (:func:`filter_depth_map`: depth discontinuities,
    silhouettes); the filtered maps are used as references *and* as the views that confirm.
    For every valid pixel of image ``i`` (in the order given) not yet consumed, the object point
    ``X = X0i + D·ray`` is projected into every neighbour depth map ``j`` (camera model with
    distortion; maps facing away skipped); the view *agrees*

    * geometrically, if the depth stored at the nearest pixel ``D_j`` equals the depth of ``X``
      in ``j`` within ``ρ_j = |D_j − D_j(X)| / (depth_tolerance · D_j(X)) ≤ 1``, and
    * photometrically (``photo_ncc_min`` not None and photos of both images given), if the
      NCC ``c_j`` of the reference pixel's 3 × 3 grey window and its warp into photo ``j``
      (:func:`_window_ncc`) is ≥ ``photo_ncc_min`` (views without a photo: ``c_j = 1``).

    With ``n = 1 + #agreeing ≥ N_i``, ``N_i = min(min_views, max(2, 1 + n_i))`` for the ``n_i``
    neighbour depth maps of ``i`` (:func:`effective_min_views`), the point is kept and placed on
    the ray of ``i`` at the mean of the depths implied by the agreeing views (for view ``j`` the
    ray parameter at which its depth equals ``D_j``); the agreeing pixels of ``j`` are consumed
    (not emitted again).  Colour = mean of the photo colours of the agreeing views; normal =
    from the gradient of the (smoothed) depth map of ``i``, oriented towards camera ``i``;
    ``n_views`` = n; ``sigma`` = a-priori σ of the depth of ``i`` divided by √n; ::

        confidence = (1 − 2^−(n−1)) · (1 − ρ̄ / 2) · (1 + c̄) / 2

    with ``ρ̄`` and ``c̄`` the means over the agreeing views (0 for ``n = 1``: a single view
    confirms nothing; 0.5, 0.75, 0.875 … × the agreement terms for 2, 3, 4 … views; each
    factor in [0, 1], so the confidence is in [0, 1]).

    Parameters
    ----------
    depth_maps : image id → DepthMap
    colors : image id → (H, W, 3) uint8 photo in the depth map's geometry (optional; colours
        and the photometric check)
    neighbours : image id → set of image ids whose depth maps are checked (optional; default
        all others).  :func:`dense_reconstruct` passes the images sharing sparse points, so
        the fusion cost grows with the overlap graph, not with the square of the image count.

    Returns
    -------
    cloud : PointCloud (with ``confidence``)
    stats : dict (candidates, kept, rejected, per-image counts, per-image effective N
        ``min_views_effective``, pixels dropped by the filters ``filtered``, geometric
        agreements rejected by the photometric check ``photo_rejected``)
    """
    opt = options or DenseOptions()
    ids = list(depth_maps)
    filtered = {"edge": 0, "silhouette": 0}
    maps = {}
    for i in ids:
        D, st = filter_depth_map(depth_maps[i].depth, opt)
        maps[i] = replace(depth_maps[i], depth=D)
        for k in filtered:
            filtered[k] += st[k]
    grays = {}
    if opt.photo_ncc_min is not None and colors:
        for i in ids:
            col = colors.get(i)
            if col is not None and np.shape(col)[:2] == maps[i].depth.shape:
                grays[i] = _gray(col)
    consumed = {k: np.zeros(maps[k].depth.size, bool) for k in ids}
    out_X, out_rgb, out_n, out_nv, out_sig, out_conf = [], [], [], [], [], []
    per_image, n_eff = {}, {}
    n_cand = n_photo_rej = 0
    for step_i, i in enumerate(ids):
        report_progress(progress, step_i / max(len(ids), 1), f"fusing depth map of {i}")
        dm = maps[i]
        views = [j for j in ids if j != i and (neighbours is None or j in neighbours.get(i, ()))
                 and maps[j].R[:, 2] @ dm.R[:, 2] >= 0]  # facing each other: no common surface side
        n_eff[i] = need = effective_min_views(opt.min_views, len(views))
        idx = np.flatnonzero(np.isfinite(dm.depth.ravel()) & ~consumed[i])
        n_cand += len(idx)
        if not len(idx):
            per_image[i] = 0
            continue
        rays = rays_from_pixels(dm.camera, dm.R, _pixel_grid(dm.camera))  # once: points and normals
        X = dm.X0 + dm.depth.ravel()[idx, None].astype(float) * rays[idx]
        Dref = dm.depth.ravel()[idx].astype(float)
        v = X - dm.X0
        t_sum = np.ones(len(idx))
        rho_sum = np.zeros(len(idx))
        ncc_sum = np.zeros(len(idx))
        n = np.ones(len(idx), np.int32)
        col = colors.get(i) if colors else None
        rgb_sum = col.reshape(-1, col.shape[-1])[idx, :3].astype(float) if col is not None else None
        agree_list = []
        for j in views:
            dj = maps[j]
            uv, Dp = _project(dj.camera, dj.R, dj.X0, X)
            H, W = dj.depth.shape
            c = np.floor(uv[:, 0])
            r = np.floor(uv[:, 1])
            ins = np.isfinite(c) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
            k = np.flatnonzero(ins)
            flat = (r[k] * W + c[k]).astype(np.int64)
            Ds = dj.depth.ravel()[flat]
            with np.errstate(invalid="ignore"):
                rho = np.abs(Ds - Dp[k]) / (opt.depth_tolerance * Dp[k])
            ag = np.isfinite(Ds) & (rho <= 1.0)
            k, flat, Ds, rho = k[ag], flat[ag], Ds[ag].astype(float), rho[ag]
            if not len(k):
                continue
            if i in grays and j in grays:
                ncc = _window_ncc(grays[i], idx[k], Dref[k], dm, grays[j], dj, X[k], uv[k], opt)
                ok = ncc >= opt.photo_ncc_min
                n_photo_rej += int((~ok).sum())
                k, flat, Ds, rho, ncc = k[ok], flat[ok], Ds[ok], rho[ok], ncc[ok]
                if not len(k):
                    continue
            else:
                ncc = 1.0
            vz = -(v[k] @ dj.R[:, 2])  # dD_j/dt along the ray of i
            good = np.abs(vz) > 0.3 * np.linalg.norm(v[k], axis=1)
            t = np.where(good, 1.0 + (Ds - Dp[k]) / np.where(good, vz, 1.0), 1.0)
            t_sum[k] += t
            rho_sum[k] += rho
            ncc_sum[k] += ncc
            n[k] += 1
            if rgb_sum is not None:
                cj = colors.get(j)
                # a view without a photo contributes the reference colour
                if cj is not None:
                    rgb_sum[k] += cj.reshape(-1, cj.shape[-1])[flat, :3]
                else:
                    rgb_sum[k] += rgb_sum[k] / (n[k, None] - 1)
            agree_list.append((j, k, flat))
        keep = n >= need
        for j, k, flat in agree_list:
            consumed[j][flat[keep[k]]] = True
        consumed[i][idx] = True
        if not keep.any():
            per_image[i] = 0
            continue
        nk = n[keep]
        Xf = dm.X0 + (t_sum[keep] / nk)[:, None] * v[keep]
        normals = _point_normals(dm, opt.normal_smoothing_px, rays)[idx[keep]]
        m = np.maximum(nk - 1, 1)
        conf = (1.0 - 0.5 ** (nk - 1)) * (1.0 - 0.5 * rho_sum[keep] / m) * 0.5 * (1.0 + ncc_sum[keep] / m)
        out_X.append(Xf)
        out_n.append(normals)
        out_nv.append(nk)
        out_conf.append(np.clip(conf, 0.0, 1.0))
        if rgb_sum is not None:
            out_rgb.append(np.clip(np.round(rgb_sum[keep] / nk[:, None]), 0, 255).astype(np.uint8))
        if dm.sigma is not None:
            out_sig.append(dm.sigma.ravel()[idx[keep]].astype(float) / np.sqrt(nk))
        per_image[i] = int(keep.sum())
    report_progress(progress, 1.0, "fusion done")
    if out_X:
        xyz = np.concatenate(out_X)
        rgb = np.concatenate(out_rgb) if len(out_rgb) == len(out_X) else None
        sig = np.concatenate(out_sig) if len(out_sig) == len(out_X) else None
        cloud = PointCloud(xyz, rgb, np.concatenate(out_n), np.concatenate(out_nv), sig, np.concatenate(out_conf))
    else:
        cloud = PointCloud(np.zeros((0, 3)), None, np.zeros((0, 3)), np.zeros(0, np.int32), None, np.zeros(0))
    stats = {"candidates": int(n_cand), "kept": len(cloud), "rejected": int(n_cand - len(cloud)),
             "per_image": per_image, "min_views_effective": n_eff, "filtered": filtered,
             "photo_rejected": int(n_photo_rej), "photometric": bool(grays)}
    if len(cloud):
        stats["confidence_median"] = float(np.median(cloud.confidence))
    if opt.voxel_size:
        cloud = voxel_downsample(cloud, opt.voxel_size)
        stats["after_voxel"] = len(cloud)
    return cloud, stats


def voxel_downsample(cloud: PointCloud, voxel: float) -> PointCloud:
    """One point per occupied voxel of edge ``voxel``: mean position, colour, σ (divided by
    √count) and confidence; renormalised mean normal; the largest ``n_views`` of the merged points."""
    if not voxel > 0:
        raise ValueError("voxel size must be > 0")
    if len(cloud) == 0:
        return cloud
    key = np.floor((cloud.xyz - cloud.xyz.min(axis=0)) / voxel).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    m = len(cnt)

    def mean(a):
        out = np.zeros((m,) + a.shape[1:])
        np.add.at(out, inv, a)
        return out / cnt.reshape((-1,) + (1,) * (a.ndim - 1))

    xyz = mean(cloud.xyz)
    rgb = None if cloud.rgb is None else np.clip(np.round(mean(cloud.rgb.astype(float))), 0, 255).astype(np.uint8)
    nrm = None
    if cloud.normals is not None:
        nrm = mean(cloud.normals)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    nv = None
    if cloud.n_views is not None:
        nv = np.zeros(m, np.int64)
        np.maximum.at(nv, inv, cloud.n_views)
    sig = None if cloud.sigma is None else mean(cloud.sigma) / np.sqrt(cnt)
    conf = None if cloud.confidence is None else mean(cloud.confidence)
    return PointCloud(xyz, rgb, nrm, nv, sig, conf)


# ================================================================================= pipeline
@dataclass
class DenseResult:
    """Fused cloud, the per-image depth maps, the pair table and timing/count statistics."""

    cloud: PointCloud
    depth_maps: dict = field(repr=False)
    pairs: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"cloud": self.cloud.to_dict(), "pairs": [p.to_dict() for p in self.pairs],
                "depth_maps": {k: {"shape": list(d.depth.shape), "scale": d.scale,
                                   "valid_fraction": d.valid_fraction(), "pairs": list(d.pairs)}
                               for k, d in self.depth_maps.items()},
                "stats": self.stats}


def dense_reconstruct(project, images, options: DenseOptions | None = None, progress=None,
                      pairs: list | None = None, masks=None) -> DenseResult:
    """Oriented project + photos → fused dense point cloud (see the module docstring).

    Parameters
    ----------
    project : engine.project.Project with oriented images (and sparse points for the pair
        selection and disparity ranges, or ``options.depth_range``).
    images : mapping image id → (H, W, 3)/(H, W) array, or callable ``image_id → array``;
        arrays are the photos at the camera's full resolution (``camera.width × height``).
        Only the images of selected pairs are loaded, each once, and kept downscaled.
    options : DenseOptions
    progress : callable ``(fraction, message) → bool | None``; False cancels
        (raises :class:`engine.errors.Cancelled`).
    pairs : optional list of ``(left, right)`` image ids overriding :func:`select_pairs`.
    masks : optional mapping or callable ``image id → bool (H, W) | None`` at the camera's full
        resolution (True = object pixel, False = background; None / missing = no mask).  A mask
        is downscaled with the photo (:func:`downscale_image`; a depth-map pixel is background
        when less than half of it is object); background pixels are invalid for the matching
        (:func:`match_pair` ``mask1``/``mask2``) and get no depth, so they never enter the
        fusion.

    Raises
    ------
    NoStereoPairsError
        No pair passes the selection.
    DegenerateGeometryError
        A photo or a mask does not have the camera's size.
    """
    opt = options or DenseOptions()
    opt.validate()
    t0 = time.perf_counter()
    seconds = {}
    report_progress(progress, 0.0, "selecting pairs")
    cands = select_pairs(project, opt)
    if pairs is not None:
        chosen = [(a, b) for a, b in pairs]
        for c in cands:
            c.selected = (c.left, c.right) in chosen or (c.right, c.left) in chosen
        table = {(c.left, c.right): c for c in cands}
        todo = [(a, b) for a, b in chosen]
        for a, b in todo:
            if (a, b) not in table and (b, a) not in table:
                raise NoStereoPairsError(f"pair {a}/{b}: image not oriented")
    else:
        todo = [(c.left, c.right) for c in cands if c.selected]
    if not todo:
        reasons = "; ".join(f"{c.left}/{c.right}: {c.reason}" for c in cands[:6])
        raise NoStereoPairsError(f"no stereo pair passes the selection ({reasons or 'fewer than 2 oriented images'})")
    seconds["pairs"] = time.perf_counter() - t0
    XYZ, seen = sparse_visibility(project)
    load = images if callable(images) else (lambda k: images[k])
    load_mask = (masks if callable(masks) else (lambda k: masks.get(k))) if masks is not None else (lambda k: None)

    cache_gray, cache_rgb, cache_mask, cams, ideal = {}, {}, {}, {}, {}

    def get(iid):
        if iid not in cache_gray:
            cam = project.camera_of(iid)
            s = _scale_of(cam, opt.max_image_size)
            cs = scaled_camera(cam, s)
            img = np.asarray(load(iid))
            if img.shape[0] != cam.height or img.shape[1] != cam.width:
                raise DegenerateGeometryError(
                    f"image {iid}: photo is {img.shape[1]}×{img.shape[0]} px, camera {cam.id} says "
                    f"{cam.width}×{cam.height}")
            if img.dtype != np.uint8:
                img = np.clip(img, 0, 255).astype(np.uint8)
            small = downscale_image(img, s, (cs.width, cs.height)) if s != 1.0 else img
            rgb = small if small.ndim == 3 else np.repeat(small[..., None], 3, axis=2)
            cache_rgb[iid] = np.ascontiguousarray(rgb[..., :3])
            cache_gray[iid] = _gray(small)
            m = load_mask(iid)
            if m is not None:
                m = np.asarray(m)
                if m.shape != (cam.height, cam.width):
                    raise DegenerateGeometryError(
                        f"image {iid}: mask is {m.shape[1] if m.ndim > 1 else '?'}×{m.shape[0]} px, camera "
                        f"{cam.id} says {cam.width}×{cam.height}")
                m = m.astype(np.float32)
                cache_mask[iid] = downscale_image(m, s, (cs.width, cs.height)) if s != 1.0 else m
            cams[iid] = (cs, s)
            ideal[iid] = cs.undistort_pixels(_pixel_grid(cs))
        return cache_gray[iid]

    depth_lists: dict[str, list] = {}
    pair_stats = []
    t1 = time.perf_counter()
    for k, (a, b) in enumerate(todo):
        report_progress(progress, 0.05 + 0.75 * k / len(todo), f"matching pair {a}/{b} ({k + 1}/{len(todo)})")
        ga, gb = get(a), get(b)
        Ia, Ib = project.images[a], project.images[b]
        ca, cb = cams[a][0], cams[b][0]
        common = np.intersect1d(seen.get(a, []), seen.get(b, []))
        try:
            pm = match_pair(ca, Ia.R(), Ia.X0, ga, cb, Ib.R(), Ib.X0, gb, XYZ[common], opt,
                            cache_mask.get(a), cache_mask.get(b))
        except DegenerateGeometryError as e:
            pair_stats.append({"left": a, "right": b, "error": str(e)})
            continue
        for which, iid, im, partner in ((1, a, Ia, b), (2, b, Ib, a)):
            cs = cams[iid][0]
            D, S = _depth_from_match(pm, which, ideal[iid], (cs.height, cs.width), im.R(), np.asarray(im.X0, float),
                                     opt.sigma_disparity_px)
            if iid in cache_mask:  # background pixels get no depth (bilinear sampling reaches over the border)
                D[cache_mask[iid] < 0.5] = np.nan
                S[cache_mask[iid] < 0.5] = np.nan
            depth_lists.setdefault(iid, []).append((D, S, partner))
        pair_stats.append({"left": a, "right": b, **pm.stats})
    seconds["matching"] = time.perf_counter() - t1
    if not depth_lists:
        raise NoStereoPairsError("every selected pair failed: " + "; ".join(p.get("error", "") for p in pair_stats))
    t2 = time.perf_counter()
    dms = {}
    for iid, lst in depth_lists.items():
        D, S = _merge_depths([x[0] for x in lst], [x[1] for x in lst], opt.depth_tolerance)
        cs, s = cams[iid]
        im = project.images[iid]
        dms[iid] = DepthMap(iid, cs, im.R(), np.asarray(im.X0, float), D, S, s, [x[2] for x in lst])
    seconds["depth_maps"] = time.perf_counter() - t2
    t3 = time.perf_counter()

    def fprog(f, m):
        return None if progress is None else progress(0.8 + 0.2 * f, m)

    neighbours: dict[str, set] = {}
    for c in cands:  # images sharing sparse points (or the matched pairs) are fusion neighbours
        if c.n_common >= opt.min_common_points or (c.left, c.right) in todo or (c.right, c.left) in todo:
            neighbours.setdefault(c.left, set()).add(c.right)
            neighbours.setdefault(c.right, set()).add(c.left)
    cloud, fstats = fuse_depth_maps(dms, cache_rgb, opt, progress=fprog if progress else None,
                                    neighbours=neighbours)
    seconds["fusion"] = time.perf_counter() - t3
    seconds["total"] = time.perf_counter() - t0
    report_progress(progress, 1.0, f"dense cloud: {len(cloud)} points")
    stats = {"seconds": seconds, "pairs": pair_stats, "fusion": fstats, "points": len(cloud),
             "masked_images": sorted(cache_mask), "options": opt.to_dict()}
    return DenseResult(cloud=cloud, depth_maps=dms, pairs=cands, stats=stats)
