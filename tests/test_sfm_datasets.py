"""SfM on two more public datasets (registration fraction) and GPS georeferencing.

* monstree_subset: 11 iPhone 7 photos (4032×3024, EXIF orientation 6, GPS).
* opensfm_lund: 29 phone photos, 1024×768, GPS EXIF (GPSDOP = 10 → σ 10 m / 20 m).

The figures asserted are the ones measured on the 2-core development machine (see
docs/sfm.md, "Other datasets"), with some margin.  The synthetic tests of
:func:`engine.sfm.gps.georeference_with_gps` need no data.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from engine.errors import DegenerateGeometryError, TooFewPointsError
from engine.geometry.camera import Camera
from engine.project import Image, ObjectPoint, Observation, Project
from engine.geometry.rotation import matrix_from_opk, opk_from_matrix
from engine.sfm.reconstruction import SfMOptions, run_sfm
from engine.sfm.gps import georeference_with_gps


# ----------------------------------------------------------------------------- synthetic
def _block(centres, seed=0, n_points=150, noise_gps=0.0):
    """A small oriented block in an arbitrary 'SfM' frame plus the GPS project in the true frame."""
    rng = np.random.default_rng(seed)
    cam = Camera("c", f=1000.0, cx=500.0, cy=400.0, width=1000, height=800)
    true = Project(cameras={"c": cam})
    pts = rng.uniform([-20, -20, -5], [20, 20, 5], size=(n_points, 3))
    # similarity true → SfM frame
    m, R = 0.05, matrix_from_opk(0.3, -0.2, 1.1)
    t = np.array([3.0, -1.0, 2.0])
    sfm = Project(cameras={"c": Camera("c", f=1000.0, cx=500.0, cy=400.0, width=1000, height=800)})
    gps = Project(cameras={"c": cam})
    for n, C in enumerate(centres):
        C = np.asarray(C, float)
        Rim = matrix_from_opk(0.0, 0.0, 0.1 * n)  # looking down (photo z up)
        iid = f"img{n:02d}.jpg"
        sfm.images[iid] = Image(iid, "c", X0=m * R @ C + t, opk=np.array(opk_from_matrix(R @ Rim)))
        g = Image(iid, "c", X0=C + rng.normal(0, noise_gps, 3) if noise_gps else C.copy())
        g.sigma_X0 = np.array([3.0, 3.0, 6.0])
        gps.images[iid] = g
        for k, X in enumerate(pts):
            xc = Rim.T @ (X - C)
            if xc[2] >= -1:
                continue
            u = cam.cx + cam.f * xc[0] / -xc[2]
            v = cam.cy - cam.f * xc[1] / -xc[2]
            if 0 <= u <= cam.width and 0 <= v <= cam.height:
                sfm.observations.append(Observation(iid, f"p{k}", np.array([u, v])))
    for k, X in enumerate(pts):
        sfm.points[f"p{k}"] = ObjectPoint(f"p{k}", m * R @ X + t)
    return sfm, gps


def test_gps_georeference_synthetic_with_outlier():
    xs, ys = np.meshgrid(np.arange(4) * 8.0 - 12, np.arange(3) * 8.0 - 8)
    centres = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 40.0)], axis=1)
    sfm, gps = _block(centres, noise_gps=0.5)
    gps.images["img05.jpg"].X0 = gps.images["img05.jpg"].X0 + np.array([60.0, 0, 0])  # gross GPS error
    r = georeference_with_gps(sfm, gps, self_calibrate=())
    assert r.rejected == ["img05.jpg"]
    assert r.gps_rms < 2.0
    assert abs(r.similarity.m - 20.0) < 1.0  # 0.5 m GPS noise on a 24 m block
    assert r.mode == "datum" and r.bundle.datum == "gnss" and np.isfinite(r.bundle.sigma0)
    assert r.bundle_gps_rms < 2.0
    assert sfm.images["img05.jpg"].sigma_X0 is None


def test_gps_georeference_weak_gps_small_object():
    """Phone GPS (σ 3 m / 6 m) around a ~4 m camera circle: too weak to be the datum.

    The a-priori rotation σ is ≈ 4.2 m / (2 m · √8) ≈ 0.75 rad > WEAK_ROTATION_RAD, so "auto"
    runs a free-network bundle in the GPS frame and warns; "datum" is still available on request.
    """
    ang = np.arange(8) * 2 * np.pi / 8
    centres = np.stack([2.0 * np.cos(ang), 2.0 * np.sin(ang), np.full(8, 40.0)], axis=1)
    sfm, gps = _block(centres, seed=3, noise_gps=0.0)
    r = georeference_with_gps(sfm, gps, self_calibrate=())
    assert r.mode == "weak" and r.rotation_sigma_rad > 0.5
    assert r.warnings and "free network" in r.warnings[0]
    assert r.bundle.datum == "free" and r.bundle.converged and r.sigma0 < 1e-3  # noise-free block
    assert r.gps_rms < 1e-6 and r.bundle_gps_rms < 1e-3  # exact GPS: similarity and bundle stay put
    assert all(im.sigma_X0 is None and im.X0_gnss is None for im in sfm.images.values())  # not a datum later
    d = r.to_dict()
    assert d["mode"] == "weak" and d["rotation_sigma_deg"] > 28
    assert georeference_with_gps(*_block(centres, seed=3), self_calibrate=(), gps_mode="datum").mode == "datum"


def test_gps_georeference_degenerate():
    line = [(5.0 * k, 0.0, 40.0) for k in range(6)]
    sfm, gps = _block(line)
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        georeference_with_gps(sfm, gps)
    sfm, gps = _block([(0, 0, 40), (10, 0, 40), (0, 10, 40)])
    del gps.images["img02.jpg"]
    with pytest.raises(TooFewPointsError):
        georeference_with_gps(sfm, gps)


# ----------------------------------------------------------------------------- datasets
def _run(images, **kw):
    t0 = time.perf_counter()
    res = run_sfm(images, SfMOptions(num_threads=2, **kw))
    dt = time.perf_counter() - t0
    frac = len(res.registered) / res.stats["n_images"]
    print(f"\n{images.parent.name}: registered {len(res.registered)}/{res.stats['n_images']} ({frac:.0%}) "
          f"in {dt:.1f} s; stages {({k: round(v, 1) for k, v in res.stats['seconds'].items()})}")
    return res, frac


@pytest.mark.pycolmap
@pytest.mark.slow
def test_monstree_subset(data_dir):
    images = data_dir / "monstree_subset" / "images"
    if not images.is_dir():
        pytest.skip("monstree_subset not present")
    res, frac = _run(images, max_image_size=1000, max_num_features=4096)
    assert frac >= MONSTREE_MIN_FRACTION
    assert np.isfinite(res.stats["mean_reprojection_error_px"])
    # the iPhone writes GPS with GPSHPositioningError (16 m here).  The GPS positions span only
    # ~3 m, far less than their σ: the similarity places the block (RMS 0.8 m measured) but the
    # GPS cannot be the bundle's datum (rotation σ ≈ 16 m / (1.5 m · √10) ≈ 3 rad) → weak mode:
    # a free-network bundle in the GPS frame, with a warning.
    g = georeference_with_gps(res, images, frame="enu")
    print(f"GPS: rms {g.gps_rms:.2f} m {np.round(g.gps_rms_xyz, 2)}, rejected {g.rejected}, "
          f"scale {g.similarity.m:.4g}, mode {g.mode}, σ0 {g.sigma0:.3f}")
    assert g.gps_rms < MONSTREE_MAX_GPS_RMS
    assert len(g.used) >= 8
    assert g.mode == "weak" and g.warnings and np.degrees(g.rotation_sigma_rad) > 10
    assert g.bundle.datum == "free" and g.bundle.converged and 0.2 < g.sigma0 < 3.0
    # the free network keeps the block where the similarity put it (inner constraints)
    assert g.bundle_gps_rms < MONSTREE_MAX_GPS_RMS


@pytest.mark.pycolmap
@pytest.mark.slow
def test_lund_with_gps(data_dir):
    """OpenSfM's Lund street sequence: oriented without crash, the registered fraction reported
    (what the issue asks for this data set).

    Measured: the result is not stable between runs on this data (multi-threaded SIFT/matching
    change the database; COLMAP's mapper then picks different initial pairs): 29/29 in most
    runs with the EXIF focal prior and the unseeded retries, but also 6/29 and 3/29, and a
    29-image model whose GPS residuals were 31 m RMS (a distorted street model) — see
    docs/sfm.md.  So only the crash-free run and a finite GPS fit are asserted here; the GPS
    georeferencing itself is asserted on synthetic blocks and on Monstree.
    """
    images = data_dir / "opensfm_lund" / "images"
    if not images.is_dir():
        pytest.skip("opensfm_lund not present")
    res, frac = _run(images, **LUND_OPTIONS)
    assert len(res.registered) >= 2
    if len(res.registered) < 3:
        with pytest.raises(TooFewPointsError):
            georeference_with_gps(res, images, frame="enu")
        return
    try:
        g = georeference_with_gps(res, images, frame="enu")
    except DegenerateGeometryError as e:  # named error, never NaN (weak few-image models)
        print(f"Lund GPS georeferencing refused: {e}")
        return
    print(f"Lund GPS: rms {g.gps_rms:.2f} m {np.round(g.gps_rms_xyz, 2)}, rejected {g.rejected}, "
          f"sigma0 {g.bundle.sigma0}")
    assert np.isfinite(g.gps_rms)


MONSTREE_MIN_FRACTION = 0.8  # measured 10/11
MONSTREE_MAX_GPS_RMS = 5.0
LUND_OPTIONS = dict(max_image_size=1024, max_num_features=8192, matcher="exhaustive")
