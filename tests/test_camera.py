"""Interior orientation: pixel ↔ photo and Brown distortion forward/inverse."""
import numpy as np
import pytest

from engine.geometry.camera import Camera

CAM = Camera("c", 6000, 4000, f=4500.0, cx=3011.3, cy=1987.6, k1=-0.12, k2=0.09, k3=-0.02,
             p1=3e-4, p2=-2e-4, b1=0.8, b2=-0.3)


def grid(cam, n=61):
    u, v = np.meshgrid(np.linspace(0, cam.width, n), np.linspace(0, cam.height, n))
    return np.column_stack([u.ravel(), v.ravel()])


def test_pixel_photo_axes():
    c = Camera("c", 100, 80, 50.0, 50.0, 40.0)
    # top-left pixel centre (0.5, 0.5) is left of and above the principal point
    xy = c.pixel_to_photo([[0.5, 0.5]])[0]
    assert xy[0] == -49.5 and xy[1] == 39.5
    assert np.allclose(c.photo_to_pixel(xy[None])[0], [0.5, 0.5])


def test_distortion_inverse_accuracy_full_frame():
    """Inverse accurate to ≤ 1e-4 px everywhere, corners included (issue requirement)."""
    uv = grid(CAM)
    xy = CAM.pixel_to_photo_corrected(uv)
    back = CAM.photo_to_pixel_distorted(xy)
    err = np.linalg.norm(back - uv, axis=1)
    assert err.max() < 1e-6  # we reach 1e-6 px; the requirement is 1e-4 px


def test_distortion_forward_formula():
    c = Camera("c", 1000, 1000, 1000.0, 500.0, 500.0, k1=0.1, p1=0.01, p2=0.02)
    x, y = 0.2, -0.1
    r2 = x * x + y * y
    xd = x * (1 + 0.1 * r2) + 2 * 0.01 * x * y + 0.02 * (r2 + 2 * x * x)
    yd = y * (1 + 0.1 * r2) + 0.01 * (r2 + 2 * y * y) + 2 * 0.02 * x * y
    assert np.allclose(c.distort_normalized([[x, y]])[0], [xd, yd], atol=1e-15)


def test_matches_opencv_projectpoints():
    cv2 = pytest.importorskip("cv2")
    c = Camera("c", 6000, 4000, f=4500.0, cx=3011.3, cy=1987.6, k1=-0.12, k2=0.09, k3=-0.02, p1=3e-4, p2=-2e-4)
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.6, 0.6, 50), rng.uniform(-0.4, 0.4, 50), np.ones(50)])
    K = np.array([[c.f, 0, c.cx], [0, c.f, c.cy], [0, 0, 1.0]])
    dist = np.array([c.k1, c.k2, c.p1, c.p2, c.k3])
    uv_cv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, dist)
    uv = c.normalized_to_pixel(P[:, :2])
    assert np.abs(uv - uv_cv.reshape(-1, 2)).max() < 1e-6


def test_affinity_and_shear():
    c = Camera("c", 100, 100, 100.0, 50.0, 50.0, b1=2.0, b2=1.0)
    uv = c.normalized_to_pixel([[0.1, 0.2]])[0]
    assert np.allclose(uv, [50 + 102 * 0.1 + 1.0 * 0.2, 50 + 100 * 0.2])
    assert np.allclose(c.pixel_to_normalized(uv[None])[0], [0.1, 0.2])


def test_no_distortion_is_identity():
    c = Camera("c", 100, 100, 100.0, 50.0, 50.0)
    uv = grid(c, 5)
    assert np.allclose(c.undistort_pixels(uv), uv)
    assert not c.has_distortion and CAM.has_distortion


def test_params_roundtrip():
    c2 = CAM.with_params(CAM.params() * 1.0)
    assert c2 == CAM


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_undistortion_equals_per_point(seed):
    """One (N, 2) call of pixel_to_photo_corrected equals one call per point to 1e-10 px on
    cameras with strong distortion (k1..k3, p1, p2, affinity), and round-trips through the
    forward distortion to 1e-8 px (the initial values and check points undistort a whole image at
    once)."""
    rng = np.random.default_rng(seed)
    cam = Camera("s", 6000, 4000, f=rng.uniform(3500, 6000), cx=3000 + rng.normal(0, 20),
                 cy=2000 + rng.normal(0, 20), k1=rng.uniform(-0.2, 0.1), k2=rng.uniform(-0.05, 0.1),
                 k3=rng.uniform(-0.03, 0.03), p1=rng.uniform(-1e-3, 1e-3), p2=rng.uniform(-1e-3, 1e-3),
                 b1=rng.uniform(-1, 1), b2=rng.uniform(-1, 1))
    uv = np.column_stack([rng.uniform(0, cam.width, 400), rng.uniform(0, cam.height, 400)])
    batch = cam.pixel_to_photo_corrected(uv)
    single = np.array([cam.pixel_to_photo_corrected(q[None])[0] for q in uv])
    assert np.all(np.isfinite(batch))
    assert np.max(np.abs(batch - single)) < 1e-10
    assert np.max(np.abs(cam.photo_to_pixel_distorted(batch) - uv)) < 1e-8
