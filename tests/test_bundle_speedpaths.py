"""Fast paths of the bundle adjustment (engine/adjustment/bundle/ internals) against straightforward
references: the working-order Jacobian against ``_bundle_reference.image_residuals``, the reduced
(Schur) system of both strategies (observation pairs, dense syrk) and of the sparse path against
the Schur complement of the dense full normal matrix, batched Rodrigues, identical LM results."""
import copy

import numpy as np
import pytest

from engine.adjustment.bundle import BundleOptions, build_problem, bundle_adjust, solve
from engine.adjustment.bundle.options import SchurMode
from engine.adjustment.bundle.model import _point_priors
from engine.adjustment.bundle.normals import _Normals
from engine.adjustment.bundle.solver import _LazyNormals, _rotvec_matrices
from engine.geometry.rotation import matrix_from_rotvec

import _bundle_reference
from engine.synthetic.blocks import aerial_block, close_range

_CACHE = {}
ALL_IO = ("f", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "b1", "b2")


def _close_problem():
    """Convergent network, every IO parameter nonzero and estimated, two cameras, non-unit σ,
    a scale bar (its two points are carried in the reduced system), free datum."""
    kw = dict(k1=-0.05, k2=0.01, k3=-0.002, p1=1e-4, p2=-2e-4, b1=0.3, b2=-0.1)
    p, _, _ = close_range(seed=3, n_img=8, n_pts=40, camera_kw=kw)
    cam2 = copy.deepcopy(p.cameras["nikon"])
    cam2.id, cam2.f = "nikon2", 5010.0
    p.cameras["nikon2"] = cam2
    for k, iid in enumerate(sorted(p.images)):
        if k % 2:
            p.images[iid].camera = "nikon2"
    for k, o in enumerate(p.observations):
        o.sigma = np.array([0.3 + 0.01 * (k % 7), 0.35])
    return p, BundleOptions(datum="free", self_calibrate=ALL_IO)


def _aerial_problem():
    """Aerial block with weighted control, one fixed control point, (f, k1) estimated."""
    if "aerial" not in _CACHE:
        from engine.adjustment.bundle.initial import initialize

        p, _, _ = aerial_block(seed=4, strips=2, per_strip=4, n_tie=60)
        p.points["G00"].sigma = np.zeros(3)  # fixed: its observations have no point Jacobian
        initialize(p)
        _CACHE["aerial"] = p
    return copy.deepcopy(_CACHE["aerial"]), BundleOptions(self_calibrate=("f", "k1"))


PROBLEMS = {"close": _close_problem, "aerial": _aerial_problem}


@pytest.mark.parametrize("kind", sorted(PROBLEMS))
def test_working_order_jacobian_equals_reference(kind):
    p, opt = PROBLEMS[kind]()
    prob = build_problem(p, opt)
    r0, Jc0, cols0, Jp0, _ = _bundle_reference.image_residuals(prob)
    used = np.any(cols0 >= 0, axis=0)
    N = _Normals(prob, opt)
    assert np.array_equal(N.cols, cols0[:, used])
    assert np.allclose(N.r, r0, rtol=1e-12, atol=1e-9)
    scale = np.abs(Jc0).max(axis=(0, 1))[used]
    assert np.allclose(N.Jc / scale, Jc0[:, :, used] / scale, rtol=1e-10, atol=1e-12)
    assert np.allclose(N.Jp, Jp0, rtol=1e-10, atol=1e-12 * np.abs(Jp0).max())
    assert np.array_equal(N.pidx, prob.obs_pt[prob.obs_active])
    if kind == "aerial":
        assert np.all(N.Jp[N.pidx == prob.point_ids.index("G00")] == 0)


def _full_reference(prob, N, lam):
    """Schur complement of the damped dense full normal matrix (same Jacobian blocks)."""
    n = prob.n_red
    elim = np.where(prob.pt_elim)[0]
    pc = {p: n + 3 * i for i, p in enumerate(elim)}
    tot = n + 3 * len(elim)
    K = len(N.pidx)
    A = np.zeros((2 * K, tot))
    for k in range(K):
        for j, c in enumerate(N.cols[k]):
            if c >= 0:
                A[2 * k:2 * k + 2, c] += N.Jc[k, :, j]
        if prob.pt_elim[N.pidx[k]]:
            A[2 * k:2 * k + 2, pc[N.pidx[k]]:pc[N.pidx[k]] + 3] += N.Jp[k]
    rr = [N.r.reshape(-1)]
    er, erows, ecols, evals = N.extra
    Ae = np.zeros((len(er), tot))
    np.add.at(Ae, (erows, ecols), evals)
    pr, pw = _point_priors(prob)
    Ap, rp = [], []
    for p in elim:
        for a in range(3):
            if pw[p, a] > 0:
                row = np.zeros(tot)
                row[pc[p] + a] = np.sqrt(pw[p, a])
                Ap.append(row)
                rp.append(pr[p, a])
    A = np.vstack([A, Ae] + ([np.array(Ap)] if Ap else []))
    r = np.concatenate(rr + [er] + ([np.array(rp)] if rp else []))
    Nf, g = A.T @ A, A.T @ r
    if lam > 0:
        d = np.diag(Nf).copy()
        d[:n] = np.maximum(d[:n], 1e-12)
        d[n:] = np.maximum(d[n:], 1e-6)
        Nf = Nf + lam * np.diag(d)
    N11, N12, N22 = Nf[:n, :n], Nf[:n, n:], Nf[n:, n:]
    X = np.linalg.solve(N22, np.column_stack([N12.T, g[n:]]))
    return N11 - N12 @ X[:, :n], g[:n] - N12 @ X[:, n]


@pytest.mark.parametrize("kind", sorted(PROBLEMS))
@pytest.mark.parametrize("mode,dense_limit", [("pairs", 4000), ("syrk", 4000), ("pairs", 0)])
def test_reduced_system_equals_full_matrix_schur(kind, mode, dense_limit):
    p, opt = PROBLEMS[kind]()
    opt.schur_mode, opt.dense_limit = mode, dense_limit
    prob = build_problem(p, opt)
    N = _Normals(prob, opt)
    assert N.lay.mode == mode and N.dense == (dense_limit > 0)
    for lam in (0.0, 1e-3):
        S, rhs = N.reduced(lam)[:2]
        S = S if N.dense else S.toarray()
        Sr, rr = _full_reference(prob, N, lam)
        sc = np.sqrt(np.outer(np.diag(Sr), np.diag(Sr)))
        assert np.allclose(S / sc, Sr / sc, atol=1e-9)
        assert np.allclose(rhs, rr, rtol=1e-8, atol=1e-9 * np.abs(rr).max())
        assert np.allclose(S, S.T, rtol=0, atol=1e-12 * np.abs(S).max())


def test_steps_and_solutions_identical_across_strategies():
    p0, opt = _aerial_problem()
    out = {}
    for mode, dl in [(SchurMode.PAIRS, 4000), (SchurMode.SYRK, 4000), (SchurMode.PAIRS, 0)]:
        p = copy.deepcopy(p0)
        o = BundleOptions(self_calibrate=("f", "k1"), dense_limit=dl, schur_mode=mode)
        prob = build_problem(p, o)
        N = _Normals(prob, o)
        assert N.lay.mode == mode
        dx, dy = N.solve(1e-4)
        r = bundle_adjust(p, o)
        out[(mode, dl)] = (dx, dy, r, p)
    ref = out[(SchurMode.PAIRS, 4000)]
    for key, (dx, dy, r, p) in out.items():
        assert np.allclose(dx, ref[0], rtol=1e-7, atol=1e-10)
        assert np.allclose(dy, ref[1], rtol=1e-7, atol=1e-10)
        assert r.iterations == ref[2].iterations and abs(r.final_cost - ref[2].final_cost) < 1e-9 * ref[2].final_cost
        for iid in p.images:
            assert np.allclose(p.images[iid].X0, ref[3].images[iid].X0, atol=1e-7)
        assert abs(r.images["S0_00"]["sX0"] - ref[2].images["S0_00"]["sX0"]) < 1e-9


def test_robust_weights_applied_to_weighted_jacobian():
    p, opt = _aerial_problem()
    prob = build_problem(p, opt)
    N = _Normals(prob, BundleOptions(robust="huber", robust_scale=1.0))
    assert np.any(N.w < 1)
    S, rhs = N.reduced(1e-3)[:2]
    Sr, rr = _full_reference_weighted(prob, N, 1e-3)
    assert np.allclose(S, Sr, rtol=1e-8, atol=1e-9 * np.abs(Sr).max())
    assert np.allclose(rhs, rr, rtol=1e-8, atol=1e-9 * np.abs(rr).max())


def _full_reference_weighted(prob, N, lam):
    class W:  # the reference with the IRLS-weighted blocks
        pass
    w = W()
    sw = np.sqrt(N.w)
    w.cols, w.pidx, w.extra = N.cols, N.pidx, N.extra
    w.Jc, w.Jp, w.r = N.Jc * sw[:, None, None], N.Jp * sw[:, None, None], N.r * sw[:, None]
    return _full_reference(prob, w, lam)


def test_batched_rodrigues_equals_matrix_from_rotvec():
    rng = np.random.default_rng(0)
    v = np.vstack([rng.normal(0, 1, (20, 3)), rng.normal(0, 1e-9, (5, 3)), np.zeros((1, 3))])
    R = _rotvec_matrices(v)
    for k in range(len(v)):
        assert np.allclose(R[k], matrix_from_rotvec(v[k]), rtol=0, atol=1e-15)


def test_lazy_final_linearisation_matches_eager():
    p, opt = _aerial_problem()
    prob = build_problem(p, opt)
    info, N = solve(prob, opt)
    assert isinstance(N, _LazyNormals) and N._N is None
    ref = _Normals(prob, opt)
    assert N.cost == pytest.approx(ref.cost, rel=1e-14) and info.final_cost == N.cost
    assert np.array_equal(N.r, ref.r)


def test_point_observed_twice_in_one_image():
    """A duplicated observation (same image and point) enters the Schur complement as a pair
    within one image; the dense (syrk) strategy is not used for such a block."""
    p, opt = _aerial_problem()
    o = next(o for o in p.observations if o.point.startswith("T"))
    p.observations.append(copy.deepcopy(o))
    p.observations[-1].uv = o.uv + 0.7
    for mode in ("pairs", "syrk"):  # plain strings are accepted for the enum
        opt.schur_mode = mode
        prob = build_problem(p, opt)
        N = _Normals(prob, opt)
        assert N.lay.mode == "pairs"
        S, rhs = N.reduced(1e-3)[:2]
        Sr, rr = _full_reference(prob, N, 1e-3)
        sc = np.sqrt(np.outer(np.diag(Sr), np.diag(Sr)))
        assert np.allclose(S / sc, Sr / sc, atol=1e-9)
        assert np.allclose(rhs, rr, rtol=1e-8, atol=1e-9 * np.abs(rr).max())
