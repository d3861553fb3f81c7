"""Sections of meshes by planes (engine.surface.section): known perimeters and lengths."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from engine.errors import DegenerateGeometryError, InputError
from engine.surface.section import (
    horizontal_plane, is_closed, polyline_length, section_2d, section_mesh, vertical_plane, view_plane,
)


def _ring_cylinder(r=1.5, z=(-1.0, 0.0, 1.0), n=48, centre=(10.0, 20.0, 0.0)):
    """An open cylinder (no caps) with vertex rings at the heights ``z``."""
    th = 2 * np.pi * np.arange(n) / n
    V = np.concatenate([np.column_stack([centre[0] + r * np.cos(th), centre[1] + r * np.sin(th),
                                         np.full(n, centre[2] + zz)]) for zz in z])
    F = []
    for k in range(len(z) - 1):
        for i in range(n):
            a, b = k * n + i, k * n + (i + 1) % n
            F += [[a, b, b + n], [a, b + n, a + n]]
    return V, np.array(F)


def test_cylinder_horizontal_cut_between_rings():
    """trimesh's 64-sided cylinder cut at mid-height: one closed loop, perimeter of the 64-gon
    (1e-12 relative), every point at the cut height and on the radius (1e-12 m)."""
    m = trimesh.creation.cylinder(radius=0.8, height=2.0, sections=64)
    lines = section_mesh(m.vertices, m.faces, [0, 0, 0.3], [0, 0, 1])
    assert len(lines) == 1 and is_closed(lines[0])
    P = lines[0]
    assert polyline_length(P) == pytest.approx(2 * 64 * 0.8 * np.sin(np.pi / 64), rel=1e-12)
    np.testing.assert_allclose(P[:, 2], 0.3, atol=1e-12)
    # each point lies on a side of the 64-gon: between the inscribed and circumscribed radius
    rad = np.hypot(P[:, 0], P[:, 1])
    assert np.all(rad <= 0.8 + 1e-12) and np.all(rad >= 0.8 * np.cos(np.pi / 64) - 1e-12)
    assert len(P) == 129  # 64 vertical edges and 64 side diagonals crossed (+ the repeated first point)


def test_cut_through_vertices_is_still_one_closed_loop():
    """The plane through a ring of vertices (the on-plane tie-break): the ring itself."""
    V, F = _ring_cylinder()
    lines = section_mesh(V, F, [0, 0, 0.0], [0, 0, 2.0])
    assert len(lines) == 1 and is_closed(lines[0])
    assert polyline_length(lines[0]) == pytest.approx(2 * 48 * 1.5 * np.sin(np.pi / 48), rel=1e-12)
    uv = section_2d(V, F, horizontal_plane(0.0))[0]
    area = 0.5 * np.sum(uv[:-1, 0] * uv[1:, 1] - uv[1:, 0] * uv[:-1, 1])
    assert area == pytest.approx(0.5 * 48 * 1.5 ** 2 * np.sin(2 * np.pi / 48), rel=1e-12)  # CCW: positive


def test_box_vertical_section_through_two_points():
    """A 4 × 2 × 3 m box, vertical plane through two points across it: a 2 × 3 rectangle."""
    m = trimesh.creation.box(extents=[4.0, 2.0, 3.0])
    m.apply_translation([100.0, 50.0, 10.0])
    pl = vertical_plane([100.5, 40.0, 10.0], [100.5, 60.0, 12.0])  # along +Y at X = 100.5
    lines = section_2d(m.vertices, m.faces, pl)
    assert len(lines) == 1 and is_closed(lines[0])
    uv = lines[0]
    assert polyline_length(uv) == pytest.approx(2 * (2.0 + 3.0), rel=1e-12)
    # u along the section from the first point (Y − 40), v = Z − 10 (1e-12 m)
    np.testing.assert_allclose([uv[:, 0].min(), uv[:, 0].max()], [9.0, 11.0], atol=1e-12)
    np.testing.assert_allclose([uv[:, 1].min(), uv[:, 1].max()], [-1.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(pl.normal, [1, 0, 0], atol=1e-15)  # e1 = +Y, e2 = +Z → viewer on +X
    np.testing.assert_allclose(pl.to_world(pl.to_plane([[100.5, 51, 11]])), [[100.5, 51, 11]], atol=1e-12)


def test_open_sheet_gives_an_open_polyline():
    """A tilted planar sheet 3 m × 2 m cut by a vertical plane across: one open segment chain
    whose length is the sheet's width along the cut (1e-12)."""
    x = np.linspace(0, 3, 13)
    y = np.linspace(0, 2, 9)
    X, Y = np.meshgrid(x, y)
    V = np.column_stack([X.ravel(), Y.ravel(), 0.5 * X.ravel()])
    F = []
    nx = len(x)
    for j in range(len(y) - 1):
        for i in range(nx - 1):
            a = j * nx + i
            F += [[a, a + 1, a + nx + 1], [a, a + nx + 1, a + nx]]
    lines = section_mesh(V, np.array(F), [1.1, 0, 0], [1, 0, 0])
    assert len(lines) == 1 and not is_closed(lines[0])
    assert polyline_length(lines[0]) == pytest.approx(2.0, rel=1e-12)
    assert section_mesh(V, np.array(F), [0, 0, 50.0], [0, 0, 1]) == []


def test_two_bodies_two_loops_longest_first():
    a = trimesh.creation.box(extents=[1, 1, 1])
    b = trimesh.creation.box(extents=[3, 3, 1])
    b.apply_translation([10, 0, 0])
    m = trimesh.util.concatenate([a, b])
    lines = section_mesh(m.vertices, m.faces, [0, 0, 0.1], [0, 0, 1])
    assert [round(polyline_length(q), 12) for q in lines] == [12.0, 4.0]
    assert all(is_closed(q) for q in lines)


def test_view_plane_frame_and_errors():
    pl = view_plane([1, 2, 3], [0, 1, 0])  # looking north: e1 = +X... viewer on −Y
    np.testing.assert_allclose(pl.normal, [0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(pl.e2, [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(np.cross(pl.e1, pl.e2), pl.normal, atol=1e-15)
    down = view_plane([0, 0, 0], [0, 0, -1])  # looking down: e2 = +Y, e1 = +X
    np.testing.assert_allclose([down.e1, down.e2], [[1, 0, 0], [0, 1, 0]], atol=1e-15)
    with pytest.raises(DegenerateGeometryError):
        view_plane([0, 0, 0], [0, 0, 0])
    with pytest.raises(DegenerateGeometryError):
        vertical_plane([1, 1, 0], [1, 1, 5])
    with pytest.raises(DegenerateGeometryError):
        section_mesh(np.zeros((3, 3)), [[0, 1, 2]], [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError):
        section_mesh(np.zeros((3, 3)), [[0, 1, 3]], [0, 0, 0], [0, 0, 1])
    with pytest.raises(InputError):
        section_mesh(np.zeros((3, 2)), [[0, 1, 2]], [0, 0, 0], [0, 0, 1])
