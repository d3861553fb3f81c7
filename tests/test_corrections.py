"""Tests of engine.geometry.corrections against the seed's tables (seed 62-145)."""
from __future__ import annotations


import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.geometry.corrections import (
    balanced_radial_dr, balanced_to_brown, brown_to_balanced, correct_earth_curvature,
    correct_refraction, displace_earth_curvature, displace_refraction, earth_curvature_dr,
    ground_error_from_image_error, refraction_dr, refraction_k,
)
from engine.errors import InputError

R_TABLE_MM = 130.0   # the tables are for r' = 130 mm (seed 132; the refraction table too)
H0_KM = 0.5          # seed 106

# Refraction table, seed 106-116: (scale number, h [km], f [mm], printed Δr' [µm]).
# The first row (seed 107, "1:5 000 | 2.0 | 2.0 300 |") is garbled and treated separately.
REFRACTION_ROWS = [
    (5_000, 1.3, 150, 3),
    (5_000, 0.9, 85, 3),
    (10_000, 3.5, 300, 5),
    (10_000, 2.0, 150, 4),
    (10_000, 1.3, 85, 5),
    (20_000, 6.5, 300, 9),
    (20_000, 3.5, 150, 8),
    (20_000, 2.2, 85, 9),
    (100_000, 9.0, 85, 34),
]

# Earth-curvature table, seed 132-144: (scale number, f [mm], h [km], printed Δr'_Z [µm]).
CURVATURE_ROWS = [
    (5_000, 85, 0.4, 10), (5_000, 150, 0.8, 6), (5_000, 300, 1.5, 3),
    (10_000, 85, 0.8, 17), (10_000, 150, 1.5, 11), (10_000, 300, 3.0, 6),
    (20_000, 85, 1.7, 40), (20_000, 150, 3.0, 23), (20_000, 300, 6.0, 11),
    (30_000, 85, 2.5, 60), (30_000, 150, 4.5, 34), (30_000, 300, 9.0, 17),
]
# seed 136: 1:10 000, f = 85 mm, h = 0.8 km is printed as 17 µm; the formula gives 19.1 µm
# (20.3 µm with the exact h = m_s·f = 0.85 km).  No earth radius reproduces 17 (it would need
# R ≈ 7150 km) while every other row matches, so the printed value is taken as a typo.
CURVATURE_TYPO = (10_000, 85, 0.8, 17)
# seed 139: 1:20 000, f = 85 mm, h = 1.7 km printed 40 µm, the formula gives 40.57 µm.
CURVATURE_EDGE = (20_000, 85, 1.7, 40)


def _refr_um(h_km, f_mm, k=None):
    if k is None:
        return refraction_dr(R_TABLE_MM, f_mm, h_km, H0_KM) * 1000.0
    return k * (R_TABLE_MM + R_TABLE_MM ** 3 / f_mm ** 2) * 1000.0


# ============================================================================ refraction
def test_refraction_k_value_and_zero_at_terrain():
    k = refraction_k(1.3, 0.5)
    expected = 0.00241 * (1.3 / (1.3 ** 2 - 6 * 1.3 + 250) - 0.25 / (1.3 * (0.25 - 3 + 250)))
    assert k == pytest.approx(expected, rel=1e-15)
    assert 1.0e-5 < k < 1.2e-5                      # ≈ 2.3 arc seconds
    assert refraction_k(0.5, 0.5) == pytest.approx(0.0, abs=1e-18)
    ks = refraction_k(np.array([1.0, 2.0, 4.0, 8.0]), 0.0)
    assert np.all(np.diff(ks) > 0)                  # more air below → more refraction


def test_refraction_dr_matches_ray_bending():
    """Δr' = k (r' + r'³/f²) is the image of the ray bent by Δα = k tan α (seed 96)."""
    f, h, h0 = 150.0, 3.5, 0.5
    k = refraction_k(h, h0)
    r = np.linspace(0.0, 160.0, 17)
    alpha = np.arctan(r / f)
    exact = f * np.tan(alpha + k * np.tan(alpha)) - r
    approx = refraction_dr(r, f, h, h0)
    assert np.allclose(approx, exact, rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize("ms, h_km, f_mm, printed_um", REFRACTION_ROWS)
def test_refraction_table(ms, h_km, f_mm, printed_um):
    """Seed 106-116.  With the exact k every row is within 0.51 µm of the printed value; row
    (1.3 km, 150 mm) gives 2.498 µm for a printed 3, i.e. 0.502 µm off.  The whole table is
    reproduced *exactly by rounding* when k is first rounded to 1 µrad (as the table's author
    evidently did): then that row gives 2.504 → 3."""
    exact = _refr_um(h_km, f_mm)
    assert abs(exact - printed_um) <= 0.51
    k_rounded = round(refraction_k(h_km, H0_KM), 6)          # whole µrad
    assert round(_refr_um(h_km, f_mm, k_rounded)) == printed_um


def test_refraction_table_heights_are_above_sea_level():
    """In the refraction table h = m_s·f + h0 (height above sea level), within the printed
    0.1 km rounding; the curvature table uses h = m_s·f (above terrain)."""
    for ms, h_km, f_mm, _ in REFRACTION_ROWS:
        assert abs(ms * f_mm * 1e-6 + H0_KM - h_km) <= 0.05 + 1e-12


def test_refraction_table_first_row_garbled():
    """Seed 107 reads "1:5 000 | 2.0 | 2.0 300 |" (Δr' cell empty).  Interpretation used here
    (the lead's): h = 1.5 km, f = 300 mm → 2 µm, reproduced (2.04 µm).  Note the alternative:
    by the rule h = m_s·f + h0 of the other rows, 1:5 000 with f = 300 mm gives h = 2.0 km, as
    printed, for which the formula gives 2.9 µm (≈ 3 µm); the value of that cell is lost."""
    assert round(_refr_um(1.5, 300)) == 2
    assert _refr_um(2.0, 300) == pytest.approx(2.89, abs=0.01)


def test_refraction_table_satellite_row_known_mismatch():
    """Seed 117: 1:800 000, h = 800 km, f = 1000 mm, printed 2 µm.  NOT reproduced: the
    formula models the troposphere (k decays like 1/h above ≈ 10 km), and gives 0.40 µm.  The
    printed value presumably comes from another refraction model; we pin the formula's value."""
    assert _refr_um(800.0, 1000.0) == pytest.approx(0.40, abs=0.01)


def test_correct_refraction_moves_inwards_and_inverts():
    rng = np.random.default_rng(7)
    xy = rng.uniform(-115, 115, (50, 2))
    f, h, h0 = 152.0, 2.0, 0.3
    corr = correct_refraction(xy, f, h, h0)
    r, rc = np.hypot(*xy.T), np.hypot(*corr.T)
    assert np.all(rc < r)
    assert np.allclose(r - rc, refraction_dr(rc, f, h, h0), atol=1e-12)
    assert np.allclose(displace_refraction(corr, f, h, h0), xy, atol=1e-12)
    # direction is kept, the principal point is a fixed point
    assert np.allclose(np.cross(xy, corr), 0.0, atol=1e-9)
    assert np.allclose(correct_refraction([0.0, 0.0], f, h, h0), 0.0)
    assert correct_refraction([10.0, 0.0], f, h, h0).shape == (2,)


# ============================================================================ earth curvature
@pytest.mark.parametrize("ms, f_mm, h_km, printed_um",
                         [row for row in CURVATURE_ROWS if row not in (CURVATURE_TYPO, CURVATURE_EDGE)])
@pytest.mark.parametrize("R_km", [6370.0, 6371.0, 6378.0])
def test_earth_curvature_table(ms, f_mm, h_km, printed_um, R_km):
    """Seed 132-144: ten of the twelve rows are reproduced by rounding, for any conventional
    earth radius (6370, 6371 mean, 6378 equatorial km)."""
    um = earth_curvature_dr(R_TABLE_MM, f_mm, h_km, R_km) * 1000.0
    assert round(um) == printed_um


def test_earth_curvature_table_edge_row():
    """Seed 139 (1:20 000, f = 85 mm, h = 1.7 km, printed 40 µm): 40.57 µm with R = 6371 km
    (40.53 with 6378), 0.57 µm off — just beyond rounding.  Only 6382 ≤ R ≤ 6388 km reproduces
    all eleven non-typo rows by rounding (not a standard radius); we keep R = 6371 km."""
    ms, f_mm, h_km, printed = CURVATURE_EDGE
    um = earth_curvature_dr(R_TABLE_MM, f_mm, h_km) * 1000.0
    assert um == pytest.approx(40.57, abs=0.01)
    assert abs(um - printed) < 0.6
    for R_km in (6382.0, 6385.0, 6388.0):
        for row in CURVATURE_ROWS:
            if row != CURVATURE_TYPO:
                _, f, h, p = row
                assert round(earth_curvature_dr(R_TABLE_MM, f, h, R_km) * 1000.0) == p


def test_earth_curvature_table_typo_row():
    """See CURVATURE_TYPO: printed 17 µm, the formula gives 19.1 µm for h = 0.8 km."""
    ms, f_mm, h_km, printed = CURVATURE_TYPO
    um = earth_curvature_dr(R_TABLE_MM, f_mm, h_km) * 1000.0
    assert um == pytest.approx(19.09, abs=0.01)
    assert round(um) != printed
    R_needed = h_km / (2 * printed * 1e-3) * R_TABLE_MM ** 3 / f_mm ** 2
    assert R_needed > 7000.0


def test_earth_curvature_table_heights_are_above_terrain():
    for ms, f_mm, h_km, _ in CURVATURE_ROWS:
        assert abs(ms * f_mm * 1e-6 - h_km) <= 0.05 + 1e-12


def test_earth_curvature_correction_gives_tangent_plane_projection():
    """A point on the sphere is imaged closer to the nadir than its orthogonal projection onto
    the tangent plane; the correction moves it outwards onto the tangent-plane image."""
    R_km, H_km, f = 6371.0, 3.0, 150.0
    Rm, Hm = R_km * 1e3, H_km * 1e3
    theta = np.linspace(1e-5, 2.7e3 / Rm, 20)             # up to D ≈ 2.7 km
    D = Rm * np.sin(theta)                                # distance from the nadir axis
    drop = Rm * (1.0 - np.cos(theta))                     # below the tangent plane
    r_obs = f * D / (Hm + drop)                           # vertical photo, camera at H
    r_tan = f * D / Hm
    xy = np.c_[r_obs, np.zeros_like(r_obs)]
    corr = correct_earth_curvature(xy, f, H_km, R_km)
    dr = r_tan - r_obs
    assert np.all(corr[:, 0] > r_obs)
    assert np.allclose(corr[:, 0], r_tan, atol=1e-3 * dr.max())
    assert np.allclose(displace_earth_curvature(corr, f, H_km, R_km), xy, atol=1e-12)


def test_refraction_and_curvature_act_in_opposite_directions():
    xy = np.array([[80.0, 60.0]])
    f = 150.0
    assert np.hypot(*correct_refraction(xy, f, 2.0, 0.5)[0]) < 100.0
    assert np.hypot(*correct_earth_curvature(xy, f, 1.5)[0]) > 100.0


# ============================================================================ distortion
def test_balanced_radial_zero_at_origin_and_r0():
    a1, a2, r0 = -4.0e-9, 1.5e-13, 100.0
    assert balanced_radial_dr(0.0, a1, a2, r0) == 0.0
    assert balanced_radial_dr(r0, a1, a2, r0) == pytest.approx(0.0, abs=1e-15)
    r = 70.0
    assert balanced_radial_dr(r, a1, a2, r0) == pytest.approx(
        a1 * r * (r ** 2 - r0 ** 2) + a2 * r * (r ** 4 - r0 ** 4), rel=1e-14)


@pytest.mark.parametrize("a1, a2", [(-4.0e-9, 1.5e-13), (3.0e-9, 0.0), (0.0, -2.0e-13)])
def test_balanced_and_brown_give_same_image(a1, a2):
    f, r0 = 153.0, 100.0
    brown = balanced_to_brown(a1, a2, r0, f)
    assert brown.f_mm == pytest.approx(f * (1 - a1 * r0 ** 2 - a2 * r0 ** 4), rel=1e-15)
    rho = np.linspace(0.0, 1.0, 41)                       # normalised radius tan α
    r = f * rho
    r_d_bal = r + balanced_radial_dr(r, a1, a2, r0)
    r_d_brown = brown.f_mm * rho * (1 + brown.k1 * rho ** 2 + brown.k2 * rho ** 4)
    assert np.allclose(r_d_bal, r_d_brown, rtol=0, atol=1e-12)
    # the same through engine.geometry.camera (principal distance f', pixels = mm here)
    cam = Camera("c", 1000, 1000, brown.f_mm, 500.0, 500.0, k1=brown.k1, k2=brown.k2)
    xd = cam.distort_normalized(np.c_[rho, np.zeros_like(rho)])
    assert np.allclose(cam.f * xd[:, 0], r_d_bal, atol=1e-12)
    # and back
    bal = brown_to_balanced(brown.k1, brown.k2, brown.f_mm, r0)
    assert bal.f_mm == pytest.approx(f, rel=1e-13)
    assert bal.a1 == pytest.approx(a1, rel=1e-10, abs=1e-22)
    assert bal.a2 == pytest.approx(a2, rel=1e-10, abs=1e-26)
    assert bal.r0_mm == r0


def test_brown_to_balanced_displacement_vanishes_at_r0():
    k1, k2, f, r0 = -0.08, 0.02, 100.0, 70.0
    bal = brown_to_balanced(k1, k2, f, r0)
    rho = np.linspace(0.0, 1.2, 25)
    brown_rd = f * rho * (1 + k1 * rho ** 2 + k2 * rho ** 4)
    bal_rd = bal.f_mm * rho + balanced_radial_dr(bal.f_mm * rho, bal.a1, bal.a2, r0)
    assert np.allclose(brown_rd, bal_rd, atol=1e-11)
    assert balanced_radial_dr(r0, bal.a1, bal.a2, r0) == pytest.approx(0.0, abs=1e-13)


def test_ground_error_seed_example():
    """Seed 74: 200 µm at the edge of a 6×6 cm photo from 1 km with f = 80 mm ≈ 2.5 m."""
    assert ground_error_from_image_error(0.200, 80.0, 1000.0) == pytest.approx(2.5)
    assert np.allclose(ground_error_from_image_error(np.array([0.01, 0.1]), 150.0, 1500.0), [0.1, 1.0])


def test_bad_inputs_raise_named_errors():
    with pytest.raises(InputError):
        refraction_dr(100.0, 0.0, 1.0, 0.2)
    with pytest.raises(InputError):
        refraction_k(-1.0, 0.2)
    with pytest.raises(InputError):
        earth_curvature_dr(100.0, 150.0, 1.0, R_km=0.0)
    with pytest.raises(InputError):
        correct_refraction(np.zeros((3, 3)), 150.0, 1.0, 0.2)
    with pytest.raises(InputError):
        ground_error_from_image_error(0.1, -5.0, 100.0)
