"""Epipolar geometry, normal case and resampling (engine.orientation.epipolar; seed 1573-1623, 1236-1297).

Synthetic pairs: random object points seen by two cameras with a base, convergence and
tilts of a few degrees and Brown lens distortion.  OpenCV is used only as a cross-check.
"""
import numpy as np
import pytest
from scipy import ndimage

from engine.geometry.camera import Camera
from engine.geometry.collinearity import backproject_to_plane, project, project_pixels
from engine.orientation.epipolar import (
    epipolar_distances, epipolar_lines, epipoles, essential_from_orientation, essential_from_points,
    fundamental_from_orientation, fundamental_from_points, normal_case_rectification,
    rectify_points, resample_normal_case, sampson_distances, search_interval, unrectify_points,
)
from engine.errors import DegenerateGeometryError, TooFewPointsError
from engine.geometry.rotation import matrix_from_opk

try:  # OpenCV only as a cross-check (requirements.txt pins it; the engine never imports it)
    import cv2
except ImportError:  # pragma: no cover
    cv2 = None

CAM1 = Camera("a", 640, 480, 500.0, 322.3, 238.1, k1=-0.08, k2=0.01, p1=1e-4, p2=-2e-4, b1=0.3, b2=-0.2)
CAM2 = Camera("b", 640, 480, 510.0, 318.0, 242.0, k1=-0.05, k2=0.005, p1=-1e-4, p2=1e-4)
S = np.diag([1.0, -1.0, -1.0])

# (opk1 deg, X01, opk2 deg, X02): aerial-like with convergence/tilts, rotated κ, close range
CONFIGS = [
    ((2.0, -3.0, 1.5), (1000.0, 2000.0, 120.0), (-1.5, 4.0, -2.0), (1045.0, 2003.0, 121.5)),
    ((1.0, 2.0, 91.0), (1000.0, 2000.0, 120.0), (-2.0, -1.0, 88.0), (1004.0, 2040.0, 118.0)),
    ((-3.0, 5.0, -2.0), (1000.0, 2000.0, 120.0), (2.5, -4.0, 3.0), (1042.0, 1995.0, 124.0)),
]


def pair(k=0):
    o1, c1, o2, c2 = CONFIGS[k]
    return (matrix_from_opk(*np.radians(o1)), np.array(c1), matrix_from_opk(*np.radians(o2)), np.array(c2))


def points(R1, X01, R2, X02, n=300, seed=1, zrange=(0.0, 25.0)):
    """Random object points seen in both frames; measured (distorted) pixels."""
    rng = np.random.default_rng(seed)
    c = 0.5 * (X01 + X02)
    X = np.column_stack([rng.uniform(c[0] - 80, c[0] + 80, 4 * n), rng.uniform(c[1] - 80, c[1] + 80, 4 * n),
                         rng.uniform(*zrange, 4 * n)])
    uv1, uv2 = project_pixels(CAM1, R1, X01, X), project_pixels(CAM2, R2, X02, X)
    m = CAM1.in_frame(uv1) & CAM2.in_frame(uv2)
    assert m.sum() >= n
    return X[m][:n], uv1[m][:n], uv2[m][:n]


def rms(a):
    return float(np.sqrt(np.mean(np.asarray(a) ** 2)))


# ------------------------------------------------------------------ F from orientation
@pytest.mark.parametrize("k", range(len(CONFIGS)))
def test_fundamental_from_orientation_exact(k):
    R1, X01, R2, X02 = pair(k)
    X, uv1, uv2 = points(R1, X01, R2, X02)
    i1, i2 = CAM1.undistort_pixels(uv1), CAM2.undistort_pixels(uv2)
    F = fundamental_from_orientation(CAM1, R1, X01, CAM2, R2, X02)
    d2, d1 = epipolar_distances(F, i1, i2)
    assert np.abs(d2).max() < 1e-9 and np.abs(d1).max() < 1e-9
    assert np.abs(sampson_distances(F, i1, i2)).max() < 1e-9
    assert np.linalg.matrix_rank(F, tol=1e-10) == 2 and np.isclose(np.linalg.norm(F), 1.0)
    # the measured (distorted) pixels do not satisfy it: undistortion is required
    assert np.abs(epipolar_distances(F, uv1, uv2)[0]).max() > 0.5

    # essential matrix in both frames
    E = essential_from_orientation(R1, X01, R2, X02)
    n1, n2 = CAM1.pixel_to_normalized(uv1), CAM2.pixel_to_normalized(uv2)
    h = lambda a: np.column_stack([a, np.ones(len(a))])  # noqa: E731
    assert np.abs(np.einsum("ij,jk,ik->i", h(n2), E, h(n1))).max() < 1e-12
    assert np.allclose(np.linalg.svd(E, compute_uv=False), [1, 1, 0], atol=1e-12)
    Ep = essential_from_orientation(R1, X01, R2, X02, frame="photo")
    p1 = np.column_stack([CAM1.pixel_to_photo_corrected(uv1), np.full(len(uv1), -CAM1.f)])
    p2 = np.column_stack([CAM2.pixel_to_photo_corrected(uv2), np.full(len(uv2), -CAM2.f)])
    assert np.abs(np.einsum("ij,jk,ik->i", p2, Ep, p1)).max() / CAM1.f / CAM2.f < 1e-12

    # OpenCV cross-check of the frame conversion: recoverPose gives cam2_from_cam1 in the
    # y-down z-forward frame, which must be S R2ᵀ R1 S and t ∝ S R2ᵀ (X01 − X02)
    if cv2 is not None:
        _, Rcv, tcv, _ = cv2.recoverPose(E, n1.astype(np.float64), n2.astype(np.float64), np.eye(3))
        assert np.allclose(Rcv, S @ R2.T @ R1 @ S, atol=1e-9)
        t = S @ R2.T @ (X01 - X02)
        assert np.allclose(tcv.ravel(), t / np.linalg.norm(t), atol=1e-9)


def test_epipoles_and_lines():
    R1, X01, R2, X02 = pair(0)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=50)
    i1, i2 = CAM1.undistort_pixels(uv1), CAM2.undistort_pixels(uv2)
    F = fundamental_from_orientation(CAM1, R1, X01, CAM2, R2, X02)
    e1, e2 = epipoles(F)
    # the epipole is the image of the other projection centre (ideal pixels)
    c2_in_1 = CAM1.photo_to_pixel(project(X02[None], R1, X01, CAM1.f))[0]
    c1_in_2 = CAM2.photo_to_pixel(project(X01[None], R2, X02, CAM2.f))[0]
    assert np.allclose(e1[:2], c2_in_1, rtol=1e-9) and np.allclose(e2[:2], c1_in_2, rtol=1e-9)
    L2 = epipolar_lines(F, i1, which=1)
    L1 = epipolar_lines(F, i2, which=2)
    assert np.allclose(np.hypot(L2[:, 0], L2[:, 1]), 1) and np.allclose(np.hypot(L1[:, 0], L1[:, 1]), 1)
    assert np.abs(np.sum(L2[:, :2] * i2, axis=1) + L2[:, 2]).max() < 1e-9
    assert np.abs(L2 @ e2).max() < 1e-9 * np.abs(e2).max()  # every epipolar line passes the epipole
    if cv2 is not None:
        cv_l2 = cv2.computeCorrespondEpilines(i1.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
        sign = np.sign(np.sum(cv_l2[:, :2] * L2[:, :2], axis=1))[:, None]
        assert np.allclose(sign * cv_l2, L2, rtol=1e-9, atol=1e-9)  # same lines up to sign
    # normal case: epipoles at infinity along the rows
    rect = normal_case_rectification(CAM1, R1, X01, CAM2, R2, X02)
    e1n, e2n = epipoles(rect.fundamental())
    assert abs(e1n[2]) < 1e-12 and abs(abs(e1n[0]) - 1) < 1e-12


# -------------------------------------------------------------------- F from points
def test_fundamental_from_points_exact_vs_orientation_and_opencv():
    R1, X01, R2, X02 = pair(0)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=100)
    i1, i2 = CAM1.undistort_pixels(uv1), CAM2.undistort_pixels(uv2)
    F0 = fundamental_from_orientation(CAM1, R1, X01, CAM2, R2, X02)
    F, info = fundamental_from_points(i1, i2)
    assert info["rms"] < 1e-8 and info["inliers"].all()
    assert min(np.abs(F - F0).max(), np.abs(F + F0).max()) < 1e-9
    # fresh points: epipolar distances < 0.01 px (measured ~1e-12)
    _, f1, f2 = points(R1, X01, R2, X02, n=200, seed=9)
    f1, f2 = CAM1.undistort_pixels(f1), CAM2.undistort_pixels(f2)
    assert np.abs(epipolar_distances(F, f1, f2)[0]).max() < 0.01
    if cv2 is not None:
        Fcv, _ = cv2.findFundamentalMat(i1, i2, cv2.FM_8POINT)
        Fcv /= np.linalg.norm(Fcv)
        assert min(np.abs(F - Fcv).max(), np.abs(F + Fcv).max()) < 1e-6


def test_fundamental_from_points_noisy():
    R1, X01, R2, X02 = pair(0)
    sigma = 0.5
    rng = np.random.default_rng(11)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=150)
    i1, i2 = CAM1.undistort_pixels(uv1), CAM2.undistort_pixels(uv2)
    e_ref, e_lin, s_rms = [], [], []
    for _ in range(10):
        n1, n2 = i1 + rng.normal(0, sigma, i1.shape), i2 + rng.normal(0, sigma, i2.shape)
        F, info = fundamental_from_points(n1, n2)
        F_lin, _ = fundamental_from_points(n1, n2, refine=False)
        assert info["refined"]
        s_rms.append(info["rms"])
        e_ref.append(rms(epipolar_distances(F, i1, i2)[0]))  # true correspondences, estimated F
        e_lin.append(rms(epipolar_distances(F_lin, i1, i2)[0]))
        if cv2 is not None:  # our linear normalised 8-point = OpenCV's
            Fcv, _ = cv2.findFundamentalMat(n1, n2, cv2.FM_8POINT)
            assert abs(e_lin[-1] - rms(epipolar_distances(Fcv, i1, i2)[0])) < 1e-4
    # Sampson residuals of noisy points ~ N(0, σ²) (1 of 4 dims), redundancy N − 7: ≈ 0.48
    assert 0.85 * sigma < np.mean(s_rms) < 1.05 * sigma
    # the true correspondences stay far below the noise (measured 0.15 px refined, 0.16 linear)
    assert np.mean(e_ref) < 0.4 * sigma
    assert np.mean(e_ref) < 0.97 * np.mean(e_lin)


def test_fundamental_ransac():
    R1, X01, R2, X02 = pair(0)
    rng = np.random.default_rng(4)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=200)
    i1, i2 = CAM1.undistort_pixels(uv1), CAM2.undistort_pixels(uv2)
    n1, n2 = i1 + rng.normal(0, 0.3, i1.shape), i2 + rng.normal(0, 0.3, i2.shape)
    bad = np.zeros(len(i1), bool)
    bad[rng.choice(len(i1), 30, replace=False)] = True
    F0 = fundamental_from_orientation(CAM1, R1, X01, CAM2, R2, X02)
    n1[bad] += rng.uniform(-40, 40, (bad.sum(), 2))
    far = np.abs(epipolar_distances(F0, n1, n2)[0]) > 3.0  # outliers not along the epipolar line
    F, info = fundamental_from_points(n1, n2, robust=True, threshold=1.0)
    assert not info["inliers"][far].any()
    assert info["inliers"][~bad].mean() > 0.97
    assert rms(epipolar_distances(F, i1, i2)[0]) < 0.15
    # without RANSAC the outliers ruin it
    F_ls, _ = fundamental_from_points(n1, n2)
    assert rms(epipolar_distances(F_ls, i1, i2)[0]) > 1.0


def test_essential_from_points():
    R1, X01, R2, X02 = pair(1)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=60)
    E0 = essential_from_orientation(R1, X01, R2, X02)
    E, info = essential_from_points(uv1, uv2, CAM1, CAM2)  # measured pixels, camera removes distortion
    assert min(np.abs(E - E0).max(), np.abs(E + E0).max()) < 1e-9 and info["rms"] < 1e-8
    rng = np.random.default_rng(6)
    E, info = essential_from_points(uv1 + rng.normal(0, 0.5, uv1.shape), uv2 + rng.normal(0, 0.5, uv2.shape),
                                    CAM1, CAM2)
    assert np.allclose(np.linalg.svd(E, compute_uv=False), [1, 1, 0], atol=1e-12)
    assert 0.6 < info["rms"] / 0.5 < 1.3


def test_errors():
    R1, X01, R2, X02 = pair(0)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=40)
    with pytest.raises(TooFewPointsError):
        fundamental_from_points(uv1[:7], uv2[:7])
    with pytest.raises(ValueError):
        fundamental_from_points(uv1[:9], uv2[:10])
    # planar scene (exact): the 8-point null space is 3-dimensional
    Xp, p1, p2 = points(R1, X01, R2, X02, n=40, zrange=(10.0, 10.0))
    with pytest.raises(DegenerateGeometryError):
        fundamental_from_points(CAM1.undistort_pixels(p1), CAM2.undistort_pixels(p2))
    # pure rotation (no base)
    Rr = matrix_from_opk(0.02, -0.03, 0.05)
    q1 = CAM1.undistort_pixels(project_pixels(CAM1, R1, X01, X))
    q2 = CAM1.undistort_pixels(project_pixels(CAM1, Rr, X01, X))
    with pytest.raises(DegenerateGeometryError):
        fundamental_from_points(q1, q2)
    with pytest.raises(DegenerateGeometryError):
        essential_from_orientation(R1, X01, R2, X01)
    with pytest.raises(DegenerateGeometryError):
        fundamental_from_points(np.ones((10, 2)), uv2[:10])
    # forward motion: no normal case
    with pytest.raises(DegenerateGeometryError):
        normal_case_rectification(CAM1, R1, X01, CAM2, R1, X01 - 30.0 * R1[:, 2])


# ---------------------------------------------------------------------- normal case
@pytest.mark.parametrize("k", range(len(CONFIGS)))
def test_rectified_points_share_rows(k):
    R1, X01, R2, X02 = pair(k)
    X, uv1, uv2 = points(R1, X01, R2, X02)
    rect = normal_case_rectification(CAM1, R1, X01, CAM2, R2, X02)
    r1, r2 = rectify_points(rect, uv1, 1), rectify_points(rect, uv2, 2)
    dv = np.abs(r1[:, 1] - r2[:, 1])
    assert dv.max() < 0.05  # issue requirement; measured ~1e-12 px (undistortion Newton ≪ 1e-6)
    assert dv.max() < 1e-6
    # disparity = f B / depth along the common viewing axis, positive
    D = -((X - X01) @ rect.R)[:, 2]
    d = r1[:, 0] - r2[:, 0]
    assert np.all(d > 0) and np.allclose(rect.depth_from_disparity(d), D, rtol=1e-10)
    # common orientation: x along the base, right-handed, mean viewing direction
    assert np.allclose(rect.R.T @ rect.R, np.eye(3), atol=1e-14) and np.isclose(np.linalg.det(rect.R), 1)
    assert np.allclose(rect.R[:, 0], (X02 - X01) / np.linalg.norm(X02 - X01))
    assert rect.R[:, 2] @ (R1[:, 2] + R2[:, 2]) > 0
    # round trip rectified -> measured
    assert np.abs(unrectify_points(rect, r1, 1) - uv1).max() < 1e-6
    assert np.abs(unrectify_points(rect, r2, 2) - uv2).max() < 1e-6


def _texture(X, Y):
    """Band-limited test texture on the object plane Z = 0 (wavelengths 4-7 m ≈ 12-22 px)."""
    return (100 + 40 * np.sin(2 * np.pi * X / 7.3 + 0.4) * np.cos(2 * np.pi * Y / 5.9)
            + 30 * np.sin(2 * np.pi * (0.6 * X + 0.8 * Y) / 4.1)
            + 60 * np.exp(-((X - 1012) ** 2 + (Y - 2003) ** 2) / 8.0))


def _ray_to_plane(p_photo, R, X0):
    d = p_photo @ R.T
    return X0 + ((0.0 - X0[2]) / d[:, 2])[:, None] * d


def _render(cam, R, X0):
    """Photo of the textured plane: every (distorted) pixel centre samples the texture."""
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    xy = cam.pixel_to_photo_corrected(np.column_stack([uu.ravel() + 0.5, vv.ravel() + 0.5]))
    P = _ray_to_plane(np.column_stack([xy, np.full(len(xy), -cam.f)]), R, X0)
    return _texture(P[:, 0], P[:, 1]).reshape(cam.height, cam.width)


RC1 = Camera("r1", 320, 240, 300.0, 161.2, 118.7, k1=-0.06, k2=0.01, p1=1e-4, p2=-2e-4)
RC2 = Camera("r2", 320, 240, 305.0, 158.9, 121.3, k1=-0.04, k2=0.004, p1=-1e-4, p2=1e-4)


@pytest.fixture(scope="module")
def rendered():
    R1, R2 = matrix_from_opk(*np.radians([2.0, -3.0, 1.5])), matrix_from_opk(*np.radians([-1.5, 4.0, -2.0]))
    X01, X02 = np.array([1000.0, 2000.0, 100.0]), np.array([1030.0, 2002.0, 101.0])
    rect = normal_case_rectification(RC1, R1, X01, RC2, R2, X02)
    imgs = {1: _render(RC1, R1, X01), 2: _render(RC2, R2, X02)}
    return rect, imgs


def _expected(rect, which):
    """Ground truth of the rectified image: the virtual camera's pixel centres sample the texture."""
    X0 = rect.X01 if which == 1 else rect.X02
    vv, uu = np.mgrid[0:rect.height, 0:rect.width]
    p = np.column_stack([uu.ravel() + 0.5 - rect.cx, rect.cy - (vv.ravel() + 0.5), np.full(uu.size, -rect.f)])
    P = _ray_to_plane(p, rect.R, X0)
    return _texture(P[:, 0], P[:, 1]).reshape(rect.height, rect.width), P


def _inner(rect, which, margin=3.0):
    cam = rect.cam1 if which == 1 else rect.cam2
    vv, uu = np.mgrid[0:rect.height, 0:rect.width]
    s = unrectify_points(rect, np.column_stack([uu.ravel() + 0.5, vv.ravel() + 0.5]), which)
    s = s.reshape(rect.height, rect.width, 2)
    return (s[..., 0] > margin) & (s[..., 0] < cam.width - margin) & (s[..., 1] > margin) & (s[..., 1] < cam.height - margin)


def test_resampling_methods(rendered):
    rect, imgs = rendered
    for which in (1, 2):
        truth, _ = _expected(rect, which)
        inner = _inner(rect, which)
        err = {}
        for m in ("nearest", "bilinear", "bicubic", "cubic_convolution"):
            out = resample_normal_case(imgs[which], rect, which, method=m)
            assert out.shape == (rect.height, rect.width) and out.dtype == np.float64
            assert np.isfinite(out[inner]).all()
            err[m] = rms(out[inner] - truth[inner])
        # measured (texture std ≈ 29): nearest ≈ 4.1, bilinear ≈ 0.62, cubic conv. ≈ 0.026, bicubic ≈ 0.003
        assert err["nearest"] > 5 * err["bilinear"] > 5 * 5 * err["cubic_convolution"]
        assert err["bicubic"] < err["cubic_convolution"] and err["bicubic"] < 0.01
        assert err["nearest"] < 6.0 and err["bilinear"] < 1.0
    # outside the frame: fill value; colour images channel by channel
    rgb = np.stack([imgs[1], 2 * imgs[1], np.zeros_like(imgs[1])], axis=-1)
    out = resample_normal_case(rgb, rect, 1, "bilinear", out_shape=(rect.height + 20, rect.width), fill=-1.0)
    grey = resample_normal_case(imgs[1], rect, 1, "bilinear", out_shape=(rect.height + 20, rect.width), fill=-1.0)
    assert out.shape == (rect.height + 20, rect.width, 3)
    assert np.array_equal(out[..., 0], grey) and np.allclose(out[..., 1][grey != -1], 2 * grey[grey != -1])
    assert (grey[-5:] == -1).all()  # rows below the rectified frame see nothing


def test_rendered_pair_rows_align(rendered):
    """Homologous pixels of the resampled pair share a row: a vertical-offset scan finds δv ≈ 0."""
    rect, imgs = rendered
    o1 = resample_normal_case(imgs[1], rect, 1, "bicubic")
    o2 = resample_normal_case(imgs[2], rect, 2, "bicubic")
    _, P = _expected(rect, 1)
    q = (P - rect.X02) @ rect.R
    u2 = (rect.cx - rect.f * q[:, 0] / q[:, 2]).reshape(rect.height, rect.width)
    v2 = (rect.cy + rect.f * q[:, 1] / q[:, 2]).reshape(rect.height, rect.width)
    vv, uu = np.mgrid[0:rect.height, 0:rect.width] + 0.5
    assert np.abs(v2 - vv).max() < 1e-9  # geometry: same row
    sel = _inner(rect, 1, 4) & (u2 > 4) & (u2 < rect.width - 4) & (v2 > 4) & (v2 < rect.height - 4)
    ok2 = ndimage.binary_erosion(_inner(rect, 2, 4), iterations=3)  # keep the spline off the NaN border
    u2i = np.clip(u2.astype(int), 0, rect.width - 1)
    sel &= np.isfinite(o1) & ok2[np.clip(v2.astype(int), 0, rect.height - 1), u2i]
    o2f = np.nan_to_num(o2, nan=100.0)
    spline = ndimage.spline_filter(o2f, order=3, mode="nearest")
    a = o1[sel]
    deltas = np.linspace(-1.0, 1.0, 41)
    ssd = [np.mean((a - ndimage.map_coordinates(spline, [v2[sel] - 0.5 + dl, u2[sel] - 0.5], order=3,
                                                mode="nearest", prefilter=False)) ** 2) for dl in deltas]
    k = int(np.argmin(ssd))
    c = np.polyfit(deltas[k - 2:k + 3], ssd[k - 2:k + 3], 2)
    dv = -c[1] / (2 * c[0])
    assert abs(dv) < 0.05
    assert ssd[k] < 0.01 * ssd[np.searchsorted(deltas, 0.5)]  # a half-pixel row offset would be obvious


# ------------------------------------------------------------------- search interval
@pytest.mark.parametrize("k", [0, 1])
def test_search_interval_brute_force(k):
    R1, X01, R2, X02 = pair(k)
    X, uv1, uv2 = points(R1, X01, R2, X02, n=20)
    rect = normal_case_rectification(CAM1, R1, X01, CAM2, R2, X02)
    Z, dz = 12.0, 15.0
    si = search_interval(rect, uv1, Z - dz, Z + dz)
    assert np.allclose(si.X_min[:, 2], Z - dz) and np.allclose(si.X_max[:, 2], Z + dz)
    # the homologous point (true Z ∈ [0, 25] ⊂ [−3, 27]) lies on the segment
    F = fundamental_from_orientation(CAM1, R1, X01, CAM2, R2, X02)
    Zs = np.linspace(Z - dz, Z + dz, 1001)
    xy1 = CAM1.pixel_to_photo_corrected(uv1)
    r1 = rectify_points(rect, uv1, 1)
    for i in range(len(uv1)):
        P = backproject_to_plane(np.repeat(xy1[i:i + 1], len(Zs), 0), R1, X01, CAM1.f, Zs)
        s2 = project_pixels(CAM2, R2, X02, P)  # brute force: measured pixels along the ray
        assert np.allclose(s2[0], si.uv2_min[i], atol=1e-9) and np.allclose(s2[-1], si.uv2_max[i], atol=1e-9)
        chord = np.linalg.norm(s2[:, None] - s2[None, ::50], axis=2).max()
        assert abs(chord - si.length_px[i]) < 1e-6
        # in ideal pixels the brute-force samples lie on the epipolar line, between the end points
        ideal = CAM2.undistort_pixels(s2)
        assert np.abs(epipolar_distances(F, CAM1.undistort_pixels(uv1[i:i + 1]).repeat(len(Zs), 0), ideal)[0]).max() < 1e-8
        e0, e1 = CAM2.undistort_pixels(si.uv2_min[i:i + 1])[0], CAM2.undistort_pixels(si.uv2_max[i:i + 1])[0]
        t = (ideal - e0) @ (e1 - e0) / np.sum((e1 - e0) ** 2)
        assert t.min() > -1e-9 and t.max() < 1 + 1e-9
        # truth inside
        tt = (CAM2.undistort_pixels(uv2[i:i + 1])[0] - e0) @ (e1 - e0) / np.sum((e1 - e0) ** 2)
        assert 0 < tt < 1
        # normal case: disparity range of the brute-force samples
        dsp = r1[i, 0] - rectify_points(rect, s2, 2)[:, 0]
        assert abs(dsp.min() - si.disparity_min[i]) < 1e-6 and abs(dsp.max() - si.disparity_max[i]) < 1e-6
        dtrue = r1[i, 0] - rectify_points(rect, uv2[i:i + 1], 2)[0, 0]
        assert si.disparity_min[i] < dtrue < si.disparity_max[i]
    # a tuple orientation gives the same interval; ideal-pixel mode agrees with the distorted one
    si2 = search_interval((CAM1, R1, X01, CAM2, R2, X02), uv1, Z - dz, Z + dz)
    assert np.allclose(si2.uv2_min, si.uv2_min) and np.allclose(si2.disparity_max, si.disparity_max)
    si3 = search_interval(rect, CAM1.undistort_pixels(uv1), Z - dz, Z + dz, distorted=False)
    assert np.allclose(si3.uv2_max, CAM2.undistort_pixels(si.uv2_max), atol=1e-6)
    # length grows with Δz (seed: the search space s)
    assert np.all(search_interval(rect, uv1, Z - 1, Z + 1).length_px < si.length_px)
    with pytest.raises(DegenerateGeometryError):  # plane above the cameras
        search_interval(rect, uv1, 500.0, 600.0)
