"""Distances with σ from the joint covariance of the bundle (engine.measurement.distance,
BundleResult.points_covariance): against a Monte Carlo of the adjustment itself."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from engine.adjustment.bundle import BundleOptions, bundle_adjust
from engine.errors import CollinearPointsError, InputError
from engine.geometry.collinearity import project_with_depth
from engine.geometry.local_frame import local_frame, similarity_scale
from engine.geometry.rotation import matrix_from_opk
from engine.measurement.distance import distance_with_sigma, point_with_sigma
from engine.synthetic.blocks import close_range

NOISE_PX = 0.5
BAR_SIGMA = 1e-4  # close_range's scale bar σ [m]
#: pairs: two eliminated points 0.24 m apart, a scale-bar end (a point of the reduced system)
#: and an eliminated point, the two ends of the scale bar (both in the reduced system)
PAIRS = (("P024", "P038"), ("P001", "P006"), ("P000", "P001"))


def _block():
    p, truth_eo, truth_pts = close_range(seed=4, n_img=8, n_pts=40, noise_px=NOISE_PX)
    cam = p.cameras["nikon"]
    true_uv = []
    for o in p.observations:
        C, opk = truth_eo[o.image]
        xy, _ = project_with_depth(truth_pts[o.point][None], matrix_from_opk(*opk), C, cam.f)
        true_uv.append(cam.photo_to_pixel_distorted(xy)[0])
    d_true = float(np.linalg.norm(truth_pts["P000"] - truth_pts["P001"]))
    return p, truth_eo, truth_pts, np.array(true_uv), d_true


def _realisation(p, truth_eo, truth_pts, true_uv, d_true, seed):
    rng = np.random.default_rng(seed)
    q = copy.deepcopy(p)
    noise = rng.normal(0, NOISE_PX, true_uv.shape)
    for o, uv, e in zip(q.observations, true_uv, noise):
        o.uv = uv + e
    q.distances[0].distance = d_true + rng.normal(0, BAR_SIGMA)
    for iid, (C, opk) in truth_eo.items():
        q.images[iid].X0, q.images[iid].opk = C.copy(), opk.copy()
    for pid, X in truth_pts.items():
        q.points[pid].XYZ = X.copy()
    return q


@pytest.fixture(scope="module")
def block():
    return _block()


@pytest.fixture(scope="module")
def adjusted(block):
    q = _realisation(*block, seed=7)
    return q, bundle_adjust(q, BundleOptions(datum="free"))


def test_joint_blocks_equal_the_point_covariances(adjusted):
    _, r = adjusted
    ids = ["P000", "P012", "P001", "P030"]  # scale-bar ends (reduced system) and eliminated points
    C = r.points_covariance(ids)
    assert C.shape == (12, 12)
    for k, pid in enumerate(ids):
        np.testing.assert_allclose(C[3 * k:3 * k + 3, 3 * k:3 * k + 3], r.point_covariance(pid), rtol=1e-9, atol=1e-20)
    assert np.all(np.linalg.eigvalsh(C) > -1e-12 * np.abs(C).max())
    # the order of the ids only permutes the matrix
    C2 = r.points_covariance(ids[::-1])
    perm = np.concatenate([np.arange(3 * k, 3 * k + 3) for k in range(3, -1, -1)])
    np.testing.assert_allclose(C2, C[np.ix_(perm, perm)], rtol=1e-12, atol=1e-22)
    with pytest.raises(KeyError):
        r.points_covariance(["P000", "nope"])
    assert "joint_covariance" not in r.to_dict()
    assert type(r).from_dict(r.to_dict()).points_covariance(ids) is None


def test_distance_sigma_against_monte_carlo(block, adjusted):
    """≥ 200 noisy repetitions of the whole adjustment (image noise 0.5 px, scale bar 0.1 mm):
    the joint σ of each distance agrees with the Monte Carlo spread within 15 % (the Monte
    Carlo σ itself has ~5 % standard error); the σ with the cross term dropped overstates it by
    more than 30 % (1.6–2.6 times for these pairs)."""
    q, r = adjusted
    n_rep = 200
    dist = np.empty((n_rep, len(PAIRS)))
    for k in range(n_rep):
        rk = bundle_adjust(_realisation(*block, seed=1000 + k), BundleOptions(datum="free", compute_covariance=False))
        X = rk.point_coordinates()
        dist[k] = [np.linalg.norm(X[b] - X[a]) for a, b in PAIRS]
    mc = dist.std(axis=0, ddof=1)
    s0 = r.sigma0
    assert 0.9 < s0 < 1.1
    for j, (a, b) in enumerate(PAIRS):
        m = distance_with_sigma(r, a, b)
        joint, indep = m.sigma / s0, m.sigma_independent / s0  # a-priori σ0 = 1, as the simulation
        assert joint == pytest.approx(mc[j], rel=0.15), (a, b, joint, mc[j])
        assert indep > 1.3 * mc[j], (a, b, indep, mc[j])  # the cross term dropped: σ overstated


def test_distance_in_a_scaled_local_frame(adjusted):
    _, r = adjusted
    X = r.point_coordinates()
    m0 = distance_with_sigma(r, "P012", "P030")
    assert m0.distance == pytest.approx(np.linalg.norm(X["P030"] - X["P012"]), rel=1e-14)
    T = local_frame(X["P000"], X["P001"], X["P005"])
    m1 = distance_with_sigma(r, "P012", "P030", T)
    assert m1.distance == pytest.approx(m0.distance, rel=1e-12) and m1.sigma == pytest.approx(m0.sigma, rel=1e-12)
    np.testing.assert_allclose(m1.vector, T.apply(X["P030"]) - T.apply(X["P012"]), atol=1e-12)
    S = similarity_scale(2.5)
    m2 = distance_with_sigma(r, "P012", "P030", S)
    assert m2.distance == pytest.approx(2.5 * m0.distance, rel=1e-12)
    assert m2.sigma == pytest.approx(2.5 * m0.sigma, rel=1e-12)
    pt = point_with_sigma(r, "P012", T)
    np.testing.assert_allclose(pt.XYZ, T.apply(X["P012"]), atol=1e-12)
    A = T.matrix
    np.testing.assert_allclose(pt.cov, A @ r.point_covariance("P012") @ A.T, rtol=1e-10, atol=1e-22)
    assert np.sum(pt.sigma ** 2) == pytest.approx(np.trace(r.point_covariance("P012")), rel=1e-10)
    assert m1.to_dict()["sigma"] == pytest.approx(m1.sigma)
    with pytest.raises(InputError):
        distance_with_sigma(r, "P012", "nope")
    with pytest.raises(CollinearPointsError):
        distance_with_sigma(r, "P012", "P012")
