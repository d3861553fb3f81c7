"""engine.measurement.manual: a user's position on a photo → an observation (checks, new point
ids, replacement of an earlier measurement, circular-target centring with its σ floor)."""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import DegenerateGeometryError, InputError
from engine.geometry.camera import Camera
from engine.measurement.manual import MIN_SIGMA_PX, add_manual_measurement, next_point_id
from engine.project import Image, ObjectPoint, Observation, Project

W, H = 320, 240


def _project():
    cam = Camera("cam", W, H, 300.0, 160.5, 119.75)
    p = Project(cameras={"cam": cam}, images={"A": Image("A", "cam", "a.png"), "B": Image("B", "cam", "b.png")})
    p.points["P1"] = ObjectPoint("P1", np.array([1.0, 2.0, 3.0]), None, "control")
    p.observations.append(Observation("B", "P1", np.array([50.0, 60.0]), np.array([0.5, 0.5])))
    return p


def _disc(centre, radius, seed=2, bright=200.0, dark=30.0):
    """A grey (H, W) photo of a bright disc (area-sampled edge, 8 × 8 sub-pixels) with noise."""
    rng = np.random.default_rng(seed)
    n = 8
    s = (np.arange(n) + 0.5) / n
    v, u = np.mgrid[0:H, 0:W]
    cover = np.zeros((H, W))
    for dy in s:
        for dx in s:
            cover += (np.hypot(u + dx - centre[0], v + dy - centre[1]) <= radius)
    img = dark + (bright - dark) * cover / n ** 2
    return (img + rng.normal(0, 1.0, img.shape)).astype(np.float32)


def test_new_point_then_replaced():
    p = _project()
    assert next_point_id(p) == "P2" and next_point_id(p, "Q") == "Q1"
    m = add_manual_measurement(p, "A", (100.25, 80.5), sigma_px=0.3)
    assert (m.image, m.point, m.new_point, m.replaced) == ("A", "P2", True, False)
    np.testing.assert_array_equal(m.uv, [100.25, 80.5])
    np.testing.assert_array_equal(m.sigma, [0.3, 0.3])
    assert p.points["P2"].role == "tie" and p.points["P2"].XYZ is None
    again = add_manual_measurement(p, "A", np.array([101.0, 81.0]), point_id="P2")
    assert again.replaced and not again.new_point
    mine = [o for o in p.observations if (o.image, o.point) == ("A", "P2")]
    assert len(mine) == 1 and len(p.observations) == 2
    np.testing.assert_array_equal(mine[0].uv, [101.0, 81.0])
    np.testing.assert_array_equal(mine[0].sigma, [0.5, 0.5])  # the default σ
    known = add_manual_measurement(p, "A", (0.0, float(H)), point_id="P1")  # the photo's edge is inside
    assert not known.new_point and not known.replaced and p.points["P1"].role == "control"


@pytest.mark.parametrize("kw, field", [
    (dict(image_id="C", uv=(1, 1)), "image"),
    (dict(image_id="A", uv=(W + 0.5, 10)), "uv"),
    (dict(image_id="A", uv=(10, -0.01)), "uv"),
    (dict(image_id="A", uv=(np.nan, 10)), "uv"),
    (dict(image_id="A", uv=(10, 10), sigma_px=0.0), "sigma_px"),
    (dict(image_id="A", uv=(10, 10), sigma_px=float("inf")), "sigma_px"),
    (dict(image_id="A", uv=(10, 10), method="magic"), "method"),
    (dict(image_id="A", uv=(10, 10), method="circle"), "load"),
])
def test_refused_inputs_change_nothing(kw, field):
    p = _project()
    before = (list(p.points), [(o.image, o.point, tuple(o.uv)) for o in p.observations])
    with pytest.raises(InputError) as info:
        add_manual_measurement(p, **kw)
    assert info.value.field == field
    assert (list(p.points), [(o.image, o.point, tuple(o.uv)) for o in p.observations]) == before
    if kw["uv"] == (W + 0.5, 10):
        assert str(info.value) == "A: uv: (320.5, 10.0) is outside the 320x240 photo"


def test_circle_moves_to_the_target_centre_with_a_sigma_floor():
    p = _project()
    truth = np.array([123.4, 87.6])
    img = _disc(truth, 9.0)
    calls = []

    def load(iid):
        calls.append(iid)
        return img

    m = add_manual_measurement(p, "A", (125.0, 85.5), method="circle", load=load, radius_px_range=(4.0, 20.0))
    assert calls == ["A"]
    assert np.linalg.norm(m.uv - truth) < 0.05  # px, noise 1 grey level, contrast 170
    np.testing.assert_array_equal(m.given_uv, [125.0, 85.5])
    assert np.all(m.sigma >= MIN_SIGMA_PX) and np.all(m.sigma < 0.2)
    assert m.info["radius"] == pytest.approx(9.0, abs=0.1)
    stored = [o for o in p.observations if o.image == "A"][0]
    np.testing.assert_array_equal(stored.uv, m.uv)
    np.testing.assert_array_equal(stored.sigma, m.sigma)


def test_circle_without_a_target_is_a_geometry_error():
    p = _project()
    flat = np.full((H, W), 90.0, np.float32) + np.random.default_rng(4).normal(0, 1.0, (H, W)).astype(np.float32)
    with pytest.raises(DegenerateGeometryError):
        add_manual_measurement(p, "A", (100.0, 100.0), method="circle", load=lambda iid: flat)
    assert [o.image for o in p.observations] == ["B"]
