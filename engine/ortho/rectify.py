"""Single-image photoplan: rectification of a photo of a plane by the 2D projective transform.

Seed 1262-1264 (the collinear / projective transformation of rectified photoplans)
``X = (a1 x + a2 y + a3) / (c1 x + c2 y + 1)``, ``Y = (b1 x + b2 y + b3) / (c1 x + c2 y + 1)``
and seed 1266-1280 (the table of identical points with their residuals).  The transform is fitted
by :func:`engine.geometry.transform2d.fit_projective2d` from ≥ 4 control points, image pixels ``(u, v)``
→ plane ``(X, Y)``; the photoplan is then resampled by the indirect method: every output cell
centre ``(X, Y)`` is mapped by the inverse transform to ``(u, v)`` and the photo interpolated
there (the resampling of :mod:`engine.ortho.orthophoto`, OpenCV ``remap``).

No lens distortion is modelled: pass an undistorted photo (or one from a distortion-free
camera) — a projective transform only rectifies a central projection of a plane.
"""
from __future__ import annotations

import csv
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, TooFewPointsError
from ..io import limits
from .orthophoto import MAX_PIXELS, RESAMPLING, OrthoGrid, _default_nodata, _sample_image, _snap_grid
from ..geometry.transform2d import Transform2D, fit_projective2d

__all__ = ["RectifyResult", "rectify", "read_control_csv"]


@dataclass
class RectifyResult:
    """A photoplan: ``image`` ``(H, W[, C])`` (photo dtype), ``valid`` mask, ``grid`` (plane XY,
    north-up: row 0 at ``y_max``), the fitted ``transform`` (plane_from_pixel) and its
    ``residual_table`` (seed 1266-1280: id, weight, vx, vy, v in plane units)."""

    image: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    grid: OrthoGrid
    transform: Transform2D = field(repr=False)
    residual_table: list
    nodata: float
    resampling: str
    seconds: float = 0.0

    @property
    def rms(self) -> float:
        return float(self.transform.rms) if getattr(self.transform, "rms", None) is not None else float("nan")

    def to_dict(self) -> dict:
        return {"grid": self.grid.to_dict(), "transform": self.transform.to_dict(),
                "residual_table": self.residual_table, "nodata": self.nodata if np.isfinite(self.nodata) else "nan",
                "resampling": self.resampling, "n_valid": int(self.valid.sum()), "seconds": self.seconds}


def read_control_csv(path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Control points ``id,u,v,X,Y`` (header required; ``#`` comments) → ids, uv ``(N, 2)``, XY ``(N, 2)``."""
    path = os.fspath(path)
    data = limits.read_bounded(path, limits.MAX_BYTES["csv"], "control point file not found")
    ids, uv, XY = [], [], []
    try:
        lines = data.decode("utf-8-sig").splitlines()
        rows = [(i + 1, r) for i, r in enumerate(csv.reader(lines)) if r and not r[0].lstrip().startswith("#")]
    except (UnicodeDecodeError, csv.Error) as e:
        raise InputError(path, None, "file", f"cannot be read as CSV text ({e})") from None
    if not rows:
        raise InputError(path, 1, "header", "empty file (expected header id,u,v,X,Y)")
    line, header = rows[0]
    names = [h.strip() for h in header]
    need = ["id", "u", "v", "X", "Y"]
    low = [n.lower() for n in names]
    try:
        cols = [low.index(n.lower()) for n in need]
    except ValueError:
        missing = [n for n in need if n.lower() not in low]
        raise InputError(path, line, missing[0], f"missing column (header must contain {','.join(need)})") from None
    for line, r in rows[1:]:
        if len(r) < len(names):
            raise InputError(path, line, "row", f"expected {len(names)} fields, got {len(r)}")
        vals = []
        for n, c in zip(need[1:], cols[1:]):
            vals.append(limits.parse_float(path, line, n, r[c].strip()))
        ids.append(r[cols[0]].strip())
        uv.append(vals[:2])
        XY.append(vals[2:])
    return ids, np.array(uv, float).reshape(-1, 2), np.array(XY, float).reshape(-1, 2)


def rectify(image, uv, XY, gsd_m: float, ids=None, bounds=None, resampling: str = "bilinear", nodata=None,
            weights=None, tile_px: int = 1024, max_pixels: int | None = MAX_PIXELS) -> RectifyResult:
    """Photoplan of a plane from control points (seed 1262-1280).

    Parameters
    ----------
    image : (H, W) or (H, W, C) array
    uv : (N, 2) measured pixels of the control points (u right, v down, corner origin).
    XY : (N, 2) their plane coordinates (metres; Y up = north / up on the drawing).
    gsd_m : float
        Output cell size.
    ids : sequence of N str, optional (for the residual table).
    bounds : (X_min, Y_min, X_max, Y_max), optional
        Default: the transformed photo frame (clipped to 3× the control extent so a horizon in
        the photo cannot make the raster infinite).
    resampling : {"nearest", "bilinear", "bicubic", "keys"}
    weights : (N,) optional; 0 makes a check point (residual reported, not adjusted).
    max_pixels : int or None
        Largest raster [cells] (default :data:`~engine.ortho.orthophoto.MAX_PIXELS`; None = no
        limit): estimated before allocation, a larger one refused.

    Raises
    ------
    InputError
        ``<ortho options>: max_pixels:`` a raster larger than ``max_pixels`` (with the estimate).
    TooFewPointsError
        Fewer than 4 (positively weighted) control points.
    """
    t0 = time.perf_counter()
    if resampling not in RESAMPLING:
        raise InputError("<rectify options>", None, "resampling",
                         f"unknown resampling {resampling!r}; choose one of {', '.join(RESAMPLING)}")
    uv = np.asarray(uv, float).reshape(-1, 2)
    XY = np.asarray(XY, float).reshape(-1, 2)
    if len(uv) != len(XY):
        raise InputError("<input>", None, "XY", f"{len(uv)} image points but {len(XY)} plane points")
    n_used = len(uv) if weights is None else int(np.sum(np.asarray(weights) > 0))
    if n_used < 4:
        raise TooFewPointsError(f"a photoplan (projective transform) needs at least 4 control points, got {n_used}")
    T = fit_projective2d(uv, XY, weights, ids=ids)
    Tinv = T.inverse()
    img = image
    C = 1 if img.ndim == 2 else img.shape[2]
    dtype = img.dtype
    nod = _default_nodata(dtype) if nodata is None else float(nodata)
    if bounds is None:
        Hs, Ws = img.shape[:2]
        t = np.linspace(0, 1, 33)
        border = np.concatenate([np.column_stack([t * Ws, 0 * t]), np.column_stack([Ws + 0 * t, t * Hs]),
                                 np.column_stack([t * Ws, Hs + 0 * t]), np.column_stack([0 * t, t * Hs])])
        P = T.apply(border)
        P = P[np.isfinite(P).all(axis=1)]
        lo, hi = XY.min(axis=0), XY.max(axis=0)
        span = np.maximum(hi - lo, gsd_m)
        P = np.clip(P, lo - span, hi + span)
        bounds = (P[:, 0].min(), P[:, 1].min(), P[:, 0].max(), P[:, 1].max())
    grid = _snap_grid(*bounds, gsd_m, align=True, max_pixels=max_pixels,
                      bytes_per_cell=(img.shape[2] if img.ndim == 3 else 1) * img.dtype.itemsize + 1)
    shape = (grid.height, grid.width) + ((C,) if img.ndim == 3 else ())
    out = np.empty(shape, dtype)
    valid = np.zeros((grid.height, grid.width), bool)
    Hs, Ws = img.shape[:2]
    # sign of the projective denominator at the control points: cells on the other side of
    # the vanishing line map "behind" the camera and are invalid
    H = Tinv.matrix() if callable(getattr(Tinv, "matrix", None)) else None
    for r0 in range(0, grid.height, tile_px):
        r1 = min(r0 + tile_px, grid.height)
        for c0 in range(0, grid.width, tile_px):
            c1 = min(c0 + tile_px, grid.width)
            a, b = grid.centres(r0, r1, c0, c1)
            P = np.column_stack([a.ravel(), b.ravel()])
            q = Tinv.apply(P)
            ok = np.isfinite(q).all(axis=1)
            if H is not None:
                w = P @ H[2, :2] + H[2, 2]
                w_ref = np.sign(XY @ H[2, :2] + H[2, 2]).mean()
                ok &= np.sign(w) == np.sign(w_ref)
            with np.errstate(invalid="ignore"):
                ok &= (q[:, 0] >= 0) & (q[:, 0] <= Ws) & (q[:, 1] >= 0) & (q[:, 1] <= Hs)
            vals = np.full((len(P), C), nod, dtype=dtype)
            _sample_image(img, np.where(ok, q[:, 0], 0.0), np.where(ok, q[:, 1], 0.0), ok, resampling, vals)
            out[r0:r1, c0:c1] = vals.reshape((r1 - r0, c1 - c0) + ((C,) if img.ndim == 3 else ()))
            valid[r0:r1, c0:c1] = ok.reshape(r1 - r0, c1 - c0)
    return RectifyResult(image=out, valid=valid, grid=grid, transform=T, residual_table=T.residual_table(ids),
                         nodata=nod, resampling=resampling, seconds=time.perf_counter() - t0)
