"""Bundle block adjustment of a project (:func:`bundle_adjust`): initial values, solve,
statistics, data-snooping loop, adjusted values written back to the project."""
from __future__ import annotations

import numpy as np

from ...geometry.guards import check_nonfinite, check_result
from ...geometry.rotation import opk_from_matrix
from .options import BundleOptions
from .problem import build_problem
from .result import BundleResult
from .solver import solve
from .statistics import _statistics

__all__ = ["bundle_adjust"]


def bundle_adjust(project, options: BundleOptions | None = None) -> BundleResult:
    """Bundle block adjustment of a project; the project's EO, IO and point coordinates are
    updated in place with the adjusted values (check points keep their surveyed values).

    Images without an approximate EO and points without approximate coordinates are
    initialised first (:func:`engine.adjustment.bundle.initial.initialize`, run automatically).

    Parameters
    ----------
    project : engine.project.Project
        The block (updated in place).
    options : BundleOptions, optional
        Defaults to ``BundleOptions()``; validated first.

    Returns
    -------
    BundleResult
        Angles in radians; ``to_dict()`` gives the JSON form (angles ``*_deg``).

    Raises
    ------
    engine.errors.InputError
        A bad option (naming the field).
    engine.errors.DegenerateGeometryError
        No datum, a singular normal matrix, undetermined points, too few observations.
    engine.errors.Cancelled
        The progress callback returned False.
    """
    options = (options or BundleOptions()).validate()
    init = None
    if any(not img.oriented for img in project.images.values()) or any(
            p.role != "check" and (p.XYZ is None or (not np.all(np.isfinite(p.XYZ)) and p.XYZ_approx is None))
            for p in project.points.values()) or any(
            o.point not in project.points for o in project.observations):
        from .initial import initialize

        init = initialize(project)
    prob = build_problem(project, options)
    removed = []
    while True:
        info, N = solve(prob, options)
        res = _statistics(project, prob, N, info, options, removed)
        if not (options.snoop and options.remove_blunders) or not res["_worst"]:
            break
        k, w = res["_worst"]
        if abs(w) <= options.w_critical or len(removed) >= options.max_removed:
            break
        act_idx = np.where(prob.obs_active)[0][k]
        prob.obs_active[act_idx] = False
        removed.append({"image": prob.image_ids[prob.obs_img[act_idx]], "point": prob.point_ids[prob.obs_pt[act_idx]],
                        "w": float(w), "line": prob.obs_line[act_idx]})
    res.pop("_worst")
    if prob.dropped_points:
        res["warnings"].append(f"{len(prob.dropped_points)} tie point(s) seen in a single image were left out")
    if init is not None and init["unoriented"]:
        res["warnings"].append(f"{len(init['unoriented'])} image(s) could not be oriented and were left out: "
                               f"{init['unoriented'][:10]}")
    out = BundleResult(**res)
    check_nonfinite(out, "bundle adjustment")
    check_result("bundle adjustment", X0=prob.X0, R=prob.R, io=prob.io, XYZ=prob.XYZ, lever=prob.lever)
    _write_back(project, prob)
    return out


def _write_back(project, prob):
    for n, iid in enumerate(prob.image_ids):
        img = project.images[iid]
        if img.sigma_X0 is not None and getattr(img, "X0_gnss", None) is None and img.X0 is not None:
            img.X0_gnss = np.array(img.X0, float)  # keep the GNSS observation apart from the adjusted X0
        img.X0 = prob.X0[n].copy()
        img.opk = np.array(opk_from_matrix(prob.R[n]))
    for c, cid in enumerate(prob.camera_ids):
        project.cameras[cid] = prob.cameras[c].with_params(prob.io[c])
    from ...project import ObjectPoint

    for p, pid in enumerate(prob.point_ids):
        pt = project.points.get(pid)
        if pt is None:
            project.points[pid] = ObjectPoint(pid, prob.XYZ[p].copy(), None, "tie")
        elif pt.role == "tie":
            pt.XYZ = prob.XYZ[p].copy()
        elif pt.XYZ is not None and not np.all(np.isfinite(pt.XYZ)):
            pt.XYZ_approx = prob.XYZ[p].copy()  # adjusted values of the unsurveyed axes
