"""The result of :func:`engine.adjustment.bundle.bundle_adjust` (:class:`BundleResult`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .options import Datum

__all__ = ["BundleResult", "SolveInfo", "IMAGE_ANGLE_KEYS", "point_covariance"]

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
    joint_covariance : engine.adjustment.bundle.statistics.JointCovariance or None
        What :meth:`points_covariance` needs (the reduced covariance and the Schur coupling),
        kept by the adjustment when it computed covariances for at most
        ``JOINT_COVARIANCE_MAX_UNKNOWNS`` camera-side unknowns; None otherwise and for a result
        read back by :meth:`from_dict` (it is not part of :meth:`to_dict`).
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
    joint_covariance: object = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready dict: the attributes, with the image angles as ``<key>_deg`` in degrees
        (``omega_deg``, ``phi_deg``, ``kappa_deg``, ``somega_deg``, …), ``datum`` a string, and
        ``control`` and ``check`` holding ``residuals`` and ``rmse`` [X, Y, Z]."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "joint_covariance"}
        d["datum"] = str(self.datum)
        d["images"] = {iid: _image_json(e) for iid, e in self.images.items()}
        d["control"] = {"residuals": d.pop("control"), "rmse": d.pop("control_rmse")}
        d["check"] = {"residuals": d.pop("check"), "rmse": d.pop("check_rmse")}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "BundleResult":
        """The result of its :meth:`to_dict` (also after a JSON round trip: angles back to
        radians, ``null`` coordinates as NaN).  Keys a stored result lacks get empty values
        (0, None, empty lists and dicts).

        Raises
        ------
        InputError
            ``datum`` is not a :class:`Datum`.
        """
        from ...options import enum_option
        control, check = d.get("control") or {}, d.get("check") or {}
        if not isinstance(control, dict):  # a result of its own fields, not of to_dict()
            control = {"residuals": control, "rmse": d.get("control_rmse")}
        if not isinstance(check, dict):
            check = {"residuals": check, "rmse": d.get("check_rmse")}
        kw = {k: d.get(k, default) for k, default in _EMPTY.items()}
        kw.update(datum=enum_option(Datum, d.get("datum", Datum.AUTO), "bundle result", "datum"),
                  images={iid: _image_radians(e) for iid, e in (d.get("images") or {}).items()},
                  control=list(control.get("residuals") or []), control_rmse=control.get("rmse"),
                  check=list(check.get("residuals") or []), check_rmse=check.get("rmse"))
        for k in ("cameras", "points", "image_rms", "io_correlation", "lever_arm"):
            kw[k] = dict(kw[k] or {})
        for k in ("residuals", "blunders", "removed", "warnings"):
            kw[k] = list(kw[k] or [])
        return cls(**kw)

    # ------------------------------------------------------------------ adjusted values
    def image_orientations(self, project=None) -> dict:
        """``{image id: (R (3, 3) world_from_photo, X0 (3,) [m])}`` of the adjusted images.

        With ``project`` (:class:`engine.project.Project`) its oriented images that the result
        does not hold come first, with their own orientation
        (:meth:`engine.project.Project.image_orientations`).
        """
        from ...geometry.rotation import matrix_from_opk
        out = project.image_orientations() if project is not None else {}
        for iid, e in self.images.items():
            try:
                X0 = np.array([e["X0"], e["Y0"], e["Z0"]], dtype=float)
                R = matrix_from_opk(float(e["omega"]), float(e["phi"]), float(e["kappa"]))
            except (KeyError, TypeError):
                continue
            out[iid] = (R, X0)
        return out

    def point_coordinates(self, project=None) -> dict:
        """``{point id: (3,) XYZ [m]}`` of the adjusted points with finite coordinates.

        With ``project`` its points with finite coordinates come first
        (:meth:`engine.project.Project.point_coordinates`), replaced by the adjusted ones.
        """
        out = project.point_coordinates() if project is not None else {}
        for pid, e in self.points.items():
            xyz = np.array([_num(e.get("X")), _num(e.get("Y")), _num(e.get("Z"))], dtype=float)
            if np.all(np.isfinite(xyz)):
                out[pid] = xyz
        return out

    def point_covariance(self, point_id: str):
        """The 3 × 3 covariance [m²] of an adjusted point (:func:`point_covariance`), or None."""
        e = self.points.get(point_id)
        return None if e is None else point_covariance(e)

    def points_covariance(self, ids):
        """The joint covariance ``(3k, 3k)`` [m²] of the adjusted points ``ids`` (k ids; rows and
        columns X, Y, Z of the first point, then of the second, …), cross-covariances included,
        or None when the result does not hold it (:attr:`joint_covariance`).

        Its diagonal 3 × 3 blocks equal :meth:`point_covariance`; a fixed point has zero rows.

        Raises
        ------
        KeyError
            An id the adjustment does not hold.
        """
        if self.joint_covariance is None:
            return None
        return self.joint_covariance(ids)

    def adjusted_camera(self, camera):
        """``camera`` (:class:`engine.geometry.camera.Camera`) with this result's adjusted IO
        parameters (unchanged when the result does not hold the camera)."""
        from ...geometry.camera import IO_PARAMS
        e = self.cameras.get(camera.id)
        if not e:
            return camera
        return replace(camera, **{k: float(e[k]) for k in IO_PARAMS if e.get(k) is not None})

    def camera_of(self, project, image_id: str):
        """The adjusted camera of image ``image_id`` of ``project`` (:meth:`adjusted_camera`)."""
        return self.adjusted_camera(project.camera_of(image_id))


def point_covariance(entry: dict):
    """The 3 × 3 covariance [m²] of one point of ``BundleResult.points`` (or its ``to_dict()``).

    The full ``"cov"`` (3 × 3, or the upper triangle ``xx xy xz yy yz zz``) when the result
    holds it, else the diagonal of ``sX, sY, sZ``; None for a fixed point or a point without
    (finite) precision.
    """
    if entry.get("fixed"):
        return None
    cov = entry.get("cov")
    if cov is not None:
        C = np.asarray(cov, dtype=float)
        if C.shape == (6,):
            xx, xy, xz, yy, yz, zz = C
            C = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        if C.shape == (3, 3) and np.all(np.isfinite(C)):
            return C
    s = [entry.get(k) for k in ("sX", "sY", "sZ")]
    if any(v is None for v in s):
        return None
    s = np.asarray(s, dtype=float)
    return np.diag(s ** 2) if np.all(np.isfinite(s)) else None


#: the value of a field that a stored result lacks (:meth:`BundleResult.from_dict`)
_EMPTY = {"iterations": 0, "converged": False, "reason": "", "initial_cost": math.nan, "final_cost": math.nan,
          "seconds": 0.0, "sigma0": None, "redundancy": 0, "n_observations": 0, "n_unknowns": 0, "cameras": {},
          "points": {}, "image_rms": {}, "residuals": [], "blunders": [], "removed": [], "io_correlation": {},
          "warnings": [], "lever_arm": {}}


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _image_json(e: dict) -> dict:
    """One image of ``BundleResult.images`` with its angles as ``<key>_deg`` in degrees."""
    return {(k + "_deg" if k in IMAGE_ANGLE_KEYS else k): (math.degrees(v) if k in IMAGE_ANGLE_KEYS else v)
            for k, v in e.items()}


def _image_radians(e: dict) -> dict:
    """Inverse of :func:`_image_json`: ``<key>_deg`` in degrees back to ``<key>`` in radians."""
    out = {}
    for k, v in e.items():
        base = k[:-4] if k.endswith("_deg") else None
        if base in IMAGE_ANGLE_KEYS:
            out[base] = None if v is None else math.radians(v)
        else:
            out[k] = v
    return out
