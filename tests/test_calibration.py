"""Chessboard camera calibration (engine.adjustment.calibration).

* Synthetic: corners rendered analytically from a known camera (Brown distortion, affinity)
  and known board poses, + Gaussian noise; every estimated parameter within 4σ.
* Real: OpenCV's sample views left01–14 (13 images, ../shared/data/calib_opencv_left_chessboard),
  7×6 inner-corner pattern as used by the README's published result.  Compared with
  cv2.calibrateCamera on the *same* corners (same model: k3 fixed) and with the README values.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from engine.adjustment.calibration import board_points, calibrate_chessboard, find_chessboard_corners, zhang_focal
from engine.geometry.camera import Camera
from engine.geometry.rotation import matrix_from_opk

cv2 = pytest.importorskip("cv2")

PARAMS = ("f", "cx", "cy", "k1", "k2", "p1", "p2", "b1")


def _render(cam, pattern, square, poses):
    """Board corners in our pixel convention for poses (camera_from_board R, t)."""
    _, XYZ = board_points(pattern, square)
    out = []
    for R, t in poses:
        Xc = XYZ @ R.T + t
        assert np.all(Xc[:, 2] > 0)
        out.append(cam.normalized_to_pixel(Xc[:, :2] / Xc[:, 2:3]))
    return out


def _poses(rng, n, pattern, square):
    cols, rows = pattern
    centre = np.array([(cols - 1) * square / 2, (rows - 1) * square / 2, 0.0])
    poses = []
    for k in range(n):
        R = matrix_from_opk(*np.radians(rng.uniform(-30, 30, 3) * [1, 1, 0.5]))
        d = rng.uniform(0.35, 0.5)
        off = np.r_[rng.uniform(-0.04, 0.04, 2), d]
        t = off - R @ centre
        poses.append((R, t))
    return poses


def test_synthetic_calibration_recovers_camera():
    rng = np.random.default_rng(7)
    pattern, square = (9, 6), 0.025
    truth = Camera("c", 800, 600, f=700.0, cx=404.3, cy=296.8, k1=-0.21, k2=0.08, p1=0.0012,
                   p2=-0.0007, b1=0.9)
    poses = _poses(rng, 12, pattern, square)
    views = _render(truth, pattern, square, poses)
    for uv in views:
        assert truth.in_frame(uv).all()
    sigma = 0.3
    noisy = [uv + rng.normal(0, sigma, uv.shape) for uv in views]
    # the closed-form initial f is close to the truth
    _, XYZ = board_points(pattern, square)
    f0 = zhang_focal([XYZ[:, :2]] * len(views), views, 400.0, 300.0)
    assert abs(f0 - truth.f) < 0.05 * truth.f
    res = calibrate_chessboard(noisy + [None], pattern, square, image_size=(800, 600), sigma_px=sigma)
    assert len(res.views_used) == 12 and len(res.views_rejected) == 1
    assert res.sigma0 == pytest.approx(1.0, abs=0.15)
    assert res.rms_px == pytest.approx(sigma * math.sqrt(2), rel=0.15)
    for p in PARAMS:
        est, s = getattr(res.camera, p), res.std[p]
        assert abs(est - getattr(truth, p)) < 4 * s, (p, est, getattr(truth, p), s)
    assert res.fx == pytest.approx(res.camera.f + res.camera.b1)
    d = res.to_dict()
    assert d["fy"] == res.camera.f and "image_rms" in d and d["views_rejected"][0]["reason"] == "no corners"


@pytest.fixture
def left_images(data_dir):
    d = data_dir / "calib_opencv_left_chessboard" / "left"
    if not d.is_dir():
        pytest.skip("calib_opencv_left_chessboard not present")
    files = sorted(d.glob("left*.jpg"))
    assert len(files) == 13
    return files


def test_corner_convention(left_images):
    g = cv2.imread(str(left_images[0]), cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(g, (7, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert ok
    c = cv2.cornerSubPix(g, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
    ours = find_chessboard_corners(left_images[0], (7, 6))
    np.testing.assert_allclose(ours, c.reshape(-1, 2) + 0.5, atol=1e-9)
    assert find_chessboard_corners(np.zeros((100, 100), np.uint8), (7, 6)) is None


def test_real_chessboard_vs_opencv_and_readme(left_images):
    pattern = (7, 6)
    res = calibrate_chessboard(left_images, pattern)
    # the 7×6 sub-pattern is found in 9 of the 13 views (the board has 9×6 inner corners)
    assert sorted(v["view"] for v in res.views_rejected) == ["left04", "left05", "left09", "left11"]
    assert len(res.views_used) == 9 and res.n_corners == 9 * 42
    assert res.rms_px < 0.3
    # cv2.calibrateCamera on the same corners (OpenCV pixel convention: minus 0.5), same model
    _, XYZ = board_points(pattern)
    obj = [XYZ.astype(np.float32)] * len(res.corners)
    img = [(uv - 0.5).astype(np.float32).reshape(-1, 1, 2) for uv in res.corners.values()]
    rms_cv, K, D, _, _ = cv2.calibrateCamera(obj, img, (640, 480), None, None, flags=cv2.CALIB_FIX_K3)
    ours = {"fx": (res.fx, res.std_fx), "fy": (res.fy, res.std_fy),
            "cx": (res.camera.cx, res.std["cx"]), "cy": (res.camera.cy, res.std["cy"])}
    cv = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5}
    # Same observations, same model (f, b1 ↔ fx, fy; k1 k2 p1 p2), same least-squares objective:
    # the two minimisers may differ only by convergence tolerance, so we demand ≪ 3σ (0.01σ).
    for k, (v, s) in ours.items():
        assert abs(v - cv[k]) < 0.01 * s, (k, v, cv[k], s)
    np.testing.assert_allclose([res.camera.k1, res.camera.k2, res.camera.p1, res.camera.p2],
                               D.ravel()[:4], atol=1e-5)
    assert res.rms_px == pytest.approx(rms_cv, rel=1e-6)
    # README (cv2.calibrateCamera, default 5-coefficient model, OpenCV convention → +0.5):
    # fx 534.07, fy 534.12, cx 341.53, cy 232.95.  Our corners give cy 0.9 px lower (1.2σ) —
    # a different OpenCV version / corner refinement in the published run; the k3 term
    # changes the intrinsics by < 0.02 px here.  Demand 3σ and 3 px.
    readme = {"fx": 534.07, "fy": 534.12, "cx": 341.53 + 0.5, "cy": 232.95 + 0.5}
    for k, (v, s) in ours.items():
        assert abs(v - readme[k]) < min(3 * s, 3.0), (k, v, readme[k], s)
