"""Cleaning steps of a reconstructed triangle mesh: region of interest, point support, flaps,
small components, small holes.

Each step takes vertices ``V (M, 3)`` float64 and faces ``F (K, 3)`` int and returns a keep mask
of the faces (or the new mesh for :func:`fill_holes`), so that :func:`engine.surface.mesh.clean_mesh`
can count what every step removed.  Distances are in the units of ``V`` (metres for a
georeferenced project).

:func:`roi_from_points`
    The region of interest of a survey: the box of the control points plus a margin, or of
    the sparse cloud (robust percentiles, so that a few far outliers do not blow it up).
:func:`faces_in_box`
    Faces with all three vertices inside a box (faces cut by the box are dropped, not clipped).
:func:`support_keep`
    **Density trim**: the number of cloud points within ``radius`` of every face centre; faces
    whose support is below ``min_fraction`` × the median support of all faces are removed.
    Poisson interpolates a membrane over gaps in the data (between columns, over a poorly seen
    roof); such faces are close to *some* points (the distance trim keeps them) but have few
    points around them.
:func:`flap_keep`
    **Flaps**: faces with an edge longer than ``factor`` × the median edge length (the coarse
    octree cells of Poisson where there are no points, bridges across silhouettes), then,
    repeatedly, the faces whose three vertices are all on the open boundary — the one-face-wide
    strips such a cut leaves along a bridge.  A regular border is not eroded (its faces have an
    inner vertex).
:func:`component_keep`
    Components (faces connected through shared vertices) smaller than
    ``max(min_faces, fraction · F, of_largest · largest component)`` faces are removed.
:func:`fill_holes`
    Closed boundary loops of at most ``max_edges`` edges are filled (one triangle for a loop of
    three, else a fan around the loop's centroid), wound so that every new face agrees with the
    face across each loop edge.  A loop whose fan would cover more than
    :data:`HOLE_AREA_FRACTION` of its component's area is the outer border of an open surface
    (a facade, a terrain patch, a small disc) and is never filled, whatever its length.
"""
from __future__ import annotations

import math
from enum import StrEnum

import numpy as np

from ..errors import InputError
from .quality import boundary_edges, face_components, triangle_areas

__all__ = ["roi_box", "roi_from_points", "roi_from_project", "RoiSource", "SPARSE_PERCENTILES", "ROI_MARGIN_FRACTION",
           "points_in_box", "faces_in_box", "support_keep", "edge_lengths",
           "flap_keep", "component_keep", "boundary_loops", "fill_holes", "HOLE_AREA_FRACTION"]

#: a boundary loop whose fan would cover more than this share of its component's area is an
#: outer border (not a hole) and is never filled
HOLE_AREA_FRACTION = 0.1
#: the robust extent of a sparse cloud (:func:`roi_from_project`): these percentiles of every axis
SPARSE_PERCENTILES = (2.0, 98.0)
#: default margin of a region of interest: this share of the largest side of the points' extent
ROI_MARGIN_FRACTION = 0.1


class RoiSource(StrEnum):
    """The points a region of interest is taken from (:func:`roi_from_project`)."""

    CONTROL = "control"   #: the control and check points (their exact extent)
    SPARSE = "sparse"     #: the sparse (tie) points (robust extent, :data:`SPARSE_PERCENTILES`)


def roi_box(roi, owner: str = "mesh options", field: str = "roi") -> np.ndarray | None:
    """A region of interest as a ``(2, 3)`` float64 array ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``
    (None stays None).

    Raises
    ------
    InputError
        Not two finite 3-vectors with min < max on every axis (``InputError("<owner>", None,
        field, problem)``).
    """
    if roi is None:
        return None
    try:
        b = np.asarray(roi, dtype=np.float64)
    except (TypeError, ValueError):
        b = None
    if b is None or b.shape != (2, 3) or not np.all(np.isfinite(b)) or not np.all(b[0] < b[1]):
        raise InputError(f"<{owner}>", None, field,
                         f"{roi!r}: expected ((xmin, ymin, zmin), (xmax, ymax, zmax)), finite, min < max on every axis")
    return b


def roi_from_points(xyz, margin: float | None = None, percentiles: tuple[float, float] | None = None) -> tuple:
    """The box of points plus a margin: the region of interest of a survey.

    Parameters
    ----------
    xyz : (N, 3) float
        Control / check points (``percentiles=None``: their exact extent) or the sparse cloud
        (e.g. ``percentiles=(2, 98)``: the robust extent, a few far outliers ignored).
    margin : float or None
        Added on every side [units of ``xyz``], ≥ 0; None = :data:`ROI_MARGIN_FRACTION` × the
        largest side of the extent.
    percentiles : (lo, hi) or None
        Percentiles of every axis taken as the extent (0 ≤ lo < hi ≤ 100).

    Returns
    -------
    ((xmin, ymin, zmin), (xmax, ymax, zmax)) : tuple of float tuples
        For :attr:`engine.surface.mesh.MeshOptions.roi`.
    """
    P = np.asarray(xyz, float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) == 0:
        raise InputError("<roi>", None, "points", "no finite point to take the region of interest from")
    if margin is not None and not (math.isfinite(margin) and margin >= 0):
        raise InputError("<roi>", None, "margin", f"{margin!r}: must be a finite number ≥ 0")
    if percentiles is None:
        lo, hi = P.min(0), P.max(0)
    else:
        a, b = percentiles
        if not (0 <= a < b <= 100):
            raise InputError("<roi>", None, "percentiles", f"{percentiles!r}: need 0 ≤ lo < hi ≤ 100")
        lo, hi = np.percentile(P, a, axis=0), np.percentile(P, b, axis=0)
    if margin is None:
        margin = ROI_MARGIN_FRACTION * float(np.max(hi - lo))
    m = max(float(margin), 1e-9 * max(1.0, float(np.abs(P).max())))   # a flat set of points still gives a box
    return tuple(map(float, lo - m)), tuple(map(float, hi + m))


def roi_from_project(project, source=RoiSource.CONTROL, margin: float | None = None) -> tuple:
    """The region of interest of a project: the extent of its control and check points
    (``source="control"``) or the robust extent of its sparse points (``"sparse"``), plus
    ``margin`` (None = :data:`ROI_MARGIN_FRACTION` × the largest side) — for
    :attr:`engine.surface.mesh.MeshOptions.roi`.

    Raises
    ------
    InputError
        Unknown source; fewer than 2 (control) or 20 (sparse) points with coordinates.
    """
    try:
        src = RoiSource(source)
    except ValueError:
        raise InputError("<roi>", None, "source", f"unknown value {source!r} (expected one of "
                                                  f"{', '.join(m.value for m in RoiSource)})") from None
    roles = ("control", "check") if src == RoiSource.CONTROL else ("tie",)
    P = np.array([p.XYZ for p in project.points.values() if p.role in roles and p.XYZ is not None], float)
    P = P.reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    need = 2 if src == RoiSource.CONTROL else 20
    if len(P) < need:
        raise InputError("<roi>", None, "source", f"{len(P)} {src.value} points with coordinates: "
                                                  f"at least {need} are needed for a region of interest")
    return roi_from_points(P, margin, None if src == RoiSource.CONTROL else SPARSE_PERCENTILES)


def points_in_box(xyz, box) -> np.ndarray:
    """Mask ``(N,)`` of the points inside the box (bounds included)."""
    b = roi_box(box)
    P = np.asarray(xyz, float).reshape(-1, 3)
    return np.all((P >= b[0]) & (P <= b[1]), axis=1)


def faces_in_box(V, F, box) -> np.ndarray:
    """Keep mask ``(K,)``: faces with all three vertices inside the box."""
    inside = points_in_box(V, box)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    return inside[F].all(axis=1)


def support_keep(V, F, tree, radius: float, min_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Keep mask ``(K,)`` of the density trim, and the support ``(K,)`` of every face.

    The support of a face is the number of cloud points (``tree``: a
    :class:`scipy.spatial.cKDTree` of the cloud) within ``radius`` of its centroid; faces with a
    support below ``min_fraction`` × the median support are removed (``min_fraction`` 0 keeps
    every face).
    """
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.zeros(0, bool), np.zeros(0, np.int64)
    c = np.asarray(V, float)[F].mean(axis=1)
    n = np.asarray(tree.query_ball_point(c, r=float(radius), return_length=True), np.int64)
    if min_fraction <= 0:
        return np.ones(len(F), bool), n
    ref = float(np.median(n))
    return n >= min_fraction * ref, n


def edge_lengths(V, F) -> np.ndarray:
    """Lengths ``(K, 3)`` of the edges ``(0, 1), (1, 2), (2, 0)`` of every face."""
    T = np.asarray(V, float)[np.asarray(F, np.int64).reshape(-1, 3)]
    return np.linalg.norm(T[:, [1, 2, 0]] - T, axis=2)


def flap_keep(V, F, factor: float, strip_iterations: int = 3,
              ref_length: float | None = None) -> tuple[np.ndarray, dict]:
    """Keep mask ``(K,)`` of the flap removal, and counts ``{"long_edges", "strips"}``.

    Faces with an edge longer than ``factor · ref_length`` (default the median edge length)
    are removed; then up to ``strip_iterations`` times the faces whose three vertices all lie
    on the open boundary (one-face-wide strips).  ``factor`` None or 0 skips the long edges.
    """
    F = np.asarray(F, np.int64).reshape(-1, 3)
    keep = np.ones(len(F), bool)
    counts = {"long_edges": 0, "strips": 0}
    if len(F) == 0:
        return keep, counts
    if factor:
        L = edge_lengths(V, F)
        ref = float(np.median(L)) if ref_length is None else float(ref_length)
        keep = L.max(axis=1) <= factor * ref
        counts["long_edges"] = int((~keep).sum())
    for _ in range(int(strip_iterations)):
        idx = np.flatnonzero(keep)
        be = boundary_edges(F[idx])
        if len(be) == 0:
            break
        on_border = np.zeros(int(F.max()) + 1, bool)
        on_border[be.ravel()] = True
        strip = on_border[F[idx]].all(axis=1)
        if not strip.any():
            break
        keep[idx[strip]] = False
        counts["strips"] += int(strip.sum())
    return keep, counts


def component_keep(F, min_faces: int = 0, fraction: float = 0.0, of_largest: float = 0.0,
                   n_vertices: int | None = None) -> tuple[np.ndarray, int]:
    """Keep mask ``(K,)`` of the faces in components of at least
    ``max(min_faces, fraction · K, of_largest · largest)`` faces, and the number of components
    removed.  The largest component is always kept."""
    F = np.asarray(F, np.int64).reshape(-1, 3)
    if len(F) == 0:
        return np.zeros(0, bool), 0
    lab = face_components(F, n_vertices)
    sizes = np.bincount(lab)
    limit = max(float(min_faces), fraction * len(F), of_largest * sizes.max())
    ok = sizes >= limit
    ok[int(np.argmax(sizes))] = True
    return ok[lab], int((~ok).sum())


def boundary_loops(F) -> list[np.ndarray]:
    """The closed loops of the open boundary of ``F (K, 3)``: vertex index arrays, each in the
    direction of the faces' winding (edge ``loop[i] → loop[i + 1]`` belongs to a face).

    Loops through a vertex with more than one outgoing boundary edge (two holes touching at a
    vertex, a non-manifold vertex) are not returned: they are left as they are.
    """
    be = boundary_edges(F)
    if len(be) == 0:
        return []
    src, dst = be[:, 0], be[:, 1]
    n_out = np.bincount(src, minlength=int(be.max()) + 1)
    nxt = {int(u): int(v) for u, v in zip(src, dst)}
    bad = set(np.flatnonzero(n_out > 1).tolist())
    seen: set[int] = set()
    loops = []
    for start in map(int, src):
        if start in seen or start in bad:
            continue
        loop, v = [], start
        while v not in seen and v not in bad and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, np.int64))
    return loops


def fill_holes(V, F, max_edges: int, area_fraction: float = HOLE_AREA_FRACTION):
    """Fill the holes of at most ``max_edges`` boundary edges.

    Parameters
    ----------
    V : (M, 3) float
    F : (K, 3) int
        A consistently wound mesh.
    max_edges : int
        Longest loop filled [edges] (0 = fill nothing).
    area_fraction : float
        A loop whose fan area exceeds this share of its component's area is an outer border and
        stays open.

    Returns
    -------
    V2 : (M + h, 3) float
        The vertices plus one centroid per filled loop of more than three edges.
    F2 : (K + f, 3) int
        The faces plus the fill faces (appended at the end).
    counts : dict
        ``holes_filled``, ``holes_left`` (loops not filled: too long or an outer border),
        ``faces_added``.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    counts = {"holes_filled": 0, "holes_left": 0, "faces_added": 0}
    loops = boundary_loops(F) if len(F) else []
    if max_edges < 3 or not loops:
        counts["holes_left"] = len(loops)
        return V, F, counts
    lab = face_components(F, len(V))
    comp_area = np.bincount(lab, weights=triangle_areas(V[F]))
    vlab = np.full(len(V), -1, np.int64)
    vlab[F.ravel()] = np.repeat(lab, 3)
    newV, newF = [], []
    nv = len(V)
    for loop in loops:
        n = len(loop)
        if n > max_edges:
            counts["holes_left"] += 1
            continue
        P = V[loop]
        if n == 3:
            tri = np.array([[loop[2], loop[1], loop[0]]])
            fan_area = float(triangle_areas(P[None])[0])
            c = None
        else:
            c = P.mean(axis=0)
            nxt = np.roll(np.arange(n), -1)
            fan_area = float(triangle_areas(np.stack([np.broadcast_to(c, P.shape), P, P[nxt]], axis=1)).sum())
            tri = np.stack([np.full(n, nv), loop[nxt], loop], axis=1)
        if fan_area > area_fraction * comp_area[vlab[loop[0]]]:
            counts["holes_left"] += 1
            continue
        if c is not None:
            newV.append(c)
            nv += 1
        newF.append(tri)
        counts["holes_filled"] += 1
        counts["faces_added"] += len(tri)
    if newF:
        V = np.vstack([V] + [np.asarray(newV).reshape(-1, 3)]) if newV else V
        F = np.vstack([F] + newF)
    return V, F, counts
