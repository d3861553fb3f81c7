"""Initial values for the bundle adjustment: resection and intersection in a growing order.

Images without an exterior orientation are resected (engine.orientation.resection, automatic initial
values) from the points whose coordinates are known — control first, then tie points already
intersected — and every point seen in ≥ 2 oriented images is intersected
(engine.geometry.intersection.intersect_batch); the two steps alternate until nothing changes.
Images with GNSS/INS priors (X0 and ω, φ, κ given in images.csv) already count as oriented.
"""
from __future__ import annotations

import numpy as np

from ...errors import DegenerateGeometryError
from ...geometry.intersection import intersect_batch, observation_rays
from ...orientation.resection import resection

__all__ = ["initialize"]


def initialize(project, min_points: int = 4, progress=None) -> dict:
    """Fill in missing EO and tie-point coordinates of a project in place.

    Returns a summary ``{"resected": [...], "intersected": n, "unoriented": [...],
    "undetermined_points": [...]}``.  Check points are never used as known points.
    """
    known = {pid for pid, p in project.points.items()
             if p.role == "control" and p.XYZ is not None and np.all(np.isfinite(p.XYZ))}
    known |= {pid for pid, p in project.points.items() if p.XYZ_approx is not None and np.all(np.isfinite(p.XYZ_approx))}
    for pid, p in project.points.items():
        if p.role == "tie" and p.XYZ is not None and np.all(np.isfinite(p.XYZ)):
            known.add(pid)
    resected = []
    n_int = 0
    # integer codes of every observation's image (−1: unknown image) and point
    img_ids = list(project.images)
    img_code = {iid: n for n, iid in enumerate(img_ids)}
    pt_code: dict = {}
    obs_img = np.array([img_code.get(o.image, -1) for o in project.observations], dtype=np.int64)
    obs_pt = np.array([pt_code.setdefault(o.point, len(pt_code)) for o in project.observations], dtype=np.int64)
    pt_ids = list(pt_code)
    check = {pid for pid, p in project.points.items() if p.role == "check"}
    for _round in range(len(project.images) + 1):
        changed = False
        # 1. resect every unoriented image with enough known points, best-covered first
        cands = []
        for iid, img in project.images.items():
            if img.oriented:
                continue
            obs = [o for o in project.observations_of_image(iid) if o.point in known]
            if len(obs) >= min_points:
                cands.append((len(obs), iid, obs))
        cands.sort(key=lambda c: -c[0])
        for _, iid, obs in cands:
            img = project.images[iid]
            cam = project.cameras[img.camera]
            uv = np.array([o.uv for o in obs])
            XYZ = np.array([project.points[o.point].XYZ for o in obs])
            try:
                r = resection(cam.pixel_to_photo_corrected(uv), XYZ, cam.f, ids=[o.point for o in obs])
            except DegenerateGeometryError:
                continue
            img.X0, img.opk = r.X0, r.opk
            resected.append(iid)
            changed = True
            if progress is not None:
                progress(len(resected) / max(len(project.images), 1), f"resected {iid}")
        # 2. intersect every non-check point seen in ≥ 2 oriented images that has no coordinates
        # (arrays over the observations; points in order of first observation, rays in
        # observation order)
        img_ok = np.array([project.images[i].oriented for i in img_ids] + [False])
        todo_pt = np.array([p not in known and p not in check for p in pt_ids], dtype=bool)
        sel = img_ok[obs_img] & todo_pt[obs_pt]
        sel &= (np.bincount(obs_pt[sel], minlength=len(pt_ids)) >= 2)[obs_pt]
        ks = np.flatnonzero(sel)
        if len(ks):
            first = np.unique(obs_pt[ks], return_index=True)
            codes = first[0][np.argsort(first[1], kind="stable")]
            rank = np.empty(len(pt_ids), dtype=np.int64)
            rank[codes] = np.arange(len(codes))
            order = ks[np.argsort(rank[obs_pt[ks]], kind="stable")]
            pids = [pt_ids[c] for c in codes]
            idx = rank[obs_pt[order]]
            xy, Rk, Ck, fk = observation_rays(project, [project.observations[k] for k in order])
            b = intersect_batch(idx, xy, Rk, Ck, fk, n_points=len(pids))
            from ...project import ObjectPoint

            for i, pid in enumerate(pids):
                if not b.ok[i]:
                    continue
                pt = project.points.get(pid)
                if pt is not None and pt.XYZ is not None:
                    # partially surveyed control (XY-only, Z-only): approximate values for the
                    # missing axes only; the surveyed record stays as it is
                    pt.XYZ_approx = np.where(np.isfinite(pt.XYZ), pt.XYZ, b.XYZ[i])
                elif pt is not None:
                    pt.XYZ = b.XYZ[i].copy()
                else:
                    project.points[pid] = ObjectPoint(pid, b.XYZ[i].copy(), None, "tie")
                known.add(pid)
                n_int += 1
                changed = True
        if not changed:
            break
    unoriented = [i for i, img in project.images.items() if not img.oriented]
    seen = {o.point for o in project.observations if project.images[o.image].oriented}
    undetermined = [p for p in seen if p not in known and not (project.points.get(p) and project.points[p].role == "check")]
    return {"resected": resected, "intersected": n_int, "unoriented": unoriented,
            "undetermined_points": undetermined}
