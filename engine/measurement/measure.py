"""Measure a point in every oriented image from one or two manual measurements.

Workflow (issue "From photos to oriented cameras", control-point measurement):

1. object coordinates of the point: its surveyed XYZ (control / check point), else the
   intersection of the images in which it is already measured (≥ 2);
2. prediction in every other oriented image by the collinearity equations through the full
   camera model (engine.geometry.collinearity.project_pixels), skipped outside the frame or behind;
3. refinement by least-squares matching (engine.measurement.matching.lsm, seed 1400-1423) against the
   reference measurement, starting from the predicted position with the local affine
   image-to-image mapping of a small patch that faces the reference camera — so that
   convergent and rotated photos match without a search — or, for signalised circular
   targets, by the target-centre operator (engine.measurement.matching.circular_target_center);
4. each prediction is accepted or rejected with the reason (outside the frame, low
   correlation, LSM precision, moved too far from the prediction, …).

Images are read through a loader ``load(image_id) -> (H, W) float array`` so that this module
does not decide where photos live; the front ends pass
:meth:`engine.workflows.photos.Photos.grey`, the engine's one grey scale (0–255, ``0.299 R +
0.587 G + 0.114 B``).  The method is scale-free: LSM's solution, precision and correlation do
not depend on the grey scale (its radiometric gain and offset absorb it) and the target
operator's contrast threshold defaults to 5 × the window's noise.  Only thresholds given in grey
levels depend on the scale: :func:`engine.measurement.matching.lsm`'s ``min_std`` (default
1e-3: only a flat window counts as "low texture" on either scale) and an explicit
``min_contrast`` of the target operator (the sample gives 40 levels on 0–255).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.collinearity import project_with_depth, rays_from_photo
from ..errors import DegenerateGeometryError, TooFewPointsError
from ..project import Observation

__all__ = ["MeasureResult", "MIN_SIGMA_PX", "predict_point", "measure_point"]

#: the smallest σ [px] given to a refined measurement (a matcher's or target centre's formal σ
#: can be tiny); shared by :mod:`engine.measurement.manual`
MIN_SIGMA_PX = 0.05


@dataclass
class MeasureResult:
    """Per-image outcome of :func:`measure_point`.

    ``rows`` are dicts ``{image, predicted_uv, uv, ok, reason, rho, std_uv, method}``;
    ``added`` lists the images where a new observation was stored.
    """

    point: str
    XYZ: np.ndarray
    reference: str
    rows: list = field(default_factory=list)
    added: list = field(default_factory=list)

    def to_dict(self) -> dict:
        def conv(v):
            if isinstance(v, np.ndarray):
                return [float(x) for x in v]
            return v
        return {"point": self.point, "XYZ": [float(v) for v in self.XYZ], "reference": self.reference,
                "added": list(self.added), "rows": [{k: conv(v) for k, v in r.items()} for r in self.rows]}


def _point_xyz(project, point_id):
    pt = project.points.get(point_id)
    if pt is not None and pt.XYZ is not None and np.all(np.isfinite(pt.XYZ)):
        return np.asarray(pt.XYZ, float)
    from ..geometry.intersection import intersect, observation_rays

    obs = [o for o in project.observations_of_point(point_id) if project.images[o.image].oriented]
    if len(obs) < 2:
        raise TooFewPointsError(f"point {point_id!r} has no surveyed coordinates and is measured in "
                                f"{len(obs)} oriented image(s): measure it in at least two")
    return intersect(*observation_rays(project, obs)).XYZ


def predict_point(project, XYZ, margin_px: float = 0.0) -> dict:
    """Predicted pixel position ``{image_id: uv (2,)}`` of an object point in every oriented
    image where it falls inside the frame (``margin_px`` from the border) in front of the camera."""
    out = {}
    for iid, img in project.images.items():
        if not img.oriented:
            continue
        cam = project.cameras[img.camera]
        xy, dz = project_with_depth(np.asarray(XYZ, float)[None], img.R(), img.X0, cam.f)
        if dz[0] >= 0:
            continue
        uv = cam.photo_to_pixel_distorted(xy)[0]
        if margin_px <= uv[0] <= cam.width - margin_px and margin_px <= uv[1] <= cam.height - margin_px:
            out[iid] = uv
    return out


def _local_affine(project, ref_id, ref_uv, tgt_id, XYZ, h=5.0):
    """2×2 linear part of the ref → target pixel mapping of a patch facing the reference camera."""
    ri, ti = project.images[ref_id], project.images[tgt_id]
    rc, tc = project.cameras[ri.camera], project.cameras[ti.camera]
    pts = np.array([ref_uv, ref_uv + [h, 0.0], ref_uv + [0.0, h]])
    rays = rays_from_photo(rc.pixel_to_photo_corrected(pts), ri.R(), rc.f)
    n = rays[0]
    # intersect the three rays with the plane through XYZ perpendicular to the central ray
    t = ((np.asarray(XYZ) - ri.X0) @ n) / (rays @ n)
    P = ri.X0 + t[:, None] * rays
    xy, _ = project_with_depth(P, ti.R(), ti.X0, tc.f)
    q = tc.photo_to_pixel_distorted(xy)
    return np.column_stack([(q[1] - q[0]) / h, (q[2] - q[0]) / h])


def measure_point(project, point_id, load, *, reference=None, half_size=12, method="lsm",
                  radius_px_range=(4.0, 40.0), max_move_px=6.0, min_rho=0.7, max_shift_std=0.1,
                  store=True, margin_px=None) -> MeasureResult:
    """Predict a point in every oriented image and refine it (LSM or circular-target centre).

    Parameters
    ----------
    project : Project
        Oriented images (EO known) and the point's measurement(s) / surveyed XYZ.
    point_id : str
    load : callable
        ``load(image_id) -> (H, W) array`` of grey values (0–255:
        :meth:`engine.workflows.photos.Photos.grey`; any scale works, module docstring).
    reference : str, optional
        Image whose measurement is the LSM template (default: the first measured image).
    method : {"lsm", "circle"}
    max_move_px : float
        Largest accepted distance between prediction and refined position.
    store : bool
        Add accepted measurements as observations (σ = LSM std, at least 0.05 px).
    """
    XYZ = _point_xyz(project, point_id)
    measured = {o.image: o for o in project.observations_of_point(point_id)}
    if reference is None:
        refs = [i for i in measured if project.images[i].oriented]
        if method == "lsm" and not refs:
            raise TooFewPointsError(f"point {point_id!r} is not measured in any oriented image: "
                                    "LSM needs one manual measurement as reference")
        reference = refs[0] if refs else ""
    elif reference not in measured:
        raise DegenerateGeometryError(f"reference image {reference!r} has no measurement of {point_id!r}")
    margin = float(half_size + 2) if margin_px is None else margin_px
    preds = predict_point(project, XYZ, margin)
    res = MeasureResult(point_id, XYZ, reference)
    ref_img = load(reference) if reference else None
    ref_uv = measured[reference].uv if reference else None
    from .matching import lsm, circular_target_center, TargetNotFoundError

    for iid, img in project.images.items():
        if not img.oriented or iid == reference:
            continue
        row = {"image": iid, "predicted_uv": preds.get(iid), "uv": None, "ok": False, "reason": "",
               "rho": None, "std_uv": None, "method": method}
        if iid not in preds:
            row["reason"] = "outside the frame or behind the camera"
            res.rows.append(row)
            continue
        if iid in measured:
            row["reason"] = "already measured"
            row["uv"] = measured[iid].uv
            res.rows.append(row)
            continue
        tgt = load(iid)
        pred = preds[iid]
        if method == "circle":
            try:
                uv, std, info = circular_target_center(tgt, pred, radius_px_range)
                row.update(uv=np.asarray(uv), std_uv=np.asarray(std), ok=True)
            except TargetNotFoundError as e:
                row["reason"] = str(e)
        else:
            A = _local_affine(project, reference, ref_uv, iid, XYZ)
            r = lsm(ref_img, ref_uv, tgt, pred, half_size=half_size, approx_affine=A, min_rho=min_rho,
                    max_shift_std=max_shift_std, max_move=max_move_px)
            row.update(uv=r.uv, rho=r.rho, std_uv=r.std_uv, ok=bool(r.ok), reason=r.reason or "")
        if row["ok"] and np.linalg.norm(np.asarray(row["uv"]) - pred) > max_move_px:
            row.update(ok=False, reason=f"moved {np.linalg.norm(np.asarray(row['uv']) - pred):.1f} px from the prediction")
        if row["ok"] and store:
            s = np.maximum(np.asarray(row["std_uv"], float), MIN_SIGMA_PX) if row["std_uv"] is not None else None
            project.observations.append(Observation(iid, point_id, np.asarray(row["uv"], float), s))
            res.added.append(iid)
        res.rows.append(row)
    return res
