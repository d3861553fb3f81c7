"""A project in a local frame: transform, scale, the vertical of the photos, "has a scale".

The local frame itself (three picked points, a levelled frame) is pure geometry in
:mod:`engine.geometry.local_frame`; here it is applied to a :class:`engine.project.Project`.

* :func:`transform_project` — a new project in the frame ``local_from_world`` (a similarity
  :class:`engine.geometry.transform3d.Transform3D`): projection centres, attitudes, GNSS
  positions, point coordinates and their σ, distances (× scale).  Its inverse for undo is
  ``transform_project(p, T.inverse())`` (:func:`inverse_transform`); a front end keeps the 4 × 4
  (:func:`engine.geometry.local_frame.matrix4`) and applies it to meshes and orthos.
* :func:`scale_from_distance` — the similarity (scale about the frame origin) that makes the
  distance between two points equal a known length (a scale bar given after the bundle);
  :func:`scale_project` applies a scale; :func:`apply_scale_bar` does both and records the scale
  bar as a :class:`engine.project.Distance` (so a re-adjustment keeps the scale).
* :func:`mean_camera_up` — the mean up vector of the oriented photos (the vertical of a
  levelled frame when the photographer held the camera level).
* :func:`has_scale` — whether the project's frame has a known scale (control points, GNSS
  camera positions or measured distances).  This is a *derived* property, not a stored flag:
  it needs no change to the data model or the project files, and it cannot go stale.

σ of points with per-axis σ
---------------------------
``ObjectPoint.sigma`` holds one σ per axis (no correlations).  A rotation of a diagonal
covariance is no longer diagonal; :func:`transform_project` keeps the exact variances of the
new axes, ``σ'ᵢ = m · √(Σⱼ Aᵢⱼ² σⱼ²)`` (``A`` the rotation), and drops the correlations it
creates (so a round trip through a frame and back is exact for σ only when the rotation
permutes the axes, e.g. multiples of 90° about Z).  A fixed axis (σ 0) stays 0 only where it does not mix with a weighted axis; an
unobserved axis (σ inf/NaN, XY- or Z-only control) makes every new axis it mixes into
unobserved (σ inf, coordinate NaN), so an XY-only control point stays XY-only under a rotation
about Z but loses its planimetry under a tilt.  Full point covariances of an adjustment
(``BundleResult.points[id]["cov"]``) rotate exactly: :func:`rotate_covariance`.
"""
from __future__ import annotations

import copy

import numpy as np

from ..errors import CollinearPointsError, DegenerateGeometryError, InputError
from ..geometry.local_frame import similarity_scale
from ..geometry.rotation import opk_from_matrix
from ..geometry.transform3d import Transform3D
from ..project import Distance

__all__ = ["transform_project", "inverse_transform", "scale_project", "scale_from_distance", "apply_scale_bar",
           "mean_camera_up", "has_scale", "scale_source", "rotate_covariance", "MIXING_TOL"]

#: |Aᵢⱼ| (of the rotation) below which axis j does not contribute to the new axis i
MIXING_TOL = 1e-12


def _split(T: Transform3D) -> tuple[float, np.ndarray]:
    """(m, rotation) of a similarity; InputError for any other transformation."""
    if not isinstance(T, Transform3D) or T.kind != "similarity" or T.m is None:
        raise InputError("<input>", None, "local_from_world", "expected a similarity Transform3D")
    m = float(T.m)
    return m, np.asarray(T.matrix, float) / m


def rotate_covariance(T: Transform3D, cov) -> np.ndarray:
    """Covariance ``(3, 3)`` [m²] of a point after the similarity ``T``: ``m² A C Aᵀ``."""
    m, A = _split(T)
    C = np.asarray(cov, dtype=float).reshape(3, 3)
    return m * m * (A @ C @ A.T)


def _transform_point(T, m, A, xyz, sigma):
    """New (xyz, sigma) of a point; see the module docstring for the per-axis σ."""
    x = np.asarray(xyz, float)
    unknown = ~np.isfinite(x)
    mix = np.abs(A) > MIXING_TOL
    new = T.apply(np.where(unknown, 0.0, x))
    new_unknown = (mix & unknown[None, :]).any(axis=1)
    if sigma is None:
        return np.where(new_unknown, np.nan, new), None
    s = np.asarray(sigma, float)
    unobs = ~np.isfinite(s)
    var = np.where(unobs, 0.0, s) ** 2
    s_new = m * np.sqrt((A ** 2) @ var)
    s_new = np.where((mix & unobs[None, :]).any(axis=1), np.inf, s_new)
    return np.where(new_unknown, np.nan, new), s_new


def transform_project(project, local_from_world: Transform3D):
    """A new project in the frame ``local_from_world`` (the input is not changed).

    Parameters
    ----------
    project : engine.project.Project
    local_from_world : Transform3D
        A similarity ``x = X0 + m A X`` (``A`` a rotation, ``m`` the scale), e.g. of
        :func:`engine.geometry.local_frame.local_frame`.

    Returns
    -------
    engine.project.Project
        A deep copy with, per image, ``X0' = T(X0)``, ``R' = A R`` (ω φ κ recomputed),
        ``X0_gnss`` transformed and ``sigma_X0`` rotated as a per-axis σ (× m); ``sigma_opk``
        is kept (INS attitudes in the new frame, their σ unchanged: exact for a rotation about
        Z for κ, an approximation otherwise).  Per point ``XYZ`` and ``XYZ_approx`` transformed
        and ``sigma`` as in the module docstring; distances and their σ × m.  Cameras and image
        observations are unchanged.

    Raises
    ------
    InputError
        ``local_from_world`` is not a similarity.
    """
    m, A = _split(local_from_world)
    T = local_from_world
    out = copy.deepcopy(project)
    for im in out.images.values():
        if im.X0 is not None:
            im.X0, im.sigma_X0 = _transform_point(T, m, A, im.X0, im.sigma_X0)
        if im.X0_gnss is not None:
            im.X0_gnss = T.apply(np.asarray(im.X0_gnss, float))
        if im.opk is not None:
            im.opk = np.array(opk_from_matrix(A @ im.R()))
    for p in out.points.values():
        if p.XYZ is not None:
            p.XYZ, p.sigma = _transform_point(T, m, A, p.XYZ, p.sigma)
        elif p.sigma is not None:
            p.sigma = _transform_point(T, m, A, np.zeros(3), p.sigma)[1]
        if p.XYZ_approx is not None:
            p.XYZ_approx = T.apply(np.asarray(p.XYZ_approx, float))
    for d in out.distances:
        d.distance = float(d.distance) * m
        if d.sigma is not None:
            d.sigma = float(d.sigma) * m
    return out


def inverse_transform(project, local_from_world: Transform3D):
    """Undo :func:`transform_project`: the project back in the world frame (``T.inverse()``)."""
    _split(local_from_world)
    return transform_project(project, local_from_world.inverse())


def scale_project(project, s: float, centre=(0.0, 0.0, 0.0)):
    """A new project scaled by ``s`` about ``centre`` [m] (:func:`transform_project` of
    :func:`engine.geometry.local_frame.similarity_scale`)."""
    return transform_project(project, similarity_scale(_positive(s, "s"), centre))


def _positive(v, name: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        f = float("nan")
    if not (np.isfinite(f) and f > 0):
        raise InputError("<input>", None, name, f"{v!r}: must be a positive number")
    return f


def _coords(project_or_points, pid: str, name: str) -> np.ndarray:
    if hasattr(project_or_points, "point_coordinates"):
        pts = project_or_points.point_coordinates()
    else:
        pts = project_or_points
    if isinstance(pid, str):
        if pid not in pts:
            raise InputError("<input>", None, name, f"no point {pid!r} with coordinates")
        return np.asarray(pts[pid], float)
    a = np.asarray(pid, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError("<input>", None, name, f"expected a point id or 3 finite coordinates, got {pid!r}")
    return a


def scale_from_distance(project_or_points, a, b, distance: float, centre=(0.0, 0.0, 0.0)) -> Transform3D:
    """The scaling that makes ``|b − a|`` equal ``distance`` [m].

    Parameters
    ----------
    project_or_points : Project or dict
        Where the point ids are looked up (a project's :meth:`point_coordinates`, or a dict
        ``{id: (3,)}``); unused when ``a`` and ``b`` are coordinates.
    a, b : str or array_like, shape (3,)
        Point ids or coordinates of the two ends of the scale bar (current frame).
    distance : float
        Known length [m] (> 0).
    centre : array_like, shape (3,)
        Fixed point of the scaling (default the frame origin, so a local frame stays put).

    Returns
    -------
    Transform3D
        ``similarity_scale(distance / |b − a|, centre)``.

    Raises
    ------
    InputError
        Unknown point id, bad coordinates, a distance that is not positive.
    CollinearPointsError
        The two points coincide.
    """
    d = _positive(distance, "distance")
    pa, pb = _coords(project_or_points, a, "a"), _coords(project_or_points, b, "b")
    cur = float(np.linalg.norm(pb - pa))
    if cur <= 1e-12 * max(np.max(np.abs([pa, pb])), 1.0):
        raise CollinearPointsError(f"scale bar {a!r}–{b!r}: the two points coincide")
    return similarity_scale(d / cur, centre)


def apply_scale_bar(project, a: str, b: str, distance: float, sigma: float | None = None,
                    centre=(0.0, 0.0, 0.0)):
    """Scale ``project`` so that points ``a``–``b`` are ``distance`` apart and record the bar.

    Returns
    -------
    (Project, Transform3D)
        The new project, with ``Distance(a, b, distance, sigma)`` appended to its distances (so
        :func:`has_scale` is True and a re-adjustment keeps the scale), and the scaling applied.
    """
    T = scale_from_distance(project, a, b, distance, centre)
    out = transform_project(project, T)
    out.distances.append(Distance(a, b, float(distance), None if sigma is None else _positive(sigma, "sigma")))
    return out, T


def mean_camera_up(project, images=None) -> np.ndarray:
    """Unit mean up vector ``(3,)`` of the oriented photos in world coordinates.

    A photo's up is its photo-frame +y axis (docs/conventions.md: x right, y **up**; i.e.
    minus the pixel v axis), ``R[:, 1]`` in world.  The mean is only a vertical when the photos
    were taken level and upright (landscape or portrait turned the same way).

    Parameters
    ----------
    project : engine.project.Project
    images : iterable of str, optional
        Image ids to use (default: every oriented image).

    Raises
    ------
    DegenerateGeometryError
        No oriented image, or the up vectors cancel out (|mean| < 0.1: photos turned every way).
    """
    ids = list(project.images) if images is None else list(images)
    ups = [project.images[i].R()[:, 1] for i in ids if i in project.images and project.images[i].oriented]
    if not ups:
        raise DegenerateGeometryError("mean camera up: no oriented image")
    u = np.mean(ups, axis=0)
    n = float(np.linalg.norm(u))
    if n < 0.1:
        raise DegenerateGeometryError(f"mean camera up: the photos' up vectors cancel out (|mean| = {n:.3f}); "
                                      "pick a vertical edge instead")
    return u / n


def scale_source(project) -> str | None:
    """What gives the project's block its scale: ``"control"`` (a control point with
    coordinates measured in a photo), ``"gnss"`` (≥ 3 photos with a GNSS position and its σ),
    ``"scale bars"`` (a measured distance), or None.

    A free SfM network without any of them has an arbitrary scale: lengths measured in it are
    relative only (a front end labels them "unscaled").
    """
    observed = {o.point for o in project.observations}
    for pid in observed:
        p = project.points.get(pid)
        if p is not None and p.role == "control" and p.XYZ is not None and np.any(np.isfinite(p.XYZ)):
            return "control"
    if sum(1 for im in project.images.values() if im.sigma_X0 is not None and im.X0 is not None) >= 3:
        return "gnss"
    if project.distances:
        return "scale bars"
    return None


def has_scale(project) -> bool:
    """Whether the project's frame has a known scale (:func:`scale_source` is not None)."""
    return scale_source(project) is not None
