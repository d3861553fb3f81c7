"""Direct linear transformation (DLT), its decomposition, and DLT camera calibration.

Seed lines 621-671.  With photo coordinates (x', y') (x right, y up)::

    x' = (a1 X + a2 Y + a3 Z + a4) / (c1 X + c2 Y + c3 Z + 1)
    y' = (b1 X + b2 Y + b3 Z + b4) / (c1 X + c2 Y + c3 Z + 1)

eleven parameters = the nine of interior + exterior orientation plus the two "extra"
parameters of the extended projective model (seed 636-641): a scale difference of the axes
``m`` and their non-orthogonality ``λ``::

    x' = x'0 − f · iᵀ(X − X0)/kᵀ(X − X0)
    y' = y'0 − λ f · iᵀ(X − X0)/kᵀ(X − X0) − m f · jᵀ(X − X0)/kᵀ(X − X0)

with ``i, j, k`` the columns of ``R = world_from_photo``.  The decomposition (seed 643-655)::

    x'0 = aᵀc / cᵀc      y'0 = bᵀc / cᵀc      f² = aᵀa / cᵀc − x'0²
    λ = ((aᵀb)(cᵀc) − (aᵀc)(bᵀc)) / ((aᵀa)(cᵀc) − (aᵀc)²)
    m = −det[a b c] / (p³ f²),  p = √(cᵀc)      X0 = [a b c]ᵀ⁻¹ (−a4, −b4, −1)ᵀ

and ``R`` from ``[aᵀ; bᵀ; cᵀ] = (kᵀX0)⁻¹ K' Rᵀ`` with ``K' = [[f, 0, −x'0], [λf, mf, −y'0], [0, 0, −1]]``.

The control must not be coplanar (seed 664-667): :class:`CoplanarControlError`.

The linear solution is computed with Hartley normalisation and then refined by
Gauss-Newton on the true image residuals, so residuals and σ0 are those of the model.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import CoplanarControlError, TooFewPointsError, DegenerateGeometryError
from ..geometry import guards
from ..geometry.rotation import opk_from_matrix, orthonormalize

__all__ = ["DLTResult", "dlt", "dlt_project", "decompose_dlt", "DLTDecomposition",
           "check_not_coplanar", "dlt_calibrate", "DLTCalibration"]

#: relative flatness (smallest / largest singular value of the centred control) under which
#: the control is treated as coplanar for the DLT.
COPLANAR_TOL = 1e-3


def check_not_coplanar(XYZ, tol: float = COPLANAR_TOL) -> float:
    """Raise :class:`CoplanarControlError` when control points are (nearly) coplanar.

    Returns the flatness ratio ``s3 / s1`` of the centred coordinates.
    """
    XYZ = np.asarray(XYZ, dtype=float)
    s = np.linalg.svd(XYZ - XYZ.mean(axis=0), compute_uv=False)
    if s[0] <= 0:
        raise CoplanarControlError("all control points coincide")
    ratio = float(s[2] / s[0])
    if ratio < tol:
        raise CoplanarControlError(
            f"control points are coplanar or nearly so (flatness {ratio:.2e} < {tol:.0e}); "
            "the DLT needs ≥ 6 well-distributed non-coplanar points (seed 664-667)")
    return ratio


def dlt_project(L, XYZ) -> np.ndarray:
    """Apply 11 DLT parameters ``L = (a1..a4, b1..b4, c1..c3)`` to ``(N, 3)`` points → ``(N, 2)``."""
    L = np.asarray(L, dtype=float)
    X = np.atleast_2d(np.asarray(XYZ, dtype=float))
    den = X @ L[8:11] + 1.0
    return np.column_stack([(X @ L[0:3] + L[3]) / den, (X @ L[4:7] + L[7]) / den])


@dataclass
class DLTDecomposition:
    """Physical parameters recovered from the 11 DLT coefficients (seed 643-655)."""

    x0: float
    y0: float
    f: float
    lam: float  # non-orthogonality λ
    m: float  # scale difference of the axes
    X0: np.ndarray
    R: np.ndarray  # orthonormalised world_from_photo
    opk: np.ndarray  # (ω, φ, κ) radians
    orthogonality_defect: float  # ‖R_raw − R‖ before orthonormalisation

    def to_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "f": self.f, "lambda": self.lam, "m": self.m,
                "X0": [float(v) for v in self.X0], "omega_deg": float(np.degrees(self.opk[0])),
                "phi_deg": float(np.degrees(self.opk[1])), "kappa_deg": float(np.degrees(self.opk[2])),
                "orthogonality_defect": self.orthogonality_defect}


def decompose_dlt(L, origin_shift=None) -> DLTDecomposition:
    """Recover x'0, y'0, f, λ, m, X0 and R from the DLT coefficients (seed 643-655).

    The seed's formulas assume ``kᵀX0 > 0``, i.e. the object-coordinate origin lies in front
    of the camera; :func:`dlt` therefore decomposes the coefficients computed for coordinates
    centred on the control and passes the centroid as ``origin_shift`` (added to X0).
    """
    L = guards.check_finite(np.asarray(L, dtype=float).reshape(1, 11), "DLT coefficients", ["L"])[0]
    a, b, c = L[0:3], L[4:7], L[8:11]
    a4, b4 = L[3], L[7]
    cc = c @ c
    if not cc > 0:
        raise DegenerateGeometryError("DLT c-vector is zero: affine camera, cannot decompose")
    x0 = a @ c / cc
    y0 = b @ c / cc
    f2 = a @ a / cc - x0 ** 2
    if not f2 > 0:
        raise DegenerateGeometryError("DLT gives f² ≤ 0: the solution is not a central projection")
    f = float(np.sqrt(f2))
    den = (a @ a) * cc - (a @ c) ** 2
    lam = ((a @ b) * cc - (a @ c) * (b @ c)) / den
    p = np.sqrt(cc)
    A = np.vstack([a, b, c])
    m = -np.linalg.det(A) / (p ** 3 * f2)
    sv = np.linalg.svd(A, compute_uv=False)
    if not (np.isfinite(den) and den != 0 and sv[-1] > 1e-12 * sv[0] and np.isfinite(m) and m != 0):
        raise guards.IllConditionedError("DLT: the matrix [a b c] of the coefficients is singular: "
                                         "the projection centre (X0, Y0, Z0) and the rotation are not determined")
    X0 = np.linalg.solve(A, np.array([-a4, -b4, -1.0]))
    Kp = np.array([[f, 0.0, -x0], [lam * f, m * f, -y0], [0.0, 0.0, -1.0]])
    # K'⁻¹ A = Rᵀ/(kᵀX0) with kᵀX0 = +1/p (origin in front of the camera, as the seed assumes)
    R_raw = (np.linalg.solve(Kp, A) / p).T
    guards.check_result("DLT decomposition", X0=X0, R=R_raw, x0=x0, y0=y0, f=f, lam=lam, m=m)
    R = orthonormalize(R_raw)
    X0 = X0 + (np.zeros(3) if origin_shift is None else np.asarray(origin_shift, dtype=float))
    guards.check_result("DLT decomposition", X0=X0, R=R)
    return DLTDecomposition(float(x0), float(y0), f, float(lam), float(m), X0, R,
                            np.array(opk_from_matrix(R)), float(np.linalg.norm(R_raw - R)))


@dataclass
class DLTResult:
    """DLT solution for one image."""

    L: np.ndarray  # (11,)
    std: np.ndarray | None  # (11,) std of L (None when redundancy is 0)
    residuals: np.ndarray  # (N, 2) v = projected − measured, photo units
    sigma0: float | None
    redundancy: int
    decomposition: DLTDecomposition
    flatness: float
    ids: list = field(default_factory=list)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residuals ** 2, axis=1))))

    def project(self, XYZ) -> np.ndarray:
        return dlt_project(self.L, XYZ)

    def to_dict(self) -> dict:
        return {"L": [float(v) for v in self.L],
                "std": None if self.std is None else [float(v) for v in self.std],
                "sigma0": self.sigma0, "redundancy": self.redundancy, "rms": self.rms,
                "flatness": self.flatness, "decomposition": self.decomposition.to_dict(),
                "residuals": [{"id": (self.ids[i] if i < len(self.ids) else str(i)),
                               "vx": float(v[0]), "vy": float(v[1])} for i, v in enumerate(self.residuals)]}


def _normalisation_2d(x):
    c = x.mean(axis=0)
    s = np.sqrt(2) / max(np.mean(np.linalg.norm(x - c, axis=1)), 1e-300)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _normalisation_3d(X):
    c = X.mean(axis=0)
    s = np.sqrt(3) / max(np.mean(np.linalg.norm(X - c, axis=1)), 1e-300)
    T = np.eye(4) * s
    T[3, 3] = 1.0
    T[:3, 3] = -s * c
    return T


def _linear_dlt(xy, XYZ):
    """Homogeneous normalised DLT: P (3×4) with x ~ P X."""
    T2 = _normalisation_2d(xy)
    T3 = _normalisation_3d(XYZ)
    xn = (np.column_stack([xy, np.ones(len(xy))]) @ T2.T)[:, :2]
    Xn = np.column_stack([XYZ, np.ones(len(XYZ))]) @ T3.T
    n = len(xy)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -xn[:, [0]] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -xn[:, [1]] * Xn
    if not np.all(np.isfinite(A)):
        raise guards.IllConditionedError("DLT: the design matrix is not finite (image or control coordinates "
                                         "out of range)")
    _, s, Vt = np.linalg.svd(A)
    if not s[-2] >= 1e-10 * s[0]:
        raise CoplanarControlError("DLT design matrix is rank deficient (coplanar or degenerate control)")
    Pn = Vt[-1].reshape(3, 4)
    P = np.linalg.inv(T2) @ Pn @ T3
    guards.check_result("DLT", P=P)
    return P


def _P_to_L(P):
    if abs(P[2, 3]) < 1e-300:
        raise DegenerateGeometryError("object origin lies in the camera's principal plane; "
                                      "shift the object coordinates")
    with np.errstate(over="ignore", invalid="ignore"):
        P = P / P[2, 3]
    guards.check_result("DLT: object origin near the camera's principal plane", P=P)
    return np.concatenate([P[0], P[1], P[2, :3]])


def _jacobian_L(L, XYZ):
    X = XYZ
    den = X @ L[8:11] + 1.0
    nx = X @ L[0:3] + L[3]
    ny = X @ L[4:7] + L[7]
    n = len(X)
    J = np.zeros((2 * n, 11))
    J[0::2, 0:3] = X / den[:, None]
    J[0::2, 3] = 1.0 / den
    J[0::2, 8:11] = -(nx / den ** 2)[:, None] * X
    J[1::2, 4:7] = X / den[:, None]
    J[1::2, 7] = 1.0 / den
    J[1::2, 8:11] = -(ny / den ** 2)[:, None] * X
    return J


def dlt(xy, XYZ, ids=None, refine: bool = True, coplanar_tol: float = COPLANAR_TOL) -> DLTResult:
    """11-parameter DLT from ≥ 6 non-coplanar control points (seed 621-671).

    Parameters
    ----------
    xy : (N, 2) photo coordinates (x right, y up), any unit; or pixel-derived photo coords.
    XYZ : (N, 3) object coordinates.
    refine : iterate Gauss-Newton on the true (non-linear) image residuals after the linear
        solution (the seed's linear correction equations, line 657-659, minimise an
        algebraic error weighted by the denominator).

    Raises
    ------
    TooFewPointsError, CoplanarControlError
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    XYZ = np.asarray(XYZ, dtype=float).reshape(-1, 3)
    n = len(xy)
    if n < 6:
        raise TooFewPointsError(f"DLT needs at least 6 control points, got {n}")
    guards.check_finite(xy, "image point", ids, guards.MAX_COORD)
    guards.check_coordinates(XYZ, "control point", ids)
    flat = check_not_coplanar(XYZ, coplanar_tol)
    # Centre object coordinates for conditioning of the 11-parameter form (the constant 1 in
    # the denominator makes L depend on the object origin); shift back at the end.
    c = XYZ.mean(axis=0)
    Xc = XYZ - c
    L = _P_to_L(_linear_dlt(xy, Xc))
    if refine:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for _ in range(50):
                r = (dlt_project(L, Xc) - xy).reshape(-1)
                J = _jacobian_L(L, Xc)
                if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
                    raise guards.IllConditionedError("DLT: a control point lies in the camera's principal plane "
                                                     "during the refinement (the denominator c·X + 1 vanishes)")
                dL, *_ = np.linalg.lstsq(J, -r, rcond=None)
                L = L + dL
                if np.max(np.abs(dL) / (np.abs(L) + 1e-12)) < 1e-12:
                    break
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        v = dlt_project(L, Xc) - xy
    guards.check_result("DLT", L=L, residuals=v)
    red = 2 * n - 11
    J = _jacobian_L(L, Xc)
    sigma0 = float(np.sqrt(np.sum(v ** 2) / red)) if red > 0 else None
    # express L for uncentred coordinates: X_c = X − c
    L_world = _shift_L(L, c)
    std = None
    if sigma0 is not None:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            Jw = _jacobian_L(L_world, XYZ)
            try:
                Q = np.linalg.inv(Jw.T @ Jw)
                std = sigma0 * np.sqrt(np.abs(np.diag(Q)))
            except np.linalg.LinAlgError:
                std = None
        if std is not None and not np.all(np.isfinite(std)):
            std = None
    guards.check_result("DLT", L=L_world, sigma0=sigma0)
    dec = decompose_dlt(L, origin_shift=c)
    return DLTResult(L_world, std, v, sigma0, red, dec, flat, list(ids) if ids is not None else [])


def _shift_L(L, c):
    """DLT parameters valid for X given parameters for X − c."""
    a, b, cc = L[0:3], L[4:7], L[8:11]
    den0 = 1.0 - cc @ c
    if abs(den0) < 1e-14:
        raise DegenerateGeometryError("object origin lies in the camera's principal plane")
    return np.concatenate([a, [L[3] - a @ c], b, [L[7] - b @ c], cc]) / den0


@dataclass
class DLTCalibration:
    """Camera calibration from the DLT of one or more images (seed 668-671)."""

    f: float
    x0: float
    y0: float
    f_std: float | None
    x0_std: float | None
    y0_std: float | None
    per_image: list

    def to_dict(self) -> dict:
        return {"f": self.f, "x0": self.x0, "y0": self.y0, "f_std": self.f_std,
                "x0_std": self.x0_std, "y0_std": self.y0_std,
                "images": [r.to_dict() for r in self.per_image]}


def dlt_calibrate(views) -> DLTCalibration:
    """DLT camera calibration from one or more images of a 3D control field.

    Each element of ``views`` is ``(xy (N, 2), XYZ (N, 3))``.  Every image gets its own DLT;
    the interior orientation (f, x'0, y'0) is the mean of the decompositions, with its
    standard deviation the scatter between images (None for a single image).  For a rigorous
    joint estimate use the bundle adjustment with self-calibration.
    """
    res = [dlt(xy, XYZ) for xy, XYZ in views]
    F = np.array([[r.decomposition.f, r.decomposition.x0, r.decomposition.y0] for r in res])
    mean = F.mean(axis=0)
    if len(res) > 1:
        std = F.std(axis=0, ddof=1) / np.sqrt(len(res))
        s = [float(v) for v in std]
    else:
        s = [None, None, None]
    return DLTCalibration(float(mean[0]), float(mean[1]), float(mean[2]), s[0], s[1], s[2], res)
