"""Absolute orientation of a stereo model (seed 576-620, 772-777) and the EO it implies.

The model (unit of the base, arbitrary orientation) is brought into the object (geodetic)
system by the spatial similarity of seed 580 / 776::

    X = X0 + m · R · x

with 7 unknowns ``X0, Y0, Z0, m, Ω, Φ, K`` — or the 9-parameter affine of seed 586-589 with
``m`` replaced by ``M = diag(mx, my, mz)`` (``X = X0 + R · M · x``, the scale of each model axis
free: film deformation, an imperfect model) — from control points whose model and object
coordinates are both known.  "7 or 9 unknowns, 3 control points necessary (one control point
gives 3 equations)" (seed 587).  The fit is that of :mod:`engine.geometry.transform3d`: closed-form
(Horn/Umeyama) initial values and the linearised least squares of seed 593-619
(``v = A x̂ − l``, ``x̂ = (AᵀPA)⁻¹ AᵀPl``) iterated to convergence.

Control points may be full (XYZ), planimetric (XY) or height (Z) points: a NaN object
coordinate (or a zero weight) marks an unobserved axis.  The similarity needs at least 7
observed coordinates, with ≥ 2 points known in XY (scale, K, X0, Y0) and ≥ 3 non-collinear
points known in Z (Ω, Φ, Z0) — e.g. 3 full points, or 2 full points + 1 height point; the
9-parameter affine needs ≥ 9 coordinates with ≥ 3 XY and ≥ 3 Z points.

Check points (``check_ids``) do not enter the fit; they are transformed and compared with
their known object coordinates (``e = transformed − known``, RMSE per axis) — an independent
measure of the accuracy of the whole stepwise chain.

Exterior orientation from the model (:func:`orient_model`)
----------------------------------------------------------
A photo with pose ``(R_model, C)`` in the model frame (``R_model`` = ``model_from_photo``)
gets, in object space::

    X0_photo = X0 + m R C,        R_photo = R · R_model          (ω, φ, κ = opk_from_matrix)

(for the affine the rotation part ``R`` of ``R·M`` is used; the axis scales then distort the
bundle of rays slightly and the EO is an approximation).  Model points transform with their
covariance ``Σ_X = A Σ_x Aᵀ`` (``A = m R``: the model covariance scaled by m²), optionally plus
the part propagated from the covariance of the transformation parameters,
``J_θ Σ_θ J_θᵀ``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import CollinearPointsError, InputError, TooFewPointsError
from ..geometry.delegate import delegated
from ..geometry.guards import check_coordinates, paired_points
from ..geometry.rotation import matrix_from_opk, opk_from_matrix
from .model import _PointTable
from ..geometry.transform3d import _sim_jacobian, _aff9_jacobian, weight_matrix, Transform3D, fit_affine3d, fit_similarity3d

__all__ = ["AbsoluteOrientationResult", "absolute_orientation", "OrientedModel", "orient_model",
           "COLLINEAR_RATIO_TOL"]

#: σ2/σ1 of the centred control below which the control counts as collinear
COLLINEAR_RATIO_TOL = 1e-6
_AXES = ("X", "Y", "Z")
_KINDS = ("similarity", "affine9")


def _rmse(e: np.ndarray) -> list:
    """Per-axis RMSE over the finite entries (None for an axis without entries)."""
    out = []
    for a in range(3):
        col = e[:, a][np.isfinite(e[:, a])] if len(e) else np.empty(0)
        out.append(float(np.sqrt(np.mean(col ** 2))) if col.size else None)
    return out


def _collinear(pts: np.ndarray) -> bool:
    if len(pts) < 2:
        return True
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return bool(s[0] <= 1e-12 * max(1.0, float(np.abs(pts).max())) or s[1] / s[0] < COLLINEAR_RATIO_TOL)


# ============================================================================ result
@dataclass
class AbsoluteOrientationResult:
    """Result of :func:`absolute_orientation`.

    Attributes
    ----------
    kind : {"similarity", "affine9"}
    transform : Transform3D
        ``object_from_model`` with parameters, covariance, residuals and σ0.
    ids : list
        All point ids in input order.
    control_ids, check_ids : list
        Points used in the fit / only compared.
    residuals : dict
        Control point id → ``(3,)`` ``v = transformed(model) − object`` (NaN on an axis not
        observed).
    check_errors : dict
        Check point id → ``(3,)`` ``e = transformed(model) − object`` (NaN where unknown).
    rmse_control : list of (float or None)
        Per-axis RMS of the control residuals (observed coordinates only).
    rmse_check : list of (float or None)
        Per-axis RMSE at the check points; all None without check points.
    weights : ndarray, shape (N, 3)
        Weights used (0 on unobserved axes and for check points).
    """

    kind: str
    transform: Transform3D
    ids: list
    control_ids: list
    check_ids: list
    residuals: dict
    check_errors: dict
    rmse_control: list
    rmse_check: list
    weights: np.ndarray
    model_xyz: np.ndarray = field(repr=False, default=None)
    object_xyz: np.ndarray = field(repr=False, default=None)

    sigma0 = delegated("transform", "sigma0",
                       "A-posteriori σ0 of the fit (object units when the weights are 1); None if r = 0.")
    redundancy = delegated("transform", "redundancy", "Redundancy r of the fit (int).")
    X0 = delegated("transform", "X0", "Translation ``X0 (3,)`` of the transformation.")

    @property
    def m(self) -> float:
        """Scale of the similarity, or the mean ``(mx my mz)^(1/3)`` of the affine."""
        if self.transform.m is not None:
            return float(self.transform.m)
        return float(np.prod(self.transform.scales) ** (1.0 / 3.0))

    @property
    def R(self) -> np.ndarray:
        """Rotation ``R(Ω, Φ, K)`` of the model frame in the object frame."""
        return self.transform.rotation

    @property
    def rmse_check_total(self) -> float | None:
        """3D RMSE at the check points (points known in all three axes)."""
        e = np.array([v for v in self.check_errors.values() if np.all(np.isfinite(v))])
        return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) if len(e) else None

    def apply(self, model_xyz) -> np.ndarray:
        """Object coordinates of model points ``(N, 3)`` or ``(3,)``."""
        return self.transform.apply(model_xyz)

    def to_dict(self) -> dict:
        """JSON-serialisable summary (angles in radians and degrees, no NaN)."""
        def vec(v):
            return [None if not np.isfinite(x) else float(x) for x in v]

        return {
            "kind": self.kind, "transform": self.transform.to_dict(),
            "sigma0": self.sigma0, "redundancy": int(self.redundancy),
            "control_ids": [str(i) for i in self.control_ids],
            "check_ids": [str(i) for i in self.check_ids],
            "residuals": [{"id": str(i), "v": vec(v)} for i, v in self.residuals.items()],
            "check_errors": [{"id": str(i), "e": vec(v)} for i, v in self.check_errors.items()],
            "rmse_control": dict(zip(_AXES, self.rmse_control)),
            "rmse_check": dict(zip(_AXES, self.rmse_check)),
            "rmse_check_total": self.rmse_check_total,
        }


def absolute_orientation(model_xyz, object_xyz, ids: Sequence | None = None, kind: str = "similarity",
                         weights=None, check_ids: Sequence | None = None, *, max_iter: int = 50,
                         tol: float = 1e-12) -> AbsoluteOrientationResult:
    """Absolute orientation of a model on control points (seed 576-620).

    Parameters
    ----------
    model_xyz : array_like, shape (N, 3)
        Model coordinates ``x`` of the control and check points.
    object_xyz : array_like, shape (N, 3)
        Object coordinates ``X``; NaN on an axis that is not known (planimetric / height
        control, check points known in some axes only).
    ids : sequence, optional
        Point identifiers (default ``0 … N−1``), unique.
    kind : {"similarity", "affine9"}
        7-parameter similarity ``X = X0 + m R x`` or 9-parameter affine ``X = X0 + R M x``
        (seed 584-589).
    weights : array_like, shape (N,) or (N, 3), optional
        Inverse variances per point or coordinate (default 1); forced to 0 where the object
        coordinate is NaN and for the check points.
    check_ids : sequence, optional
        Points excluded from the fit and reported as check points.
    max_iter, tol
        Passed to the fit.

    Returns
    -------
    AbsoluteOrientationResult

    Raises
    ------
    InputError
        Malformed arrays, unknown kind, unknown or duplicate ids.
    TooFewPointsError
        Fewer than 3 full control points or the equivalent in planimetric/height control
        (similarity: ≥ 7 coordinates, ≥ 2 XY and ≥ 3 Z points; affine9: ≥ 9, ≥ 3, ≥ 3).
    CollinearPointsError
        Control points (or the height control points) on one line.
    DatumError, ConvergenceError, CoplanarControlError
        From :mod:`engine.geometry.transform3d` for other degenerate configurations.
    """
    if kind not in _KINDS:
        raise InputError("<input>", None, "kind", f"unknown kind {kind!r}; use one of {', '.join(_KINDS)}")
    x, X = paired_points(model_xyz, object_xyz, "model_xyz", "object_xyz", 3)
    if not np.all(np.isfinite(x)):
        raise InputError("<input>", None, "model_xyz", "non-finite model coordinate")
    n = len(x)
    ids = list(range(n)) if ids is None else list(ids)
    if len(ids) != n:
        raise InputError("<input>", None, "ids", f"{len(ids)} ids for {n} points")
    if len(set(ids)) != n:
        raise InputError("<input>", None, "ids", "duplicate point id")
    check = [] if check_ids is None else list(check_ids)
    unknown = [c for c in check if c not in set(ids)]
    if unknown:
        raise InputError("<input>", None, "check_ids", f"point {unknown[0]!r} is not among the ids")
    is_check = np.array([i in set(check) for i in ids], dtype=bool)
    check_coordinates(x, "model point", ids)
    check_coordinates(np.where(np.isnan(X), 0.0, X), "object point", ids)  # NaN: an axis not known
    W = weight_matrix(weights, n)
    W[~np.isfinite(X)] = 0.0
    W[is_check] = 0.0
    obs = W > 0
    ctrl = ~is_check & obs.any(axis=1)
    n_xy = int(np.sum(obs[:, 0] & obs[:, 1]))
    n_z = int(np.sum(obs[:, 2]))
    n_obs = int(obs.sum())
    u, min_xy = (7, 2) if kind == "similarity" else (9, 3)
    if n_obs < u or n_xy < min_xy or n_z < 3:
        raise TooFewPointsError(
            f"absolute orientation ({kind}, {u} unknowns) needs at least 3 full control points or the "
            f"equivalent (≥ {u} coordinates, ≥ {min_xy} points known in XY, ≥ 3 in Z); got "
            f"{int(np.sum(obs.all(axis=1)))} full, {n_xy} XY, {n_z} Z points, {n_obs} coordinates")
    if _collinear(x[ctrl]):
        raise CollinearPointsError("absolute orientation: the control points are (nearly) collinear; "
                                   "the rotation about their line is undetermined")
    if _collinear(x[obs[:, 2]]):
        raise CollinearPointsError("absolute orientation: the height control points are (nearly) "
                                   "collinear; the tilt about their line is undetermined")
    fit = fit_similarity3d if kind == "similarity" else fit_affine3d
    sel = np.flatnonzero(ctrl)
    T = fit(x[sel], np.where(obs[sel], X[sel], np.nan), W[sel], max_iter=max_iter, tol=tol)
    pred = T.apply(x)
    err = np.where(np.isfinite(X), pred - X, np.nan)
    res = {}
    for k in sel:
        res[ids[k]] = np.where(obs[k], err[k], np.nan)
    chk = {ids[k]: err[k].copy() for k in np.flatnonzero(is_check)}
    vctrl = np.array([res[ids[k]] for k in sel])
    echk = np.array(list(chk.values())) if chk else np.empty((0, 3))
    return AbsoluteOrientationResult(
        kind=kind, transform=T, ids=ids, control_ids=[ids[k] for k in sel],
        check_ids=[ids[k] for k in np.flatnonzero(is_check)], residuals=res, check_errors=chk,
        rmse_control=_rmse(vctrl), rmse_check=_rmse(echk), weights=W, model_xyz=x.copy(),
        object_xyz=X.copy())


# ============================================================================ EO of the model
@dataclass
class OrientedModel(_PointTable):
    """A model brought into object space by :func:`orient_model`.

    Attributes
    ----------
    ids : list
    xyz : ndarray, shape (N, 3)
        Object coordinates of all model points.
    covs : ndarray, shape (N, 3, 3)
        Their covariance (``A Σ_x Aᵀ`` plus, if requested, the transformation's share).
    eo : dict
        Photo name → ``{"X0": (3,), "R": (3, 3), "opk": (3,) rad, "cov": (6, 6) or None,
        "std": (6,) or None}``; ``std`` are ``(σX0, σY0, σZ0, σω, σφ, σκ)`` (radians) propagated
        from the transformation parameters only (the model poses are taken as error-free).
    absolute : AbsoluteOrientationResult
    """

    ids: list
    xyz: np.ndarray
    covs: np.ndarray
    eo: dict
    absolute: AbsoluteOrientationResult

    def to_dict(self) -> dict:
        """JSON-serialisable summary (angles in degrees ``*_deg``)."""
        eo = {}
        for name, e in self.eo.items():
            d = {"X0": [float(v) for v in e["X0"]],
                 "omega_deg": float(np.degrees(e["opk"][0])), "phi_deg": float(np.degrees(e["opk"][1])),
                 "kappa_deg": float(np.degrees(e["opk"][2]))}
            if e["std"] is not None:
                s = e["std"]
                d["std"] = {"X0": float(s[0]), "Y0": float(s[1]), "Z0": float(s[2]),
                            "omega_deg": float(np.degrees(s[3])), "phi_deg": float(np.degrees(s[4])),
                            "kappa_deg": float(np.degrees(s[5]))}
            else:
                d["std"] = None
            eo[str(name)] = d
        std = self.std
        return {"eo": eo,
                "points": [{"id": str(i), "XYZ": [float(v) for v in self.xyz[k]],
                            "std": [float(v) for v in std[k]]} for k, i in enumerate(self.ids)],
                "absolute_orientation": self.absolute.to_dict()}


def _param_jacobian(T: Transform3D, x: np.ndarray) -> np.ndarray:
    """``∂(X0 + A x)/∂θ`` (N, 3, u) for the parameters of a similarity or affine9.

    The same Jacobians the fits in :mod:`engine.geometry.transform3d` iterate with (the translation
    columns do not depend on where x is centred).
    """
    if T.kind == "similarity":
        return _sim_jacobian(x, float(T.m), T.omega, T.phi, T.kappa)
    return _aff9_jacobian(x, T.omega, T.phi, T.kappa, np.asarray(T.scales, float))


def _angle_index(T: Transform3D) -> slice:
    return slice(4, 7) if T.kind == "similarity" else slice(3, 6)


def orient_model(model, result: AbsoluteOrientationResult, *, include_transform_cov: bool = True) -> OrientedModel:
    """Exterior orientation of the model's photos and object coordinates of its points.

    Parameters
    ----------
    model : StereoModel
        Anything with ``ids``, ``xyz`` (N, 3), ``covs`` (N, 3, 3) and ``cameras``
        (name → ``(R_model, C)``).
    result : AbsoluteOrientationResult
        The model's absolute orientation.
    include_transform_cov : bool
        Add the covariance propagated from the transformation parameters
        (``J_θ Σ_θ J_θᵀ``; needs redundancy > 0) to the points' ``A Σ_x Aᵀ``.  The EO
        precision always comes from ``Σ_θ``.

    Returns
    -------
    OrientedModel
        ``X0_photo = X0 + A C`` and ``R_photo = R_T R_model`` (ω, φ, κ by
        :func:`engine.geometry.rotation.opk_from_matrix`), the points' object coordinates and
        covariances.
    """
    T = result.transform
    A = T.matrix
    RT = T.rotation
    x = np.asarray(model.xyz, dtype=np.float64)
    X = T.apply(x)
    covs = np.einsum("ij,njk,lk->nil", A, np.asarray(model.covs, dtype=np.float64), A)
    Sig = T.cov
    if include_transform_cov and Sig is not None and len(x):
        J = _param_jacobian(T, x)
        covs = covs + np.einsum("nai,ij,nbj->nab", J, Sig, J)
    ai = _angle_index(T)
    eo = {}
    for name, (Rm, C) in model.cameras.items():
        Rm = np.asarray(Rm, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        X0 = T.apply(C)
        Rp = RT @ Rm
        opk = np.array(opk_from_matrix(Rp))
        cov = std = None
        if Sig is not None:
            u = len(T.params)
            Jeo = np.zeros((6, u))
            Jeo[0:3] = _param_jacobian(T, C[None])[0]
            # angles: numeric derivative of opk(R(Ω, Φ, K) R_model) w.r.t. the model rotation angles
            ang = np.array([T.omega, T.phi, T.kappa])
            h = 1e-7
            for j in range(3):
                dpl, dmi = ang.copy(), ang.copy()
                dpl[j] += h
                dmi[j] -= h
                op = np.array(opk_from_matrix(matrix_from_opk(*dpl) @ Rm))
                om_ = np.array(opk_from_matrix(matrix_from_opk(*dmi) @ Rm))
                d = (op - om_ + np.pi) % (2 * np.pi) - np.pi
                Jeo[3:6, ai.start + j] = d / (2 * h)
            cov = Jeo @ Sig @ Jeo.T
            std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        eo[name] = {"X0": X0, "R": Rp, "opk": opk, "cov": cov, "std": std}
    return OrientedModel(ids=list(model.ids), xyz=X, covs=covs, eo=eo, absolute=result)
