"""Relative orientation (seed 302-575, 732-777): rigorous Gauss-Helmert coplanarity adjustment,
the closed von Gruber / Hallert / Jerie solutions, the danger cylinder, and two published
real-data solutions (a student's lab pair and the RC-30 bundle of Chulalongkorn University)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.errors import (ConvergenceError, CriticalSurfaceError, DegenerateGeometryError, InputError,
                           TooFewPointsError)
from engine.orientation.relative_orientation import (
    CRITICAL_CONDITION, NEAR_CRITICAL_CONDITION, PARAMETER_NAMES, cameras_from_parameters, danger_cylinder,
    gruber_six_point, hallert_relative_orientation, jerie_relative_orientation, parameters_from_cameras,
    relative_orientation, y_parallax)
from engine.geometry.rotation import matrix_from_opk, rotvec_from_matrix


# ============================================================================ synthetic helpers
def project(P, R, C, f):
    d = (P - C) @ R
    return -f * d[:, :2] / d[:, 2:3]


def synthetic_pair(truth, method="dependent", n=30, seed=0, f=150.0, B=600.0, H=1000.0, relief=80.0, P=None):
    """Points on hilly terrain below a base of length B; photos from ``truth`` (exact)."""
    rng = np.random.default_rng(seed)
    if P is None:
        P = np.column_stack([rng.uniform(-0.3 * B, 1.3 * B, n), rng.uniform(-0.8 * B, 0.8 * B, n),
                             -H + rng.uniform(-relief, relief, n)])
    (Rl, Cl), (Rr, Cr) = cameras_from_parameters(truth, method, B)
    return project(P, Rl, Cl, f), project(P, Rr, Cr, f), P


def angle_between(R1, R2):
    return float(np.linalg.norm(rotvec_from_matrix(R1.T @ R2)))


DEP_TRUTH = np.array([12.0, -8.0, 0.01, -0.015, 0.02])        # by, bz (B = 600), ω'', φ'', κ''
IND_TRUTH = np.array([0.012, -0.02, -0.01, 0.015, 0.008])      # φ', κ', φ'', κ'', Δω


# ============================================================================ rigorous solution
@pytest.mark.parametrize("method,truth", [("dependent", DEP_TRUTH), ("independent", IND_TRUTH)])
def test_exact_data_recovers_parameters(method, truth):
    xl, xr, _ = synthetic_pair(truth, method)
    r = relative_orientation(xl, xr, 150.0, method=method, bx=600.0)
    scale = np.array([1 / 600.0, 1 / 600.0, 1, 1, 1]) if method == "dependent" else np.ones(5)
    assert r.converged and r.solver == "gauss-helmert" and r.names == PARAMETER_NAMES[method]
    assert np.all(np.abs(r.params - truth) * scale < 1e-9), r.params - truth
    assert r.redundancy == 25 and r.sigma0 < 1e-9 and np.abs(r.y_parallax).max() < 1e-9
    assert r.warnings == [] and r.condition < NEAR_CRITICAL_CONDITION


def test_model_cameras_conventions():
    xl, xr, _ = synthetic_pair(DEP_TRUTH)
    r = relative_orientation(xl, xr, 150.0, bx=600.0)
    (Rl, Cl), (Rr, Cr) = r.model_cameras()
    assert np.array_equal(Rl, np.eye(3)) and np.array_equal(Cl, np.zeros(3))
    assert np.allclose(Cr, [600.0, r["by"], r["bz"]], atol=0)
    assert np.allclose(Rr, matrix_from_opk(r["omega2"], r["phi2"], r["kappa2"]))
    ri = relative_orientation(xl, xr, 150.0, method="independent", bx=1.0)
    (Rl, Cl), (Rr, Cr) = ri.model_cameras()
    assert np.allclose(Cl, 0) and np.allclose(Cr, [1, 0, 0])
    # ω' = 0, ω'' = −Δω  (Δω = ω' − ω'', seed 412)
    assert np.allclose(Rl, matrix_from_opk(0.0, ri["phi1"], ri["kappa1"]))
    assert np.allclose(Rr, matrix_from_opk(-ri["domega"], ri["phi2"], ri["kappa2"]))


def test_noisy_data_within_4_sigma_and_sigma0():
    """σ0 ≈ 1 when the given image σ is right; errors within 4 a-priori σ (σ0 = 1 known)."""
    s02, f = [], 150.0
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        xl, xr, _ = synthetic_pair(DEP_TRUTH, seed=seed)
        sig = rng.uniform(0.003, 0.012, (len(xl), 4))  # heterogeneous per coordinate, mm
        nl = xl + rng.normal(size=xl.shape) * sig[:, :2]
        nr = xr + rng.normal(size=xr.shape) * sig[:, 2:]
        r = relative_orientation(nl, nr, f, bx=600.0, sigma=sig)
        std_apriori = r.std / r.sigma0
        assert np.all(np.abs(r.params - DEP_TRUTH) < 4 * std_apriori), (seed, (r.params - DEP_TRUTH) / std_apriori)
        s02.append(r.sigma0 ** 2)
        # the Gauss-Helmert corrections satisfy the conditions: the adjusted points are coplanar
        adj = np.column_stack([nl, nr]) + r.residuals
        assert np.abs(y_parallax(adj[:, :2], adj[:, 2:], *r.model_cameras(), f)).max() < 1e-9
    # E[σ0²] = 1, sd of the mean of 30 × χ²(25)/25 is 0.05
    assert abs(np.mean(s02) - 1.0) < 0.15, np.mean(s02)
    # wrong σ (2×) shows up in σ0 (≈ 0.5)
    r = relative_orientation(nl, nr, f, bx=600.0, sigma=2 * sig)
    assert 0.3 < r.sigma0 < 0.7


def test_both_parameterisations_give_the_same_model():
    rng = np.random.default_rng(7)
    xl, xr, _ = synthetic_pair(DEP_TRUTH, n=25, seed=3)
    xl = xl + rng.normal(0, 0.005, xl.shape)
    xr = xr + rng.normal(0, 0.005, xr.shape)
    rd = relative_orientation(xl, xr, 150.0, method="dependent", bx=600.0, sigma=0.005)
    ri = relative_orientation(xl, xr, 150.0, method="independent", bx=600.0, sigma=0.005)
    assert angle_between(rd.relative_rotation, ri.relative_rotation) < 1e-10
    assert np.linalg.norm(rd.base_direction - ri.base_direction) < 1e-10
    assert rd.sigma0 == pytest.approx(ri.sigma0, rel=1e-8)
    assert np.allclose(rd.y_parallax, ri.y_parallax, atol=1e-10)
    assert np.allclose(rd.residuals, ri.residuals, atol=1e-10)
    # conversion between the parameterisations
    (Rl, Cl), (Rr, Cr) = rd.model_cameras()
    assert np.allclose(parameters_from_cameras(Rl, Cl, Rr, Cr, "independent", 600.0), ri.params, atol=1e-10)
    (Rl, Cl), (Rr, Cr) = ri.model_cameras()
    assert np.allclose(parameters_from_cameras(Rl, Cl, Rr, Cr, "dependent", 600.0), rd.params, atol=1e-8)
    # starting the independent pair from the converted dependent solution converges at once
    r2 = relative_orientation(xl, xr, 150.0, method="independent", bx=600.0, sigma=0.005,
                              initial=parameters_from_cameras(*rd.model_cameras()[0], *rd.model_cameras()[1],
                                                              "independent", 600.0))
    assert np.allclose(r2.params, ri.params, atol=1e-12) and r2.iterations <= ri.iterations


def test_y_parallax_sign_and_unit():
    """p_y = y' − y'' in the normal case (seed 387-389), in image units."""
    f = 150.0
    cams = ((np.eye(3), np.zeros(3)), (np.eye(3), np.array([600.0, 0, 0])))
    P = np.array([[100.0, 50, -1000], [300, -200, -900], [500, 10, -1100]])
    xl, xr = project(P, *cams[0], f), project(P, *cams[1], f)
    assert np.allclose(y_parallax(xl, xr, *cams, f), 0, atol=1e-12)
    xr2 = xr + [0.0, 0.01]
    assert np.allclose(y_parallax(xl, xr2, *cams, f), -0.01, atol=1e-12)
    # invariant to a common rotation of the model about the base
    Rx = matrix_from_opk(0.2, 0, 0)
    cams_r = ((Rx, np.zeros(3)), (Rx, np.array([600.0, 0, 0])))
    xl3, xr3 = project(P @ Rx.T, *cams_r[0], f), project(P @ Rx.T, *cams_r[1], f)
    assert np.allclose(y_parallax(xl3, xr3 + [0, 0.01], *cams_r, f), -0.01, atol=1e-12)


def test_essential_matrix_start_for_large_rotations():
    """κ'' = 120°, ω'' = 29°: the seed's zero start converges to a mirror solution (points
    behind the photos); the essential-matrix start (N ≥ 8) finds the true one."""
    truth = np.array([0.0, 0.0, 0.5, 0.1, np.radians(120)])
    xl, xr, _ = synthetic_pair(truth)
    r = relative_orientation(xl, xr, 150.0, bx=600.0)
    assert np.allclose(r.params, truth, atol=1e-9) and any("essential" in w for w in r.warnings)
    assert r.extra["start"] == "essential"


def test_unweighted_option_and_to_dict():
    xl, xr, _ = synthetic_pair(DEP_TRUTH, n=12)
    xl = xl + np.random.default_rng(1).normal(0, 0.004, xl.shape)
    r = relative_orientation(xl, xr, 150.0, bx=600.0, adjustment="unweighted", ids=[f"p{i}" for i in range(12)])
    assert r.solver == "unweighted" and r.residuals is None and r.converged
    d = relative_orientation(xl, xr, 150.0, bx=600.0, sigma=0.004).to_dict()
    json.dumps(d)
    assert set(d["parameters"]) == {"by", "bz", "omega2_deg", "phi2_deg", "kappa2_deg"}
    assert d["parameters"]["omega2_deg"] == pytest.approx(np.degrees(DEP_TRUTH[2]), abs=0.05)
    assert len(d["points"]) == 12 and "v" in d["points"][0] and d["redundancy"] == 7
    assert np.allclose(np.diag(d["correlation"]), 1)


# ============================================================================ errors
def test_errors():
    xl, xr, _ = synthetic_pair(DEP_TRUTH, n=10)
    with pytest.raises(TooFewPointsError):
        relative_orientation(xl[:4], xr[:4], 150.0)
    line = np.column_stack([np.linspace(-50, 50, 8), np.linspace(-20, 30, 8)])
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        relative_orientation(line, line - [90, 0], 150.0)
    with pytest.raises(InputError):
        relative_orientation(xl, xr[:9], 150.0)
    with pytest.raises(InputError):
        relative_orientation(xl, xr, -150.0)
    with pytest.raises(InputError):
        relative_orientation(xl, xr, 150.0, method="both")
    with pytest.raises(InputError):
        relative_orientation(xl, xr, 150.0, sigma=np.ones(3))
    # strongly rotated right photo, zero start, two iterations: not converged -> ConvergenceError
    xl, xr, _ = synthetic_pair(np.array([0, 0, 0.3, 0.3, 0.9]), n=10)
    with pytest.raises(ConvergenceError):
        relative_orientation(xl, xr, 150.0, bx=600.0, initial=np.zeros(5), max_iter=2)


# ============================================================================ danger cylinder
def cylinder_points(n=20, rho=500.0, B=600.0, seed=2, eps=0.0):
    """Points on the circular cylinder with axis parallel to the base (x) through both projection
    centres (0,0,0) and (B,0,0): in the y-z plane the danger circle y² = 2ρh − h² (seed 542-560)."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-0.7, 0.7, n)
    rad = rho * (1 + eps * rng.normal(size=n))
    return np.column_stack([rng.uniform(-0.3 * B, 1.3 * B, n), rad * np.sin(s), -rho - rad * np.cos(s)])


@pytest.mark.parametrize("truth", [np.zeros(5), np.array([0.0, 0.0, 0.01, -0.01, 0.02])])
def test_critical_cylinder_raises(truth):
    P = cylinder_points()
    h = -P[:, 2]
    assert np.allclose(P[:, 1] ** 2, 2 * 500.0 * h - h ** 2)  # the seed's danger circle
    xl, xr, _ = synthetic_pair(truth, P=P)
    with pytest.raises(CriticalSurfaceError, match="danger cylinder"):
        relative_orientation(xl, xr, 150.0, bx=600.0)
    cyl = danger_cylinder(P, np.zeros(3), np.array([600.0, 0, 0]))
    assert cyl["radius"] == pytest.approx(500.0) and cyl["relative_rms"] < 1e-12


def test_near_critical_cylinder_warns():
    truth = np.array([0.0, 0.0, 0.01, -0.01, 0.02])
    xl, xr, _ = synthetic_pair(truth, P=cylinder_points(eps=0.002))
    r = relative_orientation(xl, xr, 150.0, bx=600.0)
    assert NEAR_CRITICAL_CONDITION < r.condition < CRITICAL_CONDITION
    assert any(w.startswith("near critical surface: condition") and "danger cylinder" in w for w in r.warnings)
    assert r.cylinder["relative_rms"] < 0.005 and np.allclose(r.params, truth, atol=1e-8)
    # the same layout on flat terrain is well conditioned and carries no warning
    P = cylinder_points()
    P[:, 2] = -950.0
    r = relative_orientation(*synthetic_pair(truth, P=P)[:2], 150.0, bx=600.0)
    assert r.condition < 1e4 and r.warnings == [] and r.cylinder["relative_rms"] > 0.02


# ============================================================================ closed solutions
F_, B_, H_, D_ = 153.0, 900.0, 1500.0, 70.0
BIMG = F_ * B_ / H_


def gruber_pair(truth, method="independent", relief=np.zeros(6)):
    """The six von Gruber points (seed 414-420): 1, 3, 5 at x' = 0 on the left photo's rays,
    2, 4, 6 at x'' = 0 on the right photo's rays, y = 0, +d, −d; terrain Z = −H + relief."""
    (Rl, Cl), (Rr, Cr) = cameras_from_parameters(truth, method, B_)
    lay = np.array([[0, 0], [0, 0], [0, D_], [0, D_], [0, -D_], [0, -D_]], float)
    rays = np.column_stack([lay, np.full(6, -F_)])
    rays[0::2] = rays[0::2] @ Rl.T
    rays[1::2] = rays[1::2] @ Rr.T
    C = np.array([Cl, Cr, Cl, Cr, Cl, Cr])
    P = C + ((-H_ + relief - C[:, 2]) / rays[:, 2])[:, None] * rays
    return project(P, Rl, Cl, F_), project(P, Rr, Cr, F_), P


def seed_table_independent(bp, d, f, h=None):
    """v = A x − q of seed 483-489 (Hallert) / 517-526 (Jerie, Δω column −h: see the docstring),
    x = (dκ', dκ'', dφ', dφ'', Δω)."""
    h = np.full(6, f) if h is None else h
    r = d / f
    R = 1 + r ** 2
    return np.array([
        [0, -bp, 0, 0, -h[0]],
        [-bp, 0, 0, 0, -h[1]],
        [0, -bp, 0, bp * r, -h[2] * R],
        [-bp, 0, bp * r, 0, -h[3] * R],
        [0, -bp, 0, -bp * r, -h[4] * R],
        [-bp, 0, -bp * r, 0, -h[5] * R]])


def layout_coords(q, bp=BIMG, d=D_):
    """Photo coordinates in the exact standard layout whose parallaxes are q (x-parallax b')."""
    xl = np.array([[0, 0], [bp, 0], [0, d], [bp, d], [0, -d], [bp, -d]], float)
    xr = xl - [bp, 0]
    xr[:, 1] -= q
    return xl, xr


def test_hallert_closed_formulas_equal_least_squares_of_the_seed_table():
    """Seed 500-510 (with 6f² for the misprinted 6f) = lstsq of the table of seed 483-489."""
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.normal(0, 0.02, 6)
        h = hallert_relative_orientation(*layout_coords(q), F_, d=D_)
        x = np.linalg.lstsq(seed_table_independent(BIMG, D_, F_), q, rcond=None)[0]
        assert np.allclose(h.params, x[[2, 0, 3, 1, 4]], rtol=1e-10, atol=1e-15)
        # Gruber shares dφ', dφ'', Δω with Hallert
        g = gruber_six_point(*layout_coords(q), F_, d=D_)
        assert np.allclose(g.params[[0, 2, 4]], h.params[[0, 2, 4]], rtol=1e-12)
        assert h.redundancy == 1 and h.sigma0 == pytest.approx(np.linalg.norm(np.array(h.extra["v_q"])))


def test_closed_solutions_recover_consistent_parallaxes():
    """When the six parallaxes obey the linear model exactly, all formulas return its parameters."""
    rng = np.random.default_rng(6)
    x = rng.normal(0, 1e-3, 5)                                # (dκ', dκ'', dφ', dφ'', Δω)
    q = seed_table_independent(BIMG, D_, F_) @ x
    for fn in (gruber_six_point, hallert_relative_orientation):
        assert np.allclose(fn(*layout_coords(q), F_, d=D_).params, x[[2, 0, 3, 1, 4]], atol=1e-14)
    # dependent pair: the six equations of seed 466-470, 0 = q_i + a_i·(by, bz, ω'', φ'', κ'')
    by, bz, om, ph, ka = rng.normal(0, 1e-3, 5) * [BIMG, BIMG, 1, 1, 1]
    f, b, d = F_, BIMG, D_
    q = -np.array([
        b * ka - f * om - by,
        -f * om - by,
        b * ka - b * d / f * ph - (f + d * d / f) * om - by - d / f * bz,
        -(f + d * d / f) * om - by - d / f * bz,
        b * ka + b * d / f * ph - (f + d * d / f) * om - by + d / f * bz,
        -(f + d * d / f) * om - by + d / f * bz])
    g = gruber_six_point(*layout_coords(q), F_, method="dependent", bx=2 * BIMG, d=D_)
    assert np.allclose(g.params, [2 * by, 2 * bz, om, ph, ka], atol=1e-13)


def test_jerie_reduces_to_hallert_and_equals_least_squares():
    rng = np.random.default_rng(8)
    q = rng.normal(0, 0.02, 6)
    xl, xr = layout_coords(q)
    h = hallert_relative_orientation(xl, xr, F_, d=D_)
    j = jerie_relative_orientation(xl, xr, F_, np.full(6, 1234.5), d=D_)    # flat: any common depth
    assert np.allclose(j.params, h.params, rtol=1e-10, atol=1e-15)
    depth = rng.uniform(1300, 1700, 6)
    xl = xl.copy()
    xl[:, 0] = np.array([0, 1, 0, 1, 0, 1]) * BIMG * H_ / depth       # x-parallax b'f/h_i
    xr = np.column_stack([xl[:, 0] - BIMG * H_ / depth, xr[:, 1]])
    j = jerie_relative_orientation(xl, xr, F_, depth, d=D_)
    qm = q * depth / F_                                                # model parallaxes
    bp = np.mean((xl[:, 0] - xr[:, 0]) * depth / F_)                  # Jerie's model base
    x = np.linalg.lstsq(seed_table_independent(bp, D_, F_, depth), qm, rcond=None)[0]
    assert np.allclose(j.params, x[[2, 0, 3, 1, 4]], rtol=1e-9, atol=1e-15)


def test_jerie_danger_circle():
    """2h1 = (h3 + h5)R and 2h2 = (h4 + h6)R (seed 540-560): unsolvable."""
    R = 1 + (D_ / F_) ** 2
    h = np.array([1500.0 * R, 1500.0 * R, 1500, 1500, 1500, 1500])
    xl, xr = layout_coords(np.full(6, 0.01))
    with pytest.raises(CriticalSurfaceError, match="danger circle"):
        jerie_relative_orientation(xl, xr, F_, h)


def _closed_errors(theta_deg, seeds=range(12), relief=None):
    out = {"gruber": [], "hallert": [], "jerie": [], "gruber_dep": []}
    for s in seeds:
        rng = np.random.default_rng(s)
        unit = rng.uniform(-1, 1, 5)
        t = np.radians(theta_deg) * unit
        rel = np.zeros(6) if relief is None else relief * rng.uniform(-1, 1, 6)
        xl, xr, P = gruber_pair(t, relief=rel)
        rig = relative_orientation(xl, xr, F_, method="independent", bx=B_).params
        assert np.allclose(rig, t, atol=1e-10)  # exact data: rigorous = truth
        out["gruber"].append(np.abs(gruber_six_point(xl, xr, F_, bx=B_).params - rig).max())
        out["hallert"].append(np.abs(hallert_relative_orientation(xl, xr, F_, bx=B_).params - rig).max())
        out["jerie"].append(np.abs(jerie_relative_orientation(xl, xr, F_, -P[:, 2], bx=B_).params - rig).max())
        td = np.r_[B_ * t[:2], t[2:]]
        xl, xr, _ = gruber_pair(td, "dependent", rel)
        rd = relative_orientation(xl, xr, F_, bx=B_).params
        e = np.abs(gruber_six_point(xl, xr, F_, method="dependent", bx=B_).params - rd)
        out["gruber_dep"].append(np.max(e / [B_, B_, 1, 1, 1]))
    return {k: np.array(v) for k, v in out.items()}


def test_closed_solutions_agree_with_rigorous_to_second_order():
    """Flat terrain, tilts ≤ 1°: the closed formulas neglect products of the elements, so
    |closed − rigorous| ≤ c·θ² with c ≈ 1.9 (5.1 dependent) for this layout (f = 153, b' = 92, d = 70 mm): the
    neglected parallax terms are ~ f·θ² and are divided by lever arms of b'·d/f ~ 40 mm.
    Asserted: ≤ 4θ² (independent) / 8θ² (dependent, by and bz relative to bx) at 1°, i.e.
    ≤ 0.07° and 0.14°, and halving the tilts divides the error by ~4."""
    th = 1.0
    e1 = _closed_errors(th)
    e2 = _closed_errors(th / 2)
    t2 = np.radians(th) ** 2
    for k in ("gruber", "hallert", "jerie"):
        assert e1[k].max() < 4 * t2, (k, e1[k].max() / t2)
    assert e1["gruber_dep"].max() < 8 * t2, e1["gruber_dep"].max() / t2
    for k in e1:
        ratio = e2[k] / e1[k]
        assert np.all((ratio > 0.15) & (ratio < 0.35)), (k, ratio)


def test_jerie_handles_mountainous_terrain_hallert_does_not():
    """Relief ±200 m at H = 1500 m: Hallert's flat-terrain coefficients make a first-order error
    (x'' ≠ −b'), Jerie's heights remove it (second order again)."""
    t2 = np.radians(0.5) ** 2
    e = _closed_errors(0.5, seeds=range(8), relief=200.0)
    assert e["jerie"].max() < 4 * t2
    assert np.median(e["hallert"]) > 5 * np.median(e["jerie"])


# ============================================================================ real data
def test_student_lab_pair_27_28(data_dir):
    """pjhartzell/photo-lab3 (CIVE6397 Lab 3): dependent pair, bx = 92 mm, c = 153.358 mm.

    Their conventions equal ours (left photo fixed, Wolf & Dewitt M = Rᵀ), but they solved the
    linearised determinant with unit weights (Gauss-Markov on F).  With
    ``adjustment="unweighted"`` we reproduce every printed digit; the rigorous Gauss-Helmert
    solution differs by < 0.01 σ (0.2″ in ω).  Their "y-parallax" is the model-space
    ``m_R y_R + b_y − m_L y_L`` = −(our p_y), and their "correlation matrix" is the normalised
    normal matrix AᵀA, not its inverse."""
    d = data_dir / "relative_orientation_cive6397_lab3"
    if not d.is_dir():
        pytest.skip("relative_orientation_cive6397_lab3 not present")
    L = np.loadtxt(d / "data" / "image_27_given.txt")
    Rt = np.loadtxt(d / "data" / "image_28_given.txt")
    c = 153.358
    pub = np.array([-1.422, -1.287, -0.97723, 0.27326, -1.72863])
    pub_xyz = np.array([[-9.448, 96.274, -153.421], [84.642, 103.258, -152.654], [-2.292, -5.937, -151.638],
                        [101.196, -0.396, -146.476], [18.370, -79.446, -148.905], [87.389, -88.122, -148.432]])
    pub_py = np.array([-0.003, 0.002, 0.006, -0.004, -0.005, 0.004])
    pub_corr = np.array([[1.000, 0.049, 0.988, 0.069, -0.699], [0.049, 1.000, 0.109, 0.699, -0.128],
                         [0.988, 0.109, 1.000, 0.121, -0.696], [0.069, 0.699, 0.121, 1.000, -0.259],
                         [-0.699, -0.128, -0.696, -0.259, 1.000]])

    def as_published(r):
        return np.r_[r.params[:2], np.degrees(r.params[2:])]

    u = relative_orientation(L[:, 1:], Rt[:, 1:], c, bx=92.0, ids=L[:, 0].astype(int), adjustment="unweighted")
    assert np.all(np.abs(as_published(u) - pub) <= [5e-4, 5e-4, 5e-6, 5e-6, 5e-6])
    g = relative_orientation(L[:, 1:], Rt[:, 1:], c, bx=92.0, ids=L[:, 0].astype(int))
    assert g.converged and g.redundancy == 1 and g.warnings == []
    assert np.all(np.abs(g.params - u.params) < 0.01 * g.std)
    assert np.abs(as_published(g) - pub)[:2].max() < 5e-4  # by, bz agree to the printed digits
    # model coordinates by the seed's scale factors (seed 760-770), as the student computed them
    for r, tol in ((u, 6e-4), (g, 1e-3)):
        (_, _), (Rr, b) = r.model_cameras()
        xL = np.column_stack([L[:, 1:], np.full(6, -c)])
        xR = np.column_stack([Rt[:, 1:], np.full(6, -c)]) @ Rr.T
        den = xL[:, 0] * xR[:, 2] - xR[:, 0] * xL[:, 2]
        mL = (b[0] * xR[:, 2] - b[2] * xR[:, 0]) / den
        mR = (b[0] * xL[:, 2] - b[2] * xL[:, 0]) / den
        xyz = np.column_stack([mL * xL[:, 0], (mL * xL[:, 1] + mR * xR[:, 1] + b[1]) / 2, mL * xL[:, 2]])
        assert np.abs(xyz - pub_xyz).max() < tol
        py_model = mR * xR[:, 1] + b[1] - mL * xL[:, 1]
        if r is u:
            assert np.abs(py_model - pub_py).max() <= 5e-4 + 1e-9
        # our normal-case p_y = y' − y'' is the negative of theirs (image vs model scale ≈ 1)
        assert np.abs(r.y_parallax + pub_py).max() < 6e-4
    # their correlation matrix = the unit-diagonal normal matrix of the unweighted solution
    from engine.orientation.relative_orientation import _linearise
    _, A, _ = _linearise("dependent", u.params, 92.0, L[:, 1:], Rt[:, 1:], c, c)
    N = A.T @ A
    assert np.abs(N / np.sqrt(np.outer(np.diag(N), np.diag(N))) - pub_corr).max() < 6e-4
    assert abs(u.corr[0, 2] + 0.979) < 1e-3  # ours (of N⁻¹): by and ω'' strongly *negatively* correlated
    # the one-shot Gruber formulas on these points (ids 102, 103, 100, 101, 104, 105 = Gruber
    # points 1..6; tilts up to 1.7°, layout departures up to 20 % of the base) are far coarser
    gr = gruber_six_point(L[[2, 3, 0, 1, 4, 5], 1:], Rt[[2, 3, 0, 1, 4, 5], 1:], c, method="dependent", bx=92.0)
    assert 0.05 < np.degrees(np.abs(gr.params[2:] - g.params[2:])).max() < 1.0


def _rc30_pair(rc30):
    yaml = pytest.importorskip("yaml")
    y = yaml.safe_load(open(rc30 / "Block_62_63_6TP_TLE2020px.yml"))
    pts = {}
    for ph in ("P62_15", "P63_15"):
        Ki = np.linalg.inv(np.array(y["IOP"][ph], float))
        pts[ph] = {str(k): (Ki @ [v[0], v[1], 1.0])[:2] for k, v in y["Image"][ph].items()}
    ids = [k for k in pts["P62_15"] if k in pts["P63_15"]]
    return (np.array([pts["P62_15"][k] for k in ids]), np.array([pts["P63_15"][k] for k in ids]), ids,
            float(y["Project"]["FocLen"]))


def test_rc30_pair_against_published_bundle(rc30):
    """All 12 common points (6 GCPs + 6 tie points) of photos 62/63; compare with the relative
    geometry implied by the published bundle EO (README_source_with_published_results.md).

    Tolerance: the bundle used the same image measurements plus 6 fixed GCPs, so its relative
    geometry is a (better determined) adjustment of the same data; the difference to our pure RO
    has a variance ≤ that of the RO.  We assert every parameter within 3 σ of our RO (the
    observed differences are ≤ 1.0 σ: 15″ in base direction, 25″ in relative rotation)."""
    xl, xr, ids, f = _rc30_pair(rc30)
    assert len(ids) == 12 and abs(xl[0, 0] - 34.2148) < 1e-4 and abs(xl[0, 1] - 77.8308) < 1e-4
    EO = {"P62_15": ((3708.722, 2100.745, 2258.518), (2.195479, -0.432853, -2.216337)),
          "P63_15": ((4908.050, 2089.880, 2257.371), (2.401798, -0.309380, -1.771856))}
    Rl, Rr = (matrix_from_opk(*np.radians(EO[p][1])) for p in EO)
    Cl, Cr = (np.array(EO[p][0]) for p in EO)
    bpub = Rl.T @ (Cr - Cl)
    bpub /= np.linalg.norm(bpub)
    s_base = None
    for method in ("dependent", "independent"):
        r = relative_orientation(xl, xr, f, method=method, bx=1.0, ids=ids)
        assert r.converged and r.redundancy == 7 and r.warnings == []
        assert 1e-3 < r.sigma0 < 5e-3  # mm: the bundle's image residuals are ≤ 5 µm
        pub = parameters_from_cameras(Rl, Cl, Rr, Cr, method, 1.0)
        assert np.all(np.abs(r.params - pub) < 3 * r.std), (method, (r.params - pub) / r.std)
        if method == "dependent":
            s_base = np.hypot(*r.std[:2])            # σ of the base direction (bx = 1), rad
            s_rot = np.sqrt(np.sum(r.std[2:] ** 2))  # σ of the relative rotation, rad
        assert angle_between(r.relative_rotation, Rl.T @ Rr) < 3 * s_rot
        assert np.arccos(min(1.0, bpub @ r.base_direction)) < 3 * s_base
        assert np.abs(r.y_parallax).max() < 4e-3
