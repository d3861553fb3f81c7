"""The bundle problem: index structure of unknowns and observations, the datum choice,
inner constraints (:func:`build_problem`)."""
from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

from ...errors import DatumError, TooFewPointsError
from ...geometry import guards
from ...geometry.camera import Camera, IO_PARAMS
from .options import FIXED_SIGMA_M, BundleOptions, Datum

__all__ = ["BundleProblem", "build_problem", "param_names"]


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
    datum: Datum
    constraints: np.ndarray | None = None  # (n_red, k) inner-constraint matrix for datum="free"
    dropped_points: list = field(default_factory=list)  # tie points seen once: not adjusted


def param_names(prob: BundleProblem) -> list:
    """Name of every column of the reduced system (n_red,): ``"image I1: X0"``, ``"camera c1: f"``,
    ``"camera c1: lever arm x"``, ``"point P7: X"`` (messages about singular systems)."""
    names = [""] * prob.n_red
    eo = ("X0", "Y0", "Z0", "δω", "δφ", "δκ")
    for n, iid in enumerate(prob.image_ids):
        for a in range(6):
            if prob.eo_col[n, a] >= 0:
                names[prob.eo_col[n, a]] = f"image {iid}: {eo[a]}"
    for c, cid in enumerate(prob.camera_ids):
        for j, name in enumerate(IO_PARAMS):
            if prob.io_col[c, j] >= 0:
                names[prob.io_col[c, j]] = f"camera {cid}: {name}"
        for a in range(3):
            if prob.lever_col[c, a] >= 0:
                names[prob.lever_col[c, a]] = f"camera {cid}: lever arm {'xyz'[a]}"
    for p, pid in enumerate(prob.point_ids):
        for a in range(3):
            if prob.pt_col[p, a] >= 0:
                names[prob.pt_col[p, a]] = f"point {pid}: {'XYZ'[a]}"
    return names


def _image_priors(project, image_ids, sigma_name: str, what: str, floor: float) -> list:
    """``(image index, observed value (3,), σ (3,))`` of the images with a finite ``sigma_X0``
    (GNSS positions: the observation is ``X0_gnss`` or ``X0``) or ``sigma_opk`` (INS attitudes:
    ``opk``); σ checked by name, then floored at ``floor``."""
    out = []
    for n, iid in enumerate(image_ids):
        img = project.images[iid]
        sig = getattr(img, sigma_name)
        if sig is None or not np.all(np.isfinite(sig)):
            continue
        guards.check_sigma(np.asarray(sig, float).reshape(1, -1), f"{what} of image", [iid], allow_zero=True)
        if sigma_name == "sigma_X0":
            obs = img.X0_gnss if getattr(img, "X0_gnss", None) is not None else img.X0
            guards.check_coordinates(np.asarray(obs, float).reshape(1, 3), f"{what} of image", [iid])
        else:
            obs = img.opk
        out.append((n, np.array(obs, float), np.maximum(np.asarray(sig, float), floor)))
    return out


def _cam_params(c: Camera) -> np.ndarray:
    return c.params()


def build_problem(project, options: BundleOptions) -> BundleProblem:
    """Index the unknowns and observations of a project (all images must have an EO and every
    adjusted point an XYZ: see :func:`engine.adjustment.bundle.initial.initialize`).

    Raises :class:`engine.errors.InputError` for bad options (:meth:`BundleOptions.validate`) and
    :class:`engine.errors.DatumError` when the chosen datum is not available in the block."""
    options.validate()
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
            sig = np.broadcast_to(np.asarray(sig, float), (3,))
            guards.check_sigma(np.where(np.isnan(sig), np.inf, sig)[None], "control point", [pid], allow_inf=True,
                               allow_zero=True)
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
    guards.check_coordinates(np.where(np.isnan(XYZ), 0.0, XYZ), "point", point_ids)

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
    cams = [guards.check_camera(project.cameras[c]) for c in camera_ids]
    img_cam = np.array([cam_index[project.images[i].camera] for i in image_ids], dtype=np.int64)
    obs_names = guards.LazyNames(lambda k: f"image {obs[k].image}, point {obs[k].point}", K)
    guards.check_sigma(obs_sigma, "observation", obs_names)
    obs_cam = img_cam[obs_img]
    for c in range(len(camera_ids)):
        sel = np.flatnonzero(obs_cam == c)
        guards.check_pixels(cams[c], obs_uv[sel], "observation", guards.LazyNames(lambda k: obs_names[sel[k]], len(sel)))
    I, C = len(image_ids), len(camera_ids)
    X0 = guards.check_coordinates(np.array([project.images[i].X0 for i in image_ids], dtype=float).reshape(-1, 3),
                                  "projection centre of image", image_ids)
    guards.check_finite(np.array([project.images[i].opk for i in image_ids], dtype=float).reshape(-1, 3),
                        "attitude (ω, φ, κ) of image", image_ids)
    R = np.array([project.images[i].R() for i in image_ids], dtype=float)
    io = np.array([_cam_params(c) for c in cams], dtype=float)

    # --- datum choice
    datum = options.datum
    has_control = bool(np.any(ctrl_w > 0))
    gnss = _image_priors(project, image_ids, "sigma_X0", "GNSS position", FIXED_SIGMA_M) if options.use_gnss else []
    ins = _image_priors(project, image_ids, "sigma_opk", "INS attitude", 1e-9) if options.use_ins else []
    if datum == Datum.AUTO and has_control:
        datum = Datum.CONTROL
    elif datum == Datum.AUTO and len(gnss) >= 3:
        datum = Datum.GNSS
    elif datum == Datum.AUTO:
        raise DatumError("no datum: the block has no control points and fewer than 3 GNSS camera positions; "
                         "give control, or choose datum='free' or 'fixed_image'")
    if datum == Datum.CONTROL and not has_control:
        raise DatumError("datum 'control' but no control point is observed in the adjusted images")

    # --- columns of the reduced system
    col = 0
    eo_col = -np.ones((I, 6), dtype=np.int64)
    fixed_img = None
    if datum == Datum.FIXED_IMAGE:
        fixed_img = img_index.get(options.fixed_image, 0) if options.fixed_image else 0
        if options.fixed_image and options.fixed_image not in img_index:
            raise DatumError(f"fixed image '{options.fixed_image}' is not an oriented image of the block")
    scale_img = None
    has_distances = any(d.point1 in pt_index and d.point2 in pt_index for d in getattr(project, "distances", []))
    if datum == Datum.FIXED_IMAGE and not has_distances:  # with scale bars the scale comes from them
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
        for name in names:  # (names checked by BundleOptions.validate)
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
            name = [f"{d.point1}–{d.point2}"]
            guards.check_sigma([0.0 if d.sigma is None else d.sigma], "distance", name, allow_zero=True)
            guards.check_finite([d.distance], "distance", name, guards.MAX_COORD)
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
    if datum == Datum.FREE:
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
