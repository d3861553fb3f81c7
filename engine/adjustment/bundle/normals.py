"""Reduced (Schur) normal equations of one linearisation (:class:`_Normals`)."""
from __future__ import annotations

import functools

import numpy as np

from ...errors import ParallelRaysError
from .layout import _layout
from .model import _eval_jacobian, _eval_residuals, _extra_rows, _point_priors, _robust_weights
from .options import BundleOptions, RobustLoss, SchurMode
from .problem import BundleProblem


def _wsum(idx, weights, minlength):
    """``np.bincount`` with weights, always float64 (numpy gives int64 for an empty ``idx``)."""
    return np.bincount(idx, weights=weights, minlength=minlength).astype(float, copy=False)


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
    ``r, Jc, cols, Jp, w, pidx, obs_el`` give them as (K, …) arrays in the order of
    the active observations.
    """

    def __init__(self, prob: BundleProblem, options: BundleOptions, _ev=None):
        import scipy.sparse as sp

        self.prob = prob
        lay = _layout(prob, options)
        robust, robust_scale = options.robust, options.robust_scale
        self.lay = lay
        ev = _eval_residuals(prob, lay) if _ev is None else _ev
        Jt, Jx = _eval_jacobian(prob, lay, ev)
        r = ev.r
        self.behind = int(np.sum(ev.cz >= 0))
        wr, rho = _robust_weights(r, robust, robust_scale)
        self._r, self._w = r, wr
        self._robust = robust != RobustLoss.NONE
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
            V6[q] = _wsum(pk, weights=J[a, 0] * J[b, 0] + J[a, 1] * J[b, 1], minlength=P)
        gT = np.empty((3, P))
        for a in range(3):
            gT[a] = _wsum(pk, weights=J[a, 0] * rk[0] + J[a, 1] * rk[1], minlength=P)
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
        gc = _wsum(lay.img_fold_dst, weights=gi.reshape(-1)[lay.img_fold_src], minlength=n) if n \
            else np.zeros(0)
        Udiag = _wsum(lay.udiag_dst, weights=Ub.reshape(-1)[lay.udiag_src], minlength=n) if n \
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
            gc = gc + _wsum(cg[v], weights=t[v], minlength=n)
        if n and len(er):
            Ae = sp.csr_matrix((evals, (erows, ecols)), shape=(len(er), n))
            gc = gc + Ae.T @ er
            Ue = (Ae.T @ Ae).tocoo()
            rows_u.append(Ue.row); cols_u.append(Ue.col); vals_u.append(Ue.data)
        self._Urest = None
        if rows_u:
            ru, cu, vu = np.concatenate(rows_u), np.concatenate(cols_u), np.concatenate(vals_u)
            Udiag = Udiag + _wsum(ru[ru == cu], weights=vu[ru == cu], minlength=n)
            if self.dense:
                self._Urest = _wsum(ru * n + cu, weights=vu, minlength=n * n).reshape(n, n)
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

    @functools.cached_property
    def Jc(self):
        return self._jc_work(False)[self.lay.ow]

    @functools.cached_property
    def Jp(self):
        lay = self.lay
        Jp = np.zeros((lay.K, 2, 3))
        el = self.prob.pt_elim[lay.pp]
        Jp[el] = self._Jx.transpose(2, 1, 0)[el]
        return Jp[lay.ow]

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
            rhs = self.gc - _wsum(lay.img_fold_dst, weights=ti.reshape(-1)[lay.img_fold_src], minlength=n)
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
        if lay.mode == SchurMode.SYRK:
            D = lay.Dbuf
            D.reshape(-1, mi)[lay.syrk_rows] = (WT[lay.el] if not lay.all_el else WT).reshape(-1, mi)
            E = np.dot(D.T, D)  # symmetric rank-k update (BLAS syrk)
            np.negative(E, out=E)
            E4 = E.reshape(lay.I, mi, lay.I, mi)
            ar = np.arange(lay.I)
            E4[ar, :, ar, :] += self._Ub
            S = _wsum(lay.syrk_tgt, weights=E.reshape(-1)[lay.syrk_src], minlength=n * n).reshape(n, n)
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
                data = _wsum(lay.sp_inv, weights=np.concatenate([vals, damp if damp is not None else np.zeros(n)]),
                                   minlength=lay.sp_nnz)
                S = sp.csc_matrix((data, lay.sp_indices, lay.sp_indptr), shape=(n, n))
                if self._Urest is not None:
                    S = (S + self._Urest).tocsc()
                return S
            S = _wsum(lay.blk_tgt, weights=vals, minlength=n * n).reshape(n, n)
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
                u = u + np.stack([_wsum(pk, weights=J[a, 0] * jd[0] + J[a, 1] * jd[1], minlength=P)
                                  for a in range(3)])
            v = -_L6_apply_T(L6, _L6_apply(L6, u))
            dy[elim] = v.T[elim]
        return dx, dy
