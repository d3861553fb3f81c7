"""Digital surface model (DSM) from a point cloud, and a terrain model (DTM) from the DSM.

Seed 1460-1491: the automatic height model from image matching is a *surface* model — it runs
over roofs and trees ("Automatický postup tvorby DMT dává digitální model povrchu!") — and
the terrain model is obtained from it by filtering or manual editing; seed 1624-end (ALS
point clouds: ground / building / vegetation separation).  Here:

* :func:`dsm_from_cloud` grids a cloud at a ground sample distance (max, median, mean or min
  Z per cell), fills small holes by interpolation (Laplace membrane) up to a distance limit
  and leaves larger gaps as no-data (NaN);
* :func:`dtm_from_dsm` separates ground from objects by the **progressive morphological
  filter** (Zhang et al. 2003, IEEE TGRS 41(4)): grey openings with growing windows
  ``w_k``; a cell whose height drops by more than the threshold
  ``dh_k = min(dh0 + slope·(w_k − w_{k−1})·cell, dh_max)`` between two successive openings is
  an object cell (the opening removes objects narrower than the window).  Object cells are
  then filled by interpolation from the ground cells.

Rasters are :class:`engine.geometry.collinearity.DEM` (north-up, cell centres at
``x_min + (col + ½)·dx``, ``y_max − (row + ½)·dy``, NaN = no data).
"""
from __future__ import annotations

from dataclasses import dataclass, asdict
from enum import StrEnum

import numpy as np

from ..geometry.collinearity import DEM
from ..errors import DegenerateGeometryError
from ..options import enum_option

__all__ = ["CellStat", "dsm_from_cloud", "fill_holes", "GroundFilterOptions", "GroundFilterResult", "dtm_from_dsm"]

class CellStat(StrEnum):
    """Height of a DSM cell from the points that fall into it (:func:`dsm_from_cloud`)."""

    MAX = "max"          #: the visible surface (roofs, canopy)
    MEDIAN = "median"    #: robust to stray points
    MEAN = "mean"
    MIN = "min"          #: the lowest point (towards the ground)


def dsm_from_cloud(cloud, gsd_m: float, stat: CellStat | str = CellStat.MAX, bounds=None, fill_max_cells: float = 3.0) -> DEM:
    """Grid a point cloud to a DSM.

    Parameters
    ----------
    cloud : PointCloud or (N, 3) array of object points (X, Y, Z; Z up).
    gsd_m : float
        Cell size (ground sample distance) in object units.
    stat : {"max", "median", "mean", "min"}
        Height of a cell from the points that fall into it: "max" (the visible surface, the
        default for a DSM), "median" (robust to isolated outliers), "mean", "min".
    bounds : (x_min, y_min, x_max, y_max), optional
        Raster extent; default: the cloud's extent snapped outwards to multiples of ``gsd_m``.
    fill_max_cells : float
        Empty cells within this distance (in cells) of a filled cell are interpolated
        (:func:`fill_holes`, Laplace membrane); 0 = no filling.  Cells farther away stay NaN (no data).

    Returns
    -------
    DEM
    """
    xyz = np.asarray(getattr(cloud, "xyz", cloud), float).reshape(-1, 3)
    stat = enum_option(CellStat, stat, "dsm options", "stat")
    if not gsd_m > 0:
        raise ValueError("gsd_m must be > 0")
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) == 0:
        raise DegenerateGeometryError("the point cloud is empty: no DSM")
    g = float(gsd_m)
    if bounds is None:
        x0 = np.floor(xyz[:, 0].min() / g) * g
        y0 = np.floor(xyz[:, 1].min() / g) * g
        x1 = (np.floor(xyz[:, 0].max() / g) + 1) * g
        y1 = (np.floor(xyz[:, 1].max() / g) + 1) * g
    else:
        x0, y0, x1, y1 = (float(v) for v in bounds)
        if not (x1 > x0 and y1 > y0):
            raise ValueError("bounds must be (x_min, y_min, x_max, y_max) with x_max > x_min, y_max > y_min")
    W = max(1, int(round((x1 - x0) / g)))
    H = max(1, int(round((y1 - y0) / g)))
    c = np.floor((xyz[:, 0] - x0) / g).astype(np.int64)
    r = np.floor((y1 - xyz[:, 1]) / g).astype(np.int64)
    ok = (c >= 0) & (c < W) & (r >= 0) & (r < H)
    cell = (r[ok] * W + c[ok])
    z = xyz[ok, 2]
    out = np.full(H * W, np.nan)
    if len(z):
        if stat == "mean":
            s = np.bincount(cell, z, H * W)
            n = np.bincount(cell, None, H * W)
            with np.errstate(invalid="ignore", divide="ignore"):
                out = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        else:
            order = np.lexsort((z, cell))
            cs, zs = cell[order], z[order]
            start = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
            end = np.r_[start[1:], len(cs)]
            if stat == "max":
                val = zs[end - 1]
            elif stat == "min":
                val = zs[start]
            else:  # median
                n = end - start
                lo = start + (n - 1) // 2
                hi = start + n // 2
                val = 0.5 * (zs[lo] + zs[hi])
            out[cs[start]] = val
    grid = out.reshape(H, W)
    if fill_max_cells and fill_max_cells > 0:
        grid = fill_holes(grid, fill_max_cells)
    return DEM(z=grid, x_min=float(x0), y_max=float(y1), dx=g, dy=g)


def fill_holes(z: np.ndarray, max_distance_cells: float | None = None, mask: np.ndarray | None = None,
               method: str = "laplace") -> np.ndarray:
    """Fill NaN cells by interpolation from the surrounding valid cells.

    ``method="laplace"`` (default): the filled heights solve Laplace's equation
    ``4 z(r, c) − Σ z(4-neighbours) = 0`` with the valid cells as fixed boundary values (a
    membrane; it reproduces planes exactly and stays within the range of the boundary), one
    sparse linear system for all holes; neighbours outside the grid or left unfilled add no
    term (zero normal derivative).  ``method="linear"``: piecewise-linear interpolation on a
    Delaunay triangulation of the valid cells bordering the holes, nearest value outside their
    convex hull.

    Cells farther than ``max_distance_cells`` (Euclidean, in cells) from any valid cell stay
    NaN; None = fill everything.  ``mask`` (bool, optional) restricts which NaN cells may be
    filled.
    """
    z = np.asarray(z, float)
    valid = np.isfinite(z)
    if valid.all() or not valid.any():
        return z.copy()
    from scipy import ndimage
    dist, (ir, ic) = ndimage.distance_transform_edt(~valid, return_indices=True)
    target = ~valid
    if max_distance_cells is not None:
        target &= dist <= max_distance_cells
    if mask is not None:
        target &= mask
    out = z.copy()
    if not target.any():
        return out
    tr, tc = np.nonzero(target)
    near = z[ir[tr, tc], ic[tr, tc]]
    if method == "laplace":
        vals = _laplace_fill(z, valid, target, tr, tc)
    elif method == "linear":
        vals = _linear_fill(z, valid, tr, tc)
    else:
        raise ValueError("method must be 'laplace' or 'linear'")
    out[tr, tc] = np.where(np.isfinite(vals), vals, near)
    return out


def _laplace_fill(z, valid, target, tr, tc):
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    H, W = z.shape
    n = len(tr)
    index = np.full(z.shape, -1, np.int64)
    index[tr, tc] = np.arange(n)
    diag = np.zeros(n)
    rhs = np.zeros(n)
    rows, cols = [], []
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        r2, c2 = tr + dr, tc + dc
        inside = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W)
        r2c, c2c = np.clip(r2, 0, H - 1), np.clip(c2, 0, W - 1)
        is_t = inside & target[r2c, c2c]
        is_v = inside & valid[r2c, c2c]
        diag += is_t | is_v
        rhs[is_v] += z[r2c[is_v], c2c[is_v]]
        k = np.flatnonzero(is_t)
        rows.append(k)
        cols.append(index[r2c[k], c2c[k]])
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    iso = diag == 0  # no neighbour at all: left to the nearest value
    diag[iso] = 1.0
    A = coo_matrix((np.r_[diag, -np.ones(len(rows))], (np.r_[np.arange(n), rows], np.r_[np.arange(n), cols])),
                   shape=(n, n)).tocsc()
    vals = spsolve(A, rhs)
    vals = np.asarray(vals, float)
    vals[iso] = np.nan
    return vals


def _linear_fill(z, valid, tr, tc):
    from scipy.interpolate import LinearNDInterpolator

    from scipy import ndimage
    border = valid & ndimage.binary_dilation(~valid, structure=np.ones((3, 3), bool))
    br, bc = np.nonzero(border)
    if len(br) < 3:
        return np.full(len(tr), np.nan)
    try:
        interp = LinearNDInterpolator(np.column_stack([bc, br]).astype(float), z[br, bc])
        return interp(np.column_stack([tc, tr]).astype(float))
    except Exception:  # collinear border cells (QhullError): nearest values instead
        return np.full(len(tr), np.nan)


@dataclass
class GroundFilterOptions:
    """Progressive morphological filter (Zhang et al. 2003), lengths in object units.

    ``max_window_m``: largest opening window (≥ the largest building / object footprint);
    windows grow as ``w_k = 2·b^k + 1`` cells (``b = window_base``, k = 0, 1, …) up to it;
    ``slope``: maximum terrain slope (rise/run) kept as ground; ``dh0``: initial height
    threshold (noise of the DSM); ``dh_max``: largest threshold (the lowest object height that
    is still removed by the largest window); ``median_prefilter``: 3×3 median of the DSM
    before the openings (see :func:`dtm_from_dsm`).
    """

    max_window_m: float = 40.0
    slope: float = 0.5
    dh0: float = 0.5
    dh_max: float = 3.0
    window_base: int = 2
    median_prefilter: bool = True

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class GroundFilterResult:
    """``dtm`` (DEM), ``ground`` (bool grid: cell kept as ground), the ``windows`` (cells) and
    ``thresholds`` (object units) used, and the fraction of object cells."""

    dtm: DEM
    ground: np.ndarray
    windows: list
    thresholds: list

    def to_dict(self) -> dict:
        valid = np.isfinite(self.dtm.z)
        return {"windows_cells": list(self.windows), "thresholds": [float(t) for t in self.thresholds],
                "object_fraction": float(1.0 - self.ground[valid].mean()) if valid.any() else 0.0,
                "shape": list(self.dtm.z.shape)}


def dtm_from_dsm(dsm: DEM, options: GroundFilterOptions | None = None) -> GroundFilterResult:
    """Terrain model from a surface model by the progressive morphological filter.

    1. No-data cells are provisionally filled with the nearest value (so that openings do not
       spread NaN); they are no data again in the result.
    2. For ``k = 0, 1, …``: window ``w_k = 2·b^k + 1`` cells (while ``w_k·cell ≤
       max_window_m``, plus a last window of exactly ``max_window_m``), threshold ``dh_k = dh0``
       for k = 0 and ``min(dh0 + slope·(w_k − w_{k−1})·cell, dh_max)`` after; the surface is
       opened (grey erosion then dilation over a ``w_k × w_k`` square); cells with
       ``z_{k−1} − z_k > dh_k`` become object cells (for good).  The surface ``z_0`` is the DSM
       after a 3×3 median filter (``median_prefilter``): single-cell pits (a filled hole on a
       roof) would otherwise split an object's removal over two windows, each drop below its
       threshold; since the median rounds object corners off, the object mask is then dilated
       by one cell.  An opening leaves planes (constant slopes) unchanged and cuts convex
       terrain (hill tops) by about ``κ·r²/2`` (curvature κ, half window r): ``dh_max`` must
       exceed that cut and stay below the lowest object height.
    3. DTM = DSM on ground cells; object cells are filled by interpolation from the
       ground cells (:func:`fill_holes`, Laplace membrane: planar terrain is reproduced).

    Seed 1460-1491: the matched DSM is not a DTM; filtering is the automatic part of that
    editing step.
    """
    from scipy import ndimage
    opt = options or GroundFilterOptions()
    z0 = np.asarray(dsm.z, float)
    nodata = ~np.isfinite(z0)
    if nodata.all():
        raise DegenerateGeometryError("the DSM has no data")
    cell = float(min(dsm.dx, dsm.dy))
    if nodata.any():
        _, (ir, ic) = ndimage.distance_transform_edt(nodata, return_indices=True)
        z = z0[ir, ic]
    else:
        z = z0.copy()
    max_w = max(3, int(np.floor(opt.max_window_m / cell)) // 2 * 2 + 1)
    windows = []
    k = 0
    while True:
        w = 2 * opt.window_base ** k + 1
        if w >= max_w:
            windows.append(max_w)
            break
        windows.append(w)
        k += 1
    objects = np.zeros(z.shape, bool)
    thresholds = []
    prev_w = 1
    surf = ndimage.median_filter(z, size=3, mode="nearest") if opt.median_prefilter else z
    for k, w in enumerate(windows):
        dh = opt.dh0 if k == 0 else min(opt.dh0 + opt.slope * (w - prev_w) * cell, opt.dh_max)
        opened = ndimage.grey_opening(surf, size=(w, w), mode="nearest")
        objects |= (surf - opened) > dh
        surf = opened
        thresholds.append(dh)
        prev_w = w
    if opt.median_prefilter:  # the median rounds object corners off by up to one cell
        objects = ndimage.binary_dilation(objects, structure=np.ones((3, 3), bool))
    ground = ~objects & ~nodata
    zg = np.where(ground, z0, np.nan)
    dtm = fill_holes(zg, None, mask=~nodata)
    dtm[nodata] = np.nan
    return GroundFilterResult(dtm=DEM(z=dtm, x_min=dsm.x_min, y_max=dsm.y_max, dx=dsm.dx, dy=dsm.dy),
                              ground=ground, windows=windows, thresholds=thresholds)
