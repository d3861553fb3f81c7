"""Local object frames picked on the model: three points, or a vertical and two points.

A heritage block oriented by SfM without control lives in an arbitrary frame (position,
attitude and — without scale bars — scale).  The user defines a local frame by picking points:

* :func:`local_frame` — origin, a point on +X and a point in the +Y half of the XY plane
  (the classic "3-2-1" frame of a building survey);
* :func:`levelled_frame` — the vertical (+Z) from a vertical edge (:func:`up_from_points`) or
  from the mean up vector of the photos, the origin, and a point giving the +X direction
  (projected into the horizontal plane).

Both return ``local_from_world`` as a :class:`engine.geometry.transform3d.Transform3D`
similarity of scale 1 (``x_local = X0 + A · X_world``, ``A`` a rotation, right-handed:
``e3 = e1 × e2``).  :func:`similarity` builds such a transformation from ``(R, t, m)``,
:func:`similarity_scale` scales one about a fixed point, :func:`matrix4` / :func:`from_matrix4`
convert to and from the homogeneous 4 × 4 that a front end applies to meshes and keeps for
undo (its inverse is ``np.linalg.inv`` of the 4 × 4 or :meth:`Transform3D.inverse`).

Pure geometry (numpy only): the functions that apply a frame to a project live in
:mod:`engine.measurement.project_frame`.
"""
from __future__ import annotations

import numpy as np

from ..errors import CollinearPointsError, DegenerateGeometryError, InputError
from .guards import input_vector3
from .rotation import matrix_from_opk, opk_from_matrix
from .transform3d import Transform3D

__all__ = ["local_frame", "levelled_frame", "up_from_points", "similarity", "similarity_scale",
           "matrix4", "from_matrix4", "FRAME_TOL"]

#: relative tolerance below which picked points count as coincident or collinear (|cross| /
#: (|a|·|b|) = sin of the angle between the two picked directions)
FRAME_TOL = 1e-9

_SIM_NAMES = ("X0", "Y0", "Z0", "m", "omega", "phi", "kappa")


def _point(p, name: str) -> np.ndarray:
    return input_vector3(p, name, "coordinates [m]")


def similarity(R, t, m: float = 1.0, method: str = "") -> Transform3D:
    """The similarity ``x = t + m · R · X`` as a :class:`Transform3D`.

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Rotation (orthonormal, det +1).
    t : array_like, shape (3,)
        Translation [m].
    m : float
        Scale (> 0).
    method : str
        Label kept in ``Transform3D.method``.

    Returns
    -------
    Transform3D
        ``kind="similarity"``, ``matrix = m R``, angles from ``R`` (radians).
    """
    R = np.asarray(R, dtype=float).reshape(3, 3)
    t = np.asarray(t, dtype=float).reshape(3)
    if not (np.isfinite(m) and m > 0):
        raise InputError("<input>", None, "m", f"{m!r}: the scale must be a positive number")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise InputError("<input>", None, "R", "not a proper rotation matrix")
    om, ph, ka = opk_from_matrix(R)
    return Transform3D(kind="similarity", X0=t.copy(), matrix=float(m) * R, m=float(m), omega=om, phi=ph,
                       kappa=ka, param_names=_SIM_NAMES, params=np.r_[t, m, om, ph, ka], method=method)


def similarity_scale(s: float, centre=(0.0, 0.0, 0.0)) -> Transform3D:
    """The pure scaling ``x = c + s · (X − c)`` about ``centre`` (3,) [m] (``s`` > 0)."""
    c = _point(centre, "centre")
    return similarity(np.eye(3), c - float(s) * c, float(s), method=f"scale {float(s):.9g}")


def _frame_from_axes(e1, e2, origin, method) -> Transform3D:
    e3 = np.cross(e1, e2)
    W = np.column_stack([e1, e2, e3])     # world_from_local
    A = W.T                               # local_from_world
    return similarity(A, -A @ origin, 1.0, method)


def local_frame(origin, x_point, plane_point) -> Transform3D:
    """``local_from_world`` of the frame given by three picked points (scale 1, right-handed).

    Parameters
    ----------
    origin : array_like, shape (3,)
        World point [m] that becomes ``(0, 0, 0)``.
    x_point : array_like, shape (3,)
        World point on the +X axis.
    plane_point : array_like, shape (3,)
        World point in the XY plane on the +Y side (``y > 0``).

    Returns
    -------
    Transform3D
        ``x_local = X0 + A · X_world`` with ``A`` rows ``e1, e2, e3``: ``e1 = (x_point −
        origin)/|…|``, ``e2`` the part of ``plane_point − origin`` perpendicular to ``e1``,
        ``e3 = e1 × e2``.

    Raises
    ------
    InputError
        A point is not 3 finite numbers.
    CollinearPointsError
        ``x_point`` coincides with ``origin``, or the three points are (nearly) collinear.
    """
    o, px, pp = _point(origin, "origin"), _point(x_point, "x_point"), _point(plane_point, "plane_point")
    a, b = px - o, pp - o
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    scale = max(np.max(np.abs([o, px, pp])), 1.0)
    if na <= 1e-12 * scale:
        raise CollinearPointsError("local frame: x_point coincides with origin")
    if nb <= 1e-12 * scale or np.linalg.norm(np.cross(a, b)) <= FRAME_TOL * na * nb:
        raise CollinearPointsError("local frame: origin, x_point and plane_point are (nearly) collinear")
    e1 = a / na
    e2 = b - e1 * (b @ e1)
    e2 /= np.linalg.norm(e2)
    return _frame_from_axes(e1, e2, o, "local frame (origin, +X point, +Y plane point)")


def up_from_points(bottom, top) -> np.ndarray:
    """Unit vertical ``(3,)`` from two picked points of a vertical edge (``bottom`` → ``top``).

    Raises CollinearPointsError when the points coincide.
    """
    b, t = _point(bottom, "bottom"), _point(top, "top")
    d = t - b
    n = np.linalg.norm(d)
    if n <= 1e-12 * max(np.max(np.abs([b, t])), 1.0):
        raise CollinearPointsError("vertical: the two points of the vertical edge coincide")
    return d / n


def levelled_frame(up, origin, x_point) -> Transform3D:
    """``local_from_world`` of a levelled frame: +Z along ``up``, +X towards ``x_point``.

    Parameters
    ----------
    up : array_like, shape (3,)
        The vertical in world coordinates (any length > 0): :func:`up_from_points` of a vertical
        edge, or :func:`engine.measurement.project_frame.mean_camera_up` of the photos.
    origin : array_like, shape (3,)
        World point [m] that becomes ``(0, 0, 0)``.
    x_point : array_like, shape (3,)
        World point giving +X: ``x_point − origin`` projected into the plane perpendicular to
        ``up`` (its height does not matter).

    Returns
    -------
    Transform3D
        Scale 1, right-handed; ``e3 = up/|up|``, ``e1`` the horizontal direction to ``x_point``,
        ``e2 = e3 × e1``.

    Raises
    ------
    DegenerateGeometryError
        ``up`` is zero.
    CollinearPointsError
        ``x_point − origin`` is (nearly) parallel to ``up`` (or zero).
    """
    u = _point(up, "up")
    o, px = _point(origin, "origin"), _point(x_point, "x_point")
    nu = np.linalg.norm(u)
    if not nu > 0:
        raise DegenerateGeometryError("levelled frame: the vertical vector is zero")
    e3 = u / nu
    a = px - o
    na = np.linalg.norm(a)
    h = a - e3 * (a @ e3)
    if na <= 1e-12 * max(np.max(np.abs([o, px])), 1.0) or np.linalg.norm(h) <= FRAME_TOL * na:
        raise CollinearPointsError("levelled frame: x_point coincides with origin or lies on the vertical "
                                   "through it")
    e1 = h / np.linalg.norm(h)
    return _frame_from_axes(e1, np.cross(e3, e1), o, "levelled frame (vertical, origin, +X point)")


def matrix4(T: Transform3D) -> np.ndarray:
    """Homogeneous 4 × 4 ``[[A, X0], [0, 0, 0, 1]]`` of a transformation (``x = A X + X0``)."""
    M = np.eye(4)
    M[:3, :3] = T.matrix
    M[:3, 3] = T.X0
    return M


def from_matrix4(M) -> Transform3D:
    """The similarity of a homogeneous 4 × 4 (inverse of :func:`matrix4`).

    Raises
    ------
    InputError
        Not a 4 × 4 of finite numbers with last row ``(0, 0, 0, 1)``, or its 3 × 3 part is not a
        positive scale times a rotation.
    """
    M = np.asarray(M, dtype=float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)) or not np.allclose(M[3], [0, 0, 0, 1]):
        raise InputError("<input>", None, "matrix", "expected a finite 4×4 with last row (0, 0, 0, 1)")
    A = M[:3, :3]
    m = float(np.cbrt(np.linalg.det(A)))
    if not m > 0:
        raise InputError("<input>", None, "matrix", "the 3×3 part has no positive scale")
    R = A / m
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-8):
        raise InputError("<input>", None, "matrix", "the 3×3 part is not a scaled rotation (not a similarity)")
    om, ph, ka = opk_from_matrix(R)
    R = matrix_from_opk(om, ph, ka)
    return similarity(R, M[:3, 3], m, method="4×4 matrix")
