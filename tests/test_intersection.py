"""Forward intersection: the seed's closed two-ray formula, n-ray least squares, RC-30 data."""
import numpy as np
import pytest
import yaml

from engine.geometry.collinearity import project
from engine.errors import ParallelRaysError, TooFewPointsError
from engine.geometry.intersection import intersect, intersect_two_rays_closed, closest_point_to_rays
from engine.geometry.collinearity import collinearity_jacobian
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix

RNG = np.random.default_rng(5)


def pair():
    R1, R2 = matrix_from_opk(0.01, -0.02, 0.03), matrix_from_opk(-0.015, 0.01, -0.02)
    C1, C2 = np.array([1000.0, 2000.0, 1500.0]), np.array([1600.0, 2010.0, 1495.0])
    return R1, C1, R2, C2


def test_closed_formula_and_least_squares_exact():
    R1, C1, R2, C2 = pair()
    P = np.array([1300.0, 2100.0, 250.0])
    f = 150.0
    x1, x2 = project(P[None], R1, C1, f)[0], project(P[None], R2, C2, f)[0]
    assert np.allclose(intersect_two_rays_closed(x1, R1, C1, f, x2, R2, C2, f), P, atol=1e-8)
    r = intersect([x1, x2], [R1, R2], [C1, C2], f)
    assert np.allclose(r.XYZ, P, atol=1e-8) and r.redundancy == 1


def test_n_ray_covariance_matches_monte_carlo():
    Rs = [matrix_from_opk(*RNG.normal(0, 0.05, 3)) for _ in range(4)]
    Cs = [np.array([x, y, 100.0]) for x, y in [(0, 0), (60, 0), (0, 60), (60, 60)]]
    P = np.array([30.0, 30.0, 5.0])
    f, s = 4000.0, 0.5
    xs = [project(P[None], R, C, f)[0] for R, C in zip(Rs, Cs)]
    est = []
    for _ in range(400):
        est.append(intersect([x + RNG.normal(0, s, 2) for x in xs], Rs, Cs, f).XYZ)
    emp = np.std(est, axis=0)
    # the a priori covariance (σ = s, i.e. cov / σ0² · s²) predicts the empirical scatter
    # within 15 % (400 samples: the std of a std estimate is ~3.5 %)
    r = intersect(xs, Rs, Cs, f, sigma=np.full(4, s))
    assert r.sigma0 < 1e-6  # exact observations
    A = np.vstack([collinearity_jacobian(P[None], opk_from_matrix(R), C, f)[2][0] for R, C in zip(Rs, Cs)])
    pred = np.sqrt(np.diag(np.linalg.inv(A.T @ A / s ** 2)))
    assert np.all(np.abs(emp / pred - 1) < 0.15)


def test_parallel_rays_and_too_few():
    R = np.eye(3)
    with pytest.raises(ParallelRaysError):
        intersect([[0.0, 0.0], [0.0, 0.0]], [R, R], [[0, 0, 100.0], [0, 0, 200.0]], 100.0)
    with pytest.raises(TooFewPointsError):
        intersect([[0.0, 0.0]], [R], [[0, 0, 100.0]], 100.0)
    with pytest.raises(ParallelRaysError):
        closest_point_to_rays([[0, 0, 0], [1, 0, 0]], [[0, 0, 1], [0, 0, 1]])
    with pytest.raises(ParallelRaysError):  # base along Y: no x-parallax for the closed formula
        intersect_two_rays_closed([0.0, 0.0], R, [0, 0, 100.0], 100.0, [0.0, 0.0], R, [0, 50.0, 100.0], 100.0)


BUNDLE_EO = {"P62_15": ([3708.722, 2100.745, 2258.518], [2.195479, -0.432853, -2.216337]),
             "P63_15": ([4908.050, 2089.880, 2257.371], [2.401798, -0.309380, -1.771856])}
BUNDLE_TIE = {"t1": (3881.978, 1486.193, 205.402), "t2": (4199.243, 1737.684, 244.341),
              "t3": (4442.128, 1628.684, 256.297), "t4": (4273.924, 2111.275, 212.606),
              "t5": (4129.187, 2192.282, 208.918), "t6": (4083.634, 2591.685, 309.608)}


def _mm(K, px):
    return (np.linalg.inv(np.asarray(K)) @ [px[0], px[1], 1.0])[:2]


def test_rc30_two_photo_intersection_input(rc30):
    """TwoPhotoInter_62_63.yml: t1 from the listed EOs, closed formula = least squares.

    No published answer accompanies that file; its EOs differ from the published bundle by up
    to 1.2 m (see test_resection), which moves t1 by 0.1-0.2 m from the bundle's t1 — we assert
    agreement within 0.25 m per axis, and the closed formula equal to the LSQ to 1 mm.
    """
    y = yaml.safe_load(open(rc30 / "TwoPhotoInter_62_63.yml"))
    xy, Rs, Cs = [], [], []
    for ph in ("Photo_62", "Photo_63"):
        xy.append(_mm(y["IOP"][ph], y["Image"][ph]["t1"]))
        Rs.append(matrix_from_opk(*np.radians(y["EOP"][ph]["OPK"])))
        Cs.append(np.array(y["EOP"][ph]["XYZ"], float))
    f = float(y["Project"]["FocLen"])
    c = intersect_two_rays_closed(xy[0], Rs[0], Cs[0], f, xy[1], Rs[1], Cs[1], f)
    r = intersect(xy, Rs, Cs, f)
    assert np.abs(c - r.XYZ).max() < 1e-3
    assert np.all(np.abs(r.XYZ - BUNDLE_TIE["t1"]) < 0.25)
    assert np.allclose(r.XYZ, [3881.912, 1486.027, 205.524], atol=2e-3)  # our value, regression


def test_rc30_tie_points_from_published_bundle_orientation(rc30):
    """With the published bundle EOs, intersecting t1..t6 reproduces the published tie points.

    Tolerance 3 mm: the published coordinates are printed to 1 mm and the bundle's EOs to
    1 mm / 1e-6°; the y-residuals we obtain (0.9-2.0 µm, equal and opposite in both photos)
    are the published ones (0.0009-0.0020 mm).
    """
    y = yaml.safe_load(open(rc30 / "Block_62_63_6TP_TLE2020px.yml"))
    f = float(y["Project"]["FocLen"])
    for t, ref in BUNDLE_TIE.items():
        xy = [_mm(y["IOP"][ph], y["Image"][ph][t]) for ph in BUNDLE_EO]
        Rs = [matrix_from_opk(*np.radians(BUNDLE_EO[ph][1])) for ph in BUNDLE_EO]
        Cs = [np.array(BUNDLE_EO[ph][0]) for ph in BUNDLE_EO]
        r = intersect(xy, Rs, Cs, f)
        assert np.abs(r.XYZ - ref).max() < 3e-3, t
        c = intersect_two_rays_closed(xy[0], Rs[0], Cs[0], f, xy[1], Rs[1], Cs[1], f)
        assert np.abs(c - r.XYZ).max() < 1e-3
        assert np.abs(r.residuals[:, 1]).max() < 0.0021 and np.abs(r.residuals[:, 0]).max() < 0.0001


def test_batch_equals_single_point_solution():
    from engine.geometry.intersection import intersect_batch

    Cs = np.array([[0, 0, 50.0], [20, 0, 50.0], [0, 20, 50.0], [20, 20, 52.0]])
    Rs = np.array([matrix_from_opk(*RNG.normal(0, 0.05, 3)) for _ in range(4)])
    P = RNG.uniform(0, 20, (30, 3)) * [1, 1, 0.2]
    f = 2000.0
    idx, xy, Rk, Ck, sig = [], [], [], [], []
    for p in range(30):
        cams = RNG.choice(4, size=2 + p % 3, replace=False)
        for c in cams:
            idx.append(p)
            xy.append(project(P[p][None], Rs[c], Cs[c], f)[0] + RNG.normal(0, 0.4, 2))
            Rk.append(Rs[c])
            Ck.append(Cs[c])
            sig.append([0.4, 0.5])
    idx.append(30)  # a point with a single ray
    xy.append([0.0, 0.0]); Rk.append(Rs[0]); Ck.append(Cs[0]); sig.append([0.4, 0.4])
    b = intersect_batch(np.array(idx), np.array(xy), np.array(Rk), np.array(Ck), f, sigma=np.array(sig))
    assert not b.ok[30] and "1 ray" in b.reason[30] and np.all(np.isnan(b.XYZ[30]))
    idx = np.array(idx)
    for p in range(30):
        k = np.where(idx == p)[0]
        r = intersect(np.array(xy)[k], np.array(Rk)[k], np.array(Ck)[k], f, sigma=np.array(sig)[k])
        assert np.allclose(b.XYZ[p], r.XYZ, atol=1e-9)
        assert np.allclose(b.cov[p], r.cov, rtol=1e-6, atol=1e-14)
        if r.sigma0 is not None:
            assert np.isclose(b.sigma0[p], r.sigma0, rtol=1e-8)
        assert np.allclose(b.residuals[k], r.residuals, atol=1e-9)
