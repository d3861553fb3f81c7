"""Spatial (3D) transformations for absolute orientation: 7-parameter similarity, 9-parameter
affine and the general 12-parameter affine, each a least-squares fit with residuals.

Model (seed 576-583)
--------------------
``X = X0 + m · R · x`` maps model (source) coordinates ``x`` to geodetic (target) coordinates
``X``; ``m`` is the model scale and ``R = Rx(ω) Ry(φ) Rz(κ)`` (:mod:`engine.geometry.rotation`) the rotation
of the model system in the geodetic one (the seed calls the angles Ω, Φ, K).  Seed 586-589:
7 (similarity) or 9 (affine, ``m`` replaced by ``M = diag(mx, my, mz)``) unknowns, at least 3
control points, each control point gives 3 equations.

Least squares (seed 593-619)
----------------------------
Residuals follow the seed's ``v = A·x̂ − l``: ``v = transformed(src) − dst``.  With the weight
matrix P (diagonal; weights are inverse variances up to the common factor σ0²)::

    σ0 = sqrt(vᵀ P v / r),   r = n_obs − u,   Σ_x̂ = σ0² · N⁻¹,   N = Aᵀ P A

``n_obs`` is the number of coordinates with a positive weight (``3N`` without weights), ``u`` the
number of unknowns (7, 9 or 12).  When ``r = 0`` the fit is exact, ``sigma0`` and ``std`` are
``None`` (never NaN); the cofactor matrix ``N⁻¹`` is still reported.

Per-coordinate weights ``(N, 3)`` let planimetric (XY-only) and height (Z-only) control points
be used together with full XYZ points: give weight 0 on the axis that was not observed (that
target coordinate may then be NaN).

Numerics
--------
All iterations run in coordinates reduced to the (weighted) centroids ``cs`` of ``src`` and ``cd``
of ``dst``: ``X = cd + t + m R (x − cs)``.  This is an exact re-parameterisation
(``X0 = cd + t − m R cs``) that keeps the normal matrix well conditioned for survey coordinates
such as S-JTSK (|X|, |Y| ≈ 10⁶ m); the covariance of ``X0`` is propagated rigorously from
``(t, m, ω, φ, κ)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import (
    CollinearPointsError, ConvergenceError, CoplanarControlError, DatumError,
    DegenerateGeometryError, IllConditionedError, InputError, TooFewPointsError,
)
from .guards import SIGMA_MIN, check_coordinates, check_result, coordinate_weights, weak_parameters
from .rotation import matrix_from_opk, opk_derivatives, opk_from_matrix, orthonormalize, small_angle_dR

__all__ = [
    "Transform3D", "fit_similarity3d", "fit_similarity3d_linearized", "fit_affine3d",
    "fit_affine12", "similarity_closed_form", "KINDS", "fit_transform3d",
]

#: the 3D transformations of :func:`fit_transform3d`: 7-parameter similarity, 9-parameter affine
#: (three scales, rotation, translation), 12-parameter general affine
KINDS = ("similarity", "affine9", "affine12")

#: singular-value ratio below which points count as collinear (σ2/σ1) or coplanar (σ3/σ1)
GEOMETRY_RATIO_TOL = 1e-9


def weight_matrix(weights, n: int) -> np.ndarray:
    """Per-coordinate weights ``(n, 3)`` from None (all 1), per point ``(n,)`` or ``(n, 3)``.

    Raises InputError for a wrong shape or negative / non-finite weights.  Returns a copy.
    """
    return coordinate_weights(weights, n, 3)
#: reciprocal condition of the (column-equilibrated) normal matrix below which it is singular
NORMAL_RCOND_TOL = 1e-12
_AXES = ("X", "Y", "Z")


# ============================================================================ result object
@dataclass
class Transform3D:
    """A fitted (or given) spatial transformation ``X = X0 + A · x``.

    Attributes
    ----------
    kind : {"similarity", "affine9", "affine12"}
        ``similarity``: ``A = m R``; ``affine9``: ``A = R · diag(mx, my, mz)`` (seed 584-589);
        ``affine12``: ``A`` a general 3×3 matrix.
    X0 : ndarray, shape (3,)
        Translation (target units, e.g. metres).
    matrix : ndarray, shape (3, 3)
        The linear part ``A``.
    m : float or None
        Scale of a similarity.
    scales : ndarray, shape (3,) or None
        ``(mx, my, mz)`` of the 9-parameter affine.
    omega, phi, kappa : float or None
        Rotation angles in **radians** (similarity and affine9).
    param_names : tuple of str
        Names of the entries of ``params`` (angles in radians).
    params : ndarray, shape (u,)
    cofactor : ndarray, shape (u, u) or None
        ``N⁻¹`` (with the weights taken as inverse variances).
    cov : ndarray, shape (u, u) or None
        ``σ0² · N⁻¹``; None when the redundancy is 0.
    std : ndarray, shape (u,) or None
        Square roots of the diagonal of ``cov``; None when the redundancy is 0.
    residuals : ndarray, shape (N, 3) or None
        ``v = transformed(src) − dst``; 0 where the target coordinate is NaN (unobserved).
    observed : ndarray of bool, shape (N, 3) or None
        Coordinates with a positive weight (those that entered the adjustment).
    rms : tuple of (float or None)
        Per-axis RMS of the residuals of the observed coordinates (None for an axis without
        observations).
    sigma0 : float or None
        A-posteriori unit weight standard deviation ``sqrt(vᵀPv / r)``; None when r = 0.
    redundancy : int
        ``r = n_obs − u`` (``3N − 7`` for a plain similarity).
    n_points : int
    iterations : int
    converged : bool
    method : str
    """

    kind: str
    X0: np.ndarray
    matrix: np.ndarray
    m: float | None = None
    scales: np.ndarray | None = None
    omega: float | None = None
    phi: float | None = None
    kappa: float | None = None
    param_names: tuple = ()
    params: np.ndarray | None = None
    cofactor: np.ndarray | None = None
    cov: np.ndarray | None = None
    std: np.ndarray | None = None
    residuals: np.ndarray | None = None
    observed: np.ndarray | None = None
    rms: tuple = (None, None, None)
    sigma0: float | None = None
    redundancy: int = 0
    n_points: int = 0
    iterations: int = 0
    converged: bool = True
    method: str = ""
    _has_target: np.ndarray | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ use
    @property
    def rotation(self) -> np.ndarray | None:
        """``R = Rx(ω) Ry(φ) Rz(κ)`` (3×3) or None for the 12-parameter affine."""
        if self.omega is None:
            return None
        return matrix_from_opk(self.omega, self.phi, self.kappa)

    def apply(self, points) -> np.ndarray:
        """Transform source points.

        Parameters
        ----------
        points : array_like, shape (N, 3) or (3,)

        Returns
        -------
        ndarray, same shape as ``points``: ``X0 + A · x``.
        """
        p = np.asarray(points, dtype=float)
        return self.X0 + p @ self.matrix.T

    def inverse(self) -> "Transform3D":
        """The inverse mapping (target → source).

        A similarity inverts to a similarity (``1/m``, ``Rᵀ``, ``−Rᵀ X0 / m``).  The inverse of
        an affine is returned as a general ``affine12`` (``R·M`` does not invert to the
        ``R·M`` form).  Fit statistics (residuals, covariances) are not carried over.
        """
        if self.kind == "similarity":
            R = self.rotation
            m = 1.0 / self.m
            Ri = R.T
            X0 = -m * (Ri @ self.X0)
            om, ph, ka = opk_from_matrix(Ri)
            return Transform3D(
                kind="similarity", X0=X0, matrix=m * matrix_from_opk(om, ph, ka), m=m,
                omega=om, phi=ph, kappa=ka, param_names=_SIM_NAMES,
                params=np.r_[X0, m, om, ph, ka], method="inverse of " + (self.method or "similarity"),
            )
        Ai = np.linalg.inv(self.matrix)
        X0 = -Ai @ self.X0
        return Transform3D(kind="affine12", X0=X0, matrix=Ai, param_names=_AFF12_NAMES,
                           params=np.r_[X0, Ai.ravel()], method="inverse of " + (self.method or self.kind))

    # ------------------------------------------------------------------ report
    def to_dict(self) -> dict:
        """JSON-serialisable summary; angles both in radians (``*_rad``) and degrees (``*_deg``)."""
        d = {
            "kind": self.kind, "method": self.method,
            "X0": [float(v) for v in self.X0],
            "matrix": [[float(v) for v in row] for row in self.matrix],
            "n_points": int(self.n_points), "redundancy": int(self.redundancy),
            "sigma0": None if self.sigma0 is None else float(self.sigma0),
            "rms": {a: (None if r is None else float(r)) for a, r in zip(_AXES, self.rms)},
            "iterations": int(self.iterations), "converged": bool(self.converged),
        }
        if self.m is not None:
            d["m"] = float(self.m)
        if self.scales is not None:
            d["mx"], d["my"], d["mz"] = (float(v) for v in self.scales)
        if self.omega is not None:
            for name in ("omega", "phi", "kappa"):
                val = float(getattr(self, name))
                d[name + "_rad"] = val
                d[name + "_deg"] = float(np.degrees(val))
        if self.params is not None:
            d["params"] = {n: float(v) for n, v in zip(self.param_names, self.params)}
        if self.std is not None:
            std = {}
            for n, s in zip(self.param_names, self.std):
                std[n] = float(s)
                if n in ("omega", "phi", "kappa"):
                    std[n + "_deg"] = float(np.degrees(s))
            d["std"] = std
        else:
            d["std"] = None
        return d

    def residual_table(self, ids=None) -> list[dict]:
        """Residuals as rows ``{"id", "vX", "vY", "vZ"}``.

        Parameters
        ----------
        ids : sequence, optional
            Point identifiers (default: the 0-based point index).

        Returns
        -------
        list of dict
            A residual is ``None`` where the target coordinate was NaN (not observed).
        """
        if self.residuals is None:
            return []
        n = len(self.residuals)
        if ids is None:
            ids = list(range(n))
        if len(ids) != n:
            raise InputError("<input>", None, "ids", f"{len(ids)} ids for {n} points")
        has = self._has_target if self._has_target is not None else np.ones((n, 3), bool)
        rows = []
        for i in range(n):
            row = {"id": ids[i]}
            for a in range(3):
                row["v" + _AXES[a]] = float(self.residuals[i, a]) if has[i, a] else None
            rows.append(row)
        return rows


_SIM_NAMES = ("X0", "Y0", "Z0", "m", "omega", "phi", "kappa")
_AFF9_NAMES = ("X0", "Y0", "Z0", "omega", "phi", "kappa", "mx", "my", "mz")
_AFF12_NAMES = ("X0", "Y0", "Z0", "a11", "a12", "a13", "a21", "a22", "a23", "a31", "a32", "a33")


# ============================================================================ input checks
@dataclass
class _Data:
    src: np.ndarray        # (N, 3)
    dst: np.ndarray        # (N, 3), NaN replaced by 0
    W: np.ndarray          # (N, 3) weights, 0 where unobserved
    obs: np.ndarray        # (N, 3) bool, W > 0
    has: np.ndarray        # (N, 3) bool, dst finite
    n_obs: int
    cs: np.ndarray         # (3,) source centroid
    cd: np.ndarray         # (3,) target centroid


def _prepare(src, dst, weights, n_unknowns: int, min_points: int, what: str) -> _Data:
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3:
        raise InputError("<input>", None, "src", f"expected shape (N, 3), got {src.shape}")
    if dst.shape != src.shape:
        raise InputError("<input>", None, "dst", f"shape {dst.shape} differs from src {src.shape}")
    n = len(src)
    if n < min_points:
        raise TooFewPointsError(f"{what} needs at least {min_points} points, got {n}")
    if not np.all(np.isfinite(src)):
        raise InputError("<input>", None, "src", "non-finite source coordinate")
    check_coordinates(src, f"{what}: source point", None)
    W = weight_matrix(weights, n)
    if np.any(W > SIGMA_MIN ** -2):
        i = int(np.argwhere(W > SIGMA_MIN ** -2)[0][0])
        raise IllConditionedError(f"{what}: point {i}: weight {W[i].max():g} exceeds {SIGMA_MIN ** -2:g} "
                                  f"(σ below {SIGMA_MIN:g})")
    has = np.isfinite(dst)
    if np.any(~has & (W > 0)):
        i, a = np.argwhere(~has & (W > 0))[0]
        raise InputError("<input>", None, "dst",
                         f"point {i}: {_AXES[a]} is not finite but has a positive weight")
    dst = np.where(has, dst, 0.0)
    check_coordinates(dst, f"{what}: target point", None)
    obs = W > 0
    n_obs = int(obs.sum())
    used = obs.any(axis=1)
    if int(used.sum()) < min_points:
        raise TooFewPointsError(f"{what} needs at least {min_points} points with positive weight, "
                                f"got {int(used.sum())}")
    if n_obs < n_unknowns:
        raise TooFewPointsError(f"{what} has {n_unknowns} unknowns but only {n_obs} observed coordinates")
    # centroids: of the used points (source) and per axis of the observed targets
    wp = W.sum(axis=1)
    cs = (wp[:, None] * src).sum(axis=0) / wp.sum()
    cd = np.array([(W[:, a] * dst[:, a]).sum() / W[:, a].sum() if W[:, a].sum() > 0 else 0.0
                   for a in range(3)])
    return _Data(src, dst, W, obs, has, n_obs, cs, cd)


def _singular_values(pts: np.ndarray) -> np.ndarray:
    c = pts - pts.mean(axis=0)
    return np.linalg.svd(c, compute_uv=False)


def _check_geometry(pts: np.ndarray, need_3d: bool, label: str) -> None:
    """Raise on coincident / collinear (and, if ``need_3d``, coplanar) points."""
    s = _singular_values(pts)
    scale = max(1.0, float(np.max(np.abs(pts))))
    if s[0] <= 1e-12 * scale:
        raise CollinearPointsError(f"{label}: all points coincide")
    if s[1] / s[0] < GEOMETRY_RATIO_TOL:
        raise CollinearPointsError(f"{label}: points are (nearly) collinear "
                                   f"(singular values {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g})")
    if need_3d and s[2] / s[0] < GEOMETRY_RATIO_TOL:
        raise CoplanarControlError(f"{label}: points are (nearly) coplanar (singular values {s[0]:.3g}, "
                                   f"{s[1]:.3g}, {s[2]:.3g}); an affine transformation needs "
                                   "points that span three dimensions")


# ============================================================================ linear algebra
def _solve_normal(J: np.ndarray, rhs_v: np.ndarray, p: np.ndarray, names, hint: str = ""):
    """Solve ``min |P^½ (J dx + v)|`` and return ``(dx, N)``; raise DatumError if N is singular.

    J (n, u), v (n,), p (n,) diagonal weights.
    """
    N = J.T @ (p[:, None] * J)
    g = J.T @ (p * rhs_v)
    if not (np.all(np.isfinite(N)) and np.all(np.isfinite(g))):
        raise IllConditionedError(f"the normal equations are not finite (parameters "
                                  f"{', '.join(weak_parameters(N, names))}){hint}")
    d = np.sqrt(np.diag(N))
    if np.any(d == 0):
        bad = [names[i] for i in np.flatnonzero(d == 0)]
        raise DatumError(f"parameters {', '.join(bad)} are not determined by the observations{hint}")
    Ns = N / np.outer(d, d)
    ev = np.linalg.eigvalsh(Ns)
    if ev[0] <= NORMAL_RCOND_TOL * ev[-1]:
        raise DatumError("the normal matrix is singular: the observed coordinates do not determine "
                         f"all {len(names)} parameters (weakest: {', '.join(weak_parameters(N, names))}){hint}")
    dx = -np.linalg.solve(Ns, g / d) / d
    return dx, N


def _inv_normal(N: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.diag(N))
    Q = np.linalg.inv(N / np.outer(d, d)) / np.outer(d, d)
    return 0.5 * (Q + Q.T)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


# ============================================================================ closed form
def similarity_closed_form(src, dst, weights=None) -> tuple[np.ndarray, float, np.ndarray]:
    """Closed-form 3D similarity (Horn / Umeyama, via SVD with a reflection guard).

    Minimises ``Σ wᵢ |dstᵢ − (X0 + m R srcᵢ)|²`` exactly (per-point weights).

    Parameters
    ----------
    src, dst : array_like, shape (N, 3)
    weights : array_like, shape (N,), optional

    Returns
    -------
    X0 : ndarray, shape (3,)
    m : float
    R : ndarray, shape (3, 3)
        A proper rotation (det = +1) even for noisy / reflected data.
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    if len(src) < 3:
        raise TooFewPointsError(f"closed-form similarity needs at least 3 points, got {len(src)}")
    check_coordinates(src.reshape(-1, 3), "closed-form similarity: source point", None)
    check_coordinates(dst.reshape(-1, 3), "closed-form similarity: target point", None)
    if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
        raise InputError("<input>", None, "weights", "weights must be finite and >= 0")
    sw = w.sum()
    if not sw > 0:
        raise TooFewPointsError("closed-form similarity: all weights are zero")
    cs = (w[:, None] * src).sum(0) / sw
    cd = (w[:, None] * dst).sum(0) / sw
    xs, xd = src - cs, dst - cd
    _check_geometry(src[w > 0], False, "similarity source points")
    H = (w[:, None] * xd).T @ xs            # Σ w X xᵀ
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    m = float(np.trace(np.diag(S) @ D) / (w * (xs * xs).sum(1)).sum())
    if not m > 0:
        raise CollinearPointsError("closed-form similarity: the target points do not span a plane "
                                   "(scale came out as zero)")
    X0 = cd - m * R @ cs
    return X0, m, R


def _initial_similarity(D: _Data) -> tuple[float, np.ndarray, np.ndarray]:
    """Initial ``(m, R, t)`` in the centred frame (``X − cd = t + m R (x − cs)``)."""
    full = D.obs.all(axis=1)
    if full.sum() >= 3:
        try:
            X0, m, R = similarity_closed_form(D.src[full], D.dst[full], D.W[full].mean(axis=1))
            return m, R, X0 + m * R @ D.cs - D.cd
        except CollinearPointsError:
            pass
    # fall back to the seed's assumption (seed 597): model roughly aligned with the target
    # system (ω ≈ φ ≈ 0); κ and m from a 2D Helmert on the XY-observed points, Z0 from heights.
    xy = D.obs[:, 0] & D.obs[:, 1]
    m, kappa = 1.0, 0.0
    if xy.sum() >= 2:
        a = D.src[xy, :2] - D.src[xy, :2].mean(0)
        b = D.dst[xy, :2] - D.dst[xy, :2].mean(0)
        za = a[:, 0] + 1j * a[:, 1]
        zb = b[:, 0] + 1j * b[:, 1]
        den = float(np.vdot(za, za).real)
        if den > 0:
            c = np.vdot(za, zb) / den
            if abs(c) > 0:
                m, kappa = float(abs(c)), float(np.angle(c))
    R = matrix_from_opk(0.0, 0.0, kappa)
    pred = m * (D.src - D.cs) @ R.T
    t = np.array([(D.W[:, a] * (D.dst[:, a] - D.cd[a] - pred[:, a])).sum() / D.W[:, a].sum()
                  if D.W[:, a].sum() > 0 else 0.0 for a in range(3)])
    return m, R, t


# ============================================================================ similarity
def _sim_jacobian(xc, m, om, ph, ka):
    """Jacobian (N, 3, 7) of ``t + m R xc`` w.r.t. ``(t, m, ω, φ, κ)``."""
    R = matrix_from_opk(om, ph, ka)
    dw, dp, dk = opk_derivatives(om, ph, ka)
    n = len(xc)
    J = np.empty((n, 3, 7))
    J[:, :, 0:3] = np.eye(3)
    J[:, :, 3] = xc @ R.T
    J[:, :, 4] = m * xc @ dw.T
    J[:, :, 5] = m * xc @ dp.T
    J[:, :, 6] = m * xc @ dk.T
    return J


def _sim_data(src, dst, weights):
    """The checked data of a 7-parameter fit and its centred frame: ``(D, xc, Xc, p, ext, floor)``
    (source and target reduced to their centroids, the weights flat, the convergence scales)."""
    D = _prepare(src, dst, weights, 7, 3, "3D similarity")
    _check_geometry(D.src[D.obs.any(axis=1)], False, "3D similarity source points")
    ext, floor = _extent(D)
    return D, D.src - D.cs, D.dst - D.cd, D.W.ravel(), ext, floor


def _sim_result(D, t, m, R, iterations, converged, step, what, max_iter, advice, method) -> Transform3D:
    """The end of both 7-parameter iterations: convergence and scale checked, the angles of ``R``
    (principal range), the result (:func:`_finish_similarity`)."""
    if not converged:
        raise ConvergenceError(f"{what} did not converge in {max_iter} iterations (last step {step:.3g}){advice}")
    if not m > 0:
        raise DegenerateGeometryError("3D similarity: the scale came out non-positive")
    om, ph, ka = opk_from_matrix(R)
    return _finish_similarity(D, t, m, om, ph, ka, iterations, converged, method)


def _finish_similarity(D: _Data, t, m, om, ph, ka, iterations, converged, method) -> Transform3D:
    xc = D.src - D.cs
    Xc = D.dst - D.cd
    R = matrix_from_opk(om, ph, ka)
    pred = t + m * xc @ R.T
    v = pred - Xc
    J = _sim_jacobian(xc, m, om, ph, ka).reshape(-1, 7)
    p = D.W.ravel()
    hint = " (φ is near ±90°, ω and κ are not separable)" if abs(np.cos(ph)) < 1e-6 else ""
    _, N = _solve_normal(J, v.ravel(), p, ("tX", "tY", "tZ") + _SIM_NAMES[3:], hint)
    Qc = _inv_normal(N)
    # X0 = cd + t − m R cs: propagate (t, m, ω, φ, κ) → (X0, m, ω, φ, κ)
    dw, dp, dk = opk_derivatives(om, ph, ka)
    T = np.eye(7)
    T[0:3, 3] = -R @ D.cs
    T[0:3, 4] = -m * dw @ D.cs
    T[0:3, 5] = -m * dp @ D.cs
    T[0:3, 6] = -m * dk @ D.cs
    Q = T @ Qc @ T.T
    X0 = D.cd + t - m * R @ D.cs
    params = np.r_[X0, m, om, ph, ka]
    return _make_result("similarity", D, X0, m * R, v, Q, params, _SIM_NAMES, iterations, converged,
                        method, m=m, angles=(om, ph, ka))


def _make_result(kind, D: _Data, X0, A, v, Q, params, names, iterations, converged, method,
                 m=None, scales=None, angles=None) -> Transform3D:
    u = len(names)
    r = D.n_obs - u
    v = np.where(D.has, v, 0.0)
    vpv = float((D.W * v * v).sum())
    sigma0 = float(np.sqrt(vpv / r)) if r > 0 else None
    cov = sigma0 ** 2 * Q if sigma0 is not None else None
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if cov is not None else None
    rms = []
    for a in range(3):
        sel = D.obs[:, a]
        rms.append(float(np.sqrt(np.mean(v[sel, a] ** 2))) if sel.any() else None)
    om, ph, ka = angles if angles is not None else (None, None, None)
    check_result(f"3D {kind} transformation", X0=X0, matrix=A, params=params, cofactor=Q, cov=cov, residuals=v,
                 sigma0=sigma0)
    return Transform3D(
        kind=kind, X0=np.asarray(X0, float), matrix=np.asarray(A, float), m=m,
        scales=None if scales is None else np.asarray(scales, float),
        omega=om, phi=ph, kappa=ka, param_names=names, params=np.asarray(params, float),
        cofactor=Q, cov=cov, std=std, residuals=v, observed=D.obs.copy(), rms=tuple(rms),
        sigma0=sigma0, redundancy=int(r), n_points=len(D.src), iterations=int(iterations),
        converged=bool(converged), method=method, _has_target=D.has.copy(),
    )


def _extent(D: _Data) -> tuple[float, float]:
    """``(extent, floor)``: size of the centred control and the round-off floor of a step."""
    xc = np.abs(D.dst - D.cd)[D.obs]
    ext = max(1.0, float(xc.max()) if xc.size else 1.0)
    big = max(float(np.max(np.abs(D.dst[D.obs]), initial=0.0)), float(np.max(np.abs(D.src))))
    return ext, 1e-14 * big


def _is_converged(step: float, prev: float, tol: float, ext: float, floor: float) -> bool:
    """Converged when the last update moved no observation by more than ``tol·ext`` (plus the
    round-off floor of the absolute coordinates), or when the iteration stagnates at round-off
    level (the step no longer shrinks and is below 1e-9 of the extent)."""
    if step <= tol * ext + floor:
        return True
    return step >= 0.5 * prev and step <= 1e-9 * ext


def fit_similarity3d(src, dst, weights=None, *, method: str = "gauss-newton", max_iter: int = 50,
                     tol: float = 1e-12) -> Transform3D:
    """Least-squares 7-parameter spatial similarity ``X = X0 + m R x`` (seed 576-619).

    The closed-form Horn/Umeyama solution (:func:`similarity_closed_form`) supplies the initial
    values; the rigorous linearised least squares is then iterated (Gauss-Newton on
    ``X0, m, ω, φ, κ`` with the analytic derivatives :func:`engine.geometry.rotation.opk_derivatives`)
    until the update moves no point by more than ``tol`` × the extent of the control.

    Parameters
    ----------
    src : array_like, shape (N, 3)
        Model (source) coordinates ``x``.
    dst : array_like, shape (N, 3)
        Target (geodetic) coordinates ``X``; may be NaN where the weight is 0.
    weights : array_like, shape (N,) or (N, 3), optional
        Inverse variances per point or per coordinate (0 = coordinate not observed, e.g. a
        height-only control point has weights ``(0, 0, w)``).
    method : {"gauss-newton", "seed"}
        ``"seed"`` delegates to :func:`fit_similarity3d_linearized` (the seed's equations).
    max_iter : int
    tol : float
        Relative convergence threshold.

    Returns
    -------
    Transform3D
        ``kind="similarity"``, parameters ``(X0, Y0, Z0, m, ω, φ, κ)`` (radians), their
        standard deviations from ``σ0² N⁻¹``, residuals ``v = transformed(src) − dst`` (N, 3),
        per-axis RMS, ``sigma0`` and the redundancy ``r = n_obs − 7`` (``3N − 7``).

    Raises
    ------
    TooFewPointsError
        Fewer than 3 points or fewer than 7 observed coordinates.
    CollinearPointsError
        Coincident or collinear points (σ2/σ1 of the centred coordinates < 1e-9).
    DatumError
        The observed coordinates leave a parameter undetermined (e.g. no height observed).
    ConvergenceError
        No convergence within ``max_iter`` iterations.
    """
    if method == "seed":
        return fit_similarity3d_linearized(src, dst, weights, max_iter=max_iter, tol=tol)
    if method != "gauss-newton":
        raise InputError("<input>", None, "method", f"unknown method {method!r}")
    D, xc, Xc, p, ext, floor = _sim_data(src, dst, weights)
    m, R, t = _initial_similarity(D)
    om, ph, ka = opk_from_matrix(R)
    step = np.inf
    names = ("tX", "tY", "tZ") + _SIM_NAMES[3:]
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        R = matrix_from_opk(om, ph, ka)
        v = t + m * xc @ R.T - Xc
        J = _sim_jacobian(xc, m, om, ph, ka).reshape(-1, 7)
        hint = " (φ is near ±90°, ω and κ are not separable)" if abs(np.cos(ph)) < 1e-6 else ""
        dx, _ = _solve_normal(J, v.ravel(), p, names, hint)
        t = t + dx[0:3]
        m += dx[3]
        om += dx[4]
        ph += dx[5]
        ka += dx[6]
        if not np.all(np.isfinite(dx)):
            raise ConvergenceError("3D similarity: the iteration diverged")
        prev, step = step, float(np.max(np.abs(J @ dx)))
        if _is_converged(step, prev, tol, ext, floor):
            converged = True
            break
    # the rotation of the wrapped angles: re-normalised to the principal range of
    # opk_from_matrix (φ in [-90°, 90°]) by _sim_result
    R = matrix_from_opk(_wrap(om), _wrap(ph), _wrap(ka)) if converged else None
    return _sim_result(D, t, m, R, it, converged, step, "3D similarity", max_iter, "",
                       "similarity: closed form + Gauss-Newton")


def fit_similarity3d_linearized(src, dst, weights=None, *, initial: str = "closed-form",
                                max_iter: int = 100, tol: float = 1e-12) -> Transform3D:
    """3D similarity by iterating exactly the seed's linearised equations (seed 597-619).

    With the current approximation ``X° = X0 + m R x`` of every control point the seed
    linearises about ``m = 1 + dm``, ``R = dR`` (seed 599-603)::

        v_X = dX0 + X°·dm + Z°·dΦ − Y°·dK − (X − X°)
        v_Y = dY0 + Y°·dm − Z°·dΩ + X°·dK − (Y − Y°)          (seed 615-617)
        v_Z = dZ0 + Z°·dm + Y°·dΩ − X°·dΦ − (Z − Z°)

    solves ``Aᵀ P A x̂ = Aᵀ P l`` (seed 619) and updates
    ``X0 ← dX0 + (1 + dm)·dR·X0``, ``m R ← (1 + dm)·dR·m R`` with ``dR`` the seed's differential
    rotation (:func:`engine.geometry.rotation.small_angle_dR`, re-orthonormalised so that R stays a
    rotation), until the increments vanish.  ``X°`` is reduced to the centroid of the control
    (rotation about the centroid instead of the origin: only ``dX0`` changes meaning, the
    solution is identical and the normal matrix stays well conditioned).

    At convergence the rigorous and the seed linearisation have the same fixed point, so the
    result equals :func:`fit_similarity3d`; the reported covariance is computed with the
    rigorous ω-φ-κ Jacobian at the solution.

    Parameters
    ----------
    src, dst, weights
        As in :func:`fit_similarity3d`.
    initial : {"closed-form", "identity"}
        ``"identity"`` is the seed's literal assumption (seed 597): model approximately aligned
        with the target system (``m = 1``, ``R = I``, ``X0`` = difference of the centroids);
        it converges only for small rotations and moderate scale differences.
    max_iter, tol : int, float
        Iterations at most and the relative convergence threshold.

    Returns
    -------
    Transform3D
        As :func:`fit_similarity3d`, ``method`` says which path was used.
    """
    D, xc, Xc, p, ext, floor = _sim_data(src, dst, weights)
    if initial == "closed-form":
        m, R, t = _initial_similarity(D)
    elif initial == "identity":
        m, R = 1.0, np.eye(3)
        pred = D.src - D.cs
        t = np.array([(D.W[:, a] * (D.dst[:, a] - D.cd[a] - pred[:, a])).sum() / D.W[:, a].sum()
                      if D.W[:, a].sum() > 0 else 0.0 for a in range(3)])
    else:
        raise InputError("<input>", None, "initial", f"unknown initial {initial!r}")
    step = np.inf
    names = ("dX0", "dY0", "dZ0", "dm", "dOmega", "dPhi", "dK")
    converged = False
    n = len(xc)
    for it in range(1, max_iter + 1):
        Xo = t + m * xc @ R.T                     # X° (centred)
        A = np.zeros((n, 3, 7))
        A[:, :, 0:3] = np.eye(3)
        A[:, :, 3] = Xo
        Xo_, Yo, Zo = Xo[:, 0], Xo[:, 1], Xo[:, 2]
        A[:, 0, 5], A[:, 0, 6] = Zo, -Yo          # v_X: + Z° dΦ − Y° dK
        A[:, 1, 4], A[:, 1, 6] = -Zo, Xo_         # v_Y: − Z° dΩ + X° dK
        A[:, 2, 4], A[:, 2, 5] = Yo, -Xo_         # v_Z: + Y° dΩ − X° dΦ
        A = A.reshape(-1, 7)
        l = (Xc - Xo).ravel()
        dx, _ = _solve_normal(A, -l, p, names)    # minimises |P^½ (A dx − l)|
        if not np.all(np.isfinite(dx)):
            raise ConvergenceError("3D similarity (seed linearisation): the iteration diverged")
        dR = orthonormalize(small_angle_dR(dx[4], dx[5], dx[6]))
        s = 1.0 + dx[3]
        t = dx[0:3] + s * dR @ t
        m = m * s
        R = dR @ R
        prev, step = step, float(np.max(np.abs(A @ dx)))
        if _is_converged(step, prev, tol, ext, floor):
            converged = True
            break
    return _sim_result(D, t, m, R, it, converged, step, "3D similarity (seed linearisation)", max_iter,
                       "; try initial='closed-form'", f"similarity: seed linearisation ({initial} start)")


# ============================================================================ affine (9)
def _aff9_jacobian(xc, om, ph, ka, sc):
    """Jacobian (N, 3, 9) of ``t + R M xc`` w.r.t. ``(t, ω, φ, κ, mx, my, mz)``."""
    R = matrix_from_opk(om, ph, ka)
    dw, dp, dk = opk_derivatives(om, ph, ka)
    y = xc * sc                                    # M xc
    n = len(xc)
    J = np.empty((n, 3, 9))
    J[:, :, 0:3] = np.eye(3)
    J[:, :, 3] = y @ dw.T
    J[:, :, 4] = y @ dp.T
    J[:, :, 5] = y @ dk.T
    for i in range(3):
        J[:, :, 6 + i] = xc[:, i:i + 1] * R[:, i]
    return J


def fit_affine3d(src, dst, weights=None, *, max_iter: int = 50, tol: float = 1e-12) -> Transform3D:
    """Least-squares 9-parameter spatial affine ``X = X0 + R · M · x`` (seed 584-590).

    ``M = diag(mx, my, mz)`` scales the model axes before the rotation
    ``R = Rx(ω) Ry(φ) Rz(κ)``.  Initial values come from :func:`fit_similarity3d`
    (``mx = my = mz = m``), then Gauss-Newton is iterated.

    Parameters
    ----------
    src, dst : array_like, shape (N, 3)
    weights : array_like, shape (N,) or (N, 3), optional
        As in :func:`fit_similarity3d`.
    max_iter : int
    tol : float

    Returns
    -------
    Transform3D
        ``kind="affine9"``, parameters ``(X0, Y0, Z0, ω, φ, κ, mx, my, mz)``, redundancy
        ``r = n_obs − 9`` (``3N − 9``).

    Raises
    ------
    TooFewPointsError
        Fewer than 3 points or fewer than 9 observed coordinates.
    CollinearPointsError
        Coincident / collinear source points.
    CoplanarControlError
        Coplanar source points whose plane leaves an axis scale undetermined (a plane
        perpendicular to a model axis, e.g. flat control with constant model z).  Coplanar
        points in a general plane do determine the 9 parameters — three points suffice
        (seed 587) — but they make the fit weak; use :func:`fit_affine12` only with points
        spanning three dimensions.
    DatumError, ConvergenceError
    """
    D = _prepare(src, dst, weights, 9, 3, "3D affine (9 parameters)")
    used = D.src[D.obs.any(axis=1)]
    _check_geometry(used, False, "3D affine source points")
    s = _singular_values(used)
    coplanar = s[2] / s[0] < GEOMETRY_RATIO_TOL
    try:
        return _fit_affine9(D, max_iter, tol)
    except DatumError as exc:
        if coplanar:
            raise CoplanarControlError(
                "3D affine (9 parameters): the source points are coplanar and their plane is "
                "(nearly) perpendicular to a model axis, so that axis' scale cannot be "
                f"separated from the translation ({exc})") from None
        raise


def _fit_affine9(D: _Data, max_iter: int, tol: float) -> Transform3D:
    sim = fit_similarity3d(D.src, np.where(D.has, D.dst, np.nan), D.W, max_iter=max_iter)
    om, ph, ka = sim.omega, sim.phi, sim.kappa
    sc = np.full(3, sim.m)
    R = matrix_from_opk(om, ph, ka)
    t = sim.X0 + R @ (sc * D.cs) - D.cd
    xc = D.src - D.cs
    Xc = D.dst - D.cd
    p = D.W.ravel()
    ext, floor = _extent(D)
    step = np.inf
    names = ("tX", "tY", "tZ") + _AFF9_NAMES[3:]
    converged = False
    for it in range(1, max_iter + 1):
        R = matrix_from_opk(om, ph, ka)
        v = t + (xc * sc) @ R.T - Xc
        J = _aff9_jacobian(xc, om, ph, ka, sc).reshape(-1, 9)
        dx, _ = _solve_normal(J, v.ravel(), p, names)
        if not np.all(np.isfinite(dx)):
            raise ConvergenceError("3D affine: the iteration diverged")
        t = t + dx[0:3]
        om += dx[3]
        ph += dx[4]
        ka += dx[5]
        sc = sc + dx[6:9]
        prev, step = step, float(np.max(np.abs(J @ dx)))
        if _is_converged(step, prev, tol, ext, floor):
            converged = True
            break
    if not converged:
        raise ConvergenceError(f"3D affine did not converge in {max_iter} iterations (last step {step:.3g})")
    om, ph, ka = _wrap(om), _wrap(ph), _wrap(ka)
    R = matrix_from_opk(om, ph, ka)
    v = t + (xc * sc) @ R.T - Xc
    J = _aff9_jacobian(xc, om, ph, ka, sc).reshape(-1, 9)
    _, N = _solve_normal(J, v.ravel(), p, names)
    Qc = _inv_normal(N)
    # X0 = cd + t − R M cs
    dw, dp, dk = opk_derivatives(om, ph, ka)
    y = sc * D.cs
    T = np.eye(9)
    T[0:3, 3] = -dw @ y
    T[0:3, 4] = -dp @ y
    T[0:3, 5] = -dk @ y
    for i in range(3):
        T[0:3, 6 + i] = -R[:, i] * D.cs[i]
    Q = T @ Qc @ T.T
    X0 = D.cd + t - R @ y
    params = np.r_[X0, om, ph, ka, sc]
    return _make_result("affine9", D, X0, R * sc, v, Q, params, _AFF9_NAMES, it, converged,
                        "affine9: similarity start + Gauss-Newton", scales=sc, angles=(om, ph, ka))


# ============================================================================ affine (12)
def fit_affine12(src, dst, weights=None) -> Transform3D:
    """General 12-parameter affine ``X = X0 + A · x`` by direct (linear) least squares.

    Parameters
    ----------
    src, dst : array_like, shape (N, 3)
    weights : array_like, shape (N,) or (N, 3), optional

    Returns
    -------
    Transform3D
        ``kind="affine12"``, parameters ``(X0, Y0, Z0, a11 … a33)`` (row-major ``A``),
        redundancy ``r = n_obs − 12`` (``3N − 12``).

    Raises
    ------
    TooFewPointsError
        Fewer than 4 points or fewer than 12 observed coordinates.
    CollinearPointsError, CoplanarControlError
        Source points that do not span three dimensions.
    DatumError
        An axis with fewer than 4 well-distributed observations.
    """
    D = _prepare(src, dst, weights, 12, 4, "3D affine (12 parameters)")
    _check_geometry(D.src[D.obs.any(axis=1)], True, "3D affine source points")
    xc = D.src - D.cs
    Xc = D.dst - D.cd
    n = len(xc)
    J = np.zeros((n, 3, 12))
    for a in range(3):
        J[:, a, a] = 1.0
        J[:, a, 3 + 3 * a: 6 + 3 * a] = xc
    J = J.reshape(-1, 12)
    names = ("tX", "tY", "tZ") + _AFF12_NAMES[3:]
    p = D.W.ravel()
    dx, N = _solve_normal(J, -Xc.ravel(), p, names)
    t, A = dx[0:3], dx[3:].reshape(3, 3)
    # one refinement step against round-off
    v = t + xc @ A.T - Xc
    ddx, N = _solve_normal(J, v.ravel(), p, names)
    t, A = t + ddx[0:3], A + ddx[3:].reshape(3, 3)
    v = t + xc @ A.T - Xc
    Qc = _inv_normal(N)
    # X0 = cd + t − A cs : d X0 / d a_ij = −cs_j on row i
    T = np.eye(12)
    for a in range(3):
        T[a, 3 + 3 * a: 6 + 3 * a] = -D.cs
    Q = T @ Qc @ T.T
    X0 = D.cd + t - A @ D.cs
    return _make_result("affine12", D, X0, A, v, Q, np.r_[X0, A.ravel()], _AFF12_NAMES, 1, True,
                        "affine12: linear least squares")


# ---------------------------------------------------------------------- dispatcher
def fit_transform3d(kind: str, src, dst, weights=None) -> Transform3D:
    """Fit a 3D transformation by name: one of :data:`KINDS`.

    ``"similarity"`` → :func:`fit_similarity3d`, ``"affine9"`` → :func:`fit_affine3d`,
    ``"affine12"`` → :func:`fit_affine12`.  An unknown name raises
    ``InputError("<input>", None, "kind", …)``.
    """
    k = str(kind).strip().lower()
    if k not in KINDS:
        raise InputError("<input>", None, "kind", f"unknown 3D transformation {kind!r}; use one of {', '.join(KINDS)}")
    fit = {"similarity": fit_similarity3d, "affine9": fit_affine3d, "affine12": fit_affine12}[k]
    return fit(src, dst, weights=weights)
