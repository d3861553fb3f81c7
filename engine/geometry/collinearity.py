"""Collinearity equations: projection, back-projection to a plane or a DEM, analytic Jacobians.

Seed lines 9-33 (basic relation and image → object on a plane) and 672-716 (linearisation
and the partial derivatives).  With ``R = world_from_photo`` (engine.geometry.rotation) and
``d = Rᵀ (X − X0)``::

    x' = x'0 − f · d_x / d_z          y' = y'0 − f · d_y / d_z

(the seed writes ``d_x = r11 ΔX + r21 ΔY + r31 ΔZ`` etc.).  A point is in front of the
camera when ``d_z < 0`` (the camera looks along −z).

Photo coordinates are in whatever unit ``f`` is given in (px for a :class:`Camera`, mm for a
film camera).  Arrays are ``(N, 3)`` object points and ``(N, 2)`` image points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DegenerateGeometryError, ParallelRaysError
from .guards import check_finite, check_result
from .rotation import matrix_from_opk, opk_derivatives

__all__ = [
    "project", "project_with_depth", "collinearity_jacobian", "project_pixels",
    "rays_from_photo", "rays_from_pixels", "backproject_to_plane", "DEM", "backproject_to_dem",
]


def project_with_depth(X, R, X0, f, x0=0.0, y0=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Project object points; also return ``d_z`` (negative in front of the camera).

    Parameters
    ----------
    X : (N, 3) object points.
    R : (3, 3) ``world_from_photo`` rotation.
    X0 : (3,) projection centre.
    f, x0, y0 : principal distance and principal point (photo units).

    Returns
    -------
    xy : (N, 2) photo coordinates.
    dz : (N,) camera-frame z (negative = in front).
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    d = (X - np.asarray(X0, dtype=float)) @ np.asarray(R, dtype=float)  # rows = Rᵀ(X − X0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.stack([x0 - f * d[:, 0] / d[:, 2], y0 - f * d[:, 1] / d[:, 2]], axis=-1)
    return xy, d[:, 2]


def project(X, R, X0, f, x0=0.0, y0=0.0) -> np.ndarray:
    """Photo coordinates ``(N, 2)`` of object points ``(N, 3)`` (seed lines 19-20)."""
    return project_with_depth(X, R, X0, f, x0, y0)[0]


def project_pixels(camera, R, X0, X) -> np.ndarray:
    """Measured-pixel coordinates ``(N, 2)`` of object points, lens distortion included."""
    xy = project(X, R, X0, camera.f)
    return camera.photo_to_pixel_distorted(xy)


def collinearity_jacobian(X, opk, X0, f, x0=0.0, y0=0.0):
    """Analytic partial derivatives of the collinearity equations (seed lines 702-716).

    Parameters
    ----------
    X : (N, 3) object points.
    opk : (3,) ω, φ, κ in radians.
    X0 : (3,) projection centre.
    f, x0, y0 : interior orientation (photo units).

    Returns
    -------
    xy : (N, 2) projected photo coordinates.
    J_eo : (N, 2, 6) derivatives by (X0, Y0, Z0, ω, φ, κ).
    J_X : (N, 2, 3) derivatives by the object point (X, Y, Z).
    J_io : (N, 2, 3) derivatives by (f, x'0, y'0).
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    R = matrix_from_opk(*opk)
    dR = opk_derivatives(*opk)
    D = X - np.asarray(X0, dtype=float)
    d = D @ R
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    xy = np.stack([x0 - f * dx / dz, y0 - f * dy / dz], axis=-1)
    # ∂(x', y')/∂d  (N, 2, 3)
    inv = 1.0 / dz
    Jd = np.zeros((len(X), 2, 3))
    Jd[:, 0, 0] = -f * inv
    Jd[:, 0, 2] = f * dx * inv ** 2
    Jd[:, 1, 1] = -f * inv
    Jd[:, 1, 2] = f * dy * inv ** 2
    # ∂d/∂X = Rᵀ ; ∂d/∂X0 = −Rᵀ ; ∂d/∂angle = (∂R/∂angle)ᵀ D
    J_X = Jd @ R.T
    J_eo = np.empty((len(X), 2, 6))
    J_eo[:, :, :3] = -J_X
    for k in range(3):
        dd = D @ dR[k]  # (N, 3) = (∂R)ᵀ D per row
        J_eo[:, :, 3 + k] = np.einsum("nij,nj->ni", Jd, dd)
    J_io = np.zeros((len(X), 2, 3))
    J_io[:, 0, 0] = -dx * inv
    J_io[:, 1, 0] = -dy * inv
    J_io[:, 0, 1] = 1.0
    J_io[:, 1, 2] = 1.0
    return xy, J_eo, J_X, J_io


def rays_from_photo(xy, R, f, x0=0.0, y0=0.0) -> np.ndarray:
    """World-frame ray directions ``(N, 3)`` (unit) through photo points ``(N, 2)``.

    ``dir = R · (x' − x'0, y' − y'0, −f)`` (seed line 13), normalised.
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    v = np.column_stack([xy[:, 0] - x0, xy[:, 1] - y0, np.full(len(xy), -float(f))])
    w = v @ np.asarray(R, dtype=float).T
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def rays_from_pixels(camera, R, uv, unit: bool = False) -> np.ndarray:
    """World-frame ray directions ``(N, 3)`` of measured pixels ``(N, 2)`` (distortion removed).

    The photo-frame ray of a pixel is ``(x, −y, −1)`` with ``(x, y)`` its ideal normalised
    coordinates (y down, :meth:`Camera.pixel_to_normalized`), i.e. ``(x', y', −f) / f``
    (seed line 13); rotated by ``R`` (world_from_photo).  Scaled to unit depth along the
    viewing axis (``X = X0 + depth · dir``), or to unit length with ``unit=True``.
    """
    n = camera.pixel_to_normalized(np.atleast_2d(np.asarray(uv, dtype=float)))
    d = np.column_stack([n[:, 0], -n[:, 1], -np.ones(len(n))]) @ np.asarray(R, dtype=float).T
    if unit:
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d


def backproject_to_plane(xy, R, X0, f, Z, x0=0.0, y0=0.0) -> np.ndarray:
    """Intersect image rays with the horizontal plane ``Z`` (seed lines 27-33).

    ``X = X0 + (Z − Z0)·(r11 x̄ + r12 ȳ − r13 f)/(r31 x̄ + r32 ȳ − r33 f)``, same for Y.

    Parameters
    ----------
    xy : (N, 2) photo coordinates.
    Z : float or (N,) plane height(s).

    Returns
    -------
    (N, 3) object points.  Raises :class:`DegenerateGeometryError` for rays parallel to the
    plane or pointing away from it.
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    R = np.asarray(R, dtype=float)
    X0 = np.asarray(X0, dtype=float)
    v = np.column_stack([xy[:, 0] - x0, xy[:, 1] - y0, np.full(len(xy), -float(f))]) @ R.T
    Z = np.broadcast_to(np.asarray(Z, dtype=float), (len(xy),))
    check_finite(v, "image ray", None)
    check_finite(np.append(X0, Z), "projection centre / plane height", None)
    if not np.all(np.abs(v[:, 2]) >= 1e-12 * np.linalg.norm(v, axis=1)):
        raise ParallelRaysError("image ray parallel to the plane Z = const")
    m = (Z - X0[2]) / v[:, 2]
    if np.any(m <= 0):
        raise DegenerateGeometryError(
            f"{int(np.sum(m <= 0))} image ray(s) point away from the plane (plane behind the camera)")
    out = X0 + m[:, None] * v
    check_result("back-projection to a plane", XYZ=out)
    return out


@dataclass
class DEM:
    """A regular height grid (north-up raster).

    ``z[row, col]`` is the height at the *centre* of cell (row, col), whose world coordinates
    are ``X = x_min + (col + 0.5)·dx`` and ``Y = y_max − (row + 0.5)·dy`` (GeoTIFF /
    world-file convention with ``x_min, y_max`` the upper-left corner).  NaN = no data.
    """

    z: np.ndarray
    x_min: float
    y_max: float
    dx: float
    dy: float

    def sample(self, X, Y) -> np.ndarray:
        """Bilinear height at world ``(X, Y)`` (arrays); NaN outside the grid or on no-data."""
        z = np.asarray(self.z, dtype=float)
        c = (np.asarray(X, dtype=float) - self.x_min) / self.dx - 0.5
        r = (self.y_max - np.asarray(Y, dtype=float)) / self.dy - 0.5
        H, W = z.shape
        inside = (c >= 0) & (c <= W - 1) & (r >= 0) & (r <= H - 1)
        c0 = np.clip(np.floor(c).astype(int), 0, max(W - 2, 0))
        r0 = np.clip(np.floor(r).astype(int), 0, max(H - 2, 0))
        tc = np.clip(c - c0, 0.0, 1.0)
        tr = np.clip(r - r0, 0.0, 1.0)
        c1 = np.minimum(c0 + 1, W - 1)
        r1 = np.minimum(r0 + 1, H - 1)
        val = ((1 - tr) * ((1 - tc) * z[r0, c0] + tc * z[r0, c1]) + tr * ((1 - tc) * z[r1, c0] + tc * z[r1, c1]))
        return np.where(inside, val, np.nan)


def backproject_to_dem(xy, R, X0, f, dem: DEM, x0=0.0, y0=0.0, tol=1e-4, max_iter=100,
                       step=None) -> np.ndarray:
    """Intersect image rays with a DEM surface (iterative ray–surface intersection).

    First the classical iteration of the seed's plane formula (lines 27-33): intersect with
    ``Z = Z_k``, sample the DEM at the resulting XY, repeat until ``|ΔZ| < tol``.  Rays for
    which it does not converge (steep terrain, oblique rays) are solved robustly by marching
    along the ray in steps of half a DEM cell and bisecting the first sign change of
    ``Z_ray − Z_dem``.

    Returns
    -------
    (N, 3) object points; rows are NaN where the ray leaves the DEM without hitting it.
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    R = np.asarray(R, dtype=float)
    X0 = np.asarray(X0, dtype=float)
    v = np.column_stack([xy[:, 0] - x0, xy[:, 1] - y0, np.full(len(xy), -float(f))]) @ R.T
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n = len(xy)
    out = np.full((n, 3), np.nan)
    zmean = float(np.nanmean(dem.z))
    Zk = np.full(n, zmean)
    ok = np.zeros(n, dtype=bool)
    active = np.abs(v[:, 2]) > 1e-9
    for _ in range(max_iter):
        with np.errstate(divide="ignore", invalid="ignore"):
            m = (Zk - X0[2]) / v[:, 2]
        P = X0 + m[:, None] * v
        Zn = dem.sample(P[:, 0], P[:, 1])
        conv = active & np.isfinite(Zn) & (np.abs(Zn - Zk) < tol) & (m > 0)
        out[conv & ~ok] = np.column_stack([P[:, 0], P[:, 1], Zn])[conv & ~ok]
        ok |= conv
        Zk = np.where(np.isfinite(Zn), Zn, Zk)
        if ok[active].all():
            break
    todo = np.where(~ok)[0]
    if len(todo):
        cell = step if step is not None else 0.5 * min(dem.dx, dem.dy)
        zmax, zmin = float(np.nanmax(dem.z)), float(np.nanmin(dem.z))
        for i in todo:
            out[i] = _march_ray(X0, v[i], dem, cell, zmin, zmax, tol)
    return out


def _march_ray(X0, v, dem, step, zmin, zmax, tol):
    """March along one ray from where it enters the DEM's height range; bisect the crossing."""
    if abs(v[2]) > 1e-12:
        t_a = (zmax - X0[2]) / v[2]
        t_b = (zmin - X0[2]) / v[2]
        t0, t1 = max(0.0, min(t_a, t_b)), max(t_a, t_b)
    else:
        if not (zmin <= X0[2] <= zmax):
            return np.full(3, np.nan)
        H, W = dem.z.shape
        t0, t1 = 0.0, float(np.hypot(W * dem.dx, H * dem.dy))
    if t1 <= t0:
        return np.full(3, np.nan)

    def g(t):
        P = X0 + t * v
        return P[2] - float(dem.sample(P[0], P[1])), P

    t_prev, (g_prev, _) = t0, g(t0)
    t = t0
    while t < t1 + step:
        t = min(t + step, t1 + step)
        gt, _ = g(t)
        if np.isfinite(g_prev) and np.isfinite(gt) and g_prev > 0 >= gt:
            lo, hi = t_prev, t
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                gm, Pm = g(mid)
                if gm > 0:
                    lo = mid
                else:
                    hi = mid
                if hi - lo < tol * 1e-2:
                    break
            _, P = g(0.5 * (lo + hi))
            return np.array([P[0], P[1], float(dem.sample(P[0], P[1]))])
        t_prev, g_prev = t, gt
    return np.full(3, np.nan)
