"""Tests of engine.orientation.interior: fiducial interior orientation (seed 76-100).

The real-data test reproduces the published 6-parameter affine solution of a scanned Wild
RC-30 photo pair (pyBundleBlock ``AffineLSQ/Result.txt``, copied to
``/work/shared/data/aerial_rc30_pair_chula``).  That solution is plain unweighted least squares
of ``measured = A · calibrated + t``, so the coefficients agree to ~1e-12 relative.

Residual sign convention of Result.txt: its "Solution v (pixel)" equals
``fitted − observed`` (= ``A x − L``), the same as ours (``v = transform(calibrated) − measured``).
Checked below: photo 62 fiducial F4 has the published residual (+0.3, −0.3); our
``fitted − observed`` rounds to exactly that, while ``observed − fitted`` would give (−0.3, +0.3).
"""
from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from engine.errors import CollinearPointsError, InputError, TooFewPointsError
from engine.orientation.interior import InteriorOrientation, fit_fiducials, fit_fiducials_csv, read_fiducials_csv

DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"
AFF = DATA / "aerial_rc30_pair_chula" / "AffineLSQ"

# Result.txt: x_meas = a xp + b yp + c ; y_meas = d xp + e yp + f   (measured y = −row)
PUBLISHED = {
    "62": dict(
        abcdef=(66.61293866337196, -0.00021141713263505418, 7560.9712308987155,
                0.0007862412608935117, 66.61124134150894, -7561.032576056914),
        v=[[-0.1, 0.1], [-0.2, 0.0], [-0.1, 0.1], [0.3, -0.3], [0.1, -0.0], [-0.0, 0.2],
           [0.1, -0.1], [-0.1, 0.0]],
        test_px=(1.422222281380939e04, 5.761294316370962e03),
        answer=(14222.2, 5761.3),
        k_px2mm=[[1.501209855064391e-02, 4.764683507608225e-08, -1.135056849975628e02],
                 [-1.771942851598050e-07, 1.501248107411242e-02, 1.135111982096943e02]],
    ),
    "63": dict(
        abcdef=(66.61525435210064, 0.0011011889169450784, 7560.971205616725,
                0.00164178183005382, 66.61541520819117, -7561.178858453192),
        v=[[-0.0, -0.0], [-0.4, -0.2], [0.1, -0.0], [0.5, -0.4], [-0.0, 0.1], [-0.0, 0.4],
           [0.2, 0.0], [-0.2, 0.1]],
        test_px=(1.422271687861018e04, 5.762068361368048e03),
        answer=(14222.7, 5762.1),
        k_px2mm=[[1.501157670466620e-02, -2.481494987517049e-07, -1.135039755176316e02],
                 [-3.699704309754069e-07, 1.501154045624631e-02, 1.135077396663599e02]],
    ),
}


def _need_data():
    if not DATA.exists() or not AFF.exists():
        pytest.skip(f"real data not available at {AFF}")


def _our_abcdef(io: InteriorOrientation) -> np.ndarray:
    a0, a1, a2, b0, b1, b2 = io.transform.params
    return np.array([a1, a2, a0, b1, b2, b0])


# ------------------------------------------------------------------ real data
@pytest.mark.data
@pytest.mark.parametrize("photo", ["62", "63"])
def test_rc30_published_affine(photo):
    _need_data()
    ref = PUBLISHED[photo]
    names, meas, cal = read_fiducials_csv(AFF / f"{photo}_affine.csv")
    assert names == [f"F{i}" for i in range(1, 9)]
    assert meas.shape == cal.shape == (8, 2)
    assert np.all(meas[:, 1] < 0)  # measured y is −row

    io = fit_fiducials(meas, cal, model="affine", ids=names)
    assert io.redundancy == 16 - 6
    assert np.allclose(_our_abcdef(io), ref["abcdef"], rtol=1e-9, atol=0)

    # residuals: same sign convention (fitted − observed), printed rounded to 0.1 px
    pub = np.array(ref["v"])
    assert np.all(np.abs(np.round(io.residuals_px, 1) - pub) <= 0.05 + 1e-9)
    assert np.allclose(io.residuals_px, io.transform.apply(cal) - meas)
    if photo == "62":  # F4: (+0.3, −0.3) published; the opposite sign convention would not match
        assert np.allclose(np.round(io.residuals_px[3], 1), [0.3, -0.3])
        assert not np.allclose(np.round(-io.residuals_px[3], 1), [0.3, -0.3])
    assert np.max(io.transform.residual_norm) < 0.7

    # published test point xp, yp = (100, 200) mm
    xy_meas = io.photo_mm_to_pixel([100.0, 200.0])
    assert np.allclose(xy_meas, ref["test_px"], rtol=1e-12, atol=1e-8)
    assert np.allclose(np.round(xy_meas, 1), ref["answer"])
    # Their "row = 5,761.3" is the value of the measured y, which is −row.  yp = 200 mm lies
    # beyond the fiducials (|yp| ≤ 113 mm, near row 33 at the top), so the point is above the
    # top edge: the true row index is −5761.3 (outside the scan).  The printed "row" is thus the
    # negated-row coordinate, not flipped back.
    row = -xy_meas[1]
    assert row < 0 and abs(row) == pytest.approx(ref["answer"][1], abs=0.05)
    assert np.allclose(io.pixel_to_photo_mm(xy_meas), [100.0, 200.0], atol=1e-9)

    # published inverse K_px2mm: xp = k00 xj + k01 yi + k02 ; yp = k10 xj + k11 yi + k12
    Hi = io.inverse.matrix()[:2]
    K = np.array(ref["k_px2mm"])
    assert np.allclose(Hi[:, :2], K[:, :2], rtol=1e-8, atol=1e-15)
    assert np.allclose(Hi[:, 2], K[:, 2], rtol=1e-11, atol=0)

    # scan resolution ≈ 15 µm (1/66.61 mm)
    assert io.pixel_size_mm == pytest.approx(0.015012, abs=2e-6)
    # (column, −row) has the handedness of photo (x right, y up): no reflection, tiny shear
    dd = io.transform.derived
    assert dd["sx"] == pytest.approx(ref["abcdef"][0], rel=1e-4) and dd["sy"] > 0
    assert abs(dd["shear"]) < 1e-4
    d = io.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["ids"][0] == "F1" and d["sigma0_px"] > 0


@pytest.mark.data
def test_rc30_other_models_and_csv_helper():
    _need_data()
    for model, u in (("similarity", 4), ("affine", 6), ("projective", 8)):
        io = fit_fiducials_csv(AFF / "62_affine.csv", model=model)
        assert io.redundancy == 16 - u
        assert io.rms_px[2] < 1.0
        assert io.sigma0 < 1.0
    # more parameters never increase vᵀv on the same data
    rss = [np.sum(fit_fiducials_csv(AFF / "62_affine.csv", model=m).residuals_px ** 2)
           for m in ("similarity", "affine", "projective")]
    assert rss[0] >= rss[1] >= rss[2]


# ------------------------------------------------------------ synthetic data
CAL = np.array([[113.0, 0.0], [-113.0, 0.0], [0.0, 113.0], [0.0, -113.0],
                [113.0, 113.0], [-113.0, -113.0], [-113.0, 113.0], [113.0, -113.0]])


def _scan(cal, pix=0.0125, rot=0.004, noise=0.0, seed=0, size=18400):
    """Pixel (u right, v down) positions of photo-mm points: y flips, scale 1/pix, rotation."""
    c, s = np.cos(rot), np.sin(rot)
    xr = c * cal[:, 0] - s * cal[:, 1]
    yr = s * cal[:, 0] + c * cal[:, 1]
    uv = np.c_[size / 2 + xr / pix, size / 2 - yr / pix]
    return uv + np.random.default_rng(seed).normal(0, noise, uv.shape)


@pytest.mark.parametrize("model", ["similarity", "affine", "projective"])
def test_synthetic_y_down_pixels(model):
    uv = _scan(CAL, noise=0.3, seed=1)
    io = fit_fiducials(uv, CAL, model=model, ids=[f"F{i}" for i in range(1, 9)])
    assert io.model == model
    # the y flip is absorbed by the transformation
    pts = np.array([[10.0, -20.0], [-100.0, 95.0]])
    expect = _scan(pts)
    assert np.allclose(io.photo_mm_to_pixel(pts), expect, atol=1.5)
    assert np.allclose(io.pixel_to_photo_mm(io.photo_mm_to_pixel(pts)), pts, atol=1e-9)
    assert io.scale_px_per_mm == pytest.approx(80.0, rel=1e-3)
    # mm residuals are the px residuals scaled by the pixel size (and y flipped)
    assert np.allclose(np.abs(io.residuals_mm), np.abs(io.residuals_px) * 0.0125, rtol=0.02, atol=1e-5)
    assert io.rms_mm[2] == pytest.approx(io.rms_px[2] * 0.0125, rel=0.02)
    assert io.sigma0_mm == pytest.approx(io.sigma0 * 0.0125, rel=0.01)
    if model == "affine":
        assert io.transform.derived["sy"] < 0  # reflection reported as negative sy
        assert abs(io.transform.derived["shear"]) < 1e-4
    rows = io.residual_table()
    assert rows[0]["id"] == "F1" and {"vx", "vy", "v", "vx_mm", "vy_mm", "v_mm"} <= set(rows[0])
    json.dumps(io.to_dict(), allow_nan=False)


def test_exact_minimum_fiducials():
    uv = _scan(CAL[:3])
    io = fit_fiducials(uv, CAL[:3], model="affine")
    assert io.redundancy == 0 and io.sigma0 is None and io.sigma0_mm is None
    assert np.max(np.abs(io.residuals_px)) < 1e-9
    d = io.to_dict()
    assert d["sigma0_px"] is None
    json.dumps(d, allow_nan=False)
    with pytest.raises(TooFewPointsError):
        fit_fiducials(uv[:2], CAL[:2], model="affine")
    with pytest.raises(CollinearPointsError):
        line = np.c_[np.linspace(-113.0, 113.0, 4), np.zeros(4)]
        fit_fiducials(_scan(line), line, model="affine")
    with pytest.raises(InputError):
        fit_fiducials(uv, CAL[:3], model="poly2")


def test_weights_exclude_fiducial():
    uv = _scan(CAL, noise=0.2, seed=3)
    uv[4] += [8.0, -6.0]  # a mis-measured fiducial
    io = fit_fiducials(uv, CAL, weights=[1, 1, 1, 1, 0, 1, 1, 1])
    assert io.redundancy == 14 - 6
    assert np.allclose(io.residuals_px[4], [-8.0, 6.0], atol=1.0)
    assert io.rms_px[2] < 0.5


# ------------------------------------------------------------------- CSV input
def test_read_csv_header_comments_whitespace(tmp_path):
    f = tmp_path / "fid.csv"
    f.write_text("# scanned fiducials\n"
                 "name, col, row, x_mm, y_mm\n"
                 "\n"
                 "F1,  15088.50, -7560.65, 113.003, 0.006\n"
                 "# comment in between\n"
                 "F2 ,34.73,-7560.74,-112.987,0.006,\n"
                 "\"F 3\", 7561.87, -32.49, 0.012, 113.023\n")
    names, meas, cal = read_fiducials_csv(f)
    assert names == ["F1", "F2", "F 3"]
    assert meas.dtype == np.float64 and meas.shape == (3, 2)
    assert np.allclose(meas[1], [34.73, -7560.74]) and np.allclose(cal[2], [0.012, 113.023])


def _err(tmp_path, text) -> InputError:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(InputError) as exc:
        read_fiducials_csv(f)
    return exc.value


def test_read_csv_errors(tmp_path):
    e = _err(tmp_path, "name,mx,my,cx,cy\nF1,1,2,3,4\nF2,1,abc,3,4\n")
    assert (e.line, e.field) == (3, "my") and "abc" in e.problem
    assert str(e).startswith(str(tmp_path / "bad.csv") + ":3: my:")

    e = _err(tmp_path, "F1,1,2,3,4\nF2,1,2,3\n")
    assert (e.line, e.field) == (2, "row") and "got 4" in e.problem

    e = _err(tmp_path, "F1,1,2,3,4\nF2,1,2,3,4\nF1,5,6,7,8\n")
    assert (e.line, e.field) == (3, "name") and "duplicate" in e.problem and "line 1" in e.problem

    e = _err(tmp_path, "F1,1,2,3,nan\n")
    assert (e.line, e.field) == (1, "calibrated_y")

    e = _err(tmp_path, "F1,1,x,3,4\n")  # no header: a partly numeric first row is an error
    assert (e.line, e.field) == (1, "measured_y")

    e = _err(tmp_path, "# only comments\n")
    assert e.field == "rows"

    with pytest.raises(InputError) as exc:
        read_fiducials_csv(tmp_path / "missing.csv")
    assert exc.value.field == "file"
