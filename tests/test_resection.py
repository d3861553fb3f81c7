"""Space resection: synthetic truth and the RC-30 single-photo resections."""
import numpy as np
import pytest
import yaml

from engine.geometry.collinearity import project
from engine.errors import TooFewPointsError, DegenerateGeometryError
from engine.orientation.resection import resection, homography_exterior
from engine.geometry.rotation import matrix_from_opk

RNG = np.random.default_rng(3)


def scene(n=12, flat=1.0):
    XYZ = np.column_stack([RNG.uniform(-30, 30, n), RNG.uniform(-30, 30, n), RNG.uniform(0, 10, n) * flat]) + [468000.0, 5552000.0, 200.0]
    opk = np.array([0.05, -0.08, 2.5])
    X0 = np.array([468005.0, 5551990.0, 290.0])
    return XYZ, opk, X0


@pytest.mark.parametrize("flat", [1.0, 0.0])  # DLT start (3D control) and homography start (planar)
def test_recovers_truth_with_automatic_initial_values(flat):
    XYZ, opk, X0 = scene(15, flat)
    xy = project(XYZ, matrix_from_opk(*opk), X0, 4000.0)
    r = resection(xy + RNG.normal(0, 0.3, xy.shape), XYZ, 4000.0, sigma=0.3)
    # tolerance: 4 σ of the estimated precision
    assert np.all(np.abs(r.X0 - X0) < 4 * r.std[:3])
    assert np.all(np.abs(r.opk - opk) < 4 * r.std[3:])
    assert r.converged and r.redundancy == 2 * 15 - 6
    assert 0.6 < r.sigma0 < 1.5  # a posteriori σ0 ≈ 1 for correctly stated σ
    assert r.initial_method == ("dlt" if flat else "homography")


def test_exact_data_and_given_initial_three_points():
    XYZ, opk, X0 = scene(3)
    xy = project(XYZ, matrix_from_opk(*opk), X0, 4000.0)
    r = resection(xy, XYZ, 4000.0, initial=(X0 + [2, -1, 3], opk + 0.02))
    assert np.abs(r.X0 - X0).max() < 1e-6 and r.redundancy == 0 and r.sigma0 is None


def test_homography_initial_values_exact_for_planar_control():
    XYZ, opk, X0 = scene(8, flat=0.0)
    R = matrix_from_opk(*opk)
    xy = project(XYZ, R, X0, 4000.0)
    X0h, Rh = homography_exterior(xy, XYZ, 4000.0)
    assert np.abs(X0h - X0).max() < 1e-6 and np.abs(Rh - R).max() < 1e-9


def test_errors():
    XYZ, opk, X0 = scene(3)
    xy = project(XYZ, matrix_from_opk(*opk), X0, 4000.0)
    with pytest.raises(TooFewPointsError):
        resection(xy[:2], XYZ[:2], 4000.0, initial=(X0, opk))
    with pytest.raises(TooFewPointsError):
        resection(xy, XYZ, 4000.0)  # 3 points, no initial values
    # collinear control
    t = np.linspace(0, 1, 6)[:, None]
    L = XYZ[0] + t * (XYZ[1] - XYZ[0])
    with pytest.raises(DegenerateGeometryError):
        resection(project(L, matrix_from_opk(*opk), X0, 4000.0), L, 4000.0)


def _rc30(rc30, photo):
    y = yaml.safe_load(open(rc30 / f"SinglResect_{photo}.yml"))
    K = np.array(y["IOP"][f"Photo_{photo}"])  # affine fiducial IO, mm → (column, −row) px
    img = y["Image"][f"Photo_{photo}"]
    ids = list(img)
    px = np.array([img[i] for i in ids], float)
    mm = (np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(K).T)[:, :2]
    XYZ = np.array([y["GCP"][i] for i in ids], float)
    return ids, mm, XYZ, float(y["Project"]["FocLen"])


# Published bundle (README_source_with_published_results.md, 2 photos + 6 GCP + 6 tie points)
BUNDLE = {"62": ([3708.722, 2100.745, 2258.518], [2.195479, -0.432853, -2.216337]),
          "63": ([4908.050, 2089.880, 2257.371], [2.401798, -0.309380, -1.771856])}
# Exterior orientations listed in TwoPhotoInter_62_63.yml
TWOPHOTO = {"62": ([3709.1004, 2100.6322, 2258.6875], [2.1947, -0.4220, -2.2214]),
            "63": ([4907.812, 2088.579, 2257.266], [2.42343, -0.31138, -1.78346])}


@pytest.mark.parametrize("photo", ["62", "63"])
def test_rc30_single_photo_resection(rc30, photo):
    """Resection of each RC-30 photo from its 6 GCPs (f = 154.006 mm, affine fiducial IO).

    Tolerance, from the residuals: the image residuals are ~2-3 µm (σ0 = 2.1 / 3.2 µm, 0.15-0.2
    px of the 15 µm scan), which gives σX0,Y0 ≈ 0.10-0.16 m, σZ0 ≈ 0.05-0.07 m, σφ,ω ≈ 9-16″.
    The published bundle adds 6 tie points and the other photo, so it is a different but
    consistent estimate: we require agreement within 1.5 σ of our resection in every element.
    """
    ids, mm, XYZ, f = _rc30(rc30, photo)
    r = resection(mm, XYZ, f, ids=ids, unit="mm")
    sig0 = {"62": 0.0021, "63": 0.0032}[photo]
    assert abs(r.sigma0 - sig0) < 0.0002 and r.redundancy == 6
    assert np.abs(r.residuals).max() < 0.005  # mm: ≤ 5 µm like the published residuals
    X0b, opkb = BUNDLE[photo]
    dX = np.abs(r.X0 - X0b)
    dA = np.abs(np.degrees(r.opk) - opkb)
    assert np.all(dX < 1.5 * r.std[:3]), (dX, r.std[:3])
    assert np.all(dA < 1.5 * np.degrees(r.std[3:])), (dA * 3600, np.degrees(r.std[3:]) * 3600)
    # The EOs of TwoPhotoInter_62_63.yml are not this resection: they differ by up to 1.2 m
    # (photo 63, Y0 ≈ 7 σ) and reproduce the same 6 GCPs markedly worse.  Our resection
    # residual RMS must be below theirs, and the difference is bounded by 1.5 m / 0.025°.
    X0t, opkt = TWOPHOTO[photo]
    vt = project(XYZ, matrix_from_opk(*np.radians(opkt)), X0t, f) - mm
    assert r.rms < np.sqrt(np.mean(np.sum(vt ** 2, axis=1)))
    assert np.all(np.abs(r.X0 - X0t) < 1.5) and np.all(np.abs(np.degrees(r.opk) - opkt) < 0.025)
