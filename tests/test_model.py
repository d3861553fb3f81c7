"""Model formation and scale transfer (engine.orientation.model, seed 732-777) on synthetic strips."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.geometry.collinearity import project
from engine.errors import DegenerateGeometryError, InputError, ParallelRaysError, TooFewPointsError
from engine.orientation.model import chain_models, form_model, ray_scale_factors, scale_transfer
from engine.geometry.rotation import matrix_from_opk

F = 153.0  # mm


def _strip(n_photos=3, seed=0):
    """Near-vertical photos along X at 1000 m height, 600 m base, ground points below."""
    rng = np.random.default_rng(seed)
    Cs = np.array([[600.0 * i, rng.normal(0, 5), 1000 + rng.normal(0, 5)] for i in range(n_photos)])
    Rs = [matrix_from_opk(*rng.normal(0, 0.02, 3)) for _ in range(n_photos)]
    pts = np.column_stack([rng.uniform(-300, 600 * (n_photos - 1) + 300, 200),
                           rng.uniform(-400, 400, 200), rng.uniform(0, 80, 200)])
    return Cs, Rs, pts


def _dependent_model(Cs, Rs, i, j):
    """Truth of a dependent pair (i left, j right): model frame = photo i frame, b_x = 1."""
    Ri, Ci = Rs[i], Cs[i]
    s = 1.0 / (Ri.T @ (Cs[j] - Ci))[0]
    to_model = lambda X: s * (np.atleast_2d(X) - Ci) @ Ri  # rows s·Riᵀ(X − Ci)  # noqa: E731
    cams = ((np.eye(3), np.zeros(3)), (Ri.T @ Rs[j], to_model(Cs[j])[0]))
    return s, to_model, cams


def _visible(X, Cs, Rs, photos, half=115.0):
    ok = np.ones(len(X), bool)
    for p in photos:
        xy = project(X, Rs[p], Cs[p], F)
        ok &= np.all(np.abs(xy) < half, axis=1)
    return ok


def test_exact_pair_recovers_model_coordinates():
    Cs, Rs, pts = _strip(2, seed=1)
    _, to_model, (camL, camR) = _dependent_model(Cs, Rs, 0, 1)
    sel = _visible(pts, Cs, Rs, [0, 1])
    X = pts[sel]
    assert len(X) > 20
    xyL, xyR = project(X, Rs[0], Cs[0], F), project(X, Rs[1], Cs[1], F)
    ids = [f"p{k}" for k in range(len(X))]
    m = form_model(xyL, xyR, camL, camR, F, F, ids=ids, names=("1", "2"))
    truth = to_model(X)
    assert np.abs(m.xyz - truth).max() < 1e-9
    assert np.abs(m.residuals).max() < 1e-9 and np.abs(m.ray_gap).max() < 1e-9
    assert np.allclose(m.base, camR[1]) and m.base[0] == pytest.approx(1.0)
    assert np.allclose(m.points["p3"], truth[3], atol=1e-9)
    # the seed's ray scale factors (seed 760) reproduce the same points (seed 770)
    pL = np.column_stack([xyL, np.full(len(X), -F)]) @ camL[0].T
    pR = np.column_stack([xyR, np.full(len(X), -F)]) @ camR[0].T
    mL, mP = ray_scale_factors(m.base, pL, pR)
    assert np.allclose(mL, m.m_left, rtol=1e-9) and np.allclose(mP, m.m_right, rtol=1e-9)
    assert np.abs(mL[:, None] * pL - truth).max() < 1e-9
    assert np.abs(mP[:, None] * pR + m.base - truth).max() < 1e-9
    json.dumps(m.to_dict())


def test_noisy_pair_parallax_and_precision():
    Cs, Rs, pts = _strip(2, seed=2)
    _, to_model, (camL, camR) = _dependent_model(Cs, Rs, 0, 1)
    X = pts[_visible(pts, Cs, Rs, [0, 1])]
    rng = np.random.default_rng(7)
    s = 0.004  # mm
    xyL = project(X, Rs[0], Cs[0], F) + rng.normal(0, s, (len(X), 2))
    xyR = project(X, Rs[1], Cs[1], F) + rng.normal(0, s, (len(X), 2))
    m = form_model(xyL, xyR, camL, camR, F, sigma=s)
    assert m.redundancy == len(X)
    assert 0.8 < m.sigma0 < 1.2                       # pooled σ0 with a correct a-priori σ
    # ray gap = shortest distance between the two rays, computed independently
    dL = np.column_stack([xyL, np.full(len(X), -F)])
    dR = np.column_stack([xyR, np.full(len(X), -F)]) @ camR[0].T
    nrm = np.cross(dL, dR)
    gap = (nrm @ camR[1]) / np.linalg.norm(nrm, axis=1)
    assert np.allclose(m.ray_gap, gap, rtol=1e-9, atol=1e-15)
    # py in photo units ~ the y-noise of the two images (√2·σ), v_y opposite in the two photos
    assert 0.5 * s < np.sqrt(np.mean(m.py ** 2)) < 2.5 * s
    # the errors are consistent with the covariance (normalised squared error ~ χ²₃)
    e = m.xyz - to_model(X)
    chi2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(m.covs), e)
    assert 1.5 < chi2.mean() < 5.0
    # a-priori covariance equals N⁻¹ with the given σ
    ma = form_model(xyL, xyR, camL, camR, F, sigma=s, covariance="a-priori")
    assert np.allclose(ma.covs, m.cofactor) and np.allclose(m.covs, m.sigma0 ** 2 * m.cofactor)
    mo = form_model(xyL, xyR, camL, camR, F, sigma=s, orientation_dof=5)
    assert mo.redundancy == len(X) - 5 and mo.sigma0 > m.sigma0


def _pair_model(Cs, Rs, pts, i, rng=None, noise=0.0, **kw):
    """The model of photos i, i + 1 of a strip (photo coordinates with normal noise σ = ``noise``
    when ``rng`` is given, left photo first) and its true scale; ``kw`` go to form_model."""
    sc, _, (camL, camR) = _dependent_model(Cs, Rs, i, i + 1)
    sel = _visible(pts, Cs, Rs, [i, i + 1])
    X = pts[sel]
    ids = [f"p{k}" for k in np.flatnonzero(sel)]
    xy = [project(X, Rs[j], Cs[j], F) for j in (i, i + 1)]
    if rng is not None:
        xy = [v + rng.normal(0, noise, (len(X), 2)) for v in xy]
    return form_model(xy[0], xy[1], camL, camR, F, ids=ids, names=(str(i), str(i + 1)), **kw), sc


def test_scale_transfer_recovers_scale_ratio_and_chains_a_strip():
    Cs, Rs, pts = _strip(4, seed=3)
    models, truths = [], []
    for i in range(3):
        m, s = _pair_model(Cs, Rs, pts, i, frame=f"model {i}{i + 1}")
        models.append(m)
        truths.append(s)
    st = scale_transfer(models[0], models[1])
    assert st.common_photo == "1" and len(st.ids) >= 5
    assert st.k == pytest.approx(truths[0] / truths[1], rel=1e-10)
    assert np.allclose(st.k_points, st.k, rtol=1e-9) and st.rms < 1e-9
    # model b expressed in model a's frame: photo 2 where model a's truth puts it
    s0, to_model0, _ = _dependent_model(Cs, Rs, 0, 1)
    R2, C2 = st.model.cameras["2"]
    assert np.allclose(C2, to_model0(Cs[2])[0], atol=1e-9)
    assert np.allclose(R2, Rs[0].T @ Rs[2], atol=1e-12)
    ib = st.model.index(st.ids)
    assert np.allclose(st.model.xyz, to_model0(pts[[int(i[1:]) for i in st.model.ids]]), atol=1e-9)
    assert np.allclose(st.model.xyz[ib], models[0].xyz[models[0].index(st.ids)], atol=1e-9)
    # the whole strip in the first model's frame
    chained, transfers = chain_models(models)
    assert len(transfers) == 2
    R3, C3 = chained[2].cameras["3"]
    assert np.allclose(C3, to_model0(Cs[3])[0], atol=1e-9)
    assert np.allclose(R3, Rs[0].T @ Rs[3], atol=1e-12)
    json.dumps(st.to_dict())


def test_scale_transfer_with_noise_has_consistent_precision():
    Cs, Rs, pts = _strip(3, seed=4)
    rng = np.random.default_rng(11)
    s = 0.003
    models, scales = [], []
    for i in range(2):
        m, sc = _pair_model(Cs, Rs, pts, i, rng=rng, noise=s, sigma=s)
        models.append(m)
        scales.append(sc)
    k_true = scales[0] / scales[1]
    st = scale_transfer(models[0], models[1])
    assert st.std_k is not None and st.std_k < 1e-3 * k_true
    assert abs(st.k - k_true) < 4 * st.std_k
    eq = scale_transfer(models[0], models[1], weighting="equal")
    assert abs(eq.k - k_true) < 4 * eq.std_k
    one = scale_transfer(models[0], models[1], st.ids[:1])
    assert one.std_k is None and one.std_k_apriori > 0


def test_model_errors():
    Cs, Rs, pts = _strip(2, seed=5)
    _, _, (camL, camR) = _dependent_model(Cs, Rs, 0, 1)
    X = pts[_visible(pts, Cs, Rs, [0, 1])][:5]
    xyL, xyR = project(X, Rs[0], Cs[0], F), project(X, Rs[1], Cs[1], F)
    with pytest.raises(InputError):
        form_model(xyL, xyR[:4], camL, camR, F)
    with pytest.raises(InputError):
        form_model(xyL, xyR, camL, camR, F, ids=["a"] * 5)
    with pytest.raises(InputError):
        form_model(xyL, xyR, (np.ones((3, 3)), np.zeros(3)), camR, F)
    with pytest.raises(TooFewPointsError):
        form_model(np.empty((0, 2)), np.empty((0, 2)), camL, camR, F)
    with pytest.raises(DegenerateGeometryError):
        form_model(xyL, xyR, camL, (camR[0], np.zeros(3)), F)
    # the same ray in both photos of a pair with parallel cameras: parallel rays
    with pytest.raises(ParallelRaysError):
        form_model(xyL, xyL, camL, (np.eye(3), np.array([1e-9, 0, 0])), F)
    with pytest.raises(ParallelRaysError):
        ray_scale_factors([0, 1, 0], [[0, 0, -1.0]], [[0, 0.1, -1.0]])
    m = form_model(xyL, xyR, camL, camR, F, ids=list("abcde"), names=("0", "1"))
    m2 = form_model(xyL, xyR, camL, camR, F, ids=list("vwxyz"), names=("1", "2"))
    with pytest.raises(TooFewPointsError):
        scale_transfer(m, m2)
    with pytest.raises(InputError):
        scale_transfer(m, m2, ["q"])
    with pytest.raises(InputError):
        scale_transfer(m, m)  # same two photos: nothing to chain
