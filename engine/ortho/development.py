"""Developments (unrolled cylindrical orthophotos) of towers, columns, apses and vaults.

Geometry
--------
A :class:`Cylinder` has a point ``base`` on its axis, the unit ``axis``, the ``radius`` r and
the unit ``ref`` ⊥ axis where the angle θ starts.  A world point has cylinder coordinates
``θ`` (about the axis, right-handed: from ``ref`` towards ``axis × ref``), ``t`` (along the axis
from ``base``) and ``ρ`` (distance from the axis); the surface point of ``(θ, t)`` is
``base + t·axis + r·(cos θ ref + sin θ (axis × ref))``.

The development is a raster over ``(s, t)`` metres: ``s = r·θ`` along the circumference,
``t`` along the axis.  Seen from **outside** (``view="outside"``, a tower) ``s = r·θ`` runs to
the right; seen from **inside** (an apse, ``view="inside"``) ``s = −r·θ``, so the drawing is not
mirrored.  The raster is north-up in ``(s, t)``: column ``c`` covers ``s`` from ``s_min + c·gsd``,
row ``r`` covers ``t`` downwards from ``t_max − r·gsd`` (:class:`engine.ortho.orthophoto.OrthoGrid`,
whose world file is written beside the image: the "map" coordinates of the development are
``(s, t)``).  The cell size is a GSD on the cylinder, or a drawing scale and dpi
(:func:`engine.ortho.orthophoto.gsd_from_scale`).

Colour (indirect method, seed 1424-1455)
----------------------------------------
Every cell's 3D point — on the cylinder, or on a mesh (:func:`mesh_hits`: the radial ray from
the axis at ``t`` towards ``θ``, the outermost hit seen from outside, the innermost from inside)
— is projected into every oriented photo with the orthophoto code
(:func:`engine.ortho.orthophoto._pixels_from_photo_frame`, full camera model) and sampled with
:func:`engine.ortho.orthophoto._sample_image`.  A photo is a candidate where the point is in
front of it, inside its frame and the surface faces it (``cos`` of the angle between the
surface normal — radial, or the mesh face normal — and the ray to the projection centre
above ``min_cos``); the best candidate per cell has the largest ``cos / distance`` (as the
mosaics).  No occlusion test: self-occlusion of a strongly non-convex relief is not detected
(as an orthophoto without ``true_ortho``).

Files (:func:`write_development`): the image (GeoTIFF ``.tif`` or PNG ``.png``) with its world
file in ``(s, t)`` metres and a JSON *sheet* (``<name>.sheet.json``) with the cylinder, the
angle origin, the view, the cell size, the extent and the formula above.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import CollinearPointsError, DegenerateGeometryError, InputError, TooFewPointsError
from .orthophoto import (
    GRID_SLACK_CELLS, RESAMPLING, OrthoGrid, OrthoView, _default_nodata, _pixels_from_photo_frame, _sample_image,
    check_grid_size, gsd_from_scale,
)

__all__ = ["Cylinder", "cylinder_from_axis", "fit_cylinder", "Development", "development", "mesh_hits",
           "write_development", "development_gsd", "VIEWS"]

#: the sides a development is seen from
VIEWS = ("outside", "inside")


def _vec(p, name: str) -> np.ndarray:
    a = np.asarray(p, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError("<input>", None, name, f"expected 3 finite numbers, got {p!r}")
    return a


def _default_ref(axis: np.ndarray) -> np.ndarray:
    """World +X ⊥ the axis (or +Y when the axis is along X): the default angle origin."""
    for e in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])):
        r = e - axis * (e @ axis)
        if np.linalg.norm(r) > 0.3:
            return r / np.linalg.norm(r)
    raise DegenerateGeometryError("cylinder: no reference direction")  # unreachable for a unit axis


@dataclass
class Cylinder:
    """A right circular cylinder and its angle origin (module docstring).

    Attributes
    ----------
    base : ndarray, shape (3,)
        Point on the axis at ``t = 0`` [m].
    axis : ndarray, shape (3,)
        Unit axis direction.
    radius : float
        r [m].
    ref : ndarray, shape (3,)
        Unit direction ⊥ axis of θ = 0.
    t_range : tuple of float
        ``(t0, t1)`` [m] the development covers by default.
    rms : float or None
        RMS of the radial residuals of :func:`fit_cylinder` [m].
    """

    base: np.ndarray
    axis: np.ndarray
    radius: float
    ref: np.ndarray
    t_range: tuple = (0.0, 1.0)
    rms: float | None = None

    def coordinates(self, X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(θ [rad] in (−π, π], t [m], ρ [m])`` of world points ``(N, 3)``."""
        d = np.asarray(X, float).reshape(-1, 3) - self.base
        t = d @ self.axis
        q = d - np.outer(t, self.axis)
        ortho = np.cross(self.axis, self.ref)
        return np.arctan2(q @ ortho, q @ self.ref), t, np.linalg.norm(q, axis=1)

    def direction(self, theta) -> np.ndarray:
        """Unit radial directions ``(N, 3)`` of angles ``θ (N,)`` [rad]."""
        th = np.asarray(theta, float).reshape(-1)
        return np.outer(np.cos(th), self.ref) + np.outer(np.sin(th), np.cross(self.axis, self.ref))

    def point(self, theta, t, rho=None) -> np.ndarray:
        """World points ``(N, 3)`` at ``(θ, t)`` on the cylinder (or at distance ``ρ`` from the axis)."""
        rho = self.radius if rho is None else np.asarray(rho, float).reshape(-1, 1)
        return self.base + np.outer(np.asarray(t, float).reshape(-1), self.axis) + rho * self.direction(theta)

    def to_dict(self) -> dict:
        return {"base": self.base.tolist(), "axis": self.axis.tolist(), "radius": float(self.radius),
                "angle_origin": self.ref.tolist(), "t_range": [float(v) for v in self.t_range],
                "rms": None if self.rms is None else float(self.rms)}


def _make(base, axis, radius, angle_origin, t_range, rms=None) -> Cylinder:
    axis = axis / np.linalg.norm(axis)
    if angle_origin is None:
        ref = _default_ref(axis)
    else:
        q = _vec(angle_origin, "angle_origin") - base
        q = q - axis * (q @ axis)
        if np.linalg.norm(q) <= 1e-12 * max(float(np.max(np.abs(base))), 1.0):
            raise CollinearPointsError("cylinder: the angle-origin point lies on the axis")
        ref = q / np.linalg.norm(q)
    return Cylinder(base, axis, float(radius), ref, (float(t_range[0]), float(t_range[1])), rms)


def cylinder_from_axis(p1, p2, radius: float, angle_origin=None) -> Cylinder:
    """The cylinder of axis ``p1 → p2`` (``t`` from 0 at ``p1`` to ``|p2 − p1|``) and ``radius``.

    ``angle_origin`` is a world point whose direction from the axis is θ = 0 (default: world +X
    made perpendicular to the axis, or +Y for an axis along X).

    Raises InputError for a radius that is not positive, CollinearPointsError when the two axis
    points coincide or the angle-origin point lies on the axis.
    """
    a, b = _vec(p1, "p1"), _vec(p2, "p2")
    if not (isinstance(radius, (int, float, np.floating)) and math.isfinite(radius) and radius > 0):
        raise InputError("<input>", None, "radius", f"{radius!r}: must be a positive number [m]")
    L = float(np.linalg.norm(b - a))
    if L <= 1e-12 * max(float(np.max(np.abs([a, b]))), 1.0):
        raise CollinearPointsError("cylinder: the two axis points coincide")
    return _make(a, b - a, radius, angle_origin, (0.0, L))


def _circle_fit(q2: np.ndarray):
    """Algebraic (Kåsa) circle ``(centre (2,), r)`` of 2D points, or None when degenerate."""
    A = np.column_stack([2 * q2, np.ones(len(q2))])
    sol, *_ = np.linalg.lstsq(A, np.sum(q2 ** 2, axis=1), rcond=None)
    r2 = sol[2] + sol[:2] @ sol[:2]
    return (sol[:2], math.sqrt(r2)) if r2 > 0 and np.all(np.isfinite(sol)) else None


def fit_cylinder(points, axis_hint=None, angle_origin=None) -> Cylinder:
    """Least-squares cylinder of points on its surface: minimises ``Σ (ρᵢ − r)²``.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Surface points [m] (N ≥ 5; well spread around and along the axis).
    axis_hint : array_like, shape (3,), optional
        Approximate axis direction (e.g. the vertical); default: tries the three principal
        directions of the points and keeps the best fit.
    angle_origin : array_like, shape (3,), optional
        As :func:`cylinder_from_axis`.

    Returns
    -------
    Cylinder
        ``base`` the axis point nearest to the centroid (t measured from there), ``t_range`` the
        points' extent along the axis, ``rms`` of the radial residuals.

    Raises
    ------
    TooFewPointsError
        Fewer than 5 points.
    CollinearPointsError
        The points are (nearly) collinear.
    DegenerateGeometryError
        The fit is undetermined: (nearly) planar points (the radius runs off), a singular
        Jacobian, or no start value converges.
    """
    from scipy.optimize import least_squares

    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise InputError("<input>", None, "points", f"expected finite (N, 3) points, got shape {P.shape}")
    if len(P) < 5:
        raise TooFewPointsError(f"a cylinder fit needs at least 5 points, got {len(P)}")
    c0 = P.mean(axis=0)
    Q = P - c0
    _, s, Vt = np.linalg.svd(Q, full_matrices=False)
    ext = float(s[0] / math.sqrt(len(P)))
    if s[1] <= 1e-9 * s[0]:
        raise CollinearPointsError("cylinder fit: the points are (nearly) collinear")
    starts = [_vec(axis_hint, "axis_hint")] if axis_hint is not None else list(Vt)
    best = None
    for a0 in starts:
        a0 = a0 / np.linalg.norm(a0)
        u = np.cross(a0, _default_ref(a0))
        u /= np.linalg.norm(u)
        v = np.cross(a0, u)
        circ = _circle_fit(np.column_stack([Q @ u, Q @ v]))
        if circ is None or circ[1] > 1e4 * ext:
            continue

        def res(x, a0=a0, u=u, v=v):
            a = a0 + x[0] * u + x[1] * v
            a = a / np.linalg.norm(a)
            d = Q - (x[2] * u + x[3] * v)
            q = d - np.outer(d @ a, a)
            return np.linalg.norm(q, axis=1) - x[4]

        x0 = np.array([0.0, 0.0, circ[0][0], circ[0][1], circ[1]])
        sol = least_squares(res, x0, method="lm", x_scale=np.r_[1.0, 1.0, ext, ext, ext])
        if not np.all(np.isfinite(sol.x)):
            continue
        if best is None or sol.cost < best[0].cost:
            best = (sol, a0, u, v)
    if best is None:
        raise DegenerateGeometryError("cylinder fit: no start value gives a circle (planar or degenerate points)")
    sol, a0, u, v = best
    x = sol.x
    if abs(x[4]) > 1e3 * ext:
        raise DegenerateGeometryError(f"cylinder fit: the radius runs off ({abs(x[4]):.3g} m for points spread "
                                      f"over {ext:.3g} m): the points are (nearly) planar")
    sv = np.linalg.svd(sol.jac, compute_uv=False)
    if sv[-1] <= 1e-10 * sv[0]:
        raise DegenerateGeometryError("cylinder fit: the axis direction, axis position and radius are not "
                                      "determined by these points (singular Jacobian)")
    a = a0 + x[0] * u + x[1] * v
    a /= np.linalg.norm(a)
    base = c0 + x[2] * u + x[3] * v
    base = base + a * ((c0 - base) @ a)            # the axis point nearest to the centroid
    t = (P - base) @ a
    rms = float(np.sqrt(np.mean(sol.fun ** 2)))
    return _make(base, a, abs(x[4]), angle_origin, (float(t.min()), float(t.max())), rms)


def development_gsd(gsd_m: float | None = None, scale: float | None = None, dpi: float | None = None) -> float:
    """Cell size [m]: ``gsd_m``, or a drawing at 1:``scale`` printed at ``dpi``.

    Raises InputError when neither (or a bad value) is given.
    """
    if gsd_m is not None:
        if not (isinstance(gsd_m, (int, float, np.floating)) and math.isfinite(gsd_m) and gsd_m > 0):
            raise InputError("<development>", None, "gsd_m", f"{gsd_m!r}: must be a positive number [m]")
        return float(gsd_m)
    if scale is None or dpi is None:
        raise InputError("<development>", None, "gsd_m", "give a cell size, or a drawing scale and dpi")
    return gsd_from_scale(scale, dpi)


def mesh_hits(cylinder: Cylinder, vertices, faces, theta, t, view: str = "outside"):
    """Where the radial rays from the axis hit a mesh: points, face normals, hit mask.

    The ray of ``(θ, t)`` starts on the axis at ``t`` and runs towards θ; of its hits (Möller–
    Trumbore on the candidate triangles: those whose (θ, t) box contains the ray, found through
    a coarse (θ, t) binning of the rays; no trimesh ray engine needed) the outermost
    is kept for ``view="outside"``, the innermost for ``"inside"``.  Triangles touching the axis
    (ρ ≈ 0 at a vertex) are skipped.

    Parameters
    ----------
    cylinder : Cylinder
    vertices : array_like, shape (V, 3)
    faces : array_like of int, shape (F, 3)
    theta, t : ndarray, shape (N,)
        Ray angles [rad] and axis positions [m].
    view : {"outside", "inside"}

    Returns
    -------
    (points (N, 3), normals (N, 3) unit, pointing away from the axis, ok (N,) bool)
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(V))):
        raise InputError("<mesh>", None, "faces", "expected vertices (V, 3) and faces (F, 3) indexing them")
    theta = np.asarray(theta, float).ravel()
    t = np.asarray(t, float).ravel()
    N = len(theta)
    pts = np.full((N, 3), np.nan)
    nrm = np.zeros((N, 3))
    best = np.full(N, -np.inf if view == "outside" else np.inf)
    if N == 0 or len(F) == 0:
        return pts, nrm, np.zeros(N, bool)
    vth, vt, vrho = cylinder.coordinates(V)
    th3 = vth[F]
    th3 = th3[:, :1] + (th3 - th3[:, :1] + np.pi) % (2 * np.pi) - np.pi   # unwrap around vertex 0
    tmin, tmax = th3.min(axis=1), th3.max(axis=1)
    zlo, zhi = vt[F].min(axis=1), vt[F].max(axis=1)
    fid = np.flatnonzero(np.all(vrho[F] > 1e-9 * cylinder.radius, axis=1) & (zhi >= t.min()) & (zlo <= t.max()))
    if len(fid) == 0:
        return pts, nrm, np.zeros(N, bool)
    # rays binned on a coarse (θ, t) grid of about the triangles' size; a triangle tests the
    # rays of the bins its (θ, t) box overlaps
    two_pi = 2 * np.pi
    n_th = int(np.clip(np.ceil(two_pi / max(float(np.median(tmax[fid] - tmin[fid])), 1e-12)), 1, 4096))
    b_th = two_pi / n_th
    t_lo = float(t.min())
    span = max(float(t.max()) - t_lo, 1e-12)
    n_t = int(np.clip(np.ceil(span / max(float(np.median(zhi[fid] - zlo[fid])), span / 4096)), 1, 4096))
    b_t = span / n_t
    i_th = np.minimum((np.mod(theta, two_pi) / b_th).astype(np.int64), n_th - 1)
    i_t = np.clip(((t - t_lo) / b_t).astype(np.int64), 0, n_t - 1)
    key = i_t * n_th + i_th
    order = np.argsort(key, kind="stable")
    bstart = np.searchsorted(key[order], np.arange(n_th * n_t), "left")
    bcount = np.searchsorted(key[order], np.arange(n_th * n_t), "right") - bstart
    f_th0 = np.floor(np.mod(tmin[fid], two_pi) / b_th).astype(np.int64)
    f_nth = np.minimum(np.floor((tmax[fid] - tmin[fid]) / b_th).astype(np.int64) + 2, n_th)
    f_t0 = np.clip(np.floor((zlo[fid] - t_lo) / b_t).astype(np.int64), 0, n_t - 1)
    f_nt = np.clip(np.floor((zhi[fid] - t_lo) / b_t).astype(np.int64), 0, n_t - 1) - f_t0 + 1
    origin = cylinder.base + np.outer(t, cylinder.axis)
    dirs = cylinder.direction(theta)
    nb = f_nth * f_nt
    step = max(1, int(2_000_000 // max(float(np.mean(nb)) * max(float(np.mean(bcount[bcount > 0])) if np.any(bcount) else 1.0, 1.0), 1.0)))
    for c0 in range(0, len(fid), step):
        sl = slice(c0, c0 + step)
        ff, nbc = fid[sl], nb[sl]
        rep_f = np.repeat(np.arange(len(ff)), nbc)
        k = np.arange(nbc.sum()) - np.repeat(np.cumsum(nbc) - nbc, nbc)
        jt = k // f_nth[sl][rep_f]
        jth = k % f_nth[sl][rep_f]
        bins = (f_t0[sl][rep_f] + jt) * n_th + (f_th0[sl][rep_f] + jth) % n_th
        cnt = bcount[bins]
        rep = ff[np.repeat(rep_f, cnt)]
        offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ray = order[np.repeat(bstart[bins], cnt) + offs]
        if len(ray) == 0:
            continue
        dth = (theta[ray] - tmin[rep] + np.pi) % two_pi - np.pi + tmin[rep]  # ray θ near the triangle
        keep = (dth >= tmin[rep] - 1e-12) & (dth <= tmax[rep] + 1e-12) & (t[ray] >= zlo[rep] - 1e-12) & \
            (t[ray] <= zhi[rep] + 1e-12)
        rep, ray = rep[keep], ray[keep]
        A, B, Cc = V[F[rep, 0]], V[F[rep, 1]], V[F[rep, 2]]
        e1, e2 = B - A, Cc - A
        d = dirs[ray]
        pv = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = origin[ray] - A
            bu = np.einsum("ij,ij->i", tv, pv) * inv
            qv = np.cross(tv, e1)
            bv = np.einsum("ij,ij->i", d, qv) * inv
            lam = np.einsum("ij,ij->i", e2, qv) * inv
        eps = 1e-12
        hit = (np.abs(det) > 1e-300) & (bu >= -eps) & (bv >= -eps) & (bu + bv <= 1 + eps) & (lam > 0)
        rep, ray, lam = rep[hit], ray[hit], lam[hit]
        if view == "outside":
            np.maximum.at(best, ray, lam)
        else:
            np.minimum.at(best, ray, lam)
        sel = lam == best[ray]
        r_, f_ = ray[sel], rep[sel]
        pts[r_] = origin[r_] + lam[sel, None] * dirs[r_]
        n = np.cross(V[F[f_, 1]] - V[F[f_, 0]], V[F[f_, 2]] - V[F[f_, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        n *= np.sign(np.einsum("ij,ij->i", n, dirs[r_]))[:, None]
        nrm[r_] = n
    ok = np.isfinite(best)
    return pts, nrm, ok


@dataclass
class Development:
    """A development: image ``(H, W[, C])`` in the photos' dtype, ``valid (H, W)``, the
    ``(s, t)`` raster ``grid``, the cylinder, the view, the 3D point of every cell
    ``points (H, W, 3)`` (NaN where the mesh was not hit), the photos used and their counts."""

    image: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    grid: OrthoGrid
    cylinder: Cylinder
    view: str
    nodata: float
    points: np.ndarray = field(repr=False)
    on_mesh: bool = False
    source_counts: dict = field(default_factory=dict)
    seconds: float = 0.0

    def theta_of_s(self, s) -> np.ndarray:
        """θ [rad] of development abscissae ``s`` [m]."""
        return (1.0 if self.view == "outside" else -1.0) * np.asarray(s, float) / self.cylinder.radius

    def sheet(self) -> dict:
        """The JSON sheet: the geometry a reader needs to map cells back to the object."""
        g = self.grid
        s0, s1 = g.x_min, g.x_max
        th = sorted(float(np.degrees(v)) for v in self.theta_of_s([s0, s1]))
        return {"kind": "cylindrical development", "view": self.view, "cylinder": self.cylinder.to_dict(),
                "cell_size_m": g.gsd, "width": g.width, "height": g.height,
                "extent": {"s_min": s0, "s_max": s1, "t_min": g.y_min, "t_max": g.y_max,
                           "theta_min_deg": th[0], "theta_max_deg": th[1]},
                "mapping": ("s = r*theta (outside) or -r*theta (inside), theta from angle_origin about axis "
                            "(right-handed); t along axis from base; column c: s = s_min + (c + 0.5)*cell, "
                            "row r: t = t_max - (r + 0.5)*cell; point = base + t*axis + r*(cos theta*angle_origin "
                            "+ sin theta*(axis x angle_origin))"),
                "on_mesh": bool(self.on_mesh), "valid_fraction": float(self.valid.mean()) if self.valid.size else 0.0,
                "source_counts": dict(self.source_counts)}


#: working memory of the development per cell [bytes]: cell points, normals, angles, best-view
#: scores and indices (float64), the projected pixels per photo and the output (measured order)
BYTES_PER_CELL = 160
#: default largest development [cells]: about 4 GiB of working memory at BYTES_PER_CELL
MAX_CELLS = 25_000_000


def development(views: Sequence[OrthoView], cylinder: Cylinder, gsd_m: float, *, theta_range=None, t_range=None,
                view: str = "outside", mesh=None, resampling: str = "bilinear", nodata=None,
                min_cos: float = 0.1, max_cells: float | None = MAX_CELLS) -> Development:
    """The development of a cylinder (or of a mesh around it) from oriented photos.

    Parameters
    ----------
    views : sequence of OrthoView
        Oriented photos (pixels, camera, R world_from_photo, X0).
    cylinder : Cylinder
    gsd_m : float
        Cell size [m] on the cylinder (:func:`development_gsd`).
    theta_range : (float, float), optional
        ``(θ0, θ1)`` [rad], ``θ0 < θ1 ≤ θ0 + 2π``; default the full turn ``(0, 2π)`` from the
        angle origin.
    t_range : (float, float), optional
        ``(t0, t1)`` [m] along the axis; default ``cylinder.t_range``.
    view : {"outside", "inside"}
    mesh : (vertices (V, 3), faces (F, 3)) or an object with ``vertices`` and ``faces``, optional
        Relief: cell points from :func:`mesh_hits` instead of the cylinder.
    resampling : str
        One of :data:`engine.ortho.orthophoto.RESAMPLING`.
    nodata : float, optional
        Value of cells without data (default 0 for integer, NaN for float photos).
    min_cos : float
        Smallest cos of the angle between surface normal and ray to the photo.
    max_cells : float or None
        Largest development [cells] (default :data:`MAX_CELLS`; None = no limit): refused
        before anything is allocated, with the estimate (:data:`BYTES_PER_CELL` per cell).

    Returns
    -------
    Development
        Width ``⌈r (θ1 − θ0) / gsd⌉``, height ``⌈(t1 − t0)/gsd⌉`` cells.

    Raises
    ------
    InputError
        Bad options; TooFewPointsError without photos.
    """
    t_start = time.perf_counter()
    if not views:
        raise TooFewPointsError("a development needs at least one photo")
    if view not in VIEWS:
        raise InputError("<development>", None, "view", f"{view!r}: choose one of {', '.join(VIEWS)}")
    if resampling not in RESAMPLING:
        raise InputError("<development>", None, "resampling", f"{resampling!r}: choose one of {', '.join(RESAMPLING)}")
    gsd = development_gsd(gsd_m)
    th0, th1 = (0.0, 2 * np.pi) if theta_range is None else (float(theta_range[0]), float(theta_range[1]))
    if not (np.isfinite([th0, th1]).all() and th0 < th1 <= th0 + 2 * np.pi + 1e-12):
        raise InputError("<development>", None, "theta_range", f"({th0}, {th1}): need θ0 < θ1 ≤ θ0 + 2π")
    t0, t1 = cylinder.t_range if t_range is None else (float(t_range[0]), float(t_range[1]))
    if not (np.isfinite([t0, t1]).all() and t0 < t1):
        raise InputError("<development>", None, "t_range", f"({t0}, {t1}): need t0 < t1")
    r = cylinder.radius
    sgn = 1.0 if view == "outside" else -1.0
    s0, s1 = sorted((sgn * r * th0, sgn * r * th1))
    check_grid_size(s0, t0, s1, t1, gsd, max_cells, BYTES_PER_CELL)
    W = max(int(np.ceil((s1 - s0) / gsd - GRID_SLACK_CELLS)), 1)
    H = max(int(np.ceil((t1 - t0) / gsd - GRID_SLACK_CELLS)), 1)
    grid = OrthoGrid(float(s0), float(t1), gsd, W, H)
    s = s0 + (np.arange(W) + 0.5) * gsd
    t = t1 - (np.arange(H) + 0.5) * gsd
    S, T = np.meshgrid(s, t)
    theta = sgn * S.ravel() / r
    tt = T.ravel()
    if mesh is not None:
        Vm, Fm = (mesh.vertices, mesh.faces) if hasattr(mesh, "vertices") else mesh
        P, normal, okp = mesh_hits(cylinder, Vm, Fm, theta, tt, view)
    else:
        P = cylinder.point(theta, tt)
        normal = cylinder.direction(theta)
        okp = np.ones(len(P), bool)
    if view == "inside":
        normal = -normal  # the surface faces the axis
    img0 = views[0].image
    C = 1 if img0.ndim == 2 else int(img0.shape[2])
    dtype = np.dtype(img0.dtype)
    nod = _default_nodata(dtype) if nodata is None else float(nodata)
    n = len(P)
    best_score = np.full(n, -np.inf)
    best = np.full(n, -1)
    Pz = np.where(okp[:, None], P, 0.0)
    for i, v in enumerate(views):
        u, w, ok = _project(v, Pz)
        D = np.asarray(v.X0, float) - Pz
        dist = np.linalg.norm(D, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cosang = np.einsum("ij,ij->i", D, normal) / dist
        ok &= okp & (cosang > min_cos)
        score = np.where(ok, cosang / dist, -np.inf)
        better = score > best_score
        best[better], best_score[better] = i, score[better]
    out = np.full((n, C), nod, dtype=dtype)
    counts = {}
    for i, v in enumerate(views):
        m = best == i
        counts[v.id or str(i)] = int(m.sum())
        if m.any():
            u, w, _ = _project(v, Pz)
            _sample_image(v.image, u, w, m, resampling, out)
    valid = (best >= 0).reshape(H, W)
    image = out.reshape(H, W, C) if img0.ndim == 3 else out.reshape(H, W)
    return Development(image, valid, grid, cylinder, view, nod, np.where(okp[:, None], P, np.nan).reshape(H, W, 3),
                       mesh is not None, counts, time.perf_counter() - t_start)


def _project(v: OrthoView, P: np.ndarray):
    """Pixels ``u, v (N,)`` of world points in one photo and the in-front-and-inside mask."""
    d = (P - np.asarray(v.X0, float)) @ np.asarray(v.R, float)   # photo-frame components (Rᵀ (X − X0))
    u, w, front = _pixels_from_photo_frame(v.camera, d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy())
    Hs, Ws = v.image.shape[:2]
    with np.errstate(invalid="ignore"):
        ok = front & (u >= 0) & (u <= Ws) & (w >= 0) & (w <= Hs)
    return u, w, ok


def write_development(path, dev: Development, *, sheet: bool = True) -> list[str]:
    """Write the development image (``.tif``/``.tiff`` GeoTIFF or ``.png``), its world file in
    ``(s, t)`` metres and the JSON sheet ``<name>.sheet.json``; returns the paths written.

    Raises InputError for another extension.
    """
    from ..io.jsonio import write_json
    from ..io.raster import write_geotiff, write_png_preview

    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    g = dev.grid
    if ext in (".tif", ".tiff"):
        files = list(write_geotiff(p, dev.image, g.x_min, g.y_max, g.gsd, g.gsd, nodata=dev.nodata, prj=False))
    elif ext == ".png":
        files = list(write_png_preview(p, dev.image, dev.valid, max_size=None, x_min=g.x_min, y_max=g.y_max,
                                       dx=g.gsd, dy=g.gsd))
    else:
        raise InputError(p, None, "path", f"unknown image type {ext!r}: use .tif or .png")
    if sheet:
        files.append(write_json(os.path.splitext(p)[0] + ".sheet.json", dev.sheet()))
    return files
