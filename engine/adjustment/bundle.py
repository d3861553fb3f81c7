"""Bundle block adjustment ("svazkové vyrovnání", seed lines 672-731 and 930-1122).

Model
-----
Observation equations (seed 930-945): every measured image point gives two collinearity
equations in *pixels*, through the full camera model of :mod:`engine.geometry.camera` (Brown radial +
decentering, affinity/shear), so self-calibration of any subset of
``f, cx, cy, k1, k2, k3, p1, p2, b1, b2`` per camera is possible.  Further observations,
each with its σ: control points (fixed, weighted, XY-only, Z-only), GNSS camera positions
with a lever arm ``X_GNSS = X0 + R·a`` (seed 964-1038: ``ΔKAM``), INS attitudes, measured
distances (scale bars) and prior interior orientation.

Unknowns: exterior orientation per image (X0 and a rotation increment δ applied as
``R ← R·exp([δ]×)``, which is free of the ω-φ-κ gimbal lock; ω, φ, κ and their σ are reported),
object points, the free IO parameters per camera, optionally the lever arm per camera.

Solver
------
Levenberg-Marquardt with analytic Jacobians, vectorised over observations.  Object points
are eliminated with their 3×3 blocks (the reduced system of the seed, lines 720-731)::

    (N11 − N12 N22⁻¹ N12ᵀ) x1 = n1 − N12 N22⁻¹ n2

``N11`` holds the camera-side unknowns (EO, IO, lever arms, and the few points tied by
distances), ``N22`` is block diagonal.  The reduced system is solved by dense Cholesky when
small and with scipy.sparse (SuperLU) when large; memory grows like the reduced system.

Speed: everything that depends only on the structure (working order of the observations,
per-image row ranges, the observation pairs of every image pair and the flat targets of every
block in the reduced matrix) is built once per problem (:class:`_Layout`); an iteration only
evaluates numbers on planar per-observation arrays: one BLAS product per image for ``N11`` and
the gradient, the Schur blocks ``Σ_p W̃_ip W̃_jpᵀ`` as batched products of gathered rows (or one
symmetric rank-k product of a dense ``W̃`` when most points are seen in most images), and the
residuals of an accepted trial point are reused for the next linearisation.

Statistics: σ0 = √(vᵀPv / r), standard deviations of all parameters (point covariances from the
Schur structure, never inverting the full normal matrix), IO correlations, residuals per
observation, RMS per image, control/check-point tables, Baarda's data snooping (w-test on
normalised residuals, optional iterative removal of the worst blunder).
"""
from __future__ import annotations

import collections
import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import Camera, IO_PARAMS
from ..errors import Cancelled, DatumError, DegenerateGeometryError, ParallelRaysError, TooFewPointsError
from ..geometry.rotation import opk_from_matrix, matrix_from_rotvec, skew

__all__ = ["BundleOptions", "BundleResult", "bundle_adjust", "BundleProblem",
           "build_problem", "solve", "W_TEST_CRITICAL"]

#: two-sided critical value of Baarda's w-test, α0 = 0.1 % (normal distribution)
W_TEST_CRITICAL = 3.29
#: σ used for coordinates that are "fixed" inside a partially constrained control point
FIXED_SIGMA_M = 1e-6


@dataclass
class BundleOptions:
    """Options of :func:`bundle_adjust`.

    self_calibrate : IO parameter names to estimate, for every camera (tuple) or per camera
        id (dict id → tuple).
    io_prior_sigma : optional σ per IO parameter name; estimated parameters with a σ here get a
        prior observation of their initial value.
    datum : ``"auto"`` (control if there is any, else GNSS, else error), ``"control"``,
        ``"free"`` (inner constraints on the projection centres and attitudes), ``"fixed_image"``
        (EO of ``fixed_image`` fixed and the largest base component to ``scale_image`` fixed —
        the "dependent relative orientation" datum), ``"none"`` (no datum: pure minimisation,
        e.g. BAL problems; no parameter precision).
    robust : ``"none"``, ``"huber"`` or ``"cauchy"`` on the normalised image residual
        (``robust_scale`` in units of σ).
    snoop : Baarda data snooping (w-test).  With ``remove_blunders`` the worst observation with
        |w| > ``w_critical`` is removed and the block re-adjusted, up to ``max_removed``.
    """

    self_calibrate: tuple | dict = ()
    io_prior_sigma: dict = field(default_factory=dict)
    image_sigma_px: float = 1.0
    datum: str = "auto"
    fixed_image: str | None = None
    scale_image: str | None = None
    use_gnss: bool = True
    use_ins: bool = True
    lever_arm: dict | None = None  # camera id → (3,) lever arm in the photo frame [m]
    estimate_lever_arm: bool = False
    robust: str = "none"
    robust_scale: float = 3.0
    snoop: bool = False
    remove_blunders: bool = False
    w_critical: float = W_TEST_CRITICAL
    max_removed: int = 20
    max_iterations: int = 100
    tol: float = 1e-10
    dense_limit: int = 4000
    compute_covariance: bool = True
    progress: object = None  # callable(fraction, message) -> bool (False = cancel)


# ============================================================================ problem layout
@dataclass
class BundleProblem:
    """Index structure and current state of a bundle adjustment (built by :func:`build_problem`)."""

    image_ids: list
    camera_ids: list
    point_ids: list
    cameras: list  # Camera objects (current IO)
    X0: np.ndarray  # (I, 3)
    R: np.ndarray  # (I, 3, 3)
    io: np.ndarray  # (C, 10)
    XYZ: np.ndarray  # (P, 3)
    lever: np.ndarray  # (C, 3)
    # observations
    obs_img: np.ndarray
    obs_pt: np.ndarray
    obs_uv: np.ndarray
    obs_sigma: np.ndarray
    obs_active: np.ndarray
    obs_line: list
    img_cam: np.ndarray  # (I,)
    # unknown layout
    eo_col: np.ndarray  # (I, 6) column of each EO component or −1
    io_col: np.ndarray  # (C, 10)
    lever_col: np.ndarray  # (C, 3)
    pt_col: np.ndarray  # (P, 3) column for points in the reduced system or −1
    pt_elim: np.ndarray  # (P,) bool: eliminated (Schur) unknown
    pt_fixed: np.ndarray  # (P,) bool
    n_red: int
    # priors
    ctrl_w: np.ndarray  # (P, 3) weights 1/σ² of control coordinates (0 = none)
    ctrl_xyz: np.ndarray  # (P, 3)
    gnss: list  # (image index, obs (3,), σ (3,))
    ins: list  # (image index, opk (3,), σ (3,))
    distances: list  # (p, q, d, σ)
    io_prior: list  # (camera index, param index, value, σ)
    roles: list
    datum: str
    constraints: np.ndarray | None = None  # (n_red, k) inner-constraint matrix for datum="free"
    dropped_points: list = field(default_factory=list)  # tie points seen once: not adjusted


def _cam_params(c: Camera) -> np.ndarray:
    return c.params()


def build_problem(project, options: BundleOptions) -> BundleProblem:
    """Index the unknowns and observations of a project (all images must have an EO and every
    adjusted point an XYZ: see :func:`engine.adjustment.bundle_init.initialize`)."""
    image_ids = [i for i, img in project.images.items() if img.oriented]
    if not image_ids:
        raise TooFewPointsError("no image has an (approximate) exterior orientation")
    img_index = {k: n for n, k in enumerate(image_ids)}
    camera_ids = list(dict.fromkeys(project.images[i].camera for i in image_ids))
    cam_index = {k: n for n, k in enumerate(camera_ids)}
    # points: everything observed in an adjusted image, except check points
    obs = [o for o in project.observations if o.image in img_index]
    check_ids = {q for q, pt in project.points.items() if pt is not None and pt.role == "check"}
    pids = [o.point for o in obs if o.point not in check_ids]
    # tie points without coordinates seen in a single image cannot be determined: left out
    n_seen = collections.Counter(pids)
    dropped = [q for q, c in n_seen.items() if c < 2 and (project.points.get(q) is None or project.points[q].role == "tie")]
    dropped_set = set(dropped)
    point_ids = [q for q in dict.fromkeys(pids) if q not in dropped_set]
    # distances may involve points observed nowhere else (still unknowns)
    for d in getattr(project, "distances", []):
        for q in (d.point1, d.point2):
            if q not in point_ids and q in project.points and project.points[q].role != "check":
                point_ids.append(q)
    pt_index = {k: n for n, k in enumerate(point_ids)}
    P = len(point_ids)
    XYZ = np.full((P, 3), np.nan)
    ctrl_w = np.zeros((P, 3))
    ctrl_xyz = np.zeros((P, 3))
    pt_fixed = np.zeros(P, dtype=bool)
    roles = []
    for n, pid in enumerate(point_ids):
        pt = project.points.get(pid)
        roles.append(pt.role if pt is not None else "tie")
        if pt is not None and pt.XYZ is not None:
            XYZ[n] = pt.XYZ
            if pt.XYZ_approx is not None:  # unsurveyed axes of XY-only / Z-only control
                XYZ[n] = np.where(np.isfinite(pt.XYZ), pt.XYZ, pt.XYZ_approx)
        if pt is not None and pt.role == "control" and pt.XYZ is not None:
            sig = pt.sigma if pt.sigma is not None else np.zeros(3)
            given = np.isfinite(pt.XYZ) & ~np.isinf(sig)
            if np.all(given & (sig == 0)):
                pt_fixed[n] = True
            for a in range(3):
                if given[a]:
                    s = sig[a] if sig[a] > 0 else FIXED_SIGMA_M
                    ctrl_w[n, a] = 1.0 / s ** 2
                    ctrl_xyz[n, a] = pt.XYZ[a]
    missing = [point_ids[n] for n in np.flatnonzero(~pt_fixed & ~np.all(np.isfinite(XYZ), axis=1))]
    if missing:
        raise TooFewPointsError(f"{len(missing)} point(s) have no approximate coordinates "
                                f"(e.g. {missing[:5]}): run the initialisation first")

    obs = [o for o in obs if o.point in pt_index]
    K = len(obs)
    obs_img = np.fromiter((img_index[o.image] for o in obs), dtype=np.int64, count=K)
    obs_pt = np.fromiter((pt_index[o.point] for o in obs), dtype=np.int64, count=K)
    obs_uv = np.array([o.uv for o in obs], dtype=float).reshape(K, 2)
    sig_list = [o.sigma for o in obs]
    if all(s is None for s in sig_list):
        obs_sigma = np.full((K, 2), float(options.image_sigma_px))
    else:
        obs_sigma = np.array([s if s is not None else [options.image_sigma_px] * 2 for s in sig_list],
                             dtype=float).reshape(K, 2)
    img_cam = np.array([cam_index[project.images[i].camera] for i in image_ids], dtype=np.int64)
    I, C = len(image_ids), len(camera_ids)
    X0 = np.array([project.images[i].X0 for i in image_ids], dtype=float)
    R = np.array([project.images[i].R() for i in image_ids], dtype=float)
    cams = [project.cameras[c] for c in camera_ids]
    io = np.array([_cam_params(c) for c in cams], dtype=float)

    # --- datum choice
    datum = options.datum
    has_control = bool(np.any(ctrl_w > 0))
    gnss = []
    ins = []
    if options.use_gnss:
        for n, iid in enumerate(image_ids):
            img = project.images[iid]
            if img.sigma_X0 is not None and np.all(np.isfinite(img.sigma_X0)):
                obs_X0 = img.X0_gnss if getattr(img, "X0_gnss", None) is not None else img.X0
                gnss.append((n, np.array(obs_X0, float), np.maximum(np.asarray(img.sigma_X0, float), FIXED_SIGMA_M)))
    if options.use_ins:
        for n, iid in enumerate(image_ids):
            img = project.images[iid]
            if img.sigma_opk is not None and np.all(np.isfinite(img.sigma_opk)):
                ins.append((n, np.array(img.opk, float), np.maximum(np.asarray(img.sigma_opk, float), 1e-9)))
    if datum == "auto":
        datum = "control" if has_control else ("gnss" if len(gnss) >= 3 else "missing")
    if datum == "missing":
        raise DatumError("no datum: the block has no control points and fewer than 3 GNSS camera positions; "
                         "give control, or choose datum='free' or 'fixed_image'")
    if datum == "control" and not has_control:
        raise DatumError("datum 'control' but no control point is observed in the adjusted images")

    # --- columns of the reduced system
    col = 0
    eo_col = -np.ones((I, 6), dtype=np.int64)
    fixed_img = None
    if datum == "fixed_image":
        fixed_img = img_index.get(options.fixed_image, 0) if options.fixed_image else 0
        if options.fixed_image and options.fixed_image not in img_index:
            raise DatumError(f"fixed image '{options.fixed_image}' is not an oriented image of the block")
    scale_img = None
    has_distances = any(d.point1 in pt_index and d.point2 in pt_index for d in getattr(project, "distances", []))
    if datum == "fixed_image" and not has_distances:  # with scale bars the scale comes from them
        if options.scale_image:
            if options.scale_image not in img_index:
                raise DatumError(f"scale image '{options.scale_image}' is not an oriented image of the block")
            scale_img = img_index[options.scale_image]
        else:
            dist = np.linalg.norm(X0 - X0[fixed_img], axis=1)
            scale_img = int(np.argmax(dist))
        if scale_img == fixed_img:
            raise DatumError("datum 'fixed_image' needs a second image for the scale")
    scale_axis = None
    if scale_img is not None:
        scale_axis = int(np.argmax(np.abs(X0[scale_img] - X0[fixed_img])))
    for n in range(I):
        for a in range(6):
            if n == fixed_img:
                continue
            if n == scale_img and a == scale_axis:
                continue
            eo_col[n, a] = col
            col += 1
    io_col = -np.ones((C, 10), dtype=np.int64)
    for c, cid in enumerate(camera_ids):
        sc = options.self_calibrate
        names = sc.get(cid, ()) if isinstance(sc, dict) else sc
        for name in names:
            if name not in IO_PARAMS:
                raise ValueError(f"unknown interior-orientation parameter '{name}' (expected one of {IO_PARAMS})")
            io_col[c, IO_PARAMS.index(name)] = col
            col += 1
    lever = np.zeros((C, 3))
    if options.lever_arm:
        for c, cid in enumerate(camera_ids):
            if cid in options.lever_arm:
                lever[c] = np.asarray(options.lever_arm[cid], float)
    lever_col = -np.ones((C, 3), dtype=np.int64)
    if options.estimate_lever_arm:
        if not gnss:
            raise DatumError("estimating a lever arm needs GNSS camera positions")
        for c in range(C):
            lever_col[c] = np.arange(col, col + 3)
            col += 3
    distances = []
    dist_pts = set()
    for d in getattr(project, "distances", []):
        if d.point1 in pt_index and d.point2 in pt_index:
            s = d.sigma if (d.sigma is not None and d.sigma > 0) else FIXED_SIGMA_M
            distances.append((pt_index[d.point1], pt_index[d.point2], float(d.distance), float(s)))
            dist_pts.update([pt_index[d.point1], pt_index[d.point2]])
    pt_col = -np.ones((P, 3), dtype=np.int64)
    for p in sorted(dist_pts):
        if not pt_fixed[p]:
            pt_col[p] = np.arange(col, col + 3)
            col += 3
    pt_elim = ~pt_fixed & (pt_col[:, 0] < 0)
    io_prior = []
    for c in range(C):
        for j, name in enumerate(IO_PARAMS):
            if io_col[c, j] >= 0 and name in options.io_prior_sigma:
                io_prior.append((c, j, io[c, j], float(options.io_prior_sigma[name])))
    prob = BundleProblem(image_ids, camera_ids, point_ids, cams, X0, R, io, np.where(np.isfinite(XYZ), XYZ, 0.0),
                         lever, obs_img, obs_pt, obs_uv, obs_sigma, np.ones(K, dtype=bool),
                         [o.line for o in obs], img_cam, eo_col, io_col, lever_col, pt_col, pt_elim, pt_fixed,
                         col, ctrl_w, ctrl_xyz, gnss, ins, distances, io_prior, roles, datum)
    if datum == "free":
        prob.constraints = _inner_constraints(prob)
    prob.dropped_points = dropped
    return prob


def _inner_constraints(prob: BundleProblem) -> np.ndarray:
    """Inner constraints (7 columns) on the projection centres and attitudes.

    The columns span the effect of an infinitesimal similarity of the object frame on the
    camera-side unknowns: translation (dX0 = t), rotation (dX0 = ω × (X0 − c), δ = Rᵀω) and
    scale (dX0 = s (X0 − c)).  Gᵀ dx = 0 fixes the centroid, mean attitude and scale of the
    projection centres (a free network whose precision refers to that datum).
    """
    G = np.zeros((prob.n_red, 7))
    c = prob.X0.mean(axis=0)
    for n in range(len(prob.image_ids)):
        cols = prob.eo_col[n]
        Xc = prob.X0[n] - c
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            dX = np.zeros(6)
            dX[k] = 1.0  # translation
            _put(G[:, k], cols, dX)
            rot = np.concatenate([np.cross(e, Xc), prob.R[n].T @ e])
            _put(G[:, 3 + k], cols, rot)
        _put(G[:, 6], cols, np.concatenate([Xc, np.zeros(3)]))
    # points carried in the reduced system move with the similarity too
    for p in np.where(prob.pt_col[:, 0] >= 0)[0]:
        Xc = prob.XYZ[p] - c
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            G[prob.pt_col[p], k] += e
            G[prob.pt_col[p], 3 + k] += np.cross(e, Xc)
        G[prob.pt_col[p], 6] += Xc
    if prob.distances:  # measured distances give the scale: only 6 inner constraints
        G = G[:, :6]
    norms = np.linalg.norm(G, axis=0)
    return G / np.where(norms > 0, norms, 1.0)


def _put(vec, cols, vals):
    m = cols >= 0
    vec[cols[m]] += vals[m]


# ============================================================================ model evaluation
def _image_residuals(prob: BundleProblem, need_jac: bool = True):
    """Whitened image residuals (K, 2) and Jacobian blocks.

    Returns r, Jc (K, 2, m), cols (K, m), Jp (K, 2, 3) — Jp refers to the point of each
    observation (zero for fixed points; for points carried in the reduced system the point
    columns are included in ``cols``).
    """
    act = prob.obs_active
    ii = prob.obs_img[act]
    pp = prob.obs_pt[act]
    cc = prob.img_cam[ii]
    io = prob.io[cc]  # (K, 10)
    f, cx, cy, k1, k2, k3, p1, p2, b1, b2 = io.T
    R = prob.R[ii]
    D = prob.XYZ[pp] - prob.X0[ii]
    c = np.einsum("kji,kj->ki", R, D)  # Rᵀ(X − X0), photo frame
    iz = 1.0 / c[:, 2]
    xn = -c[:, 0] * iz
    yn = c[:, 1] * iz
    r2 = xn * xn + yn * yn
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * rad + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * rad + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    u = cx + (f + b1) * xd + b2 * yd
    v = cy + f * yd
    s = prob.obs_sigma[act]
    r = np.column_stack([(u - prob.obs_uv[act, 0]) / s[:, 0], (v - prob.obs_uv[act, 1]) / s[:, 1]])
    if not need_jac:
        return r, None, None, None, c
    K = len(ii)
    # M = d(u,v)/dc = A·B·C with A = d(u,v)/d(xd,yd) = [[f+b1, b2], [0, f]],
    # B = d(xd,yd)/d(xn,yn) (distortion), C = d(xn,yn)/dc — written out (einsum is slow here)
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    B00 = rad + 2 * xn * xn * drad + 2 * p1 * yn + 6 * p2 * xn
    B01 = 2 * xn * yn * drad + 2 * p1 * xn + 2 * p2 * yn
    B11 = rad + 2 * yn * yn * drad + 6 * p1 * yn + 2 * p2 * xn
    fb = f + b1
    AB00, AB01 = fb * B00 + b2 * B01, fb * B01 + b2 * B11
    AB10, AB11 = f * B01, f * B11
    s0, s1 = 1.0 / s[:, 0], 1.0 / s[:, 1]
    iz2 = iz * iz
    M = np.empty((K, 2, 3))
    M[:, 0, 0] = -AB00 * iz * s0
    M[:, 0, 1] = AB01 * iz * s0
    M[:, 0, 2] = (AB00 * c[:, 0] - AB01 * c[:, 1]) * iz2 * s0
    M[:, 1, 0] = -AB10 * iz * s1
    M[:, 1, 1] = AB11 * iz * s1
    M[:, 1, 2] = (AB10 * c[:, 0] - AB11 * c[:, 1]) * iz2 * s1
    # d/dX = M Rᵀ
    Jx = (M[:, :, 0, None] * R[:, None, :, 0] + M[:, :, 1, None] * R[:, None, :, 1]
          + M[:, :, 2, None] * R[:, None, :, 2])
    # EO: d/dX0 = −Jx ; d/dδ = M [c]×
    Jd = np.empty((K, 2, 3))
    Jd[:, :, 0] = M[:, :, 1] * c[:, None, 2] - M[:, :, 2] * c[:, None, 1]
    Jd[:, :, 1] = M[:, :, 2] * c[:, None, 0] - M[:, :, 0] * c[:, None, 2]
    Jd[:, :, 2] = M[:, :, 0] * c[:, None, 1] - M[:, :, 1] * c[:, None, 0]
    # camera-side columns actually used (EO, the estimated IO parameters, reduced points)
    use_eo = bool(np.any(prob.eo_col >= 0))
    io_used = np.flatnonzero(np.any(prob.io_col >= 0, axis=0))
    use_pt = bool(np.any(prob.pt_col >= 0))
    m = 6 * use_eo + len(io_used) + 3 * use_pt
    Jc = np.empty((K, 2, m))
    cols = np.empty((K, m), dtype=np.int64)
    o = 0
    if use_eo:
        Jc[:, :, 0:3] = -Jx
        Jc[:, :, 3:6] = Jd
        cols[:, 0:6] = prob.eo_col[ii]
        o = 6
    if len(io_used):
        # IO: d(u,v)/d(f, cx, cy, k1, k2, k3, p1, p2, b1, b2), only the estimated ones
        dk = (r2, r2 * r2, r2 * r2 * r2)
        for q, j in enumerate(io_used):
            du = dv = None
            if j == 0:
                du, dv = xd, yd
            elif j == 1:
                du, dv = np.ones(K), np.zeros(K)
            elif j == 2:
                du, dv = np.zeros(K), np.ones(K)
            elif 3 <= j <= 7:
                if j <= 5:
                    ex, ey = xn * dk[j - 3], yn * dk[j - 3]
                elif j == 6:  # p1
                    ex, ey = 2 * xn * yn, r2 + 2 * yn * yn
                else:  # p2
                    ex, ey = r2 + 2 * xn * xn, 2 * xn * yn
                du, dv = fb * ex + b2 * ey, f * ey
            elif j == 8:
                du, dv = xd, np.zeros(K)
            else:
                du, dv = yd, np.zeros(K)
            Jc[:, 0, o + q] = du * s0
            Jc[:, 1, o + q] = dv * s1
        cols[:, o:o + len(io_used)] = prob.io_col[cc][:, io_used]
        o += len(io_used)
    if use_pt:
        Jc[:, :, o:o + 3] = Jx
        cols[:, o:o + 3] = prob.pt_col[pp]
    Jp = np.where(prob.pt_elim[pp][:, None, None], Jx, 0.0)
    return r, Jc, cols, Jp, c


def _extra_rows(prob: BundleProblem):
    """Non-image observations on the reduced unknowns: returns (r (E,), rows, cols, vals)."""
    r, rows, cols, vals = [], [], [], []
    e = 0

    def add(res, col_list, jac_list):
        nonlocal e
        r.append(res)
        for cl, jv in zip(col_list, jac_list):
            if cl >= 0 and jv != 0.0:
                rows.append(e)
                cols.append(cl)
                vals.append(jv)
        e += 1

    for (n, Xobs, sig) in prob.gnss:
        c = prob.img_cam[n]
        a = prob.lever[c]
        Ra = prob.R[n] @ a
        pred = prob.X0[n] + Ra
        Jd = -prob.R[n] @ skew(a)
        for k in range(3):
            jl = [1.0 if k == j else 0.0 for j in range(3)] + list(Jd[k]) + list(prob.R[n][k])
            cl = list(prob.eo_col[n]) + list(prob.lever_col[c])
            add((pred[k] - Xobs[k]) / sig[k], cl, [v / sig[k] for v in jl])
    for (n, opk_obs, sig) in prob.ins:
        opk = np.array(opk_from_matrix(prob.R[n]))
        d = _wrap(opk - opk_obs)
        J = _opk_jacobian(prob.R[n])  # d opk / d δ
        for k in range(3):
            add(d[k] / sig[k], list(prob.eo_col[n][3:]), list(J[k] / sig[k]))
    for (p, q, dist, sig) in prob.distances:
        v = prob.XYZ[p] - prob.XYZ[q]
        L = float(np.linalg.norm(v))
        if L == 0:
            raise DegenerateGeometryError("a scale-bar distance has coincident end points")
        u = v / L
        add((L - dist) / sig, list(prob.pt_col[p]) + list(prob.pt_col[q]), list(u / sig) + list(-u / sig))
    for (c, j, val, sig) in prob.io_prior:
        add((prob.io[c, j] - val) / sig, [prob.io_col[c, j]], [1.0 / sig])
    # control priors on points carried in the reduced system
    for p in np.where(prob.pt_col[:, 0] >= 0)[0]:
        for a in range(3):
            if prob.ctrl_w[p, a] > 0:
                s = 1.0 / math.sqrt(prob.ctrl_w[p, a])
                add((prob.XYZ[p, a] - prob.ctrl_xyz[p, a]) / s, [prob.pt_col[p, a]], [1.0 / s])
    return (np.array(r, float), np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64),
            np.array(vals, float))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _opk_jacobian(R, h=1e-7):
    """d(ω, φ, κ)/dδ for R·exp([δ]×) by central differences (3×3)."""
    J = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        a = np.array(opk_from_matrix(R @ matrix_from_rotvec(e)))
        b = np.array(opk_from_matrix(R @ matrix_from_rotvec(-e)))
        J[:, k] = _wrap(a - b) / (2 * h)
    return J


def _point_priors(prob: BundleProblem):
    """Control-point priors on eliminated points: whitened residuals (P, 3) and weights (P, 3)."""
    w = np.where(prob.pt_elim[:, None], prob.ctrl_w, 0.0)
    s = np.sqrt(w)
    return (prob.XYZ - prob.ctrl_xyz) * s, w


# ============================================================================ robust weights
def _robust_weights(r, kind, c):
    """IRLS weights per image observation from the normalised residual norm (K,)."""
    if kind == "none":
        return np.ones(len(r)), 0.5 * np.sum(r * r, axis=1)
    t = np.linalg.norm(r, axis=1)
    if kind == "huber":
        w = np.where(t <= c, 1.0, c / np.maximum(t, 1e-300))
        rho = np.where(t <= c, 0.5 * t * t, c * t - 0.5 * c * c)
    elif kind == "cauchy":
        w = 1.0 / (1.0 + (t / c) ** 2)
        rho = 0.5 * c * c * np.log1p((t / c) ** 2)
    else:
        raise ValueError(f"unknown robust loss '{kind}' (none, huber, cauchy)")
    return w, rho


# ============================================================================ normal equations
def _bincount_blocks(idx, vals, n):
    """Sum (K, a, b) blocks into (n, a, b) by index (much faster than np.add.at)."""
    K = len(idx)
    shp = vals.shape[1:]
    w = int(np.prod(shp))
    flat = (idx[:, None] * w + np.arange(w)[None, :]).ravel()
    out = np.bincount(flat, weights=vals.reshape(K, w).ravel(), minlength=n * w)
    return out.reshape((n,) + shp)


#: bytes of W̃ rows gathered at once per side in the Schur complement (the copies stay in the cache)
_PAIR_CHUNK_BYTES = 1 << 19
#: largest dense (3·points × images·slots) matrix of the "syrk" Schur complement [bytes]
_SYRK_MAX_BYTES = 160e6
#: force the Schur strategy ("pairs" or "syrk"; None = by the cost model) — for tests
_SCHUR_MODE = None


class _Layout:
    """Structure of the active image observations, fixed while the active set and the point
    elimination do not change; built once and cached on the problem (``prob._layout``).

    *Working order*: the observations of eliminated and fixed points first, sorted by image and
    point (each image one contiguous row range), then those of points carried in the reduced
    system.  ``ow`` maps the active (original) order to it.  The camera-side columns of an
    observation are its image's *slots* (EO and estimated IO, the same for every observation of
    an image: ``imgcols`` (I, m_img), −1 = fixed), followed, when points are carried in the
    reduced system, by their 3 point columns.  For the Schur complement either the
    off-diagonal observation pairs (two observations of one eliminated point, sorted by image
    pair) or, for dense blocks, the layout of a dense ``W̃`` are precomputed, with the flat
    targets of every block in the reduced matrix.
    """

    def __init__(self, prob: BundleProblem, dense_limit: int):
        act = np.flatnonzero(prob.obs_active)
        ii0, pp0 = prob.obs_img[act], prob.obs_pt[act]
        generic0 = ~prob.pt_elim[pp0] & ~prob.pt_fixed[pp0]
        wo = np.lexsort((pp0, ii0, generic0))
        ow = np.empty_like(wo)
        ow[wo] = np.arange(len(wo))
        self.wo, self.ow = wo, ow
        obs = act[wo]
        self.ii, self.pp = ii0[wo], pp0[wo]
        self.cc = prob.img_cam[self.ii]
        self.K = K = len(obs)
        self.Kng = Kng = int(K - np.count_nonzero(generic0))
        self.uvT = np.ascontiguousarray(prob.obs_uv[obs].T)  # (2, K)
        s = prob.obs_sigma[obs]
        self.unit_sigma = bool(np.all(s == 1.0))
        self.sig = np.ascontiguousarray(s.T)  # (2, K)
        self.isig = 1.0 / self.sig
        self.I = I = len(prob.image_ids)
        self.n = n = prob.n_red
        self.P = P = len(prob.point_ids)
        self.obs_el_pub = np.flatnonzero(prob.pt_elim[pp0])  # active positions (original order)
        self.pidx_pub = pp0
        # ---- camera-side slots, in the order of _image_residuals (unused ones dropped)
        use_eo = bool(np.any(prob.eo_col >= 0))
        io_used = np.flatnonzero(np.any(prob.io_col >= 0, axis=0))
        use_pt = bool(np.any(prob.pt_col >= 0))
        parts, iparts = [], []
        if use_eo:
            parts.append(prob.eo_col[self.ii])
            iparts.append(prob.eo_col)
        if len(io_used):
            parts.append(prob.io_col[self.cc][:, io_used])
            iparts.append(prob.io_col[prob.img_cam][:, io_used])
        nimg = 6 * use_eo + len(io_used)
        if use_pt:
            parts.append(prob.pt_col[self.pp])
        cols_full = np.concatenate(parts, axis=1) if parts else np.zeros((K, 0), dtype=np.int64)
        used = np.any(cols_full >= 0, axis=0)
        kinds = ([("x0", a) for a in range(3)] + [("rot", a) for a in range(3)] if use_eo else []) + \
            [("io", int(j)) for j in io_used]
        self.slots = [kd for kd, u in zip(kinds, used[:nimg]) if u]
        self.m_img = mi = len(self.slots)
        self.pt_used = bool(use_pt and used[nimg:].all() and len(used) > nimg)
        self.cols = np.ascontiguousarray(cols_full[:, used])  # (K, m) working order
        self.m = self.cols.shape[1]
        imgcols = (np.concatenate(iparts, axis=1)[:, used[:nimg]] if iparts else np.zeros((I, 0), dtype=np.int64))
        self.imgcols = np.ascontiguousarray(imgcols, dtype=np.int64)
        iv = self.imgcols >= 0
        self.img_valid = iv
        self.img_fold_src = np.flatnonzero(iv.ravel())
        self.img_fold_dst = self.imgcols.ravel()[self.img_fold_src]
        self.imgcols_pad = np.where(iv, self.imgcols, n)  # index into dx padded with one 0
        # ---- image row ranges (eliminated and fixed points)
        starts = np.searchsorted(self.ii[:Kng], np.arange(I + 1))
        self.img_ranges = [(i, int(starts[i]), int(starts[i + 1])) for i in range(I) if starts[i + 1] > starts[i]]
        # ---- eliminated-point observations
        el = prob.pt_elim[self.pp[:Kng]]
        self.all_el = bool(np.all(el))
        self.el = np.flatnonzero(el)
        pe = self.pp[self.el]
        cnt = np.bincount(pe, minlength=P)
        n_off = int(np.sum(cnt * (cnt - 1) // 2))
        # ---- Schur strategy: observation pairs (sparse blocks) or one dense W̃ (syrk)
        pts_e = np.flatnonzero(cnt > 0)
        Pe = len(pts_e)
        syrk_bytes = 3.0 * Pe * I * mi * 8
        t_pairs = n_off * (3 * mi * 16 / 2.5e9 + 6 * mi * mi / 5e9) + 4e-6 * min(n_off, I * I)
        t_syrk = (I * mi) ** 2 * 3.0 * Pe / 10e9 + (I * mi) ** 2 * 1e-8
        self.dense = n <= dense_limit
        syrk_ok = self.dense and mi > 0 and syrk_bytes <= _SYRK_MAX_BYTES and \
            len(np.unique(pe * I + self.ii[self.el])) == len(pe)  # (an image seeing a point twice: pairs)
        self.mode = "syrk" if (syrk_ok and t_syrk < t_pairs) else "pairs"
        if _SCHUR_MODE is not None:
            self.mode = "syrk" if (_SCHUR_MODE == "syrk" and syrk_ok) else "pairs"
        if self.mode == "syrk":
            loc = -np.ones(P, dtype=np.int64)
            loc[pts_e] = np.arange(Pe)
            # row (of mi entries) of D viewed as (3·Pe·I, mi) for component a of observation k
            self.syrk_rows = (((loc[pe] * 3)[:, None] + np.arange(3)[None, :]) * I
                              + self.ii[self.el][:, None]).ravel()
            self.Dbuf = np.zeros((3 * Pe, I * mi))  # nonzero pattern fixed: stays zero elsewhere
            e = self.imgcols.ravel()
            ev = e >= 0
            tg = e[:, None] * n + e[None, :]
            vv = ev[:, None] & ev[None, :]
            self.syrk_src = np.flatnonzero(vv.ravel())
            self.syrk_tgt = tg.ravel()[self.syrk_src]
            self._diag_targets(n)
            return
        # off-diagonal pairs: positions grouped by point (increasing image), all u < v of a track
        order = self.el[np.argsort(pe, kind="stable")]
        sp_ = self.pp[order]
        bstart = np.flatnonzero(np.concatenate([[True], sp_[1:] != sp_[:-1]])) if len(sp_) else np.zeros(0, int)
        tl = np.diff(np.concatenate([bstart, [len(sp_)]]))
        As, Bs = [], []
        for L in np.unique(tl):
            if L < 2:
                continue
            st = bstart[tl == L]
            iu, ju = np.triu_indices(int(L), 1)
            As.append((st[:, None] + iu[None, :]).ravel())
            Bs.append((st[:, None] + ju[None, :]).ravel())
        A = order[np.concatenate(As)] if As else np.zeros(0, dtype=np.int64)
        B = order[np.concatenate(Bs)] if Bs else np.zeros(0, dtype=np.int64)
        key = self.ii[A] * I + self.ii[B]
        o = np.lexsort((A, key))
        self.A, self.B, key = A[o], B[o], key[o]
        seg = (np.concatenate([[0], np.flatnonzero(np.diff(key)) + 1, [len(key)]]).astype(np.int64)
               if len(key) else np.zeros(1, dtype=np.int64))
        self.seg = seg
        bi, bj = key[seg[:-1]] // I, key[seg[:-1]] % I
        nseg = len(seg) - 1
        chunk_pairs = max(1, _PAIR_CHUNK_BYTES // (24 * max(mi, 1)))
        # image-pair segments padded (with a zero row of W̃, index Kng) to lengths of a 1.25× ladder:
        # one batched product per (ladder length, cache-sized batch of segments)
        lens = np.diff(seg)
        ladder = np.unique(np.ceil(1.25 ** np.arange(120)).astype(np.int64))
        padl = ladder[np.searchsorted(ladder, lens)] if nseg else np.zeros(0, dtype=np.int64)
        self.batches = []
        blen = 0
        for Lp in np.unique(padl):
            qs_all = np.flatnonzero(padl == Lp)
            per = max(1, chunk_pairs // int(Lp))
            for b0 in range(0, len(qs_all), per):
                qs = qs_all[b0:b0 + per]
                pos = seg[qs][:, None] + np.arange(Lp)[None, :]
                ok = np.arange(Lp)[None, :] < lens[qs][:, None]
                pos = np.where(ok, pos, 0)
                ia = np.where(ok, self.A[pos], Kng).ravel()
                ib = np.where(ok, self.B[pos], Kng).ravel()
                self.batches.append((qs, ia, ib, int(Lp)))
                blen = max(blen, len(ia))
        self.batch_len = blen
        self.n_pairs = len(self.A)
        self.n_padded = int(sum(len(b[1]) for b in self.batches))
        self.A = self.B = None  # only the padded batches are used
        # flat targets of the blocks: diagonal (I, mi, mi) then off-diagonal (nseg, mi, mi) twice
        ci, cj = self.imgcols[bi], self.imgcols[bj]
        vd = iv[:, :, None] & iv[:, None, :]
        vo = (ci[:, :, None] >= 0) & (cj[:, None, :] >= 0)
        td = (self.imgcols[:, :, None] * n + self.imgcols[:, None, :])[vd]
        to = (ci[:, :, None] * n + cj[:, None, :])[vo]
        toT = (cj[:, None, :] * n + ci[:, :, None])[vo]
        sd = np.flatnonzero(vd.ravel())
        so = I * mi * mi + np.flatnonzero(vo.ravel())
        self.blk_src = np.concatenate([sd, so, so])
        self.blk_tgt = np.concatenate([td, to, toT])
        self.nseg = nseg
        self._diag_targets(n)
        if not self.dense:  # fixed sparsity pattern of S (CSC; S is symmetric), with its diagonal
            r_, c_ = self.blk_tgt // n, self.blk_tgt % n
            keys = np.concatenate([c_ * n + r_, np.arange(n) * (n + 1)])
            uniq, inv = np.unique(keys, return_inverse=True)
            self.sp_inv = inv.astype(np.int64)
            self.sp_nnz = len(uniq)
            self.sp_indices = (uniq % n).astype(np.int32)
            self.sp_indptr = np.searchsorted(uniq // n, np.arange(n + 1)).astype(np.int32)
            self.sp_diagpos = inv[len(self.blk_tgt):]

    def _diag_targets(self, n):
        d = np.arange(self.m_img)
        c = self.imgcols[:, d]  # diagonal entries of the per-image blocks
        v = c >= 0
        self.udiag_src = (np.arange(self.I)[:, None] * self.m_img * self.m_img + d * (self.m_img + 1))[v]
        self.udiag_dst = c[v]


def _layout(prob: BundleProblem, dense_limit: int) -> _Layout:
    key = (prob.obs_active.tobytes(), prob.pt_elim.tobytes(), prob.pt_fixed.tobytes(), int(dense_limit),
           prob.n_red, len(prob.point_ids), _SCHUR_MODE)
    cache = getattr(prob, "_layout", None)
    if cache is not None and cache[0] == key:
        return cache[1]
    lay = _Layout(prob, dense_limit)
    prob._layout = (key, lay)
    return lay


class _Eval:
    """Intermediate values of one evaluation of the image observations (working order)."""


def _terms(*ts):
    """Left-to-right sum of the terms that are not None (None = an exactly zero term)."""
    out = None
    for t in ts:
        if t is None:
            continue
        out = t if out is None else out + t
    return out


def _mul(*fs):
    """Product (left to right) or None when a factor is None (exactly zero)."""
    out = 1.0
    for f in fs:
        if f is None:
            return None
        out = out * f
    return out


def _eval_residuals(prob: BundleProblem, lay: _Layout) -> _Eval:
    """Whitened image residuals in working order (the model of :func:`_image_residuals`;
    parameters that are exactly zero are skipped, which changes no value).  Arrays are planar
    (one contiguous vector per component): ``c`` (3, K), ``r`` (K, 2) is a view of ``rT`` (2, K)."""
    ev = _Eval()
    ii, pp = lay.ii, lay.pp
    XT, X0T = prob.XYZ.T, prob.X0.T
    DT = np.empty((3, lay.K))
    for a in range(3):
        np.subtract(XT[a][pp], X0T[a][ii], out=DT[a])
    c = np.empty_like(DT)
    R = prob.R
    for i, s, e in lay.img_ranges:  # Rᵀ(X − X0) per image: one small BLAS product each
        np.matmul(R[i].T, DT[:, s:e], out=c[:, s:e])
    if lay.Kng < lay.K:
        g = slice(lay.Kng, None)
        c[:, g] = np.einsum("kji,jk->ik", R[ii[g]], DT[:, g])
    io = prob.io
    nz = np.any(io != 0, axis=0)
    if io.shape[0] == 1:
        par = [io[0, j] if nz[j] else None for j in range(10)]
    else:
        par = [io[lay.cc, j] if nz[j] else None for j in range(10)]
    f, cx, cy, k1, k2, k3, p1, p2, b1, b2 = par
    if f is None:
        f = 0.0
    iz = 1.0 / c[2]
    xn = -c[0] * iz
    yn = c[1] * iz
    r2 = xn * xn + yn * yn
    inner = _terms(k2, _mul(r2, k3))
    mid = _terms(k1, _mul(r2, inner))
    rad = 1.0 + r2 * mid if mid is not None else None
    xd = _terms(xn * rad if rad is not None else xn, _mul(2 * p1, xn, yn) if p1 is not None else None,
                _mul(p2, r2 + 2 * xn * xn) if p2 is not None else None)
    yd = _terms(yn * rad if rad is not None else yn, _mul(p1, r2 + 2 * yn * yn) if p1 is not None else None,
                _mul(2 * p2, xn, yn) if p2 is not None else None)
    fb = f + b1 if b1 is not None else f
    u = _terms(cx, fb * xd, _mul(b2, yd))
    v = _terms(cy, f * yd)
    rT = np.empty((2, lay.K))
    if lay.unit_sigma:
        np.subtract(u, lay.uvT[0], out=rT[0])
        np.subtract(v, lay.uvT[1], out=rT[1])
    else:
        np.divide(u - lay.uvT[0], lay.sig[0], out=rT[0])
        np.divide(v - lay.uvT[1], lay.sig[1], out=rT[1])
    ev.rT, ev.r, ev.c, ev.cz = rT, rT.T, c, c[2]
    ev.iz, ev.xn, ev.yn, ev.r2, ev.rad, ev.xd, ev.yd, ev.fb = iz, xn, yn, r2, rad, xd, yd, fb
    ev.par = par
    ev.f = f
    return ev


def _eval_jacobian(prob: BundleProblem, lay: _Layout, ev: _Eval):
    """Jacobian of the whitened residuals in working order, planar: ``Jt`` (m_img + 1, 2, K) —
    the image slots, the last row left for the residual — and ``Jx`` = d/dX (3, 2, K) (the
    formulas of :func:`_image_residuals`)."""
    K, mi = lay.K, lay.m_img
    f, cx, cy, k1, k2, k3, p1, p2, b1, b2 = ev.par
    f = ev.f
    c, iz, xn, yn, r2, rad, xd, yd, fb = ev.c, ev.iz, ev.xn, ev.yn, ev.r2, ev.rad, ev.xd, ev.yd, ev.fb
    radv = rad if rad is not None else 1.0
    drad = _terms(k1, _mul(r2, _terms(_mul(2, k2), _mul(3, k3, r2))))
    B00 = _terms(radv, _mul(2 * xn * xn, drad), _mul(2, p1, yn), _mul(6, p2, xn))
    B01 = _terms(_mul(2 * xn * yn, drad), _mul(2, p1, xn), _mul(2, p2, yn))
    B11 = _terms(radv, _mul(2 * yn * yn, drad), _mul(6, p1, yn), _mul(2, p2, xn))
    AB00 = _terms(fb * B00, _mul(b2, B01))
    AB01 = _terms(_mul(fb, B01), _mul(b2, B11))
    AB10 = _mul(f, B01)
    AB11 = f * B11
    if lay.unit_sigma:
        s0 = s1 = None
    else:
        s0, s1 = lay.isig[0], lay.isig[1]
    iz2 = iz * iz
    M = np.empty((3, 2, K))  # M[j, t] = d(u, v)_t / dc_j (photo frame), whitened

    def put(t, j, val):
        M[j, t] = 0.0 if val is None else val

    def sc(x, s):
        return x if (s is None or x is None) else x * s

    put(0, 0, sc(-AB00 * iz, s0))
    put(0, 1, sc(_mul(AB01, iz), s0))
    put(0, 2, sc(_terms(AB00 * c[0], None if AB01 is None else -(AB01 * c[1])) * iz2, s0))
    put(1, 0, sc(None if AB10 is None else -AB10 * iz, s1))
    put(1, 1, sc(AB11 * iz, s1))
    put(1, 2, sc(_terms(None if AB10 is None else AB10 * c[0], -(AB11 * c[1])) * iz2, s1))
    # d/dX = M Rᵀ (Jx[a, t] = Σ_j R[a, j] M[j, t]), one BLAS product per image
    Jx = np.empty((3, 2, K))
    R = prob.R
    for i, s, e in lay.img_ranges:
        for t in range(2):
            np.matmul(R[i], M[:, t, s:e], out=Jx[:, t, s:e])
    if lay.Kng < K:
        g = slice(lay.Kng, None)
        Jx[:, :, g] = np.einsum("kaj,jtk->atk", R[lay.ii[g]], M[:, :, g])
    Jt = np.empty((mi + 1, 2, K))
    M0, M1, M2 = M[0], M[1], M[2]
    dk = None
    for q, (kind, a) in enumerate(lay.slots):
        if kind == "x0":
            np.negative(Jx[a], out=Jt[q])
        elif kind == "rot":
            if a == 0:
                np.subtract(M1 * c[2], M2 * c[1], out=Jt[q])
            elif a == 1:
                np.subtract(M2 * c[0], M0 * c[2], out=Jt[q])
            else:
                np.subtract(M0 * c[1], M1 * c[0], out=Jt[q])
        else:
            j = a
            if j == 0:
                du, dv = xd, yd
            elif j == 1:
                du, dv = 1.0, 0.0
            elif j == 2:
                du, dv = 0.0, 1.0
            else:
                if j <= 7:
                    if j <= 5:
                        if dk is None:
                            dk = (r2, r2 * r2, r2 * r2 * r2)
                        ex, ey = xn * dk[j - 3], yn * dk[j - 3]
                    elif j == 6:
                        ex, ey = 2 * xn * yn, r2 + 2 * yn * yn
                    else:
                        ex, ey = r2 + 2 * xn * xn, 2 * xn * yn
                    du, dv = _terms(fb * ex, _mul(b2, ey)), f * ey
                elif j == 8:
                    du, dv = xd, 0.0
                else:
                    du, dv = yd, 0.0
            Jt[q, 0] = du if s0 is None else du * s0
            Jt[q, 1] = dv if s1 is None else dv * s1
    return Jt, Jx


def _chol3_inv6(V6):
    """Inverse Cholesky factors of symmetric 3×3 matrices given planar by their 6 entries
    (v00, v01, v02, v11, v12, v22) (6, P): L⁻¹ entries (l00, l10, l11, l20, l21, l22) (6, P)
    and ok (P,), False where V is not (numerically) positive definite relative to its scale."""
    v00, v01, v02, v11, v12, v22 = V6
    tiny = 1e-13 * np.maximum(v00 + v11 + v22, 1e-300)
    out = np.zeros_like(V6)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.sqrt(v00)
        b = v01 / a
        d = v02 / a
        c2 = v11 - b * b
        c = np.sqrt(c2)
        e = (v12 - d * b) / c
        f2 = v22 - d * d - e * e
        f = np.sqrt(f2)
        ok = (v00 > tiny) & (c2 > tiny) & (f2 > tiny)
        out[0] = 1.0 / a
        out[1] = -b / (a * c)
        out[2] = 1.0 / c
        out[3] = (b * e - c * d) / (a * c * f)
        out[4] = -e / (c * f)
        out[5] = 1.0 / f
    out[:, ~ok] = 0.0
    return out, ok


def _L6_full(L6):
    """(P, 3, 3) lower-triangular matrices from their planar entries (6, P)."""
    L = np.zeros((L6.shape[1], 3, 3))
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = L6[0], L6[1], L6[2]
    L[:, 2, 0], L[:, 2, 1], L[:, 2, 2] = L6[3], L6[4], L6[5]
    return L


def _L6_apply(L6, x):
    """L⁻¹ x per point (planar: L6 (6, P), x (3, P))."""
    y = np.empty_like(x)
    y[0] = L6[0] * x[0]
    y[1] = L6[1] * x[0] + L6[2] * x[1]
    y[2] = L6[3] * x[0] + L6[4] * x[1] + L6[5] * x[2]
    return y


def _L6_apply_T(L6, y):
    """L⁻ᵀ y per point (planar)."""
    x = np.empty_like(y)
    x[0] = L6[0] * y[0] + L6[1] * y[1] + L6[3] * y[2]
    x[1] = L6[2] * y[1] + L6[4] * y[2]
    x[2] = L6[5] * y[2]
    return x


class _Normals:
    """Reduced (Schur) normal equations of one linearisation (seed 720-731).

    ``N11 = Acᵀ Ac`` (camera-side unknowns: image observations, one BLAS product per image, and
    the extra observation rows), ``N22 = blockdiag(V_p)``, ``V_p = L_p L_pᵀ`` (Cholesky).  With
    the scaled coupling ``W̃ = N12 · blockdiag(L_p⁻ᵀ)`` the reduced matrix is
    ``S = N11 − W̃ W̃ᵀ``; its blocks per image pair are BLAS products over the common points
    (index arrays precomputed once, :class:`_Layout`), or, when most points are seen in most
    images, one symmetric rank-k product of a dense ``W̃``.  Per-observation arrays are planar
    (one contiguous vector per component) in the layout's working order; the attributes
    ``r, Jc, cols, Jp, Jcw, Jpw, w, pidx, obs_el`` give them as (K, …) arrays in the order of
    the active observations.
    """

    def __init__(self, prob: BundleProblem, robust: str, robust_scale: float, dense_limit: int, _ev=None):
        import scipy.sparse as sp

        self.prob = prob
        lay = _layout(prob, dense_limit)
        self.lay = lay
        ev = _eval_residuals(prob, lay) if _ev is None else _ev
        Jt, Jx = _eval_jacobian(prob, lay, ev)
        r = ev.r
        self.behind = int(np.sum(ev.cz >= 0))
        wr, rho = _robust_weights(r, robust, robust_scale)
        self._r, self._w = r, wr
        self._robust = robust != "none"
        K, Kng, mi, n, P = lay.K, lay.Kng, lay.m_img, lay.n, lay.P
        if self._robust:
            sw = np.sqrt(wr)
            self._Jt_unw = Jt[:mi].copy()
            Jt[:mi] *= sw
            Jt[mi] = ev.rT * sw
        else:
            sw = None
            Jt[mi] = ev.rT
        rw = Jt[mi]  # (2, K)
        self._Jt, self._Jx, self._sw = Jt, Jx, sw
        self.cost_img = float(np.sum(rho))
        er, erows, ecols, evals = _extra_rows(prob)
        self.extra = (er, erows, ecols, evals)
        self.cost_extra = 0.5 * float(np.sum(er ** 2))
        pr, pw = _point_priors(prob)
        self.cost_prior = 0.5 * float(np.sum(pr ** 2))
        self.cost = self.cost_img + self.cost_extra + self.cost_prior
        self.n, self.P, self.K = n, P, K
        self.dense = lay.dense
        # ---- N22 blocks and n2 (points): observations of eliminated points (fixed ones: zero)
        fac = None
        if not lay.all_el:
            fac = prob.pt_elim[lay.pp[:Kng]].astype(float)
        if sw is not None:
            fac = sw[:Kng] if fac is None else fac * sw[:Kng]
        J = Jx[:, :, :Kng] if fac is None else Jx[:, :, :Kng] * fac
        self._Jpw = J  # (3, 2, Kng)
        pk = lay.pp[:Kng]
        rk = rw[:, :Kng]
        V6 = np.empty((6, P))
        for q, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            V6[q] = np.bincount(pk, weights=J[a, 0] * J[b, 0] + J[a, 1] * J[b, 1], minlength=P)
        gT = np.empty((3, P))
        for a in range(3):
            gT[a] = np.bincount(pk, weights=J[a, 0] * rk[0] + J[a, 1] * rk[1], minlength=P)
        V6[0] += pw[:, 0]
        V6[3] += pw[:, 1]
        V6[5] += pw[:, 2]
        gT += (pr * np.sqrt(pw)).T
        self._V6, self._gT = V6, gT
        self.gp = gT.T
        # ---- N11 and n1: per image (Jaᵢ Jaᵢᵀ over its rows gives the block and the gradient)
        Ub = np.zeros((lay.I, mi, mi))
        gi = np.zeros((lay.I, mi))
        for i, s, e in lay.img_ranges:
            G0, G1 = Jt[:, 0, s:e], Jt[:, 1, s:e]
            Bq = G0 @ G0.T
            Bq += G1 @ G1.T
            Ub[i] = Bq[:mi, :mi]
            gi[i] = Bq[:mi, mi]
        self._Ub = Ub
        gc = np.bincount(lay.img_fold_dst, weights=gi.reshape(-1)[lay.img_fold_src], minlength=n) if n \
            else np.zeros(0)
        Udiag = np.bincount(lay.udiag_dst, weights=Ub.reshape(-1)[lay.udiag_src], minlength=n) if n \
            else np.zeros(0)
        # observations of points in the reduced system and the extra rows: per-observation products
        rows_u, cols_u, vals_u = [], [], []
        if n and Kng < K:
            g = slice(Kng, None)
            Jg = self._jc_work(True, g)
            cg = lay.cols[g]
            rwg = rw[:, g].T
            bl = Jg[:, 0, :, None] * Jg[:, 0, None, :] + Jg[:, 1, :, None] * Jg[:, 1, None, :]
            rr = np.broadcast_to(cg[:, :, None], bl.shape)
            cc = np.broadcast_to(cg[:, None, :], bl.shape)
            vb = (rr >= 0) & (cc >= 0)
            rows_u.append(rr[vb]); cols_u.append(cc[vb]); vals_u.append(bl[vb])
            t = Jg[:, 0, :] * rwg[:, 0, None] + Jg[:, 1, :] * rwg[:, 1, None]
            v = cg >= 0
            gc = gc + np.bincount(cg[v], weights=t[v], minlength=n)
        if n and len(er):
            Ae = sp.csr_matrix((evals, (erows, ecols)), shape=(len(er), n))
            gc = gc + Ae.T @ er
            Ue = (Ae.T @ Ae).tocoo()
            rows_u.append(Ue.row); cols_u.append(Ue.col); vals_u.append(Ue.data)
        self._Urest = None
        if rows_u:
            ru, cu, vu = np.concatenate(rows_u), np.concatenate(cols_u), np.concatenate(vals_u)
            Udiag = Udiag + np.bincount(ru[ru == cu], weights=vu[ru == cu], minlength=n)
            if self.dense:
                self._Urest = np.bincount(ru * n + cu, weights=vu, minlength=n * n).reshape(n, n)
            else:
                self._Urest = sp.coo_matrix((vu, (ru, cu)), shape=(n, n)).tocsc()
        self.gc, self.Udiag = gc, Udiag
        self._Jc_om = None
        self._sys = None
        self._Dp = np.zeros((P, 3))

    # ---------------------------------------------------------------- original-order views
    @functools.cached_property
    def r(self):
        return self._r[self.lay.ow]

    @functools.cached_property
    def w(self):
        return self._w[self.lay.ow]

    @property
    def pidx(self):
        return self.lay.pidx_pub

    @property
    def obs_el(self):
        return self.lay.obs_el_pub

    @functools.cached_property
    def cols(self):
        return self.lay.cols[self.lay.ow]

    def _jc_work(self, weighted, sel=slice(None)):
        """(k, 2, m) camera-side Jacobian of the observations ``sel`` (working order)."""
        lay = self.lay
        mi = lay.m_img
        base = self._Jt[:mi, :, sel] if (weighted or not self._robust) else self._Jt_unw[:, :, sel]
        out = base.transpose(2, 1, 0)
        if lay.pt_used:
            Jxp = self._Jx[:, :, sel]
            if weighted and self._sw is not None:
                Jxp = Jxp * self._sw[sel]
            out = np.concatenate([out, Jxp.transpose(2, 1, 0)], axis=2)
        return np.ascontiguousarray(out)

    def _jp_work(self, weighted):
        lay = self.lay
        Jp = np.zeros((lay.K, 2, 3))
        el = self.prob.pt_elim[lay.pp]
        Jp[el] = self._Jx.transpose(2, 1, 0)[el]
        if weighted and self._sw is not None:
            Jp *= self._sw[:, None, None]
        return Jp

    @functools.cached_property
    def Jc(self):
        return self._jc_work(False)[self.lay.ow]

    @functools.cached_property
    def Jcw(self):
        return self._jc_work(True)[self.lay.ow]

    @functools.cached_property
    def Jp(self):
        return self._jp_work(False)[self.lay.ow]

    @functools.cached_property
    def Jpw(self):
        return self._jp_work(True)[self.lay.ow]

    @functools.cached_property
    def V(self):
        V6 = self._V6
        V = np.empty((self.P, 3, 3))
        V[:, 0, 0], V[:, 0, 1], V[:, 0, 2] = V6[0], V6[1], V6[2]
        V[:, 1, 0], V[:, 1, 1], V[:, 1, 2] = V6[1], V6[3], V6[4]
        V[:, 2, 0], V[:, 2, 1], V[:, 2, 2] = V6[2], V6[4], V6[5]
        return V

    @property
    def Udense(self):
        n = self.n
        lay = self.lay
        e = lay.imgcols
        v = lay.img_valid
        vv = v[:, :, None] & v[:, None, :]
        tg = (e[:, :, None] * n + e[:, None, :])[vv]
        Ud = np.bincount(tg, weights=self._Ub[vv], minlength=n * n).reshape(n, n)
        if self._Urest is not None:
            Ud = Ud + (self._Urest if self.dense else self._Urest.toarray())
        return Ud

    @property
    def U(self):
        import scipy.sparse as sp

        return None if self.dense else sp.csr_matrix(self.Udense)

    # ---------------------------------------------------------------- damped reduced system
    def _system(self, lam: float):
        """(S, rhs, L⁻¹ entries (6, P), W̃ᵀ per observation (Kng, 3, m_img) or None, V⁻¹n2 (3, P)),
        cached for the last λ."""
        if self._sys is not None and self._sys[0] == lam:
            return self._sys[1]
        prob, lay = self.prob, self.lay
        n, P, Kng, mi = self.n, self.P, lay.Kng, lay.m_img
        elim = prob.pt_elim
        V6 = self._V6
        self._Dp = np.zeros((P, 3))
        if lam > 0:
            V6 = V6.copy()
            Dp = np.maximum(V6[[0, 3, 5]], 1e-6)  # absolute floor, as Ceres' min_lm_diagonal
            V6[[0, 3, 5]] += lam * Dp
            self._Dp = Dp.T
        L6 = np.zeros((6, P))
        if np.any(elim):
            all_pe = bool(np.all(elim))
            Li, ok = _chol3_inv6(V6 if all_pe else V6[:, elim])
            if not np.all(ok):
                ids = [prob.point_ids[p] for p in np.where(elim)[0][~ok]]
                err = ParallelRaysError(f"object point(s) {ids[:5]}{' …' if len(ids) > 5 else ''} are not "
                                        "determined (seen in < 2 images or with (nearly) parallel rays)")
                err.point_ids = ids  # all of them, for callers that can drop tie points and retry
                raise err
            if all_pe:
                L6 = Li
            else:
                L6[:, elim] = Li
        y = _L6_apply_T(L6, _L6_apply(L6, self._gT))  # V⁻¹ n2  (3, P)
        WT = None
        if n:
            pk = lay.pp[:Kng]
            l00, l10, l11, l20, l21, l22 = (L6[q][pk] for q in range(6))
            J = self._Jpw
            JpL = np.empty((3, 2, Kng))  # (Jp L⁻ᵀ)ᵀ per observation
            np.multiply(J[0], l00, out=JpL[0])
            np.multiply(J[0], l10, out=JpL[1])
            JpL[1] += J[1] * l11
            np.multiply(J[0], l20, out=JpL[2])
            JpL[2] += J[1] * l21
            JpL[2] += J[2] * l22
            Jt = self._Jt
            # W̃ᵀ = (Jp L⁻ᵀ)ᵀ Jc per observation, observation-major (Kng, 3, mi), C-contiguous
            if self._Jc_om is None:
                self._Jc_om = np.ascontiguousarray(Jt[:mi, :, :Kng].transpose(2, 1, 0))  # (Kng, 2, mi)
            WTz = np.empty((Kng + 1, 3, mi))  # one zero row more: the padding of batched pair products
            WTz[Kng] = 0.0
            WT = np.matmul(np.ascontiguousarray(JpL.transpose(2, 0, 1)), self._Jc_om, out=WTz[:Kng])
            self._WTz = WTz
            # rhs = n1 − W̃ L⁻¹ n2 = n1 − Jcᵀ Jp V⁻¹ n2 (matrix-vector products per image)
            yk0, yk1, yk2 = y[0][pk], y[1][pk], y[2][pk]
            z = J[0] * yk0
            z += J[1] * yk1
            z += J[2] * yk2
            ti = np.zeros((lay.I, mi))
            for i, s, e in lay.img_ranges:
                ti[i] = Jt[:mi, 0, s:e] @ z[0, s:e] + Jt[:mi, 1, s:e] @ z[1, s:e]
            rhs = self.gc - np.bincount(lay.img_fold_dst, weights=ti.reshape(-1)[lay.img_fold_src], minlength=n)
            S = self._schur(WT, lam)
        else:
            S, rhs = np.zeros((0, 0)), np.zeros(0)
        out = (S, rhs, L6, WT, y)
        self._sys = (lam, out)
        return out

    def _schur(self, WT, lam):
        """S = N11 − W̃W̃ᵀ + damping, from per-image-pair BLAS blocks (or one dense syrk)."""
        import scipy.sparse as sp

        lay, n, mi = self.lay, self.n, self.lay.m_img
        damp = lam * np.maximum(self.Udiag, 1e-12) if lam > 0 else None
        if lay.mode == "syrk":
            D = lay.Dbuf
            D.reshape(-1, mi)[lay.syrk_rows] = (WT[lay.el] if not lay.all_el else WT).reshape(-1, mi)
            E = np.dot(D.T, D)  # symmetric rank-k update (BLAS syrk)
            np.negative(E, out=E)
            E4 = E.reshape(lay.I, mi, lay.I, mi)
            ar = np.arange(lay.I)
            E4[ar, :, ar, :] += self._Ub
            S = np.bincount(lay.syrk_tgt, weights=E.reshape(-1)[lay.syrk_src], minlength=n * n).reshape(n, n)
        else:
            WT2 = WT.reshape(len(WT), 3 * mi)
            Dg = np.empty((lay.I, mi, mi))
            Dg[:] = self._Ub
            for i, s, e in lay.img_ranges:
                g = WT2[s:e].reshape(-1, mi)
                Dg[i] -= g.T @ g
            off = np.empty((lay.nseg, mi, mi))
            if lay.nseg:  # Σ over the common points of W̃_i W̃_jᵀ: batched products of gathered rows
                if getattr(lay, "bbufA", None) is None:  # kept: no fresh pages per iteration
                    lay.bbufA = np.empty((lay.batch_len, 3 * mi))
                    lay.bbufB = np.empty((lay.batch_len, 3 * mi))
                WZ = self._WTz.reshape(-1, 3 * mi)
                for qs, ia, ib, Lp in lay.batches:
                    nb = len(qs)
                    GA = np.take(WZ, ia, axis=0, out=lay.bbufA[:len(ia)], mode="clip").reshape(nb, 3 * Lp, mi)
                    GB = np.take(WZ, ib, axis=0, out=lay.bbufB[:len(ib)], mode="clip").reshape(nb, 3 * Lp, mi)
                    off[qs] = np.matmul(GA.transpose(0, 2, 1), GB)
                np.negative(off, out=off)
            vals = np.concatenate([Dg.reshape(-1), off.reshape(-1)])[lay.blk_src]
            if not self.dense:
                data = np.bincount(lay.sp_inv, weights=np.concatenate([vals, damp if damp is not None else np.zeros(n)]),
                                   minlength=lay.sp_nnz)
                S = sp.csc_matrix((data, lay.sp_indices, lay.sp_indptr), shape=(n, n))
                if self._Urest is not None:
                    S = (S + self._Urest).tocsc()
                return S
            S = np.bincount(lay.blk_tgt, weights=vals, minlength=n * n).reshape(n, n)
        if self._Urest is not None:
            S += self._Urest
        if damp is not None:
            S[np.diag_indices(n)] += damp
        return S

    def reduced(self, lam: float):
        """Reduced system for damping λ: ``(S, rhs, V⁻¹ (P,3,3), L⁻¹ (P,3,3), W̃ (K', m, 3))``.

        Marquardt damping of the full normal matrix (``+ λ·diag``, floored) — the point
        blocks are damped before elimination, so the reduced system is exactly the damped one.
        ``W̃`` is given for the observations ``obs_el`` (active order).
        """
        S, rhs, L6, WT, _ = self._system(lam)
        Linv = _L6_full(L6)
        Vinv = np.einsum("pji,pjk->pik", Linv, Linv)  # L⁻ᵀ L⁻¹
        Wk = None
        if self.n:
            lay = self.lay
            pos = lay.ow[lay.obs_el_pub]  # working positions (all < Kng)
            Wk = np.zeros((len(pos), lay.m, 3))
            Wk[:, :lay.m_img, :] = WT[pos].transpose(0, 2, 1)
            if lay.pt_used:
                Li = Linv[lay.pp[pos]]
                Jp_ = self._Jpw[:, :, pos].transpose(2, 1, 0)
                JpL = np.einsum("kab,kcb->kac", Jp_, Li)
                Jxw = self._Jx[:, :, pos].transpose(2, 1, 0) * (self._sw[pos, None, None] if self._sw is not None else 1.0)
                Wk[:, lay.m_img:, :] = np.einsum("kai,kab->kib", Jxw, JpL)
        return S, rhs, Vinv, Linv, Wk

    @property
    def S(self):
        return self._system(0.0)[0]

    @property
    def Vinv(self):
        return self.reduced(0.0)[2]

    def predicted_decrease_lm(self, dx, dy, lam) -> float:
        """Model decrease of the damped step from the LM identity (h solves (N + λD) h = −g):
        ½‖r‖² − ½‖r + J h‖² = ½ (−gᵀh + λ hᵀ D h)."""
        elim = self.prob.pt_elim
        gh = float(self.gc @ dx) + float(np.sum(self.gp[elim] * dy[elim]))
        if lam > 0:
            self._system(lam)  # sets the damping diagonals used
            Dc = lam * np.maximum(self.Udiag, 1e-12) if self.n else np.zeros(0)
            hDh = float(np.sum(Dc * dx * dx)) + lam * float(np.sum(self._Dp[elim] * dy[elim] ** 2))
        else:
            hDh = 0.0
        return 0.5 * (-gh + hDh)

    def predicted_decrease(self, dx, dy) -> float:
        """Decrease of the (IRLS-weighted) linear model: ½‖r‖² − ½‖r + J·(dx, dy)‖²."""
        sw = np.sqrt(self.w)[:, None]
        rw = self.r * sw
        c = self.cols
        dxk = np.where(c >= 0, dx[np.where(c >= 0, c, 0)], 0.0) if len(dx) else np.zeros(c.shape)
        lin = rw + (np.einsum("kaj,kj->ka", self.Jc, dxk) + np.einsum("kaj,kj->ka", self.Jp, dy[self.pidx])) * sw
        er, erows, ecols, evals = self.extra
        le = er.copy()
        if len(er):
            np.add.at(le, erows, evals * dx[ecols])
        pr, pw = _point_priors(self.prob)
        lp = pr + dy * np.sqrt(pw)
        before = np.sum(rw ** 2) + np.sum(er ** 2) + np.sum(pr ** 2)
        after = np.sum(lin ** 2) + np.sum(le ** 2) + np.sum(lp ** 2)
        return 0.5 * float(before - after)

    def solve(self, lam: float, constraints=None):
        """Damped step (dx (n_red,), dy (P, 3)) of the linearised problem."""
        prob, lay = self.prob, self.lay
        n = prob.n_red
        elim = prob.pt_elim
        S, rhs, L6, _, y = self._system(lam)
        if n:
            if self.dense:
                if constraints is not None:
                    G = constraints
                    k = G.shape[1]
                    Ab = np.zeros((n + k, n + k))
                    Ab[:n, :n] = S
                    Ab[:n, n:] = G
                    Ab[n:, :n] = G.T
                    dx = np.linalg.solve(Ab, np.concatenate([-rhs, np.zeros(k)]))[:n]
                else:
                    import scipy.linalg as sl

                    try:
                        cf = sl.cho_factor(S, lower=True, check_finite=False)
                        dx = -sl.cho_solve(cf, rhs, check_finite=False)
                    except np.linalg.LinAlgError:
                        dx = -np.linalg.lstsq(S, rhs, rcond=None)[0]
            else:
                import scipy.sparse as sp
                import scipy.sparse.linalg as spl

                if constraints is not None:
                    G = sp.csc_matrix(constraints)
                    k = G.shape[1]
                    Ab = sp.bmat([[S, G], [G.T, None]], format="csc")
                    dx = spl.spsolve(Ab, np.concatenate([-rhs, np.zeros(k)]))[:n]
                else:
                    dx = spl.spsolve(S, -rhs)
        else:
            dx = np.zeros(0)
        # back-substitution for the eliminated points: dy = −V⁻¹ (n2 + N12ᵀ dx)
        P, Kng, mi = self.P, lay.Kng, lay.m_img
        dy = np.zeros((P, 3))
        if np.any(elim):
            u = self._gT
            if n and Kng:
                dxe = np.concatenate([dx, [0.0]])[lay.imgcols_pad]  # (I, mi)
                Jt = self._Jt
                jd = np.empty((2, Kng))  # Jc·dx, matrix-vector products per image
                for i, s, e in lay.img_ranges:
                    for t in range(2):
                        np.matmul(dxe[i], Jt[:mi, t, s:e], out=jd[t, s:e])
                J = self._Jpw
                pk = lay.pp[:Kng]
                u = u + np.stack([np.bincount(pk, weights=J[a, 0] * jd[0] + J[a, 1] * jd[1], minlength=P)
                                  for a in range(3)])
            v = -_L6_apply_T(L6, _L6_apply(L6, u))
            dy[elim] = v.T[elim]
        return dx, dy


def _chol_solve(L, b):
    import scipy.linalg as sl

    y = sl.solve_triangular(L, b, lower=True, check_finite=False)
    return sl.solve_triangular(L.T, y, lower=False, check_finite=False)


# ============================================================================ state updates
def _rotvec_matrices(v):
    """Rodrigues' formula for many rotation vectors (n, 3) → (n, 3, 3) (as matrix_from_rotvec)."""
    th = np.sqrt(np.sum(v * v, axis=1))
    K = np.zeros((len(v), 3, 3))
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 0] = -z, y, z
    K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -x, -y, x
    small = th < 1e-8  # second-order series, exact to float precision
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ts) / ts)
    b = np.where(small, 0.5, (1 - np.cos(ts)) / ts ** 2)
    return np.eye(3) + a[:, None, None] * K + np.matmul(b[:, None, None] * K, K)


def _apply(prob: BundleProblem, dx, dy):
    """Apply a step to a copy of the state; returns the old state for rollback."""
    old = (prob.X0.copy(), prob.R.copy(), prob.io.copy(), prob.XYZ.copy(), prob.lever.copy())
    cols = prob.eo_col
    if len(dx) and len(cols):
        d = np.where(cols >= 0, dx[np.where(cols >= 0, cols, 0)], 0.0)
        prob.X0 += d[:, :3]
        rot = np.any(d[:, 3:] != 0, axis=1)
        if np.any(rot):
            prob.R[rot] = np.matmul(prob.R[rot], _rotvec_matrices(d[rot, 3:]))
    m = prob.io_col >= 0
    prob.io[m] += dx[prob.io_col[m]]
    m = prob.lever_col >= 0
    prob.lever[m] += dx[prob.lever_col[m]]
    m = prob.pt_col >= 0
    prob.XYZ[m] += dx[prob.pt_col[m]]
    prob.XYZ[prob.pt_elim] += dy[prob.pt_elim]
    return old


def _restore(prob, old):
    prob.X0, prob.R, prob.io, prob.XYZ, prob.lever = old


# ============================================================================ solver
@dataclass
class _SolveInfo:
    iterations: int
    converged: bool
    reason: str
    initial_cost: float
    final_cost: float
    seconds: float


def _cost(prob: BundleProblem, options: BundleOptions, _return_eval: bool = False):
    """Objective (½ Σ ρ) at the current state, without Jacobians; inf if a point is behind.
    With ``_return_eval`` also the residual evaluation (reused by the next linearisation)."""
    ev = _eval_residuals(prob, _layout(prob, options.dense_limit))
    r = ev.r
    if np.any(ev.cz >= 0) or not np.all(np.isfinite(r)):
        cost = np.inf
    else:
        _, rho = _robust_weights(r, options.robust, options.robust_scale)
        er = _extra_rows(prob)[0]
        pr, _ = _point_priors(prob)
        cost = float(np.sum(rho)) + 0.5 * float(np.sum(er ** 2)) + 0.5 * float(np.sum(pr ** 2))  # as _Normals.cost
    return (cost, ev) if _return_eval else cost


class _LazyNormals:
    """The linearisation at the final state, built on first attribute access (the LM loop does
    not need it after its last step; :func:`bundle_adjust`'s statistics do)."""

    def __init__(self, prob, options, ev, cost):
        self.__dict__.update(_args=(prob, options, ev), _N=None, cost=cost)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        if self._N is None:
            prob, options, ev = self._args
            self.__dict__["_N"] = _Normals(prob, options.robust, options.robust_scale, options.dense_limit, _ev=ev)
            self.__dict__["_args"] = None
        return getattr(self._N, name)


def solve(prob: BundleProblem, options: BundleOptions) -> tuple[_SolveInfo, _Normals]:
    """Levenberg-Marquardt on the bundle problem (state updated in place)."""
    t0 = time.perf_counter()
    N = _Normals(prob, options.robust, options.robust_scale, options.dense_limit)
    if N.behind:
        raise DegenerateGeometryError(f"{N.behind} image observation(s) have their point behind the camera "
                                      "(wrong initial values?)")
    initial = N.cost
    lam = 1e-4
    nu = 2.0
    converged, reason = False, "maximum iterations reached"
    it = 0
    G = prob.constraints
    for it in range(1, options.max_iterations + 1):
        if options.progress is not None:
            if options.progress(min(it / options.max_iterations, 1.0), f"iteration {it}, cost {N.cost:.6g}") is False:
                raise Cancelled("bundle adjustment cancelled")
        dx, dy = N.solve(lam, G)
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(dy))):
            raise DatumError("the normal matrix is singular: the datum is insufficient or the "
                             "geometry is degenerate")
        pred = N.predicted_decrease_lm(dx, dy, lam)
        old = _apply(prob, dx, dy)
        c_new, ev = _cost(prob, options, _return_eval=True)
        if c_new <= N.cost and pred > 0:
            rel = (N.cost - c_new) / max(N.cost, 1e-300)
            rho = (N.cost - c_new) / pred  # gain ratio (Nielsen's update of the damping)
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
            nu = 2.0
            step_small = np.max(np.abs(dx), initial=0.0) < options.tol * 1e3 and \
                np.max(np.abs(dy), initial=0.0) < options.tol * 1e3 * max(1.0, float(np.max(np.abs(prob.XYZ), initial=1.0)))
            if rel < options.tol or step_small or it == options.max_iterations:
                N = _LazyNormals(prob, options, ev, c_new)  # the loop ends here
            else:
                N = _Normals(prob, options.robust, options.robust_scale, options.dense_limit, _ev=ev)
            if rel < options.tol or step_small:
                converged, reason = True, ("relative cost change below tolerance" if rel < options.tol
                                           else "step below tolerance")
                break
        else:
            _restore(prob, old)
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                converged, reason = True, "no further decrease possible (damping limit)"
                break
    return _SolveInfo(it, converged, reason, initial, N.cost, time.perf_counter() - t0), N


# ============================================================================ results
@dataclass
class BundleResult:
    """Result of :func:`bundle_adjust` (angles in radians; ``to_dict`` gives degrees)."""

    sigma0: float | None
    redundancy: int
    n_observations: int
    n_unknowns: int
    iterations: int
    converged: bool
    reason: str
    initial_cost: float
    final_cost: float
    seconds: float
    datum: str
    images: dict
    cameras: dict
    points: dict
    control: list
    check: list
    control_rmse: list | None
    check_rmse: list | None
    image_rms: dict
    residuals: list
    blunders: list
    removed: list
    io_correlation: dict
    warnings: list
    lever_arm: dict

    def to_dict(self) -> dict:
        """JSON-ready dict; ``control`` and ``check`` hold ``residuals`` and ``rmse`` [X, Y, Z]."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["control"] = {"residuals": d.pop("control"), "rmse": d.pop("control_rmse")}
        d["check"] = {"residuals": d.pop("check"), "rmse": d.pop("check_rmse")}
        return d


def _reduced_covariance(N: _Normals, prob: BundleProblem):
    """Q11 = (reduced normal matrix)⁻¹ in the chosen datum (dense)."""
    n = prob.n_red
    S = N.S if N.dense else N.S.toarray()
    G = prob.constraints
    if G is not None:
        k = G.shape[1]
        A = np.zeros((n + k, n + k))
        A[:n, :n] = S
        A[:n, n:] = G
        A[n:, :n] = G.T
        return np.linalg.inv(A)[:n, :n]
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    Ss = S / np.outer(d, d)
    ev = np.linalg.eigvalsh(Ss)
    if ev[0] < 1e-12 * ev[-1]:
        raise DatumError(f"the reduced normal matrix is numerically singular (condition {ev[-1] / max(ev[0], 1e-300):.2e}): "
                         "the datum is missing or the self-calibration parameters are not determinable "
                         "(too few or badly distributed points)")
    return np.linalg.inv(Ss) / np.outer(d, d)


def _obs_point_blocks(N: _Normals, Q, chunk_points: int = 20000):
    """Per eliminated observation k: ``M_k = (Q W̃)[cols_k, point columns]`` (K', m, 3).

    Computed by chunks of points so that the dense ``Q W̃`` never exists whole.
    """
    import scipy.sparse as sp

    _, _, _, _, Wk = N.reduced(0.0)
    oe = N.obs_el
    cols = N.cols[oe]
    pk = N.pidx[oe]
    m = cols.shape[1]
    out = np.zeros((len(oe), m, 3))
    if Wk is None or len(oe) == 0:
        return out
    valid = np.broadcast_to((cols >= 0)[:, :, None], Wk.shape)
    rr = np.broadcast_to(cols[:, :, None], Wk.shape)
    cc = np.broadcast_to((3 * pk)[:, None, None] + np.arange(3)[None, None, :], Wk.shape)
    Wc = sp.csc_matrix((Wk[valid], (rr[valid], cc[valid])), shape=(N.n, 3 * N.P))
    order = np.argsort(pk, kind="stable")
    for p0 in range(0, N.P, chunk_points):
        p1 = min(N.P, p0 + chunk_points)
        sel = order[(pk[order] >= p0) & (pk[order] < p1)]
        if len(sel) == 0:
            continue
        M = np.asarray(Wc[:, 3 * p0:3 * p1].T @ Q).T  # (n, 3·chunk) = Q W̃_chunk (Q symmetric)
        c = cols[sel]
        cc = np.where(c >= 0, c, 0)
        base = 3 * (pk[sel] - p0)
        blk = M[cc[:, :, None], base[:, None, None] + np.arange(3)[None, None, :]]
        out[sel] = blk * (c >= 0)[:, :, None]
    return out


def _point_covariances(N: _Normals, prob: BundleProblem, Q, Mk=None):
    """Q_pp = V⁻¹ + L⁻ᵀ (W̃_pᵀ Q11 W̃_p) L⁻¹ per eliminated point (3×3), from the Schur structure."""
    _, _, Vinv, Linv, Wk0 = N.reduced(0.0)
    out = np.array(Vinv)
    if prob.n_red == 0 or Wk0 is None:
        return out
    oe = N.obs_el
    Mk = _obs_point_blocks(N, Q) if Mk is None else Mk
    # W̃_k = Y_k L⁻ᵀ (m × 3) per observation; B_p = Σ_k W̃_kᵀ M_k
    Wk = Wk0 * (N.cols[oe] >= 0)[:, :, None]
    B = _bincount_blocks(N.pidx[oe], np.einsum("kia,kib->kab", Wk, Mk), N.P)
    out += np.einsum("pji,pjk,pkl->pil", Linv, B, Linv)
    return out


def _redundancy_numbers(N: _Normals, prob: BundleProblem, Q, Qpp, Mk=None):
    """Diagonal of Q_vv P for the image observations (whitened): r_i = 1 − (A Q_xx Aᵀ)_ii."""
    K = N.K
    Jc, Jp, cols = N.Jc, N.Jp, N.cols
    valid = cols >= 0
    safe = np.where(valid, cols, 0)
    if prob.n_red:
        Qcc = Q[safe[:, :, None], safe[:, None, :]] * (valid[:, :, None] & valid[:, None, :])
        q = np.einsum("kai,kij,kaj->ka", Jc, Qcc, Jc)
    else:
        q = np.zeros((K, 2))
    oe = N.obs_el
    if prob.n_red and len(oe):
        _, _, _, Linv, _ = N.reduced(0.0)
        Mk = _obs_point_blocks(N, Q) if Mk is None else Mk
        Qcp = -np.einsum("kij,kjl->kil", Mk, Linv[N.pidx[oe]])  # −(Q W̃)[cols, p] L⁻¹
        q[oe] += 2 * np.einsum("kai,kib,kab->ka", Jc[oe], Qcp, Jp[oe])
    q += np.einsum("kai,kij,kaj->ka", Jp, Qpp[N.pidx], Jp)
    return np.clip(1.0 - q, 0.0, 1.0)


def bundle_adjust(project, options: BundleOptions | None = None) -> BundleResult:
    """Bundle block adjustment of a project; the project's EO, IO and point coordinates are
    updated in place with the adjusted values (check points keep their surveyed values).

    Images without an approximate EO and points without approximate coordinates must be
    initialised first (:func:`engine.adjustment.bundle_init.initialize`).
    """
    options = options or BundleOptions()
    init = None
    if any(not img.oriented for img in project.images.values()) or any(
            p.role != "check" and (p.XYZ is None or (not np.all(np.isfinite(p.XYZ)) and p.XYZ_approx is None))
            for p in project.points.values()) or any(
            o.point not in project.points for o in project.observations):
        from .bundle_init import initialize

        init = initialize(project)
    prob = build_problem(project, options)
    removed = []
    while True:
        info, N = solve(prob, options)
        res = _statistics(project, prob, N, info, options, removed)
        if not (options.snoop and options.remove_blunders) or not res["_worst"]:
            break
        k, w = res["_worst"]
        if abs(w) <= options.w_critical or len(removed) >= options.max_removed:
            break
        act_idx = np.where(prob.obs_active)[0][k]
        prob.obs_active[act_idx] = False
        removed.append({"image": prob.image_ids[prob.obs_img[act_idx]], "point": prob.point_ids[prob.obs_pt[act_idx]],
                        "w": float(w), "line": prob.obs_line[act_idx]})
    res.pop("_worst")
    if prob.dropped_points:
        res["warnings"].append(f"{len(prob.dropped_points)} tie point(s) seen in a single image were left out")
    if init is not None and init["unoriented"]:
        res["warnings"].append(f"{len(init['unoriented'])} image(s) could not be oriented and were left out: "
                               f"{init['unoriented'][:10]}")
    _write_back(project, prob)
    return BundleResult(**res)


def _statistics(project, prob, N, info, options, removed):
    n_img_obs = 2 * int(np.sum(prob.obs_active))
    n_extra = len(N.extra[0])
    n_prior = int(np.sum((prob.ctrl_w > 0) & prob.pt_elim[:, None]))
    n_obs = n_img_obs + n_extra + n_prior
    n_unk = prob.n_red + 3 * int(np.sum(prob.pt_elim))
    datum_defect = prob.constraints.shape[1] if prob.constraints is not None else 0
    red = n_obs - n_unk + datum_defect
    if red < 0:
        raise TooFewPointsError(f"the block has {n_obs} observations for {n_unk} unknowns (datum defect "
                                f"{datum_defect}): not enough observations")
    vtpv = 2.0 * info.final_cost if options.robust == "none" else float(
        np.sum(N.w * np.sum(N.r ** 2, axis=1)) + np.sum(N.extra[0] ** 2) + 2 * N.cost_prior)
    sigma0 = math.sqrt(vtpv / red) if red > 0 else None
    s2 = sigma0 ** 2 if sigma0 is not None else 1.0
    warnings = []
    Q = None
    Qpp = None
    cov_limit = max(options.dense_limit, 8000)
    if prob.datum != "none" and options.compute_covariance and prob.n_red > cov_limit:
        warnings.append(f"parameter precision not computed: {prob.n_red} camera-side unknowns exceed the dense "
                        f"covariance limit ({cov_limit}); σ0 and residuals are reported")
    if prob.datum != "none" and options.compute_covariance and prob.n_red <= cov_limit:
        Q = _reduced_covariance(N, prob) if prob.n_red else np.zeros((0, 0))
        Mk = _obs_point_blocks(N, Q) if prob.n_red else None
        Qpp = _point_covariances(N, prob, Q, Mk)
    # ---- images
    images = {}
    for n, iid in enumerate(prob.image_ids):
        opk = np.array(opk_from_matrix(prob.R[n]))
        d = {"X0": float(prob.X0[n, 0]), "Y0": float(prob.X0[n, 1]), "Z0": float(prob.X0[n, 2]),
             "omega": float(np.degrees(opk[0])), "phi": float(np.degrees(opk[1])), "kappa": float(np.degrees(opk[2]))}
        if Q is not None:
            cols = prob.eo_col[n]
            Qe = np.zeros((6, 6))
            m = cols >= 0
            Qe[np.ix_(m, m)] = Q[np.ix_(cols[m], cols[m])]
            J = np.eye(6)
            J[3:, 3:] = _opk_jacobian(prob.R[n])
            Ce = s2 * J @ Qe @ J.T
            sd = np.sqrt(np.maximum(np.diag(Ce), 0))
            d.update({"sX0": float(sd[0]), "sY0": float(sd[1]), "sZ0": float(sd[2]),
                      "somega": float(np.degrees(sd[3])), "sphi": float(np.degrees(sd[4])),
                      "skappa": float(np.degrees(sd[5]))})
        images[iid] = d
    # ---- cameras
    cameras, io_corr = {}, {}
    for c, cid in enumerate(prob.camera_ids):
        d = {name: float(prob.io[c, j]) for j, name in enumerate(IO_PARAMS)}
        est = [IO_PARAMS[j] for j in range(10) if prob.io_col[c, j] >= 0]
        d["estimated"] = est
        if Q is not None and est:
            cols = np.array([prob.io_col[c, IO_PARAMS.index(nm)] for nm in est])
            Ci = s2 * Q[np.ix_(cols, cols)]
            sd = np.sqrt(np.maximum(np.diag(Ci), 0))
            d["std"] = {nm: float(s) for nm, s in zip(est, sd)}
            corr = Ci / np.outer(np.where(sd > 0, sd, 1), np.where(sd > 0, sd, 1))
            io_corr[cid] = {"params": est, "matrix": corr.tolist()}
            for a in range(len(est)):
                for b in range(a + 1, len(est)):
                    if abs(corr[a, b]) > 0.9:
                        warnings.append(f"camera {cid}: high correlation {corr[a, b]:+.3f} between {est[a]} and {est[b]}")
        cameras[cid] = d
    # ---- points
    points = {}
    for p, pid in enumerate(prob.point_ids):
        d = {"X": float(prob.XYZ[p, 0]), "Y": float(prob.XYZ[p, 1]), "Z": float(prob.XYZ[p, 2]), "role": prob.roles[p]}
        if prob.pt_fixed[p]:
            d["fixed"] = True
        elif Q is not None:
            if prob.pt_col[p, 0] >= 0:
                Cp = s2 * Q[np.ix_(prob.pt_col[p], prob.pt_col[p])]
            else:
                Cp = s2 * Qpp[p]
            sd = np.sqrt(np.maximum(np.diag(Cp), 0))
            d.update({"sX": float(sd[0]), "sY": float(sd[1]), "sZ": float(sd[2]),
                      "cov": [[float(v) for v in row] for row in 0.5 * (Cp + Cp.T)]})  # m², 3×3
        points[pid] = d
    # ---- control residuals
    control = []
    for p, pid in enumerate(prob.point_ids):
        if prob.roles[p] != "control":
            continue
        pt = project.points[pid]
        v = prob.XYZ[p] - pt.XYZ
        control.append({"point": pid, "vX": _f(v[0]), "vY": _f(v[1]), "vZ": _f(v[2]), "fixed": bool(prob.pt_fixed[p])})
    control_rmse = _rmse([[c["vX"], c["vY"], c["vZ"]] for c in control if not c["fixed"]])
    # ---- check points: intersect with the adjusted orientation
    check = _check_points(project, prob)
    check_rmse = _rmse([[c["dX"], c["dY"], c["dZ"]] for c in check])
    # ---- image residuals (pixels) and RMS per image
    act = np.where(prob.obs_active)[0]
    v_px = N.r * prob.obs_sigma[act]
    image_rms = {}
    for n, iid in enumerate(prob.image_ids):
        m = prob.obs_img[act] == n
        image_rms[iid] = {"n": int(m.sum()), "rms_px": float(np.sqrt(np.mean(np.sum(v_px[m] ** 2, axis=1)))) if m.any() else None}
    # ---- data snooping
    blunders = []
    worst = None
    residuals = []
    rnum = None
    if options.snoop and Q is not None:
        rnum = _redundancy_numbers(N, prob, Q, Qpp, Mk)
    for j, k in enumerate(act):
        row = {"image": prob.image_ids[prob.obs_img[k]], "point": prob.point_ids[prob.obs_pt[k]],
               "vx": float(v_px[j, 0]), "vy": float(v_px[j, 1])}
        if rnum is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                w = N.r[j] / np.sqrt(rnum[j])  # a priori σ0 = 1 (whitened residuals)
            w = np.where(rnum[j] > 1e-10, w, 0.0)
            row["wx"], row["wy"] = float(w[0]), float(w[1])
            row["rx"], row["ry"] = float(rnum[j, 0]), float(rnum[j, 1])
            wmax = w[np.argmax(np.abs(w))]
            if abs(wmax) > options.w_critical:
                blunders.append({"image": row["image"], "point": row["point"], "w": float(wmax),
                                 "line": prob.obs_line[k]})
            if worst is None or abs(wmax) > abs(worst[1]):
                worst = (j, float(wmax))
        residuals.append(row)
    blunders.sort(key=lambda b: -abs(b["w"]))
    lever = {}
    if prob.gnss:
        for c, cid in enumerate(prob.camera_ids):
            lever[cid] = prob.lever[c].tolist()
            if Q is not None and prob.lever_col[c, 0] >= 0:
                lc = prob.lever_col[c]
                lever[cid + "_std"] = np.sqrt(s2 * np.diag(Q[np.ix_(lc, lc)])).tolist()
    return dict(sigma0=sigma0, redundancy=int(red), n_observations=int(n_obs), n_unknowns=int(n_unk),
                iterations=info.iterations, converged=info.converged, reason=info.reason,
                initial_cost=info.initial_cost, final_cost=info.final_cost, seconds=info.seconds,
                datum=prob.datum, images=images, cameras=cameras, points=points, control=control, check=check,
                control_rmse=control_rmse, check_rmse=check_rmse, image_rms=image_rms, residuals=residuals,
                blunders=blunders, removed=list(removed), io_correlation=io_corr, warnings=warnings,
                lever_arm=lever, _worst=worst)


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _rmse(rows):
    if not rows:
        return None
    A = np.array([[np.nan if x is None else x for x in r] for r in rows], float)
    with np.errstate(invalid="ignore"):
        out = np.sqrt(np.nanmean(A ** 2, axis=0))
    return [None if not np.isfinite(x) else float(x) for x in out]


def _check_points(project, prob):
    from ..geometry.intersection import intersect_batch

    img_index = {k: n for n, k in enumerate(prob.image_ids)}
    obs = [o for o in project.observations
           if o.image in img_index and project.points.get(o.point) is not None
           and project.points[o.point].role == "check" and project.points[o.point].XYZ is not None]
    if not obs:
        return []
    pids = list(dict.fromkeys(o.point for o in obs))
    pnum = {p: i for i, p in enumerate(pids)}
    idx = np.array([pnum[o.point] for o in obs])
    xy = np.empty((len(obs), 2))
    Rk = np.empty((len(obs), 3, 3))
    Ck = np.empty((len(obs), 3))
    fk = np.empty(len(obs))
    for k, o in enumerate(obs):
        n = img_index[o.image]
        c = prob.img_cam[n]
        cam = prob.cameras[c].with_params(prob.io[c])
        xy[k] = cam.pixel_to_photo_corrected(o.uv[None])[0]
        Rk[k], Ck[k], fk[k] = prob.R[n], prob.X0[n], cam.f
    sig = np.array([o.sigma if o.sigma is not None else [1.0, 1.0] for o in obs], float)
    b = intersect_batch(idx, xy, Rk, Ck, fk, n_points=len(pids), sigma=sig)
    out = []
    for p, pid in enumerate(pids):
        if not b.ok[p]:
            continue
        d = b.XYZ[p] - project.points[pid].XYZ
        out.append({"point": pid, "rays": int(b.n_rays[p]), "X": float(b.XYZ[p, 0]), "Y": float(b.XYZ[p, 1]),
                    "Z": float(b.XYZ[p, 2]), "dX": _f(d[0]), "dY": _f(d[1]), "dZ": _f(d[2])})
    return out


def _write_back(project, prob):
    for n, iid in enumerate(prob.image_ids):
        img = project.images[iid]
        if img.sigma_X0 is not None and getattr(img, "X0_gnss", None) is None and img.X0 is not None:
            img.X0_gnss = np.array(img.X0, float)  # keep the GNSS observation apart from the adjusted X0
        img.X0 = prob.X0[n].copy()
        img.opk = np.array(opk_from_matrix(prob.R[n]))
    for c, cid in enumerate(prob.camera_ids):
        project.cameras[cid] = prob.cameras[c].with_params(prob.io[c])
    from ..project import ObjectPoint

    for p, pid in enumerate(prob.point_ids):
        pt = project.points.get(pid)
        if pt is None:
            project.points[pid] = ObjectPoint(pid, prob.XYZ[p].copy(), None, "tie")
        elif pt.role == "tie":
            pt.XYZ = prob.XYZ[p].copy()
        elif pt.XYZ is not None and not np.all(np.isfinite(pt.XYZ)):
            pt.XYZ_approx = prob.XYZ[p].copy()  # adjusted values of the unsurveyed axes
