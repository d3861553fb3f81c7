"""A manual image measurement: a position a user gave on a photo becomes an observation.

:func:`add_manual_measurement` checks the position against the photo, optionally refines it to
the centre of a circular target (:func:`engine.measurement.matching.circular_target_center`,
whose σ is kept, at least :data:`MIN_SIGMA_PX`), and adds the observation to the project by
the one merge rule of :func:`engine.io.control.merge_measurements` (policy ``replace``: a new
measurement of an (image, point) pair replaces the earlier one; the returned
:class:`ManualMeasurement` says so).  Predicting and measuring the point in the other photos is
:func:`engine.measurement.measure.measure_point`.

Pixels are ``(u, v)``: u right, v down, the centre of the top-left pixel at ``(0.5, 0.5)``
(docs/conventions.md); a position is inside a ``W × H`` photo when ``0 ≤ u ≤ W`` and
``0 ≤ v ≤ H``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ..errors import InputError
from .measure import MIN_SIGMA_PX

__all__ = ["ManualMethod", "ManualMeasurement", "MIN_SIGMA_PX", "next_point_id", "add_manual_measurement"]


class ManualMethod(StrEnum):
    """How a manual position is refined before it is stored."""

    NONE = "none"      #: kept as given
    LSM = "lsm"        #: kept as given (least-squares matching refines the *other* photos)
    CIRCLE = "circle"  #: moved to the centre of the circular target there


@dataclass
class ManualMeasurement:
    """What :func:`add_manual_measurement` stored.

    Attributes
    ----------
    image, point : str
        The (image, point) pair.
    uv : (2,) float64
        The stored position [px].
    sigma : (2,) float64
        Its σ [px].
    given_uv : (2,) float64
        The position as given [px] (before a circle refinement).
    new_point : bool
        The point was not in the project (added as a tie point).
    replaced : bool
        An earlier measurement of the pair was replaced.
    info : dict or None
        The circle operator's information (``radius``, ``contrast``, …) when refined.
    """

    image: str
    point: str
    uv: np.ndarray
    sigma: np.ndarray
    given_uv: np.ndarray
    new_point: bool
    replaced: bool
    info: dict | None = None


def next_point_id(project, prefix: str = "P") -> str:
    """The first of ``P1, P2, …`` (``prefix`` + number) that ``project.points`` does not hold."""
    n = 1
    while f"{prefix}{n}" in project.points:
        n += 1
    return f"{prefix}{n}"


def add_manual_measurement(project, image_id: str, uv, *, point_id: str | None = None, sigma_px: float = 0.5,
                           method: ManualMethod | str = ManualMethod.NONE, load=None,
                           radius_px_range=None) -> ManualMeasurement:
    """Store a manual measurement of a point in one photo (in place).

    Parameters
    ----------
    project : engine.project.Project
    image_id : str
        The photo measured in.
    uv : (2,) array_like
        The position [px] (u right, v down).
    point_id : str, optional
        The point measured; None or ``""`` = a new id (:func:`next_point_id`).
    sigma_px : float
        σ [px] of a position kept as given (both axes); > 0.
    method : ManualMethod or str
        ``"circle"`` refines the position to the circular target's centre (its σ, at least
        :data:`MIN_SIGMA_PX`); ``"none"`` and ``"lsm"`` keep it.
    load : callable, optional
        ``load(image id) -> (H, W)`` grey values (:meth:`engine.workflows.photos.Photos.grey`);
        needed for ``"circle"`` only.
    radius_px_range : (2,) float, optional
        ``(r_min, r_max)`` [px] of the circular target (default: the one of
        :func:`engine.measurement.measure.measure_point`).

    Returns
    -------
    ManualMeasurement

    Raises
    ------
    InputError
        Unknown image, a position that is not finite or outside the photo, a σ that is not
        positive, an unknown method (field ``image``, ``uv``, ``sigma_px``, ``method``).
    engine.measurement.matching.TargetNotFoundError
        ``"circle"`` finds no target there (a :class:`~engine.errors.DegenerateGeometryError`).
    """
    from ..io.control import merge_measurements
    from ..project import Observation

    if image_id not in project.images:
        raise InputError(image_id, None, "image", f"unknown image {image_id!r}")
    try:
        method = ManualMethod(method)
    except ValueError:
        raise InputError("<options>", None, "method",
                         f"{method!r}: expected one of {', '.join(m.value for m in ManualMethod)}") from None
    try:
        s_px = float(sigma_px)
    except (TypeError, ValueError):
        s_px = math.nan
    if not (math.isfinite(s_px) and s_px > 0):
        raise InputError("<options>", None, "sigma_px", f"{sigma_px!r} is not a positive number")
    cam = project.camera_of(image_id)
    given = np.asarray(uv, float).reshape(2)
    if not np.all(np.isfinite(given)):
        raise InputError(image_id, None, "uv", f"({given[0]}, {given[1]}) is not a finite position")
    if not (0 <= given[0] <= cam.width and 0 <= given[1] <= cam.height):
        raise InputError(image_id, None, "uv", f"({given[0]:.1f}, {given[1]:.1f}) is outside the "
                                               f"{cam.width}x{cam.height} photo")
    pid = point_id or next_point_id(project)
    new_point = pid not in project.points
    out_uv, sigma, info = given.copy(), np.full(2, s_px), None
    if method is ManualMethod.CIRCLE:
        if load is None:
            raise InputError("<options>", None, "load", "the circle refinement needs the photo (load)")
        from .matching import circular_target_center
        if radius_px_range is None:
            from ..options import param_default
            from .measure import measure_point
            radius_px_range = param_default(measure_point, "radius_px_range")
        c_uv, std, info = circular_target_center(load(image_id), given, tuple(radius_px_range))
        out_uv = np.asarray(c_uv, float).reshape(2)
        sigma = np.maximum(np.asarray(std, float).reshape(2), MIN_SIGMA_PX)
    merged = merge_measurements(project, [Observation(image_id, pid, out_uv.copy(), sigma.copy())], "replace")
    return ManualMeasurement(image_id, pid, out_uv, sigma, given, new_point, merged.replaced > 0, info)
