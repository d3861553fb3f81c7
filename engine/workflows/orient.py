"""The orientation workflow: one chain per method for every front end, one typed result.

:func:`orient_project` orients a project with one :class:`OrientMethod`; :func:`orient_photos`
runs structure from motion on photo files and georeferences the block.  The command line
(``pglab resection|dlt|intersect|model --absolute|sfm``), the add-on's ``pglab.orient``, the
sample pipeline and the benchmarks call these and only print / store what comes back.

Methods
-------
``resection``     :func:`engine.orientation.resection.resect_image` per photo (its control points);
                  then the tie points seen in ≥ 2 oriented photos are intersected.
``dlt``           :func:`engine.orientation.dlt.dlt` per photo on raw pixels relative to the
                  image centre (the DLT absorbs the principal point; distortion is not modelled);
                  the exterior orientation of its decomposition is kept.
``stepwise``      relative orientation of the pair ``left``/``right`` → model → absolute
                  orientation on the control (and check) points of the model.
``bundle``        :func:`engine.adjustment.bundle.bundle_adjust` with ``OrientOptions.bundle``.
``sfm``           :func:`orient_photos`: :func:`engine.sfm.reconstruction.run_sfm`, then the
                  georeferencing policy (:class:`GeoreferencePolicy`).
``georeference``  the georeferencing step alone, on an oriented (e.g. SfM) project: similarity
                  to the control, then the bundle with the control as weighted observations
                  (``OrientOptions.georeference_bundle``); or the GNSS positions of the photos.

Georeferencing policies (``OrientOptions.georeference``)
--------------------------------------------------------
``none``      the free SfM frame (arbitrary origin, orientation and scale).
``auto``      the control points of the given project measured in the photos when there are at
              least :data:`MIN_CONTROL_POINTS` of them, else the free frame with a warning.
``control``   those control points (fewer is an error).
``gcp_list``  an ODM/OpenSfM ``gcp_list.txt`` (``gcp_file``; WGS84 becomes UTM).
``exif_gps``  the photos' EXIF GPS positions (local east-north-up frame).
``geo_txt``   the camera positions of an ODM ``geo.txt`` (``geo_file``; UTM).

Result
------
:class:`OrientationResult`, the same for every method: the oriented project, σ0, redundancy,
control / check RMSE [X, Y, Z] (m), image residual rows in **pixels** with
``v = computed − observed``, u right / v down (resection, DLT and relative orientation work in
photo coordinates, x right / y up: their rows are turned into pixel rows here, once), point
residual rows (m: adjusted − given for control, estimated − surveyed for check points),
warnings, counts, the final bundle and the method's own typed detail.

Progress goes through :mod:`engine.progress` (stages get :func:`engine.progress.scaled` views
of the caller's callback); a callback returning False raises :class:`engine.errors.Cancelled`.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from enum import StrEnum

from ..errors import DegenerateGeometryError, InputError, TooFewPointsError
from ..progress import report, scaled
from ..options import enum_option, option_default, options_error
from ..sfm.options import SfMOptions

__all__ = ["OrientMethod", "GeoreferencePolicy", "RelativeMethod", "AbsoluteKind", "OrientOptions",
           "ImageResidual", "PointResidual", "PerImageDetail", "StepwiseDetail", "GeoreferenceDetail",
           "SfMDetail", "OrientationResult", "orient_project", "orient_photos", "stereo_model", "add_control",
           "parse_self_calibrate", "METHOD_DESCRIPTIONS", "MIN_CONTROL_POINTS", "option_default"]

#: control points (not check points) measured in the photos needed to georeference
MIN_CONTROL_POINTS = 3


class OrientMethod(StrEnum):
    """Orientation methods of :func:`orient_project`."""

    RESECTION = "resection"
    DLT = "dlt"
    STEPWISE = "stepwise"
    SFM = "sfm"
    BUNDLE = "bundle"
    GEOREFERENCE = "georeference"


#: one line per method (front ends' help texts)
METHOD_DESCRIPTIONS = {
    OrientMethod.RESECTION: "Space resection of each photo from its control points",
    OrientMethod.DLT: "Direct linear transformation per photo (≥ 6 non-coplanar control points)",
    OrientMethod.STEPWISE: "Relative + absolute orientation of the pair Left/Right",
    OrientMethod.SFM: "Structure from motion (pycolmap), georeferenced to the control points",
    OrientMethod.BUNDLE: "Bundle block adjustment of all photos",
    OrientMethod.GEOREFERENCE: "Similarity + control bundle of an oriented block to its control points",
}


class GeoreferencePolicy(StrEnum):
    """How an SfM block is brought into an object frame (see the module docstring)."""

    NONE = "none"
    AUTO = "auto"
    CONTROL = "control"
    GCP_LIST = "gcp_list"
    EXIF_GPS = "exif_gps"
    GEO_TXT = "geo_txt"


class RelativeMethod(StrEnum):
    """Parametrisation of the relative orientation (stepwise)."""

    DEPENDENT = "dependent"
    INDEPENDENT = "independent"


class AbsoluteKind(StrEnum):
    """Transformation of the absolute orientation (stepwise)."""

    SIMILARITY = "similarity"
    AFFINE9 = "affine9"


def _bad(field: str, problem: str):
    """The error of a bad :class:`OrientOptions` field (``<options>: field: problem``)."""
    return options_error("options", field, problem)


def _enum(enum_cls, value, field: str):
    return enum_option(enum_cls, value, "options", field)


def _default_bundle_options():
    from ..adjustment.bundle import BundleOptions
    return BundleOptions()


def parse_self_calibrate(text: str, source: str = "self_calibrate") -> tuple:
    """``"f, cx,cy"`` → ``("f", "cx", "cy")``; unknown names raise ``InputError(source, …)``."""
    from ..geometry.camera import IO_PARAMS
    names = tuple(n.strip() for n in (text or "").split(",") if n.strip())
    bad = [n for n in names if n not in IO_PARAMS]
    if bad:
        raise InputError(source, None, "parameter",
                         f"unknown {', '.join(bad)} (expected some of {', '.join(IO_PARAMS)})")
    return names


# ============================================================================ options
@dataclass
class OrientOptions:
    """Options of :func:`orient_project` / :func:`orient_photos` (the one table of defaults).

    Each method reads the fields of its own group; :meth:`validate` checks them all.
    """

    # ---- resection / DLT
    images: tuple = ()                  # photos to orient; empty: every photo with measured control
    roles: tuple = ("control",)         # point roles used as control by resection and DLT
    use_initial: bool = True            # resection: start from the photo's own orientation if it has one
    intersect_ties: bool = True         # resection / DLT: then intersect the tie points seen in ≥ 2 photos
    # ---- stepwise
    left: str = ""                      # left photo of the stereo pair
    right: str = ""                     # right photo of the stereo pair
    relative_method: RelativeMethod = RelativeMethod.DEPENDENT  # relative orientation parameters
    bx: float = 1.0                     # fixed base component (model scale, model units)
    absolute_kind: AbsoluteKind = AbsoluteKind.SIMILARITY  # transformation model → object
    # ---- bundle (method bundle, and the bundle after georeferencing)
    bundle: object = field(default_factory=_default_bundle_options)  # engine.adjustment.bundle.BundleOptions
    # ---- structure from motion
    sfm: SfMOptions = field(default_factory=SfMOptions)  # features, matching, mapping, SfM bundle
    # ---- georeferencing (sfm, georeference)
    georeference: GeoreferencePolicy = GeoreferencePolicy.AUTO  # see GeoreferencePolicy
    gcp_file: str | None = None         # gcp_list policy: the ODM/OpenSfM gcp_list.txt
    geo_file: str | None = None         # geo_txt policy: the ODM geo.txt
    check_ids: tuple = ()               # gcp_list policy: GCP names used as check points only
    control_sigma_m: float = 0.01       # m, σ of control coordinates that carry no σ of their own
    georeference_bundle: bool = True    # False: stop after the similarity (no control / GNSS bundle)

    def validate(self, method=None, project=None) -> "OrientOptions":
        """Check the fields (choices become their enums); with ``method`` / ``project`` also
        what that method needs from them.  Returns ``self``.

        Raises
        ------
        InputError
            ``<options>: <field>: <problem>`` naming the first bad field.
        """
        if isinstance(self.images, str) or not all(isinstance(i, str) for i in self.images):
            raise _bad("images", "must be a sequence of image ids")
        self.images = tuple(i for i in self.images if i)
        if isinstance(self.roles, str) or not self.roles:
            raise _bad("roles", "must be a non-empty sequence of point roles")
        bad = [r for r in self.roles if r not in ("control", "check", "tie")]
        if bad:
            raise _bad("roles", f"unknown role(s) {', '.join(map(str, bad))} (control, check, tie)")
        self.roles = tuple(self.roles)
        self.relative_method = _enum(RelativeMethod, self.relative_method, "relative_method")
        self.absolute_kind = _enum(AbsoluteKind, self.absolute_kind, "absolute_kind")
        if not (isinstance(self.bx, (int, float)) and math.isfinite(self.bx) and self.bx != 0):
            raise _bad("bx", f"must be a finite non-zero number, got {self.bx!r}")
        from ..adjustment.bundle import BundleOptions
        if not isinstance(self.bundle, BundleOptions):
            raise _bad("bundle", f"must be an engine.adjustment.bundle.BundleOptions, got {type(self.bundle).__name__}")
        if callable(getattr(self.bundle, "validate", None)):
            self.bundle.validate()
        if not isinstance(self.sfm, SfMOptions):
            raise _bad("sfm", f"must be an engine.sfm.options.SfMOptions, got {type(self.sfm).__name__}")
        self.sfm.validate()
        self.georeference = _enum(GeoreferencePolicy, self.georeference, "georeference")
        if isinstance(self.check_ids, str):
            raise _bad("check_ids", "must be a sequence of point ids, not a string")
        self.check_ids = tuple(str(c) for c in self.check_ids)
        if not (isinstance(self.control_sigma_m, (int, float)) and self.control_sigma_m > 0):
            raise _bad("control_sigma_m", f"must be a positive number of metres, got {self.control_sigma_m!r}")
        if self.georeference == GeoreferencePolicy.GCP_LIST and not self.gcp_file:
            raise _bad("gcp_file", "the gcp_list policy needs a gcp_list.txt")
        if self.georeference == GeoreferencePolicy.GEO_TXT and not self.geo_file:
            raise _bad("geo_file", "the geo_txt policy needs a geo.txt")
        if method is not None:
            method = _enum(OrientMethod, method, "method")
            if method == OrientMethod.GEOREFERENCE and self.georeference == GeoreferencePolicy.NONE:
                raise _bad("georeference", "the georeference method needs a policy other than none")
        if project is not None and method in (OrientMethod.RESECTION, OrientMethod.DLT):
            for iid in self.images:
                if iid not in project.images:
                    raise _bad("images", f"unknown image {iid!r}")
        if project is not None and method == OrientMethod.STEPWISE:
            for name in ("left", "right"):
                iid = getattr(self, name)
                if not iid:
                    raise _bad(name, "choose the left and right photo of the pair")
                if iid not in project.images:
                    raise _bad(name, f"unknown image {iid!r} (choose Left and Right photos)")
            if self.left == self.right:
                raise _bad("right", "left and right photo are the same")
        return self


# ============================================================================ result
@dataclass
class ImageResidual:
    """One image residual, pixels: ``v = computed − observed``, ``vx`` along u (right), ``vy``
    along v (down)."""

    image: str
    point: str
    vx: float
    vy: float

    def to_dict(self) -> dict:
        return {"image": self.image, "point": self.point, "vx": self.vx, "vy": self.vy}


@dataclass
class PointResidual:
    """One object-space residual (m): adjusted − given (``kind="control"``) or estimated −
    surveyed (``kind="check"``)."""

    point: str
    kind: str
    vX: float
    vY: float
    vZ: float

    def to_dict(self) -> dict:
        return {"point": self.point, "kind": self.kind, "vX": self.vX, "vY": self.vY, "vZ": self.vZ}


@dataclass
class PerImageDetail:
    """Detail of ``resection`` / ``dlt``: the engine result per photo.

    Attributes
    ----------
    results : dict
        Image id → :class:`~engine.orientation.resection.ResectionResult` or
        :class:`~engine.orientation.dlt.DLTResult` (residuals in photo units, x right / y up).
    principal_point_px : dict
        DLT only: image id → ``(cx, cy)`` pixels of the decomposition's principal point.
    tie_points_intersected : int
    """

    results: dict
    principal_point_px: dict = field(default_factory=dict)
    tie_points_intersected: int = 0

    def to_dict(self) -> dict:
        images = {}
        for iid, r in self.results.items():
            d = r.to_dict()
            if iid in self.principal_point_px:
                d["cx_px"], d["cy_px"] = (float(v) for v in self.principal_point_px[iid])
            images[iid] = d
        return {"images": images, "tie_points_intersected": self.tie_points_intersected}


@dataclass
class StepwiseDetail:
    """Detail of ``stepwise``: relative orientation, model, absolute orientation, oriented model."""

    relative: object   # engine.orientation.relative_orientation.RelativeOrientationResult
    model: object      # engine.orientation.model.StereoModel
    absolute: object   # engine.orientation.absolute_orientation.AbsoluteOrientationResult
    oriented: object   # engine.orientation.absolute_orientation.OrientedModel

    def to_dict(self) -> dict:
        return {"relative_orientation": self.relative.to_dict(), "model": self.model.to_dict(),
                "absolute": self.oriented.to_dict(), "sigma0_relative_px": self.relative.sigma0}


@dataclass
class GeoreferenceDetail:
    """The georeferencing step: the policy applied and the engine's result.

    ``result`` is a :class:`~engine.sfm.reconstruction.GeoreferenceResult` (control policies)
    or a :class:`~engine.sfm.gps.GpsGeoreferenceResult` (GNSS policies); ``crs`` the object
    frame when known (``"WGS84 UTM 33N"``, the gcp file's projection, …).
    """

    policy: GeoreferencePolicy
    result: object
    crs: str | None = None

    def to_dict(self) -> dict:
        d = self.result.to_dict()
        d.pop("bundle", None)  # the final bundle is OrientationResult.bundle
        return {"policy": str(self.policy), "crs": self.crs, **d}


@dataclass
class SfMDetail:
    """Detail of ``sfm``: the :class:`~engine.sfm.reconstruction.SfMResult` and the georeferencing."""

    sfm: object
    georeference: GeoreferenceDetail | None = None

    def to_dict(self) -> dict:
        d = self.sfm.to_dict()
        b = self.sfm.bundle
        d["bundle"] = None if b is None else {"sigma0": b.sigma0, "redundancy": b.redundancy,
                                              "iterations": b.iterations, "datum": b.datum}
        return {"sfm": d, "georeference": None if self.georeference is None else self.georeference.to_dict()}


def _finite_list(v):
    if v is None:
        return None
    return [None if (x is None or not math.isfinite(float(x))) else float(x) for x in v]


@dataclass
class OrientationResult:
    """Result of every orientation method (see the module docstring).

    Attributes
    ----------
    method : OrientMethod
    project : Project
        The oriented project (the input modified in place; a new project for ``sfm``).
    sigma0 : float or None
        A-posteriori σ0 (unit ``sigma0_unit``): pooled over the photos for resection / DLT, the
        absolute orientation's for stepwise, the (last) bundle's otherwise.
    sigma0_unit : str
        ``"px"`` or ``"m"`` (stepwise).
    redundancy : int
    control_rmse, check_rmse : list of 3 float/None, or None
        [X, Y, Z] RMSE in metres of the control residuals and the check-point errors.
    image_residuals : list of ImageResidual
        Pixels, ``v = computed − observed``, u right / v down.
    point_residuals : list of PointResidual
    warnings : list of str
    n_oriented : int
        Oriented photos of ``project``.
    registered, unregistered : list of str
        SfM: photos oriented / not oriented by the reconstruction (empty otherwise).
    georeference : GeoreferencePolicy or None
        SfM / georeference: the policy applied (``none`` = free frame).
    bundle : BundleResult or None
        The last bundle adjustment of the chain.
    detail : object
        The method's typed detail: :class:`PerImageDetail`, :class:`StepwiseDetail`,
        ``BundleResult`` (bundle), :class:`SfMDetail`, :class:`GeoreferenceDetail`.
    """

    method: OrientMethod
    project: object
    sigma0: float | None = None
    sigma0_unit: str = "px"
    redundancy: int = 0
    control_rmse: list | None = None
    check_rmse: list | None = None
    image_residuals: list = field(default_factory=list)
    point_residuals: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    n_oriented: int = 0
    registered: list = field(default_factory=list)
    unregistered: list = field(default_factory=list)
    georeference: GeoreferencePolicy | None = None
    bundle: object = None
    detail: object = None

    def to_dict(self, residual_rows: bool = True) -> dict:
        """JSON-ready dict (angles in degrees as ``*_deg``); ``residual_rows=False`` leaves the
        row lists out (a store that keeps them elsewhere)."""
        d = {"method": str(self.method), "sigma0": self.sigma0, "sigma0_unit": self.sigma0_unit,
             "redundancy": int(self.redundancy), "control_rmse": _finite_list(self.control_rmse),
             "check_rmse": _finite_list(self.check_rmse), "warnings": list(self.warnings),
             "n_oriented": int(self.n_oriented), "registered": list(self.registered),
             "unregistered": list(self.unregistered),
             "georeference": None if self.georeference is None else str(self.georeference),
             "project": self.project.summary() if self.project is not None else None,
             "bundle": None if self.bundle is None else self.bundle.to_dict(),
             "detail": None if (self.detail is None or self.detail is self.bundle) else self.detail.to_dict()}
        if residual_rows:
            d["image_residuals"] = [r.to_dict() for r in self.image_residuals]
            d["point_residuals"] = [r.to_dict() for r in self.point_residuals]
        return d


def _rmse3(rows):
    """Per-axis RMSE of point residual rows (None without rows; None for an axis without values)."""
    import numpy as np
    if not rows:
        return None
    A = np.array([[r.vX, r.vY, r.vZ] for r in rows], float).reshape(-1, 3)
    out = []
    for k in range(3):
        col = A[:, k][np.isfinite(A[:, k])]
        out.append(float(np.sqrt(np.mean(col ** 2))) if len(col) else None)
    return out


def _photo_rows(image: str, ids, v) -> list:
    """Rows of residuals in photo coordinates (x right, y up, px) as pixel rows (u right, v down)."""
    return [ImageResidual(image, str(pid), float(r[0]), float(-r[1])) for pid, r in zip(ids, v)]


def _count_oriented(project) -> int:
    return sum(1 for im in project.images.values() if im.oriented)


def _from_bundle(method, project, b, **kw) -> OrientationResult:
    """An OrientationResult whose numbers are those of the bundle ``b`` (None: no numbers)."""
    res = OrientationResult(method=OrientMethod(method), project=project, bundle=b, **kw)
    if b is not None:
        res.sigma0 = b.sigma0
        res.redundancy = int(b.redundancy)
        res.control_rmse = _finite_list(b.control_rmse)
        res.check_rmse = _finite_list(b.check_rmse)
        res.image_residuals = [ImageResidual(str(r["image"]), str(r["point"]), float(r["vx"]), float(r["vy"]))
                               for r in b.residuals]
        res.point_residuals = ([PointResidual(str(c["point"]), "control", c["vX"], c["vY"], c["vZ"]) for c in b.control]
                               + [PointResidual(str(c["point"]), "check", c["dX"], c["dY"], c["dZ"]) for c in b.check])
        res.warnings = list(b.warnings) + res.warnings
        if b.removed:
            res.warnings.append(f"removed {len(b.removed)} blunder(s): " + ", ".join(
                f"{x['image']}/{x['point']} (w={x['w']:.1f})" for x in b.removed[:5]))
    res.n_oriented = _count_oriented(project)
    return res


# ============================================================================ resection / DLT
def _check_errors(project) -> list:
    """Check points intersected from the oriented photos: rows estimated − surveyed."""
    import numpy as np
    from ..geometry.intersection import intersect_project
    ids = [k for k, p in project.points.items()
           if p.role == "check" and p.XYZ is not None and np.all(np.isfinite(p.XYZ))]
    if not ids:
        return []
    res = intersect_project(project, set(ids))
    rows = []
    for pid in ids:
        if pid in res:
            d = res[pid].XYZ - project.points[pid].XYZ
            rows.append(PointResidual(pid, "check", float(d[0]), float(d[1]), float(d[2])))
    return rows


def _intersect_ties(project) -> int:
    """Coordinates of tie points seen in ≥ 2 oriented photos (in place); returns their number."""
    from ..geometry.intersection import intersect_project
    ties = {k for k, p in project.points.items() if p.role == "tie"}
    if not ties:
        return 0
    res = intersect_project(project, ties)
    for pid, r in res.items():
        project.points[pid].XYZ = r.XYZ.copy()
    return len(res)


def _pooled_sigma0(parts):
    """σ0 pooled over independent adjustments ``[(σ0, redundancy), …]`` and the total redundancy."""
    num = sum(s * s * r for s, r in parts if s is not None and r > 0)
    red = sum(r for s, r in parts if s is not None and r > 0)
    return (math.sqrt(num / red) if red > 0 else None), int(sum(r for _, r in parts))


def _per_image(project, opts, solve, what, progress):
    """Run ``solve(iid)`` for the chosen photos; photos with too little control are skipped
    (a warning) unless they were chosen explicitly."""
    targets = list(opts.images) or [iid for iid in project.images
                                    if len(project.image_points(iid, opts.roles)[0]) > 0]
    if not targets:
        raise TooFewPointsError(f"{what}: no photo has measured control points")
    done, errors = {}, []
    for n, iid in enumerate(targets):
        report(progress, n / len(targets), f"{what} of {iid}")
        try:
            done[iid] = solve(iid)
        except DegenerateGeometryError as err:
            if opts.images:
                raise
            errors.append((iid, err))
    if not done:
        raise errors[0][1]
    return done, [f"{iid}: {type(e).__name__}: {e}" for iid, e in errors]


def _per_image_result(method, project, opts, done, warnings, detail, progress) -> OrientationResult:
    """The common end of resection and DLT: tie points, check points, pooled σ0, pixel rows."""
    if opts.intersect_ties:
        detail.tie_points_intersected = _intersect_ties(project)
    rows = [row for iid, r in done.items() for row in _photo_rows(iid, r.ids, r.residuals)]
    s0, red = _pooled_sigma0([(r.sigma0, r.redundancy) for r in done.values()])
    check = _check_errors(project)
    report(progress, 1.0, f"{method}: {len(done)} photo(s) oriented")
    return OrientationResult(method=OrientMethod(method), project=project, sigma0=s0, redundancy=red,
                             check_rmse=_rmse3(check), image_residuals=rows, point_residuals=check,
                             warnings=warnings, n_oriented=_count_oriented(project), detail=detail)


def _orient_resection(project, opts, progress) -> OrientationResult:
    from ..orientation.resection import resect_image

    def solve(iid):
        r = resect_image(project, iid, roles=opts.roles, use_initial=opts.use_initial)
        project.images[iid].X0, project.images[iid].opk = r.X0.copy(), r.opk.copy()
        return r

    done, warnings = _per_image(project, opts, solve, "resection", progress)
    return _per_image_result("resection", project, opts, done, warnings, PerImageDetail(done), progress)


def _dlt_principal_point(cam, dec) -> tuple:
    """Pixel position of the DLT decomposition's principal point (photo frame about the centre)."""
    return cam.width / 2.0 + dec.x0, cam.height / 2.0 - dec.y0


def _orient_dlt(project, opts, progress) -> OrientationResult:
    import numpy as np
    from ..orientation.dlt import dlt
    pp = {}

    def solve(iid):
        cam = project.camera_of(iid)
        ids, uv, XYZ = project.image_points(iid, opts.roles)
        ok = np.all(np.isfinite(XYZ), axis=1)
        ids = [i for i, m in zip(ids, ok) if m]
        uv, XYZ = uv[ok], XYZ[ok]
        # raw pixels relative to the image centre, y up (the DLT absorbs the principal point)
        xy = np.column_stack([uv[:, 0] - cam.width / 2.0, cam.height / 2.0 - uv[:, 1]])
        r = dlt(xy, XYZ, ids=ids)
        project.images[iid].X0 = np.asarray(r.decomposition.X0, float).copy()
        project.images[iid].opk = np.asarray(r.decomposition.opk, float).copy()
        pp[iid] = _dlt_principal_point(cam, r.decomposition)
        return r

    done, warnings = _per_image(project, opts, solve, "DLT", progress)
    return _per_image_result("dlt", project, opts, done, warnings, PerImageDetail(done, pp), progress)


# ============================================================================ stepwise
def stereo_model(project, left: str, right: str, method=RelativeMethod.DEPENDENT, bx: float = 1.0):
    """Relative orientation of the pair and its model (the first two stages of ``stepwise``).

    Returns
    -------
    ro : RelativeOrientationResult
    model : StereoModel
        Model coordinates (unit of ``bx``) of the points measured in both photos.
    """
    from ..orientation.model import form_model
    from ..orientation.relative_orientation import pair_photo_coords, relative_orientation
    ids, xl, xr, fl, fr = pair_photo_coords(project, left, right)
    ro = relative_orientation(xl, xr, fl, fr, method=str(method), bx=bx, ids=ids)
    cam_l, cam_r = ro.model_cameras()
    m = form_model(xl, xr, cam_l, cam_r, fl, fr, ids=ids, names=(left, right), orientation_dof=5)
    return ro, m


def _orient_stepwise(project, opts, progress) -> OrientationResult:
    import numpy as np
    from ..orientation.absolute_orientation import absolute_orientation, orient_model

    left, right = opts.left, opts.right
    report(progress, 0.0, f"relative orientation {left} → {right}")
    ro, m = stereo_model(project, left, right, opts.relative_method, opts.bx)
    known = [i for i in m.ids if i in project.points and project.points[i].XYZ is not None
             and project.points[i].role in ("control", "check")]
    if not known:
        raise DegenerateGeometryError("the model has no control points: absolute orientation impossible")
    report(progress, 0.5, "absolute orientation")
    idx = [m.ids.index(i) for i in known]
    checks = [i for i in known if project.points[i].role == "check"]
    ao = absolute_orientation(m.xyz[idx], np.array([project.points[i].XYZ for i in known], float), ids=known,
                              kind=str(opts.absolute_kind), check_ids=checks)
    om = orient_model(m, ao)
    for name in (left, right):
        e = om.eo[name]
        project.images[name].X0 = np.asarray(e["X0"], float).copy()
        project.images[name].opk = np.asarray(e["opk"], float).copy()
    for pid, X in om.points.items():
        if project.points[pid].role == "tie":
            project.points[pid].XYZ = np.asarray(X, float).copy()
    rows = []
    if ro.residuals is not None:
        for pid, v in zip(ro.ids, ro.residuals):
            rows += _photo_rows(left, [pid], [v[0:2]]) + _photo_rows(right, [pid], [v[2:4]])
    pres = [PointResidual(str(i), "control", float(v[0]), float(v[1]), float(v[2])) for i, v in ao.residuals.items()]
    pres += [PointResidual(str(i), "check", float(v[0]), float(v[1]), float(v[2])) for i, v in ao.check_errors.items()]
    report(progress, 1.0, "stepwise: done")
    return OrientationResult(method=OrientMethod.STEPWISE, project=project, sigma0=ao.sigma0, sigma0_unit="m",
                             redundancy=int(ao.redundancy), control_rmse=_finite_list(ao.rmse_control),
                             check_rmse=_finite_list(ao.rmse_check) if ao.check_ids else None,
                             image_residuals=rows, point_residuals=pres, warnings=list(ro.warnings),
                             n_oriented=_count_oriented(project), detail=StepwiseDetail(ro, m, ao, om))


# ============================================================================ bundle
def _orient_bundle(project, opts, progress) -> OrientationResult:
    from ..adjustment.bundle import bundle_adjust
    bopt = opts.bundle if progress is None else dataclasses.replace(opts.bundle, progress=progress)
    b = bundle_adjust(project, bopt)
    res = _from_bundle(OrientMethod.BUNDLE, project, b)
    res.detail = b
    return res


# ============================================================================ georeferencing
def add_control(project, points, observations=()):
    """Add surveyed points and their measurements to ``project`` (in place; returns it).

    Parameters
    ----------
    project : Project
    points : iterable of ObjectPoint
        Control / check points (appended in this order).
    observations : iterable of Observation
        Their pixel measurements (appended in this order).

    Raises
    ------
    InputError
        A point id that is a tie point of the project, an observation of an unknown image or of
        a point that is neither given nor in the project.
    """
    for p in points:
        old = project.points.get(p.id)
        if old is not None and old.role == "tie":
            raise InputError("<input>", None, "point", f"control point id {p.id!r} is also a tie point id; rename it")
        project.points[p.id] = p
    for o in observations:
        if o.image not in project.images:
            raise InputError("<input>", None, "image", f"unknown image {o.image!r} in a control observation")
        if o.point not in project.points:
            raise InputError("<input>", None, "point", f"observation of unknown point {o.point!r}")
        project.observations.append(o)
    return project


def _project_control(project, opts):
    """Control / check points of ``project`` with coordinates and their measurements:
    ``(coordinates {id: (3,)}, observation rows (image, point, u, v, σ), check ids, σ {id: …})``."""
    import numpy as np
    ctrl = {k: p.XYZ for k, p in project.points.items() if p.role in ("control", "check")
            and p.XYZ is not None and np.all(np.isfinite(p.XYZ))}
    obs = [(o.image, o.point, float(o.uv[0]), float(o.uv[1]), o.sigma) for o in project.observations
           if o.point in ctrl and o.image in project.images]
    checks = [k for k in ctrl if project.points[k].role == "check"]
    sig = {k: (project.points[k].sigma if project.points[k].sigma is not None else opts.control_sigma_m)
           for k in ctrl}
    return ctrl, obs, checks, sig


def _gcp_control(path, image_ids, opts):
    """The GCPs of a gcp_list.txt (metric frame) and their measurements in ``image_ids``."""
    from ..io.odm import metric_gcps, read_gcp_list
    gl = read_gcp_list(path)
    gcps, crs = metric_gcps(gl)
    obs = [(o.image, o.gcp, float(o.uv[0]), float(o.uv[1])) for o in gl.observations if o.image in image_ids]
    return gcps, obs, list(opts.check_ids), opts.control_sigma_m, crs


def _georeference_control(project, control, opts, progress, policy, crs=None) -> GeoreferenceDetail:
    """Similarity to the control, then (``georeference_bundle``) the control bundle."""
    from ..sfm.reconstruction import georeference
    ctrl, obs, checks, sigma = control
    g = georeference(project, ctrl, obs, check_ids=checks, sigma=sigma, run_bundle=opts.georeference_bundle,
                     bundle_options=opts.bundle, progress=progress)
    return GeoreferenceDetail(policy, g, crs)


def _georeference_gnss(project, opts, photos, policy, progress) -> GeoreferenceDetail:
    """Similarity to the photos' GNSS positions, then (``georeference_bundle``) the GNSS bundle."""
    from ..sfm.gps import georeference_with_gps
    b = opts.bundle
    if policy == GeoreferencePolicy.GEO_TXT:
        from ..io.odm import geo_txt_to_project
        gps, frame, crs = geo_txt_to_project(opts.geo_file), "utm", "geo.txt (UTM)"
    else:
        gps, frame, crs = photos, "enu", "EXIF GPS (local east-north-up)"
    g = georeference_with_gps(project, gps, frame=frame, self_calibrate=tuple(b.self_calibrate),
                              image_sigma_px=b.image_sigma_px, robust=b.robust,
                              run_bundle=opts.georeference_bundle, progress=progress)
    return GeoreferenceDetail(policy, g, crs)


def _georeference_result(method, project, geo: GeoreferenceDetail | None, **kw) -> OrientationResult:
    """The OrientationResult of a georeferenced block (the bundle's numbers, else the similarity's)."""
    g = None if geo is None else geo.result
    b = None if g is None else g.bundle
    res = _from_bundle(method, project, b, **kw)
    res.georeference = GeoreferencePolicy.NONE if geo is None else geo.policy
    if g is not None:
        res.warnings += list(getattr(g, "warnings", []))
        if b is None and hasattr(g, "similarity_check"):  # the similarity only: its residuals
            import numpy as np
            T = g.similarity
            rows = []
            for k, X in g.sfm_coordinates.items():
                p = project.points.get(k)
                if p is not None and p.XYZ is not None:
                    d = T.apply(np.asarray(X, float)) - p.XYZ
                    rows.append(PointResidual(k, "check" if p.role == "check" else "control", *map(float, d)))
            res.point_residuals = rows
            res.control_rmse = _rmse3([r for r in rows if r.kind == "control"])
            res.check_rmse = _finite_list(g.similarity_check["rmse"])
    return res


def _orient_georeference(project, opts, progress, photos=None) -> OrientationResult:
    policy = opts.georeference
    if policy in (GeoreferencePolicy.EXIF_GPS, GeoreferencePolicy.GEO_TXT):
        if photos is None:
            photos = [im.file if os.path.isabs(im.file or "") or project.path is None
                      else os.path.join(project.path, im.file) for im in project.images.values() if im.file]
        geo = _georeference_gnss(project, opts, photos, policy, progress)
    elif policy == GeoreferencePolicy.GCP_LIST:
        *control, crs = _gcp_control(opts.gcp_file, project.images, opts)
        geo = _georeference_control(project, control, opts, progress, policy, crs)
    else:
        geo = _georeference_control(project, _project_control(project, opts), opts, progress,
                                    GeoreferencePolicy.CONTROL)
    res = _georeference_result(OrientMethod.GEOREFERENCE, project, geo)
    res.detail = geo
    return res


# ============================================================================ SfM
def _check_georeference_files(opts, policy, sfm_input) -> None:
    """Read and check the ``gcp_list.txt`` / ``geo.txt`` of an SfM run before the SfM starts.

    Raises
    ------
    InputError
        The photo folder is missing; the file is malformed (its reader's error), has fewer than
        :data:`MIN_CONTROL_POINTS` GCPs / camera positions (a ``geo.txt`` with only its projection
        line), or does not hold a check point named in the options.
    """
    if isinstance(sfm_input, str) and not os.path.isdir(sfm_input):
        raise InputError(sfm_input, None, "images", "not a folder of photos")
    if policy == GeoreferencePolicy.GCP_LIST:
        from ..io.odm import read_gcp_list
        gl = read_gcp_list(opts.gcp_file)
        if len(gl.gcps) < MIN_CONTROL_POINTS:
            raise InputError(opts.gcp_file, None, "gcps", f"{len(gl.gcps)} GCP(s); georeferencing needs "
                                                          f"{MIN_CONTROL_POINTS}")
        unknown = [c for c in opts.check_ids if c not in gl.gcps]
        if unknown:
            raise InputError(opts.gcp_file, None, "check", f"check point(s) {unknown} are not GCPs of the file")
    elif policy == GeoreferencePolicy.GEO_TXT:
        from ..io.odm import read_geo_txt
        geo = read_geo_txt(opts.geo_file)
        if len(geo.images) < MIN_CONTROL_POINTS:
            raise InputError(opts.geo_file, None, "images", f"{len(geo.images)} camera position(s); georeferencing "
                                                            f"to them needs {MIN_CONTROL_POINTS}")


def _photo_input(photos):
    """→ (what run_sfm gets, {SfM file base name: caller's image id} or None)."""
    if isinstance(photos, dict):
        paths = {str(k): os.fspath(v) for k, v in photos.items() if v}
        if len(paths) < 2:
            raise InputError("<input>", None, "images", f"SfM needs at least 2 photos on disk, found {len(paths)}")
        return list(paths.values()), {os.path.basename(p): iid for iid, p in paths.items()}
    if isinstance(photos, (str, os.PathLike)):
        return os.fspath(photos), None
    return [os.fspath(p) for p in photos], None


def _merge_sfm(project, sfm, rename):
    """The SfM block in the caller's ids: images renamed by file base name (``Image.file`` stays
    the photo's path from SfM), the caller's photos SfM did not read kept with their camera."""
    from ..project import Project
    out = Project(cameras=dict(sfm.cameras), path=None if project is None else project.path)
    ids = {}
    for sid, im in sfm.images.items():
        nid = rename.get(os.path.basename(sid), sid) if rename else sid
        ids[sid] = nid
        im.id = nid
        out.images[nid] = im
    if project is not None:
        for iid, im in project.images.items():
            if iid not in out.images:
                out.images[iid] = im
                if im.camera in project.cameras:
                    out.cameras.setdefault(im.camera, project.cameras[im.camera])
    out.points = dict(sfm.points)
    out.observations = []
    for o in sfm.observations:
        o.image = ids.get(o.image, o.image)
        out.observations.append(o)
    return out


def _n_control_measured(project) -> int:
    """Control points (not check points) with coordinates measured in the project's photos."""
    import numpy as np
    ctrl = {k for k, p in project.points.items() if p.role == "control"
            and p.XYZ is not None and np.all(np.isfinite(p.XYZ))}
    return len({o.point for o in project.observations if o.point in ctrl and o.image in project.images})


def orient_photos(photos, options: OrientOptions | None = None, project=None, progress=None) -> OrientationResult:
    """Structure from motion on photo files, then the georeferencing policy.

    Parameters
    ----------
    photos : folder, sequence of paths, or dict image id → path
        The photos (a dict names the images of the result by its keys, matched to the SfM
        images by file base name).
    options : OrientOptions, optional
        ``sfm`` (features, matching, mapping, SfM bundle), ``bundle`` (the georeferenced
        bundle's options) and the georeferencing fields.
    project : Project, optional
        The project the photos belong to: its control / check points and their measurements
        are the control of the ``auto`` / ``control`` policies, its photos that SfM did not read
        are kept (with their camera), its ``path`` is kept.
    progress : callable, optional
        SfM reports on [0, 0.9] (or [0, 1] without georeferencing), the georeferencing on the
        rest; when given it replaces the options' own callbacks.

    Returns
    -------
    OrientationResult
        ``project`` a new project (``Image.file`` the photo's absolute path), ``detail`` an
        :class:`SfMDetail`, ``registered`` / ``unregistered``.

    Raises
    ------
    InputError
        Bad options, fewer than 2 photos, unreadable control files, too little control for the
        ``control`` policy (before SfM runs).
    DegenerateGeometryError
        No reconstruction; georeferencing impossible (too few intersected control points,
        collinear GNSS positions).
    Cancelled
        The progress callback returned False.
    """
    from ..sfm import reconstruction
    opts = (options if options is not None else OrientOptions()).validate(OrientMethod.SFM)
    sfm_input, rename = _photo_input(photos)
    policy = opts.georeference
    warnings = []
    # ---------------------------------------------------------------- the policy, decided before SfM
    if policy in (GeoreferencePolicy.AUTO, GeoreferencePolicy.CONTROL):
        n_ctrl = 0 if project is None else _n_control_measured(project)
        if n_ctrl < MIN_CONTROL_POINTS:
            if policy == GeoreferencePolicy.CONTROL:
                raise _bad("georeference", f"{n_ctrl} control point(s) measured in the photos; the control "
                           f"policy needs {MIN_CONTROL_POINTS}")
            warnings.append(f"not georeferenced: {n_ctrl} control point(s) measured in the photos (need "
                            f"{MIN_CONTROL_POINTS}); the SfM frame is arbitrary")
            policy = GeoreferencePolicy.NONE
        else:
            policy = GeoreferencePolicy.CONTROL
    _check_georeference_files(opts, policy, sfm_input)  # a bad file fails now, not after SfM
    hi = 1.0 if policy == GeoreferencePolicy.NONE else 0.9
    # ---------------------------------------------------------------- SfM
    sopt = opts.sfm if progress is None else dataclasses.replace(opts.sfm, progress=scaled(progress, 0.0, hi))
    r = reconstruction.run_sfm(sfm_input, sopt)
    gprog = scaled(progress, hi, 1.0, "georeference: ")
    geo = None
    if policy in (GeoreferencePolicy.EXIF_GPS, GeoreferencePolicy.GEO_TXT):  # in the SfM image ids
        geo = _georeference_gnss(r.project, opts, sfm_input, policy, gprog)
    out = r.project if (project is None and not rename) else _merge_sfm(project, r.project, rename)
    if policy == GeoreferencePolicy.CONTROL:
        ctrl, obs, checks, sig = _project_control(project, opts)
        obs = [o for o in obs if o[0] in out.images]
        geo = _georeference_control(out, (ctrl, obs, checks, sig), opts, gprog, policy)
    elif policy == GeoreferencePolicy.GCP_LIST:
        *control, crs = _gcp_control(opts.gcp_file, out.images, opts)
        geo = _georeference_control(out, control, opts, gprog, policy, crs)
    elif project is not None:
        for k, p in project.points.items():  # the control stays in the project (not used, maybe another frame)
            if p.role in ("control", "check") and k not in out.points:
                out.points[k] = p
    if geo is None:
        res = _from_bundle(OrientMethod.SFM, out, r.bundle, warnings=warnings)
        res.georeference = GeoreferencePolicy.NONE
    else:
        res = _georeference_result(OrientMethod.SFM, out, geo, warnings=warnings)
    res.registered, res.unregistered = list(r.registered), list(r.unregistered)
    if r.unregistered:
        res.warnings.append(f"{len(r.unregistered)} of {len(r.registered) + len(r.unregistered)} photo(s) "
                            f"not oriented: {', '.join(r.unregistered[:5])}")
        res.warnings += [r.unregistered_reasons[n] for n in r.unregistered if n in r.unregistered_reasons]
    res.detail = SfMDetail(r, geo)
    report(progress, 1.0, f"sfm: {len(r.registered)} photo(s) oriented")
    return res


# ============================================================================ entry point
_METHODS = {OrientMethod.RESECTION: _orient_resection, OrientMethod.DLT: _orient_dlt,
            OrientMethod.STEPWISE: _orient_stepwise, OrientMethod.BUNDLE: _orient_bundle,
            OrientMethod.GEOREFERENCE: _orient_georeference}


def orient_project(project, method, options: OrientOptions | None = None, progress=None, *,
                   photos=None) -> OrientationResult:
    """Orient ``project`` with ``method`` (see the module docstring).

    Parameters
    ----------
    project : Project
        Modified in place (``sfm``: the control source, the result holds a new project).
    method : OrientMethod or str
    options : OrientOptions, optional
        Validated here (:meth:`OrientOptions.validate`).
    progress : callable, optional
        ``progress(fraction, message) -> bool``; False cancels.
    photos : optional
        ``sfm``: the photos (see :func:`orient_photos`), default ``{image id: photo path}`` from
        the project's ``Image.file`` (absolute, or relative to ``project.path``).

    Returns
    -------
    OrientationResult

    Raises
    ------
    InputError
        An unknown method or a bad option (the field is named).
    DegenerateGeometryError
        The geometry cannot determine the orientation (the named subclass).
    Cancelled
        ``progress`` returned False.
    """
    method = _enum(OrientMethod, method, "method")
    if method == OrientMethod.SFM:
        if photos is None:
            photos = {}
            for iid, im in project.images.items():
                f = im.file or ""
                if f and not os.path.isabs(f) and project.path:
                    f = os.path.join(project.path, f)
                if f and os.path.isfile(f):
                    photos[iid] = f
        return orient_photos(photos, options, project=project, progress=progress)
    opts = (options if options is not None else OrientOptions()).validate(method, project)
    return _METHODS[method](project, opts, progress)
