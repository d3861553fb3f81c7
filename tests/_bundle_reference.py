"""Straightforward reference forms of the bundle adjustment's fast paths, for the tests only.

``image_residuals`` evaluates the whitened image residuals and their Jacobian blocks
observation by observation in the order of the active observations (the form the working-order
evaluation of :mod:`engine.adjustment.bundle.model` is checked against, and the form the
finite-difference tests differentiate); ``predicted_decrease`` is the decrease of the linearised
model computed from the Jacobian itself (checked against the LM identity the solver uses).
"""
from __future__ import annotations

import numpy as np

from engine.adjustment.bundle.model import _point_priors
from engine.adjustment.bundle.problem import BundleProblem

__all__ = ["image_residuals", "predicted_decrease"]


def image_residuals(prob: BundleProblem, need_jac: bool = True):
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


def predicted_decrease(N, dx, dy) -> float:
    """Decrease of the (IRLS-weighted) linear model: ½‖r‖² − ½‖r + J·(dx, dy)‖²."""
    sw = np.sqrt(N.w)[:, None]
    rw = N.r * sw
    c = N.cols
    dxk = np.where(c >= 0, dx[np.where(c >= 0, c, 0)], 0.0) if len(dx) else np.zeros(c.shape)
    lin = rw + (np.einsum("kaj,kj->ka", N.Jc, dxk) + np.einsum("kaj,kj->ka", N.Jp, dy[N.pidx])) * sw
    er, erows, ecols, evals = N.extra
    le = er.copy()
    if len(er):
        np.add.at(le, erows, evals * dx[ecols])
    pr, pw = _point_priors(N.prob)
    lp = pr + dy * np.sqrt(pw)
    before = np.sum(rw ** 2) + np.sum(er ** 2) + np.sum(pr ** 2)
    after = np.sum(lin ** 2) + np.sum(le ** 2) + np.sum(lp ** 2)
    return 0.5 * float(before - after)
