"""Tests of engine.planning.flight_plan against the seed's tables (seed 106-181, 930-963, 964-1122).

Seed line numbers refer to ../shared/seed/000_c0d308b51b982b98.txt.  Every printed table is
reproduced with a tolerance of half a unit of its last printed digit; where a printed value
cannot be reproduced that way the reason is written next to the row.
"""
from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest

from engine.errors import DegenerateGeometryError, InputError
from engine.planning.flight_plan import (
    INS_ACCURACY_CLASSES, RHO_ARCSEC, FlightCamera, FlightPlan, attitude_ground_error_m,
    bundle_block_accuracy_m, flying_height_m, gsd_from_scale, height_accuracy_m,
    image_motion_um, ins_classes_sufficient, max_exposure_time_s, parse_scale,
    plan_flight, planimetric_accuracy_m, required_attitude_accuracy_arcsec, scale_from_gsd,
    scale_from_height, write_photo_centres_csv,
)
from engine.io.project_csv import read_project
from engine.geometry.rotation import matrix_from_opk

RC30 = FlightCamera.film(153.0)          # 23 × 23 cm wide-angle film camera
SMALL_AREA = (0.0, 0.0, 100.0, 100.0)


# ============================================================================ seed tables
# Flying heights for camera constants and image scales, seed 1083-1091 (exact integers).
FLYING_HEIGHT_TABLE = {   # m_s: {f [mm]: h [m]}
    5_000: {88: 440, 150: 750, 310: 1550},
    10_000: {88: 880, 150: 1500, 310: 3100},
    20_000: {88: 1760, 150: 3000, 310: 6200},
}


@pytest.mark.parametrize("m_s", sorted(FLYING_HEIGHT_TABLE))
def test_flying_height_table_seed_1083(m_s):
    for f_mm, h_printed in FLYING_HEIGHT_TABLE[m_s].items():
        assert flying_height_m(m_s, f_mm) == pytest.approx(h_printed, abs=1e-9)
        plan = plan_flight(FlightCamera.film(f_mm), SMALL_AREA, scale=f"1:{m_s}")
        assert plan.flying_height_m == pytest.approx(h_printed, abs=1e-9)
        assert scale_from_height(h_printed, f_mm) == pytest.approx(m_s)


# Flying heights of the earth-curvature table, seed 132-144: (m_s, f [mm], printed h [km]).
CURVATURE_HEIGHTS = [
    (5_000, 85, 0.4), (5_000, 150, 0.8), (5_000, 300, 1.5),
    (10_000, 85, 0.8), (10_000, 150, 1.5), (10_000, 300, 3.0),
    (20_000, 85, 1.7), (20_000, 150, 3.0), (20_000, 300, 6.0),
    (30_000, 85, 2.5), (30_000, 150, 4.5), (30_000, 300, 9.0),
]


@pytest.mark.parametrize("m_s, f_mm, h_km", CURVATURE_HEIGHTS)
def test_curvature_table_heights_seed_132(m_s, f_mm, h_km):
    # h = m_s·f printed to 0.1 km.  Three values are exact halves and are rounded
    # inconsistently by the seed: 0.75 → 0.8 (up), but 0.85 → 0.8 and 2.55 → 2.5 (down; this is
    # what round-half-even on binary floats gives, 0.85 and 2.55 being stored slightly below the
    # half).  All rows are within half a unit of the last digit, which is what is asserted.
    assert abs(flying_height_m(m_s, f_mm) / 1000.0 - h_km) <= 0.05 + 1e-12


# Flying heights above sea level of the refraction table, seed 106-117, with h0 = 0.5 km:
# (m_s, f [mm], printed h [km], tolerance = half the last printed digit).
REFRACTION_HEIGHTS = [
    # seed 107 is garbled ("1:5 000 | 2.0 | 2.0 300 |"): the f cell repeats the height; f = 300
    # mm from the column pattern of the other two scales; 5000 · 0.3 m + 0.5 km = 2.0 km fits.
    (5_000, 300, 2.0, 0.05), (5_000, 150, 1.3, 0.05), (5_000, 85, 0.9, 0.05),
    (10_000, 300, 3.5, 0.05), (10_000, 150, 2.0, 0.05), (10_000, 85, 1.3, 0.05),
    (20_000, 300, 6.5, 0.05), (20_000, 150, 3.5, 0.05), (20_000, 85, 2.2, 0.05),
    (100_000, 85, 9.0, 0.05),
    (800_000, 1000, 800.0, 0.5),    # satellite row, printed as an integer: 800.5 km
]


@pytest.mark.parametrize("m_s, f_mm, h_km, tol", REFRACTION_HEIGHTS)
def test_refraction_table_heights_above_sea_seed_106(m_s, f_mm, h_km, tol):
    plan = plan_flight(FlightCamera.film(f_mm), SMALL_AREA, scale=m_s, terrain_height_m=500.0)
    assert abs(plan.flying_height_asl_m / 1000.0 - h_km) <= tol + 1e-12
    assert plan.flying_height_asl_m == pytest.approx(plan.flying_height_m + 500.0)
    assert np.allclose(plan.photo_centres[:, 2], plan.flying_height_asl_m)


# Image motion, seed 174-180: (v [km/h], printed v [m/s], m_s, printed s = v·0.01 s [m],
# printed smear [µm]).
SMEAR_TABLE = [
    (150, 42, 5_000, 0.42, 84), (150, 42, 10_000, 0.42, 42), (150, 42, 20_000, 0.42, 21),
    (250, 69, 5_000, 0.69, 138), (250, 69, 10_000, 0.69, 69), (250, 69, 20_000, 0.69, 35),
]


@pytest.mark.parametrize("v_kmh, v_ms, m_s, s_m, smear_um", SMEAR_TABLE)
def test_image_motion_table_seed_174(v_kmh, v_ms, m_s, s_m, smear_um):
    t = 0.01
    assert round(v_kmh / 3.6) == v_ms                      # 41.67 → 42, 69.44 → 69
    assert v_ms * t == pytest.approx(s_m)
    # The table is computed from the *rounded* speeds: with the exact 41.67 / 69.44 m/s the
    # smear would be 83.3 / 41.7 / 20.8 and 138.9 / 69.4 / 34.7 µm (so 138 would print as 139).
    # The last row is 34.5 µm, printed 35 (half up): within half a unit.
    assert abs(image_motion_um(v_ms, t, m_s) - smear_um) <= 0.5 + 1e-9
    # t_max = m_s·Δs/v (seed 172) inverts the table: the printed smear allows 0.01 s.
    assert max_exposure_time_s(m_s, smear_um, v_ms) == pytest.approx(t, rel=0.015)
    assert max_exposure_time_s(m_s, image_motion_um(v_ms, t, m_s), v_ms) == pytest.approx(t)


def test_plan_exposure_time_and_interval():
    # 1:10 000 at 42 m/s with 42 µm allowed → 0.01 s (seed 176); pixels × pixel size also work.
    cam = FlightCamera.film(153.0, scan_pixel_um=21.0)
    plan = plan_flight(cam, SMALL_AREA, scale=10_000, speed_m_s=42.0, image_motion_px=2.0)
    assert plan.image_motion_um == pytest.approx(42.0)
    assert plan.max_exposure_time_s == pytest.approx(0.01)
    assert plan.exposure_interval_s == pytest.approx(plan.base_m / 42.0)
    plan = plan_flight(RC30, SMALL_AREA, scale=10_000)
    assert plan.max_exposure_time_s is None and plan.exposure_interval_s is None


# Required attitude accuracy for 10 cm on the ground, seed 1097-1102:
# (h [m], f [mm], printed m_s, printed α ['']).
ATTITUDE_TABLE = [(500, 88, 5680, 41), (1000, 150, 6670, 20), (3000, 150, 20_000, 7)]


@pytest.mark.parametrize("h, f_mm, m_s, alpha", ATTITUDE_TABLE)
def test_required_attitude_table_seed_1097(h, f_mm, m_s, alpha):
    # m_s = h/f printed to three significant digits: 5681.8 → 5680, 6666.7 → 6670, 20 000.
    assert float(f"{scale_from_height(h, f_mm):.3g}") == m_s
    a = required_attitude_accuracy_arcsec(0.10, h)                   # α = ρ''·0.1 m / h
    if h == 1000:
        # 0.1 m / 1000 m = 20.63'' would round to 21; the seed prints 20 — truncated, or
        # computed with ρ'' ≈ 200 000 (which however would give 40'', not the printed 41'', for
        # the first row).  Not forced: asserted as "printed = floor(formula)", within 1''.
        assert math.floor(a) == alpha and abs(a - alpha) < 1.0
    else:
        assert round(a) == alpha                                     # 41.25 → 41, 6.88 → 7
    plan = plan_flight(FlightCamera.film(f_mm), SMALL_AREA, scale=h / (f_mm / 1000.0))
    assert plan.flying_height_m == pytest.approx(h)
    assert plan.required_attitude_arcsec == pytest.approx(a)


def test_attitude_statements_seed_1093_1095():
    # "how many arc-seconds is 10 cm from 3 km … about 7''" (seed 1093)
    assert required_attitude_accuracy_arcsec(0.10, 3000.0) == pytest.approx(6.875, abs=1e-3)
    # "1 µm in the photo corresponds to 2 cm" (seed 1093) — at 1:20 000, the 3 km / 150 mm row
    assert planimetric_accuracy_m(20_000, 1.0) == pytest.approx(0.02)
    # "10-20'' in the rotations … better than 10 cm on the ground" (seed 1095), at 1000 m
    assert attitude_ground_error_m(20.0, 1000.0) == pytest.approx(0.09696, abs=1e-5)
    assert attitude_ground_error_m(20.0, 1000.0) < 0.10
    assert attitude_ground_error_m(required_attitude_accuracy_arcsec(0.1, 1234.0), 1234.0) == \
        pytest.approx(0.1)
    assert RHO_ARCSEC == pytest.approx(206264.806, abs=1e-3)
    # Datasheets quoted in the seed (992-993, 1019-1020): Apogee-D 0.008° roll/pitch = 28.8''
    # meets the 10 cm requirement at 500 m (41'') but not at 1000 m (20.6''); VN-200's 0.1°
    # gives 1.75 m on the ground from 1 km.
    apogee = 0.008 * 3600.0
    assert apogee <= required_attitude_accuracy_arcsec(0.1, 500.0)
    assert apogee > required_attitude_accuracy_arcsec(0.1, 1000.0)
    assert attitude_ground_error_m(0.1 * 3600.0, 1000.0) == pytest.approx(1.745, abs=1e-3)
    # Not reproduced: the conclusion of seed 1110 ("10 cm in position and 15'' in rotation
    # correspond to 8-11 µm in the photo and 15-22 µm in heights") states no camera or scale,
    # so there is no formula to test it with.  (f·15'' is 10.9 µm for f = 150 mm, the upper end
    # of the 8-11 µm range, but that is an interpretation, not a check.)


def test_ins_accuracy_classes_seed_1049():
    # The table is data (no formula); check the transcription's structure and what it implies.
    assert set(INS_ACCURACY_CLASSES) == {"high", "medium", "low"}
    for rows in INS_ACCURACY_CLASSES.values():
        assert set(rows) == {"1 h", "1 min", "1 s"}
        for (p_lo, p_hi), (r_lo, r_hi) in rows.values():
            assert 0 <= p_lo <= p_hi and 0 <= r_lo <= r_hi
    # the drift grows with time within every class, and the classes are ordered
    for cls in INS_ACCURACY_CLASSES.values():
        assert cls["1 s"][1][1] <= cls["1 min"][1][1] <= cls["1 h"][1][1]
    for t in ("1 s", "1 min", "1 h"):
        hi = [INS_ACCURACY_CLASSES[c][t][1][1] for c in ("high", "medium", "low")]
        assert hi == sorted(hi)
    # 7'' at 3 km needs a high-class INS even with 1 s GNSS updates (medium: 3-5·10⁻³° = 11-18'')
    need = required_attitude_accuracy_arcsec(0.1, 3000.0)
    assert ins_classes_sufficient(need, "1 s") == ["high"]
    assert ins_classes_sufficient(need, "1 min") == ["high"]
    assert ins_classes_sufficient(need, "1 h") == []
    # 20'' (1 km) is met by a medium INS with 1 s updates
    assert ins_classes_sufficient(20.0, "1 s") == ["high", "medium"]
    with pytest.raises(InputError):
        ins_classes_sufficient(20.0, "2 s")


def test_accuracy_rules_seed_154_962():
    # m_XY = m_s·m_x'y', m_Z = (h/b)·m_s·m_p (seed 154)
    assert planimetric_accuracy_m(10_000, 3.0) == pytest.approx(0.03)
    assert height_accuracy_m(1530.0, 920.0, 10_000, 3.0) == pytest.approx(1530 / 920 * 0.03)
    # σ_xy = ±3 µm·m_s, σ_z = ±0.03 ‰·h (seed 962)
    sxy, sz = bundle_block_accuracy_m(10_000, 1500.0)
    assert sxy == pytest.approx(0.03) and sz == pytest.approx(0.045)
    sxy, sz = bundle_block_accuracy_m(np.array([5_000, 20_000]), np.array([750.0, 3000.0]))
    assert np.allclose(sxy, [0.015, 0.06]) and np.allclose(sz, [0.0225, 0.09])
    # For the wide-angle camera the bundle rule is meant for, 60 % overlap (b/h ≈ 0.6) and 3 µm
    # the stereo formula and the bundle rule agree to 10 %: 5.0 cm vs 4.6 cm at 1:10 000.
    plan = plan_flight(RC30, (0, 0, 2000, 1000), scale=10_000)
    assert plan.base_height_ratio == pytest.approx(920 / 1530)
    assert plan.sigma_xy_m == pytest.approx(plan.bundle_sigma_xy_m)
    assert plan.sigma_z_m == pytest.approx(1530 / 920 * 0.03)              # 4.99 cm
    assert plan.bundle_sigma_z_m == pytest.approx(0.0459)
    assert abs(plan.sigma_z_m / plan.bundle_sigma_z_m - 1) < 0.1
    assert not any("wide-angle" in n for n in plan.notes)
    narrow = plan_flight(FlightCamera.film(305.0), (0, 0, 2000, 1000), scale=10_000)
    assert any("wide-angle" in n for n in narrow.notes)


# ============================================================================ scale / GSD
def test_parse_scale_and_gsd():
    assert parse_scale(10_000) == parse_scale("1:10 000") == parse_scale("10000") == 10_000
    assert parse_scale(1 / 5000) == pytest.approx(5000)
    assert parse_scale("1 : 20_000") == 20_000
    cam = FlightCamera.from_pixels(100.0, 14204, 10652, 3.76)
    assert cam.sensor_width_mm == pytest.approx(53.40704)
    plan = plan_flight(cam, SMALL_AREA, gsd_m=0.05)
    assert plan.scale_number == pytest.approx(0.05 / 3.76e-6)
    assert plan.gsd_m == pytest.approx(0.05)
    assert plan.flying_height_m == pytest.approx(0.05 / 3.76e-6 * 0.1)
    assert gsd_from_scale(scale_from_gsd(0.07, 0.0046), 0.0046) == pytest.approx(0.07)
    assert plan_flight(RC30, SMALL_AREA, scale=10_000).gsd_m is None


# ============================================================================ block layout
def test_counts_2km_by_1km_by_hand():
    # 1:10 000, 23 × 23 cm, f = 153 mm, p = 60 %, q = 30 %:
    #   footprint 0.23 m·10 000 = 2300 m, b = 0.4·2300 = 920 m, a = 0.7·2300 = 1610 m,
    #   h = 10 000·0.153 = 1530 m.  Across: 1000 m ≤ 2300 m → 1 strip.  Along: 2000 m needs
    #   ceil(2000 / 920) = 3 bases → 4 photos, plus 1 extra at each end → 6 photos.
    plan = plan_flight(RC30, (0.0, 0.0, 2000.0, 1000.0), scale=10_000, terrain_height_m=250.0)
    assert plan.footprint_along_m == pytest.approx(2300) and plan.footprint_across_m == pytest.approx(2300)
    assert plan.base_m == pytest.approx(920) and plan.strip_spacing_m == pytest.approx(1610)
    assert plan.flying_height_m == pytest.approx(1530) and plan.flying_height_asl_m == pytest.approx(1780)
    assert plan.n_strips == 1 and plan.images_per_strip == (6,) and plan.n_images == 6
    # centred on the area: 4 nominal photos at 1000 ± 1.5·920, then one more at each end
    assert np.allclose(plan.photo_centres[:, 0], 1000 + 920 * np.arange(-2.5, 3.0))
    assert np.allclose(plan.photo_centres[:, 1], 500)
    assert np.allclose(plan.photo_centres[:, 2], 1780)
    assert np.allclose(plan.kappa_deg, 0)
    assert plan.image_ids == tuple(f"S01_{i:03d}" for i in range(1, 7))
    # without the extra photos: 4
    assert plan_flight(RC30, (0, 0, 2000, 1000), scale=10_000, extra_images=0).n_images == 4
    # strips along Y: 1000 m along needs ceil(1000/920) = 2 bases → 3 + 2 = 5 photos
    plan_y = plan_flight(RC30, (0, 0, 2000, 1000), scale=10_000, direction_deg=90)
    assert plan_y.n_strips == 1 and plan_y.images_per_strip == (5,)
    assert np.allclose(plan_y.photo_centres[:, 0], 1000)


def test_counts_10km_by_6km_by_hand():
    # across: ceil((6000 − 2300) / 1610) + 1 = ceil(2.298) + 1 = 4 strips at 3000 + (k − 1.5)·1610
    # along:  ceil(10 000 / 920) + 1 = 11 + 1 = 12 photos + 2 extra = 14 per strip → 56
    plan = plan_flight(RC30, (0, 0, 10_000, 6000), scale=10_000)
    assert plan.n_strips == 4 and plan.images_per_strip == (14,) * 4 and plan.n_images == 56
    ys = [plan.photo_centres[plan.strip == k, 1] for k in range(1, 5)]
    assert np.allclose([y[0] for y in ys], 3000 + 1610 * (np.arange(4) - 1.5))
    assert all(np.ptp(y) < 1e-9 for y in ys)
    # serpentine: strips 2 and 4 flown back (κ = 180°), numbered in flight order
    x2 = plan.photo_centres[plan.strip == 2, 0]
    assert np.all(np.diff(x2) < 0) and np.allclose(plan.kappa_deg[plan.strip == 2], 180)
    assert np.all(np.diff(plan.photo_centres[plan.strip == 1, 0]) > 0)
    one_way = plan_flight(RC30, (0, 0, 10_000, 6000), scale=10_000, serpentine=False)
    assert np.allclose(one_way.kappa_deg, 0)


def test_exact_multiples_are_not_rounded_up():
    # 1840 m = 2 bases exactly → 3 photos (+2); 2300 + 1610 m across = 2 strips exactly
    plan = plan_flight(RC30, (0, 0, 1840, 3910), scale=10_000)
    assert plan.n_strips == 2 and plan.images_per_strip == (5, 5)
    # an area much smaller than one footprint still gets a stereo pair, plus 2 extra
    tiny = plan_flight(RC30, (0, 0, 1e-3, 1.0), scale=10_000)
    assert tiny.n_strips == 1 and tiny.images_per_strip == (4,)   # 1 base → 2 photos, +2


def test_along_track_height_and_kappa_convention():
    cam = FlightCamera(f_mm=100.0, sensor_width_mm=60.0, sensor_height_mm=40.0)
    plan = plan_flight(cam, (0, 0, 3000, 3000), scale=10_000, along_track="height", direction_deg=30)
    assert plan.footprint_along_m == pytest.approx(400) and plan.footprint_across_m == pytest.approx(600)
    # the photo axis that lies along the flight (y' here, x' for "width") points along the heading
    for k, s in zip(plan.kappa_deg, plan.strip):
        heading = math.radians(30 + (180 if s % 2 == 0 else 0))
        R = matrix_from_opk(0.0, 0.0, math.radians(k))
        assert np.allclose(R @ [0, 1, 0], [math.cos(heading), math.sin(heading), 0], atol=1e-12)
    plan_w = plan_flight(cam, (0, 0, 3000, 3000), scale=10_000, direction_deg=30)
    assert plan_w.footprint_along_m == pytest.approx(600)
    R = matrix_from_opk(0.0, 0.0, math.radians(plan_w.kappa_deg[0]))
    assert np.allclose(R @ [1, 0, 0], [math.cos(math.radians(30)), math.sin(math.radians(30)), 0])


# ============================================================================ coverage
def _inside(poly, pts):
    """Even-odd point-in-polygon (boundary points count as inside for the sampled points)."""
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), bool)
    for (x1, y1), (x2, y2) in zip(poly, np.roll(poly, -1, axis=0)):
        cond = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (x < xc)
    return inside


def _samples(poly, n=60):
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)), -1)
    g = g.reshape(-1, 2)
    ring = np.vstack([poly, poly[:1]])
    t = np.linspace(0, 1, 25)[:, None]
    edges = np.vstack([a + t * (b - a) for a, b in zip(ring[:-1], ring[1:])])
    return np.vstack([g[_inside(poly, g)], edges])


POLYGONS = {
    "irregular": np.array([[1000, 200], [7300, 900], [8200, 5200], [4000, 6900], [600, 4100]], float),
    "L-shape": np.array([[0, 0], [9000, 0], [9000, 2500], [3000, 2500], [3000, 7000], [0, 7000]], float),
    "survey coordinates": np.array([[-740000, -1045000], [-735500, -1046000], [-734000, -1041500],
                                    [-739000, -1040800]], float),
}


@pytest.mark.parametrize("name", sorted(POLYGONS))
@pytest.mark.parametrize("direction", [0.0, 37.0, 90.0, -120.0])
def test_polygon_is_covered_in_stereo(name, direction):
    poly = POLYGONS[name]
    plan = plan_flight(RC30, poly, scale=8_000, direction_deg=direction, extra_images=0)
    pts = _samples(poly)
    cov = plan.covers(pts)
    assert cov.any(axis=1).all()                          # every point is photographed
    per_strip = np.stack([cov[:, plan.strip == k].sum(axis=1) for k in range(1, plan.n_strips + 1)], 1)
    # every point is in ≥ 2 photos of one strip (stereo), the area ends included — already
    # without the extra photos; the extra ones add a margin of one base beyond the area
    assert (per_strip.max(axis=1) >= 2).all()
    full = plan_flight(RC30, poly, scale=8_000, direction_deg=direction)
    assert full.n_images == plan.n_images + 2 * plan.n_strips
    assert (full.covers(pts).sum(axis=1) >= 2).all()
    # strips are clipped to the area: no photo centre further than half a footprint plus one
    # base (the extra photo) outside the area's bounding box in the strip frame
    t = math.radians(direction)
    d = np.array([math.cos(t), math.sin(t)])
    u_area, u_ph = poly @ d, full.photo_centres[:, :2] @ d
    margin = full.footprint_along_m / 2 + full.base_m + 1e-6
    assert u_ph.min() >= u_area.min() - margin and u_ph.max() <= u_area.max() + margin


def test_footprints_match_covers():
    plan = plan_flight(RC30, POLYGONS["irregular"], scale=8_000, direction_deg=37.0)
    fp = plan.footprints()
    assert fp.shape == (plan.n_images, 4, 2)
    assert np.allclose(fp.mean(axis=1), plan.photo_centres[:, :2])
    assert plan.covers(fp[:, 0]).diagonal().all()
    side = np.linalg.norm(fp[:, 1] - fp[:, 0], axis=1)
    assert np.allclose(side, plan.footprint_along_m)


def test_low_overlap_leaves_stereo_gaps_and_warns():
    plan = plan_flight(RC30, (0, 0, 10_000, 1000), scale=10_000, forward_overlap=0.4, extra_images=0)
    assert any("50 %" in n for n in plan.notes)
    pts = np.column_stack([np.linspace(0, 10_000, 2001), np.full(2001, 500.0)])
    assert (plan.covers(pts).sum(axis=1) < 2).any()


# ============================================================================ validation
@pytest.mark.parametrize("kw", [
    dict(forward_overlap=1.0), dict(forward_overlap=-0.1), dict(forward_overlap=60),
    dict(side_overlap=1.2), dict(side_overlap=float("nan")),
    dict(scale=0), dict(scale=-5000), dict(scale="1:abc"),
    dict(scale=None, gsd_m=0.0), dict(scale=None, gsd_m=-0.1), dict(scale=10_000, gsd_m=0.1),
    dict(scale=None), dict(speed_m_s=0.0), dict(image_motion_um=-1.0),
    dict(image_motion_um=10.0, image_motion_px=0.5), dict(along_track="diagonal"),
    dict(extra_images=-1), dict(extra_images=1.5), dict(direction_deg=float("inf")),
])
def test_invalid_parameters_raise_input_error(kw):
    args = dict(scale=10_000)
    args.update(kw)
    cam = FlightCamera.film(153.0, scan_pixel_um=20.0)
    with pytest.raises(InputError) as exc:
        plan_flight(cam, SMALL_AREA, **args)
    assert isinstance(exc.value, ValueError)
    assert str(exc.value).startswith("<input>: ")


def test_gsd_or_pixel_motion_without_pixel_size():
    with pytest.raises(InputError, match="pixel_size_mm"):
        plan_flight(RC30, SMALL_AREA, gsd_m=0.1)
    with pytest.raises(InputError, match="pixel_size_mm"):
        plan_flight(RC30, SMALL_AREA, scale=10_000, image_motion_px=0.5)


def test_overlap_message_is_clear():
    with pytest.raises(ValueError, match=r"forward_overlap: must be a fraction in \[0, 1\)"):
        plan_flight(RC30, SMALL_AREA, scale=10_000, forward_overlap=60)


@pytest.mark.parametrize("area", [
    [(0, 0), (10, 10)],                                  # two vertices
    [(0, 0), (10, 10), (20, 20)],                        # collinear
    [(5, 5), (5, 5), (5, 5), (5, 5)],                    # one point
    [(0, 0), (10, 0), (0, 0)],                           # closed ring of two vertices
    (0, 0, 0, 100),                                      # rectangle without width
    (10, 0, 0, 10),                                      # xmax < xmin
])
def test_degenerate_area(area):
    with pytest.raises(DegenerateGeometryError, match="area"):
        plan_flight(RC30, area, scale=10_000)


@pytest.mark.parametrize("area", [[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [(0, 0), (1, float("nan")), (0, 1)],
                                  "abc", (1, 2, 3)])
def test_malformed_area(area):
    with pytest.raises(InputError, match="area"):
        plan_flight(RC30, area, scale=10_000)


def test_camera_validation():
    with pytest.raises(InputError, match="f_mm"):
        FlightCamera(f_mm=0.0, sensor_width_mm=10, sensor_height_mm=10)
    with pytest.raises(InputError, match="sensor_height_mm"):
        FlightCamera(f_mm=50.0, sensor_width_mm=10)
    with pytest.raises(InputError, match="disagrees"):
        FlightCamera(f_mm=50.0, sensor_width_mm=10, sensor_height_mm=10, width_px=1000,
                     height_px=1000, pixel_size_mm=0.005)
    cam = FlightCamera(f_mm=50.0, sensor_width_mm=36.0, sensor_height_mm=24.0, pixel_size_mm=0.006)
    assert (cam.width_px, cam.height_px) == (6000, 4000)
    engine_cam = cam.to_camera()
    assert engine_cam.f == pytest.approx(50 / 0.006) and engine_cam.cx == 3000
    with pytest.raises(InputError):
        RC30.to_camera()
    with pytest.raises(InputError, match="camera"):
        plan_flight("RC30", SMALL_AREA, scale=10_000)


# ============================================================================ output
def test_to_dict_and_table():
    plan = plan_flight(RC30, (0, 0, 2000, 1000), scale=10_000, speed_m_s=60.0, image_motion_um=20.0)
    d = json.loads(json.dumps(plan.to_dict()))
    assert d["n_images"] == 6 and d["n_strips"] == 1 and d["images_per_strip"] == [6]
    assert d["flying_height_m"] == pytest.approx(1530.0)
    assert d["max_exposure_time_s"] == pytest.approx(10_000 * 20e-6 / 60)
    assert d["images"][0]["image"] == "S01_001" and d["images"][0]["kappa_deg"] == 0.0
    assert d["camera"]["f_mm"] == 153.0
    assert plan.photo_centres.shape == (6, 3) and plan.photo_centres.dtype == np.float64
    assert plan.omega_phi_kappa_deg.shape == (6, 3)
    text = plan.table()
    for key in ("1 : 10 000", "1530.0 m", "920.0 m", "1610.0 m", "3.33 ms", "seed 962"):
        assert key in text
    assert isinstance(plan, FlightPlan)


def test_csv_round_trip_through_read_project(tmp_path):
    plan = plan_flight(RC30, POLYGONS["survey coordinates"], scale=10_000, direction_deg=25.0,
                       terrain_height_m=312.5)
    (tmp_path / "cameras.csv").write_text("camera,width,height,f,cx,cy\nRC30,11500,11500,7650,5750,5750\n")
    out = write_photo_centres_csv(plan, tmp_path / "images.csv", camera_id="RC30")
    assert out == os.fspath(tmp_path / "images.csv")
    assert sorted(os.listdir(tmp_path)) == ["cameras.csv", "images.csv"]     # no temp files left
    proj = read_project(tmp_path)
    images = proj.images if isinstance(proj.images, list) else list(proj.images.values())
    assert [im.id for im in images] == list(plan.image_ids)
    X0 = np.array([im.X0 for im in images])
    opk = np.degrees(np.array([im.opk for im in images]))
    assert np.allclose(X0, plan.photo_centres, atol=1e-4, rtol=0)
    assert np.allclose(opk[:, :2], 0) and np.allclose(opk[:, 2], plan.kappa_deg, atol=1e-9)
    assert all(im.camera == "RC30" and im.sigma_X0 is None and im.sigma_opk is None for im in images)
    # header comment, column order of images.csv, a comment before every strip
    lines = (tmp_path / "images.csv").read_text().splitlines()
    header = [ln for ln in lines if not ln.startswith("#")][0]
    assert header == "image,camera,file,X0,Y0,Z0,omega,phi,kappa,sX0,sY0,sZ0,somega,sphi,skappa"
    assert sum(ln.startswith("# strip ") for ln in lines) == plan.n_strips


def test_csv_mission_list_with_strip_column(tmp_path):
    plan = plan_flight(RC30, (0, 0, 10_000, 6000), scale=10_000)
    path = tmp_path / "mission.csv"
    write_photo_centres_csv(plan, path, strip_column=True)
    rows = list(csv.reader(ln for ln in path.read_text().splitlines() if not ln.startswith("#")))
    assert rows[0] == ["image", "strip", "X0", "Y0", "Z0", "omega", "phi", "kappa"]
    body = rows[1:]
    assert len(body) == 56
    assert [int(r[1]) for r in body] == list(plan.strip)
    assert np.allclose(np.array([[float(c) for c in r[2:5]] for r in body]), plan.photo_centres)
    assert {r[7] for r in body if r[1] == "2"} == {"180.0"}
    with pytest.raises(InputError):
        write_photo_centres_csv(plan, tmp_path / "x.csv", camera_id="a,b")
