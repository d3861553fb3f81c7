"""Relative orientation of a stereo pair: rigorous coplanarity adjustment and the classical
closed solutions of von Gruber, Hallert and Jerie; detection of the danger cylinder.

Seed lines 302-575 (relative orientation) and 732-777 (the stepwise solution).

Coplanarity condition (seed 317-321, 743)
-----------------------------------------
The base ``b`` and the two image rays ``r' = R'·(x', y', −f')`` and ``r'' = R''·(x'', y'', −f'')``
(both expressed in the model frame) are coplanar::

    F = det[b; r'; r''] = b · (r' × r'') = 0

"The volume of the parallelepiped spanned by b, k, l must be zero" (seed 325).  Each point
measured on both photos gives one condition; five independent ones fix the five elements.

Parameterisations (seed 391, 410-412, 464-466, 739)
--------------------------------------------------
* ``"dependent"`` — *photo attachment* ("připojení snímku", seed 464, 739): the left photo is the
  model frame (``R' = I``, ``C' = 0``); the unknowns are the right photo's ``b_y``, ``b_z``,
  ``ω''``, ``φ''``, ``κ''`` with ``b_x`` fixed (``C'' = (b_x, b_y, b_z)``, ``R'' =
  Rx(ω'')Ry(φ'')Rz(κ'')``).  "b_x may be chosen freely, often b_x = 1" (seed 754).
* ``"independent"`` — the independent pair (seed 410-412): the base is the model x-axis,
  ``C' = 0``, ``C'' = (b_x, 0, 0)``; the unknowns are ``φ'``, ``κ'``, ``φ''``, ``κ''`` and
  ``Δω = ω' − ω''``.  Only the difference of the ω's is determined (a common rotation about the
  base leaves every ray coplanar), so the datum holds **ω' = 0** and ``ω'' = −Δω``.  Because ω is
  the outer rotation of ``Rx(ω)Ry(φ)Rz(κ)`` about the model x = base axis, this choice loses no
  generality.

Angles have the meaning of ``docs/conventions.md`` (``R`` = world_from_photo); the seed's
``dR = I + [(dω, dφ, dκ)]×`` (seed 337, 743) is :func:`engine.geometry.rotation.small_angle_dR`, so its
differential angles are our angles linearised about zero.

Rigorous adjustment: Gauss-Helmert
----------------------------------
:func:`relative_orientation` adjusts the observations ``l_i = (x'_i, y'_i, x''_i, y''_i)``
under the conditions ``F_i(l̂_i, p) = 0`` (the "condition equations with unknowns" model —
the seed linearises the same determinant, seed 748-752, and iterates it from ``b_y = b_z = 0``
and zero angles, seed 754).  Linearised at the current ``(l̂, p)``::

    A dp + B v + w = 0,   w = F(l̂, p) + B (l − l̂),   A = ∂F/∂p,  B = ∂F/∂l
    M = B Q Bᵀ  (diagonal: one condition per point),  dp = −(Aᵀ M⁻¹ A)⁻¹ Aᵀ M⁻¹ w
    v = Q Bᵀ k,  k = −M⁻¹ (A dp + w)

so the image σ is propagated into each condition and ``σ0² = vᵀ Q⁻¹ v / (N − 5)`` is the
a-posteriori variance factor of the image coordinates; the covariance of the elements is
``σ0² (Aᵀ M⁻¹ A)⁻¹``.  ``B`` is re-evaluated at the adjusted observations each iteration, so the
converged result is the rigorous least-squares solution (not just a weighted Gauss-Markov fit of
the determinant).

Vertical parallax
-----------------
``q = y' − y''`` (seed 387-389: ``y'_s − y''_s = y' + Δy' − y'' − Δy''``, ``0 = q + Δy' − Δy''``).
After orientation both rays are rotated into the *normal case* — base along x, the z-axis the
bisector of the two camera z-axes made perpendicular to the base — and projected with the common
principal distance ``f_n = (f' + f'')/2``::

    p_y = y'_n − y''_n,   y_n = −f_n · n_y / n_z,   n = Nᵀ r

This is zero exactly when the rays are coplanar; it is reported for the *measured* coordinates.

Danger cylinder (seed 538-575)
------------------------------
Relative orientation is unsolvable when the points and both projection centres lie on a
circular cylinder whose axis is parallel to the base (Jerie's condition ``2h1 = (h3 + h5)R``,
``2h2 = (h4 + h6)R`` leads to the circle ``y_F² = 2rh − h²`` through the projection centre, seed
540-566).  The adjustment detects it from the normal matrix: ``N`` is scaled to unit diagonal
(a correlation-type matrix, independent of parameter units) and its condition number
``λ_max/λ_min`` reported.  Above :data:`CRITICAL_CONDITION` :class:`CriticalSurfaceError` is
raised; above :data:`NEAR_CRITICAL_CONDITION` the result carries a warning.  A geometric
diagnostic (a circle through the base line fitted to the model points in the plane
perpendicular to the base) is attached to both.

Closed solutions (seed 395-537)
-------------------------------
:func:`gruber_six_point`, :func:`hallert_relative_orientation` and
:func:`jerie_relative_orientation` are the linearised formulas on the vertical parallaxes at the
six von Gruber points for near-vertical photos; see their docstrings for the assumptions and for
two misprints of the seed that are corrected here.

Photo coordinates are distortion-free, relative to the principal point and in the unit of ``f``
(mm for film cameras); model coordinates are in the unit of ``b_x``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import (ConvergenceError, CriticalSurfaceError, DegenerateGeometryError, InputError,
                     TooFewPointsError)
from ..geometry.rotation import matrix_from_opk, opk_derivatives, opk_from_matrix, rot_x

__all__ = ["RelativeOrientationResult", "relative_orientation", "pair_photo_coords", "gruber_six_point",
           "hallert_relative_orientation", "jerie_relative_orientation", "parameters_from_cameras",
           "cameras_from_parameters", "y_parallax", "danger_cylinder", "PARAMETER_NAMES",
           "CRITICAL_CONDITION", "NEAR_CRITICAL_CONDITION",
           "DANGER_CYLINDER_RELATIVE_RMS"]

#: parameter names of the two parameterisations (angles in radians, lengths in the unit of b_x)
PARAMETER_NAMES = {
    "dependent": ("by", "bz", "omega2", "phi2", "kappa2"),
    "independent": ("phi1", "kappa1", "phi2", "kappa2", "domega"),
}
_ANGLE = {"dependent": (False, False, True, True, True), "independent": (True,) * 5}

#: condition number of the unit-diagonal normal matrix above which the orientation is
#: considered unsolvable (the danger surface; ~ 1/√ε: the smallest eigen-direction is lost)
CRITICAL_CONDITION = 1e10
#: condition number above which a "near critical surface" warning is attached (the worst
#: parameter combination then has a standard deviation ≳ 30× what an orthogonal design gives)
NEAR_CRITICAL_CONDITION = 1e5
#: relative rms deviation of the model points from the fitted danger cylinder below which the
#: cylinder is named as the cause of a (near) singular normal matrix
DANGER_CYLINDER_RELATIVE_RMS = 0.02


# ============================================================================ result
@dataclass
class RelativeOrientationResult:
    """Relative orientation of a pair in the model frame.

    Attributes
    ----------
    method : str
        Parameterisation, ``"dependent"`` or ``"independent"`` (module docstring).
    solver : str
        ``"gauss-helmert"`` (rigorous), ``"unweighted"`` (Gauss-Markov on the determinant),
        ``"gruber"``, ``"hallert"`` or ``"jerie"``.
    names : tuple of str
        Parameter names (:data:`PARAMETER_NAMES`).
    params : ndarray (5,)
        Parameters, angles in radians, ``by``, ``bz`` in the unit of ``bx``.
    std : ndarray (5,) or None
        Standard deviations (a posteriori, ``σ0²N⁻¹``, when the redundancy is > 0; a priori
        otherwise).  None for the (non-adjusted) Gruber solution.
    cov, corr : ndarray (5, 5) or None
        Covariance and correlation matrix of ``params``.
    bx : float
        Fixed base component (dependent) or base length (independent).
    f_left, f_right : float
        Principal distances.
    y_parallax : ndarray (N,)
        Normal-case vertical parallax ``p_y = y'_n − y''_n`` of the measured points with the
        final orientation (unit of f).
    residuals : ndarray (N, 4) or None
        Gauss-Helmert corrections ``v = adjusted − observed`` of ``(x', y', x'', y'')``.
    sigma0 : float or None
        A-posteriori σ0 (None when the redundancy is 0).
    redundancy : int
        ``N − 5`` (rigorous) or ``6 − 5`` (Hallert, Jerie), 0 for Gruber.
    iterations : int
    converged : bool
    condition : float or None
        Condition number of the unit-diagonal normal matrix (danger-surface indicator).
    min_eigenvalue : float or None
        Smallest eigenvalue of the unit-diagonal normal matrix divided by the largest.
    cylinder : dict or None
        Danger-cylinder diagnostic (:func:`danger_cylinder`).
    warnings : list of str
    ids : list
    extra : dict
        Method-specific details: ``start`` (which initial values won) for the adjustment;
        ``q`` (the parallaxes used), ``base_image`` (b'), ``d``, ``v_q`` for the closed solutions.
    """

    method: str
    solver: str
    names: tuple
    params: np.ndarray
    std: np.ndarray | None
    cov: np.ndarray | None
    corr: np.ndarray | None
    bx: float
    f_left: float
    f_right: float
    y_parallax: np.ndarray
    residuals: np.ndarray | None
    sigma0: float | None
    redundancy: int
    iterations: int
    converged: bool
    condition: float | None = None
    min_eigenvalue: float | None = None
    cylinder: dict | None = None
    warnings: list = field(default_factory=list)
    ids: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> float:
        """Parameter by name, e.g. ``res["by"]`` (radians for angles)."""
        return float(self.params[list(self.names).index(name)])

    def model_cameras(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Poses of both photos in the model frame.

        Returns
        -------
        ((R_left, C_left), (R_right, C_right))
            ``R`` (3, 3) ``model_from_photo`` (= world_from_photo of docs/conventions.md) and the
            projection centre ``C`` (3,).  Dependent pair: ``R_left = I``, ``C_left = 0``,
            ``C_right = (bx, by, bz)``; independent pair: ``C_right = (bx, 0, 0)``, ``ω' = 0``.
        """
        return cameras_from_parameters(self.params, self.method, self.bx)

    @property
    def relative_rotation(self) -> np.ndarray:
        """``R_leftᵀ R_right``: the right photo's rotation in the left photo frame."""
        (Rl, _), (Rr, _) = self.model_cameras()
        return Rl.T @ Rr

    @property
    def base_direction(self) -> np.ndarray:
        """Unit base ``R_leftᵀ (C_right − C_left) / |…|`` in the left photo frame."""
        (Rl, Cl), (Rr, Cr) = self.model_cameras()
        b = Rl.T @ (Cr - Cl)
        return b / np.linalg.norm(b)

    @property
    def rms_y_parallax(self) -> float:
        return float(np.sqrt(np.mean(self.y_parallax ** 2)))

    def to_dict(self) -> dict:
        """JSON-ready summary; angles (and their σ) in degrees with ``_deg`` suffixes."""
        par, std = {}, {}
        for k, (n, is_ang) in enumerate(zip(self.names, _ANGLE[self.method])):
            key = n + "_deg" if is_ang else n
            par[key] = float(np.degrees(self.params[k]) if is_ang else self.params[k])
            if self.std is not None:
                std[key] = float(np.degrees(self.std[k]) if is_ang else self.std[k])
        (Rl, Cl), (Rr, Cr) = self.model_cameras()
        cams = {}
        for side, R, C in (("left", Rl, Cl), ("right", Rr, Cr)):
            cams[side] = {"C": [float(v) for v in C],
                          "opk_deg": [float(np.degrees(a)) for a in opk_from_matrix(R)]}
        ids = self.ids if self.ids else list(range(len(self.y_parallax)))
        pts = []
        for i, pid in enumerate(ids):
            pid = int(pid) if isinstance(pid, np.integer) else pid
            row = {"id": pid if isinstance(pid, (int, str)) else str(pid), "py": float(self.y_parallax[i])}
            if self.residuals is not None:
                row["v"] = [float(x) for x in self.residuals[i]]
            pts.append(row)
        return {"method": self.method, "solver": self.solver, "parameters": par,
                "std": std if self.std is not None else None,
                "correlation": self.corr.tolist() if self.corr is not None else None,
                "parameter_order": list(self.names), "bx": float(self.bx),
                "f_left": float(self.f_left), "f_right": float(self.f_right),
                "sigma0": self.sigma0, "redundancy": int(self.redundancy),
                "iterations": int(self.iterations), "converged": bool(self.converged),
                "condition": self.condition, "min_eigenvalue": self.min_eigenvalue,
                "cylinder": self.cylinder, "warnings": list(self.warnings),
                "rms_py": self.rms_y_parallax, "cameras": cams, "points": pts,
                **({"extra": self.extra} if self.extra else {})}


# ============================================================================ geometry helpers
def cameras_from_parameters(params, method: str, bx: float = 1.0):
    """Model-frame poses ``((R_left, C_left), (R_right, C_right))`` of a parameter vector.

    Parameters
    ----------
    params : array_like (5,)
        In the order of :data:`PARAMETER_NAMES` ``[method]`` (radians, unit of ``bx``).
    method : {"dependent", "independent"}
    bx : float
        Fixed base component / base length.
    """
    p = np.asarray(params, dtype=np.float64).reshape(5)
    if method == "dependent":
        by, bz, om, ph, ka = p
        return (np.eye(3), np.zeros(3)), (matrix_from_opk(om, ph, ka), np.array([bx, by, bz], float))
    if method == "independent":
        p1, k1, p2, k2, dw = p
        return ((matrix_from_opk(0.0, p1, k1), np.zeros(3)),
                (matrix_from_opk(-dw, p2, k2), np.array([float(bx), 0.0, 0.0])))
    raise InputError("<input>", None, "method", f"unknown parameterisation {method!r} "
                     "(expected 'dependent' or 'independent')")


def parameters_from_cameras(R_left, C_left, R_right, C_right, method: str = "dependent",
                            bx: float = 1.0) -> np.ndarray:
    """Relative-orientation parameters of two poses given in any common frame.

    The relative geometry (``R_leftᵀR_right`` and the base direction in the left photo frame)
    is re-expressed in the chosen parameterisation with the model scale set by ``bx``.  Used to
    compare a bundle / EO solution with a relative orientation and to convert between the two
    parameterisations.

    Parameters
    ----------
    R_left, R_right : (3, 3) world_from_photo rotations.
    C_left, C_right : (3,) projection centres.
    method : {"dependent", "independent"}
    bx : float
        Dependent pair: the x-component of the base in the left photo frame is scaled to ``bx``;
        independent pair: the base length.

    Returns
    -------
    ndarray (5,)
        Parameters in the order of :data:`PARAMETER_NAMES` ``[method]``.

    Raises
    ------
    DegenerateGeometryError
        Dependent pair with a base (nearly) perpendicular to the left photo's x-axis, or a zero
        base.
    """
    Rl = np.asarray(R_left, float)
    Rr = np.asarray(R_right, float)
    b = Rl.T @ (np.asarray(C_right, float) - np.asarray(C_left, float))
    nb = np.linalg.norm(b)
    if not nb > 0:
        raise DegenerateGeometryError("zero base: the projection centres coincide")
    Rrel = Rl.T @ Rr
    if method == "dependent":
        if abs(b[0]) < 1e-9 * nb:
            raise DegenerateGeometryError("base perpendicular to the left photo's x-axis: b_x cannot be fixed")
        s = bx / b[0]
        om, ph, ka = opk_from_matrix(Rrel)
        return np.array([b[1] * s, b[2] * s, om, ph, ka])
    if method == "independent":
        # model frame: x along the base, rotation about the base such that ω' = 0
        Bm = _base_frame(b / nb, np.array([0.0, 0.0, 1.0]))
        om0 = opk_from_matrix(Bm.T)[0]
        Bm = Bm @ rot_x(om0)
        Rl_m = Bm.T                      # left photo frame -> model frame
        Rr_m = Bm.T @ Rrel
        _, p1, k1 = opk_from_matrix(Rl_m)
        om2, p2, k2 = opk_from_matrix(Rr_m)
        return np.array([p1, k1, p2, k2, -om2])
    raise InputError("<input>", None, "method", f"unknown parameterisation {method!r}")


def _base_frame(e1, up) -> np.ndarray:
    """Right-handed frame ``[e1, e2, e3]`` (columns) with e3 the part of ``up`` ⟂ e1."""
    e1 = np.asarray(e1, float) / np.linalg.norm(e1)
    e3 = np.asarray(up, float) - np.dot(up, e1) * e1
    n3 = np.linalg.norm(e3)
    if n3 < 1e-9:  # up parallel to the base: any perpendicular
        e3 = np.cross(e1, [0.0, 1.0, 0.0] if abs(e1[1]) < 0.9 else [1.0, 0.0, 0.0])
        n3 = np.linalg.norm(e3)
    e3 = e3 / n3
    e2 = np.cross(e3, e1)
    return np.column_stack([e1, e2, e3])


def _normal_frame(cams) -> np.ndarray:
    """Normal-case frame (columns, in model coordinates): x along the base, z the bisector of
    the two camera z-axes made perpendicular to the base."""
    (Rl, Cl), (Rr, Cr) = cams
    return _base_frame(Cr - Cl, Rl[:, 2] + Rr[:, 2])


def _rays(xy, R, f):
    rho = np.column_stack([xy[:, 0], xy[:, 1], np.full(len(xy), -float(f))])
    return rho, rho @ R.T


def y_parallax(xy_left, xy_right, cam_left, cam_right, f_left: float, f_right: float | None = None,
               f_normal: float | None = None) -> np.ndarray:
    """Normal-case vertical parallax ``p_y = y'_n − y''_n`` of corresponding points.

    Both rays are rotated into the normal-case frame of the pair (base along x, z the bisector
    of the camera z-axes ⟂ base) and projected with ``f_normal`` (default ``(f' + f'')/2``);
    for near-vertical photos with a base along x this is the seed's ``q = y' − y''``
    (seed 387-389) after the orientation.

    Parameters
    ----------
    xy_left, xy_right : (N, 2) photo coordinates.
    cam_left, cam_right : (R, C) poses in a common (model) frame.
    f_left, f_right : principal distances.
    f_normal : principal distance of the normal-case images.

    Returns
    -------
    ndarray (N,)
    """
    xl = np.asarray(xy_left, float).reshape(-1, 2)
    xr = np.asarray(xy_right, float).reshape(-1, 2)
    f_right = f_left if f_right is None else f_right
    fn = 0.5 * (f_left + f_right) if f_normal is None else float(f_normal)
    Nf = _normal_frame((cam_left, cam_right))
    _, rl = _rays(xl, np.asarray(cam_left[0], float), f_left)
    _, rr = _rays(xr, np.asarray(cam_right[0], float), f_right)
    nl = rl @ Nf
    nr = rr @ Nf
    with np.errstate(divide="ignore", invalid="ignore"):
        return -fn * nl[:, 1] / nl[:, 2] + fn * nr[:, 1] / nr[:, 2]


def _ray_midpoints(rl, rr, Cl, Cr):
    """Closest-approach midpoints of ray pairs and the ray parameters (λ', λ'')."""
    b = Cr - Cl
    a11 = np.einsum("ij,ij->i", rl, rl)
    a22 = np.einsum("ij,ij->i", rr, rr)
    a12 = np.einsum("ij,ij->i", rl, rr)
    c1 = rl @ b
    c2 = rr @ b
    det = a11 * a22 - a12 ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        lam1 = (c1 * a22 - c2 * a12) / det
        lam2 = (c1 * a12 - c2 * a11) / det
    P = 0.5 * ((Cl + lam1[:, None] * rl) + (Cr + lam2[:, None] * rr))
    return P, lam1, lam2


def danger_cylinder(points, C_left, C_right) -> dict:
    """Fit the danger cylinder of seed 538-575 to model points.

    The cylinder has its axis parallel to the base and passes through both projection centres;
    in the plane perpendicular to the base it is the "danger circle" ``y_F² = 2rh − h²`` through
    the (common) projection of the centres (seed 542-560).  Writing the points in that plane
    as ``(η, ζ)`` relative to the base line, the circle ``η² + ζ² = 2aη + 2cζ`` is fitted by
    linear least squares.

    Parameters
    ----------
    points : (N, 3) model points.
    C_left, C_right : (3,) projection centres.

    Returns
    -------
    dict
        ``radius``, ``axis`` (the cylinder axis point in the (η, ζ) plane, model units),
        ``rms`` (radial rms deviation of the points from the cylinder, model units) and
        ``relative_rms`` (``rms`` divided by the mean distance of the points from the base
        line — ~0 means the points lie on the danger cylinder).
    """
    P = np.asarray(points, float).reshape(-1, 3)
    Cl = np.asarray(C_left, float)
    b = np.asarray(C_right, float) - Cl
    B = _base_frame(b, [0.0, 0.0, 1.0])
    Q = (P - Cl) @ B
    eta, zeta = Q[:, 1], Q[:, 2]
    ok = np.isfinite(eta) & np.isfinite(zeta)
    eta, zeta = eta[ok], zeta[ok]
    dist = np.hypot(eta, zeta)
    if len(eta) < 3 or not np.mean(dist) > 0:
        return {"radius": None, "axis": None, "rms": None, "relative_rms": None}
    G = np.column_stack([2 * eta, 2 * zeta])
    sol, *_ = np.linalg.lstsq(G, eta ** 2 + zeta ** 2, rcond=None)
    a, c = sol
    rad = float(np.hypot(a, c))
    dev = np.hypot(eta - a, zeta - c) - rad
    rms = float(np.sqrt(np.mean(dev ** 2)))
    return {"radius": rad, "axis": [float(a), float(c)], "rms": rms,
            "relative_rms": float(rms / np.mean(dist))}


# ============================================================================ input checks
def _as_points(xy, name):
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError("<input>", None, name, f"expected an (N, 2) array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError("<input>", None, name, "non-finite photo coordinates")
    return a


def _check_pair(xy_left, xy_right, f_left, f_right, need: int = 5):
    xl = _as_points(xy_left, "xy_left")
    xr = _as_points(xy_right, "xy_right")
    if len(xl) != len(xr):
        raise InputError("<input>", None, "xy_right", f"{len(xr)} points, but xy_left has {len(xl)}")
    fl = float(f_left)
    fr = fl if f_right is None else float(f_right)
    for nm, v in (("f_left", fl), ("f_right", fr)):
        if not (np.isfinite(v) and v > 0):
            raise InputError("<input>", None, nm, f"principal distance must be > 0, got {v}")
    if len(xl) < need:
        raise TooFewPointsError(f"relative orientation needs at least {need} points, got {len(xl)}")
    for nm, a in (("left", xl), ("right", xr)):
        s = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
        if not s[0] > 0 or s[1] < 1e-9 * s[0]:
            raise DegenerateGeometryError(f"the points are collinear in the {nm} photo: their rays lie in "
                                          "one plane through the projection centre and cannot fix the orientation")
    return xl, xr, fl, fr


def _sigma_matrix(sigma, n):
    if sigma is None:
        return np.ones((n, 4))
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim == 0:
        s = np.full((n, 4), float(s))
    elif s.shape == (n,):
        s = np.repeat(s[:, None], 4, axis=1)
    elif s.shape == (n, 2):  # per point: σ left, σ right
        s = np.repeat(s, 2, axis=1)
    elif s.shape == (n, 4):
        s = s.copy()
    else:
        raise InputError("<input>", None, "sigma", f"expected a scalar, (N,), (N, 2) or (N, 4), got {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError("<input>", None, "sigma", "image σ must be finite and > 0")
    return s


# ============================================================================ rigorous solution
def _linearise(method, p, bx, xl, xr, fl, fr):
    """F, A = ∂F/∂p (N, 5) and B = ∂F/∂(x', y', x'', y'') (N, 4) at (l̂ = (xl, xr), p)."""
    (Rl, Cl), (Rr, Cr) = cameras_from_parameters(p, method, bx)
    b = Cr - Cl
    rho_l, rl = _rays(xl, Rl, fl)
    rho_r, rr = _rays(xr, Rr, fr)
    cr = np.cross(rl, rr)
    F = cr @ b
    n = len(xl)
    A = np.empty((n, 5))
    if method == "dependent":
        A[:, 0] = cr[:, 1]
        A[:, 1] = cr[:, 2]
        for k, dR in enumerate(opk_derivatives(*p[2:])):
            A[:, 2 + k] = np.cross(rl, rho_r @ dR.T) @ b
    else:
        _, dpl, dkl = opk_derivatives(0.0, p[0], p[1])
        dwr, dpr, dkr = opk_derivatives(-p[4], p[2], p[3])
        A[:, 0] = np.cross(rho_l @ dpl.T, rr) @ b
        A[:, 1] = np.cross(rho_l @ dkl.T, rr) @ b
        A[:, 2] = np.cross(rl, rho_r @ dpr.T) @ b
        A[:, 3] = np.cross(rl, rho_r @ dkr.T) @ b
        A[:, 4] = -(np.cross(rl, rho_r @ dwr.T) @ b)
    # F = r'·(r''×b) = r''·(b×r'); ∂F/∂ρ' = R'ᵀ(r''×b), ∂F/∂ρ'' = R''ᵀ(b×r'')
    Bl = np.cross(rr, b) @ Rl
    Br = np.cross(b, rl) @ Rr
    Bm = np.column_stack([Bl[:, :2], Br[:, :2]])
    return F, A, Bm


def _normalised_eig(N):
    d = np.sqrt(np.diag(N))
    if not np.all(d > 0):
        return 0.0, np.inf
    Nn = N / np.outer(d, d)
    w = np.linalg.eigvalsh(Nn)
    lam = max(w[0], 0.0) / w[-1]
    return float(lam), (float(w[-1] / w[0]) if w[0] > 0 else np.inf)


def _cylinder_for(cams, xl, xr, fl, fr):
    (Rl, Cl), (Rr, Cr) = cams
    _, rl = _rays(xl, Rl, fl)
    _, rr = _rays(xr, Rr, fr)
    P, lam1, lam2 = _ray_midpoints(rl, rr, Cl, Cr)
    return danger_cylinder(P, Cl, Cr), lam1, lam2


def _critical_message(cond, cyl):
    msg = f"condition {cond:.1e} of the normalised normal matrix"
    rel = cyl.get("relative_rms") if cyl else None
    if rel is not None and rel < DANGER_CYLINDER_RELATIVE_RMS:
        msg += (f"; the model points lie within {100 * rel:.2g} % (rms) of a cylinder of radius "
                f"{cyl['radius']:.4g} through both projection centres with its axis parallel to the base "
                "(the danger cylinder, seed 538-575)")
    elif rel is not None:
        msg += (f"; the points are not close to a danger cylinder (rms deviation {100 * rel:.2g} %): "
                "too few or badly distributed points, or another critical surface")
    return msg


def _essential_initial(xl, xr, fl, fr, method, bx):
    """Starting values from the essential matrix (linear 8-point on the image vectors).

    With the left photo as model frame the coplanarity reads ``ρ''ᵀ E ρ' = 0`` with
    ``E = R''ᵀ[b]×``; of the four decompositions the one with the most points in front of both
    photos is taken and converted to ``method``.  Returns None when it cannot be formed.
    """
    if len(xl) < 8 or (method == "independent" and bx < 0):
        return None
    a = np.column_stack([xl / fl, -np.ones(len(xl))])
    c = np.column_stack([xr / fr, -np.ones(len(xr))])
    G = (c[:, :, None] * a[:, None, :]).reshape(len(a), 9)
    try:
        _, sv, Vt = np.linalg.svd(G)
        E = Vt[-1].reshape(3, 3)
        U, _, Wt = np.linalg.svd(E)
    except np.linalg.LinAlgError:
        return None
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Wt) < 0:
        Wt = -Wt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    best, best_front = None, -1
    for Rs in (U @ W @ Wt, U @ W.T @ Wt):
        for t in (U[:, 2], -U[:, 2]):
            Rr = Rs.T
            b = -Rr @ t
            _, rl = _rays(xl, np.eye(3), fl)
            _, rr = _rays(xr, Rr, fr)
            _, l1, l2 = _ray_midpoints(rl, rr, np.zeros(3), b)
            front = int(np.sum((l1 > 0) & (l2 > 0)))
            if front > best_front:
                best, best_front = (Rr, b), front
    Rr, b = best
    try:
        if method == "dependent" and b[0] * bx < 0:
            b = -b  # keep the sign of the given bx; cheirality is re-checked after the adjustment
        return parameters_from_cameras(np.eye(3), np.zeros(3), Rr, b, method, bx)
    except DegenerateGeometryError:
        return None


def _adjust(method, p, bx, xl, xr, fl, fr, Q, adjustment, max_iter, tol):
    """Core iteration; returns (p, v, iterations, converged, last_step)."""
    n = len(xl)
    is_ang = np.array(_ANGLE[method])
    scale = np.where(is_ang, 1.0, 1.0 / abs(bx))
    lobs = np.column_stack([xl, xr])
    v = np.zeros((n, 4))
    converged = False
    prev_step = np.inf
    step = np.inf
    it = 0
    for it in range(1, max_iter + 1):
        lh = lobs + v
        F, A, B = _linearise(method, p, bx, lh[:, :2], lh[:, 2:], fl, fr)
        if adjustment == "gauss-helmert":
            w = F - np.einsum("ij,ij->i", B, v)
            M = np.einsum("ij,ij->i", B * B, Q)
            if not np.all(M > 0):
                raise DegenerateGeometryError("a condition has zero sensitivity to its observations "
                                              "(a point on the base line / at an epipole)")
        else:
            w = F
            M = np.ones(n)
        Wm = 1.0 / M
        N = A.T @ (A * Wm[:, None])
        if not np.all(np.isfinite(N)):
            raise ConvergenceError(f"relative orientation diverged at iteration {it} (non-finite normal matrix)")
        _, cond = _normalised_eig(N)
        if cond > CRITICAL_CONDITION:
            cyl, _, _ = _cylinder_for(cameras_from_parameters(p, method, bx), xl, xr, fl, fr)
            raise CriticalSurfaceError("relative orientation is unsolvable (critical surface): "
                                       + _critical_message(cond, cyl))
        dp = -np.linalg.solve(N, A.T @ (w * Wm))
        if adjustment == "gauss-helmert":
            k = -(A @ dp + w) * Wm
            v = Q * B * k[:, None]
        p = p + dp
        if not np.all(np.isfinite(p)):
            raise ConvergenceError(f"relative orientation diverged at iteration {it}")
        p[is_ang] = np.angle(np.exp(1j * p[is_ang]))  # keep angles in (−π, π]
        step = float(np.max(np.abs(dp) * scale))
        if step < tol or (step < 1e-10 and step > 0.25 * prev_step):
            converged = True
            break
        prev_step = step
    return p, v, it, converged, step


def pair_photo_coords(project, left: str, right: str):
    """The points measured in both images ``left`` and ``right`` of a project and their
    distortion-free photo coordinates: the input of :func:`relative_orientation`.

    Parameters
    ----------
    project : engine.project.Project
        Both image ids must exist in it (the callers check and word that error themselves).
    left, right : str
        Image ids.

    Returns
    -------
    ids : list of str
        Common point ids, in the order of ``left``'s observations.
    xy_left, xy_right : (N, 2) float ndarray
        Photo coordinates (px, distortion removed) in the two images.
    f_left, f_right : float
        Principal distances (px) of the two cameras.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 5 common points.
    """
    obs_l = {o.point: o for o in project.observations_of_image(left)}
    obs_r = {o.point: o for o in project.observations_of_image(right)}
    ids = [k for k in obs_l if k in obs_r]
    if len(ids) < 5:
        raise DegenerateGeometryError(f"images {left} and {right} share {len(ids)} measured points; "
                                      "relative orientation needs at least 5")
    cl, cr = project.camera_of(left), project.camera_of(right)
    xl = cl.pixel_to_photo_corrected(np.array([obs_l[k].uv for k in ids]))
    xr = cr.pixel_to_photo_corrected(np.array([obs_r[k].uv for k in ids]))
    return ids, xl, xr, cl.f, cr.f


def relative_orientation(xy_left, xy_right, f_left: float, f_right: float | None = None,
                         method: str = "dependent", bx: float = 1.0, sigma=None,
                         ids: Sequence | None = None, initial=None, max_iter: int = 50,
                         tol: float = 1e-12, *, adjustment: str = "gauss-helmert") -> RelativeOrientationResult:
    """Rigorous relative orientation on the coplanarity condition (Gauss-Helmert model).

    Seed 317-321 and 739-754: ``det[b; r'; r''] = 0`` per point, linearised and iterated from
    ``b_y = b_z = 0`` and zero angles (unless ``initial`` is given); see the module docstring
    for the adjustment model and the parameterisations.

    Parameters
    ----------
    xy_left, xy_right : array_like (N, 2)
        Distortion-free photo coordinates (x right, y up, relative to the principal point, unit
        of f) of N ≥ 5 points measured on both photos.
    f_left : float
        Principal distance of the left photo.
    f_right : float, optional
        Principal distance of the right photo (default ``f_left``).
    method : {"dependent", "independent"}
        Parameterisation: dependent pair / photo attachment (``by, bz, ω'', φ'', κ''``) or
        independent pair (``φ', κ', φ'', κ'', Δω = ω' − ω''`` with ω' = 0).
    bx : float
        Fixed base component (dependent) or base length (independent); sets the model scale.
    sigma : None, float or array_like (N,), (N, 2) or (N, 4)
        Image σ in the unit of f: one for all, per point, per point and photo, or per coordinate
        ``(x', y', x'', y'')``.  None = 1 (σ0 is then the rms-type image correction).
    ids : sequence, optional
        Point identifiers (reported in ``to_dict``).
    initial : array_like (5,), optional
        Starting parameters in the order of :data:`PARAMETER_NAMES` ``[method]`` (radians).
        Default: zeros (near-vertical photos, base along the photo x-axis, seed 754); with
        N ≥ 8 points a second start from the essential matrix is also tried, and the solution
        with the fewest points behind the cameras (then the smallest ``vᵀPv``) is kept.
    max_iter : int
        Maximum number of iterations.
    tol : float
        Convergence threshold on the largest correction (radians, and length relative to
        ``|bx|``).  Iteration also stops when the corrections stagnate at the float64 noise
        floor (< 1e-10).
    adjustment : {"gauss-helmert", "unweighted"}
        ``"gauss-helmert"`` (default): the rigorous adjustment of the image coordinates.
        ``"unweighted"``: Gauss-Markov on the determinant values with unit weights (the
        textbook solution of e.g. Wolf & Dewitt: ``dp = −(AᵀA)⁻¹AᵀF``); σ0 is then in units
        of the determinant and ``residuals`` is None.  Provided to reproduce such solutions.

    Returns
    -------
    RelativeOrientationResult

    Raises
    ------
    InputError
        Malformed input (shapes, non-finite values, f ≤ 0, bx = 0, unknown method).
    TooFewPointsError
        Fewer than 5 points.
    DegenerateGeometryError
        Points collinear in one photo.
    CriticalSurfaceError
        The normal matrix is singular (condition > :data:`CRITICAL_CONDITION`): the points
        and both projection centres lie on a danger surface (seed 538-575).
    ConvergenceError
        The iteration diverged or did not converge within ``max_iter``.
    """
    if method not in PARAMETER_NAMES:
        raise InputError("<input>", None, "method", f"unknown parameterisation {method!r} "
                         "(expected 'dependent' or 'independent')")
    if adjustment not in ("gauss-helmert", "unweighted"):
        raise InputError("<input>", None, "adjustment", f"unknown adjustment {adjustment!r} "
                         "(expected 'gauss-helmert' or 'unweighted')")
    xl, xr, fl, fr = _check_pair(xy_left, xy_right, f_left, f_right)
    bx = float(bx)
    if not (np.isfinite(bx) and bx != 0):
        raise InputError("<input>", None, "bx", f"base component must be finite and non-zero, got {bx}")
    n = len(xl)
    ids = list(ids) if ids is not None else list(range(n))
    if len(ids) != n:
        raise InputError("<input>", None, "ids", f"{len(ids)} ids for {n} points")
    S = _sigma_matrix(sigma, n)
    Q = S ** 2
    if initial is None:
        starts = [("zero", np.zeros(5))]
        e0 = _essential_initial(xl, xr, fl, fr, method, bx)
        if e0 is not None:
            starts.append(("essential", e0))
    else:
        p0 = np.asarray(initial, dtype=np.float64).reshape(-1)
        if p0.shape != (5,) or not np.all(np.isfinite(p0)):
            raise InputError("<input>", None, "initial", "expected 5 finite parameters")
        starts = [("given", p0.copy())]

    best, first_error = None, None
    for label, p0 in starts:
        try:
            p, v, it, converged, step = _adjust(method, p0.copy(), bx, xl, xr, fl, fr, Q, adjustment,
                                                max_iter, tol)
        except (ConvergenceError, CriticalSurfaceError, np.linalg.LinAlgError) as e:
            first_error = first_error or e
            continue
        if not converged and step >= 1e-6:
            first_error = first_error or ConvergenceError(
                f"relative orientation did not converge in {max_iter} iterations (last correction "
                f"{step:.2e}); give better initial values")
            continue
        cams = cameras_from_parameters(p, method, bx)
        _, rl = _rays(xl, cams[0][0], fl)
        _, rr = _rays(xr, cams[1][0], fr)
        _, l1, l2 = _ray_midpoints(rl, rr, cams[0][1], cams[1][1])
        behind = int(np.sum(~((l1 > 0) & (l2 > 0))))
        if adjustment == "gauss-helmert":
            cost = float(np.sum(v * v / Q))
        else:
            cost = float(np.sum(_linearise(method, p, bx, xl, xr, fl, fr)[0] ** 2))
        key = (behind, cost)
        if best is None or key < best[0]:
            best = (key, label, p, v, it, converged, step, behind)
        if behind == 0 and label == "zero":
            break  # the seed's start worked: no need for the essential-matrix start
    if best is None:
        if isinstance(first_error, np.linalg.LinAlgError):
            raise ConvergenceError(f"relative orientation failed: {first_error}")
        raise first_error
    (_, cost), label, p, v, it, converged, step, behind = best
    warnings: list[str] = []
    if not converged:
        warnings.append(f"not converged after {max_iter} iterations (last correction {step:.1e})")
    if label == "essential":
        warnings.append("started from the essential-matrix solution (the zero start failed)")
    # final linearisation at the solution for the precision
    lh = np.column_stack([xl, xr]) + v
    F, A, B = _linearise(method, p, bx, lh[:, :2], lh[:, 2:], fl, fr)
    M = np.einsum("ij,ij->i", B * B, Q) if adjustment == "gauss-helmert" else np.ones(n)
    N = A.T @ (A / M[:, None])
    lam, cond = _normalised_eig(N)
    cams = cameras_from_parameters(p, method, bx)
    cyl, lam1, lam2 = _cylinder_for(cams, xl, xr, fl, fr)
    if cond > CRITICAL_CONDITION:
        raise CriticalSurfaceError("relative orientation is unsolvable (critical surface): "
                                   + _critical_message(cond, cyl))
    if cond > NEAR_CRITICAL_CONDITION:
        warnings.append("near critical surface: " + _critical_message(cond, cyl))
    if behind:
        warnings.append(f"{behind} point(s) intersect behind a projection centre: the solution may be the "
                        "mirror image; give initial values")
    red = n - 5
    sigma0 = float(np.sqrt(cost / red)) if red > 0 else None
    cov = (sigma0 ** 2 if sigma0 is not None else 1.0) * np.linalg.inv(N)
    std = np.sqrt(np.diag(cov))
    corr = cov / np.outer(std, std)
    py = y_parallax(xl, xr, cams[0], cams[1], fl, fr)
    return RelativeOrientationResult(
        method=method, solver=adjustment, names=PARAMETER_NAMES[method], params=p, std=std, cov=cov,
        corr=corr, bx=bx, f_left=fl, f_right=fr, y_parallax=py,
        residuals=v if adjustment == "gauss-helmert" else None, sigma0=sigma0,
        redundancy=red, iterations=it, converged=converged, condition=cond, min_eigenvalue=lam,
        cylinder=cyl, warnings=warnings, ids=ids, extra={"start": label})


# ============================================================================ closed solutions
def _gruber_inputs(xy_left, xy_right, f, base, d):
    xl, xr, f, _ = _check_pair(xy_left, xy_right, f, None, need=6)
    if len(xl) != 6:
        raise InputError("<input>", None, "xy_left", f"the six von Gruber points 1..6 are needed, got {len(xl)}")
    q = xl[:, 1] - xr[:, 1]                       # vertical parallax q = y' − y'' (seed 387-389)
    px = xl[:, 0] - xr[:, 0]                      # x-parallax
    bp = float(np.mean(px)) if base is None else float(base)
    dd = float(np.mean(np.abs(np.r_[xl[2:, 1], xr[2:, 1]]))) if d is None else float(d)
    if not (bp > 0 and dd > 0):
        raise DegenerateGeometryError(f"von Gruber layout needs a positive image base and ordinate "
                                      f"(b' = {bp:.4g}, d = {dd:.4g})")
    return xl, xr, f, q, px, bp, dd


def _layout_warnings(xl, xr, bp, dd, tol=0.25):
    """Warnings when the points depart from the standard layout of seed 414-420."""
    ideal_l = np.array([[0, 0], [bp, 0], [0, dd], [bp, dd], [0, -dd], [bp, -dd]], float)
    dev = np.max(np.abs(xl - ideal_l)) / max(bp, dd)
    if dev > tol:
        return [f"points depart from the von Gruber layout by up to {100 * dev:.0f} % of the base "
                "(expected order 1..6: left nadir, right nadir, then +d and −d above each): the closed "
                "formulas assume the standard layout"]
    return []


def _closed_result(method, solver, params, bx, f, xl, xr, q, bp, dd, std=None, cov=None, sigma0=None,
                   red=0, warnings=(), ids=None, extra=None):
    cams = cameras_from_parameters(params, method, bx)
    py = y_parallax(xl, xr, cams[0], cams[1], f, f)
    corr = None
    if cov is not None:
        corr = cov / np.outer(std, std)
    ex = {"q": [float(x) for x in q], "base_image": bp, "d": dd}
    if extra:
        ex.update(extra)
    return RelativeOrientationResult(
        method=method, solver=solver, names=PARAMETER_NAMES[method], params=np.asarray(params, float),
        std=std, cov=cov, corr=corr, bx=float(bx), f_left=f, f_right=f, y_parallax=py, residuals=None,
        sigma0=sigma0, redundancy=red, iterations=1, converged=True, warnings=list(warnings),
        ids=list(ids) if ids is not None else list(range(len(xl))), extra=ex)


def gruber_six_point(xy_left, xy_right, f: float, method: str = "independent", bx: float | None = None,
                     base: float | None = None, d: float | None = None,
                     ids: Sequence | None = None) -> RelativeOrientationResult:
    """Closed (non-adjusted) relative orientation from the six von Gruber points (seed 395-470).

    Assumptions (those of the seed's derivation, seed 331-393): near-vertical photos with the
    base along the photo x-axis, all angles small enough that products of corrections are
    negligible, flat terrain (every point at the depth f in image scale), and the points in the
    standard layout of the table of seed 414-420, **in this order**::

        point  left (x', y')   right (x'', y'')
          1      (0,   0)        (−b', 0)
          2      (b',  0)        (0,   0)
          3      (0,  +d)        (−b', +d)
          4      (b', +d)        (0,  +d)
          5      (0,  −d)        (−b', −d)
          6      (b', −d)        (0,  −d)

    The vertical parallaxes are ``q_i = y'_i − y''_i``.

    ``method="independent"`` — the seed's closed formulas (seed 442-462, ρ = 1 for radians)::

        Δω   = −f/(4d²) · (q3 + q4 + q5 + q6 − 2q1 − 2q2)
        dφ'' = f/(2b'd) · (q3 − q5),     dφ' = f/(2b'd) · (q4 − q6)
        dκ'' = −(q1 + f Δω)/b',          dκ' = −(q2 + f Δω)/b'

    ``method="dependent"`` — photo attachment: the seed gives the six equations (seed 466-470)
    but no closed solution; eliminating in the same way::

        ω''  = f/(4d²) · (q3 + q4 + q5 + q6 − 2q1 − 2q2)      [(3+4+5+6) − 2(1+2)]
        φ''  = f/(2b'd) · (q3 − q4 − q5 + q6)                  [(3−4) − (5−6)]
        κ''  = (q2 − q1)/b'                                    [2 − 1]
        b_z  = f/(2d) · (q4 − q6)                              [4 − 6]
        b_y  = q2 − f ω''                                      [2]

    with ``b_y``, ``b_z`` in image scale (base b'), returned multiplied by ``bx/b'``.

    Parameters
    ----------
    xy_left, xy_right : (6, 2) photo coordinates of points 1..6.
    f : float
        Principal distance (both photos).
    method : {"independent", "dependent"}
    bx : float, optional
        Model base (default b', i.e. a model at image scale).
    base, d : float, optional
        Image base b' and Gruber ordinate d (default: the mean x-parallax of the six points and the
        mean |y| of points 3-6 in both photos).
    ids : sequence, optional

    Returns
    -------
    RelativeOrientationResult
        ``solver="gruber"``, no precision (no redundancy is used), ``extra`` holds q, b', d.
    """
    xl, xr, f, q, px, bp, dd = _gruber_inputs(xy_left, xy_right, f, base, d)
    bx = bp if bx is None else float(bx)
    q1, q2, q3, q4, q5, q6 = q
    if method == "independent":
        dw = -f / (4 * dd ** 2) * (q3 + q4 + q5 + q6 - 2 * q1 - 2 * q2)
        p2 = f / (2 * bp * dd) * (q3 - q5)
        p1 = f / (2 * bp * dd) * (q4 - q6)
        k2 = -(q1 + f * dw) / bp
        k1 = -(q2 + f * dw) / bp
        params = np.array([p1, k1, p2, k2, dw])
    elif method == "dependent":
        om = f / (4 * dd ** 2) * (q3 + q4 + q5 + q6 - 2 * q1 - 2 * q2)
        ph = f / (2 * bp * dd) * (q3 - q4 - q5 + q6)
        ka = (q2 - q1) / bp
        bz = f / (2 * dd) * (q4 - q6)
        by = q2 - f * om
        params = np.array([by * bx / bp, bz * bx / bp, om, ph, ka])
    else:
        raise InputError("<input>", None, "method", f"unknown parameterisation {method!r}")
    return _closed_result(method, "gruber", params, bx, f, xl, xr, q, bp, dd,
                          warnings=_layout_warnings(xl, xr, bp, dd), ids=ids)


def _hallert_design(bp, dd, f, h=None):
    """Design matrix of the seed's adjusted tables (Hallert seed 483-489, Jerie 522-528) in the
    unknown order (dκ', dκ'', dφ', dφ'', Δω), ``v = A x − q``, with Δω = ω' − ω''.

    Hallert: the Δω column is ``−f`` (points 1, 2) and ``−(f + d²/f)``; Jerie replaces it by
    ``−h_i`` and ``−h_i R`` (``R = 1 + r²``, ``r = d/f``) — see :func:`jerie_relative_orientation`
    for the sign.
    """
    r = dd / f
    R = 1 + r * r
    if h is None:
        h = np.full(6, f)
    fac = np.array([1, 1, R, R, R, R]) * h
    A = np.zeros((6, 5))
    A[[1, 3, 5], 0] = -bp
    A[[0, 2, 4], 1] = -bp
    A[3, 2], A[5, 2] = bp * r, -bp * r
    A[2, 3], A[4, 3] = bp * r, -bp * r
    A[:, 4] = -fac
    return A


def hallert_relative_orientation(xy_left, xy_right, f: float, bx: float | None = None,
                                 base: float | None = None, d: float | None = None,
                                 ids: Sequence | None = None) -> RelativeOrientationResult:
    """Hallert's adjusted relative orientation of an independent pair in flat terrain
    (seed 471-511).

    The six von Gruber points (order and assumptions of :func:`gruber_six_point`: near-vertical
    photos, base along x, flat terrain, standard layout) give six parallax equations in five
    unknowns (the table of seed 483-489)::

        v_q = −x' dκ' + x'' dκ'' + (x'y'/f) dφ' − (x''y''/f) dφ'' − (f + y'²/f) Δω − q

    whose least-squares solution (seed 493-499, ``N x̂ = n``) is, in closed form (seed 505-510,
    ρ = 1)::

        dκ'  = −[q1(6f² + 4d²) + q2(6f² + 8d²) − (q3 + q5)(3f² + 2d²) − (q4 + q6)(3f² − 2d²)] / (12 b' d²)
        dκ'' = −[q1(6f² + 8d²) + q2(6f² + 4d²) − (q3 + q5)(3f² − 2d²) − (q4 + q6)(3f² + 2d²)] / (12 b' d²)
        dφ'  = f/(2b'd) · (q4 − q6),     dφ'' = f/(2b'd) · (q3 − q5)
        Δω   = −f/(4d²) · (q3 + q4 + q5 + q6 − 2q1 − 2q2)

    **Correction of the seed:** seed 505-506 print ``6f + 4y'²`` and ``6f + 8y'²``; these are
    dimensionally inconsistent with ``3f² ± 2y'²`` in the same bracket.  Solving the seed's own
    normal equations gives ``6f²`` (tested: the closed formulas equal ``lstsq`` of the table).
    dφ and Δω coincide with Gruber's; only dκ', dκ'' use all six points.

    Parameters
    ----------
    xy_left, xy_right : (6, 2) photo coordinates of points 1..6.
    f : float
    bx : float, optional
        Model base length (default b').
    base, d : float, optional
        Image base and Gruber ordinate (defaults as in :func:`gruber_six_point`).
    ids : sequence, optional

    Returns
    -------
    RelativeOrientationResult
        Independent pair, ``solver="hallert"``, redundancy 1, σ0 from the parallax residuals
        ``v_q`` (``extra["v_q"]``) and the precision ``σ0²(AᵀA)⁻¹``.
    """
    xl, xr, f, q, px, bp, dd = _gruber_inputs(xy_left, xy_right, f, base, d)
    bx = bp if bx is None else float(bx)
    q1, q2, q3, q4, q5, q6 = q
    F2, D2 = f * f, dd * dd
    k1 = -(q1 * (6 * F2 + 4 * D2) + q2 * (6 * F2 + 8 * D2) - (q3 + q5) * (3 * F2 + 2 * D2)
           - (q4 + q6) * (3 * F2 - 2 * D2)) / (12 * bp * D2)
    k2 = -(q1 * (6 * F2 + 8 * D2) + q2 * (6 * F2 + 4 * D2) - (q3 + q5) * (3 * F2 - 2 * D2)
           - (q4 + q6) * (3 * F2 + 2 * D2)) / (12 * bp * D2)
    p1 = f / (2 * bp * dd) * (q4 - q6)
    p2 = f / (2 * bp * dd) * (q3 - q5)
    dw = -f / (4 * D2) * (q3 + q4 + q5 + q6 - 2 * q1 - 2 * q2)
    A = _hallert_design(bp, dd, f)
    x = np.array([k1, k2, p1, p2, dw])
    vq = A @ x - q
    s0 = float(np.sqrt(vq @ vq))
    perm = [2, 0, 3, 1, 4]  # (dκ', dκ'', dφ', dφ'', Δω) -> (φ', κ', φ'', κ'', Δω)
    cov = (s0 ** 2 * np.linalg.inv(A.T @ A))[np.ix_(perm, perm)]
    params = x[perm]
    return _closed_result("independent", "hallert", params, bx, f, xl, xr, q, bp, dd,
                          std=np.sqrt(np.diag(cov)), cov=cov, sigma0=s0, red=1,
                          warnings=_layout_warnings(xl, xr, bp, dd), ids=ids,
                          extra={"v_q": [float(t) for t in vq]})


def jerie_relative_orientation(xy_left, xy_right, f: float, heights, bx: float | None = None,
                               d: float | None = None, ids: Sequence | None = None) -> RelativeOrientationResult:
    """Jerie's adjusted relative orientation of an independent pair in mountainous terrain
    (seed 512-537).

    In hilly terrain the x-parallax, and with it the coefficients of dκ and dφ, change with the
    depth of each point.  Jerie writes the six parallax equations in *model space*: each image
    equation is multiplied by ``h_i/f``, where ``h_i`` is the depth of point i below the
    projection centres, so that the base ``b'`` is the same for every point.  The table of
    seed 522-528 (order dκ', dκ'', dφ', dφ'', Δω), with ``r = d/f`` and ``R = 1 + r²``
    (seed 530)::

        v1 =        − b' dκ''                     − h1 Δω   − q1
        v2 = −b' dκ'                              − h2 Δω   − q2
        v3 =        − b' dκ''          + b'r dφ'' − h3 R Δω − q3
        v4 = −b' dκ'          + b'r dφ'           − h4 R Δω − q4
        v5 =        − b' dκ''          − b'r dφ'' − h5 R Δω − q5
        v6 = −b' dκ'          − b'r dφ'           − h6 R Δω − q6

    Here ``q_i`` are the *model* vertical parallaxes ``(y'_i − y''_i)·h_i/f`` and b' is the
    model base, estimated as ``mean(p_x,i · h_i/f)`` from the x-parallaxes ``p_x = x' − x''``.
    The least-squares solution (seed 536)::

        Δω   = [g1 (2q1 − q3 − q5) + g2 (2q2 − q4 − q6)] / (g1² + g2²),
               g1 = −2h1 + (h3 + h5) R,  g2 = −2h2 + (h4 + h6) R
        dκ'  = −(h2 + (h4 + h6) R)/(3b') Δω − (q2 + q4 + q6)/(3b')
        dκ'' = −(h1 + (h3 + h5) R)/(3b') Δω − (q1 + q3 + q5)/(3b')
        dφ'  = R (h4 − h6)/(2b'r) Δω + (q4 − q6)/(2b'r)
        dφ'' = R (h3 − h5)/(2b'r) Δω + (q3 − q5)/(2b'r)

    **Sign of Δω.** The seed's table prints the Δω column as ``+h_i`` while Hallert's table for
    the same equations has ``−f`` (seed 483-489); its dκ and dφ formulas follow the ``+h``
    table, its Δω formula the ``−h`` one — with ``+h`` the seed's Δω would be the negative of
    the least-squares estimate of its own table.  We use ``Δω = ω' − ω''`` as in seed 412 and
    Hallert (column ``−h``), which keeps the seed's Δω formula and flips the sign of the Δω
    terms in its dκ and dφ formulas.  With ``h_i = f`` for every point the result is exactly
    Hallert's (tested), and the closed formulas equal ``lstsq`` of the table above (tested).

    The equations vanish identically — the orientation is unsolvable — when ``g1 = g2 = 0``,
    i.e. ``2h1 = (h3 + h5)R`` and ``2h2 = (h4 + h6)R``: the danger circle of seed 538-560.
    :class:`CriticalSurfaceError` is raised then.

    Parameters
    ----------
    xy_left, xy_right : (6, 2) photo coordinates of the von Gruber points 1..6 (layout and
        other assumptions of :func:`gruber_six_point`, except flat terrain).
    f : float
    heights : array_like (6,)
        Depth of each point below the projection centres (flying height minus terrain height,
        ``Z0 − Z_i``), in any unit — only the ratios matter (b' and the model parallaxes are
        formed in the same unit).
    bx : float, optional
        Model base length of the result (default: the estimated b').
    d : float, optional
        Gruber ordinate in the image (default mean |y| of points 3-6).
    ids : sequence, optional

    Returns
    -------
    RelativeOrientationResult
        Independent pair, ``solver="jerie"``, redundancy 1, σ0 and precision from the model
        parallax residuals (``extra["v_q"]``, in the unit of ``heights``).

    Raises
    ------
    CriticalSurfaceError
        ``g1² + g2²`` vanishes relative to the depths (points on the danger circle).
    """
    h = np.asarray(heights, dtype=np.float64).reshape(-1)
    if h.shape != (6,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise InputError("<input>", None, "heights", "six positive, finite point depths are needed")
    xl, xr, f, q_img, px, _, dd = _gruber_inputs(xy_left, xy_right, f, 1.0, d)
    bp = float(np.mean(px * h / f))
    if not bp > 0:
        raise DegenerateGeometryError(f"non-positive model base b' = {bp:.4g}")
    q = q_img * h / f
    r = dd / f
    R = 1 + r * r
    g1 = -2 * h[0] + (h[2] + h[4]) * R
    g2 = -2 * h[1] + (h[3] + h[5]) * R
    den = g1 * g1 + g2 * g2
    hm = float(np.mean(h))
    if den < (1e-6 * hm * r * r) ** 2:
        raise CriticalSurfaceError(
            "Jerie: 2h1 = (h3 + h5)R and 2h2 = (h4 + h6)R — the points lie on the danger circle "
            f"(seed 538-560; g1 = {g1:.3g}, g2 = {g2:.3g}): the relative orientation is unsolvable")
    q1, q2, q3, q4, q5, q6 = q
    dw = (g1 * (2 * q1 - q3 - q5) + g2 * (2 * q2 - q4 - q6)) / den
    k1 = -(h[1] + (h[3] + h[5]) * R) / (3 * bp) * dw - (q2 + q4 + q6) / (3 * bp)
    k2 = -(h[0] + (h[2] + h[4]) * R) / (3 * bp) * dw - (q1 + q3 + q5) / (3 * bp)
    p1 = R * (h[3] - h[5]) / (2 * bp * r) * dw + (q4 - q6) / (2 * bp * r)
    p2 = R * (h[2] - h[4]) / (2 * bp * r) * dw + (q3 - q5) / (2 * bp * r)
    A = _hallert_design(bp, dd, f, h)
    x = np.array([k1, k2, p1, p2, dw])
    vq = A @ x - q
    s0 = float(np.sqrt(vq @ vq))
    perm = [2, 0, 3, 1, 4]
    cov = (s0 ** 2 * np.linalg.inv(A.T @ A))[np.ix_(perm, perm)]
    bx = bp if bx is None else float(bx)
    warn = _layout_warnings(xl, xr, float(np.mean(px)), dd, tol=0.5)
    return _closed_result("independent", "jerie", x[perm], bx, f, xl, xr, q, bp, dd,
                          std=np.sqrt(np.diag(cov)), cov=cov, sigma0=s0, red=1, warnings=warn, ids=ids,
                          extra={"v_q": [float(t) for t in vq], "g": [float(g1), float(g2)],
                                 "heights": [float(t) for t in h]})
