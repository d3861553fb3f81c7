"""Accuracy and rejection tests of engine.measurement.matching on synthetic images with known geometry.

Renderers (all analytic, so the true subpixel geometry is exact):

* texture: a sum of random 2D sinusoids; an affine warp ``q = A (p − p0) + t`` maps it to the
  search image exactly (each component's frequency becomes ``A⁻ᵀ ω``), and a Gaussian blur σ
  is exact too (each component is attenuated by ``exp(−σ²|ω|²/2)``), plus gain, offset, noise.
* disc: ``bg + amp · Φ((R − |p − c|)/σ)`` (the radial profile of an edge blurred by σ).
* checkerboard corner: ``0.5 + 0.5 · amp · erf(x'/(√2σ)) · erf(y'/(√2σ))`` in the (rotated,
  sheared) frame of the two edge lines through the corner — the exact Gaussian blur of an
  ideal corner, point-sampled at pixel centres.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf, ndtr

from engine.measurement.matching import (
    TargetNotFoundError, checkerboard_target_center, circular_target_center, cut_template,
    lsm, match_point, ncc, ncc_match, pyramid, sample_image,
)


# ----------------------------------------------------------------------------- renderers

def _grid(shape):
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64) + 0.5
    return u, v


class Texture:
    def __init__(self, rng, k=14, wmin=0.15, wmax=0.9):
        ang = rng.uniform(0, 2 * np.pi, k)
        mag = rng.uniform(wmin, wmax, k)
        self.w = np.column_stack([mag * np.cos(ang), mag * np.sin(ang)])
        self.a = rng.uniform(0.05, 0.15, k)
        self.phi = rng.uniform(0, 2 * np.pi, k)

    def render(self, shape, A=np.eye(2), p0=np.zeros(2), t=np.zeros(2), blur=0.0, gain=1.0,
               offset=0.0, noise=0.0, rng=None):
        """Search image of the warp q = A (p − p0) + t (identity: the reference image)."""
        u, v = _grid(shape)
        Ai = np.linalg.inv(A)
        w2 = self.w @ Ai  # rows: (A⁻ᵀ ω)ᵀ
        ph = self.phi + self.w @ p0 - w2 @ t
        att = np.exp(-0.5 * blur ** 2 * np.sum(w2 ** 2, axis=1))
        img = np.zeros(shape)
        for k in range(len(self.a)):
            img += self.a[k] * att[k] * np.sin(w2[k, 0] * u + w2[k, 1] * v + ph[k])
        img = offset + gain * (0.5 + img)
        if noise:
            img = img + rng.normal(0, noise, shape)
        return img


def disc(shape, c, R, sigma=0.8, bg=0.2, amp=0.6, noise=0.0, rng=None):
    u, v = _grid(shape)
    img = bg + amp * ndtr((R - np.hypot(u - c[0], v - c[1])) / sigma)
    if noise:
        img = img + rng.normal(0, noise, shape)
    return img


def corner(shape, c, theta=0.0, shear=0.0, sigma=1.0, amp=0.8, noise=0.0, rng=None):
    u, v = _grid(shape)
    du, dv = u - c[0], v - c[1]
    x1 = np.cos(theta) * du + np.sin(theta) * dv
    x2 = -np.sin(theta + shear) * du + np.cos(theta + shear) * dv
    s = np.sqrt(2) * sigma
    img = 0.5 + 0.5 * amp * erf(x1 / s) * erf(x2 / s)
    if noise:
        img = img + rng.normal(0, noise, shape)
    return img


def _rms(err):
    return float(np.sqrt(np.mean(np.sum(np.asarray(err) ** 2, axis=1))))


def _random_affine(rng):
    rot = np.radians(rng.uniform(-10, 10))
    s = rng.uniform(0.9, 1.1, 2)
    sh = rng.uniform(-0.05, 0.05)
    Rm = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    return Rm @ np.array([[s[0], sh], [0.0, s[1]]])


# ----------------------------------------------------------------------------- NCC

def test_ncc_surface_matches_direct_formula():
    rng = np.random.default_rng(1)
    win = rng.normal(size=(20, 24))
    tpl = rng.normal(size=(5, 7))
    s = ncc(tpl, win)
    assert s.shape == (16, 18)
    for i, j in [(0, 0), (3, 11), (15, 17)]:
        sub = win[i:i + 5, j:j + 7]
        ref = np.corrcoef(sub.ravel(), tpl.ravel())[0, 1]
        assert s[i, j] == pytest.approx(ref, abs=1e-10)
    # a window equal to gain · template + offset correlates with 1
    win[4:9, 6:13] = 3 * tpl + 7
    assert ncc(tpl, win)[4, 6] == pytest.approx(1.0, abs=1e-9)


def test_ncc_matches_opencv():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(2)
    win = rng.uniform(0, 255, (40, 50)).astype(np.float32)
    tpl = win[10:21, 20:31].copy()
    ours = ncc(tpl, win)
    theirs = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
    assert np.max(np.abs(ours - theirs)) < 1e-4


def test_ncc_match_subpixel_accuracy():
    rng = np.random.default_rng(3)
    err = []
    for _ in range(50):
        tex = Texture(rng)
        p0 = rng.uniform(30, 34, 2)
        t = p0 + rng.uniform(-4, 4, 2)
        ref = tex.render((64, 64), blur=0.8, noise=0.01, rng=rng)
        srch = tex.render((64, 64), p0=p0, t=t, blur=0.8, gain=1.2, offset=-0.1,
                          noise=0.01, rng=rng)
        m = ncc_match(srch, ref, t + rng.uniform(-2, 2, 2), 5, template_uv=p0, half_size=8)
        assert m.ok and m.subpixel, m.reason
        assert m.rho > 0.9
        err.append(m.uv - t)
    rms = _rms(err)
    print(f"NCC subpixel RMS error {rms:.4f} px, max {np.max(np.abs(err)):.4f}")
    assert rms <= 0.15


def test_ncc_match_rejections():
    flat = np.full((50, 50), 0.3)
    m = ncc_match(flat, flat, (25, 25), 5, template_uv=(25, 25), half_size=5)
    assert not m.ok and m.reason == "low texture"
    tex = Texture(np.random.default_rng(4)).render((50, 50))
    m = ncc_match(tex, tex, (25, 25), 5, template_uv=(2, 25), half_size=5)
    assert not m.ok and m.reason == "window left the image"
    m = ncc_match(tex, tex, (200, 25), 5, template_uv=(25, 25), half_size=5)
    assert not m.ok and m.reason == "window left the image"


# ----------------------------------------------------------------------------- LSM

def _lsm_cases(n, seed, model):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        tex = Texture(rng)
        A = _random_affine(rng) if model == "affine" else np.eye(2)
        p0 = rng.uniform(30, 34, 2)
        t = p0 + rng.uniform(-3, 3, 2)
        ref = tex.render((64, 64), blur=0.8, noise=0.01, rng=rng)
        srch = tex.render((64, 64), A=A, p0=p0, t=t, blur=0.8, gain=rng.uniform(0.7, 1.3),
                          offset=rng.uniform(-0.2, 0.2), noise=0.01, rng=rng)
        approx = t + rng.uniform(-1.0, 1.0, 2)
        yield ref, p0, srch, approx, t, A


@pytest.mark.parametrize("model", ["affine", "shift"])
def test_lsm_accuracy(model):
    err, std, rho = [], [], []
    affine_err = []
    for ref, p0, srch, approx, t, A in _lsm_cases(60, 10 if model == "affine" else 11, model):
        r = lsm(ref, p0, srch, approx, half_size=10, model=model)
        assert r.ok, r.reason
        assert r.converged and r.iterations < 30
        err.append(r.uv - t)
        std.append(r.std_uv)
        rho.append(r.rho)
        affine_err.append(np.max(np.abs(r.affine[:, :2] - A)))
    rms = _rms(err)
    print(f"LSM {model}: RMS {rms:.4f} px, max |err| {np.max(np.abs(err)):.4f}, "
          f"mean std {np.mean(std):.4f}, min rho {np.min(rho):.4f}, "
          f"max |A err| {np.max(affine_err):.4f}")
    assert rms <= 0.05
    assert np.min(rho) > 0.95
    if model == "affine":
        assert np.max(affine_err) < 0.02
    # the a-posteriori std is a realistic figure (same order as the actual errors)
    assert 0.3 < rms / (np.sqrt(2) * np.mean(std)) < 3.0


def test_lsm_noise_free_exact():
    rng = np.random.default_rng(12)
    tex = Texture(rng)
    A = _random_affine(rng)
    p0 = np.array([32.3, 31.7])
    t = np.array([33.91, 30.22])
    ref = tex.render((64, 64))
    srch = tex.render((64, 64), A=A, p0=p0, t=t, gain=1.1, offset=0.05)
    r = lsm(ref, p0, srch, t + [0.6, -0.7], half_size=10, tol=1e-5)
    assert r.ok, r.reason
    assert np.max(np.abs(r.uv - t)) < 2e-3
    assert np.allclose(r.radiometric, [-0.05 / 1.1, 1 / 1.1], atol=2e-3)


def test_lsm_bilinear_and_no_radiometry():
    rng = np.random.default_rng(13)
    tex = Texture(rng, wmax=0.6)
    p0 = np.array([32.0, 32.0])
    t = np.array([30.6, 33.3])
    ref = tex.render((64, 64), blur=0.8)
    srch = tex.render((64, 64), p0=p0, t=t, blur=0.8)
    r = lsm(ref, p0, srch, t + 0.5, model="shift", radiometric=False, order=1)
    assert r.ok, r.reason
    assert np.max(np.abs(r.uv - t)) < 0.05
    assert np.allclose(r.radiometric, [0, 1])


def test_lsm_rejections():
    rng = np.random.default_rng(14)
    flat = np.full((64, 64), 0.4)
    tex = Texture(rng).render((64, 64), blur=0.8)
    r = lsm(flat, (32, 32), tex, (32, 32))
    assert not r.ok and r.reason == "low texture"
    noisy_flat = flat + rng.normal(0, 1e-4, flat.shape)
    assert lsm(noisy_flat, (32, 32), tex, (32, 32)).reason == "low texture"
    # window of the reference outside the image
    r = lsm(tex, (4, 32), tex, (32, 32))
    assert not r.ok and r.reason == "window left the image"
    # search window runs off the image
    r = lsm(tex, (32, 32), tex, (8, 32))
    assert not r.ok and r.reason == "window left the image"
    # 1D texture (stripes): the shift along the stripes is undetermined
    u, v = _grid((64, 64))
    stripes = 0.5 + 0.3 * np.sin(0.7 * u)
    r = lsm(stripes, (32, 32), stripes, (32.3, 32))
    assert not r.ok and r.reason == "low texture"
    # unrelated images: no sensible match
    other = Texture(np.random.default_rng(99)).render((64, 64), blur=0.8)
    r = lsm(tex, (32, 32), other, (32, 32), max_iter=10)
    assert not r.ok and r.reason in ("did not converge", "moved too far", "low correlation",
                                     "shift std > threshold", "degenerate affine")
    # strong noise: precision threshold
    noisy = tex + rng.normal(0, 0.5, tex.shape)
    r = lsm(tex, (32, 32), noisy, (32, 32), max_shift_std=0.01, min_rho=0.0)
    assert not r.ok and r.reason in ("shift std > threshold", "did not converge")
    with pytest.raises(ValueError):
        lsm(tex, (32, 32), tex, (32, 32), model="projective")


# ----------------------------------------------------------------------------- pyramid

def test_pyramid_geometry():
    rng = np.random.default_rng(20)
    tex = Texture(rng, wmax=0.4)
    img = tex.render((128, 96))
    pyr = pyramid(img, 3)
    assert [p.shape for p in pyr] == [(128, 96), (64, 48), (32, 24), (16, 12)]
    # a point keeps its content at uv / 2**k (smooth texture: compare smoothed samples)
    uv = np.array([[40.3, 60.7], [50.0, 70.2]])
    shifted = tex.render((128, 96), t=np.array([1.6, -2.2]))
    p2 = pyramid(shifted, 2)[2]
    m = ncc_match(p2, pyr[2], (uv[0] + [1.6, -2.2]) / 4, 3, template_uv=uv[0] / 4, half_size=4)
    assert m.ok and np.allclose(m.uv * 4, uv[0] + [1.6, -2.2], atol=0.5)


def test_match_point_coarse_to_fine():
    rng = np.random.default_rng(21)
    err = []
    for _ in range(10):
        tex = Texture(rng, k=25, wmin=0.05, wmax=0.9)
        p0 = rng.uniform(60, 68, 2)
        t = p0 + rng.uniform(-14, 14, 2)
        A = _random_affine(rng)
        ref = tex.render((128, 128), blur=0.8, noise=0.01, rng=rng)
        srch = tex.render((128, 128), A=A, p0=p0, t=t, blur=0.8, gain=0.9, offset=0.1,
                          noise=0.01, rng=rng)
        r = match_point(ref, p0, srch, p0, search_radius_px=20, half_size=10)
        assert r.ok, r.reason
        assert np.hypot(*(r.ncc_uv - t)) < 1.5
        err.append(r.uv - t)
    rms = _rms(err)
    print(f"match_point RMS {rms:.4f} px")
    assert rms <= 0.05


# ----------------------------------------------------------------------------- targets

@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_circular_target_accuracy(polarity):
    rng = np.random.default_rng(30 if polarity == "bright" else 31)
    err, std = [], []
    for _ in range(50):
        R = rng.uniform(5, 12)
        c = rng.uniform(30, 34, 2)
        amp = 0.6 if polarity == "bright" else -0.6
        bg = 0.2 if polarity == "bright" else 0.8
        img = disc((64, 64), c, R, sigma=rng.uniform(0.6, 1.2), bg=bg, amp=amp, noise=0.02,
                   rng=rng)
        uv, s, info = circular_target_center(img, c + rng.uniform(-2, 2, 2), (4, 13))
        assert info["polarity"] == polarity
        assert abs(info["radius"] - R) < 0.3
        err.append(uv - c)
        std.append(s)
    rms = _rms(err)
    print(f"circular target ({polarity}) RMS {rms:.4f} px, max {np.max(np.abs(err)):.4f}, "
          f"mean std {np.mean(std):.4f}")
    assert rms <= 0.05


def test_circular_target_ellipse():
    # an elliptical image of a circle (tilted view): centre of the ellipse
    u, v = _grid((64, 64))
    c = np.array([31.37, 32.81])
    du, dv = u - c[0], v - c[1]
    ang = 0.4
    x1 = np.cos(ang) * du + np.sin(ang) * dv
    x2 = -np.sin(ang) * du + np.cos(ang) * dv
    rr = np.hypot(x1 / 9.0, x2 / 6.0)
    img = 0.1 + 0.7 * ndtr((1 - rr) * 7.0 / 0.8)
    uv, s, info = circular_target_center(img, c + [1.2, -0.8], (5, 10))
    assert np.hypot(*(uv - c)) < 0.02
    assert np.allclose(sorted(info["axes"]), [6.0, 9.0], atol=0.2)


def test_circular_target_rejections():
    flat = np.full((64, 64), 0.5) + np.random.default_rng(32).normal(0, 0.01, (64, 64))
    with pytest.raises(TargetNotFoundError, match="low contrast"):
        circular_target_center(flat, (32, 32), (5, 8))
    img = disc((64, 64), (6.0, 32.0), 5)
    with pytest.raises(TargetNotFoundError, match="window left the image"):
        circular_target_center(img, (6.0, 32.0), (5, 8))
    big = disc((64, 64), (32.2, 31.6), 10)
    with pytest.raises(TargetNotFoundError, match="radius out of range"):
        circular_target_center(big, (32.2, 31.6), (3, 5))


def test_checkerboard_accuracy():
    rng = np.random.default_rng(40)
    err = []
    for _ in range(50):
        c = rng.uniform(30, 34, 2)
        img = corner((64, 64), c, theta=rng.uniform(0, np.pi / 2), shear=rng.uniform(-0.3, 0.3),
                     sigma=rng.uniform(0.6, 1.5), noise=0.02, rng=rng)
        uv, s, info = checkerboard_target_center(img, c + rng.uniform(-1.5, 1.5, 2), half_size=6)
        err.append(uv - c)
    rms = _rms(err)
    print(f"checkerboard RMS {rms:.4f} px, max {np.max(np.abs(err)):.4f}")
    assert rms <= 0.05


def test_checkerboard_matches_opencv():
    cv2 = pytest.importorskip("cv2")
    c = np.array([31.27, 32.64])
    img = corner((64, 64), c, theta=0.3, sigma=1.0)
    uv, _, _ = checkerboard_target_center(img, c + [1, -1], half_size=6)
    pts = np.array([[[c[0] + 1 - 0.5, c[1] - 1 - 0.5]]], np.float32)  # OpenCV: centre = (0, 0)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    out = cv2.cornerSubPix((img * 255).astype(np.float32), pts, (6, 6), (-1, -1), crit)
    cv_uv = out[0, 0].astype(np.float64) + 0.5
    assert np.hypot(*(uv - c)) < 0.02
    assert np.hypot(*(cv_uv - uv)) < 0.1


def test_checkerboard_rejections():
    rng = np.random.default_rng(41)
    flat = np.full((64, 64), 0.5) + rng.normal(0, 1e-5, (64, 64))
    with pytest.raises(TargetNotFoundError, match="low texture"):
        checkerboard_target_center(flat, (32, 32))
    with pytest.raises(TargetNotFoundError, match="window left the image"):
        checkerboard_target_center(corner((64, 64), (5, 30)), (5, 30))
    blob = disc((64, 64), (32, 32), 6)
    with pytest.raises(TargetNotFoundError):
        checkerboard_target_center(blob, (32, 32))


def test_sample_image_convention():
    img = np.arange(12.0).reshape(3, 4)
    assert sample_image(img, np.array([0.5, 0.5])) == pytest.approx(0.0)
    assert sample_image(img, np.array([[2.5, 1.5]]), order=1)[0] == pytest.approx(6.0)
    assert sample_image(img, np.array([[2.0, 1.5]]), order=1)[0] == pytest.approx(5.5)
    tpl, d = cut_template(img, (2.7, 1.2), 1)
    assert tpl.shape == (3, 3) and tpl[1, 1] == 6.0 and np.allclose(d, [0.2, -0.3])
