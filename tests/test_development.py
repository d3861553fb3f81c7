"""Developments of a cylinder (engine.ortho.development) from synthetic photos of a textured
cylinder rendered by exact ray–cylinder intersection (tests/_development_scene.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.errors import CollinearPointsError, DegenerateGeometryError, InputError, TooFewPointsError
from engine.geometry.camera import Camera
from engine.ortho.development import (
    cylinder_from_axis, development, development_gsd, fit_cylinder, mesh_hits, write_development,
)
from engine.ortho.orthophoto import OrthoView
from engine.synthetic.scenes import look_at

from _development_scene import BASE, HEIGHT, MARK, MARK_R, R_CYL, outside_photos, render, texture


@pytest.fixture(scope="module")
def views():
    return [OrthoView(img, cam, R, X0, iid) for iid, cam, R, X0, img in outside_photos()]


def _mark_cell(dev):
    """(row, col) centroid of the dark mark in the development."""
    g = dev.image[..., 0].astype(float)
    rr, cc = np.nonzero((g < 60) & dev.valid)
    return rr.mean(), cc.mean()


def test_development_size_and_mark(views, tmp_path):
    cyl = cylinder_from_axis(BASE, BASE + [0, 0, HEIGHT], R_CYL, angle_origin=BASE + [1.0, 0, 0])
    gsd = 0.005
    dev = development(views, cyl, gsd)
    H, W = dev.image.shape[:2]
    assert abs(W - 2 * np.pi * R_CYL / gsd) <= 1 and abs(H - HEIGHT / gsd) <= 1   # 629 × 200 cells
    assert dev.valid.mean() > 0.97
    r, c = _mark_cell(dev)
    exp_c = R_CYL * MARK[0] / gsd - 0.5           # s = r θ, cell centres at (c + ½)·gsd
    exp_r = (HEIGHT - MARK[1]) / gsd - 0.5        # rows from t_max downwards
    assert abs(c - exp_c) <= 2 and abs(r - exp_r) <= 2, (r, c, exp_r, exp_c)
    # the cell points are on the cylinder
    th, t, rho = cyl.coordinates(dev.points.reshape(-1, 3))
    np.testing.assert_allclose(rho, R_CYL, atol=1e-12)
    # texture everywhere: the development reproduces the pattern (mean abs error < 12 grey values)
    S, T = np.meshgrid(dev.grid.x_min + (np.arange(W) + 0.5) * gsd, dev.grid.y_max - (np.arange(H) + 0.5) * gsd)
    ref = texture(S / R_CYL, T)
    far = np.hypot(S - R_CYL * MARK[0], T - MARK[1]) > 2 * MARK_R
    err = np.abs(dev.image[..., 0].astype(float) - ref)[dev.valid & far]
    assert err.mean() < 12, err.mean()
    files = write_development(tmp_path / "dev.png", dev)
    assert sorted(p.rsplit("/", 1)[1] for p in files) == ["dev.pgw", "dev.png", "dev.sheet.json"]
    sheet = json.loads((tmp_path / "dev.sheet.json").read_text())
    assert sheet["width"] == W and sheet["cell_size_m"] == gsd and sheet["view"] == "outside"
    assert sheet["cylinder"]["radius"] == R_CYL
    # whole cells: the last column reaches just past the full turn
    assert 360.0 <= sheet["extent"]["theta_max_deg"] < 360.0 + np.degrees(gsd / R_CYL)
    wf = [float(x) for x in (tmp_path / "dev.pgw").read_text().split()]
    np.testing.assert_allclose(wf, [gsd, 0, 0, -gsd, 0.5 * gsd, HEIGHT - 0.5 * gsd], atol=1e-9)
    assert write_development(tmp_path / "dev.tif", dev, sheet=False)[0].endswith("dev.tif")
    with pytest.raises(InputError):
        write_development(tmp_path / "dev.bmp", dev)


def test_development_inside_is_mirrored():
    """Photos from within the cylinder (an apse), half a turn: s = −r θ, so the mark lands at
    the mirrored column (within 2 cells) and the outside views would not see it."""
    cam = Camera("w", 480, 400, f=300.0, cx=240.0, cy=200.0)
    inner = []
    for k in range(10):
        a = 2 * np.pi * k / 10
        X0 = BASE + np.array([0.05 * np.cos(a), 0.05 * np.sin(a), 0.5])
        R = look_at(X0, X0 + [np.cos(a), np.sin(a), 0.1])
        inner.append(OrthoView(render(cam, R, X0, inside=True), cam, R, X0, f"W{k}"))
    cyl = cylinder_from_axis(BASE, BASE + [0, 0, HEIGHT], R_CYL, angle_origin=BASE + [1.0, 0, 0])
    gsd = 0.005
    dev = development(inner, cyl, gsd, theta_range=(0.0, np.pi), view="inside")
    assert dev.grid.x_min == pytest.approx(-R_CYL * np.pi) and dev.grid.x_max >= 0
    r, c = _mark_cell(dev)
    assert abs(c - ((-R_CYL * MARK[0] - dev.grid.x_min) / gsd - 0.5)) <= 2
    assert abs(r - ((HEIGHT - MARK[1]) / gsd - 0.5)) <= 2


def test_development_on_a_mesh(views):
    """A 180-sided mesh of the same cylinder: the cells hit it within its sagitta (0.04 mm) and
    the mark lands within 2 cells; the gsd from a drawing scale: 1:20 at 100 dpi = 5.08 mm."""
    n = 180
    th = 2 * np.pi * np.arange(n) / n
    rings = [BASE + np.column_stack([R_CYL * np.cos(th), R_CYL * np.sin(th), np.full(n, z)]) for z in (0.0, 0.5, 1.0)]
    V = np.concatenate(rings)
    F = []
    for k in range(2):
        for i in range(n):
            a, b = k * n + i, k * n + (i + 1) % n
            F += [[a, b, b + n], [a, b + n, a + n]]
    F = np.array(F)
    cyl = cylinder_from_axis(BASE, BASE + [0, 0, HEIGHT], R_CYL, angle_origin=BASE + [1.0, 0, 0])
    gsd = development_gsd(scale=20, dpi=100)
    assert gsd == pytest.approx(0.00508)
    dev = development(views, cyl, gsd, mesh=(V, F))
    ok = np.isfinite(dev.points[..., 0])
    assert ok.mean() > 0.99
    _, _, rho = cyl.coordinates(dev.points[ok])
    sag = R_CYL * (1 - np.cos(np.pi / n))
    assert np.all(rho <= R_CYL + 1e-9) and np.all(rho >= R_CYL - sag - 1e-9)
    r, c = _mark_cell(dev)
    assert abs(c - (R_CYL * MARK[0] / gsd - 0.5)) <= 2 and abs(r - ((HEIGHT - MARK[1]) / gsd - 0.5)) <= 2
    # inside view of the mesh: the innermost hit is the same single wall
    P, nrm, okh = mesh_hits(cyl, V, F, np.array([0.3, 2.0]), np.array([0.2, 0.9]), view="inside")
    assert okh.all() and np.all(np.einsum("ij,ij->i", nrm, cyl.direction([0.3, 2.0])) > 0.99)


def test_fit_cylinder():
    """Noisy points (σ 1 mm) on a tilted cylinder r = 0.8 m: axis within 0.2°, radius and axis
    position within 2 mm."""
    rng = np.random.default_rng(11)
    axis = np.array([0.1, -0.2, 1.0])
    axis /= np.linalg.norm(axis)
    true = cylinder_from_axis(BASE, BASE + 3 * axis, 0.8)
    P = true.point(rng.uniform(0, 2 * np.pi, 400), rng.uniform(0, 3, 400), 0.8 + rng.normal(0, 0.001, 400))
    fit = fit_cylinder(P)
    assert np.degrees(np.arccos(abs(fit.axis @ axis))) < 0.2
    assert fit.radius == pytest.approx(0.8, abs=0.002)
    d = fit.base - BASE
    assert np.linalg.norm(d - axis * (d @ axis)) < 0.002
    assert fit.rms == pytest.approx(0.001, rel=0.2)
    assert fit.t_range[1] - fit.t_range[0] == pytest.approx(3.0, abs=0.05)
    # a half shell (an apse) with the hint of the vertical
    Q = true.point(rng.uniform(0, np.pi, 200), rng.uniform(0, 3, 200))
    assert fit_cylinder(Q, axis_hint=[0, 0, 1]).radius == pytest.approx(0.8, abs=1e-6)


def test_degenerate_inputs(views):
    with pytest.raises(TooFewPointsError):
        fit_cylinder(np.zeros((4, 3)))
    with pytest.raises(CollinearPointsError):
        fit_cylinder(np.outer(np.linspace(0, 1, 20), [1, 2, 3]))
    rng = np.random.default_rng(2)
    flat = np.column_stack([rng.uniform(0, 1, (50, 2)), np.zeros(50)])
    with pytest.raises(DegenerateGeometryError):
        fit_cylinder(flat)
    with pytest.raises(CollinearPointsError):
        cylinder_from_axis(BASE, BASE, 1.0)
    with pytest.raises(InputError):
        cylinder_from_axis(BASE, BASE + 1, -1.0)
    with pytest.raises(CollinearPointsError):
        cylinder_from_axis(BASE, BASE + [0, 0, 1], 1.0, angle_origin=BASE + [0, 0, 5])
    cyl = cylinder_from_axis(BASE, BASE + [0, 0, 1], 0.5)
    with pytest.raises(TooFewPointsError):
        development([], cyl, 0.01)
    with pytest.raises(InputError):
        development(views, cyl, 0.01, view="above")
    with pytest.raises(InputError):
        development(views, cyl, 0.01, theta_range=(1.0, 0.5))
    with pytest.raises(InputError):
        development_gsd()
