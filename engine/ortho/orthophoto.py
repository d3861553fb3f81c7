"""Orthophotos by the indirect method: single image, true ortho, mosaics, orthophotos on a plane.

Theory (seed = ``/work/shared/seed/000_c0d308b51b982b98.txt``)
--------------------------------------------------------------
* seed 1424-1455, digital orthophoto from a DEM and one image: an empty raster "coordinate-
  identical with the DEM" is created; for every cell ``(X, Y, Z)`` the collinearity equations
  (seed 19-20) give ``(x', y')`` in the photo (the *indirect* geometric transformation) and the
  grey value is interpolated there, e.g. bilinearly (the seed's ``a0 + a1 x̂ + a2 ŷ + a3 x̂ ŷ``).
  Here: ortho cell centre → height from the DEM (bilinear, :meth:`DEM.sample` semantics) →
  collinearity with the full camera model (Brown distortion, affinity, shear:
  :meth:`Camera.normalized_to_pixel`) → resampling of the photo.
* seed 1460-1491, "automatic DTM generation gives a digital *surface* model": an orthophoto on
  a DTM leans buildings and trees; on a DSM it is a *true orthophoto* only if the cells the
  photo cannot see (occluded by the surface, "problem of hidden areas, especially in towns")
  are detected and left empty or filled from other photos, and the photos are joined into a
  mosaic ("spojování do ortofoto-mozaiky").  :func:`visible_from` detects occlusion by marching
  from every cell towards the projection centre through the DSM; :func:`orthomosaic` picks the
  best view per cell and feathers the seams.

Map frame
---------
Every orthophoto is a north-up raster over a *map frame* ``(a, b, h)``: for terrain the world
``(X, Y, Z)`` itself; for an orthophoto on a plane (:class:`OrthoPlane`: facade, floor) the
plane coordinates ``a`` along ``e1`` (right), ``b`` along ``e2`` (up in the drawing) and ``h``
along the normal ``n = e1 × e2`` towards the viewer; ``X = origin + a e1 + b e2 + h n``.
Cell ``(row, col)`` has its centre at ``a = x_min + (col + ½)·gsd``, ``b = y_max − (row + ½)·gsd``
(the :class:`engine.geometry.collinearity.DEM` convention).  The relief in that frame is a DEM (heights
along the normal) or the plane itself.

Resampling
----------
The photo is sampled at array position ``(row, col) = (v − ½, u − ½)`` (pixel centres at +½,
docs/conventions.md) with OpenCV ``cv2.remap`` on float32 maps: ``nearest``
(``INTER_NEAREST``), ``bilinear`` (``INTER_LINEAR``: the seed's bilinear interpolation),
``bicubic`` (``INTER_CUBIC``: cubic convolution with Keys' ``a = −0.75``), or ``keys``: the
seed's 16-pixel cubic convolution with ``a = −0.5`` (:func:`engine.orientation.epipolar._cubic_convolution`,
reused, slower).  OpenCV interpolates at 1/32-pixel sub-positions.  Each cell's map value is
computed elementwise, independent of its tile, and for photos read by windows (``np.memmap``)
snapped to the 1/32 grid before the window offset is removed, so a tiled ortho is *identical*
to an untiled one.  Cells are valid where the projected position lies inside the photo frame
``0 ≤ u ≤ W, 0 ≤ v ≤ H``, the point is in front of the camera, the relief is defined and (true
ortho) the point is visible; all others get ``nodata``.

Memory
------
Processing is tile by tile (``tile_px``): per tile only the photo window it needs is read (the
photo may be an ``np.memmap`` or any array-like that supports 2-D slicing) and the work
arrays scale with the tile, not the ortho.  :func:`write_orthophoto` streams tiles into a tiled
GeoTIFF so a 20000×20000 ortho never exists in memory (benchmarks/bench_ortho.py).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Callable, Sequence

import numpy as np

from ..progress import report as report_progress
from ..geometry.camera import Camera
from ..geometry.collinearity import DEM, rays_from_pixels
from ..errors import CollinearPointsError, DegenerateGeometryError, InputError, TooFewPointsError
from ..options import check as _check, enum_option, is_int, is_real

__all__ = ["GRID_SLACK_CELLS", "MAX_PIXELS", "check_grid_size", "planned_grid",
           "OrthoGrid", "OrthoResult", "OrthoPlane", "OrthoView", "orthorectify", "orthomosaic",
           "iter_ortho_tiles", "write_orthophoto", "ortho_grid", "footprint", "visible_from",
           "gsd_from_scale", "RESAMPLING", "Resampling", "OrthoOptions"]

class Resampling(StrEnum):
    """Resampling of the photo (module docstring, "Resampling")."""

    NEAREST = "nearest"    #: nearest neighbour (OpenCV INTER_NEAREST)
    BILINEAR = "bilinear"  #: bilinear (INTER_LINEAR; the seed's bilinear interpolation)
    BICUBIC = "bicubic"    #: cubic convolution, Keys a = −0.75 (INTER_CUBIC)
    KEYS = "keys"          #: the seed's 16-pixel cubic convolution, a = −0.5 (slower)


#: the resampling names, in the order of the command-line choices
RESAMPLING = tuple(str(r) for r in Resampling)
#: default largest ortho grid [cells] (``OrthoOptions.max_pixels``; ``pglab ortho --max-pixels``): 250 Mpx
MAX_PIXELS = 250_000_000


@dataclass
class OrthoOptions:
    """Options of an orthophoto / mosaic run shared by the front ends (CLI ``pglab ortho``, sample).

    :meth:`kwargs` gives the keyword arguments of :func:`orthomosaic` (``mosaic=True``) or
    :func:`orthorectify` / :func:`write_orthophoto`.
    """

    resampling: Resampling = Resampling.BILINEAR  #: photo resampling
    true_ortho: bool = False    #: drop cells the photo cannot see over the DSM (occlusion test)
    feather_px: int = 8         #: mosaic seam feathering radius [cells]
    tile_px: int = 1024         #: processing tile size [cells], a multiple of 16; results do not depend on it
    nodata: float | None = None  #: value of cells without data (None: 0 for integer, NaN for float photos)
    max_pixels: int = MAX_PIXELS  #: largest ortho grid [cells]: estimated before allocation, a larger one refused

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["resampling"] = str(self.resampling)
        return d

    def validate(self) -> None:
        """Raise ``InputError("<ortho options>", None, field, problem)`` for a bad value; the
        choice becomes its enum."""
        def check(cond, name, problem):
            _check(cond, "ortho options", name, problem)
        self.resampling = enum_option(Resampling, self.resampling, "ortho options", "resampling")
        check(isinstance(self.true_ortho, (bool, np.bool_)), "true_ortho", f"{self.true_ortho!r}: expected True/False")
        check(is_int(self.feather_px) and 0 <= self.feather_px <= 4096, "feather_px",
              f"{self.feather_px}: must be an integer 0 to 4096 cells")
        check(is_int(self.tile_px) and 16 <= self.tile_px <= 16384 and self.tile_px % 16 == 0, "tile_px",
              f"{self.tile_px}: must be a multiple of 16 from 16 to 16384")
        check(self.nodata is None or (is_real(self.nodata) and not math.isinf(self.nodata)), "nodata",
              f"{self.nodata!r}: expected a number, NaN or None")
        check(is_int(self.max_pixels) and self.max_pixels >= 1, "max_pixels",
              f"{self.max_pixels!r}: must be an integer ≥ 1")

    def kwargs(self, mosaic: bool = False) -> dict:
        """Keyword arguments of :func:`orthomosaic` (``mosaic``) or of :func:`write_orthophoto`."""
        self.validate()
        d = {"resampling": str(self.resampling), "nodata": self.nodata, "tile_px": int(self.tile_px),
             "true_ortho": bool(self.true_ortho), "max_pixels": int(self.max_pixels)}
        if mosaic:
            d["feather_px"] = int(self.feather_px)
        return d


_TAB = 32.0  # OpenCV INTER_TAB_SIZE: sub-pixel positions are quantised to 1/32 px
_MARGIN = {"nearest": 1, "bilinear": 2, "bicubic": 3, "keys": 3}
_RAY_DTYPE = np.float32  # photo-frame ray components per cell (see _project_grid)
_BLOCK_CELLS = 65536  # cells per computation block inside a tile (fits the CPU caches)


def gsd_from_scale(scale_denominator: float, dpi: float) -> float:
    """Ground sample distance in metres for a drawing at 1:``scale_denominator`` printed at ``dpi``.

    One printed dot is ``0.0254 / dpi`` m on paper, i.e. ``0.0254 / dpi · scale`` m in the
    object: 1:50 at 300 dpi → 4.233 mm.  Raises :class:`InputError` (a ValueError) for a
    scale or dpi that is not a positive number.
    """
    for name, v in (("scale", scale_denominator), ("dpi", dpi)):
        if not (isinstance(v, (int, float, np.integer, np.floating)) and np.isfinite(v) and v > 0):
            raise InputError("<ortho resolution>", None, name, f"{v!r}: must be a positive number")
    return 0.0254 / float(dpi) * float(scale_denominator)


# ------------------------------------------------------------------------------- planes
@dataclass
class OrthoPlane:
    """A plane frame for orthophotos of facades, floors, ceilings (see the module docstring).

    Attributes
    ----------
    origin : (3,) world point of ``a = b = h = 0``.
    e1, e2 : (3,) unit vectors: drawing right and drawing up; ``normal = e1 × e2`` points to
        the viewer (towards the cameras).
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray

    def __post_init__(self):
        self.origin = np.asarray(self.origin, float).reshape(3)
        self.e1 = np.asarray(self.e1, float).reshape(3)
        self.e1 = self.e1 / np.linalg.norm(self.e1)
        e2 = np.asarray(self.e2, float).reshape(3)
        e2 = e2 - self.e1 * (e2 @ self.e1)
        self.e2 = e2 / np.linalg.norm(e2)

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)

    @property
    def world_from_map(self) -> np.ndarray:
        """3×3 rotation with columns ``e1, e2, normal``."""
        return np.column_stack([self.e1, self.e2, self.normal])

    @classmethod
    def from_normal(cls, origin, normal, up=(0.0, 0.0, 1.0)) -> "OrthoPlane":
        """Plane through ``origin`` with viewer-side ``normal``; ``e2`` = ``up`` projected into it.

        For a horizontal plane (``up`` ∥ normal) ``e2`` is world +Y projected (north up; a floor
        seen from above) — or world −Y for a ceiling seen from below (normal down).
        """
        n = np.asarray(normal, float)
        nn = np.linalg.norm(n)
        if nn == 0:
            raise DegenerateGeometryError("plane normal is zero")
        n = n / nn
        up = np.asarray(up, float)
        e2 = up - n * (up @ n)
        if np.linalg.norm(e2) < 1e-9 * max(np.linalg.norm(up), 1.0):
            e2 = np.array([0.0, 1.0 if n[2] >= 0 else -1.0, 0.0])
            e2 = e2 - n * (e2 @ n)
        e2 /= np.linalg.norm(e2)
        e1 = np.cross(e2, n)
        return cls(origin=np.asarray(origin, float), e1=e1, e2=e2)

    @classmethod
    def from_points(cls, p1, p2, p3, up=(0.0, 0.0, 1.0), toward=None) -> "OrthoPlane":
        """Plane through three points; origin ``p1``; normal ``(p2 − p1) × (p3 − p1)`` flipped
        towards ``toward`` (e.g. a camera centre) when given."""
        p1, p2, p3 = (np.asarray(p, float).reshape(3) for p in (p1, p2, p3))
        n = np.cross(p2 - p1, p3 - p1)
        scale = max(np.linalg.norm(p2 - p1), np.linalg.norm(p3 - p1), 1e-300)
        if np.linalg.norm(n) < 1e-9 * scale ** 2:
            raise CollinearPointsError("the three plane points are collinear or coincide")
        if toward is not None and (np.asarray(toward, float) - p1) @ n < 0:
            n = -n
        return cls.from_normal(p1, n, up)

    @classmethod
    def fit(cls, points, up=(0.0, 0.0, 1.0), toward=None) -> "OrthoPlane":
        """Best-fit (least-squares, SVD) plane of ``points (N, 3)``; origin = their centroid."""
        P = np.asarray(points, float).reshape(-1, 3)
        if len(P) < 3:
            raise TooFewPointsError(f"a best-fit plane needs at least 3 points, got {len(P)}")
        c = P.mean(axis=0)
        _, s, Vt = np.linalg.svd(P - c, full_matrices=False)
        if s[1] < 1e-9 * max(s[0], 1e-300):
            raise CollinearPointsError("the points are collinear: the plane is undetermined")
        n = Vt[2]
        if toward is not None and (np.asarray(toward, float) - c) @ n < 0:
            n = -n
        return cls.from_normal(c, n, up)

    def to_map(self, X) -> np.ndarray:
        """Plane coordinates ``(N, 3)`` = (a, b, h) of world points ``(N, 3)``."""
        return (np.asarray(X, float).reshape(-1, 3) - self.origin) @ self.world_from_map

    def to_world(self, abh) -> np.ndarray:
        """World points ``(N, 3)`` of plane coordinates ``(N, 3)``."""
        return self.origin + np.asarray(abh, float).reshape(-1, 3) @ self.world_from_map.T

    def to_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "e1": self.e1.tolist(), "e2": self.e2.tolist(),
                "normal": self.normal.tolist()}


# --------------------------------------------------------------------------------- grid
#: cells of rounding slack when a grid covers an extent: survey coordinates / gsd reach ~1e8
#: cells, where float64 rounding is ~1e-8 cell; an extent within 1e-6 cell of a whole number of
#: cells is that number (no extra row or column of empty cells)
GRID_SLACK_CELLS = 1e-6


@dataclass
class OrthoGrid:
    """North-up raster in the map frame: upper-left corner, cell size, size in cells.

    Cell ``(row, col)`` covers ``a`` in ``[x_min + col·gsd, x_min + (col + 1)·gsd]`` and ``b`` in
    ``[y_max − (row + 1)·gsd, y_max − row·gsd]``; its centre is at ``+½`` of that.
    """

    x_min: float
    y_max: float
    gsd: float
    width: int
    height: int

    @classmethod
    def covering(cls, x0: float, y0: float, x1: float, y1: float, gsd: float, snap: bool = True) -> "OrthoGrid":
        """The grid of cell size ``gsd`` covering ``[x0, x1] × [y0, y1]`` (the one window rule of
        the orthophotos, photoplans and the add-on's ortho renders).

        With ``snap`` the upper-left corner moves outwards onto a multiple of ``gsd`` (``x_min =
        ⌊x0/gsd⌋·gsd``, ``y_max = ⌈y1/gsd⌉·gsd``) so neighbouring areas share one pixel grid.  The
        size is ``⌈extent/gsd − slack⌉`` cells (:data:`GRID_SLACK_CELLS`), at least 1.
        """
        if not gsd > 0:
            raise InputError("<ortho grid>", None, "gsd", f"{gsd}: the cell size must be positive")
        if not (np.isfinite([x0, y0, x1, y1]).all() and x1 >= x0 and y1 >= y0):
            raise DegenerateGeometryError(f"the ortho area [{x0}, {x1}] × [{y0}, {y1}] is empty or not finite")
        if snap:
            x0 = np.floor(x0 / gsd + 1e-9) * gsd
            y1 = np.ceil(y1 / gsd - 1e-9) * gsd
        W = int(np.ceil((x1 - x0) / gsd - GRID_SLACK_CELLS))
        H = int(np.ceil((y1 - y0) / gsd - GRID_SLACK_CELLS))
        return cls(float(x0), float(y1), float(gsd), max(W, 1), max(H, 1))

    def world_file(self) -> list[float]:
        """The six ESRI world-file numbers ``[gsd, 0, 0, −gsd, a, b]`` (centre of the upper-left
        cell; :func:`engine.io.raster.world_file_numbers`)."""
        from ..io.raster import world_file_numbers
        return world_file_numbers(self.x_min, self.y_max, self.gsd, self.gsd)

    @property
    def x_max(self) -> float:
        return self.x_min + self.width * self.gsd

    @property
    def y_min(self) -> float:
        return self.y_max - self.height * self.gsd

    def centres(self, r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        """Map coordinates ``(a, b)`` of the cell centres of rows ``r0:r1``, cols ``c0:c1``."""
        a = self.x_min + (np.arange(c0, c1, dtype=float) + 0.5) * self.gsd
        b = self.y_max - (np.arange(r0, r1, dtype=float) + 0.5) * self.gsd
        return np.broadcast_to(a[None, :], (r1 - r0, c1 - c0)), np.broadcast_to(b[:, None], (r1 - r0, c1 - c0))

    def to_dict(self) -> dict:
        return {"x_min": self.x_min, "y_max": self.y_max, "gsd": self.gsd, "width": self.width,
                "height": self.height}


def _dem_extent(dem: DEM):
    H, W = dem.z.shape
    return dem.x_min, dem.y_max - H * dem.dy, dem.x_min + W * dem.dx, dem.y_max


def check_grid_size(x0, y0, x1, y1, gsd, max_pixels=None, bytes_per_cell: float | None = None) -> float:
    """The number of cells of a grid of cell size ``gsd`` over ``[x0, x1] × [y0, y1]``, estimated
    before anything is allocated; refused above ``max_pixels`` (None = no limit).

    Raises
    ------
    InputError
        ``<ortho options>: max_pixels:`` with the estimate (cells, and memory with
        ``bytes_per_cell`` = bands × bytes per sample).
    """
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        n = (abs(x1 - x0) / gsd + 2.0) * (abs(y1 - y0) / gsd + 2.0)
    if max_pixels is not None and not n <= max_pixels:
        mem = "" if bytes_per_cell is None else f", about {n * bytes_per_cell / 2 ** 30:.3g} GiB"
        raise InputError("<ortho options>", None, "max_pixels",
                         f"the ortho grid of {abs(x1 - x0):.4g} × {abs(y1 - y0):.4g} at cell size {gsd:g} would have "
                         f"{n:.3g} cells{mem} > {max_pixels}: use a larger cell size, a smaller area or raise "
                         "max_pixels")
    return float(n)


def _snap_grid(x0, y0, x1, y1, gsd, align=True, max_pixels=None, bytes_per_cell=None) -> OrthoGrid:
    if not (x1 > x0 and y1 > y0):
        raise DegenerateGeometryError("the orthophoto area is empty (photo footprint outside the DEM/plane)")
    check_grid_size(x0, y0, x1, y1, gsd, max_pixels, bytes_per_cell)
    return OrthoGrid.covering(x0, y0, x1, y1, gsd, snap=align)


# ------------------------------------------------------------------------ surfaces/views
@dataclass
class OrthoView:
    """One oriented photo for a mosaic: pixels ``image`` (array-like, ``(H, W[, C])``), its
    ``camera`` and pose ``R`` (world_from_photo), ``X0``; ``id`` for reports."""

    image: object
    camera: Camera
    R: np.ndarray
    X0: np.ndarray
    id: str = ""


class _Surface:
    """Relief of the ortho in the map frame: ``h(a, b)`` (DEM or zero) and map → world."""

    def __init__(self, surface, relief: DEM | None = None):
        if isinstance(surface, DEM):
            self.plane = None
            self.relief = surface
        elif isinstance(surface, OrthoPlane):
            self.plane = surface
            self.relief = relief
        else:
            raise TypeError("surface must be a DEM or an OrthoPlane")
        z = None if self.relief is None else np.asarray(self.relief.z)
        self._z = z
        if z is not None:
            fin = np.isfinite(z)
            if not fin.any():
                raise DegenerateGeometryError("the DEM has no valid cells")
            self.hmin, self.hmax = float(np.min(z[fin])), float(np.max(z[fin]))
        else:
            self.hmin = self.hmax = 0.0

    def height(self, a, b) -> np.ndarray:
        if self._z is None:
            return np.zeros(np.shape(a))
        return _bilinear(self._z, self.relief, a, b)

    def height_grid(self, a, b) -> np.ndarray:
        """Heights ``(len(b), len(a))`` on the axis-parallel grid ``a (w,)`` × ``b (h,)``."""
        if self._z is None:
            return np.zeros((len(b), len(a)))
        return _bilinear_grid(self._z, self.relief, a, b)

    def to_map(self, X) -> np.ndarray:
        return np.asarray(X, float).reshape(-1, 3) if self.plane is None else self.plane.to_map(X)

    def to_world(self, abh) -> np.ndarray:
        return abh if self.plane is None else self.plane.to_world(abh)

    def extent(self):
        return None if self.relief is None else _dem_extent(self.relief)


def _axis_cells(q, n: int):
    """Bilinear cell along one grid axis of ``n`` samples at fractional index ``q``.

    Returns ``inside`` (q within [0, n − 1]), the lower and upper sample indices ``i0, i1``
    (clipped into the grid) and the fraction ``t`` in [0, 1] between them; all shaped as ``q``.
    """
    inside = (q >= 0) & (q <= n - 1)
    i0 = np.clip(np.floor(q).astype(np.int64), 0, max(n - 2, 0))
    t = np.clip(q - i0, 0.0, 1.0)
    i1 = np.minimum(i0 + 1, n - 1)
    return inside, i0, i1, t


def _bilinear(z: np.ndarray, dem: DEM, X, Y) -> np.ndarray:
    """Bilinear height (same result as :meth:`DEM.sample`) without converting the whole grid."""
    c = (np.asarray(X, float) - dem.x_min) / dem.dx - 0.5
    r = (dem.y_max - np.asarray(Y, float)) / dem.dy - 0.5
    H, W = z.shape
    cin, c0, c1, tc = _axis_cells(c, W)
    rin, r0, r1, tr = _axis_cells(r, H)
    inside = cin & rin
    z00, z01, z10, z11 = z[r0, c0], z[r0, c1], z[r1, c0], z[r1, c1]
    val = (1 - tr) * ((1 - tc) * z00 + tc * z01) + tr * ((1 - tc) * z10 + tc * z11)
    return np.where(inside, val, np.nan)


def _bilinear_grid(z: np.ndarray, dem: DEM, a, b) -> np.ndarray:
    """:func:`_bilinear` on a grid ``a (w,)`` × ``b (h,)`` parallel to the DEM axes, separably.

    Interpolates along the DEM rows for the grid columns first, then between those rows: the
    same bilinear value (and the same NaN rule) as :meth:`DEM.sample`, at ~4 operations per cell.
    """
    H, W = z.shape
    c = (np.asarray(a, float) - dem.x_min) / dem.dx - 0.5
    r = (dem.y_max - np.asarray(b, float)) / dem.dy - 0.5
    cin, c0, c1, tc = _axis_cells(c, W)
    rin, r0, r1, tr = _axis_cells(r, H)
    lo, hi = int(r0.min()), int(r1.max()) + 1
    sub = np.asarray(z[lo:hi], dtype=float)
    Zc = sub[:, c0] * (1.0 - tc) + sub[:, c1] * tc           # (rows, w)
    out = Zc[r0 - lo] * (1.0 - tr)[:, None] + Zc[r1 - lo] * tr[:, None]
    out[~rin, :] = np.nan
    out[:, ~cin] = np.nan
    return out



def _pixels_from_photo_frame(camera: Camera, dx, dy, dz):
    """Measured pixel coordinates ``u, v`` (shape of the inputs) and the in-front mask.

    ``dx, dy, dz`` are the photo-frame components of ``X − X0``; they are overwritten.
    """
    front = dz < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.divide(-1.0, dz, out=dz)
        # normalised coordinates with y down: x = x'/f = d_x/(−d_z), y = −y'/f = −d_y/(−d_z)
        xn = np.multiply(dx, iz, out=dx)
        yn = np.multiply(dy, iz, out=dy)
    np.negative(yn, out=yn)
    if camera.has_distortion:
        uv = camera.normalized_to_pixel(np.stack([xn, yn], axis=-1).astype(float))
        return uv[..., 0], uv[..., 1], front
    if camera.b2:
        u = xn * (camera.f + camera.b1)
        u += camera.b2 * yn
    else:
        u = xn
        u *= camera.f + camera.b1
    u += camera.cx
    v = yn
    v *= camera.f
    v += camera.cy
    return u, v, front


def _project_grid(camera: Camera, R, X0, surf, a, b, hgt):
    """Pixels ``(h·w, 2)`` and in-front mask of the map-frame grid ``a (w,)`` × ``b (h,)`` with
    heights ``hgt (h, w)``, separably: ``d = (abh − X0_map) · Mᵀ R`` (M = world_from_map)."""
    R = np.asarray(R, float)
    X0m = surf.to_map(np.asarray(X0, float)[None])[0]
    G = R if surf.plane is None else surf.plane.world_from_map.T @ R   # rows: e1ᵀR, e2ᵀR, nᵀR
    # differences to the projection centre in float64, then the ray arithmetic in float32
    # (_RAY_DTYPE): |X − X0| ≤ 10 km keeps the rounding below 1e-3 px; exact per cell, so the
    # result still does not depend on the tiling
    ft = _RAY_DTYPE
    da = (np.asarray(a, float) - X0m[0]).astype(ft)
    db = (np.asarray(b, float) - X0m[1]).astype(ft)
    dh = np.subtract(hgt, X0m[2]).astype(ft)
    Gt = G.astype(ft)
    comps = []
    for k in range(3):
        c = dh * Gt[2, k]
        c += da[None, :] * Gt[0, k]
        c += db[:, None] * Gt[1, k]
        comps.append(c)
    return _pixels_from_photo_frame(camera, *comps)


def visible_from(P_map, X0_map, dsm: DEM, step: float | None = None, tol_m: float | None = None,
                 start: float | None = None) -> np.ndarray:
    """Which points see the projection centre over the DSM (seed 1460-1491, hidden areas).

    March from each point ``P`` towards ``X0`` in horizontal steps of ``step`` (default half a
    DSM cell) until the ray is above the highest DSM cell; the point is *occluded* if at some
    step the DSM (bilinear) is higher than the ray by more than ``tol_m`` (default 0.1 cell).
    The first sample is at ``start`` (default one step) so a point never hides itself.

    Parameters
    ----------
    P_map : (N, 3) points in the DSM's frame (world for terrain, plane frame for a facade).
    X0_map : (3,) projection centre in the same frame.
    dsm : DEM

    Returns
    -------
    (N,) bool, True = visible.  Points with non-finite coordinates are False.
    """
    P = np.asarray(P_map, float).reshape(-1, 3)
    X0 = np.asarray(X0_map, float).reshape(3)
    cell = min(dsm.dx, dsm.dy)
    step = 0.5 * cell if step is None else float(step)
    tol = 0.1 * cell if tol_m is None else float(tol_m)
    start = step if start is None else float(start)
    z = np.asarray(dsm.z)
    fin = np.isfinite(z)
    zmax = float(np.max(z[fin])) if fin.any() else -np.inf
    ok = np.isfinite(P).all(axis=1)
    vis = ok.copy()
    D = X0 - P
    hl = np.hypot(D[:, 0], D[:, 1])
    # horizontal distance the ray needs to climb above zmax (or to reach the camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = D[:, 2] / hl  # rise per horizontal metre
        need = np.where(D[:, 2] > 0, np.minimum((zmax - P[:, 2]) / slope, hl), hl)
    need = np.where(hl > 1e-12, need, 0.0)
    idx = np.nonzero(ok & (need >= start))[0]
    if idx.size == 0:
        return vis
    ux = D[idx, 0] / hl[idx]
    uy = D[idx, 1] / hl[idx]
    sl = slope[idx]
    need_i = need[idx]
    Px, Py, Pz = P[idx, 0], P[idx, 1], P[idx, 2]
    s = start
    act = np.arange(idx.size)
    while act.size:
        X = Px[act] + s * ux[act]
        Y = Py[act] + s * uy[act]
        zr = Pz[act] + s * sl[act]
        zd = _bilinear(z, dsm, X, Y)
        occ = np.isfinite(zd) & (zd > zr + tol)
        vis[idx[act[occ]]] = False
        keep = ~occ & (s + step <= need_i[act] + step)
        act = act[keep]
        s += step
        if s > need_i.max() + step:
            break
    return vis


# ------------------------------------------------------------------------ resampling
def _cv2_flag(method):
    import cv2
    return {"nearest": cv2.INTER_NEAREST, "bilinear": cv2.INTER_LINEAR, "bicubic": cv2.INTER_CUBIC}[method]


def _sample_image(image, u, v, ok, method, out, nodata=None):
    """Resample ``image`` at measured pixels ``u, v`` where ``ok``, writing into ``out``.

    ``u, v, ok`` have one shape ``S`` (2-D tile maps, or 1-D), ``out`` has shape ``S + (C,)``
    and keeps its values where not ``ok`` (or gets ``nodata`` there when given; ``u, v`` may
    then be overwritten).  Reads only the image window the points need
    (array-like slicing, e.g. an ``np.memmap``).
    """
    import cv2

    if not ok.any():
        return
    if u.ndim != 2 or u.shape[1] > 16384:   # cv2 maps must stay below 32767 columns
        n = u.size
        width = 1024
        rows = -(-n // width)
        pad = rows * width - n
        def sq(x, fill):
            return np.concatenate([x.ravel(), np.full(pad, fill, x.dtype)]).reshape(rows, width)
        tmp = np.empty((rows, width) + out.shape[u.ndim:], out.dtype)
        _sample_image(image, sq(u, 0.0), sq(v, 0.0), sq(ok, False), method, tmp)
        flat = tmp.reshape((rows * width,) + out.shape[u.ndim:])[:n].reshape(out.shape)
        out[ok] = flat[ok]
        return
    Hs, Ws = image.shape[:2]
    m = _MARGIN[method]
    whole = type(image) is np.ndarray and image.flags.c_contiguous and Hs < 32000 and Ws < 32000
    if whole:  # in memory: no window (OpenCV takes the whole photo as it is)
        r0 = c0 = 0
        win = image
    else:      # array-like on disk (np.memmap, zarr, ...): read only the window of this tile
        c0 = max(int(np.floor(np.min(u, where=ok, initial=np.inf) - 0.5)) - m, 0)
        c1 = min(int(np.ceil(np.max(u, where=ok, initial=-np.inf) - 0.5)) + m + 1, Ws)
        r0 = max(int(np.floor(np.min(v, where=ok, initial=np.inf) - 0.5)) - m, 0)
        r1 = min(int(np.ceil(np.max(v, where=ok, initial=-np.inf) - 0.5)) + m + 1, Hs)
        win = np.asarray(image[r0:r1, c0:c1])
    if win.ndim == 2:
        win = win[..., None]
    C = win.shape[2]
    # array position (row, col) = (v − ½, u − ½)
    if method == "nearest":  # nearest pixel centre, ties to the right/down (exact integers)
        cq = np.floor(u)
        rq = np.floor(v)
    elif whole and method != "keys":  # position independent of the tile: OpenCV rounds itself
        cq = u - 0.5
        rq = v - 0.5
    else:  # snap to OpenCV's 1/32-px grid before removing the window offset
        cq = u * _TAB
        cq -= 0.5 * _TAB
        np.rint(cq, out=cq)
        cq *= 1.0 / _TAB
        rq = v * _TAB
        rq -= 0.5 * _TAB
        np.rint(rq, out=rq)
        rq *= 1.0 / _TAB
    if c0:
        cq -= c0
    if r0:
        rq -= r0
    bad = ~ok
    cq[bad] = -1.0
    rq[bad] = -1.0
    if method == "keys":
        from ..orientation.epipolar import _cubic_convolution  # seed's cubic convolution, a = −0.5 (reused)
        vals = np.stack([_cubic_convolution(win[..., k].astype(float), rq[ok], cq[ok]) for k in range(C)], axis=-1)
        if np.issubdtype(out.dtype, np.integer):
            info = np.iinfo(out.dtype)
            vals = np.clip(np.round(vals), info.min, info.max)
        out[ok] = vals.astype(out.dtype).reshape(out[ok].shape)
        return
    work_dtype = win.dtype
    if work_dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        work_dtype = np.dtype(np.float32)
    if win.dtype != work_dtype or not win.flags.c_contiguous:
        win = np.ascontiguousarray(win, dtype=work_dtype)
    mapx = cq if cq.dtype == np.float32 else cq.astype(np.float32)
    mapy = rq if rq.dtype == np.float32 else rq.astype(np.float32)
    flag = _cv2_flag(method)
    if (nodata is not None and out.dtype == work_dtype and out.ndim == u.ndim + 1 and C <= 4
            and out.flags.c_contiguous):  # remap straight into the output tile, then no-data
        dst = out if C > 1 else out[..., 0]
        r = cv2.remap(win if C > 1 else win[..., 0], mapx, mapy, flag, dst=dst, borderMode=cv2.BORDER_REPLICATE)
        if not np.shares_memory(r, dst):
            dst[...] = r.reshape(dst.shape)
        out[bad] = nodata
        return
    res = np.empty(u.shape + (C,), work_dtype)
    for k in range(0, C, 4):
        chunk = win[..., k:k + 4]
        src = chunk[..., 0] if chunk.shape[2] == 1 else np.ascontiguousarray(chunk)
        r = cv2.remap(src, mapx, mapy, flag, borderMode=cv2.BORDER_REPLICATE)
        res[..., k:k + chunk.shape[2]] = r.reshape(u.shape + (chunk.shape[2],))
    res = res.reshape(out.shape)
    if res.dtype != out.dtype:
        res = res.astype(out.dtype)
    np.copyto(out, res, where=ok.reshape(ok.shape + (1,) * (out.ndim - ok.ndim)))


# ---------------------------------------------------------------------------- results
@dataclass
class OrthoResult:
    """An orthophoto (or mosaic) and its statistics.

    ``image`` ``(H, W[, C])`` has the photo's dtype (None when streamed to a file); ``valid``
    ``(H, W)`` bool; ``grid`` the map-frame raster; ``plane`` the plane frame (None = terrain in
    world XY); ``n_valid`` cells with data, ``coverage`` = n_valid / cells; ``n_occluded`` cells
    dropped by the visibility test; ``seconds`` wall time.
    """

    image: np.ndarray | None = field(repr=False)
    valid: np.ndarray | None = field(repr=False)
    grid: OrthoGrid
    nodata: float
    resampling: str
    n_valid: int
    n_occluded: int = 0
    seconds: float = 0.0
    plane: OrthoPlane | None = None
    files: list = field(default_factory=list)
    views: list = field(default_factory=list)
    source_counts: dict = field(default_factory=dict)

    @property
    def coverage(self) -> float:
        return self.n_valid / float(self.grid.width * self.grid.height)

    @property
    def x_min(self):
        return self.grid.x_min

    @property
    def y_max(self):
        return self.grid.y_max

    @property
    def gsd(self):
        return self.grid.gsd

    def to_dict(self) -> dict:
        nod = self.nodata
        return {"grid": self.grid.to_dict(), "nodata": nod if np.isfinite(nod) else str(nod),
                "resampling": self.resampling, "n_valid": int(self.n_valid), "coverage": self.coverage,
                "n_occluded": int(self.n_occluded), "seconds": self.seconds,
                "plane": None if self.plane is None else self.plane.to_dict(), "files": list(self.files),
                "views": list(self.views), "source_counts": dict(self.source_counts)}


def _default_nodata(dtype) -> float:
    return float("nan") if np.issubdtype(np.dtype(dtype), np.floating) else 0.0




# --------------------------------------------------------------------- footprint/grid
def footprint(camera: Camera, R, X0, surf: _Surface, n_side: int = 16):
    """Map-frame bounding box ``(a_min, b_min, a_max, b_max)`` of a photo on the relief.

    The frame border (``n_side`` points per side) is intersected with the relief's lowest and
    highest planes ``h = h_min, h_max`` (a conservative box), rays not reaching them are
    ignored.  Returns None when no ray meets the relief.
    """
    W, H = float(camera.width), float(camera.height)
    t = np.linspace(0.0, 1.0, n_side + 1)
    uv = np.concatenate([np.column_stack([t * W, np.zeros_like(t)]), np.column_stack([np.full_like(t, W), t * H]),
                         np.column_stack([t * W, np.full_like(t, H)]), np.column_stack([np.zeros_like(t), t * H])])
    d_world = rays_from_pixels(camera, R, uv)
    Xm0 = surf.to_map(np.asarray(X0, float)[None])[0]
    dm = d_world if surf.plane is None else d_world @ surf.plane.world_from_map
    pts = []
    for h in {surf.hmin, surf.hmax}:
        with np.errstate(divide="ignore", invalid="ignore"):
            m = (h - Xm0[2]) / dm[:, 2]
        good = np.isfinite(m) & (m > 0)
        if good.any():
            pts.append(Xm0[:2] + m[good, None] * dm[good, :2])
    if not pts:
        return None
    P = np.concatenate(pts)
    return float(P[:, 0].min()), float(P[:, 1].min()), float(P[:, 0].max()), float(P[:, 1].max())


def ortho_grid(views: Sequence[OrthoView], surf: _Surface, gsd_m: float, bounds=None, align=True,
               max_pixels: int | None = None, bytes_per_cell: float | None = None) -> OrthoGrid:
    """Grid over ``bounds`` or the union of the views' footprints ∩ the relief's extent; a grid of
    more than ``max_pixels`` cells is refused before it is made (:func:`check_grid_size`)."""
    if not (gsd_m > 0):
        raise ValueError("gsd_m must be positive")
    if bounds is None:
        boxes = [footprint(v.camera, v.R, v.X0, surf) for v in views]
        boxes = [b for b in boxes if b is not None]
        ext = surf.extent()
        if not boxes:
            if ext is None:
                raise DegenerateGeometryError("no image ray meets the ortho plane (plane behind the cameras?)")
            boxes = [ext]
        x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
        x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
        if ext is not None:
            x0, y0, x1, y1 = max(x0, ext[0]), max(y0, ext[1]), min(x1, ext[2]), min(y1, ext[3])
        return _snap_grid(x0, y0, x1, y1, gsd_m, align, max_pixels, bytes_per_cell)
    x0, y0, x1, y1 = (float(v) for v in bounds)
    return _snap_grid(x0, y0, x1, y1, gsd_m, False, max_pixels, bytes_per_cell)


def planned_grid(views: Sequence[OrthoView], dem, gsd_m: float, bounds=None, *, relief: DEM | None = None,
                 align: bool = True, max_pixels: int | None = None, bytes_per_cell: float | None = None) -> OrthoGrid:
    """The grid an orthophoto (one view) or a mosaic (all views) of ``dem`` will have, from the
    cameras alone (the views' images are not read): a front end checks every size
    (``max_pixels``, :func:`check_grid_size`) before the long work starts."""
    return ortho_grid(views, _Surface(dem, relief), gsd_m, bounds, align, max_pixels, bytes_per_cell)


# ------------------------------------------------------------------------ tile kernels
class _Tile:
    """Cells ``r0:r1 × c0:c1`` of a grid: centre coordinates ``a (w,)``, ``b (h,)``, heights."""

    def __init__(self, surf: _Surface, grid: OrthoGrid, r0, r1, c0, c1):
        self.a = grid.x_min + (np.arange(c0, c1, dtype=float) + 0.5) * grid.gsd
        self.b = grid.y_max - (np.arange(r0, r1, dtype=float) + 0.5) * grid.gsd
        self.h = surf.height_grid(self.a, self.b)
        self.okh = np.isfinite(self.h).ravel()
        self._abh = None

    @property
    def abh(self) -> np.ndarray:
        if self._abh is None:
            A, B = np.meshgrid(self.a, self.b)
            self._abh = np.column_stack([A.ravel(), B.ravel(), self.h.ravel()])
        return self._abh


def _map_points(surf: _Surface, grid: OrthoGrid, r0, r1, c0, c1) -> _Tile:
    return _Tile(surf, grid, r0, r1, c0, c1)


def _view_tile(view: OrthoView, surf: _Surface, tile: _Tile, method, C, dtype, nodata, occlusion: DEM | None,
               vis_kw=None, count=None):
    """Values ``(N, C)``, valid ``(N,)`` and the occluded count of one photo on one tile
    (counted over the cells of the boolean mask ``count`` (N,) when given, e.g. without the
    overlapping margins of mosaic tiles)."""
    u, v, front = _project_grid(view.camera, view.R, view.X0, surf, tile.a, tile.b, tile.h)
    Hs, Ws = view.image.shape[:2]
    with np.errstate(invalid="ignore"):
        ok = front & (u >= 0) & (u <= Ws) & (v >= 0) & (v <= Hs)
    ok = ok.ravel() & tile.okh
    n_occ = 0
    if occlusion is not None and ok.any():
        X0m = surf.to_map(np.asarray(view.X0, float)[None])[0]
        vis = visible_from(tile.abh[ok], X0m, occlusion, **(vis_kw or {}))
        n_occ = int((~vis).sum()) if count is None else int((~vis & count[ok]).sum())
        idx = np.nonzero(ok)[0]
        ok[idx[~vis]] = False
    h, w = u.shape
    out = np.full((h, w, C), nodata, dtype=dtype)
    _sample_image(view.image, u, v, ok.reshape(h, w), method, out, nodata)
    return out.reshape(h * w, C), ok, n_occ


def _cell_bytes(C, dtype) -> float:
    """Bytes of one output cell: bands × bytes per sample."""
    return float(max(int(C or 1), 1) * np.dtype(dtype).itemsize)


def _prep(image, resampling, nodata):
    if resampling not in RESAMPLING:
        raise InputError("<ortho options>", None, "resampling",
                         f"unknown resampling {resampling!r}; choose one of {', '.join(RESAMPLING)}")
    shp = image.shape
    if len(shp) not in (2, 3):
        raise ValueError("image must be (H, W) or (H, W, C)")
    C = 1 if len(shp) == 2 else int(shp[2])
    dtype = np.dtype(image.dtype)
    nod = _default_nodata(dtype) if nodata is None else float(nodata)
    return C, dtype, nod


def _default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def iter_ortho_tiles(image, camera: Camera, R, X0, dem, gsd_m: float | None = None, *, grid: OrthoGrid | None = None,
                     bounds=None, resampling: str = "bilinear", nodata=None, tile_px: int = 1024,
                     relief: DEM | None = None, occlusion: DEM | None = None, vis_kw=None, progress=None,
                     stats: dict | None = None, workers: int | None = None, post: Callable | None = None,
                     max_pixels: int | None = None):
    """Generator of ``(r0, c0, values (h, w[, C]), valid (h, w))`` tiles in row-major order.

    Same parameters as :func:`orthorectify`; ``grid`` overrides ``gsd_m``/``bounds``.
    ``stats`` (dict) receives ``grid``, ``n_valid``, ``n_occluded``.  Tiles are computed by
    ``workers`` threads (numpy and OpenCV release the GIL) with at most ``workers + 1`` tiles in
    flight, so memory stays bounded; the result does not depend on ``workers``.  ``post(values)``
    (optional) runs in the worker too and replaces ``values`` (e.g. tile compression).
    """
    from concurrent.futures import ThreadPoolExecutor

    C, dtype, nod = _prep(image, resampling, nodata)
    surf = _Surface(dem, relief)
    view = OrthoView(image, camera, np.asarray(R, float), np.asarray(X0, float))
    if grid is None:
        grid = ortho_grid([view], surf, gsd_m, bounds, max_pixels=max_pixels, bytes_per_cell=_cell_bytes(C, dtype))
    if stats is not None:
        stats.update(grid=grid, n_valid=0, n_occluded=0)
    T = int(tile_px)
    boxes = [(r0, min(r0 + T, grid.height), c0, min(c0 + T, grid.width))
             for r0 in range(0, grid.height, T) for c0 in range(0, grid.width, T)]
    nt = len(boxes)
    multiband = len(image.shape) == 3

    def work(box):
        r0, r1, c0, c1 = box
        w = c1 - c0
        vals = np.empty((r1 - r0, w, C), dtype)
        ok = np.empty((r1 - r0, w), bool)
        n_occ = 0
        step = max(1, _BLOCK_CELLS // w)  # cache-sized row blocks (results do not depend on it)
        for s0 in range(r0, r1, step):
            s1 = min(s0 + step, r1)
            tile = _map_points(surf, grid, s0, s1, c0, c1)
            bv, bo, bn = _view_tile(view, surf, tile, resampling, C, dtype, nod, occlusion, vis_kw)
            vals[s0 - r0:s1 - r0] = bv.reshape(s1 - s0, w, C)
            ok[s0 - r0:s1 - r0] = bo.reshape(s1 - s0, w)
            n_occ += bn
        shape = (r1 - r0, c1 - c0) + ((C,) if multiband else ())
        vals = vals.reshape(shape)
        return (vals if post is None else post(vals)), ok, n_occ

    nw = _default_workers() if workers is None else max(1, int(workers))
    report_progress(progress, 0.0, f"tile 1/{nt}")
    cv2_threads = None
    if nw > 1 and resampling != "keys":
        import cv2

        # our workers already keep the cores busy: OpenCV's own pool on every small remap
        # block only oversubscribes them (restored when the generator ends)
        cv2_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
    with ThreadPoolExecutor(max_workers=nw) as ex:
        pending = []
        nxt = 0
        try:
            for k in range(nt):
                while nxt < nt and len(pending) < nw + 1:
                    pending.append(ex.submit(work, boxes[nxt]))
                    nxt += 1
                vals, ok, n_occ = pending.pop(0).result()
                if stats is not None:
                    stats["n_valid"] += int(ok.sum())
                    stats["n_occluded"] += n_occ
                yield boxes[k][0], boxes[k][2], vals, ok
                if k + 1 < nt:
                    report_progress(progress, (k + 1) / nt, f"tile {k + 2}/{nt}")
        finally:
            for f in pending:
                f.cancel()
            if cv2_threads is not None:
                cv2.setNumThreads(cv2_threads)
    report_progress(progress, 1.0, "done")


def orthorectify(image, camera: Camera, R, X0, dem, gsd_m: float, bounds=None, resampling: str = "bilinear",
                 nodata=None, tile_px: int = 1024, progress: Callable | None = None, *, relief: DEM | None = None,
                 true_ortho: bool = False, dsm: DEM | None = None, occlusion_step: float | None = None,
                 occlusion_tol_m: float | None = None, align: bool = True, workers: int | None = None,
                 max_pixels: int | None = None) -> OrthoResult:
    """Orthophoto of one photo by the indirect method (seed 1424-1455).

    Parameters
    ----------
    image : (H, W) or (H, W, C) array-like
        uint8, uint16 or float photo; may be an ``np.memmap`` (only the needed window of each
        tile is read).  ``image[row, col]`` is the pixel centred at ``(col + ½, row + ½)``.
    camera : Camera
    R, X0 : (3, 3) world_from_photo rotation, (3,) projection centre.
    dem : DEM or OrthoPlane
        Terrain (heights over world XY) or a plane frame (then ``relief`` gives heights along
        its normal, default the plane itself).
    gsd_m : float
        Cell size in map units (metres).
    bounds : (a_min, b_min, a_max, b_max), optional
        Map-frame area; default the photo footprint ∩ DEM extent, snapped to multiples of
        ``gsd_m`` when ``align``.
    resampling : {"nearest", "bilinear", "bicubic", "keys"}
    nodata : float, optional
        Value of cells without data (default 0 for integer, NaN for float photos).
    tile_px : int
        Tile size; results do not depend on it.
    progress : callable, optional
        ``progress(fraction, message)``; ``False`` raises :class:`engine.errors.Cancelled`.
    true_ortho : bool
        Drop cells the photo cannot see over ``dsm`` (default: ``dem`` itself, or ``relief``).
    occlusion_step, occlusion_tol_m : float, optional
        See :func:`visible_from`.
    workers : int, optional
        Threads computing tiles (default ``min(4, cpu_count)``); results do not depend on it.
    max_pixels : int, optional
        Largest grid [cells] (None = no limit); estimated before the raster is allocated
        (:func:`check_grid_size`, ``InputError`` naming ``max_pixels``).

    Returns
    -------
    OrthoResult
    """
    t0 = time.perf_counter()
    C, dtype, nod = _prep(image, resampling, nodata)
    surf = _Surface(dem, relief)
    view = OrthoView(image, camera, np.asarray(R, float), np.asarray(X0, float))
    grid = ortho_grid([view], surf, gsd_m, bounds, align, max_pixels, _cell_bytes(C, dtype) + 1)
    occ = None
    if true_ortho:
        occ = dsm if dsm is not None else surf.relief
        if occ is None:
            raise DegenerateGeometryError("true ortho needs a DSM (or relief) for the visibility test")
    shape = (grid.height, grid.width) + ((C,) if len(image.shape) == 3 else ())
    out = np.empty(shape, dtype)
    valid = np.zeros((grid.height, grid.width), bool)
    stats: dict = {}
    vis_kw = {"step": occlusion_step, "tol_m": occlusion_tol_m}
    for r0, c0, vals, ok in iter_ortho_tiles(image, camera, R, X0, dem, grid=grid, resampling=resampling,
                                             nodata=nod, tile_px=tile_px, relief=relief, occlusion=occ,
                                             vis_kw=vis_kw, progress=progress, stats=stats, workers=workers):
        out[r0:r0 + vals.shape[0], c0:c0 + vals.shape[1]] = vals
        valid[r0:r0 + ok.shape[0], c0:c0 + ok.shape[1]] = ok
    return OrthoResult(image=out, valid=valid, grid=grid, nodata=nod, resampling=resampling,
                       n_valid=stats["n_valid"], n_occluded=stats["n_occluded"],
                       seconds=time.perf_counter() - t0, plane=surf.plane)


def write_orthophoto(path, image, camera: Camera, R, X0, dem, gsd_m: float, bounds=None,
                     resampling: str = "bilinear", nodata=None, tile_px: int = 1024, progress=None, *,
                     relief: DEM | None = None, true_ortho: bool = False, dsm: DEM | None = None,
                     georef=None, epsg=None, world_file=True, prj=True, align: bool = True,
                     compression: str | None = "zlib", workers: int | None = None,
                     compression_level: int = 1, max_pixels: int | None = None) -> OrthoResult:
    """Orthorectify and stream the tiles into a tiled GeoTIFF at ``path`` (bounded memory).

    ``georef`` (:class:`engine.io.raster.GeoRef` of the DEM) supplies the CRS (GeoKeys copied,
    ``.prj``); ``epsg`` is used when it is missing.  ``compression="zlib"`` (Deflate, level
    ``compression_level``) is done per tile in the worker threads.  Returns the :class:`OrthoResult` with
    ``image = valid = None`` and ``files`` = paths written.
    """
    from ..io.raster import write_geotiff

    t0 = time.perf_counter()
    C, dtype, nod = _prep(image, resampling, nodata)
    surf = _Surface(dem, relief)
    view = OrthoView(image, camera, np.asarray(R, float), np.asarray(X0, float))
    grid = ortho_grid([view], surf, gsd_m, bounds, align, max_pixels, _cell_bytes(C, dtype))
    occ = (dsm if dsm is not None else surf.relief) if true_ortho else None
    T = int(tile_px)
    if T % 16:
        raise ValueError("tile_px must be a multiple of 16 for a tiled GeoTIFF")
    stats: dict = {}
    shape = (grid.height, grid.width) + ((C,) if len(image.shape) == 3 else ())
    post = None
    if compression == "zlib":
        level = int(compression_level)
        try:  # libdeflate (what tifffile itself uses when imagecodecs is installed): ~3× zlib
            from imagecodecs import deflate_encode

            def encode(buf):
                return deflate_encode(buf, level=level)
        except ImportError:  # pragma: no cover - imagecodecs is pinned in requirements.txt
            import zlib

            def encode(buf):
                return zlib.compress(buf, level)

        def post(vals):  # Deflate each full-size (padded) tile in the worker thread
            if vals.shape[:2] != (T, T):
                full = np.zeros((T, T) + vals.shape[2:], vals.dtype)
                full[:vals.shape[0], :vals.shape[1]] = vals
                vals = full
            return encode(np.ascontiguousarray(vals).tobytes())
    tiles = (vals for _, _, vals, _ in iter_ortho_tiles(image, camera, R, X0, dem, grid=grid,
                                                        resampling=resampling, nodata=nod, tile_px=T,
                                                        relief=relief, occlusion=occ, progress=progress,
                                                        stats=stats, workers=workers, post=post))
    files = write_geotiff(path, tiles, grid.x_min, grid.y_max, grid.gsd, grid.gsd,
                          epsg=(georef.epsg if georef is not None and georef.epsg else epsg), nodata=nod,
                          geokeys=None if georef is None else georef.geokeys,
                          wkt=None if georef is None else georef.wkt, world_file=world_file, prj=prj,
                          shape=shape, dtype=dtype, tile=T, compression=compression)
    return OrthoResult(image=None, valid=None, grid=grid, nodata=nod, resampling=resampling,
                       n_valid=stats["n_valid"], n_occluded=stats["n_occluded"],
                       seconds=time.perf_counter() - t0, plane=surf.plane, files=files)


# ----------------------------------------------------------------------------- mosaic
def _view_score(P, X0, normal):
    """Best-view score per cell: cos(angle to the surface normal) / distance (nadir-ness and
    resolution together: ∝ 1 / ground footprint of a photo pixel)."""
    D = np.asarray(X0, float) - P
    dist = np.linalg.norm(D, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cosang = (D @ normal) / dist
        return np.where(cosang > 0, cosang / dist, 0.0)


def orthomosaic(views: Sequence[OrthoView], dem, gsd_m: float, bounds=None, resampling: str = "bilinear",
                nodata=None, tile_px: int = 1024, progress: Callable | None = None, *,
                relief: DEM | None = None, true_ortho: bool = True, dsm: DEM | None = None,
                feather_px: int = 8, occlusion_step: float | None = None, occlusion_tol_m: float | None = None,
                align: bool = True, max_pixels: int | None = None) -> OrthoResult:
    """Mosaic of many photos: best view per cell, feathered seams, nodata where nothing sees.

    For every cell each photo gets a score ``cos(θ)/distance`` (θ = angle between the ray to the
    projection centre and the relief normal, i.e. nadir-ness; distance ∝ the photo's ground
    pixel size); cells the photo does not cover — or, with ``true_ortho``, cannot see over the
    DSM (:func:`visible_from`) — score −∞.  The best view per cell defines the seamlines.
    Feathering: the indicator of each photo's best-view region is blurred with a Gaussian of
    σ = ``feather_px``/2 (radius ``feather_px``) and multiplied by that photo's validity; the
    mosaic is the weight-normalised sum, so seams blend over about ``2·feather_px`` cells and no
    photo contributes where it has no data.  Tiles are computed with a ``feather_px`` margin, so
    the result does not depend on ``tile_px``.

    Returns
    -------
    OrthoResult with ``source_counts`` = cells whose best view is each photo.
    """
    import cv2

    t0 = time.perf_counter()
    if not views:
        raise TooFewPointsError("a mosaic needs at least one photo")
    C, dtype, nod = _prep(views[0].image, resampling, nodata)
    surf = _Surface(dem, relief)
    # the mosaic, its validity, weights and scores are held in memory: ~ (C·bytes + 1 + 16) per cell
    grid = ortho_grid(views, surf, gsd_m, bounds, align, max_pixels, _cell_bytes(C, dtype) + 17)
    occ = None
    if true_ortho:
        occ = dsm if dsm is not None else surf.relief
    vis_kw = {"step": occlusion_step, "tol_m": occlusion_tol_m}
    shape = (grid.height, grid.width) + ((C,) if len(views[0].image.shape) == 3 else ())
    out = np.empty(shape, dtype)
    valid = np.zeros((grid.height, grid.width), bool)
    normal = np.array([0.0, 0.0, 1.0]) if surf.plane is None else surf.plane.normal
    counts = {v.id or str(i): 0 for i, v in enumerate(views)}
    n_occ_total = 0
    Fm = int(max(feather_px, 0))
    T = int(tile_px)
    nt = ((grid.height + T - 1) // T) * ((grid.width + T - 1) // T)
    k = 0
    for r0 in range(0, grid.height, T):
        r1 = min(r0 + T, grid.height)
        for c0 in range(0, grid.width, T):
            c1 = min(c0 + T, grid.width)
            report_progress(progress, k / nt, f"mosaic tile {k + 1}/{nt}")
            R0, R1, C0, C1 = r0 - Fm, r1 + Fm, c0 - Fm, c1 + Fm  # margin (may leave the grid)
            h, w = R1 - R0, C1 - C0
            tile = _map_points(surf, grid, R0, R1, C0, C1)
            P = surf.to_world(tile.abh)
            vals_all, ok_all, score_all = [], [], []
            inner = np.zeros((h, w), bool)
            inner[Fm:Fm + (r1 - r0), Fm:Fm + (c1 - c0)] = True
            inner = inner.ravel()
            for i, v in enumerate(views):
                vals, ok, n_occ = _view_tile(v, surf, tile, resampling, C, dtype, nod, occ, vis_kw, count=inner)
                n_occ_total += n_occ
                sc = np.where(ok, _view_score(P, v.X0, normal), -np.inf)
                vals_all.append(vals)
                ok_all.append(ok)
                score_all.append(sc)
            S = np.stack(score_all)  # (V, N)
            OK = np.stack(ok_all)
            best = np.argmax(S, axis=0)
            anyok = OK.any(axis=0)
            acc = np.zeros((h * w, C))
            wsum = np.zeros(h * w)
            for i in range(len(views)):
                ind = ((best == i) & anyok).reshape(h, w).astype(np.float32)
                if Fm > 0:
                    wi = cv2.GaussianBlur(ind, (2 * Fm + 1, 2 * Fm + 1), sigmaX=max(Fm / 2.0, 0.5),
                                          borderType=cv2.BORDER_REPLICATE).ravel().astype(float)
                else:
                    wi = ind.ravel().astype(float)
                wi = np.where(OK[i], wi, 0.0)
                if not (wi > 0).any():
                    continue
                acc += wi[:, None] * np.where(OK[i][:, None], vals_all[i].astype(float), 0.0)
                wsum += wi
                counts[views[i].id or str(i)] += int(((best == i) & anyok & inner).sum())
            good = (wsum > 0) & anyok
            res = np.full((h * w, C), nod, dtype=float)
            res[good] = acc[good] / wsum[good, None]
            if np.issubdtype(dtype, np.integer):
                info = np.iinfo(dtype)
                res[good] = np.clip(np.round(res[good]), info.min, info.max)
            res = res.astype(dtype).reshape(h, w, C)[Fm:Fm + (r1 - r0), Fm:Fm + (c1 - c0)]
            good = good.reshape(h, w)[Fm:Fm + (r1 - r0), Fm:Fm + (c1 - c0)]
            out[r0:r1, c0:c1] = res if len(shape) == 3 else res[..., 0]
            valid[r0:r1, c0:c1] = good
            k += 1
    report_progress(progress, 1.0, "done")
    return OrthoResult(image=out, valid=valid, grid=grid, nodata=nod, resampling=resampling,
                       n_valid=int(valid.sum()), n_occluded=n_occ_total, seconds=time.perf_counter() - t0,
                       plane=surf.plane, views=[v.id for v in views], source_counts=counts)
