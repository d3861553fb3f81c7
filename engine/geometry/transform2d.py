"""Least-squares 2D transformations: similarity, affine, projective ("collinear"), polynomial.

Theory (seed = ``/work/shared/seed/000_c0d308b51b982b98.txt``)
--------------------------------------------------------------
* seed 76-100: film shrinkage is removed by an *affine* transformation fitted to the fiducial
  marks (regular shrinkage), or by a réseau for irregular shrinkage (:mod:`engine.orientation.interior`).
* seed 1236-1242: the polynomial transformation ``x = a0 + a1 X + a2 Y + a3 X² + a4 XY + a5 Y² + …``
  (same for ``y`` with ``b_i``).  Its first-degree case is the affine transformation.
* seed 1262-1264: the 2D collinear (projective) transformation used for rectified photoplans
  ``X = (a1 x + a2 y + a3) / (c1 x + c2 y + 1)``, ``Y = (b1 x + b2 y + b3) / (c1 x + c2 y + 1)``.
* seed 1266-1280: the "transformation table" of identical points — number, note, weight and the
  residuals in both axes; :meth:`Transform2D.residual_table` produces those rows.

Models and parameter order (``params`` / ``param_names``)
---------------------------------------------------------
``similarity`` (4): ``a, b, tx, ty``::

    x' = a x - b y + tx          y' = b x + a y + ty         (scale = hypot(a, b), rotation = atan2(b, a))

  A similarity cannot change handedness.  For a target system with the other handedness (e.g.
  photo x-right/y-up → pixel u-right/v-down) use ``reflection=True`` (or ``"auto"``): the
  *reflected* similarity is the proper one followed by a flip of the target y axis,
  ``x' = a x − b y + tx``, ``y' = −(b x + a y + ty)`` (``Transform2D.reflected`` is True; the
  four parameters, scale and rotation are those of the proper part).

``affine`` (6): ``a0, a1, a2, b0, b1, b2`` (the degree-1 polynomial of seed 1238-1242)::

    x' = a0 + a1 x + a2 y        y' = b0 + b1 x + b2 y

  Classical decomposition (``derived``): ``a1 = sx cos α``, ``b1 = sx sin α``,
  ``a2 = -sy sin(α + ε)``, ``b2 = sy cos(α + ε)`` with ``sx, sy`` the scales of the x and y axes,
  ``α`` the rotation of the x axis and ``ε`` the non-orthogonality (shear) of the transformed
  axes (0 for orthogonal axes).  A reflection (``det < 0``, e.g. a y-down pixel system) is
  reported as a *negative* ``sy`` so that ``ε`` stays small.

``projective`` (8): ``a1, a2, a3, b1, b2, b3, c1, c2`` (seed 1262-1264)::

    x' = (a1 x + a2 y + a3) / (c1 x + c2 y + 1)      y' = (b1 x + b2 y + b3) / (c1 x + c2 y + 1)

``poly2`` (12) / ``poly3`` (20): ``a0 … a{m-1}, b0 … b{m-1}`` for the monomials ordered by
total degree, x power descending (seed 1238-1242)::

    1, x, y, x², x y, y², x³, x² y, x y², y³

Adjustment
----------
Observations are the target coordinates ``dst``; the source coordinates ``src`` are taken as
error free.  Residuals follow the convention

    **v = transformed(src) − dst**   (fitted minus observed, target units)

``sigma0 = sqrt(vᵀ P v / r)`` with the redundancy ``r = n_obs − u`` (``n_obs = 2 N`` for N points
with positive weights), ``None`` when ``r = 0``.  ``std = sigma0 · sqrt(diag(Q))`` with the
cofactor matrix ``Q = (Aᵀ P A)⁻¹`` in original units.  Internally every fit works on centred,
isotropically scaled coordinates (Hartley normalisation) for conditioning; parameters, their
cofactors and residuals are reported in the original units.

The projective fit uses the linear (DLT) solution only for initial values and then iterates
Gauss-Newton on the true target-space residuals, so residuals, ``sigma0`` and ``std`` are those
of the nonlinear model (seed 1262-1264).

Weights are per point ``(N,)`` or per coordinate ``(N, 2)``; a weight of 0 excludes the point
from the adjustment ("Vyluč id.bod", seed 1266, 1280) but its residual is still reported (a check
point).  RMS values are computed over the points that took part in the adjustment.

Degenerate input never yields NaN: too few points raise :class:`~engine.errors.TooFewPointsError`,
coincident/collinear points :class:`~engine.errors.CollinearPointsError`, other rank defects
(e.g. six points on a conic for ``poly2``) :class:`~engine.errors.DegenerateGeometryError`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import comb
from typing import Any, Sequence

import numpy as np

from .guards import check_coordinates, check_result, coordinate_weights
from ..errors import (
    CollinearPointsError,
    ConvergenceError,
    DegenerateGeometryError,
    InputError,
    TooFewPointsError,
)

__all__ = [
    "Transform2D",
    "KINDS",
    "MIN_POINTS",
    "fit_similarity2d",
    "fit_affine2d",
    "fit_projective2d",
    "fit_polynomial2d",
    "fit_transform2d",
    "polynomial_terms",
]

KINDS = ("similarity", "affine", "projective", "poly2", "poly3")
#: Minimum number of (positively weighted) points per transformation: ``u / 2``.
MIN_POINTS = {"similarity": 2, "affine": 3, "projective": 4, "poly2": 6, "poly3": 10}
_NPARAM = {"similarity": 4, "affine": 6, "projective": 8, "poly2": 12, "poly3": 20}
_DEGREE = {"affine": 1, "poly2": 2, "poly3": 3}

#: Relative spread below which a centred point set counts as collinear / coincident.
COLLINEAR_RTOL = 1e-9
#: Largest accepted condition number of the (normalised) normal matrix ``AᵀPA``.
MAX_NORMAL_COND = 1e14


# ---------------------------------------------------------------------------- helpers
def polynomial_terms(degree: int) -> list[tuple[int, int]]:
    """Exponents ``(i, j)`` of the monomials ``x^i y^j`` of a full 2D polynomial.

    Ordered by total degree, x power descending: ``1, x, y, x², xy, y², x³, …`` (seed 1238-1242).

    Parameters
    ----------
    degree : int
        Total degree (≥ 1).

    Returns
    -------
    list of (int, int)
        ``(degree + 1)(degree + 2) / 2`` exponent pairs.
    """
    return [(k - j, j) for k in range(degree + 1) for j in range(k + 1)]


def _term_label(i: int, j: int) -> str:
    parts = []
    if i:
        parts.append("x" if i == 1 else f"x^{i}")
    if j:
        parts.append("y" if j == 1 else f"y^{j}")
    return "*".join(parts) if parts else "1"


def _param_names(kind: str) -> tuple[str, ...]:
    if kind == "similarity":
        return ("a", "b", "tx", "ty")
    if kind == "projective":
        return ("a1", "a2", "a3", "b1", "b2", "b3", "c1", "c2")
    m = len(polynomial_terms(_DEGREE[kind]))
    return tuple(f"a{i}" for i in range(m)) + tuple(f"b{i}" for i in range(m))


def _as_points(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError("<input>", None, name, f"expected an (N, 2) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise InputError("<input>", None, name, f"non-finite coordinate in point {bad}")
    check_coordinates(arr, f"{name} point", None)
    return arr


def _as_weights(weights, n: int) -> np.ndarray:
    return coordinate_weights(weights, n, 2)


def _normalisation(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Centroid and isotropic scale so that ``(pts - c) / s`` has RMS coordinate 1 (Hartley)."""
    c = pts.mean(axis=0)
    d = pts - c
    s = float(np.sqrt(np.mean(np.sum(d * d, axis=1)) / 2.0))
    return c, (s if s > 0.0 else 1.0)


def _check_spread(pts: np.ndarray, kind: str, what: str, need_2d: bool) -> None:
    """Raise :class:`CollinearPointsError` for coincident (or, if ``need_2d``, collinear) points."""
    c = pts.mean(axis=0)
    sv = np.linalg.svd(pts - c, compute_uv=False)
    size = max(1.0, float(np.max(np.abs(pts))))
    if sv[0] <= 1e-12 * size:
        raise CollinearPointsError(f"{kind}: all {len(pts)} {what} points coincide")
    if need_2d and sv[-1] / sv[0] < COLLINEAR_RTOL:
        raise CollinearPointsError(
            f"{kind}: the {len(pts)} {what} points are collinear "
            f"(singular-value ratio {sv[-1] / sv[0]:.1e} < {COLLINEAR_RTOL:.0e}); "
            "a 2D fit needs points spread over an area")


def _check_counts(kind: str, w: np.ndarray) -> np.ndarray:
    used = np.any(w > 0, axis=1)
    n_used = int(used.sum())
    need = MIN_POINTS[kind]
    n_obs = int(np.count_nonzero(w > 0))
    if n_used < need or n_obs < _NPARAM[kind]:
        excl = len(w) - n_used
        extra = f" ({excl} excluded by zero weight)" if excl else ""
        raise TooFewPointsError(
            f"{kind} transformation needs at least {need} points ({_NPARAM[kind]} observations "
            f"for {_NPARAM[kind]} parameters), got {n_used} usable points{extra} "
            f"with {n_obs} observations")
    return used


def _solve_weighted(A: np.ndarray, l: np.ndarray, p: np.ndarray, kind: str, err=CollinearPointsError):
    """Weighted LS ``min (A x - l)ᵀ P (A x - l)`` via SVD; returns ``x`` and ``Q = (AᵀPA)⁻¹``."""
    sw = np.sqrt(p)
    Aw = A * sw[:, None]
    U, s, Vt = np.linalg.svd(Aw, full_matrices=False)
    if s[0] == 0.0 or (s[-1] / s[0]) ** 2 < 1.0 / MAX_NORMAL_COND:
        cond = np.inf if s[-1] == 0.0 else (s[0] / s[-1]) ** 2
        raise err(f"{kind}: normal matrix is singular or ill-conditioned (cond {cond:.1e} > "
                  f"{MAX_NORMAL_COND:.0e}); the point configuration does not determine the parameters")
    x = Vt.T @ ((U.T @ (l * sw)) / s)
    Q = (Vt.T / s**2) @ Vt
    return x, Q


def _complex_step_jacobian(f, x: np.ndarray) -> np.ndarray:
    """Exact (to rounding) Jacobian of a complex-analytic map ``f`` by the complex-step method."""
    x = np.asarray(x, dtype=np.float64)
    h = 1e-30
    cols = []
    for j in range(x.size):
        xc = x.astype(np.complex128)
        xc[j] += 1j * h
        cols.append(np.imag(f(xc)) / h)
    return np.stack(cols, axis=1)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


# ------------------------------------------------------------- homogeneous matrices
_FLIP = np.diag([1.0, -1.0, 1.0])


def _to_matrix(kind: str, p, reflected: bool = False) -> np.ndarray:
    """3×3 homogeneous matrix of a similarity/affine/projective parameter vector (complex safe).

    ``reflected`` (similarity only): the matrix is ``diag(1, −1, 1) · H``.
    """
    if reflected:
        H = _to_matrix(kind, p)
        return _FLIP.astype(H.dtype) @ H
    p = np.asarray(p)
    one, zero = np.ones((), p.dtype), np.zeros((), p.dtype)
    if kind == "similarity":
        a, b, tx, ty = p
        rows = [[a, -b, tx], [b, a, ty], [zero, zero, one]]
    elif kind == "affine":
        a0, a1, a2, b0, b1, b2 = p
        rows = [[a1, a2, a0], [b1, b2, b0], [zero, zero, one]]
    elif kind == "projective":
        a1, a2, a3, b1, b2, b3, c1, c2 = p
        rows = [[a1, a2, a3], [b1, b2, b3], [c1, c2, one]]
    else:
        raise NotImplementedError(f"{kind} has no homogeneous matrix")
    return np.array(rows, dtype=p.dtype)


def _from_matrix(kind: str, H: np.ndarray, reflected: bool = False) -> np.ndarray:
    """Inverse of :func:`_to_matrix` (``H`` scaled so that ``H[2, 2] = 1``; complex safe)."""
    if reflected:
        H = _FLIP.astype(H.dtype) @ H
    H = H / H[2, 2]
    if kind == "similarity":
        return np.array([H[0, 0], H[1, 0], H[0, 2], H[1, 2]])
    if kind == "affine":
        return np.array([H[0, 2], H[0, 0], H[0, 1], H[1, 2], H[1, 0], H[1, 1]])
    return np.array([H[0, 0], H[0, 1], H[0, 2], H[1, 0], H[1, 1], H[1, 2], H[2, 0], H[2, 1]])


def _inverse_params(kind: str, p, reflected: bool = False) -> np.ndarray:
    H = _to_matrix(kind, p, reflected)
    return _from_matrix(kind, np.linalg.inv(H), reflected)


# ------------------------------------------------------------------- derived values
def _derived(kind: str, p: np.ndarray) -> dict[str, float]:
    if kind == "similarity":
        a, b = p[0], p[1]
        return {"scale": float(np.hypot(a, b)), "rotation": float(np.arctan2(b, a))}
    if kind == "affine":
        a1, a2, b1, b2 = p[1], p[2], p[4], p[5]
        det = a1 * b2 - a2 * b1
        sgn = -1.0 if det < 0 else 1.0
        sx = float(np.hypot(a1, b1))
        sy = sgn * float(np.hypot(a2, b2))
        alpha = float(np.arctan2(b1, a1))
        beta = float(np.arctan2(-a2 * sgn, b2 * sgn))
        return {"sx": sx, "sy": sy, "rotation": alpha, "shear": _wrap(beta - alpha), "det": float(det)}
    return {}


def _derived_std(kind: str, p: np.ndarray, cov: np.ndarray | None) -> dict[str, float] | None:
    """First-order propagation of ``cov`` to :func:`_derived` by central differences."""
    base = _derived(kind, p)
    if not base or cov is None:
        return None
    names = list(base)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    J = np.zeros((len(names), p.size))
    for j in range(p.size):
        if std[j] == 0.0:
            continue
        h = 1e-4 * std[j]
        dp = np.zeros_like(p)
        dp[j] = h
        fp, fm = _derived(kind, p + dp), _derived(kind, p - dp)
        for i, n in enumerate(names):
            diff = fp[n] - fm[n]
            if n in ("rotation", "shear"):
                diff = _wrap(diff)
            J[i, j] = diff / (2.0 * h)
    c = J @ cov @ J.T
    return {n: float(np.sqrt(max(c[i, i], 0.0))) for i, n in enumerate(names)}


# ------------------------------------------------------------------------- result
@dataclass
class Transform2D:
    """A fitted (or given) 2D transformation ``src → dst`` and its adjustment statistics.

    Attributes
    ----------
    kind : str
        ``"similarity"``, ``"affine"``, ``"projective"``, ``"poly2"`` or ``"poly3"``.
    params : ndarray, shape (u,)
        Parameters in original units, order ``param_names`` (module docstring).
    param_names : tuple of str
    std : ndarray, shape (u,) or None
        Standard deviations ``sigma0 · sqrt(diag(Q))``; None when ``sigma0`` is None.
    cofactor : ndarray, shape (u, u) or None
        ``Q = (AᵀPA)⁻¹`` in original units.
    covariance : ndarray, shape (u, u) or None
        ``sigma0² Q``; None when ``sigma0`` is None.
    residuals : ndarray, shape (N, 2) or None
        ``v = transformed(src) − dst`` in target units (fitted − observed).
    residual_norm : ndarray, shape (N,) or None
        ``|v_i|`` per point.
    rms_x, rms_y : float or None
        ``sqrt(mean(vx²))``, ``sqrt(mean(vy²))`` over the points used in the adjustment.
    rms : float or None
        Total (per point) RMS ``sqrt(mean(vx² + vy²)) = hypot(rms_x, rms_y)``.
    sigma0 : float or None
        ``sqrt(vᵀPv / redundancy)``; None (never NaN) when the redundancy is 0.
    redundancy : int
        ``n_obs − u``.
    n_points, n_used : int
        Number of points, and of points with a positive weight.
    src, dst : ndarray, shape (N, 2) or None
        The fitted point pairs (copies).
    weights : ndarray, shape (N, 2) or None
        Weights per coordinate (a per-point weight is repeated in both columns).
    ids : list or None
        Point identifiers (default ``1 … N``, the numbering of the seed's table).
    derived : dict
        ``similarity``: ``scale``, ``rotation`` (rad); ``affine``: ``sx``, ``sy``,
        ``rotation``, ``shear`` (rad), ``det``; empty otherwise.
    derived_std : dict or None
        First-order standard deviations of ``derived``.
    is_inverse : bool
        True for the result of :meth:`inverse` (see there).
    reflected : bool
        Similarity only: the proper similarity is followed by a flip of the target y axis.
    """

    kind: str
    params: np.ndarray
    param_names: tuple
    # ---- statistics of the fit (None / 0 for a transformation that was not fitted)
    sigma0: float | None = None
    redundancy: int = 0
    std: np.ndarray | None = None
    cofactor: np.ndarray | None = None
    covariance: np.ndarray | None = None
    rms_x: float | None = None
    rms_y: float | None = None
    rms: float | None = None
    residuals: np.ndarray | None = None
    residual_norm: np.ndarray | None = None
    n_points: int = 0
    n_used: int = 0
    src: np.ndarray | None = None
    dst: np.ndarray | None = None
    weights: np.ndarray | None = None
    ids: list | None = None
    derived: dict = field(default_factory=dict)
    derived_std: dict | None = None
    is_inverse: bool = False
    reflected: bool = False
    # polynomial evaluation in normalised source coordinates (centre, scale, coefficients)
    norm_center: np.ndarray = field(default_factory=lambda: np.zeros(2))
    norm_scale: float = 1.0
    params_normalized: np.ndarray | None = None

    # ------------------------------------------------------------ construction
    @classmethod
    def from_params(cls, kind: str, params, *, reflected: bool = False, norm_center=None,
                    norm_scale: float = 1.0, params_normalized=None) -> "Transform2D":
        """A transformation given by its parameters (no adjustment statistics).

        Parameters
        ----------
        kind : str
            One of :data:`KINDS`.
        params : array_like, shape (u,)
            Parameters in original units, order as in the module docstring.
        reflected : bool
            Similarity only: reflected similarity (module docstring).
        norm_center, norm_scale, params_normalized : optional
            Polynomial kinds only: evaluate with coefficients on ``(x - c) / s`` (as produced by
            the fit and by :meth:`to_dict`) instead of the original-unit coefficients.
        """
        kind = _check_kind(kind)
        p = np.asarray(params, dtype=np.float64).reshape(-1)
        if p.size != _NPARAM[kind]:
            raise InputError("<input>", None, "params", f"{kind} needs {_NPARAM[kind]} parameters, got {p.size}")
        if reflected and kind != "similarity":
            raise InputError("<input>", None, "reflected", f"only a similarity can be reflected, not {kind}")
        t = cls(kind=kind, params=p, param_names=_param_names(kind), derived=_derived(kind, p),
                reflected=bool(reflected))
        if kind in ("poly2", "poly3"):
            if params_normalized is not None:
                t.norm_center = np.asarray(norm_center, dtype=np.float64).reshape(2)
                t.norm_scale = float(norm_scale)
                t.params_normalized = np.asarray(params_normalized, dtype=np.float64).reshape(-1)
            else:
                t.params_normalized = p.copy()
        return t

    @classmethod
    def from_dict(cls, d: dict) -> "Transform2D":
        """Rebuild the mapping (not the statistics) from :meth:`to_dict` output."""
        n = d.get("normalization") or {}
        return cls.from_params(d["kind"], d["params"], reflected=bool(d.get("reflected", False)),
                               norm_center=n.get("center"),
                               norm_scale=n.get("scale", 1.0), params_normalized=n.get("params"))

    # ------------------------------------------------------------- evaluation
    def apply(self, points) -> np.ndarray:
        """Transform points.

        Parameters
        ----------
        points : array_like, shape (N, 2) or (2,)
            Source coordinates.

        Returns
        -------
        ndarray, same shape as ``points``
            Target coordinates.

        Raises
        ------
        DegenerateGeometryError
            Projective only: a point lies on the vanishing line ``c1 x + c2 y + 1 = 0``.
        """
        pts = np.asarray(points, dtype=np.float64)
        single = pts.ndim == 1
        P = np.atleast_2d(pts)
        x, y = P[:, 0], P[:, 1]
        p = self.params
        if self.kind == "similarity":
            a, b, tx, ty = p
            yy = b * x + a * y + ty
            out = np.stack([a * x - b * y + tx, -yy if self.reflected else yy], axis=1)
        elif self.kind == "affine":
            out = np.stack([p[0] + p[1] * x + p[2] * y, p[3] + p[4] * x + p[5] * y], axis=1)
        elif self.kind == "projective":
            d = p[6] * x + p[7] * y + 1.0
            if np.any(d == 0.0):
                raise DegenerateGeometryError(
                    "projective: point on the vanishing line c1 x + c2 y + 1 = 0 maps to infinity")
            out = np.stack([(p[0] * x + p[1] * y + p[2]) / d, (p[3] * x + p[4] * y + p[5]) / d], axis=1)
        else:
            M = self._poly_basis(P)
            m = M.shape[1]
            pn = self.params_normalized
            out = np.stack([M @ pn[:m], M @ pn[m:]], axis=1)
        return out[0] if single else out

    __call__ = apply

    def _poly_basis(self, P: np.ndarray) -> np.ndarray:
        xn = (P[:, 0] - self.norm_center[0]) / self.norm_scale
        yn = (P[:, 1] - self.norm_center[1]) / self.norm_scale
        return np.stack([xn**i * yn**j for i, j in polynomial_terms(_DEGREE[self.kind])], axis=1)

    def jacobian(self, points) -> np.ndarray:
        """Derivatives ``∂(x', y')/∂(x, y)`` of the mapping at the given points.

        Parameters
        ----------
        points : array_like, shape (N, 2)

        Returns
        -------
        ndarray, shape (N, 2, 2)
            ``J[k] = [[∂x'/∂x, ∂x'/∂y], [∂y'/∂x, ∂y'/∂y]]``.
        """
        P = np.atleast_2d(np.asarray(points, dtype=np.float64))
        n = len(P)
        p = self.params
        J = np.empty((n, 2, 2))
        if self.kind in ("similarity", "affine"):
            H = _to_matrix(self.kind, p, self.reflected)
            J[:] = H[:2, :2]
        elif self.kind == "projective":
            x, y = P[:, 0], P[:, 1]
            d = p[6] * x + p[7] * y + 1.0
            X, Y = self.apply(P).T
            J[:, 0, 0] = (p[0] - X * p[6]) / d
            J[:, 0, 1] = (p[1] - X * p[7]) / d
            J[:, 1, 0] = (p[3] - Y * p[6]) / d
            J[:, 1, 1] = (p[4] - Y * p[7]) / d
        else:
            s = self.norm_scale
            xn = (P[:, 0] - self.norm_center[0]) / s
            yn = (P[:, 1] - self.norm_center[1]) / s
            terms = polynomial_terms(_DEGREE[self.kind])
            dx = np.stack([i * xn ** max(i - 1, 0) * yn**j / s for i, j in terms], axis=1)
            dy = np.stack([j * xn**i * yn ** max(j - 1, 0) / s for i, j in terms], axis=1)
            m = len(terms)
            pn = self.params_normalized
            J[:, 0, 0], J[:, 0, 1] = dx @ pn[:m], dy @ pn[:m]
            J[:, 1, 0], J[:, 1, 1] = dx @ pn[m:], dy @ pn[m:]
        return J

    def matrix(self) -> np.ndarray:
        """3×3 homogeneous matrix (similarity, affine, projective); ``x̃' ~ H x̃``."""
        if self.kind not in ("similarity", "affine", "projective"):
            raise NotImplementedError(f"{self.kind} transformation has no 3x3 matrix")
        return _to_matrix(self.kind, self.params, self.reflected).astype(np.float64)

    # ---------------------------------------------------------------- inverse
    def inverse(self) -> "Transform2D":
        """The exact inverse transformation ``dst → src`` of the same kind.

        This is not a new adjustment: the parameters are the exact inverse, ``covariance`` and
        ``std`` are propagated to first order from the forward covariance, ``cofactor`` likewise
        from the forward cofactor (i.e. still relative to the forward unit weight), and
        ``residuals`` = ``inverse.apply(dst) − src`` are the forward residuals mapped back into
        source units (for an affine fit exactly ``−A⁻¹ v``); ``rms`` and ``sigma0`` are computed
        from those with the forward weights and redundancy.

        Returns
        -------
        Transform2D

        Raises
        ------
        NotImplementedError
            For polynomial transformations (fit the reverse direction instead).
        DegenerateGeometryError
            The linear part is singular.
        """
        if self.kind not in ("similarity", "affine", "projective"):
            raise NotImplementedError(
                f"{self.kind} transformation has no closed-form inverse; fit dst -> src instead")
        H = self.matrix()
        sv = np.linalg.svd(H, compute_uv=False)
        if sv[-1] <= 1e-14 * sv[0]:
            raise DegenerateGeometryError(f"{self.kind}: the transformation is singular and has no inverse")
        Hi = np.linalg.inv(H)
        if abs(Hi[2, 2]) <= 1e-14 * np.max(np.abs(Hi)):
            raise DegenerateGeometryError(
                f"{self.kind}: the inverse maps the target origin to infinity and cannot be written "
                "with a unit denominator")
        pi = _from_matrix(self.kind, Hi, self.reflected)
        inv = Transform2D.from_params(self.kind, pi, reflected=self.reflected)
        inv.is_inverse = not self.is_inverse
        J = None
        if self.cofactor is not None or self.covariance is not None:
            J = _complex_step_jacobian(lambda q: _inverse_params(self.kind, q, self.reflected), self.params)
        if self.cofactor is not None:
            inv.cofactor = J @ self.cofactor @ J.T
        if self.covariance is not None:
            inv.covariance = J @ self.covariance @ J.T
            inv.std = np.sqrt(np.maximum(np.diag(inv.covariance), 0.0))
            inv.derived_std = _derived_std(self.kind, pi, inv.covariance)
        if self.src is not None:
            inv._attach(self.dst, self.src, self.weights, self.redundancy, self.ids)
        return inv

    # ------------------------------------------------------------- statistics
    def _attach(self, src, dst, w, redundancy: int, ids) -> None:
        """Store the observations and compute residuals, RMS and sigma0 from them."""
        self.src, self.dst, self.weights = src.copy(), dst.copy(), w.copy()
        self.n_points = len(src)
        used = np.any(w > 0, axis=1)
        self.n_used = int(used.sum())
        self.redundancy = int(redundancy)
        self.ids = list(ids) if ids is not None else list(range(1, len(src) + 1))
        v = self.apply(src) - dst
        self.residuals = v
        self.residual_norm = np.hypot(v[:, 0], v[:, 1])
        vu = v[used]
        self.rms_x = float(np.sqrt(np.mean(vu[:, 0] ** 2)))
        self.rms_y = float(np.sqrt(np.mean(vu[:, 1] ** 2)))
        self.rms = float(np.hypot(self.rms_x, self.rms_y))
        self.sigma0 = float(np.sqrt(np.sum(w * v * v) / redundancy)) if redundancy > 0 else None

    def _finish_covariance(self) -> None:
        if self.sigma0 is not None and self.cofactor is not None:
            self.covariance = self.sigma0**2 * self.cofactor
            self.std = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        self.derived = _derived(self.kind, self.params)
        self.derived_std = _derived_std(self.kind, self.params, self.covariance)
        check_result(f"2D {self.kind} transformation", params=self.params, cofactor=self.cofactor,
                     covariance=self.covariance, std=self.std, residuals=self.residuals, sigma0=self.sigma0,
                     derived=list(self.derived.values()) if self.derived else None,
                     derived_std=list(self.derived_std.values()) if self.derived_std else None)

    # ----------------------------------------------------------------- output
    def residual_table(self, ids: Sequence | None = None) -> list[dict]:
        """Rows of the seed's transformation table (seed 1266-1280).

        Parameters
        ----------
        ids : sequence, optional
            Point identifiers; default the ids given to the fit (``1 … N``).

        Returns
        -------
        list of dict
            ``{"id", "vx", "vy", "v", "weight"}`` per point: residual components and norm in
            target units (``v = transformed(src) − dst``); ``weight`` is the point weight
            (mean of the two coordinate weights; 0 = excluded, check point).
        """
        if self.residuals is None:
            raise ValueError("this transformation has no residuals (it was not fitted)")
        ids = list(ids) if ids is not None else (self.ids or list(range(1, self.n_points + 1)))
        if len(ids) != len(self.residuals):
            raise InputError("<input>", None, "ids", f"expected {len(self.residuals)} ids, got {len(ids)}")
        return [
            {"id": _jsonable_id(i), "vx": float(v[0]), "vy": float(v[1]), "v": float(np.hypot(v[0], v[1])),
             "weight": float(np.mean(w))}
            for i, v, w in zip(ids, self.residuals, self.weights)
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (lists, floats, None; never NaN)."""

        def arr(a):
            return None if a is None else np.asarray(a, dtype=np.float64).tolist()

        d: dict[str, Any] = {
            "kind": self.kind,
            "param_names": list(self.param_names),
            "params": arr(self.params),
            "std": arr(self.std),
            "sigma0": self.sigma0,
            "redundancy": int(self.redundancy),
            "n_points": int(self.n_points),
            "n_used": int(self.n_used),
            "rms_x": self.rms_x,
            "rms_y": self.rms_y,
            "rms": self.rms,
            "derived": dict(self.derived),
            "derived_std": None if self.derived_std is None else dict(self.derived_std),
            "is_inverse": bool(self.is_inverse),
            "reflected": bool(self.reflected),
            "residuals": arr(self.residuals),
            "residual_table": self.residual_table() if self.residuals is not None else None,
        }
        if self.kind in ("poly2", "poly3"):
            d["terms"] = [_term_label(i, j) for i, j in polynomial_terms(_DEGREE[self.kind])]
            d["normalization"] = {"center": arr(self.norm_center), "scale": float(self.norm_scale),
                                  "params": arr(self.params_normalized)}
        return d


def _jsonable_id(i):
    if isinstance(i, (np.integer,)):
        return int(i)
    if isinstance(i, (int, str)):
        return i
    return str(i)


def _check_kind(kind: str) -> str:
    k = str(kind).strip().lower()
    aliases = {"helmert": "similarity", "conformal": "similarity", "collinear": "projective",
               "homography": "projective", "polynomial2": "poly2", "polynomial3": "poly3"}
    k = aliases.get(k, k)
    if k not in KINDS:
        raise InputError("<input>", None, "kind", f"unknown 2D transformation {kind!r}; use one of {', '.join(KINDS)}")
    return k


def _prepare(kind, src, dst, weights, ids):
    src = _as_points(src, "src")
    dst = _as_points(dst, "dst")
    if src.shape != dst.shape:
        raise InputError("<input>", None, "dst", f"src has {len(src)} points but dst has {len(dst)}")
    w = _as_weights(weights, len(src))
    if ids is not None and len(ids) != len(src):
        raise InputError("<input>", None, "ids", f"expected {len(src)} ids, got {len(ids)}")
    used = _check_counts(kind, w)
    return src, dst, w, used


# ------------------------------------------------------------------ linear models
def _fit_linear(kind: str, src, dst, weights, ids, reflected: bool = False) -> Transform2D:
    src, dst, w, used = _prepare(kind, src, dst, weights, ids)
    obs = dst * [1.0, -1.0] if reflected else dst
    _check_spread(src[used], kind, "source", need_2d=(kind != "similarity"))
    c, s = _normalisation(src[used])
    n = len(src)
    xn, yn = (src[:, 0] - c[0]) / s, (src[:, 1] - c[1]) / s
    u = _NPARAM[kind]
    if kind == "similarity":
        A = np.zeros((2 * n, 4))
        A[0::2, 0], A[0::2, 1], A[0::2, 2] = xn, -yn, 1.0
        A[1::2, 0], A[1::2, 1], A[1::2, 3] = yn, xn, 1.0
        # p_orig = T p_norm (see module docstring of the normalisation)
        T = np.array([[1 / s, 0, 0, 0], [0, 1 / s, 0, 0],
                      [-c[0] / s, c[1] / s, 1, 0], [-c[1] / s, -c[0] / s, 0, 1]])
    else:
        terms = polynomial_terms(_DEGREE[kind])
        m = len(terms)
        M = np.stack([xn**i * yn**j for i, j in terms], axis=1)
        A = np.zeros((2 * n, u))
        A[0::2, :m] = M
        A[1::2, m:] = M
        Tm = _poly_denormalisation(terms, c, s)
        T = np.zeros((u, u))
        T[:m, :m] = Tm
        T[m:, m:] = Tm
    l = obs.reshape(-1)
    p = w.reshape(-1)
    keep = p > 0
    err = CollinearPointsError if kind in ("similarity", "affine") else DegenerateGeometryError
    pn, Qn = _solve_weighted(A[keep], l[keep], p[keep], kind, err)
    params = T @ pn
    t = Transform2D(kind=kind, params=params, param_names=_param_names(kind), reflected=reflected)
    if kind in ("poly2", "poly3"):
        t.norm_center, t.norm_scale, t.params_normalized = c.copy(), s, pn
    t.cofactor = T @ Qn @ T.T
    t._attach(src, dst, w, int(keep.sum()) - u, ids)
    t._finish_covariance()
    return t


def _poly_denormalisation(terms, c, s) -> np.ndarray:
    """Matrix ``T`` with ``coef_orig = T coef_norm`` for monomials of ``((x-cx)/s, (y-cy)/s)``."""
    index = {t: k for k, t in enumerate(terms)}
    T = np.zeros((len(terms), len(terms)))
    for col, (i, j) in enumerate(terms):
        f = 1.0 / s ** (i + j)
        for k in range(i + 1):
            for l in range(j + 1):
                T[index[(k, l)], col] += f * comb(i, k) * comb(j, l) * (-c[0]) ** (i - k) * (-c[1]) ** (j - l)
    return T


def fit_similarity2d(src, dst, weights=None, *, ids=None, reflection=False) -> Transform2D:
    """Least-squares 4-parameter similarity (Helmert) transformation ``src → dst``.

    ``x' = a x − b y + tx``, ``y' = b x + a y + ty``; ``derived`` holds ``scale = hypot(a, b)``
    and ``rotation = atan2(b, a)`` (radians, counter-clockwise) with their std.  With a
    reflection the target y is negated afterwards (module docstring).

    Parameters
    ----------
    src, dst : array_like, shape (N, 2)
        Source (error-free) and target (observed) coordinates, N ≥ 2.
    weights : array_like, shape (N,) or (N, 2), optional
        Weights of the target coordinates (default 1; 0 excludes a point).
    ids : sequence, optional
        Point identifiers used by :meth:`Transform2D.residual_table`.
    reflection : bool or "auto"
        False: proper similarity (default); True: reflected similarity; "auto": fit both and
        keep the one with the smaller ``vᵀPv`` (the proper one on a tie, e.g. for 2 points).

    Returns
    -------
    Transform2D
        Residuals ``v = transformed(src) − dst``.

    Raises
    ------
    TooFewPointsError
        Fewer than 2 usable points.
    CollinearPointsError
        All source points coincide.
    """
    if isinstance(reflection, str):
        if reflection.strip().lower() != "auto":
            raise InputError("<input>", None, "reflection", f"expected True, False or 'auto', got {reflection!r}")
        t0 = _fit_linear("similarity", src, dst, weights, ids, False)
        t1 = _fit_linear("similarity", src, dst, weights, ids, True)
        c0 = float(np.sum(t0.weights * t0.residuals**2))
        c1 = float(np.sum(t1.weights * t1.residuals**2))
        return t1 if c1 < c0 * (1.0 - 1e-9) - 1e-300 else t0
    return _fit_linear("similarity", src, dst, weights, ids, bool(reflection))


def fit_affine2d(src, dst, weights=None, *, ids=None) -> Transform2D:
    """Least-squares 6-parameter affine transformation ``src → dst`` (seed 76-88, 1238-1242).

    ``x' = a0 + a1 x + a2 y``, ``y' = b0 + b1 x + b2 y`` (``params = [a0, a1, a2, b0, b1, b2]``);
    ``derived`` holds the classical decomposition ``sx, sy, rotation, shear, det`` (module
    docstring).

    Parameters
    ----------
    src, dst : array_like, shape (N, 2)
        Source (error-free) and target (observed) coordinates, N ≥ 3.
    weights : array_like, shape (N,) or (N, 2), optional
    ids : sequence, optional

    Returns
    -------
    Transform2D

    Raises
    ------
    TooFewPointsError
        Fewer than 3 usable points.
    CollinearPointsError
        Source points collinear or coincident.
    """
    return _fit_linear("affine", src, dst, weights, ids)


def fit_polynomial2d(src, dst, degree: int = 2, weights=None, *, ids=None) -> Transform2D:
    """Least-squares full 2D polynomial of degree 2 or 3 for each target coordinate (seed 1236-1242).

    Coefficients are reported on the original-unit monomials (order of
    :func:`polynomial_terms`); evaluation uses the internally centred/scaled coefficients
    (``params_normalized`` on ``(x − norm_center) / norm_scale``) for numerical accuracy.

    Parameters
    ----------
    src, dst : array_like, shape (N, 2)
        N ≥ 6 (degree 2) or N ≥ 10 (degree 3).
    degree : {2, 3}
    weights : array_like, shape (N,) or (N, 2), optional
    ids : sequence, optional

    Returns
    -------
    Transform2D
        ``kind`` is ``"poly2"`` or ``"poly3"``.

    Raises
    ------
    TooFewPointsError
    CollinearPointsError
        Source points collinear or coincident.
    DegenerateGeometryError
        Other rank defects, e.g. all points on one conic for degree 2.
    """
    if degree not in (2, 3):
        raise InputError("<input>", None, "degree", f"polynomial degree must be 2 or 3, got {degree!r}")
    return _fit_linear(f"poly{degree}", src, dst, weights, ids)


# ---------------------------------------------------------------- projective model
def _projective_residuals(p, x, y, X, Y):
    d = p[6] * x + p[7] * y + 1.0
    fx = (p[0] * x + p[1] * y + p[2]) / d
    fy = (p[3] * x + p[4] * y + p[5]) / d
    n = len(x)
    v = np.empty(2 * n)
    v[0::2], v[1::2] = fx - X, fy - Y
    A = np.zeros((2 * n, 8))
    A[0::2, 0], A[0::2, 1], A[0::2, 2] = x / d, y / d, 1.0 / d
    A[1::2, 3], A[1::2, 4], A[1::2, 5] = x / d, y / d, 1.0 / d
    A[0::2, 6], A[0::2, 7] = -fx * x / d, -fx * y / d
    A[1::2, 6], A[1::2, 7] = -fy * x / d, -fy * y / d
    return v, A, d


def fit_projective2d(src, dst, weights=None, *, ids=None, max_iter: int = 50) -> Transform2D:
    """Rigorous least-squares 8-parameter projective ("collinear") transformation (seed 1262-1264).

    ``x' = (a1 x + a2 y + a3) / (c1 x + c2 y + 1)``, ``y' = (b1 x + b2 y + b3) / (c1 x + c2 y + 1)``.

    Initial values come from the linear DLT solution (SVD of the 2N × 9 system) on
    Hartley-normalised coordinates of both point sets; Gauss-Newton iterations (with step
    halving) then minimise ``vᵀPv`` of the true target-space residuals, so ``residuals``,
    ``sigma0`` and ``std`` belong to the nonlinear model.

    Parameters
    ----------
    src, dst, weights, ids
        As in :func:`fit_affine2d`; N ≥ 4, no three of four points collinear.
    max_iter : int
        Gauss-Newton iteration limit.

    Returns
    -------
    Transform2D
        ``kind="projective"``, ``params = [a1, a2, a3, b1, b2, b3, c1, c2]``.

    Raises
    ------
    TooFewPointsError
        Fewer than 4 usable points.
    CollinearPointsError
        Collinear source or target points, or a configuration (e.g. three of four points on a
        line) that leaves the homography undetermined.
    DegenerateGeometryError
        The vanishing line passes through the point set, or the source origin maps to infinity.
    ConvergenceError
        Gauss-Newton did not converge.
    """
    kind = "projective"
    src, dst, w, used = _prepare(kind, src, dst, weights, ids)
    _check_spread(src[used], kind, "source", need_2d=True)
    _check_spread(dst[used], kind, "target", need_2d=True)
    cs, ss = _normalisation(src[used])
    cd, sd = _normalisation(dst[used])
    x, y = (src[:, 0] - cs[0]) / ss, (src[:, 1] - cs[1]) / ss
    X, Y = (dst[:, 0] - cd[0]) / sd, (dst[:, 1] - cd[1]) / sd
    pw = w.reshape(-1)
    keep = pw > 0
    n = len(src)

    # --- linear DLT: rows for x' and y' of  h1 x + h2 y + h3 - x'(h7 x + h8 y + h9) = 0
    M = np.zeros((2 * n, 9))
    M[0::2, 0], M[0::2, 1], M[0::2, 2] = x, y, 1.0
    M[0::2, 6], M[0::2, 7], M[0::2, 8] = -X * x, -X * y, -X
    M[1::2, 3], M[1::2, 4], M[1::2, 5] = x, y, 1.0
    M[1::2, 6], M[1::2, 7], M[1::2, 8] = -Y * x, -Y * y, -Y
    Mw = M[keep] * np.sqrt(pw[keep])[:, None]
    _, sv, Vt = np.linalg.svd(Mw, full_matrices=True)
    if sv[min(7, len(sv) - 1)] <= COLLINEAR_RTOL * sv[0]:
        raise CollinearPointsError(
            "projective: the point configuration leaves the homography undetermined "
            "(e.g. three of four points on one line)")
    h = Vt[-1]
    if abs(h[8]) <= 1e-12 * np.max(np.abs(h)):
        raise DegenerateGeometryError("projective: the source centroid maps to infinity")
    p = (h / h[8])[:8]

    # --- Gauss-Newton on the true residuals (normalised units: target scaled by 1/sd)
    sw = np.sqrt(pw[keep])
    v, A, _ = _projective_residuals(p, x, y, X, Y)
    cost = float(np.sum(pw * v * v))
    converged = False
    for _ in range(max_iter):
        dp, *_ = np.linalg.lstsq(A[keep] * sw[:, None], -v[keep] * sw, rcond=None)
        step = 1.0
        for _half in range(40):
            pt = p + step * dp
            vt, At, _ = _projective_residuals(pt, x, y, X, Y)
            ct = float(np.sum(pw * vt * vt))
            if np.isfinite(ct) and ct <= cost * (1.0 + 1e-12) + 1e-300:
                break
            step *= 0.5
        else:
            converged = True  # no decrease possible: at the minimum to rounding
            break
        p, v, A = pt, vt, At
        small = np.max(np.abs(step * dp)) <= 1e-12 * (1.0 + np.max(np.abs(p)))
        cost = ct
        if small:
            converged = True
            break
    if not converged:
        raise ConvergenceError(f"projective: Gauss-Newton did not converge in {max_iter} iterations")

    d = p[6] * x + p[7] * y + 1.0
    du = d[used]
    if np.min(np.abs(du)) <= 1e-9 * np.max(np.abs(du)) or (np.any(du > 0) and np.any(du < 0)):
        raise DegenerateGeometryError(
            "projective: the vanishing line c1 x + c2 y + 1 = 0 passes through the point set")

    # normal-matrix condition and cofactor in normalised units
    _, Qn = _solve_weighted(A[keep], np.zeros(int(keep.sum())), pw[keep], kind, CollinearPointsError)

    Ts = np.array([[1 / ss, 0, -cs[0] / ss], [0, 1 / ss, -cs[1] / ss], [0, 0, 1.0]])
    Tdi = np.array([[sd, 0, cd[0]], [0, sd, cd[1]], [0, 0, 1.0]])

    def denorm(q):
        Hn = _to_matrix("projective", q)
        H = Tdi.astype(Hn.dtype) @ Hn @ Ts.astype(Hn.dtype)
        if H[2, 2] == 0:
            raise DegenerateGeometryError("projective: the source origin maps to infinity")
        return _from_matrix("projective", H)

    H = Tdi @ _to_matrix("projective", p) @ Ts
    if abs(H[2, 2]) <= 1e-12 * np.max(np.abs(H)):
        raise DegenerateGeometryError(
            "projective: the source origin (0, 0) maps to infinity; the unit-denominator form "
            "c1 x + c2 y + 1 cannot represent this transformation (shift the source coordinates)")
    params = denorm(p)
    J = _complex_step_jacobian(denorm, p)
    t = Transform2D(kind=kind, params=np.real(params).astype(np.float64), param_names=_param_names(kind))
    # residuals in original units are sd × normalised residuals, hence Q_orig = J Q_n Jᵀ / sd²
    t.cofactor = J @ Qn @ J.T / sd**2
    t._attach(src, dst, w, int(keep.sum()) - 8, ids)
    t._finish_covariance()
    return t


# ---------------------------------------------------------------------- dispatcher
def fit_transform2d(kind: str, src, dst, weights=None, *, ids=None, reflection=False) -> Transform2D:
    """Fit a 2D transformation by name.

    Parameters
    ----------
    kind : str
        ``"similarity"``, ``"affine"``, ``"projective"``, ``"poly2"`` or ``"poly3"``
        (aliases: ``helmert``/``conformal``, ``collinear``/``homography``).
    src, dst : array_like, shape (N, 2)
    weights : array_like, shape (N,) or (N, 2), optional
    ids : sequence, optional
    reflection : bool or "auto"
        Similarity only, see :func:`fit_similarity2d` (the other kinds can reflect anyway).

    Returns
    -------
    Transform2D
    """
    k = _check_kind(kind)
    if k == "similarity":
        return fit_similarity2d(src, dst, weights, ids=ids, reflection=reflection)
    if k == "affine":
        return fit_affine2d(src, dst, weights, ids=ids)
    if k == "projective":
        return fit_projective2d(src, dst, weights, ids=ids)
    return fit_polynomial2d(src, dst, int(k[-1]), weights, ids=ids)
