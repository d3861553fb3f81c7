"""Stepwise ("etapové", seed 732-777) orientation of the RC-30 pair 62/63 compared with the
published bundle solution (``/work/shared/data/aerial_rc30_pair_chula``).

Chain: fiducial interior orientation (affine, AffineLSQ/62_affine.csv and 63_affine.csv) →
photo mm of the 12 points of Block_62_63_6TP_TLE2020px.yml → dependent relative orientation
from all 12 points → model → 7-parameter similarity on the 6 GCPs → EO of both photos and
object coordinates of t1…t6.

Tolerance
---------
The stepwise solution is a different estimator from the same measurements, not the bundle
solution: the relative orientation is fixed by the coplanarity of the 12 rays alone, and the
GCPs then only place the rigid model (7 parameters) — while the bundle lets the GCP rays pull
on the relative geometry too.  The two solutions must therefore agree within the precision of
the published bundle (README_source_with_published_results.md), not to its printed digits.
We assert every EO element and every tie-point coordinate within **3 σ** of the published
standard deviations (σ = 0.12-0.17 m / 10-17″ for X0, Y0, ω, φ; 0.056 m / 3-4″ for Z0, κ;
0.03 m XY / 0.095 m Z for the tie points).  The largest differences obtained are ≈ 2.6 σ in
Y0 and ω of both photos (+0.31 m, −26″…−28″): 0.31 m / 2258 m ≈ 28″, i.e. the pair moves
along the strongly correlated Y0-ω (and X0-φ) direction that a 6-GCP pair determines weakly;
the tie points, which depend on the combination, agree to ≤ 0.07 m (≤ 1.1 σ).  The absolute
orientation residuals at the GCPs (≤ 0.07 m, σ0 ≈ 0.044 m) are at the same level.
"""
from __future__ import annotations

import numpy as np
import pytest

yaml = pytest.importorskip("yaml")

PUBLISHED_EO = {  # X0, Y0, Z0 (m), ω, φ, κ (deg); std (m, m, m, ″, ″, ″)
    "P62_15": ((3708.722, 2100.745, 2258.518, 2.195479, -0.432853, -2.216337), (0.168, 0.123, 0.056, 11, 17, 3)),
    "P63_15": ((4908.050, 2089.880, 2257.371, 2.401798, -0.309380, -1.771856), (0.134, 0.119, 0.056, 10, 13, 4)),
}
PUBLISHED_TIE = {  # X, Y, Z, σX, σY, σZ (m)
    "t1": (3881.978, 1486.193, 205.402, 0.034, 0.040, 0.096),
    "t2": (4199.243, 1737.684, 244.341, 0.028, 0.033, 0.093),
    "t3": (4442.128, 1628.684, 256.297, 0.030, 0.036, 0.096),
    "t4": (4273.924, 2111.275, 212.606, 0.028, 0.030, 0.095),
    "t5": (4129.187, 2192.282, 208.918, 0.029, 0.030, 0.095),
    "t6": (4083.634, 2591.685, 309.608, 0.031, 0.038, 0.092),
}
N_SIGMA = 3.0


def _photo_mm(rc30):
    """Interior orientation of both photos and the photo-mm coordinates of the 12 points."""
    from engine.orientation.interior import fit_fiducials, read_fiducials_csv

    y = yaml.safe_load(open(rc30 / "Block_62_63_6TP_TLE2020px.yml"))
    f = float(y["Project"]["FocLen"])
    ios, xy = {}, {}
    for ph, name in (("P62_15", "62_affine.csv"), ("P63_15", "63_affine.csv")):
        fid, meas, cal = read_fiducials_csv(rc30 / "AffineLSQ" / name)
        ios[ph] = fit_fiducials(meas, cal, "affine", ids=fid)
    img = {ph: {str(k): v for k, v in pts.items()} for ph, pts in y["Image"].items()}
    ids = list(img["P62_15"])
    assert set(ids) == set(img["P63_15"]) and len(ids) == 12
    for ph in ios:
        # image coordinates are (column, −row) px, the system the fiducials were measured in
        xy[ph] = ios[ph].pixel_to_photo_mm(np.array([img[ph][i] for i in ids], dtype=np.float64))
    gcp = {str(k): np.array(v, dtype=np.float64) for k, v in y["GCP"].items()}
    return f, ios, ids, xy, gcp, y


def test_rc30_stepwise_against_published_bundle(rc30):
    ro_mod = pytest.importorskip("engine.orientation.relative_orientation")
    from engine.orientation.absolute_orientation import absolute_orientation, orient_model
    from engine.orientation.model import form_model

    f, ios, ids, xy, gcp, y = _photo_mm(rc30)
    # the affine IO equals the published K (mm → px) of the YAML file
    for ph, io in ios.items():
        K = np.array(y["IOP"][ph])
        mm = np.array([[100.0, 200.0], [-80.0, 30.0]])
        assert np.allclose(io.photo_mm_to_pixel(mm), mm @ K[:2, :2].T + K[:2, 2], atol=1e-6)

    # 1) dependent relative orientation from all 12 points (left photo fixed, b_x = 1)
    ro = ro_mod.relative_orientation(xy["P62_15"], xy["P63_15"], f, f, method="dependent", bx=1.0, ids=ids)
    (RL, CL), (RR, CR) = ro.model_cameras()
    assert np.allclose(RL, np.eye(3)) and np.allclose(CL, 0) and CR[0] == pytest.approx(1.0)
    # 2) model: y-parallaxes of a few µm (the published image residuals are ≤ 5 µm)
    model = form_model(xy["P62_15"], xy["P63_15"], (RL, CL), (RR, CR), f, f, ids=ids,
                       names=("P62_15", "P63_15"), orientation_dof=5)
    assert np.abs(model.py).max() < 0.005  # mm
    assert model.sigma0 < 0.004
    # the Gauss-Helmert relative orientation and the intersection minimise the same image
    # corrections of a pair: the pooled model σ0 (redundancy N − 5) is the RO's σ0
    assert model.redundancy == ro.redundancy == 7
    assert model.sigma0 == pytest.approx(ro.sigma0, rel=1e-6)
    # 3) absolute orientation, 7-parameter similarity on the 6 GCPs
    g = [i for i in ids if i in gcp]
    assert len(g) == 6
    ao = absolute_orientation(model.xyz[model.index(g)], np.array([gcp[i] for i in g]), g)
    assert ao.redundancy == 18 - 7
    assert 1190 < ao.m < 1210  # base ≈ 1200 m with b_x = 1
    assert max(np.abs(v).max() for v in ao.residuals.values()) < 0.1
    assert ao.sigma0 < 0.06
    # 4) EO of both photos and the tie points in object space
    om = orient_model(model, ao)
    for ph, (pub, std) in PUBLISHED_EO.items():
        e = om.eo[ph]
        d_pos = e["X0"] - np.array(pub[:3])
        d_ang = (np.degrees(e["opk"]) - np.array(pub[3:])) * 3600.0  # arc-seconds
        assert np.all(np.abs(d_pos) < N_SIGMA * np.array(std[:3])), (ph, d_pos)
        assert np.all(np.abs(d_ang) < N_SIGMA * np.array(std[3:])), (ph, d_ang)
    for t, (X, Y, Z, sX, sY, sZ) in PUBLISHED_TIE.items():
        d = om.points[t] - np.array([X, Y, Z])
        assert np.all(np.abs(d) < N_SIGMA * np.array([sX, sY, sZ])), (t, d)
    # the stepwise precision of the tie points is of the bundle's order
    st = om.std[model.index(list(PUBLISHED_TIE))]
    assert np.all(st[:, :2] < 0.06) and np.all(st[:, 2] < 0.15)


def test_rc30_stepwise_check_points_leave_two_out(rc30):
    """Every pair of GCPs withheld in turn (15 runs): the 4-GCP absolute orientation predicts
    the two check points within 3.5 σ of their propagated precision (orient_model: model
    covariance × m² plus the transformation's share), i.e. the covariance propagation is
    consistent with the real errors (largest normalised error obtained: 2.8; the errors
    themselves are ≤ 0.14 m in XY and ≤ 0.21 m in Z)."""
    import itertools

    ro_mod = pytest.importorskip("engine.orientation.relative_orientation")
    from engine.orientation.absolute_orientation import absolute_orientation, orient_model
    from engine.orientation.model import form_model

    f, _, ids, xy, gcp, _ = _photo_mm(rc30)
    ro = ro_mod.relative_orientation(xy["P62_15"], xy["P63_15"], f, f, method="dependent", bx=1.0, ids=ids)
    model = form_model(xy["P62_15"], xy["P63_15"], *ro.model_cameras(), f, f, ids=ids,
                       names=("P62_15", "P63_15"), orientation_dof=5)
    g = [i for i in ids if i in gcp]
    z = []
    for chk in itertools.combinations(g, 2):
        ao = absolute_orientation(model.xyz[model.index(g)], np.array([gcp[i] for i in g]), g,
                                  check_ids=list(chk))
        assert ao.redundancy == 12 - 7 and set(ao.check_errors) == set(chk)
        om = orient_model(model, ao)
        for c in chk:
            e = ao.check_errors[c]
            assert np.all(np.abs(e[:2]) < 0.15) and abs(e[2]) < 0.3, (chk, c, e)
            z.append(e / np.sqrt(np.diag(om.cov[c])))
    z = np.array(z)
    assert np.abs(z).max() < 3.5
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 2.0
