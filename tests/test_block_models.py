"""Tests of engine.adjustment.block_models (block adjustment by independent models, seed 868-929).

Synthetic blocks are generated from a known truth: object points, projection centres and per
model a random 7-parameter similarity ``X = X0 + m R x`` (κ anywhere, ω, φ ≤ 1° "near vertical"
unless stated); the model coordinates are the inverse transforms plus Gaussian noise of
``NOISE`` metres (object-space equivalent) per coordinate.  Tolerances are derived from that
noise through the standard deviations the adjustments report (|error| ≤ 4.5 σ for ~100-300
coordinates of a fixed seed: the largest of 300 standard normal values exceeds 4.5 with
probability 0.2 %).
"""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from engine.adjustment.block_models import (
    BlockResult, ControlPoint, IteratedBlockResult, height_block_adjustment,
    iterate_planimetric_height, planimetric_block_adjustment, spatial_block_adjustment,
)
from engine.errors import DatumError, InputError, TooFewPointsError
from engine.geometry.rotation import matrix_from_opk, rot_z

NOISE = 0.05          # m, σ of a model coordinate in object units
K_SIGMA = 4.5         # |error| / σ bound (see module docstring)
OFFSET = np.array([-740_000.0, -1_040_000.0, 0.0])   # S-JTSK-size coordinates


# ============================================================================ generators
def _seed_example(noise=0.02, seed=7):
    """The layout of the seed's example (seed 903-915) as a 2 × 2 block of models.

    Control points 1-4 at the block corners, new points 5-8 at the edge midpoints and 9 in the
    centre; every model holds 1 control point and 3 new points (9 is in all four models, 5-8 in
    two): 4 × 4 + 5 × 2 = 26 unknowns, 4 × 4 × 2 = 32 observations.
    """
    G = {1: (0, 0), 2: (2000, 0), 3: (2000, 2000), 4: (0, 2000), 5: (1000, 0), 6: (2000, 1000),
         7: (1000, 2000), 8: (0, 1000), 9: (1000, 1000)}
    G = {k: np.array(v, float) + OFFSET[:2] + np.random.default_rng(k).normal(0, 30, 2) for k, v in G.items()}
    layout = {"I": (1, 5, 9, 8), "II": (5, 2, 6, 9), "III": (9, 6, 3, 7), "IV": (8, 9, 7, 4)}
    rng = np.random.default_rng(seed)
    models, truth = {}, {}
    for mid, ids in layout.items():
        m = rng.uniform(0.5, 2.0)
        kap = rng.uniform(-np.pi, np.pi)
        cd = G[ids[0]] + rng.normal(0, 300, 2)
        A = m * rot_z(kap)[:2, :2]
        truth[mid] = {"a": A[0, 0], "b": A[1, 0], "c": cd[0], "d": cd[1]}
        models[mid] = {i: np.linalg.solve(A, G[i] - cd) + rng.normal(0, noise / m, 2) for i in ids}
    control = {i: (G[i][0], G[i][1], None) for i in (1, 2, 3, 4)}
    return models, control, G, truth


def make_block(seed=0, n_strips=2, n_models=4, tilt_deg=1.0, noise=NOISE, base=600.0, H=1500.0,
               dy=1000.0, chain=True, spread=100.0):
    """A block of ``n_strips`` × ``n_models`` stereo models (photo pairs), 60 % forward overlap.

    Object points: per column of nadirs (X = i·base) and row (Y = strip axes and the side
    overlaps between strips) a pair of tie points ``spread`` apart in X (the triple overlap),
    one "new" point per model; terrain relief ≈ ±40 m.  Model (s, i) is formed by photos i and
    i+1 of strip s and contains the tie points of columns i, i+1, its new point and the two
    projection centres ``PC:s_i``, ``PC:s_i+1`` (so consecutive models share a photo centre,
    strips share the side-overlap row).  Control: full XYZ at the 4 block corners, height at the
    other points of the first and last column and (``chain``) a height-control chain across the
    middle column.
    """
    rng = np.random.default_rng(seed)
    ground = {}

    def Z(X, Y):
        return 40 * np.sin(X / 700.0) * np.cos(Y / 900.0) + rng.uniform(0, 20)

    nrow = 2 * n_strips + 1
    for i in range(n_models + 1):
        for r in range(nrow):
            for j in (0, 1):
                X = i * base + (j - 0.5) * spread + rng.normal(0, 10)
                Y = (r - 1) * dy / 2 + rng.normal(0, 15)
                ground[f"c{i}r{r}{'ab'[j]}"] = np.array([X, Y, Z(X, Y)])
    pcs = {f"PC:{s}_{i}": np.array([i * base + rng.normal(0, 10), s * dy + rng.normal(0, 10),
                                    H + rng.normal(0, 5)])
           for s in range(n_strips) for i in range(n_models + 1)}
    models, truth = {}, {}
    for s in range(n_strips):
        for i in range(n_models):
            mid = f"S{s}M{i}"
            X, Y = i * base + 300 + rng.uniform(-100, 100), s * dy + rng.uniform(-300, 300)
            ground[f"n{s}_{i}"] = np.array([X, Y, Z(X, Y)])
            ids = [f"c{j}r{r}{ab}" for j in (i, i + 1) for r in (2 * s, 2 * s + 1, 2 * s + 2)
                   for ab in "ab"] + [f"n{s}_{i}", f"PC:{s}_{i}", f"PC:{s}_{i + 1}"]
            m = rng.uniform(400, 800)
            ang = np.r_[rng.uniform(-1, 1, 2) * np.radians(tilt_deg), rng.uniform(-np.pi, np.pi)]
            R = matrix_from_opk(*ang)
            X0 = pcs[f"PC:{s}_{i}"] + rng.normal(0, 50, 3)
            truth[mid] = {"X0": X0 + OFFSET, "m": m, "ang": ang}
            allp = {**ground, **pcs}
            models[mid] = {p: R.T @ (allp[p] - X0) / m + rng.normal(0, noise / m, 3) for p in ids}
    points = {k: v + OFFSET for k, v in {**ground, **pcs}.items()}
    control = {}
    for i, r in [(0, 0), (n_models, 0), (0, nrow - 1), (n_models, nrow - 1)]:
        control[f"c{i}r{r}a"] = tuple(points[f"c{i}r{r}a"])
    hz = [(0, r) for r in range(1, nrow - 1)] + [(n_models, r) for r in range(1, nrow - 1)]
    if chain:
        hz += [(n_models // 2, r) for r in range(nrow)]
    for i, r in hz:
        control[f"c{i}r{r}a"] = (None, None, points[f"c{i}r{r}a"][2])
    return models, control, points, truth


@functools.lru_cache(maxsize=None)
def _block(seed=0, tilt_deg=1.0, noise=NOISE):
    return make_block(seed, tilt_deg=tilt_deg, noise=noise)


@functools.lru_cache(maxsize=None)
def _spatial(seed=0, tilt_deg=1.0, noise=NOISE, deweight_centres=False):
    models, control, _, _ = _block(seed, tilt_deg, noise)
    sc = (1e4, NOISE) if deweight_centres else None
    return spatial_block_adjustment(models, control, sigma_model=NOISE, sigma_centre=sc)


def _sigma0_ok(res, sigma=NOISE):
    """σ0²·r/σ² ~ χ²_r, so σ0/σ ≈ 1 ± 1/sqrt(2r): accept a 3-sigma band."""
    return abs(res.sigma0 / sigma - 1) < 3 / np.sqrt(2 * res.redundancy)


def _unknown_ids(res):
    return [p for p, bp in res.points.items() if bp.kind != "control"]


# ============================================================================ seed example
def test_seed_example_bookkeeping_fixed_control():
    """Seed 911-916: 4 models, 26 unknowns, 32 observations, 6 redundant."""
    models, control, G, truth = _seed_example()
    res = planimetric_block_adjustment(models, control, sigma_model=0.02)
    assert isinstance(res, BlockResult)
    assert res.n_model_unknowns == 4 * 4
    assert res.n_point_unknowns == 5 * 2
    assert res.n_unknowns == 26
    assert res.n_observations == 32 and res.n_model_observations == 32
    assert res.n_control_observations == 0
    assert res.redundancy == 6
    # normal-equation structure of seed 899: D1 (16×16) with diagonal 4×4 blocks, N (16×10),
    # D2 (10×10) diagonal
    ns = res.normal_structure
    assert ns["N11_shape"] == [16, 16] and ns["N12_shape"] == [16, 10] and ns["N22_shape"] == [10, 10]
    assert ns["N11_block_diagonal"] and ns["N11_blocks_diagonal"] and ns["N22_diagonal"]
    assert {bp.kind for p, bp in res.points.items() if p >= 5} == {"tie"}
    assert res.points[9].n_models == 4 and res.points[5].n_models == 2
    # truth within noise: |error| ≤ 4 × (a-priori σ) · sqrt(q)  (r = 6 makes σ0 itself noisy)
    for p in range(5, 10):
        q = (res.points[p].std[:2] / res.sigma0) ** 2
        assert np.all(np.abs(res.points[p].xyz[:2] - G[p]) <= 4 * 0.02 * np.sqrt(q)), p
        assert np.isnan(res.points[p].xyz[2])
    for p in range(1, 5):
        np.testing.assert_allclose(res.points[p].xyz[:2], G[p], rtol=0, atol=1e-9)
        assert np.all(res.points[p].std[:2] == 0)
    for mid, t in truth.items():
        for name in "abcd":
            q = (res.params_std[mid][name] / res.sigma0) ** 2
            assert abs(res.params[mid][name] - t[name]) <= 4 * 0.02 * np.sqrt(q), (mid, name)
    # 32 residuals in object units, v = transformed − point
    assert len(res.residuals) == 16
    v = np.array([r[:2] for r in res.residuals.values()])
    assert np.sqrt(np.sum(v ** 2) / res.redundancy) == pytest.approx(res.sigma0, rel=1e-9)


def test_seed_example_noise_free_is_exact():
    models, control, G, truth = _seed_example(noise=0.0)
    res = planimetric_block_adjustment(models, control)
    for p in range(5, 10):
        np.testing.assert_allclose(res.points[p].xyz[:2], G[p], rtol=0, atol=1e-7)
    for mid, t in truth.items():
        assert res.params[mid]["kappa"] == pytest.approx(np.arctan2(t["b"], t["a"]), abs=1e-12)
        assert res.params[mid]["m"] == pytest.approx(np.hypot(t["a"], t["b"]), rel=1e-12)
        assert res.params[mid]["c"] == pytest.approx(t["c"], abs=1e-6)
    assert res.sigma0 < 1e-8


def test_seed_example_weighted_control():
    """Weighted control adds 8 unknowns and 8 observations: redundancy stays 6."""
    models, control, G, _ = _seed_example()
    wc = {k: (v[0], v[1], None, 0.01, 0.01, None) for k, v in control.items()}
    res = planimetric_block_adjustment(models, wc, sigma_model=0.02)
    assert (res.n_unknowns, res.n_observations, res.redundancy) == (34, 40, 6)
    assert res.n_control_observations == 8
    for p in range(1, 5):
        assert res.points[p].kind == "control"
        assert np.all(res.points[p].std[:2] > 0)
        np.testing.assert_allclose(res.control_residuals[p][:2], res.points[p].xyz[:2] - G[p], rtol=0, atol=1e-9)
    fixed = planimetric_block_adjustment(models, control, sigma_model=0.02)
    stiff = planimetric_block_adjustment(
        models, {k: (v[0], v[1], None, 1e-7) for k, v in control.items()}, sigma_model=0.02)
    for p in range(5, 10):  # σ → 0 reproduces the fixed-control solution
        np.testing.assert_allclose(stiff.points[p].xyz[:2], fixed.points[p].xyz[:2], rtol=0, atol=1e-6)


def test_seed_example_too_little_control():
    models, control, _, _ = _seed_example()
    with pytest.raises(DatumError, match="planimetric"):
        planimetric_block_adjustment(models, {1: control[1]})


# ============================================================================ planimetric / height
@functools.lru_cache(maxsize=None)
def _levelled(seed=1):
    return make_block(seed, tilt_deg=0.0)


def test_planimetric_levelled_block_recovers_truth():
    models, control, pts, truth = _levelled()
    res = planimetric_block_adjustment(models, control, sigma_model=NOISE)
    M, P = 8, len(res.points)
    n_xy_ctrl = 4
    assert res.n_model_unknowns == 4 * M
    assert res.n_point_unknowns == 2 * (P - n_xy_ctrl)
    assert res.n_observations == 2 * sum(len([p for p in m if not p.startswith("PC:")]) for m in models.values())
    assert res.redundancy == res.n_observations - res.n_unknowns
    assert not any(p.startswith("PC:") for p in res.points)       # centres off by default
    assert _sigma0_ok(res)
    for p in _unknown_ids(res):
        assert np.all(np.abs(res.points[p].xyz[:2] - pts[p][:2]) <= K_SIGMA * res.points[p].std[:2]), p
    for mid, t in truth.items():
        assert abs(res.params[mid]["kappa"] - t["ang"][2]) <= K_SIGMA * res.params_std[mid]["kappa"]
        assert abs(res.params[mid]["m"] - t["m"]) <= K_SIGMA * res.params_std[mid]["m"]
        assert res.params[mid]["c"] == pytest.approx(t["X0"][0], abs=K_SIGMA * res.params_std[mid]["c"])


def test_height_levelled_block_recovers_truth():
    models, control, pts, truth = _levelled()
    plan = planimetric_block_adjustment(models, control, sigma_model=NOISE)
    res = height_block_adjustment(models, control, planimetric=plan, sigma_model=NOISE, use_centres=True)
    M = 8
    n_z_ctrl = sum(1 for v in control.values() if v[2] is not None)
    assert res.n_model_unknowns == 3 * M
    assert res.n_point_unknowns == len(res.points) - n_z_ctrl
    assert res.n_observations == sum(len(m) for m in models.values())
    assert _sigma0_ok(res)
    for p in _unknown_ids(res):
        assert abs(res.points[p].xyz[2] - pts[p][2]) <= K_SIGMA * res.points[p].std[2], p
        assert np.all(np.isnan(res.points[p].xyz[:2]))
    for mid in truth:
        for name in ("domega", "dphi"):
            assert abs(res.params[mid][name]) <= K_SIGMA * res.params_std[mid][name]
        assert res.params[mid]["Z0"] == pytest.approx(truth[mid]["X0"][2], abs=K_SIGMA * res.params_std[mid]["Z0"])
    # without an explicit planimetric result the same planimetry is computed internally
    res2 = height_block_adjustment(models, control, sigma_model=NOISE, use_centres=True)
    assert res2.points["n0_1"].xyz[2] == pytest.approx(res.points["n0_1"].xyz[2], abs=1e-9)


def test_height_sign_convention_matches_omega_phi():
    """Seed 925: Z = Z0 + (Y − Y0) dω − (X − X0) dφ + m z, with dω, dφ the ω, φ of R = Rx Ry Rz."""
    models, control, _, truth = make_block(4, tilt_deg=0.05, noise=0.0)
    res = height_block_adjustment(models, control)
    for mid, t in truth.items():
        om, ph = t["ang"][:2]   # |ω|, |φ| ≤ 8.7e-4 rad: second-order effects ≲ 1 %
        assert res.params[mid]["domega"] == pytest.approx(om, abs=0.02 * np.radians(0.05))
        assert res.params[mid]["dphi"] == pytest.approx(ph, abs=0.02 * np.radians(0.05))
        # m from the planimetry of a tilted model: biased by ≈ tilt × terrain slope (≈ 5e-5)
        assert res.extras["m"][mid] == pytest.approx(t["m"], rel=2e-4)


def test_single_pass_on_tilted_models_is_biased_iteration_removes_it():
    """One planimetric pass on 1° tilted models errs by ≈ Δz·tilt (≫ noise); iterating removes it."""
    models, control, pts, _ = _block(2, 1.0, 0.0)
    plan = planimetric_block_adjustment(models, control)
    err1 = max(np.abs(plan.points[p].xyz[:2] - pts[p][:2]).max() for p in _unknown_ids(plan))
    assert err1 > 0.05
    it = iterate_planimetric_height(models, control, tol=1e-9)
    assert it.converged and it.iterations <= 10
    err = max(np.nanmax(np.abs(it.points[p].xyz - pts[p])) for p in it.points)
    assert err < 1e-6


# ============================================================================ iteration vs spatial
def test_iterate_noise_free_converges_to_truth_and_spatial():
    models, control, pts, truth = _block(0, 1.0, 0.0)
    it = iterate_planimetric_height(models, control, max_iter=20, tol=1e-9)
    assert isinstance(it, IteratedBlockResult)
    assert it.converged and 3 <= it.iterations <= 10
    assert it.history[-1]["max_point_change"] <= 1e-9
    sp = _spatial(0, 1.0, 0.0)
    for p, bp in it.points.items():
        fin = np.isfinite(bp.xyz)
        np.testing.assert_allclose(bp.xyz[fin], pts[p][fin], rtol=0, atol=1e-6)
        np.testing.assert_allclose(bp.xyz[fin], sp.points[p].xyz[fin], rtol=0, atol=1e-6)
    for mid, t in truth.items():   # equivalent 7-parameter similarity of the original models
        got = it.models[mid]
        np.testing.assert_allclose([got["omega"], got["phi"], got["kappa"]], t["ang"], rtol=0, atol=1e-9)
        np.testing.assert_allclose([got["X0"], got["Y0"], got["Z0"]], t["X0"], rtol=0, atol=1e-5)
        assert got["m"] == pytest.approx(t["m"], rel=1e-10)
    assert json.loads(json.dumps(it.to_dict()))["converged"] is True


@pytest.mark.parametrize("seed", [0, 3])
def test_iterate_noisy_converges_to_spatial(seed):
    """Same observations (centres contribute heights only): the two solutions agree within 1 σ.

    Both are least-squares estimates from the same data; they differ only in that the iteration
    takes each model's scale and κ from planimetry alone, while the rigorous adjustment also uses
    the heights.  That is a small change of weighting, so the difference must be a fraction of
    the standard deviation of the points (observed ≤ 0.7 σ), far below the Δz·tilt ≈ 0.5 m bias
    of a single pass.
    """
    models, control, pts, _ = _block(seed, 1.0, NOISE)
    it = iterate_planimetric_height(models, control, tol=1e-6, sigma_model=NOISE)
    assert it.converged and it.iterations <= 10
    sp = _spatial(seed, 1.0, NOISE, deweight_centres=True)
    ids = [p for p in _unknown_ids(sp) if not p.startswith("PC:")]
    d = np.array([it.points[p].xyz - sp.points[p].xyz for p in ids])
    std = np.array([sp.points[p].std for p in ids])
    assert np.all(np.abs(d) <= 1.0 * std)
    assert np.sqrt(np.mean(d ** 2)) < 0.5 * NOISE
    hz = [p for p in _unknown_ids(sp) if p.startswith("PC:")]
    dz = np.array([it.points[p].xyz[2] - sp.points[p].xyz[2] for p in hz])
    assert np.all(np.abs(dz) <= np.array([sp.points[p].std[2] for p in hz]))


def test_iterate_with_centres_in_planimetry():
    models, control, pts, _ = _block(0, 1.0, 0.0)
    it = iterate_planimetric_height(models, control, tol=1e-8, centres_in_planimetry=True)
    assert it.converged
    np.testing.assert_allclose(it.points["PC:0_2"].xyz, pts["PC:0_2"], rtol=0, atol=1e-6)


# ============================================================================ spatial
def test_spatial_recovers_truth_within_noise():
    models, control, pts, truth = _block(0, 1.0, NOISE)
    res = _spatial(0, 1.0, NOISE)
    M, P = len(models), len(res.points)
    n_fixed = sum(sum(c is not None for c in v[:3]) for v in control.values())
    assert res.n_model_unknowns == 7 * M
    assert res.n_point_unknowns == 3 * P - n_fixed
    assert res.n_observations == 3 * sum(len(m) for m in models.values())
    assert res.redundancy == res.n_observations - res.n_unknowns > 100
    assert _sigma0_ok(res)
    assert res.converged and res.iterations <= 10
    for p in _unknown_ids(res):
        e = np.abs(res.points[p].xyz - pts[p])
        assert np.all(e <= K_SIGMA * res.points[p].std), (p, e, res.points[p].std)
    assert res.points["PC:0_2"].kind == "centre" and res.points["PC:0_2"].n_models == 2
    for mid, t in truth.items():
        got = res.params[mid]
        s = res.params_std[mid]
        for i, n in enumerate(("X0", "Y0", "Z0")):
            assert abs(got[n] - t["X0"][i]) <= K_SIGMA * s[n], (mid, n)
        for i, n in enumerate(("omega", "phi", "kappa")):
            assert abs(got[n] - t["ang"][i]) <= K_SIGMA * s[n], (mid, n)
        assert abs(got["m"] - t["m"]) <= K_SIGMA * s["m"]
    assert res.normal_structure["N22_diagonal"] and res.normal_structure["N11_block_size"] == 7
    d = json.loads(json.dumps(res.to_dict()))
    assert d["redundancy"] == res.redundancy and len(d["residuals"]) == res.n_model_observations // 3


def test_spatial_centres_connect_models():
    """Projection centres are tie points: 10 of them (5 per strip), each in two models."""
    models, control, _, _ = _block(0, 1.0, NOISE)
    with_c = _spatial(0, 1.0, NOISE)
    without = spatial_block_adjustment(models, control, sigma_model=NOISE, use_centres=False)
    n_pc = sum(1 for p in with_c.points if p.startswith("PC:"))
    assert n_pc == 10
    assert with_c.n_point_unknowns - without.n_point_unknowns == 3 * n_pc
    assert with_c.n_observations - without.n_observations == 3 * 2 * len(models)
    # the centres' planimetry fixes the tilts: heights are more precise with them
    zs = lambda r: np.mean([r.points[p].std[2] for p in _unknown_ids(r) if not p.startswith("PC:")])  # noqa: E731
    assert zs(with_c) < zs(without)


def test_spatial_large_rotations_and_initial_values():
    """Rigorous model: 20° tilts are no problem; both initial-value strategies agree."""
    models, control, pts, truth = make_block(3, tilt_deg=20.0, noise=0.0)
    res = spatial_block_adjustment(models, control, initial="chain")
    for p, bp in res.points.items():
        np.testing.assert_allclose(bp.xyz, pts[p], rtol=0, atol=1e-6)
    for mid, t in truth.items():
        np.testing.assert_allclose([res.params[mid][n] for n in ("omega", "phi", "kappa")], t["ang"], rtol=0, atol=1e-10)
    models, control, pts, _ = _block(1, 1.0, NOISE)
    a = spatial_block_adjustment(models, control, initial="chain")
    b = spatial_block_adjustment(models, control, initial="iterate")
    for p in a.points:
        np.testing.assert_allclose(a.points[p].xyz, b.points[p].xyz, rtol=0, atol=1e-6)


def test_spatial_minimal_datum_and_datum_errors():
    models, control, pts, _ = _block(0, 1.0, NOISE)
    full = [k for k, v in control.items() if v[0] is not None]
    hgt = [k for k, v in control.items() if v[0] is None]
    minimal = {full[0]: control[full[0]], full[1]: control[full[1]], hgt[0]: control[hgt[0]]}
    res = spatial_block_adjustment(models, minimal)           # 2 planimetric + 3 height
    assert res.redundancy > 0
    with pytest.raises(DatumError, match=r"missing 1 planimetric"):
        spatial_block_adjustment(models, {full[0]: control[full[0]], **{h: control[h] for h in hgt[:3]}})
    with pytest.raises(DatumError, match=r"missing 1 height"):
        spatial_block_adjustment(models, {k: control[k] for k in full[:2]})
    with pytest.raises(DatumError, match=r"2 planimetric \(X, Y\) and 3 height"):
        spatial_block_adjustment(models, {})
    with pytest.raises(DatumError, match="height"):
        height_block_adjustment(models, {k: control[k] for k in full[:2]})
    with pytest.raises(DatumError, match="planimetric"):
        iterate_planimetric_height(models, {full[0]: control[full[0]], **{h: control[h] for h in hgt}})


def test_disconnected_part_without_datum():
    models, control, _, _ = _block(0, 1.0, NOISE)
    extra = {"lonely": {"q1": (0, 0, 0.0), "q2": (1, 0, 0.1), "q3": (0, 1, 0.2)}}
    with pytest.raises(DatumError, match="lonely"):
        spatial_block_adjustment({**models, **extra}, control)
    with pytest.raises(DatumError, match="not connected"):
        planimetric_block_adjustment({**models, **extra}, control)


def test_singular_connection_is_datum_error():
    """Two models joined by a single tie point: their relative rotation/scale is undetermined."""
    models = {"A": {1: (0, 0), 2: (1, 0), "t": (1, 1)}, "B": {"t": (0, 0), "u": (1, 0)}}
    control = {1: (0, 0, None), 2: (100, 0, None)}
    with pytest.raises(DatumError, match="singular"):
        planimetric_block_adjustment(models, control)


def test_too_few_points_in_a_model():
    models, control, _, _ = _block(0, 1.0, NOISE)
    bad = dict(models)
    bad["S0M1"] = dict(list(models["S0M1"].items())[:2])
    with pytest.raises(TooFewPointsError, match="S0M1"):
        spatial_block_adjustment(bad, control)
    m2, c2, _, _ = _seed_example()
    m2 = dict(m2)
    m2["IV"] = {9: m2["IV"][9]}
    with pytest.raises(TooFewPointsError, match="IV"):
        planimetric_block_adjustment(m2, c2)
    m3 = {k: dict(list(v.items())[:2]) for k, v in models.items()}
    with pytest.raises(TooFewPointsError):
        height_block_adjustment(m3, control, planimetric=None)


# ============================================================================ inputs / outputs
def test_control_parsing_and_input_errors():
    cp = ControlPoint.from_value("p", (1.0, 2.0, None, 0.1, 0.1, 0.0))
    assert np.isnan(cp.xyz[2]) and cp.sigma.tolist() == [0.1, 0.1, 0.0]
    cp = ControlPoint.from_value("p", {"Z": 5.0, "sZ": 0.02})
    assert np.all(np.isnan(cp.xyz[:2])) and cp.xyz[2] == 5.0 and cp.sigma[2] == 0.02
    assert ControlPoint.from_value("p", (1, 2, 3, 0.5)).sigma.tolist() == [0.5] * 3
    with pytest.raises(InputError):
        ControlPoint.from_value("p", (1, 2))
    with pytest.raises(InputError):
        ControlPoint.from_value("p", (1, None, 3))
    with pytest.raises(InputError):
        ControlPoint.from_value("p", (1, 2, 3, -1))
    models, control, _, _ = _seed_example()
    with pytest.raises(InputError):
        planimetric_block_adjustment({}, control)
    with pytest.raises(InputError):
        planimetric_block_adjustment({"I": {1: (0, np.nan)}}, control)
    with pytest.raises(InputError, match="weights"):
        planimetric_block_adjustment(models, control, weights={"nope": 2.0})
    with pytest.raises(InputError, match="heights"):
        height_block_adjustment(models, {**control, 1: (*control[1][:2], 0.0)})


def test_relative_weights_and_unused_control():
    models, control, G, _ = _seed_example()
    res = planimetric_block_adjustment(models, {**control, "far": (0, 0, None)},
                                       weights={"I": 4.0, ("II", 9): 0.25})
    assert res.unused_control == ["far"]
    base = planimetric_block_adjustment(models, control)
    assert res.redundancy == base.redundancy
    assert np.abs(res.points[9].xyz[:2] - base.points[9].xyz[:2]).max() > 1e-4
    # a uniform weight factor changes nothing but σ0's scale
    uni = planimetric_block_adjustment(models, control, weights={m: 3.0 for m in models})
    np.testing.assert_allclose(uni.points[9].xyz[:2], base.points[9].xyz[:2], rtol=0, atol=1e-8)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["n_unknowns"] == 26 and d["params"]["I"]["kappa_deg"] is not None
    assert {r["point"] for r in res.residual_table()} == set(range(1, 10))
