"""Statistics of an adjusted bundle: σ0, covariances from the Schur structure, redundancy
numbers, data snooping, control and check points; the fields of :class:`BundleResult`."""
from __future__ import annotations

import math

import numpy as np

from ...errors import DatumError, TooFewPointsError
from ...geometry.camera import IO_PARAMS
from ...geometry.rotation import opk_from_matrix
from .model import _opk_jacobian
from .normals import _Normals, _wsum
from .options import Datum, RobustLoss
from ...geometry.guards import weak_parameters
from .problem import BundleProblem, param_names
from .diagnostics import parameter_warnings


def _bincount_blocks(idx, vals, n):
    """Sum (K, a, b) blocks into (n, a, b) by index (much faster than np.add.at)."""
    K = len(idx)
    shp = vals.shape[1:]
    w = int(np.prod(shp))
    flat = (idx[:, None] * w + np.arange(w)[None, :]).ravel()
    out = _wsum(flat, weights=vals.reshape(K, w).ravel(), minlength=n * w)
    return out.reshape((n,) + shp)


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
    if not np.all(np.isfinite(S)):
        _singular(S, prob, "the reduced normal matrix is not finite")
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    Ss = S / np.outer(d, d)
    ev = np.linalg.eigvalsh(Ss)
    if not ev[0] >= 1e-12 * ev[-1]:
        _singular(S, prob, f"the reduced normal matrix is numerically singular (condition "
                           f"{ev[-1] / max(ev[0], 1e-300):.2e}): the datum is missing or the self-calibration "
                           "parameters are not determinable (too few or badly distributed points)")
    return np.linalg.inv(Ss) / np.outer(d, d)


def _singular(S, prob, text):
    """Raise the DatumError ``text`` naming the weakest parameters of the reduced matrix ``S``."""
    raise DatumError(f"{text}; weakest parameters: {', '.join(weak_parameters(S, param_names(prob)))}")


def _coupling(N: _Normals):
    """The scaled coupling ``W̃ = N12 · blockdiag(L_p⁻ᵀ)`` of the eliminated points as a sparse
    (n_red, 3P) CSC matrix (columns ``3p … 3p+2`` of point p), or None without any."""
    import scipy.sparse as sp

    _, _, _, _, Wk = N.reduced(0.0)
    oe = N.obs_el
    if Wk is None or len(oe) == 0:
        return None
    cols = N.cols[oe]
    pk = N.pidx[oe]
    valid = np.broadcast_to((cols >= 0)[:, :, None], Wk.shape)
    rr = np.broadcast_to(cols[:, :, None], Wk.shape)
    cc = np.broadcast_to((3 * pk)[:, None, None] + np.arange(3)[None, None, :], Wk.shape)
    return sp.csc_matrix((Wk[valid], (rr[valid], cc[valid])), shape=(N.n, 3 * N.P))


def _obs_point_blocks(N: _Normals, Q, chunk_points: int = 20000, Wc=None):
    """Per eliminated observation k: ``M_k = (Q W̃)[cols_k, point columns]`` (K', m, 3).

    Computed by chunks of points so that the dense ``Q W̃`` never exists whole.
    """
    oe = N.obs_el
    cols = N.cols[oe]
    pk = N.pidx[oe]
    m = cols.shape[1]
    out = np.zeros((len(oe), m, 3))
    Wc = _coupling(N) if Wc is None else Wc
    if Wc is None:
        return out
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


#: largest number of camera-side unknowns (the reduced system) for which the result keeps what
#: :class:`JointCovariance` needs (the dense Q11 of that size: 3000 → 72 MB)
JOINT_COVARIANCE_MAX_UNKNOWNS = 3000


class JointCovariance:
    """The joint covariance of any set of adjusted points, on demand, from the Schur structure.

    With the normal matrix ``[[N11, N12], [N12ᵀ, N22]]`` (camera-side unknowns, eliminated points),
    ``Q11 = S⁻¹`` (``S`` the reduced matrix, bordered with the inner constraints of a free
    network), ``N22 = blockdiag(L_p L_pᵀ)`` and ``T_p = N12 N22_p⁻¹ = W̃_p L_p⁻¹``::

        Q_pq = δ_pq N22_p⁻¹ + T_pᵀ Q11 T_q        (two eliminated points)
        Q_cq = −(Q11 T_q)[c]                      (a point c of the reduced system — a scale-bar
        Q_cd = Q11[c, d]                           end — and an eliminated point q; two such)

    all times σ0² (1 when the redundancy is 0), as ``BundleResult.points[id]["cov"]``.  Fixed
    points have zero rows and columns.  Kept by the adjustment when the reduced system has at
    most :data:`JOINT_COVARIANCE_MAX_UNKNOWNS` unknowns.

    Parameters
    ----------
    s2 : float
        σ0².
    Q : ndarray, shape (n, n)
        ``Q11``.
    Wc : scipy.sparse matrix, shape (n, 3P), or None
        ``W̃`` of the eliminated points (:func:`_coupling`).
    Linv : ndarray, shape (P, 3, 3)
        ``L_p⁻¹`` (zero for points that are not eliminated).
    pt_col : ndarray of int, shape (P, 3)
        Columns of the points in the reduced system, −1 for the others.
    pt_elim : ndarray of bool, shape (P,)
    point_ids : list of str
    """

    def __init__(self, s2, Q, Wc, Linv, pt_col, pt_elim, point_ids):
        self.s2, self.Q, self.Wc, self.Linv = float(s2), Q, Wc, Linv
        self.pt_col, self.pt_elim = pt_col, pt_elim
        self.index = {pid: i for i, pid in enumerate(point_ids)}

    def __call__(self, ids) -> np.ndarray:
        """Covariance ``(3k, 3k)`` [m²] of the points ``ids`` (k ids, rows X, Y, Z per point).

        Raises KeyError naming the first id the adjustment does not hold.
        """
        ids = list(ids)
        for pid in ids:
            if pid not in self.index:
                raise KeyError(pid)
        p = np.array([self.index[i] for i in ids], dtype=np.int64)
        k = len(p)
        C = np.zeros((3 * k, 3 * k))
        el = np.flatnonzero(self.pt_elim[p])
        rd = np.flatnonzero(self.pt_col[p, 0] >= 0)
        n = self.Q.shape[0]
        rows_el = (3 * el[:, None] + np.arange(3)).ravel()
        rows_rd = (3 * rd[:, None] + np.arange(3)).ravel()
        T = np.zeros((n, 3 * len(el)))
        if len(el) and n and self.Wc is not None:
            cols = (3 * p[el][:, None] + np.arange(3)).ravel()
            Wsub = self.Wc[:, cols].toarray()
            for j, q in enumerate(p[el]):
                T[:, 3 * j:3 * j + 3] = Wsub[:, 3 * j:3 * j + 3] @ self.Linv[q]
        QT = self.Q @ T
        if len(el):
            E = T.T @ QT
            for j, q in enumerate(p[el]):
                E[3 * j:3 * j + 3, 3 * j:3 * j + 3] += self.Linv[q].T @ self.Linv[q]
            C[np.ix_(rows_el, rows_el)] = E
        if len(rd):
            cr = self.pt_col[p[rd]].ravel()
            C[np.ix_(rows_rd, rows_rd)] = self.Q[np.ix_(cr, cr)]
            if len(el):
                X = -QT[cr, :]
                C[np.ix_(rows_rd, rows_el)] = X
                C[np.ix_(rows_el, rows_rd)] = X.T
        C *= self.s2
        return 0.5 * (C + C.T)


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
    vtpv = 2.0 * info.final_cost if options.robust == RobustLoss.NONE else float(
        np.sum(N.w * np.sum(N.r ** 2, axis=1)) + np.sum(N.extra[0] ** 2) + 2 * N.cost_prior)
    sigma0 = math.sqrt(vtpv / red) if red > 0 else None
    s2 = sigma0 ** 2 if sigma0 is not None else 1.0
    warnings = []
    Q = None
    Qpp = None
    joint = None
    cov_limit = max(options.dense_limit, 8000)
    if prob.datum != Datum.NONE and options.compute_covariance and prob.n_red > cov_limit:
        warnings.append(f"parameter precision not computed: {prob.n_red} camera-side unknowns exceed the dense "
                        f"covariance limit ({cov_limit}); σ0 and residuals are reported")
    if prob.datum != Datum.NONE and options.compute_covariance and prob.n_red <= cov_limit:
        Q = _reduced_covariance(N, prob) if prob.n_red else np.zeros((0, 0))
        Wc = _coupling(N) if prob.n_red else None
        Mk = _obs_point_blocks(N, Q, Wc=Wc) if prob.n_red else None
        Qpp = _point_covariances(N, prob, Q, Mk)
        if prob.n_red <= JOINT_COVARIANCE_MAX_UNKNOWNS:
            Linv = N.reduced(0.0)[3]
            joint = JointCovariance(s2, Q, Wc, Linv, prob.pt_col.copy(), prob.pt_elim.copy(), list(prob.point_ids))
        else:
            warnings.append(f"joint point covariances not kept: {prob.n_red} camera-side unknowns exceed "
                            f"{JOINT_COVARIANCE_MAX_UNKNOWNS}")
    # ---- images
    images = {}
    for n, iid in enumerate(prob.image_ids):
        opk = np.array(opk_from_matrix(prob.R[n]))
        d = {"X0": float(prob.X0[n, 0]), "Y0": float(prob.X0[n, 1]), "Z0": float(prob.X0[n, 2]),
             "omega": float(opk[0]), "phi": float(opk[1]), "kappa": float(opk[2])}  # rad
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
                      "somega": float(sd[3]), "sphi": float(sd[4]), "skappa": float(sd[5])})  # m, rad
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
    pwarn = parameter_warnings(prob, Q, s2) if Q is not None else []  # structured: correlations, |x| < σ
    warnings += [w["message"] for w in pwarn if not (w["kind"] == "correlation" and _io_pair(w))]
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
                lever_arm=lever, parameter_warnings=pwarn, joint_covariance=joint, _worst=worst)


def _io_pair(w) -> bool:
    """A correlation between two IO parameters of one camera (already worded by the IO loop)."""
    a, b = w["parameters"]
    return a.split(": ")[0] == b.split(": ")[0] and a.split(": ")[-1] in IO_PARAMS and b.split(": ")[-1] in IO_PARAMS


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
    from ...geometry.intersection import intersect_batch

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
    by_image: dict[int, list] = {}
    for k, o in enumerate(obs):
        by_image.setdefault(img_index[o.image], []).append(k)
    for n, ks in by_image.items():  # one undistortion call per image (adjusted IO)
        c = prob.img_cam[n]
        cam = prob.cameras[c].with_params(prob.io[c])
        xy[ks] = cam.pixel_to_photo_corrected(np.array([obs[k].uv for k in ks], float))
        Rk[ks], Ck[ks], fk[ks] = prob.R[n], prob.X0[n], cam.f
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
