"""Tests of engine.geometry.transform3d (absolute orientation, seed 576-620)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.errors import (
    CollinearPointsError, CoplanarControlError, DatumError, DegenerateGeometryError, InputError,
    TooFewPointsError,
)
from engine.geometry.rotation import matrix_from_opk
from engine.geometry.transform3d import (
    Transform3D, fit_affine12, fit_affine3d, fit_similarity3d, fit_similarity3d_linearized,
    similarity_closed_form,
)

# S-JTSK-like target system (X ≈ -740 km, Y ≈ -1040 km, heights ≈ 300 m)
X0_TRUE = np.array([-740_123.456, -1_040_654.321, 312.5])
ANG_TRUE = np.radians([1.3, -0.7, 123.4])        # ω, φ, κ
M_TRUE = 1000.0                                  # model in "km-like" units, 1e3 scale


def _model_points(n, seed=0):
    """Model coordinates: a 1.6 × 1.2 block with 0.06 height range (×1000 = metres)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.8, 0.8, n)
    y = rng.uniform(-0.6, 0.6, n)
    z = rng.uniform(0.0, 0.06, n) + 0.5
    return np.c_[x, y, z] + np.array([3.0, -2.0, 0.0])


def _similar(src, X0=X0_TRUE, m=M_TRUE, ang=ANG_TRUE):
    return X0 + m * src @ matrix_from_opk(*ang).T


def _params_true():
    return np.r_[X0_TRUE, M_TRUE, ANG_TRUE]


# ============================================================================ similarity
def test_similarity_exact_data():
    src = _model_points(6)
    dst = _similar(src)
    T = fit_similarity3d(src, dst)
    assert T.kind == "similarity"
    assert np.max(np.abs(T.residuals)) < 1e-8
    assert np.allclose(T.X0, X0_TRUE, atol=1e-7)
    assert T.m == pytest.approx(M_TRUE, rel=1e-12)
    assert np.allclose([T.omega, T.phi, T.kappa], ANG_TRUE, atol=1e-12)
    assert np.max(np.abs(T.apply(src) - dst)) < 1e-8
    assert T.redundancy == 3 * 6 - 7
    assert T.converged


def test_similarity_noisy_recovers_parameters_and_sigma0():
    sigma = 0.03                                               # 3 cm
    src = _model_points(40, seed=1)
    rng = np.random.default_rng(11)
    dst = _similar(src) + rng.normal(0.0, sigma, (40, 3))
    T = fit_similarity3d(src, dst)
    assert T.redundancy == 3 * 40 - 7
    assert 0.8 * sigma < T.sigma0 < 1.2 * sigma
    err = T.params - _params_true()
    assert np.all(np.abs(err) < 4.0 * T.std), (err, T.std)
    assert np.max(np.abs(T.X0 - X0_TRUE)) < 0.1                # metres
    assert np.max(np.abs(np.degrees(T.params[4:] - ANG_TRUE))) < 0.01
    assert abs(T.m / M_TRUE - 1) < 1e-4
    # residual bookkeeping: v = transformed(src) − dst, per-axis RMS, vᵀPv/r
    assert np.allclose(T.residuals, T.apply(src) - dst, atol=1e-9)
    assert np.allclose(T.rms, np.sqrt(np.mean(T.residuals ** 2, axis=0)))
    assert T.sigma0 == pytest.approx(np.sqrt(np.sum(T.residuals ** 2) / T.redundancy))
    assert np.allclose(T.cov, T.sigma0 ** 2 * T.cofactor)


def test_similarity_large_source_coordinates():
    """Both systems with survey-size coordinates (e.g. two national grids), m ≈ 1."""
    rng = np.random.default_rng(3)
    src = np.c_[rng.uniform(-1e3, 1e3, 10) - 600_000.0, rng.uniform(-1e3, 1e3, 10) - 1_100_000.0,
                rng.uniform(200, 400, 10)]
    ang = np.radians([0.002, -0.001, 0.3])
    dst = _similar(src, X0=np.array([-120.5, 4000.2, 45.0]), m=1.0000123, ang=ang)
    T = fit_similarity3d(src, dst)
    assert np.max(np.abs(T.residuals)) < 1e-8
    assert T.m == pytest.approx(1.0000123, abs=1e-12)
    assert np.allclose([T.omega, T.phi, T.kappa], ang, atol=1e-12)
    assert np.allclose(T.X0, [-120.5, 4000.2, 45.0], atol=1e-4)   # extrapolated to 1e6 m


def test_seed_linearisation_equals_rigorous():
    """The seed's linearised equations (seed 606-617), iterated, converge to the same solution."""
    src = _model_points(15, seed=4)
    rng = np.random.default_rng(5)
    dst = _similar(src) + rng.normal(0.0, 0.05, (15, 3))
    W = rng.uniform(0.5, 2.0, (15, 3))
    A = fit_similarity3d(src, dst, W)
    B = fit_similarity3d_linearized(src, dst, W)
    C = fit_similarity3d(src, dst, W, method="seed")
    for T in (B, C):
        assert np.allclose(T.X0, A.X0, rtol=0, atol=1e-6)
        assert T.m == pytest.approx(A.m, rel=1e-11)
        assert np.allclose(T.params[4:], A.params[4:], atol=1e-11)
        assert np.allclose(T.residuals, A.residuals, atol=1e-7)
        assert T.sigma0 == pytest.approx(A.sigma0, rel=1e-8)
        assert np.allclose(T.std, A.std, rtol=1e-6)
    assert "seed" in B.method


def test_seed_linearisation_identity_start():
    """The seed's literal assumption (seed 597): model roughly aligned, m ≈ 1."""
    src = _model_points(8, seed=6) * 1000.0
    ang = np.radians([0.8, 1.1, -4.0])
    dst = _similar(src, m=1.02, ang=ang)
    T = fit_similarity3d_linearized(src, dst, initial="identity")
    assert np.max(np.abs(T.residuals)) < 1e-8
    assert T.m == pytest.approx(1.02, rel=1e-12)
    assert np.allclose([T.omega, T.phi, T.kappa], ang, atol=1e-12)
    assert T.iterations > 1


def test_per_point_weights():
    src = _model_points(10, seed=7)
    dst = _similar(src)
    dst_bad = dst.copy()
    dst_bad[3] += [5.0, -4.0, 3.0]                            # a blunder
    w = np.ones(10)
    w[3] = 0.0
    T = fit_similarity3d(src, dst_bad, w)
    assert np.max(np.abs(np.delete(T.residuals, 3, axis=0))) < 1e-8
    assert np.allclose(T.residuals[3], -np.array([5.0, -4.0, 3.0]), atol=1e-6)  # still reported
    assert T.redundancy == 3 * 9 - 7
    # scaling all weights leaves the estimate and the std unchanged, sigma0 scales by sqrt(c)
    rng = np.random.default_rng(8)
    noisy = dst + rng.normal(0, 0.02, dst.shape)
    A = fit_similarity3d(src, noisy)
    B = fit_similarity3d(src, noisy, np.full(10, 4.0))
    assert np.allclose(A.params, B.params, atol=1e-9)
    assert B.sigma0 == pytest.approx(2.0 * A.sigma0)
    assert np.allclose(A.std, B.std)


def test_xy_only_and_z_only_control():
    """Planimetric and height control points via per-coordinate weights (NaN = not observed)."""
    src = _model_points(12, seed=9)
    dst = _similar(src)
    rng = np.random.default_rng(10)
    dst_obs = dst + rng.normal(0, 0.01, dst.shape)
    W = np.ones((12, 3))
    W[3:7, 2] = 0.0                       # 4 XY-only points
    W[7:12, 0:2] = 0.0                    # 5 Z-only points (3 full XYZ points remain: 0..2)
    dst_obs[3:7, 2] = np.nan
    dst_obs[7:12, 0:2] = np.nan
    T = fit_similarity3d(src, dst_obs, W)
    assert T.redundancy == (3 * 3 + 2 * 4 + 5) - 7
    assert np.allclose(T.params, _params_true(), atol=np.r_[0.05, 0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4])
    rows = T.residual_table(ids=[f"P{i}" for i in range(12)])
    assert rows[3]["vZ"] is None and rows[3]["vX"] is not None
    assert rows[8]["vX"] is None and rows[8]["vY"] is None and rows[8]["vZ"] is not None
    assert np.all(np.isfinite(T.residuals))
    # with only 2 full points the seed-style fallback start (ω = φ = 0) is used
    W2 = W.copy()
    W2[2, 2] = 0.0
    d2 = dst_obs.copy()
    d2[2, 2] = np.nan
    T2 = fit_similarity3d(src, d2, W2)
    T2s = fit_similarity3d_linearized(src, d2, W2)
    assert np.allclose(T2.params, _params_true(), atol=np.r_[0.1, 0.1, 0.1, 0.1, 2e-4, 2e-4, 2e-4])
    assert np.allclose(T2s.params, T2.params, atol=1e-7)


def test_exact_fit_has_no_sigma0_never_nan():
    src = _model_points(3, seed=12)
    dst = _similar(src) + np.array([[0.01, 0, 0], [0, 0.02, 0], [0, 0, -0.01]])
    T = fit_similarity3d(src, dst)
    assert T.redundancy == 2
    src = src @ matrix_from_opk(0.3, 0.5, 0.0).T              # 3 points: a tilted plane
    sc = np.array([1000.5, 999.0, 1001.0])
    A = fit_affine3d(src, X0_TRUE + (src * sc) @ matrix_from_opk(*ANG_TRUE).T)
    assert np.allclose(A.scales, sc, rtol=1e-9)
    assert np.max(np.abs(A.residuals)) < 1e-8
    assert A.redundancy == 0
    assert A.sigma0 is None and A.std is None and A.cov is None
    assert A.cofactor is not None and np.all(np.isfinite(A.cofactor))
    d = A.to_dict()
    assert d["sigma0"] is None and d["std"] is None
    json.dumps(d)


def test_to_dict_inverse_and_residual_table():
    src = _model_points(7, seed=13)
    rng = np.random.default_rng(14)
    dst = _similar(src) + rng.normal(0, 0.02, (7, 3))
    T = fit_similarity3d(src, dst)
    d = T.to_dict()
    json.dumps(d)
    assert d["kappa_deg"] == pytest.approx(np.degrees(T.kappa))
    assert d["std"]["kappa_deg"] == pytest.approx(np.degrees(T.std[6]))
    assert d["redundancy"] == 14 and d["m"] == pytest.approx(T.m)
    inv = T.inverse()
    assert inv.kind == "similarity" and inv.m == pytest.approx(1.0 / T.m)
    assert np.allclose(inv.apply(T.apply(src)), src, atol=1e-12)
    assert np.allclose(inv.inverse().apply(src), T.apply(src), atol=1e-7)
    rows = T.residual_table()
    assert [r["id"] for r in rows] == list(range(7))
    assert rows[2]["vY"] == pytest.approx(T.residuals[2, 1])
    assert isinstance(T, Transform3D)


def test_closed_form_reflection_guard():
    src = _model_points(6, seed=15)
    mirrored = src * np.array([1.0, -1.0, 1.0])               # a reflection, not a rotation
    X0, m, R = similarity_closed_form(src, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)


# ============================================================================ affine
def test_affine9_recovers_parameters():
    src = _model_points(25, seed=16)
    src[:, 2] += np.linspace(0, 0.3, 25)                      # more height range
    sc = np.array([1000.4, 999.1, 1002.0])
    R = matrix_from_opk(*ANG_TRUE)
    dst = X0_TRUE + (src * sc) @ R.T
    A = fit_affine3d(src, dst)
    assert A.kind == "affine9" and A.redundancy == 3 * 25 - 9
    assert np.max(np.abs(A.residuals)) < 1e-8
    assert np.allclose(A.scales, sc, rtol=1e-11)
    assert np.allclose([A.omega, A.phi, A.kappa], ANG_TRUE, atol=1e-11)
    assert np.allclose(A.X0, X0_TRUE, atol=1e-6)
    assert np.allclose(A.matrix, R * sc)
    rng = np.random.default_rng(17)
    An = fit_affine3d(src, dst + rng.normal(0, 0.02, dst.shape))
    assert 0.7 * 0.02 < An.sigma0 < 1.3 * 0.02
    assert np.all(np.abs(An.params - np.r_[X0_TRUE, ANG_TRUE, sc]) < 4 * An.std)
    # a similarity is a special affine: the scales all come out ≈ m
    S = fit_affine3d(src, _similar(src))
    assert np.allclose(S.scales, M_TRUE, rtol=1e-11)
    # the inverse of an affine is a general affine
    assert np.allclose(A.inverse().apply(dst), src, atol=1e-9)


def test_affine12_recovers_general_matrix():
    rng = np.random.default_rng(18)
    src = _model_points(10, seed=19)
    src[:, 2] += rng.uniform(0, 0.4, 10)
    Amat = 1000.0 * (np.eye(3) + rng.normal(0, 0.05, (3, 3)))
    dst = X0_TRUE + src @ Amat.T
    T = fit_affine12(src, dst)
    assert T.kind == "affine12" and T.redundancy == 3 * 10 - 12
    assert np.allclose(T.matrix, Amat, rtol=1e-10)
    assert np.allclose(T.X0, X0_TRUE, atol=1e-6)
    assert np.max(np.abs(T.residuals)) < 1e-8
    Tn = fit_affine12(src, dst + rng.normal(0, 0.01, dst.shape))
    assert np.all(np.abs(Tn.params - np.r_[X0_TRUE, Amat.ravel()]) < 4.5 * Tn.std)


# ============================================================================ errors
def test_too_few_points():
    src = _model_points(4)
    dst = _similar(src)
    with pytest.raises(TooFewPointsError):
        fit_similarity3d(src[:2], dst[:2])
    with pytest.raises(TooFewPointsError):
        fit_similarity3d_linearized(src[:2], dst[:2])
    with pytest.raises(TooFewPointsError):
        fit_affine3d(src[:2], dst[:2])
    with pytest.raises(TooFewPointsError):
        fit_affine12(src[:3], dst[:3])
    W = np.ones((3, 3))
    W[:, 2] = 0.0                         # 3 XY-only points: 6 observations < 7 unknowns
    with pytest.raises(TooFewPointsError):
        fit_similarity3d(src[:3], dst[:3], W)


def test_collinear_and_coincident_points():
    t = np.linspace(0, 1, 5)[:, None]
    line = np.array([1.0, 2.0, 3.0]) + t * np.array([0.3, -0.2, 0.1])
    with pytest.raises(CollinearPointsError):
        fit_similarity3d(line, _similar(line))
    with pytest.raises(CollinearPointsError):
        fit_affine3d(line, _similar(line))
    same = np.tile([[1.0, 2.0, 3.0]], (4, 1))
    with pytest.raises(CollinearPointsError):
        fit_similarity3d(same, _similar(same))
    assert issubclass(CollinearPointsError, DegenerateGeometryError)


def test_coplanar_points_fail_for_affine_only():
    rng = np.random.default_rng(20)
    plane = np.c_[rng.uniform(-1, 1, (8, 2)), np.full(8, 0.5)]
    dst = _similar(plane)
    T = fit_similarity3d(plane, dst)                          # fine for a similarity
    assert np.max(np.abs(T.residuals)) < 1e-8
    with pytest.raises(CoplanarControlError):                # plane z = const: mz undetermined
        fit_affine3d(plane, dst)
    with pytest.raises(CoplanarControlError):
        fit_affine12(plane, dst)
    # a tilted plane still determines the 9-parameter affine (3 points suffice, seed 587),
    # never the general 12-parameter one
    tilted = plane @ matrix_from_opk(0.4, -0.3, 0.2).T
    sc = np.array([1000.0, 1001.0, 998.0])
    dst_t = X0_TRUE + (tilted * sc) @ matrix_from_opk(*ANG_TRUE).T
    A = fit_affine3d(tilted, dst_t)
    assert np.allclose(A.scales, sc, rtol=1e-9)
    with pytest.raises(CoplanarControlError):
        fit_affine12(tilted, dst_t)


def test_datum_defect_and_bad_input():
    src = _model_points(6, seed=21)
    dst = _similar(src)
    W = np.ones((6, 3))
    W[:, 2] = 0.0                                             # no height observed at all
    with pytest.raises(DatumError):
        fit_similarity3d(src, dst, W)
    bad = dst.copy()
    bad[1, 0] = np.nan
    with pytest.raises(InputError):
        fit_similarity3d(src, bad)                            # NaN with a positive weight
    with pytest.raises(InputError):
        fit_similarity3d(src, dst, -np.ones(6))
    with pytest.raises(InputError):
        fit_similarity3d(src, dst[:5])
