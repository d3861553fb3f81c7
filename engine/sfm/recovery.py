"""Photos the incremental mapper left out: merging its secondary models and registering the rest
by 2D–3D matches and resection (called by :func:`engine.sfm.reconstruction.run_sfm`).

COLMAP's incremental mapper may leave photos out in two ways: it cannot register them to the
model it grows (too few 2D–3D inliers for its ``abs_pose_min_num_inliers`` = 30), or it builds
a second, small model from them and discards it (``min_model_size``).  After mapping:

1. **merge** — every secondary model is tied to the main one through common 3D points: a
   keypoint of an image in both models, or a verified match (database) between an image of
   either model whose keypoints carry 3D points in both.  A 7-parameter similarity is fitted
   robustly (``pycolmap.estimate_sim3d_robust``, LO-RANSAC, then
   :func:`engine.geometry.transform3d.fit_similarity3d` on the inliers); the model is moved into
   the main frame and its images and points are added (common points become one).  The joint
   bundle is the final bundle of ``run_sfm``.
2. **register** — every photo still left out is matched to the model: the verified matches
   between it and the oriented photos whose keypoints carry a 3D point give 2D–3D
   correspondences, and ``pycolmap.estimate_and_refine_absolute_pose`` (P3P in LO-RANSAC,
   then refinement, intrinsics held) resects it.  With at least ``min_inliers`` inliers
   (within ``max_error_px``) the photo is added with these observations; registered photos
   lend their keypoints to the next round.  A photo that still fails gets its reason
   (``"IMG_7: 23 matches to the model, 4 inliers after RANSAC (needs 12)"``).
"""
from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np

from ..geometry.rotation import opk_from_matrix
from ..geometry.transform3d import fit_similarity3d
from ..project import Image, ObjectPoint, Observation, Project

__all__ = ["Model", "model_from_reconstruction", "DatabaseMatches", "merge_model", "register_images",
           "MERGE_MIN_POINTS"]

#: common points (inliers of the similarity) needed to merge a secondary model
MERGE_MIN_POINTS = 6
_F = np.diag([1.0, -1.0, -1.0])  # photo_from_cam (COLMAP camera frame → our photo frame)


def pose_from_colmap(cam_from_world) -> tuple[np.ndarray, np.ndarray]:
    """``(R world_from_photo (3, 3), X0 (3,))`` of a ``pycolmap.Rigid3d`` cam_from_world:
    ``R = R_cwᵀ·diag(1, −1, −1)``, ``X0 = −R_cwᵀ t``."""
    Rcw = np.asarray(cam_from_world.rotation.matrix(), dtype=float)
    t = np.asarray(cam_from_world.translation, dtype=float)
    return (_F @ Rcw).T, -Rcw.T @ t


@dataclass
class Model:
    """A reconstruction as an engine project plus its keypoint → point table.

    Attributes
    ----------
    project : Project
    keypoints : dict
        ``{(image name, keypoint index): point id}`` for every keypoint with a 3D point.
    colmap_cameras : dict
        ``{camera id: pycolmap.Camera}`` (for resection).
    info : dict
        Of the conversion (``duplicate_observations_dropped``).
    """

    project: Project
    keypoints: dict = field(default_factory=dict)
    colmap_cameras: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def model_from_reconstruction(rec, prefix: str = "") -> Model:
    """:class:`Model` of a ``pycolmap.Reconstruction`` (point ids ``prefix + <point3D_id>``)."""
    from .reconstruction import reconstruction_to_project

    prj, info = reconstruction_to_project(rec, return_info=True)
    if prefix:
        ren = {k: prefix + k for k in prj.points}
        prj.points = {ren[k]: ObjectPoint(ren[k], p.XYZ, p.sigma, p.role) for k, p in prj.points.items()}
        for o in prj.observations:
            o.point = ren[o.point]
    kp = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        for idx, p2 in enumerate(im.points2D):
            if p2.has_point3D() and prefix + str(p2.point3D_id) in prj.points:
                kp[(im.name, idx)] = prefix + str(p2.point3D_id)
    cams = {str(cid): c for cid, c in rec.cameras.items()}
    return Model(prj, kp, cams, info)


class DatabaseMatches:
    """The verified matches and keypoints of a COLMAP database, read once (never while a COLMAP
    stage writes the database)."""

    def __init__(self, db_path: str):
        import pycolmap

        db = pycolmap.Database.open(db_path)
        try:
            self.names = {int(im.image_id): im.name for im in db.read_all_images()}
            self.camera_of = {im.name: int(im.camera_id) for im in db.read_all_images()}
            self.ids = {n: i for i, n in self.names.items()}
            self.keypoints = {n: np.asarray(db.read_keypoints(i), dtype=float)[:, :2] if db.exists_keypoints(i)
                              else np.zeros((0, 2)) for i, n in self.names.items()}
            self.pairs = defaultdict(dict)  # name → {other name: (n, 2) matches (own kp, other kp)}
            pair_ids, geoms = db.read_two_view_geometries()
            for pid, g in zip(pair_ids, geoms):
                m = np.asarray(g.inlier_matches, dtype=np.int64).reshape(-1, 2)
                if not len(m):
                    continue
                i, j = pycolmap.pair_id_to_image_pair(int(pid))
                a, b = self.names.get(int(i)), self.names.get(int(j))
                if a is None or b is None:
                    continue
                self.pairs[a][b] = m
                self.pairs[b][a] = m[:, ::-1]
            self.cameras = {str(c.camera_id): c for c in db.read_all_cameras()}
        finally:
            db.close()


def _links(model: Model, other: Model, db: DatabaseMatches) -> dict:
    """``{point id of other: point id of model}`` by majority over shared keypoints and matches."""
    votes = defaultdict(Counter)
    for (name, k), pid in other.keypoints.items():  # keypoints in both models
        a = model.keypoints.get((name, k))
        if a is not None:
            votes[pid][a] += 1
    for name in other.project.images:  # verified matches between the two models' photos
        for nb, m in db.pairs.get(name, {}).items():
            if nb not in model.project.images:
                continue
            for k, kb in m:
                b, a = other.keypoints.get((name, int(k))), model.keypoints.get((nb, int(kb)))
                if a is not None and b is not None:
                    votes[b][a] += 1
    return {pid: c.most_common(1)[0][0] for pid, c in votes.items()}


def merge_model(model: Model, other: Model, db: DatabaseMatches, *, min_points: int = MERGE_MIN_POINTS,
                max_error_rel: float = 0.02, seed: int = 0) -> dict:
    """Move ``other`` into the frame of ``model`` and add its images and points (in place).

    Parameters
    ----------
    model, other : Model
        The main model (extended in place) and a secondary one (point ids distinct).
    db : DatabaseMatches
    min_points : int
        Inliers of the similarity needed to merge.
    max_error_rel : float
        RANSAC threshold of the similarity, relative to the median distance of the main
        model's linked points from their centroid.
    seed : int
        RANSAC seed.

    Returns
    -------
    dict
        ``{"images": [names of other], "common_points", "inliers", "merged": bool, "scale",
        "rms_rel", "added_images": [...], "reason"}`` (``scale`` and ``rms_rel``, the RMS of the
        inliers relative to the model size, only when merged).
    """
    import pycolmap

    info = {"images": sorted(other.project.images), "common_points": 0, "inliers": 0, "merged": False,
            "added_images": [], "reason": ""}
    links = _links(model, other, db)
    info["common_points"] = len(links)
    if len(links) < max(min_points, 3):
        info["reason"] = f"{len(links)} common points with the main model (needs {min_points})"
        return info
    ids = list(links)
    src = np.array([other.project.points[k].XYZ for k in ids], dtype=float)
    dst = np.array([model.project.points[links[k]].XYZ for k in ids], dtype=float)
    size = float(np.median(np.linalg.norm(dst - dst.mean(axis=0), axis=1)))
    ro = pycolmap.RANSACOptions()
    ro.max_error = max_error_rel * size
    ro.random_seed = int(seed)
    sim = pycolmap.estimate_sim3d_robust(src, dst, ro)
    if sim is None:
        info["reason"] = f"{len(links)} common points, no similarity found"
        return info
    M = np.asarray(sim["tgt_from_src"].matrix() if isinstance(sim, dict) else sim.matrix(), dtype=float)
    pred = src @ M[:, :3].T + M[:, 3]
    inl = np.linalg.norm(pred - dst, axis=1) <= ro.max_error
    info["inliers"] = int(inl.sum())
    if inl.sum() < min_points:
        info["reason"] = (f"{len(links)} common points, {int(inl.sum())} inliers of the similarity "
                          f"(needs {min_points})")
        return info
    T = fit_similarity3d(src[inl], dst[inl])
    res = T.apply(src[inl]) - dst[inl]
    info.update(merged=True, scale=float(T.m), rms_rel=float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) / size)
    # ---- move other into the main frame and add it
    keep = {k: links[k] for k, ok in zip(ids, inl) if ok}  # only consistent links become one point
    prj, oth = model.project, other.project
    for cid, cam in oth.cameras.items():
        prj.cameras.setdefault(cid, cam)
        model.colmap_cameras.setdefault(cid, other.colmap_cameras.get(cid))
    for name, im in oth.images.items():
        if name in prj.images or not im.oriented:
            continue
        R = T.rotation @ im.R()
        prj.images[name] = Image(name, im.camera, file=im.file, X0=T.apply(im.X0), opk=np.array(opk_from_matrix(R)))
        info["added_images"].append(name)
    for k, p in oth.points.items():
        if k not in keep:
            prj.points[k] = ObjectPoint(k, T.apply(p.XYZ), p.sigma, p.role)
    have = {(o.image, o.point) for o in prj.observations}
    for o in oth.observations:
        pid = keep.get(o.point, o.point)
        if (o.image, pid) not in have:
            have.add((o.image, pid))
            prj.observations.append(Observation(o.image, pid, o.uv))
    for key, pid in other.keypoints.items():
        model.keypoints.setdefault(key, keep.get(pid, pid))
    return info


def register_images(model: Model, db: DatabaseMatches, names, *, min_inliers: int = 12,
                    max_error_px: float = 4.0, seed: int = 0, rounds: int = 3) -> tuple[list, dict]:
    """Resect the photos ``names`` against the model's points (in place).

    Parameters
    ----------
    model : Model
    db : DatabaseMatches
    names : iterable of str
        COLMAP image names not in ``model``.
    min_inliers : int
        RANSAC inliers needed to accept a photo.
    max_error_px : float
        RANSAC threshold (px).
    seed : int
        RANSAC seed.
    rounds : int
        Passes over the photos still left out (a registered photo lends its keypoints).

    Returns
    -------
    registered : list of str
        The photos added to ``model.project`` (with their inlier observations).
    reasons : dict
        ``{name: why it could not be registered}`` for the others.
    """
    import pycolmap

    todo = [n for n in names if n not in model.project.images]
    done, reasons = [], {}
    for _ in range(rounds):
        progress = False
        for name in list(todo):
            ok, why = _register_one(model, db, name, min_inliers, max_error_px, seed, pycolmap)
            if ok:
                done.append(name)
                todo.remove(name)
                reasons.pop(name, None)
                progress = True
            else:
                reasons[name] = f"{name}: {why}"
        if not progress or not todo:
            break
    return done, reasons


def _register_one(model: Model, db: DatabaseMatches, name, min_inliers, max_error_px, seed, pycolmap):
    kps = db.keypoints.get(name)
    if kps is None or not len(kps):
        return False, "no features (the photo could not be read, or SIFT found nothing)"
    pairs = db.pairs.get(name, {})
    oriented = [nb for nb in pairs if nb in model.project.images and model.project.images[nb].oriented]
    if not oriented:
        return False, (f"no verified match with an oriented photo ({len(pairs)} verified pair(s) with photos "
                       "left out too)")
    votes = defaultdict(Counter)
    for nb in oriented:
        for k, kb in pairs[nb]:
            pid = model.keypoints.get((nb, int(kb)))
            if pid is not None:
                votes[int(k)][pid] += 1
    # one 3D point per keypoint (majority) and one keypoint per 3D point (the first)
    corr, used = [], set()
    for k in sorted(votes):
        pid = votes[k].most_common(1)[0][0]
        if pid not in used and model.project.points.get(pid) is not None:
            used.add(pid)
            corr.append((k, pid))
    n = len(corr)
    if n < 4:
        return False, f"{n} matches to the model, too few for a resection (needs {min_inliers})"
    cam_id = str(db.camera_of.get(name))
    cam = model.colmap_cameras.get(cam_id) or db.cameras.get(cam_id)
    if cam is None:
        return False, "its camera is unknown"
    uv = kps[[k for k, _ in corr]]
    X = np.array([model.project.points[p].XYZ for _, p in corr], dtype=float)
    eo = pycolmap.AbsolutePoseEstimationOptions()
    eo.ransac.max_error = float(max_error_px)
    eo.ransac.random_seed = int(seed)
    res = pycolmap.estimate_and_refine_absolute_pose(uv, X, cam, eo)
    if res is None:
        return False, f"{n} matches to the model, 0 inliers after RANSAC (needs {min_inliers})"
    ni = int(res["num_inliers"])
    if ni < min_inliers:
        return False, f"{n} matches to the model, {ni} inliers after RANSAC (needs {min_inliers})"
    R, X0 = pose_from_colmap(res["cam_from_world"])
    prj = model.project
    if cam_id not in prj.cameras:
        from ..io.colmap_text import _camera_from_colmap
        prj.cameras[cam_id] = _camera_from_colmap("<database>", None, cam_id, cam.model.name, int(cam.width),
                                                  int(cam.height), [float(v) for v in cam.params])
        model.colmap_cameras[cam_id] = cam
    prj.images[name] = Image(name, cam_id, file=name, X0=X0, opk=np.array(opk_from_matrix(R)))
    mask = np.asarray(res["inlier_mask"], dtype=bool)
    for (k, pid), m in zip(corr, mask):
        if m:
            prj.observations.append(Observation(name, pid, kps[k].copy()))
            model.keypoints[(name, k)] = pid
    return True, f"{n} matches, {ni} inliers"


def recover(recs: dict, db_path: str, names, *, min_inliers: int = 12, max_error_px: float = 4.0,
            seed: int = 0) -> tuple[Model, dict]:
    """The largest of COLMAP's models ``recs``, with the others merged into it and the photos
    still left out registered (:func:`merge_model`, :func:`register_images`).

    Parameters
    ----------
    recs : dict
        ``{index: pycolmap.Reconstruction}`` of one mapping run.
    db_path : str
        Its COLMAP database (read only, after the mapping has finished).
    names : iterable of str
        All photo names.
    min_inliers, max_error_px, seed
        Of :func:`register_images`.

    Returns
    -------
    model : Model
        ``model.info["duplicate_observations_dropped"]`` of the main model's conversion.
    info : dict
        ``merged_models`` (one :func:`merge_model` dict per secondary model), ``registered``
        (photos registered by resection, in order), ``reasons`` (``{name: reason}`` of the photos
        still left out), ``seconds``.
    """
    import time

    t0 = time.perf_counter()
    order = sorted(recs.values(), key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
    model = model_from_reconstruction(order[0])
    db = DatabaseMatches(db_path)
    pending = [model_from_reconstruction(r, prefix=f"m{k}_") for k, r in enumerate(order[1:], start=1)]
    merged, failed = [], {}
    while pending:  # a secondary model may link to the main one only through another one
        progress = False
        for other in list(pending):
            m = merge_model(model, other, db, seed=seed)  # changes nothing when it fails
            if m["merged"]:
                merged.append(m)
                pending.remove(other)
                failed.pop(id(other), None)
                progress = True
            else:
                failed[id(other)] = m
        if not progress:
            break
    merged += list(failed.values())
    left = [n for n in names if n not in model.project.images]
    done, reasons = register_images(model, db, left, min_inliers=min_inliers, max_error_px=max_error_px, seed=seed)
    return model, {"merged_models": merged, "registered": done, "reasons": reasons,
                   "seconds": time.perf_counter() - t0}
