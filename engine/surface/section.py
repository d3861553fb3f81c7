"""Sections of a triangle mesh by a plane: ordered polylines, in 3D and in the plane's 2D frame.

A section (cut) of a documented object — a horizontal plan at a height, a vertical section
through two picked points, a cut across the view direction — is the intersection of its mesh
with a plane.  :func:`section_mesh` returns the joined polylines; :class:`SectionPlane` holds the
plane and its 2D drawing frame; the DXF and SVG writers (:mod:`engine.io.dxf`,
:mod:`engine.io.svg`) draw the 2D polylines at a drawing scale.

The section plane's 2D frame
----------------------------
``X = point + u·e1 + v·e2 (+ w·normal)``: ``e1`` is drawing right, ``e2`` drawing up, and
``normal = e1 × e2`` points towards the viewer (the same as the orthophoto planes,
:class:`engine.ortho.orthophoto.OrthoPlane`), all unit vectors, right-handed:

* :func:`horizontal_plane` (a plan at height ``z``): ``e1 = +X``, ``e2 = +Y``, normal ``+Z`` (seen
  from above), ``u, v`` = X, Y.
* :func:`vertical_plane` (through two points): ``e1`` the horizontal direction from the first
  point to the second, ``e2 = +Z``, normal ``e1 × Z`` (the viewer stands on that side, the first
  point at ``u = 0``, heights ``v`` = Z − Z of the first point).
* :func:`view_plane` (across a view direction): normal = −view direction (towards the viewer),
  ``e2`` the world ``up`` projected into the plane, ``e1 = e2 × normal``.

Polylines
---------
Segments are joined by the mesh edges they cross, so joins are exact (no distance tolerance).
Each polyline is an ``(N, 3)`` array of world points; a **closed** polyline repeats its first
point as its last (:func:`is_closed`); closed polylines run counter-clockwise in the plane's
2D frame.  Vertices on the plane count as lying on its positive side (a consistent tie-break:
a cut through mesh vertices still gives closed loops); zero-length pieces are dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DegenerateGeometryError, InputError
from ..geometry.guards import input_vector3

__all__ = ["SectionPlane", "horizontal_plane", "vertical_plane", "view_plane", "section_mesh", "is_closed",
           "polyline_length", "section_2d"]


@dataclass
class SectionPlane:
    """A cutting plane and its 2D drawing frame (module docstring).

    Attributes
    ----------
    point : ndarray, shape (3,)
        Origin of the 2D frame [m] (on the plane).
    e1, e2 : ndarray, shape (3,)
        Unit in-plane axes: drawing right and drawing up.
    """

    point: np.ndarray
    e1: np.ndarray
    e2: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``e1 × e2`` (towards the viewer)."""
        return np.cross(self.e1, self.e2)

    def to_plane(self, X) -> np.ndarray:
        """2D coordinates ``(N, 2)`` [m] ``(u, v)`` of world points ``(N, 3)`` (projected)."""
        d = np.asarray(X, float).reshape(-1, 3) - self.point
        return np.column_stack([d @ self.e1, d @ self.e2])

    def to_world(self, uv) -> np.ndarray:
        """World points ``(N, 3)`` of 2D coordinates ``(N, 2)`` on the plane."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self.point + uv[:, :1] * self.e1 + uv[:, 1:] * self.e2

    def to_dict(self) -> dict:
        return {"point": self.point.tolist(), "e1": self.e1.tolist(), "e2": self.e2.tolist(),
                "normal": self.normal.tolist()}


def _vec(p, name: str) -> np.ndarray:
    return input_vector3(p, name)


def horizontal_plane(z: float, origin=(0.0, 0.0)) -> SectionPlane:
    """The horizontal plane at height ``z`` [m] seen from above (``u, v`` = X, Y − ``origin``)."""
    if not np.isfinite(z):
        raise InputError("<input>", None, "z", f"{z!r}: not a finite height")
    return SectionPlane(np.array([origin[0], origin[1], float(z)], float), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))


def vertical_plane(p1, p2) -> SectionPlane:
    """The vertical plane through two points (``p1`` at ``u = 0``, ``e1`` horizontal to ``p2``).

    Raises DegenerateGeometryError when the points are on one vertical (no horizontal direction).
    """
    a, b = _vec(p1, "p1"), _vec(p2, "p2")
    h = np.array([b[0] - a[0], b[1] - a[1], 0.0])
    n = np.linalg.norm(h)
    if n <= 1e-12 * max(np.max(np.abs([a, b])), 1.0):
        raise DegenerateGeometryError("vertical section: the two points lie on one vertical line")
    return SectionPlane(a, h / n, np.array([0.0, 0.0, 1.0]))


def view_plane(point, view_direction, up=(0.0, 0.0, 1.0)) -> SectionPlane:
    """The plane through ``point`` perpendicular to ``view_direction`` (the viewer looks along it).

    ``e2`` is ``up`` projected into the plane (world +Y when looking straight down or up).

    Raises DegenerateGeometryError for a zero view direction.
    """
    p, d, up = _vec(point, "point"), _vec(view_direction, "view_direction"), _vec(up, "up")
    nd = np.linalg.norm(d)
    if not nd > 0:
        raise DegenerateGeometryError("section across the view: the view direction is zero")
    n = -d / nd
    e2 = up - n * (up @ n)
    if np.linalg.norm(e2) < 1e-9 * max(np.linalg.norm(up), 1.0):
        e2 = np.array([0.0, 1.0, 0.0]) - n * n[1]
    e2 /= np.linalg.norm(e2)
    return SectionPlane(p, np.cross(e2, n), e2)


def is_closed(line) -> bool:
    """Whether a polyline of :func:`section_mesh` is closed (its last point repeats its first)."""
    a = np.asarray(line)
    return len(a) >= 4 and bool(np.array_equal(a[0], a[-1]))


def polyline_length(line) -> float:
    """Length [m] of a polyline ``(N, 2 or 3)`` (a closed one: its perimeter)."""
    a = np.asarray(line, float)
    return float(np.sum(np.linalg.norm(np.diff(a, axis=0), axis=1))) if len(a) > 1 else 0.0


def _check_mesh(vertices, faces):
    V = np.asarray(vertices, float)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError("<mesh>", None, "vertices", f"expected shape (N, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and not np.issubdtype(F.dtype, np.integer)):
        raise InputError("<mesh>", None, "faces", f"expected integer shape (M, 3), got {F.shape} {F.dtype}")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise InputError("<mesh>", None, "faces", "a face index is outside the vertices")
    if not np.all(np.isfinite(V)):
        raise InputError("<mesh>", None, "vertices", "a vertex is not finite")
    return V, F.astype(np.int64)


def _chain(seg: np.ndarray, n_nodes: int) -> list[tuple[list[int], bool]]:
    """Join segments (S, 2) of node ids into paths; returns (node list, closed) per path."""
    adj: dict[int, list[int]] = {}
    for s, (a, b) in enumerate(seg):
        adj.setdefault(int(a), []).append(s)
        adj.setdefault(int(b), []).append(s)
    used = np.zeros(len(seg), bool)
    paths = []

    def walk(start_node, first_seg):
        nodes = [start_node]
        s, node = first_seg, start_node
        while s is not None:
            used[s] = True
            a, b = seg[s]
            node = int(b) if int(a) == node else int(a)
            nodes.append(node)
            s = next((t for t in adj[node] if not used[t]), None)
        return nodes

    # open paths first: start at the ends (nodes used by one segment)
    for node, ss in adj.items():
        if len(ss) == 1 and not used[ss[0]]:
            paths.append((walk(node, ss[0]), False))
    for s in range(len(seg)):
        if not used[s]:
            nodes = walk(int(seg[s][0]), s)
            paths.append((nodes, nodes[0] == nodes[-1] and len(nodes) > 2))
    return paths


def section_mesh(vertices, faces, plane_point, plane_normal) -> list[np.ndarray]:
    """Intersection of a triangle mesh with a plane: joined, ordered polylines (world points).

    Parameters
    ----------
    vertices : array_like, shape (N, 3)
        Mesh vertices [m].
    faces : array_like of int, shape (M, 3)
        Triangles (vertex indices).
    plane_point : array_like, shape (3,)
        A point of the plane [m].
    plane_normal : array_like, shape (3,)
        Its normal (any length > 0).

    Returns
    -------
    list of ndarray, each shape (K, 3)
        Polylines; a closed one repeats its first point at the end (:func:`is_closed`).  Closed
        polylines run counter-clockwise seen from the side the normal points to.  Longest first.

    Raises
    ------
    InputError
        Bad mesh arrays or plane.
    DegenerateGeometryError
        A zero normal.
    """
    V, F = _check_mesh(vertices, faces)
    p0, n = _vec(plane_point, "plane_point"), _vec(plane_normal, "plane_normal")
    nn = np.linalg.norm(n)
    if not nn > 0:
        raise DegenerateGeometryError("section: the plane normal is zero")
    n = n / nn
    if len(F) == 0:
        return []
    d = (V - p0) @ n
    pos = d >= 0.0                      # on the plane counts as positive (module docstring)
    fp = pos[F]                         # (M, 3)
    npos = fp.sum(axis=1)
    cut = (npos == 1) | (npos == 2)
    Fc = F[cut]
    fpc = fp[cut]
    ea = np.stack([Fc[:, 0], Fc[:, 1], Fc[:, 2]], axis=1)
    eb = np.stack([Fc[:, 1], Fc[:, 2], Fc[:, 0]], axis=1)
    cross = fpc != np.roll(fpc, -1, axis=1)   # edge k = (k, k+1) changes side
    # exactly two crossing edges per cut face, in edge order
    ka = np.argmax(cross, axis=1)
    kb = 2 - np.argmax(cross[:, ::-1], axis=1)
    rows = np.arange(len(Fc))
    e1 = np.sort(np.stack([ea[rows, ka], eb[rows, ka]], axis=1), axis=1)
    e2 = np.sort(np.stack([ea[rows, kb], eb[rows, kb]], axis=1), axis=1)
    edges, inv = np.unique(np.concatenate([e1, e2]), axis=0, return_inverse=True)
    inv = inv.ravel()
    seg = np.stack([inv[:len(Fc)], inv[len(Fc):]], axis=1)
    da, db = d[edges[:, 0]], d[edges[:, 1]]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(da != db, da / (da - db), 0.0)
    t = np.clip(t, 0.0, 1.0)
    P = V[edges[:, 0]] + t[:, None] * (V[edges[:, 1]] - V[edges[:, 0]])
    P = P - np.outer((P - p0) @ n, n)   # exactly on the plane (round-off)
    # an in-plane frame for the orientation test
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    out = []
    for nodes, closed in _chain(seg, len(edges)):
        pts = P[nodes]
        keep = np.r_[True, np.any(pts[1:] != pts[:-1], axis=1)]
        pts = pts[keep]
        if closed:
            if not np.array_equal(pts[0], pts[-1]):
                pts = np.vstack([pts, pts[:1]])
            if len(pts) < 4:
                continue
            uv = np.column_stack([(pts - p0) @ a, (pts - p0) @ b])
            area = 0.5 * np.sum(uv[:-1, 0] * uv[1:, 1] - uv[1:, 0] * uv[:-1, 1])
            if area < 0:
                pts = pts[::-1].copy()
        elif len(pts) < 2:
            continue
        out.append(pts)
    out.sort(key=lambda q: -polyline_length(q))
    return out


def section_2d(vertices, faces, plane: SectionPlane) -> list[np.ndarray]:
    """:func:`section_mesh` by ``plane`` in its 2D frame: polylines ``(K, 2)`` [m] ``(u, v)``
    (closed ones repeat their first point; counter-clockwise as seen by the viewer)."""
    return [plane.to_plane(q) for q in section_mesh(vertices, faces, plane.point, plane.normal)]
