"""The result of :func:`engine.adjustment.bundle.bundle_adjust` (:class:`BundleResult`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .options import Datum

__all__ = ["BundleResult", "SolveInfo", "IMAGE_ANGLE_KEYS"]

#: the keys of ``BundleResult.images[id]`` that hold angles: radians in memory, written by
#: :meth:`BundleResult.to_dict` as ``<key>_deg`` in degrees (``omega_deg`` … ``skappa_deg``)
IMAGE_ANGLE_KEYS = ("omega", "phi", "kappa", "somega", "sphi", "skappa")


@dataclass
class SolveInfo:
    """How a Levenberg-Marquardt run of :func:`engine.adjustment.bundle.solve` ended.

    Attributes
    ----------
    iterations : int
        Iterations made.
    converged : bool
        Whether the tolerance was met.
    reason : str
        Why it stopped.
    initial_cost, final_cost : float
        ½ Σ ρ of the whitened residuals before and after.
    seconds : float
        Wall time [s].
    """

    iterations: int
    converged: bool
    reason: str
    initial_cost: float
    final_cost: float
    seconds: float


@dataclass
class BundleResult(SolveInfo):
    """Result of :func:`engine.adjustment.bundle.bundle_adjust`.

    Angles are in radians; :meth:`to_dict` gives the JSON form, with the angles in degrees
    under ``*_deg`` keys (docs/conventions.md).  Lengths in metres, image residuals in pixels;
    residuals are computed − observed.

    Attributes
    ----------
    iterations, converged, reason, initial_cost, final_cost, seconds
        Of the last adjustment (:class:`SolveInfo`).
    sigma0 : float or None
        A-posteriori σ0 = √(vᵀPv / r) (None when the redundancy is 0).
    redundancy : int
        r = observations − unknowns + datum defect.
    n_observations, n_unknowns : int
        Counted as in ``redundancy`` (image coordinates count 2 per point).
    datum : Datum
        The datum used (``auto`` resolved).
    images : dict
        Image id → ``{"X0", "Y0", "Z0"}`` [m], ``{"omega", "phi", "kappa"}`` [rad] and, with
        covariances, ``{"sX0", "sY0", "sZ0"}`` [m] and ``{"somega", "sphi", "skappa"}`` [rad].
    cameras : dict
        Camera id → every IO parameter (``f, cx, cy, b1, b2`` [px], ``k1 … p2``),
        ``"estimated"`` (names) and ``"std"`` (name → σ).
    points : dict
        Point id → ``{"X", "Y", "Z"}`` [m], ``"role"``, ``"fixed"`` (fixed control) or
        ``{"sX", "sY", "sZ"}`` [m] and ``"cov"`` (3 × 3 [m²]).
    control : list of dict
        Per control point ``{"point", "vX", "vY", "vZ", "fixed"}``: adjusted − given [m]
        (None for an axis that was not surveyed).
    check : list of dict
        Per check point ``{"point", "rays", "X", "Y", "Z", "dX", "dY", "dZ"}``: intersected
        with the adjusted orientation − given [m].
    control_rmse, check_rmse : list of 3 float, or None
        RMSE in X, Y, Z [m] (control: of the weighted points).
    image_rms : dict
        Image id → ``{"n", "rms_px"}``.
    residuals : list of dict
        Per image observation ``{"image", "point", "vx", "vy"}`` [px]; with data snooping also
        ``"wx", "wy"`` (w-test) and ``"rx", "ry"`` (redundancy numbers).
    blunders : list of dict
        ``{"image", "point", "w", "line"}`` with |w| > ``w_critical``, largest first.
    removed : list of dict
        The observations ``remove_blunders`` removed, in order.
    io_correlation : dict
        Camera id → ``{"params", "matrix"}`` (correlations of the estimated IO parameters).
    warnings : list of str
    lever_arm : dict
        Camera id → lever arm (3,) [m] (and ``"<id>_std"`` when estimated), with GNSS only.
    """

    sigma0: float | None
    redundancy: int
    n_observations: int
    n_unknowns: int
    datum: Datum
    images: dict
    cameras: dict
    points: dict
    control: list
    check: list
    control_rmse: list | None
    check_rmse: list | None
    image_rms: dict
    residuals: list
    blunders: list
    removed: list
    io_correlation: dict
    warnings: list
    lever_arm: dict

    def to_dict(self) -> dict:
        """JSON-ready dict: the attributes, with the image angles as ``<key>_deg`` in degrees
        (``omega_deg``, ``phi_deg``, ``kappa_deg``, ``somega_deg``, …), ``datum`` a string, and
        ``control`` and ``check`` holding ``residuals`` and ``rmse`` [X, Y, Z]."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["datum"] = str(self.datum)
        d["images"] = {iid: _image_json(e) for iid, e in self.images.items()}
        d["control"] = {"residuals": d.pop("control"), "rmse": d.pop("control_rmse")}
        d["check"] = {"residuals": d.pop("check"), "rmse": d.pop("check_rmse")}
        return d


def _image_json(e: dict) -> dict:
    """One image of ``BundleResult.images`` with its angles as ``<key>_deg`` in degrees."""
    return {(k + "_deg" if k in IMAGE_ANGLE_KEYS else k): (math.degrees(v) if k in IMAGE_ANGLE_KEYS else v)
            for k, v in e.items()}
