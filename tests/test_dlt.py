"""DLT: 11 parameters, decomposition (seed 621-671), coplanar control, calibration."""
import numpy as np
import pytest

from engine.geometry.collinearity import project
from engine.orientation.dlt import dlt, decompose_dlt, dlt_project, dlt_calibrate, check_not_coplanar
from engine.errors import CoplanarControlError, TooFewPointsError
from engine.geometry.rotation import matrix_from_opk

RNG = np.random.default_rng(11)


def field(n=20, flat=1.0):
    """A 3D target field ~4 × 3 × (2·flat) m in front of a camera 8 m away."""
    return np.column_stack([RNG.uniform(-2, 2, n), RNG.uniform(-1.5, 1.5, n), RNG.uniform(-1, 1, n) * flat]) + [1000.0, 2000.0, 50.0]


def camera(i=0):
    opk = [(0.1, -0.2, 0.3), (-0.15, 0.25, -1.2), (0.3, 0.05, 2.0)][i]
    X0 = np.array([[1001.0, 1999.0, 58.0], [997.0, 2002.0, 57.0], [1003.5, 2003.0, 56.0]][i])
    return matrix_from_opk(*opk), X0, np.array(opk)


def test_exact_recovery_and_decomposition():
    XYZ = field()
    R, X0, opk = camera()
    f, x0, y0 = 3500.0, 12.5, -8.25
    xy = project(XYZ, R, X0, f, x0, y0)
    r = dlt(xy, XYZ)
    d = r.decomposition
    assert np.abs(r.residuals).max() < 1e-7
    assert abs(d.f - f) < 1e-6 and abs(d.x0 - x0) < 1e-6 and abs(d.y0 - y0) < 1e-6
    assert abs(d.lam) < 1e-10 and abs(d.m - 1) < 1e-10
    assert np.abs(d.X0 - X0).max() < 1e-8
    assert np.abs(d.opk - opk).max() < 1e-10
    assert np.abs(dlt_project(r.L, XYZ) - xy).max() < 1e-7
    assert r.redundancy == 2 * len(XYZ) - 11


def test_decomposition_recovers_extra_parameters():
    """Affinity m and non-orthogonality λ of the extended model (seed 636-641)."""
    XYZ = field()
    R, X0, _ = camera(1)
    f, x0, y0, lam, m = 3000.0, 5.0, 3.0, 0.002, 1.004
    D = XYZ - X0
    i, j, k = R[:, 0], R[:, 1], R[:, 2]
    x = x0 - f * (D @ i) / (D @ k)
    y = y0 - lam * f * (D @ i) / (D @ k) - m * f * (D @ j) / (D @ k)
    d = dlt(np.column_stack([x, y]), XYZ).decomposition
    assert abs(d.lam - lam) < 1e-9 and abs(d.m - m) < 1e-9 and abs(d.f - f) < 1e-6


def test_noisy_recovery_and_sigma0():
    XYZ = field(60)
    R, X0, opk = camera(2)
    xy = project(XYZ, R, X0, 3200.0, 0.0, 0.0)
    r = dlt(xy + RNG.normal(0, 0.5, xy.shape), XYZ)
    assert 0.35 < r.sigma0 < 0.65  # σ0 estimates the 0.5 px noise (r = 109)
    assert abs(r.decomposition.f - 3200) < 10  # a few σ of the ~3 px std
    assert np.abs(r.decomposition.X0 - X0).max() < 0.02
    assert r.std is not None and np.all(r.std > 0)


def test_too_few_points():
    XYZ = field(5)
    R, X0, _ = camera()
    with pytest.raises(TooFewPointsError):
        dlt(project(XYZ, R, X0, 1000.0), XYZ)


def test_coplanar_control_raises_named_error():
    XYZ = field(20, flat=0.0)
    R, X0, _ = camera()
    xy = project(XYZ, R, X0, 3000.0)
    with pytest.raises(CoplanarControlError):
        dlt(xy, XYZ)
    # nearly coplanar (2 mm relief over 4 m) is also refused
    XYZ2 = field(20, flat=0.001)
    with pytest.raises(CoplanarControlError):
        dlt(project(XYZ2, R, X0, 3000.0), XYZ2)
    # a tilted plane is just as coplanar
    T = matrix_from_opk(0.5, 0.3, 0.1)
    XYZ3 = (XYZ - XYZ.mean(0)) @ T.T + XYZ.mean(0)
    with pytest.raises(CoplanarControlError):
        check_not_coplanar(XYZ3)


def test_dlt_calibration_from_several_images():
    XYZ = field(40)
    f, x0, y0 = 2800.0, 10.0, -6.0
    views = []
    for i in range(3):
        R, X0, _ = camera(i)
        xy = project(XYZ, R, X0, f, x0, y0)
        views.append((xy + RNG.normal(0, 0.2, xy.shape), XYZ))
    c = dlt_calibrate(views)
    assert abs(c.f - f) < 5 and abs(c.x0 - x0) < 5 and abs(c.y0 - y0) < 5
    assert c.f_std is not None and c.f_std < 5
    assert len(c.to_dict()["images"]) == 3
