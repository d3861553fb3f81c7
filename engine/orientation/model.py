"""Stereo model formation and scale transfer of the stepwise ("etapové") solution.

Seed 732-777: the stepwise analytical solution works model by model — "jednotkou je model"
(seed 735) — in the chain (seed 737)::

    x', y', −f ; x'', y'', −f  → relative orientation → x'_F … z''_F → scale → x, y, z
                                → absolute orientation → X, Y, Z

Model formation (seed 760-770)
------------------------------
After the relative orientation both photos have a pose ``(R, C)`` in the *model frame*
(dependent pair: ``R_left = I``, ``C_left = 0``, ``C_right = (b_x, b_y, b_z)``).  The image
vectors rotated into the model frame are ``x'_F = R_L (x', y', −f)`` and
``x''_F = R_R (x'', y'', −f)``, and a model point satisfies (seed 770)::

    (x, y, z) = C_L + m_L · x'_F = C_R + m_P · x''_F

With the base ``b = C_R − C_L`` the seed solves the X-Z components for the two ray scale
factors (seed 760)::

    m_L = (b_x z''_F − b_z x''_F) / (x'_F z''_F − z'_F x''_F)
    m_P = (b_x z'_F  − b_z x'_F ) / (x'_F z''_F − z'_F x''_F)

(:func:`ray_scale_factors`).  The rays do not meet exactly (residual y-parallax), so
:func:`form_model` intersects them rigorously instead — n-ray least squares on the
collinearity equations (:func:`engine.geometry.intersection.intersect_batch`) — which gives the model
point, its covariance and the image residuals; ``m_L``, ``m_P`` are reported as
``|X − C| / |x_F|`` of the adjusted point and equal the seed formula for exact data.

The residual y-parallax of a point is reported two ways: ``ray_gap``, the signed shortest
distance between the two rays in model units, ``b · (d_L × d_R) / |d_L × d_R|`` (the
coplanarity determinant of seed 743/750 normalised by the unit ray directions ``d``), and
``py``, the same gap in photo units (divided by the mean ray scale factor).

Scale transfer (seed 756-770)
-----------------------------
Two neighbouring models of a strip share the middle photo (the right photo of model *a* is
the left photo of model *b*).  Each relative orientation has its own, arbitrary scale (``b_x``
chosen freely, seed 754), so model *b* must be scaled by ``k`` before it can be attached:
"on the tie points the scale of both photos must be the same" (seed 764).  The ray from the
common photo to a common point has the scale factor ``m_P`` in model *a* and ``m_L`` in model
*b*; since the image vector is the same, ``m_P^a / m_L^b = d_a / d_b`` with ``d`` the distance
of the point from the common projection centre.  :func:`scale_transfer` estimates ``k`` by
weighted least squares over the common points, ``min Σ w_i (d_a,i − k d_b,i)²``, and expresses
model *b* in model *a*'s frame::

    X_a = C_a + k · Q · (X_b − C_b),     Q = R_a R_bᵀ

(``(R_a, C_a)``, ``(R_b, C_b)``: the common photo's pose in either model), i.e. the base
components of model *b* are multiplied by ``k`` (seed 764-766) and model *b* is rotated and
shifted onto the common photo — the chaining of a strip by successive dependent relative
orientations (:func:`chain_models`).

Photo coordinates are distortion-free, relative to the principal point (or with ``pp`` given)
and in the unit of ``f`` (mm for film cameras, px otherwise).  Model coordinates are in the
unit of the base (``b_x``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import DegenerateGeometryError, InputError, ParallelRaysError, TooFewPointsError
from ..geometry.guards import paired_points
from ..geometry.intersection import intersect_batch
from ..geometry.rotation import opk_from_matrix

__all__ = ["StereoModel", "form_model", "ray_scale_factors", "ScaleTransfer", "scale_transfer",
           "chain_models"]


# ============================================================================ helpers
def _pose(cam, label: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        R, C = cam
    except (TypeError, ValueError):
        raise InputError("<input>", None, label, "expected a pose (R, C)") from None
    R = np.asarray(R, dtype=np.float64)
    C = np.asarray(C, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or C.shape != (3,):
        raise InputError("<input>", None, label, f"expected R (3, 3) and C (3,), got {R.shape} and {C.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(C))):
        raise InputError("<input>", None, label, "non-finite pose")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise InputError("<input>", None, label, "R is not a rotation matrix")
    return R, C


def _sigma_pair(sigma, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Image σ per observation for the left and the right photo, each (n, 2)."""
    if sigma is None:
        return np.ones((n, 2)), np.ones((n, 2))
    s = np.asarray(sigma, dtype=np.float64)
    try:
        if s.shape == (2, n, 2):
            sl, sr = s[0], s[1]
        else:
            b = np.broadcast_to(s[:, None] if s.ndim == 1 else s, (n, 2))
            sl = sr = b
    except ValueError:
        raise InputError("<input>", None, "sigma",
                         f"expected a scalar, ({n},), ({n}, 2) or (2, {n}, 2), got {s.shape}") from None
    sl = np.array(sl, dtype=np.float64)
    sr = np.array(sr, dtype=np.float64)
    if not (np.all(np.isfinite(sl)) and np.all(np.isfinite(sr)) and np.all(sl > 0) and np.all(sr > 0)):
        raise InputError("<input>", None, "sigma", "image σ must be finite and > 0")
    return sl, sr


def ray_scale_factors(base, xF_left, xF_right) -> tuple[np.ndarray, np.ndarray]:
    """Ray scale factors ``m_L``, ``m_P`` of the seed (seed 760) from the X-Z components.

    Parameters
    ----------
    base : array_like, shape (3,)
        ``b = C_right − C_left`` in the model frame.
    xF_left, xF_right : array_like, shape (N, 3) or (3,)
        Image vectors rotated into the model frame, ``x'_F = R_L (x', y', −f)`` and
        ``x''_F = R_R (x'', y'', −f)``.

    Returns
    -------
    m_L, m_P : ndarray, shape (N,)
        ``m_L = (b_x z''_F − b_z x''_F) / (x'_F z''_F − z'_F x''_F)`` and
        ``m_P = (b_x z'_F − b_z x'_F) / (x'_F z''_F − z'_F x''_F)``, so that
        ``C_L + m_L x'_F`` and ``C_R + m_P x''_F`` agree in x and z (seed 770).

    Raises
    ------
    ParallelRaysError
        The rays are parallel in the X-Z plane (no x-parallax, e.g. a base along Y); use
        :func:`form_model`, which intersects in 3D.
    """
    b = np.asarray(base, dtype=np.float64).reshape(3)
    p = np.atleast_2d(np.asarray(xF_left, dtype=np.float64))
    q = np.atleast_2d(np.asarray(xF_right, dtype=np.float64))
    den = p[:, 0] * q[:, 2] - p[:, 2] * q[:, 0]
    scale = np.linalg.norm(p[:, [0, 2]], axis=1) * np.linalg.norm(q[:, [0, 2]], axis=1)
    if np.any(np.abs(den) <= 1e-12 * scale):
        raise ParallelRaysError("ray_scale_factors: rays are parallel in the X-Z plane "
                                "(x'_F z''_F − z'_F x''_F = 0)")
    mL = (b[0] * q[:, 2] - b[2] * q[:, 0]) / den
    mP = (b[0] * p[:, 2] - b[2] * p[:, 0]) / den
    return mL, mP


# ============================================================================ the model
class _PointTable:
    """Access to the points of a result with ``ids`` (N,), ``xyz`` (N, 3) and ``covs`` (N, 3, 3):
    :class:`StereoModel` (model frame) and
    :class:`engine.orientation.absolute_orientation.OrientedModel` (object frame)."""

    @property
    def points(self) -> dict:
        """Point id → coordinates ``(3,)``."""
        return {i: self.xyz[k].copy() for k, i in enumerate(self.ids)}

    @property
    def cov(self) -> dict:
        """Point id → 3×3 covariance."""
        return {i: self.covs[k].copy() for k, i in enumerate(self.ids)}

    @property
    def std(self) -> np.ndarray:
        """``(N, 3)`` standard deviations of the coordinates."""
        return np.sqrt(np.clip(np.einsum("nii->ni", self.covs), 0.0, None))


@dataclass
class StereoModel(_PointTable):
    """A stereo model: the intersected points of one photo pair in its model frame.

    Attributes
    ----------
    ids : list
        Point identifiers, in input order.
    xyz : ndarray, shape (N, 3)
        Model coordinates (unit of the base).
    covs : ndarray, shape (N, 3, 3)
        Covariance of every model point (see ``covariance`` of :func:`form_model`).
    cofactor : ndarray, shape (N, 3, 3)
        ``N⁻¹`` of each point's intersection with the image weights ``1/σ²`` (a priori
        covariance when ``sigma`` was given in the unit of ``f``).
    residuals : ndarray, shape (N, 2, 2)
        Image residuals ``v = projected − measured`` (photo units) — ``residuals[i, 0]`` in the
        left and ``residuals[i, 1]`` in the right photo.
    ray_gap : ndarray, shape (N,)
        Signed shortest distance between the two rays (model units): the residual y-parallax
        in the model, ``b · (d_L × d_R) / |d_L × d_R|``.
    py : ndarray, shape (N,)
        The same gap in photo units, ``ray_gap / ((m_L + m_P) / 2)``.
    m_left, m_right : ndarray, shape (N,)
        Ray scale factors ``m_L``, ``m_P`` (seed 760, 770) of the adjusted point.
    cameras : dict
        Photo name → ``(R, C)`` in the model frame (``R`` = ``model_from_photo``).
    names : tuple of str
        ``(left, right)`` photo names.
    f : tuple of float
        Principal distances ``(f_left, f_right)``.
    sigma0 : float or None
        Pooled a-posteriori σ0 of the intersections, ``sqrt(Σ vᵀPv / (Σ rᵢ − orientation_dof))``
        (image units when ``sigma`` was not given); None without redundancy.
    redundancy : int
        ``Σ rᵢ − orientation_dof`` (``N − orientation_dof`` for a pair).
    frame : str
        Description of the frame (e.g. ``"model"`` or ``"model of 62-63"``).
    """

    ids: list
    xyz: np.ndarray
    covs: np.ndarray
    cofactor: np.ndarray
    residuals: np.ndarray
    ray_gap: np.ndarray
    py: np.ndarray
    m_left: np.ndarray
    m_right: np.ndarray
    cameras: dict
    names: tuple
    f: tuple
    sigma0: float | None
    redundancy: int
    frame: str = "model"
    history: list = field(default_factory=list)

    # ------------------------------------------------------------------ access
    @property
    def base(self) -> np.ndarray:
        """Base vector ``b = C_right − C_left`` in the model frame."""
        return self.cameras[self.names[1]][1] - self.cameras[self.names[0]][1]

    @property
    def base_length(self) -> float:
        return float(np.linalg.norm(self.base))

    def index(self, ids: Sequence) -> np.ndarray:
        """Row numbers of the given point ids (InputError for an unknown id)."""
        pos = {i: k for k, i in enumerate(self.ids)}
        try:
            return np.array([pos[i] for i in ids], dtype=np.int64)
        except KeyError as exc:
            raise InputError("<input>", None, "ids", f"point {exc.args[0]!r} is not in the model") from None

    # ------------------------------------------------------------------ transform
    def transformed(self, m: float, R, t, frame: str | None = None, note: str = "") -> "StereoModel":
        """The model after the similarity ``X' = t + m R X`` (new frame).

        Points, cameras (``R_cam' = R R_cam``, ``C' = t + m R C``), covariances
        (``m² R Σ Rᵀ``), ray gaps and ray scale factors (× m) are transformed; image residuals
        stay as they are.
        """
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        m = float(m)
        cams = {n: (R @ Rc, t + m * R @ Cc) for n, (Rc, Cc) in self.cameras.items()}
        rot = lambda S: m * m * np.einsum("ij,njk,lk->nil", R, S, R)  # noqa: E731
        return StereoModel(
            ids=list(self.ids), xyz=t + m * self.xyz @ R.T, covs=rot(self.covs),
            cofactor=rot(self.cofactor), residuals=self.residuals.copy(),
            ray_gap=m * self.ray_gap, py=self.py.copy(), m_left=m * self.m_left,
            m_right=m * self.m_right, cameras=cams, names=tuple(self.names), f=tuple(self.f),
            sigma0=self.sigma0, redundancy=self.redundancy,
            frame=frame if frame is not None else self.frame,
            history=list(self.history) + ([note] if note else []),
        )

    # ------------------------------------------------------------------ report
    def to_dict(self) -> dict:
        """JSON-serialisable summary (lists, floats, None; angles in degrees with ``_deg``)."""
        cams = {}
        for n, (R, C) in self.cameras.items():
            om, ph, ka = opk_from_matrix(R)
            cams[str(n)] = {"C": [float(v) for v in C], "R": R.tolist(),
                            "omega_deg": float(np.degrees(om)), "phi_deg": float(np.degrees(ph)),
                            "kappa_deg": float(np.degrees(ka))}
        std = self.std
        pts = []
        for k, i in enumerate(self.ids):
            pts.append({"id": str(i), "xyz": [float(v) for v in self.xyz[k]],
                        "std": [float(v) for v in std[k]],
                        "v_left": [float(v) for v in self.residuals[k, 0]],
                        "v_right": [float(v) for v in self.residuals[k, 1]],
                        "ray_gap": float(self.ray_gap[k]), "py": float(self.py[k]),
                        "m_left": float(self.m_left[k]), "m_right": float(self.m_right[k])})
        return {"frame": self.frame, "names": [str(n) for n in self.names],
                "f": [float(v) for v in self.f], "base": [float(v) for v in self.base],
                "base_length": self.base_length, "sigma0": self.sigma0,
                "redundancy": int(self.redundancy), "cameras": cams, "points": pts,
                "rms_py": float(np.sqrt(np.mean(self.py ** 2))) if len(self.py) else None,
                "history": list(self.history)}


def form_model(xy_left, xy_right, cam_left, cam_right, f_left: float, f_right: float | None = None,
               ids: Sequence | None = None, sigma=None, *, pp_left=(0.0, 0.0), pp_right=(0.0, 0.0),
               names: Sequence[str] = ("left", "right"), covariance: str = "pooled",
               orientation_dof: int = 0, frame: str = "model") -> StereoModel:
    """Model coordinates of all points measured on a relatively oriented pair (seed 760-770).

    Parameters
    ----------
    xy_left, xy_right : array_like, shape (N, 2)
        Photo coordinates of the same N points in the left and the right photo
        (distortion-free, unit of ``f``).
    cam_left, cam_right : tuple (R, C)
        Poses in the model frame, ``R`` = ``model_from_photo`` (3, 3) and ``C`` (3,) — e.g.
        ``RelativeOrientationResult.model_cameras()``.
    f_left : float
        Principal distance of the left photo.
    f_right : float, optional
        Principal distance of the right photo (default ``f_left``).
    ids : sequence, optional
        Point identifiers (default ``0 … N−1``); must be unique.
    sigma : None, float, array_like (N,), (N, 2) or (2, N, 2)
        Image σ (unit of ``f``), the same for both photos or ``sigma[0]`` left,
        ``sigma[1]`` right.  None = unit weights.
    pp_left, pp_right : (2,) principal points (subtracted from the photo coordinates).
    names : (str, str)
        Photo names (keys of ``cameras``; the middle photo of a strip must have the same name in
        both models for :func:`scale_transfer`).
    covariance : {"pooled", "per-point", "a-priori"}
        ``"pooled"``: ``σ0² N⁻¹`` with the σ0 pooled over all points (default; a pair has
        redundancy 1 per point, so a per-point σ0 is too noisy); ``"per-point"``: each point's
        own σ0 (as :func:`engine.geometry.intersection.intersect_batch`); ``"a-priori"``: ``N⁻¹``.
    orientation_dof : int
        Number of orientation parameters estimated from these same measurements (5 when the
        poses come from a relative orientation on these points) — subtracted from the pooled
        redundancy.
    frame : str
        Name of the model frame (stored in the result).

    Returns
    -------
    StereoModel

    Raises
    ------
    InputError
        Malformed arrays, poses or ids.
    TooFewPointsError
        No points.
    ParallelRaysError
        A point whose rays are (nearly) parallel (the message names it).
    DegenerateGeometryError
        A point intersected behind one of the cameras.
    """
    a, b = paired_points(xy_left, xy_right, "xy_left", "xy_right", 2)
    n = len(a)
    if n == 0:
        raise TooFewPointsError("form_model: no points")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError("<input>", None, "xy", "non-finite photo coordinate")
    fl = float(f_left)
    fr = fl if f_right is None else float(f_right)
    if not (np.isfinite(fl) and np.isfinite(fr) and fl > 0 and fr > 0):
        raise InputError("<input>", None, "f", "principal distances must be finite and > 0")
    ids = list(range(n)) if ids is None else list(ids)
    if len(ids) != n:
        raise InputError("<input>", None, "ids", f"{len(ids)} ids for {n} points")
    if len(set(ids)) != n:
        raise InputError("<input>", None, "ids", "duplicate point id")
    names = tuple(str(x) for x in names)
    if len(names) != 2 or names[0] == names[1]:
        raise InputError("<input>", None, "names", "two different photo names are needed")
    if covariance not in ("pooled", "per-point", "a-priori"):
        raise InputError("<input>", None, "covariance", f"unknown covariance {covariance!r}")
    RL, CL = _pose(cam_left, "cam_left")
    RR, CR = _pose(cam_right, "cam_right")
    if np.linalg.norm(CR - CL) == 0:
        raise DegenerateGeometryError("form_model: the two projection centres coincide (zero base)")
    sl, sr = _sigma_pair(sigma, n)
    a = a - np.asarray(pp_left, dtype=np.float64)
    b = b - np.asarray(pp_right, dtype=np.float64)

    idx = np.repeat(np.arange(n), 2)
    xy = np.empty((2 * n, 2))
    xy[0::2], xy[1::2] = a, b
    Rk = np.empty((2 * n, 3, 3))
    Rk[0::2], Rk[1::2] = RL, RR
    Ck = np.empty((2 * n, 3))
    Ck[0::2], Ck[1::2] = CL, CR
    fk = np.empty(2 * n)
    fk[0::2], fk[1::2] = fl, fr
    sk = np.empty((2 * n, 2))
    sk[0::2], sk[1::2] = sl, sr
    res = intersect_batch(idx, xy, Rk, Ck, fk, n_points=n, sigma=sk)
    if not np.all(res.ok):
        bad = [(ids[p], res.reason[p]) for p in np.flatnonzero(~res.ok)]
        msg = "; ".join(f"{i}: {r}" for i, r in bad[:10])
        if any(r == "parallel rays" for _, r in bad):
            raise ParallelRaysError(f"form_model: points cannot be intersected ({msg})")
        raise DegenerateGeometryError(f"form_model: points cannot be intersected ({msg})")
    X = res.XYZ
    v = res.residuals.reshape(n, 2, 2)
    W = 1.0 / sk ** 2
    vpv = np.sum(W * res.residuals ** 2, axis=1).reshape(n, 2).sum(axis=1)
    s0p = res.sigma0
    Q = _cofactors(X, a, b, RL, CL, RR, CR, fl, fr, sl, sr)   # N⁻¹ with weights 1/σ²
    red = int(n - int(orientation_dof))  # 2 rays: 4 observations − 3 unknowns per point
    sigma0 = float(np.sqrt(vpv.sum() / red)) if red > 0 else None
    if covariance == "pooled":
        covs = Q * (sigma0 ** 2 if sigma0 is not None else 1.0)
    elif covariance == "per-point":
        covs = Q * np.where(np.isfinite(s0p), s0p ** 2, 1.0)[:, None, None]
    else:
        covs = Q.copy()
    # y-parallax: signed distance between the rays, ray scale factors
    pL = np.column_stack([a, np.full(n, -fl)]) @ RL.T     # x'_F
    pR = np.column_stack([b, np.full(n, -fr)]) @ RR.T     # x''_F
    nrm = np.cross(pL / np.linalg.norm(pL, axis=1, keepdims=True),
                   pR / np.linalg.norm(pR, axis=1, keepdims=True))
    nn = np.linalg.norm(nrm, axis=1)
    gap = (nrm @ (CR - CL)) / nn
    mL = np.linalg.norm(X - CL, axis=1) / np.linalg.norm(pL, axis=1)
    mR = np.linalg.norm(X - CR, axis=1) / np.linalg.norm(pR, axis=1)
    py = gap / (0.5 * (mL + mR))
    return StereoModel(ids=ids, xyz=X, covs=covs, cofactor=Q, residuals=v, ray_gap=gap, py=py,
                       m_left=mL, m_right=mR, cameras={names[0]: (RL, CL), names[1]: (RR, CR)},
                       names=names, f=(fl, fr), sigma0=sigma0, redundancy=max(red, 0), frame=frame)


def _cofactors(X, a, b, RL, CL, RR, CR, fl, fr, sl, sr) -> np.ndarray:
    """Per-point ``N⁻¹`` of the two-ray collinearity intersection (analytic Jacobian)."""
    N = np.zeros((len(X), 3, 3))
    for R, C, f, s in ((RL, CL, fl, sl), (RR, CR, fr, sr)):
        c = (X - C) @ R                      # Rᵀ (X − C)
        inv = 1.0 / c[:, 2]
        Jd = np.zeros((len(X), 2, 3))
        Jd[:, 0, 0] = -f * inv
        Jd[:, 0, 2] = f * c[:, 0] * inv ** 2
        Jd[:, 1, 1] = -f * inv
        Jd[:, 1, 2] = f * c[:, 1] * inv ** 2
        J = Jd @ R.T
        N += np.einsum("nai,na,naj->nij", J, 1.0 / s ** 2, J)
    return np.linalg.inv(N)


# ============================================================================ scale transfer
@dataclass
class ScaleTransfer:
    """Result of :func:`scale_transfer`.

    Attributes
    ----------
    k : float
        Scale factor applied to model *b* (its base components are multiplied by ``k``).
    std_k : float or None
        A-posteriori standard deviation of ``k`` (None with a single common point).
    std_k_apriori : float
        ``sqrt(1 / Σ wᵢ d_b,i²)`` from the weights alone.
    common_photo : str
        The photo shared by both models.
    ids : list
        Common points used.
    d_a, d_b : ndarray, shape (n,)
        Distances of the common points from the common projection centre in model *a* and *b*.
    k_points : ndarray, shape (n,)
        Per-point ratios ``d_a / d_b`` (``= m_P^a / m_L^b``, seed 760-766).
    weights : ndarray, shape (n,)
    residuals : ndarray, shape (n, 3)
        ``transferred b − a`` at the common points, in model *a*'s frame (the along-ray part is
        the scale misfit, the rest the difference of the two models' shapes).
    rms : float
        Per-point RMS of ``residuals`` (3D).
    R : ndarray, shape (3, 3)
        ``Q = R_a R_bᵀ``, rotation of model *b*'s frame into model *a*'s.
    t : ndarray, shape (3,)
        ``C_a − k Q C_b``: translation of the similarity ``X_a = t + k Q X_b``.
    model : StereoModel
        Model *b* scaled by ``k`` and expressed in model *a*'s frame.
    """

    k: float
    std_k: float | None
    std_k_apriori: float
    common_photo: str
    ids: list
    d_a: np.ndarray
    d_b: np.ndarray
    k_points: np.ndarray
    weights: np.ndarray
    residuals: np.ndarray
    rms: float
    R: np.ndarray
    t: np.ndarray
    model: StereoModel

    def to_dict(self) -> dict:
        return {"k": self.k, "std_k": self.std_k, "std_k_apriori": self.std_k_apriori,
                "common_photo": self.common_photo, "rms": self.rms,
                "R": self.R.tolist(), "t": [float(v) for v in self.t],
                "points": [{"id": str(i), "d_a": float(da), "d_b": float(db), "k": float(kk),
                            "weight": float(w), "residual": [float(x) for x in r]}
                           for i, da, db, kk, w, r in zip(self.ids, self.d_a, self.d_b, self.k_points,
                                                          self.weights, self.residuals)]}


def _common_photo(model_a: StereoModel, model_b: StereoModel, common_photo) -> tuple[str, str]:
    if common_photo is not None:
        if isinstance(common_photo, (tuple, list)):
            na, nb = (str(x) for x in common_photo)
        else:
            na = nb = str(common_photo)
        if na not in model_a.cameras:
            raise InputError("<input>", None, "common_photo", f"{na!r} is not a photo of model a")
        if nb not in model_b.cameras:
            raise InputError("<input>", None, "common_photo", f"{nb!r} is not a photo of model b")
        return na, nb
    shared = [n for n in model_a.names if n in model_b.cameras]
    if len(shared) == 1:
        return shared[0], shared[0]
    if len(shared) > 1:
        raise InputError("<input>", None, "common_photo",
                         "both models contain the same two photos: nothing to chain")
    # no common name: the right photo of a is the left photo of b (strip order)
    return model_a.names[1], model_b.names[0]


def scale_transfer(model_a: StereoModel, model_b: StereoModel, common_ids: Sequence | None = None, *,
                   common_photo=None, weighting: str = "cofactor") -> ScaleTransfer:
    """Scale transfer between neighbouring models sharing the middle photo (seed 756-770).

    Parameters
    ----------
    model_a : StereoModel
        The model already in the strip frame (its scale is kept).
    model_b : StereoModel
        The next model (its own arbitrary scale, e.g. a dependent pair with ``b_x = 1``).
    common_ids : sequence, optional
        Tie points measured in both models (at least one; default: all shared ids).  Points in
        the triple overlap of the three photos.
    common_photo : str or (str, str), optional
        Name of the shared photo (or its names in model *a* and *b*).  Default: the one photo
        name both models have; if they share none, the right photo of *a* and the left photo of
        *b*.
    weighting : {"cofactor", "equal"}
        ``"cofactor"``: ``wᵢ = 1 / (q_a,i + k₀² q_b,i)`` with ``q`` the variance of the
        distance along the ray from the model points' cofactor matrices (far points, whose
        depth is weak, count less); ``"equal"``: ``wᵢ = 1 / d_b,i²``, i.e. the mean of the ratios
        weighted like relative errors.

    Returns
    -------
    ScaleTransfer
        With ``k = Σ wᵢ d_a,i d_b,i / Σ wᵢ d_b,i²`` (least squares of ``d_a ≈ k d_b``), its
        precision ``σ_k = sqrt(vᵀPv / (n − 1) / Σ wᵢ d_b,i²)`` and ``.model``, model *b* in
        model *a*'s frame: ``X_a = C_a + k R_a R_bᵀ (X_b − C_b)``.

    Raises
    ------
    TooFewPointsError
        No common point.
    InputError
        Unknown ids / photos.
    DegenerateGeometryError
        A common point coincides with the common projection centre.
    """
    na, nb = _common_photo(model_a, model_b, common_photo)
    if common_ids is None:
        inb = set(model_b.ids)
        common_ids = [i for i in model_a.ids if i in inb]
    common_ids = list(common_ids)
    if len(common_ids) == 0:
        raise TooFewPointsError("scale transfer needs at least one point common to both models")
    if len(set(common_ids)) != len(common_ids):
        raise InputError("<input>", None, "common_ids", "duplicate point id")
    if weighting not in ("cofactor", "equal"):
        raise InputError("<input>", None, "weighting", f"unknown weighting {weighting!r}")
    ia, ib = model_a.index(common_ids), model_b.index(common_ids)
    Ra, Ca = model_a.cameras[na]
    Rb, Cb = model_b.cameras[nb]
    ua = model_a.xyz[ia] - Ca
    ub = model_b.xyz[ib] - Cb
    da = np.linalg.norm(ua, axis=1)
    db = np.linalg.norm(ub, axis=1)
    if np.any(da == 0) or np.any(db == 0):
        raise DegenerateGeometryError("scale transfer: a common point coincides with the projection centre")
    kp = da / db
    if weighting == "equal":
        w = 1.0 / db ** 2
    else:
        ea, eb = ua / da[:, None], ub / db[:, None]
        qa = np.einsum("ni,nij,nj->n", ea, model_a.cofactor[ia], ea)
        qb = np.einsum("ni,nij,nj->n", eb, model_b.cofactor[ib], eb)
        k0 = float(np.sum(da) / np.sum(db))
        w = 1.0 / (qa + k0 ** 2 * qb)
        if not np.all(np.isfinite(w) & (w > 0)):
            w = 1.0 / db ** 2
    swdd = float(np.sum(w * db * db))
    k = float(np.sum(w * da * db) / swdd)
    v = k * db - da
    n = len(common_ids)
    std_k = float(np.sqrt(np.sum(w * v * v) / (n - 1) / swdd)) if n > 1 else None
    std_k_ap = float(np.sqrt(1.0 / swdd))
    Q = Ra @ Rb.T
    t = Ca - k * Q @ Cb
    mb = model_b.transformed(k, Q, t, frame=model_a.frame,
                             note=f"scale transfer k={k:.9g} onto photo {na} of {model_a.frame}")
    resid = mb.xyz[ib] - model_a.xyz[ia]
    rms = float(np.sqrt(np.mean(np.sum(resid ** 2, axis=1))))
    return ScaleTransfer(k=k, std_k=std_k, std_k_apriori=std_k_ap, common_photo=na, ids=common_ids,
                         d_a=da, d_b=db, k_points=kp, weights=w, residuals=resid, rms=rms, R=Q, t=t,
                         model=mb)


def chain_models(models: Sequence[StereoModel], common_ids: Sequence | None = None,
                 **kwargs) -> tuple[list[StereoModel], list[ScaleTransfer]]:
    """Chain a strip of models into the frame (and scale) of the first one (seed 756-770).

    Each model is attached to the previous, already transferred one by :func:`scale_transfer`
    (successive dependent relative orientations: the left photo of model j+1 is the right photo
    of model j).

    Parameters
    ----------
    models : sequence of StereoModel
        In strip order.
    common_ids : sequence of sequences, optional
        ``common_ids[j]`` are the tie points between model j and j+1 (default: all shared ids).
    **kwargs
        Passed to :func:`scale_transfer` (``weighting``).

    Returns
    -------
    chained : list of StereoModel
        ``chained[0]`` is ``models[0]``; the others are transformed into its frame.
    transfers : list of ScaleTransfer
        One per link (``len(models) − 1``).
    """
    models = list(models)
    if not models:
        raise TooFewPointsError("chain_models: no models")
    chained = [models[0]]
    transfers = []
    for j in range(1, len(models)):
        ids = None if common_ids is None else common_ids[j - 1]
        st = scale_transfer(chained[-1], models[j], ids, **kwargs)
        transfers.append(st)
        chained.append(st.model)
    return chained, transfers
