"""Structure of the active image observations and the Schur strategy (:class:`_Layout`)."""
from __future__ import annotations

import numpy as np

from .options import BundleOptions, SchurMode
from .problem import BundleProblem

#: bytes of W̃ rows gathered at once per side in the Schur complement (the copies stay in the cache)
_PAIR_CHUNK_BYTES = 1 << 19
#: largest dense (3·points × images·slots) matrix of the "syrk" Schur complement [bytes]
_SYRK_MAX_BYTES = 160e6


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

    def __init__(self, prob: BundleProblem, dense_limit: int, schur_mode: SchurMode):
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
        # ---- camera-side slots: EO, the estimated IO parameters, reduced points (unused ones dropped)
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
        if schur_mode == SchurMode.AUTO:
            self.mode = SchurMode.SYRK if (syrk_ok and t_syrk < t_pairs) else SchurMode.PAIRS
        else:  # as asked where possible
            self.mode = SchurMode.SYRK if (schur_mode == SchurMode.SYRK and syrk_ok) else SchurMode.PAIRS
        if self.mode == SchurMode.SYRK:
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


def _layout(prob: BundleProblem, options: BundleOptions) -> _Layout:
    """The layout of the problem's current active set (cached on the problem)."""
    dense_limit, schur_mode = options.dense_limit, SchurMode(options.schur_mode)
    key = (prob.obs_active.tobytes(), prob.pt_elim.tobytes(), prob.pt_fixed.tobytes(), int(dense_limit),
           prob.n_red, len(prob.point_ids), schur_mode)
    cache = getattr(prob, "_layout", None)
    if cache is not None and cache[0] == key:
        return cache[1]
    lay = _Layout(prob, dense_limit, schur_mode)
    prob._layout = (key, lay)
    return lay
