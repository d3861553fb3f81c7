"""Ortho render frames (engine/ortho/frames.py) and the one grid rule (OrthoGrid.covering,
OrthoGrid.world_file) shared by the orthophotos and the add-on's renders — pure numpy.

The numbers are those of the Blender render tests (tests/test_addon_surface.py): a TOP render
of an 8 m square at 0.125 m, a FRONT render of a 0.2 × 0.1 m wall at 1:50 / 300 dpi, the same
wall through three points.
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import CollinearPointsError, DegenerateGeometryError, InputError
from engine.io.raster import world_file_numbers, world_file_text
from engine.ortho.frames import (MAX_RENDER_PIXELS, PlaneKind, ortho_camera, ortho_metadata, plane_frame,
                                 view_window)
from engine.ortho.orthophoto import GRID_SLACK_CELLS, OrthoGrid, gsd_from_scale

ORIGIN = np.array([468000.0, 5552000.0, 200.0])


@pytest.mark.parametrize("kind, e1, e2, n", [
    ("TOP", [1, 0, 0], [0, 1, 0], [0, 0, 1]),
    ("FRONT", [1, 0, 0], [0, 0, 1], [0, -1, 0]),
    ("BACK", [-1, 0, 0], [0, 0, 1], [0, 1, 0]),
    ("RIGHT", [0, 1, 0], [0, 0, 1], [1, 0, 0]),
    ("LEFT", [0, -1, 0], [0, 0, 1], [-1, 0, 0]),
])
def test_named_planes(kind, e1, e2, n):
    f = plane_frame(kind)
    o, a1, a2, nn = f.arrays()
    assert f.name == kind and o.tolist() == [0, 0, 0]
    assert a1.tolist() == e1 and a2.tolist() == e2 and nn.tolist() == n
    assert plane_frame(PlaneKind(kind)).name == kind


def test_three_points_and_face():
    A, B, C = ORIGIN, ORIGIN + [0.2, 0, 0], ORIGIN + [0, 0, 0.1]
    f = plane_frame("THREE_POINTS", points=[A, B, C])  # (B − A) × (C − A) = −Y, kept (horizontal normal)
    assert f.plane.normal == pytest.approx([0, -1, 0], abs=1e-12) and f.plane.origin.tolist() == A.tolist()
    assert f.plane.e1 == pytest.approx([1, 0, 0], abs=1e-12) and f.plane.e2 == pytest.approx([0, 0, 1], abs=1e-12)
    g = plane_frame("THREE_POINTS", points=[A, B, C], towards=ORIGIN + [0, 5, 1])  # the cameras are on +Y
    assert g.plane.normal == pytest.approx([0, 1, 0], abs=1e-12) and g.plane.e1 == pytest.approx([-1, 0, 0], abs=1e-12)
    # a floor given clockwise from above: the normal is flipped upwards without cameras
    floor = plane_frame("THREE_POINTS", points=[ORIGIN, ORIGIN + [0, 1, 0], ORIGIN + [1, 0, 0]])
    assert floor.plane.normal == pytest.approx([0, 0, 1], abs=1e-12) and floor.plane.e2 == pytest.approx([0, 1, 0])
    ceiling = plane_frame("FACE", normal=[0, 0, -2.0], centre=ORIGIN + [0, 0, 3])  # seen from below: −Y up
    assert ceiling.plane.e2 == pytest.approx([0, -1, 0]) and ceiling.plane.e1 == pytest.approx([1, 0, 0])
    tilted = plane_frame("FACE", normal=[0, -1, 1], centre=ORIGIN)
    assert tilted.plane.e2 == pytest.approx([0, 1 / np.sqrt(2), 1 / np.sqrt(2)])  # uphill
    X = ORIGIN + [[0.3, -0.4, 0.5]]
    assert tilted.to_world(tilted.to_plane(X)) == pytest.approx(X, abs=1e-9)


def test_plane_errors_are_named():
    with pytest.raises(InputError, match="exactly three") as e:
        plane_frame("THREE_POINTS", points=[ORIGIN])
    assert e.value.field == "points"
    with pytest.raises(InputError):
        plane_frame("THREE_POINTS")
    with pytest.raises(CollinearPointsError):
        plane_frame("THREE_POINTS", points=[ORIGIN, ORIGIN + 1, ORIGIN + 2])
    with pytest.raises(InputError) as e:
        plane_frame("DIAGONAL")
    assert e.value.field == "plane"
    with pytest.raises(InputError):
        plane_frame("FACE", centre=ORIGIN)
    with pytest.raises(DegenerateGeometryError):
        plane_frame("FACE", centre=ORIGIN, normal=[0, 0, 0])


def test_top_window_world_file_and_metadata():
    """8 m square at 0.125 m: 64 × 64 px, world file of the render test."""
    sq = ORIGIN + [[0, 0, 0], [8, 0, 0], [8, 8, 0], [0, 8, 0]]
    f = plane_frame("TOP")
    w = view_window(f, sq, 0.125)
    assert (w.a_ul, w.b_ul, w.width, w.height, w.c_min, w.c_max) == (468000.0, 5552008.0, 64, 64, 200.0, 200.0)
    assert w.grid.world_file() == [0.125, 0.0, 0.0, -0.125, 468000.0625, 5552007.9375]
    meta = ortho_metadata(f, w, ORIGIN)
    assert meta["world_file"] == [0.125, 0.0, 0.0, -0.125, 468000.0625, 5552007.9375]
    assert meta["upper_left_ab"] == [468000.0, 5552008.0] and meta["depth_range_c"] == [200.0, 200.0]
    assert meta["corners_world"] == [[468000.0, 5552008.0, 0.0], [468008.0, 5552008.0, 0.0],
                                     [468008.0, 5552000.0, 0.0], [468000.0, 5552000.0, 0.0]]
    assert meta["scene_origin"] == ORIGIN.tolist() and meta["plane"] == "TOP" and meta["gsd_m"] == 0.125
    assert (meta["width_px"], meta["height_px"]) == (64, 64)
    # the red square's centre (468002, 5552006) is the centre of pixels col 15.5, row 15.5
    wf = meta["world_file"]
    assert (wf[4] + 15.5 * wf[0], wf[5] + 15.5 * wf[3]) == (468002.0, 5552006.0)
    cam = ortho_camera(f, w)
    # centred above the square, 1 % of the image side (8 cm) above the highest point
    assert cam.location.tolist() == [468004.0, 5552004.0, 200.08] and cam.ortho_scale == 8.0
    assert (cam.clip_start, cam.clip_end) == (0.04, 0.16)
    assert cam.world_from_camera.tolist() == np.eye(3).tolist()


def test_front_window_from_scale_without_snap():
    gsd = gsd_from_scale(50, 300)
    assert gsd == 0.0254 / 300 * 50  # 4.233 mm
    wall = ORIGIN + [[0, 0, 0], [0.2, 0, 0], [0.2, 0, 0.1], [0, 0, 0.1]]
    f = plane_frame("FRONT")
    w = view_window(f, wall, gsd, snap=False)
    assert (w.width, w.height) == (48, 24)  # 0.2 m = 47.2 px, 0.1 m = 23.6 px
    assert w.grid.world_file() == pytest.approx([gsd, 0, 0, -gsd, ORIGIN[0] + gsd / 2, ORIGIN[2] + 0.1 - gsd / 2],
                                                abs=1e-9)
    assert (w.c_min, w.c_max) == (-ORIGIN[1], -ORIGIN[1])  # c = −Y
    cam = ortho_camera(f, w)
    assert cam.world_from_camera[:, 2].tolist() == [0, -1, 0]  # looks along +Y
    m = 0.01 * 48 * gsd
    assert cam.location == pytest.approx([ORIGIN[0] + 24 * gsd, ORIGIN[1] - m, ORIGIN[2] + 0.1 - 12 * gsd], abs=1e-9)
    # the three-point frame on the same wall, a box as view limits at 5 mm: 40 × 20 px
    A, B, C = ORIGIN, ORIGIN + [0.2, 0, 0], ORIGIN + [0, 0, 0.1]
    f3 = plane_frame("THREE_POINTS", points=[A, B, C])
    box = ORIGIN + np.array([[x, y, z] for x in (0, 0.2) for y in (-0.01, 0.01) for z in (0, 0.1)])
    w3 = view_window(f3, box, 0.005, snap=False)
    assert (w3.width, w3.height) == (40, 20)
    assert (w3.a_ul, w3.b_ul, w3.c_min, w3.c_max) == pytest.approx((0.0, 0.1, -0.01, 0.01), abs=1e-9)  # o = A


def test_snap_margin_and_limits():
    f = plane_frame("TOP")
    pts = [[10.013, 20.0, 1.0], [10.987, 20.011, 3.0]]
    w = view_window(f, pts, 0.01)  # corner outwards onto the 1 cm grid
    assert w.a_ul == pytest.approx(10.01, abs=1e-12) and w.b_ul == pytest.approx(20.02, abs=1e-12)
    assert (w.width, w.height) == (98, 2)
    wm = view_window(f, pts, 0.01, margin=0.1)
    assert wm.a_ul == pytest.approx(9.91, abs=1e-12) and (wm.width, wm.height) == (118, 22)
    assert (wm.c_min, wm.c_max) == pytest.approx((0.9, 3.1))
    assert view_window(f, [[5.0, 5.0, 5.0]], 0.01).grid.to_dict() == {"x_min": 5.0, "y_max": 5.0, "gsd": 0.01,
                                                                     "width": 1, "height": 1}
    assert view_window(f, [[np.nan, 0, 0], [1.0, 1.0, 1.0]], 0.5).width == 1  # non-finite rows ignored
    with pytest.raises(InputError, match="limit 20000") as e:
        view_window(f, [[0, 0, 0], [201.0, 1, 0]], 0.01)
    assert e.value.field == "gsd" and MAX_RENDER_PIXELS == 20000
    assert view_window(f, [[0, 0, 0], [200.0, 1, 0]], 0.01).width == 20000
    with pytest.raises(InputError) as e:
        view_window(f, np.zeros((0, 3)), 0.01)
    assert e.value.field == "limits"
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError):
            view_window(f, pts, bad)


def test_one_grid_rule():
    """OrthoGrid.covering: the far edge exactly on the snapped grid at survey coordinates gives
    no extra empty column (float64 rounding there is ~3e-7 cell, above the old 1e-9 slack)."""
    g = OrthoGrid.covering(5552020.345524068, 0.0, 5552045.45, 1.0, 0.01)
    assert g.x_min == pytest.approx(5552020.34, abs=1e-9) and g.width == 2511 and g.height == 100
    assert (5552045.45 - g.x_min) / 0.01 - 2511 > 1e-9 and GRID_SLACK_CELLS == 1e-6
    g = OrthoGrid.covering(0.3, 0.2, 1.7, 0.9, 0.25, snap=False)
    assert (g.x_min, g.y_max, g.width, g.height) == (0.3, 0.9, 6, 3)
    g = OrthoGrid.covering(0.3, 0.2, 1.7, 0.9, 0.25)
    assert (g.x_min, g.y_max, g.width, g.height) == (0.25, 1.0, 6, 4)
    assert g.world_file() == [0.25, 0.0, 0.0, -0.25, 0.375, 0.875] == world_file_numbers(0.25, 1.0, 0.25, 0.25)
    assert [float(v) for v in world_file_text(0.25, 1.0, 0.25, 0.25).split()] == g.world_file()
    with pytest.raises(DegenerateGeometryError):
        OrthoGrid.covering(1.0, 0.0, 0.0, 1.0, 0.1)
    with pytest.raises(DegenerateGeometryError):
        OrthoGrid.covering(0.0, 0.0, np.inf, 1.0, 0.1)
    with pytest.raises(InputError):
        OrthoGrid.covering(0.0, 0.0, 1.0, 1.0, 0.0)


def test_gsd_from_scale_errors():
    assert gsd_from_scale(100, 600) == pytest.approx(0.0254 / 6, rel=1e-15)
    for scale, dpi, field in ((0, 300, "scale"), (50, -1, "dpi"), (float("nan"), 300, "scale"), ("50", 300, "scale")):
        with pytest.raises(InputError) as e:
            gsd_from_scale(scale, dpi)
        assert e.value.field == field and isinstance(e.value, ValueError)


def test_metadata_pixel_to_world_round_trip():
    """Any pixel centre put back into 3D with the side-car's frame lies on the plane where the
    window says: X = o + a·e1 + b·e2, a = a_ul + (col + ½)·gsd, b = b_ul − (row + ½)·gsd."""
    f = plane_frame("FACE", normal=[0.3, -1.0, 0.4], centre=ORIGIN + [1.0, 2.0, 3.0])
    rng = np.random.default_rng(7)
    P = f.to_world(np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.1, 0.1, 50)]))
    w = view_window(f, P, 0.02)
    meta = ortho_metadata(f, w, ORIGIN)
    o, e1, e2 = (np.array(meta["frame"][k]) for k in ("o", "e1", "e2"))
    wf = meta["world_file"]
    col, row = 7, 11
    a, b = wf[4] + col * wf[0], wf[5] + row * wf[3]
    assert (a, b) == pytest.approx((w.a_ul + 7.5 * 0.02, w.b_ul - 11.5 * 0.02), abs=1e-12)
    X = o + a * e1 + b * e2
    assert f.to_plane(X)[0] == pytest.approx([a, b, 0.0], abs=1e-9)
    ul = np.array(meta["corners_world"][0])
    assert ul == pytest.approx(o + w.a_ul * e1 + w.b_ul * e2, abs=1e-9)
    # every framed point projects inside the window
    abc = f.to_plane(P)
    assert np.all(abc[:, 0] >= w.a_ul - 1e-9) and np.all(abc[:, 0] <= w.a_ul + w.width * 0.02 + 1e-9)
    assert np.all(abc[:, 1] <= w.b_ul + 1e-9) and np.all(abc[:, 1] >= w.b_ul - w.height * 0.02 - 1e-9)
