"""Georeference an SfM block with the GPS positions of its photos (EXIF), no ground control.

:func:`georeference_with_gps` takes the result of :func:`engine.sfm.reconstruction.run_sfm` (or its project)
and the GPS camera positions (a folder of photos read with
:func:`engine.io.exif.images_from_exif`, or a project that already holds ``Image.X0`` /
``Image.sigma_X0``), and:

1. pairs the registered (oriented) SfM images with GPS positions (by image id, else by file
   base name);
2. fits a 7-parameter similarity SfM-frame projection centres → GPS frame
   (:func:`engine.geometry.transform3d.fit_similarity3d`, weights 1/σ²), robustly: positions whose 3D
   residual exceeds 3 × the median residual are rejected and the fit repeated until nothing
   changes.  At least 3 positions that are not collinear are needed, otherwise
   :class:`engine.errors.DegenerateGeometryError` (:class:`TooFewPointsError` for too few);
3. transforms all projection centres, attitudes and tie points into the GPS frame;
4. sets ``Image.X0_gnss`` = GPS position (observation) and ``Image.sigma_X0`` = GPS σ for every
   kept image (``Image.X0`` keeps the transformed SfM centre as the start value)
   (rejected images keep their transformed SfM centre and get no GNSS observation) and runs
   :func:`engine.adjustment.bundle.bundle_adjust` with ``datum="gnss"``: the GNSS positions are weighted
   observations of the projection centres, so they fix (and may slightly bend) the block.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..adjustment.bundle import BundleOptions, BundleResult, bundle_adjust
from ..errors import DatumError, DegenerateGeometryError, InputError, TooFewPointsError
from ..project import Project
from ..geometry.rotation import opk_from_matrix
from ..geometry.transform3d import Transform3D, fit_similarity3d, similarity_closed_form

__all__ = ["georeference_with_gps", "GpsGeoreferenceResult", "REJECT_FACTOR", "COLLINEAR_RATIO",
           "WEAK_ROTATION_RAD"]

#: positions with a similarity residual > REJECT_FACTOR × median residual are rejected
REJECT_FACTOR = 3.0
#: second / first singular value of the centred SfM projection centres below which the camera
#: path is called collinear (the roll about the line would be undetermined)
COLLINEAR_RATIO = 0.01
#: a-priori σ of the similarity's rotation, ≈ σ_GPS / (spread · √n), above which the GPS
#: positions are too weak to be the datum of the bundle ("weak GPS": e.g. phone GPS of ±5–16 m
#: around a statue photographed from a 3 m circle).  0.25 rad ≈ 14°: beyond it the linearised
#: GNSS datum is meaningless (and typically numerically singular); below it the GNSS bundle is
#: rigorous and its reported precisions include the weak datum.
WEAK_ROTATION_RAD = 0.25


@dataclass
class GpsGeoreferenceResult:
    """Result of :func:`georeference_with_gps`.

    Attributes
    ----------
    project : Project
        The georeferenced project (modified in place), in the GPS frame.
    bundle : BundleResult or None
        Bundle with the GNSS positions as observations (datum ``"gnss"``).
    similarity : Transform3D
        SfM frame → GPS frame, fitted to the kept positions.
    frame : dict or None
        Frame definition from :func:`engine.io.exif.images_from_exif` (``info["frame"]``).
    used, rejected : list of str
        Image ids whose GPS position is / is not used (rejected: residual > 3 × median).
    no_gps : list of str
        Registered images without a GPS position.
    gps_residuals : dict
        ``{image id: (3,)}`` transformed SfM centre − GPS position after the similarity (all
        paired images, rejected ones included).
    gps_rms : float
        3D RMS of ``gps_residuals`` over the kept images (m): ``sqrt(mean |v|²)``.
    gps_rms_xyz : list of float
        Per-axis RMS over the kept images.
    bundle_gps_residuals : dict
        ``{image id: (3,)}`` adjusted centre − GPS position after the bundle (kept images).
    bundle_gps_rms : float or None
        3D RMS of ``bundle_gps_residuals``.
    """

    project: Project
    bundle: BundleResult | None
    similarity: Transform3D
    frame: dict | None
    used: list
    rejected: list
    no_gps: list
    gps_residuals: dict
    gps_rms: float
    gps_rms_xyz: list
    bundle_gps_residuals: dict = field(default_factory=dict)
    bundle_gps_rms: float | None = None
    #: "datum" (GNSS positions are weighted observations and the datum of the bundle) or "weak"
    #: (the positions only place the block by the similarity; the bundle is a free network)
    mode: str = "datum"
    #: a-priori σ of the similarity's rotation [rad] and relative σ of its scale, from the spread
    #: of the positions: σ_GPS / (spread_rms · √n)
    rotation_sigma_rad: float | None = None
    scale_sigma_rel: float | None = None
    warnings: list = field(default_factory=list)

    @property
    def sigma0(self):
        return None if self.bundle is None else self.bundle.sigma0

    def to_dict(self) -> dict:
        return {"similarity": self.similarity.to_dict(), "frame": self.frame, "used": list(self.used),
                "rejected": list(self.rejected), "no_gps": list(self.no_gps),
                "gps_residuals": {k: [float(a) for a in v] for k, v in self.gps_residuals.items()},
                "gps_rms": self.gps_rms, "gps_rms_xyz": self.gps_rms_xyz,
                "bundle_gps_residuals": {k: [float(a) for a in v] for k, v in self.bundle_gps_residuals.items()},
                "bundle_gps_rms": self.bundle_gps_rms, "mode": self.mode,
                "rotation_sigma_deg": None if self.rotation_sigma_rad is None else float(np.degrees(self.rotation_sigma_rad)),
                "scale_sigma_rel": self.scale_sigma_rel, "warnings": list(self.warnings),
                "bundle": None if self.bundle is None else self.bundle.to_dict()}


def _gps_source(gps, frame: str):
    """→ ({image id: (X0 (3,), σ (3,) or None)}, frame info or None)."""
    info = None
    if isinstance(gps, tuple) and len(gps) == 2 and isinstance(gps[0], Project):
        gps, info = gps
    if isinstance(gps, (str, os.PathLike)):
        from ..io.exif import images_from_exif

        gps, info = images_from_exif(gps, frame=frame)
    if not isinstance(gps, Project):
        raise InputError("<input>", None, "gps", "expected a Project with GPS camera positions, "
                         "(project, info) from images_from_exif, or a folder of photos")
    out = {}
    for iid, im in gps.images.items():
        if im.X0 is None or not np.all(np.isfinite(im.X0)):
            continue
        s = None if im.sigma_X0 is None else np.asarray(im.sigma_X0, float).reshape(3)
        out[str(iid)] = (np.asarray(im.X0, float).reshape(3).copy(), s)
    return out, (info or {}).get("frame") if info is not None else None


def _sigma_for(iid: str, sigma, exif_sigma) -> np.ndarray:
    if sigma is None:
        s = exif_sigma
        if s is None:
            from ..io.exif import DEFAULT_SIGMA_GPS

            s = DEFAULT_SIGMA_GPS
    elif isinstance(sigma, dict):
        s = sigma.get(iid, exif_sigma)
        if s is None:
            raise InputError("<input>", None, "sigma", f"no GPS σ for image {iid!r}")
    else:
        s = sigma
    s = np.broadcast_to(np.asarray(s, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError("<input>", None, "sigma", f"GPS σ of {iid!r} must be positive, got {s}")
    return s


def _check_not_collinear(pts: np.ndarray, label: str) -> None:
    c = pts - pts.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] <= 1e-12 * max(1.0, float(np.max(np.abs(pts)))):
        raise DegenerateGeometryError(f"{label}: all projection centres coincide; the similarity "
                                      "SfM → GPS is undetermined")
    if s[1] / s[0] < COLLINEAR_RATIO:
        raise DegenerateGeometryError(
            f"{label}: the projection centres are (nearly) collinear (singular values {s[0]:.3g}, {s[1]:.3g}, "
            f"{s[2]:.3g}); the rotation about the camera path is undetermined by GPS — add ground control")


def georeference_with_gps(sfm_result_or_project, gps_project_or_exif_folder, frame: str = "enu", sigma=None,
                          self_calibrate=("f", "k1"), *, image_sigma_px: float = 1.0, robust: str = "none",
                          reject_factor: float = REJECT_FACTOR, run_bundle: bool = True,
                          gps_mode: str = "auto", progress=None) -> GpsGeoreferenceResult:
    """Bring an SfM block into the GPS frame of its photos and adjust it with GNSS positions.

    Parameters
    ----------
    sfm_result_or_project : SfMResult or Project
        Oriented SfM block (``run_sfm(...)`` or its ``.project``); modified in place.
    gps_project_or_exif_folder : str, os.PathLike, Project or (Project, info)
        Folder of the photos (read with ``images_from_exif(folder, frame=frame)``), or a project
        whose images carry ``X0`` (GPS position) and ``sigma_X0``.  Images are paired by id,
        else by file base name.
    frame : {"enu", "utm"}
        Object frame when a folder is given: local east-north-up around the mean GPS position
        or UTM (easting, northing, GPS altitude).
    sigma : None, float, (3,) or dict
        σ of the GPS positions in metres.  None: the σ of the EXIF (``GPSHPositioningError`` /
        ``GPSDOP``, vertical twice horizontal) or the default.  A dict maps image id → σ.
    self_calibrate : tuple of str
        IO parameters estimated in the bundle.
    image_sigma_px, robust : passed on to the bundle.
    reject_factor : float
        Rejection threshold in units of the median 3D residual of the similarity.
    run_bundle : bool
        False: stop after the similarity (no GNSS bundle).
    gps_mode : {"auto", "datum", "weak"}
        ``"datum"``: the GPS positions are weighted observations and the datum of the bundle.
        ``"weak"``: they only place the block through the similarity; the bundle is a free
        network (inner constraints, no GNSS observations), so precisions are those of the
        shape, and the positions are not left in the project as observations.  ``"auto"`` picks "weak" when the a-priori σ of the similarity's rotation,
        σ_GPS / (spread_rms · √n), exceeds :data:`WEAK_ROTATION_RAD`, or when the GNSS datum
        turns out singular (:class:`DatumError`), and says so in ``warnings``.
    progress : callable or None
        Forwarded to the bundle.

    Returns
    -------
    GpsGeoreferenceResult
        ``bundle``, ``similarity``, ``gps_rms`` (3D RMS after the similarity, m) and
        ``bundle_gps_rms`` (after the bundle).

    Raises
    ------
    TooFewPointsError
        Fewer than 3 registered images with GPS (before or after the rejection).
    DegenerateGeometryError
        Collinear or coincident projection centres.
    """
    project = getattr(sfm_result_or_project, "project", sfm_result_or_project)
    if not isinstance(project, Project):
        raise InputError("<input>", None, "project", "expected an SfMResult or a Project")
    gps, frame_info = _gps_source(gps_project_or_exif_folder, frame)
    by_base = {}
    for k in gps:
        by_base.setdefault(os.path.basename(k), []).append(k)
    pairs = {}
    no_gps = []
    for iid, im in project.images.items():
        if not im.oriented:
            continue
        key = iid if iid in gps else None
        if key is None:
            cand = by_base.get(os.path.basename(iid), [])
            key = cand[0] if len(cand) == 1 else None
        if key is None:
            no_gps.append(iid)
            continue
        Xg, sg = gps[key]
        pairs[iid] = (Xg, _sigma_for(iid, sigma, sg))
    ids = list(pairs)
    if len(ids) < 3:
        raise TooFewPointsError(f"GPS georeferencing needs ≥ 3 registered images with GPS; got {len(ids)}")
    src_all = np.array([project.images[i].X0 for i in ids], dtype=float)
    dst_all = np.array([pairs[i][0] for i in ids])
    w_all = np.array([1.0 / pairs[i][1] ** 2 for i in ids])
    _check_not_collinear(src_all, "SfM")
    keep = np.ones(len(ids), dtype=bool)
    for _ in range(20):
        if keep.sum() < 3:
            raise TooFewPointsError(f"only {int(keep.sum())} GPS positions left after rejecting outliers "
                                    f"(> {reject_factor} × median residual)")
        _check_not_collinear(src_all[keep], "SfM (kept positions)")
        # outlier search with the exact closed-form fit (per-point weight 1/mean σ²); the
        # rigorous fit follows on the kept positions
        X0c, mc, Rc = similarity_closed_form(src_all[keep], dst_all[keep], w_all[keep].mean(axis=1))
        r = np.linalg.norm(X0c + mc * src_all @ Rc.T - dst_all, axis=1)
        med = float(np.median(r[keep]))
        new = r <= reject_factor * med if med > 0 else np.ones(len(ids), dtype=bool)
        if np.array_equal(new, keep):
            break
        keep = new
    if keep.sum() < 3:
        raise TooFewPointsError(f"only {int(keep.sum())} GPS positions left after rejecting outliers")
    w = w_all[keep]
    T = fit_similarity3d(src_all[keep], dst_all[keep], w / w.max())
    res = {i: T.apply(src_all[n]) - dst_all[n] for n, i in enumerate(ids)}
    used = [i for n, i in enumerate(ids) if keep[n]]
    rejected = [i for n, i in enumerate(ids) if not keep[n]]
    v = np.array([res[i] for i in used])
    gps_rms = float(np.sqrt(np.mean(np.sum(v ** 2, axis=1))))
    gps_rms_xyz = [float(a) for a in np.sqrt(np.mean(v ** 2, axis=0))]
    # ---------------------------------------------------------------- transform the block
    RT = T.rotation
    for im in project.images.values():
        if im.oriented:
            im.opk = np.array(opk_from_matrix(RT @ im.R()))
            im.X0 = T.apply(im.X0)
            im.sigma_X0 = None
    for p in project.points.values():
        if p.XYZ is not None:
            p.XYZ = T.apply(p.XYZ)
        if getattr(p, "XYZ_approx", None) is not None:
            p.XYZ_approx = T.apply(p.XYZ_approx)
    for i in used:
        im = project.images[i]
        # the transformed SfM centre stays the start value (GPS errors of metres would put points
        # behind cameras); the GPS position is the observation
        im.X0_gnss = pairs[i][0].copy()
        im.sigma_X0 = pairs[i][1].copy()
    out = GpsGeoreferenceResult(project, None, T, frame_info, used, rejected, no_gps, res, gps_rms, gps_rms_xyz)
    # a-priori strength of the GPS datum: rotation/scale σ ≈ σ_GPS / (spread · √n)
    P = dst_all[keep]
    spread = float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))))
    s_gps = float(np.sqrt(np.mean(1.0 / w)))
    out.rotation_sigma_rad = out.scale_sigma_rel = s_gps / (max(spread, 1e-12) * np.sqrt(len(P)))
    if gps_mode not in ("auto", "datum", "weak"):
        raise InputError("<input>", None, "gps_mode", f"expected auto, datum or weak, got {gps_mode!r}")
    weak_msg = (f"GPS positions span {spread:.3g} m (RMS about their mean) against σ ≈ {s_gps:.3g} m: "
                f"the georeference's rotation is uncertain to ~{np.degrees(out.rotation_sigma_rad):.2g}° and "
                f"its scale to ~{100 * out.scale_sigma_rel:.2g} %")
    mode = gps_mode
    if mode == "auto":
        mode = "weak" if out.rotation_sigma_rad > WEAK_ROTATION_RAD else "datum"
    if mode == "weak":
        out.warnings.append(weak_msg + "; the GPS only places the block (similarity), the bundle is a free "
                            "network — add ground control or scale bars for a metric result")
    out.mode = mode
    if not run_bundle:
        return out
    oriented = {k: im for k, im in project.images.items() if im.oriented}
    sub = Project(cameras=project.cameras, images=oriented, points=project.points,
                  observations=[o for o in project.observations if o.image in oriented])

    def adjust(m):
        opts = BundleOptions(self_calibrate=tuple(self_calibrate), datum="gnss" if m == "datum" else "free",
                             use_gnss=(m == "datum"), image_sigma_px=image_sigma_px, robust=robust,
                             progress=progress)
        return bundle_adjust(sub, opts)

    if mode == "datum" and gps_mode == "auto":
        saved = _snapshot(sub)
        try:
            out.bundle = adjust("datum")
        except DatumError as e:
            _restore(sub, saved)
            out.mode = "weak"
            out.warnings.append(f"the GNSS datum is singular ({e}); {weak_msg}; adjusted as a free network")
            out.bundle = adjust("weak")
    else:
        out.bundle = adjust(mode)
    if out.mode == "weak":
        # the GPS was judged too weak to be a datum: do not leave it in the project as weighted
        # observations (a later `pglab adjust` would otherwise take it as its datum)
        for i in used:
            project.images[i].X0_gnss = None
            project.images[i].sigma_X0 = None
    project.cameras = sub.cameras
    out.bundle_gps_residuals = {i: np.asarray(project.images[i].X0, float) - pairs[i][0] for i in used}
    vb = np.array(list(out.bundle_gps_residuals.values()))
    out.bundle_gps_rms = float(np.sqrt(np.mean(np.sum(vb ** 2, axis=1))))
    return out


def _snapshot(project: Project):
    """Copy of the mutable orientation state (a failed adjustment must leave nothing changed)."""
    import copy

    return (copy.deepcopy(project.cameras),
            {k: (None if im.X0 is None else im.X0.copy(), None if im.opk is None else im.opk.copy())
             for k, im in project.images.items()},
            {k: (None if p.XYZ is None else np.array(p.XYZ, float), getattr(p, "XYZ_approx", None))
             for k, p in project.points.items()}, set(project.points))


def _restore(project: Project, saved) -> None:
    cams, eo, pts, ids = saved
    project.cameras.clear()
    project.cameras.update(cams)
    for k, (X0, opk) in eo.items():
        project.images[k].X0, project.images[k].opk = X0, opk
    for k in list(project.points):
        if k not in ids:
            del project.points[k]
    for k, (XYZ, approx) in pts.items():
        project.points[k].XYZ = XYZ
        if approx is not None:
            project.points[k].XYZ_approx = approx
