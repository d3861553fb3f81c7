"""Absolute orientation of a model (engine.orientation.absolute_orientation, seed 576-620) and the EO of its
photos in object space (orient_model)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.orientation.absolute_orientation import absolute_orientation, orient_model
from engine.geometry.collinearity import project
from engine.errors import CollinearPointsError, InputError, TooFewPointsError
from engine.orientation.model import form_model
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix

OMEGA, PHI, KAPPA = 0.03, -0.02, 1.1
X0 = np.array([-742100.0, -1043500.0, 310.0])  # S-JTSK-sized coordinates


def _model_points(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.3, 1.3, n), rng.uniform(-0.7, 0.7, n), rng.uniform(-1.6, -1.4, n)])


def test_similarity_exact_and_with_check_points():
    x = _model_points(10, 0)
    R = matrix_from_opk(OMEGA, PHI, KAPPA)
    m = 1234.5
    X = X0 + m * x @ R.T
    ids = [f"G{i}" for i in range(10)]
    r = absolute_orientation(x, X, ids, check_ids=ids[6:])
    T = r.transform
    assert T.kind == "similarity" and r.redundancy == 3 * 6 - 7
    assert abs(T.m - m) < 1e-9 * m and np.allclose(T.X0, X0, atol=1e-6)
    assert np.allclose([T.omega, T.phi, T.kappa], [OMEGA, PHI, KAPPA], atol=1e-12)
    assert r.control_ids == ids[:6] and r.check_ids == ids[6:]
    assert max(np.abs(v).max() for v in r.check_errors.values()) < 1e-6
    # noise: control residuals and check-point errors at the noise level
    rng = np.random.default_rng(1)
    s = 0.05
    Xn = X + rng.normal(0, s, X.shape)
    r = absolute_orientation(x, Xn, ids, check_ids=ids[6:])
    assert 0.4 * s < r.sigma0 < 2.0 * s
    assert all(0.2 * s < e < 3 * s for e in r.rmse_check)
    assert r.rmse_check_total == pytest.approx(np.sqrt(sum(e ** 2 for e in r.rmse_check)))
    for i in r.control_ids:  # v = transformed − object
        k = ids.index(i)
        assert np.allclose(r.residuals[i], r.apply(x[k]) - Xn[k])
    json.dumps(r.to_dict())


def test_affine9_recovers_axis_scales():
    x = _model_points(12, 2)
    R = matrix_from_opk(OMEGA, PHI, KAPPA)
    sc = np.array([1000.0, 1003.0, 995.0])
    X = X0 + (x * sc) @ R.T
    r = absolute_orientation(x, X, kind="affine9", check_ids=[9, 10, 11])
    T = r.transform
    assert r.redundancy == 3 * 9 - 9
    assert np.allclose(T.scales, sc, rtol=1e-10)
    assert np.allclose([T.omega, T.phi, T.kappa], [OMEGA, PHI, KAPPA], atol=1e-10)
    assert all(e < 1e-6 for e in r.rmse_check)
    # a similarity cannot absorb the differential scale: the check points show it
    rs = absolute_orientation(x, X, check_ids=[9, 10, 11])
    assert rs.sigma0 > 0.1 and rs.rmse_check_total > 0.1


def test_planimetric_and_height_control():
    x = _model_points(6, 3)
    R = matrix_from_opk(OMEGA, PHI, KAPPA)
    X = X0 + 800.0 * x @ R.T
    Xc = X.copy()
    Xc[0:2, 2] = np.nan      # 2 planimetric points
    Xc[2:5, 0:2] = np.nan    # 3 height points
    r = absolute_orientation(x, Xc, check_ids=[5])
    assert r.redundancy == 4 + 3 - 7
    assert r.transform.m == pytest.approx(800.0, rel=1e-10)
    assert np.abs(r.check_errors[5]).max() < 1e-6
    assert np.isnan(r.residuals[0][2]) and np.isnan(r.residuals[2][0])
    # 2 full + 1 height point is the classical minimum
    Xm = np.full_like(X, np.nan)
    Xm[0:2], Xm[2, 2] = X[0:2], X[2, 2]
    r = absolute_orientation(x[:3], Xm[:3])
    assert r.redundancy == 0 and r.sigma0 is None
    assert np.allclose(r.transform.X0, X0, atol=1e-5)


def test_errors_for_insufficient_or_collinear_control():
    x = _model_points(5, 4)
    X = X0 + 900.0 * x
    with pytest.raises(TooFewPointsError):
        absolute_orientation(x[:2], X[:2])
    with pytest.raises(TooFewPointsError):  # 3 full points of which 1 is a check point
        absolute_orientation(x[:3], X[:3], check_ids=[2])
    Xp = X.copy()
    Xp[:, 2] = np.nan
    with pytest.raises(TooFewPointsError):  # planimetric control only: no tilt
        absolute_orientation(x, Xp)
    Xz = X.copy()
    Xz[1:, 0:2] = np.nan
    with pytest.raises(TooFewPointsError):  # 1 XY point: no scale / κ
        absolute_orientation(x, Xz)
    with pytest.raises(TooFewPointsError):  # affine9 needs 9 coordinates / 3 XY points
        absolute_orientation(x[:3], np.where([[1, 1, 1], [1, 1, 1], [0, 0, 1]], X[:3], np.nan), kind="affine9")
    t = np.linspace(0, 1, 5)[:, None]
    xl = np.array([0.1, 0.2, -1.5]) + t * np.array([1.0, 0.3, 0.05])
    with pytest.raises(CollinearPointsError):
        absolute_orientation(xl, X0 + 900 * xl)
    # full points spread out, but the only height points lie on one line
    xh = np.vstack([xl[:3], [[0.5, 0.9, -1.4], [0.9, -0.6, -1.6]]])
    Xh = X0 + 900 * xh
    Xh[3:, 2] = np.nan
    Xh[:3, 0:2] = np.nan
    with pytest.raises(CollinearPointsError):
        absolute_orientation(xh, Xh)
    with pytest.raises(InputError):
        absolute_orientation(x, X, kind="helmert")
    with pytest.raises(InputError):
        absolute_orientation(x, X, check_ids=["nope"])
    with pytest.raises(InputError):
        absolute_orientation(x, X[:4])


def test_stepwise_chain_recovers_exterior_orientation():
    """Synthetic pair: model by dependent relative orientation (exact), absolute orientation on
    4 full GCPs → EO of both photos and the object coordinates of the tie points."""
    rng = np.random.default_rng(5)
    f = 152.0
    Cs = np.array([[1000.0, 2000.0, 1500.0], [1800.0, 2010.0, 1505.0]])
    Rs = [matrix_from_opk(0.01, -0.02, 0.3), matrix_from_opk(-0.015, 0.01, 0.31)]
    P = np.column_stack([rng.uniform(1100, 1700, 30), rng.uniform(1600, 2400, 30), rng.uniform(100, 200, 30)])
    # model frame of a dependent pair: photo 1 frame, b_x = 1
    s = 1.0 / (Rs[0].T @ (Cs[1] - Cs[0]))[0]
    camL = (np.eye(3), np.zeros(3))
    camR = (Rs[0].T @ Rs[1], s * Rs[0].T @ (Cs[1] - Cs[0]))
    sig = 0.002
    xy = [project(P, Rs[i], Cs[i], f) + rng.normal(0, sig, (30, 2)) for i in range(2)]
    ids = [f"P{i}" for i in range(30)]
    model = form_model(xy[0], xy[1], camL, camR, f, ids=ids, names=("a", "b"), sigma=sig)
    gcp = ids[:4]
    ao = absolute_orientation(model.xyz[:4], P[:4], gcp)
    assert ao.transform.m == pytest.approx(1.0 / s, rel=1e-3)
    om = orient_model(model, ao)
    for i, name in enumerate("ab"):
        e = om.eo[name]
        assert np.abs(e["X0"] - Cs[i]).max() < 1.0
        assert np.abs(np.asarray(e["opk"]) - opk_from_matrix(Rs[i])).max() < 1e-3
        assert np.all(e["std"] > 0)
        # exterior orientation consistent with the transformation
        assert np.allclose(e["R"], ao.R @ model.cameras[name][0])
    err = om.xyz[4:] - P[4:]
    assert np.sqrt(np.mean(err ** 2)) < 0.3
    # covariance: the model's covariance scaled by m² (rotated), plus the transformation's share
    bare = orient_model(model, ao, include_transform_cov=False)
    A = ao.transform.matrix
    assert np.allclose(bare.covs[7], A @ model.covs[7] @ A.T)
    assert np.trace(bare.covs[7]) == pytest.approx(ao.m ** 2 * np.trace(model.covs[7]), rel=1e-9)
    assert np.all(np.einsum("nii->n", om.covs) >= np.einsum("nii->n", bare.covs))
    json.dumps(om.to_dict())
    # exact data: the chain is exact
    xy = [project(P, Rs[i], Cs[i], f) for i in range(2)]
    model = form_model(xy[0], xy[1], camL, camR, f, ids=ids, names=("a", "b"))
    ao = absolute_orientation(model.xyz[:4], P[:4], gcp, check_ids=None)
    om = orient_model(model, ao)
    for i, name in enumerate("ab"):
        assert np.abs(om.eo[name]["X0"] - Cs[i]).max() < 1e-7
        assert np.allclose(om.eo[name]["R"], Rs[i], atol=1e-12)
    assert np.abs(om.xyz - P).max() < 1e-7
