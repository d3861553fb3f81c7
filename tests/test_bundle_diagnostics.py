"""Structured warnings of the bundle (engine.adjustment.bundle.diagnostics): correlations of the
calibration parameters above 0.95 and parameters whose σ exceeds their value."""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.adjustment.bundle import BundleOptions, BundleResult, bundle_adjust
from engine.adjustment.bundle.diagnostics import CORRELATION_WARNING
from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_with_depth
from engine.geometry.rotation import opk_from_matrix
from engine.io.jsonio import dumps
from engine.project import Image, ObjectPoint, Observation, Project
from engine.synthetic.blocks import close_range


def _narrow_ring(seed=0, n_img=8, n_pts=120, noise_px=0.3):
    """A ring of photos without roll, narrow angle (f 8000 px on 6000 × 4000), the object in
    the middle third of every photo: cx, cy cannot be told apart from p1, p2 and the attitudes."""
    rng = np.random.default_rng(seed)
    cam = Camera("narrow", 6000, 4000, f=8000.0, cx=3000.0, cy=2000.0)
    p = Project()
    p.cameras[cam.id] = cam
    pts = rng.uniform(-1, 1, (n_pts, 3)) * [0.6, 0.6, 0.3]
    for i in range(n_img):
        a = 2 * np.pi * i / n_img
        C = np.array([6.0 * np.cos(a), 6.0 * np.sin(a), 1.0])
        z = C / np.linalg.norm(C)
        x = np.cross([0, 0, 1.0], z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        iid = f"N{i:02d}"
        p.images[iid] = Image(iid, cam.id, "", C + rng.normal(0, 0.02, 3), np.array(opk_from_matrix(R)))
        xy, dz = project_with_depth(pts, R, C, cam.f)
        uv = cam.photo_to_pixel_distorted(xy)
        for j in np.where(dz < 0)[0]:
            p.observations.append(Observation(iid, f"P{j:03d}", uv[j] + rng.normal(0, noise_px, 2),
                                              np.array([noise_px] * 2)))
    for j, X in enumerate(pts):
        p.points[f"P{j:03d}"] = ObjectPoint(f"P{j:03d}", X + rng.normal(0, 0.005, 3), None, "tie")
    return p


def test_p1_p2_and_principal_point_correlation_warned():
    p = _narrow_ring()
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f", "cx", "cy", "p1", "p2"), datum="free"))
    corr = [w for w in r.parameter_warnings if w["kind"] == "correlation"]
    pairs = {tuple(sorted(n.split(": ")[1] for n in w["parameters"])): w for w in corr
             if all(n.startswith("camera narrow: ") for n in w["parameters"])}
    M = np.array(r.io_correlation["narrow"]["matrix"])
    names = r.io_correlation["narrow"]["params"]
    # (the engine's p2 acts along x: Δx = p2 (r² + 2x²), engine/geometry/camera.py)
    for a, b in (("cx", "p2"),):
        rho = M[names.index(a), names.index(b)]
        assert abs(rho) > CORRELATION_WARNING  # the block cannot separate them
        w = pairs[tuple(sorted((a, b)))]
        assert w["correlation"] == pytest.approx(rho, abs=1e-9)
        i = [n.split(": ")[1] for n in w["parameters"]]
        cam = r.cameras["narrow"]
        assert w["values"] == [pytest.approx(cam[k]) for k in i]
        assert w["sigmas"] == [pytest.approx(cam["std"][k]) for k in i]
    # every pair above the limit is reported, none below
    for x in range(len(names)):
        for y in range(x + 1, len(names)):
            key = tuple(sorted((names[x], names[y])))
            assert (key in pairs) == (abs(M[x, y]) > CORRELATION_WARNING)
    # the messages reach the plain warnings (panel, report), the structure the JSON
    assert any("cx" in t and "high correlation" in t for t in r.warnings)
    d = json.loads(dumps(r.to_dict()))
    assert d["parameter_warnings"] == json.loads(dumps(r.parameter_warnings))
    back = BundleResult.from_dict(d)
    assert [w["parameters"] for w in back.parameter_warnings] == [w["parameters"] for w in r.parameter_warnings]


def test_undetermined_parameter_and_clean_block():
    # true k1 = 0: its estimate is smaller than its σ
    p, _, _ = close_range(seed=1, n_img=12, n_pts=150, scale_bar=False)
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f", "k1"), datum="free"))
    und = [w for w in r.parameter_warnings if w["kind"] == "undetermined"]
    assert [w["parameters"] for w in und] == [["camera nikon: k1"]]
    w = und[0]
    assert abs(w["values"][0]) < w["sigmas"][0] and w["correlation"] is None
    assert w["sigmas"][0] == pytest.approx(r.cameras["nikon"]["std"]["k1"])
    assert w["message"] in r.warnings
    # a real k1: no warning at all on the convergent, rolled ring
    p, _, _ = close_range(seed=1, n_img=12, n_pts=150, scale_bar=False, camera_kw={"k1": -0.1})
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f", "cx", "cy", "k1"), datum="free"))
    assert r.parameter_warnings == []
    # nothing estimated: nothing to warn about
    p, _, _ = close_range(seed=1, n_img=12, n_pts=150)
    assert bundle_adjust(p, BundleOptions(datum="free")).parameter_warnings == []


def test_report_shows_the_warnings_table():
    from engine.report.html import html_report

    p = _narrow_ring()
    r = bundle_adjust(p, BundleOptions(self_calibrate=("f", "cx", "cy", "p1", "p2"), datum="free"))
    text = html_report(p, r, plots=False)
    assert "Warnings on the calibration parameters" in text
    assert "<td>camera narrow: cx, camera narrow: p2</td>" in text
    assert text.count("<td>undetermined</td>") == sum(w["kind"] == "undetermined" for w in r.parameter_warnings)
