"""Model evaluation: whitened image residuals and their Jacobians (planar, in the working order
of the layout), the non-image observation rows, point priors, robust weights.

The straightforward (K, 2, m) form of the same model, which the tests compare these with, is
``tests/_bundle_reference.py``."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...errors import DegenerateGeometryError
from ...geometry.rotation import matrix_from_rotvec, opk_from_matrix, skew
from .options import RobustLoss
from .problem import BundleProblem

if TYPE_CHECKING:
    from .layout import _Layout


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
    if kind == RobustLoss.NONE:
        return np.ones(len(r)), 0.5 * np.sum(r * r, axis=1)
    t = np.linalg.norm(r, axis=1)
    if kind == RobustLoss.HUBER:
        w = np.where(t <= c, 1.0, c / np.maximum(t, 1e-300))
        rho = np.where(t <= c, 0.5 * t * t, c * t - 0.5 * c * c)
    elif kind == RobustLoss.CAUCHY:
        w = 1.0 / (1.0 + (t / c) ** 2)
        rho = 0.5 * c * c * np.log1p((t / c) ** 2)
    else:
        raise ValueError(f"unknown robust loss '{kind}' (none, huber, cauchy)")
    return w, rho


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
    """Whitened image residuals in working order (collinearity through the camera model of
    :mod:`engine.geometry.camera`; parameters that are exactly zero are skipped, which changes no value).  Arrays are planar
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
    the image slots, the last row left for the residual — and ``Jx`` = d/dX (3, 2, K)."""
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
