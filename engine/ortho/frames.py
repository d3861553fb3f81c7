"""Ortho render frames: named drawing planes, the pixel window on a plane, the world-file
numbers and the orthographic camera of a measurable render (the Blender add-on's
``pglab.render_ortho``; pure numpy, no bpy).

Plane frame
-----------
A right-handed frame ``(o, e1, e2, n)`` in **world** coordinates (float64): ``e1`` = image right,
``e2`` = image up, ``n = e1 × e2`` points towards the viewer (the camera looks along −n); it is an
:class:`engine.ortho.orthophoto.OrthoPlane`.  A world point X has plane coordinates
``a = (X − o)·e1, b = (X − o)·e2, c = (X − o)·n``.  The world file (ESRI six lines
``gsd, 0, 0, −gsd, a, b`` of the centre of the upper-left pixel) holds **(a, b)**:

=============  ===========  ===========  ====  ==============================================
plane          e1 (right)   e2 (up)      n     o (so that a, b are …)
=============  ===========  ===========  ====  ==============================================
TOP            +X           +Y           +Z    0 → a = X, b = Y (world, a normal north-up map)
FRONT          +X           +Z           −Y    0 → a = X, b = Z (seen from −Y)
BACK           −X           +Z           +Y    0 → a = −X, b = Z (seen from +Y)
RIGHT          +Y           +Z           +X    0 → a = Y, b = Z (seen from +X)
LEFT           −Y           +Z           −X    0 → a = −Y, b = Z (seen from −X)
THREE_POINTS   see below                       the first point
FACE           see below                       the centre of the face
=============  ===========  ===========  ====  ==============================================

THREE_POINTS (p1, p2, p3): n ∥ (p2 − p1) × (p3 − p1), flipped to face ``towards`` (e.g. the mean
camera centre) when given, else upwards (kept when horizontal); FACE: n is the face normal.  Both
are built by :meth:`OrthoPlane.from_points` / :meth:`OrthoPlane.from_normal`: ``e2`` is world +Z
projected into the plane (drawing up = world up), for a horizontal plane world +Y (north up; −Y
for a ceiling seen from below); ``e1 = e2 × n``.

Window
------
:func:`view_window` frames world points on a plane: the grid (:meth:`OrthoGrid.covering`, the
one window rule of every engine orthophoto) covering their (a, b) range plus ``margin``, with
``snap`` the upper-left corner on a multiple of the gsd, and the depth range ``c`` of the points
along n (for the camera's clipping).  Pixel ``(col, row)`` (col right, row down, pixel corners at
integers) is the world point ``X = o + a·e1 + b·e2`` with ``a = a_ul + (col + ½)·gsd``,
``b = b_ul − (row + ½)·gsd``.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ..errors import InputError
from ..geometry.delegate import delegated
from .orthophoto import OrthoGrid, OrthoPlane

__all__ = ["PlaneKind", "NAMED_PLANE_AXES", "MAX_RENDER_PIXELS", "PlaneFrame", "plane_frame", "RenderWindow",
           "view_window", "OrthoCamera", "ortho_camera", "ortho_metadata"]


class PlaneKind(StrEnum):
    """The drawing planes of an ortho render (module docstring table)."""

    TOP = "TOP"                    #: horizontal, seen from above: a = X, b = Y
    FRONT = "FRONT"                #: vertical XZ plane seen from −Y: a = X, b = Z
    BACK = "BACK"                  #: vertical XZ plane seen from +Y: a = −X, b = Z
    RIGHT = "RIGHT"                #: vertical YZ plane seen from +X: a = Y, b = Z
    LEFT = "LEFT"                  #: vertical YZ plane seen from −X: a = −Y, b = Z
    THREE_POINTS = "THREE_POINTS"  #: the plane through three points
    FACE = "FACE"                  #: the plane of a face (centre, normal)


#: (e1, e2) of the named axis-aligned planes (o = world origin)
NAMED_PLANE_AXES = {
    PlaneKind.TOP: ((1, 0, 0), (0, 1, 0)),
    PlaneKind.FRONT: ((1, 0, 0), (0, 0, 1)),
    PlaneKind.BACK: ((-1, 0, 0), (0, 0, 1)),
    PlaneKind.RIGHT: ((0, 1, 0), (0, 0, 1)),
    PlaneKind.LEFT: ((0, -1, 0), (0, 0, 1)),
}

#: largest width or height of a render [px]
MAX_RENDER_PIXELS = 20000


@dataclass
class PlaneFrame:
    """A named drawing plane: ``plane`` in world coordinates (module docstring)."""

    name: str
    plane: OrthoPlane

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(o, e1, e2, n)``, each (3,) world."""
        p = self.plane
        return p.origin, p.e1, p.e2, p.normal

    def to_plane(self, X) -> np.ndarray:
        """World ``(N, 3)`` → plane coordinates ``(N, 3)`` = (a, b, c)."""
        return self.plane.to_map(X)

    def to_world(self, abc) -> np.ndarray:
        """Plane coordinates ``(N, 3)`` → world ``(N, 3)``."""
        return self.plane.to_world(abc)


def plane_frame(kind, points=None, normal=None, centre=None, towards=None) -> PlaneFrame:
    """The plane frame of ``kind`` (:class:`PlaneKind` or its name).

    Parameters
    ----------
    kind : PlaneKind or str
    points : (3, 3), optional
        World points p1, p2, p3 for THREE_POINTS (p1 = frame origin).
    normal, centre : (3,), optional
        Face normal (any length, towards the viewer) and centre (world) for FACE.
    towards : (3,), optional
        A world point on the viewer's side (mean camera centre) for THREE_POINTS.

    Raises
    ------
    InputError
        Unknown kind, not three points, FACE without normal/centre.
    DegenerateGeometryError
        Collinear points (:class:`engine.errors.CollinearPointsError`), zero normal.
    """
    try:
        kind = PlaneKind(str(kind))
    except ValueError:
        raise InputError("<ortho plane>", None, "plane", f"unknown plane {kind!r} "
                         f"(expected one of {', '.join(PlaneKind)})") from None
    if kind in NAMED_PLANE_AXES:
        e1, e2 = NAMED_PLANE_AXES[kind]
        return PlaneFrame(str(kind), OrthoPlane(origin=np.zeros(3), e1=e1, e2=e2))
    if kind == PlaneKind.THREE_POINTS:
        P = np.asarray(points if points is not None else np.zeros((0, 3)), float).reshape(-1, 3)
        if len(P) != 3:
            raise InputError("<ortho plane>", None, "points",
                             f"select exactly three points (objects) for the plane, got {len(P)}")
        if not np.all(np.isfinite(P)):
            raise InputError("<ortho plane>", None, "points", "the plane points are not finite")
        if towards is None:  # no viewer given: the upper side of the plane
            n = np.cross(P[1] - P[0], P[2] - P[0])
            towards = P[0] + (n if n[2] >= 0 else -n)
        return PlaneFrame(str(kind), OrthoPlane.from_points(P[0], P[1], P[2], toward=towards))
    if normal is None or centre is None:
        raise InputError("<ortho plane>", None, "normal" if normal is None else "centre",
                         "the FACE plane needs the face's centre and normal")
    return PlaneFrame(str(kind), OrthoPlane.from_normal(centre, normal))


@dataclass
class RenderWindow:
    """The pixel window of a render on a plane: ``grid`` (plane coordinates a, b; upper-left
    corner ``(a_ul, b_ul)`` = ``(grid.x_min, grid.y_max)``) and the depth range ``c_min, c_max``
    of the framed points along the normal."""

    grid: OrthoGrid
    c_min: float
    c_max: float

    a_ul = delegated("grid", "x_min", "Plane coordinate a of the upper-left corner (float).")
    b_ul = delegated("grid", "y_max", "Plane coordinate b of the upper-left corner (float).")
    width = delegated("grid", "width", "Width in pixels (int).")
    height = delegated("grid", "height", "Height in pixels (int).")
    gsd = delegated("grid", "gsd", "Pixel size in object units (float).")


def view_window(frame: PlaneFrame, world_points, gsd: float, margin: float = 0.0, snap: bool = True,
                max_pixels: int = MAX_RENDER_PIXELS) -> RenderWindow:
    """The window on ``frame`` covering ``world_points (N, 3)`` (non-finite rows ignored).

    Parameters
    ----------
    frame : PlaneFrame
    world_points : (N, 3)
        World coordinates to frame (mesh vertices, box corners) [m].
    gsd : float
        Pixel size on the plane [m].
    margin : float
        Added on every side of the (a, b, c) range [m].
    snap : bool
        Upper-left corner on a multiple of ``gsd`` (:meth:`OrthoGrid.covering`).
    max_pixels : int
        Largest width / height [px].

    Raises
    ------
    InputError
        ``gsd`` not positive, no finite point, a window larger than ``max_pixels``.
    """
    if not gsd > 0:
        raise InputError("<ortho render>", None, "gsd", f"the ground sampling distance must be positive, got {gsd}")
    abc = frame.to_plane(world_points)
    abc = abc[np.all(np.isfinite(abc), axis=1)]
    if len(abc) == 0:
        raise InputError("<ortho render>", None, "limits", "nothing to render: the view limits are empty")
    a0, b0, c0 = abc.min(axis=0) - margin
    a1, b1, c1 = abc.max(axis=0) + margin
    grid = OrthoGrid.covering(float(a0), float(b0), float(a1), float(b1), float(gsd), snap=snap)
    if grid.width > max_pixels or grid.height > max_pixels:
        raise InputError("<ortho render>", None, "gsd",
                         f"the ortho would be {grid.width} × {grid.height} px (limit {max_pixels}): "
                         "increase the gsd / scale or reduce the view limits")
    return RenderWindow(grid, float(c0), float(c1))


@dataclass
class OrthoCamera:
    """An orthographic camera framing a :class:`RenderWindow` (world coordinates).

    ``location`` (3,) [m] above the nearest framed point along n; ``world_from_camera`` (3, 3)
    with columns e1, e2, n (the camera looks along −n, image right = e1, up = e2);
    ``ortho_scale`` the width of the larger image side [m]; ``clip_start``, ``clip_end`` [m]
    along the view direction, enclosing the depth range with a margin.
    """

    location: np.ndarray
    world_from_camera: np.ndarray
    ortho_scale: float
    clip_start: float
    clip_end: float


def ortho_camera(frame: PlaneFrame, window: RenderWindow) -> OrthoCamera:
    """The camera of ``window``: centred on it, ``m`` in front of the nearest point, with
    ``m = max(1 % of the depth range, 1 % of the larger image side, 1 mm)``."""
    o, e1, e2, n = frame.arrays()
    W, H, gsd = window.width, window.height, window.gsd
    depth = window.c_max - window.c_min
    m = max(0.01 * depth, 0.01 * max(W, H) * gsd, 1e-3)
    a_c = window.a_ul + 0.5 * W * gsd
    b_c = window.b_ul - 0.5 * H * gsd
    loc = o + a_c * e1 + b_c * e2 + (window.c_max + m) * n
    return OrthoCamera(location=loc, world_from_camera=np.column_stack([e1, e2, n]),
                       ortho_scale=float(max(W, H) * gsd), clip_start=float(0.5 * m),
                       clip_end=float(depth + 2.0 * m))


def ortho_metadata(frame: PlaneFrame, window: RenderWindow, scene_origin=(0.0, 0.0, 0.0)) -> dict:
    """The JSON side-car of a render: frame, window, world-file numbers, corners in 3D.

    ``scene_origin`` (3,) is recorded for the Blender scene (Blender = world − scene_origin).
    """
    a, b = window.a_ul, window.b_ul
    W, H, gsd = window.width, window.height, window.gsd
    corners = frame.to_world([[a, b, 0], [a + W * gsd, b, 0], [a + W * gsd, b - H * gsd, 0],
                              [a, b - H * gsd, 0]])
    p = frame.plane
    return {
        "plane": frame.name,
        "frame": {"o": p.origin.tolist(), "e1": p.e1.tolist(), "e2": p.e2.tolist(), "n": p.normal.tolist()},
        "gsd_m": float(gsd),
        "width_px": int(W), "height_px": int(H),
        "upper_left_ab": [a, b],
        "world_file": window.grid.world_file(),
        "corners_world": corners.tolist(),  # UL, UR, LR, LL at c = 0
        "depth_range_c": [window.c_min, window.c_max],
        "scene_origin": [float(v) for v in np.asarray(scene_origin, float)],
        "pixel_to_world": "X = o + a·e1 + b·e2, a = a_ul + (col + 0.5)·gsd, b = b_ul − (row + 0.5)·gsd "
                          "(col right, row down, pixel corners at integers); Blender = world − scene_origin",
    }
