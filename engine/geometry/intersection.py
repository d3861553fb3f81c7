"""Spatial forward intersection of image rays with known orientation.

* :func:`intersect_two_rays_closed` — the seed's closed formula for a stereo pair (lines
  34-45): with ``k_x = (r11 x̄ + r12 ȳ − r13 f)/(r31 x̄ + r32 ȳ − r33 f)`` (and ``k_y``
  likewise) from each image, ``X = X0i + (Z − Z0i)·k_xi``, ``Y = Y0i + (Z − Z0i)·k_yi`` and::

      Z = (X02 − Z02·k_x2 + Z01·k_x1 − X01) / (k_x1 − k_x2)

  then X from both images (mean) and Y as the mean of the two images' Y.
* :func:`intersect` — n-ray least squares on the collinearity equations (seed 1298-1337:
  convergent / multi-image photogrammetry) with the 3×3 covariance of the point; starting
  from the linear closest point to all rays.

Photo coordinates are distortion-free and in the unit of ``f``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .collinearity import collinearity_jacobian, project_with_depth, rays_from_photo
from ..errors import DegenerateGeometryError, IllConditionedError, ParallelRaysError, TooFewPointsError
from .guards import (MAX_CONDITION, MAX_COORD, SIGMA_MIN, LazyNames, check_camera, check_coordinates, check_finite,
                     check_normal_matrix, check_pixels, check_result, check_sigma)

__all__ = ["intersect_two_rays_closed", "IntersectionResult", "intersect", "closest_point_to_rays",
           "intersect_project", "intersect_batch", "BatchIntersection", "MIN_RAY_ANGLE_RAD"]

#: names of the unknowns of a point (messages)
XYZ_NAMES = ("X", "Y", "Z")
#: rays meeting at less than this angle are treated as parallel (≈ 0.001°)
MIN_RAY_ANGLE_RAD = 2e-5


def _k_factors(xy, R, f, x0=0.0, y0=0.0):
    x = np.array([xy[0] - x0, xy[1] - y0, -float(f)])
    v = np.asarray(R, float) @ x
    if abs(v[2]) < 1e-15:
        raise ParallelRaysError("image ray is horizontal: the closed formula needs Z-varying rays")
    return v[0] / v[2], v[1] / v[2]


def intersect_two_rays_closed(xy1, R1, X01, f1, xy2, R2, X02, f2, pp1=(0.0, 0.0), pp2=(0.0, 0.0)) -> np.ndarray:
    """Closed two-ray intersection of the seed (lines 34-45); returns ``(3,)`` X, Y, Z.

    Raises :class:`ParallelRaysError` when ``k_x1 = k_x2`` (no X-parallax, e.g. a base
    parallel to Y: use :func:`intersect`).
    """
    kx1, ky1 = _k_factors(xy1, R1, f1, *pp1)
    kx2, ky2 = _k_factors(xy2, R2, f2, *pp2)
    X01 = np.asarray(X01, float)
    X02 = np.asarray(X02, float)
    den = kx1 - kx2
    if abs(den) < 1e-12 * max(1.0, abs(kx1), abs(kx2)):
        raise ParallelRaysError("k_x1 = k_x2: rays have no x-parallax, the closed formula is undetermined")
    Z = (X02[0] - X02[2] * kx2 + X01[2] * kx1 - X01[0]) / den
    X = 0.5 * ((X01[0] + (Z - X01[2]) * kx1) + (X02[0] + (Z - X02[2]) * kx2))
    Y = 0.5 * ((X01[1] + (Z - X01[2]) * ky1) + (X02[1] + (Z - X02[2]) * ky2))
    return np.array([X, Y, Z])


def closest_point_to_rays(centres, directions) -> np.ndarray:
    """Least-squares point closest (perpendicular distance) to several rays.

    Parameters
    ----------
    centres : (M, 3) ray origins.
    directions : (M, 3) ray directions (normalised internally).
    """
    C = check_coordinates(np.asarray(centres, float).reshape(-1, 3), "ray origin", None)
    D = check_finite(np.asarray(directions, float).reshape(-1, 3), "ray direction", None)
    with np.errstate(invalid="ignore", divide="ignore"):
        D = D / np.linalg.norm(D, axis=1, keepdims=True)
    check_finite(D, "ray direction (zero length)", None)
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(C, D):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    w = np.linalg.eigvalsh(A)
    if w[0] < 1e-12 * max(w[-1], 1e-300):
        raise ParallelRaysError("rays are parallel: the point is undetermined along them")
    return np.linalg.solve(A, b)


@dataclass
class IntersectionResult:
    """Result of an n-ray intersection.

    ``residuals`` ``(M, 2)``: ``v = projected − measured`` per ray (photo units).
    ``cov`` is the 3×3 covariance (σ0²·N⁻¹ a posteriori when redundancy > 0, else a priori).
    """

    XYZ: np.ndarray
    cov: np.ndarray
    std: np.ndarray
    residuals: np.ndarray
    sigma0: float | None
    redundancy: int
    max_ray_angle_deg: float
    iterations: int
    images: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"XYZ": [float(v) for v in self.XYZ], "std": [float(v) for v in self.std],
                "cov": self.cov.tolist(), "sigma0": self.sigma0, "redundancy": self.redundancy,
                "max_ray_angle_deg": self.max_ray_angle_deg, "iterations": self.iterations,
                "residuals": [{"image": (self.images[i] if i < len(self.images) else str(i)),
                               "vx": float(v[0]), "vy": float(v[1])} for i, v in enumerate(self.residuals)]}


def intersect(xys, Rs, X0s, fs, pps=None, sigma=None, images=None, max_iter: int = 30,
              tol: float = 1e-10, min_angle_rad: float = MIN_RAY_ANGLE_RAD) -> IntersectionResult:
    """n-ray least-squares intersection on the collinearity equations.

    Parameters
    ----------
    xys : (M, 2) photo coordinates of the point in each of M ≥ 2 images.
    Rs : (M, 3, 3) ``world_from_photo`` rotations.
    X0s : (M, 3) projection centres.
    fs : (M,) principal distances (or a scalar).
    pps : (M, 2) principal points (default 0).
    sigma : None, scalar, (M,) or (M, 2) image σ.

    Raises
    ------
    TooFewPointsError
        Fewer than two rays.
    ParallelRaysError
        The largest angle between any two rays is below ``min_angle_rad``.
    DegenerateGeometryError
        The point falls behind a camera.
    """
    xys = np.asarray(xys, float).reshape(-1, 2)
    M = len(xys)
    if M < 2:
        raise TooFewPointsError(f"intersection needs at least 2 rays, got {M}")
    Rs = np.asarray(Rs, float).reshape(M, 3, 3)
    X0s = np.asarray(X0s, float).reshape(M, 3)
    fs = np.broadcast_to(np.asarray(fs, float), (M,))
    pps = np.zeros((M, 2)) if pps is None else np.asarray(pps, float).reshape(M, 2)
    names = [f"image {images[i]}" if images is not None and i < len(images) else f"ray {i}" for i in range(M)]
    check_finite(xys, "photo coordinates of", names, MAX_COORD)
    check_finite(Rs.reshape(M, 9), "rotation of", names)
    check_coordinates(X0s, "projection centre of", names)
    check_finite(np.column_stack([fs, pps]), "interior orientation (f, x0, y0) of", names)
    if not np.all(fs > 0):
        raise IllConditionedError(f"intersection: principal distance of {names[int(np.argmin(fs))]} must be positive")
    if sigma is None:
        w = np.ones(2 * M)
    else:
        s = np.asarray(sigma, float)
        s = np.broadcast_to(s[:, None] if s.ndim == 1 else s, (M, 2))
        check_sigma(s, "photo coordinates of", names)
        w = (1.0 / s ** 2).reshape(-1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        dirs = np.vstack([rays_from_photo(xys[i], Rs[i], fs[i], *pps[i]) for i in range(M)])
    check_finite(dirs, "ray of", names)
    cosang = np.clip(dirs @ dirs.T, -1.0, 1.0)
    max_angle = float(np.max(np.arccos(cosang)))
    if max_angle < min_angle_rad:
        raise ParallelRaysError(
            f"rays are (nearly) parallel: largest intersection angle {np.degrees(max_angle):.2e}° "
            f"< {np.degrees(min_angle_rad):.1e}°")
    X = closest_point_to_rays(X0s, dirs)
    from .rotation import opk_from_matrix

    opks = [np.array(opk_from_matrix(R)) for R in Rs]
    it = 0
    for it in range(1, max_iter + 1):
        A = np.zeros((2 * M, 3))
        r = np.zeros(2 * M)
        for i in range(M):
            xy, _, JX, _ = collinearity_jacobian(X[None], opks[i], X0s[i], fs[i], *pps[i])
            A[2 * i:2 * i + 2] = JX[0]
            r[2 * i:2 * i + 2] = xy[0] - xys[i]
        N = A.T @ (w[:, None] * A)
        g = A.T @ (w * r)
        check_normal_matrix(N, XYZ_NAMES, "intersection", ParallelRaysError)
        check_result("intersection", gradient=g)
        dX = -np.linalg.solve(N, g)
        X = X + dX
        check_result("intersection", XYZ=X)
        if np.linalg.norm(dX) < tol * max(1.0, np.linalg.norm(X)):
            break
    v = np.zeros((M, 2))
    A = np.zeros((2 * M, 3))
    for i in range(M):
        xy, _, JX, _ = collinearity_jacobian(X[None], opks[i], X0s[i], fs[i], *pps[i])
        _, dz = project_with_depth(X[None], Rs[i], X0s[i], fs[i])
        if dz[0] >= 0:
            raise DegenerateGeometryError(f"intersected point lies behind camera {i}")
        A[2 * i:2 * i + 2] = JX[0]
        v[i] = xy[0] - xys[i]
    N = A.T @ (w[:, None] * A)
    red = 2 * M - 3
    vtpv = float(np.sum(w * v.reshape(-1) ** 2))
    sigma0 = float(np.sqrt(vtpv / red)) if red > 0 else None
    check_normal_matrix(N, XYZ_NAMES, "intersection", ParallelRaysError)
    cov = (sigma0 ** 2 if sigma0 is not None else 1.0) * np.linalg.inv(N)
    check_result("intersection", XYZ=X, cov=cov, residuals=v, sigma0=sigma0)
    return IntersectionResult(X, cov, np.sqrt(np.diag(cov)), v, sigma0, red, float(np.degrees(max_angle)), it,
                              list(images) if images is not None else [])


@dataclass
class BatchIntersection:
    """Vectorised n-ray intersection of many points (see :func:`intersect_batch`).

    ``ok[p]`` is False for points that could not be intersected (too few rays, parallel rays,
    behind a camera, non-finite or out-of-range numbers); their ``XYZ``/``cov`` rows are NaN
    and ``reason[p]`` says why.
    """

    XYZ: np.ndarray  # (P, 3)
    cov: np.ndarray  # (P, 3, 3)
    sigma0: np.ndarray  # (P,) NaN where redundancy is 0
    n_rays: np.ndarray  # (P,)
    max_ray_angle_deg: np.ndarray  # (P,)
    residuals: np.ndarray  # (K, 2) per observation, v = projected − measured
    ok: np.ndarray  # (P,) bool
    reason: list

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.einsum("pii->pi", self.cov))


def intersect_batch(point_index, xy, R, X0, f, n_points=None, sigma=None, max_iter: int = 20,
                    tol: float = 1e-10, min_angle_rad: float = MIN_RAY_ANGLE_RAD) -> BatchIntersection:
    """n-ray least-squares intersection of many points at once (vectorised over observations).

    Same model as :func:`intersect` — collinearity residuals, Gauss-Newton from the linear
    closest point to the rays, covariance σ0²·N⁻¹ (a priori where the redundancy is 0) —
    but all points are solved together with 3×3 normal blocks accumulated per point.

    Parameters
    ----------
    point_index : (K,) int
        Point number (0 … P−1) of every observation.
    xy : (K, 2) photo coordinates (distortion-free, unit of f).
    R : (K, 3, 3) ``world_from_photo`` of the observing image.
    X0 : (K, 3) projection centre of the observing image.
    f : scalar or (K,) principal distance.
    sigma : None, scalar, (K,) or (K, 2) image σ.

    Never raises for bad numbers: a point with a non-finite or out-of-range ray (coordinates,
    rotation, centre beyond ``MAX_COORD``, f ≤ 0, σ non-finite or below ``SIGMA_MIN``; see
    :mod:`engine.geometry.guards`), a singular normal block or a non-finite solution is not
    ``ok`` (NaN rows, ``reason`` says why).
    """
    idx = np.asarray(point_index, dtype=np.int64)
    xy = np.asarray(xy, float).reshape(-1, 2)
    R = np.asarray(R, float).reshape(-1, 3, 3)
    X0 = np.asarray(X0, float).reshape(-1, 3)
    K = len(idx)
    P = int(n_points if n_points is not None else (idx.max() + 1 if K else 0))
    f = np.broadcast_to(np.asarray(f, float), (K,))
    if sigma is None:
        w = np.ones((K, 2))
    else:
        s = np.asarray(sigma, float)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            w = 1.0 / np.broadcast_to(s[:, None] if s.ndim == 1 else s, (K, 2)) ** 2
    # rays with a non-finite number (or σ) leave their point undetermined
    with np.errstate(invalid="ignore", over="ignore"):
        good = (np.all(np.isfinite(xy), axis=1) & np.all(np.isfinite(R.reshape(K, 9)), axis=1)
                & np.all(np.isfinite(X0), axis=1) & np.isfinite(f) & (f > 0) & np.all(np.isfinite(w), axis=1)
                & np.all(w > 0, axis=1) & np.all(w <= SIGMA_MIN ** -2, axis=1) & np.all(np.abs(X0) <= MAX_COORD, axis=1)
                & np.all(np.abs(xy) <= MAX_COORD, axis=1))
    bad_pt = np.zeros(P, dtype=bool)
    if not np.all(good):
        np.logical_or.at(bad_pt, idx, ~good)
        xy, R, X0, f, w = (np.where(good.reshape((K,) + (1,) * (a.ndim - 1)), a, fill)
                           for a, fill in ((xy, 0.0), (R, np.eye(3)), (X0, 0.0), (f, 1.0), (w, 1.0)))
    # ray directions and the linear start (closest point to the rays)
    v = np.einsum("kij,kj->ki", R, np.column_stack([xy, -f]))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d = v / np.linalg.norm(v, axis=1, keepdims=True)
    d_ok = np.all(np.isfinite(d), axis=1)
    if not np.all(d_ok):
        np.logical_or.at(bad_pt, idx, ~d_ok)
        d[~d_ok] = [0.0, 0.0, -1.0]
    Pm = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    A = np.zeros((P, 3, 3))
    b = np.zeros((P, 3))
    np.add.at(A, idx, Pm)
    np.add.at(b, idx, np.einsum("kij,kj->ki", Pm, X0))
    n_rays = np.bincount(idx, minlength=P)
    # largest angle between any ray and the mean ray direction of its point (×2 bounds the
    # spread); exact pairwise angles are not needed for the parallel-ray test
    dm = np.zeros((P, 3))
    np.add.at(dm, idx, d)
    dm /= np.maximum(np.linalg.norm(dm, axis=1, keepdims=True), 1e-300)
    ang = np.arccos(np.clip(np.einsum("ki,ki->k", d, dm[idx]), -1, 1))
    max_ang = np.zeros(P)
    np.maximum.at(max_ang, idx, ang)
    max_ang *= 2.0
    reason = [""] * P
    ok = n_rays >= 2
    for p in np.where(~ok)[0]:
        reason[p] = f"{n_rays[p]} ray(s)"
    par = ok & (max_ang < min_angle_rad)
    for p in np.where(par)[0]:
        reason[p] = "parallel rays"
    ok &= ~par
    for p in np.where(ok & bad_pt)[0]:
        reason[p] = "non-finite or out-of-range ray"
    ok &= ~bad_pt
    sing = ok & ~_regular3(A)
    for p in np.where(sing)[0]:
        reason[p] = "parallel rays"
    ok &= ~sing
    X = np.full((P, 3), np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    okk = ok[idx]

    def normals(X):
        D = X[idx] - X0  # (K, 3)
        c = np.einsum("kji,kj->ki", R, D)  # Rᵀ (X − X0)
        inv = 1.0 / c[:, 2]
        r = np.column_stack([-f * c[:, 0] * inv, -f * c[:, 1] * inv]) - xy
        Jd = np.zeros((K, 2, 3))
        Jd[:, 0, 0] = -f * inv
        Jd[:, 0, 2] = f * c[:, 0] * inv ** 2
        Jd[:, 1, 1] = -f * inv
        Jd[:, 1, 2] = f * c[:, 1] * inv ** 2
        J = np.einsum("kab,kcb->kac", Jd, R)  # Jd · Rᵀ
        JW = J * w[:, :, None]
        N = np.zeros((P, 3, 3))
        g = np.zeros((P, 3))
        np.add.at(N, idx[okk], np.einsum("kai,kaj->kij", JW[okk], J[okk]))
        np.add.at(g, idx[okk], np.einsum("kai,ka->ki", JW[okk], r[okk]))
        return c, r, N, g

    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(max_iter):
            _, _, N, g = normals(X)
            sing = ok & ~(_regular3(N) & np.all(np.isfinite(g), axis=1))
            for p in np.where(sing)[0]:
                reason[p] = "singular normal matrix (weak or non-finite geometry)"
            ok &= ~sing
            okk = ok[idx]
            dX = np.zeros((P, 3))
            if ok.any():
                dX[ok] = -np.linalg.solve(N[ok], g[ok][..., None])[..., 0]
            X = X + dX
            if not np.any(np.abs(dX[ok]) > tol * np.maximum(1.0, np.abs(X[ok]))):
                break
        c, res, N, _ = normals(X)
        behind = np.zeros(P, dtype=bool)
        np.logical_or.at(behind, idx, ~(c[:, 2] < 0))
    for p in np.where(ok & behind)[0]:
        reason[p] = "behind a camera"
    ok &= ~behind
    sing = ok & ~(_regular3(N) & np.all(np.isfinite(X), axis=1))
    for p in np.where(sing)[0]:
        reason[p] = "singular normal matrix (weak or non-finite geometry)"
    ok &= ~sing
    vtpv = np.zeros(P)
    np.add.at(vtpv, idx, np.sum(w * res ** 2, axis=1))
    red = 2 * n_rays - 3
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.where(red > 0, np.sqrt(vtpv / np.maximum(red, 1)), np.nan)
    cov = np.full((P, 3, 3), np.nan)
    if ok.any():
        Q = np.linalg.inv(N[ok])
        scale = np.where(np.isfinite(s0[ok]), s0[ok] ** 2, 1.0)
        cov[ok] = Q * scale[:, None, None]
        fin = np.all(np.isfinite(cov.reshape(P, 9)), axis=1) & np.all(np.isfinite(X), axis=1)
        for p in np.where(ok & ~fin)[0]:
            reason[p] = "non-finite solution"
        ok &= fin
    X[~ok] = np.nan
    cov[~ok] = np.nan
    return BatchIntersection(X, cov, s0, n_rays, np.degrees(max_ang), res, ok, reason)


def _regular3(M, max_condition: float = MAX_CONDITION):
    """(P,) True where the symmetric 3×3 matrices ``M`` (P, 3, 3) are finite and positive
    definite with a diagonally scaled condition number ≤ ``max_condition``."""
    P = len(M)
    out = np.zeros(P, dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        fin = np.all(np.isfinite(M.reshape(P, 9)), axis=1)
        d = np.einsum("pii->pi", M)
        fin &= np.all(d > 0, axis=1)
        if fin.any():
            s = 1.0 / np.sqrt(d[fin])
            ev = np.linalg.eigvalsh(M[fin] * s[:, :, None] * s[:, None, :])
            out[fin] = (ev[:, 0] > 0) & (ev[:, -1] <= max_condition * ev[:, 0])
    return out


def observation_rays(project, observations):
    """The rays of pixel measurements in oriented images, as :func:`intersect` and
    :func:`intersect_batch` take them.

    Parameters
    ----------
    project : engine.project.Project
    observations : sequence of engine.project.Observation
        Measurements in oriented images of ``project``.

    Returns
    -------
    xy : (N, 2) distortion-corrected photo coordinates [px] (x right, y up; through each
        image's camera, vectorised over the observations of one image)
    R : (N, 3, 3) rotation of each observation's image
    X0 : (N, 3) its projection centre
    f : (N,) its principal distance [px]
    """
    n = len(observations)
    xy, R, X0, f = np.empty((n, 2)), np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n)
    by_image: dict[str, list] = {}
    for k, o in enumerate(observations):
        by_image.setdefault(o.image, []).append(k)
    for iid, ks in by_image.items():
        img = project.images[iid]
        cam = check_camera(project.cameras[img.camera])
        names = LazyNames(lambda j: f"image {iid}, point {observations[ks[j]].point}", len(ks))
        uv = check_pixels(cam, np.array([observations[k].uv for k in ks], float), "observation", names)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            xy[ks] = check_finite(cam.pixel_to_photo_corrected(uv), "corrected photo coordinates of observation",
                                  names)
        X0[ks] = check_coordinates(np.asarray(img.X0, float).reshape(1, 3), "projection centre of image", [iid])
        R[ks] = check_finite(img.R(), f"rotation of image {iid}", None).reshape(3, 3)
        f[ks] = cam.f
    return xy, R, X0, f


def intersect_project(project, point_ids=None, min_rays: int = 2) -> dict:
    """Intersect every point of a project seen in ≥ ``min_rays`` oriented images.

    Pixel measurements are corrected for distortion through each image's camera (σ default
    1 px); all points are solved together by :func:`intersect_batch`.  Returns
    ``{point_id: IntersectionResult}``; points with too few rays or an undetermined
    intersection (parallel rays, behind a camera) are left out.
    """
    obs = [o for o in project.observations
           if o.image in project.images and project.images[o.image].oriented
           and (point_ids is None or o.point in point_ids)]
    if not obs:
        return {}
    pids = list(dict.fromkeys(o.point for o in obs))
    pnum = {p: i for i, p in enumerate(pids)}
    idx = np.array([pnum[o.point] for o in obs])
    xy, Rk, X0k, fk = observation_rays(project, obs)
    sig = np.array([o.sigma if o.sigma is not None else [1.0, 1.0] for o in obs], float)
    b = intersect_batch(idx, xy, Rk, X0k, fk, n_points=len(pids), sigma=sig)
    out = {}
    for p, pid in enumerate(pids):
        if not b.ok[p] or b.n_rays[p] < min_rays:
            continue
        ks = np.where(idx == p)[0]
        red = 2 * int(b.n_rays[p]) - 3
        out[pid] = IntersectionResult(b.XYZ[p], b.cov[p], np.sqrt(np.diag(b.cov[p])), b.residuals[ks],
                                      float(b.sigma0[p]) if red > 0 else None, red,
                                      float(b.max_ray_angle_deg[p]), 0, [obs[k].image for k in ks])
    return out
