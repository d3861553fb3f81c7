"""Inspect: the geometry that shows what an orientation says about a block.

The add-on's Inspect section (and any other front end) draws these as meshes; every number is
computed here, in world coordinates (float64 metres, the project's object frame).  A front end
only subtracts its own origin (Blender: :mod:`engine.geometry.blender_frame`) and builds its
data.

* :func:`ray_geometry` — the image rays: from each camera centre through its measured pixels
  (distortion removed, :func:`engine.geometry.collinearity.rays_from_pixels`) to the object
  point, one shared vertex per camera centre;
* :func:`image_residual_vectors` — the image residuals drawn in each camera's image plane at a
  given distance from the centre, exaggerated;
* :func:`point_residual_vectors` — the control (adjusted − given) and check (estimated −
  surveyed) point residuals as vectors at the points, exaggerated;
* :func:`error_ellipsoids` — the error ellipsoids of the adjusted points (eigen decomposition of
  each point's 3 × 3 covariance) as triangle meshes of a :func:`unit_sphere`;
* :func:`sparse_cloud` — the adjusted points with a colour each (sampled in the photos by
  :func:`engine.workflows.photos.observation_colours`, else by role), and
  :func:`srgb_to_linear` for front ends that store linear colours.

``result`` is an :class:`engine.adjustment.bundle.result.BundleResult` (its accessors
``image_orientations``, ``point_coordinates``, ``point_covariance``, ``camera_of``, its
``residuals``, ``control`` and ``check`` rows); ``None`` takes the project's own orientations
and points where a function allows it.  An empty geometry (nothing to draw) has zero rows; the
front end decides what to tell the user.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ROLE_RGB", "LineSegments", "RayGeometry", "VectorGeometry", "EllipsoidGeometry", "SparseCloud",
           "ray_geometry", "image_residual_vectors", "point_residual_vectors", "unit_sphere",
           "error_ellipsoids", "sparse_cloud", "srgb_to_linear"]

#: RGB (0–255) of a point by role when no photo colours it
ROLE_RGB = {"control": (230, 40, 40), "check": (40, 110, 230), "tie": (200, 200, 200)}


@dataclass
class LineSegments:
    """Line segments: ``vertices (V, 3)`` float64 world coordinates [m] and ``edges (E, 2)``
    int64 vertex index pairs; ``len()`` is the number of segments."""

    vertices: np.ndarray
    edges: np.ndarray

    def __len__(self) -> int:
        return len(self.edges)


@dataclass
class RayGeometry(LineSegments):
    """Image rays as line segments (``len()`` rays).

    Attributes
    ----------
    vertices : (C + N, 3) float64
        World coordinates [m]: the ``C`` distinct camera centres first, then the ``N`` ray ends.
    edges : (N, 2) int64
        ``(centre index, end index)`` per ray, in the order of ``project.observations``.
    n_cameras : int
        ``C``, the distinct camera centres.
    default_length : float
        Length [m] given to rays whose point has no coordinates (or lies behind the camera).
    """

    n_cameras: int
    default_length: float


@dataclass
class VectorGeometry(LineSegments):
    """Vectors as line segments (``len()`` vectors): vertex ``2k`` is the foot, ``2k + 1`` the
    tip of vector ``k``.

    Attributes
    ----------
    vertices : (2N, 3) float64
        World coordinates [m] of feet and (exaggerated) tips.
    edges : (N, 2) int64
        ``(2k, 2k + 1)``.
    magnitude : (N,) float64
        Length of each vector before exaggeration, in ``unit``.
    unit : str
        ``"px"`` (image residuals) or ``"m"`` (point residuals).
    keys : list of tuple
        ``(image id, point id)`` (image residuals) or ``(point id, "control" | "check")``.
    """

    magnitude: np.ndarray
    unit: str
    keys: list = field(default_factory=list)


@dataclass
class EllipsoidGeometry:
    """Error ellipsoids as one triangle mesh.

    Attributes
    ----------
    vertices : (N · S, 3) float64
        World coordinates [m]; ellipsoid ``k`` owns the rows ``k·S … (k+1)·S − 1``.
    faces : (N · T, 3) int64
        Triangles.
    point_ids : list of str
        The ``N`` points drawn.
    semi_axes : (N, 3) float64
        Semi-axes [m] at the σ level, without exaggeration, largest first.
    axes : (N, 3, 3) float64
        Unit axis directions (columns, in the order of ``semi_axes``).
    vertices_per_ellipsoid : int
        ``S``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    point_ids: list
    semi_axes: np.ndarray
    axes: np.ndarray
    vertices_per_ellipsoid: int


@dataclass
class SparseCloud:
    """Points with a colour each.

    Attributes
    ----------
    point_ids : list of str
    xyz : (N, 3) float64
        World coordinates [m].
    rgb : (N, 3) float64
        Colours on 0–255 (sRGB).
    roles : list of str
        ``"control"``, ``"check"`` or ``"tie"`` per point.
    n_from_photos : int
        Points whose colour was sampled in a photo (the others are coloured by role).
    """

    point_ids: list
    xyz: np.ndarray
    rgb: np.ndarray
    roles: list
    n_from_photos: int


def _source(project, result):
    """``(orientations, point coordinates, camera_of(image id))`` of the result or the project."""
    if result is None:
        return project.image_orientations(), project.point_coordinates(), project.camera_of
    return (result.image_orientations(project), result.point_coordinates(project),
            lambda iid: result.camera_of(project, iid))


# ============================================================================ rays
def ray_geometry(project, result=None, *, extend: float = 1.0, length: float = 0.0) -> RayGeometry:
    """The image rays of every observation in an oriented image.

    Parameters
    ----------
    project : engine.project.Project
    result : BundleResult, optional
        Take orientations, points and cameras from the adjustment (default: the project's).
    extend : float
        Ray length as a multiple of the distance (along the ray) from the camera centre to the
        object point.
    length : float
        Length [m] of rays whose point has no coordinates or lies behind the camera; 0 = the
        median distance of the other rays (1 m when there are none).

    Returns
    -------
    RayGeometry
        Zero rays when no observation lies in an oriented image.
    """
    ori, pts, camera_of = _source(project, result)
    by_image: dict[str, list[int]] = {}
    for k, o in enumerate(project.observations):
        if o.image in ori:
            by_image.setdefault(o.image, []).append(k)
    starts, dirs, t, order = [], [], [], []
    for iid, ks in by_image.items():  # vectorised per image (SfM blocks: 10⁵ observations)
        from ..geometry.collinearity import rays_from_pixels
        R, X0 = ori[iid]
        obs = [project.observations[k] for k in ks]
        d = rays_from_pixels(camera_of(iid), R, np.array([o.uv for o in obs], float).reshape(-1, 2), unit=True)
        X = np.array([pts.get(o.point, np.full(3, np.nan)) for o in obs], float).reshape(-1, 3)
        starts.append(np.broadcast_to(np.asarray(X0, float), d.shape))
        dirs.append(d)
        t.append(np.einsum("ij,ij->i", X - X0, d))
        order += ks
    if not order:
        return RayGeometry(np.zeros((0, 3)), np.zeros((0, 2), np.int64), 0, float(length) or 1.0)
    back = np.argsort(np.array(order), kind="stable")  # keep the observation order
    starts, dirs, t = np.vstack(starts)[back], np.vstack(dirs)[back], np.concatenate(t)[back]
    known = np.isfinite(t) & (t > 0)
    default_len = float(length) or (float(np.median(t[known])) if known.any() else 1.0)
    t = np.where(known, t * float(extend), default_len)
    ends = starts + dirs * t[:, None]
    centres, inv = np.unique(np.round(starts, 9), axis=0, return_inverse=True)  # one vertex per centre
    inv = inv.reshape(-1)
    V = np.vstack([centres, ends])
    E = np.column_stack([inv, len(centres) + np.arange(len(ends))]).astype(np.int64)
    return RayGeometry(V, E, len(centres), default_len)


# ============================================================================ residuals
def _vectors(feet, tips, magnitude, unit, keys) -> VectorGeometry:
    feet = np.asarray(feet, float).reshape(-1, 3)
    tips = np.asarray(tips, float).reshape(-1, 3)
    n = len(feet)
    V = np.stack([feet, tips], axis=1).reshape(-1, 3)
    E = np.arange(2 * n, dtype=np.int64).reshape(-1, 2)
    return VectorGeometry(V, E, np.asarray(magnitude, float).reshape(-1), unit, list(keys))


def image_residual_vectors(project, result, *, scale: float = 50.0, plane_distance: float = 0.0,
                           frame_width=None) -> VectorGeometry:
    """The image residuals of the adjustment drawn in each camera's image plane.

    The plane lies at ``dist`` in front of the camera centre along the viewing axis; there one
    photo pixel is ``k = dist / f`` metres.  The foot of a residual is the measured pixel on
    that plane (distortion removed), its tip the foot plus ``k · scale · (vx, −vy)`` in the
    photo frame (v down in the pixel frame), both rotated into the world by ``R``.

    Parameters
    ----------
    project : engine.project.Project
    result : BundleResult
        Its ``residuals`` rows ``{"image", "point", "vx", "vy"}`` [px] (computed − observed).
    scale : float
        Exaggeration: pixels drawn per pixel of residual.
    plane_distance : float
        Distance [m] of the plane from the camera centre; 0 = from ``frame_width``.
    frame_width : mapping, optional
        Image id → width [m] of the camera frame a front end draws (Blender: the camera's
        ``display_size``); the plane is then at ``frame_width · f / width`` (the frame spans the
        photo width).  Images without an entry are drawn at 1 m.

    Returns
    -------
    VectorGeometry
        ``magnitude`` = |v| [px] per residual, keys ``(image id, point id)``.
    """
    ori = result.image_orientations(project)
    obs = {(o.image, o.point): o for o in project.observations}
    by_image: dict[str, list] = {}
    for r in result.residuals:
        o = obs.get((r["image"], r["point"]))
        if o is not None and r["image"] in ori:
            by_image.setdefault(r["image"], []).append((o.uv, r["vx"], r["vy"], r["point"]))
    frame_width = frame_width or {}
    feet, tips, mag, keys = [], [], [], []
    for iid, rows in by_image.items():  # vectorised per image
        R, X0 = ori[iid]
        cam = result.camera_of(project, iid)
        if plane_distance > 0:
            dist = float(plane_distance)
        elif iid in frame_width:
            dist = float(frame_width[iid]) * cam.f / cam.width
        else:
            dist = 1.0
        k = dist / cam.f  # metres per photo pixel on the drawn plane
        uv = np.array([r[0] for r in rows], float).reshape(-1, 2)
        v = np.array([[r[1], r[2]] for r in rows], float).reshape(-1, 2)
        xy = cam.pixel_to_photo_corrected(uv)
        P = X0 + k * (np.column_stack([xy, np.full(len(xy), -cam.f)]) @ R.T)
        dv = np.column_stack([v[:, 0], -v[:, 1], np.zeros(len(v))])  # pixel (v down) → photo
        feet.append(P)
        tips.append(P + k * float(scale) * (dv @ R.T))
        mag.append(np.hypot(v[:, 0], v[:, 1]))
        keys += [(iid, r[3]) for r in rows]
    if not feet:
        return _vectors(np.zeros((0, 3)), np.zeros((0, 3)), [], "px", [])
    return _vectors(np.vstack(feet), np.vstack(tips), np.concatenate(mag), "px", keys)


def point_residual_vectors(project, result, *, scale: float = 100.0) -> VectorGeometry:
    """The control and check point residuals as vectors at the surveyed points.

    Control rows give ``(vX, vY, vZ)`` = adjusted − given, check rows ``(dX, dY, dZ)`` =
    estimated − surveyed [m] (a missing component counts 0).  The foot is the point's given
    ``XYZ`` in ``project``; points without one are left out.

    Parameters
    ----------
    project : engine.project.Project
    result : BundleResult
    scale : float
        Exaggeration of the vectors.

    Returns
    -------
    VectorGeometry
        ``magnitude`` = |v| [m], keys ``(point id, "control" | "check")``.
    """
    feet, vecs, keys = [], [], []
    for rows, comps, kind in ((result.control, ("vX", "vY", "vZ"), "control"),
                              (result.check, ("dX", "dY", "dZ"), "check")):
        for row in rows:
            p = project.points.get(row["point"])
            if p is None or p.XYZ is None:
                continue
            feet.append(np.asarray(p.XYZ, float))
            vecs.append([row.get(c) or 0.0 for c in comps])
            keys.append((row["point"], kind))
    feet = np.array(feet, float).reshape(-1, 3)
    vecs = np.array(vecs, float).reshape(-1, 3)
    return _vectors(feet, feet + float(scale) * vecs, np.linalg.norm(vecs, axis=1), "m", keys)


# ============================================================================ ellipsoids
def unit_sphere(segments: int = 12, rings: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere of radius 1 around the origin.

    Parameters
    ----------
    segments : int
        Vertices per ring (≥ 3).
    rings : int
        Bands from pole to pole (≥ 3): ``rings − 1`` rings of vertices between the poles.

    Returns
    -------
    vertices : (2 + (rings − 1) · segments, 3) float64
        The north pole, the rings from north to south, the south pole.
    faces : (2 · segments · (rings − 1), 3) int64
        Triangles, counter-clockwise seen from outside (outward normals).
    """
    s, r = int(segments), int(rings)
    th = np.linspace(0, np.pi, r + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, s, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    j = np.arange(s)
    nxt = (j + 1) % s
    F = [np.column_stack([np.zeros(s, np.int64), 1 + j, 1 + nxt])]  # north cap
    for band in range(r - 2):
        a, b = 1 + band * s + j, 1 + band * s + nxt
        F.append(np.stack([np.column_stack([a, a + s, b + s]), np.column_stack([a, b + s, b])],
                          axis=1).reshape(-1, 3))
    base, last = 1 + (r - 2) * s, len(V) - 1
    F.append(np.column_stack([base + j, np.full(s, last), base + nxt]))  # south cap
    return V, np.vstack(F).astype(np.int64)


def error_ellipsoids(result, *, sigma_level: float = 1.0, exaggeration: float = 100.0,
                     segments: int = 12, rings: int | None = None) -> EllipsoidGeometry:
    """The error ellipsoids of the adjusted points.

    For a point with covariance ``C`` [m²] (``result.point_covariance``, symmetrised), the
    eigen decomposition ``C = U diag(λ) Uᵀ`` gives the semi-axes ``σ_level · √λ`` along the
    columns of ``U``; the drawn ellipsoid is the unit sphere mapped by
    ``U · diag(semi · exaggeration)`` and moved to the adjusted point.

    Parameters
    ----------
    result : BundleResult
    sigma_level : float
        Semi-axes in multiples of σ (1 = the standard ellipsoid).
    exaggeration : float
        Scale factor of the drawn semi-axes.
    segments, rings : int
        The :func:`unit_sphere` (``rings`` default ``max(3, segments // 2)``).

    Returns
    -------
    EllipsoidGeometry
        Points without a covariance (fixed, not adjusted) are left out; zero ellipsoids when no
        point has one.
    """
    rings = max(3, int(segments) // 2) if rings is None else int(rings)
    Vs, Fs = unit_sphere(segments, rings)
    coords = result.point_coordinates()
    verts, faces, ids, semis, axes = [], [], [], [], []
    for pid in result.points:
        C = result.point_covariance(pid)
        if C is None or pid not in coords:
            continue
        w, U = np.linalg.eigh(0.5 * (C + C.T))  # ascending
        semi = np.sqrt(np.maximum(w, 0.0)) * float(sigma_level)
        faces.append(Fs + len(verts) * len(Vs))
        verts.append(Vs @ (U * (semi * float(exaggeration))).T + coords[pid])
        ids.append(pid)
        semis.append(semi[::-1])
        axes.append(U[:, ::-1])
    if not verts:
        return EllipsoidGeometry(np.zeros((0, 3)), np.zeros((0, 3), np.int64), [], np.zeros((0, 3)),
                                 np.zeros((0, 3, 3)), len(Vs))
    return EllipsoidGeometry(np.vstack(verts), np.vstack(faces), ids, np.array(semis), np.array(axes), len(Vs))


# ============================================================================ sparse cloud
def sparse_cloud(project, result=None, colours=None) -> SparseCloud:
    """The adjusted (or the project's) points with coordinates, coloured.

    Parameters
    ----------
    project : engine.project.Project
    result : BundleResult, optional
        Its adjusted points (default: the project's points with coordinates).
    colours : mapping, optional
        Point id → RGB on 0–255, e.g. :func:`engine.workflows.photos.observation_colours`;
        the other points take :data:`ROLE_RGB` of their role.

    Returns
    -------
    SparseCloud
    """
    pts = result.point_coordinates(project) if result is not None else project.point_coordinates()
    colours = colours or {}
    ids = list(pts)
    roles = []
    for pid in ids:
        p = project.points.get(pid)
        roles.append(p.role if p is not None else (result.points.get(pid, {}).get("role") or "tie"))
    rgb = np.array([colours[pid] if pid in colours else ROLE_RGB.get(role, ROLE_RGB["tie"])
                    for pid, role in zip(ids, roles)], float).reshape(-1, 3)
    xyz = np.array([pts[pid] for pid in ids], float).reshape(-1, 3)
    return SparseCloud(ids, xyz, rgb, roles, sum(1 for pid in ids if pid in colours))


def srgb_to_linear(c):
    """sRGB colour components on 0–1 → linear light (IEC 61966-2-1).

    Parameters
    ----------
    c : array_like
        Components on 0–1, any shape.

    Returns
    -------
    ndarray
        Same shape: ``c / 12.92`` up to 0.04045, ``((c + 0.055) / 1.055)^2.4`` above.
    """
    c = np.asarray(c, float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
