"""Distances and point coordinates with their σ from a bundle adjustment.

A distance ``d = |X_b − X_a|`` between two adjusted points has the variance (first-order
propagation, ``u = (X_b − X_a)/d``)::

    σ_d² = J C Jᵀ,   J = [−uᵀ, uᵀ],   C = [[C_aa, C_ab], [C_ba, C_bb]]
         = uᵀ C_aa u + uᵀ C_bb u − 2 uᵀ C_ab u

with the *joint* 6 × 6 covariance ``C`` of the two points
(:meth:`engine.adjustment.bundle.result.BundleResult.points_covariance`).  In a free network (no
control: SfM, a heritage block with scale bars) the points' separate 3 × 3 covariances are
dominated by the datum (the whole block shifts and turns together), which is common to
neighbouring points and cancels in their distance: dropping ``C_ab`` overstates σ_d, often by
a large factor (tests/test_distance_sigma.py shows it against a Monte Carlo of the adjustment).
Both numbers are returned: ``sigma`` (joint) and ``sigma_independent`` (cross term dropped),
the latter for results that do not hold the joint covariance (read back from JSON).

Scale: a distance is only a length when the frame has a known scale
(:func:`engine.measurement.project_frame.has_scale`); with a similarity ``local_from_world``
of scale ``m`` (a scale given after the bundle) distance and σ are multiplied by ``m``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import CollinearPointsError, InputError

__all__ = ["DistanceMeasurement", "PointMeasurement", "distance_with_sigma", "point_with_sigma"]


@dataclass
class DistanceMeasurement:
    """A distance between two adjusted points and its precision.

    Attributes
    ----------
    a, b : str
        Point ids.
    distance : float
        ``|X_b − X_a|`` [m] (× the scale of ``local_from_world`` when given).
    sigma : float or None
        σ [m] from the joint 6 × 6 covariance (cross-covariance included); None when the result
        does not hold the joint covariance, or a point is fixed and the other has no σ.
    sigma_independent : float or None
        σ [m] from the separate 3 × 3 covariances (cross term dropped); None without them.
    vector : ndarray, shape (3,)
        ``X_b − X_a`` [m] in the output frame.
    """

    a: str
    b: str
    distance: float
    sigma: float | None
    sigma_independent: float | None
    vector: np.ndarray

    def to_dict(self) -> dict:
        return {"a": self.a, "b": self.b, "distance": float(self.distance),
                "sigma": None if self.sigma is None else float(self.sigma),
                "sigma_independent": None if self.sigma_independent is None else float(self.sigma_independent),
                "vector": [float(v) for v in self.vector]}


@dataclass
class PointMeasurement:
    """Adjusted coordinates ``XYZ (3,)`` [m] of a point, its covariance ``cov (3, 3)`` [m²] and
    ``sigma (3,)`` [m] (both None for a fixed point or without precision), in the output frame."""

    id: str
    XYZ: np.ndarray
    cov: np.ndarray | None
    sigma: np.ndarray | None

    def to_dict(self) -> dict:
        return {"id": self.id, "XYZ": [float(v) for v in self.XYZ],
                "sigma": None if self.sigma is None else [float(v) for v in self.sigma]}


def _frame(local_from_world):
    """(apply, rotation·scale A, scale m) of the output frame (identity when None)."""
    if local_from_world is None:
        return (lambda X: X), np.eye(3), 1.0
    T = local_from_world
    if getattr(T, "kind", None) != "similarity" or T.m is None:
        raise InputError("<input>", None, "local_from_world", "expected a similarity Transform3D")
    return T.apply, np.asarray(T.matrix, float), float(T.m)


def _xyz(result, pid: str, name: str) -> np.ndarray:
    e = result.points.get(pid) if isinstance(pid, str) else None
    if e is None:
        raise InputError("<bundle result>", None, name, f"no adjusted point {pid!r}")
    X = np.array([e.get(k) if e.get(k) is not None else np.nan for k in ("X", "Y", "Z")], dtype=float)
    if not np.all(np.isfinite(X)):
        raise InputError("<bundle result>", None, name, f"point {pid!r} has no finite adjusted coordinates")
    return X


def point_with_sigma(result, pid: str, local_from_world=None) -> PointMeasurement:
    """Adjusted coordinates and covariance of one point (optionally in a local frame).

    Parameters
    ----------
    result : BundleResult
    pid : str
    local_from_world : Transform3D, optional
        A similarity ``x = X0 + m A X``: coordinates transformed, covariance ``m² A C Aᵀ``.

    Raises
    ------
    InputError
        The result holds no such point (or it has no finite coordinates).
    """
    apply, A, _ = _frame(local_from_world)
    X = _xyz(result, pid, "point")
    C = result.point_covariance(pid)
    if C is not None:
        C = A @ C @ A.T
    return PointMeasurement(pid, apply(X), C, None if C is None else np.sqrt(np.maximum(np.diag(C), 0.0)))


def distance_with_sigma(result, a: str, b: str, local_from_world=None) -> DistanceMeasurement:
    """Distance between two adjusted points and its σ from their joint covariance.

    Parameters
    ----------
    result : BundleResult
        Of :func:`engine.adjustment.bundle.bundle_adjust` (with covariances).
    a, b : str
        Point ids of the adjustment.
    local_from_world : Transform3D, optional
        A similarity into the output frame; its scale ``m`` multiplies distance and σ.

    Returns
    -------
    DistanceMeasurement
        ``sigma`` from the 6 × 6 covariance (module docstring), ``sigma_independent`` with the
        cross-covariance dropped.

    Raises
    ------
    InputError
        An unknown point, or a point without finite coordinates.
    CollinearPointsError
        The two points coincide (the direction of the distance is undefined).
    """
    apply, _, m = _frame(local_from_world)
    Xa, Xb = _xyz(result, a, "a"), _xyz(result, b, "b")
    v = Xb - Xa
    d = float(np.linalg.norm(v))
    if d <= 1e-12 * max(float(np.max(np.abs([Xa, Xb]))), 1.0):
        raise CollinearPointsError(f"distance {a!r}–{b!r}: the two points coincide")
    u = v / d
    J = np.r_[-u, u]
    fixed = [bool(result.points[p].get("fixed")) for p in (a, b)]
    Ca, Cb = result.point_covariance(a), result.point_covariance(b)
    blocks = [np.zeros((3, 3)) if f else C for f, C in zip(fixed, (Ca, Cb))]
    s_ind = None
    if all(B is not None for B in blocks):
        s_ind = m * float(np.sqrt(max(u @ blocks[0] @ u + u @ blocks[1] @ u, 0.0)))
    s_joint = None
    C6 = result.points_covariance([a, b])
    if C6 is not None:
        s_joint = m * float(np.sqrt(max(J @ C6 @ J, 0.0)))
    return DistanceMeasurement(a, b, m * d, s_joint, s_ind, apply(Xb) - apply(Xa))
