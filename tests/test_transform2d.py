"""Tests of engine.geometry.transform2d (seed 1236-1297: polynomial and 2D collinear transformations).

Tolerances on recovered parameters
----------------------------------
With independent Gaussian noise σ on the target coordinates the estimate is unbiased (linear
models) with covariance σ²(AᵀPA)⁻¹.  The tests therefore require
``|p̂ − p_true| < 5 · σ · sqrt(diag((AᵀPA)⁻¹))`` with the cofactor ``Q`` computed by the fit
(a 5-sigma bound: with fixed seeds a failure means a real error, not bad luck); for the
projective model the first-order covariance is used the same way.  σ0 must match the noise
σ within 30 %: for N = 50 the redundancy is ≥ 80, so the relative standard deviation of σ0 is
about ``1/sqrt(2r) ≈ 8 %`` and 30 % is a > 3.5-sigma bound.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.errors import CollinearPointsError, DegenerateGeometryError, InputError, TooFewPointsError
from engine.geometry.transform2d import (
    KINDS,
    MIN_POINTS,
    Transform2D,
    fit_affine2d,
    fit_polynomial2d,
    fit_projective2d,
    fit_similarity2d,
    fit_transform2d,
    polynomial_terms,
)

NOISE = 0.05


def _true(kind: str) -> Transform2D:
    if kind == "similarity":
        s, th = 1.7, np.deg2rad(23.0)
        return Transform2D.from_params(kind, [s * np.cos(th), s * np.sin(th), 1200.0, -340.0])
    if kind == "affine":
        return Transform2D.from_params(kind, [510.0, 1.02, 0.03, -220.0, -0.015, 0.97])
    if kind == "projective":
        return Transform2D.from_params(kind, [0.9, 0.12, 150.0, -0.08, 1.1, 60.0, 2.0e-4, -1.5e-4])
    m = len(polynomial_terms(int(kind[-1])))
    p = np.zeros(2 * m)
    p[:6] = [15.0, 1.01, 0.02, 2e-5, -1e-5, 3e-5]
    p[m:m + 6] = [-7.0, -0.01, 0.99, -1e-5, 2e-5, 1e-5]
    if kind == "poly3":
        p[6:10] = [1e-8, -2e-8, 1e-8, 3e-8]
        p[m + 6:m + 10] = [-1e-8, 1e-8, 2e-8, -1e-8]
    return Transform2D.from_params(kind, p)


def _src(n=50, seed=0):
    # off-origin source block (e.g. image pixels): exercises the internal centring
    return np.random.default_rng(seed).uniform([100.0, 200.0], [1100.0, 900.0], (n, 2))


# ------------------------------------------------------------------ exact data
@pytest.mark.parametrize("kind", KINDS)
def test_exact_data_recovers_parameters(kind):
    t0 = _true(kind)
    src = _src()
    dst = t0.apply(src)
    t = fit_transform2d(kind, src, dst)
    assert t.kind == kind and len(t.param_names) == len(t.params)
    assert np.max(np.abs(t.residuals)) < 1e-9
    assert t.sigma0 < 1e-9
    # mapping identical everywhere in the block, coefficients equal in original units
    grid = np.random.default_rng(9).uniform([100, 200], [1100, 900], (20, 2))
    assert np.allclose(t.apply(grid), t0.apply(grid), atol=1e-9, rtol=0)
    scale = np.array([max(abs(v), 1.0) for v in t0.params]) if kind not in ("poly2", "poly3") else None
    if scale is not None:
        assert np.all(np.abs(t.params - t0.params) / scale < 1e-10)
    else:  # higher-order coefficients are tiny; compare relative to the coefficient's own size
        big = np.abs(t0.params) > 0
        assert np.allclose(t.params[big], t0.params[big], rtol=1e-6, atol=0)
        assert np.all(np.abs(t.params[~big]) < 1e-9)


# ------------------------------------------------------------------ noisy data
def _noisy(kind, seed, noise_seed):
    """The true transformation of ``kind``, source points (``seed``) and their images with
    normal noise σ = NOISE (``noise_seed``)."""
    t0 = _true(kind)
    src = _src(seed=seed)
    return t0, src, t0.apply(src) + np.random.default_rng(noise_seed).normal(0.0, NOISE, src.shape)


@pytest.mark.parametrize("kind", KINDS)
def test_noisy_recovery_and_sigma0(kind):
    t0, src, dst = _noisy(kind, 1, 42)
    t = fit_transform2d(kind, src, dst)
    assert t.redundancy == 2 * len(src) - len(t.params)
    assert abs(t.sigma0 / NOISE - 1.0) < 0.3
    bound = 5.0 * NOISE * np.sqrt(np.diag(t.cofactor))
    assert np.all(np.abs(t.params - t0.params) < bound)
    # std is sigma0 * sqrt(diag(Q))
    assert np.allclose(t.std, t.sigma0 * np.sqrt(np.diag(t.cofactor)))
    # sign convention v = transformed(src) - dst
    assert np.allclose(t.residuals, t.apply(src) - dst)
    assert np.allclose(t.residual_norm, np.hypot(*t.residuals.T))
    assert t.rms == pytest.approx(np.hypot(t.rms_x, t.rms_y))
    assert t.rms_x == pytest.approx(np.sqrt(np.mean(t.residuals[:, 0] ** 2)))
    json.dumps(t.to_dict(), allow_nan=False)


def test_similarity_derived_scale_rotation():
    src = _src(seed=3)
    t0 = _true("similarity")
    t = fit_similarity2d(src, t0.apply(src) + np.random.default_rng(5).normal(0, NOISE, src.shape))
    assert t.derived["scale"] == pytest.approx(1.7, abs=5 * t.derived_std["scale"])
    assert t.derived["rotation"] == pytest.approx(np.deg2rad(23.0), abs=5 * t.derived_std["rotation"])
    assert t.derived_std["scale"] > 0


def test_similarity_from_two_points_is_exact():
    src = np.array([[0.0, 0.0], [10.0, 0.0]])
    dst = np.array([[5.0, 5.0], [5.0, 25.0]])  # scale 2, rotation +90°
    t = fit_similarity2d(src, dst)
    assert t.redundancy == 0 and t.sigma0 is None and t.std is None and t.covariance is None
    assert t.derived["scale"] == pytest.approx(2.0)
    assert t.derived["rotation"] == pytest.approx(np.pi / 2)
    d = t.to_dict()
    assert d["sigma0"] is None and d["std"] is None
    json.dumps(d, allow_nan=False)


def test_reflected_similarity():
    """Photo (y up) → pixel (y down): only the reflected similarity fits."""
    src = _src(seed=30)
    t0 = Transform2D.from_params("similarity", [0.6, 0.1, 500.0, -400.0], reflected=True)
    dst = t0.apply(src) + np.random.default_rng(31).normal(0, NOISE, src.shape)
    assert np.allclose(t0.matrix()[:2, :2], [[0.6, -0.1], [-0.1, -0.6]])
    proper = fit_similarity2d(src, dst)
    t = fit_similarity2d(src, dst, reflection="auto")
    assert t.reflected and not proper.reflected
    assert proper.sigma0 > 100 * NOISE
    assert abs(t.sigma0 / NOISE - 1) < 0.3
    assert np.all(np.abs(t.params - t0.params) < 5 * NOISE * np.sqrt(np.diag(t.cofactor)))
    assert np.allclose(t.residuals, t.apply(src) - dst)
    ti = t.inverse()
    assert ti.reflected and np.allclose(ti.apply(t.apply(src)), src, atol=1e-9)
    assert np.allclose(ti.inverse().params, t.params)
    assert Transform2D.from_dict(t.to_dict()).reflected
    # a proper similarity is kept by "auto"
    assert not fit_similarity2d(src, _true("similarity").apply(src), reflection="auto").reflected
    with pytest.raises(InputError):
        fit_similarity2d(src, dst, reflection="maybe")


def test_affine_decomposition():
    sx, sy, rot, eps = 1.3, 0.8, 0.4, 0.02
    a1, b1 = sx * np.cos(rot), sx * np.sin(rot)
    a2, b2 = -sy * np.sin(rot + eps), sy * np.cos(rot + eps)
    src = _src(seed=4)
    t0 = Transform2D.from_params("affine", [3.0, a1, a2, -4.0, b1, b2])
    t = fit_affine2d(src, t0.apply(src))
    assert t.derived["sx"] == pytest.approx(sx)
    assert t.derived["sy"] == pytest.approx(sy)
    assert t.derived["rotation"] == pytest.approx(rot)
    assert t.derived["shear"] == pytest.approx(eps)
    # reflection (e.g. y-down pixels): reported as negative sy, shear stays small
    t1 = Transform2D.from_params("affine", [3.0, a1, -a2, -4.0, b1, -b2])
    assert t1.derived["sy"] == pytest.approx(-sy)
    assert t1.derived["shear"] == pytest.approx(eps)
    assert t1.derived["det"] < 0


def test_polynomial_degree_argument():
    src = _src(seed=6)
    t0 = _true("poly3")
    t = fit_polynomial2d(src, t0.apply(src), degree=3)
    assert t.kind == "poly3" and len(t.params) == 20
    assert t.param_names[:3] == ("a0", "a1", "a2") and t.param_names[10] == "b0"
    with pytest.raises(InputError):
        fit_polynomial2d(src, src, degree=4)
    d = t.to_dict()
    assert d["terms"][:6] == ["1", "x", "y", "x^2", "x*y", "y^2"]
    t2 = Transform2D.from_dict(d)
    assert np.allclose(t2.apply(src), t.apply(src), atol=1e-9)


def test_projective_is_rigorous_least_squares():
    """At the Gauss-Newton solution the weighted residuals are orthogonal to the Jacobian
    (first-order optimality of the nonlinear problem), unlike the linear DLT solution."""
    t0 = _true("projective")
    src = _src(seed=7)
    rng = np.random.default_rng(8)
    dst = t0.apply(src) + rng.normal(0, 0.5, src.shape)
    w = rng.uniform(0.5, 2.0, len(src))
    t = fit_projective2d(src, dst, w)
    p = t.params
    x, y = src.T
    d = p[6] * x + p[7] * y + 1
    fx, fy = t.apply(src).T
    A = np.zeros((2 * len(x), 8))
    A[0::2, :3] = np.c_[x, y, np.ones_like(x)] / d[:, None]
    A[1::2, 3:6] = np.c_[x, y, np.ones_like(x)] / d[:, None]
    A[0::2, 6], A[0::2, 7] = -fx * x / d, -fx * y / d
    A[1::2, 6], A[1::2, 7] = -fy * x / d, -fy * y / d
    g = A.T @ (np.repeat(w, 2) * t.residuals.reshape(-1))
    gscale = np.abs(A).T @ (np.repeat(w, 2) * np.abs(t.residuals.reshape(-1)))
    assert np.all(np.abs(g) < 1e-8 * gscale)
    # small perturbations of the parameters cannot lower vᵀPv
    cost = np.sum(w[:, None] * t.residuals**2)
    for j in range(8):
        for h in (-1e-3, 1e-3):
            q = p.copy()
            q[j] += h * t.std[j]
            v = Transform2D.from_params("projective", q).apply(src) - dst
            assert np.sum(w[:, None] * v**2) >= cost * (1 - 1e-12)


# --------------------------------------------------------------------- inverse
@pytest.mark.parametrize("kind", ["similarity", "affine", "projective"])
def test_inverse_round_trip(kind):
    t0, src, dst = _noisy(kind, 10, 11)
    t = fit_transform2d(kind, src, dst)
    ti = t.inverse()
    assert ti.kind == kind and ti.is_inverse
    assert np.allclose(ti.apply(t.apply(src)), src, atol=1e-9, rtol=0)
    assert np.allclose(t.apply(ti.apply(dst)), dst, atol=1e-9, rtol=0)
    tii = ti.inverse()
    assert not tii.is_inverse
    assert np.allclose(tii.params, t.params, rtol=1e-12, atol=1e-12 * np.max(np.abs(t.params)))
    assert np.allclose(tii.covariance, t.covariance, rtol=1e-8, atol=1e-12 * np.max(np.abs(t.covariance)))
    # inverse residuals: forward residuals mapped back into source units
    assert np.allclose(ti.residuals, ti.apply(dst) - src)
    if kind == "affine":
        A = t.matrix()[:2, :2]
        assert np.allclose(ti.residuals, -(np.linalg.solve(A, t.residuals.T)).T)
    json.dumps(ti.to_dict(), allow_nan=False)


def test_inverse_not_available_for_polynomials():
    src = _src(seed=12)
    t = fit_polynomial2d(src, _true("poly2").apply(src), 2)
    with pytest.raises(NotImplementedError):
        t.inverse()


def test_apply_single_point_shape():
    t = _true("projective")
    assert t.apply([10.0, 20.0]).shape == (2,)
    assert t.apply(np.zeros((3, 2))).shape == (3, 2)


# ---------------------------------------------------------------- degeneracies
@pytest.mark.parametrize("kind", KINDS)
def test_too_few_points(kind):
    n = MIN_POINTS[kind] - 1
    src = _src(n=n, seed=13)
    with pytest.raises(TooFewPointsError) as exc:
        fit_transform2d(kind, src, src + 1.0)
    msg = str(exc.value)
    assert kind in msg and str(MIN_POINTS[kind]) in msg and str(n) in msg


def test_too_few_points_after_zero_weights():
    src = _src(n=4, seed=14)
    with pytest.raises(TooFewPointsError, match="excluded"):
        fit_affine2d(src, src, weights=[1, 1, 0, 0])


@pytest.mark.parametrize("kind", ["affine", "projective", "poly2", "poly3"])
def test_collinear_points(kind):
    t = np.linspace(0.0, 1.0, 12)
    src = np.c_[100 + 50 * t, 200 + 30 * t]
    with pytest.raises(CollinearPointsError, match="collinear"):
        fit_transform2d(kind, src, src * 2.0 + 1.0)


def test_nearly_collinear_points():
    t = np.linspace(0.0, 1.0, 12)
    src = np.c_[1000 * t, 500 * t + 1e-8 * np.sin(7 * t)]
    with pytest.raises(CollinearPointsError):
        fit_affine2d(src, src)


def test_coincident_points_similarity():
    src = np.full((5, 2), 3.0)
    with pytest.raises(CollinearPointsError, match="coincide"):
        fit_similarity2d(src, src)
    # collinear points are fine for a similarity (2 points determine it)
    line = np.c_[np.arange(5.0), 2 * np.arange(5.0)]
    t = fit_similarity2d(line, line * 3)
    assert t.derived["scale"] == pytest.approx(3.0)


def test_projective_three_of_four_collinear():
    src = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 3.0]])
    dst = src * 2 + 1
    with pytest.raises(CollinearPointsError):
        fit_projective2d(src, dst)


def test_poly2_on_a_conic_is_degenerate():
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    src = np.c_[100 + 50 * np.cos(a), 100 + 50 * np.sin(a)]
    with pytest.raises(DegenerateGeometryError):
        fit_polynomial2d(src, src, 2)


def test_bad_input():
    src = _src(n=6, seed=15)
    with pytest.raises(InputError):
        fit_affine2d(src, src[:5])
    bad = src.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError):
        fit_affine2d(bad, src)
    with pytest.raises(InputError):
        fit_affine2d(src, src, weights=[1, 1, 1, -1, 1, 1])
    with pytest.raises(InputError, match="unknown"):
        fit_transform2d("spline", src, src)


# --------------------------------------------------------------------- weights
@pytest.mark.parametrize("kind", KINDS)
def test_heavy_weight_gives_near_zero_residual(kind):
    t0, src, dst = _noisy(kind, 16, 17)
    dst[5] += [0.3, -0.2]  # disturb one point
    w = np.ones(len(src))
    w[5] = 1e8
    t_unw = fit_transform2d(kind, src, dst)
    t = fit_transform2d(kind, src, dst, weights=w)
    assert t_unw.residual_norm[5] > 0.05
    # the residual of the heavy point shrinks roughly like v_unweighted / (w (1 - h_kk)): ~1e-8 here
    assert t.residual_norm[5] < 1e-6
    assert t.residual_norm[5] < 1e-3 * t_unw.residual_norm[5]


def test_zero_weight_is_check_point():
    t0 = _true("affine")
    src = _src(n=20, seed=18)
    dst = t0.apply(src) + np.random.default_rng(19).normal(0, NOISE, src.shape)
    dst[3] += [5.0, 5.0]  # blunder, excluded
    w = np.ones(20)
    w[3] = 0.0
    t = fit_affine2d(src, dst, weights=w)
    ref = fit_affine2d(np.delete(src, 3, 0), np.delete(dst, 3, 0))
    assert np.allclose(t.params, ref.params, rtol=1e-12, atol=1e-10)
    assert t.redundancy == ref.redundancy == 2 * 19 - 6
    assert t.sigma0 == pytest.approx(ref.sigma0)
    assert t.n_used == 19 and t.n_points == 20
    assert np.allclose(t.residuals[3], [-5.0, -5.0], atol=0.3)  # still reported
    rows = t.residual_table()
    assert rows[3]["weight"] == 0.0 and rows[0]["id"] == 1


def test_per_coordinate_weights():
    t0 = _true("affine")
    src = _src(n=10, seed=20)
    dst = t0.apply(src) + np.random.default_rng(21).normal(0, NOISE, src.shape)
    w = np.ones((10, 2))
    w[0, 0] = 1e8
    t = fit_affine2d(src, dst, weights=w)
    assert abs(t.residuals[0, 0]) < 1e-6 and abs(t.residuals[0, 1]) > 1e-4


def test_residual_table_rows():
    src = _src(n=8, seed=22)
    dst = _true("similarity").apply(src) + np.random.default_rng(23).normal(0, NOISE, src.shape)
    t = fit_similarity2d(src, dst, ids=[f"P{i}" for i in range(8)])
    rows = t.residual_table()
    assert [r["id"] for r in rows] == [f"P{i}" for i in range(8)]
    for r, v in zip(rows, t.residuals):
        assert set(r) >= {"id", "vx", "vy", "v"}
        assert (r["vx"], r["vy"]) == (pytest.approx(v[0]), pytest.approx(v[1]))
        assert r["v"] == pytest.approx(np.hypot(*v))
    assert t.residual_table(ids=list("abcdefgh"))[2]["id"] == "c"
    with pytest.raises(InputError):
        t.residual_table(ids=["x"])
