"""Block adjustment by independent models ("blokové vyrovnání nezávislých modelů", seed 868-929).

Context (seed 778-867): after relative orientation every stereo pair is a *model* with its own
coordinate system ``(x, y, z)``, including the two projection centres of its photos.  The block
adjustment by independent models transforms all models together into the object system using
the control points and the tie points that neighbouring models share (the "stepwise solution",
seed 860-866, as opposed to the one-step bundle adjustment of :mod:`engine.adjustment.bundle`).

Four functions, one per method of the seed:

* :func:`planimetric_block_adjustment` — seed 880-915 ("polohové vyrovnání bloku"): per model the
  chained plane similarity ``X = a x − b y + c``, ``Y = b x + a y + d`` (seed 884: ``a = m cos K``,
  ``b = m sin K``; ``c, d`` are the seed's ``X0, Y0``), linear.
* :func:`height_block_adjustment` — seed 917-928 ("výškové vyrovnání bloku"): per model ``Z0``,
  ``dω``, ``dφ`` in ``Z = Z0 + (Y − Y0) dω − (X − X0) dφ + m z`` (seed 926) with ``m``, ``κ`` and the
  object planimetry from a planimetric adjustment, linear.
* :func:`iterate_planimetric_height` — the two alternated (planimetric, height, tilt the models by
  the adjusted ``dω, dφ``, repeat): the classical PAT-M43 scheme.
* :func:`spatial_block_adjustment` — seed 870-878 ("prostorové vyrovnání bloku"): rigorous
  7-parameter similarity ``X = X0 + m R x`` per model, projection centres as tie points, iterated
  linearised least squares.

Observation equations (seed 890-897)
------------------------------------
Every model point ``i`` of model ``k`` gives, per object axis, the equation of the seed::

    v = T_k(x_i) − X_i          (control point: X_i known;  tie/new point: X_i unknown,
                                 the "fictitious observation" 0 of seed 895-897)

so residuals are in object units and follow the project convention *computed − observed*
(docs/conventions.md).  A control coordinate is either fixed (σ = 0) or a weighted observation
of its own (``v = X̂_i − X_i,survey``); planimetric-only and height-only control points are
allowed (blank axis).  With the a-priori σ of a (transformed) model coordinate ``sigma_model`` as
the unit weight, model points have weight 1 (times the optional relative ``weights``), control
coordinates ``(sigma_model / σ)²``; the a-posteriori ``σ0 = sqrt(vᵀPv / r)`` therefore estimates
``sigma_model`` in object units.

Normal equations (seed 899)
-------------------------------
Ordering the unknowns as model parameters ``x1`` and point coordinates ``x2``::

    [ D1   N  ] [x1]   [n1]
    [ Nᵀ   D2 ] [x2] = [n2]

``D2`` is *diagonal* (each equation contains one coordinate of one point with coefficient −1),
``D1`` block diagonal with one block per model (4×4, 3×3 or 7×7).  Because the model coordinates
are reduced to the centroid of each model's points, the 4×4 planimetric blocks are themselves
diagonal (``Σx = Σy = 0``) — the ``D_i`` "diagonal matrices" of seed 899.  The points are
eliminated (``D2`` is trivially inverted) and the reduced system
``(D1 − N D2⁻¹ Nᵀ) x1 = n1 − N D2⁻¹ n2`` is solved for the model parameters; the points follow by
back substitution (seed 724-728 for the same reduction in the bundle adjustment).  Cofactors:
``Q11 = (D1 − N D2⁻¹ Nᵀ)⁻¹`` and ``Q22,ii = 1/D2,ii + (D2⁻¹ Nᵀ Q11 N D2⁻¹)_ii``.

Numerics: object coordinates are reduced to the centroid of the control (S-JTSK-size coordinates
stay well conditioned) and model coordinates to each model's centroid; reported parameters are
converted back to the seed's form (``c, d`` = object position of the model *origin*, ``X0`` of
the spatial model likewise), with the covariances propagated.

Bookkeeping of the seed's example (seed 903-915): 4 models × 4 parameters + 5 new points × 2 =
26 unknowns, 4 models × 4 measured points × 2 = 32 observations, 6 redundant (control fixed).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from ..errors import (
    ConvergenceError, DatumError, DegenerateGeometryError, IllConditionedError, InputError,
    TooFewPointsError,
)
from ..geometry import guards
from ..geometry.rotation import matrix_from_opk, opk_derivatives, opk_from_matrix, rot_x, rot_y, rot_z
from ..geometry.transform3d import fit_similarity3d, similarity_closed_form

__all__ = [
    "CENTRE_PREFIX", "ControlPoint", "BlockPoint", "BlockResult", "IteratedBlockResult",
    "planimetric_block_adjustment", "height_block_adjustment", "iterate_planimetric_height",
    "spatial_block_adjustment", "is_centre_id",
]

#: point ids starting with this prefix are projection centres (``"PC:<image>"``)
CENTRE_PREFIX = "PC:"
#: smallest pivot of the equilibrated reduced normal matrix accepted as regular
PIVOT_TOL = 1e-10
_AXES = ("X", "Y", "Z")
_METHOD_AXES = {"planimetric": (0, 1), "height": (2,), "spatial": (0, 1, 2)}
_MIN_POINTS = {"planimetric": 2, "height": 3, "spatial": 3}
_NEED_CONTROL = {"planimetric": (2, 0), "height": (0, 3), "spatial": (2, 3)}


def is_centre_id(pid, prefix: str = CENTRE_PREFIX) -> bool:
    """True if ``pid`` names a projection centre (a string starting with ``prefix``)."""
    return isinstance(pid, str) and pid.startswith(prefix)


# ============================================================================ input
@dataclass
class ControlPoint:
    """A control point: object coordinates and their σ per axis.

    Attributes
    ----------
    xyz : ndarray, shape (3,)
        ``(X, Y, Z)``; NaN on an axis that was not surveyed (planimetric-only control has
        ``Z = NaN``, height-only control ``X = Y = NaN``).
    sigma : ndarray, shape (3,)
        σ per axis in object units; 0 = fixed (error-free) coordinate.
    """

    xyz: np.ndarray
    sigma: np.ndarray

    @classmethod
    def from_value(cls, pid, value) -> "ControlPoint":
        """Parse a control entry.

        Parameters
        ----------
        pid : hashable
            Point id (for messages).
        value : ControlPoint, mapping or sequence
            ``(X, Y, Z)`` (all fixed), ``(X, Y, Z, σ)`` (one σ for all axes) or
            ``(X, Y, Z, σX, σY, σZ)``; ``None``/NaN for an axis that was not surveyed.  A mapping
            may use the keys ``X, Y, Z, sX, sY, sZ`` (or ``sigma`` for all axes).

        Returns
        -------
        ControlPoint
        """
        if isinstance(value, ControlPoint):
            return cls(np.asarray(value.xyz, float).copy(), np.asarray(value.sigma, float).copy())
        if isinstance(value, Mapping):
            s_all = value.get("sigma", 0.0)
            vals = [value.get(k) for k in _AXES] + [value.get("s" + k, s_all) for k in _AXES]
        else:
            vals = list(value)
            if len(vals) == 3:
                vals = vals + [0.0, 0.0, 0.0]
            elif len(vals) == 4:
                vals = vals[:3] + [vals[3]] * 3
            elif len(vals) != 6:
                raise InputError("<input>", None, f"control[{pid!r}]",
                                 f"expected (X, Y, Z), (X, Y, Z, σ) or (X, Y, Z, σX, σY, σZ), "
                                 f"got {len(vals)} values")
        f = np.array([np.nan if v is None else float(v) for v in vals], dtype=np.float64)
        xyz, sig = f[:3], np.where(np.isfinite(f[3:]), f[3:], 0.0)
        if np.any(sig < 0):
            raise InputError("<input>", None, f"control[{pid!r}]", "σ must be >= 0")
        if np.isfinite(xyz[0]) != np.isfinite(xyz[1]):
            raise InputError("<input>", None, f"control[{pid!r}]",
                             "planimetric control needs both X and Y (or neither)")
        if not np.any(np.isfinite(xyz)):
            raise InputError("<input>", None, f"control[{pid!r}]", "no coordinate given")
        return cls(xyz, sig)


def _as_model_list(models) -> list[tuple[object, list, np.ndarray]]:
    """``[(model id, point ids, (n, 3) coordinates with NaN z if only (x, y) given)]``."""
    if isinstance(models, Mapping):
        items = list(models.items())
    else:
        items = list(enumerate(models))
    if not items:
        raise InputError("<input>", None, "models", "no models given")
    out = []
    for mid, pts in items:
        if not isinstance(pts, Mapping):
            raise InputError("<input>", None, f"models[{mid!r}]",
                             "expected a mapping point id → (x, y, z)")
        ids = list(pts.keys())
        arr = np.full((len(ids), 3), np.nan)
        for i, pid in enumerate(ids):
            c = np.asarray(pts[pid], dtype=np.float64).ravel()
            if c.shape not in ((2,), (3,)) or not np.all(np.isfinite(c)):
                raise InputError("<input>", None, f"models[{mid!r}][{pid!r}]",
                                 "expected 2 or 3 finite model coordinates")
            guards.check_coordinates(c[None], f"model {mid}: point", [pid])
            arr[i, :len(c)] = c
        out.append((mid, ids, arr))
    return out


def _sigma_pair(sigma_model) -> tuple[float, float]:
    s = np.atleast_1d(np.asarray(sigma_model, dtype=np.float64))
    if s.shape == (1,):
        s = np.r_[s, s]
    if s.shape != (2,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError("<input>", None, "sigma_model", "expected σ > 0 or a pair (σ_xy, σ_z)")
    return float(s[0]), float(s[1])


# ============================================================================ block layout
class _Block:
    """Index structure of one adjustment: models, points, control state, observation arrays."""

    def __init__(self, models, control, *, method: str, use_centres: bool, centre_prefix: str,
                 weights, sigma_xy: float, sigma_z: float, sigma_centre=None, raw=None):
        self.method = method
        self.axes = _METHOD_AXES[method]
        raw = _as_model_list(models) if raw is None else raw
        need_z = 2 in self.axes
        self.model_ids, self.model_index = [], {}
        om, op, oxyz = [], [], []
        point_ids, pidx = [], {}
        for mid, ids, arr in raw:
            if mid in self.model_index:
                raise InputError("<input>", None, "models", f"duplicate model id {mid!r}")
            keep = [i for i, p in enumerate(ids) if use_centres or not is_centre_id(p, centre_prefix)]
            if len(keep) < _MIN_POINTS[method]:
                raise TooFewPointsError(
                    f"{method} block adjustment: model {mid!r} has {len(keep)} usable point(s), "
                    f"needs at least {_MIN_POINTS[method]}")
            if need_z and np.any(~np.isfinite(arr[keep, 2])):
                raise InputError("<input>", None, f"models[{mid!r}]",
                                 f"{method} block adjustment needs model heights z")
            k = len(self.model_ids)
            self.model_ids.append(mid)
            self.model_index[mid] = k
            for i in keep:
                p = ids[i]
                if p not in pidx:
                    pidx[p] = len(point_ids)
                    point_ids.append(p)
                om.append(k)
                op.append(pidx[p])
                oxyz.append(arr[i])
        self.point_ids, self.point_index = point_ids, pidx
        self.obs_model = np.asarray(om, dtype=np.int64)
        self.obs_point = np.asarray(op, dtype=np.int64)
        self.obs_xyz = np.asarray(oxyz, dtype=np.float64).reshape(-1, 3)
        M, P = len(self.model_ids), len(point_ids)
        self.n_models_of_point = np.bincount(self.obs_point, minlength=P)
        self.is_centre = np.array([is_centre_id(p, centre_prefix) for p in point_ids], dtype=bool)

        # ---- relative weights of the model observations
        self.sigma_xy, self.sigma_z = sigma_xy, sigma_z
        self.sigma_ref = sigma_z if method == "height" else sigma_xy
        self.axis_w = np.array([(self.sigma_ref / sigma_xy) ** 2] * 2 + [(self.sigma_ref / sigma_z) ** 2])
        wobs = np.ones(len(self.obs_model))
        if weights:
            if not isinstance(weights, Mapping):
                raise InputError("<input>", None, "weights",
                                 "expected a mapping model id → w or (model id, point id) → w")
            pos = {(int(self.obs_model[j]), int(self.obs_point[j])): j for j in range(len(wobs))}
            for key, val in weights.items():
                val = float(val)
                if not (np.isfinite(val) and val > 0):
                    raise InputError("<input>", None, f"weights[{key!r}]", "weight must be finite and > 0")
                if key in self.model_index:
                    wobs[self.obs_model == self.model_index[key]] *= val
                elif (isinstance(key, tuple) and len(key) == 2 and key[0] in self.model_index
                      and key[1] in pidx):
                    j = pos.get((self.model_index[key[0]], pidx[key[1]]))
                    if j is None:
                        raise InputError("<input>", None, f"weights[{key!r}]",
                                         "point is not measured in that model")
                    wobs[j] *= val
                else:
                    raise InputError("<input>", None, f"weights[{key!r}]", "unknown model or point")
        self.obs_w = wobs
        self.centre_w = np.ones(3)
        if sigma_centre is not None:
            sc = np.atleast_1d(np.asarray(sigma_centre, dtype=np.float64))
            if sc.shape == (1,):
                sc = np.r_[sc, sc]
            if sc.shape != (2,) or not np.all(np.isfinite(sc)) or np.any(sc <= 0):
                raise InputError("<input>", None, "sigma_centre", "expected σ > 0 or a pair (σ_xy, σ_z)")
            self.centre_w = np.array([sigma_xy, sigma_xy, sigma_z]) ** 2 / sc[[0, 0, 1]] ** 2
        # ---- control
        ctrl = {} if control is None else control
        if not isinstance(ctrl, Mapping):
            raise InputError("<input>", None, "control", "expected a mapping point id → coordinates")
        self.control = {pid: ControlPoint.from_value(pid, v) for pid, v in ctrl.items()}
        self.unused_control = [pid for pid in self.control if pid not in pidx]
        self.known = np.full((P, 3), np.nan)
        self.fixed = np.zeros((P, 3), dtype=bool)
        self.ctrl_w = np.zeros((P, 3))
        self.ctrl_sigma = np.full((P, 3), np.nan)
        for pid, cp in self.control.items():
            if pid not in pidx:
                continue
            i = pidx[pid]
            guards.check_sigma(np.asarray(cp.sigma, float).reshape(1, -1), "control point", [pid], allow_zero=True)
            guards.check_coordinates(np.where(np.isnan(cp.xyz), 0.0, cp.xyz).reshape(1, -1), "control point", [pid])
            for a in self.axes:
                if np.isfinite(cp.xyz[a]):
                    self.known[i, a] = cp.xyz[a]
                    self.ctrl_sigma[i, a] = cp.sigma[a]
                    if cp.sigma[a] == 0:
                        self.fixed[i, a] = True
                    else:
                        self.ctrl_w[i, a] = (self.sigma_ref / cp.sigma[a]) ** 2
        # ---- unknown point coordinates (columns of x2)
        self.col = np.full((P, 3), -1, dtype=np.int64)
        c = 0
        for i in range(P):
            for a in self.axes:
                if not self.fixed[i, a]:
                    self.col[i, a] = c
                    c += 1
        self.u2 = c
        # ---- reductions: object origin (control centroid) and model centroids
        self.origin = np.zeros(3)
        for a in self.axes:
            kv = self.known[:, a]
            if np.any(np.isfinite(kv)):
                self.origin[a] = float(np.nanmean(kv))
        self.centroids = np.zeros((M, 3))
        for k in range(M):
            sel = self.obs_xyz[self.obs_model == k]
            for a in range(3):
                fin = np.isfinite(sel[:, a])
                self.centroids[k, a] = float(sel[fin, a].mean()) if fin.any() else 0.0
        self.pseudo = np.argwhere(self.ctrl_w > 0)          # (n_pseudo, 2): point, axis
        self.kind = []
        for i in range(P):
            if any(np.isfinite(self.known[i, a]) for a in self.axes):
                self.kind.append("control")
            elif self.is_centre[i]:
                self.kind.append("centre")
            elif self.n_models_of_point[i] >= 2:
                self.kind.append("tie")
            else:
                self.kind.append("new")

    # ------------------------------------------------------------------ datum
    def check_datum(self) -> None:
        """Raise :class:`DatumError` if the control cannot fix the datum of the method."""
        need_xy, need_z = _NEED_CONTROL[self.method]
        has_xy = np.isfinite(self.known[:, 0]) & np.isfinite(self.known[:, 1])
        has_z = np.isfinite(self.known[:, 2])
        n_xy, n_z = int(has_xy.sum()), int(has_z.sum())
        missing = []
        if n_xy < need_xy:
            missing.append(f"{need_xy - n_xy} planimetric (X, Y)")
        if n_z < need_z:
            missing.append(f"{need_z - n_z} height (Z)")
        if missing:
            want = " and ".join(s for s in (f"{need_xy} planimetric (X, Y)" if need_xy else "",
                                            f"{need_z} height (Z)" if need_z else "") if s)
            raise DatumError(
                f"{self.method} block adjustment needs at least {want} control points measured in "
                f"the models; found {n_xy} planimetric and {n_z} height control point(s) — missing "
                f"{' and '.join(missing)} control point(s)"
                + (f" (control points not in any model: {self.unused_control})" if self.unused_control else ""))
        # connected parts of the block (models linked by a common, not fully fixed point)
        M = len(self.model_ids)
        parent = list(range(M))

        def find(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        free_pt = ~np.all(self.fixed[:, list(self.axes)], axis=1)
        order = np.argsort(self.obs_point, kind="stable")
        starts = np.r_[0, np.cumsum(self.n_models_of_point)]
        for i in np.flatnonzero(free_pt & (self.n_models_of_point >= 2)):
            ms = self.obs_model[order[starts[i]:starts[i + 1]]]
            for m in ms[1:]:
                ra, rb = find(int(ms[0])), find(int(m))
                if ra != rb:
                    parent[rb] = ra
        roots = np.array([find(k) for k in range(M)])
        if len(np.unique(roots)) == 1:
            return
        for r in np.unique(roots):
            mods = np.flatnonzero(roots == r)
            pts = np.unique(self.obs_point[np.isin(self.obs_model, mods)])
            cxy, cz = int(has_xy[pts].sum()), int(has_z[pts].sum())
            if cxy < need_xy or cz < need_z:
                names = [self.model_ids[k] for k in mods]
                raise DatumError(
                    f"{self.method} block adjustment: models {names} are not connected to the rest of "
                    f"the block by common points and contain {cxy} planimetric and {cz} height "
                    f"control point(s); that part needs at least {need_xy} planimetric and {need_z} "
                    "height control points of its own")

    # ------------------------------------------------------------------ point side of the rows
    def model_rows(self):
        """Row layout of the model observations: (obs index, axis) for every row, axis-minor."""
        na = len(self.axes)
        n = len(self.obs_model)
        obs = np.repeat(np.arange(n), na)
        ax = np.tile(np.array(self.axes), n)
        return obs, ax

    def point_coords(self, x2: np.ndarray) -> np.ndarray:
        """Current (reduced) point coordinates (P, 3): fixed control or the unknowns ``x2``."""
        X = np.where(self.fixed, self.known - self.origin, 0.0)
        free = self.col >= 0
        X[free] = x2[self.col[free]]
        return X


# ============================================================================ solver
def _datum_failure(Ss: np.ndarray, p: int, model_ids, method: str) -> DatumError:
    try:
        w, V = np.linalg.eigh(Ss)
        v = V[:, 0]
        per = np.sqrt((v.reshape(-1, p) ** 2).sum(axis=1))
        weak = [model_ids[k] for k in np.flatnonzero(per > 0.3 * per.max())]
    except np.linalg.LinAlgError:  # pragma: no cover
        weak = []
    return DatumError(
        f"{method} block adjustment: the reduced normal matrix is singular — the datum is not "
        f"fixed or some models are not rigidly connected (neighbouring models need ≥ 2 common "
        f"points in planimetry, ≥ 3 non-collinear common points in the spatial adjustment; "
        f"height control must not be collinear); weakest models: {weak}")


def _solve(J1, J2, l, w, p, model_ids, method, want_cov=True):
    """Weighted LS ``min Σ w (J1 dx1 + J2 dx2 + l)²`` through the seed's reduced normal equations.

    Returns ``dx1, dx2, Q11 (or None), q22 (or None), info``.
    """
    Wd = sp.diags(w)
    JW1 = (J1.T @ Wd).tocsr()
    N11 = (JW1 @ J1).toarray()
    N12 = (JW1 @ J2).tocsr()
    d2 = np.asarray(J2.multiply(J2).T @ w).ravel()
    n1 = JW1 @ l
    n2 = J2.T @ (w * l)
    if np.any(d2 <= 0):  # pragma: no cover - every free coordinate has an equation by construction
        raise DatumError(f"{method} block adjustment: a point coordinate has no observation")
    inv_d2 = 1.0 / d2
    H = (N12 @ sp.diags(inv_d2)).tocsr()
    S = N11 - (H @ N12.T).toarray()
    S = 0.5 * (S + S.T)
    b = -(n1 - H @ n2)
    dg = np.sqrt(np.clip(np.diag(S), 0.0, None))
    if np.any(dg <= 1e-300):
        k = int(np.flatnonzero(dg <= 1e-300)[0]) // p
        raise DatumError(f"{method} block adjustment: the parameters of model {model_ids[k]!r} are "
                         "not determined by the observations")
    Ss = S / np.outer(dg, dg)
    if not (np.all(np.isfinite(Ss)) and np.all(np.isfinite(b))):
        raise IllConditionedError(f"{method} block adjustment: the reduced normal equations are not finite "
                                  "(coordinates or weights out of range)")
    try:
        cf = scipy.linalg.cho_factor(Ss, lower=True)
    except np.linalg.LinAlgError:
        raise _datum_failure(Ss, p, model_ids, method) from None
    piv = np.diag(cf[0]) ** 2
    if piv.min() < PIVOT_TOL:
        raise _datum_failure(Ss, p, model_ids, method)
    dx1 = scipy.linalg.cho_solve(cf, b / dg) / dg
    dx2 = -(n2 + N12.T @ dx1) * inv_d2
    Q11 = q22 = None
    if want_cov:
        Q11 = scipy.linalg.cho_solve(cf, np.eye(len(dg))) / np.outer(dg, dg)
        Q11 = 0.5 * (Q11 + Q11.T)
        q22 = inv_d2.copy()
        u2 = J2.shape[1]
        for s in range(0, u2, 2000):
            Hc = H[:, s:s + 2000].toarray()
            q22[s:s + 2000] += np.einsum("ij,ij->j", Hc, Q11 @ Hc)
    M = N11.shape[0] // p
    in_block = np.kron(np.eye(M, dtype=bool), np.ones((p, p), dtype=bool))
    off_block = float(np.abs(N11[~in_block]).max()) if M > 1 else 0.0
    nd = np.abs(N11[in_block & ~np.eye(N11.shape[0], dtype=bool)])
    diag_ok = bool(nd.max() <= 1e-9 * np.abs(np.diag(N11)).max()) if nd.size else True
    info = {
        "N11_shape": list(N11.shape), "N12_shape": list(N12.shape), "N22_shape": [len(d2), len(d2)],
        "N11_block_size": p, "N11_block_diagonal": bool(off_block == 0.0),
        "N11_blocks_diagonal": bool(diag_ok), "N22_diagonal": True,
        "reduced_system_size": int(S.shape[0]),
    }
    return dx1, dx2, Q11, q22, info


# ============================================================================ results
@dataclass
class BlockPoint:
    """An adjusted point of a block adjustment.

    Attributes
    ----------
    id : hashable
    xyz : ndarray, shape (3,)
        Adjusted ``(X, Y, Z)``; NaN on the axes the method does not determine (Z of a
        planimetric adjustment, X, Y of a height adjustment).
    std : ndarray, shape (3,)
        Standard deviations ``σ0 · sqrt(Q_ii)``; 0 for fixed control, NaN where not determined
        or when the redundancy is 0.
    kind : {"control", "tie", "new", "centre"}
        ``control``: a control coordinate on at least one axis of the method; ``centre``: a
        projection centre; ``tie``: measured in ≥ 2 models; ``new``: in one model only.
    n_models : int
        Number of models in which the point was measured.
    """

    id: object
    xyz: np.ndarray
    std: np.ndarray
    kind: str
    n_models: int

    def to_dict(self) -> dict:
        """JSON-serialisable form (NaN → None)."""
        return {"id": _jid(self.id), "kind": self.kind, "n_models": int(self.n_models),
                **{a: _f(v) for a, v in zip(_AXES, self.xyz)},
                **{"s" + a: _f(v) for a, v in zip(_AXES, self.std)}}


@dataclass
class BlockResult:
    """Result of a planimetric, height or spatial block adjustment by independent models.

    Attributes
    ----------
    method : {"planimetric", "height", "spatial"}
    model_ids : list
    param_names : tuple of str
        Names of the per-model parameters in the seed's form: planimetric ``a, b, c, d`` (+
        derived ``m, kappa``), height ``Z0, domega, dphi``, spatial
        ``X0, Y0, Z0, m, omega, phi, kappa`` (angles in radians).
    params : dict
        model id → {name: value}.
    params_std : dict or None
        model id → {name: σ}; None when the redundancy is 0.
    points : dict
        point id → :class:`BlockPoint` for every point measured in the models.
    residuals : dict
        (model id, point id) → ndarray (3,) ``v = T_k(x) − X`` (NaN on axes not adjusted).
    control_residuals : dict
        point id → ndarray (3,) ``X̂ − X_survey`` of the weighted control coordinates (NaN
        elsewhere).
    n_unknowns, n_model_unknowns, n_point_unknowns : int
    n_observations, n_model_observations, n_control_observations : int
    redundancy : int
        ``n_observations − n_unknowns``.
    sigma0 : float or None
        ``sqrt(vᵀPv / r)`` in object units (estimates ``sigma0_apriori``); None when r = 0.
    sigma0_apriori : float
        The ``sigma_model`` used as unit weight.
    rms : tuple
        RMS of the model residuals per axis (None for an axis not adjusted).
    iterations : int
    converged : bool
    normal_structure : dict
        Shapes of ``D1 (N11)``, ``N (N12)``, ``D2 (N22)`` and whether they have the seed's
        (block-)diagonal structure.
    unused_control : list
        Control point ids that no model contains.
    centroids : dict
        model id → (3,) model-space reduction point (centroid of its points).
    extras : dict
        Method specific values (height: ``m``, ``kappa`` used and the model-centre heights ``Zc``).
    """

    method: str
    model_ids: list
    param_names: tuple
    params: dict
    params_std: dict | None
    points: dict
    residuals: dict
    control_residuals: dict
    n_unknowns: int
    n_model_unknowns: int
    n_point_unknowns: int
    n_observations: int
    n_model_observations: int
    n_control_observations: int
    redundancy: int
    sigma0: float | None
    sigma0_apriori: float
    rms: tuple
    iterations: int = 1
    converged: bool = True
    normal_structure: dict = field(default_factory=dict)
    unused_control: list = field(default_factory=list)
    centroids: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    def point_array(self, ids) -> np.ndarray:
        """Adjusted coordinates ``(len(ids), 3)`` of the given point ids."""
        return np.array([self.points[i].xyz for i in ids])

    def residual_table(self) -> list[dict]:
        """Residuals as rows ``{"model", "point", "vX", "vY", "vZ"}`` (None where not adjusted)."""
        return [{"model": _jid(m), "point": _jid(p), **{"v" + a: _f(x) for a, x in zip(_AXES, v)}}
                for (m, p), v in self.residuals.items()]

    def to_dict(self) -> dict:
        """JSON-serialisable summary (angles in radians ``*`` and degrees ``*_deg``)."""
        def pdict(d):
            out = {}
            for n, v in d.items():
                out[n] = _f(v)
                if n in _ANGLE_NAMES:
                    out[n + "_deg"] = _f(np.degrees(v)) if v is not None else None
            return out
        return {
            "method": self.method,
            "models": [_jid(m) for m in self.model_ids],
            "param_names": list(self.param_names),
            "params": {str(m): pdict(p) for m, p in self.params.items()},
            "params_std": None if self.params_std is None else
            {str(m): pdict(p) for m, p in self.params_std.items()},
            "points": [pt.to_dict() for pt in self.points.values()],
            "residuals": self.residual_table(),
            "control_residuals": [{"point": _jid(p), **{"v" + a: _f(x) for a, x in zip(_AXES, v)}}
                                  for p, v in self.control_residuals.items()],
            "n_unknowns": self.n_unknowns, "n_model_unknowns": self.n_model_unknowns,
            "n_point_unknowns": self.n_point_unknowns, "n_observations": self.n_observations,
            "n_model_observations": self.n_model_observations,
            "n_control_observations": self.n_control_observations,
            "redundancy": self.redundancy, "sigma0": _f(self.sigma0),
            "sigma0_apriori": _f(self.sigma0_apriori),
            "rms": {a: _f(r) for a, r in zip(_AXES, self.rms)},
            "iterations": int(self.iterations), "converged": bool(self.converged),
            "normal_structure": dict(self.normal_structure),
            "unused_control": [_jid(p) for p in self.unused_control],
        }


@dataclass
class IteratedBlockResult:
    """Result of :func:`iterate_planimetric_height`.

    Attributes
    ----------
    planimetric, height : BlockResult
        The last planimetric and height adjustments (on the levelled models).
    points : dict
        point id → :class:`BlockPoint` with X, Y from ``planimetric`` and Z from ``height``.
    models : dict
        model id → {"X0", "Y0", "Z0", "m", "omega", "phi", "kappa"}: the equivalent spatial
        similarity of the *original* model coordinates (angles in radians).
    iterations : int
    converged : bool
    history : list of dict
        Per iteration the largest change of an adjusted coordinate (``max_point_change``, inf in
        the first iteration) and the largest displacement that the tilt correction caused
        (``max_tilt_displacement``), both in object units.
    corrected_models : dict
        model id → {point id: (3,)}: the levelled model coordinates after the last correction.
    """

    planimetric: BlockResult
    height: BlockResult
    points: dict
    models: dict
    iterations: int
    converged: bool
    history: list
    corrected_models: dict

    def point_array(self, ids) -> np.ndarray:
        """Adjusted ``(len(ids), 3)`` coordinates."""
        return np.array([self.points[i].xyz for i in ids])

    def to_dict(self) -> dict:
        """JSON-serialisable summary."""
        mods = {}
        for m, p in self.models.items():
            d = {n: _f(v) for n, v in p.items()}
            for n in ("omega", "phi", "kappa"):
                d[n + "_deg"] = _f(np.degrees(p[n]))
            mods[str(m)] = d
        return {
            "method": "planimetric+height", "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "history": [{k: _f(v) if isinstance(v, float) else v for k, v in h.items()} for h in self.history],
            "models": mods, "points": [pt.to_dict() for pt in self.points.values()],
            "planimetric": self.planimetric.to_dict(), "height": self.height.to_dict(),
        }


_ANGLE_NAMES = ("kappa", "omega", "phi", "domega", "dphi")


def _f(v):
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def _jid(i):
    if isinstance(i, (str, int, np.integer)) and not isinstance(i, bool):
        return int(i) if isinstance(i, np.integer) else i
    return str(i)


def _finish(blk: _Block, x1, x2, Q11, q22, v_model, v_pseudo, w_all, params, params_std, names,
            p, info, iterations=1, converged=True, extras=None) -> BlockResult:
    """Statistics and result object common to the three methods."""
    n_mod = v_model.size
    n_pse = v_pseudo.size
    u1, u2 = x1.size, blk.u2
    n = n_mod + n_pse
    r = n - u1 - u2
    vall = np.r_[v_model.ravel(), v_pseudo]
    vtpv = float(np.sum(w_all * vall * vall))
    sigma0 = float(np.sqrt(vtpv / r)) if r > 0 else None
    X = blk.point_coords(x2) + blk.origin
    P = len(blk.point_ids)
    std = np.full((P, 3), np.nan)
    for a in blk.axes:
        std[blk.fixed[:, a], a] = 0.0
        free = blk.col[:, a] >= 0
        if sigma0 is not None and q22 is not None:
            std[free, a] = sigma0 * np.sqrt(np.maximum(q22[blk.col[free, a]], 0.0))
    mask = np.zeros(3, dtype=bool)
    mask[list(blk.axes)] = True
    X[:, ~mask] = np.nan
    points = {pid: BlockPoint(pid, X[i].copy(), std[i].copy(), blk.kind[i], int(blk.n_models_of_point[i]))
              for i, pid in enumerate(blk.point_ids)}
    res = {}
    for j in range(len(blk.obs_model)):
        v = np.full(3, np.nan)
        v[list(blk.axes)] = v_model[j]
        res[(blk.model_ids[blk.obs_model[j]], blk.point_ids[blk.obs_point[j]])] = v
    cres = {}
    for (i, a), vv in zip(blk.pseudo, v_pseudo):
        pid = blk.point_ids[i]
        cres.setdefault(pid, np.full(3, np.nan))[a] = vv
    rms = [None, None, None]
    for j, a in enumerate(blk.axes):
        rms[a] = float(np.sqrt(np.mean(v_model[:, j] ** 2))) if len(v_model) else None
    return BlockResult(
        method=blk.method, model_ids=list(blk.model_ids), param_names=tuple(names), params=params,
        params_std=params_std if sigma0 is not None else None, points=points, residuals=res,
        control_residuals=cres, n_unknowns=u1 + u2, n_model_unknowns=u1, n_point_unknowns=u2,
        n_observations=n, n_model_observations=n_mod, n_control_observations=n_pse, redundancy=r,
        sigma0=sigma0, sigma0_apriori=blk.sigma_ref, rms=tuple(rms), iterations=iterations,
        converged=converged, normal_structure=info, unused_control=list(blk.unused_control),
        centroids={m: blk.centroids[k].copy() for k, m in enumerate(blk.model_ids)},
        extras=extras or {})


def _assemble(blk: _Block, pred: np.ndarray, J1: sp.csr_matrix, X: np.ndarray):
    """Full design for the current state.

    ``pred`` (n_obs, n_axes) are the transformed model points (reduced object units), ``J1`` their
    derivatives w.r.t. the model parameters (rows axis-minor), ``X`` (P, 3) the current reduced
    point coordinates.  Returns ``J1_full, J2, l, w, v_model, v_pseudo``.
    """
    obs, ax = blk.model_rows()
    pts = blk.obs_point[obs]
    nrow_m = len(obs)
    v_model = pred.ravel() - X[pts, ax]
    npse = len(blk.pseudo)
    if npse:
        pi, pa = blk.pseudo[:, 0], blk.pseudo[:, 1]
        v_pseudo = X[pi, pa] - (blk.known[pi, pa] - blk.origin[pa])
    else:
        pi = pa = np.zeros(0, dtype=np.int64)
        v_pseudo = np.zeros(0)
    cols = blk.col[pts, ax]
    free = cols >= 0
    r2 = np.r_[np.flatnonzero(free), nrow_m + np.arange(npse)]
    c2 = np.r_[cols[free], blk.col[pi, pa]]
    v2 = np.r_[-np.ones(int(free.sum())), np.ones(npse)]
    J2 = sp.csr_matrix((v2, (r2, c2)), shape=(nrow_m + npse, blk.u2))
    J1f = sp.vstack([J1, sp.csr_matrix((npse, J1.shape[1]))]).tocsr()
    wc = np.where(blk.is_centre[pts], blk.centre_w[ax], 1.0)
    w = np.r_[blk.obs_w[obs] * blk.axis_w[ax] * wc, blk.ctrl_w[pi, pa]]
    l = np.r_[v_model, v_pseudo]
    return J1f, J2, l, w, v_model.reshape(pred.shape), v_pseudo


def _initial_points(blk: _Block, T_obs: np.ndarray) -> np.ndarray:
    """Initial unknowns ``x2`` from transformed model points ``T_obs`` (n_obs, 3) in reduced units."""
    P = len(blk.point_ids)
    s = np.zeros((P, 3))
    np.add.at(s, blk.obs_point, T_obs)
    mean = s / np.maximum(blk.n_models_of_point, 1)[:, None]
    x2 = np.zeros(blk.u2)
    for a in blk.axes:
        free = blk.col[:, a] >= 0
        val = np.where(np.isfinite(blk.known[:, a]), blk.known[:, a] - blk.origin[a], mean[:, a])
        x2[blk.col[free, a]] = val[free]
    return x2


# ============================================================================ planimetric
def planimetric_block_adjustment(models, control, *, weights=None, sigma_model: float = 1.0,
                                 use_centres: bool = False,
                                 centre_prefix: str = CENTRE_PREFIX) -> BlockResult:
    """Planimetric block adjustment by independent models (seed 880-915).

    Per model ``k`` the chained plane similarity of seed 884-888 (the seed's notation, with
    ``c, d`` its ``X0, Y0``)::

        X = a x − b y + c,   Y = b x + a y + d,   a = m cos K, b = m sin K

    Every model point gives the two linear observation equations of seed 890-897,
    ``v = (a x − b y + c, b x + a y + d) − (X, Y)``, where ``(X, Y)`` are fixed or weighted control
    coordinates or unknowns (tie / new points).  Least squares through the reduced normal
    equations of seed 899 (module docstring); the solution is exact in one step.

    Parameters
    ----------
    models : mapping or sequence
        model id → {point id → (x, y[, z])} model coordinates (a sequence: ids 0, 1, …).
        Projection centres (ids ``"PC:<image>"``) are skipped unless ``use_centres``.
    control : mapping
        point id → ``(X, Y, Z)``, ``(X, Y, Z, σ)`` or ``(X, Y, Z, σX, σY, σZ)`` (see
        :meth:`ControlPoint.from_value`); σ = 0 fixed, None/NaN axis not surveyed.  Only control
        with X and Y is used here.
    weights : mapping, optional
        Relative weights of model observations: model id → w (all its points) and/or
        (model id, point id) → w.  Default 1.
    sigma_model : float
        A-priori σ of a model coordinate transformed to object units (the unit weight); control
        weights are ``(sigma_model / σ)²``.
    use_centres : bool
        Include the projection centres as tie points (their planimetry is biased by ``H · tilt``
        unless the models were levelled first, see :func:`iterate_planimetric_height`).
    centre_prefix : str

    Returns
    -------
    BlockResult
        ``params`` per model ``a, b, c, d, m, kappa`` (kappa in radians) with σ; adjusted points
        (X, Y) with σ; residuals per model point; unknown/observation counts and redundancy
        (seed 903-915: 26 unknowns, 32 observations, 6 redundant for its 4-model example).

    Raises
    ------
    TooFewPointsError
        A model with fewer than 2 points.
    DatumError
        Fewer than 2 planimetric control points (overall or in a separate part of the block), or
        a singular reduced normal matrix (models not rigidly connected).
    InputError
        Malformed models, control or weights.
    """
    return _planimetric(_as_model_list(models), control, weights, sigma_model, use_centres, centre_prefix)


def _planimetric(raw, control, weights, sigma_model, use_centres, centre_prefix) -> BlockResult:
    sxy, _ = _sigma_pair(sigma_model)
    blk = _Block(None, control, method="planimetric", use_centres=use_centres,
                 centre_prefix=centre_prefix, weights=weights, sigma_xy=sxy, sigma_z=sxy, raw=raw)
    blk.check_datum()
    M = len(blk.model_ids)
    mi = blk.obs_model
    n = len(mi)
    xc = blk.obs_xyz[:, 0] - blk.centroids[mi, 0]
    yc = blk.obs_xyz[:, 1] - blk.centroids[mi, 1]
    rX, rY = 2 * np.arange(n), 2 * np.arange(n) + 1
    base = 4 * mi
    rows = np.r_[rX, rX, rX, rY, rY, rY]
    cols = np.r_[base, base + 1, base + 2, base, base + 1, base + 3]
    vals = np.r_[xc, -yc, np.ones(n), yc, xc, np.ones(n)]
    J1 = sp.csr_matrix((vals, (rows, cols)), shape=(2 * n, 4 * M))
    X = blk.point_coords(np.zeros(blk.u2))
    J1f, J2, l, w, _, _ = _assemble(blk, np.zeros((n, 2)), J1, X)
    dx1, dx2, Q11, q22, info = _solve(J1f, J2, l, w, 4, blk.model_ids, "planimetric")
    # exact residuals at the solution (linear model)
    th = dx1.reshape(M, 4)
    pred = np.c_[th[mi, 0] * xc - th[mi, 1] * yc + th[mi, 2], th[mi, 1] * xc + th[mi, 0] * yc + th[mi, 3]]
    X = blk.point_coords(dx2)
    _, _, _, w, v_model, v_pseudo = _assemble(blk, pred, J1, X)
    # seed form: c, d at the model origin (plus the object origin), derived m, κ
    names = ("a", "b", "c", "d", "m", "kappa")
    params, pstd = {}, {}
    r = len(w) - 4 * M - blk.u2
    s0 = float(np.sqrt(np.sum(w * np.r_[v_model.ravel(), v_pseudo] ** 2) / r)) if r > 0 else None
    for k, mid in enumerate(blk.model_ids):
        a, b, c1, d1 = th[k]
        x0, y0 = blk.centroids[k, :2]
        m = float(np.hypot(a, b))
        vals = [a, b, blk.origin[0] + c1 - a * x0 + b * y0, blk.origin[1] + d1 - b * x0 - a * y0,
                m, float(np.arctan2(b, a))]
        params[mid] = {nm: float(v) for nm, v in zip(names, vals)}
        J = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [-x0, y0, 1, 0], [-y0, -x0, 0, 1],
                      [a / m, b / m, 0, 0], [-b / m ** 2, a / m ** 2, 0, 0]])
        if s0 is not None:
            C = s0 ** 2 * J @ Q11[4 * k:4 * k + 4, 4 * k:4 * k + 4] @ J.T
            pstd[mid] = {nm: float(np.sqrt(max(C[i, i], 0.0))) for i, nm in enumerate(names)}
    return _finish(blk, dx1, dx2, Q11, q22, v_model, v_pseudo, w, params, pstd, names, 4, info)


# ============================================================================ height
def height_block_adjustment(models, control, *, planimetric: BlockResult | None = None,
                            weights=None, sigma_model: float = 1.0, use_centres: bool = False,
                            centre_prefix: str = CENTRE_PREFIX) -> BlockResult:
    """Height block adjustment by independent models (seed 917-928).

    The third row of the spatial similarity with the linearised rotation of seed 876-878 (tilts
    ``dω``, ``dφ`` about the object X and Y axes, applied after κ; it is the first-order form of
    ``Rx(dω) Ry(dφ) Rz(κ)`` of :mod:`engine.geometry.rotation`) gives, with ``m`` and ``κ`` taken from the
    planimetric adjustment, the linear equation of seed 926::

        Z + v_Z = Z0 + (Y − Y0) dω − (X − X0) dφ + m z

    ``(X, Y)`` is the model point transformed by the planimetric similarity and ``(X0, Y0)`` the
    object position of the model origin (``c, d``).  Unknowns per model ``Z0, dω, dφ``; heights of
    tie / new points unknown; height control fixed or weighted.  Internally the rotation is
    taken about the model centroid ``(Xc, Yc, Zc)``, ``Z0 = Zc − m z̄ − (Yc − Y0) dω + (Xc − X0) dφ``.

    Parameters
    ----------
    models, control, weights, use_centres, centre_prefix
        As in :func:`planimetric_block_adjustment`; only control with Z is used here.
    planimetric : BlockResult, optional
        A planimetric adjustment of the same models supplying ``a, b, c, d`` (hence ``m``, ``κ``
        and the object planimetry, seed 924: "approximate values m0, κ0 from the planimetric
        adjustment").  Default: run :func:`planimetric_block_adjustment` with the same options
        but without the projection centres (their planimetry is biased by ``H · tilt`` in
        unlevelled models; the centres' object X, Y are still obtained from each model's
        similarity, so ``use_centres`` works here either way).
    sigma_model : float
        A-priori σ of a model height in object units (the unit weight).

    Returns
    -------
    BlockResult
        ``params`` per model ``Z0, domega, dphi`` (radians) with σ; point heights with σ;
        ``extras`` holds ``m``, ``kappa`` used and ``Zc`` (height of each model centroid).

    Raises
    ------
    TooFewPointsError
        A model with fewer than 3 points.
    DatumError
        Fewer than 3 height control points, or a singular system (e.g. collinear height control).
    """
    return _height(_as_model_list(models), control, planimetric, weights, sigma_model, use_centres,
                   centre_prefix)


def _height(raw, control, planimetric, weights, sigma_model, use_centres, centre_prefix) -> BlockResult:
    _, sz = _sigma_pair(sigma_model)
    blk = _Block(None, control, method="height", use_centres=use_centres,
                 centre_prefix=centre_prefix, weights=weights, sigma_xy=sz, sigma_z=sz, raw=raw)
    if planimetric is None:
        planimetric = _planimetric(raw, control, weights, sz, False, centre_prefix)
    missing = [m for m in blk.model_ids if m not in planimetric.params]
    if missing:
        raise InputError("<input>", None, "planimetric", f"no planimetric parameters for models {missing}")
    blk.check_datum()
    M = len(blk.model_ids)
    mi = blk.obs_model
    n = len(mi)
    abcd = np.array([[planimetric.params[m][k] for k in "abcd"] for m in blk.model_ids])
    a, b, c, d = (abcd[mi, j] for j in range(4))
    x, y, z = blk.obs_xyz.T
    Xp, Yp = a * x - b * y + c, b * x + a * y + d
    cen = blk.centroids
    A, B, C, D = abcd.T
    Xc, Yc = A * cen[:, 0] - B * cen[:, 1] + C, B * cen[:, 0] + A * cen[:, 1] + D
    mk = np.hypot(A, B)
    dX, dY = Xp - Xc[mi], Yp - Yc[mi]
    rows = np.r_[np.arange(n), np.arange(n), np.arange(n)]
    cols = np.r_[3 * mi, 3 * mi + 1, 3 * mi + 2]
    J1 = sp.csr_matrix((np.r_[np.ones(n), dY, -dX], (rows, cols)), shape=(n, 3 * M))
    const = (mk[mi] * (z - cen[mi, 2]))[:, None]
    X = blk.point_coords(np.zeros(blk.u2))
    J1f, J2, l, w, _, _ = _assemble(blk, const, J1, X)
    dx1, dx2, Q11, q22, info = _solve(J1f, J2, l, w, 3, blk.model_ids, "height")
    th = dx1.reshape(M, 3)
    pred = const + (J1 @ dx1)[:, None]
    X = blk.point_coords(dx2)
    _, _, _, w, v_model, v_pseudo = _assemble(blk, pred, J1, X)
    r = len(w) - 3 * M - blk.u2
    s0 = float(np.sqrt(np.sum(w * np.r_[v_model.ravel(), v_pseudo] ** 2) / r)) if r > 0 else None
    names = ("Z0", "domega", "dphi")
    params, pstd, Zc_all = {}, {}, {}
    for k, mid in enumerate(blk.model_ids):
        zc, dw, dp = th[k]
        Zc = blk.origin[2] + zc
        ex, ey = Xc[k] - C[k], Yc[k] - D[k]
        Z0 = Zc - mk[k] * cen[k, 2] - ey * dw + ex * dp
        params[mid] = {"Z0": float(Z0), "domega": float(dw), "dphi": float(dp)}
        Zc_all[mid] = float(Zc)
        if s0 is not None:
            J = np.array([[1.0, -ey, ex], [0, 1, 0], [0, 0, 1]])
            Cv = s0 ** 2 * J @ Q11[3 * k:3 * k + 3, 3 * k:3 * k + 3] @ J.T
            pstd[mid] = {nm: float(np.sqrt(max(Cv[i, i], 0.0))) for i, nm in enumerate(names)}
    extras = {"m": {m: float(mk[k]) for k, m in enumerate(blk.model_ids)},
              "kappa": {m: float(np.arctan2(B[k], A[k])) for k, m in enumerate(blk.model_ids)},
              "Zc": Zc_all}
    return _finish(blk, dx1, dx2, Q11, q22, v_model, v_pseudo, w, params, pstd, names, 3, info,
                   extras=extras)


# ============================================================================ iteration
def iterate_planimetric_height(models, control, max_iter: int = 20, tol: float = 1e-4, *,
                               weights=None, sigma_model=1.0, use_centres: bool = True,
                               centres_in_planimetry: bool = False,
                               centre_prefix: str = CENTRE_PREFIX) -> IteratedBlockResult:
    """Alternate planimetric and height block adjustment until the models are level (PAT-M43).

    Each iteration (seed 917-928: the height adjustment uses ``m``, ``κ`` of the planimetric one):

    1. :func:`planimetric_block_adjustment` on the current model coordinates;
    2. :func:`height_block_adjustment` with that planimetry → ``Z0, dω, dφ`` per model;
    3. every model is rotated about its centroid ``c`` by the adjusted tilts, in model space
       ``x ← c + Rz(κ)ᵀ Rx(dω) Ry(dφ) Rz(κ) (x − c)``, so that the next planimetric step sees
       levelled models (the tilt moves a point by ≈ ``Δz · tilt`` in planimetry).

    It stops when no adjusted coordinate changed by more than ``tol`` and no tilt correction
    moved a model point by more than ``tol``.

    Projection centres (``use_centres``) take part in the *height* step, where they stabilise the
    heights along a strip (seed 872).  They are kept out of the planimetric step by default:

    * before levelling their planimetry is off by ``H · tilt`` (26 m for H = 1500 m, 1°);
    * a planimetric error ``δ`` of a centre changes the scale ``m`` of its models by ≈ ``δ / b``,
      which the next height step multiplies by the centre's height ``H``: a loop gain of order
      ``H / b``.  With a weak height geometry (consecutive models joined along one line of tie
      points, height control only at the strip ends) the alternation then diverges (observed in
      the tests); with a height-control chain it converges;
    * the separated method cannot use the centres' planimetry to determine the tilts — which is
      what makes them valuable in :func:`spatial_block_adjustment` — so including them gains
      little.

    ``centres_in_planimetry=True`` adds them to the planimetric step from the second iteration on.
    Without them the projection centres get heights only (X, Y reported as NaN).

    Parameters
    ----------
    models, control, weights, centre_prefix
        As in :func:`planimetric_block_adjustment`.  Needs ≥ 2 planimetric and ≥ 3 height
        control points.
    max_iter : int
    tol : float
        Convergence threshold in object units.
    sigma_model : float or (float, float)
        σ of a model coordinate in planimetry and height (``(σ_xy, σ_z)``).
    use_centres : bool
        Use the projection centres as tie points in the height step (default True).
    centres_in_planimetry : bool
        Also use them in the planimetric step from the second iteration on (see above).

    Returns
    -------
    IteratedBlockResult
        ``converged`` is False when ``max_iter`` was reached (the history shows the behaviour).

    Raises
    ------
    ConvergenceError
        The corrections became non-finite (diverging iteration).
    """
    return _iterate(_as_model_list(models), control, max_iter, tol, weights, sigma_model, use_centres,
                    centres_in_planimetry, centre_prefix)


def _iterate(raw, control, max_iter, tol, weights, sigma_model, use_centres, centres_in_planimetry,
             centre_prefix) -> IteratedBlockResult:
    sxy, sz = _sigma_pair(sigma_model)
    cur = [(mid, ids, arr.copy()) for mid, ids, arr in raw]
    Aacc = {mid: np.eye(3) for mid, _, _ in raw}
    tacc = {mid: np.zeros(3) for mid, _, _ in raw}
    prev = None
    history = []
    converged = False
    it = 0
    P = H = None
    for it in range(1, int(max_iter) + 1):
        P = _planimetric(cur, control, weights, sxy, use_centres and centres_in_planimetry and it > 1,
                         centre_prefix)
        H = _height(cur, control, P, weights, sz, use_centres, centre_prefix)
        tilt_disp = 0.0
        new = []
        for mid, ids, arr in cur:
            kap = P.params[mid]["kappa"]
            dw, dp = H.params[mid]["domega"], H.params[mid]["dphi"]
            if not (np.isfinite(dw) and np.isfinite(dp)):
                raise ConvergenceError("planimetric/height iteration: non-finite tilt corrections")
            c = H.centroids[mid]
            Rk = rot_z(kap)
            Q = Rk.T @ rot_x(dw) @ rot_y(dp) @ Rk
            arr2 = arr.copy()
            fin = np.all(np.isfinite(arr), axis=1)
            arr2[fin] = c + (arr[fin] - c) @ Q.T
            tilt_disp = max(tilt_disp, P.params[mid]["m"] * float(np.max(np.abs(arr2[fin] - arr[fin]))))
            Aacc[mid] = Q @ Aacc[mid]
            tacc[mid] = c + Q @ (tacc[mid] - c)
            new.append((mid, ids, arr2))
        cur = new
        pts = _combine_points(P, H)
        if prev is None:
            change = float("inf")
        else:
            common = [p for p in pts if p in prev]
            dif = np.array([pts[p].xyz - prev[p].xyz for p in common]).reshape(-1, 3)
            change = float(np.nanmax(np.abs(dif))) if dif.size else 0.0
        if not np.isfinite(tilt_disp) or (prev is not None and not np.isfinite(change)):
            raise ConvergenceError("planimetric/height iteration diverged")
        history.append({"iteration": it, "max_point_change": change, "max_tilt_displacement": tilt_disp})
        prev = pts
        if change <= tol and tilt_disp <= tol:
            converged = True
            break
    # equivalent spatial similarity of the original model coordinates
    mods = {}
    for mid, _, _ in raw:
        pp = P.params[mid]
        kap, m = pp["kappa"], pp["m"]
        c = H.centroids[mid]
        X0f = np.array([pp["c"], pp["d"], H.extras["Zc"][mid] - m * c[2]])
        Rk = rot_z(kap)
        R = Rk @ Aacc[mid]
        X0 = X0f + m * Rk @ tacc[mid]
        om, ph, ka = opk_from_matrix(R)
        mods[mid] = {"X0": float(X0[0]), "Y0": float(X0[1]), "Z0": float(X0[2]), "m": float(m),
                     "omega": om, "phi": ph, "kappa": ka}
    corrected = {mid: {p: arr[i].copy() for i, p in enumerate(ids)} for mid, ids, arr in cur}
    return IteratedBlockResult(planimetric=P, height=H, points=_combine_points(P, H), models=mods,
                               iterations=it, converged=converged, history=history,
                               corrected_models=corrected)


def _combine_points(P: BlockResult, H: BlockResult) -> dict:
    out = {}
    for pid in list(P.points) + [q for q in H.points if q not in P.points]:
        a, b = P.points.get(pid), H.points.get(pid)
        xyz = np.full(3, np.nan)
        std = np.full(3, np.nan)
        if a is not None:
            xyz[:2], std[:2] = a.xyz[:2], a.std[:2]
        if b is not None:
            xyz[2], std[2] = b.xyz[2], b.std[2]
        kinds = [p.kind for p in (a, b) if p is not None]
        kind = "control" if "control" in kinds else kinds[-1]
        out[pid] = BlockPoint(pid, xyz, std, kind, max(p.n_models for p in (a, b) if p is not None))
    return out


# ============================================================================ spatial
def _chain_initial(blk: _Block):
    """Initial (X0, m, R) per model by chaining 3D similarities, then one similarity to control.

    Returns a list of ``(X0, m, R)`` (absolute object units) or None if the chain breaks.
    """
    M, P = len(blk.model_ids), len(blk.point_ids)
    per = [np.flatnonzero(blk.obs_model == k) for k in range(M)]
    shared = np.array([np.sum(blk.n_models_of_point[blk.obs_point[j]] >= 2) for j in per])
    s = np.zeros((P, 3))
    cnt = np.zeros(P)
    T = [None] * M
    k0 = int(np.argmax(shared))
    T[k0] = (np.zeros(3), 1.0, np.eye(3))
    np.add.at(s, blk.obs_point[per[k0]], blk.obs_xyz[per[k0]])
    np.add.at(cnt, blk.obs_point[per[k0]], 1)
    todo = set(range(M)) - {k0}
    while todo:
        order = sorted(todo, key=lambda k: -int(np.sum(cnt[blk.obs_point[per[k]]] > 0)))
        done = False
        for k in order:
            pk = blk.obs_point[per[k]]
            com = cnt[pk] > 0
            if com.sum() < 3:
                break
            try:
                X0, m, R = similarity_closed_form(blk.obs_xyz[per[k]][com], s[pk[com]] / cnt[pk[com], None])
            except (DegenerateGeometryError,):
                continue
            T[k] = (X0, m, R)
            np.add.at(s, pk, X0 + m * blk.obs_xyz[per[k]] @ R.T)
            np.add.at(cnt, pk, 1)
            todo.discard(k)
            done = True
            break
        if not done:
            return None
    free = s / np.maximum(cnt, 1)[:, None]
    has = np.isfinite(blk.known)
    use = has.any(axis=1)
    try:
        t = fit_similarity3d(free[use], np.where(has[use], blk.known[use], np.nan), has[use].astype(float))
    except DegenerateGeometryError:
        return None
    Rc, mc, X0c = t.rotation, t.m, t.X0
    return [(X0c + mc * Rc @ X0k, mc * mk, Rc @ Rk) for X0k, mk, Rk in T]


def _spatial_design(blk: _Block, th: np.ndarray):
    """Transformed points (n, 3) and sparse Jacobian (3n, 7M) of ``T + m R (x − c)``."""
    mi = blk.obs_model
    n = len(mi)
    M = len(blk.model_ids)
    xc = blk.obs_xyz - blk.centroids[mi]
    Rs = np.array([matrix_from_opk(*th[k, 4:7]) for k in range(M)])
    dRs = np.array([opk_derivatives(*th[k, 4:7]) for k in range(M)])  # (M, 3, 3, 3)
    Rx_ = np.einsum("nij,nj->ni", Rs[mi], xc)
    m = th[mi, 3]
    pred = th[mi, 0:3] + m[:, None] * Rx_
    dang = np.einsum("nkij,nj->nki", dRs[mi], xc) * m[:, None, None]  # (n, 3 angles, 3 axes)
    rows, cols, vals = [], [], []
    for a in range(3):
        r = 3 * np.arange(n) + a
        rows += [r, r, r, r, r]
        cols += [7 * mi + a, 7 * mi + 3, 7 * mi + 4, 7 * mi + 5, 7 * mi + 6]
        vals += [np.ones(n), Rx_[:, a], dang[:, 0, a], dang[:, 1, a], dang[:, 2, a]]
    J1 = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(3 * n, 7 * M))
    return pred, J1


def spatial_block_adjustment(models, control, *, weights=None, sigma_model=1.0,
                             sigma_centre: float | None = None, use_centres: bool = True,
                             centre_prefix: str = CENTRE_PREFIX, initial: str = "auto",
                             max_iter: int = 50, tol: float | None = None) -> BlockResult:
    """Spatial block adjustment by independent models (seed 870-878).

    Per model the rigorous 7-parameter similarity of seed 874 ``X = X0 + m R x`` with
    ``R = Rx(Ω) Ry(Φ) Rz(K)`` (:func:`engine.geometry.rotation.matrix_from_opk`); every model point gives
    three equations ``v = X0 + m R x − X``.  The projection centres (ids ``"PC:<image>"``) are tie
    points like any other (seed 872: "the projection centres are introduced into the
    adjustment"), which connects consecutive models of a strip through their common photo.
    Linearised (analytic derivatives :func:`engine.geometry.rotation.opk_derivatives`) and iterated
    (Gauss-Newton) with the reduced normal equations of the module docstring.

    Parameters
    ----------
    models, control, weights, centre_prefix
        As in :func:`planimetric_block_adjustment`; model coordinates must be 3D.
    sigma_model : float or (float, float)
        A-priori σ of a model coordinate in object units, one value or ``(σ_xy, σ_z)``; σ_xy is
        the unit weight.
    sigma_centre : float or (float, float), optional
        σ of the projection-centre coordinates, one value or ``(σ_xy, σ_z)`` (default: as the
        other model points).  A large σ_xy reproduces the observation set of
        :func:`iterate_planimetric_height` (centres in the height step only).
    use_centres : bool
    initial : {"auto", "chain", "iterate"}
        Initial values: ``chain`` — chain the models by 3D similarities on their common points
        (≥ 3 non-collinear) in the frame of the best-connected model, then one 3D similarity of
        the chained block to the control; ``iterate`` — :func:`iterate_planimetric_height`
        (near-vertical models); ``auto`` — chain, else iterate.
    max_iter : int
    tol : float, optional
        Convergence threshold (largest coordinate update) in object units; default
        ``1e-10 × extent of the block``.

    Returns
    -------
    BlockResult
        ``params`` per model ``X0, Y0, Z0, m, omega, phi, kappa`` (radians) with σ; adjusted XYZ of
        all points with σ; residuals; counts; σ0.

    Raises
    ------
    DatumError
        Fewer than 2 planimetric or 3 height control points (the message names what is missing),
        a part of the block without its own datum, or a singular reduced system.
    TooFewPointsError
        A model with fewer than 3 points.
    ConvergenceError
        No convergence in ``max_iter`` iterations.
    """
    sxy, sz = _sigma_pair(sigma_model)
    raw = _as_model_list(models)
    blk = _Block(None, control, method="spatial", use_centres=use_centres, centre_prefix=centre_prefix,
                 weights=weights, sigma_xy=sxy, sigma_z=sz, sigma_centre=sigma_centre, raw=raw)
    blk.check_datum()
    M = len(blk.model_ids)
    init = None
    if initial in ("auto", "chain"):
        init = _chain_initial(blk)
        if init is None and initial == "chain":
            raise DegenerateGeometryError(
                "spatial block adjustment: the models cannot be chained by 3D similarities "
                "(neighbours need ≥ 3 non-collinear common points); use initial='iterate'")
    elif initial != "iterate":
        raise InputError("<input>", None, "initial", f"expected 'auto', 'chain' or 'iterate', got {initial!r}")
    if init is None:
        it = _iterate(raw, control, 10, 0.0, weights, (sxy, sz), use_centres, False, centre_prefix)
        init = [(np.array([it.models[m][k] for k in ("X0", "Y0", "Z0")]), it.models[m]["m"],
                 matrix_from_opk(it.models[m]["omega"], it.models[m]["phi"], it.models[m]["kappa"]))
                for m in blk.model_ids]
    th = np.zeros((M, 7))
    for k, (X0, m, R) in enumerate(init):
        th[k, 0:3] = X0 + m * R @ blk.centroids[k] - blk.origin
        th[k, 3] = m
        th[k, 4:7] = opk_from_matrix(R)
    pred, J1 = _spatial_design(blk, th)
    x2 = _initial_points(blk, pred)
    ext = float(np.ptp(pred, axis=0).max()) if len(pred) else 1.0
    tol = 1e-10 * max(ext, 1.0) if tol is None else float(tol)
    rad = np.array([np.max(np.linalg.norm(blk.obs_xyz[blk.obs_model == k] - blk.centroids[k], axis=1))
                    for k in range(M)])
    converged = False
    iters = 0
    for iters in range(1, int(max_iter) + 1):
        pred, J1 = _spatial_design(blk, th)
        X = blk.point_coords(x2)
        J1f, J2, l, w, _, _ = _assemble(blk, pred, J1, X)
        dx1, dx2, Q11, q22, info = _solve(J1f, J2, l, w, 7, blk.model_ids, "spatial", want_cov=False)
        d = dx1.reshape(M, 7)
        th = th + d
        x2 = x2 + dx2
        step = max(float(np.max(np.abs(dx2))) if dx2.size else 0.0,
                   float(np.max(np.linalg.norm(d[:, 0:3], axis=1) + np.abs(d[:, 3]) * rad
                                + th[:, 3] * rad * np.abs(d[:, 4:7]).sum(axis=1))))
        if not np.isfinite(step):
            raise ConvergenceError("spatial block adjustment diverged")
        if step <= tol:
            converged = True
            break
    if not converged:
        raise ConvergenceError(f"spatial block adjustment did not converge in {max_iter} iterations "
                               f"(last update {step:.3g})")
    th[:, 4:7] = [[_wrap(a) for a in row] for row in th[:, 4:7]]
    pred, J1 = _spatial_design(blk, th)
    X = blk.point_coords(x2)
    J1f, J2, l, w, v_model, v_pseudo = _assemble(blk, pred, J1, X)
    _, _, Q11, q22, info = _solve(J1f, J2, l, w, 7, blk.model_ids, "spatial", want_cov=True)
    r = len(w) - 7 * M - blk.u2
    s0 = float(np.sqrt(np.sum(w * l * l) / r)) if r > 0 else None
    names = ("X0", "Y0", "Z0", "m", "omega", "phi", "kappa")
    params, pstd = {}, {}
    for k, mid in enumerate(blk.model_ids):
        T, m, ang = th[k, 0:3], th[k, 3], th[k, 4:7]
        R = matrix_from_opk(*ang)
        dR = opk_derivatives(*ang)
        c = blk.centroids[k]
        X0 = blk.origin + T - m * R @ c
        params[mid] = dict(zip(names, [float(v) for v in np.r_[X0, m, ang]]))
        if s0 is not None:
            J = np.eye(7)
            J[0:3, 3] = -R @ c
            for j in range(3):
                J[0:3, 4 + j] = -m * dR[j] @ c
            Cv = s0 ** 2 * J @ Q11[7 * k:7 * k + 7, 7 * k:7 * k + 7] @ J.T
            pstd[mid] = {nm: float(np.sqrt(max(Cv[i, i], 0.0))) for i, nm in enumerate(names)}
    return _finish(blk, th.ravel(), x2, Q11, q22, v_model, v_pseudo, w, params, pstd, names, 7, info,
                   iterations=iters, converged=True)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)
