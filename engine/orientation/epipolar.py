"""Epipolar geometry, the normal case (epipolar images) and resampling.

Theory: seed lines 1573-1623 (epipolar plane and lines, the fundamental matrix
``x''ᵀ F x' = 0``, the transformation of tilted photos to the *normal case*, and the search
interval on the epipolar line for a height range ``Δz``); seed lines 317-321 (the coplanarity
condition ``[b k l] = 0`` that the essential matrix expresses); seed lines 1225-1232 and 1236-1297
(indirect geometric transformation and resampling: nearest neighbour, bilinear, bicubic).
Frames and sign conventions: docs/conventions.md, details in docs/epipolar.md.

Frames used here
----------------
* **photo** ``p = (x', y', −f)``: x right, y up, the camera looks along −z (seed 9-20).
  ``R`` is ``world_from_photo``: a ray is ``X0 + m · R · p``.
* **normalised** ``n = (x, y, 1)`` with ``x = x'/f``, ``y = −y'/f`` (y *down*, z forward):
  the frame of :meth:`Camera.pixel_to_normalized` and of OpenCV.  ``n = S p / f`` with
  ``S = diag(1, −1, −1)``.
* **ideal pixel** ``(u, v, 1)``: what a distortion-free camera with the same ``f, cx, cy`` sees,
  ``u = cx + x'``, ``v = cy − y'`` — the output of :meth:`Camera.undistort_pixels`.  Measured
  (distorted) pixels must be undistorted first; every matrix of this module (F, H1, H2)
  acts on ideal pixels.  ``b1``/``b2`` (affinity/shear) count as distortion here, so the
  calibration matrix is ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` (equal to
  :meth:`Camera.K` when ``b1 = b2 = 0``).

With the base ``b = X02 − X01`` the coplanarity condition (seed 317-321) is
``(R2 p'')·(b × R1 p') = 0``, i.e. ``p''ᵀ E_photo p' = 0`` with ::

    E_photo = R2ᵀ [b]× R1                 (seed's F for homogeneous (x', y', −f) vectors)
    E       = S E_photo S                 (normalised frame, n2ᵀ E n1 = 0)
    F       = K2⁻ᵀ E K1⁻¹                 (ideal pixels,     x2ᵀ F x1 = 0)

Epipolar line of ``x1`` in image 2: ``l2 = F x1``; of ``x2`` in image 1: ``l1 = Fᵀ x2``
(seed 1584-1592: ``l'' = F x'``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy import ndimage, optimize

from ..geometry.camera import Camera
from ..geometry import guards
from ..errors import DegenerateGeometryError, TooFewPointsError
from ..options import enum_option
from ..geometry.rotation import matrix_from_rotvec, skew

__all__ = [
    "essential_from_orientation", "fundamental_from_orientation", "fundamental_from_points",
    "essential_from_points", "sampson_distances", "epipolar_distances", "epipolar_lines",
    "epipoles", "Rectification", "normal_case_rectification", "rectify_points",
    "unrectify_points", "resample_normal_case", "NormalCaseResampling", "SearchInterval", "search_interval",
]

_S = np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- helpers
def _ideal_K(cam: Camera) -> np.ndarray:
    """Calibration matrix of the ideal camera (ideal pixel = K · normalised)."""
    return np.array([[cam.f, 0.0, cam.cx], [0.0, cam.f, cam.cy], [0.0, 0.0, 1.0]])


def _ideal_K_inv(cam: Camera) -> np.ndarray:
    f = float(cam.f)
    return np.array([[1.0 / f, 0.0, -cam.cx / f], [0.0, 1.0 / f, -cam.cy / f], [0.0, 0.0, 1.0]])


def _photo_from_pixel_matrix(f: float, cx: float, cy: float) -> np.ndarray:
    """A with ``A (u, v, 1)ᵀ = (u − cx, cy − v, −f)ᵀ`` — ideal pixel → photo vector."""
    return np.array([[1.0, 0.0, -cx], [0.0, -1.0, cy], [0.0, 0.0, -f]])


def _homog(uv) -> np.ndarray:
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"expected (N, 2) image points, got shape {uv.shape}")
    return np.column_stack([uv, np.ones(len(uv))])


def _apply_h(H, uv) -> tuple[np.ndarray, np.ndarray]:
    """Apply a homography to ``(N, 2)`` points; also return the homogeneous w."""
    x = _homog(uv) @ np.asarray(H, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return x[:, :2] / x[:, 2:3], x[:, 2]


def _unit_frobenius(M) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    n = np.linalg.norm(M)
    if not n > 0:
        raise DegenerateGeometryError("zero matrix (coincident projection centres?)")
    M = M / n
    # deterministic sign: largest-magnitude entry positive
    k = np.argmax(np.abs(M))
    return M if M.flat[k] >= 0 else -M


# ------------------------------------------------------------ from orientation
def essential_from_orientation(R1, X01, R2, X02, frame: str = "normalized") -> np.ndarray:
    """Essential matrix of two oriented photos (coplanarity condition, seed 317-321, 1584-1592).

    Parameters
    ----------
    R1, R2 : (3, 3) array
        ``world_from_photo`` rotations (``R = Rx(ω) Ry(φ) Rz(κ)``).
    X01, X02 : (3,) array
        Projection centres.
    frame : {"normalized", "photo"}
        ``"normalized"`` (default): ``n2ᵀ E n1 = 0`` for normalised coordinates
        ``n = (x'/f, −y'/f, 1)`` (y down, z forward; :meth:`Camera.pixel_to_normalized`,
        the OpenCV convention).  ``"photo"``: ``p2ᵀ E p1 = 0`` for the seed's homogeneous
        photo vectors ``p = (x', y', −f)`` (any unit, y up, camera looking along −z).

    Returns
    -------
    E : (3, 3) array
        ``R2ᵀ [X02 − X01]× R1`` (photo frame), respectively ``S · that · S`` with
        ``S = diag(1, −1, −1)``; computed with the unit base, so its singular values are
        ``(1, 1, 0)``.

    Raises
    ------
    DegenerateGeometryError
        Coincident projection centres (no base).
    """
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    b = np.asarray(X02, dtype=float) - np.asarray(X01, dtype=float)
    nb = np.linalg.norm(b)
    scale = max(np.linalg.norm(X01), np.linalg.norm(X02), 1.0)
    if not nb > 1e-12 * scale:
        raise DegenerateGeometryError("coincident projection centres: the epipolar geometry is undefined")
    E = R2.T @ skew(b / nb) @ R1
    if frame == "photo":
        return E
    if frame in ("normalized", "normalised"):
        return _S @ E @ _S
    raise ValueError(f"frame must be 'normalized' or 'photo', not {frame!r}")


def fundamental_from_orientation(cam1: Camera, R1, X01, cam2: Camera, R2, X02) -> np.ndarray:
    """Fundamental matrix in ideal pixel coordinates from interior + exterior orientation.

    ``x2ᵀ F x1 = 0`` for homogeneous *ideal* pixels ``x = (u, v, 1)`` of homologous points
    (seed 1584-1592).  Measured pixels must first be freed of lens distortion with
    :meth:`Camera.undistort_pixels` (which also removes ``b1``/``b2``).

    ``F = K2⁻ᵀ E K1⁻¹`` with ``E`` from :func:`essential_from_orientation` (normalised frame)
    and ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]``.

    Returns
    -------
    F : (3, 3) array, rank 2, unit Frobenius norm, largest-magnitude entry positive.
    """
    E = essential_from_orientation(R1, X01, R2, X02)
    return _unit_frobenius(_ideal_K_inv(cam2).T @ E @ _ideal_K_inv(cam1))


# ------------------------------------------------------------------ distances
def sampson_distances(F, uv1, uv2) -> np.ndarray:
    """Signed Sampson distances (px) of correspondences to the epipolar geometry ``F``.

    ``r = x2ᵀ F x1 / sqrt((F x1)₁² + (F x1)₂² + (Fᵀ x2)₁² + (Fᵀ x2)₂²)``: the first-order
    approximation of the distance of ``(u1, v1, u2, v2)`` to the nearest exactly-matching
    correspondence (Hartley & Zisserman eq. 11.9); ``r²`` is the Sampson error.
    """
    F = np.asarray(F, dtype=float)
    x1, x2 = _homog(uv1), _homog(uv2)
    if len(x1) != len(x2):
        raise ValueError("uv1 and uv2 must have the same number of points")
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    num = np.einsum("ij,ij->i", x2, Fx1)
    den = np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den


def epipolar_distances(F, uv1, uv2) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances (px) of ``uv2`` from the lines ``F x1`` and of ``uv1`` from ``Fᵀ x2``.

    Returns
    -------
    d2, d1 : (N,) arrays (distance in image 2, distance in image 1).
    """
    l2 = epipolar_lines(F, uv1, which=1)
    l1 = epipolar_lines(F, uv2, which=2)
    return np.einsum("ij,ij->i", _homog(uv2), l2), np.einsum("ij,ij->i", _homog(uv1), l1)


def epipolar_lines(F, uv, which: int = 1) -> np.ndarray:
    """Epipolar lines ``a u + b v + c = 0`` with ``a² + b² = 1``.

    Parameters
    ----------
    F : (3, 3) fundamental matrix (``x2ᵀ F x1 = 0``).
    uv : (N, 2) ideal pixel coordinates of points in image ``which``.
    which : {1, 2}
        The image the *points* are in (as ``cv2.computeCorrespondEpilines``): ``1`` returns
        the lines ``F x1`` in image 2, ``2`` the lines ``Fᵀ x2`` in image 1 (seed 1584-1592).

    Returns
    -------
    (N, 3) lines ``(a, b, c)``; ``a u + b v + c`` is then the signed distance in px.
    """
    F = np.asarray(F, dtype=float)
    x = _homog(uv)
    if which == 1:
        L = x @ F.T
    elif which == 2:
        L = x @ F
    else:
        raise ValueError("which must be 1 or 2")
    n = np.hypot(L[:, 0], L[:, 1])
    if np.any(n == 0):
        raise DegenerateGeometryError("point at the epipole: its epipolar line is undefined")
    return L / n[:, None]


def epipoles(F) -> tuple[np.ndarray, np.ndarray]:
    """Epipoles ``e1`` (``F e1 = 0``, in image 1) and ``e2`` (``Fᵀ e2 = 0``, in image 2).

    The epipole is the image of the other projection centre (seed 1577, "jádro" K₁).

    Returns
    -------
    e1, e2 : (3,) homogeneous pixel vectors, scaled to ``w = 1`` when finite; a (near)
    point at infinity (normal case: epipolar lines parallel) is returned as a unit vector
    with ``w ≈ 0``.
    """
    U, _, Vt = np.linalg.svd(np.asarray(F, dtype=float))

    def fix(e):
        e = e / np.linalg.norm(e)
        return e / e[2] if abs(e[2]) > 1e-12 * np.hypot(e[0], e[1]) else e

    return fix(Vt[-1]), fix(U[:, -1])


# ---------------------------------------------------------------- from points
def _hartley(uv) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation: centroid to the origin, mean distance √2. Returns (T, x_norm)."""
    c = uv.mean(axis=0)
    d = np.mean(np.linalg.norm(uv - c, axis=1))
    if not d > 0:
        raise DegenerateGeometryError("all image points coincide")
    s = np.sqrt(2.0) / d
    T = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    return T, _homog(uv) @ T.T


def _design(x1, x2) -> np.ndarray:
    """Rows ``kron(x2, x1)`` so that ``A · vec(F) = x2ᵀ F x1`` (row-major vec)."""
    return (x2[..., :, None] * x1[..., None, :]).reshape(*x1.shape[:-1], 9)


def _rank2(F) -> np.ndarray:
    U, s, Vt = np.linalg.svd(F)
    s[..., 2] = 0.0
    return (U * s[..., None, :]) @ Vt


def _check_pairs(uv1, uv2, nmin):
    uv1 = np.atleast_2d(np.asarray(uv1, dtype=float))
    uv2 = np.atleast_2d(np.asarray(uv2, dtype=float))
    if uv1.shape != uv2.shape or uv1.ndim != 2 or uv1.shape[1] != 2:
        raise ValueError(f"uv1 and uv2 must both be (N, 2), got {uv1.shape} and {uv2.shape}")
    guards.check_finite(uv1, "image 1 point", None, guards.MAX_COORD)
    guards.check_finite(uv2, "image 2 point", None, guards.MAX_COORD)
    if len(uv1) < nmin:
        raise TooFewPointsError(f"{len(uv1)} correspondences; the 8-point algorithm needs at least {nmin}")
    return uv1, uv2


_RANK_TOL = 1e-9


def _eight_point_normalised(x1n, x2n, check=True):
    """Linear 8-point solution in Hartley-normalised coordinates, rank 2 enforced."""
    A = _design(x1n, x2n)
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    sv = np.zeros(9)
    sv[:len(s)] = s
    cond = sv[7] / sv[0]
    if check and cond < _RANK_TOL:
        raise DegenerateGeometryError(
            "the 8-point design matrix has a null space of dimension ≥ 2 "
            f"(σ8/σ1 = {cond:.1e}): planar scene, pure rotation, collinear or repeated points")
    return _rank2(Vt[-1].reshape(3, 3)), cond


def _F_from_params(p, U0, V0):
    U = U0 @ matrix_from_rotvec(p[0:3])
    V = V0 @ matrix_from_rotvec(p[3:6])
    return U @ np.diag([1.0, p[6], 0.0]) @ V.T


def _refine_sampson(Fn, T1, T2, uv1, uv2):
    """Minimise Σ r_i² (Sampson distances in px) over rank-2 F = U diag(1, s, 0) Vᵀ (7 dof)."""
    U0, s, Vt0 = np.linalg.svd(Fn)
    if np.linalg.det(U0) < 0:
        U0 = -U0
    V0 = Vt0.T
    if np.linalg.det(V0) < 0:
        V0 = -V0
    p0 = np.array([0, 0, 0, 0, 0, 0, s[1] / s[0]])

    def fun(p):
        return sampson_distances(T2.T @ _F_from_params(p, U0, V0) @ T1, uv1, uv2)

    r0 = fun(p0)
    res = optimize.least_squares(fun, p0, method="lm", x_scale=1.0, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                 max_nfev=2000)
    F_ref = _F_from_params(res.x, U0, V0)
    if np.sum(res.fun ** 2) > np.sum(r0 ** 2):  # never make it worse
        return Fn, False, 0
    return F_ref, bool(res.success), int(res.nfev)


def _ransac(x1n, x2n, T1, T2, uv1, uv2, threshold, confidence, max_iter, rng):
    n = len(x1n)
    best_mask, best_count = None, -1
    needed, it = max_iter, 0
    batch = int(max(1, min(128, 2_000_000 // n)))
    x1, x2 = _homog(uv1), _homog(uv2)
    while it < min(needed, max_iter):
        k = min(batch, max_iter - it)
        idx = np.array([rng.choice(n, 8, replace=False) for _ in range(k)])
        A = _design(x1n[idx], x2n[idx])  # (k, 8, 9)
        _, s, Vt = np.linalg.svd(A, full_matrices=True)
        ok = s[:, 7] / s[:, 0] > _RANK_TOL
        Fs = _rank2(Vt[:, -1].reshape(k, 3, 3))
        Fp = np.einsum("ji,kjl,lm->kim", T2, Fs, T1)  # T2ᵀ F T1
        Fx1 = np.einsum("kij,nj->kni", Fp, x1)
        Ftx2 = np.einsum("kji,nj->kni", Fp, x2)
        num = np.einsum("nj,knj->kn", x2, Fx1)
        den = np.sqrt(Fx1[..., 0] ** 2 + Fx1[..., 1] ** 2 + Ftx2[..., 0] ** 2 + Ftx2[..., 1] ** 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            inl = np.abs(num / den) < threshold
        inl &= ok[:, None]
        counts = inl.sum(axis=1)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best_count, best_mask = int(counts[j]), inl[j].copy()
            w = best_count / n
            if w >= 1.0:
                needed = 0
            elif w > 0:
                needed = int(np.ceil(np.log(1 - confidence) / np.log(max(1e-300, 1 - w ** 8))))
        it += k
    return best_mask, it


def fundamental_from_points(uv1, uv2, method: str = "8point", refine: bool = True,
                            robust: bool = False, threshold: float = 1.0, confidence: float = 0.999,
                            max_iter: int = 5000, seed: int = 0):
    """Fundamental matrix from ≥ 8 correspondences (``x2ᵀ F x1 = 0``, seed 1584-1592).

    1. Hartley normalisation of each image (centroid → origin, mean distance √2).
    2. Linear 8-point solution (``A vec F = 0`` by SVD) and rank-2 enforcement (smallest
       singular value set to zero), de-normalised ``F = T2ᵀ F̂ T1``.
    3. ``refine=True``: non-linear least squares of the **Sampson distances** (first-order
       geometric error, in px) over a minimal rank-2 parametrisation
       ``F̂ = U diag(1, s, 0) Vᵀ`` (U, V updated by rotation vectors: 7 dof), Levenberg-
       Marquardt (``scipy.optimize.least_squares``).  Not the gold-standard reprojection error;
       to first order the two coincide.
    4. ``robust=True``: RANSAC with 8-point minimal samples and the Sampson distance
       ``< threshold`` px before steps 2-3, which are then run on the inliers only.

    Parameters
    ----------
    uv1, uv2 : (N, 2) arrays
        Homologous points in *ideal* (undistorted) pixels, see :meth:`Camera.undistort_pixels`.
    method : {"8point"}
    refine : bool
    robust : bool
    threshold : float
        RANSAC inlier threshold on ``|Sampson distance|`` in px.
    confidence, max_iter, seed : RANSAC stopping criterion and random seed (deterministic).

    Returns
    -------
    F : (3, 3) array, rank 2, unit Frobenius norm.
    info : dict
        ``residuals`` (N,) signed Sampson distances (px) of all points; ``rms`` (px, over the
        inliers); ``inliers`` (N,) bool; ``n_inliers``; ``rank_condition`` σ8/σ1 of the
        normalised design matrix (→ 0 for degenerate configurations); ``refined``,
        ``nfev``, ``ransac_iterations``.

    Raises
    ------
    TooFewPointsError
        Fewer than 8 correspondences (or fewer than 8 RANSAC inliers).
    DegenerateGeometryError
        Coincident or collinear points, or a design matrix with a ≥ 2-dimensional null space
        (all points on a plane seen from two centres, pure rotation, …): F is not unique.
    """
    if method != "8point":
        raise ValueError(f"unknown method {method!r} (only '8point')")
    uv1, uv2 = _check_pairs(uv1, uv2, 8)
    n = len(uv1)
    inliers = np.ones(n, dtype=bool)
    it = 0
    if robust:
        T1a, x1a = _hartley(uv1)
        T2a, x2a = _hartley(uv2)
        inliers, it = _ransac(x1a, x2a, T1a, T2a, uv1, uv2, threshold, confidence, max_iter,
                              np.random.default_rng(seed))
        if inliers is None or inliers.sum() < 8:
            raise TooFewPointsError("RANSAC found fewer than 8 inliers")
    for _ in range(10 if robust else 1):
        a, b = uv1[inliers], uv2[inliers]
        T1, x1n = _hartley(a)
        T2, x2n = _hartley(b)
        Fn, cond = _eight_point_normalised(x1n, x2n)
        refined, nfev = False, 0
        if refine and len(a) > 8:
            Fn, refined, nfev = _refine_sampson(Fn, T1, T2, a, b)
        F = _unit_frobenius(T2.T @ Fn @ T1)
        r = sampson_distances(F, uv1, uv2)
        if not robust:
            break
        # local optimisation: re-select the inliers with the fitted F until the set is stable
        new = np.abs(r) < threshold
        if np.array_equal(new, inliers) or new.sum() < 8:
            break
        inliers = new
    info = {
        "residuals": r,
        "rms": float(np.sqrt(np.mean(r[inliers] ** 2))),
        "inliers": inliers,
        "n_inliers": int(inliers.sum()),
        "rank_condition": float(cond),
        "refined": refined,
        "nfev": nfev,
        "ransac_iterations": it,
        "error": "sampson",
    }
    return F, info


def _E_from_params(p, R0, t0, e1, e2):
    R = matrix_from_rotvec(p[0:3]) @ R0
    t = matrix_from_rotvec(p[3] * e1 + p[4] * e2) @ t0
    return skew(t) @ R


def essential_from_points(uv1, uv2, cam1: Camera, cam2: Camera, refine: bool = True):
    """Essential matrix (normalised frame, ``n2ᵀ E n1 = 0``) from ≥ 8 measured correspondences.

    The measured pixels are converted to normalised coordinates through the full camera
    model (:meth:`Camera.pixel_to_normalized`, distortion removed), then a Hartley-normalised
    8-point solution is projected onto the essential manifold (singular values ``(1, 1, 0)``)
    and, with ``refine=True``, the Sampson distances in ideal pixels are minimised over
    ``E = [t]× R`` (5 dof: rotation vector + two angles of the unit base).

    Returns
    -------
    E : (3, 3) array with singular values (1, 1, 0) — compare with
        :func:`essential_from_orientation` (``frame="normalized"``) up to sign.
    info : dict with ``residuals`` (Sampson distances, ideal px), ``rms``, ``rank_condition``.
    """
    uv1, uv2 = _check_pairs(uv1, uv2, 8)
    n1 = cam1.pixel_to_normalized(uv1)
    n2 = cam2.pixel_to_normalized(uv2)
    T1, x1n = _hartley(n1)
    T2, x2n = _hartley(n2)
    Fn, cond = _eight_point_normalised(x1n, x2n)
    E = T2.T @ Fn @ T1
    U, _, Vt = np.linalg.svd(E)
    E = U @ np.diag([1.0, 1.0, 0.0]) @ Vt
    K1i, K2i = _ideal_K_inv(cam1), _ideal_K_inv(cam2)
    p1 = _homog(n1) @ _ideal_K(cam1).T
    p2 = _homog(n2) @ _ideal_K(cam2).T
    p1, p2 = p1[:, :2], p2[:, :2]
    if refine and len(uv1) > 8:
        # decompose E = [t]x R (either of the four solutions parametrises the same E)
        U, _, Vt = np.linalg.svd(E)
        if np.linalg.det(U) < 0:
            U = -U
        if np.linalg.det(Vt) < 0:
            Vt = -Vt
        W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        R0 = U @ W @ Vt
        t0 = U[:, 2]
        if np.linalg.norm(skew(t0) @ R0 - E) > np.linalg.norm(skew(t0) @ R0 + E):
            t0 = -t0
        e1 = np.cross(t0, [1.0, 0, 0] if abs(t0[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(t0, e1)

        def fun(p):
            return sampson_distances(K2i.T @ _E_from_params(p, R0, t0, e1, e2) @ K1i, p1, p2)

        p0 = np.zeros(5)
        res = optimize.least_squares(fun, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
        if np.sum(res.fun ** 2) <= np.sum(fun(p0) ** 2):
            E = _E_from_params(res.x, R0, t0, e1, e2)
    E = E / (np.linalg.norm(E) / np.sqrt(2.0))
    k = np.argmax(np.abs(E))
    E = E if E.flat[k] >= 0 else -E
    r = sampson_distances(K2i.T @ E @ K1i, p1, p2)
    return E, {"residuals": r, "rms": float(np.sqrt(np.mean(r ** 2))), "rank_condition": float(cond)}


# ----------------------------------------------------------------- normal case
@dataclass
class Rectification:
    """Normal-case (epipolar) image pair (seed 1594-1602).

    Both virtual cameras keep their projection centres ``X01``, ``X02`` and share the
    orientation ``R`` (``world_from_photo``, x axis along the base ``X02 − X01``) and the
    distortion-free interior orientation ``f, cx, cy`` and frame ``width × height``.
    Homologous points then have the same rectified row ``v`` and the disparity
    ``d = u1 − u2 = f·B / D`` (B the base length, D the depth along the common viewing axis
    −z) is positive for points in front of the cameras.

    ``H1``, ``H2`` map *ideal* (undistorted) pixels of image 1/2 to rectified pixels:
    ``H_i = A_n⁻¹ Rᵀ R_i A_i`` with ``A (u, v, 1)ᵀ = (u − cx, cy − v, −f)ᵀ`` (pixel → photo
    vector) — the seed's collinear relation between tilted and normal photo (lines 1596-1600).
    """

    R: np.ndarray
    f: float
    cx: float
    cy: float
    width: int
    height: int
    cam1: Camera
    R1: np.ndarray
    X01: np.ndarray
    cam2: Camera
    R2: np.ndarray
    X02: np.ndarray
    H1: np.ndarray = field(repr=False)
    H2: np.ndarray = field(repr=False)

    @property
    def baseline(self) -> float:
        """Base length ``|X02 − X01|`` in object units."""
        return float(np.linalg.norm(self.X02 - self.X01))

    @property
    def camera(self) -> Camera:
        """The common distortion-free virtual camera of both rectified images."""
        return Camera(id="normal_case", width=self.width, height=self.height, f=self.f, cx=self.cx, cy=self.cy)

    def depth_from_disparity(self, d) -> np.ndarray:
        """Depth along the common viewing direction, ``D = f B / d``."""
        return self.f * self.baseline / np.asarray(d, dtype=float)

    def fundamental(self) -> np.ndarray:
        """F of the rectified pair in rectified pixels: ``v2 − v1 = 0``."""
        return np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]) / np.sqrt(2.0)

    def _pick(self, which):
        if which == 1:
            return self.cam1, self.R1, self.X01, self.H1
        if which == 2:
            return self.cam2, self.R2, self.X02, self.H2
        raise ValueError("which must be 1 or 2")


def normal_case_rectification(cam1: Camera, R1, X01, cam2: Camera, R2, X02, f: float | None = None,
                              size: tuple[int, int] | None = None, cx: float | None = None,
                              cy: float | None = None) -> Rectification:
    """Transformation of two oriented photos to the normal case (seed 1594-1602).

    The common orientation ``R = [x | y | z]`` (columns in object space):

    * ``x = b / |b|``, ``b = X02 − X01`` (image rows parallel to the base);
    * ``z`` is the mean of the two photo z axes (``R1[:, 2] + R2[:, 2]``, i.e. the mean viewing
      direction is −z) made orthogonal to x; ``y = z × x`` (y up as in every photo frame).

    Both virtual cameras get the same ``f`` (default: mean of ``cam1.f`` and ``cam2.f``), frame
    ``size = (width, height)`` (default: the larger of the two frames) and principal point
    (default: such that the mean of the two rectified image centres falls on the centre of
    the output frame).

    Raises
    ------
    DegenerateGeometryError
        No base, or a base (nearly) along the viewing direction (forward motion: the epipoles
        are inside the images and no normal case exists).
    """
    R1, R2 = np.asarray(R1, dtype=float), np.asarray(R2, dtype=float)
    X01, X02 = np.asarray(X01, dtype=float), np.asarray(X02, dtype=float)
    b = X02 - X01
    nb = np.linalg.norm(b)
    if not nb > 1e-12 * max(np.linalg.norm(X01), 1.0):
        raise DegenerateGeometryError("coincident projection centres: no normal case")
    x = b / nb
    z0 = R1[:, 2] + R2[:, 2]
    z0 /= np.linalg.norm(z0)
    z = z0 - x * (x @ z0)
    nz = np.linalg.norm(z)
    if nz < np.sin(np.radians(10.0)):
        raise DegenerateGeometryError(
            f"base within {np.degrees(np.arcsin(min(nz, 1.0))):.1f}° of the viewing direction: "
            "the epipoles lie in the images, no normal case")
    z /= nz
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    fn = float(f) if f is not None else 0.5 * (cam1.f + cam2.f)
    if size is None:
        size = (max(cam1.width, cam2.width), max(cam1.height, cam2.height))
    W, H = int(size[0]), int(size[1])

    # rectified photo coordinates of the two image centres (undistorted)
    cent = []
    for cam, Ri in ((cam1, R1), (cam2, R2)):
        p = np.array([cam.width / 2.0 - cam.cx, cam.cy - cam.height / 2.0, -cam.f])
        q = R.T @ Ri @ p
        if q[2] >= 0:
            raise DegenerateGeometryError("an image centre ray points away from the common viewing direction")
        cent.append([-fn * q[0] / q[2], -fn * q[1] / q[2]])
    xm, ym = np.mean(cent, axis=0)
    cxn = float(cx) if cx is not None else W / 2.0 - xm
    cyn = float(cy) if cy is not None else H / 2.0 + ym
    An_inv = np.linalg.inv(_photo_from_pixel_matrix(fn, cxn, cyn))
    Hs = [An_inv @ R.T @ Ri @ _photo_from_pixel_matrix(cam.f, cam.cx, cam.cy)
          for cam, Ri in ((cam1, R1), (cam2, R2))]
    return Rectification(R=R, f=fn, cx=cxn, cy=cyn, width=W, height=H, cam1=cam1, R1=R1, X01=X01,
                         cam2=cam2, R2=R2, X02=X02, H1=Hs[0], H2=Hs[1])


def rectify_points(rect: Rectification, uv, which: int = 1, distorted: bool = True) -> np.ndarray:
    """Pixel coordinates of image ``which`` → rectified (normal-case) pixels ``(N, 2)``.

    ``distorted=True``: ``uv`` are measured pixels, undistorted through the camera model
    (:meth:`Camera.undistort_pixels`) before the homography; ``False``: ideal pixels.
    Points whose ray points backwards in the normal-case frame are returned as NaN.
    """
    cam, _, _, H = rect._pick(which)
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    ideal = cam.undistort_pixels(uv) if distorted else uv
    out, w = _apply_h(H, ideal)
    # the homogeneous w of H·x is −q_z / f_n (q: ray in the normal-case photo frame): w > 0 ⇔ in front
    out[~(w > 0)] = np.nan
    return out


def unrectify_points(rect: Rectification, uv_rect, which: int = 1, distorted: bool = True) -> np.ndarray:
    """Rectified pixels → pixels of the original image ``which`` (measured if ``distorted``)."""
    cam, _, _, H = rect._pick(which)
    ideal, w = _apply_h(np.linalg.inv(H), uv_rect)
    ideal[~(w > 0)] = np.nan
    return cam.photo_to_pixel_distorted(cam.pixel_to_photo(ideal)) if distorted else ideal


def _keys_kernel(t, a=-0.5):
    t = np.abs(t)
    return np.where(t <= 1, (a + 2) * t ** 3 - (a + 3) * t ** 2 + 1,
                    np.where(t < 2, a * t ** 3 - 5 * a * t ** 2 + 8 * a * t - 4 * a, 0.0))


def _cubic_convolution(img, r, c):
    """Keys (a = −0.5) bicubic convolution on a 4×4 neighbourhood, edge replication."""
    H, W = img.shape
    r0 = np.floor(r).astype(np.int64)
    c0 = np.floor(c).astype(np.int64)
    tr, tc = r - r0, c - c0
    out = np.zeros(r.shape)
    for i in range(-1, 3):
        wr = _keys_kernel(tr - i)
        ri = np.clip(r0 + i, 0, H - 1)
        for j in range(-1, 3):
            wc = _keys_kernel(tc - j)
            out += wr * wc * img[ri, np.clip(c0 + j, 0, W - 1)]
    return out


class NormalCaseResampling(StrEnum):
    """Resampling of :func:`resample_normal_case`."""

    NEAREST = "nearest"                       #: nearest neighbour (``map_coordinates`` order 0)
    BILINEAR = "bilinear"                     #: bilinear (order 1)
    BICUBIC = "bicubic"                       #: interpolating cubic B-spline (order 3, with prefilter)
    CUBIC_CONVOLUTION = "cubic_convolution"   #: the seed's 16-pixel cubic convolution (Keys, a = −0.5)


_ORDERS = {NormalCaseResampling.NEAREST: 0, NormalCaseResampling.BILINEAR: 1, NormalCaseResampling.BICUBIC: 3}


def resample_normal_case(image, rect: Rectification, which: int = 1, method: str = "bilinear",
                         out_shape: tuple[int, int] | None = None, fill: float = np.nan) -> np.ndarray:
    """Resample image ``which`` into the normal case (indirect method, seed 1225-1232, 1236-1297; 1598).

    For every output pixel centre ``(j + 0.5, i + 0.5)`` the rectified pixel is mapped back
    with ``H⁻¹`` to an ideal pixel of the original image, distorted through the camera model
    (:meth:`Camera.photo_to_pixel_distorted`) to the measured pixel ``(u, v)``, and the
    image is sampled at array position ``(row, col) = (v − 0.5, u − 0.5)`` (pixel centres at
    +0.5, docs/conventions.md).

    Parameters
    ----------
    image : (H, W) or (H, W, C) array
        The original (distorted) photo; ``image[row, col]`` is the pixel centred at
        ``(col + 0.5, row + 0.5)``.
    rect : Rectification
    which : {1, 2}
    method : NormalCaseResampling or its name
        ``scipy.ndimage.map_coordinates`` with ``order`` 0 / 1 / 3 (order 3 is the
        interpolating cubic B-spline, with prefilter), or the seed's 16-pixel cubic
        convolution (Keys kernel, a = −0.5) implemented here.  An unknown name raises
        ``InputError("<epipolar options>", None, "method", …)`` (a ValueError).
    out_shape : (rows, cols), optional
        Defaults to ``(rect.height, rect.width)``.
    fill : float
        Value of output pixels whose source lies outside the original frame (or behind it).

    Returns
    -------
    float64 array of shape ``out_shape`` (+ ``(C,)``).
    """
    method = enum_option(NormalCaseResampling, method, "epipolar options", "method")
    cam, _, _, _ = rect._pick(which)
    img = np.asarray(image, dtype=float)
    if img.ndim not in (2, 3):
        raise ValueError("image must be (H, W) or (H, W, C)")
    rows, cols = out_shape if out_shape is not None else (rect.height, rect.width)
    vv, uu = np.mgrid[0:rows, 0:cols]
    uv_rect = np.column_stack([uu.ravel() + 0.5, vv.ravel() + 0.5])
    src = unrectify_points(rect, uv_rect, which, distorted=True)
    Hs, Ws = img.shape[:2]
    valid = np.isfinite(src).all(axis=1)
    valid &= (src[:, 0] >= 0) & (src[:, 0] <= Ws) & (src[:, 1] >= 0) & (src[:, 1] <= Hs)
    r = np.where(valid, src[:, 1] - 0.5, 0.0)
    c = np.where(valid, src[:, 0] - 0.5, 0.0)
    chans = [img] if img.ndim == 2 else [img[..., k] for k in range(img.shape[2])]
    outs = []
    for ch in chans:
        if method == "cubic_convolution":
            val = _cubic_convolution(ch, r, c)
        else:
            val = ndimage.map_coordinates(ch, [r, c], order=_ORDERS[method], mode="nearest")
        outs.append(np.where(valid, val, fill).reshape(rows, cols))
    return outs[0] if img.ndim == 2 else np.stack(outs, axis=-1)


# ------------------------------------------------------------- search interval
@dataclass
class SearchInterval:
    """Search segment on the epipolar line for a height range (seed 1612-1622).

    Attributes
    ----------
    X_min, X_max : (N, 3) object points of the image-1 ray at ``Z_min`` and ``Z_max``.
    uv2_min, uv2_max : (N, 2) their images in photo 2 (measured pixels if ``distorted``) —
        the end points U, L of the search segment s.
    length_px : (N,) distance between the end points in image 2.
    uv1_rect : (N, 2) rectified position of the image-1 point.
    disparity_min, disparity_max : (N,) disparity range ``u1' − u2'`` in the normal case
        (rectified pixels, ``disparity_min ≤ disparity_max``).
    """

    X_min: np.ndarray
    X_max: np.ndarray
    uv2_min: np.ndarray
    uv2_max: np.ndarray
    length_px: np.ndarray
    uv1_rect: np.ndarray
    disparity_min: np.ndarray
    disparity_max: np.ndarray


def _ray_plane(X0, d, Z):
    with np.errstate(divide="ignore", invalid="ignore"):
        m = (Z - X0[2]) / d[:, 2]
    if np.any(~np.isfinite(m)) or np.any(np.abs(d[:, 2]) < 1e-12):
        raise DegenerateGeometryError("image ray parallel to the height plane")
    if np.any(m <= 0):
        raise DegenerateGeometryError(f"{int(np.sum(m <= 0))} ray(s) meet the height plane behind the camera")
    return X0 + m[:, None] * d


def search_interval(geometry, uv1, Z_min, Z_max, distorted: bool = True) -> SearchInterval:
    """Segment on the epipolar line in image 2 for a point of image 1 with ``Z ∈ [Z_min, Z_max]``.

    Seed 1612-1622: the homologous point lies on the ray O'P'; with the expected height
    ``Z`` and its uncertainty ``Δz`` (pass ``Z_min = Z − Δz``, ``Z_max = Z + Δz``) the ray is
    intersected with the planes ``Z_min`` and ``Z_max`` (object points U, L) which are
    projected into image 2: the search interval ``s``.  In the normal case the same interval
    is the disparity range ``[d_min, d_max]`` on row ``v1'``.

    Parameters
    ----------
    geometry : Rectification or tuple ``(cam1, R1, X01, cam2, R2, X02)``
        With a tuple a default :func:`normal_case_rectification` is built for the disparities.
    uv1 : (N, 2) pixel coordinates in image 1 (measured if ``distorted``, else ideal).
    Z_min, Z_max : float or (N,) arrays.
    distorted : bool
        Whether ``uv1`` and the returned ``uv2_*`` are measured (distorted) pixels.  With lens
        distortion the image of the object segment is slightly curved; ``length_px`` is the
        chord between the exact end points.

    Raises
    ------
    DegenerateGeometryError
        Ray parallel to the height planes, a plane behind camera 1, or an end point behind
        camera 2.
    """
    rect = geometry if isinstance(geometry, Rectification) else normal_case_rectification(*geometry)
    cam1, R1, X01 = rect.cam1, rect.R1, rect.X01
    cam2, R2, X02 = rect.cam2, rect.R2, rect.X02
    uv1 = np.atleast_2d(np.asarray(uv1, dtype=float))
    xy1 = cam1.pixel_to_photo_corrected(uv1) if distorted else cam1.pixel_to_photo(uv1)
    d = np.column_stack([xy1, np.full(len(xy1), -cam1.f)]) @ R1.T
    n = len(uv1)
    Zlo = np.broadcast_to(np.asarray(Z_min, dtype=float), (n,))
    Zhi = np.broadcast_to(np.asarray(Z_max, dtype=float), (n,))
    P_lo = _ray_plane(X01, d, Zlo)
    P_hi = _ray_plane(X01, d, Zhi)
    out2 = []
    for P in (P_lo, P_hi):
        q = (P - X02) @ R2
        if np.any(q[:, 2] >= 0):
            raise DegenerateGeometryError("an end point of the search interval lies behind camera 2")
        xy2 = np.column_stack([-cam2.f * q[:, 0] / q[:, 2], -cam2.f * q[:, 1] / q[:, 2]])
        out2.append(cam2.photo_to_pixel_distorted(xy2) if distorted else cam2.photo_to_pixel(xy2))
    u1r = rectify_points(rect, uv1, 1, distorted=distorted)
    disp = []
    for P in (P_lo, P_hi):
        q = (P - X02) @ rect.R
        u2r = rect.cx - rect.f * q[:, 0] / q[:, 2]
        disp.append(u1r[:, 0] - u2r)
    return SearchInterval(X_min=P_lo, X_max=P_hi, uv2_min=out2[0], uv2_max=out2[1],
                          length_px=np.linalg.norm(out2[1] - out2[0], axis=1), uv1_rect=u1r,
                          disparity_min=np.minimum(*disp), disparity_max=np.maximum(*disp))
